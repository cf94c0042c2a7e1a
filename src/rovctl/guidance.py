"""Guidance: reference models, waypoint guidance (thesis §4.1.1, §4.2), line-of-sight path following
for survey lines (Fossen 2011 §10.3.2) and integral LOS for the underactuated vehicle (Børhaug,
Pavlov & Pettersen 2008), with line orders and turns an underactuated vehicle can fly
(:func:`line_visit_order`, :func:`turning_diameter`, :func:`wheel_over_distance`).

Every guidance object holds its own state and has one stepping verb,
``step(t, dt, eta, nu, z_ref=None) -> Reference``. The call follows the usual sampled-data pattern:

1. the discrete logic (acceptance cylinder, active line, done) is updated from the measured ``eta``;
2. the returned :class:`Reference` is the desired motion **at time t** (the acceleration is the one
   that holds over the coming interval, with the references ψ_r, U_r, z_r held);
3. the internal state is then advanced to ``t + dt`` with ψ_r, U_r and z_r held (zero-order hold),
   ready for the next call.

So the first call returns the initial state (η_d = η₀ with roll and pitch zero, η̇_d = 0), and
``dt`` is the time to the next call. ``t`` is accepted for the common interface; the guidance laws
are time-invariant.

Conventions (see docs/architecture.md): NED, SNAME, zyx Euler angles, SI units and radians. The
desired roll and pitch are always zero, so J(Θ_d) reduces to a rotation about z and
ν_d = J(Θ_d)⁻¹η̇_d = [R_z(ψ_d)ᵀ(ẋ_d, ẏ_d), ż_d, 0, 0, r_d]. The desired heading ψ_d is continuous
(it is not wrapped to (−π, π]); controllers should wrap the heading error, e.g. with
:func:`wrap_to_pi`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np
from scipy.linalg import expm

from .config import REQUIRED, Schema, boolean, choice, list_of, number, table
from .errors import InputError

__all__ = [
    "Reference",
    "hold_reference",
    "HeadingReferenceModel",
    "FirstOrderReference",
    "WaypointGuidance",
    "LineOfSightGuidance",
    "IntegralLOSGuidance",
    "GUIDANCE",
    "GuidanceConfig",
    "make_guidance",
    "wrap_to_pi",
    "as_lines",
    "turning_diameter",
    "wheel_over_distance",
    "line_visit_order",
]

_TWO_PI = 2.0 * math.pi


def wrap_to_pi(angle: float) -> float:
    """Wrap an angle (rad) to [−π, π)."""
    return (angle + math.pi) % _TWO_PI - math.pi


def _as_float(value, name: str, source, key) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(f"must be a number, got {value!r}", source, key or name) from None


def _positive(value, name: str, source=None, key: str | None = None) -> float:
    """A positive finite number (the schema's check; ``name`` is the key of an argument)."""
    return float(number(gt=0.0).check(_as_float(value, name, source, key), source, key or name))


def _nonnegative(value, name: str, source=None, key: str | None = None) -> float:
    """A non-negative finite number (the schema's check)."""
    return float(number(ge=0.0).check(_as_float(value, name, source, key), source, key or name))


def _check_dt(dt: float) -> float:
    if not dt >= 0.0:  # also rejects NaN
        raise InputError(f"time step must be non-negative, got {dt}", None, "dt")
    return dt


# --------------------------------------------------------------------------------------------
# the reference handed to controllers


class Reference(NamedTuple):
    """The desired motion at one controller sample (immutable; the arrays are read-only).

    Attributes
    ----------
    eta_d : ndarray, shape (6,)
        Desired pose [x, y, z, φ, θ, ψ] (m, rad), NED; φ_d = θ_d = 0.
    eta_dot_d : ndarray, shape (6,)
        Its time derivative (m/s, rad/s), NED.
    eta_ddot_d : ndarray, shape (6,)
        Its second time derivative (m/s², rad/s²), NED.
    nu_d : ndarray, shape (6,)
        Desired body-frame velocity J(Θ_d)⁻¹η̇_d [u, v, w, p, q, r] (m/s, rad/s).
    waypoint : int
        Index of the active waypoint (waypoint guidance) or of the active / next survey line
        (LOS, ILOS).
    on_line : bool
        True while a survey line is being flown (never for waypoint guidance).
    cross_track : float
        Signed horizontal distance (m) of the vehicle from the active survey line, positive to
        starboard of the line direction; NaN when not on a line.
    done : bool
        True once the mission is complete; the reference then holds station.
    """

    eta_d: np.ndarray
    eta_dot_d: np.ndarray
    eta_ddot_d: np.ndarray
    nu_d: np.ndarray
    waypoint: int
    on_line: bool
    cross_track: float
    done: bool


def _reference(x, y, z, psi, vx, vy, vz, r, ax, ay, az, rdot, waypoint, on_line, cross_track, done):
    """Assemble a :class:`Reference` from scalars (φ_d = θ_d = 0, so J⁻¹ is a rotation about z)."""
    c, s = math.cos(psi), math.sin(psi)
    # one small buffer, four read-only row views: this runs every controller step
    buf = np.array((x, y, z, 0.0, 0.0, psi,
                    vx, vy, vz, 0.0, 0.0, r,
                    ax, ay, az, 0.0, 0.0, rdot,
                    c * vx + s * vy, -s * vx + c * vy, vz, 0.0, 0.0, r)).reshape(4, 6)  # thesis (4.8) inverted
    buf.flags.writeable = False
    return Reference(buf[0], buf[1], buf[2], buf[3], int(waypoint), bool(on_line), float(cross_track), bool(done))


def hold_reference(x: float, y: float, z: float, psi: float, z_rate: float = 0.0, z_acc: float = 0.0,
                   waypoint: int = 0, done: bool = False) -> Reference:
    """Station keeping at (x, y, ψ) with the depth moving at ``z_rate`` (m/s), ``z_acc`` (m/s²): the
    reference of the supervisor's safe state (never on a survey line)."""
    return _reference(x, y, z, psi, 0.0, 0.0, z_rate, 0.0, 0.0, 0.0, z_acc, 0.0, waypoint, False, math.nan, done)


# --------------------------------------------------------------------------------------------
# reference models


class HeadingReferenceModel:
    """Second-order heading reference model, thesis (4.1): ψ̈_d + 2ζωψ̇_d + ω²ψ_d = ω²ψ_r.

    Discretised exactly for a reference ψ_r held over the step (zero-order hold, matrix exponential
    of the augmented system), so the response at the sample times does not depend on the step size.
    The discrete matrices are cached for the last step size. ψ_r is unwrapped towards the current
    ψ_d (ψ_r + 2πk closest to ψ_d), so the model always turns the short way and ψ_d never jumps.

    Parameters
    ----------
    omega : float, optional
        Natural frequency ω (rad/s). The thesis does not give it. Default 0.2 rad/s: for
        ζ = 1 the peak yaw rate after a step Δψ is ωΔψ/e (0.12 rad/s ≈ 7 °/s for a 90° turn) and the
        peak yaw acceleration ω²Δψ (0.06 rad/s²), both well inside what Minerva's thrusters can
        deliver with the thesis's yaw damping, while a 90° turn settles (2 %) in ≈ 5.8/ω ≈ 30 s, the
        same time scale as the speed filter T_U = 30 s.
    zeta : float, optional
        Relative damping ratio ζ (the thesis's δ). Default 1 (critically damped): no overshoot, so
        the heading never swings past the new leg's bearing.
    value, rate : float, optional
        Initial ψ_d (rad) and ψ̇_d (rad/s).
    """

    def __init__(self, omega: float = 0.2, zeta: float = 1.0, value: float = 0.0, rate: float = 0.0):
        self.omega = _positive(omega, "omega")
        self.zeta = _positive(zeta, "zeta")
        self._w2 = self.omega * self.omega
        self._2zw = 2.0 * self.zeta * self.omega
        self._cached_dt = None
        self._m = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0)
        self.reset(value, rate)

    def reset(self, value: float, rate: float = 0.0) -> None:
        """Set ψ_d (rad) and ψ̇_d (rad/s)."""
        self._x = float(value)
        self._v = float(rate)

    @property
    def value(self) -> float:
        """ψ_d (rad), continuous (not wrapped)."""
        return self._x

    @property
    def rate(self) -> float:
        """ψ̇_d = r_d (rad/s)."""
        return self._v

    def unwrap(self, r: float) -> float:
        """ψ_r + 2πk closest to the current ψ_d (rad)."""
        return self._x + wrap_to_pi(r - self._x)

    def output(self, r: float) -> tuple[float, float, float]:
        """(ψ_d, ψ̇_d, ψ̈_d) now, with ψ̈_d from (4.1) for the (unwrapped) reference ``r``."""
        ru = self.unwrap(r)
        return self._x, self._v, self._w2 * (ru - self._x) - self._2zw * self._v

    def _discretise(self, dt: float) -> None:
        A = np.array([[0.0, 1.0, 0.0], [-self._w2, -self._2zw, self._w2], [0.0, 0.0, 0.0]])
        E = expm(A * dt)  # ZOH: [[Φ, Γ], [0, 1]] = exp([[A, B], [0, 0]] dt)
        self._m = tuple(float(v) for v in (E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2]))
        self._cached_dt = dt

    def step(self, dt: float, r: float) -> tuple[float, float, float]:
        """Advance by ``dt`` (s) with ψ_r = ``r`` (rad) held; return (ψ_d, ψ̇_d, ψ̈_d) at the end."""
        if dt != self._cached_dt:
            self._discretise(_check_dt(dt))
        ru = self.unwrap(r)
        p00, p01, p10, p11, g0, g1 = self._m
        x, v = self._x, self._v
        self._x = p00 * x + p01 * v + g0 * ru
        self._v = p10 * x + p11 * v + g1 * ru
        return self._x, self._v, self._w2 * (ru - self._x) - self._2zw * self._v


