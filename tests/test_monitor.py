"""``cvsi-can monitor`` on python-can's ``virtual`` bus, and the clock-free BusMonitor.

Frames come from a second virtual bus instance on the same channel: inputs encoded with
cantools from dbc/cvsi.dbc (CRC and counter per docs/method.md §7) and CVSI_Status frames from the
project's Encoder, standing in for a running daemon.  Expected values are the ones sent
(physics: Eq. 9 steady state with vch = 25 m/s), never what the monitor printed.
"""

from __future__ import annotations

import io
import math
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import cantools
import pytest

from cvsi_can.cli import main
from cvsi_can.config import load_config
from cvsi_can.crc import e2e_crc
from cvsi_can.io.dbc import Encoder
from cvsi_can.io.diag import DiagEncoder, DiagView, diag_message
from cvsi_can.monitor import BusMonitor, render_rich, render_text, run_monitor
from cvsi_can.types import Cvsi, EstimatorKind, TickOutput

CFG = load_config()
V = 20.0  # m/s
SWA = math.radians(30.0)  # steering wheel, left turn
YAW = V * SWA / (13.5 * 2.73) / (1.0 + V * V / 624.96)  # Eq. 9: 0.1734 rad/s = 9.93 deg/s


class Sender:
    """Encodes the default vehicle's input frames with alive counters and CRCs."""

    def __init__(self) -> None:
        self.db: Any = cantools.database.load_file(CFG.signals.dbc)
        self.counters: dict[str, int] = {}
        self.status = Encoder(CFG)

    def frame(self, name: str, **signals: float) -> tuple[int, bytes]:
        m = self.db.get_message_by_name(name)
        c = self.counters.get(name, 0)
        self.counters[name] = (c + 1) % 16
        data = bytearray(m.encode({"CRC": 0, "Counter": c, **signals}, strict=False))
        data[0] = e2e_crc(m.frame_id, data)
        return m.frame_id, bytes(data)

    def inputs(self, k: int) -> list[tuple[int, bytes]]:
        out = [
            self.frame("SteeringWheel", SteeringWheelAngle=math.degrees(SWA), SteeringWheelSpeed=0.0),
            self.frame("ESP_Sensors", YawRate=math.degrees(YAW), LateralAccel=V * YAW, LongitudinalAccel=0.0),
        ]
        if k % 2 == 0:  # 20 ms cycle
            out.append(self.frame("WheelSpeeds", **{f"WheelSpeed{w}": V * 3.6 for w in ("FL", "FR", "RL", "RR")}))
        return out

    def status_frame(self, cvsi: Cvsi = Cvsi.UNDERSTEER, vch2: float = 600.0) -> tuple[int, bytes]:
        out = TickOutput(time=0.0, valid=True, cvsi=cvsi, vch2=vch2, q=V * V / vch2, speed=V,
                         estimator=EstimatorKind.YAW_RATE)
        return self.status.can_id, self.status.encode(out)


@pytest.fixture
def channel() -> Iterator[str]:
    yield f"cvsi-monitor-{uuid.uuid4().hex[:8]}"


def send_history(tx: can.BusABC, sender: Sender, seconds: float, *, status: bool, t_end: float) -> int:
    """Frames of the last ``seconds`` before ``t_end``, 100 Hz, with their own timestamps; returns the count."""
    n = int(seconds * 100)
    sent = 0
    for k in range(n):
        t = t_end - (n - k) * 0.01
        frames = sender.inputs(k) + ([sender.status_frame()] if status else [])
        for fid, data in frames:
            tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=t))
            sent += 1
    return sent


def run_until_fed(rx: can.BusABC, mon: BusMonitor, n: int) -> Any:
    """Run the monitor until it has taken all ``n`` queued frames (timeout only as a safety net)."""
    snap = run_monitor(rx, mon, duration=30.0, should_stop=lambda: mon.frames >= n)
    assert mon.frames == n
    return snap


def test_watch_mode_on_virtual_bus_shows_class_vch_and_inputs(channel: str) -> None:
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        sender = Sender()
        n = send_history(tx, sender, 0.5, status=True, t_end=time.time())
        mon = BusMonitor(CFG, "watch", f"virtual:{channel}")
        snap = run_until_fed(rx, mon, n)
    finally:
        tx.shutdown()
        rx.shutdown()
    text = render_text(snap)
    assert "CVSI (daemon): 1 understeer" in text
    assert "vch +24.5 m/s" in text  # CharVelocity = √600
    assert "v 20.0 m/s (72 km/h)" in text
    assert "estimator yaw_rate" in text
    by_q = {i.quantity: i for i in snap.inputs}
    assert by_q["steering_wheel_angle"].display == "+30.00 deg"
    assert by_q["yaw_rate"].display == f"{math.degrees(YAW):+.2f} deg/s" == "+9.93 deg/s"
    assert by_q["lateral_accel"].display == f"{V * YAW:+.2f} m/s²"
    assert by_q["wheel_speed_rl"].display == "72.00 km/h"
    assert by_q["steering_wheel_angle"].frames == 50 and by_q["wheel_speed_fl"].frames == 25
    for line in ("steering_wheel_angle  SteeringWheel", "yaw_rate              ESP_Sensors",
                 "wheel_speed_fl        WheelSpeeds"):
        assert line in text
    assert snap.classes == {"1 understeer": 50}
    assert "status counter" not in snap.faults and "status crc" not in snap.faults
    assert not any(k.startswith("rejected") for k in snap.faults)


