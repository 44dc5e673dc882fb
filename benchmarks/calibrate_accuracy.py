"""Accuracy of ``cvsi-can calibrate`` on simulated mixed drives: error and 95 % interval coverage.

Per seed: a 150 s mixed drive (cvsi_can.calibrate.mixed: straights and curves at 12–30 m/s,
1–3.5 m/s²) of the profile's car, with a yaw-rate offset drawn from ±1 °/s and a steering
offset from ±3°; the calibration's i_st·vch², yaw-rate offset and steering offset against the
truth (cvsi_can.calibrate.mixed.true_values).  Prints one row per seed and the coverage table.

    python benchmarks/calibrate_accuracy.py [--seeds 20] [--profile default] [--duration 150]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from cvsi_can.calibrate import calibrate, signals_from_frames
from cvsi_can.calibrate.mixed import mixed_drive, true_values
from cvsi_can.config import load_config
from cvsi_can.sim import SensorParams

GOALS = {"steering_ratio_x_vch2": ("rel", 0.05), "yaw_rate_offset": ("abs", math.radians(0.05)),
         "steering_offset": ("abs", math.radians(0.2))}  # fmt: skip


def sensors_for(seed: int) -> SensorParams:
    rng = np.random.default_rng([seed, 0x0FF])
    return dataclasses.replace(
        SensorParams(),
        yaw_rate_offset=math.radians(float(rng.uniform(-1.0, 1.0))),
        steering_wheel_angle_offset=math.radians(float(rng.uniform(-3.0, 3.0))),
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--profile", default="default")
    ap.add_argument("--duration", type=float, default=150.0)
    args = ap.parse_args()
    cfg = load_config(None, args.profile)
    rows = []
    print(
        f"profile {args.profile}, {args.duration:g} s mixed drives, seeds {args.first}..{args.first + args.seeds - 1}"
    )
    print("seed  i_st*vch2 err [in CI]   yaw offset err °/s [in]   steering offset err ° [in]   inconsistencies")
    for seed in range(args.first, args.first + args.seeds):
        t0 = time.perf_counter()
        md = mixed_drive(cfg, args.duration, seed, sensors=sensors_for(seed))
        cal = calibrate(cfg, [signals_from_frames(md.frames, cfg)])
        truth = true_values(md, cfg, cal.used_windows)
        row = {}
        for name, (kind, tol) in GOALS.items():
            e = cal.quantities[name].estimate
            if e is None:
                row[name] = (math.nan, False, False)
                continue
            err = e.value / truth[name] - 1 if kind == "rel" else e.value - truth[name]
            row[name] = (err, e.contains(truth[name]), abs(err) <= tol)
        rows.append(row)
        p, y, s = row["steering_ratio_x_vch2"], row["yaw_rate_offset"], row["steering_offset"]
        print(
            f"{seed:4d}  {100 * p[0]:+6.2f} % [{'y' if p[1] else 'N'}]"
            f"           {math.degrees(y[0]):+7.4f} [{'y' if y[1] else 'N'}]"
            f"                {math.degrees(s[0]):+6.3f} [{'y' if s[1] else 'N'}]"
            f"                  {len(cal.inconsistencies)}   ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    n = len(rows)
    print(f"\ncoverage over {n} seeds        within goal     inside its 95 % interval")
    for name, (kind, tol) in GOALS.items():
        within = sum(r[name][2] for r in rows)
        inside = sum(r[name][1] for r in rows)
        goal = f"{100 * tol:g} %" if kind == "rel" else f"{math.degrees(tol):g}"
        print(f"  {name:<24} ({goal:>5})  {within:3d}/{n}         {inside:3d}/{n}")


if __name__ == "__main__":
    main()
