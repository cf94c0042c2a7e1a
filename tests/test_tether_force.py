"""The applied tether force (rovctl.world.tether_force) and roll/pitch under it (issue 14, item 5).

References: a hand computation of [f; r × f]; :func:`rovctl.studies.controllability.cable_wrench` (a second
implementation, numpy with the model's numeric R); the static balance of a passive vehicle, restoring
moment = cable moment (a physical law, solved by scipy); and the done-when figure of the issue, |φ|, |θ| ≤ 1°
with compensation, against the same run without it.
"""

from pathlib import Path

import numpy as np
import pytest
import scipy.optimize as so

from rovctl.errors import InputError
from rovctl.mission.scenario import load_scenario
from rovctl.mission.simulate import run
from rovctl.studies.controllability import cable_wrench
from rovctl.vessel.model import VesselModel
from rovctl.vessel.params import load_vessel
from rovctl.vessel.plant import Plant
from rovctl.world.tether_force import (AppliedTetherForce, TetherFeedForward, TetherForceConfig, load_cell_rng,
                                       tether_force_step_function)

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "bluerov2_tether_pull.toml"
MODEL = ROOT / "models" / "bluerov2_heavy.toml"
R_ATT = [-0.20, 0.0, -0.10]


def _config(**kw):
    d = {"direction_ned": [-1.0, 1.0, -1.0], "magnitude": 20.0, "attachment": R_ATT}
    d.update(kw)
    return TetherForceConfig.from_dict(d)


def test_wrench_at_rest_by_hand():
    # level, heading north: f_b = F = 20/√3 (−1, 1, −1); r × f by hand with r = (−0.2, 0, −0.1):
    # K = y f_z − z f_y = 0.1·a, M = z f_x − x f_z = 0.1·a − 0.2·a, N = x f_y − y f_x = −0.2·a, a = 20/√3.
    a = 20.0 / np.sqrt(3.0)
    expected = [-a, a, -a, 0.1 * a, -0.1 * a, -0.2 * a]
    _, tau, f = tether_force_step_function(_config())(0.0, np.zeros(6), 0.01)
    # exact arithmetic up to rounding of a dozen products: 1e-12 N
    np.testing.assert_allclose(np.array(tau).ravel(), expected, atol=1e-12)
    np.testing.assert_allclose(np.array(f).ravel(), [-a, a, -a], atol=1e-12)


def test_wrench_matches_controllability_cable_wrench():
    # a second implementation of [Rᵀ F; r × Rᵀ F] (numpy, the model's numeric R): rounding only, 1e-12
    fn = tether_force_step_function(_config())
    rng = np.random.default_rng(5)
    F = 20.0 * np.array([-1.0, 1.0, -1.0]) / np.sqrt(3.0)
    for _ in range(20):
        eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-1.2, 1.2, 2), rng.uniform(-np.pi, np.pi, 1)])
        _, tau, _ = fn(3.0, eta, 0.01)
        np.testing.assert_allclose(np.array(tau).ravel(), cable_wrench(eta, F, R_ATT), atol=1e-12)


def test_step_and_ramp_profiles():
    # |F(t)| = 0 before onset, magnitude·(t − t_on)/T_ramp on the ramp, magnitude after (exact to rounding)
    step = _config(onset=2.0)
    ramp = _config(onset=2.0, ramp_time=4.0)
    for t, m_step, m_ramp in ((0.0, 0.0, 0.0), (1.99, 0.0, 0.0), (2.0, 20.0, 0.0), (3.0, 20.0, 5.0),
                              (5.0, 20.0, 15.0), (9.0, 20.0, 20.0)):
        assert np.linalg.norm(step.force_ned(t)) == pytest.approx(m_step, abs=1e-12)
        assert np.linalg.norm(ramp.force_ned(t)) == pytest.approx(m_ramp, abs=1e-12)
    # the runtime object's clock: the step due at 2 s acts from the substep starting at 200 × 0.01 s
    obj = AppliedTetherForce(step, np.zeros(6))
    mags = [np.linalg.norm(obj.step(0.01, np.zeros(6))[:3]) for _ in range(202)]
    assert mags[199] == 0.0 and mags[200] == pytest.approx(20.0, abs=1e-12)
    assert obj.t == pytest.approx(2.02, abs=1e-12)


def test_load_cell_feed_forward_cancels_the_wrench():
    # noise-free: τ + τ_ff = τ (the pull's wrench is cancelled exactly); the thrust form through T_W⁺
    # reproduces it to the pseudo-inverse's rounding when T has full rank (BlueROV2: rank 6)
    from rovctl.vessel.thrusters import thrust_configuration

    tau_ext = np.array(cable_wrench([0, 0, 5, 0.1, -0.05, 0.3], [-8.0, 9.0, -12.0], R_ATT))
    ff = TetherFeedForward(R_ATT, 0.0, load_cell_rng(1))
    out = ff.command(np.zeros(6), tau_ext, "tau")
    np.testing.assert_allclose(out, -tau_ext, atol=1e-12)
    T = thrust_configuration(load_vessel(MODEL))
    u = ff.command(np.zeros(8), tau_ext, "thrust", T, np.zeros(8, bool))
    np.testing.assert_allclose(T @ u, -tau_ext, atol=1e-10)
    # seeded noise: the same seed gives the same readings
    a = TetherFeedForward(R_ATT, 0.5, load_cell_rng(7)).measure(tau_ext)
    b = TetherFeedForward(R_ATT, 0.5, load_cell_rng(7)).measure(tau_ext)
    assert np.array_equal(a, b) and not np.allclose(a, tau_ext[:3])