def test_core_mode_on_virtual_bus_classifies_the_inputs(channel: str) -> None:
    """No daemon on the bus: the core runs here on the frames' own timeline (replay rule)."""
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        # ends 1 s ago: by the end of the run every input is older than its timeout
        n = send_history(tx, Sender(), 2.0, status=False, t_end=time.time() - 1.0)
        mon = BusMonitor(CFG, "core", f"virtual:{channel}")
        snap = run_until_fed(rx, mon, n)
    finally:
        tx.shutdown()
        rx.shutdown()
    text = render_text(snap)
    # q = v²/vch² = 0.64 > ε: understeer (Table 2), on most of the 2 s of ticks
    assert snap.classes.get("1 understeer", 0) > 100
    assert not any(k.split()[0] in ("-1", "4", "5") for k in snap.classes)
    assert "classes seen (ticks): 1 understeer:" in text
    # the bus went quiet after the history: the receive clock turned every input stale
    assert all(i.state == "STALE" for i in snap.inputs)
    assert snap.status is not None and snap.status.source == "core" and not snap.status.valid
    assert "CVSI (core): n/a (not available)" in text
    assert snap.faults["stale ticks"] > 0


def test_bad_status_crc_and_counter_jump_are_counted(channel: str) -> None:
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        s = Sender()
        fid, good = s.status_frame()
        bad = bytes([good[0] ^ 0xFF]) + good[1:]
        tx.send(can.Message(arbitration_id=fid, data=good, is_extended_id=False))
        tx.send(can.Message(arbitration_id=fid, data=bad, is_extended_id=False))  # CRC wrong: dropped
        s.status_frame()  # skip one counter value
        fid, later = s.status_frame(Cvsi.BREAK_AWAY, -100.0)
        tx.send(can.Message(arbitration_id=fid, data=later, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False))
        snap = run_until_fed(rx, BusMonitor(CFG, "watch"), 4)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert snap.faults["status crc"] == 1
    assert snap.faults["status counter"] == 1  # 0 -> 3 (1 was corrupted, 2 never sent)
    assert snap.faults["unknown IDs"] == 1
    assert snap.status is not None and snap.status.cvsi is Cvsi.BREAK_AWAY and snap.status.vch == -10.0
    text = render_text(snap)
    assert "CVSI (daemon): 5 break away  UNSTABLE" in text
    assert "status crc 1" in text and "status counter 1" in text


def test_rate_and_freshness_without_a_clock() -> None:
    mon = BusMonitor(CFG, "watch")
    s = Sender()
    for k in range(100):
        for fid, data in s.inputs(k):
            mon.feed(100.0 + k * 0.01, fid, data)
    last = 100.0 + 99 * 0.01
    snap = mon.snapshot(last + 0.005)
    by_q = {i.quantity: i for i in snap.inputs}
    assert by_q["steering_wheel_angle"].rate == pytest.approx(100.0)
    assert by_q["wheel_speed_fl"].rate == pytest.approx(50.0)
    assert by_q["steering_wheel_angle"].state == "fresh"
    assert by_q["steering_wheel_angle"].timeout == pytest.approx(0.030)  # 3 x 10 ms (DBC cycle time)
    later = mon.snapshot(last + 0.5)
    assert all(i.state == "STALE" for i in later.inputs)
    assert "STALE (timeout 30 ms)" in render_text(later)
    # a frame with a broken CRC is rejected by the decoder and shown per signal
    fid, data = s.frame("SteeringWheel", SteeringWheelAngle=1.0, SteeringWheelSpeed=0.0)
    mon.feed(102.0, fid, bytes([data[0] ^ 1]) + data[1:])
    assert mon.snapshot(102.0).faults["rejected steering_wheel_angle: crc"] == 1
    assert BusMonitor(CFG, "watch").snapshot(0.0).inputs[0].state == "never"


