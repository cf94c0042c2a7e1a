"""Issue 15, "A newcomer's path": every finding of the README tour, reproduced and checked.

Each test reproduces one finding and checks it against an independent reference (the README's own
words, a count computed here from the inputs, the file on disk, matplotlib's drawn artists).
"""

from __future__ import annotations

import json
import math
import re
import shlex
import time

import numpy as np
import pytest

from conftest import ROOT
from rovctl.cli import main
from rovctl.mission.scenario import load_scenario

SURVEY = ROOT / "scenarios" / "survey.toml"
THESIS = ROOT / "scenarios" / "thesis_simulation.toml"
README = (ROOT / "README.md").read_text()

# --------------------------------------------------------------------------------------------
# reusing a saved θ̂: paths typed on the command line are read from where the user stands


def _theta_file(path, model):
    from rovctl.io import dump_toml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_toml({"theta": model.theta_dict()}))
    return path


def test_set_path_resolves_from_the_working_directory(tmp_path, monkeypatch, model):
    """`--set controller.mrac.theta_hat_init=results/theta.toml` (the tour's saved θ̂) names the file
    below the folder the user is in, not below scenarios/; a path written in a scenario file stays
    relative to that file."""
    from rovctl.commands.run import parse_overrides

    work = tmp_path / "work"
    theta = _theta_file(work / "results" / "theta.toml", model)
    monkeypatch.chdir(work)
    s = load_scenario(THESIS, overrides=parse_overrides(["controller.mrac.theta_hat_init=results/theta.toml"]))
    assert s.mrac.theta_hat_init == str(theta.absolute())
    # the scenario's own relative path (model = "../models/minerva.toml") is still the file's
    assert (ROOT / "models" / "minerva.toml").samefile(s.model_path)
    # the same key typed in a scenario file: relative to that file, wherever the user stands
    there = tmp_path / "elsewhere"
    _theta_file(there / "theta.toml", model)
    raw = THESIS.read_text().replace('model = "../models/minerva.toml"',
                                     f'model = "{(ROOT / "models" / "minerva.toml").as_posix()}"')
    assert raw != THESIS.read_text()
    raw2 = re.sub(r'(?m)^theta_hat_init = .*$', 'theta_hat_init = "theta.toml"', raw)
    assert raw2 != raw
    (there / "s.toml").write_text(raw2)
    s2 = load_scenario(there / "s.toml")
    assert s2.mrac.theta_hat_init == str((there / "theta.toml").absolute())
    # from Python the same: `set=` values are typed where the user stands
    from rovctl.mission.scenario import dotted_overrides

    s3 = load_scenario(THESIS, overrides=dotted_overrides({"controller.mrac.theta_hat_init": "results/theta.toml"}))
    assert s3.mrac.theta_hat_init == str(theta.absolute())


def test_set_path_missing_names_the_key(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["run", str(THESIS), "--out", str(tmp_path / "o"), "--no-plots",
                 "--set", "controller.mrac.theta_hat_init=results/theta.toml"])
    err = capsys.readouterr().err
    assert code == 2 and "controller.mrac.theta_hat_init" in err and "results/theta.toml" in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------
# `rovctl survey` from any folder, and the README's commands as written


def test_survey_default_from_any_folder(tmp_path, monkeypatch, capsys):
    """From a folder without scenarios/, `rovctl survey` finds its shipped default: a start below
    the seabed is refused naming that file (so it was found and read), exit 2, before any work."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    code = main(["survey", "--out", str(out), "--no-plots", "--set", "initial.eta=[-6.0,0.0,45.0,0.0,0.0,0.0]"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "survey.toml" in err and "initial.eta" in err and "below the seabed" in err
    assert not out.exists()
    from rovctl.commands.survey import shipped_file

    # the shipped default is the repository's scenarios/survey.toml, byte for byte, and its
    # relative model path holds there
    assert shipped_file("scenarios/survey.toml").read_bytes() == SURVEY.read_bytes()
    assert shipped_file("models/minerva.toml").read_bytes() == (ROOT / "models" / "minerva.toml").read_bytes()
    assert load_scenario(shipped_file("scenarios/survey.toml")).params.name == "minerva"


def _tour_lines():
    block = README.split("## A tour of the CLI", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    return [ln.split("#", 1)[0].strip() for ln in block.strip().splitlines() if ln.strip()]


def test_readme_tour_lines_paste_as_written():
    """Every line of the README's tour is a command the shell can run as it stands: no [optional]
    brackets, only options the command's parser knows."""
    from rovctl.cli import build_parser

    for line in _tour_lines():
        assert "[" not in line and "]" not in line, line
        argv = shlex.split(line)
        assert argv[0] == "rovctl"
        parser = build_parser(argv[1:])
        parser.parse_args(argv[1:])  # an unknown option exits 2 (SystemExit): the test fails


