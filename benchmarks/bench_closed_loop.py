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

On a shared machine the figure to compare is the compiled thesis loop's instructions per controller sample
(:func:`thesis_instructions`, with valgrind installed): the library of the run itself, called by a small C
driver under callgrind, counting only inside the chunk entry point — a count, not a time, the same on a
loaded machine as on a quiet one: 8 629 on its first 2 000 samples before the chunk loop dropped the SX
step's pointer tests, hoisted its constant subexpressions and took ``-mavx``, 6 748 after (8 565 and 6 672
over the whole mission).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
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


#: the C driver of :func:`thesis_instructions`: loads the chunk library, reads z₀, one chunk's u and the
#: constants (doubles, each block after its count), runs ``chunks`` calls carrying z
_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <dlfcn.h>
typedef long long int ci;
static double *block(FILE *f, long *n) { double *b; if (fread(n, sizeof *n, 1, f) != 1) exit(3);
  b = malloc((*n ? *n : 1) * sizeof *b); if (fread(b, sizeof *b, *n, f) != (size_t) *n) exit(3); return b; }
int main(int argc, char **argv) {
  void *h = dlopen(argv[1], RTLD_NOW); char nm[300]; FILE *f = fopen(argv[3], "rb"); long n, nz, k, np;
  int chunks = atoi(argv[4]), c;
  if (!h || !f) return 2;
  snprintf(nm, sizeof nm, "%s_work", argv[2]); int (*work)(ci*, ci*, ci*, ci*) = (int (*)(ci*, ci*, ci*, ci*)) dlsym(h, nm);
  int (*fn)(const double**, double**, ci*, double*, int) = (int (*)(const double**, double**, ci*, double*, int)) dlsym(h, argv[2]);
  double *z = block(f, &nz), *u = block(f, &n), *out[2]; const double *arg[64]; double *res[64];
  ci sa, sr, si, sw; if (fread(&np, sizeof np, 1, f) != 1 || np > 60) return 3;
  for (k = 0; k < np; ++k) arg[2 + k] = block(f, &n);
  work(&sa, &sr, &si, &sw); if (sa > 60 || sr > 60) return 4;
  const double **a = calloc(sa + 64, sizeof *a); double **r = calloc(sr + 64, sizeof *r);
  for (k = 0; k < 2 + np; ++k) a[k] = arg[k];
  out[0] = malloc(nz * sizeof(double)); if (fread(&n, sizeof n, 1, f) != 1) return 3; out[1] = malloc(n * sizeof(double));
  ci *iw = calloc(si + 1, sizeof *iw); double *w = calloc(sw + 1, sizeof *w);
  for (c = 0; c < chunks; ++c) { a[0] = z; a[1] = u; r[0] = out[0]; r[1] = out[1];
    if (fn(a, r, iw, w, 0)) return 5; for (k = 0; k < nz; ++k) z[k] = out[0][k]; }
  printf("%.17g\n", z[0]); return 0;
}
"""


def _calls_into(callgrind_out: Path, caller_object: str, callee_object: str) -> dict:
    """{function: calls} made from code of ``caller_object`` to functions of an object whose path contains
    ``callee_object``, read from a callgrind output file (names compressed as ``(id) name`` on first use)."""
    names: dict[str, dict[str, str]] = {"ob": {}, "fn": {}}
    calls: dict[str, int] = {}
    ob = cob = cfn = None

    def name(kind, value):
        m = re.match(r"\((\d+)\)(?: (.*))?", value)
        if m is None:
            return value
        if m.group(2) is not None:
            names[kind][m.group(1)] = m.group(2)
        return names[kind].get(m.group(1), "")

    for line in Path(callgrind_out).read_text().splitlines():
        key, _, value = line.partition("=")
        if key == "ob":
            ob = name("ob", value)
        elif key == "fn":
            name("fn", value)
            cob = None
        elif key == "cob":
            cob = name("ob", value)
        elif key == "cfn":
            cfn = name("fn", value)
        elif key == "calls":
            if ob == caller_object and callee_object in (cob or ob):
                fn = cfn.split("@@")[0]
                calls[fn] = calls.get(fn, 0) + int(value.split()[0])
            cob = None
    return calls


def thesis_instructions(chunks: int = 4) -> dict | None:
    """Instructions per controller sample of the compiled thesis loop and its libm calls per sample, counted by
    callgrind over its first ``chunks`` chunks (None without valgrind or a C compiler).

    The scenario is run once (the library built or found in the cache); its loop's library, state and
    constants are then handed to :data:`_DRIVER`, which callgrind runs, collecting only inside
    ``<name>_chunk``."""
    if shutil.which("valgrind") is None or shutil.which(os.environ.get("CC", "gcc")) is None:
        return None
    from rovctl.mission import compiled
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run as run_scenario

    seen = {}
    original = compiled.ChunkedLoop.run_chunk

    def spy(self, z, u, rows=None):
        seen.setdefault("first", (self, np.array(z, float), np.ravel(np.asarray(u, float), order="F")))
        return original(self, z, u, rows)

    compiled.ChunkedLoop.run_chunk = spy
    try:
        run_scenario(load_scenario(ROOT / "scenarios" / "thesis_simulation.toml"), engine="compiled")
    finally:
        compiled.ChunkedLoop.run_chunk = original
    loop, z, u = seen["first"]
    native = loop._native
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "driver.c").write_text(_DRIVER)
        subprocess.run([os.environ.get("CC", "gcc"), "-O2", "-o", str(tmp / "driver"), str(tmp / "driver.c"), "-ldl"],
                       check=True, capture_output=True)
        with open(tmp / "inputs.bin", "wb") as fh:
            def block(a):
                a = np.ascontiguousarray(a, dtype=float).ravel()
                fh.write(np.int64(a.size).tobytes())
                fh.write(a.tobytes())
            block(z)
            block(u)
            fh.write(np.int64(native.n_in - 2).tobytes())
            for buf in native._in[2:]:
                block(buf)
            fh.write(np.int64(native._out[1].size).tobytes())
        out = tmp / "callgrind.out"
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--toggle-collect={native.name}",
                               f"--callgrind-out-file={out}", str(tmp / "driver"), str(native.library), native.name,
                               str(tmp / "inputs.bin"), str(chunks)], capture_output=True, text=True, check=False)
        collected = re.search(r"Collected : (\d+)", proc.stderr)
        if proc.returncode != 0 or collected is None:
            raise RuntimeError(f"callgrind failed:\n{proc.stderr[-2000:]}")
        samples = chunks * loop.chunk
        calls = _calls_into(out, str(native.library), "libm")
    return {"samples": samples, "instructions_per_sample": int(collected.group(1)) / samples,
            "libm_calls_per_sample": {k: v / samples for k, v in sorted(calls.items())}}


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
    out["thesis_compiled_instructions"] = thesis_instructions()
    out["goals"] = {
        "survey loop >= 2000x real time": out["survey_compiled"]["loop_real_time_factor"] >= 2000.0,
        "thesis loop >= 5000x real time": out["thesis_simulation_compiled"]["loop_real_time_factor"] >= 5000.0,
    }
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look
    import json

    print(json.dumps(run(), indent=2, default=float))
