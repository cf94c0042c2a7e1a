"""Campaign results you can trust (issue 10).

A resumed campaign refuses to run over changed input files (every file a run reads, not only the
base scenario); every bad input — campaign file, arguments, output folder, scheduler — is one line
and exit code 2 before anything is written; user strings render literally in the plots; memory does
not grow with the number of runs typed.

Most tests stand in a cheap function for the closed loop (``rovctl.mission.simulate.run_sampled``), so the
campaign still loads and validates every run's real scenario (which is where the input files come
from) but does not fly it; one test flies real, 2-s runs end to end.
"""

from __future__ import annotations

import fnmatch
import json
import os
import shutil
import tracemalloc
from pathlib import Path

import pytest

from rovctl.studies import campaign as campaign_mod
from rovctl.mission import simulate
from rovctl.studies.campaign import MAX_RUNS, load_campaign, read_results, run_campaign, run_specs
from rovctl.cli import main

ROOT = Path(__file__).resolve().parents[1]


def stand_in(scenario_path: str, overrides: dict, seed: int) -> dict:
    """The metrics of a run without flying it: a deterministic function of the seed."""
    return {"min_altitude_m": 2.0 + (seed % 1000) / 1000.0, "mission_complete": True}


def no_plots(monkeypatch):
    """The figures are not the subject (test_mathtext_in_names_is_drawn_literally draws them): skip
    them, a few seconds per invocation on this machine."""
    monkeypatch.setattr(campaign_mod, "plot_campaign", lambda out_dir: [])


@pytest.fixture
def no_flight(monkeypatch):
    """Runs call the stand-in (counted); validation still loads every run's real scenario."""
    no_plots(monkeypatch)
    calls = []

    def counted(scenario_path, overrides, seed):
        calls.append(seed)
        return stand_in(scenario_path, overrides, seed)

    monkeypatch.setattr(simulate, "run_sampled", counted)
    return calls


def snapshot(folder: Path) -> dict | None:
    """Every file below ``folder`` by relative path with its bytes (None: the folder does not exist)."""
    if not folder.exists():
        return None
    if folder.is_file():
        return {".": folder.read_bytes()}
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def cli(capsys, *argv) -> tuple[int, list[str]]:
    code = main(["campaign", *map(str, argv), "--no-progress"])
    err = capsys.readouterr().err
    return code, err.splitlines()


def assert_one_line_error(code, err, *needles):
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("rovctl campaign: error: ") and "Traceback" not in err[0]
    for n in needles:
        assert n in err[0], (n, err[0])


# --------------------------------------------------------------------------------------------
# a project of its own: vessel file with an `extends` chain, scenario with one, NMPC set-up, θ̂ file


@pytest.fixture
def project(tmp_path):
    """Copies of the shipped files in the shipped layout, so that each can be edited.

    campaigns/c.toml → scenarios/child.toml (extends survey.toml; vessel
    models/minerva_no_lateral.toml, which extends models/minerva.toml; θ̂ from scenarios/theta.toml);
    the NMPC runs read mpc/default.toml; campaigns/grid.toml → scenarios/grid.toml, the survey over
    the seabed grid scenarios/grid.csv.
    """
    for rel in ("models/minerva.toml", "models/minerva_no_lateral.toml", "mpc/default.toml", "scenarios/survey.toml"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / rel, tmp_path / rel)
    (tmp_path / "scenarios" / "theta.toml").write_text("[theta]\nD_l_1 = 300.0\n")
    (tmp_path / "scenarios" / "child.toml").write_text(
        'extends = "survey.toml"\n\n[scenario]\nname = "child"\nmodel = "../models/minerva_no_lateral.toml"\n'
        'settle_time = 5.0\n\n[controller.mrac]\ntheta_hat_init = "theta.toml"\n'
    )
    # the survey over a gridded seabed (a file the runs read), for campaigns/grid.toml
    survey = (ROOT / "scenarios" / "survey.toml").read_text()
    synthetic = survey[survey.index("[seabed]"):survey.index("[bottom_following]")]
    (tmp_path / "scenarios" / "grid.toml").write_text(
        survey.replace(synthetic, '[seabed]\ntype = "file"\npath = "grid.csv"\nspacing = 2.0\norigin = [-60.0, -60.0]\n\n'))
    rows = [",".join(["30.0"] * 91)] * 91
    rows[0] = "29.5" + rows[0][4:]  # one distinct node, so an edit can name it
    (tmp_path / "scenarios" / "grid.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "campaigns").mkdir()
    for name, scenario in (("c", "child"), ("grid", "grid")):
        (tmp_path / "campaigns" / f"{name}.toml").write_text(
            f'[campaign]\nname = "trust"\nscenario = "../scenarios/{scenario}.toml"\nruns = 6\nseed = 7\n\n'
            '[dimensions]\ncurrent_speed = { min = 0.0, max = 0.2 }\ncontroller = { each = ["mrac", "nmpc"] }\n'
        )
    return tmp_path, tmp_path / "campaigns" / "c.toml"


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) == 1, f"{old!r} not (once) in {path}"  # the edit really changes the file
    path.write_text(text.replace(old, new))


