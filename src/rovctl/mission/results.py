"""A run's results: the labelled time series and metrics (:class:`RunResult`) and the run folder
(``scenario.toml``, ``timeseries.csv``, ``metrics.json``, ``events.csv``, ``plots/``) written atomically."""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import dump_toml, write_csv, write_json, write_text
from ..vessel.model import VesselModel
from .scenario import Scenario, scenario_to_dict



__all__ = ["RunResult", "Plots", "write_events", "write_plots", "write_run"]


@dataclass
class RunResult:
    """A closed-loop run: the labelled time series and the metrics.

    Attributes
    ----------
    scenario : Scenario
        The scenario flown, resolved (overrides merged, every default filled in).
    columns : list of str
        The names of the time series' columns, as in timeseries.csv (``t`` in s first).
    data : ndarray, shape (n_samples, len(columns))
        One row per controller sample, SI units and radians.
    metrics : dict
        Every figure of metrics.json, computed from the true state and the true seabed.
    theta_hat : ndarray, shape (49,), optional
        The MRAC's final θ̂ (None for the NMPC).
    folder : Path, optional
        The run folder the result was written to (``rovctl.run(..., out=DIR)``), else None.
    """

    scenario: Scenario
    columns: list
    data: np.ndarray
    metrics: dict
    theta_hat: np.ndarray | None = None
    theta_names: tuple = ()
    extra: dict = field(default_factory=dict)
    folder: Path | None = None

    def __repr__(self) -> str:
        done = self.metrics.get("mission_complete")
        return (f"RunResult({self.scenario.name!r}: {self.data.shape[0]} samples x {len(self.columns)} columns, "
                f"{self.metrics.get('duration_s', float('nan')):g} s, mission_complete={done}"
                + (f", folder={str(self.folder)!r})" if self.folder is not None else ")"))

    def column(self, name: str) -> np.ndarray:
        """One column of the time series by name, shape (n_samples,)."""
        return self.data[:, self.columns.index(name)]

    def frame(self):
        """The time series as a labelled pandas DataFrame.

        One row per controller sample and one column per timeseries.csv column, with the same names
        (``t`` [s], ``x`` … ``r``, ``x_d`` …, ``tau_X`` …, ``altitude`` …): the table that
        ``pandas.read_csv(folder / "timeseries.csv")`` reads back from the run folder.

        Raises
        ------
        ModuleNotFoundError
            pandas is not installed (it is an extra: ``pip install 'rovctl[pandas]'``).
        """
        try:
            import pandas as pd
        except ModuleNotFoundError:
            raise ModuleNotFoundError("RunResult.frame() needs pandas: pip install 'rovctl[pandas]'",
                                      name="pandas") from None
        return pd.DataFrame(self.data, columns=list(self.columns))

    def plot(self, out_dir=None) -> "Plots":
        """Draw the run's plots, the figure set of ``rovctl run`` (:func:`rovctl.mission.report.plot_run`).

        Parameters
        ----------
        out_dir : path-like, optional
            The PNGs go to ``out_dir/plots``. Default: the run folder the result was written to
            (:attr:`folder`), else a new temporary folder.

        Returns
        -------
        Plots
            {name: path of the PNG} (``"xy_path"``, ``"eta"``, …, for surveys ``"survey_map"`` and
            ``"altitude"``); a notebook shows them inline.
        """
        if out_dir is None:
            out_dir = self.folder if self.folder is not None else tempfile.mkdtemp(prefix="rovctl-plots-")
        return Plots({p.stem: p for p in write_plots(self, out_dir)})


