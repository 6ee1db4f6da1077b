"""The ``station`` command. Each subcommand lives in its own module exposing
``register(subparsers)``, which adds its parser and sets ``func`` to a
``run(args) -> int``. Heavy imports (numpy, scipy, drivers, the engine) belong
inside ``run`` so that ``station --help`` and every ``COMMAND --help`` start
fast: building the parser imports only the standard library.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from station import __version__

SUBCOMMANDS = ("calibrate", "record", "params", "simulate", "serve", "devices")

#: exit codes of every ``station`` command (also in docs/contracts.md)
EXIT_OK = 0
EXIT_ERROR = 2  # bad input, a refused fit, a device error: one line on stderr
EXIT_FLAGGED = 3  # ``calibrate``: the fit ran but its record has error-level quality flags
EXIT_INTERRUPTED = 130

EXIT_CODES_HELP = """exit codes:
  0    success (warnings may have been printed)
  2    error: bad arguments or input, a refused fit, a device or file problem
       (one line on stderr saying what happened and what to do)
  3    station calibrate: the fit ran but the record has error-level quality
       flags; it is not written unless --accept-flags is given
  130  interrupted (Ctrl-C)"""

#: modules whose error classes end in one line on stderr instead of a traceback
_ERROR_CLASSES = (
    ("station.errors", "StationError"),
    ("drivers.errors", "DriverError"),
    ("station.calibration.errors", "CalibrationError"),
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``station`` parser; ``only``: register that subcommand alone (main() when
    the command is named: importing the others' modules costs a whole process's
    start-up some tens of ms, and their parsers are never used)."""
    parser = argparse.ArgumentParser(
        prog="station",
        description="IMU calibration station: fit Tedaldi's multi-position model, "
        "talk to devices, run the calibration service.",
        epilog=EXIT_CODES_HELP + "\n\nEach COMMAND has its own --help.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"station {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"station.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"station.cli.{name}":
                continue  # subcommand not built yet
            raise
        module.register(subparsers)
    return parser


def _is_reported(exc: BaseException) -> bool:
    """Is exc one of the project's typed errors? Checked against the modules already
    imported only: an error of a module never imported cannot have been raised, and
    importing the engine or the drivers here would cost ``--help`` most of a second."""
    for module, name in _ERROR_CLASSES:
        mod = sys.modules.get(module)
        cls = getattr(mod, name, None) if mod is not None else None
        if cls is not None and isinstance(exc, cls):
            return True
    return False


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv and argv[0] in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_ERROR
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"station {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        if _is_reported(exc):  # a typed error that is also an OSError
            print(f"station {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_ERROR
        print(
            f"station {args.command}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(
                ": "
            ),
            file=sys.stderr,
        )
        return EXIT_ERROR
    except Exception as exc:
        if not _is_reported(exc):
            raise
        print(f"station {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
