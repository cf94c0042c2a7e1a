"""The fixed-gain baseline: a computed-torque PID, or a plain PID (what ArduSub-class autopilots fly).

It flies through the same allocation as the MRAC (``outputs = "tau"``), so a comparison shows what
adaptation (the MRAC) and prediction (the NMPC) each buy over fixed gains.

Errors (NED, like the MRAC's thesis (3.3)); ψ̃ wrapped; uncontrolled DOFs masked to zero::

    η̃ = η − η_d,   η̃̇ = J(Θ)ν − η̇_d,   z = ∫ η̃ dt                              (the state)

``law = "computed_torque"`` — feedback linearisation with the nominal model (Fossen 2011 ch. 13,
"computed torque"; the MRAC of thesis (3.1)–(3.2) with θ̂ frozen, plus an integral)::

    aⁿ = η̈_d − K_d η̃̇ − K_p η̃ − K_i z
    aᵇ = J⁻¹(Θ)(aⁿ − J̇ν)                                                      (thesis §3.1.1)
    τ  = M aᵇ + C(ν)ν + D(ν)ν + g(η) + K_cd(η − η_cd) − w = τ_model(η, ν, aᵇ; θ)

With the model exact, J ν̇ + J̇ ν = aⁿ, i.e. η̈ = aⁿ, and every controlled DOF obeys the linear error
dynamics η̃⃛ + K_d η̃̈ + K_p η̃̇ + K_i η̃ = 0 (with K_i = 0: η̃̈ + K_d η̃̇ + K_p η̃ = 0), whatever the
trajectory. The gains are accelerations: K_p = ω², K_d = 2ζω, K_i = ω_i ω² (1/s², 1/s, 1/s³).

``law = "pid"`` — no model in the law (Fossen 2011 §12.2, the MIMO nonlinear PID, here without the
restoring-force compensation: an ArduSub-class autopilot knows no g(η), its integrator takes the
net buoyancy)::

    τ = −Jᵀ(Θ) (K_P η̃ + K_D η̃̇ + K_I z)

with force gains from the nominal model's diagonal m = M_ii, d = D_l,ii (pole placement on
m ẍ + d ẋ = τ, Fossen 2011 §12.2): K_P = m ω², K_D = max(2ζωm − d, 0), K_I = ω_i K_P. On that
decoupled linear model the loop is exactly m(s² + 2ζωs + ω²) (K_I = 0).

In both laws ω_i = ``integral_ratio`` · ω (Fossen's rule of thumb ω_i ≈ ω/10: the integral removes
a constant disturbance ten times slower than the loop's bandwidth, and barely moves its poles).

**Anti-windup** (ArduPilot ``AC_PID::update_i``: while the motors report a limit the integrator may
only shrink). A DOF is *limited* when the τ asked for is beyond what the thrusters can give in that
DOF alone (``tau_min``/``tau_max``, from T and the force bounds: :func:`dof_reach`) or when the
allocation reported it short (the ``saturated`` input, see :meth:`PID.bind_actuation`); a limited
DOF's integrator is held wherever its step would grow it (conditional integration). The integral is
also clamped to ±``integral_limit`` (ArduPilot's IMAX). A horizontal body force (X or Y) that is
limited holds both NED x and y integrators (the body force is a rotation of both).

**Underactuated** (lateral thruster failed, or the AUV layout; as the MRAC's ``underactuated``): the
horizontal position errors neither feed back nor integrate (integral LOS steers the path through
ψ_d); surge tracks the guidance's speed u_d in the body frame with a PI loop,
aᵇ_u = u̇_d − K_d,1 (u − u_d) − K_d,1 ω_i,1 ∫(u − u_d) dt, whose integral lives in z[0]; the sway
demand is zero. On the switch the x, y integrals restart from zero.

The whole law is one CasADi Function, :func:`pid_step_function` (state in first, state out first),
that :class:`PID` calls; both engines can compose it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..config import Schema, boolean, choice, list_of, number, vector
from ..vessel.codegen import NativeFunction, compile_functions
from ..vessel.model import VesselModel, kinematics_matrix, rotation_matrix, wrap_angle

__all__ = ["PID_SCHEMA", "PIDConfig", "PID", "pid_step_function", "PID_STATE", "dof_reach",
           "independently_actuated", "default_bandwidth", "design_gains"]

_DOFS = ("surge", "sway", "heave", "roll", "pitch", "yaw")

#: the state of :func:`pid_step_function`: z = ∫η̃ dt (6; z[0] is ∫(u − u_d) dt when underactuated),
#: and the underactuated flag of the previous sample (the x, y integrals restart on a switch)
PID_STATE = ("z_x", "z_y", "z_z", "z_phi", "z_theta", "z_psi", "underactuated_prev")

#: the bandwidth of the automatic default never exceeds this, rad/s (the MRAC's survey tuning is
#: 1.4 rad/s; beyond ≈ 2 rad/s the sonar's 5 Hz pings and the thrusters' lag dominate)
OMEGA_MAX = 2.0

#: an error of 1 m (or 1 rad) alone asks for this share of a DOF's reach in the automatic default: all of
#: it (a survey's errors are centimetres to decimetres, so the feedback leaves most of the thrust to the
#: feed-forward and the disturbances; an error beyond 1 m saturates, and the anti-windup holds the integral)
REACH_SHARE = 1.0

#: the automatic integral limit: the integral term alone asks for at most this share of the reach
INTEGRAL_SHARE = 0.5

#: a DOF the allocation left short by more than this share of its reach counts as saturated
SHORT_SHARE = 0.01

#: the order in which :func:`independently_actuated` admits DOFs: surge, heave, yaw, roll, sway, pitch
#: (translation along the path, depth and heading before the attitude a vehicle's restoring holds;
#: sway last, the direction an underactuated vehicle gives up)
_PRIORITY = (0, 2, 5, 3, 1, 4)


def _controlled(v):
    return np.array([d in v for d in _DOFS])


PID_SCHEMA = Schema("controller.pid", {
    "law": choice(("computed_torque", "pid"), "computed_torque",
                  "computed_torque: PID on the NED error through the nominal inverse dynamics with feed-forward "
                  "of η̈_d; pid: a plain PID (no model in the law)"),
    "omega": vector(6, None, "closed-loop natural frequency per DOF (default: M ω² × 1 m = the DOF's reach "
                    "in its weaker direction, ≤ 2 rad/s and ≤ 0.1/controller_dt)", unit="rad/s", gt=0.0, broadcast=True),
    "zeta": vector(6, 1.0, "closed-loop damping ratio per DOF (1: no overshoot past a survey line or below the "
                   "altitude setpoint)", gt=0.0, broadcast=True),
    "integral_ratio": number(0.1, "ω_i / ω: the integral's corner frequency as a share of the bandwidth "
                             "(Fossen's ω/10; 0: no integral)", ge=0.0, le=1.0),
    "integral_limit": vector(6, None, "clamp of ∫η̃ dt per DOF (default: the integral alone asks for at most "
                             "half the DOF's reach)", unit="m·s, rad·s", gt=0.0, allow_inf=True, broadcast=True),
    "anti_windup": boolean(True, "hold an integrator that would grow while its DOF is limited (beyond the "
                           "thrusters' reach or short in the allocation)"),
    "controlled_dofs": list_of(choice(_DOFS), None, "the DOFs under feedback (default: those the thrusters "
                               "produce independently; with generalised actuation all six)", attr="controlled",
                               convert=_controlled,
                               unparse=lambda m: [d for d, c in zip(_DOFS, m) if c]),
}, doc="the fixed-gain baseline (computed-torque or plain PID)")
"""The ``[controller.pid]`` table, declared once."""


@dataclass(frozen=True)
class PIDConfig:
    """Gains and options of the fixed-gain baseline (scenario table ``[controller.pid]``).

    ``omega``, ``integral_limit`` and ``controlled`` may be ``None`` (the automatic defaults);
    :meth:`resolved` fills them in from the vessel, so the resolved scenario.toml holds the numbers flown.

    Attributes
    ----------
    law : str
        ``"computed_torque"`` or ``"pid"``.
    omega, zeta : ndarray, shape (6,)
        Natural frequency (rad/s) and damping ratio of each DOF's error dynamics.
    integral_ratio : float
        ω_i / ω.
    integral_limit : ndarray, shape (6,)
        Clamp of z = ∫η̃ dt (m·s, rad·s; inf: none).
    anti_windup : bool
        Conditional integration while a DOF is limited.
    controlled : ndarray of bool, shape (6,)
        The DOFs under feedback.
    """

    law: str = "computed_torque"
    omega: np.ndarray | None = None
    zeta: np.ndarray = field(default_factory=lambda: np.ones(6))
    integral_ratio: float = 0.1
    integral_limit: np.ndarray | None = None
    anti_windup: bool = True
    controlled: np.ndarray | None = None

    @classmethod
    def from_dict(cls, d, source="<dict>", where: str = "controller.pid") -> "PIDConfig":
        """Validate a ``[controller.pid]`` table (:data:`PID_SCHEMA`)."""
        return cls(**PID_SCHEMA.parse(d, source, where))

    def to_dict(self) -> dict:
        """The table with every default filled in (for the resolved scenario.toml)."""
        return PID_SCHEMA.dump(self)

    def resolved(self, M_diag, D_diag, tau_min, tau_max, dt: float, actuated=None) -> "PIDConfig":
        """The configuration with every automatic default replaced by its number.

        Parameters
        ----------
        M_diag, D_diag : array_like, shape (6,)
            Diagonals of the controller's nominal M (kg, kg·m²) and linear damping D_l.
        tau_min, tau_max : array_like, shape (6,)
            Per-DOF reach (:func:`dof_reach`, or ±tau_max of generalised actuation), N and N·m.
        dt : float
            Controller period, s.
        actuated : array_like of bool, shape (6,), optional
            The DOFs the thrusters produce independently (:func:`independently_actuated`); default all.
        """
        import dataclasses

        omega = self.omega if self.omega is not None else default_bandwidth(M_diag, tau_min, tau_max, dt)
        controlled = self.controlled
        if controlled is None:
            controlled = np.ones(6, bool) if actuated is None else np.asarray(actuated, bool)
        limit = self.integral_limit
        if limit is None:
            _, _, ki = design_gains(M_diag, D_diag, omega, self.zeta, self.integral_ratio, "computed_torque")
            reach = np.minimum(np.abs(tau_min), np.abs(tau_max))
            k_force = np.asarray(M_diag, float) * ki  # the integral's force per unit of z (≈ M K_i)
            with np.errstate(divide="ignore", invalid="ignore"):
                limit = np.where(k_force > 0, INTEGRAL_SHARE * reach / k_force, np.inf)
            limit = np.where(np.isfinite(limit) | np.isinf(reach), limit, np.inf)
        return dataclasses.replace(self, omega=np.asarray(omega, float), controlled=np.asarray(controlled, bool),
                                   integral_limit=np.asarray(limit, float))

    def for_vessel(self, params, theta_overrides=None, tau_max=None, dt: float = 0.05) -> "PIDConfig":
        """:meth:`resolved` for a vessel file: the controller's θ (the file's, with ``theta_overrides`` by
        name), the healthy thrusters' reach and independence, or ``tau_max`` (6,) with generalised
        actuation (every DOF then controlled)."""
        from ..vessel.thrusters import force_bounds, thrust_configuration

        model = VesselModel(params, "thesis")
        th = model.theta_from_dict(dict(theta_overrides or {}))
        M_diag = np.array([th[model.theta_index(f"M_{i}{i}")] for i in range(1, 7)])
        D_diag = np.array([th[model.theta_index(f"D_l_{i}")] for i in range(1, 7)])
        if tau_max is not None:
            tau_max = np.asarray(tau_max, float)
            return self.resolved(M_diag, D_diag, -tau_max, tau_max, dt)
        T = thrust_configuration(params)
        u_min, u_max = force_bounds(params)
        lo, hi = dof_reach(T, u_min, u_max)
        return self.resolved(M_diag, D_diag, lo, hi, dt, independently_actuated(T, u_min, u_max))


def dof_reach(T, u_min, u_max) -> tuple[np.ndarray, np.ndarray]:
    """What the thrusters can give in each DOF alone: (τ_min, τ_max), shape (6,) each, N and N·m.

    τ_max,i = Σ_j max(T_ij u_max,j, T_ij u_min,j) (every thruster at the bound that pushes DOF i), and
    τ_min,i likewise with min. A τ_i beyond it is unattainable whatever the other DOFs ask for (the
    converse does not hold: the DOFs share thrusters, which only the allocation sees).
    """
    T = np.asarray(T, float)
    lo, hi = T * np.asarray(u_min, float)[None, :], T * np.asarray(u_max, float)[None, :]
    return np.minimum(lo, hi).sum(axis=1), np.maximum(lo, hi).sum(axis=1)


def independently_actuated(T, u_min, u_max) -> np.ndarray:
    """The DOFs the working thrusters produce independently of the ones admitted before them, (6,) bool.

    DOFs are admitted in the order surge, heave, yaw, roll, sway, pitch, each if its row of T (over the
    working thrusters) raises the rank of the rows admitted so far. Minerva: all but pitch (every
    allocation gives τ_M = 0.42 τ_X + 0.05 τ_Z, docs/allocation.md); without the lateral thruster
    (the AUV layout) sway goes too (it comes only with yaw).
    """
    T = np.asarray(T, float)
    working = (np.asarray(u_max, float) - np.asarray(u_min, float)) > 0
    sub = T[:, working]
    tol = 1e-9 * max(1.0, float(np.abs(T).max()))
    out = np.zeros(6, bool)
    rows: list[int] = []
    rank = 0
    for i in _PRIORITY:
        r = np.linalg.matrix_rank(sub[rows + [i]], tol=tol) if sub.shape[1] else 0
        if r > rank:
            rows.append(i)
            rank = r
            out[i] = True
    return out


def default_bandwidth(M_diag, tau_min, tau_max, dt: float) -> np.ndarray:
    """The automatic ω per DOF, rad/s: an error of 1 m (1 rad) alone asks for the DOF's whole reach.

    ω_i = √(REACH_SHARE · min(|τ_min,i|, τ_max,i) / M_ii) — the proportional force M ω² · 1 m is the most
    the thrusters give in that DOF in its weaker direction — capped at ``OMEGA_MAX`` and at 0.1 / dt (the
    zero-order hold's phase lag ω dt / 2 stays below 3°). Minerva: 1.03 rad/s surge (the port/starboard
    pair's 431 N in reverse), 1.13 sway, 0.99 heave, 1.24 roll, 1.62 yaw. A DOF without reach gets the floor 0.05 rad/s (it cannot be
    controlled anyway; the mask leaves it out).
    """
    M_diag = np.asarray(M_diag, float)
    reach = np.minimum(np.abs(np.asarray(tau_min, float)), np.abs(np.asarray(tau_max, float)))
    with np.errstate(invalid="ignore", over="ignore"):
        w = np.sqrt(REACH_SHARE * reach / M_diag)
    cap = min(OMEGA_MAX, 0.1 / float(dt))
    return np.clip(np.where(np.isfinite(w), w, cap), 0.05, cap)


def design_gains(M_diag, D_diag, omega, zeta, integral_ratio: float, law: str):
    """(K_p, K_d, K_i), shape (6,) each, from the bandwidth (see the module docstring).

    ``"computed_torque"``: accelerations ω², 2ζω, ω_i ω² (1/s², 1/s, 1/s³). ``"pid"``: forces on the
    decoupled model m ẍ + d ẋ = τ, m ω², max(2ζωm − d, 0), ω_i m ω² (N/m, N·s/m, N/(m·s); N·m/rad … for
    the angles).
    """
    w, z = np.asarray(omega, float), np.asarray(zeta, float)
    w_i = float(integral_ratio) * w
    kp, kd = w ** 2, 2.0 * z * w
    if law == "pid":
        m, d = np.asarray(M_diag, float), np.asarray(D_diag, float)
        kp, kd = m * kp, np.maximum(m * kd - d, 0.0)
    return kp, kd, w_i * kp


def pid_step_function(model: VesselModel, law: str = "computed_torque") -> ca.Function:
    """The baseline's law as one CasADi Function (state in first, state out first).

    ``pid_step(s[7], x[12], eta_d[6], eta_dot_d[6], eta_ddot_d[6], nu_d[6], underactuated, saturated[6],
    gains[24], theta[nθ], tau_min[6], tau_max[6], z_max[6], anti_windup, dt)
    -> (s_next[7], tau[6], e[6], held[6])``

    ``s`` = (z = ∫η̃ dt (6), the previous sample's underactuated flag), see :data:`PID_STATE`;
    ``gains`` stacks K_p, K_d, K_i (accelerations for the computed torque, forces for the plain PID) and
    the 0/1 mask of controlled DOFs; ``theta`` the controller's model (computed torque only);
    ``saturated`` (0/1, body DOFs) the allocation's report of the last command; ``tau_min``/``tau_max``
    the per-DOF reach; ``z_max`` the integral clamp. ``e`` is the masked error η̃ (ψ̃ wrapped) and
    ``held`` (0/1, per integrator) marks the integrators that anti-windup held this sample. τ uses the
    integral before this sample's update; z advances by forward Euler over ``dt``.
    """
    if law not in ("computed_torque", "pid"):
        raise ValueError(f"unknown law {law!r}")
    nth = model.n_theta
    s = ca.SX.sym("s", len(PID_STATE))
    x = ca.SX.sym("x", 12)
    eta, nu = x[0:6], x[6:12]
    eta_d, eta_dot_d, eta_ddot_d = ca.SX.sym("eta_d", 6), ca.SX.sym("eta_dot_d", 6), ca.SX.sym("eta_ddot_d", 6)
    nu_d = ca.SX.sym("nu_d", 6)
    under = ca.SX.sym("underactuated")
    sat = ca.SX.sym("saturated", 6)
    gains = ca.SX.sym("gains", 24)
    theta = ca.SX.sym("theta", nth)
    tau_lo, tau_hi, z_max = ca.SX.sym("tau_min", 6), ca.SX.sym("tau_max", 6), ca.SX.sym("z_max", 6)
    aw, dt = ca.SX.sym("anti_windup"), ca.SX.sym("dt")
    K_p, K_d, K_i, mask = gains[0:6], gains[6:12], gains[12:18], gains[18:24]

    ua = under > 0.5
    switched = ca.fabs(under - s[6]) > 0.5
    z = ca.vertcat(ca.if_else(switched, 0, s[0]), ca.if_else(switched, 0, s[1]), s[2:6])
    horizontal = ca.vertcat(1 - under, 1 - under, 1, 1, 1, 1)
    m = mask * horizontal
    J = kinematics_matrix(eta[3:6])
    e = eta - eta_d  # thesis (3.3)
    e = ca.vertcat(e[0:5], wrap_angle(e[5])) * m
    e_dot = (ca.mtimes(J, nu) - eta_dot_d) * m
    zm = z * m
    # the underactuated surge loop: PI on the body-frame speed, its integral in z[0]
    u_err = (nu[0] - nu_d[0]) * mask[0]
    psi_d = eta_d[5]
    # the reference's horizontal acceleration in the course frame: the first row of R_z(ψ_d)ᵀ a (model.py's R)
    udot_d = ca.mtimes(rotation_matrix(ca.vertcat(0, 0, psi_d)).T, eta_ddot_d[0:3])[0]
    k_vi = K_d[0] * ca.if_else(K_p[0] > 0, K_i[0] / K_p[0], 0)  # K_d ω_i: the speed loop's integral gain
    pid_n = K_p * e + K_d * e_dot + K_i * zm
    if law == "computed_torque":
        a_n = eta_ddot_d - pid_n
        a_b = model.body_acceleration(eta, nu, a_n)  # aᵇ = J⁻¹(aⁿ − J̇ν), thesis §3.1.1
        a_u = udot_d - K_d[0] * u_err - k_vi * z[0] * mask[0]
        a_b = ca.vertcat(ca.if_else(ua, a_u, a_b[0]), ca.if_else(ua, 0, a_b[1]), a_b[2:6])
        tau = model.inverse_dynamics_theta(eta, nu, a_b, theta)  # τ = M aᵇ + C ν + D ν + g …, the nominal model
    else:
        tau = -ca.mtimes(J.T, pid_n)  # Fossen 2011 §12.2: Jᵀ maps the NED error force into the body
        tau_u = -K_d[0] * u_err - k_vi * z[0] * mask[0]
        tau = ca.vertcat(ca.if_else(ua, tau_u, tau[0]), ca.if_else(ua, 0, tau[1]), tau[2:6])

    # anti-windup: a DOF is limited beyond its reach or when the allocation left it short
    lim_b = ca.fmax(sat, ca.fmax(tau > tau_hi, tau < tau_lo))
    lim_xy = ca.fmax(lim_b[0], lim_b[1])
    lim = ca.vertcat(ca.if_else(ua, lim_b[0], lim_xy), lim_xy, lim_b[2:6])
    rate = ca.vertcat(ca.if_else(ua, u_err, e[0]), e[1:6])
    cand = z + dt * rate
    grows = ca.fabs(cand) > ca.fabs(z)
    held = (aw > 0.5) * lim * grows  # ArduPilot AC_PID::update_i: at a limit the integrator may only shrink
    keep = ca.vertcat(ca.if_else(ua, mask[0], m[0]), m[1:6])  # integrators of masked DOFs stay at zero
    z_next = ca.if_else(held > 0.5, z, cand)
    z_next = ca.fmin(ca.fmax(z_next, -z_max), z_max) * keep
    s_next = ca.vertcat(z_next, under)
    return ca.Function(
        "pid_step",
        [s, x, eta_d, eta_dot_d, eta_ddot_d, nu_d, under, sat, gains, theta, tau_lo, tau_hi, z_max, aw, dt],
        [s_next, tau, e, held * keep],
        ["s", "x", "eta_d", "eta_dot_d", "eta_ddot_d", "nu_d", "underactuated", "saturated", "gains", "theta",
         "tau_min", "tau_max", "z_max", "anti_windup", "dt"],
        ["s_next", "tau", "e", "held"],
    )


class PID:
    """The fixed-gain baseline as a runtime object: ``step(t, x, ref) -> tau``.

    Parameters
    ----------
    model : VesselModel
        The controller's model (thesis form): the inverse dynamics of the computed torque.
    config : PIDConfig
        Resolved (:meth:`PIDConfig.resolved`): ``omega``, ``integral_limit`` and ``controlled`` set.
    dt : float
        Controller period, s (the integrator's Euler step).
    theta : array_like, optional
        The controller's θ (default: the model's nominal θ).
    tau_bounds : (ndarray, ndarray), optional
        Per-DOF reach (τ_min, τ_max), N and N·m (default: unbounded; see :func:`dof_reach`).
    params : VesselParameters, optional
        The vessel, so that :meth:`set_failed` recomputes the reach without a failed thruster.
    failed : tuple of str
        Thrusters failed from the start (with ``params``).
    native : bool
        Call the compiled step through ctypes; ``False`` calls the CasADi Function.

    Attributes
    ----------
    function : casadi.Function
        :func:`pid_step_function` for ``config.law``.
    state : ndarray, shape (7,)
        (z = ∫η̃ dt, the previous underactuated flag), :data:`PID_STATE`.
    gains : ndarray, shape (24,)
        K_p, K_d, K_i and the controlled mask, as the Function takes them.
    info : dict
        ``held`` (integrators held this sample), ``limited`` (1 if any integrator was held), ``e_norm``.
    """

    outputs = "tau"

    def __init__(self, model: VesselModel, config: PIDConfig, dt: float, theta=None, tau_bounds=None,
                 params=None, failed=(), native: bool = True):
        if config.omega is None or config.controlled is None or config.integral_limit is None:
            raise ValueError("PID needs a resolved PIDConfig (PIDConfig.resolved)")
        self.model = model
        self.config = config
        self.dt = float(dt)
        self.theta = np.array(model.theta_nominal if theta is None else theta, dtype=float).ravel()
        M = np.array(ca.DM(model.mass_matrix(ca.DM(self.theta))))
        D = self.theta[model.theta_index("D_l_1"):model.theta_index("D_l_6") + 1]
        kp, kd, ki = design_gains(np.diag(M), D, config.omega, config.zeta, config.integral_ratio, config.law)
        self.gains = np.concatenate([kp, kd, ki, np.asarray(config.controlled, float)])
        self.params = params
        self.failed = tuple(failed)
        if tau_bounds is None and params is not None:
            tau_bounds = self._reach(self.failed)
        lo, hi = tau_bounds if tau_bounds is not None else (np.full(6, -np.inf), np.full(6, np.inf))
        self.tau_min, self.tau_max = np.asarray(lo, float).copy(), np.asarray(hi, float).copy()
        self.z_max = np.asarray(config.integral_limit, float)
        self.state = np.zeros(len(PID_STATE))
        self.saturated = np.zeros(6)
        self.underactuated = False
        self._actuation = None
        self.function = pid_step_function(model, config.law)
        self._native = None
        if native:
            so = compile_functions([self.function], "rovctl_pid")
            self._native = NativeFunction(so, self.function)
            self._bind_constants()
        self.info = {"held": 0.0, "limited": 0.0, "e_norm": 0.0}

    def _reach(self, failed):
        from ..vessel.thrusters import force_bounds, thrust_configuration

        return dof_reach(thrust_configuration(self.params), *force_bounds(self.params, failed))

    def _constants(self):
        return (self.gains, self.theta, self.tau_min, self.tau_max, self.z_max,
                1.0 if self.config.anti_windup else 0.0, self.dt)

    def _bind_constants(self):
        for i, v in enumerate(self._constants(), start=8):
            self._native.set_input(i, v)

    def set_underactuated(self, flag: bool = True) -> None:
        """Switch the horizontal plane to the underactuated law (lateral thruster failed, AUV layout)."""
        self.underactuated = bool(flag)

    def set_failed(self, names) -> None:
        """Thrusters ``names`` have failed: the per-DOF reach of the anti-windup test without them."""
        self.failed = tuple(names)
        if self.params is not None:
            self.tau_min, self.tau_max = self._reach(self.failed)
            if self._native is not None:
                self._bind_constants()

    def bind_actuation(self, actuation) -> None:
        """Read the allocation's outcome before each step (``saturated``: the DOFs it left short).

        ``actuation`` is the loop's :class:`~rovctl.mission.loop.Actuation`; a DOF is short when the
        commanded τ_i and the allocated T u differ by more than ``SHORT_SHARE`` of its reach.
        """
        self._actuation = actuation

    def _allocation_short(self) -> np.ndarray:
        act = self._actuation
        if act is None or act.generalised:  # generalised actuation: the reach test is exact
            return self.saturated
        got = act.chain.T @ act.u_cmd
        reach = np.maximum(np.minimum(np.abs(self.tau_min), np.abs(self.tau_max)), 1.0)
        return (np.abs(act.tau_cmd - got) > SHORT_SHARE * reach).astype(float)

    def reset(self) -> None:
        """Restart the integrators from zero."""
        self.state = np.zeros(len(PID_STATE))

    def step(self, t: float, x, ref) -> np.ndarray:
        """One controller sample: τ (6,) for state ``x`` (12,) and reference ``ref``; the integral advances by dt."""
        ua = 1.0 if self.underactuated else 0.0
        sat = self._allocation_short()
        if self._native is not None:
            s_next, tau, e, held = self._native.call_first(self.state, x, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d,
                                                           ref.nu_d, ua, sat)
        else:
            out = self.function(self.state, x, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d, ua, sat,
                                *self._constants())
            s_next, tau, e, held = (np.array(v, dtype=float) for v in out)
        self.state = np.array(s_next, dtype=float).ravel()
        n_held = float(np.sum(held))
        self.info["held"] = n_held
        self.info["limited"] = float(n_held > 0)
        self.info["e_norm"] = float(np.linalg.norm(np.ravel(e)))
        return np.array(tau, dtype=float).ravel()
