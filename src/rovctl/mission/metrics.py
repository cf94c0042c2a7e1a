"""A run's figures, every one computed from the truth (true state, true seabed): tracking, altitude,
coverage, effort, and the supervision verdict (``mission_complete`` with its reason)."""

from __future__ import annotations

import numpy as np

from .scenario import Scenario
from .supervisor import MODES, Supervisor, SupervisorConfig
from ..vessel.model import wrap_angle

__all__ = ["METRICS", "METRIC_TABLES", "compute_metrics", "effort_metrics", "metric_columns", "sonar_metrics"]

#: every figure a run's ``metrics.json`` can hold, and what it measures: the schema of metrics.json, which a
#: campaign's criteria and ranking are checked against before any run (a misspelt name would otherwise fail every
#: run in silence). Figures that do not apply to a run are left out of it (the survey's for a waypoint mission,
#: the thrusters' with generalised actuation, the solve times without a solver). tests/test_metrics_registry.py
#: flies every family and holds its metrics to this table.
METRICS: dict[str, str] = {
    # the mission's verdict (every figure from the truth: true state, true seabed)
    "mission_complete": "the mission did its job: every line or waypoint flown, not aborted, not diverged, "
                        "a survey's coverage target met (true/false)",
    "incomplete_reason": "why not, in words (empty when complete)",
    "waypoints_total": "waypoints, or a survey's lines, of the mission",
    "waypoints_reached": "of those, reached or flown",
    "aborted": "the supervisor aborted the mission (true/false)",
    "abort_reason": "why (empty when not aborted)",
    "events": "the supervisor's mode changes (time, from, to, reason); in a campaign, supervisor_events counts them",
    "safe_time_s": "time in the supervisor's safe state, s",
    "diverged": "the plant's state became non-finite (true/false)",
    "duration_s": "simulated time flown, s",
    # tracking
    "rms_position_error_m": "RMS of |p − p_d|, the true position against the reference, m",
    "max_position_error_m": "largest |p − p_d|, m",
    "rms_heading_error_rad": "RMS of the wrapped ψ − ψ_d, rad",
    "max_heading_error_rad": "largest |ψ − ψ_d|, rad",
    # a survey's figures
    "cross_track_rms_m": "RMS of the true cross-track error on the lines, m",
    "cross_track_max_m": "largest |cross-track error| on the lines, m",
    "cross_track_rms_est_m": "RMS of the cross-track error the controller believed (the observer's estimate), m",
    "altitude_rms_error_m": "RMS of the true altitude over the true seabed against its reference, on the lines, m",
    "min_altitude_m": "lowest true altitude on the lines, m",
    "min_altitude_all_m": "lowest true altitude over the whole run (negative: hit the seabed), m",
    "on_line_fraction": "fraction of the samples flown on a line",
    "off_map_fraction": "fraction of the samples off the seabed map (true altitude unknown there)",
    "coverage_fraction": "fraction of the survey rectangle the camera imaged (from the logged true poses)",
    "sonar_pings": "sonar pings flown",
    "sonar_dropouts": "beams lost to random drop-outs",
    "sonar_dropout_fraction": "of the beams pinged, the fraction lost",
    "sensor_dropouts": "drop-outs of the navigation sensors",
    "observer_rms_error": "RMS of the observer's estimate against the true state, per state (SI units, rad)",
    # actuation
    "saturation_fraction": "fraction of the samples with a thruster at its bound",
    "at_bound_fraction": "fraction of the thrusters (generalised: of the DOFs) at a bound, averaged over the samples",
    "thrust_effort_Ns": "Σ over thrusters of ∫|u_j| dt, N·s",
    "thrust_effort_by_thruster_Ns": "∫|u_j| dt per thruster, N·s",
    "mean_thrust_N": "Σ_j |u_j| averaged over the run, N",
    "force_effort_Ns": "∫(|τ_X| + |τ_Y| + |τ_Z|) dt of the applied force, N·s",
    "moment_effort_Nms": "∫(|τ_K| + |τ_M| + |τ_N|) dt of the applied moment, N·m·s",
    "solver_failures": "controller solves that failed (the NMPC's fallback applied)",
    # the machine's (a campaign writes them to timings.csv, not results.csv)
    "solve_time_median_ms": "median wall time of a controller solve, ms",
    "solve_time_p95_ms": "95th percentile of the solve times, ms",
    "solve_time_max_ms": "longest solve, ms",
    "wall_time_s": "the run's wall time, without a one-off compile, s",
    "real_time_factor": "simulated seconds per wall second",
    "loop_time_s": "wall time of the closed loop alone, s",
    "compile_time_s": "wall time of the one-off C compile on a cache miss, s",
    "engine": "the engine that flew it: compiled or python",
}

