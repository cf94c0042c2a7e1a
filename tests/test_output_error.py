"""Tests of output-error identification (rovctl.studies.output_error, ``rovctl identify --method output-error``),
issue #12.

The log is open-loop and comes from outside rovctl: piecewise-constant τ in all six DOF (doublets, 1 s
pieces, against the truth's w and W − B so the vehicle stays near its start), integrated piece by piece by
scipy's DOP853 (rtol = atol = 1e-10) on the independent numpy thesis equations of conftest.py
(``ThesisNumpy``, written from the thesis text; tests/test_model.py checks they agree with
``VesselModel.dynamics``) with the parameters of a truth vessel 10–30 % off the model file, sampled at
20 Hz. (rovctl's ``dynamics`` Function costs ~2 ms a call from Python here, too slow for DOP853 at
1e-10 inside a unit test.)

Error budget of the log: at rtol = atol = 1e-10 its states are within 9e-8 of the same integration at 1e-12
over the 40 s (measured), 1/10 of what the fitted model's own RK4 at 50 ms leaves (residuals ~1e-6), which
is what sets the 0.035 % worst parameter error below; 1e-12 cost 1.6× the CPU time for no change in any
assertion.
"""

from __future__ import annotations

import json
import shlex

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import STATES, TAUS, ThesisNumpy, identification_truth, write_log
from rovctl import load_model
from rovctl.cli import main
from rovctl.studies.identify import identify, parameter_scales
from rovctl.studies.output_error import identify_output_error, noise_estimate, stage_function

from pathlib import Path

MODEL_FILE = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"
COLUMNS = ["t", *TAUS, *STATES]
#: 1 cm, 0.1°, 5 mm/s, 0.1°/s (the issue's noise)
NOISE = np.array([0.01] * 3 + [np.deg2rad(0.1)] * 3 + [0.005] * 3 + [np.deg2rad(0.1)] * 3)


@pytest.fixture(scope="module")
def nominal():
    return load_model(MODEL_FILE)


@pytest.fixture(scope="module")
def truth(nominal):
    return identification_truth(nominal)


def open_loop_log(truth, duration=40.0, piece=1.0, dt=0.05, seed=1):
    """(t, τ, X): piecewise-constant τ doublets, scipy DOP853 per piece on the numpy thesis model."""
    rng = np.random.default_rng(seed)
    n_p = int(round(duration / piece))
    amp = np.array([250.0, 250.0, 250.0, 40.0, 50.0, 60.0])
    lev = rng.uniform(-1, 1, (n_p, 6)) * amp
    lev[1::2] = -lev[0::2][: lev[1::2].shape[0]]  # doublets: what one piece pushes, the next pulls back
    th = truth.theta_dict()
    lev -= np.array([th["w_1"], th["w_2"], th["w_3"], 0, 0, 0])
    lev[:, 2] -= th["W_minus_B"]
    rhs = ThesisNumpy(truth.params).rhs
    per = int(round(piece / dt))
    t = np.arange(n_p * per + 1) * dt
    X = np.zeros((t.size, 12))
    X[0, 2] = 10.0
    tau = np.empty((t.size, 6))
    for i in range(n_p):
        k0 = i * per
        sol = solve_ivp(lambda _s, y, u=lev[i]: rhs(y, u), (t[k0], t[k0 + per]), X[k0], t_eval=t[k0:k0 + per + 1],
                        method="DOP853", rtol=1e-10, atol=1e-10)
        assert sol.success
        X[k0:k0 + per + 1] = sol.y.T
        tau[k0:k0 + per] = lev[i]
    tau[-1] = lev[-1]
    return t, tau, X


@pytest.fixture(scope="module")
def log(truth):
    return open_loop_log(truth)


def _scaled_errors(res, theta_true, nominal):
    return np.abs(res.theta - theta_true) / np.maximum(np.abs(theta_true), parameter_scales(nominal))


def test_stage_function_is_the_model_and_its_jacobian(nominal, truth):
    """The Newton form of the stage (module docstring) against dynamics_theta and ca.jacobian of it."""
    stage = stage_function(nominal)
    x, tau, th = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("th", nominal.n_theta)
    f = nominal.dynamics_theta
    jac = ca.Function("jac_ref", [x, tau, th], [ca.jacobian(f(x, tau, th), ca.vertcat(x, th))])
    rng = np.random.default_rng(4)
    theta = truth.theta_nominal
    Minv = np.linalg.inv(np.array(ca.DM(nominal.mass_matrix(ca.DM(theta)))))
    for _ in range(5):
        xk = rng.normal(0, 0.4, 12)
        uk = rng.normal(0, 100, 6)
        xd, J = stage(xk, uk, theta, Minv)
        # the same numbers to rounding: one Newton correction about the exact ν̇ changes it by ~1e-16
        np.testing.assert_allclose(np.array(xd).ravel(), np.array(f(xk, uk, theta)).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(J), np.array(jac(xk, uk, theta)), rtol=1e-10, atol=1e-10)


