"""Bad input to the data and tool commands (issue 10): replay, identify, codegen, allocate,
allocation-study, thrusters.

Every bad input must end with exit code 2 and exactly one stderr line that names the file (or the
option) and the key or row, with no traceback, before any work starts and with the output folder
exactly as it was (its listing and every file's bytes are compared before and after). Beside the
suite, one test per finding of the issue: each failed on the code before this change.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from rovctl import load_model, load_vessel
from rovctl.control.allocation import make_allocator
from rovctl.cli import main
from rovctl.vessel.integrators import rk4_step_variable, simulate
from rovctl.io import write_csv
from rovctl.vessel.params import STATE_NAMES, TAU_NAMES
from rovctl.vessel.thrusters import force_bounds, thrust_configuration

ROOT = Path(__file__).resolve().parents[1]
MINERVA = ROOT / "models" / "minerva.toml"
NO_LATERAL = ROOT / "models" / "minerva_no_lateral.toml"
COLUMNS = ["t", *TAU_NAMES, *STATE_NAMES]
DT = 0.1


def _snapshot(folder: Path) -> dict:
    """Every path below ``folder`` with its bytes (None for a folder)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes()) for p in sorted(folder.rglob("*"))}


def _hover_log(n: int = 400) -> np.ndarray:
    """A log (COLUMNS) of the vehicle at rest at 10 m depth with zero input: enough rows for
    identify's smoothing window, cheap to write; the bad-input cases break one thing in it."""
    t = np.arange(n) * DT
    X = np.zeros((n, 12))
    X[:, 2] = 10.0
    X[:, 0] = 0.01 * np.sin(0.3 * t)  # some motion so that nothing is exactly constant
    return np.column_stack([t, np.zeros((n, 6)), X])


@pytest.fixture()
def env(tmp_path):
    """A folder with a valid log, a results folder holding one earlier result, and the helpers."""
    log = tmp_path / "log.csv"
    write_csv(log, COLUMNS, _hover_log())
    out = tmp_path / "results"
    out.mkdir()
    (out / "earlier.txt").write_text("an earlier result that must survive\n")
    return tmp_path, log, out


def _log_with(tmp_path: Path, name: str, change) -> Path:
    data = _hover_log()
    cols = list(COLUMNS)
    text = change(cols, data)
    path = tmp_path / name
    if isinstance(text, (bytes, str)):
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
    else:
        write_csv(path, cols, data, fmt="%.17g")  # all digits: t ≈ 10⁹ s must stay increasing
    return path


def _set(col, row, value):
    def change(cols, data):
        data[row, cols.index(col)] = value
    return change


def _drop(col):
    def change(cols, data):
        j = cols.index(col)
        cols.pop(j)
        data_new = np.delete(data, j, axis=1)
        return ",".join(cols) + "\n" + "\n".join(",".join(f"{v:.10g}" for v in r) for r in data_new) + "\n"
    return change


def _ragged(cols, data):
    lines = [",".join(cols)] + [",".join(f"{v:.10g}" for v in r) for r in data]
    lines[7] += ",1.0"  # file row 8 has an extra field
    return "\n".join(lines) + "\n"


def _word(cols, data):
    lines = [",".join(cols)] + [",".join(f"{v:.10g}" for v in r) for r in data]
    parts = lines[5].split(",")
    parts[1] = "fast"
    lines[5] = ",".join(parts)  # file row 6, column tau_X
    return "\n".join(lines) + "\n"


def _binary(cols, data):
    return bytes(range(256)) * 8


def _gap(cols, data):
    data[200:, 0] += 1e9  # a 10⁹ s gap before file row 202


def _not_increasing(cols, data):
    data[50, 0] = data[49, 0]  # file row 52 repeats row 51's time


# (case id, argv builder (tmp, log, out) -> argv, substrings the one stderr line must hold)
def _replay(log_name=None, extra=()):
    def argv(tmp, log, out):
        return ["replay", str(log if log_name is None else tmp / log_name), "--model", str(MINERVA), "--out", str(out),
                *extra]
    return argv


