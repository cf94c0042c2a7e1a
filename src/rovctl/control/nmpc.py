"""Constrained nonlinear MPC derived from the vessel model, with the thruster forces as inputs.

The optimal control problem (direct multiple shooting, Bock & Plitt 1984) over N steps of length
dt, solved every sample from the measured state x̂:

    min   Σ_{k=0}^{N-1} ½‖x_k − x_r,k‖²_Q + ½‖u_k − u_r,k‖²_R + ½‖u_k − u_{k−1}‖²_S
          + ½‖x_N − x_r,N‖²_P
    s.t.  x_0 = x̂,   u_{−1} = u_applied (the input applied at the previous sample)
          x_{k+1} = F(x_k, u_k, d̂)       F: one RK4 step of ẋ = f(x, T u, d̂)  (model.dynamics_env)
          u_min ≤ u_k ≤ u_max            asymmetric bounds from the rpm limit (force_bounds)
          |u_k − u_{k−1}| ≤ ρ dt         optional thruster rate limits ρ (N/s)
          |φ_k|, |θ_k| ≤ φ_max (k ≥ 1)   the attitude envelope (PLAN_ATTITUDE_LIMIT; docs/nmpc.md §3)

* u ∈ ℝ⁵ are the thruster forces (N) and τ = T u (thesis (5.1)) is applied inside the dynamics, so
  saturation and a failed thruster (zero bounds) are respected by construction.
* The reference over the horizon is extrapolated from the current guidance reference:
  η_r,k = η_d + k·dt·η̇_d, ν_r,k = ν_d, with ψ_d unwrapped to lie within π of the measured ψ so that
  the heading error ψ_k − ψ_r,k is the wrapped error.
* u_r,k is the feed-forward thrust T⁺ τ_ff with τ_ff the inverse dynamics of the prediction model at its own θ (``_inverse_dynamics``: η_r,k, ν_d, 0; the
  force that holds the reference velocity against damping, restoring force, the cable spring and
  w), allocated by the pseudo-inverse over the healthy thrusters and clipped to the bounds
  (``effort_reference = "feedforward"``); or zero (``"zero"``). Penalising u − u_r rather than u
  removes the steady-state offset a plain effort penalty would cause against the constant w.
* The input rate: by default (``rate_on = "first"``) S and the rate limits act on u_0 − u_applied,
  the change that is actually applied at this sample (u_applied is a parameter, so the term is
  stage-wise and the rate limit is a box on u_0). With ``rate_on = "horizon"`` they act on every
  u_k − u_{k−1}; to keep the stage-wise structure that HPIPM needs, the previous input is then
  carried as five extra states, z_k = [x_k; u_{k−1}], z_{k+1} = [F(x_k, u_k); u_k], and the rate
  limits are stage constraints. The first form keeps 12 states per stage and is ≈ 2.5× faster.
* Offset-free tracking (Pannocchia & Rawlings 2003; Maeder, Borrelli & Morari 2009): d̂ ∈ ℝ⁶ is a
  body-frame force estimate, a parameter held constant over the horizon, entering the prediction as
  the model's external force (``dynamics_env(x, τ, θ, 0, d̂)``) and the steady-state target
  (η_s, ν_s, u_r) of every stage: u_r,k = T_W⁺(τ_ff,k − d̂) with the roll and pitch at which the
  restoring moment balances that thrust (:meth:`NMPCController._steady_target`). It comes from the EKF's bias states when the scenario runs the observer
  (:meth:`NMPCController.set_disturbance`), otherwise from the controller's own estimator on the
  states it is given (``[disturbance] model = "force"``, :func:`disturbance_step_function`):

      d̂⁺ = d̂ + α G⁺ (ν − F_ν(x₋, u₋, d̂)),   G = ∂F_ν/∂d (≈ dt M⁻¹),   α = 1 − exp(−dt / T_d)

  the one-step prediction error of the same F mapped back to a force and low-passed with time
  constant T_d (a discrete generalised-momentum observer). In steady state the prediction error is
  zero, so the model with d̂ reproduces the plant and x = x_r, u = u_r is its equilibrium: no offset
  from a constant current, force or parameter error (docs/nmpc.md).
* Underactuated (:meth:`NMPCController.set_underactuated`: the lateral thruster failed, or the AUV
  layout): the guidance is integral LOS, whose η_d[:2] is the vehicle's projection on the path and
  whose ν_d has no sway (``rovctl.guidance.los.IntegralLOSGuidance``); the weights on x, y and v are
  zero (a parameter of the QP), so the cross-track error is corrected by ILOS through ψ_d alone,
  and the terminal P is the DARE of the system without x, y and with no weight on v; the surge
  weight is multiplied by :data:`UNDERACTUATED_SURGE_FACTOR` (the along-path speed's only anchor
  once x, y have no weight). The target keeps the guidance's attitude, its pseudo-inverse gives Y no weight (ILOS's crab takes the sway
  force), and d̂ is used in all six DOFs (:data:`UNDERACTUATED_DOFS`; docs/nmpc.md, §2).
* Every model term of the target, the hover point and the DARE is at the prediction model's θ
  (the controller's ``theta``), never the vessel file's nominal (docs/nmpc.md, §2).
* P is the solution of the discrete algebraic Riccati equation of the model linearised at a hover
  point (``terminal = "dare"``; exact LQR tail for the linearised model) or a multiple of Q. The
  DARE is solved at the heading ψ_lin of the linearisation point and rotated to the reference
  heading at the end of the horizon (exact for the kinematics; the thesis's NED cable spring in the
  body-frame equation makes it approximate).

Solvers
-------
``"rti"``
    The real-time iteration (Diehl, Bock & Schlöder 2005): the trajectory of the previous sample is
    shifted by one step, the dynamics are linearised along it (preparation), and one structured QP
    with the Gauss–Newton Hessian is solved in the step Δ = w − w̄ (feedback). The cost is
    quadratic in w, so the Gauss–Newton Hessian is the exact Hessian of the cost (the dynamics'
    curvature is what is neglected). Variables are ordered [z_0 u_0 z_1 u_1 … z_N] and the
    constraints [gap_0 rate_0 gap_1 rate_1 …] with gap_k = F(z_k, u_k) − z_{k+1} linearised, as
    HPIPM needs; z_0 is fixed to the measurement by its bounds. The QP is solved in the problem's
    own units (the weights make a 0.1 m error cost as much as a 100 N thrust deviation, see
    mpc/default.toml); it is not rescaled by its gradient: dividing the cost by ‖∇J‖∞ ≈ 5·10⁴ at
    the start of a survey made the effort block of the Hessian ≈ 2·10⁻⁸ and HPIPM stalled at its
    iteration limit (the 1–3 failures per survey run of issue #11). The step form keeps the QP
    well conditioned at any absolute position (e.g. UTM coordinates). ``max_iter`` > 1 repeats the
    linearise-and-solve step (a full-step Gauss–Newton SQP). After a failed solve the next
    linearisation is along a simulation of the shifted inputs from the measured state, not along
    the (possibly unconverged) shifted states. QP solvers: HPIPM (default) or any
    ``ca.conic`` plugin (``osqp``, ``qpoases``, ``qrqp``). With ``compile = true`` the sample is
    compiled to C (cached by a hash of its code in ``rovctl.vessel.codegen.cache_dir()``): with HPIPM
    the estimator, the preparation and the QP are one C call (:meth:`NMPCController._rti_function`,
    linked against the HPIPM in CasADi's wheel, or statically against an HPIPM/BLASFEO built for the CPU
    in ``$ROVCTL_HPIPM_PREFIX``: the same QP and iterations, the call ≈ 1.6–1.8× faster; docs/nmpc.md
    §4), otherwise the preparation alone.
``"ipopt"``
    The same NLP solved by IPOPT to convergence (the reference).
``"sqp"``
    CasADi's ``sqpmethod`` with the same constant Gauss–Newton Hessian and the structured QP
    solver, ``max_iter`` iterations.

Every solve's status is checked. On failure (solver status, an exception, or non-finite numbers)
the controller applies the shifted previous solution, logs a warning on the ``rovctl.control.nmpc`` logger
and carries on.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np
import scipy.linalg

from ..config import Field, Schema, boolean, choice, integer, list_of, number, table, vector
from ..errors import InputError
from ..vessel.integrators import rk4_step
from ..io import read_toml
from ..vessel.params import TAU_NAMES
from ..vessel.thrusters import force_bounds, thrust_configuration
from ..vessel.model import wrap_angle

__all__ = ["NMPC_SCHEMA", "NMPCConfig", "NMPCController", "dare_terminal_cost", "input_weights",
           "disturbance_step_function", "linear_discretisation"]

_LOG = logging.getLogger(__name__)

SOLVERS = ("rti", "ipopt", "sqp")
# HPIPM's residual tolerances (stationarity, equality, inequality, complementarity)
def _hpipm_options(tol: float) -> dict:
    """HPIPM's options: residual tolerances (stationarity, equality, inequality, complementarity)."""
    return {"mode": "speed", "iter_max": 100, "res_g_max": tol, "res_b_max": tol, "res_d_max": tol,
            "res_m_max": tol}
