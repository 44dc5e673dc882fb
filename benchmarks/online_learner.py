"""The online learner's figures (docs/online-learning.md): convergence, tracking, detection, cost.

Per seed (the 2-minute mixed drive of cvsi_can.calibrate.mixed, the simulator's default
sensors: 0.4 °/s yaw offset, noise, latency):

1. **convergence** — seconds of cornering (truth |ψ̇| ≥ 0.04 rad/s) until the learnt
   K = 1/vch² stays within 15 % of the simulated car's (its secant vch² over the quasi-steady
   cornering ticks), and the drive time of that instant; the yaw-rate and steering offsets
   against the ones the sensors added; suspect bits raised on this correct profile (goal: none);
2. **tracking** — cvsi_can.sim.grip_drop: the rear cornering stiffness x0.7 at 60 s (the car
   turns oversteering): seconds of cornering after the drop until K stays within 20 % of the
   step from the new truth;
3. **detection** — each profile mutation of tests/test_learner.py: seconds of cornering until
   its bit is raised, and whether it is the only bit;
4. the RAV4 recording (tests/files/rav4/) with each mutation: drive time of the first raise;
5. per-tick cost of ``learner_step`` and of ``DiagOutput.tick`` (best of 5; compiled or not, as
   installed: benchmarks/learner_tick.py measures it on a recorded drive).

    python benchmarks/online_learner.py [--seeds N]      # N >= 10 for the report (default 10)
"""

from __future__ import annotations

import argparse
import importlib
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

T: Any = importlib.import_module("test_learner")  # the drives, the mutations, the metrics: one definition

from cvsi_can import compiled  # noqa: E402
from cvsi_can.calibrate.mixed import mixed_drive  # noqa: E402
from cvsi_can.config import load_config  # noqa: E402
from cvsi_can.core import MonitorCore  # noqa: E402
from cvsi_can.learner import LearnerParams, LearnerState, learner_step  # noqa: E402
from cvsi_can.sim.grip_drop import grip_drop_drive  # noqa: E402
from cvsi_can.step import StepState  # noqa: E402

DEG = math.pi / 180.0
DROP = 60.0


def _fmt(xs: list[float | None]) -> str:
    got = [x for x in xs if x is not None]
    miss = len(xs) - len(got)
    if not got:
        return f"never ({miss} of {len(xs)})"
    s = f"median {statistics.median(got):5.1f}  max {max(got):5.1f}"
    return s + (f"  never in {miss} of {len(xs)}" if miss else "")


def per_seed(seed: int, cfg: Any, tmp: Path) -> dict[str, Any]:
    md = mixed_drive(cfg, 120.0, seed)
    tr = md.truth
    r = T.run_drive(cfg, md.frames)
    k_ref = T.reference_k(tr, 0.0, math.inf)

    def converged(run: Any) -> float | None:
        ok = np.abs(run.k - k_ref) <= T.CONVERGED_BAND * abs(k_ref)
        return T.settle_time(run.time, ok)

    t_conv = converged(r)
    st = r.core.diag.state
    out: dict[str, Any] = {
        "conv_corner": None if t_conv is None else T.cornering_seconds(tr.time, tr.yaw_rate, 0.0, t_conv),
        "conv_drive": t_conv,
        "vch_err": (1.0 / math.sqrt(r.k[-1]) - 1.0 / math.sqrt(k_ref)) if r.k[-1] > 0 else math.nan,
        "vch_sigma": 0.5 * r.k[-1] ** -1.5 * r.k_sigma[-1] if r.k[-1] > 0 else math.nan,
        "yaw_off_err": (st.yaw_offset - md.sensors.yaw_rate_offset) / DEG,
        "steer_off_err": (st.steer_offset - md.sensors.steering_wheel_angle_offset) / DEG,
        "false_bits": sorted(r.raised()),
    }
    # from a prior (the profile's Eq. 11) 30-40 % off
    for name in T.PRIOR_OFF:
        rp = T.run_drive(T.prior_off(tmp, name), md.frames)
        tp = converged(rp)
        out[f"conv_{name}"] = None if tp is None else T.cornering_seconds(tr.time, tr.yaw_rate, 0.0, tp)
        out[f"bits_{name}"] = sorted(rp.raised())
    # tracking
    gd = grip_drop_drive(cfg, 120.0, seed, drop_time=DROP)
    g = T.run_drive(cfg, gd.frames)
    k_old, k_new = T.reference_k(gd.truth, 0.0, DROP), T.reference_k(gd.truth, DROP + 1.0, math.inf)
    okg = np.abs(g.k - k_new) <= T.TRACKED_SHARE * abs(k_new - k_old)
    t_track = T.settle_time(g.time, okg, since=DROP)
    out["track_corner"] = (
        None if t_track is None else T.cornering_seconds(gd.truth.time, gd.truth.yaw_rate, DROP, t_track)
    )
    out["track_drive"] = None if t_track is None else t_track - DROP
    out["track_bits"] = sorted(g.raised())
    out["k_old_new"] = (k_old, k_new)
    # detection
    det: dict[str, tuple[float | None, bool]] = {}
    for name, bit in T.EXPECTED.items():
        m = T.run_drive(T.mutated(tmp, cfg, name), md.frames)
        t = m.first(bit)
        det[name] = (None if t is None else T.cornering_seconds(tr.time, tr.yaw_rate, 0.0, t), m.raised() == {bit})
    out["detect"] = det
    return out


