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
test `rovctl thrusters` reports for a layout. That rank test runs in numpy when a thruster fails (not
per sample); its verdict enters the step Function as ``actuation_lost``.

One law, one Function
---------------------
The whole supervisor is one SX ``ca.Function``, :func:`supervisor_step_function` (state
:data:`SUPERVISOR_STATE`, configuration and ``dt`` baked in): timers, latches, the mode, the held pose,
the climb filter and the abort clock are its state; what the vehicle sees (the reference, the state
estimate, the fault flags, the sonar's estimate, a lost DOF) its inputs; the reference to track, the
mode, the resume flag, one event code per condition and ``finished`` its outputs. :class:`Supervisor`
calls it every sample and decodes the event codes into :attr:`Supervisor.events` (the text of
events.csv); the compiled engine composes the same Function.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..config import Schema, boolean, number
from ..guidance import Reference
from ..guidance.reference import REFERENCE_LAYOUT, REFERENCE_SIZE, reference_from_vector, reference_vector
from ..vessel.thrusters import SWAY_FREE_DOFS, dofs_actuated

__all__ = ["SUPERVISOR", "SupervisorConfig", "Supervisor", "MODES", "CONDITIONS", "EVENTS", "SUPERVISOR_STATE",
           "initial_state", "needed_dofs_actuated", "supervisor_step_function"]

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

    Notes
    -----
    The rule is :func:`rovctl.vessel.thrusters.dofs_actuated` on the path follower's DOFs (surge,
    sway, heave, yaw; without sway under integral LOS): a property of T, the same for every vessel.
    """
    return dofs_actuated(T, failed_mask, (0, 1, 2, 5) if needs_sway else SWAY_FREE_DOFS)


# ---------------------------------------------------------------------------------------------
# the step Function

#: the supervisor's state vector, in order (:func:`supervisor_step_function`). Times in s, depths in m.
#: ``bad_for_<c>``: how long condition c has held without a break (−1: not present); ``clear_for``:
#: how long every condition has been clear in the safe state (−1: not clear); ``cause``: index in
#: :data:`CONDITIONS` of the condition that started the safe episode (−1: none yet);
#: ``aborted_at``: time of the abort (read only in mode 2); ``hold_*``: the pose and line held in the
#: safe state; ``z_filter``: the climb filter's value; ``z_target``: the depth it climbs to;
#: ``seabed_depth``/``seabed_seen``: the last valid seabed estimate and whether there was one;
#: ``floor_fault``: the altitude floor latch (with its hysteresis); ``actuation_latched``: a thruster
#: failure the allocation cannot absorb (never clears).
SUPERVISOR_STATE = ("mode",) + tuple(f"bad_for_{c}" for c in CONDITIONS) + (
    "clear_for", "cause", "safe_since", "aborted_at", "hold_x", "hold_y", "hold_psi", "hold_waypoint",
    "z_filter", "z_target", "seabed_depth", "seabed_seen", "floor_fault", "actuation_latched")
_S = {n: i for i, n in enumerate(SUPERVISOR_STATE)}
_BAD = slice(_S[f"bad_for_{CONDITIONS[0]}"], _S[f"bad_for_{CONDITIONS[-1]}"] + 1)

#: the event codes of the ``events`` output (one per condition, in :data:`CONDITIONS` order)
EVENTS = {"none": 0, "fault": 1, "safe": 2, "resume": 3, "abort": 4}

#: a limit is reached when within this of it: the timers are sums of dt, not multiples (s)
_TIME_TOL = 1e-9


def initial_state() -> np.ndarray:
    """The supervisor's state at the start of a run (:data:`SUPERVISOR_STATE`): mission mode, no
    condition present, nothing held, no seabed seen."""
    x = np.zeros(len(SUPERVISOR_STATE))
    x[_BAD] = -1.0
    x[_S["clear_for"]] = -1.0
    x[_S["cause"]] = -1.0
    x[_S["aborted_at"]] = -1.0
    return x


def supervisor_step_function(config: SupervisorConfig, settle_time: float, dt: float) -> ca.Function:
    """One controller sample of the supervisor as an SX ``ca.Function`` named ``supervisor_step``.

    The configuration, ``settle_time`` and the controller period ``dt`` are baked in.

    Inputs
    ------
    x : (20,)
        State, :data:`SUPERVISOR_STATE` (:func:`initial_state` at the start).
    t : scalar
        Time of the sample, s.
    ref : (28,)
        The guidance's reference this sample, :data:`REFERENCE_LAYOUT` (m, rad, s). Read only in
        mission mode (its pose is held when a condition triggers); anything while the guidance is
        paused.
    x_ctrl : (12,)
        The state the controller sees [η, ν] (m, rad, m/s, rad/s); its depth bounds the climb target.
    status : (5,)
        Whether each condition's fault is present now, 0/1, :data:`CONDITIONS` order.
    monitored : (5,)
        Whether ``status`` is given for each condition, 0/1 (a condition not monitored is clear).
    seabed_depth : scalar
        The sonar's seabed estimate under the vehicle, m (read only when ``seabed_valid``).
    seabed_valid : scalar
        The estimate is valid this sample, 0/1.
    altitude_est : scalar
        The estimated altitude, m (read only when ``seabed_valid``).
    floor_from_sonar : scalar
        1: the ``altitude_floor`` condition is this Function's own latch — bad below ``min_altitude``,
        clear again above ``min_altitude + floor_hysteresis``, held while the estimate is invalid —
        and ``status``/``monitored`` for it are ignored. 0: it is ``status`` as given.
    actuation_lost : scalar
        1 at a sample where a thruster failure leaves a needed DOF without authority
        (:func:`needed_dofs_actuated`); latched, the ``actuation`` condition never clears.

    Outputs
    -------
    x_next : (20,)
        State after the sample.
    ref_out : (28,)
        The reference to track: ``ref`` in mission mode, else the safe state's hold-and-climb
        reference (``done`` = 1 once aborted). Undefined when ``resume`` is 1.
    mode : scalar
        :data:`MODES` after the sample (the ``mode`` column).
    resume : scalar
        1: the safe episode ends at this sample; the caller resumes the guidance from the vehicle's
        pose and tracks the guidance's reference of this sample (the Python ``None``).
    events : (5,)
        :data:`EVENTS` code per condition this sample (``fault``: triggered with the supervisor
        disabled; ``safe``/``resume``/``abort``: for the cause of the episode).
    finished : scalar
        1 once ``settle_time`` has passed since the abort: the run can end.
    """
    cfg = config
    n, nc = len(SUPERVISOR_STATE), len(CONDITIONS)
    X = ca.SX.sym("x", n)
    t = ca.SX.sym("t")
    ref = ca.SX.sym("ref", REFERENCE_SIZE)
    x_ctrl = ca.SX.sym("x_ctrl", 12)
    status = ca.SX.sym("status", nc)
    monitored = ca.SX.sym("monitored", nc)
    seabed_depth = ca.SX.sym("seabed_depth")
    seabed_valid = ca.SX.sym("seabed_valid")
    altitude_est = ca.SX.sym("altitude_est")
    floor_from_sonar = ca.SX.sym("floor_from_sonar")
    actuation_lost = ca.SX.sym("actuation_lost")
    s = {name: X[i] for i, name in enumerate(SUPERVISOR_STATE)}
    nxt = dict(s)
    timeouts = {"altitude_lost": cfg.altitude_timeout, "altitude_floor": 0.0, "observer": cfg.observer_timeout,
                "solver": cfg.solver_timeout, "actuation": 0.0}

    # what arrived since the last sample: the seabed estimate, the floor latch, a lost DOF
    sb = ca.if_else(seabed_valid, seabed_depth, s["seabed_depth"])
    seen = ca.logic_or(s["seabed_seen"], seabed_valid)
    floor_limit = cfg.min_altitude + ca.if_else(s["floor_fault"], cfg.floor_hysteresis, 0.0)
    floor_fault = ca.if_else(seabed_valid, altitude_est < floor_limit, s["floor_fault"])
    latched = ca.logic_or(s["actuation_latched"], actuation_lost)
    nxt.update(seabed_depth=sb, seabed_seen=seen, floor_fault=floor_fault, actuation_latched=latched)

    # each condition's timer: 0 at its first bad sample, + dt while it holds, −1 once clear
    bad, trig, bad_for = [], [], []
    for i, c in enumerate(CONDITIONS):
        b = ca.logic_and(monitored[i], status[i])
        if c == "actuation":
            b = ca.logic_or(b, latched)
        elif c == "altitude_floor":
            b = ca.if_else(floor_from_sonar, floor_fault, b)
        prev = s[f"bad_for_{c}"]
        held = ca.if_else(b, ca.if_else(prev < 0, 0.0, prev + dt), -1.0)
        bad.append(b)
        bad_for.append(held)
        trig.append(ca.logic_and(b, held >= timeouts[c] - _TIME_TOL))
        nxt[f"bad_for_{c}"] = held
    any_bad = _any(bad)
    any_trig = _any(trig)
    first = -1.0  # the first triggered condition in CONDITIONS order: the cause
    for i in reversed(range(nc)):
        first = ca.if_else(trig[i], float(i), first)
    mode = s["mode"]
    zero = ca.SX(0.0)

    if not cfg.enabled:  # faults are only logged (once per episode); the mission flies on
        # logged at the sample it triggers, the first whose timer has reached the timeout
        first_sample = [bad_for[i] - dt < timeouts[c] - _TIME_TOL for i, c in enumerate(CONDITIONS)]
        events = [ca.if_else(ca.logic_and(trig[i], first_sample[i]), float(EVENTS["fault"]), 0.0) for i in range(nc)]
        x_next = ca.vertcat(*[nxt[name] for name in SUPERVISOR_STATE])
        return ca.Function("supervisor_step", [X, t, ref, x_ctrl, status, monitored, seabed_depth, seabed_valid,
                                               altitude_est, floor_from_sonar, actuation_lost],
                           [x_next, ref, mode, zero, ca.vertcat(*events), zero], _IN_NAMES, _OUT_NAMES)

    in_mission, in_safe = mode == MODES["mission"], mode == MODES["safe"]
    enter = ca.logic_and(in_mission, any_trig)
    # in the safe state: like the conditions, 0 at the first clear sample, so resume_time is exact
    clear_safe = ca.if_else(any_bad, -1.0, ca.if_else(s["clear_for"] < 0, 0.0, s["clear_for"] + dt))
    abort = ca.logic_and(in_safe, t - s["safe_since"] >= cfg.abort_timeout - _TIME_TOL)
    resume = ca.logic_and(ca.logic_and(in_safe, ca.logic_not(abort)), clear_safe >= cfg.resume_time - _TIME_TOL)
    nxt["clear_for"] = ca.if_else(enter, -1.0, ca.if_else(in_safe, clear_safe, s["clear_for"]))
    mode_next = ca.if_else(enter, float(MODES["safe"]), ca.if_else(
        abort, float(MODES["aborted"]), ca.if_else(resume, float(MODES["mission"]), mode)))
    nxt["mode"] = mode_next
    nxt["cause"] = cause = ca.if_else(enter, first, s["cause"])
    nxt["safe_since"] = ca.if_else(enter, t, s["safe_since"])
    nxt["aborted_at"] = aborted_at = ca.if_else(abort, t, s["aborted_at"])

    # entering the safe state: hold the guidance's pose and line, aim 5 m above the seabed
    L = REFERENCE_LAYOUT
    z_ref = ref[L["eta_d"]][2]
    for name, value in (("hold_x", ref[L["eta_d"]][0]), ("hold_y", ref[L["eta_d"]][1]),
                        ("hold_psi", ref[L["eta_d"]][5]), ("hold_waypoint", ref[L["waypoint"]])):
        nxt[name] = ca.if_else(enter, value, s[name])
    z_now = ca.fmin(z_ref, x_ctrl[2])  # never deeper than the vehicle or its reference
    target = ca.if_else(seen, ca.fmin(z_now, sb - cfg.safe_altitude), z_now - cfg.climb_without_seabed)
    z_target = ca.if_else(enter, ca.fmax(target, cfg.min_depth), s["z_target"])
    z_filter = ca.if_else(enter, z_ref, s["z_filter"])

    # the safe reference (mode safe or aborted after this sample)
    own = mode_next != MODES["mission"]
    # a seabed seen during the climb only ever raises the target
    z_target = ca.if_else(seen, ca.fmax(ca.fmin(z_target, sb - cfg.safe_altitude), cfg.min_depth), z_target)
    # the climb: first-order depth model T ż + z = z* (thesis (4.7)), exact ZOH over dt
    T = cfg.climb_time_constant
    a = math.exp(-dt / T)
    rate = (z_target - z_filter) / T
    acc = -rate / T
    nxt["z_target"] = ca.if_else(own, z_target, s["z_target"])
    nxt["z_filter"] = ca.if_else(own, a * z_filter + (1.0 - a) * z_target, z_filter)
    hold = ca.vertcat(nxt["hold_x"], nxt["hold_y"], z_filter, 0.0, 0.0, nxt["hold_psi"],  # η_d
                      0.0, 0.0, rate, 0.0, 0.0, 0.0,  # η̇_d
                      0.0, 0.0, acc, 0.0, 0.0, 0.0,  # η̈_d
                      0.0, 0.0, rate, 0.0, 0.0, 0.0,  # ν_d = J(ψ)⁻¹ η̇_d, thesis (4.8): heave only
                      nxt["hold_waypoint"], 0.0, 0.0, mode_next == MODES["aborted"])
    ref_out = ca.if_else(own, hold, ref)
    events = [ca.if_else(ca.logic_and(enter, first == i), float(EVENTS["safe"]),
                         ca.if_else(ca.logic_and(resume, cause == i), float(EVENTS["resume"]),
                                    ca.if_else(ca.logic_and(abort, cause == i), float(EVENTS["abort"]), 0.0)))
              for i in range(nc)]
    finished = ca.logic_and(mode_next == MODES["aborted"], t - aborted_at >= settle_time)
    x_next = ca.vertcat(*[nxt[name] for name in SUPERVISOR_STATE])
    return ca.Function("supervisor_step", [X, t, ref, x_ctrl, status, monitored, seabed_depth, seabed_valid,
                                           altitude_est, floor_from_sonar, actuation_lost],
                       [x_next, ref_out, mode_next, resume, ca.vertcat(*events), finished], _IN_NAMES, _OUT_NAMES)


_IN_NAMES = ["x", "t", "ref", "x_ctrl", "status", "monitored", "seabed_depth", "seabed_valid", "altitude_est",
             "floor_from_sonar", "actuation_lost"]
_OUT_NAMES = ["x_next", "ref_out", "mode", "resume", "events", "finished"]


def _any(flags):
    out = flags[0]
    for f in flags[1:]:
        out = ca.logic_or(out, f)
    return out


@functools.lru_cache(maxsize=32)
def _cached_function(config: SupervisorConfig, settle_time: float, dt: float) -> tuple[ca.Function, ca.Function]:
    """The step Function and the same graph with its inputs and outputs each stacked in one vector
    (one argument to convert per call: the VM call costs a third of the named one's)."""
    fn = supervisor_step_function(config, settle_time, dt)
    ins = [ca.SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    packed = ca.Function("supervisor_step_packed", [ca.vertcat(*ins)], [ca.vertcat(*fn.call(ins))])
    return fn, packed


def _offsets(sizes) -> list[slice]:
    ends = np.cumsum(sizes)
    return [slice(int(e - n), int(e)) for e, n in zip(ends, sizes)]


# the stacked vectors of the packed Function, in the named Function's order
_IN = dict(zip(_IN_NAMES, _offsets([len(SUPERVISOR_STATE), 1, REFERENCE_SIZE, 12, len(CONDITIONS), len(CONDITIONS),
                                     1, 1, 1, 1, 1])))
_OUT = dict(zip(_OUT_NAMES, _offsets([len(SUPERVISOR_STATE), REFERENCE_SIZE, 1, 1, len(CONDITIONS), 1])))


class Supervisor:
    """The mission's fault supervisor (see the module docstring): the Python face of
    :func:`supervisor_step_function`.

    ``step(t, dt, ref, x_ctrl, status) -> Reference | None``; ``status`` maps condition names to
    whether the fault is present at this sample (a name left out is not monitored). ``mode``,
    ``events`` and ``abort_reason`` describe what it did.

    Parameters
    ----------
    config : SupervisorConfig
    settle_time : float
        The run ends this long after an abort, s.
    dt : float, optional
        Controller period, s, baked into :attr:`function`; if not given, taken from the first
        :meth:`step`.
    native : bool, optional
        Call the Function compiled to C (:func:`~rovctl.vessel.codegen.cached_native`) rather than
        through the CasADi VM (default false).

    Attributes
    ----------
    function : ca.Function
        :func:`supervisor_step_function` for ``dt`` (None until ``dt`` is known).
    state : ndarray, shape (20,)
        The state vector, :data:`SUPERVISOR_STATE` (:attr:`state_names`).
    events : list of dict
        ``t``, ``event``, ``condition``, ``mode``, ``reason`` of each event (events.csv), decoded from
        the Function's ``events`` output.
    """

    state_names = SUPERVISOR_STATE

    def __init__(self, config: SupervisorConfig, settle_time: float, dt: float | None = None, native: bool = False):
        self.cfg = config
        self.settle_time = float(settle_time)
        self.timeouts = {"altitude_lost": config.altitude_timeout, "altitude_floor": 0.0,
                         "observer": config.observer_timeout, "solver": config.solver_timeout,
                         "actuation": 0.0}
        self.state = initial_state()
        self.events: list[dict] = []
        self.abort_reason: str | None = None
        self.aborted_at: float | None = None
        self.finished = False  # True settle_time after an abort: the run can end
        self.function = None
        self._dt = None
        self._native = bool(native)
        if dt is not None:
            self._build(float(dt))
        self._permanent: dict[str, str] = {}
        self._actuation_lost = 0.0
        self._seabed = (math.nan, 0.0, 0.0)  # depth, altitude, valid: the estimate since the last step
        self._floor_from_sonar = 0.0

    def _build(self, dt: float) -> None:
        self._dt = dt
        self.function, self._packed = _cached_function(self.cfg, self.settle_time, dt)
        if self._native:  # compiled and cached on disk: a few µs a call instead of the VM's tens
            from ..vessel.codegen import cached_native

            key = {"supervisor": self.cfg.to_dict(), "settle_time": self.settle_time, "dt": dt}
            native = cached_native("rovctl_supervisor_step", key,
                                   lambda: _cached_function(self.cfg, self.settle_time, dt)[1])
            self._packed = lambda v: native(v).copy()

    @property
    def mode(self) -> int:
        """:data:`MODES` after the last step."""
        return int(self.state[0])

    # ------------------------------------------------------------------ inputs
    def seabed_seen(self, depth: float, altitude_est: float | None = None) -> None:
        """A valid seabed estimate (its depth under the vehicle, m) for the next :meth:`step`.

        With ``altitude_est`` (m) the ``altitude_floor`` condition is the Function's own latch with its
        hysteresis (``floor_from_sonar``), unless ``status`` names it."""
        if math.isfinite(depth):
            alt = math.nan if altitude_est is None else float(altitude_est)
            self._seabed = (float(depth), alt if math.isfinite(alt) else 0.0, 1.0)
            if altitude_est is not None:
                self._floor_from_sonar = 1.0

    def fail_actuation(self, t: float, why: str) -> None:
        """A fault that never clears (a thruster failure the allocation cannot absorb); enters the
        Function as ``actuation_lost`` at the next :meth:`step`."""
        self._permanent["actuation"] = why
        self._actuation_lost = 1.0
        self._log(t, "fault", "actuation", why, self.mode)

    # ------------------------------------------------------------------ the step
    def step(self, t: float, dt: float, ref: Reference | None, x_ctrl, status: dict) -> Reference | None:
        """The reference to track at time ``t``; None when the mission resumes at this sample (the
        caller resumes the guidance and tracks its reference of this sample).

        Parameters
        ----------
        t, dt : float
            Time and time to the next sample, s.
        ref : Reference or None
            The guidance's reference this sample (None while the guidance is paused).
        x_ctrl : ndarray, shape (12,)
            The state the controller sees (estimate or truth), m, rad, m/s, rad/s.
        status : dict of str to bool
            Whether each condition's fault is present now (missing: not monitored).
        """
        if dt != self._dt:
            self._build(float(dt))
        v = np.empty(_IN["actuation_lost"].stop)
        v[_IN["x"]] = self.state
        v[_IN["t"]] = t
        if ref is not None:
            v[_IN["ref"]] = reference_vector(ref)
        else:  # nothing to hold but the vehicle's own pose
            v[_IN["ref"]] = 0.0
            v[_IN["ref"]][:6] = x_ctrl[:6]
        v[_IN["x_ctrl"]] = x_ctrl
        v[_IN["status"]] = [bool(status.get(c, False)) for c in CONDITIONS]
        v[_IN["monitored"]] = [c in status for c in CONDITIONS]
        depth, alt, valid = self._seabed
        v[_IN["seabed_depth"]] = depth if valid else 0.0
        v[_IN["seabed_valid"]] = valid
        v[_IN["altitude_est"]] = alt
        v[_IN["floor_from_sonar"]] = self._floor_from_sonar if "altitude_floor" not in status else 0.0
        v[_IN["actuation_lost"]] = self._actuation_lost
        mode0 = self.mode
        out = np.asarray(self._packed(v)).ravel()
        self.state = out[_OUT["x_next"]]
        self._seabed = (math.nan, 0.0, 0.0)
        self._actuation_lost = 0.0
        self.finished = bool(out[_OUT["finished"]][0])
        resume = out[_OUT["resume"]][0]
        codes = out[_OUT["events"]]
        if codes.any():
            self.decode(t, codes, self.state, mode0)
        if bool(resume):
            return None
        if self.mode == MODES["mission"]:
            return ref
        return reference_from_vector(out[_OUT["ref_out"]])

    # ------------------------------------------------------------------ internals
    def decode(self, t: float, codes, state_next, mode_before: int) -> None:
        """Append the events of one sample to :attr:`events` (and set ``abort_reason``,
        ``aborted_at``), from the Function's ``events`` output ``codes`` (5,), its ``x_next`` and the
        mode before the sample. :meth:`step` calls it; an engine that ran the Function itself calls
        it for each sample with an event, in time order (and :meth:`fail_actuation` at each failure
        that :func:`needed_dofs_actuated` rejects, before that sample)."""
        x = np.asarray(state_next, float)
        mode, mode0 = int(x[_S["mode"]]), int(mode_before)
        for i, c in enumerate(CONDITIONS):
            code = int(codes[i])
            if code == EVENTS["fault"]:
                self._log(t, "fault", c, "supervisor disabled: mission continues", mode0)
            elif code == EVENTS["safe"]:
                self._log(t, "safe", c, self._reason(c, False)
                          + f"; holding, climbing to z = {x[_S['z_target']]:.2f} m", mode)
            elif code == EVENTS["resume"]:
                self._log(t, "resume", c, f"every condition clear for {x[_S['clear_for']]:.1f} s", mode)
            elif code == EVENTS["abort"]:
                self.aborted_at = float(t)
                self.abort_reason = self._reason(c, True)
                self._log(t, "abort", c, self.abort_reason, mode)

    def _reason(self, cause: str, aborted: bool) -> str:
        texts = {
            "altitude_lost": f"no valid altitude for more than {self.cfg.altitude_timeout:g} s",
            "altitude_floor": f"estimated altitude below the {self.cfg.min_altitude:g} m floor",
            "observer": f"observer gated its measurements for more than {self.cfg.observer_timeout:g} s",
            "solver": f"NMPC solves failed for more than {self.cfg.solver_timeout:g} s",
            "actuation": self._permanent.get("actuation", "a thruster failure the allocation cannot absorb"),
        }
        if aborted:
            return f"{cause}: {texts[cause]}; not cleared within the {self.cfg.abort_timeout:g} s abort timeout"
        return f"{cause}: {texts[cause]}"

    def _log(self, t, event, condition, reason, mode) -> None:
        self.events.append({"t": float(t), "event": event, "condition": condition or "", "mode": int(mode),
                            "reason": reason})
