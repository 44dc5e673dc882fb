"""The fault matrix (issue 9): every fault that is not a real driving condition must leave the
CVSI free of unstable classes (−1, 4, 5), and each fault has its own expected behaviour.

The drives are built here, independently of the simulator: a quasi-steady-state
single-track car (paper Eq. 9/10 with vch² from Eq. 11 and the Table 1 vehicle), whose
sensors send ``dbc/cvsi.dbc`` frames (cantools encode, CRC (docs/method.md §7) in byte 0, 4-bit alive
counter) at the DBC cycle times with realistic noise.  The core is driven directly by the
timeline rule of docs/ARCHITECTURE.md (ticks at t0 + k/rate, every frame with a timestamp
≤ the tick fed before it).  docs/hardening.md maps each fault to its test.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import cantools
import pytest

from cvsi_can.config import load_config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.io.diag import DIAG_EVERY
from cvsi_can.types import Cvsi, TickOutput

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "cvsi.dbc"
RATE = 100.0
UNSTABLE = frozenset((Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY))

# paper Table 1 (docs/method.md §3), restated here so the expectations do not come from the code under test
M, JZ, CF, CR, LF, LR, IST = 1720.0, 2275.0, 50000.0, 60000.0, 1.30, 1.43, 13.5
L = LF + LR
VCH2 = CF * CR * L**2 / (M * (CR * LR - CF * LF))  # Eq. 11: 624.96 m²/s²
TRACK = 1.50
DEG = math.pi / 180.0


@lru_cache(maxsize=1)
def _db() -> Any:
    return cantools.database.load_file(str(DBC))


@dataclass(frozen=True)
class State:
    """What the car really does at one instant (SI, ISO 8855)."""

    v: float
    delta: float  # steering wheel angle
    yaw_rate: float
    lateral_accel: float
    wheels: tuple[float, float, float, float]  # FL FR RL RR


def steady_state(v: float, delta: float) -> State:
    """Eq. 9/10: ψ̇ = v δst / (i_st l) / (1 + v²/vch²), ÿ = v ψ̇; wheels from the kinematics."""
    yaw = v * delta / (IST * L) / (1.0 + v * v / VCH2) if v > 0 else 0.0
    half = 0.5 * TRACK * yaw  # left wheels slower in a left turn
    wheels = (v - half, v + half, v - half, v + half) if v > 0 else (0.0, 0.0, 0.0, 0.0)
    return State(v, delta, yaw, v * yaw, wheels)


def _ramp(t: float, t0: float, t1: float, a: float, b: float) -> float:
    if t <= t0:
        return a
    if t >= t1:
        return b
    return a + (b - a) * (t - t0) / (t1 - t0)


def city_drive(t: float) -> State:
    """34 s: stand 2 s, accelerate to 15 m/s, straight, a 30° left turn (8 s), straight, a 30° right
    turn, straight.  Understeer q = v²/vch² = 0.36 in the turns: expected class 1, and 0 straight."""
    v = _ramp(t, 2.0, 6.0, 0.0, 15.0)
    if t < 20.0:
        delta = _ramp(t, 10.0, 12.0, 0.0, 30.0) if t < 18.0 else _ramp(t, 18.0, 20.0, 30.0, 0.0)
    else:
        delta = _ramp(t, 23.0, 25.0, 0.0, -30.0) if t < 30.0 else _ramp(t, 30.0, 32.0, -30.0, 0.0)
    return steady_state(v, delta * DEG)


CITY_DURATION = 34.0
CITY_SHORT = 19.0  # up to the end of the left turn: enough for the faults injected at 14-17 s
LEFT_TURN = (13.0, 18.0)  # steady parts of the turns (after the ramp, margin for the filters)
RIGHT_TURN = (26.0, 30.0)
STRAIGHT = (7.0, 10.0)


@dataclass
class Frame:
    timestamp: float
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False


Sensor = Callable[[float, State], dict[str, float]]


def _signals(name: str, t: float, s: State, rng: random.Random) -> dict[str, float]:
    """Bus values of one message with sensor noise (σ: 0.1° steering, 0.15°/s yaw, 0.05 m/s², 0.1 km/h)."""
    if name == "SteeringWheel":
        return {"SteeringWheelAngle": s.delta / DEG + rng.gauss(0, 0.1), "SteeringWheelSpeed": 0.0}
    if name == "ESP_Sensors":
        return {
            "YawRate": s.yaw_rate / DEG + rng.gauss(0, 0.15),
            "LateralAccel": s.lateral_accel + rng.gauss(0, 0.05),
            "LongitudinalAccel": 0.0,
        }
    kmh = [max(0.0, w * 3.6 + (rng.gauss(0, 0.1) if w > 0 else 0.0)) for w in s.wheels]
    return dict(zip(("WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR"), kmh, strict=True))


def encode(name: str, counter: int, values: dict[str, float]) -> tuple[int, bytes]:
    msg = _db().get_message_by_name(name)
    data = bytearray(msg.encode({"CRC": 0, "Counter": counter & 0xF, **values}, scaling=True, strict=False))
    data[0] = e2e_crc(msg.frame_id, data)
    return msg.frame_id, bytes(data)


def drive_frames(
    drive: Callable[[float], State],
    duration: float,
    *,
    seed: int = 1,
    modify: Callable[[str, float, dict[str, float]], dict[str, float] | None] | None = None,
) -> list[Frame]:
    """The sensors' frames, in arrival order; ``modify(message, t, values)`` may change or drop (None) one."""
    rng = random.Random(seed)
    out: list[Frame] = []
    for name, phase in (("SteeringWheel", 0.0011), ("ESP_Sensors", 0.0043), ("WheelSpeeds", 0.0077)):
        msg = _db().get_message_by_name(name)
        cycle = msg.cycle_time / 1000.0
        counter = 0
        k = 0
        while True:
            t = phase + k * cycle + rng.uniform(-0.0002, 0.0002)
            k += 1
            if t > duration:
                break
            values = _signals(name, t, drive(t), rng)
            if modify is not None:
                mod = modify(name, t, values)
                if mod is None:
                    counter += 1  # the sender counts frames that the bus then loses
                    continue
                values = mod
            can_id, data = encode(name, counter, values)
            counter += 1
            out.append(Frame(round(t, 6), can_id, data))
    out.sort(key=lambda f: f.timestamp)
    return out


@dataclass
class Run:
    outputs: list[TickOutput]
    payloads: list[bytes]
    core: MonitorCore

    def classes(self, t0: float = -math.inf, t1: float = math.inf) -> list[Cvsi | None]:
        return [o.cvsi if o.valid else None for o in self.outputs if t0 <= o.time <= t1]

    def unstable(self) -> list[tuple[float, Cvsi]]:
        return [(o.time, o.cvsi) for o in self.outputs if o.valid and o.cvsi in UNSTABLE]

    def share(self, cls: Cvsi, t0: float, t1: float) -> float:
        c = self.classes(t0, t1)
        return sum(x == cls for x in c) / max(1, len(c))

    def valid_share(self, t0: float, t1: float) -> float:
        c = self.classes(t0, t1)
        return sum(x is not None for x in c) / max(1, len(c))