def cost() -> tuple[float, float]:
    """µs per call: learner_step alone (steady cornering inputs), DiagOutput.tick as the core calls it."""
    cfg = load_config(None, "default")
    p = LearnerParams.from_config(cfg)
    n = 20000
    best_step = best_tick = math.inf
    for _ in range(5):
        s = LearnerState()
        t0 = time.perf_counter()
        t = 0.0
        for _k in range(n):
            learner_step(s, p, t, 20.0, 0.5, 0.17, 3.4, 19.87, 20.13, False)
            t += 0.01
        best_step = min(best_step, (time.perf_counter() - t0) / n * 1e6)
        core = MonitorCore(cfg)
        d = core.diag
        # a steady turn (20 m/s, 0.17 rad/s): every window closes and learns, as in a curve
        state = StepState(speed=20.0, steering_wheel_angle=0.5, yaw_rate=0.17, lateral_accel=3.4)
        held = {"steering_wheel_angle": 0.5, "yaw_rate": 0.17}
        fresh = {"wheel_speed_rl": 19.87, "wheel_speed_rr": 20.13}
        t0 = time.perf_counter()
        t = 0.0
        for _k in range(n):
            d.tick(t, state, fresh, None, held)
            t += 0.01
        best_tick = min(best_tick, (time.perf_counter() - t0) / n * 1e6)
    return best_step, best_tick


