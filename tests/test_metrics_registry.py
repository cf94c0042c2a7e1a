"""metrics.json's schema (rovctl.mission.metrics.METRICS) holds every figure a run writes.

A campaign checks its criteria and ranking against that table before any run, so a metric missing from it
would be refused there; each family of run (the survey on both engines, the NMPC's compiled survey, the
observer in the loop, the waypoint missions) is flown briefly here and every key of its metrics must be in
the table, and every table-valued one among METRIC_TABLES.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rovctl.mission.metrics import METRIC_TABLES, METRICS
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run

ROOT = Path(__file__).resolve().parents[1]

FAMILIES = [
    ("survey, compiled", "survey.toml", {}, "compiled"),
    ("survey, python engine", "survey.toml", {}, "python"),
    ("survey, NMPC", "survey.toml", {"controller": {"type": "nmpc"}}, None),
    ("survey, on the observer", "survey.toml", {"controller": {"state": "observer"}}, None),
    ("thesis mission", "thesis_simulation.toml", {}, None),
    ("sea trial on the measurements", "thesis_experiment.toml", {}, None),
]


@pytest.fixture(scope="module")
def flown():
    """Each family's metrics, flown once (3 s) for both tests below."""
    cache = {}

    def metrics(label):
        if label not in cache:
            _, name, over, engine = next(f for f in FAMILIES if f[0] == label)
            over = dict(over, scenario={"duration": 3.0})
            cache[label] = run(load_scenario(ROOT / "scenarios" / name, overrides=over),
                               engine=engine or "auto").metrics
        return cache[label]

    return metrics


@pytest.mark.parametrize("label", [f[0] for f in FAMILIES])
def test_every_metric_a_run_writes_is_in_the_schema(flown, label):
    metrics = flown(label)
    unknown = sorted(set(metrics) - set(METRICS))
    assert not unknown, f"{label}: metrics missing from rovctl.mission.metrics.METRICS: {unknown}"
    tables = {k for k, v in metrics.items() if isinstance(v, dict)}
    assert tables <= set(METRIC_TABLES), tables - set(METRIC_TABLES)


def test_the_schema_names_nothing_no_run_writes(flown):
    """Each name of METRICS is written by some run of the families above (kept in step both ways)."""
    seen = set().union(*(flown(f[0]) for f in FAMILIES))
    # observer_rms_error is written by the Python engine with the observer in the loop (in FAMILIES); the
    # estimated cross-track only where the survey runs on the estimate
    assert set(METRICS) - seen <= {"cross_track_rms_est_m"}, set(METRICS) - seen
