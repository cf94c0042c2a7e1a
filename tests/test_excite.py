"""`rovctl excite` (issue #12 item 3): the Fisher information behind the design, the D-optimal
design itself, and its command line.

References: the closed-form information of a mass–damper under a sine (the surrogate the optimiser
maximises), an independent CasADi single-shooting Jacobian of the model's RK4 (the output-error
information the report uses), ExcitationReference.step (the reference the scenario flies), and the
design's own constraints checked on a grid 7× finer than the optimiser's constraint grid.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from rovctl.cli import main
from rovctl.studies import excitation_design as xd
from rovctl.studies.excitation import ExcitationConfig, ExcitationReference
from rovctl.studies.identify import parameter_scales
from rovctl.vessel.integrators import rk4_step

ETA0 = np.array([10.0, 0.0, 10.0, 0.0, 0.0, 0.7])


def test_surrogate_information_of_a_sine_in_surge_is_the_mass_damper_closed_form(model):
    """Surge alone, x_d = x₀ + a sin(ωt) at ψ = 0: surge's row of Φ is the mass–damper's
    τ = m u̇ + d u + d_q u|u| + … with u = aω cos, u̇ = −aω² sin. Over whole periods on a uniform grid
    Σ sin² = Σ cos² = n/2 and Σ sin·cos = 0 exactly, so F̃[M_11, M_11] = κ s_M² n a²ω⁴/2,
    F̃[D_l_1, D_l_1] = κ s_D² n a²ω²/2, F̃[M_11, D_l_1] = 0, with κ = ‖(Σ_ν^{-1/2} M⁻¹)[:, 0]‖²."""
    a, f, periods, n = 0.4, 0.1, 3, 90  # n > 2·periods: no aliasing of sin² on the grid
    w = 2 * np.pi * f
    t = (np.arange(n) + 0.5) * periods / f / n
    A = np.zeros((6, 1))
    A[0, 0] = a
    eta0 = np.zeros(6)
    F = xd.surrogate_information(model, A, np.zeros((6, 1)), [w], eta0, 0.0, t)
    M = np.array(ca.DM(model.mass_matrix(ca.DM(model.theta_nominal))))
    kappa = float(np.sum((np.linalg.inv(M)[:, 0] / xd.NOISE_SIGMA[6:]) ** 2))
    s = parameter_scales(model)
    im, idl = model.theta_index("M_11"), model.theta_index("D_l_1")
    # closed form against a sum of 90 terms: rounding only (1e-9 relative)
    assert F[im, im] == pytest.approx(kappa * s[im] ** 2 * n * a ** 2 * w ** 4 / 2, rel=1e-9)
    assert F[idl, idl] == pytest.approx(kappa * s[idl] ** 2 * n * a ** 2 * w ** 2 / 2, rel=1e-9)
    assert abs(F[im, idl]) <= 1e-9 * math.sqrt(F[im, im] * F[idl, idl])
    # the inverse gives the mass–damper's Cramér–Rao bounds: var(m)/var(d) = ω⁻² (s_D/s_M)² … (decoupled)
    assert F[im, im] / F[idl, idl] == pytest.approx(w ** 2 * (s[im] / s[idl]) ** 2, rel=1e-9)


def test_reference_function_is_the_scenario_reference(model):
    """The symbolic reference the design optimises is what ExcitationReference flies (η_d, ν_d, during and
    after the ramp); ν̇_d against central differences of ν_d (h = 1e-4 s: error ~ h² ν⃛ ≈ 1e-9)."""
    cfg = ExcitationConfig(amplitude=np.array([3.0, 3.0, 2.0, 0.25, 0.25, 1.0]),
                           frequencies=np.array([0.011, 0.029, 0.061, 0.13, 0.23]), ramp_time=20.0, seed=3)
    ref = ExcitationReference(cfg, ETA0, lambda th: np.array(model.J_inverse(th)))
    fn = xd.reference_function(model, 5)
    A = np.repeat(cfg.amplitude[:, None] / 5, 5, axis=1)
    phi = xd._schema_phases(3, 5)
    for t in (3.0, 17.5, 45.0, 400.0):
        x, nu_dot, tau, Phi = (np.array(v) for v in fn(t, A, phi, 2 * np.pi * cfg.frequencies, ETA0, 20.0))
        r = ref.step(t, 0.02, ETA0)
        np.testing.assert_allclose(x[:6, 0], r.eta_d, atol=1e-12)  # the same law composed, rounding
        np.testing.assert_allclose(x[6:, 0], r.nu_d, atol=1e-12)
        h = 1e-4
        fd = (ref.step(t + h, 0.02, ETA0).nu_d - ref.step(t - h, 0.02, ETA0).nu_d) / (2 * h)
        np.testing.assert_allclose(nu_dot[:, 0], fd, atol=1e-7)
        np.testing.assert_allclose(Phi @ model.theta_nominal, tau[:, 0], rtol=1e-10, atol=1e-9)  # τ = Φθ


def test_the_manoeuvre_law_is_the_closed_form_multisine(model):
    """multisine_function (the one law ExcitationReference steps and the design composes) against the
    closed form written out here: η_d = η₀ + r s, η̇_d = r′s + r ṡ, η̈_d = r″s + 2r′ṡ + r s̈ with
    s = Σ A sin(ωt + φ) and the raised cosine r = ½ − ½cos(πt/T) (before T) or 1 (after); the same
    formula in two forms, so rounding only (1e-12)."""
    import math

    cfg = ExcitationConfig(amplitude=np.array([3.0, 3.0, 2.0, 0.25, 0.25, 1.0]),
                           frequencies=np.array([0.011, 0.029, 0.061]), ramp_time=20.0, seed=5)
    ref = ExcitationReference(cfg, ETA0, lambda th: np.array(model.J_inverse(th)))
    w, ph = 2 * np.pi * cfg.frequencies, np.random.default_rng(5).uniform(0, 2 * np.pi, size=(6, 3))
    A = cfg.amplitude[:, None] / 3
    for t in (0.0, 7.0, 19.9, 20.0, 250.0):
        arg = w[None, :] * t + ph
        s, ds, dds = (A * np.sin(arg)).sum(1), (A * w * np.cos(arg)).sum(1), -(A * w ** 2 * np.sin(arg)).sum(1)
        a = math.pi / 20.0
        r, dr, ddr = ((0.5 - 0.5 * math.cos(a * t), 0.5 * a * math.sin(a * t), 0.5 * a * a * math.cos(a * t))
                      if t < 20.0 else (1.0, 0.0, 0.0))
        got = ref.step(t, 0.02, ETA0)
        np.testing.assert_allclose(got.eta_d, ETA0 + r * s, atol=1e-12)
        np.testing.assert_allclose(got.eta_dot_d, dr * s + r * ds, atol=1e-12)
        np.testing.assert_allclose(got.eta_ddot_d, ddr * s + 2 * dr * ds + r * dds, atol=1e-12)


def test_output_error_information_is_the_single_shooting_information(model):
    """On a trajectory of the model itself, the multiple-shooting information with the node states
    eliminated equals the single-shooting information with a free initial state (the continuity
    constraints bind the nodes), F = J_θᵀJ_θ − J_θᵀJ_x (J_xᵀJ_x)⁻¹ J_xᵀJ_θ, J the weighted sensitivities of
    the logged states: here from ca.jacobian of rovctl's rk4_step of dynamics_theta chained over the log,
    an independent path. Both are exact derivatives of one RK4: agreement to 1e-7 of √(F_ii F_jj)."""
    dt, n = 0.05, 40
    step = rk4_step(model.dynamics_theta, dt)
    rng = np.random.default_rng(4)
    tau = 60.0 * rng.standard_normal((n + 1, 6)) * np.array([1, 1, 1, 0.2, 0.2, 0.3])
    x0 = np.r_[ETA0, 0.3, -0.1, 0.05, 0.02, -0.01, 0.04]
    X0 = ca.MX.sym("x0", 12)
    th = ca.MX.sym("theta", model.n_theta)
    xs, x = [X0], X0
    for k in range(n):
        x = step(x, tau[k], th)
        xs.append(x)
    Xs = ca.horzcat(*xs).T  # (n+1, 12)
    traj = ca.Function("traj", [X0, th], [Xs, ca.jacobian(ca.vec(Xs), ca.vertcat(X0, th))])
    X, Jac = (np.array(v) for v in traj(x0, model.theta_nominal))
    s = parameter_scales(model)
    wgt = np.repeat(1.0 / xd.NOISE_SIGMA, n + 1)  # vec is column-major: state by state
    J = Jac * wgt[:, None]
    Jx, Jt = J[:, :12], J[:, 12:] * s[None, :]
    F_ref = Jt.T @ Jt - Jt.T @ Jx @ np.linalg.solve(Jx.T @ Jx, Jx.T @ Jt)
    t = np.arange(n + 1) * dt
    F = xd.output_error_information(model, t, X, tau, compiled=False)
    d = np.sqrt(np.outer(np.diag(F_ref), np.diag(F_ref)))
    assert np.max(np.abs(F - F_ref) / d) < 1e-7


def test_design_raises_log_det_within_the_bounds(model, params):
    """IPOPT raises log det F̃ over its start (the base shape scaled into the bounds), and the designed
    reference keeps its nominal τ within margin × capacity and its excursions within the envelope on a
    grid 7× finer than the optimiser's constraint grid (20 points per period of 0.23 Hz) and finer than its own
    final check (100 per period, which misses a peak by at most 1 − cos(π/100) = 0.05 %)."""
    cfg = ExcitationConfig(amplitude=np.array([3.0, 3.0, 2.0, 0.25, 0.25, 1.0]),
                           frequencies=np.array([0.029, 0.061, 0.13, 0.23]), ramp_time=5.0, seed=3)
    cap = xd.thruster_capacity(params)
    np.testing.assert_allclose(cap[:3], [950.7, 562.2, 396.4], atol=0.05)  # `rovctl thrusters` prints these
    margin, duration = 0.8, 60.0
    d = xd.design_excitation(model, cfg, ETA0, duration, cap, cfg.amplitude, family="schema", seeds=(3,),
                             margin=margin, n_grid=40, max_iter=40)
    assert d.solver["success"], d.solver["status"]
    # the start is feasible (scaled into the bounds), so a better optimum is a real gain: > 1 nat
    assert d.surrogate_logdet > d.solver["initial_surrogate_logdet"] + 1.0
    t = np.linspace(0.0, duration, 2001)
    X, tau = xd.reference_trajectory(model, d.A, d.phi, 2 * np.pi * cfg.frequencies, ETA0, cfg.ramp_time, t)
    assert np.all(np.abs(tau) <= margin * cap[None, :] * (1 + 1e-3))  # 0.1 %: above the final check's 0.05 %
    assert np.all(np.abs(X[:, :6] - ETA0) <= cfg.amplitude[None, :] * (1 + 1e-9))  # Σ_k A_ik ≤ E_i exactly


@pytest.mark.parametrize("argv, needle", [
    (["--model", "missing.toml"], "missing.toml: --model: file not found"),
    (["--model", "{MODEL}", "--duration", "-5"], "--duration: must be a positive number of seconds"),
    (["--model", "{MODEL}", "--base", "{BAD}"], "excitation.amplitudes"),
])
def test_bad_input_is_one_line_and_exit_2_before_any_work(tmp_path, capsys, minerva_path, argv, needle):
    bad = tmp_path / "bad.toml"
    text = (minerva_path.parents[1] / "scenarios" / "identification.toml").read_text()
    bad.write_text(text.replace('model = "../models/minerva.toml"', f'model = "{minerva_path}"')
                   .replace("ramp_time = 20.0", "ramp_time = 20.0\namplitudes = 1.0"))
    out = tmp_path / "design"
    argv = [a.replace("{MODEL}", str(minerva_path)).replace("{BAD}", str(bad)) for a in argv]
    code = main(["excite", *argv, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()  # nothing written


def test_written_scenario_loads_and_carries_the_design(tmp_path, minerva_path, params):
    """The scenario `rovctl excite` writes is the base file with the design in it: it loads with the schema's
    own loader (unknown keys would fail), with the designed amplitudes and seed, the thrusters' capacity as
    plant.tau_max and the rest of the base unchanged."""
    from rovctl.commands.excite import write_scenario
    from rovctl.mission.scenario import load_scenario

    base_path = minerva_path.parents[1] / "scenarios" / "identification.toml"
    base = load_scenario(base_path)
    design = xd.Design(label="test", A=np.zeros((6, 5)), phi=np.zeros((6, 5)),
                       amplitude=np.array([0.9, 1.3, 0.6, 0.25, 0.25, 1.0]), seed=5)
    cap = xd.thruster_capacity(params)
    path = write_scenario(base_path, base, design, minerva_path, 120.0, cap, tmp_path)
    s = load_scenario(path)
    np.testing.assert_array_equal(s.excitation.amplitude, design.amplitude)  # written with repr digits: exact
    assert s.excitation.seed == 5 and s.duration == 120.0
    np.testing.assert_array_equal(s.plant.tau_max, cap)
    np.testing.assert_array_equal(s.excitation.frequencies, base.excitation.frequencies)
    assert s.controller_dt == base.controller_dt and s.plant.parameter_error == base.plant.parameter_error


def test_a_base_that_extends_by_a_relative_path_writes_a_scenario_that_loads_elsewhere(tmp_path, minerva_path, params):
    """A base scenario that `extends` another by a relative path: the written scenario is the base resolved
    (absolute paths, every default), so it loads from the --out folder and flies the same scenario but the
    design — it used to copy the raw text and fail after the design ("extends: base scenario not found")."""
    from rovctl.commands.excite import write_scenario
    from rovctl.mission.scenario import load_scenario

    shipped = minerva_path.parents[1] / "scenarios" / "identification.toml"
    (tmp_path / "base").mkdir()
    (tmp_path / "base" / "identification.toml").write_bytes(shipped.read_bytes())  # model = "../models/…"
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "minerva.toml").write_bytes(minerva_path.read_bytes())
    child = tmp_path / "base" / "child.toml"
    child.write_text('extends = "identification.toml"\n[scenario]\nname = "child"\n')
    base = load_scenario(child)
    cap = xd.thruster_capacity(params)
    path = write_scenario(child, base, None, minerva_path, 90.0, cap, tmp_path / "out")
    s = load_scenario(path)
    np.testing.assert_array_equal(s.excitation.amplitude, base.excitation.amplitude)
    assert s.excitation.seed == base.excitation.seed and s.duration == 90.0 and s.name == "child_designed"
