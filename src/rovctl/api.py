"""The Python API: every ``rovctl`` command as a function (docs/api.md, docs/tutorial.md).

Each function takes the command's options as keyword arguments of the same names, calls the same
library code as the command, returns what the command prints as an object or a dict, and writes
files only when it is given ``out``::

    import rovctl

    res = rovctl.run("scenarios/survey.toml", set={"current.speed": 0.3, "scenario.duration": 60.0})
    res.metrics["altitude_rms_error_m"]     # the figures of metrics.json
    df = res.frame()                        # the time series as a pandas DataFrame (rovctl[pandas])

``set`` takes the dotted keys of ``rovctl run --set`` (read by the one function that reads both,
:func:`rovctl.mission.scenario.dotted_overrides`): ``set={"current.speed": 0.3}`` flies what
``--set current.speed=0.3`` flies. Bad input raises :class:`rovctl.InputError` (one line naming the
file or the argument and the key) before any work starts, as the CLI does.

This module imports nothing heavy at import time: CasADi, Matplotlib and pandas are imported by the
function that needs them.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .errors import InputError

__all__ = [
    "run",
    "compare",
    "campaign",
    "replay",
    "identify",
    "allocate",
    "codegen",
    "overrides",
    "Comparison",
    "CampaignResult",
]


def _warn(command: str):
    """The CLI's one-line warnings on stderr (``rovctl run: warning: …``)."""
    from .commands.run import warn_line

    return warn_line(command)


def _engine(engine) -> str:
    return "auto" if engine is None else engine


def overrides(set: Mapping[str, Any] | None = None, controller: str | None = None) -> dict:
    """The nested scenario overrides of ``set`` (dotted keys) and ``controller``.

    What ``rovctl run --set KEY=VALUE … --controller C`` gives, read by the same function
    (:func:`rovctl.mission.scenario.dotted_overrides`); the values are Python values (a float, a string,
    a list, a dict for a whole table), not TOML text.

    Parameters
    ----------
    set : mapping str -> value, optional
        Dotted scenario keys, e.g. ``{"current.speed": 0.3, "scenario.duration": 60.0}``.
    controller : {"mrac", "nmpc"}, optional
        The scenario's controller (``controller.type``).

    Returns
    -------
    dict
        E.g. ``{"current": {"speed": 0.3}, "scenario": {"duration": 60.0}}``.
    """
    from .mission.scenario import dotted_overrides

    if set is not None and not isinstance(set, Mapping):
        raise InputError(f"must be a mapping of dotted keys to values, e.g. {{'current.speed': 0.3}}, got "
                         f"{type(set).__name__}", key="set")
    pairs = list((set or {}).items())
    if controller is not None:
        pairs.append(("controller.type", controller))
    return dotted_overrides(pairs, key="set")


def _scenario(scenario, set, controller):
    """A loaded :class:`~rovctl.mission.scenario.Scenario` from a file (or a loaded one) and overrides."""
    from .mission.scenario import Scenario, load_scenario

    over = overrides(set, controller)
    if isinstance(scenario, Scenario):
        if not over:
            return scenario
        return load_scenario(scenario.source, overrides=over, _raw=scenario.raw, _files=scenario.scenario_files)
    return load_scenario(_existing(scenario, "scenario"), overrides=over)


def _existing(path, key: str) -> Path:
    from .io import check_input_file

    if not isinstance(path, (str, Path)):
        raise InputError(f"must be a file path, got {type(path).__name__}", key=key)
    check_input_file(path, key)
    return Path(path)


def _log_table(log, key: str = "log"):
    """A log for replay/identify: a RunResult's table, a (columns, data) pair, a mapping, or a CSV path."""
    from .mission.results import RunResult

    if isinstance(log, RunResult):
        name = str(log.folder / "timeseries.csv") if log.folder is not None else f"<run {log.scenario.name}>"
        return (list(log.columns), log.data), name
    if isinstance(log, (str, Path)):
        return _existing(log, key), str(log)
    return log, "<table>"


def _model(model, form: str):
    """A :class:`~rovctl.vessel.model.VesselModel` from a vessel file (or the model itself)."""
    from .vessel.model import VesselModel

    if isinstance(model, VesselModel):
        return model
    from . import load_model

    return load_model(_existing(model, "model"), form)


# --------------------------------------------------------------------------------------------
# rovctl run


