"""`cvsi-can replay` (cvsi_can/replay.py, cvsi_can/cli/replay.py).

The RAV4 recording is comma2k19 (comma.ai), MIT licence (tests/files/rav4/README.md).
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import math
import random
import shutil
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from cvsi_can.cli import main
from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.io.candump import CandumpError, format_line, iter_frames, parse_line
from cvsi_can.replay import CSV_HEADER, ProgressBar, ReplayOptions, ReplaySummary, replay_file, replay_frames

pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parents[1]
RAV4 = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"
DB: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
STATUS = DB.get_message_by_name("CVSI_Status")
I_ST, L, VCH2 = 13.5, 2.73, 624.96  # docs/method.md §3 Table 1 vehicle: vch = 25 m/s


# --------------------------------------------------------------------------- synthetic drives


class Encoder:
    """Input frames of the default profile with CRC (docs/method.md §7) and alive counters."""

    def __init__(self) -> None:
        self.counters: dict[str, int] = {}

    def frame(self, name: str, **signals: float) -> tuple[int, bytes]:
        msg = DB.get_message_by_name(name)
        c = self.counters.get(name, 0)
        self.counters[name] = (c + 1) & 0xF
        data = bytearray(msg.encode({"CRC": 0, "Counter": c, **signals}))
        data[0] = e2e_crc(msg.frame_id, data)
        return msg.frame_id, bytes(data)


def steady_turn_lines(
    seconds: float, *, t0: float = 1000.0, v: float = 20.0, swa_deg: float = 30.0, seed: int = 1, noise: int = 3
) -> list[str]:
    """A steady circular drive (Eq. 9) on the default bus, plus ``noise`` unrelated frames per 10 ms."""
    rnd = random.Random(seed)
    enc = Encoder()
    yaw = (v / (I_ST * L)) / (1.0 + v * v / VCH2) * math.radians(swa_deg)
    out = []
    for k in range(int(seconds * 100)):
        t = t0 + k * 0.01
        frames = [
            (t + 0.0011, *enc.frame("SteeringWheel", SteeringWheelAngle=swa_deg, SteeringWheelSpeed=0.0)),
            (
                t + 0.0023,
                *enc.frame("ESP_Sensors", YawRate=math.degrees(yaw), LateralAccel=v * yaw, LongitudinalAccel=0),
            ),
        ]
        if k % 2 == 0:
            kmh = v * 3.6
            frames.append(
                (
                    t + 0.0047,
                    *enc.frame("WheelSpeeds", WheelSpeedFL=kmh, WheelSpeedFR=kmh, WheelSpeedRL=kmh, WheelSpeedRR=kmh),
                )
            )
        for _ in range(noise):
            frames.append(
                (t + rnd.random() * 0.01, rnd.choice([0x100, 0x2A0, 0x7DF, 0x555]), rnd.randbytes(rnd.randint(0, 8)))
            )
        frames.sort(key=lambda f: f[0])
        out += [format_line(ts, "vcan0", fid, data) for ts, fid, data in frames]
    return out


def write(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(lines))
    return path


@pytest.fixture(scope="module")
def default() -> Config:
    return load_config(None, "default")


@pytest.fixture(scope="module")
def rav4() -> Config:
    return load_config(None, "toyota-rav4")


def status_frames(path: Path) -> list[tuple[int, dict[str, Any], bytes]]:
    """(timestamp µs, decoded signals, payload) of the CVSI_Status frames, decoded with cantools alone."""
    out = []
    for line in path.read_text().splitlines():
        ts_s, _, frame = line.split()
        ident, _, hexdata = frame.partition("#")
        if int(ident, 16) != STATUS.frame_id:
            continue
        data = bytes.fromhex(hexdata)
        sec, frac = ts_s[1:-1].split(".")
        out.append((int(sec) * 1_000_000 + int(frac), STATUS.decode(data, decode_choices=False), data))
    return out


def _fields(s: ReplaySummary) -> dict[str, Any]:
    d = dataclasses.asdict(s)
    for k in ("seconds", "vectorized", "outputs"):
        d.pop(k)
    return d


# --------------------------------------------------------------------------- the RAV4 recording


def test_rav4_recording_no_unstable_class_and_valid_when_fresh(rav4: Config, tmp_path: Path, capsys: Any) -> None:
    out, csv = tmp_path / "rav4.log", tmp_path / "rav4.csv"
    rc = main(["replay", str(RAV4), "--profile", "toyota-rav4", "-o", str(out), "--csv", str(csv)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "53800 frames" in err and "ticks: 6000" in err
    frames = [f for _, _, f in iter_frames(RAV4)]
    first, last = frames[0].timestamp_us, frames[-1].timestamp_us
    ticks = status_frames(out)
    # ticks at t0 + k * 10 ms through the last frame, on the log's own clock and interface
    assert [t for t, _, _ in ticks] == list(range(first, last + 1, 10_000))
    assert out.read_text().split("\n")[0].split()[1] == "can0"
    stale_names = ("StaleSteeringWheelAngle", "StaleWheelSpeed", "StaleYawRate")
    for t, sig, _ in ticks:
        assert sig["CVSI"] not in (-1, 4, 5), t  # a normal commute: never an unstable class
        fresh = not any(sig[n] for n in stale_names) and not any(
            v for k, v in sig.items() if k.startswith("Implausible")
        )
        if fresh:
            assert sig["Valid"] == 1, t
    # and it is fresh from the second tick on (all three messages arrive at ~89 Hz)
    assert all(sig["Valid"] == 1 for _, sig, _ in ticks[1:])
    assert ticks[0][1]["Valid"] == 0  # the first tick comes before any input is complete
    rows = csv.read_text().splitlines()
    assert rows[0] == CSV_HEADER + ",sideslip_rate,evidence" and len(rows) == 1 + len(ticks)
    assert all(r.split(",")[7] == "1" and r.split(",")[6] in {"0", "1", "2", "3"} for r in rows[2:])


def test_vectorized_equals_per_frame_on_rav4(rav4: Config, tmp_path: Path) -> None:
    res = {}
    for vec in (True, False):
        o, c = tmp_path / f"{vec}.log", tmp_path / f"{vec}.csv"
        s = replay_file(RAV4, rav4, options=ReplayOptions(vectorized=vec, chunk_bytes=1 << 18), log_out=o, csv_out=c)
        res[vec] = (o.read_bytes(), c.read_bytes(), _fields(s))
        assert s.vectorized == vec
    assert res[True] == res[False]


# --------------------------------------------------------------------------- identity of the two paths


def nasty_log(tmp_path: Path) -> Path:
    """A drive with everything the readers must get right, in one file."""
    lines = steady_turn_lines(4.0, noise=2)
    enc = Encoder()
    _, good = enc.frame("ESP_Sensors", YawRate=50.0, LateralAccel=1.0, LongitudinalAccel=0)
    ts = [parse_line(x).timestamp_us for x in lines]  # type: ignore[union-attr]

    def at(i: int) -> float:
        return ts[i] / 1e6

    extra = {
        50: format_line(at(50), "vcan0", 0x130, good[:7] + bytes([good[7] ^ 0xFF])),  # bad CRC
        60: format_line(at(60), "vcan0", 0x20000000 | 0x130, good, is_error_frame=True),  # error frame, class = ESP ID
        70: format_line(at(70), "vcan0", 0x130, b"", is_remote_frame=True, dlc=8),
        80: format_line(at(80), "vcan0", 0x130, good, is_extended_id=True),  # same number, extended: not ours
        90: format_line(at(90), "vcan0", 0x130, good + bytes(4), is_fd=True),  # FD, wrong length
        100: format_line(at(100), "vcan0", 0xC2, good[:4]),  # short frame
        110: f"({ts[110] // 1_000_000}.{ts[110] % 1_000_000:06d}) vcan0 130#{good.hex('.')}\n",  # separators
        120: format_line(at(120) - 0.3, "vcan0", 0x123, b"\x01"),  # 0.3 s backwards
        130: format_line(at(130), "vcan0", 0x130, good, dlc=9),  # 8 bytes, DLC 9 (len8_dlc)
        200: "\n",
    }
    out = []
    for i, line in enumerate(lines):
        out.append(line)
        if i in extra:
            out.append(extra[i])
    # a 1-hour gap, then 1 s more driving
    out += steady_turn_lines(1.0, t0=ts[-1] / 1e6 + 3600.0, seed=2, noise=1)
    return write(tmp_path / "nasty.log", out)


@pytest.mark.parametrize("merge", [False, True])
def test_vectorized_equals_per_frame_on_a_nasty_log(default: Config, tmp_path: Path, merge: bool) -> None:
    p = nasty_log(tmp_path)
    res = {}
    for vec in (True, False):
        o, c = tmp_path / f"{vec}.log", tmp_path / f"{vec}.csv"
        opts = ReplayOptions(vectorized=vec, merge=merge, chunk_bytes=5000)
        s = replay_file(p, default, options=opts, log_out=o, csv_out=c)
        res[vec] = (o.read_bytes(), c.read_bytes(), _fields(s))
    assert res[True] == res[False]
    s = replay_file(p, default)
    assert s.error_frames == 1 and s.remote_frames == 1 and s.blank_lines == 1
    assert s.rejections[("yaw_rate", "crc")] == 1
    assert s.rejections[("steering_wheel_angle", "dlc")] == 1
    assert s.rejections[("yaw_rate", "dlc")] == 1  # the FD frame
    assert s.backwards == 1 and s.gaps == 1
    # 4 s + 1 s of the three messages, + CRC, FD, short, separated and len8_dlc frames (not the extended one)
    assert s.relevant == 400 + 400 + 200 + 100 + 100 + 50 + 5


def test_inputs_faster_than_the_ticks_with_spikes(default: Config, tmp_path: Path) -> None:
    """Several samples per quantity between ticks, some of them spikes the core rejects: both paths agree."""
    enc = Encoder()
    rnd = random.Random(5)
    lines = []
    for k in range(600):  # 1.2 s at 500 Hz (5 samples per tick)
        t = 2000.0 + k * 0.002
        swa = 30.0 + (400.0 if rnd.random() < 0.03 else 0.0)  # a 400 deg spike now and then
        lines.append(
            format_line(t + 0.0001, "can0", *enc.frame("SteeringWheel", SteeringWheelAngle=swa, SteeringWheelSpeed=0))
        )
        yaw = 9.5 + (90.0 if rnd.random() < 0.03 else 0.0)
        lines.append(
            format_line(
                t + 0.0003, "can0", *enc.frame("ESP_Sensors", YawRate=yaw, LateralAccel=3.3, LongitudinalAccel=0)
            )
        )
        if k % 4 == 0:
            kmh = 72.0
            w = enc.frame("WheelSpeeds", WheelSpeedFL=kmh, WheelSpeedFR=kmh, WheelSpeedRL=kmh, WheelSpeedRR=kmh)
            lines.append(format_line(t + 0.0005, "can0", *w))
    p = write(tmp_path / "fast.log", lines)
    res = {}
    for vec in (True, False):
        o, c = tmp_path / f"{vec}.log", tmp_path / f"{vec}.csv"
        s = replay_file(p, default, options=ReplayOptions(vectorized=vec, chunk_bytes=3000), log_out=o, csv_out=c)
        res[vec] = (o.read_bytes(), c.read_bytes(), _fields(s))
    assert res[True] == res[False]
    assert sum(res[True][2]["jump_rejections"].values()) > 10  # the per-sample check was exercised


def test_replay_twice_is_byte_identical(default: Config, tmp_path: Path) -> None:
    p = nasty_log(tmp_path)
    outs = []
    for i in range(2):
        o, c = tmp_path / f"{i}.log", tmp_path / f"{i}.csv"
        replay_file(p, default, options=ReplayOptions(merge=True), log_out=o, csv_out=c)
        outs.append((o.read_bytes(), c.read_bytes()))
    assert outs[0] == outs[1]


def test_error_frame_is_counted_never_decoded(default: Config, tmp_path: Path) -> None:
    """An error frame whose class bits equal an input's ID must not change the output."""
    lines = steady_turn_lines(1.0, noise=0)
    enc = Encoder()
    _, bogus = enc.frame("ESP_Sensors", YawRate=-200.0, LateralAccel=-20.0, LongitudinalAccel=0)
    # python-can would read this as a data frame of ID 0x130 (no bus-error bit)
    err = "(1000.505000) vcan0 20000130#" + bogus.hex().upper() + "\n"
    with_err = write(tmp_path / "err.log", [*lines[:150], err, *lines[150:]])
    without = write(tmp_path / "plain.log", lines)
    a = replay_file(with_err, default, log_out=tmp_path / "a.log")
    b = replay_file(without, default, log_out=tmp_path / "b.log")
    assert a.error_frames == 1 and a.frames == b.frames + 1 and a.relevant == b.relevant
    assert (tmp_path / "a.log").read_bytes() == (tmp_path / "b.log").read_bytes()


