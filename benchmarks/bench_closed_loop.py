"""Benchmark: closed-loop speed of the two engines on the thesis simulation and the default survey (issue 13).

Both scenarios are flown by the compiled engine (``rovctl.mission.compiled``: the laws' step Functions
composed into one controller period, a chunk of periods per compiled call) and, once, by the Python
engine (the same runtime objects stepping in Python, each law's Function compiled), in one process.
Reported per run, medians over repeats: the loop's own timer (``metrics["loop_time_s"]``: the chunks,
the draws and the stops — what "loop ≥ N× real time" means), the run (``metrics["wall_time_s"]``:
assembling the runtime objects, the loop, the log and the metrics, compile time excluded) and the whole
``run()`` call, each as simulated seconds per wall second; the compiled loop's µs per controller sample;
the ratio of the engines; the run call's CPU time (``call_cpu_s``: what this process ran, whatever else
shares the machine) and the load average before and after (wall-clock figures on a loaded machine are not
the code's). The numpy peers are in ``bench_peers.py``. Nothing is asserted.
Goals (issue 13): survey loop ≥ 2 000× real time, thesis loop ≥ 5 000×.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 5


def _time_run(path, engine: str, repeats: int, overrides=None) -> dict:
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run

    sc = load_scenario(path, overrides=overrides)
    run(sc, engine=engine)  # warm: the compiled-code cache, the first-call costs
    rows = []
    load0 = os.getloadavg()
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = run(sc, engine=engine)
        call, cpu = time.perf_counter() - t0, time.process_time() - c0
        m = res.metrics
        rows.append({"simulated_s": float(m["duration_s"]), "loop_s": float(m.get("loop_time_s", m["wall_time_s"])),
                     "run_s": float(m["wall_time_s"]), "call_s": call, "call_cpu_s": cpu})
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    dt = sc.controller_dt
    n = med["simulated_s"] / dt
    return {
        "engine": res.metrics.get("engine"),
        "simulated_s": med["simulated_s"],
        "controller_samples": int(round(n)),
        "loop_s_median": med["loop_s"],
        "run_s_median": med["run_s"],
        "call_s_median": med["call_s"],
        "call_cpu_s_median": med["call_cpu_s"],
        "loop_real_time_factor": med["simulated_s"] / med["loop_s"],
        "run_real_time_factor": med["simulated_s"] / med["run_s"],
        "call_real_time_factor": med["simulated_s"] / med["call_s"],
        "loop_us_per_sample": med["loop_s"] / n * 1e6,
        "all_loop_real_time_factor": [r["simulated_s"] / r["loop_s"] for r in rows],
        "load_average_1min": [load0[0], os.getloadavg()[0]],
        "rms_position_error_m": res.metrics.get("rms_position_error_m"),
        "waypoints_reached": res.metrics.get("waypoints_reached"),
        "mission_complete": res.metrics.get("mission_complete"),
    }


def run(repeats: int = REPEATS) -> dict:
    thesis = ROOT / "scenarios" / "thesis_simulation.toml"
    survey = ROOT / "scenarios" / "survey.toml"
    out = {
        "thesis_simulation_compiled": _time_run(thesis, "compiled", repeats),
        "survey_compiled": _time_run(survey, "compiled", repeats),
        "thesis_simulation_python": _time_run(thesis, "python", 1),
        "survey_python": _time_run(survey, "python", 1),
    }
    out["ratio_compiled_vs_python_loop"] = {
        k: out[f"{k}_python"]["loop_s_median"] / out[f"{k}_compiled"]["loop_s_median"]
        for k in ("thesis_simulation", "survey")}
    out["goals"] = {
        "survey loop >= 2000x real time": out["survey_compiled"]["loop_real_time_factor"] >= 2000.0,
        "thesis loop >= 5000x real time": out["thesis_simulation_compiled"]["loop_real_time_factor"] >= 5000.0,
    }
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look
    import json

    print(json.dumps(run(), indent=2, default=float))
