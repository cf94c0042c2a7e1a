"""``rovctl compare``: fly one scenario with several controllers on the same seeds."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError
from .run import parse_overrides, report_verdict, warn_line

_CONTROLLERS = ("mrac", "nmpc", "pid")


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "compare",
        help=summary,
        description="Run SCENARIO once per controller on the same seed; write DIR/<controller>/ (full run "
        "folders), DIR/comparison.json (metrics keyed by controller) and overlay plots in DIR/plots/.",
    )
    p.add_argument("scenario", type=Path)
    p.add_argument("--controllers", default="mrac,nmpc",
                   help="comma-separated list of mrac, nmpc, pid (the fixed-gain baseline); default mrac,nmpc")
    p.add_argument("--pid-gains", choices=("mrac", "scenario"), default="mrac",
                   help="mrac (default): the baseline flies the MRAC's designed error dynamics (ω = √K_p, "
                   "ζ = K_d/(2√K_p)) unless [controller.pid] sets its gains; scenario: its own or the vessel's "
                   "automatic gains")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--no-plots", action="store_true",
                   help="write the run folders and comparison.json only, no plots (Matplotlib is not imported)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..studies.compare import compare

    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not names:
        raise InputError("no controllers given", key="--controllers")
    for n in names:
        if n not in _CONTROLLERS:
            raise InputError(f"unknown controller {n!r} (use {', '.join(_CONTROLLERS)})", key="--controllers")
    from ..io import check_output_dir

    check_output_dir(args.out, "--out")
    summary = compare(args.scenario, names, args.out, overrides=parse_overrides(args.set),
                      progress=not args.quiet, plots=not args.no_plots, warn=warn_line(args.command),
                      pid_gains=args.pid_gains)
    if not args.quiet:
        keys = ("rms_position_error_m", "max_position_error_m", "rms_heading_error_rad", "waypoints_reached",
                "saturation_fraction", "solve_time_median_ms", "solve_time_max_ms", "solver_failures",
                "cross_track_rms_m", "altitude_rms_error_m", "coverage_fraction", "thrust_effort_Ns")
        from ..io import to_jsonable

        # as comparison.json has them: a figure that is not a number (NaN) is null, never a bare NaN
        print(json.dumps(to_jsonable({c: {k: m.get(k) for k in keys if k in m} for c, m in summary.items()}),
                         indent=2, allow_nan=False))
        print(f"results: {args.out}")
    for c, m in summary.items():
        report_verdict(args.command, c, m)
    return 0
