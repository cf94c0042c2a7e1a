"""The mission family on both engines: the shipped scenarios that used to need Python in the loop.

thesis_experiment (and its thrust-mapping bug) flies waypoints on the measurements — x y z ψ u r at 2 Hz with
noise and drop-outs — with allocated thrusters, thrust at half the controller rate and a current;
bluerov2_tether_pull couples an applied tether pull at every plant substep and cancels the load cell's noisy
reading of it; identification flies the multi-sine excitation manoeuvre. The compiled engine
(rovctl.mission.compiled.MissionLoop) composes the very Functions the Python engine calls — the measurement
law, the guidance, the MRAC, the load cell, the allocation and thrusters, the tether force and the plant's
substep — and is fed the same generators' draws in the same order, so the two agree to rounding: 1e-9 of
each column's scale (conftest.engine_disagreements: what a different order of floating-point operations in
the generated C leaves, nothing else) over the scenario's full shipped length, not a prefix. A law written
twice, or one draw out of order, moves the measured pose by the sensor noise (0.2 m) or the applied pull
by the load cell's 0.1 N at once, far beyond that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rovctl.mission.compiled import family
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run

from conftest import STATES, engine_disagreements

ROOT = Path(__file__).resolve().parents[1]

#: metrics of the wall clock (and the engine's name): not results of the simulation
WALL_METRICS = frozenset({"engine", "wall_time_s", "real_time_factor", "loop_time_s", "compile_time_s",
                          "solve_time_median_ms", "solve_time_p95_ms", "solve_time_max_ms"})


def _metric_disagreements(a: dict, b: dict, where: str = "") -> list:
    """Metrics of two runs that differ: numbers by more than 1e-9 relative (1e-12 absolute, for zeros), as
    the columns they are computed from; everything else (flags, counts, texts, events) exactly."""
    bad = []
    if set(a) - WALL_METRICS != set(b) - WALL_METRICS:
        return [f"{where}keys {sorted((set(a) ^ set(b)) - WALL_METRICS)}"]
    for k in a:
        if k in WALL_METRICS:
            continue
        x, y = a[k], b[k]
        if isinstance(x, dict) and isinstance(y, dict):
            bad += _metric_disagreements(x, y, f"{where}{k}.")
        elif isinstance(x, float) and isinstance(y, float):
            if not (x == pytest.approx(y, rel=1e-9, abs=1e-12) or (np.isnan(x) and np.isnan(y))):
                bad.append(f"{where}{k}: {x!r} vs {y!r}")
        elif x != y:
            bad.append(f"{where}{k}: {x!r} vs {y!r}")
    return bad


def _agree(name: str, native_python: bool = True):
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    assert family(sc) == ("mission", "")
    fast = run(sc)  # auto: the compiled engine
    slow = run(sc, native=native_python, engine="python")
    assert fast.metrics["engine"] == "compiled" and slow.metrics["engine"] == "python"
    bad = engine_disagreements(fast, slow)
    assert not bad, f"{name}: " + "; ".join(bad[:8])
    # the controller's parameter estimates: θ̂ is in the log (every row), and the run's final θ̂
    assert any(c.startswith("theta_hat_") for c in fast.columns)
    np.testing.assert_allclose(fast.theta_hat, slow.theta_hat, rtol=1e-9, atol=1e-12)
    assert fast.extra["events"] == slow.extra["events"]
    bad = _metric_disagreements(fast.metrics, slow.metrics)
    assert not bad, f"{name}: " + "; ".join(bad[:8])
    return sc, fast, slow


#: the shipped scenarios whose agreement is tested here (tests/test_engines.py checks that these and its own
#: are every shipped scenario the compiled engine runs)
AGREEMENT_TESTS = ("thesis_experiment", "thesis_experiment_bug", "bluerov2_tether_pull", "identification")


def _col(res, name):
    return res.data[:, res.columns.index(name)]


@pytest.mark.parametrize("name", ["thesis_experiment", "thesis_experiment_bug"])
def test_the_sea_trial_on_the_measurements_agrees_over_the_whole_trial(name):
    sc, fast, slow = _agree(name)
    # the whole trial: the four waypoints and the station keeping to the end (done + settle_time)
    assert fast.metrics["waypoints_reached"] == 4 and fast.metrics["mission_complete"]
    # the measurement stage was exercised: drop-outs (the same ones, counted by both engines)
    assert slow.metrics["sensor_dropouts"] > 0
    # thrust every 2nd sample (thrust_dt 0.2 s, controller_dt 0.1 s): the command is held in between
    tc = _col(fast, "tau_cmd_X")
    assert np.array_equal(tc[1::2], tc[0::2][:tc[1::2].size]) and np.ptp(tc) > 0


def test_the_tether_pull_with_its_load_cell_agrees_over_the_whole_run():
    # the Python engine in the CasADi VM (native=False): the same Functions, without compiling the QP
    # allocation's own library a second time for 800 samples (its generated fallback is ≈ 26 s of -O2)
    sc, fast, slow = _agree("bluerov2_tether_pull", native_python=False)
    t = _col(fast, "t")
    assert t[-1] == pytest.approx(sc.settle_time)  # the whole station keeping (done at t = 0, + settle_time)
    f = np.column_stack([_col(fast, c) for c in ("tau_ext_X", "tau_ext_Y", "tau_ext_Z")])
    # the pull acted from its onset (row k logs the last substep of period k − 1) at its full 20 N
    assert np.all(f[t <= sc.tether_force.onset] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(f[t > sc.tether_force.onset + 0.1], axis=1), 20.0, rtol=1e-9)


def test_the_identification_manoeuvre_agrees_over_its_600_s():
    sc, fast, slow = _agree("identification")
    assert fast.data.shape[0] == int(round(sc.duration / sc.controller_dt)) + 1  # every sample of the duration
    # the manoeuvre moved every DOF (the multi-sine's amplitudes are metres and tenths of a radian)
    for s in STATES[:6]:
        assert np.ptp(_col(fast, f"{s}_d")) > 0.1, s


def test_the_sensors_are_noise_on_the_measured_states_at_their_rate_with_drop_outs_and_outliers():
    """The sensors (their random process, rovctl.mission.loop.Sensors.draw, and their one law,
    measurement_function — what both engines use) against the rule written out here with the same seeded
    stream: at each instant of the sensors' rate outside a drop-out, a drop-out starts with probability
    1 − exp(−rate·dt_s) (uniform duration), else y = x + σn on the measured states (an outlier of
    ``outlier_size`` m in a random horizontal direction with its probability), ψ wrapped to [−π, π), NaN
    elsewhere, held in between; the controller's view is y with 0 for what is not measured (or not yet).
    The same operations in numpy, so to rounding (1e-12); drop-outs and outliers made frequent so that
    40 s has both."""
    import dataclasses

    from rovctl.mission.loop import Sensors

    sc = load_scenario(ROOT / "scenarios" / "thesis_experiment.toml")
    cfg = dataclasses.replace(sc.sensors, dropout_rate=0.2, outlier_probability=0.1)
    mask, std, dt = cfg.measured_mask(), cfg.std_vector(), sc.controller_dt
    sensors = Sensors(cfg, np.random.default_rng(3), dt)
    x = np.linspace(-1.0, 1.0, 12)
    x[5] = 3.1  # near π: the noise wraps it now and then
    rng, next_t, until, held = np.random.default_rng(3), 0.0, -1.0, np.full(12, np.nan)
    counts = {"fresh": 0, "dropouts": 0, "outliers": 0}
    for k in range(400):
        t = k * dt
        expect = None
        if t + 1e-9 >= next_t:
            next_t += cfg.dt
            if t >= until:
                if rng.random() < 1.0 - np.exp(-cfg.dropout_rate * cfg.dt):
                    until = t + rng.uniform(*cfg.dropout_duration)
                    counts["dropouts"] += 1
                else:
                    expect = x + std * rng.standard_normal(12)
                    if rng.random() < cfg.outlier_probability:
                        d = rng.standard_normal(2)
                        expect[0:2] += cfg.outlier_size * d / np.linalg.norm(d)
                        counts["outliers"] += 1
                    expect[5] = (expect[5] + np.pi) % (2 * np.pi) - np.pi
                    held = np.where(mask, expect, np.nan)
                    counts["fresh"] += 1
        y, fresh = sensors.step(t, x)
        assert fresh.any() == (expect is not None), t
        np.testing.assert_allclose(y, held, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sensors.x_measured, np.nan_to_num(held, nan=0.0), rtol=0, atol=1e-12)
    assert sensors.n_dropouts == counts["dropouts"] and sensors.n_outliers == counts["outliers"]
    assert min(counts.values()) > 0, counts


def test_python_in_the_loop_stays_python_and_the_engine_flag_forces_python():
    # MoorDyn is a Python library stepped with every substep: it stays on the Python engine, with its reason
    name, why = family(load_scenario(ROOT / "scenarios" / "bluerov2_tether.toml"))
    assert name is None and "MoorDyn" in why
    obs = load_scenario(ROOT / "scenarios" / "thesis_experiment.toml", overrides={"controller": {"state": "observer"}})
    name, why = family(obs)
    assert name is None and "observer" in why
    short = load_scenario(ROOT / "scenarios" / "thesis_experiment.toml", overrides={"scenario": {"duration": 2.0}})
    assert run(short, engine="python").metrics["engine"] == "python"


@pytest.mark.parametrize("name", ["thesis_experiment", "identification"])
def test_value_fields_change_the_mission_step_s_values_not_its_graph(name):
    """``warm_key`` leaves the value fields out for the mission family too (a campaign's sample that changes
    only them loads the library without building the step): right only if each leaves the step's graph
    unchanged — its serialised digest (what the library is compiled from) is checked against the base
    scenario's for a change of every field, and a structural change (the sensors' noise, baked into the
    measurement law; the manoeuvre's phases) must change it, or the digest would be no witness."""
    from rovctl.mission import compiled

    from conftest import assert_value_fields_leave_the_step_s_graph

    structural = ({"sensors": {"noise_std": {"x": 0.5}}} if name == "thesis_experiment"
                  else {"excitation": {"seed": 4}})
    assert_value_fields_leave_the_step_s_graph(ROOT / "scenarios" / f"{name}.toml", compiled.MissionLoop, "mission",
                                               structural)
