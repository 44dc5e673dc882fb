"""Online estimation of the characteristic velocity — paper Eq. 9–13, docs/method.md §4.

Pure functions on plain floats (the per-tick path of replay runs ~100k times, so no numpy
on scalars), plus the small filters of the per-tick path as pure step functions:

* :func:`lowpass` — first-order low-pass (exact discretisation for a held input);
* :func:`yaw_rate_offset_step` — learns the yaw-rate sensor offset while standing still or
  driving straight;
* :func:`reference_step` — the vehicle's own linear single-track model (Eq. 1) run as a
  discrete filter on δst: the *dynamic* reference the classifier compares the measured yaw
  rate with, so that the yaw lag of fast steering is not mistaken for oversteer;
* :func:`kinematic_step` — the parameter-free second indicator: the kinematic sideslip rate
  β̇ = a_y/v − ψ̇, its leaky integral (a sideslip estimate), the lateral-acceleration offset
  learnt on straights and the rear-wheel-speed yaw rate.

Each filter's logic is written once, as a method that advances a small mutable native object
in place (:class:`YawOffsetLearner`, :class:`ReferenceFilter`, :class:`KinematicFilter`): the
compiled step kernel (``step.StepKernel``) keeps one of each and calls these methods every
tick, with no record built per tick.  The pure step functions above wrap the same methods
(state record in, a new state record out) for the functional API and the tests.

Conventions: SI, ISO 8855 signs, δst is the steering *wheel* angle.  Non-finite inputs give
NaN (never an exception), so callers can treat "unknown" uniformly.
"""

from __future__ import annotations

import math
from typing import Final

from .params import EstimatorParams, VehicleParams
from .record import Record

__all__ = [
    "KINEMATIC_MIN_SPEED",
    "REFERENCE_MAX_DT",
    "REFERENCE_SETTLE_TIME",
    "SPEED_MEAN",
    "SPEED_NON_DRIVEN",
    "SPEED_ROBUST",
    "EstimatorConstants",
    "KinematicFilter",
    "KinematicState",
    "ReferenceFilter",
    "ReferenceState",
    "ReferenceVehicle",
    "YawOffsetLearner",
    "YawOffsetState",
    "axle_code",
    "estimator_constants",
    "kinematic_lateral_accel",
    "kinematic_step",
    "kinematic_yaw_rate",
    "lowpass",
    "lowpass_alpha",
    "reference_step",
    "speed_method_code",
    "vehicle_speed",
    "vehicle_speed_coded",
    "yaw_rate_offset_step",
]

_NAN: Final = math.nan


def _isfinite(x: float) -> bool:
    """``math.isfinite`` as a native comparison (``x - x`` is NaN for NaN and ±inf, 0.0 for
    every finite x): compiled, ``math.isfinite`` is a boxed call (issue 15)."""
    return x - x == 0.0


class EstimatorConstants:
    """The :class:`~cvsi_can.params.EstimatorParams` the per-tick filters read, as native
    fields: ``EstimatorParams`` is an interpreted dataclass, and every attribute read of it
    from compiled code is a dictionary look-up (15 ns against 1.4 ns for a native field,
    measured; the filters read up to eight a tick)."""

    def __init__(self, params: EstimatorParams) -> None:
        self.yaw_rate_offset_learning: Final[bool] = bool(params.yaw_rate_offset_learning)
        self.yaw_rate_offset_time_constant: Final[float] = float(params.yaw_rate_offset_time_constant)
        self.yaw_rate_offset_limit: Final[float] = float(params.yaw_rate_offset_limit)
        self.yaw_rate_offset_steering_limit: Final[float] = float(params.yaw_rate_offset_steering_limit)
        self.lateral_accel_offset_limit: Final[float] = float(params.lateral_accel_offset_limit)
        self.lateral_accel_offset_time_constant: Final[float] = float(params.lateral_accel_offset_time_constant)
        self.sideslip_leak_time: Final[float] = float(params.sideslip_leak_time)


_last: tuple[EstimatorParams, EstimatorConstants] | None = None  # (one read of a global: consistent between threads)


