"""CVSI decision logic — paper Table 2 / Table 3 / Fig. 7, docs/method.md §6 — with its guards.

Pure: :func:`classify_values` maps (state, one tick's conditioned inputs, thresholds) to
(new state, output); the state is an immutable record.  Total: any float input, NaN and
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
  neutral-steer reference, still growing, the body sliding: break-away before q gets there;
* **µ-split fast path** — −1 confirmed by the kinematics needs only ``confirmed_dwell``.
"""

from __future__ import annotations

import math
from typing import Final

from .params import ClassifierParams
from .record import Record
from .types import Cvsi, Evidence

__all__ = ["SIDESLIP_SIGN_FLOOR", "ClassifierState", "band", "classify_values", "kinematic_evidence"]


def _isfinite(x: float) -> bool:
    """``math.isfinite`` as a native comparison (``x - x`` is NaN for NaN and ±inf, 0.0 for
    every finite x): compiled, ``math.isfinite`` is a boxed call (issue 15)."""
    return x - x == 0.0


_UNSTABLE = frozenset((Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY))
_CORNERING = (Cvsi.UNDERSTEER, Cvsi.NEUTRAL, Cvsi.OVERSTEER, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY)
# how far a class is from a car that follows its steering (the order in which two verdicts
# on the same tick are reconciled: the milder one stands)
_SEVERITY = {
    Cvsi.STRAIGHT_STABLE: 0,
    Cvsi.UNDERSTEER: 1,
    Cvsi.NEUTRAL: 2,
    Cvsi.OVERSTEER: 3,
    Cvsi.HIGH_OVERSTEER: 4,
    Cvsi.STRAIGHT_UNSTABLE: 5,
    Cvsi.BREAK_AWAY: 6,
}


class ClassifierState(Record):
    """What the decision logic remembers between ticks (immutable; see :mod:`cvsi_can.record`)."""

    _fields = ("cvsi", "held", "cornering", "pending", "candidate", "measured", "yaw_acceleration")

    def __init__(
        self,
        cvsi: Cvsi | None = None,
        held: Cvsi = Cvsi.STRAIGHT_STABLE,
        cornering: bool = False,
        pending: float = 0.0,
        candidate: Cvsi | None = None,
        measured: float = math.nan,
        yaw_acceleration: float = math.nan,
    ) -> None:
        self.cvsi: Final[Cvsi | None] = cvsi  # reported class
        self.held: Final[Cvsi] = held  # last stable class, held while excitation is low
        self.cornering: Final[bool] = cornering  # δst,Lim hysteresis
        self.pending: Final[float] = pending  # how long (s) an unstable condition has held, not yet reported
        self.candidate: Final[Cvsi | None] = candidate  # last class before the dwell (the hysteresis reference)
        self.measured: Final[float] = measured  # last measured yaw rate (the recovery guard's rate of change)
        self.yaw_acceleration: Final[float] = yaw_acceleration  # its rate of change, low-passed (rad/s²)


def band(q: float, params: ClassifierParams) -> Cvsi:
    """The cornering class of q, docs/method.md §6 table (no hysteresis).  NaN gives neutral."""
    eps, eta = params.neutral_band, params.high_oversteer_band
    if q > eps:
        return Cvsi.UNDERSTEER
    if q >= -eps:
        return Cvsi.NEUTRAL
    if q > -1.0 / (1.0 + eta):
        return Cvsi.OVERSTEER
    if q >= -(1.0 + eta):
        return Cvsi.HIGH_OVERSTEER
    if q < -(1.0 + eta):
        return Cvsi.BREAK_AWAY
    return Cvsi.NEUTRAL  # NaN


def _band_hysteresis(q: float, current: Cvsi | None, params: ClassifierParams) -> Cvsi:
    """Band of q with hysteresis on the safe side of every edge: a more severe class (higher
    number, lower q) is entered at the nominal edge — no detection delay; going back to a
    milder one needs q past the edge by ``band_hysteresis``."""
    raw = band(q, params)
    if current is None or current not in _CORNERING or raw >= current:
        return raw
    return band(q - params.band_hysteresis, params)


