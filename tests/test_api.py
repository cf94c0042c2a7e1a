"""The Python API (issue 15, item 1): the code of docs/api.md and docs/tutorial.md runs as written, and
what the functions return is what the CLI writes for the same input.

The docs' ```python blocks are executed in order, each page in one namespace (as a notebook runs its
cells), from a folder that links the repository's scenarios/, models/, mpc/ and campaigns/, so the
examples' relative paths hold and their outputs (results/…) stay out of the repository. Their figures
are then checked against independent references: the CLI's own files for the same scenario and keys,
the campaign's results.csv for the run its ``rerun`` expression flies again, the logged states for a
replay, the emulated plant's true θ for an identification, and τ = T u for an allocation.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rovctl
from rovctl.cli import main
from rovctl.errors import InputError
from rovctl.io import read_csv_table

pd = pytest.importorskip("pandas")

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SURVEY = "scenarios/survey.toml"

#: metrics that measure the machine (wall time, compile, solver time), not the run: they differ between
#: two runs of the same scenario; every other figure must be equal
_TIMING = re.compile(r"(wall_time|real_time|loop_time|compile_time|solve_time)")


def _blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(encoding="utf-8"), flags=re.S | re.M)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("api")
    for name in ("scenarios", "models", "mpc", "campaigns"):
        (d / name).symlink_to(ROOT / name, target_is_directory=True)
    return d


def _execute(page: Path, workdir: Path) -> dict:
    blocks = _blocks(page)
    assert blocks, f"{page.name} has no python blocks"
    ns: dict = {"__name__": f"docs_{page.stem}"}
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        for i, code in enumerate(blocks):
            exec(compile(code, f"{page.name}, python block {i + 1}", "exec"), ns)  # noqa: S102 - our own docs
    finally:
        os.chdir(cwd)
    return ns


@pytest.fixture(scope="module")
def api_page(workdir) -> dict:
    return _execute(DOCS / "api.md", workdir)


@pytest.fixture(scope="module")
def tutorial(workdir) -> dict:
    return _execute(DOCS / "tutorial.md", workdir)


def _scalars(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not isinstance(v, (dict, list)) and not _TIMING.search(k)}


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN (metrics.json writes NaN as null)."""
    def norm(v):
        return None if isinstance(v, float) and np.isnan(v) else v
    return norm(a) == norm(b)


# --------------------------------------------------------------------------------------------
# rovctl.run against rovctl run


def test_run_with_set_writes_what_the_cli_writes(workdir, monkeypatch, capsys):
    """``rovctl.run(SURVEY, set={"current.speed": 0.3, ...}, out=A)`` and ``rovctl run SURVEY --set
    current.speed=0.3 … --out B`` write the same files; the RunResult is their content."""
    monkeypatch.chdir(workdir)
    keys = {"current.speed": 0.3, "scenario.duration": 20.0}
    assert main(["run", SURVEY, "--out", "cli", "--no-plots", "--quiet",
                 "--set", "current.speed=0.3", "--set", "scenario.duration=20"]) == 0
    res = rovctl.run(SURVEY, out="api", set=keys, plots=False)
    cli, api = workdir / "cli", workdir / "api"
    # the resolved scenario and the log: byte for byte (same scenario path, same keys, same seed)
    for name in ("scenario.toml", "timeseries.csv", "events.csv"):
        assert (api / name).read_bytes() == (cli / name).read_bytes(), name
    # the DataFrame is the CLI's CSV to the last bit (the CSV holds float64's shortest round-trip digits;
    # read back by rovctl's exact reader, not by pandas' parser, whose default rounding is version-dependent)
    columns, logged = read_csv_table(cli / "timeseries.csv")
    df = res.frame()
    assert list(df.columns) == columns
    assert np.array_equal(df.to_numpy(), logged, equal_nan=True)
    written = json.loads((cli / "metrics.json").read_text())
    got = _scalars(res.metrics)
    assert got.keys() == _scalars(written).keys()
    assert all(_same(got[k], written[k]) for k in got), {k: (got[k], written[k]) for k in got
                                                          if not _same(got[k], written[k])}
    assert res.scenario.current.speed == 0.3 and res.folder.resolve() == api.resolve()
    # and the key did something: the default current (0.2 m/s) flies another path, so the equality
    # above is not the equality of two runs that ignored it
    default = rovctl.run(SURVEY, set={"scenario.duration": 20.0})
    assert not np.array_equal(default.column("y"), res.column("y"))