def test_readme_thrusters_line_runs(capsys):
    line = next(ln for ln in _tour_lines() if ln.startswith("rovctl thrusters"))
    argv = [a.replace("models/", str(ROOT / "models") + "/") for a in shlex.split(line)[1:]]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(argv + ["--json"]) == 0  # the option the README's comment names
    doc = json.loads(capsys.readouterr().out)  # valid JSON (its keys are checked in test_thrusters.py)
    assert isinstance(doc, dict) and doc


# --------------------------------------------------------------------------------------------
# `rovctl compare` prints what comparison.json holds


def test_compare_prints_null_not_nan(tmp_path, monkeypatch, capsys):
    """A figure that is not a number is `null` in comparison.json (io.to_jsonable); stdout says the
    same, and is valid JSON (Python's json module would print a bare NaN, which JSON has not)."""
    import rovctl.studies.compare as study

    summary = {"mrac": {"rms_position_error_m": 0.1, "solve_time_median_ms": float("nan"),
                        "coverage_fraction": None},
               "nmpc": {"rms_position_error_m": 0.2, "solve_time_median_ms": 1.5, "coverage_fraction": None}}
    monkeypatch.setattr(study, "compare", lambda *a, **k: summary)
    code = main(["compare", str(THESIS), "--out", str(tmp_path / "c"), "--no-plots"])
    out = capsys.readouterr().out
    assert code == 0
    assert "NaN" not in out
    doc = json.loads(out[:out.rindex("}") + 1])  # strict JSON: no NaN token
    assert doc["mrac"]["solve_time_median_ms"] is None and doc["nmpc"]["solve_time_median_ms"] == 1.5


# --------------------------------------------------------------------------------------------
# plots: percentages, labels, units


def test_percent_never_rounds_to_a_round_number():
    from rovctl.mission.report import percent

    assert percent(0.99966) == "99.97 %"  # the README's survey figure
    assert percent(0.999996) == "99.9996 %"  # 100.00 % would claim the whole rectangle
    assert percent(1.0) == "100.00 %" and percent(0.0) == "0.00 %"
    assert percent(0.000004) == "0.0004 %"
    assert percent(None) == "n/a" and percent(float("nan")) == "n/a"


def test_theta_units():
    """Units from the thesis's equation of motion (2.2): τ in N (DOFs 1-3) and N·m (4-6), so
    M_ij ν̇_j is kg (translation-translation), kg·m (across), kg·m² (rotation-rotation)."""
    from rovctl.mission.report import theta_unit

    expected = {"M_11": "kg", "M_15": "kg·m", "M_24": "kg·m", "M_44": "kg·m²", "M_66": "kg·m²",
                "D_l_1": "N·s/m", "D_l_6": "N·m·s/rad", "D_q_3": "N·s²/m²", "D_q_4": "N·m·s²/rad²",
                "K_cd_2": "N/m", "K_cd_5": "N·m/rad", "W_minus_B": "N", "zgW_minus_zbB": "N·m",
                "w_1": "N", "w_6": "N·m"}
    assert {n: theta_unit(n) for n in expected} == expected


@pytest.fixture(scope="module")
def short_survey():
    """The default survey, 10 s of it, on the Python engine in the CasADi VM (no compile)."""
    from rovctl.mission.simulate import run

    s = load_scenario(SURVEY, overrides={"scenario": {"duration": 10.0}})
    return run(s, native=False, engine="python")


@pytest.fixture(scope="module")
def survey_figures(short_survey, tmp_path_factory):
    """The figures plot_run draws for the short survey, kept open instead of written (rendering
    16 PNGs is most of the cost; what is checked here is what the figures hold)."""
    import matplotlib.pyplot as plt
    from rovctl.mission import report

    figs = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(report, "_save", lambda fig, path: figs.__setitem__(path.name, fig))
        report.plot_run(tmp_path_factory.mktemp("plots"), short_survey)
    yield figs
    for fig in figs.values():
        plt.close(fig)


