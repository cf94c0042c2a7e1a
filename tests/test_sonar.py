"""Sonar beams: ray-cast ranges, seabed plane estimation with bad-beam rejection, bottom following."""

import math
from pathlib import Path

import numpy as np
import pytest

from rovctl.vessel.model import rotation
from rovctl.vessel.params import Sonar, load_vessel
from rovctl.world.seabed import Seabed
from rovctl.world.sonar import BottomFollower, SeabedEstimate, SonarArray, estimate_seabed
from rovctl.errors import InputError

MINERVA = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"


@pytest.fixture(scope="module")
def sonars():
    return load_vessel(MINERVA).sonars


def _plane(gx, gy, d0=30.0):
    """Tilted plane z = d0 + gx x + gy y over [0, 100]²."""
    return Seabed.tilted_plane((0.0, 100.0), (0.0, 100.0), 1.0, d0, (gx, gy), (0.0, 0.0))


def _closed_form_ranges(eta, sonars, gx, gy, d0):
    R = rotation(eta[3:])
    out = []
    for s in sonars:
        o = eta[:3] + R @ s.position
        d = R @ s.direction
        out.append((d0 + gx * o[0] + gy * o[1] - o[2]) / (d[2] - gx * d[0] - gy * d[1]))
    return np.array(out)


def test_numeric_rotation_is_the_product_of_the_three_elementary_rotations():
    rng = np.random.default_rng(0)
    for phi, th, psi in rng.uniform(-1.2, 1.2, (20, 3)):
        Rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
        Ry = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
        Rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        R = rotation([phi, th, psi])
        # Fossen 2011 eq. 2.18, built here from its factors: equal to rounding
        np.testing.assert_allclose(R, Rz @ Ry @ Rx, rtol=0, atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-14)


def test_measured_ranges_match_closed_form_on_a_tilted_plane(sonars):
    gx, gy = math.tan(math.radians(12.0)), -math.tan(math.radians(5.0))
    sb = _plane(gx, gy)
    arr = SonarArray(sonars)
    for eta in ([50, 50, 35, 0, 0, 0], [40.0, 60.0, 30.0, 0.1, -0.15, 2.3], [55.0, 45.0, 36.0, -0.05, 0.2, -1.0]):
        eta = np.array(eta, dtype=float)
        expected = _closed_form_ranges(eta, sonars, gx, gy, 30.0)
        np.testing.assert_allclose(arr.measure(eta, sb), expected, rtol=0, atol=1e-6)


def test_ranges_beyond_max_range_are_nan(sonars):
    sb = _plane(0.0, 0.0, d0=80.0)  # 50 m below the vehicle, beams reach 30 m
    assert np.all(np.isnan(SonarArray(sonars).measure(np.array([50, 50, 30.0, 0, 0, 0]), sb)))


def test_plane_fit_recovers_slope_and_altitude_exactly_without_noise(sonars):
    gx, gy = 0.25, -0.1
    sb = _plane(gx, gy)
    arr = SonarArray(sonars)
    eta = np.array([47.0, 52.0, 0.0, 0.08, -0.12, 0.9])
    eta[2] = 30.0 + gx * 47.0 + gy * 52.0 - 2.5  # 2.5 m above the plane
    est = arr.estimate(eta, arr.measure(eta, sb))
    assert est.n_used == 4 and est.rejected == () and est.method == "lsq"
    # the hits lie exactly on the plane: only rounding error (ranges exact to ~1e-14)
    np.testing.assert_allclose(est.slope, [gx, gy], rtol=0, atol=1e-10)
    assert est.altitude == pytest.approx(2.5, abs=1e-10)
    assert est.seabed_depth == pytest.approx(eta[2] + 2.5, abs=1e-10)
    n_true = np.array([gx, gy, -1.0]) / math.sqrt(1 + gx * gx + gy * gy)
    np.testing.assert_allclose(est.normal, n_true, rtol=0, atol=1e-10)


