"""CPU per tick of the core's shell (``MonitorCore``: hold, supervision, step, CVSI_Status
encode) on recorded and simulated drives, the online learner apart.

The samples are decoded before the timed loop (the decoder is not measured).  Three figures
per drive, µs per tick, best of ``-n`` runs, CPU time of this process:

* ``hold+tick``: :meth:`MonitorCore.hold_value` of every sample since the previous tick,
  then :meth:`MonitorCore.tick` (the daemon's path, decode aside);
* ``... no learner``: the same without the online learner (``MonitorCore._learner`` None):
  the figure of issue 15's goal for the core tick;
* ``tick_block``: :meth:`MonitorCore.tick_block` in blocks of 1000 ticks (the vectorized
  replay's path: holds, supervision, step and encode in compiled code; the payloads only,
  no :class:`TickOutput`, as ``replay -o``), learner included, and ``... no learner``.

    python benchmarks/core_shell.py            # RAV4 recording + two simulated drives
    python benchmarks/core_shell.py -n 5
"""

from __future__ import annotations

import argparse
import bisect
import time
from collections.abc import Callable
from pathlib import Path

from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.types import Sample

ROOT = Path(__file__).resolve().parents[1]
RAV4 = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"


def _rav4() -> tuple[Config, list[tuple[float, int, bytes, bool]]]:
    from cvsi_can.io.candump import iter_frames

    frames = [
        (fr.timestamp, fr.arbitration_id, fr.data, fr.is_extended_id)
        for _, _, fr in iter_frames(RAV4)
        if not (fr.is_error_frame or fr.is_remote_frame)
    ]
    return load_config(None, "toyota-rav4"), frames


def _sim(scenario: str) -> tuple[Config, list[tuple[float, int, bytes, bool]]]:
    from cvsi_can.sim import simulate_drive

    cfg = load_config(None, "default")
    drive = simulate_drive(cfg, scenario, seed=1)
    return cfg, [(f.timestamp, f.arbitration_id, bytes(f.data), f.is_extended_id) for f in drive.frames]


def _per_tick(cfg: Config, frames: list[tuple[float, int, bytes, bool]]) -> tuple[list[float], list[list[Sample]]]:
    """The tick instants (the loop rate, 5 ms after the first frame) and the samples before each."""
    dec = MonitorCore(cfg).decoder
    samples = [s for ts, fid, data, ext in frames for s in dec.decode(ts, fid, data, ext)]
    t0, t1 = frames[0][0], frames[-1][0]
    ticks: list[float] = []
    k = 0
    while (t := t0 + 0.005 + k / cfg.loop.rate) <= t1:
        ticks.append(t)
        k += 1
    stamps = [s.timestamp for s in samples]
    bounds = [0] + [bisect.bisect_right(stamps, t) for t in ticks]
    return ticks, [samples[bounds[j] : bounds[j + 1]] for j in range(len(ticks))]


def _without_learner(core: MonitorCore) -> None:
    if hasattr(core, "_learner"):
        core._learner = None
    else:  # a tree from before the core called the learner natively (the "before" figures)
        core.diag.tick = lambda *a: None


def _cpu(make: Callable[[], Callable[[], None]], n: int) -> float:
    """Best CPU time of ``n`` runs of ``make()``'s result (the core is built by ``make``, untimed:
    its start-up would weigh ~1 µs a tick on a 10 s drive)."""
    best = float("inf")
    for _ in range(n):
        fn = make()
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def measure(cfg: Config, frames: list[tuple[float, int, bytes, bool]], n: int) -> tuple[tuple[float, ...], int]:
    ticks, per_tick = _per_tick(cfg, frames)

    def core(no_learner: bool) -> MonitorCore:
        c = MonitorCore(cfg)
        if no_learner:
            _without_learner(c)
        return c

    def loop(no_learner: bool) -> Callable[[], Callable[[], None]]:
        def make() -> Callable[[], None]:
            hold, tick = (c := core(no_learner)).hold_value, c.tick

            def run() -> None:
                for t, batch in zip(ticks, per_tick, strict=True):
                    for q, x, ts in batch:
                        hold(q, x, ts)
                    tick(t)

            return run

        return make

    # the replay's arguments: per quantity its values and times, and per tick the index bounds
    quantities = sorted({s.quantity for batch in per_tick for s in batch})
    blocks = []
    for a in range(0, len(ticks), 1000):
        b = min(a + 1000, len(ticks))
        holds = []
        for q in quantities:
            vs: list[float] = []
            ts: list[float] = []
            bounds = [0]
            for batch in per_tick[a:b]:
                for s in batch:
                    if s.quantity == q:
                        vs.append(s.value)
                        ts.append(s.timestamp)
                bounds.append(len(vs))
            holds.append((q, vs, ts, bounds))
        blocks.append((ticks[a:b], holds))

    def block(no_learner: bool) -> Callable[[], Callable[[], None]]:
        def make() -> Callable[[], None]:
            tick_block = core(no_learner).tick_block

            def run() -> None:
                for times, holds in blocks:
                    tick_block(times, holds)

            return run

        return make

    m = len(ticks)
    return tuple(_cpu(f, n) / m * 1e6 for f in (loop(False), loop(True), block(False), block(True))), m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=3, help="runs per figure (best is kept)")
    args = ap.parse_args()
    from cvsi_can import compiled

    print(compiled.describe())
    head = f"{'drive':12} {'ticks':>6} {'hold+tick':>10} {'no learner':>11} {'tick_block':>11} {'no learner':>11}"
    print(f"{head}  µs/tick (CPU, best of {args.n})")
    for name, make in (("rav4", _rav4), ("slalom", lambda: _sim("slalom")), ("breakaway", lambda: _sim("breakaway"))):
        cfg, frames = make()
        figures, m = measure(cfg, frames, args.n)
        print(f"{name:12} {m:6d} " + " ".join(f"{x:{w}.2f}" for x, w in zip(figures, (10, 11, 11, 11), strict=True)))


if __name__ == "__main__":
    main()
