"""MonitorCore end to end on real CAN frames of dbc/cvsi.dbc: sample & hold, staleness,
estimator fallback, plausibility, counters, determinism and the CVSI_Status payload."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cvsi_can import model
from cvsi_can.config import Config, load_config
from cvsi_can.core import SLIDE_TIME, MonitorCore, StepContext, StepState, step_values
from cvsi_can.crc import e2e_crc
from cvsi_can.events import episodes
from cvsi_can.params import VehicleParams
from cvsi_can.types import Cvsi, EstimatorKind, Evidence, Sample, TickOutput

DBC = Path(__file__).resolve().parents[1] / "cvsi_can" / "dbc" / "cvsi.dbc"
DB: Any = cantools.database.load_file(str(DBC))
P = VehicleParams()


class Bus:
    """Encodes the default vehicle's input frames (with Counter and CRC) via cantools."""

    def __init__(self) -> None:
        self.counters: dict[str, int] = {}

    def frame(self, name: str, **signals: float) -> tuple[int, bytes]:
        msg = DB.get_message_by_name(name)
        values: dict[str, float] = {s.name: 0.0 for s in msg.signals}
        values.update(signals)
        c = self.counters.get(name, 0)
        values["Counter"] = c
        self.counters[name] = (c + 1) & 0xF
        data = bytearray(msg.encode(values, scaling=True, strict=False))
        data[0] = e2e_crc(msg.frame_id, data)
        return msg.frame_id, bytes(data)


def drive(
    core: MonitorCore,
    duration: float,
    *,
    speed: float,
    steering_deg: float,
    yaw_dps: float | None,
    ay: float | None = 0.0,
    t0: float = 0.0,
    bus: Bus | None = None,
) -> list:
    """Feed frames at the DBC cycle times (10/10/20 ms) and tick at 100 Hz, 5 ms after."""
    bus = bus or Bus()
    outs = []
    kmh = speed * 3.6
    for k in range(round(duration / 0.01)):
        t = t0 + k * 0.01
        core.feed(t, *bus.frame("SteeringWheel", SteeringWheelAngle=steering_deg))
        if yaw_dps is not None or ay is not None:
            core.feed(
                t,
                *bus.frame("ESP_Sensors", YawRate=yaw_dps if yaw_dps is not None else 0.0, LateralAccel=ay or 0.0),
            )
        if k % 2 == 0:
            core.feed(
                t, *bus.frame("WheelSpeeds", WheelSpeedFL=kmh, WheelSpeedFR=kmh, WheelSpeedRL=kmh, WheelSpeedRR=kmh)
            )
        outs.append(core.tick(t + 0.005))
    return outs


@pytest.fixture
def cfg() -> Config:
    return load_config(None, "default")


def test_steady_cornering_gives_eq11_vch2_and_a_valid_frame(cfg: Config) -> None:
    core = MonitorCore(cfg)
    v, delta_deg = 20.0, 45.0
    r = math.degrees(math.radians(delta_deg) * model.yaw_rate_gain(P, v))
    outs = drive(core, 3.0, speed=v, steering_deg=delta_deg, yaw_dps=r, ay=v * math.radians(r))
    out, payload = outs[-1]
    assert out.valid and out.cvsi == Cvsi.UNDERSTEER
    assert out.estimator == EstimatorKind.YAW_RATE
    # the bus quantises: 0.1° steering, 0.01 °/s yaw, 0.05 km/h wheels
    assert out.vch2 == pytest.approx(model.vch2(P), rel=0.01)
    assert out.speed == pytest.approx(v, abs=0.02)
    assert not out.stale and not out.implausible
    dec = DB.decode_message("CVSI_Status", payload, decode_choices=False)
    assert dec["Valid"] == 1 and dec["CVSI"] == 1 and dec["Estimator"] == 1
    assert dec["CharVelocity"] == pytest.approx(25.0, abs=0.2)
    assert dec["VehicleSpeed"] == pytest.approx(v, abs=0.02)
    assert payload[0] == e2e_crc(0x3E0, payload)
    # the alive counter advances per tick
    counters = [DB.decode_message("CVSI_Status", p)["Counter"] for _, p in outs[:20]]
    assert counters == [k & 0xF for k in range(20)]
    s = core.stats
    assert s["frames"] == 300 + 300 + 150 and s["ticks"] == 300 and s["rejections"] == 0


