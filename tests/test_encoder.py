"""CVSI_Status encoder (SPEC §7), CRC vectors, and round trips of every signal through the DBC."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import cantools
import pytest

from cvsi_can.config import load_config
from cvsi_can.crc import crc8_sae_j1850, e2e_crc
from cvsi_can.io.dbc import Decoder, Encoder
from cvsi_can.types import Cvsi, EstimatorKind, TickOutput

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "cvsi.dbc"
DB: Any = cantools.database.load_file(str(DBC))
STATUS = DB.get_message_by_name("CVSI_Status")
# CVSI's value table, written out from SPEC §6 / paper Table 3
LABELS = {
    -1: "StraightUnstable",
    0: "StraightStable",
    1: "Understeer",
    2: "Neutral",
    3: "Oversteer",
    4: "HighOversteer",
    5: "BreakAway",
}


def bitwise_crc8_j1850(data: bytes) -> int:
    """Independent bit-by-bit CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def tick(**kw: Any) -> TickOutput:
    base: dict[str, Any] = {"time": 0.0, "valid": True, "cvsi": Cvsi.UNDERSTEER, "vch2": 625.0, "q": 0.4, "speed": 15.0}
    base.update(kw)
    return TickOutput(**base)


def decode(data: bytes, **kw: Any) -> dict[str, Any]:
    return dict(STATUS.decode(data, **kw))


@pytest.fixture()
def enc() -> Encoder:
    return Encoder(load_config(None, "default"))


# --------------------------------------------------------------------------- CRC


def test_spec_crc_vectors() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert bitwise_crc8_j1850(b"123456789") == 0x4B
    assert e2e_crc(0x3E0, bytes([0x00, 1, 2, 3, 4, 5, 6, 7])) == 0x67
    assert bitwise_crc8_j1850(bytes([0xE0, 0x03, 1, 2, 3, 4, 5, 6, 7])) == 0x67


def test_every_frame_carries_the_spec_crc_and_a_wrapping_counter(enc: Encoder) -> None:
    assert enc.can_id == 0x3E0 and not enc.is_extended_id
    counters = []
    for k in range(35):
        data = enc.encode(tick(vch2=100.0 + k))
        assert len(data) == 8
        assert data[0] == bitwise_crc8_j1850(bytes([0xE0, 0x03]) + data[1:])
        counters.append(decode(data)["Counter"])
    assert counters == [k % 16 for k in range(35)]