def _mathtext_ok(text: str) -> bool:
    """Whether matplotlib's mathtext parses ``text`` (what drawing it would do)."""
    from matplotlib.mathtext import MathTextParser

    if text.count("$") - text.count(r"\$") < 2:
        return True
    try:
        MathTextParser("path").parse(text)
    except ValueError:  # bad mathtext: drawing the label would fail
        return False
    return True


def _texts(fig):
    out = [fig._suptitle.get_text()] if fig._suptitle is not None else []
    for ax in fig.axes:
        out += [ax.get_ylabel(), ax.get_xlabel(), ax.get_title()]
        leg = ax.get_legend()
        if leg is not None:
            out += [t.get_text() for t in leg.get_texts()]
    return out


def test_run_plots_labels_and_units(survey_figures):
    figs = survey_figures
    texts = [t for f in figs.values() for t in _texts(f)]
    assert [t for t in texts if not _mathtext_ok(t)] == []
    # a combining accent after a name draws as "phĩ", "thetã": every accent is mathtext
    assert not [t for t in texts if "\u0303" in t or "\u0302" in t]
    ylabels = [ax.get_ylabel() for ax in figs["eta_error.png"].axes]
    assert r"$\tilde{\phi}$ [rad]" in ylabels and r"$\tilde{x}$ [m]" in ylabels
    # every θ̂ plot gives its values' units on the axis and per entry
    for name in ("theta_D_l.png", "theta_D_q.png", "theta_w.png", "theta_K_cd.png", "theta_g.png", "theta_M.png"):
        for ax in figs[name].axes:
            assert re.search(r"\[(kg|N)", ax.get_ylabel()), (name, ax.get_ylabel())
    assert any("[N·s/m]" in t for t in _texts(figs["theta_D_l.png"]))


def test_survey_map_coverage_is_visible(short_survey, survey_figures):
    """The coverage raster and its legend entries are drawn in colours that read on a white legend
    box (luminance contrast with white, opacity included), and the title gives the metric's value."""
    from matplotlib.colors import to_rgba
    from matplotlib.collections import QuadMesh

    fig = survey_figures["survey_map.png"]
    ax = fig.axes[0]
    mesh = [c for c in ax.collections if isinstance(c, QuadMesh)]
    assert mesh, "no coverage raster drawn"

    def contrast_on_white(rgba):
        r, g, b, a = rgba
        lum = 0.2126 * r + 0.7152 * g + 0.0722 * b
        return a * (1.0 - lum)  # 0: invisible on white

    leg = ax.get_legend()
    entries = {t.get_text(): h for t, h in zip(leg.get_texts(), leg.legend_handles)}
    assert "imaged" in entries
    for label, h in entries.items():
        colour = h.get_facecolor() if hasattr(h, "get_facecolor") and label in ("imaged", "not imaged") \
            else to_rgba(h.get_color())
        colour = to_rgba(colour[0] if np.ndim(colour) == 2 else colour)
        assert contrast_on_white(colour) > 0.15, (label, colour)
    frac = short_survey.metrics["coverage_fraction"]
    from rovctl.mission.report import percent

    assert ax.get_title().endswith(f"coverage {percent(frac)}")


# --------------------------------------------------------------------------------------------
# sonar drop-outs are counted


def test_sonar_dropouts_counted(short_survey):
    """10 % of the beams drop out (scenarios/survey.toml): over the 10 s flown at 5 Hz, 51 pings of 4
    beams, the count is binomial, 20.4 ± 4.3 (1σ); 4σ either side is required. The navigation
    sensors' `sensor_dropouts` stays what it was."""
    m = short_survey.metrics
    s = short_survey.scenario
    n_beams = len(s.params.sonars)
    rows = short_survey.data.shape[0]
    every = max(1, int(round(s.sensors.sonar_dt / s.controller_dt)))  # 0.2 s pings at 20 Hz: every 4th row
    pings = len(range(0, rows, every))
    assert m["sonar_pings"] == pings
    p = s.sensors.sonar_dropout_probability
    n = pings * n_beams
    mean, sd = n * p, math.sqrt(n * p * (1 - p))
    assert abs(m["sonar_dropouts"] - mean) <= 4 * sd
    assert m["sonar_dropout_fraction"] == pytest.approx(m["sonar_dropouts"] / n, rel=1e-12)


