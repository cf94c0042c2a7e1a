"""The ``rovctl`` command line: a thin layer over the library.

Each sub-command lives in ``rovctl.commands.<module>`` and exposes ``register(subparsers,
summary)``, which adds its parser (``summary`` is its one-line help) and sets ``func`` to a
function ``(args) -> int``. Bad input raises
:class:`~rovctl.errors.InputError`; :func:`main` prints its one line and exits with code 2, with no
traceback.

Only the module of the command being run is imported (:data:`COMMANDS` holds every command's
one-line help for ``rovctl --help``), and a command module imports its heavy parts (CasADi
solvers, SciPy's optimisers, Matplotlib, Dask) inside ``run``: ``rovctl --help`` and
``rovctl run --help`` answer without loading them.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

from .errors import InputError

# rovctl's matrices are small (6 × 6 up to a few hundred rows): a BLAS thread pool gains nothing on them, and
# its threads spin-wait after a call — measured with `perf record` at 11.5 % of a survey process's samples
# (13 % less CPU without them), on a core another process could use. One BLAS thread, unless the user chose
# otherwise (read by OpenBLAS when NumPy loads, so before anything imports it) — what Dask's nannies set for
# campaign workers too (distributed.nanny.pre-spawn-environ).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["main", "build_parser", "COMMANDS", "COMMAND_MODULES"]

#: sub-command -> (module in ``rovctl.commands``, one-line help), in the order ``rovctl --help``
#: lists them
COMMANDS = {
    "run": ("run", "fly a scenario (thesis simulation, survey, sea trial) and write its results"),
    "survey": ("survey", "fly the default lawn-mower survey with bottom following"),
    "compare": ("compare", "fly a scenario with several controllers (MRAC vs NMPC) and compare"),
    "campaign": ("campaign", "Monte Carlo campaign over parameter errors, currents, sensors, faults and controllers"),
    "replay": ("replay", "replay a log's inputs through the model and compare with its logged states"),
    "identify": ("identify", "identify the model's parameters θ from a log (τ or rpm and states)"),
    "excite": ("excite", "design an identification manoeuvre (D-optimal multi-sine) and its expected errors"),
    "thrusters": ("thrusters", "thrust configuration T, force bounds, actuated DOFs, roll/pitch modes"),
    "allocate": ("allocate", "allocate τ to thruster forces and rpm"),
    "allocation-study": ("allocation_study",
                         "Monte Carlo study of the allocation methods, with single-thruster failures"),
    "codegen": ("codegen", "generate C code: regressor, inverse_dynamics, dynamics"),
}
#: the sub-command modules, in the same order
COMMAND_MODULES = tuple(module for module, _ in COMMANDS.values())


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def _named_command(argv) -> str | None:
    """The sub-command ``argv`` names: its first word that is not an option (``rovctl`` itself takes
    only ``--help`` and ``--version``, which have no value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The argparse parser: every sub-command listed with its one-line help, and the one ``argv``
    names (every one when ``argv`` is None) registered with all its arguments."""
    parser = _Parser(prog="rovctl", description="Modelling and robust control of underwater vehicles (ROV Minerva).")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"rovctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    named = None if argv is None else _named_command(argv)
    for name, (module, line) in COMMANDS.items():
        if argv is None or name == named:
            importlib.import_module(f"rovctl.commands.{module}").register(sub, line)
        else:  # listed only: its module is not imported
            sub.add_parser(name, help=line)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``rovctl`` console script."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    previous = _on_sigterm_unwind()
    try:
        code = args.func(args)
    except InputError as exc:
        print(f"rovctl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"rovctl {args.command}: {'terminated' if isinstance(exc, Terminated) else 'interrupted'}",
              file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except BrokenPipeError:  # output piped into e.g. `head`, which closed early
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    finally:
        if previous is not _NOT_SET:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)
    return int(code or 0)


_NOT_SET = object()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is, so that it unwinds as an interrupt does: staging folders and
    temporary files removed, worker processes stopped, nothing half-written left (exit code 143)."""


def _on_sigterm_unwind():
    """Make SIGTERM raise :class:`Terminated` in this process (a process forked from it dies as by default);
    returns the handler it replaces (None: one set outside Python, restored as the default), or ``_NOT_SET``
    where it set none: not the main thread, or SIGTERM ignored by whoever started this process (kept so)."""
    pid = os.getpid()
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) is signal.SIG_IGN:
        return _NOT_SET

    def handler(signum, frame):
        if os.getpid() != pid:  # a forked worker or writer: the default action, at once
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated()

    return signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
