"""Scenario files (``scenarios/*.toml``): a mission, the plant, the controller and the sensors.

A scenario is data. :func:`load_scenario` reads the TOML, merges optional overrides (used by
campaigns), checks every key and builds a frozen :class:`Scenario`. Tables owned by other modules
(guidance, allocation, survey, seabed, observer, current, umbilical, NMPC) are validated by those
modules' config classes at load time, so an unknown key anywhere fails before anything runs.

Paths inside a scenario (``model``, ``theta_hat_init``, ``controller.nmpc.config``, seabed files) are
relative to the scenario file, and paths typed where the user stands (``--set KEY=VALUE``, ``set=``
from Python: :func:`dotted_overrides`) relative to the current working directory; the resolved dump
(:func:`scenario_to_dict`) writes them absolute, so a run folder's ``scenario.toml`` loads again from
anywhere on that machine.

The scenario's own tables are declared once below (:data:`SCENARIO`, :data:`RATES`, …, with
:class:`rovctl.config.Schema`); the other modules declare theirs beside their config classes, and
:func:`write_schema_docs` renders all of them into docs/scenarios.md.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..config import (REQUIRED, Field, Schema, Table, boolean, choice, integer, list_of, mapping, markdown_tables,
                     number, path, relative_base, string, table, typed_here, vector)
from ..errors import InputError
from ..io import read_toml
from ..control.mrac import MRACConfig
from ..vessel.params import STATE_NAMES, VesselParameters, load_vessel

__all__ = ["Scenario", "SensorConfig", "PlantConfig", "FaultConfig", "load_scenario", "merge", "dotted_overrides",
           "scenario_to_dict",
           "scenario_field", "schema_markdown", "write_schema_docs", "documented_schemas", "SCENARIO_SCHEMAS",
           "MAX_DURATION", "DOCS_BEGIN", "DOCS_END"]


def merge(base: Mapping, overrides: Mapping) -> dict:
    """Recursively merge ``overrides`` onto ``base`` (tables merge, other values replace)."""
    out = copy.deepcopy(dict(base))
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


class _Overrides(dict):
    """A table of overrides that knows where its keys were typed (``"--set"``, ``"set"``): errors about a
    key inside it name that rather than the scenario file (:func:`load_scenario`)."""

    def __init__(self, *args, source: str = "overrides", **kwargs):
        super().__init__(*args, **kwargs)
        self.source = source


class _Raw(dict):
    """A scenario's merged tables, with the origin (file, ``--set`` …) of every value in ``origins``:
    :attr:`Scenario.raw`, so a scenario loaded again from it (overrides on a loaded scenario) still names
    the file a bad key came from."""

    def __init__(self, *args, origins: Mapping | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.origins = dict(origins or {})


def _note_origins(origins: dict, base: Mapping, over: Mapping, label: str, prefix: str = "") -> None:
    """Record in ``origins`` (dotted key -> label) the values that :func:`merge` of ``over`` onto ``base``
    takes from ``over``, labelled ``label`` (or the ``source`` of an :class:`_Overrides` table inside it).

    Mirrors :func:`merge`: a table set onto a table merges key by key; any other value replaces whatever
    was there (so the origins recorded below it are dropped). An empty table is recorded by its own key.
    """
    if isinstance(over, _Overrides):
        label = over.source
    for k, v in over.items():
        key = f"{prefix}{k}"
        old = base.get(k) if isinstance(base, Mapping) else None
        if isinstance(v, Mapping) and isinstance(old, Mapping):
            if v:
                origins.pop(key, None)  # an empty table recorded by its own key is empty no more
            _note_origins(origins, old, v, label, key + ".")
            continue
        if isinstance(base, Mapping) and k in base:  # replaced: what was recorded there is gone
            for stale in [o for o in origins if o == key or o.startswith(key + ".")]:
                del origins[stale]
        if isinstance(v, Mapping) and v:
            _note_origins(origins, {}, v, label, key + ".")
        else:
            origins[key] = v.source if isinstance(v, _Overrides) else label


def _origin_of(origins: Mapping, key: str) -> str | None:
    """Where the value of dotted ``key`` (``"a.b[2].c"``) came from, or None if not one place.

    The key itself, else the nearest enclosing key that was set: a value (a list, say) names its origin;
    a table names the one origin of every value inside it, or None if they came from several places (or
    the key is missing there: a required key is missing from the scenario as merged)."""
    cand = key
    while cand:
        if cand in origins:
            return origins[cand]
        inside = {o for k, o in origins.items() if k.startswith(cand + ".")}
        if inside:
            return inside.pop() if len(inside) == 1 and cand == key else None
        cut = max(cand.rfind("."), cand.rfind("["))
        cand = cand[:cut] if cut > 0 else ""
    return None


def dotted_overrides(items, key: str = "--set") -> dict:
    """Dotted scenario keys and their values as the nested overrides :func:`load_scenario` merges.

    The one reading of ``rovctl run --set KEY=VALUE`` (the CLI parses VALUE as TOML first) and of
    ``rovctl.run(..., set={KEY: VALUE})``: ``{"current.speed": 0.3, "scenario.duration": 60.0}``
    becomes ``{"current": {"speed": 0.3}, "scenario": {"duration": 60.0}}``.

    Parameters
    ----------
    items : mapping or iterable of (str, value)
        Dotted keys (``"controller.mrac.gamma"``) and their values, applied in order. A later key
        replaces an earlier value; a table value (a mapping) merges with the keys set inside it before.
    key : str
        What the errors name as the key (``"--set"`` on the command line, ``"set"`` from Python).

    Raises
    ------
    InputError
        A key that is not a dotted string, has an empty part, or descends into a key that an earlier
        item set to a value.
    """
    over: dict = _Overrides(source=key)
    for dotted, val in (items.items() if isinstance(items, Mapping) else items):
        if not isinstance(dotted, str):
            raise InputError(f"keys are dotted strings such as 'current.speed', got {dotted!r}", key=key)
        parts = dotted.strip().split(".")
        if not all(parts):
            raise InputError(f"bad key {dotted!r}", key=key)
        node = over
        for i, part in enumerate(parts[:-1]):
            node = node.setdefault(part, _Overrides(source=key))
            if not isinstance(node, dict):
                raise InputError(f"{'.'.join(parts[:i + 1])} was set to a value by an earlier {key}, so "
                                 f"{dotted.strip()!r} cannot set a key inside it", key=key)
        val = typed_here(val)  # typed where the user stands: a relative file name is read from the cwd
        if isinstance(val, Mapping) and isinstance(node.get(parts[-1]), dict):
            val = merge(node[parts[-1]], val)  # a table merges with earlier keys inside it
        node[parts[-1]] = val
    return over


# --------------------------------------------------------------------------------------------
# the scenario's own tables, declared once (parsing, resolved dump and docs/scenarios.md)

MAX_DURATION = 1e7
"""Largest ``scenario.duration``, s (116 days): a guard against a typo, far beyond any mission."""

MAX_PLANT_SUBSTEPS = 1000
"""Most plant RK4 steps per controller period: the period is one compiled CasADi function whose
expression graph grows with the substeps (1000 at 0.01 s is a 10 s controller period; 1e-12 s would
never finish building), so more is a typo, not a finer simulation."""

SCENARIO = Schema("scenario", {
    "name": string(None, "name of the run (default: the file's stem)"),
    "description": string("", "one line for people"),
    "seed": integer(0, "every random stream derives from it", ge=0),
    "duration": number(REQUIRED, "upper bound of the simulated time", unit="s", gt=0.0, le=MAX_DURATION),
    "model": path(REQUIRED, "the vessel file (models/*.toml)"),
    "stop_when_done": boolean(True, "stop settle_time after the mission ends"),
    "settle_time": number(10.0, "time flown after the mission ends", unit="s", ge=0.0),
}, doc="the run")

RATES = Schema("rates", {
    "plant_dt": number(0.01, "RK4 step of the plant", unit="s", gt=0.0),
    "controller_dt": number(0.02, "controller sample time, a whole multiple of plant_dt", unit="s", gt=0.0),
    "thrust_dt": number(None, "thrust command period, a whole multiple of controller_dt (default: controller_dt)",
                        unit="s", gt=0.0),
}, doc="multirate loop")

FRAME = Schema("frame", {
    "origin": vector(2, [0.0, 0.0], "[north, east] of the local frame; absolute (UTM) coordinates are flown "
                     "relative to it", unit="m"),
}, doc="local frame")

INITIAL = Schema("initial", {
    "eta": vector(6, REQUIRED, "initial pose x, y, z, φ, θ, ψ (absolute frame)", unit="m, rad"),
    "nu": vector(6, [0.0] * 6, "initial body velocity u, v, w, p, q, r", unit="m/s, rad/s"),
}, doc="initial state")

PLANT = Schema("plant", {
    "form": choice(("thesis", "extended"), "thesis", "model form of the truth plant"),
    "model": path(None, "another vessel file for the plant (default: the scenario's)"),
    "parameter_error": number(0.0, "relative θ error, uniform in ±parameter_error, seeded", ge=0.0, le=0.95),
    "theta": mapping(number(), doc="absolute θ values by name applied after the errors"),
    "umbilical": choice(("spring", "moordyn", "none"), "spring", "tether: thesis K_cd spring, MoorDyn, none"),
    "thruster_time_constant": number(0.0, "first-order lag of every thruster (0: none)", unit="s", ge=0.0),
    "actuation": choice(("thrusters", "generalised"), "thrusters",
                        "allocate τ to the thrusters, or apply τ directly clipped to tau_max"),
    "tau_max": vector(6, [np.inf] * 6, "per-DOF limits of generalised actuation (inf: none)", unit="N, N·m",
                      gt=0.0, allow_inf=True),
}, doc="the truth plant")

_SONAR_SENSOR = Schema("sensors.sonar", {
    "dt": number(None, "ping period (default: every controller sample)", unit="s", ge=0.0, attr="sonar_dt",
                 convert=lambda v: float(v) or None),
    "noise_std": number(0.0, "range noise", unit="m", ge=0.0, attr="sonar_noise_std"),
    "dropout_probability": number(0.0, "chance per sample that a beam returns nothing", ge=0.0, le=1.0,
                                  attr="sonar_dropout_probability"),
}, doc="sonar measurements")

_LOAD_CELL_SENSOR = Schema("sensors.load_cell", {
    "noise_std": number(0.0, "noise of the tether load cell per body axis (controller.feed_forward = \"tether\")",
                        unit="N", ge=0.0, attr="load_cell_noise_std"),
}, doc="the tether load cell at the attachment point")

SENSORS = Schema("sensors", {
    "measured": list_of(choice(STATE_NAMES), list(STATE_NAMES), "measured state names", convert=tuple),
    "noise_std": mapping(number(ge=0.0), doc="standard deviation per state name (m, rad, m/s, rad/s)",
                         keys=STATE_NAMES),
    "dt": number(None, "measurement period (default: every controller sample)", unit="s", ge=0.0,
                 convert=lambda v: float(v) or None),
    "dropout_rate": number(0.0, "drop-outs per second (Poisson)", unit="1/s", ge=0.0),
    "dropout_duration": vector(2, [2.0, 8.0], "[min, max] duration of a drop-out, uniform", unit="s", ge=0.0,
                               convert=lambda a: (float(a[0]), float(a[1]))),
    "outlier_probability": number(0.0, "chance per sample of a position outlier", ge=0.0, le=1.0),
    "outlier_size": number(10.0, "size of an outlier", unit="m", ge=0.0),
    "sonar": table(_SONAR_SENSOR, flatten=True),
    "load_cell": table(_LOAD_CELL_SENSOR, flatten=True),
}, doc="navigation and sonar measurements")

_FAILED_THRUSTER = Schema("faults.failed_thrusters", {
    "name": string(REQUIRED, "thruster name of the vessel file"),
    "time": number(0.0, "time of the failure", unit="s", ge=0.0),
}, doc="one failed thruster")

FAULTS = Schema("faults", {
    "failed_thrusters": list_of(_FAILED_THRUSTER, [], "thrusters that fail, with the time"),
    "lateral_failure_time": number(None, "the lateral thruster(s) — those pushing along body y — fail at this time",
                                   unit="s", ge=0.0),
    "rpm_mapping": mapping(string(REQUIRED, "thruster name"), {},
                           "thruster → the thruster whose rpm map drives it (the thesis sea-trial bug: "
                           "{ lateral = \"port\" })"),
    "sonar_outages": list_of(vector(2, doc="[start, end]", unit="s", ge=0.0), [],
                             "intervals [start, end] in which every sonar beam returns nothing", unit="s"),
}, doc="faults")

CONTROLLER = Schema("controller", {
    "type": choice(("mrac", "nmpc", "pid"), "mrac", "the controller (pid: the fixed-gain baseline)"),
    "state": choice(("true", "measured", "observer"), "true", "the state the controller sees"),
    "theta": mapping(number(), doc="the controller's model: θ values by name replacing the vessel file's"),
    "mrac": Field("any", None, "the MRAC (see [controller.mrac])"),
    "nmpc": Field("any", None, "the NMPC (see [controller.nmpc])"),
    "pid": Field("any", None, "the fixed-gain baseline (see [controller.pid])"),
    "feed_forward": choice(("none", "tether"), "none",
                           "tether: add −[f̃; r_att × f̃] of the load cell's tether force f̃ to the command"),
}, doc="the controller")

NMPC_REF = Schema("controller.nmpc", {
    "config": path("../mpc/default.toml", "the NMPC set-up file (mpc/*.toml); any other key of it overrides it"),
}, doc="the NMPC set-up")

BOTTOM_FOLLOWING = Schema("bottom_following", {
    "look_ahead_time": number(2.0, "sonar look-ahead along the path", unit="s", ge=0.0),
    "filter_time_constant": number(1.0, "low-pass of the seabed estimate", unit="s", gt=0.0),
}, doc="altitude keeping from the sonar")

_OTHER_TABLES = ("allocation", "guidance", "excitation", "survey", "seabed", "observer", "current", "umbilical",
                 "supervisor", "tether_force")
"""Top-level tables owned and checked by other modules."""

TOP = Schema("", {
    "scenario": table(SCENARIO), "rates": table(RATES), "frame": table(FRAME), "initial": table(INITIAL),
    "plant": Field("any", None, "see [plant]"), "controller": Field("any", None, "see [controller]"),
    "sensors": Field("any", None, "see [sensors]"), "faults": Field("any", None, "see [faults]"),
    "bottom_following": Field("any", None, "see [bottom_following]"),
    **{k: Field("any", None, f"owned by its module (see [{k}])") for k in _OTHER_TABLES},
}, doc="a scenario file")

SCENARIO_SCHEMAS = (SCENARIO, RATES, FRAME, INITIAL, PLANT, CONTROLLER, NMPC_REF, SENSORS, FAULTS,
                    BOTTOM_FOLLOWING)
"""The scenario's own tables in the order of docs/scenarios.md."""


