"""The vectorised decoder: N frames of one CAN ID decoded at once on numpy arrays (replay).

:func:`decode_arrays` (reached as :meth:`Decoder.decode_arrays <cvsi_can.io.dbc.Decoder.decode_arrays>`)
runs the very arithmetic of the scalar :meth:`~cvsi_can.io.dbc.Decoder.decode` — the same
codecs, invalid values, ranges, quality rule, counter and CRC checks of the decoder's plans —
on ``uint64`` words, and leaves the rejections, the counter history and the measured cycle
intervals exactly as N calls of ``decode`` would.  It builds nothing: the plans (built in
``io/dbc.py``, cached by ``io/plan.py``) are only read and advanced here, so a change in this
file needs no cached plan rebuilt.  0.09 µs per frame on the RAV4 recording
(``python benchmarks/decode_speed.py``), about 50x faster than cantools ``decode_message``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..crc import TABLE as _CRC_TABLE
from .dbc import _EXT, CYCLE_WINDOW, payload_words

if TYPE_CHECKING:
    from .dbc import Decoder, _MessagePlan, _QuantityPlan

__all__ = ["decode_arrays"]


def decode_arrays(
    dec: Decoder, arbitration_id: int, t: np.ndarray, p: np.ndarray, is_extended_id: bool, lengths: np.ndarray | None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:meth:`Decoder.decode_arrays <cvsi_can.io.dbc.Decoder.decode_arrays>` (the contract is there)."""
    plan = dec._plans.get(arbitration_id | _EXT if is_extended_id else arbitration_id)
    if plan is None:
        return {}
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p, dtype=np.uint8)
    n = t.shape[0]
    if n:
        arrivals = t if plan.seen_last == -math.inf else np.concatenate(([plan.seen_last], t))
        plan.intervals.extend(np.diff(arrivals)[-CYCLE_WINDOW:].tolist())
        plan.seen_last = float(t[-1])
    dl = np.full(n, p.shape[1], dtype=np.int64) if lengths is None else np.asarray(lengths, dtype=np.int64)
    if p.shape[1] < plan.length:
        pad = np.zeros((n, plan.length), dtype=np.uint8)
        pad[:, : p.shape[1]] = p
        p = pad
    p = p[:, : plan.length]
    ok = dl == plan.length
    _count(dec, plan, "dlc", int(n - ok.sum()))
    if plan.crc_data_id >= 0:
        table = np.asarray(_CRC_TABLE, dtype=np.uint8)
        crc = np.full(n, table[0xFF ^ (plan.crc_data_id & 0xFF)], dtype=np.uint8)
        crc = table[crc ^ np.uint8(plan.crc_data_id >> 8)]
        for j in range(1, min(8, plan.length)):
            crc = table[crc ^ p[:, j]]
        good = (crc ^ np.uint8(0xFF)) == p[:, 0]
        _count(dec, plan, "crc", int((ok & ~good).sum()))
        ok &= good
    little = payload_words(p, "little")
    big = payload_words(p, "big")
    if plan.counter is not None:
        ok = _counter_arrays(dec, plan, t, big if plan.counter.big else little, ok)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    simple = {entry[0]: entry for entry in plan.simple}
    for qp in plan.quantities:
        keep = ok.copy()
        entry = simple.get(qp.quantity)
        if entry is not None:
            # the very float operations of decode(), so replay and daemon agree to the bit
            _q, word_is_big, shift, mask, invalid, sign_bit, lo, hi, k, c0 = entry
            raw = ((big if word_is_big else little) >> shift) & mask
            bad_sna = np.zeros(n, dtype=bool)
            for v in invalid:
                bad_sna |= raw == v
            b = raw ^ sign_bit
            bad_range = ~bad_sna & ((b < lo) | (b > hi))
            for reason, bad in (("sna", bad_sna), ("range", bad_range)):
                cnt = int((keep & bad).sum())
                if cnt:
                    dec.rejections[(qp.quantity, reason)] += cnt
            keep &= ~(bad_sna | bad_range)
            out[qp.quantity] = (t[keep], b[keep] * k + c0)
            continue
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
        out[qp.quantity] = (t[emit], values[emit])
    return out


def _quality_arrays(
    dec: Decoder, qp: _QuantityPlan, big: np.ndarray, little: np.ndarray, keep: np.ndarray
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


def _counter_arrays(dec: Decoder, plan: _MessagePlan, t: np.ndarray, words: np.ndarray, ok: np.ndarray) -> np.ndarray:
    assert plan.counter is not None
    c = plan.counter.codec
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return ok
    value = c.raw(words[idx]).astype(np.int64)
    tt = t[idx]
    # the reference of frame k is the previous frame that passed DLC/CRC, as in decode()
    prev_val = np.concatenate(([plan.last_counter], value[:-1]))
    prev_t = np.concatenate(([plan.last_time], tt[:-1]))
    dt = tt - prev_t
    checked = (prev_val >= 0) & (dt >= 0.0) & (dt <= plan.counter_gap)
    step = (value - prev_val) & c.mask
    wrong = checked & ((step < 1) | (step > dec._max_jump))
    _count(dec, plan, "counter", int(wrong.sum()))
    out = ok.copy()
    out[idx[wrong]] = False
    plan.last_counter = int(value[-1])
    plan.last_time = float(tt[-1])
    return out