def estimator_constants(params: EstimatorParams) -> EstimatorConstants:
    """:class:`EstimatorConstants` of ``params`` (the last one is kept: the pure step functions
    are called with the same parameters tick after tick)."""
    global _last
    last = _last
    if last is not None and last[0] is params:
        return last[1]
    constants = EstimatorConstants(params)
    _last = (params, constants)
    return constants


# (the module's constants are ``Final``: compiled, a plain module global is a dictionary
# look-up at every use, ~10 ns (15 against 4 ns for a NaN constant, measured); the compiled
# estimator had 77 reads of a plain ``_NAN`` before issue 15's kernel)

# --------------------------------------------------------------------------- Eq. 9–13
#
# q = ψ̇_kin/ψ̇ − 1 = v²/vch² (Eq. 12 in ratio form; ÿ_kin/ÿ − 1 for Eq. 13) is computed where
# it is decided on, in the classifier (_cornering_q), with its excitation floor.


def kinematic_yaw_rate(v: float, steering_wheel_angle: float, steering_ratio: float, wheelbase: float) -> float:
    """ψ̇_kin = v δst / (i_st l): the yaw rate of a car whose tyres do not slip (docs/method.md §4)."""
    return v * steering_wheel_angle / (steering_ratio * wheelbase)


def kinematic_lateral_accel(v: float, steering_wheel_angle: float, steering_ratio: float, wheelbase: float) -> float:
    """ÿ_kin = v² δst / (i_st l)."""
    return v * v * steering_wheel_angle / (steering_ratio * wheelbase)


# --------------------------------------------------------------------------- vehicle speed


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else _NAN


# the speed methods and driven axles as native ints (compared every tick instead of strings)
SPEED_MEAN: Final = 0
SPEED_NON_DRIVEN: Final = 1
SPEED_ROBUST: Final = 2
_AXLE_REAR: Final = 0
_AXLE_FRONT: Final = 1
_AXLE_ALL: Final = 2


def speed_method_code(method: str) -> int:
    """``estimator.speed_method`` as :data:`SPEED_MEAN` / :data:`SPEED_NON_DRIVEN` /
    :data:`SPEED_ROBUST` (anything else is treated as ``robust``, as before the codes)."""
    return SPEED_MEAN if method == "mean" else SPEED_NON_DRIVEN if method == "non_driven" else SPEED_ROBUST


def axle_code(driven_axle: str) -> int:
    """``vehicle.driven_axle`` as a code (``rear``, ``front``, anything else: all wheels)."""
    return _AXLE_REAR if driven_axle == "rear" else _AXLE_FRONT if driven_axle == "front" else _AXLE_ALL


def vehicle_speed(
    fl: float,
    fr: float,
    rl: float,
    rr: float,
    method: str = "robust",
    driven_axle: str = "rear",
    tolerance: float = 0.15,
) -> float:
    """Vehicle speed (m/s) from the four ABS wheel speeds (m/s); NaN when it cannot be told.

    * ``mean`` — mean of the finite wheels;
    * ``non_driven`` — mean of the non-driven axle (immune to drive slip, not to braking
      slip); for all-wheel drive there is none, so it behaves like ``robust``;
    * ``robust`` — anchor on the median of the four, drop every wheel further than
      ``tolerance`` × median from it (a locked or spinning wheel), average the rest.  If
      fewer than two survive (e.g. both driven wheels spinning) it falls back to the
      non-driven axle.  Non-finite wheels are ignored by every method.
    """
    return vehicle_speed_coded(fl, fr, rl, rr, speed_method_code(method), axle_code(driven_axle), tolerance)


