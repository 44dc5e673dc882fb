"""Parameter dataclasses shared by the functional core and the config loader.

Every field carries metadata used by :mod:`cvsi_can.config` for validation and by the
README's config reference: ``unit``, ``range`` (inclusive ``(lo, hi)``, ``None`` = open),
``choices`` and ``doc``.  SI units throughout (rad, rad/s, m/s, m/s², N/rad, kg, kg·m²).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


def meta(
    doc: str,
    unit: str = "",
    range: tuple[float | None, float | None] | None = None,  # noqa: A002
    choices: tuple[Any, ...] | None = None,
    positive: bool = False,
) -> dict[str, Any]:
    """Field metadata understood by the config loader."""
    return {"doc": doc, "unit": unit, "range": range, "choices": choices, "positive": positive}


@dataclass(frozen=True)
class VehicleParams:
    """Single-track model parameters (paper Eq. 1, Table 1 defaults: an Opel Omega).

    ``front_cornering_stiffness`` is the paper's effective c'F (steering compliance
    included), ``rear_cornering_stiffness`` its cR; both per axle.

    Every field has a physical range (metadata ``range``, enforced by the config loader, so a
    mistyped 1e308 or 5e-324 is a config error naming its key): road vehicles from a light
    quadricycle to a loaded truck.  Within them every quantity the core derives (vch², the
    reference model's coefficients, 1/(i_st l), 1/track) is finite and non-zero.  Code and
    tests may still build a VehicleParams outside them (the paper's c'F = cR = 0 case).
    """

    mass: float = field(
        default=1720.0, metadata=meta("vehicle mass m (a light quadricycle to a loaded truck)", "kg", (200.0, 60000.0))
    )
    yaw_inertia: float = field(default=2275.0, metadata=meta("moment of inertia about z, Jz", "kg*m^2", (50.0, 1.0e6)))
    front_cornering_stiffness: float = field(
        default=50000.0,
        metadata=meta("effective front axle cornering stiffness c'F (per axle)", "N/rad", (5000.0, 2.0e6)),
    )
    rear_cornering_stiffness: float = field(
        default=60000.0, metadata=meta("rear axle cornering stiffness cR (per axle)", "N/rad", (5000.0, 2.0e6))
    )
    cg_to_front_axle: float = field(
        default=1.30, metadata=meta("distance from the centre of gravity to the front axle, lF", "m", (0.2, 6.0))
    )
    cg_to_rear_axle: float = field(
        default=1.43, metadata=meta("distance from the centre of gravity to the rear axle, lR", "m", (0.2, 6.0))
    )
    steering_ratio: float = field(
        default=13.5, metadata=meta("steering gear ratio i_st (steering wheel / road wheel)", "", (5.0, 40.0))
    )
    track_width: float = field(
        default=1.50,
        metadata=meta("rear track width (the wheel-speed yaw rate, the simulator's wheel speeds)", "m", (0.8, 3.0)),
    )
    tyre_radius: float = field(
        default=0.31, metadata=meta("dynamic rolling radius (wheel speeds given in rad/s or rpm)", "m", (0.15, 1.2))
    )
    driven_axle: str = field(
        default="rear", metadata=meta("driven axle (speed from the non-driven axle)", choices=("front", "rear", "all"))
    )

    @property
    def wheelbase(self) -> float:
        """l = lF + lR."""
        return self.cg_to_front_axle + self.cg_to_rear_axle


@dataclass(frozen=True)
class EstimatorParams:
    """How v, δst, ψ̇, ÿ are conditioned and which estimator (Eq. 12 or 13) feeds vch²."""

    source: str = field(
        default="yaw_rate",
        metadata=meta(
            "measurement for vch2: yaw_rate (Eq. 12), lateral_accel (Eq. 13), or auto "
            "(yaw rate, falling back to lateral acceleration when the yaw rate is stale)",
            choices=("yaw_rate", "lateral_accel", "auto"),
        ),
    )
    speed_method: str = field(
        default="robust",
        metadata=meta(
            "vehicle speed from the four ABS wheel speeds: mean, non_driven (mean of the "
            "non-driven axle) or robust (median-anchored mean rejecting a locked or spinning wheel)",
            choices=("mean", "non_driven", "robust"),
        ),
    )
    wheel_speed_tolerance: float = field(
        default=0.15,
        metadata=meta(
            "robust speed: a wheel deviating more than this fraction from the median is rejected", "", (0.01, 1.0)
        ),
    )
    filter_cutoff: float = field(
        default=5.0,
        metadata=meta("first-order low-pass cut-off applied to δst, ψ̇, ÿ and v before Eq. 12/13", "Hz", (0.05, 50.0)),
    )
    yaw_rate_offset_learning: bool = field(
        default=True, metadata=meta("learn the yaw-rate sensor offset while standing still or driving straight")
    )
    yaw_rate_offset_time_constant: float = field(
        default=20.0, metadata=meta("time constant of the yaw-rate offset learner", "s", (0.5, 3600.0))
    )
    yaw_rate_offset_limit: float = field(
        default=0.05,
        metadata=meta("largest yaw-rate offset the learner will accept (about 3 deg/s)", "rad/s", (0.0, 0.5)),
    )
    yaw_rate_offset_steering_limit: float = field(
        default=0.035,
        metadata=meta(
            "the offset is learned only while |steering wheel angle| is below this (about 2 deg) "
            "or the car stands still",
            "rad",
            (0.0, 0.5),
        ),
    )
    reference_lag: float = field(
        default=0.05,
        metadata=meta(
            "phase compensation of the dynamic reference: a second reference gets the steering wheel angle "
            "through a first-order lag of this time constant plus reference_relaxation_length / v (steering "
            "column and assist, the yaw sensor's filter and ECU latency beyond the steering sensor's); an "
            "unstable class must hold against both references",
            "s",
            (0.0, 0.5),
        ),
    )
    reference_relaxation_length: float = field(
        default=0.5,
        metadata=meta(
            "tyre relaxation length of that lag: side forces build over this rolled distance (0.3-1 m on road tyres)",
            "m",
            (0.0, 3.0),
        ),
    )
    kinematic: bool = field(
        default=True,
        metadata=meta(
            "use the kinematic sideslip rate a_y/v - yaw rate (and the wheel-speed yaw rate) to confirm an "
            "unstable class, raise one early, and veto a yaw-rate sensor the other two contradict"
        ),
    )
    sideslip_leak_time: float = field(
        default=2.0,
        metadata=meta(
            "leakage time constant of the integral of the sideslip rate (the sideslip estimate): "
            "bounds the drift of a lateral-acceleration offset or a road bank",
            "s",
            (0.1, 30.0),
        ),
    )
    lateral_accel_offset_time_constant: float = field(
        default=10.0,
        metadata=meta(
            "time constant of the lateral-acceleration offset (sensor offset, road bank) learnt on straights",
            "s",
            (0.5, 3600.0),
        ),
    )
    lateral_accel_offset_limit: float = field(
        default=1.0,
        metadata=meta("largest lateral-acceleration offset the learner accepts (a 6 deg bank)", "m/s^2", (0.0, 3.0)),
    )


@dataclass(frozen=True)
class ClassifierParams:
    """Decision logic thresholds (paper Table 2, docs/method.md §6)."""

    v_min: float = field(default=2.0, metadata=meta("below this speed CVSI is not available", "m/s", (0.0, 30.0)))
    steering_wheel_angle_limit: float = field(
        default=0.087, metadata=meta("δst,Lim: straight run below, cornering above (steering wheel)", "rad", (0.0, 1.0))
    )
    yaw_rate_threshold: float = field(
        default=0.1, metadata=meta("ψ̇_thr: yaw rate that makes a straight run unstable (µ-split)", "rad/s", (0.0, 2.0))
    )
    neutral_band: float = field(default=0.1, metadata=meta("ε: |q| <= ε is neutral steer", "", (0.0, 0.9)))
    high_oversteer_band: float = field(
        default=0.25, metadata=meta("η: -(1+η) <= q <= -1/(1+η) is high oversteer", "", (0.01, 2.0))
    )
    reference: str = field(
        default="dynamic",
        metadata=meta(
            "what the measured yaw rate is compared with: dynamic (the vehicle's linear model run on "
            "the steering wheel angle: the quasi-steady-state guard for fast steering) or static "
            "(the paper's kinematic v*delta/(i_st*l) alone)",
            choices=("dynamic", "static"),
        ),
    )
    excitation_floor: float = field(
        default=0.035,
        metadata=meta(
            "minimum excitation: vch2 is evaluated only when |reference yaw rate| or |yaw rate| reaches this "
            "(about 2 deg/s; a_y/v for the lateral-acceleration estimator), and a measured yaw rate below it "
            "is not trusted for its sign",
            "rad/s",
            (0.0, 1.0),
        ),
    )
    unstable_yaw_rate_margin: float = field(
        default=0.05,
        metadata=meta(
            "high oversteer / break-away need the yaw rate to differ from the reference by at least this",
            "rad/s",
            (0.0, 1.0),
        ),
    )
    band_hysteresis: float = field(
        default=0.03, metadata=meta("hysteresis on every band edge of q (docs/method.md §6 table)", "", (0.0, 0.5))
    )
    steering_wheel_angle_hysteresis: float = field(
        default=0.01, metadata=meta("hysteresis on δst,Lim (straight run <-> cornering)", "rad", (0.0, 0.5))
    )
    yaw_rate_threshold_hysteresis: float = field(
        default=0.02, metadata=meta("hysteresis on ψ̇_thr (straight run stable <-> µ-split)", "rad/s", (0.0, 1.0))
    )
    recovery_yaw_acceleration: float = field(
        default=0.2,
        metadata=meta(
            "a new unstable verdict is held while |yaw rate| falls faster than this (a restoring yaw moment: "
            "the car follows the steering, later than the references; a straight-run yaw dying out), and the "
            "sideslip envelope or a slide then raise nothing before q does",
            "rad/s^2",
            (0.0, 100.0),
        ),
    )
    straight_yaw_time: float = field(
        default=1.0,
        metadata=meta(
            "persistent yaw: with the steering wheel straight for this long, the yaw the last steering input "
            "built, still at straight_yaw_ratio of its peak and unexplained by psi_thr, is the car yawing without "
            "steering input, -1, even while it falls and without kinematic confirmation (a stable car's yaw dies "
            "out with its yaw mode, 2/a1 = 0.29 s for Table 1 at 80 km/h; FMVSS 126 judges it 1.0 s after the "
            "steer ends); 0 = off",
            "s",
            (0.0, 10.0),
        ),
    )
    straight_yaw_ratio: float = field(
        default=0.35,
        metadata=meta(
            "persistent yaw: the share of its peak (the largest |yaw rate| while the wheel was turned, since the "
            "yaw last changed sign) the yaw rate must still have after straight_yaw_time on a straight wheel "
            "(FMVSS 126: at most 35 % 1.0 s after the completion of steer; a linear Table 1 car at 80 km/h: 3 %)",
            "",
            (0.0, 1.0),
        ),
    )
    sideslip_rate_confirm: float = field(
        default=0.04,
        metadata=meta(
            "kinematic confirmation: the car turns away from its path when its yaw rate exceeds a_y/v by this "
            "(in the direction of the yaw) ...",
            "rad/s",
            (0.0, 2.0),
        ),
    )
    sideslip_rate_share: float = field(
        default=0.6,
        metadata=meta(
            "... and by at least this share of the yaw rate (a hard lane change: up to ~0.5, a µ-split yaw: ~0.8)",
            "",
            (0.0, 1.0),
        ),
    )
    sideslip_rate_time: float = field(
        default=0.6,
        metadata=meta(
            "... or by sideslip_rate_confirm for this long (a slow divergence; in a 0.5 Hz slalom it lasts 0.5 s)",
            "s",
            (0.0, 5.0),
        ),
    )
    envelope_slope: float = field(
        default=4.0,
        metadata=meta("k of the beta-beta-rate stability envelope |beta_rate + k*beta| <= c", "1/s", (0.0, 50.0)),
    )
    envelope_limit: float = field(
        default=0.6,
        metadata=meta(
            "c of that envelope: beyond it (and diverging) an unstable class is raised without waiting for q",
            "rad/s",
            (0.01, 5.0),
        ),
    )
    envelope_sideslip: float = field(
        default=0.087,
        metadata=meta("the envelope raises only once the sideslip estimate reached this (5 deg)", "rad", (0.0, 0.5)),
    )
    yaw_rate_cross_check: float = field(
        default=0.05,
        metadata=meta(
            "the yaw-rate sensor is contradicted when it differs from the rear-wheel-speed yaw rate by more than "
            "this and the wheels are closer to a_y/v than it is (by half of this)",
            "rad/s",
            (0.005, 1.0),
        ),
    )
    unstable_dwell: float = field(
        default=0.05,
        metadata=meta(
            "an unstable class (-1, 4, 5) is reported only after its condition held this long", "s", (0.0, 1.0)
        ),
    )
    confirmed_dwell: float = field(
        default=0.02,
        metadata=meta(
            "... or, for -1 (mu-split), this long while the kinematic sideslip rate confirms it "
            "(two independent measurements agree)",
            "s",
            (0.0, 1.0),
        ),
    )
    mu_split_acceleration: float = field(
        default=1.5,
        metadata=meta(
            "the mu-split fast path (confirmed_dwell, the input filter's delay taken back from the yaw rate) "
            "only while the car brakes or accelerates at least this (the paper's -1: braking or accelerating "
            "on mu-split)",
            "m/s^2",
            (0.0, 20.0),
        ),
    )
    divergence_yaw_acceleration: float = field(
        default=0.2,
        metadata=meta(
            "divergence test: break-away without waiting for q when the yaw rate exceeds every neutral-steer "
            "reference by unstable_yaw_rate_margin, grows at least this fast and the body turns away from its path",
            "rad/s^2",
            (0.0, 20.0),
        ),
    )


@dataclass(frozen=True)
class LoopParams:
    """The fixed-step real-time loop."""

    rate: float = field(
        default=100.0, metadata=meta("tick rate of the loop (one CVSI_Status frame per tick)", "Hz", (10.0, 1000.0))
    )
    stale_factor: float = field(
        default=3.0, metadata=meta("an input is stale after this many of its DBC cycle times", "", (1.0, 100.0))
    )


@dataclass(frozen=True)
class BusParams:
    """Bus defaults; explicit CLI flags win, unset keys fall back to python-can's own config."""

    interface: str = field(
        default="", metadata=meta("python-can interface (socketcan, virtual, ...); empty = python-can config")
    )
    channel: str = field(default="", metadata=meta("channel (can0, vcan0, ...); empty = python-can config"))
    bitrate: int = field(
        default=0, metadata=meta("bitrate in bit/s; 0 = leave the interface as it is", "bit/s", (0, 8_000_000))
    )
    receive_own_messages: bool = field(default=False, metadata=meta("also receive the frames this process sends"))


@dataclass(frozen=True)
class OutputParams:
    """The CVSI_Status output frame."""

    enabled: bool = field(default=True, metadata=meta("send CVSI_Status on the bus (false = listen only)"))
    dbc: str = field(
        default="cvsi.dbc",
        metadata=meta("DBC holding the output message (relative to the config file, or a shipped DBC)"),
    )
    message: str = field(default="CVSI_Status", metadata=meta("output message name in that DBC"))
    can_id: int = field(
        default=-1, metadata=meta("override the message's CAN ID; -1 = the DBC's", "", (-1, 0x1FFFFFFF))
    )
    data_id: int = field(default=-1, metadata=meta("CRC data ID; -1 = the frame's CAN ID", "", (-1, 0xFFFF)))


# The input vocabulary, defined here once (core, decoder, encoder, daemon, monitor and config
# import it).  A *quantity* is one input signal of the profile; its *group* is what CVSI_Status
# has one status bit for and what units (UNITS) and plausibility limits are given for: the four
# wheel speeds share the group ``wheel_speed``, every other quantity is its own group.
QUANTITY_GROUP: dict[str, str] = {
    "steering_wheel_angle": "steering_wheel_angle",
    "wheel_speed_fl": "wheel_speed",
    "wheel_speed_fr": "wheel_speed",
    "wheel_speed_rl": "wheel_speed",
    "wheel_speed_rr": "wheel_speed",
    "yaw_rate": "yaw_rate",
    "lateral_accel": "lateral_accel",
}

QUANTITIES: tuple[str, ...] = tuple(QUANTITY_GROUP)

# CVSI_Status status-bit signal suffix per group (Stale<suffix>, Implausible<suffix> in dbc/cvsi.dbc)
STATUS_BIT_SUFFIX: dict[str, str] = {
    "steering_wheel_angle": "SteeringWheelAngle",
    "wheel_speed": "WheelSpeed",
    "yaw_rate": "YawRate",
    "lateral_accel": "LateralAccel",
}

_GROUP_OF = {**QUANTITY_GROUP, **{g: g for g in QUANTITY_GROUP.values()}}


def group_of(name: str) -> str:
    """The group of an input quantity (``wheel_speed_fl`` -> ``wheel_speed``); a group is its own."""
    try:
        return _GROUP_OF[name]
    except KeyError:
        raise ValueError(f"unknown input quantity {name!r}; expected one of {', '.join(QUANTITIES)}") from None


UNITS: dict[str, tuple[str, ...]] = {
    "steering_wheel_angle": ("deg", "rad"),
    "wheel_speed": ("km/h", "m/s", "mph", "rad/s", "rpm"),
    "yaw_rate": ("deg/s", "rad/s"),
    "lateral_accel": ("m/s^2", "g"),
}


@dataclass(frozen=True)
class QualitySource:
    """A quality / validity signal that says whether a quantity's value can be used.

    ``quality = { signal = "YAW_QF", ok = [3] }``: in every frame of the quantity's message,
    the raw value of ``signal`` must be one of ``ok``; otherwise the quantity is implausible
    (not held as a value; not an alarm).  Typical: a yaw sensor's quality field (3 = OK,
    1 = no data, 0 = faulty), a steering sensor's "not initialised" bit at power-up.
    """

    signal: str = field(
        default="", metadata=meta("quality/validity signal in the same message; empty = none (docs/configuration.md)")
    )
    ok: tuple[int, ...] = field(
        default=(), metadata=meta("raw values of that signal meaning the value is usable (e.g. [3])")
    )


@dataclass(frozen=True)
class SignalSource:
    """Where one physical quantity comes from on the bus.

    ``signal`` may list several DBC signals whose physical values are summed (Toyota's
    STEER_ANGLE + STEER_FRACTION).  ``sign_signal`` names a separate sign bit (VW's
    ``LWI_VZ_Lenkradwinkel``): when it equals ``sign_negative_value`` the value is negated.
    ``sign`` maps the car's convention onto ISO 8855 (-1 flips the axis).
    """

    enabled: bool = field(
        default=True, metadata=meta("false removes this quantity inherited from the profile (a car without it)")
    )
    message: str = field(default="", metadata=meta("DBC message name"))
    signal: tuple[str, ...] = field(
        default=(), metadata=meta("DBC signal name, or a list of names whose values are summed")
    )
    unit: str = field(
        default="",
        metadata=meta("unit of the signal on the bus (deg, rad, km/h, m/s, mph, rad/s, rpm, deg/s, m/s^2, g)"),
    )
    sign: int = field(default=1, metadata=meta("+1 if the bus already follows ISO 8855, -1 to flip", choices=(1, -1)))
    sign_signal: str = field(default="", metadata=meta("separate sign-bit signal; empty = none"))
    sign_negative_value: int = field(default=1, metadata=meta("raw value of sign_signal meaning negative"))
    dbc: str = field(default="", metadata=meta("DBC file for this signal; empty = [signals].dbc"))
    counter_signal: str = field(
        default="",
        metadata=meta(
            "alive-counter signal of this quantity's message (VW: LWI_BZ); empty = [signals].counter_signal "
            "(a name the message does not have skips the check for it)"
        ),
    )
    crc_signal: str = field(
        default="", metadata=meta("CRC signal of this quantity's message; empty = [signals].crc_signal")
    )
    timeout: float = field(
        default=0.0,
        metadata=meta(
            "staleness timeout; 0 = stale_factor x the DBC cycle time (none in the DBC: 0.5 s until "
            "measured, then stale_factor x the measured cycle)",
            "s",
            (0.0, 60.0),
        ),
    )
    invalid: tuple[int, ...] = field(
        default=(),
        metadata=meta(
            "raw values of the signal(s) that are no measurement (beside the DBC value-table names of "
            "docs/configuration.md); rejected as sna"
        ),
    )
    quality: QualitySource = field(default_factory=QualitySource)


@dataclass(frozen=True)
class SignalsParams:
    """The signal profile: which DBC signals carry the inputs."""

    dbc: str = field(
        default="cvsi.dbc", metadata=meta("default DBC for every input (relative to the config file, or a shipped DBC)")
    )
    counter_signal: str = field(
        default="Counter",
        metadata=meta('name of the alive-counter signal, checked where a message has it; "" = no counter check'),
    )
    crc_signal: str = field(
        default="CRC", metadata=meta("name of the CRC-8/SAE-J1850 signal, checked where a message has it")
    )
    max_counter_jump: int = field(
        default=3,
        metadata=meta(
            "largest accepted alive-counter step (1 = no frame may be lost; as AUTOSAR E2E MaxDeltaCounter); "
            "a repeat (duplicate) or a step back (reordered) is always rejected",
            range=(1, 14),
        ),
    )
    sources: dict[str, SignalSource] = field(
        default_factory=dict, metadata=meta("per-quantity sources (the sub-tables)")
    )
