"""Thruster geometry, the force↔speed mapping and optional thruster dynamics.

The thrust configuration matrix T (6 × n) maps thruster forces u (N) to generalised forces,
τ = T u (thesis (5.1)); column i is [d_i; r_i × d_i] for a thruster at r_i pushing along d_i
(Fossen 2011 §11.2.1, Sørensen 2005). For Minerva's lateral, port and starboard thrusters these
columns are exactly the thesis's printed T(α) columns (§5.1.2), e.g. the port column
[cos α, sin α, 0, −l_z4 sin α, l_z4 cos α, l_x4 sin α − l_y4 cos α] with α = −10°. The thesis lumps
the two vertical thrusters into one column [0, 0, 2, 0, −l_x2, 0]; rovctl keeps them separate (at
positions from the model file), and :func:`lumped_configuration` rebuilds the lumped form and the
thesis's reduced 4-DOF matrix T₄ (rows surge, sway, heave, yaw).

The mapping between force and shaft speed:

* thesis (5.3)/(5.4) as written: u = K_t ρ D⁴ |n| n = h |n| n;
* the reading its numbers need (minerva-notes.md): n[rpm] = h · sign(u) · √|u|, i.e.
  u = sign(n) (n / h)², with separate h for u ≥ 0 (``h_forward``) and u < 0 (``h_reverse``).

At the 1450 rpm limit that gives 482.7 N / 218.9 N for port and starboard (h = 66 / 98),
394.5 N lateral (h = 73) and 198.2 N per vertical (h = 103). Read literally, (5.4) with
h = 66 and n = 1450 rpm would give 1.4·10⁸ N (or, with n in rev/s, 3.9·10⁴ N): neither is a
thruster of a 405 kg ROV, while the √ reading gives the bollard-pull forces the thesis cites.

Other vessels' thrusters (``[propulsion] thrust_map`` of the vessel file, :data:`~rovctl.vessel.params.THRUST_MAPS`):

* ``chart`` — a measured chart, command (PWM µs) ↔ thrust (N) at the supply voltage of the file
  (the T200 of the BlueROV2 Heavy, Blue Robotics 2019), piecewise linear with its dead band and its
  asymmetry, as CasADi ``ca.interpolant(..., "linear", ...)`` Functions (so allocation, the NMPC and
  generated C use the same map): thrust = chart(PWM); the command for a force is the inverse on each
  side of the dead band (a force just above 0 needs the upper dead-band edge, 0 is the neutral);
* ``linear`` — a normalised command V ∈ [−1, 1], u = force_max·V (von Benzon et al. 2022's ±30 N set-up).

Everywhere below, "rpm" is the thruster's *command signal*: shaft speed in rpm for ``sqrt``, PWM in µs
for ``chart``, V for ``linear`` (:func:`force_to_command`, :func:`command_to_force`; the log keeps its
``rpm_<thruster>`` columns). A failed thruster gets the neutral command (0 rpm, 1500 µs, 0).

Which DOFs a vessel actuates with some thrusters failed is a property of T alone
(:func:`dofs_actuated`, :func:`independent_dofs`, :func:`sway_lost`): the same rule reallocates and
switches guidance for any vessel.

:class:`ThrusterDynamics` adds the optional first-order lag (``time_constant``) and rate limit
(``rate_limit``) of each thruster; both are off by default (0 s, ∞ N/s).

The thruster chain — command → rpm (possibly through another thruster's coefficients) → force with
the thruster's own coefficients → failed thrusters give 0 → lag and rate limit → τ = T u — is one
named Function, :func:`thruster_step_function`, built from the expressions :func:`rpm_expression`,
:func:`force_expression` and :func:`lag_expression`; :class:`ThrusterDynamics` and
:class:`rovctl.vessel.plant.ThrusterChain` call it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import InputError
from .model import point_force_wrench
from .params import Thruster, VesselParameters

__all__ = [
    "thrust_configuration",
    "dof_capacity",
    "lateral_thrusters",
    "force_bounds",
    "force_to_rpm",
    "rpm_to_force",
    "force_to_command",
    "command_to_force",
    "command_limits",
    "neutral_command",
    "chart_functions",
    "command_expression",
    "command_force_expression",
    "dofs_actuated",
    "independent_dofs",
    "sway_lost",
    "first_sway_loss",
    "SWAY_FREE_DOFS",
    "thruster_column",
    "thruster_index",
    "mapping_coefficients",
    "validate_mapping",
    "vertical_thrusters",
    "lumped_configuration",
    "REDUCED_DOFS",
    "THRUSTER_STATE",
    "ThrusterDynamics",
    "rpm_expression",
    "force_expression",
    "lag_expression",
    "lag_step_function",
    "thruster_step_function",
]

#: state of :func:`thruster_step_function`: the n thrusters' lagged forces u_lag, N (model order)
THRUSTER_STATE = ("u_lag",)

#: rows of τ kept by the thesis's reduced allocation T₄ (§5.1.2): surge, sway, heave, yaw
REDUCED_DOFS = (0, 1, 2, 5)


def thruster_column(t: Thruster) -> np.ndarray:
    """[d; r × d]: the generalised force of 1 N from thruster ``t``."""
    return point_force_wrench(t.position, t.direction)


def thrust_configuration(params: VesselParameters, failed=()) -> np.ndarray:
    """T (6 × n_thrusters), columns in the model file's thruster order.

    ``failed`` names thrusters whose column is kept (the layout stays) — use the bounds to drop
    them; the matrix itself is geometry only.
    """
    for name in failed:
        params.thruster(name)  # validates the name
    return np.column_stack([thruster_column(t) for t in params.thrusters])


def dof_capacity(T, u_min, u_max) -> np.ndarray:
    """The thrusters' capacity per DOF, Σ_j |T_ij| max(|u_min,j|, |u_max,j|) (6,), N and N·m: what each DOF would
    get with every thruster at its larger bound in the DOF's favour — the box alone, an upper bound on the
    attainable (:func:`rovctl.control.baseline.dof_reach` is the sign-aware bound)."""
    return np.abs(np.asarray(T, float)) @ np.maximum(np.abs(np.asarray(u_min, float)), np.abs(np.asarray(u_max, float)))


def force_bounds(params: VesselParameters, failed=()) -> tuple[np.ndarray, np.ndarray]:
    """Per-thruster force bounds (u_min, u_max), N; failed thrusters get 0.

    ``sqrt``: from the rpm limit, (n_max/h)²; ``chart``: the chart's extreme thrusts (e.g. −39.9 /
    +51.4 N for the T200 at 16 V); ``linear``: ±force_max.
    """
    m, k = params.thrust_map, len(params.thrusters)
    if m == "chart":
        u_min, u_max = np.full(k, params.thrust_chart.thrust[0]), np.full(k, params.thrust_chart.thrust[-1])
    elif m == "linear":
        u_min, u_max = np.full(k, -params.force_max), np.full(k, params.force_max)
    else:
        n = params.rpm_max
        u_max = np.array([(n / t.h_forward) ** 2 for t in params.thrusters])
        u_min = np.array([-((n / t.h_reverse) ** 2) for t in params.thrusters])
    for name in failed:
        i = params.thruster_names.index(params.thruster(name).name)
        u_max[i] = u_min[i] = 0.0
    return u_min, u_max


def mapping_coefficients(params: VesselParameters, mapping=None) -> tuple[np.ndarray, np.ndarray]:
    """(h_forward, h_reverse), rpm/√N, shape (n,) each; ``mapping`` may substitute another thruster's.

    ``mapping = {"lateral": "port"}`` gives the lateral thruster the port coefficients (the bug).
    Thrust map ``sqrt`` only (NaN for the others, whose thrusters have no h).
    """
    if params.thrust_map != "sqrt":
        nan = np.full(len(params.thrusters), np.nan)
        return nan, nan.copy()
    thr = list(params.thrusters)
    if mapping:
        by_name = {t.name: t for t in thr}
        thr = [by_name[mapping.get(t.name, t.name)] for t in thr]
    hf = np.array([t.h_forward for t in thr])
    hr = np.array([t.h_reverse for t in thr])
    return hf, hr


def command_limits(params: VesselParameters) -> tuple[float, float]:
    """Range of the command signal: ±rpm_max (sqrt), the chart's PWM span, µs (chart), ±1 (linear)."""
    if params.thrust_map == "chart":
        return float(params.thrust_chart.command[0]), float(params.thrust_chart.command[-1])
    if params.thrust_map == "linear":
        return -1.0, 1.0
    return -float(params.rpm_max), float(params.rpm_max)


