"""The real-time daemon in-process on python-can's `virtual` bus, plus `cvsi-can run` as a process.

The car is played by a sender thread that encodes the default vehicle's input frames with the
DBC (cantools) and protects them with CRC/counter (docs/method.md §7), at their DBC cycle times.  The
broadcast CVSI_Status frames are decoded with cantools too, independently of our Encoder.
Expected classes come from the single-track model's steady state (docs/method.md §4, Eq. 9), not
from the code under test.
"""

from __future__ import annotations

import dataclasses
import errno
import itertools
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from can.interfaces.virtual import VirtualBus

from cvsi_can.cli import main as cli_main
from cvsi_can.config import Config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.daemon import Daemon, bus_kwargs
from cvsi_can.io.candump import parse_line
from cvsi_can.notify import Notifier
from cvsi_can.types import TickOutput

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
DB: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
STATUS = DB.get_message_by_name("CVSI_Status")
ESP = DB.get_message_by_name("ESP_Sensors")

# Paper Table 1 vehicle (docs/method.md §3): vch = 25 m/s
I_ST, L, VCH2, TRACK = 13.5, 2.73, 624.96, 1.50


def steady_turn(v: float, steering_wheel_angle_deg: float) -> dict[str, float]:
    """Bus values of a steady circular drive (docs/method.md §4, Eq. 9): yaw rate and lateral acceleration."""
    delta = math.radians(steering_wheel_angle_deg)
    yaw_rate = (v / (I_ST * L)) / (1.0 + v * v / VCH2) * delta
    return {"v": v, "swa": steering_wheel_angle_deg, "yaw": math.degrees(yaw_rate), "ay": v * yaw_rate}


@dataclass
class Car:
    """Sends SteeringWheel and ESP_Sensors every 10 ms, WheelSpeeds every 20 ms (the DBC's cycle times)."""

    channel: str
    state: dict[str, float] = field(default_factory=lambda: steady_turn(20.0, 0.0))
    silent: set[str] = field(default_factory=set)
    sent: int = 0

    def __post_init__(self) -> None:
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.counters: dict[str, int] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def frame(self, name: str, **signals: float) -> can.Message:
        msg = DB.get_message_by_name(name)
        c = self.counters.get(name, 0)
        self.counters[name] = (c + 1) & 0xF
        data = bytearray(msg.encode({"CRC": 0, "Counter": c, **signals}))
        data[0] = e2e_crc(msg.frame_id, data)
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=bytes(data))

    def _frames(self, k: int) -> list[can.Message]:
        s = self.state
        kmh = s["v"] * 3.6
        # the outer wheels run faster by yaw_rate * track / 2 (left turn: right side outer)
        dv = math.radians(s["yaw"]) * TRACK / 2 * 3.6
        out = []
        if "SteeringWheel" not in self.silent:
            out.append(self.frame("SteeringWheel", SteeringWheelAngle=s["swa"], SteeringWheelSpeed=0.0))
        if "ESP_Sensors" not in self.silent:
            out.append(self.frame("ESP_Sensors", YawRate=s["yaw"], LateralAccel=s["ay"], LongitudinalAccel=0.0))
        if k % 2 == 0 and "WheelSpeeds" not in self.silent:
            out.append(
                self.frame(
                    "WheelSpeeds",
                    WheelSpeedFL=kmh - dv,
                    WheelSpeedFR=kmh + dv,
                    WheelSpeedRL=kmh - dv,
                    WheelSpeedRR=kmh + dv,
                )
            )
        return out

    def _run(self) -> None:
        t = time.monotonic()
        k = 0
        while not self.stop.is_set():
            for m in self._frames(k):
                self.bus.send(m)
                self.sent += 1
            k += 1
            t += 0.010
            delay = t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                t = time.monotonic()

    def __enter__(self) -> Car:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