# --------------------------------------------------------------------------- the timeline rule


def test_frames_at_a_tick_instant_are_fed_before_it(default: Config) -> None:
    """Replay against a hand-driven core: ticks at t0 + k·10 ms, frames with t <= tick first."""
    lines = steady_turn_lines(0.5, noise=0)
    frames = [f for f in (parse_line(x) for x in lines) if f is not None]
    # move some frames exactly onto tick instants
    frames = [
        dataclasses.replace(f, timestamp_us=f.timestamp_us - f.timestamp_us % 10_000 + 10_000) if i % 5 == 0 else f
        for i, f in enumerate(frames)
    ]
    frames.sort(key=lambda f: f.timestamp_us)
    got: list[tuple[int, bytes]] = []
    replay_frames(frames, default, on_tick=lambda t, out, payload: got.append((t, payload)))
    core = MonitorCore(default)
    want = []
    t0 = frames[0].timestamp_us
    k, i = 0, 0
    while t0 + 10_000 * k <= frames[-1].timestamp_us:
        tick = t0 + 10_000 * k
        while i < len(frames) and frames[i].timestamp_us <= tick:
            core.feed(frames[i].timestamp, frames[i].arbitration_id, frames[i].data)
            i += 1
        want.append((tick, core.tick(tick / 1e6)[1]))
        k += 1
    assert got == want
    assert sum(1 for f in frames if f.timestamp_us % 10_000 == t0 % 10_000) > 10  # the case was exercised