def neutral_command(params: VesselParameters) -> float:
    """The command of zero thrust (a failed thruster's): 0 rpm, the chart's neutral (1500 µs), 0 V."""
    return float(params.thrust_chart.neutral) if params.thrust_map == "chart" else 0.0


def _chart_branches(chart):
    """(thrust, command) knots of the reverse and forward branches of a chart, each through its
    dead-band edge: the inverse map is a function on each side of zero."""
    zero = np.flatnonzero(chart.thrust == 0.0)
    lo, hi = int(zero.min()), int(zero.max())
    rev = (chart.thrust[:lo + 1], chart.command[:lo + 1])
    fwd = (chart.thrust[hi:], chart.command[hi:])
    return rev, fwd


#: forces within this fraction of a chart's largest |thrust| of zero command the neutral (a round-off
#: residue of the allocation, 1e-15 N, would otherwise jump to a dead-band edge)
CHART_ZERO = 1e-9


def _chart_command_np(chart, u):
    (fr, cr), (ff, cf) = _chart_branches(chart)
    u = np.clip(u, chart.thrust[0], chart.thrust[-1])
    eps = CHART_ZERO * float(np.max(np.abs(chart.thrust)))
    return np.where(u > eps, np.interp(u, ff, cf), np.where(u < -eps, np.interp(u, fr, cr), chart.neutral))


