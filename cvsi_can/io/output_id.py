"""Other senders on the monitor's own output IDs (docs/configuration.md, "The output ID").

Every frame the monitor sends — CVSI_Status (0x3E0 by default) and CVSI_Diag (0x3E1, the
output DBC's ID, io/diag.py) — must be on an ID nobody else uses on the bus.  The config
check (:func:`~cvsi_can.io.dbc.check_output_id`) catches an input DBC that defines one; this
module catches the bus that uses one anyway (a body message the DBC at hand does not list).
One :class:`OutputIdWatch` per frame sent (:func:`watches`):

* replay counts the log's frames on each output ID that are *not* the frame the monitor could
  have sent there (CVSI_Status, CVSI_Diag: wrong length, or a CRC of docs/method.md §7 that
  does not match; a daemon ``--record`` carries valid ones) and reports their number and the
  first one's timestamp, per ID;
* the daemon listens on its output IDs too: while another node sends on one it does not
  transmit *that* frame (two senders on one ID corrupt each other's frames and mislead every
  reader; the other frame goes on), says which in its status, and resumes when the other
  sender has been quiet for :meth:`OutputIdWatch.hold` seconds.

Pure bookkeeping on timestamps given by the caller: no clock, no I/O.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Any

import numpy as np

from ..crc import TABLE as _CRC_TABLE

__all__ = ["FOREIGN_HOLD_MAX", "FOREIGN_HOLD_MIN", "FOREIGN_HOLD_PERIODS", "OutputIdWatch", "watches"]

# After the last foreign frame, transmission stays off for FOREIGN_HOLD_PERIODS of that
# sender's measured period, at least FOREIGN_HOLD_MIN (a 1 Hz body message must not let the
# monitor back in between two of its frames), at most FOREIGN_HOLD_MAX.
FOREIGN_HOLD_MIN = 2.0  # s
FOREIGN_HOLD_PERIODS = 3.0
FOREIGN_HOLD_MAX = 30.0  # s
_RECENT_SENT = 8  # own payloads remembered to recognise an echo (receive_own_messages)

log = logging.getLogger("cvsi_can.daemon")


class OutputIdWatch:
    """Frames seen on one of the monitor's output IDs that this monitor did not send.

    ``message``: the frame sent there (``CVSI_Status``, ``CVSI_Diag``); ``advice``: how to move it."""

    def __init__(
        self,
        can_id: int,
        extended: bool,
        length: int,
        data_id: int,
        has_crc: bool,
        message: str = "CVSI_Status",
        advice: str = "choose a free output.can_id",
    ) -> None:
        self.message = message
        self.advice = advice
        self.can_id = can_id
        self.extended = extended
        self.length = length
        self.data_id = data_id
        self.has_crc = has_crc
        self.hold_min = FOREIGN_HOLD_MIN
        self.foreign = 0  # frames
        self.first_foreign: float | None = None  # s, on the caller's clock
        self.last_foreign: float | None = None
        self.period: float | None = None  # the latest interval between two foreign frames
        self.withheld = 0  # daemon: frames not transmitted because of them (CVSI_Status: one a tick)
        self.resumed = 0  # daemon: times transmission started again after them
        self._blocked = False
        self._sent: deque[bytes] = deque(maxlen=_RECENT_SENT)

    @classmethod
    def for_encoder(cls, encoder: Any) -> OutputIdWatch:
        """The watch of an :class:`~cvsi_can.io.dbc.Encoder`'s frame (ID, length, CRC data ID)."""
        has_crc = "CRC" in getattr(encoder, "_codecs", {})
        return cls(encoder.can_id, encoder.is_extended_id, encoder.length, encoder.data_id, has_crc)

    @classmethod
    def for_diag(cls, diag: Any) -> OutputIdWatch | None:
        """The watch of a :class:`~cvsi_can.io.diag.DiagOutput`'s CVSI_Diag frame (None: not sent).
        Its CRC data ID is the frame's CAN ID (docs/method.md §7)."""
        enc = getattr(diag, "encoder", None)
        if enc is None:
            return None
        advice = "give CVSI_Diag a free ID (a copy of the output DBC, named in output.dbc)"
        return cls(enc.can_id, enc.is_extended_id, enc.length, enc.can_id & 0xFFFF, enc._has_crc, "CVSI_Diag", advice)

    def matches(self, can_id: int, extended: bool) -> bool:
        return can_id == self.can_id and extended == self.extended

    def adopt(self, old: OutputIdWatch | None) -> OutputIdWatch:
        """Go on with ``old``'s foreign sender when it watched the same ID (a reload must not
        let the daemon back onto an ID another node still uses); returns self."""
        if old is not None and old.matches(self.can_id, self.extended):
            self.hold_min = old.hold_min
            self.foreign, self.first_foreign, self.last_foreign = old.foreign, old.first_foreign, old.last_foreign
            self.period, self.withheld, self.resumed = old.period, old.withheld, old.resumed
            self._blocked = old._blocked
            self._sent.extend(old._sent)
        return self

    @property
    def label(self) -> str:
        return f"0x{self.can_id:08X}" if self.extended else f"0x{self.can_id:03X}"

    # -- replay: is a logged frame on the output ID one of ours? ------------------------
    def is_status(self, data: bytes) -> bool:
        """``data`` could be a frame this monitor sent on this ID (length, and CRC where it has one)."""
        if len(data) != self.length:
            return False
        if not self.has_crc:
            return True
        crc = _CRC_TABLE[0xFF ^ (self.data_id & 0xFF)]
        crc = _CRC_TABLE[crc ^ (self.data_id >> 8)]
        for b in data[1:8]:
            crc = _CRC_TABLE[crc ^ b]
        return crc ^ 0xFF == data[0]

    def status_rows(self, payloads: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """:meth:`is_status` of N (N, L) uint8 payloads with their DLCs, as a bool array."""
        p = np.asarray(payloads, dtype=np.uint8)
        ok = np.asarray(lengths) == self.length
        if self.has_crc and p.shape[0]:
            if p.shape[1] < self.length:
                return np.zeros(p.shape[0], dtype=bool)
            table = np.asarray(_CRC_TABLE, dtype=np.uint8)
            crc = np.full(p.shape[0], table[0xFF ^ (self.data_id & 0xFF)], dtype=np.uint8)
            crc = table[crc ^ np.uint8(self.data_id >> 8)]
            for j in range(1, min(8, self.length)):
                crc = table[crc ^ p[:, j]]
            ok &= (crc ^ np.uint8(0xFF)) == p[:, 0]
        return ok

    # -- both: a foreign frame ---------------------------------------------------------
    def see_foreign(self, t: float, count: int = 1) -> None:
        """``count`` foreign frames, the last at ``t`` (replay gives the first one's ``t`` first)."""
        if count <= 0:
            return
        if self.first_foreign is None:
            self.first_foreign = t
        last = self.last_foreign
        if last is not None and t > last:
            self.period = t - last
        self.last_foreign = t
        self.foreign += count

    # -- daemon ------------------------------------------------------------------------
    def sent(self, payload: bytes) -> None:
        """A frame this monitor handed to the bus (to recognise its echo)."""
        self._sent.append(payload)

    def heard(self, t: float, data: bytes) -> bool:
        """A frame received on the output ID; True when it is foreign (not our own echo).

        Our own frame comes back (``receive_own_messages``) with a payload we just sent.
        python-can's ``is_rx`` is no help: SocketCAN clears it for every frame sent from the
        same host, so another process's frames on a vcan would pass as ours."""
        if data in self._sent:
            return False
        self.see_foreign(t)
        return True

    def hold(self) -> float:
        """Seconds of quiet after the last foreign frame before transmitting again."""
        by_period = FOREIGN_HOLD_PERIODS * self.period if self.period is not None else 0.0
        return min(FOREIGN_HOLD_MAX, max(self.hold_min, by_period))

    def blocking(self, now: float) -> bool:
        """Another node sent on the output ID within :meth:`hold` of ``now``: do not transmit."""
        last = self.last_foreign
        return last is not None and now - last < self.hold()

    def allow(self, now: float) -> bool:
        """The daemon may transmit at ``now``; counts withheld ticks and logs each stop and resume."""
        if self.blocking(now):
            if not self._blocked:
                self._blocked = True
                log.error("%s: not transmitting %s while it sends", self.describe(now), self.message)
            self.withheld += 1
            return False
        if self._blocked:
            self._blocked = False
            self.resumed += 1
            log.warning(
                "no other sender on the output ID %s for %.1f s: transmitting %s again",
                self.label,
                self.hold(),
                self.message,
            )
        return True

    def describe(self, now: float | None = None) -> str:
        """One line about the foreign frames seen ('' when none)."""
        if not self.foreign or self.first_foreign is None:
            return ""
        text = f"{self.foreign} frames on the output ID {self.label} ({self.message}) from another sender"
        text += f" (first at {self.first_foreign:.6f}"
        if now is not None and self.last_foreign is not None:
            text += f", last {now - self.last_foreign:.1f} s ago"
        return f"{text}): {self.advice}"


def watches(core: Any) -> list[OutputIdWatch]:
    """One watch per frame a :class:`~cvsi_can.core.MonitorCore` sends: CVSI_Status, then
    CVSI_Diag when its output DBC has it."""
    found = [OutputIdWatch.for_encoder(core.encoder)]
    diag = OutputIdWatch.for_diag(core.diag)
    if diag is not None:
        found.append(diag)
    return found