# the file, and an edit that changes what a run would fly (campaigns/c.toml unless said)
CHANGES = [
    ("scenarios/grid.csv", "29.5,", "20.5,"),  # seabed grid (campaigns/grid.toml)
    ("models/minerva.toml", "D_l = [300.0, 300.0, 300.0,", "D_l = [3000.0, 3000.0, 3000.0,"),  # base of the vessel chain
    ("models/minerva_no_lateral.toml", 'without_thrusters = ["lateral"]', "without_thrusters = []"),
    ("scenarios/survey.toml", "max_slope_deg = 15.0", "max_slope_deg = 5.0"),  # base of the scenario chain
    ("scenarios/child.toml", "settle_time = 5.0", "settle_time = 9.0"),  # the campaign's scenario
    ("mpc/default.toml", "N = 20 ", "N = 30 "),  # NMPC set-up, read by the nmpc runs only
    ("scenarios/theta.toml", "D_l_1 = 300.0", "D_l_1 = 900.0"),  # θ̂ initial values
]


@pytest.mark.parametrize("rel, old, new", CHANGES, ids=[c[0] for c in CHANGES])
def test_resume_refused_after_any_input_file_changed(project, no_flight, capsys, rel, old, new):
    root, camp = project
    if rel.endswith(".csv"):
        camp = camp.with_name("grid.toml")
    out = root / "out"
    assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "2")[0] == 0
    assert len(no_flight) == 2
    before = snapshot(out)
    _edit(root / rel, old, new)
    code, err = cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "3")
    assert_one_line_error(code, err, str((root / rel).resolve()), "changed", "new --out")
    assert len(no_flight) == 2  # nothing ran
    assert snapshot(out) == before  # results.csv, campaign.json, everything: byte for byte
    recorded = json.loads((out / "campaign.json").read_text())["input_files"]
    assert Path(os.path.relpath(root / rel, camp.parent)).as_posix() in recorded  # by name, beside its hash
    # the refusal is due to the edit: undone, the same command resumes
    _edit(root / rel, new, old)
    assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "3")[0] == 0
    assert len(no_flight) == 3 and sorted(read_results(out / "results.csv")[1]) == [0, 1, 2]


def test_file_read_only_by_later_runs_is_recorded_then_guarded(project, no_flight, capsys):
    """Run 0 (MRAC) reads no NMPC set-up; run 1 (NMPC) does: --runs 2 adds it to campaign.json."""
    root, camp = project
    out = root / "out"
    mpc = Path(os.path.relpath(root / "mpc/default.toml", camp.parent)).as_posix()
    assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "1")[0] == 0
    assert mpc not in json.loads((out / "campaign.json").read_text())["input_files"]
    assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "2")[0] == 0
    assert mpc in json.loads((out / "campaign.json").read_text())["input_files"]
    _edit(root / "mpc/default.toml", "N = 20 ", "N = 30 ")
    # even a smaller invocation (run 0 only, which does not read it) is refused: run 1 read it
    code, err = cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "1")
    assert_one_line_error(code, err, str((root / "mpc/default.toml").resolve()))


