"""Vehicle simulator: nonlinear single-track model, scenarios, sensors on the DBC, ground truth.

    drive = simulate_drive(config, "slalom", seed=1)
    drive.frames   # input frames (timestamp s, CAN ID, payload), as the car's ECUs send them
    drive.truth    # per monitor tick: the class the car is really in (docs/method.md §7 truth CSV)

The pieces are pure (:mod:`.tyres`, :mod:`.vehicle`, :mod:`.scenarios`, :mod:`.sensors`,
:mod:`.truth`); :func:`write_log` and :func:`write_truth` are the only I/O (atomic files).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from ..config import Config
from .scenarios import SCENARIOS, UNSTABLE_SCENARIOS, build_scenario, scenario_names
from .sensors import Frame, SensorError, SensorParams, sensor_frames
from .truth import NOT_AVAILABLE, TRUTH_COLUMNS, UNSTABLE_CLASSES, Truth, compute_truth, truth_csv_lines
from .tyres import TyreParams
from .vehicle import CarParams, Road, Scenario, Trajectory, simulate

__all__ = [
    "NOT_AVAILABLE",
    "SCENARIOS",
    "TRUTH_COLUMNS",
    "UNSTABLE_CLASSES",
    "UNSTABLE_SCENARIOS",
    "CarParams",
    "Drive",
    "Frame",
    "Road",
    "Scenario",
    "SensorError",
    "SensorParams",
    "Trajectory",
    "Truth",
    "TyreParams",
    "build_scenario",
    "compute_truth",
    "scenario_names",
    "sensor_frames",
    "simulate",
    "simulate_drive",
    "truth_csv_lines",
    "write_log",
    "write_truth",
]


@dataclass(frozen=True)
class Drive:
    """One simulated drive: what happened (trajectory, truth) and what the bus saw (frames)."""

    scenario: Scenario
    seed: int
    trajectory: Trajectory
    truth: Truth
    frames: list[Frame]

    @property
    def duration(self) -> float:
        return float(self.trajectory.t[-1])


def simulate_drive(
    config: Config,
    scenario: str,
    *,
    duration: float | None = None,
    seed: int = 0,
    sensors: SensorParams | None = None,
    tyre: TyreParams | None = None,
    car: CarParams | None = None,
) -> Drive:
    """Simulate ``scenario`` for the configured vehicle; frames through the profile's DBC.

    ``car`` (default :class:`CarParams`: a real car's tyre lag, steering and load transfer);
    ``CarParams.ideal()`` is the paper's linear world.
    """
    car = CarParams() if car is None else car
    sc = build_scenario(scenario, config.vehicle, duration=duration, seed=seed, car=car)
    traj = simulate(sc, tyre=tyre, car=car)
    truth = compute_truth(traj, config.classifier, config.loop.rate)
    frames = sensor_frames(traj, config, sensors, seed=seed)
    return Drive(sc, seed, traj, truth, frames)


def write_log(
    path: str | os.PathLike[str], frames: list[Frame], *, channel: str = "vcan0", time_offset: float = 0.0
) -> None:
    """candump ``-L`` log of ``frames`` (atomic: temp file + rename)."""
    from ..io.candump import CandumpWriter

    with CandumpWriter(path, channel=channel) as w:
        for f in frames:
            w.write_frame(f.timestamp + time_offset, f.arbitration_id, f.data, is_extended_id=f.is_extended_id)


def write_truth(path: str | os.PathLike[str], truth: Truth, *, time_offset: float = 0.0) -> None:
    """docs/method.md §7 truth CSV (atomic: temp file + rename)."""
    from ..io.candump import AtomicFile

    with AtomicFile(path) as f:
        f.write("\n".join(truth_csv_lines(truth, time_offset)) + "\n")
