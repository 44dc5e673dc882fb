"""What a replay writes: the ``-o`` candump log (the monitor's frames, optionally merged with
the input lines) and the ``--csv`` table of ticks (docs/replay.md).

Two writers, the same bytes (tests/test_replay.py): :meth:`ReplayOutputs.tick`, one tick at
a time (the per-frame replay), and :meth:`ReplayOutputs.ticks`, a block of ticks at once
(the vectorized replay).  The block writer builds the status lines of a whole block as one
ASCII byte matrix — the tick stamps' digits by integer division, the payloads' hex in one
``bytes.hex`` call — since they are fixed-width whenever the block's second counts have one number of
digits (always, but across a power of ten); the CSV rows of a block are one orjson call
(the same digits as ``repr``, :func:`_csv_rows`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .core import TickColumns
from .io.diag import DiagOutput
from .io.outputs import STDIO, OutputFile, OutputSet
from .types import TickOutput

__all__ = ["CSV_EXTRA", "CSV_HEADER", "ReplayOutputs"]

CSV_HEADER = "time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid"
# appended after the contract's columns: the kinematic sideslip rate β̇ (rad/s, empty when
# unavailable) and the kinematic evidence (types.Evidence: 0 unavailable, 1 none, 2 confirms,
# 3 strong, 4 yaw sensor contradicted)
CSV_EXTRA = "sideslip_rate,evidence"

_NAN = math.nan
_ZERO = ord("0")


def _fmt_float(x: float | None) -> str:
    if x is None or math.isnan(x):
        return ""
    return repr(float(x))


def _stamp_text(log_us: int) -> str:
    sec, frac = divmod(log_us, 1_000_000)
    return f"{sec}.{frac:06d}"


# the ASCII digits of 000..999, one row each: numbers are written three digits per look-up
_TRIPLES = np.frombuffer("".join(f"{i:03d}" for i in range(1000)).encode("ascii"), dtype=np.uint8).reshape(1000, 3)


def _digits(x: np.ndarray, width: int) -> np.ndarray:
    """(n, width) ASCII decimal digits of the non-negative integers ``x``, zero-padded (and
    cut to their low ``width`` digits): three digits per table look-up."""
    out = np.empty((x.shape[0], width), dtype=np.uint8)
    end = width
    while end > 0:
        x, r = np.divmod(x, 1000)
        k = min(3, end)
        out[:, end - k : end] = _TRIPLES[r, 3 - k :]
        end -= k
    return out


def stamp_matrix(log_us: np.ndarray) -> np.ndarray | None:
    """``SECONDS.MICROSECONDS`` of each tick (as :func:`_stamp_text` writes it) as the rows of
    an ASCII byte matrix, or None where the rows would differ in width (seconds across a power
    of ten, or before the epoch).  The seconds' leading digits that the whole block shares are
    written once (a block spans seconds, not hours): ~10 numpy calls a block instead of ~35."""
    if not log_us.size:
        return None
    sec, frac = np.divmod(log_us, 1_000_000)
    lo, hi = int(sec.min()), int(sec.max())
    if lo < 0 or len(str(lo)) != len(str(hi)):
        return None
    width = len(str(hi))
    vary = 3  # low digits written per row: the fewest multiple of 3 past which lo and hi agree
    while vary < width and lo // 10**vary != hi // 10**vary:
        vary += 3
    vary = min(vary, width)
    out = np.empty((log_us.shape[0], width + 7), dtype=np.uint8)
    if vary < width:
        out[:, : width - vary] = np.frombuffer(str(lo // 10**vary).encode("ascii"), dtype=np.uint8)
    out[:, width - vary : width] = _digits(sec, vary)
    out[:, width] = ord(".")
    q, r = np.divmod(frac, 1000)
    out[:, width + 1 : width + 4] = _TRIPLES[q]
    out[:, width + 4 :] = _TRIPLES[r]
    return out


def _stamp_list(log_us: np.ndarray, stamps_m: np.ndarray | None) -> list[str]:
    """The stamps as strings: cut from the matrix where there is one."""
    if stamps_m is None:
        return [_stamp_text(t) for t in log_us.tolist()]
    # one LF after each stamp, then one split (in C): 72 us for 1,300 stamps, against 196 for
    # a slice per stamp
    n, w = stamps_m.shape
    rows = np.empty((n, w + 1), dtype=np.uint8)
    rows[:, :w] = stamps_m
    rows[:, w] = 10
    return rows.tobytes().decode("ascii").split("\n")[:-1]


def _hex_matrix(payloads: list[bytes]) -> np.ndarray | None:
    """(n, 2 × length) upper-case hex of equal-length payloads, else None (the block's hex in
    one ``bytes.hex`` call: 31 µs for 900 payloads against 50 for a numpy table look-up)."""
    if not payloads:
        return None
    size = len(payloads[0])
    joined = b"".join(payloads)
    # all of one length: none longer than the first, and as many bytes as that many of it
    # (10 us for 1,300 payloads, against 23 for the set of their lengths)
    if len(joined) != size * len(payloads) or max(map(len, payloads)) != size:
        return None
    hexed = joined.hex().upper().encode("ascii")
    return np.frombuffer(hexed, dtype=np.uint8).reshape(len(payloads), 2 * size)


def _lines(stamps_m: np.ndarray, middle: bytes, hexed: np.ndarray) -> np.ndarray:
    """The candump lines ``(STAMP) CHANNEL ID#HEX`` + LF as the rows of one byte matrix
    (``middle`` is ``) CHANNEL ID#``): the constant columns from one template row."""
    n, sw = stamps_m.shape
    hw = hexed.shape[1]
    template = np.frombuffer(b"(" + b"0" * sw + middle + b"0" * hw + b"\n", dtype=np.uint8)
    out = np.empty((n, template.shape[0]), dtype=np.uint8)
    out[:] = template
    out[:, 1 : 1 + sw] = stamps_m
    start = 1 + sw + len(middle)
    out[:, start : start + hw] = hexed
    return out


