"""``rovctl run``: fly one scenario and write its run folder."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import InputError


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "run",
        help=summary,
        description="Fly SCENARIO and write DIR/scenario.toml (resolved), DIR/timeseries.csv, DIR/metrics.json "
        "and then DIR/plots/ (after the results are in place; --no-plots skips them).",
    )
    add_run_arguments(p)
    p.add_argument("scenario", type=Path, help="scenario file (scenarios/*.toml)")
    p.set_defaults(func=run)


def add_run_arguments(p) -> None:
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--controller", choices=["mrac", "nmpc", "pid"], help="override the scenario's controller")
    p.add_argument("--save-theta", type=Path, metavar="FILE", help="write the final θ̂ by name (MRAC)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set scenario.duration=60 (value in TOML syntax)")
    p.add_argument("--no-plots", action="store_true",
                   help="write the results only, no plots (Matplotlib is not imported); without it the "
                   "plots are drawn once the results are written")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 (after writing the results) if the run did not do its job: mission_complete "
                   "false in metrics.json, for a script or CI to see")
    p.add_argument("--engine", choices=["auto", "python", "compiled"], default="auto",
                   help="auto (default): the compiled engine wherever it applies, else Python; python: the "
                   "runtime objects stepped one by one; compiled: fail with the reason if it does not apply")


def parse_overrides(items, controller=None) -> dict:
    """``--set a.b=VALUE`` items as a nested dict (VALUE parsed as TOML, else a string).

    The dotted keys are read by :func:`rovctl.mission.scenario.dotted_overrides`, the same function that
    reads ``rovctl.run(scenario, set={"a.b": value})``; ``controller`` is ``--controller``.
    """
    from ..io import tomllib
    from ..mission.scenario import dotted_overrides

    pairs = []
    for item in items:
        if "=" not in item:
            raise InputError(f"needs KEY=VALUE, got {item!r}", key="--set")
        key, value = item.split("=", 1)
        try:
            val = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            val = value
        pairs.append((key, val))
    if controller:
        pairs.append(("controller.type", controller))
    return dotted_overrides(pairs, key="--set")


def warn_line(command: str):
    """The CLI's one-line warnings on stderr (``rovctl run: warning: …``)."""
    return lambda text: print(f"rovctl {command}: warning: {text}", file=sys.stderr)


def report_verdict(command: str, name, metrics: dict) -> None:
    """One warning line when a run did not do its job (aborted, lines missing, coverage short)."""
    if not metrics.get("mission_complete", True) and metrics.get("incomplete_reason"):
        warn_line(command)(f"{name}: mission not complete: {metrics['incomplete_reason']}")


def run(args) -> int:
    from ..io import check_output_dir, check_output_file, to_jsonable
    from ..mission.simulate import run, write_run
    from ..mission.scenario import load_scenario

    # every path and every input is checked before anything is computed
    check_output_dir(args.out, "--out")
    if args.save_theta is not None:
        check_output_file(args.save_theta, "--save-theta")
        out, theta = Path(args.out).absolute(), Path(args.save_theta).absolute()
        if out in theta.parents:
            raise InputError(f"is inside the run folder {str(args.out)!r}, whose files the run replaces; name a file "
                             "outside it", args.save_theta, "--save-theta")
    over = parse_overrides(args.set, args.controller)
    scenario = load_scenario(args.scenario, overrides=over)
    if args.save_theta is not None and scenario.controller_type != "mrac":
        raise InputError(f"θ̂ is the MRAC's; this run flies the {scenario.controller_type.upper()}", args.save_theta,
                         "--save-theta")
    res = run(scenario, progress=not args.quiet, engine=args.engine, warn=warn_line(args.command))
    write_run(res, args.out, plots=not args.no_plots, save_theta=args.save_theta)
    if not args.quiet:
        print(json.dumps(to_jsonable({k: v for k, v in res.metrics.items() if not isinstance(v, (dict, list))}),
                         indent=2, default=str))  # NaN as null, as metrics.json has it
        print(f"results: {args.out}")
    report_verdict(args.command, scenario.name, res.metrics)
    return 1 if args.strict and not res.metrics.get("mission_complete", True) else 0
