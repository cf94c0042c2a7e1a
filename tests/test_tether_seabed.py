"""The MoorDyn tether lying on the seabed: stable at the plant step, static tension against the
analytic catenary with touchdown, passivity over a run, and the stability bound it is chosen by."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from rovctl.errors import InputError, ModelError
from rovctl.world.umbilical import (
    SEABED_OMEGA_DT,
    MoorDynUmbilical,
    UmbilicalConfig,
    rk_stable_omega_dt,
    scripted_trajectory,
)

moordyn = pytest.importorskip("moordyn")

DEPTH = 30.0  # m, a flat seabed
LENGTH = 150.0  # m, the default Minerva tether length: most of it rests on a 30 m seabed


def catenary_with_touchdown(L, h, X, w, EA):
    """Elastic catenary with a frictionless touchdown (Irvine 1981 ch. 1; Faltinsen 1990 §8.1).

    The ship end is h above the seabed and X horizontally from the far end, which lies on the
    seabed; a length L − L_s rests on the seabed with the same horizontal tension H, stretched by
    H/EA. The suspended length L_s leaves the seabed horizontally, so

        x_s = H/w asinh(w L_s/H) + H L_s/EA,   h = H/w [√(1 + (w L_s/H)²) − 1] + w L_s²/(2 EA),
        X = (L − L_s)(1 + H/EA) + x_s,

    and the ship-end tension is T = √(H² + (w L_s)²). Returns H, L_s, T.
    """

    def residual(p):
        H, Ls = p
        xs = H / w * math.asinh(w * Ls / H) + H * Ls / EA
        z = H / w * (math.sqrt(1 + (w * Ls / H) ** 2) - 1) + w * Ls**2 / (2 * EA)
        return [(L - Ls) * (1 + H / EA) + xs - X, z - h]

    H, Ls = fsolve(residual, [w * h, 0.6 * L], xtol=1e-13)
    return H, Ls, math.hypot(H, w * Ls)


def _config(**kw):
    # a heavy line (wet weight 9.8 N/m) so the touchdown geometry is pronounced
    base = {"length": LENGTH, "mass_per_length": 1.5, "segments": 40, "water_depth": DEPTH, "attachment": [0.0, 0.0, 0.0]}
    return UmbilicalConfig.from_dict({**base, **kw})


def test_rk2_stability_bound_is_the_analytic_one():
    # Independent reference: the closed forms of R(z) = 1 + z + z²/2 (Hairer & Wanner 1996, IV.2).
    # Critically damped: double root z = −x, stable to x = 2. Over-damped: the fast root
    # ω(ζ + √(ζ²−1)) reaches −2. RK4 on the imaginary axis: x = 2√2. 1e-6: the bisection's tolerance.
    assert rk_stable_omega_dt(1.0, "RK2") == pytest.approx(2.0, rel=1e-6)
    for zeta in (1.5, 13.0):
        assert rk_stable_omega_dt(zeta, "RK2") == pytest.approx(2.0 / (zeta + math.sqrt(zeta**2 - 1)), rel=1e-6)
    assert rk_stable_omega_dt(1e-12, "RK4") == pytest.approx(2.0 * math.sqrt(2.0), rel=1e-5)
    assert rk_stable_omega_dt(0.5, "AB3") is None  # multistep schemes are not checked


def test_moordyn_default_contact_is_rejected_and_diverges():
    # MoorDyn's own kBot = 3e6 Pa/m, cBot = 3e5 Pa·s/m on the default 25 mm cable: ζ_c ≈ 18, so the
    # fast contact eigenvalue −cBot·d/m_l = −12 500 /s needs dt < 1.6e-4 s under RK2. At the default
    # 1e-3 s the file is rejected up front, naming the key; bypassing the check shows the divergence
    # the bound predicts (within 0.02 s of lying on the seabed).
    with pytest.raises(InputError, match=r"umbilical\.seabed_damping: .*seabed mode"):
        UmbilicalConfig.from_dict({"water_depth": DEPTH, "seabed_stiffness": 3e6, "seabed_damping": 3e5})
    cfg = dataclasses.replace(UmbilicalConfig.from_dict({"water_depth": DEPTH, "settle_time": 0.0}),
                              seabed_stiffness=3e6, seabed_damping=3e5)
    with MoorDynUmbilical(cfg, [20.0, 0.0, 28.0, 0.0, 0.0, 0.0]) as md, pytest.raises(ModelError):
        for _ in range(5):
            md.step(0.1, [20.0, 0.0, 28.0, 0.0, 0.0, 0.0], np.zeros(6))
    # the derived contact: critically damped at ω_c·dt = 0.5, a factor 4 inside the RK2 bound
    kb, cb = UmbilicalConfig.from_dict({"water_depth": DEPTH}).seabed_contact
    m, d, dt = 0.6, 0.025, 1e-3
    assert math.sqrt(kb * d / m) * dt == pytest.approx(SEABED_OMEGA_DT, rel=1e-12)
    assert cb * d / (2 * m * math.sqrt(kb * d / m)) == pytest.approx(1.0, rel=1e-12)


def test_line_on_the_seabed_matches_the_catenary_with_touchdown():
    # Ship at the surface, far end on the seabed 130 m away: 150 m of line, ≈ 36 m suspended.
    cfg = _config(settle_time=0.0, ic_threshold=1e-6)
    H, Ls, T = catenary_with_touchdown(LENGTH, DEPTH, 130.0, cfg.wet_weight_per_length, cfg.EA)
    with MoorDynUmbilical(cfg, [130.0, 0.0, DEPTH, 0.0, 0.0, 0.0]) as md:
        F, top = md.force_ned, md.force_top_ned
        seabed = sum(moordyn.GetLineNodeSeabedForce(md._line, i)[2] for i in range(cfg.segments + 1))
        tension_top = md.tension_top
    # Tolerance 1 %: the touchdown falls between nodes (3.75 m apart), a first-order error in the
    # suspended length; measured 0.35 % in H and 0.16 % in T at 40 segments, 5 % in H at 20.
    assert -F[0] == pytest.approx(H, rel=1e-2)  # the lying part carries H to the far end (no friction)
    assert top[0] == pytest.approx(H, rel=1e-2)
    assert tension_top == pytest.approx(T, rel=1e-2)
    # Vertical equilibrium of the whole line (a physical law, not the catenary): ship-end force,
    # seabed reaction and far-end force carry the wet weight w·L; 0.5 %: node lumping at the ends.
    w_total = cfg.wet_weight_per_length * LENGTH
    assert top[2] + seabed + F[2] == pytest.approx(w_total, rel=5e-3)
    # and the seabed carries the lying length, w (L − L_s), within the touchdown's half segment
    assert abs(seabed - cfg.wet_weight_per_length * (LENGTH - Ls)) < cfg.wet_weight_per_length * cfg.length / cfg.segments


def test_dragging_the_line_across_the_seabed_is_passive():
    # The ROV 2 m above the seabed, 100 m from the ship, runs 12 m across at 0.3 m/s at a 0.05 s plant
    # step, then holds for 5 s; most of the line lies on the seabed. In still water the line is
    # passive: its mechanical energy (kinetic + wet-weight potential + elastic) can grow only by the
    # work the ROV does on it, E(t) − E(0) ≤ W(t) = ∫ −F·v dt. An unstable contact injects energy and
    # breaks this long before it shows as NaN.
    cfg = _config(settle_time=10.0)
    n, l = cfg.segments, cfg.length / cfg.segments
    A = math.pi * cfg.diameter**2 / 4
    m_node = (cfg.mass_per_length + cfg.water_density * cfg.ca_normal * A) * l  # upper bound on the node inertia
    w_node = cfg.wet_weight_per_length * l

    def energy(md):
        p = md.node_positions()[1:-1]  # internal nodes; the end points are driven, not integrated
        v = np.array([moordyn.GetLineNodeVel(md._line, i) for i in range(1, n)])
        stretch = np.linalg.norm(np.diff(md.node_positions(), axis=0), axis=1) - l
        return 0.5 * m_node * np.sum(v**2) - w_node * np.sum(p[:, 2]) + np.sum(0.5 * cfg.EA / l * np.maximum(stretch, 0) ** 2)

    dt = 0.05
    _, eta, nu = scripted_trajectory([[100.0, 0.0, DEPTH - 2.0], [100.0, 12.0, DEPTH - 2.0]], 0.3, dt, hold=2.0, accel=0.1)
    eta = np.vstack([eta, np.repeat(eta[-1:], 100, axis=0)])
    nu = np.vstack([nu, np.zeros((100, 6))])
    excess, work = [], 0.0
    with MoorDynUmbilical(cfg, eta[0]) as md:
        E0 = energy(md)
        for k in range(len(eta) - 1):
            f0 = md.force_ned.copy()
            md.step(dt, eta[k], nu[k])
            work += -0.5 * (f0 + md.force_ned) @ nu[k, :3] * dt  # ψ = 0: body velocity = NED velocity
            excess.append(energy(md) - E0 - work)
        assert np.all(np.isfinite(md.node_positions()))
    # 0.5 J: the trapezoid estimate of W and the node-inertia upper bound (the energies here are
    # ≈ 36 J of work and ≈ 2 J kinetic); measured max excess −0.06 J.
    assert max(excess) < 0.5
    assert work > 10.0  # the ROV did work on the line: the check is not vacuous


def _paper_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bluerov2_paper.py"
    spec = importlib.util.spec_from_file_location("bluerov2_paper", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_paper_script_helix_is_the_papers_path():
    # scripts/bluerov2_paper.py's monopile path against [P] §9's stated conditions: radius 4 m (6 m pile,
    # 1 m stand-off), start (−2.83, −2.83, 25) m with ψ = −0.75π, 0.2 m/s along the path, 25 → 5 m in
    # 900 s. The body velocity must be the NED velocity rotated by −ψ (finite differences of η).
    mod = _paper_script()
    t, eta, nu = mod.helix(900.0, dt=0.5)
    np.testing.assert_allclose(eta[0, :3], [-2.828, -2.828, 25.0], atol=1e-3)  # [P] prints 2 decimals
    assert eta[0, 5] == pytest.approx(-0.75 * math.pi)
    np.testing.assert_allclose(np.hypot(eta[:, 0], eta[:, 1]), 4.0, rtol=1e-12)
    assert eta[-1, 2] == pytest.approx(5.0, abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(nu[:, :3], axis=1), 0.2, rtol=1e-12)
    v_fd = np.gradient(eta[:, :3], t, axis=0)[1:-1]  # central differences: O(dt²) ≈ 1e-5 m/s here
    psi = eta[1:-1, 5]
    u = np.cos(psi) * v_fd[:, 0] + np.sin(psi) * v_fd[:, 1]
    v = -np.sin(psi) * v_fd[:, 0] + np.cos(psi) * v_fd[:, 1]
    np.testing.assert_allclose(np.column_stack([u, v, v_fd[:, 2]]), nu[1:-1, :3], atol=1e-4)
