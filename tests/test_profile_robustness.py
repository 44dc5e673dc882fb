"""Profiles that catch their own mistakes (issue 14, item 1): one test per finding of the
Fusion-style trial, each on a DBC of its own in tests/files/oem/.

* invalid raw values named in value tables other than "SNA", and the profile's ``invalid`` key;
* a quality / validity signal per quantity (``quality = { signal, ok }``): implausible, in the
  decoder, the core, replay (both paths) and the daemon's status line;
* the output ID used by another ECU: config error, replay report, the daemon stops sending;
* messages without a cycle time: a warning at load, the measured cycle time reported;
* ``counter_signal = ""`` and the other special values documented.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from cvsi_can import core as core_module
from cvsi_can.config import Config, ConfigError, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.daemon import Daemon
from cvsi_can.io.candump import format_line
from cvsi_can.io.dbc import INVALID_VALUE_NAMES, NO_CYCLE_TIME_TIMEOUT, Decoder, is_invalid_label
from cvsi_can.io.output_id import OutputIdWatch, watches
from cvsi_can.replay import ReplayOptions, replay_file

ROOT = Path(__file__).resolve().parents[1]
OEM = Path(__file__).resolve().parent / "files" / "oem"
PROFILE = (OEM / "profile.toml").read_text(encoding="utf-8")
DOCS = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")


def db_of(name: str) -> Any:
    return cantools.database.load_file(str(OEM / name))


def write_profile(tmp_path: Path, dbc: str, extra: dict[str, str] | None = None, tail: str = "") -> Path:
    """tests/files/oem/profile.toml on ``dbc``, with ``extra[table]`` lines added to ``[table]``."""
    text = PROFILE.replace("[signals]\n", f'[signals]\ndbc = "{OEM / dbc}"\n', 1)
    for table, lines in (extra or {}).items():
        header = f"[{table}]\n"
        assert header in text, table
        text = text.replace(header, header + lines.rstrip("\n") + "\n", 1)
    path = tmp_path / "my_car.toml"
    path.write_text(text + tail, encoding="utf-8")
    return path


def raw_frame(db: Any, message: str, **raw: int) -> tuple[int, bytes]:
    """A frame of ``message`` from raw values (others 0)."""
    m = db.get_message_by_name(message)
    full = {s.name: 0 for s in m.signals}
    full.update(raw)
    return m.frame_id, bytes(m.encode(full, scaling=False, strict=False))


def phys_frame(db: Any, message: str, **values: float) -> tuple[int, bytes]:
    m = db.get_message_by_name(message)
    full: dict[str, float] = {s.name: 0 for s in m.signals}
    full.update(values)
    return m.frame_id, bytes(m.encode(full, strict=False))


# ------------------------------------------------------------------ a steady corner at 20 m/s

STEER = {"SteWhlRelInit_An_Sns": 30.0, "SteWhlAnInit_B_Stat": 1}
WHEELS = {"WhlFl_W_Meas": 72.0, "WhlFr_W_Meas": 73.0, "WhlRl_W_Meas": 72.0, "WhlRr_W_Meas": 73.0}
YAW = {"VehYaw_W_Actl": 0.09, "VehYawWActl_D_Qf": 3, "VehLatAcc_A_Actl": 1.8, "VehLatAccActl_D_Qf": 3}


def drive(
    db: Any, seconds: float, *, yaw_qf: Any = None, steer_init: Any = None, steer_period: float = 0.01
) -> list[tuple[float, int, bytes]]:
    """(t, id, data) of a steady corner: steering every ``steer_period``, yaw 10 ms, wheels 20 ms.

    ``yaw_qf(t)`` / ``steer_init(t)`` give the quality raw value at ``t`` (default: OK)."""
    frames: list[tuple[float, int, bytes]] = []
    t0 = 1_700_000_000.0
    for k in range(round(seconds / 0.01)):
        t = round(k * 0.01, 6)
        yaw = dict(YAW, VehYawWActl_D_Qf=yaw_qf(t) if yaw_qf else 3)
        frames.append((t0 + t, *phys_frame(db, "Yaw_Data_FD1", **yaw)))
        if k % round(steer_period / 0.01) == 0:
            steer = dict(STEER, SteWhlAnInit_B_Stat=steer_init(t) if steer_init else 1)
            frames.append((t0 + t + 0.001, *phys_frame(db, "SteeringPinion_Data", **steer)))
        if k % 2 == 0:
            frames.append((t0 + t + 0.002, *phys_frame(db, "WheelSpeed_CG1", **WHEELS)))
    return frames


def write_log(path: Path, frames: list[tuple[float, int, bytes]]) -> Path:
    path.write_text("".join(format_line(t, "can0", i, d) for t, i, d in frames), encoding="ascii")
    return path


def tick_through(core: MonitorCore, frames: list[tuple[float, int, bytes]], rate: float = 100.0) -> list[Any]:
    """Feed ``frames`` and tick at ``rate`` on their clock; the outputs."""
    outs = []
    t = frames[0][0]
    i = 0
    end = frames[-1][0]
    while t <= end:
        while i < len(frames) and frames[i][0] <= t:
            core.feed(frames[i][0], frames[i][1], frames[i][2])
            i += 1
        outs.append(core.tick(t)[0])
        t += 1.0 / rate
    return outs


# ====================================================================== 1. invalid raw values

INVALID_CASES = [
    # (message, signal, raw, quantity, its value-table name): every raw inside the DBC [min|max]
    ("SteeringPinion_Data", "SteWhlRelInit_An_Sns", 32767, "steering_wheel_angle", "Invalid"),
    ("SteeringPinion_Data", "SteWhlRelInit_An_Sns", 32766, "steering_wheel_angle", "Init"),
    ("Yaw_Data_FD1", "VehYaw_W_Actl", 65535, "yaw_rate", "Faulty"),
    ("Yaw_Data_FD1", "VehYaw_W_Actl", 65534, "yaw_rate", "NoDataExists"),
    ("Yaw_Data_FD1", "VehLatAcc_A_Actl", 4095, "lateral_accel", "Fault"),
    ("Yaw_Data_FD1", "VehLatAcc_A_Actl", 4094, "lateral_accel", "Unknown"),
    ("WheelSpeed_CG1", "WhlFl_W_Meas", 32767, "wheel_speed_fl", "SNA"),
    ("WheelSpeed_CG1", "WhlFr_W_Meas", 32767, "wheel_speed_fr", "Not available"),
    ("WheelSpeed_CG1", "WhlRl_W_Meas", 32767, "wheel_speed_rl", "Error"),
]


@pytest.mark.parametrize(("message", "signal", "raw", "quantity", "label"), INVALID_CASES)
def test_value_table_names_beyond_sna_mark_invalid_raw_values(
    tmp_path: Path, message: str, signal: str, raw: int, quantity: str, label: str
) -> None:
    db = db_of("invalid_names.dbc")
    sig = db.get_message_by_name(message).get_signal_by_name(signal)
    assert sig.choices[raw] == label
    # inside the published range: only the name tells it from a measurement (the old decoder held it)
    assert sig.minimum <= raw * sig.scale + sig.offset <= sig.maximum + 1e-9
    dec = Decoder(load_config(write_profile(tmp_path, "invalid_names.dbc")))
    fid, data = raw_frame(db, message, **{signal: raw})
    assert quantity not in {s.quantity for s in dec.decode(1.0, fid, data)}
    assert dec.rejections[(quantity, "sna")] == 1
    # the vectorized replay path agrees
    dec2 = Decoder(load_config(write_profile(tmp_path, "invalid_names.dbc")))
    got = dec2.decode_arrays(fid, np.array([1.0]), np.frombuffer(data, dtype=np.uint8).reshape(1, -1))
    assert got[quantity][0].size == 0
    assert dec2.rejections == dec.rejections


def test_names_that_are_no_invalid_marker_keep_their_value(tmp_path: Path) -> None:
    """'NoError' (raw 32767) and 'Stop' (raw 0) on WhlRr are labels of real values."""
    db = db_of("invalid_names.dbc")
    dec = Decoder(load_config(write_profile(tmp_path, "invalid_names.dbc")))
    for raw, want in ((32767, 327.67 / 3.6), (0, 0.0)):
        fid, data = raw_frame(db, "WheelSpeed_CG1", WhlRr_W_Meas=raw)
        got = {s.quantity: s.value for s in dec.decode(1.0, fid, data)}
        assert got["wheel_speed_rr"] == pytest.approx(want)
    assert not dec.rejections
    for label in ("NoError", "Init_Done", "OK", "Initialized", "Stop", "Degraded"):
        assert not is_invalid_label(label), label
    for label in ("SNA", "sna", "Not available", "NOT_AVAILABLE", "No Data Exists", "N/A", "Sensor-Faulty"[7:]):
        assert is_invalid_label(label), label


def test_the_invalid_names_are_documented_in_one_list() -> None:
    m = re.search(r"<!-- INVALID-NAMES:BEGIN -->(.*?)<!-- INVALID-NAMES:END -->", DOCS, re.S)
    assert m, "docs/configuration.md lists INVALID_VALUE_NAMES between INVALID-NAMES markers"
    assert re.findall(r"`([^`]+)`", m.group(1)) == list(INVALID_VALUE_NAMES)


def test_profile_invalid_key_rejects_listed_raw_values(tmp_path: Path) -> None:
    """``invalid = [...]``: a raw value the DBC does not name (0x7FFE on a wheel: 327.66 km/h)."""
    db = db_of("quality.dbc")  # no value tables on the wheels
    path = write_profile(tmp_path, "quality.dbc", {"signals.wheel_speed_fl": "invalid = [32766, 32765]"})
    cfg = load_config(path)
    assert cfg.signals.sources["wheel_speed_fl"].invalid == (32766, 32765)
    dec = Decoder(cfg)
    for raw in (32766, 32765, 32764):
        fid, data = raw_frame(db, "WheelSpeed_CG1", WhlFl_W_Meas=raw, WhlFr_W_Meas=raw)
        got = {s.quantity for s in dec.decode(1.0, fid, data)}
        assert ("wheel_speed_fl" in got) == (raw == 32764)
        assert "wheel_speed_fr" in got  # only the quantity that lists them
    assert dec.rejections == {("wheel_speed_fl", "sna"): 2}


def test_profile_invalid_key_signed_raw_values(tmp_path: Path) -> None:
    """A signed signal's invalid value may be written signed (-1) or as the unsigned field (0xFFFF)."""
    # ESP_Sensors.YawRate of the shipped cvsi.dbc is signed 16 bit
    db: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
    path = tmp_path / "u.toml"
    path.write_text('profile = "default"\n[signals.yaw_rate]\ninvalid = [-1, 0x7FFE]\n', encoding="utf-8")
    dec = Decoder(load_config(path))
    m = db.get_message_by_name("ESP_Sensors")
    for raw, kept in ((-1, False), (0x7FFE, False), (-2, True)):
        data = bytearray(m.encode({s.name: 0 for s in m.signals} | {"YawRate": raw}, scaling=False, strict=False))
        data[0] = e2e_crc(m.frame_id, data)
        got = {s.quantity for s in dec.decode(1.0 + raw * 1e-6, m.frame_id, bytes(data))}
        assert ("yaw_rate" in got) == kept, raw


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("invalid = [70000]", "does not fit signal VehYaw_W_Actl (16 bits: 0..65535)"),
        ("invalid = [-1]", "does not fit signal VehYaw_W_Actl"),
        ('invalid = "0xFFFF"', "expected a list of integers"),
        ("invalid = [true]", "expected a list of integers"),
    ],
)
def test_profile_invalid_key_errors_name_key_file_and_line(tmp_path: Path, line: str, fragment: str) -> None:
    path = write_profile(tmp_path, "quality.dbc", {"signals.yaw_rate": line})
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    assert err.key == "signals.yaw_rate.invalid"
    assert fragment in str(err)
    want_line = path.read_text().splitlines().index(line) + 1
    assert str(err).startswith(f"{path}:{want_line}: signals.yaw_rate.invalid: ")


