"""The fixed-gain baseline (control/baseline.py) and the effort metrics, against analytic references.

* the plain PID on the linearised nominal model: the analytic second-order step response of (ω, ζ);
* the computed torque on the exact model: the analytic solution of η̃̈ + K_d η̃̇ + K_p η̃ = 0 in every
  DOF of the coupled nonlinear 6-DOF model, with the zero-order hold's first-order error;
* anti-windup (ArduPilot's rule), the underactuated mode, the runtime object against its Function;
* the effort metric against a hand-computed sum on a synthetic log.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from rovctl.control.baseline import (PID, PIDConfig, design_gains, dof_reach, independently_actuated,
                                     pid_step_function)
from rovctl.guidance.reference import Reference
from rovctl.mission.metrics import effort_metrics
from rovctl.vessel.model import VesselModel, kinematics_matrix
from rovctl.vessel.params import load_vessel
from rovctl.vessel.thrusters import force_bounds, thrust_configuration

ROOT = Path(__file__).resolve().parents[1]
PARAMS = load_vessel(ROOT / "models" / "minerva.toml")
MODEL = VesselModel(PARAMS, "thesis")


def _config(**kw) -> PIDConfig:
    base = dict(law="computed_torque", omega=np.ones(6), zeta=np.ones(6), integral_ratio=0.0,
                integral_limit=np.full(6, np.inf), anti_windup=True, controlled=np.ones(6, bool))
    base.update(kw)
    return PIDConfig(**base)


def _ref(eta_d, eta_dot_d=None, eta_ddot_d=None, nu_d=None) -> Reference:
    z = np.zeros(6)
    return Reference(np.asarray(eta_d, float), z if eta_dot_d is None else np.asarray(eta_dot_d, float),
                     z if eta_ddot_d is None else np.asarray(eta_ddot_d, float),
                     z if nu_d is None else np.asarray(nu_d, float), 0, False, np.nan, False)


def test_plain_pid_on_the_linearised_model_is_the_designed_second_order_loop():
    """Heave step of 0.1 m, plain PID (ω = 1 rad/s, ζ = 0.7, no integral) on the nominal model linearised at
    rest (no cable, no w, neutral buoyancy: no equilibrium force), sampled exactly (ZOH of (A, B)).

    On m ẍ + d ẋ = τ the gains K_P = m ω², K_D = 2ζωm − d make the loop m(s² + 2ζωs + ω²): the step response
    1 − e^{−ζωt}(cos ω_d t + ζω/ω_d sin ω_d t), overshoot exp(−πζ/√(1 − ζ²)) = 4.60 % at t_p = π/ω_d.
    """
    theta = MODEL.theta_from_dict({**{f"K_cd_{i}": 0.0 for i in range(1, 7)}, **{f"w_{i}": 0.0 for i in range(1, 7)},
                                   "W_minus_B": 0.0})
    x, tau = ca.SX.sym("x", 12), ca.SX.sym("tau", 6)
    f = MODEL.dynamics_theta(x, tau, theta)
    A = np.array(ca.Function("A", [x, tau], [ca.jacobian(f, x)])(np.zeros(12), np.zeros(6)))
    B = np.array(ca.Function("B", [x, tau], [ca.jacobian(f, tau)])(np.zeros(12), np.zeros(6)))
    assert np.allclose(np.array(MODEL.dynamics_theta(np.zeros(12), np.zeros(6), theta)), 0.0, atol=1e-12)
    dt, T_end, step = 0.005, 12.0, 0.1
    E = expm(np.block([[A, B], [np.zeros((6, 18))]]) * dt)  # exact ZOH discretisation
    Phi, Gam = E[:12, :12], E[:12, 12:]
    omega, zeta = 1.0, 0.7
    pid = PID(MODEL, _config(law="pid", omega=np.full(6, omega), zeta=np.full(6, zeta)), dt, theta=theta, native=False)
    ref = _ref([0, 0, step, 0, 0, 0])
    n = int(round(T_end / dt))
    X = ca.SX.sym("X", 12 + 7)  # the sampled loop as one Function, chained by mapaccum (fast on the VM)
    s_next, tau_k, _, _ = pid.function(X[12:], X[:12], ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d, 0,
                                       np.zeros(6), *pid._constants())
    loop = ca.Function("loop", [X], [ca.vertcat(ca.mtimes(ca.DM(Phi), X[:12]) + ca.mtimes(ca.DM(Gam), tau_k), s_next)])
    traj = np.array(loop.mapaccum(n)(np.zeros(19)))
    xk = traj[:12, -1]
    z = np.r_[0.0, traj[2]]
    t = np.arange(n + 1) * dt
    wd = omega * np.sqrt(1 - zeta ** 2)
    analytic = step * (1 - np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta * omega / wd * np.sin(wd * t)))
    # The sampled loop lags the continuous one by about half a sample (the ZOH): the response moves by
    # ≈ (dt/2)·max|ż| ≈ 0.0025 s × 0.06 m/s = 1.5e-4 m = 0.15 % of the step; 0.5 % is three times that
    # (a wrong damping gain — K_D without the −d — changes the response by > 4 % of the step).
    assert np.max(np.abs(z - analytic)) < 0.005 * step
    overshoot = z.max() / step - 1
    assert overshoot == pytest.approx(np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2)), abs=2e-3)  # 4.60 % ± 0.2
    assert t[np.argmax(z)] == pytest.approx(np.pi / wd, abs=0.05)  # the peak is flat: ±10 samples
    # every other DOF held at rest (the heave loop is decoupled at rest)
    assert np.max(np.abs(xk[[0, 1, 3, 4, 5]])) < 1e-9


def _closed_loop(dt: float, T_end: float, cfg: PIDConfig, theta, e0):
    """The computed torque on the exact nonlinear model (thesis form: M with its couplings, D(ν), g(η),
    K_cd, w), τ held over each period, the plant integrated by RK4 at dt/20; a smooth 6-DOF reference.
    Returns (t, e) with e = η − η_d at the samples."""
    fn = pid_step_function(MODEL, cfg.law)
    M = np.array(ca.DM(MODEL.mass_matrix(ca.DM(theta))))
    D = theta[MODEL.theta_index("D_l_1"):MODEL.theta_index("D_l_6") + 1]
    kp, kd, ki = design_gains(np.diag(M), D, cfg.omega, cfg.zeta, cfg.integral_ratio, cfg.law)
    gains = np.concatenate([kp, kd, ki, np.ones(6)])
    t = ca.SX.sym("t")
    a = np.array([0.5, 0.4, 0.2, 0.05, 0.05, 0.3])  # amplitudes, m and rad
    w = np.array([0.3, 0.2, 0.25, 0.4, 0.35, 0.25])  # rad/s
    eta_d = ca.vertcat(*[a[i] * ca.sin(w[i] * t + i) for i in range(6)])
    eta_dot_d = ca.jacobian(eta_d, t)
    eta_ddot_d = ca.jacobian(eta_dot_d, t)
    X = ca.SX.sym("X", 12 + 7)
    x, s = X[:12], X[12:]
    s_next, tau, _, _ = fn(s, x, eta_d, eta_dot_d, eta_ddot_d, ca.DM.zeros(6), 0, ca.DM.zeros(6), gains, theta,
                           -np.inf * np.ones(6), np.inf * np.ones(6), np.inf * np.ones(6), 0, dt)
    h, xs = dt / 20, x
    for _ in range(20):  # RK4 substeps with τ held
        k1 = MODEL.dynamics_theta(xs, tau, theta)
        k2 = MODEL.dynamics_theta(xs + h / 2 * k1, tau, theta)
        k3 = MODEL.dynamics_theta(xs + h / 2 * k2, tau, theta)
        k4 = MODEL.dynamics_theta(xs + h * k3, tau, theta)
        xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [X, t], [ca.vertcat(xs, s_next)])
    n = int(round(T_end / dt))
    eta_fn = ca.Function("eta_d", [t], [eta_d, eta_dot_d])
    eta0_d, eta0_dot = (np.array(v).ravel() for v in eta_fn(0.0))
    eta0 = eta0_d + e0
    nu0 = np.linalg.solve(np.array(ca.DM(kinematics_matrix(ca.DM(eta0[3:6])))), eta0_dot)  # η̃̇(0) = 0
    traj = step.mapaccum(n)(np.concatenate([eta0, nu0, np.zeros(7)]), np.arange(n) * dt)
    traj = np.hstack([np.concatenate([eta0, nu0, np.zeros(7)])[:, None], np.array(traj)])
    tt = np.arange(n + 1) * dt
    eta_d_all = np.array(eta_fn.map(n + 1)(tt)[0])
    e = (traj[:6] - eta_d_all).T
    return tt, e


def test_computed_torque_with_the_exact_model_gives_the_designed_error_dynamics():
    """With the model exact, η̈ = aⁿ, so each DOF's error obeys η̃̈ + 2ωη̃̇ + ω²η̃ = 0 (ζ = 1, K_i = 0): from
    η̃(0) = e₀, η̃̇(0) = 0 the solution is e₀(1 + ωt)e^{−ωt}, whatever the 6-DOF reference and couplings."""
    omega = np.array([1.0, 1.2, 0.8, 1.5, 1.5, 1.0])
    cfg = _config(omega=omega)
    theta = np.array(MODEL.theta_nominal)
    e0 = np.array([0.3, -0.2, 0.1, 0.05, -0.05, 0.2])
    errs = []
    for dt in (0.02, 0.01):
        t, e = _closed_loop(dt, 6.0, cfg, theta, e0)
        analytic = e0[None, :] * (1 + omega[None, :] * t[:, None]) * np.exp(-omega[None, :] * t[:, None])
        errs.append(np.max(np.abs(e - analytic) / np.abs(e0)[None, :]))
    # Only the zero-order hold separates the sampled loop from the continuous law (RK4 at dt/20 adds
    # < 1e-8): its error is first order in dt, so halving dt halves it (ratio 2 ± 0.3), and at
    # dt = 0.01 s it is below 1 % of each DOF's initial error (a half-sample delay moves the critically
    # damped response by ≈ 0.4 ω dt of e₀, ≤ 0.6 % with ω dt ≤ 0.015). A wrong term of the law
    # (a sign, J̇ν, a coupling of M) leaves an error that does not shrink with dt.
    assert errs[1] < 0.01
    assert errs[0] / errs[1] == pytest.approx(2.0, abs=0.3)


def _one_step(cfg, x, ref, s=None, under=0.0, sat=None, lo=-np.inf, hi=np.inf, aw=1.0, dt=0.05):
    fn = pid_step_function(MODEL, cfg.law)
    sat = np.zeros(6) if sat is None else sat
    kp, kd, ki = design_gains(np.diag(np.array(PARAMS.M)), PARAMS.D_l, cfg.omega, cfg.zeta, cfg.integral_ratio,
                              cfg.law)
    gains = np.concatenate([kp, kd, ki, np.asarray(cfg.controlled, float)])
    s = np.zeros(7) if s is None else s
    out = fn(s, x, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d, under, sat, gains, MODEL.theta_nominal,
             np.full(6, lo), np.full(6, hi), cfg.integral_limit, aw, dt)
    return [np.array(v).ravel() for v in out]


def test_anti_windup_holds_a_growing_integrator_at_a_limit_and_lets_it_shrink():
    """ArduPilot's rule (AC_PID::update_i): at a limit the integrator may only shrink; off a limit it
    integrates the error by forward Euler, z + dt·η̃; the clamp bounds it."""
    cfg = _config(integral_ratio=0.1)
    x = np.zeros(12)
    ref = _ref([1.0, 0, 0.5, 0, 0, 0.3])  # η̃ = −(1, 0, 0.5, 0, 0, 0.3)
    e = -np.array([1.0, 0, 0.5, 0, 0, 0.3])
    s0 = np.array([-2.0, 0, 1.0, 0, 0, 0, 0])  # z_x grows with η̃_x < 0; z_z shrinks with η̃_z < 0
    free = _one_step(cfg, x, ref, s0)
    assert np.allclose(free[0][:6], s0[:6] + 0.05 * e, atol=1e-15)
    # every DOF beyond its reach (bounds of 1 N): the growing integrators are held, the shrinking one moves
    lim = _one_step(cfg, x, ref, s0, lo=-1.0, hi=1.0)
    assert lim[0][0] == s0[0] and lim[0][5] == s0[5]  # held (exactly: the old value is kept)
    assert lim[0][2] == pytest.approx(s0[2] + 0.05 * e[2], abs=1e-15)  # shrinks
    assert lim[3].tolist() == [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # held: x and ψ (y: η̃_y = 0 does not grow it)
    # the allocation's report alone (within reach) holds them too; anti_windup = false never does
    rep = _one_step(cfg, x, ref, s0, sat=np.ones(6))
    assert rep[0][0] == s0[0]
    off = _one_step(cfg, x, ref, s0, lo=-1.0, hi=1.0, aw=0.0)
    assert np.allclose(off[0][:6], s0[:6] + 0.05 * e, atol=1e-15)
    # the clamp: |z| ≤ integral_limit
    clamp = _one_step(_config(integral_ratio=0.1, integral_limit=np.full(6, 0.5)), x, ref, s0)
    assert np.all(np.abs(clamp[0][:6]) <= 0.5) and clamp[0][0] == -0.5


def test_underactuated_ignores_the_horizontal_position_and_restarts_its_integrals():
    """Underactuated: τ does not depend on the x, y errors; sway gets no acceleration demand (τ_Y is the
    model's τ at aᵇ_v = 0); surge is a speed loop on u − u_d; x, y integrals restart at the switch."""
    cfg = _config(integral_ratio=0.1)
    x = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.25, 0.02, 0.0, 0.0, 0.0, 0.01]
    s0 = np.array([3.0, -2.0, 0.1, 0, 0, 0.2, 0.0])  # integrals from the fully actuated law
    a = _one_step(cfg, x, _ref([1.0, 2.0, 0, 0, 0, 0.3], nu_d=[0.3, 0, 0, 0, 0, 0]), s0, under=1.0)
    b = _one_step(cfg, x, _ref([-4.0, 7.0, 0, 0, 0, 0.3], nu_d=[0.3, 0, 0, 0, 0, 0]), s0, under=1.0)
    assert np.allclose(a[1], b[1], atol=1e-12)  # no horizontal position feedback
    # the surge speed loop, aᵇ_u = u̇_d − K_d(u − u_d) − K_d ω_i ∫(u − u_d) with ∫ = 0 after the switch
    kd = 2.0  # 2ζω with ζ = ω = 1
    e_psi = 0.2 - 0.3
    ki = 0.1  # ω_i ω² with ω_i = 0.1 ω
    a_n = np.zeros(6)
    a_n[2] = -ki * s0[2]  # heave: only its integral (η̃_z = 0)
    a_n[5] = -1.0 * e_psi - kd * (0.01 - 0.0) - ki * s0[5]  # K_p ψ̃ + K_d (r − ψ̇_d) + K_i z_ψ, zero roll and pitch
    a_b = np.array(MODEL.body_acceleration(x[:6], x[6:], a_n)).ravel()
    a_b[0] = -kd * (0.25 - 0.3)
    a_b[1] = 0.0
    tau = np.array(MODEL.inverse_dynamics(x[:6], x[6:], a_b)).ravel()
    assert np.allclose(a[1], tau, atol=1e-9)
    assert a[0][1] == 0.0 and a[0][0] == pytest.approx(0.05 * (0.25 - 0.3), abs=1e-15)  # restarted, then u − u_d
    assert a[0][6] == 1.0


