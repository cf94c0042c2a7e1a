"""Fault supervision in the closed loop: the safe state, its triggers, and the mission's events.

The :class:`Supervisor` is a runtime object beside ``Navigation``, ``BottomFollowing`` and
``Actuation`` with the same stepping verb: every controller sample it is told what the vehicle knows
(the sonar estimate, the observer's gating, the solver's status, the thrusters it has lost) and
returns the reference the controller is to track — the guidance's, or its own.

Conditions and the safe state
-----------------------------
Each *condition* is a fault the vehicle can see for itself (never the truth: a real supervisor has
no true altitude). A condition *triggers* once it has held without a break for its timeout:

================  ================================================  ==============================
condition         bad while                                          timeout (``[supervisor]``)
================  ================================================  ==============================
``altitude_lost``  no valid seabed estimate (every beam dropped out,  ``altitude_timeout``
                   nothing in range)
``altitude_floor`` the estimated altitude is below ``min_altitude``   0 (at once); clears above
                                                                      ``min_altitude +
                                                                      floor_hysteresis``
``observer``       the observer gates (rejects) its measurements      ``observer_timeout``
``solver``         the NMPC reports a failed solve                    ``solver_timeout``
``actuation``      a thruster failure leaves a DOF the mission needs  0 (at once), never clears
                   without authority (rank of T's rows, below)
================  ================================================  ==============================

A trigger puts the vehicle in the **safe state** (mode 1): the guidance is paused (no along-track
progress), the horizontal reference is held where it was, the heading is held, and the depth
reference climbs — through a first-order filter (the thesis's depth model (4.7), time constant
``climb_time_constant``) — to ``safe_altitude`` above the last valid seabed estimate (never deeper
than where the vehicle is), or by ``climb_without_seabed`` when no seabed was ever seen; never
shallower than ``min_depth``. When every condition has been clear for ``resume_time`` the guidance
resumes from the vehicle's pose (:meth:`~rovctl.guidance.LineOfSightGuidance.resume`). After
``abort_timeout`` in one safe episode the mission is **aborted** (mode 2): the vehicle holds the safe
state until the run ends ``settle_time`` later, ``mission_complete`` is false and ``abort_reason``
names the condition.

Which DOFs a mission needs
--------------------------
Surge, heave and yaw always; sway too, unless the guidance flies the underactuated integral LOS
(which needs no sway force). A failure is absorbed when the remaining thrusters' rows of T for
those DOFs still have full row rank (every needed DOF can be produced independently), the same
test `rovctl thrusters` reports for a layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import Schema, boolean, number
from .guidance import FirstOrderReference, Reference, hold_reference

__all__ = ["SUPERVISOR", "SupervisorConfig", "Supervisor", "MODES", "CONDITIONS", "needed_dofs_actuated"]

#: the ``mode`` column of timeseries.csv
MODES = {"mission": 0, "safe": 1, "aborted": 2}
#: the conditions, in the order their reasons are reported
CONDITIONS = ("actuation", "altitude_floor", "altitude_lost", "observer", "solver")


#: the ``[supervisor]`` table; defaults and their reasons in :class:`SupervisorConfig`
SUPERVISOR = Schema("supervisor", {
    "enabled": boolean(True, "supervise; off, faults are only logged and the mission flies on"),
    "altitude_timeout": number(2.0, "no valid seabed estimate for this long: safe state", unit="s", ge=0.0, le=1e6),
    "min_altitude": number(1.0, "floor on the estimated altitude: safe state at once", unit="m", ge=0.0, le=1e4),
    "floor_hysteresis": number(0.5, "the floor condition clears this far above min_altitude", unit="m", ge=0.0,
                               le=1e4),
    "observer_timeout": number(10.0, "observer gating its measurements for this long: safe state", unit="s",
                               ge=0.0, le=1e6),
    "solver_timeout": number(2.0, "NMPC solves failing for this long: safe state", unit="s", ge=0.0, le=1e6),
    "safe_altitude": number(5.0, "safe state: this high above the last valid seabed estimate", unit="m", gt=0.0,
                            le=1e4),
    "climb_without_seabed": number(5.0, "safe state with no seabed ever seen: climb this far", unit="m", gt=0.0,
                                   le=1e4),
    "min_depth": number(0.5, "the safe state never climbs above this depth", unit="m", ge=0.0, le=1e5),
    "climb_time_constant": number(10.0, "first-order depth filter of the climb", unit="s", gt=0.0, le=1e5),
    "resume_time": number(2.0, "every condition clear for this long: the mission resumes", unit="s", ge=0.0,
                          le=1e6),
    "abort_timeout": number(60.0, "one safe episode longer than this aborts the mission", unit="s", ge=0.0,
                            le=1e7),
    "coverage_target": number(0.98, "a survey imaging less of its rectangle is not complete", ge=0.0, le=1.0),
}, doc="fault supervision: the safe state, its triggers and the mission's verdict")


@dataclass(frozen=True)
class SupervisorConfig:
    """The ``[supervisor]`` table. Times in s, distances in m.

    Attributes
    ----------
    enabled : bool
        Supervise (default true). Off, faults are only logged: the mission flies on regardless.
    altitude_timeout : float
        No valid seabed estimate for this long triggers ``altitude_lost`` (default 2 s: ten pings
        at 5 Hz, far beyond the 10 % per-beam drop-outs of a working sonar).
    min_altitude : float
        Floor on the estimated altitude (default 1.0 m, the survey's safety floor).
    floor_hysteresis : float
        ``altitude_floor`` clears above ``min_altitude + floor_hysteresis`` (default 0.5 m).
    observer_timeout, solver_timeout : float
        Gated innovations / failed NMPC solves without a break for this long trigger (default 10 s
        and 2 s).
    safe_altitude : float
        Altitude of the safe state above the last valid seabed estimate (default 5 m).
    climb_without_seabed : float
        Climb of the safe state when no seabed estimate was ever valid (default 5 m).
    min_depth : float
        The safe state never climbs above this depth (default 0.5 m: stays submerged).
    climb_time_constant : float
        Time constant of the depth filter of the safe state (default 10 s: 0.5 m/s at the start of
        a 5 m climb, within Minerva's heave authority).
    resume_time : float
        Every condition clear for this long resumes the mission (default 2 s).
    abort_timeout : float
        One safe episode longer than this aborts the mission (default 60 s).
    coverage_target : float
        A survey that images less of its rectangle than this fraction is not complete (default 0.98).
    """

    enabled: bool = True
    altitude_timeout: float = 2.0
    min_altitude: float = 1.0
    floor_hysteresis: float = 0.5
    observer_timeout: float = 10.0
    solver_timeout: float = 2.0
    safe_altitude: float = 5.0
    climb_without_seabed: float = 5.0
    min_depth: float = 0.5
    climb_time_constant: float = 10.0
    resume_time: float = 2.0
    abort_timeout: float = 60.0
    coverage_target: float = 0.98

    @classmethod
    def from_dict(cls, d, source="<dict>") -> "SupervisorConfig":
        """Validate a ``[supervisor]`` table (:data:`SUPERVISOR`)."""
        return cls(**SUPERVISOR.parse(d, source))

    def to_dict(self) -> dict:
        """The ``[supervisor]`` table with every default filled in."""
        return SUPERVISOR.dump(self)


def needed_dofs_actuated(T, failed_mask, needs_sway: bool) -> tuple[bool, list[str]]:
    """Whether the thrusters left can still produce every DOF a mission needs independently.

    Parameters
    ----------
    T : ndarray, shape (6, n)
        Thrust configuration (τ = T u).
    failed_mask : ndarray of bool, shape (n,)
        Failed thrusters.
    needs_sway : bool
        Whether sway force is needed (false under integral LOS).

    Returns
    -------
    ok : bool
        The rows of T for the needed DOFs, over the working thrusters, have full row rank.
    lost : list of str
        Empty when ``ok``; else the needed DOFs no working thruster acts on at all, or, when each
        has some authority but not independently of the others, every needed DOF.
    """
    names = ("surge", "sway", "heave", "roll", "pitch", "yaw")
    rows = [0, 1, 2, 5] if needs_sway else [0, 2, 5]
    sub = np.asarray(T, float)[rows][:, ~np.asarray(failed_mask, bool)]
    scale = max(1.0, float(np.abs(T).max()))
    if sub.shape[1] >= len(rows) and np.linalg.matrix_rank(sub, tol=1e-9 * scale) == len(rows):
        return True, []
    none = [names[r] for r, row in zip(rows, sub) if not np.any(np.abs(row) > 1e-9 * scale)]
    return False, none or [names[r] for r in rows]


class Supervisor:
    """The mission's fault supervisor (see the module docstring).

    ``step(t, dt, ref, x_ctrl, status) -> Reference``; ``status`` maps condition names to
    whether the fault is present at this sample. ``mode``, ``events`` and ``abort_reason`` describe
    what it did.
    """

    def __init__(self, config: SupervisorConfig, settle_time: float):
        self.cfg = config
        self.settle_time = float(settle_time)
        self.timeouts = {"altitude_lost": config.altitude_timeout, "altitude_floor": 0.0,
                         "observer": config.observer_timeout, "solver": config.solver_timeout,
                         "actuation": 0.0}
        self._bad_for = {c: -1.0 for c in CONDITIONS}  # time a condition has held (−1: not present)
        self._clear_for = -1.0  # time every condition has been clear in the safe state (−1: not clear)
        self.mode = MODES["mission"]
        self.events: list[dict] = []
        self.abort_reason: str | None = None
        self.aborted_at: float | None = None
        self._cause = None
        self._safe_since = 0.0
        self._hold = None  # (x, y, psi, waypoint) held in the safe state
        self._depth = FirstOrderReference(config.climb_time_constant)
        self._z_target = math.nan
        self._seabed_depth = math.nan  # the last valid seabed estimate under the vehicle, m
        self._permanent: dict[str, str] = {}
        self._last_t = 0.0
        self._pending = False  # some condition's timer is running

    # ------------------------------------------------------------------ inputs
    def seabed_seen(self, depth: float) -> None:
        """A valid seabed estimate (its depth under the vehicle, m)."""
        if math.isfinite(depth):
            self._seabed_depth = float(depth)

    def fail_actuation(self, t: float, why: str) -> None:
        """A fault that never clears (a thruster failure the allocation cannot absorb)."""
        self._permanent["actuation"] = why
        self._log(t, "fault", "actuation", why)

    # ------------------------------------------------------------------ the step
    def step(self, t: float, dt: float, ref: Reference | None, x_ctrl, status: dict) -> Reference:
        """The reference to track at time ``t``.

        Parameters
        ----------
        t, dt : float
            Time and time to the next sample, s.
        ref : Reference or None
            The guidance's reference this sample (None while the guidance is paused).
        x_ctrl : ndarray, shape (12,)
            The state the controller sees (estimate or truth), m, rad, m/s, rad/s.
        status : dict of str to bool
            Whether each condition's fault is present now (missing: absent).
        """
        self._last_t = t
        present = [c for c in CONDITIONS if c in self._permanent or status.get(c, False)]
        if not present and self.mode == MODES["mission"] and not self._pending:
            return ref  # the common sample: nothing wrong, nothing held
        bad_for = self._bad_for
        for c in CONDITIONS:
            bad_for[c] = (0.0 if bad_for[c] < 0 else bad_for[c] + dt) if c in present else -1.0
        self._pending = bool(present)
        triggered = [c for c in present if self._bad_for[c] >= self.timeouts[c] - 1e-9]
        if not self.cfg.enabled:
            for c in triggered:
                if self._bad_for[c] < dt:  # log each episode once
                    self._log(t, "fault", c, "supervisor disabled: mission continues")
            return ref
        if self.mode == MODES["mission"]:
            if triggered:
                self._enter_safe(t, ref, x_ctrl, triggered[0])
            else:
                return ref
        elif self.mode == MODES["safe"]:
            # like the conditions: 0 at the first clear sample, so resume_time is measured exactly
            self._clear_for = -1.0 if present else (0.0 if self._clear_for < 0 else self._clear_for + dt)
            if t - self._safe_since >= self.cfg.abort_timeout - 1e-9:
                self.mode = MODES["aborted"]
                self.aborted_at = t
                self.abort_reason = self._reason(self._cause)
                self._log(t, "abort", self._cause, self.abort_reason)
            elif self._clear_for >= self.cfg.resume_time - 1e-9:
                self.mode = MODES["mission"]
                self._log(t, "resume", self._cause, f"every condition clear for {self._clear_for:.1f} s")
                return None  # the caller resumes the guidance and asks it for this sample's reference
        return self._safe_reference(dt, x_ctrl)

    @property
    def finished(self) -> bool:
        """True ``settle_time`` after an abort: the run can end."""
        return self.aborted_at is not None and self._last_t - self.aborted_at >= self.settle_time

    # ------------------------------------------------------------------ internals
    def _reason(self, cause: str) -> str:
        texts = {
            "altitude_lost": f"no valid altitude for more than {self.cfg.altitude_timeout:g} s",
            "altitude_floor": f"estimated altitude below the {self.cfg.min_altitude:g} m floor",
            "observer": f"observer gated its measurements for more than {self.cfg.observer_timeout:g} s",
            "solver": f"NMPC solves failed for more than {self.cfg.solver_timeout:g} s",
            "actuation": self._permanent.get("actuation", "a thruster failure the allocation cannot absorb"),
        }
        if self.mode == MODES["aborted"]:
            return f"{cause}: {texts[cause]}; not cleared within the {self.cfg.abort_timeout:g} s abort timeout"
        return f"{cause}: {texts[cause]}"

    def _enter_safe(self, t, ref, x_ctrl, cause) -> None:
        self.mode = MODES["safe"]
        self._cause = cause
        self._safe_since = t
        self._clear_for = -1.0
        if ref is not None:
            x, y, z, psi, wp = (float(ref.eta_d[0]), float(ref.eta_d[1]), float(ref.eta_d[2]), float(ref.eta_d[5]),
                                ref.waypoint)
        else:
            x, y, z, psi, wp = (float(x_ctrl[0]), float(x_ctrl[1]), float(x_ctrl[2]), float(x_ctrl[5]), 0)
        self._hold = (x, y, psi, wp)
        z_now = min(z, float(x_ctrl[2]))
        if math.isfinite(self._seabed_depth):
            target = min(z_now, self._seabed_depth - self.cfg.safe_altitude)
        else:
            target = z_now - self.cfg.climb_without_seabed
        self._z_target = max(target, self.cfg.min_depth)
        self._depth.reset(z)
        self._log(t, "safe", cause, self._reason(cause) + f"; holding, climbing to z = {self._z_target:.2f} m")

    def _safe_reference(self, dt: float, x_ctrl) -> Reference:
        x, y, psi, wp = self._hold
        if math.isfinite(self._seabed_depth):  # a seabed seen during the climb only ever raises the target
            self._z_target = max(min(self._z_target, self._seabed_depth - self.cfg.safe_altitude), self.cfg.min_depth)
        z, zdot, zddot = self._depth.output(self._z_target)
        self._depth.step(dt, self._z_target)
        return hold_reference(x, y, z, psi, zdot, zddot, wp, done=self.mode == MODES["aborted"])

    def _log(self, t, event, condition, reason) -> None:
        self.events.append({"t": float(t), "event": event, "condition": condition or "", "mode": int(self.mode),
                            "reason": reason})
