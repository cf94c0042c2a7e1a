"""The truth plant's environment: ocean current and thruster dynamics.

Current
-------
A horizontal current in NED with speed V_c and direction β_c (the direction the water flows
*towards*, clockwise from north), v_c = V_c [cos β_c, sin β_c, 0] (Fossen 2011 §8.3, the 2-D
current, zero vertical angle). Speed and direction are each a constant mean plus a first-order Gauss–Markov
process (Fossen 2011 §8.3: ẋ + x/T = w, w white),

    V_c = V̄ + x_V,    β_c = β̄ + x_β,

with time constant T and stationary standard deviation σ, so E[x²] = σ² and
E[x(t) x(t+τ)] = σ² e^{−|τ|/T}. :class:`Current` steps it with the exact discretisation

    x_{k+1} = φ x_k + σ √(1 − φ²) n_k,    φ = e^{−Δt/T},    n_k ~ N(0, 1),

which has the continuous process's statistics for any Δt (no Euler error). Fossen bounds the speed
by saturating the integrator; here a step that leaves [min, max] is reflected back into it (the
discrete analogue of reversing ẋ at a limit, it keeps the process Markov). The process starts at
its mean.

Thruster dynamics (a first-order lag and rate limit per thruster) live in
:class:`rovctl.thrusters.ThrusterDynamics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .config import Schema, number
from .errors import InputError

__all__ = ["CURRENT", "CurrentConfig", "Current", "gauss_markov_step"]

CURRENT = Schema("current", {
    "speed": number(0.0, "mean speed V̄", unit="m/s", ge=0.0),
    "direction_deg": number(0.0, "mean direction β̄ the water flows towards, clockwise from north", unit="deg"),
    "speed_std": number(0.0, "σ_V of the Gauss–Markov speed (0: constant)", unit="m/s", ge=0.0),
    "speed_time_constant": number(300.0, "T_V of the speed process", unit="s", gt=0.0),
    "speed_min": number(0.0, "lower bound of the speed", unit="m/s", ge=0.0),
    "speed_max": number(math.inf, "upper bound of the speed", unit="m/s", ge=0.0, allow_inf=True),
    "direction_std_deg": number(0.0, "σ_β of the direction process", unit="deg", ge=0.0),
    "direction_time_constant": number(300.0, "T_β of the direction process", unit="s", gt=0.0),
    "direction_min_deg": number(-math.inf, "lower bound of the direction", unit="deg", allow_inf=True),
    "direction_max_deg": number(math.inf, "upper bound of the direction", unit="deg", allow_inf=True),
}, doc="ocean current (constant + Gauss–Markov)")


@dataclass(frozen=True)
class CurrentConfig:
    """A current: mean speed and direction plus Gauss–Markov variations.

    The angles are kept in degrees as the file gives them (``*_deg``), so the resolved scenario
    writes back exactly what was read; the radian properties are what the process uses.

    Attributes
    ----------
    speed : float
        Mean speed V̄, m/s (≥ 0). Default 0.
    direction_deg : float
        Mean direction β̄ the current flows towards, degrees clockwise from north; ``direction``
        is the same in rad. Default 0.
    speed_std, speed_time_constant : float
        σ_V (m/s, default 0: constant speed) and T_V (s, default 300) of the speed process.
    speed_min, speed_max : float
        Bounds of the speed, m/s (defaults 0 and inf).
    direction_std_deg, direction_time_constant : float
        σ_β (degrees, default 0; ``direction_std`` in rad) and T_β (s, default 300).
    direction_min_deg, direction_max_deg : float
        Bounds of the direction, degrees (defaults −inf and inf; ``direction_min``/``direction_max``
        in rad).
    """

    speed: float = 0.0
    direction_deg: float = 0.0
    speed_std: float = 0.0
    speed_time_constant: float = 300.0
    speed_min: float = 0.0
    speed_max: float = math.inf
    direction_std_deg: float = 0.0
    direction_time_constant: float = 300.0
    direction_min_deg: float = -math.inf
    direction_max_deg: float = math.inf

    @property
    def direction(self) -> float:
        """Mean direction β̄, rad."""
        return math.radians(self.direction_deg)

    @property
    def direction_std(self) -> float:
        """σ_β, rad."""
        return math.radians(self.direction_std_deg)

    @property
    def direction_min(self) -> float:
        """Lower bound of the direction, rad."""
        return math.radians(self.direction_min_deg)

    @property
    def direction_max(self) -> float:
        """Upper bound of the direction, rad."""
        return math.radians(self.direction_max_deg)

    @classmethod
    def from_dict(cls, d: Mapping, source="<dict>", where: str = "environment.current") -> "CurrentConfig":
        """Validate a ``[current]`` table.

        Raises
        ------
        InputError
            Unknown key, non-number, negative speed or standard deviation, non-positive time
            constant, min > max, or a mean outside its bounds.
        """
        cfg = cls(**CURRENT.parse(d, source, where))
        if cfg.speed_min > cfg.speed_max:
            raise InputError(f"speed_min {cfg.speed_min} > speed_max {cfg.speed_max}", source, where)
        if not cfg.speed_min <= cfg.speed <= cfg.speed_max:
            raise InputError(f"speed {cfg.speed} outside [speed_min, speed_max]", source, f"{where}.speed")
        if cfg.direction_min > cfg.direction_max:
            raise InputError("direction_min_deg > direction_max_deg", source, where)
        if not cfg.direction_min <= cfg.direction <= cfg.direction_max:
            raise InputError("direction_deg outside [direction_min_deg, direction_max_deg]", source, f"{where}.direction_deg")
        return cfg

    def to_dict(self) -> dict:
        """The ``[current]`` table with every default filled in."""
        return CURRENT.dump(self)

    @property
    def mean_velocity(self) -> np.ndarray:
        """v̄_c = V̄ [cos β̄, sin β̄, 0], NED, m/s."""
        return self.speed * np.array([math.cos(self.direction), math.sin(self.direction), 0.0])


def _reflect(x: float, lo: float, hi: float) -> float:
    """Fold x back into [lo, hi] by mirror reflection at the bounds."""
    if lo <= x <= hi:
        return x
    if math.isinf(lo) or math.isinf(hi):
        return 2 * lo - x if x < lo else 2 * hi - x
    width = hi - lo
    if width == 0:
        return lo
    y = (x - lo) % (2 * width)
    return lo + (y if y <= width else 2 * width - y)


def gauss_markov_step(x, dt: float, time_constant: float, std: float, noise):
    """One exact step of a first-order Gauss–Markov process (Fossen 2011 §8.3).

    Parameters
    ----------
    x : float or ndarray
        Deviation at t.
    dt, time_constant : float
        Step and time constant T, s.
    std : float
        Stationary standard deviation σ.
    noise : float or ndarray
        Standard normal draw(s), same shape as x.

    Returns
    -------
    float or ndarray
        x(t + dt) = φ x + σ √(1 − φ²) n, φ = e^{−dt/T}.
    """
    phi = math.exp(-dt / time_constant)
    return phi * x + std * math.sqrt(max(0.0, 1.0 - phi * phi)) * noise


class Current:
    """A seeded current that steps a Gauss–Markov process in speed and direction.

    Parameters
    ----------
    config : CurrentConfig or mapping
        A mapping is validated with :meth:`CurrentConfig.from_dict`.
    rng : numpy.random.Generator or int or None
        Random source (an int is a seed for ``np.random.default_rng``). Every step draws two
        standard normals (speed, direction), so a seed gives one sequence whatever σ is.

    Attributes
    ----------
    t : float
        Time since the start, s.
    speed, direction : float
        Present speed (m/s) and direction (rad).
    """

    def __init__(self, config, rng=None):
        if not isinstance(config, CurrentConfig):
            config = CurrentConfig.from_dict(config)
        self.config = config
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.t = 0.0
        self.speed = config.speed
        self.direction = config.direction

    @property
    def velocity(self) -> np.ndarray:
        """Present v_c, NED, m/s, shape (3,)."""
        return self.speed * np.array([math.cos(self.direction), math.sin(self.direction), 0.0])

    def step(self, dt: float) -> np.ndarray:
        """Advance the processes by ``dt`` s and return v_c (3,), NED, m/s."""
        if dt < 0:
            raise ValueError("dt must not be negative")
        c = self.config
        n = self.rng.standard_normal(2)
        x_v = gauss_markov_step(self.speed - c.speed, dt, c.speed_time_constant, c.speed_std, n[0])
        x_b = gauss_markov_step(self.direction - c.direction, dt, c.direction_time_constant, c.direction_std, n[1])
        self.speed = _reflect(c.speed + x_v, c.speed_min, c.speed_max)
        self.direction = _reflect(c.direction + x_b, c.direction_min, c.direction_max)
        self.t += dt
        return self.velocity