def test_noise_estimate_of_white_noise():
    # σ of white noise from the fourth differences: the median estimator's sampling spread at n = 20 000 is
    # ≈ 1.3 %, so 5 % is four of its standard deviations
    rng = np.random.default_rng(0)
    y = np.sin(np.linspace(0, 20, 20000))[:, None] + rng.normal(0, 0.01, (20000, 1))
    assert abs(noise_estimate(y)[0] / 0.01 - 1) < 0.05


def test_recovers_every_parameter_within_0p1_percent_noise_free(nominal, truth, log):
    t, tau, X = log
    data = np.column_stack([t, tau, X])
    ee = identify(COLUMNS, data, nominal)
    # the replay at the log's own 50 ms (one RK4 step per interval, as the fit integrates): 4× cheaper than the
    # CLI's 10 ms default and, for these bounds, the same (measured worst 1.5e-6 against 8.9e-7)
    oe = identify_output_error(COLUMNS, data, nominal, initial=ee, replay=True, replay_max_step=0.05)
    th = truth.theta_nominal
    assert oe.settings["converged"]
    # every DOF moves (φ, θ to ±0.35 rad): the output-error Fisher information leaves nothing unexcited
    assert oe.excited.all(), [n for n, e in zip(oe.names, oe.excited) if not e]
    err = _scaled_errors(oe, th, nominal)
    # 0.1 % (the bound); what remains is the model's own RK4 at 50 ms against DOP853 at 1e-12
    # (residuals ~1e-6; measured worst 0.035 %, K_cd_4)
    assert err.max() < 1e-3, (oe.names[int(np.argmax(err))], err.max())
    # the equation-error estimate it started from is worse by two orders (its smoother's bias; measured
    # worst ≈ 10 %, D_l_2): the second method the output error improves on
    ee_err = _scaled_errors(ee, th, nominal)[ee.excited]
    assert ee_err.max() > 30 * err.max()
    # free simulation of the identified model over the last 8 s follows the truth to ~1e-5 of the span
    assert max(oe.holdout_nrmse.values()) < 1e-4
    # the whole log replayed as `rovctl replay` does (inputs held): 1 s ahead from every logged sample, the
    # identified model stays within 1e-5 of each state's range of the DOP853 truth (measured ≤ 1.5e-6: its θ
    # within 0.035 %, RK4 at 50 ms), where the model file's θ (10–30 % off) misses by 0.1–7 % (measured
    # 1.1e-3 … 7.0e-2): every state improved at least a thousandfold (measured ≥ 9e3); and better than the
    # equation-error θ in every state, 1 s ahead and re-initialised every 10 s
    nr = oe.replay["nrmse"]
    assert set(nr) == {"identified", "equation_error", "nominal"}
    ident, nom = nr["identified"]["k_step_ahead"], nr["nominal"]["k_step_ahead"]
    assert set(ident) == set(STATES)
    assert max(ident.values()) < 1e-5, ident
    assert min(nom[s] / ident[s] for s in STATES) > 1e3, (ident, nom)
    assert all(nr["identified"][k][s] < nr["equation_error"][k][s] for k in ("k_step_ahead", "reset_every")
               for s in STATES)


