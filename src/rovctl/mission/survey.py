"""Survey geometry: lawn-mower lines over a rectangle and the camera coverage raster.

The survey rectangle is given by a corner (north, east), a size (length along the survey
heading, width to starboard of it) and the heading ψ_s. Its frame has axes

    e_along = (cos ψ_s, sin ψ_s),   e_across = (−sin ψ_s, cos ψ_s)   (to starboard, NED),

and a point is ``corner + a·e_along + b·e_across`` with a ∈ [0, length], b ∈ [0, width].

Lines run along the length. The camera's across-track swath at altitude h is
``w = 2 h tan(fov_across/2)`` (flat seabed, level camera); adjacent lines are ``w (1 − overlap)``
apart. The lines are centred across the width, which insets the outer lines by at most half a
swath, so the whole width is imaged with at least the requested side overlap. Consecutive lines
alternate direction.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..config import REQUIRED, Schema, number, vector
from ..errors import InputError
from ..vessel.model import rotation, rotations, wrap_angle

__all__ = ["SURVEY", "SurveyLine", "lawnmower_lines", "swath_width", "line_spacing", "SurveyConfig", "CoverageRaster"]


def _wrap(angle: float) -> float:
    """A line's heading wrapped to (−π, π] (a westward line heads +π)."""
    return -wrap_angle(-float(angle))


@dataclass(frozen=True)
class SurveyLine:
    """One straight survey line in the north-east plane.

    Attributes
    ----------
    start, end : ndarray, shape (2,)
        North-east end points, m.
    heading : float
        Course from start to end, rad, in (−π, π].
    index : int
        Position in the survey (0 first).
    """

    start: np.ndarray
    end: np.ndarray
    heading: float
    index: int = 0

    @property
    def length(self) -> float:
        """Line length, m."""
        return float(np.hypot(*(self.end - self.start)))

    def cross_track(self, x: float, y: float) -> float:
        """Signed horizontal distance of ``(x, y)`` from the line, m (positive to starboard)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        return -(x - self.start[0]) * s + (y - self.start[1]) * c

    def along_track(self, x: float, y: float) -> float:
        """Distance of ``(x, y)`` along the line from ``start``, m."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        return (x - self.start[0]) * c + (y - self.start[1]) * s


def swath_width(altitude: float, fov_across: float) -> float:
    """Across-track footprint width of a level camera over a flat seabed, m: 2 h tan(fov/2)."""
    return 2.0 * altitude * math.tan(fov_across / 2.0)


def line_spacing(altitude: float, fov_across: float, side_overlap: float) -> float:
    """Distance between adjacent survey lines, m: swath · (1 − side_overlap)."""
    return swath_width(altitude, fov_across) * (1.0 - side_overlap)


