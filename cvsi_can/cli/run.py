"""`cvsi-can run`: the real-time monitor on a python-can bus (see docs/daemon.md)."""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
from types import FrameType

from ..config import Config, load_config
from .common import add_bus_options, add_config_options, config_from_args

log = logging.getLogger("cvsi_can.run")


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "run",
        help="the real-time monitor: read the inputs, broadcast CVSI_Status every tick",
        description=(
            "Run the monitor on a CAN bus. Bus settings: explicit -i/-c/-b win, then the config's [bus] "
            "section, then python-can's own configuration (~/.canrc, /etc/can.conf, CAN_INTERFACE, "
            "CAN_CHANNEL, CAN_BITRATE). SIGTERM/SIGINT stop, SIGHUP reloads the config."
        ),
    )
    add_bus_options(p)
    p.add_argument(
        "--record",
        metavar="FILE",
        help="write a candump -L log of every frame fed to the core and every CVSI_Status produced, in order; "
        "an existing FILE is kept and the recording goes to FILE's name with the start time inserted; "
        "a symbolic link is refused",
    )
    p.add_argument(
        "--status-interval",
        metavar="S",
        type=float,
        default=60.0,
        help="seconds between one-line status reports on stderr / the journal (default 60; 0: none)",
    )
    add_config_options(p)
    p.set_defaults(func=_run)


class _JournalFormatter(logging.Formatter):
    """Prefix sd-daemon(3) priorities so journald files each line at its level."""

    _PRIO = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))

    def format(self, record: logging.LogRecord) -> str:
        prio = next((p for lvl, p in self._PRIO if record.levelno >= lvl), 7)
        return f"<{prio}>{super().format(record)}"


def _journal_logging() -> None:
    # JOURNAL_STREAM is set by systemd when stderr is connected to the journal
    if os.environ.get("JOURNAL_STREAM"):
        for h in logging.getLogger().handlers:
            h.setFormatter(_JournalFormatter("%(name)s: %(message)s"))


def _run(args: argparse.Namespace) -> int:
    _journal_logging()
    if args.bitrate is not None and args.bitrate <= 0:
        print(f"cvsi-can run: --bitrate {args.bitrate}: expected a positive bit rate", file=sys.stderr)
        return 2
    if not (args.status_interval >= 0 and math.isfinite(args.status_interval)):
        print(f"cvsi-can run: --status-interval {args.status_interval}: expected seconds >= 0", file=sys.stderr)
        return 2
    config = config_from_args(args)
    from ..daemon import Daemon, status_log  # python-can is imported only for the commands that need it
    from ..recorder import RecordError

    # what it listens to, sends and does: shown without -v (a daemon must say what it is doing)
    if status_log.getEffectiveLevel() > logging.INFO:
        status_log.setLevel(logging.INFO)

    def reload() -> Config:
        return load_config(args.config, args.profile)

    try:
        daemon = Daemon(
            config,
            interface=args.interface,
            channel=args.channel,
            bitrate=args.bitrate,
            record=args.record,
            reload=reload,
            status_interval=args.status_interval,
        )
    except Exception as exc:  # a DBC the profile names may be missing or broken
        print(f"cvsi-can run: {exc}", file=sys.stderr)
        return 2

    def on_stop(signum: int, _frame: FrameType | None) -> None:
        daemon.stop()

    def on_hup(signum: int, _frame: FrameType | None) -> None:
        daemon.request_reload()

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGHUP, on_hup)
    try:
        return daemon.run()
    except (RecordError, OSError) as exc:  # e.g. the --record file cannot be created
        print(f"cvsi-can run: {exc}", file=sys.stderr)
        return 1
