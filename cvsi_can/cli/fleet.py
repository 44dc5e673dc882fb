"""`cvsi-can fleet`: many logs replayed on Dask into Parquet datasets (docs/fleet.md)."""

from __future__ import annotations

import argparse
import os
import sys

from ..replay import DEFAULT_MAX_GAP


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "fleet",
        help="replay many logs on Dask into Parquet datasets (logs, events, ticks, errors)",
        description=(
            "Replay every log (files, directories, globs, or a manifest) as Dask tasks (small logs several to "
            "a task), on a local cluster of this machine's cores or on --scheduler ADDRESS, and write "
            "hive-partitioned Parquet datasets DIR/logs, DIR/events, DIR/ticks (--ticks) and DIR/errors "
            "(by vehicle and date). Logs already in DIR/logs (same content hash) are skipped, so an "
            "interrupted job resumes. Without a manifest a log's vehicle is its directory's name and its "
            "profile is found by its CAN IDs."
        ),
    )
    p.add_argument("inputs", nargs="*", metavar="INPUT", help="log files, directories (searched recursively), globs")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory of the datasets")
    p.add_argument(
        "--manifest", metavar="F", help="CSV or Parquet: path, vehicle, profile or config, other columns kept as meta"
    )
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--workers", metavar="N", type=int, help="local cluster: N worker processes (default: the cores)")
    p.add_argument("--sequential", action="store_true", help="no Dask: the logs one after the other in this process")
    p.add_argument("--ticks", action="store_true", help="also write DIR/ticks: every tick, the replay CSV's columns")
    p.add_argument(
        "--vehicle", metavar="NAME", help="vehicle of every INPUT not in the manifest (default: its directory)"
    )
    p.add_argument("--skip-bad", action="store_true", help="skip malformed lines (counted in logs.bad_lines)")
    p.add_argument("--max-gap", metavar="S", type=float, default=DEFAULT_MAX_GAP, help="as for replay")
    p.add_argument("--report", action="store_true", help="then print the fleet report (as fleet-report DIR)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (shown only on a terminal anyway)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..fleet.inputs import LogSpec, ManifestError, default_vehicle, expand_inputs, read_manifest
    from ..fleet.job import run_fleet
    from ..fleet.task import TaskOptions
    from ..replay import ProgressBar

    if args.workers is not None and args.workers < 1:
        print(f"cvsi-can fleet: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if args.scheduler and args.workers is not None:
        print(
            "cvsi-can fleet: --workers sizes the local cluster; with --scheduler the cluster has its own",
            file=sys.stderr,
        )
        return 2
    specs: dict[str, LogSpec] = {}
    if args.manifest:
        try:
            for s in read_manifest(args.manifest):
                specs[s.path] = s
        except ManifestError as exc:
            print(f"cvsi-can fleet: {exc}", file=sys.stderr)
            return 2
    for path, exists in expand_inputs(args.inputs):
        if path not in specs:
            specs[path] = LogSpec(path, args.vehicle or default_vehicle(path), missing=not exists)
    if not specs:
        print("cvsi-can fleet: no logs: give INPUT files/directories/globs or --manifest", file=sys.stderr)
        return 2
    out = os.path.abspath(args.out)
    options = TaskOptions(out, ticks=args.ticks, skip_bad=args.skip_bad, max_gap=args.max_gap)
    bar = None if args.no_progress else ProgressBar(f"fleet: {len(specs)} logs")
    try:
        result = run_fleet(
            list(specs.values()),
            options,
            scheduler=args.scheduler,
            workers=args.workers,
            sequential=args.sequential,
            progress=bar,
            announce=lambda text: print(f"cvsi-can fleet: {text}", file=sys.stderr),
        )
    except OSError as exc:
        print(f"cvsi-can fleet: {exc}", file=sys.stderr)
        return 1
    finally:
        if bar is not None:
            bar.close()
    print(result.format(), file=sys.stderr)
    print(f"  datasets in {out}/{{logs,events{',ticks' if args.ticks else ''},errors}}", file=sys.stderr)
    if args.report:
        from ..fleet.report import print_report

        print_report(out, sys.stdout)
    return 1 if result.count("error") else 0