def _unexplained(measured: float, predicted: float) -> float:
    """Yaw the steering does not explain: the part of |ψ̇| beyond a same-sign prediction."""
    explained = max(0.0, math.copysign(1.0, measured) * predicted) if _isfinite(predicted) else 0.0
    return abs(measured) - explained


def _yaw_threshold(current: Cvsi | None, params: ClassifierParams) -> float:
    thr = params.yaw_rate_threshold
    if current is not None and current.unstable:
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


def _cornering_class(
    reference: float, measured: float, current: Cvsi | None, params: ClassifierParams
) -> tuple[Cvsi, float]:
    q = _cornering_q(reference, measured, params.excitation_floor)
    cls = _band_hysteresis(q, current, params)
    if cls in _UNSTABLE and abs(measured - reference) < params.unstable_yaw_rate_margin:
        cls = Cvsi.OVERSTEER  # the yaw rate is not far enough from the reference to be a divergence
    return cls, q


def _straight_class(measured: float, predicted: float, current: Cvsi | None, params: ClassifierParams) -> Cvsi:
    if _unexplained(measured, predicted) >= _yaw_threshold(current, params):
        return Cvsi.STRAIGHT_UNSTABLE
    return Cvsi.STRAIGHT_STABLE


def _decide(
    cornering: bool,
    ref: float,
    meas: float,
    pred: float,
    state: ClassifierState,
    params: ClassifierParams,
    lead: float = 0.0,
) -> tuple[Cvsi, float | None, bool]:
    """(candidate class, q, low excitation) for one reference, before the dwell; the straight-run
    (µ-split) test is on meas + ``lead`` (see ``filter_lag`` of :func:`classify_values`)."""
    # hysteresis is relative to the last candidate, so a q wobbling on an edge cannot keep
    # resetting the dwell of an unstable class
    current = state.candidate
    floor = params.excitation_floor
    if not cornering:
        q = _cornering_q(ref, meas, floor) if abs(ref) >= floor else None
        return _straight_class(meas + lead, pred, current, params), q, False
    if abs(ref) < floor and abs(meas) < floor:
        return state.held, None, True
    cls, q = _cornering_class(ref, meas, current, params)
    return cls, q, False


# a sustained excess confirms only while it is at least this share of its peak: still growing
# or holding (a divergence), not decaying (a slalom's β̇ at the steering zero crossing)
SUSTAINED_PEAK_SHARE = 0.8
# the excess confirms a divergence only while the sideslip estimate is not on the other side by
# more than this (rad, 1°; within it its sign is the estimate's error): the excess then makes
# |β| grow.  With β on the other side it makes |β| shrink — the body swinging back onto its path
# after a reversal (β still from the last curve, ψ̇ already the new one's), a recovery.
SIDESLIP_SIGN_FLOOR = 0.017
# time constant (s) of the low-pass on the yaw acceleration of the divergence test: a few ticks,
# so that one quantisation step of the yaw rate cannot reset its dwell
YAW_ACCELERATION_TIME = 0.04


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
        return Evidence.UNAVAILABLE
    tol = params.yaw_rate_cross_check
    if (
        _isfinite(wheel_yaw_rate)
        and abs(yaw_rate - wheel_yaw_rate) > tol
        and abs(wheel_yaw_rate - path_yaw_rate) < abs(yaw_rate - path_yaw_rate) - 0.5 * tol
    ):
        return Evidence.CONTRADICTED
    if abs(yaw_rate) < params.excitation_floor:
        # the body hardly turns: the sign of the excess below would be noise
        return Evidence.NONE
    sign = 1.0 if yaw_rate >= 0.0 else -1.0
    excess = -sign * sideslip_rate
    drift = -sign * sideslip if _isfinite(sideslip) else 0.0
    if (
        excess >= params.sideslip_rate_confirm
        and drift >= params.envelope_sideslip
        and excess + params.envelope_slope * drift >= params.envelope_limit
        and excess >= SUSTAINED_PEAK_SHARE * peak
    ):
        return Evidence.STRONG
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
        return Evidence.CONFIRMS
    if current in _UNSTABLE and excess > 0.0:
        return Evidence.CONFIRMS
    return Evidence.NONE


