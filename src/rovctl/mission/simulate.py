"""The multirate closed loop: plant, sensors, guidance, controller, allocation, thrusters.

:func:`run` flies a :class:`~rovctl.mission.scenario.Scenario` and returns a :class:`RunResult` (a labelled
time series, one row per controller sample, and the metrics); :func:`write_run` writes it as a run
folder (``scenario.toml``, ``timeseries.csv``, ``metrics.json``, ``plots/``).

Rates: the plant is integrated with the model's derived RK4 at ``plant_dt`` (all substeps of one
controller period in one compiled call), the controller runs every ``controller_dt``, thrust
commands are sent every ``thrust_dt`` and held, measurements arrive every ``sensors.dt``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import InputError
from ..io import check_output_dir, check_output_file
from ..vessel.codegen import compile_seconds
from ..vessel.model import VesselModel
from ..vessel.params import ETA_NAMES, NU_NAMES, STATE_NAMES, TAU_NAMES
from .scenario import Scenario, load_scenario
from .supervisor import MODES, Supervisor, SupervisorConfig, needed_dofs_actuated

from ..vessel.plant import Plant, ThrusterChain
from ..vessel.thrusters import first_sway_loss, force_bounds, sway_lost
from .results import RunResult, write_run
from .metrics import _supervision_metrics, _waypoint_counts, compute_metrics, sonar_metrics
from .loop import Actuation, BottomFollowing, Navigation, Recorder, Sensors, controller_theta
from .progress import mission_progress
from ..vessel.model import wrap_angle

__all__ = ["Plant", "Sensors", "ThrusterChain", "RunResult", "run", "write_run", "run_file", "run_sampled",
           "perturb_theta"]


#: pose change (x, y, z, φ, θ, ψ, altitude) that triggers a new camera footprint: m and rad
_COVERAGE_STEP = np.array([0.05, 0.05, 0.05, 0.01, 0.01, 0.01, 0.05])


def perturb_theta(model: VesselModel, theta, fraction: float, rng) -> np.ndarray:
    """θ with every entry scaled by (1 + ε), ε ~ U(−fraction, fraction), seeded.

    The inertia matrix is perturbed by a congruence M' = S M S with S = diag(√(1 + ε_i)), which scales
    each diagonal entry by (1 + ε_i) and keeps M' symmetric positive definite.
    """
    th = np.array(theta, dtype=float)
    if fraction <= 0:
        return th
    eps = rng.uniform(-fraction, fraction, size=th.size)
    groups = model.theta_groups()
    m_idx = [model.theta_index(n) for n in groups["M"]]
    M = np.array(ca.DM(model.mass_matrix(ca.DM(th))))
    S = np.diag(np.sqrt(1.0 + eps[:6]))
    Mp = S @ M @ S
    out = th * (1.0 + eps)
    for n, i in zip(groups["M"], m_idx):
        r, c = int(n[2]) - 1, int(n[3]) - 1
        out[i] = Mp[r, c]
    return out


def _rngs(seed: int):
    """Independent seeded streams: plant errors, navigation sensors, sonars, environment, seabed."""
    return [np.random.default_rng(q) for q in np.random.SeedSequence(seed).spawn(5)]


def _plant_theta(s: Scenario, plant_model: VesselModel, rng) -> np.ndarray:
    theta_true = perturb_theta(plant_model, plant_model.theta_nominal, s.plant.parameter_error, rng)
    theta_true = plant_model.theta_from_dict(s.plant.theta, base=theta_true)
    if s.plant.umbilical in ("moordyn", "none"):
        for n in plant_model.theta_groups()["K_cd"]:
            theta_true[plant_model.theta_index(n)] = 0.0
    return theta_true


def _controller_theta(s: Scenario, ctrl_model: VesselModel):
    """The controller's nominal θ: the vessel file's with ``[controller.theta]`` applied (or None)."""
    return controller_theta(s, ctrl_model)


def _mrac(s: Scenario, ctrl_model: VesselModel, native: bool):
    from ..control.mrac import MRAC, load_theta_file

    if s.theta_hat_init_path:
        th0 = load_theta_file(s.theta_hat_init_path, ctrl_model)
    elif s.mrac.theta_hat_init == "nominal":
        th0 = _controller_theta(s, ctrl_model)
    else:
        th0 = None
    return MRAC(ctrl_model, s.mrac, s.controller_dt, theta_hat0=th0, native=native)


def _pid(s: Scenario, ctrl_model: VesselModel, native: bool, failed0, generalised: bool):
    """The fixed-gain baseline: its anti-windup knows each DOF's reach (±tau_max of generalised actuation, or
    what the working thrusters give in that DOF alone, recomputed at each failure by ``set_failed``)."""
    from ..control.baseline import PID

    if generalised:
        return PID(ctrl_model, s.pid, s.controller_dt, theta=_controller_theta(s, ctrl_model),
                   tau_bounds=(-s.plant.tau_max, s.plant.tau_max), native=native)
    return PID(ctrl_model, s.pid, s.controller_dt, theta=_controller_theta(s, ctrl_model), params=s.params,
               failed=failed0, native=native)


def _survey_world(s: Scenario):
    """A survey's planned lines, its guidance and shadow ILOS, and its seabed (the seabed's own seeded stream):
    built once per run — :func:`preflight` checks them and the run flies the same objects."""
    lines = s.survey.lines(s.params.camera)  # planned at the camera's height, with run-in
    guidance, ilos = _guidance(s, None, lines)  # a survey flies guidance, never an excitation manoeuvre
    return lines, guidance, ilos, _survey_seabed(s, guidance, ilos, _rngs(s.seed)[4])


def preflight(s: Scenario, world=None) -> list[str]:
    """Check a scenario against its world before anything is computed (``world``: a survey's
    :func:`_survey_world`, if already built).

    Raises :class:`InputError` for an NMPC set-up whose weights do not fit the vessel's thrusters, and
    (key ``initial.eta``) for a survey that starts at or below the true seabed, or off the seabed map; returns one-line warnings for a run whose truth will be partly
    unknown (a gridded seabed that does not cover the planned path).
    """
    if s.controller_type == "nmpc" and s.plant.actuation != "generalised":
        from ..control.nmpc import input_weights

        input_weights(s.nmpc, len(s.params.thruster_names))  # the set-up's weights fit the vessel's thrusters
    if not s.is_survey:
        return []
    _, guidance, ilos, seabed = world if world is not None else _survey_world(s)
    x0, y0, z0 = (float(v) for v in s.eta0[:3])
    depth0 = float(seabed.depth(x0, y0))
    if not np.isfinite(depth0):
        raise InputError(f"the start ({x0:g}, {y0:g}) m is off the seabed map {_extent_text(seabed)}", s.source,
                         "initial.eta")
    if z0 >= depth0:
        raise InputError(f"the start depth {z0:g} m is at or below the seabed there ({depth0:.2f} m)", s.source,
                         "initial.eta")
    _check_survey_altitude(s, guidance, seabed)
    notes = []
    pts = np.vstack([g.path_points() for g in (guidance, ilos) if g is not None])
    off = ~np.asarray(seabed.contains(pts[:, 0], pts[:, 1]), bool)
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        notes.append(f"{s.source}: seabed: the planned path leaves the seabed map {_extent_text(seabed)} (first at "
                     f"({pts[i, 0]:.1f}, {pts[i, 1]:.1f}) m): the true altitude is unknown there and the run "
                     "cannot be complete")
    return notes


def _check_survey_altitude(s: Scenario, guidance, seabed) -> None:
    """A survey altitude the run could not fly, refused before it starts (key ``survey.altitude``): a camera
    height above ``max_imaging_height`` (no frame would count, so no coverage), or an altitude setpoint above
    the sea surface where the seabed under the planned path is shallower than it."""
    sv = s.survey
    height = sv.camera_height(s.params.camera)  # as the lines are planned
    if height > sv.max_imaging_height:
        raise InputError(f"{sv.altitude:g} m puts the camera {height:g} m above the seabed, above "
                         f"max_imaging_height = {sv.max_imaging_height:g} m: no frame would count for coverage",
                         s.source, "survey.altitude")
    pts = guidance.path_points()
    seg = np.diff(pts[:, :2], axis=0)
    steps = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / 2.0), 1).astype(int)  # every ≤ 2 m along the path
    along = np.vstack([pts[:1, :2]] + [pts[i, :2] + np.outer(np.arange(1, n + 1) / n, seg[i])
                                       for i, n in enumerate(steps)])
    depth = np.asarray(seabed.depth(along[:, 0], along[:, 1]), float)
    depth = depth[np.isfinite(depth)]
    if depth.size and depth.min() <= sv.altitude:
        raise InputError(f"{sv.altitude:g} m is above the sea surface where the seabed under the planned path is "
                         f"shallowest ({depth.min():.2f} m deep)", s.source, "survey.altitude")


def _extent_text(seabed) -> str:
    x0, x1, y0, y1 = seabed.extent
    return f"[{x0:g}, {x1:g}] × [{y0:g}, {y1:g}] m"


def run(scenario: Scenario, progress: bool = False, native: bool = True, engine: str = "auto",
        warn=None) -> RunResult:
    """Fly a scenario; return the time series and metrics.

    Parameters
    ----------
    scenario : Scenario
    progress : bool
        Show a tqdm progress bar (simulated seconds).
    native : bool
        Use compiled code for the plant and the controller (the CasADi VM otherwise).
    engine : {"auto", "python", "compiled"}
        ``"compiled"`` fuses guidance, MRAC and plant into one compiled CasADi loop
        (:mod:`rovctl.mission.compiled`: the thesis-simulation, mission and survey families; a survey flown by
        the NMPC calls its solver from Python between compiled calls); ``"auto"`` uses it where it applies,
        ``"python"`` steps the runtime objects one by one.
    warn : callable, optional
        Called with each one-line warning of :func:`preflight` before the run starts.

    Raises
    ------
    InputError
        From :func:`preflight`: a start below the seabed or off its map.
    """
    if engine not in ("auto", "python", "compiled"):
        raise InputError(f"unknown engine {engine!r} (auto, python, compiled)", key="engine")
    world = _survey_world(scenario) if scenario.is_survey else None
    notes = preflight(scenario, world)
    if warn is not None:
        for note in notes:
            warn(note)
    built = compile_seconds(thread=True)
    if engine != "python" and native:
        from .compiled import family

        name, why = family(scenario)
        if name is not None:
            runner = {"thesis": _run_compiled, "mission": _run_compiled_mission, "survey": _run_compiled_survey,
                      "survey_nmpc": _run_compiled_thrust_survey}[name]
            return _apart_from_compile(runner(scenario, progress, world), compile_seconds(thread=True) - built)
        if engine == "compiled":
            raise InputError(f"the compiled loop does not apply to this scenario: {why}", scenario.source)
    return _apart_from_compile(_run_python(scenario, progress, native, world), compile_seconds(thread=True) - built)


def _apart_from_compile(res: RunResult, compile_s: float) -> RunResult:
    """The one-off build of compiled code on a cache miss, reported as ``compile_time_s`` and taken
    out of ``wall_time_s`` and ``real_time_factor`` (a first run would otherwise look 10× slower)."""
    m = res.metrics
    wall = max(m["wall_time_s"] - compile_s, 0.0)
    m.update(wall_time_s=wall, real_time_factor=m["duration_s"] / wall if wall > 0 else float("nan"),
             compile_time_s=compile_s)
    return res


def _run_compiled(s: Scenario, progress: bool, world=None) -> RunResult:
    from .compiled import RowLog, ThesisLoop

    wall0 = time.perf_counter()
    rng_plant = _rngs(s.seed)[0]
    ctrl_model = VesselModel(s.params, "thesis")
    plant_model = VesselModel(s.plant_params, s.plant.form)
    theta_true = _plant_theta(s, plant_model, rng_plant)
    dt = s.controller_dt
    # the same runtime objects as the Python engine; the compiled engine composes their Functions
    controller = _mrac(s, ctrl_model, native=False)
    guidance, _ = _guidance(s, ctrl_model, None)
    plant = Plant(plant_model, theta_true, np.concatenate([s.eta0, s.nu0]), s.plant_dt, dt, native=False)
    loop = ThesisLoop(guidance, controller, plant, s.plant.tau_max, dt, scenario=s)
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    settle = int(round(s.settle_time / dt))
    rowlog, n, stop = RowLog(loop.loop.n_row, loop.chunk, n_max), 0, n_max  # the library writes the rows there
    nth = ctrl_model.n_theta
    i_done = 12 + 6 + 6 + 6 + nth + 1 + 6
    loop0 = time.perf_counter()
    with mission_progress(s, guidance, progress) as shown:  # over the planned mission, not the duration bound
        while n < stop:
            rows = loop.run_chunk(rowlog.next())
            if s.stop_when_done:
                hit = np.flatnonzero(rows[:, i_done] > 0.5)
                if hit.size and stop == n_max:
                    stop = min(n_max, n + int(hit[0]) + settle + 1)
            n += rows.shape[0]
            shown(min(n, stop) * dt)
    loop_time = time.perf_counter() - loop0
    cols, _ = _columns(s, ctrl_model.theta_names, observer=False)
    segments, j = [], 0
    for name, width in (("x", 12), ("x_d", 6), ("u_d", 6), ("tau_X", 6), (f"theta_hat_{ctrl_model.theta_names[0]}", nth),
                        ("waypoint", 1), ("tau_cmd_X", 6)):
        segments.append((name, j, width))
        j += width
    log, last, finite = _log_from_chunks([rowlog.rows()], stop, cols, segments, dt)
    del rowlog  # the log is the one copy of the run's rows
    ci = {c: i for i, c in enumerate(cols)}
    log[:, ci["current_n"]:ci["tau_ext_Z"] + 1] = 0.0
    log[:, ci["solver_failed"]] = 0.0
    log[:, ci["mode"]] = MODES["mission"]  # nothing to supervise: true state, no sonar, no solver
    log[:, ci["saturated"]] = saturation_from_log(log, cols, s, None)
    reached = int(last[-1])
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(log, cols, len(s.guidance.waypoints), reached, wall)
    metrics.update({"solver_failures": 0, "sensor_dropouts": 0, "engine": "compiled", "loop_time_s": loop_time,
                    "diverged": not finite})
    _supervision_metrics(metrics, log, cols, Supervisor(s.supervisor or SupervisorConfig(), s.settle_time), s, dt)
    return RunResult(scenario=s, columns=cols, data=log, metrics=metrics, theta_hat=last[36:36 + nth].copy(),
                     theta_names=tuple(ctrl_model.theta_names),
                     extra={"theta_true": theta_true, "guidance": guidance, "coverage": None, "seabed": None,
                            "lines": None})


def _log_from_chunks(chunks, nrow: int, cols, segments, dt: float):
    """A compiled run's log, filled chunk by chunk from the engine's rows: no stacked copy of the rows
    beside it, and each chunk's columns gathered row-wise (cache-friendly) rather than column by column.

    Parameters
    ----------
    chunks : list of ndarray, each (m, n_row)
        The engine's rows in order; the first ``nrow`` of them are the run.
    nrow : int
    cols : list of str
        The log's columns (:func:`_columns`).
    segments : list of (str, int, int)
        (first log column, first row entry, width): log columns ``cols.index(name) + i`` are row entries
        ``start + i``.
    dt : float
        Controller period, s: ``t`` = k·dt.

    Returns
    -------
    log : ndarray, shape (nrow, len(cols))
        Every other column NaN (the caller sets its constants).
    last : ndarray, shape (n_row,)
        The run's last row (a copy).
    finite : bool
        Whether every entry of the run's rows is finite.
    """
    ci = {c: i for i, c in enumerate(cols)}
    copies, filled = [], np.zeros(len(cols), bool)  # (log column, row entry, width): slice copies, no gathers
    for name, j, w in segments:
        d = ci[name]
        if copies and copies[-1][0] + copies[-1][2] == d and copies[-1][1] + copies[-1][2] == j:
            copies[-1] = (copies[-1][0], copies[-1][1], copies[-1][2] + w)  # adjacent in both: one slice
        else:
            copies.append((d, j, w))
        filled[d:d + w] = True
    edges = np.flatnonzero(np.diff(np.concatenate([[1], filled.astype(int), [1]])))
    gaps = list(zip(edges[::2].tolist(), edges[1::2].tolist()))  # the NaN columns' [start, end) runs
    log = np.empty((nrow, len(cols)))
    a, finite, last = 0, True, None
    for rows in chunks:
        m = min(rows.shape[0], nrow - a)
        if m <= 0:
            break
        for d, j, w in copies:
            log[a:a + m, d:d + w] = rows[:m, j:j + w]
        for g0, g1 in gaps:
            log[a:a + m, g0:g1] = np.nan
        finite = finite and bool(np.isfinite(rows[:m]).all())
        last = rows[m - 1].copy()
        a += m
    log[:, 0] = np.arange(nrow) * dt
    return log, last, finite


class _FailureSchedule:
    """What the Python engine does at each failure, worked out before a run from the scenario's faults.

    The same rules in the same order as :func:`_run_python`: a thruster due at ``t_f`` fails at the first
    sample k with k·dt + 1e-9 ≥ t_f; a failure that takes sway (:func:`~rovctl.vessel.thrusters.sway_lost`
    of T: Minerva's lateral thruster, or any vessel's) switches the MRAC to its underactuated law and the
    guidance to the shadow ILOS; a failure that leaves a needed DOF without authority sets the supervisor's
    ``actuation_lost`` at that sample (``lost``: [(k, why)]). Held as change points — memory follows the
    number of faults, never the duration — and expanded per block of samples by :meth:`block`.
    """

    def __init__(self, L: "_Loop"):
        from ..guidance import IntegralLOSGuidance

        s, dt, chain = L.s, L.dt, L.act.chain
        names = list(chain.names)
        mask = chain.failed.astype(float)
        # sway lost by the failures (a property of T: vessel.thrusters.sway_lost), e.g. Minerva's lateral
        ilos_guidance = s.guidance is not None and s.guidance.type == "ilos"
        under = 1.0 if (ilos_guidance or sway_lost(chain.T, mask > 0.5)) else 0.0
        ilos_active = isinstance(L.guidance, IntegralLOSGuidance)
        switch = L.ilos is not None  # a shadow ILOS waits for a failure that takes sway
        self.points = [(0, mask.copy(), 0.0, under)]  # (first sample, failed mask, lateral, under)
        self.due: list = []  # (sample, thruster) of each failure after the start, in the Python engine's order
        self.lost_at: dict = {}
        self.lost: list = []
        self.lost_why: dict = {}
        checked = not L.act.generalised  # generalised actuation has no thrusters to lose

        def check(k, names):  # a needed DOF without authority: the supervisor's actuation_lost at sample k
            if not checked:
                return
            ok, which = needed_dofs_actuated(chain.T, mask > 0.5, not ilos_active)
            if not ok:
                why = f"thruster failure ({', '.join(names)}) leaves {', '.join(which)} without authority"
                self.lost.append((k, why))
                self.lost_at[k] = 1.0
                self.lost_why.setdefault(k, []).append(why)

        if L.failed0:  # failed from the start: one check of them all at t = 0
            check(0, L.failed0)
        lateral = 0.0
        for tf, name in L.pending_faults:
            k = max(0, int(math.ceil((tf - 1e-9) / dt)) - 1)
            while k * dt + 1e-9 < tf:
                k += 1
            self.due.append((k, name))
            mask[names.index(name)] = 1.0
            if sway_lost(chain.T, mask > 0.5):
                under = 1.0
                if switch:
                    lateral, ilos_active, switch = 1.0, True, False
            check(k, (name,))
            if self.points[-1][0] == k:
                self.points[-1] = (k, mask.copy(), lateral, under)
            else:
                self.points.append((k, mask.copy(), lateral, under))
        # the change points as arrays, for block()
        self._starts = np.array([p[0] for p in self.points])
        self._failed, self._lateral, self._under = (np.array([p[i] for p in self.points]) for i in (1, 2, 3))

    def block(self, k0: int, k1: int):
        """Samples k0 … k1 − 1: ``failed`` (m, n) 0/1, ``lateral`` (m,), ``under`` (m,), ``act_lost`` (m,)."""
        k = np.arange(k0, k1)
        idx = np.searchsorted(self._starts, k, side="right") - 1
        failed, lateral, under = self._failed[idx], self._lateral[idx], self._under[idx]
        act_lost = np.zeros(len(k))
        for j in self.lost_at:  # the samples at which a needed DOF lost its authority (a handful per run)
            if k0 <= j < k1:
                act_lost[j - k0] = 1.0
        return failed, lateral, under, act_lost


def _first_stop(rows, R, n, stop, done_at, dt, settle):
    """The Python engine's stops over a chunk of rows (samples n …), in its order per sample: the supervisor
    finished, the mission done (in mission mode) and ``settle`` s passed (None: never), divergence.
    Returns the new (stop, done_at): stop is the first sample not run (unchanged if none is due)."""
    m = min(rows.shape[0], stop - n)
    if m <= 0:
        return stop, done_at
    # most chunks hold none of it: the supervisor not finished, no divergence, the mission not done (or
    # done and not yet settled by the chunk's last sample)
    finished = rows[:m, R["finished"]][:, 0] > 0.5
    diverged = rows[:m, R["x_next_finite"]][:, 0] < 0.5
    if not (finished.any() or diverged.any()):
        if done_at is None:
            if not ((rows[:m, R["done"]][:, 0] > 0.5) & (rows[:m, R["mode"]][:, 0] < 0.5)).any():
                return stop, None
        elif settle is None or (n + m - 1) * dt - done_at < settle:
            return stop, done_at
    j = np.arange(m)
    t = (n + j) * dt
    if done_at is None:
        done = (rows[:m, R["done"]][:, 0] > 0.5) & (rows[:m, R["mode"]][:, 0] < 0.5)
        first = np.flatnonzero(done & ~(np.cumsum(finished) > 0))
        # done_at is set at sample j only if no earlier stop came first: checked below with the stop mask
    else:
        first = np.empty(0, int)
    done_j = int(first[0]) if first.size else None
    new_done = done_at if done_at is not None else (t[done_j] if done_j is not None else None)
    settled = np.zeros(m, bool)
    if new_done is not None and settle is not None:
        settled = t - new_done >= settle
        if done_at is None:
            settled &= j >= done_j
    hit = np.flatnonzero(finished | settled | diverged)
    if hit.size:
        jh = int(hit[0])
        # done_at only counts if it was reached at or before the stop sample
        if done_at is None and (done_j is None or done_j > jh):
            new_done = None
        return n + jh + 1, new_done
    return stop, new_done


def _run_compiled_survey(s: Scenario, progress: bool, world=None) -> RunResult:
    """A survey-family scenario on the compiled engine: the Python engine's objects, their Functions composed."""
    from .compiled import RowLog, SurveyLoop

    wall0 = time.perf_counter()
    L = _assemble(s, native=False, world=world)
    dt = L.dt
    loop = SurveyLoop(L)
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    faults = _FailureSchedule(L)
    U, R = loop.U, loop.R
    n_chunk = loop.chunk
    rowlog, n, stop, done_at = RowLog(R.size, n_chunk, n_max), 0, n_max, None  # the library writes the rows there
    settle = s.settle_time
    loop0 = time.perf_counter()
    with mission_progress(s, L.guidance, progress) as shown:  # over the planned mission, not the duration bound
        while n < stop:
            u = _survey_inputs(L, U, faults, n, n_chunk, n_max)
            rows = loop.run_chunk(u, rowlog.next())
            # the Python engine's stops, in its order: supervisor finished, mission done + settle, divergence
            stop, done_at = _first_stop(rows, R, n, stop, done_at, dt, settle if s.stop_when_done else None)
            n += n_chunk
            shown(min(n, stop) * dt)
    rows = rowlog.rows(stop)
    loop_time = time.perf_counter() - loop0
    theta_names = L.ctrl_model.theta_names
    return _survey_result(L, R, faults, rows, theta_names, loop_time, wall0, rows[-1, R["th_next"]].copy(), 0)