def force_to_command(params: VesselParameters, u, mapping: dict | None = None, clip: bool = True) -> np.ndarray:
    """The command signal for thruster forces ``u`` (N), by the vessel's thrust map.

    ``sqrt``: shaft speed n = h·sign(u)·√|u| (rpm; :func:`force_to_rpm`); ``chart``: the PWM (µs)
    whose chart thrust is u — the inverse on each side of the dead band, the neutral for 0, the
    chart's ends beyond its range; ``linear``: V = u/force_max, clipped to ±1 when ``clip``.
    ``mapping`` (another thruster's coefficients) applies to ``sqrt`` only: every thruster of a
    chart or linear vessel shares one map.
    """
    u = np.asarray(u, float)
    if params.thrust_map == "chart":
        return _chart_command_np(params.thrust_chart, u)
    if params.thrust_map == "linear":
        v = u / params.force_max
        return np.clip(v, -1.0, 1.0) if clip else v
    return _sqrt_rpm(params, u, mapping, clip)


def command_to_force(params: VesselParameters, command, mapping: dict | None = None) -> np.ndarray:
    """Thruster force (N) for command signals (rpm, PWM µs or V): the inverse of :func:`force_to_command`.

    ``chart``: the chart itself, linear between its points and held at its ends; ``linear``:
    force_max·V.
    """
    c = np.asarray(command, float)
    if params.thrust_map == "chart":
        ch = params.thrust_chart
        return np.interp(c, ch.command, ch.thrust)
    if params.thrust_map == "linear":
        return params.force_max * c
    return _sqrt_force(params, c, mapping)