def test_overrides_are_the_clis():
    """``set`` and ``--set`` are read by one function: the same keys give the same nested overrides."""
    from rovctl.commands.run import parse_overrides

    keys = {"current.speed": 0.3, "scenario": {"seed": 3}, "scenario.duration": 60.0,
            "controller.mrac.theta_hat_init": "nominal", "sensors.sonar.dropout_probability": 0.25}
    cli = ["current.speed=0.3", "scenario={seed = 3}", "scenario.duration=60.0",
           'controller.mrac.theta_hat_init="nominal"', "sensors.sonar.dropout_probability=0.25"]
    expected = {"current": {"speed": 0.3}, "scenario": {"seed": 3, "duration": 60.0},
                "controller": {"mrac": {"theta_hat_init": "nominal"}, "type": "nmpc"},
                "sensors": {"sonar": {"dropout_probability": 0.25}}}
    assert rovctl.api.overrides(keys, controller="nmpc") == expected
    assert parse_overrides(cli, "nmpc") == expected
    with pytest.raises(InputError, match="scenario.duration was set to a value"):
        rovctl.api.overrides({"scenario.duration": 5.0, "scenario.duration.x": 1})


def test_bad_keys_are_one_line_before_any_work(tmp_path):
    with pytest.raises(InputError, match=r"current\.sped"):
        rovctl.run(ROOT / SURVEY, out=tmp_path / "o", set={"current.sped": 0.3})
    with pytest.raises(InputError, match="dotted keys"):
        rovctl.run(ROOT / SURVEY, set=["current.speed=0.3"])
    assert not (tmp_path / "o").exists()


def test_frame_without_pandas_says_how_to_install_it(monkeypatch):
    from rovctl.mission.results import RunResult

    res = RunResult(scenario=rovctl.load_scenario(ROOT / SURVEY), columns=["t"], data=np.zeros((1, 1)), metrics={})
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now fails as if it were not installed
    with pytest.raises(ModuleNotFoundError, match=re.escape("pip install 'rovctl[pandas]'")):
        res.frame()


