"""The one monitor step shared by daemon, replay and bench (docs/ARCHITECTURE.md).

``decode -> sample & hold -> staleness / plausibility -> conditioning -> estimator ->
classifier -> encode``.

Three layers, three modules, one job each:

* :mod:`cvsi_can.step` — the pure functional core: (state, one tick's held inputs) ->
  (state, :class:`~cvsi_can.types.TickOutput`); its names are importable from here too.
* :mod:`cvsi_can.supervision` — the input supervision: the latest sample per quantity
  with its time, the jump and rate limits, staleness, plausibility, babbling, stuck and
  frozen sensors (:class:`~cvsi_can.supervision.Supervision`).
* :class:`MonitorCore` (here) — the imperative shell: decode -> supervision -> step ->
  encode, and the counters of what happened (:attr:`stats`).

Deterministic: no clock and no randomness; the same frames and tick instants give the same
output bytes.
"""

from __future__ import annotations

import math
from typing import Any, Final

from .classifier import CVSI_NOT_AVAILABLE, EVIDENCE_CONFIRMS, EVIDENCE_STRONG, cvsi_unstable
from .config import Config
from .io import plan
from .io.dbc import CYCLE_WINDOW, Decoder, Encoder
from .io.diag import DiagOutput
from .learner import OnlineLearner
from .params import QUANTITIES
from .status_pack import StatusPacker
from .step import StepContext, StepKernel, StepState, step_values
from .supervision import (
    BABBLE_FACTOR,
    BABBLE_MARGIN,
    DEFAULT_TIMEOUT,
    FROZEN_TIME,
    FROZEN_TIME_MOTION,
    MEASURED_MIN_INTERVALS,
    PLAUSIBLE_LIMITS,
    PLAUSIBLE_RATES,
    REMEASURE_TICKS,
    SLIDE_SHARE,
    SLIDE_TIME,
    STUCK_FILTER,
    STUCK_MOTION,
    STUCK_SNAPSHOT,
    STUCK_TIME,
    WHEEL_STUCK_TIME,
    YAW,
    Channel,
    Supervision,
)
from .types import Cvsi, Sample, TickOutput

# (the supervision's constants are importable from here, as before the split)
__all__ = [
    "BABBLE_FACTOR",
    "BABBLE_MARGIN",
    "DEFAULT_TIMEOUT",
    "FROZEN_TIME",
    "FROZEN_TIME_MOTION",
    "MEASURED_MIN_INTERVALS",
    "PLAUSIBLE_LIMITS",
    "PLAUSIBLE_RATES",
    "REMEASURE_TICKS",
    "SLIDE_SHARE",
    "SLIDE_TIME",
    "STUCK_FILTER",
    "STUCK_MOTION",
    "STUCK_SNAPSHOT",
    "STUCK_TIME",
    "WHEEL_STUCK_TIME",
    "MonitorCore",
    "StepContext",
    "StepState",
    "TickColumns",
    "step_values",
]

_WHEELS = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
# stats()["classes"]: a count per class (index: its code + 1) and "sna" (the last), keyed so
_CLASS_KEYS: Final[list[str]] = [*(str(int(c)) for c in sorted(Cvsi)), "sna"]
_SNA: Final = len(_CLASS_KEYS) - 1
_CONFIRMS: Final = EVIDENCE_CONFIRMS
_STRONG: Final = EVIDENCE_STRONG
_YAW_BIT: Final = 1 << YAW
_EMPTY: Final[frozenset[str]] = frozenset()


class _Run:
    """One quantity's samples of a block (:meth:`MonitorCore.tick_block`)."""

    def __init__(self, channel: Channel, values: list[float], times: list[float], bounds: list[int]) -> None:
        self.channel: Final[Channel] = channel
        self.values: Final[list[float]] = values
        self.times: Final[list[float]] = times
        self.bounds: Final[list[int]] = bounds
        self.done = bounds[0]  # the samples held so far: values[:done]


_INF = float("inf")
_CSV_WIDTH = 9  # fields a row after its stamp: speed, steering_wheel_angle, yaw_rate, lateral_accel, vch2,
# cvsi, valid, sideslip_rate, evidence (docs/replay.md)


