"""Thrust allocation: QP against closed forms and a second solver, bounds, failures, the mapping bug."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from rovctl import load_vessel
from rovctl.control.allocation import (
    METHODS,
    SLACK_SCALE,
    AllocationConfig,
    make_allocator,
    weighted_pseudo_inverse,
)
from rovctl.cli import main
from rovctl.errors import InputError
from rovctl.io import write_csv

MODEL = Path(__file__).resolve().parents[1] / "models" / "minerva.toml"
PARAMS = load_vessel(MODEL)
NAMES = PARAMS.thruster_names


@pytest.fixture(scope="module")
def params():
    return PARAMS


def regularised_solution(T, w, q, tau):
    """argmin uᵀWu + (Tu − τ)ᵀQ(Tu − τ) without bounds: (W + TᵀQT)⁻¹ TᵀQ τ (normal equations)."""
    W, Q = np.diag(w), np.diag(q)
    return np.linalg.solve(W + T.T @ Q @ T, T.T @ Q @ tau)


def test_unconstrained_qp_equals_weighted_pseudo_inverse(params):
    rng = np.random.default_rng(3)
    for _ in range(20):
        w = rng.uniform(0.2, 5.0, 5)
        q = rng.uniform(0.05, 1.0, 6)
        qp = make_allocator(params, "qp", weights=w, dof_weights=q)
        pinv = make_allocator(params, "pinv", weights=w, dof_weights=q)
        T = qp.T
        # a small demand so that no bound is active: the QP is then unconstrained
        tau = rng.normal(size=6) * 5.0
        u_qp = qp.allocate(tau).u
        assert np.all(np.abs(u_qp) < 0.5 * np.minimum(-qp.u_min, qp.u_max))
        u_ref = regularised_solution(T, w, SLACK_SCALE * q, tau)
        # qrqp (active set, exact to its 1e-8 tolerance in units of σ ≥ 395 N) against the normal
        # equations: 1e-6 of the largest force
        np.testing.assert_allclose(u_qp, u_ref, rtol=0, atol=1e-6 * np.abs(u_ref).max())
        # a demand in range(T) (τ = T u*): T is injective, so the pseudo-inverse gives u*, and the
        # QP's minimiser is (W + TᵀQT)⁻¹TᵀQT u* = u* − (W + TᵀQT)⁻¹W u*, hence exactly
        # ‖u_qp − u*‖ ≤ w_max ‖u*‖ / (q_min σ_min(T)²), plus the solver's tolerance
        tau_r = T @ rng.uniform(-50, 50, 5)
        u_star = pinv.allocate(tau_r).u
        sigma_min = np.linalg.svd(T, compute_uv=False).min()
        bound = w.max() * np.linalg.norm(u_star) / (SLACK_SCALE * q.min() * sigma_min**2)
        assert np.linalg.norm(qp.allocate(tau_r).u - u_star) <= bound + 1e-6 * np.abs(u_star).max() * np.sqrt(5)
        # and for any τ the library's pinv is the Q/W → ∞ limit of the normal equations
        u_lim = regularised_solution(T, w, 1e12 * q, tau)
        np.testing.assert_allclose(pinv.allocate(tau).u, u_lim, rtol=0, atol=1e-6 * np.abs(u_lim).max())


def test_weighted_pinv_is_fossens_formula_for_full_row_rank(params):
    # Fossen (2011) eq. 11.32: T_w⁺ = W⁻¹Tᵀ(TW⁻¹Tᵀ)⁻¹ for a full-row-rank T (here 4 of the 6 rows)
    rng = np.random.default_rng(4)
    T = make_allocator(params, "pinv").T[[0, 1, 2, 5]]
    w = rng.uniform(0.5, 3.0, 5)
    Winv = np.diag(1 / w)
    ref = Winv @ T.T @ np.linalg.inv(T @ Winv @ T.T)
    ours = weighted_pseudo_inverse(T, w, np.ones(4))
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-12)


def test_saturating_qp_agrees_with_bounded_least_squares(params):
    # second method: the QP is the bounded least-squares problem ‖[Q½T; W½] u − [Q½τ; 0]‖² (BVLS)
    rng = np.random.default_rng(5)
    qp = make_allocator(params, "qp")
    pinv = make_allocator(params, "pinv")
    T = qp.T
    w, q = qp.weights, SLACK_SCALE * qp.dof_weights
    n_sat = 0
    for _ in range(30):
        tau = rng.normal(size=6) * 600.0
        r = qp.allocate(tau)
        A = np.vstack([np.sqrt(q)[:, None] * T, np.diag(np.sqrt(w))])
        b = np.concatenate([np.sqrt(q) * tau, np.zeros(5)])
        ref = lsq_linear(A, b, bounds=(qp.u_min, qp.u_max), method="bvls", tol=1e-14).x
        # two active-set methods; qrqp stops at a constraint violation of 1e-8 in units of
        # σ = max(|τ|, bounds) (≤ 2000 N here): 2e-5 N
        np.testing.assert_allclose(r.u, ref, rtol=0, atol=2e-5)
        n_sat += int(r.saturated.any())
        # optimality: the clipped pseudo-inverse is a feasible point of the same QP, so its cost is
        # never lower (up to the solver's relative tolerance)
        up = pinv.allocate(tau).u
        cost = lambda u: w @ u**2 + q @ (T @ u - tau) ** 2  # noqa: E731
        assert cost(r.u) <= cost(up) * (1 + 1e-6)
    assert n_sat > 10  # the demands do exercise the bounds


@settings(max_examples=60, deadline=None)
@given(
    method=st.sampled_from(METHODS),
    tau=st.lists(st.floats(-3000, 3000, allow_nan=False), min_size=6, max_size=6),
    weights=st.lists(st.floats(0.1, 10.0), min_size=5, max_size=5),
    failed=st.lists(st.sampled_from(NAMES), max_size=2, unique=True),
    rate=st.one_of(st.none(), st.floats(10.0, 2000.0)),
    u_prev=st.lists(st.floats(-1.0, 1.0), min_size=5, max_size=5),
)
def test_bounds_hold_for_every_call(method, tau, weights, failed, rate, u_prev):
    alloc = make_allocator(PARAMS, method, weights=weights, failed=failed, rate_limit=rate, dt=0.1)
    u_prev = np.asarray(u_prev) * 300.0
    r = alloc.allocate(tau, u_prev=u_prev)
    lo, hi = alloc.bounds(u_prev)
    assert np.all(r.u >= alloc.u_min) and np.all(r.u <= alloc.u_max)
    assert np.all(r.u >= lo) and np.all(r.u <= hi)
    for name in failed:
        assert r.u[NAMES.index(name)] == 0.0
    if rate is not None:
        # the rate box is clipped into the force bounds, so a failed thruster may jump to 0
        working = ~np.isin(np.array(NAMES), failed)
        step = np.abs(r.u - np.clip(u_prev, alloc.u_min, alloc.u_max))[working]
        assert np.all(step <= rate * 0.1 * (1 + 1e-12) + 1e-9)
    # τ_achieved = T u (correct mapping) and τ_unallocated = τ − τ_achieved, to rounding
    np.testing.assert_allclose(r.tau_achieved, alloc.T @ r.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.tau_unallocated, np.asarray(tau) - r.tau_achieved, rtol=0, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(
    frac=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5),
    failed=st.one_of(st.none(), st.sampled_from(NAMES)),
    method=st.sampled_from(("qp", "pinv")),
)
def test_attainable_tau_is_reproduced(frac, failed, method):
    failed = () if failed is None else (failed,)
    alloc = make_allocator(PARAMS, method, failed=failed)
    u0 = alloc.u_min + np.asarray(frac) * (alloc.u_max - alloc.u_min)
    tau = alloc.T @ u0
    r = alloc.allocate(tau)
    # the criterion: 1e-3 relative (the slack is ~1e-6 relative at Q/W = 1e6)
    assert np.linalg.norm(r.tau_unallocated) <= 1e-3 * max(np.linalg.norm(tau), 1.0)
    for name in failed:
        assert r.u[NAMES.index(name)] == 0.0


def test_failure_injected_mid_run(params):
    alloc = make_allocator(params, "qp")
    tau = np.array([100.0, 80.0, -150.0, 5.0, 0.0, 30.0])
    before = alloc.allocate(tau)
    i = NAMES.index("lateral")
    assert abs(before.u[i]) > 10.0
    alloc.set_failed(["lateral"])
    after = alloc.allocate(tau)
    assert after.u[i] == 0.0 and alloc.u_min[i] == 0.0 and alloc.u_max[i] == 0.0
    assert not after.saturated[i]  # a dead thruster is not "saturated"
    # without the lateral thruster, sway comes only from the ±10° aft thrusters (with yaw):
    # the demand is no longer met
    assert np.linalg.norm(after.tau_unallocated) > 1.0
    alloc.set_failed(())
    # repaired: the same Function with the same inputs (an all-zero failure mask), bit for bit
    np.testing.assert_array_equal(alloc.allocate(tau).u, before.u)


def test_thesis_method_is_the_inverse_of_T4_then_clipped(params):
    alloc = make_allocator(params, "thesis")
    a4, a5 = np.radians(-10), np.radians(10)
    T4 = np.array([
        [0, 0, np.cos(a4), np.cos(a5)],
        [1, 0, np.sin(a4), np.sin(a5)],
        [0, 2, 0, 0],
        [0.163, 0, -0.570 * np.sin(a4) + 0.30 * np.cos(a4), -0.570 * np.sin(a5) - 0.30 * np.cos(a5)],
    ])  # thesis §5.1.2
    tau = np.array([150.0, 40.0, -100.0, 20.0, -10.0, 25.0])
    v = np.linalg.solve(T4, tau[[0, 1, 2, 5]])
    r = alloc.allocate(tau)
    np.testing.assert_allclose(r.u, [v[0], v[1], v[1], v[2], v[3]], rtol=1e-12)
    # beyond the bounds each thruster is clipped on its own
    big = alloc.allocate([2000.0, 0, 0, 0, 0, 0])
    assert big.u[3] == pytest.approx(alloc.u_max[3]) and big.saturated[3] and big.saturated[4]


def own_mapping_offenders(alloc) -> list[str]:
    """Thrusters whose delivered force differs from the command: rpm from the allocator, force from
    the thruster's own coefficients in the model file (n = h·sign(u)·√|u|, notes on §5.1.3)."""
    offenders = []
    for i, t in enumerate(alloc.params.thrusters):
        F = 0.5 * min(-alloc.u_min[i], alloc.u_max[i])
        for sign in (1.0, -1.0):
            tau = alloc.T[:, i] * sign * F  # a demand this thruster alone meets
            r = alloc.allocate(tau)
            n = r.rpm[i]
            h = t.h_forward if n >= 0 else t.h_reverse
            delivered = np.sign(n) * (n / h) ** 2
            if abs(delivered - r.u[i]) > 1e-9 * F or abs(r.u_delivered[i] - delivered) > 1e-9 * F:
                offenders.append(t.name)
                break
    return offenders


