"""The MoorDyn umbilical against the analytic elastic catenary, its frames, and the spring model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import fsolve

from rovctl.errors import InputError
from rovctl.vessel.model import VesselModel
from rovctl.vessel.params import load_vessel
from rovctl.world.umbilical import MoorDynUmbilical, SpringUmbilical, UmbilicalConfig, scripted_trajectory

moordyn = pytest.importorskip("moordyn")

MODEL = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"


def elastic_catenary(L, h, v, w, EA):
    """Suspended elastic catenary (Irvine 1981, ch. 1): both ends free of the seabed.

    The lower end A sits h horizontally and v vertically below the upper end B; s is the
    unstretched arc length from A. With horizontal tension H and vertical tension V(s) = V_A + w s,

        x(s) = H/w [asinh(V(s)/H) − asinh(V_A/H)] + H s / EA
        z(s) = H/w [√(1 + (V(s)/H)²) − √(1 + (V_A/H)²)] + (V_A s + w s²/2) / EA,

    and x(L) = h, z(L) = v fix H and V_A. Returns H, V_A and the end tensions T_A, T_B.
    """

    def residual(p):
        H, VA = p
        VB = VA + w * L
        x = H / w * (math.asinh(VB / H) - math.asinh(VA / H)) + H * L / EA
        z = H / w * (math.sqrt(1 + (VB / H) ** 2) - math.sqrt(1 + (VA / H) ** 2)) + (VA * L + w * L * L / 2) / EA
        return [x - h, z - v]

    H, VA = fsolve(residual, [w * L / 2, 0.0], xtol=1e-13)
    return H, VA, math.hypot(H, VA), math.hypot(H, VA + w * L)


def _static_line(segments, psi=0.0):
    # a heavy line (wet weight ≈ 9.8 N/m) so the sag is large and the catenary clearly non-trivial
    cfg = UmbilicalConfig.from_dict(
        {
            "length": 150.0,
            "mass_per_length": 1.5,
            "EA": 1.0e6,
            "segments": segments,
            "settle_time": 0.0,
            "attachment": [0.0, 0.0, 0.0],
            "ic_threshold": 1e-6,
        }
    )
    # ROV end 100 m north of and 80 m below the ship
    return cfg, MoorDynUmbilical(cfg, [100.0, 0.0, 80.0, 0.0, 0.0, psi])


@pytest.fixture(scope="module")
def static40():
    cfg, md = _static_line(40)
    yield cfg, md
    md.close()


def test_static_line_matches_elastic_catenary(static40):
    cfg, md = static40
    H, VA, TA, TB = elastic_catenary(cfg.length, 100.0, 80.0, cfg.wet_weight_per_length, cfg.EA)
    F = md.force_ned
    # Tolerance 0.1 %: the lumped-mass line's static error is second order in the segment length
    # (measured 0.51 %, 0.13 %, 0.03 % for H at 10, 20, 40 segments); 0.1 % is 3× the 40-segment
    # error and far below the first-order error w·L/(2N·T) ≈ 4 % a wrong end-node lumping would give.
    assert -F[0] == pytest.approx(H, rel=1e-3)  # horizontal pull towards the ship (north is +x)
    assert F[1] == pytest.approx(0.0, abs=1e-9)  # the line hangs in the x–z plane
    assert F[2] == pytest.approx(-VA, rel=1e-3)  # V_A < 0: the line leaves the ROV downwards
    assert md.tension_rov == pytest.approx(TA, rel=1e-3)
    assert md.tension_top == pytest.approx(TB, rel=1e-3)
    top = md.force_top_ned
    assert top[0] == pytest.approx(H, rel=1e-3)  # same H at both ends: no horizontal load on the line
    assert top[2] == pytest.approx(VA + cfg.wet_weight_per_length * cfg.length, rel=1e-3)


def test_static_error_is_second_order_in_segments(static40):
    # Halving the segment length must cut the error by ≈ 4 (second order); accept > 2.5 so that a
    # first-order scheme (ratio 2) fails.
    cfg40, md40 = static40
    cfg20, md20 = _static_line(20)
    try:
        H = elastic_catenary(150.0, 100.0, 80.0, cfg40.wet_weight_per_length, cfg40.EA)[0]
        e20 = abs(-md20.force_ned[0] - H)
        e40 = abs(-md40.force_ned[0] - H)
    finally:
        md20.close()
    assert e20 / e40 > 2.5


def test_body_frame_force_is_rotated_ned_force():
    # The NED force depends on where the attachment point is, not on the heading; the body force
    # is Rᵀ f_n and the moment r × F_b. Same attachment position reached with two headings.
    cfg = UmbilicalConfig.from_dict({"settle_time": 0.0, "attachment": [0.5, 0.2, -0.4]})
    out = []
    for psi in (0.0, 1.1):
        R = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        p_co = np.array([40.0, 10.0, 30.0]) - R @ cfg.attachment  # CO such that the point is fixed
        with MoorDynUmbilical(cfg, [*p_co, 0.0, 0.0, psi]) as md:
            out.append((R, md.force_ned.copy(), md.tau_ext.copy()))
    (R0, f0, t0), (R1, f1, t1) = out
    # 1e-6 relative: the same static solve from the same geometry, only round-off differs
    np.testing.assert_allclose(f1, f0, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(t1[:3], R1.T @ f0, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(t1[3:], np.cross(cfg.attachment, R1.T @ f0), rtol=1e-6, atol=1e-6)


def test_current_drags_the_line_downstream():
    # A current flowing east (NED +y) must pull the ROV end towards +y once the line has settled:
    # Morison drag acts along the relative flow. Without current there is no y force at all.
    cfg = UmbilicalConfig.from_dict({"settle_time": 60.0, "attachment": [0.0, 0.0, 0.0], "segments": 20})
    with MoorDynUmbilical(cfg, [60.0, 0.0, 30.0, 0.0, 0.0, 0.0], current=[0.0, 0.3, 0.0]) as md:
        f_east = md.force_ned[1]
    # Drag on the 150 m line of 25 mm at 0.3 m/s: ½ρ C_d d L V² ≈ 130 N if all of it were normal to
    # the flow; a fraction of it reaches the ROV end. Require a clear eastward pull > 5 N.
    assert f_east > 5.0
    assert f_east < 0.5 * 1025 * 1.2 * 0.025 * 150 * 0.3**2


def test_moving_rov_force_stays_finite_and_bounded():
    # Fly 60 s of the thesis mission's first leg at 0.3 m/s: the force must stay finite, and its
    # magnitude within the line's total wet weight plus the drag of the whole line at the ROV's
    # speed (an upper bound on what the tether can transmit quasi-statically).
    cfg = UmbilicalConfig.from_dict({"settle_time": 10.0, "segments": 20})
    t, eta, nu = scripted_trajectory([[10.0, 10.0, 10.0], [60.0, 20.0, 15.0]], 0.3, 0.1, hold=5.0)
    n = 650
    with MoorDynUmbilical(cfg, eta[0]) as md:
        forces = [md.step(t[k] - t[k - 1], eta[k - 1], nu[k - 1]) for k in range(1, n)]
    F = np.linalg.norm(np.array(forces)[:, :3], axis=1)
    bound = cfg.wet_weight_per_length * cfg.length + 0.5 * 1025 * cfg.cd_normal * cfg.diameter * cfg.length * 0.3**2
    assert np.all(np.isfinite(F))
    assert F.max() < bound


def test_spring_model_equals_the_thesis_cable_term():
    # Independent reference: the thesis model itself. The plant with K_cd set to zero plus the
    # spring's force as τ_ext must give the same ẋ as the thesis plant with its K_cd term.
    params = load_vessel(MODEL)
    spring = SpringUmbilical(params)
    x = np.array([12.0, -3.0, 9.0, 0.05, -0.02, 0.7, 0.3, 0.1, 0.0, 0.0, 0.01, 0.02])
    tau = np.array([50.0, -20.0, 10.0, 0.0, 0.0, 5.0])
    full = VesselModel(params)
    no_spring = VesselModel(params.replace(K_cd=np.zeros(6)))
    xdot_ref = np.array(full.dynamics_env(x, tau, full.theta_nominal, np.zeros(3), np.zeros(6))).ravel()
    tau_ext = spring.step(0.1, x[:6], x[6:])
    xdot = np.array(no_spring.dynamics_env(x, tau, no_spring.theta_nominal, np.zeros(3), tau_ext)).ravel()
    np.testing.assert_allclose(xdot, xdot_ref, rtol=1e-12, atol=1e-12)  # same arithmetic, round-off only
    # thesis sign: K_cd = −10 pushes away from η_cd = 0
    assert tau_ext[0] == pytest.approx(10.0 * 12.0)


def test_umbilical_table_validation():
    with pytest.raises(InputError, match="umbilical.lenght: unknown key"):
        UmbilicalConfig.from_dict({"lenght": 100.0}, source="v.toml")
    with pytest.raises(InputError, match="not both"):
        UmbilicalConfig.from_dict({"mass_per_length": 0.6, "density": 1200.0})
    with pytest.raises(InputError, match="umbilical.segments"):
        UmbilicalConfig.from_dict({"segments": 0})
    cfg = UmbilicalConfig.from_dict({"density": 1300.0, "diameter": 0.02})
    assert cfg.mass_per_length == pytest.approx(1300.0 * math.pi * 0.02**2 / 4)


def test_rov_out_of_reach_is_an_input_error():
    # 10 segments: 40 segments of 1.25 m would need a step below 0.8 ms (the axial stability check)
    cfg = UmbilicalConfig.from_dict({"length": 50.0, "settle_time": 0.0, "segments": 10})
    with pytest.raises(InputError, match="beyond the tether length"):
        MoorDynUmbilical(cfg, [100.0, 0.0, 30.0, 0.0, 0.0, 0.0])