def run(scenario, out=None, set: Mapping[str, Any] | None = None, controller: str | None = None,
        engine: str | None = None, plots: bool = True, save_theta=None, progress: bool = False):
    """Fly one scenario: ``rovctl run SCENARIO [--out DIR] [--set KEY=VALUE …] [--controller C]``.

    Parameters
    ----------
    scenario : path-like or Scenario
        The scenario file (``scenarios/*.toml``), or a scenario loaded with
        :func:`rovctl.mission.scenario.load_scenario`.
    out : path-like, optional
        Write the run folder there, as ``rovctl run --out`` does (``scenario.toml``, ``timeseries.csv``,
        ``metrics.json``, ``events.csv`` and, with ``plots``, ``plots/``). Default: write nothing.
    set : mapping str -> value, optional
        Dotted scenario keys and their values, as ``--set``: ``{"current.speed": 0.3}``.
    controller : {"mrac", "nmpc"}, optional
        Fly this controller instead of the scenario's (``--controller``).
    engine : {"auto", "python", "compiled"}, optional
        As ``--engine``; default "auto" (the compiled engine wherever it applies).
    plots : bool
        With ``out``: draw the plots into ``out/plots`` once the results are written (``--no-plots``
        is ``plots=False``). Without ``out`` nothing is drawn; :meth:`RunResult.plot` draws them.
    save_theta : path-like, optional
        Write the MRAC's final θ̂ by name (``--save-theta``).
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    RunResult
        ``.metrics`` (metrics.json), ``.frame()`` (timeseries.csv as a DataFrame), ``.column(name)``,
        ``.plot()``, ``.folder`` (``out``, or None).

    Raises
    ------
    InputError
        Bad input (a missing file, an unknown or bad key, an output path that cannot be written), before
        anything is flown or written.
    """
    from .io import check_output_dir, check_output_file
    from .mission.simulate import run as fly, write_run

    if out is not None:
        check_output_dir(out, "out")
    if save_theta is not None:
        check_output_file(save_theta, "save_theta")
        if out is not None and Path(out).absolute() in Path(save_theta).absolute().parents:
            raise InputError(f"is inside the run folder {str(out)!r}, whose files the run replaces; name a file "
                             "outside it", save_theta, "save_theta")
    sc = _scenario(scenario, set, controller)
    if save_theta is not None and sc.controller_type != "mrac":
        raise InputError(f"θ̂ is the MRAC's; this run flies the {sc.controller_type.upper()}", save_theta,
                         "save_theta")
    warn = _warn("run")
    res = fly(sc, progress=progress, engine=_engine(engine), warn=warn)
    if out is not None:
        res.folder = write_run(res, out, plots=plots, save_theta=save_theta)
    elif save_theta is not None:
        from .control.mrac import save_theta_file
        from .vessel.model import VesselModel

        save_theta_file(save_theta, VesselModel(sc.params), res.theta_hat,
                        note=f"final θ̂ of scenario {sc.name} ({sc.source})")
    if not res.metrics.get("mission_complete", True) and res.metrics.get("incomplete_reason"):
        warn(f"{sc.name}: mission not complete: {res.metrics['incomplete_reason']}")
    return res


# --------------------------------------------------------------------------------------------
# rovctl compare


@dataclass
class Comparison:
    """One scenario flown by several controllers on the same seed (:func:`compare`).

    Attributes
    ----------
    runs : dict str -> RunResult
        Each controller's run, in the order given.
    metrics : dict str -> dict
        comparison.json: each controller's metrics (``solve_time_*`` present for every controller, NaN
        where it has none).
    folder : Path, optional
        The folder written (``out``), else None.
    """

    runs: dict
    metrics: dict
    folder: Path | None = None

    def frame(self):
        """The scalar metrics as a pandas DataFrame, one row per controller (index ``controller``)."""
        pd = _pandas("Comparison.frame()")
        rows = {c: {k: v for k, v in m.items() if not isinstance(v, (dict, list))} for c, m in self.metrics.items()}
        df = pd.DataFrame.from_dict(rows, orient="index")
        df.index.name = "controller"
        return df

    def plot(self, out_dir=None):
        """The overlay plots of ``rovctl compare`` (``xy_path``, ``errors``) into ``out_dir/plots``
        (default :attr:`folder`, else a new temporary folder); returns {name: path}."""
        from .mission.results import Plots
        from .studies.compare import plot_comparison

        if out_dir is None:
            out_dir = self.folder if self.folder is not None else tempfile.mkdtemp(prefix="rovctl-plots-")
        return Plots({p.stem: p for p in plot_comparison(self.runs, Path(out_dir) / "plots")})


