"""The real-time monitor: a fixed-step loop around :class:`~cvsi_can.core.MonitorCore` on a python-can bus.

One thread does everything, in this order, forever::

    receive until the next deadline (bus.recv(timeout=remaining)), feeding each frame at once
    tick(now) -> CVSI_Status -> bus.send(timeout=1 ms) -> record -> on_tick -> sd_notify

Why a single thread with ``recv(timeout)`` rather than a reader thread or ``can.Notifier``:
the tick thread sleeps in the same ``select``/condition wait that delivers frames and feeds
each frame as it arrives, so at a deadline only the tick itself is left to do — no batch of
queued frames to feed first, no lock around the core, no GIL hand-off between threads — and
frames are fed in exactly their arrival order (``benchmarks/daemon_jitter.py`` measures the
alternative: p50 jitter ~0.7 ms under an 8,000 frames/s flood against ~25 µs).

**Clocks.**  Deadlines are absolute on :func:`time.monotonic_ns` (``t0 + k·period``, so no
drift over hours).  The *tick clock* handed to the core is that same monotonic clock,
shifted once at start-up to the wall clock (so a ``--record`` log reads like any candump
log) and quantised to 1 µs (so the log's ``%.6f`` timestamps *are* the values the core saw).
A frame is stamped on that clock when ``recv`` returns it.  The kernel's
``msg.timestamp`` is deliberately not used: it is on the wall clock, which NTP or a GPS
fix may step at any time; a step would make every input look stale (or fresh forever).
The stamp is at most one ``recv`` call late, tens of µs, against timeouts of tens of ms.

**Late ticks.**  When the loop wakes a whole period or more after a deadline (a stalled
machine), the missed deadlines are counted in ``missed_ticks`` and skipped: one tick runs
for the most recent deadline, never a burst of catch-up frames.

**Faults.**  ``recv``/``send`` raising marks the bus down; :class:`~cvsi_can.supervisor.BusSupervisor`
reopens it in the background with back-off while the loop keeps ticking: no frames arrive,
so the core's staleness makes the output ``Valid``=0 with the stale bits set, and the
status says ``bus down``.  A full TX queue drops the frame and counts it.

**Reload (SIGHUP).**  The config and its DBCs are read and the new core built in a worker
thread (:mod:`cvsi_can.reload`), bounded in time; the loop keeps broadcasting with the old
core meanwhile and swaps the new one in between two ticks, primed with the latest frame of
each input message and carrying over what the old core learnt (:func:`~cvsi_can.reload.carry_over`).

**Recording.**  ``--record`` goes through :class:`~cvsi_can.recorder.Recorder`: it never
follows a symlink nor truncates an existing file, and a failed write (a full disk) stops the
recording, never the broadcast; the status says so.

**Telling the operator.**  At start the loop logs what it listens to and what it sends, every
``status_interval`` seconds one status line, and a summary at the end, on the
``cvsi_can.daemon.status`` logger at INFO (``cvsi-can run`` shows it without ``-v``).
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from .config import Config
from .core import MonitorCore
from .daemon_status import DaemonStatus, describe, log_suspects, snapshot
from .io.candump import format_line
from .io.output_id import OutputIdWatch, watches
from .notify import Notifier
from .recorder import Recorder
from .reload import RELOAD_TIMEOUT, Reloader, ReloadResult, carry_over
from .supervisor import BusFactory, BusSupervisor, RateLimitedLog, bus_kwargs, channel_name
from .transmit import SEND_TIMEOUT, Transmitter
from .types import TickOutput

__all__ = ["SEND_TIMEOUT", "Daemon", "DaemonStatus", "bus_kwargs"]

_RateLimitedLog = RateLimitedLog  # the name tests and older callers import

log = logging.getLogger(__name__)
status_log = logging.getLogger(f"{__name__}.status")  # start, periodic and stop lines for the operator

STATUS_INTERVAL = 1.0  # s between STATUS= updates to systemd
STATUS_LOG_INTERVAL = 60.0  # s between status lines in the log (stderr / journal) by default
TickCallback = Callable[[TickOutput, bytes], None]


class Daemon:
    """The monitor on one bus.

    ``bus`` given: use it (the caller owns it; it is never shut down here, and after a fault the
    same object is retried).  Otherwise the bus is opened from ``interface``/``channel``/``bitrate``
    and the config's ``[bus]`` section (see :func:`~cvsi_can.supervisor.bus_kwargs`), or by
    ``bus_factory``.  The core's ``can_filters()`` are applied in both cases.

    ``on_tick(out, payload)`` is called after every tick, once the frame was handed to the bus
    (or dropped, or not sent because the bus is down: ``status`` tells which).
    ``reload`` returns a fresh config on SIGHUP (see :meth:`request_reload`); it runs in a
    worker thread and is abandoned after ``reload_timeout`` seconds.
    ``status_interval``: seconds between status lines in the log (0: none).
    """

    def __init__(
        self,
        config: Config,
        bus: can.BusABC | None = None,
        *,
        interface: str | None = None,
        channel: str | None = None,
        bitrate: int | None = None,
        record: str | Path | None = None,
        on_tick: TickCallback | None = None,
        bus_factory: BusFactory | None = None,
        reload: Callable[[], Config] | None = None,
        notifier: Notifier | None = None,
        reload_timeout: float = RELOAD_TIMEOUT,
        status_interval: float = STATUS_LOG_INTERVAL,
    ) -> None:
        self.config = config
        self.core = MonitorCore(config)
        self._record_path = Path(record) if record is not None else None
        self._on_tick = on_tick
        self.reloader = Reloader(reload, reload_timeout)
        self._status_interval = status_interval
        self.notifier = notifier if notifier is not None else Notifier()
        self._rl = RateLimitedLog()
        self.link = BusSupervisor(
            config,
            bus,
            self._filters,
            interface=interface,
            channel=channel,
            bitrate=bitrate,
            factory=bus_factory,
            rate_limited=self._rl,
        )

        self._stop = threading.Event()

        # the interface name written into --record logs (candump's second column)
        self.record_channel = channel or config.bus.channel or channel_name(bus) or "can"
        self.recorder: Recorder | None = None
        self.record_error = ""  # why recording stopped, once it has
        # the latest frame of each ID, to prime a reloaded core with the inputs held right now
        self._latest: dict[tuple[int, bool], tuple[int, can.Message]] = {}
        self._started = 0.0

        self._phase = "starting"  # starting | running | stopping | stopped
        self.ticks = 0
        self.missed_ticks = 0
        self.frames = 0
        self.tx = Transmitter(self.link, self._rl)  # CVSI_Status and CVSI_Diag out, counted
        self._suspects = 0  # the learner's suspect bits last reported
        self.reloads = 0
        self.reload_failures = 0
        self.last_output: TickOutput | None = None
        # frames of other nodes on our output IDs: that frame not sent while they send (io/output_id.py)
        self.out_watch, self.diag_watch = self._watches()
        self._now = 0.0  # tick clock of the latest tick, s
        # lateness of each tick behind its (first) deadline, ns, missed ones included (benchmarks read it)
        self.lateness_ns: deque[int] = deque(maxlen=200_000)
        self._ready_sent = False

    # ------------------------------------------------------------------ control (any thread)
    def stop(self) -> None:
        """Ask the loop to end; it does within one tick. Thread- and signal-handler-safe.

        (Safe in a handler because the loop thread only ever calls the event's lock-free
        ``is_set()``; it sleeps with ``time.sleep``/``recv``, never ``Event.wait``.)
        """
        self._stop.set()

    def request_reload(self) -> None:
        """Reload the config at the next tick (SIGHUP). Signal-handler-safe."""
        self.reloader.requested = True

    @property
    def rate(self) -> float:
        return self.config.loop.rate

    @property
    def state(self) -> str:
        """starting | running | bus down | stopping | stopped"""
        return "bus down" if self._phase == "running" and self.link.bus is None else self._phase

    @property
    def bus_state(self) -> str:
        return self.link.state

    @property
    def reconnects(self) -> int:
        return self.link.reconnects

    @property
    def tx_sent(self) -> int:
        return self.tx.sent

    @property
    def tx_dropped(self) -> int:
        return self.tx.dropped

    @property
    def diag_sent(self) -> int:
        return self.tx.diag_sent

    @property
    def diag_dropped(self) -> int:
        return self.tx.diag_dropped

    @property
    def status(self) -> DaemonStatus:
        return snapshot(self)

    @property
    def watches(self) -> list[OutputIdWatch]:
        """The foreign-sender watch of every frame sent: CVSI_Status, then CVSI_Diag if sent."""
        return [self.out_watch] if self.diag_watch is None else [self.out_watch, self.diag_watch]

    def _watches(self) -> tuple[OutputIdWatch, OutputIdWatch | None]:
        found = watches(self.core)
        return found[0], (found[1] if len(found) > 1 else None)

    # ------------------------------------------------------------------ bus handling
    def _filters(self) -> Any:  # python-can's CanFilter typed dicts
        # and the output IDs: another sender on one stops the transmission of that frame
        own = [
            {"can_id": w.can_id, "can_mask": 0x1FFFFFFF if w.extended else 0x7FF, "extended": w.extended}
            for w in watches(self.core)
        ]
        return [*self.core.decoder.can_filters(), *own]

    # ------------------------------------------------------------------ frames
    def _ingest(self, msg: can.Message, us: int) -> None:
        ts = us / 1e6
        data = bytes(msg.data)
        if msg.is_error_frame:
            self.link.error_frame(msg.arbitration_id, data)
        if not msg.is_error_frame:
            for w in self.watches:
                if w.matches(msg.arbitration_id, msg.is_extended_id) and not w.heard(ts, data):
                    return  # our own frame echoed (receive_own_messages): recorded once, at its tick
        self.frames += 1
        self._latest[msg.arbitration_id, msg.is_extended_id] = (us, msg)
        self.core.feed(
            ts,
            msg.arbitration_id,
            data,
            is_extended_id=msg.is_extended_id,
            is_error_frame=msg.is_error_frame,
            is_remote_frame=msg.is_remote_frame,
        )
        rec = self.recorder
        if rec is not None:
            rec.write(
                format_line(
                    None,
                    self.record_channel,
                    msg.arbitration_id,
                    data,
                    is_extended_id=msg.is_extended_id,
                    is_error_frame=msg.is_error_frame,
                    is_remote_frame=msg.is_remote_frame,
                    dlc=msg.dlc if msg.is_remote_frame else None,
                    timestamp_us=us,
                )
            )

    # ------------------------------------------------------------------ clock
    def _start_clock(self) -> None:
        self._mono0 = time.monotonic_ns()
        self._wall0_us = time.time_ns() // 1000

    def _stamp(self, mono_ns: int) -> int:
        """Tick-clock microseconds of a monotonic instant: wall-clock origin, monotonic rate.

        Seconds are ``us / 1e6``: the same float a candump parser makes of the ``%d.%06d`` text.
        """
        return self._wall0_us + (mono_ns - self._mono0) // 1000

    # ------------------------------------------------------------------ reload
    def _reloading(self) -> None:
        self.notifier.reloading()

    def _finish_reload(self, result: ReloadResult) -> bool:
        """Swap in the new config and core at this tick boundary; on any error keep the old ones."""
        new, core = result.config, result.core
        if new is None or core is None:
            self.reload_failures += 1
            log.error("config reload failed, keeping the previous config: %s", result.error)
            self.notifier.ready(f"reload failed, previous config kept: {result.error}")
            return False
        if new.bus != self.config.bus:
            log.warning("config reload: [bus] changes take effect on restart")
        # the inputs held right now, as the old core holds them: the new core must not start stale
        ids = core.decoder.frame_ids
        for us, msg in sorted(self._latest.values(), key=lambda item: item[0]):
            if msg.arbitration_id in ids and not msg.is_error_frame:
                core.feed(us / 1e6, msg.arbitration_id, bytes(msg.data), is_extended_id=msg.is_extended_id)
        kept = carry_over(self.core, core)
        self.config, self.core = new, core
        status_w, diag_w = self._watches()  # the foreign senders seen so far still count
        self.out_watch = status_w.adopt(self.out_watch)
        self.diag_watch = diag_w.adopt(self.diag_watch) if diag_w is not None else None
        self.link.refilter()
        self.reloads += 1
        files = ", ".join(new.files) or "defaults"
        log.warning(
            "config reloaded from %s (profile %s, %g Hz) in %.2f s; kept: %s",
            files,
            new.profile,
            new.loop.rate,
            result.seconds,
            kept,
        )
        self.notifier.ready(self.status.summary())
        return True

    # ------------------------------------------------------------------ the loop
    def _suspects_changed(self, bits: int) -> None:
        """A profile-suspect bit rose or cleared: tell the operator (daemon_status.log_suspects)."""
        log_suspects(self._suspects, bits)
        self._suspects = bits

    def _receive_until(self, deadline_ns: int) -> None:
        mono = time.monotonic_ns
        while not self._stop.is_set():
            remaining = (deadline_ns - mono()) / 1e9
            if remaining <= 0:
                return
            bus = self.link.bus
            if bus is None:
                time.sleep(remaining)  # at most one period; see stop()
                return
            try:
                msg = bus.recv(timeout=remaining)
            except (can.CanError, OSError) as exc:
                self.link.fault("receive", exc)
                continue
            if msg is not None:
                self._ingest(msg, self._stamp(mono()))

    def run(self, stop_event: threading.Event | None = None) -> int:
        """Run until :meth:`stop` (or ``stop_event``); returns the exit code (0 clean, 2 unusable set-up).

        Raises :class:`~cvsi_can.recorder.RecordError` when ``record`` cannot be opened.
        """
        if stop_event is not None:
            self._stop = stop_event
        if self._record_path is not None:
            self.recorder = Recorder.open(self._record_path)
        try:
            self.link.start()
        except (can.CanInterfaceNotImplementedError, ValueError, TypeError, ImportError) as exc:
            log.error("cannot use the CAN interface: %s", exc)
            self._phase = "stopped"
            self._close_recorder()
            return 2
        if self.record_channel == "can":  # channel chosen by python-can's own config
            self.record_channel = channel_name(self.link.bus) or "can"
        self._started = time.monotonic()
        for line in self.describe():
            status_log.info("%s", line)
        # everything built so far lives for the whole run: keep the collector from re-scanning it
        gc.collect()
        gc.freeze()
        try:
            self._loop()
        finally:
            self._phase = "stopping"
            self.notifier.stopping(self.status.summary())
            self.link.shutdown()
            self._close_recorder()
            self.notifier.close()
            gc.unfreeze()
            self._phase = "stopped"
            status_log.info("stopped after %.1f s: %s", time.monotonic() - self._started, self.status.summary())
        return 0

    def describe(self) -> list[str]:
        """What the monitor listens to and what it sends, as the start-up log lines say it."""
        return describe(self)

    def _close_recorder(self) -> None:
        rec, self.recorder = self.recorder, None
        if rec is not None:
            rec.close()
            if rec.error and not self.record_error:
                self.record_error = rec.error
                log.error("%s", rec.error)

    def _check_recorder(self) -> None:
        rec = self.recorder
        if rec is not None and rec.error:
            # a full disk must cost the recording, never the broadcast
            self.recorder = None
            self.record_error = rec.error
            log.error("%s; still broadcasting", rec.error)
            self.notifier.status(self.status.summary())

    def _loop(self) -> None:
        self._start_clock()
        period = round(1e9 / self.rate)
        t0 = self._mono0 + period
        k = 0
        self._phase = "running"
        watchdog = self.notifier.watchdog
        ping_every = int(watchdog * 1e9 / 4) if watchdog else 0
        next_ping = 0
        next_status = 0
        log_every = int(self._status_interval * 1e9)
        next_log = self._mono0 + log_every
        mono = time.monotonic_ns
        while not self._stop.is_set():
            deadline = t0 + k * period
            self._receive_until(deadline)
            if self._stop.is_set():
                break
            now = mono()
            late = now - deadline
            self.lateness_ns.append(late)
            if late >= period:
                # the deadlines already passed are skipped, not made up: one tick, for the latest
                skipped = late // period
                self.missed_ticks += skipped
                k += skipped
                self._rl("late", logging.WARNING, "loop %.1f ms late: %d ticks skipped", late / 1e6, skipped)
            us = self._stamp(now)
            core = self.core
            out, payload = core.tick(us / 1e6)
            self.last_output = out
            self.ticks += 1
            link = self.link
            was_up = link.bus is not None
            self._now = us / 1e6
            if self.config.output.enabled:
                # another node sends on an output ID: not one frame more there (status says so);
                # each frame on its own, the other one goes on
                if self.out_watch.allow(self._now):
                    self.tx.send(payload, core.encoder, self.out_watch)
                diag_payload = core.diag.payload
                if diag_payload is not None:
                    dw = self.diag_watch
                    if dw is None:
                        self.tx.send_diag(diag_payload, core.diag)
                    elif dw.allow(self._now):
                        dw.sent(diag_payload)  # (before the send: its echo comes back after it)
                        self.tx.send_diag(diag_payload, core.diag)
            rec = self.recorder
            if rec is not None:
                rec.write(
                    format_line(
                        None,
                        self.record_channel,
                        core.encoder.can_id,
                        payload,
                        is_extended_id=core.encoder.is_extended_id,
                        timestamp_us=us,
                    )
                )
                if core.diag.payload is not None:  # what replay -o writes for this tick too
                    rec.write(
                        format_line(
                            None,
                            self.record_channel,
                            core.diag.can_id,
                            core.diag.payload,
                            is_extended_id=core.diag.is_extended_id,
                            timestamp_us=us,
                        )
                    )
            if self._on_tick is not None:
                self._on_tick(out, payload)
            suspects = core.diag.state.suspects
            if suspects != self._suspects:  # a profile-suspect bit rose or cleared: tell the operator
                self._suspects_changed(suspects)
            k += 1
            # systemd: READY after the first tick that went out on an open bus; the watchdog is
            # fed from here so that a loop that stops ticking is killed and restarted
            if not self._ready_sent and was_up and link.bus is not None:
                self._ready_sent = True
                self.notifier.ready(self.status.summary())
            if ping_every and now >= next_ping:
                self.notifier.ping()
                next_ping = now + ping_every
            if now >= next_status:
                if rec is not None:
                    rec.flush()
                    if rec.error:
                        self._check_recorder()
                if self.notifier.enabled:
                    self.notifier.status(self.status.summary())
                next_status = now + int(STATUS_INTERVAL * 1e9)
            elif rec is not None and rec.error:
                self._check_recorder()
            if log_every and now >= next_log:
                status_log.info("%s", self.status.summary())
                next_log += log_every * max(1, (now - next_log) // log_every + 1)
            if link.bus is None:
                link.service()
            if self.reloader.busy:
                old_rate = self.rate
                result = self.reloader.poll(time.monotonic(), self._reloading)
                # swapped here, between two ticks: the next tick is the new core's first
                if result is not None and self._finish_reload(result) and self.rate != old_rate:
                    period = round(1e9 / self.rate)
                    t0, k = mono() + period, 0
