"""An applied tether force, and the load cell that measures it for a feed-forward.

The pull of a tether on the ROV reduced to what the vehicle feels: a force of given NED direction and
magnitude (a step or a ramp from a given time), acting at the body attachment point r_att. The line's own
dynamics are left out (that is :mod:`rovctl.world.umbilical`, MoorDyn); what is left is the wrench the
controller has to hold against, which is what roll and pitch compensation is about (issue 14, item 5).

With F(t) the NED force and R(Θ) the model's rotation body → NED (Fossen 2011 eq. 2.18,
:func:`rovctl.vessel.model.rotation_matrix`), the body-frame wrench on the right-hand side of the
equations of motion is (Fossen 2011 eq. 3.7 for a force at a point; the MoorDyn tether's
``_body_wrench`` and :func:`rovctl.studies.controllability.cable_wrench` are the same law)::

    f_b   = R(Θ)ᵀ F(t)
    τ_ext = [f_b;  r_att × f_b]                                  (6,), N and N·m about the body origin
    F(t)  = |F| · ρ(t) · d / ‖d‖,   ρ(t) = 1[t ≥ t_on] (step)  or  clip((t − t_on) / T_ramp, 0, 1)

The law is one named Function, :func:`tether_force_step_function`, with its state (the elapsed time) in
first and out first; :class:`AppliedTetherForce` is its runtime object. It offers the MoorDyn tether's
verb, ``step(dt, eta, nu) -> tau_ext`` every plant substep, so the Python engine couples it to the
plant exactly as it couples MoorDyn (the wrench is re-evaluated at the attitude of every substep); the
compiled engine composes the same Function with the plant's substep, substep by substep
(:class:`rovctl.mission.compiled.MissionLoop`).

The **load cell** (:class:`TetherFeedForward`) measures the body-frame force at the attachment point,
f̃ = f_b + n with n ~ N(0, σ² I₃) drawn from the scenario's seed, and the controller adds
τ_ff = −[f̃; r_att × f̃] to its command (:func:`feed_forward_function`; reading and feed-forward are one
Function, :func:`load_cell_function`, with the draws an input): what an ROV with a tension
sensor in its tether termination can do. It works for either tether (this applied force or MoorDyn).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from ..config import REQUIRED, Schema, number, vector
from ..errors import InputError
from ..vessel.model import point_force_wrench, rotation_matrix

__all__ = ["TETHER_FORCE", "TETHER_FORCE_STATE", "TetherForceConfig", "AppliedTetherForce", "TetherFeedForward",
           "tether_force_step_function", "feed_forward_function", "load_cell_function", "load_cell_rng",
           "MAX_TETHER_FORCE"]

#: state of :func:`tether_force_step_function`: the time since the start of the run, s
TETHER_FORCE_STATE = ("clock",)

#: largest pull accepted, N: ten tonnes is beyond any ROV tether's breaking load (a typo otherwise)
MAX_TETHER_FORCE = 1.0e5

#: a pull due at t_on acts from the first plant substep starting at t ≥ t_on − this (the clock is a sum
#: of substeps, 0.01 s × 500 is 4.999999999 s); the faults' rule for thruster failures
_ONSET_TOLERANCE = 1e-9


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


TETHER_FORCE = Schema("tether_force", {
    "direction_ned": vector(3, REQUIRED, "direction of the pull on the ROV, NED (normalised here; need not be a "
                            "unit vector)", convert=_ro),
    "magnitude": number(REQUIRED, "|F| of the pull once fully applied", unit="N", ge=0.0, le=MAX_TETHER_FORCE),
    "onset": number(0.0, "time the pull starts", unit="s", ge=0.0),
    "ramp_time": number(0.0, "rise time from 0 to the full pull (0: a step at onset)", unit="s", ge=0.0),
    "attachment": vector(3, REQUIRED, "tether attachment point on the ROV, body frame", unit="m", convert=_ro),
}, doc="an applied tether force at the attachment point, coupled at every plant substep")
"""The ``[tether_force]`` table of a scenario, declared once."""


@dataclass(frozen=True)
class TetherForceConfig:
    """The ``[tether_force]`` table: a pull of given NED direction and size at the attachment point.

    Attributes
    ----------
    direction_ned : ndarray, shape (3,)
        Direction of the force on the ROV in NED (north, east, down); normalised by the law.
    magnitude : float
        |F| once fully applied, N.
    onset : float
        Time the pull starts, s.
    ramp_time : float
        Linear rise from 0 to ``magnitude`` from ``onset`` (0: a step), s.
    attachment : ndarray, shape (3,)
        Attachment point in the body frame (x forward, y starboard, z down from the body origin), m.
    """

    direction_ned: np.ndarray
    magnitude: float
    attachment: np.ndarray
    onset: float = 0.0
    ramp_time: float = 0.0

    @classmethod
    def from_dict(cls, d, source="<dict>", where: str = "tether_force") -> "TetherForceConfig":
        """Validate a ``[tether_force]`` table.

        Raises
        ------
        InputError
            An unknown or missing key, a bad number, or a zero direction.
        """
        v = TETHER_FORCE.parse(d, source, where)
        if not np.linalg.norm(v["direction_ned"]) > 0.0:
            raise InputError("must not be the zero vector", source, f"{where}.direction_ned")
        if np.max(np.abs(v["attachment"])) > 100.0:
            raise InputError("must be a point on the vehicle (within 100 m of its origin)", source,
                             f"{where}.attachment")
        return cls(**v)

    def to_dict(self) -> dict:
        """The table with every default filled in (for the resolved scenario.toml)."""
        return TETHER_FORCE.dump(self)

    @property
    def unit_direction(self) -> np.ndarray:
        """d / ‖d‖, NED, (3,)."""
        return np.asarray(self.direction_ned, float) / float(np.linalg.norm(self.direction_ned))

    def force_ned(self, t: float) -> np.ndarray:
        """F(t), NED, N, (3,) (numbers; the law itself is :func:`tether_force_step_function`)."""
        return np.array(tether_force_step_function(self)(t, np.zeros(6), 0.0)[2]).ravel()


def tether_force_step_function(config: TetherForceConfig, name: str = "tether_force") -> ca.Function:
    """The applied tether force as one step Function (state first).

    ``tether_force(clock[1] s, eta[6] m/rad, dt s) -> (clock_next[1], tau_ext[6] body N/N·m, force_ned[3] N)``

    The force is the one at ``clock`` (held over the step ``dt``); ``clock_next = clock + dt``.
    τ_ext = [R(Θ)ᵀF; r_att × R(Θ)ᵀF] with the model's R(Θ) (see the module docstring).
    """
    clock, eta, dt = ca.SX.sym("clock"), ca.SX.sym("eta", 6), ca.SX.sym("dt")
    t_rel = clock - config.onset
    if config.ramp_time > 0.0:
        level = ca.fmin(ca.fmax(t_rel / config.ramp_time, 0.0), 1.0)
    else:
        level = ca.if_else(t_rel >= -_ONSET_TOLERANCE, 1.0, 0.0)
    F = config.magnitude * level * ca.DM(config.unit_direction)
    f_b = ca.mtimes(rotation_matrix(eta[3:6]).T, F)  # body frame, Fossen 2011 eq. 2.18
    tau = point_force_wrench(ca.DM(config.attachment), f_b)
    return ca.Function(name, [clock, eta, dt], [clock + dt, tau, F], ["clock", "eta", "dt"],
                       ["clock_next", "tau_ext", "force_ned"])


class AppliedTetherForce:
    """The runtime object of :func:`tether_force_step_function`, with the MoorDyn tether's verb.

    ``step(dt, eta, nu) -> tau_ext`` is called at the start of every plant substep (the Python engine's
    ``coupled`` hook): the wrench at the substep's attitude, held over it.

    Attributes
    ----------
    function : casadi.Function
        The law (:func:`tether_force_step_function`).
    state : ndarray, shape (1,)
        The clock, s (:data:`TETHER_FORCE_STATE`).
    tau_ext : ndarray, shape (6,)
        The wrench of the last step (at construction: at η₀ and t = 0), body frame, N and N·m.
    force_ned : ndarray, shape (3,)
        The NED force of the last step, N.
    attachment : ndarray, shape (3,)
        The attachment point, body frame, m (what a load cell there needs).
    """

    def __init__(self, config: TetherForceConfig, eta0):
        self.config = config
        self.attachment = np.asarray(config.attachment, float)
        self.state = np.zeros(1)
        _, tau, f = self.function(0.0, np.asarray(eta0, float), 0.0)
        self.tau_ext = np.array(tau).ravel()
        self.force_ned = np.array(f).ravel()

    @cached_property
    def function(self) -> ca.Function:
        """The law, :func:`tether_force_step_function` of the config."""
        return tether_force_step_function(self.config)

    @property
    def t(self) -> float:
        """The clock, s."""
        return float(self.state[0])

    def step(self, dt: float, eta, nu=None, current=None) -> np.ndarray:
        """The wrench at the start of a step of ``dt`` with the ROV at ``eta``; the clock advances by dt.

        ``nu`` and ``current`` are accepted for the tether protocol and unused (the pull is given).
        """
        clock, tau, f = self.function(self.state, np.asarray(eta, float), float(dt))
        self.state = np.array(clock).ravel()
        self.tau_ext = np.array(tau).ravel()
        self.force_ned = np.array(f).ravel()
        return self.tau_ext.copy()

    def close(self) -> None:
        """Nothing to release (the tether protocol's end of run)."""


def feed_forward_function(attachment, name: str = "tether_feed_forward") -> ca.Function:
    """The load-cell feed-forward as a Function: ``tether_feed_forward(f_measured[3] body N) -> tau_ff[6]``,
    τ_ff = −[f̃; r_att × f̃] (the wrench that cancels the measured pull)."""
    f = ca.SX.sym("f_measured", 3)
    tau = -point_force_wrench(ca.DM(np.asarray(attachment, float)), f)
    return ca.Function(name, [f], [tau], ["f_measured"], ["tau_ff"])


def load_cell_function(attachment, noise_std: float, name: str = "load_cell_feed_forward") -> ca.Function:
    """The load cell and its feed-forward as one Function:
    ``load_cell_feed_forward(tau_ext[6], noise[3]) -> (f_measured[3] N, tau_ff[6])``.

    f̃ = f_b + σ n (f_b = ``tau_ext[:3]``, the tether's body-frame force; ``noise`` n the three standard
    normal draws of this reading, σ = ``noise_std``; with σ = 0 the reading is f_b), then τ_ff of
    :func:`feed_forward_function`. :class:`TetherFeedForward` calls it; the compiled engine composes it.
    """
    tau_ext, n = ca.SX.sym("tau_ext", 6), ca.SX.sym("noise", 3)
    f = tau_ext[0:3] + float(noise_std) * n if noise_std > 0.0 else tau_ext[0:3]
    tau_ff = feed_forward_function(attachment)(f)
    return ca.Function(name, [tau_ext, n], [f, tau_ff], ["tau_ext", "noise"], ["f_measured", "tau_ff"])


def load_cell_rng(seed: int) -> np.random.Generator:
    """The load cell's seeded stream: child 5 of the scenario's ``SeedSequence(seed)`` (the run's other
    streams are children 0–4, ``mission.simulate._rngs``), so adding it changes no other draw."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(5,)))


class TetherFeedForward:
    """A load cell at the tether attachment point and the feed-forward of what it measures.

    Each :meth:`command` reads the tether's body-frame force f_b (``tether.tau_ext[:3]``), adds noise
    n ~ N(0, σ² I₃) from its seeded stream (:meth:`draw`; the law is :attr:`load_cell`,
    :func:`load_cell_function`), and adds τ_ff = −[f̃; r_att × f̃] to the controller's output:
    to τ for a τ controller (MRAC, PID), or T_W⁺τ_ff to the thruster forces of a thrust controller (NMPC;
    T_W⁺ the pseudo-inverse over the working thrusters).

    Parameters
    ----------
    attachment : array_like, shape (3,)
        Attachment point, body frame, m (the controller knows where its load cell is).
    noise_std : float
        Load-cell noise per body axis, N.
    rng : numpy.random.Generator
        The seeded stream (:func:`load_cell_rng`).
    """

    def __init__(self, attachment, noise_std: float, rng: np.random.Generator):
        self.attachment = np.asarray(attachment, float)
        self.noise_std = float(noise_std)
        self.rng = rng
        self.function = feed_forward_function(self.attachment)
        self.load_cell = load_cell_function(self.attachment, self.noise_std)
        self.tau_ff = np.zeros(6)

    def draw(self) -> np.ndarray:
        """The next reading's noise draws (3,), standard normal (zeros, nothing drawn, when σ = 0)."""
        return self.rng.standard_normal(3) if self.noise_std > 0.0 else np.zeros(3)

    def _read(self, tau_ext) -> tuple[np.ndarray, np.ndarray]:
        f, tau_ff = self.load_cell(np.asarray(tau_ext, float), self.draw())
        return np.array(f).ravel(), np.array(tau_ff).ravel()

    def measure(self, tau_ext) -> np.ndarray:
        """The load cell's reading f̃ (3,), N, of the tether wrench ``tau_ext`` (6,) (:attr:`load_cell`)."""
        return self._read(tau_ext)[0]

    def command(self, out, tau_ext, outputs: str, T=None, failed=None) -> np.ndarray:
        """The controller's output ``out`` with the feed-forward of the measured pull added.

        Parameters
        ----------
        out : ndarray
            τ (6,) if ``outputs == "tau"``, else thruster forces (n,), N.
        tau_ext : ndarray, shape (6,)
            The tether's wrench now (what the load cell measures the force part of).
        outputs : {"tau", "thrust"}
        T : ndarray, shape (6, n), optional
            Thrust configuration (thrust controllers).
        failed : ndarray of bool, shape (n,), optional
            Failed thrusters (thrust controllers).
        """
        self.tau_ff = self._read(tau_ext)[1]
        if outputs == "tau":
            return np.asarray(out, float) + self.tau_ff
        Tw = np.array(T, float).copy()
        if failed is not None:
            Tw[:, np.asarray(failed, bool)] = 0.0
        return np.asarray(out, float) + np.linalg.pinv(Tw) @ self.tau_ff
