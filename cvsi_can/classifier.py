"""CVSI decision logic — paper Table 2 / Table 3 / Fig. 7, docs/method.md §6 — with its guards.

Pure: :func:`classify_values` maps (state, one tick's conditioned inputs, thresholds) to
(new state, output); the state is an immutable record.  The logic is written once, as
:meth:`Classifier.classify`, which advances a mutable native copy of that state in place on
native ints for the classes (the compiled step kernel, ``step.StepKernel``, keeps one and
calls it every tick); :func:`classify_values` and :func:`kinematic_evidence` wrap it.  Total: any float input, NaN and
±inf included, yields a class or ``None`` (not available) and never raises.

All yaw quantities are in rad/s.  For the lateral-acceleration estimator (Eq. 13) the
caller divides a_y and its references by v, which leaves q = ÿ_kin/ÿ − 1 unchanged and
lets one set of floors serve both estimators.

Guards (why each exists, details in docs/theory.md):

* **dynamic reference** — the measured yaw rate is compared with the vehicle's own linear
  model driven by δst (``reference``), not with the static ψ̇_kin, so the yaw lag of fast
  steering (0.5 Hz slalom) does not read as oversteer or break-away; ``transient`` is set
  while this changes the class the static formula would give;
* **minimum excitation** — below ``excitation_floor`` on both the reference and the
  measurement, q is not evaluated (``low_excitation``) and the last stable class is held;
  a measured yaw rate below the floor is not trusted for its sign, which removes the
  +∞ → −∞ jump of q (understeer ↔ break-away) on a noisy near-zero yaw rate;
* **unstable margin** — high oversteer / break-away need |ψ̇ − reference| ≥
  ``unstable_yaw_rate_margin``; the µ-split class needs yaw the steering does not explain;
* **hysteresis** on every band edge (on the safe side), on δst,Lim and on ψ̇_thr;
* **dwell** — an unstable class is reported only once its condition held ``unstable_dwell``;
* **release / recovery** — the static verdict stands when the yaw exceeds even the dynamic
  reference by ψ̇_thr (a real divergence is not delayed by the reference's lag); a new
  unstable verdict is held while |ψ̇| falls faster than ``recovery_yaw_acceleration`` (a
  restoring yaw moment: the car is following the steering, later than the references);
* **lag bracket** — a second reference, driven by δst through the lag a real car adds
  (``estimator.reference_lag`` + σ/v), and the milder of the two verdicts stands;
* **kinematic confirmation** (:func:`kinematic_evidence`) — an unstable q needs the body to
  turn away from its path with |β| growing, or it is the yaw lag of a manoeuvre;
* **divergence test** — the fast path of a spin with the steering held: the yaw beyond every
  neutral-steer reference, still growing, the body sliding: break-away before q gets there
  (while the car brakes, on ψ̇ + τ_f·ψ̈ and with ``confirmed_dwell``, as the µ-split path);
* **µ-split fast path** — −1 confirmed by the kinematics needs only ``confirmed_dwell``;
* **persistent yaw** — the yaw the last steering input built, still at ``straight_yaw_ratio``
  of its peak ``straight_yaw_time`` after the wheel came straight: −1 without kinematic
  confirmation and while it falls (a stable car's yaw mode would have let it die out; FMVSS 126's
  failure of a sine with dwell).
"""

from __future__ import annotations

import math
from typing import Final

from .params import ClassifierParams
from .record import Record
from .types import Cvsi, Evidence

__all__ = [
    "CVSI_NOT_AVAILABLE",
    "EVIDENCE_CONFIRMS",
    "EVIDENCE_CONTRADICTED",
    "EVIDENCE_NONE",
    "EVIDENCE_STRONG",
    "EVIDENCE_UNAVAILABLE",
    "SIDESLIP_SIGN_FLOOR",
    "Classifier",
    "ClassifierConstants",
    "ClassifierState",
    "band",
    "classifier_constants",
    "classify_values",
    "cvsi_code",
    "cvsi_of",
    "cvsi_unstable",
    "evidence_of",
    "kinematic_evidence",
    "kinematic_evidence_code",
]


def _isfinite(x: float) -> bool:
    """``math.isfinite`` as a native comparison (``x - x`` is NaN for NaN and ±inf, 0.0 for
    every finite x): compiled, ``math.isfinite`` is a boxed call (issue 15)."""
    return x - x == 0.0


# The classes (Table 3) and the kinematic verdicts as native ints, their enums' values: compiled,
# comparing ints is an instruction each, where a frozenset membership of a Cvsi is a hash (20 ns
# against 8 ns for the three int comparisons, measured) and a Cvsi or Evidence member a module
# attribute look-up (the enums are for the records and the shell: :func:`cvsi_of`, :func:`evidence_of`).
_STRAIGHT_UNSTABLE: Final = -1
_STRAIGHT_STABLE: Final = 0
_UNDERSTEER: Final = 1
_NEUTRAL: Final = 2
_OVERSTEER: Final = 3
_HIGH_OVERSTEER: Final = 4
_BREAK_AWAY: Final = 5
CVSI_NOT_AVAILABLE: Final = -9  # None: not available
EVIDENCE_UNAVAILABLE: Final = 0  # Evidence's values, the same order
EVIDENCE_NONE: Final = 1
EVIDENCE_CONFIRMS: Final = 2
EVIDENCE_STRONG: Final = 3
EVIDENCE_CONTRADICTED: Final = 4

