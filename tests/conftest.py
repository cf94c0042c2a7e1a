"""Shared fixtures: the Minerva parameters and models, a private compiled-code cache, and an
independent numpy implementation of the thesis equations used as a reference by several tests.

The numpy reference below is written from the thesis text (thesis (2.1)–(2.3), §2.2.3, §4.2.1)
and Fossen (2011) eq. 2.18/2.28, not from rovctl.vessel.model, so agreement between the two is evidence
that the CasADi model says what the thesis says.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hypothesis import settings

from rovctl import VesselModel, load_vessel

# Property tests draw their examples from a fixed seed derived from each test (no example database):
# the suite gives the same verdict on every machine and every run, as everything else here is seeded.
settings.register_profile("rovctl", derandomize=True)
settings.load_profile("rovctl")

ROOT = Path(__file__).resolve().parents[1]
MINERVA = ROOT / "models" / "minerva.toml"
STATES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
TAUS = ("tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N")


@pytest.fixture(scope="session", autouse=True)
def rovctl_cache(tmp_path_factory):
    """Point ROVCTL_CACHE at a per-session folder so tests never touch (or rely on) ~/.cache.

    The pytest-xdist workers of one session share the folder (the parent of their base temporary
    folders is the session's): a library one worker compiled is a cache hit in the other instead of
    being compiled twice. Every write to the cache is a rename of a finished file (rovctl.vessel.codegen,
    rovctl.io.write_text), so a worker never loads a half-written library, and a library both miss at
    once is built by one while the other waits (codegen._build_lock); a test that needs a cold cache
    makes its own (tests/test_newcomer.py, tests/test_cli_process.py)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        path = tmp_path_factory.getbasetemp().parent / "rovctl-cache"
        path.mkdir(exist_ok=True)
    else:
        path = tmp_path_factory.mktemp("rovctl-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROVCTL_CACHE", str(path))
        yield path


@pytest.fixture(scope="session")
def minerva_path() -> Path:
    return MINERVA


@pytest.fixture(scope="session")
def minerva_dict() -> dict:
    """The parsed vessel file (a fresh copy per use is made by the tests that mutate it)."""
    with MINERVA.open("rb") as fh:
        return tomllib.load(fh)


@pytest.fixture(scope="session")
def params():
    return load_vessel(MINERVA)


@pytest.fixture(scope="session")
def model(params):
    return VesselModel(params, "thesis")


@pytest.fixture(scope="session")
def extended_model(params):
    return VesselModel(params, "extended")


# --------------------------------------------------------------------------------------------
# independent numpy reference of the thesis model


def rot_zyx(phi, th, psi):
    """R = Rz(ψ) Ry(θ) Rx(φ) as a product of elementary rotations (Fossen 2011 eq. 2.18)."""
    cx, sx, cy, sy, cz, sz = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def euler_rate_matrix(phi, th):
    """T(Θ), Θ̇ = T ω (Fossen 2011 eq. 2.28)."""
    return np.array(
        [
            [1, np.sin(phi) * np.tan(th), np.cos(phi) * np.tan(th)],
            [0, np.cos(phi), -np.sin(phi)],
            [0, np.sin(phi) / np.cos(th), np.cos(phi) / np.cos(th)],
        ]
    )


def restoring_vector(params, phi, th):
    """g(η) by Fossen (2011) eq. 4.5: −[Rᵀ(f_g + f_b); r_g × Rᵀ f_g + r_b × Rᵀ f_b].

    Written from the forces (weight +W down, buoyancy −B up in NED), not from the thesis's printed
    component formula, so it checks that formula independently.
    """
    R = rot_zyx(phi, th, 0.0)  # g(η) does not depend on ψ
    fg = R.T @ np.array([0.0, 0.0, params.W])
    fb = R.T @ np.array([0.0, 0.0, -params.B])
    return -np.concatenate([fg + fb, cross3(params.r_g, fg) + cross3(params.r_b, fb)])


def cross3(a, b):
    """a × b of two 3-vectors, component by component: the products and differences np.cross forms (the
    same bits), without its axis handling, which was most of the scipy references' time (this runs at
    every right-hand-side evaluation of the DOP853 integrations below: ≈ 10⁵ per 40 s log)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class ThesisNumpy:
    """The thesis model (2.1)–(2.3) in numpy: ẋ = f(x, τ) and the inverse dynamics τ(η, ν, ν̇)."""

    def __init__(self, params):
        self.p = params
        self.Minv = np.linalg.inv(params.M)

    def forces(self, eta, nu):
        """D_l ν + D_q|ν|ν + K_cd(η − η_cd) + g(η) − w: everything of (2.2) but M ν̇ and τ."""
        p = self.p
        return (p.D_l * nu + p.D_q * np.abs(nu) * nu + p.K_cd * (eta - p.eta_cd)
                + restoring_vector(p, eta[3], eta[4]) - p.w)

    def inverse(self, eta, nu, a):
        return self.p.M @ a + self.forces(eta, nu)

    def rhs(self, x, tau):
        eta, nu = x[:6], x[6:]
        J = np.zeros((6, 6))
        J[:3, :3] = rot_zyx(*eta[3:6])
        J[3:, 3:] = euler_rate_matrix(eta[3], eta[4])
        return np.concatenate([J @ nu, self.Minv @ (tau - self.forces(eta, nu))])


@pytest.fixture(scope="session")
def thesis_numpy(params) -> ThesisNumpy:
    return ThesisNumpy(params)


# --------------------------------------------------------------------------------------------
# excitation logs


def multisine_tau(t, seed=0):
    """A multi-sine τ(t) in all six DOF: four incommensurate sines per DOF, seeded phases.

    Amplitudes keep Minerva within |φ|, |θ| ≲ 0.3 rad (away from the Euler singularity) while
    moving every DOF: ≈ 150 N in X, Y, Z and ≈ 20–40 N·m in K, M, N.
    """
    rng = np.random.default_rng(seed)
    amp = np.array([150.0, 150.0, 150.0, 20.0, 30.0, 40.0])
    freqs = np.array([0.031, 0.077, 0.19, 0.43])  # Hz
    tau = np.zeros((np.size(t), 6))
    for d in range(6):
        ph = rng.uniform(0, 2 * np.pi, freqs.size)
        for f, p in zip(freqs, ph):
            tau[:, d] += amp[d] / freqs.size * np.sin(2 * np.pi * f * np.asarray(t) + p)
    return tau


def random_times(duration, dt_min, dt_max, seed=1):
    """Strictly increasing sample times 0 … duration with uniformly random intervals."""
    rng = np.random.default_rng(seed)
    t = [0.0]
    while t[-1] < duration:
        t.append(t[-1] + rng.uniform(dt_min, dt_max))
    return np.array(t)


def integrate_zoh_scipy(rhs, x0, t, tau, rtol=1e-12, atol=1e-12):
    """Reference: scipy DOP853 over each zero-order-hold interval, restarted at every row."""
    from scipy.integrate import solve_ivp

    X = np.empty((t.size, x0.size))
    X[0] = x0
    x = np.asarray(x0, float)
    for k in range(t.size - 1):
        sol = solve_ivp(lambda _s, y, u=tau[k]: rhs(y, u), (t[k], t[k + 1]), x, method="DOP853",
                        rtol=rtol, atol=atol)
        assert sol.success, sol.message
        x = sol.y[:, -1]
        X[k + 1] = x
    return X


def write_log(path, columns, data):
    """Write a log CSV with full precision (the logs are test inputs, not results)."""
    data = np.asarray(data, float)
    with open(path, "w") as fh:
        fh.write(",".join(columns) + "\n")
        for row in data:
            fh.write(",".join(repr(float(v)) for v in row) + "\n")
    return Path(path)


@pytest.fixture(scope="session")
def excitation_log(tmp_path_factory, thesis_numpy):
    """A 60 s all-DOF excitation log (multi-sine τ, random intervals 0.02–0.15 s) whose states are
    an independent scipy DOP853 integration (rtol = atol = 1e-12) of the numpy thesis model.

    Returns (path, t, tau, X_reference).
    """
    t = random_times(60.0, 0.02, 0.15, seed=7)
    tau = multisine_tau(t, seed=3)
    x0 = np.array([10.0, 0.0, 10.0, 0.05, -0.03, 0.7, 0.1, 0.0, 0.05, 0.0, 0.0, 0.02])
    X = integrate_zoh_scipy(thesis_numpy.rhs, x0, t, tau)
    path = tmp_path_factory.mktemp("logs") / "excitation.csv"
    # extra columns (as a closed-loop log carries) must be ignored by replay
    extra = np.column_stack([np.arange(t.size) % 3, np.full(t.size, np.nan)])
    write_log(path, ("t",) + TAUS + STATES + ("mode", "solve_time_s"), np.column_stack([t, tau, X, extra]))
    return path, t, tau, X


def identification_truth(nominal: VesselModel) -> VesselModel:
    """The truth vessel of the identification tests: the model file's parameters 8–30 % off (every
    diagonal mass, damping, cable spring and disturbance term; W − B = 10 N instead of 5 N), so an
    identification that returned the file's values would fail every comparison with it."""
    p = nominal.params
    M = p.M.copy()
    M[np.diag_indices(6)] *= [1.1, 0.92, 1.15, 1.08, 0.9, 1.12]
    return VesselModel(p.replace(
        M=M,
        D_l=p.D_l * [1.2, 0.85, 1.1, 0.9, 1.15, 0.8],
        D_q=p.D_q * [0.8, 1.2, 0.9, 1.1, 1.25, 0.85],
        K_cd=p.K_cd * [1.2, 0.8, 1.1, 1, 1, 1],
        w=p.w * [1.3, 0.7, 1, 1, 1, 1],
        B=395.0,
    ))


