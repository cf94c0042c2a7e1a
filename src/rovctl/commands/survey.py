"""``rovctl survey``: fly the default bottom-following survey (scenarios/survey.toml)."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .run import add_run_arguments, run as run_scenario

__all__ = ["register", "run", "shipped_file", "DEFAULT_SURVEY"]

#: the default survey, inside the package's shipped files (``rovctl/_data``: the repository's
#: scenarios/, models/ and mpc/, package data of the wheel), so ``rovctl survey`` runs from any folder
DEFAULT_SURVEY = "scenarios/survey.toml"


def shipped_file(name: str) -> Path:
    """A file rovctl ships (``"scenarios/survey.toml"``, ``"models/minerva.toml"``, ``"mpc/default.toml"``).

    The package data ``rovctl/_data/{scenarios,models,mpc}``: in a checkout (and an editable install)
    links to the repository's folders, in a wheel copies of them, so the relative paths inside a
    shipped scenario (``model = "../models/minerva.toml"``) hold in both.
    """
    from importlib.resources import files

    path = Path(str(files("rovctl") / "_data" / name))
    if not path.is_file():
        raise InputError("not found among rovctl's shipped files (a broken install?)", path)
    return path


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "survey",
        help=summary,
        description="Fly a survey scenario (default: the shipped scenarios/survey.toml, from any folder) and "
        "write its results, the map of the path over the seabed with the camera coverage, and the altitude "
        "profile.",
    )
    add_run_arguments(p)
    p.add_argument("scenario", nargs="?", type=Path, default=None,
                   help="survey scenario (default: rovctl's own scenarios/survey.toml)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..io import check_input_file

    if args.scenario is None:
        args.scenario = shipped_file(DEFAULT_SURVEY)
    check_input_file(args.scenario, "scenario")  # missing, a folder, a device: said as such
    return run_scenario(args)
