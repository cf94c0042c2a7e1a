"""Shared plot helpers: per-DOF panels of 12-state time series, written atomically.

Plotting reads results only. Figures are built with :class:`matplotlib.figure.Figure` and the Agg
canvas directly (no pyplot, so no global figure state and no display backend is needed), and are
written with :func:`rovctl.io.atomic_write`, so a failed plot never leaves a half-written file.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .io import atomic_write
from .vessel.params import DOF_NAMES, ETA_NAMES, NU_NAMES

__all__ = ["plot_dof_panels", "dof_panels_figure", "figure_png_bytes", "save_figure", "literal", "plot_sampled"]


def literal(text) -> str:
    """A user's string (a scenario or campaign name, a file name) made safe to show in a figure:
    matplotlib reads ``$…$`` as mathtext, so a name such as ``"bad $\\frac{$ x"`` would raise while
    the figure is drawn, after all the work is done. Dollar signs are escaped; nothing else is."""
    text = "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in str(text))  # no glyph for a control code
    return text.replace("$", r"\$")


#: the run plots' convention (rovctl.mission.report): SI units, angles in rad, rates in rad/s, "name [unit]"
_UNITS = ("m", "m", "m", "rad", "rad", "rad", "m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")


def plot_sampled(ax, t, y, *args, **kwargs):
    """Plot the samples of ``y`` that have a value (finite), joined: a quantity logged on some rows
    only (an NMPC's solve time at its own rate, NaN in between) would otherwise draw nothing, every
    NaN breaking the line. Returns what ``ax.plot`` returns.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    t, y : array_like, shape (n,)
    *args, **kwargs
        Passed to ``ax.plot`` (format, label, …).
    """
    t, y = np.asarray(t, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    keep = np.isfinite(y)
    return ax.plot(t[keep], y[keep], *args, **kwargs)


def _as_series(t, value):
    """(t_s, X_s) for one series: ``value`` is an (n, 12) array on ``t`` or a pair (t_s, X_s)."""
    if isinstance(value, tuple) and len(value) == 2:
        ts, X = value
    else:
        ts, X = t, value
    ts = np.asarray(ts, dtype=float).ravel()
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] != 12 or X.shape[0] != ts.size:
        raise ValueError(f"a series must be ({ts.size}, 12) on its time axis, got {X.shape}")
    return ts, X


def dof_panels_figure(t, series: Mapping[str, object], title: str = "", yscale: str = "linear") -> Figure:
    """A 6 × 2 grid: per DOF (rows) its position or angle (left) and its velocity (right).

    Parameters
    ----------
    t : array_like, shape (n,)
        Time, s, shared by the series given as plain arrays.
    series : mapping label -> array (n, 12) or (t_s, X_s)
        States in the order x, y, z, φ, θ, ψ, u, v, w, p, q, r (SI units, rad). A series may carry
        its own time axis as a pair. Columns that are all NaN (a state that was not logged) are
        not drawn. The first series is drawn solid, later ones dashed, so a simulated series
        given first stays visible over a logged one.
    title : str
    yscale : {"linear", "log"}
        The panels' vertical scale ("log" for magnitudes of errors spanning many decades; values
        that are not positive are left out by matplotlib).

    Returns
    -------
    matplotlib.figure.Figure
        In the run plots' units (:mod:`rovctl.mission.report`): m, rad, m/s, rad/s.
    """
    fig = Figure(figsize=(11, 13), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(6, 2, sharex=True)
    styles = ("-", "--", ":", "-.")
    positive = np.zeros(12, dtype=bool)  # a log scale needs a positive value to show
    for k, (label, value) in enumerate(series.items()):
        ts, X = _as_series(t, value)
        for col in range(12):
            y = X[:, col]
            if not np.any(np.isfinite(y)):
                continue
            positive[col] |= bool(np.any(y[np.isfinite(y)] > 0))
            ax = axes[col % 6, col // 6]
            ax.plot(ts, y, styles[k % len(styles)], lw=1.2 if k == 0 else 1.0, label=label)
    for col in range(12):
        ax = axes[col % 6, col // 6]
        name = (ETA_NAMES + NU_NAMES)[col]
        ax.set_ylabel(f"{name} [{_UNITS[col]}]")
        if yscale != "linear" and positive[col]:  # an all-zero panel (an exact replay) stays linear
            ax.set_yscale(yscale)
        ax.grid(True, alpha=0.3)
        if col < 6:
            ax.set_title(DOF_NAMES[col], fontsize=9, loc="left")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        # below the panels: at the top it would share the title's line and cover a long title
        fig.legend(handles, labels, loc="outside lower center", ncols=len(labels))
    if title:
        fig.suptitle(title)
    return fig


def figure_png_bytes(fig: Figure, dpi: int = 110) -> bytes:
    """Render a figure to PNG bytes in memory (so a caller can validate before writing)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def save_figure(fig: Figure, path, dpi: int = 110) -> Path:
    """Write a figure as PNG atomically."""
    data = figure_png_bytes(fig, dpi)
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def plot_dof_panels(t, series: Mapping[str, object], path, title: str = "", dpi: int = 110) -> Path:
    """Plot 12-state series per DOF (see :func:`dof_panels_figure`) and write ``path`` (PNG).

    Example: ``plot_dof_panels(t, {"simulated": X_sim, "logged": X_log}, "out/replay.png",
    "replay of log.csv")``.
    """
    return save_figure(dof_panels_figure(t, series, title), path, dpi)
