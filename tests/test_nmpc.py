"""Tests of rovctl.control.nmpc: configuration, LQR agreement near hover, bounds, RTI vs IPOPT, fallback.

References: the LQR of the linearised model computed here with scipy (expm, solve_discrete_are),
IPOPT run to convergence on the same NLP, the force bounds themselves, and the rotation symmetry
of the problem. No compiled code is used (``compile = false``), so no test waits for gcc.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rovctl.errors import InputError
from rovctl.control.nmpc import NMPCConfig, NMPCController
from rovctl.vessel.thrusters import force_bounds, thrust_configuration

from conftest import ROOT


class Ref(NamedTuple):
    """The fields of rovctl.guidance's Reference that the NMPC reads."""

    eta_d: np.ndarray
    eta_dot_d: np.ndarray
    eta_ddot_d: np.ndarray
    nu_d: np.ndarray


def hold(eta) -> Ref:
    z = np.zeros(6)
    return Ref(np.asarray(eta, float), z, z, z)


# an analytic hover equilibrium of the thesis model with all thrusters off: at
# η = (−10, 5, −0.5, 0, 0, ψ) the cable anti-spring K_cd η = (100, −50, 5) N cancels
# w = (100, −50, 0) N and the net buoyancy W − B = 5 N (thesis (2.2), §4.2.1)
ETA_E = np.array([-10.0, 5.0, -0.5, 0.0, 0.0, 0.3])
X_E = np.concatenate([ETA_E, np.zeros(6)])

# QP tolerance 1e-7 (relative, see NMPCConfig.qp_tol; HPIPM's "speed" mode cannot always reach
# 1e-8 at saturated QPs) so that the comparisons below are not limited by the default 1e-6
BASE = NMPCConfig(compile=False, rate_limit=None, qp_tol=1e-7)


@pytest.fixture(scope="module")
def T(params):
    return thrust_configuration(params)


# ------------------------------------------------------------------------------------------
# configuration


def test_default_file_loads_with_the_issue_numbers():
    cfg = NMPCConfig.from_file(ROOT / "mpc" / "default.toml")
    assert (cfg.N, cfg.dt, cfg.solver, cfg.qp_solver) == (20, 0.1, "rti", "hpipm")
    assert len(cfg.q_eta) == 6 and len(cfg.q_nu) == 6 and len(cfg.r_effort) == 5


def test_unknown_key_names_file_and_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[horizon]\nN = 10\nhorizon_length = 3\n")
    with pytest.raises(InputError) as exc:
        NMPCConfig.from_file(path)
    assert str(path) in str(exc.value) and "horizon.horizon_length" in str(exc.value)
    assert exc.value.source == str(path) and exc.value.key == "horizon.horizon_length"
    with pytest.raises(InputError, match="solver.method"):
        NMPCConfig.from_dict({"solver": {"method": "magic"}}, "x.toml")
    with pytest.raises(InputError, match="weights.eta"):
        NMPCConfig.from_dict({"weights": {"eta": [1.0, 2.0]}}, "x.toml")
    with pytest.raises(InputError, match="bogus"):
        NMPCConfig.from_dict({"bogus": {}}, "x.toml")


# ------------------------------------------------------------------------------------------
# near hover the NMPC is the LQR of the linearised model


