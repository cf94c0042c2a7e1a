"""Monte Carlo campaigns: many seeded scenario runs on this machine's processes or a Dask cluster, resumable,
one CSV row per run.

A campaign file (``campaigns/*.toml``) names a base scenario and the dimensions sampled per run:

.. code-block:: toml

    [campaign]
    name = "robustness"
    scenario = "../scenarios/survey.toml"   # relative to the campaign file
    runs = 200
    seed = 2007

    [dimensions]
    parameter_error = 0.5                                 # a constant
    current_speed = { min = 0.0, max = 0.3 }              # uniform in [min, max]
    current_direction_deg = { min = 0.0, max = 360.0 }
    sonar_dropout_probability = 0.1
    lateral_failure = { probability = 0.0 }               # true with this probability
    controller = { each = ["mrac", "nmpc"] }              # every value, paired (see below)

    [fixed]          # nested overrides merged into every run (any scenario key)
    plant = { umbilical = "moordyn" }

    [summary]        # success criteria and the worst-run ranking
    criteria = { mission_complete = true, min_altitude_m = { min = 1.0 } }
    worst_metric = "min_altitude_m"
    worst_is = "low"
    n_worst = 10

A run is successful when it did not raise and meets every criterion (a boolean metric equal to the
given value, a number within ``min``/``max``); with no criteria, when it did not raise and its
``success`` metric (if any) is true.

Dimension specifications
------------------------
* a number, boolean or string: the same value in every run;
* ``{ min = a, max = b }``: uniform in [a, b] (numbers only);
* ``{ choices = [...] }``: one of the values, uniformly;
* ``{ probability = p }``: a boolean, true with probability p;
* ``{ each = [...] }``: every value, for every random sample. With ``each`` dimensions of k value
  combinations, run ``r`` is sample ``r // k`` with combination ``r % k``; the runs of a sample share
  the sampled values *and the seed*, so controllers are compared on the same current, parameter
  errors and noise (a paired design). Without ``each``, sample = run and every run has its own seed.

Dimensions and the overrides they set
-------------------------------------
``overrides`` is a nested dict that the run function merges onto the scenario's TOML
(:func:`rovctl.mission.scenario.merge`: tables merge key by key, other values replace). The mapping
(:data:`DIMENSIONS`), matching the scenario format of :mod:`rovctl.mission.scenario`:

================================  =====================================  ==========================
dimension                         override key                           meaning
================================  =====================================  ==========================
``parameter_error``               ``plant.parameter_error``              plant θ_i × (1 + U(−e, e)),
                                                                         e ≤ 0.95, drawn by the
                                                                         plant with the run's seed
``current_speed``                 ``current.speed``                      mean current, m/s
``current_direction_deg``         ``current.direction_deg``              flows towards, deg from N
``sonar_noise_std``               ``sensors.sonar.noise_std``            range noise σ, m
``sonar_dropout_probability``     ``sensors.sonar.dropout_probability``  per-sample drop-out
``lateral_failure``               ``faults.lateral_failure_time``        true: set to
                                                                         ``lateral_failure_time``;
                                                                         false: not overridden
                                                                         (the scenario's own)
``lateral_failure_time``          (with ``lateral_failure``)             s (default 300)
``controller``                    ``controller.type``                    "mrac", "nmpc" or "pid"
``umbilical``                     ``plant.umbilical``                    "none" or "moordyn" (the
                                                                         tether on the truth plant)
``tether_length``                 ``umbilical.length``                   unstretched tether, m
================================  =====================================  ==========================

``[fixed]`` holds further overrides (any scenario key, e.g. ``plant = { umbilical = "moordyn" }``),
merged under the sampled ones. Before anything runs, every run's scenario is loaded with its
overrides (with the default run function), so a bad key is one line and exit code 2 at start-up,
not a column of failed runs.

Seeds
-----
Sample ``i`` has the seed ``SeedSequence(seed, spawn_key=(i, 0))`` (63 bits) that the run function
gets, and its dimensions are drawn from an independent stream ``SeedSequence(seed, spawn_key=(i,
1))``, in the table's order. Both depend only on the base seed and the sample index, so any subset
of runs, in any order, on any number of workers gives the same values.

Results
-------
``DIR/results.csv``: one row per finished run — ``run_id``, ``seed``, the campaign's dimensions,
``status`` (``ok`` / ``failed``), ``error`` (one line, for a run that raised), then the metrics the
run function returned (sorted by name; nested tables flattened to ``name.key``; a metric whose name
is taken gets the prefix ``metric_``). Metrics that measure the machine rather than the run —
``[campaign] timing_metrics``, default ``wall_time_s``, ``real_time_factor``, ``solve_time_*``,
``compile_time_s`` (compiled code built on a cache miss: it depends on the cache, not the run) —
go to ``DIR/timings.csv`` instead, so that results.csv depends only on the campaign.
After a run the whole file is rewritten, rows sorted by ``run_id``, to a temporary file and
renamed into place, so a kill at any point leaves the previous complete file; values are written
with ``repr`` and re-read as text, so a resumed campaign ends with a file identical to an
uninterrupted one. The rewrite waits until :data:`_REWRITE_FACTOR` times the last rewrite's
duration has passed since it (and is always made at the end): a few-hundred-row file is rewritten
after every run, while a 10⁵-row one (≈ 60 MB: ≈ 6 s to format and write once on this loaded 2-core
machine, ≈ 0.9 s to rewrite with the lines of the rows already written kept) is not rewritten 10⁵ times — writing stays below 1/(1 + factor) of the campaign's time, and a kill
loses at most the runs since the last rewrite, which the resumed campaign runs again.

``DIR/campaign.json`` fingerprints the campaign so that results of a different campaign, or of the
same campaign on different inputs, are never mixed in one results.csv. It holds a hash of the
settings (base seed, dimensions, ``[fixed]`` overrides, the base scenario's path) and the SHA-256 of
every file a run reads — the union of :attr:`rovctl.mission.scenario.Scenario.input_files` over the runs'
loaded scenarios: the scenario and its ``extends`` chain, the vessel file(s) and their chains, the
NMPC set-up, a seabed grid, a θ̂ file — by path relative to the campaign file's folder. A resumed
campaign whose settings differ, or any of whose recorded files is gone or has other bytes, stops
with one line naming what changed (exit code 2) before anything runs or is written: use a new
``--out``. Files that only the new runs read (a larger ``--runs``) are added to the record. With a
run function of your own (``run_fn``), which rovctl cannot look into, only the base scenario's
bytes are recorded.

``DIR/summary.json``: success rate, metric statistics, the worst runs with their seeds, overrides and
``rerun`` (a Python expression, ``rovctl.run(...)``, that flies the run again and returns its
RunResult) — like results.csv a function of the campaign and its inputs only, so the same campaign
run here or on any Dask cluster writes the same bytes; ``DIR/timings.json``: what measures the machine
and the invocation (statistics of timings.csv, runs executed, elapsed time, workers or scheduler);
``DIR/success.png``, ``DIR/metrics.png``, ``DIR/worst.png`` (user strings such as the campaign name are
drawn literally, never as mathtext).

Size
----
At most :data:`MAX_RUNS` runs per campaign. The run specifications are made one at a time from the
run id (never a list of all of them), and at most a few runs per worker are in flight on Dask at
once, so the memory before the first run does not grow with ``runs``.
"""

from __future__ import annotations

import copy
import csv
import difflib
import fnmatch
import functools
import hashlib
import io
import itertools
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from ..config import REQUIRED, Field, Schema, choice, integer, list_of, mapping, string
from ..errors import InputError
from ..io import atomic_write, check_input_file, check_output_dir, read_toml, write_json

