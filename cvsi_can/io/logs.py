"""Input logs other than candump text: ASC, TRC, BLF, MF4 through python-can, CSV read strictly.

One entry point, :func:`foreign_frames`, yields ``(None, Frame)`` per frame (the replay's
per-frame path consumes it).  Every failure is one :class:`~cvsi_can.io.candump.LogError`
naming the file, and the line where the format is text (ASC, TRC, CSV): python-can's own
readers raise ``ValueError``/``UnicodeDecodeError``/format errors with no place, or silently
skip what they cannot read; here the lines are counted as python-can reads them, and a frame
whose data length differs from its DLC is an error, not a frame.

The CSV format is python-can's ``CSVWriter`` one (header
``timestamp,arbitration_id,extended,remote,error,dlc,data``, hex ID, base64 data); it is read
here, not by python-can, because python-can decodes base64 leniently: ``!!!!`` becomes an
empty payload instead of an error.
"""

from __future__ import annotations

import base64
import binascii
import gzip
import logging
import math
import os
from collections.abc import Iterator
from typing import Any

from .candump import Frame, LogError, timestamp_to_us
from .outputs import printable

__all__ = ["FOREIGN_FORMATS", "foreign_frames", "foreign_suffix"]

# suffix -> format name; each may also end in .gz (case-insensitive)
FOREIGN_FORMATS: dict[str, str] = {".asc": "ASC", ".blf": "BLF", ".trc": "TRC", ".csv": "CSV", ".mf4": "MF4"}
CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"


def foreign_suffix(path: str) -> tuple[str, bool]:
    """(format suffix, compressed) of a log name, case-insensitive (``X.ASC.GZ`` -> ``.asc``)."""
    lower = path.lower()
    gz = lower.endswith(".gz")
    base = lower[:-3] if gz else lower
    return os.path.splitext(base)[1], gz


class _CountedLines:
    """A text file handed to a python-can reader, counting the lines it consumes."""

    def __init__(self, fh: Any) -> None:
        self._fh = fh
        self.line_no = 0

    def __iter__(self) -> Iterator[str]:
        for line in self._fh:
            self.line_no += 1
            yield line

    def __next__(self) -> str:
        line: str = next(self._fh)
        self.line_no += 1
        return line

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)

    def close(self) -> None:
        self._fh.close()


def _open_text(path: str, gz: bool) -> Any:
    # latin-1 never fails to decode: a stray byte shows up in the line that carries it, where
    # the parser reports it with its line number, instead of as an encoding error with no place
    if gz:
        return gzip.open(path, "rt", encoding="latin-1", newline=None)
    return open(path, encoding="latin-1", newline=None)


def _channel(ch: Any) -> str:
    if ch is None:
        return "can0"
    if isinstance(ch, int) or (isinstance(ch, str) and ch.isdigit()):
        return f"can{ch}"
    name = str(ch)
    # written into -o as the interface name: printable ASCII without spaces, '#', '(' or ')'
    if name and all(" " < c < "\x7f" and c not in "#()" for c in name):
        return name
    return printable(name).replace(" ", "_").replace("#", "_").replace("(", "_").replace(")", "_") or "can0"


def _frame(msg: Any) -> Frame:
    return Frame(
        timestamp_to_us(float(msg.timestamp)),
        _channel(msg.channel),
        int(msg.arbitration_id),
        bytes(msg.data) if not msg.is_remote_frame else b"",
        bool(msg.is_extended_id),
        bool(msg.is_remote_frame),
        bool(msg.is_error_frame),
        bool(msg.is_fd),
        bool(msg.bitrate_switch),
        bool(msg.error_state_indicator),
        int(msg.dlc) if msg.is_remote_frame else -1,
    )


def _check(msg: Any, fmt: str) -> str | None:
    """What is wrong with a message python-can produced, or None."""
    if not math.isfinite(float(msg.timestamp)) or not 0 <= float(msg.timestamp) < 1e12:
        return f"expected a timestamp in [0, 1e12) s, got {msg.timestamp!r}"
    limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= int(msg.arbitration_id) <= limit:
        return f"expected a CAN ID <= 0x{limit:X}, got 0x{int(msg.arbitration_id):X}"
    classic = not (msg.is_remote_frame or msg.is_error_frame or msg.is_fd)
    if classic and len(msg.data) != int(msg.dlc) and not (int(msg.dlc) > 8 and len(msg.data) == 8):
        return f"expected {int(msg.dlc)} data bytes (the DLC), got {len(msg.data)}"
    return None


class _UnparsedLineError(ValueError):
    """python-can skipped a line it could not read (it only logs a warning)."""


