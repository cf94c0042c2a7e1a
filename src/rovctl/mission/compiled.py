"""The compiled engine: the laws' own step Functions composed into one controller period, in C.

Every law of the loop is one named CasADi Function (:mod:`rovctl.stepping`): the guidance's
(:func:`rovctl.guidance.waypoint.waypoint_step_function`, LOS, ILOS), the MRAC's
(:func:`rovctl.control.mrac.mrac_step_function`), the plant's RK4 period (:class:`rovctl.vessel.plant.Plant`),
and for surveys the bottom following, the allocation, the thruster chain, the current and the supervisor.
This module builds the runtime objects exactly as the Python engine does, takes their Functions and
initial states, and composes them symbolically in the order the Python engine calls them; a chunk of
samples is a C loop over that period step (the run's constants — θ, M(θ)⁻¹, gains, the seabed — passed by
reference, each sample's row written straight into the run's log of rows) and :class:`ChunkedLoop`
compiles it once (cached by the digest of the step itself). Nothing here re-implements a law, so the engines agree to
rounding (``tests/test_engines.py``: 1e-9 over every shipped scenario both run, whole missions).

:func:`rovctl.mission.simulate.run` chooses this engine automatically where it applies (:func:`eligible`);
a survey flown by the NMPC runs its solver in Python between compiled calls, one per solve
(:class:`ThrustSurveyLoop`: everything around the solve composed as above); the other missions flown by the
MRAC — on the measurements, with thrusters, a current, an applied tether force and its load cell, or an
excitation manoeuvre — are :class:`MissionLoop`'s; scenarios that need Python in the loop (the MoorDyn
tether, the observer) run on the Python engine, and ``engine="compiled"`` says why not.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np

from ..io import write_text
from ..control.mrac import MRAC
from ..guidance.reference import REFERENCE_NAMES
from .loop import generalised_actuation_function
from .supervisor import CONDITIONS

__all__ = ["family", "eligible", "SURVEY_VALUE_FIELDS", "warm_key", "ChunkedLoop", "RowLog", "thesis_step_function",
           "ThesisLoop", "SurveyLoop", "ThrustSurveyLoop", "MissionLoop"]


def family(s) -> tuple[str | None, str]:
    """Which compiled family scenario ``s`` belongs to ("thesis", "mission", "survey" or "survey_nmpc"), or None
    and why not.

    Python stays in the loop for the MoorDyn tether and the observer; the thesis family is waypoint
    guidance with generalised actuation on the true state; the mission family is every other mission
    without a survey flown by the MRAC (:class:`MissionLoop`: waypoints or an excitation manoeuvre, on
    the true state or the measurements, allocated thrusters, currents, an applied tether force and the
    load cell's feed-forward); the survey family is bottom following with LOS / ILOS guidance,
    QP/pinv/thesis allocation, thrusters, currents and faults, with the MRAC composed into the step;
    "survey_nmpc" is the same survey flown by the NMPC, whose solver is called from Python between
    compiled calls (:class:`ThrustSurveyLoop`).
    """
    common = [
        (s.controller_type in ("mrac", "nmpc"),
         f"the {s.controller_type} controller's step Function is not composed into the compiled loop yet"),
        (s.controller_type != "nmpc" or s.survey is not None,
         "the NMPC runs on the compiled engine in surveys only (waypoint missions run in Python)"),
        (s.state_source != "observer", "the controller uses the observer (Python in the loop)"),
        (s.plant.umbilical != "moordyn", "the MoorDyn tether runs in Python"),
        (s.guidance is not None or s.excitation is not None, "no guidance"),
    ]
    for ok, why in common:
        if not ok:
            return None, why
    if s.survey is None:
        thesis = [
            s.state_source == "true", s.plant.actuation == "generalised", s.guidance is not None
            and s.guidance.type == "waypoints", abs(s.thrust_dt - s.controller_dt) < 1e-12, s.current is None,
            not s.faults.failures, s.plant.thruster_time_constant == 0.0, s.tether_force is None,
            s.feed_forward == "none", s.excitation is None,
        ]
        if all(thesis):
            return "thesis", ""
        checks = [
            (s.excitation is not None or s.guidance.type == "waypoints", "line guidance without a survey runs in Python"),
            (not s.faults.failures, "faults without a survey run in Python"),
        ]
        family_name = "mission"
    else:
        checks = [
            (s.state_source == "true", "a survey on the measurements runs in Python"),
            (s.tether_force is None, "an applied tether force in a survey runs in Python"),
            (s.feed_forward == "none", "the tether feed-forward in a survey runs in Python"),
            (s.excitation is None, "an excitation manoeuvre in a survey runs in Python"),
            (s.plant.actuation != "generalised", "a survey with generalised actuation runs in Python"),
            (s.guidance.type in ("los", "ilos"), "a survey with waypoint guidance runs in Python"),
        ]
        family_name = "survey_nmpc" if s.controller_type == "nmpc" else "survey"
    for ok, why in checks:
        if not ok:
            return None, why
    return family_name, ""


def eligible(s) -> tuple[bool, str]:
    """Whether scenario ``s`` can run on the compiled engine, and why not if it cannot."""
    name, why = family(s)
    return name is not None, why


def thesis_step_function(guidance_fn: ca.Function, mrac_fn: ca.Function, plant_fn: ca.Function,
                          waypoint_reached: int) -> ca.Function:
    """One controller period of the thesis-simulation family (waypoints, MRAC on the true state, τ limits).

    ``thesis_step(z, u, theta_true[nθp], plant_mass_inverse[6×6], gains[24], gamma[nθ], dead_zone, sigma,
    theta_0[nθ], theta_min[nθ], theta_max[nθ], dt, tau_max[6]) -> (z_next, row)`` with z = (plant state x (12,),
    guidance state (ng,), θ̂ (nθ,)) and ``u`` an unused (1,) input (no draws in this family). The order is
    the Python engine's: guidance on the state, MRAC, τ clipped per DOF, the plant over the period. ``row``
    = (x, η_d, ν_d, τ applied, θ̂ used, waypoint, τ commanded, done, waypoints reached). ``mrac_fn`` is the
    controller's own law (:attr:`rovctl.control.mrac.MRAC.function`, its options built in), never rebuilt here;
    ``plant_fn`` is the plant's :attr:`~rovctl.vessel.plant.Plant.period_function` (M(θ)⁻¹ an input: the
    run's constant, computed once by the plant object, not once per sample).
    """
    nth = mrac_fn.size1_in(5)  # θ̂
    ng = guidance_fn.nnz_in(0)
    z = ca.MX.sym("z", 12 + ng + nth)
    u = ca.MX.sym("u", 1)
    th_true = ca.MX.sym("theta_true", plant_fn.sparsity_in(2))
    m_inv = ca.MX.sym("plant_mass_inverse", plant_fn.sparsity_in(5))
    consts = [ca.MX.sym("gains", 24), ca.MX.sym("gamma", nth), ca.MX.sym("dead_zone"), ca.MX.sym("sigma"),
              ca.MX.sym("theta_0", nth), ca.MX.sym("theta_min", nth), ca.MX.sym("theta_max", nth), ca.MX.sym("dt")]
    tau_max = ca.MX.sym("tau_max", 6)
    x, g, th = z[0:12], z[12:12 + ng], z[12 + ng:]
    g_next, ref = guidance_fn(g, x[0:6], x[6:12], 0, 0)
    eta_d, eta_dot_d, eta_ddot_d, nu_d = ref[0:6], ref[6:12], ref[12:18], ref[18:24]
    tau, th_next, _, _ = mrac_fn(x, eta_d, eta_dot_d, eta_ddot_d, nu_d, th, 0, *consts)
    tau_applied = generalised_actuation_function()(tau, tau_max)
    x_next = plant_fn(x, tau_applied, th_true, ca.DM.zeros(3), ca.DM.zeros(6), m_inv)
    row = ca.vertcat(x, eta_d, nu_d, tau_applied, th, ref[24], tau, ref[27], g_next[waypoint_reached])
    names = ["z", "u", "theta_true", "plant_mass_inverse", "gains", "gamma", "dead_zone", "sigma", "theta_0", "theta_min", "theta_max",
             "dt", "tau_max"]
    return ca.Function("thesis_step", [z, u, th_true, m_inv, *consts, tau_max], [ca.vertcat(x_next, g_next, th_next), row],
                       names, ["z_next", "row"])


class ThesisLoop:
    """The thesis-simulation family on the compiled engine, from the runtime objects the Python engine uses.

    Parameters
    ----------
    guidance : WaypointGuidance
        Reset at the scenario's η₀ (its step Function is prepared for ``dt``).
    mrac : MRAC
        The controller object (θ̂₀, Γ, bounds, gains), so both engines start identically.
    plant : Plant
        The truth plant (its period Function, θ and initial state).
    tau_max : ndarray, shape (6,)
        Per-DOF limits of generalised actuation.
    dt : float
        Controller period, s.
    chunk : int
        Samples per compiled call: a C loop over that many calls of the step (:class:`ChunkedLoop`, the
        constants by reference).
    """

    NAME = "rovctl_thesis_loop"

    def __init__(self, guidance, mrac: MRAC, plant, tau_max, dt: float, chunk: int = 500, scenario=None):
        from ..guidance.waypoint import WAYPOINT_STATE

        constants = [plant.theta, plant.mass_inverse, *mrac._constants(), tau_max]
        # the same scenario again (``scenario`` given): its library, found without building the step
        path = _warm_path(self.NAME, warm_key(scenario, "thesis", chunk)) if scenario is not None else None
        record = json.loads(path.read_text()) if path is not None and path.exists() else None
        self.loop = ChunkedLoop.load(record, constants) if record is not None else None
        if self.loop is None:
            gfn = guidance.prepare(dt)
            # every part is SX: one SX step, as one straight-line C function (no calls between the laws; the
            # compiler shares the trigonometry of the pose between them)
            # ``cse``: the laws' shared subexpressions once (cos ψ of the guidance, the MRAC and the plant's
            # first stage): the same operations on the same operands, so the same values
            step = thesis_step_function(gfn, mrac.function, plant.period_function,
                                        WAYPOINT_STATE.index("reached")).expand("thesis_step", {"cse": True})
            self.loop = ChunkedLoop(self.NAME, step, constants, chunk)
            if path is not None:
                write_text(path, json.dumps(self.loop.record()))
        self.z = np.concatenate([plant.x, guidance.state, mrac.theta_hat])
        if self.z.size != self.loop.n_z:
            raise RuntimeError(f"the thesis loop's state has {self.z.size} entries, its library {self.loop.n_z}")
        self.n_theta = mrac.model.n_theta
        self.chunk = self.loop.chunk
        self._u = np.zeros((1, self.chunk))

    def run_chunk(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Advance ``chunk`` samples; return their rows (chunk × n_row): written into ``rows`` if given
        (:meth:`RowLog.next`), else a view of the loop's buffer that the next call overwrites."""
        self.z, rows = self.loop.run_chunk(self.z, self._u, rows)
        return rows


class _Layout:
    """Named segments of one stacked vector (the composed state, a sample's inputs, a row)."""

    def __init__(self):
        self.slices: dict[str, slice] = {}
        self.size = 0

    def add(self, name: str, n: int) -> None:
        self.slices[name] = slice(self.size, self.size + int(n))
        self.size += int(n)

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def pairs(self) -> list:
        """[(name, size), …] in order: what :meth:`from_pairs` rebuilds the layout from."""
        return [[k, v.stop - v.start] for k, v in self.slices.items()]

    @classmethod
    def from_pairs(cls, pairs) -> "_Layout":
        out = cls()
        for name, n in pairs:
            out.add(name, n)
        return out


#: Scenario fields that reach the survey loop's step only as *values* — its inputs and constants (the
#: plant's θ, the current's samples, the sonar's draws, the seabed's depths drawn from the seed), never
#: its graph. :func:`warm_key` leaves them out for the survey and mission families, so a
#: campaign's sample that changes only these (the robustness dimensions) loads the compiled library
#: without building the step. ``tests/test_engines.py`` (surveys) and ``tests/test_engines_families.py``
#: (missions) vary each one and check that the step's own serialised digest does not change — a field
#: listed here wrongly fails those tests, not a run.
SURVEY_VALUE_FIELDS = (
    ("scenario", "name"), ("scenario", "description"), ("scenario", "seed"),
    ("plant", "parameter_error"), ("plant", "theta"),
    ("current",),
    ("sensors", "sonar", "dropout_probability"),
)


def _without(d: dict, fields) -> dict:
    """A copy of the nested dict ``d`` without the entries at the key paths ``fields``."""
    import copy

    out = copy.deepcopy(d)
    for path in fields:
        node = out
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
            if node is None:
                break
        if isinstance(node, dict):
            node.pop(path[-1], None)
    return out


def warm_key(s, kind: str, chunk: int) -> str:
    """The key of a scenario's compiled loop by what its graph is built from: rovctl's source, the CasADi
    and numpy versions, the resolved scenario (less, for the survey and mission families,
    :data:`SURVEY_VALUE_FIELDS`, which enter the step as values) and the bytes of every file it read.

    The same scenario run again — or a campaign sample differing only in value fields — finds its
    library without building the step's graph; a structurally changed scenario misses and builds, then
    finds the library by the digest of the step itself.
    """
    import hashlib
    import json
    from pathlib import Path

    from ..vessel.codegen import _source_digest
    from .scenario import scenario_to_dict

    d = scenario_to_dict(s)
    if kind in ("survey", "survey_thrust", "mission"):
        d = _without(d, SURVEY_VALUE_FIELDS)
    h = hashlib.sha256()
    h.update(json.dumps({"kind": kind, "chunk": int(chunk), "source": _source_digest(), "numpy": np.__version__,
                         "scenario": d}, sort_keys=True, default=str).encode())
    for f in s.input_files:
        h.update(str(f).encode())
        h.update(Path(f).read_bytes())
    return h.hexdigest()[:24]


def _warm_path(name: str, key: str):
    from ..vessel.codegen import cache_dir

    return cache_dir() / f"{name}_warm_{key}.json"


class SurveyLoop:
    """A survey (or any mission of the survey family) on the compiled engine.

    The runtime objects are the Python engine's (:func:`rovctl.mission.simulate._assemble`); their step
    Functions are composed here in the order :func:`rovctl.mission.simulate._run_python` calls them:

    1. failures due at this sample (a schedule worked out before the run: the failed mask, the switch to
       the shadow integral LOS after a lateral failure, the supervisor's ``actuation_lost``);
    2. bottom following (ping, plane fit, look-ahead) from the true pose (the sonars) and the controller's;
    3. the guidance (and the shadow ILOS) in mission mode; the supervisor; on a resume, the guidance
       resumed and stepped again in the same sample;
    4. the MRAC; the allocation at thrust instants and the thruster chain;
    5. the row; the plant over the period with the current's next value (stepped by the current object).

    Everything drawn from the seed (sonar noise and drop-outs by ping, the current's normals) is drawn by
    the same objects in the same order as the Python engine and enters as a sample's inputs.
    """

    NAME = "rovctl_survey_loop"
    #: samples per compiled call (a C loop over that many steps): 400 keeps the Python between the calls
    #: (the draws, the stops, the inputs) under a fifth of the loop's time on the default survey
    CHUNK = 400

    def __init__(self, L, chunk: int | None = None):
        chunk = self.CHUNK if chunk is None else int(chunk)
        self.L = L
        self.dt = L.dt
        mrac, bottom = L.controller, L.bottom
        constants = [L.plant.theta, L.plant.mass_inverse, *mrac._constants(), bottom.values_input(L.seabed)]
        self._load_or_build(L, "survey", chunk, constants)
        self._initial_state(L, [mrac.theta_hat], [np.zeros(6)])

    def _load_or_build(self, L, kind: str, chunk: int, constants) -> None:
        """The scenario's library: recorded under :func:`warm_key` (the same scenario again, found without
        building the step), else composed, compiled (or fetched by the step's digest) and recorded."""
        path = _warm_path(self.NAME, warm_key(L.s, kind, chunk))
        record = json.loads(path.read_text()) if path.exists() else None
        self.loop = ChunkedLoop.load(record["loop"], constants) if record is not None else None
        if self.loop is not None:
            self.Z, self.U, self.R = (_Layout.from_pairs(record[k]) for k in ("Z", "U", "R"))
        else:
            self._build(L, chunk, constants)
            write_text(path, json.dumps({"loop": self.loop.record(), "Z": self.Z.pairs(), "U": self.U.pairs(),
                                         "R": self.R.pairs()}))
        self.chunk = self.loop.chunk

    def _initial_state(self, L, adaptive, held) -> None:
        """z at the run's start, in the layout ``Z`` (``adaptive``: the controller's states after the ILOS's;
        ``held``: the loop's held command after the floor flag)."""
        vc0 = L.current.velocity if L.current is not None else np.zeros(3)
        gi0 = L.ilos.state if L.ilos is not None else np.zeros(0)
        self.z = np.concatenate([L.plant.x, L.guidance.state, gi0, *adaptive, L.bottom.state, L.act.state, vc0,
                                 L.supervisor.state, [0.0], *held])
        if self.z.size != self.Z.size:
            raise RuntimeError(f"the survey loop's state has {self.z.size} entries, its library {self.Z.size}")

    def _build(self, L, chunk: int, constants) -> None:
        """Compose the laws' Functions into the period step and compile (or fetch) its chunk."""
        step = self.compose(L)
        self.loop = ChunkedLoop(self.NAME, step, constants, chunk)

    def compose(self, L) -> ca.Function:
        """The period step ``survey_step(z, u, theta_true, plant_mass_inverse, gains, …, seabed) -> (z_next, row)`` of the
        runtime objects ``L``, its layouts in ``Z``, ``U`` and ``R`` (nothing compiled). For a thrust controller
        also ``ctrl`` (what it is given: x_ctrl, ref) and the step split at its call, ``pre(z, u, …) -> carry``
        (carry = x_ctrl, ref, then what the rest uses of the sample before the call) and ``post(z, u, …,
        carry) -> (z_next, row)``."""
        s, dt = L.s, L.dt
        mrac, act, bottom, sup = L.controller, L.act, L.bottom, L.supervisor
        # a thrust controller (the NMPC) is not composed: its output enters as the sample's input ``out``
        thrust = mrac.outputs != "tau"
        n, nb = len(act.chain.names), bottom.sonar.n
        gfn = L.guidance.prepare(dt)
        ifn = L.ilos.prepare(dt) if L.ilos is not None else None
        bottom.prepare(L.seabed, dt)
        bfn = bottom.function
        if sup.function is None or sup._dt != dt:
            sup._build(dt)
        sfn = sup.function
        afn = act.step_function(dt)
        nth = 0 if thrust else mrac.model.n_theta

        Z = _Layout()
        # the MRAC's θ̂ and its held τ_cmd are states of the loop; a thrust controller holds its own in Python
        for name, size in (("x", 12), ("g", gfn.nnz_in(0)), ("gi", ifn.nnz_in(0) if ifn is not None else 0),
                           *(() if thrust else (("th", nth),)), ("b", bfn.nnz_in(0)), ("a", afn.nnz_in(0)),
                           ("vc", 3), ("sv", sfn.nnz_in(0)),
                           ("ffs", 1), *(() if thrust else (("tau_cmd", 6),))):
            Z.add(name, size)
        U = _Layout()
        # the thrust controller's inputs: its held output (n,) N and its last solve's failure (the supervisor's
        # "solver" status); the MRAC's underactuated flag is its own law's input, not the NMPC's
        per_law = (("solver", 1), ("out", n)) if thrust else (("under", 1),)
        for name, size in (("t", 1), ("ping", 1), ("outage", 1), ("noise", nb), ("dropout", nb), ("vc_next", 3),
                           ("failed", n), ("lateral", 1), *per_law, ("act_lost", 1), ("command", 1)):
            U.add(name, size)
        self.Z, self.U = Z, U

        z = ca.MX.sym("z", Z.size)
        u = ca.MX.sym("u", U.size)
        pfn = L.plant.period_function
        th_true = ca.MX.sym("theta_true", pfn.sparsity_in(2))
        m_inv = ca.MX.sym("plant_mass_inverse", pfn.sparsity_in(5))
        mc = [] if thrust else [
            ca.MX.sym("gains", 24), ca.MX.sym("gamma", nth), ca.MX.sym("dead_zone"), ca.MX.sym("sigma"),
            ca.MX.sym("theta_0", nth), ca.MX.sym("theta_min", nth), ca.MX.sym("theta_max", nth), ca.MX.sym("dt")]
        values = ca.MX.sym("seabed", bfn.sparsity_in(bfn.n_in() - 1))
        Zs = {k: z[v] for k, v in Z.slices.items()}
        Us = {k: u[v] for k, v in U.slices.items()}
        x = Zs["x"]
        eta, nu = x[0:6], x[6:12]
        x_ctrl = x  # the true state: this family has no observer in the loop

        # 2. bottom following
        bo = bfn(Zs["b"], Us["ping"], Us["outage"], eta, x_ctrl[0:6], x_ctrl[6:12], Us["noise"], Us["dropout"],
                 values)
        b_next, z_ref, alt_est, depth_est, has_est, valid = bo[0], bo[1], bo[3], bo[4], bo[5], bo[6]
        on_grid = bo[9]
        depth_true = ca.if_else(on_grid > 0.5, bo[7], np.nan)  # off the seabed map: NaN, as off_map_fraction counts
        alt_true = ca.if_else(on_grid > 0.5, bo[8], np.nan)

        # 3. guidance (the shadow ILOS takes over after a lateral failure), supervisor, resume
        lateral = Us["lateral"]
        g1, ref_g = gfn(Zs["g"], x_ctrl[0:6], x_ctrl[6:12], z_ref, 1)
        if ifn is not None:
            gi1, ref_i = ifn(Zs["gi"], x_ctrl[0:6], x_ctrl[6:12], z_ref, 1)
            ref1 = ca.if_else(lateral > 0.5, ref_i, ref_g)
        else:
            ref1 = ref_g
        mode0 = Zs["sv"][0]
        mission0 = mode0 < 0.5
        pose_ref = ca.vertcat(x_ctrl[0:6], ca.DM.zeros(22))
        ref_in = ca.if_else(mission0, ref1, pose_ref)
        monitored = ca.DM([1.0 if c in ("altitude_lost", "solver") else 0.0 for c in CONDITIONS])
        status = ca.vertcat(*[(1 - valid) if c == "altitude_lost" else Us["solver"] if (thrust and c == "solver")
                              else ca.DM(0.0) for c in CONDITIONS])
        ffs = ca.fmax(Zs["ffs"], valid)  # the floor is judged from the sonar once a valid estimate was seen
        so = sfn(Zs["sv"], Us["t"], ref_in, x_ctrl, status, monitored, ca.if_else(valid > 0.5, depth_est, 0),
                 valid, ca.if_else(valid > 0.5, alt_est, 0), ffs, Us["act_lost"])
        sv_next, ref_sv, mode1, resume, events, finished = so
        # the resumed guidance, a Function of its own inputs: evaluated only at a resume sample (a Switch in the
        # C, whose branch receives the sample's values — it does not recompute what led to them)
        rg, rgi, reta, rnu, rz, rlat = (ca.MX.sym(k, size) for k, size in (
            ("g", Z["g"].stop - Z["g"].start), ("gi", Z["gi"].stop - Z["gi"].start), ("eta", 6), ("nu", 6), ("z_ref", 1),
            ("lateral", 1)))
        g_r, ref_gr = gfn(L.guidance.resume_function(rg, reta), reta, rnu, rz, 1)
        if ifn is not None:
            gi_r, ref_ir = ifn(L.ilos.resume_function(rgi, reta), reta, rnu, rz, 1)
            ref_r = ca.if_else(rlat > 0.5, ref_ir, ref_gr)
        else:
            ref_r = ref_gr
        parts_r = [g_r] + ([gi_r] if ifn is not None else []) + [ref_r]
        n_r = sum(v.numel() for v in parts_r)
        r_args = [rg, rgi, reta, rnu, rz, rlat]
        resume_fn = ca.Function("guidance_resumed", r_args, [ca.vertcat(*parts_r)])
        no_resume = ca.Function("guidance_not_resumed", r_args, [ca.DM.zeros(n_r)])
        resumed = ca.Function.if_else("guidance_resume_if", resume_fn, no_resume)(
            resume > 0.5, Zs["g"], Zs["gi"], x_ctrl[0:6], x_ctrl[6:12], z_ref, lateral)
        n_g, n_gi = g_r.numel(), (gi_r.numel() if ifn is not None else 0)
        g_r, ref_r = resumed[0:n_g], resumed[n_g + n_gi:]
        gi_r = resumed[n_g:n_g + n_gi] if ifn is not None else None
        ref = ca.if_else(resume > 0.5, ref_r, ca.if_else(mode1 < 0.5, ref1, ref_sv))
        g_next = ca.if_else(mission0, g1, ca.if_else(resume > 0.5, g_r, Zs["g"]))
        gi_next = ca.if_else(mission0, gi1, ca.if_else(resume > 0.5, gi_r, Zs["gi"])) if ifn is not None else Zs["gi"]

        # 4. MRAC, allocation and thrusters (a thrust controller: its output, from Python, to the thrusters)
        eta_d, eta_dot_d, eta_ddot_d, nu_d = ref[0:6], ref[6:12], ref[12:18], ref[18:24]
        if thrust:
            # what the controller is given at this sample, before its call: the state and the reference
            self.ctrl = ca.Function("survey_controller_inputs", [z, u, th_true, m_inv, values], [x_ctrl, ref],
                                    ["z", "u", "theta_true", "plant_mass_inverse", "seabed"], ["x_ctrl", "ref"])
            a_next, tau_applied, u_thr, rpm = afn(Zs["a"], Us["out"], Us["failed"], Us["command"])
        else:
            tau, th_next, _, _ = mrac.function(x_ctrl, eta_d, eta_dot_d, eta_ddot_d, nu_d, Zs["th"],
                                                                Us["under"], *mc)
            a_next, tau_applied, u_thr, rpm = afn(Zs["a"], tau, Us["failed"], Us["command"])
            tau_cmd = ca.if_else(Us["command"] > 0.5, tau, Zs["tau_cmd"])

        # 5. the row (truth: the true pose against the true seabed), the current, the plant
        on_line = ref[25]
        cross_g = L.guidance.cross_track_function(g_next, eta)[0]
        if ifn is not None:
            cross_true = ca.if_else(lateral > 0.5, L.ilos.cross_track_function(gi_next, eta)[0], cross_g)
        else:
            cross_true = cross_g
        # the current does not depend on the vehicle: its own object steps it (its Function, its seeded
        # draws) before each chunk, and the sample's v_c(t + dt) enters as an input — so a campaign's sampled
        # currents change inputs, not the compiled code
        vc_next = Us["vc_next"]
        x_next = pfn(x, tau_applied, th_true, vc_next, ca.DM.zeros(6), m_inv)
        del nu
        nan = ca.DM(np.nan)
        R = _Layout()
        row_parts = []
        # the thrust controller's θ̂ (none) and τ_cmd = T u_cmd (Actuation.command, in Python) are not rows
        adaptive = () if thrust else (("theta", Zs["th"]),)
        commanded = () if thrust else (("tau_cmd", tau_cmd),)
        estimate = () if thrust else (("th_next", th_next),)
        for name, expr in (("x", x), ("eta_d", eta_d), ("nu_d", nu_d), ("tau", tau_applied), ("u", u_thr),
                           ("rpm", rpm), *adaptive, ("waypoint", ref[24]), *commanded,
                           ("vc", Zs["vc"][0:2]), ("mode", mode1), ("seabed_depth", depth_true),
                           ("altitude", alt_true), ("altitude_est", ca.if_else(has_est > 0.5, alt_est, nan)),
                           ("altitude_ref", ca.if_else(on_line > 0.5, s.survey.altitude, nan)),
                           ("cross_track", ca.if_else(on_line > 0.5, cross_true, nan)), ("on_line", on_line),
                           ("done", ref[27]), ("finished", finished), ("events", events), ("mode0", mode0),
                           ("sv_next", sv_next), ("g_next", g_next), ("gi_next", gi_next), *estimate,
                           ("x_next_finite", _all_finite(x_next))):
            R.add(name, expr.numel())
            row_parts.append(expr)
        self.R = R
        if thrust:
            z_next = ca.vertcat(x_next, g_next, gi_next, b_next, a_next, vc_next, sv_next, ffs)
            row = ca.vertcat(*row_parts)
            # the step split at the controller's call: ``pre`` is the sample up to it (sections 1–3: what the
            # controller is given first, then everything of them that the rest of the sample uses), ``post``
            # the rest with those values as its input ``carry`` — the same nodes, cut (graph_substitute)
            before = ("mode", "seabed_depth", "altitude", "altitude_est", "altitude_ref", "cross_track", "on_line",
                      "done", "finished", "events", "sv_next", "g_next", "gi_next")
            parts = [x_ctrl, ref] + [row_parts[list(R.slices).index(k)] for k in before] + [b_next, ffs]
            parts = [e for e in parts if e.numel()]
            carry = ca.MX.sym("carry", sum(e.numel() for e in parts))
            cut, k = [], 0
            for e in parts:
                cut.append(ca.reshape(carry[k:k + e.numel()], e.shape))
                k += e.numel()
            post = ca.graph_substitute([z_next, row], parts, cut)
            # a cut that leaves the rest needing an uncut output of a call before the controller drops that
            # call from ``post``, its outputs structurally zero: refuse it rather than compile it
            if [e.sparsity() for e in post] != [z_next.sparsity(), row.sparsity()]:
                raise RuntimeError("the survey step's split at the controller lost part of the step")
            ins, names = [z, u, th_true, m_inv, values], ["z", "u", "theta_true", "plant_mass_inverse", "seabed"]
            self.pre = ca.Function("survey_thrust_pre", ins, [ca.vertcat(*parts)], names, ["carry"])
            self.post = ca.Function("survey_thrust_post", ins + [carry], post, names + ["carry"], ["z_next", "row"])
            return ca.Function("survey_thrust_step", ins, [z_next, row], names, ["z_next", "row"])
        z_next = ca.vertcat(x_next, g_next, gi_next, th_next, b_next, a_next, vc_next, sv_next, ffs, tau_cmd)
        return ca.Function("survey_step", [z, u, th_true, m_inv, *mc, values], [z_next, ca.vertcat(*row_parts)],
                           ["z", "u", "theta_true", "plant_mass_inverse", "gains", "gamma", "dead_zone", "sigma", "theta_0", "theta_min",
                            "theta_max", "dt", "seabed"], ["z_next", "row"])

    def run_chunk(self, u, rows: np.ndarray | None = None) -> np.ndarray:
        """Advance ``chunk`` samples with their inputs ``u`` (nu × chunk); return their rows (chunk × nr),
        written into ``rows`` if given (:meth:`RowLog.next`), else a view that the next call overwrites."""
        self.z, rows = self.loop.run_chunk(self.z, u, rows)
        return rows


class ThrustSurveyLoop(SurveyLoop):
    """A survey flown by a thrust controller (the NMPC) on the compiled engine between its solves.

    The period step is :meth:`SurveyLoop.compose`'s with the controller's call taken out: the controller's
    output (thruster forces, N) enters as the sample's input ``out`` and goes through the same actuation
    Function (:meth:`rovctl.mission.loop.Actuation.step_function`, which holds it from a thrust instant), and
    its last solve's failure enters as the supervisor's ``solver`` status. One compiled call
    (:meth:`advance`) runs the ``thrust_every`` samples from "just after the controller of sample k" — the
    command of sample k sent — to "just before the controller of sample k + thrust_every": it returns their
    rows and what the controller is given there, the true state x_ctrl (12,) and the reference vector
    (:data:`rovctl.guidance.reference.REFERENCE_NAMES`) — the step's own bottom following, guidance and
    supervisor of that sample. The step is split there (:meth:`SurveyLoop.compose`'s ``pre`` and ``post``):
    the call ends with ``pre`` of the next solve sample and the next call starts from it (the ``carry``), so
    that part of a solve sample is computed once. Python calls the controller between the calls, as the
    Python engine does.
    """

    NAME = "rovctl_survey_thrust_loop"

    def __init__(self, L):
        self.L = L
        self.dt = L.dt
        constants = [L.plant.theta, L.plant.mass_inverse, L.bottom.values_input(L.seabed)]
        self._load_or_build(L, "survey_thrust", int(L.thrust_every), constants)
        self._initial_state(L, [], [])

    def _build(self, L, chunk: int, constants) -> None:
        self.compose(L)
        self.loop = ChunkedLoop(self.NAME, self.post, constants, chunk, pre=self.pre)

    def _controller_inputs(self, carry) -> tuple[np.ndarray, np.ndarray]:
        """(x_ctrl, ref): the head of the carry (:meth:`SurveyLoop.compose`'s ``pre``)."""
        return carry[0:12].copy(), carry[12:12 + len(REFERENCE_NAMES)].copy()

    def start(self, u) -> tuple[np.ndarray, np.ndarray]:
        """What the controller is given at the run's first sample (inputs ``u``' first column): (x_ctrl, ref)."""
        return self._controller_inputs(self.loop.carry_first(self.z, u))

    def advance(self, u, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``chunk`` samples from a command just sent (``u``: nu × (chunk + 1), the last column the next
        controller sample's inputs): (rows chunk × nr, x_ctrl, ref) of the next controller sample. The first
        sample continues from what the previous call (or :meth:`start`) computed of it before the controller;
        ``rows`` as in :meth:`SurveyLoop.run_chunk`."""
        self.z, rows, carry = self.loop.run_chunk(self.z, u, rows)
        return (rows, *self._controller_inputs(carry))


class MissionLoop(SurveyLoop):
    """A mission without a survey, flown by the MRAC, on the compiled engine (the "mission" family).

    The runtime objects are the Python engine's (:func:`rovctl.mission.simulate._assemble`); their step
    Functions are composed in the order :func:`rovctl.mission.simulate._run_python` calls them:

    1. what the controller sees: the true state, or the sensors' measurement law
       (:func:`rovctl.mission.loop.measurement_function`) with the sample's draws as inputs;
    2. the guidance: the waypoint law's step Function, or the excitation manoeuvre's reference at the
       sample's time (:func:`rovctl.studies.excitation.excitation_reference_function`);
    3. the MRAC; at a thrust instant the load cell's feed-forward of the tether wrench it read
       (:func:`rovctl.world.tether_force.load_cell_function`) added to its τ, then the allocation and the
       thruster chain (:meth:`rovctl.mission.loop.Actuation.step_function`), or τ clipped to ±tau_max and
       held (generalised actuation);
    4. the row; the plant over the period with the current's next value — with an applied tether force,
       substep by substep, the tether's Function at each substep's pose
       (:func:`rovctl.world.tether_force.tether_force_step_function`) as the Python engine couples it.

    The supervisor is not composed: with the true state or the measurements, no sonar, no solver and no
    thruster failure (:func:`family`), none of its conditions can occur and it stays in mission mode.
    Every draw — the sensors' instants, drop-outs and noise, the current's normals, the load cell's noise —
    comes from the same objects in the same order as the Python engine and enters as a sample's inputs,
    drawn chunk by chunk (:func:`rovctl.mission.simulate._mission_inputs`).
    """

    NAME = "rovctl_mission_loop"
    CHUNK = 400

    def __init__(self, L, chunk: int | None = None):
        chunk = self.CHUNK if chunk is None else int(chunk)
        self.L = L
        self.dt = L.dt
        constants = [L.plant.theta, L.plant.mass_inverse, *L.controller._constants()]
        self._load_or_build(L, "mission", chunk, constants)
        z = dict.fromkeys(self.Z.slices, None)
        z["x"], z["th"], z["tau_cmd"] = L.plant.x, L.controller.theta_hat, L.act.tau_cmd
        z["g"] = L.guidance.state
        z["a"] = np.zeros(6) if L.act.generalised else L.act.state
        z["vc"] = L.current.velocity if L.current is not None else np.zeros(3)
        if "y" in self.Z:
            z["y"] = L.sensors.state
        if "clock" in self.Z:
            # the load cell reads the tether object's wrench (at construction: at η₀, t = 0); the log's
            # tau_ext is the coupled wrench of the last substep, 0 before the first
            z["clock"], z["tau_load"], z["tau_log"] = L.tether.state, L.tether.tau_ext, np.zeros(6)
        self.z = np.concatenate([np.asarray(z[k], float).ravel() for k in self.Z.slices])
        if self.z.size != self.Z.size:
            raise RuntimeError(f"the mission loop's state has {self.z.size} entries, its library {self.Z.size}")

    def compose(self, L) -> ca.Function:
        """The period step ``mission_step(z, u, theta_true, plant_mass_inverse, gains, …, dt) -> (z_next, row)``
        of the runtime objects ``L``, its layouts in ``Z``, ``U`` and ``R`` (nothing compiled)."""
        s, dt = L.s, L.dt
        mrac, act, plant = L.controller, L.act, L.plant
        n = len(act.chain.names)
        nth = mrac.model.n_theta
        excitation = s.excitation is not None
        measured = s.state_source == "measured"
        tether, ff = L.tether, L.feed_forward
        gfn = None if excitation else L.guidance.prepare(dt)
        afn = None if act.generalised else act.step_function(dt)

        Z = _Layout()
        for name, size in (("x", 12), ("g", 0 if excitation else gfn.nnz_in(0)), ("th", nth),
                           ("a", 6 if act.generalised else afn.nnz_in(0)), ("tau_cmd", 6), ("vc", 3),
                           *((("y", 13),) if measured else ()),
                           *((("clock", 1), ("tau_load", 6), ("tau_log", 6)) if tether is not None else ())):
            Z.add(name, size)
        U = _Layout()
        for name, size in (("t", 1), ("command", 1), ("vc_next", 3),
                           *((("fresh", 1), ("noise", 12), ("outlier", 1), ("direction", 2)) if measured else ()),
                           *((("ff_noise", 3),) if ff is not None else ())):
            U.add(name, size)
        self.Z, self.U = Z, U

        z = ca.MX.sym("z", Z.size)
        u = ca.MX.sym("u", U.size)
        pfn = plant.period_function
        th_true = ca.MX.sym("theta_true", pfn.sparsity_in(2))
        m_inv = ca.MX.sym("plant_mass_inverse", pfn.sparsity_in(5))
        mc = [ca.MX.sym("gains", 24), ca.MX.sym("gamma", nth), ca.MX.sym("dead_zone"), ca.MX.sym("sigma"),
              ca.MX.sym("theta_0", nth), ca.MX.sym("theta_min", nth), ca.MX.sym("theta_max", nth), ca.MX.sym("dt")]
        Zs = {k: z[v] for k, v in Z.slices.items()}
        Us = {k: u[v] for k, v in U.slices.items()}
        x = Zs["x"]

        # 1. what the controller sees
        if measured:
            y_next, seen_next, x_ctrl = L.sensors.function(Zs["y"][0:12], Zs["y"][12], x, Us["fresh"], Us["noise"],
                                                           Us["outlier"], Us["direction"])
        else:
            x_ctrl = x
        # 2. the guidance (the Python engine gives it no depth reference: z_ref_valid 0)
        if excitation:
            ref, g_next = L.guidance.function(Us["t"]), Zs["g"]
        else:
            g_next, ref = gfn(Zs["g"], x_ctrl[0:6], x_ctrl[6:12], 0, 0)
        # 3. the MRAC, the feed-forward, the actuation
        eta_d, eta_dot_d, eta_ddot_d, nu_d = ref[0:6], ref[6:12], ref[12:18], ref[18:24]
        tau, th_next, _, _ = mrac.function(x_ctrl, eta_d, eta_dot_d, eta_ddot_d, nu_d, Zs["th"],
                                           1.0 if mrac.underactuated else 0.0, *mc)
        out = tau
        if ff is not None:  # the load cell reads the tether's wrench now (the last substep's)
            out = tau + ff.load_cell(Zs["tau_load"], Us["ff_noise"])[1]
        command = Us["command"] > 0.5
        if act.generalised:
            tau_max = ca.DM(np.asarray(act.tau_max, float))
            tau_applied = ca.if_else(command, generalised_actuation_function()(out, tau_max), Zs["a"])
            a_next = tau_applied
            u_thr = rpm = ca.DM.nan(n, 1)
        else:
            a_next, tau_applied, u_thr, rpm = afn(Zs["a"], out, ca.DM(act.chain.failed_mask), Us["command"])
        tau_cmd = ca.if_else(command, out, Zs["tau_cmd"])
        # 4. the plant over the period (the tether coupled at every substep, as the Python engine does)
        vc_next = Us["vc_next"]
        if tether is None:
            x_next = pfn(x, tau_applied, th_true, vc_next, ca.DM.zeros(6), m_inv)
        else:
            clock, x_next, ext = Zs["clock"], x, Zs["tau_load"]
            for _ in range(plant.n_sub):
                clock, ext, _ = tether.function(clock, x_next[0:6], plant.plant_dt)
                x_next = plant._fn1(x_next, tau_applied, th_true, vc_next, ext, m_inv)
        zero = ca.DM.zeros(1)
        R = _Layout()
        row_parts = []
        for name, expr in (("x", x), ("eta_d", eta_d), ("nu_d", nu_d), ("tau", tau_applied), ("u", u_thr),
                           ("rpm", rpm), ("theta", Zs["th"]), ("waypoint", ref[24]), ("tau_cmd", tau_cmd),
                           ("vc", Zs["vc"][0:2]), ("tau_ext", Zs["tau_log"][0:3] if tether is not None else ca.DM.zeros(3)),
                           ("mode", zero), ("done", ref[27]), ("finished", zero), ("g_next", g_next),
                           ("th_next", th_next), ("x_next_finite", _all_finite(x_next))):
            R.add(name, expr.numel())
            row_parts.append(expr)
        self.R = R
        z_next = [x_next, g_next, th_next, a_next, tau_cmd, vc_next]
        if measured:
            z_next.append(ca.vertcat(y_next, seen_next))
        if tether is not None:
            z_next += [clock, ext, ext]
        return ca.Function("mission_step", [z, u, th_true, m_inv, *mc], [ca.vertcat(*z_next), ca.vertcat(*row_parts)],
                           ["z", "u", "theta_true", "plant_mass_inverse", "gains", "gamma", "dead_zone", "sigma",
                            "theta_0", "theta_min", "theta_max", "dt"], ["z_next", "row"])


def _all_finite(v):
    """1.0 when every entry of ``v`` is finite, else 0.0 (the Python engine stops a diverged run)."""
    return ca.if_else(ca.sum1(ca.fabs(v) < np.inf) == v.numel(), 1.0, 0.0)


class RowLog:
    """A run's rows in one array that the library writes chunk by chunk in place (:meth:`next`): the rows'
    one copy — none copied out of the library per chunk, none stacked at the end.

    Parameters
    ----------
    n_row : int
        Entries per row.
    chunk : int
        Rows per compiled call.
    n_max : int
        The run's bound on samples (the array never grows past it, rounded up to whole chunks).
    rows : int
        Rows allocated at first (then doubled when full): a long duration bound of a mission that stops
        early does not reserve its whole log. The allocation is virtual until the rows are written (the
        kernel maps pages as they are first touched), so the default, 2¹⁸ rows — the thesis simulation's
        97 594 and a 3.6-hour survey's 262 144 without a growth copy — costs memory only as the run fills
        it; growing at 2¹⁶ copied the thesis's first 65 536 rows inside the loop (loop median 0.213 s
        against 0.196 s, 4 runs each, quiet).
    """

    def __init__(self, n_row: int, chunk: int, n_max: int, rows: int = 1 << 18):
        self.chunk = int(chunk)
        self.capacity = -(-int(n_max) // self.chunk) * self.chunk
        self.data = np.empty((min(self.capacity, max(1, rows // self.chunk) * self.chunk), int(n_row)))
        self.n = 0

    def next(self) -> np.ndarray:
        """The next chunk's rows (chunk × n_row, C-contiguous), for the library to fill."""
        if self.n + self.chunk > self.data.shape[0]:
            grown = np.empty((max(self.n + self.chunk, min(2 * self.data.shape[0], self.capacity)), self.data.shape[1]))
            grown[:self.n] = self.data[:self.n]
            self.data = grown
        rows = self.data[self.n:self.n + self.chunk]
        self.n += self.chunk
        return rows

    def rows(self, n: int | None = None) -> np.ndarray:
        """The first ``n`` rows written (all of them by default), a view."""
        return self.data[:self.n if n is None else min(n, self.n)]


class ChunkedLoop:
    """A controller-period step run over chunks of samples by a loop in C, compiled and cached.

    ``step(z[nz], u[nu], *constants) -> (z_next[nz], row[nr])``: ``z`` stacks the states of every law of
    the loop, ``u`` is one sample's column of inputs drawn before the run (noise, drop-outs, ping and fault
    flags), the constants are the run's draws that hold over the mission (θ of the plant, the seabed's
    depths, gains), passed by reference to every sample. :func:`rovctl.vessel.codegen.chunk_loop` generates
    the step's C once and a ``for`` loop over the chunk's samples around it; the library is keyed by the
    digest of the serialised step itself, so it is reused exactly when the law it was built from is the same
    — never on a guess about what it depends on.

    Parameters
    ----------
    name : str
        Stem of the cached library.
    step : casadi.Function
        The period step (SX or MX), inputs ``(z, u, *constants)``, outputs ``(z_next, row)``; with ``pre``,
        inputs ``(z, u, *constants, carry)``: the rest of the sample after ``pre``.
    constants : sequence of array_like
        Values of ``step``'s inputs after ``u``, fixed for the run.
    chunk : int
        Samples per compiled call (memory: ``chunk × (nu + nr)`` doubles, whatever the duration).
    pre : casadi.Function, optional
        ``pre(z, u, *constants) -> carry``: the sample up to a controller that Python calls (e.g. the NMPC's
        state and reference, :class:`ThrustSurveyLoop`). Then ``u`` has ``chunk + 1`` columns and a call also
        returns ``pre`` at the sample after the chunk (the last column's inputs), which the next call's first
        sample continues from (:meth:`run_chunk`, :meth:`carry_first`).
    """

    def __init__(self, name: str, step: ca.Function, constants, chunk: int = 1000, pre: ca.Function | None = None):
        from ..vessel.codegen import chunk_loop

        self.chunk = int(chunk)
        self.n_z, self.n_u, self.n_row = step.size1_in(0), step.size1_in(1), step.size1_out(1)
        self.split = pre is not None
        self._native = chunk_loop(name, step, self.chunk, pre)
        self.library = self._native.library
        self._set_constants(constants)

    def _set_constants(self, constants) -> None:
        for i, v in enumerate(constants, start=2):
            self._native.set_input(i, np.asarray(v, float))
        if self.split:
            self._carry = self._native.n_in - 2
            self.n_carry = self._native._in[self._carry].size
        self._rows = self._native._out[1].reshape(self.n_row, self.chunk, order="F").T

    @classmethod
    def load(cls, record: dict, constants) -> "ChunkedLoop":
        """The loop from a cached library recorded by :meth:`record` (no step built): None if it is gone."""
        from ..vessel.codegen import load_native

        native = load_native(record["library"])
        if native is None:
            return None
        self = cls.__new__(cls)
        self.chunk, self.n_z, self.n_u, self.n_row = (int(record[k]) for k in ("chunk", "n_z", "n_u", "n_row"))
        self.split = bool(record.get("split", False))
        self._native, self.library = native, record["library"]
        self._set_constants(constants)
        return self

    def record(self) -> dict:
        """What :meth:`load` needs: the library and the sizes."""
        record = {"library": str(self.library), "chunk": self.chunk, "n_z": self.n_z, "n_u": self.n_u,
                  "n_row": self.n_row}
        if self.split:
            record["split"] = True
        return record

    def rows_into(self, rows: np.ndarray | None) -> None:
        """Write the next calls' rows into ``rows`` (chunk × nr, C-contiguous: a slice of the run's log of
        rows), or back into this loop's own buffer (None)."""
        if rows is None:
            rows = self._rows
        self._native.set_output(1, rows.reshape(-1))

    def run_chunk(self, z, u, rows: np.ndarray | None = None) -> tuple:
        """Advance ``chunk`` samples from state ``z`` with inputs ``u`` (nu × chunk): (z_end, rows chunk × nr).

        ``rows`` is written in place if given (chunk × nr, C-contiguous, e.g. the next chunk of the run's
        rows: the library writes each sample's row there, nothing is copied); otherwise it is a view of the
        loop's own buffer, which the next call overwrites. With ``pre``, ``u`` has one more column (the next
        sample's inputs) and the carry at that sample follows (a copy, 1-D); the call continues from the
        carry the previous call (or :meth:`carry_first`) returned."""
        self.rows_into(rows)
        out = self._native.call_first(np.asarray(z, float), np.ravel(np.asarray(u, float), order="F"))
        z_end, rows = out[0].ravel().copy(), (self._rows if rows is None else rows)
        if not self.split:
            return z_end, rows
        carry = out[2].ravel().copy()
        self._native.set_input(self._carry, carry)
        return z_end, rows, carry

    def carry_first(self, z, u) -> np.ndarray:
        """``pre`` at the chunk's first sample (state ``z``, ``u``'s first column), nothing advanced: the run's
        start, from which the first :meth:`run_chunk` continues."""
        first = self._native.n_in - 1
        self._native.set_input(first, 1.0)
        try:
            out = self._native.call_first(np.asarray(z, float), np.ravel(np.asarray(u, float), order="F"))
        finally:
            self._native.set_input(first, 0.0)
        carry = out[2].ravel().copy()
        self._native.set_input(self._carry, carry)
        return carry