def lqr_gain(model, T, cfg):
    """Infinite-horizon discrete LQR of the model linearised at X_E, exact ZOH at dt (scipy)."""
    A, B = model.linearize(X_E, np.zeros(6))
    Bu = B @ T
    n, m = Bu.shape
    E = np.zeros((n + m, n + m))
    E[:n, :n], E[:n, n:] = A, Bu
    Ed = scipy.linalg.expm(E * cfg.dt)
    Phi, Gam = Ed[:n, :n], Ed[:n, n:]
    Q = np.diag(np.concatenate([cfg.q_eta, cfg.q_nu]))
    R = np.diag(cfg.r_effort)
    P = scipy.linalg.solve_discrete_are(Phi, Gam, Q, R)
    return np.linalg.solve(R + Gam.T @ P @ Gam, Gam.T @ P @ Phi)


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_first_move_matches_lqr_near_hover(model, T, solver):
    # the equilibrium is an equilibrium (ẋ = 0 with u = 0): the premise of the comparison
    assert np.abs(np.array(model.dynamics(X_E, np.zeros(6)))).max() < 1e-12
    cfg = BASE.replace(solver=solver, r_rate=(0.0,) * 5, terminal="dare", tol=1e-12)
    ctrl = NMPCController(model, cfg, linearization=(X_E, np.zeros(5)))
    K = lqr_gain(model, T, cfg)
    rng = np.random.default_rng(4)
    d0 = rng.normal(size=12) * np.r_[[2e-3] * 3, [1e-3] * 3, [1e-3] * 6]
    for scale in (1e-2, 1e-3):
        dx = scale * d0
        ctrl.reset()
        u = ctrl.step(0.0, X_E + dx, hold(ETA_E))
        u_lqr = -K @ dx
        assert not ctrl.info["failed"]
        # small enough that no bound is active: this is the unconstrained regime
        assert np.all(np.abs(u_lqr) < 0.2 * np.minimum(-ctrl.u_min, ctrl.u_max))
        # The finite horizon with the DARE terminal cost is the LQR exactly for the linear model.
        # What is left is first order in the deviation: the quadratic damping D_q|ν|ν against
        # D_l ν (measured 2e-3 relative at |δx| ~ 1e-3, 2e-5 at 1e-5, 2e-6 at 1e-6), plus RK4 vs
        # the exact ZOH map (~(|λ|dt)⁵/120 ≈ 1e-7). Without the terminal cost the error is ≈ 9e-3,
        # so the bound below also checks that P is the DARE's.
        assert np.linalg.norm(u - u_lqr) <= 2e-2 * scale * np.linalg.norm(u_lqr)


# ------------------------------------------------------------------------------------------
# bounds


def test_saturating_demand_stays_within_bounds_and_reports_it(model, params):
    # 30 m and 2 rad away: the LQR would ask for kilonewtons; the NMPC must stay at the bounds
    ctrl = NMPCController(model, BASE)
    u_min, u_max = force_bounds(params)
    x = np.zeros(12)
    ref = hold([30.0, -20.0, 15.0, 0.0, 0.0, 2.0])
    n_at = n_solved = 0
    for k in range(10):
        u = ctrl.step(0.1 * k, x, ref)
        assert np.all(u >= u_min) and np.all(u <= u_max)  # exactly, solved or fallen back
        if not ctrl.info["failed"]:
            n_solved += 1
            n_at += ctrl.info["at_bound"] > 0
            # the planned inputs over the whole horizon respect the bounds (QP tolerance)
            assert np.all(ctrl.plan_u >= u_min - 1e-6) and np.all(ctrl.plan_u <= u_max + 1e-6)
        x = np.array(ctrl.F(x, u, np.zeros(6))).ravel()
    # HPIPM may stall at such demands (then the fallback acts, see the fallback test); the checks
    # above must have seen real solutions, and the demand beyond saturation puts each of them at
    # a bound
    assert n_solved >= 5
    assert n_at == n_solved


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_failed_thruster_gives_zero_force_also_mid_run(model, params, solver):
    ctrl = NMPCController(model, BASE.replace(solver=solver), failed=("lateral",))
    x = np.zeros(12)
    ref = hold([3.0, 4.0, 1.0, 0.0, 0.0, 0.5])  # asks for sway, which the lateral thruster gives
    for k in range(4):
        u = ctrl.step(0.1 * k, x, ref)
        assert u[0] == 0.0
        x = np.array(ctrl.F(x, u, np.zeros(6))).ravel()
    ctrl.set_failed(("lateral", "port"))  # a second fault injected mid-run
    lo, hi = force_bounds(params, ("lateral", "port"))
    for k in range(4, 8):
        u = ctrl.step(0.1 * k, x, ref)
        assert not ctrl.info["failed"]
        assert u[0] == 0.0 and u[3] == 0.0
        assert np.all(u >= lo) and np.all(u <= hi)
        x = np.array(ctrl.F(x, u, np.zeros(6))).ravel()


@pytest.fixture(scope="module")
def shared_rti(model):
    return NMPCController(model, BASE.replace(N=10))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(offset=st.lists(st.floats(-50.0, 50.0), min_size=4, max_size=4),
       failed=st.sets(st.sampled_from(["lateral", "vertical_1", "vertical_2", "port", "starboard"]), max_size=2),
       speed=st.floats(0.0, 1.0))