class Plots(dict):
    """A run's plots: {name: path of the PNG}. A notebook (IPython) shows them inline, one under another."""

    def _repr_html_(self) -> str:
        import base64
        import html

        parts = []
        for name, path in self.items():
            if not Path(path).is_file():  # removed since it was drawn
                parts.append(f"<p><b>{html.escape(name)}</b> ({html.escape(str(path))}: no longer there)</p>")
                continue
            data = base64.b64encode(Path(path).read_bytes()).decode()
            parts.append(f"<p><b>{html.escape(name)}</b> ({html.escape(str(path))})<br>"
                         f"<img src=\"data:image/png;base64,{data}\" style=\"max-width:100%\"></p>")
        return "".join(parts)


def write_run(result: RunResult, out_dir, plots: bool = True, save_theta=None) -> Path:
    """Write a run folder: ``scenario.toml``, ``timeseries.csv``, ``metrics.json``, ``events.csv``
    (and ``save_theta``), then ``plots/``.

    The results are written to a staging folder beside ``out_dir`` first and moved into place only
    when all of them are written, each file by an atomic rename: a failure while writing them (a full
    disk) leaves ``out_dir`` as it was, and an earlier run's files are replaced, never half-written;
    an earlier run's plots go with them. The plots come after (:func:`write_plots`, each file
    atomically): the results never wait for Matplotlib, and ``plots=False`` does not import it.
    """
    final = Path(out_dir)
    final.parent.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix=f".{final.name}.staging-", dir=final.parent))
    theta_stage = None if save_theta is None else out / ".save_theta.toml"
    try:
        _write_run_files(result, out, theta_stage)
        final.mkdir(exist_ok=True)
        staged = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
        # an earlier run's artefacts that this run does not write (its plots, its events) would mix
        # two runs in one folder: they go; anything else a user put there stays
        for old in [*(final / n for n in _RUN_FILES), *(final / "plots").glob("*.png")]:
            if old.is_file() and not old.is_symlink() and old.relative_to(final) not in staged:
                old.unlink()
        for src in sorted(out.rglob("*")):
            if src.is_file() and src != theta_stage:
                dst = final / src.relative_to(out)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
        if theta_stage is not None and theta_stage.is_file():
            Path(save_theta).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(theta_stage), str(save_theta))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if plots:
        write_plots(result, final)
    return final


def write_plots(result: RunResult, out_dir) -> list[Path]:
    """Draw a run's plots into ``out_dir/plots`` (imports Matplotlib); return their paths."""
    from .report import plot_run

    return plot_run(out_dir, result)


#: the files of a run folder (besides plots/*.png)
_RUN_FILES = ("scenario.toml", "timeseries.csv", "metrics.json", "events.csv", "plant_theta.toml")


def _write_run_files(result: RunResult, out: Path, save_theta) -> None:
    write_text(out / "scenario.toml", f"# scenario {result.scenario.source}, resolved: every default filled in\n"
               + dump_toml(scenario_to_dict(result.scenario)))
    write_csv(out / "timeseries.csv", result.columns, result.data)
    write_json(out / "metrics.json", result.metrics)
    write_events(out / "events.csv", result.metrics.get("events", []))
    theta_true = result.extra.get("theta_true")
    if theta_true is not None:  # the emulated truth, to check identification against
        from ..control.mrac import save_theta_file

        save_theta_file(out / "plant_theta.toml", VesselModel(result.scenario.plant_params, result.scenario.plant.form),
                        theta_true, note="the truth plant's θ in this emulation (after parameter errors)")
    if save_theta is not None and result.theta_hat is not None:
        from ..control.mrac import save_theta_file

        save_theta_file(save_theta, VesselModel(result.scenario.params), result.theta_hat,
                        note=f"final θ̂ of scenario {result.scenario.name} ({result.scenario.source})")


def write_events(path, events) -> None:
    """The supervisor's events as CSV: ``t`` (s), ``event``, ``condition``, ``mode``, ``reason``."""
    import csv
    import io as _io

    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "event", "condition", "mode", "reason"])
    for e in events:
        w.writerow([repr(float(e["t"])), e["event"], e["condition"], int(e["mode"]), e["reason"]])
    write_text(path, buf.getvalue())
