"""Bad input to ``rovctl run``, ``rovctl survey`` and ``rovctl compare`` (issue 10, deliverable 5).

Every case calls :func:`rovctl.cli.main` in-process and asserts the CLI contract of README "A tour of
the CLI": exit code 2, exactly one non-empty line on stderr, that line names the offending file and
the key or row (or the argument: ``--out``, ``--set``, ``--save-theta``, ``--controller``), no
traceback anywhere, and nothing written: the whole ``tmp_path`` (input files and the output folder)
has the same listing and bytes before and after, and an output folder that did not exist still does
not exist.

argparse errors (``--controller pid``) leave :func:`main` through ``SystemExit(2)``, which is what
the console script does too; the helper turns that into the return code.

Decisions documented here:

* A UTF-8 BOM before a scenario is *not* bad input: TOML files must be UTF-8, editors on Windows
  write the BOM, and rovctl's CSV reader is asked (issue 10) to accept a BOM-prefixed CSV; a BOM
  scenario must load and run like the same file without it.
* ``scenario.duration = 1e12`` is an upper bound on a mission that ends by itself. Issue 10 allows
  either fix ("bounded with a clear error or handled in bounded memory"), so that case accepts a
  clean exit 2 naming ``scenario.duration`` *or* a completed run; it must never be a traceback.
* A scenario name with mathtext (``"bad $\\frac{$ x"``) is valid input: the run must finish and
  write its plots (issue 10: "plot titles and labels render user strings literally").
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from rovctl.cli import main

ROOT = Path(__file__).resolve().parents[1]
MINERVA = ROOT / "models" / "minerva.toml"
THESIS = ROOT / "scenarios" / "thesis_simulation.toml"
SURVEY = ROOT / "scenarios" / "survey.toml"
SHORT = ["--set", "scenario.duration=2", "--no-plots", "--quiet"]
#: a case that runs longer than this is stuck in a simulation it should have refused to start
TIMEOUT_S = 120


# --------------------------------------------------------------------------------------------
# helpers


class _Timeout(BaseException):
    pass


def _alarm(_signum, _frame):
    raise _Timeout()


def _run(argv, capsys, timeout=TIMEOUT_S, refused=True):
    """``main(argv)`` -> (code, stdout, stderr); SystemExit is a return code, anything else a failure.

    ``timeout`` (s, SIGALRM) is a safety net against a bad input that starts a simulation it cannot
    finish; ``refused=False`` for valid input, where it only bounds a stuck run.
    """
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(timeout)
    try:
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse
            code = exc.code
        except _Timeout:
            why = "the input should have been refused before any work" if refused else "valid input, but stuck"
            pytest.fail(f"still running after {timeout} s ({why})")
        except BaseException as exc:  # noqa: BLE001 - any escaping exception is a traceback for the user
            cap = capsys.readouterr()
            pytest.fail(f"traceback: {type(exc).__name__}: {exc}\nstderr: {cap.err[-2000:]}")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _run_child(argv, timeout=TIMEOUT_S):
    """The console entry point in a child process, killed after ``timeout`` s.

    For the cases that today hang *inside C code* (CasADi building a huge expression), where
    SIGALRM cannot interrupt :func:`main`; the contract checked is the same.
    """
    try:
        proc = subprocess.run([sys.executable, "-m", "rovctl.cli", *map(str, argv)], capture_output=True, text=True,
                              timeout=timeout, env={**os.environ, "MPLBACKEND": "Agg"})
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running after {timeout} s (the input should have been refused before any work)")
    return proc.returncode, proc.stdout, proc.stderr


def _snapshot(*roots):
    """{path: bytes or '<dir>'} of everything under each root (None for a root that does not exist)."""
    snap = {}
    for root in map(Path, roots):
        if not root.exists():
            snap[str(root)] = None
            continue
        if root.is_file():
            snap[str(root)] = root.read_bytes()
            continue
        for dirpath, dirnames, filenames in os.walk(root):
            snap[dirpath] = "<dir>"
            for f in filenames:
                p = Path(dirpath, f)
                snap[str(p)] = p.read_bytes() if not p.is_symlink() else ("<link>", os.readlink(p))
    return snap


def _check_error(code, out, err, files=(), keys=(), forbid=()):
    """Exit 2, one stderr line naming ``files`` and ``keys``, no traceback.

    ``files`` and ``keys`` are strings or tuples of alternatives. Keys are looked for in the line
    with the file paths removed, so a key cannot be matched by accident inside a tmp_path name.
    """
    assert "Traceback" not in out + err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one non-empty stderr line, got:\n{err}"
    line = lines[0]
    assert code == 2, (code, line)
    for f in files:
        alts = f if isinstance(f, tuple) else (f,)
        assert any(str(a) in line for a in alts), (alts, line)
    rest = line
    for f in sorted({str(a) for f in files for a in (f if isinstance(f, tuple) else (f,))}, key=len, reverse=True):
        if os.sep in f:
            rest = rest.replace(f, " ")
    for k in keys:
        alts = k if isinstance(k, tuple) else (k,)
        assert any(a in rest for a in alts), (alts, line)
    for bad in forbid:
        assert bad not in line, (bad, line)


def _scenario(dst: Path, src: Path = THESIS, model: Path | None = MINERVA, edit=None) -> Path:
    """Copy a shipped scenario to ``dst`` with ``scenario.model`` made absolute (or pointing at ``model``)."""
    text = src.read_text()
    if model is not None:
        text, n = re.subn(r'(?m)^model = .*$', f'model = "{model}"', text, count=1)
        assert n == 1
    if edit is not None:
        text = edit(text)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(text)
    return dst


def _sub(pattern, repl):
    """A text edit replacing the first line matching ``pattern`` (which must exist)."""

    def edit(text):
        new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
        assert n == 1, pattern
        return new

    return edit


def _vessel(dst: Path, edit) -> Path:
    """Copy models/minerva.toml to ``dst`` and apply ``edit`` to its text."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(edit(MINERVA.read_text()))
    return dst


