"""The fault supervisor and the figures it stands behind (issue 10: "Results you can trust").

Each closed-loop test here reproduces a finding of issue 10 that was silent before the supervisor:
total sonar loss flew through a rising seabed and reported success; a start below the seabed was
accepted; observer runs measured cross-track from the estimate; underactuated surveys flew off the
seabed map. References: the safety floor itself (a physical bound on the true altitude), the same
run with the supervisor disabled (which must show the hazard, or the test could not fail), the
first-order climb law in closed form, and cross-track recomputed independently from the logged true
positions and the planned line geometry.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rovctl.cli import main
from rovctl.io import dump_toml, read_toml
from rovctl.vessel.params import load_vessel
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import Recorder, preflight, run
from rovctl.mission.supervisor import MODES, Supervisor, SupervisorConfig, needed_dofs_actuated
from rovctl.vessel.thrusters import thrust_configuration

ROOT = Path(__file__).resolve().parents[1]
SURVEY = ROOT / "scenarios" / "survey.toml"


def _survey_file(tmp_path: Path, name: str = "s.toml", **tables) -> Path:
    """The default survey, small (3 lines of 12 m), with ``tables`` replacing whole tables."""
    raw = read_toml(SURVEY)
    raw["scenario"]["model"] = str(ROOT / "models" / "minerva.toml")
    raw["survey"]["size"] = [12.0, 4.0]
    for k, v in tables.items():
        if isinstance(v, dict) and k in raw and k not in ("seabed",):
            raw[k] = {**raw[k], **v}
        else:
            raw[k] = v
    p = tmp_path / name
    p.write_text(dump_toml(raw))
    return p


RISING = {"type": "plane", "depth": 22.0, "point": [-6.0, 0.0], "slope_deg": 15.0,
          "downhill_heading_deg": 180.0}  # rises northwards, along the lines; 2 m below the start


def test_total_sonar_loss_over_a_rising_seabed_climbs_and_aborts(tmp_path):
    """Finding: with every beam lost the survey held its depth, flew through a rising seabed and
    reported success. Now: safe state after altitude_timeout, abort after abort_timeout."""
    p = _survey_file(tmp_path, seabed=RISING, sensors={"sonar": {"dt": 0.2, "noise_std": 0.05,
                                                                 "dropout_probability": 1.0}})
    res = run(load_scenario(p, overrides={"scenario": {"duration": 200.0}}))
    m = res.metrics
    alt = res.column("altitude")
    # the floor is the supervisor's own bound; 1.0 m is the survey's safety requirement
    assert np.min(alt) >= 1.0
    assert m["mission_complete"] is False and m["aborted"] is True
    assert m["abort_reason"].startswith("altitude_lost")
    cfg = SupervisorConfig()
    ev = [(e["event"], e["t"]) for e in m["events"]]
    assert ev[0][0] == "safe" and ev[-1][0] == "abort"
    # the safe state starts altitude_timeout after the first (silent) ping at t = 0, to the sample
    assert ev[0][1] == pytest.approx(cfg.altitude_timeout, abs=res.scenario.controller_dt * 1.01)
    assert ev[-1][1] - ev[0][1] == pytest.approx(cfg.abort_timeout, abs=res.scenario.controller_dt * 1.01)
    # the run ends settle_time after the abort
    assert m["duration_s"] == pytest.approx(ev[-1][1] + res.scenario.settle_time, abs=0.06)
    mode = res.column("mode")
    assert set(np.unique(mode)) == {MODES["mission"], MODES["safe"], MODES["aborted"]}

    # the hazard is real: the same run unsupervised flies into the seabed (so this test can fail)
    res0 = run(load_scenario(p, overrides={"scenario": {"duration": 120.0}, "supervisor": {"enabled": False}}))
    assert np.min(res0.column("altitude")) < 0.0
    assert res0.metrics["mission_complete"] is False  # hit the seabed and imaged nothing
    assert "hit the seabed" in res0.metrics["incomplete_reason"]


def test_sonar_outage_holds_climbs_and_resumes(tmp_path):
    """A 30 s outage mid-survey: hold the along-track position, climb, resume, finish the survey."""
    p = _survey_file(tmp_path, faults={"sonar_outages": [[100.0, 130.0]]})
    res = run(load_scenario(p))
    m, t, dt = res.metrics, res.column("t"), res.scenario.controller_dt
    cfg = SupervisorConfig()
    assert m["mission_complete"] is True, m["incomplete_reason"]
    kinds = [e["event"] for e in m["events"]]
    assert kinds == ["safe", "resume"]
    t_safe, t_resume = m["events"][0]["t"], m["events"][1]["t"]
    ping = res.scenario.sensors.sonar_dt
    # the first silent ping is at 100 s; the condition has to hold for altitude_timeout
    assert 100.0 + cfg.altitude_timeout - dt <= t_safe <= 100.0 + cfg.altitude_timeout + ping
    # the first good ping after 130 s, then resume_time of clear conditions
    assert 130.0 + cfg.resume_time - dt <= t_resume <= 130.0 + ping + cfg.resume_time + dt
    safe = res.column("mode") == MODES["safe"]
    assert np.count_nonzero(safe) * dt == pytest.approx(t_resume - t_safe, abs=1.5 * dt)
    # no along-track progress while safe: the horizontal reference is held
    xd, yd, zd = res.column("x_d")[safe], res.column("y_d")[safe], res.column("z_d")[safe]
    assert np.ptp(xd) == 0.0 and np.ptp(yd) == 0.0
    # the depth reference climbs by the first-order law (thesis (4.7)), discretised exactly:
    # z_{k+1} − z* = a (z_k − z*), a = exp(−dt/T), so (z_{k+1} − a z_k)/(1 − a) is one constant z*
    # (until the sonars return at 130 s: a fresh estimate may then only raise z*)
    a = math.exp(-dt / cfg.climb_time_constant)
    blind = t[safe] < 130.0
    z_star = (zd[blind][1:] - a * zd[blind][:-1]) / (1.0 - a)
    assert np.ptp(z_star) < 1e-6  # rounding of ≈ 30 m amplified by 1/(1 − a) ≈ 200
    # … and z* is the safe altitude above the seabed under the vehicle, from the sonar estimate
    # (0.05 m noise, plane fit over four beams): within 0.3 m of the truth
    sb = float(res.column("seabed_depth")[safe][0])
    assert z_star[0] == pytest.approx(sb - cfg.safe_altitude, abs=0.3)
    assert np.all(np.diff(zd) <= 1e-12)  # climbing only
    assert np.min(res.column("altitude")) >= 1.0


def test_start_below_the_seabed_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["run", str(SURVEY), "--out", str(out), "--quiet", "--set",
                 "initial.eta=[-6.0,0.0,45.0,0.0,0.0,0.0]"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "initial.eta" in err[0] and "below the seabed" in err[0] and "survey.toml" in err[0]
    assert not out.exists()


def test_observer_run_reports_cross_track_from_the_true_state(tmp_path):
    """Finding: with ``state = "observer"`` cross-track came from the estimated position."""
    p = _survey_file(tmp_path, controller={"state": "observer"},
                     sensors={"measured": ["x", "y", "z", "psi", "u", "v", "w", "r"], "dt": 0.5,
                              "noise_std": {"x": 0.3, "y": 0.3, "z": 0.02, "psi": 0.005, "u": 0.01, "v": 0.01,
                                            "w": 0.01, "r": 0.002},
                              "sonar": {"dt": 0.2, "noise_std": 0.05, "dropout_probability": 0.1}})
    res = run(load_scenario(p, overrides={"scenario": {"duration": 90.0}}))
    on = res.column("on_line") > 0.5
    assert np.count_nonzero(on) > 200
    # independent: signed distance of the logged TRUE position from the planned line it is on
    lines = res.scenario.survey.lines(res.scenario.params.camera)
    k = res.column("waypoint")[on].astype(int)
    x, y = res.column("x")[on], res.column("y")[on]
    a = np.array([lines[i].start for i in k])
    b = np.array([lines[i].end for i in k])
    d = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    cross = -(x - a[:, 0]) * d[:, 1] + (y - a[:, 1]) * d[:, 0]  # positive to starboard (Fossen 10.57)
    np.testing.assert_allclose(res.column("cross_track")[on], cross, atol=1e-9)
    rms_true = float(np.sqrt(np.mean(cross ** 2)))
    assert res.metrics["cross_track_rms_m"] == pytest.approx(rms_true, rel=1e-12)
    # and the estimate's own figure is reported under its own name, and differs
    assert "cross_track_rms_est_m" in res.metrics
    assert abs(res.metrics["cross_track_rms_est_m"] - rms_true) > 1e-3


@pytest.mark.parametrize("name", ["survey_auv.toml", "survey_lateral_failure.toml", "survey.toml"])
def test_generated_seabed_covers_every_planned_path(name):
    """Finding: lead-ins and U-turns of underactuated surveys left the seabed map (NaN altitude)."""
    s = load_scenario(ROOT / "scenarios" / name)
    assert preflight(s) == []  # no part of the planned path off the map


def test_user_grid_that_misses_the_path_is_said_before_the_run(tmp_path, capsys):
    grid = tmp_path / "grid.csv"
    n = 8
    grid.write_text("\n".join(",".join(["30.0"] * n) for _ in range(n)) + "\n")
    p = _survey_file(tmp_path, seabed={"type": "file", "path": str(grid), "spacing": 2.0, "origin": [0.0, 0.0]})
    out = tmp_path / "out"
    code = main(["run", str(p), "--out", str(out), "--quiet", "--no-plots", "--set", "initial.eta=[2.0,2.0,25.0,0,0,0]",
                 "--set", "scenario.duration=3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 0
    assert any("leaves the seabed map" in line for line in err)
    m = json.loads((out / "metrics.json").read_text())
    assert m["mission_complete"] is False


def test_recorder_memory_follows_simulated_time_not_duration():
    """Finding: ``duration = 1e5`` preallocated 1.8 GB. The recorder grows as the run goes."""
    cols = [f"c{i}" for i in range(100)]
    rec = Recorder(cols, n_max=10 ** 12)
    assert rec.data.nbytes <= Recorder.CHUNK * len(cols) * 8
    for k in range(10_000):
        rec.put(k, "c0", [k, 2 * k])
    rows = rec.rows(10_000)
    np.testing.assert_array_equal(rows[:, 0], np.arange(10_000))
    np.testing.assert_array_equal(rows[:, 1], 2 * np.arange(10_000))
    assert rec.data.shape[0] < 2 * 10_000 + Recorder.CHUNK  # doubling: at most twice what is used


def test_supervisor_timing_against_its_timeouts():
    cfg = SupervisorConfig(altitude_timeout=1.0, resume_time=0.5, abort_timeout=3.0)
    sup = Supervisor(cfg, settle_time=1.0)
    dt = 0.1
    from rovctl.guidance import hold_reference

    ref = hold_reference(1.0, 2.0, 10.0, 0.3)
    x = np.r_[1.0, 2.0, 10.0, 0, 0, 0.3, np.zeros(6)]
    modes = []
    for k in range(60):
        t = k * dt
        lost = 0.5 <= t < 2.0  # lost for 1.5 s: safe from 1.5 s, clear from 2.0 s, resume at 2.5 s
        r = sup.step(t, dt, ref if sup.mode == MODES["mission"] else None, x, {"altitude_lost": lost})
        modes.append(sup.mode)
        if r is None:
            assert t == pytest.approx(2.5)
    ev = [(e["event"], round(e["t"], 9)) for e in sup.events]
    assert ev == [("safe", 1.5), ("resume", 2.5)]
    # a fault that never clears aborts abort_timeout after the safe state began
    sup2 = Supervisor(cfg, settle_time=1.0)
    sup2.fail_actuation(0.0, "both verticals failed")
    for k in range(60):
        sup2.step(k * dt, dt, ref, x, {})
    assert [e["event"] for e in sup2.events] == ["fault", "safe", "abort"]
    assert sup2.events[-1]["t"] == pytest.approx(3.0)
    assert sup2.finished and sup2.abort_reason.startswith("actuation")


def test_which_failures_the_allocation_can_absorb():
    """Rank of T's needed rows, against Minerva's layout read off the thesis: the two verticals are
    the only heave thrusters, the lateral the only sway thruster apart from the ±10° toe-out."""
    p = load_vessel(ROOT / "models" / "minerva.toml")
    T = thrust_configuration(p)
    names = list(p.thruster_names)

    def mask(*failed):
        return np.array([n in failed for n in names])

    assert needed_dofs_actuated(T, mask(), True) == (True, [])
    verticals = [n for n in names if abs(T[2, names.index(n)]) > 0.5]
    ok, lost = needed_dofs_actuated(T, mask(*verticals), True)
    assert not ok and "heave" in lost
    assert needed_dofs_actuated(T, mask(verticals[0]), True)[0]  # one vertical still heaves
    # the lateral thruster gone, two toed-out thrusters are left for surge, sway and yaw: rank 2 < 3
    # (numpy's rank of the same block is the reference), so LOS cannot fly; ILOS needs no sway
    H = T[np.ix_([0, 1, 5], [i for i, n in enumerate(names) if n != "lateral" and n not in verticals])]
    assert np.linalg.matrix_rank(H) == 2
    assert needed_dofs_actuated(T, mask("lateral"), True)[0] is False
    assert needed_dofs_actuated(T, mask("lateral"), False) == (True, [])


def test_a_diverging_observer_puts_the_vehicle_in_the_safe_state():
    """Every position fix an outlier 20 m off, and reacquisition off: the EKF gates every fix, the
    supervisor's ``observer`` condition holds, the safe state follows observer_timeout later and the
    abort abort_timeout after that. The same run with clean fixes has no event (so the condition is
    not merely always on)."""
    base = ROOT / "scenarios" / "thesis_experiment.toml"
    over = {"scenario": {"duration": 25.0}, "controller": {"state": "observer"},
            "observer": {"reacquire_states": []}, "supervisor": {"observer_timeout": 5.0, "abort_timeout": 10.0}}
    clean = run(load_scenario(base, overrides=over))
    assert clean.metrics["events"] == []
    bad = run(load_scenario(base, overrides={**over, "sensors": {"outlier_probability": 1.0, "outlier_size": 20.0}}))
    ev = bad.metrics["events"]
    assert [e["event"] for e in ev] == ["safe", "abort"] and ev[0]["condition"] == "observer"
    sensors_dt = bad.scenario.sensors.dt
    # the first fix (t = 0) is gated; the condition then holds without a break
    assert ev[0]["t"] == pytest.approx(5.0, abs=sensors_dt)
    assert ev[1]["t"] - ev[0]["t"] == pytest.approx(10.0, abs=bad.scenario.controller_dt * 1.01)
    assert bad.metrics["mission_complete"] is False and bad.metrics["abort_reason"].startswith("observer")


def test_losing_both_verticals_is_a_fault_the_mission_cannot_absorb(tmp_path):
    """Heave is produced by the two verticals only: with both gone at 5 s the supervisor logs the
    fault, goes to the safe state at once and aborts abort_timeout later; losing one is absorbed."""
    p = _survey_file(tmp_path, faults={"failed_thrusters": [{"name": "vertical_1", "time": 5.0},
                                                            {"name": "vertical_2", "time": 5.0}]},
                     supervisor={"abort_timeout": 10.0})
    res = run(load_scenario(p, overrides={"scenario": {"duration": 40.0}}))
    ev = res.metrics["events"]
    assert [e["event"] for e in ev] == ["fault", "safe", "abort"]
    assert ev[0]["t"] == pytest.approx(5.0) and ev[1]["t"] == pytest.approx(5.0)
    assert ev[2]["t"] == pytest.approx(15.0, abs=res.scenario.controller_dt * 1.01)
    assert "heave" in res.metrics["abort_reason"]
    one = _survey_file(tmp_path, "one.toml", faults={"failed_thrusters": [{"name": "vertical_1", "time": 5.0}]})
    res1 = run(load_scenario(one, overrides={"scenario": {"duration": 20.0}}))
    assert res1.metrics["events"] == []


def test_solver_failures_trigger_after_their_timeout():
    cfg = SupervisorConfig(solver_timeout=0.5, resume_time=0.2)
    sup = Supervisor(cfg, settle_time=1.0)
    from rovctl.guidance import hold_reference

    ref = hold_reference(0.0, 0.0, 10.0, 0.0)
    x = np.r_[0.0, 0.0, 10.0, np.zeros(9)]
    dt = 0.1
    for k in range(30):
        t = k * dt
        failed = 1.0 <= t < 1.45 or 2.0 <= t < 2.6  # 0.4 s of failures is tolerated, 0.6 s is not
        sup.step(t, dt, ref if sup.mode == MODES["mission"] else None, x, {"solver": failed})
    assert [(e["event"], round(e["t"], 6)) for e in sup.events] == [("safe", 2.5), ("resume", 2.8)]
