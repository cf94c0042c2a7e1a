"""The multirate closed loop: plant, sensors, guidance, controller, allocation, thrusters.

:func:`run` flies a :class:`~rovctl.scenario.Scenario` and returns a :class:`RunResult` (a labelled
time series, one row per controller sample, and the metrics); :func:`write_run` writes it as a run
folder (``scenario.toml``, ``timeseries.csv``, ``metrics.json``, ``plots/``).

Rates: the plant is integrated with the model's derived RK4 at ``plant_dt`` (all substeps of one
controller period in one compiled call), the controller runs every ``controller_dt``, thrust
commands are sent every ``thrust_dt`` and held, measurements arrive every ``sensors.dt``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .codegen import NativeFunction, compile_functions
from .errors import InputError
from .integrators import rk4_step
from .io import check_output_dir, check_output_file, dump_toml, write_csv, write_json, write_text
from .model import VesselModel
from .params import ETA_NAMES, NU_NAMES, STATE_NAMES, TAU_NAMES
from .scenario import Scenario, load_scenario, scenario_to_dict
from .supervisor import MODES, Supervisor, SupervisorConfig, needed_dofs_actuated
from .thrusters import ThrusterDynamics, force_bounds, force_to_rpm, rpm_to_force, thrust_configuration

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


class Plant:
    """The truth plant: the model (thesis or extended form) at its true θ, integrated with RK4.

    ``step(dt, tau, current, tau_ext=None) -> x`` advances one controller period (``dt`` must be
    the period the plant was built for) with τ held.
    """

    def __init__(self, model: VesselModel, theta, x0, plant_dt: float, period: float, native: bool = True):
        self.model = model
        self.theta = np.asarray(theta, float)
        self.x = np.asarray(x0, float).copy()
        self.plant_dt = plant_dt
        self.period = period
        self.n_sub = int(round(period / plant_dt))
        self._fn = rk4_step(model.dynamics_env, period, n_substeps=self.n_sub, name="plant_period")
        self._fn1 = rk4_step(model.dynamics_env, plant_dt, n_substeps=1, name="plant_substep")
        if native:
            so = compile_functions([self._fn, self._fn1], "rovctl_plant")
            self._call = NativeFunction(so, self._fn)
            self._call1 = NativeFunction(so, self._fn1)
            for f in (self._call, self._call1):
                f.set_input(2, self.theta)
        else:
            self._call = self._call1 = None
        self._zero6 = np.zeros(6)

    def step(self, dt: float, tau, current=None, tau_ext=None, coupled=None) -> np.ndarray:
        """Advance by one controller period.

        ``coupled``, if given, is called every plant substep as ``coupled(dt, x) -> tau_ext`` (a
        MoorDyn umbilical); otherwise ``tau_ext`` is held over the period.
        """
        cur = np.zeros(3) if current is None else current
        if coupled is None:
            ext = self._zero6 if tau_ext is None else tau_ext
            if self._call is not None:
                self.x = self._call.call_first(self.x, tau, self.theta, cur, ext).ravel().copy()
            else:
                self.x = np.array(self._fn(self.x, tau, self.theta, cur, ext)).ravel()
            return self.x
        for _ in range(self.n_sub):
            ext = coupled(self.plant_dt, self.x)
            if self._call1 is not None:
                self.x = self._call1.call_first(self.x, tau, self.theta, cur, ext).ravel().copy()
            else:
                self.x = np.array(self._fn1(self.x, tau, self.theta, cur, ext)).ravel()
        return self.x


class Sensors:
    """Navigation measurements at their own rate, with noise, drop-outs and outliers (seeded).

    ``step(t, x) -> (y, fresh)``: ``y`` (12,) holds the latest value of each measured state
    (frozen through a drop-out, NaN for states never measured); ``fresh`` (12,) bool marks the
    entries that arrived at this step (for an observer update).
    """

    def __init__(self, config, rng, controller_dt: float):
        self.cfg = config
        self.rng = rng
        self.dt = config.dt or controller_dt
        self.mask = config.measured_mask()
        self.std = config.std_vector()
        self.y = np.full(12, np.nan)
        self.next_t = 0.0
        self.dropout_until = -1.0
        self.n_dropouts = 0
        self.n_outliers = 0

    def step(self, t: float, x):
        """Measurements at time ``t`` of the true state ``x``: ``(y, fresh)``, see the class docstring."""
        fresh = np.zeros(12, dtype=bool)
        if t + 1e-9 < self.next_t:
            return self.y, fresh
        self.next_t += self.dt
        c = self.cfg
        if t < self.dropout_until:
            return self.y, fresh
        if c.dropout_rate > 0 and self.rng.random() < 1.0 - np.exp(-c.dropout_rate * self.dt):
            self.dropout_until = t + self.rng.uniform(*c.dropout_duration)
            self.n_dropouts += 1
            return self.y, fresh
        meas = np.asarray(x, float) + self.std * self.rng.standard_normal(12)
        if c.outlier_probability > 0 and self.rng.random() < c.outlier_probability:
            d = self.rng.standard_normal(2)
            meas[0:2] += c.outlier_size * d / max(np.linalg.norm(d), 1e-12)
            self.n_outliers += 1
        meas[5] = np.arctan2(np.sin(meas[5]), np.cos(meas[5])) if not np.isnan(meas[5]) else meas[5]
        self.y = np.where(self.mask, meas, np.nan)
        fresh[:] = self.mask
        return self.y, fresh


class ThrusterChain:
    """From commanded thruster forces to the forces the thrusters really produce.

    u_cmd → rpm = h·sign(u)√|u| with the *configured* coefficients (possibly another thruster's: the
    thesis bug), clipped to ±rpm_max → u = sign(n)(n/h)² with the thruster's *own* coefficients →
    failed thrusters give 0 → optional first-order lag.
    """

    def __init__(self, params, mapping=None, time_constant: float = 0.0):
        self.params = params
        self.mapping = mapping
        self.T = thrust_configuration(params)
        self.names = params.thruster_names
        self.failed = np.zeros(len(self.names), dtype=bool)
        n = len(self.names)
        tc = None if time_constant <= 0 else np.full(n, float(time_constant))
        self.dynamics = ThrusterDynamics(params, time_constant=tc)  # the model file's lags/rate limits otherwise
        self._lagged = self.dynamics.active
        self.u = np.zeros(len(self.names))
        self.rpm = np.zeros(len(self.names))
        self._target = np.zeros(len(self.names))

        self._tau_direct = None

    def fail(self, name: str) -> None:
        """Thruster ``name`` gives no force from now on."""
        self.failed[self.names.index(name)] = True

    def command_tau(self, tau) -> None:
        """Bypass the thrusters: the plant receives ``tau`` itself (generalised actuation)."""
        self._tau_direct = np.asarray(tau, float).copy()
        self.rpm = np.full(len(self.names), np.nan)
        self._target = np.full(len(self.names), np.nan)

    def command(self, u_cmd) -> None:
        """Send thruster force commands ``u_cmd`` (N): rpm through the configured mapping."""
        self.rpm = force_to_rpm(self.params, u_cmd, mapping=self.mapping, clip=True)
        self.rpm[self.failed] = 0.0
        self._target = rpm_to_force(self.params, self.rpm)

    def step(self, dt: float) -> np.ndarray:
        """Advance the thrusters by ``dt`` (lag, rate limit); returns the forces they produce, N."""
        if self._tau_direct is not None:
            return self.u
        if self._lagged:
            self.u = self.dynamics.step(dt, self._target)
        else:
            self.u = self._target.copy()
        self.u[self.failed] = 0.0
        return self.u

    def tau(self) -> np.ndarray:
        """The generalised force the plant receives now, τ = T u (or the direct τ)."""
        if self._tau_direct is not None:
            return self._tau_direct
        return self.T @ self.u


@dataclass
class RunResult:
    """A closed-loop run: the labelled time series and the metrics."""

    scenario: Scenario
    columns: list
    data: np.ndarray
    metrics: dict
    theta_hat: np.ndarray | None = None
    theta_names: tuple = ()
    extra: dict = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """One column of the time series by name."""
        return self.data[:, self.columns.index(name)]

    def frame(self):
        """The time series as a pandas DataFrame (pandas is optional)."""
        import pandas as pd

        return pd.DataFrame(self.data, columns=self.columns)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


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
    return ctrl_model.theta_from_dict(s.controller_theta) if s.controller_theta else None


def _mrac(s: Scenario, ctrl_model: VesselModel, native: bool):
    from .mrac import MRAC, load_theta_file

    if s.theta_hat_init_path:
        th0 = load_theta_file(s.theta_hat_init_path, ctrl_model)
    elif s.mrac.theta_hat_init == "nominal":
        th0 = _controller_theta(s, ctrl_model)
    else:
        th0 = None
    return MRAC(ctrl_model, s.mrac, s.controller_dt, theta_hat0=th0, native=native)


def preflight(s: Scenario) -> list[str]:
    """Check a scenario against its world before anything is computed.

    Raises :class:`InputError` (key ``initial.eta``) for a survey that starts at or below the true
    seabed, or off the seabed map; returns one-line warnings for a run whose truth will be partly
    unknown (a gridded seabed that does not cover the planned path).
    """
    if not s.is_survey:
        return []
    lines = s.survey.lines(s.params.camera)
    guidance, ilos = _guidance(s, None, lines)  # a survey flies guidance, never an excitation manoeuvre
    seabed = _survey_seabed(s, guidance, ilos, _rngs(s.seed)[4])
    x0, y0, z0 = (float(v) for v in s.eta0[:3])
    depth0 = float(seabed.depth(x0, y0))
    if not np.isfinite(depth0):
        raise InputError(f"the start ({x0:g}, {y0:g}) m is off the seabed map {_extent_text(seabed)}", s.source,
                         "initial.eta")
    if z0 >= depth0:
        raise InputError(f"the start depth {z0:g} m is at or below the seabed there ({depth0:.2f} m)", s.source,
                         "initial.eta")
    notes = []
    pts = np.vstack([g.path_points() for g in (guidance, ilos) if g is not None])
    off = ~np.asarray(seabed.contains(pts[:, 0], pts[:, 1]), bool)
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        notes.append(f"{s.source}: seabed: the planned path leaves the seabed map {_extent_text(seabed)} (first at "
                     f"({pts[i, 0]:.1f}, {pts[i, 1]:.1f}) m): the true altitude is unknown there and the run "
                     "cannot be complete")
    return notes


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
        (:mod:`rovctl.fastloop`; thesis-simulation scenarios only); ``"auto"`` uses it where it applies.
    warn : callable, optional
        Called with each one-line warning of :func:`preflight` before the run starts.

    Raises
    ------
    InputError
        From :func:`preflight`: a start below the seabed or off its map.
    """
    if engine not in ("auto", "python", "compiled"):
        raise InputError(f"unknown engine {engine!r} (auto, python, compiled)", key="engine")
    notes = preflight(scenario)
    if warn is not None:
        for note in notes:
            warn(note)
    if engine != "python" and native:
        from .fastloop import eligible

        ok, why = eligible(scenario)
        if ok:
            return _run_compiled(scenario, progress)
        if engine == "compiled":
            raise InputError(f"the compiled loop does not apply to this scenario: {why}", scenario.source)
    return _run_python(scenario, progress, native)


