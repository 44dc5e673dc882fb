"""CVSI_Status encoder (docs/method.md §7), CRC vectors, and round trips of every signal through the DBC."""

from __future__ import annotations

import math
import pickle
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cvsi_can.classifier import CVSI_NOT_AVAILABLE
from cvsi_can.config import ConfigError, load_config
from cvsi_can.crc import crc8_sae_j1850, e2e_crc
from cvsi_can.io.dbc import Decoder, Encoder
from cvsi_can.params import QUANTITIES
from cvsi_can.types import Cvsi, EstimatorKind, Evidence, TickOutput

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "cvsi.dbc"
DB: Any = cantools.database.load_file(str(DBC))
STATUS = DB.get_message_by_name("CVSI_Status")
# CVSI's value table, written out from docs/method.md §6 / paper Table 3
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
        (1e-4, 0.0),  # √ = 0.01 m/s: below half the 0.05 m/s LSB
        (0.03**2, 0.05),  # 0.6 LSB rounds up
        (-(2.5**2), -2.5),
    ],
)
def test_char_velocity_is_signed_root_and_saturates(enc: Encoder, vch2: float, expect: float) -> None:
    assert decode(enc.encode(tick(vch2=vch2)))["CharVelocity"] == pytest.approx(expect, abs=1e-9)


@pytest.mark.parametrize("vch2", [None, math.nan])
def test_char_velocity_sna_when_undefined(enc: Encoder, vch2: float | None) -> None:
    assert decode(enc.encode(tick(vch2=vch2)), scaling=False, decode_choices=False)["CharVelocity"] == 8191


@pytest.mark.parametrize(
    ("speed", "raw"), [(0.0, 0), (15.0, 300), (100.0, 2000), (200.0, 4000), (250.0, 4000), (-1.0, 0), (math.nan, 4095)]
)
def test_vehicle_speed_extremes_and_sna(enc: Encoder, speed: float, raw: int) -> None:
    assert decode(enc.encode(tick(speed=speed)), scaling=False, decode_choices=False)["VehicleSpeed"] == raw


@pytest.mark.parametrize(
    ("rate", "raw"),
    [(0.0, 0), (0.3, 30), (-0.3, -30), (0.004, 0), (-0.006, -1), (1.26, 126), (5.0, 126), (-5.0, -127),
     (math.inf, 127), (math.nan, 127)],
)  # fmt: skip
def test_sideslip_rate_saturates_and_sna_when_unavailable(enc: Encoder, rate: float, raw: int) -> None:
    """SideslipRate: 0.01 rad/s, signed 8 bits, DBC range [−1.27, 1.26]; raw 127 = SNA (kinematics
    unavailable: no a_y or ψ̇, or too slow)."""
    got = decode(enc.encode(tick(sideslip_rate=rate)), scaling=False, decode_choices=False)["SideslipRate"]
    assert got == raw


@pytest.mark.parametrize(
    ("evidence", "bit"),
    [(Evidence.UNAVAILABLE, 0), (Evidence.NONE, 0), (Evidence.CONFIRMS, 1), (Evidence.STRONG, 1),
     (Evidence.CONTRADICTED, 0)],
)  # fmt: skip
def test_kinematic_evidence_bit(enc: Encoder, evidence: Evidence, bit: int) -> None:
    assert decode(enc.encode(tick(evidence=evidence)))["KinematicEvidence"] == bit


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
        tick(cvsi=Cvsi.NEUTRAL, vch2=1e9, speed=33.35, transient=True),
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
        {
            "Valid": "1",
            "CVSI": "Oversteer",
            "CharVelocity": "-20.0 m/s",
            "VehicleSpeed": "15.0 m/s",
            "Estimator": "YawRate",
        },
        {"Valid": "0", "CVSI": "SNA", "CharVelocity": "SNA", "VehicleSpeed": "SNA", "StaleYawRate": "1"},
        {"Valid": "1", "CVSI": "Neutral", "CharVelocity": "300.0 m/s", "VehicleSpeed": "33.35 m/s", "Transient": "1"},
        {"Valid": "1", "CVSI": "BreakAway", "CharVelocity": "-10.0 m/s", "Estimator": "LateralAccel"},
        {"Valid": "1", "CVSI": "StraightUnstable", "CharVelocity": "SNA", "VehicleSpeed": "8.0 m/s"},
    ]
    for k, (g, e) in enumerate(zip(got, expect, strict=True)):
        assert g["Counter"] == str(k)
        for key, value in e.items():
            assert g[key] == value, (k, key, g)
        data = bytes.fromhex(lines[k].split("#")[1])
        assert int(g["CRC"]) == bitwise_crc8_j1850(bytes([0xE0, 0x03]) + data[1:])


