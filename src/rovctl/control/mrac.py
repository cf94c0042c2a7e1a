"""Model-reference adaptive control, thesis ch. 3 (Fossen 2002 §7.?; Slotine and Li 1991).

Control law, thesis (3.1)–(3.6):

    η̃ = η − η_d,  η̃̇ = J(Θ)ν − η̇_d                                      (3.3)
    aⁿ = η̈_d − K_d η̃̇ − K_p η̃                                           (3.2)
    aᵇ = J⁻¹(Θ)(aⁿ − J̇ν)                                                 (thesis §3.1.1)
    τ  = Φ(η, ν, aᵇ) θ̂                                                   (3.1), (3.4)
    s  = η̃̇ + λ₀ η̃                                                        (3.6)
    θ̂̇ = −Γ Φᵀ J⁻¹ s          (dead-zone: θ̂̇ = 0 while ‖s‖ < Δ)        (3.5), (3.10)

Φ is the model's derived regressor (``VesselModel.regressor``), never written by hand.

Sign of the adaptation law: with θ̃ = θ̂ − θ the closed loop obeys
M J⁻¹(η̃̈ + K_d η̃̇ + K_p η̃) = −Φ θ̃ ... written in the thesis as (3.9) with the sign of the gains
printed wrongly (a typo, see minerva-notes.md). For the Lyapunov function
V = ½ sᵀ J⁻ᵀ M J⁻¹ s + ½ θ̃ᵀ Γ⁻¹ θ̃ the cross term sᵀ J⁻ᵀ Φ θ̃ is cancelled by
θ̂̇ = −Γ Φᵀ J⁻¹ s; the + sign makes it grow (the notes' reference implementation diverged with +).
``tests/test_mrac.py`` checks the sign against the error dynamics.

Frame of the constant disturbance (``disturbance_frame``): in the thesis w (θ entries w_1 … w_6) is a
body-frame generalised force, so a current fixed in NED must be re-learnt after every turn. With
``"ned"`` the force entries w_1 … w_3 are an NED force f_n and enter as Rᵀ(Θ) f_n: by the chain rule the
regressor's w columns become Φ_w · blkdiag(Rᵀ(Θ), I₃), and θ̂̇ = −ΓΦᵀJ⁻¹s (3.5) with this Φ estimates a
force that does not turn with the vehicle. The moment entries w_4 … w_6 stay in the body frame: the
plant's current acts through the diagonal damping at the origin (a force, no lever arm), while the
constant moments left to w — thruster moment biases, the Munk yaw moment of the relative flow — are
fixed to the hull or flip with the heading, which an NED moment vector does not represent either; about
the vertical axis the two frames coincide at small φ, θ; and rotating K, M would couple roll and pitch
adaptation across each turn (on Minerva pitch is not actuated).

Robustness additions (off in the thesis reproduction): parameter projection onto a box
[θ_min, θ_max] (Ioannou and Sun 1996 §8.5.5) and σ-modification θ̂̇ += −σΓ(θ̂ − θ̂₀) (Ioannou and
Kokotović 1983).

The whole step — errors, commanded acceleration, J̇ν, Φ, τ, the adaptation law, dead-zone,
σ-modification and projection — is one CasADi Function, compiled once and called through ctypes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from ..vessel.codegen import NativeFunction, compile_functions
from ..config import REQUIRED, Field, Schema, Table, boolean, choice, list_of, number, string, vector
from ..errors import InputError
from ..io import read_toml, dump_toml, write_text
from ..vessel.model import VesselModel, kinematics_matrix
from ..vessel.model import wrap_angle

__all__ = ["MRAC_SCHEMA", "MRACConfig", "MRAC", "load_theta_file", "save_theta_file"]

_GROUP_NAMES = ("M", "D_l", "D_q", "K_cd", "restoring", "w")


@dataclass(frozen=True)
class MRACConfig:
    """Gains and options of the adaptive controller (scenario table ``[controller.mrac]``).

    Attributes
    ----------
    K_p, K_d, lambda_0 : ndarray, shape (6,)
        Diagonals of the proportional and derivative gains and of λ₀ (thesis §4.2).
    Gamma : dict
        Adaptation gain per parameter group (M, D_l, D_q, K_cd, restoring, w); Γ is diagonal.
    dead_zone : float
        Δ of (3.10): no adaptation while ‖s‖ < Δ.
    sigma : float
        σ-modification leakage (0: off).
    projection : bool
        Project θ̂ onto [theta_min, theta_max] (bounds relative to the nominal θ).
    projection_fraction : float
        Half-width of the box as a fraction of |θ_nominal| (plus ``projection_floor``).
    adapt : tuple of str
        Parameter groups that adapt; the others keep their initial value.
    zero_groups : tuple of str
        Groups removed from the controller (θ̂ = 0 and no adaptation), e.g. ``K_cd`` in the sea trial.
    theta_hat_init : str
        ``"nominal"`` (θ̂₀ = the model file's θ), ``"zero"``, or a path to a θ file written by
        ``rovctl run --save-theta`` (relative to the scenario file).
    disturbance_frame : str
        ``"body"`` (the thesis: w_1 … w_6 a body-frame force and moment) or ``"ned"`` (w_1 … w_3 an NED
        force, entering through Rᵀ(Θ); the moments stay body-frame). See the module docstring.
    controlled : ndarray of bool, shape (6,)
        The DOFs under feedback. In an uncontrolled DOF (pitch with Minerva's thrusters, see
        docs/allocation.md) η̃, η̃̇ and s are zeroed: no feedback, no adaptation from its error; its
        τ entry is still the model's feed-forward and the allocation weights it.
    """

    K_p: np.ndarray
    K_d: np.ndarray
    lambda_0: np.ndarray
    Gamma: dict = field(default_factory=lambda: {g: 0.5 for g in _GROUP_NAMES})
    dead_zone: float = 0.1
    sigma: float = 0.0
    projection: bool = False
    projection_fraction: float = 1.0
    projection_floor: float = 50.0
    adapt: tuple = _GROUP_NAMES
    zero_groups: tuple = ()
    theta_hat_init: str = "nominal"
    disturbance_frame: str = "body"
    controlled: np.ndarray = field(default_factory=lambda: np.ones(6, dtype=bool))

    @classmethod
    def from_table(cls, t: Table) -> "MRACConfig":
        """Validate a ``[controller.mrac]`` table (:data:`MRAC_SCHEMA`)."""
        return cls.from_dict(t.data, t.source, t.path)

    @classmethod
    def from_dict(cls, d, source="<dict>", where: str = "controller.mrac") -> "MRACConfig":
        """Validate a ``[controller.mrac]`` table (:data:`MRAC_SCHEMA`)."""
        return cls(**MRAC_SCHEMA.parse(d, source, where))

    def to_dict(self) -> dict:
        """The table with every default filled in (for the resolved scenario.toml)."""
        return MRAC_SCHEMA.dump(self)


_DOFS = ("surge", "sway", "heave", "roll", "pitch", "yaw")
_FRAMES = ("body", "ned")


def _gamma(v, source, key) -> dict:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        g = number(ge=0.0).check(v, source, key)
        return {name: g for name in _GROUP_NAMES}
    return Schema(key, {g: number(0.5, ge=0.0) for g in _GROUP_NAMES}).parse(v, source)


def _gains(doc):
    return vector(6, REQUIRED, doc, ge=0.0, broadcast=True)


MRAC_SCHEMA = Schema("controller.mrac", {
    "K_p": _gains("proportional gain diagonal (thesis §4.2)"),
    "K_d": _gains("derivative gain diagonal"),
    "lambda_0": _gains("λ₀ diagonal"),
    "Gamma": Field("any", 0.5, "adaptation gain: one number, or a table per group M, D_l, D_q, K_cd, restoring, w",
                   parser=_gamma, text="number ≥ 0 or table by group"),
    "dead_zone": number(0.1, "dead zone on the tracking error s", ge=0.0),
    "sigma": number(0.0, "σ-modification leakage (0: off)", ge=0.0),
    "projection": boolean(False, "project θ̂ onto a box around the nominal θ"),
    "projection_fraction": number(1.0, "half-width of the box as a fraction of |θ_nominal|", ge=0.0),
    "projection_floor": number(50.0, "plus this absolute half-width", ge=0.0),
    "adapt": list_of(choice(_GROUP_NAMES), list(_GROUP_NAMES), "parameter groups that adapt", convert=tuple),
    "zero_groups": list_of(choice(_GROUP_NAMES), [], "groups removed from the controller (θ̂ = 0)",
                           convert=tuple),
    "theta_hat_init": string("nominal", '"nominal", "zero" or a θ file (rovctl run --save-theta)'),
    "disturbance_frame": choice(_FRAMES, "body",
                                'frame of the constant disturbance ŵ: "body" (thesis) or "ned" (w_1…w_3 an NED force)'),
    "controlled_dofs": list_of(choice(_DOFS), list(_DOFS), "the DOFs under feedback", attr="controlled",
                               convert=lambda v: np.array([d in v for d in _DOFS]),
                               unparse=lambda m: [d for d, c in zip(_DOFS, m) if c]),
}, doc="the thesis MRAC")
"""The ``[controller.mrac]`` table, declared once."""


def load_theta_file(path, model: VesselModel) -> np.ndarray:
    """θ from a file written by :func:`save_theta_file` (``[theta]`` table, values by name).

    Names missing from the file keep the model's nominal value; unknown names are an error.
    """
    data = read_toml(path)
    if set(data) != {"theta"} and "theta" not in data:
        raise InputError("expected a [theta] table of parameter values by name", path)
    table = data["theta"]
    th = np.array(model.theta_nominal, dtype=float)
    for k, v in table.items():
        if k not in model.theta_names:
            raise InputError(f"unknown parameter (θ has {len(model.theta_names)} names, e.g. M_11, D_l_1)", path, f"theta.{k}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise InputError(f"must be a finite number, got {v!r}", path, f"theta.{k}")
        th[model.theta_index(k)] = float(v)
    return th


def save_theta_file(path, model: VesselModel, theta, note: str = "") -> Path:
    """Write θ by name (a ``[theta]`` table), atomically."""
    header = "# θ̂ written by rovctl (values by parameter name, SI units)\n"
    if note:
        header += "".join(f"# {line}\n" for line in note.splitlines())
    text = header + dump_toml({"theta": model.theta_dict(theta)})
    return write_text(path, text)


def mrac_step_function(model: VesselModel, disturbance_frame: str = "body") -> ca.Function:
    """The MRAC law as one CasADi Function (derived from the model's regressor).

    ``disturbance_frame`` (``MRACConfig.disturbance_frame``) is baked in when the Function is built, so
    its inputs and outputs are the same for both frames: ``"body"`` is the thesis's Φ; with ``"ned"`` the
    columns of w_1 … w_3 are the model's w columns times Rᵀ(Θ) (the force is an NED force; see the
    module docstring).

    ``mrac_step(x[12], eta_d[6], eta_dot_d[6], eta_ddot_d[6], nu_d[6], theta_hat[nθ], underactuated,
    gains[24], gamma[nθ], dead_zone, sigma, theta_0[nθ], theta_min[nθ], theta_max[nθ], dt)
    -> (tau[6], theta_hat_next[nθ], s[6], adapting)``

    ``gains`` stacks K_p, K_d, λ₀ diagonals and the 0/1 mask of controlled DOFs (24 entries).

    ``underactuated`` (0 or 1) switches the horizontal plane to a vehicle without sway authority
    (the lateral thruster failed): surge tracks the guidance's speed u_d in the body frame,
    aᵇ_u = u̇_d − K_d,surge (u − u_d), the sway acceleration demand is zero, and the horizontal
    position errors neither feed back nor adapt — integral LOS guidance steers the path through ψ_d. The adaptation is integrated with forward Euler over
    the controller period ``dt`` (the controller's own discretisation), then projected onto the box.
    """
    nth = model.n_theta
    x = ca.SX.sym("x", 12)
    eta, nu = x[0:6], x[6:12]
    eta_d, eta_dot_d, eta_ddot_d = ca.SX.sym("eta_d", 6), ca.SX.sym("eta_dot_d", 6), ca.SX.sym("eta_ddot_d", 6)
    nu_d = ca.SX.sym("nu_d", 6)
    th = ca.SX.sym("theta_hat", nth)
    under = ca.SX.sym("underactuated")
    gains = ca.SX.sym("gains", 24)
    gamma = ca.SX.sym("gamma", nth)
    dz, sigma, dt = ca.SX.sym("dead_zone"), ca.SX.sym("sigma"), ca.SX.sym("dt")
    th0, lo, hi = ca.SX.sym("theta_0", nth), ca.SX.sym("theta_min", nth), ca.SX.sym("theta_max", nth)
    K_p, K_d, lam, mask = gains[0:6], gains[6:12], gains[12:18], gains[18:24]

    J = kinematics_matrix(eta[3:6])
    horizontal = ca.vertcat(1 - under, 1 - under, 1, 1, 1, 1)
    mask = mask * horizontal
    e = eta - eta_d  # thesis (3.3)
    e = ca.vertcat(e[0:5], wrap_angle(e[5])) * mask
    e_dot = (ca.mtimes(J, nu) - eta_dot_d) * mask
    a_n = eta_ddot_d - K_d * e_dot - K_p * e  # thesis (3.2)
    a_b = model.body_acceleration(eta, nu, a_n)  # aᵇ = J⁻¹(aⁿ − J̇ν)
    # underactuated horizontal plane: a surge-speed loop in the body frame, no sway demand
    psi_d = eta_d[5]
    udot_d = ca.cos(psi_d) * eta_ddot_d[0] + ca.sin(psi_d) * eta_ddot_d[1]
    a_surge = udot_d - K_d[0] * (nu[0] - nu_d[0])
    a_b = ca.vertcat(ca.if_else(under > 0.5, a_surge, a_b[0]), ca.if_else(under > 0.5, 0, a_b[1]), a_b[2:6])
    Phi = model.regressor(eta, nu, a_b)  # Φ(aᵇ, ν, η), thesis (3.4)
    if disturbance_frame == "ned":
        Phi = ca.mtimes(Phi, _ned_disturbance_map(model, eta[3:6]))
    elif disturbance_frame != "body":
        raise ValueError(f"disturbance_frame must be one of {_FRAMES}, got {disturbance_frame!r}")
    tau = ca.mtimes(Phi, th)  # thesis (3.1)
    s = e_dot + lam * e  # thesis (3.6)
    Jinv_s = model.J_inverse(eta[3:6]) @ s
    s_norm = ca.norm_2(s)
    adapting = s_norm >= dz  # dead-zone, thesis (3.10)
    th_dot = -gamma * ca.mtimes(Phi.T, Jinv_s) * adapting  # thesis (3.5)
    th_dot += -sigma * gamma * (th - th0)  # σ-modification
    th_next = ca.fmin(ca.fmax(th + dt * th_dot, lo), hi)  # projection onto the box
    return ca.Function(
        "mrac_step",
        [x, eta_d, eta_dot_d, eta_ddot_d, nu_d, th, under, gains, gamma, dz, sigma, th0, lo, hi, dt],
        [tau, th_next, s, adapting],
        ["x", "eta_d", "eta_dot_d", "eta_ddot_d", "nu_d", "theta_hat", "underactuated", "gains", "gamma",
         "dead_zone", "sigma", "theta_0", "theta_min", "theta_max", "dt"],
        ["tau", "theta_hat_next", "s", "adapting"],
    )


def _ned_disturbance_map(model: VesselModel, Theta) -> ca.SX:
    """∂θ_body/∂θ, nθ × nθ: the identity but for w, whose force part is an NED force f_n (w_b = Rᵀ(Θ) f_n).

    Φ_ned = Φ · this matrix (chain rule): the w_1 … w_3 columns become Φ_w Rᵀ(Θ), R from the model.
    """
    nth = model.n_theta
    w = [model.theta_index(n) for n in model.theta_groups()["w"]]
    if len(w) != 6 or w != list(range(w[0], w[0] + 6)):
        raise ValueError("the model's w group must be six consecutive θ entries")
    block = ca.diagcat(model.R(Theta).T, ca.SX.eye(3))
    return ca.diagcat(ca.SX.eye(w[0]), block, ca.SX.eye(nth - w[0] - 6))


class MRAC:
    """The thesis MRAC as a runtime object: ``step(t, x, ref) -> tau``.

    Parameters
    ----------
    model : VesselModel
        The controller's model (thesis form): gives Φ and the nominal θ.
    config : MRACConfig
    dt : float
        Controller period, s (the adaptation's Euler step).
    theta_hat0 : array_like, optional
        Initial θ̂; by default from ``config.theta_hat_init`` ("nominal" or "zero").
    native : bool
        Call the compiled step through ctypes (fast); ``False`` calls the CasADi Function.
    """

    outputs = "tau"

    def __init__(self, model: VesselModel, config: MRACConfig, dt: float, theta_hat0=None, native: bool = True):
        self.model = model
        self.config = config
        self.dt = float(dt)
        groups = model.theta_groups()
        nth = model.n_theta
        if theta_hat0 is None:
            if config.theta_hat_init == "zero":
                theta_hat0 = np.zeros(nth)
            elif config.theta_hat_init == "nominal":
                theta_hat0 = np.array(model.theta_nominal)
            else:
                raise InputError("theta_hat_init must be 'nominal', 'zero' or a θ file resolved by the scenario")
        th0 = np.array(theta_hat0, dtype=float).ravel()
        if th0.shape != (nth,):
            raise InputError(f"θ̂₀ must have {nth} entries")
        gamma = np.zeros(nth)
        for g, names in groups.items():
            idx = [model.theta_index(n) for n in names]
            if g in config.adapt and g not in config.zero_groups:
                gamma[idx] = config.Gamma[g]
            if g in config.zero_groups:
                th0[idx] = 0.0
        self.gamma = gamma
        width = config.projection_fraction * np.abs(model.theta_nominal) + config.projection_floor
        if config.projection:
            self.theta_min = np.minimum(model.theta_nominal - width, th0)
            self.theta_max = np.maximum(model.theta_nominal + width, th0)
        else:
            self.theta_min = np.full(nth, -np.inf)
            self.theta_max = np.full(nth, np.inf)
        self.gains = np.concatenate([config.K_p, config.K_d, config.lambda_0, config.controlled.astype(float)])
        self.theta_0 = th0.copy()
        self.theta_hat = th0.copy()
        self._native = None
        if native:
            so = compile_functions([self._fn], "rovctl_mrac")
            self._native = NativeFunction(so, self._fn)
            self._bind_constants()
        self.info = {"adapting": 0.0, "s_norm": 0.0}

    underactuated = False

    @cached_property
    def _fn(self) -> ca.Function:  # built on first use: a cached compiled loop never needs the graph
        return mrac_step_function(self.model, self.config.disturbance_frame)

    @property
    def function(self) -> ca.Function:
        """The law, :func:`mrac_step_function` of the controller's model."""
        return self._fn

    def _constants(self):
        c = self.config
        return (self.gains, self.gamma, c.dead_zone, c.sigma, self.theta_0, self.theta_min, self.theta_max, self.dt)

    def _bind_constants(self):
        for i, v in enumerate(self._constants(), start=7):
            self._native.set_input(i, v)

    def set_underactuated(self, flag: bool = True) -> None:
        """Switch the horizontal plane to the underactuated law (lateral thruster failed)."""
        self.underactuated = bool(flag)

    def reset(self, theta_hat=None) -> None:
        """Restart the adaptation from θ̂₀ (or from ``theta_hat``)."""
        self.theta_hat = self.theta_0.copy() if theta_hat is None else np.array(theta_hat, float)

    def step(self, t: float, x, ref) -> np.ndarray:
        """One controller sample: τ for state ``x`` (12,) and reference ``ref``; θ̂ advances by dt."""
        ua = 1.0 if self.underactuated else 0.0
        if self._native is not None:
            tau, th_next, s, adapting = self._native.call_first(x, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d,
                                                                ref.nu_d, self.theta_hat, ua)
        else:
            out = self._fn(x, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d, ref.nu_d, self.theta_hat, ua,
                           *self._constants())
            tau, th_next, s, adapting = (np.array(v, dtype=float) for v in out)
        self.theta_hat = th_next.ravel().copy()
        self.info["adapting"] = float(adapting.flat[0])
        self.info["s_norm"] = float(np.sqrt(s.ravel() @ s.ravel()))
        return tau.ravel().copy()