def _run_compiled(s: Scenario, progress: bool) -> RunResult:
    from .fastloop import CompiledLoop
    from .guidance import make_guidance

    wall0 = time.perf_counter()
    rng_plant = _rngs(s.seed)[0]
    ctrl_model = VesselModel(s.params, "thesis")
    plant_model = VesselModel(s.plant_params, s.plant.form)
    theta_true = _plant_theta(s, plant_model, rng_plant)
    controller = _mrac(s, ctrl_model, native=False)
    loop = CompiledLoop(s, controller, plant_model, theta_true)
    dt = s.controller_dt
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    settle = int(round(s.settle_time / dt))
    chunks, n, stop = [], 0, n_max
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(s.duration), unit="sim s", desc=s.name, leave=False)
    nth = ctrl_model.n_theta
    i_done = 12 + 6 + 6 + 6 + nth + 1 + 1 + 6
    try:
        while n < stop:
            rows = loop.run_chunk()
            chunks.append(rows)
            if s.stop_when_done:
                hit = np.flatnonzero(rows[:, i_done] > 0.5)
                if hit.size and stop == n_max:
                    stop = min(n_max, n + int(hit[0]) + settle + 1)
            n += rows.shape[0]
            if bar is not None:
                bar.update(min(n, stop) * dt - bar.n if min(n, stop) * dt > bar.n else 0)
    finally:
        if bar is not None:
            bar.close()
    rows = np.vstack(chunks)[:stop]
    cols, _ = _columns(s, ctrl_model.theta_names, observer=False)
    log = np.full((rows.shape[0], len(cols)), np.nan)
    ci = {c: i for i, c in enumerate(cols)}
    log[:, 0] = np.arange(rows.shape[0]) * dt
    j = 0
    for name, width in (("x", 12), ("x_d", 6), ("u_d", 6), ("tau_X", 6), (f"theta_hat_{ctrl_model.theta_names[0]}", nth),
                        ("waypoint", 1), ("saturated", 1), ("tau_cmd_X", 6)):
        log[:, ci[name]:ci[name] + width] = rows[:, j:j + width]
        j += width
    log[:, ci["current_n"]:ci["tau_ext_Z"] + 1] = 0.0
    log[:, ci["solver_failed"]] = 0.0
    log[:, ci["mode"]] = MODES["mission"]  # nothing to supervise: true state, no sonar, no solver
    reached = int(rows[-1, -1])
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(log, cols, len(s.guidance.waypoints), reached, wall)
    metrics.update({"solver_failures": 0, "sensor_dropouts": 0, "engine": "compiled",
                    "diverged": bool(not np.all(np.isfinite(rows)))})
    _supervision_metrics(metrics, log, cols, Supervisor(s.supervisor or SupervisorConfig(), s.settle_time), s, dt)
    guidance = make_guidance(s.guidance, s.eta0)
    return RunResult(scenario=s, columns=cols, data=log, metrics=metrics, theta_hat=rows[-1, 36:36 + nth],
                     theta_names=tuple(ctrl_model.theta_names),
                     extra={"theta_true": theta_true, "guidance": guidance, "coverage": None, "seabed": None,
                            "lines": None})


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


