"""A mixed drive on which the rear axle loses grip part-way: the online learner's tracking test.

The drive is :func:`cvsi_can.calibrate.mixed.mixed_scenario` (straights and curves both ways
at 12–30 m/s, up to 3.5 m/s²).  At ``drop_time`` the rear axle's cornering stiffness falls to
``factor`` (0.7: a 30 % rear-grip drop in the tyres' linear range, which is what vch² of
Eq. 11 is made of — a worn or under-inflated rear, a wet road's lower stiffness); its
friction limit falls to ``mu_factor`` (default 1: kept, so that the drive's curves stay below
the limit; 0.7 with the same curves spins the car, where nothing quasi-steady is left to
learn from).  The default vehicle (Eq. 11: vch² = 625 m²/s²) then oversteers, cR lR < c'F lF:
vch² = −1840 m²/s², critical speed 43 m/s, above the drive's 30 m/s, so it stays stable.

The simulator's vehicle is fixed for a run, so the drive is simulated in two parts, the
second starting from the first one's final state (tyres, steering and pitch settled on it, as
:func:`~cvsi_can.sim.vehicle.simulate` starts every run), then joined; the truth and the
sensor frames are computed on the joined trajectory, so ``vch2_true`` (secant stiffnesses)
shows the drop where it happens.  A new file beside the scenarios (sim/scenarios.py is
left as it is); used by tests/test_learner.py and benchmarks/online_learner.py.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from ..calibrate.mixed import MixedDrive, mixed_scenario
from ..config import Config
from .sensors import SensorParams, sensor_frames
from .truth import compute_truth
from .vehicle import CarParams, Road, Scenario, State, Trajectory, simulate

__all__ = ["grip_drop_drive"]

STEP = 0.002  # s: the mixed drive's integration step (cvsi_can.calibrate.mixed)


def _shifted(f: Callable[[float, State], float], t0: float) -> Callable[[float, State], float]:
    return lambda t, x: f(t + t0, x)


def _join(a: Trajectory, b: Trajectory, t0: float) -> Trajectory:
    """``a`` then ``b`` (whose clock starts at ``t0``), without ``b``'s first sample (= a's last)."""
    arrays: dict[str, Any] = {}
    for f in dataclasses.fields(Trajectory):
        x = getattr(a, f.name)
        if isinstance(x, np.ndarray):
            y = getattr(b, f.name)
            arrays[f.name] = np.concatenate((x, y[1:] + t0 if f.name == "t" else y[1:]))
    return dataclasses.replace(a, **arrays)


def grip_drop_drive(
    config: Config,
    duration: float = 120.0,
    seed: int = 0,
    *,
    drop_time: float = 60.0,
    factor: float = 0.7,
    mu_factor: float = 1.0,
    sensors: SensorParams | None = None,
    car: CarParams | None = None,
) -> MixedDrive:
    """The mixed drive of ``seed`` with the rear grip down to ``factor`` from ``drop_time`` on."""
    if not 0.0 < drop_time < duration:
        raise ValueError(f"drop_time must lie inside the drive (0, {duration}), got {drop_time!r}")
    sens = sensors or SensorParams()
    car = CarParams() if car is None else car
    sc = mixed_scenario(config, duration, seed)
    first = simulate(sc, duration=drop_time, step=STEP, car=car)
    p2 = dataclasses.replace(sc.vehicle, rear_cornering_stiffness=factor * sc.vehicle.rear_cornering_stiffness)
    rear = Road.axles(1.0, mu_factor)
    end: State = (float(first.vx[-1]), float(first.vy[-1]), float(first.yaw_rate[-1]), float(first.z[-1]))
    second_sc = Scenario(
        sc.name,
        sc.description + f", rear grip x{factor:g} from {drop_time:g} s",
        duration - drop_time,
        p2,
        end,
        steering=_shifted(sc.steering, drop_time),
        accel=_shifted(sc.accel, drop_time),
        road=lambda t, x: rear,
        driver_rate=_shifted(sc.driver_rate, drop_time),
        notes={**sc.notes, "drop_time": drop_time, "factor": factor},
    )
    second = simulate(second_sc, step=STEP, car=car)
    traj = _join(first, second, drop_time)
    truth = compute_truth(traj, config.classifier, config.loop.rate)
    frames = [
        (f.timestamp, f.arbitration_id, f.data, f.is_extended_id) for f in sensor_frames(traj, config, sens, seed=seed)
    ]
    return MixedDrive(second_sc, traj, truth, frames, sens)
