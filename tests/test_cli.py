"""The command line on bad input: exit code 2, one line on stderr, no traceback, nothing written."""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import STATES, TAUS, write_log
from rovctl.cli import main
from rovctl.io import dump_toml


def _run(argv, capsys):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _one_line_error(err, *needles):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])


# --------------------------------------------------------------------------------------------
# codegen with a bad vessel file


def _bad_models(minerva_dict):
    def mut(fn):
        d = copy.deepcopy(minerva_dict)
        fn(d)
        return d

    return {
        "missing key": (mut(lambda d: d["damping"].pop("D_q")), "damping.D_q"),
        "wrong shape": (mut(lambda d: d["damping"].update(D_l=[1.0, 2.0])), "damping.D_l"),
        "non-symmetric M": (mut(lambda d: d["inertia"]["M"][1].__setitem__(3, -100.0)), "inertia.M"),
        "non-PD M": (mut(lambda d: d["inertia"]["M"][5].__setitem__(5, 0.0)), "inertia.M"),
        "negative damping": (mut(lambda d: d["damping"].update(D_l=[300.0, -1.0, 300.0, 100.0, 100.0, 100.0])),
                             "damping.D_l"),
        "unknown key": (mut(lambda d: d["cable"].update(stiffness=3.0)), "cable.stiffness"),
    }


@pytest.mark.parametrize("case", ["missing key", "wrong shape", "non-symmetric M", "non-PD M", "negative damping",
                                  "unknown key"])
def test_codegen_bad_model(tmp_path, minerva_dict, capsys, case):
    data, key = _bad_models(minerva_dict)[case]
    bad = tmp_path / "bad.toml"
    bad.write_text(dump_toml(data))
    out = tmp_path / "out"
    code, stdout, err = _run(["codegen", "--model", bad, "--out", out], capsys)
    assert code == 2
    _one_line_error(err, "rovctl codegen: error:", str(bad), key)
    assert not out.exists()


def test_codegen_missing_model_file(tmp_path, capsys):
    code, _, err = _run(["codegen", "--model", tmp_path / "nope.toml", "--out", tmp_path / "o"], capsys)
    assert code == 2
    _one_line_error(err, "file not found")


