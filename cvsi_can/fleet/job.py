"""The fleet job: one Dask task per log (:func:`cvsi_can.fleet.task.process_log`).

* Default: a ``distributed.LocalCluster`` of worker processes on this machine (one thread
  each; ``workers`` of them, default the number of cores) — nothing to set up.
* ``scheduler="tcp://host:8786"``: the same tasks on any Dask cluster (``dask scheduler`` +
  ``dask worker``, dask-kubernetes, dask-jobqueue, ...); its workers need cvsi-can installed
  and the logs and ``out`` on a file system they all see.
* ``sequential=True``: no Dask at all, the tasks one after the other in this process (the
  benchmark's baseline, and a way to debug one log).

Resumable: the hashes already in ``out/logs`` are handed to every task, which skips those
logs.  A worker that dies mid-task loses nothing: the scheduler runs its tasks again on
another worker, and since every file is named by the log's hash and renamed into place
whole, a task run twice writes the same files once.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from .dataset import done_hashes
from .inputs import LogSpec
from .task import TaskOptions, TaskResult, _Ctx, process_log

log = logging.getLogger(__name__)

# Dask's background work, tuned for tasks of pure-Python replay (measured with
# benchmarks/fleet.py: together ~20 % of the CPU of 40 short logs at the defaults, ~0-5 % so):
# the statistical profiler samples every thread's stack every 10 ms, the system monitor
# polls psutil every 0.5 s, the event-loop watchdog ticks every 20 ms.  The workers of the
# local cluster inherit this (the nanny hands its config on); for a cluster of your own, set
# the same keys in its Dask config or environment (docs/fleet.md).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "100ms",
}


@dataclass
class FleetResult:
    results: list[TaskResult] = field(default_factory=list)
    seconds: float = 0.0
    dashboard: str | None = None

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r.status == status)

    def format(self) -> str:
        n = len(self.results)
        total = sum(r.bytes for r in self.results)
        lines = [
            f"{n} logs ({total / 1e6:.1f} MB) in {self.seconds:.1f} s: {self.count('done')} replayed, "
            f"{self.count('skipped')} already done, {self.count('error')} errors"
        ]
        lines += [f"  error: {r.message}" for r in self.results if r.status == "error"]
        return "\n".join(lines)


def _bokeh() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A ``distributed.Client``: on ``scheduler``, or on a new local cluster of ``workers``."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout="30s") as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # the scheduler runs in this process: its start/stop chatter is not the user's business
    if not log.isEnabledFor(logging.INFO):
        logging.getLogger("distributed").setLevel(logging.ERROR)
    # the dashboard (on a free port) shows something only with bokeh: announced then, never required
    with (
        dask.config.set(LOCAL_CLUSTER_CONFIG),
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # a free port: several jobs may run on one machine
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def run_fleet(
    specs: list[LogSpec],
    options: TaskOptions,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    sequential: bool = False,
    progress: Callable[[int, int], None] | None = None,
    on_result: Callable[[TaskResult], None] | None = None,
    announce: Callable[[str], None] | None = None,
    client: Any = None,
) -> FleetResult:
    """Process every log of ``specs`` into ``options.out``; ``progress(done_bytes, total_bytes)``.

    ``client``: an existing ``distributed.Client`` to use (else one is made, see the module doc);
    ``announce(text)`` is told the Dask dashboard's address when there is one.
    """
    os.makedirs(options.out, exist_ok=True)
    started = time.perf_counter()
    done = done_hashes(options.out)
    # largest first: the long logs do not end up alone at the tail of the job
    order = sorted(specs, key=lambda s: -_size(s.path))
    total = sum(_size(s.path) for s in order)
    out = FleetResult()
    seen = 0

    def collect(r: TaskResult) -> None:
        nonlocal seen
        out.results.append(r)
        seen += r.bytes
        if progress is not None:
            progress(seen, total)
        if on_result is not None:
            on_result(r)

    if sequential:
        for s in order:
            collect(process_log(s, options, done))
    elif client is not None:
        _run_dask(client, order, options, done, collect, out, announce)
    else:
        with dask_client(scheduler, workers) as c:
            _run_dask(c, order, options, done, collect, out, announce)
    out.results.sort(key=lambda r: r.path)
    out.seconds = time.perf_counter() - started
    return out


def _run_dask(
    client: Any,
    order: list[LogSpec],
    options: TaskOptions,
    done: frozenset[str],
    collect: Callable[[TaskResult], None],
    out: FleetResult,
    announce: Callable[[str], None] | None,
) -> None:
    from distributed import as_completed

    link = getattr(client, "dashboard_link", None)
    if link and _bokeh():
        out.dashboard = str(link)
        if announce is not None:
            announce(f"Dask dashboard: {link}")
    # one copy of the done set per worker, not one per task (in a list: scatter() would spread
    # a bare collection's items as separate futures)
    done_arg: Any = client.scatter([done], broadcast=True)[0] if done else frozenset()
    futures = [client.submit(process_log, s, options, done_arg, pure=False) for s in order]
    spec_of = {f.key: s for f, s in zip(futures, order, strict=True)}
    for fut in as_completed(futures):
        try:
            collect(fut.result())
        except Exception as exc:  # the task failed outside its own handling: a dead worker, a bug
            s = spec_of[fut.key]
            collect(_Ctx(options, s, time.perf_counter()).error("task", f"{s.path}: task failed: {exc!r}"))
        fut.release()


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0
