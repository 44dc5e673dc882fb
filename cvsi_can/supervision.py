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

Compiled (mypyc, ``compiled.MODULES``): each quantity's state is a :class:`Channel` of
native float fields, found by the quantity's position in
:data:`~cvsi_can.params.QUANTITIES` (:data:`SWA` .. :data:`AY`), and the per-tick sets are
bit masks over those positions; the string-keyed dicts these replaced were ~12 % of the
compiled core's time (docs/performance.md), and lists of boxed floats (the first version
of this module) still ~8 % (``CPyList_GetItem`` under ``perf``).  Names appear only where
they leave: the stats, the frozensets of the output (:meth:`Supervision.names_of`),
:attr:`Supervision.timeouts`.

Deterministic: no clock, no randomness.
"""

from __future__ import annotations

import collections
import math
import statistics
from typing import Any, Final

from .estimator import lowpass, lowpass_alpha
from .params import QUANTITIES, group_of
from .types import Cvsi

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
# the motion a stuck-checked quantity gives itself (its snapshot slot stays NaN): yaw, a_y, none
_OWN_MOTION: Final[dict[str, int]] = {"yaw_rate": 0, "lateral_accel": 1}
# estimator.source
_SOURCE_YAW: Final = 0
_SOURCE_AY: Final = 1
_SOURCE_AUTO: Final = 2

_UNSTABLE: Final = frozenset((Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY))  # Cvsi.unstable


_EMPTY: Final[frozenset[str]] = frozenset()


def _bump(counts: dict[str, int], key: str, n: int) -> None:
    """``collections.Counter``'s ``counts[key] += n`` on a plain dict (insertion order = first count)."""
    counts[key] = counts.get(key, 0) + n