class Navigation:
    """What the controller sees: the true state, the held measurements, or the EKF's estimate.

    ``step(t, dt, x_true, tau_applied) -> x_ctrl`` (12,).
    """

    def __init__(self, s: Scenario, sensors: Sensors, ctrl_model: VesselModel, x0):
        self.source = s.state_source
        self.sensors = sensors
        self.observer = None
        if s.state_source == "observer":
            from .observer import ExtendedKalmanFilter

            self.observer = ExtendedKalmanFilter(ctrl_model, s.observer, s.controller_dt, x0,
                                                 measured=s.sensors.measured)

    def step(self, t: float, dt: float, x_true, tau_applied) -> np.ndarray:
        y, fresh = self.sensors.step(t, x_true)
        if self.source == "true":
            return x_true
        if self.source == "measured":
            return np.nan_to_num(y, nan=0.0)  # thesis §5.2: unmeasured states are simply not there
        return self.observer.step(dt, tau_applied, np.where(fresh, y, np.nan))


class BottomFollowing:
    """Sonar pings, the seabed plane estimate and the depth reference of a survey.

    ``step(k, dt, x_true, x_ctrl) -> z_ref``: the sonars ping every ``sonar_every`` samples from the
    true pose; the estimate uses the controller's pose; the follower steps every sample.
    """

    def __init__(self, s: Scenario, rng_sonar, sonar_every: int):
        from .sonar import BottomFollower, SonarArray

        self.sonar = SonarArray(s.params.sonars, s.sensors.sonar_noise_std, s.sensors.sonar_dropout_probability,
                                rng_sonar)
        self.follower = BottomFollower(s.survey.altitude, s.bottom_following["look_ahead_time"],
                                       s.bottom_following["filter_time_constant"])
        self.every = sonar_every
        self.outage = s.faults.sonar_out
        self.estimate = None  # the last valid plane estimate
        self._last = None
        self.altitude_est = np.nan
        self.valid = False  # whether the latest ping gave a valid seabed estimate
        self.seabed_depth_est = np.nan  # its seabed depth under the vehicle, m

    def step(self, k: int, dt: float, seabed, x_true, x_ctrl) -> float:
        if k % self.every == 0:
            ranges = self.sonar.measure(x_true[:6], seabed)
            if self.outage(k * dt):  # every beam silent (the noise streams advance as usual)
                ranges = np.full_like(ranges, np.nan)
            self._last = self.sonar.estimate(x_ctrl[:6], ranges, prior=self.estimate)
            self.valid = bool(self._last.valid)
            if self._last.valid:
                self.estimate = self._last
                self.altitude_est = self._last.altitude
                self.seabed_depth_est = self._last.seabed_depth
        z_ref, _ = self.follower.step(dt, x_ctrl[:6], x_ctrl[6:], self._last)
        return z_ref