__all__ = [
    "DIMENSIONS",
    "MAX_RUNS",
    "SCHEDULER_TIMEOUT",
    "Campaign",
    "Dimension",
    "RunSpec",
    "load_campaign",
    "parse_campaign",
    "run_spec",
    "iter_run_specs",
    "run_specs",
    "run_campaign",
    "read_results",
    "summarize",
    "rerun_expression",
    "summarize_timings",
    "plot_campaign",
]

#: campaign dimension → (override key path, value type); the bounds of a value are those the
#: scenario schema declares for that key (:func:`rovctl.mission.scenario.scenario_field`)
DIMENSIONS: dict[str, tuple[tuple[str, ...], type]] = {
    "parameter_error": (("plant", "parameter_error"), float),
    "current_speed": (("current", "speed"), float),
    "current_direction_deg": (("current", "direction_deg"), float),
    "sonar_noise_std": (("sensors", "sonar", "noise_std"), float),
    "sonar_dropout_probability": (("sensors", "sonar", "dropout_probability"), float),
    "lateral_failure": (("faults", "lateral_failure_time"), bool),
    "lateral_failure_time": (("faults", "lateral_failure_time"), float),
    "controller": (("controller", "type"), str),
    "umbilical": (("plant", "umbilical"), str),
    "tether_length": (("umbilical", "length"), float),
}
_DEFAULT_FAILURE_TIME = 300.0
#: how long to try to reach a --scheduler before giving up
SCHEDULER_TIMEOUT = "10s"
#: the most runs one campaign may have: results.csv is held in memory and rewritten after every
#: run, so a bigger study is several campaigns (different seeds or --out folders)
MAX_RUNS = 100_000
#: runs in flight per worker process or Dask worker thread (the rest are submitted as earlier ones finish)
_IN_FLIGHT_PER_THREAD = 2
#: runs whose scenarios one worker process validates per task (:func:`_validate_runs`)
_VALIDATE_CHUNK = 50
#: results.csv and timings.csv are rewritten once this many times the last rewrite's duration has
#: passed since it (≤ 5 % of the campaign's time spent writing)
_REWRITE_FACTOR = 20.0
#: version of campaign.json's layout (2: per-file hashes of every input file)
_META_FORMAT = 2
_BASE_COLUMNS = ("run_id", "seed")
_STATUS_COLUMNS = ("status", "error")
_DEFAULT_TIMING = ("wall_time_s", "real_time_factor", "solve_time_*", "compile_time_s", "loop_time_s")
_TOP_KEYS = {"campaign", "dimensions", "fixed", "summary"}


@dataclass(frozen=True)
class Dimension:
    """One sampled dimension: ``kind`` is "constant", "uniform", "choices", "probability" or "each"."""

    name: str
    kind: str
    values: tuple = ()
    low: float = 0.0
    high: float = 0.0

    def to_jsonable(self) -> dict:
        """The dimension as plain data (for campaign.json)."""
        return {"name": self.name, "kind": self.kind, "values": list(self.values), "low": self.low, "high": self.high}


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file.

    Attributes
    ----------
    name : str
    source : Path
        The campaign file.
    scenario : Path
        The base scenario, resolved against the campaign file's folder.
    runs : int
        Number of runs.
    seed : int
        Base seed.
    dimensions : tuple of Dimension
        In :data:`DIMENSIONS` order.
    fixed : dict
        Overrides merged into every run.
    criteria : dict
        metric → True/False (must equal) or {"min": a, "max": b}.
    worst_metric : str or None
    worst_is : str
        "high" (large values are worst) or "low".
    n_worst : int
    timing_metrics : tuple of str
        fnmatch patterns of metrics written to timings.csv instead of results.csv.
    """

    name: str
    source: Path
    scenario: Path
    runs: int
    seed: int
    dimensions: tuple
    fixed: Mapping[str, Any] = field(default_factory=dict)
    criteria: Mapping[str, Any] = field(default_factory=dict)
    worst_metric: str | None = None
    worst_is: str = "high"
    n_worst: int = 10
    timing_metrics: tuple = _DEFAULT_TIMING

    @property
    def dimension_names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dimensions)

    @property
    def group_size(self) -> int:
        """Runs per random sample (product of the ``each`` value counts)."""
        k = 1
        for d in self.dimensions:
            if d.kind == "each":
                k *= len(d.values)
        return k

    def fingerprint(self) -> str:
        """Hash of the settings that decide a run's inputs: base seed, dimensions, ``[fixed]`` and
        which base scenario (its path relative to the campaign file), not ``runs`` nor the summary
        settings. The bytes of the files the runs read are recorded file by file beside it
        (campaign.json ``input_files``, see :func:`run_campaign`)."""
        blob = json.dumps(
            {
                "format": _META_FORMAT,
                "seed": self.seed,
                "dimensions": [d.to_jsonable() for d in self.dimensions],
                "fixed": self.fixed,
                "scenario": self.relative(self.scenario),
            },
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(blob.encode()).hexdigest()

    def relative(self, path) -> str:
        """``path`` relative to the campaign file's folder (how campaign.json names input files, so
        that a project moved as a whole keeps its record)."""
        return Path(os.path.relpath(Path(path).resolve(), self.source.resolve().parent)).as_posix()


@dataclass(frozen=True)
class RunSpec:
    """One run: its id, seed, sampled dimension values and the overrides they make."""

    run_id: int
    seed: int
    values: Mapping[str, Any]
    overrides: Mapping[str, Any]


# --------------------------------------------------------------------------------------------
# parsing


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_value(name: str, v, src, key: str):
    """Type and range check of one value of dimension ``name``: the scenario's own declaration of
    the key the dimension sets (:func:`rovctl.mission.scenario.scenario_field`), one schema for both."""
    from ..config import Field
    from ..mission.scenario import scenario_field  # noqa: PLC0415 - the scenario schema, imported where used

    path, typ = DIMENSIONS[name][:2]
    f = Field("boolean") if typ is bool else scenario_field(path)
    if f.kind != "number":
        return f.check(v, src, key)
    if not _is_number(v):
        raise InputError(f"must be a finite number, got {v!r}", src, key)
    v = float(v)
    lo = -math.inf if f.min is None else f.min
    hi = math.inf if f.max is None else f.max
    if v < lo or v > hi or (f.min_open and v == lo) or (f.max_open and v == hi):
        rng = (f"[{lo:g}, {hi:g}]" if math.isfinite(hi) and math.isfinite(lo) else
               f"≥ {lo:g}" if math.isfinite(lo) else f"≤ {hi:g}")
        raise InputError(f"must be in {rng}, got {v:g}", src, key)
    return v


def _parse_dimension(name: str, spec, src) -> Dimension:
    key = f"dimensions.{name}"
    typ = DIMENSIONS[name][1]
    if not isinstance(spec, Mapping):
        return Dimension(name, "constant", (_check_value(name, spec, src, key),))
    kinds = [k for k in ("min", "max", "choices", "probability", "each") if k in spec]
    for k in spec:
        if k not in ("min", "max", "choices", "probability", "each"):
            raise InputError("unknown key (allowed: min, max, choices, probability, each)", src, f"{key}.{k}")
    if set(kinds) == {"min", "max"}:
        if typ is not float:
            raise InputError("a {min, max} range needs a numeric dimension", src, key)
        lo = _check_value(name, spec["min"], src, f"{key}.min")
        hi = _check_value(name, spec["max"], src, f"{key}.max")
        if lo > hi:
            raise InputError(f"impossible range: min {lo:g} > max {hi:g}", src, key)
        return Dimension(name, "uniform", low=lo, high=hi)
    if kinds in (["choices"], ["each"]):
        vals = spec[kinds[0]]
        if not isinstance(vals, list) or not vals:
            raise InputError("must be a non-empty list", src, f"{key}.{kinds[0]}")
        vals = tuple(_check_value(name, v, src, f"{key}.{kinds[0]}") for v in vals)
        if len(set(vals)) != len(vals):
            raise InputError("values must be distinct", src, f"{key}.{kinds[0]}")
        return Dimension(name, kinds[0], vals)
    if kinds == ["probability"]:
        if typ is not bool:
            raise InputError("{probability = p} needs a true/false dimension", src, key)
        p = spec["probability"]
        if not _is_number(p) or not 0.0 <= p <= 1.0:
            raise InputError(f"must be a probability in [0, 1], got {p!r}", src, f"{key}.probability")
        return Dimension(name, "probability", low=float(p))
    raise InputError("give a value, {min, max}, {choices}, {probability} or {each}", src, key)


def _check_table(d, src, where: str, allowed) -> None:
    if not isinstance(d, Mapping):
        raise InputError("must be a table", src, where)
    for k in d:
        if k not in allowed:
            raise InputError(f"unknown key (allowed: {', '.join(sorted(allowed))})", src, f"{where}.{k}" if where else k)


def _check_no_nan(value, src, key: str) -> None:
    """No scenario key takes NaN: refuse it here, naming the campaign's key (±inf is left to the
    scenario's own checks, where e.g. ``plant.tau_max`` may be inf)."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_no_nan(v, src, f"{key}.{k}")
    elif isinstance(value, list):
        for v in value:
            _check_no_nan(v, src, key)
    elif isinstance(value, float) and math.isnan(value):
        raise InputError("must be a number, got nan", src, key)


