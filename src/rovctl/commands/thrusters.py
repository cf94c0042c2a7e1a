"""``rovctl thrusters``: thrust configuration, force bounds, actuated DOFs, roll and pitch modes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "thrusters",
        help=summary,
        description="Print the thrust configuration matrix T (6×n), each thruster's force bounds (from the rpm "
        "limit, the measured thrust chart or the symmetric limit of the vessel file), the rank of T and which DOFs "
        "are actuated (also with each thruster failed), the roll and pitch natural periods and damping "
        "of the linearised model, the steady roll/pitch offsets under a cable force, and what the placement "
        "of the vertical thrusters does to roll and pitch authority.",
    )
    p.add_argument("--model", required=True, type=Path, help="vessel file (models/*.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of text")
    p.add_argument("--cable-force", default="-24,0,0", metavar="FN,FE,FD",
                   help="umbilical force on the vehicle, NED, N (default: 24 N aft; write --cable-force=-24,0,0 when the "
                   "first value is negative)")
    p.add_argument("--attachment", default=None, metavar="X,Y,Z",
                   help="umbilical attachment in the body frame, m (default: the model file's or 0,0,-0.4)")
    p.set_defaults(func=run)


def parse_vector(text: str, n: int, what: str, limit: float | None = None, unit: str = "") -> np.ndarray:
    """``"a,b,c"`` → array of n finite floats (InputError naming ``what`` otherwise).

    ``limit``: largest allowed magnitude of an entry (``unit`` names its unit in the message).
    """
    parts = [s.strip() for s in str(text).split(",")]
    try:
        v = np.array([float(s) for s in parts])
    except ValueError:
        raise InputError(f"must be {n} comma-separated numbers, got {str(text)[:80]!r}", key=what) from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise InputError(f"must be {n} comma-separated finite numbers, got {str(text)[:80]!r}", key=what)
    if limit is not None and np.max(np.abs(v)) > limit:
        raise InputError(f"|value| must be at most {limit:g}{' ' + unit if unit else ''}, got {str(text)[:80]!r}",
                         key=what)
    return v


def report(model, cable_force, attachment=None) -> dict:
    """Everything ``rovctl thrusters`` prints, as a JSON-able dict."""
    from ..studies.controllability import (
        actuation,
        pbh_ranks,
        roll_pitch_modes,
        steady_offsets,
        vertical_placement_sweep,
    )
    from ..vessel.params import DOF_NAMES
    from ..vessel.thrusters import (
        command_limits,
        dof_capacity,
        force_bounds,
        lumped_configuration,
        neutral_command,
        sway_lost,
        thrust_configuration,
        vertical_thrusters,
    )

    p = model.params
    act = actuation(p)
    u_min, u_max = force_bounds(p)
    T = thrust_configuration(p)
    c_lo, c_hi = command_limits(p)
    thrust_map = {"kind": p.thrust_map, "command_min": c_lo, "command_max": c_hi,
                  "command_neutral": neutral_command(p),
                  "command_unit": {"sqrt": "rpm", "chart": "us", "linear": "1"}[p.thrust_map]}
    if p.thrust_map == "chart":
        thrust_map.update(voltage=p.thrust_chart.voltage, dead_band_us=list(p.thrust_chart.dead_band),
                          source=p.thrust_chart.source)
    if p.thrust_map == "linear":
        thrust_map["force_max"] = p.force_max
    # the capacity per DOF of the box alone, Σ_i |T_ji| max(|u_min,i|, u_max,i) (N, N·m): the LP's pure
    # authority below is the attainable part with the other DOFs held at zero
    capacity = dof_capacity(T, u_min, u_max).tolist()
    failed_single = {}
    for i, name in enumerate(p.thruster_names):
        mask = np.zeros(len(p.thrusters), bool)
        mask[i] = True
        failed_single[name] = {**actuation(p, [name]).as_dict(), "sway_lost": bool(sway_lost(T, mask))}
    _, T4 = lumped_configuration(p)
    modes = roll_pitch_modes(model)
    cable = [float(v) for v in cable_force]
    return {
        "thrusters": list(p.thruster_names),
        "T": np.where(np.abs(act.T) < 1e-12, 0.0, act.T).tolist(),
        "T4": T4.tolist(),
        "u_min": u_min.tolist(),
        "u_max": u_max.tolist(),
        "thrust_map": thrust_map,
        "capacity": dict(zip(DOF_NAMES, capacity)),
        "rpm_max": p.rpm_max,
        "positions": [t.position.tolist() for t in p.thrusters],
        "directions": [t.direction.tolist() for t in p.thrusters],
        "h_forward": [t.h_forward for t in p.thrusters],
        "h_reverse": [t.h_reverse for t in p.thrusters],
        **act.as_dict(),
        "not_independent": [d for d in DOF_NAMES if d not in act.independent],
        "linear_controllable": pbh_ranks(model)["controllable"],
        "modes": {k: v.as_dict() for k, v in modes.items()},
        "cable_force_ned": cable,
        "steady_offsets": {
            "rovctl": steady_offsets(model, cable, attachment),
            "thesis": steady_offsets(model, cable, attachment, allocation="thesis"),
        },
        "failed_single": failed_single,
        # the sweep moves a pair of verticals (Minerva's layout); other layouts have none to move
        "vertical_placement": vertical_placement_sweep(p) if len(vertical_thrusters(p)) == 2 else [],
    }


def run(args) -> int:
    from .. import load_model
    from ..io import to_jsonable

    # sane magnitudes: larger values overflowed the roll/pitch equilibrium solve (10³⁰⁸ N made it
    # raise inside scipy)
    from ..studies.controllability import STEADY_ATTACHMENT_LIMIT, STEADY_FORCE_LIMIT
    from ..vessel.params import DOF_NAMES

    cable = parse_vector(args.cable_force, 3, "--cable-force", STEADY_FORCE_LIMIT, "N")
    att = (None if args.attachment is None
           else parse_vector(args.attachment, 3, "--attachment", STEADY_ATTACHMENT_LIMIT, "m"))
    model = load_model(args.model)
    rep = report(model, cable, att)
    if args.json:
        print(json.dumps(to_jsonable(rep), indent=2))
        return 0
    names = rep["thrusters"]
    w = max(10, max(len(n) for n in names) + 1)
    print(f"thrust configuration T (6×{len(names)}), τ = T u  [thesis (5.1)]")
    short = w > 14  # long names: number the columns and list the names below
    wc = 9 if short else w
    print(" " * 8 + "".join(f"{('#' + str(i + 1)) if short else n:>{wc}}" for i, n in enumerate(names)))
    for j, dof in enumerate(DOF_NAMES):
        print(f"{dof:<8}" + "".join(f"{rep['T'][j][i]:>{wc}.4f}" for i in range(len(names))))
    if short:
        print("  " + ", ".join(f"#{i + 1} {n}" for i, n in enumerate(names)))
    print(f"  rank {rep['rank']}, singular values {', '.join(f'{v:.4f}' for v in rep['singular_values'])}")
    tm = rep["thrust_map"]
    if tm["kind"] == "chart":
        print(f"\nforce bounds from the thrust chart at {tm['voltage']:g} V (PWM {tm['command_min']:.0f}–"
              f"{tm['command_max']:.0f} µs, dead band {tm['dead_band_us'][0]:.0f}–{tm['dead_band_us'][1]:.0f} µs, "
              f"neutral {tm['command_neutral']:.0f} µs):")
    elif tm["kind"] == "linear":
        print(f"\nforce bounds of the symmetric map u = {tm['force_max']:g} N · V, |V| ≤ 1:")
    else:
        print(f"\nforce bounds at {rep['rpm_max']:.0f} rpm (n = h·sign(u)·√|u|):")
    for i, n in enumerate(names):
        print(f"  {n:<{w}} u_min = {rep['u_min'][i]:8.1f} N   u_max = {rep['u_max'][i]:8.1f} N")
    print("per DOF: capacity Σ|T_j,i|·max|u_i| (N, N·m)")
    print("  " + "  ".join(f"{d} {v:.1f}" for d, v in rep["capacity"].items()))
    print(f"\nrank T = {rep['rank']}; actuated: {', '.join(rep['actuated'])}")
    print(f"independently actuated: {', '.join(rep['independent']) or 'none'}; "
          f"only coupled: {', '.join(rep['coupled']) or 'none'}")
    for rel in rep["relations"]:
        print(f"  unattainable direction: {rel} always holds for τ = T u")
    print("pure-DOF authority within the bounds (others zero):")
    for dof, (lo, hi) in rep["pure_authority"].items():
        print(f"  {dof:<6} [{lo:9.1f}, {hi:9.1f}]")
    print(f"linearised (A, B T) controllable (PBH): {rep['linear_controllable']}")
    print("\nwith one thruster failed (rank; independently actuated DOFs; sway lost → integral LOS, underactuated):")
    for n, f in rep["failed_single"].items():
        print(f"  {n:<{w}} rank {f['rank']}  independent: {', '.join(f['independent']) or 'none'}"
              f"{'  — sway lost' if f['sway_lost'] else ''}")
    print("\nroll and pitch modes of the linearised model:")
    for k, m in rep["modes"].items():
        print(f"  {k:<5} ω_n = {m['omega_n']:.3f} rad/s  ζ = {m['zeta']:.3f}  T_n = {m['period_natural_s']:.2f} s  "
              f"T_d = {m['period_damped_s']:.2f} s")
    c = rep["cable_force_ned"]
    print(f"\nsteady attitude under a cable force {c} N (NED), position and heading held:")
    for k, o in rep["steady_offsets"].items():
        state = "" if o["exists"] else "  (no equilibrium)"
        print(f"  {k:<7} φ = {o['phi_deg']:7.2f}°  θ = {o['theta_deg']:7.2f}°  free: {', '.join(o['free']) or '-'}{state}")
    if rep["vertical_placement"]:
        print("\nplacement of the vertical thrusters → roll / pitch authority (pure moment, N·m):")
    for row in rep["vertical_placement"]:
        print(f"  {row['label']:<48} rank {row['rank']}  roll ±{row['roll_authority'][1]:6.1f}  "
              f"pitch ±{row['pitch_authority'][1]:6.1f}  M/Z = {row['pitch_per_heave']:+.2f} m")
    return 0