class Actuation:
    """From the controller's output to the force the plant receives.

    A τ controller (MRAC) is allocated to the thrusters (or, with generalised actuation, its τ is
    clipped per DOF and applied directly); a thrust controller (NMPC) commands the thrusters.
    ``command(out)`` at thrust instants, ``step(dt) -> tau_applied`` every sample.
    """

    def __init__(self, s: Scenario, allocator, chain: ThrusterChain, outputs: str):
        self.allocator, self.chain, self.outputs = allocator, chain, outputs
        self.generalised = s.plant.actuation == "generalised"
        self.tau_max = s.plant.tau_max
        self.u_cmd = np.zeros(len(chain.names))
        self.tau_cmd = np.zeros(6)
        self.u_min, self.u_max = force_bounds(s.params)

    def fail(self, name: str) -> None:
        self.chain.fail(name)
        self.allocator.set_failed(tuple(sorted(set(self.allocator.failed) | {name})))

    def command(self, out) -> None:
        if self.generalised:
            self.tau_cmd = out
            self.chain.command_tau(np.clip(out, -self.tau_max, self.tau_max))
            return
        if self.outputs == "tau":
            self.tau_cmd = out
            self.u_cmd = self.allocator.allocate(out, u_prev=self.u_cmd).u
        else:
            self.u_cmd = out
            self.tau_cmd = self.chain.T @ out
        self.chain.command(self.u_cmd)

    def step(self, dt: float) -> np.ndarray:
        self.chain.step(dt)
        return self.chain.tau()

    def saturation(self) -> float:
        """Share of the actuators at a bound now (thrusters, or DOFs under generalised actuation)."""
        if self.generalised:
            return float(np.count_nonzero(np.abs(self.tau_cmd) >= self.tau_max)) / 6.0
        u = self.chain.u
        at = (u >= self.u_max * 0.995) | (u <= self.u_min * 0.995)
        at[self.chain.failed] = False
        return float(np.count_nonzero(at)) / len(u)


class Recorder:
    """The run's labelled time series: one row per controller sample (see :func:`_columns`).

    The table grows as the run goes (doubling from :attr:`CHUNK` rows, at most ``n_max``), so its
    memory follows the simulated time, never the scenario's ``duration`` bound: a survey that ends
    after 2000 s needs the same memory with ``duration = 1e6``.
    """

    CHUNK = 4096

    def __init__(self, columns, n_max: int):
        self.columns = columns
        self.n_max = int(n_max)
        self.data = np.full((min(self.n_max, self.CHUNK), len(columns)), np.nan)
        self._i = {c: i for i, c in enumerate(columns)}

    def _grow(self, k: int) -> None:
        n = min(self.n_max, max(2 * self.data.shape[0], k + 1))
        more = np.full((n - self.data.shape[0], self.data.shape[1]), np.nan)
        self.data = np.vstack([self.data, more])

    def put(self, k: int, first: str, values) -> None:
        """Write ``values`` into row k from column ``first`` on."""
        if k >= self.data.shape[0]:
            self._grow(k)
        j = self._i[first]
        v = np.atleast_1d(values)
        self.data[k, j:j + v.size] = v

    def rows(self, n: int) -> np.ndarray:
        return self.data[:n]