def test_changed_vessel_file_refused_end_to_end(tmp_path, capsys, monkeypatch):
    """The issue's reproduction with the real closed loop: 2 runs, D_l × 10 in the vessel file,
    resume with --runs 3 → exit 2 naming the file, results.csv byte-identical."""
    no_plots(monkeypatch)
    # the same closed loop with CasADi's virtual machine instead of generated C: the session's
    # private code cache would otherwise compile the plant first (≈ 30 s on this machine)
    real_run = simulate.run
    monkeypatch.setattr(simulate, "run", lambda scenario, progress=False, **kw: real_run(scenario, progress, native=False))
    vessel = tmp_path / "vessel.toml"
    shutil.copyfile(ROOT / "models" / "minerva.toml", vessel)
    camp = tmp_path / "c.toml"
    camp.write_text(
        '[campaign]\nname = "dl"\nscenario = ' + json.dumps(str(ROOT / "scenarios" / "survey.toml"))
        + "\nruns = 6\nseed = 1\n\n[dimensions]\ncurrent_speed = { min = 0.0, max = 0.2 }\n\n[fixed]\n"
        + "scenario = { model = " + json.dumps(str(vessel)) + ", duration = 2.0 }\n"
    )
    out = tmp_path / "out"
    assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "2")[0] == 0
    _, rows = read_results(out / "results.csv")
    assert [r["status"] for r in rows.values()] == ["ok", "ok"]
    results = (out / "results.csv").read_bytes()
    _edit(vessel, "D_l = [300.0, 300.0, 300.0, 100.0, 100.0, 100.0]", "D_l = [3000.0, 3000.0, 3000.0, 1000.0, 1000.0, 1000.0]")
    code, err = cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "3")
    assert_one_line_error(code, err, str(vessel.resolve()), "changed")
    assert (out / "results.csv").read_bytes() == results


# --------------------------------------------------------------------------------------------
# the scheduler and the output folder are checked before anything is written


def _survey_campaign(folder: Path, extra: str = "", runs: int = 4, name: str = "t") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    camp = folder / "c.toml"
    camp.write_text(
        f"[campaign]\nname = {json.dumps(name)}\nscenario = " + json.dumps(str(ROOT / "scenarios" / "survey.toml"))
        + f"\nruns = {runs}\nseed = 3\n\n[dimensions]\ncurrent_speed = {{ min = 0.0, max = 0.2 }}\n" + extra
    )
    return camp


@pytest.mark.parametrize("earlier_runs", [0, 1], ids=["new folder", "resumed folder"])
def test_unreachable_scheduler_writes_nothing(tmp_path, no_flight, capsys, monkeypatch, earlier_runs):
    pytest.importorskip("distributed")
    monkeypatch.setattr(campaign_mod, "SCHEDULER_TIMEOUT", "1s")  # nothing listens on port 9
    camp = _survey_campaign(tmp_path)
    out = tmp_path / "out"
    if earlier_runs:
        assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", str(earlier_runs))[0] == 0
    before = snapshot(out)
    code, err = cli(capsys, camp, "--out", out, "--scheduler", "tcp://127.0.0.1:9")
    assert_one_line_error(code, err, "--scheduler", "cannot connect")
    assert snapshot(out) == before  # None: not even the folder
    assert len(no_flight) == earlier_runs


def _below_file(tmp: Path) -> Path:
    (tmp / "a_file").write_text("x")
    return tmp / "a_file" / "out"


def _existing_file(tmp: Path) -> Path:
    (tmp / "out.txt").write_text("x")
    return tmp / "out.txt"


def _read_only_folder(tmp: Path) -> Path:
    if os.geteuid() == 0:
        pytest.skip("root writes into any folder")
    (tmp / "ro").mkdir()
    (tmp / "ro").chmod(0o500)
    return tmp / "ro" / "out"


@pytest.mark.parametrize("make_out, reason", [
    (_existing_file, "exists and is not a folder"),
    (_below_file, "which is a file, not a folder"),
    (_read_only_folder, "cannot write there"),
], ids=["existing file", "below a file", "read-only folder"])
def test_bad_output_folder_is_one_line_before_any_work(tmp_path, no_flight, capsys, make_out, reason):
    camp = _survey_campaign(tmp_path / "c")
    out = make_out(tmp_path)
    before = snapshot(tmp_path)
    code, err = cli(capsys, camp, "--out", out, "--workers", "0")
    assert_one_line_error(code, err, str(out), "--out", reason)
    assert no_flight == [] and snapshot(tmp_path) == before


# --------------------------------------------------------------------------------------------
# user strings in the figures


def test_mathtext_in_names_is_drawn_literally(tmp_path, monkeypatch, capsys):
    """A campaign name and a metric name that are broken mathtext: the plots are still written. (A summary can
    only rank by a metric of rovctl.mission.metrics.METRICS; the stand-in's broken name reaches the metrics plot.)"""
    name = r"bad $\frac{$ x"
    metric = r"cost $\frac{$ N"

    def run(scenario_path, overrides, seed):
        return {metric: float(seed % 7), "min_altitude_m": 2.0 - 0.1 * (seed % 5), "mission_complete": True}

    monkeypatch.setattr(simulate, "run_sampled", run)
    extra = '\n[summary]\nworst_metric = "min_altitude_m"\nworst_is = "low"\n'
    camp = _survey_campaign(tmp_path, extra, runs=3, name=name)
    out = tmp_path / "out"
    assert cli(capsys, camp, "--out", out, "--workers", "0")[0] == 0
    import matplotlib.image  # noqa: PLC0415

    for png in ("success.png", "metrics.png", "worst.png"):
        img = matplotlib.image.imread(out / png)  # a real, decodable figure
        assert img.ndim == 3 and min(img.shape[:2]) > 100
    summary = json.loads((out / "summary.json").read_text())
    assert summary["campaign"] == name and metric in summary["metrics"]  # the data keep the string as typed


