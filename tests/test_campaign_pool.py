"""The worker processes of ``--workers N`` (studies/campaign.py, ``_LocalPool``): the runs fly in processes
other than this one, give the bytes the same runs give in this process, a run that kills its process is
one failed row (not a lost campaign), and the scenarios validated on the pool name the same first bad run
as validated here."""

from __future__ import annotations

import os
import textwrap

import pytest

from rovctl.errors import InputError
from rovctl.studies import campaign as campaign_mod
from rovctl.studies.campaign import read_results, run_campaign
from test_campaign import _write_campaign, cheap_run


def where_run(scenario_path: str, overrides: dict, seed: int) -> dict:
    """The process a run flew in."""
    return {"worker_pid": float(os.getpid())}


def dies_on_run_3(scenario_path: str, overrides: dict, seed: int) -> dict:
    """Kills its own process (as a segfault in compiled code or the out-of-memory killer would) for one
    run — the one whose current speed is the campaign's third sample — else a cheap result."""
    if seed == _SEED_OF_RUN_3[0]:
        os._exit(139)
    return cheap_run(scenario_path, overrides, seed)


_SEED_OF_RUN_3: list = []


def test_runs_fly_in_the_pool_s_processes_and_match_this_process(tmp_path):
    path = _write_campaign(tmp_path, runs=12)
    run_campaign(path, tmp_path / "serial", run_fn=cheap_run, workers=0, progress=False)
    run_campaign(path, tmp_path / "pool", run_fn=cheap_run, workers=2, progress=False)
    # results.csv depends on the campaign only: byte for byte what this process wrote
    assert (tmp_path / "pool" / "results.csv").read_bytes() == (tmp_path / "serial" / "results.csv").read_bytes()
    run_campaign(path, tmp_path / "where", run_fn=where_run, workers=2, progress=False)
    _, rows = read_results(tmp_path / "where" / "results.csv")
    pids = {float(r["worker_pid"]) for r in rows.values()}
    assert len(rows) == 12 and float(os.getpid()) not in pids  # flown in the workers,
    assert len(pids) == 2  # both of them (2 runs in flight each: both get work)


def test_a_run_that_kills_its_process_is_one_failed_row(tmp_path):
    path = _write_campaign(tmp_path, runs=8)
    c = campaign_mod.load_campaign(path)
    _SEED_OF_RUN_3[:] = [campaign_mod.run_spec(c, 3).seed]  # forked workers see it
    # runs 2 and 3 are one sample (paired controllers): the same seed, so both die; the others fly
    victims = {i for i in range(8) if campaign_mod.run_spec(c, i).seed == _SEED_OF_RUN_3[0]}
    assert victims == {2, 3}
    run_campaign(path, tmp_path / "out", run_fn=dies_on_run_3, workers=2, progress=False)
    _, rows = read_results(tmp_path / "out" / "results.csv")
    assert sorted(rows) == list(range(8))
    for i, r in rows.items():
        if i in victims:
            assert r["status"] == "failed" and "worker process died" in r["error"]
        else:
            assert r["status"] == "ok" and r["error"] == ""
    # the rows that flew are the ones a campaign without the crash writes
    run_campaign(path, tmp_path / "ref", run_fn=cheap_run, workers=0, progress=False)
    _, ref = read_results(tmp_path / "ref" / "results.csv")
    assert all(rows[i] == ref[i] for i in rows if i not in victims)


def test_validation_on_the_pool_names_the_first_bad_run_as_in_this_process(tmp_path, monkeypatch):
    """From run 130 on, runs with a current above 0.15 m/s are rejected (a stand-in validator): on the pool's
    processes (chunks of 50 runs, several in flight) the error names the first of them, as the one-process
    validation does."""
    scn = tmp_path / "scenario.toml"
    scn.write_text("[scenario]\nname = 'dummy'\n")
    path = tmp_path / "c.toml"
    path.write_text(textwrap.dedent("""
        [campaign]
        name = "v"
        scenario = "scenario.toml"
        runs = 400
        seed = 1
        [dimensions]
        current_speed = { min = 0.0, max = 0.3 }
    """))

    class Loaded:
        input_files = (scn,)

    c = campaign_mod.load_campaign(path)
    bad = {i for i in range(130, 400) if campaign_mod.run_spec(c, i).values["current_speed"] > 0.15}
    first = min(bad)
    speeds = {campaign_mod.run_spec(c, i).overrides["current"]["speed"] for i in bad}

    def rejecting(scenario_path, overrides):
        if overrides["current"]["speed"] in speeds:
            raise InputError("too strong for this test", scenario_path, "current.speed")
        return Loaded()

    monkeypatch.setattr(campaign_mod, "_validate_default", rejecting)
    messages = []
    for workers in (0, 2):
        with pytest.raises(InputError) as err:
            run_campaign(path, tmp_path / f"out{workers}", workers=workers, progress=False)
        messages.append(str(err.value))
        assert not (tmp_path / f"out{workers}").exists()  # nothing written
    assert messages[0] == messages[1] and f"run {first}:" in messages[0]
    assert first >= 130 and len(bad) > 50  # not in the first chunks, and later chunks fail too: the order matters


@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_ctrl_c_keeps_the_runs_done_stops_the_workers_and_the_campaign_resumes(tmp_path, signame, code):
    """SIGINT to the campaign (Ctrl-C), or SIGTERM (a kill, a job scheduler's time limit): results.csv holds the
    runs finished so far, no worker process is left behind, the exit code is 130 (143) with one line, and the same
    command finishes the rest: the bytes of an uninterrupted campaign."""
    import signal
    import subprocess
    import sys
    import time

    path = _write_campaign(tmp_path, runs=12)
    out, gate = tmp_path / "out", tmp_path / "started"
    gate.mkdir()
    # the command's runs: a stand-in (forked workers inherit it). The first four runs to start take 0.25 s, every
    # later one two minutes: the campaign cannot finish before the interrupt however slowly this test is scheduled
    # (with 0.25 s runs a loaded machine let all twelve finish first, and no worker was left to see)
    script = textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {os.path.dirname(os.path.abspath(__file__))!r})
        from test_campaign import cheap_run
        from rovctl.cli import main
        import rovctl.studies.campaign as c

        def held_run(scenario_path, overrides, seed):
            k = 0
            while True:  # this run's place in the order the runs started: the first free file name
                try:
                    os.close(os.open(os.path.join({str(gate)!r}, str(k)), os.O_CREAT | os.O_EXCL))
                    break
                except FileExistsError:
                    k += 1
            time.sleep(0.25 if k < 4 else 120.0)
            return cheap_run(scenario_path, overrides, seed)

        c._default_run_fn = held_run
        sys.exit(main(["campaign", {str(path)!r}, "--out", {str(out)!r}, "--workers", "2", "--no-progress"]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (out / "results.csv").is_file() and len(read_results(out / "results.csv")[1]) >= 2:
                break
            time.sleep(0.02)
        children = _children(proc.pid)
        assert len(children) >= 2  # the pool's processes
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    time.sleep(0.2)
    assert not any(os.path.exists(f"/proc/{pid}") and _alive(pid) for pid in children)  # none left behind
    n = len(read_results(out / "results.csv")[1])
    assert 2 <= n <= 4  # the four quick runs at most
    run_campaign(path, out, run_fn=cheap_run, workers=2, progress=False)
    run_campaign(path, tmp_path / "ref", run_fn=cheap_run, workers=0, progress=False)
    assert (out / "results.csv").read_bytes() == (tmp_path / "ref" / "results.csv").read_bytes()


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as fh:
        return [int(p) for p in fh.read().split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
