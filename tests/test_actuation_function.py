"""The actuation and environment step Functions: the allocation QP (qrqp through ca.conic) against
OSQP and an analytic box-constrained solution, the failed-thruster mask, the thruster chain's
Function, and the current's Gauss–Markov step against its stationary variance and the numpy
implementation it replaced."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from rovctl import load_vessel
from rovctl.control.allocation import SLACK_SCALE, make_allocator
from rovctl.vessel.codegen import NativeFunction, compile_functions
from rovctl.vessel.thrusters import force_bounds, thrust_configuration, thruster_step_function
from rovctl.world.environment import Current, CurrentConfig, current_step_function

MODEL = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"
PARAMS = load_vessel(MODEL)
NAMES = PARAMS.thruster_names
N_THR = len(NAMES)


def osqp_allocation(T, w, q, lo, hi, tau):
    """The second method: the same QP, min uᵀWu + sᵀQs s.t. Tu − s = τ, lo ≤ u ≤ hi, by OSQP (ADMM)
    to 1e-10 with solution polishing (the allocator's solver before the step Functions)."""
    n = T.shape[1]
    P = sp.diags(np.concatenate([2.0 * w, 2.0 * q]), format="csc")
    A = sp.bmat([[sp.csc_matrix(T), -sp.identity(6)], [sp.identity(n), None]], format="csc")
    solver = osqp.OSQP()
    solver.setup(P=sp.triu(P, format="csc"), q=np.zeros(n + 6), A=A, l=np.concatenate([tau, lo]),
                 u=np.concatenate([tau, hi]), verbose=False, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000,
                 polishing=True)
    res = solver.solve(raise_error=False)
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    return res.x[:n]


def test_conic_allocation_agrees_with_osqp():
    alloc = make_allocator(PARAMS, "qp")
    f = alloc.function
    T, w, q = alloc.T, alloc.weights, SLACK_SCALE * alloc.dof_weights
    u_min, u_max = force_bounds(PARAMS)
    rng = np.random.default_rng(13)
    worst, worst_bvls, n_sat, n_failed = 0.0, 0.0, 0, 0
    for k in range(300):
        tau = rng.normal(size=6) * rng.choice([20.0, 300.0, 1500.0])  # 1500 N: mostly saturated
        failed = np.zeros(N_THR)
        if k % 3 == 0:
            failed[rng.integers(N_THR)] = 1.0
            n_failed += 1
        u, fallback, residual, beyond = (np.array(v).ravel() for v in f(tau, np.zeros(N_THR), failed,
                                                                           np.full(N_THR, np.inf)))
        assert fallback[0] == 0.0 and beyond[0] == 0.0
        lo, hi = np.where(failed > 0, 0.0, u_min), np.where(failed > 0, 0.0, u_max)
        ref = osqp_allocation(T, w, q, lo, hi, tau)
        worst = max(worst, np.abs(u - ref).max())
        # third method, exact: the QP is the bounded least-squares problem ‖[Q½T; W½] u − [Q½τ; 0]‖²
        # over the working thrusters (BVLS, an active-set method of its own)
        on = failed == 0
        A = np.vstack([np.sqrt(q)[:, None] * T[:, on], np.diag(np.sqrt(w[on]))])
        b = np.concatenate([np.sqrt(q) * tau, np.zeros(on.sum())])
        bvls = np.zeros(N_THR)
        bvls[on] = lsq_linear(A, b, bounds=(lo[on], hi[on]), method="bvls", tol=1e-15).x
        sigma = max(np.abs(tau).max(), u_max.max(), -u_min.min())  # the QP's unit inside the Function
        worst_bvls = max(worst_bvls, np.abs(u - bvls).max() / sigma)
        n_sat += int(np.any((u >= hi - 1e-6) & (failed == 0)) or np.any((u <= lo + 1e-6) & (failed == 0)))
        assert np.all(u[failed > 0] == 0.0)
    # OSQP (ADMM) stops at ε = 1e-10 relative to the problem's scale; on demands far beyond reach the
    # cost is ~10¹³ and its polished solution sits ~10⁻³ N off (it undercuts the optimum by violating
    # T u − s = τ slightly; BVLS confirms the active-set answer): measured 1.1·10⁻³ N, allowed
    # 5·10⁻³ N (10⁻⁵ of the 483 N force range)
    assert worst < 5e-3
    # two exact active-set methods: qrqp stops at a constraint violation of 1e-8 in units of σ, so
    # allowed 1e-8·σ (measured ≤ 1.6·10⁻⁷ N, i.e. < 10⁻⁹·σ)
    assert worst_bvls < 1e-8
    assert n_sat > 100 and n_failed == 100  # the bounds and the failure mask were exercised


def test_saturated_single_thruster_has_the_analytic_solution():
    # reduced problem: every thruster but the lateral one failed, so u is a scalar and the QP is
    # min w u² + Σ_j q_j (T_j u − τ_j)², lo ≤ u ≤ hi, whose minimiser is the unconstrained one clipped
    alloc = make_allocator(PARAMS, "qp", failed=[n for n in NAMES if n != "lateral"])
    i = NAMES.index("lateral")
    t = alloc.T[:, i]
    w, q = alloc.weights[i], SLACK_SCALE * alloc.dof_weights
    for F, tau in ((1000.0, None), (-5000.0, None), (100.0, None), (0.0, np.array([30.0, 200.0, 5, 1, 0, -40]))):
        tau = t * F if tau is None else tau
        u_free = (q * t) @ tau / (w + (q * t) @ t)
        expected = np.clip(u_free, alloc.u_min[i], alloc.u_max[i])
        r = alloc.allocate(tau)
        # the scalar's closed form against qrqp, which stops at a constraint violation of 1e-8 in
        # units of σ = max(|τ|, bounds) ≥ 395 N: allowed 1e-8·σ (measured 1.4e-8 N at σ = 395 N)
        sigma = max(np.abs(tau).max(), alloc.u_max.max(), -alloc.u_min.min())
        assert r.u[i] == pytest.approx(expected, abs=1e-8 * sigma)
        assert np.all(np.delete(r.u, i) == 0.0)
    assert alloc.allocate(t * 1000.0).saturated[i]  # 1000 N > 394.5 N: at the bound


def test_failure_mask_is_an_input():
    # one Function serves every failure set: a thruster failed through the mask gets exactly 0 and
    # the rest re-plan; repairing it in the mask gives the all-working answer back, bit for bit
    alloc = make_allocator(PARAMS, "qp")
    f = alloc.function
    tau = np.array([100.0, 80.0, -150.0, 5.0, 0.0, 30.0])
    args = (np.zeros(N_THR), np.full(N_THR, np.inf))
    u0 = np.array(f(tau, args[0], np.zeros(N_THR), args[1])[0]).ravel()
    for i in range(N_THR):
        mask = np.zeros(N_THR)
        mask[i] = 1.0
        u = np.array(f(tau, args[0], mask, args[1])[0]).ravel()
        assert u[i] == 0.0 and np.abs(u - u0).max() > 1.0
        # the same as an allocator built with the failure (bounds 0 there)
        ref = make_allocator(PARAMS, "qp", failed=[NAMES[i]]).allocate(tau).u
        np.testing.assert_array_equal(u, ref)
    np.testing.assert_array_equal(np.array(f(tau, args[0], np.zeros(N_THR), args[1])[0]).ravel(), u0)


def test_allocation_function_generates_c_that_agrees_with_the_vm():
    # the compiled engine embeds this Function: its C code (qrqp's C runtime) must give the VM's
    # numbers; same algorithm, same operations: equal to 1e-12 N
    alloc = make_allocator(PARAMS, "qp", rate_limit=500.0, dt=0.1)
    f = alloc.function
    native = NativeFunction(compile_functions([f], "test_allocation_qp"), f)
    rng = np.random.default_rng(21)
    for _ in range(200):
        tau = rng.normal(size=6) * rng.choice([10.0, 400.0, 3000.0])
        failed = (rng.random(N_THR) < 0.2).astype(float)
        u_prev = rng.uniform(-150, 150, N_THR)
        du = alloc.rate_box()
        vm = [np.array(v).ravel() for v in f(tau, u_prev, failed, du)]
        c = [np.array(v).ravel() for v in native(tau, u_prev, failed, du)]
        np.testing.assert_allclose(c[0], vm[0], rtol=0, atol=1e-12)
        assert c[1][0] == vm[1][0] == 0.0  # solved, no fallback


def test_thruster_function_lag_mapping_and_failure():
    dt, tc = 0.05, 0.4
    f = thruster_step_function(PARAMS, dt, mapping={"lateral": "port"}, time_constant=np.full(N_THR, tc),
                               rate_limit=np.full(N_THR, np.inf))
    T = thrust_configuration(PARAMS)
    u_cmd = np.array([100.0, 50.0, -50.0, 300.0, -200.0])
    target = u_cmd.copy()
    target[0] = 100.0 * (66 / 73) ** 2  # lateral rpm from port's 66, force from its own 73 (thesis §5.2)
    state, failed = np.zeros(N_THR), np.zeros(N_THR)
    for k in range(1, 21):
        if k == 11:
            failed[3] = 1.0  # port fails mid-run: no rebuild, its force and rpm are 0 at once
        state, tau, u, rpm = (np.array(v).ravel() for v in f(state, u_cmd, failed))
        lagged = target * (1 - math.exp(-k * dt / tc))  # exact ZOH of τ u̇ = u_target − u from 0
        if k <= 10:
            np.testing.assert_allclose(u, lagged, rtol=1e-12)
        else:
            assert u[3] == 0.0 and rpm[3] == 0.0
            np.testing.assert_allclose(np.delete(u, 3), np.delete(lagged, 3), rtol=1e-12)
        np.testing.assert_allclose(tau, T @ u, rtol=1e-12, atol=1e-12)  # τ = T u, thesis (5.1)


def _old_current_numpy(cfg: CurrentConfig, rng, n_steps: int, dt: float) -> np.ndarray:
    """The numpy current the Function replaced (reference): two draws per step, exact GM step,
    mirror reflection into the bounds; returns v_c (n_steps, 3)."""
    def reflect(x, lo, hi):
        if lo <= x <= hi:
            return x
        if math.isinf(lo) or math.isinf(hi):
            return 2 * lo - x if x < lo else 2 * hi - x
        width = hi - lo
        if width == 0:
            return lo
        y = (x - lo) % (2 * width)
        return lo + (y if y <= width else 2 * width - y)

    def gm(x, T, std, n):
        phi = math.exp(-dt / T)
        return phi * x + std * math.sqrt(max(0.0, 1.0 - phi * phi)) * n

    speed, direction = cfg.speed, cfg.direction
    out = np.empty((n_steps, 3))
    for k in range(n_steps):
        n = rng.standard_normal(2)
        speed = reflect(cfg.speed + gm(speed - cfg.speed, cfg.speed_time_constant, cfg.speed_std, n[0]),
                        cfg.speed_min, cfg.speed_max)
        direction = reflect(cfg.direction + gm(direction - cfg.direction, cfg.direction_time_constant,
                                               cfg.direction_std, n[1]), cfg.direction_min, cfg.direction_max)
        out[k] = speed * np.array([math.cos(direction), math.sin(direction), 0.0])
    return out


@pytest.mark.parametrize("table", [
    {"speed": 0.2, "direction_deg": 90.0, "speed_std": 0.05, "speed_time_constant": 60.0,
     "direction_std_deg": 10.0, "direction_time_constant": 120.0},
    {"speed": 0.3, "speed_std": 0.2, "speed_time_constant": 20.0, "speed_min": 0.1, "speed_max": 0.5,
     "direction_deg": 30.0, "direction_std_deg": 40.0, "direction_time_constant": 10.0, "direction_min_deg": 0.0,
     "direction_max_deg": 60.0},
])
def test_current_is_byte_identical_to_the_numpy_step(table):
    # the noise drawn in chunks is the same stream as two draws per step, and the Function does the
    # numpy step's floating-point operations in the same order: equal bit for bit (the second table
    # reflects at both bounds often)
    cfg = CurrentConfig.from_dict(table)
    n_steps = 6000  # more than one chunk of Current.CHUNK = 4096
    ref = _old_current_numpy(cfg, np.random.default_rng(8), n_steps, 0.05)
    cur = Current(cfg, np.random.default_rng(8))
    ours = np.array([cur.step(0.05) for _ in range(n_steps)])
    np.testing.assert_array_equal(ours, ref)


def test_gauss_markov_stationary_variance_is_sigma_squared():
    # x_{k+1} = φ x_k + σ√(1−φ²) n_k has stationary variance σ² exactly (Fossen 2011 §8.3). With
    # T = 1 s, dt = 0.1 s (φ = 0.905) and 2·10⁵ steps the effective sample count is
    # N(1−φ)/(1+φ) ≈ 10⁴, so the sample variance has a relative standard error √(2/10⁴) = 1.4 %:
    # 6 % is four standard errors
    sigma_v, sigma_b = 0.05, math.radians(10.0)
    cfg = CurrentConfig.from_dict({"speed": 1.0, "speed_std": sigma_v, "speed_time_constant": 1.0,
                                   "direction_std_deg": 10.0, "direction_time_constant": 1.0})
    f = current_step_function(cfg, 0.1)
    n = 200_000
    noise = np.random.default_rng(3).standard_normal((2, n))
    states = np.array(f.mapaccum(n)(ca.DM([cfg.speed, cfg.direction]), noise)[0])  # (2, n)
    x_v, x_b = states[0, 1000:] - cfg.speed, states[1, 1000:] - cfg.direction  # from the mean: burn-in
    assert np.var(x_v) == pytest.approx(sigma_v**2, rel=0.06)
    assert np.var(x_b) == pytest.approx(sigma_b**2, rel=0.06)
    # and the lag-1 autocorrelation is φ = e^{−dt/T} (same 4-standard-error reasoning, ±0.01)
    assert np.corrcoef(x_v[:-1], x_v[1:])[0, 1] == pytest.approx(math.exp(-0.1), abs=0.01)


def test_generalised_actuation_is_numpy_s_clip_nan_included():
    """The one generalised-actuation law (both engines) is ``np.clip(τ, −τ_max, τ_max)`` per DOF — the
    independent reference — for values inside, beyond and on the bounds, ±∞, −0.0 and NaN: a NaN command
    stays NaN (the run diverges and says so) instead of becoming −τ_max as ``fmin``/``fmax`` would make it."""
    from rovctl.mission.loop import generalised_actuation_function

    f = generalised_actuation_function()
    tau_max = np.array([100.0, 80.0, 60.0, 5.0, 4.0, 30.0])
    rng = np.random.default_rng(2)
    cases = [rng.uniform(-200.0, 200.0, 6) for _ in range(50)]
    cases += [tau_max, -tau_max, np.array([np.inf, -np.inf, -0.0, 0.0, np.nan, 1.0]),
              np.full(6, np.nan)]
    for tau in cases:
        got = np.array(f(tau, tau_max)).ravel()
        want = np.clip(tau, -tau_max, tau_max)
        np.testing.assert_array_equal(got, want)
        num = ~np.isnan(want)  # (a NaN's sign bit means nothing: the log writes "nan")
        np.testing.assert_array_equal(np.signbit(got[num]), np.signbit(want[num]))  # −0.0 stays −0.0