def test_plane_fit_with_noise_matches_least_squares_covariance(sonars):
    gx, gy, sigma, n_trials = 0.2, 0.05, 0.05, 2000
    sb = _plane(gx, gy)
    arr = SonarArray(sonars, noise_std=sigma, rng=np.random.default_rng(1))
    eta = np.array([50.0, 50.0, 0.0, 0.03, -0.05, 0.4])
    eta[2] = 30.0 + gx * 50.0 + gy * 50.0 - 2.0
    est = [arr.estimate(eta, arr.measure(eta, sb)) for _ in range(n_trials)]
    beta = np.array([[e.seabed_depth, *e.slope] for e in est])
    assert all(e.rejected == () for e in est)  # the 4σ + 5 cm test: false alarm odds ~1e-6 per fit
    # reference: linearised LSQ covariance. A range error δρ moves hit i along its beam D_i; to
    # first order the fit sees a vertical offset δρ (D_z − g·D_xy) at the nominal hit.
    R = rotation(eta[3:])
    D = arr.directions @ R.T
    r0 = arr.true_ranges(eta, sb)
    H = arr.positions @ R.T + r0[:, None] * D
    A = np.column_stack([np.ones(4), H[:, 0], H[:, 1]])
    w = D[:, 2] - gx * D[:, 0] - gy * D[:, 1]
    P = np.linalg.pinv(A)
    cov = sigma**2 * P @ np.diag(w**2) @ P.T
    std_pred = np.sqrt(np.diag(cov))
    std_emp = beta.std(axis=0, ddof=1)
    # sampling error of a std from 2000 draws is 1/√(2·2000) ≈ 1.6 %; 8 % leaves room for that at
    # ~5σ plus the (tiny, σ/range ≈ 2 %) non-linearity
    np.testing.assert_allclose(std_emp, std_pred, rtol=0.08)
    truth = np.array([eta[2] + 2.0, gx, gy])
    # unbiased: mean within 4 standard errors
    assert np.all(np.abs(beta.mean(axis=0) - truth) <= 4 * std_pred / math.sqrt(n_trials))


@pytest.mark.parametrize("bad", [0, 1, 2, 3])
def test_bad_beam_is_rejected_with_a_prior(sonars, bad):
    gx, gy = math.tan(math.radians(12.0)), 0.06
    sb = _plane(gx, gy)
    arr = SonarArray(sonars)
    eta = np.array([50.0, 50.0, 0.0, 0.0, 0.05, 0.3])
    eta[2] = 30.0 + gx * 50.0 + gy * 50.0 - 2.0
    eta_before = eta - np.array([0.2, 0, 0, 0, 0, 0])  # the last step, 0.2 m back, all beams good
    prior = arr.estimate(eta_before, arr.true_ranges(eta_before, sb))
    r = arr.true_ranges(eta, sb)
    r[bad] -= 0.6  # a fish in the beam: a short return
    est = arr.estimate(eta, r, prior=prior)
    assert est.rejected == (bad,) and est.n_used == 3 and est.method == "exact"
    # three good noise-free beams define the true plane exactly (rounding)
    np.testing.assert_allclose(est.slope, [gx, gy], rtol=0, atol=1e-10)
    assert est.altitude == pytest.approx(2.0, abs=1e-10)
    # the detection statistic sees the 0.6 m error scaled by the geometry (|e|·|n_i|/‖n‖ ≈ 0.6/2)
    assert est.residual > arr.residual_threshold


@pytest.mark.parametrize("bad", [0, 3])
def test_bad_beam_is_rejected_without_prior_against_the_median_depth(sonars, bad):
    gx, gy = 0.05, 0.0  # gentle slope: the median-depth reference is close to the plane
    sb = _plane(gx, gy)
    arr = SonarArray(sonars)
    eta = np.array([50.0, 50.0, 30.0 + 2.5 - 2.0, 0.0, 0.0, 0.0])
    r = arr.true_ranges(eta, sb)
    r[bad] += 1.5  # a late (multipath) return
    est = arr.estimate(eta, r)
    assert est.rejected == (bad,)
    np.testing.assert_allclose(est.slope, [gx, gy], rtol=0, atol=1e-10)


def test_consistent_beams_are_not_rejected_on_a_curved_seabed(sonars):
    # an undulating 15° seabed is not a plane under the beams. Its curvature is at most
    # Σ a_k k_k² ≤ tan 15°·2π/λ_min = 0.11 /m (λ_min = 15 m); over the ~1.3 m radius of the beam
    # footprint at 2 m altitude a plane departs from it by ≤ ½·0.11·1.3² ≈ 0.1 m: the altitude
    # bound. The fit residual is a fraction of that, inside the 5 cm model allowance.
    sb = Seabed.synthetic((0, 80), (0, 60), 1.0, 25.0, 15.0, seed=2)
    arr = SonarArray(sonars)
    rng = np.random.default_rng(4)
    for x, y in rng.uniform(10, 50, (200, 2)):
        eta = np.array([x, y, float(sb.depth(x, y)) - 2.0, 0, 0, rng.uniform(-3, 3)])
        est = arr.estimate(eta, arr.true_ranges(eta, sb))
        assert est.rejected == () and est.n_used == 4
        assert abs(est.altitude - 2.0) < 0.1


