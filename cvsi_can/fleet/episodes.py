"""Episodes of a replayed log: runs of ticks that are unstable, stale or implausible.

The ``events`` dataset has one row per episode (docs/fleet.md):

* **unstable** — a maximal run of ticks whose class is one the indicator calls not stable
  (:attr:`Cvsi.unstable`: −1 µ-split, 4 high oversteer, 5 break-away; paper Table 2).  Its
  class is the most severe one in the run: 5, then −1, then 4.  These are the alarms.
* **stale** — a maximal run of ticks on which some input was stale (the monitor saw no
  fresh sample in time); its inputs are the union over the run.  The run at the very start
  of a log, before every input has had time to arrive, is start-up and not an episode when
  it lasts at most one second.
* **implausible** — likewise for inputs the core's plausibility checks refused.

Pure: a :class:`TickLog` (filled tick by tick from the replay) in, episodes out.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

from ..types import Cvsi, TickOutput

# severity order of the unstable classes (most severe first)
_SEVERITY = {int(Cvsi.BREAK_AWAY): 0, int(Cvsi.STRAIGHT_UNSTABLE): 1, int(Cvsi.HIGH_OVERSTEER): 2}
_LABEL = {int(c): c.label for c in Cvsi}
STARTUP_S = 1.0  # a stale run from the first tick up to this long is start-up, not an episode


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


@dataclass(frozen=True)
class Episode:
    kind: str  # unstable | stale | implausible
    first: int  # tick index
    last: int  # inclusive
    cvsi: int | None
    inputs: tuple[str, ...]
    evidence: str


def _runs(flags: list[bool]) -> list[tuple[int, int]]:
    runs = []
    start = -1
    for i, f in enumerate(flags):
        if f and start < 0:
            start = i
        elif not f and start >= 0:
            runs.append((start, i - 1))
            start = -1
    if start >= 0:
        runs.append((start, len(flags) - 1))
    return runs


def find_episodes(ticks: TickLog, rate: float) -> list[Episode]:
    """Every unstable, stale and implausible episode of ``ticks``, in time order."""
    eps: list[Episode] = []
    unstable = [c is not None and c in _SEVERITY for c in ticks.cvsi]
    for a, b in _runs(unstable):
        classes = [c for c in ticks.cvsi[a : b + 1] if c is not None]
        worst = min(classes, key=_SEVERITY.__getitem__)
        counts = sorted({c: classes.count(c) for c in set(classes)}.items(), key=lambda kv: _SEVERITY[kv[0]])
        qs = [q for q in ticks.q[a : b + 1] if math.isfinite(q)]
        ev = ", ".join(f"class {c} {_LABEL[c]} ×{n}" for c, n in counts)
        if qs:
            ev += f"; q from {max(qs):.3g} to {min(qs):.3g}"
        eps.append(Episode("unstable", a, b, worst, (), ev))
    for kind, sets in (("stale", ticks.stale), ("implausible", ticks.implausible)):
        for a, b in _runs([bool(s) for s in sets]):
            if kind == "stale" and a == 0 and (b + 1) <= STARTUP_S * rate:
                continue
            inputs = tuple(sorted(set().union(*sets[a : b + 1])))
            eps.append(Episode(kind, a, b, None, inputs, f"{kind}: {', '.join(inputs)} for {b - a + 1} ticks"))
    eps.sort(key=lambda e: (e.first, e.kind))
    return eps


def _peak(values: list[float]) -> float | None:
    """The value of largest magnitude (signed); None when none is finite."""
    best: float | None = None
    for v in values:
        if math.isfinite(v) and (best is None or abs(v) > abs(best)):
            best = v
    return best


def episode_row(ticks: TickLog, ep: Episode, rate: float) -> dict[str, object]:
    """The ``events`` columns of one episode (without log_hash/seq)."""
    a, b = ep.first, ep.last + 1
    speeds = [v for v in ticks.speed[a:b] if math.isfinite(v)]
    vch2 = [v for v in ticks.vch2[a:b] if math.isfinite(v)]
    return {
        "kind": ep.kind,
        "start": ticks.time_us[ep.first],
        "end": ticks.time_us[ep.last],
        "duration_s": (b - a) / rate,
        "ticks": b - a,
        "cvsi": ep.cvsi,
        "speed": statistics.fmean(speeds) if speeds else None,
        "steering_wheel_angle": _peak(ticks.steering_wheel_angle[a:b]),
        "yaw_rate": _peak(ticks.yaw_rate[a:b]),
        "lateral_accel": _peak(ticks.lateral_accel[a:b]),
        "vch2": statistics.median(vch2) if vch2 else None,
        "inputs": ",".join(ep.inputs) if ep.inputs else None,
        "evidence": ep.evidence,
    }
