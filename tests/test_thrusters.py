"""Thruster geometry, force bounds, the force↔rpm mapping, thruster dynamics, ``rovctl thrusters``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rovctl import load_vessel
from rovctl.cli import main
from rovctl.vessel.thrusters import (
    ThrusterDynamics,
    force_bounds,
    force_to_rpm,
    lumped_configuration,
    rpm_to_force,
    thrust_configuration,
)

MODEL = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"

# thesis §5.1.2 lever arms (m) and thruster angles
L_X1, L_Z1 = 0.163, -0.03
L_X4, L_Y4, L_Z4 = -0.570, -0.30, 0.42
L_X5, L_Y5, L_Z5 = -0.570, 0.30, 0.42
A4, A5 = np.radians(-10.0), np.radians(10.0)


@pytest.fixture(scope="module")
def params():
    return load_vessel(MODEL)


def thesis_columns():
    """The thesis's printed T(α) columns for lateral, port and starboard (§5.1.2)."""
    lateral = [0, 1, 0, -L_Z1, 0, L_X1]
    port = [np.cos(A4), np.sin(A4), 0, -L_Z4 * np.sin(A4), L_Z4 * np.cos(A4), L_X4 * np.sin(A4) - L_Y4 * np.cos(A4)]
    stbd = [np.cos(A5), np.sin(A5), 0, -L_Z5 * np.sin(A5), L_Z5 * np.cos(A5), L_X5 * np.sin(A5) - L_Y5 * np.cos(A5)]
    return np.array(lateral), np.array(port), np.array(stbd)


def test_columns_match_the_thesis_T(params):
    T = thrust_configuration(params)
    names = params.thruster_names
    lat, port, stbd = thesis_columns()
    # geometry r × d against the thesis's closed-form entries: only rounding differs
    np.testing.assert_allclose(T[:, names.index("lateral")], lat, atol=1e-12)
    np.testing.assert_allclose(T[:, names.index("port")], port, atol=1e-12)
    np.testing.assert_allclose(T[:, names.index("starboard")], stbd, atol=1e-12)


def test_vertical_columns_and_thesis_T4(params):
    T = thrust_configuration(params)
    names = params.thruster_names
    for name in ("vertical_1", "vertical_2"):
        x, y, _ = params.thruster(name).position
        # a force along +z at (x, y, 0): moment r × e_z = (y, −x, 0)
        np.testing.assert_allclose(T[:, names.index(name)], [0, 0, 1, y, -x, 0], atol=1e-15)
    L, T4 = lumped_configuration(params)
    lat, port, stbd = thesis_columns()
    rows = [0, 1, 2, 5]
    T4_thesis = np.column_stack([lat[rows], [0, 0, 2, 0], port[rows], stbd[rows]])
    # the thesis's T₄ printed in §5.1.2 (verticals lumped: heave entry 2)
    np.testing.assert_allclose(T4, T4_thesis, atol=1e-12)
    # the lumped vertical column carries −2·x_v in pitch (the pair at one x, the notes' reading)
    x_v = params.thruster("vertical_1").position[0]
    np.testing.assert_allclose((T @ L)[:, 1], [0, 0, 2, 0, -2 * x_v, 0], atol=1e-15)


def test_force_bounds_are_the_issue_figures(params):
    u_min, u_max = force_bounds(params)
    expect_max = {"lateral": 395, "vertical_1": 198, "vertical_2": 198, "port": 483, "starboard": 483}
    expect_min = {"lateral": -395, "vertical_1": -198, "vertical_2": -198, "port": -219, "starboard": -219}
    for i, n in enumerate(params.thruster_names):
        # the issue quotes the bounds to 3 figures: within 1 %
        assert u_max[i] == pytest.approx(expect_max[n], rel=0.01)
        assert u_min[i] == pytest.approx(expect_min[n], rel=0.01)
    # and each bound is where the mapping reaches the 1450 rpm limit (exact up to rounding)
    np.testing.assert_allclose(force_to_rpm(params, u_max, clip=False), 1450.0, rtol=1e-12)
    np.testing.assert_allclose(force_to_rpm(params, u_min, clip=False), -1450.0, rtol=1e-12)


def test_failed_bounds_are_zero(params):
    u_min, u_max = force_bounds(params, failed=["port"])
    i = params.thruster_names.index("port")
    assert u_min[i] == 0.0 and u_max[i] == 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=5, max_size=5))
