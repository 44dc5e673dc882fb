"""Decoder: SI/ISO conversion, profiles for other cars, and every rejection reason."""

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
from cvsi_can.crc import e2e_crc
from cvsi_can.io.dbc import Decoder

ROOT = Path(__file__).resolve().parents[1]
FILES = Path(__file__).resolve().parent / "files"
DB: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
DEG = math.pi / 180.0


def frame(message: str, counter: int = 0, *, crc: bool = True, db: Any = DB, **values: float) -> tuple[int, bytes]:
    """A frame of ``message`` with the given physical values (others 0), valid CRC and counter."""
    m = db.get_message_by_name(message)
    full: dict[str, float] = {s.name: 0 for s in m.signals}
    full.update(values)
    if "Counter" in full:
        full["Counter"] = counter
    data = bytearray(m.encode(full, strict=False))
    if crc and "CRC" in full:
        data[0] = e2e_crc(m.frame_id, data)
    return m.frame_id, bytes(data)


def values(samples: list[Any]) -> dict[str, float]:
    return {s.quantity: s.value for s in samples}


@pytest.fixture()
def dec() -> Decoder:
    return Decoder(load_config(None, "default"))


# --------------------------------------------------------------------------- conversion


def test_default_profile_decodes_to_si(dec: Decoder) -> None:
    fid, data = frame("SteeringWheel", SteeringWheelAngle=-90.0)
    out = dec.decode(1.0, fid, data)
    assert [(s.quantity, s.timestamp) for s in out] == [("steering_wheel_angle", 1.0)]
    assert out[0].value == pytest.approx(-math.pi / 2)
    fid, data = frame("ESP_Sensors", YawRate=12.5, LateralAccel=-3.25)
    v = values(dec.decode(1.0, fid, data))
    assert v == {"yaw_rate": pytest.approx(12.5 * DEG), "lateral_accel": pytest.approx(-3.25)}
    fid, data = frame("WheelSpeeds", WheelSpeedFL=36.0, WheelSpeedFR=72.0, WheelSpeedRL=108.0, WheelSpeedRR=0.0)
    v = values(dec.decode(1.0, fid, data))
    want = {"wheel_speed_fl": 10.0, "wheel_speed_fr": 20.0, "wheel_speed_rl": 30.0, "wheel_speed_rr": 0.0}
    assert v == pytest.approx(want)
    assert not dec.rejections


def test_frame_ids_filters_and_cycle_times(dec: Decoder) -> None:
    assert dec.frame_ids == frozenset({0xC2, 0x130, 0x1A0})
    assert dec.can_filters() == [
        {"can_id": 0xC2, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x130, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x1A0, "can_mask": 0x7FF, "extended": False},
    ]
    assert dec.cycle_time("steering_wheel_angle") == pytest.approx(0.010)
    assert dec.cycle_time("wheel_speed_rr") == pytest.approx(0.020)
    assert dec.cycle_time("yaw_rate") == pytest.approx(0.010)
    assert dec.cycle_time("nonsense") is None


def test_unknown_ids_and_extended_twins_yield_the_shared_empty_list(dec: Decoder) -> None:
    a = dec.decode(0.0, 0x7FF, b"\x00" * 8)
    b = dec.decode(0.0, 0x123, b"")
    fid, data = frame("SteeringWheel", SteeringWheelAngle=1.0)
    c = dec.decode(0.0, fid, data, is_extended_id=True)  # 29-bit 0xC2 is another frame
    assert a == b == c == [] and a is b is c
    assert not dec.rejections


