"""Errors name where the offending key was written: the scenario file, the base file it ``extends``,
``--set`` on the command line or ``set=`` from Python.

Scenario tables are merged (base, then the extending file, then the overrides) and validated once; a
newcomer review found that every error named the file given on the command line, also for a key
typed after ``--set`` or written only in a base scenario. Each test here builds the files in
``tmp_path``, asserts the exact name in the one-line message (and exit code 2 on the command line),
and the valid cases assert that a key given in a base still loads (and a relative path in it still
resolves from the base's folder).
"""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import pytest

import rovctl
from rovctl.cli import main
from rovctl.errors import InputError
from rovctl.mission.scenario import dotted_overrides, load_scenario

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey.toml"


@pytest.fixture
def scen(tmp_path) -> Path:
    """``tmp_path/scenarios`` holding ``base.toml`` (the shipped survey, its model ``../models/minerva.toml``
    relative to itself) beside ``tmp_path/models/minerva.toml``."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "minerva.toml").write_bytes((ROOT / "models" / "minerva.toml").read_bytes())
    d = tmp_path / "scenarios"
    d.mkdir()
    text = SURVEY.read_text()
    assert 'model = "../models/minerva.toml"' in text and "\naltitude = " in text
    (d / "base.toml").write_text(text)
    return d


def _edit(p: Path, old: str, new: str) -> None:
    text = p.read_text()
    assert text.count(old) == 1, old
    p.write_text(text.replace(old, new))


def _child(d: Path, body: str = "", name: str = "child.toml", base: str = "base.toml") -> Path:
    p = d / name
    p.write_text(f'extends = "{base}"\n{body}')
    return p


def _cli_error(capsys, argv, tmp_path) -> str:
    """``rovctl run ARGV``: exit code 2 and one stderr line (returned), no traceback, nothing written."""
    out = tmp_path / "out"
    rc = main(["run", *map(str, argv), "--out", str(out), "--no-plots", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "Traceback" not in err and len(err.splitlines()) == 1, (rc, err)
    assert not out.exists()
    return err


# --------------------------------------------------------------------------------------------
# --set and set=


def test_set_unknown_key_names_set_not_the_file(tmp_path, capsys):
    err = _cli_error(capsys, [SURVEY, "--set", "current.sped=0.3"], tmp_path)
    assert "error: --set: current.sped: unknown key" in err
    assert "survey.toml" not in err


def test_set_bad_value_of_a_key_in_the_file_names_set(tmp_path, capsys):
    # the file's own current.speed replaced by a bad value typed after --set
    err = _cli_error(capsys, [SURVEY, "--set", "current.speed=-1.0"], tmp_path)
    assert "error: --set: current.speed: " in err and "survey.toml" not in err


def test_set_beside_a_bad_key_of_the_file_still_names_the_file(scen, tmp_path, capsys):
    # --set touches the [current] table, but the misspelt key next to it is the file's
    _edit(scen / "base.toml", "direction_deg = 90.0", "direction_dg = 90.0")
    err = _cli_error(capsys, [scen / "base.toml", "--set", "current.speed=0.1"], tmp_path)
    assert f"error: {scen / 'base.toml'}: current.direction_dg: unknown key" in err


def test_set_unknown_top_level_table_names_set(tmp_path, capsys):
    err = _cli_error(capsys, [SURVEY, "--set", "curent.speed=0.3"], tmp_path)
    assert "error: --set: curent: unknown key" in err


def test_api_set_names_set_for_a_file_and_for_a_loaded_scenario():
    for scenario in (SURVEY, load_scenario(SURVEY)):
        with pytest.raises(InputError) as e:
            rovctl.run(scenario, set={"current.sped": 0.3, "scenario.duration": 1.0})
        assert e.value.source == "set" and e.value.key == "current.sped"
        assert str(e.value).startswith("set: current.sped: unknown key")


def test_plain_overrides_mapping_still_names_the_loaded_file():
    # a plain mapping (a campaign's run, compare's controller) is applied to the file loaded: unchanged
    with pytest.raises(InputError) as e:
        load_scenario(SURVEY, overrides={"current": {"sped": 0.3}})
    assert e.value.source == str(SURVEY) and e.value.key == "current.sped"


# --------------------------------------------------------------------------------------------
# extends


def test_unknown_key_in_the_base_names_the_base(scen, tmp_path, capsys):
    _edit(scen / "base.toml", "\naltitude = ", "\naltitud = 2.0\naltitude = ")
    child = _child(scen, '[scenario]\nname = "child"\n')
    err = _cli_error(capsys, [child], tmp_path)
    assert f"error: {scen / 'base.toml'}: survey.altitud: unknown key" in err
    assert f"{child}:" not in err


def test_base_named_as_typed_relative_to_the_extending_file(scen, tmp_path, capsys, monkeypatch):
    # the brief's case: `rovctl run ext6.toml` in the scenarios folder names "survey_copy2.toml"
    (scen / "survey_copy2.toml").write_text((scen / "base.toml").read_text())
    _edit(scen / "survey_copy2.toml", "\naltitude = ", "\naltitud = 2.0\naltitude = ")
    _child(scen, name="ext6.toml", base="survey_copy2.toml")
    monkeypatch.chdir(scen)
    err = _cli_error(capsys, ["ext6.toml"], tmp_path)
    assert "error: survey_copy2.toml: survey.altitud: unknown key" in err
    # from another folder the base is named by the same folder as the extending file
    monkeypatch.chdir(tmp_path)
    err = _cli_error(capsys, [Path("scenarios") / "ext6.toml"], tmp_path)
    assert f"error: {Path('scenarios') / 'survey_copy2.toml'}: survey.altitud: unknown key" in err


def test_missing_relative_path_in_the_base_names_the_base_and_resolves_from_it(scen, tmp_path, capsys):
    _edit(scen / "base.toml", 'model = "../models/minerva.toml"', 'model = "../models/nope.toml"')
    child = _child(scen, '[scenario]\nname = "child"\n')
    err = _cli_error(capsys, [child], tmp_path)
    assert f"error: {scen / 'base.toml'}: scenario.model: file '../models/nope.toml' not found" in err
    assert str(scen / ".." / "models" / "nope.toml") in err  # looked for beside the base's folder


def test_middle_of_a_chain_is_named(scen, tmp_path, capsys):
    _child(scen, "[current]\nspeeed = 0.1\n", name="mid.toml")
    top = _child(scen, '[scenario]\nname = "top"\n', name="top.toml", base="mid.toml")
    err = _cli_error(capsys, [top], tmp_path)
    assert f"error: {scen / 'mid.toml'}: current.speeed: unknown key" in err


def test_a_bad_value_replacing_the_bases_names_the_file_that_replaced_it(scen, tmp_path, capsys):
    child = _child(scen, "[survey]\naltitude = -2.0\n")
    err = _cli_error(capsys, [child], tmp_path)
    assert f"error: {child}: survey.altitude: " in err
    # and replaced again after --set: --set is named
    err = _cli_error(capsys, [child, "--set", "survey.altitude=-3.0"], tmp_path)
    assert "error: --set: survey.altitude: " in err and str(scen) not in err


def test_unknown_table_in_the_base_names_the_base(scen, tmp_path, capsys):
    (scen / "base.toml").write_text((scen / "base.toml").read_text() + "\n[curent]\nspeed = 0.1\n")
    child = _child(scen, '[scenario]\nname = "child"\n')
    err = _cli_error(capsys, [child], tmp_path)
    assert f"error: {scen / 'base.toml'}: curent: unknown key" in err


def test_a_key_of_the_base_checked_against_an_override_names_the_base(scen):
    # --set rates.plant_dt makes the base's rates.controller_dt (0.05 s) no whole multiple: the key
    # named is controller_dt, written in base.toml; also when set= is applied to a loaded scenario
    child = _child(scen, '[scenario]\nname = "child"\n')
    loaded = load_scenario(child)
    for scenario in (child, loaded):
        with pytest.raises(InputError) as e:
            rovctl.run(scenario, set={"rates.plant_dt": 0.03, "scenario.duration": 1.0})
        assert e.value.source == str(scen / "base.toml") and e.value.key == "rates.controller_dt"
        assert "whole multiple of plant_dt = 0.03 s" in str(e.value)


def test_errors_of_the_extending_file_itself_are_unchanged(scen, tmp_path, capsys):
    child = _child(scen, "[survey]\naltitudee = 2.0\n")
    err = _cli_error(capsys, [child], tmp_path)
    assert f"error: {child}: survey.altitudee: unknown key" in err
    missing = _child(scen, name="m.toml", base="nope.toml")
    err = _cli_error(capsys, [missing], tmp_path)
    assert f"error: {missing}: extends: base scenario 'nope.toml' not found" in err


# --------------------------------------------------------------------------------------------
# what is valid still loads


def test_keys_valid_in_the_base_load_and_its_paths_resolve_from_its_folder(scen):
    child = _child(scen, '[scenario]\nname = "child"\nseed = 7\n[current]\nspeed = 0.1\n')
    s = load_scenario(child)
    base = load_scenario(scen / "base.toml")
    assert s.name == "child" and s.seed == 7 and s.current.speed == 0.1
    assert s.survey.to_dict() == base.survey.to_dict()  # the base's [survey], untouched by the child
    assert s.current.direction_deg == base.current.direction_deg  # [current] merged key by key
    assert Path(s.model_path).resolve() == (scen.parent / "models" / "minerva.toml").resolve()
    assert s.scenario_files == (str(child.resolve()), str((scen / "base.toml").resolve()))
    # overrides on the loaded scenario keep working, and the merged tables survive a copy and a pickle
    s2 = load_scenario(s.source, overrides=dotted_overrides({"current.speed": 0.15}, key="set"), _raw=s.raw,
                       _files=s.scenario_files)
    assert s2.current.speed == 0.15 and s2.survey.to_dict() == base.survey.to_dict()
    for raw in (copy.deepcopy(s.raw), pickle.loads(pickle.dumps(s.raw))):
        assert raw == s.raw and raw.origins == s.raw.origins
        assert raw.origins["survey.altitude"] == str(scen / "base.toml")
        assert raw.origins["scenario.seed"] == str(child)