def compare(scenario, controllers=("mrac", "nmpc"), out=None, set: Mapping[str, Any] | None = None,
            engine: str | None = None, plots: bool = True, progress: bool = False,
            pid_gains: str = "mrac") -> Comparison:
    """Fly one scenario with several controllers on the same seed: ``rovctl compare SCENARIO
    --controllers mrac,nmpc [--out DIR] [--set KEY=VALUE …]``.

    Parameters
    ----------
    scenario : path-like
        The scenario file.
    controllers : sequence of str or str
        The controllers (``"mrac"``, ``"nmpc"``, ``"pid"``: the values of ``controller.type``); a
        comma-separated string as ``--controllers`` takes it is accepted too.
    out : path-like, optional
        Write DIR/<controller>/ (run folders), DIR/comparison.json and, with ``plots``, the plots.
    set : mapping str -> value, optional
        Dotted scenario keys, as ``--set``.
    engine : {"auto", "python", "compiled"}, optional
    plots : bool
        With ``out``: draw each run's plots and the overlays.
    progress : bool
    pid_gains : {"mrac", "scenario"}
        As ``--pid-gains``: how the fixed-gain baseline is tuned (:func:`rovctl.studies.compare.fly_controllers`).

    Returns
    -------
    Comparison
    """
    from .io import check_output_dir
    from .studies.compare import PID_GAINS, comparison_metrics, fly_controllers, write_comparison

    names = [c.strip() for c in controllers.split(",")] if isinstance(controllers, str) else list(controllers)
    names = [c for c in names if c]
    if not names:
        raise InputError("no controllers given", key="controllers")
    if pid_gains not in PID_GAINS:
        raise InputError(f"must be one of {', '.join(PID_GAINS)}, got {pid_gains!r}", key="pid_gains")
    if out is not None:
        check_output_dir(out, "out")
    path = _existing(scenario, "scenario")
    warn = _warn("compare")
    runs = fly_controllers(path, names, overrides(set), progress=progress, warn=warn, engine=_engine(engine),
                           pid_gains=pid_gains)
    if out is not None:
        metrics, folder = write_comparison(runs, out, plots=plots), Path(out)
    else:
        metrics, folder = comparison_metrics(runs), None
    for name, res in runs.items():
        if not res.metrics.get("mission_complete", True) and res.metrics.get("incomplete_reason"):
            warn(f"{name}: mission not complete: {res.metrics['incomplete_reason']}")
    return Comparison(runs=runs, metrics=metrics, folder=folder)


# --------------------------------------------------------------------------------------------
# rovctl campaign


@dataclass
class CampaignResult:
    """A Monte Carlo campaign (:func:`campaign`).

    Attributes
    ----------
    summary : dict
        summary.json and timings.json as ``rovctl campaign`` writes them: ``success_rate``, ``metrics``
        (statistics per metric), ``worst_runs`` (each with its ``rerun`` expression), ``timing``,
        ``this_invocation``.
    results_csv : str
        The text of results.csv (one row per run: run_id, seed, the sampled values, the metrics).
    folder : Path, optional
        The campaign folder (``out``), else None (the campaign ran in a temporary folder, removed).
    """

    summary: dict
    results_csv: str
    folder: Path | None = None

    def frame(self):
        """results.csv as a pandas DataFrame (index ``run_id``)."""
        import io

        pd = _pandas("CampaignResult.frame()")
        return pd.read_csv(io.StringIO(self.results_csv), index_col="run_id")

    def rerun(self, i: int = 0):
        """Fly the campaign's ``i``-th worst run again (its ``rerun`` expression) and return its RunResult."""
        import rovctl

        return eval(self.summary["worst_runs"][i]["rerun"], {"rovctl": rovctl})  # noqa: S307 - our own text


def campaign(file, out=None, workers: int = 1, scheduler: str | None = None, runs: int | None = None,
             progress: bool = False, plots: bool = True) -> CampaignResult:
    """Run (or resume) a Monte Carlo campaign: ``rovctl campaign CAMPAIGN.toml --out DIR [--workers N]
    [--scheduler ADDRESS] [--runs N]``.

    Parameters
    ----------
    file : path-like
        The campaign file (``campaigns/*.toml``).
    out : path-like, optional
        The campaign folder: runs already in its results.csv are not flown again (a campaign resumes);
        results.csv, summary.json, timings.json, campaign.json and, with ``plots``, the PNGs. Default: a
        temporary folder, removed when the campaign is done (nothing written).
    workers : int
        Worker processes on this machine (``--workers``), forked from this one; 0 flies the runs in this
        process.
    scheduler : str, optional
        Address of an existing Dask scheduler (``--scheduler``).
    runs : int, optional
        Only the campaign's first ``runs`` runs (``--runs``).
    progress : bool
    plots : bool
        With ``out``: success.png, metrics.png, worst.png.

    Returns
    -------
    CampaignResult
    """
    from .studies.campaign import load_campaign, run_campaign

    if runs == 0:
        raise InputError("must be a positive integer, got 0", None, "runs")
    if out is None:
        with tempfile.TemporaryDirectory(prefix="rovctl-campaign-") as tmp:
            return _campaign(load_campaign(_existing(file, "file")), Path(tmp) / "campaign", None, workers,
                             scheduler, runs, progress, False, run_campaign)
    from .io import check_output_dir

    check_output_dir(out, key="out")
    return _campaign(load_campaign(_existing(file, "file")), Path(out), Path(out), workers, scheduler, runs,
                     progress, plots, run_campaign)


