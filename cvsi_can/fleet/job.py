"""The fleet job: one Dask task per log (:func:`cvsi_can.fleet.task.process_log`).

* Default: a ``distributed.LocalCluster`` of worker processes on this machine (one thread
  each; ``workers`` of them, default the number of cores) — nothing to set up.
* ``scheduler="tcp://host:8786"``: the same tasks on any Dask cluster (``dask scheduler`` +
  ``dask worker``, dask-kubernetes, dask-jobqueue, ...); its workers need cvsi-can installed
  and the logs and ``out`` on a file system they all see.
* ``sequential=True``: no Dask at all, the tasks one after the other in this process (the
  benchmark's baseline, and a way to debug one log).

Small logs go several to a task (:func:`batches`): Dask's own cost per task (~5-8 ms of CPU
in the client, scheduler and worker on this 2-core box) is a tenth of an 18 s log's replay,
and one round trip for a handful of logs makes it a fortieth.  Batches shrink towards the
end of the job so that the last tasks are single logs and no worker idles at the tail.

Resumable: the hashes already in ``out/logs`` are handed to every task, which skips those
logs.  A worker that dies mid-task loses nothing: the scheduler runs its tasks again on
another worker, and since every file is named by the log's hash and renamed into place
whole, a task run twice writes the same files once.  A batch that fails as a whole (its
worker died repeatedly, or a bug raised) is run again one log per task, so that only the
log at fault becomes an ``errors`` row.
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
from .task import TaskOptions, TaskResult, _Ctx, process_log, process_logs

log = logging.getLogger(__name__)

# Dask settings for tasks of pure-Python replay (measured with benchmarks/fleet.py; docs/fleet.md
# "Performance").  The workers of the local cluster inherit them (the nanny hands its config
# on); for a cluster of your own, set the same keys in its Dask config (docs/fleet.md).
#
# * MALLOC_TRIM_THRESHOLD_: the nanny exports 65536 to every worker it spawns so that glibc
#   hands freed memory back to the OS at once.  Setting it at all also fixes glibc's mmap
#   threshold at 128 kB, so every large temporary (the candump reader's numpy arrays, the
#   tick columns) is a fresh mmap, zero-filled page by page and unmapped again: ~1,300 page
#   faults per 18 s log instead of ~40, and the same task ran 10-20 % slower in a worker than
#   in a plain process.  None = not exported: glibc's defaults, as in the sequential run.
# * the statistical profiler samples every thread's stack every 10 ms, the system monitor
#   polls psutil every 0.5 s: together ~20 % of the CPU of 40 short logs at the defaults.
# * what an idle local cluster of one worker still costs (25 ms of CPU a second, 12 ms so):
#   the event-loop watchdog (every 20 ms), the memory monitors of worker and nanny (100 ms;
#   a replay task holds a few MB, a second is soon enough to pause or restart a worker), the
#   scheduler's work stealing (100 ms; the batches below leave little to steal).
LOCAL_CLUSTER_CONFIG: dict[str, object] = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.work-stealing-interval": "1s",
}

# a task's logs add up to at most this many bytes of log (~1 s of replay of candump text on
# one core) ...
BATCH_BYTES = 2_000_000
# ... and to at most 1/(TASKS_PER_THREAD x threads) of the bytes still to hand out: large
# batches first, single logs at the end (guided self-scheduling)
TASKS_PER_THREAD = 4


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
    tasks_per_thread: int = TASKS_PER_THREAD,
    batch_bytes: int = BATCH_BYTES,
) -> FleetResult:
    """Process every log of ``specs`` into ``options.out``; ``progress(done_bytes, total_bytes)``.

    ``client``: an existing ``distributed.Client`` to use (else one is made, see the module doc);
    ``announce(text)`` is told the Dask dashboard's address when there is one;
    ``tasks_per_thread``, ``batch_bytes``: how logs are grouped into tasks (:func:`batches`).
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
    else:
        grouping = (tasks_per_thread, batch_bytes)
        if client is not None:
            _run_dask(client, order, options, done, collect, out, announce, grouping)
        else:
            with dask_client(scheduler, workers) as c:
                _run_dask(c, order, options, done, collect, out, announce, grouping)
    out.results.sort(key=lambda r: r.path)
    out.seconds = time.perf_counter() - started
    return out


def batches(
    order: list[LogSpec],
    sizes: list[int],
    threads: int,
    *,
    tasks_per_thread: int = TASKS_PER_THREAD,
    batch_bytes: int = BATCH_BYTES,
) -> list[tuple[LogSpec, ...]]:
    """``order`` (largest first, ``sizes`` their bytes) cut into consecutive batches, one task each.

    A batch takes the next logs while their bytes stay within ``batch_bytes`` and within
    1/(``tasks_per_thread`` × ``threads``) of the bytes not yet handed out; every batch has at
    least one log.  So a long log is a task of its own, short logs share one, and the batches
    get smaller towards the end: the last ones are single logs, which keeps every thread busy
    to the end of the job.
    """
    out: list[tuple[LogSpec, ...]] = []
    remaining = sum(sizes)
    share = max(1, tasks_per_thread * max(1, threads))
    i = 0
    while i < len(order):
        limit = min(batch_bytes, remaining / share)
        j, b = i + 1, sizes[i]
        while j < len(order) and b + sizes[j] <= limit:
            b += sizes[j]
            j += 1
        out.append(tuple(order[i:j]))
        remaining -= b
        i = j
    return out


def _run_dask(
    client: Any,
    order: list[LogSpec],
    options: TaskOptions,
    done: frozenset[str],
    collect: Callable[[TaskResult], None],
    out: FleetResult,
    announce: Callable[[str], None] | None,
    grouping: tuple[int, int] = (TASKS_PER_THREAD, BATCH_BYTES),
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
    threads = sum(client.nthreads().values()) or 1
    groups = batches(
        order, [_size(s.path) for s in order], threads, tasks_per_thread=grouping[0], batch_bytes=grouping[1]
    )
    batch_of: dict[str, tuple[LogSpec, ...]] = {}

    def submit(batch: tuple[LogSpec, ...]) -> Any:
        fut = client.submit(process_logs, batch, options, done_arg, pure=False)
        batch_of[fut.key] = batch
        return fut

    pending = as_completed([submit(b) for b in groups])
    for fut in pending:
        batch = batch_of.pop(fut.key)
        try:
            results = fut.result()
        except Exception as exc:  # the task failed outside its own handling: a dead worker, a bug
            if len(batch) > 1:  # again one log per task: only the log at fault fails
                for s in batch:
                    pending.add(submit((s,)))
            else:
                s = batch[0]
                collect(_Ctx(options, s, time.perf_counter()).error("task", f"{s.path}: task failed: {exc!r}"))
            results = []
        for r in results:
            collect(r)
        fut.release()


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0