def test_passive_roll_pitch_is_the_static_balance():
    # No roll/pitch control: the plant (extended BlueROV2 model, nominal θ) under the pull, with the pull's
    # translational force, its yaw moment and the net buoyancy cancelled and a rate damping on p, q (none of
    # which moves a static equilibrium), settles where restoring moment = cable moment. Reference: scipy's
    # root of g_K,M(η) = (r × Rᵀ F)_K,M with model.equilibrium_force and controllability.cable_wrench.
    params = load_vessel(MODEL)
    model = VesselModel(params, "extended")
    cfg = _config()
    tether = AppliedTetherForce(cfg, np.zeros(6))
    x0 = np.array([0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    plant = Plant(model, model.theta_nominal, x0, 0.01, 0.05, native=False)
    c = np.array([20.0, 20.0, 20.0, 1.5, 1.5, 1.5])  # N·s/m, N·m·s/rad: ζ ≈ 1 in roll and pitch
    for _ in range(300):  # 15 s
        x = plant.x
        tau_c = cable_wrench(x[:6], cfg.force_ned(0.0), R_ATT)
        g = model.equilibrium_force(x[:6])
        tau = -c * x[6:]
        tau[[0, 1, 2, 5]] += g[[0, 1, 2, 5]] - tau_c[[0, 1, 2, 5]]
        plant.step(0.05, tau, coupled=lambda h, xs: tether.step(h, xs[:6], xs[6:]))
    x = plant.x
    psi = x[5]

    def balance(a):
        eta = np.array([0, 0, 5.0, a[0], a[1], psi])
        return (model.equilibrium_force(eta) - cable_wrench(eta, cfg.force_ned(0.0), R_ATT))[3:5]

    ref = so.fsolve(balance, [0.3, -0.3], xtol=1e-13)
    assert np.max(np.abs(balance(ref))) < 1e-9
    # the pull tilts the passive vehicle by tens of degrees (1.15 N·m against 1.32 N·m of restoring)
    assert np.degrees(abs(ref[0])) > 10.0 and np.degrees(abs(ref[1])) > 5.0
    # settled to 1e-4 rad: the residual of the ζ ≈ 1 decay after 15 s (≈ 25 time constants 1/ω) and the
    # held-per-period cancellation of the translational pull (a drift of mm/s, no moment)
    np.testing.assert_allclose(x[3:5], ref, atol=1e-4)
    assert np.max(np.abs(x[9:11])) < 1e-4


def test_feed_forward_holds_roll_and_pitch_within_one_degree():
    # The done-when: 20 N step pull at the attachment point (t = 10 s), BlueROV2 with ±30 % plant
    # errors, |φ|, |θ| ≤ 1° from the TRUE state with the load-cell feed-forward (measured 0.61°, 0.74°).
    # Without compensation (ŵ frozen, no feed-forward) the same run tilts by ≈ 3°: the check can fail.
    over = {"scenario": {"duration": 13.0}}
    s = load_scenario(SCENARIO, overrides=over)
    res = run(s, native=False)
    assert res.metrics["engine"] == "python"
    c, d = res.columns, res.data
    f = d[:, c.index("tau_ext_X"):c.index("tau_ext_Z") + 1]
    assert np.linalg.norm(f[-1]) == pytest.approx(20.0, rel=1e-9)  # the pull acted (body-frame force)
    phi, theta = np.degrees(d[:, c.index("phi")]), np.degrees(d[:, c.index("theta")])
    assert np.max(np.abs(phi)) <= 1.0 and np.max(np.abs(theta)) <= 1.0

    off = load_scenario(SCENARIO, overrides={**over, "controller": {"feed_forward": "none",
                                                                    "mrac": {"Gamma": {"w": 0.0}}}})
    r0 = run(off, native=False)
    i, j = r0.columns.index("phi"), r0.columns.index("theta")
    assert np.degrees(np.max(np.abs(r0.data[:, i]))) > 1.5 and np.degrees(np.max(np.abs(r0.data[:, j]))) > 1.5


def test_bad_tether_input(tmp_path):
    with pytest.raises(InputError, match="plant.umbilical"):
        load_scenario(SCENARIO, overrides={"plant": {"umbilical": "spring"}})
    with pytest.raises(InputError, match="tether_force.direction_ned"):
        load_scenario(SCENARIO, overrides={"tether_force": {"direction_ned": [0.0, 0.0, 0.0]}})
    p = tmp_path / "no_tether.toml"
    text = SCENARIO.read_text(encoding="utf-8")
    start = text.index("[tether_force]")
    end = text.index("[controller]")
    p.write_text(text[:start] + text[end:], encoding="utf-8")
    with pytest.raises(InputError, match="controller.feed_forward"):
        load_scenario(p, overrides={"scenario": {"model": str(MODEL)},
                                    "controller": {"nmpc": {"config": str(ROOT / "mpc" / "default.toml")}}})
