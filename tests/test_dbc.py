"""The DBC files and the compiled signal codecs, checked against cantools' own decoding."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cvsi_can.config import ConfigError, load_config
from cvsi_can.io.dbc import Decoder, SignalCodec, load_dbc, payload_words

ROOT = Path(__file__).resolve().parents[1]
DBC_DIR = ROOT / "cvsi_can" / "dbc"


def _db(name: str) -> Any:
    return cantools.database.load_file(str(DBC_DIR / name), strict=True)


# --------------------------------------------------------------------------- dbc/cvsi.dbc


def test_cvsi_dbc_names_ids_and_rates() -> None:
    db = _db("cvsi.dbc")
    expect = {
        "SteeringWheel": (0xC2, 10, {"SteeringWheelAngle"}),
        "WheelSpeeds": (0x1A0, 20, {"WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR"}),
        "ESP_Sensors": (0x130, 10, {"YawRate", "LateralAccel"}),
        "CVSI_Status": (0x3E0, 10, {"Valid", "CVSI", "CharVelocity", "VehicleSpeed", "Estimator"}),
    }
    for name, (fid, cycle, signals) in expect.items():
        m = db.get_message_by_name(name)
        assert m.frame_id == fid and m.length == 8 and not m.is_extended_frame
        assert m.cycle_time == cycle
        names = {s.name for s in m.signals}
        assert signals <= names
        # every frame carries the docs/method.md §7 end-to-end protection
        crc = m.get_signal_by_name("CRC")
        assert (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
        counter = m.get_signal_by_name("Counter")
        assert counter.length == 4
    units = {
        ("SteeringWheel", "SteeringWheelAngle"): "deg",
        ("WheelSpeeds", "WheelSpeedFL"): "km/h",
        ("ESP_Sensors", "YawRate"): "deg/s",
        ("ESP_Sensors", "LateralAccel"): "m/s^2",
        ("CVSI_Status", "CharVelocity"): "m/s",
        ("CVSI_Status", "VehicleSpeed"): "m/s",
    }
    for (mname, sname), unit in units.items():
        assert db.get_message_by_name(mname).get_signal_by_name(sname).unit == unit


def test_cvsi_status_layout_and_value_table() -> None:
    m = _db("cvsi.dbc").get_message_by_name("CVSI_Status")
    cvsi = m.get_signal_by_name("CVSI")
    assert (cvsi.minimum, cvsi.maximum) == (-1, 5)
    # VAL_ keys are raw values: physical = raw - 1
    labels = {k: str(v) for k, v in cvsi.choices.items()}
    assert labels[15] == "SNA"
    assert labels[0] == "StraightUnstable" and labels[1] == "StraightStable" and labels[6] == "BreakAway"
    assert m.get_signal_by_name("Valid").length == 1
    for group in ("SteeringWheelAngle", "WheelSpeed", "YawRate", "LateralAccel"):
        assert m.get_signal_by_name(f"Stale{group}").length == 1
        assert m.get_signal_by_name(f"Implausible{group}").length == 1
    cv = m.get_signal_by_name("CharVelocity")
    assert cv.is_signed and (cv.minimum, cv.maximum) == (-300, 300)


def test_every_input_signal_has_an_sna_value_outside_its_range() -> None:
    db = _db("cvsi.dbc")
    for mname in ("SteeringWheel", "WheelSpeeds", "ESP_Sensors"):
        for s in db.get_message_by_name(mname).signals:
            if s.name in ("CRC", "Counter"):
                continue
            sna = [k for k, v in (s.choices or {}).items() if str(v) == "SNA"]
            assert sna, s.name
            assert not s.minimum <= sna[0] * s.scale + s.offset <= s.maximum, s.name


# --------------------------------------------------------------------------- dbc/toyota_rav4.dbc


def test_toyota_dbc_matches_the_data_readme() -> None:
    """The table in tests/files/rav4/README.md, transcribed independently."""
    db = _db("toyota_rav4.dbc")
    table = {
        ("KINEMATICS", "YAW_RATE"): (0x24, 1, 10, "big_endian", False, 0.244, -125),
        ("KINEMATICS", "ACCEL_Y"): (0x24, 33, 10, "big_endian", False, 0.03589, -18.375),
        ("STEER_ANGLE_SENSOR", "STEER_ANGLE"): (0x25, 3, 12, "big_endian", True, 1.5, 0),
        ("STEER_ANGLE_SENSOR", "STEER_FRACTION"): (0x25, 39, 4, "big_endian", True, 0.1, 0),
        ("WHEEL_SPEEDS", "WHEEL_SPEED_FR"): (0xAA, 6, 15, "big_endian", False, 0.01, -67.67),
        ("WHEEL_SPEEDS", "WHEEL_SPEED_FL"): (0xAA, 22, 15, "big_endian", False, 0.01, -67.67),
        ("WHEEL_SPEEDS", "WHEEL_SPEED_RR"): (0xAA, 38, 15, "big_endian", False, 0.01, -67.67),
        ("WHEEL_SPEEDS", "WHEEL_SPEED_RL"): (0xAA, 54, 15, "big_endian", False, 0.01, -67.67),
    }
    for (mname, sname), (fid, start, length, order, signed, scale, offset) in table.items():
        m = db.get_message_by_name(mname)
        s = m.get_signal_by_name(sname)
        assert m.frame_id == fid and m.length == 8
        assert (s.start, s.length, s.byte_order, s.is_signed) == (start, length, order, signed)
        assert s.scale == pytest.approx(scale) and s.offset == pytest.approx(offset)
        # about 83 Hz measured (4974 frames in 60 s): 12 ms
        assert m.cycle_time == 12


# --------------------------------------------------------------------------- codecs vs cantools


def _one_signal_db(start: int, length: int, big: bool, signed: bool, scale: float, offset: float) -> Any:
    order = 0 if big else 1
    sign = "-" if signed else "+"
    text = (
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: X\n\n'
        f"BO_ 291 M: 8 X\n SG_ S : {start}|{length}@{order}{sign} ({scale!r},{offset!r}) [0|0] \"\" X\n\n"
    )
    db: Any = cantools.database.load_string(text, database_format="dbc", strict=False)
    return db


@st.composite
def layouts(draw: st.DrawFn) -> tuple[int, int, bool, bool]:
    big = draw(st.booleans())
    length = draw(st.integers(1, 64))
    lsb = draw(st.integers(0, 64 - length))  # bit position in the payload integer
    if big:
        msb = lsb + length - 1
        start = (7 - msb // 8) * 8 + msb % 8  # DBC Motorola start bit (MSB, sawtooth)
    else:
        start = lsb
    signed = draw(st.booleans()) and length >= 2
    return start, length, big, signed


@settings(max_examples=150, deadline=None)
@given(
    layout=layouts(),
    scale=st.sampled_from([1.0, 0.01, 0.244, 1.5, -0.5]),
    offset=st.sampled_from([0.0, -67.67, 125.0]),
    payloads=st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=8),
)
def test_codec_equals_cantools_on_random_payloads(
    layout: tuple[int, int, bool, bool], scale: float, offset: float, payloads: list[bytes]
) -> None:
    start, length, big, signed = layout
    db = _one_signal_db(start, length, big, signed, scale, offset)
    signal = db.messages[0].signals[0]
    codec = SignalCodec.from_cantools(signal, 8)
    assert codec.byteorder == ("big" if big else "little")
    words = payload_words(np.frombuffer(b"".join(payloads), np.uint8).reshape(-1, 8), codec.byteorder)
    raws = codec.raw(words)
    phys = codec.physical(raws)
    for k, data in enumerate(payloads):
        word = int.from_bytes(data, codec.byteorder)
        assert int(words[k]) == word
        want_raw = db.decode_message(291, data, scaling=False)["S"]
        assert codec.signed_raw(word) == want_raw
        assert int(raws[k]) == codec.raw(word)
        want = db.decode_message(291, data, decode_choices=False)["S"]
        assert codec.decode(word) == pytest.approx(want, rel=1e-12, abs=1e-9 * max(1.0, abs(scale) * 2.0**length))
        assert float(phys[k]) == pytest.approx(codec.decode(word), rel=1e-12, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_toyota_signals_equal_cantools(payload: bytes) -> None:
    db = _db("toyota_rav4.dbc")
    for m in db.messages:
        want = m.decode(payload, decode_choices=False)
        word = int.from_bytes(payload, "big")
        for s in m.signals:
            codec = SignalCodec.from_cantools(s, m.length)
            assert codec.decode(word) == pytest.approx(want[s.name], abs=1e-9), s.name


@settings(max_examples=60, deadline=None)
@given(layout=layouts(), value=st.floats(-1e6, 1e6, allow_nan=False))
def test_codec_encode_insert_round_trip_through_cantools(layout: tuple[int, int, bool, bool], value: float) -> None:
    start, length, big, signed = layout
    db = _one_signal_db(start, length, big, signed, 0.5, 0.0)
    codec = SignalCodec.from_cantools(db.messages[0].signals[0], 8)
    raw = codec.raw_from_physical(value)
    data = codec.insert(0, raw).to_bytes(8, codec.byteorder)
    got = db.decode_message(291, data, decode_choices=False)["S"]
    lo = -(2 ** (length - 1)) * 0.5 if signed else 0.0
    hi = (2 ** (length - 1) - 1) * 0.5 if signed else (2**length - 1) * 0.5
    assert got == pytest.approx(min(max(value, lo), hi), abs=0.25 + 1e-9)


def test_codec_range_bounds_admit_decimal_limits() -> None:
    """780 deg at 0.1 deg/bit is raw 7800; 7800 * 0.1 = 780.0000000000001 must still be in range."""
    m = _db("cvsi.dbc").get_message_by_name("SteeringWheel")
    c = SignalCodec.from_cantools(m.get_signal_by_name("SteeringWheelAngle"), 8)
    assert c.in_range(7800) and c.in_range((-7800) & c.mask)
    assert not c.in_range(7801) and not c.in_range((-7801) & c.mask)
    assert c.sna == frozenset({32767})
    arr = np.array([7800, 7801, (-7800) & c.mask, (-7801) & c.mask], dtype=np.uint64)
    assert c.in_range(arr).tolist() == [True, False, True, False]


def test_codec_rejects_float_signals_and_overflowing_layouts() -> None:
    text = (
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: X\n\nBO_ 291 M: 8 X\n SG_ F : 0|32@1- (1,0) [0|0] "" X\n\n'
        "SIG_VALTYPE_ 291 F : 1;\n"
    )
    db: Any = cantools.database.load_string(text, database_format="dbc", strict=False)
    with pytest.raises(ConfigError, match="float"):
        SignalCodec.from_cantools(db.messages[0].signals[0], 8)
    db2 = _one_signal_db(0, 16, False, False, 1.0, 0.0)
    with pytest.raises(ConfigError, match="does not fit"):
        SignalCodec.from_cantools(db2.messages[0].signals[0], 1)


def test_payload_words_short_frames_and_shape_check() -> None:
    p = np.array([[1, 2, 3], [0xFF, 0, 0x80]], dtype=np.uint8)
    assert payload_words(p, "little").tolist() == [int.from_bytes(bytes(r), "little") for r in p]
    assert payload_words(p, "big").tolist() == [int.from_bytes(bytes(r), "big") for r in p]
    with pytest.raises(ValueError):
        payload_words(np.zeros((2, 9), np.uint8), "big")


def test_load_dbc_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read DBC"):
        load_dbc(tmp_path / "missing.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc\n")
    with pytest.raises(ConfigError, match=r"bad\.dbc"):
        load_dbc(bad)


def test_decoder_builds_for_shipped_profiles() -> None:
    for name in ("default", "toyota-rav4"):
        d = Decoder(load_config(None, name))
        assert len(d.frame_ids) == 3
        for q in ("steering_wheel_angle", "wheel_speed_fl", "yaw_rate", "lateral_accel"):
            ct = d.cycle_time(q)
            assert ct is not None and 0.005 <= ct <= 0.02 and math.isfinite(ct)
