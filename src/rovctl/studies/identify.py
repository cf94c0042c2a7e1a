"""Identification of θ from a log by regularised least squares on the model's regressor (issue #5 item 5).

The model is linear in θ (``VesselModel.regressor``, thesis (3.4)): τ = Φ(η, ν, ν̇) θ. Given a log
of τ (or thruster rpm) and states, :func:`identify` estimates θ as follows.

1. Log. Read and validated by :func:`rovctl.studies.replay.read_log` (columns ``t``, ``tau_X … tau_N`` or
   ``rpm_<thruster>`` mapped by ``thrusters.rpm_to_force`` and τ = T u, thesis (5.1); states
   ``x … r``, all or some). τ of row k is held over [t_k, t_{k+1}) (zero-order hold, as rovctl's
   closed loop and plant log it), so the regression is written at the interval midpoints
   t_{k+½}, where τ is exactly τ_k.
2. States and accelerations at the midpoints: a local polynomial least-squares fit (a
   Savitzky–Golay filter evaluated between two samples; the fit uses the actual sample times, so
   uneven sampling is handled) of order ``polyorder`` over the 2m samples nearest the midpoint,
   2m·Δt ≈ ``window`` s. Its value and derivatives give η, ν and ν̇. ψ is unwrapped first.
   A ν component that is not logged comes from the differentiated η, ν = J(Θ)⁻¹ η̇, and its
   ν̇ from ``VesselModel.body_acceleration`` (ν̇ = J⁻¹(η̈ − J̇ν)). Roll and pitch that are not
   logged are taken as 0 (the thesis assumes them passively stable, §5.1.2) and the K and M
   equations are then left out of the fit. x, y, z and ψ are required.
3. Weighted least squares on the stacked rows of Φ, in bounded memory: the log is processed in
   chunks of midpoints; per DOF equation the R factor of [Φ_d s | τ_d] is accumulated by QR of the
   stacked blocks, and the weighted problem's R (for any per-DOF weights) is the QR of the stacked
   R_d / σ_d. Only the 18 numbers (η, ν, ν̇) of each midpoint are kept, and Φ is rebuilt chunk by
   chunk for the residuals, so a 10⁶-row log needs ≈ 0.8 GB, not the 2.4 GB of its Φ (the same
   numbers as one block, to rounding). A gap longer than the smoothing window is refused.
   Weights: each DOF equation is weighted by 1/σ_d, its
   residual standard deviation (a first pass weights by the force scale of the DOF; σ_d is then
   re-estimated, floored at 10⁻³ of the force scale), and each parameter is scaled by its
   reference size s_j = |θ_nom,j| (or, for a nominal 0, the mean |θ_nom| of the non-zero
   parameters of its group), so the unknowns ϑ_j = θ_j / s_j are relative.
4. Excitation, judged by the Fisher information A_fᵀA_f / σ̂² of the free parameters (A the
   weighted, scaled Φ): the relative Cramér–Rao standard error of each free parameter is
   σ̂ √[(A_fᵀA_f)⁺]_jj, with singular values below 10⁻¹² of the largest counted as zero, i.e. an
   infinite error for a parameter in the unexcited subspace. Greedily, the parameter with the
   largest relative error is fixed at its nominal value while that error exceeds
   ``excitation_threshold``; the reason is recorded (a zero column of Φ, or the parameter it is
   most collinear with). Fixed parameters are reported ``excited: false`` and keep the nominal
   value — they are not invented.
5. Estimate (ridge towards the nominal θ from the model file, on the excited parameters):

       ϑ̂ = argmin ‖A_f ϑ − b‖² + λ n ‖ϑ − ϑ_nom‖²,  b = W τ − A_fixed ϑ_nom,fixed

   with λ = ``regularisation`` (per row, so independent of the log length; a 100 % change of a
   parameter costs as much as λ of a residual at the noise level per row). Standard errors:
   σ̂² (A_fᵀA_f + λ n I)⁻¹ scaled back by s_j, where σ̂² is the residual variance times the
   residuals' integrated autocorrelation time (the smoothing window correlates neighbouring
   rows, so the white-noise formula alone would understate the errors several-fold). The same
   σ̂² enters the Cramér–Rao errors of step 4. These are the statistical errors only, and so
   LOWER BOUNDS (identification.json says so, ``std_error_is_lower_bound``): the bias of the
   smoothed derivatives and of a noisy regressor (errors in variables) is not in them; on 30
   seeded noisy logs only ~65 % of the errors lie within two of them
   (scripts/identification_coverage.py). :mod:`rovctl.studies.output_error` has error bars that cover.
6. Hold-out: the last ``holdout`` fraction of the log is not used in the fit. The identified model
   (``dynamics_theta`` at θ̂) is simulated freely over it with RK4 (``rk4_step_variable``,
   substeps ≤ ``max_step``) from the smoothed state at its first sample, and compared with the
   logged states: NRMSE = RMS(simulated − logged) / (max − min of the logged state), the
   definition of ``rovctl.studies.replay``; angle errors are wrapped to (−π, π].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..vessel.integrators import rk4_step_variable
from ..vessel.params import ETA_NAMES, NU_NAMES, STATE_NAMES, TAU_NAMES, parse_vessel
from ..vessel.model import wrap_angle

__all__ = [
    "IdentificationResult",
    "identify",
    "identified_vessel_document",
    "vessel_document",
    "write_identification",
    "identification_header",
    "local_polynomial",
    "parameter_scales",
    "holdout_validation",
    "replay_validation",
    "check_replay_options",
    "REPLAY_SUBSTEPS",
]

_ANGLES = ("phi", "theta", "psi")
_REQUIRED = ("x", "y", "z", "psi")
#: floor of the per-DOF residual σ relative to the DOF's force scale
_SIGMA_FLOOR = 1e-3
_SV_FLOOR = 1e-12
#: largest |value| of a smoothed state, a regressor entry or a force that the regression accepts:
#: its squares and the sums of the normal equations must stay far from overflow (10³⁰⁸)
_HUGE = 1e100


# --------------------------------------------------------------------------------------------
# smoothing


def local_polynomial(t, Y, centre_times, first_index, n_points, order, n_derivs=2):
    """Local polynomial least-squares fits (Savitzky–Golay) evaluated at given times.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, s, increasing.
    Y : ndarray, shape (n, c)
        Samples.
    centre_times : ndarray, shape (N,)
        Where to evaluate.
    first_index : ndarray of int, shape (N,)
        Index of the first sample of each fit window; the window is ``n_points`` samples.
    n_points : int
        Samples per window (> ``order``).
    order : int
        Polynomial order.
    n_derivs : int
        Highest derivative returned.

    Returns
    -------
    list of ndarray, each (N, c)
        Value, first derivative, …, up to ``n_derivs`` (units of Y per s^k).
    """
    idx = first_index[:, None] + np.arange(n_points)[None, :]
    h = float(np.median(np.diff(t)))
    tau = (t[idx] - centre_times[:, None]) / h  # (N, n_points), dimensionless for conditioning
    V = tau[:, :, None] ** np.arange(order + 1)[None, None, :]
    coef = np.linalg.pinv(V) @ Y[idx]  # (N, order+1, c)
    out = []
    for d in range(n_derivs + 1):
        out.append(coef[:, d, :] * math.factorial(d) / h**d if d <= order else np.zeros_like(coef[:, 0, :]))
    return out


# --------------------------------------------------------------------------------------------
# result


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` returns.

    Attributes
    ----------
    names : tuple of str
        θ names (``model.theta_names``).
    theta : ndarray (nθ,)
        Identified θ (nominal where not excited).
    theta_nominal : ndarray (nθ,)
    std_error : ndarray (nθ,)
        Standard errors of the excited parameters; NaN for the fixed ones.
    excited : ndarray of bool (nθ,)
    reasons : tuple of str
        Why a parameter is not excited ("" for excited ones).
    relative_change : ndarray (nθ,)
        (θ̂ − θ_nom)/|θ_nom|; NaN where θ_nom = 0.
    holdout_nrmse : dict str -> float
        Per logged state, NRMSE of the free simulation over the hold-out (module docstring).
    t_holdout : ndarray (n_h,)
        Times of the hold-out samples, s.
    X_holdout : ndarray (n_h, 12)
        Free simulation of the identified model over the hold-out.
    logged_holdout : ndarray (n_h, 12)
        Logged states over the hold-out (NaN where a state was not logged).
    settings : dict
        The method and its settings (written to identification.json).
    replay : dict
        The log replayed through ``rovctl replay``'s machinery at the identified and the nominal θ
        (:func:`replay_validation`); empty when not asked.
    """

    names: tuple
    theta: np.ndarray
    theta_nominal: np.ndarray
    std_error: np.ndarray
    excited: np.ndarray
    reasons: tuple
    relative_change: np.ndarray
    holdout_nrmse: dict
    t_holdout: np.ndarray
    X_holdout: np.ndarray
    logged_holdout: np.ndarray
    settings: dict = field(default_factory=dict)
    replay: dict = field(default_factory=dict)

    def parameters(self) -> dict:
        """{name: {estimate, std_error, relative_change, excited, nominal, reason}}."""
        out = {}
        for j, n in enumerate(self.names):
            out[n] = {
                "estimate": float(self.theta[j]),
                "std_error": float(self.std_error[j]),
                "relative_change": float(self.relative_change[j]),
                "excited": bool(self.excited[j]),
                "nominal": float(self.theta_nominal[j]),
            }
            if not self.excited[j]:
                out[n]["reason"] = self.reasons[j]
        return out

    def to_dict(self) -> dict:
        """The content of identification.json (NaN becomes null when written)."""
        return {
            "parameters": self.parameters(),
            "holdout_nrmse": dict(self.holdout_nrmse),
            "not_excited": [n for n, e in zip(self.names, self.excited) if not e],
            "method": dict(self.settings),
            **({"replay": dict(self.replay)} if self.replay else {}),
        }

    def plot(self, path, title: str = "") -> Path:
        """Predicted over logged motion on the hold-out part (PNG, written atomically)."""
        from ..plotting import literal, plot_dof_panels

        return plot_dof_panels(
            self.t_holdout,
            {"identified model, free simulation": self.X_holdout, "logged": self.logged_holdout},
            path,
            literal(title) if title else "identification: hold-out",  # a user's title, shown literally
        )


