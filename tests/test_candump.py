"""candump parser (exact and vectorized), writer and atomic output (cvsi_can/io/candump.py)."""

from __future__ import annotations

import gzip
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cvsi_can.io.candump import (
    CAN_ERR_FLAG,
    F_ERR,
    F_EXT,
    F_RTR,
    FD_LENGTHS,
    AtomicFile,
    BadLines,
    CandumpError,
    CandumpWriter,
    Frame,
    LineError,
    format_frame,
    format_line,
    iter_chunks,
    iter_frames,
    parse_line,
    timestamp_to_us,
)

# --------------------------------------------------------------------------- exact parser, by example


def test_standard_extended_remote_fd_error() -> None:
    f = parse_line("(1436509052.249713) vcan0 123#DEADBEEF")
    assert f == Frame(1436509052249713, "vcan0", 0x123, bytes.fromhex("DEADBEEF"))
    assert f.timestamp == 1436509052.249713
    f = parse_line("(0.000001) can1 12345678#")
    assert f is not None and f.is_extended_id and f.arbitration_id == 0x12345678 and f.data == b""
    # 3 digits is standard even when the value is small; 8 digits is extended even when small
    f = parse_line("(1.000000) can0 00000024#01")
    assert f is not None and f.is_extended_id and f.arbitration_id == 0x24
    f = parse_line("(1.000000) can0 7FF#R")
    assert f is not None and f.is_remote_frame and f.length == 0 and f.data == b""
    f = parse_line("(1.000000) can0 123#R5")
    assert f is not None and f.is_remote_frame and f.dlc == 5
    f = parse_line("(1.000000) can0 123##3" + "AB" * 12)
    assert f is not None and f.is_fd and f.bitrate_switch and f.error_state_indicator and len(f.data) == 12
    f = parse_line("(1.000000) can0 123##0")
    assert f is not None and f.is_fd and f.data == b"" and not f.bitrate_switch
    f = parse_line("(1.000000) can0 20000004#0004000000000000")
    assert f is not None and f.is_error_frame and f.arbitration_id == 0x4
    assert f.data == bytes.fromhex("0004000000000000") and not f.is_extended_id


def test_accepted_variants() -> None:
    base = parse_line("(1.500000) can0 123#1122")
    assert parse_line("(1.500000) can0 123#11.22") == base  # can-utils' '.' separator
    assert parse_line("(1.500000) can0 123#1122 R") == base  # python-can's writer
    assert parse_line("(1.500000) can0 123#1122\r\n") == base
    assert parse_line("(1.5) can0 123#1122") == base
    assert parse_line("(1.5000004) can0 123#1122") == base  # rounded to the microsecond
    assert parse_line("(1.4999995) can0 123#1122") == base  # half up
    assert parse_line("(1.500000) can0 123#aabb") == parse_line("(1.500000) can0 123#AABB")
    f = parse_line("(1.000000) can0 123#1122334455667788_C")
    assert f is not None and f.dlc == 12 and len(f.data) == 8
    assert parse_line("") is None and parse_line("   \n") is None


@pytest.mark.parametrize(
    ("line", "kind", "expected"),
    [
        ("1.000000 can0 123#00", "timestamp", "expected a timestamp '(SECONDS.MICROSECONDS)'"),
        ("(1,000000) can0 123#00", "timestamp", "expected a timestamp"),
        ("(-1.000000) can0 123#00", "timestamp", "expected a timestamp"),
        ("(1000000000000.000000) can0 123#00", "timestamp", "at most 12 digits of seconds"),
        ("(1.000000) can0", "fields", "expected 3 fields"),
        ("(1.000000) can0 123#00 X", "fields", "expected 3 fields"),
        ("(1.000000) can0 12300", "frame", "expected a frame 'ID#DATA'"),
        ("(1.000000) can0 1234#00", "id", "3 (standard) or 8 (extended) hex digits"),
        ("(1.000000) can0 800#00", "id", "standard CAN ID <= 7FF"),
        ("(1.000000) can0 G23#00", "id", "hex digits"),
        ("(1.000000) can0 C0000001#00", "id", "extended CAN ID <= 1FFFFFFF"),
        ("(1.000000) can0 123#0", "data", "pairs of hex digits"),
        ("(1.000000) can0 123#0G", "data", "pairs of hex digits"),
        ("(1.000000) can0 123#1.22", "data", "separated by '.'"),
        ("(1.000000) can0 123#112233445566778899", "length", "at most 8 data bytes"),
        ("(1.000000) can0 123#1122_9", "data", "only after 8 data bytes"),
        ("(1.000000) can0 123#R9", "remote", "length digit 0-8"),
        ("(1.000000) can0 123#RX", "remote", "length digit 0-8"),
        ("(1.000000) can0 123##", "fd", "one hex flags digit"),
        ("(1.000000) can0 123##0" + "00" * 9, "fd", "CAN FD length"),
        ("(1.000000) can0 20000004#R", "remote", "error frame"),
        ("(1.000000) can0 20000004##000", "fd", "error frame"),
        ("(1.000000) ca#n0 123#00", "interface", "interface name"),
    ],
)
def test_malformed_line_says_what_was_expected(line: str, kind: str, expected: str) -> None:
    with pytest.raises(LineError) as ei:
        parse_line(line)
    assert ei.value.kind == kind
    assert expected in ei.value.message


