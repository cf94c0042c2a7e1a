"""Survey-line geometry: lines as arrays, the order they are visited in, the segments between them
(transit or U-turn joins) and the turns an underactuated vehicle can fly."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .reference import HeadingReferenceModel, _nonnegative, _positive, wrap_to_pi

__all__ = ["as_lines", "line_visit_order", "turning_diameter", "wheel_over_distance"]


def as_lines(lines) -> np.ndarray:
    """Survey lines as an (m, 4) array [x_start, y_start, x_end, y_end] (m, NED).

    Accepts an (m, 4) or (m, 2, 2) array-like, or a sequence of objects with ``start`` and ``end``
    (each an (x, y) pair, extra coordinates ignored).
    """
    if lines is None:
        raise InputError("no survey lines given", None, "lines")
    items = list(lines)
    if items and hasattr(items[0], "start") and hasattr(items[0], "end"):
        arr = np.array([[*np.asarray(l.start, float)[:2], *np.asarray(l.end, float)[:2]] for l in items])
    else:
        arr = np.array(items, dtype=float)
        if arr.ndim == 3 and arr.shape[1:] == (2, 2):
            arr = arr.reshape(-1, 4)
    if arr.ndim != 2 or arr.shape[1] != 4 or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
        raise InputError(f"survey lines must be an (m, 4) or (m, 2, 2) array of finite numbers, got shape "
                         f"{arr.shape}", None, "lines")
    lengths = np.hypot(arr[:, 2] - arr[:, 0], arr[:, 3] - arr[:, 1])
    if np.any(lengths < 1e-6):
        raise InputError(f"survey line {int(np.argmin(lengths))} has zero length", None, "lines")
    return arr


@dataclass(frozen=True)
class _Segment:
    ax: float
    ay: float
    L: float
    c: float  # cos γ
    s: float  # sin γ
    course: float  # γ (rad)
    line: int  # survey-line index this segment is, or leads to
    is_line: bool
    turn: bool = False  # the run-out or the crossing of a U-turn

    def coords(self, x: float, y: float) -> tuple[float, float]:
        """(along-track, cross-track) of (x, y); cross-track positive to starboard (Fossen 2011 eq. 10.57)."""
        dx, dy = x - self.ax, y - self.ay
        return dx * self.c + dy * self.s, -dx * self.s + dy * self.c


def _segment(ax, ay, bx, by, line, is_line, turn=False) -> _Segment:
    ax, ay, bx, by = float(ax), float(ay), float(bx), float(by)
    dx, dy = bx - ax, by - ay
    L = math.hypot(dx, dy)
    return _Segment(ax, ay, L, dx / L, dy / L, math.atan2(dy, dx), line, is_line, turn)


@functools.lru_cache(maxsize=8)
def _heading_step_fraction(omega: float, zeta: float) -> tuple[np.ndarray, float]:
    """Unit step response f(t) of the heading reference model (4.1) from rest, sampled exactly
    (the model's own ZOH discretisation) until it has settled; returns (f, sample time).

    Computed once per (ω, ζ) in a process (read-only): every survey plans its lines and wheel-over
    points with it, twice per run (guidance and shadow ILOS), and a campaign's runs share it."""
    dt = 0.02 / omega
    slowest = omega * (zeta - math.sqrt(zeta * zeta - 1.0)) if zeta > 1.0 else zeta * omega
    n = int(math.ceil(40.0 / slowest / dt)) + 1  # e^(−40): settled to round-off
    m = HeadingReferenceModel(omega, zeta)
    f = np.empty(n)
    f[0] = 0.0
    for k in range(1, n):
        f[k] = m.step(dt, 1.0)[0]
    f.setflags(write=False)
    return f, dt


def _trapezoid(y: np.ndarray, dt: float) -> float:
    return float(dt * (np.sum(y) - 0.5 * (y[0] + y[-1])))


def turning_diameter(U: float, omega: float = 0.2, zeta: float = 1.0) -> float:
    """Diameter (m) of the 180° turn flown at speed U by a vehicle whose heading follows the heading
    reference model (4.1) for a step of ψ_r by π, in still water.

    The heading is ψ(t) = π f(t) with f the model's unit step response; the vehicle's displacement
    across its original track is D = U ∫₀^∞ sin(π f(t)) dt (the tactical diameter of the turn).
    For ζ = 1, D = 2.79 U/ω: 4.2 m at 0.3 m/s with ω = 0.2 rad/s. A current adds its drift over the
    turn when the turn is downstream and removes it upstream, so in a cross-current the turns
    alternate between wider and tighter than D; survey lines joined by a turn should be at least D
    apart (see :func:`line_visit_order`).

    Parameters
    ----------
    U : float
        Speed through the water (m/s), ≥ 0.
    omega, zeta : float
        Natural frequency (rad/s) and damping ratio of the heading reference model.

    Returns
    -------
    float
        m.
    """
    U = _nonnegative(U, "U")
    f, dt = _heading_step_fraction(_positive(omega, "omega"), _positive(zeta, "zeta"))
    return U * _trapezoid(np.sin(math.pi * f), dt)


def wheel_over_distance(delta: float, U: float, omega: float = 0.2, zeta: float = 1.0) -> float:
    """Distance (m) before a corner of the path at which to start the turn (the wheel-over point).

    A vehicle at speed U whose heading follows the heading reference model (4.1) after a step of
    ψ_r by ``delta`` at the corner settles on a track parallel to the new leg but offset from it by
    e = U ∫₀^∞ sin(|δ| (1 − f(t))) dt (f the unit step response; for ζ = 1, 1 − f = (1 + ωt)e^(−ωt)),
    on the outside of the turn. Switching to the new leg a distance w = e / sin|δ| earlier along
    the old leg removes that offset: the turn then ends on the new leg (Fossen 2011 §10.3.2:
    the switch to the next leg happens before the corner, inside a circle of acceptance). For small
    corners w → 2ζU/ω (the model's lag times the speed, 3 m at 0.3 m/s, ω = 0.2); for a right angle
    w = 2.57 U/ω (3.9 m) at ζ = 1. Undefined for δ → ±π (parallel legs): ``inf`` there.

    Parameters
    ----------
    delta : float
        Change of course at the corner (rad).
    U : float
        Speed (m/s).
    omega, zeta : float
        Heading reference model (4.1).

    Returns
    -------
    float
        m, ≥ 0 (0 for a straight continuation).
    """
    d = abs(wrap_to_pi(float(delta)))
    if d < 1e-9:
        return 0.0
    if math.pi - d < 1e-6:
        return math.inf
    U = _nonnegative(U, "U")
    f, dt = _heading_step_fraction(_positive(omega, "omega"), _positive(zeta, "zeta"))
    return U * _trapezoid(np.sin(d * (1.0 - f)), dt) / math.sin(d)


_LINE_ORDERS = ("sequential", "racetrack")
_TURNS = ("transit", "u_turn")


def line_visit_order(lines, order: str = "sequential", min_span: float = 0.0) -> tuple[tuple[int, bool], ...]:
    """The order in which survey lines are flown, and which of them are flown end to start.

    ``"sequential"``: as given, each line in its own direction (the lawn-mower order, with turns
    of one line spacing).

    ``"racetrack"`` (interleaved, skip-line order): for a vehicle that cannot turn within one line
    spacing (an underactuated vehicle's turning diameter, :func:`turning_diameter`, is several
    spacings). The lines are ranked by their across-track offset b (along the normal of line 0)
    and, with s̄ the mean spacing, each turn must skip m = ⌈min_span / s̄⌉ ranks:

    * if n ≥ 3m − 1: every m-th line in ascending rank (ranks 0, m, 2m, …), then the next residue
      (1, m + 1, …), and so on — turns of m ranks, and m − 1 returns of at least n − 2m + 1 ≥ m
      ranks;
    * else if n ≥ 2m: the two halves interleaved, upper first (h, 0, h + 1, 1, …, h = ⌊n/2⌋):
      turns of h and h + 1 ≥ m ranks;
    * else no order reaches the span (the middle rank has no line m ranks away); the interleaved
      halves give the largest achievable minimum, ⌊n/2⌋ ranks.

    Every line is flown once; the first keeps its direction and every following line is flown
    from the end nearer to where the previous line ended, so directions alternate as in a
    lawn-mower and each turn joins the two lines' ends on the same side.

    Parameters
    ----------
    lines : array_like
        Survey lines, see :func:`as_lines`.
    order : {"sequential", "racetrack"}
    min_span : float
        Least across-track distance (m) between consecutively flown lines ("racetrack"), ≥ 0.

    Returns
    -------
    tuple of (int, bool)
        (index into ``lines``, flown reversed) in flying order.
    """
    arr = as_lines(lines)
    if order not in _LINE_ORDERS:
        raise InputError(f"line order must be one of {', '.join(_LINE_ORDERS)}, got {order!r}", None, "line_order")
    min_span = _nonnegative(min_span, "min_span", None, "turn_diameter")
    n = arr.shape[0]
    if order == "sequential":
        return tuple((k, False) for k in range(n))
    d0 = arr[0, 2:] - arr[0, :2]
    normal = np.array([-d0[1], d0[0]]) / math.hypot(d0[0], d0[1])
    b = 0.5 * (arr[:, :2] + arr[:, 2:]) @ normal
    rank = np.argsort(b, kind="stable")
    spacing = (b[rank[-1]] - b[rank[0]]) / (n - 1) if n > 1 else 0.0
    m = 1 if spacing <= 1e-9 else max(1, int(math.ceil(min_span / spacing - 1e-9)))
    if m == 1:
        seq = list(range(n))
    elif n >= 3 * m - 1:
        seq = [r + m * i for r in range(m) for i in range((n - 1 - r) // m + 1)]
    else:
        h = n // 2
        upper, lower = list(range(h, n)), list(range(h))
        seq = [v for pair in zip(upper, lower) for v in pair] + upper[len(lower):]
    out = []
    end = None
    for r in seq:
        k = int(rank[r])
        start_k, end_k = arr[k, :2], arr[k, 2:]
        rev = end is not None and np.hypot(*(end_k - end)) < np.hypot(*(start_k - end))
        out.append((k, bool(rev)))
        end = start_k if rev else end_k
    return tuple(out)


def _segments(x0: float, y0: float, lines: np.ndarray, join: str, lead_in: float, turn: str = "transit",
              order=None) -> list[_Segment]:
    """Transit (start → line 0), [lead-in 0], line 0, transit (end 0 → lead-in 1), [lead-in 1],
    line 1, …. A lead-in is the line's own extension of length ``lead_in`` before its start
    (flown as part of the approach, not on the line). Transits shorter than 1 mm are dropped;
    ``join = "los"`` drops the first transit (line 0, or its lead-in, is joined by LOS).

    ``turn = "u_turn"``: between lines, the transit is replaced by a run-out along the finished
    line's extension to abreast of the next lead-in's start, then a crossing at right angles to
    the finished line onto that start (two corners of ≈ 90° instead of a hairpin).

    ``order``: (line index, reversed) pairs in flying order (:func:`line_visit_order`; default
    the given order). Every segment records the index of the survey line it is or leads to."""
    segs: list[_Segment] = []
    px, py = x0, y0
    prev_dir = None
    if order is None:
        order = tuple((k, False) for k in range(lines.shape[0]))
    for n_visit, (i, rev) in enumerate(order):
        xs, ys, xe, ye = lines[i]
        if rev:
            xs, ys, xe, ye = xe, ye, xs, ys
        L = math.hypot(xe - xs, ye - ys)
        ux, uy = (xe - xs) / L, (ye - ys) / L
        ls_x, ls_y = xs - lead_in * ux, ys - lead_in * uy
        if turn == "u_turn" and prev_dir is not None:
            a = (ls_x - px) * prev_dir[0] + (ls_y - py) * prev_dir[1]
            if a > 1e-3:  # run-out along the finished line
                segs.append(_segment(px, py, px + a * prev_dir[0], py + a * prev_dir[1], i, False, True))
                px, py = px + a * prev_dir[0], py + a * prev_dir[1]
        if math.hypot(ls_x - px, ls_y - py) > 1e-3 and not (n_visit == 0 and join == "los"):
            segs.append(_segment(px, py, ls_x, ls_y, i, False, turn == "u_turn" and prev_dir is not None))
        if lead_in > 0.0:
            segs.append(_segment(ls_x, ls_y, xs, ys, i, False))
        segs.append(_segment(xs, ys, xe, ye, i, True))
        px, py = xe, ye
        prev_dir = (ux, uy)
    return segs
