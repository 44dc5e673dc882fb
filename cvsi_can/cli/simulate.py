"""`cvsi-can simulate`: a simulated drive as a candump log, with its ground truth (docs/method.md §7)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from .common import SCENARIO_NAMES, add_config_options, config_from_args

if TYPE_CHECKING:
    from ..sim import SensorParams


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a drive: candump log of the car's input frames (+ truth CSV)",
        description="Simulate a drive of the configured vehicle (nonlinear single-track model, "
        "saturating tyres with relaxation, steering compliance, load transfer) and write the input "
        "frames its ECUs would send, encoded through the profile's DBC, as a candump -L log; "
        "optionally the ground truth per tick (docs/method.md §7).",
    )
    p.add_argument(
        "--scenario",
        required=True,
        choices=list(SCENARIO_NAMES),
        metavar="NAME",
        help="one of: " + ", ".join(SCENARIO_NAMES),
    )
    p.add_argument("--duration", type=float, metavar="S", help="seconds (default: the scenario's own)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed: same seed, same drive (default 0)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.log", help="candump -L log to write")
    p.add_argument("--truth", metavar="T.csv", help="truth CSV to write (one row per tick)")
    p.add_argument("--channel", default="vcan0", help="interface name written in the log (default vcan0)")
    p.add_argument(
        "--ideal-car",
        action="store_true",
        help="the paper's linear world (instant tyres, rigid steering, no load transfer) instead of a real car",
    )
    add_sensor_options(p)
    add_config_options(p)
    p.set_defaults(func=_run)


def add_sensor_options(p: argparse.ArgumentParser) -> None:
    """Sensor imperfections of the simulated car (shared with ``bench``)."""
    p.add_argument(
        "--yaw-rate-offset",
        type=float,
        metavar="DEG_S",
        default=None,
        help="yaw-rate sensor offset in deg/s (default 0.4)",
    )
    p.add_argument("--ideal-sensors", action="store_true", help="no noise, offset or jitter (quantization only)")
    p.add_argument(
        "--stalls",
        type=int,
        default=0,
        metavar="N",
        help="N input stalls of 50 ms per drive: the frames due in a stall arrive at its end in one burst",
    )


def sensors_from_args(args: argparse.Namespace) -> SensorParams:
    import dataclasses
    import math

    from ..sim import SensorParams

    sensors = SensorParams.ideal() if args.ideal_sensors else SensorParams()
    if args.yaw_rate_offset is not None:
        sensors = dataclasses.replace(sensors, yaw_rate_offset=math.radians(args.yaw_rate_offset))
    if args.stalls < 0:
        raise ValueError(f"--stalls must be >= 0, got {args.stalls}")
    return dataclasses.replace(sensors, stalls=args.stalls)


def _run(args: argparse.Namespace) -> int:
    import math

    from ..sim import CarParams, SensorError, simulate_drive, write_log, write_truth

    config = config_from_args(args)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        print(
            f"cvsi-can simulate: --duration must be a positive number of seconds, got {args.duration}", file=sys.stderr
        )
        return 2
    try:
        sensors = sensors_from_args(args)
        car = CarParams.ideal() if args.ideal_car else None
        drive = simulate_drive(config, args.scenario, duration=args.duration, seed=args.seed, sensors=sensors, car=car)
    except (SensorError, ValueError, FloatingPointError) as exc:
        print(f"cvsi-can simulate: {exc}", file=sys.stderr)
        return 2
    try:
        write_log(args.output, drive.frames, channel=args.channel)
        if args.truth:
            write_truth(args.truth, drive.truth)
    except OSError as exc:
        print(f"cvsi-can simulate: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    n_unstable = int(drive.truth.unstable.sum())
    print(
        f"{args.scenario}: {drive.duration:.2f} s, {len(drive.frames)} frames -> {args.output}"
        + (f", truth -> {args.truth}" if args.truth else "")
        + f" ({n_unstable} truly unstable ticks)",
        file=sys.stderr,
    )
    return 0