def _identify(log_name=None, extra=(), model=MINERVA):
    def argv(tmp, log, out):
        return ["identify", str(log if log_name is None else tmp / log_name), "--model", str(model), "--out",
                str(out), *extra]
    return argv


LOG_CHANGES = {
    "nan.csv": _set("tau_Y", 11, np.nan),
    "inf.csv": _set("z", 30, np.inf),
    "huge.csv": _set("x", 150, 1e300),
    "gap.csv": _gap,
    "noninc.csv": _not_increasing,
    "no_t.csv": _drop("t"),
    "no_tau.csv": _drop("tau_N"),
    "no_x.csv": _drop("x"),
    "ragged.csv": _ragged,
    "word.csv": _word,
    "binary.csv": _binary,
    "empty.csv": lambda cols, data: "",
    "header_only.csv": lambda cols, data: ",".join(cols) + "\n",
    "numbers_header.csv": lambda cols, data: "\n".join(",".join(f"{v:g}" for v in r) for r in data[:20]) + "\n",
}

CASES = [
    # ---- replay --------------------------------------------------------------------------------
    ("replay-nan", _replay("nan.csv"), ["nan.csv", "row 13", "tau_Y"]),
    ("replay-inf", _replay("inf.csv"), ["inf.csv", "row 32", "'z'"]),
    ("replay-gap-1e9", _replay("gap.csv"), ["gap.csv", "row 202", "gap"]),
    ("replay-not-increasing", _replay("noninc.csv"), ["noninc.csv", "row 52", "increasing"]),
    ("replay-missing-t", _replay("no_t.csv"), ["no_t.csv", "column 't'"]),
    ("replay-missing-tau", _replay("no_tau.csv"), ["no_tau.csv", "column 'tau_N'"]),
    ("replay-ragged", _replay("ragged.csv"), ["ragged.csv", "row 8", "fields"]),
    ("replay-word", _replay("word.csv"), ["word.csv", "row 6", "'tau_X'", "'fast'"]),
    ("replay-binary", _replay("binary.csv"), ["binary.csv", "not a text CSV"]),
    ("replay-empty", _replay("empty.csv"), ["empty.csv", "empty"]),
    ("replay-header-only", _replay("header_only.csv"), ["header_only.csv", "no data rows"]),
    ("replay-numbers-header", _replay("numbers_header.csv"), ["numbers_header.csv", "row 1", "header"]),
    ("replay-log-is-folder", _replay("results"), ["results", "is a folder"]),
    ("replay-log-missing", _replay("nope.csv"), ["nope.csv", "not found"]),
    ("replay-max-step-zero", _replay(extra=["--max-step", "0"]), ["--max-step", "positive"]),
    ("replay-max-step-nan", _replay(extra=["--max-step", "nan"]), ["--max-step", "positive"]),
    ("replay-max-step-word", _replay(extra=["--max-step", "soon"]), ["--max-step", "'soon'"]),
    ("replay-max-step-tiny", _replay(extra=["--max-step", "1e-300"]), ["log.csv", "row", "--max-step"]),
    ("replay-x0-short", _replay(extra=["--x0", "1,2,3"]), ["--x0", "12"]),
    ("replay-x0-nan", _replay(extra=["--x0", "0,0,0,0,0,0,0,0,0,0,0,nan"]), ["--x0", "finite"]),
    ("replay-model-binary", lambda tmp, log, out: ["replay", str(log), "--model", str(tmp / "binary.csv"),
                                                   "--out", str(out)], ["binary.csv", "not a text file"]),
    ("replay-model-folder", lambda tmp, log, out: ["replay", str(log), "--model", str(out), "--out", str(out)],
     ["results", "is a folder"]),
    # ---- identify ------------------------------------------------------------------------------
    ("identify-nan", _identify("nan.csv"), ["nan.csv", "row 13", "tau_Y"]),
    ("identify-huge", _identify("huge.csv"), ["huge.csv", "row"]),
    ("identify-gap-1e9", _identify("gap.csv"), ["gap.csv", "row 202", "gap"]),
    ("identify-missing-x", _identify("no_x.csv"), ["no_x.csv", "column 'x'"]),
    ("identify-binary", _identify("binary.csv"), ["binary.csv", "not a text CSV"]),
    ("identify-word", _identify("word.csv"), ["word.csv", "row 6"]),
    ("identify-log-is-folder", _identify("results"), ["results", "is a folder"]),
    ("identify-holdout-nan", _identify(extra=["--holdout", "nan"]), ["--holdout"]),
    ("identify-holdout-big", _identify(extra=["--holdout", "0.9"]), ["--holdout"]),
    ("identify-window-inf", _identify(extra=["--window", "inf"]), ["--window"]),
    ("identify-window-huge", _identify(extra=["--window", "1e300"]), ["log.csv", "--window"]),
    ("identify-polyorder", _identify(extra=["--polyorder", "40"]), ["--polyorder"]),
    ("identify-regularisation", _identify(extra=["--regularisation", "-1"]), ["--regularisation"]),
    ("identify-threshold-nan", _identify(extra=["--excitation-threshold", "nan"]), ["--excitation-threshold"]),
    # ---- codegen ------------------------------------------------------------------------------
    ("codegen-name-not-c", lambda tmp, log, out: ["codegen", "--model", str(MINERVA), "--out", str(out),
                                                  "--name", "my model"], ["--name", "'my model'"]),
    ("codegen-name-long", lambda tmp, log, out: ["codegen", "--model", str(MINERVA), "--out", str(out),
                                                 "--name", "a" * 5000], ["--name", "C identifier"]),
    ("codegen-model-missing", lambda tmp, log, out: ["codegen", "--model", str(tmp / "none.toml"), "--out",
                                                     str(out)], ["none.toml", "not found"]),
    # ---- allocate -----------------------------------------------------------------------------
    ("allocate-tau-short", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau=1,2,3"],
     ["--tau", "6"]),
    ("allocate-tau-nan", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau=nan,0,0,0,0,0"],
     ["--tau", "finite"]),
    ("allocate-tau-word", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau=a,0,0,0,0,0"],
     ["--tau", "numbers"]),
    ("allocate-csv-nan", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau-csv",
                                                str(tmp / "nan.csv"), "--out", str(out / "a.csv")],
     ["nan.csv", "row 13", "tau_Y"]),
    ("allocate-csv-missing-column", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau-csv",
                                                           str(tmp / "no_tau.csv")], ["no_tau.csv", "tau_N"]),
    ("allocate-csv-binary", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau-csv",
                                                   str(tmp / "binary.csv")], ["binary.csv", "not a text CSV"]),
    ("allocate-csv-folder", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau-csv", str(out)],
     ["results", "is a folder"]),
    ("allocate-out-is-folder", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau-csv", str(log),
                                                      "--out", str(out)], ["results", "--out", "folder"]),
    ("allocate-out-below-file", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau-csv", str(log),
                                                       "--out", str(out / "earlier.txt" / "a.csv")],
     ["earlier.txt", "--out", "file"]),
    ("allocate-method", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau=1,0,0,0,0,0",
                                               "--method", "magic"], ["--method", "magic"]),
    ("allocate-failed", lambda tmp, log, out: ["allocate", "--model", str(MINERVA), "--tau=1,0,0,0,0,0",
                                               "--failed", "bow"], ["--failed", "bow"]),
    # ---- allocation-study ---------------------------------------------------------------------
    ("study-samples-huge", lambda tmp, log, out: ["allocation-study", "--model", str(MINERVA), "--out", str(out),
                                                  "--samples", "1000000000"], ["--samples"]),
    ("study-samples-small", lambda tmp, log, out: ["allocation-study", "--model", str(MINERVA), "--out", str(out),
                                                   "--samples", "2"], ["--samples"]),
    ("study-seed-negative", lambda tmp, log, out: ["allocation-study", "--model", str(MINERVA), "--out", str(out),
                                                   "--seed", "-1"], ["--seed"]),
    ("study-grid-huge", lambda tmp, log, out: ["allocation-study", "--model", str(MINERVA), "--out", str(out),
                                               "--grid", "100000"], ["--grid"]),
    # ---- thrusters ----------------------------------------------------------------------------
    ("thrusters-cable-1e308", lambda tmp, log, out: ["thrusters", "--model", str(MINERVA),
                                                     "--cable-force=1e308,0,0"], ["--cable-force"]),
    ("thrusters-cable-nan", lambda tmp, log, out: ["thrusters", "--model", str(MINERVA),
                                                   "--cable-force=nan,0,0"], ["--cable-force", "finite"]),
    ("thrusters-cable-two", lambda tmp, log, out: ["thrusters", "--model", str(MINERVA), "--cable-force=1,2"],
     ["--cable-force", "3"]),
    ("thrusters-attachment-far", lambda tmp, log, out: ["thrusters", "--model", str(MINERVA),
                                                        "--attachment=1e9,0,0"], ["--attachment"]),
]