#: log columns measured on the wall clock (each solve's time), not computed: never compared by value
WALL_COLUMNS = frozenset({"solve_time_s"})


def engine_disagreements(a_run, b_run, wall_nan_pattern: bool = False) -> list:
    """Columns of two runs' logs that differ by more than 1e-9 of the column's scale, or in where they are NaN.

    The engines compose the same Functions, so they agree to rounding; 1e-9 of max(1, |column|) leaves room
    for a different order of floating-point operations in the generated C and nothing else. The wall-clock
    columns are skipped, or (``wall_nan_pattern``) compared by where they are NaN only."""
    assert a_run.columns == b_run.columns
    assert a_run.data.shape == b_run.data.shape, (a_run.data.shape, b_run.data.shape)
    bad = []
    for j, name in enumerate(a_run.columns):
        if name in WALL_COLUMNS and not wall_nan_pattern:
            continue
        a, b = a_run.data[:, j], b_run.data[:, j]
        if not np.array_equal(np.isnan(a), np.isnan(b)):
            bad.append(f"{name}: NaN pattern")
            continue
        ok = ~np.isnan(a)
        if name in WALL_COLUMNS or not ok.any():
            continue
        scale = max(1.0, float(np.max(np.abs(b[ok]))))
        err = float(np.max(np.abs(a[ok] - b[ok])))
        if err > 1e-9 * scale:
            bad.append(f"{name}: {err:.3g} (scale {scale:.3g})")
    return bad