def test_a_long_gap_goes_stale_and_is_not_ticked_through(default: Config, tmp_path: Path) -> None:
    first = steady_turn_lines(2.0, t0=1000.0, noise=0)
    second = steady_turn_lines(2.0, t0=1000.0 + 3600.0, noise=0, seed=3)
    p = write(tmp_path / "gap.log", first + second)
    o = tmp_path / "gap.out.log"
    s = replay_file(p, default, options=ReplayOptions(max_gap=2.0), log_out=o)
    ticks = status_frames(o)
    a_last = parse_line(first[-1]).timestamp_us  # type: ignore[union-attr]
    b_first = parse_line(second[0]).timestamp_us  # type: ignore[union-attr]
    before = [t for t in ticks if t[0] <= a_last]
    during = [t for t in ticks if a_last < t[0] < b_first]
    after = [t for t in ticks if t[0] >= b_first]
    assert s.gaps == 1 and abs(s.gap_skipped_us - (b_first - a_last - 2_000_000)) == 0
    # the gap is replayed as exactly max_gap = 2 s of ticks, on the log clock after the last frame
    assert len(during) == 200 and during[0][0] > a_last and during[-1][0] <= a_last + 2_000_000
    assert all(sig["Valid"] == 0 and sig["StaleYawRate"] == 1 for _, sig, _ in during[10:])
    # then the log's own clock again, with the same 10 ms spacing
    assert after[0][0] - b_first < 10_000
    assert all(b[0] - a[0] == 10_000 for a, b in itertools.pairwise(after))
    assert len(ticks) == len(before) + 200 + len(after) < 700
    assert sum(1 for _, sig, _ in after if sig["Valid"] == 1) > 100  # fresh again after the gap


