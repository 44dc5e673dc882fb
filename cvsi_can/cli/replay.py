"""`cvsi-can replay` (placeholder until its issue lands)."""

from __future__ import annotations

import argparse
import sys


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("replay", help="(not yet available)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    print("cvsi-can replay: not implemented yet", file=sys.stderr)
    return 2