def test_not_available_below_v_min(cfg: Config) -> None:
    core = MonitorCore(cfg)
    out, payload = drive(core, 0.5, speed=1.0, steering_deg=90.0, yaw_dps=1.0)[-1]
    assert not out.valid and out.cvsi is None
    dec = DB.decode_message("CVSI_Status", payload, decode_choices=False)
    assert dec["Valid"] == 0 and dec["CVSI"] == 14  # raw 15 = SNA, physical 15 − 1


def test_stale_yaw_rate_makes_output_invalid_with_stale_bit(cfg: Config) -> None:
    core = MonitorCore(cfg)
    assert core.timeouts["yaw_rate"] == pytest.approx(cfg.loop.stale_factor * 0.010)
    assert core.timeouts["wheel_speed_fl"] == pytest.approx(cfg.loop.stale_factor * 0.020)
    bus = Bus()
    drive(core, 1.0, speed=20.0, steering_deg=0.0, yaw_dps=0.0, bus=bus)
    # now only steering and wheels keep coming: ESP_Sensors stops at t = 1.0
    outs = []
    for k in range(100, 120):
        t = k * 0.01
        core.feed(t, *bus.frame("SteeringWheel", SteeringWheelAngle=0.0))
        if k % 2 == 0:
            core.feed(t, *bus.frame("WheelSpeeds", WheelSpeedFL=72, WheelSpeedFR=72, WheelSpeedRL=72, WheelSpeedRR=72))
        outs.append(core.tick(t + 0.005))
    # last ESP sample at 0.99: still fresh at 0.99 + 0.03, stale after
    fresh = [o for o, _ in outs if o.time <= 0.99 + 0.03 + 1e-9]
    stale = [o for o, _ in outs if o.time > 0.99 + 0.03 + 1e-9]
    assert all(o.valid for o in fresh) and stale
    assert all(not o.valid and "yaw_rate" in o.stale and "lateral_accel" in o.stale for o in stale)
    dec = DB.decode_message("CVSI_Status", outs[-1][1])
    assert dec["StaleYawRate"] == 1 and dec["StaleLateralAccel"] == 1 and dec["Valid"] == 0
    assert dec["StaleWheelSpeed"] == 0 and dec["StaleSteeringWheelAngle"] == 0
    assert core.stats["stale_ticks"] == len(stale)


def test_auto_falls_back_to_lateral_accel_when_yaw_is_stale(cfg: Config) -> None:
    cfg = cfg.replace(
        estimator=dataclasses.replace(cfg.estimator, source="auto"),
        signals=dataclasses.replace(
            cfg.signals,
            sources={
                **cfg.signals.sources,
                "yaw_rate": dataclasses.replace(cfg.signals.sources["yaw_rate"], timeout=0.05),
            },
        ),
    )
    core = MonitorCore(cfg)
    assert core.timeouts["yaw_rate"] == 0.05  # SignalSource.timeout wins over the DBC cycle
    v, delta_deg = 20.0, 45.0
    r = math.degrees(math.radians(delta_deg) * model.yaw_rate_gain(P, v))
    outs = drive(core, 2.0, speed=v, steering_deg=delta_deg, yaw_dps=r, ay=v * math.radians(r))
    assert outs[-1][0].estimator == EstimatorKind.YAW_RATE
    # ESP_Sensors keeps sending, but the yaw rate is SNA (32767): only a_y arrives
    msg = DB.get_message_by_name("ESP_Sensors")
    bus = Bus()
    last = None
    for k in range(200, 400):
        t = k * 0.01
        core.feed(t, *bus.frame("SteeringWheel", SteeringWheelAngle=delta_deg))
        ay = v * math.radians(r)
        values = {"CRC": 0, "Counter": k & 0xF, "YawRate": 0, "LateralAccel": ay, "LongitudinalAccel": 0}
        data = bytearray(msg.encode(values))
        data[2:4] = (32767).to_bytes(2, "little")
        data[0] = e2e_crc(msg.frame_id, data)
        core.feed(t, msg.frame_id, bytes(data))
        if k % 2 == 0:
            kmh = v * 3.6
            wheels = {"WheelSpeedFL": kmh, "WheelSpeedFR": kmh, "WheelSpeedRL": kmh, "WheelSpeedRR": kmh}
            core.feed(t, *bus.frame("WheelSpeeds", **wheels))
        last = core.tick(t + 0.005)[0]
    assert last is not None
    assert last.valid and last.estimator == EstimatorKind.LATERAL_ACCEL
    assert "yaw_rate" in last.stale
    assert last.cvsi == Cvsi.UNDERSTEER
    assert last.vch2 == pytest.approx(model.vch2(P), rel=0.02)
    assert core.stats["rejections_by_signal"].get("yaw_rate:sna", 0) == 200


