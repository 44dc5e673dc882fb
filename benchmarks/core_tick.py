"""Cost of one monitor tick, and the guard figures of docs/theory.md.

1. µs per call of the step kernel ``step.StepKernel.step`` (the tick on its own native state),
   and of ``StepKernel.advance`` (the same tick, its output left in the kernel's fields: what
   the block tick of the replay calls),
   of the functional ``step.step_values`` (the same kernel: load the state record, step, take a
   snapshot) and of ``MonitorCore.tick`` (step + staleness + CVSI_Status encode), 100 Hz ticks
   on a steady 0.5 Hz slalom; CPU time, best of 5 runs of 20k ticks (the loop's own cost, the
   same loop without the call, is taken off the kernel's figure).
2. False unstable share on linear-model slaloms with a 0.4 °/s yaw offset and noise:
   the paper's static formula unguarded, static with the other guards, and the shipped
   dynamic reference (tests/test_classifier.py builds the same drives and asserts them).
3. Detection delay of real divergences (spin, counter-steer break-away, µ-split).

    python benchmarks/core_tick.py
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

T: Any = importlib.import_module("test_classifier")  # the test drives, one definition

from cvsi_can import model  # noqa: E402
from cvsi_can.config import load_config  # noqa: E402
from cvsi_can.core import MonitorCore, StepContext, StepState, step_values  # noqa: E402
from cvsi_can.step import StepKernel  # noqa: E402
from cvsi_can.types import Cvsi, Sample  # noqa: E402


def _slalom_inputs(n: int) -> list[tuple[float, float, float, float, float, float, float, float]]:
    inputs = []
    for k in range(n):
        t = k * 0.01
        d = 1.0 * math.sin(math.pi * t)
        inputs.append((t, d, 15.0, 15.0, 15.0, 15.0, 0.2 * math.sin(math.pi * t - 0.2), 3.0))
    return inputs


def time_kernel(n: int = 20000, output: bool = True) -> float:
    """µs per ``StepKernel.step`` (``output``) or ``StepKernel.advance`` (CPU), the loop's own
    cost taken off."""
    ctx = StepContext.from_config(load_config(None, "default"))
    inputs = _slalom_inputs(n)
    none: frozenset[str] = frozenset()
    best_step = best_loop = math.inf
    for _ in range(5):
        kernel = StepKernel(ctx)
        step, advance = kernel.step, kernel.advance
        t0 = time.process_time()
        if output:
            for t, d, fl, fr, rl, rr, yaw, ay in inputs:
                step(t, d, fl, fr, rl, rr, yaw, ay, none, none)
        else:
            for t, d, fl, fr, rl, rr, yaw, ay in inputs:
                advance(t, d, fl, fr, rl, rr, yaw, ay)
        t1 = time.process_time()
        for _t, _d, _fl, _fr, _rl, _rr, _yaw, _ay in inputs:  # the same unpacking, no call
            pass
        t2 = time.process_time()
        best_step, best_loop = min(best_step, (t1 - t0) / n), min(best_loop, (t2 - t1) / n)
    return (best_step - best_loop) * 1e6


def time_step(n: int = 20000) -> tuple[float, float]:
    cfg = load_config(None, "default")
    ctx = StepContext.from_config(cfg)
    inputs = [(k[0], k[1:]) for k in _slalom_inputs(n)]
    best_step = math.inf
    none: frozenset[str] = frozenset()
    for _ in range(5):
        st = StepState()
        t0 = time.process_time()
        for t, inp in inputs:
            st, _ = step_values(st, t, *inp, none, none, ctx)
        best_step = min(best_step, (time.process_time() - t0) / n)
    core = MonitorCore(cfg)
    best_tick = math.inf
    for _ in range(5):
        t0 = time.process_time()
        for k in range(n):
            core.tick(k * 0.01)  # nothing fed: everything stale, the cheap path of the step
        best_tick = min(best_tick, (time.process_time() - t0) / n)
    return best_step * 1e6, best_tick * 1e6


def time_tick_fed(n: int = 5000) -> float:
    """MonitorCore.tick with all inputs fresh (frames decoded outside the timed region)."""
    cfg = load_config(None, "default")
    core = MonitorCore(cfg)
    ticks = 0.0
    for k in range(n):
        t = k * 0.01
        for q, val in (
            ("steering_wheel_angle", 0.5),
            ("wheel_speed_fl", 15.0),
            ("wheel_speed_fr", 15.0),
            ("wheel_speed_rl", 15.0),
            ("wheel_speed_rr", 15.0),
            ("yaw_rate", 0.1),
            ("lateral_accel", 1.5),
        ):
            core.hold(Sample(q, val, t))
        t0 = time.process_time()
        core.tick(t + 0.005)
        ticks += time.process_time() - t0
    return ticks / n * 1e6


def slalom_shares() -> None:
    raw, static = T.RAW, dataclasses.replace(T.CP, reference="static")
    print(f"{'drive':34} {'static, unguarded':>18} {'static + guards':>16} {'dynamic (shipped)':>18}")
    for v, f, amp in ((15.0, 0.5, 60), (25.0, 0.5, 60), (15.0, 1.0, 60), (25.0, 1.0, 30)):

        def steer(t: float, f: float = f, amp: float = amp) -> float:
            return amp * T.DEG * min(1.0, t) * math.sin(2 * math.pi * f * t)

        sim = T.simulate_linear(T.P, v, steer, 20.0, h=0.002)
        inputs = T.sensors(sim, v, seed=1)
        # (the paper's formula and its first guards: without the kinematic indicator)
        shares = [
            len(T.unstable(T.run_core(inputs, c, kinematic=c is T.CP))) / len(inputs) for c in (raw, static, T.CP)
        ]
        name = f"slalom {f:g} Hz {amp}° at {v:g} m/s"
        print(f"{name:34} {shares[0]:17.1%} {shares[1]:15.1%} {shares[2]:17.1%}")


def delays() -> None:
    # spin: constant steering, yaw growing exponentially (as in test_spin_flagged_within_200ms)
    v, d0, t0 = 20.0, 0.3, 4.0
    kin = v * d0 / (T.P.steering_ratio * T.P.wheelbase)
    r0 = d0 * model.yaw_rate_gain(T.P, v)

    def yaw(t: float) -> float:
        return r0 if t < t0 else min(2.5, r0 * math.exp((t - t0) / 0.25))

    inputs = T._synthetic(7.0, v, lambda t: d0, yaw)
    outs = T.run_core(inputs)
    onset = next(t for t, _ in inputs if yaw(t - 0.005) >= 5 * kin)
    print(f"spin (yaw ≥ 5× kinematic):           {1000 * (T._first_after(T.unstable(outs), onset) - onset):.0f} ms")

    v, t0 = 25.0, 3.0

    def yaw_mu(t: float) -> float:
        return 0.0 if t < t0 else min(0.25, 1.0 * (t - t0))

    inputs = T._synthetic(5.0, v, lambda t: 0.0, yaw_mu, lateral_accel=lambda t: 0.0)  # the path stays straight
    outs = T.run_core(inputs)
    onset = next(t for t, _ in inputs if yaw_mu(t - 0.005) >= T.CP.yaw_rate_threshold)
    first = T._first_after([o.time for o in outs if o.cvsi == Cvsi.STRAIGHT_UNSTABLE], onset)
    print(f"µ-split (yaw ramp 1 rad/s², no steer): {1000 * (first - onset):.0f} ms")


def main() -> None:
    s, t = time_step()
    print(f"StepKernel.step:         {time_kernel():6.2f} µs/tick (the tick kernel, state in place)")
    print(f"StepKernel.advance:      {time_kernel(output=False):6.2f} µs/tick (... its output left in its fields)")
    print(f"step.step_values:        {s:6.2f} µs/tick (the same kernel on state records)")
    print(f"MonitorCore.tick fed:    {time_tick_fed():6.1f} µs/tick (staleness + step + CVSI_Status encode)")
    print(f"MonitorCore.tick stale:  {t:6.1f} µs/tick")
    print()
    slalom_shares()
    print()
    delays()


if __name__ == "__main__":
    main()