def lawnmower_lines(
    corner,
    size,
    heading: float,
    altitude: float,
    fov_across: float,
    side_overlap: float,
    run_in: float = 0.0,
) -> list[SurveyLine]:
    """Parallel, alternating survey lines covering a rectangle.

    Parameters
    ----------
    corner : (float, float)
        North-east corner the rectangle grows from, m.
    size : (float, float)
        ``(length, width)``: along the survey heading and to starboard of it, m.
    heading : float
        Survey heading ψ_s (direction of the first line), rad.
    altitude : float
        Planned height of the camera above the seabed, m (the vehicle's altitude minus the
        camera's mounting depth below the vehicle origin; :meth:`SurveyConfig.lines` does this).
    fov_across : float
        Camera's full across-track field of view, rad, in (0, π).
    side_overlap : float
        Required overlap of adjacent swaths, fraction in [0, 1).
    run_in : float
        Extension of every line beyond both ends of the rectangle, m (so the vehicle is settled
        on the line before imaging starts and turns outside the rectangle).

    Returns
    -------
    list of SurveyLine
        ``n = max(1, ceil((width − swath)/spacing) + 1)`` lines at across-track offsets
        ``b_k = b_0 + k·spacing`` with ``b_0 = (width − (n − 1)·spacing)/2`` (a single line runs
        down the middle); even lines run along ψ_s, odd lines back along ψ_s + π.

    Raises
    ------
    InputError
        A non-positive size or altitude, a field of view outside (0, π), an overlap outside [0, 1),
        a negative run-in.
    """
    length, width = (float(v) for v in size)
    cx, cy = (float(v) for v in corner)
    if not (length > 0 and width > 0):
        raise InputError(f"must be positive, got {size!r}", key="size")
    if not altitude > 0:
        raise InputError(f"must be positive, got {altitude}", key="altitude")
    if not 0 < fov_across < math.pi:
        raise InputError(f"must be in (0, π) rad, got {fov_across}", key="fov_across")
    if not 0 <= side_overlap < 1:
        raise InputError(f"must be in [0, 1), got {side_overlap}", key="side_overlap")
    if not run_in >= 0:
        raise InputError(f"must not be negative, got {run_in}", key="run_in")
    swath = swath_width(altitude, fov_across)
    spacing = swath * (1.0 - side_overlap)
    n = 1 if width <= swath else int(math.ceil((width - swath) / spacing - 1e-9)) + 1
    b0 = 0.5 * (width - (n - 1) * spacing)
    ca, sa = math.cos(heading), math.sin(heading)
    along = np.array([ca, sa])
    across = np.array([-sa, ca])
    origin = np.array([cx, cy])
    lines = []
    for k in range(n):
        base = origin + (b0 + k * spacing) * across
        p0 = base - run_in * along
        p1 = base + (length + run_in) * along
        if k % 2 == 0:
            lines.append(SurveyLine(p0, p1, _wrap(heading), k))
        else:
            lines.append(SurveyLine(p1, p0, _wrap(heading + math.pi), k))
    return lines


# ------------------------------------------------------------------------------------ config
SURVEY = Schema("survey", {
    "corner": vector(2, REQUIRED, "[north, east] of the rectangle's corner", unit="m", convert=tuple),
    "size": vector(2, REQUIRED, "[length, width]: along-track length × width", unit="m", gt=0.0, convert=tuple),
    "heading_deg": number(REQUIRED, "survey heading, clockwise from north", unit="deg"),
    "altitude": number(REQUIRED, "altitude setpoint", unit="m", gt=0.0),
    "side_overlap": number(REQUIRED, "side overlap of neighbouring swaths", ge=0.0, lt=1.0),
    "speed": number(REQUIRED, "along-line speed", unit="m/s", gt=0.0),
    "run_in": number(2.0, "straight run-in before each line", unit="m", ge=0.0),
    "coverage_resolution": number(0.1, "coverage raster cell", unit="m", gt=0.0),
    "max_imaging_height": number(math.inf, "largest camera height above the seabed at which a frame counts",
                                 unit="m", gt=0.0, allow_inf=True),
    "fov_across_deg": number(None, "across-track field of view for line planning (default: the camera's)",
                             unit="deg", gt=0.0, lt=180.0),
}, doc="lawn-mower survey and camera coverage")
"""The ``[survey]`` table, declared once."""