@dataclass
class Tick:
    phase: str
    out: TickOutput
    payload: bytes

    @property
    def signals(self) -> dict[str, Any]:
        decoded: dict[str, Any] = STATUS.decode(self.payload, decode_choices=False, scaling=True)
        return decoded


class Running:
    """A Daemon on a thread; collects every tick tagged with the test's current phase."""

    def __init__(
        self,
        daemon_factory: Callable[[Callable[[TickOutput, bytes], None]], Daemon],
        hook: Callable[[TickOutput, bytes], None] | None = None,
    ) -> None:
        self.hook = hook
        self.phase = "start"
        self.ticks: list[Tick] = []
        self.daemon = daemon_factory(self._on_tick)
        self.code: int | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_tick(self, out: TickOutput, payload: bytes) -> None:
        self.ticks.append(Tick(self.phase, out, payload))
        if self.hook is not None:
            self.hook(out, payload)

    def _run(self) -> None:
        self.code = self.daemon.run()

    def wait_ticks(self, n: int, timeout: float = 30.0) -> None:
        """Let ``n`` more ticks pass (bounded by a generous timeout, never asserted on)."""
        target = len(self.ticks) + n
        end = time.monotonic() + timeout
        while len(self.ticks) < target and time.monotonic() < end:
            time.sleep(0.005)
        assert len(self.ticks) >= target, "the loop stopped ticking"

    def of(self, phase: str) -> list[Tick]:
        return [t for t in self.ticks if t.phase == phase]

    def __enter__(self) -> Running:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.daemon.stop()
        self.thread.join(10)
        assert not self.thread.is_alive()


def check_frame(t: Tick) -> dict[str, Any]:
    assert len(t.payload) == 8
    assert t.payload[0] == e2e_crc(STATUS.frame_id, t.payload)
    return t.signals


# ---------------------------------------------------------------------------------------- classes
def test_steady_turns_and_straight_run_give_the_right_classes(
    config: Config, config_file: Path, channel: str, tmp_path: Path
) -> None:
    """Left and right turns at 20 m/s on the Table 1 car (q = v²/vch² = 0.64): understeer (1); straight: 0."""
    record = tmp_path / "run.log"
    with (
        Car(channel) as car,
        Running(lambda cb: Daemon(config, interface="virtual", channel=channel, record=record, on_tick=cb)) as r,
    ):
        for phase, state in (
            ("straight", steady_turn(20.0, 0.0)),
            ("left", steady_turn(20.0, 30.0)),
            ("right", steady_turn(20.0, -30.0)),
        ):
            car.state = state
            r.phase = phase
            r.wait_ticks(250)  # 2.5 s: far beyond the 2 Hz conditioning filter and any dwell
    assert r.code == 0
    for phase, expected in (("straight", 0), ("left", 1), ("right", 1)):
        tail = r.of(phase)[-40:]
        sigs = [check_frame(t) for t in tail]
        assert all(s["Valid"] == 1 for s in sigs), (phase, [t.out for t in tail[-3:]])
        assert {s["CVSI"] for s in sigs} == {expected}, phase
        assert all(abs(s["VehicleSpeed"] - 20.0) < 0.5 for s in sigs), phase
        if phase != "straight":
            # measured vch (Eq. 12) of the steady state: 25 m/s
            assert all(20.0 < s["CharVelocity"] < 30.0 for s in sigs), (phase, sigs[-1])
    # counter: +1 per frame, wraps 15 -> 0
    counters = [t.payload[1] & 0x0F for t in r.ticks]
    assert all((b - a) & 0xF == 1 for a, b in itertools.pairwise(counters))
    status = r.daemon.status
    assert status.ticks == len(r.ticks) and status.tx_sent == status.ticks
    assert status.frames > 0 and status.bus_errors == 0
    assert_record_replays_byte_for_byte(config, record)
    # and `cvsi-can replay --ticks-from-log` on the recording gives the live frames back
    again = tmp_path / "again.log"
    argv = ["replay", str(record), "--ticks-from-log", "-o", str(again), "--config", str(config_file), "--no-progress"]
    assert cli_main(argv) == 0
    replayed = [f for f in (parse_line(line) for line in again.read_text().splitlines()) if f is not None]
    assert [f.data for f in replayed if f.arbitration_id != 0x3E1] == [t.payload for t in r.ticks]
    # CVSI_Diag (every 10th tick, docs/online-learning.md): the replay's are the ones the daemon sent
    recorded = [f for f in (parse_line(x) for x in record.read_text().splitlines()) if f is not None]
    diag = [f.data for f in recorded if f.arbitration_id == 0x3E1]
    assert len(diag) == (len(r.ticks) + 9) // 10 and [f.data for f in replayed if f.arbitration_id == 0x3E1] == diag


