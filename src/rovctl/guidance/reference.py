"""The desired motion (:class:`Reference`, and its vector form :data:`REFERENCE_NAMES` that the guidance
step Functions output) and the reference models: the heading model (thesis 4.1), the first-order
speed and depth models (thesis 4.6, 4.7), and their exact ZOH discretisations
(:func:`heading_zoh`, :func:`first_order_zoh`), computed once and shared by the runtime classes and
the guidance step Functions."""

from __future__ import annotations

import cmath
import math
from typing import NamedTuple

import casadi as ca
import numpy as np

from ..config import number
from ..errors import InputError
from ..vessel.model import wrap_angle

__all__ = ["FirstOrderReference", "HeadingReferenceModel", "REFERENCE_LAYOUT", "REFERENCE_NAMES", "REFERENCE_SIZE",
           "reference_vector", "Reference", "first_order_zoh",
           "heading_zoh", "hold_reference", "reference_from_vector", "wrap_to_pi"]


_TWO_PI = 2.0 * math.pi


wrap_to_pi = wrap_angle  # the public name guidance has always exported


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


#: Layout of the reference vector ``ref[28]`` output by every guidance step Function: η_d (6), η̇_d (6),
#: η̈_d (6), ν_d (6), the active waypoint / line index, on_line (0/1), the cross-track error (m; 0
#: when not on a line — ``on_line`` tells), done (0/1). :func:`reference_from_vector` turns it back
#: into a :class:`Reference`.
REFERENCE_NAMES = (tuple(f"{n}_d" for n in ("x", "y", "z", "phi", "theta", "psi"))
                   + tuple(f"{n}_dot_d" for n in ("x", "y", "z", "phi", "theta", "psi"))
                   + tuple(f"{n}_ddot_d" for n in ("x", "y", "z", "phi", "theta", "psi"))
                   + tuple(f"{n}_d" for n in ("u", "v", "w", "p", "q", "r"))
                   + ("waypoint", "on_line", "cross_track", "done"))


def _reference_vector(x, y, z, psi, vx, vy, vz, r, ax, ay, az, rdot, waypoint, on_line, cross_track, done):
    """The reference vector (:data:`REFERENCE_NAMES`) as a CasADi expression (φ_d = θ_d = 0, so
    J(Θ_d)⁻¹ is a rotation about z)."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(x, y, z, 0.0, 0.0, psi,
                      vx, vy, vz, 0.0, 0.0, r,
                      ax, ay, az, 0.0, 0.0, rdot,
                      c * vx + s * vy, -s * vx + c * vy, vz, 0.0, 0.0, r,  # thesis (4.8) inverted
                      waypoint, on_line, cross_track, done)


#: The same layout by field: slices into ``ref[28]``.
REFERENCE_LAYOUT = {"eta_d": slice(0, 6), "eta_dot_d": slice(6, 12), "eta_ddot_d": slice(12, 18),
                    "nu_d": slice(18, 24), "waypoint": 24, "on_line": 25, "cross_track": 26, "done": 27}
REFERENCE_SIZE = len(REFERENCE_NAMES)


def reference_vector(ref: Reference) -> np.ndarray:
    """A :class:`Reference` as the vector of :data:`REFERENCE_NAMES` (cross_track 0 when not on a line:
    no NaN enters a Function); the inverse of :func:`reference_from_vector`."""
    v = np.empty(REFERENCE_SIZE)
    v[0:6], v[6:12], v[12:18], v[18:24] = ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d
    v[24], v[25], v[26], v[27] = ref.waypoint, ref.on_line, ref.cross_track if ref.on_line else 0.0, ref.done
    return v


def reference_from_vector(v) -> Reference:
    """A :class:`Reference` from a reference vector ``v`` (28,) laid out as :data:`REFERENCE_NAMES`
    (the output ``ref`` of a guidance step Function); ``cross_track`` is NaN when ``on_line`` is 0."""
    v = np.asarray(v, dtype=float).reshape(-1)
    buf = v[:24].reshape(4, 6).copy()  # one small buffer, four read-only row views: every controller step
    buf.flags.writeable = False
    waypoint, on, cross, done = v[24:28].tolist()
    on_line = on > 0.5
    return Reference(buf[0], buf[1], buf[2], buf[3], int(waypoint + 0.5), on_line,
                     cross if on_line else math.nan, done > 0.5)


def hold_reference(x: float, y: float, z: float, psi: float, z_rate: float = 0.0, z_acc: float = 0.0,
                   waypoint: int = 0, done: bool = False) -> Reference:
    """Station keeping at (x, y, ψ) with the depth moving at ``z_rate`` (m/s), ``z_acc`` (m/s²): the
    reference of the supervisor's safe state (never on a survey line)."""
    return _reference(x, y, z, psi, 0.0, 0.0, z_rate, 0.0, 0.0, 0.0, z_acc, 0.0, waypoint, False, math.nan, done)


# --------------------------------------------------------------------------------------------
# reference models


