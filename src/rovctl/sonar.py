"""Downward sonar beams: simulated ranges, seabed plane estimation and the bottom-following reference.

Three pieces, called every control step, so each is a handful of numpy operations on 4-element
arrays:

* :class:`SonarArray` ray-casts each beam from the true pose against a :class:`~rovctl.seabed.Seabed`
  and adds the sensor's imperfections (Gaussian range noise, seeded dropouts, optional spurious
  short returns, maximum range).
* :func:`estimate_seabed` turns the ranges into the beams' hit points in NED and fits the seabed
  plane ``z = a + b·(x − x_v) + c·(y − y_v)`` through them (least squares), rejecting one
  inconsistent beam, and degrading gracefully as beams drop out.
* :class:`BottomFollower` makes the depth reference "seabed depth − altitude setpoint", looking
  ahead along the estimated slope, smoothed by a fast first-order filter.

Frames: NED (z down; a seabed depth is positive), body→NED rotation R(Θ) = R_z(ψ)R_y(θ)R_x(φ)
(Fossen 2011 eq. 2.18). Beam i starts at ``p + R r_i`` and points along ``R d_i`` with ``r_i``,
``d_i`` from the vessel file's ``[[sonars]]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import InputError

__all__ = [
    "rotation_matrix",
    "SonarArray",
    "SeabedEstimate",
    "estimate_seabed",
    "BottomFollower",
]


def rotation_matrix(Theta) -> np.ndarray:
    """Body→NED rotation R(Θ) = R_z(ψ) R_y(θ) R_x(φ) (Fossen 2011 eq. 2.18), numpy.

    The float twin of :func:`rovctl.model.rotation_matrix` for per-step numpy code.

    Parameters
    ----------
    Theta : array_like, shape (3,)
        Euler angles ``(φ, θ, ψ)``, rad.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    phi, th, psi = (float(v) for v in Theta)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
            [-st, ct * sf, ct * cf],
        ]
    )


def _geometry(sonars) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(sonars, SonarArray):
        return sonars.positions, sonars.directions, sonars.max_ranges
    pos = np.array([s.position for s in sonars], dtype=float).reshape(-1, 3)
    dirs = np.array([s.direction for s in sonars], dtype=float).reshape(-1, 3)
    rmax = np.array([s.max_range for s in sonars], dtype=float)
    return pos, dirs, rmax


