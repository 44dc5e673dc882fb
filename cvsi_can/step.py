"""The pure functional core of one monitor tick (docs/ARCHITECTURE.md, docs/method.md).

One tick: conditioning (low-pass), the reference model, the yaw-rate offset learner, the
kinematic indicator, the estimator (Eq. 12/13 in ratio form) and the classifier (Table 2), on
one tick's held inputs as plain floats; no I/O, no clock, no randomness.  Written once, as
:meth:`StepKernel.advance`, the compiled tick kernel (issue 15): its state is plain native
floats, ints and bools advanced in place (the estimator's and classifier's filter objects),
and so is its output (the kernel's output fields), so a tick allocates nothing;
:meth:`StepKernel.step` is advance plus the output as a :class:`~cvsi_can.types.TickOutput`.
The shell (:class:`~cvsi_can.core.MonitorCore`) keeps one kernel and makes a TickOutput only
where one is asked for (the daemon's tick, the replay's CSV and ``on_tick``); replay runs it
~100k times per log.

:func:`step_values` — (state, inputs) -> (state, output) on immutable :class:`StepState`
records — is the same kernel: load the state, step, take a snapshot (the functional API of
the tests and tools).  ``tests/test_core_golden.py`` pins the outputs, ``tests/test_step_kernel.py``
the kernel against it.
"""

from __future__ import annotations

import math
from typing import Final

from .classifier import (
    CVSI_NOT_AVAILABLE,
    EVIDENCE_CONTRADICTED,
    EVIDENCE_UNAVAILABLE,
    SIDESLIP_SIGN_FLOOR,
    Classifier,
    ClassifierConstants,
    ClassifierState,
    cvsi_of,
    cvsi_unstable,
    evidence_of,
    kinematic_evidence_code,
)
from .config import Config
from .estimator import (
    REFERENCE_MAX_DT,
    REFERENCE_SETTLE_TIME,
    EstimatorConstants,
    KinematicFilter,
    KinematicState,
    ReferenceFilter,
    ReferenceState,
    ReferenceVehicle,
    YawOffsetLearner,
    YawOffsetState,
    axle_code,
    lowpass,
    lowpass_alpha,
    speed_method_code,
    vehicle_speed_coded,
)
from .params import ClassifierParams, EstimatorParams
from .record import Record
from .types import Cvsi, EstimatorKind, TickOutput

__all__ = ["CONTRADICTION_TIME", "StepContext", "StepKernel", "StepState", "step_values"]

_NAN: Final = math.nan


def _isfinite(x: float) -> bool:
    """``math.isfinite`` as a native comparison (``x - x`` is NaN for NaN and ±inf, 0.0 for
    every finite x): compiled, ``math.isfinite`` is a boxed call, and this runs ~16 times a tick."""
    return x - x == 0.0


# EstimatorKind as native ints, and the enum members by code for the output
_NONE: Final = 0
_YAW_RATE: Final = 1
_LATERAL_ACCEL: Final = 2
_ESTIMATOR_OF: Final[tuple[EstimatorKind, ...]] = tuple(sorted(EstimatorKind))

# a yaw-rate sensor that the wheel-speed yaw rate and a_y/v contradict together (Evidence.
# CONTRADICTED) this long is implausible: longer than the 50 ms dwell is not needed, since
# the contradiction already withholds the unstable class, but long enough that a single
# wheel-speed frame (20 ms cycle) cannot do it
CONTRADICTION_TIME: Final = 0.1  # s
_YAW_IMPLAUSIBLE: Final = frozenset(("yaw_rate",))


