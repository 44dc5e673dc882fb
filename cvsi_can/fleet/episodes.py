"""The ticks of a replayed log as columns, and the ``events`` row of an episode.

What an episode is (unstable, stale, implausible runs; the most severe class; the start-up
rule) is :mod:`cvsi_can.events`, the same definition the bench reports alarms by; the task
feeds each tick to a :class:`TickLog` and to an :class:`~cvsi_can.events.EpisodeBuilder`,
and :func:`episode_row` summarises an episode's ticks into the ``events`` columns
(docs/fleet.md): mean speed, signed peaks, median vch², the evidence in words.

Pure: a :class:`TickLog` and an episode in, a row out.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

from ..events import Episode
from ..types import Cvsi, TickOutput

# severity order of the unstable classes (most severe first), to list an episode's classes
_SEVERITY = {int(Cvsi.BREAK_AWAY): 0, int(Cvsi.STRAIGHT_UNSTABLE): 1, int(Cvsi.HIGH_OVERSTEER): 2}
_LABEL = {int(c): c.label for c in Cvsi}


@dataclass
class TickLog:
    """The per-tick values of one replay, as columns (what ``on_tick`` was given)."""

    time_us: list[int] = field(default_factory=list)  # log clock
    valid: list[bool] = field(default_factory=list)
    cvsi: list[int | None] = field(default_factory=list)  # None when not valid
    vch2: list[float] = field(default_factory=list)  # NaN when undefined
    q: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    steering_wheel_angle: list[float] = field(default_factory=list)
    yaw_rate: list[float] = field(default_factory=list)
    lateral_accel: list[float] = field(default_factory=list)
    stale: list[frozenset[str]] = field(default_factory=list)
    implausible: list[frozenset[str]] = field(default_factory=list)
    sideslip_rate: list[float] = field(default_factory=list)  # NaN when unavailable
    evidence: list[int] = field(default_factory=list)  # types.Evidence

    def __len__(self) -> int:
        return len(self.time_us)

    def add(self, log_us: int, out: TickOutput, payload: bytes) -> None:
        """``on_tick`` callback of :func:`cvsi_can.replay.replay_file`."""
        # the replay CSV's rule: a tick holds a class when valid and a class was given
        valid = bool(out.valid) and out.cvsi is not None
        self.time_us.append(log_us)
        self.valid.append(valid)
        self.cvsi.append(int(out.cvsi) if valid and out.cvsi is not None else None)
        self.vch2.append(_f(out.vch2))
        self.q.append(_f(out.q))
        self.speed.append(_f(out.speed))
        self.steering_wheel_angle.append(_f(out.steering_wheel_angle))
        self.yaw_rate.append(_f(out.yaw_rate))
        self.lateral_accel.append(_f(out.lateral_accel))
        self.stale.append(out.stale)
        self.implausible.append(out.implausible)
        self.sideslip_rate.append(_f(out.sideslip_rate))
        self.evidence.append(int(out.evidence))


def _f(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _peak(values: list[float]) -> float | None:
    """The value of largest magnitude (signed); None when none is finite."""
    best: float | None = None
    for v in values:
        if math.isfinite(v) and (best is None or abs(v) > abs(best)):
            best = v
    return best


def _evidence(ticks: TickLog, ep: Episode) -> str:
    """What the episode rests on, in words: its classes with tick counts and the range of q;
    or the inputs concerned."""
    a, b = ep.first, ep.last + 1
    if ep.kind != "unstable":
        return f"{ep.kind}: {', '.join(ep.inputs)} for {ep.ticks} ticks"
    classes = [c for c in ticks.cvsi[a:b] if c is not None]
    counts = sorted({c: classes.count(c) for c in set(classes)}.items(), key=lambda kv: _SEVERITY[kv[0]])
    text = ", ".join(f"class {c} {_LABEL[c]} ×{n}" for c, n in counts)
    qs = [q for q in ticks.q[a:b] if math.isfinite(q)]
    if qs:
        text += f"; q from {max(qs):.3g} to {min(qs):.3g}"
    return text


def episode_row(ticks: TickLog, ep: Episode, rate: float) -> dict[str, object]:
    """The ``events`` columns of one episode (without log_hash/seq); ``ticks`` the ticks it was
    found in (``ep.first`` indexes them)."""
    a, b = ep.first, ep.last + 1
    speeds = [v for v in ticks.speed[a:b] if math.isfinite(v)]
    vch2 = [v for v in ticks.vch2[a:b] if math.isfinite(v)]
    return {
        "kind": ep.kind,
        "start": ticks.time_us[ep.first],
        "end": ticks.time_us[ep.last],
        "duration_s": (b - a) / rate,
        "ticks": b - a,
        "cvsi": int(ep.cvsi) if ep.cvsi is not None else None,
        "speed": statistics.fmean(speeds) if speeds else None,
        "steering_wheel_angle": _peak(ticks.steering_wheel_angle[a:b]),
        "yaw_rate": _peak(ticks.yaw_rate[a:b]),
        "lateral_accel": _peak(ticks.lateral_accel[a:b]),
        "vch2": statistics.median(vch2) if vch2 else None,
        "inputs": ",".join(ep.inputs) if ep.inputs else None,
        "evidence": _evidence(ticks, ep),
    }
