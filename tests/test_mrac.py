"""MRAC (thesis ch. 3): computed-torque limit, the sign of the adaptation law, the dead-zone.

References: the analytic solution of the error dynamics (3.9) (with the sign of the gains as in
minerva-notes.md), Lyapunov reasoning for the sign of (3.5), and the drift-rate estimate
Γ(K_p·λ₀·σ_p² + K_d·σ_v²) of minerva-notes.md for noise without a dead-zone.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rovctl.config import Table
from rovctl.errors import InputError
from rovctl.vessel.integrators import rk4_step
from rovctl.control.mrac import MRAC, MRACConfig, load_theta_file, save_theta_file
from rovctl.vessel.model import rotation


def _cfg(**kw):
    base = {"K_p": 1.0, "K_d": 2.0, "lambda_0": 1.0, "Gamma": 0.0, "dead_zone": 0.0}
    base.update(kw)
    return MRACConfig.from_table(Table(base, "test.toml", "controller.mrac"))


def _ref(eta_d, eta_dot_d=None, eta_ddot_d=None):
    z = np.zeros(6)
    return SimpleNamespace(eta_d=np.asarray(eta_d, float), eta_dot_d=z if eta_dot_d is None else eta_dot_d,
                           eta_ddot_d=z if eta_ddot_d is None else eta_ddot_d, nu_d=z)


def _closed_loop(model, ctrl, x0, ref_fn, T, dt, theta_plant=None):
    """Controller and thesis-model plant at the same rate dt (RK4 with 4 substeps), τ held."""
    step = rk4_step(model.dynamics_theta, dt, n_substeps=4)
    th = model.theta_nominal if theta_plant is None else theta_plant
    x = np.array(x0, float)
    X = [x]
    for k in range(int(round(T / dt))):
        tau = ctrl.step(k * dt, x, ref_fn(k * dt))
        x = np.array(step(x, tau, th)).ravel()
        X.append(x)
    return np.array(X)


def test_exact_computed_torque_follows_the_error_dynamics(model):
    """θ̂ = θ, Γ = 0, no disturbance beyond the model's own: η̃̈ + K_d η̃̇ + K_p η̃ = 0 in every DOF.

    With K_p = 1, K_d = 2 (critically damped) and η̃(0) = e₀, η̃̇(0) = 0 the analytic solution is
    η̃(t) = e₀(1 + t)e^(−t). The controller samples at 1 kHz with a zero-order hold, so the
    discrete loop differs from the continuous one by O(dt) relative: tolerance 2e-3 of |e₀|.
    """
    dt = 1e-3
    ctrl = MRAC(model, _cfg(), dt)
    eta_d = np.array([10.0, 0.0, 10.0, 0.0, 0.0, 0.7])
    e0 = np.array([0.3, -0.2, 0.25, 0.05, -0.04, 0.1])
    x0 = np.concatenate([eta_d + e0, np.zeros(6)])
    X = _closed_loop(model, ctrl, x0, lambda t: _ref(eta_d), 4.0, dt)
    t = np.arange(X.shape[0]) * dt
    analytic = e0[None, :] * ((1 + t) * np.exp(-t))[:, None]
    err = X[:, :6] - eta_d
    assert np.max(np.abs(err - analytic) / np.abs(e0)) < 2e-3
    # no adaptation: θ̂ stays exactly θ
    assert np.array_equal(ctrl.theta_hat, model.theta_nominal)


def test_native_and_casadi_paths_agree(model):
    """The ctypes-compiled step and the CasADi VM evaluate the same Function (1e-10 relative)."""
    cfg = _cfg(K_p=[100, 100, 50, 50, 50, 100], K_d=[20, 20, 20, 1, 1, 10], lambda_0=10.0, Gamma=0.5)
    a, b = MRAC(model, cfg, 0.01, native=True), MRAC(model, cfg, 0.01, native=False)
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = np.concatenate([rng.normal(0, 1, 3) + 10, rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 6)])
        ref = _ref(rng.normal(10, 1, 6) * [1, 1, 1, 0, 0, 0.1], rng.normal(0, 0.1, 6), rng.normal(0, 0.05, 6))
        ta, tb = a.step(0.0, x, ref), b.step(0.0, x, ref)
        np.testing.assert_allclose(ta, tb, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(a.theta_hat, b.theta_hat, rtol=1e-10, atol=1e-12)


def _tracking_error(model, sign):
    """RMS position error over the last 20 s of a 60 s sinusoidal track, θ̂₀ 30 % off, Γ sign flipped."""
    dt = 0.01
    ctrl = MRAC(model, _cfg(K_p=4.0, K_d=4.0, lambda_0=2.0, Gamma=0.5), dt,
                theta_hat0=0.7 * np.asarray(model.theta_nominal))
    ctrl.gamma = sign * ctrl.gamma
    ctrl._bind_constants()
    w = 0.3

    def ref(t):
        s, c = np.sin(w * t), np.cos(w * t)
        amp = np.array([2.0, 2.0, 1.0, 0.0, 0.0, 0.5])
        base = np.array([10.0, 0.0, 10.0, 0.0, 0.0, 0.7])
        return _ref(base + amp * s, amp * w * c, -amp * w * w * s)

    X = _closed_loop(model, ctrl, np.concatenate([[10.0, 0.0, 10.0, 0, 0, 0.7], np.zeros(6)]), ref, 60.0, dt)
    t = np.arange(X.shape[0]) * dt
    late = t > 40
    e = np.array([X[i, :3] - ref(ti).eta_d[:3] for i, ti in enumerate(t) if late[i]])
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))), ctrl


def test_adaptation_sign_is_the_stable_one(model):
    """θ̂̇ = −ΓΦᵀJ⁻¹s cancels the cross term of the Lyapunov function; the + sign feeds it.

    From a 30 % wrong θ̂₀ the − law must track better than without adaptation would allow and
    far better than the + law (which the notes' reference implementation saw diverge): at least
    a factor 3 between them.
    """
    e_minus, c_minus = _tracking_error(model, +1.0)  # gamma as configured: the thesis's − sign
    e_plus, _ = _tracking_error(model, -1.0)
    assert np.isfinite(e_minus)
    assert (not np.isfinite(e_plus)) or e_plus > 3 * e_minus
    assert not np.array_equal(c_minus.theta_hat, 0.7 * np.asarray(model.theta_nominal))


def _noisy_hover(model, dead_zone, T=200.0, dt=0.05, seed=3):
    """Station keeping on noisy measurements (σ_p = 0.05 m, σ_angle = 0.01 rad, σ_v = 0.01)."""
    ctrl = MRAC(model, _cfg(K_p=1.0, K_d=2.0, lambda_0=1.0, Gamma=0.5, dead_zone=dead_zone), dt)
    step = rk4_step(model.dynamics, dt, n_substeps=2)
    rng = np.random.default_rng(seed)
    sigma = np.array([0.05, 0.05, 0.05, 0.01, 0.01, 0.01] + [0.01] * 6)
    eta_d = np.array([10.0, 0.0, 10.0, 0.0, 0.0, 0.7])
    x = np.concatenate([eta_d, np.zeros(6)])
    ref = _ref(eta_d)
    for k in range(int(T / dt)):
        tau = ctrl.step(k * dt, x + sigma * rng.standard_normal(12), ref)
        x = np.array(step(x, tau)).ravel()
    return ctrl


def test_dead_zone_stops_noise_drift(model):
    """Without a dead-zone, noise alone makes the mass estimate drift upwards (the thesis's remark
    that noise destabilised the loop; notes: rate ≈ Γ(K_p·λ₀·σ_p² + K_d·σ_v²) per DOF); with a
    dead-zone above the noise level of ‖s‖ (here ≈ 0.15) θ̂ does not move at all.
    """
    drift = _noisy_hover(model, dead_zone=0.0)
    i = model.theta_index("M_11")
    rate = (drift.theta_hat[i] - model.theta_nominal[i]) / 200.0
    predicted = 0.5 * (1.0 * 1.0 * 0.05 ** 2 + 2.0 * 0.01 ** 2)
    # the estimate is a scaling argument (white noise, small-error linearisation): same sign and
    # within a factor 3
    assert predicted / 3 < rate < 3 * predicted
    held = _noisy_hover(model, dead_zone=0.5)
    assert np.array_equal(held.theta_hat, model.theta_nominal)


def test_projection_keeps_theta_in_its_box(model):
    cfg = _cfg(Gamma=50.0, projection=True, projection_fraction=0.1, projection_floor=1.0)
    ctrl = MRAC(model, cfg, 0.05)
    eta_d = np.array([10.0, 0.0, 10.0, 0.0, 0.0, 0.7])
    x = np.concatenate([eta_d + 2.0, np.ones(6)])
    for _ in range(50):
        ctrl.step(0.0, x, _ref(eta_d))
    assert np.all(ctrl.theta_hat <= ctrl.theta_max) and np.all(ctrl.theta_hat >= ctrl.theta_min)
    assert np.any(ctrl.theta_hat == ctrl.theta_max) or np.any(ctrl.theta_hat == ctrl.theta_min)


def test_theta_file_round_trip(tmp_path, model):
    th = np.asarray(model.theta_nominal) * 1.1 + 0.5
    path = save_theta_file(tmp_path / "theta.toml", model, th, note="test")
    np.testing.assert_array_equal(load_theta_file(path, model), th)
    bad = tmp_path / "bad.toml"
    bad.write_text("[theta]\nM_99 = 1.0\n")
    with pytest.raises(InputError, match="theta.M_99"):
        load_theta_file(bad, model)


def test_unknown_mrac_key_is_an_error():
    with pytest.raises(InputError, match=r"controller\.mrac\.K_i"):
        _cfg(K_i=1.0)
    with pytest.raises(InputError, match=r"controller\.mrac\.K_p"):
        MRACConfig.from_table(Table({"K_p": [1, 2], "K_d": 1, "lambda_0": 1}, "t.toml", "controller.mrac"))


def _circuit_with_ned_force(model, frame, f_n, T=120.0, dt=0.1):
    """A closed circuit (radius 3 m, one lap per 60 s, heading along the path, so ψ turns through 2π per
    lap) flown by the MRAC against a constant NED force f_n on the thesis-model plant, whose θ is the
    controller's own but for w = 0. Only ŵ adapts; returns ŵ and the horizontal position error per sample."""
    cfg = _cfg(Gamma={"M": 0.0, "D_l": 0.0, "D_q": 0.0, "K_cd": 0.0, "restoring": 0.0, "w": 50.0},
               adapt=["w"], disturbance_frame=frame)
    th = np.array(model.theta_nominal)
    iw = model.theta_index("w_1")
    th[iw:iw + 6] = 0.0
    ctrl = MRAC(model, cfg, dt, theta_hat0=th, native=False)
    step = rk4_step(model.dynamics_theta, dt, n_substeps=2)
    r, om, centre = 3.0, 2 * np.pi / 60.0, np.array([10.0, 0.0, 10.0])

    def ref(t):
        a = om * t
        return _ref([centre[0] + r * np.sin(a), centre[1] - r * np.cos(a), centre[2], 0.0, 0.0, a],
                    np.array([r * om * np.cos(a), r * om * np.sin(a), 0, 0, 0, om]),
                    np.array([-r * om * om * np.sin(a), r * om * om * np.cos(a), 0, 0, 0, 0]))

    x = np.concatenate([ref(0.0).eta_d, [r * om, 0, 0, 0, 0, om]])
    w_hat, err = [], []
    for k in range(int(round(T / dt))):
        tau = ctrl.step(k * dt, x, ref(k * dt))
        # the force on the plant: f_n resolved in the body, w = Rᵀ(Θ) f_n (Fossen 2011 eq. 2.18)
        disturbance = np.concatenate([rotation(x[3:6]).T @ f_n, np.zeros(3)])
        x = np.array(step(x, tau + disturbance, th)).ravel()
        w_hat.append(ctrl.theta_hat[iw:iw + 6].copy())
        err.append(x[0:2] - ref((k + 1) * dt).eta_d[0:2])
    return np.array(w_hat), np.array(err)


def test_ned_disturbance_estimate_converges_to_the_applied_force_around_a_circuit(model):
    """disturbance_frame = "ned": ŵ_1…3 estimate the NED force itself, which is constant, so around a closed
    circuit they converge to the applied force (the truth) and stay there while the heading turns; the
    thesis's body-frame ŵ must instead follow Rᵀ(ψ) f_n, a vector turning once per lap, so it rotates and
    lags, and the lag is a tracking error.

    Reference: the applied f_n = (30, −20, 0) N. The model is otherwise exact, so the NED estimate's error
    over the second lap is only the tail of its transient: 0.5 % of |f_n| (measured 0.09 N of 36 N, a
    factor 2 of margin). The body estimate must rotate: each horizontal component's standard deviation
    over the lap is that of a vector of length ≈ |f_n| turning once, |f_n|/√2 ≈ 25 N; more than 10 N is
    asked (measured 19 N, the lag shrinks its amplitude). The position error with the NED estimate is at
    least 20 times smaller (measured 3e-4 against 0.056 m).
    """
    f_n = np.array([30.0, -20.0, 0.0])
    lap = slice(-600, None)  # the second lap (60 s at dt = 0.1 s)
    w_ned, e_ned = _circuit_with_ned_force(model, "ned", f_n)
    w_body, e_body = _circuit_with_ned_force(model, "body", f_n)
    assert np.max(np.abs(w_ned[lap, 0:3] - f_n)) < 0.005 * np.linalg.norm(f_n)
    assert np.all(np.std(w_body[lap, 0:2], axis=0) > 10.0)
    rms_ned = np.sqrt(np.mean(np.sum(e_ned[lap] ** 2, axis=1)))
    rms_body = np.sqrt(np.mean(np.sum(e_body[lap] ** 2, axis=1)))
    assert rms_ned < rms_body / 20


def test_disturbance_frame_is_checked_and_body_is_the_thesis(model):
    """The thesis's body frame is the default; an unknown frame is a one-line error naming the key. At
    ψ = 0 and φ = θ = 0, R = I, so both frames give the same τ to rounding."""
    assert _cfg().disturbance_frame == "body"
    with pytest.raises(InputError, match=r"controller\.mrac\.disturbance_frame"):
        _cfg(disturbance_frame="earth")
    th = np.array(model.theta_nominal)
    a = MRAC(model, _cfg(), 0.05, theta_hat0=th, native=False)
    b = MRAC(model, _cfg(disturbance_frame="ned"), 0.05, theta_hat0=th, native=False)
    x = np.concatenate([[10.0, 0.0, 10.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]])
    ref = _ref([10.5, 0.2, 10.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(a.step(0.0, x, ref), b.step(0.0, x, ref), rtol=1e-12, atol=1e-12)