_NAN: Final = math.nan

_CVSI_OF: Final[tuple[Cvsi, ...]] = tuple(sorted(Cvsi))  # by code + 1
_EVIDENCE_OF: Final[tuple[Evidence, ...]] = tuple(sorted(Evidence))  # by code


def cvsi_of(code: int) -> Cvsi | None:
    """The :class:`Cvsi` of a class code (None for :data:`CVSI_NOT_AVAILABLE`)."""
    return None if code == CVSI_NOT_AVAILABLE else _CVSI_OF[code + 1]


def cvsi_code(cvsi: Cvsi | None) -> int:
    return CVSI_NOT_AVAILABLE if cvsi is None else int(cvsi)


def evidence_of(code: int) -> Evidence:
    return _EVIDENCE_OF[code]


def cvsi_unstable(c: int) -> bool:
    """Cvsi.unstable (−1, 4, 5); not available is not.  (mypyc compiles ``in`` a tuple display
    to a chain of int comparisons.)"""
    return c in (_STRAIGHT_UNSTABLE, _HIGH_OVERSTEER, _BREAK_AWAY)


def _cornering(c: int) -> bool:
    """A cornering class (1-5)."""
    return _UNDERSTEER <= c <= _BREAK_AWAY


def _severity(c: int) -> int:
    """How far a class is from a car that follows its steering (the order in which two verdicts
    on the same tick are reconciled: the milder one stands): 0, 1, 2, 3, 4, then −1, then 5."""
    if c == _STRAIGHT_UNSTABLE:
        return 5
    if c == _BREAK_AWAY:
        return 6
    return c


class ClassifierConstants:
    """The :class:`~cvsi_can.params.ClassifierParams` the decision logic reads, as native fields
    under the same names: ``ClassifierParams`` is an interpreted dataclass, and every attribute
    read of it from compiled code is a dictionary look-up (15 ns against 1.4 ns for a native
    field, measured; the decision logic reads 20-40 a tick)."""

    def __init__(self, params: ClassifierParams) -> None:
        self.v_min: Final[float] = float(params.v_min)
        self.steering_wheel_angle_limit: Final[float] = float(params.steering_wheel_angle_limit)
        self.steering_wheel_angle_hysteresis: Final[float] = float(params.steering_wheel_angle_hysteresis)
        self.yaw_rate_threshold: Final[float] = float(params.yaw_rate_threshold)
        self.yaw_rate_threshold_hysteresis: Final[float] = float(params.yaw_rate_threshold_hysteresis)
        self.neutral_band: Final[float] = float(params.neutral_band)
        self.high_oversteer_band: Final[float] = float(params.high_oversteer_band)
        self.band_hysteresis: Final[float] = float(params.band_hysteresis)
        self.dynamic: Final[bool] = params.reference == "dynamic"
        self.excitation_floor: Final[float] = float(params.excitation_floor)
        self.unstable_yaw_rate_margin: Final[float] = float(params.unstable_yaw_rate_margin)
        self.recovery_yaw_acceleration: Final[float] = float(params.recovery_yaw_acceleration)
        self.straight_yaw_time: Final[float] = float(params.straight_yaw_time)
        self.straight_yaw_ratio: Final[float] = float(params.straight_yaw_ratio)
        self.divergence_yaw_acceleration: Final[float] = float(params.divergence_yaw_acceleration)
        self.mu_split_acceleration: Final[float] = float(params.mu_split_acceleration)
        self.unstable_dwell: Final[float] = float(params.unstable_dwell)
        self.confirmed_dwell: Final[float] = float(params.confirmed_dwell)
        self.sideslip_rate_confirm: Final[float] = float(params.sideslip_rate_confirm)
        self.sideslip_rate_share: Final[float] = float(params.sideslip_rate_share)
        self.sideslip_rate_time: Final[float] = float(params.sideslip_rate_time)
        self.yaw_rate_cross_check: Final[float] = float(params.yaw_rate_cross_check)
        self.envelope_sideslip: Final[float] = float(params.envelope_sideslip)
        self.envelope_slope: Final[float] = float(params.envelope_slope)
        self.envelope_limit: Final[float] = float(params.envelope_limit)


_last: tuple[ClassifierParams, ClassifierConstants] | None = None  # (one read of a global: consistent between threads)


def classifier_constants(params: ClassifierParams) -> ClassifierConstants:
    """:class:`ClassifierConstants` of ``params`` (the last one is kept: the pure functions are
    called with the same parameters tick after tick)."""
    global _last
    last = _last
    if last is not None and last[0] is params:
        return last[1]
    constants = ClassifierConstants(params)
    _last = (params, constants)
    return constants