# --------------------------------------------------------------------------- fast path vs cantools


GROUP_SIGNALS = {
    "steering_wheel_angle": "SteeringWheelAngle",
    "wheel_speed": "WheelSpeed",
    "yaw_rate": "YawRate",
    "lateral_accel": "LateralAccel",
}


def reference_frame(msg: Any, out: TickOutput, counter: int, data_id: int | None) -> bytes:
    """CVSI_Status for ``out`` built with cantools ``Message.encode`` from docs/method.md §7 and the DBC alone.

    Saturation is done on physical values here (cantools then scales and rounds);
    ``data_id`` None = the message has no CRC.
    """
    sig = {s.name: s for s in msg.signals}

    def clamp(name: str, value: float) -> float:
        return max(float(sig[name].minimum), min(float(sig[name].maximum), value))

    valid = bool(out.valid) and out.cvsi is not None
    stale = {"wheel_speed" if q.startswith("wheel_speed") else q for q in out.stale}
    implausible = {"wheel_speed" if q.startswith("wheel_speed") else q for q in out.implausible}
    values: dict[str, Any] = {
        "CRC": 0,
        "Counter": counter % 16,
        "Valid": int(valid),
        "CVSI": float(int(out.cvsi)) if valid and out.cvsi is not None else "SNA",
        "Estimator": int(out.estimator),
        "Transient": int(out.transient),
        "LowExcitation": int(out.low_excitation),
    }
    for group, suffix in GROUP_SIGNALS.items():
        values[f"Stale{suffix}"] = int(group in stale)
        values[f"Implausible{suffix}"] = int(group in implausible)
    vch2 = out.vch2
    if vch2 is None or math.isnan(vch2):
        values["CharVelocity"] = "SNA"
    else:
        vch = math.copysign(math.sqrt(abs(vch2)), vch2)
        values["CharVelocity"] = clamp("CharVelocity", max(-300.0, min(300.0, vch)))
    values["VehicleSpeed"] = clamp("VehicleSpeed", out.speed) if math.isfinite(out.speed) else "SNA"
    if "SideslipRate" in sig:
        rate = out.sideslip_rate
        values["SideslipRate"] = clamp("SideslipRate", rate) if math.isfinite(rate) else "SNA"
    if "KinematicEvidence" in sig:
        values["KinematicEvidence"] = int(out.evidence in (Evidence.CONFIRMS, Evidence.STRONG))
    data = bytearray(msg.encode({name: values[name] for name in sig}, scaling=True, strict=True))
    if data_id is not None:
        data[0] = bitwise_crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + bytes(data[1:8]))
    return bytes(data)


def ties(scale: float, offset: float, count: int) -> st.SearchStrategy[float]:
    """Physical values whose raw is (mostly exactly) k + 0.5: rounding must be half to even."""
    return st.integers(0, count).map(lambda k: (k + 0.5) * scale + offset)


