"""The one configuration schema (rovctl.config): parsing, the resolved dump, the docs, and the
findings of issue 10 about configuration (each test here failed on the code before the schema).

References: a resolved ``scenario.toml`` is checked against the run it came from (the same
timeseries, byte for byte); errors against the file and dotted key that the test itself broke;
the docs against the schema's own rendering.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

from rovctl.cli import main
from rovctl.config import Schema, choice, integer, list_of, number, path, string, table, vector
from rovctl.errors import InputError
from rovctl.io import dump_toml, read_toml
from rovctl.vessel.params import load_vessel
from rovctl.mission.scenario import DOCS_BEGIN, DOCS_END, load_scenario, schema_markdown

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))

# --------------------------------------------------------------------------------------------
# the layer itself

_DEMO = Schema("demo", {
    "speed": number(1.0, "a speed", unit="m/s", gt=0.0, le=5.0),
    "n": integer(3, "a count", ge=1),
    "mode": choice(("a", "b"), "a", "a mode"),
    "gain": vector(3, [1.0, 2.0, 3.0], "gains", ge=0.0, broadcast=True),
    "file": path(None, "a file"),
    "sub": table(Schema("demo.sub", {"x": number(0.0, "x")}, doc="a sub-table")),
    "items": list_of(Schema("demo.items", {"name": string()}), [], "named items"),
}, doc="a demo table")


def test_parse_fills_defaults_and_dump_parses_back_to_the_same_values(tmp_path):
    f = tmp_path / "f.txt"
    f.write_text("x")
    v = _DEMO.parse({"speed": 2, "gain": 0.5, "file": "f.txt", "items": [{"name": "p"}]}, tmp_path / "s.toml")
    assert v["speed"] == 2.0 and v["n"] == 3 and v["mode"] == "a"
    assert np.array_equal(v["gain"], [0.5, 0.5, 0.5])  # a single number broadcast to 3 entries
    assert v["file"] == str(f.absolute()) and v["sub"] == {"x": 0.0}
    again = _DEMO.parse(_DEMO.dump(v), "/elsewhere/s.toml")  # absolute path: the folder no longer matters
    assert again.keys() == v.keys()
    for k in v:
        assert np.array_equal(again[k], v[k]) if isinstance(v[k], np.ndarray) else again[k] == v[k], k


@pytest.mark.parametrize("data, key, text", [
    ({"sped": 1.0}, "demo.sped", "allowed here: speed, n, mode, gain, file, sub, items"),
    ({"speed": 0.0}, "demo.speed", "must be positive"),
    ({"speed": 5.5}, "demo.speed", "at most 5"),
    ({"speed": math.inf}, "demo.speed", "finite"),
    ({"speed": "fast"}, "demo.speed", "must be a number"),
    ({"n": 1.5}, "demo.n", "integer"),
    ({"mode": "c"}, "demo.mode", "one of a, b"),
    ({"gain": [1.0, -1.0, 0.0]}, "demo.gain", "negative"),
    ({"gain": [1.0, 2.0]}, "demo.gain", "3 numbers"),
    ({"file": "missing.txt"}, "demo.file", "not found"),
    ({"sub": {"y": 1}}, "demo.sub.y", "unknown key"),
    ({"items": [{"name": 3}]}, "demo.items[0].name", "string"),
])
def test_errors_name_file_and_dotted_key(tmp_path, data, key, text):
    with pytest.raises(InputError) as e:
        _DEMO.parse(data, tmp_path / "s.toml")
    assert e.value.source == str(tmp_path / "s.toml") and e.value.key == key
    assert text in str(e.value) and "\n" not in str(e.value)


def test_docs_tables_match_the_schema():
    """docs/scenarios.md holds exactly what the schema renders (regenerate with
    ``.venv/bin/python -c 'from rovctl.mission.scenario import write_schema_docs; write_schema_docs()'``)."""
    text = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    generated = text.split(DOCS_BEGIN, 1)[1].split(DOCS_END, 1)[0]
    assert generated == "\n" + schema_markdown()


# --------------------------------------------------------------------------------------------
# finding 1: the resolved scenario.toml loads again and reproduces the run


def _timeseries_without_wall_clock(folder: Path) -> list[list[str]]:
    """timeseries.csv as rows of strings, with ``solve_time_s`` blanked: it is the wall-clock time
    of the controller's solve, measured, not simulated — the only column that two runs of the same
    input cannot share. Every simulated column is compared as text, i.e. byte for byte."""
    rows = list(csv.reader(io.StringIO((folder / "timeseries.csv").read_text())))
    drop = [i for i, h in enumerate(rows[0]) if h == "solve_time_s"]
    return [[("" if i in drop else c) for i, c in enumerate(r)] for r in rows]


def _run_and_rerun(tmp_path: Path, scenario, overrides, name: str):
    from rovctl.mission.scenario import merge
    from rovctl.mission.simulate import run as _run, write_run

    def run(sc):
        # the CasADi VM and the Python loop: no C compilation in a fresh test cache (the compiled
        # engines are checked against these in test_fastloop / test_simulate); the property under
        # test — same resolved input, same output — is the engine's own either way
        return _run(sc, native=False, engine="python")

    s = load_scenario(scenario, overrides=overrides)
    if s.controller_type == "nmpc":  # likewise the NMPC's generated C code
        s = load_scenario(scenario, overrides=merge(overrides, {"controller": {"nmpc": {"solver": {"compile": False}}}}))
    first = write_run(run(s), tmp_path / f"{name}_a", plots=False)
    resolved = first / "scenario.toml"
    text = resolved.read_text()
    assert "direction =" not in text  # [current] as the loader reads it (direction_deg)
    # moved away from the caller's folder: absolute paths, so it loads from anywhere
    moved = tmp_path / "elsewhere" / name / "scenario.toml"
    moved.parent.mkdir(parents=True)
    moved.write_text(text)
    s2 = load_scenario(moved)
    assert s2.input_files[1:] == s.input_files[len(s.scenario_files):]  # the same vessel, set-up, grid files
    second = write_run(run(s2), tmp_path / f"{name}_b", plots=False)
    assert _timeseries_without_wall_clock(first) == _timeseries_without_wall_clock(second)
    # and the resolved file of the re-run is the same file (a fixed point)
    assert (second / "scenario.toml").read_text().split("\n", 1)[1] == text.split("\n", 1)[1]


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_resolved_scenario_reloads_and_reproduces_the_run(tmp_path, scenario):
    # 4 s: long enough for every controller, allocation and sensor stream to act (≥ 200 controller
    # samples), short enough for nine scenarios in this file's time budget
    _run_and_rerun(tmp_path, scenario, {"scenario": {"duration": 4.0}}, scenario.stem)


def test_resolved_campaign_run_reloads_and_reproduces_the_run(tmp_path):
    from rovctl.studies.campaign import load_campaign, run_spec

    c = load_campaign(ROOT / "campaigns" / "robustness.toml")
    spec = run_spec(c, 1)  # the second run: nmpc on a sampled current, parameter error and drop-outs
    over = dict(spec.overrides)
    over["scenario"] = {**over.get("scenario", {}), "seed": spec.seed, "duration": 4.0}
    _run_and_rerun(tmp_path, c.scenario, over, "campaign_run")


# --------------------------------------------------------------------------------------------
# finding 2: unchecked types and values are one-line errors naming file and key


def _one_line_error(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def _vessel(tmp_path, mutate) -> Path:
    d = read_toml(ROOT / "models" / "minerva.toml")
    mutate(d)
    p = tmp_path / "v.toml"
    p.write_text(dump_toml(d))
    return p


@pytest.mark.parametrize("mutate, key", [
    (lambda d: d.update(sonars=5), "sonars"),
    (lambda d: d["restoring"].update(W=math.inf), "restoring.W"),
    (lambda d: d["thrusters"][0].update(h_forward=True), "thrusters[0].h_forward"),
], ids=["sonars=5", "W=inf", "h_forward=true"])
def test_bad_vessel_values_are_one_line_errors(tmp_path, capsys, mutate, key):
    p = _vessel(tmp_path, mutate)
    with pytest.raises(InputError) as e:
        load_vessel(p)
    assert e.value.source == str(p) and e.value.key == key
    scen = tmp_path / "s.toml"
    scen.write_text('[scenario]\nduration = 5.0\nmodel = "v.toml"\n[initial]\neta = [0, 0, 5, 0, 0, 0]\n')
    err = _one_line_error(capsys, ["run", str(scen), "--out", str(tmp_path / "out"), "--no-plots", "--quiet"])
    assert str(scen) in err and "scenario.model" in err and key in err
    assert not (tmp_path / "out").exists()


def test_set_plant_model_not_a_path(tmp_path, capsys):
    err = _one_line_error(capsys, ["run", str(ROOT / "scenarios" / "survey.toml"), "--out", str(tmp_path / "o"),
                                   "--set", "plant.model=5"])
    # the bad value was typed after --set, not written in survey.toml (tests/test_error_origin.py)
    assert "error: --set: plant.model: must be a file name" in err and "survey.toml" not in err


def test_compare_set_controller_not_a_table(tmp_path, capsys):
    err = _one_line_error(capsys, ["compare", str(ROOT / "scenarios" / "survey.toml"), "--controllers", "mrac",
                                   "--out", str(tmp_path / "X"), "--set", "controller=1"])
    assert "controller" in err
    with pytest.raises(InputError) as e:  # the loader itself, whatever the command line does first
        load_scenario(ROOT / "scenarios" / "survey.toml", overrides={"controller": 1})
    assert e.value.key == "controller" and "must be a table" in str(e.value)


# --------------------------------------------------------------------------------------------
# finding 3: numbers that size memory are bounded, with the key named


def test_huge_duration_is_an_error_naming_the_key():
    with pytest.raises(InputError) as e:
        load_scenario(ROOT / "scenarios" / "survey.toml", overrides={"scenario": {"duration": 1e12}})
    assert e.value.key == "scenario.duration" and "at most 1e+07" in str(e.value)


def test_seabed_grid_over_the_cell_limit_is_an_error_naming_spacing():
    from rovctl.world.seabed import MAX_CELLS

    with pytest.raises(InputError) as e:
        load_scenario(ROOT / "scenarios" / "survey.toml", overrides={"seabed": {"spacing": 1e-5}})
    assert e.value.key == "seabed.spacing" and f"{MAX_CELLS:.0e}" in str(e.value)
    # the shipped spacing is far inside the limit (a 1 m grid over a few hundred metres)
    load_scenario(ROOT / "scenarios" / "survey.toml")


# --------------------------------------------------------------------------------------------
# finding 4: vessel extends is confined to its folder; errors in the base name the extending file


def test_vessel_extends_outside_its_folder_is_refused(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text(f'[vessel]\nname = "x"\nextends = "{ROOT / "models" / "minerva.toml"}"\n')
    with pytest.raises(InputError) as e:
        load_vessel(p)
    assert e.value.source == str(p) and e.value.key == "vessel.extends" and "same folder" in str(e.value)


def test_error_in_a_vessel_base_names_the_extending_file(tmp_path):
    (tmp_path / "base.toml").write_text("[vessel\nname = broken\n")  # not TOML
    p = tmp_path / "v.toml"
    p.write_text('[vessel]\nname = "x"\nextends = "base.toml"\n')
    with pytest.raises(InputError) as e:
        load_vessel(p)
    assert e.value.source == str(p) and e.value.key == "vessel.extends"
    assert "base.toml" in str(e.value) and "not valid TOML" in str(e.value)


# --------------------------------------------------------------------------------------------
# finding 5: Scenario.input_files lists every file read


def test_input_files_lists_every_file_read(tmp_path):
    models, scen, mpc = tmp_path / "models", tmp_path / "scenarios", tmp_path / "mpc"
    for d in (models, scen, mpc):
        d.mkdir()
    (models / "minerva.toml").write_bytes((ROOT / "models" / "minerva.toml").read_bytes())
    (models / "auv.toml").write_text('[vessel]\nname = "auv"\nextends = "minerva.toml"\n'
                                     'without_thrusters = ["lateral"]\n')
    (mpc / "default.toml").write_bytes((ROOT / "mpc" / "default.toml").read_bytes())
    np.save(scen / "grid.npy", np.full((40, 40), 30.0))
    (scen / "theta.toml").write_text(dump_toml({"theta": {}}))
    (scen / "base.toml").write_text(
        '[scenario]\nduration = 5.0\nmodel = "../models/auv.toml"\n[initial]\neta = [0, 0, 25, 0, 0, 0]\n')
    survey = read_toml(ROOT / "scenarios" / "survey.toml")
    (scen / "s.toml").write_text('extends = "base.toml"\n' + dump_toml({
        "plant": {"model": "../models/minerva.toml"},
        "controller": {"type": "nmpc", "nmpc": {"config": "../mpc/default.toml"},
                       "mrac": {"K_p": 1.0, "K_d": 1.0, "lambda_0": 0.5, "theta_hat_init": "theta.toml"}},
        "guidance": survey["guidance"], "survey": survey["survey"],
        "seabed": {"type": "file", "path": "grid.npy", "spacing": 1.0}}))
    s = load_scenario(scen / "s.toml")
    expected = [scen / "s.toml", scen / "base.toml", models / "auv.toml", models / "minerva.toml",
                mpc / "default.toml", scen / "grid.npy", scen / "theta.toml"]
    assert s.input_files == tuple(str(p.resolve()) for p in expected)
    assert all(Path(f).is_absolute() for f in s.input_files)
    # the same scenario flown by another controller reads the same files ([controller.nmpc] is still given)
    assert s.with_controller("mrac").input_files == s.input_files


# --------------------------------------------------------------------------------------------
# campaigns check a dimension's values against the scenario key it sets (one declaration)


@pytest.mark.parametrize("dims, key, text", [
    ({"controller": {"each": ["mrac", "lqr"]}}, "dimensions.controller.each", "one of mrac, nmpc, pid"),
    ({"sonar_dropout_probability": 1.5}, "dimensions.sonar_dropout_probability", "[0, 1]"),
    ({"parameter_error": {"min": 0.0, "max": 0.99}}, "dimensions.parameter_error.max", "[0, 0.95]"),
])
def test_campaign_dimension_values_use_the_scenario_schema(tmp_path, dims, key, text):
    from rovctl.studies.campaign import parse_campaign
    from rovctl.mission.scenario import scenario_field

    data = {"campaign": {"scenario": str(ROOT / "scenarios" / "survey.toml"), "runs": 2, "seed": 1},
            "dimensions": dims}
    with pytest.raises(InputError) as e:
        parse_campaign(data, tmp_path / "c.toml")
    assert e.value.key == key and text in str(e.value)
    assert scenario_field(("plant", "parameter_error")).max == 0.95  # the bound quoted above is the scenario's