def vehicle_speed_coded(fl: float, fr: float, rl: float, rr: float, method: int, axle: int, tolerance: float) -> float:
    """:func:`vehicle_speed` with the method and the driven axle as codes (:func:`speed_method_code`,
    :func:`axle_code`): what the step kernel calls every tick."""
    if _isfinite(fl + fr + rl + rr):  # all four known: the common case, without the lists
        if method == SPEED_MEAN:
            return 0.25 * (fl + fr + rl + rr)
        if method == SPEED_ROBUST:
            # the four in ascending order by a sorting network on locals: sorted() of a tuple
            # boxes the four floats into a new list (compiled, 103 ns a call against 5 ns for
            # this network, a micro-benchmark of both); the same order (equal wheels are
            # interchangeable, and the sum below starts from +0.0, so the sign of a zero is moot)
            w0, w1, w2, w3 = fl, fr, rl, rr
            if w1 < w0:
                w0, w1 = w1, w0
            if w3 < w2:
                w2, w3 = w3, w2
            if w2 < w0:
                w0, w2 = w2, w0
            if w3 < w1:
                w1, w3 = w3, w1
            if w2 < w1:
                w1, w2 = w2, w1
            median = 0.5 * (w1 + w2)
            band = tolerance * max(abs(median), 0.5)
            if w3 - median <= band and median - w0 <= band:
                return (0.0 + w0 + w1 + w2 + w3) / 4  # = sum(sorted wheels) / n below, bit for bit
    wheels = [w for w in (fl, fr, rl, rr) if _isfinite(w)]
    if not wheels:
        return _NAN
    if method == SPEED_MEAN:
        return _mean(wheels)
    pair = (fl, fr) if axle == _AXLE_REAR else (rl, rr) if axle == _AXLE_FRONT else None
    non_driven = [w for w in pair if _isfinite(w)] if pair is not None else []
    if method == SPEED_NON_DRIVEN and non_driven:
        return _mean(non_driven)
    wheels.sort()
    n = len(wheels)
    median = wheels[n // 2] if n % 2 else 0.5 * (wheels[n // 2 - 1] + wheels[n // 2])
    # the 0.5 m/s floor keeps crawling speeds (where ±1 bit is a large fraction) from
    # rejecting every wheel
    band = tolerance * max(abs(median), 0.5)
    if wheels[-1] - median <= band and median - wheels[0] <= band:
        return sum(wheels) / n  # nothing rejected (the common case)
    kept = [w for w in wheels if abs(w - median) <= band]
    if len(kept) >= 2 or (len(kept) == 1 and n == 1):
        return _mean(kept)
    if non_driven:
        return _mean(non_driven)
    return median


# --------------------------------------------------------------------------- low-pass


def lowpass_alpha(dt: float, cutoff: float) -> float:
    """Smoothing factor 1 − exp(−2π f_c dt): exact for an input held over ``dt``.

    Time constant τ = 1/(2π f_c): 32 ms at the default 5 Hz (80 ms at 2 Hz); its group delay at low
    frequency is τ, the same for every signal it is applied to.
    """
    if not dt > 0.0:  # also NaN: no time has passed, keep the output
        return 0.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)  # dt = inf gives 1: follow the input


def lowpass(y: float, x: float, alpha: float) -> float:
    """One step of the first-order low-pass y ← y + α (x − y) (α from :func:`lowpass_alpha`).

    Starts at the first finite input (``y`` NaN); a non-finite input gives NaN — an unknown
    value must not be smeared into later ones, and the filter restarts from the next known one.
    """
    if not _isfinite(x):
        return _NAN
    if not _isfinite(y):
        return x
    return y + alpha * (x - y)


# --------------------------------------------------------------------------- yaw-rate offset


class YawOffsetState(Record):
    """Learned yaw-rate sensor offset (rad/s) and how long it has been learning (s).

    The per-tick states are :class:`~cvsi_can.record.Record` s: immutable (``Final``), and
    compiled to native structs (built every tick).
    """

    _fields = ("offset", "learned_time")

    def __init__(self, offset: float = 0.0, learned_time: float = 0.0) -> None:
        self.offset: Final[float] = offset
        self.learned_time: Final[float] = learned_time


# below this speed the car is taken as standing still (ABS sensors read ~0 there anyway)
STANDSTILL_SPEED: Final = 0.3


