"""Small value types shared by the core and the shell."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

__all__ = ["INPUT_GROUPS", "Cvsi", "EstimatorKind", "Sample", "TickOutput"]


class Cvsi(IntEnum):
    """Characteristic Velocity Stability Indicator (paper Table 3)."""

    STRAIGHT_UNSTABLE = -1  # braking/accelerating on µ-split
    STRAIGHT_STABLE = 0
    UNDERSTEER = 1
    NEUTRAL = 2
    OVERSTEER = 3
    HIGH_OVERSTEER = 4  # indifferent
    BREAK_AWAY = 5

    @property
    def unstable(self) -> bool:
        return self in (Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY)

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", " ")


class EstimatorKind(IntEnum):
    """Which measurement fed vch² (CVSI_Status.Estimator)."""

    NONE = 0
    YAW_RATE = 1  # Eq. 12
    LATERAL_ACCEL = 2  # Eq. 13


# Status-bit groups of CVSI_Status: the four wheel speeds share one bit.
INPUT_GROUPS: tuple[str, ...] = ("steering_wheel_angle", "wheel_speed", "yaw_rate", "lateral_accel")


class Sample(NamedTuple):
    """One decoded physical value (SI, ISO 8855) with its receive timestamp.

    A NamedTuple, not a frozen dataclass: it is built once per decoded signal on the hot
    path, and a frozen dataclass's ``__init__`` cost 1.2-1.7 µs against ~0.5 µs here.
    """

    quantity: str
    value: float
    timestamp: float


@dataclass(frozen=True)
class TickOutput:
    """What the core concluded at one tick; the encoder turns it into CVSI_Status.

    Values are the conditioned ones the classifier used (SI); NaN when unknown.
    """

    time: float
    valid: bool
    cvsi: Cvsi | None
    vch2: float | None
    q: float | None
    speed: float = math.nan
    steering_wheel_angle: float = math.nan
    yaw_rate: float = math.nan
    lateral_accel: float = math.nan
    estimator: EstimatorKind = EstimatorKind.NONE
    stale: frozenset[str] = field(default_factory=frozenset)
    implausible: frozenset[str] = field(default_factory=frozenset)
    transient: bool = False
    low_excitation: bool = False