def force_to_rpm(params: VesselParameters, u, mapping: dict | None = None, clip: bool = True) -> np.ndarray:
    """The command signal for thruster forces ``u`` (N); for ``sqrt`` thrusters (Minerva) the shaft
    speed in rpm, n = h·sign(u)·√|u|. Other maps: :func:`force_to_command`.

    Parameters
    ----------
    u : array_like, shape (..., n_thrusters)
    mapping : dict, optional
        ``{thruster: other}`` uses ``other``'s coefficients for ``thruster`` — the thesis's sea-trial
        bug is ``{"lateral": "port"}``.
    clip : bool
        Saturate at ±rpm_max.
    """
    return force_to_command(params, u, mapping, clip)


def _sqrt_rpm(params, u, mapping, clip):
    hf, hr = mapping_coefficients(params, mapping)
    h = np.where(u >= 0, hf, hr)
    n = h * np.sign(u) * np.sqrt(np.abs(u))
    return np.clip(n, -params.rpm_max, params.rpm_max) if clip else n


def rpm_to_force(params: VesselParameters, rpm, mapping: dict | None = None) -> np.ndarray:
    """Thruster force (N) for command signals; for ``sqrt`` thrusters shaft speeds in rpm,
    u = sign(n)(n/h)², the inverse of force_to_rpm. Other maps: :func:`command_to_force`."""
    return command_to_force(params, rpm, mapping)


def _sqrt_force(params, n, mapping):
    hf, hr = mapping_coefficients(params, mapping)
    h = np.where(n >= 0, hf, hr)
    return np.sign(n) * (n / h) ** 2


def thruster_index(params: VesselParameters, names) -> list[int]:
    """Column indices of the thrusters called ``names`` (InputError naming an unknown one).

    ``names`` may be a string (one name, or several separated by commas) or an iterable of names.
    """
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    out = []
    for name in names:
        idx = params.thruster_names.index(params.thruster(name).name)
        if idx not in out:
            out.append(idx)
    return out


def validate_mapping(params: VesselParameters, mapping) -> dict:
    """Check a ``{thruster: other}`` mapping override; returns it as a plain dict (``{}`` for None)."""
    if not mapping:
        return {}
    if not isinstance(mapping, dict):
        raise InputError("mapping must be a table {thruster = other_thruster}", params.source, "mapping")
    for k, v in mapping.items():
        params.thruster(k)
        params.thruster(v)
    return dict(mapping)


# --------------------------------------------------------------------------------------------
# which DOFs the thrusters left can produce: a property of T alone

#: the DOFs a vessel needs when it may lose sway: surge, heave and yaw (τ rows 0, 2, 5), with which
#: integral LOS and the underactuated MRAC still follow a line (Fossen 2011 §10.3.2)
SWAY_FREE_DOFS = (0, 2, 5)

_DOF = ("surge", "sway", "heave", "roll", "pitch", "yaw")


def _rows(dofs) -> list[int]:
    return [(_DOF.index(d) if isinstance(d, str) else int(d)) for d in dofs]


def dofs_actuated(T, failed=None, dofs=(0, 1, 2, 5)) -> tuple[bool, list[str]]:
    """Whether the working thrusters can produce the DOFs ``dofs`` independently of one another.

    Parameters
    ----------
    T : array_like, shape (6, n)
        Thrust configuration, τ = T u.
    failed : array_like of bool, shape (n,), optional
        Failed thrusters (default none).
    dofs : sequence of int or str
        Rows of τ (0 … 5, or ``"surge"`` … ``"yaw"``); the others are left free.

    Returns
    -------
    ok : bool
        The rows ``dofs`` of T over the working thrusters have full row rank (any demand in those
        DOFs is attainable, ignoring the bounds and what it does to the others).
    lost : list of str
        Empty when ``ok``; else the DOFs no working thruster acts on at all or, when each has some
        authority but not independently of the others, every DOF of ``dofs``.
    """
    T = np.asarray(T, float)
    rows = _rows(dofs)
    mask = np.zeros(T.shape[1], bool) if failed is None else np.asarray(failed, bool).reshape(T.shape[1])
    sub = T[rows][:, ~mask]
    scale = max(1.0, float(np.abs(T).max()))
    if sub.shape[1] >= len(rows) and np.linalg.matrix_rank(sub, tol=1e-9 * scale) == len(rows):
        return True, []
    none = [_DOF[r] for r, row in zip(rows, sub) if not np.any(np.abs(row) > 1e-9 * scale)]
    return False, none or [_DOF[r] for r in rows]


