"""Tests of least-squares identification (rovctl.studies.identify, ``rovctl identify``), issue #5 items 5, 6.

The logs are simulated from a *truth* vessel whose parameters differ from the model file by
10–30 % (so that returning the nominal θ fails the tests), with ``integrators.simulate`` of the
truth's ``rk4_step(dynamics)``. The thesis model is open-loop unstable (K_cd < 0, an anti-spring),
so the excitation is a multi-sine τ in all six DOF plus a weak proportional position and heading
hold computed from the state at each sample and held over the step, like a digital controller;
the logged τ is the total applied force.
"""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from conftest import identification_truth
from rovctl import load_model, load_vessel
from rovctl.cli import main
from rovctl.errors import InputError
from rovctl.studies.identify import parameter_scales, identify, local_polynomial
from rovctl.vessel.integrators import rk4_step, simulate
from rovctl.vessel.model import theta_from_parameters
from rovctl.vessel.params import STATE_NAMES, TAU_NAMES
from rovctl.vessel.thrusters import force_to_rpm, thrust_configuration

MODEL_FILE = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"
DT = 0.1
NOISE = np.array([0.01, 0.01, 0.01, 0.002, 0.002, 0.002, 0.005, 0.005, 0.005, 0.002, 0.002, 0.002])
COLUMNS = ["t", *TAU_NAMES, *STATE_NAMES]


@pytest.fixture(scope="module")
def nominal():
    return load_model(MODEL_FILE)


@pytest.fixture(scope="module")
def truth(nominal):
    return identification_truth(nominal)


def _multisine(t, dofs, seed):
    rng = np.random.default_rng(seed)
    amp = np.array([200.0, 200.0, 200.0, 25.0, 35.0, 50.0])
    freqs = np.array([0.011, 0.023, 0.047, 0.09, 0.17, 0.31])  # Hz
    tau = np.zeros((t.size, 6))
    for d in dofs:
        ph = rng.uniform(0, 2 * np.pi, freqs.size)
        for f, p in zip(freqs, ph):
            tau[:, d] += amp[d] / np.sqrt(freqs.size) * np.sin(2 * np.pi * f * t + p)
    return tau


def _closed_loop_log(model, duration, dofs=range(6), seed=3):
    """(t, τ, X): multi-sine feed-forward plus a 30 N/m, 30 N·m/rad hold of the initial pose."""
    t = np.arange(0.0, duration, DT)
    tau_ff = _multisine(t, list(dofs), seed)
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 6)
    x0 = np.zeros(12)
    x0[:3] = [10.0, 0.0, 10.0]
    R = model.R(x[3:6])
    fb = ca.vertcat(-30 * ca.mtimes(R.T, x[:3] - x0[:3]), 0, 0, -30 * (x[5] - x0[5]))
    feedback = ca.Function("fb", [x], [fb])
    plant = rk4_step(model.dynamics, DT)
    step = ca.Function("cl", [x, u], [plant(x, u + fb)])
    X = simulate(step, x0, [tau_ff])[:-1]
    tau = tau_ff + np.array(feedback.map(t.size)(X.T)).T
    return t, tau, X


def _scaled_errors(res, theta_true, nominal):
    """|θ̂ − θ_true| / max(|θ_true|, s_j), s_j the parameter's reference size (for zero values)."""
    ref = parameter_scales(nominal)
    return np.abs(res.theta - theta_true) / np.maximum(np.abs(theta_true), ref)


# ---- the smoother ------------------------------------------------------------------------------