_STATE0 = ClassifierState()
_NOT_AVAILABLE_VALUES = (_STATE0, None, None, None, False, False, None)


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
    evaluated.  Plain values, no input/output records: this runs every tick."""
    if not (_isfinite(v) and _isfinite(delta) and _isfinite(meas) and _isfinite(kin)) or v < params.v_min:
        return _NOT_AVAILABLE_VALUES
    lim = params.steering_wheel_angle_limit
    if state.cornering:
        lim -= params.steering_wheel_angle_hysteresis
    cornering = abs(delta) >= lim
    dt = dt if (_isfinite(dt) and dt > 0.0) else 0.0
    # the yaw acceleration, low-passed (the recovery guard, the divergence test)
    acc = state.yaw_acceleration
    if dt > 0.0 and _isfinite(state.measured):
        rate = (meas - state.measured) / dt
        acc = rate if not _isfinite(acc) else acc + (1.0 - math.exp(-dt / YAW_ACCELERATION_TIME)) * (rate - acc)
    elif not _isfinite(state.measured):
        acc = math.nan
    braking = _isfinite(longitudinal_accel) and abs(longitudinal_accel) >= params.mu_split_acceleration
    lead = filter_lag * acc if (braking and _isfinite(acc) and _isfinite(filter_lag)) else 0.0

    dynamic = params.reference == "dynamic" and _isfinite(reference)
    if dynamic:
        pred = predicted if _isfinite(predicted) else math.nan
        candidate, q, low_excitation = _decide(cornering, reference, meas, pred, state, params, lead)
        lagged = _isfinite(reference_lagged)
        if lagged:
            # the milder of the two verdicts: the car's own lag lies between the two references
            pred_lag = predicted_lagged if _isfinite(predicted_lagged) else math.nan
            cornering_lag = cornering or (_isfinite(delta_lagged) and abs(delta_lagged) >= lim)
            alt, q_alt, low_alt = _decide(cornering_lag, reference_lagged, meas, pred_lag, state, params, lead)
            if _SEVERITY[alt] < _SEVERITY[candidate]:
                candidate, q, low_excitation = alt, q_alt, low_alt
        # what the paper's static formula alone would say: differs = the guard holds the class
        static, q_static, static_low = _decide(cornering, kin, meas, math.nan, state, params, lead)
        transient = static != candidate and not static_low
        if (
            cornering
            and static in _UNSTABLE
            and candidate not in _UNSTABLE
            and _unexplained(meas, reference) >= _yaw_threshold(state.candidate, params)
            and not (lagged and _unexplained(meas, reference_lagged) < _yaw_threshold(state.candidate, params))
        ):
            # the yaw is not the lagging response the reference expects: it exceeds even the
            # dynamic kinematic (neutral-steer) reference by the µ-split threshold — a real
            # divergence, e.g. the driver counter-steering a sliding car.  The static verdict
            # stands, without the reference's lag.
            candidate, q, low_excitation, transient = static, q_static, static_low, False
    else:
        candidate, q, low_excitation = _decide(cornering, kin, meas, math.nan, state, params, lead)
        transient = False

    # recovery guard: a new unstable verdict is held while |ψ̇| is falling — the yaw moment on
    # the car is restoring: it is following the steering, only later than both references (a
    # saturated front axle in a steering reversal, the yaw of a lane change dying out once the
    # wheel is straight: the last manoeuvre's yaw, not a µ-split's); the yaw moment of a car
    # that lets go turns it further, or holds it against the counter-steer.
    # Settling guard: a reference fresh from a (re)start assumed a steady state it may not
    # have had (start-up, a long input gap in a slalom): no new unstable verdict from it yet.
    current = state.cvsi
    current_unstable = current in _UNSTABLE  # None is not: Cvsi.unstable without the call
    strong = evidence is Evidence.STRONG
    # Divergence test (the fast path of a spin): the body turns faster than every neutral-steer
    # reference the steering gives — static ψ̇_kin, dynamic, lagged — by the unstable margin, its yaw rate
    # still grows, and the kinematics see it turn away from its path with |β| growing.  With the
    # steering held (braking or lifting off in a turn, the rear on ice) that is the unstable
    # yaw mode itself; q reaches the break-away band only once the yaw has run far ahead.
    # the yaw moment on the car is restoring (|ψ̇| falling): it is being caught — the envelope
    # alone does not then raise break-away before q does (the second half of a lane change)
    yaw_restored = _isfinite(acc) and math.copysign(1.0, meas) * acc <= -params.recovery_yaw_acceleration
    diverging = False
    if dynamic and cornering and _isfinite(slide) and _isfinite(acc) and evidence is not Evidence.CONTRADICTED:
        sign = 1.0 if meas >= 0.0 else -1.0
        demand = max(sign * kin, sign * reference)
        if lagged:
            demand = max(demand, sign * reference_lagged)
        diverging = (
            slide >= params.sideslip_rate_confirm
            and sign * meas - demand >= params.unstable_yaw_rate_margin
            and sign * acc >= params.divergence_yaw_acceleration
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
    if (
        candidate in _UNSTABLE
        and not strong
        and (evidence is Evidence.CONTRADICTED or (evidence is Evidence.NONE and not sliding))
    ):
        # the model says unstable, the kinematics say the car follows its path: the yaw lags
        # the steering (or a sensor lies) — keep the last stable class, flag the transient.
        # (A slide below the confirmation levels does not veto a q that is already unstable:
        # the driver counter-steering a car whose yaw holds against it.)
        candidate = state.held
        transient = True
    elif strong and candidate is Cvsi.OVERSTEER and not yaw_restored:
        # q already says the car turns more than its steering asks, and it turns away from its
        # path beyond the envelope: break-away now, before q reaches its band.  (Not against
        # an understeer or neutral verdict: a soft car's hard lane change reaches 9° of
        # sideslip, stably, with the envelope exceeded.)
        candidate = Cvsi.BREAK_AWAY
        transient = False
    if diverging:
        candidate = Cvsi.BREAK_AWAY
        transient = False
    if candidate in _UNSTABLE and not current_unstable:
        # (on the low-passed yaw acceleration: a single quantisation step cannot end the hold)
        recovering = yaw_restored
        if recovering or (dynamic and not settled and not strong):
            candidate = current if current is not None else state.held
            transient = True

    # dwell: an unstable class must persist before it is reported; switching among the
    # unstable classes (4 <-> 5, say) once one is reported needs no new dwell
    pending = 0.0
    if candidate in _UNSTABLE:
        if current_unstable:
            reported = candidate
        else:
            pending = state.pending + dt
            # the µ-split fast path: a yaw the (straight) steering does not explain, and the
            # kinematics confirm the body turns faster than its path — two independent
            # measurements agree, so the dwell that guards against a glitch of one can be shorter
            confirmed = candidate is Cvsi.STRAIGHT_UNSTABLE and braking and (strong or evidence is Evidence.CONFIRMS)
            if pending >= (params.confirmed_dwell if confirmed else params.unstable_dwell) - 1e-9:
                reported, pending = candidate, 0.0
            else:
                reported = current if current is not None else state.held
    else:
        reported = candidate
    held = state.held if reported in _UNSTABLE else reported
    vch2: float | None = None
    if q is not None:
        if _isfinite(q):
            vch2 = v * v / q if q != 0.0 else math.inf
        else:
            q = None
    new_state = ClassifierState(reported, held, cornering, pending, candidate, meas, acc)
    return new_state, reported, q, vch2, transient, low_excitation, candidate
