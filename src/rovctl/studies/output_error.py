"""Output-error identification of θ by multiple shooting (issue #12 item 1).

The equation-error estimate (:func:`rovctl.studies.identify.identify`) regresses τ on Φ(η, ν, ν̇)
with smoothed derivatives: the smoother's bias stays in θ̂. The output-error estimate fits the
model's own simulation to the logged states instead,

    min_{θ_f, s_0 … s_{N−1}}  ½ Σ_k ‖W (y_k − C x̂_k)‖²        subject to  s_{i+1} = x̂_{(i+1)L}

where x̂_k is the RK4 solution of ẋ = f(x, τ; θ) (``VesselModel.dynamics_theta``) from the node
state s_i at sample iL over the log's intervals, τ of row k held over [t_k, t_{k+1}) (zero-order
hold, as ``rovctl replay`` integrates), each interval in ⌈Δt_k/max_step⌉ equal substeps; C selects
the logged states (angle residuals wrapped), W = diag(1/σ_s) with σ_s each logged state's residual
standard deviation; θ_f the parameters the equation-error fit found excited (the others keep the
model file's values). Node states every L samples with continuity constraints keep the problem
well conditioned for an open-loop unstable model (the thesis model's K_cd < 0), which single
shooting over an hour is not (Bock & Plitt 1984).

Solver: a Gauss–Newton SQP. Per iteration the residuals and their sensitivities are propagated
segment by segment, all segments at once (the per-stage model Function is mapped over the
segments, so the CasADi graph does not grow with the log); only the per-segment blocks of the
normal equations are kept (memory ∝ the number of nodes, never the Jacobian of the log); the KKT
system

    [ JᵀJ + μD   Cᵀ ] [Δz]   [ −Jᵀr ]
    [ C          0  ] [λ ] = [ −c   ]

(z = node states and scaled θ_f, C the continuity Jacobian, D = diag(JᵀJ), μ a Levenberg–
Marquardt damping decreased on success) is solved by a banded LU of the node-state block and the
Schur complement on θ (:func:`_kkt_solve`; O(N) time and memory), and the
step is accepted by backtracking on the ℓ₁ merit ½‖r‖² + ρ‖c‖₁ (Nocedal & Wright 2006 §18.3).
Started from the equation-error θ̂ and the logged states; unlogged states (a partial log, e.g. x, y,
z, ψ, u, r) from a tracking simulation of the equation-error model (:func:`tracking_simulation`:
each segment integrated from the logged states at its node and the previous segment's end, unlogged
linear ν = R(Θ)ᵀṗ from the smoothed log) — started at 0 the fit found a local minimum on a log whose
roll and pitch move. The excited subset is chosen on the Fisher information of the logged states at
that starting point. Two passes: weights from a model-free noise estimate of each logged
state (its fourth differences, σ² = var(Δ⁴y)/70), then from the first pass's residuals.

Sensitivities: the step's Jacobian is chained through the four RK4 stages, each stage's Jacobian
from one mapped Function of the model. To keep that Function small (it is compiled) the mass matrix
is inverted numerically once per iterate, M₀⁻¹ = M(θ)⁻¹, and ν̇ is written as one Newton
correction of the model's inverse dynamics τ = ID(η, ν, ν̇; θ) about ν̇₀ = M₀⁻¹(τ − ID(η, ν, 0; θ)):

    ν̇ = ν̇₀ − M₀⁻¹ (ID(η, ν, ν̇₀; θ) − τ),

whose value at the iterate is the model's ν̇ and whose first derivatives in x and θ are exactly
those of ν̇ = M(θ)⁻¹(τ − h) (∂ν̇/∂θ = −M⁻¹Φ(η, ν, ν̇), thesis (3.4)). tests/test_output_error.py
checks both against ``dynamics_theta`` and its ``ca.jacobian``.

Uncertainty: the linearised estimator is Δθ = −Zᵀ Jᵀ r with Z the θ-columns of the inverse KKT
matrix (no μ). The Gauss–Newton covariance is s² Z_θ (s² the weighted residual variance); the
reported standard errors are the cluster-robust sandwich Σ_b u_b u_bᵀ with u_b = Zᵀ J_bᵀ r_b summed
over blocks of whole segments at least ten residual correlation times long (White 1980; Liang &
Zeger 1986), which stays right when the residuals are correlated (unmodelled dynamics, coloured
noise). A consistency check compares each state's residual RMS with its model-free noise
estimate (≈ 1 when the model explains the log down to the noise) and reports the residuals'
lag-one autocorrelation (≈ 0 when they are white).
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from ..errors import InputError
from .identify import correlation_time
from ..vessel.model import kinematics_matrix, wrap_angle
from ..vessel.params import NU_NAMES, STATE_NAMES

__all__ = ["stage_function", "StageSensitivity", "identify_output_error", "noise_estimate", "tracking_simulation"]

_ANGLES = ("phi", "theta", "psi")
#: stage evaluations per compiled call (a short last block is padded)
_CHUNK = 64
#: flags of the compiled stage Function: -O1 compiles ~5× faster than -O2 on a 2 500-instruction
#: Function and runs as fast (measured on the 2-core development machine)
_FLAGS = ("-std=c99", "-O1", "-shared", "-fPIC")


def stage_function(model) -> ca.Function:
    """One RK4 stage of the model and its Jacobian in (x, θ).

    ``stage(x[12], tau[6], theta[nθ], Minv[6x6]) -> (xdot[12], J[12 x (12+nθ)])`` with
    ``Minv`` = M(θ)⁻¹ at the same θ (module docstring: the Newton form of the inverse dynamics,
    exact in value and first derivatives there).
    """
    x = ca.SX.sym("x", 12)
    tau = ca.SX.sym("tau", 6)
    theta = ca.SX.sym("theta", model.n_theta)
    Minv = ca.SX.sym("Minv", 6, 6)
    eta, nu = x[:6], x[6:]
    zero = ca.DM.zeros(6, 1)
    nu_dot0 = ca.mtimes(Minv, tau - model.inverse_dynamics_expr(eta, nu, zero, theta))
    nu_dot = nu_dot0 - ca.mtimes(Minv, model.inverse_dynamics_expr(eta, nu, nu_dot0, theta) - tau)
    xdot = ca.vertcat(ca.mtimes(kinematics_matrix(eta[3:6]), nu), nu_dot)  # thesis (2.1), (2.2)
    jac = ca.densify(ca.jacobian(xdot, ca.vertcat(x, theta)))
    return ca.Function("oe_stage", [x, tau, theta, Minv], [xdot, jac], ["x", "tau", "theta", "Minv"],
                       ["xdot", "J"])


class StageSensitivity:
    """The stage Function of :func:`stage_function` over many points at once.

    Compiled once per machine (:func:`rovctl.vessel.codegen.compile_functions`, cached by its C
    source), mapped over ``_CHUNK`` points with θ and M⁻¹ shared; without a C compiler the
    CasADi virtual machine evaluates the same map (same numbers, slower).
    """

    def __init__(self, model, compiled: bool = True):
        self.model = model
        self.n_theta = model.n_theta
        fn = stage_function(model)
        args = fn.mx_in()
        value = ca.Function("oe_stage_value", args, [fn(*args)[0]], fn.name_in(), ["xdot"]).expand()
        self._mapped = fn.map("oe_stage_map", "serial", _CHUNK, [2, 3], [])
        self._mapped_value = value.map("oe_stage_value_map", "serial", _CHUNK, [2, 3], [])
        self._native = self._native_value = None
        if compiled:
            try:
                from ..vessel.codegen import NativeFunction, compile_functions

                so = compile_functions([self._mapped], "rovctl_oe_stage", flags=_FLAGS)
                self._native = NativeFunction(so, self._mapped)
                so = compile_functions([self._mapped_value], "rovctl_oe_stage_value", flags=_FLAGS)
                self._native_value = NativeFunction(so, self._mapped_value)
            except (RuntimeError, OSError):  # no compiler: the VM
                self._native = self._native_value = None

    def __call__(self, X, T, theta, Minv, jacobian: bool = True):
        """(xdot (N, 12), J (N, 12, 12 + nθ) or None) at the rows of X (N, 12) and T (N, 6)."""
        N = X.shape[0]
        xd = np.empty((N, 12))
        J = np.empty((N, 12, 12 + self.n_theta)) if jacobian else None
        for c0 in range(0, N, _CHUNK):
            c1 = min(c0 + _CHUNK, N)
            n = c1 - c0
            Xc = np.zeros((_CHUNK, 12))
            Tc = np.zeros((_CHUNK, 6))
            Xc[:n] = X[c0:c1]
            Tc[:n] = T[c0:c1]
            if not jacobian:
                if self._native_value is not None:
                    f = np.array(self._native_value(Xc.T, Tc.T, theta, Minv))
                else:
                    f = self._mapped_value(Xc.T, Tc.T, theta, Minv).full()
                xd[c0:c1] = f[:, :n].T
                continue
            if self._native is not None:
                f, jac = self._native(Xc.T, Tc.T, theta, Minv)
                f, jac = np.array(f), np.array(jac)
            else:
                f, jac = self._mapped(Xc.T, Tc.T, theta, Minv)
                f, jac = f.full(), jac.full()
            xd[c0:c1] = f[:, :n].T
            # jac is 12 × (CHUNK·(12+nθ)), blocks side by side
            J[c0:c1] = jac.reshape(12, _CHUNK, 12 + self.n_theta)[:, :n].transpose(1, 0, 2)
        return xd, J


def noise_estimate(y) -> np.ndarray:
    """Model-free noise standard deviation of each column of ``y`` (n, c), from its fourth differences.

    The fourth difference of white noise of variance σ² is Gaussian with variance 70σ²
    (Σ binomial(4, k)² = 70); a smooth signal sampled fast adds y⁗Δt⁴, negligible at 20 Hz, except
    at the kinks a piecewise-constant τ puts in the velocities — rare samples, so the median
    absolute value is used: σ = median|Δ⁴y| / (0.6745 √70).
    """
    d4 = np.diff(np.asarray(y, float), n=4, axis=0)
    return np.median(np.abs(d4), axis=0) / (0.6744897501960817 * math.sqrt(70.0))


def _mass_inverse(model, theta):
    """M(θ)⁻¹ (6 × 6) at the iterate (the Newton form of the stage makes its θ-derivative exact)."""
    M = np.array(ca.DM(model.mass_matrix(ca.DM(theta))))
    return np.linalg.inv(M)


class _Problem:
    """The multiple-shooting residuals of one log (module docstring), evaluated with sensitivities."""

    def __init__(self, model, t, tau_rows, Y, obs, angle_cols, n_sub, seg_len, stage, free, scale, theta_fixed):
        self.model = model
        self.stage = stage
        self.obs = np.asarray(obs)  # indices of the logged states in x, (n_y,)
        self.angle_cols = np.asarray(angle_cols, dtype=bool)  # (n_y,) wrap these residuals
        self.free = np.flatnonzero(free)
        self._all_free = self.free.size == np.asarray(free).size
        self.scale = scale[self.free]
        self.theta_fixed = np.asarray(theta_fixed, float)
        self.L = int(seg_len)
        K = t.size - 1  # intervals
        self.K = K
        self.Ns = int(math.ceil(K / self.L))
        Ns, L = self.Ns, self.L
        self.n_y = self.obs.size
        # per segment and position: input, step length, observation, validity
        idx = np.arange(Ns)[:, None] * L + np.arange(L + 1)[None, :]  # sample index of each position
        valid_pos = idx <= K
        idx_c = np.minimum(idx, K)
        dt = np.diff(t)
        self.tau = np.zeros((Ns, L, 6))
        self.h = np.zeros((Ns, L))
        step_ok = idx[:, :L] < K
        self.tau[step_ok] = tau_rows[idx[:, :L][step_ok]]
        self.h[step_ok] = dt[idx[:, :L][step_ok]] / n_sub
        self.n_sub = int(n_sub)
        self.Y = Y[idx_c]  # (Ns, L+1, n_y)
        # a residual at position j of segment i: positions 0 … L−1 (L is the next node's), and for
        # the last segment also its end sample K
        res_ok = valid_pos.copy()
        res_ok[:, L] = False
        last = Ns - 1
        res_ok[last, K - last * L] = True
        self.res_ok = res_ok
        self.m = int(res_ok.sum()) * self.n_y
        self.sample_index = idx_c

    def theta(self, vt):
        th = self.theta_fixed.copy()
        th[self.free] = vt * self.scale
        return th

    def evaluate(self, S, vt, W, jacobian=True):
        """Residuals and (optionally) the blocks of the normal equations.

        Parameters
        ----------
        S : (Ns, 12) node states; vt : (p,) scaled free θ; W : (n_y,) weights 1/σ.

        Returns
        -------
        dict with r (Ns, L+1, n_y) weighted residuals (0 where not a residual), X_end (Ns, 12)
        and, with ``jacobian``, H_ss (Ns,12,12), H_st (Ns,12,p), H_tt (p,p), g_s (Ns,12),
        g_t (Ns,p), Sx_end (Ns,12,12), St_end (Ns,12,p).
        """
        Ns, L, p = self.Ns, self.L, self.free.size
        theta = self.theta(vt)
        Minv = _mass_inverse(self.model, theta)
        X = np.array(S, float)
        nz = 12 + p
        sel = np.concatenate([np.arange(12), 12 + self.free])
        colscale = np.concatenate([np.ones(12), self.scale])
        if jacobian:
            Sens = np.zeros((Ns, 12, nz))
            Sens[:, :, :12] = np.eye(12)
            H = np.zeros((Ns, nz, nz))
            g = np.zeros((Ns, nz))
        r_all = np.zeros((Ns, L + 1, self.n_y))
        for j in range(L + 1):
            ok = self.res_ok[:, j]
            if ok.any():
                e = self.Y[:, j] - X[:, self.obs]
                e[:, self.angle_cols] = wrap_angle(e[:, self.angle_cols])
                r = e * W[None, :]
                r[~ok] = 0.0
                r_all[:, j] = r
                if jacobian:
                    Jr = -W[None, :, None] * Sens[:, self.obs, :]  # (Ns, n_y, nz)
                    Jr[~ok] = 0.0
                    JrT = Jr.transpose(0, 2, 1)
                    H += JrT @ Jr
                    g += (JrT @ r[:, :, None])[:, :, 0]
            if j == L:
                break
            h = self.h[:, j]
            T = self.tau[:, j]
            for _ in range(self.n_sub):
                if jacobian:
                    X, Sens = self._rk4_sens(X, Sens, T, theta, Minv, h, sel, colscale)
                else:
                    X = self._rk4(X, T, theta, Minv, h)
        out = {"r": r_all, "X_end": X}
        if jacobian:
            out.update(H_ss=H[:, :12, :12], H_st=H[:, :12, 12:], H_tt=H[:, 12:, 12:].sum(axis=0),
                       g_s=g[:, :12], g_t=g[:, 12:], Sx_end=Sens[:, :, :12], St_end=Sens[:, :, 12:])
        return out

    def _f(self, X, T, theta, Minv, jacobian=True):
        return self.stage(X, T, theta, Minv, jacobian)

    def _rk4(self, X, T, theta, Minv, h):
        hh = h[:, None]
        k1, _ = self._f(X, T, theta, Minv, False)
        k2, _ = self._f(X + hh / 2 * k1, T, theta, Minv, False)
        k3, _ = self._f(X + hh / 2 * k2, T, theta, Minv, False)
        k4, _ = self._f(X + hh * k3, T, theta, Minv, False)
        return X + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _rk4_sens(self, X, Sens, T, theta, Minv, h, sel, colscale):
        """One RK4 step (``integrators.rk4_step``'s scheme) with its sensitivities chained through
        the stages: dk_i = f_x(stage_i) d(stage_i) + f_θ(stage_i)."""
        hh = h[:, None]
        hs = h[:, None, None]

        def stage(Xs, Ss):
            xd, J = self._f(Xs, T, theta, Minv)
            Jx = J[:, :, :12]
            Jt = (J[:, :, 12:] if self._all_free else J[:, :, sel[12:]]) * colscale[None, None, 12:]
            dk = Jx @ Ss
            dk[:, :, 12:] += Jt
            return xd, dk

        k1, d1 = stage(X, Sens)
        k2, d2 = stage(X + hh / 2 * k1, Sens + hs / 2 * d1)
        k3, d3 = stage(X + hh / 2 * k2, Sens + hs / 2 * d2)
        k4, d4 = stage(X + hh * k3, Sens + hs * d3)
        return (X + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4),
                Sens + hs / 6 * (d1 + 2 * d2 + 2 * d3 + d4))


def _kkt_solve(prob, ev, mu, rhs=True):
    """The Gauss–Newton KKT system (module docstring) solved by the Schur complement on θ.

    The node states and the continuity multipliers, interleaved (s_0, λ_0, s_1, λ_1, …), form a
    band matrix of half-bandwidth 35 (a block row couples s_i, λ_i and s_{i+1} only): it is
    factored once by banded LU with partial pivoting (LAPACK gbsv through
    ``scipy.linalg.solve_banded``, O(N) time and memory) for the right-hand side and the θ
    columns B; the θ step then solves the p × p Schur complement F = H_θθ − Bᵀ Inner⁻¹ B, which is
    the Fisher information of θ with the node states eliminated.

    Returns
    -------
    dict with dS (Ns, 12), dv (p,), lam (Ns−1, 12), F (p, p), X_s (Ns, 12, p) = the s-rows of
    Inner⁻¹ B.
    """
    from scipy.linalg import solve_banded

    Ns, p = prob.Ns, prob.free.size
    n = 24 * Ns - 12
    lu_w = 35
    ab = np.zeros((2 * lu_w + 1, n))
    s0 = 24 * np.arange(Ns)
    l0 = 24 * np.arange(Ns - 1) + 12

    def put(r0, c0, Bk):
        ii, jj = np.meshgrid(np.arange(Bk.shape[-2]), np.arange(Bk.shape[-1]), indexing="ij")
        rows = (r0[:, None, None] + ii[None]).ravel()
        cols = (c0[:, None, None] + jj[None]).ravel()
        ab[lu_w + rows - cols, cols] = Bk.reshape(-1)

    Hss = ev["H_ss"].copy()
    Htt = ev["H_tt"].copy()
    d = np.einsum("kii->ki", Hss)
    # Levenberg–Marquardt on the diagonal, with a floor of 1e-12 of the largest so that a state
    # the log does not observe keeps a regular (if loose) block
    Hss[:, np.arange(12), np.arange(12)] += mu * d + 1e-12 * max(float(d.max()), 1e-300)
    if p:
        dt_ = np.diag(Htt).copy()
        Htt[np.diag_indices(p)] += mu * dt_
    put(s0, s0, Hss)
    if Ns > 1:
        eye = np.broadcast_to(np.eye(12), (Ns - 1, 12, 12))
        put(l0, s0[:-1], -ev["Sx_end"][:-1])
        put(s0[:-1], l0, -np.transpose(ev["Sx_end"][:-1], (0, 2, 1)))
        put(l0, s0[1:], np.ascontiguousarray(eye))
        put(s0[1:], l0, np.ascontiguousarray(eye))
    Bm = np.zeros((n, p))
    Bm[(s0[:, None] + np.arange(12)[None]).ravel()] = ev["H_st"].reshape(12 * Ns, p)  # p = 0: states only
    if Ns > 1:
        Bm[(l0[:, None] + np.arange(12)[None]).ravel()] = -ev["St_end"][:-1].reshape(12 * (Ns - 1), p)
    r_in = np.zeros(n)
    r_in[(s0[:, None] + np.arange(12)[None]).ravel()] = -ev["g_s"].reshape(-1)
    if Ns > 1:
        r_in[(l0[:, None] + np.arange(12)[None]).ravel()] = -(ev["S"][1:] - ev["X_end"][:-1]).reshape(-1)
    r_th = -ev["g_t"].sum(axis=0)
    sol = solve_banded((lu_w, lu_w), ab, np.column_stack([r_in, Bm]), overwrite_ab=True, check_finite=False)
    y, X = sol[:, 0], sol[:, 1:]
    F = Htt - Bm.T @ X
    F = 0.5 * (F + F.T)
    dv = np.linalg.solve(F, r_th - Bm.T @ y) if p else np.zeros(0)
    d_in = y - X @ dv
    s_idx = (s0[:, None] + np.arange(12)[None]).ravel()
    l_idx = (l0[:, None] + np.arange(12)[None]).ravel()
    return {"dS": d_in[s_idx].reshape(Ns, 12), "dv": dv, "lam": d_in[l_idx].reshape(-1, 12) if Ns > 1 else np.zeros((0, 12)),
            "F": F, "X_s": X[s_idx].reshape(Ns, 12, p)}


def _merit(ev, S, rho):
    c = S[1:] - ev["X_end"][:-1]
    return 0.5 * float(np.sum(ev["r"] ** 2)) + rho * float(np.abs(c).sum()), c


def _solve(prob, S, vt, W, max_iter, tol, log):
    """Gauss–Newton SQP with Levenberg–Marquardt damping and an ℓ₁-merit line search."""
    mu = 1e-6
    rho = 1.0
    ev = prob.evaluate(S, vt, W)
    ev["S"] = S
    p = vt.size
    history = []
    converged = False
    for it in range(max_iter):
        step = _kkt_solve(prob, ev, mu)
        dS, dv, lam = step["dS"], step["dv"], step["lam"]
        rho = max(rho, 2.0 * (float(np.abs(lam).max()) if lam.size else 0.0))
        phi0, c0 = _merit(ev, S, rho)
        alpha = 1.0
        accepted = False
        for _ in range(12):
            S_new, v_new = S + alpha * dS, vt + alpha * dv
            # a long trial step may leave the finite numbers (an unstable model over a segment):
            # its merit is then inf or NaN and the step is halved
            with np.errstate(over="ignore", invalid="ignore"):
                ev_new = prob.evaluate(S_new, v_new, W, jacobian=False)
                phi1, _ = _merit(ev_new, S_new, rho)
            # simple decrease (to rounding: near the solution the merit changes by ~1e-16 relative)
            if np.isfinite(phi1) and phi1 <= phi0 + 1e-13 * abs(phi0):
                accepted = True
                break
            alpha *= 0.5
        step_rel = float(np.max(np.abs(dv))) if p else 0.0
        history.append({"iteration": it, "merit": phi0, "max_defect": float(np.abs(c0).max()) if c0.size else 0.0,
                        "max_step_theta_rel": step_rel, "alpha": alpha if accepted else 0.0, "mu": mu})
        if log is not None:
            log(history[-1])
        if not accepted:
            mu *= 100.0
            if mu > 1e6:
                break
            continue
        S, vt = S_new, v_new
        mu = max(mu / 10.0, 1e-12)
        ev = prob.evaluate(S, vt, W)
        ev["S"] = S
        max_c = float(np.abs(S[1:] - ev["X_end"][:-1]).max()) if prob.Ns > 1 else 0.0
        # converged: a parameter step below tol, or no merit left to gain (rounding level), with
        # the segments joined
        if max_c < 1e-8 and (step_rel * alpha < tol or phi0 - phi1 <= 1e-12 * phi0):
            converged = True
            break
    return S, vt, ev, history, converged


def tracking_simulation(model, prob, theta, S, logged_names, eta_dot_nodes) -> np.ndarray:
    """Node states for the unlogged states: the model at ``theta`` simulated over each shooting segment
    with the log's inputs held (the segment's own RK4 substeps, as the fit integrates), started at each
    node from the logged states there and the previous segment's end for the rest.

    Unlogged linear velocities at a node are R(Θ)ᵀ ṗ (ṗ from the smoothed logged positions, Θ the node's
    attitude, logged or simulated: thesis (2.1)); unlogged angular rates are T(Θ)⁻¹ Θ̇ when
    φ, θ and ψ are all logged, else the simulated ones. Unlogged φ, θ come from the simulation: the
    thesis vehicle's roll and pitch are passively stable (§5.1.2), so driven by the logged τ they follow
    the vehicle's to within the initial θ's error instead of starting at 0.

    Parameters
    ----------
    model : VesselModel
    prob : _Problem
        The shooting problem: gives the segments' inputs (Ns, L, 6), step lengths (Ns, L) and substeps.
    theta : ndarray (nθ,)
    S : ndarray (Ns, 12)
        Node states with the logged states filled in.
    logged_names : sequence of str
    eta_dot_nodes : ndarray (Ns, 6)
        η̇ at the nodes (m/s, rad/s), from the smoothed log (only the logged components are used).

    Returns
    -------
    ndarray (Ns, 12)
    """
    from ..vessel.integrators import many_steps, rk4_step_variable
    from ..vessel.model import rotation

    Ns, L, n_sub = prob.Ns, prob.L, prob.n_sub
    logged = np.array([s in logged_names for s in STATE_NAMES])
    segment = many_steps(rk4_step_variable(model.dynamics_theta), L * n_sub)
    th = np.asarray(theta, float).reshape(-1, 1)
    tau = np.repeat(prob.tau, n_sub, axis=1)  # (Ns, L·n_sub, 6)
    h = np.repeat(prob.h, n_sub, axis=1)  # padded steps have h = 0: RK4 is the identity there
    out = np.array(S, float)
    angles_logged = all(s in logged_names for s in _ANGLES)
    x = out[0].copy()
    for i in range(Ns):
        if i:
            x = np.where(logged, out[i], x)  # the logged states from the log, the others carried on
        R = rotation(x[3:6])
        lin = R.T @ eta_dot_nodes[i, :3]
        x[6:9] = np.where(logged[6:9], x[6:9], lin)
        if angles_logged:
            Tinv = np.array(model.J_inverse(x[3:6]))[3:, 3:]
            x[9:12] = np.where(logged[9:12], x[9:12], Tinv @ eta_dot_nodes[i, 3:])
        out[i] = x
        if i + 1 < Ns:
            X = np.array(segment(x, tau[i].T, th, h[i][None, :]))
            x = X[:, -1]
            if not np.all(np.isfinite(x)):  # a model unstable over a segment: carry the node on
                x = out[i].copy()
    return out


def _reduced_information(prob, ev):
    """Fisher information of the scaled θ of ``prob`` with the node states eliminated (the Schur
    complement of the Gauss–Newton KKT matrix on its θ block), (p, p)."""
    return _kkt_solve(prob, ev, 0.0)["F"]


def _select(F, names, threshold):
    """Greedy excitation selection on the information F of relative parameters (as the
    equation-error fit does, :func:`rovctl.studies.identify._fit`): while the largest relative
    Cramér–Rao standard error √[F_sub⁺]_jj exceeds ``threshold``, fix that parameter (eigenvalues
    below 10⁻¹³ of the largest count as zero: an infinite error for a parameter in that subspace).

    Returns (free mask, reasons).
    """
    from .identify import most_correlated

    n = F.shape[0]
    free = np.ones(n, dtype=bool)
    reasons = [""] * n
    d_all = np.sqrt(np.maximum(np.diag(F), 0.0))
    while free.any():
        idx = np.flatnonzero(free)
        Fs = F[np.ix_(idx, idx)]
        w, V = np.linalg.eigh(Fs)
        top = max(float(w.max()), 0.0)
        small = w <= 1e-13 * top if top > 0 else np.ones_like(w, dtype=bool)
        diag = (V[:, ~small] ** 2 / w[~small][None, :]).sum(axis=1)
        in_null = np.any(np.abs(V[:, small]) > 1e-6, axis=1) if small.any() else np.zeros(idx.size, bool)
        rel = np.sqrt(np.where(in_null, np.inf, diag))
        worst = int(rel.size - 1 - np.argmax(rel[::-1]))  # ties: the later parameter (as the equation-error fit)
        if not rel[worst] > threshold:
            break
        j = idx[worst]
        k, cos = most_correlated(F, d_all, idx, worst)
        if d_all[j] <= 1e-12 * d_all.max():
            reasons[j] = "the logged states do not depend on it over the log (zero sensitivity)"
        elif not np.isfinite(rel[worst]):
            reasons[j] = (f"its sensitivity is a combination of the others' (most correlated with "
                          f"{names[k]}, {cos:+.4f}): not separable in this log")
        else:
            reasons[j] = (f"relative standard error {rel[worst]:.3g} > {threshold:g} from the output-error "
                          f"Fisher information (most correlated with {names[k]}, {cos:+.4f})")
        free[j] = False
    return free, reasons


def identify_output_error(log_columns, log_data, model, holdout: float = 0.2, segment: int = 10,
                          max_step: float = 0.05, max_iter: int = 40, tol: float = 1e-10,
                          inputs: str = "auto", source=None, compiled: bool = True, initial=None,
                          excitation_threshold: float = 0.05,
                          progress=None, replay: bool = False, replay_horizon: float | None = 1.0,
                          replay_reset_every: float | None = 10.0, replay_max_step: float = 0.01,
                          **equation_error_options):
    """Estimate θ by output-error multiple shooting (module docstring).

    Parameters
    ----------
    log_columns, log_data, holdout, inputs, source
        As :func:`rovctl.studies.identify.identify` (the same hold-out split).
    model : VesselModel
    segment : int
        Samples per shooting segment (L ≥ 1).
    max_step : float
        Largest RK4 substep, s (each interval in ⌈Δt/max_step⌉ substeps; one length for the log,
        from its longest interval).
    max_iter : int
        Gauss–Newton iterations per pass.
    tol : float
        Largest relative change of a parameter at convergence.
    compiled : bool
        Compile the stage Function (else the CasADi VM; same numbers).
    initial : IdentificationResult, optional
        The equation-error estimate to start from (computed when not given).
    progress : callable, optional
        Called with each iteration's record (dict).
    replay, replay_horizon, replay_reset_every, replay_max_step
        The whole log replayed at the output-error, the equation-error and the nominal θ
        (:func:`rovctl.studies.identify.replay_validation`; as :func:`rovctl.studies.identify.identify`).
    **equation_error_options
        Passed to the equation-error initialiser (window, polyorder, regularisation, …).

    Returns
    -------
    IdentificationResult
        ``std_error`` the cluster-robust sandwich; ``settings`` hold the method, the Gauss–Newton
        standard errors, the consistency check and the iterations.
    """
    from dataclasses import replace

    from .identify import (_check_horizon, check_replay_options, holdout_validation, identify, local_polynomial,
                           parameter_scales, replay_validation)
    from .replay import read_log

    t_start = time.perf_counter()
    src = source if source is not None else "<log>"
    if int(segment) != segment or segment < 1:
        raise InputError(f"must be an integer ≥ 1, got {segment}", key="--segment")
    if not (np.isfinite(max_step) and max_step > 0):
        raise InputError(f"must be a positive number of seconds, got {max_step}", key="--max-step")
    replay_horizon, replay_reset_every, replay_max_step = check_replay_options(replay_horizon, replay_reset_every,
                                                                               replay_max_step)
    try:  # the replay's horizon against the log's length, before any work (a bad log: the initialiser says so)
        _check_horizon(read_log((list(log_columns), np.asarray(log_data, dtype=float)), model.params, inputs), replay,
                       replay_horizon, src)
    except InputError as exc:
        if exc.key == "--replay-horizon":
            raise
    # the initialiser is not replayed on its own: its θ is replayed below beside the output-error one
    ee = initial if initial is not None else identify(log_columns, log_data, model, holdout=holdout, inputs=inputs,
                                                      excitation_threshold=excitation_threshold,
                                                      source=source, replay=False, **equation_error_options)
    log = read_log((list(log_columns), np.asarray(log_data, dtype=float)), model.params, inputs)
    t, tau_rows = log.t, log.tau
    t_split = t[0] + (1.0 - holdout) * (t[-1] - t[0])
    k_split = int(np.searchsorted(t, t_split))
    dt = np.diff(t[: k_split + 1])
    dt_med = float(np.median(dt))
    if dt.max() > 20 * dt_med:
        k = int(np.argmax(dt))
        raise InputError(f"a gap of {dt[k]:.6g} s before this row is more than 20 median intervals; split the log "
                         "at the gap", src, f"row {k + 3}")
    n_sub = max(1, int(math.ceil(dt.max() / max_step * (1 - 1e-9))))
    obs = [j for j, s in enumerate(STATE_NAMES) if s in log.logged]
    names_obs = [STATE_NAMES[j] for j in obs]
    Y = np.column_stack([np.asarray(log.logged[s], float) for s in names_obs])
    for c, s in enumerate(names_obs):
        if s in _ANGLES:
            Y[:, c] = np.unwrap(Y[:, c])
    Yf = Y[: k_split + 1]
    angle_cols = [s in _ANGLES for s in names_obs]

    # ---- initial node states: the logged states, unlogged ν from J⁻¹ η̇ (the smoothed logged η: x, y, z,
    # ψ are required), unlogged φ, θ as 0 — then, below, the tracking simulation for the unlogged ones
    X0 = np.zeros((k_split + 1, 12))
    for c, j in enumerate(obs):
        X0[:, j] = Yf[:, c]
    missing_nu = [i for i, s in enumerate(NU_NAMES) if s not in log.logged]
    # η̇ from the equation-error fit's smoother (a local polynomial over its window, at the samples): a
    # plain finite difference of 1 cm position noise at 20 Hz is ≈ 0.14 m/s of velocity noise
    eta_d = None
    if len(obs) < 12:
        n_fit_rows = k_split + 1
        n_pts = int(min(max(ee.settings.get("window_samples", 10), 4), n_fit_rows))
        order = int(min(ee.settings.get("polyorder", 3), n_pts - 2))
        first = np.clip(np.arange(n_fit_rows) - n_pts // 2, 0, n_fit_rows - n_pts)
        eta_d = local_polynomial(t[:n_fit_rows], X0[:, :6], t[:n_fit_rows], first, n_pts, order, 1)[1]
    if missing_nu:
        Jinv = np.array(model.J_inverse.map(X0.shape[0])(X0[:, 3:6].T)).reshape(6, -1, 6)
        nu_from_eta = np.einsum("ikj,kj->ki", Jinv, eta_d)
        for i in missing_nu:
            X0[:, 6 + i] = nu_from_eta[:, i]
    scale = parameter_scales(model)
    stage = StageSensitivity(model, compiled=compiled)
    theta0 = np.asarray(ee.theta, float)
    sigma_noise = noise_estimate(Yf)
    span = np.ptp(Yf, axis=0)
    floor = 1e-9 * np.where(span > 0, span, 1.0)
    sigma = np.maximum(sigma_noise, floor)

    def problem(free_mask, theta_fixed):
        return _Problem(model, t[: k_split + 1], tau_rows[: k_split + 1], Yf, obs, angle_cols, n_sub, segment, stage,
                        free_mask, scale, theta_fixed)

    # ---- which parameters: the equation-error subset, then the output-error Fisher information of all
    # θ at the start (weights from the noise estimate) with the same greedy rule and threshold
    everything = problem(np.ones(model.n_theta, bool), theta0)
    S = X0[everything.sample_index[:, 0]].copy()
    unlogged = [s for s in STATE_NAMES if s not in names_obs]
    if unlogged:
        # the unlogged states (φ, θ, p, q, v, w of the sea-trial log) start at 0 / J(0)⁻¹η̇ above: far from
        # the truth when roll and pitch move, and θ then fits a local minimum (K_cd_2 14× off on the 40 s
        # test log). They start instead from the initial model driven by the log's inputs, re-joined to
        # the log at every node (:func:`tracking_simulation`)
        S = tracking_simulation(model, everything, theta0, S, names_obs, eta_d[everything.sample_index[:, 0]])
    ev_all = everything.evaluate(S, theta0 / scale, 1.0 / sigma)
    ev_all["S"] = S
    F_all = _reduced_information(everything, ev_all)
    free, reasons = _select(F_all, tuple(model.theta_names), excitation_threshold)
    del ev_all, everything
    prob = problem(free, theta0)
    vt = theta0[free] / scale[free]
    history = []
    passes = []
    for pass_no in (1, 2):
        W = 1.0 / sigma
        S, vt, ev, hist, converged = _solve(prob, S, vt, W, max_iter, tol,
                                            (lambda rec, p=pass_no: progress({**rec, "pass": p})) if progress else None)
        history += [{**h, "pass": pass_no} for h in hist]
        ok = prob.res_ok
        e = ev["r"][ok] / W[None, :]  # unweighted residuals (n_res, n_y)
        rms = np.sqrt(np.mean(e ** 2, axis=0))
        passes.append({"pass": pass_no, "converged": bool(converged), "iterations": len(hist),
                       "sigma": {s: float(v) for s, v in zip(names_obs, sigma)}})
        if pass_no == 1:
            sigma = np.maximum(rms, floor)

    # ---- uncertainty -----------------------------------------------------------------------------
    p = vt.size
    step = _kkt_solve(prob, ev, 0.0)
    Finv = np.linalg.inv(step["F"])
    Zt = Finv  # θ-rows of KKT⁻¹ E_θ
    Zs = -np.einsum("kap,pq->kaq", step["X_s"], Finv)  # node-state rows: −Inner⁻¹ B F⁻¹
    m_res = prob.m
    n_eff = p + 12  # node states minus the continuity constraints leave one free initial state
    W = 1.0 / sigma
    r_ok = ev["r"][prob.res_ok]
    s2 = float(np.sum(r_ok ** 2)) / max(m_res - n_eff, 1)
    cov_gn = s2 * Zt
    # scores per segment: u_i = Z_sᵀ g_s,i + Z_θᵀ g_θ,i; clusters of whole segments
    u_seg = np.einsum("kap,ka->kp", Zs, ev["g_s"]) + ev["g_t"] @ Zt
    tau_int = correlation_time(r_ok, r_ok.shape[1], 200)
    n_per = max(1, int(math.ceil(max(10.0 * tau_int, 1.0) / prob.L)))
    n_cl = int(math.ceil(prob.Ns / n_per))
    u_cl = np.add.reduceat(u_seg, np.arange(0, prob.Ns, n_per), axis=0)
    corr = (n_cl / max(n_cl - 1, 1)) * ((m_res - 1) / max(m_res - n_eff, 1))
    cov_s = corr * (u_cl.T @ u_cl)
    se_s = np.sqrt(np.maximum(np.diag(cov_s), 0.0)) * scale[free]
    se_gn = np.sqrt(np.maximum(np.diag(cov_gn), 0.0)) * scale[free]

    theta = prob.theta(vt)
    std_error = np.full(model.n_theta, np.nan)
    std_error[free] = se_s
    std_gn = np.full(model.n_theta, np.nan)
    std_gn[free] = se_gn
    theta_nom = np.asarray(model.theta_nominal, float)
    reasons = tuple(reasons)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_change = np.where(theta_nom != 0, (theta - theta_nom) / np.abs(theta_nom), np.nan)

    # ---- consistency: residual RMS over the model-free noise estimate, whiteness --------------------
    e = r_ok / W[None, :]
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    lag1 = []
    for c in range(e.shape[1]):
        v = e[:, c] - e[:, c].mean()
        d = float(v @ v)
        lag1.append(float(v[:-1] @ v[1:]) / d if d > 0 else math.nan)
    ratio = rms / np.maximum(sigma_noise, 1e-300)
    consistent = bool(np.all((ratio > 0.8) & (ratio < 1.25)) and np.all(np.abs(lag1) < 0.2))
    consistency = {
        "definition": "per logged state: residual_rms / noise_estimate (noise from the log's fourth differences, "
                      "sqrt(var(diff4)/70)); lag1 = lag-one autocorrelation of the residuals; consistent when "
                      "every ratio is in (0.8, 1.25) and every |lag1| < 0.2",
        "residual_rms": {s: float(v) for s, v in zip(names_obs, rms)},
        "noise_estimate": {s: float(v) for s, v in zip(names_obs, sigma_noise)},
        "ratio": {s: float(v) for s, v in zip(names_obs, ratio)},
        "lag1_autocorrelation": {s: v for s, v in zip(names_obs, lag1)},
        "residual_correlation_time_samples": tau_int,
        "consistent": consistent,
    }

    # ---- hold-out from the model's own state at the split ----------------------------------------------
    x_split = ev["X_end"][-1]
    hold = holdout_validation(model, log, theta, k_split, x_split, src, max_step=min(max_step, 0.02))
    replayed = {}
    if replay:
        full = not unlogged
        replayed = replay_validation(model, log_columns, log_data,
                                     {"identified": theta, "equation_error": np.asarray(ee.theta, float),
                                      "nominal": np.asarray(model.theta_nominal, float)},
                                     x0=None if full else S[0], inputs=inputs, horizon=replay_horizon,
                                     reset_every=replay_reset_every, max_step=replay_max_step, source=src)
        replayed["settings"]["x0_source"] = ("the log's first row" if full else
                                             "the output-error fit's node state at the first row")

    settings = {k: ee.settings[k] for k in ("log", "model", "form", "input", "holdout", "t_split_s")
                if k in ee.settings}
    settings.update({
        "method": "output-error",
        "std_error_is_lower_bound": False,
        "estimator": "multiple shooting, Gauss-Newton SQP (sparse KKT, LM damping, l1 merit line search)",
        "integrator": f"RK4 of dynamics_theta, {n_sub} substep(s) per interval, tau zero-order hold",
        "segment_samples": int(segment),
        "n_segments": int(prob.Ns),
        "n_residuals": int(m_res),
        "fitted_states": names_obs,
        "initialiser": "equation-error estimate",
        "unlogged_states": unlogged,
        "unlogged_initial_states": ("tracking simulation of the equation-error model: each shooting segment "
                                    "integrated with the logged inputs from the logged states at its node and the "
                                    "previous segment's end for the unlogged ones" if unlogged else None),
        "excitation": "greedy on the output-error Fisher information of all theta at the initial point (node states "
                      "eliminated): fix the parameter with the largest relative Cramer-Rao standard error while it "
                      "exceeds the threshold",
        "excitation_threshold": float(excitation_threshold),
        "equation_error_not_excited": [n for n, e in zip(model.theta_names, ee.excited) if not e],
        "equation_error_theta": {n: float(v) for n, v in zip(model.theta_names, ee.theta)},
        "equation_error_settings": dict(ee.settings),
        "weights": "1/sigma per logged state: pass 1 the model-free noise estimate, pass 2 the residual RMS",
        "passes": passes,
        "iterations": history,
        "converged": bool(passes[-1]["converged"]),
        "standard_errors": "cluster-robust sandwich sum_b u_b u_b^T, u_b = Z^T J_b^T r_b over clusters of whole "
                           "segments >= 10 residual correlation times (Z: theta columns of the inverse KKT matrix)",
        "cluster_segments": int(n_per),
        "n_clusters": int(n_cl),
        "std_error_gauss_newton": {n: float(v) for n, v, f in zip(model.theta_names, std_gn, free) if f},
        "consistency": consistency,
        "wall_time_s": time.perf_counter() - t_start,
        "holdout_diverged_at_s": hold["diverged_at"],
        "holdout_simulation": "RK4 of dynamics_theta from the fitted model state at the split",
    })
    return replace(ee, theta=theta, std_error=std_error, relative_change=rel_change, excited=free.copy(), reasons=reasons,
                   holdout_nrmse=hold["nrmse"], X_holdout=hold["X"], settings=settings, replay=replayed)