class FirstOrderReference:
    """First-order reference filter T ẋ + x = r: the speed (4.6) and depth (4.7) models of the thesis.

    Discretised exactly for ``r`` held over the step: x⁺ = e^(−dt/T) x + (1 − e^(−dt/T)) r.

    Parameters
    ----------
    T : float
        Time constant (s), positive.
    value : float, optional
        Initial value.
    """

    def __init__(self, T: float, value: float = 0.0):
        self.T = _positive(T, "T")
        self._cached_dt = None
        self._a = 1.0
        self.reset(value)

    def reset(self, value: float) -> None:
        """Set the filter's value."""
        self._x = float(value)

    @property
    def value(self) -> float:
        """The filter's current value x."""
        return self._x

    def output(self, r: float) -> tuple[float, float, float]:
        """(x, ẋ, ẍ) now for the held reference ``r``: ẋ = (r − x)/T, ẍ = −ẋ/T."""
        rate = (r - self._x) / self.T
        return self._x, rate, -rate / self.T

    def step(self, dt: float, r: float) -> tuple[float, float, float]:
        """Advance by ``dt`` (s) with ``r`` held; return (x, ẋ, ẍ) at the end of the step."""
        if dt != self._cached_dt:
            self._a = math.exp(-_check_dt(dt) / self.T)
            self._cached_dt = dt
        self._x = self._a * self._x + (1.0 - self._a) * r
        return self.output(r)


# --------------------------------------------------------------------------------------------
# waypoint guidance, thesis §4.1.1 and §4.2


def _eta0(eta0) -> np.ndarray:
    e = np.asarray(eta0, dtype=float).reshape(-1)
    if e.size != 6 or not np.all(np.isfinite(e)):
        raise InputError(f"eta0 must be 6 finite numbers, got {np.asarray(eta0).tolist()}", None, "eta0")
    return e


