"""Fly one scenario with several controllers on the same seeds and compare them."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io import write_json
from ..mission.scenario import load_scenario
from ..mission.results import write_plots
from ..mission.simulate import preflight, run, write_run
from ..vessel.model import wrap_angle

__all__ = ["compare", "fly_controllers", "comparison_metrics", "write_comparison", "plot_comparison",
           "pid_gains_from_mrac", "COMPARISON_KEYS", "PID_GAINS"]

#: metrics every controller's entry of comparison.json carries
COMPARISON_KEYS = ("solve_time_median_ms", "solve_time_p95_ms", "solve_time_max_ms", "solver_failures",
                   "at_bound_fraction")


#: how the fixed-gain baseline is tuned in a comparison (``pid_gains``)
PID_GAINS = ("mrac", "scenario")


def pid_gains_from_mrac(mrac, omega_default) -> dict:
    """The ``[controller.pid]`` keys that give the baseline the MRAC's designed error dynamics.

    The MRAC's law (thesis (3.2)) makes η̃̈ + K_d η̃̇ + K_p η̃ = 0 with its model exact; the baseline's
    computed torque makes η̃̈ + 2ζω η̃̇ + ω² η̃ = 0. So ω = √K_p, ζ = K_d / (2√K_p) in every DOF with K_p > 0
    (elsewhere the vessel's automatic ω and ζ = 1), and the same controlled DOFs: the two then differ only
    in adaptation (the MRAC's θ̂ against the baseline's fixed nominal model and integral).
    """
    kp, kd = np.asarray(mrac.K_p, float), np.asarray(mrac.K_d, float)
    pos = kp > 0
    root = np.sqrt(np.where(pos, kp, 1.0))
    omega = np.where(pos, root, np.asarray(omega_default, float))
    zeta = np.where(pos, np.maximum(kd, 1e-9) / (2 * root), 1.0)
    dofs = ("surge", "sway", "heave", "roll", "pitch", "yaw")
    return {"omega": omega.tolist(), "zeta": zeta.tolist(),
            "controlled_dofs": [d for d, c in zip(dofs, np.asarray(mrac.controlled, bool) & pos) if c]}


def _matched_pid(scenario_path, over: dict, sc):
    """The pid scenario re-loaded with the MRAC's error dynamics, unless its own table sets the gains or it
    has no MRAC table."""
    own = (sc.raw.get("controller") or {}).get("pid") or {}
    if sc.mrac is None or any(k in own for k in ("omega", "zeta", "controlled_dofs")):
        return sc
    matched = pid_gains_from_mrac(sc.mrac, sc.pid.omega)
    ctl = copy.copy(over["controller"])  # copies keep the --set tables' name for their errors
    ctl["pid"] = dict(ctl.get("pid") or {}, **matched)
    over = copy.copy(over)
    over["controller"] = ctl
    return load_scenario(scenario_path, overrides=over)


def fly_controllers(scenario_path, controllers, overrides=None, progress=False, warn=None, engine="auto",
                    pid_gains: str = "mrac") -> dict:
    """Fly the scenario once per controller on the same seed (``engine`` as in :func:`~rovctl.mission.simulate.run`);
    write nothing.

    Every controller's scenario is loaded and checked (:func:`preflight`) before any is flown. With
    ``pid_gains = "mrac"`` (the default) the fixed-gain baseline flies the MRAC's designed error dynamics
    (:func:`pid_gains_from_mrac`) where the scenario has an MRAC table and its ``[controller.pid]`` sets no
    gains; ``"scenario"`` flies the scenario's own (or the vessel's automatic) gains.

    Returns
    -------
    dict
        {controller: :class:`~rovctl.mission.results.RunResult`}, in the order of ``controllers``.
    """
    scenarios = {}
    for name in controllers:
        over = copy.copy(overrides) if overrides else {}  # copies keep the --set tables' name for their errors
        ctl = over.get("controller", {})
        if not isinstance(ctl, dict):
            raise InputError(f"must be a table of controller keys, got {ctl!r}", "--set", "controller")
        ctl = copy.copy(ctl)
        ctl["type"] = name
        over["controller"] = ctl
        scenarios[name] = load_scenario(scenario_path, overrides=over)
        if name == "pid" and pid_gains == "mrac":
            scenarios[name] = _matched_pid(scenario_path, over, scenarios[name])
        preflight(scenarios[name])
    return {name: run(sc, progress=progress, warn=warn, engine=engine) for name, sc in scenarios.items()}


def comparison_metrics(results) -> dict:
    """{controller: metrics} as comparison.json holds them (every :data:`COMPARISON_KEYS` present)."""
    summary = {}
    for name, res in results.items():
        m = dict(res.metrics)
        for k in COMPARISON_KEYS:
            m.setdefault(k, float("nan"))
        summary[name] = m
    return summary


def write_comparison(results, out_dir, plots=True) -> dict:
    """Write DIR/<controller>/ (run folders), DIR/comparison.json and, with ``plots``, the plots.

    The results are all written before the first plot is drawn. Returns the comparison.
    """
    out = Path(out_dir)
    for name, res in results.items():
        write_run(res, out / name, plots=False)
    summary = comparison_metrics(results)
    write_json(out / "comparison.json", summary)
    if plots:
        for name, res in results.items():
            write_plots(res, out / name)
        _overlay(out / "plots", results)
    return summary


def compare(scenario_path, controllers, out_dir, overrides=None, progress=False, plots=True, warn=None,
            pid_gains: str = "mrac") -> dict:
    """Run the scenario once per controller (same seed); write the run folders and comparison.json.

    ``pid_gains``: see :func:`fly_controllers`. Returns the comparison as {controller: metrics}.
    """
    if pid_gains not in PID_GAINS:
        raise InputError(f"must be one of {', '.join(PID_GAINS)}, got {pid_gains!r}", key="--pid-gains")
    results = fly_controllers(scenario_path, controllers, overrides, progress=progress, warn=warn,
                              pid_gains=pid_gains)
    return write_comparison(results, out_dir, plots=plots)


def plot_comparison(results, out_dir) -> list[Path]:
    """The overlay plots of a comparison, ``out_dir/xy_path.png`` and ``out_dir/errors.png``, from the
    runs ({controller: RunResult}); returns their paths."""
    _overlay(Path(out_dir), results)
    return [Path(out_dir) / "xy_path.png", Path(out_dir) / "errors.png"]


def _overlay(out: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plotting import plot_sampled

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 6))
    for name, r in results.items():
        ax.plot(r.column("y"), r.column("x"), label=name, lw=1.0)
    first = next(iter(results.values()))
    ax.plot(first.column("y_d"), first.column("x_d"), "k--", lw=0.8, label="desired")
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "xy_path.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    for name, r in results.items():
        t = r.column("t")
        e = np.linalg.norm(np.column_stack([r.column(c) - r.column(c + "_d") for c in ("x", "y", "z")]), axis=1)
        axes[0].plot(t, e, label=name, lw=0.9)
        epsi = wrap_angle(r.column("psi") - r.column("psi_d"))
        axes[1].plot(t, epsi, label=name, lw=0.9)
        axes[2].plot(t, r.column("saturated"), label=name, lw=0.9)
        # solve times are logged on the controller's samples only (NaN between): plot the samples
        plot_sampled(axes[3], t, r.column("solve_time_s") * 1e3, ".", ms=1.5, label=name)
    axes[0].set_ylabel("‖p − p_d‖ [m]")
    axes[1].set_ylabel(r"$\tilde{\psi}$ [rad]")
    axes[2].set_ylabel("thrusters at bound")
    axes[3].set_yscale("log")
    axes[3].set_ylabel("compute [ms]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=110)
    plt.close(fig)
