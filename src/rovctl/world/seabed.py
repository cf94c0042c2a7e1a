"""Seabed bathymetry: a regular grid of depths with bilinear interpolation and exact ray casting.

The seabed is a grid of depths in NED (z positive down, so a seabed depth is a positive number)
over a rectangle of the north-east plane. Element ``depths[i, j]`` is the depth at
``(x0 + i·dx, y0 + j·dy)``: the first index runs north (x), the second east (y). Between grid
nodes the surface is the bilinear interpolant, so it is continuous, and planar wherever the four
nodes of a cell are coplanar (a tilted plane is represented exactly).

Ray casting (the sonar beams) walks the cells a ray crosses in plan view (Amanatides & Woo 1987
grid traversal) and solves, in each cell, the quadratic that the bilinear patch gives along a
straight ray, so the range is exact to rounding, not to a march step.

The step Functions of the closed loop see the same surface symbolically: :func:`seabed_depth_function`
and :func:`ray_cast_function` bake in the grid's structure (:class:`SeabedGrid`) and take the cells'
bilinear coefficients as an input (:meth:`Seabed.values_input`), read through a parametric CasADi
interpolant; the ray cast there is a fixed number of patch-Newton steps, checked against the exact
cell walk in the tests.

A synthetic seabed (:meth:`Seabed.synthetic`) is a seeded plane plus sinusoidal undulations,
scaled so that the steepest slope of the *interpolated surface* equals ``max_slope_deg``. The
steepest slope of a bilinear surface is computed exactly from the grid (:meth:`Seabed.max_slope_deg`):
inside a cell, ∂z/∂x is a convex combination of the cell's two x-edge differences and ∂z/∂y of its
two y-edge differences, independently, so |∇z|² (convex) peaks at one of the four combinations.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np

from ..config import REQUIRED, Field, Schema, choice, integer, number, path, vector
from ..errors import InputError

__all__ = ["Seabed", "SeabedConfig", "SeabedGrid", "SEABED_SCHEMAS", "SEABED_TYPES", "MAX_CELLS", "RAY_ITERATIONS",
           "make_seabed", "survey_extent", "cell_lookup", "seabed_depth_expr", "seabed_depth_function", "ray_cast_expr",
           "ray_cast_function"]

SEABED_TYPES = ("synthetic", "file", "plane")
MAX_CELLS = 4_000_000
"""Largest generated seabed grid, nodes (32 MB of float64 per array): ``spacing`` beyond it is an error."""


def _spacing_pair(spacing, source, key) -> tuple[float, float]:
    try:
        s = np.array(spacing, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"must be a number or [dx, dy] in m, got {spacing!r}", source, key) from None
    if s.size == 1:
        s = np.repeat(s, 2)
    if s.size != 2 or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError(f"must be a positive number or [dx, dy] of positive numbers (m), got {spacing!r}", source, key)
    return float(s[0]), float(s[1])


def _axis(lo_hi, spacing: float, source, key) -> np.ndarray:
    """Grid coordinates from lo to (at least) hi with the given spacing."""
    try:
        lo, hi = (float(v) for v in lo_hi)
    except (TypeError, ValueError):
        raise InputError(f"must be [min, max] in m, got {lo_hi!r}", source, key) from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        raise InputError(f"must be [min, max] with max > min (m), got {lo_hi!r}", source, key)
    n = int(math.ceil((hi - lo) / spacing - 1e-9)) + 1
    return lo + spacing * np.arange(max(n, 2))


class Seabed:
    """Seabed depths on a regular grid, bilinearly interpolated.

    Parameters
    ----------
    depths : array_like, shape (nx, ny)
        Seabed depth (NED z, m, positive down) at ``(x0 + i·dx, y0 + j·dy)``; nx, ny ≥ 2, finite.
    origin : (float, float)
        ``(x0, y0)``, north and east of node ``[0, 0]``, m.
    spacing : float or (float, float)
        ``dx`` (north) and ``dy`` (east) node spacing, m.
    source : str
        Where the grid came from, for error messages.

    Raises
    ------
    InputError
        A grid that is not 2-D, smaller than 2×2, or holds NaN/inf; a non-positive spacing.
    """

    def __init__(self, depths, origin=(0.0, 0.0), spacing=1.0, source: str = "<array>"):
        self.source = str(source)
        try:
            z = np.array(depths, dtype=float)
        except (TypeError, ValueError):
            raise InputError("seabed grid must hold numbers", self.source) from None
        if z.ndim != 2 or z.shape[0] < 2 or z.shape[1] < 2:
            raise InputError(f"seabed grid must be 2-D with at least 2×2 nodes, got shape {z.shape}", self.source)
        if not np.all(np.isfinite(z)):
            i, j = np.argwhere(~np.isfinite(z))[0]
            raise InputError(f"seabed grid holds {z[i, j]} at row {i + 1}, column {j + 1}", self.source)
        z.setflags(write=False)
        self._z = z
        self.dx, self.dy = _spacing_pair(spacing, self.source, "spacing")
        try:
            self.x0, self.y0 = (float(v) for v in origin)
        except (TypeError, ValueError):
            raise InputError(f"origin must be [x0, y0] in m, got {origin!r}", self.source, "origin") from None
        self.nx, self.ny = z.shape
        # bilinear coefficients (a, b, c, e) of each cell: h = a + b s + c t + e s t, s, t ∈ [0, 1]
        z00 = z[:-1, :-1]
        coef = np.stack([z00, z[1:, :-1] - z00, z[:-1, 1:] - z00, z00 - z[1:, :-1] - z[:-1, 1:] + z[1:, 1:]], axis=-1)
        coef.setflags(write=False)
        self._coef = coef

    # ------------------------------------------------------------------ grid
    @property
    def depths(self) -> np.ndarray:
        """Read-only grid of depths, shape (nx, ny), m."""
        return self._z

    @property
    def x(self) -> np.ndarray:
        """North coordinates of the grid nodes, shape (nx,), m."""
        return self.x0 + self.dx * np.arange(self.nx)

    @property
    def y(self) -> np.ndarray:
        """East coordinates of the grid nodes, shape (ny,), m."""
        return self.y0 + self.dy * np.arange(self.ny)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the grid, m."""
        return (self.x0, self.x0 + self.dx * (self.nx - 1), self.y0, self.y0 + self.dy * (self.ny - 1))

    @property
    def grid(self) -> "SeabedGrid":
        """The grid's structure (sizes, origin, spacing), which a step Function bakes in."""
        return SeabedGrid(self.nx, self.ny, self.x0, self.y0, self.dx, self.dy)

    def values_input(self) -> np.ndarray:
        """The seabed as the ``values`` input of the seabed step Functions, shape (grid.n_values,), m.

        The bilinear coefficients ``(a, b, c, e)`` of every cell (``h = a + b s + c t + e s t``,
        from the depths: ``a = z00``, ``b = z10 − z00``, ``c = z01 − z00``,
        ``e = z00 − z10 − z01 + z11``) in CasADi's interpolant layout,
        ``values[k + 4·(i + (nx−1)·j)]`` = coefficient k of cell (i, j): one lookup gives a cell.
        A grid one cell wide repeats its cell (an interpolant axis needs two points).
        """
        coef = self._coef
        if coef.shape[0] == 1:
            coef = np.concatenate([coef, coef], axis=0)
        if coef.shape[1] == 1:
            coef = np.concatenate([coef, coef], axis=1)
        return np.ravel(np.moveaxis(coef, -1, 0), order="F")

    def grid_xy(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node coordinates and depths for plotting: ``X`` (north), ``Y`` (east), ``Z``, each (nx, ny), m."""
        X, Y = np.meshgrid(self.x, self.y, indexing="ij")
        return X, Y, self._z

    def contains(self, x, y) -> np.ndarray:
        """True where ``(x, y)`` lies on the grid (boundary included)."""
        fx = (np.asarray(x, dtype=float) - self.x0) / self.dx
        fy = (np.asarray(y, dtype=float) - self.y0) / self.dy
        return (fx >= 0) & (fx <= self.nx - 1) & (fy >= 0) & (fy <= self.ny - 1)

    def _locate(self, x, y):
        fx = (np.asarray(x, dtype=float) - self.x0) / self.dx
        fy = (np.asarray(y, dtype=float) - self.y0) / self.dy
        inside = (fx >= 0) & (fx <= self.nx - 1) & (fy >= 0) & (fy <= self.ny - 1)
        i = np.clip(np.floor(np.nan_to_num(fx)), 0, self.nx - 2).astype(np.intp)
        j = np.clip(np.floor(np.nan_to_num(fy)), 0, self.ny - 2).astype(np.intp)
        return i, j, fx - i, fy - j, inside

    def _corners(self, i, j):
        """Coefficients (a, b, c, e) of cells (i, j), each shaped like i."""
        return np.moveaxis(self._coef[i, j], -1, 0)

    # ------------------------------------------------------------ evaluation
    def depth(self, x, y) -> np.ndarray:
        """Seabed depth by bilinear interpolation.

        Parameters
        ----------
        x, y : array_like
            North and east positions, m (broadcast together).

        Returns
        -------
        ndarray
            Depth (NED z, m), NaN off the grid; for two Python/numpy float scalars a numpy float
            (computed without array overhead: this is the per-step "true depth under the vehicle").
        """
        if isinstance(x, (float, int)) and isinstance(y, (float, int)):
            return np.float64(self._depth_scalar(float(x), float(y)))
        i, j, s, t, inside = self._locate(x, y)
        a, b, c, e = self._corners(i, j)
        h = a + b * s + c * t + e * s * t
        return np.where(inside, h, np.nan)

    def _depth_scalar(self, x: float, y: float) -> float:
        # the per-step call (true depth under the vehicle): plain floats, no array overhead
        fx = (x - self.x0) / self.dx
        fy = (y - self.y0) / self.dy
        if not (0.0 <= fx <= self.nx - 1 and 0.0 <= fy <= self.ny - 1):
            return math.nan
        i = min(int(fx), self.nx - 2)
        j = min(int(fy), self.ny - 2)
        s, t = fx - i, fy - j
        a, b, c, e = self._coef[i, j].tolist()
        return a + b * s + c * t + e * s * t

    def gradient(self, x, y) -> np.ndarray:
        """Gradient ``(∂z/∂x, ∂z/∂y)`` of the interpolated seabed (dimensionless).

        On a cell boundary the gradient of the cell that starts there (or of the last cell) is
        returned. NaN off the grid.

        Returns
        -------
        ndarray, shape (..., 2)
        """
        if isinstance(x, (float, int)) and isinstance(y, (float, int)):
            fx, fy = (float(x) - self.x0) / self.dx, (float(y) - self.y0) / self.dy
            if not (0.0 <= fx <= self.nx - 1 and 0.0 <= fy <= self.ny - 1):
                return np.full(2, np.nan)
            i, j = min(int(fx), self.nx - 2), min(int(fy), self.ny - 2)
            _, b, c, e = self._coef[i, j].tolist()
            return np.array([(b + e * (fy - j)) / self.dx, (c + e * (fx - i)) / self.dy])
        i, j, s, t, inside = self._locate(x, y)
        _, b, c, e = self._corners(i, j)
        gx = np.where(inside, (b + e * t) / self.dx, np.nan)
        gy = np.where(inside, (c + e * s) / self.dy, np.nan)
        return np.stack(np.broadcast_arrays(gx, gy), axis=-1)

    def slope_deg(self, x, y) -> np.ndarray:
        """Local seabed slope, degrees from horizontal: atan(|∇z|). NaN off the grid."""
        g = self.gradient(x, y)
        return np.degrees(np.arctan(np.hypot(g[..., 0], g[..., 1])))

    def max_slope_deg(self) -> float:
        """Exact steepest slope of the interpolated surface over the whole grid, degrees.

        In a cell ∂z/∂x runs between the two x-edge differences and ∂z/∂y between the two y-edge
        differences (independently), so the maximum of |∇z| is at one of four edge combinations.
        """
        Z = self._z
        gx = np.diff(Z, axis=0) / self.dx  # (nx-1, ny): x-edges
        gy = np.diff(Z, axis=1) / self.dy  # (nx, ny-1): y-edges
        gx2 = np.maximum(gx[:, :-1] ** 2, gx[:, 1:] ** 2)  # per cell, larger of its two x-edges
        gy2 = np.maximum(gy[:-1, :] ** 2, gy[1:, :] ** 2)
        return float(np.degrees(np.arctan(np.sqrt(np.max(gx2 + gy2)))))

    # ------------------------------------------------------------ ray casting
    def ray_cast(self, origins, directions, max_range, *, method: str = "auto") -> np.ndarray:
        """Range along each ray to its first intersection with the seabed.

        Parameters
        ----------
        origins : array_like, shape (k, 3)
            Ray origins in NED, m.
        directions : array_like, shape (k, 3)
            Ray directions in NED (normalised here; ranges are along the unit direction).
        max_range : float or array_like, shape (k,)
            Largest range reported, m.
        method : {"auto", "vector", "scalar"}
            The same algorithm written twice: ``"vector"`` walks all rays at once with numpy
            (fast for many rays), ``"scalar"`` walks one ray at a time in plain Python floats
            (several times faster for the handful of sonar beams of a control step, where numpy's
            per-call overhead dominates). ``"auto"`` takes the scalar walk for k ≤ 8.

        Returns
        -------
        ndarray, shape (k,)
            Range, m; NaN when the ray leaves the grid or passes ``max_range`` before hitting, or
            starts off the grid; 0 when it starts on or below the seabed.

        Notes
        -----
        Cells are visited in the order the ray's plan-view projection crosses them; in a cell the
        bilinear patch along the ray, h(λ) − z(λ), is a quadratic Aλ² + Bλ + C and its smallest
        root in the cell's λ-interval is taken (numerically stable root formulas). If rounding
        lets a root at a cell edge slip, the next cell starts below the seabed (C ≤ 0) and reports
        the hit at its entry, so the error stays at rounding level.
        """
        o = np.asarray(origins, dtype=float)
        d = np.asarray(directions, dtype=float)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise ValueError(f"origins and directions must both be (k, 3), got {o.shape} and {d.shape}")
        if method not in ("auto", "vector", "scalar"):
            raise ValueError(f"method must be 'auto', 'vector' or 'scalar', got {method!r}")
        k = o.shape[0]
        rmax = np.broadcast_to(np.asarray(max_range, dtype=float), (k,))
        if method == "scalar" or (method == "auto" and k <= 8):
            return np.array(
                [self._ray_cast_one(*oi, *di, ri) for oi, di, ri in zip(o.tolist(), d.tolist(), rmax.tolist())],
                dtype=float,
            ).reshape(k)
        out = np.full(k, np.nan)
        if k == 0:
            return out
        d = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        nx1, ny1 = self.nx - 1, self.ny - 1
        fx = (o[:, 0] - self.x0) / self.dx  # position in cell units
        fy = (o[:, 1] - self.y0) / self.dy
        todo = (fx >= 0) & (fx <= nx1) & (fy >= 0) & (fy <= ny1)
        if not todo.any():
            return out
        # np.where/np.clip cost microseconds on 4-element arrays; this loop runs every control
        # step, so it uses plain ufuncs (with out=/where=) instead.
        fx[~todo] = 0.0
        fy[~todo] = 0.0
        oz = o[:, 2]
        ux, uy, uz = d[:, 0] / self.dx, d[:, 1] / self.dy, d[:, 2]  # cell units per metre
        ci = np.minimum(np.floor(fx), nx1 - 1).astype(np.intp)
        cj = np.minimum(np.floor(fy), ny1 - 1).astype(np.intp)
        pos_x, pos_y = ux > 0, uy > 0
        step_i = 2 * pos_x - 1
        step_j = 2 * pos_y - 1
        coef = self._coef
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_ux = 1.0 / np.abs(ux)  # inf for a ray with no north component
            inv_uy = 1.0 / np.abs(uy)
            # λ at which the ray crosses the next x (resp. y) cell boundary
            tmx = ((ci + pos_x) - fx) * step_i * inv_ux
            tmy = ((cj + pos_y) - fy) * step_j * inv_uy
            tmx[ux == 0] = np.inf
            tmy[uy == 0] = np.inf
            lam = np.zeros(k)
            while True:
                a, b, c, e = coef[ci, cj].T
                s0 = fx + lam * ux - ci  # local cell coordinates at entry
                t0 = fy + lam * uy - cj
                lam_out = np.minimum(np.minimum(tmx, tmy), rmax)
                length = lam_out - lam
                # h(s0 + μ ux, t0 + μ uy) − (z_entry + μ uz) = A μ² + B μ + C
                C = a + b * s0 + c * t0 + e * s0 * t0 - (oz + lam * uz)
                B = b * ux + c * uy + e * (s0 * uy + t0 * ux) - uz
                A = e * ux * uy
                disc = B * B - 4.0 * A * C
                q = -0.5 * (B + np.copysign(np.sqrt(np.abs(disc)), B))
                r1 = q / A
                r2 = C / q
                hi = length * (1.0 + 1e-12) + 1e-12
                lo = -1e-12 * (1.0 + length)
                r1[~((r1 >= lo) & (r1 <= hi))] = np.inf
                r2[~((r2 >= lo) & (r2 <= hi))] = np.inf
                mu = np.minimum(r1, r2)
                mu[disc < 0] = np.inf
                mu[C <= 0] = 0.0
                hit = todo & (mu < np.inf)
                if hit.any():
                    out[hit] = lam[hit] + np.minimum(np.maximum(mu[hit], 0.0), length[hit])
                along_x = tmx <= tmy
                todo &= ~hit
                todo &= lam_out < rmax
                gx = todo & along_x
                gy = todo ^ gx
                ci += step_i * gx
                cj += step_j * gy
                todo &= (ci >= 0) & (ci < nx1) & (cj >= 0) & (cj < ny1)
                if not todo.any():
                    return out
                lam = np.minimum(tmx, tmy)
                np.add(tmx, inv_ux, out=tmx, where=gx)
                np.add(tmy, inv_uy, out=tmy, where=gy)
                # finished rays keep a valid cell index for the next gather
                ci[~todo] = 0
                cj[~todo] = 0

    def _ray_cast_one(self, ox, oy, oz, vx, vy, vz, rmax) -> float:
        """One ray, plain floats: the same cell walk and per-cell quadratic as the vector path."""
        norm = math.sqrt(vx * vx + vy * vy + vz * vz)
        nx1, ny1 = self.nx - 1, self.ny - 1
        fx = (ox - self.x0) / self.dx
        fy = (oy - self.y0) / self.dy
        if not (0.0 <= fx <= nx1 and 0.0 <= fy <= ny1):
            return math.nan
        ux, uy, uz = vx / norm / self.dx, vy / norm / self.dy, vz / norm
        ci, cj = min(int(fx), nx1 - 1), min(int(fy), ny1 - 1)
        inf = math.inf
        if ux > 0:
            si, tdx, tmx = 1, 1.0 / ux, (ci + 1 - fx) / ux
        elif ux < 0:
            si, tdx, tmx = -1, -1.0 / ux, (fx - ci) / -ux
        else:
            si, tdx, tmx = 0, inf, inf
        if uy > 0:
            sj, tdy, tmy = 1, 1.0 / uy, (cj + 1 - fy) / uy
        elif uy < 0:
            sj, tdy, tmy = -1, -1.0 / uy, (fy - cj) / -uy
        else:
            sj, tdy, tmy = 0, inf, inf
        coef = self._coef
        lam = 0.0
        while True:
            a, b, c, e = coef[ci, cj].tolist()
            s0 = fx + lam * ux - ci
            t0 = fy + lam * uy - cj
            lam_out = min(tmx, tmy, rmax)
            length = lam_out - lam
            C = a + b * s0 + c * t0 + e * s0 * t0 - (oz + lam * uz)
            if C <= 0.0:
                return lam
            B = b * ux + c * uy + e * (s0 * uy + t0 * ux) - uz
            A = e * ux * uy
            disc = B * B - 4.0 * A * C
            if disc >= 0.0:
                q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
                hi = length * (1.0 + 1e-12) + 1e-12
                lo = -1e-12 * (1.0 + length)
                mu = inf
                if A != 0.0 and lo <= q / A <= hi:
                    mu = q / A
                if q != 0.0 and lo <= C / q <= hi:
                    mu = min(mu, C / q)
                if mu < inf:
                    return lam + min(max(mu, 0.0), length)
            if lam_out >= rmax:
                return math.nan
            if tmx <= tmy:
                ci += si
                lam = tmx
                tmx += tdx
            else:
                cj += sj
                lam = tmy
                tmy += tdy
            if not (0 <= ci < nx1 and 0 <= cj < ny1):
                return math.nan

    # ---------------------------------------------------------- constructors
    @classmethod
    def synthetic(
        cls,
        x_range,
        y_range,
        spacing: float,
        mean_depth: float,
        max_slope_deg: float = 15.0,
        seed=0,
        *,
        plane_fraction: float = 0.5,
        n_undulations: int = 6,
        wavelength_range=(15.0, 60.0),
        source: str = "<synthetic>",
    ) -> "Seabed":
        """Seeded synthetic bathymetry: a tilted plane plus sinusoidal undulations.

        Parameters
        ----------
        x_range, y_range : (float, float)
            North and east extent ``[min, max]``, m (the grid reaches at least ``max``).
        spacing : float
            Node spacing, m (same north and east).
        mean_depth : float
            Mean of the grid depths, m (positive down).
        max_slope_deg : float
            Steepest slope of the interpolated surface, degrees, in [0, 90). It is met exactly:
            the relief is scaled by ``tan(max_slope_deg) / tan(max_slope_deg())`` after sampling,
            and scaling the relief scales every slope of the bilinear surface by the same factor.
        seed : int or numpy.random.Generator
            Passed to ``numpy.random.default_rng``: same seed (or generator state), same grid.
        plane_fraction : float
            Share of the slope budget ``tan(max_slope_deg)`` given to the plane (downhill direction
            drawn uniformly); the rest goes to the undulations (before the final exact scaling).
        n_undulations : int
            Number of plane waves ``a_k cos(k·p + φ_k)`` with random directions, wavelengths drawn
            uniformly in ``wavelength_range`` (m) and phases; amplitudes so that each contributes a
            random share of the remaining slope budget.
        source : str
            Name used in error messages.

        Raises
        ------
        InputError
            Bad ranges or spacing, a slope outside [0, 90), or a seabed that would reach the sea
            surface (depth ≤ 0 somewhere).
        """
        dx, _ = _spacing_pair(spacing, source, "spacing")
        x = _axis(x_range, dx, source, "x_range")
        y = _axis(y_range, dx, source, "y_range")
        if not 0.0 <= max_slope_deg < 90.0:
            raise InputError(f"must be in [0, 90) degrees, got {max_slope_deg}", source, "max_slope_deg")
        if not 0.0 <= plane_fraction <= 1.0:
            raise InputError(f"must be in [0, 1], got {plane_fraction}", source, "plane_fraction")
        lo, hi = (float(v) for v in wavelength_range)
        if not 0 < lo <= hi:
            raise InputError(f"must be 0 < min ≤ max (m), got {wavelength_range!r}", source, "wavelength_range")
        if int(n_undulations) < 0:
            raise InputError(f"must not be negative, got {n_undulations}", source, "n_undulations")
        rng = np.random.default_rng(seed)
        G = math.tan(math.radians(max_slope_deg))
        X, Y = np.meshgrid(x - x.mean(), y - y.mean(), indexing="ij")
        downhill = rng.uniform(0.0, 2.0 * np.pi)
        relief = plane_fraction * G * (np.cos(downhill) * X + np.sin(downhill) * Y)
        n = int(n_undulations)
        if n:
            lam = rng.uniform(lo, hi, n)
            direction = rng.uniform(0.0, 2.0 * np.pi, n)
            phase = rng.uniform(0.0, 2.0 * np.pi, n)
            share = rng.uniform(0.5, 1.0, n)
            wavenumber = 2.0 * np.pi / lam
            # |∇(a cos(k·p + φ))| ≤ a|k|: give wave k the slope a_k|k_k| = share_k / Σshare · budget
            amplitude = (1.0 - plane_fraction) * G * share / share.sum() / wavenumber
            for a, kk, th, ph in zip(amplitude, wavenumber, direction, phase):
                relief += a * np.cos(kk * (np.cos(th) * X + np.sin(th) * Y) + ph)
        relief -= relief.mean()
        sb = cls(relief, origin=(x[0], y[0]), spacing=dx, source=source)
        steepest = math.tan(math.radians(sb.max_slope_deg()))
        if steepest > 0:
            relief *= G / steepest
        depths = mean_depth + relief
        if depths.min() <= 0:
            raise InputError(
                f"the synthetic seabed reaches the surface (shallowest {depths.min():.2f} m); "
                "increase mean_depth or reduce the slope or the area",
                source,
                "mean_depth",
            )
        return cls(depths, origin=(x[0], y[0]), spacing=dx, source=source)

    @classmethod
    def tilted_plane(
        cls, x_range, y_range, spacing, depth: float, gradient=(0.0, 0.0), point=(0.0, 0.0), source: str = "<plane>"
    ) -> "Seabed":
        """An exact plane ``z = depth + gx·(x − px) + gy·(y − py)`` sampled on a grid.

        The bilinear interpolant of a plane is the plane itself, so depths, gradients and ray
        casts are exact (analytic reference for tests).

        Parameters
        ----------
        x_range, y_range : (float, float)
            Extent, m.
        spacing : float or (float, float)
            Node spacing, m.
        depth : float
            Depth at ``point``, m.
        gradient : (float, float)
            ``(∂z/∂x, ∂z/∂y)``, dimensionless.
        point : (float, float)
            ``(px, py)``, m.
        """
        dx, dy = _spacing_pair(spacing, source, "spacing")
        x = _axis(x_range, dx, source, "x_range")
        y = _axis(y_range, dy, source, "y_range")
        gx, gy = (float(v) for v in gradient)
        px, py = (float(v) for v in point)
        z = depth + gx * (x[:, None] - px) + gy * (y[None, :] - py)
        return cls(z, origin=(x[0], y[0]), spacing=(dx, dy), source=source)

    @classmethod
    def from_file(cls, path, spacing, origin=(0.0, 0.0)) -> "Seabed":
        """Load a depth grid from ``.npy`` or ``.csv``.

        Parameters
        ----------
        path : path-like
            ``.npy``: a 2-D float array. ``.csv`` (or ``.txt``): rows of comma-separated depths,
            no header; lines starting with ``#`` are comments. Row i, column j is the depth at
            ``(x0 + i·dx, y0 + j·dy)`` (rows run north, columns east), m positive down.
        spacing : float or (float, float)
            ``dx``, ``dy``, m.
        origin : (float, float)
            ``(x0, y0)`` of the first row and column, m.

        Raises
        ------
        InputError
            Naming the file (and row/column): missing file, unknown suffix, unreadable file,
            a ragged or non-numeric row, NaN or empty cells, not 2-D or smaller than 2×2.
        """
        path = Path(path)
        if not path.is_file():
            raise InputError("seabed file not found", path)
        suffix = path.suffix.lower()
        if suffix == ".npy":
            try:
                z = np.load(path, allow_pickle=False)
            except (ValueError, OSError) as exc:
                raise InputError(f"not a readable .npy array ({exc})", path) from None
            if not np.issubdtype(z.dtype, np.number) or np.issubdtype(z.dtype, np.complexfloating):
                raise InputError(f"must hold real numbers, got dtype {z.dtype}", path)
        elif suffix in (".csv", ".txt"):
            z = _read_csv_grid(path)
        else:
            raise InputError(f"unknown seabed file type {suffix!r} (use .csv or .npy)", path)
        return cls(z, origin=origin, spacing=spacing, source=str(path))


def _read_csv_grid(path: Path) -> np.ndarray:
    try:
        with path.open(newline="") as fh:
            lines = list(csv.reader(row for row in fh if not row.lstrip().startswith("#")))
    except UnicodeDecodeError:
        raise InputError("not a text CSV file", path) from None
    except csv.Error as exc:
        raise InputError(f"not a CSV file ({exc})", path) from None
    rows = [r for r in lines if any(cell.strip() for cell in r)]
    if not rows:
        raise InputError("empty seabed grid", path)
    ncol = len(rows[0])
    z = np.empty((len(rows), ncol))
    for i, row in enumerate(rows):
        if len(row) != ncol:
            raise InputError(f"has {len(row)} values, the first row has {ncol}", path, f"row {i + 1}")
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise InputError(f"column {j + 1} holds {cell.strip()!r}, not a number", path, f"row {i + 1}") from None
            if not math.isfinite(v):
                raise InputError(f"column {j + 1} holds {cell.strip()!r}, not a finite depth", path, f"row {i + 1}")
            z[i, j] = v
    return z


# ------------------------------------------------------------------------------------ config
def _spacing_value(v, source, key) -> tuple:
    """A spacing: one number (dx = dy) or [dx, dy], m, positive."""
    if isinstance(v, (list, tuple)):
        return tuple(float(x) for x in vector(2, gt=0.0).check(v, source, key))
    x = float(number(gt=0.0).check(v, source, key))
    return (x, x)


def _grid_fields() -> dict:
    return {
        "x_range": vector(2, None, "north [min, max] (default: the survey's box + margin)", unit="m", convert=tuple),
        "y_range": vector(2, None, "east [min, max] (default: the survey's box + margin)", unit="m", convert=tuple),
        "margin": number(20.0, "margin around the survey's bounding box", unit="m", ge=0.0),
        "spacing": number(1.0, f"node spacing (the grid may have at most {MAX_CELLS:.0e} nodes)", unit="m", gt=0.0,
                          convert=lambda v: (float(v), float(v)), unparse=lambda p: p[0]),
    }


SEABED_SCHEMAS = {
    "synthetic": Schema("seabed", {
        "type": choice(SEABED_TYPES, "synthetic", "synthetic, file or plane (each has its own keys)"),
        **_grid_fields(),
        "mean_depth": number(30.0, "mean depth", unit="m", gt=0.0),
        "max_slope_deg": number(15.0, "largest slope", unit="deg", ge=0.0, lt=90.0),
        "seed": integer(None, "seed of the relief (default: from the scenario's seabed stream)", ge=0),
        "plane_fraction": number(0.5, "share of the relief that is a tilted plane", ge=0.0, le=1.0),
        "n_undulations": integer(6, "number of undulations", ge=0),
        "wavelength_min": number(15.0, "shortest undulation", unit="m", gt=0.0),
        "wavelength_max": number(60.0, "longest undulation", unit="m", gt=0.0),
    }, doc="seabed, type = \"synthetic\" (the default)"),
    "file": Schema("seabed", {
        "type": choice(SEABED_TYPES, "synthetic", "file"),
        "path": path(REQUIRED, "a .csv or .npy grid of depths (rows north, columns east)", must_exist=False),
        "spacing": Field("any", REQUIRED, "node spacing: one number or [dx, dy]", unit="m", parser=_spacing_value,
                         text="number or 2 numbers > 0"),
        "origin": vector(2, [0.0, 0.0], "position of node [0, 0]", unit="m", convert=tuple),
    }, doc="seabed, type = \"file\""),
    "plane": Schema("seabed", {
        "type": choice(SEABED_TYPES, "synthetic", "plane"),
        **_grid_fields(),
        "depth": number(REQUIRED, "depth at point", unit="m"),
        "point": vector(2, [0.0, 0.0], "where depth holds", unit="m", convert=tuple),
        "slope_deg": number(0.0, "slope", unit="deg", ge=0.0, lt=90.0),
        "downhill_heading_deg": number(0.0, "direction of increasing depth, clockwise from north", unit="deg"),
    }, doc="seabed, type = \"plane\""),
}
"""The ``[seabed]`` table, one declaration per ``type``."""


def survey_extent(survey, margin: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """North and east ``[min, max]`` of a survey rectangle's bounding box grown by ``margin`` (m).

    ``survey`` is anything with ``corner`` (north, east; m), ``size`` (length, width; m) and
    ``heading`` (rad), e.g. :class:`rovctl.mission.survey.SurveyConfig`.
    """
    (cx, cy), (length, width), h = survey.corner, survey.size, survey.heading
    ca, sa = math.cos(h), math.sin(h)
    xs = [cx + a * ca - b * sa for a in (0.0, length) for b in (0.0, width)]
    ys = [cy + a * sa + b * ca for a in (0.0, length) for b in (0.0, width)]
    return (min(xs) - margin, max(xs) + margin), (min(ys) - margin, max(ys) + margin)


@dataclass(frozen=True)
class SeabedConfig:
    """The ``[seabed]`` table of a scenario, validated, every default filled in.

    Keys (SI units; ``_deg`` in degrees):

    ``type = "synthetic"`` (the default, also for an empty or absent table)
        ``x_range``, ``y_range`` ([min, max], m; default: the survey rectangle's bounding box
        grown by ``margin``, m, 20), ``mean_depth`` (m, 30), ``spacing`` (m, 1.0),
        ``max_slope_deg`` (15), ``seed`` (int; default: drawn from the scenario's seabed stream),
        ``plane_fraction`` (0.5), ``n_undulations`` (6), ``wavelength_min``/``wavelength_max``
        (m, 15/60).
    ``type = "file"``
        ``path`` (.csv or .npy, relative to the scenario's folder; required), ``spacing`` (m or
        [dx, dy]; required), ``origin`` ([x0, y0], m, [0, 0]).
    ``type = "plane"``
        ``depth`` (m at ``point``; required), ``point`` ([x, y], m, [0, 0]), ``slope_deg`` (0),
        ``downhill_heading_deg`` (direction of increasing depth, clockwise from north; 0),
        ``x_range``, ``y_range``, ``margin``, ``spacing`` as for synthetic.
    """

    type: str = "synthetic"
    x_range: tuple | None = None
    y_range: tuple | None = None
    margin: float = 20.0
    spacing: tuple = (1.0, 1.0)
    mean_depth: float = 30.0
    max_slope_deg: float = 15.0
    seed: int | None = None
    plane_fraction: float = 0.5
    n_undulations: int = 6
    wavelength_min: float = 15.0
    wavelength_max: float = 60.0
    path: str | None = None
    origin: tuple = (0.0, 0.0)
    depth: float | None = None
    point: tuple = (0.0, 0.0)
    slope_deg: float = 0.0
    downhill_heading_deg: float = 0.0
    source: str = "<dict>"

    @classmethod
    def from_dict(cls, d: Mapping, source="<dict>", base_dir=None, survey=None) -> "SeabedConfig":
        """Validate a ``[seabed]`` table.

        Parameters
        ----------
        d : mapping
            The table (may be empty: a default synthetic seabed).
        source : str or path
            The scenario file, for error messages.
        base_dir : path, optional
            Folder that a relative ``path`` is read from (default: the folder of ``source`` when
            that is a file, else the working directory).
        survey : SurveyConfig, optional
            When given, missing ``x_range``/``y_range`` are filled in from it now (so the
            resolved scenario shows them); otherwise :func:`make_seabed` fills them in.

        Raises
        ------
        InputError
            Naming ``source`` and ``seabed.<key>``: unknown type, an unknown key or one that does
            not belong to the type, a missing required key, a wrong value.
        """
        src = str(source)
        if not isinstance(d, Mapping):
            raise InputError("must be a table", src, "seabed")
        kind = SEABED_SCHEMAS["synthetic"].fields["type"].check(d.get("type", "synthetic"), src, "seabed.type")
        if base_dir is None:
            base_dir = Path(src).parent if Path(src).is_file() else Path.cwd()
        out = {**SEABED_SCHEMAS[kind].parse(d, src, base_dir=base_dir), "source": src}
        for key in ("x_range", "y_range"):
            r = out.get(key)
            if r is not None and not r[1] > r[0]:
                raise InputError(f"must be [min, max] with max > min, got {list(r)!r}", src, f"seabed.{key}")
        if kind == "synthetic" and out["wavelength_max"] < out["wavelength_min"]:
            raise InputError("must not be below wavelength_min", src, "seabed.wavelength_max")
        cfg = cls(**out)
        cfg = cfg if survey is None else cfg.resolved(survey)
        cfg.check_size()
        return cfg

    def check_size(self) -> None:
        """Raise :class:`InputError` (key ``seabed.spacing``) when the grid would exceed :data:`MAX_CELLS`."""
        if self.type == "file" or self.x_range is None or self.y_range is None:
            return
        n = ((self.x_range[1] - self.x_range[0]) / self.spacing[0] + 2) * (
            (self.y_range[1] - self.y_range[0]) / self.spacing[1] + 2)
        if n > MAX_CELLS:
            raise InputError(f"the seabed grid would have {n:.3g} cells, more than the limit {MAX_CELLS:.0e}; "
                             "use a larger spacing", self.source, "seabed.spacing")

    def resolved(self, survey) -> "SeabedConfig":
        """A copy with missing ``x_range``/``y_range`` taken from the survey rectangle + margin."""
        if self.type == "file" or (self.x_range is not None and self.y_range is not None):
            return self
        xr, yr = survey_extent(survey, self.margin)
        return dataclasses.replace(self, x_range=self.x_range or xr, y_range=self.y_range or yr)

    def to_dict(self) -> dict:
        """The table with every default filled in (for the resolved scenario file)."""
        return SEABED_SCHEMAS[self.type].dump(self)

    def build(self, seed=None, survey=None) -> Seabed:
        """Make the :class:`Seabed`.

        Parameters
        ----------
        seed : int or numpy.random.Generator, optional
            Randomness for a synthetic seabed whose table sets no ``seed`` (the scenario's seabed
            stream); default 0.
        survey : SurveyConfig, optional
            Supplies ``x_range``/``y_range`` when the table has none.

        Raises
        ------
        InputError
            No extent: neither ``x_range``/``y_range`` nor a survey.
        """
        cfg = self if survey is None else self.resolved(survey)
        if cfg.type == "file":
            return Seabed.from_file(cfg.path, cfg.spacing, cfg.origin)
        if cfg.x_range is None or cfg.y_range is None:
            raise InputError("needs x_range and y_range (or a [survey] to take them from)", self.source, "seabed.x_range")
        if cfg.type == "synthetic":
            s = cfg.seed if cfg.seed is not None else (0 if seed is None else seed)
            return Seabed.synthetic(
                cfg.x_range,
                cfg.y_range,
                cfg.spacing[0],
                cfg.mean_depth,
                cfg.max_slope_deg,
                seed=s,
                plane_fraction=cfg.plane_fraction,
                n_undulations=cfg.n_undulations,
                wavelength_range=(cfg.wavelength_min, cfg.wavelength_max),
                source=f"{self.source}: seabed",
            )
        g = math.tan(math.radians(cfg.slope_deg))
        az = math.radians(cfg.downhill_heading_deg)
        return Seabed.tilted_plane(
            cfg.x_range,
            cfg.y_range,
            cfg.spacing,
            cfg.depth,
            gradient=(g * math.cos(az), g * math.sin(az)),
            point=cfg.point,
            source=f"{self.source}: seabed",
        )


def make_seabed(config: SeabedConfig | None, survey=None, rng=None, path=None) -> Seabed:
    """The scenario's seabed: ``config.build(seed=rng, survey=survey)``.

    Parameters
    ----------
    config : SeabedConfig or None
        The ``[seabed]`` table (None: the default synthetic seabed).
    survey : SurveyConfig, optional
        The survey whose rectangle (+ margin) sets a missing extent.
    rng : numpy.random.Generator or int, optional
        The scenario's seabed stream, used when the table sets no ``seed``: the same scenario
        seed gives the same seabed.
    path : array_like, shape (n, 2), optional
        North/east points of the planned path (start, transits, lead-ins, turns). A generated
        seabed whose table sets no ``x_range``/``y_range`` covers them too, with the same margin,
        seabed whose table sets no ``x_range``/``y_range`` covers them too, :data:`PATH_MARGIN`
        beyond, so the truth (the altitude over the true seabed) is known wherever the vehicle is
        planned to go; the rectangle alone misses an underactuated survey's lead-ins and U-turns.
        A path within the rectangle's own margin leaves the extent (and so the seabed) unchanged.
    """
    cfg = SeabedConfig() if config is None else config
    derived = None if survey is None else tuple(tuple(r) for r in survey_extent(survey, cfg.margin))
    # the loader fills a missing extent from the survey: an extent equal to that was not set by hand
    unset = cfg.x_range is None and cfg.y_range is None or (
        derived is not None and (tuple(cfg.x_range or ()), tuple(cfg.y_range or ())) == derived)
    if path is not None and survey is not None and cfg.type != "file" and unset:
        (x0, x1), (y0, y1) = derived
        p = np.asarray(path, dtype=float).reshape(-1, 2)
        m = PATH_MARGIN
        cfg = dataclasses.replace(cfg, x_range=(min(x0, p[:, 0].min() - m), max(x1, p[:, 0].max() + m)),
                                  y_range=(min(y0, p[:, 1].min() - m), max(y1, p[:, 1].max() + m)))
    return cfg.build(seed=rng, survey=survey)


#: m, how far a generated seabed reaches beyond the planned path: the path is a reference, and the
#: vehicle strays from it — by up to 0.4 m on the lines and ≈ 2 m in the underactuated U-turns
#: (README, lateral failure) — so 10 m is a margin of five times the largest excursion measured
PATH_MARGIN = 10.0


# ------------------------------------------------------------------------------ step Functions
@dataclass(frozen=True)
class SeabedGrid:
    """The structure of a seabed grid: node counts, origin (m) and spacing (m), without the depths.

    A seabed step Function bakes the grid in and takes the depths as its ``values`` input
    (:meth:`Seabed.values_input`), so one compiled library serves every seabed drawn on that grid.
    """

    nx: int
    ny: int
    x0: float
    y0: float
    dx: float
    dy: float

    @property
    def n_values(self) -> int:
        """Length of the ``values`` input: four bilinear coefficients per cell."""
        return 4 * max(self.nx - 1, 2) * max(self.ny - 1, 2)


RAY_ITERATIONS = 3
"""Patch-Newton iterations of the symbolic ray cast (:func:`ray_cast_function`).

Each iteration solves the ray against the bilinear patch of the cell it is in, so once in the
hit's cell the root is exact to rounding. From the vertical start two iterations reach it on the
shipped seabeds (15° slopes, 1 m cells, beams ≈ 17° off vertical, roll and pitch up to 20°); three
leave a margin, and tests/test_bottom_following_function.py asserts < 1e-9 m against the exact
cell walk :meth:`Seabed.ray_cast`.
"""

_RESIDUAL_TOLERANCE = 1e-6
"""m: a ray whose vertical gap to the seabed after the iterations exceeds this has not converged and
reports no return (never on the shipped seabeds, where the gap is at rounding level)."""


def cell_lookup(grid: SeabedGrid) -> ca.Function:
    """A parametric linear interpolant over the *cell indices* with the cells' four bilinear
    coefficients as values.

    At integer points its weights are 0 and 1, so it returns cell (i, j)'s coefficients
    ``(a, b, c, e)`` exactly from the ``values`` input: the symbolic counterpart of indexing
    ``Seabed._coef[i, j]``, one lookup per cell visited.
    """
    axes = [np.arange(max(grid.nx - 1, 2), dtype=float).tolist(), np.arange(max(grid.ny - 1, 2), dtype=float).tolist()]
    return ca.interpolant("seabed_cells", "linear", axes, 4, {"lookup_mode": ["exact", "exact"]})


def _patch(grid: SeabedGrid, lookup: ca.Function, values, fx, fy):
    """Local coordinates ``(s, t)`` and bilinear coefficients ``(a, b, c, e)`` of the cell holding
    ``(fx, fy)`` (cell units from the origin; clamped to the grid's cells, as :meth:`Seabed.depth`):
    ``h = a + b s + c t + e s t``."""
    i = ca.fmin(ca.fmax(ca.floor(fx), 0.0), grid.nx - 2)
    j = ca.fmin(ca.fmax(ca.floor(fy), 0.0), grid.ny - 2)
    if isinstance(values, ca.MX):
        # the cell's four coefficients read by index from ``values`` (its layout: Seabed.values_input), the
        # interpolant's own result at the integer point (weights 0 and 1) without its search and weighting
        first = 4.0 * (i + max(grid.nx - 1, 2) * j)
        coef = values[first + ca.DM([0.0, 1.0, 2.0, 3.0])]
    else:
        coef = lookup(ca.vertcat(i, j), values)
    return fx - i, fy - j, coef[0], coef[1], coef[2], coef[3]


def _on_grid(grid: SeabedGrid, fx, fy):
    return ca.logic_and(ca.logic_and(fx >= 0, fx <= grid.nx - 1), ca.logic_and(fy >= 0, fy <= grid.ny - 1))


def seabed_depth_expr(grid: SeabedGrid, lookup: ca.Function, values, x, y):
    """Bilinear depth, gradient (2,) and on-grid flag at ``(x, y)`` (see :func:`seabed_depth_function`)."""
    fx = (x - grid.x0) / grid.dx
    fy = (y - grid.y0) / grid.dy
    s, t, a, b, c, e = _patch(grid, lookup, values, fx, fy)
    depth = a + b * s + c * t + e * s * t
    gradient = ca.vertcat((b + e * t) / grid.dx, (c + e * s) / grid.dy)
    return depth, gradient, _on_grid(grid, fx, fy)


def seabed_depth_function(grid: SeabedGrid, sym=None) -> ca.Function:
    """The seabed under a point as a step Function.

    ``seabed_depth(xy[2] m, values[n_values]) -> (depth m, gradient[2], on_grid)``: the bilinear
    depth (NED z) and gradient ``(∂z/∂x, ∂z/∂y)`` as :meth:`Seabed.depth` and
    :meth:`Seabed.gradient` compute them; ``on_grid`` = 1.0 when the point lies on the grid (off it
    depth and gradient are the border cell's extrapolation: finite, to be masked with the flag).
    ``values`` is :meth:`Seabed.values_input`. ``sym`` is ``ca.MX`` (default) or ``ca.SX``.
    """
    sym = ca.MX if sym is None else sym
    xy = sym.sym("xy", 2)
    values = sym.sym("values", grid.n_values)
    depth, gradient, on = seabed_depth_expr(grid, cell_lookup(grid), values, xy[0], xy[1])
    return ca.Function("seabed_depth", [xy, values], [depth, gradient, on], ["xy", "values"],
                       ["depth", "gradient", "on_grid"])


def ray_cast_expr(grid: SeabedGrid, lookup: ca.Function, values, origin, direction, max_range,
                  n_iter: int = RAY_ITERATIONS):
    """Range along one ray to the bilinear seabed and a hit flag (see :func:`ray_cast_function`)."""
    norm = ca.sqrt(direction[0] * direction[0] + direction[1] * direction[1] + direction[2] * direction[2])
    ux, uy, uz = direction[0] / norm / grid.dx, direction[1] / norm / grid.dy, direction[2] / norm  # cell units per m
    fx0 = (origin[0] - grid.x0) / grid.dx
    fy0 = (origin[1] - grid.y0) / grid.dy
    oz = origin[2]
    s, t, a, b, c, e = _patch(grid, lookup, values, fx0, fy0)
    gap0 = a + b * s + c * t + e * s * t - oz  # seabed below the origin, m (≤ 0: buried)
    lam = ca.fmax(gap0, 0.0) / ca.fmax(uz, 1e-9)  # vertical start: a flat seabed at the depth under the origin
    for _ in range(n_iter):
        # patch Newton: along the ray, the cell's patch minus the ray's depth is A μ² + B μ + C
        # (the per-cell quadratic of Seabed.ray_cast); its root nearest μ = 0 is the stable C/q
        s, t, a, b, c, e = _patch(grid, lookup, values, fx0 + lam * ux, fy0 + lam * uy)
        C = a + b * s + c * t + e * s * t - (oz + lam * uz)
        B = b * ux + c * uy + e * (s * uy + t * ux) - uz
        A = e * ux * uy
        disc = B * B - 4.0 * A * C
        q = -0.5 * (B + ca.sign(B) * ca.sqrt(ca.fmax(disc, 0.0)))
        newton = -C / ca.if_else(B == 0, -1e-12, B)  # (a complex pair: the linear step)
        mu = ca.if_else(ca.logic_and(disc >= 0, q != 0), C / ca.if_else(q == 0, 1.0, q), newton)
        lam = ca.fmax(lam + mu, 0.0)
    fx, fy = fx0 + lam * ux, fy0 + lam * uy
    s, t, a, b, c, e = _patch(grid, lookup, values, fx, fy)
    gap = a + b * s + c * t + e * s * t - (oz + lam * uz)
    buried = gap0 <= 0
    landed = ca.logic_and(ca.logic_and(uz > 1e-9, _on_grid(grid, fx, fy)),
                          ca.logic_and(lam <= max_range, ca.fabs(gap) <= _RESIDUAL_TOLERANCE))
    hit = ca.logic_and(_on_grid(grid, fx0, fy0), ca.logic_or(buried, landed))
    return ca.if_else(hit, ca.if_else(buried, 0.0, lam), 0.0), hit


def ray_cast_function(grid: SeabedGrid, n_rays: int, n_iter: int = RAY_ITERATIONS, sym=None) -> ca.Function:
    """The ray cast against a seabed grid as a step Function.

    ``seabed_ray_cast(origins[3×k] m NED, directions[3×k] NED, max_range[k] m, values[n_values])
    -> (range[k] m, hit[k])``: the range along each (normalised) direction to the bilinear seabed
    and ``hit`` = 1.0 where there is one. ``hit`` = 0 (range 0) when the ray starts off the grid,
    lands off it, lands beyond ``max_range``, points at or above the horizon, or (never on the
    shipped seabeds) has not converged; a ray starting on or below the seabed has range 0, hit 1.
    ``values`` is :meth:`Seabed.values_input`; the grid is baked in. ``sym``: ``ca.MX`` (default:
    the ``values`` vector is passed to the lookups by reference, where SX would copy it into every
    lookup) or ``ca.SX``.

    Notes
    -----
    The hit is the root of g(λ) = h(o_xy + λ d_xy) − (o_z + λ d_z). The cast starts from the
    vertical estimate λ₀ = (h(o_xy) − o_z)/d_z and takes ``n_iter`` *patch-Newton* steps: each
    solves exactly the quadratic of the current cell's bilinear patch along the ray (the per-cell
    equation of the exact walk :meth:`Seabed.ray_cast`), so a step taken in the hit's cell lands
    on the root and the range is exact to rounding once that cell is reached. It is the *first*
    intersection when g is monotone along the ray, |∇h · d_xy| < d_z: the beam's angle from
    vertical plus the seabed slope below 90° (≈ 17° beams, 20° attitude and 15° slopes here).
    """
    sym = ca.MX if sym is None else sym
    k = int(n_rays)
    origins = sym.sym("origins", 3, k)
    directions = sym.sym("directions", 3, k)
    max_range = sym.sym("max_range", k)
    values = sym.sym("values", grid.n_values)
    lookup = cell_lookup(grid)
    out = [ray_cast_expr(grid, lookup, values, origins[:, i], directions[:, i], max_range[i], n_iter) for i in range(k)]
    return ca.Function("seabed_ray_cast", [origins, directions, max_range, values],
                       [ca.vertcat(*[r for r, _ in out]), ca.vertcat(*[h for _, h in out])],
                       ["origins", "directions", "max_range", "values"], ["range", "hit"])
