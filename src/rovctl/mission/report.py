"""Plots of a run folder: the thesis figure set and, for surveys, the map and the altitude profile.

Plotting reads results only (the labelled time series and what the run recorded); it never
recomputes dynamics.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..vessel.params import DOF_NAMES, ETA_NAMES, NU_NAMES, TAU_NAMES  # noqa: E402
from ..plotting import literal  # noqa: E402
from ..vessel.model import wrap_angle

__all__ = ["plot_run", "plot_panels", "theta_unit", "percent"]

_UNITS_ETA = ("m", "m", "m", "rad", "rad", "rad")
_UNITS_NU = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")
_UNITS_TAU = ("N", "N", "N", "N·m", "N·m", "N·m")

#: the states as mathtext symbols (a combining accent after a name, "phi" + "\u0303", draws as "phĩ")
_SYMBOL = {"x": "x", "y": "y", "z": "z", "phi": r"\phi", "theta": r"\theta", "psi": r"\psi",
           "u": "u", "v": "v", "w": "w", "p": "p", "q": "q", "r": "r"}


def _tilde(name: str) -> str:
    """The error of state ``name`` as mathtext: ``$\\tilde{\\phi}$``."""
    return rf"$\tilde{{{_SYMBOL[name]}}}$"


#: the units of θ's groups by DOF (thesis (2.2)-(2.3): τ in N for DOFs 1-3, N·m for 4-6)
_THETA_UNITS = {
    "D_l": ("N·s/m", "N·m·s/rad"),
    "D_q": ("N·s²/m²", "N·m·s²/rad²"),
    "K_cd": ("N/m", "N·m/rad"),
    "w": ("N", "N·m"),
}


def theta_unit(name: str) -> str:
    """The SI unit of the θ entry ``name`` (``"M_15"`` → ``"kg·m"``, ``"D_q_4"`` → ``"N·m·s²/rad²"``).

    M_ij couples DOF i and j: kg between translations, kg·m across, kg·m² between rotations; the
    diagonal groups take the unit of their DOF (1-3 translational, 4-6 rotational); the restoring
    parameters are W − B (N) and the moment arms times weight (N·m).
    """
    if name.startswith("M_") and len(name) == 4:
        rot = sum(int(c) > 3 for c in name[2:])
        return ("kg", "kg·m", "kg·m²")[rot]
    group, _, dof = name.rpartition("_")
    if group in _THETA_UNITS and dof.isdigit():
        return _THETA_UNITS[group][int(dof) > 3]
    if name == "W_minus_B":
        return "N"
    if name.endswith("W_minus_xbB") or name.endswith("W_minus_ybB") or name.endswith("W_minus_zbB"):
        return "N·m"
    return "SI"


def percent(fraction) -> str:
    """A fraction as a percentage with two decimals, but never rounded up to "100.00 %" (or down to
    "0.00 %") when it is not exactly 1 (or 0): more digits are shown until it reads as what it is
    (0.99966 → "99.97 %", 0.999996 → "99.9996 %")."""
    if fraction is None or not np.isfinite(fraction):
        return "n/a"
    v = 100.0 * float(fraction)
    for digits in range(2, 10):
        text = f"{v:.{digits}f}"
        if (float(text) < 100.0 or v >= 100.0) and (float(text) > 0.0 or v <= 0.0):
            return f"{text} %"
    return f"{v:.10g} %"


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def plot_panels(t, series: dict, labels, units, path, title: str, ncols: int = 2) -> None:
    """One panel per column of the arrays in ``series`` (label → (n, k) array)."""
    k = len(labels)
    nrows = int(np.ceil(k / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(11, 2.3 * nrows), sharex=True, squeeze=False)
    for j in range(k):
        ax = axes[j // ncols][j % ncols]
        for name, arr in series.items():
            ax.plot(t, arr[:, j], label=name, lw=1.0)
        ax.set_ylabel(f"{labels[j]} [{units[j]}]")
        ax.grid(alpha=0.3)
    for j in range(k, nrows * ncols):
        axes[j // ncols][j % ncols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if len(series) > 1:
        axes[0][0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, Path(path))


def _shade_modes(axes, t, mode) -> None:
    """Shade the supervisor's safe state (orange) and the aborted mission (grey) on every panel."""
    if mode is None or not np.any(mode > 0):
        return
    for value, colour, label in ((1, "orange", "safe state"), (2, "0.5", "aborted")):
        on = np.r_[False, mode == value, False]
        starts, ends = np.flatnonzero(np.diff(on.astype(int)) == 1), np.flatnonzero(np.diff(on.astype(int)) == -1)
        for i, (a, b) in enumerate(zip(starts, ends)):
            for j, ax in enumerate(axes):
                ax.axvspan(t[a], t[min(b, len(t) - 1)], color=colour, alpha=0.25, lw=0,
                           label=label if (i == 0 and j == 0) else None)
    axes[0].legend(fontsize=8)