def test_counts_unknown_error_remote_and_rejected_frames(cfg: Config) -> None:
    core = MonitorCore(cfg)
    core.feed(0.0, 0x123, b"\x00" * 8)
    core.feed(0.0, 0x0, b"", is_error_frame=True)
    core.feed(0.0, 0xC2, b"", is_remote_frame=True)
    fid, data = Bus().frame("SteeringWheel", SteeringWheelAngle=10.0)
    core.feed(0.0, fid, data[:1] + bytes([data[1] ^ 0x40]) + data[2:])  # corrupt: CRC fails
    core.feed(0.0, fid, data[:7])  # wrong DLC
    s = core.stats
    assert (s["frames"], s["unknown"], s["error_frames"], s["remote_frames"]) == (5, 1, 1, 1)
    assert s["rejections_by_reason"] == {"crc": 1, "dlc": 1}
    out, _ = core.tick(0.01)
    assert not out.valid and "steering_wheel_angle" in out.stale  # the rejected frames held nothing


def test_implausible_value_is_flagged(cfg: Config) -> None:
    core = MonitorCore(cfg)
    # 250 °/s passes the DBC range (±300) but no road car yaws like that
    out, payload = drive(core, 0.3, speed=20.0, steering_deg=0.0, yaw_dps=250.0)[-1]
    assert not out.valid and out.implausible == frozenset({"yaw_rate"})
    assert DB.decode_message("CVSI_Status", payload)["ImplausibleYawRate"] == 1
    assert core.stats["implausible_ticks"] > 0


def test_hold_accepts_pre_decoded_samples_and_matches_feed(cfg: Config) -> None:
    a, b = MonitorCore(cfg), MonitorCore(cfg)
    bus = Bus()
    outs_a, outs_b = [], []
    for k in range(150):
        t = k * 0.01
        frames = [
            bus.frame("SteeringWheel", SteeringWheelAngle=30.0 * math.sin(t)),
            bus.frame("ESP_Sensors", YawRate=10.0 * math.sin(t - 0.1), LateralAccel=1.0),
        ]
        if k % 2 == 0:
            frames.append(bus.frame("WheelSpeeds", WheelSpeedFL=60, WheelSpeedFR=60, WheelSpeedRL=60, WheelSpeedRR=60))
        for fid, data in frames:
            a.feed(t, fid, data)
            for s in b.decoder.decode(t, fid, data):
                b.hold(Sample(s.quantity, s.value, s.timestamp))
        outs_a.append(a.tick(t + 0.005))
        outs_b.append(b.tick(t + 0.005))
    assert outs_a == outs_b