QP_SOLVERS = ("hpipm", "osqp", "qpoases", "qrqp")
#: QP solvers whose compiled RTI is one C call per sample (estimator, preparation and QP); the others
#: call the compiled preparation and CasADi's QP interface one after the other
FUSED_QP_SOLVERS = ("hpipm",)
#: names of the DOFs of the disturbance estimate, in τ order
DOF_NAMES = ("X", "Y", "Z", "K", "M", "N")
#: weights of the DOFs X, Y, Z, K, M, N in the least-squares thrust target u_r = T_W⁺ (τ_ff − d̂)
_TARGET_WEIGHT = (1.0, 1.0, 1.0, 1e-3, 1e-3, 1.0)
#: DOFs of d̂ that the prediction and the target use in underactuated mode (ILOS steers the rest)
UNDERACTUATED_DOFS = DOF_NAMES
#: whether the underactuated target tilts to the roll/pitch that balances its thrust
UNDERACTUATED_TILT = False
#: bound on every predicted |roll|, |pitch| of the plan (rad; stages 1…N, a box in the QP and the NLP):
#: the attitude envelope within which the plan is flown and linearised. Without it, RTI plans in the
#: first second of the robustness campaign (8 m above the depth reference, d̂ in its start-up transient,
#: ±50 % plant errors) pitched to 1–95 rad — surge thrust tilts Minerva (τ_M = 0.42 τ_X against a
#: restoring 121.5 N·m/rad) — and the QPs linearised along them stalled HPIPM (samples 15, 23, 26, 49;
#: docs/nmpc.md §3). 0.8 rad: above anything the vehicle flies (measured |φ|, |θ| ≤ 0.26 rad in the first
#: 5 s of the campaign's runs), below the 1.2 rad at which 1 of those 100 start-ups still stalled (sample 52)
PLAN_ATTITUDE_LIMIT = 0.8
#: after an HPIPM QP that did not converge, solve the same QP once more in HPIPM's "robust" mode (iterative
#: refinement; CasADi's interface, not the compiled call) before the fallback: the robustness campaign's run 94
#: stalled HPIPM at t = 965.7 s, braking from 0.3 m/s to the survey's end point with two thrusters at their
#: bounds; the same QP converges in 8–9 robust iterations (docs/nmpc.md §3). Samples whose first QP converges
#: never take this path, so their runs are unchanged.
RETRY_ROBUST = True
#: ``info["at_bound"]`` counts the healthy thrusters whose u_0 is within this of a bound, N
AT_BOUND_TOL = 1e-3
#: factor on the surge-velocity weight in underactuated mode (q_u = 100 → 2000 s²/m² with
#: mpc/default.toml: the along-path speed's weight once x and y have none; first 300 s of the AUV
#: survey with 0.3 m/s at 45°: cross-track RMS 0.074 m against 0.129 m with factor 1)
UNDERACTUATED_SURGE_FACTOR = 20.0


# --------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class NMPCConfig:
    """Set-up of the NMPC (loaded from ``mpc/*.toml``).

    Attributes
    ----------
    N : int
        Horizon, steps.
    dt : float
        Step, s (the controller's sample time).
    rk4_substeps : int
        RK4 substeps inside one step of the prediction model.
    q_eta : tuple of 6 float
        Weights on η − η_r (x, y, z in 1/m², φ, θ, ψ in 1/rad²); the stage cost is ½ eᵀQe.
    q_nu : tuple of 6 float
        Weights on ν − ν_r (s²/m², s²/rad²).
    r_effort : tuple of 5 float
        Weights on u − u_r, 1/N² per thruster.
    r_rate : tuple of 5 float
        Weights on u_k − u_{k−1}, 1/N² per thruster (a step, not a derivative).
    rate_on : {"first", "horizon"}
        ``"first"``: the rate term and rate limits act on u_0 − u_applied only (the change actually
        applied; 12 states per stage). ``"horizon"``: on every u_k − u_{k−1}, with u_{k−1} carried as
        5 extra states (17 per stage; HPIPM's cost grows ≈ (17/12)³).
    terminal : str or float
        ``"dare"`` (P from the DARE of the linearised model) or a factor c ≥ 0 with P = c·Q.
    effort_reference : {"feedforward", "zero"}
        What u is penalised against.
    solver : {"rti", "ipopt", "sqp"}
    qp_solver : {"hpipm", "osqp", "qpoases", "qrqp"}
    max_iter : int or None
        Iterations per sample: QP iterations of "rti" / "sqp", the iteration limit of IPOPT.
        None: 1 for "rti" and "sqp", 500 for "ipopt" (see :attr:`iterations`).
    tol : float
        Convergence tolerance of IPOPT / sqpmethod.
    qp_tol : float
        Tolerance of the QP solver on its residuals (HPIPM: stationarity, equality, inequality,
        complementarity), in the cost's own units (see the module docstring).
    compile : bool
        Compile the real-time iteration to C (cached). With HPIPM the disturbance estimator, the
        preparation and the QP are one compiled call per sample (:meth:`NMPCController._rti_function`);
        with the other QP solvers the preparation is compiled and the QP goes through CasADi.
    rate_limit : None, "vessel" or tuple of 5 float
        Thruster rate limits ρ, N/s: none, the vessel file's ``rate_limit`` per thruster, or given.
    disturbance : {"force", "none"}
        ``"force"``: a body-frame force estimate d̂ in the prediction and the target (offset-free
        NMPC); ``"none"``: the nominal model alone (a steady offset τ_d/D under a constant force).
    disturbance_time_constant : float
        T_d of the controller's own disturbance estimator, s.
    disturbance_dofs : tuple of str
        DOFs of d̂, a subset of X, Y, Z, K, M, N in τ order.
    source : str
        Where the configuration came from (for error messages).
    """

    N: int = 20
    dt: float = 0.1
    rk4_substeps: int = 1
    q_eta: tuple = (1000.0, 1000.0, 1000.0, 10.0, 10.0, 500.0)
    q_nu: tuple = (100.0, 100.0, 100.0, 1.0, 1.0, 50.0)
    r_effort: tuple = (1e-3,) * 5
    r_rate: tuple = (1e-2,) * 5
    rate_on: str = "first"
    terminal: object = "dare"
    effort_reference: str = "feedforward"
    solver: str = "rti"
    qp_solver: str = "hpipm"
    max_iter: int | None = None
    tol: float = 1e-8
    qp_tol: float = 1e-6
    compile: bool = False
    rate_limit: object = None
    disturbance: str = "force"
    disturbance_time_constant: float = 1.0
    disturbance_dofs: tuple = DOF_NAMES
    source: str = field(default="<defaults>", compare=False)

    # ---- construction ---------------------------------------------------------------------
    @classmethod
    def from_file(cls, path) -> "NMPCConfig":
        """Read an ``mpc/*.toml`` file; unknown sections or keys are :class:`InputError`."""
        return cls.from_dict(read_toml(path), source=str(Path(path)))

    @classmethod
    def from_dict(cls, d: Mapping, source="<dict>") -> "NMPCConfig":
        """Build from the TOML layout ``[horizon] [weights] [solver] [constraints]`` (:data:`NMPC_SCHEMA`)."""
        if not isinstance(d, Mapping):
            raise InputError("expected a table", source)
        cfg = cls(**NMPC_SCHEMA.parse(d, source), source=str(source))
        order = [DOF_NAMES.index(n) for n in cfg.disturbance_dofs]
        if not order or order != sorted(set(order)):
            raise InputError("must be distinct, non-empty and in τ order X, Y, Z, K, M, N", source,
                             "disturbance.dofs")
        if not ca.has_conic(cfg.qp_solver):
            raise InputError(f"this CasADi build has no {cfg.qp_solver!r} plugin", source, "solver.qp")
        return cfg

    def to_dict(self) -> dict:
        """The set-up as its TOML layout, every default filled in."""
        return NMPC_SCHEMA.dump(self)

    @property
    def iterations(self) -> int:
        """``max_iter`` resolved: 1 for the real-time schemes, 500 for IPOPT if not given."""
        if self.max_iter is not None:
            return self.max_iter
        return 500 if self.solver == "ipopt" else 1

    def replace(self, **changes) -> "NMPCConfig":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def _terminal(v, source, key):
    if v == "dare":
        return v
    if isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 and math.isfinite(v):
        return float(v)
    raise InputError('expected "dare" or a non-negative factor of Q', source, key)


def _rate_limit(v, source, key):
    if v in ("none", None):
        return None
    if v == "vessel":
        return v
    return tuple(float(x) for x in vector(5, gt=0.0, broadcast=True).check(v, source, key))


def _weights(n, default, doc, unit, attr):
    return vector(n, default, doc, unit=unit, ge=0.0, le=1e12, broadcast=True, attr=attr,
                  convert=lambda a: tuple(float(x) for x in a))