class TickColumns:
    """A block's outputs as the CSV's fields (docs/replay.md), row after row in one flat list:
    what :meth:`MonitorCore.tick_block` appends for the ``--csv`` writer instead of a
    :class:`TickOutput` per tick, ready for orjson (replay_outputs._csv_rows).  ``fields[0]``
    is left for the first row's stamp; then per tick the floats (:meth:`add_float`; ``vch2``
    NaN where undefined), ``cvsi`` the class number or None where not valid, ``valid`` 0/1
    (``out.valid and out.cvsi is not None``), ``evidence`` the
    :class:`~cvsi_can.types.Evidence` number; ``small`` lists the fields the writer respells.
    ``empty``, where given (the writer's empty orjson fragment), stands for an empty field: a
    NaN and a class that is not valid (else they are NaN and None, which orjson writes as
    ``null``).  One list, not nine: orjson needs the rows flat,
    and flattening nine columns per block cost 0.28 µs a tick."""

    def __init__(self, empty: object = None) -> None:
        self.fields: Final[list[Any]] = [None]
        self.small: Final[list[int]] = []
        self.empty: Final = empty

    def __len__(self) -> int:
        return (len(self.fields) - 1) // _CSV_WIDTH

    def add_float(self, x: float) -> None:
        """One float field, as the writer hands it to orjson: as is, but NaN as :attr:`empty`;
        ±inf, which orjson writes as ``null``, as its ``repr``; and 0 < |x| < 1e-4, where
        ``repr`` switches to an exponent (orjson only below 1e-5, and without padding it to two
        digits), listed in :attr:`small` for the writer to respell."""
        f = self.fields
        if -1e-4 < x < 1e-4:
            if x != 0.0:
                self.small.append(len(f))
            f.append(x)
        elif x != x:
            f.append(x if self.empty is None else self.empty)
        elif x == _INF or x == -_INF:
            f.append(repr(x))
        else:
            f.append(x)

    def append(self, k: StepKernel) -> None:
        """The last tick's output from the kernel's output fields."""
        self.add_float(k.out_speed)
        self.add_float(k.out_steering_wheel_angle)
        self.add_float(k.out_yaw_rate)
        self.add_float(k.out_lateral_accel)
        self.add_float(k.vch2)
        f = self.fields
        code = k.cvsi_code
        if code != CVSI_NOT_AVAILABLE:
            f.append(code)
            f.append(1)
        else:
            f.append(self.empty)
            f.append(0)
        self.add_float(k.sideslip_rate)
        f.append(k.evidence_code)

    def column(self, index: int) -> list[Any]:
        """Field ``index`` (0-8) of every row, the floats as floats (for tests and tools)."""
        blank = None if index == 5 else math.nan
        return [
            blank if (x is self.empty or x is None) else float(x) if isinstance(x, str) else x
            for x in self.fields[1 + index :: _CSV_WIDTH]
        ]


def _output(sup: Supervision, kernel: StepKernel) -> TickOutput:
    """The last tick's output (the kernel's output fields, the supervision's sets)."""
    implausible = sup.implausible | _YAW_BIT if kernel.yaw_contradicted else sup.implausible
    return kernel.output(sup.stale_set, sup.names_of(implausible) if implausible else _EMPTY)


def _payload(packer: StatusPacker, sup: Supervision, k: StepKernel) -> bytes:
    """The last tick's CVSI_Status payload, from the kernel's output fields (no TickOutput)."""
    word = packer.pack(
        k.cvsi_code,
        k.estimator_code,
        sup.stale,
        sup.implausible | _YAW_BIT if k.yaw_contradicted else sup.implausible,
        k.transient,
        k.low_excitation,
        k.evidence_code,
        k.vch2,
        k.out_speed,
        k.sideslip_rate,
    )
    return packer.payload(word)