def test_reset_forgets_everything_a_drive_left_behind(cfg: Config) -> None:
    """Deterministic: a core that has driven something else (a spin-like yaw, a frozen steering
    wheel, a learned offset), then reset(), gives the very outputs of a fresh core on the same
    frames — no filter, reference, kinematic, stuck-sensor or slide state survives reset()."""
    fresh = MonitorCore(cfg)
    expect = [o for o, _ in drive(fresh, 1.0, speed=15.0, steering_deg=60.0, yaw_dps=12.0, ay=3.0)]
    used = MonitorCore(cfg)
    drive(used, 3.0, speed=25.0, steering_deg=0.0, yaw_dps=20.0, ay=0.0)  # frozen wheel, yaw unexplained
    drive(used, 2.0, speed=10.0, steering_deg=-90.0, yaw_dps=-15.0, ay=-2.0, t0=3.0)
    used.reset()
    got = [o for o, _ in drive(used, 1.0, speed=15.0, steering_deg=60.0, yaw_dps=12.0, ay=3.0)]
    assert got == expect
    assert any(o.valid for o in expect)  # (a drive that was classified, not all "not available")


def test_never_received_is_stale_with_its_dbc_timeout() -> None:
    """Before any frame every input is stale; each times out after loop.stale_factor (3) of
    its message's GenMsgCycleTime in dbc/cvsi.dbc (10 ms steering and ESP, 20 ms wheels)."""
    cfg = load_config(None, "default")
    core = MonitorCore(cfg)
    out, _ = core.tick(0.0)
    assert not out.valid and out.cvsi is None
    wheels = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
    assert out.stale == frozenset(("steering_wheel_angle", "yaw_rate", "lateral_accel", *wheels))
    assert core.timeouts == pytest.approx(
        {"steering_wheel_angle": 0.03, "yaw_rate": 0.03, "lateral_accel": 0.03, **dict.fromkeys(wheels, 0.06)}
    )


any_float = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(any_float, *([any_float] * 7)), min_size=1, max_size=8))
def test_step_is_total(rows: list[tuple[float, ...]]) -> None:
    """The functional core never raises, whatever the held values and tick times."""
    ctx = StepContext.from_config(load_config(None, "default"))
    state = StepState()
    for now, d, fl, fr, rl, rr, yaw, ay in rows:
        state, out = step_values(state, now, d, fl, fr, rl, rr, yaw, ay, frozenset(), frozenset(), ctx)
        assert out.valid == (out.cvsi is not None)


def test_stray_sample_that_passed_the_dbc_checks_is_not_held(cfg: Config) -> None:
    """A yaw rate jumping 100 °/s within 10 ms (within the DBC range, valid CRC and counter)
    is no car's: not held, counted, the quantity implausible for that tick; the genuine
    samples that follow are held again."""
    core = MonitorCore(cfg)
    bus = Bus()
    v, delta_deg = 20.0, 45.0
    r = math.degrees(math.radians(delta_deg) * model.yaw_rate_gain(P, v))
    drive(core, 1.0, speed=v, steering_deg=delta_deg, yaw_dps=r, ay=v * math.radians(r), bus=bus)
    t = 1.0
    core.feed(t, *bus.frame("ESP_Sensors", YawRate=r + 100.0, LateralAccel=v * math.radians(r)))
    out, _ = core.tick(t + 0.005)
    assert not out.valid and out.implausible == frozenset({"yaw_rate"})
    assert core.stats["jump_rejections"] == {"yaw_rate": 1}
    outs = drive(core, 0.2, speed=v, steering_deg=delta_deg, yaw_dps=r, ay=v * math.radians(r), t0=1.01, bus=bus)
    assert all(o.valid and o.cvsi == Cvsi.UNDERSTEER for o, _ in outs)


def test_babbling_sender_makes_the_quantity_implausible(cfg: Config) -> None:
    """Far more samples of one quantity between two ticks than its cycle time allows: a second
    sender on the ID.  Plausible-looking values or not, the quantity is flagged."""
    core = MonitorCore(cfg)
    bus = Bus()
    drive(core, 1.0, speed=20.0, steering_deg=0.0, yaw_dps=0.0, bus=bus)
    for k in range(40):  # 40 frames within one 10 ms tick, all plausible values
        core.feed(1.0 + k * 0.00025, *bus.frame("ESP_Sensors", YawRate=0.01 * k, LateralAccel=0.0))
    out, _ = core.tick(1.005)
    assert not out.valid and "yaw_rate" in out.implausible and "lateral_accel" in out.implausible
    assert core.stats["babble_ticks"]["yaw_rate"] == 1
    out, _ = drive(core, 0.1, speed=20.0, steering_deg=0.0, yaw_dps=0.0, t0=1.01, bus=bus)[-1]
    assert out.valid