def _criterion(c, src, key):
    """One success criterion: a boolean, or a table with ``min`` and/or ``max`` (finite numbers)."""
    if isinstance(c, bool):
        return c
    if not isinstance(c, Mapping) or not c or any(k not in ("min", "max") for k in c):
        raise InputError("must be true/false or a table with min and/or max", src, key)
    for k, v in c.items():
        if not _is_number(v):
            raise InputError(f"must be a finite number, got {v!r}", src, f"{key}.{k}")
    if "min" in c and "max" in c and c["min"] > c["max"]:
        raise InputError(f"impossible range: min {c['min']} > max {c['max']}", src, key)
    return dict(c)


def _scenario_ref(v, src, key):
    if not isinstance(v, str) or not v.strip() or "\x00" in v:
        raise InputError("must be a path (relative to the campaign file)", src, key)
    return v


def _metric_name(v, src, key):
    if not isinstance(v, str) or not v:
        raise InputError("must be a metric name", src, key)
    return v


def _check_metric_names(criteria: Mapping, worst_metric, timing, dim_names, src) -> None:
    """Every name the summary judges or ranks rovctl's runs by is a column results.csv will have, and every
    timing pattern matches a metric (:data:`rovctl.mission.metrics.METRICS`; ``T.member`` for a table T of
    :data:`~rovctl.mission.metrics.METRIC_TABLES`): a misspelt name would otherwise find no value and fail every
    run, or rank none, after the whole campaign was flown. Checked by :func:`run_campaign` before any run."""
    from ..mission.metrics import METRIC_TABLES, METRICS, metric_columns

    def is_metric(pattern: str) -> bool:  # a pattern of timing_metrics: some metric's flattened name matches it
        head = pattern.split(".", 1)[0]
        return any(fnmatch.fnmatchcase(m, pattern) for m in METRICS) or (
            "." in pattern and any(fnmatch.fnmatchcase(t, head) for t in METRIC_TABLES))

    for i, pat in enumerate(timing):
        if not is_metric(pat):
            raise InputError(f"{pat!r} matches no metric{_did_you_mean(pat, metric_columns())}", src,
                             f"campaign.timing_metrics[{i}]")
    columns = metric_columns()
    own = ["run_id", "seed", *dim_names, "status", "error"]
    named = [(f"summary.criteria.{m}", m) for m in criteria]
    if worst_metric is not None:
        named.append(("summary.worst_metric", worst_metric))
    for key, name in named:
        if any(c in name for c in "*?[") or not (name in own or any(fnmatch.fnmatchcase(name, c) for c in columns)):
            raise InputError(f"unknown metric {name!r}{_did_you_mean(name, own + columns)} (the metrics: "
                             "rovctl.mission.metrics.METRICS; results.csv's other columns: run_id, seed, the "
                             "dimensions, status, error)", src, key)
        if name not in own and any(fnmatch.fnmatchcase(name, pat) for pat in timing):
            raise InputError(f"{name!r} measures the machine: it goes to timings.csv (campaign.timing_metrics), "
                             "not to results.csv, so no run could be judged or ranked by it", src, key)


def _did_you_mean(name: str, candidates) -> str:
    close = difflib.get_close_matches(name, [c for c in candidates if not c.endswith(".*")], n=1, cutoff=0.75)
    return f" (did you mean {close[0]!r}?)" if close else ""


#: the ``[campaign]`` table
CAMPAIGN_TABLE = Schema("campaign", {
    "name": string(None, "shown in the plots and summary.json (default: the file's stem)"),
    "description": string("", "one line about the study"),
    "scenario": Field("any", REQUIRED, "the base scenario, relative to the campaign file", parser=_scenario_ref,
                      text="path"),
    "runs": integer(REQUIRED, "number of runs", ge=1, le=MAX_RUNS),
    "seed": integer(REQUIRED, "base seed of every run's seed and sampled values", ge=0),
    "timing_metrics": list_of(Field("any", REQUIRED, "", parser=_metric_name, text="string"), list(_DEFAULT_TIMING),
                              "metrics that measure the machine, written to timings.csv (fnmatch patterns)"),
}, doc="the campaign")

#: the ``[summary]`` table
SUMMARY_TABLE = Schema("summary", {
    "criteria": mapping(Field("any", REQUIRED, "", parser=_criterion, text="true/false or {min, max}"), {},
                        "success criteria: metric = true/false or {min = …, max = …}"),
    "worst_metric": Field("any", None, "the metric the worst runs are ranked by", parser=_metric_name,
                          text="string"),
    "worst_is": choice(("high", "low"), "high", "which end of worst_metric is worst"),
    "n_worst": integer(10, "how many worst runs summary.json lists", ge=1),
}, doc="success criteria and the worst-run ranking")


def parse_campaign(data: Mapping, source) -> Campaign:
    """Validate a parsed campaign file (tables :data:`CAMPAIGN_TABLE`, ``[dimensions]``, ``[fixed]``,
    :data:`SUMMARY_TABLE`).

    Raises
    ------
    InputError
        One line naming the file and key: unknown sections or keys, a missing key, a non-positive
        number of runs, a negative or non-integer seed, an impossible range (min > max, a negative
        speed, a probability outside [0, 1]), a malformed criterion.
    """
    src = Path(source)
    _check_table(data, src, "", _TOP_KEYS)
    if "campaign" not in data:
        raise InputError("missing section", src, "[campaign]")
    camp = CAMPAIGN_TABLE.parse(data["campaign"], src)
    runs, seed = camp["runs"], camp["seed"]
    scenario = (src.parent / camp["scenario"]).resolve()
    name = camp["name"] if camp["name"] is not None else src.stem
    timing = camp["timing_metrics"]

    dims_raw = data.get("dimensions", {})
    _check_table(dims_raw, src, "dimensions", DIMENSIONS)
    dims = tuple(_parse_dimension(n, dims_raw[n], src) for n in DIMENSIONS if n in dims_raw)
    if "lateral_failure_time" in dims_raw and "lateral_failure" not in dims_raw:
        raise InputError("lateral_failure_time needs lateral_failure", src, "dimensions.lateral_failure_time")

    fixed = data.get("fixed", {})
    if not isinstance(fixed, Mapping):
        raise InputError("must be a table of overrides", src, "fixed")
    _check_no_nan(fixed, src, "fixed")

    summ = SUMMARY_TABLE.parse(data.get("summary", {}), src)
    criteria, worst_metric = summ["criteria"], summ["worst_metric"]
    worst_is, n_worst = summ["worst_is"], summ["n_worst"]
    return Campaign(
        name=name,
        source=src,
        scenario=scenario,
        runs=runs,
        seed=seed,
        dimensions=dims,
        fixed=dict(fixed),
        criteria=dict(criteria),
        worst_metric=worst_metric,
        worst_is=worst_is,
        n_worst=n_worst,
        timing_metrics=tuple(timing),
    )


