"""No figure of a shipped scenario is NaN or null (issue 10, "Done when").

Every shipped scenario is flown for its first 240 s — long enough for each survey, the
underactuated ones with their 20 m lead-ins included, to be on its first line, so every survey
metric has samples — or, if it is shorter (the BlueROV2 tether scenarios: 120 s and 40 s), for its
whole shipped duration (the scenario as shipped, not stretched past its end), and every number in its
metrics must be finite. The reference is the
definition of the figures themselves: each is computed from the true state over the true seabed,
which the generated seabed covers along the whole planned path, so none can be unknown.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))


def _bad_values(m, prefix=""):
    for k, v in m.items():
        if isinstance(v, dict):
            yield from _bad_values(v, f"{prefix}{k}.")
        elif v is None or (isinstance(v, float) and not math.isfinite(v)):
            yield f"{prefix}{k}"


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_no_metric_of_a_shipped_scenario_is_nan_or_null(path):
    s = load_scenario(path)
    if s.duration > 240.0:
        s = load_scenario(path, overrides={"scenario": {"duration": 240.0}})
    res = run(s)
    assert list(_bad_values(res.metrics)) == []
    # a run that did not do its job says why; one that did has nothing to say
    assert res.metrics["mission_complete"] == (res.metrics["incomplete_reason"] == "")
    if s.is_survey:
        assert res.metrics["off_map_fraction"] == 0.0
        assert res.metrics["on_line_fraction"] > 0.0
