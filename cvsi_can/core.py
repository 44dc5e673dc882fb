"""The one monitor step shared by daemon, replay and bench (docs/ARCHITECTURE.md).

``decode -> sample & hold -> staleness / plausibility -> conditioning -> estimator ->
classifier -> encode``.

Two layers, two modules:

* :func:`~cvsi_can.step.step_values` (``cvsi_can/step.py``) — the pure functional core:
  (state, one tick's held inputs) -> (state, :class:`~cvsi_can.types.TickOutput`); its
  names are importable from here too.
* :class:`MonitorCore` (here) — the imperative shell around it: owns the :class:`Decoder` /
  :class:`Encoder`, holds the latest sample per quantity with its timestamp, supervises the
  inputs at each tick (staleness, plausibility, babbling, stuck and frozen sensors) and
  counts what happened (:attr:`stats`).

Deterministic: no clock and no randomness; the same frames and tick instants give the same
output bytes.
"""

from __future__ import annotations

import collections
import math
import statistics
from typing import Any, TypeVar

from .config import Config
from .estimator import lowpass, lowpass_alpha
from .io import plan
from .io.dbc import CYCLE_WINDOW, Decoder, Encoder
from .io.diag import DiagOutput
from .params import QUANTITIES, group_of
from .step import StepContext, StepState, step_values
from .types import Cvsi, Sample, TickOutput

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
    "MonitorCore",
    "StepContext",
    "StepState",
    "step_values",
]

_NAN = math.nan
_V = TypeVar("_V")
_WHEELS = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
_EMPTY: frozenset[str] = frozenset()
_UNSTABLE = frozenset((Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY))  # Cvsi.unstable
_CLASS_KEY = {c: str(int(c)) for c in Cvsi}  # stats()["classes"] keys

# staleness timeout (s) of a quantity whose DBC message gives no cycle time, until its cycle
# is measured: then loop.stale_factor × the median of its last CYCLE_WINDOW sample intervals
# (at least MEASURED_MIN_INTERVALS of them), re-read every REMEASURE_TICKS ticks
DEFAULT_TIMEOUT = 0.5
MEASURED_MIN_INTERVALS = 8  # as Decoder.cycle_times
REMEASURE_TICKS = 100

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
WHEEL_STUCK_TIME = 1.0  # s
STUCK_SNAPSHOT = 0.2  # s after a quantity last changed: the window its reference motion is taken in
_MOTION_OF = {"yaw_rate": "yaw", "lateral_accel": "ay"}  # the motion signal a quantity itself gives
_MOTIONS = ("yaw", "ay", "wheels")  # the order of MonitorCore's motion snapshots (lists of three)
# An unstable class (−1, 4, 5) is a car whose yaw is changing: a real yaw-rate or lateral-
# acceleration sensor then moves by at least an LSB every few frames, even at the RAV4's
# 0.244 °/s.  So on every tick an unstable class rests on a measurement whose held value has
# not changed for FROZEN_TIME — a sensor frozen while its ECU keeps sending — that
# measurement is implausible instead (and stays so until its value moves).  Likewise a
# steering wheel frozen that long, unless the kinematic indicator sees a slide beyond its
# envelope (Evidence.STRONG: hands frozen on the wheel in a spin).  The general stuck check
# above needs STUCK_TIME; the dwell raises a class after 50 ms.
FROZEN_TIME = 0.3  # s (steering wheel)
FROZEN_TIME_MOTION = 0.15  # s (yaw rate, lateral acceleration: they move fastest in an unstable car)
# a frozen steering wheel does not veto an unstable class while the body turns this much
# faster than its path (share of ψ̇): a µ-split yaw (~1), a spin
SLIDE_SHARE = 0.8
# ... held this long: the reversal of a fast S-bend also turns the body ahead of its path
# (share ≥ 0.8 for up to 0.4 s at 7 m/s² and 44 m/s on the simulator)
SLIDE_TIME = 0.5  # s


