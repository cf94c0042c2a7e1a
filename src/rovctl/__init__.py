"""rovctl: modelling and robust control of underwater vehicles, built on CasADi.

The vessel dynamics are written once (:mod:`rovctl.vessel.model`); everything else — the regressor, the
integrators, the observer, the NMPC, generated C, and the closed loop's laws — is derived from a
:class:`VesselModel`. The package reads like the block diagram: ``vessel``, ``guidance``, ``control``,
``world``, ``mission``, ``studies`` (docs/architecture.md).

The Python API mirrors the CLI, one function per command (:mod:`rovctl.api`, docs/api.md)::

    import rovctl

    res = rovctl.run("scenarios/survey.toml", set={"current.speed": 0.3})   # rovctl run … --set current.speed=0.3
    res.metrics["coverage_fraction"], res.frame()                          # metrics.json; timeseries.csv as a DataFrame

``run``, ``compare``, ``campaign``, ``replay``, ``identify``, ``allocate``, ``codegen``.

The names below are imported on first use (PEP 562), so ``import rovctl`` and ``rovctl --help`` do not load
CasADi.
"""

from __future__ import annotations

import importlib

from .errors import InputError, ModelError

__version__ = "0.1.0"

__all__ = [
    "InputError",
    "ModelError",
    "ModelOptions",
    "VesselModel",
    "VesselParameters",
    "load_vessel",
    "load_model",
    "THESIS",
    "EXTENDED",
    "run",
    "compare",
    "campaign",
    "replay",
    "identify",
    "allocate",
    "codegen",
    "RunResult",
    "load_scenario",
    "__version__",
]

_LAZY = {"ModelOptions": "vessel.model", "VesselModel": "vessel.model", "THESIS": "vessel.model",
         "EXTENDED": "vessel.model", "VesselParameters": "vessel.params", "load_vessel": "vessel.params",
         "run": "api", "compare": "api", "campaign": "api", "replay": "api", "identify": "api", "allocate": "api",
         "codegen": "api", "RunResult": "mission.results", "load_scenario": "mission.scenario"}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rovctl' has no attribute {name!r}")


def load_model(path, form="thesis"):
    """Load a vessel file and build its model (``form``: "thesis" or "extended") -> :class:`VesselModel`."""
    from .vessel.model import VesselModel
    from .vessel.params import load_vessel

    return VesselModel(load_vessel(path), form)


def __dir__():
    return sorted(set(globals()) | set(__all__))
