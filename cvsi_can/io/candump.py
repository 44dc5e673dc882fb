"""candump log files (``candump -l`` / ``-L``): an exact line parser, a vectorized reader, a writer.

Format, one frame per line (can-utils ``lib.c``)::

    (1436509052.249713) can0 123#DEADBEEF          standard ID: 3 hex digits, 0..8 data bytes
    (1436509052.249713) can0 12345678#DEADBEEF     extended ID: 8 hex digits
    (1436509052.249713) can0 123#R   123#R5        remote frame (requested length 0..8)
    (1436509052.249713) can0 123##1DEADBEEF        CAN FD: '##', one hex flags digit (1 = BRS, 2 = ESI), 0..64 bytes
    (1436509052.249713) can0 20000004#0004000000000000   error frame: CAN_ERR_FLAG (0x20000000) in the ID
    (1436509052.249713) can0 123#1122334455667788_9     classic frame with a DLC > 8 (len8_dlc)

Also accepted: '.' between data bytes (``11.22.33``), lower-case hex, a trailing ``R``/``T``
field (python-can's writer), CR-LF line ends, blank lines (skipped, counted).  An **error
frame** is any 8-digit ID with CAN_ERR_FLAG set; it is reported as ``is_error_frame`` with
the error class bits as ``arbitration_id`` and its 8 detail bytes as ``data`` — never as a
data frame (python-can's ``CanutilsLogReader`` only recognises one with the bus-error bit
0x80 set, and turns every other error frame into a data frame of ID ``class & 0x1FFFFFFF``).

Timestamps are kept as integer microseconds (``Frame.timestamp_us``; candump's resolution),
so a timeline computed from them is exact and a log written back reads back identically.
More than 6 decimals are rounded half-up to the microsecond; at most 12 digits of seconds.
Files ending in ``.gz`` are decompressed on the fly.

Public API
----------
``parse_line(text) -> Frame | None``            one line (``None`` for a blank line); raises :class:`LineError`
``parse_raw_line(raw: bytes) -> Frame | None``  the same on undecoded bytes (non-ASCII: ``LineError('encoding')``)
``iter_frames(path, skip_bad=False)``           exact per-line reader: yields ``(line_no, raw_line, Frame)``
``iter_chunks(path, chunk_bytes=...)``          vectorized reader: yields :class:`FrameChunk` (numpy arrays)
``format_line(timestamp, channel, arbitration_id, data, *, is_extended_id=False, ...) -> str``
``write_candump_line(fh, timestamp, channel, arbitration_id, data, *, is_extended_id=False, ...)``
``CandumpWriter(path, channel="can0")``         atomic writer (temp file + fsync + rename); context manager
``AtomicFile(path)``                            the same atomicity for any text output (CSV)
``timestamp_to_us(seconds) -> int``             the quantisation used everywhere (``round(s * 1e6)``)

``timestamp`` arguments of the writer are float seconds (or ``timestamp_us=`` as int µs).
A recorder that wants a replay to reproduce its live output byte for byte must give its
core the timestamps *as written*, i.e. ``timestamp_to_us(t) / 1e6``.

Errors carry the place: :class:`CandumpError` prints as ``FILE:LINE: expected ...``; its
``kind`` (``timestamp``, ``fields``, ``interface``, ``frame``, ``id``, ``data``, ``remote``,
``fd``, ``encoding``, ``length``) groups ``--skip-bad`` reports.
"""

from __future__ import annotations

import collections
import gzip
import os
import sys
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import IO, Any, BinaryIO

import numpy as np

from .outputs import STDIO, OutputFile, printable

__all__ = [
    "CAN_EFF_MASK",
    "CAN_ERR_FLAG",
    "CAN_SFF_MASK",
    "FD_LENGTHS",
    "AtomicFile",
    "BadLines",
    "CandumpError",
    "CandumpWriter",
    "Frame",
    "FrameChunk",
    "LineError",
    "LogError",
    "format_frame",
    "format_line",
    "iter_chunks",
    "iter_frames",
    "open_binary",
    "parse_line",
    "parse_raw_line",
    "timestamp_to_us",
    "write_candump_line",
]

CAN_ERR_FLAG = 0x20000000
CAN_RTR_FLAG = 0x40000000
CAN_EFF_FLAG = 0x80000000
CAN_SFF_MASK = 0x7FF
CAN_EFF_MASK = 0x1FFFFFFF
CANFD_BRS = 0x01
CANFD_ESI = 0x02
FD_LENGTHS: frozenset[int] = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
MAX_LINE_BYTES = 4096  # an FD line is < 200 bytes; anything far longer is not candump
DEFAULT_CHUNK_BYTES = 1 << 20  # 1 MiB: the block's working set stays in cache (4 MiB parses 2.5x slower)
_MAX_SEC_DIGITS = 12  # seconds < 10**12: the µs fit an int64 and a float64 exactly

# Frame.flags bits (also FrameChunk.flags)
F_EXT = 1
F_RTR = 2
F_ERR = 4
F_FD = 8
F_BRS = 16
F_ESI = 32


