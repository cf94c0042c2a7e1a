"""The plant: the true vessel integrated with the model's RK4, and the thruster chain that turns
commands into the forces it feels (failures, lags, the rpm map)."""

from __future__ import annotations


from functools import cached_property

import casadi as ca
import numpy as np

from .codegen import NativeFunction, compile_functions
from .integrators import rk4_step
from .model import VesselModel
from .thrusters import THRUSTER_STATE, thrust_configuration, thruster_step_function


__all__ = ["Plant", "ThrusterChain", "plant_step_function"]


def plant_step_function(model: VesselModel, dt: float, n_substeps: int, name: str,
                        mass_inverse_input: bool = False) -> ca.Function:
    """The plant's step: the model's RK4 (:func:`~rovctl.vessel.integrators.rk4_step` of
    ``dynamics_env``) over ``dt`` in ``n_substeps``, with M(θ)⁻¹ factorised once per call.

    ``name(x[12], tau[6], theta[nθ], current[3] NED m/s, tau_ext[6] body) -> x_next[12]``, τ, θ, the
    current and τ_ext held over the step. The same RK4 stages as ``rk4_step(model.dynamics_env, …)``
    (the inertia solve ν̇ = M⁻¹(τ − h) as a product with the inverse computed once: agreement to rounding).

    With ``mass_inverse_input`` the Function takes M(θ)⁻¹ as a sixth input ``M_inv[6×6]``
    (:attr:`VesselModel.mass_inverse` of the same θ) instead of computing it: θ is constant over a run,
    so a loop computes it once per run rather than once per period — the same operations, the same
    numbers (a third of a thesis-form period's arithmetic).
    """
    rk4 = rk4_step(model.dynamics_env_given_mass_inverse, dt, n_substeps)
    env = model.dynamics_env
    syms = [ca.SX.sym(env.name_in(i), env.sparsity_in(i)) for i in range(env.n_in())]
    names = [env.name_in(i) for i in range(env.n_in())]
    if mass_inverse_input:
        m_inv = ca.SX.sym("M_inv", 6, 6)
        return ca.Function(name, syms + [m_inv], [rk4(*syms, m_inv)], names + ["M_inv"], ["x_next"], {"cse": True})
    x_next = rk4(*syms, model.mass_inverse(syms[2]))
    return ca.Function(name, syms, [x_next], names, ["x_next"], {"cse": True})


class Plant:
    """The truth plant: the model (thesis or extended form) at its true θ, integrated with RK4.

    ``step(dt, tau, current, tau_ext=None) -> x`` advances one controller period (``dt`` must be
    the period the plant was built for) with τ held.

    Attributes
    ----------
    function : casadi.Function
        The period step ``plant_period(x[12], tau[6], theta[nθ], current[3] NED m/s, tau_ext[6] body)
        -> x_next[12]``: the model's RK4 over ``n_sub`` substeps.
    period_function : casadi.Function
        The same step with M(θ)⁻¹ an input, ``plant_period_given_mass_inverse(x, tau, theta, current,
        tau_ext, M_inv[6×6]) -> x_next`` (:func:`plant_step_function`): what both engines call, with
        :attr:`mass_inverse` — θ is the run's constant, so M(θ)⁻¹ is computed once, not every period.
    mass_inverse : ndarray, shape (6, 6)
        M(θ)⁻¹ of the plant's θ (:attr:`VesselModel.mass_inverse`, the operations the period step
        would do).
    state : ndarray, shape (12,)
        The true state, the same array as ``x``.
    """

    def __init__(self, model: VesselModel, theta, x0, plant_dt: float, period: float, native: bool = True):
        self.model = model
        self.theta = np.asarray(theta, float)
        self.mass_inverse = np.array(model.mass_inverse(self.theta), dtype=float)
        self.x = np.asarray(x0, float).copy()
        self.plant_dt = plant_dt
        self.period = period
        self.n_sub = int(round(period / plant_dt))
        if native:
            so = compile_functions([self.period_function, self._fn1], "rovctl_plant")
            self._call = NativeFunction(so, self.period_function)
            self._call1 = NativeFunction(so, self._fn1)
            for f in (self._call, self._call1):
                f.set_input(2, self.theta)
                f.set_input(5, self.mass_inverse)
        else:
            self._call = self._call1 = None
        self._zero6 = np.zeros(6)

    @cached_property
    def _fn(self) -> ca.Function:  # built on first use: a cached compiled loop never needs the graph
        return plant_step_function(self.model, self.period, self.n_sub, "plant_period")

    @cached_property
    def period_function(self) -> ca.Function:
        """The period step with M(θ)⁻¹ an input (see the class docstring)."""
        return plant_step_function(self.model, self.period, self.n_sub, "plant_period_given_mass_inverse",
                                   mass_inverse_input=True)

    @cached_property
    def _fn1(self) -> ca.Function:
        return plant_step_function(self.model, self.plant_dt, 1, "plant_substep_given_mass_inverse",
                                   mass_inverse_input=True)

    @property
    def function(self) -> ca.Function:
        """The period step (see the class docstring)."""
        return self._fn

    @property
    def state(self) -> np.ndarray:
        """The true state (12,)."""
        return self.x

    def step(self, dt: float, tau, current=None, tau_ext=None, coupled=None) -> np.ndarray:
        """Advance by one controller period.

        ``coupled``, if given, is called every plant substep as ``coupled(dt, x) -> tau_ext`` (a
        MoorDyn umbilical); otherwise ``tau_ext`` is held over the period.
        """
        cur = np.zeros(3) if current is None else current
        m_inv = self.mass_inverse
        if coupled is None:
            ext = self._zero6 if tau_ext is None else tau_ext
            if self._call is not None:
                self.x = self._call.call_first(self.x, tau, self.theta, cur, ext).ravel().copy()
            else:
                self.x = np.array(self.period_function(self.x, tau, self.theta, cur, ext, m_inv)).ravel()
            return self.x
        for _ in range(self.n_sub):
            ext = coupled(self.plant_dt, self.x)
            if self._call1 is not None:
                self.x = self._call1.call_first(self.x, tau, self.theta, cur, ext).ravel().copy()
            else:
                self.x = np.array(self._fn1(self.x, tau, self.theta, cur, ext, m_inv)).ravel()
        return self.x


