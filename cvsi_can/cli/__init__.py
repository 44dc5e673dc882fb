"""The ``cvsi-can`` command: one subcommand per module, as cantools does."""

from __future__ import annotations

import gc
import importlib
import os
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

# One BLAS thread unless the user asked for more. numpy's OpenBLAS otherwise starts a thread
# per core when numpy is imported, and they spin: ~0.1 s of CPU at every start, for a tool
# whose arrays are far below the sizes OpenBLAS would split among threads. Set before numpy
# is first imported (the subcommand modules below import it); tests/test_startup.py checks.
if not any(v in os.environ for v in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")):
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

from .. import __version__

if TYPE_CHECKING:
    import argparse

# argparse, logging and the config loader are imported by main()/build_parser(), not here:
# the console script imports this module before main() runs, and main() keeps the cyclic
# garbage collector off while the command's modules are imported (see main)

# Subcommand modules, each with ``add_subparser(subparsers)`` registering ``func(args) -> int``.
SUBCOMMANDS = (
    "model", "run", "replay", "simulate", "bench", "plot", "monitor", "dbc", "fleet", "fleet_report", "calibrate",
)  # fmt: skip
# The command each of them registers (tests/test_startup.py checks it against the full parser):
# a command line naming one needs only that module and its parser, not the other ten.
COMMAND_MODULES = {name.replace("_", "-"): name for name in SUBCOMMANDS}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``cvsi-can`` parser; with ``command`` (a key of :data:`COMMAND_MODULES`) only that
    subcommand is registered, which parses a command line naming it exactly as the whole parser
    does (see :func:`_command_of`) without importing and building the others."""
    import argparse

    class Version(argparse._VersionAction):
        """``--version``, its text made when asked: :func:`~cvsi_can.compiled.describe` looks for
        every compiled module and hashes their sources (~0.5 ms every start-up otherwise)."""

        def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
            from ..compiled import describe

            self.version = f"%(prog)s {__version__} ({describe()})"
            super().__call__(parser, *args, **kwargs)

    parser = argparse.ArgumentParser(
        prog="cvsi-can",
        description="Characteristic Velocity Stability Indicator on a CAN bus.",
    )
    parser.add_argument("--version", action=Version)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (repeat for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS if command is None else (COMMAND_MODULES[command],):
        module = importlib.import_module(f"{__name__}.{name}")
        module.add_subparser(sub)
    # -v also after the subcommand (``cvsi-can run -v``): counted together with the ones before it
    for subparser in sub.choices.values():
        subparser.add_argument(
            "-v", "--verbose", dest="verbose_after", action="count", default=0, help="more log output (repeat: debug)"
        )
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names when only ``-v``/``--verbose`` come before it, else None (the
    whole parser then: top-level help, --version, a misspelt command or option must list and
    report as always). Past the command name the top-level parser only hands the rest to that
    command's parser, and its usage line names no command (``COMMAND ...``)."""
    for arg in argv:
        if arg == "--verbose" or (len(arg) > 1 and arg[0] == "-" and set(arg[1:]) == {"v"}):
            continue
        return arg if arg in COMMAND_MODULES else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    # The process's entry point (the console script, ``python -m cvsi_can``: no argv given):
    # start-up creates ~45k long-lived objects (modules, classes, functions, the parsers) and
    # the cyclic GC would traverse them again and again while they are made (~70 collections,
    # 15-25 % of a short replay's CPU); so it is off until the command's modules are imported
    # and its arguments parsed, and what exists then is frozen (gc.freeze: never traversed
    # again, as it would never be freed) before it is turned back on. A caller passing argv
    # (the tests, in-process) keeps its own collector as it is.
    entry = argv is None and gc.isenabled()
    if entry:
        gc.disable()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(_command_of(argv))
        args = parser.parse_args(argv)
    finally:
        if entry:
            gc.freeze()
            gc.enable()
    import logging

    from ..config import ConfigError

    level = logging.WARNING - 10 * min(args.verbose + args.verbose_after, 2)
    logging.basicConfig(level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        # a config problem found after loading (e.g. a DBC that does not parse): same exit as load errors
        print(f"cvsi-can: config error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