def test_file_line_in_errors_and_skip_bad(tmp_path: Path) -> None:
    p = tmp_path / "bad.log"
    p.write_bytes(
        b"(1.000000) can0 123#00\n\n(1.000100) can0 123#0\n(1.000200) can0 123#00\n(1.0003) can0 \xff23#00\nnonsense\n"
    )
    with pytest.raises(CandumpError) as ei:
        list(iter_frames(p))
    assert str(ei.value).startswith(f"{p}:3: expected data as pairs of hex digits")
    with pytest.raises(CandumpError) as ei2:
        list(iter_chunks(p))
    assert str(ei2.value) == str(ei.value)
    bad = BadLines()
    blank = [0]
    got = list(iter_frames(p, skip_bad=True, bad=bad, blank=blank))
    assert [n for n, _, _ in got] == [1, 4]
    assert bad.counts == {"data": 1, "encoding": 1, "fields": 1} and blank == [1]
    assert bad.examples[1].startswith(f"{p}:5: expected ASCII text")
    bad2 = BadLines()
    chunks = list(iter_chunks(p, skip_bad=True, bad=bad2, chunk_bytes=16))
    assert bad2.counts == bad.counts and bad2.examples == bad.examples
    assert [int(x) for c in chunks for x in c.line_no] == [1, 4]
    assert sum(c.blank_lines for c in chunks) == 1


# --------------------------------------------------------------------------- agreement with python-can

_std_id = st.integers(0, 0x7FF)
_ext_id = st.integers(0, 0x1FFFFFFF)
_ts_us = st.integers(0, 4_000_000_000 * 1_000_000)
_channel = st.sampled_from(["can0", "vcan0", "can1", "slcan0", "any"])


@st.composite
def data_frames(draw: st.DrawFn) -> Frame:
    ext = draw(st.booleans())
    can_id = draw(_ext_id if ext else _std_id)
    kind = draw(st.sampled_from(["data", "data", "remote", "fd"]))
    ts = draw(_ts_us)
    ch = draw(_channel)
    if kind == "remote":
        return Frame(ts, ch, can_id, b"", ext, True, dlc=draw(st.integers(0, 8)))
    if kind == "fd":
        n = draw(st.sampled_from(sorted(FD_LENGTHS)))
        return Frame(
            ts,
            ch,
            can_id,
            draw(st.binary(min_size=n, max_size=n)),
            ext,
            is_fd=True,
            bitrate_switch=draw(st.booleans()),
            error_state_indicator=draw(st.booleans()),
        )
    return Frame(ts, ch, can_id, draw(st.binary(max_size=8)), ext)