def test_commands_never_leave_the_bounds(shared_rti, params, offset, failed, speed):
    """Any reference (up to 50 m / 50 rad away, moving up to 1 m/s), any one or two failed thrusters."""
    ctrl = shared_rti
    ctrl.set_failed(tuple(failed))
    ctrl.reset()
    lo, hi = force_bounds(params, tuple(failed))
    eta = np.array([offset[0], offset[1], offset[2] / 5, 0.0, 0.0, offset[3]])
    vel = np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0])
    x = np.zeros(12)
    for k in range(3):
        u = ctrl.step(0.1 * k, x, Ref(eta, vel, np.zeros(6), vel))
        assert np.all(u >= lo) and np.all(u <= hi)  # exactly, also when a solve fails
        x = np.array(ctrl.F(x, u, np.zeros(6))).ravel()
    ctrl.set_failed(())


def test_rate_limits_hold_over_the_horizon_and_in_closed_loop(model):
    rho = np.full(5, 200.0)  # N/s, i.e. at most 20 N per 0.1 s sample
    cfg = BASE.replace(rate_on="horizon", rate_limit=tuple(rho))
    ctrl = NMPCController(model, cfg)
    x, u_prev = np.zeros(12), np.zeros(5)
    ref = hold([5.0, -3.0, 2.0, 0.0, 0.0, 1.0])
    for k in range(8):
        u = ctrl.step(0.1 * k, x, ref)
        # the constraint itself is the reference; 1e-6 N is the QP's feasibility tolerance
        assert np.all(np.abs(u - u_prev) <= rho * cfg.dt + 1e-6)
        assert np.all(np.abs(np.diff(ctrl.plan_u, axis=0)) <= rho * cfg.dt + 1e-6)
        u_prev = u
        x = np.array(ctrl.F(x, u, np.zeros(6))).ravel()


# ------------------------------------------------------------------------------------------
# RTI vs IPOPT


@pytest.mark.parametrize("rate_on", ["first", "horizon"])
def test_rti_iterations_converge_to_ipopt(model, rate_on):
    """Gauss–Newton SQP iterations (the RTI's QP, repeated on one problem) reach IPOPT's optimum."""
    cfg = BASE.replace(N=10, rate_on=rate_on)
    x0 = np.concatenate([[1.0, -0.8, 0.5, 0.0, 0.0, 0.4], [0.1, 0.0, 0.0, 0.0, 0.0, 0.05]])
    ref = Ref(np.array([0.0, 0.0, 0.0, 0.0, 0.0, -0.2]), np.array([0.2, 0.1, 0.0, 0.0, 0.0, 0.02]),
              np.zeros(6), np.array([0.2, 0.1, 0.0, 0.0, 0.0, 0.02]))
    ipopt = NMPCController(model, cfg.replace(solver="ipopt", max_iter=500, tol=1e-12))
    u_ref = ipopt.step(0.0, x0, ref)
    J_ref = ipopt.info["cost"]
    errors = []
    for iters in (1, 3, 10):
        rti = NMPCController(model, cfg.replace(solver="rti", max_iter=iters))
        u = rti.step(0.0, x0, ref)
        assert not rti.info["failed"] and rti.info["iterations"] == iters
        errors.append(np.linalg.norm(u - u_ref) / np.linalg.norm(u_ref))
        if iters == 10:
            # near the optimum the costs agree to 1e-6 relative (J's error is second order in the
            # remaining step, HPIPM's tolerance is 1e-6) and the plans to 1e-4 (m, rad, m/s)
            assert rti.info["cost"] == pytest.approx(J_ref, rel=1e-6)
            np.testing.assert_allclose(rti.plan_x, ipopt.plan_x, atol=1e-4)
    # one RTI from a cold start (state held, u = 0) is within 15 % here; iterating converges at
    # the linear rate of Gauss–Newton, which neglects the constraints' curvature (measured ≈ 0.4
    # per iteration on this problem: 8 %, 1.5 %, 4e-5 after 1, 3, 10 iterations)
    assert errors[0] < 0.15
    assert errors[1] < 0.5 * errors[0]
    assert errors[2] < 1e-3


