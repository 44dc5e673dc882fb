"""Small value types shared by the core and the shell."""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Final, NamedTuple

from .record import Record

__all__ = ["INPUT_GROUPS", "Cvsi", "EstimatorKind", "Evidence", "Sample", "TickOutput"]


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


class Evidence(IntEnum):
    """What the kinematic sideslip rate β̇ = a_y/v − ψ̇ says about the car (docs/theory.md §4).

    The second, parameter-free indicator beside the model-based q: a car that breaks away
    rotates away from its path (β̇ and β grow); a car whose yaw merely lags its steering
    does not.
    """

    UNAVAILABLE = 0  # a_y or ψ̇ missing or implausible, or too slow: the model-based logic alone
    NONE = 1  # no divergence: an unstable class from q is not raised (Transient instead)
    CONFIRMS = 2  # the car rotates away from its path: an unstable class from q is raised
    STRONG = 3  # outside the β–β̇ envelope: unstable even where q does not (yet) say so
    CONTRADICTED = 4  # ψ̇ disagrees with both a_y/v and the wheel-speed yaw rate: the yaw sensor is wrong

    @property
    def confirms(self) -> bool:
        return self is Evidence.CONFIRMS or self is Evidence.STRONG


# Status-bit groups of CVSI_Status: the four wheel speeds share one bit.
INPUT_GROUPS: tuple[str, ...] = ("steering_wheel_angle", "wheel_speed", "yaw_rate", "lateral_accel")


_EMPTY: frozenset[str] = frozenset()


class Sample(NamedTuple):
    """One decoded physical value (SI, ISO 8855) with its receive timestamp.

    A NamedTuple, not a frozen dataclass: it is built once per decoded signal on the hot
    path, and a frozen dataclass's ``__init__`` cost 1.2-1.7 µs against ~0.5 µs here.
    """

    quantity: str
    value: float
    timestamp: float


class TickOutput(Record):
    """What the core concluded at one tick; the encoder turns it into CVSI_Status.

    Values are the conditioned ones the classifier used (SI); NaN when unknown.  Immutable
    (a :class:`~cvsi_can.record.Record`: built every tick by the compiled core).
    """

    _fields = (
        "time",
        "valid",
        "cvsi",
        "vch2",
        "q",
        "speed",
        "steering_wheel_angle",
        "yaw_rate",
        "lateral_accel",
        "estimator",
        "stale",
        "implausible",
        "transient",
        "low_excitation",
        "sideslip_rate",
        "sideslip",
        "evidence",
    )

    def __init__(
        self,
        time: float,
        valid: bool,
        cvsi: Cvsi | None,
        vch2: float | None,
        q: float | None,
        speed: float = math.nan,
        steering_wheel_angle: float = math.nan,
        yaw_rate: float = math.nan,
        lateral_accel: float = math.nan,
        estimator: EstimatorKind = EstimatorKind.NONE,
        stale: frozenset[str] = _EMPTY,
        implausible: frozenset[str] = _EMPTY,
        transient: bool = False,
        low_excitation: bool = False,
        sideslip_rate: float = math.nan,
        sideslip: float = math.nan,
        evidence: Evidence = Evidence.UNAVAILABLE,
    ) -> None:
        self.time: Final[float] = time
        self.valid: Final[bool] = valid
        self.cvsi: Final[Cvsi | None] = cvsi
        self.vch2: Final[float | None] = vch2
        self.q: Final[float | None] = q
        self.speed: Final[float] = speed
        self.steering_wheel_angle: Final[float] = steering_wheel_angle
        self.yaw_rate: Final[float] = yaw_rate
        self.lateral_accel: Final[float] = lateral_accel
        self.estimator: Final[EstimatorKind] = estimator
        self.stale: Final[frozenset[str]] = stale
        self.implausible: Final[frozenset[str]] = implausible
        self.transient: Final[bool] = transient
        self.low_excitation: Final[bool] = low_excitation
        self.sideslip_rate: Final[float] = sideslip_rate  # β̇ = a_y/v − ψ̇ (rad/s), NaN when unavailable
        self.sideslip: Final[float] = sideslip  # its leaky integral, an estimate of the change of β (rad)
        self.evidence: Final[Evidence] = evidence
