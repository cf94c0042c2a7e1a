"""Vessel parameter files: loading, validation and the frozen parameter object.

A vessel file (``models/*.toml``) holds every number of the model with its unit and source. It is
loaded into :class:`VesselParameters`, a frozen dataclass whose arrays are read-only. Anything wrong
in the file raises :class:`~rovctl.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..config import REQUIRED, Field, Schema, choice, list_of, matrix, number, string, table, vector
from ..errors import InputError
from ..io import file_digest, read_toml_digest

__all__ = [
    "Thruster",
    "ThrustChart",
    "THRUST_MAPS",
    "Sonar",
    "Camera",
    "VesselParameters",
    "load_vessel",
    "parse_vessel",
    "read_vessel_document",
    "VESSEL",
    "DOF_NAMES",
    "ETA_NAMES",
    "NU_NAMES",
    "STATE_NAMES",
    "TAU_NAMES",
]

ETA_NAMES = ("x", "y", "z", "phi", "theta", "psi")
NU_NAMES = ("u", "v", "w", "p", "q", "r")
STATE_NAMES = ETA_NAMES + NU_NAMES
TAU_NAMES = ("tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N")
DOF_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


#: the command ↔ force maps a vessel's thrusters can have (``[propulsion] thrust_map``):
#: ``sqrt`` — shaft speed n = h·sign(u)·√|u| (Minerva, thesis §5.1.3 as read in minerva-notes.md);
#: ``chart`` — a measured command ↔ thrust table (PWM µs, [[thrust_charts]]), piecewise linear;
#: ``linear`` — a normalised command V ∈ [−1, 1] with u = force_max·V (symmetric bounds).
THRUST_MAPS = ("sqrt", "chart", "linear")


@dataclass(frozen=True)
class Thruster:
    """One thruster: geometry and command↔force mapping.

    Attributes
    ----------
    name : str
    position : ndarray, shape (3,)
        Position in the body frame, m.
    direction : ndarray, shape (3,)
        Unit vector of positive thrust in the body frame.
    h_forward, h_reverse : float or None
        ``sqrt`` map only: coefficients, rpm/√N, for u ≥ 0 and u < 0: n = h·sign(u)·√|u| (notes on
        §5.1.3); None for the other maps.
    time_constant : float
        First-order thruster lag, s (0: none).
    rate_limit : float
        Largest |du/dt|, N/s (inf: none).
    """

    name: str
    position: np.ndarray
    direction: np.ndarray
    h_forward: float | None
    h_reverse: float | None
    time_constant: float = 0.0
    rate_limit: float = float("inf")


@dataclass(frozen=True)
class ThrustChart:
    """A measured thrust chart at one supply voltage: command (PWM µs) → thrust (N), piecewise linear.

    Attributes
    ----------
    voltage : float
        Supply voltage the chart was measured at, V.
    command : ndarray, shape (k,)
        Strictly increasing commands, µs (PWM pulse width).
    thrust : ndarray, shape (k,)
        Thrust at each command, N; non-decreasing, ≤ 0 below ``neutral`` and ≥ 0 above it, zero
        over the dead band.
    neutral : float
        The command of zero thrust (the centre of the dead band), µs.
    source : str
        Where the numbers come from.
    """

    voltage: float
    command: np.ndarray
    thrust: np.ndarray
    neutral: float = 1500.0
    source: str = ""

    @property
    def dead_band(self) -> tuple[float, float]:
        """(lowest, highest) command of zero thrust around ``neutral``, µs."""
        zero = np.flatnonzero(self.thrust == 0.0)
        return float(self.command[zero.min()]), float(self.command[zero.max()])


@dataclass(frozen=True)
class Sonar:
    """One downward sonar beam: position (m, body), unit direction (body), maximum range (m)."""

    name: str
    position: np.ndarray
    direction: np.ndarray
    max_range: float


@dataclass(frozen=True)
class Camera:
    """Survey camera: position (m, body) and full fields of view (rad)."""

    position: np.ndarray
    fov_across: float
    fov_along: float


@dataclass(frozen=True)
class VesselParameters:
    """Every number of a vessel model, SI units, read-only.

    Attributes
    ----------
    name : str
        Vessel name.
    M : ndarray, shape (6, 6)
        System inertia matrix (rigid body plus added mass), thesis §4.2.1.
    M_A_diagonal : ndarray, shape (6,)
        Added-mass diagonal used by the extended model's C_A; M_RB = M − diag(M_A_diagonal).
    D_l, D_q : ndarray, shape (6,)
        Diagonals of linear and quadratic damping.
    K_cd : ndarray, shape (6,)
        Diagonal of the cable spring matrix (thesis sign convention, may be negative).
    eta_cd : ndarray, shape (6,)
        Umbilical end point η_cd.
    w : ndarray, shape (6,)
        Constant environmental disturbance (right-hand side).
    W, B : float
        Weight and buoyancy, N.
    r_g, r_b : ndarray, shape (3,)
        Centres of gravity and buoyancy in the body frame, m.
    rpm_max : float or None
        Thruster speed limit, rpm (``sqrt`` map only).
    thrusters : tuple of Thruster
    thrust_map : str
        One of :data:`THRUST_MAPS`: how every thruster's command maps to its force.
    thrust_chart : ThrustChart or None
        The chart at ``[propulsion] voltage`` (``chart`` map only).
    thrust_charts : tuple of ThrustChart
        Every chart of the file (all voltages).
    force_max : float or None
        ``linear`` map: |u| ≤ force_max, N.
    sonars : tuple of Sonar
    camera : Camera or None
    source : str
        The file the parameters came from (or ``"<dict>"``).
    extra : dict
        Sections of the file owned by other modules (e.g. ``umbilical``), validated there.
    files : tuple of str
        Absolute paths of every file read: the vessel file, then its ``extends`` chain.
    """

    name: str
    M: np.ndarray
    M_A_diagonal: np.ndarray
    D_l: np.ndarray
    D_q: np.ndarray
    K_cd: np.ndarray
    eta_cd: np.ndarray
    w: np.ndarray
    W: float
    B: float
    r_g: np.ndarray
    r_b: np.ndarray
    rpm_max: float | None
    thrusters: tuple
    thrust_map: str = "sqrt"
    thrust_chart: ThrustChart | None = None
    thrust_charts: tuple = ()
    force_max: float | None = None
    sonars: tuple = ()
    camera: Camera | None = None
    description: str = ""
    source: str = "<dict>"
    extra: Mapping[str, Any] = field(default_factory=dict)
    files: tuple = ()

    @property
    def thruster_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.thrusters)

    def thruster(self, name: str) -> Thruster:
        """The thruster called ``name`` (InputError if there is none)."""
        for t in self.thrusters:
            if t.name == name:
                return t
        raise InputError(f"unknown thruster {name!r}; the model has {', '.join(self.thruster_names)}", self.source)

    def replace(self, **changes) -> "VesselParameters":
        """A copy with some fields changed (arrays are copied read-only and re-validated)."""
        out = dataclasses.replace(self, **changes)
        for f in ("M", "M_A_diagonal", "D_l", "D_q", "K_cd", "eta_cd", "w", "r_g", "r_b"):
            object.__setattr__(out, f, _readonly(getattr(out, f)))
        _validate_physics(out, out.source)
        return out


# --------------------------------------------------------------------------------------------
# schema


def _unit(d: np.ndarray, src, key: str) -> np.ndarray:
    n = np.linalg.norm(d)
    if n < 1e-9:
        raise InputError("direction must not be zero", src, key)
    if abs(n - 1.0) > 1e-3:
        raise InputError(f"direction must be a unit vector (norm {n:.4f})", src, key)
    return d / n


def _direction_from_deg(a: np.ndarray) -> np.ndarray:
    az, el = np.radians(a)
    # azimuth about body z (positive to starboard), elevation positive downwards (towards +z)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


#: bounds of plausibility, not of physics: a typo (1e308) must be one line, not an overflow deep in
#: the allocation. 100 m of lever arm and 1e7 N (a 1000-tonne vehicle) are far beyond any ROV.
MAX_ARM = 100.0
MAX_FORCE = 1e7

THRUSTER = Schema("thrusters", {
    "name": string(REQUIRED, "an identifier, unique in the vessel"),
    "position": vector(3, REQUIRED, "position in the body frame", unit="m", ge=-MAX_ARM, le=MAX_ARM),
    "direction": vector(3, None, "unit vector of positive thrust, body frame (or direction_deg)"),
    "direction_deg": vector(2, None, "[azimuth, elevation] of positive thrust (or direction)", unit="deg"),
    "h_forward": number(None, "force→speed map n = h·√u for u ≥ 0 (thrust_map sqrt: required)", unit="rpm/√N",
                        ge=1e-3, le=1e5),
    "h_reverse": number(None, "the same for u < 0 (thrust_map sqrt: required)", unit="rpm/√N", ge=1e-3, le=1e5),
    "time_constant": number(0.0, "first-order thruster lag (0: none)", unit="s", ge=0.0),
    "rate_limit": number(np.inf, "largest |du/dt| (inf: none)", unit="N/s", ge=0.0, allow_inf=True),
}, doc="one thruster ([[thrusters]])")

SONAR = Schema("sonars", {
    "name": string(REQUIRED, "beam name"),
    "position": vector(3, REQUIRED, "position in the body frame", unit="m", ge=-MAX_ARM, le=MAX_ARM),
    "direction": vector(3, REQUIRED, "unit vector of the beam, body frame"),
    "max_range": number(REQUIRED, "maximum range", unit="m", gt=0.0),
}, doc="one downward sonar beam ([[sonars]])")

THRUST_CHART = Schema("thrust_charts", {
    "voltage": number(REQUIRED, "supply voltage of this chart", unit="V", gt=0.0, le=1e3),
    "pwm_us": vector(None, REQUIRED, "commands, strictly increasing", unit="µs", gt=0.0, le=1e5),
    "thrust": vector(None, REQUIRED, "thrust at each command: non-decreasing, ≤ 0 below neutral_us, ≥ 0 above",
                     unit="N", ge=-MAX_FORCE, le=MAX_FORCE),
    "neutral_us": number(1500.0, "the command of zero thrust (inside the dead band)", unit="µs", gt=0.0),
    "source": string("", "where the numbers come from"),
}, doc="a measured thrust chart at one voltage ([[thrust_charts]], thrust_map chart)")

CAMERA = Schema("camera", {
    "position": vector(3, REQUIRED, "position in the body frame", unit="m", ge=-MAX_ARM, le=MAX_ARM),
    "fov_across_deg": number(REQUIRED, "full field of view across track", unit="deg", gt=0.0, lt=180.0),
    "fov_along_deg": number(REQUIRED, "full field of view along track", unit="deg", gt=0.0, lt=180.0),
}, doc="survey camera")

VESSEL = Schema("", {
    "vessel": table(Schema("vessel", {
        "name": string(REQUIRED, "vessel name"),
        "description": string("", "one line for people"),
        "extends": string(None, "another vessel file in the same folder to start from"),
        "without_thrusters": list_of(string(), None, "thrusters of the base to drop (with extends)"),
    }, doc="identity"), default=REQUIRED),
    "inertia": table(Schema("inertia", {
        "M": matrix((6, 6), REQUIRED, "system inertia matrix M_RB + M_A, symmetric positive definite",
                    unit="kg, kg·m, kg·m²"),
        "M_A_diagonal": vector(6, [0.0] * 6, "added-mass diagonal (extended model's C_A)", unit="kg, kg·m²"),
    }, doc="inertia (thesis §4.2.1)"), default=REQUIRED),
    "damping": table(Schema("damping", {
        "D_l": vector(6, REQUIRED, "linear damping diagonal (≥ 0)", unit="N·s/m, N·m·s/rad"),
        "D_q": vector(6, REQUIRED, "quadratic damping diagonal (≥ 0)", unit="N·s²/m², N·m·s²/rad²"),
    }, doc="damping"), default=REQUIRED),
    "restoring": table(Schema("restoring", {
        "W": number(REQUIRED, "weight", unit="N", ge=0.0, le=MAX_FORCE),
        "B": number(REQUIRED, "buoyancy", unit="N", ge=0.0, le=MAX_FORCE),
        "r_g": vector(3, REQUIRED, "centre of gravity, body frame", unit="m"),
        "r_b": vector(3, REQUIRED, "centre of buoyancy, body frame", unit="m"),
    }, doc="restoring forces"), default=REQUIRED),
    "cable": table(Schema("cable", {
        "K_cd": vector(6, [0.0] * 6, "cable spring diagonal (thesis sign convention)", unit="N/m, N·m/rad"),
        "eta_cd": vector(6, [0.0] * 6, "umbilical end point η_cd", unit="m, rad"),
    }, doc="umbilical spring (thesis (2.2); a vessel without one leaves the table out: K_cd = 0)")),
    "disturbance": table(Schema("disturbance", {
        "w": vector(6, [0.0] * 6, "constant environmental disturbance", unit="N, N·m"),
    }, doc="disturbance (thesis (2.2); left out: w = 0)")),
    "propulsion": table(Schema("propulsion", {
        "thrust_map": choice(THRUST_MAPS, "sqrt", "command↔force map of every thruster: sqrt (n = h·sign(u)√|u|), "
                             "chart (measured PWM↔thrust, [[thrust_charts]]), linear (u = force_max·V, |V| ≤ 1)"),
        "rpm_max": number(None, "thruster speed limit (thrust_map sqrt: required)", unit="rpm", gt=0.0, le=1e5),
        "voltage": number(None, "supply voltage: picks the [[thrust_charts]] entry (thrust_map chart: required)",
                          unit="V", gt=0.0, le=1e3),
        "force_max": number(None, "|u| ≤ force_max (thrust_map linear: required)", unit="N", gt=0.0, le=MAX_FORCE),
    }, doc="propulsion"), default=REQUIRED),
    "thrusters": list_of(THRUSTER, REQUIRED, "the thrusters ([[thrusters]], at least one)"),
    "thrust_charts": list_of(THRUST_CHART, [], "measured thrust charts, one per voltage ([[thrust_charts]])"),
    "sonars": list_of(SONAR, [], "the sonar beams ([[sonars]])"),
    "camera": table(CAMERA, default=None),
    "umbilical": Field("any", None, "the MoorDyn tether (rovctl.world.umbilical)"),
}, doc="a vessel file (models/*.toml)")
"""The vessel file, declared once (parsing and docs)."""


def parse_vessel(data: Mapping, source="<dict>") -> VesselParameters:
    """Validate a parsed vessel file and build :class:`VesselParameters`.

    Parameters
    ----------
    data : mapping
        The parsed TOML document.
    source : str
        Name used in error messages.
    """
    src = source
    if isinstance(data, Mapping):
        for name, f in VESSEL.fields.items():
            if f.kind == "table" and f.default is REQUIRED and name not in data:
                raise InputError("missing section", src, f"[{name}]")
    v = VESSEL.parse(data, src)
    vessel = v["vessel"]
    if not vessel["name"].strip():
        raise InputError("must be a non-empty string", src, "vessel.name")
    if vessel["extends"] is not None or vessel["without_thrusters"] is not None:
        raise InputError("is resolved when the file is read (use load_vessel)", src, "vessel.extends")
    inertia, damping, rest = v["inertia"], v["damping"], v["restoring"]

    if not v["thrusters"]:
        raise InputError("missing or empty array of tables [[thrusters]]", src, "thrusters")
    prop = v["propulsion"]
    thrust_map = prop["thrust_map"]
    charts = tuple(_thrust_chart(c, src, i) for i, c in enumerate(v["thrust_charts"]))
    chart = None
    if thrust_map == "sqrt" and prop["rpm_max"] is None:
        raise InputError("missing key (thrust_map sqrt needs the rpm limit)", src, "propulsion.rpm_max")
    if thrust_map == "linear" and prop["force_max"] is None:
        raise InputError("missing key (thrust_map linear needs the force limit)", src, "propulsion.force_max")
    if thrust_map == "chart":
        if prop["voltage"] is None:
            raise InputError("missing key (thrust_map chart picks the chart of this voltage)", src,
                             "propulsion.voltage")
        at = [c for c in charts if abs(c.voltage - prop["voltage"]) < 1e-9]
        if not at:
            have = ", ".join(f"{c.voltage:g} V" for c in charts) or "none"
            raise InputError(f"no [[thrust_charts]] entry at {prop['voltage']:g} V (the file has {have})", src,
                             "propulsion.voltage")
        chart = at[0]
    volts = [c.voltage for c in charts]
    if len(set(volts)) != len(volts):
        raise InputError("two charts at the same voltage", src, "thrust_charts")
    thrusters = []
    for i, t in enumerate(v["thrusters"]):
        name = t["name"]
        if not name.isidentifier():
            raise InputError(f"name must be an identifier, got {name!r}", src, f"thrusters[{i}].name")
        where = f"thrusters.{name}"
        if (t["direction"] is None) == (t["direction_deg"] is None):
            raise InputError("give exactly one of direction, direction_deg", src, where)
        d = (_unit(t["direction"], src, f"{where}.direction") if t["direction"] is not None
             else _direction_from_deg(t["direction_deg"]))
        for h in ("h_forward", "h_reverse"):
            if thrust_map == "sqrt" and t[h] is None:
                raise InputError("missing key (thrust_map sqrt)", src, f"{where}.{h}")
            if thrust_map != "sqrt" and t[h] is not None:
                raise InputError(f"applies to thrust_map sqrt only (this vessel's is {thrust_map})", src,
                                 f"{where}.{h}")
        thrusters.append(Thruster(name=name, position=_readonly(t["position"]), direction=_readonly(d),
                                  h_forward=t["h_forward"], h_reverse=t["h_reverse"],
                                  time_constant=t["time_constant"], rate_limit=t["rate_limit"]))
    names = [t.name for t in thrusters]
    if len(set(names)) != len(names):
        raise InputError("thruster names must be unique", src, "thrusters")

    sonars = tuple(Sonar(name=s["name"], position=_readonly(s["position"]),
                         direction=_readonly(_unit(s["direction"], src, f"sonars[{i}].direction")),
                         max_range=s["max_range"]) for i, s in enumerate(v["sonars"]))
    camera = None
    if v["camera"] is not None:
        cam = v["camera"]
        camera = Camera(_readonly(cam["position"]), np.radians(cam["fov_across_deg"]),
                        np.radians(cam["fov_along_deg"]))

    extra = {"umbilical": v["umbilical"]} if v["umbilical"] is not None else {}
    params = VesselParameters(
        name=vessel["name"],
        description=vessel["description"],
        M=_readonly(inertia["M"]),
        M_A_diagonal=_readonly(inertia["M_A_diagonal"]),
        D_l=_readonly(damping["D_l"]),
        D_q=_readonly(damping["D_q"]),
        K_cd=_readonly(v["cable"]["K_cd"]),
        eta_cd=_readonly(v["cable"]["eta_cd"]),
        w=_readonly(v["disturbance"]["w"]),
        W=rest["W"],
        B=rest["B"],
        r_g=_readonly(rest["r_g"]),
        r_b=_readonly(rest["r_b"]),
        rpm_max=prop["rpm_max"],
        thrusters=tuple(thrusters),
        thrust_map=thrust_map,
        thrust_chart=chart,
        thrust_charts=charts,
        force_max=prop["force_max"],
        sonars=sonars,
        camera=camera,
        source=str(source),
        extra=extra,
    )
    _validate_physics(params, src)
    return params


def _thrust_chart(c: Mapping, src, i: int) -> ThrustChart:
    """One [[thrust_charts]] entry, checked: a monotone map through zero at the neutral command."""
    key = f"thrust_charts[{i}]"
    cmd, f, neutral = c["pwm_us"], c["thrust"], c["neutral_us"]
    if cmd.shape != f.shape:
        raise InputError(f"pwm_us has {cmd.size} entries but thrust has {f.size}", src, f"{key}.thrust")
    if cmd.size < 3:
        raise InputError("needs at least 3 points (reverse, neutral, forward)", src, f"{key}.pwm_us")
    if np.any(np.diff(cmd) <= 0):
        j = int(np.flatnonzero(np.diff(cmd) <= 0)[0])
        raise InputError(f"must increase strictly (entry {j + 2} is {cmd[j + 1]:g} after {cmd[j]:g})", src,
                         f"{key}.pwm_us")
    if np.any(np.diff(f) < 0):
        j = int(np.flatnonzero(np.diff(f) < 0)[0])
        raise InputError(f"must not decrease (entry {j + 2} is {f[j + 1]:g} after {f[j]:g}): the map must be "
                         "invertible", src, f"{key}.thrust")
    if not (cmd[0] < neutral < cmd[-1]):
        raise InputError(f"must lie inside the chart ({cmd[0]:g} … {cmd[-1]:g} µs)", src, f"{key}.neutral_us")
    if np.interp(neutral, cmd, f) != 0.0 or np.any(f[cmd < neutral] > 0) or np.any(f[cmd > neutral] < 0):
        raise InputError("must be ≤ 0 below neutral_us, ≥ 0 above and 0 at it", src, f"{key}.thrust")
    if not (f[0] < 0 < f[-1]):
        raise InputError("must reach both a reverse (< 0) and a forward (> 0) thrust", src, f"{key}.thrust")
    nonzero = f != 0.0
    flat = (np.diff(f) <= 0) & (nonzero[:-1] | nonzero[1:])
    if np.any(flat):  # the inverse map (force → command) must be a function on each side of zero
        j = int(np.flatnonzero(flat)[0])
        raise InputError(f"must increase strictly outside the dead band (entries {j + 1} and {j + 2} are "
                         f"{f[j]:g}, {f[j + 1]:g})", src, f"{key}.thrust")
    return ThrustChart(voltage=c["voltage"], command=_readonly(cmd), thrust=_readonly(f), neutral=neutral,
                       source=c["source"])


def _validate_physics(p: VesselParameters, src) -> None:
    if not np.allclose(p.M, p.M.T, rtol=0, atol=1e-9 * max(1.0, np.abs(p.M).max())):
        i, j = np.unravel_index(np.argmax(np.abs(p.M - p.M.T)), p.M.shape)
        raise InputError(f"must be symmetric (M[{i}][{j}] = {p.M[i, j]} but M[{j}][{i}] = {p.M[j, i]})", src, "inertia.M")
    eig = np.linalg.eigvalsh(p.M)
    if eig.min() <= 0:
        raise InputError(f"must be positive definite (smallest eigenvalue {eig.min():.4g})", src, "inertia.M")
    M_RB = p.M - np.diag(p.M_A_diagonal)
    if np.any(p.M_A_diagonal < 0) or np.linalg.eigvalsh(M_RB).min() <= 0:
        raise InputError("must be non-negative and leave M − M_A positive definite", src, "inertia.M_A_diagonal")
    for key in ("D_l", "D_q"):
        v = getattr(p, key)
        if np.any(v < 0):
            k = int(np.argmin(v))
            raise InputError(f"damping must not be negative (entry {k + 1} is {v[k]})", src, f"damping.{key}")


def read_vessel_document(path) -> dict:
    """A vessel file's tables as plain TOML data, its ``extends`` chain resolved (what
    :func:`load_vessel` parses): a document that stands alone, e.g. to write beside results."""
    return _read_vessel(Path(path))


def _read_vessel(path: Path, _seen=(), _files: list | None = None) -> dict:
    """A vessel file's tables with ``[vessel] extends = "base.toml"`` resolved.

    The extending file keeps every table of its base and replaces what it sets: a table key by key,
    an array of tables (``[[thrusters]]``, ``[[sonars]]``) as a whole. ``without_thrusters = [names]``
    in its ``[vessel]`` table drops thrusters of the base (a variant with a thruster removed, such
    as the AUV layout without the lateral thruster).
    """
    data, digest = read_toml_digest(path)
    if _files is not None:
        _files.append((str(Path(path).resolve()), digest))
    vessel = data.get("vessel")
    if not isinstance(vessel, Mapping) or "extends" not in vessel:
        if isinstance(vessel, Mapping) and "without_thrusters" in vessel:
            raise InputError("without_thrusters needs extends", path, "vessel.without_thrusters")
        return data
    vessel = dict(vessel)
    base_name = vessel.pop("extends")
    drop = vessel.pop("without_thrusters", [])
    if not isinstance(base_name, str):
        raise InputError("must be the path of another vessel file", path, "vessel.extends")
    base_path = (path.parent / base_name).resolve()
    if base_path in _seen or base_path == path.resolve():
        raise InputError(f"{base_name!r} extends itself (a cycle)", path, "vessel.extends")
    if base_path.parent != path.resolve().parent:
        raise InputError("the base vessel file must be in the same folder", path, "vessel.extends")
    if not base_path.is_file():
        raise InputError(f"base vessel file {base_name!r} not found", path, "vessel.extends")
    try:
        base = _read_vessel(base_path, _seen + (path.resolve(),), _files)
    except InputError as exc:  # name the file that points to the base, and the key that does
        if exc.source == str(path) and exc.key == "vessel.extends":
            raise
        raise InputError(f"base vessel file {base_name!r}: {exc}", path, "vessel.extends") from None
    merged = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
    for k, v in data.items():
        if k == "vessel":
            merged["vessel"] = {**merged.get("vessel", {}), **vessel}
        elif isinstance(v, Mapping) and isinstance(merged.get(k), Mapping):
            merged[k] = {**merged[k], **v}
        else:
            merged[k] = v
    if drop:
        if not isinstance(drop, list) or not all(isinstance(n, str) for n in drop):
            raise InputError("must be a list of thruster names", path, "vessel.without_thrusters")
        names = [t.get("name") for t in merged.get("thrusters", [])]
        for n in drop:
            if n not in names:
                raise InputError(f"the base has no thruster {n!r} ({', '.join(map(str, names))})", path,
                                 "vessel.without_thrusters")
        merged["thrusters"] = [t for t in merged["thrusters"] if t.get("name") not in drop]
    return merged


def load_vessel(path) -> VesselParameters:
    """Load and validate a vessel parameter file (``models/*.toml``), resolving ``extends``.

    Raises
    ------
    InputError
        Naming the file and the key: a missing or unknown key, a wrong shape, an M that is not
        symmetric positive definite, a negative damping entry.
    """
    path = Path(path)
    key = str(path.resolve())
    hit = _VESSELS.get(key)
    if hit is not None and hit[1] == str(path):
        try:
            fresh = all(file_digest(f) == d for f, d in hit[0])
        except OSError:  # a file of the chain is gone: parse again, which says so
            fresh = False
        if fresh:
            return hit[2]  # a frozen dataclass of read-only arrays: one object serves every caller
    files: list = []  # (resolved path, digest of the bytes parsed) of every file of the extends chain
    params = parse_vessel(_read_vessel(path, _files=files), source=str(path))
    params = dataclasses.replace(params, files=tuple(f for f, _ in files))
    if len(_VESSELS) >= 32:
        _VESSELS.pop(next(iter(_VESSELS)))
    _VESSELS[key] = (tuple(files), str(path), params)
    return params


#: vessels loaded in this process, by resolved path: (the chain's (file, digest) pairs, the path as given — it is
#: the error messages' source —, the parameters). A campaign loads the same vessel for every run; a file of
#: the chain whose bytes changed since is parsed again.
_VESSELS: dict = {}