def test_sqpmethod_variant_equals_the_hand_built_rti(model):
    """CasADi's sqpmethod with the same Gauss–Newton Hessian, one iteration, is the same step."""
    x0 = np.concatenate([[0.6, 0.3, -0.2, 0.0, 0.0, 0.3], np.zeros(6)])
    ref = hold(np.zeros(6))
    a = NMPCController(model, BASE.replace(N=10, solver="rti", max_iter=1))
    b = NMPCController(model, BASE.replace(N=10, solver="sqp", max_iter=1))
    ua, ub = a.step(0.0, x0, ref), b.step(0.0, x0, ref)
    assert not b.info["failed"]
    # both solve the same QP with HPIPM (tolerance 1e-7; on ~100 N forces that is ≲ 1e-5 N): 1e-4 N
    np.testing.assert_allclose(ua, ub, atol=1e-4)


def test_prediction_with_theta_uses_dynamics_theta(model):
    """θ = nominal through ``dynamics_theta`` gives the same command as ``dynamics`` (two routes
    through the model); a heavier θ (M × 1.3) gives a different one, so θ does reach the plan."""
    x0 = np.concatenate([[0.6, -0.4, 0.3, 0.0, 0.0, 0.2], np.zeros(6)])
    ref = hold(np.zeros(6))
    cfg = BASE.replace(N=10)
    u0 = NMPCController(model, cfg).step(0.0, x0, ref)
    u1 = NMPCController(model, cfg, theta=model.theta_nominal).step(0.0, x0, ref)
    np.testing.assert_allclose(u1, u0, atol=1e-6)  # same QP up to rounding (M⁻¹ numeric vs solve)
    heavy = np.array(model.theta_nominal)
    heavy[:21] *= 1.3
    u2 = NMPCController(model, cfg, theta=heavy).step(0.0, x0, ref)
    assert np.linalg.norm(u2 - u0) > 1.0


def _target_function(ctrl):
    """The stage target (η_s, ν_s, u_r) of the controller as a Function of its parameter vector."""
    import casadi as ca

    ps = ctrl._pslices
    p = ca.SX.sym("p", ctrl._np)
    Tp = ca.reshape(p[ps["T_pinv"]], ctrl.nu, 6)
    out = ctrl._steady_target(p[ps["eta_d"]], p[ps["nu_d"]], ctrl._d_used(p), p[3:5], Tp, p[ps["u_min"]],
                              p[ps["u_max"]], p[ps["underactuated"]])
    return ca.Function("target", [p], list(out))


def test_target_uses_the_prediction_models_theta(model):
    """The thrust target u_r is the steady state of the *prediction* model (its θ), not of the
    vessel file's nominal θ. Reference: translation invariance — with the cable spring K_cd = 0
    nothing in the model depends on the position, so u_r at (20, 5, 30) m equals u_r at the origin
    (to rounding, 1e-9 N). With the file's K_cd = −10 N/m the two differ by the spring's
    ≈ 10 N/m × 30 m = 300 N, which the survey's NMPC was fed before issue #11's fix."""
    theta = np.array(model.theta_nominal)
    names = list(model.theta_names)
    for n in ("K_cd_1", "K_cd_2", "K_cd_3"):
        theta[names.index(n)] = 0.0
    nu_d = np.array([0.3, 0.0, 0.05, 0.0, 0.0, 0.0])
    near, far = np.zeros(6), np.array([20.0, 5.0, 30.0, 0.0, 0.0, 0.0])
    for th, same in ((theta, True), (None, False)):
        ctrl = NMPCController(model, BASE.replace(N=2), theta=th)
        f = _target_function(ctrl)
        u = [np.array(f(ctrl._parameters(np.concatenate([eta, nu_d]), Ref(eta, np.zeros(6), np.zeros(6), nu_d)))[2]).ravel()
             for eta in (near, far)]
        if same:
            np.testing.assert_allclose(u[1], u[0], atol=1e-9)
        else:
            assert np.linalg.norm(ctrl.T @ (u[1] - u[0])) > 100.0  # the nominal file's spring at 30 m


# ------------------------------------------------------------------------------------------
# heading wrap


