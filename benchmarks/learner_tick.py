"""CPU µs per tick of the online learner + CVSI_Diag (``DiagOutput.tick``) on a recorded drive.

The drive (default: 120 s of ``cvsi_can.calibrate.mixed``, seed 0: standing, straights, curves,
so windows close, learn and the suspects are evaluated) runs once through ``MonitorCore``; every
call it makes to ``DiagOutput.tick`` is recorded with its arguments (the StepState, copies of
``fresh`` and the held values).  Then a new ``DiagOutput`` replays exactly those calls,
timed in CPU time (``time.process_time``), best of ``--runs``, less the bare loop (unpacking
the arguments, no call): the figure includes the call itself, as the interpreter makes it
(dearer than a compiled ``MonitorCore.tick`` makes it).  The payloads of such a replay must
equal the recorded ones.

Also: ``MonitorCore.tick`` on the same drive with the learner and with ``DiagOutput.tick``
stubbed out (``--core``), the learner's share as the monitor sees it.

    python benchmarks/learner_tick.py [--seconds 120] [--runs 5] [--core]

Run it compiled from a private build clone (docs: /work/notes/COMMON.md) for the figures
that count; pure Python it measures the interpreter.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import Any

from cvsi_can import compiled
from cvsi_can.calibrate.mixed import mixed_drive
from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.io import diag as diag_module

Call = tuple[float, Any, dict[str, float], Any, dict[str, float]]


def _ticks(cfg: Config, frames: list[tuple[float, int, bytes, bool]], core: MonitorCore) -> Callable[[], float]:
    """A function running ``core`` over ``frames`` on the replay's tick grid; returns the CPU s
    spent in ``MonitorCore.tick`` alone."""
    period_us = 1e6 / cfg.loop.rate
    t0_us = round(frames[0][0] * 1e6)
    end = frames[-1][0]

    def run() -> float:
        i = k = 0
        n = len(frames)
        spent = 0.0
        clock = time.process_time
        while (t := (t0_us + round(k * period_us)) / 1e6) <= end:
            while i < n and frames[i][0] <= t:
                ts, cid, data, ext = frames[i]
                core.feed(ts, cid, data, is_extended_id=ext)
                i += 1
            c0 = clock()
            core.tick(t)
            spent += clock() - c0
            k += 1
        return spent

    return run


def record(cfg: Config, frames: list[tuple[float, int, bytes, bool]]) -> tuple[list[Call], list[bytes | None]]:
    """Every DiagOutput.tick call MonitorCore makes on the drive, and the payload after each."""
    calls: list[Call] = []
    payloads: list[bytes | None] = []
    core = MonitorCore(cfg)
    d = core.diag
    real = getattr(d, "tick", None)
    if real is None:  # the core calls OnlineLearner.tick natively, which cannot be spied on from here
        return calls, payloads

    def spy(now: float, state: Any, fresh: dict[str, float], cvsi: Any, held: dict[str, float]) -> None:
        calls.append((now, state, dict(fresh), cvsi, dict(held)))
        real(now, state, fresh, cvsi, held)
        payloads.append(d.payload)

    d.tick = spy  # (an older tree: an instance attribute the core calls)
    _ticks(cfg, frames, core)()
    return calls, payloads


def per_tick(cfg: Config, calls: list[Call], payloads: list[bytes | None], runs: int) -> tuple[float, float]:
    """(µs per DiagOutput.tick net of the loop, µs of the loop alone), best of ``runs``."""
    check = diag_module.DiagOutput(cfg)
    got: list[bytes | None] = []
    for now, state, fresh, cvsi, held in calls:
        check.tick(now, state, fresh, cvsi, held)
        got.append(check.payload)
    if got != payloads:
        raise SystemExit("CVSI_Diag payloads differ from the recorded run")
    clock = time.process_time
    best = loop = math.inf
    for _ in range(runs):
        d = diag_module.DiagOutput(cfg)
        c0 = clock()
        for now, state, fresh, cvsi, held in calls:
            d.tick(now, state, fresh, cvsi, held)  # (looked up and called as MonitorCore.tick does)
        best = min(best, clock() - c0)
        c0 = clock()
        for now, state, fresh, cvsi, held in calls:  # noqa: B007  (the loop alone)
            pass
        loop = min(loop, clock() - c0)
    n = len(calls)
    return (best - loop) / n * 1e6, loop / n * 1e6


def core_share(cfg: Config, frames: list[tuple[float, int, bytes, bool]], runs: int) -> tuple[float, float]:
    """µs per MonitorCore.tick with the learner, and without (the difference: the learner as
    a compiled core calls it).  Without: the core's own switch (``_learner`` None) where it
    calls OnlineLearner.tick, else DiagOutput.tick a C no-op (no interpreted frame)."""

    def timed(stub: bool) -> float:
        core = MonitorCore(cfg)
        if stub and hasattr(core, "_learner"):
            core._learner = None
        elif stub:
            core.diag.tick = "".format  # type: ignore[assignment]
        ticks = round((frames[-1][0] - frames[0][0]) * cfg.loop.rate) + 1
        return _ticks(cfg, frames, core)() / ticks * 1e6

    with_learner = without = math.inf
    for _ in range(runs):  # interleaved: a shared machine's load changes within seconds
        with_learner = min(with_learner, timed(False))
        without = min(without, timed(True))
    return with_learner, without


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="length of the mixed drive (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=5, help="best of")
    ap.add_argument(
        "--core",
        action="store_true",
        help="also MonitorCore.tick with / without the learner (always if it calls it natively)",
    )
    args = ap.parse_args()
    cfg = load_config(None, "default")
    frames = [(ts, cid, data, ext) for ts, cid, data, ext in mixed_drive(cfg, args.seconds, args.seed).frames]
    calls, payloads = record(cfg, frames)
    print(f"{compiled.describe()}; the {args.seconds:g} s mixed drive (seed {args.seed})")
    if calls:
        windows = sum(1 for p in payloads if p is not None)
        net, loop = per_tick(cfg, calls, payloads, args.runs)
        print(f"{len(calls)} ticks, {windows} CVSI_Diag frames, the replayed payloads identical to the recorded ones")
        print(
            f"DiagOutput.tick: {net:.3f} us CPU per tick with its call (less the bare loop's {loop:.3f} us), "
            f"best of {args.runs}"
        )
    else:
        print("MonitorCore.tick calls OnlineLearner.tick natively (not DiagOutput.tick): the core's figures only")
    if args.core or not calls:
        w, wo = core_share(cfg, frames, args.runs)
        print(f"MonitorCore.tick: {w:.3f} us with the learner, {wo:.3f} us without: the learner {w - wo:.3f} us")


if __name__ == "__main__":
    main()