def _no_sonars_table(text):
    i, j = text.index("[[sonars]]"), text.index("[camera]")
    return "sonars = 5\n" + text[:i] + text[j:]


# --------------------------------------------------------------------------------------------
# the cases: name -> builder(tmp_path) returning dict(argv, out, files, keys[, forbid, extra_roots])
#
# ``out`` is the output folder (it does not exist unless the case creates it); the snapshot covers
# tmp_path and ``out``.


def _file_case(content: bytes | None = None, folder=False, keys=(), forbid=()):
    def build(tmp, src):
        scn = tmp / "input" / "scn.toml"
        scn.parent.mkdir()
        if folder:
            scn.mkdir()
        elif content is not None:
            scn.write_bytes(content)
        return dict(argv=[scn], out=tmp / "out", files=[scn], keys=keys, forbid=forbid)

    return build


def _edit_case(edit, keys, extra=SHORT):
    def build(tmp, src):
        scn = _scenario(tmp / "input" / "scn.toml", src=src, edit=edit)
        return dict(argv=[scn, *extra], out=tmp / "out", files=[scn], keys=keys)

    return build


def _set_case(sets, keys, only=None, files=None, controller=None, child=False):
    """``--set`` items on a shipped scenario (``only``, else the command's); the line must name the key and
    ``--set`` or the file."""

    def build(tmp, src):
        src = only or src
        argv = [src]
        for s in sets:
            argv += ["--set", s]
        if controller:
            argv += ["--controller", controller]
        argv += SHORT
        return dict(argv=argv, out=tmp / "out", files=files if files is not None else [("--set", str(src))],
                    keys=keys, child=child)

    return build


def _vessel_case(edit, keys, name="minerva.toml"):
    def build(tmp, src):
        vessel = _vessel(tmp / "vessel" / name, edit)
        scn = _scenario(tmp / "input" / "scn.toml", src=src, model=vessel)
        return dict(argv=[scn, *SHORT], out=tmp / "out", files=[vessel], keys=keys)

    return build


def _extends_case(target):
    def build(tmp, src):
        base = tmp / "minerva.toml"  # a valid vessel file, but outside the extending file's folder
        base.write_text(MINERVA.read_text())
        vessel = tmp / "vessel" / "child.toml"
        vessel.parent.mkdir()
        vessel.write_text(f'[vessel]\nextends = "{target}"\nname = "child"\ndescription = "x"\n')
        scn = _scenario(tmp / "input" / "scn.toml", src=src, model=vessel)
        return dict(argv=[scn, *SHORT], out=tmp / "out", files=[vessel], keys=["vessel.extends"])

    return build


def _out_file(tmp, src):
    out = tmp / "out.txt"
    out.write_text("not a folder\n")
    return dict(argv=[src, *SHORT], out=out, files=[out], keys=["--out"])


def _out_below_file(tmp, src):
    blocker = tmp / "blocker.txt"
    blocker.write_text("a file\n")
    return dict(argv=[src, *SHORT], out=blocker / "run", files=[blocker], keys=["--out"])


