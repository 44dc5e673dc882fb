"""The monitor's screen: plain text (``--once``, captures) and rich (the live view, ``[monitor]`` extra).

Pure functions of a :class:`~cvsi_can.monitor.Snapshot`: no bus, no clock.  rich is imported
only when :func:`render_rich` is called.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .io.status import StatusView
    from .monitor import Snapshot

__all__ = ["MissingDependencyError", "diag_lines", "render_rich", "render_text"]


class MissingDependencyError(ImportError):
    """The ``[monitor]`` extra (rich) is not installed."""


def _status_lines(s: StatusView | None, mode: str, can_id: int) -> list[str]:
    if s is None:
        if mode == "watch":
            return [f"CVSI (daemon): no CVSI_Status frames (ID 0x{can_id:X}) seen -- is `cvsi-can run` up? "
                    "(or use --core)"]
        return ["CVSI (core): no tick yet (waiting for input frames)"]
    vch = "n/a" if s.vch is None else f"{s.vch:+.1f} m/s"
    v = "n/a" if s.speed is None else f"{s.speed:.1f} m/s ({s.speed * 3.6:.0f} km/h)"
    est = s.estimator.name.lower()
    head = f"CVSI ({s.source}): {s.class_text}"
    lines = [
        head,
        f"  vch {vch}   v {v}   estimator {est}   age {s.age:.3f} s"
        + ("" if s.counter is None else f"   counter {s.counter}"),
        "  stale: " + (", ".join(sorted(s.stale)) or "-")
        + "   implausible: " + (", ".join(sorted(s.implausible)) or "-")
        + f"   transient {int(s.transient)}   low excitation {int(s.low_excitation)}",
    ]
    return lines


_LEARN_STATE = {0: "no cornering yet", 1: "learning", 2: "converged", 3: "PROFILE SUSPECT"}


def diag_lines(snap: Snapshot) -> list[str]:
    """The online learner's lines (CVSI_Diag; docs/online-learning.md), engineer units."""
    d = snap.diag
    if d is None:
        return []
    src = "daemon" if snap.mode == "watch" else "core"
    vch = "n/a" if d.vch is None else f"{d.vch:+.1f} m/s" + ("" if d.vch_sigma is None else f" ± {d.vch_sigma:.1f}")
    yaw = "n/a" if d.yaw_rate_offset is None else f"{math.degrees(d.yaw_rate_offset):+.2f} deg/s"
    steer = "n/a" if d.steering_offset is None else f"{math.degrees(d.steering_offset):+.2f} deg"
    suspects = ", ".join(s.replace("_", " ") for s in d.suspects) or "-"
    return [
        f"learnt ({src}): vch {vch} ({_LEARN_STATE.get(d.learn_state, str(d.learn_state))})"
        f"   yaw-rate offset {yaw}   steering offset {steer}",
        f"  profile suspects: {suspects}",
    ]


def render_text(snap: Snapshot, status_can_id: int = 0x3E0) -> str:
    """Plain-text screen (no colours): for ``--once``, logs and the README capture."""
    lines = [
        f"cvsi-can monitor -- {snap.bus or 'bus'} -- profile {snap.profile} -- mode {snap.mode} "
        f"-- {snap.elapsed:.1f} s",
        *_status_lines(snap.status, snap.mode, status_can_id),
    ]
    if snap.other is not None:
        lines += [f"  (also on the bus) daemon: {snap.other.class_text}, age {snap.other.age:.3f} s"]
    if snap.status is not None and snap.status.source == "daemon":
        lines.append(f"  CVSI_Status rate {snap.status_rate:.1f} Hz")
    lines += diag_lines(snap)
    lines.append("")
    lines.append(f"{'input':<22}{'message':<20}{'value':>14}{'rate':>10}{'age':>10}  state")
    for i in snap.inputs:
        age = "-" if i.age is None else f"{i.age:.3f} s"
        lines.append(
            f"{i.quantity:<22}{i.message[:19]:<20}{i.display:>14}{i.rate:>7.1f} Hz{age:>10}  {i.state}"
            f" (timeout {i.timeout * 1000:.0f} ms)"
        )
    lines.append("")
    classes = ", ".join(f"{k}: {n}" for k, n in snap.classes.items()) or "-"
    lines.append(f"classes seen ({'ticks' if snap.mode == 'core' else 'frames'}): {classes}")
    lines.append("faults: " + ", ".join(f"{k} {n}" for k, n in snap.faults.items()))
    return "\n".join(lines) + "\n"


def _require_rich() -> None:
    try:
        import rich.console  # noqa: F401
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise MissingDependencyError(
            "the live view needs rich: pip install 'cvsi-can[monitor]' (or use --once / --plain)"
        ) from exc


def render_rich(snap: Snapshot, status_can_id: int = 0x3E0) -> Any:
    """A rich renderable of the screen (needs the ``[monitor]`` extra)."""
    _require_rich()
    from rich.console import Group
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text

    s = snap.status
    head = Text()
    if s is None:
        head.append(_status_lines(None, snap.mode, status_can_id)[0], style="yellow")
    else:
        style = "bold white on red" if s.valid and s.cvsi is not None and s.cvsi.unstable else (
            "bold green" if s.valid else "bold yellow")
        head.append(f"CVSI ({s.source}) ", style="bold")
        head.append(f" {s.class_text} ", style=style)
        for line in _status_lines(s, snap.mode, status_can_id)[1:]:
            head.append("\n" + line)
        if s.source == "daemon":
            head.append(f"\n  CVSI_Status rate {snap.status_rate:.1f} Hz")
    if snap.other is not None:
        head.append(f"\n  (also on the bus) daemon: {snap.other.class_text}, age {snap.other.age:.3f} s")
    for row, line in enumerate(diag_lines(snap)):
        suspect = snap.diag is not None and bool(snap.diag.suspects) and row == 1
        head.append("\n" + line, style="bold red" if suspect else "")
    table = Table(expand=False, show_edge=False, pad_edge=False)
    for col, justify in (("input", "left"), ("message", "left"), ("value", "right"), ("rate", "right"),
                         ("age", "right"), ("state", "left")):
        table.add_column(col, justify=justify)  # type: ignore[arg-type]
    for i in snap.inputs:
        state_style = {"fresh": "green", "STALE": "bold red", "never": "yellow"}[i.state]
        table.add_row(i.quantity, i.message, i.display, f"{i.rate:.1f} Hz",
                      "-" if i.age is None else f"{i.age:.3f} s", Text(i.state, style=state_style))
    classes = ", ".join(f"{k}: {n}" for k, n in snap.classes.items()) or "-"
    faults = Text()
    for k, n in snap.faults.items():
        faults.append(f"{k} {n}  ", style="red" if n and k not in ("unknown IDs",) else "")
    body = Group(head, Text(""), table, Text(""), Text(f"classes seen: {classes}"), Text("faults: ") + faults)
    return Panel(body, title=f"cvsi-can monitor — {snap.bus} — profile {snap.profile} — mode {snap.mode}",
                 subtitle=f"{snap.elapsed:.1f} s")