def test_local_polynomial_is_exact_on_cubics_with_uneven_sampling():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.05, 0.15, 200))
    y = 0.3 * t**3 - 2.0 * t**2 + t - 4.0
    k = np.arange(5, 190)
    tc = 0.5 * (t[k] + t[k + 1])
    v, d1, d2 = local_polynomial(t, y[:, None], tc, k - 4, 10, 3, 2)
    # a cubic is reproduced exactly by a cubic fit: analytic values to rounding (1e-9 relative)
    np.testing.assert_allclose(v[:, 0], 0.3 * tc**3 - 2.0 * tc**2 + tc - 4.0, rtol=1e-9)
    np.testing.assert_allclose(d1[:, 0], 0.9 * tc**2 - 4.0 * tc + 1.0, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(d2[:, 0], 1.8 * tc - 4.0, rtol=1e-9, atol=1e-8)


# ---- recovery of θ ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rich_log(truth):
    return _closed_loop_log(truth, 600.0)


def test_recovers_theta_within_5_percent_noise_free(nominal, truth, rich_log):
    t, tau, X = rich_log
    res = identify(COLUMNS, np.column_stack([t, tau, X]), nominal)
    th = truth.theta_nominal
    prior = np.abs(nominal.theta_nominal - th) / np.maximum(np.abs(th), parameter_scales(nominal))
    assert prior.max() > 0.3  # the model file is 30–100 % off in places: returning it would fail
    # every DOF is driven (roll and pitch to ~0.5 rad), so no column of Φ is zero or collinear
    assert res.excited.all(), [n for n, e in zip(res.names, res.excited) if not e]
    err = _scaled_errors(res, th, nominal)
    # 5 % (the bound); what remains is the derivative error of a 1 s, order-3 smoother on
    # τ components up to 0.31 Hz (measured ≈ 1 %)
    assert err.max() < 0.05, (res.names[int(np.argmax(err))], err.max())
    assert np.all(np.isfinite(res.std_error)) and np.all(res.std_error > 0)
    # free simulation over the last 120 s reproduces the truth (parameters within ~1 %)
    assert set(res.holdout_nrmse) == set(STATE_NAMES)
    assert max(res.holdout_nrmse.values()) < 0.01


def test_recovers_excited_theta_within_20_percent_with_noise(nominal, truth, rich_log):
    t, tau, X = rich_log
    rng = np.random.default_rng(42)
    Xn = X + rng.normal(0, 1, X.shape) * NOISE  # 1 cm, 0.1°, 5 mm/s, 0.1°/s
    res = identify(COLUMNS, np.column_stack([t, tau, Xn]), nominal, window=2.0)
    th = truth.theta_nominal
    err = _scaled_errors(res, th, nominal)
    # 20 % (the bound) on the parameters the log excites despite the noise; errors-in-
    # variables bias of the noisy regressor dominates (measured ≤ 14 %)
    assert err[res.excited].max() < 0.20, (res.names[int(np.argmax(err * res.excited))], err.max())
    assert res.excited.sum() >= 40  # most parameters are still excited
    # the ones that are not keep their nominal value exactly and say why (the near-collinear pair
    # W − B / w_3 of the heave equation at small roll and pitch is one)
    fixed = ~res.excited
    np.testing.assert_array_equal(res.theta[fixed], nominal.theta_nominal[fixed])
    assert all("relative standard error" in r or "collinear" in r or "zero" in r
               for r, f in zip(res.reasons, fixed) if f)
    assert np.all(np.isnan(res.std_error[fixed])) and np.all(np.isfinite(res.std_error[res.excited]))


def test_sea_trial_log_reports_unexcited_parameters(nominal, truth):
    """Only x, y, z, ψ, u, r logged and τ in X, Y, Z, N (thesis §5.1.4, §5.1.2)."""
    t, tau, X = _closed_loop_log(truth, 400.0, dofs=(0, 1, 2, 5))
    keep = ["x", "y", "z", "psi", "u", "r"]
    cols = ["t", *TAU_NAMES, *keep]
    data = np.column_stack([t, tau, X[:, [STATE_NAMES.index(s) for s in keep]]])
    res = identify(cols, data, nominal)
    # with roll and pitch not logged (taken as 0, the K and M equations dropped) the parameters that
    # multiply only φ, θ, p, q or their rates, or act only in K and M, have a zero column: read off
    # thesis (2.2) term by term — M ν̇ (row i, column j ∈ {4, 5}, or i ∈ {4, 5}), D_l, D_q on p, q,
    # K_cd on φ, θ, the restoring moments (sin φ, sin θ in the N row; K, M rows dropped), w_4, w_5
    structural = {"M_14", "M_15", "M_24", "M_25", "M_34", "M_35", "M_44", "M_45", "M_46", "M_55", "M_56",
                  "D_l_4", "D_l_5", "D_q_4", "D_q_5", "K_cd_4", "K_cd_5",
                  "xgW_minus_xbB", "ygW_minus_ybB", "zgW_minus_zbB", "w_4", "w_5"}
    fixed = {n for n, e in zip(res.names, res.excited) if not e}
    assert structural <= fixed, structural - fixed
    for n in structural:
        assert "zero" in res.reasons[res.names.index(n)]
    # in the Z row W − B multiplies −cos θ cos φ = −1 exactly like w_3: w_3 is fixed as collinear
    # with W − B (the physical parameter of the pair is the one kept, unless it fails on its own)
    assert "w_3" in fixed
    assert "combination" in res.reasons[res.names.index("w_3")] and "W_minus_B" in res.reasons[res.names.index("w_3")]
    idx = [res.names.index(n) for n in fixed]
    np.testing.assert_array_equal(res.theta[idx], nominal.theta_nominal[idx])
    assert res.settings["velocity_source"]["v"].startswith("J(Theta)^-1")
    assert res.settings["dof_equations"] == ["tau_X", "tau_Y", "tau_Z", "tau_N"]
    assert set(res.holdout_nrmse) == set(keep)


def test_rpm_log_equals_tau_log(nominal, truth, rich_log):
    t, tau, X = rich_log
    t, tau, X = t[:2000], tau[:2000], X[:2000]
    params = nominal.params
    T = thrust_configuration(params)
    # a τ the thrusters can produce: u = T⁺ τ, logged as rpm (no clipping), then τ = T u exactly
    u = np.linalg.lstsq(T, tau.T, rcond=None)[0].T
    rpm = force_to_rpm(params, u, clip=False)
    tau_T = u @ T.T
    cols = ["t", *[f"rpm_{n}" for n in params.thruster_names], *STATE_NAMES]
    a = identify(cols, np.column_stack([t, rpm, X]), nominal)
    b = identify(COLUMNS, np.column_stack([t, tau_T, X]), nominal)
    # the same τ up to the rpm round trip (√ and square: 1e-12 relative), so the same estimate
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-7, atol=1e-7)
    np.testing.assert_array_equal(a.excited, b.excited)