def timestamp_to_us(seconds: float) -> int:
    """Seconds as integer microseconds, the resolution of candump timestamps."""
    return round(seconds * 1_000_000)


@dataclass(frozen=True, slots=True)
class Frame:
    """One parsed log line.  ``data`` is empty for a remote frame (``dlc`` = requested length)."""

    timestamp_us: int
    channel: str
    arbitration_id: int
    data: bytes = b""
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False
    error_state_indicator: bool = False
    dlc: int = -1  # -1 = len(data)

    @property
    def timestamp(self) -> float:
        return self.timestamp_us / 1_000_000

    @property
    def length(self) -> int:
        return len(self.data) if self.dlc < 0 else self.dlc

    @property
    def flags(self) -> int:
        return (
            (F_EXT if self.is_extended_id else 0)
            | (F_RTR if self.is_remote_frame else 0)
            | (F_ERR if self.is_error_frame else 0)
            | (F_FD if self.is_fd else 0)
            | (F_BRS if self.bitrate_switch else 0)
            | (F_ESI if self.error_state_indicator else 0)
        )


class LineError(ValueError):
    """A line that is not candump: ``kind`` and what was expected (no place yet)."""

    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        self.message = message
        super().__init__(message)


class LogError(ValueError):
    """An input log that cannot be read, with its place: ``FILE[:LINE]: what is wrong``.

    Raised for a truncated or corrupt ``.gz``, an unreadable file, a file of another format;
    :class:`CandumpError` (a malformed line) is one kind of it.
    """

    def __init__(self, path: str, message: str, line_no: int | None = None, kind: str = "read") -> None:
        self.path = path
        self.line_no = line_no
        self.kind = kind
        self.message = message
        where = f"{path}:{line_no}" if line_no is not None else path
        super().__init__(f"{printable(where)}: {printable(message)}")


class CandumpError(LogError):
    """A malformed line, with its place: ``FILE:LINE: expected ...``."""

    line_no: int

    def __init__(self, path: str, line_no: int, kind: str, message: str) -> None:
        super().__init__(path, message, line_no, kind)


# --------------------------------------------------------------------------- exact parser

_HEX = frozenset("0123456789abcdefABCDEF")
_DIGITS = frozenset("0123456789")


def _show(s: str) -> str:
    return repr(s if len(s) <= 40 else s[:37] + "...")


def _parse_timestamp(tok: str) -> int:
    if len(tok) >= 4 and tok[0] == "(" and tok[-1] == ")":
        sec, dot, frac = tok[1:-1].partition(".")
        if dot and sec and frac and set(sec) <= _DIGITS and set(frac) <= _DIGITS:
            if len(sec.lstrip("0")) > _MAX_SEC_DIGITS:
                raise LineError("timestamp", f"expected at most {_MAX_SEC_DIGITS} digits of seconds, got {_show(tok)}")
            if len(frac) <= 6:
                return int(sec) * 1_000_000 + int(frac.ljust(6, "0"))
            # round half up to the microsecond
            return int(sec) * 1_000_000 + (int(frac[:7]) + 5) // 10
    raise LineError("timestamp", f"expected a timestamp '(SECONDS.MICROSECONDS)', got {_show(tok)}")


def _parse_hex_bytes(s: str, what: str, kind: str) -> bytes:
    if "." in s:
        parts = s.split(".")
        if not all(len(p) == 2 for p in parts):
            raise LineError(kind, f"expected {what} as hex byte pairs separated by '.', got {_show(s)}")
        s = "".join(parts)
    if len(s) % 2 or not set(s) <= _HEX:
        raise LineError(kind, f"expected {what} as pairs of hex digits, got {_show(s)}")
    return bytes.fromhex(s)