def _python_can(lines: list[str], tmp: Path) -> list[can.Message]:
    p = tmp / "pc.log"
    p.write_text("".join(lines))
    return list(can.CanutilsLogReader(str(p)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(data_frames(), min_size=1, max_size=30))
def test_agrees_with_python_can_on_data_frames(tmp_path: Path, frames: list[Frame]) -> None:
    lines = [format_frame(f) for f in frames]
    theirs = _python_can(lines, tmp_path)
    ours = [parse_line(line) for line in lines]
    assert ours == frames  # the writer round-trips
    assert len(theirs) == len(ours)
    for m, f in zip(theirs, ours, strict=True):
        assert f is not None
        assert m.timestamp == f.timestamp
        assert str(m.channel) == f.channel
        assert m.arbitration_id == f.arbitration_id
        assert m.is_extended_id == f.is_extended_id
        assert m.is_remote_frame == f.is_remote_frame
        assert m.is_fd == f.is_fd
        assert m.bitrate_switch == f.bitrate_switch
        assert m.error_state_indicator == f.error_state_indicator
        assert m.dlc == f.length
        assert bytes(m.data) == f.data
        assert not m.is_error_frame and not f.is_error_frame


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(err_class=st.integers(0, 0x1FFFFFFF), detail=st.binary(min_size=8, max_size=8), ts=_ts_us)
def test_error_frames_are_error_frames_where_python_can_is_wrong(
    tmp_path: Path, err_class: int, detail: bytes, ts: int
) -> None:
    line = format_line(None, "can0", err_class, detail, is_error_frame=True, timestamp_us=ts)
    assert line.split()[2].startswith(f"{CAN_ERR_FLAG | err_class:08X}#")
    ours = parse_line(line)
    assert ours == Frame(ts, "can0", err_class, detail, is_error_frame=True)
    (theirs,) = _python_can([line], tmp_path)
    if err_class & 0x80:  # CAN_ERR_BUSERROR: python-can sees the error frame but drops class, data and channel
        assert theirs.is_error_frame and theirs.arbitration_id == 0 and bytes(theirs.data) == b""
    else:  # python-can turns it into a data frame of ID (class & 0x1FFFFFFF) carrying the detail bytes
        assert not theirs.is_error_frame
        assert theirs.arbitration_id == err_class and theirs.is_extended_id and bytes(theirs.data) == detail


# --------------------------------------------------------------------------- vectorized == exact

_weird = st.sampled_from(
    [
        "",
        "   ",
        "(1.000000) can0 123#11.22",
        "(1.000000) can0 123#1122 R",
        "(1.5) can0 123#1122",
        "(1.000000)  can0 123#11",
        " (1.000000) can0 123#11",
        "(1.000000) can0 123#R",
        "(1.000000) can0 123#R3",
        "(1.000000) can0 20000080#0000000000000000",
        "(1.000000) can0 123##1AABBCCDDEEFF00112233",
        "(1.000000) averyveryverylongname0 123#11",
        "(1.000000) can\x7f 123#11",
        "(1.000000) can0 123#1122334455667788_9",
        "(0001.000000) can0 123#11",
        "(1.000000)\tcan0\t123#11",
    ]
)
_bad = st.sampled_from(
    [
        "garbage",
        "(1.000000) can0 123#1",
        "(1.000000) can0 800#00",
        "(x.000000) can0 123#00",
        "(1.000000) can0 123#0Z",
        "(1.000000) cän0 123#00",
        "(1.000000) can0 1FFFFFFFF#00",
        "(1.000000) can0 123#R9",
        "(1.000000) can0 123",
    ]
)


@st.composite
def log_text(draw: st.DrawFn) -> tuple[bytes, bool]:
    lines = []
    has_bad = False
    for _ in range(draw(st.integers(0, 40))):
        r = draw(st.integers(0, 9))
        if r < 6:
            lines.append(format_frame(draw(data_frames())).rstrip("\n"))
        elif r < 8:
            lines.append(draw(_weird))
        else:
            has_bad = True
            lines.append(draw(_bad))
    eol = draw(st.sampled_from(["\n", "\r\n", "\r\r\n"]))
    text = eol.join(lines) + (eol if draw(st.booleans()) else "")
    return text.encode("utf-8"), has_bad


def _vectorized(p: Path, chunk: int, skip_bad: bool, bad: BadLines | None) -> list[tuple[int, bytes, Frame]]:
    out = []
    for c in iter_chunks(p, chunk_bytes=chunk, skip_bad=skip_bad, bad=bad):
        # the rows' payloads decoded on demand (uniform blocks) are those of the whole block
        some = np.arange(len(c))[::3]
        mask = np.arange(len(c)) % 2 == 1
        part, by_mask = c.payload_rows(some), c.payload_rows(mask)
        assert part.shape == (some.size, 8) and part.dtype == np.uint8
        assert np.array_equal(part, c.payload[some]) and np.array_equal(c.payload_rows(some), part)
        assert np.array_equal(by_mask, c.payload[mask])
        assert c.payload.shape == (len(c), 8) and c.line_no.shape == c.line_start.shape == (len(c),)
        # the selection helpers (table look-ups on uniform blocks) are their numpy definitions
        key = c.can_id.astype(np.int64) | ((c.flags & F_EXT).astype(np.int64) << 32)
        data = (c.flags & (F_ERR | F_RTR)) == 0
        assert np.array_equal(c.keys, key)
        wanted = np.array([*key[::2].tolist(), 0x7FF, 0x123 | 1 << 32, 5 << 32, -1], dtype=np.int64)
        assert np.array_equal(c.rows_with_keys(wanted), np.isin(key, wanted) & data)
        assert c.data_keys().tolist() == sorted(set(key[data].tolist()))
        # key_groups: the same rows, each with the index of its key (distinct keys, any order)
        distinct = np.array(list(dict.fromkeys(wanted.tolist()))[::-1], dtype=np.int64)
        rows, group = c.key_groups(distinct)
        assert rows.tolist() == np.flatnonzero(np.isin(key, distinct) & data).tolist()
        assert distinct[group].tolist() == key[rows].tolist()
        assert group.dtype == (np.uint8 if distinct.size < 255 else np.intp)
        assert c.key_groups(distinct[:0])[0].size == 0
        std = not (c.flags & (F_EXT | F_ERR | F_RTR)).any()
        known = np.zeros(2048, dtype=bool)
        assert c.knows_data_keys(known) == (std and len(c) == 0)
        known[c.can_id[: len(c) // 2][(c.flags[: len(c) // 2] & (F_EXT | F_ERR | F_RTR)) == 0] & 0x7FF] = True
        assert c.knows_data_keys(known) == (std and bool(known[c.can_id & 0x7FF].all()))
        words = c.payload_words(some)
        assert words.dtype == np.dtype("<u8") and np.array_equal(words.view(np.uint8).reshape(-1, 8), part)
        for i in range(len(c)):
            out.append((int(c.line_no[i]), c.raw(i), c.frame(i)))
    return out


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(log=log_text(), chunk=st.sampled_from([8, 64, 200, 1 << 20]))
def test_vectorized_reader_equals_exact_reader(tmp_path: Path, log: tuple[bytes, bool], chunk: int) -> None:
    text, _ = log
    p = tmp_path / "x.log"
    p.write_bytes(text)
    _assert_readers_agree(p, chunk)


def _assert_readers_agree(p: Path, chunk: int) -> None:
    """The vectorized reader (``chunk``-byte blocks) gives the exact reader's frames, or its error,
    and with skip_bad the same frames and the same bad-line record."""
    exact_err = vec_err = None
    try:
        exact = list(iter_frames(p))
    except CandumpError as e:
        exact_err = str(e)
    try:
        vec = _vectorized(p, chunk, False, None)
    except CandumpError as e:
        vec_err = str(e)
    assert exact_err == vec_err
    if exact_err is None:
        assert vec == exact
    b1, b2 = BadLines(), BadLines()
    assert _vectorized(p, chunk, True, b2) == list(iter_frames(p, skip_bad=True, bad=b1))
    assert b1 == b2


def test_vectorized_reader_lines_end_like_the_exact_readers(tmp_path: Path) -> None:
    """A line ending in CRs before its LF is the line without them, in both readers (its raw
    line is what ``replay --merge`` writes)."""
    p = tmp_path / "cr.log"
    p.write_bytes(b"(1.000000) can0 123#00\r\r\n(1.000001) can0 123#01\r\n(2.0) can0 12#0\r\r\n\r\r\n")
    _assert_readers_agree(p, 1 << 20)
    assert [raw for _, raw, _ in _vectorized(p, 1 << 20, True, None)] == [
        b"(1.000000) can0 123#00",
        b"(1.000001) can0 123#01",
    ]


def test_vectorized_reader_on_the_rav4_recording() -> None:
    p = Path(__file__).resolve().parent / "files" / "rav4" / "rav4-comma2k19-seg40.log"
    exact = list(iter_frames(p))
    vec = _vectorized(p, 1 << 16, False, None)
    assert len(exact) == 53800 and vec == exact


def test_gzip_input(tmp_path: Path) -> None:
    p = tmp_path / "x.log.gz"
    with gzip.open(p, "wt") as fh:
        fh.write("(1.000000) can0 123#11\n(2.000000) can0 12345678#2233\n")
    assert [f.arbitration_id for _, _, f in iter_frames(p)] == [0x123, 0x12345678]
    assert _vectorized(p, 1 << 20, False, None) == list(iter_frames(p))


# --------------------------------------------------------------------------- writer


def test_writer_formats_like_candump(tmp_path: Path) -> None:
    assert format_line(1436509052.249713, "vcan0", 0x123, bytes.fromhex("deadbeef")) == (
        "(1436509052.249713) vcan0 123#DEADBEEF\n"
    )
    assert format_line(0.5, "can0", 0x1ABCDEF, b"\x01", is_extended_id=True) == "(0.500000) can0 01ABCDEF#01\n"
    assert format_line(1.0, "can0", 0x7FF, b"", is_remote_frame=True, dlc=3) == "(1.000000) can0 7FF#R3\n"
    assert format_line(1.0, "can0", 0x7FF, b"", is_remote_frame=True) == "(1.000000) can0 7FF#R\n"
    assert format_line(1.0, "can0", 0x10, b"\xaa" * 12, is_fd=True, bitrate_switch=True) == (
        "(1.000000) can0 010##1" + "AA" * 12 + "\n"
    )
    assert format_line(2.0, "can0", 0x4, bytes(8), is_error_frame=True) == "(2.000000) can0 20000004#0000000000000000\n"
    assert timestamp_to_us(1533245295.58493) == 1533245295584930
    out = tmp_path / "w.log"
    with CandumpWriter(out, channel="vcan1") as w:
        w.write_frame(1.25, 0x3E0, b"\x01\x02")
        w.write_frame(1.5, 0x12345, b"", is_extended_id=True, is_remote_frame=True)
    assert out.read_text() == "(1.250000) vcan1 3E0#0102\n(1.500000) vcan1 00012345#R\n"
    # cantools' log parser (what `python -m cantools decode` uses) reads every line
    from cantools.logreader import Parser

    with out.open() as fh:
        entries = list(Parser(fh))
    assert [(e.frame_id, e.is_extended_frame, e.is_remote_frame, e.data) for e in entries] == [
        (0x3E0, False, False, b"\x01\x02"),
        (0x12345, True, True, b""),
    ]


def test_atomic_file_commit_abort(tmp_path: Path) -> None:
    target = tmp_path / "out.log"
    with AtomicFile(target) as f:
        f.write("x\n")
        assert not target.exists()  # nothing visible before the commit
    assert target.read_text() == "x\n"
    with pytest.raises(RuntimeError), AtomicFile(target) as f:
        f.write("partial\n")
        raise RuntimeError("boom")
    assert target.read_text() == "x\n"  # the previous complete file stays
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.log"]  # no temp left behind


def test_killed_writer_leaves_no_complete_looking_file(tmp_path: Path) -> None:
    target = tmp_path / "killed.log"
    code = (
        "import os, signal, sys\n"
        "from cvsi_can.io.candump import CandumpWriter\n"
        "w = CandumpWriter(sys.argv[1])\n"
        "for i in range(1000): w.write_frame(i / 100, 0x3E0, bytes(8))\n"
        "w.fh.flush()\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(target)], check=False)
    assert r.returncode == -9
    assert not target.exists()
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert all(n.startswith(".killed.log.") and n.endswith(".part") for n in leftovers)


def test_output_permissions_follow_umask(tmp_path: Path) -> None:
    target = tmp_path / "perm.log"
    with AtomicFile(target) as f:
        f.write("x\n")
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


@st.composite
def uniform_log(draw: st.DrawFn) -> bytes:
    """Lines all of one length and layout (the row-word fast path, _uniform_block), a few of
    them perhaps with a byte replaced (which the fast path must hand to the exact parser)."""
    sec_digits = draw(st.integers(1, 12))
    iface = draw(st.sampled_from(["can0", "vcan12", "x", "can-bus_7"]))
    ext = draw(st.booleans())
    nbytes = draw(st.integers(0, 8))
    hexd = st.text("0123456789abcdefABCDEF", min_size=1, max_size=1)
    lines = []
    for _ in range(draw(st.integers(1, 30))):
        sec = draw(st.integers(0, 10**sec_digits - 1))
        ident = (
            draw(st.integers(0, 0x3FFFFFFF if ext else 0xFFF))  # (beyond the masks: the exact parser decides)
        )
        data = "".join(draw(hexd) for _ in range(2 * nbytes))
        ident_s = f"{ident:08X}" if ext else f"{ident:03X}"
        lines.append(f"({sec:0{sec_digits}d}.{draw(st.integers(0, 999_999)):06d}) {iface} {ident_s}#{data}")
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 2, 3]))):
        i = draw(st.integers(0, len(lines) - 1))
        j = draw(st.integers(0, len(lines[i]) - 1))
        lines[i] = lines[i][:j] + draw(st.sampled_from("0aF#.() Rz\t\r\n\x00\x80\xff\xb0g")) + lines[i][j + 1 :]
    return ("\n".join(lines) + "\n").encode("latin-1")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=uniform_log())
