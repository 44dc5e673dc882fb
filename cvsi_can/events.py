"""Episodes of unstable output: what a replay, a bench run or the fleet reports per alarm.

An *episode* is a maximal run of consecutive ticks whose reported class is unstable
(:attr:`~cvsi_can.types.Cvsi.unstable`: −1 µ-split, 4 high oversteer, 5 break-away).  Its
``cvsi`` is the most severe class of the run (5, then −1, then 4); ``classes`` every class it
went through in order of first appearance.  Speed, steering wheel angle and yaw rate are
taken at the first tick (the situation the alarm was raised in); ``max_sideslip_rate`` is the
largest |β̇| of the kinematic indicator within the run (NaN when it was unavailable
throughout), ``evidence`` the strongest kinematic evidence seen (see
:class:`~cvsi_can.types.Evidence`: STRONG > CONFIRMS > NONE > UNAVAILABLE; CONTRADICTED
is never seen with an unstable class).

Pure: :class:`EpisodeBuilder` is fed one :class:`~cvsi_can.types.TickOutput` at a time
(streaming, for replay's ``on_tick`` or the daemon) and :func:`episodes` does it for a list.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from .types import Cvsi, Evidence, TickOutput

__all__ = ["Episode", "EpisodeBuilder", "episodes"]

# severity of the unstable classes, most severe first
_SEVERITY = {Cvsi.BREAK_AWAY: 0, Cvsi.STRAIGHT_UNSTABLE: 1, Cvsi.HIGH_OVERSTEER: 2}
# strength of the kinematic evidence an alarm rested on
_STRENGTH = {
    Evidence.UNAVAILABLE: 0,
    Evidence.CONTRADICTED: 0,
    Evidence.NONE: 1,
    Evidence.CONFIRMS: 2,
    Evidence.STRONG: 3,
}


@dataclass(frozen=True)
class Episode:
    """One run of unstable ticks (times on the tick clock, s; SI values)."""

    start: float  # first unstable tick
    end: float  # last unstable tick
    cvsi: Cvsi  # the most severe class of the run
    classes: tuple[Cvsi, ...]  # every class of the run, in order of first appearance
    ticks: int
    speed: float  # m/s at the first tick
    steering_wheel_angle: float  # rad at the first tick
    yaw_rate: float  # rad/s at the first tick
    max_sideslip_rate: float  # largest |β̇| in the run (rad/s); NaN when unavailable throughout
    evidence: Evidence  # the strongest kinematic evidence in the run

    @property
    def duration(self) -> float:
        return self.end - self.start


class EpisodeBuilder:
    """Feed ticks in order with :meth:`add`; completed episodes accumulate in :attr:`done`;
    :meth:`finish` closes a run still open at the end."""

    def __init__(self) -> None:
        self.done: list[Episode] = []
        self._first: TickOutput | None = None
        self._last = math.nan
        self._classes: list[Cvsi] = []
        self._ticks = 0
        self._max_rate = math.nan
        self._evidence = Evidence.UNAVAILABLE

    def add(self, out: TickOutput) -> None:
        cvsi = out.cvsi if out.valid else None
        if cvsi is None or not cvsi.unstable:
            self.finish()
            return
        if self._first is None:
            self._first = out
        self._last = out.time
        if cvsi not in self._classes:
            self._classes.append(cvsi)
        self._ticks += 1
        rate = abs(out.sideslip_rate)
        if rate == rate and not rate <= self._max_rate:  # finite-or-inf, and larger (or the first)
            self._max_rate = rate
        if _STRENGTH[out.evidence] > _STRENGTH[self._evidence]:
            self._evidence = out.evidence

    def finish(self) -> None:
        """Close the open run, if any."""
        first = self._first
        if first is None:
            return
        worst = min(self._classes, key=_SEVERITY.__getitem__)
        self.done.append(
            Episode(
                start=first.time,
                end=self._last,
                cvsi=worst,
                classes=tuple(self._classes),
                ticks=self._ticks,
                speed=first.speed,
                steering_wheel_angle=first.steering_wheel_angle,
                yaw_rate=first.yaw_rate,
                max_sideslip_rate=self._max_rate,
                evidence=self._evidence,
            )
        )
        self._first = None
        self._classes = []
        self._ticks = 0
        self._max_rate = math.nan
        self._evidence = Evidence.UNAVAILABLE


def episodes(ticks: Iterable[TickOutput]) -> list[Episode]:
    """The episodes of a whole tick sequence (in time order)."""
    builder = EpisodeBuilder()
    for out in ticks:
        builder.add(out)
    builder.finish()
    return builder.done