# --------------------------------------------------------------------------------------------
# every other bad input: one line, exit 2, nothing written


def _prior(tmp: Path, camp: Path, capsys) -> Path:
    """An output folder holding two finished runs of ``camp``."""
    out = tmp / "out"
    assert cli(capsys, camp, "--out", out, "--workers", "0", "--runs", "2")[0] == 0
    return out


def _corrupt(name: str, data: bytes):
    def prep(tmp, camp, capsys):
        out = _prior(tmp, camp, capsys)
        (out / name).write_bytes(data)
        return out

    return prep


def _older_record(tmp, camp, capsys):
    out = _prior(tmp, camp, capsys)
    meta = json.loads((out / "campaign.json").read_text())
    del meta["input_files"], meta["format"]  # the layout before per-file hashes
    (out / "campaign.json").write_text(json.dumps(meta))
    return out


_BASE = "[campaign]\nname = \"b\"\nscenario = {scenario}\nruns = 4\nseed = 1\n"

# (id, campaign file (str or bytes; {scenario} is the survey's path), extra arguments, prepare the
# output folder, text the one error line must contain)
BAD_INPUT = [
    ("malformed TOML", "[campaign\nruns = ", (), None, "not valid TOML"),
    ("binary campaign file", b"\x89PNG\r\n\x1a\n\x00\xff\xfe", (), None, "not a text file"),
    ("NaN in [fixed]", _BASE + "[fixed]\ncurrent = { speed = nan }\n", (), None, "fixed.current.speed"),
    ("inf in [fixed]", _BASE + "[fixed]\nscenario = { duration = inf }\n", (), None, "scenario.duration"),
    ("inf in a [fixed] list", _BASE + "[fixed]\ninitial = { eta = [inf, 0.0, 20.0, 0.0, 0.0, 0.0] }\n", (), None,
     "initial.eta"),
    ("huge campaign.runs", _BASE.replace("runs = 4", "runs = 1000000000"), (), None, "campaign.runs"),
    ("--runs 0", _BASE, ("--runs", "0"), None, "--runs"),
    ("missing scenario", _BASE.replace("{scenario}", '"nowhere.toml"'), (), None, "campaign.scenario: file not found"),
    ("scenario is a folder", _BASE.replace("{scenario}", '"."'), (), None, "campaign.scenario: is a folder"),
    ("NUL in the scenario path", _BASE.replace("{scenario}", '"a\\u0000b.toml"'), (), None, "campaign.scenario"),
    ("binary campaign.json", _BASE, (), _corrupt("campaign.json", b"\xff\xfe\x00{"), "campaign.json"),
    ("binary results.csv", _BASE, (), _corrupt("results.csv", b"\xff\xfe\x00\x89"), "results.csv"),
    ("binary timings.csv", _BASE, (), _corrupt("timings.csv", b"\xff\xfe\x00\x89"), "timings.csv"),
    ("record of an older rovctl", _BASE, (), _older_record, "campaign.json: written by an older rovctl"),
    # a name no run has would fail every run (a criterion finds no value) or rank none, after the whole campaign
    ("misspelt criterion", _BASE + "[summary]\ncriteria = { min_altitud_m = { min = 1.0 } }\n", (), None,
     "summary.criteria.min_altitud_m: unknown metric 'min_altitud_m' (did you mean 'min_altitude_m'?)"),
    ("misspelt worst_metric", _BASE + '[summary]\nworst_metric = "min_altitud_m"\n', (), None,
     "summary.worst_metric: unknown metric 'min_altitud_m' (did you mean 'min_altitude_m'?)"),
    ("criterion on a timing", _BASE + "[summary]\ncriteria = { wall_time_s = { max = 60.0 } }\n", (), None,
     "summary.criteria.wall_time_s: 'wall_time_s' measures the machine"),
    ("timing pattern of no metric", _BASE + 'timing_metrics = ["solve_tme_*"]\n', (), None,
     "campaign.timing_metrics[0]: 'solve_tme_*' matches no metric"),
    ("criterion sent to timings by a pattern", _BASE + 'timing_metrics = ["thrust_*"]\n[summary]\n'
     'criteria = { "thrust_effort_by_thruster_Ns.lateral" = { max = 1.0 } }\n', (), None,
     "'thrust_effort_by_thruster_Ns.lateral' measures the machine"),
    ("a pattern as a criterion", _BASE + '[summary]\ncriteria = { "thrust_effort_by_thruster_Ns.[lp]*" = true }\n',
     (), None, "unknown metric 'thrust_effort_by_thruster_Ns.[lp]*'"),
]