def run_core(frames: Iterable[Frame], duration: float, config: Any = None, t0: float = 0.0) -> Run:
    """Feed frames in arrival order, tick at t0 + k/rate (the timeline rule)."""
    core = MonitorCore(config if config is not None else load_config(None, "default"))
    outputs, payloads = [], []
    it = iter(frames)
    pending = next(it, None)
    n_ticks = round(duration * RATE)
    for k in range(1, n_ticks + 1):
        now = t0 + k / RATE
        while pending is not None and pending.timestamp <= now:
            core.feed(pending.timestamp, pending.arbitration_id, pending.data, is_extended_id=pending.is_extended_id)
            pending = next(it, None)
        out, payload = core.tick(now)
        outputs.append(out)
        payloads.append(payload)
    return Run(outputs, payloads, core)


def status(payload: bytes) -> dict[str, Any]:
    """The CVSI_Status payload as raw values (CVSI raw 15 = SNA)."""
    return dict(_db().get_message_by_name("CVSI_Status").decode(payload, decode_choices=False, scaling=False))


def assert_no_unstable(run: Run, what: str) -> None:
    bad = run.unstable()
    assert not bad, f"{what}: unstable class raised at {bad[:5]} ({len(bad)} ticks)"


@lru_cache(maxsize=1)
def _clean() -> tuple[list[Frame], Run]:
    frames = drive_frames(city_drive, CITY_DURATION)
    return frames, run_core(frames, CITY_DURATION)


# --------------------------------------------------------------------------- baseline (the harness can fail)