TIES = st.one_of(ties(0.01, 0.0, 9000), ties(0.02, -0.5, 4000), ties(0.05, 0.0, 1800))  # scales of both DBCs
ODD_FLOATS = [0.0, -0.0, 1e-300, -1e-300, 1e-4, 89999.99, 90000.0, 90000.01, -90000.0, 1e308, -1e308, 99.995, 100.005]
VCH2 = st.one_of(
    st.none(),
    st.floats(),
    st.sampled_from([*ODD_FLOATS, math.inf, -math.inf, math.nan]),
    st.floats(-1e5, 1e5),
    st.tuples(TIES, st.booleans()).map(lambda t: -t[0] * t[0] if t[1] else t[0] * t[0]),  # √ gives the tie back
)
SPEED = st.one_of(
    st.floats(), st.sampled_from([*ODD_FLOATS, math.inf, -math.inf, math.nan]), st.floats(-10.0, 120.0), TIES
)
NAMES = st.frozensets(st.sampled_from((*QUANTITIES, "wheel_speed")), max_size=4)
TICKS = st.builds(
    TickOutput,
    time=st.just(0.0),
    valid=st.booleans(),
    cvsi=st.one_of(st.none(), st.sampled_from(Cvsi)),
    vch2=VCH2,
    q=st.none(),
    speed=SPEED,
    estimator=st.sampled_from(EstimatorKind),
    stale=NAMES,
    implausible=NAMES,
    transient=st.booleans(),
    low_excitation=st.booleans(),
    sideslip_rate=st.one_of(st.floats(), st.floats(-2.0, 2.0), ties(0.01, 0.0, 120)),
    evidence=st.sampled_from(Evidence),
)
DEFAULT = load_config(None, "default")


@settings(max_examples=150, deadline=None)
@given(st.lists(TICKS, min_size=1, max_size=20))
def test_encoder_equals_cantools_reference(outs: list[TickOutput]) -> None:
    enc = Encoder(DEFAULT)
    for k, out in enumerate(outs):
        assert enc.encode(out) == reference_frame(STATUS, out, k, 0x3E0), out


# A CVSI_Status laid out differently: Motorola fields (one spans three bytes), a 12-bit
# speed, a CharVelocity offset, no LowExcitation signal.
MIXED_DBC = """VERSION ""

NS_ :

BS_:

BU_: CVSI

BO_ 1000 CVSI_Status: 8 CVSI
{crc} SG_ Counter : 11|4@0+ (1,0) [0|15] "" Vector__XXX
 SG_ Estimator : 14|2@0+ (1,0) [0|3] "" Vector__XXX
 SG_ Valid : 15|1@0+ (1,0) [0|1] "" Vector__XXX
 SG_ StaleSteeringWheelAngle : 16|1@1+ (1,0) [0|1] "" Vector__XXX
 SG_ StaleWheelSpeed : 17|1@0+ (1,0) [0|1] "" Vector__XXX
 SG_ StaleYawRate : 18|1@1+ (1,0) [0|1] "" Vector__XXX
 SG_ StaleLateralAccel : 19|1@0+ (1,0) [0|1] "" Vector__XXX
 SG_ CVSI : 20|4@1+ (1,-1) [-1|5] "" Vector__XXX
 SG_ ImplausibleSteeringWheelAngle : 24|1@1+ (1,0) [0|1] "" Vector__XXX
 SG_ ImplausibleWheelSpeed : 25|1@1+ (1,0) [0|1] "" Vector__XXX
 SG_ ImplausibleYawRate : 26|1@0+ (1,0) [0|1] "" Vector__XXX
 SG_ ImplausibleLateralAccel : 27|1@1+ (1,0) [0|1] "" Vector__XXX
 SG_ Transient : 28|1@0+ (1,0) [0|1] "" Vector__XXX
 SG_ CharVelocity : 35|16@0- (0.02,-0.5) [-300|300] "m/s" Vector__XXX
 SG_ VehicleSpeed : 51|12@0+ (0.05,0) [0|100] "m/s" Vector__XXX

VAL_ 1000 CVSI 15 "SNA" ;
VAL_ 1000 CharVelocity 32767 "SNA" ;
VAL_ 1000 VehicleSpeed 4095 "SNA" ;
"""