# ====================================================================== 2. quality signals

YAW_QF = 'quality = { signal = "VehYawWActl_D_Qf", ok = [3] }'
STEER_INIT = 'quality = { signal = "SteWhlAnInit_B_Stat", ok = [1] }'


def quality_config(tmp_path: Path) -> Config:
    return load_config(
        write_profile(tmp_path, "quality.dbc", {"signals.yaw_rate": YAW_QF, "signals.steering_wheel_angle": STEER_INIT})
    )


def test_quality_key_loads_and_is_validated(tmp_path: Path) -> None:
    cfg = quality_config(tmp_path)
    q = cfg.signals.sources["yaw_rate"].quality
    assert (q.signal, q.ok) == ("VehYawWActl_D_Qf", (3,))
    cases = [
        ('quality = { signal = "YAW_QF", ok = [3] }', "signals.yaw_rate.quality.signal", "no signal 'YAW_QF'"),
        ('quality = { signal = "VehYawWActl_D_Qf" }', "signals.yaw_rate.quality.ok", "no accepted raw values"),
        ('quality = { signal = "VehYawWActl_D_Qf", ok = [4] }', "signals.yaw_rate.quality.ok", "does not fit"),
        ('quality = { signal = "VehYawWActl_D_Qf", ok = [3], okay = [1] }', "signals.yaw_rate.quality.okay", "unknown"),
    ]
    for line, key, fragment in cases:
        path = write_profile(tmp_path, "quality.dbc", {"signals.yaw_rate": line})
        with pytest.raises(ConfigError) as info:
            load_config(path)
        assert info.value.key == key and fragment in str(info.value), str(info.value)
        assert str(info.value).startswith(f"{path}:"), str(info.value)


