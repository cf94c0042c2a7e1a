"""The two engines of the closed loop agree on every shipped scenario they both run, over the whole mission.

The Python engine (rovctl.mission.simulate) steps the runtime objects one by one, each calling its law's
Function; the compiled engine (rovctl.mission.compiled) composes the same Functions into one period step
and mapaccums it in generated C. The same operations on IEEE doubles in the same order differ only where
the C compiler contracts or reorders arithmetic, so the states agree to rounding: 1e-9 relative to each
column's scale over the full duration (not a prefix), which is the issue's bar. A law written twice would
drift far beyond that within seconds of a switching event (a waypoint accepted one sample apart moves the
reference by metres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rovctl.errors import InputError
from rovctl.mission.compiled import eligible, family
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run

from conftest import SURVEY_VALUE_CHANGES, engine_disagreements

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))
BOTH = [p for p in SHIPPED if eligible(load_scenario(p))[0]]
#: the mission family's scenarios (the sea trial on the measurements, the tether pull, the identification
#: manoeuvre) agree in tests/test_engines_families.py, which also compares their metrics and θ̂
MISSION = [p for p in BOTH if family(load_scenario(p))[0] == "mission"]
HERE = [p for p in BOTH if p not in MISSION]


def test_every_shipped_scenario_both_engines_run_has_its_agreement_test():
    """Between this file and tests/test_engines_families.py every shipped scenario the compiled engine runs is
    flown on both engines over its whole length; the ones left on the Python engine need Python in the loop."""
    import test_engines_families as families

    assert {p.stem for p in MISSION} == set(families.AGREEMENT_TESTS)
    left = {p.stem: eligible(load_scenario(p))[1] for p in SHIPPED if p not in BOTH}
    assert set(left) == {"bluerov2_tether"} and "MoorDyn" in left["bluerov2_tether"], left


@pytest.mark.parametrize("path", HERE, ids=[p.stem for p in HERE])
def test_engines_agree_over_the_whole_mission(path):
    sc = load_scenario(path)
    fast, slow = run(sc, engine="compiled"), run(sc, engine="python")
    assert fast.metrics["engine"] == "compiled" and slow.metrics["engine"] == "python"
    bad = engine_disagreements(fast, slow)
    assert not bad, f"{path.name}: " + "; ".join(bad[:8])
    for key in ("mission_complete", "waypoints_reached", "aborted"):
        assert fast.metrics.get(key) == slow.metrics.get(key), key
    assert fast.extra.get("events", []) == slow.extra.get("events", [])


def test_every_shipped_survey_and_thesis_scenario_runs_compiled():
    # the compiled engine is the default for all of them; only Python-in-the-loop scenarios fall back
    names = {p.stem for p in BOTH}
    assert {"survey", "thesis_simulation"} <= names, names


def test_python_in_the_loop_falls_back_with_a_reason():
    # the NMPC on the observer's estimate: the EKF runs in Python (an NMPC survey on the true state is compiled,
    # tests/test_nmpc_compiled_loop.py)
    sc = load_scenario(ROOT / "scenarios" / "survey.toml",
                       overrides={"controller": {"type": "nmpc", "state": "observer"}})
    ok, why = eligible(sc)
    assert not ok and "observer" in why.lower()
    with pytest.raises(InputError, match="compiled loop does not apply"):
        run(sc, engine="compiled")


def test_engine_flag_on_the_command_line(tmp_path, capsys):
    import json

    from rovctl.cli import main

    base = ["run", str(ROOT / "scenarios" / "survey.toml"), "--set", "scenario.duration=3", "--no-plots", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "py"), "--engine", "python"]) == 0
    assert main(base + ["--out", str(tmp_path / "c")]) == 0
    py = json.loads((tmp_path / "py" / "metrics.json").read_text())
    c = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert py["engine"] == "python" and c["engine"] == "compiled"  # auto picks the compiled engine for a survey
    # the same run by both engines: the same figures to rounding (1e-9 relative, as the columns)
    for key in ("rms_position_error_m", "max_position_error_m", "min_altitude_all_m", "saturation_fraction"):
        assert py[key] is not None, key  # 3 s of a survey: no line yet, but these are defined
        assert c[key] == pytest.approx(py[key], rel=1e-9, abs=1e-12), key
    code = main(["run", str(ROOT / "scenarios" / "survey.toml"), "--out", str(tmp_path / "n"), "--engine", "compiled",
                 "--controller", "nmpc", "--set", 'controller.state="observer"', "--no-plots", "--quiet"])
    assert code == 2 and "compiled loop does not apply" in capsys.readouterr().err


def test_the_same_scenario_again_loads_its_library_without_building_the_step(monkeypatch):
    """A scenario run again finds its compiled loop by ``warm_key`` (source, resolved scenario, file bytes)
    without building the step's graph, and flies the same numbers: the second run must not call
    ``SurveyLoop._build`` and its log must equal the first's bit for bit. A changed scenario has another key
    (it builds the step and finds the library by the step's digest instead)."""
    from rovctl.mission import compiled

    over = {"scenario": {"duration": 40.0}}
    sc = load_scenario(ROOT / "scenarios" / "survey.toml", overrides=over)
    first = run(sc, engine="compiled")
    key = compiled.warm_key(sc, "survey", compiled.SurveyLoop.CHUNK)
    assert compiled._warm_path(compiled.SurveyLoop.NAME, key).is_file()

    def built(*args, **kwargs):
        raise AssertionError("the step was built again for the same scenario")

    monkeypatch.setattr(compiled.SurveyLoop, "_build", built)
    again = load_scenario(ROOT / "scenarios" / "survey.toml", overrides=over)
    assert compiled.warm_key(again, "survey", compiled.SurveyLoop.CHUNK) == key
    second = run(again, engine="compiled")
    np.testing.assert_array_equal(first.data, second.data)
    # a structural change (another survey rectangle: other lines, another seabed grid) has another key
    other = load_scenario(ROOT / "scenarios" / "survey.toml",
                          overrides={**over, "survey": {"size": [24.0, 12.0]}})
    assert compiled.warm_key(other, "survey", compiled.SurveyLoop.CHUNK) != key


def test_value_fields_change_the_step_s_values_not_its_graph():
    """``warm_key`` leaves out the survey fields that enter the step only as values, so a campaign sample
    loads the library without building the step. That is right only if each such field leaves the step's
    graph unchanged: its serialised digest (what the library is compiled from) is checked against the
    base scenario's for a change of every listed field, and a structural change (the survey rectangle)
    must change it — otherwise the digest would not be a witness."""
    from rovctl.mission import compiled

    from conftest import assert_value_fields_leave_the_step_s_graph

    assert set(SURVEY_VALUE_CHANGES) == set(compiled.SURVEY_VALUE_FIELDS)
    assert_value_fields_leave_the_step_s_graph(ROOT / "scenarios" / "survey.toml", compiled.SurveyLoop, "survey",
                                               {"survey": {"size": [24.0, 12.0]}})