def test_vw_style_profile_sign_bits_g_and_rad_per_s() -> None:
    """A user's car from a TOML file only (tests/files/vw_style.toml)."""
    cfg = load_config(FILES / "vw_style.toml")
    assert cfg.vehicle.tyre_radius == 0.30
    dec = Decoder(cfg)
    vw: Any = cantools.database.load_file(str(FILES / "vw_style.dbc"))
    # steering: magnitude 123.4 deg, VZ = 1 means negative (right turn)
    fid, data = frame("LWI_01", counter=0, db=vw, LWI_Lenkradwinkel=123.4, LWI_VZ_Lenkradwinkel=1, LWI_BZ=0)
    assert values(dec.decode(0.0, fid, data)) == {"steering_wheel_angle": pytest.approx(-123.4 * DEG)}
    fid, data = frame("LWI_01", db=vw, LWI_Lenkradwinkel=10.0, LWI_VZ_Lenkradwinkel=0, LWI_BZ=1)
    assert values(dec.decode(0.01, fid, data)) == {"steering_wheel_angle": pytest.approx(10.0 * DEG)}
    # yaw rate with its own sign bit, lateral accel in g
    fid, data = frame("ESP_02", db=vw, ESP_Gierrate=20.0, ESP_VZ_Gierrate=1, ESP_Querbeschleunigung=0.5)
    v = values(dec.decode(0.0, fid, data))
    assert v["yaw_rate"] == pytest.approx(-20.0 * DEG)
    assert v["lateral_accel"] == pytest.approx(0.5 * 9.80665, abs=0.01 * 9.80665)
    # wheel angular speed x tyre radius 0.30 m
    fid, data = frame("ESP_Wheel_Omega", db=vw, Omega_VL=50.0, Omega_VR=51.0, Omega_HL=49.0, Omega_HR=0.0)
    v = values(dec.decode(0.0, fid, data))
    want = {"wheel_speed_fl": 15.0, "wheel_speed_fr": 15.3, "wheel_speed_rl": 14.7, "wheel_speed_rr": 0.0}
    assert v == pytest.approx(want)
    # only LWI_01 has the counter the profile names: a repeat there is a duplicate
    fid, data = frame("LWI_01", db=vw, LWI_Lenkradwinkel=10.0, LWI_BZ=1)
    assert dec.decode(0.02, fid, data) == []
    assert dec.rejections == {("steering_wheel_angle", "counter"): 1}
    # ... while ESP_02 repeats unchecked
    fid, data = frame("ESP_02", db=vw, ESP_Gierrate=20.0)
    assert len(dec.decode(0.02, fid, data)) == 2
    assert len(dec.decode(0.04, fid, data)) == 2
    # "sna" is case-insensitive in VAL_; other labels ("Init", "Fehler") are not SNA
    fid, data = frame("ESP_02", db=vw, ESP_Gierrate=163.83)
    assert values(dec.decode(0.06, fid, data)).keys() == {"lateral_accel"}
    assert dec.rejections[("yaw_rate", "sna")] == 1


def test_unit_conversions_mph_rpm_rad_g(tmp_path: Path) -> None:
    cfg_text = """
profile = "default"
[vehicle]
tyre_radius = 0.25
[signals.steering_wheel_angle]
unit = "rad"
[signals.wheel_speed_fl]
unit = "mph"
[signals.wheel_speed_fr]
unit = "rpm"
[signals.wheel_speed_rl]
unit = "m/s"
[signals.yaw_rate]
unit = "rad/s"
sign = -1
[signals.lateral_accel]
unit = "g"
"""
    p = tmp_path / "c.toml"
    p.write_text(cfg_text)
    dec = Decoder(load_config(p))
    fid, data = frame("SteeringWheel", SteeringWheelAngle=2.0)
    assert values(dec.decode(0.0, fid, data)) == {"steering_wheel_angle": pytest.approx(2.0)}
    fid, data = frame("WheelSpeeds", WheelSpeedFL=10.0, WheelSpeedFR=600.0 / 2, WheelSpeedRL=12.0, WheelSpeedRR=36.0)
    v = values(dec.decode(0.0, fid, data))
    assert v["wheel_speed_fl"] == pytest.approx(4.4704)
    assert v["wheel_speed_fr"] == pytest.approx(300.0 * 2 * math.pi / 60 * 0.25)
    assert v["wheel_speed_rl"] == pytest.approx(12.0)
    assert v["wheel_speed_rr"] == pytest.approx(10.0)
    fid, data = frame("ESP_Sensors", YawRate=0.5, LateralAccel=0.4)
    v = values(dec.decode(0.0, fid, data))
    assert v["yaw_rate"] == pytest.approx(-0.5)
    assert v["lateral_accel"] == pytest.approx(0.4 * 9.80665)


