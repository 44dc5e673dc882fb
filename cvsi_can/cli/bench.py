"""`cvsi-can bench`: simulated car + monitor on a (virtual) bus, scored against the truth."""

from __future__ import annotations

import argparse
import sys

from .common import SCENARIO_NAMES, add_config_options, config_from_args
from .simulate import add_sensor_options, sensors_from_args


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "bench",
        help="bench test: simulated car + the daemon on a virtual bus, scored against the truth",
        description="Run simulated drives against the monitor and score its CVSI against the simulated "
        "truth: agreement (all ticks, quasi-steady ticks), per-class precision/recall, false unstable "
        "alarms (-1, 4, 5 while the car is stable), detection delay of true instability, and (real "
        "time) end-to-end latency and tick jitter.  By default the car is a rest-bus node sending in "
        "real time on python-can's 'virtual' interface with the daemon listening; --offline runs the "
        "monitor core on the drive's own clock instead (deterministic, fast).",
    )
    p.add_argument(
        "--scenario",
        default="all",
        metavar="NAME|all",
        help="a scenario (" + ", ".join(SCENARIO_NAMES) + ") or 'all' (default)",
    )
    p.add_argument("-i", "--interface", default="virtual", help="python-can interface (default virtual)")
    p.add_argument("-c", "--channel", help="channel (default: a private virtual channel; e.g. vcan0 for socketcan)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="first seed (default 0)")
    p.add_argument("--seeds", type=int, default=1, metavar="K", help="drives per scenario: seeds N..N+K-1 (default 1)")
    p.add_argument("--duration", type=float, metavar="S", help="seconds per drive (default: each scenario's own)")
    p.add_argument("--per-drive", action="store_true", help="with --seeds > 1: one row per drive, not per scenario")
    p.add_argument("--offline", action="store_true", help="monitor core on the drive clock, no bus (fast)")
    p.add_argument("--markdown", metavar="FILE", help="also write the tables to FILE (markdown)")
    p.add_argument(
        "--check",
        action="store_true",
        help="exit 1 when a claimed criterion is not met (no false unstable tick on a stable drive, "
        "spins flagged within --spin-delay after |beta| > 5 deg and before 10 deg, mu-split within "
        "--mu-split-delay, FMVSS 126 flagged = failing, quasi-steady agreement >= 95 %%); a known "
        "limit (the oversteering car's delay after its critical speed) is stated, never failed",
    )
    p.add_argument("--spin-delay", type=float, default=0.150, metavar="S", help="spin target (default 0.150 s)")
    p.add_argument("--mu-split-delay", type=float, default=0.100, metavar="S", help="µ-split target (default 0.100 s)")
    p.add_argument(
        "--profile-is-car",
        action="store_true",
        help="run the monitor with exactly the simulated car's parameters (default: the profile's c'F, cR "
        "differ from the car by up to 20 %%, m and Jz by up to 10 %%, seeded per drive, as a real car does)",
    )
    p.add_argument(
        "--ideal-car",
        action="store_true",
        help="simulate the paper's linear world (instant tyres, rigid steering, no load transfer) instead of "
        "a real car's tyre relaxation, steering compliance and load transfer",
    )
    p.add_argument("--events", type=int, default=20, metavar="N", help="list at most N unstable-output episodes")
    add_sensor_options(p)
    add_config_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import math
    import time

    from ..bench import (
        ProfileSpread,
        class_table,
        criteria,
        criteria_table,
        events_table,
        fmvss_table,
        format_table,
        run_offline,
        run_profile,
        run_realtime,
        score_drive,
        summary_table,
        trust_table,
    )
    from ..sim import SCENARIOS, CarParams, SensorError, simulate_drive

    config = config_from_args(args)
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    for n in names:
        if n not in SCENARIOS:
            print(
                f"cvsi-can bench: unknown scenario {n!r}; expected 'all' or one of {', '.join(SCENARIOS)}",
                file=sys.stderr,
            )
            return 2
    if args.seeds < 1:
        print("cvsi-can bench: --seeds must be at least 1", file=sys.stderr)
        return 2
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        print(f"cvsi-can bench: --duration must be a positive number of seconds, got {args.duration}", file=sys.stderr)
        return 2
    if not args.offline and args.interface != "virtual" and not args.channel:
        print(f"cvsi-can bench: -c CHANNEL is needed with -i {args.interface}", file=sys.stderr)
        return 2
    try:
        sensors = sensors_from_args(args)
    except ValueError as exc:
        print(f"cvsi-can bench: {exc}", file=sys.stderr)
        return 2
    scores = []
    started = time.monotonic()
    car = CarParams.ideal() if args.ideal_car else CarParams()
    for name in names:
        for seed in range(args.seed, args.seed + args.seeds):
            try:
                drive = simulate_drive(config, name, duration=args.duration, seed=seed, sensors=sensors, car=car)
            except (SensorError, ValueError, FloatingPointError) as exc:
                print(f"cvsi-can bench: {name}: {exc}", file=sys.stderr)
                return 2
            monitor = run_profile(config, name, seed, None if args.profile_is_car else ProfileSpread())
            rt: dict[str, float] = {}
            if args.offline:
                outputs = run_offline(drive, monitor)
            else:
                try:
                    outputs, stats = run_realtime(drive, monitor, interface=args.interface, channel=args.channel)
                except Exception as exc:  # python-can raises many types for an unusable interface
                    print(f"cvsi-can bench: {name}: {type(exc).__name__}: {exc}", file=sys.stderr)
                    return 2
                rt = stats.summary()
                if stats.crc_errors or stats.counter_errors or stats.missed_ticks:
                    print(
                        f"cvsi-can bench: {name}: {stats.crc_errors} CRC errors, {stats.counter_errors} counter "
                        f"errors, {stats.missed_ticks} missed ticks in CVSI_Status",
                        file=sys.stderr,
                    )
            s = score_drive(drive, outputs, config, scenario=name, realtime=rt)
            scores.append(s)
            print(f"  {name} seed {seed}: done ({time.monotonic() - started:.0f} s)", file=sys.stderr)
    mode = "offline (MonitorCore on the drive clock)" if args.offline else f"real time on {args.interface}"
    crits = criteria(scores, spin_delay=args.spin_delay, mu_split_delay=args.mu_split_delay)
    world = "the paper's linear car" if args.ideal_car else "a real car (tyre lag, compliance, load transfer)"
    prof = "the car's own parameters" if args.profile_is_car else "a profile off the car (c'F, cR ±20 %, m, Jz ±10 %)"
    parts = [
        f"cvsi-can bench, profile {config.profile}, {mode}, seeds {args.seed}..{args.seed + args.seeds - 1}",
        f"simulated: {world}; monitor: {prof}",
        "",
        format_table(scores) if args.seeds == 1 or args.per_drive else summary_table(scores),
        "",
        "Trust (false ticks on the stable drives, delays after the onset and after abs(beta) > 5 deg, "
        "the bare Eq. 12 on the raw bus signals):",
        "",
        trust_table(scores),
        "",
        "Per class, all drives:",
        "",
        class_table(scores),
    ]
    if any(s.fmvss is not None for s in scores):
        parts += ["", "FMVSS 126, sine with dwell (from the truth; flagged = an unstable output BOS .. COS + 1.75 s):"]
        parts += ["", fmvss_table(scores)]
    if any(s.events for s in scores) and args.events > 0:
        parts += ["", "Unstable-output episodes:", "", events_table(scores, limit=args.events)]
    parts += ["", "Criteria:", "", criteria_table(crits)]
    text = "\n".join(parts)
    print(text)
    if args.markdown:
        from ..bench import write_text_atomic

        try:
            write_text_atomic(args.markdown, text + "\n")
        except OSError as exc:
            print(f"cvsi-can bench: cannot write {args.markdown}: {exc.strerror}", file=sys.stderr)
            return 1
    if args.check and not all(c.holds for c in crits):
        return 1
    return 0
