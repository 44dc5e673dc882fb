"""Episodes of the monitor's output: what a replay, a bench run or the fleet reports per event.

The one definition of an episode (the bench's alarms and the fleet's ``events`` dataset
both come from here).  An *episode* is a maximal run of consecutive ticks of one kind:

* **unstable** — the reported class is unstable (valid, and :attr:`~cvsi_can.types.Cvsi.unstable`:
  −1 µ-split, 4 high oversteer, 5 break-away; paper Table 2).  Its ``cvsi`` is the most
  severe class of the run (5, then −1, then 4); ``classes`` every class it went through in
  order of first appearance.  These are the alarms.
* **stale** — some input was stale at the tick (the monitor saw no fresh sample of it in
  time); ``inputs`` is the union over the run.  A stale run that starts at the very first
  tick and lasts at most :data:`STARTUP_S` is start-up (not every input has had time to
  arrive yet), not an episode.
* **implausible** — likewise for the inputs the core's plausibility checks refused.

Runs of different kinds may overlap (an input goes stale during an alarm).  Speed, steering
wheel angle and yaw rate are taken at the first tick (the situation the episode began in);
``max_sideslip_rate`` is the largest |β̇| of the kinematic indicator within the run (NaN when
it was unavailable throughout), ``evidence`` the strongest kinematic evidence seen (see
:class:`~cvsi_can.types.Evidence`: STRONG > CONFIRMS > NONE > UNAVAILABLE; CONTRADICTED is
never seen with an unstable class).  ``first`` is the index of the first tick in the sequence
fed, so a caller that kept the ticks can summarise the run further (cvsi_can.fleet does).

Pure: :class:`EpisodeBuilder` is fed one :class:`~cvsi_can.types.TickOutput` at a time
(streaming, for replay's ``on_tick`` or the daemon) and :func:`episodes` does it for a list.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from .types import Cvsi, Evidence, TickOutput

__all__ = ["KINDS", "STARTUP_S", "Episode", "EpisodeBuilder", "episodes"]

KINDS: tuple[str, ...] = ("unstable", "stale", "implausible")
STARTUP_S = 1.0  # s: a stale run from the first tick up to this long is start-up, not an episode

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
    """One run of ticks of one kind (times on the tick clock, s; SI values)."""

    start: float  # first tick of the run
    end: float  # last tick of the run
    cvsi: Cvsi | None  # unstable: the most severe class of the run; else None
    classes: tuple[Cvsi, ...]  # unstable: every class of the run, in order of first appearance
    ticks: int
    speed: float  # m/s at the first tick
    steering_wheel_angle: float  # rad at the first tick
    yaw_rate: float  # rad/s at the first tick
    max_sideslip_rate: float  # largest |β̇| in the run (rad/s); NaN when unavailable throughout
    evidence: Evidence  # the strongest kinematic evidence in the run
    kind: str = "unstable"  # one of KINDS
    first: int = 0  # index of the run's first tick in the sequence fed (0 = the first tick)
    inputs: tuple[str, ...] = ()  # stale / implausible: the inputs concerned over the run, sorted

    @property
    def duration(self) -> float:
        return self.end - self.start

    @property
    def last(self) -> int:
        """Index of the run's last tick (inclusive)."""
        return self.first + self.ticks - 1


class _Run:
    """An open run of one kind (mutable, private to the builder)."""

    __slots__ = ("classes", "evidence", "first", "index", "inputs", "last", "max_rate", "ticks")

    def __init__(self, out: TickOutput, index: int) -> None:
        self.first = out
        self.index = index
        self.last = out.time
        self.classes: list[Cvsi] = []
        self.ticks = 0
        self.max_rate = math.nan
        self.evidence = Evidence.UNAVAILABLE
        self.inputs: set[str] = set()

    def extend(self, out: TickOutput) -> None:
        self.last = out.time
        self.ticks += 1
        rate = abs(out.sideslip_rate)
        if rate == rate and not rate <= self.max_rate:  # finite-or-inf, and larger (or the first)
            self.max_rate = rate
        if _STRENGTH[out.evidence] > _STRENGTH[self.evidence]:
            self.evidence = out.evidence

    def episode(self, kind: str) -> Episode:
        f = self.first
        worst = min(self.classes, key=_SEVERITY.__getitem__) if self.classes else None
        return Episode(
            start=f.time,
            end=self.last,
            cvsi=worst,
            classes=tuple(self.classes),
            ticks=self.ticks,
            speed=f.speed,
            steering_wheel_angle=f.steering_wheel_angle,
            yaw_rate=f.yaw_rate,
            max_sideslip_rate=self.max_rate,
            evidence=self.evidence,
            kind=kind,
            first=self.index,
            inputs=tuple(sorted(self.inputs)),
        )