def test_stuck_sensor_is_implausible_but_a_hands_off_mu_split_is_still_flagged(cfg: Config) -> None:
    """The steering sensor value bit-identical for seconds is normal on a straight road with
    the hands off; it becomes 'stuck' only when the car's yaw motion changes meanwhile.  A
    µ-split yaw with the wheel held exactly still must still be flagged: an unstable class on
    a frozen wheel needs the kinematics to see a plain slide first (SLIDE_TIME, 5° of
    sideslip: a frozen sensor in a turn must not fake one), so within 0.7 s instead of 0.2 s,
    not available (never a stable class) meanwhile; and a yaw-rate sensor frozen through a turn is flagged
    implausible."""
    rng = np.random.default_rng(8)
    v, kmh = 25.0, 25.0 * 3.6

    def run(yaw_true: Any, steer: Any, freeze_yaw_after: float = math.inf, sliding: bool = False) -> list[Any]:
        core = MonitorCore(cfg)
        bus = Bus()
        outs = []
        frozen = None
        for k in range(800):
            t = k * 0.01
            r = yaw_true(t)
            half = 0.5 * P.track_width * r * 3.6
            yaw_dps = math.degrees(r) + rng.normal(0.0, 0.1)
            if t >= freeze_yaw_after:
                frozen = yaw_dps if frozen is None else frozen
                yaw_dps = frozen
            core.feed(t, *bus.frame("SteeringWheel", SteeringWheelAngle=steer(t)))
            # µ-split: the car rotates about its path, little lateral acceleration yet
            ay = (0.0 if sliding else v * r) + rng.normal(0.0, 0.05)
            core.feed(t, *bus.frame("ESP_Sensors", YawRate=yaw_dps, LateralAccel=ay))
            if k % 2 == 0:
                wheels = {
                    "WheelSpeedFL": kmh - half,
                    "WheelSpeedFR": kmh + half,
                    "WheelSpeedRL": kmh - half,
                    "WheelSpeedRR": kmh + half,
                }
                core.feed(t, *bus.frame("WheelSpeeds", **wheels))
            outs.append(core.tick(t + 0.005)[0])
        return outs

    outs = run(lambda t: 0.0 if t < 5.0 else min(0.25, 1.0 * (t - 5.0)), lambda t: 0.0, sliding=True)
    onset = 5.0 + 0.1  # true yaw reaches ψ̇_thr
    first = next(o.time for o in outs if o.cvsi == Cvsi.STRAIGHT_UNSTABLE)
    # (the slide must have lasted SLIDE_TIME and built up envelope_sideslip: 5° at 0.25 rad/s)
    assert onset <= first <= onset + 0.2 + SLIDE_TIME
    assert all(o.valid for o in outs if o.time < 5.0)
    dwell = cfg.classifier.unstable_dwell  # (the last stable class is reported while it runs)
    assert all(o.cvsi is None or o.cvsi.unstable for o in outs if onset + 0.1 <= o.time < first - dwell - 0.011)
    assert {o.cvsi for o in outs if o.time > first + 0.1} == {Cvsi.STRAIGHT_UNSTABLE}

    def turn(t: float) -> float:  # steering 0 → 45° over 3..4 s; yaw follows (Eq. 9)
        return min(45.0, max(0.0, 45.0 * (t - 3.0)))

    outs = run(lambda t: math.radians(turn(t)) * model.yaw_rate_gain(P, v), turn, freeze_yaw_after=2.0)
    flagged = [o for o in outs if "yaw_rate" in o.implausible]
    assert flagged and not any(o.cvsi is not None and o.cvsi.unstable for o in outs)
    assert all(not o.valid for o in outs if o.time > flagged[0].time)


