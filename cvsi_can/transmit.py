"""The daemon's transmissions: CVSI_Status and CVSI_Diag handed to the bus, never blocking a tick.

A send waits at most :data:`SEND_TIMEOUT`; a full TX queue drops the frame and counts it; any
other error marks the bus down through :class:`~cvsi_can.supervisor.BusSupervisor` (which
reopens it), so the loop keeps its tick rate whatever the bus does.
"""

from __future__ import annotations

import errno
import logging
from typing import TYPE_CHECKING

import can

from .supervisor import BusSupervisor, RateLimitedLog

if TYPE_CHECKING:
    from .io.dbc import Encoder
    from .io.diag import DiagOutput
    from .io.output_id import OutputIdWatch

__all__ = ["SEND_TIMEOUT", "Transmitter"]

SEND_TIMEOUT = 0.001  # s: a full TX queue must cost the loop at most this, never a blocked tick


class Transmitter:
    """Sends on the supervisor's bus and counts: ``sent``/``dropped`` (CVSI_Status), ``diag_sent``/``diag_dropped``."""

    def __init__(self, link: BusSupervisor, rate_limited: RateLimitedLog) -> None:
        self.link = link
        self._rl = rate_limited
        self.sent = 0
        self.dropped = 0
        self.diag_sent = 0  # CVSI_Diag frames (io/diag.py), best effort: a full queue drops one
        self.diag_dropped = 0

    def send(self, payload: bytes, encoder: Encoder, watch: OutputIdWatch) -> None:
        """CVSI_Status: a full TX queue drops the frame (counted, rate-limited warning); any other
        error marks the bus down (the supervisor reopens it)."""
        bus = self.link.bus
        if bus is None:
            self.dropped += 1
            return
        msg = can.Message(
            arbitration_id=encoder.can_id,
            is_extended_id=encoder.is_extended_id,
            data=payload,
        )
        try:
            bus.send(msg, timeout=SEND_TIMEOUT)
        except (can.CanOperationError, can.CanTimeoutError, OSError) as exc:
            code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
            if (
                code in (errno.ENOBUFS, errno.EAGAIN)
                or "buffer full" in str(exc).lower()
                or isinstance(exc, can.CanTimeoutError | TimeoutError)
            ):
                self.dropped += 1
                self._rl("tx-full", logging.WARNING, "TX queue full, CVSI_Status dropped (%d so far)", self.dropped)
                return
            self.dropped += 1
            self.link.fault("send", exc)
            return
        except can.CanError as exc:
            self.dropped += 1
            self.link.fault("send", exc)
            return
        self.sent += 1
        watch.sent(payload)

    def send_diag(self, payload: bytes, diag: DiagOutput) -> None:
        """CVSI_Diag (every 10th tick): best effort — dropped and counted when the bus cannot
        take it; the bus faults are CVSI_Status's to detect, one tick later at most."""
        bus = self.link.bus
        if bus is None:
            self.diag_dropped += 1
            return
        try:
            bus.send(
                can.Message(arbitration_id=diag.can_id, is_extended_id=diag.is_extended_id, data=payload),
                timeout=SEND_TIMEOUT,
            )
        except (can.CanError, OSError):
            self.diag_dropped += 1
            return
        self.diag_sent += 1
