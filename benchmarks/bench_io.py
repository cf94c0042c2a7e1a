"""Benchmark: writing a run's log, ``rovctl.io.write_csv`` against ``np.savetxt`` (issue 13 item 6).

The table has the thesis simulation's shape (97 594 rows × 107 columns, ≈ 10⁷ values; its
``timeseries.csv`` is ≈ 100 MB at 10 digits, ≈ 155 MB with every digit) and its kinds of column:
states and forces that change every row (a seeded random walk at full float64 precision), θ̂
entries held for stretches, integer flags, zeros and NaN columns (the thrusters of a run without
them). Peers, in the same process, interleaved (peer, rovctl, peer, …) so both see the same load:

* ``savetxt_10g``: ``np.savetxt(fmt="%.10g")``, what ``write_csv`` did before (10 significant
  digits: a replay of the log does not start from the logged states — issue 15);
* ``savetxt_17g``: ``np.savetxt(fmt="%.17g")``, the peer that writes enough digits too;
* ``write_csv``: rovctl's writer (shortest round-trip digits, via orjson when installed), and
  ``write_csv_python``, its plain-Python path (no orjson), timed on a tenth of the rows.

Every writer writes through the same temp-file-and-rename, to a real file (fsync'd). Figures are
wall-time medians of :data:`REPEATS` (``cpu_seconds``: the process's CPU time, all threads);
``round_trip_exact`` says whether ``read_csv_table`` gives the table back bit for bit. Nothing is
asserted.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import rovctl.io as rio

REPEATS = 3
ROWS, COLUMNS = 97_594, 107


def thesis_like_table(rows: int = ROWS, seed: int = 1) -> tuple[list[str], np.ndarray]:
    """A table shaped like the thesis run's log (see the module docstring), seeded."""
    rng = np.random.default_rng(seed)
    n_walk, n_held, n_flag, n_zero, n_nan = 41, 48, 4, 4, 10  # = 107, as in the thesis log
    t = np.arange(rows) * 0.01
    walk = np.cumsum(rng.standard_normal((rows, n_walk)) * 1e-2, axis=0) + rng.uniform(-50, 50, n_walk)
    # θ̂ entries: a new value every ≈ 58 rows (1 678 distinct values per column in the thesis log)
    steps = np.repeat(rng.standard_normal((rows // 58 + 1, n_held)), 58, axis=0)[:rows]
    held = np.cumsum(steps * 1e-3, axis=0) + rng.uniform(1, 500, n_held)
    flags = np.floor(np.linspace(0, 8, rows))[:, None] * np.ones(n_flag)
    data = np.column_stack([t, walk[:, 1:], held, flags, np.zeros((rows, n_zero)), np.full((rows, n_nan), np.nan)])
    return [f"c{j}" for j in range(data.shape[1])], data


def _savetxt(path: Path, columns, data, fmt: str) -> None:
    with rio.atomic_write(path, "w", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt=fmt)


_CPU: dict = {}


def _timed(fn, name: str | None = None) -> float:
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    wall = time.perf_counter() - t0
    if name is not None:
        _CPU.setdefault(name, []).append(time.process_time() - c0)
    return wall


def run(repeats: int = REPEATS) -> dict:
    columns, data = thesis_like_table()
    tenth = data[: ROWS // 10]
    writers = {
        "savetxt_10g": lambda p: _savetxt(p, columns, data, "%.10g"),
        "savetxt_17g": lambda p: _savetxt(p, columns, data, "%.17g"),
        "write_csv": lambda p: rio.write_csv(p, columns, data),
    }
    _CPU.clear()
    times: dict[str, list[float]] = {k: [] for k in writers}
    sizes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for name, write in writers.items():
                path = Path(tmp) / f"{name}.csv"
                times[name].append(_timed(lambda: write(path), name))
                sizes[name] = path.stat().st_size
        _, back = rio.read_csv_table(Path(tmp) / "write_csv.csv")
        exact = bool(back.shape == data.shape and np.array_equal(back.view(np.int64), data.view(np.int64)))
        _, back10 = rio.read_csv_table(Path(tmp) / "savetxt_10g.csv")
        fin = np.isfinite(data)
        worst_10g = float(np.max(np.abs(back10[fin] - data[fin]) / np.maximum(np.abs(data[fin]), 1e-300)))
        orjson, rio._orjson = rio._orjson, None  # the plain-Python path, on a tenth of the rows
        try:
            python_path = [_timed(lambda: rio.write_csv(Path(tmp) / "py.csv", columns, tenth)) for _ in range(repeats)]
        finally:
            rio._orjson = orjson
        os.sync()
    med = {k: statistics.median(v) for k, v in times.items()}
    values = data.size
    out = {
        "rows": data.shape[0], "columns": data.shape[1], "values": values,
        "orjson": orjson is not None,
        "seconds": med,
        "all_seconds": times,
        "cpu_seconds": {k: statistics.median(v) for k, v in _CPU.items()},
        "megabytes": {k: v / 1e6 for k, v in sizes.items()},
        "ns_per_value": {k: v / values * 1e9 for k, v in med.items()},
        "write_csv_python_path": {"rows": tenth.shape[0], "seconds": statistics.median(python_path),
                                  "ns_per_value": statistics.median(python_path) / tenth.size * 1e9},
        "round_trip_exact": exact,
        "savetxt_10g_worst_relative_error": worst_10g,
        "speedup_write_csv_over": {k: med[k] / med["write_csv"] for k in med if k != "write_csv"},
    }
    out["goals"] = {"write_csv faster than savetxt %.10g": med["write_csv"] < med["savetxt_10g"],
                    "write_csv round-trips float64 exactly": exact}
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look
    import json

    print(json.dumps(run(), indent=2, default=float))
