"""Benchmark: the whole ``rovctl`` process, start to results written (issue 13 item 6).

Each figure is the wall time of a fresh process, from before it is started until it has exited
(with ``--no-plots`` the results are the last thing it writes; ``results_written_s`` is the time
to the last result file's rename, without the interpreter's exit), median of :data:`REPEATS`, with a
warm compiled-code cache (every command is run once first). Python's bytecode is cached as an
installed package has it (``PYTHONPYCACHEPREFIX`` in a temporary folder, even where the environment
sets ``PYTHONDONTWRITEBYTECODE``, which would make every process compile rovctl's sources: ≈ 0.3 s;
``survey_no_bytecode`` shows that case):

* ``help``: ``rovctl --help`` — what importing the CLI costs; beside it ``python -c pass`` (the
  interpreter alone), ``python_casadi_numpy`` (``import casadi, numpy``: the floor of any run) and
  ``help_eager_imports``, the same with every module the CLI imported
  before it imported only the command it runs (SciPy's optimisers, Matplotlib, Dask, …);
* ``survey``: ``rovctl survey --no-plots --out TMP`` (scenarios/survey.toml);
* ``thesis_simulation``: ``rovctl run scenarios/thesis_simulation.toml --no-plots --out TMP``;
  ``thesis_simulation_before``, the same process as it was before issue 13 item 6 — the eager
  imports above and the log written by ``np.savetxt`` with 10 digits — run interleaved with it.

For the runs, the loop's own timer (``metrics.json``: ``wall_time_s``) and ``compile_time_s`` are
reported beside the process time, so what the process adds to the loop shows. Nothing is asserted.
Goals (issue 13): each of the two processes ≤ 1.5 s.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
HELP_REPEATS = 5

#: what the CLI imported for every invocation before it imported only the command it runs
EAGER_IMPORTS = ("rovctl.studies.controllability", "rovctl.studies.campaign", "rovctl.studies.identify",
                 "rovctl.studies.replay", "rovctl.control.allocation", "rovctl.vessel.codegen", "rovctl.plotting",
                 "matplotlib.figure", "matplotlib.backends.backend_agg")

#: the process as it was: eager imports, then the log written by np.savetxt at 10 digits
_BEFORE = """
import importlib, sys
import numpy as np
for m in {eager!r}:
    importlib.import_module(m)
import rovctl.io as rio, rovctl.mission.results as results

def savetxt_csv(path, columns, data, fmt="%.10g"):
    with rio.atomic_write(path, "w", newline="") as fh:
        fh.write(",".join(columns) + "\\n")
        np.savetxt(fh, np.asarray(data, dtype=float), delimiter=",", fmt=fmt)
    return path