class YawOffsetLearner:
    """The yaw-rate offset learner's state (:class:`YawOffsetState`) as a mutable native object,
    and its one tick (:meth:`update`): what the step kernel advances in place (the offset is
    taken off ψ̇ before Eq. 12)."""

    def __init__(self) -> None:
        self.offset = 0.0
        self.learned_time = 0.0

    def load(self, state: YawOffsetState) -> None:
        self.offset = state.offset
        self.learned_time = state.learned_time

    def copy_from(self, other: YawOffsetLearner) -> None:
        self.offset = other.offset
        self.learned_time = other.learned_time

    def snapshot(self) -> YawOffsetState:
        return YawOffsetState(self.offset, self.learned_time)

    def update(
        self,
        yaw_rate_raw: float,
        v: float,
        steering_wheel_angle: float,
        dt: float,
        params: EstimatorConstants,
        yaw_rate_model: float,
    ) -> None:
        """:func:`yaw_rate_offset_step` in place."""
        if not params.yaw_rate_offset_learning or not (dt > 0.0 and _isfinite(dt)):
            return
        if not (_isfinite(yaw_rate_raw) and _isfinite(v) and _isfinite(steering_wheel_angle)):
            return
        standstill = abs(v) < STANDSTILL_SPEED
        if not standstill and abs(steering_wheel_angle) >= params.yaw_rate_offset_steering_limit:
            return
        model = 0.0 if standstill or not _isfinite(yaw_rate_model) else yaw_rate_model
        residual = yaw_rate_raw - model
        limit = params.yaw_rate_offset_limit
        if abs(residual) > limit:
            return
        # average over the time learned so far until it reaches τ: converges quickly at start-up
        # and then becomes the usual exponential average
        learned = self.learned_time + dt
        tau = min(params.yaw_rate_offset_time_constant, learned)
        offset = self.offset + (dt / tau) * (residual - self.offset)
        self.offset = max(-limit, min(limit, offset))
        self.learned_time = learned


def yaw_rate_offset_step(
    state: YawOffsetState,
    yaw_rate_raw: float,
    v: float,
    steering_wheel_angle: float,
    dt: float,
    params: EstimatorParams,
    yaw_rate_model: float = 0.0,
) -> YawOffsetState:
    """Learn the offset ψ̇_raw − ψ̇_model while standing still or driving straight.

    Learning happens only when |δst| < ``yaw_rate_offset_steering_limit`` (or v below
    :data:`STANDSTILL_SPEED`) and the residual is within ``yaw_rate_offset_limit``, so a
    real yaw (µ-split, a gentle bend the model explains) is never learned as an offset.
    First-order averaging with ``yaw_rate_offset_time_constant``; result clamped to
    ±``yaw_rate_offset_limit``.  (:meth:`YawOffsetLearner.update` on a copy of ``state``.)
    """
    learner = YawOffsetLearner()
    learner.load(state)
    learner.update(yaw_rate_raw, v, steering_wheel_angle, dt, estimator_constants(params), yaw_rate_model)
    return learner.snapshot()


# --------------------------------------------------------------------------- dynamic reference


class ReferenceVehicle(Record):
    """Coefficients of A(v) = [[−c1/v, c2/v − v], [c2 m/(Jz v), −c4/v]], b = [b1, b2] (Eq. 1)
    for the reference model, precomputed so a tick costs only float arithmetic.

    The reference is the configured vehicle; an oversteering one is *neutralised*
    (cR set to c'F lF / lR) so that the reference itself stays stable at every speed.
    ``usable`` is False for zero cornering stiffness (no meaningful reference).
    """

    _fields = ("c1", "c2", "c3", "c4", "b1", "b2", "inv_vch2", "kin_gain", "usable")

    def __init__(
        self,
        c1: float,
        c2: float,
        c3: float,
        c4: float,
        b1: float,
        b2: float,
        inv_vch2: float,
        kin_gain: float,
        usable: bool,
    ) -> None:
        self.c1: Final[float] = c1
        self.c2: Final[float] = c2
        self.c3: Final[float] = c3
        self.c4: Final[float] = c4
        self.b1: Final[float] = b1
        self.b2: Final[float] = b2
        self.inv_vch2: Final[float] = inv_vch2  # 1/vch² of the reference (0 for neutral steer)
        self.kin_gain: Final[float] = kin_gain  # 1 / (i_st l)
        self.usable: Final[bool] = usable

    @classmethod
    def from_params(cls, p: VehicleParams) -> ReferenceVehicle:
        m, jz = p.mass, p.yaw_inertia
        cf, cr = p.front_cornering_stiffness, p.rear_cornering_stiffness
        lf, lr, wb = p.cg_to_front_axle, p.cg_to_rear_axle, p.wheelbase
        moment = cr * lr - cf * lf
        if moment < 0.0:
            cr = cf * lf / lr
            moment = 0.0
        usable = cf > 0.0 and cr > 0.0
        inv_vch2 = m * moment / (cf * cr * wb * wb) if usable else 0.0
        return cls(
            c1=(cf + cr) / m,
            c2=moment / m,
            c3=moment / jz,
            c4=(cr * lr * lr + cf * lf * lf) / jz,
            b1=cf / (m * p.steering_ratio),
            b2=cf * lf / (jz * p.steering_ratio),
            inv_vch2=inv_vch2,
            kin_gain=1.0 / (p.steering_ratio * wb),
            usable=usable,
        )