@dataclass(frozen=True)
class SurveyConfig:
    """The ``[survey]`` table of a scenario, validated, defaults filled in.

    Keys: ``corner`` ([north, east], m), ``size`` ([length, width], m), ``heading_deg`` (survey
    heading, degrees clockwise from north), ``altitude`` (altitude setpoint, m), ``side_overlap``
    (fraction in [0, 1)), ``speed`` (along-line speed, m/s) — all required; ``run_in`` (m, 2.0),
    ``coverage_resolution`` (raster cell, m, 0.1), ``max_imaging_height`` (largest camera height
    above the seabed at which a frame counts for coverage, m, ``inf``), ``fov_across_deg`` (overrides the vessel
    camera's across-track field of view for line planning; default: the camera's). The bottom
    follower's look-ahead and filter belong to the scenario's ``[bottom_following]`` table.
    """

    corner: tuple
    size: tuple
    heading: float
    altitude: float
    side_overlap: float
    speed: float
    run_in: float = 2.0
    coverage_resolution: float = 0.1
    max_imaging_height: float = math.inf
    fov_across: float | None = None
    source: str = "<dict>"

    heading_deg: float | None = None
    fov_across_deg: float | None = None

    @classmethod
    def from_dict(cls, d: Mapping, source="<dict>") -> "SurveyConfig":
        """Validate a ``[survey]`` table (:data:`SURVEY`); InputError naming ``survey.<key>`` on any problem."""
        v = SURVEY.parse(d, str(source))
        fov = v["fov_across_deg"]
        # the degrees are kept as given, so the resolved scenario writes back exactly what was read
        return cls(heading=math.radians(v["heading_deg"]), fov_across=None if fov is None else math.radians(fov),
                   source=str(source), **{k: x for k, x in v.items()})

    def to_dict(self) -> dict:
        """The table with every default filled in (``fov_across_deg`` only if set)."""
        d = dataclasses.asdict(self)
        if self.heading_deg is None:  # built from radians in code
            d["heading_deg"] = math.degrees(self.heading)
        if self.fov_across_deg is None and self.fov_across is not None:
            d["fov_across_deg"] = math.degrees(self.fov_across)
        return SURVEY.dump(d)

    def camera_height(self, camera=None) -> float:
        """The camera's height above the seabed at the survey altitude in level flight, m: the altitude less the
        camera's mounting depth below the vehicle origin (body z); the altitude itself without a camera. It sets
        the swath the lines are planned with, and whether a frame counts (``max_imaging_height``)."""
        return self.altitude - (0.0 if camera is None else float(camera.position[2]))

    def lines(self, camera=None) -> list[SurveyLine]:
        """The survey's lawn-mower lines, planned with ``fov_across`` or the camera's.

        The swath is computed at the camera's height above the seabed in level flight,
        ``altitude − camera.position[2]``.

        Raises
        ------
        InputError
            Neither ``fov_across_deg`` in the table nor a camera in the vessel file.
        """
        fov = self.fov_across if self.fov_across is not None else (None if camera is None else camera.fov_across)
        if fov is None:
            raise InputError("no camera in the vessel file; set fov_across_deg", self.source, "survey.fov_across_deg")
        height = self.camera_height(camera)
        if height <= 0:
            raise InputError(
                f"the camera sits {camera.position[2]} m below the vehicle origin, at or below the seabed at "
                f"altitude {self.altitude} m",
                self.source,
                "survey.altitude",
            )
        return lawnmower_lines(self.corner, self.size, self.heading, height, fov, self.side_overlap, self.run_in)

    def coverage_raster(self) -> "CoverageRaster":
        """An empty :class:`CoverageRaster` of the survey rectangle."""
        return CoverageRaster(
            self.corner, self.size, self.heading, self.coverage_resolution, max_height=self.max_imaging_height
        )


# ------------------------------------------------------------------------------ coverage
_CHUNK = 2048  # footprints whose (footprint, row) pairs are formed at once
_FILL_CELLS = 1 << 22  # largest difference array of one fill block, cells

