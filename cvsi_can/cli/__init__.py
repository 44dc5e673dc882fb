"""The ``cvsi-can`` command: one subcommand per module, as cantools does."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

# One BLAS thread unless the user asked for more. numpy's OpenBLAS otherwise starts a thread
# per core when numpy is imported, and they spin: ~0.1 s of CPU at every start, for a tool
# whose arrays are far below the sizes OpenBLAS would split among threads. Set before numpy
# is first imported (the subcommand modules below import it); tests/test_startup.py checks.
if not any(v in os.environ for v in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")):
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

from .. import __version__
from ..compiled import describe
from ..config import ConfigError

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
    parser = argparse.ArgumentParser(
        prog="cvsi-can",
        description="Characteristic Velocity Stability Indicator on a CAN bus.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__} ({describe()})")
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
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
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
