"""The daemon's CAN bus: opened with the profile's filters, watched, reopened with back-off.

``recv``/``send`` raising :class:`can.CanError` or :class:`OSError` is a *fault*: the bus is
closed and reopened in a background thread with exponential back-off (0.1 s doubling to
5 s; it starts over once a reopened bus has stayed up for 5 s), while the loop keeps
ticking — no frames arrive, so the core's staleness makes the output ``Valid``=0 with the
stale bits set, and the daemon's status says ``bus down``. Error frames (SocketCAN delivers
them whatever the ID filters) are counted and give the bus state: ``error-warning``,
``error-passive``, ``bus-off``, ``up`` after a restart. Repeated faults are logged at most
once per 10 s per kind (:class:`RateLimitedLog`).

Bus settings (:func:`bus_kwargs`): explicit flags, then the config's ``[bus]``, then
python-can's own configuration, which applies to whatever the first two leave out.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from .config import Config

__all__ = ["BusSupervisor", "RateLimitedLog", "bus_kwargs", "channel_name"]

log = logging.getLogger("cvsi_can.daemon")  # the daemon's own log, as operators filter it

BACKOFF_INITIAL = 0.1  # s
BACKOFF_MAX = 5.0  # s
BACKOFF_RESET_AFTER = 5.0  # s a reopened bus must stay healthy before the back-off starts over
LOG_INTERVAL = 10.0  # s: at most one log line per fault kind per interval
UDP_MULTICAST_HOP_LIMIT = 0  # python-can's udp_multicast: 0 keeps the datagrams on this host

# SocketCAN error-frame classes (linux/can/error.h), as python-can delivers them in arbitration_id
_CAN_ERR_CRTL = 0x004
_CAN_ERR_BUSOFF = 0x040
_CAN_ERR_RESTARTED = 0x100
_CAN_ERR_CRTL_WARNING = 0x04 | 0x08
_CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20
_CAN_ERR_CRTL_ACTIVE = 0x40

BusFactory = Callable[[], can.BusABC]


def channel_name(bus: can.BusABC | None) -> str:
    """The bus's channel as a name (``can0``), or "" where python-can keeps something else there."""
    ch = getattr(bus, "channel", None)  # socketcan: "can0"; the virtual bus keeps a list there
    return ch if isinstance(ch, str) and ch and " " not in ch else ""


