"""Reproduce von Benzon et al. 2022 ([P], J. Mar. Sci. Eng. 10, 1898) where rovctl can, and write the table.

Three reproductions, each printed as a row of a markdown table "paper vs rovctl" (README, "BlueROV2: the
paper against rovctl"):

1. **Table 4, steady maximum speeds** under the ±30 N set-up (models/bluerov2_heavy_symmetric.toml): the
   scalar balance D_l v + D_q v|v| = F_max with F_max the LP authority of T within ±30 N per thruster
   (the same computation as tests/test_bluerov2.py::test_steady_speeds_of_table_4, which also checks it
   against a 6-DOF simulation). The paper's rotation rates are measured, not a model figure: not compared.
2. **§6, the tether free-float demo**: the BlueROV2 with its thrusters off on a 15 m MoorDyn tether from
   the origin, current (0.3536, 0.3536, 0) m/s NED, start (0, 0, 15) m, [P] Table A1's tether; the
   extended-form plant (models/bluerov2_heavy.toml) integrated with the tether coupled at every 0.01 s
   step. Compared: the time the tether straightens, the final position (Fig. 8) and force (Fig. 9).
3. **§9, Table 9, the monopile case's tether force**: the vehicle on [P]'s helix around the 6 m pile (1 m
   stand-off, radius 4 m, 25 → 5 m depth at 0.2 m/s along the path, ≈ 900 s, heading radially outward as
   η₀'s −0.75π at (−2.83, −2.83)), the 35 m tether in the (0.21, 0.21, 0) m/s current, its body-frame force
   statistics: mean |F_i| and the mean of the largest 5 % per axis. The vehicle follows the helix
   kinematically (the paper's SMC is not in rovctl, and Table 9 is a property of the tether along the
   path); the tether's upper end, the turning sense and the tether's attachment point are not given in
   [P]: rovctl's assumptions are printed with the table.

Usage::

    python scripts/bluerov2_paper.py [--out FILE.md] [--quick]

``--quick`` shortens the monopile helix to 120 s and the free float to 60 s (the smoke test). The full
run takes a few minutes of CPU. The tether's EA is lowered from [P]'s 2.8e6 N to 1e5 N (see TETHER).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import scipy.optimize as so

ROOT = Path(__file__).resolve().parents[1]

# [P] Table A1's tether (notes §1): m 0.043 kg/m, d 7.5 mm, C⊥ 1.2, C∥ 0.01, E 6.437e10 N/m²
TETHER = {
    "diameter": 0.0075,
    "mass_per_length": 0.043,
    # [P]'s E gives EA = E π d²/4 = 2.844e6 N: with the 13.5 kg vehicle on 15 m of it, a spring of
    # ω = √(EA/L / m) ≈ 97 rad/s, which the plant's explicit coupling (the tether force held over each
    # 0.01 s step) does not integrate stably (measured: NaN in the first step). EA = 1e5 N stretches the
    # line by 0.035 % at 35 N (5 mm over 15 m): the geometry and forces are those of an inextensible line
    # either way, and ω ≈ 18 rad/s couples stably.
    "EA": 1.0e5,
    "cd_normal": 1.2,
    "cd_axial": 0.01,
    "water_density": 1000.0,  # [P]'s "Lab" water
    "gravity": 9.82,
    "segments": 10,
    "time_step": 5e-4,  # s: 0.46 of the axial bound for 1.5 m segments (15 m), 0.2 for 3.5 m (35 m)
}

#: [P] Table A1's axial stiffness, for the record (see TETHER["EA"])
EA_PAPER = 6.437e10 * math.pi * 0.0075**2 / 4.0


def steady_speeds() -> list[dict]:
    """[P] Table 4's surge, sway and heave speeds from the ±30 N set-up (see the module docstring)."""
    from rovctl import load_vessel
    from rovctl.studies.controllability import pure_authority
    from rovctl.vessel.thrusters import force_bounds, thrust_configuration

    p = load_vessel(ROOT / "models" / "bluerov2_heavy_symmetric.toml")
    T = thrust_configuration(p)
    lo, hi = force_bounds(p)
    WB = p.W - p.B
    rows = []
    for j, name, paper in ((0, "surge", 0.73), (1, "sway", 0.63), (2, "heave (down)", 0.71)):
        _, f_max = pure_authority(T, lo, hi, np.eye(6)[j])
        bias = WB if j == 2 else 0.0
        v = so.brentq(lambda v, j=j, f=f_max + bias: p.D_l[j] * v + p.D_q[j] * v * abs(v) - f, 0, 5, xtol=1e-14)
        rows.append({"item": f"Table 4: max {name} speed", "paper": f"{paper:.2f} m/s", "rovctl": f"{v:.3f} m/s",
                     "diff": f"{100 * (v / paper - 1):+.1f} %"})
    v_up = so.brentq(lambda v: p.D_l[2] * v + p.D_q[2] * v * v - (120.0 - WB), 0, 5, xtol=1e-14)
    rows.append({"item": "Table 4: max heave speed (up, against W − B = 0.98 N)", "paper": "0.71 m/s",
                 "rovctl": f"{v_up:.3f} m/s", "diff": f"{100 * (v_up / 0.71 - 1):+.1f} %"})
    return rows