def test_noisy_log_through_the_cli(tmp_path, nominal, truth, log, capsys, monkeypatch):
    t, tau, X = log
    rng = np.random.default_rng(11)
    Xn = X + rng.normal(0, 1, X.shape) * NOISE
    path = write_log(tmp_path / "log.csv", COLUMNS, np.column_stack([t, tau, Xn]))
    out = tmp_path / "oe"
    # figures are not rendered here (≈ 4 s of matplotlib each on the 2-core machine): tests/test_identify.py
    # and tests/test_replay.py check the PNGs these commands write
    monkeypatch.setattr("rovctl.plotting.figure_png_bytes", lambda fig, dpi=110: b"\x89PNG\r\n\x1a\n")
    assert main(["identify", str(path), "--model", str(MODEL_FILE), "--out", str(out), "--method", "output-error",
                 "--window", "2.0", "--replay-max-step", "0.05"]) == 0
    doc = json.loads((out / "identification.json").read_text())
    assert doc["method"]["method"] == "output-error"
    cons = doc["method"]["consistency"]
    # the fitted model leaves the noise and nothing else: each state's residual RMS over its model-free
    # noise estimate within (0.8, 1.25) (measured 0.83–1.06), and white residuals
    assert cons["consistent"], cons["ratio"]
    names = list(nominal.theta_names)
    est = np.array([doc["parameters"][n]["estimate"] for n in names])
    se = np.array([doc["parameters"][n]["std_error"] if doc["parameters"][n]["std_error"] is not None else np.nan
                   for n in names])
    excited = np.array([doc["parameters"][n]["excited"] for n in names])
    assert excited.sum() >= 45  # on 32 s of fit, 1–2 parameters fall below the 5 % Cramér–Rao threshold
    z = np.abs(est - truth.theta_nominal)[excited] / se[excited]
    # honest error bars on one noise realisation: with correct σ 95 % of |z| ≤ 2, so ≥ 80 % of ~47 fails
    # with probability ~1e-4 (the 30-seed study is scripts/identification_coverage.py)
    assert np.mean(z <= 2.0) >= 0.8, np.sort(z)
    # the sandwich and the white-noise Gauss–Newton errors agree within a factor 2 when the residuals
    # are white (they differ when they are not: that is what the sandwich is for)
    gn = doc["method"]["std_error_gauss_newton"]
    ratio = np.array([doc["parameters"][n]["std_error"] / gn[n] for n in gn])
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # parameters the log does not excite keep the model file's value and say why
    for n in names:
        if not doc["parameters"][n]["excited"]:
            assert doc["parameters"][n]["estimate"] == doc["parameters"][n]["nominal"]
            assert doc["parameters"][n]["reason"]
    # the replay in identification.json is what `rovctl replay LOG --model DIR/model.toml` gives (second path:
    # the vessel file written, loaded back as a VesselModel): the command it records reproduces every NRMSE to
    # 1e-6 relative (the file's W, r_g re-parametrisation rounds θ at ~1e-16, amplified by the open-loop
    # unstable free run; measured 4e-10)
    rep = doc["replay"]
    argv = shlex.split(rep["settings"]["command"])[1:] + ["--out", str(tmp_path / "replay")]
    assert argv[:2] == ["replay", str(path)] and str(out / "model.toml") in argv
    assert main(argv) == 0
    comparison = json.loads((tmp_path / "replay" / "comparison.json").read_text())
    for kind in ("free_run", "k_step_ahead", "reset_every"):
        for s, v in comparison[kind]["states"].items():
            assert abs(rep["identified"][kind]["states"][s]["nrmse"] / v["nrmse"] - 1) < 1e-6, (kind, s)
    # on the noisy log, 1 s ahead: the identified model's error is the noise's (1 cm, 5 mm/s … over
    # 1 s), the nominal one's the model's: every state closer with the identified θ (measured 2–9× closer)
    ident, nom = rep["nrmse"]["identified"]["k_step_ahead"], rep["nrmse"]["nominal"]["k_step_ahead"]
    assert all(ident[s] < nom[s] for s in STATES), (ident, nom)


def test_partial_state_log_recovers_the_excited_parameters(nominal, truth, log):
    """The thesis's sea-trial states only: x, y, z, ψ, u, r (thesis §5.1.4), noise free, the whole 40 s.

    Roll and pitch move (±0.35 rad) but are not logged: started at 0 the fit went to a local minimum
    (K_cd_2 14× off, not converged); started from the tracking simulation of the equation-error model
    (``tracking_simulation``) it recovers every parameter the partial output's Fisher information excites.
    """
    keep = ["x", "y", "z", "psi", "u", "r"]
    t, tau, X = log
    cols = ["t", *TAUS, *keep]
    data = np.column_stack([t, tau, X[:, [STATES.index(s) for s in keep]]])
    oe = identify_output_error(cols, data, nominal, window=0.5, replay=True, replay_max_step=0.05)
    assert oe.settings["fitted_states"] == keep
    assert oe.settings["unlogged_states"] == ["phi", "theta", "v", "w", "p", "q"]
    assert set(oe.holdout_nrmse) == set(keep)
    assert set(oe.settings["consistency"]["residual_rms"]) == set(keep)
    assert oe.settings["converged"]
    # on a noise-free log the information of the logged states separates all 49 (the roll/pitch ones through
    # the coupling of φ, θ into x, y, z, u); whatever it does not excite keeps the nominal value
    fixed = ~oe.excited
    np.testing.assert_array_equal(oe.theta[fixed], nominal.theta_nominal[fixed])
    assert oe.excited.sum() >= 45
    # 0.1 % (the bound for the full state): the model's RK4 at 50 ms against DOP853 is all that is
    # left, and it weighs most on K_cd_4, K_cd_5 (true 0; told from the restoring moments only by
    # sin φ − φ of unlogged angles): measured worst 0.065 % (K_cd_4)
    err = _scaled_errors(oe, truth.theta_nominal, nominal)[oe.excited]
    assert err.max() < 1e-3, (np.array(oe.names)[oe.excited][int(np.argmax(err))], err.max())
    # the replay of a partial log: the free run only (re-initialising needs all 12 states), from the fit's
    # initial state; the identified model follows the log over the whole 40 s to 1e-5 of the range
    # (measured ≤ 2e-6) where the nominal θ's free run misses by 3–390 % (open-loop unstable)
    rep = oe.replay
    assert rep["settings"]["note"] and rep["settings"]["horizon_s"] is None
    assert rep["nrmse"]["identified"]["k_step_ahead"] is None
    free, free_nom = rep["nrmse"]["identified"]["free_run"], rep["nrmse"]["nominal"]["free_run"]
    assert set(free) == set(keep)
    assert max(free.values()) < 1e-5, free
    assert min(free_nom.values()) > 1e-2, free_nom