class WaypointGuidance:
    """Waypoint guidance of the thesis (§4.1.1, §4.2).

    * ψ_r = atan2(y_k − y, x_k − x) towards the active waypoint k from the vehicle's position (4.2);
      ψ_d, r_d, ṙ_d from the heading reference model (4.1).
    * U_d from T_U U̇_d + U_d = U_r (4.6); z_d from T_z ż_d + z_d = z_r (4.7), z_r = the waypoint's
      depth unless ``step(..., z_ref=...)`` gives one (bottom following).
    * η̇_d = [U_d cos ψ_d, U_d sin ψ_d, ż_d, 0, 0, r_d]. The thesis writes u_d = U_d cos ψ_d,
      v_d = U_d sin ψ_d (4.3, 4.4) as components of ν_d and then η̇_d = J ν_d (4.8); taken literally
      that would rotate the velocity by ψ twice. They are read here as the north and east speeds
      (the only reading for which U_d is the speed along ψ_d), so ν_d = [U_d, 0, ż_d, 0, 0, r_d].
    * η̈_d is the analytic derivative: [U̇_d cos ψ_d − U_d r_d sin ψ_d, U̇_d sin ψ_d + U_d r_d cos ψ_d,
      z̈_d, 0, 0, ṙ_d]. ψ_d, U_d and z_d are exact at the samples; the horizontal position is
      integrated from η̇_d by the trapezoidal rule (error O(dt³·U r²) per step, < 1 mm over the
      thesis mission at dt = 0.1 s).
    * Acceptance cylinder: when the vehicle's horizontal distance to waypoint k falls below
      ``acceptance_radius`` the cylinder is entered and latched: U_r = 0, and ψ_r is frozen to the
      bearing of the next leg (waypoint k → k+1), because atan2 of the vanishing vector to the
      waypoint is ill-conditioned and would spin the heading reference. The vehicle turns towards
      the next leg and settles in depth. When |wrap(ψ − ψ_r)| < ``heading_tolerance`` and
      |z − z_r| < ``depth_tolerance`` — the vehicle's heading and depth against the thesis's
      reference heading ψ_r and reference depth z_r ("acceptably close to their reference values",
      §4.2) — waypoint k is reached and k+1 becomes active with U_r restored. At the last waypoint
      ψ_r is frozen to its value on entering the cylinder; when it settles ``done`` becomes True
      and the reference holds station: U_r = 0, ψ_r and z_r held, and η_d comes to rest smoothly
      through the speed filter (no jump in η̇_d).

    Note that with U_r = 0 the first-order speed filter lets η_d run on by about U_d·T_U (≈ 9 m
    for the thesis's 0.3 m/s and 30 s) past the point where the cylinder was entered; that is
    the thesis's scheme, reproduced as it is.

    Parameters
    ----------
    waypoints : array_like, shape (n, 3)
        Waypoints [x, y, z] (m), NED, n ≥ 1.
    acceptance_radius : float
        Radius (m) of the acceptance cylinder (thesis: 1 m in simulation, 3 m at sea).
    U_r : float
        Reference horizontal speed (m/s) between waypoints (thesis: 0.3).
    T_U, T_z : float
        Time constants (s) of the speed (4.6) and depth (4.7) filters (thesis: 30, 50).
    omega, zeta : float
        Heading reference model (4.1); see :class:`HeadingReferenceModel` for the defaults.
    heading_tolerance : float
        rad. Default 5°: with ζ = 1 the heading reference enters it within seconds of the turn's
        end, and it bounds the new leg's initial heading error, so the drift off the leg while
        (4.2) corrects it stays below U_d·T_U·sin 5° ≈ 0.8 m. (At sea the thesis held heading only
        within 7° when stationary; the experiment scenario should widen the tolerance.)
    depth_tolerance : float
        m. Default 0.5 m, the depth accuracy the thesis reports at sea (§5.2).
    eta0 : array_like, shape (6,), optional
        Initial pose; the reference starts at it with roll and pitch zero and U_d = 0. Without it
        the pose of the first ``step`` is used.
    """

    def __init__(self, waypoints, acceptance_radius: float = 1.0, U_r: float = 0.3, T_U: float = 30.0,
                 T_z: float = 50.0, omega: float = 0.2, zeta: float = 1.0,
                 heading_tolerance: float = math.radians(5.0), depth_tolerance: float = 0.5, *, eta0=None):
        wp = np.array(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 1 or not np.all(np.isfinite(wp)):
            raise InputError(f"waypoints must be an (n, 3) array of finite numbers, got shape {wp.shape}",
                             None, "waypoints")
        wp.setflags(write=False)
        self.waypoints = wp
        self._wp = [tuple(map(float, row)) for row in wp]
        self.acceptance_radius = _positive(acceptance_radius, "acceptance_radius")
        self.U_r = _nonnegative(U_r, "U_r")
        self.heading_tolerance = _positive(heading_tolerance, "heading_tolerance")
        self.depth_tolerance = _positive(depth_tolerance, "depth_tolerance")
        self._heading = HeadingReferenceModel(omega, zeta)
        self._speed = FirstOrderReference(T_U)
        self._depth = FirstOrderReference(T_z)
        self._started = False
        if eta0 is not None:
            self.reset(eta0)

    def reset(self, eta0) -> None:
        """Restart the mission from pose ``eta0`` (6,) at rest."""
        e = _eta0(eta0)
        self._x, self._y = float(e[0]), float(e[1])
        self._heading.reset(float(e[5]), 0.0)
        self._speed.reset(0.0)
        self._depth.reset(float(e[2]))
        self._k = 0
        self._inside = False
        self._done = False
        self._psi_frozen = float(e[5])
        self._reached = 0
        self._started = True

    @property
    def waypoints_reached(self) -> int:
        """Number of waypoints accepted so far."""
        return self._reached

    def cross_track(self, eta) -> float:
        """NaN: waypoint guidance flies no survey line (the common interface of the line guidances)."""
        return math.nan

    def resume(self, eta) -> None:
        """Take up the mission again after a pause from pose ``eta``: the desired point restarts at
        the vehicle, the speed filter from rest, the depth filter at the vehicle's depth."""
        e = _eta0(eta)
        self._x, self._y = float(e[0]), float(e[1])
        self._speed.reset(0.0)
        self._depth.reset(float(e[2]))

    def path_points(self) -> np.ndarray:
        """The waypoints' north/east positions, (n, 2), m."""
        return np.array(self.waypoints[:, :2], dtype=float)

    @property
    def done(self) -> bool:
        """True once the mission is complete."""
        return self._done

    def _leg_bearing(self, k: int, fallback: float) -> float:
        """Bearing (rad) of the leg from waypoint k to k+1 (``fallback`` if it is vertical)."""
        x0, y0, _ = self._wp[k]
        x1, y1, _ = self._wp[k + 1]
        dx, dy = x1 - x0, y1 - y0
        if math.hypot(dx, dy) < 1e-9:
            return fallback
        return math.atan2(dy, dx)

    def step(self, t: float, dt: float, eta, nu=None, z_ref: float | None = None) -> Reference:
        """One guidance sample: update the waypoint logic from ``eta``, return the reference at
        ``t`` and advance the internal state by ``dt``.

        Parameters
        ----------
        t : float
            Time (s); unused (time-invariant guidance), kept for the common interface.
        dt : float
            Time (s) to the next call, over which ψ_r, U_r, z_r are held.
        eta : array_like, shape (6,)
            Measured (or estimated) pose of the vehicle.
        nu : array_like, shape (6,), optional
            Body velocity; unused by this guidance law.
        z_ref : float, optional
            Depth reference z_r (m) overriding the waypoint depth (bottom following).

        Returns
        -------
        Reference
        """
        if not self._started:
            self.reset(eta)
        x, y, z, psi = float(eta[0]), float(eta[1]), float(eta[2]), float(eta[5])
        n = len(self._wp)
        U_r = 0.0
        # waypoint logic; a loop because consecutive waypoints may lie within one radius
        while not self._done:
            wx, wy, wz = self._wp[self._k]
            z_r = wz if z_ref is None else float(z_ref)
            if not self._inside:
                dx, dy = wx - x, wy - y
                if math.hypot(dx, dy) >= self.acceptance_radius:
                    psi_r = math.atan2(dy, dx)  # thesis (4.2)
                    U_r = self.U_r
                    break
                self._inside = True
                entry_bearing = math.atan2(dy, dx)
                self._psi_frozen = (self._leg_bearing(self._k, entry_bearing) if self._k + 1 < n
                                    else entry_bearing)
            psi_r = self._psi_frozen
            if abs(wrap_to_pi(psi - psi_r)) < self.heading_tolerance and abs(z - z_r) < self.depth_tolerance:
                self._reached += 1
                if self._k + 1 < n:
                    self._k += 1
                    self._inside = False
                    continue
                self._done = True
            break
        if self._done:
            psi_r = self._psi_frozen
            wz = self._wp[-1][2]
            z_r = wz if z_ref is None else float(z_ref)
            U_r = 0.0

        psi_d, r_d, rdot_d = self._heading.output(psi_r)
        U, Udot, _ = self._speed.output(U_r)
        z_d, zdot_d, zddot_d = self._depth.output(z_r)
        c, s = math.cos(psi_d), math.sin(psi_d)
        vx, vy = U * c, U * s
        ref = _reference(self._x, self._y, z_d, psi_d, vx, vy, zdot_d, r_d,
                         Udot * c - U * r_d * s, Udot * s + U * r_d * c, zddot_d, rdot_d,
                         self._k, False, math.nan, self._done)

        # advance to t + dt with ψ_r, U_r, z_r held
        psi1, _, _ = self._heading.step(dt, psi_r)
        U1, _, _ = self._speed.step(dt, U_r)
        self._depth.step(dt, z_r)
        self._x += 0.5 * dt * (vx + U1 * math.cos(psi1))
        self._y += 0.5 * dt * (vy + U1 * math.sin(psi1))
        return ref


# --------------------------------------------------------------------------------------------
# survey lines: geometry shared by LOS and ILOS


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


def _heading_step_fraction(omega: float, zeta: float) -> tuple[np.ndarray, float]:
    """Unit step response f(t) of the heading reference model (4.1) from rest, sampled exactly
    (the model's own ZOH discretisation) until it has settled; returns (f, sample time)."""
    dt = 0.02 / omega
    slowest = omega * (zeta - math.sqrt(zeta * zeta - 1.0)) if zeta > 1.0 else zeta * omega
    n = int(math.ceil(40.0 / slowest / dt)) + 1  # e^(−40): settled to round-off
    m = HeadingReferenceModel(omega, zeta)
    f = np.empty(n)
    f[0] = 0.0
    for k in range(1, n):
        f[k] = m.step(dt, 1.0)[0]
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


_JOINS = ("transit", "los")
_SAME_COURSE = math.radians(10.0)  # courses this close count as the same direction (ILOS memory)


class _LineGuidanceBase:
    """State and geometry shared by :class:`LineOfSightGuidance` and :class:`IntegralLOSGuidance`."""

    def __init__(self, lines, U_r, T_U, T_z, omega, zeta, lookahead, join, lead_in, eta0,
                 line_order="sequential", turn="transit", turn_diameter=None):
        self.lead_in = _nonnegative(lead_in, "lead_in")
        self.lines = as_lines(lines)
        self.lines.setflags(write=False)
        self.U_r = _nonnegative(U_r, "U_r")
        self.lookahead = _positive(lookahead, "lookahead")
        if join not in _JOINS:
            raise InputError(f"join must be one of {', '.join(_JOINS)}, got {join!r}", None, "join")
        self.join = join
        if turn not in _TURNS:
            raise InputError(f"turn must be one of {', '.join(_TURNS)}, got {turn!r}", None, "turn")
        self.turn = turn
        self.turn_diameter = (turning_diameter(self.U_r, omega, zeta) if turn_diameter is None
                              else _nonnegative(turn_diameter, "turn_diameter", None, "turn_diameter"))
        self.order = line_visit_order(self.lines, line_order, self.turn_diameter)
        self.line_order = line_order
        self._heading = HeadingReferenceModel(omega, zeta)
        self._speed = FirstOrderReference(T_U)
        self._depth = FirstOrderReference(T_z)
        self._started = False
        if eta0 is not None:
            self.reset(eta0)

    def _reset_common(self, eta0) -> np.ndarray:
        e = _eta0(eta0)
        self._segs = _segments(float(e[0]), float(e[1]), self.lines, self.join, self.lead_in, self.turn,
                               self.order)
        self._j = 0
        self._done = False
        self._lines_completed = 0
        self._heading.reset(float(e[5]), 0.0)
        self._speed.reset(0.0)
        self._depth.reset(float(e[2]))
        self._z_r = float(e[2])
        self._ref_seg = None
        self._started = True
        return e

    @property
    def lines_completed(self) -> int:
        """Number of survey lines flown to their end."""
        return self._lines_completed

    @property
    def done(self) -> bool:
        """True once the mission is complete."""
        return self._done

    def cross_track(self, eta) -> float:
        """Signed cross-track distance (m, positive to starboard) of the pose ``eta`` from the survey
        line of the last :meth:`step`'s reference; NaN when that reference was not on a line.

        The closed loop calls it with the *true* pose: ``Reference.cross_track`` is measured from the
        pose the guidance was given, which is the estimate when the controller flies on an observer.
        """
        seg = self._ref_seg
        return math.nan if seg is None else seg.coords(float(eta[0]), float(eta[1]))[1]

    def resume(self, eta) -> None:
        """Take up the mission again after a pause (the supervisor's safe state) from pose ``eta``.

        The segment, the along-track progress and the heading model are kept; the speed and depth
        filters restart from rest at the vehicle's depth, so the reference neither jumps back to the
        depth it held before the pause nor starts at full speed.
        """
        e = _eta0(eta)
        self._speed.reset(0.0)
        self._depth.reset(float(e[2]))
        self._z_r = float(e[2])

    def path_points(self) -> np.ndarray:
        """Ends of every planned segment (transits, lead-ins, turns, lines), (n, 2) north/east, m."""
        pts = []
        for seg in self._segs:
            pts.append((seg.ax, seg.ay))
            pts.append((seg.ax + seg.L * seg.c, seg.ay + seg.L * seg.s))
        return np.array(pts, dtype=float)

    def _advance_segment(self) -> bool:
        """Leave the active segment; return False (and set done) after the last one."""
        if self._segs[self._j].is_line:
            self._lines_completed += 1
        if self._j + 1 < len(self._segs):
            self._j += 1
            return True
        self._done = True
        return False

    def _line_course(self) -> float:
        """Course of the active survey line, or of the line the active transit / lead-in leads to."""
        for seg in self._segs[self._j:]:
            if seg.is_line:  # the active line, or the one the transit / turn / lead-in leads to
                return seg.course
        return self._segs[-1].course


class LineOfSightGuidance(_LineGuidanceBase):
    """Path following along survey lines for the fully actuated ROV.

    The mission is a chain of straight segments: a transit from the start to line 0, line 0, a
    transit from the end of line 0 to the start of line 1, line 1, … (``join = "los"`` omits the
    first transit: line 0 is joined directly by the LOS law).

    The desired position is a point (s_d, e_d) in the active segment's path frame (along-track,
    cross-track) that moves at speed U_d along the lookahead-distance LOS course
    χ_d = γ_p − atan(e_d/Δ) (Fossen 2011 eqs. 10.57–10.60):
    ṡ_d = U_d Δ/ρ, ė_d = −U_d e_d/ρ, ρ = √(e_d² + Δ²). On a line (e_d = 0) it is the point on the
    line advanced along-track at U_d, so the vehicle, tracking η_d, has its cross-track error
    driven to zero rather than only reaching the line's end; when the point is off the active
    segment (joining line 0 by LOS, or the small offset carried round a corner, where η_d is
    re-projected onto the next segment without a jump) the LOS law blends the course smoothly
    back onto the line. η̇_d and η̈_d are the analytic first and second derivatives of this motion
    (η̈_d includes U̇_d and the LOS turn rate). At a corner η̇_d changes direction in one sample
    (the position reference stays continuous); for a tracking loop of natural frequency ω_n that
    costs a position error of about |Δv|/(e·ω_n) — an estimate of ≈ 1.6 cm for a 90° corner at
    0.3 m/s with the thesis gains (ω_n = 10 rad/s), not a measurement.

    The desired heading is the line's course γ_p (camera aligned with the track) through the
    heading reference model; during a transit it is the course of the line that follows, so the
    vehicle arrives aligned (it is fully actuated and can move sideways). Depth: z_r from
    ``step(..., z_ref=...)`` (bottom following), held when not given (initially η₀'s depth), through
    a first-order filter with time constant T_z — default 2 s, since T_z = 50 s of the thesis is
    far too slow to follow a seabed.

    A segment is finished when s_d passes its end. After the last line ``done`` is True and the
    reference holds station at the line's end (U_d set to 0, so η̇_d steps to zero once).

    Parameters
    ----------
    lines : array_like
        Survey lines, see :func:`as_lines`.
    U_r : float
        Survey speed (m/s).
    T_U, T_z : float
        Speed and depth filter time constants (s).
    omega, zeta : float
        Heading reference model (4.1).
    lookahead : float
        Lookahead distance Δ (m); default 5 m (a few vehicle lengths: larger Δ joins a line more
        gently and more slowly).
    join : {"transit", "los"}
        How line 0 is reached from the start.
    lead_in : float
        Length (m) of each line's lead-in: the line's extension before its start, flown as part of
        the approach (``on_line`` False) so that the vehicle is settled on the line where it starts.
        Default 0. For the underactuated vehicle it matters: in a kinematic test (U = 0.3 m/s,
        0.2 m/s cross current, 4 m line spacing, ILOS) a 15–30 m lead-in cut the per-line
        cross-track RMS from ≈ 1.7 m (turn overshoot onto the line) to 0.1–0.2 m.
    eta0 : array_like, shape (6,), optional
        Initial pose (else the first ``step``'s).
    line_order : {"sequential", "racetrack"}, optional
        Flying order of the lines (:func:`line_visit_order`); default "sequential", the given order.
        ``Reference.waypoint`` is always the index into ``lines``; the order is kept in ``order``.
    turn : {"transit", "u_turn"}, optional
        Join between lines: a straight transit to the next lead-in's start (default), or a U-turn
        (run-out along the finished line, a crossing at right angles, the lead-in).
    turn_diameter : float, optional
        Least across-track span (m) of a turn in the racetrack order; default the heading
        reference model's :func:`turning_diameter` at U_r.
    """

    def __init__(self, lines, U_r: float = 0.3, T_U: float = 30.0, T_z: float = 2.0, omega: float = 0.2,
                 zeta: float = 1.0, lookahead: float = 5.0, join: str = "transit", lead_in: float = 0.0, *,
                 eta0=None, line_order: str = "sequential", turn: str = "transit",
                 turn_diameter: float | None = None):
        super().__init__(lines, U_r, T_U, T_z, omega, zeta, lookahead, join, lead_in, eta0, line_order, turn,
                         turn_diameter)

    def reset(self, eta0) -> None:
        """Restart the mission from pose ``eta0`` (6,) at rest."""
        e = self._reset_common(eta0)
        self._s, self._e = self._segs[0].coords(float(e[0]), float(e[1]))

    def _rates(self, e: float, U: float, Udot: float):
        """(ṡ, ė, s̈, ë) of the desired point at cross-track ``e`` and speed U, U̇."""
        D = self.lookahead
        rho2 = e * e + D * D
        rho = math.sqrt(rho2)
        sdot = U * D / rho
        edot = -U * e / rho
        rho3 = rho2 * rho
        sddot = Udot * D / rho - U * D * e * edot / rho3
        eddot = -Udot * e / rho - U * edot * D * D / rho3
        return sdot, edot, sddot, eddot

    def step(self, t: float, dt: float, eta, nu=None, z_ref: float | None = None) -> Reference:
        """One guidance sample (see the module docstring for the timing).

        Parameters
        ----------
        t : float
            Time (s); unused.
        dt : float
            Time (s) to the next call.
        eta : array_like, shape (6,)
            Pose of the vehicle (used for ``cross_track`` only: the desired motion is a trajectory).
        nu : array_like, shape (6,), optional
            Unused.
        z_ref : float, optional
            Depth reference (m); held from the last call when not given.

        Returns
        -------
        Reference
        """
        if not self._started:
            self.reset(eta)
        if z_ref is not None:
            self._z_r = float(z_ref)
        while not self._done and self._s >= self._segs[self._j].L:
            seg = self._segs[self._j]
            px = seg.ax + self._s * seg.c - self._e * seg.s
            py = seg.ay + self._s * seg.s + self._e * seg.c
            if self._advance_segment():
                self._s, self._e = self._segs[self._j].coords(px, py)
            else:
                self._s, self._e = seg.L, 0.0
                self._speed.reset(0.0)
        seg = self._segs[self._j]
        U_r = 0.0 if self._done else self.U_r
        psi_r = seg.course if self._done else self._line_course()

        psi_d, r_d, rdot_d = self._heading.output(psi_r)
        U, Udot, _ = self._speed.output(U_r)
        z_d, zdot_d, zddot_d = self._depth.output(self._z_r)
        if self._done:
            sdot = edot = sddot = eddot = 0.0
        else:
            sdot, edot, sddot, eddot = self._rates(self._e, U, Udot)
        c, s = seg.c, seg.s
        on_line = seg.is_line and not self._done
        self._ref_seg = seg if on_line else None
        cross = seg.coords(float(eta[0]), float(eta[1]))[1] if on_line else math.nan
        ref = _reference(seg.ax + self._s * c - self._e * s, seg.ay + self._s * s + self._e * c, z_d, psi_d,
                         sdot * c - edot * s, sdot * s + edot * c, zdot_d, r_d,
                         sddot * c - eddot * s, sddot * s + eddot * c, zddot_d, rdot_d,
                         seg.line, on_line, cross, self._done)

        # advance: exact filters; the desired point by Heun's method (second order)
        self._heading.step(dt, psi_r)
        U1, Udot1, _ = self._speed.step(dt, U_r)
        self._depth.step(dt, self._z_r)
        if not self._done:
            e1 = self._e + dt * edot
            sdot1, edot1, _, _ = self._rates(e1, U1, Udot1)
            self._s += 0.5 * dt * (sdot + sdot1)
            self._e += 0.5 * dt * (edot + edot1)
        return ref


class IntegralLOSGuidance(_LineGuidanceBase):
    """Integral line-of-sight path following for the underactuated vehicle (lateral thruster failed).

    Børhaug, Pavlov & Pettersen (2008), "Integral LOS control for path following of underactuated
    marine surface vessels in the presence of constant ocean currents", CDC:

        ψ_r = γ_p − atan((y_e + σ y_int)/Δ),   ẏ_int = Δ y_e / ((y_e + σ y_int)² + Δ²),

    with y_e the vehicle's cross-track error from the active segment (positive to starboard).
    In steady state y_e = 0 and the integral holds the crab angle atan(σ y_int/Δ) that cancels the
    current's cross-track component. ψ_r feeds the heading reference model (4.1), giving ψ_d, r_d,
    ṙ_d. σ = 0 is plain LOS, which leaves the steady offset y_e = ΔV_c/√(U² − V_c²) (≈ ΔV_c/U) in a
    cross current V_c.

    Segments (transits and lines) as in :class:`LineOfSightGuidance`, but the law is feedback on
    the vehicle's position (path following, not trajectory tracking): a segment is finished when
    the vehicle's along-track coordinate passes its end — or, with ``turn = "u_turn"``, its
    wheel-over point before the corner (:func:`wheel_over_distance`), so that the turns onto the
    crossing and off it end on the new leg instead of overshooting it by the heading
    model's advance (≈ 3.9 m for 90° at 0.3 m/s, ω = 0.2 rad/s). Lines are flown in
    ``line_order`` (see :func:`line_visit_order`: the racetrack order keeps every turn at least
    ``turn_diameter`` wide, which an underactuated vehicle can fly, where the lawn-mower order would
    ask it to turn onto the neighbouring line one camera swath away).

    On leaving a segment its learnt drift (cross component V_n = U_r sin atan(σ y_int/Δ)) is kept
    in a north-east current estimate, and the learnt drift of each survey line is also kept per
    course (``warm_start``). The next segment's y_int starts from the drift learnt on the last line
    flown on the same course (within 10°) if there is one, else from the current estimate's
    component across it; straight on (lead-in → line) it carries over unchanged. The per-course
    memory matters because not every drift is a current: a side force fixed in the body (the
    thesis's disturbance w_2 = −50 N on Minerva) makes the vehicle side-slip to port on every
    course, so in the default survey the crab is ≈ 15° on the northbound lines and ≈ 50° on the
    southbound ones — no north-east current explains both, and handing one line's crab to the
    reversed line through the current estimate left the vehicle metres off each southbound line.

    How a controller should use the reference: the vehicle has no lateral force, so only surge,
    heave and yaw are commanded. ``nu_d = [U_d, 0, ż_d, 0, 0, r_d]`` (surge along the body x-axis,
    no sway), ``eta_d[5] = ψ_d`` and ``eta_d[2] = z_d`` are to be tracked; η̇_d = J(Θ_d)ν_d =
    [U_d cos ψ_d, U_d sin ψ_d, ż_d, 0, 0, r_d] and η̈_d is its analytic derivative. The horizontal
    ``eta_d[:2]`` is the projection of the vehicle onto the active segment: a path reference, not a
    trajectory, so the horizontal position error is purely cross-track and is corrected by ILOS
    through ψ_d. Controllers must weight the sway error zero (drop sway from τ) and should set the
    horizontal position gains to zero (or use only the along-track component, which is zero by
    construction); the survey speed is held through u − U_d.

    Parameters
    ----------
    lines, U_r, T_U, T_z, omega, zeta, lookahead, join, lead_in, eta0
        As for :class:`LineOfSightGuidance` (``lead_in`` matters here: see there).
    sigma : float, optional
        Integral gain σ (m/s), ≥ 0. Default U_r/4: linearising the y_e dynamics at the line
        (ÿ_e + (U/Δ) ẏ_e + (Uσ/Δ²) y_e = 0 with ψ = ψ_r) that choice makes them critically damped.
        Much larger gains lose that margin once the heading lags: in the kinematic test (U = 0.5 m/s,
        Δ = 5 m, ω = 0.2 rad/s, a 2 s heading lag) σ = U/4 converged to 1e-11 m while σ = 0.6 U kept
        a ≈ 1.3 m oscillation.
    warm_start : bool, optional
        Carry the learnt drift across segments (default True); False restarts y_int at 0 on every
        segment as in the paper.
    line_order, turn, turn_diameter
        As for :class:`LineOfSightGuidance`; ``turn = "u_turn"`` also moves the switch at the
        U-turn's two corners to their wheel-over points.
    """

    def __init__(self, lines, U_r: float = 0.3, T_U: float = 30.0, T_z: float = 2.0, omega: float = 0.2,
                 zeta: float = 1.0, lookahead: float = 5.0, join: str = "transit", lead_in: float = 0.0,
                 sigma: float | None = None, warm_start: bool = True, *, eta0=None,
                 line_order: str = "sequential", turn: str = "transit", turn_diameter: float | None = None):
        self.sigma = (_nonnegative(U_r, "U_r") / 4.0 if sigma is None else _nonnegative(sigma, "sigma"))
        self.warm_start = bool(warm_start)
        self._omega, self._zeta = omega, zeta
        super().__init__(lines, U_r, T_U, T_z, omega, zeta, lookahead, join, lead_in, eta0, line_order, turn,
                         turn_diameter)

    def reset(self, eta0) -> None:
        """Restart the mission from pose ``eta0`` (6,) at rest, with no integral action."""
        self._reset_common(eta0)
        self._y_int = 0.0
        self._vc_n = 0.0  # current estimate, north (m/s)
        self._vc_e = 0.0  # current estimate, east (m/s)
        self._learnt: list[tuple[float, float]] = []  # (course, cross drift V_n) of finished lines
        # where each segment is left: at its end, or (u_turn) at the wheel-over point of its corner
        self._switch = []
        for j, seg in enumerate(self._segs):
            w = 0.0
            if self.turn == "u_turn" and seg.turn and j + 1 < len(self._segs):
                w = min(seg.L, wheel_over_distance(self._segs[j + 1].course - seg.course, self.U_r,
                                                   self._omega, self._zeta))
            self._switch.append(seg.L - w)

    @property
    def y_int(self) -> float:
        """Integral state y_int (s)."""
        return self._y_int

    def _current_handover(self, old: _Segment, new: _Segment) -> None:
        if self.sigma == 0.0 or self.U_r == 0.0:
            return
        D = self.lookahead
        if not self.warm_start:
            self._y_int = 0.0
            return
        vn = self.U_r * math.sin(math.atan(self.sigma * self._y_int / D))  # steady crab ↔ current
        nx, ny = -old.s, old.c
        corr = vn - (self._vc_n * nx + self._vc_e * ny)
        self._vc_n += corr * nx
        self._vc_e += corr * ny
        if old.is_line:
            self._learnt = [(c, v) for c, v in self._learnt if abs(wrap_to_pi(c - old.course)) > _SAME_COURSE]
            self._learnt.append((old.course, vn))
        if abs(wrap_to_pi(new.course - old.course)) <= _SAME_COURSE:
            return  # straight on (lead-in → line, line → run-out): y_int carries over unchanged
        same = [v for c, v in self._learnt if abs(wrap_to_pi(c - new.course)) <= _SAME_COURSE]
        # a course flown before: its own learnt drift, which includes what the north-east current
        # cannot represent (a body-fixed side force, e.g. the thesis's w_2, shifts the crab by the
        # same amount to port on every course)
        vn_new = same[-1] if same else -self._vc_n * new.s + self._vc_e * new.c
        ratio = max(-0.95, min(0.95, vn_new / self.U_r))
        self._y_int = D * math.tan(math.asin(ratio)) / self.sigma

    def step(self, t: float, dt: float, eta, nu=None, z_ref: float | None = None) -> Reference:
        """One guidance sample (see the module docstring for the timing).

        Parameters
        ----------
        t : float
            Time (s); unused.
        dt : float
            Time (s) to the next call; y_int is integrated over it with y_e held (forward Euler).
        eta : array_like, shape (6,)
            Pose of the vehicle; its horizontal position drives the ILOS law.
        nu : array_like, shape (6,), optional
            Unused.
        z_ref : float, optional
            Depth reference (m); held from the last call when not given.

        Returns
        -------
        Reference
        """
        if not self._started:
            self.reset(eta)
        if z_ref is not None:
            self._z_r = float(z_ref)
        x, y = float(eta[0]), float(eta[1])
        D = self.lookahead
        s_v, y_e = self._segs[self._j].coords(x, y)
        while not self._done and s_v >= self._switch[self._j]:
            old = self._segs[self._j]
            if self._advance_segment():
                self._current_handover(old, self._segs[self._j])
                s_v, y_e = self._segs[self._j].coords(x, y)
        seg = self._segs[self._j]
        if self._done:
            U_r = 0.0
            psi_r = seg.course
            px, py = seg.ax + seg.L * seg.c, seg.ay + seg.L * seg.s
        else:
            U_r = self.U_r
            q = y_e + self.sigma * self._y_int
            psi_r = seg.course - math.atan(q / D)  # Børhaug et al. (2008)
            px, py = seg.ax + s_v * seg.c, seg.ay + s_v * seg.s

        psi_d, r_d, rdot_d = self._heading.output(psi_r)
        U, Udot, _ = self._speed.output(U_r)
        z_d, zdot_d, zddot_d = self._depth.output(self._z_r)
        c, s = math.cos(psi_d), math.sin(psi_d)
        on_line = seg.is_line and not self._done
        self._ref_seg = seg if on_line else None
        ref = _reference(px, py, z_d, psi_d, U * c, U * s, zdot_d, r_d,
                         Udot * c - U * r_d * s, Udot * s + U * r_d * c, zddot_d, rdot_d,
                         seg.line, on_line, y_e if on_line else math.nan, self._done)

        self._heading.step(dt, psi_r)
        self._speed.step(dt, U_r)
        self._depth.step(dt, self._z_r)
        if not self._done and self.sigma > 0.0:
            self._y_int += dt * D * y_e / (q * q + D * D)  # Børhaug et al. (2008)
        return ref


# --------------------------------------------------------------------------------------------
# configuration: the scenario's [guidance] table

_TYPES = ("waypoints", "los", "ilos")
_DEFAULT_T_Z = {"waypoints": 50.0, "los": 2.0, "ilos": 2.0}
_DEFAULT_LEAD_IN = {"waypoints": 0.0, "los": 0.0, "ilos": 20.0}
_DEFAULT_LINE_ORDER = {"waypoints": "sequential", "los": "sequential", "ilos": "racetrack"}
_DEFAULT_TURN = {"waypoints": "transit", "los": "transit", "ilos": "u_turn"}


_WAYPOINTS = Schema("guidance.waypoints", {
    "x": list_of(number(), REQUIRED, "north of each waypoint", unit="m"),
    "y": list_of(number(), REQUIRED, "east of each waypoint", unit="m"),
    "z": list_of(number(), REQUIRED, "depth of each waypoint", unit="m"),
}, doc="waypoints, one column per coordinate")


GUIDANCE = Schema("guidance", {
    "type": choice(_TYPES, "waypoints", "waypoint guidance (thesis), LOS, or integral LOS (underactuated)"),
    "waypoints": table(_WAYPOINTS, default=None,
                       unparse=lambda wp: {c: [float(p[i]) for p in wp] for i, c in enumerate("xyz")}),
    "acceptance_radius": number(1.0, "waypoint acceptance radius", unit="m", gt=0.0),
    "U_r": number(0.3, "reference speed", unit="m/s", gt=0.0),
    "T_U": number(30.0, "speed filter time constant", unit="s", gt=0.0),
    "T_z": number(None, "depth filter time constant (default 50 for waypoints, the thesis; 2 for los/ilos)",
                  unit="s", gt=0.0),
    "omega": number(0.2, "heading reference model natural frequency", unit="rad/s", gt=0.0),
    "zeta": number(1.0, "heading reference model damping", gt=0.0),
    "heading_tolerance_deg": number(5.0, "heading tolerance", unit="deg", gt=0.0),
    "depth_tolerance": number(0.5, "depth tolerance", unit="m", gt=0.0),
    "lookahead": number(5.0, "LOS lookahead distance Δ", unit="m", gt=0.0),
    "ilos_sigma": number(None, "ILOS integral gain σ (default U_r/4)", unit="m/s", ge=0.0),
    "join": choice(_JOINS, "transit", "how survey line 0 is reached"),
    "lead_in": number(None, "approach along each line's extension (default 0; 20 for ilos)", unit="m", ge=0.0),
    "warm_start": boolean(True, "ILOS: carry the learnt current across segments"),
    "line_order": choice(_LINE_ORDERS, None, "order of the survey lines (default sequential; racetrack for ilos)"),
    "turn": choice(_TURNS, None, "how lines are joined (default transit; u_turn for ilos)"),
    "turn_diameter": number(None, "least across-track span of a racetrack turn (default: the heading model's)",
                            unit="m", ge=0.0),
}, doc="reference models, waypoint guidance, LOS / ILOS")
"""The ``[guidance]`` table, declared once."""


@dataclass(frozen=True)
class GuidanceConfig:
    """The scenario's ``[guidance]`` table, every default filled in.

    Attributes
    ----------
    type : {"waypoints", "los", "ilos"}
        Waypoint guidance (thesis), LOS path following of survey lines, or integral LOS
        (underactuated).
    waypoints : tuple of (x, y, z) tuples, or None
        One (x, y, z) (m) per waypoint (TOML: ``waypoints = {x = [...], y = [...], z = [...]}``).
        Required for "waypoints"; for "los"/"ilos" without survey lines, consecutive waypoints
        form the lines (depths ignored).
    acceptance_radius : float
        m (default 1, thesis simulation).
    U_r : float
        m/s (default 0.3).
    T_U : float
        s (default 30).
    T_z : float
        s (default 50 for waypoints, the thesis value; 2 for los/ilos, for bottom following).
    omega, zeta : float
        Heading reference model (defaults 0.2 rad/s, 1).
    heading_tolerance_deg : float
        deg (default 5).
    depth_tolerance : float
        m (default 0.5).
    lookahead : float
        LOS lookahead distance Δ (m, default 5).
    ilos_sigma : float
        ILOS integral gain σ (m/s, default U_r/4).
    join : {"transit", "los"}
        How survey line 0 is reached (default "transit").
    lead_in : float
        m; each line is approached along its own extension of this length before its start
        (default 0 for waypoints/los, 20 m = 4Δ for ilos: an underactuated vehicle needs room to
        turn onto the line and settle its crab angle before the imaged part starts).
    warm_start : bool
        ILOS: carry the learnt current across segments (default True).
    line_order : {"sequential", "racetrack"}
        Order in which the survey lines are flown (:func:`line_visit_order`): as planned
        (default for waypoints/los), or interleaved so that every turn spans at least
        ``turn_diameter`` (default for ilos: an underactuated vehicle cannot turn onto the
        neighbouring line, 1.5 m away in the default survey, when its turning diameter is ≈ 4 m).
        Either order images every line once.
    turn : {"transit", "u_turn"}
        How consecutive lines are joined: a straight transit from the end of one line to the
        start of the next lead-in (default for waypoints/los; with a lead-in, a hairpin at the
        lead-in's start), or a U-turn — run-out along the finished line, crossing at right angles,
        lead-in — whose two ≈ 90° corners ILOS starts at their wheel-over points
        (:func:`wheel_over_distance`; default for ilos).
    turn_diameter : float or None
        m; the least across-track span of a turn for the racetrack order. None (default): the
        heading reference model's 180° turn at U_r, :func:`turning_diameter` (4.2 m at 0.3 m/s,
        ω = 0.2 rad/s).
    """

    type: str = "waypoints"
    waypoints: tuple[tuple[float, float, float], ...] | None = None
    acceptance_radius: float = 1.0
    U_r: float = 0.3
    T_U: float = 30.0
    T_z: float = 50.0
    omega: float = 0.2
    zeta: float = 1.0
    heading_tolerance_deg: float = 5.0
    depth_tolerance: float = 0.5
    lookahead: float = 5.0
    ilos_sigma: float = 0.075
    join: str = "transit"
    lead_in: float = 0.0
    warm_start: bool = True
    line_order: str = "sequential"
    turn: str = "transit"
    turn_diameter: float | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, source=None) -> "GuidanceConfig":
        """Read and validate a ``[guidance]`` table.

        Parameters
        ----------
        d : mapping or None
            The table (None or empty: all defaults, which need waypoints for type "waypoints").
        source : str, optional
            File name for error messages.

        Raises
        ------
        InputError
            Unknown key, wrong type or value out of range, naming ``guidance.<key>``.
        """
        v = GUIDANCE.parse(d, source)
        kind = v["type"]
        if v["waypoints"] is None and kind == "waypoints":
            raise InputError("type 'waypoints' needs waypoints = {x = [...], y = [...], z = [...]}", source,
                             "guidance.waypoints")
        if v["waypoints"] is not None:
            cols = [v["waypoints"][c] for c in "xyz"]
            if not len(cols[0]) == len(cols[1]) == len(cols[2]) or len(cols[0]) == 0:
                raise InputError(f"x, y, z must be non-empty and of equal length (got {len(cols[0])}, "
                                 f"{len(cols[1])}, {len(cols[2])})", source, "guidance.waypoints")
            v["waypoints"] = tuple(zip(*cols))
        # the defaults that depend on the type
        for name, default in (("T_z", _DEFAULT_T_Z[kind]), ("lead_in", _DEFAULT_LEAD_IN[kind]),
                              ("line_order", _DEFAULT_LINE_ORDER[kind]), ("turn", _DEFAULT_TURN[kind]),
                              ("ilos_sigma", v["U_r"] / 4.0)):
            if v[name] is None:
                v[name] = default
        return cls(**v)

    def to_dict(self) -> dict:
        """Plain data for the resolved ``scenario.toml`` (round-trips through :meth:`from_dict`)."""
        return GUIDANCE.dump(self)


