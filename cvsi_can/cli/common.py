"""Options and helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys

from ..config import Config, ConfigError, load_config, profile_names


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """``--profile NAME`` and ``--config F`` (SPEC §7), on every command that needs a vehicle."""
    parser.add_argument(
        "--profile",
        metavar="NAME",
        help=f"shipped vehicle profile ({', '.join(profile_names())}); wins over the config file's 'profile'",
    )
    parser.add_argument("--config", metavar="F", help="a TOML config file (may name a profile and override any key)")


def config_from_args(args: argparse.Namespace) -> Config:
    """Load the config named by the arguments, or exit 2 with the error on stderr."""
    try:
        return load_config(args.config, args.profile)
    except ConfigError as exc:
        print(f"cvsi-can: config error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