def _campaign(c, where: Path, folder, workers, scheduler, runs, progress, plots, run_campaign) -> CampaignResult:
    summary = run_campaign(c, where, workers=workers, scheduler=scheduler, max_runs=runs, progress=progress,
                           plots=plots)
    return CampaignResult(summary=summary, results_csv=(where / "results.csv").read_text(encoding="utf-8"),
                          folder=folder)


# --------------------------------------------------------------------------------------------
# rovctl replay, identify


def replay(log, model, out=None, x0=None, form: str = "thesis", max_step: float = 0.01, inputs: str = "auto",
           **options):
    """Back-to-back comparison of a model with a log: ``rovctl replay LOG.csv --model VESSEL [--out DIR]``.

    Parameters
    ----------
    log : path-like, RunResult, (columns, data) or mapping column -> array
        The log: column ``t``, inputs ``tau_X … tau_N`` or ``rpm_<thruster>``, logged states ``x … r``.
        A :class:`RunResult` replays its own time series.
    model : path-like or VesselModel
        The vessel file (``models/*.toml``; built in ``form``) or a model.
    out : path-like, optional
        Write DIR/replay.csv, DIR/comparison.json and DIR/replay.png.
    x0 : array_like (12,) or str, optional
        Initial state (default: the first row's logged states).
    form : {"thesis", "extended"}
    max_step : float
        Largest RK4 substep, s.
    inputs : {"auto", "tau", "rpm"}
    **options
        Further options of :func:`rovctl.studies.replay.replay_log` (its keyword arguments, as the
        command's options of the same names).

    Returns
    -------
    ReplayResult
        ``.comparison`` ({state: {rms, max, nrmse}}, what the command prints), ``.t``, ``.X`` (simulated),
        ``.logged``, ``.info``.
    """
    from .io import check_output_dir
    from .studies.replay import replay_log, write_replay

    if out is not None:
        check_output_dir(out, "out")
    table, _ = _log_table(log)
    result = replay_log(table, _model(model, form), x0=x0, max_step=max_step, inputs=inputs, **options)
    if out is not None:
        write_replay(result, out)
    return result


def identify(log, model, out=None, form: str = "thesis", holdout: float = 0.2, window: float = 1.0,
             polyorder: int = 3, regularisation: float = 1e-6, excitation_threshold: float = 0.05,
             inputs: str = "auto", replay: bool = True, **options):
    """Estimate θ from a log: ``rovctl identify LOG.csv --model VESSEL [--out DIR] [--window S] …``.

    Parameters
    ----------
    log : path-like, RunResult or (columns, data)
        The log (column ``t``, inputs ``tau_*`` or ``rpm_*``, the logged states).
    model : path-like
        The vessel file of the nominal θ (a VesselModel is accepted without ``out``).
    out : path-like, optional
        Write DIR/model.toml (the vessel file with the identified values), DIR/identification.json and
        DIR/identification.png.
    form, holdout, window, polyorder, regularisation, excitation_threshold, inputs
        As the command's options of the same names (``--excitation-threshold`` …).
    replay : bool
        Replay the log through the identified and the nominal model (``rovctl replay``'s machinery) and
        report the NRMSE per state in ``identification.json``, as the command does (``--no-replay``: False).
    **options
        Further keyword arguments of :func:`rovctl.studies.identify.identify`.

    Returns
    -------
    IdentificationResult
        ``.parameters()`` (per θ: estimate, std_error, excited, …), ``.excited``, ``.holdout_nrmse``,
        ``.to_dict()`` (identification.json).
    """
    from .io import check_output_dir, read_csv_table
    from .studies.identify import identification_header, identify as estimate, vessel_document, write_identification
    from .vessel.model import VesselModel

    if out is not None:
        check_output_dir(out, "out")
        if isinstance(model, VesselModel):
            raise InputError("give the vessel file (models/*.toml), not a model: out=... writes the vessel file "
                             "with the identified values", key="model")
    m = _model(model, form)
    table, source = _log_table(log)
    columns, data = read_csv_table(table) if isinstance(table, Path) else table
    result = estimate(columns, data, m, holdout=holdout, regularisation=regularisation, window=window,
                      polyorder=polyorder, excitation_threshold=excitation_threshold, inputs=inputs, source=source,
                      replay=replay, **options)
    if out is not None:
        write_identification(result, out, m, vessel_document(model), identification_header(result, source, model))
    return result


