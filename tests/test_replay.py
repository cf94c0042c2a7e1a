"""Replay of logs through the model, against an independent scipy integration of the same log."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import STATES, TAUS, integrate_zoh_scipy, random_times, write_log
from rovctl import InputError
from rovctl.plotting import plot_dof_panels
from rovctl.studies.replay import compare, parse_x0, replay_log, write_replay

#: Minerva's thrusters (models/minerva.toml), the rpm columns of a rovctl log
RPM_NAMES = ("lateral", "vertical_1", "vertical_2", "port", "starboard")


def test_replay_matches_scipy_on_60s_excitation(excitation_log, model):
    """The issue's "done when": a 60 s all-DOF multi-sine log with random sample intervals
    (0.02–0.15 s), replayed from its first row, reproduces the independent DOP853 integration
    (rtol = atol = 1e-12, numpy model) to 1e-3 m and 1e-4 rad.

    RK4 with substeps ≤ 0.01 s has a global error of order 1e-8 here, so we also require 1e-6:
    a regression to, say, a wrong hold (first-order in the interval) would fail by orders of
    magnitude, while the done-when bounds alone would not catch a 1e-4 drift in position.
    """
    path, t, tau, X_ref = excitation_log
    res = replay_log(path, model)
    assert res.X.shape == (t.size, 12)
    np.testing.assert_array_equal(res.t, t)
    err = np.abs(res.X - X_ref)
    assert err[:, 0:3].max() < 1e-3 and err[:, 3:6].max() < 1e-4  # m, rad (issue #2)
    assert err.max() < 1e-6
    # every DOF was excited (otherwise the comparison would be a weak test)
    assert np.all(X_ref[:, 6:].std(axis=0) > 0.02)
    assert res.info["input"] == "tau" and res.info["x0_from"] == "first row"


def test_written_files(excitation_log, model, tmp_path):
    path, t, _, X_ref = excitation_log
    res = replay_log(path, model)
    out = tmp_path / "run"
    paths = write_replay(res, out)
    assert sorted(p.name for p in out.iterdir()) == ["comparison.json", "replay.csv", "replay.png", "replay_error.png"]
    with open(paths["csv"]) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", *STATES]
    table = np.array(rows[1:], dtype=float)
    # written with 12 significant digits
    np.testing.assert_allclose(table[:, 0], t, rtol=1e-11)
    np.testing.assert_allclose(table[:, 1:], res.X, rtol=1e-11, atol=1e-12)
    doc = json.loads(paths["json"].read_text())
    assert set(doc["free_run"]["states"]) == set(STATES)
    assert doc["k_step_ahead"] is None and doc["reset_every"] is None  # not asked for: null, by name
    doc["states"] = doc["free_run"]["states"]
    # the comparison recomputed from its definition (module docstring) with the simulated states
    # and the log; ψ never nears ±π here, so no wrapping is involved. The errors are ~1e-9, below
    # the CSV's 12-digit rounding of x ≈ 10 m, so they are recomputed from res.X, not the file.
    for j, s in enumerate(STATES):
        e = res.X[:, j] - X_ref[:, j]
        rms = np.sqrt(np.mean(e**2))
        assert doc["states"][s]["rms"] == pytest.approx(rms, rel=1e-9)  # same arithmetic; the log is written with repr()
        assert doc["states"][s]["max"] == pytest.approx(np.abs(e).max(), rel=1e-9)
        span = X_ref[:, j].max() - X_ref[:, j].min()
        assert doc["states"][s]["nrmse"] == pytest.approx(doc["states"][s]["rms"] / span, rel=1e-12)
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_comparison_numbers_hand_worked():
    # e = [1, −1, 1, −1] → rms 1, max 1; logged spans 0 … 4 → nrmse 0.25; ψ error 2π − 0.1 wraps to −0.1
    X = np.zeros((4, 12))
    X[:, 0] = [1.0, 1.0, 3.0, 3.0]
    X[:, 5] = 2 * np.pi - 0.1
    c = compare(X, {"x": np.array([0.0, 2.0, 2.0, 4.0]), "psi": np.zeros(4)})
    assert c["x"] == {"rms": 1.0, "max": 1.0, "nrmse": 0.25}
    assert c["psi"]["max"] == pytest.approx(0.1, rel=1e-12)
    assert np.isnan(c["psi"]["nrmse"])  # constant logged state: undefined, written as null


def test_hover_log_stays_put(model, tmp_path):
    # τ equal to the equilibrium force K_cd(η − η_cd) + g(η) − w holds the vehicle still: the exact
    # solution is x(t) = x0 (rounding accumulates over 1000 RK4 substeps: ~1e-12)
    eta0 = np.array([10.0, -5.0, 20.0, 0.05, -0.02, 0.7])
    t = random_times(10.0, 0.05, 0.2, seed=2)
    tau = np.tile(model.equilibrium_force(eta0), (t.size, 1))
    path = write_log(tmp_path / "hover.csv", ("t",) + TAUS, np.column_stack([t, tau]))
    res = replay_log(path, model, x0=np.concatenate([eta0, np.zeros(6)]))
    np.testing.assert_allclose(res.X, np.tile(np.concatenate([eta0, np.zeros(6)]), (t.size, 1)), atol=1e-11)
    assert res.comparison == {} and res.info["x0_from"] == "argument"


def test_rpm_log_equals_tau_log(model, params, tmp_path, thesis_numpy):
    """A log of shaft speeds gives the same replay as the equivalent τ log, where τ is worked out
    here from the geometry ([d; r × d] per thruster) and u = sign(n)(n/h)² (minerva-notes §5.1.3)."""
    t = random_times(20.0, 0.05, 0.2, seed=4)
    rng = np.random.default_rng(5)
    rpm = np.column_stack([900 * np.sin(2 * np.pi * f * t + ph) for f, ph in zip([0.05, 0.08, 0.11, 0.07, 0.09],
                                                                                  rng.uniform(0, 6, 5))])
    u = np.empty_like(rpm)
    T = np.empty((6, len(params.thrusters)))
    for i, th in enumerate(params.thrusters):
        h = np.where(rpm[:, i] >= 0, th.h_forward, th.h_reverse)
        u[:, i] = np.sign(rpm[:, i]) * (rpm[:, i] / h) ** 2
        T[:, i] = np.concatenate([th.direction, np.cross(th.position, th.direction)])
    tau = u @ T.T
    x0 = np.array([0, 0, 5, 0, 0, 0.2, 0, 0, 0, 0, 0, 0.0])
    names = tuple(f"rpm_{n}" for n in params.thruster_names)
    p_rpm = write_log(tmp_path / "rpm.csv", ("t",) + names, np.column_stack([t, rpm]))
    res = replay_log(p_rpm, model, x0=x0)
    assert res.info["input"] == "rpm"
    np.testing.assert_allclose(res.tau, tau, rtol=1e-12, atol=1e-10)
    X_ref = integrate_zoh_scipy(thesis_numpy.rhs, x0, t, tau, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(res.X, X_ref, atol=1e-6)  # RK4 at h ≤ 0.01 s: ~1e-8


def test_table_input_and_explicit_kind(model, params):
    # a mapping of columns works like a file; with both input forms present, --input picks one
    t = np.linspace(0, 1, 11)
    cols = {"t": t, **{c: np.full(11, 10.0) for c in TAUS},
            **{f"rpm_{n}": np.zeros(11) for n in params.thruster_names}}
    x0 = np.zeros(12)
    a = replay_log(cols, model, x0=x0)
    b = replay_log(cols, model, x0=x0, inputs="rpm")
    assert a.info["input"] == "tau" and b.info["input"] == "rpm"
    assert np.all(b.tau == 0) and np.all(a.tau == 10.0)


def test_max_step_controls_accuracy(excitation_log, model):
    # larger substeps, larger error: RK4's h⁴ law, between 0.01 s and 0.04 s a factor ≈ 256
    path, _, _, X_ref = excitation_log
    e1 = np.abs(replay_log(path, model, max_step=0.01).X - X_ref).max()
    e4 = np.abs(replay_log(path, model, max_step=0.04).X - X_ref).max()
    assert e4 > 30 * e1  # well below 256 to allow for the intervals not being multiples of h


def test_parse_x0():
    np.testing.assert_array_equal(parse_x0("1,2,3,0,0,0.5, 0,0,0,0,0,0"), [1, 2, 3, 0, 0, 0.5, 0, 0, 0, 0, 0, 0])
    with pytest.raises(InputError, match="--x0: must have 12 values"):
        parse_x0("1,2,3")
    with pytest.raises(InputError, match="--x0: must be 12 comma-separated numbers"):
        parse_x0("1,2,3,a,0,0,0,0,0,0,0,0")
    with pytest.raises(InputError, match="finite"):
        parse_x0("1,2,3,nan,0,0,0,0,0,0,0,0")


# --------------------------------------------------------------------------------------------
# bad logs (library level; the CLI's exit codes are in test_cli.py)


def _log(tmp_path, columns, data, name="bad.csv"):
    return write_log(tmp_path / name, columns, data)


def _good(n=5):
    t = np.arange(n) * 0.1
    return np.column_stack([t, np.ones((n, 6)), np.zeros((n, 12))])


BAD_LOGS = {
    "missing tau column": (lambda d: (("t",) + TAUS[:4] + TAUS[5:] + STATES, np.delete(d, 5, axis=1)),
                           r"column 'tau_M': missing column"),
    "missing t": (lambda d: (("time",) + TAUS + STATES, d), r"column 't': missing column"),
    # a rovctl log of generalised forces has rpm columns too, all NaN: a lost tau column is named, not the rpm's NaN
    "missing tau column beside empty rpm columns": (
        lambda d: (("t",) + TAUS[1:] + tuple(f"rpm_{n}" for n in RPM_NAMES) + STATES,
                   np.column_stack([d[:, :1], d[:, 2:7], np.full((len(d), len(RPM_NAMES)), np.nan), d[:, 7:]])),
        r"column 'tau_X': missing column"),
    "non-increasing t": (lambda d: (("t",) + TAUS + STATES, np.vstack([d[:3], d[2:3], d[3:]])),
                         r"row 5: t = 0.2 s does not increase"),
    "NaN in input": (lambda d: (("t",) + TAUS + STATES, _with(d, 3, 2, np.nan)), r"row 5: column 'tau_Y' is nan"),
    "NaN in a state": (lambda d: (("t",) + TAUS + STATES, _with(d, 1, 7 + 5, np.nan)), r"row 3: column 'psi'"),
    "one row": (lambda d: (("t",) + TAUS + STATES, d[:1]), "at least two rows"),
}


def _with(d, i, j, v):
    d = d.copy()
    d[i, j] = v
    return d


@pytest.mark.parametrize("case", list(BAD_LOGS))
def test_bad_log(tmp_path, model, case):
    make, pattern = BAD_LOGS[case]
    cols, data = make(_good())
    path = _log(tmp_path, cols, data)
    with pytest.raises(InputError, match=pattern) as exc:
        replay_log(path, model)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_no_initial_state(tmp_path, model):
    path = _log(tmp_path, ("t",) + TAUS + STATES[:6], _good()[:, :13])
    with pytest.raises(InputError, match=r"column 'u'.*no initial state.*--x0"):
        replay_log(path, model)


@pytest.mark.parametrize("content, pattern", [
    (b"", "empty file"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", "not a text CSV"),
    (b"just some words\nand more words\n", "not a CSV file with a header row"),
    (b"t,tau_X\n", "no data rows"),
])
def test_empty_or_not_csv(tmp_path, model, content, pattern):
    path = tmp_path / "log.csv"
    path.write_bytes(content)
    with pytest.raises(InputError, match=pattern):
        replay_log(path, model)


@pytest.mark.parametrize("max_step", [0.0, -1.0, float("nan")])
def test_bad_max_step(excitation_log, model, max_step):
    with pytest.raises(InputError, match="--max-step"):
        replay_log(excitation_log[0], model, max_step=max_step)


def test_plot_helper_accepts_own_time_axes(tmp_path):
    t = np.linspace(0, 1, 20)
    X = np.zeros((20, 12))
    logged = np.full((5, 12), np.nan)
    logged[:, 0] = 1.0  # only x logged: the other panels draw only the first series
    path = plot_dof_panels(t, {"sim": X, "log": (t[::4], logged)}, tmp_path / "p.png", "test")
    assert path.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="series must be"):
        plot_dof_panels(t, {"bad": X[:, :6]}, tmp_path / "q.png")
    assert not (tmp_path / "q.png").exists()



# --------------------------------------------------------------------------------------------
# free run, k-step-ahead prediction, periodic re-initialisation (issue 15 item 2)


def test_k_step_ahead_against_scipy(excitation_log, model, thesis_numpy):
    """Each k-step-ahead prediction is the log's state integrated ``horizon`` seconds with the held
    inputs: recomputed here, for a few starts, by scipy DOP853 on the numpy model (a second method
    and a second model implementation). The log's own states are that same DOP853 solution, so the
    prediction error is RK4's: ≲ 1e-8 over 5 s, required below 1e-6 (a wrong hold or a wrong end row
    would be off by far more, see test_replay_matches_scipy_on_60s_excitation)."""
    path, t, tau, X_ref = excitation_log
    res = replay_log(path, model, horizon=5.0, stride=7)
    k = res.k_step_ahead
    t_end, X_pred, t_start = res.prediction
    starts = np.flatnonzero(np.isin(t, t_start))
    assert k["stride"] == 7 and np.array_equal(starts, np.arange(0, starts[-1] + 1, 7))
    ends = np.searchsorted(t, t_end)
    # the end row is the first sample at or after t_i + 5 s
    assert np.all(t[ends] >= t_start + 5.0 - 1e-9) and np.all(t[ends - 1] < t_start + 5.0)
    for i in (0, len(starts) // 2, len(starts) - 1):
        a, b = starts[i], ends[i]
        X_sp = integrate_zoh_scipy(thesis_numpy.rhs, X_ref[a], t[a:b + 1], tau[a:b + 1], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(X_pred[i], X_sp[-1], atol=1e-6)
    assert max(c["max"] for c in k["states"].values()) < 1e-6
    assert k["predictions"] == starts.size and k["diverged_at_s"] is None


def test_reset_every_against_segments(excitation_log, model):
    """Re-initialising every 10 s equals replaying each 10 s piece of the log on its own from its
    first logged state (the same integrator, so to the last few bits: 1e-12), and at a reset row the
    state reported is the one the segment arrived with, not the logged one it restarts from."""
    path, t, tau, X_ref = excitation_log
    res = replay_log(path, model, reset_every=10.0)
    r = res.reset_every
    resets = [0]
    while np.any(t >= t[resets[-1]] + 10.0 - 1e-9):
        resets.append(int(np.flatnonzero(t >= t[resets[-1]] + 10.0 - 1e-9)[0]))
    assert r["resets"] == len(resets) and r["period_s"] == 10.0
    bounds = resets + [t.size - 1]
    for a, b in zip(bounds[:-1], bounds[1:]):
        cols = {"t": t[a:b + 1], **{c: tau[a:b + 1, j] for j, c in enumerate(TAUS)},
                **{s: X_ref[a:b + 1, j] for j, s in enumerate(STATES)}}
        seg = replay_log(cols, model)
        np.testing.assert_allclose(res.X_reset[a:b + 1][1:], seg.X[1:], rtol=0, atol=1e-12)
    # the comparison is of the rows as reported (reset rows included, with their arrival state)
    e = res.X_reset[:, 0] - X_ref[:, 0]
    assert r["states"]["x"]["max"] == pytest.approx(np.abs(e).max(), rel=1e-12)
    assert np.abs(e[resets[1:]]).max() > 0  # a reset row's error is not zeroed


def test_reset_and_horizon_need_the_full_state(tmp_path, model):
    path = write_log(tmp_path / "part.csv", ("t",) + TAUS + STATES[:6], _good()[:, :13])
    for kw, key in (({"horizon": 0.2}, "--horizon"), ({"reset_every": 0.2}, "--reset-every")):
        with pytest.raises(InputError, match=r"column 'u'.*re-initialises from the logged state") as err:
            replay_log(path, model, x0=np.zeros(12), **kw)
        assert key in str(err.value)  # the error names the option that needs the state
    path = write_log(tmp_path / "full.csv", ("t",) + TAUS + STATES, _good())
    with pytest.raises(InputError, match=r"--horizon.*longer than the log"):
        replay_log(path, model, horizon=5.0)
    for kw, key in (({"horizon": -1}, "--horizon"), ({"reset_every": float("nan")}, "--reset-every"),
                    ({"horizon": 0.1, "stride": 1.5}, "--stride")):
        with pytest.raises(InputError, match=key):
            replay_log(path, model, **kw)


def test_free_run_divergence_is_reported_not_raised(tmp_path, model):
    """RK4 with 0.5 s steps is unstable on the quadratic heave damping at ≈ 4 m/s (λ ≈ 2·578·4.2/405
    ≈ 12 s⁻¹, hλ ≈ 6 > 2.8, RK4's stability bound): the free run under 10⁴ N of heave force leaves
    the floats, and says when (diverged_at_s) instead of raising; re-initialised before every step
    from the logged rest state, every single step stays finite, so that run compares every row."""
    t = np.arange(0, 30.0, 0.5)
    tau = np.zeros((t.size, 6))
    tau[:, 2] = 1e4
    path = write_log(tmp_path / "wild.csv", ("t",) + TAUS + STATES, np.column_stack([t, tau, np.zeros((t.size, 12))]))
    res = replay_log(path, model, max_step=0.5, reset_every=0.5)
    assert res.info["diverged_at_s"] is not None and 0 < res.info["diverged_at_s"] < 30
    assert res.reset_every["diverged_at_s"] is None and res.reset_every["compared"] == t.size
    assert np.all(np.isfinite(res.X_reset))


def test_replay_figure_units_match_run_plots(excitation_log, model):
    """replay.png uses the run plots' units (rovctl.mission.report: rad, rad/s, "name [unit]")."""
    from rovctl.mission import report
    from rovctl.plotting import dof_panels_figure

    path, t, _, X_ref = excitation_log
    fig = dof_panels_figure(t, {"logged": X_ref})
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "psi [rad]" in labels and "r [rad/s]" in labels and "x [m]" in labels
    assert report._UNITS_ETA[5] == "rad" and report._UNITS_NU[5] == "rad/s"
    # the data are drawn as they are (no degree conversion): ψ's line is the logged ψ in rad
    ax = fig.axes[5 * 2]  # state j is drawn in row j % 6, column j // 6 of the 6 × 2 grid
    assert ax.get_ylabel() == "psi [rad]"
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), X_ref[:, 5])


