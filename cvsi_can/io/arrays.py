"""The vectorised decoder: N frames of one CAN ID decoded at once on numpy arrays (replay).

:func:`decode_arrays` (reached as :meth:`Decoder.decode_arrays <cvsi_can.io.dbc.Decoder.decode_arrays>`)
runs the very arithmetic of the scalar :meth:`~cvsi_can.io.dbc.Decoder.decode` — the same
codecs, invalid values, ranges, quality rule, counter and CRC checks of the decoder's plans —
on ``uint64`` words, and leaves the rejections, the counter history and the measured cycle
intervals exactly as N calls of ``decode`` would.  :func:`decode_words` is the same on the
payloads' little-endian words, and says which rows each quantity kept instead of copying
their timestamps (the replay's entry: its block parser hands it words).

It builds nothing the plans hold: the plans (built in ``io/dbc.py``, cached by
``io/plan.py``) are only read and advanced here, so a change in this file needs no cached
plan rebuilt.  What it derives from a plan (the single-signal quantities of a message as
columns of shifts, masks and bounds, decoded together as one (quantities, N) array; the CRC
split by linearity into four table look-ups per frame) is kept per decoder in
:data:`_DERIVED`.  Fewer, larger numpy calls: a message block of ~1,300 frames took ~60 of
them, now ~25 — the 66 message blocks of the 500 k-line mix log (default profile, CRC and
counter checked) 12.2 -> 5.4 ms, best of 15, one process; RAV4 0.044 µs a frame
(``python benchmarks/decode_speed.py``).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from .dbc import _EXT, CYCLE_WINDOW, _crc_plan

if TYPE_CHECKING:
    from .dbc import Decoder, _MessagePlan, _QuantityPlan

__all__ = ["decode_arrays", "decode_words"]

_U64_MAX = (1 << 64) - 1
_SH8 = np.uint64(8)
_PAIR_BASE = np.arange(4, dtype=np.intp)[:, None] * 65536  # the four pair tables, one after the other


@dataclass(frozen=True, eq=False)
class _Columns:
    """The single-signal quantities of a message (``_MessagePlan.simple``) as (k, 1) columns."""

    names: tuple[str, ...]
    index: dict[str, int]  # quantity -> its row
    big: tuple[bool, ...]  # which word each reads
    one_word: bool  # every one reads the same word
    shift: np.ndarray  # uint64
    mask: np.ndarray
    sign: np.ndarray
    lo: np.ndarray  # biased bounds: in range iff (b - lo) mod 2**64 <= span
    span: np.ndarray
    invalid: np.ndarray | None  # (k, m) invalid raw values, padded with mask + 1 (never a raw value)
    k: np.ndarray  # float64: SI = biased * k + c0, as decode() computes it
    c0: np.ndarray


@dataclass(frozen=True, eq=False)
class _Derived:
    plan: _MessagePlan  # what it was derived from
    columns: _Columns | None
    crc: tuple[np.uint8, np.ndarray] | None  # (constant, the four pair tables end to end)


# per decoder, per message plan (by ID key): what decode_words derives from the plan
_DERIVED: weakref.WeakKeyDictionary[Decoder, dict[int, _Derived]] = weakref.WeakKeyDictionary()


def _columns(plan: _MessagePlan) -> _Columns | None:
    """The plan's single-signal quantities as columns; None if there are none, or one the
    column arithmetic cannot take exactly (a 64-bit field, an empty range: the loop takes them)."""
    simple = plan.simple
    if not simple:
        return None
    for _q, _big, _shift, mask, _inv, sign, lo, hi, _k, _c0 in simple:
        if mask >= _U64_MAX or not 0 <= lo <= hi <= _U64_MAX or not 0 <= sign <= mask:
            return None
    width = max(len(e[4]) for e in simple)
    invalid = None
    if width:
        invalid = np.array([sorted(e[4]) + [e[3] + 1] * (width - len(e[4])) for e in simple], dtype=np.uint64).reshape(
            len(simple), width
        )

    def col(i: int, dtype: Any) -> np.ndarray:
        return np.array([e[i] for e in simple], dtype=dtype).reshape(-1, 1)

    names = tuple(e[0] for e in simple)
    bigs = tuple(bool(e[1]) for e in simple)
    return _Columns(
        names=names,
        index={q: i for i, q in enumerate(names)},
        big=bigs,
        one_word=len(set(bigs)) == 1,
        shift=col(2, np.uint64),
        mask=col(3, np.uint64),
        sign=col(5, np.uint64),
        lo=col(6, np.uint64),
        span=np.array([e[7] - e[6] for e in simple], dtype=np.uint64).reshape(-1, 1),
        invalid=invalid,
        k=col(8, np.float64),
        c0=col(9, np.float64),
    )


def _derived(dec: Decoder, key: int, plan: _MessagePlan) -> _Derived:
    per = _DERIVED.get(dec)
    if per is None:
        per = _DERIVED[dec] = {}
    got = per.get(key)
    if got is None or got.plan is not plan:
        crc = _crc_tables(plan.crc_data_id, min(8, plan.length) - 1) if plan.crc_data_id >= 0 else None
        got = per[key] = _Derived(plan, _columns(plan), crc)
    return got


@lru_cache(maxsize=16)
def _crc_tables(data_id: int, count: int) -> tuple[np.uint8, np.ndarray]:
    """``_crc_plan``'s constant and its four pair tables end to end (256 KB: once per process,
    not per decoder — a replay's fresh pages cost more than the look-ups in this VM)."""
    constant, tables = _crc_plan(data_id, count)
    joined = np.frombuffer(b"".join(tables), dtype=np.uint8)
    return np.uint8(constant), joined