class SonarArray:
    """The vehicle's downward sonar beams as a sensor.

    Parameters
    ----------
    sonars : sequence of rovctl.params.Sonar
        Beam geometry: position (m, body), unit direction (body), maximum range (m).
    noise_std : float
        Standard deviation of the additive Gaussian range noise, m.
    dropout_probability : float
        Probability, per beam and per measurement, that the beam returns nothing (NaN).
    rng : numpy.random.Generator, optional
        Source of all randomness (``np.random.default_rng(seed)``); required when
        ``noise_std``, ``dropout_probability`` or ``outlier_probability`` is non-zero.
    outlier_probability : float
        Probability, per beam and measurement, of a spurious early return (fish, sediment): the
        range is replaced by a uniform draw in [0, true range). 0 by default.
    residual_threshold : float, optional
        Consistency threshold of the plane fit used by :meth:`estimate`, m; default
        ``4·noise_std + 0.05`` (four standard deviations of noise plus 5 cm for seabed curvature
        across the beam footprint, which a plane cannot follow).

    Notes
    -----
    Every call of :meth:`measure` draws the same number of random numbers whatever the geometry,
    so a run's noise sequence depends only on the seed and the number of calls.
    """

    def __init__(
        self,
        sonars: Sequence,
        noise_std: float = 0.0,
        dropout_probability: float = 0.0,
        rng: np.random.Generator | None = None,
        *,
        outlier_probability: float = 0.0,
        residual_threshold: float | None = None,
    ):
        self.sonars = tuple(sonars)
        if not self.sonars:
            raise InputError("the vessel has no [[sonars]] to measure with")
        pos, dirs, rmax = _geometry(self.sonars)
        self.positions = pos
        self.directions = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        self.max_ranges = rmax
        for a in (self.positions, self.directions, self.max_ranges):
            a.setflags(write=False)
        if not noise_std >= 0:
            raise InputError(f"must not be negative, got {noise_std}", key="noise_std")
        for name, p in (("dropout_probability", dropout_probability), ("outlier_probability", outlier_probability)):
            if not 0.0 <= p <= 1.0:
                raise InputError(f"must be in [0, 1], got {p}", key=name)
        if rng is None and (noise_std > 0 or dropout_probability > 0 or outlier_probability > 0):
            raise InputError(
                "a random generator (np.random.default_rng(seed)) is needed for noise or dropouts", key="rng"
            )
        self.noise_std = float(noise_std)
        self.dropout_probability = float(dropout_probability)
        self.outlier_probability = float(outlier_probability)
        self.residual_threshold = (
            4.0 * self.noise_std + 0.05 if residual_threshold is None else float(residual_threshold)
        )
        self.rng = rng

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sonars)

    def beams(self, eta) -> tuple[np.ndarray, np.ndarray]:
        """Beam origins and unit directions in NED at pose ``eta``, each shape (n, 3)."""
        eta = np.asarray(eta, dtype=float)
        R = rotation_matrix(eta[3:6])
        return eta[:3] + self.positions @ R.T, self.directions @ R.T

    def true_ranges(self, eta, seabed) -> np.ndarray:
        """Noise-free ranges along each beam, m, shape (n,); NaN beyond max range / off the grid."""
        o, d = self.beams(eta)
        return seabed.ray_cast(o, d, self.max_ranges)

    def measure(self, eta, seabed) -> np.ndarray:
        """Simulated sonar ranges from the true pose.

        Parameters
        ----------
        eta : array_like, shape (6,)
            True pose ``(x, y, z, φ, θ, ψ)``, m and rad.
        seabed : rovctl.seabed.Seabed

        Returns
        -------
        ndarray, shape (n,)
            Range per beam, m: true range + N(0, noise_std²), clipped at 0; NaN for a dropout,
            for no return within the maximum range (true or noisy), or off the seabed grid.
        """
        r = self.true_ranges(eta, seabed)
        n = r.size
        if self.rng is None:
            return r
        noise = self.rng.standard_normal(n)
        u = self.rng.random((3, n))
        if self.outlier_probability > 0:
            spurious = u[1] < self.outlier_probability
            r = np.where(spurious, u[2] * r, r)
        r = np.maximum(r + self.noise_std * noise, 0.0)
        r[(u[0] < self.dropout_probability) | ~(r <= self.max_ranges)] = np.nan
        return r

    def estimate(self, eta, ranges, prior: "SeabedEstimate | None" = None) -> "SeabedEstimate":
        """:func:`estimate_seabed` with this array's geometry and residual threshold."""
        return estimate_seabed(eta, ranges, self, threshold=self.residual_threshold, prior=prior)


@dataclass(frozen=True)
class SeabedEstimate:
    """The seabed plane estimated from the sonar beams at one instant.

    Attributes
    ----------
    altitude : float
        Vertical distance from the vehicle origin down to the fitted plane, m
        (``seabed_depth − z``); NaN when no beam returned.
    seabed_depth : float
        Depth of the fitted plane directly below the vehicle origin, m (NED z).
    normal : ndarray, shape (3,)
        Unit normal of the plane in NED, pointing from the seabed into the water (z component < 0).
    slope : ndarray, shape (2,)
        Plane gradient ``(∂z/∂x, ∂z/∂y)`` (dimensionless); zero under the flat assumption.
    n_used : int
        Number of beams in the final fit (0–n).
    rejected : tuple of int
        Indices of beams rejected as inconsistent (at most one).
    position : ndarray, shape (2,)
        Horizontal position ``(x, y)`` of the vehicle the plane depth refers to, m.
    method : str
        ``"lsq"`` (≥ 4 beams, least squares), ``"exact"`` (3 beams), ``"flat"`` (1–2 beams, or
        3 in a degenerate layout), ``"prior_slope"`` (1–2 beams with a prior's slope),
        ``"none"`` (no beam).
    residual : float
        Consistency statistic of the ≥ 4-beam fit before rejection, m (largest leave-one-out
        studentised residual); NaN with fewer beams.
    """

    altitude: float
    seabed_depth: float
    normal: np.ndarray
    slope: np.ndarray
    n_used: int
    rejected: tuple = ()
    position: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    method: str = "none"
    residual: float = float("nan")

    @property
    def valid(self) -> bool:
        """True when the estimate has a finite seabed depth."""
        return math.isfinite(self.seabed_depth)

    def depth_at(self, x, y) -> float:
        """Depth of the estimated plane at ``(x, y)``, m (extrapolated)."""
        return self.seabed_depth + self.slope[0] * (x - self.position[0]) + self.slope[1] * (y - self.position[1])


