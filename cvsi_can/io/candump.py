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
import threading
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
    ``payload_rows(rows)`` is ``payload[rows]``: for a block of the uniform fast path it
    decodes only those rows' data (the replay reads only the profile's rows), ``payload``
    decodes all of them on first use;
    ``length`` the data length (remote: requested length; len8_dlc frames keep 8);
    ``extra`` the full :class:`Frame` of rows with more than 8 bytes or otherwise unusual
    lines, by row.  ``raw(i)`` gives row i's line as it was in the file (without EOL);
    ``line_no`` (1-based), ``line_start`` and ``line_end`` (offsets into ``buf``) place it.
    ``keys`` (``can_id | 1 << 32`` for extended IDs), ``rows_with_keys(keys)`` (the data frames
    of those keys), ``key_groups(keys)`` (those rows, each with its key's index) and
    ``data_keys()`` (the distinct keys of the data frames) select rows; on a block of standard
    data frames by table look-up.  ``payload_words(rows)`` is ``payload_rows`` as the
    little-endian words the decoder reads (:meth:`~cvsi_can.io.dbc.Decoder.decode_words`).
    """

    path: str
    ts_us: np.ndarray  # int64
    can_id: np.ndarray  # uint32: ID (error frames: error class bits)
    flags: np.ndarray  # uint8: F_* bits
    length: np.ndarray  # int16
    channel_idx: np.ndarray  # uint16 into channels
    channels: list[str]
    buf: bytes
    extra: dict[int, Frame]
    blank_lines: int = 0
    n_lines: int = 0  # lines in the block, frames or not
    first_line: int = 1  # the block's first line number
    # (line_no, line_start, line_end); None for a uniform block: row i is its line i, at i * stride
    lines: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    stride: int = 0
    decoded: np.ndarray | None = field(default=None, repr=False)  # the (N, 8) payload, once decoded
    undecoded: _RowData | None = field(default=None, repr=False)  # how to decode it (uniform blocks)
    row_keys: np.ndarray | None = field(default=None, repr=False)  # (see keys)
    std: bool | None = field(default=None, repr=False)  # every row a standard data frame (see _std_only)

    def __len__(self) -> int:
        return int(self.ts_us.shape[0])

    @property
    def payload(self) -> np.ndarray:
        if self.decoded is None:
            assert self.undecoded is not None
            self.decoded = self.undecoded.all_rows(len(self))
        return self.decoded

    def payload_rows(self, rows: np.ndarray) -> np.ndarray:
        """``payload[rows]`` (``rows``: row indices or a bool mask), decoding only those rows if not yet decoded."""
        if self.decoded is not None or self.undecoded is None:
            return self.payload[rows]
        rows = np.asarray(rows)
        return self.undecoded.rows(np.flatnonzero(rows) if rows.dtype == bool else rows.astype(np.int64, copy=False))

    @property
    def keys(self) -> np.ndarray:
        """Per row the int64 key ``can_id | (1 << 32 if extended)`` (computed once)."""
        if self.row_keys is None:
            self.row_keys = self.can_id.astype(np.int64)
            if self.undecoded is None:
                self.row_keys |= (self.flags & F_EXT).astype(np.int64) << 32
            elif self.undecoded.plan.ext:
                self.row_keys |= 1 << 32
        return self.row_keys

    def _std_only(self) -> bool:
        """Every row a standard data frame: 11-bit IDs index tables (always so in a uniform block
        of standard IDs; else one look at the flags, once)."""
        if self.std is None:
            if self.undecoded is not None:
                self.std = not self.undecoded.plan.ext
            else:
                self.std = not np.bitwise_or.reduce(self.flags & np.uint8(F_EXT | F_ERR | F_RTR), initial=0)
        return self.std

    @property
    def plain(self) -> bool:
        """Every row a data frame (no error or remote frame): so in a uniform block."""
        return self.undecoded is not None

    def key_groups(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, group) of the data frames whose key is one of ``keys`` (distinct int64): their
        row indices in order, and per row the index of its key in ``keys`` (uint8 for fewer
        than 255 keys).  One table look-up per row for a block of standard data frames."""
        small = keys.shape[0] < 255
        if self._std_only():
            table = np.zeros(CAN_SFF_MASK + 1, dtype=np.uint8 if small else np.intp)
            std = (keys >= 0) & (keys <= CAN_SFF_MASK)
            table[keys[std]] = np.flatnonzero(std) + 1
            g = table.take(self.can_id)
            rows = np.flatnonzero(g != 0)  # (of a bool array: 10x faster than of the uint8 one)
            return rows, np.subtract(g[rows], 1, dtype=g.dtype)
        order = np.argsort(keys)
        sk = keys[order]
        pos = np.searchsorted(sk, self.keys)
        np.minimum(pos, max(sk.shape[0] - 1, 0), out=pos)
        hit = (sk[pos] == self.keys) & ((self.flags & (F_ERR | F_RTR)) == 0) if sk.size else np.zeros(len(self), bool)
        rows = np.flatnonzero(hit)
        return rows, order[pos[rows]].astype(np.uint8 if small else np.intp)

    def payload_words(self, rows: np.ndarray) -> np.ndarray:
        """The first 8 data bytes (zero-padded) of the rows ``rows`` (indices) as little-endian
        ``uint64`` words: :meth:`payload_rows` without the byte matrix."""
        if self.decoded is None and self.undecoded is not None:
            return self.undecoded.words(rows.astype(np.int64, copy=False))
        p = np.ascontiguousarray(self.payload[rows])
        return p.view("<u8").reshape(p.shape[0])

    def rows_with_keys(self, keys: np.ndarray) -> np.ndarray:
        """Bool per row: a data frame (not error, not remote) whose key is in ``keys`` (int64) —
        ``np.isin(self.keys, keys) & (flags & (F_ERR | F_RTR) == 0)``; a table look-up for a
        uniform block of standard IDs (0.02 ms a 1 MiB block, against 0.14 for ``isin``)."""
        if self._std_only():
            table = np.zeros(CAN_SFF_MASK + 1, dtype=bool)
            table[keys[(keys >= 0) & (keys <= CAN_SFF_MASK)]] = True
            return table.take(self.can_id)
        return np.isin(self.keys, keys) & ((self.flags & (F_ERR | F_RTR)) == 0)

    def knows_data_keys(self, known: np.ndarray) -> bool:
        """Whether every data frame's key is a standard ID marked in ``known`` (bool, 2048) —
        one table look-up, where the keys' own list (:meth:`data_keys`) is a scatter (4x)."""
        return self._std_only() and bool(known.take(self.can_id).all())

    def data_keys(self) -> np.ndarray:
        """The sorted distinct keys of the data frames (not error, not remote frames)."""
        if self._std_only():
            seen = np.zeros(CAN_SFF_MASK + 1, dtype=bool)
            seen[self.can_id] = True
            return np.flatnonzero(seen).astype(np.int64, copy=False)
        k = np.sort(self.keys[(self.flags & (F_ERR | F_RTR)) == 0])
        return k[np.concatenate(([True], k[1:] != k[:-1]))] if k.size else k

    def _lines(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.lines is None:
            n = len(self)
            starts = np.arange(0, n * self.stride, self.stride, dtype=np.int64)
            self.lines = (
                np.arange(self.first_line, self.first_line + n, dtype=np.int64),
                starts,
                starts + (self.stride - 1),
            )
        return self.lines

    @property
    def line_no(self) -> np.ndarray:
        return self._lines()[0]

    @property
    def line_start(self) -> np.ndarray:
        return self._lines()[1]

    @property
    def line_end(self) -> np.ndarray:
        return self._lines()[2]

    def raw(self, i: int) -> bytes:
        if self.lines is None:
            start = i * self.stride
            return self.buf[start : start + self.stride - 1]
        return self.buf[int(self.lines[1][i]) : int(self.lines[2][i])]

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


# --------------------------------------------------------------------------- uniform blocks: words of the rows
#
# The usual log (candump -L, one interface, 8-byte frames) has every line of one length and
# layout.  Its block is then an (n, S) array of rows (S = line length + LF) with each field at
# one column of every row.  The parse reads uint64 words straight out of the bytes (strided
# views: no copy, no transposition): the word at byte offset o of every row is one (n,) array.
# Checking is SWAR: per lane (byte) of a word the allowed range lo..hi is known from the
# layout, and for bytes < 0x80 (checked too) ``((x + 0x80 - lo) ^ (x + 0x7F - hi)) & 0x80`` is
# set exactly when lo <= x <= hi (no carry crosses a lane).  Hex lanes accept a second range
# ('a'-'f' on ``x | 0x20``).  Numbers come out of words by the multiply-shift digit trick
# (8 digits in 3 steps).  Every byte of every line is checked; a row that fails goes to the
# exact parser like any other odd line.  The data bytes are decoded only for the rows asked
# for (FrameChunk.payload_rows), or for all rows on the first use of FrameChunk.payload.

_H80 = np.uint64(0x8080808080808080)
_M0F = np.uint64(0x0F0F0F0F0F0F0F0F)
_M01 = np.uint64(0x0101010101010101)
_EVEN_BYTES = np.uint64(0x00FF00FF00FF00FF)
_EVEN_PAIRS = np.uint64(0x0000FFFF0000FFFF)
_LOW_HALF = np.uint64(0xFFFFFFFF)
_LOW_BYTE = np.uint64(0xFF)
_LOW_PAIR = np.uint64(0xFFFF)
_SH6, _SH8, _SH16, _SH32 = (np.uint64(k) for k in (6, 8, 16, 32))
_NINE = np.uint64(9)
_ID32_MASK = np.uint32(0x4F4F4F00)
_M0F32, _M01_32, _EVEN_BYTES32 = np.uint32(0x0F0F0F0F), np.uint32(0x01010101), np.uint32(0x00FF00FF)
_HEX_STEPS32 = (np.uint32(16 * 256 + 1), np.uint32((1 << 24) + 1))
_SH6_32, _SH8_32, _SH16_32 = np.uint32(6), np.uint32(8), np.uint32(16)
_NINE32 = np.uint32(9)
_E8 = np.uint64(100_000_000)
_DEC_STEPS = tuple(np.uint64(k) for k in (10 * 256 + 1, 100 * 65536 + 1, 10000 * (1 << 32) + 1))
_HEX_STEPS = tuple(np.uint64(k) for k in (16 * 256 + 1, 256 * 65536 + 1, 65536 * (1 << 32) + 1))
_MAX_ROW_PLANS = 64
_MAX_ODD_ROWS = 64  # more odd rows than this in a uniform block: the general path takes it
# Rows per tile (bounds the work arrays; a 1 MiB block is one tile): smaller tiles, to stay
# in the L2 cache, ran slower (per-call overhead: 4096 rows 0.041 µs a line, 22,795 0.027)
_TILE_ROWS = 32768
_ROW = "<u8"  # a word of a row: byte k of the row is lane k


@dataclass(frozen=True, eq=False)
class _Field:
    """Up to 8 digits of a field gathered from runs of columns into lanes of one word."""

    runs: tuple[tuple[int, int, np.uint64], ...]  # (word offset in the row, shift right in bits (< 0: left), lane mask)
    lanes: int  # the number is that of lanes 0..lanes-1 (2, 4 or 8)


@dataclass(frozen=True, eq=False)
class _RowPlan:
    """How rows of one layout are checked and read (built once per layout: :func:`_row_plan`)."""

    stride: int  # line length + LF
    name: str
    ext: bool
    nbytes: int
    offsets: tuple[int, ...]  # the checked words, in order: those with hex lanes are the last
    n_plain: int  # words without hex lanes
    add_lo: np.ndarray  # (words, 1) uint64: 0x80 - lo per lane
    add_hi: np.ndarray  # (words, 1): 0x7F - hi per lane
    hex_or: np.ndarray  # (words with hex lanes, 1): 0x20 on the hex lanes, 0 on the others
    hex_lo: np.ndarray  # 0x80 - 'a' on the hex lanes
    hex_hi: np.ndarray  # 0x7F - 'f' on the hex lanes
    # the timestamp's digits (seconds, then 6 decimals) in chunks of 8, first first, taken from
    # the checked words (runs name a word by its index in offsets: no strided read of its own)
    stamp: tuple[_Field, ...]
    ident: _Field
    ident32: int  # standard ID: its 3 digits are lanes 1-3 of the 32-bit word at this offset (-1: extended)
    ident_word: tuple[int, int]  # (checked word, shift in bits) holding those 32 bits; (-1, 0): none
    data: tuple[_Field, ...]  # up to 2 chunks of 8 hex digits (4 bytes each)


_ROW_PLANS: dict[tuple[int, int, int, bytes, bool], _RowPlan | None] = {}


def _field(cols: list[int], stride: int, lanes: int, first_lane: int, byte: int) -> _Field:
    """``cols`` (in order) to lanes ``first_lane``.., each lane masked to ``byte``."""
    runs = []
    i = 0
    while i < len(cols):
        j = i
        while j + 1 < len(cols) and cols[j + 1] == cols[j] + 1:
            j += 1
        s = cols[i]
        off = min(s, stride - 8)  # the run lies in one word, the word in the row
        target = first_lane + i
        mask = sum(byte << (8 * k) for k in range(target, target + j - i + 1))
        runs.append((off, 8 * (s - off - target), np.uint64(mask)))
        i = j + 1
    return _Field(tuple(runs), lanes)


def _field_in_words(cols: list[int], offsets: list[int], first_lane: int, byte: int) -> _Field:
    """``cols`` (in order) to lanes ``first_lane``.., each lane masked to ``byte``, from the words at
    ``offsets`` (a column from the last word that starts at or before it); runs name the word by index."""
    parts: list[tuple[int, int, int, int]] = []  # (word index, first source lane, first target lane, lanes)
    for i, c in enumerate(cols):
        j = max(k for k, o in enumerate(offsets) if o <= c)
        src, target = c - offsets[j], first_lane + i
        if parts and parts[-1][0] == j and parts[-1][1] + parts[-1][3] == src:
            parts[-1] = (j, parts[-1][1], parts[-1][2], parts[-1][3] + 1)
        else:
            parts.append((j, src, target, 1))
    runs = tuple(
        (j, 8 * (src - target), np.uint64(sum(byte << (8 * k) for k in range(target, target + n))))
        for j, src, target, n in parts
    )
    return _Field(runs, 8)


def _row_plan(line: bytes) -> _RowPlan | None:
    """The plan for rows laid out like ``line`` (without its LF); None if the fast path does not
    take that layout (the general path and the exact parser then decide)."""
    prefix = _prefix_of(line)
    if prefix is None:
        return None
    c1, c2 = prefix
    width = len(line)
    ext = not (c2 + 4 < width and line[c2 + 4] == 35)  # '#' after 3 ID digits: a standard frame
    key = (width, c1, c2, line[c1 + 1 : c2], ext)
    try:
        return _ROW_PLANS[key]
    except KeyError:
        pass
    if len(_ROW_PLANS) >= _MAX_ROW_PLANS:
        _ROW_PLANS.clear()
    plan = _ROW_PLANS[key] = _build_row_plan(width, c1, c2, line[c1 + 1 : c2], ext)
    return plan


def _build_row_plan(width: int, c1: int, c2: int, name: bytes, ext: bool) -> _RowPlan | None:
    if not all(32 < c < 127 and c not in b"#()" for c in name):
        return None  # an interface is printable ASCII without '#', '(' or ')'
    stride = width + 1
    hcol = c2 + 1 + (8 if ext else 3)
    nd = width - (hcol + 1)
    if nd < 0 or nd > 16 or nd & 1:
        return None
    dot = c1 - 8
    exact = {0: 40, dot: 46, c1 - 1: 41, c1: 32, c2: 32, hcol: 35, width: 10}
    exact.update({c1 + 1 + k: b for k, b in enumerate(name)})
    # the other columns: the timestamp's digits, the ID's and the data's hex digits
    lo = [exact.get(c, 48) for c in range(stride)]
    hi = [exact.get(c, 57) for c in range(stride)]
    is_hex = [c > c2 and c not in exact for c in range(stride)]
    # a word every 8 bytes, the last one ending with the row; those after the second space
    # have hex lanes (they come last: the offsets are in order)
    offsets = sorted({min(o, stride - 8) for o in range(0, stride, 8)})
    n_plain = sum(not any(is_hex[o : o + 8]) for o in offsets)
    assert not any(any(is_hex[o : o + 8]) for o in offsets[:n_plain])

    def per_lane(offs: list[int], f: Any) -> np.ndarray:
        v = [sum(f(o + k) << (8 * k) for k in range(8)) for o in offs]
        return np.array(v, dtype=np.uint64).reshape(-1, 1)

    mixed = offsets[n_plain:]
    digits = [*range(1, dot), *range(dot + 1, c1 - 1)]
    chunks = [digits[max(0, e - 8) : e] for e in range(len(digits), 0, -8)][::-1]
    nid = hcol - c2 - 1
    id_lanes = 4 if nid <= 4 else 8
    data = list(range(hcol + 1, width))
    return _RowPlan(
        stride=stride,
        name=name.decode("ascii"),
        ext=ext,
        nbytes=nd // 2,
        offsets=tuple(offsets),
        n_plain=n_plain,
        add_lo=per_lane(offsets, lambda c: 0x80 - lo[c]),
        add_hi=per_lane(offsets, lambda c: 0x7F - hi[c]),
        hex_or=per_lane(mixed, lambda c: 0x20 if is_hex[c] else 0),
        hex_lo=per_lane(mixed, lambda c: 0x80 - 97 if is_hex[c] else 0),
        hex_hi=per_lane(mixed, lambda c: 0x7F - 102 if is_hex[c] else 0),
        stamp=tuple(_field_in_words(ch, offsets, 8 - len(ch), 0x0F) for ch in chunks),
        ident=_field(list(range(c2 + 1, hcol)), stride, id_lanes, id_lanes - nid, 0x4F),
        ident32=-1 if ext else c2,
        ident_word=next(((j, 8 * (c2 - o)) for j, o in enumerate(offsets) if o <= c2 and c2 + 3 < o + 8), (-1, 0))
        if not ext
        else (-1, 0),
        data=tuple(_field(data[k : k + 8], stride, 8, 0, 0x4F) for k in range(0, nd, 8)),
    )


class _Scratch(threading.local):
    """Work arrays kept from block to block (per thread): fresh ones for every block would be
    fresh pages from the OS, and their page faults cost more than the parse (in this VM)."""

    def __init__(self) -> None:
        self.array = np.empty((0, 0), dtype=np.uint64)
        self.raw = np.empty(0, dtype=np.uint8)

    def bytes(self, n: int) -> np.ndarray:
        """n uint8 (not zeroed)."""
        if n > self.raw.shape[0]:
            self.raw = np.empty(n, dtype=np.uint8)
        return self.raw[:n]

    def get(self, rows: int, n: int) -> np.ndarray:
        """(rows, n) uint64 (not zeroed)."""
        if rows > self.array.shape[0] or n > self.array.shape[1]:
            self.array = np.empty((max(rows, self.array.shape[0]), max(n, self.array.shape[1])), dtype=np.uint64)
        return self.array[:rows, :n]


_SCRATCH = _Scratch()


def _gather(f: _Field, load: Any, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """The field's digit lanes of every row into ``out``."""
    for k, (off, shift, mask) in enumerate(f.runs):
        dst = out if k == 0 else tmp
        w = load(off)
        if shift > 0:
            np.right_shift(w, np.uint64(shift), out=dst)
            dst &= mask
        elif shift < 0:
            np.left_shift(w, np.uint64(-shift), out=dst)
            dst &= mask
        else:
            np.bitwise_and(w, mask, out=dst)
        if k:
            out |= tmp
    return out


def _number(v: np.ndarray, lanes: int, steps: tuple[np.uint64, ...]) -> np.ndarray:
    """The value of digits (0-15, the first in lane 0) in lanes 0..lanes-1, in place: multiply-shift,
    pairs of lanes, then pairs of pairs..."""
    v *= steps[0]
    v >>= _SH8
    if lanes == 2:
        v &= _LOW_BYTE
        return v
    v &= _EVEN_BYTES
    v *= steps[1]
    v >>= _SH16
    if lanes == 4:
        v &= _LOW_PAIR
        return v
    v &= _EVEN_PAIRS
    v *= steps[2]
    v >>= _SH32
    return v


def _nibbles(x: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """Hex digits (lanes masked to 0x4F) to their values, in place: '0'-'9' -> 0-9, 'A'-'F'/'a'-'f' -> 10-15."""
    np.right_shift(x, _SH6, out=tmp)
    tmp &= _M01
    tmp *= _NINE
    x &= _M0F
    x += tmp
    return x


def _data_words(plan: _RowPlan, g: np.ndarray, tmp: np.ndarray, out: np.ndarray) -> None:
    """The data bytes of rows as little-endian words into ``out`` (zero-padded), from ``g``
    (k, chunks): each row's words holding its chunks of 8 hex digits (``tmp``: the same shape)."""
    for k, f in enumerate(plan.data):
        ((_off, shift, mask),) = f.runs
        col = g if len(plan.data) == 1 else g[:, k]
        if shift > 0:
            col >>= np.uint64(shift)
        elif shift < 0:
            col <<= np.uint64(-shift)
        col &= mask
    _nibbles(g, tmp)
    # hex pairs to bytes in the even lanes, then the even lanes packed into the low 4
    g *= _HEX_STEPS[0]
    g >>= _SH8
    g &= _EVEN_BYTES
    np.right_shift(g, _SH8, out=tmp)
    g |= tmp
    g &= _EVEN_PAIRS
    np.right_shift(g, _SH16, out=tmp)
    g |= tmp
    g &= _LOW_HALF
    if g.shape[1] == 2:
        np.left_shift(g[:, 1], _SH32, out=out)
        out |= g[:, 0]
    else:
        np.copyto(out, g[:, 0])


def _tiles(n: int) -> Iterator[tuple[int, int]]:
    for lo in range(0, n, _TILE_ROWS):
        yield lo, min(n, lo + _TILE_ROWS)


def _row_words(buf: bytes, stride: int, first: int, n: int) -> Any:
    """``load(off)``: the word at byte ``off`` of rows first..first+n-1, as a strided view."""
    base = first * stride

    def load(off: int) -> np.ndarray:
        return np.ndarray((n,), dtype=_ROW, buffer=buf, offset=base + off, strides=(stride,))

    return load


@dataclass(frozen=True, eq=False)
class _RowData:
    """The data bytes of a uniform block's rows, decoded on demand (see FrameChunk.payload_rows)."""

    buf: bytes
    plan: _RowPlan

    def _words(self, buf: Any, n: int, g: np.ndarray) -> None:
        """Into ``g`` (n, chunks): the words holding each row's chunks of hex digits in ``buf``
        (rows of the block's stride), one strided copy per chunk (a copy of (n, 2) views costs
        ~10 ns a row)."""
        s = self.plan.stride
        for j, f in enumerate(self.plan.data):
            np.copyto(g[:, j], np.ndarray((n,), dtype=_ROW, buffer=buf, offset=f.runs[0][0], strides=(s,)))

    def rows(self, rows: np.ndarray) -> np.ndarray:
        """(k, 8) uint8 payloads of the block's rows ``rows``."""
        k = rows.shape[0]
        return self._decode(k, rows).view(np.uint8).reshape(k, 8)

    def words(self, rows: np.ndarray) -> np.ndarray:
        """The same as (k,) little-endian uint64 words."""
        return self._decode(rows.shape[0], rows)

    def all_rows(self, n: int) -> np.ndarray:
        """The same for the block's first ``n`` rows."""
        return self._decode(n, None).view(np.uint8).reshape(n, 8)

    def _decode(self, n: int, rows: np.ndarray | None) -> np.ndarray:
        out = np.empty(n, dtype=_ROW)
        if not self.plan.data:
            out.fill(0)
        elif n:
            s = self.plan.stride
            parts = len(self.plan.data)
            for lo, hi in _tiles(n):
                k = hi - lo
                g, tmp = _SCRATCH.get(2, k * parts).reshape(2, k, parts)
                if rows is None:
                    self._words(memoryview(self.buf)[lo * s : hi * s], k, g)
                else:
                    # the rows' lines gathered first (whole: np.take copies a strided source
                    # first), then their words: a gather of words at odd byte offsets is 10x
                    # slower (27 ns a row)
                    lines = np.frombuffer(self.buf, dtype=np.uint8).reshape(-1, s)
                    picked = _SCRATCH.bytes(k * s).reshape(k, s)
                    np.take(lines, rows[lo:hi], axis=0, out=picked, mode="clip")
                    self._words(picked, k, g)
                _data_words(self.plan, g, tmp, out[lo:hi])
        return out


def _uniform_rows(buf: bytes) -> tuple[_RowPlan, np.ndarray, np.ndarray, np.ndarray] | None:
    """(plan, ok, ts_us, can_id) of a block whose lines all have the first line's length, or None."""
    stride = buf.find(b"\n") + 1
    if stride < 18 or len(buf) % stride:
        return None
    plan = _row_plan(buf[: stride - 1])
    if plan is None:
        return None
    n = len(buf) // stride
    ok = np.empty(n, dtype=bool)
    ts = np.empty(n, dtype=np.int64)
    can_id = np.empty(n, dtype=np.uint32)
    m = len(plan.offsets)
    p = plan.n_plain
    limit = np.uint64(CAN_EFF_MASK if plan.ext else CAN_SFF_MASK)
    # a byte >= 0x80 anywhere? (one pass over the block; then no per-row test in the usual case)
    words8 = len(buf) // 8
    high = (
        bool(np.bitwise_or.reduce(np.frombuffer(buf, dtype=np.uint64, count=words8)) & _H80)
        or not buf[8 * words8 :].isascii()
    )
    for lo, hi in _tiles(n):
        k = hi - lo
        load = _row_words(buf, stride, lo, k)
        work = _SCRATCH.get(3 * m + 3, k)
        w, t, y = work[:m], work[m : 2 * m], work[2 * m : 3 * m - p]
        x, tmp, ascii_or = work[3 * m], work[3 * m + 1], work[3 * m + 2]
        for j, off in enumerate(plan.offsets):
            np.copyto(w[j], load(off))
        # (fields from the words before the check changes them)
        _stamp(plan, w.__getitem__, ts[lo:hi].view(np.uint64), x, tmp)
        ids = can_id[lo:hi]
        if plan.ident_word[0] >= 0:  # 3 digits: in 32-bit lanes (half the bytes to go through)
            j, shift = plan.ident_word
            np.right_shift(w[j], np.uint64(shift), out=x)
            x &= np.uint64(_ID32_MASK)
            np.copyto(ids, x, casting="unsafe")
            _ident32_values(ids, tmp.view(np.uint32)[:k])
        if high:
            np.bitwise_or.reduce(w, axis=0, out=ascii_or)  # (its rows)
        np.add(w, plan.add_hi, out=t)
        np.bitwise_or(w[p:], plan.hex_or, out=y)
        w += plan.add_lo
        w ^= t  # bit 7 of a lane: lo <= byte <= hi
        np.add(y, plan.hex_hi, out=t[p:])
        y += plan.hex_lo
        y ^= t[p:]
        w[p:] |= y  # or a hex letter
        lanes = np.bitwise_and.reduce(w, axis=0, out=t[0])
        if high:
            np.invert(ascii_or, out=ascii_or)
            lanes &= ascii_or
        lanes &= _H80
        good = ok[lo:hi]
        np.equal(lanes, _H80, out=good)  # every lane in its range (and < 0x80)

        if plan.ident_word[0] >= 0:
            good &= ids <= limit
        elif plan.ident32 >= 0:
            good &= _ident32(buf, stride, lo * stride + plan.ident32, ids, tmp.view(np.uint32)[:k]) <= limit
        else:
            ident = _number(_nibbles(_gather(plan.ident, load, x, tmp), tmp), plan.ident.lanes, _HEX_STEPS)
            np.copyto(ids, ident, casting="unsafe")
            good &= ident <= limit
    return plan, ok, ts, can_id


def _ident32(buf: bytes, stride: int, offset: int, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """Standard IDs (3 hex digits in lanes 1-3 of the 32-bit words at ``offset``) into ``out`` (uint32)."""
    np.bitwise_and(
        np.ndarray(out.shape, dtype="<u4", buffer=buf, offset=offset, strides=(stride,)), _ID32_MASK, out=out
    )
    return _ident32_values(out, tmp)


def _ident32_values(out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """In place: 3 hex digits in lanes 1-3 (masked to 0x4F) of 32-bit words to their value."""
    np.right_shift(out, _SH6_32, out=tmp)
    tmp &= _M01_32
    tmp *= _NINE32
    out &= _M0F32
    out += tmp
    out *= _HEX_STEPS32[0]
    out >>= _SH8_32
    out &= _EVEN_BYTES32
    out *= _HEX_STEPS32[1]
    out >>= _SH16_32
    return out


def _stamp(plan: _RowPlan, load: Any, out: np.ndarray, x: np.ndarray, tmp: np.ndarray) -> None:
    """The timestamps (µs) of rows into ``out`` (``load(j)``: the checked word j).  Leading chunks
    of digits that every row shares (the high digits of the seconds, usually) are converted once."""
    lead = 0  # the value of the shared leading chunks
    rest = 0  # chunks converted per row
    last = len(plan.stamp) - 1
    for c, f in enumerate(plan.stamp):
        g = _gather(f, load, x, tmp)
        if not rest and c < last and (g == g[0]).all():
            for digit in int(g[0]).to_bytes(8, "little"):  # (in Python: 8 numpy calls on one row cost more)
                lead = lead * 10 + digit
            continue
        v = _number(g, 8, _DEC_STEPS)
        if rest:
            out *= _E8
            out += v
        else:  # (the shared chunks are the digits before these)
            np.add(v, np.uint64(lead * 100_000_000), out=out)
        rest += 1


# (starts, ends, ok, ts_us, can_id, payload, flags, length, channel_idx) of a block's lines
_Arrays = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]


def _general_block(buf: bytes, channels: list[str]) -> _Arrays:
    """(starts, ends, ok, ts_us, can_id, payload, flags, length, channel_idx) of any block: the
    lines gathered into an (L, n) matrix, parsed per layout by :func:`_fast_prefix`."""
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
    if n:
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

    return starts, ends, ok, ts_us, can_id, payload, flags, length, channel_idx


def _uniform_block(buf: bytes, first_line_no: int, path: str, channels: list[str]) -> FrameChunk | _Arrays | None:
    """A block of lines of one length and layout: the chunk if every line is a frame of that
    layout; else, if a few lines of the same length are not (odd lines: :func:`parse_line`
    decides), the arrays for :func:`_parse_block` to complete; None for any other block."""
    rows_of = _uniform_rows(buf)
    if rows_of is None:
        return None
    plan, ok, ts_us, can_id = rows_of
    n = ts_us.shape[0]
    stride = plan.stride
    odd = np.flatnonzero(~ok) if not ok.all() else np.empty(0, dtype=np.int64)
    if odd.size and (
        odd.size > _MAX_ODD_ROWS
        or any(buf[r * stride + stride - 1] != 10 for r in odd.tolist())
        or np.count_nonzero(np.frombuffer(buf, dtype=np.uint8) == 10) != n
    ):
        return None  # many odd lines, or lines of other lengths: the general path
    if plan.name not in channels:
        channels.append(plan.name)
    flags = np.full(n, F_EXT if plan.ext else 0, dtype=np.uint8)
    length = np.full(n, plan.nbytes, dtype=np.int16)
    channel_idx = np.full(n, channels.index(plan.name), dtype=np.uint16)
    if not odd.size:  # the usual block
        return FrameChunk(
            path=path,
            ts_us=ts_us,
            can_id=can_id,
            flags=flags,
            length=length,
            channel_idx=channel_idx,
            channels=channels,
            buf=buf,
            extra={},
            n_lines=n,
            first_line=first_line_no,
            stride=stride,
            undecoded=_RowData(buf, plan),
        )
    starts = np.arange(0, n * stride, stride, dtype=np.int64)
    ends = starts + (stride - 1)
    for r in odd.tolist():  # an odd line's end (a CR before the LF is not part of it)
        if buf[r * stride + stride - 2] == 13:
            ends[r] -= 1
    return starts, ends, ok, ts_us, can_id, _RowData(buf, plan).all_rows(n), flags, length, channel_idx


def _parse_block(
    buf: bytes,
    first_line_no: int,
    path: str,
    skip_bad: bool,
    bad: BadLines | None,
    channels: list[str],
) -> FrameChunk:
    """Vectorized parse of complete lines (``buf`` ends with b'\\n').

    A block of lines of one length and layout is read row by row (:func:`_uniform_block`).
    Any other is gathered into an (L, n) matrix (one column per line); for each of the few
    layouts ``(S.UUUUUU) IFACE ID#HEX`` (timestamp and interface widths) every field is
    parsed with whole-row numpy arithmetic (:func:`_general_block`).  Every other line goes
    through :func:`parse_line`, so both readers accept, reject and report alike.
    """
    parsed = _uniform_block(buf, first_line_no, path, channels)
    if isinstance(parsed, FrameChunk):
        return parsed
    if parsed is None:
        parsed = _general_block(buf, channels)
    starts, ends, ok, ts_us, can_id, payload, flags, length, channel_idx = parsed
    n = ts_us.shape[0]
    keep = ok.copy()
    extra_rows: dict[int, Frame] = {}
    blank = 0
    for i in np.flatnonzero(~ok).tolist():
        raw = buf[int(starts[i]) : int(ends[i])]
        if raw.endswith(b"\r"):  # more than one CR before the LF: the line is without any (as rstrip)
            raw = raw.rstrip(b"\r")
            ends[i] = starts[i] + len(raw)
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
        channel_idx=channel_idx[sel],
        channels=channels,
        buf=buf,
        extra=extra,
        blank_lines=blank,
        n_lines=n,
        first_line=first_line_no,
        lines=(rows + first_line_no, starts[sel], ends[sel]),
        decoded=payload[sel],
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
            if eof:
                if not carry:
                    break
                body = carry if carry.endswith(b"\n") else carry + b"\n"
                carry = b""
            else:
                cut = block.rfind(b"\n") + 1
                if cut == 0:
                    data = carry + block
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
                # the carried start of a line and the block up to its last line end, in one copy
                body = block if not carry and cut == len(block) else b"".join((carry, memoryview(block)[:cut]))
                carry = block[cut:]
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
