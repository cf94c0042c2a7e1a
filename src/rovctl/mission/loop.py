"""The runtime objects of the multirate loop, each with its stepping verb: navigation sensors and
the observer (:class:`Navigation`), bottom following, actuation (allocation, thrusters, faults) and
the recorder."""

from __future__ import annotations


import numpy as np

from ..vessel.model import VesselModel
from .scenario import Scenario
from ..vessel.thrusters import force_bounds

from ..vessel.plant import ThrusterChain
from ..vessel.model import wrap_angle


__all__ = ["Actuation", "BottomFollowing", "Navigation", "Recorder", "Sensors", "controller_theta",
           "generalised_actuation_function", "measurement_function"]


_GENERALISED: list = []


def generalised_actuation_function():
    """Generalised actuation as one Function: ``generalised_actuation(tau_cmd[6], tau_max[6]) -> tau`` with each
    DOF of the commanded τ clipped to ±τ_max (the plant receives τ itself, no thrusters).

    NaN passes through, as numpy's ``clip`` lets it: a controller that put out NaN is a diverged run (its
    state goes NaN and the run says so), not one saturated at −τ_max, which ``fmin``/``fmax`` would make of
    it. :meth:`Actuation.command` calls it on the Python engine; the compiled engine composes it.
    """
    if not _GENERALISED:
        import casadi as ca

        tau, tau_max = ca.SX.sym("tau_cmd", 6), ca.SX.sym("tau_max", 6)
        clipped = ca.fmin(ca.fmax(tau, -tau_max), tau_max)  # right for every τ but NaN (−0.0 and ±∞ included)
        # NaN where τ is NaN (τ ≥ −∞ is false only for NaN; SX would fold τ == τ to true). SX's if_else is a sum
        # of two masked terms, which turns −0.0 into +0.0: copysign gives the clipped value's sign back
        clipped = ca.copysign(ca.if_else(tau >= -ca.inf, clipped, tau), clipped)
        _GENERALISED.append(ca.Function("generalised_actuation", [tau, tau_max], [clipped], ["tau_cmd", "tau_max"],
                                        ["tau"]))
    return _GENERALISED[0]


def measurement_function(mask, std, outlier_size: float, name: str = "measurement"):
    """The navigation sensors' measurement law as one step Function (state first).

    ``measurement(y[12], seen, x[12], fresh, noise[12], outlier, direction[2]) -> (y_next[12], seen_next,
    x_measured[12])``:

    * ``y`` — the held measurement (NaN for a state never measured), ``seen`` 0/1 — whether any
      measurement has arrived yet (the Function's state, with ``y``);
    * ``x`` — the true state; ``fresh`` 0/1 — a measurement arrives at this sample (a sensor instant
      outside a drop-out, :meth:`Sensors.draw`); ``noise`` — its 12 standard normal draws, scaled by the
      per-state σ (``std``); ``outlier`` 0/1 and ``direction`` (2 normals) — a position outlier of size
      ``outlier_size`` m in that horizontal direction;
    * ``y_next`` = ``y`` unless fresh, else x + σ·n (+ the outlier on x, y; ψ wrapped) on the measured
      states (``mask``) and NaN on the others;
    * ``x_measured`` — what a controller on the measurements sees: ``y_next`` with every state not
      measured (or not yet) 0 (thesis §5.2: unmeasured states are simply not there).

    :class:`Sensors` calls it at each fresh sample (the Python engine); the compiled engine composes it
    into its period step with ``fresh`` and the draws as a sample's inputs.
    """
    import casadi as ca

    mask = np.asarray(mask, bool)
    y, x, noise = ca.SX.sym("y", 12), ca.SX.sym("x", 12), ca.SX.sym("noise", 12)
    seen, fresh, outlier, d = ca.SX.sym("seen"), ca.SX.sym("fresh"), ca.SX.sym("outlier"), ca.SX.sym("direction", 2)
    meas = [x[i] + float(np.asarray(std, float)[i]) * noise[i] for i in range(12)]
    offset = float(outlier_size) * d / ca.fmax(ca.norm_2(d), 1e-12)
    for i in (0, 1):
        meas[i] = ca.if_else(outlier > 0.5, meas[i] + offset[i], meas[i])
    meas[5] = wrap_angle(meas[5])
    is_fresh = fresh > 0.5
    y_next = ca.vertcat(*[ca.if_else(is_fresh, meas[i] if mask[i] else np.nan, y[i]) for i in range(12)])
    seen_next = ca.fmax(seen, fresh)
    x_measured = ca.vertcat(*[ca.if_else(seen_next > 0.5, y_next[i], 0.0) if mask[i] else ca.SX(0.0)
                              for i in range(12)])
    return ca.Function(name, [y, seen, x, fresh, noise, outlier, d], [y_next, seen_next, x_measured],
                       ["y", "seen", "x", "fresh", "noise", "outlier", "direction"],
                       ["y_next", "seen_next", "x_measured"])