def _plane_result(a, b, c, z, pos, n_used, rejected, method, residual) -> SeabedEstimate:
    a, b, c = float(a), float(b), float(c)
    nrm = math.sqrt(1.0 + b * b + c * c)
    return SeabedEstimate(
        altitude=a - float(z),
        seabed_depth=a,
        normal=np.array([b / nrm, c / nrm, -1.0 / nrm]),
        slope=np.array([b, c]),
        n_used=n_used,
        rejected=rejected,
        position=pos,
        method=method,
        residual=residual,
    )


def _exact_plane(X, Y, Z):
    """Plane z = a + b X + c Y through 3 points, or None if their plan view is (near) collinear."""
    ux, uy = X[1] - X[0], Y[1] - Y[0]
    vx, vy = X[2] - X[0], Y[2] - Y[0]
    det = ux * vy - uy * vx  # twice the plan-view triangle area
    scale = max(ux * ux + uy * uy, vx * vx + vy * vy)
    if abs(det) <= 1e-6 * scale or scale == 0.0:
        return None
    dz1, dz2 = Z[1] - Z[0], Z[2] - Z[0]
    b = (dz1 * vy - dz2 * uy) / det
    c = (ux * dz2 - vx * dz1) / det
    return Z[0] - b * X[0] - c * Y[0], b, c