def _cols(result, names):
    idx = [result.columns.index(n) for n in names]
    return result.data[:, idx]


def plot_run(out_dir, result) -> list[Path]:
    """Write the run's plots to ``out_dir/plots``; return their paths."""
    out = Path(out_dir) / "plots"
    written = []
    d = result.data
    t = d[:, 0]
    eta = _cols(result, ETA_NAMES)
    eta_d = _cols(result, [f"{n}_d" for n in ETA_NAMES])
    nu = _cols(result, NU_NAMES)
    nu_d = _cols(result, [f"{n}_d" for n in NU_NAMES])
    e = eta - eta_d
    e[:, 5] = wrap_angle(e[:, 5])

    # xy path (thesis Fig. 4.1)
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(eta[:, 1], eta[:, 0], label="vehicle", lw=1.2)
    ax.plot(eta_d[:, 1], eta_d[:, 0], "--", label="desired", lw=1.0)
    g = result.extra.get("guidance")
    wps = getattr(g, "waypoints", None)
    if wps is not None and len(wps):
        wps = np.asarray(wps)
        ax.plot(wps[:, 1], wps[:, 0], "ko", ms=4, label="waypoints")
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"{literal(result.scenario.name)}: path in the horizontal plane")
    _save(fig, out / "xy_path.png")
    written.append(out / "xy_path.png")

    panels = [
        ("eta.png", {r"$\eta$": eta, r"$\eta_d$": eta_d}, ETA_NAMES, _UNITS_ETA,
         r"$\eta$ and $\eta_d$ (thesis Fig. 4.2)"),
        ("eta_error.png", {r"$\tilde{\eta}$": e}, [_tilde(n) for n in ETA_NAMES], _UNITS_ETA,
         r"$\tilde{\eta} = \eta - \eta_d$ (thesis Fig. 4.3)"),
        ("nu.png", {r"$\nu$": nu, r"$\nu_d$": nu_d}, NU_NAMES, _UNITS_NU, r"$\nu$ and $\nu_d$ (thesis Fig. A.1)"),
        ("nu_error.png", {r"$\tilde{\nu}$": nu - nu_d}, [_tilde(n) for n in NU_NAMES], _UNITS_NU,
         r"$\tilde{\nu} = \nu - \nu_d$ (thesis Fig. A.2)"),
        ("tau.png", {"applied": _cols(result, TAU_NAMES),
                     "commanded": _cols(result, ["tau_cmd_" + n[4:] for n in TAU_NAMES])},
         TAU_NAMES, _UNITS_TAU, "τ (thesis Fig. A.3)"),
    ]
    for fname, series, labels, units, title in panels:
        plot_panels(t, series, labels, units, out / fname, title)
        written.append(out / fname)

    thr = result.scenario.params.thruster_names
    rpm = _cols(result, [f"rpm_{n}" for n in thr])
    force = _cols(result, [f"u_{n}" for n in thr])
    plot_panels(t, {"rpm": rpm}, list(thr), ["rpm"] * len(thr), out / "rpm.png", "Thruster speeds (thesis Fig. 5.6)")
    plot_panels(t, {"u": force}, list(thr), ["N"] * len(thr), out / "thrust.png", "Thruster forces")
    written += [out / "rpm.png", out / "thrust.png"]

    if result.theta_names:
        names = list(result.theta_names)
        th = _cols(result, [f"theta_hat_{n}" for n in names])
        hat = r"$\hat{\theta}$"
        groups = {
            "theta_M.png": ([n for n in names if n.startswith("M_")], f"{hat}: entries of M (thesis Figs. A.4–A.9)"),
            "theta_D_l.png": ([n for n in names if n.startswith("D_l_")], f"{hat}: D_l (thesis Figs. A.10–A.15)"),
            "theta_D_q.png": ([n for n in names if n.startswith("D_q_")], f"{hat}: D_q (thesis Fig. A.16)"),
            "theta_w.png": ([n for n in names if n.startswith("w_")], f"{hat}: w (thesis Fig. A.17)"),
            "theta_K_cd.png": ([n for n in names if n.startswith("K_cd_")], f"{hat}: K_cd (thesis Fig. A.18)"),
            "theta_g.png": ([n for n in names if "W" in n], f"{hat}: restoring parameters (thesis Fig. A.19)"),
        }
        for fname, (sel, title) in groups.items():
            if fname == "theta_M.png":
                # one panel per row of M, each with that row's entries (thesis plots rows of M)
                fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
                for r in range(6):
                    ax = axes[r // 2][r % 2]
                    for c in range(6):
                        a, b = min(r, c) + 1, max(r, c) + 1
                        n = f"M_{a}{b}"
                        ax.plot(t, th[:, names.index(n)], lw=1.0, label=f"M_{r + 1}{c + 1} [{theta_unit(n)}]")
                    row_units = ", ".join(dict.fromkeys(theta_unit(f"M_{min(r, c) + 1}{max(r, c) + 1}") for c in range(6)))
                    ax.set_ylabel(f"row {r + 1} ({DOF_NAMES[r]}) [{row_units}]")
                    ax.grid(alpha=0.3)
                    ax.legend(fontsize=6, ncol=3)
                for ax in axes[-1]:
                    ax.set_xlabel("t [s]")
                fig.suptitle(title)
                fig.tight_layout()
                _save(fig, out / fname)
            else:
                fig, ax = plt.subplots(figsize=(9, 3.5))
                for n in sel:
                    ax.plot(t, th[:, names.index(n)], lw=1.0, label=f"{n} [{theta_unit(n)}]")
                ax.set_ylabel(f"{hat} [{', '.join(dict.fromkeys(theta_unit(n) for n in sel))}]")
                ax.set_xlabel("t [s]")
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7, ncol=3)
                ax.set_title(title)
                fig.tight_layout()
                _save(fig, out / fname)
            written.append(out / fname)

    if "altitude" in result.columns:
        written += _plot_survey(out, result, t, eta)
    if result.metrics.get("events"):
        written.append(_plot_supervision(out, result, t))
    return written


