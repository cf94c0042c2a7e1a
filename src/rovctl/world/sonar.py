"""Downward sonar beams: simulated ranges, seabed plane estimation and the bottom-following reference.

Each law is one step Function (CasADi), called by the runtime objects and composed by the engines:

* :func:`sonar_function` ("sonar_ranges"): ray-casts each beam from the true pose against the
  seabed grid (:func:`rovctl.world.seabed.ray_cast_function`) and adds the sensor's imperfections
  (Gaussian range noise, dropouts, optional spurious short returns, maximum range), the draws
  being inputs. :class:`SonarArray` is the sensor: geometry, noise levels and the seeded draws.
* :func:`seabed_fit_function` ("seabed_fit"): turns the ranges into the beams' hit points in NED
  and fits the seabed plane ``z = a + b·(x − x_v) + c·(y − y_v)`` through them (least squares),
  rejecting one inconsistent beam, degrading gracefully as beams drop out. :func:`estimate_seabed`
  calls it and returns a :class:`SeabedEstimate`; the Function's output is the vector
  :data:`ESTIMATE_FIELDS`.
* :func:`bottom_follower_function` ("bottom_follower_step"): the depth reference "seabed depth −
  altitude setpoint", looking ahead along the estimated slope, smoothed by a first-order filter
  (state :data:`FOLLOWER_STATE`); :class:`BottomFollower` is its runtime object.
* :func:`bottom_following_function` ("bottom_following_step"): the three composed for one
  controller sample of a survey (state :data:`BOTTOM_FOLLOWING_STATE`), with the truth under the
  vehicle for the log.

Frames: NED (z down; a seabed depth is positive), body→NED rotation R(Θ) = R_z(ψ)R_y(θ)R_x(φ)
(Fossen 2011 eq. 2.18). Beam i starts at ``p + R r_i`` and points along ``R d_i`` with ``r_i``,
``d_i`` from the vessel file's ``[[sonars]]``. Flags are 0.0/1.0 doubles; a quantity that does not
exist (no return, no estimate) is 0 with its flag 0 inside the Functions and NaN in the Python API.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Sequence

import casadi as ca
import numpy as np

from ..errors import InputError
from ..vessel.model import rotation, rotation_matrix
from .seabed import RAY_ITERATIONS, SeabedGrid, cell_lookup, ray_cast_expr, seabed_depth_function

__all__ = [
    "BOTTOM_FOLLOWING_STATE",
    "BOTTOM_FOLLOWING_OUTPUTS",
    "ESTIMATE_FIELDS",
    "FOLLOWER_STATE",
    "METHODS",
    "SonarArray",
    "SeabedEstimate",
    "estimate_seabed",
    "BottomFollower",
    "sonar_function",
    "seabed_fit_function",
    "bottom_follower_function",
    "bottom_following_function",
    "bottom_following_initial_state",
]


ESTIMATE_FIELDS = ("valid", "seabed_depth", "slope_x", "slope_y", "altitude", "x", "y", "n_used", "rejected",
                   "method", "residual", "tested")
"""Layout of a seabed estimate vector (:func:`seabed_fit_function`'s output), shape (12,):

``valid`` (1.0: a plane was fitted), ``seabed_depth`` (m, the plane's depth under the vehicle, NED z),
``slope_x``, ``slope_y`` (∂z/∂x, ∂z/∂y), ``altitude`` (m, seabed_depth − z of the pose used),
``x``, ``y`` (m, the pose the depth refers to), ``n_used`` (beams in the fit), ``rejected`` (index of
the beam rejected as inconsistent, −1: none), ``method`` (index into :data:`METHODS`),
``residual`` (m, the ≥ 4-beam consistency statistic) and ``tested`` (1.0 when that test ran).
Without a plane (``valid`` = 0) every other field but ``x``, ``y`` is 0."""

METHODS = ("none", "flat", "prior_slope", "exact", "lsq")
"""Values of the estimate's ``method`` field (see :class:`SeabedEstimate`)."""

FOLLOWER_STATE = ("z_ref", "z_ref_rate", "z_raw", "z_ref_set", "z_raw_set", "plane_valid", "plane_depth",
                  "plane_slope_x", "plane_slope_y", "plane_x", "plane_y")
"""State of :func:`bottom_follower_function`, shape (11,): the filtered reference (m) and its rate
(m/s), the last raw reference (m), whether each of the two has been set (0/1), and the held plane:
whether there is one, its depth (m) at ``(plane_x, plane_y)`` (m) and its slope."""

BOTTOM_FOLLOWING_STATE = (FOLLOWER_STATE + tuple(f"last_valid_{f}" for f in ESTIMATE_FIELDS)
                          + tuple(f"last_{f}" for f in ESTIMATE_FIELDS))
"""State of :func:`bottom_following_function`, shape (35,): the follower's state, then the last
valid seabed estimate (the plane fit's prior, and the source of ``altitude_est``) and the latest
ping's estimate, each laid out as :data:`ESTIMATE_FIELDS`."""

BOTTOM_FOLLOWING_OUTPUTS = ("state_next", "z_ref", "z_ref_rate", "altitude_est", "seabed_depth_est", "has_estimate",
                            "valid", "seabed_depth_true", "altitude_true", "on_grid_true", "gradient_true", "ranges",
                            "range_valid")
"""Outputs of :func:`bottom_following_function` (see its docstring)."""

_IDX = {f: i for i, f in enumerate(ESTIMATE_FIELDS)}
_N_EST = len(ESTIMATE_FIELDS)
_BIG = 1e30  # a finite stand-in that sorts masked-out hits last (no inf in the graph)


def _geometry(sonars) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(sonars, SonarArray):
        return sonars.positions, sonars.directions, sonars.max_ranges
    pos = np.array([s.position for s in sonars], dtype=float).reshape(-1, 3)
    dirs = np.array([s.direction for s in sonars], dtype=float).reshape(-1, 3)
    rmax = np.array([s.max_range for s in sonars], dtype=float)
    return pos, dirs, rmax


def _key(*arrays) -> tuple:
    """A hashable key of geometry arrays, for the Function caches."""
    return tuple(tuple(np.asarray(a, dtype=float).ravel().tolist()) for a in arrays)


def _unkey(key, shape) -> np.ndarray:
    return np.array(key, dtype=float).reshape(shape)


# ------------------------------------------------------------------------------------ sonar
def _hits_expr(positions, directions, eta):
    """Beam origins relative to the vehicle and unit directions, in NED: lists of 3-vectors."""
    R = rotation_matrix(eta[3:6])
    rel, unit = [], []
    for r_i, d_i in zip(positions, directions):
        rel.append(ca.mtimes(R, ca.DM(r_i)))
        unit.append(ca.mtimes(R, ca.DM(d_i)))
    return rel, unit


def _sonar_expr(positions, directions, max_ranges, grid, lookup, eta, noise, dropout, spurious, values, n_iter):
    rel, unit = _hits_expr(positions, directions, eta)
    rng, ok = [], []
    for i, (o_rel, d) in enumerate(zip(rel, unit)):
        r_true, hit = ray_cast_expr(grid, lookup, values, eta[0:3] + o_rel, d, float(max_ranges[i]), n_iter)
        r = ca.fmax(spurious[i] * r_true + noise[i], 0.0)  # a spurious early return, then the noise, clipped at 0
        valid = ca.logic_and(ca.logic_and(hit, dropout[i] < 0.5), r <= float(max_ranges[i]))
        rng.append(ca.if_else(valid, r, 0.0))
        ok.append(valid)
    return ca.vertcat(*rng), ca.vertcat(*ok)


@functools.lru_cache(maxsize=16)
def _sonar_function(geometry: tuple, grid: SeabedGrid, n_iter: int) -> ca.Function:
    pos_k, dir_k, rmax_k = geometry
    n = len(rmax_k)
    positions, directions, max_ranges = _unkey(pos_k, (n, 3)), _unkey(dir_k, (n, 3)), np.array(rmax_k)
    eta = ca.MX.sym("eta", 6)
    noise = ca.MX.sym("noise", n)
    dropout = ca.MX.sym("dropout", n)
    spurious = ca.MX.sym("spurious", n)
    values = ca.MX.sym("values", grid.n_values)
    rng, ok = _sonar_expr(positions, directions, max_ranges, grid, cell_lookup(grid), eta, noise, dropout, spurious,
                          values, n_iter)
    return ca.Function("sonar_ranges", [eta, noise, dropout, spurious, values], [rng, ok],
                       ["eta", "noise", "dropout", "spurious", "values"], ["range", "valid"])


def sonar_function(sonars, grid: SeabedGrid, n_iter: int = RAY_ITERATIONS) -> ca.Function:
    """The sonar measurement as a step Function.

    ``sonar_ranges(eta[6], noise[n], dropout[n], spurious[n], values[grid.n_values]) -> (range[n], valid[n])``

    Parameters
    ----------
    sonars : SonarArray or sequence of rovctl.vessel.params.Sonar
        Beam geometry (baked in).
    grid : rovctl.world.seabed.SeabedGrid
        The seabed grid's structure (baked in); its depths are the ``values`` input
        (:meth:`rovctl.world.seabed.Seabed.values_input`).

    Notes
    -----
    Inputs: ``eta`` the true pose (m, rad); ``noise`` the range noise of each beam, m (already
    scaled: ``noise_std`` × a standard normal draw); ``dropout`` 1.0 where the beam returns
    nothing; ``spurious`` the factor of a spurious early return (a uniform draw in [0, 1)), 1.0 for
    a true return. Outputs: ``range`` = max(spurious · ρ + noise, 0) with ρ the ray cast along the
    beam (m; 0 where not valid) and ``valid`` = 1.0 where the beam hit the seabed within its
    maximum range, did not drop out, and the noisy range is still within the maximum range.
    """
    pos, dirs, rmax = _geometry(sonars)
    return _sonar_function(_key(pos, dirs, rmax), grid, int(n_iter))


# ------------------------------------------------------------------------------- plane fit
def _msum(v, w):
    """Σ_i w_i v_i over a 0/1 mask, in beam order (masked terms add an exact 0)."""
    out = 0.0
    for vi, wi in zip(v, w):
        out = out + ca.if_else(wi, vi, 0.0)
    return out


def _lsq(X, Y, Z, w):
    """Least-squares plane z = a + b X + c Y over the masked hits (normal equations, 3×3 adjugate):
    ``(a, b, c)`` and the per-hit studentised residuals |r_i|/√(1 − H_ii)."""
    ones = [1.0] * len(X)
    n00, n01, n02 = _msum(ones, w), _msum(X, w), _msum(Y, w)
    n11 = _msum([x * x for x in X], w)
    n12 = _msum([x * y for x, y in zip(X, Y)], w)
    n22 = _msum([y * y for y in Y], w)
    g0, g1, g2 = _msum(Z, w), _msum([x * z for x, z in zip(X, Z)], w), _msum([y * z for y, z in zip(Y, Z)], w)
    c00, c01, c02 = n11 * n22 - n12 * n12, n02 * n12 - n01 * n22, n01 * n12 - n02 * n11
    c11, c12, c22 = n00 * n22 - n02 * n02, n01 * n02 - n00 * n12, n00 * n11 - n01 * n01
    det = n00 * c00 + n01 * c01 + n02 * c02
    det = ca.if_else(det == 0, 1.0, det)  # singular only in a degenerate layout, handled by the caller
    inv = [[c00 / det, c01 / det, c02 / det], [c01 / det, c11 / det, c12 / det], [c02 / det, c12 / det, c22 / det]]
    g = (g0, g1, g2)
    beta = [inv[r][0] * g[0] + inv[r][1] * g[1] + inv[r][2] * g[2] for r in range(3)]
    stud = []
    for x, y, z in zip(X, Y, Z):
        a = (1.0, x, y)
        r = z - (beta[0] + beta[1] * x + beta[2] * y)
        lev = sum(a[p] * sum(inv[p][q] * a[q] for q in range(3)) for p in range(3))  # hat-matrix diagonal H_ii
        stud.append(ca.fabs(r) / ca.sqrt(ca.fmax(1.0 - lev, 1e-12)))
    return beta, stud


def _select(v, w, rank, k):
    """The value of the k-th (0-based) masked hit."""
    out = 0.0
    for vi, wi, ri in zip(v, w, rank):
        out = out + ca.if_else(ca.logic_and(wi, ri == k), vi, 0.0)
    return out


def _exact_plane(X, Y, Z, w):
    """Plane z = a + b X + c Y through the 3 masked hits (in beam order), and whether their plan
    view is (near) collinear."""
    rank, r = [], 0.0
    for wi in w:
        rank.append(r)
        r = r + wi
    (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = ([_select(v, w, rank, k) for k in range(3)] for v in (X, Y, Z))
    ux, uy = x1 - x0, y1 - y0
    vx, vy = x2 - x0, y2 - y0
    det = ux * vy - uy * vx  # twice the plan-view triangle area
    scale = ca.fmax(ux * ux + uy * uy, vx * vx + vy * vy)
    degenerate = ca.logic_or(ca.fabs(det) <= 1e-6 * scale, scale == 0)
    det = ca.if_else(degenerate, 1.0, det)
    dz1, dz2 = z1 - z0, z2 - z0
    b = (dz1 * vy - dz2 * uy) / det
    c = (ux * dz2 - vx * dz1) / det
    return (z0 - b * x0 - c * y0, b, c), degenerate


def _masked_median(v, w, m):
    """Median of the masked values (mean of the two middle ones for an even count): a sorting
    network on the values with the masked-out ones replaced by a large number, so they sort last."""
    s = [ca.if_else(wi, vi, _BIG) for vi, wi in zip(v, w)]
    n = len(s)
    for i in range(n):  # odd–even transposition sort: n rounds sort n values
        for j in range(i % 2, n - 1, 2):
            s[j], s[j + 1] = ca.fmin(s[j], s[j + 1]), ca.fmax(s[j], s[j + 1])
    def pick(k):
        return sum(ca.if_else(k == i, s[i], 0.0) for i in range(n))

    return (pick(ca.floor((m - 1) / 2)) + pick(ca.floor(m / 2))) / 2


def _fit_expr(positions, directions, eta, rho, ok, prior, threshold):
    """The seabed estimate vector (:data:`ESTIMATE_FIELDS`) from the ranges; see :func:`estimate_seabed`."""
    n = len(positions)
    rel, unit = _hits_expr(positions, directions, eta)
    px, py, pz = eta[0], eta[1], eta[2]
    hits = [rel[i] + rho[i] * unit[i] for i in range(n)]  # relative to p, NED
    X = [h[0] for h in hits]
    Y = [h[1] for h in hits]
    Z = [h[2] + pz for h in hits]
    w = [ok[i] > 0.5 for i in range(n)]
    m = _msum([1.0] * n, w)
    prior_ok = prior[_IDX["valid"]] > 0.5
    pb, pc = prior[_IDX["slope_x"]], prior[_IDX["slope_y"]]

    def mean(v, mask, count):
        return _msum(v, mask) / ca.fmax(count, 1.0)

    def flat(mask, count):
        """1–2 hits or a degenerate layout: the prior's slope through the mean hit, or level."""
        zm = mean(Z, mask, count)
        a_prior = zm - pb * mean(X, mask, count) - pc * mean(Y, mask, count)
        return (ca.if_else(prior_ok, a_prior, zm), ca.if_else(prior_ok, pb, 0.0), ca.if_else(prior_ok, pc, 0.0),
                ca.if_else(prior_ok, METHODS.index("prior_slope"), METHODS.index("flat")))

    # ≥ 4 hits: least squares, the consistency test, one rejection
    mx, my = mean(X, w, m), mean(Y, w, m)
    dX = [x - mx for x in X]
    dY = [y - my for y in Y]
    sxx = _msum([d * d for d in dX], w)
    syy = _msum([d * d for d in dY], w)
    sxy = _msum([a * b for a, b in zip(dX, dY)], w)
    collinear = ca.logic_or(sxx * syy - sxy * sxy <= 1e-10 * (sxx + syy) ** 2, sxx + syy == 0)
    beta, stud = _lsq(X, Y, Z, w)
    stat = 0.0
    for si, wi in zip(stud, w):
        stat = ca.fmax(stat, ca.if_else(wi, si, 0.0))
    consistent = stat <= threshold
    depth_at = [prior[_IDX["seabed_depth"]] + pb * ((x + px) - prior[_IDX["x"]]) + pc * ((y + py) - prior[_IDX["y"]])
                for x, y in zip(X, Y)]
    median = _masked_median(Z, w, m)
    best, bad = -1.0, -1.0
    for i in range(n):  # the hit farthest (vertically) from the reference plane; the first on a tie
        dev = ca.if_else(w[i], ca.fabs(Z[i] - ca.if_else(prior_ok, depth_at[i], median)), -1.0)
        bad = ca.if_else(dev > best, i, bad)
        best = ca.fmax(dev, best)
    keep = [ca.logic_and(w[i], bad != i) for i in range(n)]
    beta_keep, _ = _lsq(X, Y, Z, keep)
    plane_keep, degenerate_keep = _exact_plane(X, Y, Z, keep)
    plane3, degenerate3 = _exact_plane(X, Y, Z, w)
    flat_all = flat(w, m)
    flat_keep = flat(keep, m - 1)
    lsq, exact = METHODS.index("lsq"), METHODS.index("exact")

    # the cascade of estimate_seabed's cases, last case first: (a, b, c, method, n_used, rejected, tested)
    def case(cond, new, old):
        return tuple(ca.if_else(cond, x, y) for x, y in zip(new, old))

    res = (*flat_all, m, -1.0, 0.0)  # 1–2 hits
    res = case(ca.logic_and(m == 3, ca.logic_not(degenerate3)), (*plane3, exact, 3.0, -1.0, 0.0), res)
    rejected = (*flat_keep, m - 1, bad, 1.0)  # ≥ 4 hits, one rejected, the other 3 collinear
    rejected = case(ca.logic_not(degenerate_keep), (*plane_keep, exact, 3.0, bad, 1.0), rejected)
    rejected = case(m - 1 >= 4, (*beta_keep, lsq, m - 1, bad, 1.0), rejected)
    four = case(consistent, (*beta, lsq, m, -1.0, 1.0), rejected)
    four = case(collinear, (*flat_all, m, -1.0, 0.0), four)
    res = case(m >= 4, four, res)
    a, b, c, method, n_used, rej, tested = res
    valid = m >= 1

    def z(v):  # no plane: 0, with valid = 0
        return ca.if_else(valid, v, 0.0)

    return ca.vertcat(ca.if_else(valid, 1.0, 0.0), z(a), z(b), z(c), z(a - pz), px, py, z(n_used), z(rej) - (1 - valid),
                      z(method), z(ca.if_else(tested, stat, 0.0)), z(ca.if_else(m >= 4, tested, 0.0)))


@functools.lru_cache(maxsize=16)
def _seabed_fit_function(geometry: tuple) -> ca.Function:
    pos_k, dir_k = geometry
    n = len(pos_k) // 3
    positions, directions = _unkey(pos_k, (n, 3)), _unkey(dir_k, (n, 3))
    eta = ca.SX.sym("eta", 6)
    rho = ca.SX.sym("range", n)
    ok = ca.SX.sym("valid", n)
    prior = ca.SX.sym("prior", _N_EST)
    threshold = ca.SX.sym("threshold")
    est = _fit_expr(positions, directions, eta, rho, ok, prior, threshold)
    return ca.Function("seabed_fit", [eta, rho, ok, prior, threshold], [est],
                       ["eta", "range", "valid", "prior", "threshold"], ["estimate"])


def seabed_fit_function(sonars) -> ca.Function:
    """The seabed plane fit with bad-beam rejection as a step Function.

    ``seabed_fit(eta[6], range[n], valid[n], prior[12], threshold) -> estimate[12]``

    ``eta``: the pose that places the hits (m, rad); ``range``: per beam, m (ignored where
    ``valid`` = 0); ``prior``: the last valid estimate (a vector of :data:`ESTIMATE_FIELDS`;
    ``valid`` = 0 for none); ``threshold``: the consistency threshold, m. Output: the estimate,
    laid out as :data:`ESTIMATE_FIELDS`. The decisions are those documented in
    :func:`estimate_seabed`, written with masks over the fixed number n of beams. Geometry baked in.
    """
    pos, dirs, _ = _geometry(sonars)
    return _seabed_fit_function(_key(pos, dirs))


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

    @classmethod
    def from_vector(cls, v) -> "SeabedEstimate":
        """The estimate held in a vector laid out as :data:`ESTIMATE_FIELDS`."""
        v = np.asarray(v, dtype=float).ravel()
        here = v[[_IDX["x"], _IDX["y"]]].copy()
        if v[_IDX["valid"]] < 0.5:
            nan = float("nan")
            return cls(nan, nan, np.full(3, nan), np.full(2, nan), 0, (), here, "none", nan)
        b, c = float(v[_IDX["slope_x"]]), float(v[_IDX["slope_y"]])
        nrm = math.sqrt(1.0 + b * b + c * c)
        rejected = int(v[_IDX["rejected"]])
        return cls(
            altitude=float(v[_IDX["altitude"]]),
            seabed_depth=float(v[_IDX["seabed_depth"]]),
            normal=np.array([b / nrm, c / nrm, -1.0 / nrm]),
            slope=np.array([b, c]),
            n_used=int(v[_IDX["n_used"]]),
            rejected=() if rejected < 0 else (rejected,),
            position=here,
            method=METHODS[int(v[_IDX["method"]])],
            residual=float(v[_IDX["residual"]]) if v[_IDX["tested"]] > 0.5 else float("nan"),
        )

    def to_vector(self) -> np.ndarray:
        """This estimate as a vector laid out as :data:`ESTIMATE_FIELDS` (an invalid one: zeros)."""
        v = np.zeros(_N_EST)
        v[_IDX["rejected"]] = -1.0
        pos = np.nan_to_num(np.asarray(self.position, dtype=float), nan=0.0)
        v[_IDX["x"]], v[_IDX["y"]] = pos[0], pos[1]
        if not self.valid:
            return v
        v[_IDX["valid"]] = 1.0
        v[_IDX["seabed_depth"]], v[_IDX["altitude"]] = self.seabed_depth, self.altitude
        v[_IDX["slope_x"]], v[_IDX["slope_y"]] = self.slope[0], self.slope[1]
        v[_IDX["n_used"]] = self.n_used
        v[_IDX["rejected"]] = self.rejected[0] if self.rejected else -1.0
        v[_IDX["method"]] = METHODS.index(self.method)
        if math.isfinite(self.residual):
            v[_IDX["residual"]], v[_IDX["tested"]] = self.residual, 1.0
        return v


_NO_ESTIMATE = SeabedEstimate.to_vector(SeabedEstimate(math.nan, math.nan, np.full(3, math.nan), np.full(2, math.nan), 0,
                                                       position=np.zeros(2)))


def estimate_seabed(
    eta,
    ranges,
    sonars,
    threshold: float = 0.25,
    prior: SeabedEstimate | None = None,
) -> SeabedEstimate:
    """Fit the seabed plane under the vehicle to the sonar hit points (:func:`seabed_fit_function`).

    Parameters
    ----------
    eta : array_like, shape (6,)
        Pose used to place the hits (the estimated pose in a closed loop), m and rad.
    ranges : array_like, shape (n,)
        Measured range per beam, m; NaN where a beam returned nothing.
    sonars : sequence of rovctl.vessel.params.Sonar or SonarArray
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
    ok = np.isfinite(rho)
    prior_v = _NO_ESTIMATE if prior is None else prior.to_vector()
    fn = seabed_fit_function(sonars)
    est = fn(eta, np.where(ok, rho, 0.0), ok.astype(float), prior_v, float(threshold))
    return SeabedEstimate.from_vector(np.asarray(est).ravel())


class SonarArray:
    """The vehicle's downward sonar beams as a sensor.

    Parameters
    ----------
    sonars : sequence of rovctl.vessel.params.Sonar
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
    Every measurement draws the same numbers whatever the geometry — n standard normals, then
    3 × n uniforms (dropout, spurious, spurious fraction) — so a run's noise sequence depends only
    on the seed and the number of pings; :meth:`draw` draws them for many pings at once, in the
    same order. The measurement itself is :func:`sonar_function`.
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
        self._seabed = None  # the last seabed measured, with its Function and `values` input
        self._values = None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sonars)

    @property
    def n(self) -> int:
        """Number of beams."""
        return len(self.sonars)

    def beams(self, eta) -> tuple[np.ndarray, np.ndarray]:
        """Beam origins and unit directions in NED at pose ``eta``, each shape (n, 3)."""
        eta = np.asarray(eta, dtype=float)
        R = rotation(eta[3:6])
        return eta[:3] + self.positions @ R.T, self.directions @ R.T

    def draw(self, n_pings: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The random inputs of the next ``n_pings`` measurements, drawn from :attr:`rng`.

        Returns
        -------
        noise : ndarray, shape (n_pings, n)
            Range noise, m (``noise_std`` × standard normal).
        dropout : ndarray, shape (n_pings, n)
            1.0 where a beam drops out.
        spurious : ndarray, shape (n_pings, n)
            Factor of a spurious early return (uniform in [0, 1)), 1.0 for a true return.

        Without a generator (no noise configured): zeros, zeros and ones.
        """
        k, n = int(n_pings), self.n
        if self.rng is None:
            return np.zeros((k, n)), np.zeros((k, n)), np.ones((k, n))
        # ping by ping, the draws of one measurement in their order (n normals, then 3 × n uniforms) straight
        # into their rows — the generator's stream as one call per draw would consume it — and the
        # arithmetic on them once for all pings (the same numbers: elementwise operations)
        z, u = np.empty((k, n)), np.empty((k, 3, n))
        normal, uniform = self.rng.standard_normal, self.rng.random
        for i in range(k):
            normal(out=z[i])
            uniform(out=u[i])
        noise = self.noise_std * z
        dropout = (u[:, 0] < self.dropout_probability).astype(float)
        if self.outlier_probability > 0:
            spurious = np.where(u[:, 1] < self.outlier_probability, u[:, 2], 1.0)
        else:
            spurious = np.ones((k, n))
        return noise, dropout, spurious

    def function(self, grid: SeabedGrid) -> ca.Function:
        """:func:`sonar_function` for this array and seabed grid."""
        return sonar_function(self, grid)

    def _measure(self, eta, seabed, noise, dropout, spurious) -> np.ndarray:
        if self._seabed is not seabed:  # the Function and the seabed's values (a DM: converted once)
            self._seabed, self._values = seabed, (self.function(seabed.grid), ca.DM(seabed.values_input()))
        fn, values = self._values
        r, ok = fn(np.asarray(eta, dtype=float)[:6], noise, dropout, spurious, values)
        return np.where(np.asarray(ok).ravel() > 0.5, np.asarray(r).ravel(), np.nan)

    def true_ranges(self, eta, seabed) -> np.ndarray:
        """Noise-free ranges along each beam, m, shape (n,); NaN beyond max range / off the grid."""
        n = self.n
        return self._measure(eta, seabed, np.zeros(n), np.zeros(n), np.ones(n))

    def measure(self, eta, seabed) -> np.ndarray:
        """Simulated sonar ranges from the true pose.

        Parameters
        ----------
        eta : array_like, shape (6,)
            True pose ``(x, y, z, φ, θ, ψ)``, m and rad.
        seabed : rovctl.world.seabed.Seabed

        Returns
        -------
        ndarray, shape (n,)
            Range per beam, m: true range + N(0, noise_std²), clipped at 0; NaN for a dropout,
            for no return within the maximum range (true or noisy), or off the seabed grid.
        """
        noise, dropout, spurious = self.draw(1)
        return self._measure(eta, seabed, noise[0], dropout[0], spurious[0])

    def estimate(self, eta, ranges, prior: "SeabedEstimate | None" = None) -> "SeabedEstimate":
        """:func:`estimate_seabed` with this array's geometry and residual threshold."""
        return estimate_seabed(eta, ranges, self, threshold=self.residual_threshold, prior=prior)


# ------------------------------------------------------------------------------ follower
def _follower_expr(altitude_setpoint, look_ahead_time, T, state, est, eta, nu, dt):
    """The follower's next state, z_ref and its rate (see :class:`BottomFollower`)."""
    z_ref, _, z_raw, z_ref_set, z_raw_set = (state[i] for i in range(5))
    fresh = est[_IDX["valid"]] > 0.5  # a valid estimate replaces the held plane
    plane = [ca.if_else(fresh, est[_IDX[f]], state[5 + i]) for i, f in
             enumerate(("valid", "seabed_depth", "slope_x", "slope_y", "x", "y"))]
    has_plane = plane[0] > 0.5
    R = rotation_matrix(eta[3:6])
    v = ca.mtimes(R[0:2, :], nu[0:3])  # horizontal NED velocity
    x_la = eta[0] + v[0] * look_ahead_time
    y_la = eta[1] + v[1] * look_ahead_time
    u1 = plane[1] + plane[2] * (x_la - plane[4]) + plane[3] * (y_la - plane[5]) - altitude_setpoint
    u0 = ca.if_else(z_raw_set > 0.5, z_raw, u1)  # was holding the vehicle's depth: filter the step from there
    if T == 0.0:
        z_new, rate = u1, (u1 - u0) / dt
        first = z_raw_set < 0.5
    else:
        s = (u1 - u0) / dt
        alpha = ca.exp(-dt / T)
        z_new = u1 - s * T + alpha * (z_ref - u0 + s * T)  # first-order hold, exact for ramps
        rate = (u1 - z_new) / T
        first = ca.logic_and(z_raw_set < 0.5, z_ref_set < 0.5)
    z_new = ca.if_else(first, u1, z_new)  # first estimate: start on the reference
    rate = ca.if_else(first, 0.0, rate)
    z_out = ca.if_else(has_plane, z_new, eta[2])  # no plane yet: stay at the vehicle's depth
    rate_out = ca.if_else(has_plane, rate, 0.0)
    nxt = ca.vertcat(z_out, rate_out, ca.if_else(has_plane, u1, z_raw), 1.0, ca.if_else(has_plane, 1.0, z_raw_set),
                     *plane)
    return nxt, z_out, rate_out


@functools.lru_cache(maxsize=16)
def _bottom_follower_function(altitude_setpoint: float, look_ahead_time: float, T: float) -> ca.Function:
    state = ca.SX.sym("state", len(FOLLOWER_STATE))
    est = ca.SX.sym("estimate", _N_EST)
    eta = ca.SX.sym("eta", 6)
    nu = ca.SX.sym("nu", 6)
    dt = ca.SX.sym("dt")
    nxt, z_ref, rate = _follower_expr(altitude_setpoint, look_ahead_time, T, state, est, eta, nu, dt)
    return ca.Function("bottom_follower_step", [state, est, eta, nu, dt], [nxt, z_ref, rate],
                       ["state", "estimate", "eta", "nu", "dt"], ["state_next", "z_ref", "z_ref_rate"])


def bottom_follower_function(altitude_setpoint: float, look_ahead_time: float = 0.0,
                             filter_time_constant: float = 1.0) -> ca.Function:
    """The look-ahead depth-reference filter as a step Function.

    ``bottom_follower_step(state[11], estimate[12], eta[6], nu[6], dt) -> (state_next[11], z_ref, z_ref_rate)``

    ``state`` is laid out as :data:`FOLLOWER_STATE` (the initial state: zeros); ``estimate``, this
    step's seabed estimate (:data:`ESTIMATE_FIELDS`; invalid: the held plane is used); ``eta``,
    ``nu`` the (estimated) pose and body velocity (m, rad, m/s, rad/s); ``dt`` the time since the
    last call, s. ``z_ref`` is the depth reference, m (NED z), ``z_ref_rate`` its rate, m/s. The
    law is documented in :class:`BottomFollower`; setpoint, look-ahead and time constant are baked in.
    """
    return _bottom_follower_function(float(altitude_setpoint), float(look_ahead_time), float(filter_time_constant))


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
    The law is :func:`bottom_follower_function`; this object holds its state (:attr:`state`,
    :data:`FOLLOWER_STATE`). Choices:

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
        self.function = bottom_follower_function(self.altitude_setpoint, self.look_ahead_time,
                                                 self.filter_time_constant)
        self.reset()

    def reset(self) -> None:
        """Forget the filter state and the held plane."""
        self.state = np.zeros(len(FOLLOWER_STATE))

    @property
    def z_ref(self) -> float:
        """The last depth reference, m (NaN before the first step)."""
        return float(self.state[0]) if self.state[3] > 0.5 else float("nan")

    @property
    def z_ref_rate(self) -> float:
        """Its rate, m/s."""
        return float(self.state[1])

    def step(self, dt: float, eta, nu, estimate: SeabedEstimate | None) -> tuple[float, float]:
        """Advance the reference by ``dt``.

        Parameters
        ----------
        dt : float
            Time since the last call, s (> 0).
        eta : array_like, shape (6,)
            Pose (estimated in a closed loop), m and rad.
        nu : array_like, shape (6,)
            Body velocity ``(u, v, w, p, q, r)``, m/s and rad/s.
        estimate : SeabedEstimate or None
            This step's seabed estimate (may be invalid: then the last plane is held).

        Returns
        -------
        z_ref : float
            Depth reference, m (NED z).
        z_ref_rate : float
            Its time derivative, m/s.
        """
        est = _NO_ESTIMATE if estimate is None else estimate.to_vector()
        nxt, z_ref, rate = self.function(self.state, est, np.asarray(eta, dtype=float), np.asarray(nu, dtype=float),
                                         float(dt))
        self.state = np.asarray(nxt).ravel()
        return float(z_ref), float(rate)


# ---------------------------------------------------------------------------- composed
@functools.lru_cache(maxsize=8)
def _bottom_following_function(geometry: tuple, grid: SeabedGrid, follower: tuple, dt: float, threshold: float,
                               n_iter: int) -> ca.Function:
    pos_k, dir_k, rmax_k = geometry
    n = len(rmax_k)
    sonar = _sonar_function(geometry, grid, n_iter)
    fit = _seabed_fit_function((pos_k, dir_k))
    follow = _bottom_follower_function(*follower)
    depth_fn = seabed_depth_function(grid)
    state = ca.MX.sym("state", len(BOTTOM_FOLLOWING_STATE))
    ping = ca.MX.sym("ping")
    outage = ca.MX.sym("outage")
    eta_true, eta_ctrl, nu_ctrl = ca.MX.sym("eta_true", 6), ca.MX.sym("eta_ctrl", 6), ca.MX.sym("nu_ctrl", 6)
    noise, dropout = ca.MX.sym("noise", n), ca.MX.sym("dropout", n)
    values = ca.MX.sym("values", grid.n_values)
    nf = len(FOLLOWER_STATE)
    f_state = state[0:nf]
    last_valid = state[nf:nf + _N_EST]
    last = state[nf + _N_EST:nf + 2 * _N_EST]
    rng, ok = sonar(eta_true, noise, dropout, ca.DM.ones(n), values)
    ok = ok * (1.0 - outage)  # an outage: every beam silent (the draws advance as usual)
    est = fit(eta_ctrl, rng, ok, last_valid, threshold)
    pinged = ping > 0.5
    # the ray cast and the plane fit run only on a ping sample (a short-circuit conditional in the C);
    # between pings the ranges are 0 and the estimate is the last one
    pinged_out = ca.if_else(pinged, ca.vertcat(rng * ok, ok, est), ca.vertcat(ca.DM.zeros(2 * n), last), True)
    rng_ok, ok, last = pinged_out[0:n], pinged_out[n:2 * n], pinged_out[2 * n:]
    last_valid = ca.if_else(ca.logic_and(pinged, last[_IDX["valid"]] > 0.5), last, last_valid)
    f_next, z_ref, rate = follow(f_state, last, eta_ctrl, nu_ctrl, dt)
    depth, gradient, on = depth_fn(eta_true[0:2], values)
    has = last_valid[_IDX["valid"]]
    outs = [ca.vertcat(f_next, last_valid, last), z_ref, rate, has * last_valid[_IDX["altitude"]],
            has * last_valid[_IDX["seabed_depth"]], has, last[_IDX["valid"]], on * depth, on * (depth - eta_true[2]), on,
            on * gradient, rng_ok, ok]
    return ca.Function("bottom_following_step",
                       [state, ping, outage, eta_true, eta_ctrl, nu_ctrl, noise, dropout, values], outs,
                       ["state", "ping", "outage", "eta_true", "eta_ctrl", "nu_ctrl", "noise", "dropout", "values"],
                       list(BOTTOM_FOLLOWING_OUTPUTS))


def bottom_following_initial_state() -> np.ndarray:
    """The initial state of :func:`bottom_following_function`: no filter, no estimate yet, (35,)."""
    return np.concatenate([np.zeros(len(FOLLOWER_STATE)), _NO_ESTIMATE, _NO_ESTIMATE])


def bottom_following_function(sonar: SonarArray, grid: SeabedGrid, follower: BottomFollower, dt: float,
                              n_iter: int = RAY_ITERATIONS) -> ca.Function:
    """One controller sample of a survey's bottom following as a step Function.

    ``bottom_following_step(state[35], ping, outage, eta_true[6], eta_ctrl[6], nu_ctrl[6], noise[n],
    dropout[n], values[grid.n_values]) -> (state_next[35], z_ref, z_ref_rate, altitude_est,
    seabed_depth_est, has_estimate, valid, seabed_depth_true, altitude_true, on_grid_true,
    gradient_true[2], ranges[n], range_valid[n])``

    Parameters
    ----------
    sonar : SonarArray
        Beam geometry and the plane fit's residual threshold (baked in; its outlier draws are
        not used: a survey's sonars have none).
    grid : rovctl.world.seabed.SeabedGrid
        The seabed grid (baked in); its depths are the ``values`` input (:meth:`Seabed.values_input`).
    follower : BottomFollower
        Setpoint, look-ahead and filter time constant (baked in).
    dt : float
        The controller period, s (baked in).

    Notes
    -----
    Inputs: ``state`` (:data:`BOTTOM_FOLLOWING_STATE`, initially
    :func:`bottom_following_initial_state`); ``ping`` 1.0 at a sonar sample (else the last
    estimate is held); ``outage`` 1.0 while the sonars are out (every beam silent);
    ``eta_true`` the true pose, which the beams are cast from; ``eta_ctrl``, ``nu_ctrl`` the pose and
    body velocity the controller sees, which place the hits and drive the look-ahead; ``noise``
    (m) and ``dropout`` (0/1) this ping's draws (:meth:`SonarArray.draw`; any values when
    ``ping`` = 0).

    Outputs: ``z_ref`` (m) and ``z_ref_rate`` (m/s), the depth reference; ``altitude_est`` and
    ``seabed_depth_est`` (m) of the last valid estimate, ``has_estimate`` = 1.0 once there is one
    (0 and 0 before); ``valid``, whether the latest ping gave a valid estimate; the truth under
    the vehicle from the true pose: ``seabed_depth_true``, ``altitude_true`` (m), ``on_grid_true``
    (0: off the seabed map, the two are then 0) and ``gradient_true`` (∂z/∂x, ∂z/∂y, for the
    camera coverage); this ping's ``ranges`` (m, 0 where not valid) and ``range_valid``.

    The sample runs :func:`sonar_function` (on a ping), :func:`seabed_fit_function` with the last
    valid estimate as prior, and :func:`bottom_follower_function` on the latest estimate. Built as
    an MX graph so the seabed ``values`` reach the grid lookups by reference.
    """
    follow = (follower.altitude_setpoint, follower.look_ahead_time, follower.filter_time_constant)
    return _bottom_following_function(_key(sonar.positions, sonar.directions, sonar.max_ranges), grid, follow,
                                      float(dt), float(sonar.residual_threshold), int(n_iter))