@pytest.mark.parametrize(
    ("toml", "key", "match"),
    [
        ('[signals.yaw_rate]\nmessage = "ESP_Sensorz"\n', "signals.yaw_rate.message", "ESP_Sensors"),
        ('[signals.yaw_rate]\nsignal = "YawRat"\n', "signals.yaw_rate.signal", "YawRate"),
        ('[signals.yaw_rate]\nsign_signal = "Nope"\n', "signals.yaw_rate.sign_signal", "Nope"),
        ('[signals]\ndbc = "nowhere.dbc"\n', "signals.dbc", "cannot read DBC"),
    ],
)
def test_profile_mistakes_name_key_and_what_exists(tmp_path: Path, toml: str, key: str, match: str) -> None:
    p = tmp_path / "c.toml"
    p.write_text(toml)
    with pytest.raises(ConfigError, match=match) as err:
        Decoder(load_config(p))
    assert err.value.key == key


def test_crc_signal_elsewhere_than_byte_0_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text('[signals]\ncrc_signal = "Counter"\n')
    with pytest.raises(ConfigError, match="byte 0"):
        Decoder(load_config(p))


# --------------------------------------------------------------------------- rejections


def test_reject_dlc(dec: Decoder) -> None:
    fid, data = frame("ESP_Sensors", YawRate=1.0)
    assert dec.decode(0.0, fid, data[:7]) == []
    assert dec.decode(0.0, fid, data + b"\x00") == []
    assert dec.rejections == {("yaw_rate", "dlc"): 2, ("lateral_accel", "dlc"): 2}


def test_reject_crc(dec: Decoder) -> None:
    fid, data = frame("WheelSpeeds", WheelSpeedFL=50.0)
    bad = bytes([data[0] ^ 0x01]) + data[1:]
    assert dec.decode(0.0, fid, bad) == []
    corrupted = data[:3] + bytes([data[3] ^ 0x40]) + data[4:]
    assert dec.decode(0.0, fid, corrupted) == []
    assert dict(dec.rejections) == {(f"wheel_speed_{w}", "crc"): 2 for w in ("fl", "fr", "rl", "rr")}
    assert len(dec.decode(0.0, fid, data)) == 4  # the intact frame passes


def test_reject_counter_step_and_duplicates(dec: Decoder) -> None:
    def send(t: float, counter: int) -> int:
        fid, data = frame("SteeringWheel", counter, SteeringWheelAngle=5.0)
        return len(dec.decode(t, fid, data))

    assert send(0.00, 14) == 1  # first frame: accepted whatever its counter
    assert send(0.01, 15) == 1
    assert send(0.02, 0) == 1  # wraps 15 -> 0
    assert send(0.03, 0) == 0  # repeated counter: a duplicated frame
    assert send(0.04, 1) == 1
    assert send(0.05, 3) == 1  # one frame lost (step 2 <= max_counter_jump 3): this one is good
    assert send(0.06, 2) == 0  # a step back: a reordered (old) frame
    assert send(0.07, 3) == 1  # resynchronised on the new value
    assert send(0.08, 9) == 0  # step 6 > max_counter_jump
    assert send(0.09, 10) == 1
    assert send(1.00, 2) == 1  # after a long gap (> stale_factor cycles) anything restarts
    assert dec.rejections == {("steering_wheel_angle", "counter"): 3}


