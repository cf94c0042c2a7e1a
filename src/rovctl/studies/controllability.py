"""Roll and pitch: actuation, controllability and passive restoring (thesis item 2, §5.1.2).

Three questions, each answered from the thruster geometry and :meth:`VesselModel.linearize` /
:meth:`VesselModel.equilibrium_force` (no equation of motion is written here):

1. **Which DOFs can the thrusters produce?** τ = T u with T (6 × n). A DOF j is *independently
   actuated* if the unit demand e_j lies in range(T); the left null space of T gives the directions
   of τ no thruster combination produces. For Minerva (rank 5) it is one direction,
   τ_M = 0.42·τ_X + 0.05·τ_Z (pitch moment tied to the surge force of the aft thrusters, lever
   l_z4 = 0.42 m, and to the heave force of the verticals, lever −x_v = 0.05 m): sway, roll and yaw
   are independently actuated; surge, heave and pitch only in that combination. The side-by-side
   verticals give roll authority (differential thrust); fore-and-aft verticals would give pitch
   instead (:func:`vertical_placement_sweep`).
2. **Is the linearised vessel controllable with the thrusters?** The PBH test on (A, B T): every
   mode is reachable (rank 12) because M couples surge and pitch, so pitch can be *moved*
   transiently — but a constant pitch moment cannot be *held* while surge and heave are held.
3. **What does the passive restoring do?** Natural periods and damping of the roll and pitch modes
   (eigenvalues of A, identified by participation factors) and the steady roll/pitch offsets under a
   given cable force: at an equilibrium with position and heading (and roll, if actuated) held, the
   thrust T u must equal τ_eq(η) − τ_cable(η) (:meth:`VesselModel.equilibrium_force`), which is only
   possible where that vector lies in range(T); the free angles settle where it does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.optimize as so

from ..errors import InputError
from ..vessel.model import VesselModel, point_force_wrench, rotation
from ..vessel.params import DOF_NAMES, STATE_NAMES, VesselParameters
from ..vessel.thrusters import REDUCED_DOFS, force_bounds, lumped_configuration, thrust_configuration, thruster_index

__all__ = [
    "DEFAULT_ATTACHMENT",
    "ActuationReport",
    "Mode",
    "actuation",
    "pure_authority",
    "vertical_placement_sweep",
    "roll_pitch_modes",
    "pbh_ranks",
    "cable_wrench",
    "steady_offsets",
    "is_attainable",
    "attainable_slice",
]

#: umbilical attachment point in the body frame, m: on top of the frame above the origin. The
#: thesis gives none; a model file may set ``[umbilical] attachment = [x, y, z]``.
DEFAULT_ATTACHMENT = (0.0, 0.0, -0.4)

_RANK_RTOL = 1e-9


def _range_basis(T):
    """Orthonormal bases of range(T) and its orthogonal complement (left null space), and the rank."""
    U, S, _ = np.linalg.svd(T)
    tol = _RANK_RTOL * max(S.max(initial=0.0), 1.0) * max(T.shape)
    r = int(np.sum(S > tol))
    return U[:, :r], U[:, r:], r, S


@dataclass(frozen=True)
class ActuationReport:
    """What the thrusters can produce.

    Attributes
    ----------
    T : ndarray, shape (6, n)
        Thrust configuration with failed thrusters' columns zeroed.
    rank : int
    singular_values : ndarray
    null_directions : ndarray, shape (6, 6 − rank)
        Orthonormal basis of the τ directions no thruster combination produces.
    actuated : tuple of str
        DOFs with a non-zero row in T (some thruster acts on them).
    independent : tuple of str
        DOFs whose unit demand e_j is in range(T).
    coupled : tuple of str
        Actuated DOFs that are not independent (they appear in a null direction).
    relations : tuple of str
        Each null direction as an equation, e.g. ``tau_M = 0.42·tau_X + 0.05·tau_Z``.
    authority : dict
        DOF → (min, max) of a pure demand t·e_j attainable within the force bounds (N or N·m).
    """

    T: np.ndarray
    rank: int
    singular_values: np.ndarray
    null_directions: np.ndarray
    actuated: tuple
    independent: tuple
    coupled: tuple
    relations: tuple
    authority: dict

    def as_dict(self) -> dict:
        """The report as plain data (for ``--json``)."""
        return {
            "rank": self.rank,
            "singular_values": self.singular_values.tolist(),
            "null_directions": self.null_directions.T.tolist(),
            "actuated": list(self.actuated),
            "independent": list(self.independent),
            "coupled": list(self.coupled),
            "relations": list(self.relations),
            "pure_authority": {k: list(v) for k, v in self.authority.items()},
        }


_TAU_SHORT = ("tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N")


def _relation(n) -> str:
    """A null direction nᵀτ = 0 as 'tau_j = Σ c_k tau_k', solved for its largest component."""
    j = int(np.argmax(np.abs(n)))
    terms = []
    for k in range(6):
        if k == j or abs(n[k]) < 1e-9 * abs(n[j]):
            continue
        c = -n[k] / n[j]
        terms.append(f"{c:+.4g}·{_TAU_SHORT[k]}")
    rhs = " ".join(terms).lstrip("+") if terms else "0"
    return f"{_TAU_SHORT[j]} = {rhs}".replace(" +", " + ").replace(" -", " − ")


def pure_authority(T, u_min, u_max, direction, free=()) -> tuple[float, float]:
    """Range (t_min, t_max) of t with t·d attainable: T u = t d, u_min ≤ u ≤ u_max (an LP).

    Parameters
    ----------
    T : array_like, shape (6, n)
    u_min, u_max : array_like, shape (n,)
        N.
    direction : array_like, shape (6,)
        d, e.g. a unit vector e_j for a pure DOF demand.
    free : sequence of int
        Rows of τ left free (not constrained to t·d), e.g. ``(4,)`` to let the pitch moment float.

    Returns
    -------
    (t_min, t_max) : floats (0 when d is not in range(T))
    """
    T = np.asarray(T, float)
    d = np.asarray(direction, float).reshape(6, 1)
    n = T.shape[1]
    rows = [j for j in range(6) if j not in set(free)]
    A_eq = np.hstack([T, -d])[rows]
    bounds = [(lo, hi) for lo, hi in zip(u_min, u_max)] + [(None, None)]
    out = []
    for sign in (1.0, -1.0):
        c = np.zeros(n + 1)
        c[-1] = -sign
        res = so.linprog(c, A_eq=A_eq, b_eq=np.zeros(len(rows)), bounds=bounds, method="highs")
        if res.status != 0:
            raise RuntimeError(f"authority LP failed: {res.message}")
        out.append(float(res.x[-1]))
    t_max, t_min = out
    clean = lambda v: 0.0 if abs(v) < 1e-7 * max(1.0, float(np.max(np.abs(u_max)))) else v  # noqa: E731
    return clean(t_min), clean(t_max)


def actuation(params: VesselParameters, failed=()) -> ActuationReport:
    """Rank of T, actuated / independent / coupled DOFs and pure-DOF authority (failed thrusters removed)."""
    T = thrust_configuration(params)
    idx = thruster_index(params, failed) if failed else []
    T[:, idx] = 0.0
    u_min, u_max = force_bounds(params, failed)
    _, N, r, S = _range_basis(T)
    scale = np.abs(T).max()
    actuated = tuple(DOF_NAMES[j] for j in range(6) if np.abs(T[j]).max() > 1e-12 * scale)
    in_null = np.abs(N).max(axis=1) > 1e-9 if N.shape[1] else np.zeros(6, bool)
    independent = tuple(DOF_NAMES[j] for j in range(6) if DOF_NAMES[j] in actuated and not in_null[j])
    coupled = tuple(DOF_NAMES[j] for j in range(6) if DOF_NAMES[j] in actuated and in_null[j])
    relations = tuple(_relation(N[:, k]) for k in range(N.shape[1]))
    authority = {DOF_NAMES[j]: pure_authority(T, u_min, u_max, np.eye(6)[j]) for j in range(6)}
    return ActuationReport(T=T, rank=r, singular_values=S, null_directions=N, actuated=actuated,
                           independent=independent, coupled=coupled, relations=relations, authority=authority)


def vertical_placement_sweep(params: VesselParameters, layouts=None) -> list[dict]:
    """Roll and pitch authority for other placements of the vertical thrusters.

    Parameters
    ----------
    layouts : sequence of (label, [(x, y, z) per vertical thruster]), optional
        Default: side by side at x = −0.05 m with half-spacings 0.10, 0.22 (rovctl's default) and
        0.30 m, side by side at x = −0.30 m and +0.15 m, fore and aft (x = ±0.30 m, y = 0) and
        diagonal (x = ±0.30 m, y = ±0.22 m).

    Returns
    -------
    list of dict
        label, positions, rank, roll and pitch pure authority (N·m, (min, max)), the pitch moment
        per newton of symmetric heave (m) and the null-space relation(s).
    """
    vert = [i for i, t in enumerate(params.thrusters) if abs(t.direction[2]) > 0.99]
    if len(vert) != 2:
        raise InputError(f"the placement sweep needs two vertical thrusters, the model has {len(vert)}", params.source)
    z = [float(params.thrusters[i].position[2]) for i in vert]
    if layouts is None:
        layouts = [
            ("side by side, y = ±0.10, x = −0.05", [(-0.05, -0.10, z[0]), (-0.05, 0.10, z[1])]),
            ("side by side, y = ±0.22, x = −0.05 (default)", [(-0.05, -0.22, z[0]), (-0.05, 0.22, z[1])]),
            ("side by side, y = ±0.30, x = −0.05", [(-0.05, -0.30, z[0]), (-0.05, 0.30, z[1])]),
            ("side by side, y = ±0.22, x = −0.30", [(-0.30, -0.22, z[0]), (-0.30, 0.22, z[1])]),
            ("side by side, y = ±0.22, x = +0.15", [(0.15, -0.22, z[0]), (0.15, 0.22, z[1])]),
            ("fore and aft, x = ±0.30, y = 0", [(0.30, 0.0, z[0]), (-0.30, 0.0, z[1])]),
            ("diagonal, x = ±0.30, y = ±0.22", [(0.30, -0.22, z[0]), (-0.30, 0.22, z[1])]),
        ]
    out = []
    for label, positions in layouts:
        thr = list(params.thrusters)
        for i, pos in zip(vert, positions):
            t = thr[i]
            thr[i] = dataclasses.replace(t, position=np.array(pos, float))
        p = params.replace(thrusters=tuple(thr))
        rep = actuation(p)
        T = rep.T
        heave = T[:, vert].sum(axis=1)  # equal force on both verticals
        out.append({
            "label": label,
            "positions": [list(map(float, pos)) for pos in positions],
            "rank": rep.rank,
            "roll_authority": list(rep.authority["roll"]),
            "pitch_authority": list(rep.authority["pitch"]),
            "pitch_per_heave": float(heave[4] / heave[2]),
            "independent": list(rep.independent),
            "relations": list(rep.relations),
        })
    return out


# --------------------------------------------------------------------------------------------
# modes of the linearised model


@dataclass(frozen=True)
class Mode:
    """One eigenvalue λ of A: ω_n = |λ|, ζ = −Re λ / |λ|, T_n = 2π/ω_n, T_d = 2π/|Im λ|."""

    name: str
    eigenvalue: complex
    omega_n: float
    zeta: float
    period_natural: float
    period_damped: float
    participation: float

    def as_dict(self) -> dict:
        """The mode as plain data (for ``--json``)."""
        return {
            "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
            "omega_n": self.omega_n,
            "zeta": self.zeta,
            "period_natural_s": self.period_natural,
            "period_damped_s": self.period_damped,
            "participation": self.participation,
        }


def _linear_point(model: VesselModel, x0=None):
    x0 = np.zeros(12) if x0 is None else np.asarray(x0, float)
    tau0 = model.equilibrium_force(x0[:6])
    return model.linearize(x0, tau0)


def roll_pitch_modes(model: VesselModel, x0=None) -> dict[str, Mode]:
    """Roll and pitch modes of the linearisation at rest at ``x0`` (default the origin).

    The model is linearised at ν = 0 with τ₀ = the equilibrium force, A = ∂f/∂x. The mode of a
    state is the eigenvalue with the largest participation factor |v_ki w_ik| (right and left
    eigenvectors, scale-free) in that state (φ for roll, θ for pitch).
    """
    A, _ = _linear_point(model, x0)
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)  # rows are left eigenvectors with W V = I
    P = np.abs(V * W.T)  # P[k, i] = |v_ki w_ik|
    modes = {}
    for name, state in (("roll", STATE_NAMES.index("phi")), ("pitch", STATE_NAMES.index("theta"))):
        i = int(np.argmax(P[state]))
        ev = complex(lam[i])
        if ev.imag < 0:
            ev = ev.conjugate()
        wn = abs(ev)
        zeta = -ev.real / wn if wn > 0 else float("nan")
        Tn = 2 * np.pi / wn if wn > 0 else float("inf")
        Td = 2 * np.pi / abs(ev.imag) if abs(ev.imag) > 1e-12 else float("inf")
        modes[name] = Mode(name, ev, float(wn), float(zeta), float(Tn), float(Td), float(P[state, i]))
    return modes


def pbh_ranks(model: VesselModel, params: VesselParameters | None = None, failed=(), x0=None) -> dict:
    """PBH test of (A, B T): rank [λI − A, B T] for every eigenvalue λ of A (12 = controllable)."""
    params = model.params if params is None else params
    A, B = _linear_point(model, x0)
    T = thrust_configuration(params)
    if failed:
        T[:, thruster_index(params, failed)] = 0.0
    BT = B @ T
    lam = np.linalg.eigvals(A)
    ranks = []
    for ev in lam:
        Mx = np.hstack([ev * np.eye(12) - A, BT])
        s = np.linalg.svd(Mx, compute_uv=False)
        ranks.append(int(np.sum(s > 1e-9 * s.max())))
    return {"eigenvalues": [[float(e.real), float(e.imag)] for e in lam], "ranks": ranks, "min_rank": int(min(ranks)),
            "controllable": bool(min(ranks) == 12)}


# --------------------------------------------------------------------------------------------
# steady offsets under a cable force


def cable_wrench(eta, force_ned, attachment) -> np.ndarray:
    """Body-frame [f; r × f] of an NED force ``force_ned`` (N) at body point ``attachment`` (m).

    f = R(Θ)ᵀ F (zyx Euler angles, Fossen 2011 eq. 2.18); the result is a right-hand-side τ_ext.
    """
    R = rotation(np.asarray(eta, float)[3:6])  # the model's R(Θ)
    f = R.T @ np.asarray(force_ned, float)
    return point_force_wrench(attachment, f)


def _attachment(params: VesselParameters, attachment):
    if attachment is not None:
        a = np.asarray(attachment, float)
    else:
        a = np.asarray(params.extra.get("umbilical", {}).get("attachment", DEFAULT_ATTACHMENT), float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError("the cable attachment must be 3 finite numbers (m, body frame)", key="attachment")
    return a


#: sane magnitudes for :func:`steady_offsets`: ten tonnes of tether pull is far beyond any ROV
#: umbilical's breaking load; an attachment 100 m from the body origin is not on the vehicle
STEADY_FORCE_LIMIT = 1.0e5
STEADY_ATTACHMENT_LIMIT = 100.0


def steady_offsets(model: VesselModel, cable_force, attachment=None, allocation: str = "exact", failed=(),
                   include_disturbance: bool = False, eta_d=None) -> dict:
    """Steady roll and pitch under a constant cable force, position and heading held.

    Parameters
    ----------
    model : VesselModel
    cable_force : array_like, shape (3,)
        NED force of the umbilical on the vehicle, N.
    attachment : array_like, shape (3,), optional
        Body-frame attachment point, m (default: the model file's ``[umbilical] attachment`` or
        :data:`DEFAULT_ATTACHMENT`).
    allocation : {"exact", "thesis"}
        ``"exact"``: an allocator that reproduces every attainable τ (the QP, the pseudo-inverse);
        every independently actuated angle is held at 0 and the others are free. ``"thesis"``: the
        thesis's T₄ allocation (roll and pitch demands ignored), roll and pitch both free.
    include_disturbance : bool
        Keep the model's constant disturbance w (thesis: [100, −50, 0, 0, 0, 0] N) on as well.
    eta_d : array_like, shape (6,), optional
        Held position and heading (default 0); its roll and pitch are the starting values.

    Returns
    -------
    dict
        ``phi_deg``, ``theta_deg`` (the equilibrium angles; NaN where none exists), ``free`` (the free
        angles), ``u`` (thruster forces, N), ``within_bounds``, ``exists`` and ``residual``.
    """
    params = model.params
    if not include_disturbance and np.any(params.w != 0):
        model = VesselModel(params.replace(w=np.zeros(6)), model.options)
        params = model.params
    r_c = _attachment(params, attachment)
    F = np.asarray(cable_force, float).reshape(3)
    # the equilibrium solve squares these; an overflow inside scipy is not a message for a user
    if not (np.all(np.isfinite(F)) and np.max(np.abs(F)) <= STEADY_FORCE_LIMIT):
        raise InputError(f"must be 3 finite forces of at most {STEADY_FORCE_LIMIT:g} N, got {F.tolist()}",
                         key="cable_force")
    if not (np.all(np.isfinite(r_c)) and np.max(np.abs(r_c)) <= STEADY_ATTACHMENT_LIMIT):
        raise InputError(f"must be a finite body-frame point within {STEADY_ATTACHMENT_LIMIT:g} m, "
                         f"got {np.asarray(r_c).tolist()}", key="attachment")
    eta0 = np.zeros(6) if eta_d is None else np.asarray(eta_d, float).reshape(6)
    T = thrust_configuration(params)
    if failed:
        T[:, thruster_index(params, failed)] = 0.0
    u_min, u_max = force_bounds(params, failed)

    def tau_required(angles, free):
        eta = eta0.copy()
        for k, a in zip(free, angles):
            eta[k] = a
        return model.equilibrium_force(eta) - cable_wrench(eta, F, r_c)

    if allocation == "exact":
        Rb, N, _, _ = _range_basis(T)
        Tp = np.linalg.pinv(T)
        rep_ind = actuation(params, failed).independent
        free = [k for k, dof in ((3, "roll"), (4, "pitch")) if dof not in rep_ind]
        if not free:  # both held: an equilibrium exists iff τ_req(0) is attainable
            tau = tau_required([], [])
            resid = float(np.linalg.norm(N.T @ tau))
            u = Tp @ tau
            return _offset_dict(eta0, free, [], u, u_min, u_max, resid < 1e-6 * max(1.0, np.linalg.norm(tau)), resid)

        def resid_fn(a):
            return N.T @ tau_required(a, free)

        def u_of(a):
            return Tp @ tau_required(a, free)
    elif allocation == "thesis":
        L, T4 = lumped_configuration(params)
        G = L @ np.linalg.pinv(T4)
        free = [3, 4]
        rows = [3, 4]

        def resid_fn(a):
            tau = tau_required(a, free)
            u = np.clip(G @ tau[list(REDUCED_DOFS)], u_min, u_max)
            return (T @ u - tau)[rows]

        def u_of(a):
            return np.clip(G @ tau_required(a, free)[list(REDUCED_DOFS)], u_min, u_max)
    else:
        raise InputError(f"unknown allocation {allocation!r} (use 'exact' or 'thesis')", key="allocation")

    a0 = eta0[free]
    if len(free) == 1 and resid_fn(a0).size == 1:
        f = lambda a: float(resid_fn([a])[0])  # noqa: E731
        sol, ok = _bracket_root(f, float(a0[0]))
        angles = [sol] if ok else [float("nan")]
        resid = abs(f(sol)) if ok else float("nan")
    else:
        res = so.least_squares(resid_fn, a0, bounds=(-np.pi / 2 * np.ones(len(free)), np.pi / 2 * np.ones(len(free))),
                               xtol=1e-14, ftol=1e-14, gtol=1e-14)
        resid = float(np.linalg.norm(res.fun))
        ok = resid < 1e-8
        angles = list(res.x) if ok else [float("nan")] * len(free)
    u = u_of(angles) if ok else np.full(T.shape[1], np.nan)
    return _offset_dict(eta0, free, angles, u, u_min, u_max, ok, resid)


def _bracket_root(f, a0, limit=np.pi / 2 * 0.999):
    """A root of f on (−π/2, π/2) nearest a0 by an outward bracket search, then brentq."""
    f0 = f(a0)
    if f0 == 0.0:
        return a0, True
    grid = np.linspace(0.0, limit, 400)[1:]
    prev = {1: (a0, f0), -1: (a0, f0)}
    for d in grid:
        for sgn in (1, -1):
            a = float(np.clip(a0 + sgn * d, -limit, limit))
            fa = f(a)
            pa, pf = prev[sgn]
            if np.sign(fa) != np.sign(pf):
                lo, hi = sorted((pa, a))
                return float(so.brentq(f, lo, hi, xtol=1e-14, rtol=1e-14)), True
            prev[sgn] = (a, fa)
    return float("nan"), False


def _offset_dict(eta0, free, angles, u, u_min, u_max, ok, resid):
    eta = eta0.copy()
    for k, a in zip(free, angles):
        eta[k] = a
    within = bool(ok and np.all(u >= u_min - 1e-9) and np.all(u <= u_max + 1e-9))
    return {
        "exists": bool(ok),
        "free": [STATE_NAMES[k] for k in free],
        "phi_deg": float(np.degrees(eta[3])),
        "theta_deg": float(np.degrees(eta[4])),
        "u": [float(v) for v in np.asarray(u)],
        "within_bounds": within,
        "residual": float(resid),
    }


def is_attainable(T, u_min, u_max, tau, rtol: float = 1e-9) -> bool:
    """Whether τ = T u for some u_min ≤ u ≤ u_max.

    If the working columns of T are independent, u = T⁺τ is the only candidate (check it);
    otherwise an LP feasibility problem decides.

    Parameters
    ----------
    T : array_like, shape (6, n)
    u_min, u_max : array_like, shape (n,)
        N (a failed thruster has both 0).
    tau : array_like, shape (6,)
    rtol : float
        Tolerance on ‖T u − τ‖ relative to max(‖τ‖, 1) and on the bounds relative to their range.
    """
    T = np.asarray(T, float)
    tau = np.asarray(tau, float)
    lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
    work = hi > lo
    Tw = T[:, work]
    scale = max(float(np.linalg.norm(tau)), 1.0)
    tol_u = rtol * max(float(np.max(hi - lo, initial=1.0)), 1.0)
    if Tw.shape[1] == 0:
        return bool(np.linalg.norm(tau) <= rtol * scale)
    if np.linalg.matrix_rank(Tw) == Tw.shape[1]:
        u = np.linalg.lstsq(Tw, tau, rcond=None)[0]
        return bool(np.linalg.norm(Tw @ u - tau) <= rtol * scale * 1e3
                    and np.all(u >= lo[work] - tol_u) and np.all(u <= hi[work] + tol_u))
    res = so.linprog(np.zeros(Tw.shape[1]), A_eq=Tw, b_eq=tau, bounds=list(zip(lo[work], hi[work])), method="highs")
    return bool(res.status == 0)


def attainable_slice(T, u_min, u_max, a: int, b: int, free=(), n_dir: int = 72) -> np.ndarray:
    """Vertices of the slice {(τ_a, τ_b) : τ = T u, u_min ≤ u ≤ u_max, τ_j = 0 for the other j}.

    Computed by the support function (one LP per direction c: max c·(τ_a, τ_b)), so a degenerate
    slice — a segment, as Minerva's Z–M slice — comes out right too.

    Parameters
    ----------
    a, b : int
        The two DOFs of the slice (0 … 5).
    free : sequence of int
        DOFs left free instead of held at zero.
    n_dir : int
        Number of support directions.

    Returns
    -------
    ndarray, shape (n_dir, 2)
        Support points in angular order of their directions (a closed polygon, possibly with repeats).
    """
    T = np.asarray(T, float)
    zero_rows = [j for j in range(6) if j not in (a, b) and j not in set(free)]
    bounds = list(zip(u_min, u_max))
    pts = []
    for ang in np.linspace(0, 2 * np.pi, n_dir, endpoint=False):
        c = -(np.cos(ang) * T[a] + np.sin(ang) * T[b])
        res = so.linprog(c, A_eq=T[zero_rows] if zero_rows else None, b_eq=np.zeros(len(zero_rows)) if zero_rows else None,
                         bounds=bounds, method="highs")
        if res.status != 0:
            raise RuntimeError(f"slice LP failed: {res.message}")
        tau = T @ res.x
        pts.append([tau[a], tau[b]])
    return np.array(pts)