#: the metrics that hold a table (a thruster's or a state's entry each), flattened to ``name.member`` in a
#: campaign's results.csv
METRIC_TABLES = ("thrust_effort_by_thruster_Ns", "observer_rms_error")


def metric_columns() -> list[str]:
    """The names a campaign's results.csv row can have for a run's metrics: the scalar metrics, ``supervisor_events``
    (the events counted) and ``T.*`` for each table T of :data:`METRIC_TABLES`."""
    return [m for m in METRICS if m not in METRIC_TABLES and m != "events"] + ["supervisor_events"] + \
        [f"{t}.*" for t in METRIC_TABLES]


def _supervision_metrics(metrics: dict, data, cols, supervisor: Supervisor, s: Scenario, dt: float) -> None:
    """Events, the time in the safe state, and whether the mission did its job (and why not)."""
    mode = data[:, cols.index("mode")]
    metrics["safe_time_s"] = float(np.count_nonzero(mode == MODES["safe"]) * dt)
    metrics["aborted"] = supervisor.abort_reason is not None
    metrics["abort_reason"] = supervisor.abort_reason or ""  # "": not aborted (never a null in the figures)
    metrics["events"] = list(supervisor.events)
    reasons = []
    if supervisor.abort_reason is not None:
        reasons.append(f"aborted ({supervisor.abort_reason})")
    if metrics.get("diverged"):
        reasons.append("the plant diverged")
    base = metrics["mission_complete"]
    if s.excitation is not None:  # a manoeuvre without waypoints: done when flown to its end
        base = metrics["duration_s"] >= s.duration - 1.5 * dt
        if not base:
            reasons.append(f"the manoeuvre ended at {metrics['duration_s']:.1f} s of {s.duration:g} s")
    elif metrics["waypoints_total"] and metrics["waypoints_reached"] < metrics["waypoints_total"]:
        what = "lines" if s.is_survey else "waypoints"
        reasons.append(f"{metrics['waypoints_reached']}/{metrics['waypoints_total']} {what} flown")
    elif not base:
        reasons.append("no mission to complete (no waypoints or lines)")
    if s.is_survey:
        target = (s.supervisor or SupervisorConfig()).coverage_target
        cov = metrics.get("coverage_fraction")
        if cov is None or not np.isfinite(cov):
            reasons.append("coverage unknown")
        elif cov < target:
            reasons.append(f"coverage {cov:.2%} below the {target:.0%} target")
        if metrics.get("off_map_fraction", 0.0) > 0:
            reasons.append(f"off the seabed map for {metrics['off_map_fraction']:.1%} of the run (true altitude "
                           "unknown there)")
        low = metrics.get("min_altitude_all_m")
        if low is not None and np.isfinite(low) and low < 0.0:
            reasons.append(f"hit the seabed (true altitude {low:.2f} m)")
    metrics["mission_complete"] = bool(base and not reasons)
    metrics["incomplete_reason"] = "; ".join(reasons)  # "": complete