def independent_dofs(T, failed=None) -> tuple[str, ...]:
    """The DOFs j whose unit demand e_j lies in range(T) over the working thrusters (all six for a
    rank-6 layout such as the BlueROV2 Heavy; sway, roll and yaw for Minerva)."""
    T = np.asarray(T, float)
    mask = np.zeros(T.shape[1], bool) if failed is None else np.asarray(failed, bool).reshape(T.shape[1])
    sub = T[:, ~mask]
    if sub.shape[1] == 0:
        return ()
    scale = max(1.0, float(np.abs(T).max()))
    out = []
    for j in range(6):
        e = np.eye(6)[j]
        x = np.linalg.lstsq(sub, e, rcond=None)[0]
        if np.linalg.norm(sub @ x - e) < 1e-7 * scale:
            out.append(_DOF[j])
    return tuple(out)


def sway_lost(T, failed=None) -> bool:
    """The failures ``failed`` take sway but leave the rest of a path follower's DOFs: the switch to
    integral LOS and the underactuated MRAC.

    True when the full layout produces surge, sway, heave and yaw independently, the working
    thrusters no longer do, and they still produce surge, heave and yaw (:data:`SWAY_FREE_DOFS`) —
    Minerva without its lateral thruster (port and starboard give sway only together with yaw), or
    any vessel that loses sway by a failure. A failure that also takes surge, heave or yaw is a loss
    of actuation instead (:func:`dofs_actuated` says which); a vessel built without sway (an AUV
    layout) has nothing to lose.
    """
    full = (0, 1, 2, 5)
    return (dofs_actuated(T, None, full)[0] and not dofs_actuated(T, failed, full)[0]
            and dofs_actuated(T, failed, SWAY_FREE_DOFS)[0])


def first_sway_loss(params: VesselParameters, names) -> int | None:
    """Index in the failure sequence ``names`` (thruster names, in the order they fail) of the
    failure after which :func:`sway_lost` first holds; None if it never does."""
    T = thrust_configuration(params)
    mask = np.zeros(T.shape[1], bool)
    for k, i in enumerate(thruster_index(params, n) for n in names):
        mask[i] = True
        if sway_lost(T, mask):
            return k
    return None


def lateral_thrusters(params: VesselParameters) -> list[int]:
    """Indices of the thrusters pushing along the body y axis (|d_y| > 0.99): Minerva's lateral one; none on
    a vessel whose horizontal thrusters are vectored (the BlueROV2's at 45°)."""
    return [i for i, t in enumerate(params.thrusters) if abs(t.direction[1]) > 0.99]


def vertical_thrusters(params: VesselParameters) -> list[int]:
    """Indices of the thrusters pushing along the body z axis (|d_z| > 0.99), which the thesis lumps."""
    return [i for i, t in enumerate(params.thrusters) if abs(t.direction[2]) > 0.99]


def lumped_configuration(params: VesselParameters):
    """The thesis's lumped allocation matrices (§5.1.2).

    The vertical thrusters are driven with one common force v (each gives v, with the sign of its
    own direction), so u = L v with L (n × m) a selection matrix and the lumped configuration
    T_L = T L has the vertical column [0, 0, 2, 0, −2·x_v, 0] for two verticals at one x_v (the
    thesis prints −l_x2 in the pitch row, i.e. it takes l_x2 for the pair).

    Returns
    -------
    L : ndarray, shape (n, m)
        u = L v; m = n − (number of verticals) + 1 (or n if there are none).
    T4 : ndarray, shape (4, m)
        Rows surge, sway, heave, yaw of T L, the thesis's T₄(α).
    """
    T = thrust_configuration(params)
    n = T.shape[1]
    vert = vertical_thrusters(params)
    cols = []
    lumped_done = False
    for i in range(n):
        if i in vert:
            if lumped_done:
                continue
            c = np.zeros(n)
            for j in vert:
                c[j] = np.sign(params.thrusters[j].direction[2]) * np.sign(params.thrusters[i].direction[2])
            cols.append(c)
            lumped_done = True
        else:
            c = np.zeros(n)
            c[i] = 1.0
            cols.append(c)
    L = np.column_stack(cols)
    T4 = (T @ L)[list(REDUCED_DOFS), :]
    return L, T4


