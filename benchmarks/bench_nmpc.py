"""Benchmark: NMPC solve times per solver variant, do-mpc on the same problem, closed-loop cost
(issue #6 item 4).

One closed-loop-like sequence per variant: ``N_STEPS`` samples at dt = 0.1 s with N = 20
(mpc/default.toml), the plant is the prediction model itself (RK4, 10 substeps per sample), and the
reference moves: a 10 m-radius turn at 0.3 m/s with a slow depth oscillation, so the heading keeps
changing and the vehicle never settles. Every variant starts from the same state and sees the same
reference; the solve time is the wall time of ``controller.step`` (preparation + feedback, i.e.
everything the controller does per sample).

Variants: the hand-built real-time iteration (RTI) with HPIPM, its preparation compiled to C or
not, with OSQP as QP solver, CasADi's ``sqpmethod`` (1 Gauss–Newton iteration, HPIPM), IPOPT to
convergence (the reference); the same RTI and IPOPT with the rate term on every input change of the
horizon (``rate_on = "horizon"``), which is the problem do-mpc solves; and do-mpc 5 with its
default set-up (orthogonal collocation, IPOPT + MUMPS) on the same model, horizon, weights, terminal
cost and bounds. The do-mpc ratio is given against the default RTI and against the RTI of the same
problem (``do_mpc_over_rti_same_problem_median``).

Reported: median, p95 and max solve time per variant (ms), the ratio do-mpc / RTI of the medians,
closed-loop tracking cost of each variant relative to IPOPT (goal: RTI within 5 %), and the
largest bound violation of any commanded force (must be 0). Goals (issue #6): RTI ≤ 1.5 ms median,
≤ 5 ms max, ≥ 25× faster than do-mpc. Nothing is asserted; the machine is shared, so expect
±20 % between runs and occasional max-time spikes from other processes.

``under_load`` (issue #11 item 4): the default RTI (N = 20) and the same with N = 15 and N = 10,
the benchmark pinned to one core and a busy-loop process to the other, with the wall *and* the CPU
time (``time.thread_time``) of every ``controller.step``: median, p99, max, and the goals p99 ≤ 5 ms,
median ≤ 1.0 ms on the CPU figures (on a shared machine the wall figures include other jobs'
preemptions). ``ROVCTL_BENCH_NMPC_ONLY=under_load`` (or a comma-separated list of variant names)
runs only those; do-mpc then runs only if ``do_mpc_default`` is listed.

``survey`` (issue: the NMPC survey at ≤ 1.5× its solve time, a solve ≈ 0.5 ms): the default survey flown by
the NMPC in this process (``scenarios/survey.toml``, ``controller.type = "nmpc"``, the compiled engine), with
its solve median / p95 in µs, Σ solve time, the loop time and loop ÷ Σ solve; the one compiled call per sample
alone (``fused_call``: CPU time of ``nmpc_rti`` on every logged input of that survey, replayed after it, no
Python around it); and HPIPM's iterations on every fifth of those QPs (``hpipm_iterations``). With
``$ROVCTL_HPIPM_PREFIX`` set (an HPIPM/BLASFEO built for the CPU, docs/nmpc.md §4) the survey is flown twice,
with the wheel's HPIPM (the peer, ``survey_wheel``) and with the prefix's (``survey_tuned``), and the replay
times both libraries on the same inputs, in turns; the survey's metrics of the two are reported side by side
(they agree to ~12 digits). ``ROVCTL_BENCH_NMPC_ONLY=survey`` runs only this.

``callgrind`` (only when named in ``ROVCTL_BENCH_NMPC_ONLY``; needs valgrind): instructions per compiled call,
load-independent, split into HPIPM's IPM, its Riccati factorisation, CasADi's conic glue and the
preparation — the table of docs/nmpc.md §4. The survey's logged inputs of samples 1000–1049 are written to a
raw file and a small C harness (:data:`HARNESS_C`) calls the library on them under
``valgrind --tool=callgrind --toggle-collect=nmpc_rti``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
N_STEPS = 300  # 30 s of closed loop per variant
PLANT_SUBSTEPS = 10


class Reference(NamedTuple):
    """Reference-like record (the fields of rovctl.guidance's Reference that the NMPC reads)."""

    eta_d: np.ndarray
    eta_dot_d: np.ndarray
    eta_ddot_d: np.ndarray
    nu_d: np.ndarray


def moving_reference(t: float, radius: float = 10.0, speed: float = 0.3) -> Reference:
    """A turn of ``radius`` m at ``speed`` m/s, heading along the path, depth 10 ± 1 m (period 60 s)."""
    om = speed / radius
    psi = om * t
    z = 10.0 + np.sin(2 * np.pi * t / 60.0)
    zdot = 2 * np.pi / 60.0 * np.cos(2 * np.pi * t / 60.0)
    zddot = -(2 * np.pi / 60.0) ** 2 * np.sin(2 * np.pi * t / 60.0)
    eta = np.array([radius * np.sin(psi), radius * (1 - np.cos(psi)), z, 0.0, 0.0, psi])
    eta_dot = np.array([speed * np.cos(psi), speed * np.sin(psi), zdot, 0.0, 0.0, om])
    eta_ddot = np.array([-speed * om * np.sin(psi), speed * om * np.cos(psi), zddot, 0.0, 0.0, 0.0])
    nu = np.array([speed, 0.0, zdot, 0.0, 0.0, om])  # body frame at φ = θ = 0, heading ψ
    return Reference(eta, eta_dot, eta_ddot, nu)


def make_plant(model, dt: float):
    """The plant: ẋ = model.dynamics(x, T u), RK4 with PLANT_SUBSTEPS substeps per sample."""
    import casadi as ca

    from rovctl.vessel.integrators import rk4_step
    from rovctl.vessel.thrusters import thrust_configuration

    x, u = ca.SX.sym("x", 12), ca.SX.sym("u", 5)
    f = ca.Function("plant_f", [x, u], [model.dynamics(x, ca.mtimes(ca.DM(thrust_configuration(model.params)), u))])
    return rk4_step(f, dt, PLANT_SUBSTEPS, name="bench_plant")


def closed_loop(controller, plant, dt: float, n_steps: int = N_STEPS, x0=None) -> dict:
    """Run ``controller`` against ``plant``; return times, states, inputs, statuses."""
    ref0 = moving_reference(0.0)
    x = np.concatenate([ref0.eta_d + np.array([0.5, -0.5, 0.3, 0.0, 0.0, 0.2]), np.zeros(6)]) if x0 is None else x0
    X, U, T, S, fail, phases = [x.copy()], [], [], [], 0, []
    for k in range(n_steps):
        t = k * dt
        u = controller.step(t, x, moving_reference(t))
        T.append(controller.info["solve_time_s"])
        S.append(controller.info["status"])
        fail += int(controller.info["failed"])
        phases.append((controller.info.get("preparation_time_s", np.nan), controller.info.get("feedback_time_s", np.nan)))
        U.append(u.copy())
        x = np.array(plant(x, u)).ravel()
        X.append(x.copy())
    return {"t": np.arange(n_steps + 1) * dt, "X": np.array(X), "U": np.array(U), "solve_time_s": np.array(T),
            "phases_s": np.array(phases), "status": S, "failures": fail}


def tracking_cost(run: dict, controller) -> float:
    """The controllers' stage cost summed over the closed loop (not over predictions):
    Σ_k ½‖x_k − x_d(t_k)‖²_Q + ½‖u_k − u_ff,k‖²_R + ½‖u_k − u_{k−1}‖²_S, heading error wrapped,
    u_ff = clip(T⁺ τ_ff(η_d, ν_d, 0)) as in rovctl.control.nmpc, the same weights for every variant."""
    Q, R, S = controller._Q, controller._R, controller._S
    model, T = controller.model, controller.T
    Tpinv = np.linalg.pinv(T)
    J, u_prev = 0.0, np.zeros(controller.nu)
    for k, u in enumerate(run["U"]):
        r = moving_reference(run["t"][k])
        e = run["X"][k] - np.concatenate([r.eta_d, r.nu_d])
        e[5] = np.arctan2(np.sin(e[5]), np.cos(e[5]))
        tau_ff = np.array(model.inverse_dynamics(r.eta_d, r.nu_d, np.zeros(6))).ravel()
        du = u - np.clip(Tpinv @ tau_ff, controller.u_min, controller.u_max)
        dr = u - u_prev
        J += 0.5 * e @ Q @ e + 0.5 * du @ R @ du + 0.5 * dr @ S @ dr
        u_prev = u
    return float(J)


def position_rms(run: dict, skip: int = 50) -> float:
    """RMS of the 3-D position error after the first ``skip`` samples (the initial offset), m."""
    err = run["X"][skip:, :3] - np.array([moving_reference(t).eta_d[:3] for t in run["t"][skip:]])
    return float(np.sqrt((err ** 2).sum(axis=1).mean()))


def _times(ts) -> dict:
    ts = np.asarray(ts[1:]) * 1e3  # the first sample includes one-off set-up (solver memory)
    return {"median_ms": float(np.median(ts)), "p95_ms": float(np.percentile(ts, 95)), "max_ms": float(ts.max())}


def build_do_mpc(model, config, ctrl):
    """The same tracking problem in do-mpc with its default set-up (collocation, IPOPT/MUMPS).

    Model: ẋ = model.dynamics(x, T u) (the rovctl model called on do-mpc's symbols). Cost: the
    same Q on the state error (the reference heading unwrapped near the measured ψ, as in rovctl),
    the same R on u − u_ff and the same terminal P (both passed in from the rovctl controller), and
    S as do-mpc's ``rterm`` (do-mpc applies it to every input change of the horizon, rovctl's
    default to the applied change only). The reference enters as time-varying parameters
    extrapolated over the horizon like rovctl's NMPC.
    """
    import casadi as ca
    import do_mpc

    from rovctl.vessel.thrusters import thrust_configuration

    T = thrust_configuration(model.params)
    m = do_mpc.model.Model("continuous")
    x = m.set_variable("_x", "x", (12, 1))
    u = m.set_variable("_u", "u", (5, 1))
    xr = m.set_variable("_tvp", "x_ref", (12, 1))
    ur = m.set_variable("_tvp", "u_ref", (5, 1))
    xrN = m.set_variable("_tvp", "x_ref_N", (12, 1))
    m.set_rhs("x", model.dynamics(x, ca.mtimes(ca.DM(T), u)))
    m.setup()
    mpc = do_mpc.controller.MPC(m)
    mpc.settings.n_horizon = config.N
    mpc.settings.t_step = config.dt
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    Q = np.diag(np.concatenate([config.q_eta, config.q_nu]))
    e = x - xr
    du = u - ur
    eN = x - xrN
    lterm = 0.5 * ca.mtimes([e.T, ca.DM(Q), e]) + 0.5 * ca.mtimes([du.T, ca.DM(np.diag(config.r_effort)), du])
    mpc.set_objective(lterm=lterm, mterm=0.5 * ca.mtimes([eN.T, ca.DM(ctrl._P0), eN]))
    mpc.set_rterm(u=0.5 * np.asarray(config.r_rate))
    mpc.bounds["lower", "_u", "u"] = ctrl.u_min
    mpc.bounds["upper", "_u", "u"] = ctrl.u_max
    tvp = mpc.get_tvp_template()
    state = {"t": 0.0, "psi": 0.0}
    Tpinv = np.linalg.pinv(T)

    def tvp_fun(t_now):
        r = moving_reference(state["t"])
        eta0 = r.eta_d.copy()
        eta0[5] = state["psi"] + np.arctan2(np.sin(eta0[5] - state["psi"]), np.cos(eta0[5] - state["psi"]))
        for k in range(config.N + 1):
            eta_k = eta0 + k * config.dt * r.eta_dot_d
            tvp["_tvp", k, "x_ref"] = np.concatenate([eta_k, r.nu_d])
            tvp["_tvp", k, "x_ref_N"] = np.concatenate([eta0 + config.N * config.dt * r.eta_dot_d, r.nu_d])
            tau_ff = np.array(model.inverse_dynamics(eta_k, r.nu_d, np.zeros(6))).ravel()
            tvp["_tvp", k, "u_ref"] = np.clip(Tpinv @ tau_ff, ctrl.u_min, ctrl.u_max)
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    return mpc, state


class DoMPCController:
    """do-mpc's MPC behind rovctl's ``step(t, x, ref)``; solve time = ``make_step`` wall time."""

    outputs = "thrust"

    def __init__(self, model, config, ctrl):
        self.config = config
        self.mpc, self._state = build_do_mpc(model, config, ctrl)
        self._started = False
        self.info = {}

    def step(self, t, x, ref):
        x = np.asarray(x, float).reshape(-1, 1)
        if not self._started:
            self.mpc.x0 = x
            self.mpc.set_initial_guess()
            self._started = True
        self._state["t"] = t
        self._state["psi"] = float(x[5, 0])
        t0 = time.perf_counter()
        u = np.array(self.mpc.make_step(x)).ravel()
        dt = time.perf_counter() - t0
        st = self.mpc.solver_stats
        self.info = {"solve_time_s": dt, "status": st.get("return_status", ""), "failed": not st.get("success", False)}
        return u


def _spin() -> None:  # pragma: no cover - runs in the load process
    while True:
        pass


def _percentiles_ms(ts) -> dict:
    ts = np.asarray(ts[1:]) * 1e3  # the first sample includes one-off set-up (solver memory)
    return {"median_ms": float(np.median(ts)), "p99_ms": float(np.percentile(ts, 99)), "max_ms": float(ts.max())}


def under_load(model, configs: dict, plant, dt: float, n_steps: int = N_STEPS) -> dict:
    """Issue #11 item 4: solve times while the other core is busy.

    The benchmark is pinned to one core (``os.sched_setaffinity``) and a second process spinning
    ``while True: pass`` to the other, for the whole measurement. Per sample both the wall time of
    ``controller.step`` and its CPU time (``time.thread_time``: this thread only, so time the
    scheduler gave to other processes on the same core is not counted) are recorded. On a machine
    shared with other jobs the wall figures include their preemptions; the CPU figures are the
    controller's own cost. Goals: p99 ≤ 5 ms and median ≤ 1.0 ms. A name ending in ``_two_calls`` is
    the same controller with the one-call compiled RTI switched off (the compiled preparation, then
    CasADi's runtime QP interface), its peer: ``cpu_median_over_two_calls`` is their ratio.
    """
    import multiprocessing as mp

    from rovctl.control import nmpc
    from rovctl.control.nmpc import NMPCController

    out: dict = {"how": "bench pinned to one core, a busy-loop process pinned to the other; wall = "
                        "perf_counter, cpu = thread_time per controller.step"}
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    load = None
    if len(cores) >= 2:
        ctx = mp.get_context("fork")
        load = ctx.Process(target=_spin, daemon=True)
        load.start()
        os.sched_setaffinity(load.pid, {cores[1]})
        os.sched_setaffinity(0, {cores[0]})
        out["cores"] = {"bench": cores[0], "load": cores[1]}
    else:
        out["cores"] = "single core: no separate load process"
    fused_solvers = nmpc.FUSED_QP_SOLVERS
    try:
        for name, cfg in configs.items():
            # "_two_calls": the peer of the default, the compiled preparation and CasADi's runtime QP
            # interface called one after the other (what every sample cost before the one-call RTI)
            nmpc.FUSED_QP_SOLVERS = () if name.endswith("_two_calls") else fused_solvers
            ctrl = NMPCController(model, cfg).prepare()
            ref0 = moving_reference(0.0)
            x = np.concatenate([ref0.eta_d + np.array([0.5, -0.5, 0.3, 0.0, 0.0, 0.2]), np.zeros(6)])
            wall, cpu, fails, X, U = [], [], 0, [x.copy()], []
            for k in range(n_steps):
                t = k * dt
                r = moving_reference(t)
                c0, w0 = time.thread_time(), time.perf_counter()
                u = ctrl.step(t, x, r)
                wall.append(time.perf_counter() - w0)
                cpu.append(time.thread_time() - c0)
                fails += int(ctrl.info["failed"])
                U.append(u.copy())
                x = np.array(plant(x, u)).ravel()
                X.append(x.copy())
            run = {"t": np.arange(n_steps + 1) * dt, "X": np.array(X), "U": np.array(U)}
            c = _percentiles_ms(cpu)
            out[name] = {"N": cfg.N, "one_call": ctrl._fused is not None, "wall": _percentiles_ms(wall), "cpu": c,
                         "failures": fails,
                         "tracking_cost": tracking_cost(run, ctrl), "position_rms_m": position_rms(run),
                         "goals_cpu": {"p99_le_5_ms": c["p99_ms"] <= 5.0, "median_le_1_ms": c["median_ms"] <= 1.0}}
    finally:
        nmpc.FUSED_QP_SOLVERS = fused_solvers
        if load is not None:
            load.terminate()
            load.join()
            os.sched_setaffinity(0, set(cores))
    for name in configs:
        peer = out.get(f"{name}_two_calls")
        if peer and name in out:  # the same controller, one compiled call a sample vs two calls
            out[name]["cpu_median_over_two_calls"] = out[name]["cpu"]["median_ms"] / peer["cpu"]["median_ms"]
    return out


#: the survey metrics reported beside the times (the closed loop must not change with a faster solve)
SURVEY_METRICS = ("cross_track_rms_m", "altitude_rms_error_m", "min_altitude_m", "thrust_effort_Ns", "solver_failures",
                  "mission_complete")


def _fly_survey(record: bool) -> tuple[dict, list, object]:
    """The default NMPC survey in this process: (figures, the fused call's inputs of every solve if ``record``,
    the controller's compiled call). With ``record`` the figures hold HPIPM's iteration counts too
    (:func:`_qp_iterations`)."""
    from rovctl.control import nmpc
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import run

    calls: list = []
    fused: list = []
    original = nmpc.NMPCController._solve_rti_fused

    def recording(self, w_guess, par, lbx, ubx):
        if record:
            x_prev = self._x_prev if self._x_prev is not None else np.zeros(12)
            calls.append((w_guess.copy(), par.copy(), lbx.copy(), ubx.copy(), x_prev.copy(), self.u_prev.copy(),
                          float(self._fused_alpha)))
        if not fused:
            fused.extend([self._fused, self])
        return original(self, w_guess, par, lbx, ubx)

    nmpc.NMPCController._solve_rti_fused = recording
    try:
        res = run(load_scenario(ROOT / "scenarios" / "survey.toml", overrides={"controller": {"type": "nmpc"}}))
    finally:
        nmpc.NMPCController._solve_rti_fused = original
    ts = res.data[:, res.columns.index("solve_time_s")]
    ts = ts[np.isfinite(ts) & (ts > 0)]
    m = res.metrics
    fig = {"solves": int(ts.size), "solve_median_us": float(np.median(ts) * 1e6),
           "solve_p95_us": float(np.percentile(ts, 95) * 1e6), "solve_sum_s": float(ts.sum()),
           "loop_time_s": float(m["loop_time_s"]), "loop_over_solve_sum": float(m["loop_time_s"] / ts.sum()),
           "goal_loop_le_1p5_solve": bool(m["loop_time_s"] <= 1.5 * ts.sum()),
           "metrics": {k: m.get(k) for k in SURVEY_METRICS}}
    if record and fused:
        fig["hpipm_iterations"] = _qp_iterations(fused[1], calls[::5])
    return fig, calls, fused[0] if fused else None


def _qp_iterations(ctrl, calls) -> dict:
    """HPIPM's iterations on recorded inputs of the compiled call, through the Python path's Functions (the
    compiled call does not report them): the estimator, the preparation, then CasADi's HPIPM interface with the
    same options — the QP the compiled call solves."""
    prep, qp, sd = ctrl._prep_function(), ctrl._qp(), ctrl._pslices["d"]
    its = []
    for w, par, lbx, ubx, x_prev, u_prev, alpha in calls:
        if alpha > 0:
            par = par.copy()
            par[sd] = np.array(ctrl._estimator(par[sd], x_prev, u_prev, par[:12], alpha)).ravel()
        H, grad, A, g, _ = prep(w, par)
        g = np.array(g).ravel()
        qp(h=H, g=grad, a=A, lba=ctrl._lbg - g, uba=ctrl._ubg - g, lbx=lbx - w, ubx=ubx - w)
        its.append(int(qp.stats()["iter_count"]))
    its = np.array(its)
    return {"qps": int(its.size), "median": float(np.median(its)), "mean": float(its.mean()),
            "p95": float(np.percentile(its, 95)), "max": int(its.max()),
            "histogram": {int(k): int(v) for k, v in zip(*np.unique(its, return_counts=True))}}


def _replay(calls, *libraries) -> list:
    """CPU time (``time.thread_time``) of each compiled call alone on every recorded input, µs; with several
    libraries they take turns on each input, so that a change of the machine's load hits them alike."""
    ts = np.empty((len(libraries), len(calls)))
    for i, args in enumerate(calls):
        for j, fused in enumerate(libraries):
            c0 = time.thread_time()
            fused(*args)
            ts[j, i] = time.thread_time() - c0
    return [{"calls": len(calls), "median_us": float(np.median(t) * 1e6), "p95_us": float(np.percentile(t, 95) * 1e6),
             "library": fused.library.name} for t, fused in zip(ts, libraries)]


def survey() -> dict:
    """The NMPC survey's solve and loop times (and, with ``$ROVCTL_HPIPM_PREFIX``, the wheel's HPIPM as its peer)."""
    prefix = os.environ.get("ROVCTL_HPIPM_PREFIX")
    out: dict = {"how": "default survey, controller.type = nmpc, compiled engine, in this process; solve = wall time "
                        "of controller.step; fused_call = CPU time of the compiled call replayed on the survey's inputs",
                 "hpipm_prefix": prefix}
    if not prefix:
        out["survey"], calls, fused = _fly_survey(record=True)
        out["fused_call"], = _replay(calls, fused)
        return out
    try:
        del os.environ["ROVCTL_HPIPM_PREFIX"]
        out["survey_wheel"], calls, fused_wheel = _fly_survey(record=True)
    finally:
        os.environ["ROVCTL_HPIPM_PREFIX"] = prefix
    out["survey_tuned"], _, fused_tuned = _fly_survey(record=False)
    out["fused_call_wheel"], out["fused_call_tuned"] = _replay(calls, fused_wheel, fused_tuned)
    out["fused_call_tuned_over_wheel"] = out["fused_call_tuned"]["median_us"] / out["fused_call_wheel"]["median_us"]
    out["solve_median_tuned_over_wheel"] = (out["survey_tuned"]["solve_median_us"]
                                            / out["survey_wheel"]["solve_median_us"])
    return out


#: calls ``<fn>`` of a CasADi-generated library on samples of a raw file: rows of [w, p, lbx, ubx, x_prev, u_prev,
#: alpha] (doubles); arguments: library, function, file, nw, np, nu
HARNESS_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include <dlfcn.h>
typedef long long int ci;
typedef int (*fn_t)(const double**, double**, ci*, double*, int);
typedef int (*work_t)(ci*, ci*, ci*, ci*);
int main(int argc, char** argv) {
  char nm[300]; void* h = dlopen(argv[1], RTLD_NOW); if (!h) { puts(dlerror()); return 1; }
  fn_t f = (fn_t) dlsym(h, argv[2]); snprintf(nm, sizeof nm, "%s_work", argv[2]); work_t wk = (work_t) dlsym(h, nm);
  int nw = atoi(argv[4]), np = atoi(argv[5]), nu = atoi(argv[6]), row = 3 * nw + np + 12 + nu + 1;
  FILE* fp = fopen(argv[3], "rb"); fseek(fp, 0, SEEK_END); long n = ftell(fp) / 8 / row; fseek(fp, 0, SEEK_SET);
  double* S = malloc(n * row * 8); if (fread(S, 8, n * row, fp) != (size_t) (n * row)) return 1; fclose(fp);
  ci a, r, i, w; wk(&a, &r, &i, &w);
  const double** arg = calloc(a + 8, sizeof(void*)); double** res = calloc(r + 8, sizeof(void*));
  ci* iw = calloc(i + 1, sizeof(ci)); double* ww = calloc(w + 1, 8);
  double *wn = malloc(nw * 8), cost, d[6], *lx = malloc(nw * 8), *lg = malloc(nw * 8), sum = 0;
  for (long k = 0; k < n; k++) {
    double* s = S + k * row;
    arg[0] = s; arg[1] = s + nw; arg[2] = s + nw + np; arg[3] = s + 2 * nw + np; arg[4] = s + 3 * nw + np;
    arg[5] = s + 3 * nw + np + 12; arg[6] = s + 3 * nw + np + 12 + nu;
    res[0] = wn; res[1] = &cost; res[2] = d; res[3] = lx; res[4] = lg;
    if (f(arg, res, iw, ww, 0)) printf("sample %ld failed\n", k);
    sum += cost;
  }
  printf("samples %ld cost sum %.10g\n", n, sum);
  return 0;
}
"""


def _callgrind_split(path: Path, n: int) -> dict:
    """Inclusive instructions per call of the named parts, from callgrind_annotate."""
    import re
    import subprocess

    text = subprocess.run(["callgrind_annotate", "--inclusive=yes", str(path)], capture_output=True, text=True).stdout
    inc = {}
    for m in re.finditer(r"^\s*([\d,]+) \([^)]*\)\s+\?\?\?:(\S+)", text, re.M):
        inc.setdefault(m.group(2).replace(".constprop.0", ""), int(m.group(1).replace(",", "")))
    total = inc.get("nmpc_rti", 0)
    hpipm = inc.get("d_ocp_qp_ipm_solve", 0)
    glue = inc.get("nmpc_rti_hpipm_solve", 0) - hpipm
    parts = {"total": total, "hpipm_ipm": hpipm, "hpipm_riccati": inc.get("d_ocp_qp_fact_solve_kkt_step", 0),
             "conic_glue": glue, "preparation_and_estimator": total - inc.get("nmpc_rti_hpipm_solve", 0)}
    return {k: {"instructions_per_call": v / n, "fraction": v / total if total else float("nan")} for k, v in parts.items()}


def callgrind() -> dict:
    """Instructions per compiled call on 50 of the survey's logged inputs (wheel's HPIPM, and the prefix's)."""
    import shutil
    import subprocess
    import tempfile

    if not (shutil.which("valgrind") and shutil.which("gcc") and shutil.which("callgrind_annotate")):
        return {"skipped": "needs valgrind and gcc"}
    prefix = os.environ.get("ROVCTL_HPIPM_PREFIX")
    libs = {}
    try:
        os.environ.pop("ROVCTL_HPIPM_PREFIX", None)
        _, calls, libs["wheel"] = _fly_survey(record=True)
    finally:
        if prefix:
            os.environ["ROVCTL_HPIPM_PREFIX"] = prefix
    if prefix:  # the same survey's controller, its call linked against the prefix
        _, _, libs["tuned"] = _fly_survey(record=False)
    out: dict = {"samples": "survey solves 1000-1049 (3 HPIPM iterations each)", "valgrind": "callgrind, Ir"}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows = np.array([np.concatenate([a[0], a[1], a[2], a[3], a[4], a[5], [a[6]]]) for a in calls[1000:1050]])
        rows.astype("<f8").tofile(tmp / "samples.bin")
        (tmp / "harness.c").write_text(HARNESS_C)
        subprocess.run(["gcc", "-O2", "-o", str(tmp / "harness"), str(tmp / "harness.c"), "-ldl"], check=True)
        nw, npar, nu = len(calls[0][0]), len(calls[0][1]), len(calls[0][5])
        for name, lib in libs.items():
            cg = tmp / f"{name}.out"
            subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}", "--toggle-collect=nmpc_rti",
                            str(tmp / "harness"), str(lib.library), "nmpc_rti", str(tmp / "samples.bin"), str(nw),
                            str(npar), str(nu)], capture_output=True, check=True)
            out[name] = _callgrind_split(cg, len(rows))
    return out


