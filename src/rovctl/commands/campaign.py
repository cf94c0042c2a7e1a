"""``rovctl campaign``: a resumable Monte Carlo campaign on Dask (see :mod:`rovctl.studies.campaign`)."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def _positive_int(text: str) -> int:
    import argparse  # noqa: PLC0415

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {v}")
    return v


def _workers(text: str) -> int:
    """A worker count: 0 (in this process) up to four per core — each is a process running a whole
    closed loop; more only queue for the same cores and multiply the memory."""
    import argparse  # noqa: PLC0415
    import os  # noqa: PLC0415

    v = _positive_int(text)
    cap = 4 * (os.cpu_count() or 1)
    if v > cap:
        raise argparse.ArgumentTypeError(f"at most {cap} (four per core on this machine), got {v}")
    return v


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "campaign",
        help=summary,
        description="Run every run of CAMPAIGN.toml that DIR/results.csv does not hold yet (so a killed campaign "
        "resumes with the same command), on N worker processes of this machine or an "
        "existing Dask cluster; write DIR/results.csv (one row per run), DIR/summary.json and plots. DIR/campaign.json "
        "records the SHA-256 of every file the runs read: resumed over a changed file, the campaign stops before "
        "anything runs.",
    )
    p.add_argument("campaign", type=Path, help="campaign file (campaigns/*.toml)")
    p.add_argument("--out", required=True, type=Path, help="output folder (results.csv, summary.json, *.png)")
    p.add_argument("--workers", type=_workers, default=1, help="worker processes on this machine, forked from this one (0: run in this process); default 1")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--runs", type=_positive_int, default=None, metavar="N", help="only the campaign's first N runs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..io import check_output_dir
    from ..studies.campaign import load_campaign, run_campaign

    # the arguments and the output folder first, before the campaign file is even read
    check_output_dir(args.out, key="--out")
    if args.runs == 0:
        raise InputError("must be a positive integer, got 0", None, "--runs")
    campaign = load_campaign(args.campaign)
    summary = run_campaign(
        campaign,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        max_runs=args.runs,
        progress=not args.no_progress,
    )
    rate = summary["success_rate"]
    # "successful": a finished run that meets the [summary] criteria; "raised an error": it did not finish
    print(
        f"{summary['runs_done']}/{summary['runs_planned']} runs done ({summary['runs_failed']} raised an error), "
        f"{summary['runs_successful']} successful: success rate {'n/a' if rate is None else f'{100 * rate:.1f} %'}; "
        f"{args.out / 'results.csv'}, {args.out / 'summary.json'}"
    )
    return 0