@pytest.mark.parametrize("qf", [0, 1, 2])
def test_yaw_quality_not_ok_is_a_nan_sample_counted_as_quality(tmp_path: Path, qf: int) -> None:
    db = db_of("quality.dbc")
    dec = Decoder(quality_config(tmp_path))
    fid, data = phys_frame(db, "Yaw_Data_FD1", **dict(YAW, VehYawWActl_D_Qf=qf))
    got = {s.quantity: s.value for s in dec.decode(1.0, fid, data)}
    assert math.isnan(got["yaw_rate"])  # no value invented, none held from before
    assert got["lateral_accel"] == pytest.approx(1.8)  # its own QF is not configured
    assert dec.rejections == {("yaw_rate", "quality"): 1}
    assert dec.quality_bad == {"yaw_rate": qf}
    fid, data = phys_frame(db, "Yaw_Data_FD1", **YAW)
    got = {s.quantity: s.value for s in dec.decode(1.01, fid, data)}
    assert got["yaw_rate"] == pytest.approx(0.09, abs=2e-4)
    assert dec.quality_bad == {}


def test_quality_in_the_core_is_implausible_not_stale_not_an_alarm(tmp_path: Path) -> None:
    """QF = 1 (no data) from 1.0 to 1.5 s: yaw implausible at once, output not valid, no class;
    before and after: a valid class."""
    db = db_of("quality.dbc")
    frames = drive(db, 2.5, yaw_qf=lambda t: 1 if 1.0 <= t < 1.5 else 3)
    outs = tick_through(MonitorCore(quality_config(tmp_path)), frames)
    t0 = frames[0][0]
    bad = [o for o in outs if 1.02 <= o.time - t0 < 1.5]
    good_after = [o for o in outs if o.time - t0 >= 1.7]
    assert bad and all("yaw_rate" in o.implausible and "yaw_rate" not in o.stale for o in bad)
    assert all(not o.valid and o.cvsi is None for o in bad)
    assert all(o.valid and o.cvsi is not None for o in good_after)
    assert all("yaw_rate" not in o.implausible for o in good_after)


def test_steering_not_initialised_bit(tmp_path: Path) -> None:
    """The steering sensor says 'not initialised' for its first 0.8 s after power-up."""
    db = db_of("quality.dbc")
    frames = drive(db, 2.0, steer_init=lambda t: 0 if t < 0.8 else 1)
    core = MonitorCore(quality_config(tmp_path))
    outs = tick_through(core, frames)
    t0 = frames[0][0]
    early = [o for o in outs if 0.2 <= o.time - t0 < 0.8]
    late = [o for o in outs if o.time - t0 >= 1.2]
    assert all("steering_wheel_angle" in o.implausible and not o.valid for o in early)
    assert all(o.valid and "steering_wheel_angle" not in o.implausible for o in late)
    assert core.decoder.rejections[("steering_wheel_angle", "quality")] == 80


def test_quality_in_replay_both_paths_and_the_summary(tmp_path: Path) -> None:
    db = db_of("quality.dbc")
    frames = drive(db, 2.5, yaw_qf=lambda t: 0 if 1.0 <= t < 1.5 else 3)
    log = write_log(tmp_path / "drive.log", frames)
    cfg = quality_config(tmp_path)
    csvs = []
    for vectorized in (True, False):
        out = tmp_path / f"out-{vectorized}.csv"
        s = replay_file(log, cfg, options=ReplayOptions(vectorized=vectorized), csv_out=out)
        assert s.rejections[("yaw_rate", "quality")] == 50
        assert "yaw_rate:quality 50" in s.format()
        csvs.append(out.read_text())
    assert csvs[0] == csvs[1]  # one decode path: the same ticks
    rows = [line.split(",") for line in csvs[0].splitlines()[1:]]
    t0 = frames[0][0]
    valid_in_bad = [r[7] for r in rows if 1.02 <= float(r[0]) - t0 < 1.5]
    assert valid_in_bad and set(valid_in_bad) == {"0"}
    assert {r[7] for r in rows if float(r[0]) - t0 >= 1.7} == {"1"}


def test_quality_named_in_the_daemon_status(tmp_path: Path) -> None:
    db = db_of("quality.dbc")
    d = Daemon(quality_config(tmp_path), bus=can.Bus(interface="virtual", channel=f"q-{id(tmp_path)}"))
    fid, data = phys_frame(db, "Yaw_Data_FD1", **dict(YAW, VehYawWActl_D_Qf=1))
    d._ingest(can.Message(arbitration_id=fid, data=data, is_extended_id=False), 1_000_000)
    status = d.status.summary()
    assert "quality yaw_rate (VehYawWActl_D_Qf=1)" in status
    fid, data = phys_frame(db, "Yaw_Data_FD1", **YAW)
    d._ingest(can.Message(arbitration_id=fid, data=data, is_extended_id=False), 1_010_000)
    assert "quality" not in d.status.summary()