def _out_unwritable(tmp, src):
    out = Path("/proc/rovctl-bad-input-test/run")
    return dict(argv=[src, *SHORT], out=out, files=["/proc"], keys=["--out"])


def _theta_below_file(tmp, src):
    blocker = tmp / "blocker.txt"
    blocker.write_text("a file\n")
    return dict(argv=[src, *SHORT, "--save-theta", blocker / "theta.toml"], out=tmp / "out", files=[blocker],
                keys=["--save-theta"])


def _theta_is_folder(tmp, src):
    folder = tmp / "theta.toml"
    folder.mkdir()
    (folder / "keep.txt").write_text("keep\n")
    return dict(argv=[src, *SHORT, "--save-theta", folder], out=tmp / "out", files=[folder],
                keys=["--save-theta"])


def _theta_unwritable(tmp, src):
    return dict(argv=[src, *SHORT, "--save-theta", "/proc/rovctl-bad-input-test/theta.toml"], out=tmp / "out",
                files=["/proc"], keys=["--save-theta"])


_BIN = bytes(range(256)) * 8

CASES = {
    # scenario file
    "file_missing": _file_case(None),
    "file_is_folder": _file_case(folder=True, forbid=("not found",)),
    "file_binary": _file_case(_BIN),
    "file_invalid_toml": _file_case(b'[scenario\nname = "x"\n', keys=[("line",)]),
    "file_empty": _file_case(b"", keys=[("scenario.", "[scenario]")]),
    "unknown_key": _edit_case(_sub(r"^\[scenario\]$", '[scenario]\ncolour = "red"'), ["scenario.colour"]),
    "duration_string": _edit_case(_sub(r"^duration = .*$", 'duration = "long"'), ["scenario.duration"],
                                  extra=["--no-plots", "--quiet"]),
    "duration_nan": _edit_case(_sub(r"^duration = .*$", "duration = nan"), ["scenario.duration"],
                               extra=["--no-plots", "--quiet"]),
    "duration_inf": _edit_case(_sub(r"^duration = .*$", "duration = inf"), ["scenario.duration"],
                               extra=["--no-plots", "--quiet"]),
    "seed_negative": _edit_case(_sub(r"^seed = .*$", "seed = -1"), ["scenario.seed"]),
    "seed_float": _edit_case(_sub(r"^seed = .*$", "seed = 1.5"), ["scenario.seed"]),
    "eta_length": _edit_case(_sub(r"^eta = .*$", "eta = [10.0, 0.0, 10.0]"), ["initial.eta"]),
    # 1e-12 s: 5e10 RK4 substeps per controller step (today: builds that expression for ever, in C++)
    "plant_dt_tiny": _set_case(["rates.plant_dt=1e-12"], ["rates.plant_dt"], only=SURVEY, child=True),
    "seabed_spacing_tiny": _set_case(["seabed.spacing=1e-5"], ["seabed.spacing"], only=SURVEY),
    "start_below_seabed": _set_case(["initial.eta=[-6.0,0.0,45.0,0.0,0.0,0.0]"], ["initial.eta"], only=SURVEY),
    # a survey the run could not fly: the camera above its imaging height (survey.toml's 4 m; 0.4 m camera
    # depth), or a setpoint above the sea surface (the seabed under the default lines is 25.9–34 m deep)
    "altitude_above_imaging": _set_case(["survey.altitude=5.0"], ["survey.altitude", "4.6 m above the seabed"],
                                        only=SURVEY),
    "altitude_above_surface": _set_case(["survey.altitude=100", "survey.max_imaging_height=200"],
                                        ["survey.altitude", "above the sea surface"], only=SURVEY),
    "set_plant_model_int": _set_case(["plant.model=5"], ["plant.model"]),
    "set_controller_int": _set_case(["controller=1"], ["controller"]),
    "set_without_equals": _set_case(["scenario.duration"], ["scenario.duration"], files=["--set"]),
    "set_empty_key_part": _set_case(["a..b=1"], ["a..b"], files=["--set"]),
    "unknown_controller": _set_case([], ["lqr"], files=["--controller"], controller="lqr"),
    # vessel file
    "vessel_sonars_int": _vessel_case(_no_sonars_table, ["sonars"]),
    "vessel_W_inf": _vessel_case(_sub(r"^W = 405\.0.*$", "W = inf"), ["restoring.W"]),
    "vessel_missing_key": _vessel_case(_sub(r"^B = 400\.0.*\n", ""), ["restoring.B"]),
    "vessel_M_not_spd": _vessel_case(_sub(r"^  \[  0\.0,    0\.0,   0\.0,    0\.0,    0\.0, 129\.22\],$",
                                          "  [  0.0,    0.0,   0.0,    0.0,    0.0, -129.22],"), ["inertia.M"]),
    "vessel_extends_outside": _extends_case("../minerva.toml"),
    "vessel_extends_missing": _extends_case("nope.toml"),
    # output paths
    "out_is_file": _out_file,
    "out_below_file": _out_below_file,
    "out_unwritable": _out_unwritable,
    "save_theta_below_file": _theta_below_file,
    "save_theta_is_folder": _theta_is_folder,
    "save_theta_unwritable": _theta_unwritable,
}


