"""The one monitor step shared by daemon, replay and bench (docs/ARCHITECTURE.md).

``decode -> sample & hold -> staleness / plausibility -> conditioning -> estimator ->
classifier -> encode``.

Two layers:

* :func:`step` — the pure functional core: (state, one tick's held inputs) -> (state,
  :class:`~cvsi_can.types.TickOutput`).  Plain floats only: replay calls it ~100k times.
* :class:`MonitorCore` — the thin imperative wrapper: owns the :class:`Decoder` /
  :class:`Encoder`, holds the latest sample per quantity with its timestamp, decides
  staleness and plausibility at each tick and counts what happened (:attr:`stats`).

Deterministic: no clock and no randomness; the same frames and tick instants give the same
output bytes.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Any

from .classifier import ClassifierInput, ClassifierState, classify
from .config import Config
from .estimator import (
    REFERENCE_SETTLE_TIME,
    ReferenceState,
    ReferenceVehicle,
    YawOffsetState,
    lowpass_alpha,
    reference_step,
    vehicle_speed,
    yaw_rate_offset_step,
)
from .io.dbc import Decoder, Encoder
from .params import QUANTITIES
from .types import EstimatorKind, Sample, TickOutput

__all__ = [
    "BABBLE_FACTOR",
    "BABBLE_MARGIN",
    "DEFAULT_TIMEOUT",
    "PLAUSIBLE_LIMITS",
    "PLAUSIBLE_RATES",
    "STUCK_MOTION",
    "STUCK_TIME",
    "MonitorCore",
    "StepContext",
    "StepInputs",
    "StepState",
    "step",
]

_NAN = math.nan
_isfinite = math.isfinite
_WHEELS = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
_EMPTY: frozenset[str] = frozenset()

# staleness timeout (s) of a quantity whose DBC message gives no cycle time
DEFAULT_TIMEOUT = 0.5

# |value| beyond which a decoded input is physically implausible for a road car (SI).  The
# DBC ranges catch a corrupt raw value; these catch a wrong profile (unit, scale, sign bit)
# and a sensor that is plainly broken.
PLAUSIBLE_LIMITS: dict[str, tuple[float, float]] = {
    "steering_wheel_angle": (-15.0, 15.0),  # rad, ~860 deg: beyond any steering lock
    "wheel_speed": (-1.0, 120.0),  # m/s (432 km/h); a small negative tolerates sensor noise
    "yaw_rate": (-3.0, 3.0),  # rad/s, ~170 deg/s: more than a spinning car
    "lateral_accel": (-15.0, 15.0),  # m/s², 1.5 g
}

# (largest physical rate of change, tolerance): a sample further from the last accepted one
# than tolerance + rate × Δt cannot be the same quantity of a real car — a stray frame that
# passed the DBC checks (a babbling node on a bus without CRC, a bit flip the CRC missed).
# It is not held, it is counted, and the quantity reads implausible at the next tick.
PLAUSIBLE_RATES: dict[str, tuple[float, float]] = {
    "steering_wheel_angle": (30.0, 0.05),  # rad/s (~1700 deg/s), rad
    "wheel_speed": (200.0, 1.0),  # m/s² (a wheel locking under ABS), m/s
    "yaw_rate": (15.0, 0.03),  # rad/s² (a spin is ~5), rad/s
    "lateral_accel": (300.0, 1.0),  # m/s³, m/s²
}
# more samples of one quantity between two ticks than BABBLE_FACTOR × (elapsed / cycle time)
# + BABBLE_MARGIN means a second sender on its ID (a babbling node): implausible
BABBLE_FACTOR = 3.0
BABBLE_MARGIN = 3

# A stuck sensor (its ECU still sending, counter and CRC fine): the held value has not changed
# by a single bit for STUCK_TIME while an independent measurement of the car's yaw motion
# (low-passed at STUCK_FILTER) moved STUCK_MOTION (rad/s) away from where it was when the
# value last changed.  A live sensor's noise moves
# its LSBs every frame; the independent measurements are ψ̇, ÿ/v and the wheel-speed yaw rate
# ((v_FR − v_FL) + (v_RR − v_RL)) / (2 · track).  Never raised while an unstable class is
# reported (a real alarm is not withdrawn by it).
STUCK_TIME: dict[str, float] = {"yaw_rate": 1.0, "lateral_accel": 1.0, "steering_wheel_angle": 1.5}
STUCK_MOTION = 0.1
STUCK_FILTER = 1.0  # Hz
STUCK_CONSISTENCY = 0.03  # rad/s: ψ̇, ÿ/v and the wheel yaw rate agree (the car is not sliding)
STUCK_SNAPSHOT = 0.2  # s after a quantity last changed: the window its reference motion is taken in
_MOTION_OF = {"yaw_rate": "yaw", "lateral_accel": "ay"}  # the motion signal a quantity itself gives


# --------------------------------------------------------------------------- pure core


@dataclass(frozen=True, slots=True)
class StepContext:
    """Everything the step needs from the configuration, precomputed once."""

    config: Config
    reference_vehicle: ReferenceVehicle
    kin_gain: float  # 1 / (i_st l)

    @classmethod
    def from_config(cls, config: Config) -> StepContext:
        p = config.vehicle
        return cls(config, ReferenceVehicle.from_params(p), 1.0 / (p.steering_ratio * p.wheelbase))


@dataclass(frozen=True, slots=True)
class StepInputs:
    """One tick's held inputs (SI, ISO 8855); NaN = unavailable (stale or implausible).

    ``stale`` / ``implausible`` name the quantities concerned (reported in the output).
    """

    steering_wheel_angle: float
    wheel_speed_fl: float
    wheel_speed_fr: float
    wheel_speed_rl: float
    wheel_speed_rr: float
    yaw_rate: float = _NAN
    lateral_accel: float = _NAN
    stale: frozenset[str] = _EMPTY
    implausible: frozenset[str] = _EMPTY


# the (immutable) initial states
_OFFSET0 = YawOffsetState()
_REFERENCE0 = ReferenceState()
_CLASSIFIER0 = ClassifierState()


@dataclass(frozen=True, slots=True)
class StepState:
    """Filter states of the conditioning and the estimator/classifier states."""

    time: float = _NAN
    speed: float = _NAN  # low-pass outputs
    steering_wheel_angle: float = _NAN
    yaw_rate: float = _NAN  # raw (offset not removed)
    lateral_accel: float = _NAN
    offset: YawOffsetState = _OFFSET0
    reference: ReferenceState = _REFERENCE0
    classifier: ClassifierState = _CLASSIFIER0
    reference_time: float = _NAN  # when the reference was last advanced


def _lp(y: float, x: float, alpha: float) -> float:
    if not _isfinite(x):
        return _NAN  # an unknown value must not be smeared into later ones
    if not _isfinite(y):
        return x
    return y + alpha * (x - y)


def step(state: StepState, now: float, inp: StepInputs, ctx: StepContext) -> tuple[StepState, TickOutput]:
    """One tick of the functional core.  Never raises on any float input."""
    cfg = ctx.config
    est = cfg.estimator
    dt = now - state.time if _isfinite(state.time) else _NAN
    alpha = lowpass_alpha(dt, est.filter_cutoff) if _isfinite(dt) else 1.0
    v_raw = vehicle_speed(
        inp.wheel_speed_fl,
        inp.wheel_speed_fr,
        inp.wheel_speed_rl,
        inp.wheel_speed_rr,
        est.speed_method,
        cfg.vehicle.driven_axle,
        est.wheel_speed_tolerance,
    )
    v = _lp(state.speed, v_raw, alpha)
    delta = _lp(state.steering_wheel_angle, inp.steering_wheel_angle, alpha)
    yaw_f = _lp(state.yaw_rate, inp.yaw_rate, alpha)
    ay_f = _lp(state.lateral_accel, inp.lateral_accel, alpha)
    # the reference keeps its state through a short loss of v or δst (frames lost, a stale
    # input) and continues over the gap: restarting it from a steady state in the middle of
    # a slalom would make it wrong exactly where it matters
    if _isfinite(v) and _isfinite(delta):
        ref_dt = now - state.reference_time if _isfinite(state.reference_time) else _NAN
        ref = reference_step(state.reference, ctx.reference_vehicle, v, delta, ref_dt)
        ref_time = now
    else:
        ref, ref_time = state.reference, state.reference_time

    # offset learner on the residual the reference model does not explain; frozen while an
    # unstable class is reported (a real yaw must never be learned away)
    offset = state.offset
    prev = state.classifier.cvsi
    if _isfinite(yaw_f) and not (prev is not None and prev.unstable):
        offset = yaw_rate_offset_step(offset, yaw_f, v, delta, dt, est, ref.yaw_rate)
    yaw = yaw_f - offset.offset

    source = est.source
    kind = EstimatorKind.NONE
    if (source == "yaw_rate" or source == "auto") and _isfinite(yaw):
        kind = EstimatorKind.YAW_RATE
    elif (source == "lateral_accel" or source == "auto") and _isfinite(ay_f):
        kind = EstimatorKind.LATERAL_ACCEL

    kin = v * delta * ctx.kin_gain
    settled = ref.age >= REFERENCE_SETTLE_TIME
    if kind is EstimatorKind.YAW_RATE:
        cin = ClassifierInput(v, delta, yaw, kin, ref.kinematic_yaw_rate, ref.yaw_rate, dt, settled)
    elif kind is EstimatorKind.LATERAL_ACCEL and v > 0.0:
        # a_y / v: q = ÿ_kin/ÿ − 1 is unchanged and the yaw-rate floors apply (classifier doc)
        inv_v = 1.0 / v
        ref_ay, pred_ay = ref.kinematic_lateral_accel * inv_v, ref.lateral_accel * inv_v
        cin = ClassifierInput(v, delta, ay_f * inv_v, kin, ref_ay, pred_ay, dt, settled)
    else:
        cin = ClassifierInput(v, delta, _NAN, kin, _NAN, _NAN, dt)
    cstate, cout = classify(state.classifier, cin, cfg.classifier)
    if cout.cvsi is None:
        kind = EstimatorKind.NONE

    new_state = StepState(now, v, delta, yaw_f, ay_f, offset, ref, cstate, ref_time)
    out = TickOutput(
        time=now,
        valid=cout.cvsi is not None,
        cvsi=cout.cvsi,
        vch2=cout.vch2,
        q=cout.q,
        speed=v,
        steering_wheel_angle=delta,
        yaw_rate=yaw,
        lateral_accel=ay_f,
        estimator=kind,
        stale=inp.stale,
        implausible=inp.implausible,
        transient=cout.transient,
        low_excitation=cout.low_excitation,
    )
    return new_state, out


# --------------------------------------------------------------------------- imperative shell


def _family(quantity: str) -> str:
    return "wheel_speed" if quantity.startswith("wheel_speed") else quantity


class MonitorCore:
    """decode -> sample & hold -> staleness -> estimator -> classifier -> encode.

    Frames fed between two ticks are applied in arrival order (the latest value per
    quantity wins, with its timestamp).  At :meth:`tick`, a quantity whose latest sample is
    older than its timeout (``signals.<q>.timeout``, else ``loop.stale_factor`` × its DBC
    cycle time, else :data:`DEFAULT_TIMEOUT`) is stale.  A stale or implausible input the
    estimator needs makes the output not available (Valid = 0); ``estimator.source = auto``
    uses the lateral acceleration while the yaw rate is stale or implausible.
    """

    def __init__(self, config: Config) -> None:
        self.config = config
        self.decoder = Decoder(config)
        self.encoder = Encoder(config)
        self._ctx = StepContext.from_config(config)
        self._state = StepState()
        self._quantities: tuple[str, ...] = tuple(q for q in QUANTITIES if q in config.signals.sources)
        self.timeouts: dict[str, float] = {}
        for q in self._quantities:
            src = config.signals.sources[q]
            cycle = self.decoder.cycle_time(q)
            if src.timeout > 0.0:
                self.timeouts[q] = src.timeout
            elif cycle:
                self.timeouts[q] = config.loop.stale_factor * cycle
            else:
                self.timeouts[q] = DEFAULT_TIMEOUT
        self._value: dict[str, float] = dict.fromkeys(self._quantities, _NAN)
        self._time: dict[str, float] = dict.fromkeys(self._quantities, -math.inf)
        self._limits = {q: PLAUSIBLE_LIMITS[_family(q)] for q in self._quantities}
        self._rates = {q: PLAUSIBLE_RATES[_family(q)] for q in self._quantities}
        self._cycles = {q: self.decoder.cycle_time(q) for q in self._quantities}
        self._samples: dict[str, int] = dict.fromkeys(self._quantities, 0)  # since the last tick
        self._jumped: set[str] = set()  # quantities with a rejected jump since the last tick
        self._last_tick = math.nan
        self._jump_rejections: collections.Counter[str] = collections.Counter()
        self._babble_ticks: collections.Counter[str] = collections.Counter()
        # stuck-sensor check (STUCK_TIME): when each held value last changed, the low-passed
        # independent motion signals, and their range since each checked quantity last changed
        self._changed: dict[str, float] = dict.fromkeys(self._quantities, -math.inf)
        self._stuck_checked = tuple(q for q in STUCK_TIME if q in self._value)
        self._motion: dict[str, float] = {"yaw": _NAN, "ay": _NAN, "wheels": _NAN}
        self._motion_range: dict[str, dict[str, float]] = {q: {} for q in self._stuck_checked}
        self._stuck_since: dict[str, float] = {}  # q -> its value's change time when found stuck
        self._stuck_ticks: collections.Counter[str] = collections.Counter()
        self._track = config.vehicle.track_width
        wheels_needed = {
            "non_driven": {"rear": _WHEELS[:2], "front": _WHEELS[2:]}.get(config.vehicle.driven_axle, _WHEELS),
        }.get(config.estimator.speed_method, _WHEELS)
        self._needed_base: tuple[str, ...] = ("steering_wheel_angle", *wheels_needed)
        self._frames = 0
        self._unknown = 0
        self._error_frames = 0
        self._remote_frames = 0
        self._ticks = 0
        self._stale_ticks = 0
        self._implausible_ticks = 0
        self._invalid_ticks = 0
        self._stale_by_quantity: collections.Counter[str] = collections.Counter()
        self._classes: collections.Counter[str] = collections.Counter()

    # -- input ----------------------------------------------------------------------------
    def feed(
        self,
        timestamp: float,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended_id: bool = False,
        is_error_frame: bool = False,
        is_remote_frame: bool = False,
    ) -> None:
        """One received frame (error and remote frames are only counted)."""
        self._frames += 1
        if is_error_frame:
            self._error_frames += 1
            return
        if is_remote_frame:
            self._remote_frames += 1
            return
        if arbitration_id not in self.decoder.frame_ids:
            self._unknown += 1
            return
        for s in self.decoder.decode(timestamp, arbitration_id, data, is_extended_id):
            self._accept(s.quantity, s.value, s.timestamp)

    def hold(self, sample: Sample) -> None:
        """Hold one pre-decoded sample (the batch/vectorized replay path)."""
        if sample.quantity in self._value:
            self._accept(sample.quantity, sample.value, sample.timestamp)

    def _accept(self, q: str, x: float, t: float) -> None:
        self._samples[q] += 1
        last = self._value[q]
        if last == last:  # not NaN: something held to compare with
            rate, tol = self._rates[q]
            if abs(x - last) > tol + rate * abs(t - self._time[q]):
                self._jumped.add(q)
                self._jump_rejections[q] += 1
                return
        if x != last:
            self._changed[q] = t
        self._value[q] = x
        self._time[q] = t

    # -- output ---------------------------------------------------------------------------
    def tick(self, now: float) -> tuple[TickOutput, bytes]:
        """Evaluate the held inputs at ``now``; returns the output and the CVSI_Status payload."""
        value, time, timeouts, limits = self._value, self._time, self.timeouts, self._limits
        fresh: dict[str, float] = {}
        stale: list[str] = []
        implausible: list[str] = []
        elapsed = now - self._last_tick
        self._last_tick = now
        samples, jumped, cycles = self._samples, self._jumped, self._cycles
        for q in self._quantities:
            x = value[q]
            n = samples[q]
            samples[q] = 0
            if q in jumped:  # arriving, but implausibly: that, rather than stale
                implausible.append(q)
                continue
            if now - time[q] > timeouts[q]:
                stale.append(q)
                continue
            lo, hi = limits[q]
            if not (lo <= x <= hi):  # also NaN
                implausible.append(q)
                continue
            cycle = cycles[q]
            if cycle and elapsed == elapsed and n > BABBLE_FACTOR * elapsed / cycle + BABBLE_MARGIN:
                implausible.append(q)
                self._babble_ticks[q] += 1
                continue
            fresh[q] = x
        if jumped:
            jumped.clear()
        if self._stuck_checked:
            self._check_stuck(now, elapsed, fresh, implausible)
        get = fresh.get
        inp = StepInputs(
            get("steering_wheel_angle", _NAN),
            get("wheel_speed_fl", _NAN),
            get("wheel_speed_fr", _NAN),
            get("wheel_speed_rl", _NAN),
            get("wheel_speed_rr", _NAN),
            get("yaw_rate", _NAN),
            get("lateral_accel", _NAN),
            frozenset(stale) if stale else _EMPTY,
            frozenset(implausible) if implausible else _EMPTY,
        )
        if stale or implausible:
            # a needed input that is missing makes the output not available — even where the
            # robust speed could live with three wheels: the contract is "stale => Valid 0"
            needed = self._needed(fresh)
            missing = [q for q in needed if q not in fresh]
            if missing:
                inp = StepInputs(_NAN, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN, inp.stale, inp.implausible)
        self._state, out = step(self._state, now, inp, self._ctx)
        self._ticks += 1
        if stale:
            self._stale_ticks += 1
            self._stale_by_quantity.update(stale)
        if implausible:
            self._implausible_ticks += 1
        if not out.valid:
            self._invalid_ticks += 1
            self._classes["sna"] += 1
        else:
            assert out.cvsi is not None
            self._classes[str(int(out.cvsi))] += 1
        return out, self.encoder.encode(out)

    def _check_stuck(self, now: float, elapsed: float, fresh: dict[str, float], implausible: list[str]) -> None:
        """Flag (and drop from ``fresh``) a quantity whose value is frozen while the car's yaw
        motion, measured independently of it, changed (see STUCK_TIME)."""
        get = fresh.get
        wheels = [get(w, _NAN) for w in _WHEELS]
        v = 0.25 * sum(wheels)
        raw = {
            "yaw": get("yaw_rate", _NAN),
            "ay": get("lateral_accel", _NAN) / v if v >= 2.0 else _NAN,
            "wheels": ((wheels[1] - wheels[0]) + (wheels[3] - wheels[2])) / (2.0 * self._track),
        }
        alpha = lowpass_alpha(elapsed, STUCK_FILTER) if elapsed == elapsed else 1.0
        motion = self._motion
        for m, x in raw.items():
            motion[m] = _lp(motion[m], x, alpha)
        prev = self._state.classifier.cvsi
        alarm = prev is not None and prev.unstable
        for q in self._stuck_checked:
            snap = self._motion_range[q]
            since = now - self._changed[q]
            own = _MOTION_OF.get(q)
            if since < STUCK_SNAPSHOT:
                # the motion when q last moved, taken over a short window so that a step of
                # every signal at once (frames of different cycle times) is not a change
                for m, x in raw.items():
                    if m != own and _isfinite(x):
                        snap[m] = x
                continue
            if self._stuck_since.get(q) == self._changed[q]:
                stuck = True  # once found stuck, stuck until the value moves again
            else:
                stuck = any(
                    abs(motion[m] - x0) >= STUCK_MOTION for m, x0 in snap.items() if _isfinite(motion[m])
                )
            if stuck and q == "steering_wheel_angle":
                # a steering wheel held still while the yaw changes is also what a spin or a
                # µ-split looks like: only call it stuck while the car is plainly turning,
                # not sliding (ψ̇ ≈ ÿ/v ≈ the wheel-speed yaw rate)
                y, a, w = motion["yaw"], motion["ay"], motion["wheels"]
                stuck = abs(y - a) < STUCK_CONSISTENCY and abs(y - w) < STUCK_CONSISTENCY
            if stuck and not alarm and q in fresh and since >= STUCK_TIME[q]:
                self._stuck_since[q] = self._changed[q]
                del fresh[q]
                implausible.append(q)
                self._stuck_ticks[q] += 1

    def _needed(self, fresh: dict[str, float]) -> tuple[str, ...]:
        source = self.config.estimator.source
        if source == "yaw_rate":
            return (*self._needed_base, "yaw_rate")
        if source == "lateral_accel":
            return (*self._needed_base, "lateral_accel")
        # auto: either measurement will do
        return (*self._needed_base, "yaw_rate" if "yaw_rate" in fresh else "lateral_accel")

    def reset(self) -> None:
        """Forget held samples and filter states (between replayed files); keeps the counters."""
        self._state = StepState()
        for q in self._quantities:
            self._value[q] = _NAN
            self._time[q] = -math.inf
            self._samples[q] = 0
            self._changed[q] = -math.inf
        for q in self._stuck_checked:
            self._motion_range[q].clear()
        self._stuck_since.clear()
        self._motion = {"yaw": _NAN, "ay": _NAN, "wheels": _NAN}
        self._jumped.clear()
        self._last_tick = math.nan
        self.decoder.reset()

    @property
    def state(self) -> StepState:
        return self._state

    @property
    def stats(self) -> dict[str, Any]:
        """Counters since construction (plain data, JSON-serialisable)."""
        rej = self.decoder.rejections
        by_reason: collections.Counter[str] = collections.Counter()
        for (_, reason), n in rej.items():
            by_reason[reason] += n
        return {
            "frames": self._frames,
            "unknown": self._unknown,
            "error_frames": self._error_frames,
            "remote_frames": self._remote_frames,
            "rejections": sum(rej.values()),
            "rejections_by_reason": dict(by_reason),
            "rejections_by_signal": {f"{q}:{r}": n for (q, r), n in sorted(rej.items())},
            "ticks": self._ticks,
            "stale_ticks": self._stale_ticks,
            "stale_by_quantity": dict(self._stale_by_quantity),
            "implausible_ticks": self._implausible_ticks,
            "jump_rejections": dict(self._jump_rejections),
            "babble_ticks": dict(self._babble_ticks),
            "stuck_ticks": dict(self._stuck_ticks),
            "invalid_ticks": self._invalid_ticks,
            "classes": dict(self._classes),
        }