def assert_record_replays_byte_for_byte(config: Config, record: Path) -> None:
    """--record holds exactly what was fed and produced: a fresh core reproduces every frame.

    Read with the project's candump parser, as `cvsi-can replay` reads it.
    """
    core = MonitorCore(config)
    ticks = 0
    last_ts = -math.inf
    for line in record.read_text().splitlines():
        frame = parse_line(line)
        assert frame is not None
        ts = frame.timestamp
        assert ts >= last_ts  # the log is in the order things happened
        last_ts = ts
        if frame.arbitration_id == core.encoder.can_id:
            _out, payload = core.tick(ts)
            assert payload == frame.data, f"tick {ticks}: {line}"
            ticks += 1
        else:
            core.feed(ts, frame.arbitration_id, frame.data, is_extended_id=frame.is_extended_id)
    assert ticks > 100


def test_run_with_a_stop_event_and_the_status_snapshot(config: Config, channel: str) -> None:
    """The contract the bench uses: run(stop_event) -> exit code, status, on_tick per tick."""
    stop = threading.Event()
    outs: list[TickOutput] = []
    codes: list[int] = []
    daemon = Daemon(config, interface="virtual", channel=channel, on_tick=lambda o, p: outs.append(o))
    th = threading.Thread(target=lambda: codes.append(daemon.run(stop)))
    th.start()
    end = time.monotonic() + 30
    while len(outs) < 5 and time.monotonic() < end:
        time.sleep(0.005)
    running = daemon.status
    stop.set()
    th.join(10)
    assert codes == [0]
    assert running.state == "running" and running.bus_state == "up" and running.rate == 100.0
    s = daemon.status
    assert s.state == "stopped" and s.ticks == len(outs) >= 5
    # no car on the bus: every input stale, nothing valid
    assert not s.valid and s.cvsi == "n/a"
    assert set(s.inputs.values()) == {"stale"}
    assert all(not o.valid for o in outs)


# -------------------------------------------------------------------------------------- staleness
def test_a_silent_sensor_invalidates_the_output_within_one_tick_and_recovers(
    config: Config, channel: str, tmp_path: Path
) -> None:
    record = tmp_path / "stale.log"
    with (
        Car(channel, state=steady_turn(20.0, 30.0)) as car,
        Running(lambda cb: Daemon(config, interface="virtual", channel=channel, record=record, on_tick=cb)) as r,
    ):
        r.phase = "before"
        r.wait_ticks(200)
        car.silent.add("ESP_Sensors")
        r.phase = "silent"
        r.wait_ticks(60)
        car.silent.clear()
        r.phase = "back"
        r.wait_ticks(250)
    assert all(check_frame(t)["Valid"] == 1 for t in r.of("before")[-20:])

    # the last yaw-rate frame fed before the gap, on the tick clock (from the record)
    esp_times = []
    for line in record.read_text().splitlines():
        ts_s, _chan, frame = line.split()
        if frame.startswith(f"{ESP.frame_id:03X}#"):
            esp_times.append(float(ts_s.strip("()")))
    silent = r.of("silent")
    gap_start = silent[0].out.time
    last_esp = max(t for t in esp_times if t <= gap_start)
    resumed = min(t for t in esp_times if t > gap_start)
    timeout = config.loop.stale_factor * 0.010  # x the DBC's 10 ms cycle time of ESP_Sensors
    overdue = [t for t in r.ticks if last_esp + timeout < t.out.time < resumed]
    assert overdue, "no tick fell in the timeout window"
    for t in overdue:  # every tick after the timeout: Valid=0, yaw rate stale
        s = check_frame(t)
        assert s["Valid"] == 0 and s["StaleYawRate"] == 1, (t.out.time - last_esp, s)
        assert t.payload[2] & 0x0F == 15  # CVSI raw SNA
    # and not before its time: ticks between the last frame and the timeout still hold the input
    in_time = [t for t in r.ticks if last_esp <= t.out.time < last_esp + timeout - 0.001]
    assert in_time
    assert all(check_frame(t)["StaleYawRate"] == 0 for t in in_time)
    # recovers by itself
    tail = [check_frame(t) for t in r.of("back")[-20:]]
    assert all(s["Valid"] == 1 and s["StaleYawRate"] == 0 and s["CVSI"] == 1 for s in tail)


