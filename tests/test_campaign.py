"""Campaigns: validation (exit 2, one line), seeds, resume after a kill, a Dask cluster equals serial
(worker processes of this machine: tests/test_campaign_pool.py)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from rovctl.studies import campaign as campaign_mod
from rovctl.studies.campaign import load_campaign, read_results, run_campaign, run_specs
from rovctl.cli import main
from rovctl.errors import InputError

HERE = Path(__file__).resolve().parent

CAMPAIGN = """
[campaign]
name = "t"
scenario = "scenario.toml"
runs = {runs}
seed = 2007

[dimensions]
parameter_error = 0.5
current_speed = {{ min = 0.0, max = 0.3 }}
current_direction_deg = {{ min = 0.0, max = 360.0 }}
sonar_dropout_probability = 0.1
lateral_failure = {{ probability = 0.5 }}
controller = {{ each = ["mrac", "nmpc"] }}

[summary]
criteria = {{ mission_complete = true, min_altitude_m = {{ min = 1.0 }} }}
worst_metric = "min_altitude_m"
worst_is = "low"
n_worst = 3
"""


def cheap_run(scenario_path: str, overrides: dict, seed: int) -> dict:
    """A deterministic stand-in for the closed loop: metrics from the overrides and the seed.

    It raises for strong currents, so that failed runs are exercised too.
    """
    speed = overrides["current"]["speed"]
    if speed > 0.207:  # the 12-run campaign below samples 0.209 m/s for runs 8 and 9
        raise RuntimeError(f"simulated divergence at current {speed:.3f} m/s\nsecond line")
    rng = np.random.default_rng(seed)
    failed_lateral = "lateral_failure_time" in overrides.get("faults", {})
    alt = 2.0 - 3.0 * speed + 0.2 * rng.standard_normal() - (0.3 if failed_lateral else 0.0)
    return {
        "min_altitude_m": alt,
        "cross_track_rms_m": 0.1 + speed + 0.01 * rng.random(),
        "mission_complete": alt > 0.9,
        "controller_was": overrides["controller"]["type"],
        "observer_rms_error": {"x": 0.1 * speed, "psi": 0.01},  # nested: flattened to columns
        "wall_time_s": time.perf_counter(),  # differs every time: must stay out of results.csv
    }


def slow_run(scenario_path: str, overrides: dict, seed: int) -> dict:
    time.sleep(0.25)
    return cheap_run(scenario_path, overrides, seed)


def _write_campaign(folder: Path, runs: int = 12, text: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scenario.toml").write_text("[scenario]\nname = 'dummy'\n")
    path = folder / "c.toml"
    path.write_text(CAMPAIGN.format(runs=runs) if text is None else text)
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted serial campaign of 12 runs."""
    root = tmp_path_factory.mktemp("ref")
    path = _write_campaign(root)
    out = root / "out"
    summary = run_campaign(path, out, run_fn=cheap_run, workers=0, progress=False)
    return path, out, summary


def test_one_row_per_run_and_failed_runs_recorded(reference):
    path, out, summary = reference
    cols, rows = read_results(out / "results.csv")
    assert sorted(rows) == list(range(12))
    failed = [r for r in rows.values() if r["status"] == "failed"]
    ok = [r for r in rows.values() if r["status"] == "ok"]
    # the stand-in raises exactly when the sampled speed exceeds 0.207 m/s
    assert len(failed) == sum(float(r["current_speed"]) > 0.207 for r in rows.values()) >= 2
    for r in failed:
        assert r["error"].startswith("RuntimeError: simulated divergence") and "\n" not in r["error"]
    # the recorded metric is the stand-in's value recomputed from the row's own seed and inputs
    spec = {s.run_id: s for s in run_specs(load_campaign(path))}
    for r in ok:
        m = cheap_run("", spec[int(r["run_id"])].overrides, int(r["seed"]))
        assert float(r["min_altitude_m"]) == m["min_altitude_m"]  # repr round trip: exact
    assert summary["runs_done"] == 12 and summary["runs_failed"] == len(failed)
    for f in ("summary.json", "success.png", "metrics.png", "worst.png", "timings.csv"):
        assert (out / f).is_file()
    assert "wall_time_s" not in cols and "observer_rms_error.x" in cols
    timings = read_results(out / "timings.csv")[1]
    assert sorted(timings) == list(range(12))
    assert all((timings[r]["wall_time_s"] != "") == (rows[r]["status"] == "ok") for r in rows)
    # worst runs: failed ones first, then the lowest altitude
    assert [w["status"] for w in summary["worst_runs"][:2]] == ["failed", "failed"]