# --------------------------------------------------------------------------------------------
# the estimator


def parameter_scales(model) -> np.ndarray:
    """Reference size s_j of each θ entry: |θ_nom,j|, or for a nominal 0 the mean |θ_nom| of the
    non-zero parameters of its group (M, D_l, D_q, K_cd, restoring, w); shape (nθ,)."""
    th = np.abs(np.asarray(model.theta_nominal, float))
    ref = th.copy()
    for names in model.theta_groups().values():
        idx = [model.theta_index(n) for n in names]
        nz = th[idx][th[idx] > 0]
        fill = float(nz.mean()) if nz.size else 1.0
        for j in idx:
            if ref[j] == 0:
                ref[j] = fill
    return ref


def _floored_pinv_diag(R):
    """diag[(RᵀR)⁺] with singular values below 10⁻¹² σ_max counted as zero, i.e. an infinite
    variance for any parameter with a component in that (unexcited) subspace."""
    n = R.shape[1]
    if n == 0:
        return np.zeros(0)
    _, S, Vt = np.linalg.svd(R, full_matrices=False)
    if S[0] == 0:
        return np.full(n, np.inf)
    small = S < _SV_FLOOR * S[0]
    V = Vt.T
    diag = (V[:, ~small] ** 2 / S[~small][None, :] ** 2).sum(axis=1)
    in_null = np.any(np.abs(V[:, small]) > 1e-9, axis=1) if small.any() else np.zeros(n, dtype=bool)
    return np.where(in_null, np.inf, diag)


def correlation_time(res, n_dof, max_lag):
    """Integrated autocorrelation time of the residuals, in samples (1 for white residuals); the
    equation-error fit's (here) and the output-error fit's (:mod:`rovctl.studies.output_error`).

    τ_int = 1 + 2 Σ_k ρ(k) per DOF equation, summed while ρ(k) > 0 up to ``max_lag`` (the initial
    positive sequence, Geyer 1992), averaged over the DOFs. Smoothing correlates the residuals
    over the window, so the white-noise covariance σ²(AᵀA)⁻¹ has to be inflated by τ_int.
    """
    R = res.reshape(-1, n_dof)
    n = R.shape[0]
    taus = []
    for d in range(n_dof):
        r = R[:, d] - R[:, d].mean()
        c0 = float(r @ r)
        if c0 <= 0:
            taus.append(1.0)
            continue
        tau = 1.0
        for k in range(1, min(max_lag, n - 1) + 1):
            rho = float(r[:-k] @ r[k:]) / c0
            if rho <= 0:
                break
            tau += 2.0 * rho
        taus.append(tau)
    return float(np.mean(taus))


