"""What the daemon tells its operator: the status snapshot, the start-up lines, the suspect warnings.

:class:`DaemonStatus` is one snapshot of a running :class:`~cvsi_can.daemon.Daemon`
(``Daemon.status``); its :meth:`~DaemonStatus.summary` is the periodic status line and
systemd's ``STATUS=``.  :func:`describe` is what the monitor listens to and sends, as logged at
start.  These only read the daemon; the loop (``daemon.py``) decides when they are said.
The log is the daemon's own (``cvsi_can.daemon``), as operators filter it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .io.diag import DIAG_EVERY
from .learner import suspect_names
from .params import group_of
from .supervisor import channel_name
from .types import INPUT_GROUPS

if TYPE_CHECKING:
    from .daemon import Daemon

__all__ = ["DaemonStatus", "describe", "log_suspects", "snapshot"]

log = logging.getLogger("cvsi_can.daemon")


@dataclass(frozen=True)
class DaemonStatus:
    """A snapshot of the running monitor (``Daemon.status``); ``summary()`` is systemd's STATUS=."""

    state: str  # starting | running | bus down | stopping | stopped
    bus_state: str  # up | down | error-warning | error-passive | bus-off
    valid: bool
    cvsi: str  # class label, or "n/a"
    stale: frozenset[str]
    implausible: frozenset[str]
    ticks: int
    missed_ticks: int
    frames: int
    error_frames: int
    bus_errors: int
    tx_sent: int
    tx_dropped: int
    reconnects: int
    reloads: int
    reload_failures: int
    rate: float
    core_stats: dict[str, Any] = field(default_factory=dict)
    record: str = ""  # "" (not recording), "recording PATH", or why recording stopped
    reloading: bool = False
    output_id: str = ""  # another sender on the output ID (io/output_id.py): why nothing is sent
    quality: str = ""  # inputs whose quality signal says "not usable", with its raw value
    cycles: str = ""  # measured vs DBC cycle time per needed message (Decoder.cycle_times)
    suspects: tuple[str, ...] = ()  # the online learner's profile-suspect bits (docs/online-learning.md)

    @property
    def inputs(self) -> dict[str, str]:
        """Health per input group (the four wheel speeds are one): ok, stale or implausible."""
        stale = {group_of(q) for q in self.stale}
        implausible = {group_of(q) for q in self.implausible}
        return {g: ("stale" if g in stale else "implausible" if g in implausible else "ok") for g in INPUT_GROUPS}

    def summary(self) -> str:
        bad = [f"{g} {h}" for g, h in self.inputs.items() if h != "ok"]
        return (
            f"{self.state}; CVSI {self.cvsi if self.valid else 'n/a'}; inputs {', '.join(bad) if bad else 'ok'}; "
            f"bus {self.bus_state}; ticks {self.ticks} (missed {self.missed_ticks}); frames {self.frames}; "
            f"rejected {self.core_stats.get('rejections', 0)}; "
            f"errors {self.error_frames} frames/{self.bus_errors} bus; "
            f"reconnects {self.reconnects}; tx dropped {self.tx_dropped}"
            + ("; reload in progress" if self.reloading else "")
            + (f"; {self.record}" if self.record else "")
            + (f"; {self.output_id}" if self.output_id else "")
            + (f"; quality {self.quality}" if self.quality else "")
            + (f"; cycle {self.cycles}" if self.cycles else "")
            + (f"; PROFILE SUSPECT {', '.join(self.suspects)}" if self.suspects else "")
        )


def snapshot(d: Daemon) -> DaemonStatus:
    """The daemon's :class:`DaemonStatus` now (``Daemon.status``)."""
    out = d.last_output
    return DaemonStatus(
        state=d.state,
        bus_state=d.bus_state,
        valid=bool(out and out.valid),
        cvsi=out.cvsi.label if out is not None and out.cvsi is not None else "n/a",
        stale=out.stale if out is not None else frozenset(INPUT_GROUPS),
        implausible=out.implausible if out is not None else frozenset(),
        ticks=d.ticks,
        missed_ticks=d.missed_ticks,
        frames=d.frames,
        error_frames=d.link.error_frames,
        bus_errors=d.link.errors,
        tx_sent=d.tx_sent,
        tx_dropped=d.tx_dropped,
        reconnects=d.reconnects,
        reloads=d.reloads,
        reload_failures=d.reload_failures,
        rate=d.rate,
        core_stats=_core_stats(d),
        record=_record_state(d),
        reloading=d.reloader.pending is not None,
        output_id=_output_id_state(d),
        quality=", ".join(
            f"{q} ({d.config.signals.sources[q].quality.signal}={raw})"
            for q, raw in sorted(d.core.decoder.quality_bad.items())
            if q in d.config.signals.sources
        ),
        cycles=", ".join(c.describe() for c in d.core.decoder.cycle_times()),
        suspects=tuple(suspect_names(d.core.diag.state.suspects)),
    )