# --------------------------------------------------------------------------- episodes (cvsi_can.events)


def _tick(t: float, cvsi: Cvsi | None, rate: float = math.nan, evidence: Evidence = Evidence.NONE) -> TickOutput:
    return TickOutput(
        t, cvsi is not None, cvsi, None, None, 20.0 + t, 0.1 * t, 0.01 * t, sideslip_rate=rate, evidence=evidence
    )


def test_episodes_are_runs_of_unstable_ticks_described_by_their_first_tick() -> None:
    seq = [
        _tick(0.00, Cvsi.UNDERSTEER),
        _tick(0.01, Cvsi.HIGH_OVERSTEER, -0.2, Evidence.CONFIRMS),
        _tick(0.02, Cvsi.BREAK_AWAY, 0.5, Evidence.STRONG),
        _tick(0.03, Cvsi.HIGH_OVERSTEER, math.nan, Evidence.CONFIRMS),
        _tick(0.04, None),  # not available ends a run
        _tick(0.05, Cvsi.STRAIGHT_UNSTABLE),  # a run still open at the end
    ]
    eps = episodes(seq)
    assert len(eps) == 2
    a, b = eps
    assert (a.start, a.end, a.ticks) == (0.01, 0.03, 3)
    assert a.cvsi == Cvsi.BREAK_AWAY and a.classes == (Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY)
    assert (a.speed, a.steering_wheel_angle, a.yaw_rate) == (20.01, 0.1 * 0.01, 0.01 * 0.01)
    assert a.max_sideslip_rate == 0.5 and a.evidence == Evidence.STRONG
    assert b.cvsi == Cvsi.STRAIGHT_UNSTABLE and b.ticks == 1 and b.duration == 0.0
    assert math.isnan(b.max_sideslip_rate) and b.evidence == Evidence.NONE
    assert episodes([_tick(0.0, Cvsi.UNDERSTEER), _tick(0.01, Cvsi.OVERSTEER)]) == []


# --------------------------------------------------------------------------- frozen sensors (F20)

# what freezes: (message, its signals whose raw bits stay as they were), per input quantity
_FREEZE = {
    "steering_wheel_angle": ("SteeringWheel", ("SteeringWheelAngle",)),
    "yaw_rate": ("ESP_Sensors", ("YawRate",)),
    "lateral_accel": ("ESP_Sensors", ("LateralAccel",)),
    "esp_frame": ("ESP_Sensors", ("YawRate", "LateralAccel", "LongitudinalAccel")),
    "wheel_speed_fl": ("WheelSpeeds", ("WheelSpeedFL",)),
    "wheel_speed_fr": ("WheelSpeeds", ("WheelSpeedFR",)),
    "wheel_speed_rl": ("WheelSpeeds", ("WheelSpeedRL",)),
    "wheel_speed_rr": ("WheelSpeeds", ("WheelSpeedRR",)),
}
_FREEZE_SCENARIOS = ("slalom", "s-bend", "lane-change", "step-steer", "circle")


def _frozen_frames(
    frames: list[tuple[float, int, bytes]], what: str, t_freeze: float
) -> list[tuple[float, int, bytes]]:
    """The sensor element stops at t_freeze while its ECU keeps sending: its signals' raw bits
    repeat, the alive counter keeps counting and the CRC is recomputed (valid frames)."""
    msg = DB.get_message_by_name(_FREEZE[what][0])
    mask = 0
    for name in _FREEZE[what][1]:
        sig = msg.get_signal_by_name(name)
        mask |= ((1 << sig.length) - 1) << sig.start  # little-endian (Intel) fields
    held = None
    out = []
    for t, fid, data in frames:
        if fid == msg.frame_id:
            word = int.from_bytes(data, "little")
            if t < t_freeze or held is None:
                held = word & mask
            else:
                frame = bytearray(((word & ~mask) | held).to_bytes(8, "little"))
                frame[0] = e2e_crc(fid, frame)
                data = bytes(frame)
        out.append((t, fid, data))
    return out