DOCS_BEGIN = "<!-- BEGIN GENERATED by rovctl.mission.scenario.write_schema_docs; edit the schemas, not this -->"
DOCS_END = "<!-- END GENERATED -->"


def documented_schemas() -> tuple:
    """Every declared configuration table, in the order of docs/scenarios.md."""
    from ..control.allocation import ALLOCATION
    from ..studies.campaign import CAMPAIGN_TABLE, SUMMARY_TABLE
    from ..world.environment import CURRENT
    from ..studies.excitation import EXCITATION
    from ..guidance import GUIDANCE
    from ..control.mrac import MRAC_SCHEMA
    from ..control.baseline import PID_SCHEMA
    from ..control.nmpc import NMPC_SCHEMA
    from ..control.observer import OBSERVER
    from ..vessel.params import VESSEL
    from ..world.seabed import SEABED_SCHEMAS
    from .supervisor import SUPERVISOR
    from .survey import SURVEY
    from ..world.umbilical import UMBILICAL
    from ..world.tether_force import TETHER_FORCE

    return SCENARIO_SCHEMAS + (SUPERVISOR, MRAC_SCHEMA, PID_SCHEMA, ALLOCATION, GUIDANCE, EXCITATION, SURVEY,
                               *SEABED_SCHEMAS.values(), OBSERVER, CURRENT, UMBILICAL, TETHER_FORCE, NMPC_SCHEMA,
                               VESSEL, CAMPAIGN_TABLE, SUMMARY_TABLE)