class Channel:
    """One input quantity's supervision: its limits, the held sample and the checks' memory
    (native fields: no boxing, no look-up by name)."""

    def __init__(
        self, index: int, name: str, timeout: float, cycle: float, measured: bool, window: int, present: bool
    ) -> None:
        self.index: Final[int] = index  # position in QUANTITIES
        self.name: Final[str] = name
        self.bit: Final[int] = 1 << index
        self.present: Final[bool] = present  # in the profile (the others are never held)
        self.timeout = timeout  # s (a measured cycle replaces DEFAULT_TIMEOUT)
        self.cycle: Final[float] = cycle  # the DBC cycle time (0: none, no babble check)
        lo, hi = PLAUSIBLE_LIMITS[group_of(name)]
        rate, tol = PLAUSIBLE_RATES[group_of(name)]
        self.lo: Final[float] = lo
        self.hi: Final[float] = hi
        self.rate: Final[float] = rate
        self.tol: Final[float] = tol
        # the held sample: value, time, when the value last changed, samples since the last tick
        self.value = _NAN
        self.time = -_INF
        self.changed = -_INF
        self.samples = 0
        self.fresh = _NAN  # the tick's value while fresh, else NaN
        self.stuck_since = _NAN  # the change time of the value found stuck (Supervision.stuck)
        self.frozen_since = _NAN  # ... of the value an unstable class was vetoed on (Supervision.frozen)
        # the measured cycle: the last sample's arrival and the intervals since
        self.measured: Final[bool] = measured
        self.arrival = -_INF
        self.intervals: Final[Any] = collections.deque(maxlen=window) if measured else None
        # the stuck check: the motion it gives itself (0 yaw, 1 a_y, -1 none), its STUCK_TIME,
        # and the raw motions when its value last changed (NaN: none yet, and always its own)
        self.own: Final[int] = _OWN_MOTION.get(name, -1)
        self.stuck_time: Final[float] = STUCK_TIME.get(name, _INF)
        self.snap_yaw = _NAN
        self.snap_ay = _NAN
        self.snap_wheels = _NAN

    def reset(self) -> None:
        self.value = _NAN
        self.time = -_INF
        self.samples = 0
        self.changed = -_INF
        self.arrival = -_INF  # the next file's first sample is no interval (the measured ones stay)
        self.snap_yaw = self.snap_ay = self.snap_wheels = _NAN

    def adopt(self, old: Channel) -> None:
        self.value, self.time, self.changed, self.samples = old.value, old.time, old.changed, old.samples
        self.stuck_since, self.frozen_since = old.stuck_since, old.frozen_since
        self.snap_yaw, self.snap_ay, self.snap_wheels = old.snap_yaw, old.snap_ay, old.snap_wheels
        if self.measured and old.measured:
            self.arrival = old.arrival
            self.intervals.extend(old.intervals)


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
        self.channels: Final[list[Channel]] = [
            Channel(i, q, timeouts.get(q, _INF), _or_zero(cycles.get(q)), q in measured, window, q in quantities)
            for i, q in enumerate(QUANTITIES)
        ]
        ch = self.channels
        self.c_swa: Final[Channel] = ch[SWA]
        self.c_fl: Final[Channel] = ch[FL]
        self.c_fr: Final[Channel] = ch[FR]
        self.c_rl: Final[Channel] = ch[RL]
        self.c_rr: Final[Channel] = ch[RR]
        self.c_yaw: Final[Channel] = ch[YAW]
        self.c_ay: Final[Channel] = ch[AY]
        self.checked: Final[list[Channel]] = [c for c in ch if c.present]  # in QUANTITIES order
        self.by_name: Final[dict[str, Channel]] = {c.name: c for c in self.checked}
        self.index: Final[dict[str, int]] = {q: i for i, q in enumerate(QUANTITIES)}
        self.timeouts: Final[dict[str, float]] = timeouts
        self.stale_factor: Final[float] = stale_factor
        self.measured: Final[list[Channel]] = [c for c in self.checked if c.measured]
        self.jumped = 0  # mask: a rejected jump since the last tick
        self.last_tick = _NAN
        self.ticks = 0
        # the stuck check (STUCK_TIME): the low-passed independent motions (yaw, ay, wheels),
        # the inputs found stuck (mask; Channel.stuck_since), the quantities it checks in order
        self.stuck_checked: Final[list[Channel]] = [self.by_name[q] for q in STUCK_TIME if q in self.by_name]
        self.motion_yaw = _NAN
        self.motion_ay = _NAN
        self.motion_wheels = _NAN
        self.stuck_elapsed = _NAN  # the tick step of the last lowpass_alpha (s), and its result
        self.stuck_alpha = 1.0
        self.stuck = 0  # mask
        self.frozen = 0  # mask: an unstable class was vetoed on it (Channel.frozen_since)
        self.wheels: Final[list[Channel]] = [c for c in (ch[FL], ch[FR], ch[RL], ch[RR]) if c.present]
        self.noise_peers: Final[list[Channel]] = [c for c in self.checked if c.index != SWA]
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
            base |= 1 << self.index[q]
        self.needed_base: Final[int] = base
        self.kinematic_needed: Final[bool] = kinematic_needed
        # the tick's verdict
        self.fresh = 0  # mask (Channel.fresh: the values)
        self.stale = 0  # mask
        self.implausible = 0  # mask
        self.swa = self.fl = self.fr = self.rl = self.rr = self.yaw = self.ay = _NAN
        self._sets: Final[dict[int, frozenset[str]]] = {}
        # counters since construction (stats)
        self.jump_rejections: Final[dict[str, int]] = {}
        self.babble_ticks: Final[dict[str, int]] = {}
        self.stuck_ticks: Final[dict[str, int]] = {}

    # -- samples ----------------------------------------------------------------------------
    def hold(self, ch: Channel, x: float, t: float) -> None:
        """One sample of ``ch``'s quantity taken at ``t``, in arrival order."""
        ch.samples += 1
        if ch.measured:
            _arrived(ch, t)
        last = ch.value
        if last == last and abs(x - last) > ch.tol + ch.rate * abs(t - ch.time):
            # (last not NaN: something held to compare with)
            self.jumped |= ch.bit
            _bump(self.jump_rejections, ch.name, 1)
            return
        if x != last:
            ch.changed = t
        ch.value = x
        ch.time = t

    def hold_run(self, ch: Channel, values: list[float], times: list[float], start: int, stop: int) -> None:
        """:meth:`hold` of ``values[start:stop]`` taken at ``times``, in order (the vectorized
        replay's path): the held value, its time and its change time in locals across the run."""
        if stop <= start:
            return
        ch.samples += stop - start
        if ch.measured:
            for k in range(start, stop):
                _arrived(ch, times[k])
        rate = ch.rate
        tol = ch.tol
        last = ch.value
        last_t = ch.time
        changed = ch.changed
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
            self.jumped |= ch.bit
            _bump(self.jump_rejections, ch.name, jumps)
        ch.value = last
        ch.time = last_t
        ch.changed = changed

    def _remeasure(self) -> None:
        """``loop.stale_factor`` × the measured cycle as the timeout of each input measured so far.
        The babble check keeps no cycle for them: a second sender shortens the measured cycle."""
        for ch in self.measured:
            intervals = ch.intervals
            if len(intervals) >= MEASURED_MIN_INTERVALS:
                timeout = self.stale_factor * statistics.median(intervals)
                if timeout != ch.timeout:
                    ch.timeout = timeout
                    self.timeouts[ch.name] = timeout

    # -- the tick ---------------------------------------------------------------------------
    def check(self, now: float, alarm: bool) -> None:
        """Sort the held inputs at ``now`` into fresh, stale and implausible (:attr:`fresh`,
        :attr:`stale`, :attr:`implausible`, masks); ``alarm``: the class reported last tick
        is unstable (the stuck check then stays quiet)."""
        if self.measured and not self.ticks % REMEASURE_TICKS:
            self._remeasure()
        self.ticks += 1
        fresh = stale = implausible = 0
        elapsed = now - self.last_tick
        self.last_tick = now
        babble = BABBLE_FACTOR * elapsed  # the same (BABBLE_FACTOR × elapsed) / cycle as per q
        jumped = self.jumped
        for ch in self.checked:
            x = ch.value
            n = ch.samples
            ch.samples = 0
            ch.fresh = _NAN
            bit = ch.bit
            if jumped & bit:  # arriving, but implausibly: that, rather than stale
                implausible |= bit
                continue
            if now - ch.time > ch.timeout:
                stale |= bit
                continue
            if not (ch.lo <= x <= ch.hi):  # also NaN
                implausible |= bit
                continue
            cycle = ch.cycle
            if cycle and elapsed == elapsed and float(n) > babble / cycle + BABBLE_MARGIN:
                implausible |= bit
                _bump(self.babble_ticks, ch.name, 1)
                continue
            fresh |= bit
            ch.fresh = x
        self.jumped = 0
        self.fresh, self.stale, self.implausible = fresh, stale, implausible
        if self.stuck_checked:
            self._check_stuck(now, elapsed, alarm)
        if self.frozen:
            for ch in self.checked:
                bit = ch.bit
                if not self.frozen & bit:
                    continue
                if ch.changed != ch.frozen_since:
                    self.frozen &= ~bit  # it moved again: alive
                elif ch.index == SWA and self.sliding():
                    # the kinematics have seen a plain slide for SLIDE_TIME: a hands-off
                    # µ-split or spin, the wheel rightly still — flagged after all
                    self.frozen &= ~bit
                elif self.fresh & bit:
                    self._drop(ch)

    def _drop(self, ch: Channel) -> None:
        """``ch`` is no longer fresh but implausible."""
        self.fresh &= ~ch.bit
        ch.fresh = _NAN
        self.implausible |= ch.bit

    def _found_stuck(self, ch: Channel) -> None:
        self.stuck |= ch.bit
        ch.stuck_since = ch.changed
        self._drop(ch)
        _bump(self.stuck_ticks, ch.name, 1)

    def _is_stuck(self, ch: Channel) -> bool:
        """Found stuck, and its value has not moved since."""
        return bool(self.stuck & ch.bit) and ch.stuck_since == ch.changed

    def _check_stuck(self, now: float, elapsed: float, alarm: bool) -> None:
        """Flag (and drop from the fresh ones) a quantity whose value is frozen while the car's
        yaw motion, measured independently of it, changed (see STUCK_TIME)."""
        fl, fr, rl, rr = self.c_fl.fresh, self.c_fr.fresh, self.c_rl.fresh, self.c_rr.fresh
        # (0.25 × the sum only decides v ≥ 2 and divides a_y: the sign of a zero is moot)
        v = 0.25 * (fl + fr + rl + rr)
        raw_yaw = self.c_yaw.fresh
        raw_ay = self.c_ay.fresh / v if v >= 2.0 else _NAN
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
        for ch in self.stuck_checked:
            own = ch.own
            since = now - ch.changed
            if since < STUCK_SNAPSHOT:
                # the motion when q last moved, taken over a short window so that a step of
                # every signal at once (frames of different cycle times) is not a change
                if yaw_ok and own != 0:
                    ch.snap_yaw = raw_yaw
                if ay_ok and own != 1:
                    ch.snap_ay = raw_ay
                if wheels_ok and own != 2:
                    ch.snap_wheels = raw_wheels
                continue
            if self._is_stuck(ch):
                stuck = True  # once found stuck, stuck until the value moves again
            else:
                # a finite motion moved STUCK_MOTION from its snapshot (a NaN snapshot: none yet)
                stuck = (
                    (m_yaw - m_yaw == 0.0 and abs(m_yaw - ch.snap_yaw) >= STUCK_MOTION)
                    or (m_ay - m_ay == 0.0 and abs(m_ay - ch.snap_ay) >= STUCK_MOTION)
                    or (m_wheels - m_wheels == 0.0 and abs(m_wheels - ch.snap_wheels) >= STUCK_MOTION)
                )
            if stuck and ch.index == SWA and self.sliding():
                # a steering wheel held still while the yaw changes is also what a spin or a
                # µ-split looks like: not while the kinematics see a plain slide
                stuck = False
                self.stuck &= ~ch.bit
            if stuck and not alarm and self.fresh & ch.bit and since >= ch.stuck_time:
                self._found_stuck(ch)
        if v >= 2.0:
            # no natural variation: a value that has not changed by a bit for its stuck time
            # while the car moves and the other sensors' values keep moving (their noise alone
            # moves a live sensor by an LSB); a wheel against the other wheels
            # (not the steering wheel: a hand can hold it to the bit on a straight; it is stuck
            # only when the yaw motion changes meanwhile, above)
            recent = WHEEL_STUCK_TIME / 4
            for ch in self.stuck_checked:
                bit = ch.bit
                if (
                    ch.index == SWA
                    or not self.fresh & bit
                    or self.implausible & bit
                    or now - ch.changed < ch.stuck_time
                    or self._is_stuck(ch)  # (already flagged above)
                ):
                    continue
                others = 0
                for w in self.noise_peers:
                    if w is not ch and now - w.changed < recent:
                        others += 1
                if others >= 3:
                    self._found_stuck(ch)
            for ch in self.wheels:
                if not self.fresh & ch.bit:
                    continue
                if now - ch.changed < WHEEL_STUCK_TIME and not self._is_stuck(ch):
                    continue
                moving = 0
                for w in self.wheels:
                    if w is not ch and now - w.changed < recent:
                        moving += 1
                if self._is_stuck(ch) or moving >= 2:
                    self._found_stuck(ch)

    def prepare(self) -> None:
        """The step's inputs from the verdict: :attr:`swa` .. :attr:`ay` (again after
        :meth:`veto_at`; :attr:`stale` and :attr:`implausible` name the others)."""
        swa, fl, fr = self.c_swa.fresh, self.c_fl.fresh, self.c_fr.fresh
        rl, rr = self.c_rl.fresh, self.c_rr.fresh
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
        self.yaw, self.ay = self.c_yaw.fresh, self.c_ay.fresh

    @property
    def stale_set(self) -> frozenset[str]:
        """The stale inputs (:attr:`stale`) by name: the output's ``stale`` (made only where a
        :class:`TickOutput` is: the block tick packs the masks)."""
        return self.names_of(self.stale) if self.stale else _EMPTY

    @property
    def implausible_set(self) -> frozenset[str]:
        return self.names_of(self.implausible) if self.implausible else _EMPTY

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
            got = frozenset([c.name for c in self.channels if mask & c.bit])
            self._sets[mask] = got
        return got

    def in_order(self, mask: int) -> list[str]:
        """The quantities of ``mask`` in the order they are checked (QUANTITIES)."""
        return [c.name for c in self.checked if mask & c.bit]

    def veto_at(self, now: float, time: float, sideslip: float, yaw_rate: float) -> bool:
        """After a step that gave an unstable class (the kernel's output fields ``time``,
        ``sideslip``, ``yaw_rate``): the inputs it rests on that are frozen (FROZEN_TIME) become
        implausible, and stay so until their value moves.  True when there are any (the tick is
        stepped again, from the state before)."""
        vetoed = False
        fresh = self.fresh
        for ch in (self.c_yaw, self.c_ay):
            if fresh & ch.bit and now - ch.changed >= FROZEN_TIME_MOTION:
                self._freeze(ch)
                vetoed = True
        ch = self.c_swa
        if fresh & ch.bit and now - ch.changed >= FROZEN_TIME and not self._slides(time, sideslip, yaw_rate):
            # a wheel held to the bit while the class is unstable: only a plain slide (the
            # driver's hands still in a spin or a hands-off µ-split) keeps the alarm
            self._freeze(ch)
            vetoed = True
        return vetoed

    def _freeze(self, ch: Channel) -> None:
        self.frozen |= ch.bit
        ch.frozen_since = ch.changed
        self._drop(ch)
        _bump(self.stuck_ticks, ch.name, 1)

    # -- the slide the steering checks read --------------------------------------------------
    def _slides(self, time: float, sideslip: float, yaw_rate: float) -> bool:
        """The kinematics see a plain slide: the body turning at least SLIDE_SHARE faster than
        its path, at a yaw rate of at least ψ̇_thr, for SLIDE_TIME, with a sideslip of at least
        ``envelope_sideslip`` against the yaw.  (Not the envelope alone: a fast S-bend's
        reversal crosses it briefly, which a frozen steering wheel would turn into an alarm.)"""
        if time - self.slide_since < SLIDE_TIME - 1e-9:
            return False
        # ... and the sideslip it built up is beyond a hard manoeuvre's (the body turning
        # ahead of its path is also how a fast S-bend's reversal begins, briefly)
        drift = -sideslip if yaw_rate >= 0.0 else sideslip
        return drift >= self.envelope_sideslip

    def sliding(self) -> bool:
        """:meth:`_slides` at the last tick (evaluated only where a frozen steering wheel asks)."""
        return self.has_last and self._slides(self.last_time, self.last_sideslip, self.last_yaw)

    def track_slide_at(self, time: float, yaw: float, sideslip_rate: float, confirms: bool) -> None:
        """When the body began to turn SLIDE_SHARE faster than its path at |ψ̇| ≥ ψ̇_thr
        (``confirms``: the tick's evidence confirms, Evidence.confirms)."""
        excess = -sideslip_rate if yaw >= 0.0 else sideslip_rate
        if confirms and abs(yaw) >= self.yaw_rate_threshold and excess >= SLIDE_SHARE * abs(yaw):
            if self.slide_since == _INF:
                self.slide_since = time
        else:
            self.slide_since = _INF

    def remember_at(self, time: float, sideslip: float, yaw_rate: float) -> None:
        """The tick's final output fields (what :meth:`sliding` reads at the next one)."""
        self.has_last = True
        self.last_time = time
        self.last_sideslip = sideslip
        self.last_yaw = yaw_rate

    # -- lifecycle --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget held samples and the checks' memory (between replayed files); the counters
        and the measured cycles stay."""
        for ch in self.channels:
            ch.reset()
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
        for ch, was in zip(self.channels, old.channels, strict=True):
            ch.adopt(was)
        self.stuck = old.stuck
        self.frozen = old.frozen
        self.jumped = old.jumped
        self.motion_yaw, self.motion_ay, self.motion_wheels = old.motion_yaw, old.motion_ay, old.motion_wheels
        self.stuck_elapsed, self.stuck_alpha = old.stuck_elapsed, old.stuck_alpha
        self.last_tick = old.last_tick
        if full:
            self.has_last = old.has_last
            self.last_time, self.last_sideslip, self.last_yaw = old.last_time, old.last_sideslip, old.last_yaw
            self.slide_since = old.slide_since


def _arrived(ch: Channel, t: float) -> None:
    """One sample of a measured input at ``t`` (every one, a rejected jump too: it arrived)."""
    dt = t - ch.arrival
    ch.arrival = t
    if dt > 0.0 and dt != _INF:  # (a repeated stamp, or the first sample: no interval)
        ch.intervals.append(dt)


def _or_zero(cycle: float | None) -> float:
    return float(cycle) if cycle else 0.0