def _run_python(s: Scenario, progress: bool, native: bool) -> RunResult:
    """The multirate loop: runtime objects stepping in Python, each inner piece compiled."""
    from .allocation import make_allocator

    wall0 = time.perf_counter()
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

    seabed = bottom = coverage = lines = None
    if s.is_survey:
        lines = s.survey.lines(s.params.camera)  # planned at the camera's height, with run-in
        bottom = BottomFollowing(s, rng_sonar, max(1, int(round((s.sensors.sonar_dt or dt) / dt))))
        coverage = s.survey.coverage_raster()
    guidance, ilos = _guidance(s, ctrl_model, lines)
    if s.is_survey:
        seabed = _survey_seabed(s, guidance, ilos, rng_seabed)

    failed0 = tuple(n for n, tf in s.faults.failures if tf <= 0.0)
    allocator = make_allocator(s.params, s.allocation, dt=s.thrust_dt)
    controller = _controller(s, ctrl_model, native, failed0, generalised)
    act = Actuation(s, allocator, chain, controller.outputs)
    supervisor = Supervisor(s.supervisor or SupervisorConfig(), s.settle_time)
    for n in failed0:
        act.fail(n)
    if "lateral" in failed0 and ilos is not None:
        guidance, ilos = ilos, None
    if (s.guidance is not None and s.guidance.type == "ilos" or "lateral" in failed0) and hasattr(
            controller, "set_underactuated"):
        controller.set_underactuated(True)
    if failed0:
        _check_actuation(supervisor, 0.0, act, guidance, failed0)
    pending_faults = sorted((tf, n) for n, tf in s.faults.failures if tf > 0.0)
    thrust_every = int(round(s.thrust_dt / dt))
    if s.controller_type == "nmpc":  # the NMPC's own sample time sets how often it is solved
        thrust_every = max(thrust_every, int(round(s.nmpc.dt / dt)))

    current = None
    if s.current is not None:
        from .environment import Current

        current = Current(s.current, rng_env)
    tether = None
    if s.plant.umbilical == "moordyn":
        from .umbilical import MoorDynUmbilical

        # The tether's floor is the [umbilical] table's water_depth (default 1000 m), not the survey's
        # seabed: a 150 m line lying on a 30 m seabed needs a far smaller MoorDyn step for the contact
        # to stay stable (it diverged at 1e-3 s); see docs/umbilical.md.
        tether = MoorDynUmbilical(s.umbilical, s.eta0, current=None if current is None else current.velocity)

    theta_names = ctrl_model.theta_names if s.controller_type == "mrac" else ()
    cols, thr = _columns(s, theta_names, nav.observer is not None)
    n_max = int(np.floor(s.duration / dt + 1e-9)) + 1
    rec = Recorder(cols, n_max)
    v_c = np.zeros(3) if current is None else current.velocity
    tau_ext = np.zeros(6)
    tau_applied = np.zeros(6)
    done_since, solver_failures, cov_pose = None, 0, None
    solver_failed = False
    floor_fault = False

    def coupled(h, x):  # the MoorDyn tether, stepped with every plant substep
        nonlocal tau_ext
        tau_ext = tether.step(h, x[:6], x[6:])
        return tau_ext

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(s.duration), unit="sim s", desc=s.name, leave=False)
    k = 0
    try:
        for k in range(n_max):
            t = k * dt
            x_true = plant.x
            while pending_faults and pending_faults[0][0] <= t + 1e-9:  # a thruster fails now
                name = pending_faults.pop(0)[1]
                act.fail(name)
                if hasattr(controller, "set_failed"):
                    controller.set_failed(tuple(sorted(set(getattr(controller, "failed", ())) | {name})))
                if name == "lateral":
                    guidance, ilos = (ilos, None) if ilos is not None else (guidance, None)
                    if hasattr(controller, "set_underactuated"):
                        controller.set_underactuated(True)
                _check_actuation(supervisor, t, act, guidance, (name,))
            x_ctrl = nav.step(t, dt, x_true, tau_applied)
            z_ref = bottom.step(k, dt, seabed, x_true, x_ctrl) if bottom is not None else None

            # what the vehicle itself can see of its faults (never the truth)
            status = {"solver": solver_failed}
            if bottom is not None:
                status["altitude_lost"] = not bottom.valid
                if bottom.valid:
                    supervisor.seabed_seen(bottom.seabed_depth_est)
                    floor = supervisor.cfg.min_altitude + (supervisor.cfg.floor_hysteresis if floor_fault else 0.0)
                    floor_fault = bool(bottom.altitude_est < floor)
                status["altitude_floor"] = floor_fault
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
                out = controller.step(t, x_ctrl, ref)
            if k % thrust_every == 0:
                act.command(out)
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
                cov_pose = _record_survey(rec, k, s, seabed, coverage, bottom, x_true, ref, cross_true, cov_pose)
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
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if tether is not None:
            tether.close()
    data = rec.rows(k + 1)
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(data, cols, *_waypoint_counts(guidance), wall, coverage)
    metrics.update({"engine": "python", "solver_failures": solver_failures, "sensor_dropouts": sensors.n_dropouts,
                    "diverged": bool(not np.all(np.isfinite(plant.x)))})
    if nav.observer is not None:
        i, j = cols.index("x_hat"), cols.index("x")
        err = data[:, i:i + 12] - data[:, j:j + 12]
        err[:, 5] = _wrap(err[:, 5])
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