# --------------------------------------------------------------------------------------------
# the chain's laws as CasADi expressions (one implementation, for both engines)


def rpm_expression(u, h_forward, h_reverse, rpm_max: float | None = None):
    """n = h·sign(u)·√|u| (rpm) with h = h_forward for u ≥ 0, h_reverse otherwise; clipped to ±rpm_max.

    ``u`` is a CasADi column (n,), N; ``h_forward``/``h_reverse`` (n,) constants, rpm/√N.
    """
    h = ca.if_else(u >= 0, ca.DM(h_forward), ca.DM(h_reverse))
    rpm = h * ca.sign(u) * ca.sqrt(ca.fabs(u))
    return rpm if rpm_max is None else ca.fmin(ca.fmax(rpm, -rpm_max), rpm_max)


def force_expression(rpm, h_forward, h_reverse):
    """u = sign(n)(n/h)² (N), the inverse of :func:`rpm_expression` (h by the sign of n)."""
    h = ca.if_else(rpm >= 0, ca.DM(h_forward), ca.DM(h_reverse))
    return ca.sign(rpm) * (rpm / h) ** 2


def chart_functions(chart, name: str = "t200") -> dict:
    """A thrust chart as CasADi linear interpolants (scalar in, scalar out; SX, MX and C code alike).

    Returns
    -------
    dict
        ``thrust``: PWM µs → N over the chart (inputs clipped to its span); ``command_forward``,
        ``command_reverse``: N → PWM µs on each side of the dead band (from its edge outwards).
    """
    (fr, cr), (ff, cf) = _chart_branches(chart)
    return {
        "thrust": ca.interpolant(f"{name}_thrust", "linear", [chart.command.tolist()], chart.thrust.tolist()),
        "command_forward": ca.interpolant(f"{name}_command_forward", "linear", [ff.tolist()], cf.tolist()),
        "command_reverse": ca.interpolant(f"{name}_command_reverse", "linear", [fr.tolist()], cr.tolist()),
    }


def command_expression(params: VesselParameters, u, mapping=None):
    """The command signal for forces ``u`` (CasADi column (n,), N), clipped to its range.

    ``sqrt``: rpm (:func:`rpm_expression`, ``mapping`` may lend another thruster's coefficients);
    ``chart``: PWM µs, the chart's inverse on each side of its dead band and the neutral at 0;
    ``linear``: V = u/force_max in [−1, 1].
    """
    n = u.shape[0]
    if params.thrust_map == "chart":
        ch = params.thrust_chart
        f = chart_functions(ch)
        uc = ca.fmin(ca.fmax(u, float(ch.thrust[0])), float(ch.thrust[-1]))
        eps = CHART_ZERO * float(np.max(np.abs(ch.thrust)))
        parts = [ca.if_else(uc[i] > eps, f["command_forward"](uc[i]),
                            ca.if_else(uc[i] < -eps, f["command_reverse"](uc[i]), float(ch.neutral)))
                 for i in range(n)]
        return ca.vertcat(*parts)
    if params.thrust_map == "linear":
        return ca.fmin(ca.fmax(u / params.force_max, -1.0), 1.0)
    hf, hr = mapping_coefficients(params, mapping or None)
    return rpm_expression(u, hf, hr, params.rpm_max)


