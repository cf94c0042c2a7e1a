"""Gauss–Markov current and thruster dynamics against their analytic statistics and responses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rovctl.world.environment import Current, CurrentConfig
from rovctl.vessel.thrusters import ThrusterDynamics
from rovctl.errors import InputError
from rovctl.vessel.params import load_vessel

SIGMA_V = 0.05  # m/s
T_V = 50.0  # s
SIGMA_B_DEG = 10.0
T_B = 120.0  # s


def _chain(dt: float, n: int, seed: int = 7):
    cfg = CurrentConfig.from_dict(
        {
            # mean far (10 σ) from the speed bound 0, so reflections (p ≈ 1e-23) cannot bias the statistics
            "speed": 0.5,
            "direction_deg": 90.0,
            "speed_std": SIGMA_V,
            "speed_time_constant": T_V,
            "direction_std_deg": SIGMA_B_DEG,
            "direction_time_constant": T_B,
        }
    )
    cur = Current(cfg, seed)
    speed = np.empty(n)
    direction = np.empty(n)
    for k in range(n):
        cur.step(dt)
        speed[k] = cur.speed
        direction[k] = cur.direction
    return cfg, speed, direction


def _ar1_variance_se(sigma2: float, phi: float, n: int) -> float:
    """Standard error of the sample variance of a Gaussian AR(1) with coefficient φ (large n):
    Var(s²) ≈ 2σ⁴ (1 + φ²) / ((1 − φ²) n)."""
    return math.sqrt(2.0 * sigma2**2 * (1 + phi**2) / ((1 - phi**2) * n))


def _ar1_autocorr_se(phi: float, k: int, n: int) -> float:
    """Bartlett's standard error of the lag-k sample autocorrelation of an AR(1) process."""
    v = ((1 + phi**2) * (1 - phi ** (2 * k)) / (1 - phi**2) - 2 * k * phi ** (2 * k)) / n
    return math.sqrt(v)


def _autocorr(x, k):
    x = x - x.mean()
    return float(np.dot(x[:-k], x[k:]) / np.dot(x, x))


@pytest.fixture(scope="module")
def chain():
    dt = 5.0
    cfg, speed, direction = _chain(dt, 120_000)
    return dt, cfg, speed, direction


def test_stationary_variance_matches_analytic(chain):
    dt, cfg, speed, direction = chain
    burn = int(10 * max(T_V, T_B) / dt)  # started at the mean: discard 10 time constants
    for x, sigma, T in ((speed[burn:], SIGMA_V, T_V), (direction[burn:], math.radians(SIGMA_B_DEG), T_B)):
        phi = math.exp(-dt / T)
        se = _ar1_variance_se(sigma**2, phi, x.size)
        # 4 standard errors of the Monte Carlo estimate: a false alarm has probability ≈ 6e-5
        assert x.var() == pytest.approx(sigma**2, abs=4 * se)


def test_autocorrelation_matches_exp_decay(chain):
    dt, cfg, speed, direction = chain
    burn = int(10 * max(T_V, T_B) / dt)
    for x, T in ((speed[burn:], T_V), (direction[burn:], T_B)):
        phi = math.exp(-dt / T)
        for lag_s in (dt, T, 2 * T):
            k = int(round(lag_s / dt))
            expected = math.exp(-k * dt / T)  # E[x(t)x(t+τ)]/σ² = e^{−τ/T}
            # 4 Bartlett standard errors (plus the O(1/n) bias of the sample autocorrelation)
            tol = 4 * _ar1_autocorr_se(phi, k, x.size) + 5.0 / x.size
            assert _autocorr(x, k) == pytest.approx(expected, abs=tol)


def test_discretisation_is_exact_for_large_steps():
    # An Euler step with dt = T/2 would give a lag-1 correlation of 1 − dt/T = 0.5 and a wrong
    # variance; the exact discretisation gives e^{−1/2} ≈ 0.607 and σ².
    dt = T_V / 2
    _, speed, _ = _chain(dt, 40_000, seed=11)
    x = speed[100:]
    phi = math.exp(-dt / T_V)
    assert _autocorr(x, 1) == pytest.approx(phi, abs=4 * _ar1_autocorr_se(phi, 1, x.size) + 5.0 / x.size)
    assert x.var() == pytest.approx(SIGMA_V**2, abs=4 * _ar1_variance_se(SIGMA_V**2, phi, x.size))


def test_velocity_direction_convention_and_mean():
    # direction 90° = flowing towards east: v_c = [0, V, 0] (NED)
    cur = Current({"speed": 0.2, "direction_deg": 90.0}, 1)
    np.testing.assert_allclose(cur.step(0.1), [0.0, 0.2, 0.0], atol=1e-15)  # constant: exact
    cur = Current({"speed": 0.3, "direction_deg": 225.0}, 1)
    np.testing.assert_allclose(cur.step(0.1), 0.3 * np.array([-math.sqrt(0.5), -math.sqrt(0.5), 0.0]), atol=1e-15)