def _csv_fields(outs: list[TickOutput], empty: object = None) -> TickColumns:
    """The CSV fields of a block of ticks from their outputs, as ``MonitorCore.tick_block``
    fills :class:`TickColumns` from the kernel."""
    c = TickColumns(empty)
    for o in outs:
        valid = bool(o.valid) and o.cvsi is not None
        c.add_float(float(o.speed))
        c.add_float(float(o.steering_wheel_angle))
        c.add_float(float(o.yaw_rate))
        c.add_float(float(o.lateral_accel))
        c.add_float(float(_NAN if o.vch2 is None else o.vch2))
        c.fields.append(int(o.cvsi) if valid and o.cvsi is not None else empty)
        c.fields.append(1 if valid else 0)
        c.add_float(float(o.sideslip_rate))
        c.fields.append(int(o.evidence))
    return c


_SMALL_RESPELL = (
    # orjson's positional 0.0000ddd (1e-5 <= |x| < 1e-4): the first digit, then a point
    *((b",0.0000%d" % d, b",%d." % d) for d in range(1, 10)),
    *((b",-0.0000%d" % d, b",-%d." % d) for d in range(1, 10)),
)


def _repr_spelling(values: list[float], dumps: Callable[[Any], bytes]) -> list[bytes]:
    """``repr`` of floats 0 < |x| < 1e-4 from orjson's shortest digits (``dumps``), ~20 ns a
    value against ~1 µs for ``repr`` (whose shortest-digit search is the slow part): orjson's
    positional ``0.0000ddd`` (1e-5 <= |x|) becomes ``d.dde-05``, its one-digit exponents
    (``1.5e-7``) two digits (``1.5e-07``); below 1e-9 the two already agree.  Done as a few
    replaces over all the values at once, each between commas."""
    exp = [v for v in values if -1e-5 < v < 1e-5]
    pos = [v for v in values if not -1e-5 < v < 1e-5]
    text_e = dumps(exp)[1:-1] + b","
    for d in b"6789":
        text_e = text_e.replace(b"e-%c," % d, b"e-0%c," % d)
    text_p = b"," + dumps(pos)[1:-1]
    for a, b in _SMALL_RESPELL:
        text_p = text_p.replace(a, b)
    text_p = (text_p.replace(b",", b"e-05,") + b"e-05").replace(b".e-05", b"e-05")
    spelled_e = text_e[:-1].split(b",") if exp else []
    spelled_p = text_p[5:].split(b",") if pos else []
    it_e, it_p = iter(spelled_e), iter(spelled_p)
    return [next(it_e) if -1e-5 < v < 1e-5 else next(it_p) for v in values]


