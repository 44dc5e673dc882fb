"""Figures of the kinematic indicator and the frozen-sensor logic (docs/theory.md §4a, §4b).

1. False unstable ticks on the stable scenarios, seeds 0–2, with the monitor's profile off
   the simulated car (both cornering stiffnesses × 0.8 / 1.0 / 1.2 in the car) and the
   issue's extra response lag of a real car (the monitor sees the steering 0 / 100 / 200 ms
   early — the car answers that much later than the linear reference);
2. detection of the unstable scenarios: first unstable tick against the truth's |β| > 5°,
   |β| > 10° and its divergence onset;
3. the F20 reproduction: slalom seed 5, the steering angle bytes frozen from 2 s (CRC
   recomputed, counter live).

    python benchmarks/kinematic_indicator.py [--quick]
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.sim import simulate_drive
from cvsi_can.sim.scenarios import SCENARIOS

DEG = math.pi / 180


def _run(cfg: Config, samples: list, t0: float, t1: float) -> list:
    core = MonitorCore(cfg)
    outs, i, k = [], 0, 0
    while True:
        t = t0 + k / cfg.loop.rate
        if t > t1:
            return outs
        while i < len(samples) and samples[i].timestamp <= t:
            core.hold(samples[i])
            i += 1
        outs.append(core.tick(t)[0])
        k += 1


def drive(scenario: str, seed: int, lag: float = 0.0, stiffness: float = 1.0) -> tuple[object, list, float]:
    cfg = load_config(None, "default")
    v = cfg.vehicle
    car = cfg.replace(
        vehicle=dataclasses.replace(
            v,
            front_cornering_stiffness=v.front_cornering_stiffness * stiffness,
            rear_cornering_stiffness=v.rear_cornering_stiffness * stiffness,
        )
    )
    d = simulate_drive(car, scenario, seed=seed)
    dec = MonitorCore(cfg).decoder
    samples = [s for f in d.frames for s in dec.decode(f.timestamp, f.arbitration_id, bytes(f.data))]
    if lag > 0.0:  # the monitor sees the steering `lag` early: the car answers that much later
        st = [s for s in samples if s.quantity == "steering_wheel_angle"]
        lead = iter(np.interp([s.timestamp + lag for s in st], [s.timestamp for s in st], [s.value for s in st]))
        samples = [s._replace(value=float(next(lead))) if s.quantity == "steering_wheel_angle" else s for s in samples]
    t0 = samples[0].timestamp
    return d, _run(cfg, samples, t0, samples[-1].timestamp), t0


def false_alarms(seeds: range) -> None:
    stable = [n for n, s in SCENARIOS.items() if s.stable]
    print(f"false unstable ticks, stable scenarios ({', '.join(stable)}), seeds {seeds.start}-{seeds.stop - 1}")
    print(f"{'car stiffness':>14} {'lag 0 ms':>9} {'100 ms':>7} {'200 ms':>7}  ticks")
    for stiffness in (0.8, 1.0, 1.2):
        row, ticks = [], 0
        for lag in (0.0, 0.1, 0.2):
            n = 0
            for name in stable:
                for seed in seeds:
                    _, outs, _ = drive(name, seed, lag, stiffness)
                    n += sum(o.cvsi is not None and o.cvsi.unstable for o in outs)
                    ticks += len(outs)
            row.append(n)
        print(f"{stiffness:14.1f} {row[0]:9d} {row[1]:7d} {row[2]:7d}  {ticks}")


def detection(seeds: range) -> None:
    print("\ndetection (ms; negative = before)   first alarm − t(|β|>5°)   − t(|β|>10°)   − divergence onset")
    for name in ("breakaway", "mu-split", "brake-in-turn", "lift-off", "sine-dwell", "oversteer-vehicle"):
        if name not in SCENARIOS:
            continue
        for seed in seeds:
            d, outs, t0 = drive(name, seed)
            tr = d.truth  # type: ignore[attr-defined]
            times = np.array([o.time - t0 for o in outs])
            alarm = [t for t, o in zip(times, outs, strict=True) if o.cvsi is not None and o.cvsi.unstable]
            beta = np.abs(np.interp(times, tr.time, tr.beta))

            def when(mask: np.ndarray, times: np.ndarray = times) -> float:
                idx = np.nonzero(mask)[0]
                return float(times[idx[0]]) if idx.size else math.nan

            b5, b10 = when(beta > 5 * DEG), when(beta > 10 * DEG)
            div = np.nonzero(tr.diverging)[0]
            onset = float(tr.time[div[0]]) if div.size else math.nan
            first = alarm[0] if alarm else math.nan

            def ms(a: float, b: float) -> str:
                return f"{1000 * (a - b):8.0f}" if math.isfinite(a) and math.isfinite(b) else "       –"

            print(f"  {name:18} seed {seed}: {ms(first, b5)} {ms(first, b10)} {ms(first, onset)}   ticks {len(alarm)}")


def frozen_steering() -> None:
    cfg = load_config(None, "default")
    d = simulate_drive(cfg, "slalom", seed=5)
    frames = [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in d.frames]
    t0 = frames[0][0]
    held = None
    frozen = []
    for t, fid, data in frames:
        if fid == 0xC2:  # SteeringWheel: SteeringWheelAngle in bytes 2-3
            if t < t0 + 2.0 or held is None:
                held = data[2:4]
            else:
                b = bytearray(data)
                b[2:4] = held
                b[0] = e2e_crc(fid, b)
                data = bytes(b)
        frozen.append((t, fid, data))
    core = MonitorCore(cfg)
    n = flagged = 0
    i, k = 0, 0
    while i < len(frozen):
        t = t0 + k / cfg.loop.rate
        while i < len(frozen) and frozen[i][0] <= t:
            core.feed(*frozen[i])
            i += 1
        out = core.tick(t)[0]
        n += out.cvsi is not None and out.cvsi.unstable
        flagged += "steering_wheel_angle" in out.implausible
        k += 1
    print(f"\nF20 slalom seed 5, steering frozen from 2 s: {n} unstable ticks, {flagged} ticks implausible steering")


if __name__ == "__main__":
    seeds = range(0, 1) if "--quick" in sys.argv else range(0, 3)
    false_alarms(seeds)
    detection(seeds)
    frozen_steering()
