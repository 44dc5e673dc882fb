"""The input supervision of the monitor (docs/ARCHITECTURE.md): sample & hold, staleness,
plausibility, babbling, stuck and frozen sensors — what decides, at each tick, which held
inputs the step may use.

:class:`Supervision` holds the latest sample per input quantity with its time and the time
its value last changed, checks each sample against the largest physical rate of change
(:data:`PLAUSIBLE_RATES`), and at each tick (:meth:`Supervision.check`) sorts the inputs
into fresh, stale and implausible: the timeout, the plausibility limits
(:data:`PLAUSIBLE_LIMITS`), the babble count (:data:`BABBLE_FACTOR`), the stuck check
(:data:`STUCK_TIME`) and the frozen inputs an unstable class must not rest on
(:data:`FROZEN_TIME`).  :class:`~cvsi_can.core.MonitorCore` (the shell) decodes into it,
steps on what it passes, encodes and counts.

Compiled (mypyc, ``compiled.MODULES``): every per-quantity state is a list indexed by the
quantity's position in :data:`~cvsi_can.params.QUANTITIES` (:data:`SWA` .. :data:`AY`) and
the per-tick sets are bit masks over those positions; the string-keyed dicts these replaced
were ~12 % of the compiled core's time (docs/performance.md).  Names appear only where
they leave: the stats, the frozensets of the output (:meth:`names`), :attr:`timeouts`.

Deterministic: no clock, no randomness.
"""

from __future__ import annotations

import collections
import math
import statistics
from typing import Any, Final

from .estimator import lowpass, lowpass_alpha
from .params import QUANTITIES, group_of
from .types import Cvsi, Evidence, TickOutput

__all__ = [
    "BABBLE_FACTOR",
    "BABBLE_MARGIN",
    "DEFAULT_TIMEOUT",
    "MEASURED_MIN_INTERVALS",
    "PLAUSIBLE_LIMITS",
    "PLAUSIBLE_RATES",
    "REMEASURE_TICKS",
    "STUCK_MOTION",
    "STUCK_TIME",
    "Supervision",
]

_NAN: Final = math.nan
_INF: Final = math.inf

# staleness timeout (s) of a quantity whose DBC message gives no cycle time, until its cycle
# is measured: then loop.stale_factor × the median of its last CYCLE_WINDOW sample intervals
# (at least MEASURED_MIN_INTERVALS of them), re-read every REMEASURE_TICKS ticks
DEFAULT_TIMEOUT: Final = 0.5
MEASURED_MIN_INTERVALS: Final = 8  # as Decoder.cycle_times
REMEASURE_TICKS: Final = 100

# |value| beyond which a decoded input is physically implausible for a road car (SI).  The
# DBC ranges catch a corrupt raw value; these catch a wrong profile (unit, scale, sign bit)
# and a sensor that is plainly broken.
PLAUSIBLE_LIMITS: Final[dict[str, tuple[float, float]]] = {
    "steering_wheel_angle": (-15.0, 15.0),  # rad, ~860 deg: beyond any steering lock
    "wheel_speed": (-1.0, 120.0),  # m/s (432 km/h); a small negative tolerates sensor noise
    "yaw_rate": (-3.0, 3.0),  # rad/s, ~170 deg/s: more than a spinning car
    "lateral_accel": (-15.0, 15.0),  # m/s², 1.5 g
}

# (largest physical rate of change, tolerance): a sample further from the last accepted one
# than tolerance + rate × Δt cannot be the same quantity of a real car — a stray frame that
# passed the DBC checks (a babbling node on a bus without CRC, a bit flip the CRC missed).
# It is not held, it is counted, and the quantity reads implausible at the next tick.
PLAUSIBLE_RATES: Final[dict[str, tuple[float, float]]] = {
    "steering_wheel_angle": (30.0, 0.05),  # rad/s (~1700 deg/s), rad
    "wheel_speed": (200.0, 1.0),  # m/s² (a wheel locking under ABS), m/s
    "yaw_rate": (15.0, 0.03),  # rad/s² (a spin is ~5), rad/s
    "lateral_accel": (300.0, 1.0),  # m/s³, m/s²
}
# more samples of one quantity between two ticks than BABBLE_FACTOR × (elapsed / cycle time)
# + BABBLE_MARGIN means a second sender on its ID (a babbling node): implausible
BABBLE_FACTOR: Final = 3.0
BABBLE_MARGIN: Final = 3