def test_crc_failure_does_not_advance_the_counter(dec: Decoder) -> None:
    fid, d0 = frame("SteeringWheel", 0)
    _, d1 = frame("SteeringWheel", 1)
    _, d2 = frame("SteeringWheel", 2)
    assert len(dec.decode(0.00, fid, d0)) == 1
    assert dec.decode(0.01, fid, bytes([d1[0] ^ 0xFF]) + d1[1:]) == []
    _, d1_again = frame("SteeringWheel", 1)
    assert len(dec.decode(0.02, fid, d2)) == 1  # 0 -> 2: frame 1 lost to the CRC, 2 is good
    # the corrupted frame never advanced the counter: a late copy of 1 is a step back
    assert dec.decode(0.03, fid, d1_again) == []
    assert dec.rejections == {("steering_wheel_angle", "crc"): 1, ("steering_wheel_angle", "counter"): 1}


def test_reject_sna(dec: Decoder) -> None:
    m = DB.get_message_by_name("ESP_Sensors")
    raw = {s.name: 0 for s in m.signals}
    raw["YawRate"] = 32767
    data = bytearray(m.encode(raw, scaling=False, strict=False))
    data[0] = e2e_crc(m.frame_id, data)
    assert values(dec.decode(0.0, m.frame_id, bytes(data))) == {"lateral_accel": 0.0}
    assert dec.rejections == {("yaw_rate", "sna"): 1}


def test_reject_range(dec: Decoder) -> None:
    # 780 deg is the DBC maximum and passes; 780.1 deg (raw 7801) does not
    fid, ok = frame("SteeringWheel", 0, SteeringWheelAngle=780.0)
    _, bad = frame("SteeringWheel", 1, SteeringWheelAngle=780.1)
    _, bad_neg = frame("SteeringWheel", 2, SteeringWheelAngle=-3000.0)
    assert values(dec.decode(0.00, fid, ok)) == {"steering_wheel_angle": pytest.approx(780 * DEG)}
    assert dec.decode(0.01, fid, bad) == []
    assert dec.decode(0.02, fid, bad_neg) == []
    assert dec.rejections == {("steering_wheel_angle", "range"): 2}


def test_reject_range_on_one_summand_rejects_the_sum() -> None:
    """Toyota: STEER_FRACTION raw -8 (-0.8 deg) is outside its [-0.7|0.7]."""
    dec = Decoder(load_config(None, "toyota-rav4"))
    db: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "toyota_rav4.dbc"))
    m = db.get_message_by_name("STEER_ANGLE_SENSOR")
    good = m.encode({"STEER_ANGLE": -3.0, "STEER_FRACTION": -0.7, "CHECKSUM": 0})
    bad = m.encode({"STEER_ANGLE": -2, "STEER_FRACTION": -8, "CHECKSUM": 0}, scaling=False, strict=False)
    assert values(dec.decode(0.0, 0x25, good)) == {"steering_wheel_angle": pytest.approx(-3.7 * DEG)}
    assert dec.decode(0.01, 0x25, bad) == []
    assert dec.rejections == {("steering_wheel_angle", "range"): 1}


def test_multiplexed_signal_only_on_its_page(tmp_path: Path) -> None:
    (tmp_path / "mux.dbc").write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: X\n\n'
        "BO_ 512 Mux: 8 X\n"
        ' SG_ Page M : 0|8@1+ (1,0) [0|255] "" X\n'
        ' SG_ Yaw m1 : 8|16@1- (0.01,0) [-300|300] "deg/s" X\n'
        ' SG_ Other m2 : 8|16@1- (1,0) [0|0] "" X\n\n'
    )
    (tmp_path / "c.toml").write_text(
        'profile = "default"\n[signals.yaw_rate]\ndbc = "mux.dbc"\nmessage = "Mux"\nsignal = "Yaw"\n'
    )
    dec = Decoder(load_config(tmp_path / "c.toml"))
    assert 512 in dec.frame_ids
    page1 = bytes([1]) + (1000).to_bytes(2, "little") + bytes(5)
    page2 = bytes([2]) + (1000).to_bytes(2, "little") + bytes(5)
    assert values(dec.decode(0.0, 512, page1)) == {"yaw_rate": pytest.approx(10.0 * DEG)}
    assert dec.decode(0.0, 512, page2) == []
    assert not dec.rejections