NMPC_SCHEMA = Schema("", {
    "horizon": table(Schema("horizon", {
        "N": integer(20, "horizon, steps (at most 500: the QP grows with N, and 500 steps of 0.1 s are 50 s)",
                     ge=1, le=500),
        "dt": number(0.1, "prediction step", unit="s", gt=0.0),
        "rk4_substeps": integer(1, "RK4 substeps per step of the prediction model", ge=1),
    }, doc="prediction horizon"), flatten=True),
    "weights": table(Schema("weights", {
        "eta": _weights(6, [1000.0, 1000.0, 1000.0, 10.0, 10.0, 500.0], "weights on η − η_r", "1/m², 1/rad²",
                        "q_eta"),
        "nu": _weights(6, [100.0, 100.0, 100.0, 1.0, 1.0, 50.0], "weights on ν − ν_r", "s²/m², s²/rad²", "q_nu"),
        "effort": _weights(None, [1e-3] * 5, "weights on u − u_r, one or one per thruster", "1/N²", "r_effort"),
        "rate": _weights(None, [1e-2] * 5, "weights on u_k − u_{k−1}, one or one per thruster", "1/N²", "r_rate"),
        "rate_on": choice(("first", "horizon"), "first", "rate term on u_0 − u_applied only, or on the horizon"),
        "terminal": Field("any", "dare", '"dare" (DARE of the linearisation) or a factor c ≥ 0 with P = c·Q',
                          parser=_terminal, text='`"dare"` or number ≥ 0'),
        "effort_reference": choice(("feedforward", "zero"), "feedforward", "what u is penalised against"),
    }, doc="cost"), flatten=True),
    "solver": table(Schema("solver", {
        "method": choice(SOLVERS, "rti", "real-time iteration, IPOPT to convergence, or sqpmethod", attr="solver"),
        "qp": choice(QP_SOLVERS, "hpipm", "QP solver of rti / sqp", attr="qp_solver"),
        "max_iter": integer(None, "iterations per sample (default: 1 for rti/sqp, 500 for ipopt)", ge=1),
        "tol": number(1e-8, "IPOPT / sqpmethod tolerance", gt=0.0),
        "qp_tol": number(1e-6, "QP residual tolerance (relative)", gt=0.0),
        "compile": boolean(False, "compile the real-time iteration to C, cached (with hpipm: estimator, "
                                  "preparation and QP in one call per sample)"),
    }, doc="solver"), flatten=True),
    "constraints": table(Schema("constraints", {
        "rate_limit": Field("any", None, 'thruster rate limits: "none", "vessel" or 5 positive numbers',
                            unit="N/s", parser=_rate_limit, text='`"none"`, `"vessel"` or 5 numbers > 0'),
    }, doc="constraints"), flatten=True),
    "disturbance": table(Schema("disturbance", {
        "model": choice(("force", "none"), "force",
                        "a body-frame force estimate held over the horizon (offset-free), or none",
                        attr="disturbance"),
        "time_constant": number(1.0, "T_d of the controller's disturbance estimator (used without the observer)",
                                unit="s", gt=0.0, attr="disturbance_time_constant"),
        "dofs": list_of(choice(DOF_NAMES), list(DOF_NAMES), "DOFs of the force estimate, in τ order",
                        attr="disturbance_dofs", convert=tuple),
    }, doc="disturbance model (Pannocchia & Rawlings 2003)"), flatten=True),
}, doc="an NMPC set-up (mpc/*.toml)")
"""The NMPC set-up file, declared once: parsing, the resolved dump and the docs."""


# --------------------------------------------------------------------------------------------
# linear-quadratic helpers (the terminal cost, and the LQR that the tests compare with)


