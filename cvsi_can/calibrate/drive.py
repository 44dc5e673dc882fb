"""One drive as evenly sampled SI signals: what every calibration check works on.

The shell side of ``cvsi-can calibrate``: a log (candump text through the vectorized reader,
ASC/BLF/TRC/CSV/MF4 through :mod:`cvsi_can.io.logs`) or a list of frames (the simulator's)
goes through the profile's :class:`~cvsi_can.io.dbc.Decoder` — so every sign, unit and
scale of the profile is applied exactly as the monitor applies it — and each quantity is
averaged into bins of ``1 / GRID_RATE`` s.  Averaging (not sampling) keeps the sensor noise
of a 100 Hz signal from aliasing into the 1 s windows the fits use.

A bin without a sample is interpolated across gaps up to :data:`MAX_HOLE` s and NaN beyond;
a pause in the log longer than :data:`MAX_PAUSE` s is shortened to it (a night between two
logger files must not become millions of empty bins).
"""

from __future__ import annotations

import collections
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..config import Config
from ..io.candump import F_ERR, F_EXT, F_RTR, LogError, display_name, iter_chunks
from ..io.dbc import Decoder
from ..io.logs import foreign_frames
from ..params import QUANTITIES

__all__ = ["GRID_RATE", "MAX_HOLE", "MAX_PAUSE", "DriveSignals", "read_drive", "signals_from_frames"]

FloatArray = npt.NDArray[np.float64]

GRID_RATE = 50.0  # Hz: bins of 20 ms, finer than any dynamics the fits use
MAX_HOLE = 0.2  # s: a longer stretch without a sample is unknown, not interpolated
MAX_PAUSE = 1.0  # s: longer pauses in the log are shortened to this


@dataclass(frozen=True)
class DriveSignals:
    """A drive on a uniform grid (``t`` in s from its first frame), SI, the profile's signs.

    A quantity the profile does not have, or a bin where it is unknown, is NaN.
    """

    name: str
    t: FloatArray
    steering_wheel_angle: FloatArray
    wheel_speed_fl: FloatArray
    wheel_speed_fr: FloatArray
    wheel_speed_rl: FloatArray
    wheel_speed_rr: FloatArray
    yaw_rate: FloatArray
    lateral_accel: FloatArray
    samples: dict[str, int] = field(default_factory=dict)  # decoded samples per quantity
    rejections: dict[str, int] = field(default_factory=dict)  # "quantity/reason" -> count

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) + 1.0 / GRID_RATE if self.t.size else 0.0

    def has(self, quantity: str) -> bool:
        return self.samples.get(quantity, 0) > 0