def _check_actuation(supervisor: Supervisor, t: float, act: "Actuation", guidance, names) -> None:
    """Tell the supervisor when the thrusters left cannot give a DOF the mission needs."""
    if act.generalised:
        return
    from .guidance import IntegralLOSGuidance

    ok, lost = needed_dofs_actuated(act.chain.T, act.chain.failed, not isinstance(guidance, IntegralLOSGuidance))
    if not ok:
        supervisor.fail_actuation(t, f"thruster failure ({', '.join(names)}) leaves {', '.join(lost)} without "
                                     "authority")


def _survey_seabed(s: Scenario, guidance, ilos, rng_seabed):
    """The survey's seabed, its generated extent covering every planned path (see :func:`preflight`)."""
    from .seabed import make_seabed

    pts = [np.asarray(s.eta0[:2], float)[None, :]]
    for g in (guidance, ilos):
        if g is not None and hasattr(g, "path_points"):
            pts.append(g.path_points())
    return make_seabed(s.seabed, s.survey, rng_seabed, path=np.vstack(pts))


def _supervision_metrics(metrics: dict, data, cols, supervisor: Supervisor, s: Scenario, dt: float) -> None:
    """Events, the time in the safe state, and whether the mission did its job (and why not)."""
    mode = data[:, cols.index("mode")]
    metrics["safe_time_s"] = float(np.count_nonzero(mode == MODES["safe"]) * dt)
    metrics["aborted"] = supervisor.abort_reason is not None
    metrics["abort_reason"] = supervisor.abort_reason or ""  # "": not aborted (never a null in the figures)
    metrics["events"] = list(supervisor.events)
    reasons = []
    if supervisor.abort_reason is not None:
        reasons.append(f"aborted ({supervisor.abort_reason})")
    if metrics.get("diverged"):
        reasons.append("the plant diverged")
    base = metrics["mission_complete"]
    if s.excitation is not None:  # a manoeuvre without waypoints: done when flown to its end
        base = metrics["duration_s"] >= s.duration - 1.5 * dt
        if not base:
            reasons.append(f"the manoeuvre ended at {metrics['duration_s']:.1f} s of {s.duration:g} s")
    elif metrics["waypoints_total"] and metrics["waypoints_reached"] < metrics["waypoints_total"]:
        what = "lines" if s.is_survey else "waypoints"
        reasons.append(f"{metrics['waypoints_reached']}/{metrics['waypoints_total']} {what} flown")
    elif not base:
        reasons.append("no mission to complete (no waypoints or lines)")
    if s.is_survey:
        target = (s.supervisor or SupervisorConfig()).coverage_target
        cov = metrics.get("coverage_fraction")
        if cov is None or not np.isfinite(cov):
            reasons.append("coverage unknown")
        elif cov < target:
            reasons.append(f"coverage {cov:.2%} below the {target:.0%} target")
        if metrics.get("off_map_fraction", 0.0) > 0:
            reasons.append(f"off the seabed map for {metrics['off_map_fraction']:.1%} of the run (true altitude "
                           "unknown there)")
        low = metrics.get("min_altitude_all_m")
        if low is not None and np.isfinite(low) and low < 0.0:
            reasons.append(f"hit the seabed (true altitude {low:.2f} m)")
    metrics["mission_complete"] = bool(base and not reasons)
    metrics["incomplete_reason"] = "; ".join(reasons)  # "": complete


def _guidance(s: Scenario, ctrl_model: VesselModel, lines):
    """The guidance object, and the shadow integral LOS that takes over if the lateral thruster fails."""
    from .guidance import make_guidance

    if s.excitation is not None:
        from .excitation import ExcitationReference

        return ExcitationReference(s.excitation, s.eta0, ctrl_model.J_inverse), None
    guidance = make_guidance(s.guidance, s.eta0, lines=lines)
    ilos = None
    if s.guidance.type == "los" and any(n == "lateral" for n, _ in s.faults.failures):
        import dataclasses

        # stepped from the start, so its line progress is current when it takes over
        ilos = make_guidance(dataclasses.replace(s.guidance, type="ilos"), s.eta0, lines=lines)
    return guidance, ilos