# A stuck sensor (its ECU still sending, counter and CRC fine): the held value has not changed
# by a single bit for STUCK_TIME while an independent measurement of the car's yaw motion
# (low-passed at STUCK_FILTER) moved STUCK_MOTION (rad/s) away from where it was when the
# value last changed.  A live sensor's noise moves
# its LSBs every frame; the independent measurements are ψ̇, ÿ/v and the wheel-speed yaw rate
# ((v_FR − v_FL) + (v_RR − v_RL)) / (2 · track).  Never raised while an unstable class is
# reported (a real alarm is not withdrawn by it).
STUCK_TIME: Final[dict[str, float]] = {"yaw_rate": 1.0, "lateral_accel": 1.0, "steering_wheel_angle": 1.5}
STUCK_MOTION: Final = 0.1
STUCK_FILTER: Final = 1.0  # Hz
WHEEL_STUCK_TIME: Final = 1.0  # s
STUCK_SNAPSHOT: Final = 0.2  # s after a quantity last changed: the window its reference motion is taken in
# An unstable class (−1, 4, 5) is a car whose yaw is changing: a real yaw-rate or lateral-
# acceleration sensor then moves by at least an LSB every few frames, even at the RAV4's
# 0.244 °/s.  So on every tick an unstable class rests on a measurement whose held value has
# not changed for FROZEN_TIME — a sensor frozen while its ECU keeps sending — that
# measurement is implausible instead (and stays so until its value moves).  Likewise a
# steering wheel frozen that long, unless the kinematic indicator sees a slide beyond its
# envelope (Evidence.STRONG: hands frozen on the wheel in a spin).  The general stuck check
# above needs STUCK_TIME; the dwell raises a class after 50 ms.
FROZEN_TIME: Final = 0.3  # s (steering wheel)
FROZEN_TIME_MOTION: Final = 0.15  # s (yaw rate, lateral acceleration: they move fastest in an unstable car)
# a frozen steering wheel does not veto an unstable class while the body turns this much
# faster than its path (share of ψ̇): a µ-split yaw (~1), a spin
SLIDE_SHARE: Final = 0.8
# ... held this long: the reversal of a fast S-bend also turns the body ahead of its path
# (share ≥ 0.8 for up to 0.4 s at 7 m/s² and 44 m/s on the simulator)
SLIDE_TIME: Final = 0.5  # s

# the quantity indices: positions in params.QUANTITIES (tests/test_core.py pins the order)
SWA: Final = 0
FL: Final = 1
FR: Final = 2
RL: Final = 3
RR: Final = 4
YAW: Final = 5
AY: Final = 6
N_QUANTITIES: Final = 7
_WHEELS_MASK: Final = (1 << FL) | (1 << FR) | (1 << RL) | (1 << RR)
_YAW_BIT: Final = 1 << YAW
_AY_BIT: Final = 1 << AY
_SWA_BIT: Final = 1 << SWA
# the motion a stuck-checked quantity gives itself (its snapshot slot stays NaN): yaw, a_y, none
_OWN_MOTION: Final[dict[str, int]] = {"yaw_rate": 0, "lateral_accel": 1}
# estimator.source
_SOURCE_YAW: Final = 0
_SOURCE_AY: Final = 1
_SOURCE_AUTO: Final = 2

_UNSTABLE: Final = frozenset((Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY))  # Cvsi.unstable
_CONFIRMS: Final = Evidence.CONFIRMS
_STRONG: Final = Evidence.STRONG


def _bump(counts: dict[str, int], key: str, n: int) -> None:
    """``collections.Counter``'s ``counts[key] += n`` on a plain dict (insertion order = first count)."""
    counts[key] = counts.get(key, 0) + n