def _plot_supervision(out: Path, result, t) -> Path:
    """``supervisor.png``: the first supervised episode, from 30 s before its first event to 30 s
    after its last (or the end of the run), with what the vehicle saw and what it did."""
    events = result.metrics["events"]
    c, d = result.columns, result.data
    first = events[0]["t"]
    last = next((e["t"] for e in events if e["event"] in ("resume", "abort") and e["t"] > first), t[-1])
    win = (t >= first - 30.0) & (t <= last + 30.0)
    tw = t[win]
    survey = "altitude" in c
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    if survey:
        axes[0].plot(tw, d[win, c.index("altitude")], label="altitude (true)")
        axes[0].plot(tw, d[win, c.index("altitude_est")], ".", ms=2, label="altitude (sonar estimate, held)")
        floor = getattr(result.scenario.supervisor, "min_altitude", None)
        if floor is not None:
            axes[0].axhline(floor, color="r", lw=0.8, ls=":", label=f"floor {floor:g} m")
        axes[0].set_ylabel("altitude [m]")
        axes[1].plot(tw, d[win, c.index("seabed_depth")], label="seabed depth (true)")
    else:
        axes[0].plot(tw, np.hypot(d[win, c.index("x")] - d[win, c.index("x_d")],
                                  d[win, c.index("y")] - d[win, c.index("y_d")]), label="horizontal error (true)")
        axes[0].set_ylabel("error [m]")
    axes[1].plot(tw, d[win, c.index("z")], label="vehicle depth z")
    axes[1].plot(tw, d[win, c.index("z_d")], "--", label="z_d")
    axes[1].invert_yaxis()
    axes[1].set_ylabel("depth [m]")
    axes[2].plot(tw, d[win, c.index("u")], label="surge speed u")
    axes[2].plot(tw, d[win, c.index("u_d")], "--", label="u_d")
    axes[2].set_ylabel("speed [m/s]")
    axes[2].set_xlabel("t [s]")
    _shade_modes(axes, tw, d[win, c.index("mode")])
    for e in events:
        if tw[0] <= e["t"] <= tw[-1]:
            for ax in axes:
                ax.axvline(e["t"], color="k", lw=0.6)
            axes[0].annotate(e["event"], (e["t"], 1.0), xycoords=("data", "axes fraction"), fontsize=8,
                             xytext=(2, -10), textcoords="offset points")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    reason = literal(events[0]["reason"])
    fig.suptitle(f"{literal(result.scenario.name)}: supervisor\n{reason}", fontsize=10)
    fig.tight_layout()
    _save(fig, out / "supervisor.png")
    return out / "supervisor.png"