def test_baseline_city_drive_is_classified_as_the_single_track_model_says() -> None:
    """No fault: straight = 0, both 30° turns = understeer 1 (q = 0.36); standstill not available."""
    _, run = _clean()
    assert_no_unstable(run, "clean drive")
    assert run.valid_share(0.2, 1.8) == 0.0  # standing: no class, SNA on the bus
    assert run.share(Cvsi.STRAIGHT_STABLE, *STRAIGHT) > 0.95
    assert run.share(Cvsi.UNDERSTEER, *LEFT_TURN) > 0.9
    assert run.share(Cvsi.UNDERSTEER, *RIGHT_TURN) > 0.9
    # vch² from Eq. 12 in the steady turn equals the vehicle's 624.96 m²/s² (noise: ±15 %)
    vch2 = [o.vch2 for o in run.outputs if LEFT_TURN[0] <= o.time <= LEFT_TURN[1] and o.vch2 is not None]
    assert vch2 and abs(sorted(vch2)[len(vch2) // 2] / VCH2 - 1.0) < 0.15
    assert run.core.stats["rejections"] == 0


def _spin(t: float) -> State:
    # the driver counter-steers to -30° while the car keeps yawing left at 0.5 rad/s:
    # q = ψ̇_kin/ψ̇ − 1 = (15·(−0.524)/(13.5·2.73))/0.5 − 1 = −1.43 < −(1+η)
    if t < 13.0:
        return city_drive(t)
    delta = _ramp(t, 13.0, 14.0, 30.0, -30.0) * DEG
    base = city_drive(13.0)
    yaw = base.yaw_rate if t < 14.0 else 0.5
    # a slide: the tyres at their limit, the path turns at 0.6 of the body's rate (β̇ ≠ 0);
    # the wheels see the body's yaw
    ay = base.v * yaw if t < 14.0 else 0.6 * base.v * yaw
    half = 0.5 * TRACK * yaw
    wheels = (base.v - half, base.v + half, base.v - half, base.v + half)
    return replace(base, delta=delta, yaw_rate=yaw, lateral_accel=ay, wheels=wheels)


@pytest.mark.parametrize("drop", [0.0, 0.2])
def test_a_real_break_away_is_still_detected(drop: float) -> None:
    """The guards must not blind the monitor: yaw opposite to the counter-steer (q = −1.43 < −(1+η))
    held for 2 s is reported as break-away 5 — also with 20 % of the frames lost."""
    rng = random.Random(3)
    frames = drive_frames(_spin, 17.0, modify=lambda n, t, v: None if rng.random() < drop else v)
    run = run_core(frames, 17.0)
    assert Cvsi.BREAK_AWAY in run.classes(14.0, 16.5)


@lru_cache(maxsize=1)
def _slalom() -> Any:
    from cvsi_can.sim import SensorParams, simulate_drive

    # helper D's nonlinear simulator; 1.5 °/s yaw-rate bias (the default sensor has 0.4 °/s)
    return simulate_drive(
        load_config(None, "default"), "slalom", seed=4, sensors=SensorParams(yaw_rate_offset=1.5 * DEG)
    )


def _faulty(frames: Iterable[Any], drop: float, flip: float, seed: int = 9) -> list[Frame]:
    rng = random.Random(seed)
    out = []
    for f in frames:
        r = rng.random()
        if r < drop:
            continue
        data = f.data
        if r > 1.0 - flip:
            data = (int.from_bytes(data, "little") ^ (1 << rng.randrange(64))).to_bytes(8, "little")
        out.append(Frame(f.timestamp, f.arbitration_id, data))
    return out


@pytest.mark.parametrize("drop,flip", [(0.0, 0.0), (0.0, 0.005), (0.2, 0.0), (0.2, 0.005)])
def test_simulated_slalom_with_lost_and_corrupted_frames(drop: float, flip: float) -> None:
    """A realistic drive from the nonlinear simulator — the 0.5 Hz slalom at 15 m/s, the case where
    the quasi-steady-state assumption fails (docs/method.md §6) — with frame loss and bit-flipped frames. The
    default car stays stable in it, so any unstable class is a false alarm caused by the fault."""
    drive = _slalom()
    run = run_core(_faulty(drive.frames, drop, flip), drive.duration)
    assert_no_unstable(run, f"slalom, {drop:.0%} lost, {flip:.1%} flipped")
    if flip:
        assert sum(v for (q, r), v in run.core.decoder.rejections.items() if r == "crc") > 0
    assert run.valid_share(2.0, drive.duration) > (0.9 if drop == 0 else 0.3)


# --------------------------------------------------------------------------- stale and frozen sensors


@pytest.mark.parametrize(
    "message,quantity,bit",
    [
        ("ESP_Sensors", "yaw_rate", "StaleYawRate"),
        ("SteeringWheel", "steering_wheel_angle", "StaleSteeringWheelAngle"),
        ("WheelSpeeds", "wheel_speed_fl", "StaleWheelSpeed"),
    ],
)
def test_stale_sensor_gives_not_available_with_its_stale_bit(message: str, quantity: str, bit: str) -> None:
    """A sensor that stops sending for 2 s in the turn: Valid = 0 with its stale bit within its
    timeout (3 cycle times), never a class from the last held value; full recovery after."""
    frames = drive_frames(
        city_drive, CITY_SHORT, modify=lambda name, t, v: None if name == message and 14.0 <= t < 16.0 else v
    )
    run = run_core(frames, CITY_SHORT)
    assert_no_unstable(run, f"{message} stale")
    during = [(o, status(p)) for o, p in zip(run.outputs, run.payloads, strict=True) if 14.1 <= o.time < 16.0]
    assert all(not o.valid and quantity in o.stale for o, _ in during)
    assert all(st["Valid"] == 0 and st[bit] == 1 and st["CVSI"] == 15 for _, st in during)  # raw 15 = SNA
    assert run.share(Cvsi.UNDERSTEER, 16.6, 18.0) > 0.9
    assert run.core.stats["stale_by_quantity"].get(quantity, 0) >= 180


def test_frozen_sensor_repeating_its_last_frame_is_stale() -> None:
    """A sender that hangs and repeats one frame (same counter, same CRC) at its rate: the alive
    counter rejects every repeat, the yaw rate goes stale; the frozen value is never used."""
    frames, _ = _clean()
    frozen: list[Frame] = []
    last: Frame | None = None
    for f in frames:
        if f.arbitration_id == 0x130 and 14.0 <= f.timestamp < 16.0:
            assert last is not None
            frozen.append(Frame(f.timestamp, f.arbitration_id, last.data))
            continue
        if f.arbitration_id == 0x130:
            last = f
        frozen.append(f)
    run = run_core(frozen, CITY_SHORT)
    assert_no_unstable(run, "frozen ESP")
    assert all(not o.valid and "yaw_rate" in o.stale for o in run.outputs if 14.1 <= o.time < 16.0)
    assert run.core.decoder.rejections[("yaw_rate", "counter")] >= 195


_STUCK = {  # kind: (message, frozen signals, from t; or a constant yaw rate in °/s from 6.5 s)
    "yaw_at_last_value_in_the_left_turn": ("ESP_Sensors", ("YawRate",), 15.0),
    "esp_cluster_at_last_values_in_the_right_turn": ("ESP_Sensors", ("YawRate", "LateralAccel"), 27.0),
    "steering_at_last_value_in_the_left_turn": ("SteeringWheel", ("SteeringWheelAngle",), 15.0),
    "steering_at_zero_on_the_straight": ("SteeringWheel", ("SteeringWheelAngle",), 21.0),
    "yaw_constant_minus_3dps": ("ESP_Sensors", ("YawRate",), -3.0),
    "yaw_constant_plus_8dps": ("ESP_Sensors", ("YawRate",), 8.0),
}


# D10 (docs/hardening.md): fixed in cvsi_can/core.py — a_y/v and the wheel-speed yaw rate
# together contradict the yaw sensor (Evidence.CONTRADICTED), which then reads implausible.
@pytest.mark.parametrize("kind", sorted(_STUCK))
def test_stuck_sensor_with_a_live_counter(kind: str) -> None:
    """The sensor element freezes while its ECU keeps sending (counter and CRC correct): the yaw rate,
    the whole ESP cluster or the steering angle stays at its last reading from some instant of the
    city drive (straight, left turn, straight, right turn, straight), or the yaw rate reads a constant
    −3 °/s or +8 °/s from 6.5 s (on the straight: only ÿ/v and the wheel-speed yaw rate, both ≈ 0,
    can tell it from a real µ-split yaw).  No unstable class may follow: the frozen value contradicts the other inputs
    (ÿ ≈ v·ψ̇; the wheel-speed yaw rate ψ̇ ≈ (v_R − v_L)/track; ψ̇ ≈ v·δst/(i_st·l)/(1 + v²/vch²))."""
    message, names, when = _STUCK[kind]
    held: dict[str, float] = {}

    def modify(n: str, t: float, v: dict[str, float]) -> dict[str, float]:
        if n != message:
            return v
        if kind.startswith("yaw_constant"):
            return {**v, "YawRate": when} if t >= 6.5 else v
        if t < when:
            held.update({k: v[k] for k in names})
            return v
        return {**v, **held}

    run = run_core(drive_frames(city_drive, CITY_DURATION, modify=modify), CITY_DURATION)
    assert_no_unstable(run, f"stuck sensor ({kind})")


# --------------------------------------------------------------------------- lost, duplicated, reordered frames


@pytest.mark.parametrize("drop", [0.1, 0.3, 0.5])
def test_dropped_frames(drop: float) -> None:
    """10–50 % of all frames lost at random: no unstable class; availability degrades gracefully;
    while valid, the turn still reads understeer."""
    rng = random.Random(int(drop * 100))
    frames = drive_frames(city_drive, CITY_DURATION, modify=lambda n, t, v: None if rng.random() < drop else v)
    run = run_core(frames, CITY_DURATION)
    assert_no_unstable(run, f"{drop:.0%} dropped")
    valid_turn = [c for c in run.classes(*LEFT_TURN) + run.classes(*RIGHT_TURN) if c is not None]
    assert valid_turn and sum(c == Cvsi.UNDERSTEER for c in valid_turn) / len(valid_turn) > 0.9
    # an input goes stale after 3 lost cycles (P = drop³ per frame); lost frames are not counter
    # errors (signals.max_counter_jump = 3), so at 10 % the output is nearly always available
    assert run.valid_share(*LEFT_TURN) > {0.1: 0.95, 0.3: 0.8, 0.5: 0.5}[drop]
    if drop >= 0.3:
        assert run.core.stats["stale_ticks"] > 0


def test_burst_loss_of_all_frames() -> None:
    """The whole bus silent for 300 ms (bus-off and recovery) five times: not available, then back."""
    bursts = [(11.0, 11.3), (14.0, 14.3), (16.0, 16.3), (21.0, 21.3), (27.0, 27.3)]
    frames = drive_frames(
        city_drive, CITY_DURATION, modify=lambda n, t, v: None if any(a <= t < b for a, b in bursts) else v
    )
    run = run_core(frames, CITY_DURATION)
    assert_no_unstable(run, "burst loss")
    for a, b in bursts:
        assert run.valid_share(a + 0.05, b) == 0.0
    assert run.share(Cvsi.UNDERSTEER, 15.0, 16.0) > 0.9


def test_duplicated_frames_change_nothing() -> None:
    """Every frame received twice (a gateway loop): the copies are counter rejections and the
    output is exactly the clean run's, byte for byte."""
    frames, clean = _clean()
    doubled = []
    for f in frames:
        doubled += [f, Frame(round(f.timestamp + 0.0001, 6), f.arbitration_id, f.data)]
    run = run_core(doubled, CITY_DURATION)
    assert run.payloads == clean.payloads
    rej = run.core.decoder.rejections
    assert rej[("yaw_rate", "counter")] == sum(f.arbitration_id == 0x130 for f in frames)


def test_reordered_frames() -> None:
    """10 % of consecutive frames of one message arrive swapped: counter rejections, no unstable
    class, the turn still reads understeer; frames of different messages swapped change nothing."""
    frames, _ = _clean()
    rng = random.Random(7)
    by_id: dict[int, list[int]] = {}
    for i, f in enumerate(frames):
        by_id.setdefault(f.arbitration_id, []).append(i)
    swapped = [Frame(f.timestamp, f.arbitration_id, f.data) for f in frames]
    n_swaps = 0
    for idx in by_id.values():
        for a, b in zip(idx[:-1:2], idx[1::2], strict=False):
            if rng.random() < 0.1:
                swapped[a].data, swapped[b].data = swapped[b].data, swapped[a].data
                n_swaps += 1
    run = run_core(swapped, CITY_DURATION)
    assert_no_unstable(run, "reordered")
    assert sum(v for (q, r), v in run.core.decoder.rejections.items() if r == "counter") >= n_swaps
    assert run.share(Cvsi.UNDERSTEER, *LEFT_TURN) > 0.7
    # across messages the order carries no meaning: swap neighbours of different IDs
    cross = list(frames)
    for i in range(0, len(cross) - 1, 5):
        fa, fb = cross[i], cross[i + 1]
        if fa.arbitration_id != fb.arbitration_id and abs(fa.timestamp - fb.timestamp) < 0.005:
            cross[i] = Frame(fa.timestamp, fb.arbitration_id, fb.data)
            cross[i + 1] = Frame(fb.timestamp, fa.arbitration_id, fa.data)
    run2 = run_core(cross, CITY_DURATION)
    assert_no_unstable(run2, "cross-message reordering")
    assert run2.share(Cvsi.UNDERSTEER, *LEFT_TURN) > 0.9


# --------------------------------------------------------------------------- babbling node, bit flips


def _babble(
    frames: list[Frame], can_id: int, t0: float, t1: float, rate: float, payload: Callable[[int], bytes]
) -> list[Frame]:
    extra = [Frame(round(t0 + k / rate, 6), can_id, payload(k)) for k in range(int((t1 - t0) * rate))]
    return sorted(frames + extra, key=lambda f: f.timestamp)


@pytest.mark.parametrize("kind,seed", [("random", 3), ("random", 7), ("random", 11), ("stuck_copy", 0)])
def test_babbling_node_at_8000_frames_per_second(kind: str, seed: int) -> None:
    """A node babbling at 8,000 frames/s on the yaw-rate ID (0x130) for 5 s across the turn:
    random payloads fail the CRC, copies of a genuine frame fail the alive counter; the genuine
    sender's frames still get through; no unstable class.  Random payloads pass CRC and counter
    with probability 1/4,096, i.e. ~10 garbage samples per babble: three seeds, each must hold."""
    frames = [f for f in _clean()[0] if f.timestamp <= 18.0]
    rng = random.Random(seed)
    genuine = next(f for f in frames if f.arbitration_id == 0x130 and f.timestamp > 12.0)
    if kind == "random":

        def payload(k: int) -> bytes:
            return rng.randbytes(8)
    else:

        def payload(k: int) -> bytes:
            return genuine.data

    babbled = _babble(frames, 0x130, 12.5, 17.5, 8000.0, payload)
    run = run_core(babbled, 18.0)
    assert_no_unstable(run, f"babbling ({kind}, seed {seed})")
    rej = run.core.decoder.rejections
    reason = "crc" if kind == "random" else "counter"
    assert rej[("yaw_rate", reason)] > 35_000
    assert run.core.stats["frames"] == len(babbled)


@lru_cache(maxsize=1)
def _rav4_circle() -> tuple[Any, Any]:
    from cvsi_can.sim import simulate_drive

    cfg = load_config(None, "toyota-rav4")
    return cfg, simulate_drive(cfg, "circle", seed=2)


def test_babbling_node_on_the_rav4_bus() -> None:
    """The shipped toyota-rav4 profile has no cvsi-can CRC (docs/method.md §7) or alive counter (Toyota's own byte-7
    checksum is not checked), so nothing stops a babbling node on KINEMATICS (0x24, yaw rate and
    lateral acceleration): random payloads at 8,000 frames/s during a steady circle (simulated,
    stable) must still not raise an unstable class."""
    cfg, drive = _rav4_circle()
    frames = [Frame(f.timestamp, f.arbitration_id, f.data) for f in drive.frames]
    rng = random.Random(1)
    babbled = _babble(frames, 0x24, 8.0, 13.0, 8000.0, lambda k: rng.randbytes(8))
    assert_no_unstable(run_core(frames, drive.duration, config=cfg), "rav4 circle, clean")
    assert_no_unstable(run_core(babbled, drive.duration, config=cfg), "rav4 circle, babbling on 0x24")


DATA = ROOT / "tests" / "files" / "rav4"  # comma2k19 (comma.ai), MIT licence


@lru_cache(maxsize=1)
def _rav4_recording() -> tuple[Any, list[Frame]]:
    from cvsi_can.io.candump import iter_frames

    cfg = load_config(None, "toyota-rav4")
    ids = MonitorCore(cfg).decoder.frame_ids
    frames = [f for _, _, f in iter_frames(DATA / "rav4-comma2k19-seg40.log") if f.arbitration_id in ids]
    t0 = frames[0].timestamp
    return cfg, [Frame(round(f.timestamp - t0, 6), f.arbitration_id, f.data) for f in frames]


@pytest.mark.parametrize("drop,flip", [(0.3, 0.0), (0.0, 0.01)])
def test_real_rav4_recording_with_lost_and_corrupted_frames(drop: float, flip: float) -> None:
    """The real 60 s RAV4 commute (comma2k19 (comma.ai), MIT licence; a normal drive) with 30 % of
    the relevant frames lost, or 1 % of them bit-flipped (this profile has no CRC): no unstable class,
    and the flipped frames change no class where the output is valid."""
    cfg, frames = _rav4_recording()
    run = run_core(_faulty(frames, drop, flip, seed=3), frames[-1].timestamp, config=cfg)
    assert_no_unstable(run, f"rav4 recording, {drop:.0%} lost, {flip:.0%} flipped")
    assert run.valid_share(0.0, frames[-1].timestamp) > 0.5
    if flip:  # a corrupted value is refused (jump/plausibility), never silently classified
        clean = run_core(frames, frames[-1].timestamp, config=cfg)
        differ = sum(a.valid and b.valid and a.cvsi != b.cvsi for a, b in zip(run.outputs, clean.outputs, strict=True))
        assert differ <= 0.001 * len(run.outputs), differ


def test_random_bit_flips_are_caught() -> None:
    """1 % of frames with 1–3 flipped bits (EMI): each is a CRC rejection; no unstable class and
    the classes match the clean run wherever the output is valid."""
    frames, clean = _clean()
    rng = random.Random(5)
    flipped = 0
    noisy = []
    for f in frames:
        if rng.random() < 0.01:
            word = int.from_bytes(f.data, "little")
            for b in rng.sample(range(64), rng.randint(1, 3)):
                word ^= 1 << b
            noisy.append(Frame(f.timestamp, f.arbitration_id, word.to_bytes(8, "little")))
            flipped += 1
        else:
            noisy.append(f)
    run = run_core(noisy, CITY_DURATION)
    assert_no_unstable(run, "bit flips")
    crc_frames = sum(v for (q, r), v in run.core.decoder.rejections.items() if r == "crc")
    assert crc_frames >= flipped  # each flipped frame counted once per quantity it carries
    differ = sum(a.valid and b.valid and a.cvsi != b.cvsi for a, b in zip(run.outputs, clean.outputs, strict=True))
    assert differ <= 0.01 * len(run.outputs)


# --------------------------------------------------------------------------- SNA, out-of-range, implausible


@pytest.mark.parametrize(
    "message,signal,value,quantity,reason",
    [
        ("ESP_Sensors", "YawRate", 327.67, "yaw_rate", "sna"),  # raw 32767
        ("SteeringWheel", "SteeringWheelAngle", 3276.7, "steering_wheel_angle", "sna"),
        ("WheelSpeeds", "WheelSpeedRL", 409.55, "wheel_speed_rl", "sna"),  # raw 8191
        ("ESP_Sensors", "YawRate", 310.0, "yaw_rate", "range"),  # DBC [-300|300]
        ("SteeringWheel", "SteeringWheelAngle", -800.0, "steering_wheel_angle", "range"),  # [-780|780]
        ("WheelSpeeds", "WheelSpeedFR", 405.0, "wheel_speed_fr", "range"),  # [0|400]
    ],
)
def test_sna_and_out_of_range_values_are_rejected(
    message: str, signal: str, value: float, quantity: str, reason: str
) -> None:
    """An SNA or out-of-range value for 1 s in the turn: rejected and counted by reason, the input
    goes stale, Valid = 0; never used as a value."""

    def modify(name: str, t: float, v: dict[str, float]) -> dict[str, float]:
        return {**v, signal: value} if name == message and 14.0 <= t < 15.0 else v

    run = run_core(drive_frames(city_drive, CITY_SHORT, modify=modify), CITY_SHORT)
    assert_no_unstable(run, f"{signal} {reason}")
    assert run.core.decoder.rejections[(quantity, reason)] >= 45
    assert all(not o.valid and quantity in o.stale for o in run.outputs if 14.1 <= o.time < 15.0)
    assert run.share(Cvsi.UNDERSTEER, 15.6, 18.0) > 0.9


def test_implausible_yaw_rate_within_the_dbc_range() -> None:
    """250 °/s passes the DBC range (±300) but no road car yaws like that: never classified;
    Valid = 0 with the yaw rate flagged — implausible at first, stale once the core keeps refusing
    the jump and the last good sample ages (both are honest: no usable yaw rate)."""

    def modify(name: str, t: float, v: dict[str, float]) -> dict[str, float]:
        return {**v, "YawRate": 250.0} if name == "ESP_Sensors" and 14.0 <= t < 15.0 else v

    run = run_core(drive_frames(city_drive, CITY_SHORT, modify=modify), CITY_SHORT)
    assert_no_unstable(run, "implausible yaw rate")
    during = [(o, status(p)) for o, p in zip(run.outputs, run.payloads, strict=True) if 14.02 <= o.time < 15.0]
    assert all(not o.valid and "yaw_rate" in o.implausible | o.stale for o, _ in during)
    assert all(st["ImplausibleYawRate"] or st["StaleYawRate"] for _, st in during)
    assert any(st["ImplausibleYawRate"] for _, st in during)
    assert run.share(Cvsi.UNDERSTEER, 15.6, 18.0) > 0.9


# --------------------------------------------------------------------------- yaw-rate offset and drift


HIGHWAY_DURATION = 45.0


def highway_drive(t: float) -> State:
    """45 s: stand 3 s, accelerate to 25 m/s, straight, then a long gentle 6° curve (just above
    δst,Lim = 5°: ψ̇ = 2.0 °/s, ψ̇_kin = 4.1 °/s, q = v²/vch² = 1.0, understeer) and straight again."""
    v = _ramp(t, 3.0, 11.0, 0.0, 25.0)
    delta = _ramp(t, 18.0, 21.0, 0.0, 6.0) if t < 33.0 else _ramp(t, 33.0, 36.0, 6.0, 0.0)
    return steady_state(v, delta * DEG)


@pytest.mark.parametrize(
    "name,offset",
    [
        ("plus_2dps", lambda t: 2.0),
        ("minus_2dps", lambda t: -2.0),
        ("drift_0_to_minus_2.5dps", lambda t: -2.5 * t / HIGHWAY_DURATION),
        ("drift_0_to_plus_2.5dps", lambda t: 2.5 * t / HIGHWAY_DURATION),
    ],
)
def test_yaw_rate_offset_and_drift(name: str, offset: Callable[[float], float]) -> None:
    """A yaw-rate sensor offset of ±2 °/s, or a slow drift to ±2.5 °/s, on a highway drive whose
    gentle curve has a true yaw rate of only 2 °/s (an offset of −2 °/s cancels it): no unstable
    class anywhere; the straight parts stay 0."""

    def modify(n: str, t: float, v: dict[str, float]) -> dict[str, float]:
        return {**v, "YawRate": v["YawRate"] + offset(t)} if n == "ESP_Sensors" else v

    run = run_core(drive_frames(highway_drive, HIGHWAY_DURATION, modify=modify), HIGHWAY_DURATION)
    assert_no_unstable(run, f"yaw offset {name}")
    assert run.share(Cvsi.STRAIGHT_STABLE, 12.0, 17.5) > 0.9
    assert run.share(Cvsi.STRAIGHT_STABLE, 38.0, 45.0) > 0.9


def test_yaw_rate_offset_in_the_city_turns() -> None:
    """+2 °/s offset through the 30° turns (true yaw 9 °/s): understeer still recognised."""

    def modify(n: str, t: float, v: dict[str, float]) -> dict[str, float]:
        return {**v, "YawRate": v["YawRate"] + 2.0} if n == "ESP_Sensors" else v

    run = run_core(drive_frames(city_drive, CITY_DURATION, modify=modify), CITY_DURATION)
    assert_no_unstable(run, "yaw offset city")
    assert run.share(Cvsi.UNDERSTEER, *LEFT_TURN) > 0.8 and run.share(Cvsi.UNDERSTEER, *RIGHT_TURN) > 0.8


# --------------------------------------------------------------------------- wheel slip: locked and spinning wheels


def braking_drive(t: float) -> State:
    """20 m/s straight, then braking at 7 m/s² from t = 10 s to a stop (t ≈ 12.86 s)."""
    v = 20.0 if t < 10.0 else max(0.0, 20.0 - 7.0 * (t - 10.0))
    return steady_state(v, 0.0)


def test_locked_wheel_under_braking() -> None:
    """The rear-left wheel locks (0 km/h) for 1.5 s while braking straight: the speed is taken from
    the other wheels (within 10 %), and straight braking without yaw is never unstable."""

    def modify(n: str, t: float, v: dict[str, float]) -> dict[str, float]:
        return {**v, "WheelSpeedRL": 0.0} if n == "WheelSpeeds" and 10.5 <= t < 12.0 else v

    run = run_core(drive_frames(braking_drive, 14.0, modify=modify), 14.0)
    assert_no_unstable(run, "locked wheel")
    for o in run.outputs:
        true_v = braking_drive(o.time).v
        if 10.7 <= o.time < 12.0 and math.isfinite(o.speed):
            assert abs(o.speed - true_v) <= 0.1 * true_v + 0.7, (o.time, o.speed, true_v)


def test_locked_wheel_braking_in_a_turn() -> None:
    """A front wheel locks (ABS cycling down to 0) while braking gently in the 30° turn: no unstable class."""

    def drive(t: float) -> State:
        s = city_drive(t)
        if t < 14.0:
            return s
        return steady_state(max(5.0, 15.0 - 2.0 * (t - 14.0)), s.delta)

    def modify(n: str, t: float, v: dict[str, float]) -> dict[str, float]:
        if n == "WheelSpeeds" and 14.5 <= t < 16.5:
            return {**v, "WheelSpeedFL": v["WheelSpeedFL"] * (0.5 + 0.5 * math.cos(2 * math.pi * 3 * t)) ** 2}
        return v

    run = run_core(drive_frames(drive, 18.0, modify=modify), 18.0)
    assert_no_unstable(run, "locked wheel in a turn")


def test_spinning_wheel() -> None:
    """The inner rear (driven) wheel spins 40 % fast in the left turn: the speed ignores it
    (within 5 %) and the turn still reads understeer."""

    def modify(n: str, t: float, v: dict[str, float]) -> dict[str, float]:
        return {**v, "WheelSpeedRL": v["WheelSpeedRL"] * 1.4} if n == "WheelSpeeds" and 14.0 <= t < 17.0 else v

    run = run_core(drive_frames(city_drive, CITY_SHORT, modify=modify), CITY_SHORT)
    assert_no_unstable(run, "spinning wheel")
    speeds = [o.speed for o in run.outputs if 14.3 <= o.time < 17.0]
    assert all(abs(s - 15.0) < 0.75 for s in speeds)
    assert run.share(Cvsi.UNDERSTEER, 14.3, 17.0) > 0.9


# --------------------------------------------------------------------------- clock steps


@pytest.mark.parametrize("jump", [-5.0, -0.5, 0.5, 3600.0])
def test_clock_step_in_the_receive_clock(jump: float) -> None:
    """The daemon's receive clock steps (NTP) by `jump` seconds in the turn: frame times and ticks
    jump together. No unstable class; the turn reads understeer again within 1 s."""
    frames, _ = _clean()
    t_jump = 14.0
    shifted = [
        Frame(round(f.timestamp + (jump if f.timestamp >= t_jump else 0.0), 6), f.arbitration_id, f.data)
        for f in frames
    ]
    core = MonitorCore(load_config(None, "default"))
    outputs = []
    i = 0
    for k in range(1, int(CITY_SHORT * RATE) + 1):
        t = k / RATE
        now = t + (jump if t >= t_jump else 0.0)
        while i < len(shifted) and frames[i].timestamp <= t:
            f = shifted[i]
            core.feed(f.timestamp, f.arbitration_id, f.data)
            i += 1
        out, _ = core.tick(now)
        outputs.append((t, out))
    bad = [(t, o.cvsi) for t, o in outputs if o.valid and o.cvsi in UNSTABLE]
    assert not bad, f"clock step {jump}: unstable at {bad[:5]}"
    after = [o.cvsi for t, o in outputs if t_jump + 1.0 <= t <= LEFT_TURN[1]]
    assert sum(c == Cvsi.UNDERSTEER for c in after) / len(after) > 0.9


def test_error_and_remote_frames_are_counted_not_decoded() -> None:
    core = MonitorCore(load_config(None, "default"))
    frames, _ = _clean()
    f = next(x for x in frames if x.arbitration_id == 0x130)
    core.feed(1.0, 0x130, f.data, is_error_frame=True)
    core.feed(1.0, 0x130, b"", is_remote_frame=True)
    core.feed(1.0, 0x7FF, b"\x00")
    stats = core.stats
    assert (stats["error_frames"], stats["remote_frames"], stats["unknown"], stats["frames"]) == (1, 1, 1, 3)
    assert stats["rejections"] == 0


# =========================================================================== the shell: CLI, replay, daemon


def candump_text(frames: Iterable[Frame], offset: float = 1_700_000_000.0) -> str:
    """candump -L lines, formatted here (not with the writer under test)."""
    return "".join(f"({f.timestamp + offset:.6f}) can0 {f.arbitration_id:03X}#{f.data.hex().upper()}\n" for f in frames)


def cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from cvsi_can.cli import main

    try:
        code = main(args)
    except SystemExit as exc:
        code = int(exc.code or 0) if not isinstance(exc.code, str) else 1
    err = capsys.readouterr().err
    return code, err


def _csv_rows(path: Path) -> list[dict[str, str]]:
    import csv

    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------- config error


_BAD_CONFIGS = {
    "bad_toml": ("[vehicle\nmass = 1\n", ""),
    "unknown_key": ("[vehicle]\nmas = 1500.0\n", "vehicle.mas"),
    "out_of_range": ("[loop]\nrate = 5000.0\n", "loop.rate"),
    "missing_dbc": ('[signals]\ndbc = "no-such-file.dbc"\n', "signals.dbc"),
    "dbc_is_a_directory": ('[signals]\ndbc = "."\n', "signals.dbc"),
}


@pytest.mark.parametrize("command", ["replay", "run"])
@pytest.mark.parametrize("case", sorted(_BAD_CONFIGS))
def test_config_error_exits_2_naming_file_and_key(
    command: str, case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A bad --config stops `replay` and `run` before any work: exit 2, one line naming the file and
    the key, no traceback, no output file."""
    text, key = _BAD_CONFIGS[case]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    log = tmp_path / "in.log"
    log.write_text("(1.000000) can0 0C2#0011223344556677\n")
    out = tmp_path / "out.csv"
    args = ["replay", str(log), "--csv", str(out)] if command == "replay" else ["run", "-i", "virtual", "-c", "x"]
    code, err = cli([*args, "--config", str(cfg)], capsys)
    assert code == 2, err
    assert "Traceback" not in err and (key in err) and ("bad.toml" in err or key.startswith("signals"))
    assert not out.exists()


@pytest.mark.parametrize("special", ["fifo", "dev_zero"])
def test_dbc_path_to_a_special_file_is_a_config_error_not_a_hang(special: str, tmp_path: Path) -> None:
    """Paths from config are validated: a DBC that is a FIFO (read blocks forever) or /dev/zero
    (endless) must be refused as "not a regular file", quickly and within bounded memory."""
    if special == "fifo":
        target = tmp_path / "dbc.fifo"
        os.mkfifo(target)
    else:
        target = Path("/dev/zero")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[signals]\ndbc = "{target}"\n')
    code = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))\n"
        "from cvsi_can.config import load_config, ConfigError\n"
        "from cvsi_can.io.dbc import Decoder\n"
        "try:\n"
        "    Decoder(load_config(sys.argv[1]))\n"
        "except ConfigError as exc:\n"
        "    print(exc)\n"
        # (the peak of this process's own memory, VmHWM: ru_maxrss survives exec, so it would
        # report the parent's size where subprocess forks or vforks a large pytest process)
        "    hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM:')]\n"
        "    kb = int(hwm[0]) if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "    print('MAXRSS_MB', kb // 1024)\n"
        "    sys.exit(2)\n"
    )
    try:
        r = subprocess.run([sys.executable, "-c", code, str(cfg)], capture_output=True, text=True, timeout=8)
    except subprocess.TimeoutExpired:
        pytest.fail(f"loading a config whose DBC is {target} hangs")
    assert r.returncode == 2 and "signals.dbc" in r.stdout, (r.returncode, r.stdout, r.stderr[-500:])
    # refused by looking at the path, not by running out of the 1 GiB address-space limit
    assert int(r.stdout.split("MAXRSS_MB")[1]) < 400, r.stdout


# --------------------------------------------------------------------------- replay: log timestamps jumping


@pytest.mark.parametrize(
    "name,shift",
    [("back_5s", -5.0), ("back_jitter", -0.0015), ("forward_1h", 3600.0), ("forward_300ms", 0.3)],
)
def test_replay_of_a_log_whose_timestamps_jump(
    name: str, shift: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A log whose clock jumps back or forward at t = 14 s (a logger's clock set mid-drive): exit 0,
    one CSV row per tick of the gap-limited timeline, no unstable class, the turn still understeer."""
    frames, _ = _clean()
    if name == "back_jitter":  # single frames 1.5 ms early: out of order within the file
        moved = [
            Frame(round(f.timestamp + (shift if i % 7 == 3 else 0.0), 6), f.arbitration_id, f.data)
            for i, f in enumerate(frames)
        ]
    else:
        moved = [
            Frame(round(f.timestamp + (shift if f.timestamp >= 14.0 else 0.0), 6), f.arbitration_id, f.data)
            for f in frames
        ]
    log = tmp_path / f"{name}.log"
    log.write_text(candump_text(moved))
    out_csv = tmp_path / "out.csv"
    code, err = cli(["replay", str(log), "--csv", str(out_csv), "--no-progress"], capsys)
    assert code == 0, err
    rows = _csv_rows(out_csv)
    classes = [int(r["cvsi"]) for r in rows if r["valid"] == "1"]
    assert not [c for c in classes if c in (-1, 4, 5)], f"{name}: unstable class in replay"
    # the clock gap is limited to max_gap (2 s): 34 s of drive plus at most 2 s of gap
    assert CITY_DURATION * RATE - 2 <= len(rows) <= (CITY_DURATION + 2.0) * RATE + 2
    late_turn = [int(r["cvsi"]) for r in rows[-int(16.5 * RATE) : -int(16.0 * RATE)] if r["valid"] == "1"]
    assert late_turn and sum(c == 1 for c in late_turn) / len(late_turn) > 0.9


# --------------------------------------------------------------------------- replay: nothing lost


def test_replay_output_is_complete(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every tick is in the CSV and in the -o log, in order; every CVSI_Status has a good CRC and
    its counter advances by exactly one (no frame lost or repeated)."""
    frames, _ = _clean()
    log = tmp_path / "drive.log"
    log.write_text(candump_text(frames))
    out_log, out_csv = tmp_path / "out.log", tmp_path / "out.csv"
    code, err = cli(["replay", str(log), "-o", str(out_log), "--csv", str(out_csv), "--no-progress"], capsys)
    assert code == 0, err
    rows = _csv_rows(out_csv)
    frames_by_id: dict[int, list[bytes]] = {0x3E0: [], 0x3E1: []}  # CVSI_Status, CVSI_Diag
    for ln in out_log.read_text().splitlines():
        ident, data = ln.split()[2].split("#")
        frames_by_id[int(ident, 16)].append(bytes.fromhex(data))  # KeyError: a frame of another ID
    status, diag = frames_by_id[0x3E0], frames_by_id[0x3E1]
    assert len(rows) == len(status) and abs(len(rows) - CITY_DURATION * RATE) <= 2
    assert len(diag) == -(-len(status) // DIAG_EVERY)  # the first tick's, then every DIAG_EVERY-th
    for can_id, payloads in frames_by_id.items():
        assert all(p[0] == e2e_crc(can_id, p) for p in payloads), hex(can_id)
        counters = [p[1] & 0x0F for p in payloads]
        assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters)), hex(can_id)
    times = [float(r["time"]) for r in rows]
    assert all(b > a for a, b in itertools.pairwise(times))


@pytest.mark.parametrize(
    "line",
    ["(" + "1" * 5000 + ".000000) can0 130#00", "(99999999999999999999.000000) can0 130#00"],
    ids=["ts_5000_digits", "ts_over_int64"],
)
def test_replay_of_fuzzer_crash_lines_fails_cleanly(
    line: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Lines the candump fuzzer found: the replay must end with an error naming FILE:LINE (exit != 0)
    or replay the frame, never a traceback, and never leave a partial output."""
    log = tmp_path / "crash.log"
    log.write_text("(1.000000) can0 0C2#0011223344556677\n" + line + "\n")
    out_csv = tmp_path / "out.csv"
    code, err = cli(["replay", str(log), "--csv", str(out_csv), "--no-progress"], capsys)
    assert "Traceback" not in err
    if code != 0:
        assert f"{log}:2:" in err and not out_csv.exists()


def test_replay_to_an_unwritable_place_fails_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "in.log"
    log.write_text(candump_text(_clean()[0][:500]))
    code, err = cli(["replay", str(log), "--csv", "/proc/cvsi-can-out.csv", "--no-progress"], capsys)
    assert code != 0 and "Traceback" not in err
    code, err = cli(["replay", str(log), "--csv", str(tmp_path / "no" / "such" / "dir" / "x.csv")], capsys)
    assert code != 0


def test_killed_replay_leaves_no_file_that_looks_complete(tmp_path: Path) -> None:
    """SIGKILL in the middle of a `cvsi-can replay` process on a big log (per-frame path, -o and --csv):
    neither output exists afterwards (only hidden .part files may remain), so no truncated output can
    be mistaken for a complete one.  Complements tests/test_replay.py::
    test_killed_replay_leaves_no_complete_looking_output (vectorized path, in-process kill)."""
    frames, _ = _clean()
    one = candump_text(frames)
    log = tmp_path / "big.log"
    with log.open("w") as fh:  # 20 copies of the drive, back to back: 170 k frames, 680 s
        for k in range(20):
            fh.write(candump_text(frames, offset=1_700_000_000.0 + k * (CITY_DURATION + 0.01)) if k else one)
    out_log, out_csv = tmp_path / "out.log", tmp_path / "out.csv"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cvsi_can",
            "replay",
            str(log),
            "-o",
            str(out_log),
            "--csv",
            str(out_csv),
            "--no-progress",
            "--per-frame",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if len([p for p in tmp_path.iterdir() if p.name.endswith(".part")]) >= 2:
            time.sleep(0.3)  # both outputs are open: let the replay get into the log
            break
        time.sleep(0.002)
    assert proc.poll() is None, "the replay ended before it could be killed: make the log bigger"
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert not out_log.exists() and not out_csv.exists()
    assert all(p.name.startswith(".") and p.name.endswith(".part") for p in tmp_path.iterdir() if p != log)


# --------------------------------------------------------------------------- daemon: counters and least privilege


def test_daemon_status_shows_rejected_stale_and_dropped_counts() -> None:
    """Frames with a bad CRC, a silent sensor and a bus without receivers: the daemon's status
    carries the rejection, stale and drop counts (status object and the systemd STATUS= line)."""
    import threading

    import can

    from cvsi_can.daemon import Daemon

    channel = f"cvsi-faults-{os.getpid()}-{time.monotonic_ns()}"
    cfg = load_config(None, "default")
    bus = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    daemon = Daemon(cfg, bus)
    th = threading.Thread(target=daemon.run, daemon=True)
    th.start()
    try:
        _, good = encode("ESP_Sensors", 0, {"YawRate": 1.0, "LateralAccel": 0.1, "LongitudinalAccel": 0.0})
        bad = bytes([good[0] ^ 0xFF]) + good[1:]
        end = time.monotonic() + 10
        while daemon.ticks < 30 and time.monotonic() < end:
            tx.send(can.Message(arbitration_id=0x130, data=bad, is_extended_id=False))
            time.sleep(0.01)
        status = daemon.status
    finally:
        daemon.stop()
        th.join(10)
        tx.shutdown()
        bus.shutdown()
    assert status.core_stats["rejections_by_reason"].get("crc", 0) >= 10
    assert status.core_stats["stale_ticks"] >= 20
    assert status.frames >= 10
    summary = status.summary()
    assert "rejected" in summary and "stale" in summary, summary


_AUDIT = r"""
import os, sys
WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
writes = []
def hook(event, args):
    if event == "open":
        path, mode, flags = args
        text_write = isinstance(mode, str) and any(c in mode for c in "wax+")
        if text_write or (mode is None and isinstance(flags, int) and flags & WRITE):
            if str(path) not in ("/dev/null",):
                writes.append(f"open {path!r} {mode!r} {flags!r}")
    elif event in ("os.mkdir", "os.remove", "os.rename", "os.rmdir", "os.truncate", "os.chmod", "os.symlink",
                   "os.link", "shutil.rmtree", "os.mkfifo"):
        writes.append(f"{event} {args!r}")
sys.addaudithook(hook)
from cvsi_can.cli import main
code = main(["run", "-i", "virtual", "-c", "cvsi-least-privilege"])
caps = [l for l in open("/proc/self/status") if l.startswith("CapEff")][0].split()[1]
print("EXIT", code, "CAPEFF", caps, "WRITES", len(writes))
for w in writes[:20]:
    print("WRITE", w)
"""


def test_daemon_runs_without_capabilities_and_without_writing_any_file(tmp_path: Path) -> None:
    """Least privilege: `cvsi-can run` with an empty capability bounding set (setpriv) and an audit hook
    that records every file opened for writing and every file-system change: it ticks, reports
    READY=1 to systemd, stops cleanly on SIGTERM, and wrote nothing."""
    import shutil

    if shutil.which("setpriv") is None:
        pytest.skip("setpriv (util-linux) is not installed")
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.2)
    env = {**os.environ, "NOTIFY_SOCKET": str(sock_path), "PYTHONDONTWRITEBYTECODE": "1", "HOME": "/nonexistent"}
    cmd = ["setpriv", "--bounding-set=-all", "--inh-caps=-all", "--no-new-privs", sys.executable, "-c", _AUDIT]
    proc = subprocess.Popen(cmd, env=env, cwd="/", stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    messages: list[str] = []
    # SIGTERM once the daemon says READY=1 (setpriv execs, so proc.pid is the daemon): no timer that
    # races with a slow start-up on a loaded machine
    end = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < end and not any("READY=1" in m for m in messages):
        with contextlib.suppress(TimeoutError):
            messages.append(sock.recv(4096).decode())
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    sock.close()
    assert proc.returncode == 0, (out, err[-2000:])
    assert "EXIT 0 CAPEFF 0000000000000000 WRITES 0" in out, out
    assert any("READY=1" in m for m in messages), messages


def test_interface_absent_from_the_start_keeps_ticking_not_available() -> None:
    """The interface is gone before the daemon starts (USB adapter unplugged, `ip link del`): the loop
    still ticks, every output is Valid = 0 with all inputs stale, the status says "bus down", and it
    keeps retrying with back-off.  (Gone mid-run:
    tests/test_daemon.py::test_a_failing_bus_is_reconnected_with_backoff.)"""
    import errno
    import threading

    from cvsi_can.daemon import Daemon

    attempts: list[float] = []

    def factory() -> Any:
        attempts.append(time.monotonic())
        raise OSError(errno.ENODEV, "No such device")

    ticks: list[tuple[TickOutput, bytes]] = []
    daemon = Daemon(load_config(None, "default"), bus_factory=factory, on_tick=lambda o, p: ticks.append((o, p)))
    th = threading.Thread(target=daemon.run, daemon=True)
    th.start()
    end = time.monotonic() + 20
    while len(ticks) < 50 and time.monotonic() < end:
        time.sleep(0.01)
    status = daemon.status
    daemon.stop()
    th.join(10)
    assert not th.is_alive() and len(ticks) >= 50
    assert all(not o.valid and status_ok(p) for o, p in ticks)
    assert status.state == "bus down" and status.bus_state == "down" and status.bus_errors >= 1
    assert len(attempts) >= 2  # it retries


def status_ok(payload: bytes) -> bool:
    st = status(payload)
    return bool(
        payload[0] == e2e_crc(0x3E0, payload)
        and st["Valid"] == 0
        and st["CVSI"] == 15
        and st["StaleYawRate"] == st["StaleSteeringWheelAngle"] == st["StaleWheelSpeed"] == 1
    )


@pytest.mark.parametrize("interface", ["subprocess", "os", "cvsi_can.cli:main"])
def test_bus_interface_from_config_cannot_import_arbitrary_code(
    interface: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Config is data: `[bus] interface` only selects one of python-can's registered interfaces; a
    module or "module:attr" name is refused (exit 2), never imported."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[bus]\ninterface = "{interface}"\nchannel = "x"\n')
    code, err = cli(["run", "--config", str(cfg)], capsys)
    assert code == 2, err
    assert "Traceback" not in err
