"""The closed loop (rovctl.mission.simulate): its log against an independent integration, determinism,
the thruster chain, fault injection, survey bookkeeping, and bad scenario files.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import STATES, TAUS, integrate_zoh_scipy
from rovctl.cli import main
from rovctl.errors import InputError
from rovctl.studies.replay import replay_log
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import ThrusterChain, run, write_run

ROOT = Path(__file__).resolve().parents[1]
SC = ROOT / "scenarios"


@pytest.fixture(scope="module")
def thesis_run():
    return run(load_scenario(SC / "thesis_simulation.toml", overrides={"scenario": {"duration": 40.0}}))


def test_thesis_log_matches_an_independent_integration(thesis_run, thesis_numpy):
    """Issue #4 'done when': the logged states are the thesis model integrated under the logged τ.

    Reference: scipy DOP853 (rtol = atol = 1e-12) of the numpy thesis model (conftest, written from
    the thesis text) with τ held from row to row. The plant is RK4 at 0.01 s: its global error over
    40 s is ~1e-9 m, so 1e-6 m / rad is a margin of 1000, and a τ logged one row off would show as
    ~1e-3 (τ changes by up to tens of N per row).
    """
    r = thesis_run
    t = r.column("t")
    tau = np.column_stack([r.column(c) for c in TAUS])
    X = np.column_stack([r.column(c) for c in STATES])
    ref = integrate_zoh_scipy(thesis_numpy.rhs, X[0], t, tau)
    assert np.max(np.abs(ref - X)) < 1e-6


def test_thesis_log_replays_through_rovctl_replay(thesis_run, model):
    r = thesis_run
    rep = replay_log((r.columns, r.data), model, max_step=0.01)
    for name in STATES:
        assert rep.comparison[name]["max"] < 1e-9, name  # the same RK4 on the same grid


def test_generalised_actuation_respects_heave_limit(thesis_run):
    tz = thesis_run.column("tau_Z")
    assert np.max(np.abs(tz)) <= 396.4 + 1e-9


def test_same_seed_same_output_and_seed_matters():
    over = {"scenario": {"duration": 30.0}}
    a = run(load_scenario(SC / "survey.toml", overrides=over))
    b = run(load_scenario(SC / "survey.toml", overrides=over))
    keep = [j for j, c in enumerate(a.columns) if c != "solve_time_s"]  # wall-clock time varies
    assert np.array_equal(a.data[:, keep], b.data[:, keep], equal_nan=True)
    c = run(load_scenario(SC / "survey.toml", overrides={"scenario": {"duration": 30.0, "seed": 7}}))
    assert not np.array_equal(a.column("seabed_depth"), c.column("seabed_depth"))


def test_survey_bookkeeping():
    """altitude = seabed_depth − z exactly; cross_track / altitude_ref set only on survey lines."""
    r = run(load_scenario(SC / "survey.toml", overrides={"scenario": {"duration": 120.0}}))
    np.testing.assert_array_equal(r.column("altitude"), r.column("seabed_depth") - r.column("z"))
    on = r.column("on_line") > 0.5
    assert on.any() and (~on).any()
    assert np.all(np.isnan(r.column("cross_track")[~on])) and np.all(np.isfinite(r.column("cross_track")[on]))
    assert np.all(np.isnan(r.column("altitude_ref")[~on])) and np.all(r.column("altitude_ref")[on] == 2.0)


def test_thruster_chain_reproduces_the_mapping_bug(params):
    """Lateral rpm from the port/starboard coefficients (66 fwd, 98 rev), force from its own 73:
    u = (h_cmd/73)² u_cmd, i.e. ×0.8174 forward and ×1.802 reverse (thesis §5.1.5)."""
    chain = ThrusterChain(params, mapping={"lateral": "port"})
    for cmd, ratio in ((100.0, (66 / 73) ** 2), (-100.0, (98 / 73) ** 2)):
        chain.command(np.array([cmd, 0, 0, 0, 0]))
        u = chain.step(0.1)
        assert u[0] == pytest.approx(cmd * ratio, rel=1e-12)
    own = ThrusterChain(params)
    own.command(np.array([-100.0, 50, -50, 300, -200]))
    np.testing.assert_allclose(own.step(0.1), [-100.0, 50, -50, 300, -200], rtol=1e-12)


def test_lateral_failure_zeroes_its_force():
    # the shipped lateral-failure survey (the thruster fails at 300 s), flown to 20 s past the failure: its
    # compiled loop is the one tests/test_engines.py builds for the whole mission (the duration is not in the
    # step), where a failure at another time on survey.toml would compile a loop of its own (≈ 12 s of gcc)
    sc = load_scenario(SC / "survey_lateral_failure.toml", overrides={"scenario": {"duration": 320.0}})
    assert sc.faults.failures == (("lateral", 300.0),)
    t_fail = 300.0
    r = run(sc)
    t, u = r.column("t"), r.column("u_lateral")
    assert t[-1] > t_fail + 10.0
    assert np.all(u[t >= t_fail] == 0.0) and np.any(u[t < t_fail] != 0.0)


def test_extends_merges_the_base(tmp_path):
    sc = load_scenario(SC / "survey_lateral_failure.toml")
    base = load_scenario(SC / "survey.toml")
    assert sc.faults.failures == (("lateral", 300.0),) and base.faults.failures == ()
    assert sc.survey.to_dict() == base.survey.to_dict() and sc.mrac.to_dict() == base.mrac.to_dict()
    cyc = tmp_path / "a.toml"
    cyc.write_text('extends = "a.toml"\n')
    with pytest.raises(InputError, match="extends"):
        load_scenario(cyc)


@pytest.mark.parametrize(
    "patch, key",
    [
        ({"scenario": {"durration": 1.0}}, "scenario.durration"),
        ({"controller": {"mrac": {"K_p": [1, 2, 3]}}}, "controller.mrac.K_p"),
        ({"rates": {"controller_dt": 0.015}}, "rates.controller_dt"),
        ({"plant": {"theta": {"M_77": 1.0}}}, "plant.theta.M_77"),
        ({"faults": {"failed_thrusters": [{"name": "bow", "time": 1.0}]}}, "faults.failed_thrusters[0].name"),
        ({"guidance": {"U_r": 0.5}}, "guidance.U_r"),
    ],
)
def test_bad_scenario_names_the_key(patch, key):
    with pytest.raises(InputError) as exc:
        load_scenario(SC / "survey.toml", overrides=patch)
    assert key in str(exc.value) and "survey.toml" in str(exc.value)


def test_cli_bad_scenario_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((SC / "thesis_simulation.toml").read_text().replace('form = "thesis"', 'form = "thesis"\nfrom = 1')
                   .replace('"../models/minerva.toml"', json.dumps(str(ROOT / "models" / "minerva.toml"))))
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["run", str(bad), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plant.from" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_run_folder_round_trips(tmp_path, thesis_run):
    """scenario.toml is a loadable scenario; timeseries.csv holds exactly the logged data."""
    from rovctl.io import read_csv_table

    out = write_run(thesis_run, tmp_path / "run", plots=False)
    cols, data = read_csv_table(out / "timeseries.csv")
    assert cols == thesis_run.columns
    np.testing.assert_allclose(data, thesis_run.data, rtol=1e-9, atol=1e-12, equal_nan=True)
    again = load_scenario(out / "scenario.toml")
    assert again.mrac.to_dict() == thesis_run.scenario.mrac.to_dict()
    assert again.duration == thesis_run.scenario.duration
    m = json.loads((out / "metrics.json").read_text())
    for k in ("waypoints_total", "waypoints_reached", "duration_s", "rms_position_error_m",
              "max_position_error_m", "rms_heading_error_rad", "saturation_fraction", "wall_time_s"):
        assert k in m


def test_utm_scenario_runs_in_a_local_frame():
    """The sea trial's UTM waypoints (7e6 m northings) are flown in a local frame: the local
    coordinates are exact small numbers, and moving the origin moves nothing but the frame
    (same run to 1e-9 m), so no digits are lost to the large offsets."""
    sc = load_scenario(SC / "thesis_experiment.toml")
    np.testing.assert_array_equal(sc.guidance.waypoints[:, 0], [8.0, 15.0, 7.0, -2.0])
    np.testing.assert_array_equal(sc.guidance.waypoints[:, 1], [35.0, -19.0, -20.0, 34.0])
    np.testing.assert_array_equal(sc.eta0[:2], [2.0, 40.0])
    over = {"scenario": {"duration": 30.0}}
    a = run(load_scenario(SC / "thesis_experiment.toml", overrides=over))
    shifted = dict(over, frame={"origin": [7035170.5, 567949.75]})
    b = run(load_scenario(SC / "thesis_experiment.toml", overrides=shifted))
    dx = a.column("x") - (b.column("x") + 0.5)
    dy = a.column("y") - (b.column("y") - 0.25)
    assert np.max(np.abs(dx)) < 1e-9 and np.max(np.abs(dy)) < 1e-9
    np.testing.assert_allclose(a.column("z"), b.column("z"), rtol=0, atol=1e-9)


def test_nmpc_on_observer_estimate_runs():
    """`state = "observer"` with the NMPC: the controller flies on the EKF's estimate.

    The survey's NMPC (its real-time iteration is the library the NMPC survey tests and scripts build; the
    sea trial's would be ≈ 18 s of gcc for this test alone) measured as in the sea trial: the
    [sensors] table of scenarios/thesis_experiment.toml (x y z ψ u r at 2 Hz, 0.2 m position noise, drop-outs)."""
    import tomllib

    with open(SC / "thesis_experiment.toml", "rb") as fh:
        sea_trial_sensors = tomllib.load(fh)["sensors"]
    over = {"scenario": {"duration": 20.0}, "controller": {"type": "nmpc", "state": "observer"},
            "sensors": sea_trial_sensors}
    r = run(load_scenario(SC / "survey.toml", overrides=over))
    assert r.scenario.sensors.dt == 0.5 and r.scenario.sensors.std_vector()[0] == 0.2
    assert "x_hat" in r.columns and not r.metrics["diverged"]
    err = np.abs(r.column("x_hat") - r.column("x"))
    assert np.nanmax(err) < 2.0  # the estimate follows the true position (0.2 m noise, 2 Hz)


def test_the_observer_predicts_with_the_controllers_theta():
    """A survey flown on the EKF: the filter's model is the controller's — the vessel file with the
    scenario's [controller.theta] applied (the survey zeroes the thesis's K_cd cable spring) — not the file's
    nominal θ, whose spring the bias states would otherwise have to carry. Exact: the same numbers."""
    from rovctl.mission import simulate
    from rovctl.mission.scenario import load_scenario

    s = load_scenario(ROOT / "scenarios" / "survey.toml", overrides={"controller": {"state": "observer"}})
    assert s.controller_theta, "the survey sets [controller.theta]"
    L = simulate._assemble(s, native=False)
    th = L.nav.observer.theta
    for name, value in s.controller_theta.items():
        assert th[L.ctrl_model.theta_index(name)] == value
    assert not np.array_equal(th, np.asarray(L.ctrl_model.theta_nominal, float))