class Sensors:
    """Navigation measurements at their own rate, with noise, drop-outs and outliers (seeded).

    ``step(t, x) -> (y, fresh)``: ``y`` (12,) holds the latest value of each measured state
    (frozen through a drop-out, NaN for states never measured); ``fresh`` (12,) bool marks the
    entries that arrived at this step (for an observer update); :attr:`x_measured` is ``y`` with the
    states not measured 0 (what a controller on the measurements sees).

    Two parts: the random process (:meth:`draw`: sensor instants, drop-outs, the noise and outlier
    draws from the seeded stream — none of it depends on the vehicle) and the measurement law
    (:attr:`function`, :func:`measurement_function`), which :meth:`step` calls at each fresh sample.
    The compiled engine draws the same process sample by sample (:meth:`draws`) and composes the
    same Function.
    """

    def __init__(self, config, rng, controller_dt: float):
        self.cfg = config
        self.rng = rng
        self.dt = config.dt or controller_dt
        self.mask = config.measured_mask()
        self.std = config.std_vector()
        self.y = np.full(12, np.nan)
        self.seen = 0.0
        self.x_measured = np.zeros(12)
        self.next_t = 0.0
        self.dropout_until = -1.0
        self.n_dropouts = 0
        self.n_outliers = 0
        self._call = None

    def _bound(self):
        if self._call is None:  # the Function bound to numpy buffers: a few µs a call, no DM round trip
            from ..guidance.stepping import _Bound

            self._call = _Bound(measurement_function(self.mask, self.std, self.cfg.outlier_size))
        return self._call

    @property
    def function(self):
        """The measurement law, :func:`measurement_function` of this configuration (built once)."""
        return self._bound().f

    @property
    def state(self) -> np.ndarray:
        """The Function's state: (y (12,), seen)."""
        return np.concatenate([self.y, [self.seen]])

    def draw(self, t: float):
        """The random process at time ``t``: ``(event, noise, outlier, direction)``.

        ``event`` is 0 (no measurement: between sensor instants or in a drop-out), 1 (a measurement
        arrives: ``noise`` (12,) standard normals, ``outlier`` 0/1 and its ``direction`` (2,)) or 2 (a
        drop-out starts now). Consumes the stream exactly as the sensors do, in time order.
        """
        if t + 1e-9 < self.next_t:
            return 0, None, 0.0, None
        self.next_t += self.dt
        c = self.cfg
        if t < self.dropout_until:
            return 0, None, 0.0, None
        if c.dropout_rate > 0 and self.rng.random() < 1.0 - np.exp(-c.dropout_rate * self.dt):
            self.dropout_until = t + self.rng.uniform(*c.dropout_duration)
            self.n_dropouts += 1
            return 2, None, 0.0, None
        noise = self.rng.standard_normal(12)
        outlier, d = 0.0, np.zeros(2)
        if c.outlier_probability > 0 and self.rng.random() < c.outlier_probability:
            outlier, d = 1.0, self.rng.standard_normal(2)
            self.n_outliers += 1
        return 1, noise, outlier, d

    def draws(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`draw` at each time of ``t`` (m,), in order: ``fresh`` (m,) 0/1, ``noise`` (12, m),
        ``outlier`` (m,), ``direction`` (2, m) and ``dropout`` (m,) 0/1 (a drop-out starts there)."""
        m = len(t)
        fresh, outlier, dropout = np.zeros(m), np.zeros(m), np.zeros(m)
        noise, d = np.zeros((12, m)), np.zeros((2, m))
        for j, tj in enumerate(np.asarray(t, float).tolist()):
            event, n, o, dj = self.draw(tj)
            if event == 1:
                fresh[j], noise[:, j], outlier[j], d[:, j] = 1.0, n, o, dj
            elif event == 2:
                dropout[j] = 1.0
        return fresh, noise, outlier, d, dropout

    def step(self, t: float, x):
        """Measurements at time ``t`` of the true state ``x``: ``(y, fresh)``, see the class docstring."""
        fresh = np.zeros(12, dtype=bool)
        event, noise, outlier, d = self.draw(t)
        if event != 1:
            return self.y, fresh
        b = self._bound()
        for buf, v in zip(b.ins, (self.y, self.seen, x, 1.0, noise, outlier, d)):
            buf[:] = v
        y, seen, xm = b()
        self.y, self.seen, self.x_measured = y.copy(), float(seen[0]), xm.copy()
        fresh[:] = self.mask
        return self.y, fresh


def controller_theta(s: Scenario, ctrl_model: VesselModel):
    """The controller's nominal θ: the vessel file's with ``[controller.theta]`` applied (None: the file's)."""
    return ctrl_model.theta_from_dict(s.controller_theta) if s.controller_theta else None


class Navigation:
    """What the controller sees: the true state, the held measurements, or the EKF's estimate.

    ``step(t, dt, x_true, tau_applied) -> x_ctrl`` (12,).
    """

    def __init__(self, s: Scenario, sensors: Sensors, ctrl_model: VesselModel, x0):
        self.source = s.state_source
        self.sensors = sensors
        self.observer = None
        if s.state_source == "observer":
            from ..control.observer import ExtendedKalmanFilter

            # the controller's θ (the vessel file's with [controller.theta] applied), the model the controller
            # flies: with the nominal θ a survey's EKF would predict the thesis's K_cd spring that its controller
            # has set to zero, and its bias states would carry the difference
            self.observer = ExtendedKalmanFilter(ctrl_model, s.observer, s.controller_dt, x0,
                                                 measured=s.sensors.measured, theta=controller_theta(s, ctrl_model))

    def step(self, t: float, dt: float, x_true, tau_applied) -> np.ndarray:
        """The state the controller sees at ``t``: the truth, held noisy measurements or the EKF estimate, (12,)."""
        y, fresh = self.sensors.step(t, x_true)
        if self.source == "true":
            return x_true
        if self.source == "measured":
            return self.sensors.x_measured.copy()  # thesis §5.2: unmeasured states are simply not there
        return self.observer.step(dt, tau_applied, np.where(fresh, y, np.nan))


class BottomFollowing:
    """Sonar pings, the seabed plane estimate and the depth reference of a survey.

    ``step(k, dt, seabed, x_true, x_ctrl) -> z_ref``: the sonars ping every ``sonar_every`` samples
    from the true pose; the estimate uses the controller's pose; the follower steps every sample.
    The law is one step Function, :func:`rovctl.world.sonar.bottom_following_function`
    (:attr:`function`, built for the seabed's grid and ``dt`` at the first step or by
    :meth:`prepare`); this object holds its :attr:`state` (``BOTTOM_FOLLOWING_STATE``), draws the
    sonar noise from its seeded generator :attr:`CHUNK` pings at a time (:attr:`noise`,
    :attr:`dropout`; :meth:`draw` for an engine that needs them in bulk) and keeps the last sample's
    outputs (:attr:`outputs`, which include the truth under the vehicle).

    Outputs are positional in ``step`` (``BOTTOM_FOLLOWING_OUTPUTS`` order, asserted in the tests).

    Parameters
    ----------
    s : Scenario
    rng_sonar : numpy.random.Generator
        The scenario's sonar stream (same seed, same draws).
    sonar_every : int
        Ping period, controller samples.
    native : bool
        Evaluate the Function as compiled C (cached); the CasADi VM otherwise.
    """

    CHUNK = 1024  # pings drawn at a time: memory independent of the mission's length

    def __init__(self, s: Scenario, rng_sonar, sonar_every: int, native: bool = True):
        from ..world.sonar import BottomFollower, SonarArray, bottom_following_initial_state

        self.sonar = SonarArray(s.params.sonars, s.sensors.sonar_noise_std, s.sensors.sonar_dropout_probability,
                                rng_sonar)
        self.follower = BottomFollower(s.survey.altitude, s.bottom_following["look_ahead_time"],
                                       s.bottom_following["filter_time_constant"])
        self.every = sonar_every
        self.outage = s.faults.sonar_out
        self.native = native
        self.state = bottom_following_initial_state()
        self.function = None  # the step Function, once the seabed grid and dt are known
        self._out: list = []
        self.noise = self.dropout = None  # this chunk's draws, (CHUNK, n beams): m and 0/1
        self._ping = 0  # pings so far
        self.dropped: list = []  # beams dropped at each ping drawn, in ping order (metrics.sonar_metrics)
        self._call = None
        self._seabed = None
        self._dt = None
        self.altitude_est = np.nan  # of the last valid estimate, m (NaN before the first)
        self.valid = False  # whether the latest ping gave a valid seabed estimate
        self.seabed_depth_est = np.nan  # the last valid estimate's seabed depth under the vehicle, m

    def draw(self, n_pings: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n_pings`` pings' draws from the sonar stream: ``noise`` (m) and ``dropout`` (0/1),
        each (n_pings, n beams) — the Function's ``noise`` and ``dropout`` inputs, ping by ping."""
        noise, dropout, _ = self.sonar.draw(n_pings)
        self.dropped.append(dropout.sum(axis=1))
        return noise, dropout

    def values_input(self, seabed) -> np.ndarray:
        """The Function's ``values`` input for ``seabed`` (:meth:`Seabed.values_input`)."""
        return seabed.values_input()

    def prepare(self, seabed, dt: float) -> None:
        """Build (or fetch from the cache) :attr:`function` for ``seabed``'s grid and the period ``dt``."""
        import casadi as ca

        from ..world.sonar import bottom_following_function

        fn = bottom_following_function(self.sonar, seabed.grid, self.follower, dt)
        if fn is not self.function:
            self.function = fn
            if self.native:
                from ..vessel.codegen import NativeFunction, compile_functions

                self._call = NativeFunction(compile_functions([fn], "rovctl_bottom_following"), fn)
            else:
                self._call = None
        values = seabed.values_input()
        if self._call is not None:
            self._call.set_input(fn.n_in() - 1, values)
        else:
            self._values = ca.DM(values)
        self._seabed, self._dt = seabed, dt

    def step(self, k: int, dt: float, seabed, x_true, x_ctrl) -> float:
        """Ping (every ``sonar_every`` samples), update the seabed estimate and return the depth reference, m."""
        if seabed is not self._seabed or dt != self._dt:
            self.prepare(seabed, dt)
        ping = k % self.every == 0
        if ping:
            i = self._ping % self.CHUNK
            if i == 0:
                self.noise, self.dropout = self.draw(self.CHUNK)
            self._ping += 1
            noise, dropout = self.noise[i], self.dropout[i]
        else:
            noise = dropout = np.zeros(self.sonar.n)
        args = (self.state, float(ping), float(bool(self.outage(k * dt))), x_true[:6], x_ctrl[:6], x_ctrl[6:12],
                noise, dropout)
        if self._call is not None:
            out = [np.array(o).ravel() for o in self._call.call_first(*args)]  # copies: the buffers are reused
        else:
            out = [np.asarray(o).ravel() for o in self.function(*args, self._values)]
        self._out = out
        self.state = out[0]
        has = out[5][0] > 0.5  # has_estimate
        self.valid = bool(out[6][0] > 0.5)
        self.altitude_est = float(out[3][0]) if has else np.nan
        self.seabed_depth_est = float(out[4][0]) if has else np.nan
        return float(out[1][0])

    @property
    def outputs(self) -> dict:
        """The last sample's Function outputs by name (``BOTTOM_FOLLOWING_OUTPUTS``), each a 1-D array."""
        from ..world.sonar import BOTTOM_FOLLOWING_OUTPUTS

        return dict(zip(BOTTOM_FOLLOWING_OUTPUTS, self._out))

    @property
    def estimate(self):
        """The last valid seabed estimate (a ``SeabedEstimate``), or None before the first."""
        return self._estimate(0)

    @property
    def last(self):
        """The latest ping's seabed estimate (``SeabedEstimate``, possibly invalid), or None before the first ping."""
        return self._estimate(1) if self._ping else None

    def _estimate(self, which: int):
        from ..world.sonar import ESTIMATE_FIELDS, FOLLOWER_STATE, SeabedEstimate

        i = len(FOLLOWER_STATE) + which * len(ESTIMATE_FIELDS)
        v = self.state[i:i + len(ESTIMATE_FIELDS)]
        return SeabedEstimate.from_vector(v) if v[0] > 0.5 or which == 1 else None


class Actuation:
    """From the controller's output to the force the plant receives.

    A τ controller (MRAC) is allocated to the thrusters (or, with generalised actuation, its τ is
    clipped per DOF and applied directly); a thrust controller (NMPC) commands the thrusters.
    ``command(out)`` at thrust instants, ``step(dt) -> tau_applied`` every sample.

    Both laws are step Functions: the allocator's ``function``
    (:func:`rovctl.control.allocation.allocation_step_function`) and the chain's
    (:func:`rovctl.vessel.thrusters.thruster_step_function`); :meth:`step_function` composes them
    into one controller period for the compiled engine, with :attr:`state` its initial state.
    """

    def __init__(self, s: Scenario, allocator, chain: ThrusterChain, outputs: str, native: bool = True):
        self.allocator, self.chain, self.outputs = allocator, chain, outputs
        self.generalised = s.plant.actuation == "generalised"
        self.tau_max = s.plant.tau_max
        self._clip = None  # generalised_actuation_function bound to buffers, on first use
        self.u_cmd = np.zeros(len(chain.names))
        self.tau_cmd = np.zeros(6)
        self.u_min, self.u_max = force_bounds(s.params)
        # called one by one (the Python engine): compiled C (cached), not the VM; the compiled engine
        # (native=False) composes the Functions into its own code and needs neither library
        if native and outputs == "tau" and not self.generalised and allocator.method == "qp":
            allocator.compile()
        if native and not self.generalised:
            chain.compile(s.controller_dt)

    @property
    def state(self) -> np.ndarray:
        """The state of :meth:`step_function`: (held command u_cmd (n,) N, the thrusters' u_lag (n,) N)."""
        return np.concatenate([self.u_cmd, self.chain.state])

    def fail(self, name: str) -> None:
        """A thruster fails now: the allocator reallocates without it and its force is zero."""
        self.chain.fail(name)
        self.allocator.set_failed(tuple(sorted(set(self.allocator.failed) | {name})))

    def command(self, out) -> None:
        """A new controller output (τ to allocate, or thruster forces), held until the next one."""
        if self.generalised:
            self.tau_cmd = out
            if self._clip is None:
                from ..guidance.stepping import _Bound

                self._clip = _Bound(generalised_actuation_function())
                self._clip.ins[1][:] = self.tau_max
            self._clip.ins[0][:] = out
            self.chain.command_tau(self._clip()[0])
            return
        if self.outputs == "tau":
            self.tau_cmd = out
            self.u_cmd = self.allocator.allocate(out, u_prev=self.u_cmd).u
        else:
            self.u_cmd = out
            self.tau_cmd = self.chain.T @ out
        self.chain.command(self.u_cmd)

    def step(self, dt: float) -> np.ndarray:
        """The generalised force the plant receives over the coming period, (6,) N and N·m."""
        self.chain.step(dt)
        return self.chain.tau()

    def step_function(self, dt: float):
        """One controller period of actuation as a Function (thruster actuation only).

        ``actuation(state, out, failed, command) -> (state_next, tau, u, rpm)``:

        * ``state`` (2n,) = (u_cmd (n,) N, the held command; u_lag (n,) N, the chain's state), see
          :attr:`state`;
        * ``out`` — the controller's output: τ (6,) N, N·m to allocate (``outputs == "tau"``), or
          thruster forces (n,) N;
        * ``failed`` (n,) 0/1 — failed thrusters (the allocator's and the chain's mask);
        * ``command`` 0/1 — 1 at a thrust instant: the output is allocated (rate box around the
          held command, ``allocator.rate_box()``) and becomes the held command; 0 holds it;
        * ``tau`` (6,) the generalised force over the period, ``u`` (n,) N and ``rpm`` (n,) the
          thrusters' forces and commanded speeds (the log's ``tau_X``…, ``u_*``, ``rpm_*``).
        """
        import casadi as ca

        if self.generalised:
            raise NotImplementedError("generalised actuation is generalised_actuation_function: no thruster Function")
        n = len(self.chain.names)
        thr = self.chain.step_function(dt)
        state = ca.MX.sym("state", 2 * n)
        out = ca.MX.sym("out", 6 if self.outputs == "tau" else n)
        failed = ca.MX.sym("failed", n)
        command = ca.MX.sym("command")
        held = state[:n]
        if self.outputs == "tau":
            new = self.allocator.function(out, held, failed, ca.DM(self.allocator.rate_box()))[0]
        else:
            new = out
        u_cmd = ca.if_else(command > 0.5, new, held)
        u_lag, tau, u, rpm = thr(state[n:], u_cmd, failed)
        return ca.Function("actuation", [state, out, failed, command], [ca.vertcat(u_cmd, u_lag), tau, u, rpm],
                           ["state", "out", "failed", "command"], ["state_next", "tau", "u", "rpm"])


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
        """The first ``n`` rows of the log, shape (n, columns)."""
        return self.data[:n]
