"""CVSI_Status read back: the one reader of the product's own output (monitor and bench).

:class:`StatusDecoder` decodes a daemon's frames through the output DBC (cantools), checking
length, CRC (docs/method.md §7) and the alive counter; :func:`core_status` gives the same
:class:`StatusView` of a tick computed in this process, saturated as on the bus.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from ..config import Config
from ..crc import e2e_crc
from ..params import STATUS_BIT_SUFFIX, group_of
from ..types import INPUT_GROUPS, Cvsi, EstimatorKind, Evidence, TickOutput
from .dbc import Encoder, load_dbc

__all__ = ["StatusDecoder", "StatusView", "core_status"]


@dataclass(frozen=True)
class StatusView:
    """The indicator: a daemon's decoded CVSI_Status, or this process's core output."""

    source: str  # "daemon" or "core"
    valid: bool
    cvsi: Cvsi | None
    vch: float | None  # m/s, sign(vch²)·√|vch²|; None = SNA / undefined
    speed: float | None  # m/s
    estimator: EstimatorKind
    stale: frozenset[str]
    implausible: frozenset[str]
    transient: bool
    low_excitation: bool
    age: float  # s since this status
    counter: int | None = None
    sideslip_rate: float | None = None  # rad/s, the kinematic β̇ = a_y/v − ψ̇; None = SNA / not sent
    kinematic_evidence: bool = False  # the kinematic sideslip rate confirms a divergence

    @property
    def class_name(self) -> str:
        if not self.valid or self.cvsi is None:
            return "n/a (not available)"
        return f"{int(self.cvsi)} {self.cvsi.label}"

    @property
    def class_text(self) -> str:
        return self.class_name + ("  UNSTABLE" if self.valid and self.cvsi is not None and self.cvsi.unstable else "")


class StatusDecoder:
    """CVSI_Status frames of the profile's output message, via cantools: the one reader of the
    product's own output (monitor and bench).  A frame of the wrong length, with a bad CRC or an
    undecodable payload is dropped (``decode`` gives None) and counted in ``faults``; a counter
    that does not advance by one (modulo the DBC's Counter length) is counted and the frame kept."""

    def __init__(self, config: Config) -> None:
        out = config.output
        db = load_dbc(out.dbc, key="output.dbc")
        self.message = db.get_message_by_name(out.message)
        self.can_id = out.can_id if out.can_id >= 0 else int(self.message.frame_id)
        self.data_id = out.data_id if out.data_id >= 0 else self.can_id & 0xFFFF
        self.signals = {s.name: s for s in self.message.signals}
        self.has_crc = "CRC" in self.signals
        counter = self.signals.get("Counter")
        self.counter_modulo = 1 << int(counter.length) if counter is not None else 16
        self.last_counter: int | None = None
        self.faults: collections.Counter[str] = collections.Counter()

    @property
    def crc_errors(self) -> int:
        return self.faults["status crc"]

    @property
    def counter_errors(self) -> int:
        return self.faults["status counter"]

    def _sna(self, name: str, raw: int) -> bool:
        s = self.signals.get(name)
        if s is None or not s.choices:
            return False
        return any(str(v) == "SNA" and int(k) == raw for k, v in s.choices.items())

    def _phys(self, name: str, raw: dict[str, int]) -> float | None:
        s = self.signals.get(name)
        if s is None or name not in raw or self._sna(name, raw[name]):
            return None
        return float(raw[name] * s.scale + s.offset)

    def decode(self, data: bytes) -> StatusView | None:
        if len(data) != self.message.length:
            self.faults["status dlc"] += 1
            return None
        if self.has_crc and data[0] != e2e_crc(self.data_id, data):
            self.faults["status crc"] += 1
            return None
        try:
            raw = self.message.decode(bytes(data), decode_choices=False, scaling=False)
        except Exception:  # cantools raises several types on a malformed payload
            self.faults["status decode"] += 1
            return None
        raw = {k: int(v) for k, v in raw.items()}
        counter = raw.get("Counter")
        if counter is not None:
            if self.last_counter is not None and (counter - self.last_counter) % self.counter_modulo != 1:
                self.faults["status counter"] += 1
            self.last_counter = counter
        valid = bool(raw.get("Valid", 0))
        cvsi: Cvsi | None = None
        if valid:
            value = self._phys("CVSI", raw)
            try:
                cvsi = Cvsi(round(value)) if value is not None else None
            except ValueError:
                cvsi = None
            if cvsi is None:
                self.faults["status class out of range"] += 1
                valid = False
        est = raw.get("Estimator", 0)
        stale = frozenset(g for g in INPUT_GROUPS if raw.get(f"Stale{STATUS_BIT_SUFFIX[g]}", 0))
        implausible = frozenset(g for g in INPUT_GROUPS if raw.get(f"Implausible{STATUS_BIT_SUFFIX[g]}", 0))
        return StatusView(
            source="daemon",
            valid=valid,
            cvsi=cvsi,
            vch=self._phys("CharVelocity", raw),
            speed=self._phys("VehicleSpeed", raw),
            estimator=EstimatorKind(est) if est in (0, 1, 2) else EstimatorKind.NONE,
            stale=stale,
            implausible=implausible,
            transient=bool(raw.get("Transient", 0)),
            low_excitation=bool(raw.get("LowExcitation", 0)),
            age=0.0,
            counter=counter,
            sideslip_rate=self._phys("SideslipRate", raw),
            kinematic_evidence=bool(raw.get("KinematicEvidence", 0)),
        )


def core_status(out: TickOutput, age: float) -> StatusView:
    """The indicator of this process's own core tick, as a StatusView (the daemon's, decoded, in ``core`` mode)."""
    # saturated as on the bus, so neutral steer (vch² = ±inf) reads ±300 m/s in both modes
    vch = Encoder.char_velocity(out.vch2)
    return StatusView(
        source="core",
        valid=out.valid,
        cvsi=out.cvsi if out.valid else None,
        vch=vch,
        speed=out.speed if math.isfinite(out.speed) else None,
        estimator=out.estimator,
        stale=frozenset(group_of(q) for q in out.stale),
        implausible=frozenset(group_of(q) for q in out.implausible),
        transient=out.transient,
        low_excitation=out.low_excitation,
        age=age,
        sideslip_rate=out.sideslip_rate if math.isfinite(out.sideslip_rate) else None,
        kinematic_evidence=out.evidence in (Evidence.CONFIRMS, Evidence.STRONG),
    )