def make_guidance(config: GuidanceConfig, eta0, lines=None):
    """Build the guidance object of ``config``, starting at pose ``eta0``.

    Parameters
    ----------
    config : GuidanceConfig
    eta0 : array_like, shape (6,)
        Initial pose.
    lines : array_like, optional
        Survey lines for "los"/"ilos" (see :func:`as_lines`); without them consecutive
        ``config.waypoints`` form the lines.

    Returns
    -------
    WaypointGuidance or LineOfSightGuidance or IntegralLOSGuidance
    """
    if config.type == "waypoints":
        if config.waypoints is None:
            raise InputError("waypoint guidance needs waypoints", None, "guidance.waypoints")
        return WaypointGuidance(config.waypoints, config.acceptance_radius, config.U_r, config.T_U, config.T_z,
                                config.omega, config.zeta, math.radians(config.heading_tolerance_deg),
                                config.depth_tolerance, eta0=eta0)
    if lines is None:
        if config.waypoints is None or len(config.waypoints) < 2:
            raise InputError(f"{config.type} guidance needs survey lines or at least two waypoints", None,
                             "guidance.waypoints")
        w = np.array(config.waypoints, dtype=float)
        lines = np.column_stack([w[:-1, 0], w[:-1, 1], w[1:, 0], w[1:, 1]])
    common = dict(U_r=config.U_r, T_U=config.T_U, T_z=config.T_z, omega=config.omega, zeta=config.zeta,
                  lookahead=config.lookahead, join=config.join, lead_in=config.lead_in, eta0=eta0,
                  line_order=config.line_order, turn=config.turn, turn_diameter=config.turn_diameter)
    if config.type == "los":
        return LineOfSightGuidance(lines, **common)
    return IntegralLOSGuidance(lines, sigma=config.ilos_sigma, warm_start=config.warm_start, **common)