def _waypoint_counts(guidance) -> tuple[int, int]:
    if hasattr(guidance, "waypoints_reached") and hasattr(guidance, "waypoints"):
        return len(guidance.waypoints), int(guidance.waypoints_reached)
    if hasattr(guidance, "lines_completed"):
        return len(guidance.lines), int(guidance.lines_completed)
    return 0, 0


def effort_metrics(data, cols) -> dict:
    """The actuators' effort over the run, from the logged applied forces (both engines log them).

    Row k's force acts over [t_k, t_k+1) (a zero-order hold: the plant is stepped with it), so the
    impulse is Σ_k |f_k| (t_k+1 − t_k) over every row but the last, whose period is never flown.

    * ``thrust_effort_Ns`` — Σ over thrusters of ∫|u_j| dt, N·s, from the ``u_*`` columns (the
      thrusters' applied forces); ``thrust_effort_by_thruster_Ns`` per thruster; ``mean_thrust_N``
      the sum of |u_j| averaged over the run, N. Absent with generalised actuation (no thrusters: a
      figure that does not apply is left out, as the survey figures are for a waypoint mission).
    * ``force_effort_Ns`` — ∫(|τ_X| + |τ_Y| + |τ_Z|) dt, N·s, and ``moment_effort_Nms`` —
      ∫(|τ_K| + |τ_M| + |τ_N|) dt, N·m·s, of the applied generalised force (every run).

    The thruster model (force ↔ rpm, no motor map) gives no electrical power, so none is reported.
    """
    t = data[:, cols.index("t")]
    h = np.diff(t)
    names = [c[4:] for c in cols if c.startswith("rpm_")]  # the thrusters (u_* alone would match u_d)
    m: dict = {}
    i = cols.index("tau_X")
    tau = np.abs(data[:-1, i:i + 6])
    # the sums are numpy's pairwise sums of the products, not BLAS dot products: a dot product's last bits
    # depend on how many threads it splits the sum over (OPENBLAS_NUM_THREADS, the machine's cores), so the
    # same run would report other digits elsewhere; np.sum's order is fixed by the array alone
    m["force_effort_Ns"] = float(np.sum(h * tau[:, 0:3].sum(axis=1)))
    m["moment_effort_Nms"] = float(np.sum(h * tau[:, 3:6].sum(axis=1)))
    u = np.abs(np.column_stack([data[:-1, cols.index(f"u_{n}")] for n in names])) if names else np.zeros((len(h), 0))
    if names and np.all(np.isfinite(u)):
        per = np.array([float(np.sum(h * u[:, j])) for j in range(u.shape[1])])
        m["thrust_effort_Ns"] = float(per.sum())
        m["thrust_effort_by_thruster_Ns"] = {n: float(v) for n, v in zip(names, per)}
        span = float(h.sum())
        m["mean_thrust_N"] = m["thrust_effort_Ns"] / span if span > 0 else 0.0
    return m