def run() -> dict:
    """Measure every variant; returns the JSON-ready figures."""
    import casadi as ca

    from rovctl import VesselModel, load_vessel
    from rovctl.control.nmpc import NMPCConfig, NMPCController

    params = load_vessel(ROOT / "models" / "minerva.toml")
    model = VesselModel(params, "thesis")
    base = NMPCConfig.from_file(ROOT / "mpc" / "default.toml")
    variants = {
        "rti_hpipm_compiled": base.replace(solver="rti", qp_solver="hpipm", compile=True),
        "rti_hpipm": base.replace(solver="rti", qp_solver="hpipm", compile=False),
        "rti_osqp_compiled": base.replace(solver="rti", qp_solver="osqp", compile=True),
        "sqpmethod_hpipm_1iter": base.replace(solver="sqp", qp_solver="hpipm", max_iter=1),
        "ipopt": base.replace(solver="ipopt", max_iter=500, tol=1e-8),
        # the rate term on every u_k − u_{k−1} (as do-mpc's rterm): the same problem as do-mpc's
        "rti_hpipm_compiled_rate_horizon": base.replace(solver="rti", qp_solver="hpipm", compile=True,
                                                        rate_on="horizon"),
        "ipopt_rate_horizon": base.replace(solver="ipopt", max_iter=500, tol=1e-8, rate_on="horizon"),
    }
    out: dict = {"N": base.N, "dt_s": base.dt, "n_steps": N_STEPS, "plant": f"model, RK4 x{PLANT_SUBSTEPS}",
                 "variants": {}}
    runs = {}
    ref_ctrl = None
    plant = make_plant(model, base.dt)
    only = [v.strip() for v in os.environ.get("ROVCTL_BENCH_NMPC_ONLY", "").split(",") if v.strip()]
    for name, cfg in variants.items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        ctrl = NMPCController(model, cfg)
        if cfg.compile:
            ctrl.prepare()  # compile (or load from the cache) before timing
        build = time.perf_counter() - t0
        r = closed_loop(ctrl, plant, base.dt)
        runs[name] = r
        ref_ctrl = ref_ctrl or ctrl  # the default set-up: gives the weights, P and bounds to do-mpc
        lo = np.min(r["U"] - ctrl.u_min)
        hi = np.max(r["U"] - ctrl.u_max)
        out["variants"][name] = {
            **_times(r["solve_time_s"]),
            "build_s": build,
            "failures": r["failures"],
            "max_bound_violation_N": float(max(0.0, -lo, hi)),
            "tracking_cost": tracking_cost(r, ctrl),
            "position_rms_m": position_rms(r),
        }
        if cfg.solver == "rti":
            ph = r["phases_s"][1:] * 1e3
            out["variants"][name]["preparation_median_ms"] = float(np.median(ph[:, 0]))
            out["variants"][name]["feedback_median_ms"] = float(np.median(ph[:, 1]))
    if not only or "survey" in only:
        out["survey"] = survey()
    if "callgrind" in only:
        out["callgrind"] = callgrind()
    if not only or "under_load" in only:
        out["under_load"] = under_load(model, {
            "rti_hpipm_compiled": variants["rti_hpipm_compiled"],
            "rti_hpipm_compiled_two_calls": variants["rti_hpipm_compiled"],
            "rti_hpipm_compiled_N15": variants["rti_hpipm_compiled"].replace(N=15),
            "rti_hpipm_compiled_N10": variants["rti_hpipm_compiled"].replace(N=10),
        }, plant, base.dt)
    if only and "do_mpc_default" not in only:
        out["casadi"] = ca.__version__
        return out
    try:
        import do_mpc

        t0 = time.perf_counter()
        dm = DoMPCController(model, base, ref_ctrl)
        build = time.perf_counter() - t0
        r = closed_loop(dm, plant, base.dt)
        out["variants"]["do_mpc_default"] = {**_times(r["solve_time_s"]), "build_s": build,
                                             "failures": r["failures"], "tracking_cost": tracking_cost(r, ref_ctrl),
                                             "position_rms_m": position_rms(r),
                                             "version": do_mpc.__version__}
    except ImportError:
        out["variants"]["do_mpc_default"] = {"skipped": "do-mpc not installed (pip install -e '.[bench]')"}
    v = out["variants"]
    # each variant against IPOPT to convergence on its own problem (do-mpc: the rate-horizon one)
    for name in v:
        ref = "ipopt_rate_horizon" if ("rate_horizon" in name or name.startswith("do_mpc")) else "ipopt"
        if "tracking_cost" in v[name] and ref in v:
            v[name]["tracking_cost_vs_ipopt"] = v[name]["tracking_cost"] / v[ref]["tracking_cost"] - 1.0
            v[name]["tracking_reference"] = ref
    rti = v["rti_hpipm_compiled"]
    rti_h = v.get("rti_hpipm_compiled_rate_horizon", rti)
    if "median_ms" in v["do_mpc_default"]:
        out["do_mpc_over_rti_median"] = v["do_mpc_default"]["median_ms"] / rti["median_ms"]
        out["do_mpc_over_rti_same_problem_median"] = v["do_mpc_default"]["median_ms"] / rti_h["median_ms"]
    out["goals"] = {
        "rti_median_le_1p5_ms": rti["median_ms"] <= 1.5,
        "rti_max_le_5_ms": rti["max_ms"] <= 5.0,
        "do_mpc_ratio_ge_25": out.get("do_mpc_over_rti_median", 0.0) >= 25.0,
        "do_mpc_ratio_same_problem_ge_25": out.get("do_mpc_over_rti_same_problem_median", 0.0) >= 25.0,
        "rti_tracking_within_5pct_of_ipopt": abs(rti["tracking_cost_vs_ipopt"]) <= 0.05,
    }
    out["casadi"] = ca.__version__
    return out


if __name__ == "__main__":  # pragma: no cover - manual run
    import json

    print(json.dumps(run(), indent=2))