def parse_line(text: str) -> Frame | None:
    """One candump line → :class:`Frame`; ``None`` for a blank line; :class:`LineError` otherwise."""
    parts = text.split()
    if not parts:
        return None
    if len(parts) == 4 and parts[3] in ("R", "T", "r", "t"):
        parts = parts[:3]
    if len(parts) != 3:
        raise LineError(
            "fields",
            f"expected 3 fields '(TIMESTAMP) INTERFACE ID#DATA', got {len(parts)}: {_show(text.strip())}",
        )
    ts_tok, channel, frame_tok = parts
    ts_us = _parse_timestamp(ts_tok)
    if "#" in channel or "(" in channel or ")" in channel or not all(" " < c < "\x7f" for c in channel):
        # printable ASCII only: an escape sequence in a log must never reach a terminal or an -o
        raise LineError("interface", f"expected an interface name, got {_show(channel)}")
    can_id_s, hash_, rest = frame_tok.partition("#")
    if not hash_:
        raise LineError("frame", f"expected a frame 'ID#DATA', got {_show(frame_tok)}")
    if len(can_id_s) not in (3, 8) or not set(can_id_s) <= _HEX:
        raise LineError(
            "id", f"expected a CAN ID of 3 (standard) or 8 (extended) hex digits before '#', got {_show(can_id_s)}"
        )
    raw_id = int(can_id_s, 16)
    if len(can_id_s) == 3:
        if raw_id > CAN_SFF_MASK:
            raise LineError("id", f"expected a standard CAN ID <= 7FF, got {can_id_s}")
        is_ext, is_err = False, False
        can_id = raw_id
    elif raw_id & (CAN_EFF_FLAG | CAN_RTR_FLAG):
        raise LineError(
            "id", f"expected an extended CAN ID <= 1FFFFFFF or an error frame (20000000 flag), got {can_id_s}"
        )
    elif raw_id & CAN_ERR_FLAG:
        is_ext, is_err = False, True
        can_id = raw_id & CAN_EFF_MASK
    else:
        is_ext, is_err = True, False
        can_id = raw_id

    if rest.startswith("#"):  # CAN FD
        if is_err:
            raise LineError("fd", "expected a classic frame for an error frame, got CAN FD '##'")
        if len(rest) < 2 or rest[1] not in _HEX:
            raise LineError("fd", f"expected one hex flags digit after '##', got {_show(rest[1:])}")
        fd_flags = int(rest[1], 16)
        data = _parse_hex_bytes(rest[2:], "CAN FD data", "fd")
        if len(data) not in FD_LENGTHS:
            raise LineError("fd", f"expected a CAN FD length (0-8, 12, 16, 20, 24, 32, 48, 64 bytes), got {len(data)}")
        return Frame(
            ts_us,
            channel,
            can_id,
            data,
            is_ext,
            False,
            False,
            True,
            bool(fd_flags & CANFD_BRS),
            bool(fd_flags & CANFD_ESI),
        )
    if rest[:1] in ("R", "r"):
        if is_err:
            raise LineError("remote", "expected data for an error frame, got a remote request")
        spec = rest[1:]
        dlc = 0
        if spec:
            length_s, _, dlc_s = spec.partition("_")
            if len(length_s) != 1 or length_s not in "012345678":
                raise LineError("remote", f"expected 'R' or 'R' and a length digit 0-8, got {_show(rest)}")
            dlc = int(length_s)
            if dlc_s:
                if length_s != "8" or len(dlc_s) != 1 or dlc_s not in "9abcdefABCDEF":
                    raise LineError("remote", f"expected 'R8_' and a DLC digit 9-F, got {_show(rest)}")
                dlc = int(dlc_s, 16)
        return Frame(ts_us, channel, can_id, b"", is_ext, True, False, False, False, False, dlc)
    data_s, _, dlc_s = rest.partition("_")
    data = _parse_hex_bytes(data_s, "data", "data")
    if len(data) > 8:
        raise LineError(
            "length", f"expected at most 8 data bytes in a classic frame (CAN FD uses '##'), got {len(data)}"
        )
    dlc = -1
    if dlc_s or rest.endswith("_"):
        if len(data) != 8 or len(dlc_s) != 1 or dlc_s not in "9abcdefABCDEF":
            raise LineError("data", f"expected '_' and a DLC digit 9-F only after 8 data bytes, got {_show(rest)}")
        dlc = int(dlc_s, 16)
    return Frame(ts_us, channel, can_id, data, is_ext, False, is_err, False, False, False, dlc)


def _decode_line(raw: bytes) -> str:
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError as exc:
        raise LineError(
            "encoding", f"expected ASCII text, got byte 0x{raw[exc.start]:02X} at column {exc.start + 1}"
        ) from None


_TOO_LONG = f"expected a line of at most {MAX_LINE_BYTES} bytes"


def parse_raw_line(raw: bytes) -> Frame | None:
    """:func:`parse_line` on undecoded bytes (non-ASCII → ``LineError('encoding')``)."""
    if len(raw) > MAX_LINE_BYTES:
        raise LineError("length", _TOO_LONG)
    return parse_line(_decode_line(raw))


STDIN_NAME = "<stdin>"
_GZIP_MAGIC = b"\x1f\x8b"


def display_name(path: str | os.PathLike[str]) -> str:
    """How an input is named in messages (``-`` is standard input)."""
    p = os.fspath(path)
    return STDIN_NAME if p == STDIO else p


def is_gzip_name(path: str | os.PathLike[str]) -> bool:
    return os.fspath(path).lower().endswith(".gz")


class _Unclosed:
    """Standard input handed out as a file that ``with`` does not close."""

    def __init__(self, fh: Any) -> None:
        self._fh = fh

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)

    def __iter__(self) -> Iterator[bytes]:
        return iter(self._fh)

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: Any) -> None:
        return None

    def close(self) -> None:
        return None