def free_float(duration: float = 200.0) -> dict:
    """[P] §6: thrusters off, 15 m tether from the origin, 0.5 m/s current towards 45° (see the docstring)."""
    from rovctl import load_vessel
    from rovctl.vessel.model import VesselModel
    from rovctl.vessel.plant import Plant
    from rovctl.world.umbilical import MoorDynUmbilical, UmbilicalConfig

    p = load_vessel(ROOT / "models" / "bluerov2_heavy.toml")
    model = VesselModel(p, "extended")
    current = np.array([0.3536, 0.3536, 0.0])
    # attached at the body origin (the CG): [P] gives no attachment point; the tether starts straight
    # down from the origin to the vehicle at 15 m, still water for its shape (no settling)
    cfg = UmbilicalConfig.from_dict({**TETHER, "length": 15.0, "attachment": [0.0, 0.0, 0.0], "top": [0.0, 0.0, 0.0],
                                     "water_depth": 100.0, "settle_time": 0.0})
    dt, period = 0.01, 0.1
    eta0 = np.array([0.0, 0.0, 14.99, 0.0, 0.0, 0.0])  # 1 cm inside the tether's reach
    plant = Plant(model, model.theta_nominal, np.concatenate([eta0, np.zeros(6)]), dt, period, native=False)
    t, pos, force = [0.0], [eta0[:3].copy()], [0.0]
    with MoorDynUmbilical(cfg, eta0, current=current) as md:
        def coupled(h, x):
            return md.step(h, x[:6], x[6:])

        for k in range(round(duration / period)):
            x = plant.step(period, np.zeros(6), current, coupled=coupled)
            t.append((k + 1) * period)
            pos.append(x[:3].copy())
            force.append(md.tension_rov)
    t, pos, force = np.array(t), np.array(pos), np.array(force)
    dist = np.linalg.norm(pos, axis=1)
    # "the tether straightens": the vehicle first reaches 99.5 % of the tether length from the origin
    # after having swung away from under it (distance first drops below 14.9 m as it is swept downstream)
    taut = None
    swept = np.nonzero(dist < 14.9)[0]
    if swept.size:
        later = np.nonzero((np.arange(len(t)) > swept[0]) & (dist > 0.995 * 15.0))[0]
        taut = float(t[later[0]]) if later.size else None
    last = t >= t[-1] - 20.0
    return {"t": t, "pos": pos, "force": force, "taut_s": taut, "final_pos": pos[-1], "final_dist": dist[-1],
            "final_force": float(np.mean(force[last])), "force_std_last20": float(np.std(force[last]))}


def helix(duration: float = 900.0, dt: float = 0.1):
    """[P] §9's inspection path: radius 4 m about the pile at the origin, 25 → 5 m at 0.2 m/s along the path.

    Returns t (N,), eta (N, 6) and nu (N, 6) (body velocity) of the kinematic vehicle; heading radially
    outward (η₀'s ψ = −0.75π at (−2.83, −2.83)), counter-clockwise seen from above (rovctl's assumption).
    """
    r, speed, z0, z1 = 4.0, 0.2, 25.0, 5.0
    full = 900.0
    w_rate = speed * math.sqrt(1.0 - ((z0 - z1) / (speed * full)) ** 2) / r  # rad/s about the pile
    w_rate = -w_rate  # counter-clockwise seen from above in NED (x north, y east): ψ decreasing
    zdot = -(z0 - z1) / full
    t = np.arange(0.0, duration + 0.5 * dt, dt)
    a = -0.75 * math.pi + w_rate * t
    eta = np.column_stack([r * np.cos(a), r * np.sin(a), z0 + zdot * t, 0 * t, 0 * t, a])
    v_ned = np.column_stack([-r * w_rate * np.sin(a), r * w_rate * np.cos(a), np.full_like(t, zdot)])
    from rovctl.vessel.model import rotations

    nu = np.zeros_like(eta)
    nu[:, 0:3] = np.einsum("nji,nj->ni", rotations(eta[:, 3:6]), v_ned)  # v_body = R(Θ)ᵀ v_ned, the model's R
    nu[:, 5] = w_rate
    return t, eta, nu