def test_a_small_step_back_is_fed_at_the_latest_time(default: Config, tmp_path: Path) -> None:
    lines = steady_turn_lines(1.0, noise=0)
    late = parse_line(lines[100])
    assert late is not None
    moved = format_line(None, late.channel, late.arbitration_id, late.data, timestamp_us=late.timestamp_us - 500_000)
    p = write(tmp_path / "back.log", [*lines[:100], moved, *lines[101:]])
    q = write(tmp_path / "fwd.log", lines)
    s = replay_file(p, default, log_out=tmp_path / "p.log")
    replay_file(q, default, log_out=tmp_path / "q.log")
    prev = parse_line(lines[99])
    assert prev is not None
    assert s.backwards == 1 and s.max_backwards_us == prev.timestamp_us - (late.timestamp_us - 500_000)
    # fed in file order at the latest time (that of the frame before it): here, the same output
    assert (tmp_path / "p.log").read_bytes() == (tmp_path / "q.log").read_bytes()


def test_concatenated_logs_with_a_clock_reset(default: Config, tmp_path: Path) -> None:
    a = steady_turn_lines(1.0, t0=5000.0, noise=0)
    b = steady_turn_lines(1.0, t0=100.0, noise=0)
    p = write(tmp_path / "cat.log", a + b)
    o = tmp_path / "cat.out.log"
    s = replay_file(p, default, log_out=o)
    ts = [t for t, _, _ in status_frames(o)]
    assert s.gaps == 1
    assert ts[0] == parse_line(a[0]).timestamp_us  # type: ignore[union-attr]
    assert 100_000_000 <= ts[-1] <= 101_100_000  # the second part is output on its own clock
    assert len(ts) < 500


# --------------------------------------------------------------------------- bad input, atomic output