# ----------------------------------------------------------------------------------- kernel filter
def test_bus_gets_the_profiles_filters_and_explicit_settings_only(config: Config) -> None:
    core = MonitorCore(config)
    filters = core.decoder.can_filters()
    assert {f["can_id"] for f in filters} == {0xC2, 0x130, 0x1A0}
    kw = bus_kwargs(config, interface="virtual", channel="x", can_filters=filters)
    assert kw == {"interface": "virtual", "channel": "x", "can_filters": filters}
    # nothing given: python-can's own config (CAN_INTERFACE, ~/.canrc) decides
    assert bus_kwargs(config) == {}
    cfg = config.replace(bus=dataclasses.replace(config.bus, interface="socketcan", channel="can1", bitrate=500_000))
    assert bus_kwargs(cfg, channel="can0") == {"interface": "socketcan", "channel": "can0", "bitrate": 500_000}


def test_python_can_environment_config_still_applies(config: Config, monkeypatch: pytest.MonkeyPatch) -> None:
    chan = f"env-{uuid.uuid4().hex[:8]}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", chan)
    with Running(lambda cb: Daemon(config, on_tick=cb)) as r:
        r.wait_ticks(3)
        assert r.daemon.link.bus is not None
        assert r.daemon.link.bus.channel_info == f"Virtual bus channel {chan}"


def test_frames_outside_the_profile_are_not_fed(config: Config, channel: str) -> None:
    with Running(lambda cb: Daemon(config, interface="virtual", channel=channel, on_tick=cb)) as r:
        tx = can.Bus(interface="virtual", channel=channel)
        try:
            for _ in range(50):
                tx.send(can.Message(arbitration_id=0x123, data=b"\0" * 8, is_extended_id=False))
            r.wait_ticks(10)
        finally:
            tx.shutdown()
    assert r.daemon.frames == 0