def decode_arrays(
    dec: Decoder, arbitration_id: int, t: np.ndarray, p: np.ndarray, is_extended_id: bool, lengths: np.ndarray | None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:meth:`Decoder.decode_arrays <cvsi_can.io.dbc.Decoder.decode_arrays>` (the contract is there)."""
    key = arbitration_id | _EXT if is_extended_id else arbitration_id
    plan = dec._plans.get(key)
    if plan is None:
        return {}
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p, dtype=np.uint8)
    n, width = p.shape
    used = min(width, plan.length, 8)  # the bytes the codecs read: the message's (a longer payload is no frame of it)
    padded = np.zeros((n, 8), dtype=np.uint8)
    padded[:, :used] = p[:, :used]
    words = padded.view("<u8").reshape(n)
    dl: np.ndarray | int = width if lengths is None else np.asarray(lengths, dtype=np.int64)
    return {
        q: (t.copy() if rows is None else t[rows], values)
        for q, rows, values in _decode_words(dec, key, plan, t, words, dl)
    }


def decode_words(
    dec: Decoder,
    arbitration_id: int,
    t: np.ndarray,
    words: np.ndarray,
    is_extended_id: bool,
    lengths: np.ndarray | int,
) -> list[tuple[str, np.ndarray | None, np.ndarray]]:
    """:meth:`Decoder.decode_words <cvsi_can.io.dbc.Decoder.decode_words>` (the contract is there)."""
    key = arbitration_id | _EXT if is_extended_id else arbitration_id
    plan = dec._plans.get(key)
    if plan is None:
        return []
    return _decode_words(dec, key, plan, np.asarray(t, dtype=np.float64), words, lengths)


def _decode_words(
    dec: Decoder, key: int, plan: _MessagePlan, t: np.ndarray, words: np.ndarray, lengths: np.ndarray | int
) -> list[tuple[str, np.ndarray | None, np.ndarray]]:
    n = t.shape[0]
    if n:
        seen = plan.seen_last
        arrivals = t[-CYCLE_WINDOW - 1 :] if seen == -math.inf or n > CYCLE_WINDOW else np.concatenate(([seen], t))
        plan.intervals.extend((arrivals[1:] - arrivals[:-1]).tolist())  # (a deque of the last CYCLE_WINDOW)
        plan.seen_last = float(t[-1])
    derived = _derived(dec, key, plan)
    # ok: the frames that pass the message's checks; None while that is every frame
    ok: np.ndarray | None = None
    if isinstance(lengths, int):
        if lengths != plan.length:
            ok = np.zeros(n, dtype=bool)
            _count(dec, plan, "dlc", n)
    else:
        right = lengths == plan.length
        bad = n - int(np.count_nonzero(right))
        if bad:
            ok = right
            _count(dec, plan, "dlc", bad)
    if derived.crc is not None:
        good = _crc_good(derived.crc, words)
        if ok is None:
            bad = n - int(np.count_nonzero(good))
            if bad:
                ok = good
        else:
            bad = int(np.count_nonzero(ok)) - int(np.count_nonzero(ok & good))
            ok = ok & good
        _count(dec, plan, "crc", bad)
    if plan.length > 8:  # (as payload_words refused such a message's payloads before)
        raise ValueError(f"expected an (N, L<=8) uint8 array, got shape {(n, plan.length)}")
    big = None
    if plan.need_big:
        big = words.byteswap()
        if plan.length < 8:
            big >>= np.uint64(8 * (8 - plan.length))
    if plan.counter is not None:
        ok = _counter_words(dec, plan, t, big if plan.counter.big else words, ok)
    cols = derived.columns
    raw = bad_sna = bad_range = None
    clean = False  # every frame passed and no single-signal value is invalid or out of range
    if cols is not None:
        raw, bad_sna, bad_range = _column_checks(cols, words, big)
        clean = ok is None and not (bad_sna.any() if bad_sna is not None else False) and not bad_range.any()
        if clean:
            values = raw * cols.k
            values += cols.c0
    out: list[tuple[str, np.ndarray | None, np.ndarray]] = []
    for qp in plan.quantities:
        i = -1 if cols is None else cols.index.get(qp.quantity, -1)
        if i < 0:
            out.append(_general(dec, qp, words, big, np.ones(n, dtype=bool) if ok is None else ok))
            continue
        assert cols is not None and raw is not None and bad_range is not None
        if clean:
            out.append((qp.quantity, None, values[i]))
            continue
        # the rare block with a rejection: the counts per reason, as decode() counts them
        sna = bad_sna[i] if bad_sna is not None else np.zeros(n, dtype=bool)
        rng = bad_range[i] & ~sna
        for reason, bad_rows in (("sna", sna), ("range", rng)):
            cnt = int(np.count_nonzero(bad_rows if ok is None else ok & bad_rows))
            if cnt:
                dec.rejections[(qp.quantity, reason)] += cnt
        emit = ~(sna | rng)
        if ok is not None:
            emit &= ok
        out.append((qp.quantity, emit, raw[i][emit] * cols.k[i, 0] + cols.c0[i, 0]))
    return out


def _column_checks(
    cols: _Columns, little: np.ndarray, big: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(biased raw values (k, N), invalid (k, N) or None when no quantity has invalid values,
    out of range (k, N)) of the single-signal quantities."""
    if cols.one_word:
        w = big if cols.big[0] else little
        assert w is not None
        raw = np.right_shift(w, cols.shift)  # (1, N) against (k, 1): (k, N)
    else:
        assert big is not None
        raw = np.stack([big if b else little for b in cols.big])
        raw >>= cols.shift
    raw &= cols.mask
    bad_sna = None
    if cols.invalid is not None:
        bad_sna = raw == cols.invalid[:, :1]
        for j in range(1, cols.invalid.shape[1]):
            bad_sna |= raw == cols.invalid[:, j : j + 1]
    raw ^= cols.sign
    off = raw - cols.lo
    return raw, bad_sna, off > cols.span


def _crc_good(crc: tuple[np.uint8, np.ndarray], words: np.ndarray) -> np.ndarray:
    """Per frame: its CRC (byte 0) is that of docs/method.md §7 — a constant XOR one look-up per
    16-bit pair of bytes 1..8 (``io/dbc.py`` ``_crc_plan``); 0.5x the time of the byte-serial
    table walk (7 look-ups of a dependent register) on 1,300 frames."""
    constant, tables = crc
    n = words.shape[0]
    # (4, N): bytes (1,2), (3,4), (5,6), (7,8) of each frame
    pairs = (words >> _SH8).astype("<u8", copy=False).view("<u2").reshape(n, 4).T
    terms = tables.take(pairs + _PAIR_BASE)
    x = np.bitwise_xor.reduce(terms, axis=0)
    x ^= constant
    return x == words.view(np.uint8)[::8]


def _general(
    dec: Decoder, qp: _QuantityPlan, little: np.ndarray, big: np.ndarray | None, ok: np.ndarray
) -> tuple[str, np.ndarray, np.ndarray]:
    """A quantity summed from several signals, with a sign bit, multiplexed or with a quality
    signal (``Decoder._decode_general`` on arrays): (quantity, rows kept, their values)."""
    keep = ok.copy()
    n = keep.shape[0]
    if qp.mux is not None:
        mraw = qp.mux.codec.raw(big if qp.mux.big else little)
        keep &= np.isin(mraw, np.fromiter(qp.mux.values, dtype=np.uint64))
    bad_quality = _quality_arrays(dec, qp, big, little, keep)
    total = np.zeros(n, dtype=np.float64)
    bad_sna = np.zeros(n, dtype=bool)
    bad_range = np.zeros(n, dtype=bool)
    for part in qp.parts:
        c = part.codec
        raw = c.raw(big if part.big else little)
        s = c.is_invalid(raw) & ~bad_sna & ~bad_range
        bad_sna |= s
        bad_range |= ~c.in_range(raw) & ~bad_sna & ~bad_range
        total += c.physical(raw)
    if qp.sign_part is not None:
        sc = qp.sign_part.codec
        sraw = sc.raw(big if qp.sign_part.big else little)
        s = sc.is_invalid(sraw) & ~bad_sna & ~bad_range
        bad_sna |= s
        total = np.where(sraw == qp.sign_negative_raw, -total, total)
    values = total * qp.factor
    bad_fin = ~np.isfinite(values) & ~bad_sna & ~bad_range
    valued = keep & ~bad_quality  # a bad quality value is counted as that alone
    for reason, bad in (("sna", bad_sna), ("range", bad_range), ("decode", bad_fin)):
        cnt = int((valued & bad).sum())
        if cnt:
            dec.rejections[(qp.quantity, reason)] += cnt
    emit = (valued & ~(bad_sna | bad_range | bad_fin)) | (keep & bad_quality)
    values = np.where(bad_quality, np.nan, values)
    return qp.quantity, emit, values[emit]


def _quality_arrays(
    dec: Decoder, qp: _QuantityPlan, big: np.ndarray | None, little: np.ndarray, keep: np.ndarray
) -> np.ndarray:
    """Rows of ``keep`` whose quality signal says "not usable" (counted; :attr:`Decoder.quality_bad` as after them)."""
    if qp.quality is None:
        return np.zeros(keep.shape[0], dtype=bool)
    qraw = qp.quality.codec.raw(big if qp.quality.big else little)
    ok = np.isin(qraw, np.fromiter(qp.quality_ok, dtype=np.uint64, count=len(qp.quality_ok)))
    bad = keep & ~ok
    cnt = int(bad.sum())
    if cnt:
        dec.rejections[(qp.quantity, "quality")] += cnt
    rows = np.flatnonzero(keep)
    if rows.size:
        last = int(rows[-1])
        if bad[last]:
            dec.quality_bad[qp.quantity] = int(qraw[last])
        else:
            dec.quality_bad.pop(qp.quantity, None)
    return bad


def _count(dec: Decoder, plan: _MessagePlan, reason: str, count: int) -> None:
    if count:
        for name in plan.names:
            dec.rejections[(name, reason)] += count


def _counter_words(
    dec: Decoder, plan: _MessagePlan, t: np.ndarray, words: np.ndarray | None, ok: np.ndarray | None
) -> np.ndarray | None:
    """``ok`` less the frames whose alive counter did not advance as decode() demands (counted);
    the reference of frame k is the previous frame that passed DLC/CRC, as in decode()."""
    assert plan.counter is not None and words is not None
    c = plan.counter.codec
    if not t.shape[0]:
        return ok
    if ok is None:
        idx = None
        w, tt = words, t
    else:
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return ok
        w, tt = words[idx], t[idx]
    # the step from each frame's reference as (step - 1) mod 2**bits, in uint64: the frame
    # is wrong when the step is 0 or past max_counter_jump, i.e. when that is >= min(jump, mask)
    value = np.right_shift(w, np.uint64(c.shift))
    value &= np.uint64(c.mask)
    k = value.shape[0]
    d = np.empty(k, dtype=np.uint64)
    np.subtract(value[1:], value[:-1], out=d[1:])
    d[0] = (int(value[0]) - max(plan.last_counter, 0)) % (c.mask + 1)
    d += np.uint64(c.mask)
    d &= np.uint64(c.mask)
    jump = dec._max_jump
    wrong = d >= np.uint64(min(jump, c.mask)) if jump >= 1 else np.ones(k, dtype=bool)
    dt = np.empty(k, dtype=np.float64)
    np.subtract(tt[1:], tt[:-1], out=dt[1:])
    dt[0] = tt[0] - plan.last_time
    if not (dt.min() >= 0.0 and dt.max() <= plan.counter_gap):  # (frames in time order, no gap: all checked)
        wrong &= (dt >= 0.0) & (dt <= plan.counter_gap)
    if plan.last_counter < 0:
        wrong[0] = False  # the first frame has no reference
    plan.last_counter = int(value[-1])
    plan.last_time = float(tt[-1])
    cnt = int(np.count_nonzero(wrong))
    if not cnt:
        return ok
    _count(dec, plan, "counter", cnt)
    out = np.ones(t.shape[0], dtype=bool) if ok is None else ok.copy()
    out[wrong if idx is None else idx[wrong]] = False
    return out
