"""The LocalCluster a campaign starts runs its workers with rovctl's Dask settings (studies/campaign.py,
``_LOCAL_CLUSTER_CONFIG``): the settings are read back inside the worker processes, where they act."""

from __future__ import annotations

import pytest

from rovctl.studies.campaign import _LOCAL_CLUSTER_CONFIG, read_results, run_campaign
from test_campaign import _write_campaign


def worker_settings(scenario_path: str, overrides: dict, seed: int) -> dict:
    """A run that reports the Dask settings of the process it runs in (imported by name on the workers)."""
    import os

    import dask
    from dask.utils import parse_timedelta

    return {"profile_enabled": float(bool(dask.config.get("distributed.worker.profile.enabled"))),
            "tick_s": parse_timedelta(dask.config.get("distributed.admin.tick.interval")),
            "system_monitor_s": parse_timedelta(dask.config.get("distributed.admin.system-monitor.interval")),
            "worker_pid": float(os.getpid())}


def test_the_campaign_s_workers_run_without_profiler_and_with_slow_ticks(tmp_path):
    pytest.importorskip("distributed")
    import os

    from dask.utils import parse_timedelta

    path = _write_campaign(tmp_path, runs=4)
    out = tmp_path / "out"
    run_campaign(path, out, run_fn=worker_settings, workers=2, progress=False)
    _, rows = read_results(out / "results.csv")
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows.values())
    assert {float(r["worker_pid"]) for r in rows.values()}.isdisjoint({float(os.getpid())})  # ran in workers
    for r in rows.values():
        assert float(r["profile_enabled"]) == 0.0  # Dask's default is on
        assert float(r["tick_s"]) == parse_timedelta(_LOCAL_CLUSTER_CONFIG["distributed.admin.tick.interval"]) == 1.0
        assert float(r["system_monitor_s"]) == 5.0  # Dask's default 0.5 s