# --------------------------------------------------------------------------------------------
# rovctl allocate, codegen


def allocate(model, tau, method: str = "qp", failed=(), mapping: Mapping[str, str] | None = None, out=None) -> dict:
    """Allocate generalised forces to the thrusters: ``rovctl allocate --model VESSEL --tau X,Y,Z,K,M,N
    [--method qp] [--failed NAME] [--json | --out OUT.csv]``.

    Parameters
    ----------
    model : path-like or VesselParameters
        The vessel file (``models/*.toml``).
    tau : array_like, shape (6,) or (m, 6), or path-like
        One demand τ = X, Y, Z, K, M, N (N, N·m, body frame), several, or a CSV with columns
        ``tau_X … tau_N`` (``--tau-csv``).
    method : {"qp", "pinv", "thesis"}
    failed : sequence of str
        Failed thrusters (``--failed``).
    mapping : mapping str -> str, optional
        Use another thruster's rpm mapping (``--mapping lateral=port``: ``{"lateral": "port"}``).
    out : path-like, optional
        Write the allocations as a CSV (``--out OUT.csv``).

    Returns
    -------
    dict
        What ``--json`` prints: ``thrusters``, ``method``, ``u`` (N), ``rpm``, ``tau_achieved``,
        ``tau_unallocated``, ``saturated``, ``fallback``, ``beyond_reach`` — values for one demand, lists
        over the demands otherwise.
    """
    import numpy as np

    from .control.allocation import allocation_document, allocation_table, make_allocator, read_demands
    from .io import check_output_file, write_csv
    from .vessel.params import VesselParameters, load_vessel

    if out is not None:
        check_output_file(out, "out")
    params = model if isinstance(model, VesselParameters) else load_vessel(_existing(model, "model"))
    if isinstance(tau, (str, Path)):
        taus, single = read_demands(_existing(tau, "tau")), False
    else:
        arr = np.asarray(tau, dtype=float)
        single = arr.ndim == 1
        if arr.shape[-1:] != (6,) or arr.ndim > 2 or not np.all(np.isfinite(arr)):
            raise InputError(f"must be 6 finite numbers X, Y, Z, K, M, N (or m rows of them), got shape "
                             f"{arr.shape}", key="tau")
        taus = arr.reshape(-1, 6)
    if isinstance(failed, str):
        failed = [s.strip() for s in failed.split(",") if s.strip()]
    alloc = make_allocator(params, method, failed=list(failed), mapping=dict(mapping) if mapping else None)
    results = [alloc.allocate(t) for t in taus]
    names = list(alloc.thruster_names)
    if out is not None:
        write_csv(out, *allocation_table(results, names))
    return allocation_document(results, names, alloc.method, single)


def codegen(model, out, name: str | None = None, form: str = "thesis", compile: bool = False) -> dict:
    """C code of the model's regressor, inverse dynamics and dynamics: ``rovctl codegen --model VESSEL
    --out DIR [--name NAME] [--compile]``.

    Parameters
    ----------
    model : path-like or VesselModel
    out : path-like
        The folder of ``<name>.c``, ``<name>.h`` and ``theta.json`` (the code is the product: ``out`` is
        required).
    name : str, optional
        C file stem (default: the vessel name).
    form : {"thesis", "extended"}
    compile : bool
        Also compile ``lib<name>.so`` with the strict flags (needs gcc, or ``$CC``).

    Returns
    -------
    dict
        {what: path} of the files written (what the command prints).
    """
    from .io import check_output_dir
    from .vessel.codegen import check_code_name, write_model_code

    check_output_dir(out, "out")
    if name is not None:
        check_code_name(name, key="name")
    if compile:
        import os
        import shutil

        compiler = os.environ.get("CC", "gcc")
        if shutil.which(compiler) is None:
            raise InputError(f"C compiler {compiler!r} not found (install gcc or set CC)", key="compile")
    return write_model_code(_model(model, form), out, name=name, compile_check=compile)


def _pandas(what: str):
    try:
        import pandas as pd
    except ModuleNotFoundError:
        raise ModuleNotFoundError(f"{what} needs pandas: pip install 'rovctl[pandas]'", name="pandas") from None
    return pd