# the thesis mission's own log: written by the run folder's writer, replayed over all 976 s


@pytest.fixture(scope="module")
def thesis_log(tmp_path_factory):
    """``rovctl run scenarios/thesis_simulation.toml`` (compiled engine, ≈ 5 s with a warm cache)
    written to a run folder by the same writer as the CLI's; the replay's 31 columns read back."""
    from conftest import ROOT
    from rovctl.mission.results import write_run
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run

    result = run(load_scenario(ROOT / "scenarios" / "thesis_simulation.toml"))
    out = write_run(result, tmp_path_factory.mktemp("thesis") / "run", plots=False)
    path = out / "timeseries.csv"
    with path.open() as fh:
        header = fh.readline().strip().split(",")
    assert header[:31] == ["t", *STATES, *[f"{s}_d" for s in STATES], *TAUS]
    # only the columns a replay uses are parsed (the file has 107): the numbers are the file's
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(31))
    return header[:31], data, result


def test_thesis_log_replays_with_reset_every_60s(thesis_log, model):
    """Issue 15: the full thesis mission (976 s) replayed from its own log with the state
    re-initialised every 60 s reproduces the logged positions to 1e-3 m. The log's digits are exact
    (float64 round trip: the file's numbers equal the run's), so what is left is the rounding of two
    evaluations of the same RK4 (the compiled engine's and the replay's) grown by at most e² over
    60 s (heave's unstable pole of the thesis model, K_cd < 0: ≈ 1/30 s⁻¹): 1e-9 m is required,
    six orders inside the issue's bound. The free run over the same log is reported beside it: there
    the same rounding grows for 976 s (e^32) to centimetres in z."""
    cols, data, result = thesis_log
    np.testing.assert_array_equal(data, result.data[:, :31])  # exact digits: the written log is the run
    res = replay_log((cols, data), model, reset_every=60.0)
    r = res.reset_every
    assert r["resets"] == 17 and r["diverged_at_s"] is None  # 976 s / 60 s
    pos = max(r["states"][s]["max"] for s in ("x", "y", "z"))
    assert pos <= 1e-3  # the bound, m
    assert pos <= 1e-9  # see the docstring
    # the free run is honest about the unstable model: far worse than the reset run, in z
    assert res.comparison["z"]["max"] > 1e3 * r["states"]["z"]["max"]