def open_binary(path: str | os.PathLike[str]) -> BinaryIO:
    """Open a log for reading: ``-`` is standard input; a name ending in ``.gz`` or ``.zst``
    (any case), or standard input starting with the gzip magic, is decompressed on the fly.

    A directory or an unreadable path raises :class:`LogError` naming it.  FIFOs and
    character devices (``/dev/stdin``) are read as streams.
    """
    p = os.fspath(path)
    if p == STDIO:
        raw = sys.stdin.buffer
        peek = getattr(raw, "peek", None)
        if peek is not None and peek(2)[:2] == _GZIP_MAGIC:
            return gzip.GzipFile(fileobj=_Unclosed(raw), mode="rb")  # type: ignore[return-value]
        return _Unclosed(raw)  # type: ignore[return-value]
    try:
        if os.path.isdir(p):
            raise LogError(p, "is a directory; expected a log file (give its files, e.g. DIR/*.log)")
        if p.lower().endswith(".zst"):
            from .zstd import open_zstd

            return open_zstd(p)
        if is_gzip_name(p):
            return gzip.open(p, "rb")  # type: ignore[return-value]
        return open(p, "rb")
    except OSError as exc:
        raise LogError(p, f"cannot read: {exc.strerror or exc}") from None


def read_error(path: str, exc: BaseException, line_no: int) -> LogError:
    """A failure of the file (or its decompression) after ``line_no`` lines, as one line."""
    if isinstance(exc, EOFError):
        what = "truncated compressed file (ends before its end-of-stream marker)"
    elif isinstance(exc, gzip.BadGzipFile):
        what = f"not a valid gzip file ({exc})"
    elif isinstance(exc, zlib.error):
        what = f"corrupt compressed data ({exc})"
    elif isinstance(exc, OSError):
        what = f"cannot read: {exc.strerror or exc}"
    else:
        what = f"cannot read: {type(exc).__name__}: {exc}"
    return LogError(path, f"{what}, after line {line_no}" if line_no else what, None, "read")


# What reading a (compressed) file can raise: OSError (gzip.BadGzipFile), EOFError (truncated),
# zlib.error (corrupt), zstandard.ZstdError (an Exception): any failure of the read itself is
# the input's fault and is reported as one line naming the file.
_READ_ERRORS: tuple[type[BaseException], ...] = (Exception,)


@dataclass
class BadLines:
    """Lines skipped by ``skip_bad``: count per kind and the first few places."""

    counts: collections.Counter[str] = field(default_factory=collections.Counter)
    examples: list[str] = field(default_factory=list)
    max_examples: int = 5

    def add(self, err: CandumpError) -> None:
        self.counts[err.kind] += 1
        if len(self.examples) < self.max_examples:
            self.examples.append(str(err))

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def _file_position(fh: BinaryIO, consumed: int) -> int:
    """Bytes of the file on disk read so far (for a .gz: of the compressed file)."""
    raw = getattr(fh, "fileobj", None)
    try:
        return int(raw.tell()) if raw is not None else consumed
    except (OSError, ValueError):
        return consumed


def iter_frames(
    path: str | os.PathLike[str],
    *,
    skip_bad: bool = False,
    bad: BadLines | None = None,
    blank: list[int] | None = None,
    progress: Any = None,
) -> Iterator[tuple[int, bytes, Frame]]:
    """Exact reader: ``(line_no, raw_line_without_eol, frame)`` per frame line.

    A malformed line raises :class:`CandumpError` unless ``skip_bad`` (then it is counted in
    ``bad``).  ``blank`` (a one-element list) counts blank lines.  ``progress``, if given, is
    called now and then with the bytes of the file read so far.
    """
    name = display_name(path)
    consumed = 0
    line_no = 0
    with open_binary(path) as fh:
        while True:
            try:
                raw = fh.readline(MAX_LINE_BYTES + 2)
                overlong = len(raw) == MAX_LINE_BYTES + 2 and not raw.endswith(b"\n")
                while overlong:  # drop the rest of the line without holding it (bounded memory)
                    more = fh.readline(1 << 16)
                    consumed += len(more)
                    if not more or more.endswith(b"\n"):
                        break
                if raw and not overlong and not raw.endswith(b"\n"):
                    # the file's last line, or a stream that failed mid-line (a truncated .gz):
                    # tell them apart before parsing it, as the vectorized reader does
                    fh.read(1)
            except _READ_ERRORS as exc:
                raise read_error(name, exc, line_no) from None
            if not raw:
                break
            line_no += 1
            consumed += len(raw)
            if progress is not None and not line_no & 0x3FFF:
                progress(_file_position(fh, consumed))
            raw = raw.rstrip(b"\r\n")
            try:
                if overlong:
                    raise LineError("length", _TOO_LONG)
                frame = parse_raw_line(raw)
            except LineError as exc:
                err = CandumpError(name, line_no, exc.kind, exc.message)
                if not skip_bad:
                    raise err from None
                if bad is not None:
                    bad.add(err)
                continue
            if frame is None:
                if blank is not None:
                    blank[0] += 1
                continue
            yield line_no, raw, frame


# --------------------------------------------------------------------------- vectorized reader