def test_rpm_force_round_trip(frac):
    params = load_vessel(MODEL)
    u_min, u_max = force_bounds(params)
    f = np.asarray(frac)
    u = np.where(f >= 0, f * u_max, -f * u_min)
    rpm = force_to_rpm(params, u)
    # n = h sign(u) √|u| and its inverse: exact up to two roundings
    np.testing.assert_allclose(rpm_to_force(params, rpm), u, rtol=1e-12, atol=1e-9)
    h = np.array([[t.h_forward if v >= 0 else t.h_reverse for t, v in zip(params.thrusters, u)]])
    np.testing.assert_allclose(rpm, (h * np.sign(u) * np.sqrt(np.abs(u))).ravel(), rtol=1e-12)


def test_reverse_is_weaker_than_forward_for_port(params):
    # the asymmetric coefficients (66 forward, 98 reverse): at 1000 rpm the ratio of forces is (98/66)²
    i = params.thruster_names.index("port")
    rpm = np.zeros(5)
    rpm[i] = 1000.0
    fwd = rpm_to_force(params, rpm)[i]
    rev = -rpm_to_force(params, -rpm)[i]
    assert fwd / rev == pytest.approx((98 / 66) ** 2, rel=1e-12)


def test_thruster_dynamics_off_by_default_passes_through(params):
    dyn = ThrusterDynamics(params)
    assert not dyn.active
    cmd = np.array([10.0, -20.0, 30.0, 400.0, -100.0])
    np.testing.assert_array_equal(dyn.step(0.1, cmd), cmd)


def test_first_order_lag_matches_exponential(params):
    tc = 0.5
    dyn = ThrusterDynamics(params, time_constant=[tc] * 5)
    cmd = np.full(5, 100.0)
    t = 0.0
    for _ in range(10):
        u = dyn.step(0.05, cmd)
        t += 0.05
    # zero-order-hold exact discretisation of τ u̇ = u_cmd − u: u(t) = u_cmd (1 − e^(−t/τ))
    np.testing.assert_allclose(u, 100.0 * (1 - np.exp(-t / tc)), rtol=1e-12)


def test_rate_limit_caps_the_slope(params):
    dyn = ThrusterDynamics(params, rate_limit=[50.0] * 5)
    u = dyn.step(0.1, np.full(5, 100.0))
    # 50 N/s for 0.1 s: 5 N, exactly
    np.testing.assert_allclose(u, 5.0, rtol=1e-12)


def test_cli_thrusters_json(params, capsys):
    assert main(["thrusters", "--model", str(MODEL), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["thrusters"] == list(params.thruster_names)
    T = np.array(doc["T"])
    lat, port, stbd = thesis_columns()
    names = doc["thrusters"]
    # the done-when check: the thesis columns and the force bounds within 1 %
    np.testing.assert_allclose(T[:, names.index("lateral")], lat, rtol=0.01, atol=1e-12)
    np.testing.assert_allclose(T[:, names.index("port")], port, rtol=0.01, atol=1e-12)
    np.testing.assert_allclose(T[:, names.index("starboard")], stbd, rtol=0.01, atol=1e-12)
    np.testing.assert_allclose(doc["u_max"], [395, 198, 198, 483, 483], rtol=0.01)
    np.testing.assert_allclose(doc["u_min"], [-395, -198, -198, -219, -219], rtol=0.01)
    assert doc["rank"] == 5
    assert set(doc["independent"]) == {"sway", "roll", "yaw"}
    assert doc["modes"]["roll"]["period_natural_s"] > 0 and doc["modes"]["pitch"]["zeta"] > 0


def test_cli_thrusters_text_and_bad_input(capsys):
    assert main(["thrusters", "--model", str(MODEL)]) == 0
    out = capsys.readouterr().out
    assert "rank T = 5" in out and "roll" in out
    assert main(["thrusters", "--model", str(MODEL), "--cable-force", "1,2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--cable-force" in err


def test_dof_capacity_is_each_thruster_at_its_larger_bound_summed(params):
    """``dof_capacity`` against the sum written as loops over the thrusters (Σ_j |T_ij| max(|u_min,j|, |u_max,j|)),
    and never below what a DOF can reach alone (``dof_reach``, the sign-aware bound it majorises)."""
    from rovctl.control.baseline import dof_reach
    from rovctl.vessel.thrusters import dof_capacity

    T = thrust_configuration(params)
    u_min, u_max = force_bounds(params)
    loops = [sum(abs(T[i, j]) * max(abs(u_min[j]), abs(u_max[j])) for j in range(T.shape[1])) for i in range(6)]
    cap = dof_capacity(T, u_min, u_max)
    np.testing.assert_allclose(cap, loops, rtol=1e-15, atol=0)
    lo, hi = dof_reach(T, u_min, u_max)
    assert np.all(cap >= np.maximum(np.abs(lo), np.abs(hi)) - 1e-12)