#: the coverage raster's colours (RGBA): imaged cells green, cells not imaged red, both opaque enough
#: to read on the grey seabed and in the legend's white box
_IMAGED = (0.1, 0.65, 0.2, 0.5)
_NOT_IMAGED = (0.85, 0.1, 0.1, 0.9)


def _plot_survey(out: Path, result, t, eta) -> list[Path]:
    written = []
    seabed = result.extra.get("seabed")
    cov = result.extra.get("coverage")
    lines = result.extra.get("lines") or []
    fig, ax = plt.subplots(figsize=(8, 7))
    if seabed is not None and hasattr(seabed, "grid_xy"):
        X, Y, Z = seabed.grid_xy()
        # the seabed in greys, so the coverage raster's colours stand out on it
        cs = ax.contourf(Y, X, Z, levels=20, cmap="Greys", alpha=0.75)
        fig.colorbar(cs, ax=ax, label="seabed depth [m]")
    if cov is not None:
        cx, cy, covered = cov.cell_centres()
        ol = np.asarray(cov.outline())
        ax.plot(np.r_[ol[:, 1], ol[0, 1]], np.r_[ol[:, 0], ol[0, 0]], "k-", lw=1.2, label="survey rectangle")
        # the raster itself, cell by cell (a quadrilateral mesh: any survey heading): imaged cells in
        # green, cells not imaged in red, each with a legend entry of its own in the same colour
        from matplotlib.colors import ListedColormap
        from matplotlib.patches import Patch

        state = np.where(covered, 1.0, 0.0)
        ax.pcolormesh(cy, cx, state, shading="nearest", cmap=ListedColormap([_NOT_IMAGED, _IMAGED]),
                      vmin=0.0, vmax=1.0, rasterized=True)
        handles = [Patch(facecolor=_IMAGED, edgecolor="0.2", label="imaged")]
        if not covered.all():
            handles.append(Patch(facecolor=_NOT_IMAGED, edgecolor="0.2", label="not imaged"))
    for i, ln in enumerate(lines):
        a, b = np.asarray(ln.start), np.asarray(ln.end)
        ax.plot([a[1], b[1]], [a[0], b[0]], ls="--", color="tab:orange", lw=0.8, label="survey lines" if i == 0 else None)
    ax.plot(eta[:, 1], eta[:, 0], color="tab:blue", lw=1.0, label="vehicle")
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    frac_text = percent(result.metrics.get("coverage_fraction"))
    ax.set_title(f"{literal(result.scenario.name)}: path over the seabed, coverage {frac_text}")
    ax.legend(handles=ax.get_legend_handles_labels()[0] + (handles if cov is not None else []),
              loc="upper right", fontsize=8)
    fig.tight_layout()
    _save(fig, out / "survey_map.png")
    written.append(out / "survey_map.png")

    c = result.columns
    d = result.data
    fig, axes = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    axes[0].plot(t, d[:, c.index("altitude")], label="altitude (true)")
    axes[0].plot(t, d[:, c.index("altitude_est")], label="altitude (sonar estimate)", alpha=0.7)
    axes[0].plot(t, d[:, c.index("altitude_ref")], "k--", label="setpoint (on line)")
    axes[0].set_ylabel("altitude [m]")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, d[:, c.index("seabed_depth")], label="seabed depth")
    axes[1].plot(t, d[:, c.index("z")], label="vehicle depth z")
    axes[1].plot(t, d[:, c.index("z_d")], "--", label="z_d")
    axes[1].invert_yaxis()
    axes[1].set_ylabel("depth [m]")
    axes[1].legend(fontsize=8)
    axes[2].plot(t, d[:, c.index("cross_track")])
    axes[2].set_ylabel("cross-track [m]")
    axes[2].set_xlabel("t [s]")
    floor = getattr(result.scenario.supervisor, "min_altitude", None)
    if floor is not None:
        axes[0].axhline(floor, color="r", lw=0.8, ls=":", label=f"supervisor floor {floor:g} m")
        axes[0].legend(fontsize=8)
    _shade_modes(axes, t, d[:, c.index("mode")] if "mode" in c else None)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{literal(result.scenario.name)}: bottom following, altitude profile")
    fig.tight_layout()
    _save(fig, out / "altitude.png")
    written.append(out / "altitude.png")
    return written