class ClassifierState(Record):
    """What the decision logic remembers between ticks (immutable; see :mod:`cvsi_can.record`)."""

    _fields = (
        "cvsi",
        "held",
        "cornering",
        "pending",
        "candidate",
        "measured",
        "yaw_acceleration",
        "yaw_peak",
        "straight_time",
    )

    def __init__(
        self,
        cvsi: Cvsi | None = None,
        held: Cvsi = Cvsi.STRAIGHT_STABLE,
        cornering: bool = False,
        pending: float = 0.0,
        candidate: Cvsi | None = None,
        measured: float = math.nan,
        yaw_acceleration: float = math.nan,
        yaw_peak: float = math.nan,
        straight_time: float = 0.0,
    ) -> None:
        self.cvsi: Final[Cvsi | None] = cvsi  # reported class
        self.held: Final[Cvsi] = held  # last stable class, held while excitation is low
        self.cornering: Final[bool] = cornering  # δst,Lim hysteresis
        self.pending: Final[float] = pending  # how long (s) an unstable condition has held, not yet reported
        self.candidate: Final[Cvsi | None] = candidate  # last class before the dwell (the hysteresis reference)
        self.measured: Final[float] = measured  # last measured yaw rate (the recovery guard's rate of change)
        self.yaw_acceleration: Final[float] = yaw_acceleration  # its rate of change, low-passed (rad/s²)
        self.yaw_peak: Final[float] = yaw_peak  # peak |ψ̇| while the wheel was turned, since ψ̇ changed sign
        self.straight_time: Final[float] = straight_time  # how long (s) the steering wheel has been straight


def _band(q: float, params: ClassifierConstants) -> int:
    eps, eta = params.neutral_band, params.high_oversteer_band
    if q > eps:
        return _UNDERSTEER
    if q >= -eps:
        return _NEUTRAL
    if q > -1.0 / (1.0 + eta):
        return _OVERSTEER
    if q >= -(1.0 + eta):
        return _HIGH_OVERSTEER
    if q < -(1.0 + eta):
        return _BREAK_AWAY
    return _NEUTRAL  # NaN


def band(q: float, params: ClassifierParams) -> Cvsi:
    """The cornering class of q, docs/method.md §6 table (no hysteresis).  NaN gives neutral."""
    return _CVSI_OF[_band(q, classifier_constants(params)) + 1]


def _band_hysteresis(q: float, current: int, params: ClassifierConstants) -> int:
    """Band of q with hysteresis on the safe side of every edge: a more severe class (higher
    number, lower q) is entered at the nominal edge — no detection delay; going back to a
    milder one needs q past the edge by ``band_hysteresis``."""
    raw = _band(q, params)
    if not _cornering(current) or raw >= current:
        return raw
    return _band(q - params.band_hysteresis, params)


def _unexplained(measured: float, predicted: float) -> float:
    """Yaw the steering does not explain: the part of |ψ̇| beyond a same-sign prediction."""
    explained = max(0.0, math.copysign(1.0, measured) * predicted) if _isfinite(predicted) else 0.0
    return abs(measured) - explained


def _yaw_threshold(current: int, params: ClassifierConstants) -> float:
    thr = params.yaw_rate_threshold
    if cvsi_unstable(current):
        thr -= params.yaw_rate_threshold_hysteresis
    return thr


def _cornering_q(reference: float, measured: float, floor: float) -> float:
    """q = reference / measured − 1 with a measured value below ``floor`` taken at the floor
    with the reference's sign: its sign is noise, the car is simply not yawing (understeer)."""
    if abs(measured) < floor:
        measured = math.copysign(floor, reference)
    if measured == 0.0:  # floor 0 and no yaw at all
        return math.inf if reference != 0.0 else 0.0
    return reference / measured - 1.0


def _cornering_class(reference: float, measured: float, current: int, params: ClassifierConstants) -> tuple[int, float]:
    q = _cornering_q(reference, measured, params.excitation_floor)
    cls = _band_hysteresis(q, current, params)
    if cvsi_unstable(cls) and abs(measured - reference) < params.unstable_yaw_rate_margin:
        cls = _OVERSTEER  # the yaw rate is not far enough from the reference to be a divergence
    return cls, q


def _straight_class(measured: float, predicted: float, current: int, params: ClassifierConstants) -> int:
    if _unexplained(measured, predicted) >= _yaw_threshold(current, params):
        return _STRAIGHT_UNSTABLE
    return _STRAIGHT_STABLE


def _decide(
    cornering: bool,
    ref: float,
    meas: float,
    pred: float,
    current: int,
    held: int,
    params: ClassifierConstants,
    lead: float,
) -> tuple[int, float, bool]:
    """(candidate class, q (NaN: not evaluated), low excitation) for one reference, before the
    dwell; ``current`` is the last candidate, ``held`` the last stable class; the straight-run
    (µ-split) test is on meas + ``lead`` (see ``filter_lag`` of :func:`classify_values`).
    (A tuple of native ints, floats and bools is a C struct under mypyc: nothing allocated.)"""
    # hysteresis is relative to the last candidate, so a q wobbling on an edge cannot keep
    # resetting the dwell of an unstable class
    floor = params.excitation_floor
    if not cornering:
        q = _cornering_q(ref, meas, floor) if abs(ref) >= floor else _NAN
        return _straight_class(meas + lead, pred, current, params), q, False
    if abs(ref) < floor and abs(meas) < floor:
        return held, _NAN, True
    cls, q = _cornering_class(ref, meas, current, params)
    return cls, q, False