#: one change of each value field (rovctl.mission.compiled.SURVEY_VALUE_FIELDS) away from a survey scenario
SURVEY_VALUE_CHANGES = {
    ("scenario", "name"): {"scenario": {"name": "renamed"}},
    ("scenario", "description"): {"scenario": {"description": "another text"}},
    ("scenario", "seed"): {"scenario": {"seed": 7}},
    ("plant", "parameter_error"): {"plant": {"parameter_error": 0.4}},
    ("plant", "theta"): {"plant": {"theta": {"zgW_minus_zbB": 1000.0, "M_11": 500.0}}},
    ("current",): {"current": {"speed": 0.0, "direction_deg": 200.0, "speed_std": 0.05, "direction_std_deg": 10.0}},
    ("sensors", "sonar", "dropout_probability"): {"sensors": {"sonar": {"dropout_probability": 0.0}}},
}


def assert_value_fields_leave_the_step_s_graph(path, loop_cls, kind: str, structural: dict) -> None:
    """Each field of :data:`SURVEY_VALUE_CHANGES` changed on the scenario at ``path`` leaves both the compiled
    loop's ``warm_key`` and the serialised digest of the period step ``loop_cls`` composes (what its library is
    compiled from) as they are, while the ``structural`` override changes the digest — otherwise the digest
    would be no witness. Shared by the survey family's and the mission family's tests."""
    import hashlib

    from rovctl.mission import compiled
    from rovctl.mission.scenario import load_scenario
    from rovctl.mission.simulate import _assemble

    def digest(scenario) -> str:
        step = loop_cls.__new__(loop_cls).compose(_assemble(scenario, native=False))
        return hashlib.sha256(step.serialize().encode()).hexdigest()

    base = load_scenario(path)
    base_digest, base_key = digest(base), compiled.warm_key(base, kind, loop_cls.CHUNK)
    for field, over in SURVEY_VALUE_CHANGES.items():
        changed = load_scenario(path, overrides=over)
        assert compiled.warm_key(changed, kind, loop_cls.CHUNK) == base_key, field
        assert digest(changed) == base_digest, f"{field} changes the compiled step's graph"
    assert digest(load_scenario(path, overrides=structural)) != base_digest