def heading_zoh(omega: float, zeta: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """Exact ZOH discretisation of the heading model (4.1) over ``dt`` (s): (Φ₀₀, Φ₀₁, Φ₁₀, Φ₁₁, Γ₀, Γ₁)
    with [ψ_d, ψ̇_d]⁺ = Φ [ψ_d, ψ̇_d] + Γ ψ_r, Φ = e^(A dt), Γ = A⁻¹(Φ − I) B (A invertible: ω > 0).

    Φ in closed form for the 2 × 2 A = [[0, 1], [−ω², −2ζω]] (Cayley–Hamilton): with s = −ζω and
    q² = s² − ω², e^(A t) = e^(s t) [cosh(q t) I + sinh(q t)/q (A − s I)] — q imaginary (ζ < 1) gives cos and
    sin, q → 0 (ζ = 1) the limit t. Written here rather than calling ``scipy.linalg.expm`` because importing
    scipy.linalg costs ≈ 0.3 s, a fifth of a whole survey process; tests/test_guidance.py checks it against
    expm for under-, critically and over-damped cases.
    """
    dt = _check_dt(dt)
    w2, zw2 = omega * omega, 2.0 * zeta * omega
    sigma = -0.5 * zw2
    q = cmath.sqrt(complex(sigma * sigma - w2))
    qt = q * dt
    c = cmath.cosh(qt).real
    sh = (cmath.sinh(qt) / q).real if abs(qt) > 1e-6 else dt * (1.0 + (qt * qt).real / 6.0)  # sinh(qt)/q
    e = math.exp(sigma * dt)
    p00, p01 = e * (c - sigma * sh), e * sh
    p10, p11 = -w2 * e * sh, e * (c + (-zw2 - sigma) * sh)
    # Γ = A⁻¹ (Φ − I) B with B = [0, ω²] and A⁻¹ = [[−2ζω, −1], [ω², 0]] / ω²
    g0 = -zw2 * p01 - (p11 - 1.0)
    g1 = w2 * p01
    return (p00, p01, p10, p11, g0, g1)


def first_order_zoh(T: float, dt: float) -> float:
    """Exact ZOH discretisation of T ẋ + x = r (thesis 4.6, 4.7) over ``dt`` (s): a = e^(−dt/T), with
    x⁺ = a x + (1 − a) r."""
    return math.exp(-_check_dt(dt) / T)


def _heading_output(psi_d, r_d, psi_r, w2: float, zw2: float):
    """(ψ_r unwrapped towards ψ_d, ψ̈_d) of the heading model (4.1) for numbers or CasADi expressions."""
    ru = psi_d + wrap_angle(psi_r - psi_d)
    return ru, w2 * (ru - psi_d) - zw2 * r_d


def _heading_advance(psi_d, r_d, ru, m):
    """[ψ_d, ψ̇_d] one step on with the ZOH matrices ``m`` of :func:`heading_zoh`."""
    p00, p01, p10, p11, g0, g1 = m
    return p00 * psi_d + p01 * r_d + g0 * ru, p10 * psi_d + p11 * r_d + g1 * ru


class _ReferenceModels:
    """The three reference models of a guidance law, discretised once for its sample time ``dt``:
    heading (4.1), speed (4.6) and depth (4.7), as expressions of their (symbolic) states."""

    def __init__(self, omega: float, zeta: float, T_U: float, T_z: float, dt: float):
        self.w2, self.zw2 = omega * omega, 2.0 * zeta * omega
        self.T_U, self.T_z = T_U, T_z
        self.m = heading_zoh(omega, zeta, dt)
        self.a_U, self.a_z = first_order_zoh(T_U, dt), first_order_zoh(T_z, dt)

    def output(self, psi_d, r_d, U, z_d, psi_r, U_r, z_r):
        """(ψ_r unwrapped, ψ̈_d, U̇_d, ż_d, z̈_d) now, for the held references (4.1, 4.6, 4.7)."""
        ru, rdot_d = _heading_output(psi_d, r_d, psi_r, self.w2, self.zw2)
        Udot = (U_r - U) / self.T_U
        zdot = (z_r - z_d) / self.T_z
        return ru, rdot_d, Udot, zdot, -zdot / self.T_z

    def advance(self, psi_d, r_d, U, z_d, ru, U_r, z_r):
        """(ψ_d, r_d, U_d, z_d) at the next sample, the references held (exact ZOH)."""
        psi1, r1 = _heading_advance(psi_d, r_d, ru, self.m)
        return (psi1, r1, self.a_U * U + (1.0 - self.a_U) * U_r, self.a_z * z_d + (1.0 - self.a_z) * z_r)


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
        return self._x, self._v, _heading_output(self._x, self._v, float(r), self._w2, self._2zw)[1]

    def step(self, dt: float, r: float) -> tuple[float, float, float]:
        """Advance by ``dt`` (s) with ψ_r = ``r`` (rad) held; return (ψ_d, ψ̇_d, ψ̈_d) at the end."""
        if dt != self._cached_dt:
            self._m = heading_zoh(self.omega, self.zeta, dt)
            self._cached_dt = dt
        ru = self.unwrap(r)
        self._x, self._v = _heading_advance(self._x, self._v, ru, self._m)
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
            self._a = first_order_zoh(self.T, dt)
            self._cached_dt = dt
        self._x = self._a * self._x + (1.0 - self._a) * r
        return self.output(r)