def _output_id_state(d: Daemon) -> str:
    """Per output frame with another sender on its ID: NOT SENDING it (now), or sending again."""
    parts = []
    for w in d.watches:
        if w.blocking(d._now):
            unit = "ticks" if w.message == "CVSI_Status" else "frames"
            parts.append(f"NOT SENDING {w.message} ({w.withheld} {unit} withheld): {w.describe(d._now)}")
        elif w.foreign:
            parts.append(f"sending {w.message} again; earlier {w.describe(d._now)}")
    return "; ".join(parts)


def _record_state(d: Daemon) -> str:
    if d.record_error:
        return f"recording stopped: {d.record_error}"
    rec = d.recorder
    return f"recording {rec.path}" if rec is not None else ""


def _core_stats(d: Daemon) -> dict[str, Any]:
    # read from other threads (bench, monitor) while the loop updates the counters
    for _ in range(3):
        try:
            return dict(d.core.stats)
        except RuntimeError:  # "dictionary changed size during iteration"
            continue
    return {}


def describe(d: Daemon) -> list[str]:
    """What the monitor listens to and what it sends, as the start-up log lines say it."""
    bus = d.link.bus
    where = d.link.channel or d.config.bus.channel or channel_name(bus) or (bus.channel_info if bus is not None else "")
    iface = d.link.interface or d.config.bus.interface or (type(bus).__name__ if bus is not None else "")
    ids = ", ".join(
        f"0x{f['can_id']:08X}" if f.get("extended") else f"0x{f['can_id']:03X}"
        for f in d.core.decoder.can_filters()  # the inputs (_filters adds the output ID: other senders)
    )
    messages = sorted({src.message for src in d.config.signals.sources.values()})
    enc = d.core.encoder
    out_id = f"0x{enc.can_id:08X}" if enc.is_extended_id else f"0x{enc.can_id:03X}"
    lines = [
        f"listening on {iface or 'python-can default'} {where or '(python-can default channel)'}"
        f" for {ids} ({', '.join(messages)}); profile {d.config.profile}"
        f" ({', '.join(d.config.files) or 'defaults'})",
        f"sending CVSI_Status {out_id} every {1000.0 / d.rate:g} ms ({d.rate:g} Hz)"
        if d.config.output.enabled
        else f"not sending (output.enabled = false); ticking at {d.rate:g} Hz",
    ]
    diag = d.core.diag
    if d.config.output.enabled:
        every = 1000.0 * DIAG_EVERY / d.rate
        lines.append(
            f"sending CVSI_Diag 0x{diag.can_id:03X} every {every:g} ms (learnt vch, offsets, profile suspects)"
            if diag.enabled
            else f"not sending CVSI_Diag: {d.config.output.dbc} has no such message (learning all the same)"
        )
    rec = d.recorder
    if rec is not None:
        kept = f" ({rec.kept} exists and is kept)" if rec.kept is not None else ""
        lines.append(f"recording to {rec.path}{kept}")
    if d._status_interval > 0:
        lines.append(f"a status line every {d._status_interval:g} s; SIGHUP reloads the config")
    return lines


def log_suspects(before: int, bits: int) -> None:
    """A profile-suspect bit that rose is a WARNING naming it; one that cleared, INFO."""
    raised = suspect_names(bits & ~before)
    cleared = suspect_names(before & ~bits)
    if raised:
        log.warning(
            "profile suspect: %s (the inputs disagree as a wrong sign, unit or wheel order would make them;"
            " docs/online-learning.md, `cvsi-can calibrate` on a recording names the fix)",
            ", ".join(raised),
        )
    if cleared:
        log.info("profile suspect cleared: %s", ", ".join(cleared))