def test_seeded_and_deterministic():
    cfg = {"speed": 0.2, "speed_std": 0.05, "direction_std_deg": 5.0}
    first = Current(cfg, 42).step(1.0)
    c1, c2, c3 = Current(cfg, 42), Current(cfg, 42), Current(cfg, 43)
    s1 = np.array([c1.step(1.0) for _ in range(100)])
    s2 = np.array([c2.step(1.0) for _ in range(100)])
    s3 = np.array([c3.step(1.0) for _ in range(100)])
    assert np.array_equal(s1, s2)
    assert np.array_equal(s1[0], first)
    assert not np.allclose(s1, s3)


def test_bounds_hold_by_reflection():
    cur = Current(
        {"speed": 0.15, "speed_std": 0.2, "speed_min": 0.1, "speed_max": 0.2, "speed_time_constant": 5.0,
         "direction_deg": 0.0, "direction_std_deg": 90.0, "direction_min_deg": -20.0, "direction_max_deg": 20.0},
        3,
    )
    v = np.empty((5000, 2))
    for k in range(5000):
        cur.step(2.0)
        v[k] = cur.speed, cur.direction
    assert v[:, 0].min() >= 0.1 and v[:, 0].max() <= 0.2
    assert v[:, 1].min() >= math.radians(-20.0) and v[:, 1].max() <= math.radians(20.0)


@pytest.mark.parametrize(
    "table, key",
    [
        ({"sped": 0.2}, "environment.current.sped: unknown key"),
        ({"speed": -0.1}, "environment.current.speed: must not be negative"),
        ({"speed": 0.2, "speed_min": 0.3, "speed_max": 0.1}, "speed_min 0.3 > speed_max 0.1"),
        ({"speed_time_constant": 0.0}, "speed_time_constant: must be positive"),
        ({"speed": 0.5, "speed_max": 0.3}, "outside"),
    ],
)
def test_current_table_errors(table, key):
    with pytest.raises(InputError, match=key):
        CurrentConfig.from_dict(table, source="s.toml")


def _params():
    return load_vessel(Path(__file__).resolve().parents[1] / "models" / "minerva.toml")


def test_thruster_lag_is_exact_for_any_step():
    # T u̇ + u = u_c from u = 0: u(t) = u_c (1 − e^{−t/T}); the discretisation is exact, so uneven
    # steps summing to t reproduce it to round-off.
    td = ThrusterDynamics(_params(), time_constant=[0.5, 2.0, 0.0, 0.0, 0.0])
    steps = [0.01, 0.3, 0.07, 0.5, 0.12]
    for h in steps:
        u = td.step(h, [100.0, -40.0, 0.0, 0.0, 0.0])
    t = sum(steps)
    np.testing.assert_allclose(u[:2], [100.0 * (1 - math.exp(-t / 0.5)), -40.0 * (1 - math.exp(-t / 2.0))], rtol=1e-12)


def test_thruster_rate_limit_and_no_lag():
    td = ThrusterDynamics(_params(), time_constant=[0.0] * 5, rate_limit=[50.0, np.inf, np.inf, np.inf, np.inf])
    u = [td.step(0.1, [100.0, 100.0, 0.0, 0.0, 0.0]) for _ in range(30)]
    # rate limit 50 N/s: a ramp of 5 N per 0.1 s step, reaching 100 N after 2 s; no limit: a step
    np.testing.assert_allclose([x[0] for x in u[:20]], 5.0 * np.arange(1, 21), rtol=1e-12)
    assert u[-1][0] == 100.0 and all(x[1] == 100.0 for x in u)


def test_thruster_dynamics_from_vessel_file():
    params = _params()
    td = ThrusterDynamics(params)
    assert td.u.shape == (len(params.thrusters),) and not td.active
    with pytest.raises(InputError):
        ThrusterDynamics(params, time_constant=[0.1, -1.0, 0.0, 0.0, 0.0])


def test_steps_in_blocks_equal_one_step_at_a_time():
    """``Current.steps(dt, n)`` (what the compiled engine reads per chunk) against ``n`` calls of
    ``step(dt)`` on a twin with the same seed, across the boundary of the pre-drawn noise chunk (4096 steps):
    bit-identical, as both read the same stepped-ahead chunk; and the object ends in the same state."""
    cfg = {"speed": 0.3, "direction_deg": 40.0, "speed_std": 0.05, "direction_std_deg": 10.0}
    a, b = Current(cfg, rng=11), Current(cfg, rng=11)
    blocks = [a.steps(0.05, m) for m in (100, 3000, 1500, 7)]
    one = np.column_stack([b.step(0.05) for _ in range(4607)])
    np.testing.assert_array_equal(np.hstack(blocks), one)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.velocity, b.velocity)