@pytest.mark.parametrize("method", METHODS)
def test_every_thruster_uses_its_own_mapping(params, method):
    assert own_mapping_offenders(make_allocator(params, method)) == []


def test_mapping_check_catches_the_sea_trial_bug(params):
    # the check above must fail for any thruster given another's mapping with other coefficients
    for name in NAMES:
        for other in NAMES:
            a, b = params.thruster(name), params.thruster(other)
            if (a.h_forward, a.h_reverse) == (b.h_forward, b.h_reverse):
                continue
            alloc = make_allocator(params, "qp", mapping={name: other})
            assert own_mapping_offenders(alloc) == [name]
    # the thesis's bug, lateral with the port coefficients: ±100 N commanded give
    # (66·10/73)² = 81.74 N and −(98·10/73)² = −180.22 N (thesis §5.2: unequal forces)
    bug = make_allocator(params, "thesis", mapping={"lateral": "port"})
    i = NAMES.index("lateral")
    r = bug.allocate(bug.T[:, i] * 100.0)
    assert r.u[i] == pytest.approx(100.0, rel=1e-9)
    assert r.u_delivered[i] == pytest.approx((660 / 73) ** 2, rel=1e-9)
    r = bug.allocate(-bug.T[:, i] * 100.0)
    assert r.u_delivered[i] == pytest.approx(-((980 / 73) ** 2), rel=1e-9)