def test_heading_error_is_wrapped(params):
    """A 0.1 rad heading error across ±π gives the same command as the same error near 0.

    With equal x/y weights the problem is symmetric under a rotation of the whole scene by π about
    z, except for the thesis's cable spring K_cd(η − η_cd), an NED offset acting in the body-frame
    equation (measured: it alone makes a 0.04 N difference). Without it the two problems are the
    same problem, so the commands must agree to the QP tolerance.
    """
    from rovctl import VesselModel

    model = VesselModel(params.replace(K_cd=np.zeros(6)))
    a = NMPCController(model, BASE.replace(N=10))
    b = NMPCController(model, BASE.replace(N=10))
    xa = np.zeros(12)
    xa[5] = -np.pi + 0.05
    xb = np.zeros(12)
    xb[5] = 0.05  # the same scene rotated by −π
    ua = a.step(0.0, xa, hold([0, 0, 0, 0, 0, np.pi - 0.05]))
    ub = b.step(0.0, xb, hold([0, 0, 0, 0, 0, -0.05]))
    assert abs(ua[3] - ua[4]) > 1.0  # a real yaw command (differential surge thrust)
    np.testing.assert_allclose(ua, ub, atol=1e-4)  # measured 5e-9; HPIPM tolerance 1e-6


# ------------------------------------------------------------------------------------------
# fallback