def test_malformed_line_stops_with_file_and_line(tmp_path: Path, capsys: Any) -> None:
    lines = steady_turn_lines(0.2, noise=0)
    lines.insert(4, "(1000.040000) vcan0 0C2#12345\n")
    p = write(tmp_path / "bad.log", lines)
    out, csv = tmp_path / "o.log", tmp_path / "o.csv"
    for extra in ([], ["--per-frame"]):
        rc = main(["replay", str(p), "-o", str(out), "--csv", str(csv), *extra])
        assert rc == 1
        err = capsys.readouterr().err
        assert f"{p}:5: expected data as pairs of hex digits, got '12345'" in err
        assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.log"]  # nothing written, no temp left
    rc = main(["replay", str(p), "-o", str(out), "--skip-bad"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "skipped 1 malformed lines (data 1)" in err and f"{p}:5:" in err
    assert out.exists()


def test_killed_replay_leaves_no_complete_looking_output(tmp_path: Path) -> None:
    p = write(tmp_path / "in.log", steady_turn_lines(1.0))
    out = tmp_path / "out.log"
    code = (
        "import os, signal, sys\n"
        "from cvsi_can.config import load_config\n"
        "from cvsi_can.replay import ReplayOptions, replay_file\n"
        "def die(done, total):\n"
        "    if done > 4000: os.kill(os.getpid(), signal.SIGKILL)\n"
        "replay_file(sys.argv[1], load_config(None, 'default'), options=ReplayOptions(chunk_bytes=2000),\n"
        "            log_out=sys.argv[2], progress=die)\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(p), str(out)], check=False)
    assert r.returncode == -9
    assert not out.exists()
    assert all(x.name in ("in.log",) or x.name.endswith(".part") for x in tmp_path.iterdir())


def test_sigterm_removes_partial_outputs(tmp_path: Path) -> None:
    p = write(tmp_path / "in.log", steady_turn_lines(1.0))
    out = tmp_path / "out.log"
    code = (
        "import os, signal, sys\n"
        "from cvsi_can.cli import main\n"
        "import cvsi_can.replay as r\n"
        "orig = r.iter_chunks\n"
        "def chunks(*a, **k):\n"
        "    for i, c in enumerate(orig(*a, **{**k, 'chunk_bytes': 2000})):\n"
        "        if i == 2: os.kill(os.getpid(), signal.SIGTERM)\n"
        "        yield c\n"
        "r.iter_chunks = chunks\n"
        "sys.exit(main(['replay', sys.argv[1], '-o', sys.argv[2]]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(p), str(out)], check=False, capture_output=True)
    assert r.returncode == 128 + 15
    assert sorted(x.name for x in tmp_path.iterdir()) == ["in.log"]


# --------------------------------------------------------------------------- outputs, CLI


def test_merge_output_is_a_playable_candump_log(default: Config, tmp_path: Path) -> None:
    lines = steady_turn_lines(1.0)
    p = write(tmp_path / "in.log", lines)
    o = tmp_path / "merged.log"
    s = replay_file(p, default, options=ReplayOptions(merge=True), log_out=o)
    written = o.read_text().splitlines()
    merged = [x for x in written if " 3E1#" not in x]  # CVSI_Diag: every 10th tick, beside its status line
    assert len(written) - len(merged) == (s.ticks + 9) // 10
    assert len(merged) == len(lines) + s.ticks
    assert [x for x in merged if "3E0#" not in x] == [x.rstrip("\n") for x in lines]
    stamps = [parse_line(x).timestamp_us for x in merged]  # type: ignore[union-attr]
    assert stamps == sorted(stamps)
    from cantools.logreader import Parser

    assert sum(1 for _ in Parser(io.StringIO(o.read_text()))) == len(written)
    # a tick follows every frame at or before it, precedes every later frame
    for i, x in enumerate(merged):
        if "3E0#" in x and 0 < i < len(merged) - 1:
            assert stamps[i - 1] <= stamps[i] < stamps[i + 1] or "3E0#" in merged[i + 1]


@pytest.mark.skipif(shutil.which("log2long") is None, reason="can-utils (log2long, canplayer's parser) not installed")
def test_can_utils_read_the_output(default: Config, tmp_path: Path) -> None:
    """log2long uses can-utils' parse_canframe, the parser of canplayer."""
    p = nasty_log(tmp_path)
    o = tmp_path / "merged.log"
    replay_file(p, default, options=ReplayOptions(merge=True), log_out=o)
    lines = o.read_text().splitlines()
    r = subprocess.run(["log2long"], input=o.read_text(), capture_output=True, text=True, check=True)
    long = r.stdout.splitlines()
    assert len(long) == len(lines)
    assert sum("ERRORFRAME" in x for x in long) == 1
    assert sum("remote request" in x for x in long) == 1
    status = [x for x in long if " 3E0 " in x]
    assert len(status) == sum(" 3E0#" in x for x in lines) > 400


def test_csv_columns_and_classes_of_a_steady_turn(default: Config, tmp_path: Path) -> None:
    p = write(tmp_path / "turn.log", steady_turn_lines(4.0))
    c = tmp_path / "turn.csv"
    replay_file(p, default, csv_out=c)
    rows = [r.split(",") for r in c.read_text().splitlines()]
    assert ",".join(rows[0]) == "time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid" + (
        ",sideslip_rate,evidence"  # appended after the contract's columns
    )
    for r in rows[1:]:
        assert len(r) == 10
        assert (r[6] == "") == (r[7] == "0")
    # steady state at 20 m/s, 30 deg: q = v²/vch² = 0.64 -> understeer (1), vch² = 625 m²/s² (Eq. 12)
    tail = rows[-50:]
    assert {r[6] for r in tail} == {"1"}
    assert all(abs(float(r[1]) - 20.0) < 0.2 for r in tail)
    assert all(abs(float(r[2]) - math.radians(30.0)) < 0.01 for r in tail)
    assert all(abs(float(r[5]) - VCH2) / VCH2 < 0.05 for r in tail)


def test_several_inputs_in_parallel(default: Config, tmp_path: Path, capsys: Any) -> None:
    a = write(tmp_path / "a.log", steady_turn_lines(1.0, seed=1))
    b = write(tmp_path / "b.log", steady_turn_lines(1.0, seed=2, swa_deg=-20))
    outdir = tmp_path / "out"
    rc = main(["replay", str(a), str(b), "-j", "2", "-o", f"{outdir}/", "--csv", str(tmp_path / "{stem}-ticks.csv")])
    assert rc == 0
    for x in (a, b):
        single = tmp_path / f"{x.stem}.single.log"
        replay_file(x, default, log_out=single)
        assert (outdir / f"{x.stem}.cvsi.log").read_bytes() == single.read_bytes()
        assert (tmp_path / f"{x.stem}-ticks.csv").exists()
    assert main(["replay", str(a), str(b), "-o", str(tmp_path / "one.log")]) == 2
    assert "expected a directory or a pattern containing {stem}" in capsys.readouterr().err


def test_other_formats_through_python_can(default: Config, tmp_path: Path) -> None:
    lines = steady_turn_lines(1.0, noise=1)
    frames = [f for f in (parse_line(x) for x in lines) if f is not None]
    blf = tmp_path / "x.blf"
    with can.BLFWriter(str(blf)) as w:
        for f in frames:
            w.on_message_received(
                can.Message(
                    timestamp=f.timestamp, arbitration_id=f.arbitration_id, data=f.data, channel=1, is_extended_id=False
                )
            )
    a = replay_file(blf, default, log_out=tmp_path / "blf.out.log")
    b = replay_file(write(tmp_path / "x.log", lines), default, log_out=tmp_path / "log.out.log")
    assert a.frames == b.frames and a.ticks == b.ticks
    pa = [d for _, _, d in status_frames(tmp_path / "blf.out.log")]
    pb = [d for _, _, d in status_frames(tmp_path / "log.out.log")]
    # BLF keeps the relative times (to the microsecond here): identical output
    assert pa == pb


def test_progress_bar_only_on_a_terminal() -> None:
    quiet = io.StringIO()
    bar = ProgressBar("x.log", stream=quiet)
    bar(50, 100)
    bar.close()
    assert quiet.getvalue() == ""

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    bar = ProgressBar("x.log", stream=tty, interval=0.0)
    bar(50, 100)
    bar(100, 100)
    bar.close()
    assert "\rx.log [" in tty.getvalue() and " 50.0%" in tty.getvalue() and "100.0%" in tty.getvalue()


def test_candump_error_type_is_exported() -> None:
    assert issubclass(CandumpError, ValueError)


# --------------------------------------------------------------------------- live vs replay


def test_live_daemon_and_replay_of_its_recording_give_identical_status_frames(default: Config, tmp_path: Path) -> None:
    from cvsi_can.daemon import Daemon

    # a slow machine must not make the live inputs stale: this test is about identity, not timing
    config = default.replace(loop=dataclasses.replace(default.loop, stale_factor=10.0))
    channel = f"cvsi-replay-{uuid.uuid4().hex[:8]}"
    record = tmp_path / "live.log"
    live: list[bytes] = []
    daemon = Daemon(config, interface="virtual", channel=channel, record=record, on_tick=lambda o, p: live.append(p))
    th = threading.Thread(target=daemon.run, daemon=True)
    th.start()
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        frames = [f for f in (parse_line(x) for x in steady_turn_lines(1.5, noise=0)) if f is not None]
        start = time.monotonic()
        t0 = frames[0].timestamp
        for f in frames:  # real time, so that the daemon ticks between frames
            delay = (f.timestamp - t0) - (time.monotonic() - start)
            if delay > 0:
                time.sleep(delay)
            tx.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        time.sleep(0.1)
    finally:
        daemon.stop()
        th.join(10)
        tx.shutdown()
    assert not th.is_alive() and len(live) > 100
    out = tmp_path / "replayed.log"
    s = replay_file(record, config, options=ReplayOptions(ticks_from_log=True), log_out=out)
    assert s.log_ticks == len(live) and s.ticks == len(live)
    user = tmp_path / "slow.toml"
    user.write_text("[loop]\nstale_factor = 10.0\n")
    out_cli = tmp_path / "replayed-cli.log"
    assert main(["replay", str(record), "--ticks-from-log", "--config", str(user), "-o", str(out_cli)]) == 0
    assert out_cli.read_bytes() == out.read_bytes()
    replayed = [d for _, _, d in status_frames(out)]
    assert replayed == live
    assert any(STATUS.decode(p)["Valid"] == 1 for p in live)  # the drive was seen, not only "not available"
    # and the replayed log is the recording's status lines, byte for byte
    recorded = [x for x in record.read_text().splitlines() if " 3E0#" in x or " 3E1#" in x]  # CVSI_Diag too
    assert out.read_text().splitlines() == recorded


def test_replaying_a_replay_notes_the_output_frames(default: Config, tmp_path: Path) -> None:
    merged = tmp_path / "merged.log"
    first = replay_file(
        write(tmp_path / "in.log", steady_turn_lines(1.0)), default, options=ReplayOptions(merge=True), log_out=merged
    )
    again = [replay_file(merged, default, options=ReplayOptions(vectorized=v)) for v in (True, False)]
    assert again[0].output_frames == again[1].output_frames == first.ticks
    assert "--ticks-from-log replays them" in again[0].format()
    # and with --ticks-from-log the replay of a replay reproduces it
    o = tmp_path / "again.log"
    s = replay_file(merged, default, options=ReplayOptions(ticks_from_log=True), log_out=o)
    assert s.log_ticks == first.ticks and s.output_frames == 0
    assert o.read_text().splitlines() == [x for x in merged.read_text().splitlines() if " 3E0#" in x or " 3E1#" in x]


def test_block_csv_rows_equal_the_per_tick_rows_on_edge_values(tmp_path: Path) -> None:
    """The block formatter (_csv_rows: %r per float, 'nan' emptied per block) writes what the
    per-tick one (ReplayOutputs.tick: _fmt_float per field) writes, on the values where float
    formatting differs: NaN, None, ±inf, -0.0, exponents, an int that must print as a float."""
    import numpy as np

    from cvsi_can import replay_outputs as ro
    from cvsi_can.types import Cvsi, EstimatorKind, Evidence, TickOutput

    edge: list[Any] = [math.nan, math.inf, -math.inf, -0.0, 0.0, 1e16, 1.5e-5, 1e-4, 123456789.125, 3, -2.5]
    rng = random.Random(3)
    outs = []
    for i in range(300):
        pick = [rng.choice(edge) if rng.random() < 0.5 else rng.uniform(-50, 50) for _ in range(6)]
        cvsi = rng.choice([None, *Cvsi])
        outs.append(
            TickOutput(
                float(i),
                cvsi is not None and rng.random() < 0.8,
                cvsi,
                None if rng.random() < 0.2 else pick[0],
                None,
                pick[1],
                pick[2],
                pick[3],
                pick[4],
                EstimatorKind.YAW_RATE,
                sideslip_rate=pick[5],
                evidence=rng.choice(list(Evidence)),
            )
        )
    log_us = np.arange(300, dtype=np.int64) * 10_000 + 1_700_000_000_000_000
    per_tick = ro.ReplayOutputs(None, str(tmp_path / "a.csv"), False, 0x3E0, False)
    for t, o in zip(log_us.tolist(), outs, strict=True):
        per_tick.tick(t, o, b"\0" * 8)
    per_tick.commit()
    block = ro.ReplayOutputs(None, str(tmp_path / "b.csv"), False, 0x3E0, False)
    block.ticks(log_us, outs, [b"\0" * 8] * 300)
    block.commit()
    assert (tmp_path / "b.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
    assert b",," in (tmp_path / "a.csv").read_bytes() and b"inf" in (tmp_path / "a.csv").read_bytes()


class _Drained:
    """A CVSI_Diag source with a fixed schedule: the payloads 'sent' at given ticks."""

    ident = "3E1"

    def __init__(self, sent: dict[int, bytes]) -> None:
        self.sent = sent
        self.k = 0  # ticks seen by the per-tick writer
        self.block: list[tuple[int, bytes]] = []

    def drain(self) -> list[tuple[int, bytes]]:
        if self.block:
            out, self.block = self.block, []
            return out
        p = self.sent.get(self.k)
        self.k += 1
        return [] if p is None else [(0, p)]


@pytest.mark.parametrize(
    ("start_us", "step_us"),
    [
        (1_700_000_000_000_000, 10_000),  # a real clock: one width
        (9_990_000, 1_000),  # seconds 9 -> 10: the stamps change width inside the block
        (0, 333),  # from zero, microseconds that are not a round step
    ],
)
def test_block_status_lines_equal_the_per_tick_lines(tmp_path: Path, start_us: int, step_us: int) -> None:
    """The block writer's -o lines (one byte matrix per block: stamp digits, payload hex) are
    the per-tick writer's, with each CVSI_Diag line after its tick's status line."""
    import numpy as np

    from cvsi_can import replay_outputs as ro
    from cvsi_can.types import EstimatorKind, TickOutput

    rng = random.Random(5)
    n = 40
    payloads = [bytes(rng.randrange(256) for _ in range(8)) for _ in range(n)]
    sent = {j: bytes(rng.randrange(256) for _ in range(8)) for j in (0, 9, 10, 39)}
    outs = [TickOutput(float(i), False, None, None, None, 0.0, 0.0, 0.0, 0.0, EstimatorKind.NONE) for i in range(n)]
    log_us = start_us + np.arange(n, dtype=np.int64) * step_us
    per_tick = ro.ReplayOutputs(str(tmp_path / "a.log"), None, False, 0x3E0, False)
    per_tick.diag = _Drained(sent)  # type: ignore[assignment]
    for t, o, p in zip(log_us.tolist(), outs, payloads, strict=True):
        per_tick.tick(t, o, p)
    per_tick.commit()
    block = ro.ReplayOutputs(str(tmp_path / "b.log"), None, False, 0x3E0, False)
    source = _Drained({})
    source.block = sorted(sent.items())
    block.diag = source  # type: ignore[assignment]
    block.ticks(log_us, outs, payloads)
    block.commit()
    a = (tmp_path / "a.log").read_text()
    assert (tmp_path / "b.log").read_text() == a
    assert a.count(" 3E1#") == len(sent) and a.count(" 3E0#") == n
    first = a.splitlines()[0]
    sec, frac = divmod(start_us, 1_000_000)
    assert first == f"({sec}.{frac:06d}) can0 3E0#{payloads[0].hex().upper()}"


def test_block_csv_floats_are_repr_on_random_bit_patterns() -> None:
    """The block CSV writes each float as ``repr`` does (its orjson fast path and the ``repr``
    fallback for 0 < |x| < 1e-4 and ±inf), on random bit patterns over every exponent, each
    power of ten's neighbours and the fallback's edges: the fast path is only trusted where
    this holds."""
    import numpy as np

    from cvsi_can import replay_outputs as ro

    rng = np.random.default_rng(15)
    bits = rng.integers(0, 2**64 - 1, 120_000, dtype=np.uint64, endpoint=True)
    x = bits.view(np.float64)
    tens = 10.0 ** np.arange(-30, 30, dtype=np.float64)
    near = np.concatenate((tens, np.nextafter(tens, 0), np.nextafter(tens, np.inf), -tens))
    edges = np.array([1e-4, 1e-7, 5e-324, 1.7976931348623157e308, 0.0, -0.0, math.inf, -math.inf, math.nan, 3.0])
    small = 10.0 ** rng.uniform(-12, -4, 30_000) * rng.choice([-1.0, 1.0], 30_000)  # (the respelled range)
    values = np.concatenate((x, near, edges, small)).tolist()
    n = len(values) // 6 * 6
    cols = [values[i:n:6] for i in range(6)]
    m = len(cols[0])
    log_us = 1_700_000_000_000_000 + np.arange(m, dtype=np.int64) * 10_000
    evidence = [j % 5 for j in range(m)]
    cvsi = [None if j % 3 else j % 7 - 1 for j in range(m)]
    valid = [j % 2 for j in range(m)]

    def fields(empty: object = None) -> Any:
        c = ro.TickColumns(empty)
        for j in range(m):
            for i in range(5):
                c.add_float(cols[i][j])
            c.fields.extend((empty if cvsi[j] is None else cvsi[j], valid[j]))
            c.add_float(cols[5][j])
            c.fields.append(evidence[j])
        return c

    import orjson

    texts = [
        ro._csv_rows(log_us, ro.stamp_matrix(log_us), fields()),
        ro._csv_rows(log_us, None, fields()),  # (no stamp matrix: stamps across a power of ten)
        ro._csv_rows(log_us, ro.stamp_matrix(log_us), fields(orjson.Fragment(b""))),  # (empty fields as fragments)
    ]
    assert texts[0] == texts[2]
    assert texts[0] == texts[1]
    rows = texts[0].decode("ascii").split("\n")
    assert rows[-1] == "" and len(rows) == m + 1
    for j, row in enumerate(rows[:-1]):
        want = [ro._fmt_float(cols[c][j]) for c in range(6)]
        got = row.split(",")
        assert got[0] == ro._stamp_text(int(log_us[j])) and got[9] == str(evidence[j])
        assert got[6:8] == ["" if cvsi[j] is None else str(cvsi[j]), str(j % 2)]
        assert [*got[1:6], got[8]] == want, (j, row)
