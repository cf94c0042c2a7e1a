"""An NMPC survey on the compiled engine (everything around the NMPC's solve in one compiled call per solve)
against the Python engine, which steps the same runtime objects one by one.

Reference: the Python engine (``rovctl.mission.simulate._run_python``). Both engines call the same
unchanged NMPC object with the same state and reference, and everything around it is the same step
Functions (bottom following, guidance, supervisor, actuation, plant) evaluated in the same order, as
CasADi's virtual machine or generated C; IEEE doubles in the same order differ only where the C compiler
contracts or reorders arithmetic. So every logged state agrees to 1e-9 relative to its column's scale (the
bar of ``tests/test_engines.py``): a command held one sample too long, a failure told to the NMPC one solve
late, or a solver status seen by the supervisor one sample off moves the states by far more than that
within a second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rovctl.control.nmpc import NMPCController
from rovctl.mission.compiled import family
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run

from conftest import SURVEY_VALUE_CHANGES, engine_disagreements

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey.toml"
LATERAL = ROOT / "scenarios" / "survey_lateral_failure.toml"
# a survey of two 10 m lines (6 m × 3 m), so that a short run flies a line, turns and starts the next
SMALL = {"controller": {"type": "nmpc"}, "survey": {"size": [6.0, 3.0]}}
def _both(sc):
    """Both engines' runs of ``sc``, checked against each other (every logged column, the metrics, the events)."""
    fast, slow = run(sc), run(sc, engine="python")
    assert (fast.metrics["engine"], slow.metrics["engine"]) == ("compiled", "python")
    bad = engine_disagreements(fast, slow, wall_nan_pattern=True)
    assert not bad, "; ".join(bad[:8])
    for key in ("solver_failures", "waypoints_reached", "mission_complete", "aborted", "sonar_pings"):
        assert fast.metrics[key] == slow.metrics[key], key
    for key in ("cross_track_rms_m", "cross_track_max_m", "altitude_rms_error_m"):
        a, b = fast.metrics[key], slow.metrics[key]
        assert (a is None and b is None) or a == pytest.approx(b, rel=1e-9, abs=1e-12), key
    assert fast.extra["events"] == slow.extra["events"]
    return fast, slow


def test_family_runs_an_nmpc_survey_compiled_and_an_observer_in_python():
    sc = load_scenario(SURVEY, overrides={"controller": {"type": "nmpc"}})
    assert family(sc) == ("survey_nmpc", "")
    with_observer = load_scenario(SURVEY, overrides={"controller": {"type": "nmpc", "state": "observer"}})
    name, why = family(with_observer)
    assert name is None and "observer" in why
    # the MRAC survey keeps its own family (its library and cache keys)
    assert family(load_scenario(SURVEY))[0] == "survey"


@pytest.fixture(scope="module")
def turn():
    """The small survey for 70 s (its first line, the turn, the start of the second), on both engines. In a
    fresh cache its set-up builds the NMPC's real-time iteration (≈ 40 s), the compiled loop (≈ 9 s) and the
    Python engine's Functions (≈ 10 s) once; the runs themselves take ≈ 5 s."""
    return _both(load_scenario(SURVEY, overrides={**SMALL, "scenario": {"duration": 70.0}}))


def test_engines_agree_on_an_nmpc_survey_through_a_line_turn(turn):
    fast, slow = turn
    c = slow.columns
    line = slow.data[:, c.index("waypoint")]
    assert line[0] == 0 and line[-1] == 1, "the run must include the turn onto the second line"
    solves = ~np.isnan(slow.data[:, c.index("solve_time_s")])
    assert np.array_equal(np.flatnonzero(solves), np.arange(0, len(solves), 2))  # NMPC at 10 Hz, loop at 20 Hz
    assert fast.metrics["solver_failures"] == 0 and np.nansum(fast.data[:, c.index("solver_failed")]) == 0