def test_solver_failure_falls_back_to_the_shifted_plan(model, caplog, monkeypatch):
    from rovctl.control import nmpc

    # the fallback itself: no retry in HPIPM's robust mode (its own test below)
    monkeypatch.setattr(nmpc, "RETRY_ROBUST", False)
    ctrl = NMPCController(model, BASE)
    x = np.concatenate([[0.5, 0.0, 0.2, 0.0, 0.0, 0.1], np.zeros(6)])
    ref = hold(np.zeros(6))
    ctrl.step(0.0, x, ref)
    planned_next = ctrl.plan_u[1].copy()

    class Failing:
        """Stands in for the QP solver and reports a failed solve."""

        def __call__(self, **kwargs):
            return {"x": np.full(ctrl.L.nw, np.nan), "cost": np.nan}

        def stats(self):
            return {"success": False, "return_status": "MAX_ITER"}

    good = ctrl._solver
    monkeypatch.setattr(ctrl, "_solver", Failing())
    with caplog.at_level(logging.WARNING, logger="rovctl.control.nmpc"):
        u = ctrl.step(0.1, x, ref)
    assert ctrl.info["failed"] and "MAX_ITER" in ctrl.info["status"]
    assert any("shifted previous solution" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(u, planned_next)  # the previous plan, one step on
    # a non-finite measurement is caught the same way, before any solver is called
    monkeypatch.setattr(ctrl, "_solver", good)
    u2 = ctrl.step(0.2, np.full(12, np.nan), ref)
    assert ctrl.info["failed"] and np.all(np.isfinite(u2))
    assert np.all(u2 >= ctrl.u_min) and np.all(u2 <= ctrl.u_max)
    # and the loop goes on: the next good sample solves normally
    ctrl.step(0.3, x, ref)
    assert not ctrl.info["failed"] and ctrl.n_failures == 2


# ------------------------------------------------------------------------------------------
# offset-free tracking (Pannocchia & Rawlings 2003): the disturbance model


def _fly(model, ctrl, theta_plant, d_true, x0, ref_at, n):
    """Closed loop of ``ctrl`` on the model's RK4 plant (θ_plant, constant body force d_true)."""
    from rovctl.vessel.integrators import rk4_step

    plant = rk4_step(model.dynamics_env, ctrl.config.dt, 4)
    x = np.asarray(x0, float)
    for k in range(n):
        u = ctrl.step(k * ctrl.config.dt, x, ref_at(k * ctrl.config.dt))
        assert not ctrl.info["failed"]
        x = np.array(plant(x, ctrl.T @ u, theta_plant, np.zeros(3), d_true)).ravel()
    return x


def test_constant_force_offset_is_the_lqr_one_without_and_zero_with_the_disturbance_model(model, T):
    """Station keeping at the hover equilibrium X_E against a constant body force τ_d.

    Without a disturbance model the NMPC is the LQR of the linearisation (DARE terminal cost, no
    rate term): its steady state is the analytic x_ss = (I − Φ + ΓK)⁻¹ Γ_d τ_d of that LQR
    (Γ_d the ZOH of ∂ẋ/∂τ). With the force estimate the offset must vanish."""
    tau_d = np.array([12.0, -8.0, 6.0, 0.0, 0.0, 3.0])  # N, N·m: small, so the loop stays linear
    cfg = BASE.replace(N=10, r_rate=(0.0,) * 5, disturbance="none")
    A, B = model.linearize(X_E, np.zeros(6))
    n = A.shape[0]
    E = np.zeros((n + 6, n + 6))
    E[:n, :n], E[:n, n:] = A, B
    Ed = scipy.linalg.expm(E * cfg.dt)
    Phi, Gam_d = Ed[:n, :n], Ed[:n, n:]
    K = lqr_gain(model, T, cfg)
    x_ss = np.linalg.solve(np.eye(n) - Phi + Gam_d @ T @ K, Gam_d @ tau_d)
    assert np.linalg.norm(x_ss[:3]) > 5e-3  # the offset to be removed is millimetres to centimetres
    th = model.theta_nominal
    plain = NMPCController(model, cfg, linearization=(X_E, np.zeros(5)))
    x = _fly(model, plain, th, tau_d, X_E, lambda t: hold(ETA_E), 300)
    # after 30 s (≫ the loop's ≈ 1.4 s time constants) the loop is at its steady state; what is
    # left against the linear LQR is the model's nonlinearity at the offset pose (the restoring
    # moment's sin θ, the rotation of the thrust, ~ (offset angle)² ≈ 1e-4 relative) and the
    # QP tolerance: 2 % of the offset
    np.testing.assert_allclose(x[:6] - ETA_E, x_ss[:6], atol=2e-2 * np.abs(x_ss[:6]).max())
    free = NMPCController(model, cfg.replace(disturbance="force"), linearization=(X_E, np.zeros(5)))
    x = _fly(model, free, th, tau_d, X_E, lambda t: hold(ETA_E), 300)
    # offset-free up to the target's one Newton step for the attitude (NMPCController._steady_target):
    # the thrust that holds τ_d pitches the thesis model (weak restoring, 121.5 N·m/rad) by
    # θ_s ≈ 0.045 rad, and the step leaves an error of second order in the tilt, ≈ θ_s² ≈ 2e-3 of
    # the no-model offset (the QP's own tolerance, 1e-7 / q_pos ≈ 1e-10 m, is far below); 5e-3 of it
    offset = np.linalg.norm(x_ss[:3])
    print(f"offset without / with the disturbance model: {offset:.3e} / {np.abs(x[:3] - ETA_E[:3]).max():.3e} m")
    assert np.abs(x[:3] - ETA_E[:3]).max() < 5e-3 * offset
    assert abs(x[5] - ETA_E[5]) < 5e-3 * abs(x_ss[5])
    # and the estimate is the force: d̂ = τ_d on the DOFs the plant can hold (X, Y, Z, N)
    np.testing.assert_allclose(free.disturbance[[0, 1, 2, 5]], tau_d[[0, 1, 2, 5]], atol=1e-3)


def test_dare_with_an_unweighted_mode_at_the_unit_circle_is_solved_with_the_weight_floor():
    """The BlueROV2's underactuated terminal cost: an unweighted mode on the unit circle (λ = 1) made
    scipy's DARE fail ("eigenvalues too close to the unit circle") and the NMPC fail to build. With the
    floor, P must satisfy the Riccati equation of the floored weights, P = Q′ + ΦᵀPΦ − ΦᵀPΓ(R + ΓᵀPΓ)⁻¹ΓᵀPΦ
    (Anderson & Moore), to 1e-8 relative (a backward-stable solver's residual), and be positive definite."""
    import scipy.linalg

    from rovctl.control.nmpc import DARE_WEIGHT_FLOOR, dare_terminal_cost

    Phi = np.diag([0.9, 1.0])
    Gamma = np.array([[0.1], [0.1]])  # both modes reachable; the second, at λ = 1, carries no weight
    Q, R = np.diag([1.0, 0.0]), np.array([[0.1]])
    with pytest.raises((np.linalg.LinAlgError, ValueError)):
        scipy.linalg.solve_discrete_are(Phi, Gamma, Q, R)
    P, K = dare_terminal_cost(Phi, Gamma, Q, R)
    Qf = np.diag([1.0, DARE_WEIGHT_FLOOR])
    res = Qf + Phi.T @ P @ Phi - Phi.T @ P @ Gamma @ np.linalg.solve(R + Gamma.T @ P @ Gamma, Gamma.T @ P @ Phi) - P
    assert np.max(np.abs(res)) <= 1e-8 * np.max(np.abs(P))
    assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize("limit, failures", [(None, 0), (np.inf, 1)])
def test_the_attitude_envelope_keeps_a_campaign_start_up_solvable(monkeypatch, limit, failures):
    SAMPLE = 23  # noqa: N806 - the campaign sample
    """The robustness campaign's sample 23 (±50 % plant errors, 8 m above the depth reference, d̂ in its
    start-up transient): without a bound on the plan's roll and pitch, an RTI plan pitched to 28 rad and
    HPIPM stalled on the QP linearised along it at t = 0.8 s (found by the campaign; the parametrisation
    with np.inf shows this test fails without the bound). With PLAN_ATTITUDE_LIMIT every QP of the first
    second converges and every plan stays inside ±limit (to HPIPM's tolerance, 1e-6)."""
    from rovctl.control import nmpc
    from rovctl.mission.simulate import run_sampled
    from rovctl.studies.campaign import load_campaign, run_spec

    if limit is not None:
        monkeypatch.setattr(nmpc, "PLAN_ATTITUDE_LIMIT", limit)
    monkeypatch.setattr(nmpc, "RETRY_ROBUST", False)  # the box alone, without the retry of a failed QP
    spec = run_spec(load_campaign(ROOT / "campaigns" / "robustness.toml"), 2 * SAMPLE + 1)
    assert spec.values["controller"] == "nmpc"
    # the set-up's Python path (no C compiled): the same QPs as the compiled call, to 1e-9
    # (tests/test_nmpc_compiled.py)
    overrides = {**spec.overrides, "scenario": {"duration": 1.0},
                 "controller": {**spec.overrides["controller"], "nmpc": {"solver": {"compile": False}}}}
    peaks = []
    step = nmpc.NMPCController.step

    def recorded(self, t, x, ref):
        u = step(self, t, x, ref)
        peaks.append(float(np.max(np.abs(self.plan_x[1:, 3:5]))))
        return u

    monkeypatch.setattr(nmpc.NMPCController, "step", recorded)
    metrics = run_sampled(str(ROOT / "scenarios" / "survey.toml"), overrides, spec.seed)
    assert metrics["solver_failures"] == failures
    if limit is None:
        assert len(peaks) >= 10 and max(peaks) <= nmpc.PLAN_ATTITUDE_LIMIT + 1e-6


@pytest.mark.parametrize("retry", [True, False])
def test_a_qp_that_did_not_converge_is_solved_again_in_hpipms_robust_mode(model, monkeypatch, retry):
    """The robustness campaign's run 94 stalled HPIPM at t = 965.7 s (braking to the survey's end point, two
    thrusters at their bounds); the same QP converged in HPIPM's robust mode in 8–9 iterations. A sample whose
    first QP fails is solved once more that way before the fallback: it then applies the robust QP's plan,
    equal (to HPIPM's tolerance) to the converged first QP's plan of an unchanged controller; without the
    retry it falls back to the shifted plan and counts a failure."""
    from rovctl.control import nmpc

    monkeypatch.setattr(nmpc, "RETRY_ROBUST", retry)
    x = np.concatenate([[0.3, -0.2, 0.1, 0.0, 0.0, 0.1], np.zeros(6)])
    ref = hold(np.zeros(6))
    plain = NMPCController(model, BASE)
    plain.step(0.0, x, ref)
    u_ref = plain.step(0.1, x, ref)
    ctrl = NMPCController(model, BASE)
    ctrl.step(0.0, x, ref)
    real = ctrl._checked_solve

    def stalls(w_guess, par, robust=False):  # the first QP of the sample does not converge; the retry is real
        if robust:
            return real(w_guess, par, robust)
        raise nmpc._SolveFailure("hpipm: the compiled QP did not converge")

    monkeypatch.setattr(ctrl, "_checked_solve", stalls)
    u = ctrl.step(0.1, x, ref)
    monkeypatch.setattr(ctrl, "_checked_solve", real)
    assert ctrl.info["retried"] is retry and ctrl.info["failed"] is not retry
    assert ctrl.n_failures == (0 if retry else 1)
    if retry:
        np.testing.assert_allclose(u, u_ref, atol=1e-3)  # N; HPIPM's tolerance on a 100 N scale