# ------------------------------------------------------------------------------------------ faults
class FlakyBus(VirtualBus):
    """A virtual bus that fails on demand, like an interface going down, or with a full TX queue."""

    down = threading.Event()
    tx_full = threading.Event()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.down.is_set():
            raise can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)
        return super().recv(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.tx_full.is_set():
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        super().send(msg, timeout)

    def _matches_filters(self, msg: can.Message) -> bool:
        # SocketCAN delivers error frames whatever the ID filters say (CAN_RAW_ERR_FILTER)
        return bool(msg.is_error_frame) or bool(super()._matches_filters(msg))


def test_a_failing_bus_is_reconnected_with_backoff(config: Config, channel: str) -> None:
    opens: list[float] = []

    class Flaky(FlakyBus):
        down = threading.Event()
        tx_full = threading.Event()

    def factory() -> can.BusABC:
        opens.append(time.monotonic())
        if Flaky.down.is_set():
            raise OSError(errno.ENODEV, "No such device")
        return Flaky(channel=channel)

    with (
        Car(channel, state=steady_turn(20.0, 30.0)),
        Running(lambda cb: Daemon(config, bus_factory=factory, on_tick=cb)) as r,
    ):
        r.phase = "up"
        r.wait_ticks(150)
        Flaky.down.set()
        r.phase = "down"
        r.wait_ticks(100)  # 1 s down: the loop keeps ticking
        down_status = r.daemon.status
        Flaky.down.clear()
        r.phase = "back"
        deadline = time.monotonic() + 30
        while r.daemon.reconnects == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        r.wait_ticks(200)
    assert down_status.bus_state == "down" and down_status.state == "bus down"
    assert "bus down" in down_status.summary()
    status = r.daemon.status
    assert status.bus_errors >= 1 and status.reconnects >= 1
    assert status.state == "stopped"
    # back-off, not a busy loop: each reopen waits at least the back-off, which doubles from
    # 0.1 s to 5 s (lower bounds: a loaded machine only makes the gaps longer)
    assert len(opens) >= 3, opens  # the first open, at least one failed reopen, the good one
    gaps = [b - a for a, b in itertools.pairwise(opens)]
    for i, gap in enumerate(gaps):
        assert gap >= min(0.1 * 2**i, 5.0) - 0.002, (i, gaps)
    # while down: ticks went on, output invalid with the inputs stale
    down = r.of("down")
    assert len(down) >= 100
    late_down = [check_frame(t) for t in down[-20:]]
    assert all(s["Valid"] == 0 and s["StaleYawRate"] == 1 and s["StaleSteeringWheelAngle"] == 1 for s in late_down)
    assert all(s["Valid"] == 1 and s["CVSI"] == 1 for s in (check_frame(t) for t in r.of("back")[-20:]))


def test_full_tx_queue_drops_and_counts_without_blocking(config: Config, channel: str) -> None:
    class Full(FlakyBus):
        down = threading.Event()
        tx_full = threading.Event()

    bus = Full(channel=channel)
    try:
        with Running(lambda cb: Daemon(config, bus, on_tick=cb)) as r:
            r.wait_ticks(10)
            Full.tx_full.set()
            r.wait_ticks(30)
            Full.tx_full.clear()
            r.wait_ticks(10)
        s = r.daemon.status
        assert s.tx_dropped >= 30
        assert s.bus_errors == 0 and s.reconnects == 0  # a full queue is not a broken bus
        assert s.tx_sent + s.tx_dropped == s.ticks
    finally:
        bus.shutdown()


def test_error_frames_are_counted_and_bus_state_tracked(config: Config, channel: str) -> None:
    class Err(FlakyBus):
        down = threading.Event()
        tx_full = threading.Event()

    bus = Err(channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        with Running(lambda cb: Daemon(config, bus, on_tick=cb)) as r:
            r.wait_ticks(3)
            # CAN_ERR_CRTL with "RX/TX passive" in data[1] (linux/can/error.h)
            for _ in range(3):
                tx.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x30, 0, 0, 0, 0, 0, 0])))
            r.wait_ticks(5)
            passive = r.daemon.status
            tx.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))  # bus-off
            r.wait_ticks(5)
            off = r.daemon.status
        assert passive.error_frames == 3 and passive.bus_state == "error-passive"
        assert off.error_frames == 4 and off.bus_state == "bus-off"
    finally:
        tx.shutdown()
        bus.shutdown()


def _until(cond: Callable[[], bool], timeout: float = 60.0) -> None:
    """Poll ``cond`` (the timeout only detects a hang)."""
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "never happened"
        time.sleep(0.005)