# a sustained excess confirms only while it is at least this share of its peak: still growing
# or holding (a divergence), not decaying (a slalom's β̇ at the steering zero crossing)
SUSTAINED_PEAK_SHARE: Final = 0.8
# the excess confirms a divergence only while the sideslip estimate is not on the other side by
# more than this (rad, 1°; within it its sign is the estimate's error): the excess then makes
# |β| grow.  With β on the other side it makes |β| shrink — the body swinging back onto its path
# after a reversal (β still from the last curve, ψ̇ already the new one's), a recovery.
SIDESLIP_SIGN_FLOOR: Final = 0.017
# time constant (s) of the low-pass on the yaw acceleration of the divergence test: a few ticks,
# so that one quantisation step of the yaw rate cannot reset its dwell
YAW_ACCELERATION_TIME: Final = 0.04


def kinematic_evidence_code(
    yaw_rate: float,
    path_yaw_rate: float,
    wheel_yaw_rate: float,
    sideslip_rate: float,
    sideslip: float,
    sustained: float,
    peak: float,
    current: int,
    params: ClassifierConstants,
    yaw_lead: float,
) -> int:
    """What the kinematic indicator says this tick (docs/theory.md §4).

    ``yaw_rate`` ψ̇ (offset-free), ``path_yaw_rate`` a_y/v, ``wheel_yaw_rate`` the rear
    wheels' (NaN = none), ``sideslip_rate`` β̇ = a_y/v − ψ̇ and ``sideslip`` its leaky
    integral (NaN = kinematics unavailable).  ``sustained``: how long (s) the excess below has
    been at least ``sideslip_rate_confirm``, ``peak`` its largest value since.  ``current``: the
    class reported last tick.

    * CONTRADICTED — ψ̇ differs from the wheel-speed yaw rate by more than
      ``yaw_rate_cross_check`` and the wheels are closer to a_y/v than ψ̇ is (by half of it):
      two independent measurements say the body does not turn as the yaw sensor says.  (A
      car that really slides turns its body, so its wheels agree with ψ̇, not with a_y/v.)
    * The *excess* e = −sign(ψ̇)·β̇ is how much faster the body turns than its path, in the
      direction of its yaw; the *drift* d = −sign(ψ̇)·β the same, accumulated.  A car that
      breaks away has e > 0 growing.  A car whose yaw merely lags the steering (a fast
      reversal) has e < 0 while the yaw still lags (the body turns *back* more slowly than
      the path), which is exactly where q reads 4/5 or −1.
    * STRONG — diverging (e ≥ ``sideslip_rate_confirm`` — a soft car's steady sideslip
      alone is no divergence — and not below :data:`SUSTAINED_PEAK_SHARE` of its peak,
      d ≥ ``envelope_sideslip``) and outside the phase-plane envelope e + k·d ≥ c
      (``envelope_slope``, ``envelope_limit``).
    * CONFIRMS — e ≥ ``sideslip_rate_confirm`` and e ≥ ``sideslip_rate_share``·|ψ̇| (the
      path turns at well under the body's rate: a slide, a µ-split yaw; only at |ψ̇| ≥
      ``yaw_rate_threshold``, where the share means something), or e ≥
      ``sideslip_rate_confirm`` held for ``sideslip_rate_time`` and still near its peak
      (:data:`SUSTAINED_PEAK_SHARE`: a slow divergence grows; in a slalom the excess lasts a
      quarter period too, but it is falling where the yaw lag makes q unstable); once an
      unstable class is reported, also while e > 0 (the slide has not been caught yet).
      Before that, only with d ≥ −:data:`SIDESLIP_SIGN_FLOOR`: an excess against the sideslip
      shrinks |β| (the body swinging back onto its path after a reversal).
    * NONE otherwise (also below ``excitation_floor`` of |ψ̇|, where the sign of e is
      noise); UNAVAILABLE when β̇ is unknown.
    """
    if not (_isfinite(sideslip_rate) and _isfinite(yaw_rate)):
        return EVIDENCE_UNAVAILABLE
    tol = params.yaw_rate_cross_check
    if (
        _isfinite(wheel_yaw_rate)
        and abs(yaw_rate - wheel_yaw_rate) > tol
        and abs(wheel_yaw_rate - path_yaw_rate) < abs(yaw_rate - path_yaw_rate) - 0.5 * tol
    ):
        return EVIDENCE_CONTRADICTED
    if abs(yaw_rate) < params.excitation_floor:
        # the body hardly turns: the sign of the excess below would be noise
        return EVIDENCE_NONE
    sign = 1.0 if yaw_rate >= 0.0 else -1.0
    excess = -sign * sideslip_rate
    drift = -sign * sideslip if _isfinite(sideslip) else 0.0
    if (
        excess >= params.sideslip_rate_confirm
        and drift >= params.envelope_sideslip
        and excess + params.envelope_slope * drift >= params.envelope_limit
        and excess >= SUSTAINED_PEAK_SHARE * peak
    ):
        return EVIDENCE_STRONG
    if (
        excess >= params.sideslip_rate_confirm
        and drift >= -SIDESLIP_SIGN_FLOOR
        and (
            (
                excess >= params.sideslip_rate_share * abs(yaw_rate)
                and abs(yaw_rate + yaw_lead) >= params.yaw_rate_threshold
            )
            or (sustained >= params.sideslip_rate_time and excess >= SUSTAINED_PEAK_SHARE * peak)
        )
    ):
        return EVIDENCE_CONFIRMS
    if cvsi_unstable(current) and excess > 0.0:
        return EVIDENCE_CONFIRMS
    return EVIDENCE_NONE


