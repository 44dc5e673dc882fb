"""sd_notify(3) over the stdlib: READY=1, WATCHDOG=1, STATUS=, RELOADING=1, STOPPING=1.

systemd passes ``NOTIFY_SOCKET`` (a filesystem path, or ``@name`` for an abstract socket)
to a ``Type=notify`` service; each notification is one AF_UNIX datagram of
``KEY=VALUE`` lines.  The watchdog interval comes from ``WATCHDOG_USEC``, and applies to
this process only when ``WATCHDOG_PID`` is unset or equals our pid (sd_watchdog_enabled(3)).

Without ``NOTIFY_SOCKET`` (run by hand, in tests, in the bench) every call is a cheap no-op.
A failed send is never fatal: the monitor keeps monitoring; systemd's own timeouts
(start, watchdog) then report the problem.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

__all__ = ["Notifier", "watchdog_interval"]

log = logging.getLogger(__name__)


def watchdog_interval(environ: Mapping[str, str] | None = None, pid: int | None = None) -> float | None:
    """The service watchdog timeout in seconds, or None when no watchdog applies to us."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC", "")
    if not usec:
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec)
        return None
    if value <= 0:
        return None
    wpid = env.get("WATCHDOG_PID", "")
    if wpid:
        try:
            if int(wpid) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            log.warning("ignoring WATCHDOG_PID=%r: not an integer", wpid)
            return None
    return value / 1e6


def _address(raw: str) -> str | bytes:
    # a leading '@' names a Linux abstract socket: the kernel wants a NUL byte there
    if raw.startswith("@"):
        return b"\0" + raw[1:].encode()
    return raw


class Notifier:
    """One connection to the service manager's notification socket.

    ``environ`` defaults to :data:`os.environ`; the watchdog settings are read once.
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.address: str | bytes | None = None
        raw = env.get("NOTIFY_SOCKET", "")
        if raw.startswith(("/", "@")):
            self.address = _address(raw)
        elif raw:
            log.warning("ignoring NOTIFY_SOCKET=%r: neither a path nor an abstract name", raw)
        self.watchdog: float | None = watchdog_interval(env)
        self._sock: socket.socket | None = None
        self._failed = False
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, state: str) -> bool:
        """Send one datagram; True when it went out (False also when disabled)."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)  # the loop must never wait for the manager
            self._sock.sendto(state.encode("utf-8", "replace"), self.address)
        except OSError as exc:
            if not self._failed:  # one warning, not one per tick
                log.warning("sd_notify to %r failed: %s", self.address, exc)
                self._failed = True
            return False
        self._failed = False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def ping(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def reloading(self) -> bool:
        """RELOADING=1 with the CLOCK_MONOTONIC instant it began, as systemd's ``Type=notify-reload``
        requires (sd_notify(3)); READY=1 ends the reload."""
        return self.notify(f"RELOADING=1\nMONOTONIC_USEC={time.monotonic_ns() // 1000}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    # a newline would start a new KEY=VALUE assignment
    return text.replace("\n", " ").replace("\r", " ")