def schema_markdown() -> str:
    """The generated part of docs/scenarios.md: one Markdown table per declared table."""
    return markdown_tables(documented_schemas())


def write_schema_docs(path="docs/scenarios.md") -> None:
    """Rewrite the generated part of ``path`` (between :data:`DOCS_BEGIN` and :data:`DOCS_END`)."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    head, rest = text.split(DOCS_BEGIN, 1)
    _, tail = rest.split(DOCS_END, 1)
    p.write_text(f"{head}{DOCS_BEGIN}\n{schema_markdown()}{DOCS_END}{tail}", encoding="utf-8")


def scenario_field(keys) -> Field:
    """The declared :class:`~rovctl.config.Field` of a scenario key, e.g. ``("plant", "parameter_error")``.

    Used by campaigns to check a dimension's values against the key they set.
    """
    from ..world.environment import CURRENT
    from ..world.umbilical import UMBILICAL

    tables = {s.key: s for s in SCENARIO_SCHEMAS}
    tables["current"] = CURRENT
    tables["umbilical"] = UMBILICAL
    schema, f = tables.get(keys[0]), None
    for k in keys[1:]:
        if schema is None or k not in schema.fields:
            raise KeyError(".".join(keys))
        f = schema.fields[k]
        schema = f.schema
    if f is None:
        raise KeyError(".".join(keys))
    return f


@dataclass(frozen=True)
class PlantConfig:
    """The truth plant: model form, parameter errors, fixed θ overrides, umbilical, thrusters.

    Attributes
    ----------
    form : str
        ``"thesis"`` or ``"extended"`` (see :class:`rovctl.vessel.model.ModelOptions`).
    model : str or None
        A different vessel file for the plant (default: the scenario's).
    parameter_error : float
        Relative error, uniform in ±parameter_error per θ entry, seeded (M by a congruence that keeps
        it positive definite).
    theta : dict
        Absolute θ values by name applied after the errors (e.g. reduced yaw damping).
    umbilical : str
        ``"spring"`` (the thesis K_cd term), ``"moordyn"`` (lumped-mass tether; K_cd set to 0), ``"none"``.
    thruster_time_constant : float
        First-order lag of every thruster, s (0: none).
    actuation : str
        ``"thrusters"``: τ is allocated to the thrusters, whose forces reach the plant (saturation is
        real). ``"generalised"``: the plant receives the controller's τ directly, clipped to ±tau_max per
        DOF — what the thesis simulated (it had no thruster model in §4.2).
    tau_max : ndarray, shape (6,)
        Per-DOF limits for ``"generalised"`` actuation, N and N·m (inf: none).
    """

    form: str = "thesis"
    model: str | None = None
    parameter_error: float = 0.0
    theta: dict = field(default_factory=dict)
    umbilical: str = "spring"
    thruster_time_constant: float = 0.0
    actuation: str = "thrusters"
    tau_max: np.ndarray = field(default_factory=lambda: np.full(6, np.inf))

    @classmethod
    def from_dict(cls, d, source="<dict>", base_dir=None) -> "PlantConfig":
        """Validate a ``[plant]`` table (``model`` resolved against ``base_dir``)."""
        return cls(**PLANT.parse(d, source, base_dir=base_dir))

    def to_dict(self) -> dict:
        """The ``[plant]`` table with every default filled in."""
        return PLANT.dump(self)


@dataclass(frozen=True)
class SensorConfig:
    """Navigation measurements: which states, how noisy, how often, and drop-outs.

    Attributes
    ----------
    measured : tuple of str
        State names that are measured (the thesis experiment: x, y, z, psi, u, r).
    noise_std : dict
        Standard deviation per state name (m, rad, m/s, rad/s); missing names are noise-free.
    dt : float
        Measurement period, s.
    dropout_rate : float
        Drop-outs per second (Poisson); during a drop-out the values freeze, then jump (thesis §5.2).
    dropout_duration : tuple of float
        (min, max) duration of a drop-out, s (uniform).
    outlier_probability : float
        Chance per sample that a position measurement is replaced by an outlier.
    outlier_size : float
        Size of an outlier, m.
    sonar_dt : float or None
        Sonar ping period, s (default: every controller sample).
    sonar_noise_std : float
        Sonar range noise, m.
    sonar_dropout_probability : float
        Chance per sample that a beam returns nothing.
    load_cell_noise_std : float
        Noise of the tether load cell per body axis, N (read by ``controller.feed_forward = "tether"``).
    """

    measured: tuple = STATE_NAMES
    noise_std: dict = field(default_factory=dict)
    dt: float | None = None
    dropout_rate: float = 0.0
    dropout_duration: tuple = (2.0, 8.0)
    outlier_probability: float = 0.0
    outlier_size: float = 10.0
    sonar_dt: float | None = None
    sonar_noise_std: float = 0.0
    sonar_dropout_probability: float = 0.0
    load_cell_noise_std: float = 0.0

    @classmethod
    def from_dict(cls, d, source="<dict>") -> "SensorConfig":
        """Validate a ``[sensors]`` table."""
        v = SENSORS.parse(d, source)
        if v["dropout_duration"][0] > v["dropout_duration"][1]:
            raise InputError("minimum must not exceed maximum", source, "sensors.dropout_duration")
        return cls(**v)

    def to_dict(self) -> dict:
        """The ``[sensors]`` table with every default filled in."""
        return SENSORS.dump(self)

    def std_vector(self) -> np.ndarray:
        """Noise standard deviation per state, (12,), in STATE_NAMES order."""
        return np.array([self.noise_std.get(n, 0.0) for n in STATE_NAMES])

    def measured_mask(self) -> np.ndarray:
        """Which of the 12 states are measured, (12,) bool."""
        return np.array([n in self.measured for n in STATE_NAMES])


@dataclass(frozen=True)
class FaultConfig:
    """Faults: thrusters failing at given times, and the thesis's rpm-mapping bug.

    Attributes
    ----------
    failures : tuple of (str, float)
        (thruster name, time s) pairs; from that time the thruster gives no force and the
        allocation (or NMPC) drops it.
    rpm_mapping : dict
        {thruster: thruster whose rpm map drives it}; empty: every thruster its own. The thesis sea-trial
        bug (§5.1.5), the lateral thruster's rpm computed with the port/starboard coefficients, is
        ``{"lateral": "port"}`` (scenarios/thesis_experiment_bug.toml): data, not a name in the code.
    sonar_outages : tuple of (float, float)
        Intervals [start, end), s, in which every sonar beam returns nothing (a failed altimeter
        board, a cable fault): what the supervisor's ``altitude_lost`` condition is for.
    """

    failures: tuple = ()
    rpm_mapping: dict = field(default_factory=dict)
    sonar_outages: tuple = ()

    def sonar_out(self, t):
        """Whether the sonars are silent at time ``t`` (a float: a bool; an array of times: a bool array)."""
        if np.ndim(t) == 0:
            return any(a <= t < b for a, b in self.sonar_outages)
        t = np.asarray(t, float)
        out = np.zeros(t.shape, bool)
        for a, b in self.sonar_outages:
            out |= (a <= t) & (t < b)
        return out

    @classmethod
    def from_dict(cls, d, source, params: VesselParameters) -> "FaultConfig":
        """Validate a ``[faults]`` table against the plant's thruster names."""
        v = FAULTS.parse(d, source)
        failures = []
        for i, item in enumerate(v["failed_thrusters"]):
            if item["name"] not in params.thruster_names:
                raise InputError(f"unknown thruster {item['name']!r}; the model has {', '.join(params.thruster_names)}",
                                 source, f"faults.failed_thrusters[{i}].name")
            failures.append((item["name"], item["time"]))
        if v["lateral_failure_time"] is not None:
            from ..vessel.thrusters import lateral_thrusters

            lateral = lateral_thrusters(params)
            if not lateral:
                raise InputError("the vessel has no lateral thruster (one pushing along body y): name the thrusters "
                                 "in faults.failed_thrusters", source, "faults.lateral_failure_time")
            failures.extend((params.thruster_names[i], v["lateral_failure_time"]) for i in lateral)
        for name, other in v["rpm_mapping"].items():
            for n in (name, other):
                if n not in params.thruster_names:
                    raise InputError(f"unknown thruster {n!r}; the model has {', '.join(params.thruster_names)}",
                                     source, f"faults.rpm_mapping.{name}")
        outages = []
        for i, (a, b) in enumerate(v["sonar_outages"]):
            if b <= a:
                raise InputError(f"the end {b:g} s must come after the start {a:g} s", source,
                                 f"faults.sonar_outages[{i}]")
            outages.append((float(a), float(b)))
        return cls(failures=tuple(failures), rpm_mapping=dict(v["rpm_mapping"]), sonar_outages=tuple(outages))

    def to_dict(self) -> dict:
        """The ``[faults]`` table with every default filled in."""
        return FAULTS.dump({"failed_thrusters": [{"name": n, "time": t} for n, t in self.failures],
                            "rpm_mapping": dict(self.rpm_mapping),
                            "sonar_outages": [list(o) for o in self.sonar_outages]})

    def mapping(self) -> dict | None:
        """The rpm mapping override for the thruster chain (``rpm_mapping``), or None."""
        return dict(self.rpm_mapping) or None


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario: every table parsed, every default filled in.

    ``input_files`` is a tuple of the absolute paths of every file the scenario read, each once, in
    the order read: the scenario and its ``extends`` chain, the vessel file and its chain, a plant
    vessel file and its chain, the NMPC set-up, a seabed grid file, a θ̂ init file.
    ``scenario_files`` is its first part: the scenario and its ``extends`` chain.
    ``tether_force`` is the ``[tether_force]`` table (an applied pull at the attachment point,
    :class:`rovctl.world.tether_force.TetherForceConfig`) or None; ``feed_forward`` is
    ``controller.feed_forward`` (``"tether"``: the load cell's measured tether wrench is cancelled).
    """

    name: str
    source: str
    seed: int
    duration: float
    model_path: str
    params: VesselParameters
    plant_params: VesselParameters
    plant: PlantConfig
    plant_dt: float
    controller_dt: float
    thrust_dt: float
    eta0: np.ndarray
    nu0: np.ndarray
    controller_type: str
    state_source: str
    mrac: MRACConfig | None
    nmpc: Any
    allocation: Any
    guidance: Any
    sensors: SensorConfig
    faults: FaultConfig
    survey: Any = None
    seabed: Any = None
    bottom_following: dict = field(default_factory=dict)
    observer: Any = None
    current: Any = None
    umbilical: Any = None
    supervisor: Any = None
    description: str = ""
    stop_when_done: bool = True
    settle_time: float = 10.0
    theta_hat_init_path: str | None = None
    controller_theta: dict = field(default_factory=dict)
    excitation: Any = None
    pid: Any = None
    tether_force: Any = None
    feed_forward: str = "none"
    origin: np.ndarray = field(default_factory=lambda: np.zeros(2))
    raw: dict = field(default_factory=dict)
    input_files: tuple = ()
    scenario_files: tuple = ()

    @property
    def is_survey(self) -> bool:
        return self.survey is not None

    def with_controller(self, kind: str) -> "Scenario":
        """The same scenario flown by another controller (for ``rovctl compare``)."""
        return load_scenario(self.source, overrides={"controller": {"type": kind}}, _raw=self.raw,
                             _files=self.scenario_files)


def _read_with_base(path: Path, _seen=(), _files: list | None = None, _origins: dict | None = None) -> dict:
    """A scenario's tables, with ``extends = "other.toml"`` merged underneath (recursively).

    A scenario that extends another keeps every table of the other and replaces or merges what it
    sets itself (tables merge key by key, other values replace). Paths stay relative to the file
    that names them: the extending file must live in the same folder as its base. ``_origins``
    receives the file each value comes from (dotted key -> the file's name, as the user would type it:
    the base's relative to the extending file's folder), for the errors of :func:`load_scenario`.
    """
    raw = read_toml(path)
    if _files is not None:
        _files.append(str(path.resolve()))
    base = raw.pop("extends", None)
    if base is None:
        if _origins is not None:
            _note_origins(_origins, {}, raw, str(path))
        return raw
    if not isinstance(base, str):
        raise InputError("must be the path of another scenario file", path, "extends")
    base_path = (path.parent / base).resolve()
    if base_path in _seen or base_path == path.resolve():
        raise InputError(f"{base!r} extends itself (a cycle)", path, "extends")
    if base_path.parent != path.resolve().parent:
        raise InputError("the base scenario must be in the same folder (relative paths would change)", path,
                         "extends")
    if not base_path.is_file():
        raise InputError(f"base scenario {base!r} not found", path, "extends")
    # read by the name the user would give it (the errors name it so); the checks above used the resolved path
    below = _read_with_base(path.parent / base, _seen + (path.resolve(),), _files, _origins)
    if _origins is not None:
        _note_origins(_origins, below, raw, str(path))
    return merge(below, raw)


def _resolve(base: Path, p: str | None) -> str | None:
    if p is None:
        return None
    q = Path(p)
    return str(q if q.is_absolute() else (relative_base(p, base) / q))


def load_scenario(path, overrides: Mapping | None = None, _raw: Mapping | None = None,
                  _files: tuple | None = None) -> Scenario:
    """Load, merge ``overrides`` onto, and validate a scenario file.

    The tables are merged (the bases it ``extends``, the file, ``overrides``) and checked once; an error
    names where the offending value was written: the file, the base file it came from, or the ``key`` of
    :func:`dotted_overrides` (``--set``, ``set``) for a value typed there. The values of a plain
    ``overrides`` mapping count as the file's.

    Raises
    ------
    InputError
        Naming that origin and the dotted key of the first problem.
    """
    path = Path(path)
    scenario_files: list = []
    if _raw is not None:
        raw = dict(_raw)
        origins = dict(getattr(_raw, "origins", {}))
        scenario_files = list(_files or (str(path.resolve()),))
    else:
        origins = {}
        raw = _read_with_base(path, _files=scenario_files, _origins=origins)
    if overrides:
        # an _Overrides table (dotted_overrides: --set, set=) names itself; the values of a plain mapping
        # are the loaded file's (a campaign's run, say, whose caller names the run)
        _note_origins(origins, raw, overrides, str(path))
        raw = merge(raw, overrides)
    src = str(path)
    try:
        return _build(path, _Raw(raw, origins=origins), src, scenario_files)
    except InputError as exc:
        # checked on the merged tables, named after the file (or --set) the offending value came from
        where = _origin_of(origins, exc.key) if exc.source == src and exc.key else None
        if where is None or where == src:
            raise
        raise InputError(exc.reason, where, exc.key) from None


def _build(path: Path, raw: dict, src: str, scenario_files: list) -> Scenario:
    """:func:`load_scenario` of the merged tables ``raw``; errors name ``src``."""
    base = path.parent
    top_v = TOP.parse(raw, src, base_dir=base)  # unknown top-level tables; [scenario] … [initial]
    top = Table(raw, src, "")
    for k in TOP.fields:
        top.raw(k)

    sc = top_v["scenario"]
    name = sc["name"] if sc["name"] is not None else path.stem
    seed, duration, description = sc["seed"], sc["duration"], sc["description"]
    model_path = sc["model"]
    stop_when_done, settle_time = sc["stop_when_done"], sc["settle_time"]
    try:
        params = load_vessel(model_path)
    except InputError as exc:
        raise InputError(f"model file {raw['scenario']['model']!r}: {exc}", src, "scenario.model") from None

    rates = top_v["rates"]
    plant_dt, controller_dt = rates["plant_dt"], rates["controller_dt"]
    thrust_dt = rates["thrust_dt"] if rates["thrust_dt"] is not None else controller_dt
    for key, v in (("controller_dt", controller_dt), ("thrust_dt", thrust_dt)):
        ratio = v / plant_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise InputError(f"must be a whole multiple of plant_dt = {plant_dt:g} s (got {v:g})", src, f"rates.{key}")
    if controller_dt / plant_dt > MAX_PLANT_SUBSTEPS + 1e-9:
        raise InputError(f"gives {controller_dt / plant_dt:.3g} plant steps per controller period "
                         f"(controller_dt = {controller_dt:g} s); at most {MAX_PLANT_SUBSTEPS}", src, "rates.plant_dt")
    ratio = thrust_dt / controller_dt
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise InputError(f"must be a whole multiple of controller_dt = {controller_dt:g} s", src, "rates.thrust_dt")

    origin = top_v["frame"]["origin"]
    eta0, nu0 = top_v["initial"]["eta"], top_v["initial"]["nu"]
    # Absolute coordinates (e.g. UTM northings of 7e6 m) are moved to a local frame at ``origin``
    # before anything runs: differences of large numbers lose digits in every squared distance.
    eta0 = eta0 - np.array([origin[0], origin[1], 0, 0, 0, 0])

    plant = PlantConfig.from_dict(raw.get("plant"), src, base_dir=base)
    plant_params = params
    if plant.model is not None:
        try:
            plant_params = load_vessel(plant.model)
        except InputError as exc:
            raise InputError(f"plant model file: {exc}", src, "plant.model") from None
    from ..vessel.model import THETA_NAMES

    for k in plant.theta:
        if k not in THETA_NAMES:
            raise InputError("unknown parameter (θ names: M_11 … w_6, see theta.json)", src, f"plant.theta.{k}")

    ctl = CONTROLLER.parse(raw.get("controller"), src, base_dir=base)
    controller_type, state_source = ctl["type"], ctl["state"]
    controller_theta = ctl["theta"]  # the controller's own model: θ values by name replacing the vessel file's
    for k in controller_theta:
        if k not in THETA_NAMES:
            raise InputError("unknown parameter (θ names: M_11 … w_6, see theta.json)", src, f"controller.theta.{k}")
    mrac_cfg = None
    theta_path = None
    if ctl["mrac"] or controller_type == "mrac":
        mrac_cfg = MRACConfig.from_dict(ctl["mrac"], src)
        if mrac_cfg.theta_hat_init not in ("nominal", "zero"):
            theta_path = _resolve(base, mrac_cfg.theta_hat_init)
            if not Path(theta_path).is_file():
                raise InputError(f"θ file {mrac_cfg.theta_hat_init!r} not found", src, "controller.mrac.theta_hat_init")
            theta_path = str(Path(theta_path).absolute())
            # written back absolute, so the resolved scenario.toml loads from its run folder
            mrac_cfg = dataclasses.replace(mrac_cfg, theta_hat_init=theta_path)
    nmpc_cfg = None
    nt = Table(ctl["nmpc"], src, "controller.nmpc")
    if nt.data or controller_type == "nmpc":
        nmpc_cfg = _load_nmpc(nt, base, src)
    pid_cfg = None
    if ctl["pid"] or controller_type == "pid":
        from ..control.baseline import PIDConfig

        # the automatic gains resolved from the vessel, so the resolved scenario.toml holds the numbers flown
        pid_cfg = PIDConfig.from_dict(ctl["pid"], src).for_vessel(
            params, controller_theta, plant.tau_max if plant.actuation == "generalised" else None, controller_dt)

    from ..control.allocation import AllocationConfig
    from ..guidance import GuidanceConfig

    allocation = AllocationConfig.from_dict(top.raw("allocation", {}), src)
    excitation = None
    if top.has("excitation"):
        from ..studies.excitation import ExcitationConfig

        if top.has("guidance"):
            raise InputError("give either [guidance] or [excitation] (an identification manoeuvre)", src, "excitation")
        excitation = ExcitationConfig.from_dict(top.raw("excitation"), src)
        guidance = None
    else:
        guidance = GuidanceConfig.from_dict(top.raw("guidance", {}), src)
    if guidance is not None and guidance.waypoints is not None and np.any(origin != 0):
        wp = np.array(guidance.waypoints, dtype=float) - np.array([origin[0], origin[1], 0.0])
        wp.setflags(write=False)
        guidance = dataclasses.replace(guidance, waypoints=wp)
    sensors = SensorConfig.from_dict(raw.get("sensors"), src)
    faults = FaultConfig.from_dict(raw.get("faults"), src, plant_params)

    survey = seabed = None
    bottom = {}
    if top.has("survey"):
        from ..world.seabed import SeabedConfig
        from .survey import SurveyConfig

        survey = SurveyConfig.from_dict(top.raw("survey"), src)
        g_table = top.raw("guidance", {}) or {}
        if "U_r" in g_table and abs(float(g_table["U_r"]) - survey.speed) > 1e-12:
            raise InputError(f"guidance.U_r = {g_table['U_r']} contradicts survey.speed = {survey.speed}; give one",
                             src, "guidance.U_r")
        guidance = dataclasses.replace(guidance, U_r=survey.speed)
        seabed = SeabedConfig.from_dict(top.raw("seabed", {}), src, base_dir=base, survey=survey)
        bottom = BOTTOM_FOLLOWING.parse(raw.get("bottom_following"), src)
    elif top.has("seabed"):
        raise InputError("a [seabed] needs a [survey]", src, "seabed")
    elif top.has("bottom_following"):
        raise InputError("a [bottom_following] needs a [survey]", src, "bottom_following")

    observer = None
    if top.has("observer") or state_source == "observer":
        from ..control.observer import ObserverConfig

        observer = ObserverConfig.from_dict(top.raw("observer", {}), src)

    current = None
    if top.has("current"):
        from ..world.environment import CurrentConfig

        current = CurrentConfig.from_dict(top.raw("current"), src, where="current")
    umbilical = None
    if plant.umbilical == "moordyn" or top.has("umbilical"):
        from ..world.umbilical import UmbilicalConfig

        umbilical = UmbilicalConfig.from_dict(top.raw("umbilical", {}), src)
    tether_force = None
    if top.has("tether_force"):
        from ..world.tether_force import TetherForceConfig

        if plant.umbilical != "none":
            raise InputError(f"an applied [tether_force] is the tether: set plant.umbilical = \"none\" (it is "
                             f"{plant.umbilical!r}, which would pull as well)", src, "plant.umbilical")
        tether_force = TetherForceConfig.from_dict(top.raw("tether_force"), src)
    feed_forward = ctl["feed_forward"]
    if feed_forward == "tether" and tether_force is None and plant.umbilical != "moordyn":
        raise InputError("a tether feed-forward needs a tether with a load cell: a [tether_force] table or "
                         "plant.umbilical = \"moordyn\"", src, "controller.feed_forward")
    from .supervisor import SupervisorConfig

    supervisor = SupervisorConfig.from_dict(top.raw("supervisor", {}), src)
    top.finish()

    return Scenario(
        name=name,
        source=src,
        seed=seed,
        duration=duration,
        model_path=model_path,
        params=params,
        plant_params=plant_params,
        plant=plant,
        plant_dt=plant_dt,
        controller_dt=controller_dt,
        thrust_dt=thrust_dt,
        eta0=eta0,
        nu0=nu0,
        controller_type=controller_type,
        state_source=state_source,
        mrac=mrac_cfg,
        nmpc=nmpc_cfg,
        pid=pid_cfg,
        allocation=allocation,
        guidance=guidance,
        sensors=sensors,
        faults=faults,
        survey=survey,
        seabed=seabed,
        bottom_following=bottom,
        observer=observer,
        current=current,
        umbilical=umbilical,
        supervisor=supervisor,
        description=description,
        stop_when_done=stop_when_done,
        settle_time=settle_time,
        theta_hat_init_path=theta_path,
        controller_theta=controller_theta,
        excitation=excitation,
        tether_force=tether_force,
        feed_forward=feed_forward,
        origin=origin,
        raw=raw,
        input_files=_input_files(scenario_files, params, plant_params, nmpc_cfg, seabed, theta_path),
        scenario_files=tuple(scenario_files),
    )


def _input_files(scenario_files, params, plant_params, nmpc_cfg, seabed, theta_path) -> tuple:
    """Absolute paths of every file a scenario read, each once, in the order read."""
    files = list(scenario_files) + list(params.files)
    if plant_params is not params:
        files += list(plant_params.files)
    if nmpc_cfg is not None and Path(str(nmpc_cfg.source)).is_file():
        files.append(nmpc_cfg.source)
    if seabed is not None and seabed.type == "file":
        files.append(seabed.path)
    if theta_path is not None:
        files.append(theta_path)
    return tuple(dict.fromkeys(str(Path(f).resolve()) for f in files))


def _load_nmpc(t: Table, base: Path, src: str):
    from ..control.nmpc import NMPCConfig

    cfg_path = NMPC_REF.fields["config"].check(t.data.get("config", NMPC_REF.fields["config"].default), src,
                                               "controller.nmpc.config", base)
    data = read_toml(cfg_path)
    over = {k: v for k, v in t.data.items() if k != "config"}
    return NMPCConfig.from_dict(merge(data, over), cfg_path)


def _plain(obj) -> dict:
    """A config object's table: its ``to_dict``, which every config class derives from its schema."""
    return None if obj is None else obj.to_dict()


def scenario_to_dict(s: Scenario) -> dict:
    """The resolved scenario as plain data (every default filled in), for ``scenario.toml``."""
    out = {
        "scenario": SCENARIO.dump({"name": s.name, "description": s.description, "seed": s.seed,
                                   "duration": s.duration, "model": str(Path(s.model_path).absolute()),
                                   "stop_when_done": s.stop_when_done, "settle_time": s.settle_time}),
        "rates": RATES.dump({"plant_dt": s.plant_dt, "controller_dt": s.controller_dt, "thrust_dt": s.thrust_dt}),
        "frame": FRAME.dump({"origin": s.origin}),
        "initial": INITIAL.dump({"eta": s.eta0 + np.r_[s.origin, 0, 0, 0, 0], "nu": s.nu0}),
        "plant": s.plant.to_dict(),
        "controller": CONTROLLER.dump({"type": s.controller_type, "state": s.state_source,
                                       "theta": s.controller_theta, "feed_forward": s.feed_forward}),
        "allocation": _plain(s.allocation),
        "guidance": _plain(s.guidance),
        "sensors": s.sensors.to_dict(),
        "faults": s.faults.to_dict(),
    }
    wp = out["guidance"].get("waypoints") if isinstance(out.get("guidance"), dict) else None
    if wp:  # back to the absolute frame the scenario file uses
        wp["x"] = [v + float(s.origin[0]) for v in wp["x"]]
        wp["y"] = [v + float(s.origin[1]) for v in wp["y"]]
    if s.mrac is not None:
        out["controller"]["mrac"] = _plain(s.mrac)
    if s.pid is not None:
        out["controller"]["pid"] = _plain(s.pid)
    if s.nmpc is not None:  # the set-up file it was read from, then every value (overrides included)
        out["controller"]["nmpc"] = {**NMPC_REF.dump({"config": s.nmpc.source}), **_plain(s.nmpc)}
    if s.guidance is None:
        del out["guidance"]
    for key in ("survey", "seabed", "observer", "current", "umbilical", "excitation", "tether_force"):
        v = getattr(s, key)
        if v is not None:
            out[key] = _plain(v)
    if s.supervisor is not None:
        out["supervisor"] = _plain(s.supervisor)
    if s.bottom_following:
        out["bottom_following"] = BOTTOM_FOLLOWING.dump(s.bottom_following)
    return out