def test_watch_mode_shows_the_daemons_cvsi_diag() -> None:
    """CVSI_Diag encoded by the daemon's encoder with values of the test's choosing: read back
    (cantools) and shown in engineer units; a corrupt one is dropped and counted."""
    found = diag_message(CFG)
    assert found is not None
    enc = DiagEncoder(*found)
    view = DiagView(3, -42.9, 7.2, math.radians(-0.4), math.radians(1.5), ("wheel_order",))
    mon = BusMonitor(CFG, "watch")
    assert mon.snapshot(0.0).diag is None and "learnt" not in render_text(mon.snapshot(0.0))
    mon.feed(1.0, found[1], enc.encode(view))
    snap = mon.snapshot(1.0)
    assert snap.diag is not None and snap.diag.suspects == ("wheel_order",)
    assert snap.diag.vch == pytest.approx(-42.9, abs=0.05)
    text = render_text(snap)
    assert "learnt (daemon): vch -42.9 m/s ± 7.2 (PROFILE SUSPECT)" in text
    assert "yaw-rate offset -0.40 deg/s   steering offset +1.49 deg" in text  # (0.002 rad steps)
    assert "profile suspects: wheel order" in text
    bad = bytearray(enc.encode(view))
    bad[5] ^= 0x01
    mon.feed(1.1, found[1], bytes(bad))
    snap = mon.snapshot(1.1)
    assert snap.faults["diag crc"] == 1 and snap.diag is not None and snap.diag.counter == 0
    assert snap.faults["unknown IDs"] == 0


def test_core_mode_learns_vch_from_a_steady_turn() -> None:
    """20 s of the Eq. 9 steady turn (vch² = 624.96 m²/s² in the frames): this process's own
    learner finds vch = 25 m/s; the wheels turn with the car (ψ̇_w = ψ̇), so no suspect."""

    class Turning(Sender):
        def frame(self, name: str, **signals: float) -> tuple[int, bytes]:
            if name == "WheelSpeeds":  # the outer (right-hand in a left turn) wheels run faster
                half = 0.5 * CFG.vehicle.track_width * YAW * 3.6
                signals = {"WheelSpeedFL": V * 3.6 - half, "WheelSpeedRL": V * 3.6 - half,
                           "WheelSpeedFR": V * 3.6 + half, "WheelSpeedRR": V * 3.6 + half}
            return super().frame(name, **signals)

    mon = BusMonitor(CFG, "core")
    s = Turning()
    for k in range(2000):
        for fid, data in s.inputs(k):
            mon.feed(100.0 + k * 0.01, fid, data)
    snap = mon.snapshot(100.0 + 20.0)
    assert snap.diag is not None and snap.diag.suspects == ()
    assert snap.diag.vch == pytest.approx(25.0, abs=0.25)
    assert snap.diag.learn_state == 2  # converged
    assert "learnt (core): vch +25.0 m/s" in render_text(snap)


def test_rich_rendering_shows_the_same_content() -> None:
    pytest.importorskip("rich")
    from rich.console import Console

    mon = BusMonitor(CFG, "watch", "virtual:x")
    s = Sender()
    for k in range(10):
        for fid, data in [*s.inputs(k), s.status_frame(Cvsi.OVERSTEER, -900.0)]:
            mon.feed(k * 0.01, fid, data)
    console = Console(file=io.StringIO(), width=120, record=True, color_system=None)
    console.print(render_rich(mon.snapshot(0.095)))
    text = console.export_text()
    assert "3 oversteer" in text and "vch -30.0 m/s" in text
    assert "+30.00 deg" in text and "fresh" in text
    assert "cvsi-can monitor" in text and "virtual:x" in text


def test_cli_monitor_once_on_virtual_bus(channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    stop = threading.Event()

    def feed() -> None:
        tx = can.Bus(interface="virtual", channel=channel)
        s = Sender()
        k = 0
        try:
            while not stop.is_set():
                for fid, data in [*s.inputs(k), s.status_frame()]:
                    tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                k += 1
                time.sleep(0.01)
        finally:
            tx.shutdown()

    thread = threading.Thread(target=feed, daemon=True)
    thread.start()
    try:
        rc = main(["monitor", "-i", "virtual", "-c", channel, "--once", "--duration", "0.6"])
    finally:
        stop.set()
        thread.join(5)
    out = capsys.readouterr().out
    assert rc == 0
    assert f"cvsi-can monitor -- virtual:{channel} -- profile default -- mode watch" in out
    assert "CVSI (daemon): 1 understeer" in out
    assert "+30.00 deg" in out and "72.00 km/h" in out and "+9.93 deg/s" in out


def test_cli_monitor_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["monitor", "-i", "no-such-interface", "-c", "x", "--once"]) == 2
    assert "cannot open the bus" in capsys.readouterr().err
    assert main(["monitor", "-i", "virtual", "-c", "x", "--once", "--duration", "0"]) == 2
    assert "--duration 0.0: expected a positive number" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["monitor", "--watch", "--core"])


def test_frames_on_a_device_clock_are_mapped_onto_the_receive_clock(channel: str) -> None:
    """An interface stamping frames from its own power-up (t ≈ 1000 s) must not look 1.7e9 s stale."""
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        n = send_history(tx, Sender(), 0.5, status=False, t_end=1000.0)
        snap = run_until_fed(rx, BusMonitor(CFG, "core"), n)
    finally:
        tx.shutdown()
        rx.shutdown()
    ages = [i.age for i in snap.inputs]
    assert all(a is not None and a < 60.0 for a in ages)  # without the mapping: ~1.7e9 s
    assert snap.classes.get("1 understeer", 0) > 0  # the core ticked on the frames' own spacing