class _TickCounts:
    """The core's per-tick counters (:attr:`MonitorCore.stats`)."""

    def __init__(self) -> None:
        self.ticks = 0
        self.stale_ticks = 0
        self.implausible_ticks = 0
        self.invalid_ticks = 0
        self.stale_by_quantity: Final[dict[str, int]] = {}
        self.class_counts: Final[list[int]] = [0] * len(_CLASS_KEYS)
        self.class_order: Final[list[int]] = []  # the classes in the order first counted (stats' keys)
        self.class_run = -1  # the class (index) of the last ticks, not yet in class_counts
        self.class_run_ticks = 0

    def count(self, sup: Supervision, code: int) -> None:
        """One tick: its verdict (``sup``) and class code."""
        self.ticks += 1
        stale = sup.stale
        if stale:
            self.stale_ticks += 1
            counts = self.stale_by_quantity
            for q in sup.in_order(stale):
                counts[q] = counts.get(q, 0) + 1
        if sup.implausible:
            self.implausible_ticks += 1
        # the class counts: the current class's run, added to class_counts when it changes
        # (a boxed list item += 1 every tick was ~2 % of the block tick)
        k = _SNA if code == CVSI_NOT_AVAILABLE else code + 1
        if code == CVSI_NOT_AVAILABLE:
            self.invalid_ticks += 1
        if k != self.class_run:
            self._end_run()
            self.class_run = k
            if k not in self.class_order:
                self.class_order.append(k)
        self.class_run_ticks += 1

    def _end_run(self) -> None:
        if self.class_run >= 0:
            self.class_counts[self.class_run] += self.class_run_ticks
        self.class_run_ticks = 0

    def classes(self) -> dict[str, int]:
        """stats()["classes"]: ticks per class, in the order first counted."""
        self._end_run()
        return {_CLASS_KEYS[k]: self.class_counts[k] for k in self.class_order}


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
        self._kernel = StepKernel(self._ctx)
        quantities = tuple(q for q in QUANTITIES if q in config.signals.sources)
        self.timeouts: dict[str, float] = {}
        measured: list[str] = []  # timeouts waiting for their measured cycle (Supervision)
        for q in quantities:
            src = config.signals.sources[q]
            cycle = self.decoder.cycle_time(q)
            if src.timeout > 0.0:
                self.timeouts[q] = src.timeout
            elif cycle:
                self.timeouts[q] = config.loop.stale_factor * cycle
            else:
                self.timeouts[q] = DEFAULT_TIMEOUT
                measured.append(q)
        est = config.estimator
        wheels_needed = {
            "non_driven": {"rear": _WHEELS[:2], "front": _WHEELS[2:]}.get(config.vehicle.driven_axle, _WHEELS),
        }.get(est.speed_method, _WHEELS)
        self.supervision: Supervision = Supervision(
            quantities,
            self.timeouts,
            {q: self.decoder.cycle_time(q) for q in quantities},
            tuple(measured),
            CYCLE_WINDOW,
            config.loop.stale_factor,
            config.vehicle.track_width,
            est.source,
            ("steering_wheel_angle", *wheels_needed),
            est.kinematic and "lateral_accel" in quantities,
            config.classifier.envelope_sideslip,
            config.classifier.yaw_rate_threshold,
        )
        self._channels: dict[str, Channel] = self.supervision.by_name
        self._packer: StatusPacker = self.encoder.packer()  # (compiled: a direct call per tick)
        # the online learner and its CVSI_Diag frame: reports only, never feeds the class (docs/online-learning.md)
        self.diag = DiagOutput(config)
        # its per-tick part, called with the floats it reads (compiled: no dicts, no StepState
        # snapshot); None skips it (benchmarks/core_shell.py times the core without it)
        self._learner: OnlineLearner | None = self.diag.learner
        self._frames = 0
        self._unknown = 0
        self._error_frames = 0
        self._remote_frames = 0
        self._counts = _TickCounts()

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
        for q, x, t in self.decoder.decode(timestamp, arbitration_id, data, is_extended_id):
            self.hold_value(q, x, t)

    def hold(self, sample: Sample) -> None:
        """Hold one pre-decoded sample (what :meth:`feed` does with each decoded signal)."""
        q, x, t = sample
        self.hold_value(q, x, t)

    def hold_value(self, q: str, x: float, t: float) -> None:
        """:meth:`hold` on the fields of a :class:`Sample`."""
        ch = self._channels.get(q)
        if ch is not None:
            self.supervision.hold(ch, x, t)

    def hold_values(self, quantity: str, values: list[float], times: list[float], start: int, stop: int) -> None:
        """Hold ``values[start:stop]`` (taken at ``times``) of one quantity, in order: the same
        as :meth:`hold` on each (the vectorized replay's path, one call per quantity per tick
        instead of one per sample)."""
        ch = self._channels.get(quantity)
        if ch is not None:
            self.supervision.hold_run(ch, values, times, start, stop)

    def tick_block(
        self,
        times: list[float],
        holds: list[tuple[str, list[float], list[float], list[int]]],
        outs: list[TickOutput] | None = None,
        columns: TickColumns | None = None,
    ) -> list[bytes]:
        """:meth:`tick` at each of ``times``, each after holding, per quantity, the samples
        ``values[bounds[j]:bounds[j + 1]]`` of ``holds`` entry ``(quantity, values, times,
        bounds)`` (:meth:`hold_values`): the vectorized replay's block of ticks in one call.
        Returns the CVSI_Status payloads; the outputs are appended to ``outs`` and to
        ``columns`` when given (none are made otherwise: the -o replay needs only the payloads)."""
        sup = self.supervision
        kernel = self._kernel
        packer = self._packer
        runs = [_Run(self._channels[q], v, t, b) for q, v, t, b in holds if q in self._channels]
        payloads: list[bytes] = []
        for j in range(len(times)):
            k = j + 1
            for run in runs:
                a = run.done
                b = run.bounds[k]
                if b > a:
                    # (one sample, the usual case: hold, without hold_run's loop set-up)
                    if b == a + 1:
                        sup.hold(run.channel, run.values[a], run.times[a])
                    else:
                        sup.hold_run(run.channel, run.values, run.times, a, b)
                    run.done = b
            self._tick(times[j])
            # (the bytes per tick: a block's words through one struct.pack or array('Q') and
            # cut into payloads cost as much, callgrind)
            payloads.append(_payload(packer, sup, kernel))
            if outs is not None:
                outs.append(_output(sup, kernel))
            if columns is not None:
                columns.append(kernel)
        return payloads

    # -- output ---------------------------------------------------------------------------
    def tick(self, now: float) -> tuple[TickOutput, bytes]:
        """Evaluate the held inputs at ``now``; returns the output and the CVSI_Status payload."""
        self._tick(now)
        payload = _payload(self._packer, self.supervision, self._kernel)
        return _output(self.supervision, self._kernel), payload

    def _tick(self, now: float) -> None:
        """One tick: its output is left in the kernel's output fields and the supervision's
        masks (:func:`_output`, :func:`_payload`)."""
        sup = self.supervision
        kernel = self._kernel
        sup.check(now, kernel.unstable)  # (an unstable class: the stuck check holds back)
        kernel.save()
        self._step(now)
        evidence = kernel.evidence_code
        yaw = kernel.out_yaw_rate
        sup.track_slide_at(now, yaw, kernel.sideslip_rate, evidence in (_CONFIRMS, _STRONG))
        unstable = cvsi_unstable(kernel.cvsi_code)
        if unstable and sup.veto_at(now, now, kernel.sideslip, yaw):
            # every unstable tick, not only its first: an input may freeze once the class is
            # up; the tick again from the state before, without the frozen inputs
            kernel.restore()
            self._step(now)
            unstable = cvsi_unstable(kernel.cvsi_code)
        sup.remember_at(now, kernel.sideslip, kernel.out_yaw_rate)
        self._counts.count(sup, kernel.cvsi_code)
        learner = self._learner
        if learner is not None:
            learner.tick(
                now,
                kernel.speed,
                kernel.steering_wheel_angle,
                kernel.yaw_rate,
                kernel.lateral_accel,
                sup.c_rl.fresh,  # (NaN: not fresh, or not in the profile)
                sup.c_rr.fresh,
                unstable,
                sup.c_swa.value,  # the latest decoded value, beyond the limits too (NaN: none)
                sup.c_yaw.value,
            )

    def _step(self, now: float) -> None:
        sup = self.supervision
        sup.prepare()
        self._kernel.advance(now, sup.swa, sup.fl, sup.fr, sup.rl, sup.rr, sup.yaw, sup.ay)

    def reset(self) -> None:
        """Forget held samples and filter states (between replayed files); keeps the counters."""
        self._kernel.load(StepState())
        self.supervision.reset()
        self.decoder.reset()

    def adopt_supervision(self, old: MonitorCore, full: bool) -> None:
        """The per-input supervision of ``old`` into this core (same inputs, same vehicle: a
        reload, ``reload.carry_over``): the held values and their times (staleness), when each
        last changed (the frozen and stuck timers), the inputs found stuck or frozen, the motion
        filters and snapshots the stuck check compares with, the tick clock (the babble check's
        interval), the measured cycle times; ``full`` (the step state is carried too): the last
        output and the slide timer the steering checks read."""
        self.supervision.adopt(old.supervision, full)
        self.decoder.adopt_cycle_times(old.decoder)

    @property
    def state(self) -> StepState:
        return self._kernel.state

    @state.setter
    def state(self, state: StepState) -> None:
        # the daemon's reload hands a new core what the old one learnt (reload.carry_over)
        self._kernel.load(state)

    @property
    def stats(self) -> dict[str, Any]:
        """Counters since construction (plain data, JSON-serialisable)."""
        counts = self._counts
        rej = self.decoder.rejections
        by_reason: dict[str, int] = {}
        for (_, reason), n in rej.items():
            by_reason[reason] = by_reason.get(reason, 0) + n
        sup = self.supervision
        return {
            "frames": self._frames,
            "unknown": self._unknown,
            "error_frames": self._error_frames,
            "remote_frames": self._remote_frames,
            "rejections": sum(rej.values()),
            "rejections_by_reason": by_reason,
            "rejections_by_signal": {f"{q}:{r}": n for (q, r), n in sorted(rej.items())},
            "ticks": counts.ticks,
            "stale_ticks": counts.stale_ticks,
            "stale_by_quantity": dict(counts.stale_by_quantity),
            "implausible_ticks": counts.implausible_ticks,
            "jump_rejections": dict(sup.jump_rejections),
            "babble_ticks": dict(sup.babble_ticks),
            "stuck_ticks": dict(sup.stuck_ticks),
            "invalid_ticks": counts.invalid_ticks,
            "classes": counts.classes(),
        }
