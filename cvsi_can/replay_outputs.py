"""What a replay writes: the ``-o`` candump log (the monitor's frames, optionally merged with
the input lines) and the ``--csv`` table of ticks (docs/replay.md).

Two writers, the same bytes (tests/test_replay.py): :meth:`ReplayOutputs.tick`, one tick at
a time (the per-frame replay), and :meth:`ReplayOutputs.ticks`, a block of ticks at once
(the vectorized replay).  The block writer builds the status lines of a whole block as one
ASCII byte matrix — the tick stamps' digits by integer division, the payloads' hex in one
``bytes.hex`` call — since they are fixed-width whenever the block's second counts have one number of
digits (always, but across a power of ten); the CSV rows are one %-format each (``repr`` per
float, in C).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .io.diag import DiagOutput
from .io.outputs import STDIO, OutputFile, OutputSet
from .types import Cvsi, TickOutput

__all__ = ["CSV_EXTRA", "CSV_HEADER", "ReplayOutputs"]

CSV_HEADER = "time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid"
# appended after the contract's columns: the kinematic sideslip rate β̇ (rad/s, empty when
# unavailable) and the kinematic evidence (types.Evidence: 0 unavailable, 1 none, 2 confirms,
# 3 strong, 4 yaw sensor contradicted)
CSV_EXTRA = "sideslip_rate,evidence"

_NAN = math.nan
_CVSI_TEXT = {int(c): str(int(c)) for c in Cvsi}
_CSV_ROW = "%s,%r,%r,%r,%r,%r,%s,%s,%r,%s\n"  # the float columns by repr (%r), as _fmt_float
_ZERO = ord("0")


def _fmt_float(x: float | None) -> str:
    if x is None or math.isnan(x):
        return ""
    return repr(float(x))


def _stamp_text(log_us: int) -> str:
    sec, frac = divmod(log_us, 1_000_000)
    return f"{sec}.{frac:06d}"


def _digits(x: np.ndarray, width: int) -> np.ndarray:
    """(n, width) ASCII decimal digits of the non-negative integers ``x``, zero-padded."""
    out = np.empty((x.shape[0], width), dtype=np.uint8)
    for k in range(width - 1, -1, -1):
        x, r = np.divmod(x, 10)
        out[:, k] = r
    out += _ZERO
    return out


def stamp_matrix(log_us: np.ndarray) -> np.ndarray | None:
    """``SECONDS.MICROSECONDS`` of each tick (as :func:`_stamp_text` writes it) as the rows of
    an ASCII byte matrix, or None where the rows would differ in width (seconds across a power
    of ten, or before the epoch)."""
    if not log_us.size:
        return None
    sec, frac = np.divmod(log_us, 1_000_000)
    lo, hi = int(sec.min()), int(sec.max())
    if lo < 0 or len(str(lo)) != len(str(hi)):
        return None
    dot = np.full((log_us.shape[0], 1), ord("."), dtype=np.uint8)
    return np.concatenate((_digits(sec, len(str(hi))), dot, _digits(frac, 6)), axis=1)


def _stamp_list(log_us: np.ndarray, stamps_m: np.ndarray | None) -> list[str]:
    """The stamps as strings: cut from the matrix where there is one."""
    if stamps_m is None:
        return [_stamp_text(t) for t in log_us.tolist()]
    w = stamps_m.shape[1]
    flat = stamps_m.tobytes().decode("ascii")
    return [flat[i : i + w] for i in range(0, len(flat), w)]


def _hex_matrix(payloads: list[bytes]) -> np.ndarray | None:
    """(n, 2 × length) upper-case hex of equal-length payloads, else None (the block's hex in
    one ``bytes.hex`` call: 31 µs for 900 payloads against 50 for a numpy table look-up)."""
    if len(set(map(len, payloads))) != 1:
        return None
    hexed = b"".join(payloads).hex().upper().encode("ascii")
    return np.frombuffer(hexed, dtype=np.uint8).reshape(len(payloads), 2 * len(payloads[0]))


def _column(n: int, text: bytes) -> np.ndarray:
    return np.broadcast_to(np.frombuffer(text, dtype=np.uint8), (n, len(text)))


def _csv_rows(stamps: list[str], outs: list[TickOutput]) -> str:
    """The CSV rows of a block of ticks (byte for byte :meth:`ReplayOutputs.tick`'s): the
    columns gathered per block, each row one %-format (``repr`` per float, in C), then every
    ``nan`` field emptied at once (a NaN's repr is ``nan``; no other field after a comma starts so).
    The ``repr`` of the six floats is most of the cost: ~0.45 µs each on this machine
    (benchmarks/replay_throughput.py, ``csv us/tick``)."""
    valid = [bool(o.valid) and o.cvsi is not None for o in outs]
    cvsi = [
        _CVSI_TEXT.get(int(o.cvsi), str(int(o.cvsi))) if v and o.cvsi is not None else ""
        for o, v in zip(outs, valid, strict=True)
    ]
    rows = zip(
        stamps,
        map(float, [o.speed for o in outs]),
        map(float, [o.steering_wheel_angle for o in outs]),
        map(float, [o.yaw_rate for o in outs]),
        map(float, [o.lateral_accel for o in outs]),
        map(float, [_NAN if o.vch2 is None else o.vch2 for o in outs]),
        cvsi,
        ["1" if v else "0" for v in valid],
        map(float, [o.sideslip_rate for o in outs]),
        [str(int(o.evidence)) for o in outs],
        strict=True,
    )
    return "".join([_CSV_ROW % row for row in rows]).replace(",nan", ",")


class ReplayOutputs:
    """The -o candump log (status frames, optionally merged with the input) and the CSV."""

    diag: DiagOutput | None = None  # the core's CVSI_Diag source (set by the replay): its frames go to -o too

    def __init__(self, log_path: str | None, csv_path: str | None, merge: bool, can_id: int, extended: bool) -> None:
        # one run's outputs commit together or not at all (cvsi_can.io.outputs)
        self.set = OutputSet()
        self.log: OutputFile | None = self.set.open(log_path) if log_path else None
        self.csv: OutputFile | None = self.set.open(csv_path) if csv_path else None
        if self.csv is not None:
            self.csv.write(CSV_HEADER + "," + CSV_EXTRA + "\n")
        self.merge = merge and self.log is not None
        self.channel = "can0"
        self.ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
        # ``on_tick(log_us, out, payload)`` after each tick's outputs (cvsi_can.fleet)
        self.on_tick: Callable[[int, TickOutput, bytes], None] | None = None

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
            self.csv.write(
                f"{ts},{_fmt_float(out.speed)},{_fmt_float(out.steering_wheel_angle)},{_fmt_float(out.yaw_rate)},"
                f"{_fmt_float(out.lateral_accel)},{_fmt_float(out.vch2)},{cvsi},{int(valid)},"
                f"{_fmt_float(out.sideslip_rate)},{int(out.evidence)}\n"
            )
        if self.on_tick is not None:
            self.on_tick(log_us, out, payload)

    @property
    def wants_outputs(self) -> bool:
        """:meth:`ticks` needs the ticks' :class:`TickOutput` (the CSV, ``on_tick``), not only
        their payloads (``MonitorCore.tick_block`` makes them only then)."""
        return self.csv is not None or self.on_tick is not None

    def ticks(self, log_us: np.ndarray, outs: list[TickOutput] | None, payloads: list[bytes]) -> None:
        """:meth:`tick` for a block of ticks, formatted per block (the same bytes); ``outs``
        may be None where not :attr:`wants_outputs`."""
        if not payloads:
            return
        stamps_m = stamp_matrix(log_us)
        if self.log is not None:
            self.log.write(self._status_block(log_us, stamps_m, payloads))
        if self.csv is not None:
            assert outs is not None
            self.csv.write(_csv_rows(_stamp_list(log_us, stamps_m), outs))
        if self.on_tick is not None:
            assert outs is not None
            on_tick = self.on_tick
            for t, out, payload in zip(log_us.tolist(), outs, payloads, strict=True):
                on_tick(t, out, payload)

    def _status_block(self, log_us: np.ndarray, stamps_m: np.ndarray | None, payloads: list[bytes]) -> str:
        """The block's status lines, each followed by the CVSI_Diag line sent at its tick."""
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
        matrix = np.concatenate(
            (_column(n, b"("), stamps_m, _column(n, middle.encode("ascii")), hexed, _column(n, b"\n")), axis=1
        )
        text = matrix.tobytes().decode("ascii")
        if not sent:
            return text
        assert self.diag is not None
        width, stamp_width = matrix.shape[1], stamps_m.shape[1]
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