class StepContext(Record):
    """Everything the step needs from the configuration, precomputed once (the per-tick
    path reads these instead of walking ``config.estimator.…`` every tick)."""

    _fields = (
        "config",
        "reference_vehicle",
        "kin_gain",
        "filter_cutoff",
        "speed_method",
        "driven_axle",
        "wheel_speed_tolerance",
        "use_yaw_rate",
        "use_lateral_accel",
        "estimator",
        "classifier",
        "inv_track",
        "kinematic",
        "reference_lag",
        "relaxation_length",
        "filter_lag",
        "reference_settle_time",
    )

    def __init__(
        self,
        config: Config,
        reference_vehicle: ReferenceVehicle,
        kin_gain: float,
        filter_cutoff: float,
        speed_method: str,
        driven_axle: str,
        wheel_speed_tolerance: float,
        use_yaw_rate: bool,
        use_lateral_accel: bool,
        estimator: EstimatorParams,
        classifier: ClassifierParams,
        inv_track: float = 0.0,
        kinematic: bool = False,
        reference_lag: float = 0.0,
        relaxation_length: float = 0.0,
        filter_lag: float = 0.0,
        reference_settle_time: float = REFERENCE_SETTLE_TIME,
    ) -> None:
        self.config: Final[Config] = config
        self.reference_vehicle: Final[ReferenceVehicle] = reference_vehicle
        self.kin_gain: Final[float] = kin_gain  # 1 / (i_st l)
        self.filter_cutoff: Final[float] = filter_cutoff
        self.speed_method: Final[str] = speed_method
        self.driven_axle: Final[str] = driven_axle
        self.wheel_speed_tolerance: Final[float] = wheel_speed_tolerance
        self.use_yaw_rate: Final[bool] = use_yaw_rate  # estimator.source admits the yaw rate (Eq. 12)
        self.use_lateral_accel: Final[bool] = use_lateral_accel  # … or the lateral acceleration (Eq. 13)
        self.estimator: Final[EstimatorParams] = estimator
        self.classifier: Final[ClassifierParams] = classifier
        self.inv_track: Final[float] = inv_track  # 1 / track width (rear-wheel yaw rate)
        self.kinematic: Final[bool] = kinematic  # estimator.kinematic: the second indicator is used
        self.reference_lag: Final[float] = reference_lag  # s, the reference's input lag (speed-independent part)
        self.relaxation_length: Final[float] = relaxation_length  # m, … plus this / v
        self.filter_lag: Final[float] = filter_lag  # s, time constant 1/(2π f_c) of the input low-pass
        # s a (re)started reference needs before it may raise an unstable class (not configurable:
        # a field so that a test can switch the settling guard off)
        self.reference_settle_time: Final[float] = reference_settle_time
        # for the kernel (derived from the fields above, so not fields themselves): the
        # parameters as native fields, the method and axle as codes
        self.estimator_constants: Final[EstimatorConstants] = EstimatorConstants(estimator)
        self.classifier_constants: Final[ClassifierConstants] = ClassifierConstants(classifier)
        self.speed_method_code: Final[int] = speed_method_code(speed_method)
        self.driven_axle_code: Final[int] = axle_code(driven_axle)

    @classmethod
    def from_config(cls, config: Config) -> StepContext:
        p, est = config.vehicle, config.estimator
        return cls(
            config,
            ReferenceVehicle.from_params(p),
            1.0 / (p.steering_ratio * p.wheelbase),
            est.filter_cutoff,
            est.speed_method,
            p.driven_axle,
            est.wheel_speed_tolerance,
            est.source in ("yaw_rate", "auto"),
            est.source in ("lateral_accel", "auto"),
            est,
            config.classifier,
            1.0 / p.track_width,
            est.kinematic,
            est.reference_lag,
            est.reference_relaxation_length,
            1.0 / (2.0 * math.pi * est.filter_cutoff),
        )


# the (immutable) initial states
_OFFSET0 = YawOffsetState()
_REFERENCE0 = ReferenceState()
_CLASSIFIER0 = ClassifierState()
_KINEMATIC0 = KinematicState()


