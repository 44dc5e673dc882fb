"""Options and helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys

from ..config import Config, ConfigError, load_config, profile_names
from ..io.outputs import printable

# The simulator's scenario names (``sim.scenarios.SCENARIOS``, in its order), for the help of
# ``simulate`` and ``bench``: importing the simulator costs 15-30 ms (numpy.random, the driver
# and vehicle models), which every other command would pay at start-up just to build its
# parser. tests/test_startup.py checks that this list is the simulator's.
SCENARIO_NAMES: tuple[str, ...] = (
    "straight", "circle", "ramp-steer", "slalom", "sine-dwell", "mu-split", "breakaway", "oversteer-vehicle",
    "s-bend", "lane-change", "step-steer", "brake-in-turn", "lift-off", "iso4138",
)  # fmt: skip


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """``--profile NAME`` and ``--config F`` (docs/method.md §7), on every command that needs a vehicle."""
    parser.add_argument(
        "--profile",
        metavar="NAME",
        help=f"shipped vehicle profile ({', '.join(profile_names())}); wins over the config file's 'profile'",
    )
    parser.add_argument("--config", metavar="F", help="a TOML config file (may name a profile and override any key)")


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    """``-i/-c/-b``: explicit bus settings, winning over the config's ``[bus]`` and python-can's own config."""
    parser.add_argument(
        "-i", "--interface", metavar="INTERFACE", help="python-can interface: socketcan, virtual, pcan, ..."
    )
    parser.add_argument("-c", "--channel", metavar="CHANNEL", help="channel: can0, vcan0, ...")
    parser.add_argument(
        "-b", "--bitrate", metavar="BITRATE", type=int, help="bitrate in bit/s (interfaces that set it)"
    )


def config_from_args(args: argparse.Namespace) -> Config:
    """Load the config named by the arguments, or exit 2 with the error on stderr."""
    try:
        return load_config(args.config, args.profile)
    except ConfigError as exc:
        print(f"cvsi-can: config error: {printable(str(exc))}", file=sys.stderr)
        raise SystemExit(2) from None