def test_degradation_three_two_one_zero_beams(sonars):
    gx, gy = 0.15, -0.2
    sb = _plane(gx, gy)
    arr = SonarArray(sonars)
    eta = np.array([50.0, 50.0, 30.0 + 0.15 * 50 - 0.2 * 50 - 3.0, 0.02, 0.0, 0.0])
    r = arr.true_ranges(eta, sb)
    three = r.copy()
    three[1] = np.nan
    e3 = arr.estimate(eta, three)
    assert e3.method == "exact" and e3.n_used == 3
    np.testing.assert_allclose(e3.slope, [gx, gy], atol=1e-10)  # three hits define the plane exactly
    # two beams: horizontal plane through the mean hit depth
    two = r.copy()
    two[[1, 2]] = np.nan
    R = rotation(eta[3:])
    hits = eta[:3] + arr.positions @ R.T + r[:, None] * (arr.directions @ R.T)
    e2 = arr.estimate(eta, two)
    assert e2.method == "flat" and e2.n_used == 2
    assert e2.seabed_depth == pytest.approx(hits[[0, 3], 2].mean(), abs=1e-12)
    np.testing.assert_array_equal(e2.slope, [0.0, 0.0])
    # with a prior, the prior's slope through the mean hit: on a plane that is exact again
    e2p = arr.estimate(eta, two, prior=arr.estimate(eta, r))
    assert e2p.method == "prior_slope"
    assert e2p.altitude == pytest.approx(3.0, abs=1e-10)
    one = np.full(4, np.nan)
    one[2] = r[2]
    e1 = arr.estimate(eta, one)
    assert e1.n_used == 1 and e1.seabed_depth == pytest.approx(hits[2, 2], abs=1e-12)
    e0 = arr.estimate(eta, np.full(4, np.nan))
    assert e0.n_used == 0 and not e0.valid and math.isnan(e0.altitude)


def test_estimate_seabed_accepts_sonar_tuple(sonars):
    sb = _plane(0.1, 0.1)
    arr = SonarArray(sonars)
    eta = np.array([50.0, 50.0, 38.0 - 2.0, 0, 0, 0])
    r = arr.true_ranges(eta, sb)
    a = estimate_seabed(eta, r, sonars)
    b = arr.estimate(eta, r)
    assert a.seabed_depth == pytest.approx(b.seabed_depth, abs=1e-12)


def test_dropouts_are_seeded_and_at_the_given_rate(sonars):
    sb = _plane(0.0, 0.0)
    eta = np.array([50.0, 50.0, 28.0, 0, 0, 0])
    runs = []
    for seed in (5, 5, 6):
        arr = SonarArray(sonars, noise_std=0.05, dropout_probability=0.1, rng=np.random.default_rng(seed))
        runs.append(np.array([arr.measure(eta, sb) for _ in range(200)]))
    np.testing.assert_array_equal(runs[0], runs[1])  # NaN positions and values identical
    assert not np.array_equal(runs[0], runs[2], equal_nan=True)
    # the measurements are the true ranges plus the seeded draws, ping by ping (draw() draws the same
    # stream in bulk: what the compiled engine feeds the sonar Function)
    arr = SonarArray(sonars, noise_std=0.05, dropout_probability=0.1, rng=np.random.default_rng(5))
    noise, dropout, _ = arr.draw(2500)
    true = SonarArray(sonars).true_ranges(eta, sb)
    expected = np.where(dropout[:200] > 0, np.nan, true + noise[:200])
    np.testing.assert_allclose(runs[0], expected, rtol=0, atol=1e-12)  # ray cast to rounding
    p = dropout.mean()
    # 10 000 Bernoulli(0.1) draws: std 0.003; 4σ bound
    assert abs(p - 0.1) < 4 * math.sqrt(0.1 * 0.9 / 10000)
    ok = noise[dropout == 0]
    assert abs(ok.std() - 0.05) < 4 * 0.05 / math.sqrt(2 * ok.size)  # noise std, 4 standard errors


