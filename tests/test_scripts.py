"""Every reproduction script runs headless (short runs: the figures come from full runs)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(f"script_{name}", ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_reproduce_thesis_smoke(tmp_path):
    assert _load("reproduce_thesis").main(["--out", str(tmp_path), "--no-plots", "--duration", "15"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary) == 4 and (tmp_path / "theta_init.toml").is_file()


def test_sea_trial_smoke(tmp_path):
    assert _load("sea_trial").main(["--out", str(tmp_path), "--no-plots", "--duration", "20"]) == 0
    assert (tmp_path / "summary.md").is_file() and (tmp_path / "replay" / "replay.png").is_file()


@pytest.mark.parametrize("case", ["thesis", "survey, 0.3 m/s current"])
def test_compare_controllers_smoke(tmp_path, case):
    mod = _load("compare_controllers")
    assert mod.main(["--out", str(tmp_path), "--no-plots", "--duration", "10", "--cases", case,
                     "--samples", "0"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert all(set(v) == {"pid", "mrac", "nmpc"} for v in summary.values())