def load_campaign(path) -> Campaign:
    """Read and validate a campaign file (see :func:`parse_campaign`)."""
    path = Path(path)
    campaign = parse_campaign(read_toml(path), path)
    try:  # the overrides of a run: a [fixed] value that a dimension would descend into
        run_spec(campaign, 0)
    except InputError as exc:
        raise InputError(exc.reason, path, exc.key) from None
    return campaign


# --------------------------------------------------------------------------------------------
# sampling


def _set_path(d: dict, path, value) -> None:
    for i, k in enumerate(path[:-1]):
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            raise InputError(f"is a value, but the dimension sets {'.'.join(path)} inside it", None,
                             "fixed." + ".".join(path[:i + 1]))
    d[path[-1]] = value


def _seeds(base_seed: int, sample_id: int) -> tuple[int, np.random.Generator]:
    run_seed = int(np.random.SeedSequence(base_seed, spawn_key=(sample_id, 0)).generate_state(1, np.uint64)[0] >> 1)
    rng = np.random.default_rng(np.random.SeedSequence(base_seed, spawn_key=(sample_id, 1)))
    return run_seed, rng


def _planned(campaign: Campaign, max_runs: int | None = None) -> int:
    """How many runs an invocation covers: the campaign's, or its first ``max_runs``."""
    return campaign.runs if max_runs is None else min(campaign.runs, max_runs)


def run_spec(campaign: Campaign, run_id: int) -> RunSpec:
    """Run ``run_id`` of the campaign: its seed, sampled values and overrides.

    It depends only on the campaign and ``run_id`` (see *Seeds* in the module docstring), so specs
    are made one at a time, when needed, never as a list of every run.
    """
    if not 0 <= run_id < campaign.runs:
        raise ValueError(f"run_id {run_id} outside the campaign's {campaign.runs} runs")
    k = campaign.group_size
    each = [d for d in campaign.dimensions if d.kind == "each"]
    sample_id, combo = divmod(run_id, k)
    seed, rng = _seeds(campaign.seed, sample_id)
    # the combination index in mixed radix over the `each` dimensions, first dimension slowest
    picks = {}
    rem = combo
    for d in reversed(each):
        rem, j = divmod(rem, len(d.values))
        picks[d.name] = d.values[j]
    values = {}
    for d in campaign.dimensions:
        if d.kind == "constant":
            v = d.values[0]
        elif d.kind == "uniform":
            v = float(rng.uniform(d.low, d.high))
        elif d.kind == "choices":
            v = d.values[int(rng.integers(len(d.values)))]
        elif d.kind == "probability":
            v = bool(rng.random() < d.low)
        else:
            v = picks[d.name]
        values[d.name] = v
    overrides = copy.deepcopy(dict(campaign.fixed))
    for name, v in values.items():
        if name == "lateral_failure_time":
            continue
        if name == "lateral_failure":
            if not v:
                continue  # no failure injected: the scenario's own [faults] stay as they are
            v = values.get("lateral_failure_time", _DEFAULT_FAILURE_TIME)
        _set_path(overrides, DIMENSIONS[name][0], v)
    return RunSpec(run_id, seed, values, overrides)


def iter_run_specs(campaign: Campaign, max_runs: int | None = None) -> Iterator[RunSpec]:
    """The campaign's runs (the first ``max_runs`` of them), one at a time."""
    return (run_spec(campaign, run_id) for run_id in range(_planned(campaign, max_runs)))


def run_specs(campaign: Campaign, max_runs: int | None = None) -> list[RunSpec]:
    """The campaign's runs (the first ``max_runs`` of them) as a list (at most :data:`MAX_RUNS`)."""
    return list(iter_run_specs(campaign, max_runs))


# --------------------------------------------------------------------------------------------
# running


def _default_run_fn(scenario_path: str, overrides: dict, seed: int) -> dict:
    from ..mission.simulate import run_sampled  # noqa: PLC0415 - the closed loop, imported where used

    return run_sampled(scenario_path, overrides, seed)


def _validate_default(scenario_path, overrides: dict):
    """Load (not run) the scenario a default run would fly: InputError if any key is bad.

    Returns the loaded :class:`~rovctl.mission.scenario.Scenario` (its ``input_files`` are the files the
    run will read).
    """
    from ..mission.scenario import load_scenario  # noqa: PLC0415

    return load_scenario(scenario_path, overrides=overrides)


_DEFAULT_RUN_FN = _default_run_fn  # the simulation itself (tests may stand in another)


def _one_line(exc: BaseException) -> str:
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= 500 else text[:497] + "..."


def _execute(run_fn, scenario: str, spec: RunSpec) -> dict:
    """Run one spec; an exception becomes a failed record, not a lost run."""
    fn = _default_run_fn if run_fn is None else run_fn
    try:
        metrics = fn(scenario, copy.deepcopy(dict(spec.overrides)), spec.seed)  # a copy: fn may modify it
        if not isinstance(metrics, Mapping):
            raise TypeError(f"the run function returned {type(metrics).__name__}, not a dict of metrics")
        return {"run_id": spec.run_id, "status": "ok", "error": "", "metrics": dict(metrics)}
    except Exception as exc:  # noqa: BLE001 - a failed run is a result
        return {"run_id": spec.run_id, "status": "failed", "error": _one_line(exc), "metrics": {}}