# --------------------------------------------------------------------------- imperative shell


_family = group_of  # the one quantity -> group map: params.QUANTITY_GROUP


def _refill(mine: dict[str, _V], theirs: dict[str, _V]) -> None:
    """``mine`` gets ``theirs``'s items in place (the check plans hold references to ``mine``)."""
    mine.clear()
    mine.update(theirs)


class MonitorCore:
    """decode -> sample & hold -> staleness -> estimator -> classifier -> encode.

    Frames fed between two ticks are applied in arrival order (the latest value per
    quantity wins, with its timestamp).  At :meth:`tick`, a quantity whose latest sample is
    older than its timeout (``signals.<q>.timeout``, else ``loop.stale_factor`` × its DBC
    cycle time, else :data:`DEFAULT_TIMEOUT` until its cycle is measured from its samples,
    then ``loop.stale_factor`` × the measured cycle) is stale.  A stale or implausible input the
    estimator needs makes the output not available (Valid = 0); ``estimator.source = auto``
    uses the lateral acceleration while the yaw rate is stale or implausible.
    """

    def __init__(self, config: Config) -> None:
        self.config = config
        # the DBC plans through the cache (io/plan.py): no cantools when they are cached
        self.decoder: Decoder = plan.decoder(config)
        self.encoder: Encoder = plan.encoder(config)
        self._ctx = StepContext.from_config(config)
        self._state = StepState()
        self._quantities: tuple[str, ...] = tuple(q for q in QUANTITIES if q in config.signals.sources)
        self.timeouts: dict[str, float] = {}
        # the inputs whose timeout waits for their measured cycle: q -> [its last sample's
        # arrival, the intervals since]; measured here, in sample order, not by the decoder
        # (the vectorized replay decodes a whole block before its ticks: the same frames would
        # be measured earlier there than in the daemon or the per-frame replay)
        self._measuring: dict[str, list[Any]] = {}
        for q in self._quantities:
            src = config.signals.sources[q]
            cycle = self.decoder.cycle_time(q)
            if src.timeout > 0.0:
                self.timeouts[q] = src.timeout
            elif cycle:
                self.timeouts[q] = config.loop.stale_factor * cycle
            else:
                self.timeouts[q] = DEFAULT_TIMEOUT
                self._measuring[q] = [-math.inf, collections.deque(maxlen=CYCLE_WINDOW)]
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
        # the low-passed motions (yaw, ay, wheels); per checked quantity the raw motions when it
        # last changed, in that order (NaN: none yet, and always for the motion it gives itself)
        self._motion_yaw = self._motion_ay = self._motion_wheels = _NAN
        self._stuck_elapsed = _NAN  # the tick step of the last lowpass_alpha (s), and its result
        self._stuck_alpha = 1.0
        self._motion_range: dict[str, list[float]] = {q: [_NAN, _NAN, _NAN] for q in self._stuck_checked}
        # (quantity, the motion it gives itself, its snapshot, STUCK_TIME): one tuple per check
        self._stuck_plan = tuple(
            (q, _MOTIONS.index(_MOTION_OF[q]) if q in _MOTION_OF else -1, self._motion_range[q], STUCK_TIME[q])
            for q in self._stuck_checked
        )
        self._stuck_since: dict[str, float] = {}  # q -> its value's change time when found stuck
        self._frozen: dict[str, float] = {}  # q -> its value's change time when an alarm was vetoed
        self._stuck_ticks: collections.Counter[str] = collections.Counter()
        self._last: TickOutput | None = None  # the last tick's output (_sliding)
        self._slide_since = math.inf  # when that slide began (_track_slide)
        self._wheels = tuple(q for q in _WHEELS if q in self._value)
        self._noise_peers = tuple(q for q in self._quantities if q != "steering_wheel_angle")
        self._track = config.vehicle.track_width
        self._two_track = 2.0 * self._track
        # per quantity, what tick() checks it against, in one tuple (fewer dict look-ups)
        self._checks = tuple((q, self.timeouts[q], *self._limits[q], self._cycles[q]) for q in self._quantities)
        self._encode = self.encoder.encode
        # the online learner and its CVSI_Diag frame: reports only, never feeds the class (docs/online-learning.md)
        self.diag = DiagOutput(config)
        wheels_needed = {
            "non_driven": {"rear": _WHEELS[:2], "front": _WHEELS[2:]}.get(config.vehicle.driven_axle, _WHEELS),
        }.get(config.estimator.speed_method, _WHEELS)
        self._needed_base: tuple[str, ...] = ("steering_wheel_angle", *wheels_needed)
        self._kinematic_needed = config.estimator.kinematic and "lateral_accel" in self._quantities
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
        hold = self.hold_value
        for q, x, t in self.decoder.decode(timestamp, arbitration_id, data, is_extended_id):
            hold(q, x, t)

    def hold(self, sample: Sample) -> None:
        """Hold one pre-decoded sample (what :meth:`feed` does with each decoded signal)."""
        q, x, t = sample
        self.hold_value(q, x, t)

    def hold_values(self, quantity: str, values: list[float], times: list[float], start: int, stop: int) -> None:
        """Hold ``values[start:stop]`` (taken at ``times``) of one quantity, in order: the same
        as :meth:`hold` on each (the vectorized replay's path, one call per quantity per tick
        instead of one per sample).  The held value, its time and its change time stay in
        locals across the run (what :meth:`hold_value` reads and writes through dicts)."""
        q = quantity
        samples = self._samples
        if q not in samples or stop <= start:
            return
        samples[q] += stop - start
        measuring = self._measuring
        if measuring and q in measuring:
            for i in range(start, stop):
                self._arrived(measuring[q], times[i])
        rate, tol = self._rates[q]
        last = self._value[q]
        last_t = self._time[q]
        changed = self._changed[q]
        jumps = 0
        for i in range(start, stop):
            x = values[i]
            t = times[i]
            if last == last and abs(x - last) > tol + rate * abs(t - last_t):  # (not NaN: something to compare)
                jumps += 1
                continue
            if x != last:
                changed = t
            last = x
            last_t = t
        if jumps:
            self._jumped.add(q)
            self._jump_rejections[q] += jumps
        self._value[q] = last
        self._time[q] = last_t
        self._changed[q] = changed

    def tick_block(
        self, times: list[float], holds: list[tuple[str, list[float], list[float], list[int]]]
    ) -> tuple[list[TickOutput], list[bytes]]:
        """:meth:`tick` at each of ``times``, each after holding, per quantity, the samples
        ``values[bounds[j]:bounds[j + 1]]`` of ``holds`` entry ``(quantity, values, times,
        bounds)`` (:meth:`hold_values`): the vectorized replay's block of ticks in one call."""
        outs: list[TickOutput] = []
        payloads: list[bytes] = []
        for j in range(len(times)):
            for q, values, ts, bounds in holds:
                a = bounds[j]
                b = bounds[j + 1]
                if b > a:
                    self.hold_values(q, values, ts, a, b)
            out, payload = self.tick(times[j])
            outs.append(out)
            payloads.append(payload)
        return outs, payloads

    def hold_value(self, q: str, x: float, t: float) -> None:
        """:meth:`hold` on the fields of a :class:`Sample`."""
        samples = self._samples
        if q not in samples:
            return
        samples[q] += 1
        measuring = self._measuring
        if measuring and q in measuring:
            self._arrived(measuring[q], t)
        value = self._value
        last = value[q]
        if last == last:  # not NaN: something held to compare with
            rate, tol = self._rates[q]
            if abs(x - last) > tol + rate * abs(t - self._time[q]):
                self._jumped.add(q)
                self._jump_rejections[q] += 1
                return
        if x != last:
            self._changed[q] = t
        value[q] = x
        self._time[q] = t

    @staticmethod
    def _arrived(arrivals: list[Any], t: float) -> None:
        """One sample of a measured input at ``t`` (every one, a rejected jump too: it arrived)."""
        dt = t - arrivals[0]
        arrivals[0] = t
        if dt > 0.0 and dt != math.inf:  # (a repeated stamp, or the first sample: no interval)
            arrivals[1].append(dt)

    def _remeasure(self) -> None:
        """``loop.stale_factor`` × the measured cycle as the timeout of each input measured so far.
        The babble check keeps no cycle for them: a second sender shortens the measured cycle."""
        factor = self.config.loop.stale_factor
        changed = False
        for q, (_, intervals) in self._measuring.items():
            if len(intervals) >= MEASURED_MIN_INTERVALS:
                timeout = factor * statistics.median(intervals)
                if timeout != self.timeouts[q]:
                    self.timeouts[q] = timeout
                    changed = True
        if changed:
            self._checks = tuple((q, self.timeouts[q], *self._limits[q], self._cycles[q]) for q in self._quantities)

    # -- output ---------------------------------------------------------------------------
    def tick(self, now: float) -> tuple[TickOutput, bytes]:
        """Evaluate the held inputs at ``now``; returns the output and the CVSI_Status payload."""
        if self._measuring and not self._ticks % REMEASURE_TICKS:
            self._remeasure()
        value, time, samples, jumped = self._value, self._time, self._samples, self._jumped
        fresh: dict[str, float] = {}
        stale: list[str] = []
        implausible: list[str] = []
        elapsed = now - self._last_tick
        self._last_tick = now
        babble = BABBLE_FACTOR * elapsed  # the same (BABBLE_FACTOR × elapsed) / cycle as per q
        for q, timeout, lo, hi, cycle in self._checks:
            x = value[q]
            n = samples[q]
            samples[q] = 0
            if q in jumped:  # arriving, but implausibly: that, rather than stale
                implausible.append(q)
                continue
            if now - time[q] > timeout:
                stale.append(q)
                continue
            if not (lo <= x <= hi):  # also NaN
                implausible.append(q)
                continue
            if cycle and elapsed == elapsed and n > babble / cycle + BABBLE_MARGIN:
                implausible.append(q)
                self._babble_ticks[q] += 1
                continue
            fresh[q] = x
        if jumped:
            jumped.clear()
        if self._stuck_checked:
            self._check_stuck(now, elapsed, fresh, implausible)
        frozen = self._frozen
        if frozen:
            for q, since in list(frozen.items()):
                if self._changed[q] != since:
                    del frozen[q]  # it moved again: alive
                elif q == "steering_wheel_angle" and self._sliding():
                    # the kinematics have seen a plain slide for SLIDE_TIME: a hands-off
                    # µ-split or spin, the wheel rightly still — flagged after all
                    del frozen[q]
                elif q in fresh:
                    del fresh[q]
                    implausible.append(q)
        previous = self._state
        self._state, out = self._step(previous, now, fresh, stale, implausible)
        self._track_slide(out)
        if out.cvsi in _UNSTABLE:
            # every unstable tick, not only its first: an input may freeze once the class is up
            vetoed = self._frozen_inputs(now, fresh, out)
            if vetoed:
                for q in vetoed:
                    frozen[q] = self._changed[q]
                    del fresh[q]
                    implausible.append(q)
                    self._stuck_ticks[q] += 1
                self._state, out = self._step(previous, now, fresh, stale, implausible)
        self._last = out
        self._ticks += 1
        if stale:
            self._stale_ticks += 1
            self._stale_by_quantity.update(stale)
        if implausible:
            self._implausible_ticks += 1
        cvsi = out.cvsi
        if cvsi is None:  # == not out.valid
            self._invalid_ticks += 1
            self._classes["sna"] += 1
        else:
            self._classes[_CLASS_KEY[cvsi]] += 1
        self.diag.tick(now, self._state, fresh, cvsi, self._value)
        return out, self._encode(out)

    def _step(
        self, state: StepState, now: float, fresh: dict[str, float], stale: list[str], implausible: list[str]
    ) -> tuple[StepState, TickOutput]:
        get = fresh.get
        stale_set = frozenset(stale) if stale else _EMPTY
        implausible_set = frozenset(implausible) if implausible else _EMPTY
        swa = get("steering_wheel_angle", _NAN)
        fl, fr = get("wheel_speed_fl", _NAN), get("wheel_speed_fr", _NAN)
        rl, rr = get("wheel_speed_rl", _NAN), get("wheel_speed_rr", _NAN)
        yaw, ay = get("yaw_rate", _NAN), get("lateral_accel", _NAN)
        if stale or implausible:
            # a needed input that is missing makes the output not available — even where the
            # robust speed could live with three wheels: the contract is "stale => Valid 0"
            needed = self._needed(fresh)
            if any(q not in fresh for q in needed):
                # no class from the rest (the classifier needs a finite δst); the kinematic
                # indicator, which needs no steering, keeps running on what is there
                swa = _NAN
                if any(w not in fresh for w in _WHEELS):
                    fl = fr = rl = rr = _NAN
        return step_values(state, now, swa, fl, fr, rl, rr, yaw, ay, stale_set, implausible_set, self._ctx)

    def _frozen_inputs(self, now: float, fresh: dict[str, float], out: TickOutput) -> list[str]:
        """The inputs an unstable class rests on that are frozen (FROZEN_TIME)."""
        changed = self._changed
        frozen: list[str] = [
            q for q in ("yaw_rate", "lateral_accel") if q in fresh and now - changed.get(q, now) >= FROZEN_TIME_MOTION
        ]
        q: str = "steering_wheel_angle"
        if q in fresh and now - changed.get(q, now) >= FROZEN_TIME and not self._slides(out):
            # a wheel held to the bit while the class is unstable: only a plain slide (the
            # driver's hands still in a spin or a hands-off µ-split) keeps the alarm
            frozen.append(q)
        return frozen

    def _slides(self, out: TickOutput) -> bool:
        """The kinematics see a plain slide: the body turning at least SLIDE_SHARE faster than
        its path, at a yaw rate of at least ψ̇_thr, for SLIDE_TIME, with a sideslip of at
        least ``envelope_sideslip`` against the yaw.  (Not the envelope alone: a fast S-bend's
        reversal crosses it briefly, which a frozen steering wheel would turn into an alarm.)"""
        if out.time - self._slide_since < SLIDE_TIME - 1e-9:
            return False
        # ... and the sideslip it built up is beyond a hard manoeuvre's (the body turning
        # ahead of its path is also how a fast S-bend's reversal begins, briefly)
        drift = -out.sideslip if out.yaw_rate >= 0.0 else out.sideslip
        return drift >= self._ctx.classifier.envelope_sideslip

    def _sliding(self) -> bool:
        """:meth:`_slides` at the last tick (evaluated only where a frozen steering wheel asks)."""
        last = self._last
        return last is not None and self._slides(last)

    def _track_slide(self, out: TickOutput) -> None:
        """When the body began to turn SLIDE_SHARE faster than its path at |ψ̇| ≥ ψ̇_thr."""
        yaw = out.yaw_rate
        excess = -out.sideslip_rate if yaw >= 0.0 else out.sideslip_rate
        if (
            out.evidence.confirms
            and abs(yaw) >= self._ctx.classifier.yaw_rate_threshold
            and excess >= SLIDE_SHARE * abs(yaw)
        ):
            if self._slide_since == math.inf:
                self._slide_since = out.time
        else:
            self._slide_since = math.inf

    def _check_stuck(self, now: float, elapsed: float, fresh: dict[str, float], implausible: list[str]) -> None:
        """Flag (and drop from ``fresh``) a quantity whose value is frozen while the car's yaw
        motion, measured independently of it, changed (see STUCK_TIME)."""
        get = fresh.get
        fl, fr = get("wheel_speed_fl", _NAN), get("wheel_speed_fr", _NAN)
        rl, rr = get("wheel_speed_rl", _NAN), get("wheel_speed_rr", _NAN)
        # (0.25 × the sum only decides v ≥ 2 and divides a_y: the sign of a zero is moot)
        v = 0.25 * (fl + fr + rl + rr)
        raw_yaw = get("yaw_rate", _NAN)
        raw_ay = get("lateral_accel", _NAN) / v if v >= 2.0 else _NAN
        raw_wheels = ((fr - fl) + (rr - rl)) / self._two_track
        if elapsed == elapsed:
            if elapsed != self._stuck_elapsed:  # (the ticks' step rarely changes: exp once)
                self._stuck_elapsed = elapsed
                self._stuck_alpha = lowpass_alpha(elapsed, STUCK_FILTER)
            alpha = self._stuck_alpha
        else:
            alpha = 1.0
        m_yaw = self._motion_yaw = lowpass(self._motion_yaw, raw_yaw, alpha)
        m_ay = self._motion_ay = lowpass(self._motion_ay, raw_ay, alpha)
        m_wheels = self._motion_wheels = lowpass(self._motion_wheels, raw_wheels, alpha)
        # x - x == 0.0: finite (math.isfinite is a boxed call in compiled code)
        yaw_ok, ay_ok, wheels_ok = raw_yaw - raw_yaw == 0.0, raw_ay - raw_ay == 0.0, raw_wheels - raw_wheels == 0.0
        alarm = self._state.classifier.cvsi in _UNSTABLE
        changed, stuck_since = self._changed, self._stuck_since
        for q, own, snap, stuck_time in self._stuck_plan:
            since = now - changed[q]
            if since < STUCK_SNAPSHOT:
                # the motion when q last moved, taken over a short window so that a step of
                # every signal at once (frames of different cycle times) is not a change
                if yaw_ok and own != 0:
                    snap[0] = raw_yaw
                if ay_ok and own != 1:
                    snap[1] = raw_ay
                if wheels_ok and own != 2:
                    snap[2] = raw_wheels
                continue
            if stuck_since.get(q) == changed[q]:
                stuck = True  # once found stuck, stuck until the value moves again
            else:
                # a finite motion moved STUCK_MOTION from its snapshot (a NaN snapshot: none yet)
                stuck = (
                    (m_yaw - m_yaw == 0.0 and abs(m_yaw - snap[0]) >= STUCK_MOTION)
                    or (m_ay - m_ay == 0.0 and abs(m_ay - snap[1]) >= STUCK_MOTION)
                    or (m_wheels - m_wheels == 0.0 and abs(m_wheels - snap[2]) >= STUCK_MOTION)
                )
            if stuck and q == "steering_wheel_angle" and self._sliding():
                # a steering wheel held still while the yaw changes is also what a spin or a
                # µ-split looks like: not while the kinematics see a plain slide
                stuck = False
                stuck_since.pop(q, None)
            if stuck and not alarm and q in fresh and since >= stuck_time:
                stuck_since[q] = changed[q]
                del fresh[q]
                implausible.append(q)
                self._stuck_ticks[q] += 1
        if v >= 2.0:
            # no natural variation: a value that has not changed by a bit for its stuck time
            # while the car moves and the other sensors' values keep moving (their noise alone
            # moves a live sensor by an LSB); a wheel against the other wheels
            # (not the steering wheel: a hand can hold it to the bit on a straight; it is stuck
            # only when the yaw motion changes meanwhile, above)
            for q, _own, _snap, stuck_time in self._stuck_plan:
                if q == "steering_wheel_angle" or q not in fresh or q in implausible or now - changed[q] < stuck_time:
                    continue
                if stuck_since.get(q) == changed[q]:
                    continue  # already flagged above
                others = [w for w in self._noise_peers if w != q and now - changed[w] < WHEEL_STUCK_TIME / 4]
                if len(others) >= 3:
                    stuck_since[q] = changed[q]
                    del fresh[q]
                    implausible.append(q)
                    self._stuck_ticks[q] += 1
            for q in self._wheels:
                if q not in fresh:
                    continue
                since = now - changed[q]
                if since < WHEEL_STUCK_TIME and stuck_since.get(q) != changed[q]:
                    continue
                moving = sum(1 for w in self._wheels if w != q and now - changed[w] < WHEEL_STUCK_TIME / 4)
                if stuck_since.get(q) == changed[q] or moving >= 2:
                    stuck_since[q] = changed[q]
                    del fresh[q]
                    implausible.append(q)
                    self._stuck_ticks[q] += 1

    def _needed(self, fresh: dict[str, float]) -> tuple[str, ...]:
        source = self.config.estimator.source
        if self._kinematic_needed and (source == "yaw_rate" or (source == "auto" and "yaw_rate" in fresh)):
            # the profile has a lateral acceleration and the kinematic indicator confirms every
            # unstable class with it: a stale or implausible one (a frozen accelerometer) is
            # no reason to fall back on the model alone — the output is not available
            return (*self._needed_base, "yaw_rate", "lateral_accel")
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
        for arrivals in self._measuring.values():
            arrivals[0] = -math.inf  # the next file's first sample is no interval (the measured ones stay)
        for q in self._stuck_checked:
            self._motion_range[q][:] = [_NAN, _NAN, _NAN]
        self._stuck_since.clear()
        self._frozen.clear()
        self._last = None
        self._slide_since = math.inf
        self._motion_yaw = self._motion_ay = self._motion_wheels = _NAN
        self._stuck_elapsed = _NAN
        self._stuck_alpha = 1.0
        self._jumped.clear()
        self._last_tick = math.nan
        self.decoder.reset()

    def adopt_supervision(self, old: MonitorCore, full: bool) -> None:
        """The per-input supervision of ``old`` into this core (same inputs, same vehicle: a
        reload, ``reload.carry_over``): the held values and their times (staleness), when each
        last changed (the frozen and stuck timers), the inputs found stuck or frozen, the motion
        filters and snapshots the stuck check compares with, the tick clock (the babble check's
        interval), the measured cycle times; ``full`` (the step state is carried too): the last
        output and the slide timer the steering checks read.  The dicts and lists are filled in
        place: the check plans hold references to them."""
        _refill(self._value, old._value)
        _refill(self._time, old._time)
        _refill(self._changed, old._changed)
        _refill(self._samples, old._samples)
        _refill(self._stuck_since, old._stuck_since)
        _refill(self._frozen, old._frozen)
        self._jumped.clear()
        self._jumped.update(old._jumped)
        for q, snap in self._motion_range.items():
            snap[:] = old._motion_range[q]
        self._motion_yaw, self._motion_ay, self._motion_wheels = old._motion_yaw, old._motion_ay, old._motion_wheels
        self._stuck_elapsed, self._stuck_alpha = old._stuck_elapsed, old._stuck_alpha
        self._last_tick = old._last_tick
        if full:
            self._last, self._slide_since = old._last, old._slide_since
        self.decoder.adopt_cycle_times(old.decoder)
        # ... and those this core measures for the inputs without one in the DBC (_remeasure)
        for q, arrivals in self._measuring.items():
            if q in old._measuring:
                arrivals[0] = old._measuring[q][0]
                arrivals[1].extend(old._measuring[q][1])

    @property
    def state(self) -> StepState:
        return self._state

    @state.setter
    def state(self, state: StepState) -> None:
        # the daemon's reload hands a new core what the old one learnt (reload.carry_over)
        self._state = state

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