class _WarningsAreErrors(logging.Filter):
    """On python-can's ASC/TRC loggers while we read: the warning for a line python-can drops
    ("Failed to parse message", "DLC vs Data Length mismatch") becomes an error at that line,
    and the raw line is never printed to the terminal."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.WARNING:
            raise _UnparsedLineError(record.getMessage().split(" '", 1)[0].removeprefix("TRCReader: ").lower())
        return True


_PYTHON_CAN_LOGGERS = ("can.io.asc", "can.io.trc")


def _python_can(path: str, fmt: str, gz: bool) -> Iterator[tuple[None, Frame]]:
    guard = _WarningsAreErrors()
    loggers = [logging.getLogger(name) for name in _PYTHON_CAN_LOGGERS]
    for lg in loggers:
        lg.addFilter(guard)
    try:
        yield from _python_can_frames(path, fmt, gz)
    finally:
        for lg in loggers:
            lg.removeFilter(guard)


def _python_can_frames(path: str, fmt: str, gz: bool) -> Iterator[tuple[None, Frame]]:
    import can

    text = fmt in ("ASC", "TRC")
    lines: _CountedLines | None = None
    try:
        if text:
            lines = _CountedLines(_open_text(path, gz))
            # ASC: absolute times (the header's start + each frame's offset), as every other format gives
            reader: Any = can.ASCReader(lines, relative_timestamp=False) if fmt == "ASC" else can.TRCReader(lines)
        else:
            reader = can.LogReader(path)
    except OSError as exc:
        raise LogError(path, f"cannot read: {exc.strerror or exc}") from None
    except Exception as exc:
        raise _bad(path, fmt, exc, lines) from None
    with reader:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                return
            except OSError as exc:
                raise LogError(path, f"cannot read: {exc.strerror or exc}") from None
            except Exception as exc:
                raise _bad(path, fmt, exc, lines) from None
            wrong = _check(msg, fmt)
            if wrong is not None:
                raise LogError(path, wrong, lines.line_no if lines is not None else None, "frame")
            yield None, _frame(msg)


def _bad(path: str, fmt: str, exc: BaseException, lines: _CountedLines | None) -> LogError:
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if len(detail) > 80:
        detail = detail[:77] + "..."
    return LogError(
        path, f"not a valid {fmt} log ({detail})", lines.line_no if lines is not None and lines.line_no else None, fmt
    )


def _flag(value: str, what: str) -> bool:
    if value not in ("0", "1"):
        raise ValueError(f"expected {what} 0 or 1, got {value[:20]!r}")
    return value == "1"


def _csv(path: str, gz: bool) -> Iterator[tuple[None, Frame]]:
    try:
        fh = _open_text(path, gz)
    except OSError as exc:
        raise LogError(path, f"cannot read: {exc.strerror or exc}") from None
    with fh:
        line_no = 0
        try:
            for line_no, line in enumerate(fh, 1):  # line_no names the line on error
                row = line.rstrip("\r\n")
                if line_no == 1:
                    if row.strip() != CSV_HEADER:
                        raise ValueError(f"expected the python-can CSV header '{CSV_HEADER}'")
                    continue
                if not row.strip():
                    continue
                fields = row.split(",")
                if len(fields) != 7:
                    raise ValueError(f"expected 7 comma-separated fields, got {len(fields)}")
                ts_s, id_s, ext_s, rtr_s, err_s, dlc_s, data_s = fields
                ts = float(ts_s)
                if not (math.isfinite(ts) and 0 <= ts < 1e12):
                    raise ValueError(f"expected a timestamp in [0, 1e12) s, got {ts_s[:20]!r}")
                ext, rtr, err = _flag(ext_s, "extended"), _flag(rtr_s, "remote"), _flag(err_s, "error")
                can_id = int(id_s, 16)
                if not 0 <= can_id <= (0x1FFFFFFF if ext else 0x7FF):
                    raise ValueError(f"expected a {'29' if ext else '11'}-bit CAN ID, got {id_s[:20]!r}")
                dlc = int(dlc_s)
                if not 0 <= dlc <= 64:
                    raise ValueError(f"expected a DLC 0..64, got {dlc_s[:20]!r}")
                try:
                    data = base64.b64decode(data_s, validate=True)
                except (binascii.Error, ValueError):
                    raise ValueError(f"expected base64 data, got {data_s[:20]!r}") from None
                if rtr:
                    data = b""
                elif not err and len(data) != dlc:
                    raise ValueError(f"expected {dlc} data bytes (the DLC), got {len(data)}")
                yield (
                    None,
                    Frame(
                        timestamp_to_us(ts), "can0", can_id, data, ext, rtr, err, len(data) > 8, dlc=dlc if rtr else -1
                    ),
                )
        except OSError as exc:
            raise LogError(path, f"cannot read: {exc.strerror or exc}") from None
        except (ValueError, EOFError) as exc:
            raise LogError(path, f"not a valid python-can CSV log: {exc}", line_no or None, "CSV") from None
        except Exception as exc:  # zlib.error from a corrupt .gz
            raise LogError(path, f"cannot read: {type(exc).__name__}: {exc}", line_no or None) from None


def foreign_frames(path: str) -> Iterator[tuple[None, Frame]]:
    """The frames of an ASC/TRC/BLF/MF4/CSV log (optionally ``.gz``); LogError on anything else."""
    suffix, gz = foreign_suffix(path)
    fmt = FOREIGN_FORMATS.get(suffix)
    if fmt is None:
        known = ", ".join(FOREIGN_FORMATS)
        raise LogError(
            path,
            f"unknown log format {printable(suffix or '(no suffix)')!r}; expected candump text "
            f"(.log, .candump, .txt), {known} (optionally .gz)",
        )
    if os.path.isdir(path):
        raise LogError(path, "is a directory; expected a log file (give its files, e.g. DIR/*.log)")
    if fmt == "CSV":
        return _csv(path, gz)
    if gz and fmt in ("BLF", "MF4"):
        raise LogError(path, f"a compressed {fmt} log is not supported; decompress it first")
    return _python_can(path, fmt, gz)
