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

The step is one named Function, :func:`current_step_function` (state (V_c, β_c), input the step's
two standard normal draws, output the next state and v_c). :class:`Current` draws its noise from its
seeded generator in chunks of :attr:`Current.CHUNK` samples — the same numbers, in the same order,
as one draw of two per step — and calls the Function.

Thruster dynamics (a first-order lag and rate limit per thruster) live in
:class:`rovctl.vessel.thrusters.ThrusterDynamics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from ..config import Schema, number
from ..errors import InputError

__all__ = ["CURRENT", "CURRENT_STATE", "CurrentConfig", "Current", "current_step_function", "gauss_markov_step"]

#: state of :func:`current_step_function`: speed V_c (m/s) and direction β_c (rad)
CURRENT_STATE = ("speed", "direction")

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


def _reflect(x, lo: float, hi: float):
    """Fold x (a CasADi expression) back into [lo, hi] by mirror reflection at the constant bounds."""
    if math.isinf(lo) and math.isinf(hi):
        return x
    if math.isinf(lo) or math.isinf(hi):  # one bound: a single mirror
        return ca.if_else(x < lo, 2 * lo - x, x) if math.isfinite(lo) else ca.if_else(x > hi, 2 * hi - x, x)
    width = hi - lo
    if width == 0:
        return ca.if_else(ca.logic_and(lo <= x, x <= hi), x, lo)
    # Python's (x − lo) % 2w: C's fmod takes the dividend's sign, so a negative remainder moves up by 2w
    y = ca.fmod(x - lo, 2 * width)
    y = ca.if_else(y < 0, y + 2 * width, y)
    folded = lo + ca.if_else(y <= width, y, 2 * width - y)
    return ca.if_else(ca.logic_and(lo <= x, x <= hi), x, folded)


def gauss_markov_step(x, dt: float, time_constant: float, std: float, noise):
    """One exact step of a first-order Gauss–Markov process (Fossen 2011 §8.3).

    Parameters
    ----------
    x : float, ndarray or CasADi expression
        Deviation at t.
    dt, time_constant : float
        Step and time constant T, s.
    std : float
        Stationary standard deviation σ.
    noise : float, ndarray or CasADi expression
        Standard normal draw(s), same shape as x.

    Returns
    -------
    same type as x
        x(t + dt) = φ x + σ √(1 − φ²) n, φ = e^{−dt/T}.
    """
    phi = math.exp(-dt / time_constant)
    return phi * x + std * math.sqrt(max(0.0, 1.0 - phi * phi)) * noise


def current_step_function(config: "CurrentConfig", dt: float, name: str = "current_step") -> ca.Function:
    """The current's step as a Function: ``(state, noise) -> (state_next, v_c)``.

    Parameters
    ----------
    config : CurrentConfig
        Means, σ, T and bounds (baked in).
    dt : float
        Step, s (baked in).

    Returns
    -------
    ca.Function
        Inputs: ``state`` (2,) = (V_c m/s, β_c rad) (:data:`CURRENT_STATE`) at t; ``noise`` (2,) the
        step's standard normal draws (speed, direction). Outputs: ``state_next`` (2,) at t + dt,
        and ``v_c`` (3,) NED m/s at t + dt, V_c [cos β_c, sin β_c, 0] (Fossen 2011 §8.3).
        Each component follows :func:`gauss_markov_step` around its mean, reflected into its
        bounds; with σ = 0 it stays at the mean.
    """
    c = config
    state = ca.SX.sym("state", 2)
    noise = ca.SX.sym("noise", 2)
    x_v = gauss_markov_step(state[0] - c.speed, dt, c.speed_time_constant, c.speed_std, noise[0])
    x_b = gauss_markov_step(state[1] - c.direction, dt, c.direction_time_constant, c.direction_std, noise[1])
    speed = _reflect(c.speed + x_v, c.speed_min, c.speed_max)
    direction = _reflect(c.direction + x_b, c.direction_min, c.direction_max)
    v_c = ca.vertcat(speed * ca.cos(direction), speed * ca.sin(direction), 0.0)
    return ca.Function(name, [state, noise], [ca.vertcat(speed, direction), v_c], ["state", "noise"],
                       ["state_next", "v_c"])


class Current:
    """A seeded current that steps a Gauss–Markov process in speed and direction.

    Parameters
    ----------
    config : CurrentConfig or mapping
        A mapping is validated with :meth:`CurrentConfig.from_dict`.
    rng : numpy.random.Generator or int or None
        Random source (an int is a seed for ``np.random.default_rng``). Every step uses two
        standard normals (speed, direction), drawn :attr:`CHUNK` steps at a time: a seed gives one
        sequence whatever σ is (the same numbers as two draws per step). The generator should be
        the current's own: drawing ahead changes what another user of it would get.

    Attributes
    ----------
    t : float
        Time since the start, s.
    state : ndarray, shape (2,)
        (V_c m/s, β_c rad), :data:`CURRENT_STATE`; ``speed`` and ``direction`` read it.
    function : ca.Function
        :func:`current_step_function` for the last ``dt`` stepped (None before the first step).
    """

    #: noise draws per chunk (samples); memory is 2·CHUNK numbers whatever the run's length
    CHUNK = 4096

    def __init__(self, config, rng=None):
        if not isinstance(config, CurrentConfig):
            config = CurrentConfig.from_dict(config)
        self.config = config
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.t = 0.0
        self.state = np.array([config.speed, config.direction], float)
        self.function = None
        self._functions = {}
        self._noise = np.empty((0, 2))
        self._k = 0
        self._ahead = None  # (dt, first row, states (2, m), v_c (3, m)) stepped ahead over the chunk
        self._maps = {}  # (dt, m) -> the step Function mapaccum'd over m steps (built once)
        self._still = None  # (dt, state bytes, v_c) of a state the process cannot leave (see _standing)
        self._v = self._velocity(self.state)

    @staticmethod
    def _velocity(state) -> np.ndarray:
        speed, direction = float(state[0]), float(state[1])
        return speed * np.array([math.cos(direction), math.sin(direction), 0.0])

    @property
    def speed(self) -> float:
        """Present speed, m/s."""
        return float(self.state[0])

    @property
    def direction(self) -> float:
        """Present direction, rad."""
        return float(self.state[1])

    @property
    def velocity(self) -> np.ndarray:
        """Present v_c, NED, m/s, shape (3,)."""
        return self._v.copy()

    def next_noise(self) -> np.ndarray:
        """The next step's two standard normal draws (speed, direction), from the pre-drawn chunk."""
        self._ensure_noise()
        n = self._noise[self._k]
        self._k += 1
        return n

    def _ensure_noise(self) -> None:
        if self._k >= self._noise.shape[0]:
            self._noise = self.rng.standard_normal((self.CHUNK, 2))
            self._k = 0
            self._ahead = None

    def step_function(self, dt: float) -> ca.Function:
        """:func:`current_step_function` of this current for the step ``dt`` (built once per dt)."""
        f = self._functions.get(dt)
        if f is None:
            f = self._functions[dt] = current_step_function(self.config, dt)
        return f

    def step(self, dt: float) -> np.ndarray:
        """Advance the processes by ``dt`` s and return v_c (3,), NED, m/s.

        The process needs nothing but its noise, so the rest of the drawn chunk is stepped ahead in
        one ``mapaccum`` call of :attr:`function` (the same operations as one call per step, so the
        same numbers) and each step reads its row; a change of ``dt`` restarts it from the present.
        """
        return self.steps(dt, 1)[:, 0]

    def steps(self, dt: float, n: int) -> np.ndarray:
        """Advance ``n`` steps of ``dt`` s at once: v_c after each step, shape (3, n), NED, m/s.

        The same numbers as ``n`` calls of :meth:`step` (the same stepped-ahead chunk, read a block
        at a time instead of a column at a time).
        """
        if dt < 0:
            raise ValueError("dt must not be negative")
        out = np.empty((3, int(n)))
        v_still = self._standing(dt)
        if v_still is not None:  # σ = 0 at its fixed point: every step gives this state and v_c
            i = 0
            while i < n:  # the noise is drawn chunk by chunk all the same: the generator ends where it would
                self._ensure_noise()
                take = min(int(n) - i, self._noise.shape[0] - self._k)
                self._k += take
                i += take
            out[:] = v_still[:, None]
            self._v = v_still.copy()
            self.t += int(n) * dt
            return out
        i = 0
        while i < n:
            self._ensure_noise()
            self.function = self.step_function(dt)
            if self._ahead is None or self._ahead[0] != dt:
                m = self._noise.shape[0] - self._k
                F = self._maps.get((dt, m))
                if F is None:
                    F = self._maps[(dt, m)] = self.function.mapaccum(m)
                states, v_c = F(self.state, self._noise[self._k:].T)
                self._ahead = (dt, self._k, np.array(states, dtype=float), np.array(v_c, dtype=float))
            _, k0, states, v_c = self._ahead
            j = self._k - k0
            take = min(int(n) - i, states.shape[1] - j)
            out[:, i:i + take] = v_c[:, j:j + take]
            self._k += take
            self.state = states[:, j + take - 1].copy()
            self._v = v_c[:, j + take - 1].copy()
            self.t += take * dt
            i += take
        return out

    def _standing(self, dt: float):
        """v_c (3,) if the process cannot leave its present state — both σ zero and the state a fixed point of
        :attr:`function` — else None.

        Checked on the Function itself, with NaN for the noise: a step that read its noise would return NaN,
        one that moved would return another state; either falls back to stepping. Then every step gives
        bit for bit the same state and v_c as stepping would, and :meth:`steps` costs no Function call.
        """
        c = self.config
        if c.speed_std != 0.0 or c.direction_std != 0.0:
            return None
        key = (dt, self.state.tobytes())
        if self._still is not None and self._still[:2] == key:
            return self._still[2]
        self.function = self.step_function(dt)
        state, v_c = (np.array(o, dtype=float).ravel() for o in self.function(self.state, np.full(2, np.nan)))
        still = v_c if (np.array_equal(state, self.state) and np.all(np.isfinite(v_c))) else None
        self._still = key + (still,)
        return still