def test_runtime_object_steps_its_function(tmp_path, monkeypatch):
    """PID.step (compiled through ctypes, and on the CasADi VM) gives the Function's τ and state, sample by
    sample, with the constants bound at the right inputs (to rounding: 1e-12)."""
    monkeypatch.setenv("ROVCTL_CACHE", str(tmp_path))
    cfg = _config(omega=np.array([0.7, 0.8, 0.7, 0.9, 0.8, 1.1]), integral_ratio=0.1,
                  integral_limit=np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0]),
                  controlled=np.array([1, 1, 1, 1, 0, 1], bool))
    T = thrust_configuration(PARAMS)
    lo, hi = dof_reach(T, *force_bounds(PARAMS))
    dt = 0.05
    objs = [PID(MODEL, cfg, dt, params=PARAMS, native=True), PID(MODEL, cfg, dt, params=PARAMS, native=False)]
    fn = objs[1].function
    s = np.zeros(7)
    rng = np.random.default_rng(3)
    for k in range(15):
        x = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 0.05, 3), rng.normal(0, 0.2, 6)]
        ref = _ref(rng.normal(0, 1, 6) * [1, 1, 1, 0, 0, 1], rng.normal(0, 0.1, 6), rng.normal(0, 0.05, 6),
                   [0.3, 0, 0, 0, 0, 0])
        ua = 1.0 if k >= 10 else 0.0
        for o in objs:
            o.set_underactuated(ua > 0.5)
        out = fn(s, x, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d, ua, np.zeros(6), objs[1].gains,
                 MODEL.theta_nominal, lo, hi, cfg.integral_limit, 1.0, dt)
        s = np.array(out[0]).ravel()
        for o in objs:
            assert np.allclose(o.step(k * dt, x, ref), np.array(out[1]).ravel(), rtol=1e-12, atol=1e-9)
            assert np.allclose(o.state, s, rtol=1e-12, atol=1e-12)
    assert np.any(s[:6] != 0)  # the integrals did move