@pytest.fixture(scope="module")
def freeze_drives() -> dict[str, list[tuple[float, int, bytes]]]:
    from cvsi_can.sim import simulate_drive

    cfg = load_config(None, "default")
    drives = {}
    for name in _FREEZE_SCENARIOS:
        drive = simulate_drive(cfg, name, seed=3, duration=8.0)
        drives[name] = [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in drive.frames]
    return drives


@pytest.mark.parametrize("what", sorted(_FREEZE))
def test_a_frozen_sensor_reads_implausible_never_an_alarm(
    freeze_drives: dict[str, list[tuple[float, int, bytes]]], what: str
) -> None:
    """F20: each input frozen (counter live, CRC valid) at five instants of five stable drives
    — S-bend, lane change and slalom included — raises no unstable tick; a frozen yaw rate,
    lateral acceleration or wheel speed reads implausible within its stuck time (the sensors'
    noise moves a live one by an LSB), a frozen steering wheel once the yaw motion moved."""
    from cvsi_can.core import STUCK_TIME, WHEEL_STUCK_TIME

    cfg = load_config(None, "default")
    checked = ("yaw_rate", "lateral_accel") if what == "esp_frame" else (what,)
    limit = WHEEL_STUCK_TIME if what.startswith("wheel") else max(STUCK_TIME[q] for q in checked)
    for name, frames in freeze_drives.items():
        t0 = frames[0][0]
        for t_freeze in (1.0, 2.5, 4.0, 5.0, 6.0):
            core = MonitorCore(cfg)
            i, k, n = 0, 0, len(frames)
            outs = []
            frozen = _frozen_frames(frames, what, t0 + t_freeze)
            while i < n:
                t = t0 + k / cfg.loop.rate
                while i < n and frozen[i][0] <= t:
                    core.feed(*frozen[i])
                    i += 1
                outs.append(core.tick(t)[0])
                k += 1
            where = f"{what} frozen at {t_freeze} s of {name}"
            assert not [o.time for o in outs if o.cvsi is not None and o.cvsi.unstable], where
            if what != "steering_wheel_angle":
                flagged = [o.time - t0 for o in outs if set(checked) & o.implausible]
                assert flagged, where
                assert flagged[0] <= t_freeze + limit + 0.05, (where, flagged[0])


@pytest.mark.parametrize("v", [10.0, 20.0, 40.0])
def test_the_lagged_reference_sees_the_steering_through_tau_50ms_plus_sigma_over_v(v: float) -> None:
    """A steering step of 0.1 rad: the second reference's steering angle follows it as a
    first-order lag of τ = reference_lag + σ/v (75 ms at 20 m/s, 100 ms at 10 m/s) — the input
    low-pass set to 50 Hz so that it adds only ~3 ms.  Checked at the ticks nearest τ and 3τ
    against 1 − e^(−t/τ) (the lag is exact for a held input and takes the step from the tick
    it arrives on, one tick early), and in steady state the lagged reference is the reference."""
    cfg = load_config(None, "default")
    est = dataclasses.replace(cfg.estimator, filter_cutoff=50.0)
    ctx = StepContext.from_config(cfg.replace(estimator=est))
    tau = est.reference_lag + est.reference_relaxation_length / v
    state = StepState()
    seen: dict[float, float] = {}
    step_at = 1.0
    for k in range(500):
        t = k * 0.001 * 10  # 100 Hz
        delta = 0.1 if t >= step_at else 0.0
        state, _ = step_values(state, t, delta, v, v, v, v, 0.0, 0.0, frozenset(), frozenset(), ctx)
        seen[round(t - step_at, 2)] = state.reference_steering
    for n in (1, 3):
        ts = round(n * tau, 2)
        # (the 3 ms of the input filter: well under a per cent of the step)
        assert seen[ts] == pytest.approx(0.1 * (1.0 - math.exp(-(ts + 0.01) / tau)), abs=0.001), n
    assert seen[3.99] == pytest.approx(0.1, rel=1e-6)
    assert state.reference_lagged.yaw_rate == pytest.approx(state.reference.yaw_rate, rel=1e-3)