class ThrusterChain:
    """From commanded thruster forces to the forces the thrusters really produce.

    u_cmd → rpm = h·sign(u)√|u| with the *configured* coefficients (possibly another thruster's: the
    thesis bug), clipped to ±rpm_max → u = sign(n)(n/h)² with the thruster's *own* coefficients →
    failed thrusters give 0 → optional first-order lag. One step is
    :func:`rovctl.vessel.thrusters.thruster_step_function`, which :meth:`step` calls.

    Attributes
    ----------
    state : ndarray, shape (n,)
        The Function's state (:data:`~rovctl.vessel.thrusters.THRUSTER_STATE`), the lagged forces, N.
    failed : ndarray of bool, shape (n,)
        Failed thrusters; ``failed_mask`` is the same as 0/1 (the Function's ``failed`` input).
    u_cmd : ndarray, shape (n,)
        The held command, N.
    u, rpm : ndarray, shape (n,)
        Forces produced (N) and commanded shaft speeds after the last step (rpm; NaN with a
        direct τ).
    """

    def __init__(self, params, mapping=None, time_constant: float = 0.0):
        self.params = params
        self.mapping = mapping
        self.T = thrust_configuration(params)
        self.names = params.thruster_names
        n = len(self.names)
        self.failed = np.zeros(n, dtype=bool)
        self.time_constant = (np.array([t.time_constant for t in params.thrusters], float) if time_constant <= 0
                              else np.full(n, float(time_constant)))  # the model file's lags otherwise
        self.rate_limit = np.array([t.rate_limit for t in params.thrusters], float)
        self.state = np.zeros(n)
        self.u_cmd = np.zeros(n)
        self.u = np.zeros(n)
        self.rpm = np.zeros(n)
        self._tau = np.zeros(6)
        self._functions: dict = {}
        self._native: dict = {}
        self.function = None
        self._tau_direct = None

    state_names = THRUSTER_STATE

    @property
    def failed_mask(self) -> np.ndarray:
        """``failed`` as 0.0/1.0, the step Function's ``failed`` input."""
        return self.failed.astype(float)

    def step_function(self, dt: float):
        """:func:`~rovctl.vessel.thrusters.thruster_step_function` of this chain for the step ``dt``."""
        f = self._functions.get(dt)
        if f is None:
            f = self._functions[dt] = thruster_step_function(self.params, dt, mapping=self.mapping,
                                                             time_constant=self.time_constant,
                                                             rate_limit=self.rate_limit)
        return f

    def compile(self, dt: float) -> "ThrusterChain":
        """Call the step Function for ``dt`` as compiled C from now on (cached by its source)."""
        if dt not in self._native:
            f = self.step_function(dt)
            self._native[dt] = NativeFunction(compile_functions([f], "rovctl_thrusters"), f)
        return self

    def fail(self, name: str) -> None:
        """Thruster ``name`` gives no force from now on."""
        self.failed[self.names.index(name)] = True

    def command_tau(self, tau) -> None:
        """Bypass the thrusters: the plant receives ``tau`` itself (generalised actuation)."""
        self._tau_direct = np.asarray(tau, float).copy()
        self.rpm = np.full(len(self.names), np.nan)

    def command(self, u_cmd) -> None:
        """Send thruster force commands ``u_cmd`` (N), held until the next command."""
        self.u_cmd = np.array(u_cmd, dtype=float).reshape(len(self.names))

    def step(self, dt: float) -> np.ndarray:
        """Advance the thrusters by ``dt`` (lag, rate limit); returns the forces they produce, N."""
        if self._tau_direct is not None:
            return self.u
        self.function = self.step_function(dt)
        call = self._native.get(dt, self.function)
        state, tau, u, rpm = call(self.state, self.u_cmd, self.failed_mask)
        self.state = np.array(state, dtype=float).ravel()
        self._tau = np.array(tau, dtype=float).ravel()
        self.u = np.array(u, dtype=float).ravel()
        self.rpm = np.array(rpm, dtype=float).ravel()
        return self.u

    def tau(self) -> np.ndarray:
        """The generalised force the plant receives now, τ = T u (or the direct τ)."""
        if self._tau_direct is not None:
            return self._tau_direct
        return self._tau
