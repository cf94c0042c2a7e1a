"""The BlueROV2 Heavy from published data: vessel file, T200 chart thrusters, the failure rule, the CLI.

References (../shared/reference/bluerov2-heavy-notes.md): von Benzon et al. 2022 ([P], J. Mar. Sci. Eng. 10,
1898) Table A1 and Table 4, the notes' configuration matrix (§2, β₃ = 3π/2), Blue Robotics' T200 chart
([BR19], notes §3) and the thruster dynamics K(s) of [P] eq. (19).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize as so
import scipy.signal as sg

from rovctl import load_vessel
from rovctl.cli import main
from rovctl.errors import InputError
from rovctl.vessel.model import VesselModel
from rovctl.vessel.params import parse_vessel, read_vessel_document
from rovctl.vessel.thrusters import (
    command_to_force,
    dofs_actuated,
    first_sway_loss,
    force_bounds,
    force_to_command,
    independent_dofs,
    sway_lost,
    thrust_configuration,
    thruster_step_function,
)

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ROOT / "models" / "bluerov2_heavy.toml"
SYMMETRIC = ROOT / "models" / "bluerov2_heavy_symmetric.toml"
sys.path.insert(0, str(Path(__file__).parent))
from conftest import STATES, restoring_vector, write_log

# the notes' T (§2): [P] with β₃ = 3π/2 and the symmetric positions, rows X Y Z K M N, columns T1 … T8
T_NOTES = np.array([
    [0.7071, 0.7071, -0.7071, -0.7071, 0, 0, 0, 0],
    [-0.7071, 0.7071, -0.7071, 0.7071, 0, 0, 0, 0],
    [0, 0, 0, 0, -1.0, -1.0, -1.0, -1.0],
    [0.0601, -0.0601, 0.0601, -0.0601, -0.2180, 0.2180, -0.2180, 0.2180],
    [0.0601, 0.0601, -0.0601, -0.0601, 0.1200, 0.1200, -0.1200, -0.1200],
    [-0.1888, 0.1888, 0.1888, -0.1888, 0, 0, 0, 0],
])



def t_from_table_a1() -> np.ndarray:
    """[P] Table A1's geometry with β₃ = 3π/2 (notes §2): T1–T4 at (±0.156, ±0.111, 0.085) with
    ε = J3(β)(1/√2, −1/√2, 0), β = (0, π/2, 3π/2, π); T5–T8 at (±0.120, ±0.218, 0) with ε = (0, 0, −1);
    column [ε; r × ε] (Fossen 2011 §11.2.1)."""
    def J3(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    e0 = np.array([1, -1, 0]) / np.sqrt(2)
    r = [(0.156, 0.111, 0.085), (0.156, -0.111, 0.085), (-0.156, 0.111, 0.085), (-0.156, -0.111, 0.085),
         (0.120, 0.218, 0), (0.120, -0.218, 0), (-0.120, 0.218, 0), (-0.120, -0.218, 0)]
    eps = [J3(b) @ e0 for b in (0, np.pi / 2, 3 * np.pi / 2, np.pi)] + [np.array([0, 0, -1.0])] * 4
    return np.column_stack([np.r_[e, np.cross(ri, e)] for ri, e in zip(r, eps)])


T_A1 = t_from_table_a1()

# the notes' T200 table (§3, [BR19]): PWM µs → thrust N at 12 V and 16 V
CHART_PWM = np.array([1100, 1150, 1200, 1250, 1300, 1350, 1400, 1450, 1460, 1480, 1500, 1520, 1540, 1550, 1600,
                      1650, 1700, 1750, 1800, 1850, 1900], float)
CHART_12V = np.array([-28.5, -23.9, -19.1, -14.3, -10.0, -6.4, -3.1, -0.6, -0.4, 0, 0, 0, 0.4, 0.8, 3.9, 7.9, 12.5,
                      18.0, 24.2, 30.6, 36.4])
CHART_16V = np.array([-39.9, -34.2, -26.6, -20.1, -14.1, -9.1, -4.7, -1.1, -0.7, 0, 0, 0, 0.8, 1.4, 5.9, 11.4,
                      17.9, 25.6, 33.5, 43.6, 51.4])


@pytest.fixture(scope="module")
def heavy():
    return load_vessel(HEAVY)


@pytest.fixture(scope="module")
def symmetric():
    return load_vessel(SYMMETRIC)


def _at_voltage(volts: float):
    doc = read_vessel_document(HEAVY)
    doc["propulsion"] = dict(doc["propulsion"], voltage=volts)
    return parse_vessel(doc, str(HEAVY))


# --------------------------------------------------------------------------------------------
# the vessel file


def test_T_has_rank_6_and_matches_the_notes(heavy):
    T = thrust_configuration(heavy)
    # the file takes the ArduSub direction of a positive command (−ε of [P], notes §2 "Which sign to use"),
    # so each column is the notes' column negated; the table is printed to 4 decimals (rounding ≤ 5e-5)
    np.testing.assert_allclose(T, -T_NOTES, atol=1e-4)
    np.testing.assert_allclose(T_A1, T_NOTES, atol=1e-4)  # the notes' table is Table A1's geometry, rounded
    np.testing.assert_allclose(T, -T_A1, atol=1e-8)  # the file's 8-digit directions
    s = np.linalg.svd(T, compute_uv=False)
    assert np.linalg.matrix_rank(T) == 6
    np.testing.assert_allclose(s, [2.0000, 1.4198, 1.4195, 0.4343, 0.3776, 0.2391], atol=1e-4)  # notes §2
    assert s[0] / s[-1] == pytest.approx(8.36, abs=0.005)  # condition number, notes §2 (2 decimals)
    assert independent_dofs(T) == ("surge", "sway", "heave", "roll", "pitch", "yaw")


def test_mass_restoring_and_the_left_out_thesis_items(heavy):
    # [P] Table A1: m, I (CAD), added mass (magnitudes): M = M_RB + M_A on the diagonal, nothing else
    m, inertia = 13.5, np.array([0.26, 0.23, 0.37])
    added = np.array([6.36, 7.12, 18.68, 0.189, 0.135, 0.222])
    np.testing.assert_allclose(heavy.M, np.diag(np.r_[m, m, m, inertia] + added), rtol=0, atol=1e-12)
    np.testing.assert_allclose(heavy.M_A_diagonal, added, atol=0)
    # W = m g, B = ρ g ∇ with [P]'s g = 9.82, ρ = 1000, ∇ = 0.0134: W − B = 0.98 N (notes §1)
    assert heavy.W == pytest.approx(m * 9.82, abs=1e-9)
    assert heavy.B == pytest.approx(1000 * 9.82 * 0.0134, abs=1e-9)
    assert heavy.W - heavy.B == pytest.approx(0.98, abs=0.005)
    np.testing.assert_allclose(heavy.r_b - heavy.r_g, [0, 0, -0.01], atol=0)  # CB 1 cm above the CG
    # Minerva's thesis-only items are absent from the file and therefore zero
    doc = read_vessel_document(HEAVY)
    assert "cable" not in doc and "disturbance" not in doc
    assert not heavy.K_cd.any() and not heavy.w.any()


def test_extended_form_is_fossens_model_with_no_special_case(heavy):
    """The extended model's inverse dynamics against Fossen's equations written here in numpy:
    M ν̇ + C_RB(ν)ν + C_A(ν)ν + D(ν)ν + g(η) (Fossen 2011 §3.3 C_RB with r_g = 0, eq. 6.43 C_A for a
    diagonal M_A; g(η) from the weight and buoyancy vectors, conftest.restoring_vector)."""

    def S(a):
        return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])

    m = 13.5
    I_b = np.diag([0.26, 0.23, 0.37])
    A = np.array([6.36, 7.12, 18.68, 0.189, 0.135, 0.222])
    model = VesselModel(heavy, "extended")
    rng = np.random.default_rng(14)
    for _ in range(5):
        eta = np.r_[rng.normal(size=3), rng.uniform(-0.5, 0.5, 3)]
        nu, a = rng.normal(scale=0.5, size=6), rng.normal(size=6)
        v1, v2 = nu[:3], nu[3:]
        C_RB = np.block([[np.zeros((3, 3)), -m * S(v1)], [-m * S(v1), -S(I_b @ v2)]])
        C_A = np.block([[np.zeros((3, 3)), -S(A[:3] * v1)], [-S(A[:3] * v1), -S(A[3:] * v2)]])
        D = heavy.D_l + heavy.D_q * np.abs(nu)
        tau = heavy.M @ a + C_RB @ nu + C_A @ nu + D * nu + restoring_vector(heavy, eta[3], eta[4])
        got = np.array(model.inverse_dynamics(eta, nu, a)).ravel()
        np.testing.assert_allclose(got, tau, rtol=1e-12, atol=1e-12)  # the same sums: rounding only


def test_first_order_lag_has_the_mean_delay_of_K_s(heavy):
    # [P] eq. (19); the file's first-order τ_c is K(s)'s mean delay ∫(1 − step) dt, here from scipy's step response
    K = sg.TransferFunction([6136, 108700], [1, 89, 9258, 108700])
    t = np.linspace(0, 1.5, 15001)  # the slowest pole, −13.2 /s, has decayed to e^−20 by 1.5 s
    _, y = sg.step(K, T=t)
    delay = np.trapezoid(1 - y, t)
    for thr in heavy.thrusters:
        assert thr.time_constant == pytest.approx(delay, rel=2e-3)  # the file rounds 0.02872 s to 0.0287 s


# --------------------------------------------------------------------------------------------
# the T200 chart


@pytest.mark.parametrize("volts, ref", [(12.0, CHART_12V), (16.0, CHART_16V)])
def test_chart_reproduces_the_measured_table(volts, ref):
    p = _at_voltage(volts)
    # every row of the notes' table, including the dead band's 1480–1520 µs (exact: the knots are the table's)
    np.testing.assert_allclose(command_to_force(p, CHART_PWM), ref, atol=1e-12)
    lo, hi = force_bounds(p)
    assert lo[0] == ref[0] and hi[0] == ref[-1]
    # asymmetry: reverse ≈ 78 % of forward (notes §3: −28.5/36.4, −39.9/51.4)
    assert -lo[0] / hi[0] == pytest.approx(0.78, abs=0.005)


def test_chart_dead_band_and_the_inverse(heavy):
    ch = heavy.thrust_chart
    assert ch.dead_band == (1472.0, 1528.0)  # [BR19] 16 V, notes §3
    inside = np.linspace(1472, 1528, 57)
    assert not np.any(command_to_force(heavy, inside))
    # the smallest force either way needs the dead-band edge; zero is the neutral command
    np.testing.assert_allclose(force_to_command(heavy, [-1e-3, 0.0, 1e-3]), [1472, 1500, 1528], atol=0.1)
    # the command reproduces any force within the bounds: the inverse of a piecewise-linear map on each side
    u = np.random.default_rng(3).uniform(ch.thrust[0], ch.thrust[-1], 500)
    np.testing.assert_allclose(command_to_force(heavy, force_to_command(heavy, u)), u, rtol=0, atol=1e-9)


def test_casadi_interpolant_chain_agrees_with_numpy_and_compiles(heavy):
    """The thruster chain's Function (ca.interpolant) against np.interp on the notes' table, in the CasADi VM
    and as generated C (so the allocation, NMPC and compiled engine can embed the map)."""
    from rovctl.vessel.codegen import NativeFunction, compile_functions

    n = len(heavy.thrusters)
    f = thruster_step_function(heavy, 0.05, time_constant=np.zeros(n))  # no lag: the chart alone
    native = NativeFunction(compile_functions([f], "rovctl_test_t200"), f)
    rng = np.random.default_rng(8)
    for _ in range(20):
        u_cmd = rng.uniform(-45, 55, n)  # beyond both ends too: the chart saturates
        failed = (rng.uniform(size=n) < 0.2).astype(float)
        _, tau, u, pwm = (np.array(v).ravel() for v in f(np.zeros(n), u_cmd, failed))
        ref_u = np.where(failed > 0, 0.0, np.clip(u_cmd, -39.9, 51.4))
        np.testing.assert_allclose(u, ref_u, atol=1e-9)  # the inverse reproduces u up to rounding
        # PWM back through the notes' table gives the force (the table is linear between its 50 µs rows only
        # outside 1450–1550 µs, where the file adds the exact dead-band edges, so compare there)
        out = (pwm < 1450) | (pwm > 1550)
        np.testing.assert_allclose(np.interp(pwm[out], CHART_PWM, CHART_16V), ref_u[out], atol=1e-9)
        assert np.all(pwm[failed > 0] == 1500.0)  # a failed thruster gets the neutral command
        np.testing.assert_allclose(tau, -T_NOTES @ ref_u, atol=1e-3 * 52)  # T to 1e-4 times |u| ≤ 51.4 N
        for a, b in zip(native(np.zeros(n), u_cmd, failed), (_, tau, u, pwm)):
            np.testing.assert_allclose(np.array(a).ravel(), b, rtol=1e-12, atol=1e-9)  # C vs VM: rounding


# --------------------------------------------------------------------------------------------
# Table 4 of [P]: steady maximum speeds with the ±30 N thrusters


def _steady_by_simulation(p, tau_demand, duration=20.0, dt=0.02):
    """The thesis-form model through the allocation (pinv) and the thruster chain (K(s) lag, ±30 N),
    RK4, held demand, to steady state. (The extended form has the same equilibrium — C(ν)ν = 0 for motion
    along one axis — but at full surge or sway the Munk moment outweighs the 1.3 N·m/rad of restoring
    and the open-loop vehicle pitches or rolls away, so its steady state needs an attitude controller.)"""
    import casadi as ca

    from rovctl.control.allocation import make_allocator
    from rovctl.vessel.integrators import many_steps, rk4_step

    n = len(p.thrusters)
    u_cmd = make_allocator(p, "pinv").allocate(tau_demand).u
    plant = rk4_step(VesselModel(p, "thesis").dynamics, dt, 2)
    chain = thruster_step_function(p, dt)
    x, ul, uc = ca.SX.sym("x", 12), ca.SX.sym("u_lag", n), ca.SX.sym("u_cmd", n)
    ul_next, tau, _, _ = chain(ul, uc, ca.DM.zeros(n))
    step = ca.Function("step", [ca.vertcat(x, ul), uc], [ca.vertcat(plant(x, tau), ul_next)])
    steps = round(duration / dt)
    z = np.array(many_steps(step, steps)(np.zeros(12 + n), np.tile(u_cmd[:, None], (1, steps))))[:, -1]
    return z[6:12]


def test_steady_speeds_of_table_4(symmetric):
    from rovctl.studies.controllability import pure_authority

    p = symmetric
    T = thrust_configuration(p)
    lo, hi = force_bounds(p)
    WB = p.W - p.B
    paper = {0: 0.73, 1: 0.63, 2: 0.71}  # [P] Table 4 as quoted by the issue, m/s
    for j, capacity in ((0, 84.85), (1, 84.85), (2, 120.0)):  # 30 N · Σ|row| (notes §2)
        t_min, t_max = pure_authority(T, lo, hi, np.eye(6)[j])
        assert t_max == pytest.approx(capacity, abs=0.01) and t_min == pytest.approx(-capacity, abs=0.01)  # LP
        # method 1: the scalar balance D_l v + D_q v|v| = F (heave: + W − B, the vehicle is 0.98 N heavy)
        bias = WB if j == 2 else 0.0
        v_root = so.brentq(lambda v, j=j, f=t_max + bias: p.D_l[j] * v + p.D_q[j] * v * abs(v) - f, 0, 5,
                           xtol=1e-14)
        # method 2: the 6-DOF model through allocation, thruster lag and limits, run to steady state
        nu = _steady_by_simulation(p, t_max * np.eye(6)[j])
        assert nu[j] == pytest.approx(v_root, rel=1e-6)  # RK4 at the equilibrium: only round-off remains
        assert v_root == pytest.approx(paper[j], rel=0.02)  # the 2 %
        # the extended form has the same balance: τ = D(ν)ν + g(η) there, C(ν)ν = 0 (g(0) = −(W − B) in Z)
        nu_eq = np.zeros(6)
        nu_eq[j] = v_root
        tau = np.array(VesselModel(p, "extended").inverse_dynamics(np.zeros(6), nu_eq, np.zeros(6))).ravel()
        np.testing.assert_allclose(tau, np.eye(6)[j] * (t_max + bias) - WB * np.eye(6)[2], atol=1e-9)
    # heaving up against the 0.98 N of weight: 0.709 m/s (notes §4), also within 2 % of 0.71
    v_up = so.brentq(lambda v: p.D_l[2] * v + p.D_q[2] * v * v - 120.0 + WB, 0, 5)
    assert v_up == pytest.approx(0.71, rel=0.02)


# --------------------------------------------------------------------------------------------
# "which DOFs does this vessel actuate, with these thrusters failed": a property of T


def test_failure_rule_from_T(heavy):
    from rovctl.control.allocation import make_allocator
    from rovctl.studies.controllability import actuation, pure_authority

    T = thrust_configuration(heavy)
    names = heavy.thruster_names
    alloc = make_allocator(heavy, "pinv")
    for i, name in enumerate(names):  # any single failure: still rank 6, reallocated exactly
        mask = np.eye(len(names), dtype=bool)[i]
        assert dofs_actuated(T, mask, range(6)) == (True, [])
        assert not sway_lost(T, mask)
        alloc.set_failed([name])
        res = alloc.allocate([20, -10, 15, 1, 1, 2])
        np.testing.assert_allclose(res.tau_achieved, [20, -10, 15, 1, 1, 2], atol=1e-9)
        assert res.u[i] == 0.0
    # T1 and T4 push along one diagonal, T2 and T3 along the other: without T1 and T4 sway goes with the
    # diagonal, surge, heave and yaw stay — the switch to integral LOS, by the same rule as Minerva's
    pair = ["T1_front_starboard_horizontal", "T4_rear_port_horizontal"]
    mask = np.isin(names, pair)
    assert sway_lost(T, mask) and first_sway_loss(heavy, pair) == 1
    # a second method, the LPs of the attainable demand within the bounds: no pure sway (nor pure surge: the
    # two left push X = Y), but surge and yaw with sway, roll and pitch left free
    lo, hi = force_bounds(heavy, pair)
    assert actuation(heavy, pair).authority["sway"] == (0.0, 0.0)
    assert pure_authority(T, lo, hi, np.eye(6)[0], free=(1, 3, 4))[1] > 50  # 2 × 51.4 N × 0.7071 = 72.7 N
    assert pure_authority(T, lo, hi, np.eye(6)[5], free=(1, 3, 4))[1] > 10

    minerva = load_vessel(ROOT / "models" / "minerva.toml")
    Tm = thrust_configuration(minerva)
    lost = {n: sway_lost(Tm, np.array(minerva.thruster_names) == n) for n in minerva.thruster_names}
    assert lost["lateral"] and not lost["vertical_1"] and not lost["vertical_2"]
    auv = load_vessel(ROOT / "models" / "minerva_no_lateral.toml")  # built without sway: nothing to lose
    assert not sway_lost(thrust_configuration(auv), np.zeros(4, bool))


def test_default_dof_weights_come_from_T(heavy):
    """The allocator's default DOF weights follow from what T actuates: all six on the BlueROV2 (rank 6), so
    its QP weighs a pitch demand like the others; Minerva's unactuated pitch keeps 0.01 (its allocation is
    unchanged, with and without the lateral thruster).

    Reference: the QP's closed form. With W = I, Q = SLACK_SCALE · I (all weights 1) and no bound active,
    min uᵀWu + (Tu − τ)ᵀQ(Tu − τ) has u = (W + TᵀQT)⁻¹TᵀQτ (Fossen 2011 §11.2.2, the weighted
    least-squares allocation with slack). The QP reproduces it to its solver's tolerance, 1e-8 N (measured
    2e-10); with pitch at 0.01 the two differ by ≈ 1e-2 N and the pitch residual is 100 times larger
    (5e-4 against 5e-6 N·m), so the check tells the weights apart.
    """
    from rovctl.control.allocation import (DEFAULT_DOF_WEIGHTS, SLACK_SCALE, default_dof_weights,
                                           make_allocator)

    T = thrust_configuration(heavy)
    np.testing.assert_array_equal(default_dof_weights(T), np.ones(6))
    tau = np.array([20.0, -10.0, 15.0, 1.0, 2.0, -1.5])
    res = make_allocator(heavy, "qp").allocate(tau)
    Q = SLACK_SCALE * np.eye(6)
    u = np.linalg.solve(np.eye(T.shape[1]) + T.T @ Q @ T, T.T @ Q @ tau)
    lo, hi = force_bounds(heavy)
    assert np.all((u > lo) & (u < hi))  # no bound active: the closed form is the QP's solution
    np.testing.assert_allclose(res.u, u, atol=1e-8)
    # the pitch residual is of the order of the other DOFs' (the slack's price is the same in all six)
    resid = np.abs(res.tau_achieved - tau)
    assert resid[4] < 2 * np.max(np.delete(resid, 4))
    for name in ("minerva.toml", "minerva_no_lateral.toml"):
        Tm = thrust_configuration(load_vessel(ROOT / "models" / name))
        np.testing.assert_array_equal(default_dof_weights(Tm), DEFAULT_DOF_WEIGHTS)


# --------------------------------------------------------------------------------------------
# the CLI with --model models/bluerov2_heavy.toml


@pytest.fixture(scope="module")
def pwm_log(tmp_path_factory, heavy):
    """A 20 s log of PWM commands (rpm_<thruster> columns): forces through the notes' table (np.interp),
    τ = −T_A1 u, states by RK4 of the thesis-form model (h = 0.01 s)."""
    from rovctl.vessel.integrators import many_steps, rk4_step

    dt, steps = 0.1, 200
    t = np.arange(steps + 1) * dt
    # attitude kept small: allocate a gentle τ and use its PWM (roll and pitch have only 1.3 N·m/rad restoring)
    tau_plan = np.column_stack([20 * np.sin(0.3 * t), 15 * np.cos(0.23 * t), 25 * np.sin(0.17 * t + 1),
                                0.2 * np.sin(0.5 * t), 0.2 * np.cos(0.4 * t), 3 * np.sin(0.35 * t)])
    pwm = force_to_command(heavy, tau_plan @ np.linalg.pinv(-T_A1).T)
    # between 1450 and 1550 µs the notes' 50 µs rows and the file's exact dead-band knots differ: commands
    # there go to neutral, so the reference mapping below is the measured table itself
    pwm = np.where((pwm > 1450) & (pwm < 1550), 1500.0, pwm)
    tau = np.interp(pwm, CHART_PWM, CHART_16V) @ (-T_A1).T
    step = rk4_step(VesselModel(heavy, "thesis").dynamics, dt, 10)
    x0 = np.array([0, 0, 5, 0, 0, 0.3, 0, 0, 0, 0, 0, 0.0])
    X = np.array(many_steps(step, steps)(x0, tau[:-1].T)).T
    X = np.vstack([x0, X])
    names = tuple(f"rpm_{n}" for n in heavy.thruster_names)
    return write_log(tmp_path_factory.mktemp("log") / "pwm.csv", ("t",) + names + STATES,
                     np.column_stack([t, pwm, X]))


def test_cli_tour_on_the_bluerov2(tmp_path, capsys, pwm_log):
    assert main(["thrusters", "--model", str(HEAVY), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["rank"] == 6 and rep["thrust_map"]["voltage"] == 16.0
    assert rep["u_min"] == [-39.9] * 8 and rep["u_max"] == [51.4] * 8
    assert main(["thrusters", "--model", str(SYMMETRIC)]) == 0
    text = capsys.readouterr().out
    assert "rank T = 6" in text and "heave 120.0" in text  # 30 N · Σ|row| (notes §2)

    assert main(["allocate", "--model", str(HEAVY), "--tau", "40,-20,30,1,2,3", "--json"]) == 0
    alloc = json.loads(capsys.readouterr().out)
    # QP slack O(‖Wu‖/(10⁶·w_j)): 1e-4 with DOF weight 1; pitch has the default weight 0.01 (Minerva's choice,
    # whose pitch is unattainable), so its slack is 100 times larger (2.4e-3 N·m here)
    err = np.abs(np.subtract(alloc["tau_achieved"], [40, -20, 30, 1, 2, 3]))
    assert np.all(err <= [1e-4, 1e-4, 1e-4, 1e-4, 5e-3, 1e-4]), err
    # the "rpm" of a chart thruster is its PWM command: the chart gives back the allocated force
    np.testing.assert_allclose(np.interp(alloc["rpm"], CHART_PWM, CHART_16V), alloc["u"], atol=0.05)

    assert main(["codegen", "--model", str(HEAVY), "--out", str(tmp_path / "c"), "--form", "extended"]) == 0
    capsys.readouterr()
    assert (tmp_path / "c" / "bluerov2_heavy.c").stat().st_size > 0
    theta = json.loads((tmp_path / "c" / "theta.json").read_text())
    nominal = dict(zip(theta["names"], theta["nominal"]))
    assert theta["form"] == "extended" and nominal["M_11"] == 13.5 + 6.36  # m + X_u̇, Table A1
    assert nominal["zgW_minus_zbB"] == pytest.approx(0.01 * 131.588)  # B·BG = 1.32 N·m (notes §1)

    assert main(["replay", str(pwm_log), "--model", str(HEAVY), "--out", str(tmp_path / "replay"), "--max-step",
                 "0.01"]) == 0
    capsys.readouterr()
    cmp = json.loads((tmp_path / "replay" / "comparison.json").read_text())
    assert cmp["input"] == "rpm" and cmp["free_run"]["diverged_at_s"] is None
    worst = max(v["rms"] for v in cmp["free_run"]["states"].values())
    assert worst < 1e-6  # the same RK4 at h = 0.01 s: the chart mapping of the PWM columns is the only difference


def test_identify_cli_on_the_bluerov2(tmp_path, capsys, pwm_log):
    assert main(["identify", str(pwm_log), "--model", str(HEAVY), "--out", str(tmp_path / "ident"), "--no-replay"]) == 0
    capsys.readouterr()
    ident = load_vessel(tmp_path / "ident" / "model.toml")
    assert ident.thrust_map == "chart" and ident.thrust_chart.voltage == 16.0
    res = json.loads((tmp_path / "ident" / "identification.json").read_text())
    assert max(res["holdout_nrmse"].values()) < 0.1  # noise-free log: the identified model predicts the holdout
    # Table A1's zero linear damping (Y_v, K_p, N_r) comes out slightly negative, zero within its standard
    # errors: written as 0 and named (a vessel's damping is dissipative), so the file loads
    zeroed = [n for n in res["method"]["vessel_file_notes"] if "written as 0" in n]
    assert zeroed and all(n.split(":")[0] in ident_names_zero_damping() for n in zeroed)


def ident_names_zero_damping():
    """The damping coefficients Table A1 gives as 0 (the θ names of the BlueROV2's zero D_l, D_q)."""
    p = load_vessel(HEAVY)
    return {f"D_l_{i + 1}" for i in range(6) if p.D_l[i] == 0} | {f"D_q_{i + 1}" for i in range(6) if p.D_q[i] == 0}


def test_a_significantly_negative_damping_estimate_is_not_written_as_zero():
    """Only an estimate within 3σ of zero is read as zero damping; one far below zero stays and the vessel
    check rejects the identified file with the parameter's name (a one-line InputError)."""
    from rovctl.errors import InputError
    from rovctl.studies.identify import identified_vessel_document, vessel_document
    from rovctl.vessel.model import VesselModel

    model = VesselModel(load_vessel(HEAVY), "extended")
    theta = np.array(model.theta_nominal, float)
    sigma = np.full(theta.size, 0.01)
    i = model.theta_index("D_l_2")
    theta[i] = -0.02  # 2σ below zero: zero
    doc, notes = identified_vessel_document(vessel_document(HEAVY), model, theta, std_error=sigma)
    assert doc["damping"]["D_l"][1] == 0.0 and any(n.startswith("D_l_2:") for n in notes)
    theta[i] = -0.05  # 5σ below zero: a real (unphysical) estimate, not rounded away
    with pytest.raises(InputError, match="D_l"):
        identified_vessel_document(vessel_document(HEAVY), model, theta, std_error=sigma)


@pytest.mark.parametrize("change, key, text", [
    (lambda d: d["propulsion"].pop("voltage"), "propulsion.voltage", "missing key"),
    (lambda d: d["propulsion"].update(voltage=14.0), "propulsion.voltage", "no [[thrust_charts]] entry at 14 V"),
    (lambda d: d["thrust_charts"][1]["thrust"].__setitem__(3, -30.0), "thrust_charts[1].thrust", "must not decrease"),
    (lambda d: d["thrust_charts"][1].update(neutral_us=1600.0), "thrust_charts[1].thrust", "0 at it"),
    (lambda d: d["thrust_charts"][0]["pwm_us"].pop(), "thrust_charts[0].thrust", "19 entries but thrust has 20"),
    (lambda d: d["thrusters"][0].update(h_forward=70.0), "thrusters.T1_front_starboard_horizontal.h_forward",
     "applies to thrust_map sqrt only"),
    (lambda d: d["propulsion"].update(thrust_map="linear"), "propulsion.force_max", "missing key"),
])
def test_bad_vessel_file_is_one_line_naming_the_key(change, key, text):
    import copy

    from rovctl.errors import InputError

    doc = copy.deepcopy(read_vessel_document(HEAVY))
    change(doc)
    with pytest.raises(InputError) as err:
        parse_vessel(doc, "bluerov2_heavy.toml")
    assert err.value.key == key and text in str(err.value) and "\n" not in str(err.value)


def test_lateral_failure_and_rpm_mapping_are_data_not_minerva_names():
    """`faults.lateral_failure_time` fails the thrusters that push along body y, found from the geometry
    (Minerva: its one lateral thruster); the BlueROV2, whose horizontal thrusters are vectored at 45°, has
    none, and the key is refused in one line naming it. The sea-trial bug is the data
    `faults.rpm_mapping = { lateral = "port" }`, checked against the vessel's thruster names."""
    from rovctl.mission.scenario import load_scenario

    minerva = load_scenario(ROOT / "scenarios" / "survey.toml", overrides={"faults": {"lateral_failure_time": 50.0}})
    assert minerva.faults.failures == (("lateral", 50.0),)
    with pytest.raises(InputError) as e:
        load_scenario(ROOT / "scenarios" / "bluerov2_survey.toml", overrides={"faults": {"lateral_failure_time": 5.0}})
    assert e.value.key == "faults.lateral_failure_time" and "no lateral thruster" in str(e.value)
    bug = load_scenario(ROOT / "scenarios" / "thesis_experiment_bug.toml")
    assert bug.faults.mapping() == {"lateral": "port"}
    with pytest.raises(InputError) as e:
        load_scenario(ROOT / "scenarios" / "bluerov2_survey.toml", overrides={"faults": {"rpm_mapping": {"lateral": "port"}}})
    assert e.value.key == "faults.rpm_mapping.lateral"
