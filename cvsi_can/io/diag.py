"""The ``CVSI_Diag`` frame: what the online learner knows, on the bus (docs/online-learning.md).

:class:`DiagOutput` runs the pure learner (:mod:`cvsi_can.learner`, its compiled
:class:`~cvsi_can.learner.OnlineLearner`) on every tick of :class:`~cvsi_can.core.MonitorCore`
and, on every :data:`DIAG_EVERY`-th tick, sends a ``CVSI_Diag`` payload (``payload``; None on
the other ticks): 10 Hz at the default 100 Hz.
The message is looked up by name in the profile's output DBC; a DBC without it (a user's
own output DBC) still learns but sends nothing (``enabled`` False, the daemon says so).

The payload has the CRC and alive counter of ``CVSI_Status`` (docs/method.md §7; data ID = the
frame's CAN ID).  Encoding is plain bit packing of the DBC's little-endian signals, here:
the value fields with their CRC once what they carry changed (a window closed), the alive
counter's part xor-ed in per frame by the learner (:meth:`DiagEncoder._derive`).
:class:`DiagDecoder` reads it back with cantools (the monitor), so the two are checked
against each other by tests/test_learner.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..config import Config
from ..crc import TABLE, e2e_crc
from ..learner import (
    CONVERGED,
    LEARNING,
    NO_DATA,
    SUSPECT,
    SUSPECTS,
    LearnerParams,
    LearnerState,
    OnlineLearner,
    report,
    suspect_names,
)
from ..step import StepState
from ..types import Cvsi
from .dbc import load_dbc
from .plan import cached

# (the LearnState values are the learner's, learner.report: re-exported as the frame's)
__all__ = [
    "CONVERGED",
    "DIAG_EVERY",
    "DIAG_MESSAGE",
    "LEARNING",
    "NO_DATA",
    "SUSPECT",
    "DiagDecoder",
    "DiagEncoder",
    "DiagOutput",
    "DiagView",
]

DIAG_MESSAGE = "CVSI_Diag"
DIAG_EVERY = 10  # ticks between two CVSI_Diag frames (10 Hz at the default 100 Hz tick)
_SUSPECT_SIGNAL = {
    "yaw_sign": "SuspectYawSign",
    "steering_sign": "SuspectSteeringSign",
    "lateral_accel_sign": "SuspectLateralAccelSign",
    "wheel_order": "SuspectWheelOrder",
    "wheel_speed_scale": "SuspectWheelSpeedScale",
    "yaw_rate_scale": "SuspectYawRateScale",
    "lateral_accel_scale": "SuspectLateralAccelScale",
    "steering_scale": "SuspectSteeringScale",
}
_BIT = {name: 1 << i for i, name in enumerate(SUSPECTS)}  # (learner.SUSPECTS order)


@dataclass(frozen=True)
class DiagView:
    """One CVSI_Diag frame (or the learner's state) in SI; None = SNA / not learnt yet."""

    learn_state: int
    vch: float | None  # m/s, sign(vch²)·√|vch²|
    vch_sigma: float | None
    yaw_rate_offset: float | None  # rad/s
    steering_offset: float | None  # rad
    suspects: tuple[str, ...]
    counter: int | None = None


def diag_view(state: LearnerState) -> DiagView:
    """What the learner says now, as CVSI_Diag carries it (saturated as on the bus)."""
    learn, vch, sigma, yaw_offset, steer_offset = report(state)
    return DiagView(
        learn,
        _known(vch),
        _known(sigma),
        _known(yaw_offset),
        _known(steer_offset),
        tuple(suspect_names(state.suspects)),
    )


def _known(x: float) -> float | None:
    return None if x != x else x  # (report's NaN: not learnt yet)


class _Field:
    """One little-endian DBC signal: physical -> raw bits, clamped to its range, SNA for None."""

    def __init__(self, signal: Any) -> None:
        if signal.byte_order != "little_endian":
            raise ValueError(f"{DIAG_MESSAGE}.{signal.name}: only little-endian (@1) signals are supported")
        self.start = int(signal.start)
        self.length = int(signal.length)
        self.signed = bool(signal.is_signed)
        self.scale = float(signal.scale)
        self.offset = float(signal.offset)
        self.mask = (1 << self.length) - 1
        lo = -(1 << (self.length - 1)) if self.signed else 0
        hi = (1 << (self.length - 1)) - 1 if self.signed else self.mask
        choices = signal.choices or {}
        sna = [int(k) for k, v in choices.items() if str(v) == "SNA"]
        self.sna = sna[0] if sna else None
        # the SNA raw value is never produced by a value
        self.lo, self.hi = lo, hi - 1 if self.sna == hi else hi

    def bits(self, value: float | None) -> int:
        if value is None or not math.isfinite(value):
            raw = self.sna if self.sna is not None else 0
        else:
            raw = max(self.lo, min(self.hi, round((value - self.offset) / self.scale)))
        return (raw & self.mask) << self.start


class DiagEncoder:
    """CVSI_Diag payloads from the learner's state (module doc)."""

    def __init__(self, message: Any, can_id: int) -> None:
        self.can_id = can_id
        self.is_extended_id = bool(message.is_extended_frame) or can_id > 0x7FF
        self.length = int(message.length)
        self.counter = 0
        fields = {s.name: _Field(s) for s in message.signals}
        self._has_crc = "CRC" in fields
        if self._has_crc and (fields["CRC"].start, fields["CRC"].length) != (0, 8):
            raise ValueError(f"{DIAG_MESSAGE}.CRC must be byte 0 (0|8@1+)")
        self._fields = fields
        self._counter = fields.get("Counter")
        names = ("LearnState", "LearnedCharVelocity", "LearnedCharVelocitySigma", "YawRateOffset", "SteeringOffset")
        self._value_fields = tuple(fields.get(n) for n in names)
        self._suspect_fields = tuple((n, fields[s]) for n, s in _SUSPECT_SIGNAL.items() if s in fields)
        counter = self._counter
        if counter is not None:
            span = counter.mask << counter.start
            for name, f in fields.items():
                if f is not counter and (f.mask << f.start) & span:
                    raise ValueError(f"{DIAG_MESSAGE}.Counter overlaps {DIAG_MESSAGE}.{name}")
        self._derive()

    def _derive(self) -> None:
        """``counter_parts``: per alive-counter value, what it adds to a frame — its bits and
        its part of the CRC.  The CRC is affine in the payload bits (crc(a | b) = crc(a) ^
        crc(b) ^ crc(0) for disjoint a, b), so a frame is ``sealed(body) ^ counter_parts[c]``:
        the value fields' CRC once per body (a window: 5 frames), an xor per frame.  On the
        tick path OnlineLearner makes the frames so, natively, where an interpreted frame()
        per frame cost 0.05-0.09 µs a tick (0.5-0.9 µs a frame; with e2e_crc on a bytearray
        0.9-2 µs): the xor is lost in the noise of benchmarks/learner_tick.py."""
        # per value field, the last value word() encoded and its bits: a window changes one
        # or two of the five (the offsets on a straight, vch and σ in a curve); 5.5 -> 3.5 µs
        # per seal on the mixed drive (benchmarks/learner_tick.py's drive, timed per call)
        self._memo: list[tuple[float | None, int]] = [(math.nan, 0)] * len(self._value_fields)
        self._sealed_last = (-1, 0)  # the last body sealed() saw, and its CRC
        counter = self._counter
        if counter is None:
            self.counter_parts: tuple[int, ...] = (0,)
            return
        zero = self._crc(0)
        parts = []
        for c in range(counter.mask + 1):
            bits = c << counter.start
            parts.append(bits | (self._crc(bits) ^ zero if self._has_crc else 0))
        self.counter_parts = tuple(parts)

    def __setstate__(self, state: dict[str, Any]) -> None:
        # a plan cached by an older version (io/plan.py keys on io/dbc.py, not on this file)
        # comes back without what _derive adds: derived again, never taken from the cache
        self.__dict__.update(state)
        self._derive()

    def _crc(self, word: int) -> int:
        """e2e_crc of the payload ``word`` (CRC-8/SAE-J1850 over the data ID's low and high
        byte, then bytes 1..7; byte 0 is the CRC's own), on the integer."""
        ident = self.can_id
        crc = TABLE[TABLE[0xFF ^ (ident & 0xFF)] ^ ((ident >> 8) & 0xFF)]
        for byte in word.to_bytes(self.length, "little")[1:8]:
            crc = TABLE[crc ^ byte]
        return crc ^ 0xFF

    def sealed(self, body: int) -> int:
        """``body`` (:meth:`body`) with its CRC in byte 0: the payload, as an integer, of the
        frame whose alive counter is 0 (any other: ``^ counter_parts[c]``)."""
        if not self._has_crc:
            return body
        body &= ~0xFF
        last, crc = self._sealed_last
        if body != last:  # (in 2 of 3 windows the fields' bits stay: the values move within an LSB)
            crc = self._crc(body)
            self._sealed_last = (body, crc)
        return body | crc

    def encode(self, view: DiagView) -> bytes:
        return self.frame(self.body(view))

    def body(self, view: DiagView) -> int:
        """The payload's value fields as an integer (no counter, no CRC): cacheable while the
        learner's state stands still (it changes once a window, every 50 ticks)."""
        bits = 0
        for name in view.suspects:
            bits |= _BIT.get(name, 0)  # (a name it does not know: not on the bus, as before)
        return self.word((view.learn_state, view.vch, view.vch_sigma, view.yaw_rate_offset, view.steering_offset), bits)

    def word(self, values: tuple[int, float | None, float | None, float | None, float | None], suspects: int) -> int:
        """:meth:`body` from the view's values (None or NaN: SNA) and the suspect bits
        (SUSPECTS order): what :func:`~cvsi_can.learner.report` gives, without a DiagView."""
        word = 0
        memo = self._memo
        for i, (field, value) in enumerate(zip(self._value_fields, values, strict=True)):
            if field is not None:
                seen, bits = memo[i]
                if value != seen:  # (NaN: always; equal floats, ±0 too, give equal bits)
                    bits = field.bits(value)
                    memo[i] = (value, bits)
                word |= bits
        if suspects:
            for name, field in self._suspect_fields:
                if suspects & _BIT[name]:
                    word |= 1 << field.start
        return word

    def frame(self, body: int) -> bytes:
        """The payload: ``body`` with the encoder's next alive counter and the CRC."""
        parts = self.counter_parts
        c = self.counter & (len(parts) - 1)
        self.counter = (c + 1) & (len(parts) - 1)
        return (self.sealed(body) ^ parts[c]).to_bytes(self.length, "little")


class DiagDecoder:
    """CVSI_Diag frames back to a :class:`DiagView` (cantools; the monitor's reader).
    A bad CRC or length gives None and is counted in ``faults``."""

    def __init__(self, message: Any, can_id: int) -> None:
        self.message = message
        self.can_id = can_id
        self.faults: dict[str, int] = {}
        self._has_crc = any(s.name == "CRC" for s in message.signals)
        self._sna = {s.name: {int(k) for k, v in (s.choices or {}).items() if str(v) == "SNA"} for s in message.signals}
        self._signals = {s.name: s for s in message.signals}

    def _fault(self, what: str) -> None:
        self.faults[what] = self.faults.get(what, 0) + 1

    def decode(self, data: bytes) -> DiagView | None:
        if len(data) != self.message.length:
            self._fault("diag dlc")
            return None
        if self._has_crc and data[0] != e2e_crc(self.can_id & 0xFFFF, data):
            self._fault("diag crc")
            return None
        raw = self.message.decode(bytes(data), decode_choices=False, scaling=False)

        def phys(name: str) -> float | None:
            if name not in raw or int(raw[name]) in self._sna.get(name, ()):
                return None
            s = self._signals[name]
            return float(int(raw[name]) * s.scale + s.offset)

        return DiagView(
            int(raw.get("LearnState", 0)),
            phys("LearnedCharVelocity"),
            phys("LearnedCharVelocitySigma"),
            phys("YawRateOffset"),
            phys("SteeringOffset"),
            tuple(n for n in SUSPECTS if int(raw.get(_SUSPECT_SIGNAL[n], 0))),
            int(raw["Counter"]) if "Counter" in raw else None,
        )


def diag_message(config: Config) -> tuple[Any, int] | None:
    """(cantools message, CAN ID) of CVSI_Diag in the profile's output DBC, or None."""
    db = load_dbc(config.output.dbc, key="output.dbc")
    try:
        msg = db.get_message_by_name(DIAG_MESSAGE)
    except KeyError:
        return None
    return msg, int(msg.frame_id)


class DiagOutput:
    """The learner on the tick path and its CVSI_Diag frame (see the module doc).

    ``tick`` is called by :meth:`MonitorCore.tick` after the step; ``payload`` is then the
    CVSI_Diag payload due at that tick, or None.  Deterministic: the frames follow the tick
    count, so a replay of the same tick instants gives the same frames as the daemon.
    The per-tick part, and the frame schedule, is :class:`~cvsi_can.learner.OnlineLearner`
    (compiled); this class builds it and encodes the frames it asks for.
    """

    tick: Callable[[float, StepState, dict[str, float], Cvsi | None, dict[str, float]], None]

    def __init__(self, config: Config) -> None:
        self.params = LearnerParams.from_config(config)

        def build() -> DiagEncoder | None:
            found = diag_message(config)
            return DiagEncoder(*found) if found is not None else None

        # through the DBC plan cache (io/plan.py): no cantools at start-up once it is cached
        self.encoder: DiagEncoder | None = cached("diag-encoder", config, build)
        enc = self.encoder
        self.enabled = enc is not None
        self.can_id = enc.can_id if enc is not None else -1
        self.is_extended_id = enc.is_extended_id if enc is not None else False
        self.ident = f"{self.can_id:08X}" if self.is_extended_id else f"{self.can_id:03X}"  # candump ID text
        from ..core import PLAUSIBLE_LIMITS  # (core imports this module)

        self.learner = OnlineLearner(
            self.params,
            PLAUSIBLE_LIMITS["steering_wheel_angle"],
            PLAUSIBLE_LIMITS["yaw_rate"],
            DIAG_EVERY,
            _sealed_of(enc) if enc is not None else None,
            enc.counter_parts if enc is not None else (0,),
            enc.length if enc is not None else 8,
        )

    @property
    def state(self) -> LearnerState:
        """What the learner knows (mutable: changed in place every tick)."""
        return self.learner.state

    @property
    def payload(self) -> bytes | None:
        """The CVSI_Diag payload due at the last tick, or None."""
        return self.learner.payload

    @property
    def collect(self) -> bool:
        """Keep every payload for :meth:`drain` (a batch consumer: replay's block path)."""
        return self.learner.collect

    @collect.setter
    def collect(self, on: bool) -> None:
        self.learner.collect = on

    def drain(self) -> list[tuple[int, bytes]]:
        """The CVSI_Diag payloads since the last drain, each with its tick's ordinal since then
        (0 = the first tick after the drain); needs ``collect``."""
        lr = self.learner
        got, lr.pending, lr.since = lr.pending, [], 0
        return got

    def view(self) -> DiagView:
        return diag_view(self.learner.state)

    def adopt(self, old: DiagOutput, *, learnt: bool) -> bool:
        """Go on from ``old`` (a SIGHUP reload, :func:`cvsi_can.reload.carry_over`): the CVSI_Diag
        alive counter and the 10 Hz phase always; the learner's state (vch², offsets, suspects)
        when ``learnt`` — the caller's judgement that the vehicle and the inputs are the same —
        and the learner's parameters are equal.  True when the learner's state was taken."""
        lr = self.learner
        if self.encoder is not None and old.encoder is not None:
            lr.counter = old.learner.counter & (len(lr.counter_parts) - 1)
        lr.phase = old.learner.phase
        if not (learnt and self.params == old.params):
            return False
        lr.state = old.learner.state  # (old is dropped: the state object changes hands)
        lr.closed = True
        return True


def _sealed_of(enc: DiagEncoder) -> Callable[[tuple[int, float, float, float, float], int], int]:
    """The CVSI_Diag value fields of (report(state), the suspect bits) with their CRC
    (OnlineLearner calls it when they changed)."""

    def sealed(values: tuple[int, float, float, float, float], suspects: int) -> int:
        # (= enc.sealed(enc.body(diag_view(state))), without building a DiagView)
        return enc.sealed(enc.word(values, suspects))

    return sealed
