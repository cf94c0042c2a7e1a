"""Time and peak memory of ``rovctl identify`` (equation-error and output-error) on 240 s and 1 h logs at 20 Hz.

The logs are simulated from a truth vessel 10–30 % off the model file (the one of tests/test_identify.py)
with the model's RK4 (4 substeps of 12.5 ms), a multi-sine τ in all six DOF plus a weak sampled-data hold of
the initial pose (the thesis model is open-loop unstable, K_cd < 0, so an hour of open-loop inputs would
drift without bound), with 1 cm / 0.1° / 5 mm/s / 0.1°/s noise. Each identification runs in a fresh
process, so its peak resident memory (``ru_maxrss`` of the child) is its own; compile time of the stage
Function is paid before the timed call (a warm-up on a short log) and reported apart.

Goals (issue #12): a 1 h, 20 Hz log identifies by output error in < 300 s and < 2 GB. ``cpu_s`` (the
child's process time) is reported beside the wall time: on a shared machine the wall time measures the
neighbours too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

_CHILD = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {src!r})
from rovctl import load_model
from rovctl.studies.identify import identify
from rovctl.studies.output_error import identify_output_error
sys.path.insert(0, {bench!r})
from bench_identify import make_log
method, duration = {method!r}, {duration!r}
nominal = load_model({model!r})
cols, data, truth = make_log(nominal, duration)
t0 = time.perf_counter()
cpu0 = time.process_time()
if method == "output-error":
    warm_cols, warm = make_log(nominal, 30.0)[:2]
    identify_output_error(warm_cols, warm, nominal, max_iter=1)  # compiles (cached) before the clock
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    res = identify_output_error(cols, data, nominal)
else:
    res = identify(cols, data, nominal, window=2.0)
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_SELF)
rss = ru.ru_maxrss / 1024.0  # kB -> MB (Linux)
cpu = time.process_time() - cpu0
from rovctl.studies.identify import parameter_scales
ref = parameter_scales(nominal)
th = truth.theta_nominal
err = np.abs(res.theta - th) / np.maximum(np.abs(th), ref)
print(json.dumps({{"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": rss, "rows": int(data.shape[0]), "excited": int(res.excited.sum()),
                  "worst_error": float(err[res.excited].max())}}))
"""


def make_log(nominal, duration, seed=3, dt=0.05, noise=True):
    """(columns, data, truth): a noisy 20 Hz log of the truth vessel (module docstring)."""
    import casadi as ca
    import numpy as np

    from rovctl import VesselModel
    from rovctl.vessel.integrators import rk4_step, simulate
    from rovctl.vessel.params import STATE_NAMES, TAU_NAMES

    p = nominal.params
    M = p.M.copy()
    M[np.diag_indices(6)] *= [1.1, 0.92, 1.15, 1.08, 0.9, 1.12]
    truth = VesselModel(p.replace(M=M, D_l=p.D_l * [1.2, 0.85, 1.1, 0.9, 1.15, 0.8],
                                  D_q=p.D_q * [0.8, 1.2, 0.9, 1.1, 1.25, 0.85], K_cd=p.K_cd * [1.2, 0.8, 1.1, 1, 1, 1],
                                  w=p.w * [1.3, 0.7, 1, 1, 1, 1], B=395.0))
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, dt)
    amp = np.array([200.0, 200.0, 200.0, 25.0, 35.0, 50.0])
    freqs = np.array([0.011, 0.023, 0.047, 0.09, 0.17, 0.31])
    tau_ff = np.zeros((t.size, 6))
    for d in range(6):
        for f, ph in zip(freqs, rng.uniform(0, 2 * np.pi, freqs.size)):
            tau_ff[:, d] += amp[d] / np.sqrt(freqs.size) * np.sin(2 * np.pi * f * t + ph)
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 6)
    x0 = np.zeros(12)
    x0[:3] = [10.0, 0.0, 10.0]
    R = truth.R(x[3:6])
    fb = ca.vertcat(-30 * ca.mtimes(R.T, x[:3] - x0[:3]), 0, 0, -30 * (x[5] - x0[5]))
    feedback = ca.Function("fb", [x], [fb])
    plant = rk4_step(truth.dynamics, dt, 4)
    step = ca.Function("cl", [x, u], [plant(x, u + fb)])
    X = simulate(step, x0, [tau_ff])[:-1]
    tau = tau_ff + np.array(feedback.map(t.size)(X.T)).T
    sd = np.array([0.01] * 3 + [np.deg2rad(0.1)] * 3 + [0.005] * 3 + [np.deg2rad(0.1)] * 3)
    Xn = X + rng.normal(0, 1, X.shape) * sd if noise else X
    return ["t", *TAU_NAMES, *STATE_NAMES], np.column_stack([t, tau, Xn]), truth


def _child(method, duration):
    code = _CHILD.format(src=str(ROOT / "src"), bench=str(HERE), method=method, duration=float(duration),
                         model=str(ROOT / "models" / "minerva.toml"))
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=3600)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "child failed")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run() -> dict:
    out = {}
    for duration, label in ((240.0, "240s"), (3600.0, "1h")):
        for method in ("equation-error", "output-error"):
            out[f"{method}_{label}"] = _child(method, duration)
    oe = out["output-error_1h"]
    out["goals"] = {"output_error_1h_under_300_s": oe["wall_s"] < 300.0,
                    "output_error_1h_under_2_GB": oe["peak_rss_mb"] < 2048.0}
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--method", default="output-error")
    ap.add_argument("--duration", type=float, default=3600.0)
    a = ap.parse_args()
    print(_child(a.method, a.duration))