def test_sonar_metrics_counts_the_pings_flown():
    from rovctl.mission.metrics import sonar_metrics

    # 7 rows at a ping every 3 samples: pings at rows 0, 3, 6 — the 4th drawn ping was not flown
    m = sonar_metrics([1, 0, 2, 4], n_rows=7, every=3, n_beams=4)
    assert m == {"sonar_pings": 3, "sonar_dropouts": 3, "sonar_dropout_fraction": 3 / 12}
    with pytest.raises(ValueError):
        sonar_metrics([1], n_rows=7, every=3, n_beams=4)


# --------------------------------------------------------------------------------------------
# progress bars over the planned mission; the one-off compile apart from the run's timing


@pytest.fixture(scope="module")
def thesis_cold(tmp_path_factory):
    """The thesis mission on the compiled engine with a progress bar, from an empty compiled-code
    cache (the first run on a new machine): the bar's states and the process's elapsed time."""
    from rovctl.mission import progress
    from rovctl.mission.simulate import run

    seen = []
    to, close = progress.MissionBar.to, progress.MissionBar.close

    def spy_to(self, t):
        to(self, t)
        seen.append((self.bar.n, self.bar.total))

    def spy_close(self, t_end=None):
        close(self, t_end)
        seen.append(("close", self.bar.n, self.bar.total, t_end))

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROVCTL_CACHE", str(tmp_path_factory.mktemp("cold-cache")))
        mp.setattr(progress.MissionBar, "to", spy_to)
        mp.setattr(progress.MissionBar, "close", spy_close)
        s = load_scenario(THESIS)
        t0 = time.perf_counter()
        result = run(s, progress=True)
        elapsed = time.perf_counter() - t0
    return s, result, seen, elapsed


def test_progress_bar_total_is_the_planned_mission(thesis_cold):
    """The thesis mission is bounded by 1200 s and flown in ≈ 976 s: the bar's total starts at the
    plan (the waypoint legs over U_r, plus the settle time, computed here from the scenario), never
    shows less than 95 % once the mission is past its plan, and ends at 100 %."""
    s, result, seen, _ = thesis_cold
    wp = np.vstack([s.eta0[:2], np.asarray(s.guidance.waypoints)[:, :2]])
    planned = np.linalg.norm(np.diff(wp, axis=0), axis=1).sum() / s.guidance.U_r + s.settle_time
    first_total = seen[0][1]
    assert first_total == round(planned) and first_total < s.duration
    flown = result.metrics["duration_s"]
    late = [(n, total) for n, total in seen[:-1] if n >= planned]
    # grows 5 % at a time past the plan, to whole seconds: the total is at most 1.05 × the seconds flown,
    # rounded (so the bar shows ≥ 1/1.05 of it less at most half a second: 870 of 914 s, 95.19 %)
    assert late and all(total <= 1.05 * n + 0.5 for n, total in late)
    tag, n, total, t_end = seen[-1]
    assert tag == "close" and n == total == round(flown)  # 100 % when the mission ends


def test_compile_time_apart_from_the_run(thesis_cold):
    """A first run compiles (compile_time_s > 0) and reports it apart: wall_time_s + compile_time_s
    is the run's own elapsed time (measured here, outside it), and real_time_factor is duration /
    wall_time_s (the loop, without the one-off compile)."""
    _, result, _, elapsed = thesis_cold
    m = result.metrics
    assert m["compile_time_s"] > 0
    assert m["wall_time_s"] + m["compile_time_s"] <= elapsed + 1e-3  # both inside the elapsed time
    assert m["wall_time_s"] + m["compile_time_s"] >= 0.5 * elapsed  # and most of it (set-up outside)
    assert m["real_time_factor"] == pytest.approx(m["duration_s"] / m["wall_time_s"], rel=1e-12)


# --------------------------------------------------------------------------------------------
# the comparison's compute panel: solve times logged on some rows only