def test_import_rovctl_loads_neither_casadi_nor_pandas():
    code = ("import sys, rovctl; rovctl.run, rovctl.compare, rovctl.campaign, rovctl.replay; "
            "print(sorted(m for m in ('casadi', 'pandas', 'matplotlib', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------------------------
# docs/api.md


def test_api_page_runs_and_its_figures_hold(api_page, workdir, capsys, monkeypatch):
    # one test reads the page's namespace: under pytest-xdist the page then runs in one worker only
    ns = api_page
    # run: the key reached the scenario; the written CSV reads back as the DataFrame (the page asserts it)
    assert ns["res"].scenario.current.speed == 0.3
    assert (workdir / "results/api/thesis/timeseries.csv").is_file()

    # campaign: the rerun expression flies the run again — the same figures as its results.csv row
    # (same seed and overrides, a deterministic run; results.csv holds each value's round-trip digits)
    camp, again, worst = ns["camp"], ns["again"], ns["worst"]
    row = camp.frame().loc[worst["run_id"]]
    assert int(row["seed"]) == worst["seed"] == again.scenario.seed
    shared = [k for k, v in _scalars(again.metrics).items() if k in row.index and isinstance(v, float)]
    assert len(shared) >= 8
    for k in shared:
        assert _same(float(row[k]), again.metrics[k]), k

    # replay: the thesis plant is the thesis model, integrated with the same RK4 step as the log's
    # rows, so the replay differs from the logged states by rounding only (measured ≤ 2e-14)
    for state, c in ns["rep"].comparison.items():
        assert c["max"] < 1e-9, state

    # identify: the emulated plant's true θ (20 % off the model file's) is the reference. A noise-free
    # 30 s log with 0.5 s smoothing windows: each excited estimate within 2 % of the truth (the smoothed
    # derivatives' bias; measured worst 0.9 %, D_q_4) plus 3 of its standard errors (the scatter of the
    # entries the log excites weakly, e.g. w_3: 0.11 N from 0 with σ 0.35 N)
    est, truth = ns["est"], ns["ident"].extra["theta_true"]
    e = est.excited
    assert e.sum() >= 40
    err = np.abs(est.theta[e] - truth[e])
    assert np.all(err <= 0.02 * np.abs(truth[e]) + 3 * est.std_error[e]), dict(zip(np.array(est.names)[e], err))

    # allocate: what `rovctl allocate --json` prints, and the thrusters deliver τ = T u (a physical law)
    capsys.readouterr()
    assert main(["allocate", "--model", str(ROOT / "models/minerva.toml"), "--tau", "100,50,-80,0,0,20",
                 "--method", "qp", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(ns["a"]))
    from rovctl.vessel.thrusters import thrust_configuration

    T = thrust_configuration(rovctl.load_vessel(ROOT / "models/minerva.toml"))
    for doc in (ns["a"], ns["b"]):
        # 1e-9 N: T u is a 6×5 product of forces of a few hundred N, rounding only
        np.testing.assert_allclose(T @ np.array(doc["u"]), doc["tau_achieved"], atol=1e-9)
    assert ns["b"]["u"][ns["b"]["thrusters"].index("lateral")] == 0.0

    # codegen: theta.json is Φ's column order, the model's θ names
    files = ns["files"]
    theta = json.loads(Path(workdir / files["theta"]).read_text())
    assert theta["names"] == list(rovctl.load_model(ROOT / "models/minerva.toml").theta_names)

    # compare: the comparison's MRAC run is the run ``rovctl.run(..., controller="mrac")`` flies (a second
    # path through the library: fly_controllers against load_scenario with the controller key)
    monkeypatch.chdir(workdir)
    cmp = ns["cmp"]
    assert list(cmp.runs) == ["mrac", "nmpc"] and list(cmp.frame().index) == ["mrac", "nmpc"]
    alone = rovctl.run("scenarios/thesis_simulation.toml", set={"scenario.duration": 3.0}, controller="mrac")
    assert np.array_equal(alone.data, cmp.runs["mrac"].data, equal_nan=True)
    assert np.isnan(cmp.metrics["mrac"]["solve_time_median_ms"])  # comparison.json's key, none for the MRAC
    assert cmp.metrics["nmpc"]["solve_time_median_ms"] > 0


# --------------------------------------------------------------------------------------------
# docs/tutorial.md


def test_tutorial_runs_and_its_figures_hold(tutorial, workdir):
    ns = tutorial
    # Φ(η, ν, a) θ = τ: the regressor is the Jacobian of the inverse dynamics, which is linear in θ
    # (1e-9 relative: rounding of a 6×49 product)
    np.testing.assert_allclose(ns["phi_theta"].ravel(), ns["tau"], rtol=1e-9, atol=1e-9)
    # the survey flew with the key the tutorial set, and its DataFrame is its log
    survey = ns["survey"]
    assert survey.scenario.current.speed == 0.3
    assert ns["df"].shape == survey.data.shape
    # the truth column is the seabed under the vehicle: altitude = seabed depth − z (NED, z down)
    df = ns["df"].dropna(subset=["altitude"])
    np.testing.assert_allclose(df["altitude"], df["seabed_depth"] - df["z"], atol=1e-9)
    # both controllers flew the same 5 s
    assert list(ns["table"].index) == ["mrac", "nmpc"]
    for run in ns["cmp"].runs.values():
        assert run.column("t")[-1] == pytest.approx(5.0)
    # the plots are PNG files in the folder the tutorial named, the survey's map and profile among them
    plots = ns["plots"]
    assert {"survey_map", "altitude", "xy_path", "eta"} <= set(plots)
    for path in plots.values():
        path = workdir / path  # as the tutorial named it, relative to where it ran
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.parent == workdir / "results/tutorial/survey/plots"
