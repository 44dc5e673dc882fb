"""Fleet benchmark: 200 generated logs (>= 1 h of driving) through `cvsi-can fleet` (docs/fleet.md).

Prints: the job on a started local cluster of 1 and of 2 workers (speed-up; goal >= 1.7x on
2 cores), the same tasks run sequentially in one process without Dask (Dask's overhead =
1-worker time / sequential time - 1; goal <= 10 %), the cluster start-up, the dataset sizes
in bytes per hour of driving for logs/events/ticks, and the time to read the events of all
logs back with pyarrow and DuckDB (goal < 1 s).  Wall times, best of ``--repeat`` runs;
CPU seconds of every process (the figure other jobs on a shared machine do not inflate).

    python benchmarks/fleet.py [--logs 200] [--duration 18] [--work DIR] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cvsi_can.fleet.dataset import read_dataset
from cvsi_can.fleet.demo import generate_fleet
from cvsi_can.fleet.inputs import LogSpec, default_vehicle, expand_inputs
from cvsi_can.fleet.job import dask_client, run_fleet
from cvsi_can.fleet.task import TaskOptions


def _cpu() -> float:
    """CPU seconds (user + system) of the calling process so far."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _warm() -> None:
    """What the first task of a process pays once: imports, the shipped profiles' decoders."""
    from cvsi_can.fleet.matching import profile_ids
    from cvsi_can.fleet.task import _config

    profile_ids()
    _config(None, "default")


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*.parquet"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=200)
    ap.add_argument("--duration", type=float, default=18.0, help="s per log (200 x 18 s = 1 h)")
    ap.add_argument("--work", default="/tmp/cvsi-fleet-bench")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    work = Path(a.work)
    logs_dir = work / f"logs-{a.logs}x{a.duration:g}"
    vehicles = 10
    if not logs_dir.exists():
        t = time.perf_counter()
        tmp = work / "logs.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        generate_fleet(str(tmp), vehicles=vehicles, logs=a.logs // vehicles, duration=a.duration, seed=1)
        tmp.rename(logs_dir)
        print(f"generated {a.logs} logs in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    paths = [p for p, _ in expand_inputs([str(logs_dir)])]
    specs = [LogSpec(p, default_vehicle(p)) for p in paths]
    in_bytes = sum(os.path.getsize(p) for p in paths)

    def job(name: str, client: Any = None, **kw: object) -> tuple[float, float, Path]:
        """Best wall time and least CPU seconds (all processes) of ``repeat`` runs."""
        best, best_cpu = float("inf"), float("inf")
        out = work / f"out-{name}"
        for _ in range(a.repeat):
            shutil.rmtree(out, ignore_errors=True)
            c0 = _cpu() + (sum(client.run(_cpu).values()) if client is not None else 0.0)
            r = run_fleet(specs, TaskOptions(str(out), ticks=True), client=client, **kw)  # type: ignore[arg-type]
            c1 = _cpu() + (sum(client.run(_cpu).values()) if client is not None else 0.0)
            assert r.count("done") == len(specs), r.format()
            best, best_cpu = min(best, r.seconds), min(best_cpu, c1 - c0)
        return best, best_cpu, out

    _warm()
    load0 = os.getloadavg()[0]
    seq, seq_cpu, out_seq = job("sequential", sequential=True)
    timings, cpu, startup = {}, {}, {}
    for n in (1, 2):
        t = time.perf_counter()
        with dask_client(None, n) as client:
            client.wait_for_workers(n)
            client.run(_warm)  # each worker's one-time imports: start-up, not per-task overhead
            startup[n] = time.perf_counter() - t
            timings[n], cpu[n], _ = job(f"w{n}", client=client)
    load1 = os.getloadavg()[0]
    hours = sum(r["duration_s"] for r in read_dataset(str(out_seq), "logs").to_pylist()) / 3600.0

    read_times = {}
    events_dir = out_seq / "events"
    import pyarrow.dataset as ds

    t = time.perf_counter()
    n_events = ds.dataset(str(events_dir), format="parquet", partitioning="hive").to_table().num_rows
    read_times["pyarrow"] = time.perf_counter() - t
    try:
        import duckdb

        t = time.perf_counter()
        con = duckdb.connect()
        q = f"SELECT count(*) FROM read_parquet('{events_dir}/**/*.parquet', hive_partitioning = true)"
        n_duck = con.execute(q).fetchone()
        read_times["duckdb"] = time.perf_counter() - t
        assert n_duck is not None and n_duck[0] == n_events
    except ImportError:
        pass

    print(
        f"\n{len(paths)} logs, {hours:.2f} h of driving, {in_bytes / 1e6:.1f} MB of candump; {os.cpu_count()} cores,"
        f" load average {load0:.1f} at the start, {load1:.1f} at the end (other jobs share the machine)"
    )
    print("| run | wall s | logs/s | CPU s (all processes) | vs. |")
    print("|---|---|---|---|---|")
    print(f"| sequential, one process, no Dask | {seq:.2f} | {len(paths) / seq:.1f} | {seq_cpu:.1f} | baseline |")
    for n in (1, 2):
        over, over_cpu = 100 * (timings[n] / seq - 1), 100 * (cpu[n] / seq_cpu - 1)
        vs = f"overhead: wall {over:+.1f} %, CPU {over_cpu:+.1f} %"
        if n == 2:
            vs += f"; speed-up {timings[1] / timings[2]:.2f}x vs 1 worker"
        name = f"Dask, {n} worker{'s' if n > 1 else ''}"
        print(f"| {name} | {timings[n]:.2f} | {len(paths) / timings[n]:.1f} | {cpu[n]:.1f} | {vs} |")
    print(f"local cluster start-up: 1 worker {startup[1]:.1f} s, 2 workers {startup[2]:.1f} s (not in the times above)")
    print("| dataset | bytes | bytes per hour of driving | bytes per log |")
    print("|---|---|---|---|")
    for name in ("logs", "events", "ticks"):
        b = _du(out_seq / name)
        print(f"| {name} | {b:,} | {b / hours:,.0f} | {b / len(paths):,.0f} |")
    print(
        f"events of {len(paths)} logs ({n_events} rows) read back: "
        + ", ".join(f"{k} {v:.3f} s" for k, v in read_times.items())
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
