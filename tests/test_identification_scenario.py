"""Issue #5 'done when': `rovctl identify` on an emulated log recovers the plant's parameters.

The emulation is scenarios/identification.toml: MRAC tracking a multi-sine reference in all DOF on
a thesis-form plant whose θ is 20 % off the model file (seeded); its run folder carries the truth
(plant_theta.toml). Identification starts from the model file's θ, so returning the nominal values
would miss by up to 20 %. Bounds from the issue: 5 % noise-free, 20 % with measurement noise, on
every parameter the log excites whose true value is not zero (zero-valued entries — off-diagonal
M, K_cd in roll/pitch/yaw, w_3 — have no relative error; they are checked in absolute terms).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import STATES
from rovctl.cli import main
from rovctl.io import read_csv_table, write_csv
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run, write_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def emulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("ident_run")
    res = run(load_scenario(ROOT / "scenarios" / "identification.toml"))
    write_run(res, out, plots=False)
    with open(out / "plant_theta.toml", "rb") as fh:
        truth = tomllib.load(fh)["theta"]
    return out, truth


def _identify(log, out, window):
    # θ is what is checked here: the replay validation (≈ 6 s on this 30 000-row log) is tested in
    # tests/test_identify.py and tests/test_output_error.py
    code = main(["identify", str(log), "--model", str(ROOT / "models" / "minerva.toml"), "--out", str(out),
                 "--window", str(window), "--no-replay"])
    assert code == 0
    return json.loads((out / "identification.json").read_text())["parameters"]


def _errors(params, truth):
    rel = {k: abs(v["estimate"] - truth[k]) / abs(truth[k]) for k, v in params.items()
           if v["excited"] and abs(truth[k]) > 1e-6}
    zero = {k: abs(v["estimate"]) for k, v in params.items() if v["excited"] and abs(truth[k]) <= 1e-6}
    return rel, zero


def test_noise_free_log_recovers_theta_within_5_percent(emulated, tmp_path):
    run_dir, truth = emulated
    params = _identify(run_dir / "timeseries.csv", tmp_path / "ident", window=0.5)
    rel, zero = _errors(params, truth)
    assert len(rel) >= 25  # the diagonal M entries, D_l, D_q, K_cd translation, restoring, w_1, w_2 …
    assert max(rel.values()) < 0.05, sorted(rel.items(), key=lambda kv: -kv[1])[:3]
    # entries that are zero in the plant come out small against their group's scale (kg, N·s/m, N)
    assert max(zero.values()) < 5.0


def test_noisy_log_recovers_theta_within_20_percent(emulated, tmp_path):
    """Position noise 1 cm, attitude 0.1°, velocities 5 mm/s and 0.1°/s, seeded."""
    run_dir, truth = emulated
    cols, data = read_csv_table(run_dir / "timeseries.csv")
    rng = np.random.default_rng(5)
    sigma = dict(zip(STATES, [0.01] * 3 + [np.radians(0.1)] * 3 + [0.005] * 3 + [np.radians(0.1)] * 3))
    for name, s in sigma.items():
        j = cols.index(name)
        data[:, j] += s * rng.standard_normal(data.shape[0])
    noisy = write_csv(tmp_path / "noisy.csv", cols, data, fmt="%.12g")
    params = _identify(noisy, tmp_path / "ident", window=1.0)
    rel, _ = _errors(params, truth)
    assert len(rel) >= 20
    assert max(rel.values()) < 0.20, sorted(rel.items(), key=lambda kv: -kv[1])[:3]
