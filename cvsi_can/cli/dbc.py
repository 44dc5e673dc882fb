"""`cvsi-can dbc`: where the DBC files of a profile are, so tools outside the repo can read the bus.

An installed package keeps its DBCs inside ``site-packages``; this prints their absolute paths,
e.g. ``python -m cantools decode "$(cvsi-can dbc)" < drive.cvsi.log`` to read the daemon's
CVSI_Status frames (the contract in docs/method.md §7).
"""

from __future__ import annotations

import argparse

from ..config import Config
from .common import add_config_options, config_from_args


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "dbc",
        help="print the path of the profile's DBC (for cantools decode, candump tooling)",
        description=(
            "Print the absolute path of the DBC that defines the CVSI_Status output frame "
            '(one line, for `python -m cantools decode "$(cvsi-can dbc)" < LOG`). '
            "--inputs prints the DBC(s) the profile decodes its inputs with instead, --all both; "
            "each distinct file once, one per line."
        ),
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument("--inputs", action="store_true", help="the DBC(s) of the profile's input messages")
    which.add_argument("--all", action="store_true", help="the output DBC, then the input DBC(s)")
    add_config_options(p)
    p.set_defaults(func=_run)


def input_dbcs(config: Config) -> list[str]:
    """The distinct DBC files the enabled input quantities are decoded with, in quantity order."""
    paths = [src.dbc or config.signals.dbc for src in config.signals.sources.values()]
    return list(dict.fromkeys(paths))


def _run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    if args.inputs:
        paths = input_dbcs(config)
    elif args.all:
        paths = list(dict.fromkeys([config.output.dbc, *input_dbcs(config)]))
    else:
        paths = [config.output.dbc]
    for path in paths:
        print(path)
    return 0