def test_console_script_bad_model(tmp_path, minerva_dict):
    # the real entry point in a fresh interpreter: exit 2, one line, no traceback
    data, key = _bad_models(minerva_dict)["negative damping"]
    bad = tmp_path / "bad.toml"
    bad.write_text(dump_toml(data))
    proc = subprocess.run([sys.executable, "-m", "rovctl.cli", "codegen", "--model", str(bad), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 2
    _one_line_error(proc.stderr, key)
    assert proc.stdout == ""


# --------------------------------------------------------------------------------------------
# replay


def _good_log(tmp_path, n=6, name="log.csv"):
    t = np.arange(n) * 0.1
    data = np.column_stack([t, np.full((n, 6), 20.0), np.zeros((n, 12))])
    return write_log(tmp_path / name, ("t",) + TAUS + STATES, data), data


def _bad_log(tmp_path, case):
    path, data = _good_log(tmp_path, name="bad.csv")
    cols = ["t", *TAUS, *STATES]
    if case == "missing column":
        return write_log(path, [c for c in cols if c != "tau_N"], np.delete(data, 6, axis=1)), "column 'tau_N'"
    if case == "non-increasing t":
        data[4, 0] = data[3, 0]
        return write_log(path, cols, data), "row 6"
    if case == "NaN":
        data[2, 1 + 6 + 4] = np.nan  # theta (t, 6 τ, then x y z phi theta)
        return write_log(path, cols, data), "row 4: column 'theta'"
    if case == "empty":
        path.write_text("")
        return path, "empty file"
    if case == "not CSV":
        path.write_bytes(bytes(range(256)) * 4)
        return path, "not a"
    raise AssertionError(case)


REPLAY_BAD = ["missing column", "non-increasing t", "NaN", "empty", "not CSV"]


@pytest.mark.parametrize("case", REPLAY_BAD)
def test_replay_bad_log_new_dir(tmp_path, minerva_path, capsys, case):
    log, needle = _bad_log(tmp_path, case)
    out = tmp_path / "out"
    code, stdout, err = _run(["replay", log, "--model", minerva_path, "--out", out], capsys)
    assert code == 2
    _one_line_error(err, "rovctl replay: error:", str(log), needle)
    assert not out.exists()  # nothing written, not even the folder


@pytest.fixture(scope="module")
def good_run(tmp_path_factory, minerva_path):
    """A folder holding the output of a good replay (made once; tests work on copies)."""
    tmp = tmp_path_factory.mktemp("good")
    good, _ = _good_log(tmp)
    assert main(["replay", str(good), "--model", str(minerva_path), "--out", str(tmp / "out")]) == 0
    return tmp / "out"


@pytest.mark.parametrize("case", REPLAY_BAD)
def test_replay_bad_log_existing_dir_untouched(tmp_path, minerva_path, capsys, good_run, case):
    # an earlier good replay in DIR survives a bad one byte for byte
    out = tmp_path / "out"
    shutil.copytree(good_run, out)
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"replay.csv", "comparison.json", "replay.png", "replay_error.png"}
    log, needle = _bad_log(tmp_path, case)
    code, _, err = _run(["replay", log, "--model", minerva_path, "--out", out], capsys)
    assert code == 2
    _one_line_error(err, needle)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no temp files left either


@pytest.mark.parametrize("extra, needle", [
    (["--x0", "1,2,3"], "--x0: must have 12 values"),
    (["--x0", "a,b,c,d,e,f,g,h,i,j,k,l"], "--x0: must be 12 comma-separated numbers"),
    (["--max-step", "0"], "--max-step: must be a positive number"),
    (["--max-step", "fast"], "--max-step: must be a number"),
])
def test_replay_bad_arguments(tmp_path, minerva_path, capsys, extra, needle):
    log, _ = _good_log(tmp_path)
    out = tmp_path / "out"
    code, _, err = _run(["replay", log, "--model", minerva_path, "--out", out, *extra], capsys)
    assert code == 2
    _one_line_error(err, needle)
    assert not out.exists()


def test_replay_without_states_needs_x0(tmp_path, minerva_path, capsys):
    t = np.arange(5) * 0.2
    log = write_log(tmp_path / "tau_only.csv", ("t",) + TAUS, np.column_stack([t, np.zeros((5, 6))]))
    out = tmp_path / "out"
    code, _, err = _run(["replay", log, "--model", minerva_path, "--out", out], capsys)
    assert code == 2
    _one_line_error(err, "no initial state", "--x0")
    assert not out.exists()
    code, stdout, _ = _run(["replay", log, "--model", minerva_path, "--out", out, "--x0", "0,0,5,0,0,0,0,0,0,0,0,0"],
                           capsys)
    assert code == 0 and (out / "replay.csv").is_file()


def test_replay_out_is_a_file(tmp_path, minerva_path, capsys):
    log, _ = _good_log(tmp_path)
    out = tmp_path / "out"
    out.write_text("keep me")
    code, _, err = _run(["replay", log, "--model", minerva_path, "--out", out], capsys)
    assert code == 2
    _one_line_error(err, "not a folder")
    assert out.read_text() == "keep me"


def test_replay_bad_model(tmp_path, minerva_dict, capsys):
    log, _ = _good_log(tmp_path)
    data, key = _bad_models(minerva_dict)["unknown key"]
    bad = tmp_path / "bad.toml"
    bad.write_text(dump_toml(data))
    code, _, err = _run(["replay", log, "--model", bad, "--out", tmp_path / "out"], capsys)
    assert code == 2
    _one_line_error(err, key)


def test_console_script_replay_bad_log(tmp_path, minerva_path):
    log, needle = _bad_log(tmp_path, "NaN")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "rovctl.cli", "replay", str(log), "--model", str(minerva_path),
                           "--out", str(out)], capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 2
    _one_line_error(proc.stderr, needle)
    assert not out.exists()


def test_strict_exits_1_when_the_mission_did_not_do_its_job(tmp_path, capsys):
    """--strict: the exit code follows metrics.json's mission_complete (the results are written either way); a
    3-s survey flies none of its lines, the thesis simulation all eight waypoints."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    short = ["run", str(root / "scenarios" / "survey.toml"), "--set", "scenario.duration=3", "--no-plots", "--quiet"]
    assert main(short + ["--out", str(tmp_path / "lax")]) == 0
    assert main(short + ["--out", str(tmp_path / "strict"), "--strict"]) == 1
    assert json.loads((tmp_path / "strict" / "metrics.json").read_text())["mission_complete"] is False
    assert "mission not complete" in capsys.readouterr().err
    full = ["run", str(root / "scenarios" / "thesis_simulation.toml"), "--no-plots", "--quiet", "--strict"]
    assert main(full + ["--out", str(tmp_path / "thesis")]) == 0
    assert json.loads((tmp_path / "thesis" / "metrics.json").read_text())["mission_complete"] is True