class StepState(Record):
    """Filter states of the conditioning and the estimator/classifier states (immutable)."""

    _fields = (
        "time",
        "speed",
        "steering_wheel_angle",
        "yaw_rate",
        "lateral_accel",
        "offset",
        "reference",
        "classifier",
        "reference_time",
        "kinematic",
        "contradicted",
        "excess_time",
        "excess_peak",
        "reference_steering",
        "reference_lagged",
    )

    def __init__(
        self,
        time: float = _NAN,
        speed: float = _NAN,
        steering_wheel_angle: float = _NAN,
        yaw_rate: float = _NAN,
        lateral_accel: float = _NAN,
        offset: YawOffsetState = _OFFSET0,
        reference: ReferenceState = _REFERENCE0,
        classifier: ClassifierState = _CLASSIFIER0,
        reference_time: float = _NAN,
        kinematic: KinematicState = _KINEMATIC0,
        contradicted: float = 0.0,
        excess_time: float = 0.0,
        excess_peak: float = 0.0,
        reference_steering: float = _NAN,
        reference_lagged: ReferenceState = _REFERENCE0,
    ) -> None:
        self.time: Final[float] = time
        self.speed: Final[float] = speed  # low-pass outputs
        self.steering_wheel_angle: Final[float] = steering_wheel_angle
        self.yaw_rate: Final[float] = yaw_rate  # raw (offset not removed)
        self.lateral_accel: Final[float] = lateral_accel
        self.offset: Final[YawOffsetState] = offset
        self.reference: Final[ReferenceState] = reference
        self.classifier: Final[ClassifierState] = classifier
        self.reference_time: Final[float] = reference_time  # when the reference was last advanced
        self.kinematic: Final[KinematicState] = kinematic
        self.contradicted: Final[float] = contradicted  # s the yaw sensor has been contradicted (CONTRADICTION_TIME)
        self.excess_time: Final[float] = excess_time  # s the body has turned faster than its path (classifier)
        self.excess_peak: Final[float] = excess_peak  # the largest excess (rad/s) in that time
        self.reference_steering: Final[float] = reference_steering  # δst lagged for the lagged reference (rad)
        self.reference_lagged: Final[ReferenceState] = reference_lagged  # the reference driven by it


class _StepMemory:
    """A :class:`StepState` as mutable native fields and filter objects: what the kernel
    advances in place (and copies for its saved slot)."""

    def __init__(self) -> None:
        self.time = _NAN
        self.speed = _NAN  # low-pass outputs
        self.steering_wheel_angle = _NAN
        self.yaw_rate = _NAN  # raw (offset not removed)
        self.lateral_accel = _NAN
        self.offset: Final = YawOffsetLearner()
        self.reference: Final = ReferenceFilter()
        self.classifier: Final = Classifier()
        self.reference_time = _NAN  # when the reference was last advanced
        self.kinematic: Final = KinematicFilter()
        self.contradicted = 0.0  # s the yaw sensor has been contradicted (CONTRADICTION_TIME)
        self.excess_time = 0.0  # s the body has turned faster than its path (classifier)
        self.excess_peak = 0.0  # the largest excess (rad/s) in that time
        self.reference_steering = _NAN  # δst lagged for the lagged reference (rad)
        self.reference_lagged: Final = ReferenceFilter()  # the reference driven by it

    def load(self, state: StepState) -> None:
        self.time = state.time
        self.speed = state.speed
        self.steering_wheel_angle = state.steering_wheel_angle
        self.yaw_rate = state.yaw_rate
        self.lateral_accel = state.lateral_accel
        self.offset.load(state.offset)
        self.reference.load(state.reference)
        self.classifier.load(state.classifier)
        self.reference_time = state.reference_time
        self.kinematic.load(state.kinematic)
        self.contradicted = state.contradicted
        self.excess_time = state.excess_time
        self.excess_peak = state.excess_peak
        self.reference_steering = state.reference_steering
        self.reference_lagged.load(state.reference_lagged)

    def copy_from(self, other: _StepMemory) -> None:
        self.time = other.time
        self.speed = other.speed
        self.steering_wheel_angle = other.steering_wheel_angle
        self.yaw_rate = other.yaw_rate
        self.lateral_accel = other.lateral_accel
        self.offset.copy_from(other.offset)
        self.reference.copy_from(other.reference)
        self.classifier.copy_from(other.classifier)
        self.reference_time = other.reference_time
        self.kinematic.copy_from(other.kinematic)
        self.contradicted = other.contradicted
        self.excess_time = other.excess_time
        self.excess_peak = other.excess_peak
        self.reference_steering = other.reference_steering
        self.reference_lagged.copy_from(other.reference_lagged)

    def snapshot(self) -> StepState:
        return StepState(
            self.time,
            self.speed,
            self.steering_wheel_angle,
            self.yaw_rate,
            self.lateral_accel,
            self.offset.snapshot(),
            self.reference.snapshot(),
            self.classifier.snapshot(),
            self.reference_time,
            self.kinematic.snapshot(),
            self.contradicted,
            self.excess_time,
            self.excess_peak,
            self.reference_steering,
            self.reference_lagged.snapshot(),
        )