def test_qp_failure_falls_back_to_clipped_pinv(params):
    qp = make_allocator(params, "qp", max_iter=1)
    pinv = make_allocator(params, "pinv")
    tau = np.array([900.0, -300.0, 250.0, 40.0, 30.0, -120.0])
    r = qp.allocate(tau)
    assert r.fallback and r.status != "solved"
    np.testing.assert_allclose(r.u, pinv.allocate(tau).u, rtol=1e-12)


def test_rate_limited_sequence_converges(params):
    alloc = make_allocator(params, "qp", rate_limit=200.0, dt=0.1)
    tau = np.array([300.0, 100.0, -200.0, 0.0, 0.0, 50.0])
    target = make_allocator(params, "qp").allocate(tau).u
    u = np.zeros(5)
    alloc.allocate(np.zeros(6))
    for _ in range(40):
        r = alloc.allocate(tau)
        assert np.all(np.abs(r.u - u) <= 20.0 + 1e-9)  # 200 N/s · 0.1 s
        u = r.u
    np.testing.assert_allclose(u, target, atol=1e-3)


def test_allocation_does_not_depend_on_the_call_history(params):
    # the QP is solved afresh by the step Function every call (no warm start carried between calls):
    # an allocator that has seen other demands gives the same bits as a fresh one
    used = make_allocator(params, "qp")
    rng = np.random.default_rng(6)
    for _ in range(20):
        used.allocate(rng.normal(size=6) * 300)
        tau = rng.normal(size=6) * 300
        np.testing.assert_array_equal(used.allocate(tau).u, make_allocator(params, "qp").allocate(tau).u)


