"""A mixed calibration drive on the simulator: straights and curves both ways at changing speeds.

What the calibration's accuracy tests and ``benchmarks/calibrate_accuracy.py`` drive: the
kind of country-road drive a user would record for ``cvsi-can calibrate``.  The seed draws
the segments — straights of 7–14 s, curves of 5–12 s at 1–3.5 m/s² to either side — and a
new target speed (12–30 m/s, within 8 m/s of the last) on every straight, reached at a mean
1.5 m/s²; curves are driven at a constant speed.  The steering
is the simulator's path follower (the linear model's feed-forward plus a PI on the yaw-rate
error) with a driver's small irregular corrections on top; the car is the simulator's real
car (:class:`cvsi_can.sim.vehicle.CarParams`: tyre lag, steering compliance, load transfer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..sim import SensorParams
from ..sim.driver import path_driver, smoothstep, speed_driver, wobble
from ..sim.sensors import sensor_frames
from ..sim.truth import Truth, compute_truth
from ..sim.vehicle import CarParams, Scenario, Trajectory, simulate

__all__ = ["MixedDrive", "mixed_drive", "mixed_scenario"]

_DEG = math.pi / 180.0
_BLEND = 2.0  # s: curvature changes are eased over this
_ACCEL = 1.5  # m/s²: the mean acceleration of a speed change (its peak is 1.5 times that)


@dataclass(frozen=True)
class MixedDrive:
    scenario: Scenario
    trajectory: Trajectory
    truth: Truth
    frames: list[tuple[float, int, bytes, bool]]
    sensors: SensorParams


def mixed_scenario(config: Config, duration: float, seed: int) -> Scenario:
    p = config.vehicle
    rng = np.random.default_rng([seed, 0xCA1])
    # segments: (start, curvature sign & lateral accel, target speed)
    t = 0.0
    starts: list[float] = []
    ay: list[float] = []
    speeds: list[float] = []
    straight = True
    v = float(rng.uniform(12.0, 30.0))
    while t < duration:
        starts.append(t)
        if straight:
            # a new speed on every straight (within 8 m/s of the last); curves keep it, as a
            # driver brakes before the bend, not in it
            v = float(np.clip(v + rng.uniform(-8.0, 8.0), 12.0, 30.0))
            speeds.append(v)
            ay.append(0.0)
            t += float(rng.uniform(7.0, 14.0))
        else:
            speeds.append(v)
            ay.append(float(rng.choice((-1.0, 1.0)) * rng.uniform(1.0, 3.5)))
            t += float(rng.uniform(5.0, 12.0))
        straight = not straight
    v0 = speeds[0]

    def segment(tt: float) -> int:
        return max(int(np.searchsorted(starts, tt, side="right")) - 1, 0)

    def speed_profile(tt: float) -> tuple[float, float]:
        i = segment(tt)
        prev = speeds[i - 1] if i > 0 else v0
        s = smoothstep(tt, starts[i], max(abs(speeds[i] - prev) / _ACCEL, 0.1))
        return prev + (speeds[i] - prev) * s, 0.0

    def curvature(tt: float) -> float:
        i = segment(tt)
        prev = ay[i - 1] / speeds[i - 1] ** 2 if i > 0 else 0.0
        cur = ay[i] / speeds[i] ** 2
        return prev + (cur - prev) * smoothstep(tt, starts[i], _BLEND)

    follow, rate = path_driver(p, curvature, kp=0.5, ki=0.5)
    wob = wobble(rng, 0.3 * _DEG, (0.13, 0.31, 0.57))

    def steering(tt: float, x: tuple[float, float, float, float]) -> float:
        return follow(tt, x) + wob(tt)

    return Scenario(
        "mixed",
        f"mixed calibration drive, {len(starts)} segments",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=steering,
        accel=speed_driver(speed_profile),
        driver_rate=rate,
        notes={"segments": float(len(starts))},
    )


def mixed_drive(
    config: Config,
    duration: float = 150.0,
    seed: int = 0,
    *,
    sensors: SensorParams | None = None,
    car: CarParams | None = None,
) -> MixedDrive:
    """Simulate the mixed drive; the frames through the profile's DBC (``sensors``: default offsets
    0.4 °/s yaw rate and, unlike the simulator's default, 1.0° steering, so that both must be found)."""
    import dataclasses

    sens = sensors or dataclasses.replace(SensorParams(), steering_wheel_angle_offset=1.0 * _DEG)
    car = CarParams() if car is None else car
    sc = mixed_scenario(config, duration, seed)
    traj = simulate(sc, car=car)
    truth = compute_truth(traj, config.classifier, config.loop.rate)
    frames = [
        (f.timestamp, f.arbitration_id, f.data, f.is_extended_id) for f in sensor_frames(traj, config, sens, seed=seed)
    ]
    return MixedDrive(sc, traj, truth, frames, sens)
