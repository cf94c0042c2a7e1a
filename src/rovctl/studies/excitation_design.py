"""Excitation designed for identification: D-optimal multi-sine references (issue #12 item 3).

The manoeuvre is today's :class:`~rovctl.studies.excitation.ExcitationReference`: the controller
tracks

    η_d,i(t) = η₀,i + r(t) Σ_k A_ik sin(ω_k t + φ_ik),    i = 1 … 6,  k = 1 … n_f,

over a fixed set of incommensurate ω_k (the base scenario's), r(t) the raised-cosine fade-in. The
design variable is this *reference* (the amplitudes A and phases φ), not an open-loop τ: the thesis
model is open-loop unstable (K_cd < 0) and a scenario flies a closed loop, so an open-loop τ would
leave any position envelope, and the reference is what a scenario file can carry. With tracking
good (the identification scenario's RMS position error is ≈ 6 cm against metre-sized excursions)
the log's states are the reference x_d(t) = (η_d, ν_d = J(Θ_d)⁻¹η̇_d) and its input the reference's
inverse dynamics τ_d(t) = ID(η_d, ν_d, ν̇_d; θ) = Φ(η_d, ν_d, ν̇_d) θ (thesis (3.4)).

Fisher information (what is reported). The output-error estimate
(:mod:`rovctl.studies.output_error`) fits the model's RK4 to the logged states with τ held; its
Gauss–Newton information on the scaled θ, node states eliminated, is

    F = Σ_k (∂x̂_k/∂ϑ)ᵀ Σ⁻¹ (∂x̂_k/∂ϑ)    (Schur complement of the KKT matrix on ϑ),

Σ = diag(σ²) the measurement noise of the twelve logged states (:data:`NOISE_SIGMA`: 1 cm, 0.1°,
5 mm/s, 0.1°/s, the issue's noise). :func:`output_error_information` evaluates it with
``output_error``'s own machinery (``_Problem``, ``_reduced_information``) on (x_d, τ_d) sampled at
the log's rate over the fit part of the log (the first 1 − holdout), in chunks of at most
:data:`CHUNK_S` seconds (each with its own free initial state: a slight under-estimate of F,
memory bounded whatever the duration). The parameters excited and their expected relative
standard errors √[F_f⁻¹]_jj come from ``output_error._select``, the rule ``rovctl identify
--method output-error`` applies (fix the worst while it exceeds 5 %).

D-optimal design (what is optimised). F above is a numpy propagation without derivatives in A, φ.
The optimiser uses a surrogate with the same structure and analytic derivatives: in a short
shooting segment the velocity sensitivity to θ grows as ∂ν/∂ϑ ≈ −s M⁻¹ Φ S (s the time since the
node), and the velocity terms dominate the information (s²/σ_ν² ≫ s⁴/(4σ_η²) for s ≤ 0.5 s), so

    F̃(A, φ) = Σ_n S Φ_nᵀ M⁻ᵀ Σ_ν⁻¹ M⁻¹ Φ_n S,     Φ_n = Φ(η_d, ν_d, ν̇_d)(t_n),

on a coarse grid t_n (at most :data:`MAX_GRID` points, so its graph does not grow with the duration;
S = diag(s_j) the parameter scales of ``identify.parameter_scales``). IPOPT (``ca.nlpsol``,
limited-memory Hessian) solves

    max_{A, φ}  log det(F̃ / c)
    s.t.  |τ_d,i(t_n)| ≤ margin · τ̄_i            (thrusters: τ̄_i = Σ_j |T_ij| max|u_j|, the per-DOF capacity)
          Σ_k A_ik ≤ E_i,  A_ik ≥ 0              (position envelope: |η_d,i − η₀,i| ≤ E_i)

(c = the trace of F̃ / n_θ at the initial guess, for a well-scaled determinant), started from the
base scenario's shape scaled into the thruster bounds. Two families: ``"schema"`` — one amplitude
per DOF split evenly over the frequencies, phases from the seed, what the ``[excitation]`` table
can carry today (the seed, a discrete choice, is the best of a few candidates); ``"full"`` — every
A_ik and φ_ik, which needs per-frequency amplitudes and phases in the schema. Then the true F is
evaluated for both designs and for the base scenario as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import InputError
from ..vessel.params import STATE_NAMES
from .excitation import ExcitationConfig, ExcitationReference, multisine_function

__all__ = ["NOISE_SIGMA", "CHUNK_S", "MAX_GRID", "Design", "reference_function", "reference_trajectory",
           "surrogate_information", "output_error_information", "expected_errors", "thruster_capacity",
           "design_excitation", "scale_into_bounds", "design_report"]

#: measurement noise assumed for the expected errors, per state (x, y, z m; φ, θ, ψ rad; u, v, w m/s;
#: p, q, r rad/s): the issue's 1 cm / 0.1° / 5 mm/s / 0.1°/s
NOISE_SIGMA = np.array([0.01] * 3 + [math.radians(0.1)] * 3 + [0.005] * 3 + [math.radians(0.1)] * 3)
#: largest piece of a trajectory whose output-error information is computed at once, s
CHUNK_S = 300.0
#: most points of the optimiser's coarse grid
MAX_GRID = 600
#: finest spacing of the optimiser's grid, s
GRID_DT = 0.5
#: shooting segment (samples) and excitation threshold of ``rovctl identify --method output-error``
SEGMENT = 10
THRESHOLD = 0.05
#: points per period of the highest frequency: the optimiser's τ constraints (a peak between two
#: points is missed by at most 1 − cos(π/20) = 1.2 %) and the check of the result (0.05 %)
CON_PER_PERIOD, CHECK_PER_PERIOD = 20, 100
#: most points of those grids (memory bounded whatever the duration)
MAX_CON, MAX_CHECK = 4000, 40000
_BLOCK = 1000
#: sharpness of the log-sum-exp form of the τ bounds (1/ρ · log n ≈ 0.13 of the squared ratio at n = 600)
_RHO = 50.0


def reference_function(model, n_freq: int) -> ca.Function:
    """The multi-sine reference of :class:`ExcitationReference` and its inverse dynamics, symbolically.

    ``excitation_reference(t, A[6 x nf], phi[6 x nf], omega[nf], eta0[6], ramp) -> (x[12], nu_dot[6],
    tau[6], Phi[6 x nθ])``: x = (η_d, ν_d) with ν_d = J(Θ_d)⁻¹ η̇_d, ν̇_d its time derivative (by
    ``ca.jacobian`` in t), τ = ID(η_d, ν_d, ν̇_d; θ_nom) and Φ the regressor there (thesis (3.4)).
    tests/test_excite.py checks it against :meth:`ExcitationReference.step`.
    """
    ins = _multisine_symbols(n_freq)
    t = ins[0]
    eta, eta_dot, _ = multisine_function(n_freq)(*ins)  # the manoeuvre's own law
    nu = ca.mtimes(model.J_inverse(eta[3:6]), eta_dot)  # ν_d = J(Θ_d)⁻¹ η̇_d
    nu_dot = ca.jacobian(nu, t)
    tau = model.inverse_dynamics(eta, nu, nu_dot)
    Phi = model.regressor(eta, nu, nu_dot)
    return ca.Function("excitation_reference", ins, [ca.vertcat(eta, nu), nu_dot, tau, Phi],
                       ["t", "A", "phi", "omega", "eta0", "ramp"], ["x", "nu_dot", "tau", "Phi"])


def reference_trajectory(model, A, phi, omega, eta0, ramp, t, fn=None):
    """x_d (n, 12) and τ_d (n, 6) at the times ``t`` (n,), in blocks (memory ∝ n only)."""
    A = np.asarray(A, float)
    fn = fn or reference_function(model, A.shape[1])
    t = np.asarray(t, float)
    X = np.empty((t.size, 12))
    Tau = np.empty((t.size, 6))
    block = 2000
    mapped = fn.map(block)
    for c0 in range(0, t.size, block):
        c1 = min(c0 + block, t.size)
        tt = np.full(block, t[c1 - 1])
        tt[: c1 - c0] = t[c0:c1]
        x, _, tau, _ = mapped(tt[None, :], np.tile(A, block), np.tile(phi, block), np.tile(np.reshape(omega, (-1, 1)), block),
                              np.tile(np.reshape(eta0, (6, 1)), block), np.full((1, block), ramp))
        X[c0:c1] = np.array(x).T[: c1 - c0]
        Tau[c0:c1] = np.array(tau).T[: c1 - c0]
    return X, Tau


def _surrogate_map(model, n_freq: int, n_grid: int, sigma_nu):
    """(t[1 x n], A, phi, omega, eta0, ramp) -> F̃ (nθ x nθ) of the module docstring.

    The per-point Function gives G_nᵀ = (Σ_ν^{-1/2} M⁻¹ Φ_n S)ᵀ (nθ x 6); F̃ = [G_1ᵀ … G_nᵀ][…]ᵀ is one
    dense product, so its derivative is two more (cheaper than summing n outer products).
    """
    from .identify import parameter_scales

    ins, (_, _, _, Phi) = _reference_symbols(model, n_freq)
    M = np.array(ca.DM(model.mass_matrix(ca.DM(model.theta_nominal))))
    L = np.diag(1.0 / np.asarray(sigma_nu, float)) @ np.linalg.inv(M)  # Σ_ν^{-1/2} M⁻¹
    Gt = ca.mtimes(ca.DM(np.diag(parameter_scales(model))), ca.mtimes(ca.DM(L), Phi).T)
    point_G = ca.Function("surrogate_point", ins, [Gt]).map("surrogate_map", "serial", n_grid, [1, 2, 3, 4, 5], [])
    args = _mapped_args(n_freq, n_grid)
    Gt_all = point_G(*args)
    return ca.Function("surrogate_information", args, [ca.mtimes(Gt_all, Gt_all.T)],
                       ["t", "A", "phi", "omega", "eta0", "ramp"], ["F"])


def _tau_map(model, n_freq: int, n_grid: int):
    """(t[1 x n], A, phi, omega, eta0, ramp) -> τ_d (6 x n), the nominal inverse dynamics of the reference
    (a map of its own: the constraints' Jacobian then differentiates τ only)."""
    ins, (_, _, tau, _) = _reference_symbols(model, n_freq)
    return ca.Function("tau_point", ins, [tau]).map("tau_map", "serial", n_grid, [1, 2, 3, 4, 5], [])


def _multisine_symbols(n_freq: int) -> list:
    """Fresh SX inputs (t, A, phi, omega, eta0, ramp) of :func:`multisine_function`."""
    return multisine_function(n_freq).sx_in()


def _reference_symbols(model, n_freq: int):
    ins = _multisine_symbols(n_freq)
    return ins, reference_function(model, n_freq)(*ins)


def _mapped_args(n_freq: int, n_grid: int):
    return [ca.MX.sym("t", 1, n_grid), ca.MX.sym("A", 6, n_freq), ca.MX.sym("phi", 6, n_freq),
            ca.MX.sym("omega", n_freq), ca.MX.sym("eta0", 6), ca.MX.sym("ramp")]


def surrogate_information(model, A, phi, omega, eta0, ramp, t_grid, sigma_nu=NOISE_SIGMA[6:]) -> np.ndarray:
    """F̃ (nθ, nθ) of the module docstring on the grid ``t_grid`` (n,), at numeric A, φ."""
    t_grid = np.asarray(t_grid, float)
    fmap = _surrogate_map(model, np.shape(A)[1], t_grid.size, sigma_nu)
    return np.array(fmap(t_grid[None, :], A, phi, omega, eta0, ramp))


def output_error_information(model, t, X, tau, sigma=NOISE_SIGMA, segment: int = SEGMENT, compiled: bool = True,
                             stage=None) -> np.ndarray:
    """The output-error Gauss–Newton information (nθ, nθ) of the scaled θ for a log of states X (n, 12)
    and inputs τ (n, 6) at times t (n,), node states eliminated (``output_error._reduced_information``),
    summed over pieces of at most :data:`CHUNK_S` seconds."""
    from .identify import parameter_scales
    from .output_error import StageSensitivity, _Problem, _reduced_information

    t = np.asarray(t, float)
    X = np.asarray(X, float)
    tau = np.asarray(tau, float)
    scale = parameter_scales(model)
    theta = np.asarray(model.theta_nominal, float)
    stage = stage or StageSensitivity(model, compiled=compiled)
    angle_cols = [s in ("phi", "theta", "psi") for s in STATE_NAMES]
    n_sub = max(1, int(math.ceil(float(np.max(np.diff(t))) / 0.05 * (1 - 1e-9))))  # --max-step 0.05 s
    dt = float(np.median(np.diff(t)))
    per = max(segment + 1, int(CHUNK_S / dt))
    F = np.zeros((model.n_theta, model.n_theta))
    free = np.ones(model.n_theta, bool)
    for k0 in range(0, t.size - 1, per):
        k1 = min(k0 + per, t.size - 1)
        if k1 - k0 < segment:
            break
        sl = slice(k0, k1 + 1)
        prob = _Problem(model, t[sl], tau[sl], X[sl], np.arange(12), angle_cols, n_sub, segment, stage, free, scale,
                        theta)
        S = X[sl][prob.sample_index[:, 0]].copy()
        ev = prob.evaluate(S, theta / scale, 1.0 / np.asarray(sigma, float))
        ev["S"] = S
        F += _reduced_information(prob, ev)
    return F


def expected_errors(F, names, threshold: float = THRESHOLD):
    """(excited mask (nθ,), expected relative standard error (nθ,; NaN where not excited), reasons) by
    ``output_error._select``, the rule ``rovctl identify --method output-error`` applies."""
    from .output_error import _select

    free, reasons = _select(F, tuple(names), threshold)
    rel = np.full(len(names), np.nan)
    if free.any():
        idx = np.flatnonzero(free)
        rel[idx] = np.sqrt(np.maximum(np.diag(np.linalg.inv(F[np.ix_(idx, idx)])), 0.0))
    return free, rel, reasons


def thruster_capacity(params) -> np.ndarray:
    """Per-DOF capacity of the thrusters, Σ_j |T_ij| max(|u_min,j|, u_max,j) (6,), N and N·m (as
    ``rovctl thrusters`` prints it)."""
    from ..vessel.thrusters import dof_capacity, force_bounds, thrust_configuration

    return dof_capacity(thrust_configuration(params), *force_bounds(params))


@dataclass
class Design:
    """One excitation: amplitudes A (6, nf), m and rad, phases φ (6, nf), rad, and what it gives."""

    label: str
    A: np.ndarray
    phi: np.ndarray
    amplitude: np.ndarray | None = None  # (6,) the schema's per-DOF amplitude, when it is one
    seed: int | None = None  # the schema's phase seed, when it is one
    surrogate_logdet: float = math.nan
    logdet: float = math.nan
    excited: np.ndarray | None = None
    rel_error: np.ndarray | None = None
    reasons: tuple = ()
    peak_tau: np.ndarray | None = None
    peak_excursion: np.ndarray | None = None
    solver: dict = field(default_factory=dict)


def _schema_phases(seed: int, n_freq: int) -> np.ndarray:
    """The phases :class:`ExcitationReference` draws from ``seed`` (6, nf)."""
    cfg = ExcitationConfig(amplitude=np.ones(6), frequencies=np.ones(n_freq), seed=int(seed))
    return ExcitationReference(cfg, np.zeros(6), lambda th: np.eye(6))._phase.copy()


def _logdet(F):
    sign, val = np.linalg.slogdet(F)
    return float(val) if sign > 0 else -math.inf


def _grid(base: ExcitationConfig, duration: float, n_grid=None) -> np.ndarray:
    """The optimiser's grid for F̃: midpoints of n equal cells after the ramp (its few seconds carry
    little information), n ≤ :data:`MAX_GRID` whatever the duration."""
    n = int(n_grid or min(MAX_GRID, max(20, int(math.ceil(duration / GRID_DT)))))
    t0 = min(base.ramp_time, 0.5 * duration)
    return t0 + (np.arange(n) + 0.5) * (duration - t0) / n


def _time_grid(base: ExcitationConfig, duration: float, per_period: int, n_max: int) -> np.ndarray:
    """[0, duration] with ``per_period`` points per period of the highest frequency (at most ``n_max``)."""
    n = min(n_max, int(math.ceil(duration * float(np.max(base.frequencies)) * per_period)) + 1)
    return np.linspace(0.0, duration, max(n, 2))


class _TauBounds:
    """|τ_d| against bounds ``tb`` on a time grid, evaluated in blocks of :data:`_BLOCK` points."""

    def __init__(self, model, base: ExcitationConfig, t, eta0, tb):
        self.omega = 2 * np.pi * base.frequencies
        self.ramp = base.ramp_time
        self.eta0 = np.asarray(eta0, float)
        self.tb = np.asarray(tb, float)
        self.t = np.asarray(t, float)
        self.map = _tau_map(model, base.frequencies.size, _BLOCK)

    def peak(self, A, phi) -> np.ndarray:
        """max_t |τ_d,i(t)| / tb_i per DOF (6,)."""
        out = np.zeros(6)
        for c0 in range(0, self.t.size, _BLOCK):
            tt = np.full(_BLOCK, self.t[min(c0 + _BLOCK, self.t.size) - 1])
            tt[: min(_BLOCK, self.t.size - c0)] = self.t[c0:c0 + _BLOCK]
            tau = np.array(self.map(tt[None, :], A, phi, self.omega, self.eta0, self.ramp))
            out = np.maximum(out, np.abs(tau).max(axis=1) / self.tb)
        return out

    def into_bounds(self, A, phi):
        """(A scaled by the largest κ ≤ 1 meeting the bounds on the grid, κ) (bisection: |τ_d| grows with κ)."""
        A = np.asarray(A, float)
        if self.peak(A, phi).max() <= 1.0:
            return A, 1.0
        lo, hi = 0.0, 1.0
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.peak(mid * A, phi).max() <= 1.0 else (lo, mid)
        return lo * A, lo


def scale_into_bounds(model, base: ExcitationConfig, eta0, duration: float, tau_bound, margin: float = 0.8) -> Design:
    """The base excitation (its amplitudes and seed) scaled uniformly into ``margin`` of the thruster bounds
    (checked with :data:`CHECK_PER_PERIOD` points per period of the highest frequency)."""
    nf = base.frequencies.size
    check = _TauBounds(model, base, _time_grid(base, duration, CHECK_PER_PERIOD, MAX_CHECK), eta0,
                       margin * np.asarray(tau_bound, float))
    phi = _schema_phases(base.seed, nf)
    A, _ = check.into_bounds(np.repeat(np.asarray(base.amplitude, float)[:, None] / nf, nf, axis=1), phi)
    return Design(label="base scaled into the bounds", A=A, phi=phi, amplitude=A[:, 0] * nf, seed=base.seed)


def design_excitation(model, base: ExcitationConfig, eta0, duration: float, tau_bound, envelope,
                      family: str = "schema", seeds=(0, 1, 2, 3), margin: float = 0.8, max_iter: int = 60,
                      n_grid: int | None = None):
    """Maximise log det F̃ by IPOPT (module docstring) -> :class:`Design`.

    Parameters
    ----------
    model : VesselModel
    base : ExcitationConfig
        Frequencies, ramp and (for the initial guess) amplitudes and seed.
    eta0 : array_like (6,)
    duration : float, s
    tau_bound : array_like (6,), N and N·m
        The thrusters' per-DOF capacity; the nominal τ_d is kept within ``margin`` of it.
    envelope : array_like (6,), m and rad
        Largest excursion per DOF from η₀.
    family : "schema" or "full"
    seeds : sequence of int
        Candidate phase seeds of the schema family.
    """
    nf = base.frequencies.size
    omega = 2 * np.pi * base.frequencies
    eta0 = np.asarray(eta0, float)
    E = np.asarray(envelope, float)
    tb = margin * np.asarray(tau_bound, float)
    t_grid = _grid(base, duration, n_grid)
    fmap = _surrogate_map(model, nf, t_grid.size, NOISE_SIGMA[6:])
    t_con = _time_grid(base, duration, CON_PER_PERIOD, MAX_CON)
    n_con = t_con.size
    tmap = _tau_map(model, nf, n_con)
    check = _TauBounds(model, base, _time_grid(base, duration, CHECK_PER_PERIOD, MAX_CHECK), eta0, tb)
    ramp = base.ramp_time

    def info(A, phi):
        return np.array(fmap(t_grid[None, :], A, phi, omega, eta0, ramp))

    a_base = np.minimum(np.asarray(base.amplitude, float), E)
    if family not in ("schema", "full"):
        raise ValueError(f"family must be 'schema' or 'full', got {family!r}")
    candidates = []
    for seed in (seeds if family == "schema" else (base.seed,)):
        phi = _schema_phases(seed, nf)
        A0, _ = check.into_bounds(np.repeat(a_base[:, None] / nf, nf, axis=1), phi)
        candidates.append((seed if family == "schema" else None, phi, A0))

    best = None
    for seed, phi0, A0 in candidates:
        F0 = info(A0, phi0)
        c = float(np.trace(F0)) / F0.shape[0]
        eps = 1e-10
        if family == "schema":
            p = ca.MX.sym("a", 6)  # per-DOF amplitude, split evenly over the frequencies
            A = ca.repmat(p / nf, 1, nf)
            phi = ca.DM(phi0)
            p0 = A0[:, 0] * nf
            lbp, ubp = np.zeros(6), E
            g_env, lb_env, ub_env = [], [], []
        else:
            p = ca.MX.sym("p", 12 * nf)
            A = ca.reshape(p[: 6 * nf], 6, nf)
            phi = ca.reshape(p[6 * nf:], 6, nf)
            p0 = np.concatenate([A0.ravel(order="F"), phi0.ravel(order="F")])
            lbp = np.concatenate([np.zeros(6 * nf), np.full(6 * nf, -np.inf)])
            ubp = np.concatenate([np.repeat(E[None, :], nf, axis=0).ravel(), np.full(6 * nf, np.inf)])
            g_env, lb_env, ub_env = [ca.sum2(A) / ca.DM(E)], [-np.inf] * 6, [1.0] * 6  # Σ_k A_ik ≤ E_i
        Fs = fmap(ca.DM(t_grid[None, :]), A, phi, ca.DM(omega), ca.DM(eta0), ramp)
        tau = tmap(ca.DM(t_con[None, :]), A, phi, ca.DM(omega), ca.DM(eta0), ramp)
        obj = -ca.log(ca.det(Fs / c + eps * ca.DM.eye(model.n_theta)))  # D-optimality
        # max_n (τ_n,i / tb_i)² ≤ LSE_ρ = (1/ρ) log Σ_n exp(ρ (τ_n,i / tb_i)²) ≤ 1: a smooth, conservative
        # form of the n τ bounds per DOF (over by at most log(n)/ρ), whose Jacobian is 6 reverse sweeps
        ratio2 = (tau / ca.repmat(ca.DM(tb), 1, n_con)) ** 2
        g_tau = ca.log(ca.sum2(ca.exp(_RHO * (ratio2 - 1.0)))) / _RHO + 1.0  # shifted: no overflow near the bound
        g = ca.vertcat(g_tau, *g_env)
        lbg = np.concatenate([np.full(6, -np.inf), lb_env])
        ubg = np.concatenate([np.full(6, 1.0), ub_env])
        solver = ca.nlpsol("excitation_design", "ipopt", {"x": p, "f": obj, "g": g},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": max_iter,
                            "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-6,
                            "ipopt.sb": "yes"})
        sol = solver(x0=p0, lbx=lbp, ubx=ubp, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        pv = np.array(sol["x"]).ravel()
        if family == "schema":
            A_opt = np.repeat(np.clip(pv, 0.0, E)[:, None] / nf, nf, axis=1)
            phi_opt = phi0
        else:
            A_opt = np.maximum(pv[: 6 * nf].reshape(nf, 6).T, 0.0)
            A_opt *= np.minimum(1.0, E / np.maximum(A_opt.sum(axis=1), 1e-300))[:, None]  # the envelope, exactly
            phi_opt = pv[6 * nf:].reshape(nf, 6).T
        # the τ bounds checked on a grid 5× finer than the constraints'; a peak the constraint grid missed
        # shrinks the amplitudes uniformly until it is met (recorded)
        A_opt, kappa = check.into_bounds(A_opt, phi_opt)
        F_opt = info(A_opt, phi_opt)
        d = Design(label=f"designed ({family})", A=A_opt, phi=phi_opt,
                   amplitude=(A_opt[:, 0] * nf) if family == "schema" else None, seed=seed,
                   surrogate_logdet=_logdet(F_opt / c))
        d.solver = {"status": stats.get("return_status"), "success": bool(stats.get("success")),
                    "iterations": int(stats.get("iter_count", -1)), "information_grid_points": int(t_grid.size),
                    "constraint_grid_points": int(n_con), "check_grid_points": int(check.t.size), "margin": margin,
                    "shrunk_after_check": kappa,
                    "initial_surrogate_logdet": _logdet(F0 / c), "surrogate_logdet": d.surrogate_logdet,
                    "peak_tau_over_bound_check_grid": (check.peak(A_opt, phi_opt) * margin).tolist(),
                    "initial": {"A": A0.tolist(), "phi": phi0.tolist()}}
        # different seeds have different c: compare on one scale
        d.solver["surrogate_logdet_abs"] = _logdet(F_opt)
        if best is None or d.solver["surrogate_logdet_abs"] > best.solver["surrogate_logdet_abs"]:
            best = d
    return best


def _evaluate(model, d: Design, base: ExcitationConfig, eta0, duration, dt, holdout, stage, fn):
    """Fill ``d`` with the output-error expected errors over the fit part of a log at ``dt``, and the peaks of
    τ_d and of the excursions over the whole log; piece by piece (:data:`CHUNK_S`), so memory does not grow
    with the duration."""
    omega = 2 * np.pi * base.frequencies
    eta0 = np.asarray(eta0, float)
    n_fit = int(math.floor((1.0 - holdout) * duration / dt + 1e-9))  # intervals fitted
    n_all = int(math.floor(duration / dt + 1e-9))
    per = max(SEGMENT + 1, int(CHUNK_S / dt))
    F = np.zeros((model.n_theta, model.n_theta))
    d.peak_tau, d.peak_excursion = np.zeros(6), np.zeros(6)
    for k0 in range(0, n_all, per):
        k1 = min(k0 + per, n_all)
        t = np.arange(k0, k1 + 1) * dt
        X, tau = reference_trajectory(model, d.A, d.phi, omega, eta0, base.ramp_time, t, fn)
        d.peak_tau = np.maximum(d.peak_tau, np.abs(tau).max(axis=0))
        d.peak_excursion = np.maximum(d.peak_excursion, np.abs(X[:, :6] - eta0[None, :]).max(axis=0))
        m = min(k1, n_fit) - k0  # intervals of this piece inside the fit
        if m >= SEGMENT:
            F += output_error_information(model, t[: m + 1], X[: m + 1], tau[: m + 1], stage=stage)
    d.logdet = _logdet(F)
    d.excited, d.rel_error, d.reasons = expected_errors(F, model.theta_names)
    return d


def design_report(model, base: ExcitationConfig, eta0, duration: float, dt: float, tau_bound, envelope,
                  holdout: float = 0.2, margin: float = 0.8, families=("schema", "full"), seeds=(0, 1, 2, 3),
                  compiled: bool = True, progress=None) -> dict:
    """Design each family, and evaluate the designs, the base excitation as it is and the base scaled into the
    bounds with the output-error information.

    Parameters
    ----------
    model : VesselModel
    base : ExcitationConfig
    eta0 : array_like (6,)
        The pose the manoeuvre is centred on, m and rad.
    duration, dt : float
        Length of the manoeuvre and the log's sampling interval (the scenario's controller_dt), s.
    tau_bound, envelope : array_like (6,)
        The thrusters' per-DOF capacity (N, N·m) and the largest excursion per DOF (m, rad).
    holdout : float
        The fraction of the log ``rovctl identify`` keeps for validation (the information counts the rest).
    margin : float
        The nominal τ_d is kept within ``margin`` × ``tau_bound``.
    families, seeds
        As :func:`design_excitation`.

    Returns
    -------
    dict
        ``{"schema": Design, "full": Design, "base": Design, "base_scaled": Design}`` (the families asked for),
        each with ``excited``, ``rel_error``, ``logdet``, ``peak_tau``, ``peak_excursion`` filled in.
    """
    from .output_error import StageSensitivity

    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"must be a positive number of seconds, got {duration}", key="--duration")
    nf = base.frequencies.size
    stage = StageSensitivity(model, compiled=compiled)
    fn = reference_function(model, nf)
    out = {}
    phi_b = _schema_phases(base.seed, nf)
    today = Design(label="base scenario", A=np.repeat(np.asarray(base.amplitude, float)[:, None] / nf, nf, axis=1),
                   phi=phi_b, amplitude=np.asarray(base.amplitude, float), seed=base.seed)
    for fam in families:
        if progress:
            progress(f"designing ({fam}) …")
        out[fam] = design_excitation(model, base, eta0, duration, tau_bound, envelope, family=fam, seeds=seeds,
                                     margin=margin)
    scaled = scale_into_bounds(model, base, eta0, duration, tau_bound, margin)
    if progress:
        progress("output-error information …")
    out["base"] = _evaluate(model, today, base, eta0, duration, dt, holdout, stage, fn)
    for fam in families:
        _evaluate(model, out[fam], base, eta0, duration, dt, holdout, stage, fn)
    out["base_scaled"] = _evaluate(model, scaled, base, eta0, duration, dt, holdout, stage, fn)
    return out