def command_force_expression(params: VesselParameters, command):
    """The force (N) of command signals ``command`` (CasADi column (n,)), each thruster's own map:
    the inverse of :func:`command_expression` (``chart``: the chart itself, held at its ends)."""
    if params.thrust_map == "chart":
        ch = params.thrust_chart
        f = chart_functions(ch)["thrust"]
        c = ca.fmin(ca.fmax(command, float(ch.command[0])), float(ch.command[-1]))
        return ca.vertcat(*[f(c[i]) for i in range(command.shape[0])])
    if params.thrust_map == "linear":
        return params.force_max * command
    hf, hr = mapping_coefficients(params, None)
    return force_expression(command, hf, hr)


def lag_expression(u, u_target, dt: float, time_constant, rate_limit, u_min, u_max):
    """One exact zero-order-hold step of τ_c u̇ = u_target − u, then |Δu| ≤ r·dt, then the bounds.

    u ← clip(u + clip((1 − e^(−dt/τ_c))(u_target − u), ±r·dt), u_min, u_max); τ_c = 0 gives the
    target at once (only rate-limited). Constants are (n,) arrays; ``dt`` in s.
    """
    tc = np.asarray(time_constant, float)
    with np.errstate(divide="ignore", over="ignore"):
        alpha = np.where(tc > 0, -np.expm1(-dt / np.where(tc > 0, tc, 1.0)), 1.0)
    lim = np.asarray(rate_limit, float) * dt
    du = ca.DM(alpha) * (u_target - u)
    du = ca.fmin(ca.fmax(du, ca.DM(-lim)), ca.DM(lim))
    return ca.fmin(ca.fmax(u + du, ca.DM(np.asarray(u_min, float))), ca.DM(np.asarray(u_max, float)))


def lag_step_function(dt: float, time_constant, rate_limit, u_min, u_max, name: str = "thruster_lag") -> ca.Function:
    """``u_next = thruster_lag(u, u_target)``: :func:`lag_expression` as a Function (all (n,), N)."""
    n = len(np.atleast_1d(time_constant))
    u, target = ca.SX.sym("u", n), ca.SX.sym("u_target", n)
    return ca.Function(name, [u, target], [lag_expression(u, target, dt, time_constant, rate_limit, u_min, u_max)],
                       ["u", "u_target"], ["u_next"])


def thruster_step_function(params: VesselParameters, dt: float, mapping=None, time_constant=None, rate_limit=None,
                           name: str = "thrusters") -> ca.Function:
    """The thruster chain over one step ``dt``: ``(u_lag, u_cmd, failed) -> (u_lag_next, tau, u, rpm)``.

    Parameters
    ----------
    params : VesselParameters
        Geometry T, the rpm limit and each thruster's own coefficients.
    dt : float
        The step, s (the lag's discretisation; baked in).
    mapping : dict, optional
        ``{thruster: other}``: the command's rpm uses ``other``'s coefficients (the sea-trial bug).
    time_constant, rate_limit : array_like, shape (n,), optional
        s and N/s; default: the model file's. With every τ_c = 0 and r = ∞ there is no lag.

    Returns
    -------
    ca.Function
        Inputs: ``u_lag`` (n,) N — the state (:data:`THRUSTER_STATE`), the thrusters' lagged forces
        (a failed thruster's keeps evolving towards its target, which is 0); ``u_cmd`` (n,) N — the
        commanded forces (held between commands); ``failed`` (n,) 0/1.
        Outputs: ``u_lag_next`` (n,) N; ``tau`` (6,) N, N·m — τ = T u (thesis (5.1)), what the
        plant receives over the step; ``u`` (n,) N — the forces produced (0 where failed); ``rpm``
        (n,) — the commanded shaft speeds (0 where failed), for the log.

    Notes
    -----
    rpm = clip(h_cmd·sign(u_cmd)·√|u_cmd|, ±rpm_max) with the configured coefficients, 0 for a
    failed thruster; target = sign(rpm)(rpm/h)² with the thruster's own (thesis (5.3)/(5.4) as
    read in minerva-notes.md); then :func:`lag_expression` (or the target itself without a lag).
    For a ``chart`` or ``linear`` vessel ``rpm`` is its command signal (PWM µs, V;
    :func:`command_expression`, neutral when failed) and the target its chart force
    (:func:`command_force_expression`).
    """
    n = len(params.thrusters)
    tc = np.array([t.time_constant for t in params.thrusters] if time_constant is None else time_constant,
                  float).reshape(n)
    rl = np.array([t.rate_limit for t in params.thrusters] if rate_limit is None else rate_limit, float).reshape(n)
    lagged = bool(np.any(tc > 0) or np.any(np.isfinite(rl)))
    u_min, u_max = force_bounds(params)
    T = ca.DM(thrust_configuration(params))
    u_lag, u_cmd, failed = ca.SX.sym("u_lag", n), ca.SX.sym("u_cmd", n), ca.SX.sym("failed", n)
    off = failed > 0.5
    rpm = ca.if_else(off, neutral_command(params), command_expression(params, u_cmd, mapping))
    target = command_force_expression(params, rpm)
    u_next = lag_expression(u_lag, target, dt, tc, rl, u_min, u_max) if lagged else target
    u = ca.if_else(off, 0.0, u_next)
    return ca.Function(name, [u_lag, u_cmd, failed], [u_next, ca.mtimes(T, u), u, rpm],
                       ["u_lag", "u_cmd", "failed"], ["u_lag_next", "tau", "u", "rpm"])