@pytest.fixture(scope="module", params=[True, False], ids=["crc", "no-crc"])
def mixed(request: Any, tmp_path_factory: Any) -> tuple[Encoder, Any, int | None]:
    crc = request.param
    d = tmp_path_factory.mktemp("mixed")
    line = ' SG_ CRC : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n' if crc else ""
    (d / "mixed.dbc").write_text(MIXED_DBC.format(crc=line))
    (d / "c.toml").write_text('[output]\ndbc = "mixed.dbc"\n')
    db: Any = cantools.database.load_file(str(d / "mixed.dbc"))  # strict: no overlapping signals
    msg = db.get_message_by_name("CVSI_Status")
    return Encoder(load_config(d / "c.toml")), msg, 1000 if crc else None


@settings(max_examples=60, deadline=None)
@given(outs=st.lists(TICKS, min_size=1, max_size=20))
def test_motorola_layout_equals_cantools_reference(
    mixed: tuple[Encoder, Any, int | None], outs: list[TickOutput]
) -> None:
    enc, msg, data_id = mixed
    enc.counter = 0
    for k, out in enumerate(outs):
        assert enc.encode(out) == reference_frame(msg, out, k, data_id), out


def test_fields_sharing_bits_across_byte_orders_are_rejected(tmp_path: Path) -> None:
    # Intel bit 15 is Motorola bit 15 (Valid): the two cannot both be written
    clash = MIXED_DBC.format(crc="").replace("Transient : 28|1@0+", "Transient : 15|1@1+")
    (tmp_path / "clash.dbc").write_text(clash)
    (tmp_path / "c.toml").write_text('[output]\ndbc = "clash.dbc"\n')
    with pytest.raises(ConfigError, match="Valid and Transient share bits"):
        Encoder(load_config(tmp_path / "c.toml"))


QUANTITY_SETS = st.frozensets(st.sampled_from(QUANTITIES), max_size=4)


def _pack_args(out: TickOutput) -> tuple[Any, ...]:
    """StatusPacker.pack's arguments for ``out`` (the step kernel's codes and masks)."""
    valid = out.valid and out.cvsi is not None
    return (
        int(out.cvsi) if valid and out.cvsi is not None else CVSI_NOT_AVAILABLE,
        int(out.estimator),
        sum(1 << i for i, q in enumerate(QUANTITIES) if q in out.stale),
        sum(1 << i for i, q in enumerate(QUANTITIES) if q in out.implausible),
        out.transient,
        out.low_excitation,
        int(out.evidence),
        math.nan if out.vch2 is None else out.vch2,
        out.speed,
        out.sideslip_rate,
    )


@settings(max_examples=100, deadline=None)
@given(outs=st.lists(TICKS, min_size=1, max_size=20), stale=st.lists(QUANTITY_SETS, min_size=20, max_size=20))
def test_pack_of_the_kernel_fields_is_encode(
    mixed: tuple[Encoder, Any, int | None], outs: list[TickOutput], stale: list[frozenset[str]]
) -> None:
    """StatusPacker.pack (the block tick's path: codes, masks) gives encode's bytes, on both
    layouts, the alive counter advancing alike."""
    for enc in (Encoder(DEFAULT), mixed[0]):
        twin = pickle.loads(pickle.dumps(enc))  # the same counter, its own packer
        for out, names in zip(outs, stale, strict=False):
            implausible = frozenset(q for q in out.implausible if q in QUANTITIES)
            fields = {f: getattr(out, f) for f in TickOutput._fields}
            out = TickOutput(**{**fields, "stale": names, "implausible": implausible})
            packer = twin.packer()
            assert packer.payload(packer.pack(*_pack_args(out))) == enc.encode(out), out