def _csv_rows(log_us: np.ndarray, stamps_m: np.ndarray | None, columns: TickColumns) -> bytes:
    """The CSV rows of a block of ticks, byte for byte :meth:`ReplayOutputs.tick`'s (``repr``
    per float, NaN as an empty field), written by orjson in one call; ``columns.fields`` is
    used up (the stamps go into it).

    ``repr`` of a full-precision double costs 0.9-1 µs on this machine, so six a tick were
    5 µs (benchmarks/replay_throughput.py, ``csv us/tick``); orjson writes the same shortest
    round-trip digits at ~50 ns a float.  The two spellings agree wherever ``1e-4 <= |x|``
    (tests/test_replay.py checks random bit patterns over every exponent); the small ones are
    respelled (:func:`_repr_spelling`), ±inf comes as its ``repr`` string, whose quotes then
    go, as does the ``null`` of NaN and of a class that is not valid (no other field has
    either).  orjson puts a comma between every two fields of the flat list; the one place
    that must not have one, a row's end, is inside a fragment: each row's last field
    (``evidence``, one digit), the newline and the next row's stamp."""
    import orjson  # (only the CSV needs it: 5 ms of start-up)

    fields = columns.fields
    n = (len(fields) - 1) // 9
    if not n:
        return b""
    fragment = orjson.Fragment
    small = columns.small
    if small:
        tokens = _repr_spelling([fields[i] for i in small], orjson.dumps)
        for i, t in zip(small, tokens, strict=True):
            fields[i] = fragment(t)
    evidence = fields[9::9]
    if stamps_m is not None:
        # row j's evidence digit, a newline and row j + 1's stamp as one byte row, cut by one split
        w = stamps_m.shape[1]
        tail = np.empty((n, w + 3), dtype=np.uint8)
        tail[:, 0] = np.asarray(evidence, dtype=np.uint8) + _ZERO
        tail[:, 1] = ord("\n")
        tail[:-1, 2:-1] = stamps_m[1:]
        tail[-1, 1:-1] = _ZERO  # (cut off below)
        tail[:, -1] = 0
        ends = tail.tobytes().split(b"\0")
        ends.pop()
        ends[-1] = ends[-1][:1]
        fields[9::9] = map(fragment, ends)
        fields[0] = fragment(stamps_m[0].tobytes())
    else:
        stamps = [_stamp_text(t).encode("ascii") for t in log_us.tolist()]
        fields[9::9] = [fragment(b"%d\n%s" % (e, t)) for e, t in zip(evidence, [*stamps[1:], b""], strict=True)]
        fields[-1] = fragment(b"%d" % evidence[-1])
        fields[0] = fragment(stamps[0])
    text = orjson.dumps(fields)[1:-1]  # stamp,f,...,e\nstamp,...,e
    if b"null" in text:
        text = text.replace(b"null", b"")
    if b'"' in text:
        text = text.replace(b'"', b"")
    return text + b"\n"