class ThrusterDynamics:
    """Optional per-thruster first-order lag and rate limit, off by default.

    τ_c u̇ = u_cmd − u with the exact zero-order-hold step u ← u + (1 − e^(−dt/τ_c)) (u_cmd − u),
    then |Δu| ≤ r·dt and the force bounds. A thruster with τ_c = 0 and r = ∞ passes the command
    through (clipped to its bounds).

    Parameters
    ----------
    params : VesselParameters
    time_constant : array_like, shape (n,), optional
        s; default: each thruster's ``time_constant`` from the model file.
    rate_limit : array_like, shape (n,), optional
        N/s; default: each thruster's ``rate_limit`` from the model file.
    u0 : array_like, shape (n,), optional
        Initial forces, N (default 0).
    """

    def __init__(self, params: VesselParameters, time_constant=None, rate_limit=None, u0=None):
        self.params = params
        n = len(params.thrusters)
        self.time_constant = np.array(
            [t.time_constant for t in params.thrusters] if time_constant is None else time_constant, float
        ).reshape(n)
        self.rate_limit = np.array(
            [t.rate_limit for t in params.thrusters] if rate_limit is None else rate_limit, float
        ).reshape(n)
        if np.any(self.time_constant < 0) or np.any(self.rate_limit < 0):
            raise InputError("thruster time constants and rate limits must not be negative", params.source)
        self.u_min, self.u_max = force_bounds(params)
        self.u = np.zeros(n) if u0 is None else np.array(u0, float).reshape(n)
        self._functions: dict = {}

    @property
    def active(self) -> bool:
        """True if any thruster has a lag or a finite rate limit."""
        return bool(np.any(self.time_constant > 0) or np.any(np.isfinite(self.rate_limit)))

    def step(self, dt: float, u_cmd) -> np.ndarray:
        """Advance by ``dt`` (s) with the command ``u_cmd`` (N, shape (n,)) held; returns u (N)."""
        f = self._functions.get(dt)
        if f is None:  # :func:`lag_step_function`, built once per step size
            f = self._functions[dt] = lag_step_function(dt, self.time_constant, self.rate_limit, self.u_min,
                                                        self.u_max)
        self.u = np.array(f(self.u, np.asarray(u_cmd, float)), dtype=float).ravel()
        return self.u.copy()

    def reset(self, u0=None) -> None:
        """Set the thruster forces to ``u0`` (N, default zero)."""
        self.u = np.zeros_like(self.u) if u0 is None else np.array(u0, float).reshape(self.u.shape)
