"""The vessel dynamics, written once in CasADi symbolics.

This is the only module of rovctl that writes an equation of motion. Everything else — the
regressor Φ, the integrators, the observer, the NMPC, the generated C code — is derived from a
:class:`VesselModel` by a function that takes the model.

Equations
---------
Thesis form (default, reproduces the 2007 thesis exactly, thesis (2.1)–(2.3)):

    η̇ = J(Θ) ν
    M ν̇ + D_l ν + D_q |ν| ν + K_cd (η − η_cd) + g(η) = τ + w

Extended form (the truth plant of later issues; each term can be switched separately with
:class:`ModelOptions`): Coriolis and centripetal terms C_RB(ν)ν + C_A(ν_r)ν_r (Fossen 2011
Thm 3.2 and eq. 6.43), damping on the velocity relative to a current ν_r = ν − ν_c with
ν_c = [R(Θ)ᵀ v_c; 0] for a constant NED current v_c (Fossen 2011 §10.3), and the mooring force
of the translational spring rotated into the body frame, R(Θ)ᵀ K_p (p − p_cd):

    M_RB ν̇ + M_A ν̇_r + C_RB(ν)ν + C_A(ν_r)ν_r + D(ν_r)ν_r + m(η) + g(η) = τ + w + τ_ext

The parameter vector θ
----------------------
The model is linear in a named parameter vector θ (``VesselModel.theta_names``): the 21 distinct
entries of the symmetric M (``M_ij``, i ≤ j, 1-based, row-major), the diagonals of D_l, D_q and
K_cd (``D_l_i``, ``D_q_i``, ``K_cd_i``), the four restoring parameters ``W_minus_B``,
``xgW_minus_xbB``, ``ygW_minus_ybB``, ``zgW_minus_zbB`` (thesis §2.2.3), and w (``w_i``).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from ..errors import InputError, ModelError
from .params import ETA_NAMES, NU_NAMES, STATE_NAMES, TAU_NAMES, VesselParameters

__all__ = [
    "ModelOptions",
    "VesselModel",
    "THESIS",
    "EXTENDED",
    "rotation_matrix",
    "rotation",
    "point_force_wrench",
    "rotations",
    "angular_transform",
    "kinematics_matrix",
    "skew",
    "wrap_angle",
    "coriolis_from_mass",
]


@dataclass(frozen=True)
class ModelOptions:
    """Which terms beyond the thesis model are on.

    Attributes
    ----------
    coriolis : bool
        Add C_RB(ν)ν + C_A(ν_r)ν_r.
    relative_current : bool
        Damping (and added mass) act on ν_r = ν − ν_c.
    rotated_mooring : bool
        The translational cable spring acts in NED and is rotated into the body frame.
    """

    coriolis: bool = False
    relative_current: bool = False
    rotated_mooring: bool = False

    @classmethod
    def from_form(cls, form: "str | ModelOptions") -> "ModelOptions":
        if isinstance(form, ModelOptions):
            return form
        if form == "thesis":
            return THESIS
        if form == "extended":
            return EXTENDED
        raise InputError(f"unknown model form {form!r}; use 'thesis' or 'extended'", key="form")

    @property
    def name(self) -> str:
        if self == THESIS:
            return "thesis"
        if self == EXTENDED:
            return "extended"
        on = [k for k in ("coriolis", "relative_current", "rotated_mooring") if getattr(self, k)]
        return "custom(" + ",".join(on) + ")"


THESIS = ModelOptions()
EXTENDED = ModelOptions(coriolis=True, relative_current=True, rotated_mooring=True)


# --------------------------------------------------------------------------------------------
# kinematics (Fossen 2011 §2.2)


def wrap_angle(a):
    """An angle (rad) wrapped to [−π, π): a − 2π ⌊(a + π) / 2π⌋, for numbers, numpy arrays and CasADi
    expressions alike (its derivative is 1 almost everywhere). The one angle wrap of rovctl."""
    two_pi = 2.0 * np.pi
    if isinstance(a, float):  # the guidance's per-sample scalars: no numpy round trip
        return a - two_pi * math.floor((a + math.pi) / two_pi)
    if isinstance(a, (ca.SX, ca.MX, ca.DM)):
        return a - two_pi * ca.floor((a + np.pi) / two_pi)
    return a - two_pi * np.floor((a + np.pi) / two_pi)


def skew(a):
    """Skew-symmetric matrix S(a) with S(a) b = a × b (Fossen 2011 eq. 2.10)."""
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def rotation_matrix(Theta):
    """R(Θ) = R_z(ψ) R_y(θ) R_x(φ), body to NED (Fossen 2011 eq. 2.18)."""
    phi, th, psi = Theta[0], Theta[1], Theta[2]
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(th), ca.sin(th)
    cpsi, spsi = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth),
        ca.horzcat(spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi),
        ca.horzcat(-sth, cth * sphi, cth * cphi),
    )


_ROTATION: list = []


def point_force_wrench(r, f):
    """τ = [f; r × f]: the generalised force (6,) of the force ``f`` (3,) acting at the point ``r`` (3,), both in
    the body frame — the force and its moment about the body origin. The one home of that law: a thruster's
    column of T, the tether's and the applied pull's τ_ext, the load cell's feed-forward. CasADi symbols or
    matrices give a CasADi column, numbers a numpy array."""
    if isinstance(f, (ca.SX, ca.MX, ca.DM)) or isinstance(r, (ca.SX, ca.MX, ca.DM)):
        return ca.vertcat(f, ca.cross(r, f))
    f = np.asarray(f, dtype=float)
    return np.concatenate([f, np.cross(np.asarray(r, dtype=float), f)])


def rotation(Theta) -> np.ndarray:
    """R(Θ) for numbers, shape (3, 3): :func:`rotation_matrix` through one cached Function (no twin)."""
    if not _ROTATION:
        T = ca.SX.sym("Theta", 3)
        _ROTATION.append(ca.Function("R", [T], [rotation_matrix(T)], ["Theta"], ["R"]))
    return _ROTATION[0](np.asarray(Theta, dtype=float)).full()


def rotations(Thetas) -> np.ndarray:
    """R(Θ) for many poses at once, shape (n, 3, 3): the same Function, mapped over the rows of ``Thetas`` (n, 3)."""
    T = np.asarray(Thetas, dtype=float).reshape(-1, 3)
    if T.shape[0] == 0:
        return np.zeros((0, 3, 3))
    rotation(np.zeros(3))
    with _ROTATIONS_LOCK:
        if len(_ROTATION) == 1:  # one map of a fixed width, built once: a map per n costs 5 ms to build
            buf, trigger = _ROTATION[0].map(_ROTATIONS_BLOCK).buffer()
            arg, res = np.zeros((_ROTATIONS_BLOCK, 3)), np.empty((_ROTATIONS_BLOCK, 3, 3))
            buf.set_arg(0, memoryview(arg))
            buf.set_res(0, memoryview(res))
            _ROTATION.append((buf, trigger, arg, res))
    # evaluated into numpy memory through the Function's buffer (CasADi's DM in and out cost 3× the
    # evaluation: 20 ms against 5 ms for a survey's 5 752 poses); the input (3, n) column-major is the
    # poses' rows, the output (3, 3n) column-major holds R_i's columns: res[i, c, r] = R_i[r, c]
    _, trigger, arg, res = _ROTATION[1]
    n = T.shape[0]
    out = np.empty((n, 3, 3))
    with _ROTATIONS_LOCK:  # one buffer per process: threads (a Dask worker's) take turns
        for a in range(0, n, _ROTATIONS_BLOCK):
            k = min(_ROTATIONS_BLOCK, n - a)
            arg[:k] = T[a:a + k]
            trigger()
            out[a:a + k] = res[:k]
    return out.transpose(0, 2, 1)


#: poses per evaluation of :func:`rotations` (the last block's unused rows hold the block before's poses)
_ROTATIONS_BLOCK = 1024
_ROTATIONS_LOCK = threading.Lock()


def angular_transform(Theta):
    """T(Θ) with Θ̇ = T(Θ) ω, zyx Euler angles (Fossen 2011 eq. 2.28); singular at θ = ±π/2."""
    phi, th = Theta[0], Theta[1]
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    cth, tth = ca.cos(th), ca.tan(th)
    return ca.vertcat(
        ca.horzcat(1, sphi * tth, cphi * tth),
        ca.horzcat(0, cphi, -sphi),
        ca.horzcat(0, sphi / cth, cphi / cth),
    )


def angular_transform_inverse(Theta):
    """T(Θ)⁻¹ in closed form (Fossen 2011 eq. 2.30)."""
    phi, th = Theta[0], Theta[1]
    cphi, sphi = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(th), ca.sin(th)
    return ca.vertcat(
        ca.horzcat(1, 0, -sth),
        ca.horzcat(0, cphi, cth * sphi),
        ca.horzcat(0, -sphi, cth * cphi),
    )


def kinematics_matrix(Theta):
    """J(Θ) = blkdiag(R(Θ), T(Θ)), η̇ = J(Θ)ν (thesis (2.1), Fossen 2011 eq. 2.40)."""
    return ca.diagcat(rotation_matrix(Theta), angular_transform(Theta))


def coriolis_from_mass(M, nu):
    """C(ν) from a symmetric inertia matrix M (Fossen 2011 Thm 3.2 / eq. 6.43).

    C(ν) = [[0, −S(M11ν1 + M12ν2)], [−S(M11ν1 + M12ν2), −S(M21ν1 + M22ν2)]]; skew-symmetric, so
    it does no work. Linear in the entries of M.
    """
    nu1, nu2 = nu[0:3], nu[3:6]
    M11, M12, M21, M22 = M[0:3, 0:3], M[0:3, 3:6], M[3:6, 0:3], M[3:6, 3:6]
    a = ca.mtimes(M11, nu1) + ca.mtimes(M12, nu2)
    b = ca.mtimes(M21, nu1) + ca.mtimes(M22, nu2)
    Z = ca.SX.zeros(3, 3) if isinstance(nu, ca.SX) or isinstance(M, ca.SX) else ca.MX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Z, -skew(a)), ca.horzcat(-skew(a), -skew(b)))


# --------------------------------------------------------------------------------------------
# the parameter vector θ

_UPPER = [(i, j) for i in range(6) for j in range(i, 6)]
_RESTORING_NAMES = ("W_minus_B", "xgW_minus_xbB", "ygW_minus_ybB", "zgW_minus_zbB")


def _theta_layout():
    names = [f"M_{i + 1}{j + 1}" for i, j in _UPPER]
    names += [f"D_l_{i + 1}" for i in range(6)]
    names += [f"D_q_{i + 1}" for i in range(6)]
    names += [f"K_cd_{i + 1}" for i in range(6)]
    names += list(_RESTORING_NAMES)
    names += [f"w_{i + 1}" for i in range(6)]
    return tuple(names)


THETA_NAMES = _theta_layout()
N_THETA = len(THETA_NAMES)
_GROUPS = {
    "M": slice(0, 21),
    "D_l": slice(21, 27),
    "D_q": slice(27, 33),
    "K_cd": slice(33, 39),
    "restoring": slice(39, 43),
    "w": slice(43, 49),
}


def theta_from_parameters(p: VesselParameters) -> np.ndarray:
    """The nominal θ of a parameter object, in ``THETA_NAMES`` order."""
    m_entries = [p.M[i, j] for i, j in _UPPER]
    W, B = p.W, p.B
    restoring = [W - B] + [p.r_g[k] * W - p.r_b[k] * B for k in range(3)]
    return np.concatenate([m_entries, p.D_l, p.D_q, p.K_cd, restoring, p.w]).astype(float)


def _unpack(theta):
    """Split θ (SX/MX/DM, nθ×1) into the model's matrices and vectors."""
    m = theta[_GROUPS["M"]]
    rows = []
    for i in range(6):
        row = []
        for j in range(6):
            a, b = (i, j) if i <= j else (j, i)
            row.append(m[_UPPER.index((a, b))])
        rows.append(ca.horzcat(*row))
    return {
        "M": ca.vertcat(*rows),
        "D_l": theta[_GROUPS["D_l"]],
        "D_q": theta[_GROUPS["D_q"]],
        "K_cd": theta[_GROUPS["K_cd"]],
        "restoring": theta[_GROUPS["restoring"]],
        "w": theta[_GROUPS["w"]],
    }


