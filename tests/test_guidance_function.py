"""The guidance laws as step ``ca.Function``s (issue 13): each against a second method.

* the waypoint law (thesis §4.1.1, §4.2) and the integral LOS law with its segment switching,
  current handover and per-course memory (Børhaug et al. 2008) written out here again as plain
  scalar Python from the equations — lists, ``while`` loops, ``scipy.linalg.expm`` — and flown on
  the same pose sequences: the Functions must agree to round-off, including samples in which
  several waypoints or segments are passed at once;
* LOS: the cross-track error on a straight line against the analytic distance;
* the first-order depth model (4.7) under a sampled ramp against its closed-form discrete solution,
  and the speed model (4.6) from rest against e^(−t/T);
* the interface the compiled engine relies on: named I/O and sizes, the validity flag of z_ref,
  one dt per object, C code generation, the resume state map.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from rovctl.errors import InputError
from rovctl.guidance import (
    REFERENCE_NAMES,
    IntegralLOSGuidance,
    LineOfSightGuidance,
    WaypointGuidance,
    reference_from_vector,
    waypoint_step_function,
)
from rovctl.mission.survey import lawnmower_lines

ROOT = Path(__file__).resolve().parents[1]
_THESIS = tomllib.loads((ROOT / "scenarios" / "thesis_simulation.toml").read_text())
THESIS_WAYPOINTS = np.column_stack([_THESIS["guidance"]["waypoints"][c] for c in "xyz"]).astype(float)
THESIS_ETA0 = np.array(_THESIS["initial"]["eta"], dtype=float)


def _wrap(a: float) -> float:
    """[−π, π), written out (not the library's wrap)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _heading_zoh(omega, zeta, dt):
    A = np.array([[0.0, 1.0, 0.0], [-omega**2, -2 * zeta * omega, omega**2], [0.0, 0.0, 0.0]])
    return expm(A * dt)


def _ref_row(ref) -> np.ndarray:
    return np.concatenate([ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d, [ref.waypoint, ref.done]])


# --------------------------------------------------------------------------------------------
# the waypoint law written out from the thesis


def _thesis_waypoint_law(wps, eta0, dt, poses, z_refs, R=1.0, U_r=0.3, T_U=30.0, T_z=50.0, omega=0.2,
                         zeta=1.0, tol_psi=math.radians(5.0), tol_z=0.5):
    """Rows [η_d, η̇_d, η̈_d, ν_d, k, done] of thesis §4.1.1/§4.2 for the given poses (scalar Python)."""
    E = _heading_zoh(omega, zeta, dt)
    aU, az = math.exp(-dt / T_U), math.exp(-dt / T_z)
    n = len(wps)
    x_d, y_d, psi_d, r_d, U, z_d = eta0[0], eta0[1], eta0[5], 0.0, 0.0, eta0[2]
    k, inside, done, frozen = 0, False, False, eta0[5]
    rows = []
    for eta, zr in zip(poses, z_refs):
        x, y, z, psi = eta[0], eta[1], eta[2], eta[5]
        Ur = 0.0
        while not done:  # several waypoints may settle in one sample
            wx, wy, wz = wps[k]
            z_r = wz if zr is None else zr
            if not inside:
                if math.hypot(wx - x, wy - y) >= R:
                    psi_r, Ur = math.atan2(wy - y, wx - x), U_r  # (4.2)
                    break
                inside = True
                frozen = math.atan2(wy - y, wx - x)
                if k + 1 < n and math.hypot(*(wps[k + 1][:2] - wps[k][:2])) >= 1e-9:
                    frozen = math.atan2(wps[k + 1][1] - wy, wps[k + 1][0] - wx)  # the next leg
            psi_r = frozen
            if abs(_wrap(psi - psi_r)) < tol_psi and abs(z - z_r) < tol_z:
                if k + 1 < n:
                    k, inside = k + 1, False
                    continue
                done = True
            break
        if done:
            psi_r, Ur, z_r = frozen, 0.0, wps[-1][2] if zr is None else zr
        ru = psi_d + _wrap(psi_r - psi_d)
        rdot = omega**2 * (ru - psi_d) - 2 * zeta * omega * r_d  # (4.1)
        Udot, zdot = (Ur - U) / T_U, (z_r - z_d) / T_z  # (4.6), (4.7)
        c, s = math.cos(psi_d), math.sin(psi_d)
        rows.append([x_d, y_d, z_d, 0, 0, psi_d, U * c, U * s, zdot, 0, 0, r_d,
                     Udot * c - U * r_d * s, Udot * s + U * r_d * c, -zdot / T_z, 0, 0, rdot,
                     U, 0, zdot, 0, 0, r_d, k, done])
        psi1 = E[0, 0] * psi_d + E[0, 1] * r_d + E[0, 2] * ru
        r_d = E[1, 0] * psi_d + E[1, 1] * r_d + E[1, 2] * ru
        U1 = aU * U + (1 - aU) * Ur
        z_d = az * z_d + (1 - az) * z_r
        x_d += 0.5 * dt * (U * c + U1 * math.cos(psi1))
        y_d += 0.5 * dt * (U * s + U1 * math.sin(psi1))
        psi_d, U = psi1, U1
    return np.array(rows, dtype=float)


def _fly(g, eta0, dt, n, z_ref=lambda i, eta: None, jitter=0.0, seed=0):
    """A vehicle one sample behind η_d, with a seeded jitter; returns (poses, z_refs, rows)."""
    rng = np.random.default_rng(seed)
    eta = np.array(eta0, float)
    poses, zrs, rows = [], [], []
    for i in range(n):
        zr = z_ref(i, eta)
        ref = g.step(i * dt, dt, eta, z_ref=zr)
        poses.append(eta)
        zrs.append(zr)
        rows.append(_ref_row(ref))
        eta = ref.eta_d + jitter * rng.standard_normal(6)
    return poses, zrs, np.array(rows)


def test_waypoint_function_matches_the_thesis_law_on_the_thesis_mission():
    dt = 0.1
    g = WaypointGuidance(THESIS_WAYPOINTS, eta0=THESIS_ETA0)
    # bottom following for a while in the middle: z_ref overrides the waypoint depths
    poses, zrs, rows = _fly(g, THESIS_ETA0, dt, 12000, z_ref=lambda i, eta: 12.0 if 3000 <= i < 3400 else None,
                            jitter=0.01)
    want = _thesis_waypoint_law(THESIS_WAYPOINTS, THESIS_ETA0, dt, poses, zrs)
    assert rows[-1, -1] == 1.0 and g.waypoints_reached == 8  # the whole mission was flown
    # the same equations in the same order in IEEE doubles, with the heading model's ZOH matrices from two
    # exact methods (the law's closed form, scipy's expm here), which differ by ≈ 5e-15
    # (test_heading_zoh_closed_form_equals_expm): over 12 000 steps of the marginally damped heading filter
    # that difference accumulates to ≈ 12 000 × 5e-15 × ψ ≈ 2e-10 at most; 1e-9 is ≈ 10⁵–10⁶ ulp of the
    # 60 m positions and far below any logic difference (a waypoint accepted one sample apart moves η_d by
    # centimetres)
    np.testing.assert_allclose(rows, want, rtol=0, atol=1e-9)


def test_waypoints_within_one_radius_are_accepted_in_one_sample():
    # four waypoints inside one acceptance circle, a repeated one, a wide heading tolerance: the
    # thesis loop accepts several in one sample (the old compiled twin stopped at two)
    wps = np.array([[5.0, 0, 0], [5.2, 0.1, 0], [5.3, -0.1, 0], [5.1, 0.2, 0.1], [20, 0, 0], [20, 0, 0],
                    [20.5, 0.3, 0], [5, 5, 0]])
    kw = dict(heading_tolerance=math.radians(60.0), depth_tolerance=1.0)
    g = WaypointGuidance(wps, eta0=np.zeros(6), **kw)
    poses, zrs, rows = _fly(g, np.zeros(6), 0.1, 2500)
    want = _thesis_waypoint_law(wps, np.zeros(6), 0.1, poses, zrs, tol_psi=kw["heading_tolerance"], tol_z=1.0)
    np.testing.assert_allclose(rows, want, rtol=0, atol=1e-12)  # round-off only, as above
    assert np.max(np.diff(rows[:, 24])) >= 2  # a sample did accept more than one waypoint
    assert rows[-1, -1] == 1.0 and g.waypoints_reached == len(wps)


# --------------------------------------------------------------------------------------------
# integral LOS written out from Børhaug et al. (2008) and the handover rules


def _ilos_law(segs, switch, eta0, dt, poses, U_r, T_U, T_z, omega, zeta, D, sigma, same=math.radians(10.0)):
    """Rows [η_d, η̇_d, η̈_d, ν_d, line, done] and y_int of ILOS over a segment chain (scalar Python)."""
    E = _heading_zoh(omega, zeta, dt)
    aU, az = math.exp(-dt / T_U), math.exp(-dt / T_z)
    psi_d, r_d, U, z_d, z_r = eta0[5], 0.0, 0.0, eta0[2], eta0[2]
    j, done, y_int, vc = 0, False, 0.0, np.zeros(2)
    learnt = []  # (course, V_n) of finished lines, oldest first
    rows, yint = [], []

    def coords(sg, x, y):
        return (x - sg.ax) * sg.c + (y - sg.ay) * sg.s, -(x - sg.ax) * sg.s + (y - sg.ay) * sg.c

    for eta in poses:
        x, y = eta[0], eta[1]
        s_v, y_e = coords(segs[j], x, y)
        while not done and s_v >= switch[j]:
            old = segs[j]
            if j + 1 == len(segs):
                done = True
                break
            j += 1
            new = segs[j]
            vn = U_r * math.sin(math.atan(sigma * y_int / D))  # the crab held ↔ cross drift
            normal = np.array([-old.s, old.c])
            vc = vc + (vn - vc @ normal) * normal
            if old.is_line:
                learnt = [(c, v) for c, v in learnt if abs(_wrap(c - old.course)) > same] + [(old.course, vn)]
            if abs(_wrap(new.course - old.course)) > same:
                hits = [v for c, v in learnt if abs(_wrap(c - new.course)) <= same]
                vn_new = hits[-1] if hits else -vc[0] * new.s + vc[1] * new.c
                y_int = D * math.tan(math.asin(min(0.95, max(-0.95, vn_new / U_r)))) / sigma
            s_v, y_e = coords(new, x, y)
        sg = segs[j]
        if done:
            Ur, psi_r = 0.0, sg.course
            px, py = sg.ax + sg.L * sg.c, sg.ay + sg.L * sg.s
        else:
            Ur, q = U_r, y_e + sigma * y_int
            psi_r = sg.course - math.atan(q / D)
            px, py = sg.ax + s_v * sg.c, sg.ay + s_v * sg.s
        ru = psi_d + _wrap(psi_r - psi_d)
        rdot = omega**2 * (ru - psi_d) - 2 * zeta * omega * r_d
        Udot, zdot = (Ur - U) / T_U, (z_r - z_d) / T_z
        c, s = math.cos(psi_d), math.sin(psi_d)
        rows.append([px, py, z_d, 0, 0, psi_d, U * c, U * s, zdot, 0, 0, r_d,
                     Udot * c - U * r_d * s, Udot * s + U * r_d * c, -zdot / T_z, 0, 0, rdot,
                     U, 0, zdot, 0, 0, r_d, sg.line, done])
        psi1 = E[0, 0] * psi_d + E[0, 1] * r_d + E[0, 2] * ru
        r_d = E[1, 0] * psi_d + E[1, 1] * r_d + E[1, 2] * ru
        psi_d, U, z_d = psi1, aU * U + (1 - aU) * Ur, az * z_d + (1 - az) * z_r
        if not done:
            y_int += dt * D * y_e / (q * q + D * D)
        yint.append(y_int)
    return np.array(rows, dtype=float), np.array(yint)


def _fly_slipping(g, eta0, dt, n, v_slip=-0.1, current_east=0.1):
    """Kinematic underactuated vehicle: surge u_d, a 1 s heading loop, a body-fixed side-slip and a
    current to the east (so the learnt drift differs between courses); returns (poses, rows, y_int)."""
    x, y, psi = float(eta0[0]), float(eta0[1]), float(eta0[5])
    poses, rows, yint = [], [], []
    for i in range(n):
        eta = np.array([x, y, 0.0, 0.0, 0.0, psi])
        ref = g.step(i * dt, dt, eta)
        poses.append(eta)
        rows.append(_ref_row(ref))
        yint.append(g.y_int)
        v = v_slip + current_east * math.cos(psi)
        x += dt * (ref.nu_d[0] * math.cos(psi) - v * math.sin(psi))
        y += dt * (ref.nu_d[0] * math.sin(psi) + v * math.cos(psi))
        psi += dt * (ref.nu_d[5] + _wrap(ref.eta_d[5] - psi) / 1.0)
    return poses, np.array(rows), np.array(yint)


def test_ilos_function_matches_the_law_with_switching_handover_and_memory():
    # the racetrack of the default survey with U-turns (wheel-over switching, several short
    # segments) under a side-slip and a cross current: every handover rule is exercised
    lines = lawnmower_lines((0.0, 0.0), (30.0, 12.0), 0.0, 1.6, math.radians(60.0), 0.2, run_in=2.0)
    eta0 = np.array([-6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    kw = dict(U_r=0.3, T_U=10.0, T_z=2.0, omega=0.5, zeta=1.0, lookahead=2.5, sigma=0.2)
    g = IntegralLOSGuidance(lines, lead_in=20.0, line_order="racetrack", turn="u_turn", turn_diameter=4.0,
                            eta0=eta0, **kw)
    dt = 0.1
    poses, rows, yint = _fly_slipping(g, eta0, dt, 20000)
    want, want_yint = _ilos_law(g._segs, g._switch, eta0, dt, poses, kw["U_r"], kw["T_U"], kw["T_z"], kw["omega"],
                                kw["zeta"], kw["lookahead"], kw["sigma"])
    assert rows[-1, -1] == 1.0 and g.lines_completed == 8
    # same equations, same order: round-off only (positions ≈ 30 m, y_int ≈ 10 s)
    np.testing.assert_allclose(rows, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(yint, want_yint, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# LOS geometry and the first-order models, analytically


def test_los_cross_track_is_the_analytic_distance_from_a_straight_line():
    gamma = math.radians(35.0)
    a = np.array([2.0, -1.0])
    b = a + 50.0 * np.array([math.cos(gamma), math.sin(gamma)])
    g = LineOfSightGuidance([[*a, *b]], join="los", eta0=np.array([*a, 5.0, 0.0, 0.0, gamma]))
    rng = np.random.default_rng(3)
    for _ in range(50):
        p = a + rng.uniform(-5, 40, 2)
        eta = np.array([*p, 5.0, 0.0, 0.0, 0.0])
        ref = g.step(0.0, 0.1, eta)
        # signed distance, starboard positive: the cross product of the line direction and the offset
        want = math.cos(gamma) * (p[1] - a[1]) - math.sin(gamma) * (p[0] - a[0])
        # one rotation of coordinates ≈ 40 m: round-off ≲ 1e-13
        assert ref.on_line and ref.cross_track == pytest.approx(want, abs=1e-12)
        assert g.cross_track(eta + np.array([0.5, 0, 0, 0, 0, 0])) == pytest.approx(want - 0.5 * math.sin(gamma),
                                                                                    abs=1e-12)


def test_depth_model_under_a_sampled_ramp_is_the_closed_form_discrete_solution():
    # T_z ż_d + z_d = z_r with z_r = c + v·t sampled and held (ZOH): z_d[k+1] = a z_d[k] + (1 − a) z_r[k],
    # a = e^(−dt/T_z), solved in closed form: z_d[k] = z_r[k] − v dt/(1 − a) + (z₀ − c + v dt/(1 − a)) aᵏ.
    # The speed model from rest gives U_d(t) = U_r (1 − e^(−t/T_U)) exactly at the samples.
    dt, T_z, T_U, U_r, c, v = 0.1, 2.0, 10.0, 0.3, 12.0, 0.05
    eta0 = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    g = LineOfSightGuidance([[0.0, 0.0, 1000.0, 0.0]], U_r=U_r, T_U=T_U, T_z=T_z, eta0=eta0)
    k = np.arange(2000)
    z_r = c + v * dt * k
    refs = [g.step(i * dt, dt, eta0, z_ref=float(z_r[i])) for i in k]
    a = math.exp(-dt / T_z)
    beta = v * dt / (1 - a)
    want = z_r - beta + (eta0[2] - c + beta) * a ** k
    z_d = np.array([r.eta_d[2] for r in refs])
    # a linear recursion, stable (a < 1): round-off does not grow; 1e-10 m over a 10 m ramp
    np.testing.assert_allclose(z_d, want, rtol=0, atol=1e-10)
    # (4.7): ż_d = (z_r − z_d)/T_z at every sample
    np.testing.assert_allclose([r.eta_dot_d[2] for r in refs], (z_r - z_d) / T_z, rtol=0, atol=1e-12)
    U = np.array([r.nu_d[0] for r in refs])
    np.testing.assert_allclose(U, U_r * (1 - np.exp(-k * dt / T_U)), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# the interface of the step Functions


@pytest.mark.parametrize("make", [
    lambda: WaypointGuidance(THESIS_WAYPOINTS, eta0=THESIS_ETA0),
    lambda: LineOfSightGuidance([[0.0, 0.0, 30.0, 0.0], [30.0, 4.0, 0.0, 4.0]], eta0=np.zeros(6)),
    lambda: IntegralLOSGuidance([[0.0, 0.0, 30.0, 0.0], [30.0, 4.0, 0.0, 4.0]], eta0=np.zeros(6)),
])
def test_step_function_interface(make, tmp_path):
    g = make()
    f = g.prepare(0.1)
    ng = len(g.state_names)
    assert f is g.function and g.state.shape == (ng,)
    assert [f.name_in(i) for i in range(f.n_in())] == ["g", "eta", "nu", "z_ref", "z_ref_valid"]
    assert [f.name_out(i) for i in range(f.n_out())] == ["g_next", "ref"]
    assert [f.nnz_in(i) for i in range(f.n_in())] == [ng, 6, 6, 1, 1]
    assert [f.nnz_out(i) for i in range(f.n_out())] == [ng, len(REFERENCE_NAMES)] == [ng, 28]
    # calling the Function by hand is what step does
    eta = np.array([3.0, 1.0, 10.5, 0.0, 0.0, 0.2])
    g_next, ref_v = (np.array(v).ravel() for v in f(g.state, eta, np.zeros(6), 0.0, 0.0))
    ref = g.step(0.0, 0.1, eta)
    np.testing.assert_array_equal(g.state, g_next)
    assert _ref_row(ref).tolist() == _ref_row(reference_from_vector(ref_v)).tolist()
    # z_ref is used only when flagged valid: another value with the flag 0 changes nothing
    a = np.array(f(g.state, eta, np.zeros(6), 0.0, 0.0)[1]).ravel()
    b = np.array(f(g.state, eta, np.zeros(6), 1e6, 0.0)[1]).ravel()
    np.testing.assert_array_equal(a, b)
    c = np.array(f(g.state, eta, np.zeros(6), 14.0, 1.0)[1]).ravel()
    assert c[REFERENCE_NAMES.index("z_dot_d")] != a[REFERENCE_NAMES.index("z_dot_d")]
    # the cache key of compiled code: what the Function bakes in, plain data, equal for a twin
    twin = make()
    twin.prepare(0.1)
    assert json.loads(json.dumps(g.function_key)) == twin.function_key and g.function_key["dt"] == 0.1
    # one sample time per object
    with pytest.raises(InputError, match="dt"):
        g.step(0.1, 0.05, eta)
    # SX all the way: C code generates (no callbacks, no plugins)
    cg = ca.CodeGenerator(f"{f.name()}.c")
    cg.add(f)
    cg.generate(f"{tmp_path}/")
    assert (tmp_path / f"{f.name()}.c").stat().st_size > 0
    # resume is a state map: the speed filter restarts from rest, the depth filter at the vehicle
    g.resume(eta)
    assert g.state[g.state_names.index("U_d")] == 0.0 and g.state[g.state_names.index("z_d")] == eta[2]


def test_the_builder_is_usable_without_a_runtime_object():
    # the compiled engine composes the builder's Function: one sample from rest at η₀ = a waypoint
    # 10 m north gives ψ_r = 0 (4.2), U_r = 0.3, and the reference at rest at η₀
    f = waypoint_step_function([[10.0, 0.0, 5.0]], 0.1)
    g0 = np.array([0, 0, 0, 0.0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0])
    g1, ref = (np.array(v).ravel() for v in f(g0, np.array([0, 0, 5.0, 0, 0, 0.0]), np.zeros(6), 0.0, 0.0))
    r = reference_from_vector(ref)
    assert r.eta_d.tolist() == [0, 0, 5.0, 0, 0, 0] and r.waypoint == 0 and not r.done
    assert r.eta_ddot_d[0] == pytest.approx(0.3 / 30.0, rel=1e-12)  # U̇_d = U_r/T_U from rest (4.6)
    assert g1[9] == pytest.approx(0.3 * (1 - math.exp(-0.1 / 30.0)), rel=1e-12)  # exact ZOH of (4.6)
    assert math.isnan(r.cross_track) and not r.on_line


@pytest.mark.parametrize("zeta", [0.0, 0.3, 1.0 - 1e-7, 1.0, 1.0 + 1e-7, 1.7, 5.0])
@pytest.mark.parametrize("omega, dt", [(0.05, 0.05), (0.2, 0.05), (1.0, 0.2), (3.0, 1.0)])
def test_heading_zoh_closed_form_equals_expm(omega, zeta, dt):
    """The closed-form ZOH of the heading model (thesis 4.1) against scipy's matrix exponential of the
    augmented [[A, B], [0, 0]] dt: under-, critically and over-damped, and either side of ζ = 1 where the
    closed form switches to its series. 1e-13: both are exact to a few ulps of entries of order 1; the
    critical-damping series is exact to (q dt)⁴/120 < 1e-24 there."""
    from rovctl.guidance.reference import heading_zoh

    E = _heading_zoh(omega, zeta, dt)
    ref = (E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2])
    np.testing.assert_allclose(heading_zoh(omega, zeta, dt), ref, rtol=0, atol=1e-13)
