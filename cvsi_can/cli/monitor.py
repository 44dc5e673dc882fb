"""`cvsi-can monitor -i INTERFACE -c CHANNEL`: a live terminal view of the bus as the daemon sees it."""

from __future__ import annotations

import argparse
import sys

from .common import add_bus_options, add_config_options, config_from_args


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "monitor",
        help="live terminal view: current CVSI class, vch, every input's value, rate and freshness, faults",
        description=(
            "Listen on a CAN bus and show the current CVSI class, vch, each input of the profile with its "
            "value (deg, km/h, deg/s, m/s²), rate and freshness, and the fault counters. --watch (default) "
            "decodes a running daemon's CVSI_Status frames (CRC and counter checked); --core runs the monitor "
            "core here on the received inputs. Listen-only: it never sends. The live view needs the [monitor] "
            "extra (rich); --once / --plain print plain text. Bus settings as for `cvsi-can run`."
        ),
    )
    add_bus_options(p)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--watch", dest="mode", action="store_const", const="watch",
                      help="show a running daemon's CVSI_Status frames (default)")
    mode.add_argument("--core", dest="mode", action="store_const", const="core",
                      help="run the monitor core on the received inputs")
    p.set_defaults(mode="watch")
    p.add_argument("--duration", metavar="S", type=float, help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--once", action="store_true",
                   help="listen for --duration (default 1 s), print one plain-text snapshot and exit")
    p.add_argument("--plain", action="store_true",
                   help="plain text, one snapshot per --refresh (default when stdout is not a terminal)")
    p.add_argument("--refresh", metavar="S", type=float, default=None,
                   help="screen refresh period (default 0.25 s live, 1 s plain)")
    add_config_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        print(f"cvsi-can monitor: --duration {args.duration}: expected a positive number of seconds", file=sys.stderr)
        return 2
    if args.refresh is not None and not args.refresh > 0:
        print(f"cvsi-can monitor: --refresh {args.refresh}: expected a positive number of seconds", file=sys.stderr)
        return 2
    if args.bitrate is not None and args.bitrate <= 0:
        print(f"cvsi-can monitor: --bitrate {args.bitrate}: expected a positive bit rate", file=sys.stderr)
        return 2
    config = config_from_args(args)
    import can

    from ..daemon import bus_kwargs
    from ..monitor import BusMonitor, MissingDependencyError, Snapshot, render_rich, render_text, run_monitor

    plain = args.once or args.plain or not sys.stdout.isatty()
    if not plain:
        try:
            from rich.console import Console
            from rich.live import Live
        except ImportError:
            print(f"cvsi-can monitor: {MissingDependencyError.__doc__} pip install 'cvsi-can[monitor]' "
                  "(or use --once / --plain)", file=sys.stderr)
            return 2
    try:
        monitor = BusMonitor(config, args.mode)
    except Exception as exc:  # a DBC the profile names may be missing or broken
        print(f"cvsi-can monitor: {exc}", file=sys.stderr)
        return 2
    filters = [*monitor.decoder.can_filters(),
               {"can_id": monitor.status_decoder.can_id, "can_mask": 0x7FF if monitor.status_decoder.can_id <= 0x7FF
                else 0x1FFFFFFF, "extended": monitor.status_decoder.can_id > 0x7FF}]
    kw = bus_kwargs(config, interface=args.interface, channel=args.channel, bitrate=args.bitrate, can_filters=filters)
    try:
        bus = can.Bus(**kw)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        print(f"cvsi-can monitor: cannot open the bus ({kw.get('interface', '?')}:{kw.get('channel', '?')}): {exc}",
              file=sys.stderr)
        return 2
    monitor.bus_name = f"{kw.get('interface', 'python-can default')}:{kw.get('channel', bus.channel_info)}"
    can_id = monitor.status_decoder.can_id
    duration = args.duration if args.duration is not None else (1.0 if args.once else None)
    try:
        if args.once:
            snap = run_monitor(bus, monitor, duration=duration)
            sys.stdout.write(render_text(snap, can_id))
        elif plain:
            refresh = args.refresh or 1.0

            def show(s: Snapshot) -> None:
                sys.stdout.write(render_text(s, can_id) + "\n")
                sys.stdout.flush()

            snap = run_monitor(bus, monitor, duration=duration, refresh=refresh, on_refresh=show)
            show(snap)
        else:
            console = Console()
            with Live(console=console, auto_refresh=False, transient=False) as live:

                def update(s: Snapshot) -> None:
                    live.update(render_rich(s, can_id), refresh=True)

                snap = run_monitor(bus, monitor, duration=duration, refresh=args.refresh or 0.25, on_refresh=update)
                update(snap)
    except KeyboardInterrupt:
        pass
    except can.CanError as exc:
        print(f"cvsi-can monitor: bus error: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
    return 0