class ReferenceState(Record):
    """State of the reference model and what it says about the current tick (rad/s, m/s²).

    ``yaw_rate`` / ``lateral_accel``: the reference vehicle's response to the recent δst.
    ``kinematic_yaw_rate`` / ``kinematic_lateral_accel``: the same, scaled by (1 + v²/vch²_ref)
    so that in steady state they equal the static ψ̇_kin / ÿ_kin of Eq. 12/13 exactly — the
    dynamic counterpart of the kinematic reference (see docs/theory.md).
    """

    _fields = (
        "lateral_velocity",
        "yaw_rate",
        "steering_wheel_angle",
        "lateral_accel",
        "kinematic_yaw_rate",
        "kinematic_lateral_accel",
        "age",
    )

    def __init__(
        self,
        lateral_velocity: float = _NAN,
        yaw_rate: float = _NAN,
        steering_wheel_angle: float = _NAN,
        lateral_accel: float = _NAN,
        kinematic_yaw_rate: float = _NAN,
        kinematic_lateral_accel: float = _NAN,
        age: float = 0.0,
    ) -> None:
        self.lateral_velocity: Final[float] = lateral_velocity
        self.yaw_rate: Final[float] = yaw_rate
        self.steering_wheel_angle: Final[float] = steering_wheel_angle
        self.lateral_accel: Final[float] = lateral_accel
        self.kinematic_yaw_rate: Final[float] = kinematic_yaw_rate
        self.kinematic_lateral_accel: Final[float] = kinematic_lateral_accel
        self.age: Final[float] = age  # s since the reference (re)started from a steady state

    @property
    def initialised(self) -> bool:
        return _isfinite(self.lateral_velocity)


# below this speed the 1/v terms make the model stiff and the car barely yaws; the
# reference then reports the static values and restarts from steady state above it
REFERENCE_MIN_SPEED: Final = 1.0
# a gap longer than this (s) restarts the reference from steady state
REFERENCE_MAX_DT: Final = 0.5
# after a (re)start from steady state the reference needs about this long (s) to have
# forgotten the assumed initial state: ~2 time constants of the slowest pole (−2.8 s⁻¹ at
# 100 km/h for Table 1); until then the classifier does not let it raise an unstable class
REFERENCE_SETTLE_TIME: Final = 0.5