def _prefill(out: Path):
    """An earlier run's folder: it must come through a refused run byte for byte."""
    (out / "plots").mkdir(parents=True)
    (out / "metrics.json").write_text('{"earlier": true}\n')
    (out / "timeseries.csv").write_text("t,x\n0.0,1.0\n")
    (out / "plots" / "xy.png").write_bytes(b"\x89PNG earlier")


def _check_case(case, tmp_path, capsys, command="run", prefill=False):
    c = CASES[case](tmp_path, SURVEY if command == "survey" else THESIS)
    out = Path(c["out"])
    argv = list(c["argv"])
    if prefill:
        _prefill(out)
    before = _snapshot(tmp_path, out)
    existed = out.exists()
    if command == "compare":
        argv = [argv[0], "--controllers", "mrac", *argv[1:]]
    runner = _run_child if c.get("child") else (lambda a: _run(a, capsys))
    code, stdout, err = runner([command, *argv, "--out", out])
    _check_error(code, stdout, err, c["files"], c["keys"], c.get("forbid", ()))
    assert _snapshot(tmp_path, out) == before, "the refused run changed files"
    assert out.exists() == existed


# --------------------------------------------------------------------------------------------
# rovctl run: every case


@pytest.mark.parametrize("case", list(CASES))
def test_run_bad_input(case, tmp_path, capsys):
    _check_case(case, tmp_path, capsys)


# an existing run folder (an earlier run's results) must survive a refused run unchanged
@pytest.mark.parametrize("case", ["file_invalid_toml", "unknown_key", "set_plant_model_int", "vessel_sonars_int",
                                  "vessel_W_inf", "start_below_seabed", "save_theta_below_file",
                                  "seabed_spacing_tiny"])
def test_run_bad_input_existing_out_untouched(case, tmp_path, capsys):
    _check_case(case, tmp_path, capsys, prefill=True)


# --------------------------------------------------------------------------------------------
# rovctl survey: the same contract (it shares run's arguments)

SURVEY_CASES = ["file_missing", "file_is_folder", "file_invalid_toml", "unknown_key", "start_below_seabed",
                "altitude_above_imaging", "altitude_above_surface",
                "seabed_spacing_tiny", "set_plant_model_int", "set_without_equals", "vessel_W_inf", "out_is_file",
                "out_below_file", "out_unwritable", "save_theta_below_file"]


@pytest.mark.parametrize("case", SURVEY_CASES)
def test_survey_bad_input(case, tmp_path, capsys):
    _check_case(case, tmp_path, capsys, command="survey")


def test_survey_default_scenario_start_below_seabed(tmp_path, capsys, monkeypatch):
    # `rovctl survey` without a scenario flies scenarios/survey.toml from the rovctl folder
    monkeypatch.chdir(ROOT)
    out = tmp_path / "out"
    code, stdout, err = _run(["survey", "--out", out, "--set", "initial.eta=[-6.0,0.0,45.0,0.0,0.0,0.0]", *SHORT],
                             capsys)
    _check_error(code, stdout, err, [("--set", "survey.toml")], ["initial.eta"])
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# rovctl compare

COMPARE_CASES = ["file_missing", "file_is_folder", "file_binary", "file_invalid_toml", "file_empty", "unknown_key",
                 "seed_float", "eta_length", "seabed_spacing_tiny", "start_below_seabed", "set_plant_model_int",
                 "set_controller_int", "set_without_equals", "set_empty_key_part", "vessel_sonars_int",
                 "vessel_W_inf", "vessel_M_not_spd", "vessel_extends_outside", "out_is_file", "out_below_file",
                 "out_unwritable"]