# the first line's '#' replaced: taken for an extended ID with no room for its '#' (crashed the fast path)
@example(text=b"(0000000.000000) vcan12 0000\n" + b"(0000000.000000) vcan12 000#\n" * 15)
def test_vectorized_reader_equals_exact_reader_on_uniform_blocks(tmp_path: Path, text: bytes) -> None:
    p = tmp_path / "u.log"
    p.write_bytes(text)
    _assert_readers_agree(p, 1 << 20)


def _line(k: int, body: str, iface: str = "can0") -> str:
    return f"(1700000{k // 1000:03d}.{k % 1000:06d}) {iface} {body}\n"


@pytest.mark.parametrize("tile", [1, 7, 32768])
@pytest.mark.parametrize("odd", [0, 3, 200])
def test_uniform_blocks_with_odd_lines_of_the_same_length(tmp_path: Path, tile: int, odd: int) -> None:
    """A uniform block with lines of its length that are not of its layout (another interface,
    CAN FD, a bad digit): a few go to the exact parser, many send the block to the general path;
    in tiles of any size.  Both readers agree."""
    lines = [_line(k, f"{k % 0x7FF:03X}#{k:016X}") for k in range(800)]
    for k in range(5, 5 + 3 * odd, 3):
        lines[k] = [
            _line(k, f"{k % 0x7FF:03X}#{k:016X}", "can1"),
            _line(k, f"{k % 0x7FF:03X}##1{k:014X}"),
            _line(k, f"{k % 0x7FF:03X}#{k:015X}G"),
            _line(k, f"{k % 0x7FF:03X}#{k:015X}\r"),
        ][k % 4]
    p = tmp_path / "u.log"
    p.write_text("".join(lines))
    candump_mod = sys.modules[iter_chunks.__module__]
    old = candump_mod._TILE_ROWS
    candump_mod._TILE_ROWS = tile
    try:
        _assert_readers_agree(p, 1 << 20)
        chunks = list(iter_chunks(p, skip_bad=True))
    finally:
        candump_mod._TILE_ROWS = old
    bad = sum(k % 4 >= 2 for k in range(5, 5 + 3 * odd, 3))  # (the digit 'G', and the CR: 15 digits)
    assert sum(len(c) for c in chunks) == 800 - bad
    if odd == 3:  # the can1 and the CAN FD line taken by the exact parser, the rest by the fast path
        assert len(chunks) == 1 and sorted(chunks[0].extra) == [5, 8]


@pytest.mark.parametrize("sec0", [0, 123456789012, 999999990000, 5_000_000])
@pytest.mark.parametrize("step_us", [1, 997, 1_000_003, 3_000_000_007])
def test_uniform_block_timestamps_with_shared_leading_digits(tmp_path: Path, sec0: int, step_us: int) -> None:
    """The fast path converts the digits all rows share once: every width and carry agrees."""
    width = len(str(sec0 + 40 * step_us // 1_000_000))
    p = tmp_path / "t.log"
    lines = []
    for k in range(40):
        us = sec0 * 1_000_000 + k * step_us
        if us // 1_000_000 < 10**width:
            lines.append(f"({us // 1_000_000:0{width}d}.{us % 1_000_000:06d}) can0 123#00\n")
    p.write_text("".join(lines))
    _assert_readers_agree(p, 1 << 20)