def test_no_nan_or_inf_from_any_payload(dec: Decoder) -> None:
    rng = np.random.default_rng(1)
    for fid in sorted(dec.frame_ids):
        for payload in rng.integers(0, 256, size=(300, 8), dtype=np.uint8):
            for s in dec.decode(0.0, fid, bytes(payload)):
                assert math.isfinite(s.value)
    # random payloads almost never carry a valid CRC
    assert sum(v for (_q, r), v in dec.rejections.items() if r == "crc") > 0


# --------------------------------------------------------------------------- vectorized path


@st.composite
def frame_sequences(draw: st.DrawFn) -> list[tuple[float, bytes]]:
    n = draw(st.integers(1, 40))
    t = 0.0
    counter = draw(st.integers(0, 15))
    out = []
    for _ in range(n):
        t += draw(st.sampled_from([0.0, 0.005, 0.01, 0.01, 0.01, 0.2]))
        counter = (counter + draw(st.sampled_from([0, 1, 1, 1, 1, 2]))) % 16
        yaw = draw(st.sampled_from([0.0, 12.5, -299.99, 300.0, 310.0, 327.67]))
        _, data = frame("ESP_Sensors", counter, YawRate=yaw, LateralAccel=1.0)
        kind = draw(st.sampled_from(["ok", "ok", "ok", "crc", "short"]))
        if kind == "crc":
            data = bytes([data[0] ^ 0x5A]) + data[1:]
        elif kind == "short":
            data = data[:6]
        out.append((t, data))
    return out


@settings(max_examples=60, deadline=None)
@given(seqs=st.lists(frame_sequences(), min_size=1, max_size=2))
def test_decode_arrays_matches_decode(seqs: list[list[tuple[float, bytes]]]) -> None:
    cfg = load_config(None, "default")
    one, many = Decoder(cfg), Decoder(cfg)
    fid = 0x130
    base = 0.0
    for seq in seqs:  # consecutive batches keep the counter history
        want: dict[str, list[tuple[float, float]]] = {}
        for t, data in seq:
            for s in one.decode(base + t, fid, data):
                want.setdefault(s.quantity, []).append((s.timestamp, s.value))
        ts = np.array([base + t for t, _ in seq])
        payloads = np.zeros((len(seq), 8), np.uint8)
        lengths = np.array([len(d) for _, d in seq])
        for k, (_t, d) in enumerate(seq):
            payloads[k, : len(d)] = np.frombuffer(d, np.uint8)
        got = many.decode_arrays(fid, ts, payloads, lengths=lengths)
        for q in ("yaw_rate", "lateral_accel"):
            gt, gv = got[q]
            w = want.get(q, [])
            assert gt.tolist() == [x[0] for x in w]
            assert gv.tolist() == [x[1] for x in w]  # bit-identical
        base = float(ts[-1])
    assert many.rejections == one.rejections
    assert many.decode_arrays(0x7FF, np.zeros(1), np.zeros((1, 8), np.uint8)) == {}


