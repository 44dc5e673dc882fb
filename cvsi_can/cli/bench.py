"""`cvsi-can bench`: simulated car + monitor on a (virtual) bus, scored against the truth."""

from __future__ import annotations

import argparse
import sys

from .common import add_config_options, config_from_args
from .simulate import add_sensor_options, sensors_from_args


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from ..sim.scenarios import SCENARIOS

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
        help="a scenario (" + ", ".join(SCENARIOS) + ") or 'all' (default)",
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
        help="exit 1 unless: no false unstable alarm on a stable drive, every true instability "
        "flagged within --max-delay, quasi-steady agreement >= 95 %% (within tolerance)",
    )
    p.add_argument("--max-delay", type=float, default=0.2, metavar="S", help="for --check (default 0.2 s)")
    add_sensor_options(p)
    add_config_options(p)
    p.set_defaults(func=_run)


def _goals(scores: list, stable: set[str], max_delay: float) -> list[tuple[str, bool, str]]:
    import math

    false_stable = [
        (s.scenario, s.seed, s.false_alarm_ticks) for s in scores if s.scenario in stable and s.false_alarm_ticks
    ]
    late = [
        (s.scenario, s.seed, s.detection_delay)
        for s in scores
        if s.onset is not None and (s.detection_delay is None or s.detection_delay > max_delay)
    ]
    qs = [
        (s.scenario, s.seed, s.quasi_steady_agreement_tolerant)
        for s in scores
        if s.quasi_steady_ticks
        and math.isfinite(s.quasi_steady_agreement_tolerant)
        and s.quasi_steady_agreement_tolerant < 0.95
    ]
    return [
        (
            "zero false unstable alarms on stable drives",
            not false_stable,
            ", ".join(f"{n} seed {k}: {c} ticks" for n, k, c in false_stable),
        ),
        (
            f"true instability flagged within {max_delay * 1000:.0f} ms",
            not late,
            ", ".join(f"{n} seed {k}: " + ("missed" if d is None else f"{d * 1000:.0f} ms") for n, k, d in late),
        ),
        (
            "quasi-steady agreement >= 95 % (within tolerance)",
            not qs,
            ", ".join(f"{n} seed {k}: {a * 100:.1f} %" for n, k, a in qs),
        ),
    ]


def _run(args: argparse.Namespace) -> int:
    import math
    import time

    from ..bench import class_table, format_table, run_offline, run_realtime, score, summary_table
    from ..sim import SCENARIOS, SensorError, simulate_drive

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
    for name in names:
        for seed in range(args.seed, args.seed + args.seeds):
            try:
                drive = simulate_drive(config, name, duration=args.duration, seed=seed, sensors=sensors)
            except (SensorError, ValueError) as exc:
                print(f"cvsi-can bench: {name}: {exc}", file=sys.stderr)
                return 2
            rt: dict[str, float] = {}
            if args.offline:
                outputs = run_offline(drive, config)
            else:
                try:
                    outputs, stats = run_realtime(drive, config, interface=args.interface, channel=args.channel)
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
            s = score(drive.truth, outputs, config, scenario=name, seed=seed, realtime=rt)
            scores.append(s)
            print(f"  {name} seed {seed}: done ({time.monotonic() - started:.0f} s)", file=sys.stderr)
    mode = "offline (MonitorCore on the drive clock)" if args.offline else f"real time on {args.interface}"
    stable = {n for n, sp in SCENARIOS.items() if sp.stable}
    goals = _goals(scores, stable, args.max_delay)
    text = "\n".join(
        [
            f"cvsi-can bench, profile {config.profile}, {mode}, seeds {args.seed}..{args.seed + args.seeds - 1}",
            "",
            format_table(scores) if args.seeds == 1 or args.per_drive else summary_table(scores),
            "",
            "Per class, all drives:",
            "",
            class_table(scores),
            "",
            *[f"- {'PASS' if ok else 'FAIL'}: {goal}" + (f" ({why})" if why else "") for goal, ok, why in goals],
        ]
    )
    print(text)
    if args.markdown:
        from ..bench import write_text_atomic

        try:
            write_text_atomic(args.markdown, text + "\n")
        except OSError as exc:
            print(f"cvsi-can bench: cannot write {args.markdown}: {exc.strerror}", file=sys.stderr)
            return 1
    if args.check and not all(ok for _, ok, _ in goals):
        return 1
    return 0
