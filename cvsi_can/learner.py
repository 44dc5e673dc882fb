"""Online learning while driving: vch² with its uncertainty, the sensor offsets, profile suspects.

Pure (no I/O, no clock: every time is passed in), called once per tick by
:class:`~cvsi_can.core.MonitorCore` (:class:`OnlineLearner`, made by :class:`~cvsi_can.io.diag.DiagOutput`), so the
daemon, replay and bench learn alike.  It **reports** (frame ``CVSI_Diag``, docs/online-learning.md);
it does not feed the classifier: ``CVSI_Status`` and the class are what they are without it.
The extension point is :func:`learned_vch2`: a classifier that wants the learned vch² instead
of the profile's Eq. 11 reads it (with :attr:`LearnerState.k_var`) from there.

**Windows.**  Every tick adds the conditioned inputs (the core's low-passed v, δst, ψ̇, a_y,
the rear-wheel yaw rate ψ̇_w = (v_RR − v_RL)/track) to a 0.5 s window; a window with a
missing input or an unstable class is dropped.  A closed window is *quasi-steady* when the
yaw rate moved less than :data:`YAW_SPREAD_MAX` (|ψ̈| ≲ 0.08 rad/s²) and the speed less than
:data:`SPEED_CHANGE_MAX` in it — the gates of openpilot's ``paramsd`` (speed, steering, yaw
validity, low yaw acceleration, not unstable) in window form.  Only quasi-steady windows
teach anything: Eq. 9 holds only there.

**vch².**  A scalar Kalman filter on the understeer coefficient ``K = 1/vch²`` (linear in the
measurements, finite through neutral steer, where vch² is not).  Eq. 9 written for one
window, ``ψ̇ = ψ̇_kin / (1 + v² K)`` with ``ψ̇_kin = v (δst − b_δ) / (i_st l)``, is

    z = ψ̇_kin − ψ̇  =  (v² ψ̇) · K  + noise,        H = v² ψ̇,

with ψ̇ the yaw rate less its learned offset b_ψ.  K is a random walk (:data:`K_RATE`,
per √s) so that a change of the car (a rear-grip drop) is followed; the prior is the
profile's Eq. 11.  Learned only in cornering windows (|ψ̇| ≥ :data:`CORNER_YAW`, v ≥
:data:`VCH_SPEED_MIN`, |a_y| ≤ :data:`AY_MAX`: near enough the tyres' linear range) that
are settled over two windows, and never while a sign or unit suspect is raised (a wrong
profile must not be learned; raising one restarts K from the prior).

**Offsets.**  On straight windows (|ψ̇_w| < :data:`STRAIGHT_YAW`) the wheel-speed yaw rate is
the reference: ``ψ̇ − ψ̇_w = b_ψ − c v`` gives the yaw-rate offset b_ψ and, jointly, the
wheel-speed yaw rate's own bias c per m/s (a rolling-radius mismatch of the rear tyres;
standing still, ψ̇ is b_ψ itself); the steering offset is ``δst − i_st l (1 + v² K₀)
(ψ̇_w − c v) / v`` (Eq. 9 solved for δst).  Kalman filters with slow random walks.  A −10°
steering offset turns an understeering car into an "oversteering" one in Eq. 12; here it is
learned and taken out of ψ̇_kin.

**Profile suspects.**  Four measurements of the car's turning, each with its own sign and
unit in the profile (as ``cvsi-can calibrate`` uses them): ``W`` the rear-wheel yaw rate
(its sign fixed by where the wheels are), ``Y`` the yaw-rate sensor, ``S`` the yaw rate the
steering predicts through the profile's model, ``v (δst − b_δ)/(i_st l (1 + v² K₀))``, and ``A``
= a_y / v.  Over the quasi-steady windows (exponential memory :data:`MEMORY`) the
correlation of every pair is kept.  A sensor whose sign disagrees with at least two of the
others, while no other does, has the wrong sign (W: left and right wheels swapped).  The
pair slopes give the units: k_WY = ψ̇_w/ψ̇ and k_AY = a_y/(v ψ̇) are 1 on a right profile; a
wheel-speed scale f gives (f, 1/f), a yaw-rate scale (1/f, 1/f), an a_y scale (1, f).  The
steering gain g = ψ̇ / S is 1 when ratio and unit are right (deg read as rad: 1/57; i_st
twice too large: 2).  A condition must hold on :data:`RAISE_WINDOWS` evaluations in a row
to raise its bit, and the check must pass :data:`CLEAR_WINDOWS` in a row to clear it (no
evidence clears nothing); a pair counts
only with enough excitation (:data:`EXCITATION`, :data:`MIN_WINDOWS`), so neither a single
spike nor a straight road can raise anything.

The state is a mutable slotted dataclass changed in place by :func:`learner_step`: building a
new state every tick would cost more than the step (the learner's budget is ~2 µs a tick in
pure Python; ``benchmarks/online_learner.py`` measures it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

from . import model
from .config import Config

__all__ = [
    "SUSPECTS",
    "LearnerParams",
    "LearnerState",
    "OnlineLearner",
    "learned_vch",
    "learned_vch2",
    "learner_step",
    "report",
    "suspect_names",
]

_NAN: Final = math.nan

# --------------------------------------------------------------------------- gates (docs/online-learning.md)
WINDOW: Final = 0.5  # s: one quasi-steady window
GAP: Final = 0.1  # s between two ticks beyond which the open window is dropped (a gap, a new file)
MIN_TICKS: Final = 5  # ticks a window needs to count
STANDSTILL_SPEED: Final = 0.3  # m/s: below, the car stands (ψ̇ = 0 exactly)
SPEED_MIN: Final = 5.0  # m/s: offsets and suspects learn above this (wheel-speed yaw rate resolution)
VCH_SPEED_MIN: Final = 8.0  # m/s: vch² needs v² ψ̇ large enough to tell understeer
YAW_SPREAD_MAX: Final = 0.04  # rad/s: max − min of ψ̇ within a window (quasi-steady)
SPEED_CHANGE_MAX: Final = 1.0  # m/s within a window (|v̇| ≲ 2 m/s²)
AY_MAX: Final = 6.0  # m/s² (0.6 g): below, the tyres are near enough linear for Eq. 9 (vch² only)
STRAIGHT_YAW: Final = 0.015  # rad/s (0.86 °/s): |ψ̇_w| below is straight driving (offset learning)
CORNER_YAW: Final = 0.04  # rad/s (2.3 °/s): vch² learns at or above this yaw rate
OFFSET_RESIDUAL_MAX: Final = 0.1  # rad/s: a straight-window ψ̇ − ψ̇_w beyond this is no offset
STEADY_SHARE: Final = 0.05  # vch² learns from a window whose ψ̇_kin and ψ̇ are within 5 % ...
STEADY_FLOOR: Final = 0.002  # rad/s (+ this) of the previous window's (1 s steady in all)

# --------------------------------------------------------------------------- filter noise
K_RATE: Final = 1.0e-4  # 1/m² per √s: random walk of K = 1/vch² (tracks a 30 % rear-grip drop in ~5 s)
K_SIGMA0: Final = 2.0e-3  # 1/m²: prior σ of K around the profile's Eq. 11 (vch 15 m/s .. neutral)
K_NOISE_FLOOR: Final = 0.003  # rad/s: σ of z = ψ̇_kin − ψ̇ of one window, absolute part ...
K_NOISE_SHARE: Final = 0.03  # ... and relative to ψ̇_kin (transients, nonlinearity the gates let through)
YAW_OFFSET_NOISE: Final = 0.003  # rad/s: σ of one straight window's ψ̇ − ψ̇_w (wheel-speed noise, driver)
YAW_OFFSET_STANDSTILL_NOISE: Final = 0.001  # rad/s: standing, only the sensor noise
YAW_OFFSET_RATE: Final = 2.0e-5  # rad/s per √s: sensor drift
STEER_OFFSET_NOISE: Final = 0.01  # rad: σ of one straight window's δst residual
STEER_OFFSET_RATE: Final = 1.0e-4  # rad per √s
OFFSET_SIGMA0: Final = 0.1  # prior σ of both offsets (rad/s, rad)
WHEEL_BIAS_SIGMA0: Final = 0.002 / 1.5  # rad/m: prior σ of ψ̇_w's bias per m/s (0.2 % rolling-radius mismatch)
CONVERGED_SHARE: Final = 0.2  # σ_K ≤ this × |K|: vch² is converged (σ_vch ≤ 10 % of vch)

# --------------------------------------------------------------------------- supervision
MEMORY: Final = 60.0  # s: time constant of the pair statistics (exponential forgetting per window)
EXCITATION: Final = 0.001  # rad/s: σ each sensor of a pair must show over the memory
MIN_WINDOWS: Final = 12.0  # windows (weighted) a pair needs
SIGN_Z: Final = 3.5  # |Fisher z| of a pair's correlation that counts as evidence (p ≈ 5e-4 two-sided)
SIGN_CORRELATION: Final = 0.4  # ... and |r| at least this
SCALE_CORRELATION: Final = 0.5  # |r| a pair needs for its slope bracket to count
SCALE_LIMIT: Final = math.log(1.5)  # |ln k| beyond: a unit/scale is wrong (3.6, 57.3, 9.81 are far out)
GAIN_LIMIT: Final = math.log(1.5)  # |ln g| beyond: steering ratio or unit wrong
RAISE_WINDOWS: Final = 4  # consecutive evaluations to raise a suspect bit (2 s of quasi-steady driving)
CLEAR_WINDOWS: Final = 20  # ... and to clear it

# suspect bits, in CVSI_Diag order
SUSPECTS: Final[tuple[str, ...]] = (
    "yaw_sign",
    "steering_sign",
    "lateral_accel_sign",
    "wheel_order",
    "wheel_speed_scale",
    "yaw_rate_scale",
    "lateral_accel_scale",
    "steering_scale",
)
_BIT = {name: 1 << i for i, name in enumerate(SUSPECTS)}
# the bits the window-close path sets, as native constants (each a dict look-up otherwise)
_WHEEL_SPEED_SCALE: Final = _BIT["wheel_speed_scale"]
_YAW_RATE_SCALE: Final = _BIT["yaw_rate_scale"]
_LATERAL_ACCEL_SCALE: Final = _BIT["lateral_accel_scale"]
_STEERING_SCALE: Final = _BIT["steering_scale"]
# the sign bit of each sensor, in _SENSORS order
_SIGN_BIT: Final = (_BIT["wheel_order"], _BIT["yaw_sign"], _BIT["steering_sign"], _BIT["lateral_accel_sign"])
# a suspect that makes the vch² learning meaningless: a sign or a unit of ψ̇, v or a_y.  Not the
# steering gain: a car that has changed (a rear-grip drop at high speed) moves it too, and the
# filter must follow that; its vch² is then reported as "suspect" (LearnState 3), not withheld
_STOPS_LEARNING: Final = sum(_BIT.values()) & ~_BIT["steering_scale"]
_SENSORS: Final = ("W", "Y", "S", "A")
_PAIRS: Final = tuple((i, j) for i in range(4) for j in range(i + 1, 4))


def _finite(x: float) -> bool:
    """math.isfinite, natively: under mypyc math.isfinite is a boxed Python call (issue 15)."""
    return -math.inf < x < math.inf


def suspect_names(bits: int) -> list[str]:
    """The names of the suspect bits set in ``bits``."""
    return [name for name in SUSPECTS if bits & _BIT[name]]


@dataclass(frozen=True, slots=True)
class LearnerParams:
    """What the learner needs from the profile, computed once."""

    kin_gain: float  # 1 / (i_st l)
    inv_track: float  # 1 / track width
    k_profile: float  # 1 / vch² of Eq. 11 (0 for neutral steer)
    has_lateral_accel: bool = True

    @classmethod
    def from_config(cls, config: Config) -> LearnerParams:
        p = config.vehicle
        v2 = model.vch2(p)
        k0 = 0.0 if not math.isfinite(v2) or v2 == 0.0 else 1.0 / v2
        return cls(
            1.0 / (p.steering_ratio * p.wheelbase),
            1.0 / p.track_width,
            k0,
            "lateral_accel" in config.signals.sources,
        )


def _zeros4() -> list[float]:
    return [0.0, 0.0, 0.0, 0.0]


def _zeros6() -> list[float]:
    return [0.0] * 6


@dataclass(slots=True)
class LearnerState:
    """Everything the learner knows (mutated in place by :func:`learner_step`)."""

    # the open window: sums of the tick values
    open: bool = False
    t0: float = _NAN
    last: float = -math.inf
    n: int = 0
    sv: float = 0.0
    sd: float = 0.0
    sy: float = 0.0
    sa: float = 0.0
    na: int = 0
    sw: float = 0.0
    ymin: float = math.inf
    ymax: float = -math.inf
    vfirst: float = _NAN
    vlast: float = _NAN
    bad: bool = False
    ticks: int = 0  # ticks in the window, counted or not
    v_any: float = _NAN  # the latest finite speed of the window
    steer_out: int = 0  # ticks whose decoded steering / yaw rate lay beyond any road car's
    yaw_out: int = 0
    # vch²: K = 1/vch² and its variance
    k: float = _NAN
    k_var: float = _NAN
    k_time: float = _NAN  # when K was last predicted forward
    k_updates: int = 0
    prev_time: float = _NAN  # the previous steady window: when it closed, its ψ̇_kin and ψ̇
    prev_kin: float = _NAN
    prev_yaw: float = _NAN
    # offsets (rad/s, rad) and their variances; -1 = not learned yet
    yaw_offset: float = 0.0
    yaw_offset_var: float = OFFSET_SIGMA0**2
    yaw_offset_updates: int = 0
    # ψ̇_w's own error per m/s of speed (rad/m): the rear tyres' rolling-radius mismatch ε/track,
    # learnt with the offset (joint Kalman filter; covariance with it)
    wheel_bias: float = 0.0
    wheel_bias_var: float = WHEEL_BIAS_SIGMA0**2
    yaw_bias_cov: float = 0.0
    steer_offset: float = 0.0
    steer_offset_var: float = OFFSET_SIGMA0**2
    steer_offset_updates: int = 0
    # supervision: per pair (W,Y) (W,S) (W,A) (Y,S) (Y,A) (S,A) the weighted sums
    pn: list[float] = field(default_factory=_zeros6)
    px: list[float] = field(default_factory=_zeros6)
    py: list[float] = field(default_factory=_zeros6)
    pxx: list[float] = field(default_factory=_zeros6)
    pyy: list[float] = field(default_factory=_zeros6)
    pxy: list[float] = field(default_factory=_zeros6)
    streak: list[int] = field(default_factory=lambda: [0] * len(SUSPECTS))  # + raising, − clearing
    suspects: int = 0  # bits (SUSPECTS order)
    # what the supervision measured last (NaN = not determined): for docs and the monitor
    steering_gain: float = _NAN  # g = ψ̇ / S
    k_wy: float = _NAN  # ψ̇_w / ψ̇
    k_ay: float = _NAN  # a_y / (v ψ̇)
    # counters
    windows: int = 0
    steady_windows: int = 0
    cornering_time: float = 0.0  # s of quasi-steady windows the vch² filter learned from


def learned_vch2(state: LearnerState) -> tuple[float, float] | None:
    """(K = 1/vch², its σ) once learned, else None — the extension point for a classifier
    that would use the learned value (today nothing does: docs/online-learning.md)."""
    if state.k_updates == 0 or not _finite(state.k):
        return None
    return state.k, math.sqrt(state.k_var)


def learned_vch(state: LearnerState) -> tuple[float, float] | None:
    """(sign(vch²)·√|vch²| in m/s, its σ in m/s), unsaturated (±inf at neutral steer)."""
    got = learned_vch2(state)
    if got is None:
        return None
    k, sk = got
    if k == 0.0:
        return math.inf, math.inf
    a = abs(k)
    # vch = |K|^(-1/2): σ_vch = ½ |K|^(-3/2) σ_K (first order)
    return math.copysign(a**-0.5, k), 0.5 * a**-1.5 * sk


def converged(state: LearnerState) -> bool:
    got = learned_vch2(state)
    return got is not None and state.k_updates >= 10 and got[1] <= CONVERGED_SHARE * abs(got[0])


# what CVSI_Diag carries (io/diag.py): its LearnState values, the saturation of vch and σ_vch
NO_DATA: Final = 0  # no cornering learnt from yet
LEARNING: Final = 1
CONVERGED: Final = 2
SUSPECT: Final = 3  # a profile suspect is raised
VCH_LIMIT: Final = 200.0  # m/s: |learned vch| beyond reads saturated (neutral steer)
SIGMA_LIMIT: Final = 102.0  # m/s


def report(state: LearnerState) -> tuple[int, float, float, float, float]:
    """What the learner says now, as CVSI_Diag carries it: (LearnState, vch and σ_vch in m/s
    saturated, yaw-rate offset, steering offset), NaN = not learnt yet (the frame's SNA).
    Compiled, so that :class:`OnlineLearner` re-encodes a frame in 1/4 of the time
    (benchmarks/learner_tick.py)."""
    vch = sigma = _NAN
    got = learned_vch(state)
    if got is not None:
        vch = max(-VCH_LIMIT, min(VCH_LIMIT, got[0]))
        sigma = min(SIGMA_LIMIT, got[1]) if _finite(got[1]) else SIGMA_LIMIT
    if state.suspects:
        learn = SUSPECT
    elif got is None:
        learn = NO_DATA
    else:
        learn = CONVERGED if converged(state) else LEARNING
    return (
        learn,
        vch,
        sigma,
        state.yaw_offset if state.yaw_offset_updates else _NAN,
        state.steer_offset if state.steer_offset_updates else _NAN,
    )


# --------------------------------------------------------------------------- the per-tick step


def learner_step(
    s: LearnerState,
    p: LearnerParams,
    now: float,
    v: float,
    delta: float,
    yaw: float,
    ay: float,
    wheel_rl: float,
    wheel_rr: float,
    unstable: bool,
    steering_out: bool = False,
    yaw_out: bool = False,
) -> bool:
    """Add one tick (SI, ISO 8855, NaN = unavailable) to the open window; close it after
    :data:`WINDOW` s and learn from it.  Returns True when a window closed.

    ``steering_out`` / ``yaw_out``: the decoded value lies beyond what any road car can show
    (the core's plausibility limits): a window mostly so while driving is evidence of a wrong
    scale or unit — read as rad, 17° is 17 rad — where the sensor itself is then unusable."""
    if not now - s.last < GAP:  # the first tick, or a gap: start afresh (also when now is NaN)
        s.open = False
    s.last = now
    if not s.open:
        s.open = True
        s.t0 = now
        s.n = s.na = 0
        s.sv = s.sd = s.sy = s.sa = s.sw = 0.0
        s.ymin, s.ymax = math.inf, -math.inf
        s.bad = False
        s.ticks = s.steer_out = s.yaw_out = 0
        s.v_any = _NAN
    s.ticks += 1
    if v == v:
        s.v_any = v
    if steering_out:
        s.steer_out += 1
    if yaw_out:
        s.yaw_out += 1
    w = (wheel_rr - wheel_rl) * p.inv_track
    if v == v and delta == delta and yaw == yaw and w == w and not unstable:
        s.n += 1
        s.sv += v
        s.sd += delta
        s.sy += yaw
        s.sw += w
        if ay == ay:
            s.sa += ay
            s.na += 1
        if yaw < s.ymin:
            s.ymin = yaw
        if yaw > s.ymax:
            s.ymax = yaw
        if s.n == 1:
            s.vfirst = v
        s.vlast = v
    else:
        s.bad = True
    if now - s.t0 >= WINDOW - 1e-9:
        s.open = False
        if not s.bad and s.n >= MIN_TICKS:
            _close_window(s, p, now)
        elif s.v_any >= SPEED_MIN and (s.steer_out or s.yaw_out):
            half = s.ticks // 2
            raw = (_STEERING_SCALE if s.steer_out > half else 0) | (_YAW_RATE_SCALE if s.yaw_out > half else 0)
            _debounce(s, raw, 0)
        return True
    return False


def _close_window(s: LearnerState, p: LearnerParams, now: float) -> None:
    n = s.n
    s.windows += 1
    vm, dm, ym, wm = s.sv / n, s.sd / n, s.sy / n, s.sw / n
    am = s.sa / n if s.na == n else _NAN
    if vm < STANDSTILL_SPEED and s.vlast < STANDSTILL_SPEED:
        # standing: the yaw rate is the offset itself
        _yaw_offset_update(s, ym, 0.0, YAW_OFFSET_STANDSTILL_NOISE)
        return
    if vm < SPEED_MIN or s.ymax - s.ymin > YAW_SPREAD_MAX or abs(s.vlast - s.vfirst) > SPEED_CHANGE_MAX:
        return
    s.steady_windows += 1
    kin_gain, k0 = p.kin_gain, p.k_profile
    v2 = vm * vm
    if abs(wm) < STRAIGHT_YAW:
        _yaw_offset_update(s, ym - wm, vm, YAW_OFFSET_NOISE)
        # Eq. 9 solved for δst: the steering the (bias-free) wheel-speed yaw rate asks for
        z = dm - (1.0 + v2 * k0) * (wm - s.wheel_bias * vm) / (kin_gain * vm)
        _offset_step(s, "steer", z, STEER_OFFSET_NOISE, STEER_OFFSET_RATE, 0.3)
    yc = ym - s.yaw_offset
    kin = vm * (dm - s.steer_offset) * kin_gain  # ψ̇_kin (Eq. 9 without understeer)
    # steady over two windows in a row: a slow yaw mode (an oversteering car near its critical
    # speed) keeps ψ̇ calm within a window while the driver still winds the steering off
    settled = (
        now - s.prev_time <= WINDOW + GAP
        and abs(kin - s.prev_kin) <= STEADY_SHARE * abs(kin) + STEADY_FLOOR
        and abs(yc - s.prev_yaw) <= STEADY_SHARE * abs(yc) + STEADY_FLOOR
    )
    s.prev_time, s.prev_kin, s.prev_yaw = now, kin, yc
    sensors = (wm, ym, kin / (1.0 + v2 * k0), am / vm if am == am else _NAN)
    _supervise(s, p, sensors)
    if (
        settled
        and vm >= VCH_SPEED_MIN
        and abs(yc) >= CORNER_YAW
        and kin * yc > 0.0
        and abs(vm * yc) <= AY_MAX
        and not (am == am and abs(am) > AY_MAX)
        and not s.suspects & _STOPS_LEARNING
    ):
        _vch2_update(s, p, kin - yc, v2 * yc, kin, now)


def _offset_step(s: LearnerState, which: str, z: float, noise: float, rate: float, limit: float) -> None:
    """One scalar Kalman update of an offset (random walk ``rate`` per √s)."""
    if not abs(z) <= limit:
        return
    if which == "yaw":
        x, var, n = s.yaw_offset, s.yaw_offset_var, s.yaw_offset_updates
    else:
        x, var, n = s.steer_offset, s.steer_offset_var, s.steer_offset_updates
    var += rate * rate * WINDOW
    gain = var / (var + noise * noise)
    x += gain * (z - x)
    var *= 1.0 - gain
    if which == "yaw":
        s.yaw_offset, s.yaw_offset_var, s.yaw_offset_updates = x, var, n + 1
    else:
        s.steer_offset, s.steer_offset_var, s.steer_offset_updates = x, var, n + 1


def _yaw_offset_update(s: LearnerState, z: float, v: float, noise: float) -> None:
    """Joint Kalman update of the yaw-rate offset b and the wheel-speed yaw rate's bias c
    (rad/m) on a straight: ψ̇ − ψ̇_w = b − c v.  A rolling-radius mismatch ε between the rear
    tyres reads as a yaw rate ε v / track; at one speed it is an offset, over several speeds
    (and standing, v = 0) the two separate."""
    if not abs(z - s.yaw_offset + s.wheel_bias * v) <= OFFSET_RESIDUAL_MAX:
        return
    p11 = s.yaw_offset_var + YAW_OFFSET_RATE * YAW_OFFSET_RATE * WINDOW
    p12, p22 = s.yaw_bias_cov, s.wheel_bias_var
    # H = [1, −v]
    ph1, ph2 = p11 - p12 * v, p12 - p22 * v
    sv = ph1 - ph2 * v + noise * noise
    g1, g2 = ph1 / sv, ph2 / sv
    nu = z - (s.yaw_offset - s.wheel_bias * v)
    s.yaw_offset += g1 * nu
    s.wheel_bias += g2 * nu
    s.yaw_offset_var = p11 - g1 * ph1
    s.yaw_bias_cov = p12 - g1 * ph2
    s.wheel_bias_var = p22 - g2 * ph2
    s.yaw_offset_updates += 1


def _vch2_update(s: LearnerState, p: LearnerParams, z: float, h: float, kin: float, now: float) -> None:
    """Kalman update of K on z = H K + noise (module doc); K a random walk."""
    prior_var = K_SIGMA0 * K_SIGMA0
    if s.k_updates == 0 or not _finite(s.k):
        s.k, s.k_var = p.k_profile, prior_var
    else:
        dt = now - s.k_time
        s.k_var = min(s.k_var + K_RATE * K_RATE * dt, prior_var)
    s.k_time = now
    r = K_NOISE_FLOOR * K_NOISE_FLOOR + (K_NOISE_SHARE * kin) ** 2
    ph = s.k_var * h
    gain = ph / (h * ph + r)
    s.k += gain * (z - h * s.k)
    s.k_var -= gain * ph
    s.k_updates += 1
    s.cornering_time += WINDOW


def _supervise(s: LearnerState, p: LearnerParams, x: tuple[float, float, float, float]) -> None:
    """Pair statistics of the four turning measurements, then the suspect bits (module doc).

    Centred statistics: the offsets drop out, which matters on a calm drive where they are as
    large as the signal.  ψ̇_w = ψ̇ = a_y/v is an identity at every speed; the steering gain
    g = ψ̇/S is one only while the car's vch² is the profile's — otherwise g moves with v, and
    the centred slope over curves at two speeds is a weighted mix of the two (a limit the
    docs state)."""
    lam = math.exp(-WINDOW / MEMORY)
    pn, px, py, pxx, pyy, pxy = s.pn, s.px, s.py, s.pxx, s.pyy, s.pxy
    for k, (i, j) in enumerate(_PAIRS):
        a, b = x[i], x[j]
        if a == a and b == b:
            pn[k] = lam * pn[k] + 1.0
            px[k] = lam * px[k] + a
            py[k] = lam * py[k] + b
            pxx[k] = lam * pxx[k] + a * a
            pyy[k] = lam * pyy[k] + b * b
            pxy[k] = lam * pxy[k] + a * b
    # per pair: its correlation r and, when |r| is high enough, the bracket of its slope σj/σi
    corr: list[float] = _zeros6()
    known = [False] * 6
    lo: list[float] = [_NAN] * 6
    hi: list[float] = [_NAN] * 6
    exc2 = EXCITATION * EXCITATION
    for k in range(6):
        n = pn[k]
        if n < MIN_WINDOWS:
            continue
        mx, my = px[k] / n, py[k] / n
        vx = pxx[k] / n - mx * mx
        vy = pyy[k] / n - my * my
        if vx < exc2 or vy < exc2:
            continue
        r = max(-0.999999, min(0.999999, (pxy[k] / n - mx * my) / math.sqrt(vx * vy)))
        # Fisher's z with half the windows counted as independent (neighbours are not)
        if abs(math.atanh(r)) * math.sqrt(max(0.5 * n - 3.0, 0.0)) < SIGN_Z:
            continue
        corr[k] = r
        known[k] = True
        if abs(r) >= SCALE_CORRELATION:
            # errors in variables: the true slope lies between the two regressions
            ratio = math.sqrt(vy / vx)
            lo[k], hi[k] = abs(r) * ratio, ratio / abs(r)
    sign_bits, sign_seen = _sign_suspects(corr, known)
    scale_bits, scale_seen = _scale_suspects(lo, hi, s, p)
    # a bit is cleared only by evidence that its check passes, never by a lack of evidence
    _debounce(s, sign_bits | scale_bits, sign_seen | scale_seen)


def _sign_suspects(corr: list[float], known: list[bool]) -> tuple[int, int]:
    """The sensor(s) whose sign at least two others contradict, more than they confirm it;
    and the bits whose check passed (at least two others confirm the sensor, none contradicts)."""
    against = [0, 0, 0, 0]
    agree = [0, 0, 0, 0]
    for k, (i, j) in enumerate(_PAIRS):
        if not known[k] or abs(corr[k]) < SIGN_CORRELATION:
            continue
        if corr[k] < 0.0:
            against[i] += 1
            against[j] += 1
        else:
            agree[i] += 1
            agree[j] += 1
    bits = seen = 0
    for i in range(4):
        if against[i] >= 2 and against[i] > agree[i]:
            bits |= _SIGN_BIT[i]
        elif agree[i] >= 2 and not against[i]:
            seen |= _SIGN_BIT[i]
    return bits, seen


# pair indices in _PAIRS
_WY: Final = 0  # (W, Y)
_YS: Final = 3  # (Y, S)
_YA: Final = 4  # (Y, A)


def _direction(lo: float, hi: float) -> int:
    """+1 / −1 when the whole bracket [lo, hi] of a ratio lies above / below the band
    exp(±SCALE_LIMIT) around 1, else 0 (also when unknown)."""
    if lo > math.exp(SCALE_LIMIT):
        return 1
    if hi < math.exp(-SCALE_LIMIT):
        return -1
    return 0


def _scale_suspects(lo: list[float], hi: list[float], s: LearnerState, p: LearnerParams) -> tuple[int, int]:
    """Units from the pair slopes: (k_WY, k_AY) = (f, 1/f) wheels, (1/f, 1/f) yaw, (1, f) a_y;
    the steering gain g = ψ̇/S only when those are right (a wheel scale moves S too).
    ``lo``/``hi`` of pair (i, j) bracket σj/σi; NaN brackets compare False (unknown).
    Returns the bits raised and the bits whose check passed: its bracket holds 1 (a
    hysteresis: raised beyond the band, cleared only back at the nominal value)."""
    # ψ̇_w / ψ̇ from pair (W, Y): the inverse of its bracket
    w_lo, w_hi = 1.0 / hi[_WY], 1.0 / lo[_WY]
    a_lo, a_hi = lo[_YA], hi[_YA]  # (a_y / v) / ψ̇
    g_lo, g_hi = 1.0 / hi[_YS], 1.0 / lo[_YS]  # ψ̇ / S
    s.k_wy, s.k_ay, s.steering_gain = math.sqrt(w_lo * w_hi), math.sqrt(a_lo * a_hi), math.sqrt(g_lo * g_hi)
    dw, da = _direction(w_lo, w_hi), _direction(a_lo, a_hi)
    bits = 0
    if dw and da:
        bits |= _WHEEL_SPEED_SCALE if dw != da else _YAW_RATE_SCALE
    elif dw:
        # without a_y the wheels (or the track width) and the yaw rate cannot be told apart
        bits |= _WHEEL_SPEED_SCALE | (0 if p.has_lateral_accel else _YAW_RATE_SCALE)
    elif da:
        bits |= _LATERAL_ACCEL_SCALE
    if not bits and (g_lo > math.exp(GAIN_LIMIT) or g_hi < math.exp(-GAIN_LIMIT)):
        bits |= _STEERING_SCALE
    seen = 0
    w_ok, a_ok = w_lo <= 1.0 <= w_hi, a_lo <= 1.0 <= a_hi
    if w_ok:
        seen |= _WHEEL_SPEED_SCALE
    if a_ok:
        seen |= _LATERAL_ACCEL_SCALE
    if w_ok and (a_ok or not p.has_lateral_accel):
        seen |= _YAW_RATE_SCALE
    if g_lo <= 1.0 <= g_hi:
        seen |= _STEERING_SCALE
    return bits, seen


def _debounce(s: LearnerState, on: int, passed: int) -> None:
    """Raise a bit after RAISE_WINDOWS evaluations in a row say ``on``; clear a raised one
    after CLEAR_WINDOWS in a row say ``passed`` (neither: a raised bit stays)."""
    streak = s.streak
    before = s.suspects
    for i in range(len(SUSPECTS)):
        bit = 1 << i
        if s.suspects & bit:
            streak[i] = streak[i] + 1 if passed & bit and not on & bit else 0
            if streak[i] >= CLEAR_WINDOWS:
                s.suspects &= ~bit
                streak[i] = 0
        else:
            streak[i] = streak[i] + 1 if on & bit else 0
            if streak[i] >= RAISE_WINDOWS:
                s.suspects |= bit
                streak[i] = 0
    if s.suspects & ~before & _STOPS_LEARNING:
        # learnt on a profile now suspect: start again from the prior once it is fixed
        s.k, s.k_var, s.k_updates, s.cornering_time = _NAN, _NAN, 0, 0.0


# --------------------------------------------------------------------------- on the tick path


class OnlineLearner:
    """The learner as :class:`~cvsi_can.core.MonitorCore` runs it, once per tick: its state,
    its parameters and its ``CVSI_Diag`` frames (every ``every``-th tick from the first).
    Native (compiled with this module), so that the per-tick part runs no interpreted code.
    The frame's layout is io/diag.py's (the I/O): ``seal`` gives the value fields of what a
    frame carries (:func:`report`, the suspect bits) with their CRC, as the frame with the
    alive counter at 0 has them, and ``counter_parts`` what each counter value adds (xor);
    ``seal`` runs when that changed, a window having closed (every 5th frame at most); a
    frame is an xor.  ``seal`` None: no CVSI_Diag in the output DBC, no frames.

    Measured (compiled, the 120 s mixed drive, interleaved runs on a loaded 2-core machine):
    ``DiagOutput.tick`` (benchmarks/learner_tick.py, the call included) 1.18-1.35 µs a tick
    when it was interpreted code around ``learner_step``, 0.30-0.41 µs compiled from the
    core's dicts; in ``MonitorCore.tick``, with against without the learner, 1.4-1.8 µs
    before, 0.17-0.25 called as :meth:`tick` with the floats."""

    def __init__(
        self,
        params: LearnerParams,
        steering_limits: tuple[float, float],
        yaw_limits: tuple[float, float],
        every: int,
        seal: Callable[[tuple[int, float, float, float, float], int], int] | None = None,
        counter_parts: tuple[int, ...] = (0,),
        length: int = 8,
    ) -> None:
        self.params = params
        self.state = LearnerState()
        # the core's plausibility limits: a decoded value beyond is evidence of a wrong unit
        self.steering_lo, self.steering_hi = steering_limits
        self.yaw_lo, self.yaw_hi = yaw_limits
        self.every = every
        self.phase = 0  # ticks since the last frame, modulo ``every`` (0: the next tick sends one)
        self.seal = seal
        self.counter_parts = counter_parts
        self.length = length  # bytes of a payload
        self.counter = 0  # the next frame's alive counter
        self.closed = True  # a window closed since the last frame: what the frames carry may change
        # what the last frame carried (report(state), the suspect bits), and seal() of it
        self.reported: tuple[tuple[int, float, float, float, float], int] = ((-1, _NAN, _NAN, _NAN, _NAN), -1)
        self.sealed = 0
        self.payload: bytes | None = None  # the CVSI_Diag payload of the last tick, or None
        # a batch consumer (replay's block path) sets ``collect`` and takes ``pending``:
        # (the tick's ordinal since ``since`` was last reset, payload)
        self.collect = False
        self.pending: list[tuple[int, bytes]] = []
        self.since = 0

    def tick(
        self,
        now: float,
        v: float,
        delta: float,
        yaw: float,
        ay: float,
        wheel_rl: float,
        wheel_rr: float,
        unstable: bool,
        steering: float,
        yaw_rate: float,
    ) -> None:
        """One tick: the core's low-passed v, δst, ψ̇, a_y, the tick's accepted rear wheel
        speeds (NaN = none), whether the class is unstable, and the latest decoded steering
        angle and yaw rate (beyond the plausibility limits too; NaN = none)."""
        if learner_step(
            self.state,
            self.params,
            now,
            v,
            delta,
            yaw,
            ay,
            wheel_rl,
            wheel_rr,
            unstable,
            steering < self.steering_lo or steering > self.steering_hi,
            yaw_rate < self.yaw_lo or yaw_rate > self.yaw_hi,
        ):
            self.closed = True
        k = self.phase
        self.phase = k + 1 if k + 1 < self.every else 0
        seal = self.seal
        if k == 0 and seal is not None:
            if self.closed:
                # sealed again only if what the frame carries changed: in 1 of 4 windows it did
                # not (5.5 µs saved each, benchmarks/learner_tick.py)
                self.closed = False
                reported = (report(self.state), self.state.suspects)
                if reported != self.reported:
                    self.reported = reported
                    self.sealed = seal(reported[0], reported[1])
            parts = self.counter_parts
            c = self.counter
            self.counter = c + 1 if c + 1 < len(parts) else 0
            payload = self.payload = (self.sealed ^ parts[c]).to_bytes(self.length, "little")
            if self.collect:
                self.pending.append((self.since, payload))
        else:
            self.payload = None
        if self.collect:
            self.since += 1