@dataclass
class FrameChunk:
    """The frames of a block of lines, as arrays in file order (one row per frame line).

    ``payload`` (N, 8) uint8 holds the first 8 data bytes (zero-padded) of every frame;
    ``length`` the data length (remote: requested length; len8_dlc frames keep 8);
    ``extra`` the full :class:`Frame` of rows with more than 8 bytes or otherwise unusual
    lines, by row.  ``raw(i)`` gives row i's line as it was in the file (without EOL).
    """

    path: str
    ts_us: np.ndarray  # int64
    can_id: np.ndarray  # uint32: ID (error frames: error class bits)
    flags: np.ndarray  # uint8: F_* bits
    length: np.ndarray  # int16
    payload: np.ndarray  # (N, 8) uint8
    line_no: np.ndarray  # int64, 1-based
    line_start: np.ndarray  # int64 offsets into buf
    line_end: np.ndarray
    channel_idx: np.ndarray  # uint16 into channels
    channels: list[str]
    buf: bytes
    extra: dict[int, Frame]
    blank_lines: int = 0
    n_lines: int = 0  # lines in the block, frames or not

    def __len__(self) -> int:
        return int(self.ts_us.shape[0])

    def raw(self, i: int) -> bytes:
        return self.buf[int(self.line_start[i]) : int(self.line_end[i])]

    def data(self, i: int) -> bytes:
        fr = self.extra.get(i)
        if fr is not None:
            return fr.data
        if self.flags[i] & F_RTR:
            return b""
        return self.payload[i, : int(self.length[i])].tobytes()

    def frame(self, i: int) -> Frame:
        fr = self.extra.get(i)
        if fr is not None:
            return fr
        fl = int(self.flags[i])
        rtr = bool(fl & F_RTR)
        return Frame(
            int(self.ts_us[i]),
            self.channels[int(self.channel_idx[i])],
            int(self.can_id[i]),
            self.data(i),
            bool(fl & F_EXT),
            rtr,
            bool(fl & F_ERR),
            bool(fl & F_FD),
            bool(fl & F_BRS),
            bool(fl & F_ESI),
            int(self.length[i]) if rtr else -1,
        )


_WIN = 64  # widest fast-path line: 20-char timestamp + 16-char interface + 8-digit ID + 16 hex digits
_MAX_PREFIXES = 4  # distinct (timestamp width, interface width) layouts per block on the fast path
_U48 = np.uint8(48)
_U97 = np.uint8(97)
_U32 = np.uint8(0x20)


