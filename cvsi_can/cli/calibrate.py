"""`cvsi-can calibrate`: check a vehicle profile against drives; write a corrected one (docs/calibrate.md).

Exit status: 0 the profile is consistent with the drives; 1 some check found an
inconsistency (each is named on stdout); 2 bad input (a log that cannot be read, none of the
profile's frames in it, a config error, an output that cannot be written).
"""

from __future__ import annotations

import argparse
import sys

from ..config import Config
from ..io.candump import LogError
from ..io.outputs import STDIO, OutputError, check_not_inputs, write_atomic
from .common import add_config_options, config_from_args

EXIT_OK, EXIT_INCONSISTENT, EXIT_BAD_INPUT = 0, 1, 2


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "calibrate",
        help="check a profile's signs, units, offsets, steering ratio and vch² against drives",
        description=(
            "Decode the drives through the profile and check it: the signs of yaw rate, steering and a_y "
            "against the wheel-speed yaw rate and each other, the units of every sensor, the yaw-rate and "
            "steering offsets, and the steady-state yaw gain (steering ratio, vch²), each with a 95 % "
            "confidence interval and a statement of what the drives could not determine. Exit status: 0 "
            "consistent, 1 inconsistencies (named), 2 bad input."
        ),
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="drive logs (candump, ASC, BLF, TRC, CSV, MF4)")
    p.add_argument("-o", "--output", metavar="PROFILE.toml", help="write the corrected, commented profile here")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")
    add_config_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import json  # here: the other commands' start-up need not import it

    from ..calibrate import calibrate, read_drive
    from ..calibrate.report import profile_toml, to_json, to_text

    config = config_from_args(args)
    if args.json and args.output == STDIO:
        print("cvsi-can calibrate: --json and -o - both write to standard output; choose one", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if args.output and args.output != STDIO:
            check_not_inputs([args.output], args.logs)
    except (OutputError, ValueError) as exc:
        print(f"cvsi-can calibrate: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    drives = []
    for path in args.logs:
        try:
            d = read_drive(path, config)
        except LogError as exc:
            print(f"cvsi-can calibrate: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        if d.t.size == 0:
            print(
                f"cvsi-can calibrate: {path}: none of the profile '{config.profile}' frames "
                f"({', '.join(hex(i) for i in sorted(config_ids(config)))}) in it",
                file=sys.stderr,
            )
            return EXIT_BAD_INPUT
        drives.append(d)
    cal = calibrate(config, drives)
    written = None
    if args.output:
        try:
            text = profile_toml(config, cal)
            if args.output == STDIO:
                sys.stdout.write(text)
            else:
                write_atomic(args.output, text)
                written = args.output
        except (OutputError, OSError) as exc:
            print(f"cvsi-can calibrate: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(to_json(cal, written), indent=2, ensure_ascii=False))
    elif args.output != STDIO:
        sys.stdout.write(to_text(cal))
        if written:
            print(f"profile written to {written}")
    return EXIT_INCONSISTENT if cal.inconsistencies else EXIT_OK


def config_ids(config: Config) -> frozenset[int]:
    from ..io.dbc import Decoder

    return Decoder(config).frame_ids