def _controller(s: Scenario, ctrl_model: VesselModel, native: bool, failed0, generalised: bool):
    if s.controller_type == "mrac":
        return _mrac(s, ctrl_model, native)
    from .nmpc import NMPCController

    nmpc = NMPCController(ctrl_model, s.nmpc, failed=() if generalised else failed0,
                          theta=_controller_theta(s, ctrl_model), tau_max=s.plant.tau_max if generalised else None)
    return nmpc.prepare()  # compile before the clock starts: solve times are per sample only


def _record(rec: Recorder, k, t, x_true, ref, act: Actuation, theta_used, v_c, tau_ext, solve) -> None:
    """Row k: state, reference, applied and commanded force, thrusters, θ̂, environment, solver."""
    rec.put(k, "t", t)
    rec.put(k, "x", x_true)
    rec.put(k, "x_d", ref.eta_d)
    rec.put(k, "u_d", ref.nu_d)
    rec.put(k, "tau_X", act.chain.tau())
    if not act.generalised:
        rec.put(k, f"u_{act.chain.names[0]}", act.chain.u)
    rec.put(k, f"rpm_{act.chain.names[0]}", act.chain.rpm)
    if theta_used is not None:
        rec.put(k, rec.columns[rec.columns.index("waypoint") - len(theta_used)], theta_used)
    rec.put(k, "waypoint", ref.waypoint)
    rec.put(k, "saturated", act.saturation())
    rec.put(k, "tau_cmd_X", act.tau_cmd)
    rec.put(k, "current_n", v_c[:2])
    rec.put(k, "tau_ext_X", tau_ext[:3])
    if solve is not None:
        rec.put(k, "solve_time_s", solve)


def _record_survey(rec: Recorder, k, s: Scenario, seabed, coverage, bottom: BottomFollowing, x_true, ref,
                   cross_true: float, cov_pose):
    """The survey columns of row k, and the camera coverage; returns the pose of the last footprint.

    ``altitude`` and ``cross_track`` are the truth (true pose, true seabed); ``altitude_est`` is the
    sonar estimate and ``cross_track_est`` the guidance's own figure, from the pose it was given.
    """
    depth_true = float(seabed.depth(x_true[0], x_true[1]))
    alt_true = depth_true - x_true[2]
    rec.put(k, "seabed_depth", [depth_true, alt_true, bottom.altitude_est])
    rec.put(k, "on_line", float(ref.on_line))
    if ref.on_line:
        rec.put(k, "altitude_ref", [s.survey.altitude, cross_true])
        if s.state_source != "true":
            rec.put(k, "cross_track_est", ref.cross_track)
    if not np.isfinite(alt_true):  # off the seabed map: nothing to image, and nothing known
        return cov_pose
    # The camera footprint (≈ 1.4 m × 1.8 m at 2 m) is re-drawn once the pose has moved by more than
    # 5 cm or 0.01 rad: consecutive footprints then overlap by > 95 %, so the raster is the same as
    # drawing every sample, at a fraction of the cost.
    pose = np.append(x_true[:6], alt_true)
    if cov_pose is None or np.max(np.abs(pose - cov_pose) / _COVERAGE_STEP) > 1.0:
        coverage.update(x_true[:6], alt_true, s.params.camera, seabed.gradient(x_true[0], x_true[1]))
        return pose
    return cov_pose


def _waypoint_counts(guidance) -> tuple[int, int]:
    if hasattr(guidance, "waypoints_reached") and hasattr(guidance, "waypoints"):
        return len(guidance.waypoints), int(guidance.waypoints_reached)
    if hasattr(guidance, "lines_completed"):
        return len(guidance.lines), int(guidance.lines_completed)
    return 0, 0