def test_plot_sampled_draws_every_logged_sample():
    """A series with a value on every 5th row only (NaN between, as an NMPC at 10 Hz in a 50 Hz
    log): matplotlib's plain line has no segment to draw (every NaN breaks it), plot_sampled joins
    the 20 samples that have a value."""
    from matplotlib.figure import Figure
    from rovctl.plotting import plot_sampled

    t = np.arange(100) * 0.02
    y = np.full(100, np.nan)
    y[::5] = 1.0 + t[::5]
    ax = Figure().subplots()
    (line,) = plot_sampled(ax, t, y, label="nmpc")
    np.testing.assert_array_equal(line.get_xydata(), np.column_stack([t[::5], y[::5]]))


class _Run:
    """A stand-in RunResult for the comparison's overlay plot: columns by name."""

    def __init__(self, cols):
        self.cols = cols

    def column(self, name):
        return self.cols[name]


def test_comparison_compute_panel_shows_nmpc_solve_times(tmp_path, monkeypatch):
    """studies.compare's errors.png: the NMPC's solve times (logged every 5th row) are drawn, one
    point per logged solve; the MRAC (none logged on the compiled engine) draws nothing."""
    from matplotlib.figure import Figure
    import rovctl.studies.compare as study

    n = 200
    t = np.arange(n) * 0.02
    base = {c: np.zeros(n) for c in ("x", "y", "z", "psi", "x_d", "y_d", "z_d", "psi_d", "saturated")}
    solve = np.full(n, np.nan)
    solve[::5] = 1e-3 * (1 + np.arange(40) % 3)
    runs = {"mrac": _Run({**base, "t": t, "solve_time_s": np.full(n, np.nan)}),
            "nmpc": _Run({**base, "t": t, "solve_time_s": solve})}
    kept = {}
    savefig = Figure.savefig

    def keep(fig, fname, *a, **k):
        kept[str(fname)] = fig
        return savefig(fig, fname, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep)
    study.plot_comparison(runs, tmp_path)
    fig = next(f for name, f in kept.items() if name.endswith("errors.png"))
    panel = next(ax for ax in fig.axes if ax.get_ylabel() == "compute [ms]")
    drawn = {ln.get_label(): ln.get_xydata() for ln in panel.get_lines()}
    pts = drawn["nmpc"][np.all(np.isfinite(drawn["nmpc"]), axis=1)]
    np.testing.assert_allclose(pts, np.column_stack([t[::5], solve[::5] * 1e3]))
    # and every drawn NMPC point is connected or marked, so it shows: a marker, or no NaN between
    nmpc = next(ln for ln in panel.get_lines() if ln.get_label() == "nmpc")
    assert nmpc.get_marker() not in (None, "None", "", " ") or np.all(np.isfinite(nmpc.get_ydata()))


# --------------------------------------------------------------------------------------------
# the README's identification figure, by the commands it shows (≈ 30 s of CPU: opt-in)


@pytest.mark.skipif(not __import__("os").environ.get("ROVCTL_README_FIGURES"),
                    reason="flies the 615 s sea trial and identifies it twice (≈ 30 s CPU); "
                           "set ROVCTL_README_FIGURES=1")
def test_readme_sea_trial_excitation_figures(tmp_path, monkeypatch, capsys):
    """"The sea-trial run's log … excites 19 of 49 parameters …, and 8 of 49 when it is cut to … x,
    y, z, ψ, u, r": the README's two figures, from the commands it gives, run here as written."""
    text = " ".join(README.split())
    m = re.search(r"excites (\d+) of 49 parameters with the thesis form .*?, and (\d+) of 49 when it is cut", text)
    assert m, "the README's sentence changed: update this test with it"
    full, cut = int(m.group(1)), int(m.group(2))
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(ROOT / "scenarios" / "thesis_experiment.toml"), "--out", "results/sea_trial",
                 "--no-plots", "--quiet"]) == 0
    snippet = re.search(r'`python -c "(.*?)"`', text).group(1)
    exec(snippet, {})  # the README's column cut, as written
    counts = []
    for log in ("results/sea_trial/timeseries.csv", "results/sea_trial_6.csv"):
        assert main(["identify", log, "--model", str(ROOT / "models" / "minerva.toml"), "--out", "results/id"]) == 0
        doc = json.loads((tmp_path / "results" / "id" / "identification.json").read_text())
        counts.append(sum(p["excited"] for p in doc["parameters"].values()))
    capsys.readouterr()
    assert counts == [full, cut]