def test_success_rate_follows_criteria(reference):
    path, out, summary = reference
    _, rows = read_results(out / "results.csv")
    expected = sum(
        r["status"] == "ok" and r["mission_complete"] == "true" and float(r["min_altitude_m"]) >= 1.0 for r in rows.values()
    )
    assert summary["runs_successful"] == expected
    assert summary["success_rate"] == pytest.approx(expected / 12)


def test_resume_after_exit_runs_only_missing_runs(reference, tmp_path):
    ref_path, ref_out, _ = reference
    path = _write_campaign(tmp_path)
    out = tmp_path / "out"
    calls = []

    def dies_after_five(scenario, overrides, seed):
        if len(calls) == 5:
            raise SystemExit("killed")  # not an Exception: it ends the campaign, like a kill
        calls.append(seed)
        return cheap_run(scenario, overrides, seed)

    with pytest.raises(SystemExit):
        run_campaign(path, out, run_fn=dies_after_five, workers=0, progress=False)
    assert len(read_results(out / "results.csv")[1]) == 5
    second = []

    def counting(scenario, overrides, seed):
        second.append(seed)
        return cheap_run(scenario, overrides, seed)

    run_campaign(path, out, run_fn=counting, workers=0, progress=False)
    assert len(second) == 7  # only the missing runs
    assert (out / "results.csv").read_bytes() == (ref_out / "results.csv").read_bytes()


def test_resume_after_sigkill_matches_uninterrupted(reference, tmp_path):
    ref_path, ref_out, _ = reference
    path = _write_campaign(tmp_path)
    out = tmp_path / "out"
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(HERE)!r})
        from test_campaign import slow_run
        from rovctl.studies.campaign import run_campaign
        run_campaign({str(path)!r}, {str(out)!r}, run_fn=slow_run, workers=0, progress=False)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=HERE.parent)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if (out / "results.csv").is_file() and len(read_results(out / "results.csv")[1]) >= 4:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    n_before = len(read_results(out / "results.csv")[1])
    assert 4 <= n_before < 12  # killed mid-campaign, the file is complete and parseable
    assert not (out / "summary.json").exists()
    run_campaign(path, out, run_fn=cheap_run, workers=0, progress=False)
    assert (out / "results.csv").read_bytes() == (ref_out / "results.csv").read_bytes()


def test_seeds_and_samples_are_deterministic_and_paired(tmp_path):
    c = load_campaign(_write_campaign(tmp_path, runs=2000))
    specs = run_specs(c)
    assert run_specs(c, 10) == specs[:10]  # a prefix (--runs N) gives the same runs
    for a, b in zip(specs[0::2], specs[1::2]):
        # `each` controller: the pair shares seed and sampled values, differs in the controller
        assert a.seed == b.seed and a.values["current_speed"] == b.values["current_speed"]
        assert (a.values["controller"], b.values["controller"]) == ("mrac", "nmpc")
    seeds = {s.seed for s in specs[0::2]}
    assert len(seeds) == 1000  # distinct per sample
    v = np.array([s.values["current_speed"] for s in specs[0::2]])
    assert v.min() >= 0.0 and v.max() <= 0.3
    # uniform on [0, 0.3]: mean 0.15, σ = 0.3/√12; 4 standard errors of the mean of 1000 samples
    assert v.mean() == pytest.approx(0.15, abs=4 * 0.3 / math.sqrt(12) / math.sqrt(1000))
    p = np.mean([s.values["lateral_failure"] for s in specs[0::2]])
    assert p == pytest.approx(0.5, abs=4 * math.sqrt(0.25 / 1000))
    # failure on: the default failure time; off: the scenario's faults are not overridden
    for s in specs[:20]:
        if s.values["lateral_failure"]:
            assert s.overrides["faults"] == {"lateral_failure_time": 300.0}
        else:
            assert "faults" not in s.overrides
    # the documented override keys
    assert specs[0].overrides["current"] == {"speed": specs[0].values["current_speed"], "direction_deg": specs[0].values["current_direction_deg"]}
    assert specs[0].overrides["plant"] == {"parameter_error": 0.5}
    assert specs[0].overrides["sensors"] == {"sonar": {"dropout_probability": 0.1}}
    assert specs[0].overrides["controller"] == {"type": "mrac"}


def test_different_campaign_in_same_folder_refused(reference, tmp_path):
    path = _write_campaign(tmp_path)
    out = tmp_path / "out"
    run_campaign(path, out, run_fn=cheap_run, workers=0, progress=False, max_runs=2)
    path.write_text(CAMPAIGN.format(runs=12).replace("seed = 2007", "seed = 1"))
    with pytest.raises(InputError, match=r"different campaign \(the seed\); use another --out"):
        run_campaign(path, out, run_fn=cheap_run, workers=0, progress=False)