class ReplayOutputs:
    """The -o candump log (status frames, optionally merged with the input) and the CSV."""

    diag: DiagOutput | None = None  # the core's CVSI_Diag source (set by the replay): its frames go to -o too

    def __init__(self, log_path: str | None, csv_path: str | None, merge: bool, can_id: int, extended: bool) -> None:
        # one run's outputs commit together or not at all (cvsi_can.io.outputs)
        self.set = OutputSet()
        self.log: OutputFile | None = self.set.open(log_path) if log_path else None
        # (a CSV file is written as bytes: the block's rows are orjson's bytes, and decoding them
        # for a text file that encodes them again was two more copies of every row; standard
        # output stays text, in order with whatever else is printed there)
        self._csv_bytes = bool(csv_path) and csv_path != STDIO
        self.csv: OutputFile | None = self.set.open(csv_path, binary=self._csv_bytes) if csv_path else None
        self._empty: object = None  # the CSV's empty field for orjson (TickColumns.empty)
        if csv_path:
            import orjson  # (only the CSV needs it: 5 ms of start-up)

            self._empty = orjson.Fragment(b"")
        if self.csv is not None:
            self._csv_write(CSV_HEADER + "," + CSV_EXTRA + "\n")
        self.merge = merge and self.log is not None
        self.channel = "can0"
        self.ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
        # ``on_tick(log_us, out, payload)`` after each tick's outputs (cvsi_can.fleet)
        self.on_tick: Callable[[int, TickOutput, bytes], None] | None = None

    def csv_columns(self) -> TickColumns:
        """An empty :class:`TickColumns` for ``MonitorCore.tick_block`` to fill for this CSV."""
        return TickColumns(self._empty)

    def _csv_write(self, text: str) -> None:
        assert self.csv is not None
        self.csv.write(text.encode("ascii") if self._csv_bytes else text)

    def _line(self, stamp: str, ident: str, payload: bytes) -> str:
        return f"({stamp}) {self.channel} {ident}#{payload.hex().upper()}\n"

    def tick(self, log_us: int, out: TickOutput, payload: bytes) -> None:
        ts = _stamp_text(log_us)
        if self.log is not None:
            self.log.write(self._line(ts, self.ident, payload))
            if self.diag is not None:  # CVSI_Diag, at the tick the daemon sends it
                for _, p in self.diag.drain():
                    self.log.write(self._line(ts, self.diag.ident, p))
        if self.csv is not None:
            valid = bool(out.valid) and out.cvsi is not None
            cvsi = str(int(out.cvsi)) if valid and out.cvsi is not None else ""
            self._csv_write(
                f"{ts},{_fmt_float(out.speed)},{_fmt_float(out.steering_wheel_angle)},{_fmt_float(out.yaw_rate)},"
                f"{_fmt_float(out.lateral_accel)},{_fmt_float(out.vch2)},{cvsi},{int(valid)},"
                f"{_fmt_float(out.sideslip_rate)},{int(out.evidence)}\n"
            )
        if self.on_tick is not None:
            self.on_tick(log_us, out, payload)

    def ticks(
        self,
        log_us: np.ndarray,
        outs: list[TickOutput] | None,
        payloads: list[bytes],
        columns: TickColumns | None = None,
    ) -> None:
        """:meth:`tick` for a block of ticks, formatted per block (the same bytes).  The CSV
        takes ``columns`` (what ``MonitorCore.tick_block`` fills from the kernel: no
        :class:`TickOutput` per tick) or else ``outs``; ``outs`` may be None but for
        ``on_tick``."""
        if not payloads:
            return
        stamps_m = stamp_matrix(log_us)
        if self.log is not None:
            self.log.write(self._status_block(log_us, stamps_m, payloads))
        if self.csv is not None:
            if columns is None:
                assert outs is not None
                columns = _csv_fields(outs, self._empty)
            rows = _csv_rows(log_us, stamps_m, columns)
            self.csv.write(rows if self._csv_bytes else rows.decode("ascii"))
        if self.on_tick is not None:
            assert outs is not None
            on_tick = self.on_tick
            for t, out, payload in zip(log_us.tolist(), outs, payloads, strict=True):
                on_tick(t, out, payload)

    def _status_block(self, log_us: np.ndarray, stamps_m: np.ndarray | None, payloads: list[bytes]) -> str:
        """The block's status lines, each followed by the CVSI_Diag lines sent at its tick."""
        middle = f") {self.channel} {self.ident}#"
        hexed = _hex_matrix(payloads)
        sent = self.diag.drain() if self.diag is not None else []
        if stamps_m is None or hexed is None or not middle.isascii():
            stamps = _stamp_list(log_us, stamps_m)
            lines = [f"({t}{middle}{p.hex().upper()}\n" for t, p in zip(stamps, payloads, strict=True)]
            if sent:
                assert self.diag is not None
                for j, p in reversed(sent):  # (tick ordinal in the block, payload)
                    lines.insert(j + 1, self._line(stamps[j], self.diag.ident, p))
            return "".join(lines)
        n = len(payloads)
        status = _lines(stamps_m, middle.encode("ascii"), hexed)
        if not sent:
            return status.tobytes().decode("ascii")
        assert self.diag is not None
        at = np.fromiter((j for j, _ in sent), dtype=np.intp, count=len(sent))
        diag_middle = f") {self.channel} {self.diag.ident}#".encode("ascii")
        diag_hex = _hex_matrix([p for _, p in sent])
        if diag_hex is not None and bool((at[1:] >= at[:-1]).all()) and int(at[-1]) < n:
            diag = _lines(stamps_m[at], diag_middle, diag_hex)
            if diag.shape[1] == status.shape[1]:
                # one matrix: status line j after the diag lines of the ticks before it, diag
                # line i (of tick at[i]) after its tick's status line and the diag lines before it
                rows = np.empty((n + at.shape[0], status.shape[1]), dtype=np.uint8)
                rows[np.arange(n) + np.searchsorted(at, np.arange(n), "left")] = status
                rows[at + np.arange(1, at.shape[0] + 1)] = diag
                return rows.tobytes().decode("ascii")
        text = status.tobytes().decode("ascii")
        width, stamp_width = status.shape[1], stamps_m.shape[1]
        pieces: list[str] = []
        done = 0
        for j, p in sent:
            end = (j + 1) * width
            pieces.append(text[done:end])
            pieces.append(self._line(text[j * width + 1 : j * width + 1 + stamp_width], self.diag.ident, p))
            done = end
        pieces.append(text[done:])
        return "".join(pieces)

    def input_text(self, text: str) -> None:
        """Input lines (merge), each ending in a newline."""
        if self.merge and self.log is not None:
            self.log.write(text)

    def commit(self) -> list[str]:
        return [("<stdout>" if p == STDIO else p) for p in self.set.commit()]

    def abort(self) -> None:
        self.set.abort()
