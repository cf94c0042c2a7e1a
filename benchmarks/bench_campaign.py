"""Benchmark: campaigns at scale — the robustness campaign's MRAC runs on two workers, end to end (issue 13).

Each figure is a fresh ``rovctl campaign F --out D --workers 2`` process, from before it starts until it has
exited (the plots included), on a copy of campaigns/robustness.toml with the MRAC only
(``controller = { each = ["mrac"] }``) and ``runs`` set. Two sizes are flown, :data:`SMALL` and
``ROVCTL_BENCH_CAMPAIGN_RUNS`` (default :data:`LARGE`), and the line ``elapsed = fixed + per_run · n``
through them gives the fixed cost (the process's start, forking its worker processes, validating every
run's scenario, the summary and the plots) and the cost per run; ``estimated_1000_runs_s`` is that line at n = 1 000 (with
``ROVCTL_BENCH_CAMPAIGN_RUNS=1000`` the large size is the measurement itself). Beside it, from the runs'
own timings (timings.csv): the median loop and run times per run, and ``ideal_per_run_s`` — the runs'
summed wall time over the two workers, what perfect scaling would give — so the campaign's own overhead
shows. The NMPC's cost per run is measured on ``ROVCTL_BENCH_CAMPAIGN_NMPC_RUNS`` (default 2) NMPC runs of
the same samples, for the estimate of the 1 000-run MRAC + NMPC campaign (500 samples × both controllers).
Nothing is asserted. Goals (issue 13): 1 000 MRAC runs ≤ 5 min; 1 000 MRAC + NMPC runs ≤ 30 min.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMALL = 20
LARGE = 200
WORKERS = 2


def _campaign_file(folder: Path, runs: int, controller: str) -> Path:
    text = (ROOT / "campaigns" / "robustness.toml").read_text()
    text = text.replace('"../scenarios/survey.toml"', json.dumps(str(ROOT / "scenarios" / "survey.toml")))
    text = re.sub(r"(?m)^runs = \d+", f"runs = {runs}", text)
    text = re.sub(r'(?m)^controller = \{ each = \[[^\]]*\] \}', f'controller = {{ each = ["{controller}"] }}', text)
    path = folder / f"robust_{controller}_{runs}.toml"
    path.write_text(text)
    return path


def _rovctl() -> list[str]:
    script = Path(sys.executable).with_name("rovctl")
    return [str(script)] if script.exists() else [sys.executable, "-m", "rovctl.cli"]


def _fly(folder: Path, runs: int, controller: str = "mrac") -> dict:
    cfg = _campaign_file(folder, runs, controller)
    out = folder / f"out_{controller}_{runs}"
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), *filter(None, [env.get("PYTHONPATH")])])
    t0 = time.perf_counter()
    proc = subprocess.run([*_rovctl(), "campaign", str(cfg), "--out", str(out), "--workers", str(WORKERS),
                           "--no-progress"], capture_output=True, text=True, env=env)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"rovctl campaign exited {proc.returncode}: {proc.stderr.strip()[-400:]}")
    timing = json.loads((out / "timings.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    from rovctl.studies.campaign import read_results

    _, rows = read_results(out / "timings.csv")
    wall = [float(r["wall_time_s"]) for r in rows.values()]
    loop = [float(r["loop_time_s"]) for r in rows.values()]
    return {"runs": runs, "controller": controller, "elapsed_s": elapsed,
            "runs_elapsed_s": timing["this_invocation"]["elapsed_s"],
            "per_run_wall_median_s": statistics.median(wall), "per_run_loop_median_s": statistics.median(loop),
            "ideal_per_run_s": sum(wall) / WORKERS / len(wall),
            "success_rate": summary.get("success_rate"), "runs_failed": summary.get("runs_failed")}


def run() -> dict:
    large = int(os.environ.get("ROVCTL_BENCH_CAMPAIGN_RUNS", LARGE))
    nmpc_runs = int(os.environ.get("ROVCTL_BENCH_CAMPAIGN_NMPC_RUNS", 2))
    with tempfile.TemporaryDirectory(prefix="rovctl_bench_campaign_") as tmp:
        folder = Path(tmp)
        _fly(folder, 2)  # warm: the compiled-code cache for the campaign's scenario
        small = _fly(folder, SMALL)
        big = _fly(folder, large)
        nmpc = _fly(folder, nmpc_runs, "nmpc") if nmpc_runs > 0 else None
    per_run = (big["elapsed_s"] - small["elapsed_s"]) / (big["runs"] - small["runs"])
    fixed = small["elapsed_s"] - per_run * small["runs"]
    mrac_1000 = fixed + 1000 * per_run
    out = {"workers": WORKERS, "small": small, "large": big, "fixed_s": fixed, "per_run_s": per_run,
           "estimated_1000_runs_s": mrac_1000 if large != 1000 else big["elapsed_s"],
           "measured_1000_runs": large == 1000,
           "load_average_after": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    goals = {"1000 MRAC runs <= 5 min": out["estimated_1000_runs_s"] <= 300.0}
    if nmpc is not None:
        # the NMPC's runs cost their wall time over the workers (its fixed cost is the MRAC campaign's)
        nmpc_per_run = nmpc["ideal_per_run_s"]
        out["nmpc"] = nmpc
        out["estimated_1000_mrac_nmpc_runs_s"] = fixed + 500 * per_run + 500 * nmpc_per_run
        goals["1000 MRAC + NMPC runs <= 30 min"] = out["estimated_1000_mrac_nmpc_runs_s"] <= 1800.0
    out["goals"] = goals
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