class ReferenceFilter:
    """The reference model's state (:class:`ReferenceState`: the single-track model of Eq. 1 on
    δst, x = [v_y, ψ̇]) as a mutable native object, and its one tick (:meth:`advance`): what
    the step kernel advances in place (two of them: the reference and the lagged one)."""

    def __init__(self) -> None:
        self.lateral_velocity = _NAN
        self.yaw_rate = _NAN
        self.steering_wheel_angle = _NAN
        self.lateral_accel = _NAN
        self.kinematic_yaw_rate = _NAN
        self.kinematic_lateral_accel = _NAN
        self.age = 0.0

    def load(self, state: ReferenceState) -> None:
        self._set(
            state.lateral_velocity,
            state.yaw_rate,
            state.steering_wheel_angle,
            state.lateral_accel,
            state.kinematic_yaw_rate,
            state.kinematic_lateral_accel,
            state.age,
        )

    def copy_from(self, other: ReferenceFilter) -> None:
        self._set(
            other.lateral_velocity,
            other.yaw_rate,
            other.steering_wheel_angle,
            other.lateral_accel,
            other.kinematic_yaw_rate,
            other.kinematic_lateral_accel,
            other.age,
        )

    def snapshot(self) -> ReferenceState:
        return ReferenceState(
            self.lateral_velocity,
            self.yaw_rate,
            self.steering_wheel_angle,
            self.lateral_accel,
            self.kinematic_yaw_rate,
            self.kinematic_lateral_accel,
            self.age,
        )

    def _set(self, vy: float, r: float, u: float, ay: float, kin_r: float, kin_ay: float, age: float) -> None:
        self.lateral_velocity = vy
        self.yaw_rate = r
        self.steering_wheel_angle = u
        self.lateral_accel = ay
        self.kinematic_yaw_rate = kin_r
        self.kinematic_lateral_accel = kin_ay
        self.age = age

    def _static(self, rv: ReferenceVehicle, v: float, u: float) -> None:
        """The steady state for δst = u (age 0: a restart)."""
        kin = v * u * rv.kin_gain
        g = 1.0 / (1.0 + v * v * rv.inv_vch2)
        if not rv.usable or abs(v) < REFERENCE_MIN_SPEED:
            self._set(_NAN, kin * g, u, v * kin * g, kin, v * kin, 0.0)
            return
        # steady state −A⁻¹ b u (det A = a0 > 0 for the non-oversteering reference)
        a11, a12, a21, a22 = -rv.c1 / v, rv.c2 / v - v, rv.c3 / v, -rv.c4 / v
        det = a11 * a22 - a12 * a21
        vy = -(a22 * rv.b1 - a12 * rv.b2) * u / det
        r = -(-a21 * rv.b1 + a11 * rv.b2) * u / det
        ay = v * r
        s = 1.0 + v * v * rv.inv_vch2
        self._set(vy, r, u, ay, r * s, ay * s, 0.0)

    def advance(self, rv: ReferenceVehicle, v: float, steering_wheel_angle: float, dt: float) -> None:
        """:func:`reference_step` in place."""
        u = steering_wheel_angle
        if not (_isfinite(v) and _isfinite(u)):
            self._set(_NAN, _NAN, _NAN, _NAN, _NAN, _NAN, 0.0)
            return
        if (
            not rv.usable
            or abs(v) < REFERENCE_MIN_SPEED
            or not _isfinite(self.lateral_velocity)  # not initialised
            or not (_isfinite(dt) and dt <= REFERENCE_MAX_DT)
        ):
            self._static(rv, v, u)
            return
        if dt <= 0.0:
            return
        a11, a12, a21, a22 = -rv.c1 / v, rv.c2 / v - v, rv.c3 / v, -rv.c4 / v
        h = 0.5 * dt
        x1, x2, u_prev = self.lateral_velocity, self.yaw_rate, self.steering_wheel_angle
        u_mean = 0.5 * (u_prev + u) if _isfinite(u_prev) else u
        b1 = rv.b1
        # rhs = (I + hA) x + 2h b ū ; x' = (I − hA)⁻¹ rhs
        r1 = x1 + h * (a11 * x1 + a12 * x2) + dt * b1 * u_mean
        r2 = x2 + h * (a21 * x1 + a22 * x2) + dt * rv.b2 * u_mean
        m11, m12, m21, m22 = 1.0 - h * a11, -h * a12, -h * a21, 1.0 - h * a22
        det = m11 * m22 - m12 * m21
        if not (det > 0.0 and _isfinite(det)):
            self._static(rv, v, u)
            return
        y1 = (m22 * r1 - m12 * r2) / det
        y2 = (-m21 * r1 + m11 * r2) / det
        ay = a11 * y1 + a12 * y2 + b1 * u + v * y2
        s = 1.0 + v * v * rv.inv_vch2
        self._set(y1, y2, u, ay, y2 * s, ay * s, self.age + dt)


