"""SIGHUP for the daemon: read and build the new config and core *beside* the tick loop.

Reading the config and parsing its DBCs can take seconds (a 1.4 MB DBC: ~2 s of pure-Python
parsing) or never end (the config path turned into a FIFO: ``open`` blocks until a writer
comes). Done in the tick thread, that stopped the broadcast, starved the systemd watchdog
and kept SIGTERM from being acted on. So a :class:`Reload` runs the loader and the
:class:`~cvsi_can.core.MonitorCore` constructor in a worker thread; the tick loop polls it
once per tick (:meth:`Reload.poll`, no lock, no wait) and swaps the new core in between two
ticks. A reload that has not finished within its time bound is *abandoned*: its result,
whenever it comes, is dropped, and the running config stays. The worker is a daemon thread,
so a worker blocked for ever never keeps the process from exiting.

Size bounds are the loaders' own (``config.MAX_CONFIG_BYTES``, ``config.MAX_DBC_BYTES``).
While a worker parses, it competes with the tick thread for the GIL: the tick thread gets it
back within :func:`sys.getswitchinterval` (5 ms by default); the worker lowers that to 1 ms
for its own duration so a parse costs the loop at most about a millisecond of lateness per
tick (``benchmarks/daemon_jitter.py --reload`` measures it).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .config import Config
from .core import MonitorCore, StepState

__all__ = ["RELOAD_TIMEOUT", "Reload", "ReloadResult", "Reloader", "carry_over"]

RELOAD_TIMEOUT = 10.0  # s a reload may take before it is abandoned (the loop keeps ticking meanwhile)
MAX_ABANDONED = 3  # workers still blocked after being abandoned; beyond this a SIGHUP is refused
_SWITCH_INTERVAL = 0.001  # s: the GIL hand-over period while a worker parses

_switch_lock = threading.Lock()
_switch_users = 0
_switch_saved = 0.0


def _lower_switch_interval(enter: bool) -> None:
    # reference-counted, so overlapping workers restore the interpreter's own value once
    global _switch_users, _switch_saved
    with _switch_lock:
        if enter:
            if _switch_users == 0:
                _switch_saved = sys.getswitchinterval()
                sys.setswitchinterval(min(_switch_saved, _SWITCH_INTERVAL))
            _switch_users += 1
        else:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_saved)


@dataclass(frozen=True)
class ReloadResult:
    """What a finished (or abandoned) reload gives the loop: a new config and core, or why not."""

    config: Config | None = None
    core: MonitorCore | None = None
    error: str = ""  # empty when config and core are set
    seconds: float = 0.0


class Reload:
    """One reload in a worker thread: ``load()`` then ``MonitorCore(config)``.

    ``poll(now)`` (monotonic seconds) returns None while the worker runs within ``timeout``,
    then exactly once a :class:`ReloadResult`: the new config and core, the loader's error,
    or "abandoned" once ``timeout`` has passed. Only the loop thread calls ``poll``.
    """

    def __init__(self, load: Callable[[], Config], timeout: float = RELOAD_TIMEOUT) -> None:
        self.timeout = timeout
        self.started = time.monotonic()
        self._load = load
        self._result: ReloadResult | None = None  # written once by the worker
        self._harvested = False
        self.thread = threading.Thread(target=self._work, name="cvsi-can-reload", daemon=True)
        self.thread.start()

    def _work(self) -> None:
        _lower_switch_interval(True)
        try:
            config = self._load()
            core = MonitorCore(config)
        except Exception as exc:  # every loader error is reported by the loop, never raised there
            result = ReloadResult(error=str(exc) or type(exc).__name__, seconds=time.monotonic() - self.started)
        else:
            result = ReloadResult(config, core, seconds=time.monotonic() - self.started)
        finally:
            _lower_switch_interval(False)
        self._result = result  # one reference assignment: atomic for the polling thread

    @property
    def done(self) -> bool:
        return self._harvested

    def poll(self, now: float) -> ReloadResult | None:
        if self._harvested:
            return None
        result = self._result
        if result is None:
            if now - self.started < self.timeout:
                return None
            result = ReloadResult(
                error=f"abandoned after {self.timeout:g} s (reading or parsing the config and its DBCs did not finish)",
                seconds=now - self.started,
            )
        self._harvested = True
        return result

    @property
    def blocked(self) -> bool:
        """Abandoned, and its worker still has not returned (e.g. blocked opening a FIFO)."""
        return self._harvested and self._result is None and self.thread.is_alive()


class Reloader:
    """The daemon's SIGHUP handling: one :class:`Reload` at a time; requests during one coalesce
    into the next; at most :data:`MAX_ABANDONED` abandoned workers may still block."""

    def __init__(self, load: Callable[[], Config] | None, timeout: float = RELOAD_TIMEOUT) -> None:
        self.load = load
        self.timeout = timeout
        # a plain flag: set from a signal handler, which must never take a lock the loop may hold
        self.requested = False
        self.pending: Reload | None = None
        self.abandoned: list[Reload] = []

    @property
    def busy(self) -> bool:
        return self.requested or self.pending is not None

    def poll(self, now: float, on_start: Callable[[], None]) -> ReloadResult | None:
        """Start a requested reload (``on_start()`` first) or harvest the running one; the loop
        thread calls this once per tick while :attr:`busy`. Never blocks."""
        if self.requested and self.pending is None:
            self.requested = False  # a SIGHUP from here on starts another reload after this one
            on_start()
            self.abandoned = [r for r in self.abandoned if r.thread.is_alive()]
            if self.load is None:
                return ReloadResult(error="no config source to reload from")
            if len(self.abandoned) >= MAX_ABANDONED:
                return ReloadResult(
                    error=f"refused: {len(self.abandoned)} earlier reloads still block reading the config"
                )
            self.pending = Reload(self.load, self.timeout)
        pending = self.pending
        if pending is None:
            return None
        result = pending.poll(now)
        if result is None:
            return None
        self.pending = None
        if pending.blocked:
            self.abandoned.append(pending)
        return result


def carry_over(old: MonitorCore, new: MonitorCore) -> str:
    """Hand what the running core has learnt to the core that replaces it; returns what was kept.

    *The inputs unchanged* means: the same quantities, each decoded from the same message in the
    same way (DBC definition, signal, unit, sign, invalid values, quality) — the reloaded DBCs
    are compared as parsed, so an edited DBC counts as a change.

    - always: the CVSI_Status and CVSI_Diag alive counters and the CVSI_Diag 10 Hz phase
      (receivers check them frame by frame);
    - vehicle and inputs unchanged: the per-input supervision (held values and their age, so
      staleness goes on; when each value last changed, so an input frozen for 3 s stays frozen
      for 3 s; the inputs found stuck or frozen; the stuck check's motion filters; the measured
      cycle times) and the online learner's state (vch² with its σ, the yaw-rate, steering and
      wheel offsets, the suspect bits and their debounce);
    - ... and estimator and classifier parameters unchanged: the whole per-tick state
      (conditioning filters, the learnt yaw-rate offset, the reference model, the class and
      its dwell), so the output goes on as if nothing had happened;
    - the vehicle and the yaw-rate input unchanged: the learnt yaw-rate offset (a property of
      the sensor and its mounting, learnt over minutes), the filters start again;
    - otherwise reset: a changed vehicle invalidates the model, the learner's prior and its
      learnt vch², the stuck check's wheel motion (track width); a changed input invalidates
      what was held and learnt from it (values decoded another way; a sign fix must clear the
      suspect bit it raised).  The daemon primes the new core with the latest frame of each
      input (so nothing starts stale); change times, stuck/frozen findings and learning start
      again from there.
    """
    new.encoder.counter = old.encoder.counter & getattr(new.encoder, "_counter_mask", 0xF)
    oc, nc = old.config, new.config
    kept = ["counter"]
    same_vehicle = oc.vehicle == nc.vehicle
    before, after = old.decoder.input_decoding(), new.decoder.input_decoding()
    same_inputs = same_vehicle and before == after
    full = same_inputs and oc.estimator == nc.estimator and oc.classifier == nc.classifier
    if new.diag.adopt(old.diag, learnt=same_inputs):
        kept.append("learnt vch2 and offsets")
    if same_inputs:
        new.adopt_supervision(old, full)
        kept.append("input supervision (staleness, frozen/stuck timers, cycle times)")
    if full:
        new.state = old.state
        kept.append("filters, yaw-rate offset, class")
    elif same_vehicle and "yaw_rate" in before and before["yaw_rate"] == after.get("yaw_rate"):
        new.state = StepState(offset=old.state.offset)
        kept.append("yaw-rate offset")
    return ", ".join(kept)
