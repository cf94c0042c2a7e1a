"""rovctl.io's fast paths give what the plain paths give.

* The CSV writer's several-process path (:func:`rovctl.io._write_rows_parallel`, a ring of forked writers): the
  same bytes as one process (:func:`rovctl.io._write_rows`) however many chunks go round the ring and whatever
  happens to the children, and the array itself read back bit for bit.
* :func:`rovctl.io.read_toml`'s cache of parsed texts: the same tables as a fresh parse, never stale.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import rovctl.io as rio

needs_fork = pytest.mark.skipif(not hasattr(os, "fork"), reason="the several-process writer needs fork")


def _table(n_rows: int, seed: int = 0) -> np.ndarray:
    """Values of every kind the log holds: ordinary, tiny, huge, ±0, NaN, ±∞, integers."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n_rows, 7)) * 10.0 ** rng.integers(-300, 300, size=(n_rows, 7))
    a[:, 1] = np.round(a[:, 1])
    a[::7, 2] = np.nan
    a[::11, 3] = np.inf
    a[::13, 4] = -np.inf
    a[::5, 5] = -0.0
    a[:, 6] = np.nan  # an all-NaN column, as u_* of a thesis run
    return a


def _one_process(tmp_path, a, cols, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(rio, "_CSV_PARALLEL_VALUES", 1 << 62)
        return rio.write_csv(tmp_path / "one.csv", cols, a).read_bytes()


@needs_fork
@pytest.mark.parametrize("processes,n_rows", [(2, 10_001), (3, 9_998), (4, 7)])
def test_shares_written_by_forked_children_give_the_one_process_bytes(tmp_path, monkeypatch, processes, n_rows):
    a = _table(n_rows)
    cols = [f"c{j}" for j in range(a.shape[1])]
    reference = _one_process(tmp_path, a, cols, monkeypatch)
    monkeypatch.setattr(rio, "_CSV_PARALLEL_VALUES", 1)
    monkeypatch.setattr(rio, "_write_processes", lambda: processes)
    out = rio.write_csv(tmp_path / "many.csv", cols, a)
    assert out.read_bytes() == reference
    names, back = rio.read_csv_table(out)
    assert names == cols and np.array_equal(back, a, equal_nan=True)
    assert np.array_equal(np.signbit(back), np.signbit(a))  # −0.0 stays −0.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["many.csv", "one.csv"]  # no share file left


@needs_fork
@pytest.mark.parametrize("processes,block", [(2, 70), (3, 49), (2, 1 << 19)])
def test_a_ring_of_many_chunks_gives_the_one_process_bytes(tmp_path, monkeypatch, processes, block):
    """Small chunks (10 and 7 rows of 7 values): the offsets go round the ring hundreds of times; one
    chunk a process (the default block), once."""
    a = _table(4_003, seed=3)
    cols = [f"c{j}" for j in range(a.shape[1])]
    reference = _one_process(tmp_path, a, cols, monkeypatch)
    monkeypatch.setattr(rio, "_CSV_WRITE_BLOCK", block)
    monkeypatch.setattr(rio, "_CSV_PARALLEL_VALUES", 1)
    monkeypatch.setattr(rio, "_write_processes", lambda: processes)
    assert rio.write_csv(tmp_path / "many.csv", cols, a).read_bytes() == reference


def _breaking_children(monkeypatch, how: str, after: int):
    """Make every forked writer break the ring at its chunk ``after`` + 1: raise, or die at once."""
    parent, real, seen = os.getpid(), rio._rows_text, []

    def text(block, fmt):
        if os.getpid() != parent:
            seen.append(1)
            if len(seen) > after:
                if how == "raise":
                    raise RuntimeError("a child fails")
                os._exit(3)  # killed: no Python cleanup, no exception
        return real(block, fmt)

    monkeypatch.setattr(rio, "_rows_text", text)


@needs_fork
@pytest.mark.parametrize("how,after", [("raise", 0), ("raise", 5), ("die", 0), ("die", 5)])
def test_a_child_that_fails_or_dies_has_every_row_written_by_the_parent(tmp_path, monkeypatch, how, after):
    """A child that raises (exit 1) or dies (os._exit) at its first or its sixth chunk, the chunks before it
    already written: the parent writes the whole table again, the same bytes, nothing left behind."""
    a = _table(6_000, seed=1)
    cols = [f"c{j}" for j in range(a.shape[1])]
    reference = _one_process(tmp_path, a, cols, monkeypatch)
    _breaking_children(monkeypatch, how, after)
    monkeypatch.setattr(rio, "_CSV_WRITE_BLOCK", 700)  # 100 rows a chunk: 60 chunks, 20 a process
    monkeypatch.setattr(rio, "_CSV_PARALLEL_VALUES", 1)
    monkeypatch.setattr(rio, "_write_processes", lambda: 3)
    out = rio.write_csv(tmp_path / "many.csv", cols, a)
    assert out.read_bytes() == reference
    assert sorted(p.name for p in tmp_path.iterdir()) == ["many.csv", "one.csv"]


@needs_fork
def test_a_fork_that_fails_leaves_the_table_to_this_process(tmp_path, monkeypatch):
    """The second of three forks fails (no memory, no process left): the child already forked is stopped and
    this process writes every row — the same bytes, no process left behind."""
    a = _table(3_000, seed=4)
    cols = [f"c{j}" for j in range(a.shape[1])]
    reference = _one_process(tmp_path, a, cols, monkeypatch)
    real_fork, forked = os.fork, []

    def fork():
        if forked:
            raise BlockingIOError(11, "Resource temporarily unavailable")
        pid = real_fork()
        if pid:
            forked.append(pid)
        return pid

    monkeypatch.setattr(os, "fork", fork)
    monkeypatch.setattr(rio, "_CSV_WRITE_BLOCK", 700)
    monkeypatch.setattr(rio, "_CSV_PARALLEL_VALUES", 1)
    monkeypatch.setattr(rio, "_write_processes", lambda: 3)
    assert rio.write_csv(tmp_path / "many.csv", cols, a).read_bytes() == reference
    assert len(forked) == 1
    with pytest.raises(ChildProcessError):  # reaped
        os.waitpid(forked[0], os.WNOHANG)


@needs_fork
def test_a_printf_format_is_split_the_same_way(tmp_path, monkeypatch):
    a = _table(5_000, seed=2)[:, :2]
    a[~np.isfinite(a)] = 0.0
    cols = ["a", "b"]
    with monkeypatch.context() as m:
        m.setattr(rio, "_CSV_PARALLEL_VALUES", 1 << 62)
        reference = rio.write_csv(tmp_path / "one.csv", cols, a, fmt="%.6g").read_bytes()
    monkeypatch.setattr(rio, "_CSV_PARALLEL_VALUES", 1)
    monkeypatch.setattr(rio, "_write_processes", lambda: 2)
    assert rio.write_csv(tmp_path / "many.csv", cols, a, fmt="%.6g").read_bytes() == reference


def test_a_toml_text_read_again_is_a_fresh_copy_and_an_edit_is_seen_at_once(tmp_path, monkeypatch):
    """The cache returns tables equal to tomllib's own parse, which the caller may change freely; a file
    rewritten to another text of the same length at once (the same size, perhaps the same mtime) is read
    anew."""
    import tomllib

    monkeypatch.setattr(rio, "_TOML_CACHE", {})
    path = tmp_path / "a.toml"
    path.write_text("[x]\nv = [1.0, 2.0]\nname = 'a'\n")
    first = rio.read_toml(path)
    assert first == tomllib.loads(path.read_text()) and len(rio._TOML_CACHE) == 1
    first["x"]["v"].append(3.0)  # the caller's copy: the next read must not see it
    second = rio.read_toml(path)
    assert second == {"x": {"v": [1.0, 2.0], "name": "a"}} and len(rio._TOML_CACHE) == 1
    path.write_text("[x]\nv = [1.0, 5.0]\nname = 'a'\n")  # same length
    assert rio.read_toml(path)["x"]["v"] == [1.0, 5.0]
    bad = tmp_path / "bad.toml"
    bad.write_text("[x\n")
    with pytest.raises(rio.InputError, match="not valid TOML"):
        rio.read_toml(bad)
    with pytest.raises(rio.InputError, match="not valid TOML"):  # a bad text is never cached
        rio.read_toml(bad)


def test_a_vessel_loaded_again_is_parsed_again_when_a_file_of_its_chain_changed(tmp_path):
    """load_vessel keeps what it parsed per file; the reference is a fresh parse of the edited files."""
    import shutil

    from rovctl.vessel.params import _read_vessel, load_vessel, parse_vessel

    root = Path(__file__).resolve().parents[1] / "models"
    base = tmp_path / "minerva.toml"
    shutil.copy(root / "minerva.toml", base)
    child = tmp_path / "child.toml"
    child.write_text('[vessel]\nextends = "minerva.toml"\nname = "child"\n')
    first = load_vessel(child)
    assert load_vessel(child) is first  # unchanged: the same immutable object
    text = base.read_text()
    assert "\nW = 405.0 " in text
    base.write_text(text.replace("\nW = 405.0 ", "\nW = 406.0 ", 1))  # the base's weight, one newton more
    second = load_vessel(child)
    assert second is not first
    fresh = parse_vessel(_read_vessel(child), source=str(child))
    assert second.W == fresh.W == first.W + 1.0
    base.unlink()
    with pytest.raises(rio.InputError, match="minerva.toml"):
        load_vessel(child)


def test_effort_metrics_do_not_depend_on_the_blas_thread_count(tmp_path):
    """The effort integrals are the same digits with one BLAS thread (as the rovctl command sets) as with
    the library's default: a run reports the same metrics.json wherever it is flown. A BLAS dot product
    gives other last bits on another thread count (checked: OpenBLAS, 19 401 products)."""
    import subprocess
    import sys

    from rovctl.mission.metrics import effort_metrics

    rng = np.random.default_rng(3)
    n = 19_402
    cols = ["t", "tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N", "u_a", "u_b", "rpm_a", "rpm_b"]
    data = rng.standard_normal((n, len(cols))) * 100.0
    data[:, 0] = np.arange(n) * 0.05
    np.save(tmp_path / "log.npy", data)
    here = effort_metrics(data, cols)
    code = ("import json, sys, numpy as np; from rovctl.mission.metrics import effort_metrics; "
            f"print(json.dumps(effort_metrics(np.load(sys.argv[1]), {cols!r})))")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "log.npy")], capture_output=True, text=True,
                         env=env, check=True).stdout
    import json

    assert json.loads(out) == json.loads(json.dumps(here))
    # and the figure itself: Σ h_k (|τ_X| + |τ_Y| + |τ_Z|)_k over every row but the last, against the exactly
    # rounded sum (math.fsum) to 1e-13 relative: a pairwise sum of 19 401 positive terms errs by at most
    # ≈ log2(n)·ε ≈ 3e-15 relative
    import math

    h = np.diff(data[:, 0])
    exact = math.fsum(float(a) * float(b) for a, b in zip(h, np.abs(data[:-1, 1:4]).sum(axis=1)))
    assert abs(here["force_effort_Ns"] - exact) <= 1e-13 * exact


def test_processes_that_miss_the_same_library_at_once_build_it_once(tmp_path):
    """Two processes compile the same Function into one cache at the same moment (the build made slow):
    one builds, the other waits on the library's lock and loads what the first built."""
    import subprocess
    import sys

    code = """
import sys, time, casadi as ca
import rovctl.vessel.codegen as cg
real = cg.compile_c
def slow(*a, **k):
    print("built", flush=True)
    time.sleep(3.0)  # longer than the two processes start apart
    return real(*a, **k)
cg.compile_c = slow
x = ca.SX.sym("x")
so = cg.compile_functions([ca.Function("twice", [x], [2 * x])], "rovctl_lock_probe")
print(so.name, flush=True)
"""
    env = dict(os.environ, ROVCTL_CACHE=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    outs = [p.communicate(timeout=120)[0].split() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sum(o.count("built") for o in outs) == 1
    assert outs[0][-1] == outs[1][-1]  # the same library
