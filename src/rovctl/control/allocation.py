"""Thrust allocation: from generalised forces τ (6) to thruster forces u (n), behind one interface.

Three methods, built by :func:`make_allocator`:

``"thesis"``
    The thesis's allocation (§5.1.2): the vertical thrusters lumped with equal force, the reduced
    4-DOF matrix T₄ (surge, sway, heave, yaw) inverted, v = T₄⁺ [X, Y, Z, N], u = L v, then clipped
    to the force bounds. Roll and pitch demands are ignored; a failed thruster is only clipped to
    zero (the thesis's allocation did not know about failures; thesis §4.2, "Without Lateral Thruster").
``"pinv"``
    Weighted pseudo-inverse with clipping: u = clip(T_w⁺ τ), T_w⁺ = W^(−1/2) (Q^(1/2) T W^(−1/2))⁺ Q^(1/2)
    (Fossen 2011 eq. 11.32 generalised to a rank-deficient T: the minimum-W-norm u among the
    Q-weighted least-squares solutions). Failed thrusters are removed from T.
``"qp"``
    The constrained QP (Fossen 2011 §11.2.3, Johansen & Fossen 2013)

        min_{u,s}  uᵀ W u + sᵀ Q s   s.t.  T u = τ + s,  u_lo ≤ u ≤ u_hi,

    solved by CasADi's active-set solver ``qrqp`` through ``ca.conic`` (built into CasADi and
    C-code generating, so the compiled engine can embed it). The bounds are the thrusters'
    asymmetric force bounds, zero for a failed thruster, intersected with a rate box
    u_prev ± ṙ·dt when rate limits are given. Q = q·diag(dof weights) with q = 10⁶ so that an
    attainable τ is reproduced (the slack is O(‖W u‖/q)) and the DOF weights set the priorities of
    an unattainable demand. The solution is checked inside the Function by its KKT residual
    (stationarity, constraint violation, complementarity, each relative): above
    :data:`KKT_TOL` the result is the clipped weighted pseudo-inverse with ``fallback = True``.

Each method is one step Function, :func:`allocation_step_function` (inputs τ, u_prev, the failed
mask and the rate box; outputs u, the fallback flag, the KKT residual, the beyond-reach flag), which
the allocator calls and exposes as ``allocator.function`` for the compiled engine.

Every call returns an :class:`AllocationResult`: the commanded forces u, the shaft speeds, the forces
the thrusters deliver at those speeds, the achieved τ, the unallocated part τ − τ_achieved and the
saturation flags. A demand more than :data:`BEYOND_REACH` times beyond the thrusters' reach is
allocated along its own direction at that scale and flagged ``beyond_reach`` (far beyond reach the
QP's numbers lose their meaning to rounding: at 10¹⁶ N the ADMM solver used before returned a
reversed force as solved).

The rpm of each thruster comes from its own force↔speed mapping (:func:`rovctl.vessel.thrusters.force_to_rpm`).
``mapping={"lateral": "port"}`` reproduces the thesis's sea-trial bug: the lateral thruster's rpm is
computed with the port thruster's coefficients, so it delivers ``rpm_to_force`` of that speed with its
own coefficients — unequal forces for equal and opposite commands (thesis §5.2).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from typing import Mapping

import casadi as ca
import numpy as np

from ..config import Field, Schema, choice, number, string
from ..errors import InputError
from ..vessel.params import DOF_NAMES, VesselParameters
from ..vessel.thrusters import (
    REDUCED_DOFS,
    force_bounds,
    force_to_command,
    lumped_configuration,
    mapping_coefficients,
    independent_dofs,
    neutral_command,
    thrust_configuration,
    thruster_index,
    validate_mapping,
)

__all__ = [
    "ALLOCATION",
    "METHODS",
    "DEFAULT_DOF_WEIGHTS",
    "UNACTUATED_DOF_WEIGHT",
    "default_dof_weights",
    "SLACK_SCALE",
    "BEYOND_REACH",
    "KKT_TOL",
    "ALLOCATION_INPUTS",
    "ALLOCATION_OUTPUTS",
    "AllocationResult",
    "AllocationConfig",
    "Allocator",
    "ThesisAllocator",
    "PinvAllocator",
    "QPAllocator",
    "make_allocator",
    "allocation_table",
    "allocation_document",
    "read_demands",
    "allocation_step_function",
    "weighted_pseudo_inverse",
]

METHODS = ("qp", "pinv", "thesis")

#: Minerva's default DOF priorities (surge, sway, heave, roll, pitch, yaw), as
#: ``default_dof_weights(T_minerva)`` gives them: Minerva cannot produce a pitch moment independently of
#: surge and heave (see rovctl.studies.controllability), so an unattainable pitch demand is sacrificed
#: before the position and heading DOFs. Kept for reference; the default of an allocator is computed
#: from its vessel's T (:func:`default_dof_weights`).
DEFAULT_DOF_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 0.01, 1.0)

#: the weight of an attitude DOF (roll, pitch) the thrusters cannot produce independently of the others
UNACTUATED_DOF_WEIGHT = 0.01

#: the DOFs a path follower commands (guidance gives position and heading): always weight 1, so a demand
#: in them is never sacrificed for another (a DOF no thruster acts on has a zero row, whose weight is moot)
_PATH_DOFS = ("surge", "sway", "heave", "yaw")


def default_dof_weights(T) -> np.ndarray:
    """The default Q diagonal (surge … yaw) of a thrust configuration, from what T actuates.

    Roll and pitch get weight 1 where they are independently actuated
    (:func:`~rovctl.vessel.thrusters.independent_dofs`: a unit demand e_j is attainable) and
    :data:`UNACTUATED_DOF_WEIGHT` where they are not — restoring holds an ROV's attitude, so an attitude
    demand the thrusters can only meet by giving up position or heading is sacrificed first. Surge, sway,
    heave and yaw (:data:`_PATH_DOFS`) keep weight 1: the mission commands them. The BlueROV2 Heavy
    (rank 6) gets all ones; Minerva, with or without its lateral thruster (τ_M tied to τ_X and τ_Z;
    roll independent), gets :data:`DEFAULT_DOF_WEIGHTS`.

    Parameters
    ----------
    T : array_like, shape (6, n)
        Thrust configuration, τ = T u.

    Returns
    -------
    ndarray, shape (6,)
    """
    actuated = set(independent_dofs(T)) | set(_PATH_DOFS)
    return np.array([1.0 if d in actuated else UNACTUATED_DOF_WEIGHT for d in DOF_NAMES])


#: q in Q = q·diag(dof_weights), relative to W = diag(weights) (N⁻² against N⁻²). With W = I and
#: forces of a few hundred N the slack of an attainable demand is ≈ 10⁻⁴ N.
SLACK_SCALE = 1.0e6

_SAT_RTOL = 1e-6  # a force within this fraction of its range of a bound counts as saturated

#: a demand whose largest component exceeds this multiple of the largest |τ_j| the force box can
#: give is scaled down along its own direction before it is allocated. Far beyond reach the QP's
#: slack term (q‖s‖² with ‖s‖ ≈ ‖τ‖) swamps a solver's tolerances: at 10¹⁶ N the ADMM solver used
#: before (OSQP) returned a *reversed* surge force as "solved". At 10³ × reach the allocation already sits on the attainable set's face
#: in the demanded direction (within 0.1 % of the linprog maximum), so scaling loses nothing.
BEYOND_REACH = 1.0e3

#: largest relative KKT residual (stationarity, constraint violation, complementarity) accepted as a
#: solution of the QP. qrqp's converged solutions of Minerva's QP sit at ≤ 4·10⁻¹⁰ (300 random
#: demands incl. saturated ones and failures); an iterate stopped by ``max_iter`` on a wrong active
#: set is off by ≥ 10⁻² (a violated bound or a wrong-signed multiplier).
KKT_TOL = 1.0e-6

#: inputs of :func:`allocation_step_function`, in order: (name, shape, unit)
ALLOCATION_INPUTS = (("tau", "6", "N, N·m"), ("u_prev", "n", "N"), ("failed", "n", "0/1"), ("du_max", "n", "N"))
#: outputs of :func:`allocation_step_function`, in order: (name, shape, unit)
ALLOCATION_OUTPUTS = (("u", "n", "N"), ("fallback", "1", "0/1"), ("residual", "1", "relative"),
                      ("beyond_reach", "1", "0/1"))


@dataclass(frozen=True)
class AllocationResult:
    """The outcome of one allocation.

    Attributes
    ----------
    u : ndarray, shape (n,)
        Commanded thruster forces, N, within the bounds.
    rpm : ndarray, shape (n,)
        Shaft speeds commanded, rpm (from ``u`` through the allocator's mapping).
    u_delivered : ndarray, shape (n,)
        Forces the thrusters deliver at ``rpm`` with their true mapping, N (0 for a failed thruster).
        Equal to ``u`` unless the mapping is wrong (the sea-trial bug).
    tau_demand : ndarray, shape (6,)
        The demanded τ, N and N·m.
    tau_achieved : ndarray, shape (6,)
        T · u_delivered.
    tau_unallocated : ndarray, shape (6,)
        τ_demand − τ_achieved.
    saturated : ndarray of bool, shape (n,)
        True where a working thruster's force is at its force bound.
    rate_limited : ndarray of bool, shape (n,)
        True where the force is at its rate-limit bound (and not at a force bound).
    method : str
    status : str
        ``"solved"`` or ``"not solved"`` (the QP's KKT residual above :data:`KKT_TOL`);
        ``"direct"`` for the closed-form methods.
    fallback : bool
        True if the QP did not solve and the clipped weighted pseudo-inverse was returned.
    iterations : int
        Always 0: the QP is solved inside the step Function, whose solver statistics are not
        visible (kept for the result's layout; see ``residual``).
    beyond_reach : bool
        True if a component of τ was more than :data:`BEYOND_REACH` times the largest |τ_j| the
        thrusters can give and the demand was scaled down along its own direction before allocation (``tau_demand`` and
        ``tau_unallocated`` still refer to the demand as given).
    residual : float
        The QP's relative KKT residual (0 for the closed-form methods).
    """

    u: np.ndarray
    rpm: np.ndarray
    u_delivered: np.ndarray
    tau_demand: np.ndarray
    tau_achieved: np.ndarray
    tau_unallocated: np.ndarray
    saturated: np.ndarray
    rate_limited: np.ndarray
    method: str
    status: str = "direct"
    fallback: bool = False
    iterations: int = 0
    beyond_reach: bool = False
    residual: float = 0.0

    def as_dict(self, names=None) -> dict:
        """Plain-list form for JSON (``names``: thruster names, added as ``thrusters``)."""
        d = {
            "u": self.u.tolist(),
            "rpm": self.rpm.tolist(),
            "u_delivered": self.u_delivered.tolist(),
            "tau_demand": self.tau_demand.tolist(),
            "tau_achieved": self.tau_achieved.tolist(),
            "tau_unallocated": self.tau_unallocated.tolist(),
            "saturated": [bool(s) for s in self.saturated],
            "rate_limited": [bool(s) for s in self.rate_limited],
            "method": self.method,
            "status": self.status,
            "fallback": self.fallback,
            "iterations": self.iterations,
            "beyond_reach": self.beyond_reach,
            "residual": self.residual,
        }
        if names is not None:
            d = {"thrusters": list(names), **d}
        return d


def weighted_pseudo_inverse(T, weights, dof_weights, rcond: float = 1e-10) -> np.ndarray:
    """T_w⁺ (n × 6) = W^(−1/2) (Q^(1/2) T W^(−1/2))⁺ Q^(1/2).

    For full-row-rank T this is Fossen's W⁻¹Tᵀ(TW⁻¹Tᵀ)⁻¹ (2011 eq. 11.32); for a rank-deficient T
    it returns the least-W-norm u among the minimisers of ‖Q^(1/2)(T u − τ)‖, which is the limit of
    the QP of :class:`QPAllocator` without bounds as Q/W → ∞. Columns with weight ``inf`` (failed
    thrusters) get zero force.

    Parameters
    ----------
    T : array_like, shape (6, n)
    weights : array_like, shape (n,)
        Diagonal of W, positive (``inf`` removes a thruster).
    dof_weights : array_like, shape (6,)
        Diagonal of Q, non-negative.
    """
    T = np.asarray(T, float)
    w = np.asarray(weights, float)
    q = np.sqrt(np.asarray(dof_weights, float))
    w_isqrt = np.where(np.isfinite(w), 1.0 / np.sqrt(w), 0.0)
    Ts = q[:, None] * T * w_isqrt[None, :]
    return w_isqrt[:, None] * np.linalg.pinv(Ts, rcond=rcond) * q[None, :]


# --------------------------------------------------------------------------------------------
# configuration


def _per_thruster(params: VesselParameters, value, default: float, key: str, source, positive: bool,
                  allow_inf: bool) -> np.ndarray:
    """A per-thruster array from None, a scalar, a sequence (model order) or a {name: value} map."""
    n = len(params.thrusters)
    if value is None:
        return np.full(n, float(default))
    if isinstance(value, Mapping):
        out = np.full(n, float(default))
        for name, v in value.items():
            if name not in params.thruster_names:
                raise InputError(f"unknown thruster {name!r}; the model has {', '.join(params.thruster_names)}",
                                 source, f"{key}.{name}")
            out[params.thruster_names.index(name)] = _number(v, source, f"{key}.{name}", positive, allow_inf)
        return out
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return np.full(n, _number(value, source, key, positive, allow_inf))
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError("must be a number, a list of numbers or a table {thruster = number}", source, key) from None
    if arr.shape != (n,):
        raise InputError(f"must have one value per thruster ({n}), got shape {arr.shape}", source, key)
    for i, v in enumerate(arr):
        _number(float(v), source, f"{key}[{i}]", positive, allow_inf)
    return arr


def _number(v, source, key, positive: bool, allow_inf: bool) -> float:
    """One weight or limit: > 0 (``positive``) or ≥ 0, +inf only with ``allow_inf``."""
    f = number(gt=0.0, allow_inf=allow_inf) if positive else number(ge=0.0, allow_inf=allow_inf)
    return float(f.check(v, source, key))


def _dof_weights(value, source, key="dof_weights", T=None):
    """Validated DOF weights: an array (6,) — the entries a table leaves out, and all six for None, from
    :func:`default_dof_weights` of ``T``. Without ``T`` (the scenario schema, before the vessel is known)
    None and a table are validated and returned as they are, for the allocator to complete."""
    if value is None:
        return None if T is None else default_dof_weights(T)
    if isinstance(value, Mapping):
        out = default_dof_weights(T) if T is not None else np.ones(6)
        for name, v in value.items():
            if name not in DOF_NAMES:
                raise InputError(f"unknown DOF {name!r} (use {', '.join(DOF_NAMES)})", source, f"{key}.{name}")
            out[DOF_NAMES.index(name)] = _number(v, source, f"{key}.{name}", False, False)
    else:
        try:
            out = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise InputError("must be a list of 6 numbers (surge … yaw)", source, key) from None
        if out.shape != (6,):
            raise InputError(f"must be a list of 6 numbers (surge … yaw), got shape {out.shape}", source, key)
        for i, v in enumerate(out):
            _number(float(v), source, f"{key}[{i}]", False, False)
    if isinstance(value, Mapping) and T is None:
        return dict(value)
    if not np.any(out > 0):
        raise InputError("at least one DOF weight must be positive", source, key)
    return out


def _dof_weights_field(v):
    """The schema's value: a tuple of 6, or a table by DOF (completed by the allocator from T)."""
    if v is None:
        return None
    return dict(v) if isinstance(v, Mapping) else tuple(float(x) for x in v)


def _rate_limits(v, source, key):
    if isinstance(v, Mapping):
        return {k: _number(x, source, f"{key}.{k}", True, True) for k, x in v.items()}
    return _number(v, source, key, True, True)


def _names(v, source, key) -> tuple:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, (list, tuple)) or not all(isinstance(f, str) for f in v):
        raise InputError("must be a list of thruster names", source, key)
    return tuple(v)


ALLOCATION = Schema("allocation", {
    "method": choice(METHODS, "qp", "allocation method"),
    "weights": Field("map", None, "W's diagonal by thruster name (default 1)", item=number(gt=0.0)),
    "dof_weights": Field("any", None, "weights of the DOFs surge … yaw (6 numbers or a table by DOF; default "
                         f"1, and {UNACTUATED_DOF_WEIGHT} for roll or pitch where the vessel's T does not actuate it "
                         "independently)",
                         parser=lambda v, s, k: _dof_weights_field(_dof_weights(v, s, k)),
                         text="6 numbers ≥ 0 or table by DOF"),
    "rate_limits": Field("any", None, "thruster rate limits: one number or a table by thruster (default: the "
                         "vessel file's)", unit="N/s", parser=_rate_limits, text="number > 0 or table by thruster"),
    "failed": Field("any", (), "failed thruster names", parser=_names, text="list of thruster names"),
    "mapping": Field("map", None, "use another thruster's rpm mapping {thruster = other} (the sea-trial bug)",
                     item=string()),
}, doc="thrust allocation")
"""The ``[allocation]`` table, declared once."""


@dataclass(frozen=True)
class AllocationConfig:
    """Allocation settings as data (a scenario's ``[allocation]`` table).

    Keys: ``method`` ("qp", "pinv", "thesis"), ``weights`` ({thruster: w}, W's diagonal, default 1),
    ``dof_weights`` (6 numbers, surge … yaw, or {dof: w}; default :func:`default_dof_weights` of T),
    ``rate_limits`` (N/s: one number or {thruster: r}; default: the model file's), ``failed``
    (thruster names), ``mapping`` ({thruster: other}: use another thruster's rpm mapping, the
    sea-trial bug).
    """

    method: str = "qp"
    weights: Mapping[str, float] | None = None
    dof_weights: tuple | None = None
    rate_limits: Mapping[str, float] | float | None = None
    failed: tuple = ()
    mapping: Mapping[str, str] | None = None
    source: str = field(default="<dict>", compare=False)

    @classmethod
    def from_dict(cls, d: Mapping, source="<dict>") -> "AllocationConfig":
        """Validate a parsed table (:data:`ALLOCATION`); errors are InputError(msg, source, "allocation.<key>")."""
        return cls(**ALLOCATION.parse(d, str(source)), source=str(source))

    def to_dict(self) -> dict:
        """The ``[allocation]`` table with every default filled in."""
        return ALLOCATION.dump(self)

    def make(self, params: VesselParameters, dt: float | None = None) -> "Allocator":
        """The allocator for ``params``; thruster names are checked here (InputError naming the key)."""
        for key, table in (("weights", self.weights), ("rate_limits", self.rate_limits), ("mapping", self.mapping)):
            if isinstance(table, Mapping):
                for name in table:
                    if name not in params.thruster_names:
                        raise InputError(f"unknown thruster {name!r}; the model has {', '.join(params.thruster_names)}",
                                         self.source, f"allocation.{key}.{name}")
        if self.mapping:
            for name, other in self.mapping.items():
                if other not in params.thruster_names:
                    raise InputError(f"unknown thruster {other!r}", self.source, f"allocation.mapping.{name}")
        for name in self.failed:
            if name not in params.thruster_names:
                raise InputError(f"unknown thruster {name!r}; the model has {', '.join(params.thruster_names)}",
                                 self.source, "allocation.failed")
        return make_allocator(params, method=self.method, weights=self.weights, dof_weights=self.dof_weights,
                              failed=self.failed, rate_limit=self.rate_limits, mapping=self.mapping, dt=dt)


# --------------------------------------------------------------------------------------------
# the step Function


def _failure_table(T, weights, dof_weights, failures: bool = True) -> list[np.ndarray] | None:
    """T_w⁺ for every set of failed thrusters (index Σ 2^i over the failed i; only the all-working set
    without ``failures``), or None for n > 10."""
    n = T.shape[1]
    if n > 10:
        return None
    table = []
    for k in range(2 ** n if failures else 1):
        mask = np.array([(k >> i) & 1 for i in range(n)], bool)
        table.append(weighted_pseudo_inverse(T, np.where(mask, np.inf, weights), dof_weights))
    return table


def _unconstrained_table(T, weights, dof_weights, failures: bool = True) -> list[np.ndarray] | None:
    """For every set of failed thrusters (only the all-working set without ``failures``), the exact
    minimiser of the QP without its bounds: u = (W + TᵀQT)⁻¹ TᵀQ τ over the working thrusters (0 for the
    failed), Q = SLACK_SCALE · dof_weights (the stationarity of uᵀWu + (Tu − τ)ᵀQ(Tu − τ)); None for n > 10."""
    n = T.shape[1]
    if n > 10:
        return None
    W, Q = np.diag(np.asarray(weights, float)), SLACK_SCALE * np.diag(np.asarray(dof_weights, float))
    table = []
    for k in range(2 ** n if failures else 1):
        on = np.array([not ((k >> i) & 1) for i in range(n)], bool)
        K = np.zeros((n, 6))
        if on.any():
            Ti = T[:, on]
            K[on] = np.linalg.solve(W[np.ix_(on, on)] + Ti.T @ Q @ Ti, Ti.T @ Q)
        table.append(K)
    return table


def allocation_step_function(T, u_min, u_max, weights, dof_weights, method: str = "qp", thesis_gain=None,
                             max_iter: int = 1000, name: str = "allocation", failures: bool = True) -> ca.Function:
    """The allocation law as one named Function, ``u = allocation(τ, u_prev, failed, du_max)``.

    Parameters
    ----------
    T : array_like, shape (6, n)
        Thrust configuration (baked in).
    u_min, u_max : array_like, shape (n,)
        The thrusters' nominal force bounds, N (a failed thruster's are set to 0 from the mask).
    weights, dof_weights : array_like, shape (n,) and (6,)
        W's and (relative) Q's diagonals; Q = :data:`SLACK_SCALE` · dof_weights.
    method : {"qp", "pinv", "thesis"}
    thesis_gain : array_like, shape (n, 4), optional
        L T₄⁺ of the thesis's allocation (method "thesis" only), applied to τ's rows X, Y, Z, N.
    max_iter : int
        qrqp's iteration limit (method "qp").
    failures : bool
        False for a run in which no thruster fails: the closed-form tables (the fallback's T_w⁺ and the
        unconstrained minimiser, one entry per set of failed thrusters, 2ⁿ of them) hold only the
        all-working set, and ``failed`` must stay 0. The C of the BlueROV2's 8 thrusters is then a fraction
        of the 256 sets' straight-line code (≈ 50 s of gcc in a closed loop's library).

    Returns
    -------
    ca.Function
        Inputs (:data:`ALLOCATION_INPUTS`):

        ``tau`` (6,) N, N·m — the demand; scaled along its own direction to :data:`BEYOND_REACH`
        × reach if beyond it. ``u_prev`` (n,) N — the previous forces, centre of the rate box.
        ``failed`` (n,) 0/1 — failed thrusters (bounds 0; "pinv" and the fallback re-plan without
        them). ``du_max`` (n,) N — half-width of the rate box, rate_limit·dt (``inf``: none).

        Outputs (:data:`ALLOCATION_OUTPUTS`):

        ``u`` (n,) N — the forces, exactly within [lo, hi] = force bounds ∩ (u_prev ± du_max).
        ``fallback`` 0/1 — the QP's KKT residual exceeded :data:`KKT_TOL` (or was not a number)
        and u is the clipped weighted pseudo-inverse. ``residual`` — that relative KKT residual
        (0 for the closed-form methods). ``beyond_reach`` 0/1 — τ was scaled down.

    Notes
    -----
    The QP (Fossen 2011 §11.2.3) over z = [u; √q·s] is ½ zᵀ H z with H = 2 diag(W, dof_weights)
    subject to T u − s = τ and lo ≤ u ≤ hi, solved by ``qrqp`` (``ca.conic``; C-code generating). The
    Function is an MX graph around the conic call, its arithmetic done in SX sub-Functions.
    """
    T = np.asarray(T, float)
    n = T.shape[1]
    u_min = np.asarray(u_min, float).reshape(n)
    u_max = np.asarray(u_max, float).reshape(n)
    w = np.asarray(weights, float).reshape(n)
    qd = np.asarray(dof_weights, float).reshape(6)
    reach = float(np.max(np.abs(T) @ np.maximum(np.abs(u_min), np.abs(u_max))))
    beyond = BEYOND_REACH * reach

    # ---- SX: the demand actually allocated, the bounds of this call, the linear map ----
    tau = ca.SX.sym("tau", 6)
    u_prev = ca.SX.sym("u_prev", n)
    failed = ca.SX.sym("failed", n)
    du_max = ca.SX.sym("du_max", n)
    off = failed > 0.5
    lo_f = ca.if_else(off, 0.0, ca.DM(u_min))  # a failed thruster's bounds are 0 (Allocator.set_failed)
    hi_f = ca.if_else(off, 0.0, ca.DM(u_max))
    # the rate box u_prev ± du_max clipped into the force bounds (np.clip = min(max(x, lo), hi))
    lo = ca.fmin(ca.fmax(u_prev - du_max, lo_f), hi_f)
    hi = ca.fmin(ca.fmax(u_prev + du_max, lo_f), hi_f)
    big = ca.mmax(ca.fabs(tau))
    is_beyond = big > beyond
    tau_s = ca.if_else(is_beyond, tau * (beyond / big), tau)  # see BEYOND_REACH
    idx = sum(ca.if_else(off[i], float(2 ** i), 0.0) for i in range(n))  # the failure set, Σ 2^i over the failed

    def linear(tau_s, off, idx):  # the closed-form allocation of tau_s (thesis gain or T_w⁺ of the failure set)
        if method == "thesis":
            G = np.asarray(thesis_gain, float).reshape(n, 4)
            return ca.mtimes(ca.DM(G), tau_s[list(REDUCED_DOFS)])
        table = _failure_table(T, w, qd, failures)
        if table is None:  # too many thrusters for a table: the all-working inverse, failed columns zeroed
            return ca.if_else(off, 0.0, ca.mtimes(ca.DM(weighted_pseudo_inverse(T, w, qd)), tau_s))
        u_lin = ca.DM.zeros(n)
        for k, Gk in enumerate(table):
            u_lin = u_lin + ca.if_else(idx == k, ca.mtimes(ca.DM(Gk), tau_s), ca.DM.zeros(n))
        return u_lin

    u_clip = ca.fmin(ca.fmax(linear(tau_s, off, idx), lo), hi)
    # the QP is solved in units of σ = the largest of |τ|, the bounds and 1 (N): every variable and
    # datum divided by σ leaves the minimiser the same (scaled), and keeps qrqp's gradients O(√q)
    # whatever the demand — its dual tolerance is absolute (see the slack scaling below)
    sigma = ca.fmax(1.0, ca.fmax(ca.mmax(ca.fabs(tau_s)), ca.fmax(ca.mmax(ca.fabs(lo)), ca.mmax(ca.fabs(hi)))))
    opts = {"cse": True}
    if method != "qp":
        prep = ca.Function(f"{name}_prepare", [tau, u_prev, failed, du_max],
                           [tau_s, lo, hi, u_clip, ca.if_else(is_beyond, 1.0, 0.0), sigma], opts)
        flag0 = ca.SX(0.0)
        _, _, _, u_c, bey, _ = prep(tau, u_prev, failed, du_max)
        return ca.Function(name, [tau, u_prev, failed, du_max], [u_c, flag0, flag0, bey],
                           [a for a, _, _ in ALLOCATION_INPUTS], [a for a, _, _ in ALLOCATION_OUTPUTS])
    # the QP's data of this call; the closed-form fallback is its own Function, evaluated only where the QP runs
    prep = ca.Function(f"{name}_prepare", [tau, u_prev, failed, du_max],
                       [tau_s, lo, hi, ca.if_else(is_beyond, 1.0, 0.0), sigma, idx], opts)
    lo_s, hi_s, tau_ss, idx_s = ca.SX.sym("lo", n), ca.SX.sym("hi", n), ca.SX.sym("tau_s", 6), ca.SX.sym("index")
    fallback = ca.Function(f"{name}_fallback", [tau_ss, lo_s, hi_s, failed, idx_s],
                           [ca.fmin(ca.fmax(linear(tau_ss, off, idx_s), lo_s), hi_s)], opts)

    # ---- the QP through ca.conic (qrqp) ----
    # The slack is solved for in the scaled variable s' = √q·s, so that sᵀQs = s'ᵀ diag(dof) s' and
    # H = 2 diag(W, dof) is O(1): with s itself (H up to 2·10⁶) the gradients reach 10¹¹ and qrqp's
    # absolute dual tolerance (10⁻⁸) became unattainable — it cycled to max_iter on some saturated
    # demands. The problem and its minimiser are the same.
    rq = float(np.sqrt(SLACK_SCALE))
    H = ca.DM(np.diag(np.concatenate([2.0 * w, 2.0 * qd])))
    A = ca.DM(np.hstack([T, -np.eye(6) / rq]))
    solver = ca.conic(f"{name}_qp", "qrqp", {"h": H.sparsity(), "a": A.sparsity()},
                      {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False,
                       "max_iter": int(max_iter)})

    # SX: KKT residual of the returned point (of the problem in units of σ, so each part is relative)
    # and the accepted / fallback choice
    z = ca.SX.sym("z", n + 6)
    lam_a = ca.SX.sym("lam_a", 6)
    lam_x = ca.SX.sym("lam_x", n + 6)
    u_fb = ca.SX.sym("u_fb", n)
    sig = ca.SX.sym("sigma")
    lo_h, hi_h, tau_h = lo_s / sig, hi_s / sig, tau_ss / sig
    u_h = z[:n]
    Hz = ca.mtimes(H, z)
    scale = 1.0 + ca.mmax(ca.fabs(Hz))  # the size of the gradient terms
    stationarity = ca.mmax(ca.fabs(Hz + ca.mtimes(A.T, lam_a) + lam_x)) / scale  # ∇L = 0
    equality = ca.mmax(ca.fabs(ca.mtimes(A, z) - tau_h))  # T u − s = τ (|τ|/σ ≤ 1)
    bounds = ca.fmax(0.0, ca.mmax(ca.vertcat(u_h - hi_h, lo_h - u_h)))  # (|bounds|/σ ≤ 1)
    # complementarity with the sign convention of ca.conic (λ > 0 at an upper bound, < 0 at a lower)
    lu = lam_x[:n]
    complementarity = ca.mmax(ca.fmax(lu, 0.0) * (hi_h - u_h) + ca.fmax(-lu, 0.0) * (u_h - lo_h)) / scale
    free_slack = ca.mmax(ca.fabs(lam_x[n:])) / scale  # s has no bounds: its multipliers must vanish
    residual = ca.fmax(ca.fmax(stationarity, equality), ca.fmax(ca.fmax(bounds, complementarity), free_slack))
    ok = residual <= KKT_TOL  # False for NaN too
    u_out = ca.if_else(ok, ca.fmin(ca.fmax(sig * u_h, lo_s), hi_s), u_fb)  # exactly within the bounds
    accept = ca.Function(f"{name}_accept", [z, lam_a, lam_x, lo_s, hi_s, tau_ss, u_fb, sig],
                         [u_out, ca.if_else(ok, 0.0, 1.0), residual], opts)

    # the QP branch as a Function of this call's data (a Switch branch then receives them, computed once)
    tau_b, lo_b, hi_b, sig_b, idx_b = (ca.MX.sym(k, m) for k, m in (("tau_s", 6), ("lo", n), ("hi", n), ("sigma", 1),
                                                                    ("index", 1)))
    failed_b = ca.MX.sym("failed", n)
    inf6 = ca.DM.inf(6)
    sol = solver(h=H, a=A, g=ca.DM.zeros(n + 6), lba=tau_b / sig_b, uba=tau_b / sig_b,
                 lbx=ca.vertcat(lo_b / sig_b, -inf6), ubx=ca.vertcat(hi_b / sig_b, inf6))
    u_b, fb_b, res_b = accept(sol["x"], sol["lam_a"], sol["lam_x"], lo_b, hi_b, tau_b,
                              fallback(tau_b, lo_b, hi_b, failed_b, idx_b), sig_b)
    qp_args = [tau_b, lo_b, hi_b, sig_b, failed_b, idx_b]
    qp_branch = ca.Function(f"{name}_qp_branch", qp_args, [ca.vertcat(u_b, fb_b, res_b)])

    tau_m, u_prev_m, failed_m, du_m = (ca.MX.sym(a, int(sh) if sh != "n" else n) for a, sh, _ in ALLOCATION_INPUTS)
    tau_s_m, lo_m, hi_m, bey_m, sig_m, idx_m = prep(tau_m, u_prev_m, failed_m, du_m)
    args_m = [tau_s_m, lo_m, hi_m, sig_m, failed_m, idx_m]
    # Most demands leave every thruster inside its box: then the minimiser without the bounds is the QP's
    # minimiser (the problem is convex), known in closed form per failure set; qrqp runs only when a bound
    # binds (a Switch: only the branch taken is executed, on this call's data computed once above).
    unc = _unconstrained_table(T, w, qd, failures)
    if unc is None:
        solved = qp_branch(*args_m)
        u_m, fb_m, res_m = solved[0:n], solved[n], solved[n + 1]
    else:
        # one switch on the failure set: only its own K τ is evaluated (not 2ⁿ of them)
        cases = [ca.Function(f"{name}_unconstrained_{k}", [tau_b], [ca.mtimes(ca.DM(Kk), tau_b)])
                 for k, Kk in enumerate(unc)]
        zero = ca.Function(f"{name}_unconstrained_none", [tau_b], [ca.DM.zeros(n)])
        u_unc = ca.Function.conditional(f"{name}_unconstrained", cases, zero)(idx_m, tau_s_m)
        inside = ca.logic_and(ca.mmin(u_unc - lo_m) >= 0, ca.mmin(hi_m - u_unc) >= 0)
        skip = ca.Function(f"{name}_qp_skipped", qp_args, [ca.DM.zeros(n + 2)])
        solved = ca.Function.if_else(f"{name}_qp_if_bound_binds", skip, qp_branch)(inside, *args_m)
        u_m = ca.if_else(inside, u_unc, solved[0:n])
        fb_m = ca.if_else(inside, 0.0, solved[n])
        res_m = ca.if_else(inside, 0.0, solved[n + 1])
    return ca.Function(name, [tau_m, u_prev_m, failed_m, du_m], [u_m, fb_m, res_m, bey_m],
                       [a for a, _, _ in ALLOCATION_INPUTS], [a for a, _, _ in ALLOCATION_OUTPUTS])


# --------------------------------------------------------------------------------------------
# allocators


class Allocator:
    """Common part of the allocation methods: bounds, failures, rate limits, mapping, results.

    Use :func:`make_allocator`. Attributes ``thruster_names`` (n,), ``T`` (6 × n), ``u_min``,
    ``u_max`` (n,, N; zero for failed thrusters), ``failed`` (names), ``failed_mask`` (n,, 0/1),
    ``weights`` (n,), ``dof_weights`` (6,), ``rate_limit`` (n,, N/s), ``mapping`` (dict), ``dt``
    (s or None), and ``function``: the method's :func:`allocation_step_function`, which
    :meth:`allocate` calls (the compiled engine composes the same Function).
    """

    method = ""

    def __init__(self, params: VesselParameters, weights=None, dof_weights=None, failed=(), rate_limit=None,
                 mapping=None, dt: float | None = None, max_iter: int = 1000):
        self.params = params
        self.thruster_names = params.thruster_names
        self.n = len(self.thruster_names)
        T = thrust_configuration(params)
        T.setflags(write=False)
        self.T = T
        self.weights = _per_thruster(params, weights, 1.0, "weights", params.source, positive=True, allow_inf=False)
        self.dof_weights = _dof_weights(dof_weights, params.source, T=T)
        rl_default = np.array([t.rate_limit for t in params.thrusters])
        if rate_limit is None:
            self.rate_limit = rl_default
        else:
            self.rate_limit = _per_thruster(params, rate_limit, float("inf"), "rate_limit", params.source,
                                            positive=True, allow_inf=True)
        self.mapping = validate_mapping(params, mapping)
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive number of seconds, got {dt}", key="dt")
        self.dt = dt
        self._u_min_nominal, self._u_max_nominal = force_bounds(params)
        # the largest |τ_j| the force box gives in any DOF (the scale of "beyond reach")
        self._reach = float(np.max(np.abs(T) @ np.maximum(np.abs(self._u_min_nominal), np.abs(self._u_max_nominal))))
        self._beyond = BEYOND_REACH * self._reach  # |τ_j| above which a demand is "beyond reach"
        self._sat_tol = _SAT_RTOL * np.maximum(self._u_max_nominal - self._u_min_nominal, 1e-12)
        # (h_forward, h_reverse) used to command rpm, and the thrusters' own (true) ones
        hf, hr = mapping_coefficients(params, self.mapping or None)
        self._h_cmd = (hf, hr - hf)
        hf, hr = mapping_coefficients(params, None)
        self._h_true = (hf, hr - hf)
        self._rate_limited = bool(np.any(np.isfinite(self.rate_limit)))
        self.max_iter = int(max_iter)
        self._call = None  # the CasADi VM (self.function) until compile()
        self.failures_possible = True  # see without_failures()
        self._zeros = np.zeros(self.n)
        self._no_rate = np.full(self.n, np.inf)
        self.u_last: np.ndarray | None = None
        self.failed: tuple[str, ...] = ()
        self._failed_mask = np.zeros(self.n, bool)
        self.failed_mask = np.zeros(self.n)
        self.u_min, self.u_max = self._u_min_nominal.copy(), self._u_max_nominal.copy()
        self.set_failed(failed)

    def _thesis_gain(self):  # overridden by the thesis method
        return None

    @cached_property
    def function(self) -> ca.Function:
        """:func:`allocation_step_function` of this allocator (built on first use: a cached compiled loop
        never needs the graph)."""
        return allocation_step_function(self.T, self._u_min_nominal, self._u_max_nominal, self.weights,
                                        self.dof_weights, method=self.method, thesis_gain=self._thesis_gain(),
                                        max_iter=self.max_iter, name=f"allocation_{self.method}",
                                        failures=self.failures_possible)

    def without_failures(self) -> "Allocator":
        """Declare that no thruster fails while this allocator flies (a run whose scenario schedules no
        failure): :attr:`function` then holds the all-working set's closed forms only
        (``allocation_step_function(..., failures=False)``), and :meth:`set_failed` refuses a failure.
        Call before :attr:`function` is first used. Returns self."""
        if "function" in self.__dict__ or self.failed:
            raise RuntimeError("without_failures() must come before the allocation Function is built, on an "
                               "allocator with no failed thruster")
        self.failures_possible = False
        return self

    def compile(self) -> "Allocator":
        """Call :attr:`function` as compiled C from now on (cached by its source; a few seconds once).

        The VM call of the QP's Function costs several times the compiled one; a closed loop that
        allocates every sample compiles, a one-off allocation need not. Returns self.
        """
        from ..vessel.codegen import NativeFunction, compile_functions

        if self._call is None:
            so = compile_functions([self.function], f"rovctl_{self.function.name()}")
            self._call = NativeFunction(so, self.function)
        return self

    # ---- failures and bounds --------------------------------------------------------------------
    def set_failed(self, names) -> None:
        """Declare the thrusters ``names`` failed (replacing the previous set); ``()`` repairs all.

        Their bounds become 0; methods that know about failures re-plan without them.
        """
        idx = thruster_index(self.params, names)
        if idx and not self.failures_possible:
            raise RuntimeError(f"a thruster failure ({', '.join(map(str, names))}) on an allocator declared "
                               "without failures (Allocator.without_failures)")
        mask = np.zeros(self.n, bool)
        mask[idx] = True
        self._failed_mask = mask
        self.failed_mask = mask.astype(float)
        self.failed = tuple(self.thruster_names[i] for i in sorted(idx))
        self.u_min = np.where(mask, 0.0, self._u_min_nominal)
        self.u_max = np.where(mask, 0.0, self._u_max_nominal)
        # saturation thresholds; a failed thruster (bounds 0) never counts as saturated
        self._sat_hi = np.where(mask, np.inf, self.u_max - self._sat_tol)
        self._sat_lo = np.where(mask, -np.inf, self.u_min + self._sat_tol)

    def rate_box(self, dt=None) -> np.ndarray:
        """The ``du_max`` input of :attr:`function` for a call ``dt`` s after the previous one, N."""
        dt = self.dt if dt is None else dt
        if dt is None or not self._rate_limited:
            return self._no_rate
        return self.rate_limit * dt

    def bounds(self, u_prev=None, dt=None) -> tuple[np.ndarray, np.ndarray]:
        """The bounds (lo, hi) of this call, N: force bounds ∩ (u_prev ± rate_limit·dt).

        The rate box is clipped into the force bounds, so a failed thruster is at 0 at once.
        """
        lo, hi, _ = self._bounds(u_prev, dt)
        return lo, hi

    def _bounds(self, u_prev, dt):
        dt = self.dt if dt is None else dt
        if u_prev is None:
            u_prev = self.u_last
        if u_prev is None or dt is None or not self._rate_limited:
            return self.u_min, self.u_max, False
        u_prev = np.asarray(u_prev, float).reshape(self.n)
        step = self.rate_limit * dt
        lo = np.clip(u_prev - step, self.u_min, self.u_max)
        hi = np.clip(u_prev + step, self.u_min, self.u_max)
        return lo, hi, True

    # ---- the call -------------------------------------------------------------------------------
    def allocate(self, tau, u_prev=None, dt: float | None = None) -> AllocationResult:
        """Thruster forces for the generalised force ``tau``.

        Parameters
        ----------
        tau : array_like, shape (6,)
            Demanded [X, Y, Z, K, M, N] in the body frame, N and N·m.
        u_prev : array_like, shape (n,), optional
            Previous thruster forces (N) for the rate limits; default: this allocator's last output.
        dt : float, optional
            Time since ``u_prev``, s (default: the allocator's ``dt``). Rate limits apply only
            when a previous u and dt are known.
        """
        tau = np.array(tau, dtype=float).reshape(6)
        if not (tau.max() <= self._beyond and tau.min() >= -self._beyond) and not np.all(np.isfinite(tau)):
            raise InputError(f"tau must be 6 finite numbers, got {tau.tolist()}", key="tau")
        lo, hi, rate_on = self._bounds(u_prev, dt)
        if rate_on:
            prev = np.asarray(self.u_last if u_prev is None else u_prev, float).reshape(self.n)
            du = self.rate_box(dt)
        else:
            prev, du = self._zeros, self._no_rate
        u, fallback, residual, beyond = (self._call or self.function)(tau, prev, self.failed_mask, du)
        u = np.array(u, dtype=float).ravel()  # a copy: a compiled call returns views of its buffers
        self.u_last = u
        fallback = bool(np.array(fallback, dtype=float).ravel()[0] > 0.5)
        if self.method == "qp":
            status = "not solved" if fallback else "solved"
        else:
            status = "direct"
        result = self._result(tau, u, lo, hi, rate_on, status, fallback, 0)
        return dataclasses.replace(result, beyond_reach=bool(np.array(beyond, dtype=float).ravel()[0] > 0.5),
                                   residual=float(np.array(residual, dtype=float).ravel()[0]))

    def _result(self, tau, u, lo, hi, rate_on, status, fallback, iters) -> AllocationResult:
        if self.params.thrust_map != "sqrt":
            # a chart (PWM µs) or linear (V) command, one map for every thruster: the command is the map's
            # inverse of u, so it delivers u; a failed thruster gets the neutral command
            rpm = force_to_command(self.params, u)
            rpm[self._failed_mask] = neutral_command(self.params)
            u_del = u
        elif self.mapping:
            # force_to_rpm / rpm_to_force inlined with precomputed coefficients: this runs every call
            # and numpy's per-operation cost (≈ 1–2 µs) dominates for n = 5
            hf, dh = self._h_cmd
            rpm = np.copysign((hf + (u < 0) * dh) * np.sqrt(np.abs(u)), u)
            np.clip(rpm, -self.params.rpm_max, self.params.rpm_max, out=rpm)
            hf_t, dh_t = self._h_true
            u_del = np.copysign((rpm / (hf_t + (rpm < 0) * dh_t)) ** 2, rpm)
            u_del[self._failed_mask] = 0.0
        else:
            hf, dh = self._h_cmd
            rpm = np.copysign((hf + (u < 0) * dh) * np.sqrt(np.abs(u)), u)
            u_del = u  # failed thrusters are already at their zero bounds
        tau_ach = self.T @ u_del
        sat = (u >= self._sat_hi) | (u <= self._sat_lo)
        if rate_on:
            tol = self._sat_tol
            rate = ~sat & ~self._failed_mask & (((u >= hi - tol) & (hi < self.u_max)) | ((u <= lo + tol) & (lo > self.u_min)))
        else:
            rate = np.zeros(self.n, bool)
        return AllocationResult(u=u, rpm=rpm, u_delivered=u_del, tau_demand=tau, tau_achieved=tau_ach,
                                tau_unallocated=tau - tau_ach, saturated=sat, rate_limited=rate,
                                method=self.method, status=status, fallback=fallback, iterations=int(iters))

    def reset(self) -> None:
        """Forget the previous output (rate limits start afresh)."""
        self.u_last = None

    def __repr__(self) -> str:
        failed = f", failed={list(self.failed)}" if self.failed else ""
        mapping = f", mapping={self.mapping}" if self.mapping else ""
        return f"{type(self).__name__}(method={self.method!r}, thrusters={list(self.thruster_names)}{failed}{mapping})"


class ThesisAllocator(Allocator):
    """The thesis's allocation (§5.1.2): u = L T₄⁺ [X, Y, Z, N], then clipped to the bounds."""

    method = "thesis"

    def _thesis_gain(self):
        self.L, self.T4 = lumped_configuration(self.params)
        # T₄ is square and invertible for Minerva; pinv keeps the method defined for other layouts
        return self.L @ np.linalg.pinv(self.T4)


class PinvAllocator(Allocator):
    """Weighted pseudo-inverse with clipping: u = clip(T_w⁺ τ) (failed thrusters removed from T)."""

    method = "pinv"


class QPAllocator(Allocator):
    """Constrained allocation by the QP min uᵀWu + sᵀQs s.t. T u = τ + s, lo ≤ u ≤ hi (qrqp).

    Parameter beyond :class:`Allocator`'s: ``max_iter`` (qrqp's iteration limit, default 1000).
    ``warm_start`` is accepted and ignored (the active-set solve starts afresh every call; the
    option belonged to the ADMM solver used before).
    """

    method = "qp"

    def __init__(self, params, warm_start: bool = True, **kw):
        super().__init__(params, **kw)


_CLASSES = {"qp": QPAllocator, "pinv": PinvAllocator, "thesis": ThesisAllocator}


def make_allocator(params: VesselParameters, method="qp", weights=None, dof_weights=None, failed=(), rate_limit=None,
                   mapping=None, dt: float | None = None, **solver_options) -> Allocator:
    """Build an allocator.

    Parameters
    ----------
    params : VesselParameters
    method : {"qp", "pinv", "thesis"} or AllocationConfig
        The method, or a whole configuration (then the other settings must be left at their defaults).
    weights : mapping or array_like, optional
        W's diagonal per thruster ({name: w} or (n,)), positive; default 1.
    dof_weights : array_like, shape (6,), optional
        Q's diagonal (relative), surge … yaw; default :func:`default_dof_weights` of the vessel's T.
    failed : iterable of str
        Failed thrusters (bounds 0).
    rate_limit : float, mapping or array_like, optional
        N/s, one for all, per name or (n,); default: the model file's (∞ unless set).
    mapping : dict, optional
        {thruster: other}: compute thruster's rpm with other's coefficients (the sea-trial bug).
    dt : float, optional
        Default time between calls, s, for the rate limits.
    **solver_options
        For "qp": ``max_iter`` (and ``warm_start``, ignored).
    """
    if isinstance(method, AllocationConfig):
        if weights is not None or dof_weights is not None or failed or rate_limit is not None or mapping is not None:
            raise InputError("give either an AllocationConfig or separate settings, not both", key="method")
        return method.make(params, dt=dt)
    if method not in _CLASSES:
        raise InputError(f"unknown allocation method {method!r} (use {', '.join(METHODS)})", key="method")
    if solver_options and method != "qp":
        raise InputError(f"solver options {sorted(solver_options)} apply to method 'qp' only", key="method")
    unknown = sorted(set(solver_options) - {"max_iter", "warm_start"})
    if unknown:
        raise InputError(f"unknown solver options {unknown} (max_iter)", key="method")
    return _CLASSES[method](params, weights=weights, dof_weights=dof_weights, failed=failed, rate_limit=rate_limit,
                            mapping=mapping, dt=dt, **solver_options)


def allocation_table(results, names) -> tuple[list[str], np.ndarray]:
    """Allocations as a labelled table (``rovctl allocate --out OUT.csv``; one row per demand).

    Parameters
    ----------
    results : sequence of AllocationResult
    names : sequence of str
        Thruster names, in the allocator's order.

    Returns
    -------
    columns : list of str
        ``tau_X … tau_N``, ``u_<thruster>`` (N), ``rpm_<thruster>``, ``tau_*_achieved``, ``tau_*_unallocated``,
        ``saturated_<thruster>`` (0/1), ``beyond_reach`` (0/1).
    rows : ndarray, shape (len(results), len(columns))
    """
    from ..vessel.params import TAU_NAMES

    cols = (list(TAU_NAMES) + [f"u_{n}" for n in names] + [f"rpm_{n}" for n in names]
            + [f"{c}_achieved" for c in TAU_NAMES] + [f"{c}_unallocated" for c in TAU_NAMES]
            + [f"saturated_{n}" for n in names] + ["beyond_reach"])
    rows = [np.concatenate([r.tau_demand, r.u, r.rpm, r.tau_achieved, r.tau_unallocated, r.saturated.astype(float),
                            [float(r.beyond_reach)]])
            for r in results]
    return cols, np.array(rows).reshape(len(rows), len(cols))


def allocation_document(results, names, method: str, single: bool) -> dict:
    """Allocations as ``rovctl allocate --json`` prints them: ``thrusters``, ``method``, ``u`` (N), ``rpm``,
    ``tau_achieved``, ``tau_unallocated``, ``saturated``, ``fallback``, ``beyond_reach`` — each a value of the one
    demand (``single``) or a list over the demands."""
    doc = {"thrusters": list(names), "method": method}
    for k in ("u", "rpm", "tau_achieved", "tau_unallocated", "saturated"):
        vals = [getattr(r, k).tolist() for r in results]
        doc[k] = vals[0] if single else vals
    doc["fallback"] = results[0].fallback if single else [r.fallback for r in results]
    doc["beyond_reach"] = results[0].beyond_reach if single else [r.beyond_reach for r in results]
    return doc


def read_demands(path) -> np.ndarray:
    """The demands of a CSV with columns ``tau_X … tau_N`` (``rovctl allocate --tau-csv``), shape (m, 6).

    Raises
    ------
    InputError
        A missing column, or an empty or non-finite value (naming its row).
    """
    from ..io import read_csv_table
    from ..vessel.params import TAU_NAMES

    header, data = read_csv_table(path)
    missing = [c for c in TAU_NAMES if c not in header]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)} (need {', '.join(TAU_NAMES)})", path, "row 1")
    taus = data[:, [header.index(c) for c in TAU_NAMES]]
    bad = np.argwhere(~np.isfinite(taus))
    if bad.size:
        i, j = bad[0]
        raise InputError(f"column {TAU_NAMES[j]!r} is empty or not finite", path, f"row {i + 2}")
    return taus