def most_correlated(G, norms, idx, worst):
    """The free parameter most correlated with ``idx[worst]`` under the information (Gram) matrix ``G``:
    (its index into θ, the cosine G_jk / (‖j‖ ‖k‖)), ``norms`` = √diag G. Both excitation selections (equation
    and output error) name it in the reason a parameter is fixed."""
    j = idx[worst]
    cos = G[idx, j] / (norms[idx] * norms[j] + 1e-300)
    cos[worst] = 0.0
    k = int(np.argmax(np.abs(cos)))
    return int(idx[k]), float(cos[k])


def _fit(R_aug, residuals, n_rows, theta_nom_s, lam, threshold, names, n_dof, max_lag):
    """Greedy excitation selection and ridge estimate in scaled coordinates (module docstring).

    ``R_aug`` is the R factor of the stacked, weighted [A | b] ((nθ+1) × (nθ+1)): A = Q R with
    R = R_aug[:nθ, :nθ] and Qᵀb = R_aug[:nθ, nθ], so every subset's Fisher information and the
    ridge's normal equations come from it; ``residuals(est)`` returns b − A est (one pass over the
    log), which the residual variance and its correlation time need.
    """
    n_par = R_aug.shape[1] - 1
    R = R_aug[:n_par, :n_par]
    Atb = R.T @ R_aug[:n_par, n_par]
    free = np.ones(n_par, dtype=bool)
    reasons = [""] * n_par
    col_norm = np.linalg.norm(R, axis=0)
    zero_tol = 1e-9 * (col_norm.max() if col_norm.size else 1.0)
    gram = R.T @ R
    # Aᵀ(b − A ϑ_nom): the right-hand side of the ridge step towards the nominal θ, for every subset
    g_all = Atb - gram @ theta_nom_s
    while True:
        idx = np.flatnonzero(free)
        G = gram[np.ix_(idx, idx)] + lam * n_rows * np.eye(idx.size)
        est = theta_nom_s.copy()
        est[idx] += np.linalg.solve(G, g_all[idx])
        res = residuals(est)
        dof = max(n_rows - idx.size, 1)
        tau_int = correlation_time(res, n_dof, max_lag)
        sigma2 = float(res @ res) / dof * tau_int  # effective variance of correlated residuals
        rel = np.sqrt(sigma2 * _floored_pinv_diag(R[:, idx]))
        # ties (e.g. two infinite errors) fix the later parameter first: w before the restoring
        # terms, K_cd before D, so the physical parameter is the one kept
        worst = int(rel.size - 1 - np.argmax(rel[::-1])) if idx.size else -1
        if idx.size == 0 or not rel[worst] > threshold:
            break
        j = idx[worst]
        k, cos = most_correlated(gram, col_norm, idx, worst)
        if col_norm[j] <= zero_tol:
            reasons[j] = "its column of Φ is zero over the log (the log does not move what it multiplies)"
        elif not np.isfinite(rel[worst]):
            reasons[j] = (f"its column of Φ is a combination of the others (most collinear with "
                          f"{names[k]}, cosine {cos:+.4f}): not separable in this log")
        else:
            reasons[j] = (f"relative standard error {rel[worst]:.3g} > {threshold:g} from the Fisher "
                          f"information (most collinear with {names[k]}, cosine {cos:+.4f})")
        free[j] = False
    cov = sigma2 * np.linalg.inv(G)
    se = np.full(n_par, np.nan)
    se[idx] = np.sqrt(np.diag(cov))
    return est, free, se, reasons, res, tau_int


class _RegressorRows:
    """Φ(η, ν, ν̇) of many points, shape (N, 6, nθ), evaluated ``chunk`` points per call.

    The mapped Function is compiled once (:func:`rovctl.vessel.codegen.cached_native`): converting
    CasADi's output matrix to numpy costs ~100 µs per point, the compiled call ~1 µs. Without a C
    compiler the CasADi call is used (same numbers, slower).
    """

    def __init__(self, model, chunk: int):
        import hashlib

        self.model, self.chunk, self.n_theta = model, int(chunk), model.n_theta
        self._native = None
        try:
            from ..vessel.codegen import cached_native

            digest = hashlib.sha256(model.regressor.serialize().encode()).hexdigest()
            self._native = cached_native("rovctl_regressor_map", {"regressor": digest, "chunk": self.chunk},
                                         lambda: model.regressor.map(self.chunk))
        except (RuntimeError, OSError):  # no compiler: fall back to CasADi's own evaluation
            self._native = None

    def __call__(self, z):
        N = z.shape[0]
        if self._native is None:
            out = np.array(self.model.regressor.map(N)(z[:, :6].T, z[:, 6:12].T, z[:, 12:].T))
            return out.reshape(6, N, self.n_theta).transpose(1, 0, 2)
        zc = np.zeros((self.chunk, 18))
        zc[:N] = z  # a short last chunk is padded (Φ(0) is finite) and cut
        out = self._native(zc[:, :6].T, zc[:, 6:12].T, zc[:, 12:].T)
        return np.array(out).reshape(6, self.chunk, self.n_theta)[:, :N].transpose(1, 0, 2)