def _hex_block(blk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(every byte of each column is a hex digit, the nibble values) of a (k, n) block of ASCII."""
    valid = np.logical_and.reduce(((blk - _U48) < 10) | (((blk | _U32) - _U97) < 6), axis=0)
    # '0'-'9' -> low nibble; 'A'-'F' / 'a'-'f' -> low nibble + 9 (bit 6 set); no np.where (slow on uint8)
    return valid, (blk & np.uint8(0x0F)) + (blk >> np.uint8(6)) * np.uint8(9)


def _fast_prefix(
    rt: np.ndarray, ln: np.ndarray, c1: int, c2: int, ext: bool, pending: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Whole-block parse of every row assuming the spaces at ``c1``, ``c2`` and a 3- or 8-digit ID.

    ``rt`` is the (L + 16, n) transposed block of line bytes, with every byte past a line's
    end set to '0' (so short data read as zero-padded and need no mask).  Returns (ok, ts_us,
    can_id, payload (n, 8), length); values are meaningful only where ok.
    """
    dot = c1 - 8
    nid = 8 if ext else 3
    hcol = c2 + 1 + nid
    ok = pending & (rt[0] == 40) & (rt[c1] == 32) & (rt[c2] == 32) & (rt[c1 - 1] == 41) & (rt[dot] == 46)
    ok &= rt[hcol] == 35
    sec = rt[1:dot] - _U48
    frac = rt[dot + 1 : c1 - 1] - _U48
    ok &= (sec < 10).all(axis=0) & (frac < 10).all(axis=0)
    # exact in float64 (< 2**53) and done by BLAS: far cheaper than an integer digit loop
    nsec = dot - 1
    whole = (10.0 ** np.arange(nsec - 1, -1, -1)) @ sec.astype(np.float64)
    micros = (10.0 ** np.arange(5, -1, -1)) @ frac.astype(np.float64)
    ts_us = whole.astype(np.int64) * 1_000_000 + micros.astype(np.int64)
    name = rt[c1 + 1 : c2]  # interface: printable ASCII without '#', '(' or ')'
    ok &= ((name > 32) & (name < 127) & (name != 35) & (name != 40) & (name != 41)).all(axis=0)
    id_ok, nib = _hex_block(rt[c2 + 1 : hcol])
    ok &= id_ok
    can_id = (nib.astype(np.uint32) << _SHIFTS[8 - nid :, None]).sum(axis=0, dtype=np.uint32)
    ok &= can_id <= (CAN_EFF_MASK if ext else CAN_SFF_MASK)
    nd = ln - (hcol + 1)
    ok &= (nd >= 0) & (nd <= 16) & ((nd & 1) == 0)
    data_ok, dn = _hex_block(rt[hcol + 1 : hcol + 17])
    ok &= data_ok
    payload = np.ascontiguousarray(((dn[0::2] << np.uint8(4)) | dn[1::2]).T)
    return ok, ts_us, can_id, payload, (np.maximum(nd, 0) // 2).astype(np.int16)


_SHIFTS = (4 * np.arange(7, -1, -1)).astype(np.uint32)


def _prefix_of(line: bytes) -> tuple[int, int] | None:
    c1 = line.find(b" ")
    c2 = line.find(b" ", c1 + 1) if c1 >= 0 else -1
    if not 10 <= c1 <= 8 + _MAX_SEC_DIGITS + 1 or c2 - c1 < 2 or c2 + 5 > _WIN:
        return None
    return c1, c2


def _uniform_block(
    buf: bytes,
    a: np.ndarray,
    ln: np.ndarray,
    has_cr: np.ndarray,
    ok: np.ndarray,
    ts_us: np.ndarray,
    can_id: np.ndarray,
    payload: np.ndarray,
    flags: np.ndarray,
    length: np.ndarray,
    channel_idx: np.ndarray,
    channels: list[str],
) -> bool:
    """The usual block — every line of one length and one layout, LF ends, one interface —
    parsed by :func:`_fast_prefix` from the block itself: its lines are the rows of an
    (n, L + 1) view, transposed in one copy (no per-line gather, no padding mask).  False
    (nothing written) for any other block, which the general path parses."""
    n = ln.shape[0]
    width = int(ln[0])
    if width > _WIN or width < 17 or has_cr.any() or not (ln == width).all():
        return False
    prefix = _prefix_of(buf[:width])
    if prefix is None:
        return False
    c1, c2 = prefix
    ext = not (c2 + 4 < width and buf[c2 + 4] == 35)  # '#' after 3 ID digits: a standard frame
    if c2 + (9 if ext else 4) >= width:  # no room for the '#' (the data rows would run past the block)
        return False
    rt = np.empty((width + 16, n), dtype=np.uint8)
    rt[:width] = a[: n * (width + 1)].reshape(n, width + 1)[:, :width].T
    rt[width:] = _U48  # past the line: '0' (short data read as zero-padded)
    g_ok, g_ts, g_id, g_pl, g_len = _fast_prefix(rt, ln, c1, c2, ext, np.ones(n, dtype=bool))
    names = rt[c1 + 1 : c2]
    if not g_ok.all() or not (names == names[:, :1]).all():
        return False
    name = names[:, 0].tobytes().decode("ascii")
    if name not in channels:
        channels.append(name)
    ok[:] = True
    ts_us[:] = g_ts
    can_id[:] = g_id
    payload[:] = g_pl
    length[:] = g_len
    flags[:] = F_EXT if ext else 0
    channel_idx[:] = channels.index(name)
    return True


def _parse_block(
    buf: bytes,
    first_line_no: int,
    path: str,
    skip_bad: bool,
    bad: BadLines | None,
    channels: list[str],
) -> FrameChunk:
    """Vectorized parse of complete lines (``buf`` ends with b'\\n').

    The line bytes are gathered into an (L, n) matrix (one column per line); for each of the
    few layouts ``(S.UUUUUU) IFACE ID#HEX`` (timestamp and interface widths) every field is
    parsed with whole-row numpy arithmetic.  Every other line goes through
    :func:`parse_line`, so both readers accept, reject and report alike.
    """
    a = np.frombuffer(buf + b"\0" * _WIN, dtype=np.uint8)
    body = a[: len(buf)]
    nl = np.flatnonzero(body == 10)
    n = nl.shape[0]
    starts = np.empty(n, dtype=np.int64)
    if n:
        starts[0] = 0
        starts[1:] = nl[:-1] + 1
    ends = nl.astype(np.int64)
    has_cr = (ends > starts) & (a[np.maximum(ends - 1, 0)] == 13)
    ends -= has_cr
    ln = ends - starts

    ts_us = np.zeros(n, dtype=np.int64)
    can_id = np.zeros(n, dtype=np.uint32)
    payload = np.zeros((n, 8), dtype=np.uint8)
    flags = np.zeros(n, dtype=np.uint8)
    length = np.zeros(n, dtype=np.int16)
    channel_idx = np.zeros(n, dtype=np.uint16)
    ok = np.zeros(n, dtype=bool)
    if n and _uniform_block(buf, a, ln, has_cr, ok, ts_us, can_id, payload, flags, length, channel_idx, channels):
        pass  # every line parsed row-major
    elif n:
        big_l = int(min(_WIN, max(int(ln.max()), 1)))
        w = np.lib.stride_tricks.sliding_window_view(a, _WIN)
        rt = np.empty((big_l + 16, n), dtype=np.uint8)
        rt[:big_l] = w[starts, :big_l].T
        rt[big_l:] = 48
        np.copyto(rt[:big_l], _U48, where=np.arange(big_l)[:, None] >= ln[None, :])
        pending = (ln >= 17) & (ln <= _WIN)
        tried: set[tuple[int, int]] = set()
        while len(tried) < _MAX_PREFIXES:
            cand = np.flatnonzero(pending)
            prefix = None
            for i in cand[:8].tolist():
                p = _prefix_of(buf[int(starts[i]) : int(ends[i])])
                if p is not None and p not in tried:
                    prefix = p
                    break
            if prefix is None:
                break
            tried.add(prefix)
            c1, c2 = prefix
            for ext in (False, True):
                hcol = c2 + (9 if ext else 4)
                if hcol >= big_l or not (rt[hcol] == 35)[pending].any():
                    continue
                g_ok, g_ts, g_id, g_pl, g_len = _fast_prefix(rt, ln, c1, c2, ext, pending)
                rows = np.flatnonzero(g_ok)
                if rows.size == 0:
                    continue
                names = rt[c1 + 1 : c2] if rows.size == n else rt[c1 + 1 : c2, rows]
                if (names == names[:, :1]).all():
                    uniq, inv = names[:, :1].T, np.zeros(rows.size, dtype=np.int64)
                else:
                    uniq, inv = np.unique(np.ascontiguousarray(names.T), axis=0, return_inverse=True)
                    inv = inv.reshape(-1)
                remap = []
                for u in uniq:
                    nm = u.tobytes().decode("ascii")
                    if nm not in channels:
                        channels.append(nm)
                    remap.append(channels.index(nm))
                chan = np.asarray(remap, dtype=np.uint16)[inv]
                g_flags = np.uint8(F_EXT if ext else 0)
                if rows.size == n:  # the usual case: one layout for the whole block
                    ok[:] = True
                    pending[:] = False
                    ts_us, can_id, payload, length = g_ts, g_id, g_pl, g_len
                    flags[:] = g_flags
                    channel_idx[:] = chan
                    break
                ok[rows] = True
                pending[rows] = False
                ts_us[rows] = g_ts[rows]
                can_id[rows] = g_id[rows]
                payload[rows] = g_pl[rows]
                length[rows] = g_len[rows]
                flags[rows] = g_flags
                channel_idx[rows] = chan
            if not pending.any():
                break

    keep = ok.copy()
    extra_rows: dict[int, Frame] = {}
    blank = 0
    for i in np.flatnonzero(~ok).tolist():
        raw = buf[int(starts[i]) : int(ends[i])]
        try:
            fr = parse_raw_line(raw)
        except LineError as exc:
            err = CandumpError(path, first_line_no + i, exc.kind, exc.message)
            if not skip_bad:
                raise err from None
            if bad is not None:
                bad.add(err)
            continue
        if fr is None:
            blank += 1
            continue
        keep[i] = True
        extra_rows[i] = fr
        ts_us[i] = fr.timestamp_us
        can_id[i] = fr.arbitration_id
        flags[i] = fr.flags
        # the payload length, as feed() sees it (a len8_dlc frame carries 8 bytes whatever its DLC)
        length[i] = fr.length if fr.is_remote_frame else len(fr.data)
        payload[i, :] = 0
        if fr.data:
            head = fr.data[:8]
            payload[i, : len(head)] = np.frombuffer(head, dtype=np.uint8)
        if fr.channel not in channels:
            channels.append(fr.channel)
        channel_idx[i] = channels.index(fr.channel)
    if extra_rows or blank or not keep.all():
        rows = np.flatnonzero(keep)
        pos = np.cumsum(keep) - 1
        extra = {int(pos[i]): fr for i, fr in extra_rows.items()}
        sel: Any = rows
    else:
        rows = np.arange(n, dtype=np.int64)
        extra = {}
        sel = slice(None)
    return FrameChunk(
        path=path,
        ts_us=ts_us[sel],
        can_id=can_id[sel],
        flags=flags[sel],
        length=length[sel],
        payload=payload[sel],
        line_no=rows + first_line_no,
        line_start=starts[sel],
        line_end=ends[sel],
        channel_idx=channel_idx[sel],
        channels=channels,
        buf=buf,
        extra=extra,
        blank_lines=blank,
        n_lines=n,
    )


def iter_chunks(
    path: str | os.PathLike[str],
    *,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    skip_bad: bool = False,
    bad: BadLines | None = None,
    progress: Any = None,
) -> Iterator[FrameChunk]:
    """Vectorized reader: the log as :class:`FrameChunk` s of about ``chunk_bytes`` (bounded memory).

    Same frames, same errors, same line numbers as :func:`iter_frames`.  ``progress``, if
    given, is called with the number of bytes consumed so far.
    """
    name = display_name(path)
    channels: list[str] = []
    line_no = 1
    consumed = 0
    discarding = False  # inside an over-long line being skipped (skip_bad)
    with open_binary(path) as fh:
        carry = b""
        while True:
            block, failure = _read_block(fh, chunk_bytes)
            eof = not block and failure is None
            if discarding:
                nl = block.find(b"\n")
                consumed += len(block) if nl < 0 else nl + 1
                if nl < 0 and failure is not None:
                    raise read_error(name, failure, line_no - 1)
                if nl < 0 and not eof:
                    continue
                discarding = False
                line_no += 1
                block = b"" if nl < 0 else block[nl + 1 :]
                if not block and not eof and failure is None:
                    continue
            data = carry + block
            if eof:
                if not data:
                    break
                if not data.endswith(b"\n"):
                    data += b"\n"
                cut = len(data)
            else:
                cut = data.rfind(b"\n") + 1
                if cut == 0:
                    if failure is not None:  # the stream broke inside this line
                        raise read_error(name, failure, line_no - 1)
                    if len(data) > MAX_LINE_BYTES:
                        err = CandumpError(name, line_no, "length", _TOO_LONG)
                        if not skip_bad:
                            raise err
                        if bad is not None:
                            bad.add(err)
                        consumed += len(data)
                        carry = b""
                        discarding = True
                        continue
                    carry = data
                    continue
            body, carry = data[:cut], data[cut:]
            chunk = _parse_block(body, line_no, name, skip_bad, bad, channels)
            line_no += chunk.n_lines
            consumed += len(body)
            if progress is not None:
                progress(_file_position(fh, consumed))
            yield chunk
            if failure is not None:  # every complete line before the failure was read, as per frame
                raise read_error(name, failure, line_no - 1)
            if eof:
                break


def _read_block(fh: Any, n: int) -> tuple[bytes, BaseException | None]:
    """Up to ``n`` bytes, and the exception that stopped the read early (the bytes read before a
    truncated or corrupt .gz fails are kept: their lines are parsed before the failure is told)."""
    read1 = getattr(fh, "read1", None)
    if read1 is None:
        try:
            return fh.read(n), None
        except _READ_ERRORS as exc:
            return b"", exc
    parts: list[bytes] = []
    got = 0
    try:
        while got < n:
            b = read1(n - got)
            if not b:
                break
            parts.append(b)
            got += len(b)
    except _READ_ERRORS as exc:
        return b"".join(parts), exc
    return b"".join(parts), None


# --------------------------------------------------------------------------- writer


def format_line(
    timestamp: float | None,
    channel: str,
    arbitration_id: int,
    data: bytes = b"",
    *,
    is_extended_id: bool = False,
    is_remote_frame: bool = False,
    is_error_frame: bool = False,
    is_fd: bool = False,
    bitrate_switch: bool = False,
    error_state_indicator: bool = False,
    dlc: int | None = None,
    timestamp_us: int | None = None,
) -> str:
    """One ``candump -l`` line (with ``\\n``) exactly as can-utils prints it."""
    us = timestamp_us if timestamp_us is not None else timestamp_to_us(timestamp or 0.0)
    sec, frac = divmod(us, 1_000_000)
    head = f"({sec}.{frac:06d}) {channel} "
    if is_error_frame:
        return f"{head}{CAN_ERR_FLAG | (arbitration_id & CAN_EFF_MASK):08X}#{bytes(data).hex().upper()}\n"
    ident = f"{arbitration_id:08X}" if is_extended_id else f"{arbitration_id:03X}"
    if is_remote_frame:
        n = 0 if dlc is None else dlc
        if n > 8:
            return f"{head}{ident}#R8_{n:X}\n"
        return f"{head}{ident}#R{n if n else ''}\n"
    hexdata = bytes(data).hex().upper()
    if is_fd:
        fd_flags = (CANFD_BRS if bitrate_switch else 0) | (CANFD_ESI if error_state_indicator else 0)
        return f"{head}{ident}##{fd_flags:X}{hexdata}\n"
    if dlc is not None and dlc > 8 and len(data) == 8:
        return f"{head}{ident}#{hexdata}_{dlc:X}\n"
    return f"{head}{ident}#{hexdata}\n"


def format_frame(frame: Frame) -> str:
    return format_line(
        None,
        frame.channel,
        frame.arbitration_id,
        frame.data,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        dlc=frame.dlc if frame.dlc >= 0 else None,
        timestamp_us=frame.timestamp_us,
    )


def write_candump_line(
    fh: IO[str],
    timestamp: float,
    channel: str,
    arbitration_id: int,
    data: bytes,
    is_extended_id: bool = False,
    **kwargs: Any,
) -> None:
    """Append one ``candump -l`` line to a text file (keywords as :func:`format_line`)."""
    fh.write(format_line(timestamp, channel, arbitration_id, data, is_extended_id=is_extended_id, **kwargs))


# The general atomic text file lives in :mod:`cvsi_can.io.outputs` (one output-path policy for
# every writer); the name stays importable from here.
AtomicFile = OutputFile


class CandumpWriter(OutputFile):
    """``candump -l`` writer under the output policy (:mod:`cvsi_can.io.outputs`):
    ``w.write_frame(ts, id, data, ...)``; commit on ``with`` exit."""

    def __init__(self, path: str | os.PathLike[str], channel: str = "can0") -> None:
        super().__init__(path)
        self.channel = channel

    def write_frame(
        self,
        timestamp: float | None,
        arbitration_id: int,
        data: bytes,
        *,
        channel: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.write(format_line(timestamp, channel or self.channel, arbitration_id, data, **kwargs))

    def write_parsed(self, frame: Frame) -> None:
        self.write(format_frame(frame))

    def __enter__(self) -> CandumpWriter:
        return self