# ====================================================================== 3. the output ID in use


def test_input_dbc_with_the_output_id_is_a_config_error(tmp_path: Path) -> None:
    path = write_profile(tmp_path, "body_on_3e0.dbc")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert info.value.key == "output.can_id"
    for part in ("CVSI_Status", "BodyInfo_3_FD1", str(OEM / "body_on_3e0.dbc"), "0x3e0"):
        assert part in text, (part, text)
    # it suggests a free ID: one no message of the input or the output DBC uses, and that config loads
    m = re.search(r"output\.can_id = (0x[0-9a-f]+), free in the input and output DBCs", text)
    assert m, text
    free = int(m.group(1), 16)
    used = {msg.frame_id for name in ("body_on_3e0.dbc",) for msg in db_of(name).messages}
    out_db: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
    used |= {msg.frame_id for msg in out_db.messages}
    assert free > 0x3E0 and free not in used and all(i in used for i in range(0x3E0, free))
    fixed = write_profile(tmp_path, "body_on_3e0.dbc", tail=f"\n[output]\ncan_id = {free:#x}\n")
    assert load_config(fixed).output.can_id == free


def _foreign_frame() -> bytes:
    return bytes([0x40, 0x6E, 0, 0, 0, 0, 0, 0])  # BodyInfo_3_FD1: headlamps on, 15 degC


def test_replay_reports_foreign_frames_on_the_output_id(tmp_path: Path) -> None:
    """The car's 1 Hz body message on 0x3E0, absent from the DBC the user has: replay counts it
    and gives the first timestamp; the daemon's own recorded frames are not counted."""
    db = db_of("quality.dbc")
    cfg = load_config(write_profile(tmp_path, "quality.dbc"))
    frames = drive(db, 3.0)
    t0 = frames[0][0]
    body = [(t0 + 0.25 + k, 0x3E0, _foreign_frame()) for k in range(3)]
    core = MonitorCore(cfg)
    own = [(t0 + 0.505, 0x3E0, core.tick(t0 + 0.505)[1])]  # a CVSI_Status as a daemon --record has it
    log = write_log(tmp_path / "body.log", sorted(frames + body + own))
    for vectorized in (True, False):
        s = replay_file(log, cfg, options=ReplayOptions(vectorized=vectorized))
        assert (s.output_frames, s.foreign_output) == (4, 3)
        assert s.first_foreign_us == round((t0 + 0.25) * 1e6)
        text = s.format()
        assert f"3 frames on the output ID 0x3E0 are no CVSI_Status (first at {t0 + 0.25:.6f})" in text
        assert "choose a free output.can_id" in text
        assert "the log already carries 1 output frames" in text


def test_ticks_from_log_ignores_foreign_frames_on_the_output_id(tmp_path: Path) -> None:
    db = db_of("quality.dbc")
    cfg = load_config(write_profile(tmp_path, "quality.dbc"))
    frames = drive(db, 1.0)
    t0 = frames[0][0]
    core = MonitorCore(cfg)
    own = [(t0 + 0.1 * k + 0.005, 0x3E0, core.tick(t0 + 0.1 * k + 0.005)[1]) for k in range(10)]
    body = [(t0 + 0.55, 0x3E0, _foreign_frame())]
    log = write_log(tmp_path / "rec.log", sorted(frames + own + body))
    s = replay_file(log, cfg, options=ReplayOptions(ticks_from_log=True))
    assert (s.log_ticks, s.foreign_output) == (10, 1)


def test_output_id_watch_hold_and_own_echo() -> None:
    w = OutputIdWatch(0x3E0, False, 8, 0x3E0, True)
    assert w.allow(0.0) and not w.blocking(0.0)
    w.sent(b"\x01" * 8)
    assert not w.heard(0.1, b"\x01" * 8)  # our own frame echoed back (receive_own_messages)
    assert w.heard(1.0, _foreign_frame()) and w.foreign == 1
    assert not w.allow(1.5) and w.withheld == 1
    assert w.heard(2.0, _foreign_frame())  # 1 Hz: hold = 3 periods
    assert w.hold() == pytest.approx(3.0)
    assert not w.allow(4.9) and w.allow(5.01) and w.resumed == 1
    text = w.describe(5.01)
    assert text.startswith("2 frames on the output ID 0x3E0 (CVSI_Status) from another sender (first at 1.000000")


def test_daemon_stops_sending_while_another_node_uses_its_id_and_resumes(channel: str, config: Config) -> None:
    """python-can virtual bus: the daemon, a foreign sender on 0x3E0 and a listener."""
    foreign_payload = bytes([0xAA] * 8)
    daemon_bus = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    d = Daemon(config, bus=daemon_bus, status_interval=0)
    d.out_watch.hold_min = 0.5  # the test's sender is at 20 Hz: 0.5 s of quiet to resume
    th = threading.Thread(target=d.run, daemon=True)
    seen: list[str] = []  # "own" / "foreign" in the listener's order
    statuses: list[str] = []

    def listen(until: float) -> None:
        while time.monotonic() < until:
            msg = listener.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == 0x3E0:
                seen.append("foreign" if bytes(msg.data) == foreign_payload else "own")

    try:
        th.start()
        deadline = time.monotonic() + 20.0
        while seen.count("own") < 10 and time.monotonic() < deadline:
            listen(time.monotonic() + 0.1)
        assert seen.count("own") >= 10
        for _ in range(20):  # 1 s of a foreign sender at 20 Hz
            other.send(can.Message(arbitration_id=0x3E0, data=foreign_payload, is_extended_id=False))
            listen(time.monotonic() + 0.05)
            statuses.append(d.status.summary())
        sent_when_quiet = d.tx_sent
        deadline = time.monotonic() + 20.0
        while d.out_watch.resumed == 0 and time.monotonic() < deadline:
            listen(time.monotonic() + 0.1)
        listen(time.monotonic() + 0.3)
    finally:
        d.stop()
        th.join(10)
        for b in (daemon_bus, other, listener):
            b.shutdown()
    foreign_at = [i for i, kind in enumerate(seen) if kind == "foreign"]
    assert len(foreign_at) == 20
    # from the 5th foreign frame to the last: not one frame of ours on the ID
    assert "own" not in seen[foreign_at[4] : foreign_at[-1]]
    assert any("NOT SENDING" in s and "0x3E0" in s and "choose a free output.can_id" in s for s in statuses)
    assert d.out_watch.withheld > 0 and d.out_watch.resumed == 1
    assert d.tx_sent > sent_when_quiet  # it sends again
    assert "own" in seen[foreign_at[-1] :]


