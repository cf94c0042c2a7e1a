"""``rovctl replay``: back-to-back comparison of the model with a log (issue #2 item 5)."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def _seconds(text: str | None, key: str = "--max-step") -> float | None:
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise InputError(f"must be a number of seconds, got {text!r}", key) from None


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "replay",
        help=summary,
        description="Integrate the model over a log (column t, inputs tau_X..tau_N or rpm_<thruster>, optional "
        "logged states x..r; inputs held between rows) and write DIR/replay.csv, DIR/comparison.json (per state "
        "rms, max, nrmse of simulated - logged: free_run, and with --horizon / --reset-every k_step_ahead and "
        "reset_every) and DIR/replay.png, DIR/replay_error.png. Bad input exits 2 and writes nothing.",
    )
    p.add_argument("log", type=Path, metavar="LOG.csv", help="the log (CSV with a header row)")
    p.add_argument("--model", required=True, type=Path, help="vessel file (models/*.toml)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--x0", default=None, help='initial state "x,y,z,phi,theta,psi,u,v,w,p,q,r" (SI, rad); '
                   "default: the first row's logged states")
    p.add_argument("--form", default="thesis", choices=["thesis", "extended"], help="model form")
    p.add_argument("--max-step", default="0.01", help="largest RK4 substep, s (default 0.01)")
    p.add_argument("--input", default="auto", choices=["auto", "tau", "rpm"],
                   help="input columns: tau_* or rpm_* (auto: tau_* when all six are present)")
    p.add_argument("--horizon", default=None, metavar="S",
                   help="also the k-step-ahead prediction error: from logged samples, S seconds ahead with the "
                   "logged inputs, against the log at +S (k_step_ahead in comparison.json)")
    p.add_argument("--stride", default=None, metavar="N",
                   help="with --horizon: a prediction from every N-th sample (default: every sample, or the "
                   "smallest stride that keeps within 1e6 RK4 substeps)")
    p.add_argument("--reset-every", default=None, metavar="S",
                   help="also the run re-initialised from the logged state every S seconds (reset_every)")
    p.set_defaults(func=run)


def replay_log(*args, **kwargs):
    """:func:`rovctl.studies.replay.replay_log`, imported when the command runs."""
    from ..studies.replay import replay_log as replay

    return replay(*args, **kwargs)


def run(args) -> int:
    from .. import load_model
    from ..io import check_input_file, check_output_dir
    from ..studies.replay import write_replay

    check_output_dir(args.out, "--out")  # before any work: nothing is computed for a result that cannot be written
    check_input_file(args.log)
    model = load_model(args.model, args.form)
    result = replay_log(args.log, model, x0=args.x0, max_step=_seconds(args.max_step), inputs=args.input,
                        horizon=_seconds(args.horizon, "--horizon"), reset_every=_seconds(args.reset_every, "--reset-every"),
                        stride=args.stride)
    paths = write_replay(result, args.out)
    for k, v in paths.items():
        print(f"{k}: {v}")
    sections = [("free run", result.comparison, result.info.get("diverged_at_s"))]
    if result.k_step_ahead is not None:
        k = result.k_step_ahead
        sections.append((f"{k['horizon_s']:g} s ahead ({k['predictions']} predictions, every {k['stride']} samples)",
                         k["states"], k["diverged_at_s"]))
    if result.reset_every is not None:
        r = result.reset_every
        sections.append((f"re-initialised every {r['period_s']:g} s ({r['resets']} resets)", r["states"],
                         r["diverged_at_s"]))
    for title, states, diverged in sections:
        print(title + (f": diverged at t = {diverged:.6g} s" if diverged is not None else ""))
        for s, c in states.items():
            print(f"  {s}: rms {c['rms']:.4g}  max {c['max']:.4g}  nrmse {c['nrmse']:.4g}")
    return 0
