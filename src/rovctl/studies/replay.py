"""Back-to-back replay of a log through the model (issue #2 item 5; the thesis's further-work item 4).

A log is a CSV with a column ``t`` (s, strictly increasing), the inputs, and optionally the logged
states. The inputs are either the generalised forces ``tau_X … tau_N`` (N, N·m, body frame) or one
``rpm_<thruster>`` column per thruster of the vessel file, mapped to force with
:func:`rovctl.vessel.thrusters.rpm_to_force` (u = sign(n)(n/h)², minerva-notes on §5.1.3) and to
τ = T u with the thrust configuration matrix (thesis (5.1)). Any other column is ignored, so a
closed-loop log can be replayed as it is.

Integration: the input of row k is held from t_k to t_{k+1} (zero-order hold) and each interval
is integrated exactly to its end with ⌈Δt_k / max_step⌉ equal RK4 substeps of the model's
``dynamics`` (:func:`rovctl.vessel.integrators.rk4_step_variable`, the substeps in ``mapaccum`` calls
of 1000, so there is no per-step Python overhead and a long gap is split over calls instead of
being allocated: memory is bounded by the block and the number of rows). A log whose gaps need
more than :data:`MAX_SUBSTEPS` substeps in all (a 10⁹ s gap at 0.01 s is 10¹¹) is refused with
the row of its longest gap. The state is reported at every log time t_k.

Three comparisons, as practitioners use them (Ljung 1999 §16.4, "simulation" against
"k-step-ahead prediction"); each is reported under its own name in ``comparison.json``:

* ``free_run``: the whole log from x0, inputs only. On an open-loop unstable model (the thesis's
  K_cd < 0 makes heave diverge with a time constant of ≈ 30 s) a difference in the last bit grows
  e-fold every 30 s, so over a long log the free run says more about the model's stability than
  about its accuracy. If it diverges (a non-finite state) it is compared up to the last row reached
  and ``diverged_at_s`` says when.
* ``k_step_ahead`` (``horizon``, S seconds): from logged sample i (every ``stride``-th sample), the
  logged state x(t_i) is integrated with the logged inputs held (ZOH) to the first sample j with
  t_j ≥ t_i + S and compared with the logged x(t_j). All predictions of a batch are stepped together
  (``step.map``), so memory is bounded by the batch, and the default stride keeps the work within
  :data:`K_STEP_SUBSTEPS` RK4 substeps.
* ``reset_every`` (P seconds): the free run, but the simulated state is re-initialised from the
  log at t_0 and then at the first sample at or after each previous reset + P; compared at every row
  (a reset row has e = 0 by construction).

Each comparison, per logged state s, e = simulated − logged (angle errors φ, θ, ψ wrapped to (−π, π]
so a logged ψ wrapped at ±π does not count as a 2π error):

* ``rms``   = √(mean eₖ²)
* ``max``   = max |eₖ|
* ``nrmse`` = rms / (max s_logged − min s_logged); ``null`` when the logged state is constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import InputError
from ..vessel.integrators import rk4_step_variable
from ..io import read_csv_table, write_csv, write_json, atomic_write
from ..vessel.params import STATE_NAMES, TAU_NAMES
from ..vessel.thrusters import rpm_to_force, thrust_configuration
from ..vessel.model import wrap_angle

__all__ = ["ReplayLog", "ReplayResult", "read_log", "replay_log", "write_replay", "parse_x0", "compare", "simulate_zoh",
           "simulate_reset", "predict_ahead", "MAX_SUBSTEPS", "K_STEP_SUBSTEPS"]

_ANGLES = ("phi", "theta", "psi")


@dataclass(frozen=True)
class ReplayLog:
    """A validated log.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time, s, strictly increasing.
    tau : ndarray, shape (n, 6)
        Generalised force of each row (held until the next row), body frame.
    logged : dict str -> ndarray (n,)
        The logged states present in the log (a subset of ``STATE_NAMES``).
    input_kind : {"tau", "rpm"}
    source : str
    """

    t: np.ndarray
    tau: np.ndarray
    logged: dict
    input_kind: str
    source: str

    def logged_matrix(self) -> np.ndarray:
        """(n, 12) logged states, NaN in the columns that were not logged."""
        X = np.full((self.t.size, 12), np.nan)
        for j, s in enumerate(STATE_NAMES):
            if s in self.logged:
                X[:, j] = self.logged[s]
        return X


@dataclass(frozen=True)
class ReplayResult:
    """What :func:`replay_log` returns.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Log times, s.
    X : ndarray, shape (n, 12)
        Simulated states at the log times (row 0 is x0).
    logged : ndarray, shape (n, 12)
        Logged states, NaN where a state was not logged.
    comparison : dict
        The free run's per logged state ``{"rms", "max", "nrmse"}`` (see the module docstring).
    x0 : ndarray, shape (12,)
    tau : ndarray, shape (n, 6)
        The generalised forces applied (after the rpm mapping, if any).
    info : dict
        Model name and form, input kind, max_step, number of RK4 substeps, source.
    k_step_ahead : dict or None
        With a horizon: ``{"horizon_s", "stride", "predictions", "states": {s: {"rms", "max", "nrmse"}}}``.
    X_reset : ndarray, shape (n, 12), or None
        With ``reset_every``: the simulated states with the periodic re-initialisation.
    reset_every : dict or None
        With ``reset_every``: ``{"period_s", "resets", "states": {...}}``.
    prediction : tuple (t_end (m,), X_pred (m, 12), t_start (m,)) or None
        The k-step-ahead predictions and the times they were made from.
    """

    t: np.ndarray
    X: np.ndarray
    logged: np.ndarray
    comparison: dict
    x0: np.ndarray
    tau: np.ndarray
    info: dict = field(default_factory=dict)
    k_step_ahead: dict | None = None
    X_reset: np.ndarray | None = None
    reset_every: dict | None = None
    prediction: tuple | None = None


def parse_x0(text, source="--x0") -> np.ndarray:
    """Parse ``"x,y,z,phi,theta,psi,u,v,w,p,q,r"`` (or a sequence of 12 numbers) into a (12,) array."""
    if isinstance(text, str):
        parts = [p.strip() for p in text.split(",")]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"must be 12 comma-separated numbers ({','.join(STATE_NAMES)}), got {text!r}",
                             source) from None
    else:
        vals = list(np.asarray(text, dtype=float).ravel())
    x0 = np.asarray(vals, dtype=float)
    if x0.shape != (12,):
        raise InputError(f"must have 12 values ({','.join(STATE_NAMES)}), got {x0.size}", source)
    if not np.all(np.isfinite(x0)):
        raise InputError("must be finite numbers", source)
    return x0


def _as_table(path_or_table):
    """(columns, data, source) from a path, a (columns, data) pair or a mapping of columns."""
    if isinstance(path_or_table, (str, Path)):
        cols, data = read_csv_table(path_or_table)
        return cols, data, str(path_or_table)
    if isinstance(path_or_table, Mapping):
        cols = [str(c) for c in path_or_table]
        arrays = [np.asarray(path_or_table[c], dtype=float).ravel() for c in path_or_table]
        n = {a.size for a in arrays}
        if len(n) != 1:
            raise InputError("all columns must have the same length", "<table>")
        return cols, np.column_stack(arrays) if arrays else np.empty((0, 0)), "<table>"
    cols, data = path_or_table
    return [str(c) for c in cols], np.asarray(data, dtype=float), "<table>"


def read_log(path_or_table, params, inputs: str = "auto") -> ReplayLog:
    """Read and validate a replay log.

    Parameters
    ----------
    path_or_table : path-like, (columns, data) or mapping column -> array
    params : VesselParameters
        Gives the thruster names for ``rpm_<thruster>`` columns and the thrust configuration.
    inputs : {"auto", "tau", "rpm"}
        Which input columns to use; ``auto`` takes ``tau_*`` when all six are present, else the
        ``rpm_*`` columns.

    Raises
    ------
    InputError
        Naming the file and the row (1-based, the header is row 1) or the column: a missing
        column, a non-increasing ``t``, a NaN or infinite value in a used column, an empty or
        non-CSV file, fewer than two rows.
    """
    cols, data, src = _as_table(path_or_table)
    if inputs not in ("auto", "tau", "rpm"):
        raise InputError(f"unknown input kind {inputs!r}; use auto, tau or rpm", key="--input")
    if data.ndim != 2 or data.shape[0] == 0:
        raise InputError("no data rows", src)
    index = {c: j for j, c in enumerate(cols)}
    if "t" not in index:
        raise InputError("missing column (time, s)", src, "column 't'")
    rpm_cols = [f"rpm_{name}" for name in params.thruster_names]
    kind = inputs
    if kind == "auto":
        # the forces where the log has all of them; else the rpm where every thruster's column is there and
        # finite, or where the log has no force at all (their problem is then the one to report); else the
        # forces, so that a lost tau column is named (a generalised-force log's rpm columns are all NaN)
        def rpm_whole() -> bool:
            return all(c in index for c in rpm_cols) and all(np.isfinite(data[:, index[c]]).all() for c in rpm_cols)

        if all(c in index for c in TAU_NAMES):
            kind = "tau"
        elif (any(c in index for c in rpm_cols) and not any(c in index for c in TAU_NAMES)) or rpm_whole():
            kind = "rpm"
        else:
            kind = "tau"
    needed = list(TAU_NAMES) if kind == "tau" else rpm_cols
    for c in needed:
        if c not in index:
            other = "rpm_<thruster> for every thruster" if kind == "tau" else "tau_X … tau_N"
            raise InputError(f"missing column (give all of {', '.join(needed)}, or {other})", src, f"column {c!r}")
    present_states = [s for s in STATE_NAMES if s in index]
    used = ["t"] + needed + present_states
    for c in used:
        col = data[:, index[c]]
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            i = int(bad[0])
            raise InputError(f"column {c!r} is {col[i]} (every used value must be a finite number)", src,
                             f"row {i + 2}")
    if data.shape[0] < 2:
        raise InputError("needs at least two rows (one interval) to replay", src)
    t = data[:, index["t"]].astype(float)
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"t = {t[i]:.10g} s does not increase (previous row t = {t[i - 1]:.10g} s); "
                         "t must be strictly increasing", src, f"row {i + 2}")
    U = data[:, [index[c] for c in needed]]
    if kind == "tau":
        tau = U.copy()
    else:
        tau = rpm_to_force(params, U) @ thrust_configuration(params).T  # τ = T u, thesis (5.1)
    logged = {s: data[:, index[s]].copy() for s in present_states}
    for a in (t, tau, *logged.values()):
        a.setflags(write=False)
    return ReplayLog(t=t, tau=tau, logged=logged, input_kind=kind, source=src)


def compare(X, logged: Mapping[str, np.ndarray], rows=None) -> dict:
    """Per logged state the RMS, max |·| and NRMSE of simulated − logged (module docstring).

    ``rows`` (an index or a boolean mask of the log's rows) selects the logged rows ``X`` is
    compared with; default all. The NRMSE's span is always that of the whole logged state.
    """
    out = {}
    for j, s in enumerate(STATE_NAMES):
        if s not in logged:
            continue
        ref = np.asarray(logged[s], dtype=float)
        e = X[:, j] - (ref if rows is None else ref[rows])
        if s in _ANGLES:
            e = wrap_angle(e)
        rms = float(np.sqrt(np.mean(e**2)))
        span = float(ref.max() - ref.min())
        out[s] = {
            "rms": rms,
            "max": float(np.max(np.abs(e))),
            "nrmse": rms / span if span > 0 else math.nan,
        }
    return out


#: largest number of RK4 substeps of one replay (≈ 10 µs each: a couple of minutes of computing).
#: A log whose gaps need more (a 10⁹ s gap at 0.01 s is 10¹¹ substeps, and a zero-order hold over
#: days says nothing about the model anyway) is refused, naming the row of the longest gap.
MAX_SUBSTEPS = 10_000_000
#: substeps per integrator call: memory is bounded by this, not by the length of a gap
_BLOCK = 1000
#: RK4 substeps the k-step-ahead prediction may take by default (≈ 16 µs each on this 2-core
#: machine, so ≈ 15 s): the default stride is the smallest that keeps within it
K_STEP_SUBSTEPS = 1_000_000
#: predictions stepped together in one ``step.map`` call: memory ∝ this, not the log
_BATCH = 512


def _substeps(t, max_step, source="<log>", row_offset: int = 2, max_substeps: int = MAX_SUBSTEPS):
    """Per interval the number of equal RK4 substeps n_k = ⌈Δt_k / max_step⌉ and their length.

    Raises
    ------
    InputError
        When the substeps of all intervals exceed ``max_substeps``; names the row (``row_offset`` is
        the file row of ``t[0]``) that ends the longest interval.
    """
    dt = np.diff(t)
    # the 1e-9 slack keeps Δt = max_step (to rounding) at one substep instead of two; counted in
    # floating point first so that a huge gap or a tiny max_step cannot overflow the integer count
    n_float = np.maximum(1.0, np.ceil(dt / max_step * (1 - 1e-9)))
    total = float(n_float.sum())
    if not total <= max_substeps:
        k = int(np.argmax(dt))
        raise InputError(f"the gap of {dt[k]:.6g} s before this row (t = {t[k + 1]:.10g} s) makes the replay "
                         f"{total:.3g} RK4 substeps of at most {max_step:g} s, over the limit of "
                         f"{max_substeps:.0e}; split the log at the gap or raise --max-step", source,
                         f"row {k + 1 + row_offset}")
    n = n_float.astype(np.int64)
    return n, dt / n


def simulate_zoh(step, x0, t, tau_rows, max_step: float, held=(), source="<log>", row_offset: int = 2,
                 _functions: dict | None = None):
    """States at the sample times ``t`` of ``step(x, tau, *held, dt)`` with τ held over each interval.

    Each interval [t_k, t_k+1) is integrated with ⌈Δt_k / max_step⌉ equal substeps
    (:func:`_substeps`) in calls of at most ``_BLOCK`` substeps, so memory is bounded by the block
    and the number of samples, never by the length of a gap.

    Parameters
    ----------
    step : ca.Function
        ``step(x, tau, *held, dt) -> x_next`` (e.g. :func:`rovctl.vessel.integrators.rk4_step_variable`).
    x0 : ndarray, shape (12,)
    t : ndarray, shape (n,)
        Strictly increasing sample times, s.
    tau_rows : ndarray, shape (n, 6)
        Input of each row (the last row's is not used).
    max_step : float
        Largest substep, s.
    held : sequence of ndarray
        Further inputs of ``step``, constant over the whole simulation (e.g. θ).
    source, row_offset
        For the error of :func:`_substeps`.

    Returns
    -------
    X : ndarray, shape (n, 12)
        X[0] = x0; X[k] the state at t_k.
    n_sub : ndarray of int, shape (n - 1,)
        Substeps per interval.
    """
    from ..vessel.integrators import many_steps

    n_sub, h = _substeps(t, max_step, source, row_offset)
    x = np.asarray(x0, dtype=float).ravel()
    X = np.empty((t.size, x.size))
    X[0] = x
    ends = np.cumsum(n_sub)  # global index (exclusive) of each interval's last substep
    total = int(ends[-1]) if ends.size else 0
    held_cols = [np.asarray(a, dtype=float).reshape(-1, 1) for a in held]
    functions: dict[int, object] = {} if _functions is None else _functions
    start = 0
    while start < total:
        m = min(_BLOCK, total - start)
        F = functions.get(m) or functions.setdefault(m, many_steps(step, m))
        k = np.searchsorted(ends, np.arange(start, start + m), side="right")  # interval of each substep
        Xb = np.array(F(x, tau_rows[k].T, *held_cols, h[k][None, :]))
        # intervals that end in this block: their last substep is ends[i] − 1
        i0, i1 = np.searchsorted(ends, start, side="right"), np.searchsorted(ends, start + m, side="right")
        X[i0 + 1 : i1 + 1] = Xb[:, ends[i0:i1] - 1 - start].T
        x = Xb[:, -1]
        if not np.all(np.isfinite(x)):  # diverged: stop here, the rest would be NaN too
            X[i1 + 1:] = np.nan  # rows not reached (np.empty left them undefined)
            break
        start += m
    return X, n_sub


def _at_or_after(t, targets):
    """Index of the first sample with t_j ≥ target for each target (``len(t)`` when there is none).

    A relative slack of 1e-9 keeps a sample written as 59.99999999999 s at the 60 s it stands for.
    """
    targets = np.asarray(targets, dtype=float)
    return np.searchsorted(t, targets - 1e-9 * np.maximum(1.0, np.abs(targets)), side="left")


def _full_state(log: ReplayLog, what: str) -> np.ndarray:
    """The (n, 12) logged states; re-initialising from the log needs all twelve."""
    missing = [s for s in STATE_NAMES if s not in log.logged]
    if missing:
        raise InputError(f"{what} re-initialises from the logged state, but the log lacks column(s) "
                         f"{', '.join(missing)}", log.source, f"column {missing[0]!r}")
    return log.logged_matrix()


def simulate_reset(step, X_log, t, tau_rows, max_step: float, period: float, source="<log>"):
    """The free run re-initialised from the log every ``period`` seconds.

    Resets are at row 0 and then at the first row at or after the previous reset + ``period``.
    Each segment is integrated from the logged state at its first row (:func:`simulate_zoh`); at a
    reset row the state reported is the one the segment *arrives* with, before the re-initialisation,
    so every segment's end — its largest error — is compared.

    Parameters
    ----------
    step : ca.Function
        ``step(x, tau, dt) -> x_next``.
    X_log : ndarray, shape (n, 12)
        Logged states (all finite).
    t : ndarray, shape (n,)
    tau_rows : ndarray, shape (n, 6)
    max_step : float
        Largest RK4 substep, s.
    period : float
        Re-initialisation period, s.

    Returns
    -------
    X : ndarray, shape (n, 12)
    resets : ndarray of int
        The rows the state was re-initialised at (row 0 first).
    """
    n = t.size
    resets = [0]
    while True:
        j = int(_at_or_after(t, t[resets[-1]] + period))
        if j >= n:
            break
        resets.append(max(j, resets[-1] + 1))
    X = np.empty((n, X_log.shape[1]))
    X[0] = X_log[0]
    cache: dict = {}
    bounds = resets + [n - 1]
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b <= a:
            continue
        Xs, _ = simulate_zoh(step, X_log[a], t[a:b + 1], tau_rows[a:b + 1], max_step, source=source,
                             row_offset=a + 2, _functions=cache)
        X[a + 1:b + 1] = Xs[1:]
    return X, np.asarray(resets)


def predict_ahead(step, X_log, t, tau_rows, max_step: float, horizon: float, stride: int | None = None,
                  source="<log>", budget: int = K_STEP_SUBSTEPS):
    """k-step-ahead predictions: from logged samples, ``horizon`` seconds ahead with the logged inputs.

    From each start row i (every ``stride``-th row that has a sample ``horizon`` seconds later), the
    logged state x(t_i) is integrated with the inputs of rows i … j−1 held (ZOH, the substeps of
    :func:`simulate_zoh`) to row j, the first with t_j ≥ t_i + horizon. The predictions are stepped
    together, :data:`_BATCH` at a time, through ``step.map``; a prediction that has reached its row
    takes substeps of length 0 (an exact RK4 identity) while the others of its batch finish.

    Parameters
    ----------
    step : ca.Function
        ``step(x, tau, dt) -> x_next``.
    X_log : ndarray, shape (n, 12)
    t : ndarray, shape (n,)
    tau_rows : ndarray, shape (n, 6)
    max_step : float
        Largest RK4 substep, s.
    horizon : float
        Prediction horizon S, s.
    stride : int, optional
        Every how many rows a prediction starts; default the smallest that keeps the work within
        ``budget`` RK4 substeps (1 for a short log: every sample).
    budget : int
        See ``stride``.

    Returns
    -------
    starts : ndarray of int, shape (m,)
        Rows the predictions start from.
    ends : ndarray of int, shape (m,)
        Rows they are compared at.
    X_pred : ndarray, shape (m, 12)
        Predicted states at ``t[ends]``.
    stride : int
        The stride used.
    """
    n_sub, h = _substeps(t, max_step, source)
    offsets = np.concatenate([[0], np.cumsum(n_sub)])
    end_of = _at_or_after(t, t + horizon)
    candidates = np.flatnonzero(end_of < t.size)
    if candidates.size == 0:
        raise InputError(f"the horizon of {horizon:g} s is longer than the log ({t[-1] - t[0]:.6g} s)", source,
                         "--horizon")
    if stride is None:
        work = float((offsets[end_of[candidates]] - offsets[candidates]).sum())
        stride = max(1, math.ceil(work / budget))
    starts = candidates[::stride]
    ends = end_of[starts]
    X_pred = np.empty((starts.size, X_log.shape[1]))
    mapped: dict[int, object] = {}
    for a in range(0, starts.size, _BATCH):
        s_b, e_b = starts[a:a + _BATCH], ends[a:a + _BATCH]
        B = s_b.size
        G = mapped.get(B) or mapped.setdefault(B, step.map(B))
        g0, g1 = offsets[s_b], offsets[e_b]
        x = X_log[s_b].T.copy()
        for m in range(int((g1 - g0).max())):
            g = g0 + m
            k = np.minimum(np.searchsorted(offsets, g, side="right") - 1, t.size - 2)  # interval of substep g
            dt = np.where(g < g1, h[k], 0.0)
            x = np.array(G(x, tau_rows[k].T, dt[None, :]))
        X_pred[a:a + B] = x.T
    return starts, ends, X_pred, int(stride)


def _positive(value, key: str, kind=float):
    """``value`` as a positive finite number (or None), else an InputError naming ``key``."""
    if value is None:
        return None
    try:
        v = kind(value)
        if kind is int and v != float(value):
            raise ValueError
    except (TypeError, ValueError):
        raise InputError(f"must be a positive {'whole number' if kind is int else 'number of seconds'}, "
                         f"got {value!r}", key) from None
    if not math.isfinite(v) or v <= 0:
        raise InputError(f"must be a positive {'whole number' if kind is int else 'number of seconds'}, got {value}",
                         key)
    return v


def _summary(X, log: ReplayLog, rows=None) -> dict:
    """A comparison over the rows the simulation reached, and when it diverged (if it did)."""
    t = log.t if rows is None else log.t[rows]
    reached = np.all(np.isfinite(X), axis=1)
    ok = np.flatnonzero(reached)
    if ok.size == reached.size:
        return {"states": compare(X, log.logged, rows), "compared": int(ok.size), "diverged_at_s": None}
    idx = ok if rows is None else np.asarray(rows)[ok]
    bad = np.flatnonzero(~reached)
    return {"states": compare(X[ok], log.logged, idx) if ok.size else {}, "compared": int(ok.size),
            "diverged_at_s": float(t[bad[0]])}


def replay_log(path_or_table, model, x0=None, max_step: float = 0.01, inputs: str = "auto",
               horizon: float | None = None, reset_every: float | None = None,
               stride: int | None = None) -> ReplayResult:
    """Simulate a log's inputs through ``model`` and compare with its logged states.

    Parameters
    ----------
    path_or_table : path-like, (columns, data) or mapping column -> array
        The log (see the module docstring).
    model : VesselModel
        Its ``dynamics(x, tau)`` (nominal θ) is integrated.
    x0 : array_like (12,) or str, optional
        Initial state of the free run; default the first row's logged states (all 12 must be logged then).
    max_step : float
        Largest RK4 substep, s.
    inputs : {"auto", "tau", "rpm"}
        See :func:`read_log`.
    horizon : float, optional
        Also the k-step-ahead prediction error over this horizon, s (:func:`predict_ahead`).
    reset_every : float, optional
        Also the run re-initialised from the log every this many seconds (:func:`simulate_reset`).
    stride : int, optional
        Rows between k-step-ahead predictions; default see :func:`predict_ahead`.

    Returns
    -------
    ReplayResult

    Raises
    ------
    InputError
        Bad log (see :func:`read_log`), a bad ``x0``, ``max_step``, ``horizon``, ``reset_every`` or
        ``stride``, no initial state, or (for ``horizon`` / ``reset_every``) a state not logged.
    """
    try:
        max_step = float(max_step)
    except (TypeError, ValueError):
        raise InputError(f"must be a positive number of seconds, got {max_step!r}", "--max-step") from None
    if not math.isfinite(max_step) or max_step <= 0:
        raise InputError(f"must be a positive number of seconds, got {max_step}", "--max-step")
    horizon = _positive(horizon, "--horizon")
    reset_every = _positive(reset_every, "--reset-every")
    stride = _positive(stride, "--stride", int)
    log = read_log(path_or_table, model.params, inputs)
    X_log = _full_state(log, "--horizon" if horizon else "--reset-every") if (horizon or reset_every) else None
    if x0 is not None:
        x_init = parse_x0(x0)
    else:
        missing = [s for s in STATE_NAMES if s not in log.logged]
        if missing:
            raise InputError(f"no initial state: the log lacks column(s) {', '.join(missing)}; give --x0",
                             log.source, f"column {missing[0]!r}")
        x_init = np.array([log.logged[s][0] for s in STATE_NAMES])
    step = rk4_step_variable(model.dynamics)
    X, n_sub = simulate_zoh(step, x_init, log.t, log.tau, max_step, source=log.source)
    free = _summary(X, log)
    info = {
        "source": log.source,
        "model": model.name,
        "form": model.form,
        "input": log.input_kind,
        "max_step_s": max_step,
        "rows": int(log.t.size),
        "rk4_substeps": int(n_sub.sum()),
        "x0": x_init.tolist(),
        "x0_from": "argument" if x0 is not None else "first row",
        "diverged_at_s": free["diverged_at_s"],
    }
    k_step, prediction = None, None
    if horizon is not None:
        starts, ends, X_pred, used = predict_ahead(step, X_log, log.t, log.tau, max_step, horizon, stride, log.source)
        k_step = {"horizon_s": horizon, "stride": used, "predictions": int(starts.size),
                  "horizon_max_s": float(np.max(log.t[ends] - log.t[starts])),
                  **_summary(X_pred, log, ends)}
        k_step["predictions_diverged"] = int(np.sum(~np.all(np.isfinite(X_pred), axis=1)))
        prediction = (np.array(log.t[ends]), X_pred, np.array(log.t[starts]))
    X_reset, reset = None, None
    if reset_every is not None:
        X_reset, resets = simulate_reset(step, X_log, log.t, log.tau, max_step, reset_every, log.source)
        reset = {"period_s": reset_every, "resets": int(resets.size), **_summary(X_reset, log)}
    return ReplayResult(
        t=np.array(log.t),
        X=X,
        logged=log.logged_matrix(),
        comparison=free["states"],
        x0=x_init,
        tau=np.array(log.tau),
        info=info,
        k_step_ahead=k_step,
        X_reset=X_reset,
        reset_every=reset,
        prediction=prediction,
    )


#: what comparison.json's figures are (written into the file)
DEFINITIONS = {
    "error": "e = simulated - logged at the log times (angle errors wrapped to (-pi, pi]); rms = sqrt(mean(e^2)); "
             "max = max|e|; nrmse = rms / (max(logged) - min(logged)), null when the logged state is constant",
    "free_run": "the whole log from x0 with the logged inputs held between rows (zero-order hold); compared at "
                "every row the simulation reached (diverged_at_s: the first non-finite state, else null)",
    "k_step_ahead": "from every stride-th logged sample i, the logged state integrated with the logged inputs "
                    "held to the first sample j with t_j >= t_i + horizon_s, compared with the logged state at j",
    "reset_every": "the free run re-initialised from the logged state at t_0 and then at the first sample at or "
                   "after each previous reset + period_s; compared at every row, at a reset row with the state "
                   "the segment arrives with (before the re-initialisation)",
}


def comparison_document(result: ReplayResult) -> dict:
    """``comparison.json``: the settings and the three comparisons under their names (``null`` when not asked)."""
    info = {k: v for k, v in result.info.items() if k != "diverged_at_s"}
    return {
        "definition": DEFINITIONS,
        **info,
        "free_run": {"states": result.comparison, "diverged_at_s": result.info.get("diverged_at_s")},
        "k_step_ahead": result.k_step_ahead,
        "reset_every": result.reset_every,
    }


def replay_figures(result: ReplayResult) -> dict:
    """``replay.png`` (states: logged, free run, re-initialised, k-step-ahead predictions) and
    ``replay_error.png`` (|simulated − logged| for each, log scale), as PNG bytes keyed by file name.

    Units are the run plots' (SI, rad and rad/s: :mod:`rovctl.mission.report`).
    """
    from ..plotting import dof_panels_figure, figure_png_bytes, literal

    name = Path(result.info.get("source", "log")).name
    model = f"{result.info.get('model', '')} ({result.info.get('form', '')} model)"
    series = {"free run": result.X}
    errors = {"free run": _error(result.X, result.logged)}
    if result.X_reset is not None:
        label = f"re-initialised every {result.reset_every['period_s']:g} s"
        series[label] = result.X_reset
        errors[label] = _error(result.X_reset, result.logged)
    if result.prediction is not None:
        t_end, X_pred, _ = result.prediction
        ends = np.searchsorted(result.t, t_end)
        label = f"{result.k_step_ahead['horizon_s']:g} s ahead"
        series[label] = (t_end, X_pred)
        errors[label] = (t_end, _error(X_pred, result.logged[ends]))
    have_log = np.any(np.isfinite(result.logged))
    if have_log:
        series["logged"] = result.logged
    # the file and vessel names are the user's: shown literally, never read as mathtext
    out = {"replay.png": figure_png_bytes(dof_panels_figure(result.t, series, literal(f"replay of {name}: {model}")))}
    if have_log:
        # |e| on a log scale: the free run's drift and the re-initialised run's rounding (decades
        # apart) in one panel
        out["replay_error.png"] = figure_png_bytes(dof_panels_figure(
            result.t, errors, literal(f"replay of {name}: |simulated - logged|"), yscale="log"))
    return out


def _error(X, logged):
    """|simulated − logged| (angles wrapped), NaN where nothing was logged or the simulation diverged."""
    e = np.asarray(X, dtype=float) - logged
    e[:, 3:6] = wrap_angle(e[:, 3:6])
    return np.abs(e)


def write_replay(result: ReplayResult, out_dir) -> dict:
    """Write ``replay.csv``, ``comparison.json``, ``replay.png`` (and ``replay_error.png`` when states
    were logged; ``k_step_ahead.csv`` with a horizon) into ``out_dir``.

    ``replay.csv`` holds ``t`` and the free run's states, and with ``reset_every`` the re-initialised
    run's as ``<state>_reset``; ``k_step_ahead.csv`` holds ``t_start``, ``t`` and the predicted states.
    Values are written with their exact float64 digits. Everything is computed (the PNGs rendered in
    memory) before the first file is written, and each file is written atomically.

    Returns
    -------
    dict
        ``{"csv": path, "json": path, "png": path, ...}``.
    """
    from ..io import check_output_dir

    out_dir = check_output_dir(out_dir, "--out")
    figures = replay_figures(result)
    doc = comparison_document(result)
    columns, table = ("t",) + STATE_NAMES, [result.t, result.X]
    if result.X_reset is not None:
        columns += tuple(f"{s}_reset" for s in STATE_NAMES)
        table.append(result.X_reset)
    paths = {
        "csv": write_csv(out_dir / "replay.csv", columns, np.column_stack(table)),
        "json": write_json(out_dir / "comparison.json", doc),
    }
    if result.prediction is not None:
        t_end, X_pred, t_start = result.prediction
        paths["k_step_csv"] = write_csv(out_dir / "k_step_ahead.csv", ("t_start", "t") + STATE_NAMES,
                                        np.column_stack([t_start, t_end, X_pred]))
    for fname, png in figures.items():
        with atomic_write(out_dir / fname, "wb") as fh:
            fh.write(png)
        paths["png" if fname == "replay.png" else "error_png"] = out_dir / fname
    return paths