# ---------------------------------------------------------------- CVSI_Diag's ID (0x3E1) too


def test_input_dbc_with_the_diag_id_is_a_config_error_and_the_suggested_id_loads(tmp_path: Path) -> None:
    """A park-aid message on 0x3E1, where the monitor sends CVSI_Diag: named with the file, a free
    ID suggested; the output DBC with CVSI_Diag moved there loads, and the daemon would send it there."""
    path = write_profile(tmp_path, "park_on_3e1.dbc")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert info.value.key == "output.dbc"
    for part in ("CVSI_Diag", "ParkAid_Data_FD1", str(OEM / "park_on_3e1.dbc"), "0x3e1"):
        assert part in text, (part, text)
    m = re.search(r"CVSI_Diag on (0x[0-9a-f]+), free in the input and output DBCs", text)
    assert m, text
    free = int(m.group(1), 16)
    out_path = ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"
    used = {msg.frame_id for msg in db_of("park_on_3e1.dbc").messages}
    out_db: Any = cantools.database.load_file(str(out_path))
    used |= {msg.frame_id for msg in out_db.messages}
    assert free > 0x3E1 and free not in used
    # the user's copy of the output DBC with CVSI_Diag on the free ID (BO_ and every per-message line)
    copy = tmp_path / "my_cvsi.dbc"
    copy.write_text(re.sub(r"\b993\b", str(free), out_path.read_text(encoding="utf-8")), encoding="utf-8")
    fixed = write_profile(tmp_path, "park_on_3e1.dbc", tail=f'\n[output]\ndbc = "{copy}"\n')
    core = MonitorCore(load_config(fixed))
    assert core.diag.can_id == free
    assert [w.can_id for w in watches(core)] == [0x3E0, free]