# ---- bad logs -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_log(truth):
    return _closed_loop_log(truth, 60.0)


@pytest.mark.parametrize(
    "change, key, text",
    [
        ("drop_x", "column 'x'", "missing column"),
        ("drop_tau", "column 'tau_N'", "missing column"),
        ("nan", "row 12", "finite"),
        ("time", "row 40", "increasing"),
    ],
)
def test_bad_logs_raise_input_error(nominal, short_log, change, key, text):
    t, tau, X = short_log
    cols = list(COLUMNS)
    data = np.column_stack([t, tau, X])
    if change == "drop_x":
        j = cols.index("x")
        cols.pop(j)
        data = np.delete(data, j, axis=1)
    elif change == "drop_tau":
        j = cols.index("tau_N")
        cols.pop(j)
        data = np.delete(data, j, axis=1)
    elif change == "nan":
        data[10, cols.index("u")] = np.nan  # data row 10 is file row 12 (header is row 1)
    elif change == "time":
        data[38, 0] = data[37, 0]
    with pytest.raises(InputError) as err:
        identify(cols, data, nominal, source="log.csv")
    assert err.value.key == key
    assert text in str(err.value) and str(err.value).startswith("log.csv")


def _write_csv(path, cols, data):
    with open(path, "w") as fh:
        fh.write(",".join(cols) + "\n")
        for row in data:
            fh.write(",".join(repr(float(v)) for v in row) + "\n")
    return path