def tick_share(frames: list[tuple[float, int, bytes, bool]]) -> tuple[float, float]:
    """µs per MonitorCore.tick on a real drive, with the learner and with it stubbed out (best of 3)."""

    def timed(stub: bool) -> float:
        core = MonitorCore(load_config(None, "default"))
        if stub:  # the core's own switch: MonitorCore.tick calls the learner unless it is None
            core._learner = None
        t0, i, n, k, spent = frames[0][0], 0, len(frames), 0, 0.0
        while (t := t0 + k / 100.0) <= frames[-1][0]:
            while i < n and frames[i][0] <= t:
                ts, cid, data, ext = frames[i]
                core.feed(ts, cid, data, is_extended_id=ext)
                i += 1
            c0 = time.perf_counter()
            core.tick(t)
            spent += time.perf_counter() - c0
            k += 1
        return spent / k * 1e6

    with_learner = min(timed(False) for _ in range(3))
    without = min(timed(True) for _ in range(3))
    return with_learner, without


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    cfg = load_config(None, "default")
    seeds = list(range(args.seeds))
    started = time.perf_counter()
    step, tick = cost()  # first: the drives below would share the CPU with it
    share = tick_share(mixed_drive(cfg, 40.0, 0).frames)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = [per_seed(s, cfg, tmp) for s in seeds]
        print(f"online learner, {len(seeds)} seeds of the 120 s mixed drive (default profile)\n")
        print("convergence, s of cornering to |K - K_true| <= 15 % for good:", _fmt([r["conv_corner"] for r in rows]))
        print("            drive s                              :", _fmt([r["conv_drive"] for r in rows]))
        for name in T.PRIOR_OFF:
            print(
                f"  profile prior {name:9s} (cornering s):",
                _fmt([r[f"conv_{name}"] for r in rows]),
                " bits:",
                sum(1 for r in rows if r[f"bits_{name}"]),
                "seeds",
            )
        errs = [r["vch_err"] for r in rows]
        sig = [r["vch_sigma"] for r in rows]
        inside = sum(1 for e, s in zip(errs, sig, strict=True) if abs(e) <= 1.96 * s)
        print(
            f"final vch error (m/s): median |e| {statistics.median(abs(e) for e in errs):.2f}, max "
            f"{max(abs(e) for e in errs):.2f}; reported sigma median {statistics.median(sig):.2f}; "
            f"truth inside +-1.96 sigma in {inside} of {len(rows)}"
        )
        yo = [abs(r["yaw_off_err"]) for r in rows]
        so = [abs(r["steer_off_err"]) for r in rows]
        print(f"yaw-rate offset error (deg/s): median {statistics.median(yo):.3f}, max {max(yo):.3f}")
        print(f"steering offset error (deg):   median {statistics.median(so):.3f}, max {max(so):.3f}")
        print(
            "suspect bits on the correct profile:",
            sum(1 for r in rows if r["false_bits"]),
            "of",
            len(rows),
            "seeds",
            [r["false_bits"] for r in rows if r["false_bits"]],
        )
        ko = rows[0]["k_old_new"]
        print(f"\ngrip drop (cR x0.7 at {DROP:g} s; seed 0: vch2 {1 / ko[0]:.0f} -> {1 / ko[1]:.0f} m2/s2):")
        print("  s of cornering after the drop to within 20 % of the step:", _fmt([r["track_corner"] for r in rows]))
        print("  drive s after the drop                                 :", _fmt([r["track_drive"] for r in rows]))
        print("  bits raised:", [r["track_bits"] for r in rows])
        print("\ndetection, s of cornering until the mutation's bit (only that bit raised):")
        for name in T.EXPECTED:
            ts = [r["detect"][name][0] for r in rows]
            only = sum(1 for r in rows if r["detect"][name][1])
            print(f"  {name:14s} {_fmt(ts)}   only its bit: {only} of {len(rows)}")
        # the RAV4 recording
        base, frames = load_config(None, "toyota-rav4"), None
        from cvsi_can.io.candump import iter_frames

        frames = [
            (f.timestamp_us / 1e6, f.arbitration_id, f.data, f.is_extended_id) for _, _, f in iter_frames(T.RAV4_LOG)
        ]
        r0 = T.run_drive(base, frames)
        print(
            f"\nRAV4 recording (60 s highway), unmutated: bits {sorted(r0.raised()) or 'none'}; yaw-rate offset "
            f"{r0.core.diag.state.yaw_offset / DEG:+.2f} deg/s, steering offset "
            f"{r0.core.diag.state.steer_offset / DEG:+.2f} deg"
        )
        for name, bit in T.EXPECTED.items():
            m = T.run_drive(T.mutated(tmp, base, name), frames)
            t = m.first(bit)
            print(
                f"  {name:14s} "
                + ("not revealed" if t is None else f"raised at {t:4.1f} s of the drive")
                + f"   bits {sorted(m.raised()) or '-'}   steering gain {m.core.diag.state.steering_gain:.2f}"
            )
    print(f"\nper tick ({compiled.describe()}): learner_step {step:.2f} us; DiagOutput.tick as MonitorCore calls it,")
    print(f"with the CVSI_Diag encoding every 10th tick, {tick:.2f} us")
    print(f"MonitorCore.tick on 40 s of the mixed drive: {share[0]:.1f} us with the learner, {share[1]:.1f} us without")
    print(f"(benchmark wall time {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