def reference_step(
    state: ReferenceState, rv: ReferenceVehicle, v: float, steering_wheel_angle: float, dt: float
) -> ReferenceState:
    """Advance the reference model by ``dt`` with δst held (Tustin/bilinear discretisation:
    A-stable and exact in steady state, at any speed and tick rate).

    Starts (and restarts after a gap, a non-finite input or a stop) at the steady state for
    the current δst; non-finite v or δst give an all-NaN state.  (:meth:`ReferenceFilter.advance`
    on a copy of ``state``.)
    """
    f = ReferenceFilter()
    f.load(state)
    f.advance(rv, v, steering_wheel_angle, dt)
    return f.snapshot()


# --------------------------------------------------------------------------- kinematic sideslip


class KinematicState(Record):
    """The kinematic indicator (docs/theory.md §4): β̇ = (a_y − offset)/v − ψ̇ and its integral.

    Kinematics of the centre of gravity, a_y = v (β̇ + ψ̇) + v̇ β, with no vehicle parameter:
    the path turns at a_y/v, the body at ψ̇, the difference is the rate at which the car
    turns away from its path.  ``sideslip`` integrates it with leakage (time constant
    ``sideslip_leak_time``) towards the reference model's sideslip, so that a residual a_y
    offset or road bank cannot drift it away: fast changes of β (a slide) come from the
    kinematics alone, the steady sideslip of a cornering car from the model.
    ``wheel_yaw_rate`` is (v_RR − v_RL) / track, low-passed like the other inputs: a third,
    independent measurement of the body's yaw rate.  NaN = unavailable.
    """

    _fields = ("sideslip_rate", "sideslip", "lateral_accel_offset", "learned_time", "wheel_yaw_rate")

    def __init__(
        self,
        sideslip_rate: float = _NAN,
        sideslip: float = _NAN,
        lateral_accel_offset: float = 0.0,
        learned_time: float = 0.0,
        wheel_yaw_rate: float = _NAN,
    ) -> None:
        self.sideslip_rate: Final[float] = sideslip_rate
        self.sideslip: Final[float] = sideslip
        self.lateral_accel_offset: Final[float] = lateral_accel_offset  # m/s², sensor offset + road bank
        self.learned_time: Final[float] = learned_time
        self.wheel_yaw_rate: Final[float] = wheel_yaw_rate


# below this speed a_y/v amplifies the accelerometer's noise and offset (0.05 m/s² at 5 m/s is
# 0.01 rad/s) and the wheel speeds' quantisation dominates their difference: no kinematics
KINEMATIC_MIN_SPEED: Final = 5.0
# the lateral-acceleration offset is learnt while the car plainly drives straight: |ψ̇| and
# the wheel-speed yaw rate below this (rad/s), the steering within yaw_rate_offset_steering_limit
KINEMATIC_STRAIGHT_YAW: Final = 0.02


