"""Bad inputs a hostile review of the CLI found after the first fixes of issue 10 (one test each).

Each case: exit code 2, one stderr line naming the path or key, no traceback, nothing written —
checked before any work — or, for the valid cases, the documented behaviour.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rovctl.cli import main
from rovctl.commands.run import parse_overrides
from rovctl.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
THESIS = str(ROOT / "scenarios" / "thesis_initialisation.toml")
MODEL = str(ROOT / "models" / "minerva.toml")


def _refused(capsys, argv, *needles):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    lines = [line for line in cap.err.splitlines() if line.strip()]
    assert code == 2, cap.err
    assert len(lines) == 1 and "Traceback" not in cap.out + cap.err, cap.err
    for n in needles:
        assert str(n) in lines[0], lines[0]
    return lines[0]


def test_an_output_file_that_is_a_link_is_not_replaced(tmp_path, capsys):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    _refused(capsys, ["allocate", "--model", MODEL, "--tau", "1,0,0,0,0,0", "--out", link], "link.csv", "--out")
    assert link.is_symlink() and target.read_text() == "keep me"


@pytest.mark.parametrize("kind", ["broken", "loop"])
def test_an_output_folder_behind_a_bad_link_is_refused_before_the_run(tmp_path, capsys, kind):
    a = tmp_path / "a"
    if kind == "broken":
        a.symlink_to(tmp_path / "nowhere" / "deeper")
        out = a
    else:
        b = tmp_path / "b"
        a.symlink_to(b)
        b.symlink_to(a)
        out = a / "run"
    _refused(capsys, ["run", THESIS, "--out", out, "--quiet", "--no-plots"], "--out")


def test_a_name_too_long_for_the_file_system_is_one_line(tmp_path, capsys):
    _refused(capsys, ["run", THESIS, "--out", tmp_path / ("a" * 300), "--quiet"], "--out", "longer than")
    _refused(capsys, ["thrusters", "--model", tmp_path / ("e" * 300 + ".toml")], "unusable path")


def test_toml_nested_too_deeply_is_one_line(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    _refused(capsys, ["thrusters", "--model", deep], "deep.toml", "nested too deeply")


def test_sizes_and_magnitudes_that_would_exhaust_the_machine_are_refused(tmp_path, capsys):
    text = (ROOT / "mpc" / "default.toml").read_text()
    assert "N = 20" in text
    mpc = tmp_path / "n.toml"
    mpc.write_text(text.replace("N = 20", "N = 100000000"))
    _refused(capsys, ["run", THESIS, "--out", tmp_path / "o", "--quiet", "--controller", "nmpc",
                      "--set", f'controller.nmpc.config="{mpc}"'], "horizon.N", "at most 500")
    vessel = tmp_path / "v.toml"
    vtext = (ROOT / "models" / "minerva.toml").read_text()
    assert "\nW = 405.0" in vtext
    vessel.write_text(vtext.replace("\nW = 405.0", "\nW = 1e308"))
    _refused(capsys, ["thrusters", "--model", vessel], "v.toml", "restoring.W")
    assert not (tmp_path / "o").exists()


def test_set_cannot_descend_into_a_value_and_tables_merge():
    with pytest.raises(InputError, match="scenario.duration was set to a value"):
        parse_overrides(["scenario.duration=5", "scenario.duration.x=1"])
    over = parse_overrides(["scenario.duration=5", "scenario={seed = 3}"])
    assert over == {"scenario": {"duration": 5, "seed": 3}}


def test_save_theta_inside_the_run_folder_or_without_mrac_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    _refused(capsys, ["run", THESIS, "--out", out, "--quiet", "--save-theta", out / "metrics.json"], "--save-theta",
             "inside the run folder")
    _refused(capsys, ["run", THESIS, "--out", out, "--quiet", "--controller", "nmpc", "--save-theta",
                      tmp_path / "th.toml"], "--save-theta", "NMPC")
    assert not out.exists() and not (tmp_path / "th.toml").exists()


def test_a_rerun_replaces_the_earlier_runs_files_and_keeps_the_users(tmp_path, capsys):
    out = tmp_path / "run"
    (out / "plots").mkdir(parents=True)
    (out / "plots" / "supervisor.png").write_bytes(b"an earlier run's figure")
    (out / "events.csv").write_text("t,event\n1,safe\n")
    (out / "notes.txt").write_text("mine")
    assert main(["run", THESIS, "--out", str(out), "--quiet", "--no-plots", "--set", "scenario.duration=1"]) == 0
    assert not (out / "plots" / "supervisor.png").exists()  # not this run's: it would mix two runs
    assert (out / "events.csv").read_text() == "t,event,condition,mode,reason\n"  # this run's, empty
    assert (out / "notes.txt").read_text() == "mine"


def test_campaign_workers_are_bounded(tmp_path, capsys):
    cap = 4 * (os.cpu_count() or 1)
    with pytest.raises(SystemExit) as e:
        main(["campaign", str(ROOT / "campaigns" / "robustness.toml"), "--out", str(tmp_path / "c"),
              "--workers", str(cap + 1)])
    assert e.value.code == 2
    assert f"at most {cap}" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