def test_a_moved_campaign_file_is_named_as_the_reason(tmp_path):
    """The same campaign, its file moved to another folder (the base scenario named by the same absolute path):
    the record names the scenario relative to the campaign file, so the folder is refused, and the line says
    that this is why (not a changed seed or dimension)."""
    path = _write_campaign(tmp_path)
    scenario = json.dumps(str(tmp_path / "scenario.toml"))
    path.write_text(CAMPAIGN.format(runs=12).replace('"scenario.toml"', scenario))
    out = tmp_path / "out"
    run_campaign(path, out, run_fn=cheap_run, workers=0, progress=False, max_runs=2)
    moved = tmp_path / "elsewhere" / "c.toml"
    moved.parent.mkdir()
    moved.write_text(path.read_text())
    with pytest.raises(InputError, match=r"different campaign \(the base scenario as named from the campaign file's "
                                         r"folder: 'scenario.toml', now '../scenario.toml'\)"):
        run_campaign(moved, out, run_fn=cheap_run, workers=0, progress=False)


def test_a_run_fn_of_ones_own_judges_by_its_own_metrics(tmp_path):
    """The summary's names are checked against metrics.json's schema for rovctl's own runs only: a run_fn of the
    caller's (the public API) may rank and judge by the metrics it returns."""
    text = CAMPAIGN.format(runs=3)
    mine = text.replace('criteria = { mission_complete = true, min_altitude_m = { min = 1.0 } }\n'
                        'worst_metric = "min_altitude_m"', 'criteria = { cost = { max = 2.0 } }\nworst_metric = "cost"')
    assert mine != text
    path = _write_campaign(tmp_path, runs=3, text=mine)
    summary = run_campaign(path, tmp_path / "out", run_fn=lambda p, o, seed: {"cost": float(seed % 4)},
                           workers=0, progress=False)
    _, rows = read_results(tmp_path / "out" / "results.csv")
    assert summary["runs_successful"] == sum(float(r["cost"]) <= 2.0 for r in rows.values())
    with pytest.raises(InputError, match=r"summary.criteria.cost: unknown metric 'cost'"):
        run_campaign(path, tmp_path / "out2", workers=0, progress=False)  # rovctl's own runs have no 'cost'


BAD = [
    ("unknown top-level key", "[campaing]\n", "campaing: unknown key"),
    ("unknown dimension", "[dimensions]\ncurrent_sped = 0.1\n", "dimensions.current_sped: unknown key"),
    ("min > max", "[dimensions]\ncurrent_speed = { min = 0.3, max = 0.1 }\n", "impossible range"),
    ("negative speed", "[dimensions]\ncurrent_speed = { min = -0.1, max = 0.3 }\n", "current_speed.min: must be in"),
    ("probability > 1", "[dimensions]\nsonar_dropout_probability = 1.5\n", "sonar_dropout_probability: must be in"),
    ("unknown campaign key", "[campaign]\nrunz = 3\n", "campaign.runz: unknown key"),
]


