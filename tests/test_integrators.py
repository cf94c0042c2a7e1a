"""Integrators derived from the model, against scipy solve_ivp on the same equations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import integrate_zoh_scipy, multisine_tau
from rovctl import InputError
from rovctl.vessel.integrators import cvodes_step, many_steps, rk4_step, rk4_step_variable, simulate

X0 = np.array([1.0, -2.0, 5.0, 0.1, -0.05, 0.3, 0.4, 0.2, 0.1, 0.1, 0.05, 0.1])
TAU = np.array([200.0, 120.0, 90.0, 25.0, 20.0, 20.0])  # keeps every velocity > 0.01 over 2 s


def _reference(thesis_numpy, T, x0=X0, tau=TAU):
    """scipy DOP853 at rtol = atol = 1e-12 on the independent numpy model (conftest)."""
    sol = solve_ivp(lambda t, y: thesis_numpy.rhs(y, tau), (0, T), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


def _rk4(model, dt, T):
    step = rk4_step(model.dynamics, dt)
    x = X0
    for _ in range(int(round(T / dt))):
        x = np.array(step(x, TAU)).ravel()
    return x


def test_rk4_fourth_order(model, thesis_numpy):
    """Global error of RK4 ∝ h⁴: halving the step divides it by ≈ 16.

    The start state and τ keep every velocity away from zero over the 2 s, so |ν|ν is smooth along
    the trajectory (it is only C¹ at ν = 0, which would spoil the order). The errors (3e-7 … 1e-9)
    are far above the reference's (1e-12), and the ratio is within 16 ± 2 (the asymptotic regime
    is reached to ≈ 10 % at these steps).
    """
    T = 2.0
    ref = _reference(thesis_numpy, T)
    errs = [np.abs(_rk4(model, h, T) - ref).max() for h in (0.1, 0.05, 0.025)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert errs[-1] > 1e-10, errs  # still far above the reference error, so the ratio means something
    for r in ratios:
        assert 14.0 < r < 18.0, (errs, ratios)


def test_rk4_substeps_equal_smaller_steps(model):
    # n substeps inside one call are the same arithmetic as n calls of dt/n
    a = np.array(rk4_step(model.dynamics, 0.1, n_substeps=4)(X0, TAU)).ravel()
    step = rk4_step(model.dynamics, 0.025)
    x = X0
    for _ in range(4):
        x = np.array(step(x, TAU)).ravel()
    np.testing.assert_allclose(a, x, rtol=0, atol=1e-14)


def test_rk4_variable_equals_fixed(model):
    f = rk4_step_variable(model.dynamics)
    for dt in (0.013, 0.1, 0.37):
        np.testing.assert_allclose(np.array(f(X0, TAU, dt)).ravel(), np.array(rk4_step(model.dynamics, dt)(X0, TAU)).ravel(),
                                   rtol=0, atol=1e-14)


def test_rk4_and_cvodes_against_scipy(model, thesis_numpy):
    T = 1.0
    ref = _reference(thesis_numpy, T)
    # RK4 at 0.01 s: global error ~ (h/τ_min)⁴ with the fastest time constant ≈ 0.5 s → ~1e-9
    np.testing.assert_allclose(_rk4(model, 0.01, T), ref, rtol=0, atol=1e-8)
    # CVODES at abstol = reltol = 1e-10 over 1 s: global error a few 1e-9
    cv = np.array(cvodes_step(model.dynamics, T)(X0, TAU)).ravel()
    np.testing.assert_allclose(cv, ref, rtol=0, atol=1e-7)


def test_cvodes_with_parameter_inputs(model, thesis_numpy):
    # dynamics_theta has two parameter inputs (τ, θ): they are stacked into CVODES's p and back
    T = 0.5
    cv = np.array(cvodes_step(model.dynamics_theta, T)(X0, TAU, model.theta_nominal)).ravel()
    np.testing.assert_allclose(cv, _reference(thesis_numpy, T), rtol=0, atol=1e-7)


def test_many_steps_equals_loop_and_scipy(model, thesis_numpy):
    dt, n = 0.02, 100
    step = rk4_step(model.dynamics, dt)
    tau = multisine_tau(np.arange(n) * dt, seed=5)
    X = np.array(many_steps(step, n)(X0, tau.T))
    x = X0
    for k in range(n):
        x = np.array(step(x, tau[k])).ravel()
        # mapaccum evaluates the same expression graph: identical up to rounding
        np.testing.assert_allclose(X[:, k], x, rtol=0, atol=1e-12)
    ref = integrate_zoh_scipy(thesis_numpy.rhs, X0, np.arange(n + 1) * dt, tau)
    # RK4 at 0.02 s over 2 s with a ZOH input: ~1e-8
    np.testing.assert_allclose(X.T, ref[1:], rtol=0, atol=1e-7)


def test_simulate_chunks_and_zoh(model, thesis_numpy):
    dt, n = 0.05, 120
    step = rk4_step(model.dynamics, dt, n_substeps=5)
    tau = multisine_tau(np.arange(n) * dt, seed=6)
    a = simulate(step, X0, [tau])
    b = simulate(step, X0, [tau], chunk=7)
    assert a.shape == (n + 1, 12)
    np.testing.assert_array_equal(a[0], X0)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)  # chunking does not change the arithmetic
    ref = integrate_zoh_scipy(thesis_numpy.rhs, X0, np.arange(n + 1) * dt, tau)
    # RK4 at 0.01 s (5 substeps of 0.05 s) over 6 s: ~1e-9
    np.testing.assert_allclose(a, ref, rtol=0, atol=1e-7)


def test_simulate_holds_a_one_row_input(model, thesis_numpy):
    # an input given as one row is held for every step: θ (1, 49) beside τ (50, 6)
    X = simulate(rk4_step(model.dynamics_theta, 0.01), X0, [np.tile(TAU, (50, 1)), model.theta_nominal[None, :]])
    assert X.shape == (51, 12)
    # RK4 at 0.01 s over 0.5 s against DOP853 at 1e-12: ~1e-10
    np.testing.assert_allclose(X[-1], _reference(thesis_numpy, 0.5), rtol=0, atol=1e-8)


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf")])
def test_bad_step(model, dt):
    with pytest.raises(InputError, match="step size must be positive"):
        rk4_step(model.dynamics, dt)
    with pytest.raises(InputError, match="step size must be positive"):
        cvodes_step(model.dynamics, dt)


def test_bad_counts(model):
    with pytest.raises(InputError, match="n_substeps"):
        rk4_step(model.dynamics, 0.1, n_substeps=0)
    with pytest.raises(InputError, match="at least 1"):
        many_steps(rk4_step(model.dynamics, 0.1), 0)


@pytest.mark.parametrize("form", ["thesis", "extended"])
def test_plant_step_with_the_mass_inverse_once_equals_rk4_of_dynamics_env(model, form):
    """The plant's period step factorises M(θ)⁻¹ once per call instead of once per RK4 stage. Against
    ``rk4_step(model.dynamics_env, …)`` (the solve in every stage) at a perturbed θ, with a current and an
    external force, in both model forms: 1e-12 relative — the same RK4 stages, the inertia solve done as a
    product with the inverse, so only rounding differs; and it must have fewer operations (that is its
    reason to exist)."""
    from rovctl.vessel.plant import plant_step_function

    m = model.with_options(form)
    ref = rk4_step(m.dynamics_env, 0.05, n_substeps=5)
    fn = plant_step_function(m, 0.05, 5, "plant_period")
    rng = np.random.default_rng(3)
    theta = np.asarray(m.theta_nominal, float).ravel() * (1 + 0.3 * rng.uniform(-1, 1, m.n_theta))
    for _ in range(5):
        x = np.concatenate([rng.uniform(-2, 2, 3) + [0, 0, 10], rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 6)])
        args = (x, rng.uniform(-200, 200, 6), theta, [0.2, -0.1, 0.0], rng.uniform(-20, 20, 6))
        a, b = np.array(fn(*args)).ravel(), np.array(ref(*args)).ravel()
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
    # the symbolic 6 × 6 solve is most of a stage's operations and there are 4 × 5 stages: once per call leaves
    # 0.39 of them in the thesis form, 0.50 in the extended one (Coriolis terms per stage); 0.7 fails if the
    # inverse is computed per stage again
    assert fn.n_instructions() < 0.7 * ref.n_instructions()