def estimate_seabed(
    eta,
    ranges,
    sonars,
    threshold: float = 0.25,
    prior: SeabedEstimate | None = None,
) -> SeabedEstimate:
    """Fit the seabed plane under the vehicle to the sonar hit points.

    Parameters
    ----------
    eta : array_like, shape (6,)
        Pose used to place the hits (the estimated pose in a closed loop), m and rad.
    ranges : array_like, shape (n,)
        Measured range per beam, m; NaN where a beam returned nothing.
    sonars : sequence of rovctl.params.Sonar or SonarArray
        Beam geometry (body frame).
    threshold : float
        Consistency threshold, m: a ≥ 4-beam fit whose largest leave-one-out studentised
        residual exceeds it has one bad beam, which is rejected.
    prior : SeabedEstimate, optional
        The last valid estimate. Used (a) to identify the bad beam and (b) to keep the slope
        when only 1–2 beams return.

    Returns
    -------
    SeabedEstimate

    Notes
    -----
    Hit i is ``h_i = p + R r_i + ρ_i R d_i`` (NED). Coordinates are taken relative to the
    vehicle, ``X = x − x_v``, ``Y = y − y_v``, so the plane's intercept ``a`` is directly the
    seabed depth under the vehicle.

    *Outlier test.* With n = 4 hits and 3 unknowns the least-squares residual has one degree of
    freedom: r = n (nᵀz)/‖n‖² with n spanning the null space of Aᵀ. Each leave-one-out
    prediction error is e_i = r_i/(1 − H_ii) = (nᵀz)/n_i, so the exact plane through any three
    hits predicts the fourth inconsistently as soon as nᵀz ≠ 0, and the studentised residual
    r_i/√(1 − H_ii) = ±(nᵀz)/‖n‖ is the same for every beam: a N(0, σ_z²) variable under pure
    noise. It is the test statistic. It detects an inconsistency but, with one degree of freedom,
    cannot say which beam caused it (dropping any one beam leaves an exactly consistent
    triple). The bad beam is therefore identified against a reference plane: the ``prior``
    estimate if given, otherwise the horizontal plane through the median hit depth, and the hit
    farthest from it (vertically) is rejected. The remaining three give the exact plane. With more
    than 4 beams the same test and rule apply.

    *Degradation.* 3 hits: the exact plane (no check is possible). 1–2 hits: a horizontal plane
    through the mean hit depth, or, when a valid ``prior`` is given, a plane with the prior's slope
    through the mean hit (the slope changes slowly, the depth under the vehicle does not). A
    degenerate plan-view layout falls back the same way. 0 hits: NaN altitude and depth, the
    caller holds its last estimate.
    """
    eta = np.asarray(eta, dtype=float)
    rho = np.asarray(ranges, dtype=float)
    pos, dirs, _ = _geometry(sonars)
    R = rotation_matrix(eta[3:6])
    px, py, pz = eta[0], eta[1], eta[2]
    here = eta[:2].copy()
    ok = np.isfinite(rho)
    idx = np.flatnonzero(ok)
    n = idx.size
    if n == 0:
        nan = float("nan")
        return SeabedEstimate(nan, nan, np.full(3, nan), np.full(2, nan), 0, (), here, "none", nan)
    hits = pos[idx] @ R.T + rho[idx, None] * (dirs[idx] @ R.T)  # relative to p, NED
    X, Y, Z = hits[:, 0], hits[:, 1], hits[:, 2] + pz
    prior_ok = prior is not None and prior.valid

    if n >= 4:
        dX, dY = X - X.mean(), Y - Y.mean()
        sxx, syy, sxy = float(dX @ dX), float(dY @ dY), float(dX @ dY)
        if sxx * syy - sxy * sxy <= 1e-10 * (sxx + syy) ** 2 or sxx + syy == 0.0:
            return _flat(Z, X, Y, pz, here, n, prior if prior_ok else None)  # hits (near) collinear
        A = np.column_stack([np.ones(n), X, Y])
        AtA_inv = np.linalg.inv(A.T @ A)
        beta = AtA_inv @ (A.T @ Z)
        r = Z - A @ beta
        lev = np.einsum("ij,jk,ik->i", A, AtA_inv, A)  # hat-matrix diagonal H_ii
        stat = float(np.max(np.abs(r) / np.sqrt(np.maximum(1.0 - lev, 1e-12))))
        if stat <= threshold:
            return _plane_result(float(beta[0]), float(beta[1]), float(beta[2]), pz, here, n, (), "lsq", stat)
        if prior_ok:
            ref = prior.depth_at(X + px, Y + py)
        else:
            ref = np.full(n, np.median(Z))
        bad = int(np.argmax(np.abs(Z - ref)))
        keep = np.arange(n) != bad
        X, Y, Z = X[keep], Y[keep], Z[keep]
        rejected = (int(idx[bad]),)
        if n - 1 >= 4:
            A = A[keep]
            beta = np.linalg.lstsq(A, Z, rcond=None)[0]
            return _plane_result(float(beta[0]), float(beta[1]), float(beta[2]), pz, here, n - 1, rejected, "lsq", stat)
        plane = _exact_plane(X, Y, Z)
        if plane is None:
            return _flat(Z, X, Y, pz, here, n - 1, prior if prior_ok else None, rejected, stat)
        return _plane_result(*plane, pz, here, 3, rejected, "exact", stat)

    if n == 3:
        plane = _exact_plane(X, Y, Z)
        if plane is not None:
            return _plane_result(*plane, pz, here, 3, (), "exact", float("nan"))
    return _flat(Z, X, Y, pz, here, n, prior if prior_ok else None)


def _flat(Z, X, Y, pz, here, n_used, prior, rejected=(), residual=float("nan")) -> SeabedEstimate:
    zm = float(np.mean(Z))
    if prior is None:
        return _plane_result(zm, 0.0, 0.0, pz, here, n_used, rejected, "flat", residual)
    b, c = float(prior.slope[0]), float(prior.slope[1])
    a = zm - b * float(np.mean(X)) - c * float(np.mean(Y))
    return _plane_result(a, b, c, pz, here, n_used, rejected, "prior_slope", residual)