def _pause_map(times: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(start of each long pause, the time removed there), on the sorted union of sample times."""
    if times.size < 2:
        return np.empty(0), np.empty(0)
    steps = np.diff(times)
    long = np.flatnonzero(steps > MAX_PAUSE)
    return times[long + 1], steps[long] - MAX_PAUSE


def _shorten(t: FloatArray, starts: FloatArray, removed: FloatArray) -> FloatArray:
    if starts.size == 0:
        return t
    cum = np.concatenate(([0.0], np.cumsum(removed)))
    return t - cum[np.searchsorted(starts, t, side="right")]


def _bin_means(t: FloatArray, x: FloatArray, n_bins: int) -> FloatArray:
    """Mean of the samples in each bin; bins without one interpolated up to MAX_HOLE, else NaN."""
    out = np.full(n_bins, np.nan)
    if t.size == 0:
        return out
    k = np.clip(np.floor(t * GRID_RATE).astype(np.int64), 0, n_bins - 1)
    cnt = np.bincount(k, minlength=n_bins)
    tot = np.bincount(k, weights=x, minlength=n_bins)
    have = cnt > 0
    out[have] = tot[have] / cnt[have]
    idx = np.flatnonzero(have)
    if idx.size < 2:
        return out
    missing = np.flatnonzero(~have)
    missing = missing[(missing > idx[0]) & (missing < idx[-1])]
    if missing.size:
        right = idx[np.searchsorted(idx, missing)]
        left = idx[np.searchsorted(idx, missing) - 1]
        short = (right - left) / GRID_RATE <= MAX_HOLE
        m = missing[short]
        out[m] = np.interp(m, idx, out[idx])
    return out


def _assemble(
    name: str, series: dict[str, tuple[list[FloatArray], list[FloatArray]]], decoder: Decoder
) -> DriveSignals:
    joined = {
        q: (np.concatenate(ts) if ts else np.empty(0), np.concatenate(xs) if xs else np.empty(0))
        for q, (ts, xs) in series.items()
    }
    rej = {f"{q}/{why}": int(n) for (q, why), n in sorted(decoder.rejections.items())}
    samples = {q: int(joined[q][0].size) if q in joined else 0 for q in QUANTITIES}
    every = [tt for tt, _ in joined.values() if tt.size]
    if not every:
        e = np.empty(0)
        return DriveSignals(name, e, e, e, e, e, e, e, e, samples=samples, rejections=rej)
    union = np.unique(np.concatenate(every))
    starts, removed = _pause_map(union)
    t0 = float(union[0])
    span = float(_shorten(union[-1:], starts, removed)[0]) - t0
    n_bins = math.floor(span * GRID_RATE) + 1
    grids: dict[str, FloatArray] = {}
    for q in QUANTITIES:
        if q in joined and joined[q][0].size:
            tt, xx = joined[q]
            order = np.argsort(tt, kind="stable")
            grids[q] = _bin_means(_shorten(tt[order], starts, removed) - t0, xx[order], n_bins)
        else:
            grids[q] = np.full(n_bins, np.nan)
    t = np.arange(n_bins) / GRID_RATE
    g = grids
    return DriveSignals(
        name,
        t,
        g["steering_wheel_angle"],
        g["wheel_speed_fl"],
        g["wheel_speed_fr"],
        g["wheel_speed_rl"],
        g["wheel_speed_rr"],
        g["yaw_rate"],
        g["lateral_accel"],
        samples=samples,
        rejections=rej,
    )


def signals_from_frames(
    frames: Iterable[tuple[float, int, bytes, bool]], config: Config, name: str = "frames"
) -> DriveSignals:
    """A drive from ``(timestamp, arbitration_id, data, is_extended_id)`` tuples (e.g. the simulator's frames)."""
    decoder = Decoder(config)
    ts_l: dict[str, list[float]] = collections.defaultdict(list)
    xs_l: dict[str, list[float]] = collections.defaultdict(list)
    for ts, can_id, data, ext in frames:
        for s in decoder.decode(ts, can_id, data, ext):
            ts_l[s.quantity].append(s.timestamp)
            xs_l[s.quantity].append(s.value)
    series = {q: ([np.asarray(ts_l[q])], [np.asarray(xs_l[q])]) for q in ts_l}
    return _assemble(name, series, decoder)


def read_drive(path: str | os.PathLike[str], config: Config) -> DriveSignals:
    """Decode one log file; raises :class:`~cvsi_can.io.candump.LogError` naming the file (and line)."""
    from ..replay import is_candump

    name = os.fspath(path)
    decoder = Decoder(config)
    series: dict[str, tuple[list[FloatArray], list[FloatArray]]] = collections.defaultdict(lambda: ([], []))
    if os.path.isdir(name):
        raise LogError(name, "is a directory; expected a log file")
    if is_candump(name):
        ids = np.array(sorted(decoder.frame_ids), dtype=np.uint32)
        for ch in iter_chunks(name):
            if len(ch) == 0:
                continue
            usable = (ch.flags & (F_ERR | F_RTR)) == 0
            for can_id in np.unique(ch.can_id[usable & np.isin(ch.can_id, ids)]):
                for ext in (False, True):
                    rows = usable & (ch.can_id == can_id) & (((ch.flags & F_EXT) != 0) == ext)
                    if not rows.any():
                        continue
                    got = decoder.decode_arrays(
                        int(can_id), ch.ts_us[rows] / 1e6, ch.payload_rows(rows), ext, lengths=ch.length[rows]
                    )
                    for q, (tt, xx) in got.items():
                        series[q][0].append(tt)
                        series[q][1].append(xx)
    else:
        ts_l: dict[str, list[float]] = collections.defaultdict(list)
        xs_l: dict[str, list[float]] = collections.defaultdict(list)
        for _, fr in foreign_frames(name):
            if fr.is_error_frame or fr.is_remote_frame:
                continue
            for s in decoder.decode(fr.timestamp, fr.arbitration_id, fr.data, fr.is_extended_id):
                ts_l[s.quantity].append(s.timestamp)
                xs_l[s.quantity].append(s.value)
        for q in ts_l:
            series[q] = ([np.asarray(ts_l[q])], [np.asarray(xs_l[q])])
    return _assemble(display_name(name), dict(series), decoder)


def read_drives(paths: Sequence[str], config: Config) -> list[DriveSignals]:
    return [read_drive(p, config) for p in paths]