def test_panel_legend_does_not_cover_the_title():
    """The identification and replay figures carry a long title and a legend: drawn, their boxes
    do not intersect (the legend used to sit on the title's line, over its end)."""
    from rovctl.plotting import dof_panels_figure

    t = np.linspace(0, 1, 5)
    X = np.zeros((5, 12))
    title = "identification from timeseries.csv: free simulation over the hold-out, a long title"
    fig = dof_panels_figure(t, {"identified model, free simulation": X, "logged": X}, title)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box_title = fig._suptitle.get_window_extent(renderer)
    box_legend = fig.legends[0].get_window_extent(renderer)
    assert not box_title.overlaps(box_legend)
    for ax in fig.axes:  # nor any panel
        assert not ax.get_window_extent(renderer).overlaps(box_legend)


def test_comparison_json_names_the_three_figures(tmp_path, model):
    """comparison.json carries free_run, k_step_ahead and reset_every by name, each with the
    figures replay_log computed (the same numbers, read back), and the CSVs of both extras."""
    t = np.arange(0, 3.0, 0.1)
    rng = np.random.default_rng(3)
    d = np.column_stack([t, rng.normal(0, 20, (t.size, 6)), np.zeros((t.size, 12))])
    d[:, 7 + 2] = 5.0  # z = 5 m logged
    path = write_log(tmp_path / "log.csv", ("t",) + TAUS + STATES, d)
    res = replay_log(path, model, horizon=0.5, reset_every=1.0)
    paths = write_replay(res, tmp_path / "out")
    doc = json.loads(paths["json"].read_text())
    assert set(doc) >= {"free_run", "k_step_ahead", "reset_every", "definition"}
    assert set(doc["definition"]) >= {"free_run", "k_step_ahead", "reset_every"}
    assert doc["k_step_ahead"]["horizon_s"] == 0.5 and doc["k_step_ahead"]["stride"] == 1  # short log: every sample
    assert doc["k_step_ahead"]["predictions"] == int(np.sum(t + 0.5 <= t[-1] + 1e-9))
    assert doc["reset_every"]["resets"] == 3  # t = 0, 1, 2 s
    for name, ref in (("free_run", res.comparison), ("k_step_ahead", res.k_step_ahead["states"]),
                      ("reset_every", res.reset_every["states"])):
        assert doc[name]["states"]["z"]["max"] == pytest.approx(ref["z"]["max"], rel=1e-15)
    table = np.loadtxt(paths["k_step_csv"], delimiter=",", skiprows=1)
    np.testing.assert_array_equal(table[:, 2:], res.prediction[1])  # exact digits
    header = paths["csv"].read_text().splitlines()[0].split(",")
    assert header[13:] == [f"{s}_reset" for s in STATES]


def test_a_stray_tau_column_beside_complete_rpm_columns_reads_the_rpm(model, params):
    """inputs="auto": a log with every thruster's rpm, finite, and one stray force column is read as rpm (the
    force set is incomplete, the rpm set is whole); with the rpm columns empty (NaN, as a generalised-force log
    has them) the missing force column is named instead (BAD_LOGS)."""
    t = np.linspace(0, 1, 11)
    rpm = {f"rpm_{n}": np.full(11, 300.0) for n in params.thruster_names}
    x0 = np.zeros(12)
    stray = replay_log({"t": t, "tau_N": np.full(11, 5.0), **rpm}, model, x0=x0)
    assert stray.info["input"] == "rpm"
    np.testing.assert_array_equal(stray.tau, replay_log({"t": t, **rpm}, model, x0=x0).tau)
    with pytest.raises(InputError, match=r"column 'tau_X': missing column"):
        replay_log({"t": t, "tau_N": np.full(11, 5.0), **{c: np.full(11, np.nan) for c in rpm}}, model, x0=x0)