def linear_discretisation(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: [[Φ, Γ], [0, I]] = expm([[A, B], [0, 0]]·dt).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    dt : float
        Sample time, s.

    Returns
    -------
    Phi : ndarray, shape (n, n)
    Gamma : ndarray, shape (n, m)
    """
    n, m = B.shape
    E = np.zeros((n + m, n + m))
    E[:n, :n] = A
    E[:n, n:] = B
    Ed = scipy.linalg.expm(E * dt)
    return Ed[:n, :n], Ed[:n, n:]


#: the smallest diagonal weight, as a fraction of the largest, of a DARE that is not detectable without one
DARE_WEIGHT_FLOOR = 1e-6


def dare_terminal_cost(Phi, Gamma, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """P and the LQR gain K (u = −K x) of x⁺ = Φx + Γu with stage cost ½xᵀQx + ½uᵀRu.

    Inputs that do not act (zero columns of Γ, e.g. a failed thruster) must have R > 0. A state with no
    weight whose mode lies near the unit circle (a lightly damped sway velocity with its weight off in the
    underactuated mode, an unweighted pitch) leaves the symplectic pencil without a stable deflating
    subspace; then the DARE is solved with every diagonal weight raised to at least
    :data:`DARE_WEIGHT_FLOOR` × the largest (makes the pair detectable; the tail's cost changes by that
    fraction at most).
    """
    try:
        P = scipy.linalg.solve_discrete_are(Phi, Gamma, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        floor = DARE_WEIGHT_FLOOR * float(np.max(np.diag(Q)))
        P = scipy.linalg.solve_discrete_are(Phi, Gamma, Q + np.diag(np.maximum(floor - np.diag(Q), 0.0)), R)
    K = np.linalg.solve(R + Gamma.T @ P @ Gamma, Gamma.T @ P @ Phi)
    return 0.5 * (P + P.T), K


# --------------------------------------------------------------------------------------------
# the controller


def disturbance_step_function(F: ca.Function, E: np.ndarray) -> ca.Function:
    """The controller's disturbance estimator as one step Function (state first).

    ``nmpc_disturbance(d[6], x_prev[12], u_prev[m], x[12], alpha) -> d_next[6]``::

        e  = ν − F_ν(x_prev, u_prev, d)             the one-step prediction error of the velocities
        G  = ∂F_ν/∂d · E                             (6 × n_d; ≈ dt M⁻¹ E for a small step)
        d⁺ = d + α E (GᵀG)⁻¹ Gᵀ e                    the force that explains e, low-passed (α ∈ (0, 1])

    A discrete generalised-momentum observer built on the prediction model ``F(x, u, d)`` itself
    (the NMPC's RK4 step of ``model.dynamics_env``), so estimator and predictor cannot disagree:
    when e = 0 the model with d̂ reproduces the measured step exactly.

    Parameters
    ----------
    F : casadi.Function
        ``F(x[12], u[m], d[6]) -> x_next[12]``.
    E : ndarray, shape (6, n_d)
        Selection of the estimated DOFs (columns of the identity).
    """
    m = F.size1_in(1)
    d = ca.SX.sym("d", 6)
    x_prev = ca.SX.sym("x_prev", 12)
    u_prev = ca.SX.sym("u_prev", m)
    x = ca.SX.sym("x", 12)
    alpha = ca.SX.sym("alpha")
    nu_pred = F(x_prev, u_prev, d)[6:12]
    G = ca.mtimes(ca.jacobian(nu_pred, d), ca.DM(E))
    e = x[6:12] - nu_pred
    db = ca.solve(ca.mtimes(G.T, G), ca.mtimes(G.T, e))
    d_next = d + alpha * ca.mtimes(ca.DM(E), db)
    return ca.Function("nmpc_disturbance", [d, x_prev, u_prev, x, alpha], [d_next],
                       ["d", "x_prev", "u_prev", "x", "alpha"], ["d_next"])


@dataclass
class _Layout:
    """Index bookkeeping of w = [z_0 u_0 z_1 u_1 … z_{N−1} u_{N−1} z_N]."""

    N: int
    nz: int
    nu: int
    nx: int = 12

    @property
    def nw(self) -> int:
        """Number of decision variables."""
        return self.N * (self.nz + self.nu) + self.nz

    def z(self, k: int) -> slice:
        """Slice of z_k in w."""
        s = k * (self.nz + self.nu)
        return slice(s, s + self.nz)

    def u(self, k: int) -> slice:
        """Slice of u_k in w."""
        s = k * (self.nz + self.nu) + self.nz
        return slice(s, s + self.nu)

    def index_u(self) -> np.ndarray:
        """Positions of u_0 … u_{N−1} in w."""
        return np.concatenate([np.arange(self.nw)[self.u(k)] for k in range(self.N)])



def input_weights(config: "NMPCConfig", n_inputs: int) -> "NMPCConfig":
    """``config`` with one effort and one rate weight per input (a single weight repeated ``n_inputs``
    times); an :class:`InputError` naming the file when a list has another length. The scenario's
    preflight calls it too, so a set-up that does not fit the vessel stops before any run starts."""
    if len(config.r_effort) == 1 or len(config.r_rate) == 1:  # one weight for every thruster
        config = config.replace(
            r_effort=tuple(config.r_effort) * (n_inputs if len(config.r_effort) == 1 else 1),
            r_rate=tuple(config.r_rate) * (n_inputs if len(config.r_rate) == 1 else 1))
    if len(config.r_effort) != n_inputs or len(config.r_rate) != n_inputs:
        raise InputError(f"effort and rate weights need {n_inputs} entries (one per thruster) or one for all, "
                         f"got {len(config.r_effort)} and {len(config.r_rate)}", config.source, "weights")
    return config


class NMPCController:
    """Nonlinear MPC on the thruster forces, derived from a :class:`~rovctl.vessel.model.VesselModel`.

    Parameters
    ----------
    model : VesselModel
        The prediction model (its ``dynamics``, or ``dynamics_theta`` at ``theta``).
    config : NMPCConfig
    failed : sequence of str
        Names of failed thrusters (zero force bounds).
    theta : array_like, shape (nθ,), optional
        Model parameters for the prediction (default: the model's nominal θ).
    linearization : (x (12,), u (5,)), optional
        Where the terminal DARE is solved (default: hover at the origin, ψ = 0, with the
        least-squares thrust that holds it).

    Attributes
    ----------
    outputs : str
        ``"thrust"``: :meth:`step` returns the five thruster forces, N.
    info : dict
        After each step: ``solve_time_s``, ``status``, ``iterations``, ``failed``, ``at_bound``
        (healthy thrusters whose u_0 is within :data:`AT_BOUND_TOL` of a bound), ``cost`` (J at the
        returned solution), ``qp_iterations`` (inner QP-solver iterations of "rti"; 0 from the compiled
        real-time iteration, whose C does not report them), and for "rti" the
        split of the time into ``preparation_time_s`` (linearisation along the shifted trajectory)
        and ``feedback_time_s`` (the QP; with the one-call compiled RTI the whole call, and the
        preparation NaN); ``solve_time_s`` is the whole ``step``.
    thruster_names : tuple of str
    u_min, u_max : ndarray, shape (5,)
        Current force bounds, N (read-only arrays: :meth:`set_failed` replaces them).
    plan_x : ndarray, shape (N + 1, 12)
        Predicted states of the last solution (None before the first step; made when first read).
    plan_u : ndarray, shape (N, 5)
        Planned thruster forces of the last solution, N (likewise).
    """

    outputs = "thrust"

    def __init__(self, model, config: NMPCConfig | None = None, failed=(), theta=None, linearization=None,
                 tau_max=None):
        self.model = model
        self.config = config = config or NMPCConfig()
        p = model.params
        # ``tau_max`` (6,) switches to generalised actuation: the inputs are τ itself, boxed per DOF
        # (the thesis simulation, which had no thruster model); infinite limits become 1e5 N / N·m
        self.generalised = tau_max is not None
        if self.generalised:
            self._tau_max = np.minimum(np.asarray(tau_max, float).ravel(), 1e5)
            if self._tau_max.shape != (6,) or np.any(self._tau_max <= 0):
                raise InputError("tau_max must be 6 positive limits", key="tau_max")
            self.thruster_names = TAU_NAMES
            self.T = np.eye(6)
            config = self.config = config.replace(r_effort=(float(np.mean(config.r_effort)),) * 6,
                                                  r_rate=(float(np.mean(config.r_rate)),) * 6, rate_limit=None)
        else:
            self.thruster_names = p.thruster_names
            self.T = thrust_configuration(p)
        nu = self.T.shape[1]
        self.nu = nu
        config = self.config = input_weights(config, nu)
        self.theta = None if theta is None else np.asarray(theta, float).ravel()
        if self.theta is not None and self.theta.size != model.n_theta:
            raise InputError(f"theta must have {model.n_theta} entries, got {self.theta.size}", key="theta")
        # rate limits, N/s
        if config.rate_limit is None:
            rate = None
        elif config.rate_limit == "vessel":
            rate = np.array([t.rate_limit for t in p.thrusters], float)
            rate = None if np.all(np.isinf(rate)) else rate
        else:
            rate = np.asarray(config.rate_limit, float)
        self.rate_limit = rate
        # the whole-horizon rate term needs u_{k−1} as extra states; "first" keeps 12 states
        self.augmented = config.rate_on == "horizon" and bool(np.any(np.asarray(config.r_rate) > 0)
                                                               or rate is not None)
        nz = 12 + (nu if self.augmented else 0)
        self.L = _Layout(config.N, nz, nu)
        self._iu = self.L.index_u()
        # φ, θ of the predicted states z_1 … z_N (bounded by PLAN_ATTITUDE_LIMIT)
        self._iatt = np.concatenate([np.arange(self.L.z(k).start, self.L.z(k).start + 2) + 3
                                     for k in range(1, self.L.N + 1)])
        self._f = self._prediction_rhs()
        self.F = rk4_step(self._f, config.dt, config.rk4_substeps, name="nmpc_rk4")  # F(x, u, d)
        self._simulate = self.F.mapaccum("nmpc_rollout", config.N)
        self._E = np.eye(6)[:, [DOF_NAMES.index(n) for n in config.disturbance_dofs]]
        self._estimator = disturbance_step_function(self.F, self._E)
        self._alpha = 1.0 - math.exp(-config.dt / config.disturbance_time_constant)
        self._Q = np.diag(np.concatenate([config.q_eta, config.q_nu]))
        self._R = np.diag(config.r_effort)
        self._S = np.diag(config.r_rate)
        self._linearization = linearization
        self._P0, self._psi_lin = self._terminal_weight(linearization)
        self._P0_under = self._terminal_weight(linearization, underactuated=True)[0]
        self._build_problem()
        self._tmpl = None  # the constant parts of the bounds and parameters (_templates)
        self._failed: tuple = ()
        self.underactuated = False
        self.set_failed(failed)
        self.reset()

    def prepare(self) -> "NMPCController":
        """Build the solver now (compile the real-time iteration, create the QP / NLP solver), so that
        the first :meth:`step` is not charged with it. Returns self."""
        if self.config.solver == "rti":
            if self._fused_rti() is None:
                self._prep_function()
            self._qp()
        elif self.config.solver in ("ipopt", "sqp"):
            self._nlp_solver()
        return self

    # ---- public API ---------------------------------------------------------------------------
    def reset(self, u_prev=None) -> None:
        """Forget the previous solution (the next step starts cold); u_prev is the applied input."""
        self._w = None
        self._t_prev = None
        self.u_prev = np.zeros(self.nu) if u_prev is None else np.clip(np.asarray(u_prev, float).ravel(), self.u_min,
                                                                           self.u_max)
        self._plan_w = self._plan_xu = None  # the last solution, and plan_x, plan_u made from it (_plan)
        self.info = {"solve_time_s": 0.0, "status": "not started", "iterations": 0, "failed": False,
                     "at_bound": 0, "cost": float("nan")}
        self.n_failures = 0
        self._qp_iterations = 0
        self._phase_times = [0.0, 0.0]
        self._reinitialise = False
        self.disturbance = np.zeros(6)
        self._external_disturbance = False
        self._x_prev = None

    def set_failed(self, names) -> None:
        """Declare thrusters failed (zero bounds) from now on; ``()`` restores all of them."""
        names = tuple(names)
        if self.generalised:
            if names:
                raise InputError("generalised actuation has no thrusters to fail", key="failed")
            u_min, u_max = -self._tau_max, self._tau_max.copy()
        else:
            u_min, u_max = force_bounds(self.model.params, names)
        # read-only, so that they change only by rebinding, which :meth:`_templates` sees
        self.u_min, self.u_max = _frozen(u_min), _frozen(u_max)
        self._failed = tuple(self.model.params.thruster(n).name for n in names)
        healthy = np.array([n not in self._failed for n in self.thruster_names])
        self._healthy = _frozen(healthy)
        self._Tpinv = _frozen(self._target_pinv())
        if hasattr(self, "u_prev"):
            # a failed thruster gives no force from now on, whatever it gave before
            self.u_prev = np.clip(self.u_prev, self.u_min, self.u_max)
            if self._w is not None:
                self._plan()  # plan_x, plan_u of the last solution as it was, before its inputs are clipped here
                for k in range(self.L.N):
                    self._w[self.L.u(k)] = np.clip(self._w[self.L.u(k)], self.u_min, self.u_max)
                # the old plan's states were flown with the lost thruster: linearise the next QP
                # along a simulation of the clipped inputs instead (no gaps to close at once)
                self._reinitialise = True

    def set_underactuated(self, flag: bool = True) -> None:
        """Switch to the underactuated cost (no sway authority: zero weight on x, y and v, the
        reduced DARE as terminal cost; see the module docstring). The guidance must then be ILOS."""
        flag = bool(flag)
        if flag != self.underactuated and self._w is not None:
            self._reinitialise = True
        self.underactuated = flag
        self._Tpinv = _frozen(self._target_pinv())

    def _target_pinv(self) -> np.ndarray:
        """T_W⁺ = (W T)⁺ W over the healthy thrusters, (m, 6): the thrust target's weighted least squares.

        The force balance of X, Y, Z and N is met first; roll and pitch, passively stable against
        their restoring moments, take the rest (with the unweighted T⁺ the rows K, M of an
        unreachable τ pulled the target off the steady state of X, Y, Z, N and left an offset under
        a constant disturbance). Underactuated, Y gets no weight either: the sway force is ILOS's
        (it crabs), and Minerva's port/starboard toe angle (±10°) would otherwise turn the current's
        ≈ 60 N sway demand into a ≈ 23 N·m yaw moment in the target, against the heading reference.
        """
        Tpinv = np.zeros((self.nu, 6))
        healthy = self._healthy
        if healthy.any():
            w = np.array(_TARGET_WEIGHT)
            if getattr(self, "underactuated", False):
                w[1] = 0.0
            W = np.diag(w)
            Tpinv[healthy] = np.linalg.pinv(W @ self.T[:, healthy]) @ W
        return Tpinv

    def set_disturbance(self, d) -> None:
        """Use ``d`` (6,) N, N·m — a body-frame force, e.g. the EKF's bias ``bias_tau`` — as the
        disturbance estimate from now on, instead of the controller's own estimator."""
        d = np.asarray(d, float).ravel()
        if d.shape != (6,) or not np.all(np.isfinite(d)):
            raise InputError(f"the disturbance must be 6 finite numbers, got {d}", key="disturbance")
        self.disturbance = self._E @ (self._E.T @ d) if self.config.disturbance == "force" else np.zeros(6)
        self._external_disturbance = True

    @property
    def plan_x(self) -> np.ndarray | None:
        """Predicted states x_0 … x_N of the last solution, (N + 1, 12); None before the first step."""
        return self._plan()[0]

    @property
    def plan_u(self) -> np.ndarray | None:
        """Planned thruster forces u_0 … u_{N−1} of the last solution, (N, m), N; None before the first step."""
        return self._plan()[1]

    def _plan(self) -> tuple:
        """(plan_x, plan_u), made from the last solution when first asked for after a step (a closed loop that
        reads only u pays nothing for them)."""
        if self._plan_xu is None:
            w = self._plan_w
            if w is None:
                return None, None
            L = self.L
            n = L.N * (L.nz + L.nu)  # where z_N starts
            stages = w[:n].reshape(L.N, -1)
            plan_x = np.empty((L.N + 1, 12))
            plan_x[: L.N] = stages[:, :12]
            plan_x[L.N] = w[n: n + 12]
            self._plan_xu = plan_x, stages[:, L.nz:].copy()
        return self._plan_xu

    @property
    def failed(self) -> tuple:
        """Names of the thrusters declared failed."""
        return self._failed

    def step(self, t: float, x, ref) -> np.ndarray:
        """One sample: thruster forces u (5,), N, for the measured state x at time t.

        Parameters
        ----------
        t : float
            Time, s (used to shift the previous solution by the elapsed number of steps).
        x : array_like, shape (12,)
            State (η, ν), SI units and radians.
        ref : object
            With attributes ``eta_d``, ``eta_dot_d``, ``nu_d`` ((6,) arrays); e.g. a
            ``rovctl.guidance.Reference``.

        Returns
        -------
        ndarray, shape (5,)
            Thruster forces, always within [u_min, u_max].
        """
        t0 = time.perf_counter()
        x = np.asarray(x, float).ravel()
        if x.size != 12:
            raise InputError(f"state must have 12 entries, got {x.size}", key="x")
        shift = self._steps_since(t)
        fused = self._fused_rti() is not None and not self._reinitialise
        # the compiled real-time iteration estimates d̂ inside its one call; otherwise it is done here
        self._fused_alpha = self._alpha if fused and self._estimation_applies(shift, x) else 0.0
        if not fused:
            self._estimate_disturbance(shift, x)
        w_guess = self._shifted(shift, x)
        if self._reinitialise and _all_finite(x):
            # after a failed solve the shifted states may be far off (an unconverged QP): linearise
            # along a simulation of the shifted inputs from the measured state instead
            w_guess = self._rollout(x, w_guess)
        par = self._parameters(x, ref)
        status, iters, w_sol, cost = "", 0, None, float("nan")
        self._qp_iterations = 0
        self._phase_times = [0.0, 0.0]
        retried = False
        try:
            if not (_all_finite(par) and _all_finite(w_guess)):
                raise _SolveFailure("non-finite state, reference or warm start")
            try:
                w_sol, status, iters, cost = self._checked_solve(w_guess, par)
            except (_SolveFailure, RuntimeError):
                if not RETRY_ROBUST or self.config.solver != "rti" or self.config.qp_solver != "hpipm":
                    raise
                # the same QP once more in HPIPM's "robust" mode (iterative refinement), before falling back
                if self._fused_alpha > 0:
                    self._estimate_disturbance(shift, x)  # the compiled call did not return its d̂
                    self._fused_alpha = 0.0
                    par = self._parameters(x, ref)
                retried = True
                w_sol, status, iters, cost = self._checked_solve(w_guess, par, robust=True)
            failed = False
        except (_SolveFailure, RuntimeError) as exc:
            failed = True
            if self._fused_alpha > 0:
                self._estimate_disturbance(shift, x)  # the compiled call did not return its d̂
            status = f"failed: {exc}".splitlines()[0][:200]
            self.n_failures += 1
            _LOG.warning("NMPC solve failed at t = %.3f s (%s); applying the shifted previous solution", t, status)
        self._reinitialise = failed
        if failed:
            w_sol = w_guess if _all_finite(w_guess) else self._cold_start(np.nan_to_num(x))
        L = self.L
        u = w_sol[L.u(0)].clip(self.u_min, self.u_max)
        self._w = w_sol
        self._t_prev = float(t)
        self._x_prev = x.copy()
        self.u_prev = u.copy()
        self._plan_w, self._plan_xu = w_sol, None
        tm = self._templates()
        at = sum(h and (v <= lo or v >= hi) for h, v, lo, hi in zip(tm.healthy, u.tolist(), tm.at_lo, tm.at_hi))
        self.info = {
            "solve_time_s": time.perf_counter() - t0,
            "status": status,
            "iterations": int(iters),
            "qp_iterations": int(self._qp_iterations),
            "preparation_time_s": self._phase_times[0],
            "feedback_time_s": self._phase_times[1],
            "failed": bool(failed),
            "retried": bool(retried),
            "at_bound": at,
            "cost": float(cost),
            "disturbance": self.disturbance.copy(),
        }
        return u

    def _checked_solve(self, w_guess, par, robust: bool = False):
        w_sol, status, iters, cost = self._solve(w_guess, par, robust)
        if not _all_finite(w_sol):
            raise _SolveFailure(f"non-finite solution ({status})")
        return w_sol, status, iters, cost

    def _estimation_applies(self, shift: int, x) -> bool:
        """Whether the own estimator updates d̂ at this sample: a regular period since the last solve."""
        if self.config.disturbance != "force" or self._external_disturbance:
            return False
        return shift == 1 and self._x_prev is not None and _all_finite(x)

    def _estimate_disturbance(self, shift: int, x) -> None:
        """d̂ from the one-step prediction error (:func:`disturbance_step_function`), once per period."""
        if not self._estimation_applies(shift, x):
            return  # no regular period since the last solve: nothing to compare with
        d = np.array(self._estimator(self.disturbance, self._x_prev, self.u_prev, x, self._alpha)).ravel()
        if np.all(np.isfinite(d)):
            self.disturbance = d

    # ---- model and cost ---------------------------------------------------------------------------
    def _prediction_rhs(self) -> ca.Function:
        """f(x, u, d) = the model at τ = T u (thesis (5.1)) with the body-frame force d as its
        external force (``model.dynamics_env``, no current: d takes it)."""
        x = ca.SX.sym("x", 12)
        u = ca.SX.sym("u", self.nu)
        d = ca.SX.sym("d", 6)
        tau = ca.mtimes(ca.DM(self.T), u)
        xdot = self.model.dynamics_env(x, tau, self._theta_dm(), ca.DM.zeros(3), d)
        return ca.Function("nmpc_f", [x, u, d], [xdot], ["x", "u", "d"], ["xdot"])

    def _theta_dm(self) -> ca.DM:
        """θ of the prediction model: the controller's ``theta`` or the model's nominal."""
        return ca.DM(self.model.theta_nominal if self.theta is None else self.theta)

    def _inverse_dynamics(self, eta, nu):
        """τ_ff(η, ν) = the force that holds ν at η (ν̇ = 0) in the *prediction* model (its θ).

        (``model.inverse_dynamics`` is at the vessel file's nominal θ: with a scenario's
        ``[controller.theta]`` that differs — e.g. the survey's K_cd = 0 against the file's
        −10 N/m cable anti-spring — the target asked for a phantom force growing with position,
        ≈ 300 N at 30 m depth, which the AUV layout's NMPC answered by slowing down; issue #11.)"""
        return self.model.inverse_dynamics_theta(eta, nu, ca.DM.zeros(6), self._theta_dm())

    def _hover_point(self, psi: float = 0.0):
        """Hover at the origin with heading ψ and the least-squares thrust that holds it."""
        x = np.zeros(12)
        x[5] = psi
        tau = np.array(self._inverse_dynamics(x[:6], np.zeros(6))).ravel()
        u = np.linalg.lstsq(self.T, tau, rcond=None)[0]
        return x, u

    def _terminal_weight(self, linearization, underactuated: bool = False):
        """P (12 × 12) and the heading it was solved at. ``underactuated``: the DARE of the system
        without x, y (which nothing but the guidance controls then) and with no weight on v,
        embedded with zero rows and columns for x, y."""
        cfg = self.config
        Q = self._Q * np.diag(self._weight_mask(underactuated))
        if cfg.terminal != "dare":
            return float(cfg.terminal) * Q, 0.0
        x_lin, u_lin = linearization if linearization is not None else self._hover_point()
        x_lin = np.asarray(x_lin, float)
        # Jacobians of the prediction model itself (its θ, d̂ = 0), so the tail matches the horizon
        xs, us = ca.SX.sym("x", 12), ca.SX.sym("u", self.nu)
        fx = self._f(xs, us, ca.DM.zeros(6))
        AB = ca.Function("nmpc_AB", [xs, us], [ca.jacobian(fx, xs), ca.jacobian(fx, us)])
        A, BT = (np.array(M) for M in AB(x_lin, np.asarray(u_lin, float)))
        Phi, Gamma = linear_discretisation(A, BT, cfg.dt)
        R = self._R if np.all(np.diag(self._R) > 0) else self._R + 1e-9 * np.eye(self.nu)
        keep = np.arange(2, 12) if underactuated else np.arange(12)
        Pk, _ = dare_terminal_cost(Phi[np.ix_(keep, keep)], Gamma[keep], Q[np.ix_(keep, keep)], R)
        P = np.zeros((12, 12))
        P[np.ix_(keep, keep)] = Pk
        return P, float(x_lin[5])

    @staticmethod
    def _weight_mask(underactuated) -> np.ndarray:
        """(12,) factors on the state weights: 0 on x, y, v when underactuated (ILOS steers them),
        and :data:`UNDERACTUATED_SURGE_FACTOR` on u: without the x, y weights nothing else holds the
        along-path speed against the effort term (docs/nmpc.md, §2)."""
        m = np.ones(12)
        if underactuated:
            m[[0, 1, 7]] = 0.0
            m[6] = UNDERACTUATED_SURGE_FACTOR
        return m

    def _build_problem(self) -> None:
        """The NLP in w and the parameter vector p, and the RTI preparation function."""
        L, nu = self.L, self.nu
        # the parameter vector p, by name: x̂, u_applied, η_d, η̇_d, ν_d, T⁺ (column-major), the
        # bounds, the disturbance estimate d̂ (body frame) and the underactuated flag (0/1)
        sizes = {"x": 12, "u_applied": nu, "eta_d": 6, "eta_dot_d": 6, "nu_d": 6, "T_pinv": 6 * nu,
                 "u_min": nu, "u_max": nu, "d": 6, "underactuated": 1}
        self._pslices, i = {}, 0
        for name, n in sizes.items():
            self._pslices[name] = slice(i, i + n)
            i += n
        self._np = i
        w = ca.SX.sym("w", L.nw)
        p = ca.SX.sym("p", self._np)
        J = self._cost_expr(w, p)
        g, self._lbg, self._ubg = self._constraints_expr(w, self.F, self._d_used(p))
        self._nlp = {"x": w, "p": p, "f": J, "g": g}
        ng_stage = nu if (self.rate_limit is not None and self.augmented) else 0
        self._structure = {"N": L.N, "nx": [L.nz] * (L.N + 1), "nu": [nu] * L.N + [0],
                           "ng": [ng_stage] * L.N + [0]}
        # Gauss–Newton: the cost is quadratic in w, so H = ∇²J is exact; it depends on p only
        # through the heading that rotates P and the underactuated flag.
        H, grad = ca.hessian(J, w)
        cost_qp = ca.Function("nmpc_cost_qp", [w, p], [H, grad, J], ["w", "p"], ["H", "grad", "J"])
        # the dynamics part in MX, so that the Jacobian of each RK4 step is one generated function
        # called N times (compact C, quick to compile), not N inlined copies
        wm = ca.MX.sym("w", L.nw)
        pm = ca.MX.sym("p", self._np)
        gm, _, _ = self._constraints_expr(wm, self.F, self._d_used(pm))
        A = ca.jacobian(gm, wm)
        # the QP in the step Δ = w − w̄: gradient ∇J(w̄), constraints g(w̄) + A Δ ∈ [lbg, ubg];
        # ∇J and J are evaluated as written (Q(x − x_r) …), so large absolute coordinates do not
        # cancel
        Hm, grad, Jbar = cost_qp(wm, pm)
        self._H_sp = Hm.sparsity()
        self._A_sp = A.sparsity()
        self._prep_sym = ca.Function("nmpc_prep", [wm, pm], [Hm, grad, A, gm, Jbar],
                                     ["w", "p"], ["H", "grad", "A", "g", "J"])
        self._prep = None
        self._solver = None
        self._solver_robust = None
        self._fused = None
        self._fused_unavailable = False
        self._fused_alpha = 0.0
        if self.config.solver == "rti":
            self._qp()
        else:
            self._nlp_solver()

    def _cost_expr(self, w, p):
        """J(w; p) of the module docstring, an SX expression quadratic in w."""
        L, cfg, nu = self.L, self.config, self.nu
        N = L.N
        ps = self._pslices
        u_app = p[ps["u_applied"]]
        eta_d, eta_dot_d, nu_d = p[ps["eta_d"]], p[ps["eta_dot_d"]], p[ps["nu_d"]]
        Tpinv = ca.reshape(p[ps["T_pinv"]], nu, 6)
        umin, umax = p[ps["u_min"]], p[ps["u_max"]]
        d = self._d_used(p)
        under = p[ps["underactuated"]]
        # heading reference unwrapped to within π of the measured ψ: ψ_k − ψ_r,k is the wrapped error
        psi = p[5]
        eta_d0 = ca.vertcat(eta_d[0:5], psi + wrap_angle(eta_d[5] - psi))
        # underactuated: no weight on x, y, v (ILOS corrects the cross-track error through ψ_d)
        mask = 1 - under * ca.DM(1 - self._weight_mask(True))
        Q = ca.diag(ca.DM(np.diag(self._Q)) * mask)
        R, S = ca.DM(self._R), ca.DM(self._S)
        J = 0
        for k in range(N + 1):
            eta_r = eta_d0 + k * cfg.dt * eta_dot_d  # η_d(t + k dt) ≈ η_d + k dt η̇_d, ν_d held
            if cfg.effort_reference == "feedforward":
                eta_r, nu_r, u_r = self._steady_target(eta_r, nu_d, d, p[3:5], Tpinv, umin, umax, under)
            else:
                nu_r = nu_d
            e = w[L.z(k)][0:12] - ca.vertcat(eta_r, nu_r)
            if k == N:
                # P rotated from ψ_lin to the reference heading: P(ψ) = T_ψ P₀ T_ψᵀ
                c = ca.cos(eta_r[5] - self._psi_lin)
                s = ca.sin(eta_r[5] - self._psi_lin)
                Tpsi = ca.diagcat(ca.blockcat([[c, -s, 0], [s, c, 0], [0, 0, 1]]), ca.DM.eye(9))
                P0 = (1 - under) * ca.DM(self._P0) + under * ca.DM(self._P0_under)
                J += 0.5 * ca.mtimes([e.T, Tpsi, P0, Tpsi.T, e])
                break
            uk = w[L.u(k)]
            J += 0.5 * ca.mtimes([e.T, Q, e])
            if cfg.effort_reference == "feedforward":
                du = uk - u_r
            else:
                du = uk
            J += 0.5 * ca.mtimes([du.T, R, du])
            if self.augmented:
                dr = uk - w[L.z(k)][12:]
            elif k == 0:
                dr = uk - u_app  # the change of the applied input
            else:
                continue
            J += 0.5 * ca.mtimes([dr.T, S, dr])
        return J

    def _d_used(self, p):
        """d̂ as the prediction and the target use it: in underactuated mode only the DOFs of
        :data:`UNDERACTUATED_DOFS` (all six by default: the prediction then reproduces the measured
        step; with X, Z only the first 300 s of the AUV survey had 0.23 m cross-track RMS against
        0.13 m, docs/nmpc.md, §2)."""
        under = p[self._pslices["underactuated"]]
        keep = ca.DM([1.0 if n in UNDERACTUATED_DOFS else 0.0 for n in DOF_NAMES])
        return p[self._pslices["d"]] * (1 - under + under * keep)

    def _steady_target(self, eta_r, nu_d, d, ang_hat, Tpinv, umin, umax, under=0):
        """The steady-state target (η_s, ν_s, u_r) of one stage (Muske & Badgwell 2002; Pannocchia &
        Rawlings 2003): the thrust that holds ν_d against the model and d̂, and the roll and pitch at
        which the restoring moment balances what that thrust leaves in K and M.

            u₀  = T_W⁺ (τ_ff(η_r) − d̂)                        at the guidance's attitude
            r(a) = [T u₀ + d̂ − τ_ff(η_r with φ, θ = a)]_K,M   the unbalanced roll/pitch moment
            a_s = â − (∂r/∂a)⁻¹ r(â)                          one Newton step from the measured â
            ν_s = J(Θ_s)⁻¹ J(Θ_r) ν_d,   u_r = sat(T_W⁺ (τ_ff(η_s, ν_s) − d̂)),   η_s = η_r with (φ, θ) = a_s

        (ν_s: the body velocity that flies the reference's NED velocity at the tilted attitude — a
        level ν_d would ask for a heave velocity the tilted vehicle cannot have at constant depth).

        Roll and pitch are passively stable and (with Minerva's thrusters) not independently
        actuated: a φ = θ = 0 target that the plant cannot hold would be traded against position
        at every steady state, an offset under any constant disturbance. Where the thrusters can
        hold the guidance's attitude (generalised actuation), r = 0 there and a_s is that attitude.
        """
        ang = ca.SX.sym("ang", 2)

        def eta_at(a):
            return ca.vertcat(eta_r[0:3], a, eta_r[5])

        tau0 = self._inverse_dynamics(eta_r, nu_d)
        u0 = ca.mtimes(Tpinv, tau0 - d)
        r = (ca.mtimes(ca.DM(self.T), u0) + d - self._inverse_dynamics(eta_at(ang), nu_d))[3:5]
        r_hat = ca.substitute(r, ang, ang_hat)
        J_hat = ca.substitute(ca.jacobian(r, ang), ang, ang_hat)
        a_s = ang_hat - ca.solve(J_hat, r_hat)
        if not UNDERACTUATED_TILT:
            # underactuated: the guidance's attitude (with the tilt target the AUV survey's first
            # 300 s had 0.65 m cross-track RMS against 0.07 m, measured before the θ fix of
            # _inverse_dynamics and not re-measured since; docs/nmpc.md, §2)
            a_s = (1 - under) * a_s + under * eta_r[3:5]
        eta_s = eta_at(a_s)
        # ν_d is the body velocity at the guidance's attitude Θ_r; at the tilted Θ_s the same NED
        # velocity is J(Θ_s)⁻¹ J(Θ_r) ν_d. (Not J(Θ_s)⁻¹ η̇_d: ILOS's η̇_d runs along the path while
        # its ν_d is the surge along the heading — the vehicle flew backwards with that target.)
        nu_s = ca.mtimes([self.model.J_inverse(eta_s[3:6]), self.model.J(eta_r[3:6]), nu_d])
        tau_s = self._inverse_dynamics(eta_s, nu_s)
        u_r = ca.fmin(ca.fmax(ca.mtimes(Tpinv, tau_s - d), umin), umax)
        return eta_s, nu_s, u_r

    def _constraints_expr(self, w, F, d):
        """[gap_0 rate_0 gap_1 rate_1 …] (SX or MX) and their bounds (lbg, ubg); d: the disturbance."""
        L, cfg = self.L, self.config
        g, lbg, ubg = [], [], []
        for k in range(L.N):
            zk, uk = w[L.z(k)], w[L.u(k)]
            xn = F(zk[0:12], uk, d)
            gap = (ca.vertcat(xn, uk) if self.augmented else xn) - w[L.z(k + 1)]
            g.append(gap)
            lbg.append(np.zeros(L.nz))
            ubg.append(np.zeros(L.nz))
            if self.rate_limit is not None and self.augmented:
                g.append(uk - zk[12:])  # rate_k: |u_k − u_{k−1}| ≤ ρ dt
                lbg.append(-self.rate_limit * cfg.dt)
                ubg.append(self.rate_limit * cfg.dt)
        return ca.vertcat(*g), np.concatenate(lbg), np.concatenate(ubg)

    # ---- parameters, shifting, warm start ---------------------------------------------------------
    def _parameters(self, x, ref) -> np.ndarray:
        try:
            eta_d = np.asarray(ref.eta_d, float).ravel()
            eta_dot_d = np.asarray(ref.eta_dot_d, float).ravel()
            nu_d = np.asarray(ref.nu_d, float).ravel()
        except AttributeError as exc:
            raise InputError(f"reference lacks an attribute ({exc})", key="ref") from None
        for name, v in (("eta_d", eta_d), ("eta_dot_d", eta_dot_d), ("nu_d", nu_d)):
            if v.size != 6:
                raise InputError(f"{name} must have 6 entries, got {v.size}", key=f"ref.{name}")
        # [x, u_applied, η_d, η̇_d, ν_d, T⁺ (column-major), u_min, u_max, d̂, underactuated]: the constant
        # entries from the template, the others written in
        t = self._templates()
        par = t.par.copy()
        par[t.p_x] = x
        par[t.p_u] = self.u_prev
        par[t.p_eta_d] = eta_d
        par[t.p_eta_dot_d] = eta_dot_d
        par[t.p_nu_d] = nu_d
        par[t.p_d] = self.disturbance
        return par

    def _templates(self) -> _Templates:
        """The constant parts of the bounds and the parameter vector (:class:`_Templates`), built again
        whenever what they are made of has been rebound: the force bounds and T_W⁺ (:meth:`set_failed`,
        :meth:`set_underactuated`; read-only arrays, so they change only by rebinding), the index arrays,
        the underactuated flag."""
        t = self._tmpl
        if (t is None or t.u_min is not self.u_min or t.u_max is not self.u_max or t.Tpinv is not self._Tpinv
                or t.iu is not self._iu or t.iatt is not self._iatt or t.underactuated != self.underactuated
                or t.healthy_mask is not self._healthy):
            t = self._tmpl = _Templates.of(self)
        return t

    def _steps_since(self, t: float) -> int:
        if self._t_prev is None:
            return 0
        return int(min(max(round((float(t) - self._t_prev) / self.config.dt), 0), self.L.N))

    def _cold_start(self, x) -> np.ndarray:
        """x held over the horizon, u = the previously applied input."""
        L = self.L
        w = np.zeros(L.nw)
        z = np.concatenate([x, self.u_prev]) if self.augmented else x
        for k in range(L.N + 1):
            w[L.z(k)] = z
            if k < L.N:
                w[L.u(k)] = self.u_prev
        return w

    def _shifted(self, shift: int, x) -> np.ndarray:
        """The previous solution moved ``shift`` steps forward; the vacated tail repeats the last
        state and input (the gap this leaves is closed by the next QP, as multiple shooting allows)."""
        if self._w is None:
            return self._cold_start(x)
        L = self.L
        nb = L.nz + L.nu
        n = L.N * nb  # where z_N starts
        w = self._w
        new = np.empty_like(w)
        new[: n - shift * nb] = w[shift * nb: n]
        new[n:] = w[n:]
        stages = new[:n].reshape(L.N, nb)  # a view
        if shift > 0:
            stages[L.N - shift:, : L.nz] = w[n:]
            stages[L.N - shift:, L.nz:] = w[n - L.nu: n]
        u = stages[:, L.nz:]
        u.clip(self.u_min, self.u_max, out=u)
        return new

    def _rollout(self, x, w) -> np.ndarray:
        """w with its states replaced by a simulation of its inputs from x (no gaps)."""
        L = self.L
        nb = L.nz + L.nu
        stages = w[: L.N * nb].reshape(L.N, nb).copy()
        U = stages[:, L.nz:]
        D = np.tile(self.disturbance[:, None], (1, L.N))
        X = np.array(self._simulate(x, U.T, D)).T  # (N, 12): x_1 … x_N
        Xall = np.vstack([x[None, :], X])
        zs = np.hstack([Xall, np.vstack([self.u_prev[None, :], U])]) if self.augmented else Xall
        stages[:, : L.nz] = zs[:-1]
        return np.concatenate([stages.ravel(), zs[-1]])

    def _bounds(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(lbx, ubx) of w: z_0 fixed to the measurement, u_min ≤ u_k ≤ u_max, the attitude envelope,
        the rate limit on u_0 (the bounds on u come from :meth:`_templates`)."""
        t = self._templates()
        lbx, ubx = t.lbx.copy(), t.ubx.copy()
        if self.augmented:
            lbx[t.z0] = ubx[t.z0] = np.concatenate([x, self.u_prev])
        else:
            lbx[t.z0] = ubx[t.z0] = x
        # the attitude envelope; widened to the measured attitude (plus 0.1 rad) if the vehicle is outside
        # it, so that the QP stays feasible
        att = np.maximum(PLAN_ATTITUDE_LIMIT, np.abs(x[3:5]) + 0.1)
        lbx[t.iatt_stages] = -att  # (φ, θ) of every stage 1…N
        ubx[t.iatt_stages] = att
        if self.rate_limit is not None and not self.augmented:
            # |u_0 − u_applied| ≤ ρ dt as a box on u_0, kept inside the force bounds
            step = self.rate_limit * self.config.dt
            lbx[t.u0] = np.clip(self.u_prev - step, self.u_min, self.u_max)
            ubx[t.u0] = np.clip(self.u_prev + step, self.u_min, self.u_max)
        return lbx, ubx

    # ---- solvers ------------------------------------------------------------------------------------
    def _solve(self, w_guess, par, robust: bool = False):
        x = par[:12]
        lbx, ubx = self._bounds(x)
        method = self.config.solver
        if method == "rti":
            return self._solve_rti(w_guess, par, lbx, ubx, robust)
        return self._solve_nlp(w_guess, par, lbx, ubx)

    def _prep_function(self):
        if self._prep is None:
            if self.config.compile:
                from ..vessel.codegen import compile_functions

                so = compile_functions([self._prep_sym], name="nmpc_prep")
                self._prep = ca.external("nmpc_prep", str(so))
            else:
                self._prep = self._prep_sym
        return self._prep

    def _qp(self, robust: bool = False):
        if robust:  # HPIPM in its "robust" mode, for a retry (RETRY_ROBUST)
            if self._solver_robust is None:
                opts = {"error_on_fail": False, **self._structure,
                        "hpipm": {**_hpipm_options(self.config.qp_tol), "mode": "robust"}}
                self._solver_robust = ca.conic("nmpc_qp_robust", "hpipm", {"h": self._H_sp, "a": self._A_sp}, opts)
            return self._solver_robust
        if self._solver is None:
            name = self.config.qp_solver
            qp = {"h": self._H_sp, "a": self._A_sp}
            opts: dict = {"error_on_fail": False}
            if name == "hpipm":
                opts.update(self._structure)
                opts["hpipm"] = _hpipm_options(self.config.qp_tol)
            elif name == "osqp":
                opts["osqp"] = {"verbose": False, "eps_abs": self.config.qp_tol, "eps_rel": self.config.qp_tol,
                                "max_iter": 20000,
                                "polish": True}
            elif name == "qpoases":
                opts["printLevel"] = "none"
            elif name == "qrqp":
                opts["print_iter"] = False
                opts["print_header"] = False
            self._solver = ca.conic("nmpc_qp", name, qp, opts)
        return self._solver

    def _fused_rti(self):
        """The compiled real-time iteration (:meth:`_rti_function` in C), or None where it does not
        apply: ``solver = "rti"`` with ``compile = true`` and a QP solver with a C code path."""
        cfg = self.config
        if not (cfg.solver == "rti" and cfg.compile and cfg.qp_solver in FUSED_QP_SOLVERS):
            return None
        if self._fused is None and not self._fused_unavailable:
            from ..vessel.codegen import compile_with_solver

            try:
                self._fused = compile_with_solver(self._rti_function(), cfg.qp_solver, name="nmpc_rti")
            except (RuntimeError, OSError) as exc:  # no compiler, or a CasADi without the solver's headers
                self._fused_unavailable = True
                _LOG.warning("the one-call compiled RTI is not available (%s); the preparation is compiled and "
                             "the QP goes through CasADi's interface", str(exc).splitlines()[0][:200])
        return self._fused

    def _rti_function(self) -> ca.Function:
        """One real-time iteration as one Function — estimator, preparation and feedback:

        ``nmpc_rti(w̄, p, lbx, ubx, x_prev, u_prev, alpha) -> (w, J, d̂, λ_x, λ_g)``::

            d̂ = nmpc_disturbance(p.d, x_prev, u_prev, p.x, alpha)  if alpha > 0 and finite, else p.d
            (H, ∇J, A, g, J̄) = nmpc_prep(w̄, p with d̂)                the linearisation along w̄
            Δ = QP(H, ∇J, A, lbg − g ≤ A Δ ≤ ubg − g, lbx − w̄ ≤ Δ ≤ ubx − w̄)
            w = w̄ + Δ,   J = J̄ + the QP's objective

        the same Functions the Python path calls one by one (:meth:`_estimate_disturbance`,
        :meth:`_solve_rti`), composed, so the two agree to rounding (tests/test_nmpc.py). Compiled with
        the QP solver's own C (``rovctl.vessel.codegen.compile_with_solver``), one call per sample
        costs the arithmetic alone: no CasADi runtime set-up, no sparse matrices through Python.
        """
        L = self.L
        w, p = ca.MX.sym("w", L.nw), ca.MX.sym("p", self._np)
        lbx, ubx = ca.MX.sym("lbx", L.nw), ca.MX.sym("ubx", L.nw)
        x_prev, u_prev, alpha = ca.MX.sym("x_prev", 12), ca.MX.sym("u_prev", self.nu), ca.MX.sym("alpha")
        sd = self._pslices["d"]
        d0 = p[sd]
        d1 = self._estimator(d0, x_prev, u_prev, p[0:12], alpha)
        ok = ca.logic_and(alpha > 0, ca.sum1(ca.fabs(d1) < np.inf) == 6)
        d = ca.if_else(ok, d1, d0, True)
        p_d = ca.vertcat(p[0:sd.start], d, p[sd.stop:])
        H, grad, A, g, Jbar = self._prep_sym(w, p_d)
        sol = self._qp()(h=H, g=grad, a=A, lba=self._lbg - g, uba=self._ubg - g, lbx=lbx - w, ubx=ubx - w)
        return ca.Function("nmpc_rti", [w, p, lbx, ubx, x_prev, u_prev, alpha],
                           [w + sol["x"], Jbar + sol["cost"], d, sol["lam_x"], sol["lam_a"]],
                           ["w", "p", "lbx", "ubx", "x_prev", "u_prev", "alpha"], ["w_next", "cost", "d", "lam_x", "lam_g"])

    def _solve_rti_fused(self, w_guess, par, lbx, ubx):
        """:meth:`_solve_rti` through the compiled :meth:`_rti_function`: one C call per iteration."""
        fused = self._fused_rti()
        w, cost = w_guess, float("nan")
        x_prev = self._x_prev if self._x_prev is not None else np.zeros(12)
        alpha = self._fused_alpha
        self._phase_times[0] = float("nan")  # one call: no separate preparation time
        iterations = self.config.iterations
        for i in range(iterations):
            t0 = time.perf_counter()
            try:  # every input given (1-D float arrays already: no conversion, see NativeFunction.call_first)
                w_next, c, d, _, _ = fused.call_first(w, par, lbx, ubx, x_prev, self.u_prev, alpha)
            except RuntimeError:
                raise _SolveFailure(f"{self.config.qp_solver}: the compiled QP did not converge") from None
            self._phase_times[1] += time.perf_counter() - t0
            w = w_next.ravel().copy()
            cost = c.item()
            if alpha > 0:
                self.disturbance = d.ravel().copy()
                if i + 1 < iterations:  # the next iteration's p holds the new d̂
                    par = par.copy()
                    par[self._pslices["d"]] = self.disturbance
                alpha = self._fused_alpha = 0.0  # once per sample
            if not _all_finite(w):
                raise _SolveFailure(f"{self.config.qp_solver} returned non-finite numbers")
        self._fused_alpha = 0.0
        return w, f"{self.config.qp_solver}: compiled", iterations, cost

    def _solve_rti(self, w_guess, par, lbx, ubx, robust: bool = False):
        if self._fused_rti() is not None and not robust:
            return self._solve_rti_fused(w_guess, par, lbx, ubx)
        prep = self._prep_function()
        solver = self._qp(robust)
        w = w_guess
        status, iters, cost = "", 0, float("nan")
        for _ in range(self.config.iterations):
            t0 = time.perf_counter()
            # preparation: linearise the dynamics along w (the shifted previous solution)
            H, grad, A, g, Jbar = prep(w, par)  # DM, with the sparsities the QP solver was built for
            g = np.array(g).ravel()
            t1 = time.perf_counter()
            # feedback: one structured QP in Δ = w − w̄ with the Gauss–Newton Hessian, in the cost's
            # own units (no rescaling by ‖∇J‖: see the module docstring, "rti")
            qp = {"h": H, "g": grad, "a": A, "lba": self._lbg - g, "uba": self._ubg - g,
                  "lbx": lbx - w, "ubx": ubx - w}
            sol = solver(**qp)
            st = solver.stats()
            self._phase_times[0] += t1 - t0
            self._phase_times[1] += time.perf_counter() - t1
            iters += 1
            self._qp_iterations += int(st.get("iter_count", 0) or 0)
            status = f"{self.config.qp_solver}: {st.get('return_status', '')}"
            if not st.get("success", False):
                raise _SolveFailure(status)
            w = w + np.array(sol["x"]).ravel()
            if not np.all(np.isfinite(w)):
                raise _SolveFailure(f"{self.config.qp_solver} returned non-finite numbers")
            # the cost is quadratic, so J(w̄) plus the QP's objective is J at the new point
            cost = float(Jbar) + float(sol["cost"])
        return w, status, iters, cost

    def _nlp_solver(self):
        if self._solver is None:
            cfg = self.config
            if cfg.solver == "ipopt":
                opts = {"ipopt": {"print_level": 0, "tol": cfg.tol, "max_iter": cfg.iterations,
                                  "sb": "yes", "warm_start_init_point": "no"},
                        "print_time": False, "error_on_fail": False}
                self._solver = ca.nlpsol("nmpc_ipopt", "ipopt", self._nlp, opts)
            else:
                # sqpmethod with the constant Gauss–Newton Hessian of the cost (no constraint curvature)
                w, p = self._nlp["x"], self._nlp["p"]
                lam_f = ca.SX.sym("lam_f")
                lam_g = ca.SX.sym("lam_g", self._nlp["g"].shape[0])
                H = ca.hessian(self._nlp["f"], w)[0]
                hess = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [lam_f * H],
                                   ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
                qp_opts = {"error_on_fail": False}
                if cfg.qp_solver == "hpipm":
                    qp_opts.update(self._structure)
                    qp_opts["hpipm"] = _hpipm_options(self.config.qp_tol)
                elif cfg.qp_solver == "osqp":
                    qp_opts["osqp"] = {"verbose": False, "eps_abs": cfg.qp_tol, "eps_rel": cfg.qp_tol}
                elif cfg.qp_solver == "qpoases":
                    qp_opts["printLevel"] = "none"
                opts = {"qpsol": cfg.qp_solver, "qpsol_options": qp_opts, "max_iter": cfg.iterations,
                        "print_time": False, "print_header": False, "print_iteration": False,
                        "print_status": False, "error_on_fail": False, "tol_pr": cfg.tol, "tol_du": cfg.tol,
                        "hess_lag": hess, "min_step_size": 1e-12}
                self._solver = ca.nlpsol("nmpc_sqp", "sqpmethod", self._nlp, opts)
        return self._solver

    def _solve_nlp(self, w_guess, par, lbx, ubx):
        solver = self._nlp_solver()
        sol = solver(x0=w_guess, p=par, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        st = solver.stats()
        status = str(st.get("return_status", ""))
        iters = int(st.get("iter_count", 0) or 0)
        ok = bool(st.get("success", False))
        if self.config.solver == "sqp" and status == "Maximum_Iterations_Exceeded":
            ok = True  # the real-time use: a fixed number of iterations per sample
        if not ok:
            raise _SolveFailure(f"{self.config.solver}: {status}")
        return np.array(sol["x"]).ravel(), status, iters, float(sol["f"])


class _SolveFailure(RuntimeError):
    """A solve that did not deliver a usable solution."""


def _all_finite(a: np.ndarray) -> bool:
    """Whether every entry of ``a`` is finite: ``np.isfinite(a).all()`` counted by ``np.count_nonzero``, which
    has none of a ufunc reduction's set-up (≈ 2 µs less per call, five calls a sample)."""
    return np.count_nonzero(np.isfinite(a)) == a.size


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only (returned)."""
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class _Templates:
    """What the bounds and the parameter vector of every sample share, built from one controller's force
    bounds, T_W⁺, index arrays and underactuated flag (kept for :meth:`NMPCController._templates` to compare):
    ``lbx``, ``ubx`` with the bounds on u_0 … u_{N−1} and ±∞ elsewhere, ``par`` with T_W⁺, u_min, u_max and
    the flag in place and zeros elsewhere (all read-only: copied, then written in), and the slices and
    index arrays the samples write through."""

    u_min: np.ndarray
    u_max: np.ndarray
    Tpinv: np.ndarray
    iu: np.ndarray
    iatt: np.ndarray
    underactuated: bool
    lbx: np.ndarray
    ubx: np.ndarray
    par: np.ndarray
    healthy_mask: np.ndarray
    healthy: tuple  # of bool, and the thresholds of ``info["at_bound"]``: u ≤ u_min + tol or u ≥ u_max − tol
    at_lo: tuple
    at_hi: tuple
    z0: slice  # z_0 in w
    u0: slice  # u_0 in w
    iatt_stages: np.ndarray  # (N, 2): φ, θ of z_1 … z_N in w
    p_x: slice  # the entries of the parameter vector that change every sample
    p_u: slice
    p_eta_d: slice
    p_eta_dot_d: slice
    p_nu_d: slice
    p_d: slice

    @classmethod
    def of(cls, ctrl: NMPCController) -> _Templates:
        L, ps = ctrl.L, ctrl._pslices
        lbx = np.full(L.nw, -np.inf)
        ubx = np.full(L.nw, np.inf)
        lbx[ctrl._iu] = np.tile(ctrl.u_min, L.N)
        ubx[ctrl._iu] = np.tile(ctrl.u_max, L.N)
        par = np.zeros(ctrl._np)
        par[ps["T_pinv"]] = ctrl._Tpinv.ravel(order="F")
        par[ps["u_min"]] = ctrl.u_min
        par[ps["u_max"]] = ctrl.u_max
        par[ps["underactuated"]] = float(ctrl.underactuated)
        return cls(ctrl.u_min, ctrl.u_max, ctrl._Tpinv, ctrl._iu, ctrl._iatt, bool(ctrl.underactuated),
                   _frozen(lbx), _frozen(ubx), _frozen(par), ctrl._healthy, tuple(ctrl._healthy.tolist()),
                   tuple((ctrl.u_min + AT_BOUND_TOL).tolist()), tuple((ctrl.u_max - AT_BOUND_TOL).tolist()),
                   L.z(0), L.u(0), ctrl._iatt.reshape(-1, 2),
                   ps["x"], ps["u_applied"], ps["eta_d"], ps["eta_dot_d"], ps["nu_d"], ps["d"])