def test_defaults_come_from_the_vessel():
    """Minerva: pitch is not independently actuated (τ_M = 0.42 τ_X + 0.05 τ_Z for every allocation,
    docs/allocation.md), so the automatic controlled DOFs are the other five; without the lateral thruster
    sway goes too. The automatic ω gives M ω² × 1 m = the DOF's reach in its weaker direction (REACH_SHARE)."""
    T = thrust_configuration(PARAMS)
    u_min, u_max = force_bounds(PARAMS)
    assert independently_actuated(T, u_min, u_max).tolist() == [True, True, True, True, False, True]
    u_min_l, u_max_l = force_bounds(PARAMS, failed=("lateral",))
    assert independently_actuated(T, u_min_l, u_max_l).tolist() == [True, False, True, True, False, True]
    cfg = PIDConfig().for_vessel(PARAMS, {}, None, 0.05)
    lo, hi = dof_reach(T, u_min, u_max)
    reach = np.minimum(-lo, hi)
    M = np.diag(np.array(PARAMS.M))
    assert np.allclose(M * cfg.omega ** 2, reach, rtol=1e-12)
    # surge reach in reverse: the port/starboard pair, 2 × (1450/98)² N × cos 10°
    assert -lo[0] == pytest.approx(2 * (1450 / 98) ** 2 * np.cos(np.radians(10)), rel=1e-12)