@pytest.mark.parametrize("label, text, message", BAD, ids=[b[0] for b in BAD])
def test_bad_campaign_file_exits_2_with_one_line(tmp_path, capsys, label, text, message):
    good = "[campaign]\nscenario = 'scenario.toml'\nruns = 4\nseed = 1\n"
    if text.startswith("[campaign]"):
        body = "[campaign]\nscenario = 'scenario.toml'\nruns = 4\nseed = 1\n" + text.split("\n", 1)[1]
    else:
        body = good + text
    path = _write_campaign(tmp_path, text=body)
    code = main(["campaign", str(path), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("rovctl campaign: error: ")
    assert message in err
    assert not (tmp_path / "out").exists()


def test_runs_zero_exits_2(tmp_path, capsys):
    path = _write_campaign(tmp_path, text="[campaign]\nscenario = 'scenario.toml'\nruns = 0\nseed = 1\n")
    assert main(["campaign", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "campaign.runs: must be at least 1, got 0" in capsys.readouterr().err


def test_cli_runs_and_resumes_in_process(tmp_path, capsys, monkeypatch):
    # the CLI's default run function is rovctl.mission.simulate.run_sampled; stand in for it here
    monkeypatch.setattr(campaign_mod, "_default_run_fn", cheap_run)
    path = _write_campaign(tmp_path)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "0", "--runs", "4", "--no-progress"]) == 0
    assert len(read_results(out / "results.csv")[1]) == 4
    assert main(["campaign", str(path), "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    assert sorted(read_results(out / "results.csv")[1]) == list(range(12))
    assert "12/12 runs done" in capsys.readouterr().out


def test_existing_scheduler_matches_serial(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    ref_path, ref_out, _ = reference
    path = _write_campaign(tmp_path)
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=":0", silence_logs=40) as cluster:
        summary = run_campaign(path, out, run_fn=cheap_run, scheduler=cluster.scheduler_address, progress=False)
    assert summary["this_invocation"]["scheduler"] == cluster.scheduler_address
    assert (out / "results.csv").read_bytes() == (ref_out / "results.csv").read_bytes()


def test_unreachable_scheduler_is_an_input_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(campaign_mod, "_default_run_fn", cheap_run)
    monkeypatch.setattr(campaign_mod, "SCHEDULER_TIMEOUT", "1s")  # nothing listens on port 9
    path = _write_campaign(tmp_path)
    code = main(["campaign", str(path), "--out", str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:9", "--no-progress"])
    assert code == 2
    assert "--scheduler: cannot connect to the Dask scheduler" in capsys.readouterr().err


def test_bad_fixed_override_is_refused_before_any_run(tmp_path, capsys):
    """A [fixed] key the scenario does not know fails at start-up (exit 2), not run by run."""
    root = Path(__file__).resolve().parents[1]
    camp = tmp_path / "bad.toml"
    camp.write_text(
        "[campaign]\nname = \"bad\"\nscenario = " + json.dumps(str(root / "scenarios" / "survey.toml"))
        + "\nruns = 2\nseed = 1\n\n[dimensions]\nparameter_error = 0.1\n\n[fixed]\nplant = { umbilicus = \"none\" }\n"
    )
    out = tmp_path / "out"
    assert main(["campaign", str(camp), "--out", str(out), "--workers", "0", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plant.umbilicus" in err[0]
    assert not (out / "results.csv").exists()


def test_tether_dimensions_set_the_truth_plant_s_umbilical(tmp_path):
    """The tether dimensions (issue 14): ``umbilical`` sets ``plant.umbilical`` and ``tether_length`` the
    ``[umbilical]`` table's length; the run's scenario, loaded with those overrides, flies the MoorDyn
    tether of that length (or none), paired on the same sample."""
    from rovctl.mission.scenario import load_scenario

    root = Path(__file__).resolve().parents[1]
    text = textwrap.dedent(f"""
        [campaign]
        name = "tether"
        scenario = "{root / 'scenarios' / 'survey.toml'}"
        runs = 4
        seed = 3
        [dimensions]
        tether_length = {{ min = 100.0, max = 200.0 }}
        umbilical = {{ each = ["none", "moordyn"] }}
        """)
    specs = run_specs(load_campaign(_write_campaign(tmp_path, text=text)))
    assert [s.values["umbilical"] for s in specs] == ["none", "moordyn", "none", "moordyn"]
    for s in specs:
        assert s.overrides["plant"] == {"umbilical": s.values["umbilical"]}
        assert s.overrides["umbilical"] == {"length": s.values["tether_length"]}
        assert 100.0 <= s.values["tether_length"] <= 200.0
        sc = load_scenario(root / "scenarios" / "survey.toml", overrides=s.overrides)
        assert sc.plant.umbilical == s.values["umbilical"]
        assert sc.umbilical.length == s.values["tether_length"]
    assert specs[0].seed == specs[1].seed and specs[0].values["tether_length"] == specs[1].values["tether_length"]


def test_rewrites_that_keep_rows_formatted_give_the_bytes_of_one_write(tmp_path):
    """results.csv rewritten as runs come (the rows' lines kept between rewrites, a metric that appears
    late adding a column, a row replaced by a new one) holds the bytes ``csv.DictWriter`` writes for the
    final rows at once — the independent reference: the standard library's writer on the whole table."""
    import csv
    import io

    dims = ["current_speed"]
    rows: dict = {}
    lines = campaign_mod._RowLines()
    out = tmp_path / "results.csv"
    for i in (3, 0, 7, 1, 2, 9):
        rows[i] = {"run_id": str(i), "seed": str(100 + i), "current_speed": repr(0.01 * i), "status": "ok",
                   "error": "", "m": repr(i * 1.5)}
        if i == 7:
            rows[i]["late_metric"] = "x, with a comma"  # a new column: every row's line is formatted again
        campaign_mod._write_results(out, rows, dims, lines=lines)
    rows[0] = dict(rows[0], status="failed", error='it said "no"\nthen stopped')  # replaced, not edited
    campaign_mod._write_results(out, rows, dims, lines=lines)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["run_id", "seed", "current_speed", "status", "error", "late_metric", "m"],
                       lineterminator="\n", restval="")
    w.writeheader()
    for i in sorted(rows):
        w.writerow(rows[i])
    assert out.read_text() == buf.getvalue()