def test_output_can_id_on_the_diag_id_is_a_config_error(tmp_path: Path) -> None:
    path = write_profile(tmp_path, "quality.dbc", tail="\n[output]\ncan_id = 0x3e1\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == "output.can_id"
    assert "CVSI_Status and CVSI_Diag would share one ID" in str(info.value)


def test_diag_watch_knows_its_own_frames_from_a_foreign_one(tmp_path: Path) -> None:
    cfg = load_config(write_profile(tmp_path, "quality.dbc"))
    core = MonitorCore(cfg)
    status_w, diag_w = watches(core)
    assert (status_w.message, status_w.can_id, diag_w.message, diag_w.can_id) == (
        "CVSI_Status",
        0x3E0,
        "CVSI_Diag",
        0x3E1,
    )
    core.tick(1.0)
    payload = core.diag.payload  # the first tick carries a CVSI_Diag
    assert payload is not None and payload[0] == e2e_crc(0x3E1, payload)
    assert diag_w.is_status(payload) and not status_w.is_status(payload)  # each ID its own data ID
    assert not diag_w.is_status(_foreign_frame())
    rows = np.frombuffer(payload + _foreign_frame(), dtype=np.uint8).reshape(2, 8)
    assert diag_w.status_rows(rows, np.array([8, 8])).tolist() == [True, False]
    assert diag_w.heard(2.0, _foreign_frame()) and "0x3E1 (CVSI_Diag)" in diag_w.describe(2.5)
    assert "output.dbc" in diag_w.describe(2.5)


def _park_aid_frame() -> tuple[int, bytes]:
    """The car's park-aid message on 0x3E1 (tests/files/oem/park_on_3e1.dbc), which the
    user's DBC does not list: another sender on CVSI_Diag's ID."""
    db = db_of("park_on_3e1.dbc")
    m = db.get_message_by_name("ParkAid_Data_FD1")
    frame_id, data = raw_frame(db, "ParkAid_Data_FD1", **{m.signals[0].name: 1})
    assert frame_id == 0x3E1 and len(data) == 8
    return frame_id, data


def test_replay_reports_foreign_frames_on_the_diag_id_in_both_paths(tmp_path: Path) -> None:
    """A 10 Hz park-aid message on 0x3E1: counted with the first one's timestamp beside the
    CVSI_Diag frames a daemon --record carries (not counted); neither kind is fed as a tick."""
    db = db_of("quality.dbc")
    cfg = load_config(write_profile(tmp_path, "quality.dbc"))
    frames = drive(db, 2.0)
    t0 = frames[0][0]
    fid, data = _park_aid_frame()
    park = [(t0 + 0.3 + 0.1 * k, fid, data) for k in range(12)]
    core = MonitorCore(cfg)
    core.tick(t0 + 0.205)
    own_payload = core.diag.payload  # a CVSI_Diag as the daemon sends it (the first tick carries one)
    assert own_payload is not None
    own = [(t0 + 0.205, 0x3E1, own_payload)]
    log = write_log(tmp_path / "park.log", sorted(frames + park + own))
    plain = replay_file(write_log(tmp_path / "plain.log", frames), cfg)
    results = []
    for vectorized in (True, False):
        csv = tmp_path / f"park-{vectorized}.csv"
        s = replay_file(log, cfg, options=ReplayOptions(vectorized=vectorized), csv_out=csv)
        assert s.vectorized == vectorized
        assert (s.diag_frames, s.foreign_diag) == (13, 12)
        assert s.first_foreign_diag_us == round((t0 + 0.3) * 1e6)
        assert (s.output_frames, s.foreign_output) == (0, 0)  # CVSI_Status's ID: nothing
        text = s.format()
        assert f"12 frames on the output ID 0x3E1 are no CVSI_Diag (first at {t0 + 0.3:.6f})" in text
        assert "give CVSI_Diag a free ID" in text and "0x3E0 are no CVSI_Status" not in text
        assert s.ticks == plain.ticks and s.classes == plain.classes
        results.append(csv.read_bytes())
    assert results[0] == results[1]
    # --ticks-from-log: the CVSI_Status frames are the ticks, the frames on 0x3E1 never are
    status = []
    rec = MonitorCore(cfg)
    for k in range(10):
        t = t0 + 0.1 * k + 0.005
        status.append((t, 0x3E0, rec.tick(t)[1]))
    s = replay_file(
        write_log(tmp_path / "rec.log", sorted(frames + park + own + status)),
        cfg,
        options=ReplayOptions(ticks_from_log=True),
    )
    assert (s.log_ticks, s.ticks, s.diag_frames, s.foreign_diag) == (10, 10, 13, 12)


def test_daemon_withholds_only_cvsi_diag_while_another_node_uses_its_id(channel: str, config: Config) -> None:
    """python-can virtual bus: a foreign 20 Hz sender on 0x3E1: no CVSI_Diag from the monitor while
    it sends, CVSI_Status goes on all along; the status names CVSI_Diag; it resumes after."""
    foreign_payload = bytes([0x55] * 8)
    daemon_bus = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    d = Daemon(config, bus=daemon_bus, status_interval=0)
    assert d.diag_watch is not None and d.diag_watch.can_id == 0x3E1
    d.diag_watch.hold_min = 0.5
    th = threading.Thread(target=d.run, daemon=True)
    seen: list[str] = []  # "diag" / "foreign" / "status" in the listener's order
    statuses: list[str] = []

    def listen(until: float) -> None:
        while time.monotonic() < until:
            msg = listener.recv(timeout=0.05)
            if msg is None:
                continue
            if msg.arbitration_id == 0x3E1:
                seen.append("foreign" if bytes(msg.data) == foreign_payload else "diag")
            elif msg.arbitration_id == 0x3E0:
                seen.append("status")

    try:
        th.start()
        deadline = time.monotonic() + 20.0
        while seen.count("diag") < 5 and time.monotonic() < deadline:
            listen(time.monotonic() + 0.1)
        assert seen.count("diag") >= 5
        for _ in range(20):  # 1 s of a foreign sender at 20 Hz
            other.send(can.Message(arbitration_id=0x3E1, data=foreign_payload, is_extended_id=False))
            listen(time.monotonic() + 0.05)
            statuses.append(d.status.summary())
        deadline = time.monotonic() + 20.0
        while d.diag_watch.resumed == 0 and time.monotonic() < deadline:
            listen(time.monotonic() + 0.1)
        listen(time.monotonic() + 0.5)
    finally:
        d.stop()
        th.join(10)
        for b in (daemon_bus, other, listener):
            b.shutdown()
    foreign_at = [i for i, kind in enumerate(seen) if kind == "foreign"]
    assert len(foreign_at) == 20
    during = seen[foreign_at[4] : foreign_at[-1]]
    assert "diag" not in during  # not one CVSI_Diag on the taken ID ...
    assert during.count("status") >= 10  # ... while CVSI_Status goes on
    assert any("NOT SENDING CVSI_Diag" in s and "0x3E1" in s for s in statuses), statuses[-1]
    assert not any("NOT SENDING CVSI_Status" in s for s in statuses)
    assert d.out_watch.foreign == 0 and d.out_watch.withheld == 0
    assert d.diag_watch.withheld > 0 and d.diag_watch.resumed == 1
    assert "diag" in seen[foreign_at[-1] :]  # it sends CVSI_Diag again


def test_a_reload_keeps_the_foreign_senders_seen_on_the_output_ids(channel: str, config: Config) -> None:
    """A SIGHUP reload while another node sends on 0x3E1 must not let CVSI_Diag back onto it."""
    from cvsi_can.reload import ReloadResult

    bus = can.Bus(interface="virtual", channel=channel)
    try:
        d = Daemon(config, bus=bus, status_interval=0)
        t0 = 1_797_300_000.0
        for k in range(3):  # 10 Hz on CVSI_Diag's ID
            msg = can.Message(arbitration_id=0x3E1, data=_foreign_frame(), is_extended_id=False)
            d._ingest(msg, round((t0 + 0.1 * k) * 1e6))
        assert d.diag_watch is not None and d.diag_watch.blocking(t0 + 0.5)
        assert d._finish_reload(ReloadResult(config, MonitorCore(config)))
        assert d.diag_watch is not None and d.diag_watch.blocking(t0 + 0.5) and d.diag_watch.foreign == 3
        assert not d.diag_watch.allow(t0 + 0.5) and d.out_watch.allow(t0 + 0.5)
    finally:
        bus.shutdown()


# ====================================================================== 4. cycle times


def test_missing_cycle_time_warns_at_load_naming_message_and_fallback(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = write_profile(tmp_path, "no_cycle_time.dbc")
    with caplog.at_level(logging.WARNING, logger="cvsi_can.io.dbc"):
        cfg = load_config(path)
    logged = [r.getMessage() for r in caplog.records if "no cycle time" in r.getMessage()]
    assert len(logged) == 1
    text = logged[0]
    for part in (
        "SteeringPinion_Data",
        "0x76",
        "steering_wheel_angle",
        "0.5 s until its cycle is measured",
        "loop.stale_factor x the measured cycle",
        "signals.steering_wheel_angle.timeout",
    ):
        assert part in text, (part, text)
    core = MonitorCore(cfg)
    assert core.decoder.warnings == [text]
    assert core.timeouts["steering_wheel_angle"] == NO_CYCLE_TIME_TIMEOUT == core_module.DEFAULT_TIMEOUT
    assert core.timeouts["yaw_rate"] == pytest.approx(0.03)


def test_no_warning_when_the_timeout_is_set_or_the_dbc_has_cycle_times(tmp_path: Path) -> None:
    path = write_profile(tmp_path, "no_cycle_time.dbc", {"signals.steering_wheel_angle": "timeout = 0.06"})
    assert Decoder(load_config(path)).warnings == []
    assert Decoder(load_config(write_profile(tmp_path, "quality.dbc"))).warnings == []
    for name in ("default", "toyota-rav4"):
        assert Decoder(load_config(None, name)).warnings == []


def test_measured_cycle_times_beside_the_dbc_ones(tmp_path: Path) -> None:
    """SteeringPinion_Data has none in the DBC (sent every 20 ms); Yaw_Data_FD1 claims 10 ms."""
    db = db_of("no_cycle_time.dbc")
    cfg = load_config(write_profile(tmp_path, "no_cycle_time.dbc"))
    frames = [f for f in drive(db, 2.0, steer_period=0.02) if f[1] != 0x91 or round((f[0] % 1) * 100) % 2 == 0]
    dec = Decoder(cfg)
    for t, i, data in frames:
        dec.decode(t, i, data)
    got = {c.message: c for c in dec.cycle_times()}
    steer, yaw, wheels = got["SteeringPinion_Data"], got["Yaw_Data_FD1"], got["WheelSpeed_CG1"]
    assert steer.dbc_cycle is None and steer.measured == pytest.approx(0.02, abs=1e-6)
    assert yaw.dbc_cycle == pytest.approx(0.01) and yaw.measured == pytest.approx(0.02, abs=1e-6)
    assert yaw.disagrees and "WARNING" in yaw.describe()
    assert not wheels.disagrees and wheels.describe() == "WheelSpeed_CG1 20/20 ms"
    assert steer.describe() == "SteeringPinion_Data 20/none ms"
    # the vectorized path measures the same
    dec2 = Decoder(cfg)
    for fid in (0x76, 0x91, 0x215):
        rows = [(t, d) for t, i, d in frames if i == fid]
        dec2.decode_arrays(fid, np.array([t for t, _ in rows]), np.array([list(d) for _, d in rows], dtype=np.uint8))
    assert [c.measured for c in dec2.cycle_times()] == pytest.approx([c.measured for c in dec.cycle_times()])


def test_cycle_times_in_the_replay_summary_and_the_daemon_status(tmp_path: Path) -> None:
    db = db_of("no_cycle_time.dbc")
    cfg = load_config(write_profile(tmp_path, "no_cycle_time.dbc"))
    frames = drive(db, 1.0, steer_period=0.02)
    s = replay_file(write_log(tmp_path / "d.log", frames), cfg)
    assert "cycle times (measured/DBC): SteeringPinion_Data 20/none ms, Yaw_Data_FD1 10/10 ms" in s.format()
    d = Daemon(cfg, bus=can.Bus(interface="virtual", channel=f"c-{id(tmp_path)}"))
    for t, i, data in frames:
        d._ingest(can.Message(arbitration_id=i, data=data, is_extended_id=False), round(t * 1e6))
    assert "cycle SteeringPinion_Data 20/none ms, Yaw_Data_FD1 10/10 ms, WheelSpeed_CG1 20/20 ms" in d.status.summary()


# ====================================================================== 5. special values


def test_empty_counter_signal_means_no_counter_check(tmp_path: Path) -> None:
    """The default profile's messages carry 'Counter'; counter_signal = "" turns the check off."""
    from tests.test_decoder import frame

    for counter_signal, rejected in (('""', 0), ('"Counter"', 1)):
        path = tmp_path / "c.toml"
        path.write_text(f'profile = "default"\n[signals]\ncounter_signal = {counter_signal}\n', encoding="utf-8")
        dec = Decoder(load_config(path))
        fid, data = frame("ESP_Sensors", 5, YawRate=1.0)
        dec.decode(0.0, fid, data)
        dec.decode(0.01, fid, data)  # a repeated counter: a duplicate, when checked
        assert dec.rejections[("yaw_rate", "counter")] == rejected


def test_every_special_value_is_documented() -> None:
    for needle in (
        'counter_signal = ""',
        'crc_signal = ""',
        "can_id = -1",
        "data_id = -1",
        "timeout = 0",
        "GenMsgCycleTime",
        f"{NO_CYCLE_TIME_TIMEOUT:g} s",
        "quality = {",
        "invalid = [",
        "enabled = false",
        "wheel-speed yaw rate",
    ):
        assert needle in DOCS, needle


def test_the_new_decode_rules_survive_the_plan_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """io/plan.py restores a pickled Decoder: its invalid sets and quality rules are plain data on it."""
    from cvsi_can.io import plan

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("CVSI_CAN_NO_PLAN_CACHE", raising=False)
    cfg = load_config(write_profile(tmp_path, "invalid_names.dbc", {"signals.yaw_rate": YAW_QF}))
    built, restored = plan.decoder(cfg), plan.decoder(cfg)
    assert built is not restored
    db = db_of("invalid_names.dbc")
    frames = [
        raw_frame(db, "Yaw_Data_FD1", VehYaw_W_Actl=40000, VehYawWActl_D_Qf=1, VehLatAcc_A_Actl=4095),
        raw_frame(db, "SteeringPinion_Data", SteWhlRelInit_An_Sns=32766),
        raw_frame(db, "Yaw_Data_FD1", VehYaw_W_Actl=40000, VehYawWActl_D_Qf=3),
    ]
    results = []
    for dec in (built, restored):
        got = [
            [(s.quantity, repr(s.value)) for s in dec.decode(1.0 + k, fid, data)]
            for k, (fid, data) in enumerate(frames)
        ]
        results.append((got, dict(dec.rejections)))
    assert results[0] == results[1]
    assert results[0][1] == {
        ("yaw_rate", "quality"): 1,
        ("lateral_accel", "sna"): 1,
        ("steering_wheel_angle", "sna"): 1,
    }


def test_own_frames_echoed_back_are_neither_foreign_nor_recorded_twice(
    channel: str, config: Config, tmp_path: Path
) -> None:
    """receive_own_messages: the daemon now listens on its output ID; its own frames come back."""
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    record = tmp_path / "rec.log"
    d = Daemon(config, bus=bus, record=record, status_interval=0)
    th = threading.Thread(target=d.run, daemon=True)
    try:
        th.start()
        deadline = time.monotonic() + 20.0
        while d.tx_sent < 30 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        d.stop()
        th.join(10)
        bus.shutdown()
    assert d.tx_sent >= 30
    assert (d.out_watch.foreign, d.out_watch.withheld) == (0, 0)
    assert d.diag_watch is not None and (d.diag_watch.foreign, d.diag_watch.withheld) == (0, 0)  # CVSI_Diag's echo
    assert d.diag_sent >= 3
    status_lines = [line for line in record.read_text().splitlines() if " 3E0#" in line]
    assert len(status_lines) == d.ticks  # one per tick, no echo
    diag_lines = [line for line in record.read_text().splitlines() if " 3E1#" in line]
    assert len(diag_lines) == d.diag_sent + d.diag_dropped  # one per CVSI_Diag tick, no echo


# ------------------------------------------- staleness from the measured cycle (no DBC cycle time)


def _steering_stops(db: Any, seconds: float, stop: float, steer_period: float = 0.01) -> list[tuple[float, int, bytes]]:
    """drive(), the steering message (0x76) no longer sent from ``stop`` s on."""
    frames = drive(db, seconds, steer_period=steer_period)
    t0 = frames[0][0]
    return [f for f in frames if f[1] != 0x76 or f[0] < t0 + stop]


def _first_stale_after(outs: list[Any], t: float) -> float:
    return next(o.time for o in outs if o.time > t and "steering_wheel_angle" in o.stale)


def test_an_input_without_a_dbc_cycle_goes_stale_after_stale_factor_times_its_measured_cycle(
    tmp_path: Path,
) -> None:
    """SteeringPinion_Data has no GenMsgCycleTime and is sent every 10 ms: once measured (the
    core re-reads it every 100 ticks), it is stale 3 × 10 ms after it stops, not after 0.5 s."""
    db = db_of("no_cycle_time.dbc")
    cfg = load_config(write_profile(tmp_path, "no_cycle_time.dbc"))
    assert cfg.loop.stale_factor == 3.0
    frames = _steering_stops(db, 2.5, 1.5)
    last_steer = max(t for t, i, _ in frames if i == 0x76)
    core = MonitorCore(cfg)
    assert core.timeouts["steering_wheel_angle"] == core_module.DEFAULT_TIMEOUT
    outs = tick_through(core, frames)
    assert core.timeouts["steering_wheel_angle"] == pytest.approx(0.03, abs=1e-6)
    delay = _first_stale_after(outs, last_steer) - last_steer
    assert 0.03 < delay <= 0.03 + 0.01 + 1e-6  # the first 100 Hz tick past the timeout
    assert all(not o.valid for o in outs if o.time >= last_steer + delay)
    # the yaw message keeps its DBC cycle (10 ms): untouched by the measurement
    assert core.timeouts["yaw_rate"] == pytest.approx(0.03)


def test_before_its_cycle_is_measured_the_fallback_timeout_holds(tmp_path: Path) -> None:
    """Five steering frames (four intervals, fewer than the eight measured from): 0.5 s."""
    db = db_of("no_cycle_time.dbc")
    cfg = load_config(write_profile(tmp_path, "no_cycle_time.dbc"))
    frames = _steering_stops(db, 1.5, 0.05)
    last_steer = max(t for t, i, _ in frames if i == 0x76)
    core = MonitorCore(cfg)
    outs = tick_through(core, frames)
    assert core.timeouts["steering_wheel_angle"] == NO_CYCLE_TIME_TIMEOUT
    delay = _first_stale_after(outs, last_steer) - last_steer
    assert NO_CYCLE_TIME_TIMEOUT < delay <= NO_CYCLE_TIME_TIMEOUT + 0.01 + 1e-6
    # and a measured one is not used before the next re-reading: the first 100 ticks keep 0.5 s
    core = MonitorCore(cfg)
    frames = _steering_stops(db, 0.9, 0.5)  # 50 intervals, but the run ends before tick 100
    t_stop = max(t for t, i, _ in frames if i == 0x76)
    early = tick_through(core, frames)
    assert early[-1].time > t_stop + 0.3 and core.timeouts["steering_wheel_angle"] == NO_CYCLE_TIME_TIMEOUT
    assert not any("steering_wheel_angle" in o.stale for o in early if o.time > t_stop)


def test_measured_staleness_is_the_same_in_both_replay_paths(tmp_path: Path) -> None:
    """The vectorized replay decodes a whole block before its ticks; the cycle is measured in
    sample order by the core, so it switches at the same tick as the per-frame path (one block,
    and many small ones)."""
    db = db_of("no_cycle_time.dbc")
    cfg = load_config(write_profile(tmp_path, "no_cycle_time.dbc"))
    log = write_log(tmp_path / "stop.log", _steering_stops(db, 2.5, 1.5))
    results = []
    for vectorized, chunk in ((False, 1 << 20), (True, 1 << 20), (True, 4096)):
        csv = tmp_path / f"out-{vectorized}-{chunk}.csv"
        s = replay_file(log, cfg, options=ReplayOptions(vectorized=vectorized, chunk_bytes=chunk), csv_out=csv)
        assert s.vectorized == vectorized
        results.append((csv.read_bytes(), s.stale_by_quantity))
    assert results[1] == results[0] and results[2] == results[0]
    # stale from 1.53 s to the end (2.49 s; and at the first tick, before any frame), not
    # only from 1.99 s (the 0.5 s fallback)
    assert results[0][1]["steering_wheel_angle"] == 1 + 97


def test_a_reload_keeps_the_cycle_the_core_measured(tmp_path: Path) -> None:
    """SIGHUP with the inputs unchanged: the new core uses the measured 10 ms from its first
    tick (not 0.5 s again until it has measured anew)."""
    from cvsi_can.reload import carry_over

    db = db_of("no_cycle_time.dbc")
    cfg = load_config(write_profile(tmp_path, "no_cycle_time.dbc"))
    old = MonitorCore(cfg)
    frames = drive(db, 1.2)
    tick_through(old, frames)
    assert old.timeouts["steering_wheel_angle"] == pytest.approx(0.03, abs=1e-6)
    new = MonitorCore(cfg)
    carry_over(old, new)
    last_steer = max(t for t, i, _ in frames if i == 0x76)
    out, _ = new.tick(last_steer + 0.045)
    assert new.timeouts["steering_wheel_angle"] == pytest.approx(0.03, abs=1e-6)
    assert "steering_wheel_angle" in out.stale
