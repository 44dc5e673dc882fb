"""A mixed calibration drive on the simulator: straights and curves both ways at changing speeds.

What the calibration's accuracy tests and ``benchmarks/calibrate_accuracy.py`` drive: the
kind of country-road drive a user would record for ``cvsi-can calibrate``.  4 s standing
still (the yaw-rate sensor's offset shows undisguised), then the seed draws the segments —
straights of 7–14 s, curves of 5–12 s at 1–3.5 m/s² to either side — and a new target speed
(12–30 m/s, within 8 m/s of the last) on every straight, reached at a mean 1.5 m/s²; curves
are driven at a constant speed.  The steering is the simulator's path follower (the linear
model's feed-forward plus a PI on the yaw-rate error) with a driver's small irregular
corrections on top; the car is the simulator's real car (:class:`cvsi_can.sim.vehicle.CarParams`:
tyre lag, steering compliance, load transfer).
"""

from __future__ import annotations

import bisect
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
_STANDSTILL = 4.0  # s standing before driving off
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
    # segments: start, lateral acceleration (signed; 0 = straight), target speed.  The drive
    # starts standing (the yaw-rate sensor's offset shows undisguised) and drives off.
    starts: list[float] = [0.0]
    ay: list[float] = [0.0]
    speeds: list[float] = [0.0]
    t = _STANDSTILL
    straight = True
    v = float(rng.uniform(12.0, 30.0))
    while t < duration:
        starts.append(t)
        if straight:
            # a new speed on every straight (within 8 m/s of the last); curves keep it, as a
            # driver brakes before the bend, not in it
            v = float(np.clip(v + rng.uniform(-8.0, 8.0), 12.0, 30.0))
            ramp = abs(v - speeds[-1]) / _ACCEL
            speeds.append(v)
            ay.append(0.0)
            t += max(float(rng.uniform(7.0, 14.0)), ramp + 3.0)
        else:
            speeds.append(v)
            ay.append(float(rng.choice((-1.0, 1.0)) * rng.uniform(1.0, 3.5)))
            t += float(rng.uniform(5.0, 12.0))
        straight = not straight
    v0 = speeds[0]
    kappa = [a / (sp * sp) if a else 0.0 for a, sp in zip(ay, speeds, strict=True)]

    def segment(tt: float) -> int:
        return max(bisect.bisect_right(starts, tt) - 1, 0)

    def speed_profile(tt: float) -> tuple[float, float]:
        i = segment(tt)
        prev = speeds[i - 1] if i > 0 else v0
        s = smoothstep(tt, starts[i], max(abs(speeds[i] - prev) / _ACCEL, 0.1))
        return prev + (speeds[i] - prev) * s, 0.0

    def curvature(tt: float) -> float:
        i = segment(tt)
        prev = kappa[i - 1] if i > 0 else 0.0
        return prev + (kappa[i] - prev) * smoothstep(tt, starts[i], _BLEND)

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
    # 2 ms RK4 steps: the fastest dynamics here (tyre lag σ/v ≥ 17 ms, steering 20 ms) are
    # integrated as well as at 1 ms, at half the cost
    traj = simulate(sc, car=car, step=0.002)
    truth = compute_truth(traj, config.classifier, config.loop.rate)
    frames = [
        (f.timestamp, f.arbitration_id, f.data, f.is_extended_id) for f in sensor_frames(traj, config, sens, seed=seed)
    ]
    return MixedDrive(sc, traj, truth, frames, sens)


def true_values(
    md: MixedDrive, config: Config, used_windows: list[tuple[int, float]], window: float = 1.0
) -> dict[str, float]:
    """What a perfect calibration of ``md`` reports: the sensors' offsets and i_st·vch² of the car.

    The simulated car's vch² is the secant one of :mod:`cvsi_can.sim.truth` and moves with the
    lateral and longitudinal load; the reference is its average over the windows the fit used,
    weighted as the fit weighs them (the squared sensitivity of ψ̇ to b = i_st l / vch²), on 1/vch².
    """
    p = config.vehicle
    tr = md.truth
    il = p.steering_ratio * p.wheelbase
    num = den = 0.0
    for _, t0 in used_windows:
        m = (tr.time >= t0) & (tr.time < t0 + window)
        if not m.any():
            continue
        v = float(tr.speed[m].mean())
        d = float(tr.steering_wheel_angle[m].mean())
        b = float(np.mean(il / tr.vch2[m]))
        sens = (v**3 * d / (il + b * v * v) ** 2) ** 2
        num += sens * b
        den += sens
    b_ref = num / den if den > 0 else math.nan
    return {
        "steering_ratio_x_vch2": p.steering_ratio * il / b_ref if b_ref > 0 else math.nan,
        "vch2": il / b_ref if b_ref > 0 else math.nan,
        "yaw_rate_offset": md.sensors.yaw_rate_offset,
        "steering_offset": md.sensors.steering_wheel_angle_offset,
    }