class StepKernel:
    """The step as one native object on its own state (issue 15): the one implementation of a
    tick, for the shell (one kernel per core) and, through :func:`step_values`, the functional API.

    ``step`` advances the state by one tick and returns its output; ``save`` remembers the
    state, ``restore`` goes back to what ``save`` remembered (the shell re-steps a tick from the
    previous state when a frozen input vetoes an unstable class); ``state`` is a
    :class:`StepState` snapshot and ``load`` replaces the state by one (reload carry-over,
    the tests).  ``speed`` .. ``lateral_accel`` (the conditioned inputs), ``cvsi`` and
    ``unstable`` (the reported class) are the state's values the shell reads every tick.
    """

    def __init__(self, ctx: StepContext, state: StepState | None = None) -> None:
        self.ctx: Final[StepContext] = ctx
        self._m: Final = _StepMemory()
        self._saved: _StepMemory | None = None  # made by the first save (step_values never saves)
        # the last tick step and its lowpass_alpha (a pure function of it: no state)
        self._alpha_dt = _NAN
        self._alpha = 1.0
        # the last advance's output (TickOutput's fields; the class, estimator and evidence as
        # codes, vch2 and q NaN for None; the stale / implausible sets are the caller's)
        self.time = _NAN
        self.cvsi_code = CVSI_NOT_AVAILABLE
        self.vch2 = _NAN
        self.q = _NAN
        self.out_speed = _NAN
        self.out_steering_wheel_angle = _NAN
        self.out_yaw_rate = _NAN
        self.out_lateral_accel = _NAN
        self.estimator_code = _NONE
        self.yaw_contradicted = False  # the yaw rate is implausible too (CONTRADICTION_TIME)
        self.transient = False
        self.low_excitation = False
        self.sideslip_rate = _NAN
        self.sideslip = _NAN
        self.evidence_code = EVIDENCE_UNAVAILABLE
        if state is not None:
            self._m.load(state)

    def step(
        self,
        now: float,
        steering_wheel_angle: float,
        wheel_speed_fl: float,
        wheel_speed_fr: float,
        wheel_speed_rl: float,
        wheel_speed_rr: float,
        yaw_rate: float,
        lateral_accel: float,
        stale: frozenset[str],
        implausible: frozenset[str],
    ) -> TickOutput:
        """One tick of the functional core on one tick's held inputs (SI, ISO 8855; NaN =
        unavailable: stale or implausible, which ``stale`` / ``implausible`` name for the
        output): low-pass, reference model (Eq. 1), offset learner, kinematic indicator, then
        q of Eq. 12 (ψ̇) or Eq. 13 (a_y/v) classified by Table 2.  Never raises on any float input.
        :meth:`advance`, then :meth:`output`."""
        self.advance(
            now,
            steering_wheel_angle,
            wheel_speed_fl,
            wheel_speed_fr,
            wheel_speed_rl,
            wheel_speed_rr,
            yaw_rate,
            lateral_accel,
        )
        return self.output(stale, implausible | _YAW_IMPLAUSIBLE if self.yaw_contradicted else implausible)

    def output(self, stale: frozenset[str], implausible: frozenset[str]) -> TickOutput:
        """The last :meth:`advance`'s output as a :class:`TickOutput` (``implausible``: with the
        yaw rate already added where :attr:`yaw_contradicted`)."""
        q, vch2, cvsi = self.q, self.vch2, self.cvsi_code
        return TickOutput(
            self.time,
            cvsi != CVSI_NOT_AVAILABLE,
            cvsi_of(cvsi),
            None if vch2 != vch2 else vch2,
            None if q != q else q,
            self.out_speed,
            self.out_steering_wheel_angle,
            self.out_yaw_rate,
            self.out_lateral_accel,
            _ESTIMATOR_OF[self.estimator_code],
            stale,
            implausible,
            self.transient,
            self.low_excitation,
            self.sideslip_rate,
            self.sideslip,
            evidence_of(self.evidence_code),
        )

    def advance(
        self,
        now: float,
        steering_wheel_angle: float,
        wheel_speed_fl: float,
        wheel_speed_fr: float,
        wheel_speed_rl: float,
        wheel_speed_rr: float,
        yaw_rate: float,
        lateral_accel: float,
    ) -> None:
        """:meth:`step` without building its output: the output is left in the kernel's native
        output fields (:attr:`time`, :attr:`cvsi_code` .. :attr:`evidence_code`), which the
        shell packs into CVSI_Status directly (a :class:`TickOutput` per tick, with its
        allocation and garbage collection, was ~15 % of the compiled block tick: callgrind,
        mix log)."""
        ctx = self.ctx
        m = self._m
        t_prev = m.time
        dt = now - t_prev if _isfinite(t_prev) else _NAN
        if not _isfinite(dt):
            alpha = 1.0
        elif dt == self._alpha_dt:
            alpha = self._alpha  # the ticks' step repeats (92 % of the mix log's ticks): no exp
        else:
            alpha = self._alpha = lowpass_alpha(dt, ctx.filter_cutoff)
            self._alpha_dt = dt
        v_raw = vehicle_speed_coded(
            wheel_speed_fl,
            wheel_speed_fr,
            wheel_speed_rl,
            wheel_speed_rr,
            ctx.speed_method_code,
            ctx.driven_axle_code,
            ctx.wheel_speed_tolerance,
        )
        v_prev = m.speed
        v = lowpass(v_prev, v_raw, alpha)
        delta = lowpass(m.steering_wheel_angle, steering_wheel_angle, alpha)
        yaw_f = lowpass(m.yaw_rate, yaw_rate, alpha)
        ay_f = lowpass(m.lateral_accel, lateral_accel, alpha)
        # the reference keeps its state through a short loss of v or δst (frames lost, a stale
        # input) and continues over the gap: restarting it from a steady state in the middle of
        # a slalom would make it wrong exactly where it matters
        #
        # Phase compensation: a real car answers the steering later than the linear single-track
        # model does — its tyres build side force over a rolled distance (relaxation length σ: a lag
        # σ/v), the column and the assist twist, and the yaw sensor's filter and ECU add their delay
        # to the yaw rate but not to the steering angle.  Uncompensated, a fast reversal reads as
        # the yaw "refusing" to follow (−1, then 4/5 while the yaw lags).  How much later a given
        # car is, the profile does not know (its stiffnesses are off too, which shifts the model's
        # own phase either way), so the classifier gets two references that bracket it: the linear
        # model on δst, and the same model on δst through a first-order lag τ = reference_lag + σ/v
        # (exact for a held input).  A yaw explained by either is no divergence.
        ref = m.reference
        ref_lag = m.reference_lagged
        delta_ref = m.reference_steering
        if _isfinite(v) and _isfinite(delta):
            ref_time = m.reference_time
            ref_dt = now - ref_time if _isfinite(ref_time) else _NAN
            tau = ctx.reference_lag + ctx.relaxation_length / max(v, 1.0)
            if not (_isfinite(delta_ref) and _isfinite(ref_dt) and ref_dt <= REFERENCE_MAX_DT):
                delta_ref = delta  # (re)start: the reference restarts from a steady state anyway
            elif ref_dt <= 0.0:
                pass  # no time has passed (or the clock went back): the lag holds its state
            elif tau > 0.0:
                delta_ref += (1.0 - math.exp(-ref_dt / tau)) * (delta - delta_ref)
            else:
                delta_ref = delta
            rv = ctx.reference_vehicle
            ref.advance(rv, v, delta, ref_dt)
            ref_lag.advance(rv, v, delta_ref, ref_dt)
            m.reference_time = now

        # offset learner on the residual the reference model does not explain; frozen while an
        # unstable class is reported (a real yaw must never be learned away)
        cstate = m.classifier
        was_unstable = cvsi_unstable(cstate.cvsi)
        offset = m.offset
        if _isfinite(yaw_f) and not was_unstable:
            offset.update(yaw_f, v, delta, dt, ctx.estimator_constants, ref.yaw_rate)
        yaw = yaw_f - offset.offset

        # the second indicator: kinematic sideslip rate, cross-checked by the rear wheels
        kstate = m.kinematic
        v_dot = (v - v_prev) / dt if dt > 0.0 else 0.0  # (NaN while either speed is unknown)
        contradicted = excess_time = excess_peak = 0.0
        slide = _NAN
        evidence = EVIDENCE_UNAVAILABLE
        params = ctx.classifier_constants
        if ctx.kinematic:
            wheel_yaw = (wheel_speed_rr - wheel_speed_rl) * ctx.inv_track
            beta_ref = ref.lateral_velocity / v if v > 0.0 else _NAN
            kstate.advance(
                v,
                yaw,
                ay_f,
                wheel_yaw,
                delta,
                dt,
                alpha,
                ctx.estimator_constants,
                not was_unstable,
                beta_ref,
                v_dot,
            )
            rate = kstate.sideslip_rate
            # the body's yaw rate the kinematics used: the sensor's, else the rear wheels'
            body_yaw = yaw if _isfinite(yaw) else kstate.wheel_yaw_rate
            if _isfinite(rate):
                # how long the body has turned faster than its path, in the direction of its yaw
                excess = -rate if body_yaw >= 0.0 else rate
                if excess >= params.sideslip_rate_confirm and _isfinite(dt):
                    excess_time = m.excess_time + dt
                    excess_peak = max(m.excess_peak, excess)
                # the excess while it makes |β| grow (β not on the other side: a swing back onto the path)
                beta = kstate.sideslip
                drift = (-beta if body_yaw >= 0.0 else beta) if _isfinite(beta) else 0.0
                slide = excess if drift >= -SIDESLIP_SIGN_FLOOR else 0.0
                yaw_acc = cstate.yaw_acceleration
                evidence = kinematic_evidence_code(
                    body_yaw,
                    ay_f / v,
                    kstate.wheel_yaw_rate,
                    rate,
                    kstate.sideslip,
                    excess_time,
                    excess_peak,
                    cstate.cvsi,
                    params,
                    ctx.filter_lag * yaw_acc
                    if _isfinite(yaw_acc) and abs(v_dot) >= params.mu_split_acceleration
                    else 0.0,
                )
                if evidence == EVIDENCE_CONTRADICTED and _isfinite(dt):
                    contradicted = m.contradicted + dt
        yaw_contradicted = contradicted >= CONTRADICTION_TIME - 1e-9
        if yaw_contradicted:
            # ψ̇ is contradicted by a_y/v and the wheels together: the yaw sensor is wrong (D10):
            # implausible in the output (yaw_contradicted)
            yaw = _NAN

        kind = _NONE
        if ctx.use_yaw_rate and _isfinite(yaw):
            kind = _YAW_RATE
        elif ctx.use_lateral_accel and _isfinite(ay_f):
            kind = _LATERAL_ACCEL

        kin = v * delta * ctx.kin_gain
        settled = ref.age >= ctx.reference_settle_time
        if kind == _YAW_RATE:
            cvsi = cstate.classify(
                v,
                delta,
                yaw,
                kin,
                ref.kinematic_yaw_rate,
                ref.yaw_rate,
                dt,
                settled,
                params,
                evidence,
                ref_lag.kinematic_yaw_rate,
                ref_lag.yaw_rate,
                slide,
                delta_ref,
                ctx.filter_lag,
                v_dot,
            )
        elif kind == _LATERAL_ACCEL and v > 0.0:
            # a_y / v: q = ÿ_kin/ÿ − 1 is unchanged and the yaw-rate floors apply (classifier doc)
            inv_v = 1.0 / v
            cvsi = cstate.classify(
                v,
                delta,
                ay_f * inv_v,
                kin,
                ref.kinematic_lateral_accel * inv_v,
                ref.lateral_accel * inv_v,
                dt,
                settled,
                params,
                evidence,
                ref_lag.kinematic_lateral_accel * inv_v,
                ref_lag.lateral_accel * inv_v,
                _NAN,
                delta_ref,
                ctx.filter_lag,
                v_dot,
            )
        else:
            cvsi = cstate.classify(
                v,
                delta,
                _NAN,
                kin,
                _NAN,
                _NAN,
                dt,
                True,
                params,
                EVIDENCE_UNAVAILABLE,
                _NAN,
                _NAN,
                _NAN,
                _NAN,
                0.0,
                _NAN,
            )
        if cvsi == CVSI_NOT_AVAILABLE:
            kind = _NONE

        m.time = now
        m.speed = v
        m.steering_wheel_angle = delta
        m.yaw_rate = yaw_f
        m.lateral_accel = ay_f
        m.contradicted = contradicted
        m.excess_time = excess_time
        m.excess_peak = excess_peak
        m.reference_steering = delta_ref
        # the output
        self.time = now
        self.cvsi_code = cvsi
        self.vch2 = cstate.vch2
        self.q = cstate.q
        self.out_speed = v
        self.out_steering_wheel_angle = delta
        self.out_yaw_rate = yaw
        self.out_lateral_accel = ay_f
        self.estimator_code = kind
        self.yaw_contradicted = yaw_contradicted
        self.transient = cstate.transient
        self.low_excitation = cstate.low_excitation
        self.sideslip_rate = kstate.sideslip_rate
        self.sideslip = kstate.sideslip
        self.evidence_code = evidence

    def save(self) -> None:
        """Remember the current state (one slot: the next ``save`` replaces it)."""
        saved = self._saved
        if saved is None:
            saved = self._saved = _StepMemory()
        saved.copy_from(self._m)

    def restore(self) -> None:
        """Go back to the state the last ``save`` remembered (the initial state without one)."""
        saved = self._saved
        if saved is None:
            saved = self._saved = _StepMemory()
        self._m.copy_from(saved)

    @property
    def state(self) -> StepState:
        """The current state as an immutable :class:`StepState` (a snapshot)."""
        return self._m.snapshot()

    def load(self, state: StepState) -> None:
        """Continue from ``state`` (the saved slot is left as it was)."""
        self._m.load(state)

    # the state's values the shell reads every tick (the learner's call, the stuck check)
    @property
    def speed(self) -> float:
        return self._m.speed

    @property
    def steering_wheel_angle(self) -> float:
        return self._m.steering_wheel_angle

    @property
    def yaw_rate(self) -> float:
        return self._m.yaw_rate

    @property
    def lateral_accel(self) -> float:
        return self._m.lateral_accel

    @property
    def cvsi(self) -> Cvsi | None:
        """The class reported last tick (None: not available)."""
        return cvsi_of(self._m.classifier.cvsi)

    @property
    def unstable(self) -> bool:
        """The class reported last tick is unstable (−1, 4, 5)."""
        return cvsi_unstable(self._m.classifier.cvsi)


def step_values(
    state: StepState,
    now: float,
    steering_wheel_angle: float,
    wheel_speed_fl: float,
    wheel_speed_fr: float,
    wheel_speed_rl: float,
    wheel_speed_rr: float,
    yaw_rate: float,
    lateral_accel: float,
    stale: frozenset[str],
    implausible: frozenset[str],
    ctx: StepContext,
) -> tuple[StepState, TickOutput]:
    """One tick of the functional core on immutable states: :meth:`StepKernel.step` (its doc)
    from ``state``; returns the new state and the output."""
    kernel = StepKernel(ctx, state)
    out = kernel.step(
        now,
        steering_wheel_angle,
        wheel_speed_fl,
        wheel_speed_fr,
        wheel_speed_rl,
        wheel_speed_rr,
        yaw_rate,
        lateral_accel,
        stale,
        implausible,
    )
    return kernel.state, out