def _format(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return " ".join(v.split())
    return json.dumps(v, default=str, sort_keys=True)


def _flatten(d: Mapping, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{name}."))
        else:
            out[name] = v
    return out


def _rows(spec: RunSpec, record: Mapping, dim_names, timing_patterns) -> tuple[dict[str, str], dict[str, str]]:
    """The results.csv row and the timings.csv row of one finished run (all values as text)."""
    row = {"run_id": str(spec.run_id), "seed": str(spec.seed)}
    timing = dict(row)
    for n in dim_names:
        row[n] = _format(spec.values[n])
    row["status"] = record["status"]
    row["error"] = record["error"]
    for k, v in _flatten(record["metrics"]).items():
        if any(fnmatch.fnmatchcase(k, pat) for pat in timing_patterns):
            timing[k] = _format(v)
            continue
        col = k if k not in row else f"metric_{k}"
        row[col] = _format(v)
    return row, timing


def read_results(path) -> tuple[list[str], dict[int, dict[str, str]]]:
    """Read ``results.csv`` as text: (columns, rows by run_id). Missing file: no rows."""
    path = Path(path)
    if not path.is_file():
        return [], {}
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            cols = list(reader.fieldnames or [])
            if cols[: len(_BASE_COLUMNS)] != list(_BASE_COLUMNS):
                raise InputError("not a campaign results file (no run_id, seed columns)", path)
            rows = {}
            for i, r in enumerate(reader, start=2):
                try:
                    rows[int(r["run_id"])] = {k: (v if v is not None else "") for k, v in r.items()}
                except (TypeError, ValueError):
                    raise InputError(f"bad run_id {r.get('run_id')!r}", path, f"row {i}") from None
    except UnicodeDecodeError:
        raise InputError("not a text file (not a campaign results file)", path) from None
    except csv.Error as exc:
        raise InputError(f"not a campaign results file ({exc})", path) from None
    return cols, rows


class _RowLines:
    """Each row's CSV line with the columns it was written under, and every column seen: what
    :func:`_write_results` keeps between rewrites of one file."""

    def __init__(self):
        self.lines: dict = {}  # run id -> (row, columns, line)
        self.keys: set = set()


def _write_results(path: Path, rows: Mapping[int, Mapping[str, str]], dim_names=(), status: bool = True,
                   lines: _RowLines | None = None) -> None:
    """Rewrite ``path`` (atomically) with ``rows``, sorted by run id, under the columns they have.

    ``lines`` (a :class:`_RowLines` kept by the caller between rewrites) holds each row's CSV line with the columns it
    was written under: a rewrite formats only the rows added since (or every row when a new metric
    adds a column), so rewriting a 1 000-row results.csv after each run costs a join, not 1 000 rows
    through ``csv`` (62 ms of CPU each time, measured under load ≈ 2.5). The bytes are the same.
    """
    fixed = list(_BASE_COLUMNS) + list(dim_names) + (list(_STATUS_COLUMNS) if status else [])
    kept = _RowLines() if lines is None else lines
    lines, keys = kept.lines, kept.keys
    for rid, row in rows.items():
        if lines.get(rid, (None,))[0] is not row:  # rows are not changed in place: a new dict is a new row
            keys.update(row)
    cols = fixed + sorted(k for k in keys if k not in fixed)
    key = tuple(cols)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    out = [buf.getvalue()]
    for rid in sorted(k for k in rows):
        row = rows[rid]
        got = lines.get(rid)
        if got is None or got[0] is not row or got[1] != key:
            buf.seek(0)
            buf.truncate()
            w.writerow([row.get(c, "") for c in cols])
            got = lines[rid] = (row, key, buf.getvalue())
        out.append(got[2])
    with atomic_write(path, newline="") as fh:
        fh.write("".join(out))


def _what_changed(old: Mapping, new: Mapping) -> str:
    """Which of the fingerprint's settings differ between campaign.json's record ``old`` and ``new``, in words."""
    def same(key: str) -> bool:  # compared as campaign.json holds them (lists, not tuples)
        return json.dumps(old.get(key), sort_keys=True, default=str) == json.dumps(new.get(key), sort_keys=True,
                                                                                   default=str)

    changed = [what for key, what in (("seed", "the seed"), ("dimensions", "the dimensions"),
                                       ("fixed", "the [fixed] overrides")) if not same(key)]
    if "scenario_from_campaign" in old and not same("scenario_from_campaign"):
        changed.append(f"the base scenario as named from the campaign file's folder: "
                       f"{old['scenario_from_campaign']!r}, now {new['scenario_from_campaign']!r}")
    return ", ".join(changed) or "seed, dimensions, fixed overrides or base scenario"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _input_hashes(campaign: Campaign, files) -> dict[str, str]:
    """{path relative to the campaign file's folder: SHA-256 of the file's bytes}, sorted by name."""
    return dict(sorted((campaign.relative(f), _sha256(Path(f))) for f in {Path(f).resolve() for f in files}))


def _check_fingerprint(campaign: Campaign, out_dir: Path, input_hashes: Mapping[str, str]) -> dict | None:
    """Compare ``out_dir/campaign.json`` with this campaign and its input files; write nothing.

    Returns the campaign.json to write (a new folder, or files only the new runs read), or None when
    the record is complete. Raises :class:`InputError` naming what changed.
    """
    meta = out_dir / "campaign.json"
    fp = campaign.fingerprint()
    record = {
        "format": _META_FORMAT,
        "fingerprint": fp,
        "campaign": str(campaign.source),
        "scenario": str(campaign.scenario),
        "scenario_from_campaign": campaign.relative(campaign.scenario),  # what the fingerprint holds
        "seed": campaign.seed,
        "dimensions": [d.to_jsonable() for d in campaign.dimensions],
        "fixed": campaign.fixed,
        "input_files": dict(input_hashes),
    }
    if not meta.is_file():
        if (out_dir / "results.csv").is_file():
            raise InputError("results.csv without campaign.json; cannot tell which campaign it belongs to", out_dir)
        return record
    try:
        old = json.loads(meta.read_text(encoding="utf-8"))
        old_fp, old_files = old.get("fingerprint"), old.get("input_files")
    except (ValueError, UnicodeDecodeError, AttributeError):  # JSONDecodeError is a ValueError
        raise InputError("corrupt campaign.json; remove it or use another --out", meta) from None
    if not isinstance(old_files, Mapping) or old.get("format") != _META_FORMAT:
        raise InputError("written by an older rovctl, which did not record the input files' bytes; use another --out",
                         meta)
    if old_fp != fp:
        raise InputError(f"this folder holds results of a different campaign ({_what_changed(old, record)}); "
                         "use another --out", out_dir)
    base = campaign.source.resolve().parent
    for name, digest in old_files.items():
        path = Path(os.path.normpath(base / name))
        if name in input_hashes:
            now = input_hashes[name]
        elif path.is_file():  # read by earlier runs only (e.g. another controller): still theirs
            now = _sha256(path)
        else:
            raise InputError(f"is gone, but the runs in {out_dir} read it (see campaign.json); use a new --out",
                             path)
        if now != digest:
            raise InputError(f"changed since the runs in {out_dir} were made (its SHA-256 differs from "
                             "campaign.json's); resuming would mix results of two set-ups: use a new --out", path)
    if set(input_hashes) <= set(old_files):
        return None
    record["input_files"] = dict(sorted({**old_files, **input_hashes}.items()))
    return record


def _connect(scheduler: str):
    """A client of the Dask scheduler at ``scheduler``, or InputError (before anything is written)."""
    try:
        from distributed import Client  # noqa: PLC0415
    except ModuleNotFoundError:  # pragma: no cover - depends on the install
        raise InputError("campaigns need dask distributed (pip install 'rovctl[campaign]'), or --workers 0") from None
    try:
        return Client(scheduler, timeout=SCHEDULER_TIMEOUT)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise InputError(f"cannot connect to the Dask scheduler ({_one_line(exc)})", scheduler, "--scheduler") from None


def run_campaign(
    campaign,
    out_dir,
    run_fn: Callable[[str, dict, int], Mapping] | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    max_runs: int | None = None,
    progress: bool = True,
    plots: bool = True,
) -> dict:
    """Run (or resume) a campaign and write results.csv, summary.json, timings.json and the plots.

    Parameters
    ----------
    campaign : Campaign or path-like
        A parsed campaign or its file.
    out_dir : path-like
        Output folder; runs already in ``out_dir/results.csv`` are not run again.
    run_fn : callable, optional
        ``run_fn(scenario_path: str, overrides: dict, seed: int) -> dict`` of metrics (scalars).
        Default :func:`rovctl.mission.simulate.run_sampled`. On Dask it must be importable (or
        cloudpickle-able) on the workers.
    workers : int
        Worker processes on this machine (:class:`_LocalPool`: forked from this one where the platform
        can). 0 runs in this process (debugging, tests).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); then ``workers`` is ignored.
        Its workers must see the scenario files at the same paths.
    max_runs : int, optional
        Only the first ``max_runs`` runs.
    progress : bool
        Show a tqdm progress bar (stderr).
    plots : bool
        Draw success.png, metrics.png and worst.png (from the files written before them).

    Returns
    -------
    dict
        The summary (as written to summary.json) with the keys of timings.json: ``timing``
        (statistics of timings.csv) and ``this_invocation``.

    Raises
    ------
    InputError
        Before anything is written or run: ``out_dir`` is a file, below a file or not writable; a
        bad ``max_runs`` or ``workers``; the base scenario is missing; a run's scenario does not
        load with its overrides; ``out_dir`` holds another campaign's results, or results made from
        input files that have changed since (named); a corrupt campaign.json, results.csv or
        timings.csv; ``scheduler`` cannot be reached.
    """
    # every check comes before anything is written: the output folder, the arguments, every run's
    # scenario, the record of an earlier invocation, the scheduler
    out_dir = check_output_dir(out_dir, key="--out")
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1):
        raise InputError(f"must be a positive integer, got {max_runs!r}", None, "--runs")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise InputError(f"must be a non-negative integer, got {workers!r}", None, "--workers")
    if run_fn is None:  # rovctl's runs: their metrics are metrics.json's (a run_fn of the caller's has its own)
        _check_metric_names(campaign.criteria, campaign.worst_metric, campaign.timing_metrics,
                            list(campaign.dimension_names), campaign.source)
        try:
            check_input_file(campaign.scenario)
        except InputError as exc:
            raise InputError(f"{exc.reason}: {campaign.scenario}", campaign.source, "campaign.scenario") from None
    n_runs = _planned(campaign, max_runs)
    # this machine's worker processes start first, forked before this process starts any thread of its own
    # (the progress bar's, the pool's); they also validate the runs' scenarios
    pool = _LocalPool(workers, preload=run_fn is None) if scheduler is None and workers > 0 else None
    client = None
    try:
        if run_fn is None and _default_run_fn is _DEFAULT_RUN_FN:
            # every run's scenario is validated before anything starts: a bad [fixed] key or a sampled
            # value the scenario rejects is one line and exit 2 now, not 200 failed runs later; the
            # loaded scenarios name every file the runs will read
            input_files = _validate_runs(campaign, max_runs, pool)
        else:
            # a run function of our own cannot be looked into: the base scenario's bytes at least
            input_files = {campaign.scenario} if campaign.scenario.is_file() else set()
        meta = _check_fingerprint(campaign, out_dir, _input_hashes(campaign, input_files))
        results_path = out_dir / "results.csv"
        timings_path = out_dir / "timings.csv"
        _, rows = read_results(results_path)
        _, timings = read_results(timings_path)
        pending = [run_id for run_id in range(n_runs) if run_id not in rows]
        client = _connect(scheduler) if scheduler is not None and pending else None
        out_dir.mkdir(parents=True, exist_ok=True)
        if meta is not None:
            write_json(out_dir / "campaign.json", meta)
        n_new, elapsed = _run_pending(campaign, out_dir, n_runs, pending, rows, timings, run_fn, pool, client,
                                      progress)
    finally:
        if client is not None:
            client.close()
        if pool is not None:
            pool.close()
    summary = summarize(campaign, out_dir, max_runs=max_runs)
    write_json(out_dir / "summary.json", summary)
    timing = {
        "timing": summarize_timings(campaign, out_dir, max_runs=max_runs),
        "this_invocation": {
            "runs_executed": n_new,
            "elapsed_s": elapsed,
            "runs_per_minute": (60.0 * n_new / elapsed) if n_new and elapsed > 0 else None,
            "workers": None if scheduler else workers,
            "scheduler": scheduler,
        },
    }
    write_json(out_dir / "timings.json", timing)
    if plots:
        plot_campaign(out_dir)
    return {**summary, **timing}


def _run_pending(campaign, out_dir, n_runs, pending, rows, timings, run_fn, pool, client, progress) -> tuple[int, float]:
    """Run the ``pending`` run ids (of the first ``n_runs``) on the Dask ``client``, the :class:`_LocalPool`
    ``pool`` or (neither) in this process, rewriting results.csv and timings.csv after each; returns (runs
    executed, elapsed s)."""
    results_path = out_dir / "results.csv"
    timings_path = out_dir / "timings.csv"
    dim_names = campaign.dimension_names
    scenario = str(campaign.scenario)
    t0 = time.perf_counter()
    n_new = 0

    from tqdm import tqdm  # noqa: PLC0415

    bar = tqdm(total=n_runs, initial=n_runs - len(pending), desc=campaign.name, unit="run", disable=not progress,
               file=sys.stderr)

    written = {"at": -math.inf, "cost": 0.0, "unwritten": 0}
    result_lines, timing_lines = _RowLines(), _RowLines()  # each row's formatted line, kept between rewrites

    def write() -> None:
        t = time.perf_counter()
        # timings first: a kill between the two writes leaves a timing row without a result row,
        # which the resumed run simply overwrites
        _write_results(timings_path, timings, status=False, lines=timing_lines)
        _write_results(results_path, rows, dim_names, lines=result_lines)
        now = time.perf_counter()
        written.update(at=now, cost=now - t, unwritten=0)

    def record(rec: Mapping) -> None:
        nonlocal n_new
        row, timing = _rows(run_spec(campaign, rec["run_id"]), rec, dim_names, campaign.timing_metrics)
        rows[rec["run_id"]] = row
        timings[rec["run_id"]] = timing
        written["unwritten"] += 1
        if time.perf_counter() - written["at"] >= _REWRITE_FACTOR * written["cost"]:
            write()
        n_new += 1
        bar.update(1)

    specs = (run_spec(campaign, run_id) for run_id in pending)
    try:
        if pending and client is not None:
            _run_dask(specs, run_fn, scenario, campaign.fingerprint()[:12], client, record)
        elif pending and pool is not None:
            pool.run(specs, run_fn, scenario, record)
        else:
            for spec in specs:
                record(_execute(run_fn, scenario, spec))
    finally:
        # also when the campaign ends by an exception (KeyboardInterrupt, SystemExit): the runs
        # recorded so far are kept
        if written["unwritten"]:
            write()
        bar.close()
    return n_new, time.perf_counter() - t0


def _run_dask(specs, run_fn, scenario, tag, client, record) -> None:
    """Run ``specs`` on the Dask ``client``'s cluster, a few per worker thread in flight at a time, so that
    memory does not grow with the number of runs."""
    from distributed import as_completed  # noqa: PLC0415 - installed: the client exists

    threads = max(1, sum(client.nthreads().values()))

    def submit(spec):
        return client.submit(_execute, run_fn, scenario, spec, key=f"rovctl-{tag}-run-{spec.run_id}", pure=False)

    done = as_completed([submit(spec) for spec in itertools.islice(specs, _IN_FLIGHT_PER_THREAD * threads)])
    for fut in done:
        record(fut.result())
        nxt = next(specs, None)
        if nxt is not None:
            done.add(submit(nxt))


def _ignore_interrupt() -> None:
    """A worker process's start: Ctrl-C is the campaign's to handle (it keeps the runs done and stops the
    workers), not a traceback from every worker; SIGTERM (the pool's terminate) ends it at once, whatever
    handler the command set (rovctl.cli)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class _LocalPool:
    """``workers`` processes of this machine that fly the runs, a few in flight each.

    They are forked from this process where the platform has ``fork`` — they start with its imports (the
    closed loop's modules with ``preload``) and caches, no interpreter start-up — and spawned elsewhere.
    The command starts them before any thread of its own; a program that calls :func:`run_campaign` from
    several threads of its own (a Jupyter kernel has some) forks a threaded process — multiprocessing's
    usual "fork" caveat, which Python 3.12+ warns about: ``workers=0`` or a ``--scheduler`` cluster avoid it.
    A run that kills its process (a crash in compiled code, the out-of-memory killer) breaks the pool:
    the runs then in flight are flown again one at a time in a new pool, and the one that kills its
    process alone is recorded as failed; the others' results are kept.

    Why not Dask's LocalCluster, which ``--workers`` started before: its scheduler, nannies, event loops
    and workers' start cost as much as the runs do on this 2-core machine. Measured with 40 robustness MRAC
    runs (campaigns/robustness.toml's dimensions, ``controller = "mrac"``), each beside the same two other
    jobs: a LocalCluster of 2 workers 46.9 s wall and 43.6 s of CPU, this pool of 2 processes 22.4 s and
    29.8 s, the runs one after the other in one process 29.7 s and 29.3 s (``/usr/bin/time rovctl campaign
    … --workers 2`` and ``--workers 0``). A cluster of machines is what Dask is for: ``--scheduler``.
    """

    def __init__(self, workers: int, preload: bool = False):
        import multiprocessing  # noqa: PLC0415

        if preload:  # the closed loop's modules, imported once here instead of once per process
            from ..mission import simulate  # noqa: F401, PLC0415
        self.workers = int(workers)
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        self._context = multiprocessing.get_context(method)
        self._executor = None
        self._start()

    def _start(self) -> None:
        from concurrent.futures import ProcessPoolExecutor  # noqa: PLC0415

        self._executor = ProcessPoolExecutor(self.workers, mp_context=self._context, initializer=_ignore_interrupt)
        self._executor.submit(int).result()  # with fork, every process starts now, before the pool's own thread

    def close(self, terminate: bool = False) -> None:
        """Stop the processes: after their runs, or at once (``terminate``: an interrupt or an error)."""
        if self._executor is None:
            return
        if terminate:
            for p in list(getattr(self._executor, "_processes", {}).values()):
                p.terminate()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self._executor = None

    def map(self, fn, items) -> Iterator:
        """``fn(item)`` for every item, in the items' order, a few in flight per process."""
        pending: list = []
        items = iter(items)
        for item in itertools.islice(items, _IN_FLIGHT_PER_THREAD * self.workers):
            pending.append(self._executor.submit(fn, item))
        while pending:
            fut = pending.pop(0)
            out = fut.result()
            nxt = next(items, None)
            if nxt is not None:
                pending.append(self._executor.submit(fn, nxt))
            yield out

    def run(self, specs, run_fn, scenario: str, record) -> None:
        """:func:`_execute` every spec, ``record`` (in this process) each result as it comes."""
        from concurrent.futures import FIRST_COMPLETED, wait  # noqa: PLC0415
        from concurrent.futures.process import BrokenProcessPool  # noqa: PLC0415

        in_flight: dict = {}

        def submit(spec) -> None:
            in_flight[self._executor.submit(_execute, run_fn, scenario, spec)] = spec

        try:
            for spec in itertools.islice(specs, _IN_FLIGHT_PER_THREAD * self.workers):
                submit(spec)
            while in_flight:
                done, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
                for fut in done:
                    if fut not in in_flight:
                        continue
                    try:
                        result = fut.result()
                    except BrokenProcessPool:  # a process died: which of the runs in flight killed it?
                        suspects = sorted(in_flight.values(), key=lambda sp: sp.run_id)
                        in_flight.clear()
                        for sp in suspects:
                            record(self._alone(_execute, run_fn, scenario, sp))
                        break
                    del in_flight[fut]
                    record(result)
                while len(in_flight) < _IN_FLIGHT_PER_THREAD * self.workers:
                    nxt = next(specs, None)
                    if nxt is None:
                        break
                    submit(nxt)
        except BaseException:
            self.close(terminate=True)  # an interrupt: the runs recorded so far are written by the caller
            raise

    def _alone(self, fn, run_fn, scenario: str, spec) -> dict:
        """One run in a new pool, alone: its record, or a failed one if its process dies."""
        from concurrent.futures.process import BrokenProcessPool  # noqa: PLC0415

        self.close(terminate=True)
        self._start()
        try:
            return self._executor.submit(fn, run_fn, scenario, spec).result()
        except BrokenProcessPool:
            self.close(terminate=True)
            self._start()
            return {"run_id": spec.run_id, "status": "failed", "metrics": {},
                    "error": "its worker process died (a crash in compiled code, or killed, e.g. out of memory)"}


def _validate_range(scenario_path, campaign: Campaign, bounds) -> tuple[set, str | None]:
    """:func:`_validate_default` of runs ``bounds[0] … bounds[1] − 1``: the files they read, or the first
    bad run's one-line error."""
    files: set = set()
    for run_id in range(*bounds):
        spec = run_spec(campaign, run_id)
        try:
            files.update(_validate_default(scenario_path, spec.overrides).input_files)
        except InputError as exc:
            return files, f"run {spec.run_id}: {exc}"
    return files, None


def _validate_runs(campaign: Campaign, max_runs: int | None, pool: "_LocalPool | None") -> set:
    """Load every run's scenario (InputError, naming the first bad run, if one does not load); the union of the
    files they read. In chunks of :data:`_VALIDATE_CHUNK` runs on the pool's processes when there are several."""
    n = _planned(campaign, max_runs)
    chunks = ((a, min(a + _VALIDATE_CHUNK, n)) for a in range(0, n, _VALIDATE_CHUNK))
    fn = functools.partial(_validate_range, campaign.scenario, campaign)
    results = pool.map(fn, chunks) if pool is not None and pool.workers > 1 and n > _VALIDATE_CHUNK else map(fn, chunks)
    files: set = set()
    for got, error in results:  # in run order: the first bad run is the one named
        if error is not None:
            raise InputError(error, campaign.source)
        files |= got
    return files


# --------------------------------------------------------------------------------------------
# summary and plots


def _as_float(s: str):
    if s in ("true", "false"):
        return 1.0 if s == "true" else 0.0
    try:
        return float(s)
    except ValueError:
        return None


def _criterion_ok(row: Mapping[str, str], metric: str, crit) -> bool:
    if metric not in row or row[metric] == "":
        return False
    if isinstance(crit, bool):
        return row[metric] == ("true" if crit else "false")
    v = _as_float(row[metric])
    if v is None or math.isnan(v):
        return False
    return ("min" not in crit or v >= crit["min"]) and ("max" not in crit or v <= crit["max"])


def _success(campaign: Campaign, row: Mapping[str, str]) -> bool:
    if row.get("status") != "ok":
        return False
    if campaign.criteria:
        return all(_criterion_ok(row, m, c) for m, c in campaign.criteria.items())
    if "success" in row:
        return row["success"] == "true"
    return True


def summarize(campaign: Campaign, out_dir, max_runs: int | None = None) -> dict:
    """Success rate, metric statistics and the worst runs, from ``out_dir/results.csv``."""
    out_dir = Path(out_dir)
    cols, rows = read_results(out_dir / "results.csv")
    n_planned = _planned(campaign, max_runs)
    sel = [rows[r] for r in sorted(rows) if 0 <= r < n_planned]
    fixed = set(_BASE_COLUMNS) | set(campaign.dimension_names) | set(_STATUS_COLUMNS)
    metric_cols = [c for c in cols if c not in fixed]
    ok = [_success(campaign, r) for r in sel]
    stats = {}
    for m in metric_cols:
        vals = np.array([v for v in (_as_float(r.get(m, "")) for r in sel) if v is not None and math.isfinite(v)])
        if vals.size == 0:
            continue
        stats[m] = {
            "count": int(vals.size),
            "mean": float(vals.mean()),
            "std": float(vals.std(ddof=1)) if vals.size > 1 else 0.0,
            "min": float(vals.min()),
            "p05": float(np.percentile(vals, 5)),
            "median": float(np.median(vals)),
            "p95": float(np.percentile(vals, 95)),
            "max": float(vals.max()),
        }
    by_choice = {}
    for d in campaign.dimensions:
        if d.kind in ("choices", "each", "probability"):
            groups: dict[str, list[bool]] = {}
            for r, s in zip(sel, ok):
                groups.setdefault(r[d.name], []).append(s)
            by_choice[d.name] = {k: {"runs": len(v), "success_rate": float(np.mean(v))} for k, v in sorted(groups.items())}

    def badness(item):
        r, s = item
        failed = r.get("status") != "ok"
        v = _as_float(r.get(campaign.worst_metric, "")) if campaign.worst_metric else None
        v = -math.inf if v is None or math.isnan(v) else (v if campaign.worst_is == "high" else -v)
        # failed runs first, then unsuccessful ones, then by the metric; run_id breaks ties
        return (not failed, s, -v, int(r["run_id"]))

    ranked = sorted(zip(sel, ok), key=badness)[: campaign.n_worst]
    worst = []
    for r, s in ranked:
        spec = run_spec(campaign, int(r["run_id"]))
        entry = {
            "run_id": spec.run_id,
            "seed": spec.seed,
            "status": r["status"],
            "success": s,
            "error": r.get("error", ""),
            "values": dict(spec.values),
            "overrides": spec.overrides,
            "rerun": rerun_expression(campaign.scenario, spec.overrides, spec.seed),
        }
        if campaign.worst_metric:
            entry[campaign.worst_metric] = _as_float(r.get(campaign.worst_metric, ""))
        worst.append(entry)
    n = len(sel)
    return {
        "campaign": campaign.name,
        "campaign_file": str(campaign.source),
        "scenario": str(campaign.scenario),
        "base_seed": campaign.seed,
        "runs_planned": n_planned,
        "runs_done": n,
        "runs_failed": sum(r.get("status") != "ok" for r in sel),
        "runs_successful": int(sum(ok)),
        "success_rate": float(np.mean(ok)) if n else None,
        "criteria": campaign.criteria,
        "success_by": by_choice,
        "metrics": stats,
        "worst_metric": campaign.worst_metric,
        "worst_runs": worst,
        "rerun": "worst_runs[i].rerun is a Python expression that flies run i again (after `import rovctl`) and "
                 "returns its RunResult: the same seed and overrides, so the same metrics as its results.csv row",
    }


def rerun_expression(scenario, overrides: Mapping, seed: int) -> str:
    """The Python expression that flies one campaign run again and returns its
    :class:`~rovctl.mission.results.RunResult`: ``rovctl.run(SCENARIO, set={dotted keys..., "scenario.seed": SEED})``.

    It flies what :func:`rovctl.mission.simulate.run_sampled` flew: the scenario, the run's overrides
    as the dotted keys of ``rovctl run --set``, and the run's seed.
    """
    keys = {k: v for k, v in _flatten(overrides).items() if k != "scenario.seed"}
    keys["scenario.seed"] = int(seed)
    return f"rovctl.run({str(scenario)!r}, set={keys!r})"


def summarize_timings(campaign: Campaign, out_dir, max_runs: int | None = None) -> dict:
    """Count, median, max and sum of every timings.csv column over the runs results.csv holds.

    Kept out of summary.json: these measure the machine (and the load on it), not the campaign.
    """
    out_dir = Path(out_dir)
    _, rows = read_results(out_dir / "results.csv")
    _, trows = read_results(out_dir / "timings.csv")
    n_planned = _planned(campaign, max_runs)
    tsel = [trows[r] for r in sorted(trows) if 0 <= r < n_planned and r in rows]
    stats = {}
    for m in sorted({k for r in tsel for k in r} - set(_BASE_COLUMNS)):
        vals = np.array([v for v in (_as_float(r.get(m, "")) for r in tsel) if v is not None and math.isfinite(v)])
        if vals.size:
            stats[m] = {"count": int(vals.size), "median": float(np.median(vals)), "max": float(vals.max()),
                        "sum": float(vals.sum())}
    return stats


def plot_campaign(out_dir) -> list[Path]:
    """success.png, metrics.png and worst.png from results.csv and summary.json (reads results only)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    from ..plotting import literal  # noqa: PLC0415 - user strings (names, metric keys) shown as typed

    out_dir = Path(out_dir)
    summary = json.loads((out_dir / "summary.json").read_text())
    cols, rows = read_results(out_dir / "results.csv")
    written = []

    def save(fig, name):
        p = out_dir / name
        with atomic_write(p, "wb") as fh:
            fig.savefig(fh, format="png", dpi=100)
        plt.close(fig)
        written.append(p)

    # success rate: overall and per choice dimension
    labels, rates, counts = ["all"], [summary["success_rate"] or 0.0], [summary["runs_done"]]
    for dim, groups in summary["success_by"].items():
        for k, g in groups.items():
            labels.append(literal(f"{dim}={k}"))
            rates.append(g["success_rate"])
            counts.append(g["runs"])
    fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(labels)), 3.5))
    bars = ax.bar(range(len(labels)), rates, color="tab:green")
    for b, c in zip(bars, counts):
        ax.text(b.get_x() + b.get_width() / 2, b.get_height(), f"n={c}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(labels)), labels, rotation=20, fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("success rate")
    ax.set_title(f"{literal(summary['campaign'])}: {summary['runs_successful']}/{summary['runs_done']} successful")
    fig.tight_layout()
    save(fig, "success.png")

    # metric distributions: a histogram per metric that varies over the runs; the ones every run has the same
    # value of (a campaign that never aborts: aborted = 0, …) listed below them instead of a panel each
    values = {m: [v for v in (_as_float(r.get(m, "")) for r in rows.values()) if v is not None and math.isfinite(v)]
              for m in summary["metrics"]}
    metrics = [m for m, v in values.items() if v and min(v) < max(v)]
    constant = [f"{m} = {v[0]:g}" for m, v in values.items() if v and min(v) == max(v)]
    n = max(1, len(metrics))
    ncol = min(3, n)
    nrow = int(math.ceil(n / ncol))
    # margins fixed in inches (the figure grows with the metrics): constrained layout measured every tick
    # label of the ≈ 36 panels and took half of this figure's time (13.3 s of 15.5 s at load ≈ 4, 6.2 s without)
    per_line = max(1, 4 * ncol // 3)
    notes = [", ".join(constant[i:i + per_line]) for i in range(0, len(constant), per_line)]
    foot = 0.35 + (0.2 * (len(notes) + 1) + 0.15 if notes else 0.0)  # inches below the panels
    height = 3.0 * nrow + foot - 0.35
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, height), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=foot / height, top=1.0 - 0.75 / height, hspace=0.5,
                        wspace=0.28)
    for ax, m in zip(axes.flat, metrics):
        ax.hist(values[m], bins=min(30, max(5, len(values[m]) // 4)), color="tab:blue", alpha=0.8)
        ax.set_title(literal(m), fontsize=9)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    if notes:
        fig.text(0.07, 0.1 / height, "\n".join(literal(t) for t in ["the same in every run:", *notes]), fontsize=8,
                 va="bottom")
    fig.suptitle("metric distributions", y=1.0 - 0.15 / height, va="top")
    save(fig, "metrics.png")

    # worst runs
    worst = summary["worst_runs"]
    wm = summary.get("worst_metric")
    fig, ax = plt.subplots(figsize=(7, 0.45 * max(3, len(worst)) + 1))
    ylabels = [f"run {w['run_id']} seed {w['seed']}" + ("" if w["status"] == "ok" else " (failed)") for w in worst]
    vals = [(w.get(wm) if wm and w.get(wm) is not None else 0.0) for w in worst]
    colors = ["tab:red" if (w["status"] != "ok" or not w["success"]) else "tab:orange" for w in worst]
    ax.barh(range(len(worst)), vals, color=colors)
    ax.set_yticks(range(len(worst)), ylabels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(literal(wm) if wm else "(no worst_metric: failed and unsuccessful runs first)")
    ax.set_title("worst runs (red: failed or unsuccessful)")
    fig.tight_layout()
    save(fig, "worst.png")
    return written