def monopile(duration: float = 900.0) -> dict:
    """[P] Table 9's statistics of the tether's body-frame force along the helix (see the docstring)."""
    from rovctl.world.umbilical import MoorDynUmbilical, UmbilicalConfig

    cfg = UmbilicalConfig.from_dict({**TETHER, "length": 35.0, "attachment": [-0.20, 0.0, -0.10],
                                     "top": [0.0, -5.0, 0.0], "water_depth": 40.0, "settle_time": 60.0})
    t, eta, nu = helix(duration)
    current = np.array([0.21, 0.21, 0.0])
    F = np.zeros((len(t), 3))
    with MoorDynUmbilical(cfg, eta[0], current=current) as md:
        F[0] = md.tau_ext[:3]
        for k in range(1, len(t)):
            F[k] = md.step(t[k] - t[k - 1], eta[k - 1], nu[k - 1])[:3]
    keep = t >= min(20.0, t[-1] / 2)  # [P]: the vehicle is on the path within 20 s
    out = {}
    for i, ax in enumerate("xyz"):
        a = np.abs(F[keep, i])
        top = np.sort(a)[-max(1, round(0.05 * a.size)):]
        out[ax] = (float(a.mean()), float(top.mean()))
    out["norm_mean"] = float(np.linalg.norm(F[keep], axis=1).mean())
    return out


PAPER_TABLE9 = {"x": (21.1, 31.9), "y": (19.3, 28.7), "z": (12.2, 21.2)}


def table(quick: bool = False) -> str:
    t0 = time.process_time()
    rows = steady_speeds()
    ff = free_float(60.0 if quick else 200.0)
    fp = ff["final_pos"]
    rows.append({"item": "§6 free float: tether straight after", "paper": "≈ 30 s",
                 "rovctl": "—" if ff["taut_s"] is None else f"{ff['taut_s']:.0f} s", "diff": ""})
    rows.append({"item": "§6 free float: final position (Fig. 8)", "paper": "(9.68, 9.94, 5.70) m, 15.0 m out",
                 "rovctl": f"({fp[0]:.2f}, {fp[1]:.2f}, {fp[2]:.2f}) m, {ff['final_dist']:.2f} m out", "diff": ""})
    rows.append({"item": "§6 free float: steady tether force (Fig. 9)", "paper": "constant from 150 s, within 0–35 N",
                 "rovctl": f"{ff['final_force']:.1f} N (σ {ff['force_std_last20']:.2f} N over the last 20 s)",
                 "diff": ""})
    mp = monopile(120.0 if quick else 900.0)
    for ax in "xyz":
        (pm, p5), (rm, r5) = PAPER_TABLE9[ax], mp[ax]
        rows.append({"item": f"Table 9: mean \\|F_{ax}\\|", "paper": f"{pm:.1f} N", "rovctl": f"{rm:.1f} N",
                     "diff": f"{100 * (rm / pm - 1):+.0f} %"})
        rows.append({"item": f"Table 9: mean of the largest 5 % of \\|F_{ax}\\|", "paper": f"{p5:.1f} N",
                     "rovctl": f"{r5:.1f} N", "diff": f"{100 * (r5 / p5 - 1):+.0f} %"})
    # A physical bound, not a simulation: the Morison drag on the whole 35 m tether if all of it stood
    # normal to the current, ½ ρ C⊥ d L U². A slack tether cannot pull harder than the drag on it.
    U = math.hypot(0.21, 0.21)
    bound = 0.5 * TETHER["water_density"] * TETHER["cd_normal"] * TETHER["diameter"] * 35.0 * U**2
    rows.append({"item": "Table 9 check: drag on the whole 35 m tether, all normal to the 0.30 m/s current",
                 "paper": "—", "rovctl": f"{bound:.1f} N (and {100 * mp['norm_mean'] / bound:.0f} % of it reaches "
                 f"the vehicle: mean ‖F‖ {mp['norm_mean']:.1f} N)", "diff": ""})
    lines = ["| item | paper [P] | rovctl | rovctl vs paper |", "|---|---|---|---|"]
    lines += [f"| {r['item']} | {r['paper']} | {r['rovctl']} | {r['diff']} |" for r in rows]
    lines.append("")
    lines.append(f"(`python scripts/bluerov2_paper.py{' --quick' if quick else ''}`, {time.process_time() - t0:.0f} s CPU"
                 f"{'; --quick: 60 s of free float, 120 s of helix' if quick else ''})")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="also write the markdown table to this file")
    ap.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    args = ap.parse_args(argv)
    text = table(args.quick)
    sys.stdout.write(text)
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