# every command that writes a folder, with each kind of bad --out
OUT_COMMANDS = {
    "replay": lambda log, o: ["replay", str(log), "--model", str(MINERVA), "--out", o],
    "identify": lambda log, o: ["identify", str(log), "--model", str(MINERVA), "--out", o],
    "codegen": lambda log, o: ["codegen", "--model", str(MINERVA), "--out", o],
    "allocation-study": lambda log, o: ["allocation-study", "--model", str(MINERVA), "--out", o, "--samples", "3"],
    "excite": lambda log, o: ["excite", "--model", str(MINERVA), "--out", o],
}
#: the function of each command that does the work: it must not be reached with a bad --out
WORK = {
    "replay": ("rovctl.commands.replay", "replay_log"),
    "identify": ("rovctl.commands.identify", "identify"),
    "codegen": ("rovctl.commands.codegen", "write_model_code"),
    "allocation-study": ("rovctl.commands.allocation_study", "run_study"),
    "excite": ("rovctl.studies.excitation_design", "design_report"),
}


def _assert_one_line_error(code, err, must_contain):
    assert code == 2, err
    assert "Traceback" not in err, err
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    for s in must_contain:
        assert s in lines[0], (s, lines[0])


@pytest.mark.parametrize("case, argv, must_contain", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line_and_leaves_the_output_alone(env, capsys, case, argv, must_contain):
    tmp, log, out = env
    for name, change in LOG_CHANGES.items():
        _log_with(tmp, name, change)
    before = _snapshot(out)
    code = main(argv(tmp, log, out))
    err = capsys.readouterr().err
    _assert_one_line_error(code, err, must_contain)
    assert _snapshot(out) == before


@pytest.mark.parametrize("command", sorted(OUT_COMMANDS))
@pytest.mark.parametrize("kind", ["existing-file", "below-a-file", "unwritable"])
def test_bad_out_is_refused_before_any_work(env, capsys, monkeypatch, command, kind):
    tmp, log, out = env
    import importlib

    module, fn = WORK[command]

    def no_work(*a, **k):
        raise AssertionError("the work started before --out was checked")

    monkeypatch.setattr(importlib.import_module(module), fn, no_work)
    target = {"existing-file": out / "earlier.txt",
              "below-a-file": out / "earlier.txt" / "run",
              # /proc takes no new files, even for root (for whom every os.access check passes)
              "unwritable": Path("/proc/rovctl-test-out")}[kind]
    before = _snapshot(out)
    code = main(OUT_COMMANDS[command](log, str(target)))
    err = capsys.readouterr().err
    _assert_one_line_error(code, err, [str(target), "--out"])
    assert _snapshot(out) == before


# ---- one test per finding --------------------------------------------------------------------


def _moving_log(model, duration: float, seed: int = 3):
    """(columns, data) of a closed-loop log with multi-sine forces (tests/test_identify.py's)."""
    from test_identify import _closed_loop_log  # the same log generator as the identification tests

    t, tau, X = _closed_loop_log(model, duration, seed=seed)
    noise = np.random.default_rng(seed).normal(size=X.shape) * 1e-3
    return COLUMNS, np.column_stack([t, tau, X + noise])


def test_identify_accepts_a_vessel_file_that_extends(tmp_path, capsys):
    """`rovctl identify LOG --model models/minerva_no_lateral.toml` said "vessel.extends: unknown key"
    (blaming the output file); the identified model.toml must load and keep the 4-thruster layout."""
    nominal = load_model(NO_LATERAL)
    cols, data = _moving_log(nominal, 150.0)
    log = tmp_path / "log.csv"
    write_csv(log, cols, data, fmt="%.17g")
    code = main(["identify", str(log), "--model", str(NO_LATERAL), "--out", str(tmp_path / "id")])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    back = load_vessel(tmp_path / "id" / "model.toml")
    # the reference is the vessel file itself, loaded through its extends chain
    assert back.thruster_names == load_vessel(NO_LATERAL).thruster_names
    assert "lateral" not in back.thruster_names and len(back.thruster_names) == 4


def test_identify_in_chunks_equals_one_block():
    """The normal equations accumulated in chunks (R of stacked blocks, Φ rebuilt per chunk) give
    the estimate of one block: the same least-squares problem, so equal to rounding. 1e-9 relative:
    the blocked QR reorders the sums (≈ 1e-15) and the ridge's conditioning (≈ 1e4 on this log)
    amplifies that; measured ≈ 1e-12."""
    from rovctl.studies.identify import identify

    nominal = load_model(MINERVA)
    cols, data = _moving_log(nominal, 120.0, seed=5)
    one = identify(cols, data, nominal, chunk_rows=10**6)
    many = identify(cols, data, nominal, chunk_rows=37)
    np.testing.assert_array_equal(one.excited, many.excited)
    np.testing.assert_allclose(many.theta, one.theta, rtol=1e-9, atol=0)
    ok = np.isfinite(one.std_error)
    np.testing.assert_allclose(many.std_error[ok], one.std_error[ok], rtol=1e-9)
    np.testing.assert_allclose(many.X_holdout, one.X_holdout, rtol=1e-8, atol=1e-10)


def test_replay_integrates_a_long_gap_in_blocks_like_one_repeat():
    """A gap of 2 500 substeps crosses two blocks: the states at the log times equal the old
    one-array integration (np.repeat of the held input; a second implementation) to rounding."""
    from rovctl.studies.replay import _substeps, simulate_zoh

    model = load_model(MINERVA)
    t = np.array([0.0, 0.05, 0.1, 25.1, 25.2, 25.3])  # the 25 s gap is 2 500 substeps of 0.01 s
    tau = np.array([[10.0, 0, 5, 0, 0, 1]] * 6) * np.arange(1, 7)[:, None] / 6
    x0 = np.zeros(12)
    x0[2] = 10.0
    step = rk4_step_variable(model.dynamics)
    X, n_sub = simulate_zoh(step, x0, t, tau, 0.01)
    n, h = _substeps(t, 0.01)
    traj = simulate(step, x0, [np.repeat(tau[:-1], n, axis=0), np.repeat(h, n)[:, None]])
    ref = traj[np.concatenate([[0], np.cumsum(n)])]
    assert n_sub.sum() == 2 * 5 + 2500 + 2 * 10
    np.testing.assert_allclose(X, ref, rtol=1e-12, atol=1e-12)  # the same floating-point operations


def test_bom_prefixed_csv_reads_like_the_plain_one(tmp_path, capsys):
    """A spreadsheet's UTF-8 byte-order mark used to make the first column "\\ufefft": "missing column 't'"."""
    plain = tmp_path / "plain.csv"
    write_csv(plain, COLUMNS, _hover_log(50))
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    for log, out in ((plain, "a"), (bom, "b")):
        assert main(["replay", str(log), "--model", str(MINERVA), "--out", str(tmp_path / out)]) == 0
    capsys.readouterr()
    assert (tmp_path / "a" / "replay.csv").read_bytes() == (tmp_path / "b" / "replay.csv").read_bytes()


def test_a_folder_given_as_a_log_is_called_a_folder(tmp_path, capsys):
    (tmp_path / "log.csv").mkdir()
    code = main(["replay", str(tmp_path / "log.csv"), "--model", str(MINERVA), "--out", str(tmp_path / "o")])
    _assert_one_line_error(code, capsys.readouterr().err, ["log.csv", "is a folder"])


def _attainable_extreme(T, lo, hi, d, sign):
    """max (sign = +1) or min (−1) of τ_d = (T u)_d over the force box: scipy's linprog, a method
    independent of the allocators."""
    res = linprog(-sign * T[d], bounds=list(zip(lo, hi)), method="highs")
    assert res.status == 0
    return sign * -res.fun


@pytest.mark.parametrize("method", ["qp", "pinv"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("dof", range(6))
def test_a_demand_far_beyond_reach_saturates_in_its_direction(method, sign, dof):
    """`allocate --tau=1e16,0,0,0,0,0` returned a reversed surge force, "solved", no flag. Far beyond
    reach the allocation must saturate in the demanded direction and say so: the achieved τ_d has
    the demanded sign, never exceeds the attainable extreme (linprog), and the QP — which
    minimises the unallocated part — reaches that extreme within 0.5 % (OSQP's tolerance on a
    problem scaled to 10³ × reach, measured ≤ 0.1 %). The clipped pseudo-inverse stops short of
    it where clipping bends its direction (roll: 87 of 150 N·m), by design."""
    params = load_vessel(MINERVA)
    T = thrust_configuration(params)
    lo, hi = force_bounds(params)
    extreme = _attainable_extreme(T, lo, hi, dof, sign)
    alloc = make_allocator(params, method)
    for magnitude in (1e9, 1e16, 1e300):
        tau = np.zeros(6)
        tau[dof] = sign * magnitude
        r = alloc.allocate(tau)
        assert np.sign(r.tau_achieved[dof]) == sign, (magnitude, r.tau_achieved)
        assert abs(r.tau_achieved[dof]) <= abs(extreme) * (1 + 1e-9)  # the box's extreme: a hard bound
        if method == "qp":
            assert abs(r.tau_achieved[dof] - extreme) <= 5e-3 * abs(extreme), (magnitude, r.tau_achieved[dof], extreme)
        assert r.beyond_reach and not r.fallback
        assert np.sign(r.tau_unallocated[dof]) == sign
        assert np.all((r.u >= lo - 1e-9) & (r.u <= hi + 1e-9))


def test_allocate_cli_flags_a_demand_beyond_reach(capsys):
    import json

    assert main(["allocate", "--model", str(MINERVA), "--tau=1e16,0,0,0,0,0", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["tau_achieved"][0] > 0 and doc["beyond_reach"] is True and doc["fallback"] is False


def test_mathtext_in_user_names_is_drawn_literally(tmp_path, capsys):
    """A log file or vessel named like ``bad $\\frac{$ x`` crashed the figure after all the work."""
    name = r"bad $\frac{$ x"
    log = tmp_path / f"{name}.csv"
    write_csv(log, COLUMNS, _hover_log(40))
    base = tmp_path / "minerva.toml"
    base.write_bytes(MINERVA.read_bytes())
    vessel = tmp_path / "odd.toml"
    vessel.write_text(f"[vessel]\nextends = \"minerva.toml\"\nname = '{name}'\n")  # a TOML literal string
    assert load_vessel(vessel).name == name
    assert main(["replay", str(log), "--model", str(vessel), "--out", str(tmp_path / "r")]) == 0
    assert main(["allocation-study", "--model", str(vessel), "--out", str(tmp_path / "s"), "--samples", "3",
                 "--grid", "3"]) == 0
    capsys.readouterr()
    for png in (tmp_path / "r" / "replay.png", tmp_path / "s" / "attainable_slices.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_codegen_compile_without_a_compiler_is_one_line_before_any_file(env, capsys, monkeypatch):
    tmp, log, out = env
    monkeypatch.setenv("CC", "no-such-compiler")
    before = _snapshot(out)
    code = main(["codegen", "--model", str(MINERVA), "--out", str(out), "--compile"])
    _assert_one_line_error(code, capsys.readouterr().err, ["--compile", "no-such-compiler"])
    assert _snapshot(out) == before