def identify(log_columns: Sequence[str], log_data, model, holdout: float = 0.2, regularisation: float = 1e-6,
             window: float = 1.0, polyorder: int = 3, excitation_threshold: float = 0.05,
             max_step: float = 0.02, inputs: str = "auto", source=None,
             chunk_rows: int = 4096, replay: bool = False, replay_horizon: float | None = 1.0,
             replay_reset_every: float | None = 10.0, replay_max_step: float = 0.01) -> IdentificationResult:
    """Estimate θ of ``model`` from a log (method in the module docstring).

    Parameters
    ----------
    log_columns : sequence of str
        Column names of the log.
    log_data : array_like, shape (n_rows, n_columns)
    model : VesselModel
        Gives the regressor Φ, the nominal θ (the ridge's target) and the thrusters for rpm logs.
    holdout : float
        Fraction of the log's duration, at its end, kept out of the fit for validation (0 < h ≤ 0.5).
    regularisation : float
        λ of the ridge towards the nominal θ (per row, on relative parameters), ≥ 0.
    window : float
        Length of the smoothing window, s (at least polyorder + 2 samples are used).
    polyorder : int
        Order of the local polynomial (2 … 6).
    excitation_threshold : float
        Largest relative Cramér–Rao standard error of a parameter that is still estimated.
    max_step : float
        Largest RK4 substep of the hold-out simulation, s.
    inputs : {"auto", "tau", "rpm"}
        Which input columns to use (see :func:`rovctl.studies.replay.read_log`).
    source : str, optional
        Name of the log in error messages.
    chunk_rows : int
        Midpoints per block of the regression (memory ∝ this and the log, never Φ of the whole
        log); the result does not depend on it beyond rounding.
    replay : bool
        Also replay the whole log at the identified and at the nominal θ (:func:`replay_validation`,
        ``rovctl replay``'s machinery) into ``IdentificationResult.replay`` (the CLI does by default; off
        here so that studies calling this many times do not pay for it).
    replay_horizon, replay_reset_every : float or None
        The replay's k-step-ahead horizon and re-initialisation period, s (None or 0: not made).
    replay_max_step : float
        The replay's largest RK4 substep, s.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    InputError
        Naming the log and the row or column: a missing column, a NaN, a non-increasing t, too few
        rows for the window; or a bad setting.
    """
    from .replay import read_log

    src = source if source is not None else "<log>"
    if not (0 < float(holdout) <= 0.5):
        raise InputError(f"must be in (0, 0.5], got {holdout}", key="--holdout")
    if not (np.isfinite(regularisation) and regularisation >= 0):
        raise InputError(f"must be a number ≥ 0, got {regularisation}", key="--regularisation")
    if not (np.isfinite(window) and window > 0):
        raise InputError(f"must be positive, got {window}", key="--window")
    if int(polyorder) != polyorder or not 2 <= polyorder <= 6:
        raise InputError(f"must be an integer 2 … 6, got {polyorder}", key="--polyorder")
    if not excitation_threshold > 0:
        raise InputError(f"must be positive, got {excitation_threshold}", key="--excitation-threshold")
    replay_horizon, replay_reset_every, replay_max_step = check_replay_options(replay_horizon, replay_reset_every,
                                                                               replay_max_step)
    try:
        log = read_log((list(log_columns), np.asarray(log_data, dtype=float)), model.params, inputs)
    except InputError as exc:
        raise InputError(exc.reason, src, exc.key) from None
    _check_horizon(log, replay, replay_horizon, src)
    for s in _REQUIRED:
        if s not in log.logged:
            raise InputError("missing column (identification needs x, y, z and psi; other states are "
                             "optional)", src, f"column {s!r}")
    t, tau_rows = log.t, log.tau
    n = t.size
    dt_med = float(np.median(np.diff(t)))
    span = float(t[-1] - t[0])
    if not (math.isfinite(window) and window <= span / 4):
        raise InputError(f"the smoothing window {window:g} s must be at most a quarter of the log's {span:g} s",
                         src, "--window")
    m = max(int(round(window / (2 * dt_med))), (polyorder + 2) // 2 + 1)
    n_points = 2 * m
    if n < 4 * n_points + 2:
        raise InputError(f"has {n} rows; the {window:g} s smoothing window needs at least {4 * n_points + 2}",
                         src, "rows")
    # a gap longer than the smoothing window leaves the windows around it with samples on its two
    # far sides only: the fitted derivatives there are not the vehicle's, so such a log is refused
    span = max(float(window), n_points * dt_med)
    gaps = np.diff(t)
    if gaps.max() > span:
        k = int(np.argmax(gaps))
        raise InputError(f"a gap of {gaps[k]:.6g} s before this row is longer than the {span:.3g} s smoothing "
                         "window (accelerations across it are undefined); split the log at the gap",
                         src, f"row {k + 3}")

    # ---- logged states, ψ (and φ, θ) unwrapped --------------------------------------------------
    eta_log = np.zeros((n, 6))
    for j, s in enumerate(ETA_NAMES):
        if s in log.logged:
            v = np.asarray(log.logged[s], float)
            eta_log[:, j] = np.unwrap(v) if s in _ANGLES else v
    level = "phi" not in log.logged or "theta" not in log.logged
    nu_logged = [s in log.logged for s in NU_NAMES]
    nu_log = np.column_stack([np.asarray(log.logged[s], float) if s in log.logged else np.zeros(n) for s in NU_NAMES])

    # ---- midpoints of the intervals whose window lies inside the log --------------------------
    k_mid = np.arange(m - 1, n - m)  # interval k: [t_k, t_k+1), window k−m+1 … k+m
    # ---- split: fit on windows inside the head, validate on the tail ----------------------------
    t_split = t[0] + (1.0 - holdout) * (t[-1] - t[0])
    k_split = int(np.searchsorted(t, t_split))
    n_fit = int(np.count_nonzero((k_mid + m) < k_split))  # the whole window before the hold-out starts
    if n_fit < 10:
        raise InputError("too short for the hold-out and the smoothing window", src, "rows")
    k_fit = k_mid[:n_fit]  # k_mid increases, so the fitted midpoints are its head
    dofs = [0, 1, 2, 5] if level else list(range(6))
    n_dof = len(dofs)
    names = tuple(model.theta_names)
    n_theta = model.n_theta
    theta_nom = np.asarray(model.theta_nominal, float)
    ref = parameter_scales(model)
    theta_nom_s = theta_nom / ref

    # ---- states and accelerations at the fitted midpoints, in chunks (memory ∝ chunk) -----------------
    # what the regression needs per midpoint is 18 numbers (η, ν, ν̇), not the 6 × nθ of Φ: Φ is
    # rebuilt chunk by chunk from them whenever it is needed, so memory never holds Φ of the log
    z = np.empty((n_fit, 18))
    chunk = int(np.clip(chunk_rows, 1, max(1, 500_000 // n_points)))
    nu_mask = np.array(nu_logged)[None, :]
    def not_finite(values, c0):
        """InputError naming the log row of the first midpoint whose row of ``values`` is not finite
        or beyond ±:data:`_HUGE` (absurdly large logged values overflow the fit, Φ's products or the
        squares of the normal equations; they are refused, not fitted)."""
        flat = values.reshape(values.shape[0], -1)
        bad = np.flatnonzero(~np.all(np.abs(flat) <= _HUGE, axis=1))  # NaN fails the comparison too
        if bad.size:
            row = int(k_fit[c0 + bad[0]]) + 2  # the file row of the interval's first sample (header is row 1)
            raise InputError("the smoothed states or the regressor Φ are not finite around this row (a logged "
                             "value too large for the model?)", src, f"row {row}")

    for c0 in range(0, n_fit, chunk):
        kc = k_fit[c0:c0 + chunk]
        tc = 0.5 * (t[kc] + t[kc + 1])
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below, with the row
            eta, eta_d, eta_dd = local_polynomial(t, eta_log, tc, kc - m + 1, n_points, polyorder, 2)
            nu_s, nu_sd = local_polynomial(t, nu_log, tc, kc - m + 1, n_points, polyorder, 1)
            N = tc.size
            Jinv = np.array(model.J_inverse.map(N)(eta[:, 3:6].T)).reshape(6, N, 6)  # (6, N·6) → [i, k, j]
            nu = np.where(nu_mask, nu_s, np.einsum("ikj,kj->ki", Jinv, eta_d))
            a_from_eta = np.array(model.body_acceleration.map(N)(eta.T, nu.T, eta_dd.T)).T
            z[c0:c0 + N] = np.column_stack([eta, nu, np.where(nu_mask, nu_sd, a_from_eta)])
        not_finite(z[c0:c0 + N], c0)
    tau_f = tau_rows[k_fit][:, dofs]
    not_finite(tau_f, 0)
    regressor = _RegressorRows(model, chunk)

    def rows(c0, c1):
        """A = Φ s (rows of the fitted DOFs, columns scaled), shape (c1 − c0, n_dof, nθ)."""
        with np.errstate(over="ignore", invalid="ignore"):
            A = regressor(z[c0:c1])[:, dofs, :] * ref[None, None, :]
        not_finite(A, c0)
        return A

    # ---- one pass: per DOF equation the R factor of [Φ_d s | τ_d] (a QR of stacked blocks, TSQR) -----
    # row weights 1/σ_d are per DOF, so the weighted problem's R for any σ is the QR of the stacked
    # R_d / σ_d: no second pass over the log is needed when the weights change
    R_dof = [np.zeros((0, n_theta + 1)) for _ in dofs]
    for c0 in range(0, n_fit, chunk):
        c1 = min(c0 + chunk, n_fit)
        Ac = rows(c0, c1)
        for i in range(n_dof):
            block = np.vstack([R_dof[i], np.column_stack([Ac[:, i, :], tau_f[c0:c1, i]])])
            with np.errstate(over="ignore", invalid="ignore"):
                R_dof[i] = np.linalg.qr(block, mode="r") if np.all(np.isfinite(block)) else block[:0]
            if not np.all(np.isfinite(R_dof[i])) or R_dof[i].shape[0] == 0 and block.shape[0]:
                raise InputError("the regression overflows (logged values or forces too large for the model)",
                                 src, f"rows {int(k_fit[c0]) + 2}-{int(k_fit[c1 - 1]) + 2}")
    e_nom = np.append(theta_nom_s, 0.0)
    e_tau = np.zeros(n_theta + 1)
    e_tau[-1] = 1.0
    # √(mean τ_d²) and √(mean (Φ_d θ_nom)²): ‖[Φ_d s | τ_d] v‖ = ‖R_d v‖ for any v
    scale_dof = np.maximum([np.linalg.norm(R @ e_tau) / np.sqrt(n_fit) for R in R_dof],
                           [np.linalg.norm(R @ e_nom) / np.sqrt(n_fit) for R in R_dof])
    scale_dof = np.where(scale_dof > 0, scale_dof, 1.0)

    def weighted_r(sigma_d):
        """R of the weighted, scaled [A | b] (n_fit·n_dof rows), from the per-DOF factors."""
        return np.linalg.qr(np.vstack([R / sd for R, sd in zip(R_dof, sigma_d)]), mode="r")

    def residuals(sigma_d):
        """est ↦ b − A est, ordered (midpoint, DOF) like the stacked rows; one pass over the log."""
        def res_of(est):
            out = np.empty((n_fit, n_dof))
            for c0 in range(0, n_fit, chunk):
                c1 = min(c0 + chunk, n_fit)
                out[c0:c1] = (tau_f[c0:c1] - np.einsum("kdj,j->kd", rows(c0, c1), est)) / sigma_d[None, :]
            return out.reshape(-1)
        return res_of

    # pass 1: weights from the force scale; pass 2: from the residual σ of each DOF
    n_rows = n_fit * n_dof
    max_lag = 4 * n_points
    est, free, se, reasons, res, _ = _fit(weighted_r(scale_dof), residuals(scale_dof), n_rows, theta_nom_s,
                                          regularisation, excitation_threshold, names, n_dof, max_lag)
    sigma_d = np.sqrt(np.mean((res.reshape(-1, n_dof) * scale_dof[None, :]) ** 2, axis=0))
    sigma_d = np.maximum(sigma_d, _SIGMA_FLOOR * scale_dof)
    est, free, se, reasons, res, tau_int = _fit(weighted_r(sigma_d), residuals(sigma_d), n_rows, theta_nom_s,
                                                regularisation, excitation_threshold, names, n_dof, max_lag)
    theta = est * ref
    theta[~free] = theta_nom[~free]
    std_error = se * ref
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_change = np.where(theta_nom != 0, (theta - theta_nom) / np.abs(theta_nom), np.nan)
    resid_std = np.sqrt(np.mean((res.reshape(-1, n_dof) * sigma_d[None, :]) ** 2, axis=0))
    z = res = None  # the log's states and residuals are not needed beyond here (the closures above hold z)

    # ---- hold-out: free simulation of the identified model -------------------------------------------
    ks = k_split

    def smoothed_state(k):
        """The state at row k from the local polynomial (unlogged ν from J⁻¹η̇, unlogged φ, θ as 0)."""
        lo = int(np.clip(k - m, 0, n - 2 * m - 1))
        x_s = local_polynomial(t, np.column_stack([eta_log, nu_log]), t[[k]], np.array([lo]), 2 * m + 1,
                               polyorder, 1)
        eta0, eta0_d = x_s[0][0, :6], x_s[1][0, :6]
        nu0 = np.where(np.array(nu_logged), x_s[0][0, 6:], np.array(model.J_inverse(eta0[3:6])) @ eta0_d)
        x0 = np.concatenate([eta0, nu0])
        if level:
            x0[[3, 4]] = 0.0
        return x0

    hold = holdout_validation(model, log, theta, ks, smoothed_state(ks), src, max_step)
    # ---- replay of the whole log at the identified and the nominal θ ---------------------------------------
    replayed = {}
    if replay:
        full = all(s in log.logged for s in STATE_NAMES)
        replayed = replay_validation(model, log_columns, log_data, {"identified": theta, "nominal": theta_nom},
                                     x0=None if full else smoothed_state(0), inputs=inputs, horizon=replay_horizon,
                                     reset_every=replay_reset_every, max_step=replay_max_step, source=src)
        replayed["settings"]["x0_source"] = ("the log's first row" if full else
                                             "the smoothed log at its first row (unlogged nu from J^-1 d(eta)/dt, "
                                             "unlogged phi, theta as 0)")
    t_h, X_h, L_h, nrmse, t_diverged = t[ks:], hold["X"], hold["logged"], hold["nrmse"], hold["diverged_at"]

    settings = {
        "log": str(src),
        "model": model.name,
        "form": model.form,
        "input": log.input_kind,
        "regression": "tau = Phi(eta, nu, nu_dot) theta at interval midpoints (tau zero-order hold)",
        "smoothing": f"local polynomial least squares (Savitzky-Golay) of order {polyorder} over "
                     f"{n_points} samples around each midpoint",
        "window_s": float(window),
        "window_samples": int(n_points),
        "polyorder": int(polyorder),
        "velocity_source": {s: ("logged, smoothed" if nu_logged[i] else "J(Theta)^-1 d(eta)/dt")
                            for i, s in enumerate(NU_NAMES)},
        "acceleration_source": {s: ("derivative of the smoothed log" if nu_logged[i]
                                    else "J^-1 (d2(eta)/dt2 - J_dot nu)") for i, s in enumerate(NU_NAMES)},
        "roll_pitch": ("not logged: taken as 0 and the K, M equations left out" if level else "logged"),
        "dof_equations": [TAU_NAMES[d] for d in dofs],
        "weights": "1/sigma per DOF equation (residual standard deviation after a first pass)",
        "residual_std": {TAU_NAMES[d]: float(v) for d, v in zip(dofs, resid_std)},
        "residual_correlation_time_samples": float(tau_int),
        "method": "equation-error",
        "standard_errors": "sigma^2 (A^T A + lambda n I)^-1 with sigma^2 the residual variance times the "
                           "residuals' integrated autocorrelation time",
        "std_error_is_lower_bound": True,
        "std_error_note": "statistical errors only, LOWER BOUNDS: the bias of the smoothed derivatives and of the "
                          "noisy regressor (errors in variables) is not in them; on 30 seeded noisy logs only ~65 % "
                          "of the errors are within 2 std_error (scripts/identification_coverage.py; "
                          "docs/identification.md). Use --method output-error for error bars that cover.",
        "parameter_scale": "theta_j / s_j, s_j = |nominal| or the mean |nominal| of its group",
        "regularisation": float(regularisation),
        "regularisation_form": "lambda * n_rows * ||(theta - theta_nominal) / s||^2",
        "excitation": "greedy: fix the parameter with the largest relative Cramer-Rao standard error "
                      "while it exceeds the threshold",
        "excitation_threshold": float(excitation_threshold),
        "holdout": float(holdout),
        "t_split_s": float(t[ks]),
        "n_fit_samples": int(n_fit),
        "holdout_simulation": f"RK4 of dynamics_theta, substeps <= {max_step:g} s, from the smoothed "
                              "state at the first hold-out sample",
        "nrmse": "rms(simulated - logged) / (max - min of logged) over the hold-out",
        "holdout_diverged_at_s": t_diverged,
    }
    for a in (theta, std_error, rel_change):
        a.setflags(write=False)
    return IdentificationResult(
        names=names,
        theta=theta,
        theta_nominal=theta_nom.copy(),
        std_error=std_error,
        excited=free.copy(),
        reasons=tuple(reasons),
        relative_change=rel_change,
        holdout_nrmse=nrmse,
        t_holdout=t_h.copy(),
        X_holdout=X_h,
        logged_holdout=L_h,
        settings=settings,
        replay=replayed,
    )



def holdout_validation(model, log, theta, k_split: int, x0, source, max_step: float = 0.02) -> dict:
    """Free simulation of ``dynamics_theta`` at ``theta`` over the log from row ``k_split`` (module
    docstring, step 6), from ``x0`` (12,).

    Returns
    -------
    dict
        ``X`` (n_h, 12) simulated, ``logged`` (n_h, 12) (NaN where not logged), ``nrmse`` per logged
        state, ``diverged_at`` (s, or None).
    """
    from .replay import simulate_zoh

    ks = int(k_split)
    t_h = log.t[ks:]
    step = rk4_step_variable(model.dynamics_theta)
    # bounded memory whatever the gaps; a gap needing too many substeps is an error naming its row
    X_h, _ = simulate_zoh(step, np.asarray(x0, float), t_h, log.tau[ks:], max_step, held=(np.asarray(theta, float),),
                          source=source, row_offset=ks + 2)
    L_h = log.logged_matrix()[ks:]
    nrmse = {}
    # a free simulation of an open-loop unstable model may diverge over a long hold-out: its NRMSE
    # is then NaN (null in the JSON) and the time it left the finite numbers is reported
    diverged = ~np.all(np.isfinite(X_h) & (np.abs(X_h) < 1e150), axis=1)
    t_diverged = float(t_h[np.argmax(diverged)]) if diverged.any() else None
    for j, s in enumerate(STATE_NAMES):
        if s not in log.logged:
            continue
        with np.errstate(over="ignore", invalid="ignore"):
            e = X_h[:, j] - L_h[:, j]
            if s in _ANGLES:
                e = wrap_angle(e)
            span = float(np.nanmax(L_h[:, j]) - np.nanmin(L_h[:, j]))
            rms = float(np.sqrt(np.mean(e**2))) if t_diverged is None else math.nan
        nrmse[s] = rms / span if span > 0 else math.nan
    return {"X": X_h, "logged": L_h, "nrmse": nrmse, "diverged_at": t_diverged}


#: RK4 substeps the k-step-ahead replay of one θ may take: the stride between predictions is the
#: smallest that keeps within it (every sample on a few-minute log at 20 Hz; every 36th on 1 h)
REPLAY_SUBSTEPS = 200_000


def check_replay_options(horizon, reset_every, max_step) -> tuple:
    """(horizon, reset_every, max_step) as floats (None or 0 switches a comparison off), checked before
    any work: an InputError naming the ``identify`` option otherwise."""
    out = []
    for value, key, optional in ((horizon, "--replay-horizon", True), (reset_every, "--replay-reset-every", True),
                                 (max_step, "--replay-max-step", False)):
        if value is None and optional:
            out.append(None)
            continue
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InputError(f"must be a number of seconds, got {value!r}", key=key) from None
        if optional and not (math.isfinite(v) and v >= 0):
            raise InputError(f"must be a number of seconds ≥ 0 (0 switches it off), got {value}", key=key)
        if not optional and not (math.isfinite(v) and v > 0):
            raise InputError(f"must be a positive number of seconds, got {value}", key=key)
        out.append(v if v > 0 else None)
    return tuple(out)


class _ModelAtTheta:
    """The model at a fixed θ as :func:`rovctl.studies.replay.replay_log` uses a vessel: ``params`` (the
    thrusters, for rpm logs), ``name``, ``form`` and ``dynamics(x, tau)`` = ``dynamics_theta(x, tau, θ)``
    — what ``rovctl replay LOG --model model.toml`` integrates for the identified model.toml."""

    def __init__(self, model, theta):
        import casadi as ca

        self.params, self.name, self.form = model.params, model.name, model.form
        x, tau = ca.SX.sym("x", 12), ca.SX.sym("tau", 6)
        self.dynamics = ca.Function("dynamics", [x, tau], [model.dynamics_theta(x, tau, ca.DM(np.asarray(theta, float)))],
                                    ["x", "tau"], ["xdot"])


def _check_horizon(log, replay, horizon, source):
    """The replay's k-step-ahead horizon must be shorter than the log (checked before the fit)."""
    span = float(log.t[-1] - log.t[0])
    if replay and horizon is not None and all(s in log.logged for s in STATE_NAMES) and horizon >= span:
        raise InputError(f"the replay horizon of {horizon:g} s is not shorter than the log ({span:.6g} s)", source,
                         "--replay-horizon")


def replay_validation(model, log_columns, log_data, thetas: Mapping[str, np.ndarray], x0=None, inputs: str = "auto",
                      horizon: float | None = 1.0, reset_every: float | None = 10.0, max_step: float = 0.01,
                      source=None) -> dict:
    """The whole log replayed back to back at each θ of ``thetas`` (:func:`rovctl.studies.replay.replay_log`,
    the machinery of ``rovctl replay``: inputs held between rows, RK4 substeps ≤ ``max_step``).

    Three comparisons per θ (``rovctl.studies.replay``'s module docstring): ``free_run`` from ``x0``;
    ``k_step_ahead`` (``horizon`` s from every stride-th logged sample, the stride keeping within
    :data:`REPLAY_SUBSTEPS`) and ``reset_every`` (re-initialised from the log every ``reset_every`` s).
    The last two start from logged states and so need all twelve logged; without them only the free run
    is made, from ``x0`` (the identification's estimate of the initial state). Per logged state,
    NRMSE = RMS(simulated − logged) / (max − min of the logged state over the whole log).

    Parameters
    ----------
    model : VesselModel
    log_columns, log_data
        The log.
    thetas : mapping label -> ndarray (nθ,)
        E.g. ``{"identified": θ̂, "nominal": θ_nom}``.
    x0 : ndarray (12,), optional
        Initial state of the free run; default (and required when a state is not logged) the first row.
    horizon, reset_every : float or None
        s; None switches the comparison off.
    max_step : float
        Largest RK4 substep, s.

    Returns
    -------
    dict
        ``definition``, ``settings`` (with the ``rovctl replay`` command that reproduces the
        identified model's figures), per label the three comparisons, and ``nrmse`` per label,
        comparison and logged state.
    """
    from .replay import DEFINITIONS, comparison_document, read_log, replay_log

    table = (list(log_columns), np.asarray(log_data, dtype=float))
    log = read_log(table, model.params, inputs)
    missing = [s for s in STATE_NAMES if s not in log.logged]
    note = None
    if missing and (horizon or reset_every):
        note = (f"k_step_ahead and reset_every re-initialise from the logged state; the log lacks "
                f"{', '.join(missing)}: free run only")
        horizon = reset_every = None
    span = float(log.t[-1] - log.t[0])
    if horizon is not None and horizon >= span:
        raise InputError(f"the horizon of {horizon:g} s is not shorter than the log ({span:.6g} s)",
                         source or log.source, "--replay-horizon")
    stride = None
    if horizon is not None:
        per = math.ceil(horizon / max_step * (1 - 1e-9)) + 1
        stride = max(1, math.ceil(log.t.size * per / REPLAY_SUBSTEPS))
    x_init = None if x0 is None else np.asarray(x0, float).ravel()
    if x_init is None and missing:
        raise InputError(f"no initial state for the replay: the log lacks {', '.join(missing)}", source or log.source,
                         f"column {missing[0]!r}")
    out = {"definition": {**DEFINITIONS,
                          "nrmse": "rms(simulated - logged) / (max(logged) - min(logged)) over the whole log: the "
                                   "range of the logged signal, not its standard deviation"}}
    nrmse = {}
    info = None
    for label, theta in thetas.items():
        with np.errstate(over="ignore", invalid="ignore"):
            res = replay_log(table, _ModelAtTheta(model, theta), x0=x_init, max_step=max_step, inputs=inputs,
                             horizon=horizon, reset_every=reset_every, stride=stride)
        doc = comparison_document(res)
        info = {k: doc[k] for k in ("model", "form", "input", "max_step_s", "rows", "rk4_substeps", "x0", "x0_from")}
        out[label] = {k: doc[k] for k in ("free_run", "k_step_ahead", "reset_every")}
        nrmse[label] = {k: ({s: v["nrmse"] for s, v in doc[k]["states"].items()} if doc[k] else None)
                        for k in ("free_run", "k_step_ahead", "reset_every")}
    command = ["rovctl replay", str(source or log.source), "--model DIR/model.toml", f"--max-step {max_step:g}"]
    if x_init is not None:
        command.append('--x0 "' + ",".join(repr(float(v)) for v in x_init) + '"')
    if horizon is not None:
        command += [f"--horizon {horizon:g}", f"--stride {stride}"]
    if reset_every is not None:
        command.append(f"--reset-every {reset_every:g}")
    out["settings"] = {**(info or {}), "horizon_s": horizon, "stride": stride, "reset_every_s": reset_every,
                       "note": note, "command": " ".join(command)}
    out["nrmse"] = nrmse
    return out


# --------------------------------------------------------------------------------------------
# writing the results


def vessel_document(path) -> dict:
    """The parsed vessel file with its ``extends`` chain resolved (the tables
    :func:`rovctl.vessel.params.load_vessel` validates), as the base of the identified ``model.toml``: an
    identified file in another folder cannot extend the original (``extends`` stays in its folder)."""
    from ..vessel.params import read_vessel_document

    return read_vessel_document(path)


#: how many standard errors below zero an identified damping coefficient may be and still be read as zero
DAMPING_SIGMAS = 3.0


def _damping_at_zero(theta, names, std_error, notes) -> np.ndarray:
    """θ with each negative damping estimate that is zero within :data:`DAMPING_SIGMAS` standard errors set
    to 0, named in ``notes`` (a vessel's damping is dissipative, D ≥ 0: Fossen 2011 §6.4). A damping
    estimate further below zero is left as it is, and the vessel check rejects it with its name."""
    th = np.array(theta, float)
    sig = np.full(th.size, np.nan) if std_error is None else np.asarray(std_error, float)
    for i, n in enumerate(names):
        if n.startswith(("D_l_", "D_q_")) and th[i] < 0 and np.isfinite(sig[i]) and th[i] >= -DAMPING_SIGMAS * sig[i]:
            notes.append(f"{n}: estimate {th[i]:.4g} is zero within {DAMPING_SIGMAS:g} standard errors "
                         f"(σ = {sig[i]:.3g}); written as 0 (damping is dissipative, D ≥ 0)")
            th[i] = 0.0
    return th


def identified_vessel_document(document: Mapping, model, theta, source="<identified>",
                               std_error=None) -> tuple[dict, list[str]]:
    """The vessel file (parsed TOML) with the identified values written back.

    A negative damping estimate that is zero within :data:`DAMPING_SIGMAS` of its ``std_error`` is written
    as 0 (and named in the notes); the file then reproduces θ with those entries at 0.

    M (all 21 distinct entries, symmetric), D_l, D_q, K_cd and w are replaced. The four restoring
    parameters (W − B and r_g W − r_b B) are written back by keeping B and r_b and setting
    W = B + (W − B)^ and r_g = ((r_g W − r_b B)^ + r_b B) / W; if that W is not positive the
    restoring section is kept and a note says so.

    Returns
    -------
    document : dict
        Loads with :func:`rovctl.vessel.params.parse_vessel` and gives back θ (checked).
    notes : list of str

    Raises
    ------
    InputError
        If the identified values are not a valid vessel (e.g. M not positive definite).
    """
    import copy

    notes = []
    theta = _damping_at_zero(theta, model.theta_names, std_error, notes)
    th = dict(zip(model.theta_names, theta))
    doc = copy.deepcopy(dict(document))
    M = [[0.0] * 6 for _ in range(6)]
    for i in range(6):
        for j in range(i, 6):
            M[i][j] = M[j][i] = float(th[f"M_{i + 1}{j + 1}"])
    doc["inertia"] = dict(doc.get("inertia", {}), M=M)
    doc["damping"] = dict(doc.get("damping", {}), D_l=[th[f"D_l_{i}"] for i in range(1, 7)],
                          D_q=[th[f"D_q_{i}"] for i in range(1, 7)])
    doc["cable"] = dict(doc.get("cable", {}), K_cd=[th[f"K_cd_{i}"] for i in range(1, 7)])
    doc["disturbance"] = dict(doc.get("disturbance", {}), w=[th[f"w_{i}"] for i in range(1, 7)])
    p = model.params
    W = p.B + th["W_minus_B"]
    if W > 0:
        r_b = np.asarray(p.r_b, float)
        mom = np.array([th["xgW_minus_xbB"], th["ygW_minus_ybB"], th["zgW_minus_zbB"]])
        r_g = (mom + r_b * p.B) / W
        doc["restoring"] = dict(doc.get("restoring", {}), W=float(W), r_g=[float(v) for v in r_g])
        notes.append("restoring: B and r_b kept; W and r_g set from the identified W - B and r_g W - r_b B")
    else:
        notes.append(f"restoring: identified W - B gives W = {W:.4g} N <= 0; W, B, r_g kept from the model file")
    try:
        params = parse_vessel(doc, source)
    except InputError as exc:
        raise InputError(f"the identified values are not a valid vessel: {exc}", source) from None
    from ..vessel.model import theta_from_parameters

    back = theta_from_parameters(params)
    ok = np.isclose(back, np.asarray(theta, float), rtol=1e-9, atol=1e-9)
    if W > 0 and not ok.all():  # pragma: no cover - a bug, not a user error
        bad = [n for n, o in zip(model.theta_names, ok) if not o]
        raise RuntimeError(f"identified vessel file does not reproduce θ: {bad}")
    return doc, notes


def identification_header(result: IdentificationResult, log, model_path) -> str:
    """The comment block at the top of an identified model.toml: how it was made and what was fixed.

    Parameters
    ----------
    result : IdentificationResult
    log : path-like
        The log identified from (its file name is quoted).
    model_path : path-like
        The vessel file of the nominal θ.
    """
    fixed = [n for n, e in zip(result.names, result.excited) if not e]
    return (
        f"Identified by `rovctl identify {Path(log).name}` from the vessel file {model_path}.\n"
        f"{len(result.names) - len(fixed)} of {len(result.names)} parameters estimated; "
        f"not excited by the log (kept from the vessel file): {', '.join(fixed) or 'none'}.\n"
        "Details in identification.json beside this file."
    )


def write_identification(result: IdentificationResult, out_dir, model, document: Mapping, header: str = "") -> dict:
    """Write DIR/model.toml, DIR/identification.json and DIR/identification.png.

    Everything is prepared (and validated) before the first file is written; each file is written
    atomically.
    """
    from ..io import atomic_write, dump_toml, write_json, write_text
    from ..plotting import dof_panels_figure, figure_png_bytes, literal

    out_dir = Path(out_dir)
    doc, notes = identified_vessel_document(document, model, result.theta, str(out_dir / "model.toml"),
                                            std_error=result.std_error)
    text = "".join(f"# {line}\n" for line in header.splitlines()) + dump_toml(doc)
    data = result.to_dict()
    data["method"]["vessel_file_notes"] = notes
    if "replay" in data:  # the command that reproduces the identified model's replay, with this folder's file
        settings = dict(data["replay"]["settings"])
        settings["command"] = settings["command"].replace("DIR/model.toml", str(out_dir / "model.toml"))
        data["replay"] = {**data["replay"], "settings": settings}
    log_name = Path(str(result.settings.get("log", "log"))).name
    fig = dof_panels_figure(result.t_holdout, {"identified model, free simulation": result.X_holdout,
                                               "logged": result.logged_holdout},
                            title=literal(f"identification from {log_name}: free simulation over the hold-out"))
    png = figure_png_bytes(fig)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "model": write_text(out_dir / "model.toml", text),
        "identification": write_json(out_dir / "identification.json", data),
    }
    with atomic_write(out_dir / "identification.png", "wb") as fh:
        fh.write(png)
    paths["plot"] = out_dir / "identification.png"
    return paths