def test_reload_keeps_the_old_config_when_the_new_one_is_bad(config: Config, channel: str) -> None:
    fast = config.replace(loop=dataclasses.replace(config.loop, rate=200.0))
    supply: list[Config | Exception] = [ValueError("signals.yaw_rate.unit: got 'furlongs'"), fast]

    def reload() -> Config:
        item = supply.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    with Running(lambda cb: Daemon(config, interface="virtual", channel=channel, on_tick=cb, reload=reload)) as r:
        r.wait_ticks(5)
        core0 = r.daemon.core
        r.daemon.request_reload()
        _until(lambda: r.daemon.reload_failures == 1)  # the reload runs beside the loop
        assert r.daemon.core is core0 and r.daemon.config is config
        r.daemon.request_reload()
        _until(lambda: r.daemon.reloads == 1)
        assert r.daemon.config is fast and r.daemon.rate == 200.0 and r.daemon.reload_failures == 1


# --------------------------------------------------------------------------------------- sd_notify
@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "n.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(30.0)
    yield sock, path
    sock.close()


class Listener:
    """The service manager's side of NOTIFY_SOCKET: reads every datagram as it comes (as systemd does)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.messages: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except TimeoutError:
                continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def _drain(sock: socket.socket) -> list[str]:
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(30.0)
    return out


class CountingNotifier(Notifier):
    """Counts the watchdog pings asked for, whichever thread asks."""

    pings = 0

    def ping(self) -> bool:
        self.pings += 1
        return super().ping()


def test_ready_watchdog_status_stopping(config: Config, channel: str, tmp_path: Path) -> None:
    listener = Listener(tmp_path / "n.sock")
    pings_during_stall: list[int] = []
    pings_at: list[tuple[float, int]] = []  # (tick time, pings before this tick's own) per tick
    stall = threading.Event()
    STALL = 0.3  # s: 12 watchdog periods of 25 ms

    def on_tick(out: TickOutput, payload: bytes) -> None:
        pings_at.append((out.time, notifier.pings))
        if stall.is_set():  # the loop itself hangs here, as a stuck loop would
            stall.clear()
            n0 = notifier.pings
            time.sleep(STALL)
            pings_during_stall.append(notifier.pings - n0)

    # 100 ms watchdog: pings every 25 ms of ticking
    notifier = CountingNotifier({"NOTIFY_SOCKET": listener.path, "WATCHDOG_USEC": "100000"})
    try:
        with (
            Car(channel, state=steady_turn(20.0, 30.0)),
            Running(
                lambda cb: Daemon(config, interface="virtual", channel=channel, on_tick=cb, notifier=notifier), on_tick
            ) as r,
        ):
            r.wait_ticks(150)
            stall.set()
            r.wait_ticks(20)
        time.sleep(0.2)
    finally:
        listener.close()
    msgs = listener.messages
    assert pings_during_stall == [0]  # nothing pings the watchdog while the loop is stuck
    # and the stall was counted, not made up: it lasted at least STALL, i.e. 29 whole periods
    assert r.daemon.missed_ticks >= 29
    # while the loop ticks it pings at least once per 25 ms of its own tick clock: from any
    # tick, the tick after the first one more than 25 ms later has seen a ping more
    times = [t for t, _ in pings_at]
    for i, (t, n) in enumerate(pings_at):
        j = next((k for k in range(i, len(times)) if times[k] > t + 0.025 + 1e-6), None)
        if j is None or j + 1 >= len(pings_at):
            break
        assert pings_at[j + 1][1] > n, (i, j, pings_at[i : j + 2])
    ready = [m for m in msgs if m.startswith("READY=1")]
    assert len(ready) == 1
    assert "WATCHDOG=1" in msgs
    assert any(m.startswith("STATUS=") for m in msgs)
    assert msgs[-1].startswith("STOPPING=1\nSTATUS=stopping; CVSI understeer; inputs ok;"), msgs[-1]


# ------------------------------------------------------------------------------- the real process
def _env(notify: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CAN_", "NOTIFY_", "WATCHDOG_"))}
    env["NOTIFY_SOCKET"] = notify
    return env


def _wait_for(sock: socket.socket, prefix: str) -> list[str]:
    seen = []
    while True:
        m = sock.recv(4096).decode()  # socket timeout: 30 s
        seen.append(m)
        if m.startswith(prefix):
            return seen


def _cvsi_can() -> list[str]:
    return [sys.executable, "-m", "cvsi_can"]


def test_sigterm_stops_the_process_cleanly(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    proc = subprocess.Popen(
        [*_cvsi_can(), "run", "-i", "virtual", "-c", "x"], env=_env(path), stderr=subprocess.PIPE, text=True
    )
    try:
        _wait_for(sock, "READY=1")
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)  # detects a hang; how fast: benchmarks/daemon_jitter.py
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert code == 0, err
    assert any(m.startswith("STOPPING=1") for m in _drain(sock))


def _replace_file(path: Path, text: str) -> None:
    """Write as an editor does (a new file renamed over the old): a reload never sees half a file."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def test_sighup_reloads_and_survives_a_bad_config(tmp_path: Path, notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    cfg = tmp_path / "c.toml"
    cfg.write_text("[loop]\nrate = 100.0\n")
    proc = subprocess.Popen(
        [*_cvsi_can(), "run", "-i", "virtual", "-c", "x", "--config", str(cfg)],
        env=_env(path),
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(sock, "READY=1")
        _replace_file(cfg, "[loop]\nrate = 5000.0\n")  # out of range
        proc.send_signal(signal.SIGHUP)
        seen = _wait_for(sock, "READY=1")
        assert any(m.startswith("RELOADING=1") for m in seen)
        assert "previous config kept" in seen[-1]
        _replace_file(cfg, "[loop]\nrate = 50.0\n")
        proc.send_signal(signal.SIGHUP)
        seen = _wait_for(sock, "READY=1")
        assert "previous config kept" not in seen[-1]
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert code == 0, err
    assert "loop.rate" in err and "keeping the previous config" in err
    assert "config reloaded" in err and "50 Hz" in err


def test_unknown_interface_exits_2() -> None:
    res = subprocess.run(
        [*_cvsi_can(), "run", "-i", "no-such-interface", "-c", "x"],
        capture_output=True,
        text=True,
        timeout=60,
        env=_env("/nonexistent"),
    )
    assert res.returncode == 2
    assert "no-such-interface" in res.stderr


def test_repeated_faults_are_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    from cvsi_can.daemon import _RateLimitedLog

    rl = _RateLimitedLog(interval=3600.0)
    with caplog.at_level(logging.WARNING, logger="cvsi_can.daemon"):
        for i in range(5):
            rl("bus", logging.WARNING, "bus receive failed: %d", i)
        rl("tx-full", logging.WARNING, "TX queue full")  # another kind has its own budget
        rl._last["bus"] -= 7200.0  # the interval has passed
        rl("bus", logging.WARNING, "bus receive failed: %d", 5)
    assert [r.getMessage() for r in caplog.records] == [
        "bus receive failed: 0",
        "TX queue full",
        "bus receive failed: 5 (4 similar suppressed)",
    ]


# --------------------------------------------------------------- what the daemon tells the operator
def test_run_says_what_it_listens_to_and_sends_without_v(notify_socket: tuple[socket.socket, str]) -> None:
    """Start, a status line every --status-interval of the loop's clock, and a summary at the end."""
    sock, path = notify_socket
    chan = f"say-{uuid.uuid4().hex[:8]}"
    proc = subprocess.Popen(
        [*_cvsi_can(), "run", "-i", "virtual", "-c", chan, "--status-interval", "0.3"],
        env=_env(path),
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(sock, "READY=1")
        for _ in range(2):  # STATUS= once a second of the loop: >= 1 s, i.e. >= 3 status lines due
            _wait_for(sock, "STATUS=")
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert code == 0, err
    lines = err.splitlines()
    profile = ROOT / "cvsi_can" / "profiles" / "default.toml"
    assert lines[0] == (
        f"INFO cvsi_can.daemon.status: listening on virtual {chan} for 0x0C2, 0x130, 0x1A0 "
        f"(ESP_Sensors, SteeringWheel, WheelSpeeds); profile default ({profile})"
    ), lines[0]
    assert lines[1] == "INFO cvsi_can.daemon.status: sending CVSI_Status 0x3E0 every 10 ms (100 Hz)"
    periodic = [ln for ln in lines if ln.startswith("INFO cvsi_can.daemon.status: running; CVSI n/a; inputs ")]
    assert len(periodic) >= 2, err
    ticks = [int(ln.split("ticks ")[1].split()[0]) for ln in periodic]
    assert ticks == sorted(ticks) and ticks[0] > 0
    assert lines[-1].startswith("INFO cvsi_can.daemon.status: stopped after ") and " s: stopped; CVSI n/a;" in lines[-1]


def test_v_is_taken_before_and_after_the_subcommand() -> None:
    from cvsi_can.cli import build_parser

    parser = build_parser()
    for argv, count in ((["-v", "run"], 1), (["run", "-v"], 1), (["-v", "run", "-v"], 2), (["replay", "-vv", "x"], 2)):
        args = parser.parse_args(argv)
        assert args.verbose + args.verbose_after == count, argv
    res = subprocess.run([*_cvsi_can(), "model", "-v"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


# ------------------------------------------------------------- the live path across processes, no vcan
UDP_GROUP = "239.74.163.2"  # python-can's IPv4 default group for udp_multicast


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_run_and_monitor_see_each_other_over_udp_multicast(tmp_path: Path) -> None:
    """A simulated drive played by python-can's own player process, `cvsi-can run` and
    `cvsi-can monitor` in two more: CVSI_Status goes from one process to the others."""
    port = _free_udp_port()  # its own port: the group alone does not separate parallel runs on Linux
    env = _env("/nonexistent") | {"CAN_CONFIG": json.dumps({"port": port, "hop_limit": 0})}
    drive = tmp_path / "slalom.log"
    assert cli_main(["simulate", "--scenario", "slalom", "--duration", "30", "-o", str(drive)]) == 0
    listener = can.Bus(interface="udp_multicast", channel=UDP_GROUP, port=port, hop_limit=0)
    procs: list[subprocess.Popen[str]] = []
    try:
        procs.append(
            subprocess.Popen(
                [*_cvsi_can(), "run", "-i", "udp_multicast", "-c", UDP_GROUP],
                env=env,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "can.player", "-i", "udp_multicast", "-c", UDP_GROUP, str(drive)],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
        valid: list[dict[str, Any]] = []
        end = time.monotonic() + 90  # detects a silent bus only
        while len(valid) < 200 and time.monotonic() < end:
            msg = listener.recv(0.5)
            if msg is None or msg.arbitration_id != STATUS.frame_id:
                continue
            assert msg.data[0] == e2e_crc(STATUS.frame_id, msg.data), msg
            sig = STATUS.decode(msg.data, decode_choices=False)
            if sig["Valid"] == 1:
                valid.append(sig)
        assert len(valid) >= 200, f"{len(valid)} valid CVSI_Status frames: {procs[0].poll()}"
        mon = subprocess.run(
            [*_cvsi_can(), "monitor", "-i", "udp_multicast", "-c", UDP_GROUP, "--once", "--duration", "1.5"],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = [p.wait(timeout=60) for p in procs]
        listener.shutdown()
    assert mon.returncode == 0, mon.stderr
    assert "CVSI (daemon): " in mon.stdout and "CVSI_Status rate" in mon.stdout, mon.stdout
    assert "CVSI (daemon): n/a" not in mon.stdout, mon.stdout
    assert codes[0] == 0
    # the drive's speed, as the daemon measured it live
    speeds = [s["VehicleSpeed"] for s in valid]
    assert all(13.0 < v < 17.0 for v in speeds), (min(speeds), max(speeds))  # a 15 m/s slalom