class BottomFollower:
    """Depth reference for constant-altitude flight from the seabed estimate.

    Parameters
    ----------
    altitude_setpoint : float
        Desired altitude above the seabed, m (> 0).
    look_ahead_time : float
        Look-ahead horizon T_la, s (≥ 0): the raw reference is the estimated seabed depth where
        the vehicle will be after T_la at its present horizontal velocity, minus the setpoint.
    filter_time_constant : float
        Time constant T of the first-order reference filter, s (≥ 0; 0: no filter).

    Notes
    -----
    Choices:

    * Raw reference, z_raw = a + ∇z·(v_h T_la) − h_sp, with a the estimated seabed depth under
      the vehicle, ∇z the estimated slope and v_h the horizontal NED velocity (R(Θ)ν₁)₁,₂.
      Looking ahead along the plane compensates the filter's lag on a slope: a first-order
      filter follows a ramp of rate s with a steady lag s·T, so on a constant slope k at speed U the
      reference lags the seabed − setpoint line by k·U·(T − T_la). T_la = T removes it; a
      T_la a little longer anticipates the vehicle's own heave lag.
    * Filter, T ż_ref + z_ref = z_raw (the thesis's T_z = 50 s depth model is far too slow to
      follow a seabed; use a few seconds). It is discretised ramp-invariantly (first-order hold:
      the input is linear between samples), z₁ = u₁ − sT + α(z₀ − u₀ + sT), α = e^{−dt/T},
      s = (u₁ − u₀)/dt, so it is exact for the ramps a constant slope produces. The returned
      rate is the filter's derivative (z_raw − z_ref)/T, consistent with z_ref.
    * Dropouts: when the estimate has no valid depth (no beam returned), the last valid plane is
      held and evaluated at the current look-ahead point — the seabed is assumed to continue
      as last seen. Before any valid estimate the reference is the vehicle's own depth
      (rate 0): stay put vertically.
    * The first valid estimate initialises the filter at z_raw (no start-up transient).
    """

    def __init__(self, altitude_setpoint: float, look_ahead_time: float = 0.0, filter_time_constant: float = 1.0):
        if not altitude_setpoint > 0:
            raise InputError(f"must be positive, got {altitude_setpoint}", key="altitude_setpoint")
        if not look_ahead_time >= 0:
            raise InputError(f"must not be negative, got {look_ahead_time}", key="look_ahead_time")
        if not filter_time_constant >= 0:
            raise InputError(f"must not be negative, got {filter_time_constant}", key="filter_time_constant")
        self.altitude_setpoint = float(altitude_setpoint)
        self.look_ahead_time = float(look_ahead_time)
        self.filter_time_constant = float(filter_time_constant)
        self.reset()

    def reset(self) -> None:
        """Forget the filter state and the held plane."""
        self.z_ref = float("nan")
        self.z_ref_rate = 0.0
        self.z_raw = float("nan")
        self.plane: SeabedEstimate | None = None

    def step(self, dt: float, eta, nu, estimate: SeabedEstimate) -> tuple[float, float]:
        """Advance the reference by ``dt``.

        Parameters
        ----------
        dt : float
            Time since the last call, s (> 0).
        eta : array_like, shape (6,)
            Pose (estimated in a closed loop), m and rad.
        nu : array_like, shape (6,)
            Body velocity ``(u, v, w, p, q, r)``, m/s and rad/s.
        estimate : SeabedEstimate
            This step's seabed estimate (may be invalid: then the last plane is held).

        Returns
        -------
        z_ref : float
            Depth reference, m (NED z).
        z_ref_rate : float
            Its time derivative, m/s.
        """
        eta = np.asarray(eta, dtype=float)
        if estimate is not None and estimate.valid:
            self.plane = estimate
        if self.plane is None:
            self.z_ref, self.z_ref_rate = float(eta[2]), 0.0
            return self.z_ref, self.z_ref_rate
        v = rotation_matrix(eta[3:6])[:2] @ np.asarray(nu, dtype=float)[:3]
        x_la = eta[0] + v[0] * self.look_ahead_time
        y_la = eta[1] + v[1] * self.look_ahead_time
        u1 = float(self.plane.depth_at(x_la, y_la)) - self.altitude_setpoint
        u0 = self.z_raw
        self.z_raw = u1
        T = self.filter_time_constant
        if not math.isfinite(u0):
            if not math.isfinite(self.z_ref) or T == 0.0:
                self.z_ref, self.z_ref_rate = u1, 0.0  # first estimate: start on the reference
                return self.z_ref, self.z_ref_rate
            u0 = u1  # was holding the vehicle's depth: filter the step from there
        if T == 0.0:
            self.z_ref_rate = (u1 - u0) / dt
            self.z_ref = u1
        else:
            s = (u1 - u0) / dt
            alpha = math.exp(-dt / T)
            self.z_ref = u1 - s * T + alpha * (self.z_ref - u0 + s * T)  # first-order hold, exact for ramps
            self.z_ref_rate = (u1 - self.z_ref) / T
        return self.z_ref, self.z_ref_rate
