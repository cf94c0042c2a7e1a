"""The progress bar of a run: its total is the planned mission, not the duration bound.

A scenario's ``duration`` is an upper bound (the thesis mission is planned for ≈ 976 s and bounded by
1200 s), so a bar over the bound stops at 48–80 % when the mission ends. The bar here counts simulated
seconds against the plan — the guidance's path (transits, lines, waypoint legs) at the reference speed
``U_r``, plus the settle time — grows if the run goes on past the plan (a slow turn, a safe state),
never beyond the bound, and ends at 100 % when the run ends.
"""

from __future__ import annotations

import contextlib

import numpy as np

__all__ = ["planned_duration", "MissionBar", "mission_progress"]


def planned_duration(s, guidance) -> float:
    """The mission's planned duration, s: the length of the guidance's path from the start over ``U_r``,
    plus ``settle_time``, at most ``duration``; ``duration`` when the guidance has no path (an
    excitation manoeuvre runs for its duration).

    Parameters
    ----------
    s : Scenario
    guidance : object
        The run's guidance; ``path_points() -> (n, 2)`` north/east, m, if it follows a path.
    """
    points = getattr(guidance, "path_points", None)
    if points is None:
        return float(s.duration)
    p = np.vstack([np.asarray(s.eta0[:2], dtype=float), np.asarray(points(), dtype=float).reshape(-1, 2)])
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    planned = length / float(s.guidance.U_r) + float(s.settle_time)
    return float(min(s.duration, planned)) if planned > 0 else float(s.duration)


class MissionBar:
    """A tqdm bar in simulated seconds over the planned mission (:func:`planned_duration`).

    Parameters
    ----------
    s : Scenario
    guidance : object
        See :func:`planned_duration`.
    """

    #: when the run passes the plan, the total grows to this multiple of the time flown
    GROWTH = 1.05

    def __init__(self, s, guidance):
        from tqdm import tqdm

        self.bound = float(s.duration)
        self.bar = tqdm(total=max(1, round(planned_duration(s, guidance))), unit="sim s", desc=s.name, leave=False)

    def to(self, t: float) -> None:
        """Show ``t`` simulated seconds flown."""
        n = int(min(t, self.bound))
        if n >= self.bar.total and self.bar.total < round(self.bound):  # past the plan: not done yet
            self.bar.total = min(round(self.bound), max(n + 1, round(n * self.GROWTH)))
            self.bar.refresh()
        if n > self.bar.n:
            self.bar.update(n - self.bar.n)

    def close(self, t_end: float | None = None) -> None:
        """The run ended at ``t_end`` (s): the bar ends at 100 % of it, and closes."""
        if t_end is not None:
            n = max(1, int(round(min(t_end, self.bound))))
            self.bar.total = n
            self.bar.n = n
            self.bar.refresh()
        self.bar.close()


@contextlib.contextmanager
def mission_progress(s, guidance, show: bool):
    """A :class:`MissionBar` for the block when ``show`` (nothing otherwise): yields ``to(t)``, which shows ``t``
    simulated seconds flown, and closes the bar at the last ``t`` shown when the block ends, by an exception
    too. The compiled engine's drivers report through it after every chunk."""
    bar = MissionBar(s, guidance) if show else None
    shown = [0.0]

    def to(t: float) -> None:
        shown[0] = t
        if bar is not None:
            bar.to(t)

    try:
        yield to
    finally:
        if bar is not None:
            bar.close(shown[0])