def test_config_from_dict(params):
    cfg = AllocationConfig.from_dict({"method": "pinv", "weights": {"lateral": 2.0}, "dof_weights": [1] * 6,
                                      "rate_limits": 500.0}, "scenario.toml")
    alloc = cfg.make(params)
    assert alloc.method == "pinv" and alloc.weights[0] == 2.0 and np.all(alloc.rate_limit == 500.0)
    with pytest.raises(InputError) as e:
        AllocationConfig.from_dict({"metod": "qp"}, "scenario.toml")
    assert e.value.source == "scenario.toml" and e.value.key == "allocation.metod"
    with pytest.raises(InputError) as e:
        AllocationConfig.from_dict({"method": "lp"}, "s.toml")
    assert e.value.key == "allocation.method"
    with pytest.raises(InputError) as e:
        AllocationConfig.from_dict({"weights": {"bow": 1.0}}, "s.toml").make(params)
    assert e.value.key == "allocation.weights.bow"
    with pytest.raises(InputError) as e:
        AllocationConfig.from_dict({"dof_weights": [1, 2, 3]}, "s.toml")
    assert e.value.key == "allocation.dof_weights"


def test_cli_allocate_json_and_csv(tmp_path, capsys):
    assert main(["allocate", "--model", str(MODEL), "--tau=100,50,-200,10,0,20", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["thrusters"] == list(NAMES)
    ref = make_allocator(PARAMS, "qp").allocate([100, 50, -200, 10, 0, 20])
    np.testing.assert_allclose(doc["u"], ref.u, atol=1e-6)  # same Function; JSON keeps 17 digits
    for k in ("rpm", "tau_achieved", "tau_unallocated", "saturated"):
        assert len(doc[k]) == (6 if k.startswith("tau") else 5)
    taus = np.array([[100, 0, 0, 0, 42, 0], [0, -50, 80, 0, 4, 10], [900, 0, 0, 0, 378, 0]], float)
    inp = write_csv(tmp_path / "in.csv", ["tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N"], taus)
    out = tmp_path / "out.csv"
    assert main(["allocate", "--model", str(MODEL), "--tau-csv", str(inp), "--out", str(out), "--failed", "lateral"]) == 0
    header = out.read_text().splitlines()[0].split(",")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (3, len(header))
    assert all(f"u_{n}" in header and f"rpm_{n}" in header for n in NAMES)
    np.testing.assert_array_equal(data[:, header.index("u_lateral")], 0.0)
    ach = data[:, [header.index(f"{c}_achieved") for c in ("tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N")]]
    una = data[:, [header.index(f"{c}_unallocated") for c in ("tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N")]]
    np.testing.assert_allclose(ach + una, taus, atol=1e-6)  # written with 10 significant digits
    # the first row is attainable without the lateral thruster (τ_M = 0.42 τ_X): reproduced
    assert np.abs(una[0]).max() < 1e-3 * 100


@pytest.mark.parametrize("argv, key", [
    (["--tau", "1,2,x,4,5,6"], "--tau"),
    (["--tau", "1,2,3"], "--tau"),
    (["--tau", "1,2,3,4,5,6", "--method", "lp"], "--method"),
    (["--tau", "1,2,3,4,5,6", "--failed", "bow"], "--failed"),
    (["--tau", "1,2,3,4,5,6", "--mapping", "lateral=bow"], "--mapping"),
])
def test_cli_allocate_bad_input_is_one_line(argv, key, capsys):
    assert main(["allocate", "--model", str(MODEL), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err and "Traceback" not in err


def test_allocation_study_writes_table_and_plots(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["allocation-study", "--model", str(MODEL), "--out", str(out), "--samples", "90", "--seed", "2",
                 "--grid", "5"]) == 0
    for f in ("summary.json", "demands.csv", "table.md", "slices.json", "attainable_slices.png"):
        assert (out / f).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    rows = {(r["failed"], r["method"]): r for r in summary["table"]}
    assert len(rows) == 6 * 3
    for failed in ["none", *NAMES]:
        # reference: attainability decided independently (T⁺τ within the bounds); the QP and the
        # pseudo-inverse reproduce every attainable demand, with and without a failure
        assert rows[(failed, "qp")]["exact_of_attainable"] == 1.0
        assert rows[(failed, "pinv")]["exact_of_attainable"] == 1.0
        assert rows[(failed, "qp")]["qp_fallbacks"] == 0
    # the thesis's T₄ serves X, Y, Z, N only: exact there on attainable demands with all thrusters
    assert rows[("none", "thesis")]["exact_4dof_of_attainable"] == 1.0
    # same seed, same numbers
    out2 = tmp_path / "study2"
    assert main(["allocation-study", "--model", str(MODEL), "--out", str(out2), "--samples", "90", "--seed", "2",
                 "--grid", "5"]) == 0
    assert (out2 / "table.md").read_text() == (out / "table.md").read_text()
    assert main(["allocation-study", "--model", str(MODEL), "--out", str(out2), "--samples", "1"]) == 2


def test_an_allocator_without_failures_allocates_as_the_full_one_with_all_thrusters_working():
    """``without_failures()`` keeps only the all-working set's closed forms (a run with no failure scheduled):
    for every demand — inside the box, binding bounds, beyond reach — and with a rate box it gives the
    bits the full Function (all 2ⁿ sets, the reference) gives with nothing failed, for Minerva and the
    BlueROV2 Heavy (8 thrusters: 256 sets); its generated C is a fraction of the full one's; and it refuses a
    failure instead of allocating with tables it does not hold."""
    from rovctl.control.allocation import make_allocator

    root = Path(__file__).resolve().parents[1] / "models"
    rng = np.random.default_rng(4)
    for vessel in ("minerva.toml", "bluerov2_heavy.toml"):
        params = load_vessel(root / vessel)
        full = make_allocator(params, "qp", dt=0.1).function
        alone = make_allocator(params, "qp", dt=0.1).without_failures()
        lean = alone.function
        n = len(params.thruster_names)
        zero, free = np.zeros(n), np.full(n, np.inf)
        for scale in (1.0, 50.0, 400.0, 5000.0):  # N, N·m: inside, binding, saturated, beyond reach
            for _ in range(25):
                tau = rng.standard_normal(6) * scale
                prev = rng.uniform(-20.0, 20.0, n)
                for du in (free, np.full(n, 5.0)):
                    a = [np.array(v).ravel() for v in full(tau, prev, zero, du)]
                    b = [np.array(v).ravel() for v in lean(tau, prev, zero, du)]
                    for x, y in zip(a, b):
                        np.testing.assert_array_equal(x, y)
        assert len(lean.serialize()) < 0.5 * len(full.serialize())  # the tables were most of it
        with pytest.raises(RuntimeError, match="without failures"):
            alone.set_failed((params.thruster_names[0],))
