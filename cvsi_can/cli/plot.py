"""`cvsi-can plot IN -o FIG.png`: stacked time plots of a drive (paper Fig. 9–11)."""

from __future__ import annotations

import argparse
import sys

from .common import add_config_options, config_from_args


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "plot",
        help="plot a drive: steering, yaw rate, lateral accel., speed, vch and CVSI over time (PNG)",
        description=(
            "Plot a candump log (decoded through the profile and run through the monitor core, as "
            "`cvsi-can replay` does) or a replay CSV (docs/method.md §7 columns) as stacked time plots in the "
            "spirit of the paper's Fig. 9-11. Units: deg, deg/s, m/s², km/h for the speed, m/s for vch. "
            "Needs the [plot] extra (matplotlib); renders headless."
        ),
    )
    p.add_argument("input", metavar="IN", help="candump -L log, or a replay CSV (header 'time,speed,...')")
    p.add_argument("-o", "--output", metavar="FIG.png", required=True, help="PNG file to write")
    p.add_argument("--truth", metavar="T.csv", help="simulation truth CSV (cvsi-can simulate --truth) to overlay")
    p.add_argument("--title", default="", help="figure title (default: the input's file name)")
    p.add_argument("--dpi", type=int, default=100, help="resolution; the figure is 12.5 x 12 in (default 100 dpi)")
    add_config_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    try:
        from ..plot import PlotError, plot_drive
    except ImportError as exc:  # the [plot] extra is missing
        print(f"cvsi-can plot: {exc}", file=sys.stderr)
        return 2

    config = config_from_args(args)
    if not 20 <= args.dpi <= 600:
        print(f"cvsi-can plot: --dpi {args.dpi}: expected 20..600", file=sys.stderr)
        return 2
    try:
        out = plot_drive(args.input, args.output, config, truth=args.truth, dpi=args.dpi, title=args.title)
    except (PlotError, ImportError, ValueError, OSError) as exc:
        print(f"cvsi-can plot: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0