results.write_csv = savetxt_csv
from rovctl.cli import main
sys.exit(main(sys.argv[1:]))
"""


#: where the benchmark's processes cache their bytecode (set by :func:`run`); None: as the environment says
_PYCACHE: list = [None]


def _env(bytecode: bool = True) -> dict:
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), *filter(None, [env.get("PYTHONPATH")])])
    if bytecode and _PYCACHE[0] is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(_PYCACHE[0])
    return env


def _rovctl() -> list[str]:
    script = Path(sys.executable).with_name("rovctl")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "rovctl.cli"]


#: CPU time (user + system, all threads) of the last process :func:`_timed` ran: on a shared machine the
#: wall time includes waiting for a core, the CPU time does not
_LAST_CPU: list = [float("nan")]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(cmd: list[str], bytecode: bool = True) -> float:
    c0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(bytecode), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    _LAST_CPU[0] = _children_cpu() - c0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-500:]}")
    return wall


def _run_row(cmd: list[str], out: Path, bytecode: bool = True) -> dict:
    start = time.time()
    wall = _timed(cmd, bytecode)
    m = json.loads((out / "metrics.json").read_text())
    # the results are in place when the last of them is renamed into the run folder (a rename sets ctime)
    written = max(p.stat().st_ctime for p in out.iterdir() if p.is_file()) - start
    return {"process_s": wall, "process_cpu_s": _LAST_CPU[0], "results_written_s": written, "loop_wall_s": m.get("wall_time_s"),
            "loop_only_s": m.get("loop_time_s"), "compile_time_s": m.get("compile_time_s"),
            "simulated_s": m.get("duration_s"), "engine": m.get("engine"),
            "timeseries_mb": (out / "timeseries.csv").stat().st_size / 1e6}


def _median_rows(rows: list[dict]) -> dict:
    out = {k: statistics.median(r[k] for r in rows) for k in ("process_s", "process_cpu_s", "results_written_s",
                                                                "loop_wall_s",
                                                                "simulated_s", "timeseries_mb")}
    out["loop_only_s"] = statistics.median(r["loop_only_s"] or 0.0 for r in rows)
    out["all_process_s"] = [r["process_s"] for r in rows]
    out["compile_time_s"] = [r["compile_time_s"] for r in rows]
    out["engine"] = rows[-1]["engine"]
    out["process_minus_loop_s"] = out["process_s"] - out["loop_wall_s"]
    return out


def run(repeats: int = REPEATS) -> dict:
    rovctl = _rovctl()
    before = [sys.executable, "-c", _BEFORE.format(eager=EAGER_IMPORTS)]
    with tempfile.TemporaryDirectory() as tmp:
        _PYCACHE[0] = Path(tmp) / "pycache"
        survey_out, thesis_out, before_out = (Path(tmp) / n for n in ("survey", "thesis", "before"))
        survey = [*rovctl, "survey", "--no-plots", "--quiet", "--out", str(survey_out)]
        thesis = [*rovctl, "run", "scenarios/thesis_simulation.toml", "--no-plots", "--quiet", "--out", str(thesis_out)]
        thesis_before = [*before, "run", "scenarios/thesis_simulation.toml", "--no-plots", "--quiet", "--out",
                         str(before_out)]
        for cmd in (survey, thesis, [*rovctl, "--help"], thesis_before):  # warm-up: compiled code, bytecode, files
            _timed(cmd)
        helps = {"python_bare": [], "python_casadi_numpy": [], "help": [], "help_eager_imports": []}
        cpu = {k: [] for k in helps}
        eager_help = [sys.executable, "-c", "import importlib, sys\n"
                      f"for m in {EAGER_IMPORTS!r}: importlib.import_module(m)\n"
                      "from rovctl.cli import main\nsys.exit(main(['--help']))"]
        for _ in range(HELP_REPEATS):
            for name, cmd in (("python_bare", [sys.executable, "-c", "pass"]),
                              ("python_casadi_numpy", [sys.executable, "-c", "import casadi, numpy"]),
                              ("help", [*rovctl, "--help"]), ("help_eager_imports", eager_help)):
                helps[name].append(_timed(cmd))
                cpu[name].append(_LAST_CPU[0])
        rows = {"survey": [], "survey_no_bytecode": [], "thesis_simulation": [], "thesis_simulation_before": []}
        for _ in range(repeats):  # interleaved: each pair sees the same load
            rows["thesis_simulation_before"].append(_run_row(thesis_before, before_out))
            rows["thesis_simulation"].append(_run_row(thesis, thesis_out))
            rows["survey"].append(_run_row(survey, survey_out))
            rows["survey_no_bytecode"].append(_run_row(survey, survey_out, bytecode=False))
        _PYCACHE[0] = None
    out = {name: {"median_s": statistics.median(v), "cpu_median_s": statistics.median(cpu[name]), "all_s": v}
           for name, v in helps.items()}
    out.update({name: _median_rows(r) for name, r in rows.items()})
    floor = out["python_casadi_numpy"]["median_s"]
    for name in ("survey", "thesis_simulation"):  # what the process spends besides the imports' floor and the loop
        out[name]["beyond_floor_and_loop_s"] = out[name]["process_s"] - floor - out[name]["loop_only_s"]
    out["load_average_after"] = os.getloadavg()[0]
    out["bytecode_cached"] = True
    out["environment_sets_PYTHONDONTWRITEBYTECODE"] = bool(os.environ.get("PYTHONDONTWRITEBYTECODE"))
    out["ratios"] = {
        "help_eager_over_help": out["help_eager_imports"]["median_s"] / out["help"]["median_s"],
        "survey_over_casadi_numpy_import": out["survey"]["process_s"] / floor,
        "thesis_before_over_now": (out["thesis_simulation_before"]["process_s"]
                                   / out["thesis_simulation"]["process_s"]),
    }
    out["goals"] = {
        "survey --no-plots process <= 1.5 s": out["survey"]["process_s"] <= 1.5,
        "thesis simulation --no-plots process <= 1.5 s": out["thesis_simulation"]["process_s"] <= 1.5,
    }
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look
    print(json.dumps(run(), indent=2, default=float))
