"""The ``CVSI_Diag`` frame: what the online learner knows, on the bus (docs/online-learning.md).

:class:`DiagOutput` runs the pure learner (:mod:`cvsi_can.learner`) on every tick of
:class:`~cvsi_can.core.MonitorCore` and, on every :data:`DIAG_EVERY`-th tick, encodes a
``CVSI_Diag`` payload (``payload``; None on the other ticks): 10 Hz at the default 100 Hz.
The message is looked up by name in the profile's output DBC; a DBC without it (a user's
own output DBC) still learns but sends nothing (``enabled`` False, the daemon says so).

The payload has the CRC and alive counter of ``CVSI_Status`` (docs/method.md §7; data ID = the
frame's CAN ID).  Encoding is plain bit packing of the DBC's little-endian signals at 10 Hz;
:class:`DiagDecoder` reads it back with cantools (the monitor), so the two are checked
against each other by tests/test_learner.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..config import Config
from ..crc import e2e_crc
from ..learner import (
    SUSPECTS,
    LearnerParams,
    LearnerState,
    converged,
    learned_vch,
    learner_step,
    suspect_names,
)
from ..types import Cvsi
from .dbc import load_dbc
from .plan import cached

__all__ = ["DIAG_EVERY", "DIAG_MESSAGE", "DiagDecoder", "DiagEncoder", "DiagOutput", "DiagView"]

DIAG_MESSAGE = "CVSI_Diag"
DIAG_EVERY = 10  # ticks between two CVSI_Diag frames (10 Hz at the default 100 Hz tick)
VCH_LIMIT = 200.0  # m/s: |learned vch| beyond reads saturated (neutral steer)
SIGMA_LIMIT = 102.0  # m/s
_UNSTABLE = frozenset((Cvsi.STRAIGHT_UNSTABLE, Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY))
# LearnState values
NO_DATA, LEARNING, CONVERGED, SUSPECT = 0, 1, 2, 3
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
    vch = sigma = None
    got = learned_vch(state)
    if got is not None:
        vch = max(-VCH_LIMIT, min(VCH_LIMIT, got[0]))
        sigma = min(SIGMA_LIMIT, got[1]) if math.isfinite(got[1]) else SIGMA_LIMIT
    if state.suspects:
        learn = SUSPECT
    elif got is None:
        learn = NO_DATA
    else:
        learn = CONVERGED if converged(state) else LEARNING
    return DiagView(
        learn,
        vch,
        sigma,
        state.yaw_offset if state.yaw_offset_updates else None,
        state.steer_offset if state.steer_offset_updates else None,
        tuple(suspect_names(state.suspects)),
    )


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

    def encode(self, view: DiagView) -> bytes:
        return self.frame(self.body(view))

    def body(self, view: DiagView) -> int:
        """The payload's value fields as an integer (no counter, no CRC): cacheable while the
        learner's state stands still (it changes once a window, every 50 ticks)."""
        word = 0
        for field, value in zip(
            self._value_fields,
            (view.learn_state, view.vch, view.vch_sigma, view.yaw_rate_offset, view.steering_offset),
            strict=True,
        ):
            if field is not None:
                word |= field.bits(value)
        suspects = view.suspects
        if suspects:
            for name, field in self._suspect_fields:
                if name in suspects:
                    word |= 1 << field.start
        return word

    def frame(self, body: int) -> bytes:
        """The payload: ``body`` with the next alive counter and the CRC."""
        counter = self._counter
        if counter is not None:
            body |= (self.counter & counter.mask) << counter.start
            self.counter = (self.counter + 1) & counter.mask
        data = bytearray(body.to_bytes(self.length, "little"))
        if self._has_crc:
            data[0] = e2e_crc(self.can_id & 0xFFFF, data)
        return bytes(data)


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
    """

    def __init__(self, config: Config) -> None:
        self.params = LearnerParams.from_config(config)
        self.state = LearnerState()

        def build() -> DiagEncoder | None:
            found = diag_message(config)
            return DiagEncoder(*found) if found is not None else None

        # through the DBC plan cache (io/plan.py): no cantools at start-up once it is cached
        self.encoder: DiagEncoder | None = cached("diag-encoder", config, build)
        self.enabled = self.encoder is not None
        self.can_id = self.encoder.can_id if self.encoder is not None else -1
        self.is_extended_id = self.encoder.is_extended_id if self.encoder is not None else False
        self.ident = f"{self.can_id:08X}" if self.is_extended_id else f"{self.can_id:03X}"  # candump ID text
        self.payload: bytes | None = None
        self._k = 0
        # a batch consumer (replay's block path) sets ``collect`` and drains (tick ordinal, payload)
        self.collect = False
        self._pending: list[tuple[int, bytes]] = []
        self._body: int | None = None  # the encoded view, until the next window closes
        self._since = 0
        from ..core import PLAUSIBLE_LIMITS  # (core imports this module)

        self._steer_limits = PLAUSIBLE_LIMITS["steering_wheel_angle"]
        self._yaw_limits = PLAUSIBLE_LIMITS["yaw_rate"]

    def tick(self, now: float, state: Any, fresh: dict[str, float], cvsi: Cvsi | None, held: dict[str, float]) -> None:
        """One tick: ``state`` is the core's StepState after the step (its low-passed v, δst,
        ψ̇, a_y), ``fresh`` the tick's accepted raw inputs (the rear wheel speeds), ``held``
        the latest decoded value of each input (beyond the plausibility limits too)."""
        get = fresh.get
        lo, hi = self._steer_limits
        d = held.get("steering_wheel_angle", 0.0)
        y = held.get("yaw_rate", 0.0)
        ylo, yhi = self._yaw_limits
        changed = learner_step(
            self.state,
            self.params,
            now,
            state.speed,
            state.steering_wheel_angle,
            state.yaw_rate,
            state.lateral_accel,
            get("wheel_speed_rl", math.nan),
            get("wheel_speed_rr", math.nan),
            cvsi in _UNSTABLE,
            d < lo or d > hi,
            y < ylo or y > yhi,
        )
        k = self._k
        self._k = k + 1 if k + 1 < DIAG_EVERY else 0
        enc = self.encoder
        if changed:
            self._body = None  # a window closed: the view may have changed
        if k == 0 and enc is not None:
            body = self._body
            if body is None:
                body = self._body = enc.body(diag_view(self.state))
            self.payload = enc.frame(body)
        else:
            self.payload = None
        if self.collect:
            if self.payload is not None:
                self._pending.append((self._since, self.payload))
            self._since += 1

    def drain(self) -> list[tuple[int, bytes]]:
        """The CVSI_Diag payloads since the last drain, each with its tick's ordinal since then
        (0 = the first tick after the drain); needs ``collect``."""
        got, self._pending, self._since = self._pending, [], 0
        return got

    def view(self) -> DiagView:
        return diag_view(self.state)

    def adopt(self, old: DiagOutput, *, learnt: bool) -> bool:
        """Go on from ``old`` (a SIGHUP reload, :func:`cvsi_can.reload.carry_over`): the CVSI_Diag
        alive counter and the 10 Hz phase always; the learner's state (vch², offsets, suspects)
        when ``learnt`` — the caller's judgement that the vehicle and the inputs are the same —
        and the learner's parameters are equal.  True when the learner's state was taken."""
        if self.encoder is not None and old.encoder is not None:
            self.encoder.counter = old.encoder.counter
        self._k = old._k
        if not (learnt and self.params == old.params):
            return False
        self.state = old.state  # (old is dropped: the state object changes hands)
        self._body = None
        return True