class CoverageRaster:
    """Which parts of the survey rectangle the camera has imaged.

    The raster lives in the rectangle's own frame: cell (i, j) is centred at along-track
    ``a = (i + ½)·res_a`` and across-track ``b = (j + ½)·res_b`` with ``res_a = length/n_a``,
    ``res_b = width/n_b`` and ``n = ceil(size/resolution)``. A cell counts as imaged when its
    centre lies inside a camera footprint.

    Parameters
    ----------
    corner : (float, float)
        North-east corner, m.
    size : (float, float)
        ``(length, width)``, m.
    heading : float
        Survey heading ψ_s, rad.
    resolution : float
        Largest cell side, m.
    max_height : float
        Largest camera height above the seabed plane at which a frame counts as imaging the
        seabed, m (visibility; default: no limit). Frames taken higher are skipped.

    Attributes
    ----------
    grid : ndarray of bool, shape (n_a, n_b)
        Imaged cells; ``grid[i, j]`` is along-track cell i, across-track cell j.
    res : (float, float)
        Cell sides ``(res_a, res_b)``, m.
    n_updates, n_skipped : int
        Footprints offered, and those skipped (a corner ray missed the seabed plane, or the camera
        was above ``max_height``).
    """

    def __init__(self, corner, size, heading: float, resolution: float, *, max_height: float = math.inf):
        self.corner = np.array(corner, dtype=float)
        self.size = tuple(float(v) for v in size)
        if not (self.size[0] > 0 and self.size[1] > 0):
            raise InputError(f"must be positive, got {size!r}", key="size")
        if not resolution > 0:
            raise InputError(f"must be positive, got {resolution}", key="resolution")
        if not max_height > 0:
            raise InputError(f"must be positive, got {max_height}", key="max_height")
        self.max_height = float(max_height)
        self.heading = float(heading)
        self.shape = tuple(max(1, math.ceil(v / resolution - 1e-9)) for v in self.size)
        self.res = (self.size[0] / self.shape[0], self.size[1] / self.shape[1])
        ca, sa = math.cos(heading), math.sin(heading)
        self._to_local = np.array([[ca, sa], [-sa, ca]])  # NED (x, y) offset → (a, b)
        self.grid = np.zeros(self.shape, dtype=bool)
        self.n_updates = 0
        self.n_skipped = 0

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell centres and the imaged mask, for plotting.

        Returns
        -------
        x, y : ndarray, shape (n_a, n_b)
            North and east coordinates of the cell centres, m.
        imaged : ndarray of bool, shape (n_a, n_b)
            A copy of :attr:`grid`.
        """
        a = (np.arange(self.shape[0]) + 0.5) * self.res[0]
        b = (np.arange(self.shape[1]) + 0.5) * self.res[1]
        A, B = np.meshgrid(a, b, indexing="ij")
        ned = self._to_local.T @ np.stack([A.ravel(), B.ravel()])
        x = (self.corner[0] + ned[0]).reshape(self.shape)
        y = (self.corner[1] + ned[1]).reshape(self.shape)
        return x, y, self.grid.copy()

    def outline(self) -> np.ndarray:
        """The rectangle's corners in NED (closed polygon), shape (5, 2), m."""
        L, W = self.size
        ab = np.array([[0, 0], [L, 0], [L, W], [0, W], [0, 0]], dtype=float)
        return self.corner + ab @ self._to_local

    def footprint(self, eta, altitude: float, camera, seabed_gradient=(0.0, 0.0)) -> np.ndarray | None:
        """Camera footprint on the local seabed plane, corners in NED, shape (4, 2), or None.

        The four corner rays of the field of view, body directions
        ``(±tan(fov_along/2), ±tan(fov_across/2), 1)`` (camera looking along body z, down), are
        rotated by R(Θ) and intersected with the plane through ``(x, y, z + altitude)`` with
        gradient ``seabed_gradient`` (horizontal by default). None when a corner ray does not
        reach the plane (camera tilted to the horizon, or below the seabed), or when the camera is
        higher above it than ``max_height``.
        """
        corners = self._footprint(eta, altitude, camera, seabed_gradient)
        return None if corners is None else np.array(corners)

    def _footprint(self, eta, altitude, camera, seabed_gradient, R=None):
        """One footprint's corners as a list of four (x, y), or None: :meth:`_footprints` with m = 1."""
        R = rotation(eta[3:6]) if R is None else R
        corners, ok = self._footprints(np.reshape(np.asarray(eta, float), (1, 6)), [altitude], camera,
                                       np.reshape(np.asarray(seabed_gradient, float), (1, 2)),
                                       np.reshape(np.asarray(R, float), (1, 3, 3)))
        return [tuple(c) for c in corners[0].tolist()] if ok[0] else None

    def _footprints(self, etas, altitudes, camera, gradients, R):
        """Footprint corners of m poses at once: NED corners (m, 4, 2) in cyclic order, and a mask (m,)
        of the usable ones (False: the camera is not in (0, max_height] above the plane, or a corner
        ray does not reach it). Every operation is elementwise, in the order of the single-pose
        formula, so each row is bit-for-bit what the scalar arithmetic gives."""
        E = np.asarray(etas, dtype=float).reshape(-1, 6)
        m = E.shape[0]
        alt = np.asarray(altitudes, dtype=float).reshape(m)
        G = np.asarray(gradients, dtype=float).reshape(m, 2)
        R = np.asarray(R, dtype=float).reshape(m, 3, 3)
        x, y, z = E[:, 0], E[:, 1], E[:, 2]
        ta, tb = math.tan(camera.fov_along / 2.0), math.tan(camera.fov_across / 2.0)
        cx, cy, cz = (float(v) for v in camera.position)
        ox = x + R[:, 0, 0] * cx + R[:, 0, 1] * cy + R[:, 0, 2] * cz
        oy = y + R[:, 1, 0] * cx + R[:, 1, 1] * cy + R[:, 1, 2] * cz
        oz = z + R[:, 2, 0] * cx + R[:, 2, 1] * cy + R[:, 2, 2] * cz
        gx, gy = G[:, 0], G[:, 1]
        # the four corner rays in cyclic order, body (±tan, ±tan, 1): columns of (m, 4)
        bx = np.array([ta, ta, -ta, -ta])
        by = np.array([tb, -tb, -tb, tb])
        Rc = R[:, :, :, None]  # R[:, r, c] broadcast over the four rays
        rx = Rc[:, 0, 0] * bx + Rc[:, 0, 1] * by + Rc[:, 0, 2]
        ry = Rc[:, 1, 0] * bx + Rc[:, 1, 1] * by + Rc[:, 1, 2]
        rz = Rc[:, 2, 0] * bx + Rc[:, 2, 1] * by + Rc[:, 2, 2]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            height = z + alt + gx * (ox - x) + gy * (oy - y) - oz  # camera to plane, vertically
            denom = rz - gx[:, None] * rx - gy[:, None] * ry
            # NaN passes the ray test, as in a scalar `if denom <= 1e-9: skip`
            ok = (0 < height) & (height <= self.max_height) & ~(denom <= 1e-9).any(axis=1)
            lam = height[:, None] / denom
            corners = np.stack([ox[:, None] + lam * rx, oy[:, None] + lam * ry], axis=-1)
        return corners, ok

    def update(self, eta, altitude: float, camera, seabed_gradient=(0.0, 0.0), R=None) -> int:
        """Mark the cells inside the present camera footprint.

        Parameters
        ----------
        eta : array_like, shape (6,)
            True pose, m and rad.
        altitude : float
            True vertical altitude of the vehicle origin above the seabed, m.
        camera : rovctl.vessel.params.Camera
        seabed_gradient : (float, float)
            Local seabed gradient (∂z/∂x, ∂z/∂y) for a tilted local plane; default horizontal.
        R : ndarray, shape (3, 3), optional
            R(Θ) of ``eta`` if already evaluated (:func:`rovctl.vessel.model.rotations` for many poses).

        Returns
        -------
        int
            Number of cells newly imaged.

        Notes
        -----
        The footprint is a convex quadrilateral. For each raster row (along-track cell centre a)
        inside its bounding box, the four edge half-planes give an interval of b; the cells whose
        centres fall in it are set. The cost scales with the footprint's rows, not with the survey.
        This is :meth:`update_many` with one pose.
        """
        eta = np.asarray(eta, dtype=float).reshape(6)
        R = rotation(eta[3:6]) if R is None else R
        return self.update_many(eta[None, :], [altitude], camera, np.reshape(np.asarray(seabed_gradient, float), (1, 2)),
                                np.reshape(np.asarray(R, float), (1, 3, 3)))

    def update_many(self, etas, altitudes, camera, gradients=None, R=None) -> int:
        """Mark the cells inside m camera footprints: the same cells and counters as m :meth:`update` calls.

        Parameters
        ----------
        etas : array_like, shape (m, 6)
            True poses, m and rad.
        altitudes : array_like, shape (m,)
            True vertical altitudes of the vehicle origin above the seabed, m.
        camera : rovctl.vessel.params.Camera
        gradients : array_like, shape (m, 2), optional
            Local seabed gradients (∂z/∂x, ∂z/∂y); default horizontal.
        R : ndarray, shape (m, 3, 3), optional
            R(Θ) of each pose if already evaluated; default :func:`rovctl.vessel.model.rotations`.

        Returns
        -------
        int
            Number of cells newly imaged (the sum of what the m calls would return).

        Notes
        -----
        All footprints' corners are computed at once; then, for every (footprint, raster row in its
        bounding box) pair, the b-interval from the four edge half-planes, with the same ceil/floor
        arithmetic as one footprint at a time. The intervals are set through a per-row difference
        array over their bounding box (in blocks of at most ``_FILL_CELLS`` cells). A footprint with
        a non-finite corner images nothing.
        """
        E = np.asarray(etas, dtype=float).reshape(-1, 6)
        m = E.shape[0]
        if m == 0:
            return 0
        G = np.zeros((m, 2)) if gradients is None else gradients
        R = rotations(E[:, 3:6]) if R is None else R
        corners, ok = self._footprints(E, altitudes, camera, G, R)
        self.n_updates += m
        self.n_skipped += int(m - np.count_nonzero(ok))
        new = 0
        idx = np.flatnonzero(ok)
        for c0 in range(0, idx.size, _CHUNK):  # bounds the (footprint, row) pairs held at once
            new += self._mark(corners[idx[c0:c0 + _CHUNK]])
        return new

    def _mark(self, corners) -> int:
        """Set the cells whose centres lie in the convex quadrilaterals ``corners`` (k, 4, 2), NED."""
        c, s = (float(v) for v in self._to_local[0])
        x0, y0 = (float(v) for v in self.corner)
        ra, rb = self.res
        na, nb = self.shape
        dx, dy = corners[:, :, 0] - x0, corners[:, :, 1] - y0
        A = dx * c + dy * s  # along-track a of each corner, (k, 4)
        B = -dx * s + dy * c  # across-track b
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            a0, a1, a2, a3 = A.T  # column ufuncs: cheaper than axis reductions on a few rows
            i0 = np.maximum(0.0, np.ceil(np.minimum(np.minimum(a0, a1), np.minimum(a2, a3)) / ra - 0.5))
            i1 = np.minimum(na - 1.0, np.floor(np.maximum(np.maximum(a0, a1), np.maximum(a2, a3)) / ra - 0.5))
            keep = i1 >= i0  # False for a non-finite corner too
            if not keep.all():
                if not keep.any():
                    return 0
                A, B, i0, i1 = A[keep], B[keep], i0[keep], i1[keep]
            i0, i1 = i0.astype(np.int64), i1.astype(np.int64)
            A1, B1 = A[:, [1, 2, 3, 0]], B[:, [1, 2, 3, 0]]  # corner k + 1
            t = A * B1 - A1 * B
            area2 = 0.0 + t[:, 0] + t[:, 1] + t[:, 2] + t[:, 3]  # summed in the shoelace order
            sign = np.where(area2 > 0, 1.0, -1.0)[:, None]
            # edge k: inside ⇔ sign·(e_a (b − b_k) − e_b (a − a_k)) ≥ 0, a bound on b for e_a ≠ 0
            EA, EB = A1 - A, B1 - B
            SEA = sign * EA
            # every (footprint, raster row in its bounding box) pair
            counts = i1 - i0 + 1
            if counts.size == 1:  # one footprint: its edges broadcast over its rows
                i = np.arange(i0[0], i1[0] + 1)
                ak, bk, ea, eb, sea, msign = A, B, EA, EB, SEA, -sign
            else:
                f = np.repeat(np.arange(counts.size), counts)
                first = np.cumsum(counts) - counts
                i = i0[f] + (np.arange(f.size) - first[f])
                edges = np.stack([A, B, EA, EB, SEA, np.broadcast_to(-sign, A.shape)])  # (6, k, 4)
                ak, bk, ea, eb, sea, msign = edges[:, f]  # each (pairs, 4)
            d = (i + 0.5)[:, None] * ra - ak  # a − a_k at the row's cell centre a = (i + ½)·res_a
            val = bk + eb * d / ea
            pos, neg = sea > 0, sea < 0
            l0, l1, l2, l3 = np.where(pos, val, -np.inf).T
            h0, h1, h2, h3 = np.where(neg, val, np.inf).T
            o0, o1, o2, o3 = (~(pos | neg) & (msign * eb * d < 0)).T  # the row is outside an edge with e_a = 0
            lo = np.maximum(np.maximum(l0, l1), np.maximum(l2, l3))
            hi = np.minimum(np.minimum(h0, h1), np.minimum(h2, h3))
            out = o0 | o1 | o2 | o3
            use = ~out & (hi >= lo)
            j0 = np.maximum(0.0, np.ceil(lo / rb - 0.5))
            j1 = np.minimum(nb - 1.0, np.floor(hi / rb - 0.5))
            use &= j1 >= j0
        return self._fill(i[use], j0[use].astype(np.int64), j1[use].astype(np.int64))

    def _fill(self, i, j0, j1) -> int:
        """Set ``grid[i, j0 : j1 + 1]`` for every interval; the number of cells newly set."""
        if i.size == 0:
            return 0
        if i.size == 1:  # one row of one footprint: a slice
            row = self.grid[i[0], j0[0] : j1[0] + 1]
            new = row.size - int(np.count_nonzero(row))
            row[:] = True
            return new
        rows = max(1, _FILL_CELLS // (self.shape[1] + 1))
        r_lo, r_hi = int(i.min()), int(i.max())
        if r_hi - r_lo >= rows:  # a tall box: by blocks of rows
            order = np.argsort(i, kind="stable")
            i, j0, j1 = i[order], j0[order], j1[order]
            cuts = np.searchsorted(i, np.arange(r_lo, r_hi + 1, rows)[1:])
            return sum(self._fill_box(*p) for p in zip(*(np.split(v, cuts) for v in (i, j0, j1))) if p[0].size)
        return self._fill_box(i, j0, j1)

    def _fill_box(self, i, j0, j1) -> int:
        r0, c0 = int(i.min()), int(j0.min())
        h, w = int(i.max()) - r0 + 1, int(j1.max()) - c0 + 2  # one spare column for the interval ends
        base = (i - r0) * w
        n = h * w
        diff = np.bincount(base + (j0 - c0), minlength=n) - np.bincount(base + (j1 - c0 + 1), minlength=n)
        mask = np.cumsum(diff.reshape(h, w), axis=1)[:, :-1] > 0
        sub = self.grid[r0 : r0 + h, c0 : c0 + w - 1]
        new = int(np.count_nonzero(mask & ~sub))
        sub |= mask
        return new

    def fraction(self) -> float:
        """Share of the survey rectangle imaged at least once (cells with an imaged centre)."""
        return float(np.count_nonzero(self.grid)) / self.grid.size
