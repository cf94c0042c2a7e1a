"""The process's paths (issue 13 item 6) keep a run deterministic: same seed, same bytes.

The same scenario flown twice on the compiled engine (whose log is now filled chunk by chunk, one
copy, ``simulate._log_from_chunks``) and written twice gives identical files, and every figure of
metrics.json equal but the machine's timings. The reference is the first run itself.

Speed is measured in benchmarks/bench_io.py and bench_process.py, never asserted here.
"""

from __future__ import annotations

import json

import pytest

#: metrics that measure the machine (wall time, loop time, compile), not the run: they differ between two
#: runs (these runs solve no optimisation, so no solve times)
TIMINGS = {"wall_time_s", "real_time_factor", "loop_time_s", "compile_time_s"}


# the durations of tests/test_api.py's survey and tests/test_cli_process.py's thesis run: the same resolved
# scenarios, so their compiled libraries are found by the warm key, not built again
@pytest.mark.parametrize("scenario, duration", [("scenarios/survey.toml", 20.0),
                                                ("scenarios/thesis_simulation.toml", 2.0)], ids=["survey", "thesis"])
def test_same_seed_same_bytes(tmp_path, scenario, duration):
    """The same scenario flown twice (compiled engine) and written twice: every file identical, every
    figure of metrics.json equal except the machine's timings."""
    from pathlib import Path

    from rovctl.mission.results import write_run
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run

    root = Path(__file__).resolve().parents[1]
    folders = []
    for i in range(2):
        res = run(load_scenario(root / scenario, overrides={"scenario": {"duration": duration}}))
        folders.append(write_run(res, tmp_path / f"run{i}", plots=False))
    a, b = folders
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir()) and "timeseries.csv" in names
    for name in names:
        if name != "metrics.json":
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ma, mb = (json.loads((f / "metrics.json").read_text()) for f in folders)
    assert ma["engine"] == "compiled"
    assert {k: v for k, v in ma.items() if k not in TIMINGS} == {k: v for k, v in mb.items() if k not in TIMINGS}


def test_log_from_chunks_is_the_stacked_rows_rearranged():
    """The compiled engine's log, filled chunk by chunk, against the obvious second method (stack every
    chunk, cut at ``nrow``, copy each segment's columns): equal bit for bit, with the cut inside a chunk,
    chunks of uneven length, and a non-finite entry after the cut (which must not count) or before it."""
    import numpy as np

    from rovctl.mission.simulate import _log_from_chunks

    rng = np.random.default_rng(4)
    chunks = [rng.standard_normal((m, 9)) for m in (5, 7, 4)]
    cols = ["t", "a0", "a1", "gap", "b0", "b1", "b2", "c0", "tail"]
    segments = [("a0", 0, 2), ("b0", 4, 3), ("c0", 8, 1)]
    nrow, dt = 14, 0.05
    chunks[2][3, 1] = np.inf  # row 15: after the cut
    log, last, finite = _log_from_chunks(chunks, nrow, cols, segments, dt)
    rows = np.vstack(chunks)[:nrow]
    ref = np.full((nrow, len(cols)), np.nan)
    ref[:, 0] = np.arange(nrow) * dt
    for name, j, w in segments:
        ref[:, cols.index(name):cols.index(name) + w] = rows[:, j:j + w]
    np.testing.assert_array_equal(log.view(np.int64), ref.view(np.int64))
    np.testing.assert_array_equal(last, rows[-1])
    assert finite
    chunks[1][2, 5] = np.nan  # row 7: inside the run
    assert not _log_from_chunks(chunks, nrow, cols, segments, dt)[2]