class EpisodeBuilder:
    """Feed ticks in order with :meth:`add`; completed episodes accumulate in :attr:`done`;
    :meth:`finish` closes the runs still open at the end and puts :attr:`done` in order.

    ``kinds``: which of :data:`KINDS` to find (default the alarms only); ``rate`` (Hz, the
    tick rate) is needed for ``stale``, to know how many ticks :data:`STARTUP_S` is.  With
    several kinds, :attr:`done` is in order of the runs' ends until :meth:`finish`, then in
    order of their first tick (and kind, alphabetically, for runs starting at one tick).
    """

    def __init__(self, kinds: Iterable[str] = ("unstable",), *, rate: float | None = None) -> None:
        self.kinds = tuple(kinds)
        unknown = [k for k in self.kinds if k not in KINDS]
        if unknown:
            raise ValueError(f"unknown episode kind(s) {', '.join(unknown)}; expected some of {', '.join(KINDS)}")
        if "stale" in self.kinds and (rate is None or not rate > 0):
            raise ValueError(f"stale episodes need the tick rate (Hz) for the start-up rule, got {rate!r}")
        self._startup_ticks = STARTUP_S * rate if rate else 0.0
        self._unstable = "unstable" in self.kinds
        self._stale = "stale" in self.kinds
        self._implausible = "implausible" in self.kinds
        self.done: list[Episode] = []
        self._open: dict[str, _Run] = {}
        self._n = 0  # ticks fed so far

    def add(self, out: TickOutput) -> None:
        index = self._n
        self._n += 1
        cvsi = out.cvsi if out.valid else None
        if self._unstable:
            if cvsi is not None and cvsi.unstable:
                run = self._extend("unstable", out, index)
                if cvsi not in run.classes:
                    run.classes.append(cvsi)
            elif "unstable" in self._open:
                self._close("unstable")
        if self._stale:
            self._inputs("stale", out.stale, out, index)
        if self._implausible:
            self._inputs("implausible", out.implausible, out, index)

    def _inputs(self, kind: str, names: frozenset[str], out: TickOutput, index: int) -> None:
        if names:
            self._extend(kind, out, index).inputs.update(names)
        elif kind in self._open:
            self._close(kind)

    def _extend(self, kind: str, out: TickOutput, index: int) -> _Run:
        run = self._open.get(kind)
        if run is None:
            run = self._open[kind] = _Run(out, index)
        run.extend(out)
        return run

    def _close(self, kind: str) -> None:
        run = self._open.pop(kind)
        if kind == "stale" and run.index == 0 and run.ticks <= self._startup_ticks:
            return  # start-up: the inputs have not all arrived yet
        self.done.append(run.episode(kind))

    def finish(self) -> None:
        """Close the open runs, if any; :attr:`done` in order of the first tick, then kind."""
        for kind in list(self._open):
            self._close(kind)
        self.done.sort(key=lambda e: (e.first, e.kind))


def episodes(
    ticks: Iterable[TickOutput], kinds: Iterable[str] = ("unstable",), *, rate: float | None = None
) -> list[Episode]:
    """The episodes of a whole tick sequence (in time order); ``kinds``, ``rate``: see
    :class:`EpisodeBuilder`."""
    builder = EpisodeBuilder(kinds, rate=rate)
    for out in ticks:
        builder.add(out)
    builder.finish()
    return builder.done