def compute_metrics(data, cols, waypoints_total: int, waypoints_reached: int, wall_time, coverage=None) -> dict:
    """The run's figures of merit (see the README, "Outputs")."""
    ci = {c: i for i, c in enumerate(cols)}
    t = data[:, 0]
    p = data[:, ci["x"]:ci["x"] + 3]
    p_d = data[:, ci["x_d"]:ci["x_d"] + 3]
    e_pos = np.linalg.norm(p - p_d, axis=1)
    e_psi = _wrap(data[:, ci["psi"]] - data[:, ci["psi_d"]])
    total, reached = int(waypoints_total), int(waypoints_reached)
    m = {
        "waypoints_total": total,
        "waypoints_reached": reached,
        "mission_complete": bool(total > 0 and reached >= total),
        "duration_s": float(t[-1]) if len(t) else 0.0,
        "rms_position_error_m": float(np.sqrt(np.mean(e_pos ** 2))),
        "max_position_error_m": float(np.max(e_pos)),
        "rms_heading_error_rad": float(np.sqrt(np.mean(e_psi ** 2))),
        "max_heading_error_rad": float(np.max(np.abs(e_psi))),
        "saturation_fraction": float(np.mean(data[:, ci["saturated"]] > 0)),
        "at_bound_fraction": float(np.mean(data[:, ci["saturated"]])),
        "wall_time_s": float(wall_time),
        "real_time_factor": float(t[-1] / wall_time) if wall_time > 0 and len(t) else float("nan"),
    }
    st = data[:, ci["solve_time_s"]]
    if np.any(np.isfinite(st)):
        fin = st[np.isfinite(st)]
        m["solve_time_median_ms"] = float(np.median(fin) * 1e3)
        m["solve_time_p95_ms"] = float(np.percentile(fin, 95) * 1e3)
        m["solve_time_max_ms"] = float(np.max(fin) * 1e3)
    if "altitude" in ci:
        # every figure from the truth: true pose against the true seabed; where the vehicle is off the
        # seabed map the true altitude is unknown, which off_map_fraction reports (and the run's
        # verdict counts), rather than a NaN or a null in the figures
        on = data[:, ci["on_line"]] > 0.5
        alt, alt_ref, xt = data[:, ci["altitude"]], data[:, ci["altitude_ref"]], data[:, ci["cross_track"]]
        known = np.isfinite(alt)
        m["off_map_fraction"] = float(np.mean(~known)) if len(alt) else 0.0
        on_known = on & known
        if np.any(on_known):
            m["altitude_rms_error_m"] = float(np.sqrt(np.mean((alt[on_known] - alt_ref[on_known]) ** 2)))
            m["min_altitude_m"] = float(np.min(alt[on_known]))
        else:
            m["altitude_rms_error_m"] = m["min_altitude_m"] = None
        if np.any(on):
            m["cross_track_rms_m"] = float(np.sqrt(np.mean(xt[on] ** 2)))
            m["cross_track_max_m"] = float(np.max(np.abs(xt[on])))
        else:
            m["cross_track_rms_m"] = m["cross_track_max_m"] = None
        if "cross_track_est" in ci and np.any(on):
            xe = data[on, ci["cross_track_est"]]
            m["cross_track_rms_est_m"] = float(np.sqrt(np.mean(xe ** 2)))
        m["min_altitude_all_m"] = float(np.min(alt[known])) if np.any(known) else None
        m["on_line_fraction"] = float(np.mean(on))
        m["coverage_fraction"] = float(coverage.fraction()) if coverage is not None else None
    return m


def write_run(result: RunResult, out_dir, plots: bool = True, save_theta=None) -> Path:
    """Write a run folder: ``scenario.toml``, ``timeseries.csv``, ``metrics.json``, ``events.csv``,
    ``plots/`` (and ``save_theta``).

    Everything is written to a staging folder beside ``out_dir`` first and moved into place only when
    all of it is written, each file by an atomic rename: a failure at any point (a plot, a full disk)
    leaves ``out_dir`` as it was, and an earlier run's files are replaced, never half-written.
    """
    final = Path(out_dir)
    final.parent.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix=f".{final.name}.staging-", dir=final.parent))
    theta_stage = None if save_theta is None else out / ".save_theta.toml"
    try:
        _write_run_files(result, out, plots, theta_stage)
        final.mkdir(exist_ok=True)
        staged = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
        # an earlier run's artefacts that this run does not write (its plots, its events) would mix
        # two runs in one folder: they go; anything else a user put there stays
        for old in [*(final / n for n in _RUN_FILES), *(final / "plots").glob("*.png")]:
            if old.is_file() and not old.is_symlink() and old.relative_to(final) not in staged:
                old.unlink()
        for src in sorted(out.rglob("*")):
            if src.is_file() and src != theta_stage:
                dst = final / src.relative_to(out)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
        if theta_stage is not None and theta_stage.is_file():
            Path(save_theta).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(theta_stage), str(save_theta))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return final


#: the files of a run folder (besides plots/*.png)
_RUN_FILES = ("scenario.toml", "timeseries.csv", "metrics.json", "events.csv", "plant_theta.toml")


def _write_run_files(result: RunResult, out: Path, plots: bool, save_theta) -> None:
    write_text(out / "scenario.toml", f"# scenario {result.scenario.source}, resolved: every default filled in\n"
               + dump_toml(scenario_to_dict(result.scenario)))
    write_csv(out / "timeseries.csv", result.columns, result.data)
    write_json(out / "metrics.json", result.metrics)
    write_events(out / "events.csv", result.metrics.get("events", []))
    theta_true = result.extra.get("theta_true")
    if theta_true is not None:  # the emulated truth, to check identification against
        from .mrac import save_theta_file

        save_theta_file(out / "plant_theta.toml", VesselModel(result.scenario.plant_params, result.scenario.plant.form),
                        theta_true, note="the truth plant's θ in this emulation (after parameter errors)")
    if save_theta is not None and result.theta_hat is not None:
        from .mrac import save_theta_file

        save_theta_file(save_theta, VesselModel(result.scenario.params), result.theta_hat,
                        note=f"final θ̂ of scenario {result.scenario.name} ({result.scenario.source})")
    if plots:
        from .report import plot_run

        plot_run(out, result)


def write_events(path, events) -> None:
    """The supervisor's events as CSV: ``t`` (s), ``event``, ``condition``, ``mode``, ``reason``."""
    import csv
    import io as _io

    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "event", "condition", "mode", "reason"])
    for e in events:
        w.writerow([repr(float(e["t"])), e["event"], e["condition"], int(e["mode"]), e["reason"]])
    write_text(path, buf.getvalue())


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