def kinematic_evidence(
    yaw_rate: float,
    path_yaw_rate: float,
    wheel_yaw_rate: float,
    sideslip_rate: float,
    sideslip: float,
    sustained: float,
    peak: float,
    current: Cvsi | None,
    params: ClassifierParams,
    yaw_lead: float = 0.0,
) -> Evidence:
    """What the kinematic indicator says this tick: :func:`kinematic_evidence_code` (its doc)
    with the class and the verdict as enums and the parameters as configured."""
    return _EVIDENCE_OF[
        kinematic_evidence_code(
            yaw_rate,
            path_yaw_rate,
            wheel_yaw_rate,
            sideslip_rate,
            sideslip,
            sustained,
            peak,
            cvsi_code(current),
            classifier_constants(params),
            yaw_lead,
        )
    ]


class Classifier:
    """The decision logic's state (:class:`ClassifierState`) as a mutable native object, with
    the classes of Table 3 as codes (:data:`CVSI_NOT_AVAILABLE` for None), and its one tick
    (:meth:`classify`: Table 2 with its guards).  After a tick ``q``, ``vch2`` (NaN: None), ``transient`` and
    ``low_excitation`` hold that tick's outputs."""

    def __init__(self) -> None:
        self.cvsi = CVSI_NOT_AVAILABLE  # reported class
        self.held = _STRAIGHT_STABLE  # last stable class, held while excitation is low
        self.cornering = False  # δst,Lim hysteresis
        self.pending = 0.0  # how long (s) an unstable condition has held, not yet reported
        self.candidate = CVSI_NOT_AVAILABLE  # last class before the dwell (the hysteresis reference)
        self.measured = _NAN  # last measured yaw rate (the recovery guard's rate of change)
        self.yaw_acceleration = _NAN  # its rate of change, low-passed (rad/s²)
        self.yaw_peak = _NAN  # peak |ψ̇| while the wheel was turned, since ψ̇ changed sign
        self.straight_time = 0.0  # how long (s) the steering wheel has been straight
        # the last tick's outputs
        self.q = _NAN
        self.vch2 = _NAN
        self.transient = False
        self.low_excitation = False

    def load(self, state: ClassifierState) -> None:
        self.cvsi = cvsi_code(state.cvsi)
        self.held = int(state.held)
        self.cornering = state.cornering
        self.pending = state.pending
        self.candidate = cvsi_code(state.candidate)
        self.measured = state.measured
        self.yaw_acceleration = state.yaw_acceleration
        self.yaw_peak = state.yaw_peak
        self.straight_time = state.straight_time

    def copy_from(self, other: Classifier) -> None:
        """The state (the last tick's outputs are not state)."""
        self.cvsi = other.cvsi
        self.held = other.held
        self.cornering = other.cornering
        self.pending = other.pending
        self.candidate = other.candidate
        self.measured = other.measured
        self.yaw_acceleration = other.yaw_acceleration
        self.yaw_peak = other.yaw_peak
        self.straight_time = other.straight_time

    def snapshot(self) -> ClassifierState:
        held = cvsi_of(self.held)
        assert held is not None
        return ClassifierState(
            cvsi_of(self.cvsi),
            held,
            self.cornering,
            self.pending,
            cvsi_of(self.candidate),
            self.measured,
            self.yaw_acceleration,
            self.yaw_peak,
            self.straight_time,
        )

    def _not_available(self) -> int:
        """Back to the initial state, no outputs: CVSI not available."""
        self.cvsi = CVSI_NOT_AVAILABLE
        self.held = _STRAIGHT_STABLE
        self.cornering = False
        self.pending = 0.0
        self.candidate = CVSI_NOT_AVAILABLE
        self.measured = _NAN
        self.yaw_acceleration = _NAN
        self.yaw_peak = _NAN
        self.straight_time = 0.0
        self.q = _NAN
        self.vch2 = _NAN
        self.transient = False
        self.low_excitation = False
        return CVSI_NOT_AVAILABLE

    def classify(
        self,
        v: float,
        delta: float,
        meas: float,
        kin: float,
        reference: float,
        predicted: float,
        dt: float,
        settled: bool,
        params: ClassifierConstants,
        evidence: int,
        reference_lagged: float,
        predicted_lagged: float,
        slide: float,
        delta_lagged: float,
        filter_lag: float,
        longitudinal_accel: float,
    ) -> int:
        """One tick of the decision logic, in place: :func:`classify_values` (its doc) with the
        classes and the evidence as codes; returns the reported class."""
        if not (_isfinite(v) and _isfinite(delta) and _isfinite(meas) and _isfinite(kin)) or v < params.v_min:
            return self._not_available()
        # the state before this tick
        current = self.cvsi
        held = self.held
        last_candidate = self.candidate
        lim = params.steering_wheel_angle_limit
        if self.cornering:
            lim -= params.steering_wheel_angle_hysteresis
        cornering = abs(delta) >= lim
        dt = dt if (_isfinite(dt) and dt > 0.0) else 0.0
        # the yaw acceleration, low-passed (the recovery guard, the divergence test)
        acc = self.yaw_acceleration
        if dt > 0.0 and _isfinite(self.measured):
            rate = (meas - self.measured) / dt
            acc = rate if not _isfinite(acc) else acc + (1.0 - math.exp(-dt / YAW_ACCELERATION_TIME)) * (rate - acc)
        elif not _isfinite(self.measured):
            acc = _NAN
        braking = _isfinite(longitudinal_accel) and abs(longitudinal_accel) >= params.mu_split_acceleration
        # the persistent-yaw test's memory: the peak of the yaw the last steering input built (the
        # largest |ψ̇| while the wheel was turned, since ψ̇ last changed sign), and how long the
        # steering wheel has been straight
        peak = self.yaw_peak
        if not _isfinite(peak) or not _isfinite(self.measured) or meas * self.measured <= 0.0:
            peak = abs(meas) if cornering else 0.0
        elif cornering and abs(meas) > peak:
            peak = abs(meas)
        straight_time = 0.0 if cornering else self.straight_time + dt
        lead = filter_lag * acc if (braking and _isfinite(acc) and _isfinite(filter_lag)) else 0.0

        dynamic = params.dynamic and _isfinite(reference)
        lagged = False
        if dynamic:
            pred = predicted if _isfinite(predicted) else _NAN
            candidate, q, low_excitation = _decide(cornering, reference, meas, pred, last_candidate, held, params, lead)
            lagged = _isfinite(reference_lagged)
            if lagged:
                # the milder of the two verdicts: the car's own lag lies between the two references
                pred_lag = predicted_lagged if _isfinite(predicted_lagged) else _NAN
                cornering_lag = cornering or (_isfinite(delta_lagged) and abs(delta_lagged) >= lim)
                alt, q_alt, low_alt = _decide(
                    cornering_lag, reference_lagged, meas, pred_lag, last_candidate, held, params, lead
                )
                if _severity(alt) < _severity(candidate):
                    candidate, q, low_excitation = alt, q_alt, low_alt
            # what the paper's static formula alone would say: differs = the guard holds the class
            static, q_static, static_low = _decide(cornering, kin, meas, _NAN, last_candidate, held, params, lead)
            transient = static != candidate and not static_low
            if (
                cornering
                and cvsi_unstable(static)
                and not cvsi_unstable(candidate)
                and _unexplained(meas, reference) >= _yaw_threshold(last_candidate, params)
                and not (lagged and _unexplained(meas, reference_lagged) < _yaw_threshold(last_candidate, params))
            ):
                # the yaw is not the lagging response the reference expects: it exceeds even the
                # dynamic kinematic (neutral-steer) reference by the µ-split threshold — a real
                # divergence, e.g. the driver counter-steering a sliding car.  The static verdict
                # stands, without the reference's lag.
                candidate, q, low_excitation, transient = static, q_static, static_low, False
        else:
            candidate, q, low_excitation = _decide(cornering, kin, meas, _NAN, last_candidate, held, params, lead)
            transient = False

        # recovery guard: a new unstable verdict is held while |ψ̇| is falling — the yaw moment on
        # the car is restoring: it is following the steering, only later than both references (a
        # saturated front axle in a steering reversal, the yaw of a lane change dying out once the
        # wheel is straight: the last manoeuvre's yaw, not a µ-split's); the yaw moment of a car
        # that lets go turns it further, or holds it against the counter-steer.
        # Settling guard: a reference fresh from a (re)start assumed a steady state it may not
        # have had (start-up, a long input gap in a slalom): no new unstable verdict from it yet.
        current_unstable = cvsi_unstable(current)
        strong = evidence == EVIDENCE_STRONG
        # Divergence test (the fast path of a spin): the body turns faster than every neutral-steer
        # reference the steering gives — static ψ̇_kin, dynamic, lagged — by the unstable margin, its yaw rate
        # still grows, and the kinematics see it turn away from its path with |β| growing.  With the
        # steering held (braking or lifting off in a turn, the rear on ice) that is the unstable
        # yaw mode itself; q reaches the break-away band only once the yaw has run far ahead.
        # the yaw moment on the car is restoring (|ψ̇| falling): it is being caught — the envelope
        # alone does not then raise break-away before q does (the second half of a lane change)
        yaw_restored = _isfinite(acc) and math.copysign(1.0, meas) * acc <= -params.recovery_yaw_acceleration
        diverging = False
        if dynamic and cornering and _isfinite(slide) and _isfinite(acc) and evidence != EVIDENCE_CONTRADICTED:
            sign = 1.0 if meas >= 0.0 else -1.0
            demand = max(sign * kin, sign * reference)
            if lagged:
                demand = max(demand, sign * reference_lagged)
            # while the car brakes or accelerates, the level test is on meas + lead (τ_f·ψ̈, the exact
            # inverse of the input low-pass, as for ψ̇_thr below): a growing yaw crosses the
            # neutral-steer demand τ_f (32 ms) later through the filter than it does on the car.  Only
            # then (lead = 0 otherwise), as for the µ-split path: ungated, a laggier car's lane change
            # (held-out --car-spread seed 124) raised a false tick, and no spin was flagged sooner.
            diverging = (
                slide >= params.sideslip_rate_confirm
                and sign * (meas + lead) - demand >= params.unstable_yaw_rate_margin
                and sign * acc >= params.divergence_yaw_acceleration
            )
        # Persistent yaw: with the wheel straight nothing steers the yaw back; a stable car's dies out
        # by its own yaw mode (2/a1 = 0.29 s for Table 1 at 80 km/h: 3 % of its peak after 1 s).  The
        # yaw the last steering input built, still at straight_yaw_ratio of its peak then after
        # straight_yaw_time, is held by the axles (both saturated, the car drifting): it yaws without
        # steering input, the straight run's −1 — what FMVSS 126 fails a sine with dwell for (its 4 A
        # runs: 42 % of the peak 1.0 s after the steer, the secant truth never past its limit).
        # Measured over that time, not as a rate: the lags of a manoeuvre last 0.1-0.25 s, and in the
        # first 0.5 s a run that passes (27 %) decays as one that fails (37 %) does.  It stands without
        # kinematic confirmation and while the yaw falls (its evidence is the persistence itself, over
        # a second), never against a yaw sensor the wheels contradict, and only for a yaw no larger
        # than that peak (one that grows on a straight wheel is a new yaw, for the tests above: a
        # µ-split, a slow spin).
        persistent = (
            params.straight_yaw_time > 0.0
            and not cornering
            and straight_time >= params.straight_yaw_time - 1e-9
            and params.straight_yaw_ratio * peak <= abs(meas) <= peak
            and evidence != EVIDENCE_CONTRADICTED
        )
        # a slide: the body turns away from its path (|β| growing) at a yaw rate that means something
        # (ψ̇_thr: below it the direction the excess is measured in is barely defined), and its yaw
        # is not being caught
        sliding = (
            _isfinite(slide)
            and slide >= params.sideslip_rate_confirm
            and abs(meas + lead) >= params.yaw_rate_threshold
            and not yaw_restored
        )
        persistent = persistent and candidate == _STRAIGHT_UNSTABLE
        if (
            cvsi_unstable(candidate)
            and not strong
            and not persistent
            and (evidence == EVIDENCE_CONTRADICTED or (evidence == EVIDENCE_NONE and not sliding))
        ):
            # the model says unstable, the kinematics say the car follows its path: the yaw lags
            # the steering (or a sensor lies) — keep the last stable class, flag the transient.
            # (A slide below the confirmation levels does not veto a q that is already unstable:
            # the driver counter-steering a car whose yaw holds against it.)
            candidate = held
            transient = True
        elif strong and candidate == _OVERSTEER and not yaw_restored:
            # q already says the car turns more than its steering asks, and it turns away from its
            # path beyond the envelope: break-away now, before q reaches its band.  (Not against
            # an understeer or neutral verdict: a soft car's hard lane change reaches 9° of
            # sideslip, stably, with the envelope exceeded.)
            candidate = _BREAK_AWAY
            transient = False
        if diverging:
            candidate = _BREAK_AWAY
            transient = False
        if cvsi_unstable(candidate) and not current_unstable:
            # (on the low-passed yaw acceleration: a single quantisation step cannot end the hold)
            recovering = yaw_restored and not persistent
            if recovering or (dynamic and not settled and not strong):
                candidate = current if current != CVSI_NOT_AVAILABLE else held
                transient = True

        # dwell: an unstable class must persist before it is reported; switching among the
        # unstable classes (4 <-> 5, say) once one is reported needs no new dwell
        pending = 0.0
        if cvsi_unstable(candidate):
            if current_unstable:
                reported = candidate
            else:
                pending = self.pending + dt
                # the µ-split fast path: a yaw the (straight) steering does not explain, and the
                # kinematics confirm the body turns faster than its path — two independent
                # measurements agree, so the dwell that guards against a glitch of one can be shorter
                confirmed = braking and (
                    (candidate == _STRAIGHT_UNSTABLE and (strong or evidence == EVIDENCE_CONFIRMS))
                    # the divergence test while braking in a turn: the same two measurements agree
                    # (the yaw beyond every neutral-steer reference, and growing; the body sliding
                    # away from its path, |β| growing — the kinematics, not CONTRADICTED)
                    or (diverging and candidate == _BREAK_AWAY)
                )
                if pending >= (params.confirmed_dwell if confirmed else params.unstable_dwell) - 1e-9:
                    reported, pending = candidate, 0.0
                else:
                    reported = current if current != CVSI_NOT_AVAILABLE else held
        else:
            reported = candidate
        vch2 = _NAN
        if _isfinite(q):
            vch2 = v * v / q if q != 0.0 else math.inf
        else:
            q = _NAN  # not evaluated, or not finite: None
        self.cvsi = reported
        self.held = held if cvsi_unstable(reported) else reported
        self.cornering = cornering
        self.pending = pending
        self.candidate = candidate
        self.measured = meas
        self.yaw_acceleration = acc
        self.yaw_peak = peak
        self.straight_time = straight_time
        self.q = q
        self.vch2 = vch2
        self.transient = transient
        self.low_excitation = low_excitation
        return reported