def test_data_id_and_can_id_overrides(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[output]\ncan_id = 0x3F0\ndata_id = 0x1234\n")
    enc = Encoder(load_config(p))
    assert enc.can_id == 0x3F0
    data = enc.encode(tick())
    assert data[0] == bitwise_crc8_j1850(bytes([0x34, 0x12]) + data[1:])


# --------------------------------------------------------------------------- fields


@pytest.mark.parametrize("cls", list(Cvsi))
def test_cvsi_classes_round_trip(enc: Encoder, cls: Cvsi) -> None:
    d = decode(enc.encode(tick(cvsi=cls)), decode_choices=False)
    assert d["Valid"] == 1 and d["CVSI"] == int(cls)
    assert str(decode(enc.encode(tick(cvsi=cls)))["CVSI"]) == LABELS[int(cls)]


@pytest.mark.parametrize("out", [tick(valid=False, cvsi=None), tick(valid=False), tick(valid=True, cvsi=None)])
def test_not_available_is_valid_0_and_cvsi_sna(enc: Encoder, out: TickOutput) -> None:
    raw = decode(enc.encode(out), scaling=False, decode_choices=False)
    assert raw["Valid"] == 0 and raw["CVSI"] == 15
    assert str(decode(enc.encode(out))["CVSI"]) == "SNA"


@pytest.mark.parametrize(
    ("vch2", "expect"),
    [
        (625.0, 25.0),
        (-400.0, -20.0),
        (0.0, 0.0),
        (300.0**2, 300.0),
        (1e12, 300.0),  # neutral steer: saturates
        (-1e12, -300.0),
        (math.inf, 300.0),
        (-math.inf, -300.0),
        (1e-4, 0.01),
        (-(2.5**2), -2.5),
    ],
)
def test_char_velocity_is_signed_root_and_saturates(enc: Encoder, vch2: float, expect: float) -> None:
    assert decode(enc.encode(tick(vch2=vch2)))["CharVelocity"] == pytest.approx(expect, abs=0.005)


@pytest.mark.parametrize("vch2", [None, math.nan])
def test_char_velocity_sna_when_undefined(enc: Encoder, vch2: float | None) -> None:
    assert decode(enc.encode(tick(vch2=vch2)), scaling=False, decode_choices=False)["CharVelocity"] == 32767


@pytest.mark.parametrize(
    ("speed", "raw"), [(0.0, 0), (15.0, 1500), (100.0, 10000), (150.0, 10000), (-1.0, 0), (math.nan, 65535)]
)
def test_vehicle_speed_extremes_and_sna(enc: Encoder, speed: float, raw: int) -> None:
    assert decode(enc.encode(tick(speed=speed)), scaling=False, decode_choices=False)["VehicleSpeed"] == raw


def test_status_bits(enc: Encoder) -> None:
    names = {
        "steering_wheel_angle": "SteeringWheelAngle",
        "wheel_speed": "WheelSpeed",
        "yaw_rate": "YawRate",
        "lateral_accel": "LateralAccel",
    }
    d = decode(enc.encode(tick()), decode_choices=False)
    assert all(d[f"Stale{n}"] == 0 and d[f"Implausible{n}"] == 0 for n in names.values())
    assert d["Transient"] == 0 and d["LowExcitation"] == 0 and d["Estimator"] == 0
    for group, name in names.items():
        d = decode(enc.encode(tick(valid=False, stale=frozenset({group}))), decode_choices=False)
        assert {k for k, v in d.items() if k.startswith("Stale") and v} == {f"Stale{name}"}
        d = decode(enc.encode(tick(implausible=frozenset({group}))), decode_choices=False)
        assert {k for k, v in d.items() if k.startswith("Implausible") and v} == {f"Implausible{name}"}
    # a single wheel named by the core still sets the shared wheel-speed bit
    d = decode(enc.encode(tick(valid=False, stale=frozenset({"wheel_speed_rl"}))), decode_choices=False)
    assert d["StaleWheelSpeed"] == 1
    d = decode(enc.encode(tick(transient=True, low_excitation=True, estimator=EstimatorKind.LATERAL_ACCEL)))
    assert d["Transient"] == 1 and d["LowExcitation"] == 1 and str(d["Estimator"]) == "LateralAccel"


# --------------------------------------------------------------------------- input signals round trip


INPUTS = [
    ("SteeringWheel", "SteeringWheelAngle", "steering_wheel_angle", math.pi / 180),
    ("ESP_Sensors", "YawRate", "yaw_rate", math.pi / 180),
    ("ESP_Sensors", "LateralAccel", "lateral_accel", 1.0),
    ("WheelSpeeds", "WheelSpeedFL", "wheel_speed_fl", 1 / 3.6),
    ("WheelSpeeds", "WheelSpeedFR", "wheel_speed_fr", 1 / 3.6),
    ("WheelSpeeds", "WheelSpeedRL", "wheel_speed_rl", 1 / 3.6),
    ("WheelSpeeds", "WheelSpeedRR", "wheel_speed_rr", 1 / 3.6),
]


@pytest.mark.parametrize(("message", "signal", "quantity", "si"), INPUTS)
def test_input_signals_round_trip_at_extremes_and_sna(message: str, signal: str, quantity: str, si: float) -> None:
    dec = Decoder(load_config(None, "default"))
    m = DB.get_message_by_name(message)
    s = m.get_signal_by_name(signal)
    sna = next(k for k, v in s.choices.items() if str(v) == "SNA")
    cases = [(s.minimum, True), (s.maximum, True), (0.5 * (s.minimum + s.maximum) + s.scale, True), (sna, False)]
    for counter, (value, ok) in enumerate(cases):
        base = {x.name: 0 for x in m.signals} | {"Counter": counter}
        data = bytearray(m.encode(base | {signal: value}, scaling=ok, strict=False))
        data[0] = e2e_crc(m.frame_id, data)
        got = {x.quantity: x.value for x in dec.decode(counter * 0.01, m.frame_id, bytes(data))}
        if ok:
            assert got[quantity] == pytest.approx(value * si, rel=1e-9, abs=1e-12)
        else:
            assert quantity not in got
    assert dec.rejections == {(quantity, "sna"): 1}


# --------------------------------------------------------------------------- cantools CLI


def _parse_cantools_decode(text: str) -> list[dict[str, str]]:
    frames = []
    for block in re.findall(r"CVSI_Status\((.*?)\)\s*$", text, flags=re.S | re.M):
        fields = {}
        for item in block.split(","):
            if ":" in item:
                k, v = item.split(":", 1)
                fields[k.strip()] = v.strip()
        frames.append(fields)
    return frames


def test_output_decodes_with_python_m_cantools(enc: Encoder) -> None:
    """Our frames, as candump -L lines, through cantools' own command line."""
    outs = [
        tick(cvsi=Cvsi.OVERSTEER, vch2=-400.0, speed=15.0, estimator=EstimatorKind.YAW_RATE),
        tick(valid=False, cvsi=None, vch2=None, speed=math.nan, stale=frozenset({"yaw_rate"})),
        tick(cvsi=Cvsi.NEUTRAL, vch2=1e9, speed=33.33, transient=True),
        tick(cvsi=Cvsi.BREAK_AWAY, vch2=-100.0, speed=20.0, estimator=EstimatorKind.LATERAL_ACCEL),
        tick(cvsi=Cvsi.STRAIGHT_UNSTABLE, vch2=None, speed=8.0),
    ]
    lines = [f"({1.0 + 0.01 * k:.6f}) vcan0 {enc.can_id:03X}#{enc.encode(o).hex().upper()}" for k, o in enumerate(outs)]
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    got = _parse_cantools_decode(proc.stdout)
    assert len(got) == len(outs), proc.stdout
    expect = [
        {"Valid": "1", "CVSI": "Oversteer", "CharVelocity": "-20.0 m/s", "VehicleSpeed": "15.0 m/s",
         "Estimator": "YawRate"},
        {"Valid": "0", "CVSI": "SNA", "CharVelocity": "SNA", "VehicleSpeed": "SNA", "StaleYawRate": "1"},
        {"Valid": "1", "CVSI": "Neutral", "CharVelocity": "300.0 m/s", "VehicleSpeed": "33.33 m/s", "Transient": "1"},
        {"Valid": "1", "CVSI": "BreakAway", "CharVelocity": "-10.0 m/s", "Estimator": "LateralAccel"},
        {"Valid": "1", "CVSI": "StraightUnstable", "CharVelocity": "SNA", "VehicleSpeed": "8.0 m/s"},
    ]
    for k, (g, e) in enumerate(zip(got, expect, strict=True)):
        assert g["Counter"] == str(k)
        for key, value in e.items():
            assert g[key] == value, (k, key, g)
        data = bytes.fromhex(lines[k].split("#")[1])
        assert int(g["CRC"]) == bitwise_crc8_j1850(bytes([0xE0, 0x03]) + data[1:])