class KinematicFilter:
    """The kinematic indicator's state (:class:`KinematicState`: β̇ = a_y/v − ψ̇ and its leaky
    integral, docs/theory.md §4) as a mutable native object, and its one tick (:meth:`advance`):
    what the step kernel advances in place."""

    def __init__(self) -> None:
        self.sideslip_rate = _NAN
        self.sideslip = _NAN
        self.lateral_accel_offset = 0.0
        self.learned_time = 0.0
        self.wheel_yaw_rate = _NAN

    def load(self, state: KinematicState) -> None:
        self.sideslip_rate = state.sideslip_rate
        self.sideslip = state.sideslip
        self.lateral_accel_offset = state.lateral_accel_offset
        self.learned_time = state.learned_time
        self.wheel_yaw_rate = state.wheel_yaw_rate

    def copy_from(self, other: KinematicFilter) -> None:
        self.sideslip_rate = other.sideslip_rate
        self.sideslip = other.sideslip
        self.lateral_accel_offset = other.lateral_accel_offset
        self.learned_time = other.learned_time
        self.wheel_yaw_rate = other.wheel_yaw_rate

    def snapshot(self) -> KinematicState:
        return KinematicState(
            self.sideslip_rate, self.sideslip, self.lateral_accel_offset, self.learned_time, self.wheel_yaw_rate
        )

    def advance(
        self,
        v: float,
        yaw_rate: float,
        lateral_accel: float,
        wheel_yaw_rate: float,
        steering_wheel_angle: float,
        dt: float,
        alpha: float,
        params: EstimatorConstants,
        learn: bool,
        reference_sideslip: float,
        longitudinal_accel: float,
    ) -> None:
        """:func:`kinematic_step` in place."""
        wy = lowpass(self.wheel_yaw_rate, wheel_yaw_rate, alpha)
        self.wheel_yaw_rate = wy
        if not _isfinite(yaw_rate):
            # no yaw-rate sensor this tick (stale, implausible, not in the profile): the rear
            # wheels measure the body's rotation too
            yaw_rate = wy
        if not (_isfinite(v) and _isfinite(yaw_rate) and _isfinite(lateral_accel) and v >= KINEMATIC_MIN_SPEED):
            self.sideslip_rate = self.sideslip = _NAN
            return
        offset, learned = self.lateral_accel_offset, self.learned_time
        dt = dt if (_isfinite(dt) and dt > 0.0) else 0.0
        if (
            learn
            and dt > 0.0
            and abs(yaw_rate) < KINEMATIC_STRAIGHT_YAW
            and (not _isfinite(wy) or abs(wy) < KINEMATIC_STRAIGHT_YAW)
            and _isfinite(steering_wheel_angle)
            and abs(steering_wheel_angle) < params.yaw_rate_offset_steering_limit
        ):
            # straight: the path does not turn, so a_y − v ψ̇ is the accelerometer's offset plus
            # the bank's share of gravity (a running mean until the time constant is reached)
            residual = lateral_accel - v * yaw_rate
            limit = params.lateral_accel_offset_limit
            if abs(residual) <= limit:
                learned += dt
                tau = min(params.lateral_accel_offset_time_constant, learned)
                offset = max(-limit, min(limit, offset + (dt / tau) * (residual - offset)))
        beta_ref = reference_sideslip if _isfinite(reference_sideslip) else 0.0
        beta = self.sideslip
        # a_y = v (β̇ + ψ̇) + v̇ β: under hard braking the last term is a tenth of a_y
        vdot_beta = longitudinal_accel * beta if _isfinite(longitudinal_accel) and _isfinite(beta) else 0.0
        rate = (lateral_accel - offset - vdot_beta) / v - yaw_rate
        if not _isfinite(beta):
            beta = beta_ref
        elif dt > 0.0:
            # a complementary filter: the fast part of β from the kinematics (parameter-free), the
            # slow part from the reference model's steady sideslip, towards which it leaks.  Exact
            # for a held rate: β' = β_r + (β − β_r) e^(−dt/τ) + τ (1 − e^(−dt/τ)) β̇
            decay = math.exp(-dt / params.sideslip_leak_time)
            beta = beta_ref + (beta - beta_ref) * decay + params.sideslip_leak_time * (1.0 - decay) * rate
        self.sideslip_rate = rate
        self.sideslip = beta
        self.lateral_accel_offset = offset
        self.learned_time = learned


def kinematic_step(
    state: KinematicState,
    v: float,
    yaw_rate: float,
    lateral_accel: float,
    wheel_yaw_rate: float,
    steering_wheel_angle: float,
    dt: float,
    alpha: float,
    params: EstimatorParams,
    learn: bool,
    reference_sideslip: float = 0.0,
    longitudinal_accel: float = 0.0,
) -> KinematicState:
    """Advance the kinematic indicator by one tick (inputs conditioned: filtered, ψ̇ offset-free).

    ``wheel_yaw_rate`` is the raw rear-axle value, low-passed here with ``alpha``.  ``learn``
    allows the lateral-acceleration offset to be learnt (the caller clears it while an
    unstable class is reported).  Without a yaw rate the wheel-speed yaw rate stands in for
    it.  Returns β̇ = NaN (and β reset) when a_y, both yaw rates or v are unknown or
    v < :data:`KINEMATIC_MIN_SPEED`.  (:meth:`KinematicFilter.advance` on a copy of ``state``.)
    """
    f = KinematicFilter()
    f.load(state)
    f.advance(
        v,
        yaw_rate,
        lateral_accel,
        wheel_yaw_rate,
        steering_wheel_angle,
        dt,
        alpha,
        estimator_constants(params),
        learn,
        reference_sideslip,
        longitudinal_accel,
    )
    return f.snapshot()
