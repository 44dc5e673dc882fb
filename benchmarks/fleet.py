"""Fleet benchmark: 200 generated logs (>= 1 h of driving) through `cvsi-can fleet` (docs/fleet.md).

Prints: the job on a started local cluster of 1 and of 2 workers (speed-up; goal >= 1.7x on
2 cores), the same tasks run sequentially in one process without Dask (a fresh child process
per run; Dask's overhead = 1-worker time / sequential time - 1; goal <= 10 %), the cluster
start-up, the dataset sizes in bytes per hour of driving for logs/events/ticks, and the time
to read the events of all logs back with pyarrow and DuckDB (goal < 1 s).  The sequential
and the 1-worker runs alternate; wall times best of ``--repeat`` runs, and the median of the
pairs' ratios; CPU seconds and minor page faults of every process (client, scheduler and
nannies in this one, the workers) — the figures other jobs on a shared machine inflate less.

    python benchmarks/fleet.py [--logs 200] [--duration 18] [--work DIR] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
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


def _usage() -> tuple[float, int]:
    """CPU seconds (user + system) and minor page faults of the calling process so far."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime, ru.ru_minflt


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
    ap.add_argument("--sequential-run", metavar="OUT", help=argparse.SUPPRESS)  # one sequential run (a child)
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
    if a.sequential_run:  # in a child of the benchmark: warm, run, print wall, CPU, faults
        _warm()
        shutil.rmtree(a.sequential_run, ignore_errors=True)
        c0, f0 = _usage()
        r = run_fleet(specs, TaskOptions(a.sequential_run, ticks=True), sequential=True)
        c1, f1 = _usage()
        assert r.count("done") == len(specs), r.format()
        print(r.seconds, c1 - c0, f1 - f0)
        return 0

    def usage(client: Any) -> tuple[float, int]:
        """CPU seconds and page faults of this process (client, scheduler, nannies) and the workers."""
        cpu, flt = _usage()
        for c, f in client.run(_usage).values() if client is not None else ():
            cpu, flt = cpu + c, flt + f
        return cpu, flt

    def run(name: str, client: Any, **kw: object) -> tuple[float, float, int, Path]:
        """One run of the job on ``client``: wall s, CPU s and page faults of all processes."""
        out = work / f"out-{name}"
        shutil.rmtree(out, ignore_errors=True)
        c0, f0 = usage(client)
        r = run_fleet(specs, TaskOptions(str(out), ticks=True), client=client, **kw)  # type: ignore[arg-type]
        c1, f1 = usage(client)
        assert r.count("done") == len(specs), r.format()
        return r.seconds, c1 - c0, f1 - f0, out

    # the environment as it was before any cluster: a nanny exports its pre-spawn variables
    # (e.g. MALLOC_TRIM_THRESHOLD_) into this process's os.environ, which a child would inherit
    env0 = dict(os.environ)

    def sequential(out: Path) -> tuple[float, float, int]:
        """One sequential run in a fresh process of its own (no Dask in it): wall, CPU, faults."""
        cmd = [sys.executable, __file__, "--logs", str(a.logs), "--duration", str(a.duration), "--work", a.work]
        p = subprocess.run([*cmd, "--sequential-run", str(out)], check=True, capture_output=True, text=True, env=env0)
        wall, cpu_s, flt = p.stdout.split()
        return float(wall), float(cpu_s), int(flt)

    _warm()
    load0 = os.getloadavg()[0]
    out_seq = work / "out-sequential"
    # the sequential runs (each in a child process without Dask) and the 1-worker runs
    # alternate, so that a change of the machine's load hits both alike; best of each (the
    # least disturbed run), and the median ratio of the pairs
    runs: dict[str, list[tuple[float, float, int]]] = {"seq": [], "w1": [], "w2": []}
    startup = {}
    t = time.perf_counter()
    with dask_client(None, 1) as client:
        client.wait_for_workers(1)
        client.run(_warm)  # each worker's one-time imports: start-up, not per-task overhead
        startup[1] = time.perf_counter() - t
        for _ in range(a.repeat):
            runs["seq"].append(sequential(out_seq))
            *r, _ = run("w1", client=client)
            runs["w1"].append((r[0], r[1], r[2]))
    t = time.perf_counter()
    with dask_client(None, 2) as client:
        client.wait_for_workers(2)
        client.run(_warm)
        startup[2] = time.perf_counter() - t
        for _ in range(a.repeat):
            *r, _ = run("w2", client=client)
            runs["w2"].append((r[0], r[1], r[2]))
    seq, seq_cpu = min(r[0] for r in runs["seq"]), min(r[1] for r in runs["seq"])
    timings = {n: min(r[0] for r in runs[f"w{n}"]) for n in (1, 2)}
    cpu = {n: min(r[1] for r in runs[f"w{n}"]) for n in (1, 2)}
    faults = {k: min(r[2] for r in v) / len(specs) for k, v in runs.items()}
    pair_wall = statistics.median(w[0] / q[0] - 1 for w, q in zip(runs["w1"], runs["seq"], strict=True))
    pair_cpu = statistics.median(w[1] / q[1] - 1 for w, q in zip(runs["w1"], runs["seq"], strict=True))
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
    print("| run | wall s | logs/s | CPU s (all processes) | page faults per log | vs. |")
    print("|---|---|---|---|---|---|")
    flt = {k: f"{v:,.0f}" for k, v in faults.items()}
    print(
        f"| sequential, one process, no Dask | {seq:.2f} | {len(paths) / seq:.1f} | {seq_cpu:.1f} | {flt['seq']} | - |"
    )
    for n in (1, 2):
        over, over_cpu = 100 * (timings[n] / seq - 1), 100 * (cpu[n] / seq_cpu - 1)
        vs = f"overhead: wall {over:+.1f} %, CPU {over_cpu:+.1f} %"
        if n == 1:
            vs += f" (median of the {a.repeat} pairs: wall {100 * pair_wall:+.1f} %, CPU {100 * pair_cpu:+.1f} %)"
        if n == 2:
            vs = f"speed-up {timings[1] / timings[2]:.2f}x vs 1 worker (CPU {over_cpu:+.1f} % vs sequential)"
        name = f"Dask, {n} worker{'s' if n > 1 else ''}"
        print(f"| {name} | {timings[n]:.2f} | {len(paths) / timings[n]:.1f} | {cpu[n]:.1f} | {flt[f'w{n}']} | {vs} |")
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