@pytest.mark.parametrize("label, text, args, prepare, needle", BAD_INPUT, ids=[b[0] for b in BAD_INPUT])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, no_flight, capsys, label, text, args, prepare, needle):
    camp = tmp_path / "c.toml"
    if isinstance(text, bytes):
        camp.write_bytes(text)
    else:
        camp.write_text(text.replace("{scenario}", json.dumps(str(ROOT / "scenarios" / "survey.toml"))))
    out = tmp_path / "out"
    if prepare is not None:
        prepare(tmp_path, camp, capsys)
    before, n_before = snapshot(out), len(no_flight)
    code, err = cli(capsys, camp, "--out", out, "--workers", "0", *args)
    assert_one_line_error(code, err, needle)
    assert str(camp) in err[0] or "--runs" in err[0] or str(out) in err[0]  # names the file or the argument
    assert snapshot(out) == before and len(no_flight) == n_before


# --------------------------------------------------------------------------------------------
# memory does not grow with the number of runs


def test_run_specifications_are_not_listed_up_front(tmp_path):
    """A campaign of MAX_RUNS runs: peak memory before the first run stays far below what a list of
    every run's specification would take (measured here on a 2000-run prefix and scaled)."""
    (tmp_path / "s.toml").write_text("[scenario]\nname = 'dummy'\n")
    camp = tmp_path / "c.toml"
    camp.write_text(
        f"[campaign]\nscenario = 's.toml'\nruns = {MAX_RUNS}\nseed = 1\n\n[dimensions]\nparameter_error = 0.5\n"
        "current_speed = { min = 0.0, max = 0.3 }\ncurrent_direction_deg = { min = 0.0, max = 360.0 }\n"
        "lateral_failure = { probability = 0.5 }\ncontroller = { each = ['mrac', 'nmpc'] }\n"
    )
    c = load_campaign(camp)
    tracemalloc.start()
    try:
        specs = run_specs(c, 2000)
        per_run = tracemalloc.get_traced_memory()[0] / len(specs)
        del specs
        tracemalloc.reset_peak()
        peak = {}

        def first_run(scenario_path, overrides, seed):
            peak["bytes"] = tracemalloc.get_traced_memory()[1]
            raise SystemExit("stop after the set-up")  # not an Exception: ends the campaign

        with pytest.raises(SystemExit):
            run_campaign(camp, tmp_path / "out", run_fn=first_run, workers=0, progress=False)
    finally:
        tracemalloc.stop()
    listed = per_run * MAX_RUNS  # ≈ 180 MB on today's layout
    # the set-up may hold a list of pending run ids (≈ 36 B each) and constant overhead, not the
    # specifications (≈ 1.8 kB each): a factor 10 separates the two with room on both sides
    assert peak["bytes"] < listed / 10, (peak["bytes"], listed)


def test_every_results_column_a_summary_may_name_is_accepted(tmp_path):
    """The check does not refuse what a real run writes: every column of results.csv from a run of the
    default survey (metrics flattened, the events counted) is a name the summary may use, and the
    shipped campaigns load."""
    from rovctl.mission.metrics import metric_columns
    from rovctl.studies.campaign import _check_metric_names

    row = simulate.run_sampled(ROOT / "scenarios" / "survey.toml", {"scenario": {"duration": 5.0}}, 1)
    flat = campaign_mod._flatten(row)
    names = [n for n in flat if not any(fnmatch.fnmatchcase(n, p) for p in campaign_mod._DEFAULT_TIMING)]
    assert "thrust_effort_by_thruster_Ns.lateral" in names and "min_altitude_m" in names
    _check_metric_names({n: True for n in names}, names[0], campaign_mod._DEFAULT_TIMING, [], tmp_path / "c.toml")
    # timing patterns match the flattened names, table members included
    _check_metric_names({}, None, ["observer_rms_error.*", "thrust_effort_by_thruster_Ns.lateral"], [], tmp_path)
    assert all(any(fnmatch.fnmatchcase(n, c) for c in metric_columns()) for n in names)
    for path in sorted((ROOT / "campaigns").glob("*.toml")):
        load_campaign(path)