def bus_kwargs(
    config: Config,
    *,
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    can_filters: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Arguments for :func:`can.Bus`: explicit flags, then the config's ``[bus]``, and nothing else.

    What neither gives is left out, so python-can's own configuration (``~/.canrc``,
    ``/etc/can.conf``, ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``/``CAN_CONFIG``) still
    applies. On ``udp_multicast`` the hop limit is 0 (this host only) unless that config sets it.
    """
    kw: dict[str, Any] = {}
    iface = interface or config.bus.interface
    chan = channel or config.bus.channel
    rate = bitrate or config.bus.bitrate
    if iface:
        kw["interface"] = iface
    if chan:
        kw["channel"] = chan
    if rate:
        kw["bitrate"] = rate
    if config.bus.receive_own_messages:
        kw["receive_own_messages"] = True
    if can_filters is not None:
        kw["can_filters"] = can_filters
    _udp_multicast_defaults(kw)
    return kw


def _udp_multicast_defaults(kw: dict[str, Any]) -> None:
    # python-can's udp_multicast sends with hop limit 1, i.e. onto the LAN: a bench demo must not
    try:
        resolved = can.util.load_config(config=dict(kw))
    except Exception:  # an unknown interface: can.Bus reports it, with its name
        return
    if resolved.get("interface") == "udp_multicast" and "hop_limit" not in resolved:
        kw["hop_limit"] = UDP_MULTICAST_HOP_LIMIT


class RateLimitedLog:
    """One line per fault kind per interval, with the count of the lines it held back."""

    def __init__(self, interval: float = LOG_INTERVAL) -> None:
        self.interval = interval
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def __call__(self, kind: str, level: int, msg: str, *args: object) -> None:
        now = time.monotonic()
        last = self._last.get(kind)
        if last is not None and now - last < self.interval:
            self._held[kind] = self._held.get(kind, 0) + 1
            return
        held = self._held.pop(kind, 0)
        self._last[kind] = now
        if held:
            msg += f" ({held} similar suppressed)"
        log.log(level, msg, *args)


class BusSupervisor:
    """The one bus of a daemon. Only the loop thread calls its methods.

    ``bus`` given: use it (the caller owns it; it is never shut down here, and after a fault the
    same object is retried). Otherwise ``factory()``, or :func:`can.Bus` with :func:`bus_kwargs`.
    ``filters()`` gives the current kernel filters (they follow a config reload).
    """

    def __init__(
        self,
        config: Config,
        bus: can.BusABC | None,
        filters: Callable[[], Any],
        *,
        interface: str | None = None,
        channel: str | None = None,
        bitrate: int | None = None,
        factory: BusFactory | None = None,
        rate_limited: RateLimitedLog | None = None,
    ) -> None:
        self.config = config
        self.filters = filters
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self._given = bus
        self._factory = factory
        self._rl = rate_limited if rate_limited is not None else RateLimitedLog()
        self.bus: can.BusABC | None = None  # None while down
        self.state = "down"  # up | down | error-warning | error-passive | bus-off
        self.errors = 0  # faults (recv/send/open raised)
        self.error_frames = 0
        self.reconnects = 0
        self._thread: threading.Thread | None = None
        self._result: can.BusABC | BaseException | None = None
        self._next_attempt = 0.0
        self._backoff = BACKOFF_INITIAL
        self._up_since = 0.0

    def _open(self) -> can.BusABC:
        if self._given is not None:
            self._given.set_filters(self.filters())
            return self._given
        if self._factory is not None:
            bus = self._factory()
            bus.set_filters(self.filters())
            return bus
        kw = bus_kwargs(
            self.config,
            interface=self.interface,
            channel=self.channel,
            bitrate=self.bitrate,
            can_filters=self.filters(),
        )
        return can.Bus(**kw)

    def start(self) -> None:
        """The first open. Raises for a set-up that cannot work (unknown interface, bad arguments);
        a bus that is merely not there yet is a fault, retried with back-off."""
        try:
            self.bus = self._open()
        except (can.CanInterfaceNotImplementedError, ValueError, TypeError, ImportError):
            raise
        except (can.CanError, OSError) as exc:
            self.fault("open", exc)
            return
        self.state = "up"
        self._up_since = time.monotonic()

    def close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None and bus is not self._given:
            try:
                bus.shutdown()
            except Exception as exc:  # a dying interface may fail to close; it is gone either way
                log.debug("bus shutdown failed: %s", exc)

    def shutdown(self) -> None:
        """Close, and close a bus a reopen still under way brings back."""
        self.close()
        th = self._thread
        if th is not None:
            th.join(timeout=0.5)
            res = self._result
            if isinstance(res, can.BusABC) and res is not self._given:
                res.shutdown()

    def fault(self, where: str, exc: BaseException) -> None:
        """``where`` (receive, send, open, set_filters) raised: close and schedule a reopen."""
        self.errors += 1
        self.close()
        self.state = "down"
        now = time.monotonic()
        if now - self._up_since >= BACKOFF_RESET_AFTER:
            self._backoff = BACKOFF_INITIAL
        self._next_attempt = now + self._backoff
        self._rl("bus", logging.WARNING, "bus %s failed: %s; reconnecting in %.1f s", where, exc, self._backoff)
        self._backoff = min(self._backoff * 2.0, BACKOFF_MAX)

    def _reopen(self) -> None:
        try:
            self._result = self._open()
        except BaseException as exc:  # reported by the loop thread
            self._result = exc

    def service(self) -> None:
        """Start or harvest a background reopen (call while down); never blocks."""
        th = self._thread
        if th is not None:
            if th.is_alive():
                return
            self._thread = None
            result, self._result = self._result, None
            if isinstance(result, can.BusABC):
                try:  # a reload may have changed the filters while the reopen was under way
                    result.set_filters(self.filters())
                except (can.CanError, OSError) as exc:
                    log.debug("set_filters after reopen failed: %s", exc)
                self.bus = result
                self.state = "up"
                self.reconnects += 1
                self._up_since = time.monotonic()
                log.warning("bus reconnected (%d reconnects so far)", self.reconnects)
            else:
                self._next_attempt = time.monotonic() + self._backoff
                self._rl("reopen", logging.WARNING, "bus reopen failed: %s; next try in %.1f s", result, self._backoff)
                self._backoff = min(self._backoff * 2.0, BACKOFF_MAX)
            return
        if time.monotonic() >= self._next_attempt:
            self._thread = threading.Thread(target=self._reopen, name="cvsi-can-reopen", daemon=True)
            self._thread.start()

    def refilter(self) -> None:
        """Apply ``filters()`` again (after a reload)."""
        if self.bus is not None:
            try:
                self.bus.set_filters(self.filters())
            except (can.CanError, OSError) as exc:
                self.fault("set_filters", exc)

    def error_frame(self, err_class: int, data: bytes) -> None:
        """Count an error frame and track the bus state from it (linux/can/error.h)."""
        self.error_frames += 1
        if err_class & _CAN_ERR_BUSOFF:
            self.state = "bus-off"
        elif err_class & _CAN_ERR_RESTARTED:
            self.state = "up"
        elif err_class & _CAN_ERR_CRTL and len(data) > 1:
            ctrl = data[1]
            if ctrl & _CAN_ERR_CRTL_PASSIVE:
                self.state = "error-passive"
            elif ctrl & _CAN_ERR_CRTL_WARNING:
                self.state = "error-warning"
            elif ctrl & _CAN_ERR_CRTL_ACTIVE:
                self.state = "up"
        self._rl(
            "error-frame", logging.WARNING, "CAN error frame 0x%03X %s (bus %s)", err_class, data.hex(), self.state
        )