def test_effort_metric_against_a_hand_computed_sum():
    """Σ_j ∫|u_j| dt with row k's force over [t_k, t_k+1); the last row's period is not flown."""
    cols = ["t", "tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N", "u_a", "u_b", "rpm_a", "rpm_b", "u_d"]
    t = [0.0, 0.1, 0.3, 0.4]
    u = [[10.0, -5.0], [-20.0, 0.0], [3.0, 4.0], [1e6, 1e6]]  # the last row never acts
    tau = [[1.0, -2.0, 0.5, 0.1, 0.0, -0.2], [0, 0, -1.0, 0, 0, 0], [2.0, 0, 0, 0, 0.3, 0], [9e9] * 6]
    data = np.array([[t[k], *tau[k], *u[k], 0.0, 0.0, 7.0] for k in range(4)])
    m = effort_metrics(data, cols)
    # hand sums: thruster a 10·0.1 + 20·0.2 + 3·0.1 = 5.3 N·s, b 5·0.1 + 0 + 4·0.1 = 0.9 N·s
    assert m["thrust_effort_by_thruster_Ns"] == pytest.approx({"a": 5.3, "b": 0.9}, abs=1e-12)
    assert m["thrust_effort_Ns"] == pytest.approx(6.2, abs=1e-12)
    assert m["mean_thrust_N"] == pytest.approx(6.2 / 0.4, abs=1e-12)
    assert m["force_effort_Ns"] == pytest.approx(3.5 * 0.1 + 1.0 * 0.2 + 2.0 * 0.1, abs=1e-12)
    assert m["moment_effort_Nms"] == pytest.approx(0.3 * 0.1 + 0.3 * 0.1, abs=1e-12)
    data[:, 7:9] = np.nan  # generalised actuation: no thrusters, so no thruster figures (τ's still)
    m = effort_metrics(data, cols)
    assert "thrust_effort_Ns" not in m and "mean_thrust_N" not in m and m["force_effort_Ns"] > 0