def _run_compiled_thrust_survey(s: Scenario, progress: bool, world=None) -> RunResult:
    """A survey flown by the NMPC: its solve in Python, everything around it in one compiled call per solve.

    The Python engine's loop (:func:`_run_python`) split at the controller: at each solve sample k (every
    ``thrust_every`` samples) the failures due by then are told to the controller (``set_failed``, and
    ``set_underactuated`` when sway is lost, as the Python engine does at the failure's sample — nothing else
    touches the controller in between), the unchanged controller is called with the true state and the
    reference that the compiled call returned, its output is commanded (:meth:`Actuation.command`: the log's
    τ_cmd = T u) and enters the next call (:meth:`rovctl.mission.compiled.ThrustSurveyLoop.advance`) with its
    ``info["failed"]`` — the supervisor's "solver" status from the next sample on (sample k itself saw the
    previous solve's).
    """
    from ..guidance.reference import reference_from_vector
    from .compiled import RowLog, ThrustSurveyLoop

    wall0 = time.perf_counter()
    L = _assemble(s, native=False, world=world)
    dt, m = L.dt, L.thrust_every
    loop = ThrustSurveyLoop(L)
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    faults = _FailureSchedule(L)
    controller, act = L.controller, L.act
    U, R = loop.U, loop.R
    i_out, i_solver = U["out"], U["solver"].start
    flags = [R[k].start for k in ("finished", "done", "mode", "x_next_finite")]
    due = list(faults.due)
    block = 400  # samples of inputs drawn at a time (the draws' order is the samples', whatever the block)
    buf, b0 = _survey_inputs(L, U, faults, 0, block, n_max), 0

    def inputs(k: int) -> np.ndarray:  # samples k … k + m: the call's and the next solve sample's
        nonlocal buf, b0
        while k + m + 1 > b0 + buf.shape[1]:
            more = _survey_inputs(L, U, faults, b0 + buf.shape[1], block, n_max)
            buf, b0 = np.hstack([buf[:, k - b0:], more]), k
        return buf[:, k - b0:k - b0 + m + 1].copy()

    rowlog, tau_cmd, solves = RowLog(R.size, m, n_max), [], []  # the library writes the rows in the log
    n, stop, done_at, solver_failures, failed_before = 0, n_max, None, 0, 0.0
    settle = s.settle_time if s.stop_when_done else None
    loop0 = time.perf_counter()
    with mission_progress(s, L.guidance, progress) as shown:  # over the planned mission, not the duration bound
        x_ctrl, ref = loop.start(inputs(0))
        while n < stop:
            while due and due[0][0] <= n:  # failures due by this solve, in the Python engine's calls
                name = due.pop(0)[1]
                act.fail(name)
                controller.set_failed(tuple(sorted(set(controller.failed) | {name})))
                if sway_lost(act.chain.T, act.chain.failed):
                    controller.set_underactuated(True)
            tc0 = time.perf_counter()
            out = controller.step(n * dt, x_ctrl, reference_from_vector(ref))
            act.command(out)
            t_compute = time.perf_counter() - tc0
            info = controller.info
            failed = bool(info.get("failed", False))
            solver_failures += int(failed)
            solves.append((info.get("solve_time_s", t_compute), float(failed)))
            tau_cmd.append(act.tau_cmd.copy())
            u = inputs(n)
            u[i_out] = np.asarray(out, float)[:, None]
            u[i_solver] = float(failed)
            u[i_solver, 0] = failed_before  # sample n's supervisor saw the previous solve
            failed_before = float(failed)
            rows, x_ctrl, ref = loop.advance(u, rowlog.next())
            # the Python engine's stops, in its order: supervisor finished, mission done + settle, divergence
            # (worked out by _first_stop once any of them is in sight: a few samples per call, ~0.25 ms of numpy)
            if done_at is not None or any(fin > 0.5 or (done > 0.5 and mode < 0.5) or ok < 0.5
                                          for fin, done, mode, ok in rows[:, flags].tolist()):
                stop, done_at = _first_stop(rows, R, n, stop, done_at, dt, settle)
            n += m
            shown(min(n, stop) * dt)
    rows = rowlog.rows(stop)
    loop_time = time.perf_counter() - loop0
    nrow = rows.shape[0]

    def fill(log, ci):  # held τ_cmd of each solve; the solve columns at solve samples only (NaN between)
        i = ci["tau_cmd_X"]
        log[:, i:i + 6] = np.repeat(np.asarray(tau_cmd), m, axis=0)[:nrow]
        j = ci["solve_time_s"]
        log[:, j:j + 2] = np.nan
        log[::m, j:j + 2] = np.asarray(solves)[:-(-nrow // m)]

    return _survey_result(L, R, faults, rows, (), loop_time, wall0, getattr(controller, "theta_hat", None),
                          solver_failures, fill)


def _run_compiled_mission(s: Scenario, progress: bool, world=None) -> RunResult:
    """A mission-family scenario on the compiled engine (:class:`rovctl.mission.compiled.MissionLoop`): the
    Python engine's objects, their Functions composed, the draws made chunk by chunk (:func:`_mission_inputs`)."""
    from .compiled import MissionLoop, RowLog

    wall0 = time.perf_counter()
    L = _assemble(s, native=False, world=world)
    dt = L.dt
    loop = MissionLoop(L)
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    faults = _FailureSchedule(L)  # no failures in this family: the saturated column's mask
    U, R = loop.U, loop.R
    n_chunk = loop.chunk
    rowlog, n, stop, done_at, dropouts = RowLog(R.size, n_chunk, n_max), 0, n_max, None, []
    settle = s.settle_time if s.stop_when_done else None
    loop0 = time.perf_counter()
    with mission_progress(s, L.guidance, progress) as shown:  # over the planned mission, not the duration bound
        while n < stop:
            u, dropped = _mission_inputs(L, U, n, n_chunk)
            rows = loop.run_chunk(u, rowlog.next())
            # the Python engine's stops, in its order: mission done + settle, divergence
            stop, done_at = _first_stop(rows, R, n, stop, done_at, dt, settle)
            dropouts.append(int(np.count_nonzero(dropped[:max(0, min(n_chunk, stop - n))])))
            n += n_chunk
            shown(min(n, stop) * dt)
    rows = rowlog.rows(stop)
    loop_time = time.perf_counter() - loop0
    nrow = rows.shape[0]
    theta_names = L.ctrl_model.theta_names
    if L.guidance.state.size:  # the guidance ends where the Python engine leaves it
        L.guidance.state = rows[-1, R["g_next"]].copy()
    cols, ci, log = _log_from_rows(s, rows, R, theta_names, dt)
    log[:, ci["solver_failed"]] = 0.0  # the MRAC never fails; solve_time_s (wall clock) is not kept
    log[:, ci["saturated"]] = saturation_from_log(log, cols, s, faults.block(0, nrow)[0])
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(log, cols, *_waypoint_counts(L.guidance), wall, None)
    metrics.update({"engine": "compiled", "loop_time_s": loop_time, "solver_failures": 0,
                    "sensor_dropouts": int(sum(dropouts)), "diverged": bool(rows[-1, R["x_next_finite"]][0] < 0.5)})
    _supervision_metrics(metrics, log, cols, L.supervisor, s, dt)
    return RunResult(scenario=s, columns=cols, data=log, metrics=metrics, theta_hat=rows[-1, R["th_next"]].copy(),
                     theta_names=tuple(theta_names),
                     extra={"coverage": None, "seabed": None, "lines": None, "theta_true": L.theta_true,
                            "guidance": L.guidance, "events": list(L.supervisor.events)})


def _mission_inputs(L: "_Loop", U, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The mission loop's inputs (layout ``U``) of samples n … n + m − 1, (U.size, m), and which of them start a
    sensor drop-out (m,): the sensors' process, the current's samples and the load cell's noise drawn by their
    objects in the Python engine's order (the sensors every sample, the load cell at each thrust instant)."""
    dt = L.dt
    k = np.arange(n, n + m)
    t = k * dt
    u = np.zeros((U.size, m))
    u[U["t"]] = t
    command = k % L.thrust_every == 0
    u[U["command"]] = command
    if L.current is not None:  # v_c(t + dt) of each sample, stepped by the current itself
        u[U["vc_next"]] = L.current.steps(dt, m)
    dropped = np.zeros(m)
    sensors = L.sensors
    if "fresh" in U or sensors.cfg.dropout_rate > 0:  # on the true state only the drop-out count is read
        fresh, noise, outlier, direction, dropped = sensors.draws(t)
        if "fresh" in U:
            u[U["fresh"]], u[U["noise"]], u[U["outlier"]], u[U["direction"]] = fresh, noise, outlier, direction
    if "ff_noise" in U:
        ff = L.feed_forward
        for j in np.flatnonzero(command).tolist():
            u[U["ff_noise"], j] = ff.draw()
    return u, dropped


def _survey_inputs(L: "_Loop", U, faults: "_FailureSchedule", n: int, m: int, n_max: int) -> np.ndarray:
    """The survey loop's inputs (layout ``U``) of samples n … n + m − 1, (U.size, m): the sonar's draws by ping
    and the current's samples drawn by their objects in the Python engine's order, the faults' schedule,
    the thrust instants (samples from ``n_max`` on, beyond the duration, draw no pings)."""
    s, dt, bottom = L.s, L.dt, L.bottom
    k = np.arange(n, n + m)
    t = k * dt
    u = np.zeros((U.size, m))
    inside = k < n_max
    u[U["t"]] = t
    ping = (k % bottom.every == 0) & inside
    u[U["ping"]] = ping
    u[U["outage"]] = s.faults.sonar_out(t)
    n_ping = int(np.count_nonzero(ping))
    if n_ping:
        noise, dropout = bottom.draw(n_ping)
        u[U["noise"].start:U["noise"].stop, ping] = noise.T
        u[U["dropout"].start:U["dropout"].stop, ping] = dropout.T
    if L.current is not None:  # v_c(t + dt) of each sample, stepped by the current itself
        u[U["vc_next"]] = L.current.steps(dt, m)
    failed, lateral, under, act_lost = faults.block(n, n + m)
    u[U["failed"]] = failed.T
    u[U["lateral"]] = lateral
    if "under" in U:  # the MRAC's underactuated law (a thrust controller is told in Python)
        u[U["under"]] = under
    u[U["act_lost"]] = np.where(inside, act_lost, 0.0)
    u[U["command"]] = (k % L.thrust_every == 0)
    return u


def _survey_result(L: "_Loop", R, faults: "_FailureSchedule", rows, theta_names, loop_time: float, wall0: float,
                   theta_hat, solver_failures: int, fill=None) -> RunResult:
    """A compiled survey's run from its rows (layout ``R``): the objects left where the Python engine leaves
    them, the supervisor's events decoded, the log, the metrics. ``fill(log, ci)`` writes the columns the
    rows do not hold (a thrust controller's τ_cmd and its solves; ``ci``: column indices by name)."""
    s, dt, bottom = L.s, L.dt, L.bottom
    lost = faults.lost
    nrow = rows.shape[0]
    # the objects end where the Python engine leaves them
    L.guidance.state = rows[-1, R["g_next"]].copy()
    if L.ilos is not None:
        L.ilos.state = rows[-1, R["gi_next"]].copy()
    guidance = L.ilos if (L.ilos is not None and faults.block(nrow - 1, nrow)[1][0] > 0.5) else L.guidance
    sup = L.supervisor
    pending_lost = list(lost)
    for j in np.flatnonzero(np.any(rows[:, R["events"]] != 0, axis=1) | np.isin(np.arange(nrow), [k for k, _ in lost])):
        while pending_lost and pending_lost[0][0] <= j:
            kl, why = pending_lost.pop(0)
            sup.fail_actuation(kl * dt, why)
        codes = rows[j, R["events"]]
        if np.any(codes != 0):
            sup.decode(j * dt, codes, rows[j, R["sv_next"]], int(rows[j, R["mode0"]][0]))
    sup.state = rows[-1, R["sv_next"]].copy()
    sup.finished = bool(rows[-1, R["finished"]][0] > 0.5)
    cols, ci, log = _log_from_rows(s, rows, R, theta_names, dt)
    log[:, ci["tau_ext_X"]:ci["tau_ext_Z"] + 1] = 0.0
    log[:, ci["solver_failed"]] = 0.0
    if fill is not None:
        fill(log, ci)
    log[:, ci["saturated"]] = saturation_from_log(log, cols, s, faults.block(0, nrow)[0])
    wall = time.perf_counter() - wall0
    coverage = coverage_from_log(log, cols, s, L.seabed)
    metrics = compute_metrics(log, cols, *_waypoint_counts(guidance), wall, coverage)
    metrics.update({"engine": "compiled", "loop_time_s": loop_time, "solver_failures": int(solver_failures),
                    "sensor_dropouts": L.sensors.n_dropouts,
                    "diverged": bool(rows[-1, R["x_next_finite"]][0] < 0.5)})
    metrics.update(sonar_metrics(np.concatenate(bottom.dropped), log.shape[0], bottom.every, bottom.sonar.n))
    _supervision_metrics(metrics, log, cols, sup, s, dt)
    return RunResult(scenario=s, columns=cols, data=log, metrics=metrics, theta_hat=theta_hat,
                     theta_names=tuple(theta_names),
                     extra={"coverage": coverage, "seabed": L.seabed, "lines": L.lines, "theta_true": L.theta_true,
                            "guidance": guidance, "events": list(sup.events)})


def _log_from_rows(s: Scenario, rows, R, theta_names, dt: float):
    """A compiled run's log from its rows (layout ``R``): (columns, their indices, log), every column the rows
    hold copied into the log's place for it (a thrust controller's rows have no θ̂ and no τ_cmd, a mission's
    no seabed or sonar columns), the rest NaN, ``t`` from the sample index."""
    cols, thr = _columns(s, theta_names, observer=False)
    ci = {c: i for i, c in enumerate(cols)}
    log = np.full((rows.shape[0], len(cols)), np.nan)
    log[:, 0] = np.arange(rows.shape[0]) * dt
    nt = len(thr)
    for col, seg, width in (("x", "x", 12), ("x_d", "eta_d", 6), ("u_d", "nu_d", 6), ("tau_X", "tau", 6),
                            (f"u_{thr[0]}", "u", nt), (f"rpm_{thr[0]}", "rpm", nt),
                            (f"theta_hat_{theta_names[0]}" if theta_names else None, "theta", len(theta_names)),
                            ("waypoint", "waypoint", 1), ("tau_cmd_X", "tau_cmd", 6), ("current_n", "vc", 2),
                            ("tau_ext_X", "tau_ext", 3), ("mode", "mode", 1),
                            ("seabed_depth", "seabed_depth", 1), ("altitude", "altitude", 1),
                            ("altitude_est", "altitude_est", 1), ("altitude_ref", "altitude_ref", 1),
                            ("cross_track", "cross_track", 1), ("on_line", "on_line", 1)):
        if seg in R:
            log[:, ci[col]:ci[col] + width] = rows[:, R[seg]]
    return cols, ci, log


def saturation_from_log(log, cols, s: Scenario, failed) -> np.ndarray:
    """The ``saturated`` column, per row, from the log: with thrusters, the share of working thrusters
    within 0.5 % of a force bound (``u_*`` against the bounds; ``failed`` (rows, n) 0/1); with generalised
    actuation, the share of DOFs whose commanded τ (``tau_cmd_*``) reaches ±tau_max. Both engines call it."""
    if s.plant.actuation == "generalised":
        i = cols.index("tau_cmd_X")
        return np.count_nonzero(np.abs(log[:, i:i + 6]) >= s.plant.tau_max, axis=1) / 6.0
    u_min, u_max = force_bounds(s.params)
    thr = s.params.thruster_names
    i = cols.index(f"u_{thr[0]}")
    u = log[:, i:i + len(thr)]
    at = (u >= u_max * 0.995) | (u <= u_min * 0.995)
    at &= ~np.asarray(failed, bool)
    return np.count_nonzero(at, axis=1) / len(thr)


def _columns(s: Scenario, theta_names, observer: bool):
    thr = s.params.thruster_names
    cols = (["t"] + list(STATE_NAMES) + [f"{n}_d" for n in ETA_NAMES] + [f"{n}_d" for n in NU_NAMES]
            + list(TAU_NAMES) + [f"u_{n}" for n in thr] + [f"rpm_{n}" for n in thr]
            + [f"theta_hat_{n}" for n in theta_names] + ["waypoint", "saturated"]
            + ["tau_cmd_" + n[4:] for n in TAU_NAMES]
            + ["current_n", "current_e", "tau_ext_X", "tau_ext_Y", "tau_ext_Z"]
            + ["solve_time_s", "solver_failed"])
    cols += ["mode"]
    if s.is_survey:
        cols += ["seabed_depth", "altitude", "altitude_est", "altitude_ref", "cross_track", "on_line"]
        if s.state_source != "true":
            cols += ["cross_track_est"]
    if observer:
        cols += [f"{n}_hat" for n in STATE_NAMES] + ["observer_rejected"]
    return cols, thr


@dataclass
class _Loop:
    """The runtime objects of one run, built once by :func:`_assemble` for either engine."""

    s: Any
    dt: Any
    rng_sensor: Any
    ctrl_model: Any
    plant_model: Any
    theta_true: Any
    plant: Any
    sensors: Any
    nav: Any
    chain: Any
    generalised: Any
    lines: Any
    bottom: Any
    guidance: Any
    ilos: Any
    seabed: Any
    failed0: Any
    allocator: Any
    controller: Any
    act: Any
    supervisor: Any
    pending_faults: Any
    thrust_every: Any
    current: Any
    tether: Any
    feed_forward: Any = None  # the load cell's tether feed-forward (controller.feed_forward = "tether")


def _assemble(s: Scenario, native: bool, world=None) -> _Loop:
    """Build every runtime object of a run from the scenario, the same for both engines (seeded streams,
    plant θ, guidance and its shadow ILOS, seabed, allocator, controller, actuation, supervisor, current);
    a survey's lines, guidance and seabed are ``world`` (:func:`_survey_world`) when given."""
    from ..control.allocation import make_allocator

    rng_plant, rng_sensor, rng_sonar, rng_env, rng_seabed = _rngs(s.seed)
    ctrl_model = VesselModel(s.params, "thesis")
    plant_model = VesselModel(s.plant_params, s.plant.form)
    theta_true = _plant_theta(s, plant_model, rng_plant)
    dt = s.controller_dt
    x0 = np.concatenate([s.eta0, s.nu0])
    plant = Plant(plant_model, theta_true, x0, s.plant_dt, dt, native=native)
    sensors = Sensors(s.sensors, rng_sensor, dt)
    nav = Navigation(s, sensors, ctrl_model, x0)
    chain = ThrusterChain(s.plant_params, mapping=s.faults.mapping(), time_constant=s.plant.thruster_time_constant)
    generalised = s.plant.actuation == "generalised"

    seabed = bottom = lines = None
    if s.is_survey:
        bottom = BottomFollowing(s, rng_sonar, max(1, int(round((s.sensors.sonar_dt or dt) / dt))),
                                 native=native)
        lines, guidance, ilos, seabed = world if world is not None else _survey_world(s)
    else:
        guidance, ilos = _guidance(s, ctrl_model, lines)

    failed0 = tuple(n for n, tf in s.faults.failures if tf <= 0.0)
    allocator = make_allocator(s.params, s.allocation, dt=s.thrust_dt)
    if not s.faults.failures:  # no thruster fails in this run: the allocation's closed forms for all working only
        allocator.without_failures()
    controller = _controller(s, ctrl_model, native, failed0, generalised)
    act = Actuation(s, allocator, chain, controller.outputs, native=native)
    if s.controller_type == "pid":  # the PID's anti-windup reads the allocation's shortfall
        controller.bind_actuation(act)
    supervisor = Supervisor(s.supervisor or SupervisorConfig(), s.settle_time, dt, native=native)
    for n in failed0:
        act.fail(n)
    sway_lost0 = sway_lost(chain.T, chain.failed)  # failed from the start, sway gone (Minerva's lateral)
    if sway_lost0 and ilos is not None:
        guidance, ilos = ilos, None
    if (s.guidance is not None and s.guidance.type == "ilos" or sway_lost0) and hasattr(
            controller, "set_underactuated"):
        controller.set_underactuated(True)
    pending_faults = sorted((tf, n) for n, tf in s.faults.failures if tf > 0.0)
    thrust_every = int(round(s.thrust_dt / dt))
    if s.controller_type == "nmpc":  # the NMPC's own sample time sets how often it is solved
        thrust_every = max(thrust_every, int(round(s.nmpc.dt / dt)))

    current = None
    if s.current is not None:
        from ..world.environment import Current

        current = Current(s.current, rng_env)
    tether = None
    if s.plant.umbilical == "moordyn":
        from ..world.umbilical import MoorDynUmbilical

        # The tether's floor is the [umbilical] table's flat water_depth (a campaign sets it to the survey
        # seabed's deepest point); its contact stiffness and damping are derived from the line and MoorDyn's
        # step so that a line lying on it is stable (docs/umbilical.md, "Seabed contact").
        tether = MoorDynUmbilical(s.umbilical, s.eta0, current=None if current is None else current.velocity)
    elif s.tether_force is not None:
        from ..world.tether_force import AppliedTetherForce

        # an applied pull at the attachment point, coupled every plant substep as MoorDyn is (both engines)
        tether = AppliedTetherForce(s.tether_force, s.eta0)
    feed_forward = None
    if s.feed_forward == "tether":
        from ..world.tether_force import TetherFeedForward, load_cell_rng

        feed_forward = TetherFeedForward(tether.attachment if s.tether_force is not None else s.umbilical.attachment,
                                         s.sensors.load_cell_noise_std, load_cell_rng(s.seed))
    return _Loop(s=s, dt=dt, rng_sensor=rng_sensor, ctrl_model=ctrl_model, plant_model=plant_model, theta_true=theta_true, plant=plant, sensors=sensors, nav=nav, chain=chain, generalised=generalised, lines=lines, bottom=bottom, guidance=guidance, ilos=ilos, seabed=seabed, failed0=failed0, allocator=allocator, controller=controller, act=act, supervisor=supervisor, pending_faults=pending_faults, thrust_every=thrust_every, current=current, tether=tether, feed_forward=feed_forward)


def _run_python(s: Scenario, progress: bool, native: bool, world=None) -> RunResult:
    """The multirate loop: runtime objects stepping in Python, each calling its law's Function."""
    wall0 = time.perf_counter()
    L = _assemble(s, native, world)
    faults = _FailureSchedule(L)  # for the saturated column, filled from the log after the run
    (dt, ctrl_model, theta_true, plant, sensors, nav, lines, bottom, guidance, ilos, seabed, controller, act,
     supervisor, pending_faults, thrust_every, current, tether) = (
        L.dt, L.ctrl_model, L.theta_true, L.plant, L.sensors, L.nav, L.lines, L.bottom, L.guidance, L.ilos,
        L.seabed, L.controller, L.act, L.supervisor, L.pending_faults, L.thrust_every, L.current, L.tether)
    theta_names = ctrl_model.theta_names if s.controller_type == "mrac" else ()
    cols, thr = _columns(s, theta_names, nav.observer is not None)
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    rec = Recorder(cols, n_max)
    v_c = np.zeros(3) if current is None else current.velocity
    tau_ext = np.zeros(6)
    tau_applied = np.zeros(6)
    done_since, solver_failures = None, 0
    solver_failed = False

    def coupled(h, x):  # the MoorDyn tether, stepped with every plant substep
        nonlocal tau_ext
        tau_ext = tether.step(h, x[:6], x[6:])
        return tau_ext

    bar = None
    if progress:
        from .progress import MissionBar

        bar = MissionBar(s, guidance)  # over the planned mission, not the duration bound
    k = 0
    loop0 = time.perf_counter()
    try:
        for k in range(n_max):
            t = k * dt
            x_true = plant.x
            while pending_faults and pending_faults[0][0] <= t + 1e-9:  # a thruster fails now
                name = pending_faults.pop(0)[1]
                act.fail(name)
                if hasattr(controller, "set_failed"):
                    controller.set_failed(tuple(sorted(set(getattr(controller, "failed", ())) | {name})))
                if sway_lost(act.chain.T, act.chain.failed):  # the schedule's rule, a property of T
                    guidance, ilos = (ilos, None) if ilos is not None else (guidance, None)
                    if hasattr(controller, "set_underactuated"):
                        controller.set_underactuated(True)
            for why in faults.lost_why.get(k, ()):  # the schedule's rule: a needed DOF without authority
                supervisor.fail_actuation(t, why)
            x_ctrl = nav.step(t, dt, x_true, tau_applied)
            z_ref = bottom.step(k, dt, seabed, x_true, x_ctrl) if bottom is not None else None

            # what the vehicle itself can see of its faults (never the truth)
            status = {"solver": solver_failed}
            if bottom is not None:
                status["altitude_lost"] = not bottom.valid
                if bottom.valid:
                    supervisor.seabed_seen(bottom.seabed_depth_est, bottom.altitude_est)
            if nav.observer is not None:
                status["observer"] = nav.observer.gated
            ref = None
            if supervisor.mode == MODES["mission"]:
                ref = guidance.step(t, dt, x_ctrl[:6], x_ctrl[6:], z_ref=z_ref)
                if ilos is not None:  # the shadow integral LOS, ready for a lateral failure
                    ilos.step(t, dt, x_ctrl[:6], x_ctrl[6:], z_ref=z_ref)
            ref = supervisor.step(t, dt, ref, x_ctrl, status)
            if ref is None:  # the supervisor resumes the mission at this sample
                for g in (guidance, ilos):
                    if g is not None:
                        g.resume(x_ctrl[:6])
                ref = guidance.step(t, dt, x_ctrl[:6], x_ctrl[6:], z_ref=z_ref)
                if ilos is not None:
                    ilos.step(t, dt, x_ctrl[:6], x_ctrl[6:], z_ref=z_ref)
            theta_used = getattr(controller, "theta_hat", None)  # the θ̂ that gives this row's τ
            tc0 = time.perf_counter()
            # MRAC steps every sample (its adaptation runs at the controller rate); a thrust
            # controller (NMPC) is solved only when a command is sent
            solve_now = controller.outputs == "tau" or k % thrust_every == 0
            if solve_now:
                if nav.observer is not None and s.controller_type == "nmpc":
                    # offset-free NMPC: the EKF's bias is the disturbance estimate (no second estimator)
                    controller.set_disturbance(nav.observer.bias_tau)
                out = controller.step(t, x_ctrl, ref)
            if k % thrust_every == 0:
                if L.feed_forward is None:
                    act.command(out)
                else:  # the load cell's reading of the tether's pull, cancelled (τ, or T_W⁺τ for thrust)
                    act.command(L.feed_forward.command(out, tether.tau_ext, "tau" if act.generalised else act.outputs,
                                                       act.chain.T, act.chain.failed))
            t_compute = time.perf_counter() - tc0
            tau_applied = act.step(dt)
            info = getattr(controller, "info", {})
            if solve_now and controller.outputs != "tau":
                solver_failed = bool(info.get("failed", False))
            solver_failures += int(bool(solve_now and info.get("failed")))

            _record(rec, k, t, x_true, ref, act, theta_used, v_c, tau_ext,
                    (info.get("solve_time_s", t_compute), float(bool(info.get("failed", False)))) if solve_now else None)
            rec.put(k, "mode", supervisor.mode)
            if seabed is not None:
                cross_true = guidance.cross_track(x_true[:6]) if ref.on_line else np.nan
                _record_survey(rec, k, s, seabed, bottom, x_true, ref, cross_true)
            if nav.observer is not None:
                rec.put(k, "x_hat", x_ctrl)
                rec.put(k, "observer_rejected", nav.observer.info.get("rejected", 0))

            if supervisor.finished:
                break
            if ref.done and supervisor.mode == MODES["mission"]:
                done_since = t if done_since is None else done_since
                if s.stop_when_done and t - done_since >= s.settle_time:
                    break
            # advance the environment and the plant to the next controller sample
            if current is not None:
                v_c = current.step(dt)
            plant.step(dt, tau_applied, v_c, coupled=coupled if tether is not None else None)
            if not np.all(np.isfinite(plant.x)):
                break
            if bar is not None and int((k + 1) * dt) > int(k * dt):
                bar.to((k + 1) * dt)
    finally:
        if bar is not None:
            bar.close(k * dt)
        if tether is not None:
            tether.close()
    data = rec.rows(k + 1)
    loop_time = time.perf_counter() - loop0
    data[:, cols.index("saturated")] = saturation_from_log(data, cols, s, faults.block(0, data.shape[0])[0])
    wall = time.perf_counter() - wall0
    coverage = coverage_from_log(data, cols, s, seabed) if seabed is not None else None
    metrics = compute_metrics(data, cols, *_waypoint_counts(guidance), wall, coverage)
    metrics.update({"engine": "python", "loop_time_s": loop_time, "solver_failures": solver_failures,
                    "sensor_dropouts": sensors.n_dropouts,
                    "diverged": bool(not np.all(np.isfinite(plant.x)))})
    if bottom is not None:
        metrics.update(sonar_metrics(np.concatenate(bottom.dropped) if bottom.dropped else np.zeros(0),
                                     data.shape[0], bottom.every, bottom.sonar.n))
    if nav.observer is not None:
        i, j = cols.index("x_hat"), cols.index("x")
        err = data[:, i:i + 12] - data[:, j:j + 12]
        err[:, 5] = wrap_angle(err[:, 5])
        metrics["observer_rms_error"] = {n: float(np.sqrt(np.nanmean(err[:, q] ** 2))) for q, n in enumerate(STATE_NAMES)}
    _supervision_metrics(metrics, data, cols, supervisor, s, dt)
    return RunResult(
        scenario=s,
        columns=cols,
        data=data,
        metrics=metrics,
        theta_hat=getattr(controller, "theta_hat", None),
        theta_names=tuple(theta_names),
        extra={"coverage": coverage, "seabed": seabed, "lines": lines, "theta_true": theta_true,
               "guidance": guidance, "events": list(supervisor.events)},
    )


def _survey_seabed(s: Scenario, guidance, ilos, rng_seabed):
    """The survey's seabed, its generated extent covering every planned path (see :func:`preflight`)."""
    from ..world.seabed import make_seabed

    pts = [np.asarray(s.eta0[:2], float)[None, :]]
    for g in (guidance, ilos):
        if g is not None and hasattr(g, "path_points"):
            pts.append(g.path_points())
    return make_seabed(s.seabed, s.survey, rng_seabed, path=np.vstack(pts))


def _guidance(s: Scenario, ctrl_model: VesselModel, lines):
    """The guidance object, and the shadow integral LOS that takes over if a failure takes sway
    (:func:`rovctl.vessel.thrusters.sway_lost`: Minerva's lateral thruster, or any vessel's)."""
    from ..guidance import make_guidance

    if s.excitation is not None:
        from ..studies.excitation import ExcitationReference

        return ExcitationReference(s.excitation, s.eta0, ctrl_model.J_inverse), None
    guidance = make_guidance(s.guidance, s.eta0, lines=lines)
    ilos = None
    in_order = [n for n, _ in sorted(s.faults.failures, key=lambda f: f[1])]
    if s.guidance.type == "los" and first_sway_loss(s.plant_params, in_order) is not None:
        import dataclasses

        # stepped from the start, so its line progress is current when it takes over
        ilos = make_guidance(dataclasses.replace(s.guidance, type="ilos"), s.eta0, lines=lines)
    return guidance, ilos


def _controller(s: Scenario, ctrl_model: VesselModel, native: bool, failed0, generalised: bool):
    if s.controller_type == "mrac":
        return _mrac(s, ctrl_model, native)
    if s.controller_type == "pid":
        return _pid(s, ctrl_model, native, failed0, generalised)
    from ..control.nmpc import NMPCController

    nmpc = NMPCController(ctrl_model, s.nmpc, failed=() if generalised else failed0,
                          theta=_controller_theta(s, ctrl_model), tau_max=s.plant.tau_max if generalised else None)
    return nmpc.prepare()  # compile before the clock starts: solve times are per sample only


def _record(rec: Recorder, k, t, x_true, ref, act: Actuation, theta_used, v_c, tau_ext, solve) -> None:
    """Row k: state, reference, applied and commanded force, thrusters, θ̂, environment, solver (one write
    of the contiguous columns ``t`` … ``tau_ext_Z``; ``saturated`` is filled from the log after the run)."""
    n = len(act.chain.names)
    u = act.chain.u if not act.generalised else np.full(n, np.nan)
    n_th = rec._i["waypoint"] - rec._i[f"rpm_{act.chain.names[0]}"] - n  # θ̂ columns of this run (MRAC only)
    th = theta_used if (theta_used is not None and n_th) else ()
    rec.put(k, "t", np.concatenate(([t], x_true, ref.eta_d, ref.nu_d, act.chain.tau(), u, act.chain.rpm, th,
                                    [ref.waypoint, np.nan], act.tau_cmd, v_c[:2], tau_ext[:3])))
    if solve is not None:
        rec.put(k, "solve_time_s", solve)


def _record_survey(rec: Recorder, k, s: Scenario, seabed, bottom: BottomFollowing, x_true, ref,
                   cross_true: float) -> None:
    """The survey columns of row k.

    ``altitude`` and ``cross_track`` are the truth (true pose, true seabed); ``altitude_est`` is the
    sonar estimate and ``cross_track_est`` the guidance's own figure, from the pose it was given.
    """
    out = bottom.outputs  # the bottom-following Function's truth: the true seabed under the true pose
    if out["on_grid_true"][0] > 0.5:
        rec.put(k, "seabed_depth", [out["seabed_depth_true"][0], out["altitude_true"][0], bottom.altitude_est])
    else:  # off the seabed map: nothing known (NaN), which off_map_fraction counts
        rec.put(k, "seabed_depth", [np.nan, np.nan, bottom.altitude_est])
    rec.put(k, "on_line", float(ref.on_line))
    if ref.on_line:
        rec.put(k, "altitude_ref", [s.survey.altitude, cross_true])
        if s.state_source != "true":
            rec.put(k, "cross_track_est", ref.cross_track)


#: how many rows ahead :func:`_moved_rows` compares every row with at once (a farther move is searched per drawn row)
_MOVED_LOOKAHEAD = 8


def _moved_rows(poses, step) -> np.ndarray:
    """Indices of the rows of ``poses`` (m, k) drawn by the rule "the first row with a finite last column,
    then each such row that differs from the last one drawn by more than ``step`` (k,) in some column"
    (``max_c |p_c − q_c| / step_c > 1``; a NaN elsewhere in a row makes it "not moved").

    The rule is sequential, so it is evaluated as a chain: every row is first compared at once with the
    :data:`_MOVED_LOOKAHEAD` rows after it (numpy, a pass per offset), which gives the next row drawn after
    it when that is within reach; the chain then follows those links from the first row, and only where a
    drawn row's next one is farther (the vehicle hovering) is it searched in growing windows. The same rows
    as a row-by-row loop (the same arithmetic): 0.014 s against 0.09 s for the default survey's 19 400 rows.
    """
    step = np.asarray(step, dtype=float)
    finite = np.flatnonzero(np.isfinite(poses[:, -1]))
    n = finite.size
    if n == 0:
        return np.zeros(0, int)
    q = poses[finite]
    qc = np.ascontiguousarray(q.T)  # by column: elementwise passes over contiguous rows are ≈ 15× a row-wise max
    reach = min(_MOVED_LOOKAHEAD, n - 1)
    link = np.full(n, -1)  # the first row within `reach` after each row that has moved from it; −1: none
    whole = np.isfinite(q).all(axis=1)  # a NaN in a row: "not moved", as np.max gives in the window search
    with np.errstate(invalid="ignore"):
        for d in range(reach, 0, -1):  # nearest last, so it overwrites
            moved = np.zeros(n - d, bool)
            for c, sc in enumerate(step.tolist()):
                moved |= np.abs(qc[c, d:] - qc[c, :-d]) / sc > 1.0
            moved &= whole[d:] & whole[:-d]
            link[:n - d][moved] = np.flatnonzero(moved) + d
    link = link.tolist()
    drawn, i = [0], 0
    while True:
        j = link[i]
        if j < 0:  # nothing within reach moved: search farther in growing windows
            a, width = i + reach + 1, 64
            while a < n:
                moved = np.max(np.abs(q[a:a + width] - q[i]) / step, axis=1) > 1.0
                if moved.any():
                    j = a + int(np.argmax(moved))
                    break
                a, width = a + width, 2 * width
            if j < 0:
                break
        drawn.append(j)
        i = j
    return finite[np.asarray(drawn, int)]


def coverage_from_log(data, cols, s: Scenario, seabed):
    """The camera coverage raster of a survey, drawn from the logged true poses and altitudes.

    The footprint (≈ 1.4 m × 1.8 m at 2 m) is re-drawn once the pose has moved by more than 5 cm or
    0.01 rad since the last one drawn: consecutive footprints then overlap by > 95 %, so the raster is
    the same as drawing every sample, at a fraction of the cost. Rows off the seabed map image nothing.
    Both engines call it on their log, after the loop.
    """
    from ..vessel.model import rotations

    coverage = s.survey.coverage_raster()
    i_x, i_alt = cols.index("x"), cols.index("altitude")
    poses = np.column_stack([data[:, i_x:i_x + 6], data[:, i_alt]])
    drawn = _moved_rows(poses, _COVERAGE_STEP)
    if drawn.size:
        P = poses[drawn]
        coverage.update_many(P[:, :6], P[:, 6], s.params.camera, seabed.gradient(P[:, 0], P[:, 1]),
                             R=rotations(P[:, 3:6]))
    return coverage


def run_file(path, out_dir=None, overrides=None, progress=False, plots=True, save_theta=None, warn=None) -> RunResult:
    """Load a scenario file, fly it, and (if ``out_dir``) write the run folder."""
    if out_dir is not None:
        check_output_dir(out_dir, "out_dir")
    if save_theta is not None:
        check_output_file(save_theta, "save_theta")
    sc = load_scenario(path, overrides=overrides)
    res = run(sc, progress=progress, warn=warn)
    if out_dir is not None:
        write_run(res, out_dir, plots=plots, save_theta=save_theta)
    return res


def run_sampled(scenario_path, overrides: dict, seed: int) -> dict:
    """One campaign run: the scenario with ``overrides`` merged and ``seed``; returns its metrics."""
    over = dict(overrides or {})
    over.setdefault("scenario", {})
    over["scenario"] = dict(over["scenario"], seed=int(seed))
    res = run(load_scenario(scenario_path, overrides=over), progress=False)
    # one row of results.csv: scalars only; the events list becomes a count (the reasons are kept)
    m = {k: v for k, v in res.metrics.items() if k != "events"}
    m["supervisor_events"] = len(res.metrics.get("events", ()))
    return m
