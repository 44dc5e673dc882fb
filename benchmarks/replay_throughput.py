"""Replay throughput against the obvious baseline, and memory against log length.

Generates (in a temp dir) a candump log of N frames on the default bus (dbc/cvsi.dbc) of
which 10 % are the profile's inputs at their DBC rates (SteeringWheel and ESP_Sensors at
100 Hz, WheelSpeeds at 50 Hz, a gentle slalom with valid CRCs and alive counters); the
other 90 % are unrelated 8-byte frames on 40 other IDs at random instants (about 2,250
frames/s: a busy 500 kbit/s bus).  Then, side by side on that same file:

1. **baseline**: python-can ``can.LogReader`` + cantools ``decode_message`` on every
   relevant frame (no monitor at all);
2. **input stage**: the vectorized reader + ``Decoder.decode_arrays`` (the work the baseline
   does: read, find, decode);
3. **full replay**: ``cvsi-can replay -o OUT.log`` (the same plus one MonitorCore tick per
   10 ms and the output log); the time inside ``MonitorCore.tick`` is reported separately;
4. memory: peak RSS of a replay subprocess on 1 M and 20 M lines (the child's ``VmHWM``),
   at ``loop.rate`` = 10 Hz so that the core's per-tick cost does not make the 20 M run long.

    python benchmarks/replay_throughput.py                 # 2 M frames, memory at 1 M and 20 M
    python benchmarks/replay_throughput.py --frames 500000 --memory 1000000,4000000

Rates are frames (lines) per CPU second of the benchmark process (``time.process_time``: on a
shared machine other jobs inflate wall time, not CPU time); wall times are shown too.  The
ratios are measured in one run.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cvsi_can.config import load_config  # noqa: E402
from cvsi_can.crc import TABLE  # noqa: E402

DBC = ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"
SWA_ID, ESP_ID, WHEEL_ID = 0xC2, 0x130, 0x1A0
RELEVANT_RATE = 250.0  # frames/s of the three input messages
I_ST, L, VCH2 = 13.5, 2.73, 624.96
_HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
_CRC = np.asarray(TABLE, dtype=np.uint8)
LINE = 46  # "(1700000000.000000) can0 123#0011223344556677\n"


def _crc(payload: np.ndarray, data_id: int) -> np.ndarray:
    crc = np.full(payload.shape[0], _CRC[0xFF ^ (data_id & 0xFF)], dtype=np.uint8)
    crc = _CRC[crc ^ np.uint8(data_id >> 8)]
    for j in range(1, 8):
        crc = _CRC[crc ^ payload[:, j]]
    return crc ^ np.uint8(0xFF)


def _le16(payload: np.ndarray, byte: int, raw: np.ndarray) -> None:
    r = raw.astype(np.int64) & 0xFFFF
    payload[:, byte] = r & 0xFF
    payload[:, byte + 1] = r >> 8


def _input_frames(k0: int, k1: int, t0_us: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The three input messages for 10 ms slots k0..k1-1 (little-endian layout of cvsi.dbc)."""
    k = np.arange(k0, k1, dtype=np.int64)
    t = k * 0.01
    v = 20.0 + 5.0 * np.sin(2 * math.pi * t / 60.0)
    delta = 0.3 * np.sin(2 * math.pi * t / 8.0)  # rad at the steering wheel, a slow slalom
    yaw = (v / (I_ST * L)) / (1.0 + v * v / VCH2) * delta + rng.normal(0, 0.002, k.size)
    ay = v * yaw
    out_t, out_id, out_pl = [], [], []
    swa = np.zeros((k.size, 8), np.uint8)
    swa[:, 1] = (k & 0xF).astype(np.uint8)
    _le16(swa, 2, np.round(np.degrees(delta) / 0.1))
    swa[:, 0] = _crc(swa, SWA_ID)
    out_t.append(t0_us + k * 10_000 + 1100)
    out_id.append(np.full(k.size, SWA_ID))
    out_pl.append(swa)
    esp = np.zeros((k.size, 8), np.uint8)
    esp[:, 1] = (k & 0xF).astype(np.uint8)
    _le16(esp, 2, np.round(np.degrees(yaw) / 0.01))
    _le16(esp, 4, np.round(ay / 0.001))
    esp[:, 0] = _crc(esp, ESP_ID)
    out_t.append(t0_us + k * 10_000 + 2300)
    out_id.append(np.full(k.size, ESP_ID))
    out_pl.append(esp)
    even = k[k % 2 == 0]
    ve = v[k % 2 == 0]
    raw = np.round(ve * 3.6 / 0.05).astype(np.uint64) & np.uint64(0x1FFF)
    word = np.zeros(even.size, np.uint64)
    word |= ((even // 2) & 0xF).astype(np.uint64) << np.uint64(8)
    for shift in (12, 25, 38, 51):
        word |= raw << np.uint64(shift)
    wheel = word.view(np.uint8).reshape(-1, 8).copy()
    wheel[:, 0] = _crc(wheel, WHEEL_ID)
    out_t.append(t0_us + even * 10_000 + 4700)
    out_id.append(np.full(even.size, WHEEL_ID))
    out_pl.append(wheel)
    return np.concatenate(out_t), np.concatenate(out_id), np.concatenate(out_pl)


def _format(ts_us: np.ndarray, ids: np.ndarray, payload: np.ndarray) -> bytes:
    n = ts_us.size
    m = np.empty((n, LINE), np.uint8)
    sec, us = np.divmod(ts_us, 1_000_000)
    m[:, 0] = ord("(")
    for j in range(10):
        m[:, 1 + j] = 48 + (sec // 10 ** (9 - j)) % 10
    m[:, 11] = ord(".")
    for j in range(6):
        m[:, 12 + j] = 48 + (us // 10 ** (5 - j)) % 10
    m[:, 18:25] = np.frombuffer(b") can0 ", np.uint8)
    for j in range(3):
        m[:, 25 + j] = _HEX[(ids >> (4 * (2 - j))) & 0xF]
    m[:, 28] = ord("#")
    m[:, 29:45:2] = _HEX[payload >> 4]
    m[:, 30:46:2] = _HEX[payload & 0xF]
    m[:, 45] = ord("\n")
    return m.tobytes()


def generate(path: Path, frames: int, relevant_share: float = 0.10, seed: int = 1) -> float:
    """Write the benchmark log; returns its duration in s.  Bounded memory (1 M frames at a time)."""
    rng = np.random.default_rng(seed)
    t0_us = 1_700_000_000_000_000
    slots = round(frames * relevant_share / RELEVANT_RATE * 100)  # 10 ms slots
    pool = np.array([i for i in range(0x080, 0x7F0, 0x2B) if i not in (SWA_ID, ESP_ID, WHEEL_ID, 0x3E0)][:40])
    per_slot_other = frames / slots - 2.5
    block = max(1, int(1_000_000 / (per_slot_other + 2.5)))
    written = 0
    with path.open("wb") as fh:
        for k0 in range(0, slots, block):
            k1 = min(slots, k0 + block)
            t_in, id_in, pl_in = _input_frames(k0, k1, t0_us, rng)
            target = round(frames * (k1 / slots)) - written - t_in.size
            n_other = max(0, target)
            t_other = t0_us + k0 * 10_000 + np.sort(rng.integers(0, (k1 - k0) * 10_000, n_other))
            id_other = rng.choice(pool, n_other)
            pl_other = rng.integers(0, 256, (n_other, 8), dtype=np.uint8)
            ts = np.concatenate((t_in, t_other))
            ids = np.concatenate((id_in, id_other))
            pl = np.concatenate((pl_in, pl_other))
            order = np.argsort(ts, kind="stable")
            fh.write(_format(ts[order], ids[order], pl[order]))
            written += ts.size
    return slots / 100.0


def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    """(wall, CPU) seconds since ``start``; the CPU time is what other jobs on the machine do not inflate."""
    return time.perf_counter() - start[0], time.process_time() - start[1]


def baseline(path: Path) -> tuple[int, int, tuple[float, float]]:
    import can
    import cantools

    db: Any = cantools.database.load_file(str(DBC))
    ids = {SWA_ID, ESP_ID, WHEEL_ID}
    n = rel = 0
    start = _now()
    for msg in can.LogReader(str(path)):
        n += 1
        if msg.arbitration_id in ids:
            db.decode_message(msg.arbitration_id, msg.data)
            rel += 1
    return n, rel, _since(start)


def input_stage(path: Path) -> tuple[int, int, tuple[float, float]]:
    """The vectorized reader + decode_arrays: the baseline's work (read, select, decode)."""
    from cvsi_can.io.candump import F_ERR, F_EXT, F_RTR, iter_chunks
    from cvsi_can.io.dbc import Decoder
    from cvsi_can.replay import Timeline

    dec = Decoder(load_config(None, "default"))
    keys = np.array(sorted(f["can_id"] | (1 << 32 if f["extended"] else 0) for f in dec.can_filters()), np.int64)
    tl = Timeline(2_000_000)
    n = samples = 0
    start = _now()
    for ch in iter_chunks(path):
        eff, _ = tl.map_array(ch.ts_us)
        n += len(ch)
        key = ch.can_id.astype(np.int64) | ((ch.flags & F_EXT).astype(np.int64) << 32)
        rel = np.flatnonzero(np.isin(key, keys) & ((ch.flags & (F_ERR | F_RTR)) == 0))
        for k in np.unique(key[rel]).tolist():
            rows = rel[key[rel] == k]
            res = dec.decode_arrays(k & 0xFFFFFFFF, eff[rows] / 1e6, ch.payload[rows], bool(k >> 32), ch.length[rows])
            samples += sum(v[0].size for v in res.values())
    return n, samples, _since(start)


class _TimedCore:
    """MonitorCore with the CPU time inside ``tick`` summed (delegation: the compiled
    MonitorCore is a native class, which can be neither patched nor subclassed)."""

    spent = 0.0
    ticks = 0

    def __init__(self, config: Any) -> None:
        from cvsi_can.core import MonitorCore

        self._core = MonitorCore(config)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)

    def tick(self, now: float) -> Any:
        t = time.process_time()
        r = self._core.tick(now)
        _TimedCore.spent += time.process_time() - t
        _TimedCore.ticks += 1
        return r


def full_replay(path: Path, out: Path, timed: bool) -> tuple[object, tuple[float, float], float, int]:
    """The replay as ``cvsi-can replay`` runs it; ``timed`` also sums the time inside the core's tick
    (which costs the two clock reads per tick it measures, so the untimed run gives the rate)."""
    from cvsi_can import replay

    _TimedCore.spent, _TimedCore.ticks = 0.0, 0
    orig = replay.MonitorCore
    if timed:
        replay.MonitorCore = _TimedCore  # type: ignore[misc,assignment]
    start = _now()
    try:
        s = replay.replay_file(path, load_config(None, "default"), log_out=out)
    finally:
        replay.MonitorCore = orig  # type: ignore[misc]
    return s, _since(start), _TimedCore.spent, _TimedCore.ticks


_CHILD = """
import sys, time, dataclasses
from cvsi_can.config import load_config
from cvsi_can.replay import replay_file
cfg = load_config(None, "default")
cfg = cfg.replace(loop=dataclasses.replace(cfg.loop, rate=10.0))
t = time.perf_counter()
s = replay_file(sys.argv[1], cfg, log_out=sys.argv[2])
# VmHWM is this process's own peak (ru_maxrss would include the parent's RSS at fork: Linux folds
# the pre-exec high-water mark into it)
hwm = next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:"))
print(s.frames, s.ticks, time.perf_counter() - t, hwm)
"""


def _core_kind() -> str:
    from cvsi_can import core

    return "compiled (mypyc)" if not core.__file__.endswith(".py") else "pure Python"


def memory(path: Path, out: Path) -> tuple[int, int, float, int]:
    r = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path), str(out)], capture_output=True, text=True, check=True, cwd=ROOT
    )
    frames, ticks, secs, rss_kb = r.stdout.split()
    return int(frames), int(ticks), float(secs), int(rss_kb)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2_000_000)
    ap.add_argument("--memory", default="1000000,20000000", help="comma-separated line counts ('' = skip)")
    ap.add_argument("--keep", metavar="DIR", help="generate into DIR and keep the files")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="cvsi-replay-bench-") if not args.keep else None
    work = Path(args.keep) if args.keep else Path(tmp.name)  # type: ignore[union-attr]
    work.mkdir(parents=True, exist_ok=True)
    try:
        log = work / "bench.log"
        t = time.perf_counter()
        dur = generate(log, args.frames)
        print(
            f"log: {args.frames:,} frames, {log.stat().st_size / 1e6:.0f} MB, {dur:.0f} s of driving, 10 % inputs"
            f" (generated in {time.perf_counter() - t:.1f} s)"
        )
        n, rel, (wb, tb) = baseline(log)
        print("rates are per CPU second of this process (wall-clock seconds in brackets)")
        print(
            f"baseline  python-can LogReader + cantools decode_message: {n / tb:>12,.0f} frames/s"
            f"  ({tb:.2f} s [{wb:.2f}], {rel:,} decoded)"
        )
        n2, samples, (wi, ti) = input_stage(log)
        assert n2 == n
        print(
            f"input     vectorized reader + decode_arrays:            {n / ti:>12,.0f} frames/s"
            f"  ({ti:.2f} s [{wi:.2f}], {samples:,} samples)"
        )
        s, (wr, tr), _, _ = full_replay(log, work / "out.log", timed=False)
        assert s.frames == n and not s.rejections, s.format()  # type: ignore[attr-defined]
        _, (_, tr_timed), t_core, ticks = full_replay(log, work / "out.log", timed=True)
        print(
            f"replay    cvsi-can replay -o OUT.log (vectorized):      {n / tr:>12,.0f} frames/s"
            f"  ({tr:.2f} s [{wr:.2f}], {ticks:,} ticks; the core {_core_kind()})"
        )
        print(
            f"          of which MonitorCore.tick (a second, timed run): {t_core:.2f} s"
            f" = {t_core / ticks * 1e6:.1f} us/tick"
            f" ({t_core / tr_timed * 100:.0f} % of that run); the rest {(tr_timed - t_core) / n * 1e6:.2f} us/frame"
        )
        print(
            f"ratio     input stage / baseline: {tb / ti:.1f}x    full replay / baseline: {tb / tr:.1f}x"
        )
        sizes = [int(x) for x in args.memory.split(",") if x.strip()]
        for size in sizes:
            p = work / f"mem{size}.log"
            generate(p, size, seed=2)
            frames, mticks, secs, rss = memory(p, work / f"mem{size}.out.log")
            print(
                f"memory    {frames:>11,} lines: peak RSS {rss / 1024:7.1f} MB"
                f"  ({secs:.1f} s, {mticks:,} ticks at 10 Hz, {frames / secs:,.0f} frames/s)"
            )
            p.unlink()
    finally:
        if tmp is not None:
            tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