@settings(max_examples=40, deadline=None)
@given(seqs=st.lists(frame_sequences(), min_size=1, max_size=3), one_length=st.booleans())
def test_decode_words_is_decode_arrays_on_words(seqs: list[list[tuple[float, bytes]]], one_length: bool) -> None:
    cfg = load_config(None, "default")
    by_arrays, by_words = Decoder(cfg), Decoder(cfg)
    fid = 0x130
    base = 0.0
    for seq in seqs:
        if one_length:  # (the replay's uniform blocks: one length for every frame)
            seq = [(t, d) for t, d in seq if len(d) == 8] or [(0.0, frame("ESP_Sensors", 0, YawRate=1.0)[1])]
        ts = np.array([base + t for t, _ in seq])
        payloads = np.zeros((len(seq), 8), np.uint8)
        lengths = np.array([len(d) for _, d in seq])
        for k, (_t, d) in enumerate(seq):
            payloads[k, : len(d)] = np.frombuffer(d, np.uint8)
        want = by_arrays.decode_arrays(fid, ts, payloads, lengths=lengths)
        got = by_words.decode_words(fid, ts, payloads.view("<u8").reshape(-1), lengths=8 if one_length else lengths)
        assert [q for q, _, _ in got] == list(want)
        for q, rows, values in got:
            wt, wv = want[q]
            assert (ts if rows is None else ts[rows]).tolist() == wt.tolist()
            assert values.tolist() == wv.tolist()
            if rows is None:  # "every frame kept" (the replay then shares one list of their times)
                assert wt.size == ts.size
        base = float(ts[-1])
    assert by_words.rejections == by_arrays.rejections
    assert by_words.decode_words(0x7FF, np.zeros(1), np.zeros(1, "<u8"), lengths=8) == []


def test_decode_words_says_every_frame_kept() -> None:
    dec = Decoder(load_config(None, "default"))
    frames = [frame("ESP_Sensors", k % 16, YawRate=0.5 * k, LateralAccel=1.0)[1] for k in range(20)]
    words = np.frombuffer(b"".join(frames), dtype="<u8")
    ts = np.arange(20) * 0.01
    got = dec.decode_words(0x130, ts, words, lengths=8)
    assert [(q, rows) for q, rows, _ in got] == [("yaw_rate", None), ("lateral_accel", None)]
    # a CRC error drops that frame for both quantities: then the rows are a mask
    bad = words.copy()
    bad[3] ^= np.uint64(0x5A)
    got = Decoder(load_config(None, "default")).decode_words(0x130, ts, bad, lengths=8)
    for _q, rows, values in got:
        assert rows is not None and np.flatnonzero(~rows).tolist() == [3] and values.size == 19


def _vw_with_counters(tmp_path: Path, yaw_counter: str, accel_counter: str) -> Path:
    text = (FILES / "vw_style.toml").read_text()
    for q, name in (("yaw_rate", yaw_counter), ("lateral_accel", accel_counter)):
        text = text.replace(f"[signals.{q}]\n", f'[signals.{q}]\ncounter_signal = "{name}"\n')
    path = tmp_path / "vw_counters.toml"
    path.write_text(text.replace('dbc = "vw_style.dbc"', f'dbc = "{FILES / "vw_style.dbc"}"', 1))
    return path


def test_per_message_counter_names(tmp_path: Path) -> None:
    """VW names each message's alive counter (LWI_BZ, ESP_02_BZ): a source may name its own."""
    dec = Decoder(load_config(_vw_with_counters(tmp_path, "ESP_02_BZ", "ESP_02_BZ")))
    vw: Any = cantools.database.load_file(str(FILES / "vw_style.dbc"))
    fid, data = frame("ESP_02", db=vw, ESP_Gierrate=20.0, ESP_02_BZ=4)
    assert len(dec.decode(0.00, fid, data)) == 2
    assert dec.decode(0.02, fid, data) == []  # the repeat is now caught: a duplicated frame
    assert dec.rejections == {("yaw_rate", "counter"): 1, ("lateral_accel", "counter"): 1}


def test_quantities_of_one_message_must_agree_on_its_counter(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="ESP_02"):
        Decoder(load_config(_vw_with_counters(tmp_path, "ESP_02_BZ", "LWI_BZ")))