@pytest.mark.parametrize("case", COMPARE_CASES)
def test_compare_bad_input(case, tmp_path, capsys):
    _check_case(case, tmp_path, capsys, command="compare")


@pytest.mark.parametrize("case", ["unknown_key", "set_controller_int", "vessel_sonars_int"])
def test_compare_bad_input_existing_out_untouched(case, tmp_path, capsys):
    _check_case(case, tmp_path, capsys, command="compare", prefill=True)


@pytest.mark.parametrize("controllers, needle", [("mrac,lqr", "lqr"), (",", "--controllers")])
def test_compare_bad_controllers(tmp_path, capsys, controllers, needle):
    out = tmp_path / "out"
    code, stdout, err = _run(["compare", THESIS, "--controllers", controllers, "--out", out, *SHORT], capsys)
    _check_error(code, stdout, err, ["--controllers"], [needle])
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# valid input that looks odd: it must run


def test_bom_scenario_loads(tmp_path, capsys):
    plain = _scenario(tmp_path / "plain.toml")
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    out = tmp_path / "out"
    code, stdout, err = _run(["run", bom, "--out", out, *SHORT], capsys, timeout=900, refused=False)
    assert "Traceback" not in stdout + err
    assert code == 0, err
    assert (out / "metrics.json").is_file() and (out / "timeseries.csv").is_file()


def test_huge_duration_bounded_or_refused(tmp_path, capsys):
    # issue 10: the recorder was sized by duration (1e12 s: MemoryError). Either fix is allowed: a
    # one-line error naming scenario.duration, or a run whose memory follows the simulated time —
    # the small survey below ends by itself after ≈ 100 s of simulated time.
    out = tmp_path / "out"
    code, stdout, err = _run(["run", SURVEY, "--out", out, "--set", "scenario.duration=1e12",
                              "--set", "survey.size=[6.0,2.0]", "--no-plots", "--quiet"], capsys, timeout=900,
                             refused=False)
    assert "Traceback" not in stdout + err
    if code == 0:
        assert (out / "metrics.json").is_file()
    else:
        _check_error(code, stdout, err, [("--set", str(SURVEY))], ["scenario.duration"])
        assert not out.exists()


# a TOML literal string (single quotes): in a basic string "…\f…" is a form feed (TOML escape), not "\frac"
MATHTEXT = "scenario.name='bad $\\frac{$ x'"


# ``survey`` draws every figure ``run`` draws and the survey's own; ``compare`` adds the overlays
@pytest.mark.parametrize("command, src", [("survey", SURVEY), ("compare", THESIS)])
def test_mathtext_name_plots(tmp_path, capsys, command, src):
    out = tmp_path / "out"
    extra = ["--controllers", "mrac"] if command == "compare" else []
    if command == "survey":
        extra = ["--set", "survey.size=[6.0,2.0]"]  # a smaller map: the same titles, fewer pixels
    code, stdout, err = _run([command, src, *extra, "--out", out, "--set", MATHTEXT, "--set", "scenario.duration=2",
                              "--quiet"], capsys, timeout=900, refused=False)
    assert "Traceback" not in stdout + err
    assert code == 0, err
    pngs = list(out.rglob("*.png"))
    assert pngs, "no plots written"
    assert all(p.stat().st_size > 0 for p in pngs)


def test_compare_refuses_an_nmpc_set_up_that_does_not_fit_the_vessel_before_any_run(tmp_path, capsys, monkeypatch):
    """Minerva's five per-thruster NMPC weights on the eight-thruster BlueROV2: `rovctl compare
    --controllers mrac,nmpc` used to fly the MRAC (minutes) and then fail on the NMPC. The preflight of
    every controller's scenario now refuses it first: one line naming the set-up file and the weights,
    exit 2, no run started, nothing written."""
    from rovctl.studies import compare as compare_mod

    def no_run(*a, **k):
        raise AssertionError("a run started before the NMPC set-up was checked")

    monkeypatch.setattr(compare_mod, "run", no_run)
    out = tmp_path / "cmp"
    code, stdout, err = _run(["compare", ROOT / "scenarios" / "bluerov2_survey.toml", "--controllers", "mrac,nmpc",
                              "--set", "controller.nmpc.weights.effort=[1e-3,1e-3,1e-3,1e-3,1e-3]", "--out", out],
                             capsys)
    assert code == 2 and "Traceback" not in err, err
    line = err.strip()
    assert "\n" not in line and "8 entries" in line and "got 5" in line and "weights" in line, line
    assert not out.exists()