def _restoring(eta, r):
    """g(η) of thesis §2.2.3 (Fossen 2011 eq. 4.6) in the four linear parameters."""
    phi, th = eta[3], eta[4]
    cphi, sphi, cth, sth = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.sin(th)
    WB, xW, yW, zW = r[0], r[1], r[2], r[3]
    return ca.vertcat(
        WB * sth,
        -WB * cth * sphi,
        -WB * cth * cphi,
        -yW * cth * cphi + zW * cth * sphi,
        zW * sth + xW * cth * cphi,
        -xW * cth * sphi - yW * sth,
    )


class VesselModel:
    """A 6-DOF vessel model in CasADi, linear in the named parameter vector θ.

    Parameters
    ----------
    params : VesselParameters
        The vessel file's numbers; they give the nominal θ and the fixed quantities (η_cd, M_A).
    form : {"thesis", "extended"} or ModelOptions
        Which terms are on; ``"thesis"`` reproduces thesis (2.2) exactly.

    Notes
    -----
    States x = (η, ν) ∈ ℝ¹², input τ ∈ ℝ⁶ (body frame). Every CasADi Function has named inputs and
    outputs; functions whose name ends in ``_theta`` take θ as an input, the others use the
    nominal θ of ``params`` (folded into constants, so generated C is lean).
    """

    nx = 12
    ntau = 6

    def __init__(self, params: VesselParameters, form: "str | ModelOptions" = "thesis"):
        self.params = params
        self.options = ModelOptions.from_form(form)
        self.theta_names = THETA_NAMES
        self.theta_nominal = theta_from_parameters(params)
        self.theta_nominal.setflags(write=False)
        self.state_names = STATE_NAMES
        self.eta_names = ETA_NAMES
        self.nu_names = NU_NAMES
        self.tau_names = TAU_NAMES

    # ---- basic facts ------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.params.name

    @property
    def form(self) -> str:
        return self.options.name

    @property
    def n_theta(self) -> int:
        return N_THETA

    def theta_index(self, name: str) -> int:
        """Position of parameter ``name`` in θ (InputError if θ has no such name)."""
        try:
            return self.theta_names.index(name)
        except ValueError:
            raise InputError(f"unknown parameter {name!r} (θ has {', '.join(self.theta_names)})") from None

    def theta_groups(self) -> dict[str, list[str]]:
        """θ names by physical group: M, D_l, D_q, K_cd, restoring, w."""
        return {g: list(self.theta_names[s]) for g, s in _GROUPS.items()}

    def theta_dict(self, theta=None) -> dict[str, float]:
        """θ (nominal by default) as {name: value}."""
        th = self.theta_nominal if theta is None else np.asarray(theta, dtype=float).ravel()
        return {n: float(v) for n, v in zip(self.theta_names, th)}

    def theta_from_dict(self, values: dict, base=None) -> np.ndarray:
        """θ with the named entries of ``values`` replacing those of ``base`` (nominal)."""
        th = np.array(self.theta_nominal if base is None else base, dtype=float)
        for k, v in values.items():
            th[self.theta_index(k)] = float(v)
        return th

    def with_options(self, form) -> "VesselModel":
        """The same vessel in another form ("thesis", "extended" or ModelOptions)."""
        return VesselModel(self.params, form)

    # ---- the equations (expression builders; SX or MX) ----------------------------------------
    def mass_matrix(self, theta):
        """M(θ), 6×6."""
        return _unpack(theta)["M"]

    def inverse_dynamics_expr(self, eta, nu, nu_dot, theta, current=None, tau_ext=None):
        """τ that produces ν̇ = ``nu_dot`` at (η, ν): the left-hand side of thesis (2.2) minus w.

        With the extended options on, the Coriolis, relative-current and rotated-mooring terms are
        included. ``current`` is the NED current velocity (3), ``tau_ext`` an external force (6)
        on the right-hand side; both default to zero.
        """
        o = self.options
        pr = _unpack(theta)
        M, D_l, D_q, K, w = pr["M"], pr["D_l"], pr["D_q"], pr["K_cd"], pr["w"]
        eta_cd = ca.DM(self.params.eta_cd)
        R = rotation_matrix(eta[3:6])
        if o.relative_current and current is not None:
            v_c_b = ca.mtimes(R.T, current)  # ν_c = [Rᵀ v_c; 0] (Fossen 2011 §10.3)
            omega = nu[3:6]
            nu_c = ca.vertcat(v_c_b, 0, 0, 0)
            # d/dt(Rᵀ v_c) = −S(ω) Rᵀ v_c for a constant NED current
            nu_c_dot = ca.vertcat(-ca.cross(omega, v_c_b), 0, 0, 0)
        else:
            nu_c = ca.DM.zeros(6, 1)
            nu_c_dot = ca.DM.zeros(6, 1)
        nu_r = nu - nu_c
        M_A = ca.DM(np.diag(self.params.M_A_diagonal))
        # M_RB ν̇ + M_A ν̇_r = M ν̇ − M_A ν̇_c
        lhs = ca.mtimes(M, nu_dot) - ca.mtimes(M_A, nu_c_dot)
        # damping, thesis (2.3) with the diagonal quadratic term
        lhs += D_l * nu_r + D_q * ca.fabs(nu_r) * nu_r
        if o.coriolis:
            lhs += ca.mtimes(coriolis_from_mass(M - M_A, nu), nu)
            lhs += ca.mtimes(coriolis_from_mass(M_A, nu_r), nu_r)
        d_eta = eta - eta_cd
        if o.rotated_mooring:
            lhs += ca.vertcat(ca.mtimes(R.T, K[0:3] * d_eta[0:3]), K[3:6] * d_eta[3:6])
        else:
            lhs += K * d_eta  # thesis (2.2) literally: an NED offset in a body-frame equation
        lhs += _restoring(eta, pr["restoring"])
        rhs = w if tau_ext is None else w + tau_ext
        return lhs - rhs

    def rhs_expr(self, x, tau, theta, current=None, tau_ext=None, mass_inverse=None):
        """ẋ = f(x, τ; θ): kinematics (2.1) and kinetics (2.2) solved for ν̇.

        ``mass_inverse``, if given, is M(θ)⁻¹ computed by the caller (an integrator factorises it once per
        step instead of once per stage): ν̇ = M⁻¹ (τ − h).
        """
        eta, nu = x[0:6], x[6:12]
        zero = ca.DM.zeros(6, 1)
        # the left-hand side without the inertia term, evaluated at ν̇ = 0
        h = self.inverse_dynamics_expr(eta, nu, zero, theta, current, tau_ext)
        M = self.mass_matrix(theta)
        if mass_inverse is not None:
            nu_dot = ca.mtimes(mass_inverse, tau - h)
        elif isinstance(theta, (ca.DM, np.ndarray)):
            nu_dot = ca.mtimes(ca.DM(np.linalg.inv(np.array(ca.DM(M)))), tau - h)
        else:
            nu_dot = ca.solve(M, tau - h)
        eta_dot = ca.mtimes(kinematics_matrix(eta[3:6]), nu)
        return ca.vertcat(eta_dot, nu_dot)

    # ---- symbols ----------------------------------------------------------------------------
    @cached_property
    def _sym(self):
        return {
            "x": ca.SX.sym("x", 12),
            "eta": ca.SX.sym("eta", 6),
            "nu": ca.SX.sym("nu", 6),
            "a": ca.SX.sym("a", 6),
            "tau": ca.SX.sym("tau", 6),
            "theta": ca.SX.sym("theta", N_THETA),
            "current": ca.SX.sym("current", 3),
            "tau_ext": ca.SX.sym("tau_ext", 6),
        }

    def _theta0(self):
        return ca.DM(self.theta_nominal)

    # ---- Functions ------------------------------------------------------------------------------
    @cached_property
    def J(self) -> ca.Function:
        """J(Θ): ``J(Theta[3]) -> J[6x6]``."""
        Th = ca.SX.sym("Theta", 3)
        return ca.Function("J", [Th], [kinematics_matrix(Th)], ["Theta"], ["J"])

    @cached_property
    def R(self) -> ca.Function:
        """R(Θ): ``R(Theta[3]) -> R[3x3]``, body to NED."""
        Th = ca.SX.sym("Theta", 3)
        return ca.Function("R", [Th], [rotation_matrix(Th)], ["Theta"], ["R"])

    @cached_property
    def body_acceleration(self) -> ca.Function:
        """aᵇ = J⁻¹(aⁿ − J̇ν) (thesis §3.1.1): ``body_acceleration(eta, nu, a_n) -> a_b``.

        J̇ν is derived by differentiating J(Θ)ν along η̇ = J(Θ)ν (``ca.jtimes``), not by hand.
        """
        s = self._sym
        eta, nu = s["eta"], s["nu"]
        a_n = ca.SX.sym("a_n", 6)
        J = kinematics_matrix(eta[3:6])
        Jnu = ca.mtimes(J, nu)
        Jdot_nu = ca.jtimes(Jnu, eta, Jnu)  # (∂(Jν)/∂η) η̇, ν held fixed
        Jinv = ca.diagcat(rotation_matrix(eta[3:6]).T, angular_transform_inverse(eta[3:6]))
        a_b = ca.mtimes(Jinv, a_n - Jdot_nu)
        return ca.Function("body_acceleration", [eta, nu, a_n], [a_b], ["eta", "nu", "a_n"], ["a_b"])

    @cached_property
    def J_inverse(self) -> ca.Function:
        """J(Θ)⁻¹ = blkdiag(Rᵀ, T⁻¹): ``J_inverse(Theta[3]) -> Jinv[6x6]``."""
        Th = ca.SX.sym("Theta", 3)
        return ca.Function("J_inverse", [Th], [ca.diagcat(rotation_matrix(Th).T, angular_transform_inverse(Th))],
                           ["Theta"], ["Jinv"])

    @cached_property
    def dynamics_theta(self) -> ca.Function:
        """``dynamics_theta(x[12], tau[6], theta[nθ]) -> xdot[12]``."""
        s = self._sym
        xdot = self.rhs_expr(s["x"], s["tau"], s["theta"])
        return ca.Function("dynamics_theta", [s["x"], s["tau"], s["theta"]], [xdot], ["x", "tau", "theta"], ["xdot"])

    @cached_property
    def dynamics(self) -> ca.Function:
        """``dynamics(x[12], tau[6]) -> xdot[12]`` at the nominal θ (no current, no τ_ext)."""
        s = self._sym
        xdot = self.rhs_expr(s["x"], s["tau"], self._theta0())
        return ca.Function("dynamics", [s["x"], s["tau"]], [xdot], ["x", "tau"], ["xdot"])

    @cached_property
    def dynamics_env(self) -> ca.Function:
        """The plant: ``dynamics_env(x, tau, theta, current[3], tau_ext[6]) -> xdot``.

        ``current`` is the NED current velocity (used where ``relative_current`` is on);
        ``tau_ext`` a body-frame external force and moment (e.g. an umbilical) on the right-hand
        side.
        """
        s = self._sym
        xdot = self.rhs_expr(s["x"], s["tau"], s["theta"], s["current"], s["tau_ext"])
        return ca.Function(
            "dynamics_env",
            [s["x"], s["tau"], s["theta"], s["current"], s["tau_ext"]],
            [xdot],
            ["x", "tau", "theta", "current", "tau_ext"],
            ["xdot"],
        )

    @cached_property
    def mass_inverse(self) -> ca.Function:
        """``mass_inverse(theta) -> M_inv[6x6]``: M(θ)⁻¹ (a symbolic solve of M X = I)."""
        th = self._sym["theta"]
        return ca.Function("mass_inverse", [th], [ca.solve(self.mass_matrix(th), ca.SX.eye(6))], ["theta"],
                           ["M_inv"])

    @cached_property
    def dynamics_env_given_mass_inverse(self) -> ca.Function:
        """:attr:`dynamics_env` with M(θ)⁻¹ an input: ``(x, tau, theta, current, tau_ext, M_inv) -> xdot``.

        For integrators that hold θ over a step: M⁻¹ is then computed once per step (:attr:`mass_inverse`),
        not in every stage — a third of the operations of an RK4 period of the plant.
        """
        s = self._sym
        m_inv = ca.SX.sym("M_inv", 6, 6)
        xdot = self.rhs_expr(s["x"], s["tau"], s["theta"], s["current"], s["tau_ext"], mass_inverse=m_inv)
        return ca.Function(
            "dynamics_env_given_mass_inverse",
            [s["x"], s["tau"], s["theta"], s["current"], s["tau_ext"], m_inv],
            [xdot],
            ["x", "tau", "theta", "current", "tau_ext", "M_inv"],
            ["xdot"],
        )

    @cached_property
    def inverse_dynamics_theta(self) -> ca.Function:
        """``inverse_dynamics_theta(eta, nu, a, theta) -> tau``: τ giving ν̇ = a."""
        s = self._sym
        tau = self.inverse_dynamics_expr(s["eta"], s["nu"], s["a"], s["theta"])
        return ca.Function(
            "inverse_dynamics_theta", [s["eta"], s["nu"], s["a"], s["theta"]], [tau], ["eta", "nu", "a", "theta"], ["tau"]
        )

    @cached_property
    def inverse_dynamics(self) -> ca.Function:
        """``inverse_dynamics(eta, nu, a) -> tau`` at the nominal θ."""
        s = self._sym
        tau = self.inverse_dynamics_expr(s["eta"], s["nu"], s["a"], self._theta0())
        return ca.Function("inverse_dynamics", [s["eta"], s["nu"], s["a"]], [tau], ["eta", "nu", "a"], ["tau"])

    @cached_property
    def regressor_expr(self):
        """Φ(η, ν, a) = ∂τ/∂θ as an SX expression (6×nθ), checked linear in θ."""
        s = self._sym
        tau = self.inverse_dynamics_expr(s["eta"], s["nu"], s["a"], s["theta"])
        Phi = ca.jacobian(tau, s["theta"])
        # τ linear in θ ⇔ Φ independent of θ ⇔ ∂²τ/∂θ² = 0
        if ca.depends_on(Phi, s["theta"]):
            bad = [self.theta_names[k] for k in range(N_THETA) if ca.depends_on(Phi, s["theta"][k])]
            raise ModelError(
                "the model is not linear in θ (its Hessian in θ is not zero); nonlinear in: " + ", ".join(bad)
            )
        # the remaining part of τ must be zero: τ = Φ θ exactly
        rest = ca.simplify(tau - ca.mtimes(Phi, s["theta"]))
        if not ca.depends_on(rest, s["theta"]) and rest.is_zero() is False:
            rest_fn = ca.Function("rest", [s["eta"], s["nu"], s["a"]], [rest])
            probe = np.array(rest_fn(np.linspace(0.1, 0.6, 6), np.linspace(-0.3, 0.3, 6), np.linspace(0.2, -0.2, 6)))
            if np.abs(probe).max() > 1e-9:
                raise ModelError("τ has a part that does not depend on θ; the model must be τ = Φ(η, ν, a) θ")
        return ca.densify(Phi)

    @cached_property
    def regressor(self) -> ca.Function:
        """``regressor(eta[6], nu[6], a[6]) -> Phi[6 x nθ]`` with τ = Φ θ (thesis (3.4)).

        Derived by ``ca.jacobian`` of the inverse dynamics in θ, never by hand; raises
        :class:`~rovctl.errors.ModelError` if the model is not linear in θ.
        """
        s = self._sym
        return ca.Function("regressor", [s["eta"], s["nu"], s["a"]], [self.regressor_expr], ["eta", "nu", "a"], ["Phi"])

    @cached_property
    def restoring(self) -> ca.Function:
        """``restoring(eta) -> g`` at the nominal θ, thesis §2.2.3."""
        eta = self._sym["eta"]
        r = self._theta0()[_GROUPS["restoring"]]
        return ca.Function("restoring", [eta], [_restoring(eta, r)], ["eta"], ["g"])

    def linearize(self, x0=None, tau0=None):
        """A, B of ẋ ≈ A (x − x0) + B (τ − τ0) at the nominal θ (Jacobians of ``dynamics``)."""
        x0 = np.zeros(12) if x0 is None else np.asarray(x0, float)
        tau0 = np.zeros(6) if tau0 is None else np.asarray(tau0, float)
        s = self._sym
        f = self.dynamics(s["x"], s["tau"])
        AB = ca.Function("AB", [s["x"], s["tau"]], [ca.jacobian(f, s["x"]), ca.jacobian(f, s["tau"])])
        A, B = AB(x0, tau0)
        return np.array(A), np.array(B)

    def equilibrium_force(self, eta=None) -> np.ndarray:
        """τ that holds the vessel still at η (ν = 0, ν̇ = 0): K_cd(η − η_cd) + g(η) − w."""
        eta = np.zeros(6) if eta is None else np.asarray(eta, float)
        return np.array(self.inverse_dynamics(eta, np.zeros(6), np.zeros(6))).ravel()

    def __repr__(self) -> str:
        return f"VesselModel({self.name!r}, form={self.form!r}, n_theta={self.n_theta})"
