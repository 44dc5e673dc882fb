"""``cvsi-can monitor``: a live view of the bus as the daemon sees it.

Two sources for the indicator:

* **watch** — decode a running daemon's ``CVSI_Status`` frames (cantools, the output DBC of
  the profile), checking their CRC and alive counter;
* **core** — run :class:`~cvsi_can.core.MonitorCore` here on the received inputs, with the
  replay timeline rule (ticks at t0 + k/rate on the frames' clock, frames with timestamp ≤ a
  tick fed first); when the bus goes quiet the receive clock drives the ticks, so a dead
  input turns stale exactly as in the daemon.

Either way every input of the profile is shown with its value (engineer units), rate and
freshness (age against the core's staleness timeout), plus fault counters (decoder
rejections by signal and reason, error frames, status CRC/counter faults, stale ticks).

:class:`BusMonitor` is clock-free (every time is passed in) so tests and captures are
deterministic; :func:`run_monitor` is the loop on a python-can bus.  :func:`render_text` is
plain text (no dependency; ``--once`` and captures); :func:`render_rich` needs the
``[monitor]`` extra (rich), imported lazily.  The screens live in :mod:`cvsi_can.monitor_render`
and the CVSI_Status reader in :mod:`cvsi_can.io.status`; both are re-exported here.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from .config import Config
from .core import MonitorCore
from .io.dbc import Decoder
from .io.diag import DiagDecoder, DiagView, diag_message
from .io.status import StatusDecoder, StatusView, core_status
from .monitor_render import MissingDependencyError, diag_lines, render_rich, render_text
from .params import QUANTITIES, group_of
from .types import TickOutput

__all__ = [
    "DISPLAY_UNITS",
    "BusMonitor",
    "InputView",
    "MissingDependencyError",
    "Snapshot",
    "StatusDecoder",
    "StatusView",
    "diag_lines",
    "render_rich",
    "render_text",
    "run_monitor",
]

# (display unit, factor from SI): what an engineer reads on a bus trace.
DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "steering_wheel_angle": ("deg", 180.0 / math.pi),
    "wheel_speed": ("km/h", 3.6),
    "yaw_rate": ("deg/s", 180.0 / math.pi),
    "lateral_accel": ("m/s²", 1.0),
}
RATE_WINDOW = 1.0  # s over which input and status rates are measured
MAX_CATCH_UP = 2.0  # s of ticks replayed at most after a gap; beyond, the tick grid jumps ahead
CLOCK_MISMATCH = 5.0  # s: a first frame this far from the receive clock is on a device clock


@dataclass(frozen=True)
class InputView:
    """One input quantity as last received."""

    quantity: str
    message: str
    value: float  # SI; NaN before the first sample
    frames: int
    rate: float  # Hz over the last RATE_WINDOW
    age: float | None  # s since the last sample; None = never received
    timeout: float  # s: stale beyond this (the core's timeout)

    @property
    def state(self) -> str:
        if self.age is None:
            return "never"
        return "STALE" if self.age > self.timeout else "fresh"

    @property
    def display(self) -> str:
        if math.isnan(self.value):
            return "-"
        family = group_of(self.quantity)
        unit, k = DISPLAY_UNITS[family]
        # ISO 8855 signs matter for the angle and rates; a speed is shown as a magnitude
        return f"{self.value * k:.2f} {unit}" if family == "wheel_speed" else f"{self.value * k:+.2f} {unit}"


@dataclass(frozen=True)
class Snapshot:
    """Everything one screen shows, at ``now``."""

    mode: str
    bus: str
    profile: str
    now: float
    elapsed: float
    inputs: tuple[InputView, ...]
    status: StatusView | None  # the mode's indicator
    other: StatusView | None  # core mode: a daemon's status seen on the bus, if any
    status_rate: float
    classes: dict[str, int] = field(default_factory=dict)  # class text -> ticks/frames
    faults: dict[str, int] = field(default_factory=dict)
    # what the online learner says (CVSI_Diag): the daemon's last frame (watch) or this core's (core)
    diag: DiagView | None = None


class BusMonitor:
    """Tracks the inputs, the indicator and the faults from the frames it is fed (no clock)."""

    def __init__(self, config: Config, mode: str = "watch", bus_name: str = "") -> None:
        if mode not in ("watch", "core"):
            raise ValueError(f"mode must be 'watch' or 'core', got {mode!r}")
        self.config = config
        self.mode = mode
        self.bus_name = bus_name
        self.decoder = Decoder(config)
        self.core = MonitorCore(config)  # its timeouts define "stale" in both modes
        self.status_decoder = StatusDecoder(config)
        found = diag_message(config)
        self.diag_decoder: DiagDecoder | None = DiagDecoder(*found) if found is not None else None
        self._diag: DiagView | None = None  # the daemon's latest CVSI_Diag
        self.quantities = tuple(q for q in QUANTITIES if q in config.signals.sources)
        self._value = dict.fromkeys(self.quantities, math.nan)
        self._last: dict[str, float | None] = dict.fromkeys(self.quantities)
        self._frames: collections.Counter[str] = collections.Counter()
        self._recent: dict[str, collections.deque[float]] = {q: collections.deque() for q in self.quantities}
        self._status_times: collections.deque[float] = collections.deque()
        self._daemon: StatusView | None = None
        self._daemon_time = math.nan
        self._core_out: TickOutput | None = None
        self._classes: collections.Counter[str] = collections.Counter()
        self._counts: collections.Counter[str] = collections.Counter()
        self.started_at: float | None = None  # elapsed time counts from here
        self.last_timestamp: float | None = None  # of the latest frame fed
        self._t0: float | None = None
        self._k = 0
        self.rate = config.loop.rate

    @property
    def frames(self) -> int:
        """Frames fed so far (all IDs)."""
        return self._counts["frames"]

    # -- input ----------------------------------------------------------------------------
    def feed(
        self,
        timestamp: float,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended_id: bool = False,
        is_error_frame: bool = False,
        is_remote_frame: bool = False,
    ) -> None:
        """One received frame, in arrival order."""
        if self.started_at is None:
            self.started_at = timestamp
        self.last_timestamp = timestamp
        self._counts["frames"] += 1
        if is_error_frame:
            self._counts["error frames"] += 1
            return
        if is_remote_frame:
            self._counts["remote frames"] += 1
            return
        if arbitration_id == self.status_decoder.can_id:
            status = self.status_decoder.decode(data)
            if status is not None:
                self._daemon = status
                self._daemon_time = timestamp
                self._push(self._status_times, timestamp)
                if self.mode == "watch":
                    self._classes[status.class_name] += 1
            return
        diag = self.diag_decoder
        if diag is not None and arbitration_id == diag.can_id:
            view = diag.decode(data)
            if view is not None:
                self._diag = view
            return
        if arbitration_id not in self.decoder.frame_ids:
            self._counts["unknown IDs"] += 1
            return
        if self.mode == "core":
            self._tick_until(timestamp, inclusive=False)
        for s in self.decoder.decode(timestamp, arbitration_id, data, is_extended_id):
            self._value[s.quantity] = s.value
            self._last[s.quantity] = s.timestamp
            self._frames[s.quantity] += 1
            self._push(self._recent[s.quantity], s.timestamp)
            if self.mode == "core":
                self.core.hold(s)

    def idle(self, now: float) -> None:
        """The bus is quiet: in core mode, tick up to ``now`` on the receive clock."""
        if self.mode == "core" and self._t0 is not None:
            self._tick_until(now, inclusive=True)

    @staticmethod
    def _push(window: collections.deque[float], t: float) -> None:
        window.append(t)
        while window and window[0] < t - RATE_WINDOW:
            window.popleft()

    def _tick_until(self, t: float, *, inclusive: bool) -> None:
        if self._t0 is None:
            self._t0 = t
            self._k = 0
        # After a long gap, skip whole ticks rather than evaluating seconds of stale holds.
        behind = t - (self._t0 + self._k / self.rate)
        if behind > MAX_CATCH_UP:
            self._k += int((behind - MAX_CATCH_UP) * self.rate)
        while True:
            tick = self._t0 + self._k / self.rate
            if tick > t or (tick == t and not inclusive):
                break
            out, _ = self.core.tick(tick)
            self._core_out = out
            self._classes[core_status(out, 0.0).class_name] += 1
            self._k += 1

    # -- output ---------------------------------------------------------------------------
    def _rate(self, window: collections.deque[float], now: float) -> float:
        recent = [t for t in window if t >= now - RATE_WINDOW]
        if len(recent) < 2:
            return 0.0
        span = recent[-1] - recent[0]
        return (len(recent) - 1) / span if span > 0 else 0.0

    def faults(self) -> dict[str, int]:
        f: dict[str, int] = {k: self._counts[k] for k in ("error frames", "remote frames", "unknown IDs")}
        for (name, reason), n in sorted(self.decoder.rejections.items()):
            f[f"rejected {name}: {reason}"] = n
        f.update(sorted(self.status_decoder.faults.items()))
        if self.diag_decoder is not None:
            f.update(sorted(self.diag_decoder.faults.items()))
        if self.mode == "core":
            st = self.core.stats
            f["stale ticks"] = int(st["stale_ticks"])
            f["implausible ticks"] = int(st["implausible_ticks"])
        return f

    def snapshot(self, now: float) -> Snapshot:
        inputs = []
        for q in self.quantities:
            last = self._last[q]
            inputs.append(
                InputView(
                    quantity=q,
                    message=self.decoder.message_of(q) or "",
                    value=self._value[q],
                    frames=self._frames[q],
                    rate=self._rate(self._recent[q], now),
                    age=None if last is None else max(0.0, now - last),
                    timeout=self.core.timeouts.get(q, math.inf),
                )
            )
        daemon = self._daemon
        if daemon is not None:
            daemon = replace(daemon, age=max(0.0, now - self._daemon_time))
        core: StatusView | None = None
        if self._core_out is not None:
            core = core_status(self._core_out, max(0.0, now - self._core_out.time))
        status, other = (daemon, None) if self.mode == "watch" else (core, daemon)
        return Snapshot(
            mode=self.mode,
            bus=self.bus_name,
            profile=self.config.profile,
            now=now,
            elapsed=0.0 if self.started_at is None else max(0.0, now - self.started_at),
            inputs=tuple(inputs),
            status=status,
            other=other,
            status_rate=self._rate(self._status_times, now),
            classes=dict(self._classes.most_common()),
            faults=self.faults(),
            diag=self._diag_view(),
        )

    def _diag_view(self) -> DiagView | None:
        if self.mode == "watch":
            return self._diag
        return self.core.diag.view() if self._core_out is not None else None


# -------------------------------------------------------------------------------- the loop


def run_monitor(
    bus: Any,
    monitor: BusMonitor,
    *,
    duration: float | None = None,
    refresh: float = 0.25,
    on_refresh: Callable[[Snapshot], None] | None = None,
    clock: Callable[[], float] = time.time,
    should_stop: Callable[[], bool] | None = None,
) -> Snapshot:
    """Receive from ``bus`` (python-can) into ``monitor`` until ``duration`` s pass or ``should_stop()``.

    ``clock`` is the receive clock (``time.time``: socketcan and virtual stamp frames on it); frame
    timestamps on another clock are shifted onto it by the offset seen at the first frame.
    Calls ``on_refresh(snapshot)`` every ``refresh`` s; returns the final snapshot.
    """
    start = clock()
    if monitor.started_at is None:
        monitor.started_at = start
    end = math.inf if duration is None else start + duration
    next_refresh = start + refresh
    offset: float | None = None
    while True:
        now = clock()
        if now >= end or (should_stop is not None and should_stop()):
            break
        wait = max(0.0, min(next_refresh, end) - now)
        if monitor.mode == "core":
            wait = min(wait, 1.0 / monitor.rate)
        msg = bus.recv(timeout=wait)
        if msg is not None:
            ts = float(msg.timestamp)
            if offset is None:
                # Some interfaces stamp frames on a device clock, not the epoch: map it onto
                # ``clock`` once, keeping the device's own spacing between frames.
                lag = clock() - ts
                offset = lag if abs(lag) > CLOCK_MISMATCH else 0.0
            monitor.feed(
                ts + offset,
                int(msg.arbitration_id),
                bytes(msg.data),
                is_extended_id=bool(msg.is_extended_id),
                is_error_frame=bool(msg.is_error_frame),
                is_remote_frame=bool(msg.is_remote_frame),
            )
        else:
            monitor.idle(clock())
        now = clock()
        if on_refresh is not None and now >= next_refresh:
            on_refresh(monitor.snapshot(now))
            next_refresh = max(next_refresh + refresh, now)
    now = clock()
    monitor.idle(now)
    return monitor.snapshot(now)