def compute_metrics(data, cols, waypoints_total: int, waypoints_reached: int, wall_time, coverage=None) -> dict:
    """The run's figures of merit (see the README, "Outputs")."""
    ci = {c: i for i, c in enumerate(cols)}
    t = data[:, 0]
    p = data[:, ci["x"]:ci["x"] + 3]
    p_d = data[:, ci["x_d"]:ci["x_d"] + 3]
    e_pos = np.linalg.norm(p - p_d, axis=1)
    e_psi = wrap_angle(data[:, ci["psi"]] - data[:, ci["psi_d"]])
    total, reached = int(waypoints_total), int(waypoints_reached)
    m = {
        "waypoints_total": total,
        "waypoints_reached": reached,
        "mission_complete": bool(total > 0 and reached >= total),
        "duration_s": float(t[-1]) if len(t) else 0.0,
        "rms_position_error_m": float(np.sqrt(np.mean(e_pos ** 2))),
        "max_position_error_m": float(np.max(e_pos)),
        "rms_heading_error_rad": float(np.sqrt(np.mean(e_psi ** 2))),
        "max_heading_error_rad": float(np.max(np.abs(e_psi))),
        "saturation_fraction": float(np.mean(data[:, ci["saturated"]] > 0)),
        "at_bound_fraction": float(np.mean(data[:, ci["saturated"]])),
        "wall_time_s": float(wall_time),
        "real_time_factor": float(t[-1] / wall_time) if wall_time > 0 and len(t) else float("nan"),
    }
    st = data[:, ci["solve_time_s"]]
    if np.any(np.isfinite(st)):
        fin = st[np.isfinite(st)]
        m["solve_time_median_ms"] = float(np.median(fin) * 1e3)
        m["solve_time_p95_ms"] = float(np.percentile(fin, 95) * 1e3)
        m["solve_time_max_ms"] = float(np.max(fin) * 1e3)
    m.update(effort_metrics(data, cols))
    if "altitude" in ci:
        # every figure from the truth: true pose against the true seabed; where the vehicle is off the
        # seabed map the true altitude is unknown, which off_map_fraction reports (and the run's
        # verdict counts), rather than a NaN or a null in the figures
        on = data[:, ci["on_line"]] > 0.5
        alt, alt_ref, xt = data[:, ci["altitude"]], data[:, ci["altitude_ref"]], data[:, ci["cross_track"]]
        known = np.isfinite(alt)
        m["off_map_fraction"] = float(np.mean(~known)) if len(alt) else 0.0
        on_known = on & known
        if np.any(on_known):
            m["altitude_rms_error_m"] = float(np.sqrt(np.mean((alt[on_known] - alt_ref[on_known]) ** 2)))
            m["min_altitude_m"] = float(np.min(alt[on_known]))
        else:
            m["altitude_rms_error_m"] = m["min_altitude_m"] = None
        if np.any(on):
            m["cross_track_rms_m"] = float(np.sqrt(np.mean(xt[on] ** 2)))
            m["cross_track_max_m"] = float(np.max(np.abs(xt[on])))
        else:
            m["cross_track_rms_m"] = m["cross_track_max_m"] = None
        if "cross_track_est" in ci and np.any(on):
            xe = data[on, ci["cross_track_est"]]
            m["cross_track_rms_est_m"] = float(np.sqrt(np.mean(xe ** 2)))
        m["min_altitude_all_m"] = float(np.min(alt[known])) if np.any(known) else None
        m["on_line_fraction"] = float(np.mean(on))
        m["coverage_fraction"] = float(coverage.fraction()) if coverage is not None else None
    return m


def sonar_metrics(dropped_per_ping, n_rows: int, every: int, n_beams: int) -> dict:
    """The sonar's random drop-outs over the pings the run flew (``sensor_dropouts`` counts the
    navigation sensors' only).

    Parameters
    ----------
    dropped_per_ping : array_like of int, shape (n_drawn,)
        Beams dropped at each ping drawn, in ping order (:meth:`rovctl.mission.loop.BottomFollowing.draw`);
        an engine may draw pings ahead of the ones it flies, so only the first ``sonar_pings`` count.
    n_rows : int
        Controller samples flown (rows of the log); a ping is every ``every``-th, from row 0.
    every : int
        Ping period, controller samples.
    n_beams : int

    Returns
    -------
    dict
        ``sonar_pings`` (pings flown), ``sonar_dropouts`` (beam returns lost to the random drop-out
        process, of ``sonar_pings × n_beams``) and ``sonar_dropout_fraction`` (their share; null
        without pings).
    """
    pings = -(-int(n_rows) // int(every)) if n_rows > 0 else 0  # rows 0, every, 2·every, … < n_rows
    dropped = np.asarray(dropped_per_ping, dtype=float).ravel()
    if dropped.size < pings:
        raise ValueError(f"{pings} pings flown but only {dropped.size} drawn")
    lost = int(dropped[:pings].sum())
    return {"sonar_pings": pings, "sonar_dropouts": lost,
            "sonar_dropout_fraction": lost / (pings * n_beams) if pings and n_beams else None}
