"""`cvsi-can fleet-report DIR`: the per-vehicle table of a fleet job's datasets, and plots."""

from __future__ import annotations

import argparse
import os
import sys


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "fleet-report",
        help="per-vehicle table and plots of a fleet job's datasets",
        description=(
            "Print one row per vehicle of DIR/logs (logs, hours, km, valid %, time share per class, "
            "unstable episodes, alarms per 1,000 km, learned vch², errors) and write the plots "
            "class_occupancy.png, alarms_per_1000km.png and vch2_learned.png."
        ),
    )
    p.add_argument("dir", metavar="DIR", help="the --out directory of cvsi-can fleet")
    p.add_argument("--plots", metavar="PLOTDIR", help="where the plots go (default DIR/report)")
    p.add_argument("--no-plots", action="store_true", help="the table only")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..fleet.report import print_report, write_plots

    if not os.path.isdir(os.path.join(args.dir, "logs")) and not os.path.isdir(os.path.join(args.dir, "errors")):
        print(f"cvsi-can fleet-report: {args.dir}: no fleet datasets here (expected {args.dir}/logs)", file=sys.stderr)
        return 2
    rows = print_report(args.dir, sys.stdout)
    if rows and not args.no_plots:
        try:
            written = write_plots(rows, args.plots or os.path.join(args.dir, "report"))
        except ImportError:
            print("cvsi-can fleet-report: the plots need matplotlib: pip install 'cvsi-can[plot]'", file=sys.stderr)
            return 0
        for path in written:
            print(f"wrote {path}", file=sys.stderr)
    return 0