def classify_values(
    state: ClassifierState,
    v: float,
    delta: float,
    meas: float,
    kin: float,
    reference: float,
    predicted: float,
    dt: float,
    settled: bool,
    params: ClassifierParams,
    evidence: Evidence = Evidence.UNAVAILABLE,
    reference_lagged: float = math.nan,
    predicted_lagged: float = math.nan,
    slide: float = math.nan,
    delta_lagged: float = math.nan,
    filter_lag: float = 0.0,
    longitudinal_accel: float = math.nan,
) -> tuple[ClassifierState, Cvsi | None, float | None, float | None, bool, bool, Cvsi | None]:
    """One tick of the decision logic (docs/theory.md §4).  Never raises.

    ``v``, ``delta``: speed and steering wheel angle.  ``meas``: the measured yaw rate
    (offset-compensated) or a_y/v.  ``kin``: the static kinematic reference ψ̇_kin = v δst /
    (i_st l) (Eq. 12).  ``reference``: the dynamic kinematic reference (equals ``kin`` in
    steady state; NaN = use ``kin``).  ``predicted``: the reference vehicle's predicted yaw
    rate (what the steering explains; NaN = none).  ``dt``: time since the previous tick.
    ``settled``: False while the dynamic reference is fresh from a (re)start.
    ``evidence``: the kinematic indicator's verdict (:func:`kinematic_evidence`).
    ``reference_lagged`` / ``predicted_lagged``: the same references from the model driven by
    a lagged δst (a car that answers its steering later than the linear model; NaN = none):
    an unstable verdict must hold against both — a yaw one of them explains is no divergence.
    ``delta_lagged``: that lagged δst; the lagged verdict is a cornering one while it is beyond
    δst,Lim (a fast reversal through zero is no straight run for a car still answering it).
    ``filter_lag``: the time constant τ_f (s) of the first-order low-pass ``meas`` came through.
    The µ-split threshold ψ̇_thr is a level crossing, where that filter's delay adds straight
    to the detection delay; it is tested on meas + τ_f·ψ̈ — the exact inverse of a first-order
    filter (x = y + τ_f ẏ), with ψ̈ itself low-passed.  ``longitudinal_accel`` (m/s², the
    wheel speeds' rate; NaN = unknown): that lead and the shorter dwell of the µ-split fast
    path only while the car brakes or accelerates by ``mu_split_acceleration`` — the paper's
    −1 is "braking or accelerating on µ-split"; a yaw on a straight wheel at constant speed
    (a sensor, a steering angle frozen at a turn-in) gets the normal dwell.
    ``slide``: the kinematic excess −sign(ψ̇)·β̇ (rad/s) while it makes |β| grow, else ≤ 0
    (NaN = none): with it, the divergence test below may raise break-away before q does.

    Returns (new state, cvsi or None when not available, q, vch2 = v²/q, transient,
    low_excitation, candidate = the class before the dwell); q and vch2 None when not
    evaluated.  (:meth:`Classifier.classify` on a copy of ``state``.)"""
    c = Classifier()
    c.load(state)
    reported = c.classify(
        v,
        delta,
        meas,
        kin,
        reference,
        predicted,
        dt,
        settled,
        classifier_constants(params),
        int(evidence),
        reference_lagged,
        predicted_lagged,
        slide,
        delta_lagged,
        filter_lag,
        longitudinal_accel,
    )
    q, vch2 = c.q, c.vch2
    return (
        c.snapshot() if reported != CVSI_NOT_AVAILABLE else _STATE0,
        cvsi_of(reported),
        None if q != q else q,
        None if vch2 != vch2 else vch2,
        c.transient,
        c.low_excitation,
        cvsi_of(c.candidate),
    )


_STATE0 = ClassifierState()