class Supervision:
    """The held inputs of one monitor and their checks (module doc).

    ``quantities``: the profile's inputs (names of :data:`QUANTITIES`); ``timeouts`` their
    staleness timeouts (s), filled in place as measured cycles replace
    :data:`DEFAULT_TIMEOUT` (MonitorCore.timeouts is this dict); ``cycles`` their DBC cycle
    times (None: no babble check); ``measured``: those whose timeout waits for the cycle
    measured from their samples (the median of the last ``window`` intervals), here, in sample
    order (the vectorized replay decodes a whole block before its ticks: the decoder would
    measure the same frames earlier than the daemon or the per-frame replay).

    After :meth:`check` and :meth:`prepare`, the step's inputs are :attr:`swa` .. :attr:`ay`
    (NaN: not to be used) with :attr:`stale_set` / :attr:`implausible_set`.
    """

    def __init__(
        self,
        quantities: tuple[str, ...],
        timeouts: dict[str, float],
        cycles: dict[str, float | None],
        measured: tuple[str, ...],
        window: int,
        stale_factor: float,
        track_width: float,
        source: str,
        needed_base: tuple[str, ...],
        kinematic_needed: bool,
        envelope_sideslip: float,
        yaw_rate_threshold: float,
    ) -> None:
        index = {q: i for i, q in enumerate(QUANTITIES)}
        self.names: Final[list[str]] = list(QUANTITIES)
        self.index: Final[dict[str, int]] = index
        self.checked: Final[list[int]] = [index[q] for q in QUANTITIES if q in quantities]
        self.present: int = 0
        for i in self.checked:
            self.present |= 1 << i
        self.timeouts: Final[dict[str, float]] = timeouts
        n = N_QUANTITIES
        self.timeout: Final[list[float]] = [timeouts.get(q, _INF) for q in QUANTITIES]
        self.cycle: Final[list[float]] = [_or_zero(cycles.get(q)) for q in QUANTITIES]
        limits = [PLAUSIBLE_LIMITS[group_of(q)] for q in QUANTITIES]
        rates = [PLAUSIBLE_RATES[group_of(q)] for q in QUANTITIES]
        self.lo: Final[list[float]] = [lim[0] for lim in limits]
        self.hi: Final[list[float]] = [lim[1] for lim in limits]
        self.rate: Final[list[float]] = [r[0] for r in rates]
        self.tol: Final[list[float]] = [r[1] for r in rates]
        # the held sample: value, time, when the value last changed, samples since the last tick
        self.value: Final[list[float]] = [_NAN] * n
        self.time: Final[list[float]] = [-_INF] * n
        self.changed: Final[list[float]] = [-_INF] * n
        self.samples: Final[list[int]] = [0] * n
        self.jumped = 0  # mask: a rejected jump since the last tick
        self.last_tick = _NAN
        self.ticks = 0
        # the measured cycles: per such input its last sample's arrival and the intervals since
        self.stale_factor: Final[float] = stale_factor
        self.measured: Final[list[int]] = [index[q] for q in QUANTITIES if q in measured]
        self.measuring = 0  # mask of self.measured
        for i in self.measured:
            self.measuring |= 1 << i
        self.arrival: Final[list[float]] = [-_INF] * n
        self.intervals: Final[list[Any]] = [
            collections.deque(maxlen=window) if q in measured else None for q in QUANTITIES
        ]
        # the stuck check (STUCK_TIME): the low-passed independent motions (yaw, ay, wheels),
        # per checked quantity the raw motions when it last changed (3 slots each, NaN: none
        # yet, and always for the motion it gives itself), the inputs found stuck (mask, and
        # the change time of the value found stuck)
        self.stuck_q: Final[list[int]] = [index[q] for q in STUCK_TIME if q in quantities]
        self.stuck_own: Final[list[int]] = [_OWN_MOTION.get(q, -1) for q in STUCK_TIME if q in quantities]
        self.stuck_time: Final[list[float]] = [STUCK_TIME[q] for q in STUCK_TIME if q in quantities]
        self.snapshot: Final[list[float]] = [_NAN] * (3 * len(self.stuck_q))
        self.motion_yaw = _NAN
        self.motion_ay = _NAN
        self.motion_wheels = _NAN
        self.stuck_elapsed = _NAN  # the tick step of the last lowpass_alpha (s), and its result
        self.stuck_alpha = 1.0
        self.stuck = 0  # mask
        self.stuck_since: Final[list[float]] = [_NAN] * n
        self.frozen = 0  # mask: an unstable class was vetoed on it ...
        self.frozen_since: Final[list[float]] = [_NAN] * n  # ... while its value was this old
        self.wheels: Final[list[int]] = [i for i in (FL, FR, RL, RR) if self.present & (1 << i)]
        self.noise_peers: Final[list[int]] = [i for i in self.checked if i != SWA]
        self.two_track: Final[float] = 2.0 * track_width
        # the slide the steering checks read: the last output's time, sideslip and yaw rate
        self.envelope_sideslip: Final[float] = envelope_sideslip
        self.yaw_rate_threshold: Final[float] = yaw_rate_threshold
        self.has_last = False
        self.last_time = _NAN
        self.last_sideslip = _NAN
        self.last_yaw = _NAN
        self.slide_since = _INF
        # what the step needs: a missing one makes the output not available
        self.source: Final[int] = (
            _SOURCE_YAW if source == "yaw_rate" else (_SOURCE_AY if source == "lateral_accel" else _SOURCE_AUTO)
        )
        base = 0
        for q in needed_base:
            base |= 1 << index[q]
        self.needed_base: Final[int] = base
        self.kinematic_needed: Final[bool] = kinematic_needed
        # the tick's verdict
        self.fresh = 0  # mask
        self.fresh_value: Final[list[float]] = [_NAN] * n  # NaN where not fresh
        self.stale = 0  # mask
        self.implausible = 0  # mask
        self.swa = self.fl = self.fr = self.rl = self.rr = self.yaw = self.ay = _NAN
        self.stale_set: frozenset[str] = frozenset()
        self.implausible_set: frozenset[str] = frozenset()
        self._sets: Final[dict[int, frozenset[str]]] = {}
        # counters since construction (stats)
        self.jump_rejections: Final[dict[str, int]] = {}
        self.babble_ticks: Final[dict[str, int]] = {}
        self.stuck_ticks: Final[dict[str, int]] = {}

    # -- samples ----------------------------------------------------------------------------
    def hold(self, i: int, x: float, t: float) -> None:
        """One sample of quantity ``i`` (an index: :attr:`index`) taken at ``t``, in arrival order."""
        self.samples[i] += 1
        if self.measuring & (1 << i):
            self._arrived(i, t)
        last = self.value[i]
        if last == last and abs(x - last) > self.tol[i] + self.rate[i] * abs(t - self.time[i]):
            # (last not NaN: something held to compare with)
            self.jumped |= 1 << i
            _bump(self.jump_rejections, self.names[i], 1)
            return
        if x != last:
            self.changed[i] = t
        self.value[i] = x
        self.time[i] = t

    def hold_run(self, i: int, values: list[float], times: list[float], start: int, stop: int) -> None:
        """:meth:`hold` of ``values[start:stop]`` taken at ``times``, in order (the vectorized
        replay's path): the held value, its time and its change time in locals across the run."""
        if stop <= start:
            return
        self.samples[i] += stop - start
        if self.measuring & (1 << i):
            for k in range(start, stop):
                self._arrived(i, times[k])
        rate = self.rate[i]
        tol = self.tol[i]
        last = self.value[i]
        last_t = self.time[i]
        changed = self.changed[i]
        jumps = 0
        for k in range(start, stop):
            x = values[k]
            t = times[k]
            if last == last and abs(x - last) > tol + rate * abs(t - last_t):  # (not NaN: something to compare)
                jumps += 1
                continue
            if x != last:
                changed = t
            last = x
            last_t = t
        if jumps:
            self.jumped |= 1 << i
            _bump(self.jump_rejections, self.names[i], jumps)
        self.value[i] = last
        self.time[i] = last_t
        self.changed[i] = changed

    def _arrived(self, i: int, t: float) -> None:
        """One sample of a measured input at ``t`` (every one, a rejected jump too: it arrived)."""
        dt = t - self.arrival[i]
        self.arrival[i] = t
        if dt > 0.0 and dt != _INF:  # (a repeated stamp, or the first sample: no interval)
            self.intervals[i].append(dt)

    def _remeasure(self) -> None:
        """``loop.stale_factor`` × the measured cycle as the timeout of each input measured so far.
        The babble check keeps no cycle for them: a second sender shortens the measured cycle."""
        for i in self.measured:
            intervals = self.intervals[i]
            if len(intervals) >= MEASURED_MIN_INTERVALS:
                timeout = self.stale_factor * statistics.median(intervals)
                if timeout != self.timeout[i]:
                    self.timeout[i] = timeout
                    self.timeouts[self.names[i]] = timeout

    # -- the tick ---------------------------------------------------------------------------
    def check(self, now: float, alarm: bool) -> None:
        """Sort the held inputs at ``now`` into fresh, stale and implausible (:attr:`fresh`,
        :attr:`stale`, :attr:`implausible`, masks); ``alarm``: the class reported last tick
        is unstable (the stuck check then stays quiet)."""
        if self.measuring and not self.ticks % REMEASURE_TICKS:
            self._remeasure()
        self.ticks += 1
        value, samples, fv = self.value, self.samples, self.fresh_value
        fresh = stale = implausible = 0
        elapsed = now - self.last_tick
        self.last_tick = now
        babble = BABBLE_FACTOR * elapsed  # the same (BABBLE_FACTOR × elapsed) / cycle as per q
        jumped = self.jumped
        for i in self.checked:
            x = value[i]
            n = samples[i]
            samples[i] = 0
            fv[i] = _NAN
            bit = 1 << i
            if jumped & bit:  # arriving, but implausibly: that, rather than stale
                implausible |= bit
                continue
            if now - self.time[i] > self.timeout[i]:
                stale |= bit
                continue
            if not (self.lo[i] <= x <= self.hi[i]):  # also NaN
                implausible |= bit
                continue
            cycle = self.cycle[i]
            if cycle and elapsed == elapsed and float(n) > babble / cycle + BABBLE_MARGIN:
                implausible |= bit
                _bump(self.babble_ticks, self.names[i], 1)
                continue
            fresh |= bit
            fv[i] = x
        self.jumped = 0
        self.fresh, self.stale, self.implausible = fresh, stale, implausible
        if self.stuck_q:
            self._check_stuck(now, elapsed, alarm)
        frozen = self.frozen
        if frozen:
            for i in self.checked:
                bit = 1 << i
                if not frozen & bit:
                    continue
                if self.changed[i] != self.frozen_since[i]:
                    self.frozen &= ~bit  # it moved again: alive
                elif i == SWA and self.sliding():
                    # the kinematics have seen a plain slide for SLIDE_TIME: a hands-off
                    # µ-split or spin, the wheel rightly still — flagged after all
                    self.frozen &= ~bit
                elif self.fresh & bit:
                    self._drop(i)

    def _drop(self, i: int) -> None:
        """Quantity ``i`` is no longer fresh but implausible."""
        bit = 1 << i
        self.fresh &= ~bit
        self.fresh_value[i] = _NAN
        self.implausible |= bit

    def _found_stuck(self, i: int) -> None:
        self.stuck |= 1 << i
        self.stuck_since[i] = self.changed[i]
        self._drop(i)
        _bump(self.stuck_ticks, self.names[i], 1)

    def _is_stuck(self, i: int) -> bool:
        """Found stuck, and its value has not moved since."""
        return bool(self.stuck & (1 << i)) and self.stuck_since[i] == self.changed[i]

    def _check_stuck(self, now: float, elapsed: float, alarm: bool) -> None:
        """Flag (and drop from the fresh ones) a quantity whose value is frozen while the car's
        yaw motion, measured independently of it, changed (see STUCK_TIME)."""
        fv, changed = self.fresh_value, self.changed
        fl, fr, rl, rr = fv[FL], fv[FR], fv[RL], fv[RR]
        # (0.25 × the sum only decides v ≥ 2 and divides a_y: the sign of a zero is moot)
        v = 0.25 * (fl + fr + rl + rr)
        raw_yaw = fv[YAW]
        raw_ay = fv[AY] / v if v >= 2.0 else _NAN
        raw_wheels = ((fr - fl) + (rr - rl)) / self.two_track
        if elapsed == elapsed:
            if elapsed != self.stuck_elapsed:  # (the ticks' step rarely changes: exp once)
                self.stuck_elapsed = elapsed
                self.stuck_alpha = lowpass_alpha(elapsed, STUCK_FILTER)
            alpha = self.stuck_alpha
        else:
            alpha = 1.0
        m_yaw = self.motion_yaw = lowpass(self.motion_yaw, raw_yaw, alpha)
        m_ay = self.motion_ay = lowpass(self.motion_ay, raw_ay, alpha)
        m_wheels = self.motion_wheels = lowpass(self.motion_wheels, raw_wheels, alpha)
        # x - x == 0.0: finite (math.isfinite is a boxed call in compiled code)
        yaw_ok, ay_ok, wheels_ok = raw_yaw - raw_yaw == 0.0, raw_ay - raw_ay == 0.0, raw_wheels - raw_wheels == 0.0
        snap = self.snapshot
        for c in range(len(self.stuck_q)):
            i = self.stuck_q[c]
            own = self.stuck_own[c]
            s = 3 * c
            since = now - changed[i]
            if since < STUCK_SNAPSHOT:
                # the motion when q last moved, taken over a short window so that a step of
                # every signal at once (frames of different cycle times) is not a change
                if yaw_ok and own != 0:
                    snap[s] = raw_yaw
                if ay_ok and own != 1:
                    snap[s + 1] = raw_ay
                if wheels_ok and own != 2:
                    snap[s + 2] = raw_wheels
                continue
            if self._is_stuck(i):
                stuck = True  # once found stuck, stuck until the value moves again
            else:
                # a finite motion moved STUCK_MOTION from its snapshot (a NaN snapshot: none yet)
                stuck = (
                    (m_yaw - m_yaw == 0.0 and abs(m_yaw - snap[s]) >= STUCK_MOTION)
                    or (m_ay - m_ay == 0.0 and abs(m_ay - snap[s + 1]) >= STUCK_MOTION)
                    or (m_wheels - m_wheels == 0.0 and abs(m_wheels - snap[s + 2]) >= STUCK_MOTION)
                )
            if stuck and i == SWA and self.sliding():
                # a steering wheel held still while the yaw changes is also what a spin or a
                # µ-split looks like: not while the kinematics see a plain slide
                stuck = False
                self.stuck &= ~(1 << i)
            if stuck and not alarm and self.fresh & (1 << i) and since >= self.stuck_time[c]:
                self._found_stuck(i)
        if v >= 2.0:
            # no natural variation: a value that has not changed by a bit for its stuck time
            # while the car moves and the other sensors' values keep moving (their noise alone
            # moves a live sensor by an LSB); a wheel against the other wheels
            # (not the steering wheel: a hand can hold it to the bit on a straight; it is stuck
            # only when the yaw motion changes meanwhile, above)
            recent = WHEEL_STUCK_TIME / 4
            for c in range(len(self.stuck_q)):
                i = self.stuck_q[c]
                bit = 1 << i
                if i == SWA or not self.fresh & bit or self.implausible & bit or now - changed[i] < self.stuck_time[c]:
                    continue
                if self._is_stuck(i):
                    continue  # already flagged above
                others = 0
                for w in self.noise_peers:
                    if w != i and now - changed[w] < recent:
                        others += 1
                if others >= 3:
                    self._found_stuck(i)
            for i in self.wheels:
                if not self.fresh & (1 << i):
                    continue
                since = now - changed[i]
                if since < WHEEL_STUCK_TIME and not self._is_stuck(i):
                    continue
                moving = 0
                for w in self.wheels:
                    if w != i and now - changed[w] < recent:
                        moving += 1
                if self._is_stuck(i) or moving >= 2:
                    self._found_stuck(i)

    def prepare(self) -> None:
        """The step's inputs from the verdict: :attr:`swa` .. :attr:`ay`, :attr:`stale_set`,
        :attr:`implausible_set` (again after :meth:`veto`)."""
        fv = self.fresh_value
        swa, fl, fr, rl, rr = fv[SWA], fv[FL], fv[FR], fv[RL], fv[RR]
        stale, implausible = self.stale, self.implausible
        # a needed input that is missing makes the output not available — even where the
        # robust speed could live with three wheels: the contract is "stale => Valid 0"
        if (stale or implausible) and self._needed() & ~self.fresh:
            # no class from the rest (the classifier needs a finite δst); the kinematic
            # indicator, which needs no steering, keeps running on what is there
            swa = _NAN
            if _WHEELS_MASK & ~self.fresh:
                fl = fr = rl = rr = _NAN
        self.swa, self.fl, self.fr, self.rl, self.rr = swa, fl, fr, rl, rr
        self.yaw, self.ay = fv[YAW], fv[AY]
        self.stale_set = self.names_of(stale)
        self.implausible_set = self.names_of(implausible)

    def _needed(self) -> int:
        """The mask of the inputs the step needs (every one of the profile's quantities counts,
        present or not: a profile without one cannot give it)."""
        source = self.source
        yaw_fresh = bool(self.fresh & _YAW_BIT)
        base = self.needed_base
        if self.kinematic_needed and (source == _SOURCE_YAW or (source == _SOURCE_AUTO and yaw_fresh)):
            # the profile has a lateral acceleration and the kinematic indicator confirms every
            # unstable class with it: a stale or implausible one (a frozen accelerometer) is
            # no reason to fall back on the model alone — the output is not available
            return base | _YAW_BIT | _AY_BIT
        if source == _SOURCE_YAW:
            return base | _YAW_BIT
        if source == _SOURCE_AY:
            return base | _AY_BIT
        # auto: either measurement will do
        return base | (_YAW_BIT if yaw_fresh else _AY_BIT)

    def names_of(self, mask: int) -> frozenset[str]:
        """The quantities of ``mask`` (one frozenset per mask, made once)."""
        got = self._sets.get(mask)
        if got is None:
            got = frozenset([self.names[i] for i in range(N_QUANTITIES) if mask & (1 << i)])
            self._sets[mask] = got
        return got

    def veto(self, now: float, out: TickOutput) -> bool:
        """After a step that gave the unstable ``out``: the inputs it rests on that are frozen
        (FROZEN_TIME) become implausible, and stay so until their value moves.  True when
        there are any (the tick is stepped again, from the state before)."""
        vetoed = False
        fresh, changed = self.fresh, self.changed
        for i in (YAW, AY):
            if fresh & (1 << i) and now - changed[i] >= FROZEN_TIME_MOTION:
                self._freeze(i)
                vetoed = True
        if fresh & _SWA_BIT and now - changed[SWA] >= FROZEN_TIME and not self.slides(out):
            # a wheel held to the bit while the class is unstable: only a plain slide (the
            # driver's hands still in a spin or a hands-off µ-split) keeps the alarm
            self._freeze(SWA)
            vetoed = True
        return vetoed

    def _freeze(self, i: int) -> None:
        self.frozen |= 1 << i
        self.frozen_since[i] = self.changed[i]
        self._drop(i)
        _bump(self.stuck_ticks, self.names[i], 1)

    # -- the slide the steering checks read --------------------------------------------------
    def slides(self, out: TickOutput) -> bool:
        """The kinematics see a plain slide at ``out``: the body turning at least SLIDE_SHARE
        faster than its path, at a yaw rate of at least ψ̇_thr, for SLIDE_TIME, with a sideslip
        of at least ``envelope_sideslip`` against the yaw.  (Not the envelope alone: a fast
        S-bend's reversal crosses it briefly, which a frozen steering wheel would turn into an
        alarm.)"""
        return self._slides(out.time, out.sideslip, out.yaw_rate)

    def _slides(self, time: float, sideslip: float, yaw_rate: float) -> bool:
        if time - self.slide_since < SLIDE_TIME - 1e-9:
            return False
        # ... and the sideslip it built up is beyond a hard manoeuvre's (the body turning
        # ahead of its path is also how a fast S-bend's reversal begins, briefly)
        drift = -sideslip if yaw_rate >= 0.0 else sideslip
        return drift >= self.envelope_sideslip

    def sliding(self) -> bool:
        """:meth:`slides` at the last tick (evaluated only where a frozen steering wheel asks)."""
        return self.has_last and self._slides(self.last_time, self.last_sideslip, self.last_yaw)

    def track_slide(self, out: TickOutput) -> None:
        """When the body began to turn SLIDE_SHARE faster than its path at |ψ̇| ≥ ψ̇_thr."""
        yaw = out.yaw_rate
        excess = -out.sideslip_rate if yaw >= 0.0 else out.sideslip_rate
        evidence = out.evidence
        if (
            (evidence is _CONFIRMS or evidence is _STRONG)  # Evidence.confirms, without its property call
            and abs(yaw) >= self.yaw_rate_threshold
            and excess >= SLIDE_SHARE * abs(yaw)
        ):
            if self.slide_since == _INF:
                self.slide_since = out.time
        else:
            self.slide_since = _INF

    def remember(self, out: TickOutput) -> None:
        """The tick's final output (what :meth:`sliding` reads at the next one)."""
        self.has_last = True
        self.last_time = out.time
        self.last_sideslip = out.sideslip
        self.last_yaw = out.yaw_rate

    # -- lifecycle --------------------------------------------------------------------------
    def held(self) -> dict[str, float]:
        """The latest held value of each of the profile's inputs (beyond the limits too)."""
        return {self.names[i]: self.value[i] for i in self.checked}

    def fresh_values(self) -> dict[str, float]:
        """The tick's fresh inputs by name."""
        fv = self.fresh_value
        return {self.names[i]: fv[i] for i in self.checked if self.fresh & (1 << i)}

    def reset(self) -> None:
        """Forget held samples and the checks' memory (between replayed files); the counters
        and the measured cycles stay."""
        for i in range(N_QUANTITIES):
            self.value[i] = _NAN
            self.time[i] = -_INF
            self.samples[i] = 0
            self.changed[i] = -_INF
            self.arrival[i] = -_INF  # the next file's first sample is no interval
        for k in range(len(self.snapshot)):
            self.snapshot[k] = _NAN
        self.stuck = 0
        self.frozen = 0
        self.has_last = False
        self.slide_since = _INF
        self.motion_yaw = self.motion_ay = self.motion_wheels = _NAN
        self.stuck_elapsed = _NAN
        self.stuck_alpha = 1.0
        self.jumped = 0
        self.last_tick = _NAN

    def adopt(self, old: Supervision, full: bool) -> None:
        """``old``'s per-input supervision (same inputs, same vehicle: a reload): held values
        and times, change times, samples since the last tick, rejected jumps, the inputs found
        stuck or frozen, the motion filters and snapshots, the tick clock, the measured
        intervals; ``full``: the last output and the slide timer too."""
        for i in range(N_QUANTITIES):
            self.value[i] = old.value[i]
            self.time[i] = old.time[i]
            self.changed[i] = old.changed[i]
            self.samples[i] = old.samples[i]
            self.stuck_since[i] = old.stuck_since[i]
            self.frozen_since[i] = old.frozen_since[i]
        self.stuck = old.stuck
        self.frozen = old.frozen
        self.jumped = old.jumped
        for k in range(min(len(self.snapshot), len(old.snapshot))):
            self.snapshot[k] = old.snapshot[k]
        self.motion_yaw, self.motion_ay, self.motion_wheels = old.motion_yaw, old.motion_ay, old.motion_wheels
        self.stuck_elapsed, self.stuck_alpha = old.stuck_elapsed, old.stuck_alpha
        self.last_tick = old.last_tick
        if full:
            self.has_last = old.has_last
            self.last_time, self.last_sideslip, self.last_yaw = old.last_time, old.last_sideslip, old.last_yaw
            self.slide_since = old.slide_since
        # ... and the cycles measured for the inputs without one in the DBC (_remeasure)
        for i in self.measured:
            if old.measuring & (1 << i):
                self.arrival[i] = old.arrival[i]
                self.intervals[i].extend(old.intervals[i])


def _or_zero(cycle: float | None) -> float:
    return float(cycle) if cycle else 0.0