def test_engines_agree_through_a_lateral_thruster_failure():
    """The lateral thruster fails at 12 s (mid-transit, the NMPC told at its next solve, switched to its
    underactuated cost, the guidance to the shadow ILOS at that sample); the vehicle starts on the run-in of
    the first line flown so that the short run is on a line after the failure."""
    over = {"controller": {"type": "nmpc"}, "survey": {"size": [6.0, 3.0]}, "scenario": {"duration": 45.0},
            "faults": {"lateral_failure_time": 12.0}, "guidance": {"lead_in": 3.0},
            "initial": {"eta": [11.0, 2.24, 20.0, 0.0, 0.0, 3.14159]}}
    sc = load_scenario(LATERAL, overrides=over)
    fast, slow = _both(sc)
    c = slow.columns
    t, u_lat = slow.data[:, 0], slow.data[:, c.index("u_lateral")]
    assert np.max(np.abs(u_lat[t < 12.0])) > 1.0 and np.all(u_lat[t >= 12.0] == 0.0)
    assert np.any(slow.data[t > 12.0, c.index("on_line")] > 0.5)
    assert np.isfinite(fast.metrics["cross_track_rms_m"])


def test_solver_failures_are_counted_logged_and_supervised_as_in_python(monkeypatch):
    """Solves reported failed from 10 s to 12.9 s (a stand-in for HPIPM failing: the controller's own solve,
    relabelled): both engines must count them in ``solver_failures``, log them in ``solver_failed`` at the
    solve samples, and the supervisor must see them from the next sample on — after ``solver_timeout``
    (2 s) it takes the safe state, at the same sample in both."""
    step = NMPCController.step

    def failing(self, t, x, ref):
        u = step(self, t, x, ref)
        if 10.0 - 1e-9 <= t <= 12.9 + 1e-9:
            self.info["failed"] = True
        return u

    monkeypatch.setattr(NMPCController, "step", failing)
    sc = load_scenario(SURVEY, overrides={**SMALL, "scenario": {"duration": 20.0}})
    fast, slow = _both(sc)
    assert fast.metrics["solver_failures"] == 30  # 10.0, 10.1, …, 12.9 s
    c = fast.columns
    assert np.nansum(fast.data[:, c.index("solver_failed")]) == 30
    assert any("NMPC solves failed" in str(e) for e in fast.extra["events"]), fast.extra["events"]


def test_value_fields_change_the_thrust_step_s_values_not_its_graph():
    """``warm_key(..., "survey_thrust", ...)`` leaves out the value fields as the MRAC survey's does, so a
    campaign's NMPC sample loads its library without building the step: right only if no such field changes
    the thrust step's graph (its serialised digest, what the library is compiled from, and the controller
    inputs' tail). A structural change (the survey rectangle) must change it, or the digest is no witness."""
    import hashlib

    from rovctl.mission import compiled
    from rovctl.mission.simulate import _assemble

    def digest(sc):
        loop = compiled.ThrustSurveyLoop.__new__(compiled.ThrustSurveyLoop)
        step = loop.compose(_assemble(sc, native=False))
        return hashlib.sha256((step.serialize() + loop.ctrl.serialize()).encode()).hexdigest()

    assert set(SURVEY_VALUE_CHANGES) == set(compiled.SURVEY_VALUE_FIELDS)
    nmpc = {"controller": {"type": "nmpc"}}
    base = load_scenario(SURVEY, overrides=nmpc)
    base_digest, base_key = digest(base), compiled.warm_key(base, "survey_thrust", 2)
    for field, over in SURVEY_VALUE_CHANGES.items():
        changed = load_scenario(SURVEY, overrides={**nmpc, **over})
        assert compiled.warm_key(changed, "survey_thrust", 2) == base_key, field
        assert digest(changed) == base_digest, f"{field} changes the compiled thrust step's graph"
    assert digest(load_scenario(SURVEY, overrides={**nmpc, "survey": {"size": [24.0, 12.0]}})) != base_digest