def test_sonar_array_needs_a_generator():
    # (the sonar's scenario keys are [sensors.sonar], checked by the scenario schema: tests/test_schema.py)
    with pytest.raises(InputError, match="random generator"):
        SonarArray((Sonar("a", np.zeros(3), np.array([0, 0, 1.0]), 10.0),), noise_std=0.1)


def _fly(follower, sb, sonars, speed, heading, n, dt, altitude0, drop=()):
    """Straight level flight at constant altitude0 above the plane; returns t, z_ref, rate, seabed."""
    arr = SonarArray(sonars)
    out = []
    for k in range(n):
        t = k * dt
        x, y = 20.0 + speed * t * math.cos(heading), 30.0 + speed * t * math.sin(heading)
        zs = float(sb.depth(x, y))
        eta = np.array([x, y, zs - altitude0, 0.0, 0.0, heading])
        nu = np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0])
        r = arr.true_ranges(eta, sb)
        if k in drop:
            r[:] = np.nan
        est = arr.estimate(eta, r)
        out.append((t, *follower.step(dt, eta, nu, est), zs))
    return np.array(out).T


def test_bottom_follower_ramp_lag_matches_first_order_solution(sonars):
    k, U, T, T_la, h, dt = math.tan(math.radians(10.0)), 0.4, 3.0, 1.0, 2.0, 0.1
    heading = 0.3
    # downhill along the heading: seabed depth grows at k·U m/s under the vehicle
    sb = _plane(k * math.cos(heading), k * math.sin(heading))
    t, z_ref, rate, zs = _fly(BottomFollower(h, T_la, T), sb, sonars, U, heading, 400, dt, h)
    s = k * U
    # analytic: the raw reference is the ramp zs − h + s·T_la; a first-order filter started on it
    # lags by s·T(1 − e^{−t/T}); the FOH discretisation is exact for a ramp, so only rounding remains
    expected = zs - h + s * T_la - s * T * (1.0 - np.exp(-t / T))
    np.testing.assert_allclose(z_ref, expected, rtol=0, atol=1e-9)
    # steady state: error = slope·speed·(T_la − T), i.e. |error| = slope·speed·(T − T_la)
    assert z_ref[-1] - (zs[-1] - h) == pytest.approx(s * (T_la - T), abs=s * T * math.exp(-t[-1] / T) + 1e-9)
    np.testing.assert_allclose(rate[-1], s, rtol=1e-5)  # derivative of the ramp (transient e^{-13} left)


def test_bottom_follower_look_ahead_equal_to_time_constant_cancels_the_lag(sonars):
    k, U, T = 0.2, 0.3, 2.0
    sb = _plane(k, 0.0)
    t, z_ref, _, zs = _fly(BottomFollower(2.0, T, T), sb, sonars, U, 0.0, 300, 0.1, 2.0)
    # started on the raw reference (which leads by s·T), the filter's lead decays as s·T·e^{−t/T}:
    # T_la = T leaves no steady error on a ramp (rounding only)
    s = k * U
    np.testing.assert_allclose(z_ref, zs - 2.0 + s * T * np.exp(-t / T), rtol=0, atol=1e-9)
    assert abs(z_ref[-1] - (zs[-1] - 2.0)) < 1e-7


def test_bottom_follower_holds_the_plane_through_dropouts(sonars):
    sb = _plane(0.15, -0.05)
    ref = _fly(BottomFollower(2.0, 1.5, 2.0), sb, sonars, 0.3, 0.5, 200, 0.1, 2.0)
    dropped = _fly(BottomFollower(2.0, 1.5, 2.0), sb, sonars, 0.3, 0.5, 200, 0.1, 2.0, drop=set(range(50, 90)))
    # on a plane the held plane is the seabed itself, so the reference is unchanged (rounding)
    np.testing.assert_allclose(dropped[1], ref[1], rtol=0, atol=1e-9)


def test_bottom_follower_before_any_estimate_holds_vehicle_depth():
    bf = BottomFollower(2.0, 1.0, 1.0)
    nan = float("nan")
    invalid = SeabedEstimate(nan, nan, np.full(3, nan), np.full(2, nan), 0)
    assert bf.step(0.1, np.array([0, 0, 7.0, 0, 0, 0]), np.zeros(6), invalid) == (7.0, 0.0)