def test_cli_bad_log_exits_2_and_writes_nothing(tmp_path, short_log, capsys):
    t, tau, X = short_log
    data = np.column_stack([t, tau, X])
    data[20, COLUMNS.index("psi")] = np.nan
    bad = _write_csv(tmp_path / "bad.csv", COLUMNS, data)
    not_csv = tmp_path / "log.bin"
    not_csv.write_bytes(bytes(range(256)) * 4)
    for log, where in ((bad, "row 22"), (not_csv, "log.bin")):
        out = tmp_path / "out"
        code = main(["identify", str(log), "--model", str(MODEL_FILE), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2
        assert len(err.strip().splitlines()) == 1 and where in err
        assert not out.exists()


def test_cli_writes_loadable_model_json_and_plot(tmp_path, nominal, rich_log, capsys):
    t, tau, X = rich_log
    n = 3000  # 300 s keeps the test short
    log = _write_csv(tmp_path / "log.csv", COLUMNS, np.column_stack([t, tau, X])[:n])
    out = tmp_path / "ident"
    # the replay at the log's own 0.1 s: the log is the truth's RK4 at 0.1 s, so the truth's θ would replay it
    # exactly and what remains is the θ error alone
    assert main(["identify", str(log), "--model", str(MODEL_FILE), "--out", str(out), "--holdout", "0.25",
                 "--replay-max-step", "0.1"]) == 0
    data = json.loads((out / "identification.json").read_text())
    assert set(data["parameters"]) == set(nominal.theta_names)
    for entry in data["parameters"].values():
        assert {"estimate", "std_error", "relative_change", "excited"} <= set(entry)
    assert set(data["holdout_nrmse"]) == set(STATE_NAMES)
    assert data["method"]["holdout"] == 0.25
    # model.toml loads and gives back exactly the identified θ (the restoring terms through W, r_g)
    params = load_vessel(out / "model.toml")
    est = np.array([data["parameters"][k]["estimate"] for k in nominal.theta_names])
    np.testing.assert_allclose(theta_from_parameters(params), est, rtol=1e-12, atol=1e-12)
    assert params.thruster_names == nominal.params.thruster_names
    assert (out / "identification.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "holdout NRMSE" in printed and "replay NRMSE (1 s ahead), identified / nominal" in printed
    # the whole log replayed as `rovctl replay` does, at the equation-error θ (within 5 % of the truth) and at
    # the model file's (10–30 % off): 1 s ahead from every logged sample and re-initialised every 10 s, the
    # identified model is at least 5× closer to the log in every state (measured ≥ 17.7× closer; NRMSE ≤ 1.2e-3)
    rep = data["replay"]
    assert set(rep["nrmse"]) == {"identified", "nominal"}
    assert rep["settings"]["command"].startswith(f"rovctl replay {log} --model {out / 'model.toml'} --max-step 0.1")
    for kind in ("k_step_ahead", "reset_every"):
        ident, nom = rep["nrmse"]["identified"][kind], rep["nrmse"]["nominal"][kind]
        assert set(ident) == set(STATE_NAMES)
        assert all(ident[s] < 0.2 * nom[s] for s in STATE_NAMES), (kind, ident, nom)


def test_cli_replay_options_are_checked_before_any_work(tmp_path, short_log, capsys):
    t, tau, X = short_log
    log = _write_csv(tmp_path / "log.csv", COLUMNS, np.column_stack([t, tau, X]))
    span = t[-1] - t[0]
    for extra, key in ((["--replay-horizon", "-1"], "--replay-horizon"), (["--replay-max-step", "0"], "--replay-max-step"),
                       (["--replay-reset-every", "nan"], "--replay-reset-every"),
                       (["--replay-horizon", str(span + 1)], "--replay-horizon"),
                       (["--method", "output-error", "--replay-horizon", str(span + 1)], "--replay-horizon")):
        out = tmp_path / "out"
        code = main(["identify", str(log), "--model", str(MODEL_FILE), "--out", str(out), *extra])
        err = capsys.readouterr().err
        assert code == 2, extra
        assert len(err.strip().splitlines()) == 1 and key in err, err
        assert not out.exists()
