#!/usr/bin/env python3
"""Bounded, parallel fuzz campaign over every input boundary of cvsi-can (docs/hardening.md).

Targets (``fuzz/fuzz_targets.py``, ``fuzz/fuzz_io_targets.py``): ``config`` (a user --config
file), ``decoder`` (frames against a cantools oracle), ``candump`` (both readers against an
independent oracle), ``dbcpath`` (a DBC path that is a FIFO, a loop, /proc, ... or fuzzed DBC
text), ``logs`` (ASC/CSV/TRC/BLF/MF4/candump .gz logs through replay), ``cli`` (``cvsi-can
replay`` options, outputs and inputs).  Prints how many inputs each target got, the outcome
mix and every distinct contract violation; exit status 1 if there was any.

    python benchmarks/fuzz_campaign.py                              # 3000 inputs per target
    python benchmarks/fuzz_campaign.py --total 1000000 --workers 2  # the 10^6 campaign
    python benchmarks/fuzz_campaign.py --targets logs,cli --iterations 20000 --seed 11
    python benchmarks/fuzz_campaign.py --iterations 20000 --atheris   # + coverage-guided runs

``--total N`` splits N inputs over the targets by weight (cheap targets get more); each target's
share is cut into ``--shards`` pieces with seeds ``seed*1000 + k``, run round-robin on
``--workers`` processes.  ``--max-seconds S`` bounds each shard, ``--deadline S`` the whole run
(shards stop early and report what they did), so the run is bounded whatever the machine's
load; ``--record F`` appends each finished shard's counts to F as it finishes.
``--atheris`` runs each harness in a subprocess (``-runs=N``, crash artifacts under ``--out``)
when atheris is installed.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import importlib
import itertools
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fuzz"))

import fuzz_io_targets as fio  # type: ignore[import-not-found,unused-ignore]  # noqa: E402
import fuzz_targets as ft  # type: ignore[import-not-found,unused-ignore]  # noqa: E402

TARGETS: dict[str, Any] = {
    "config": ft.config_one,
    "decoder": ft.decoder_one,
    "candump": ft.candump_one,
    "dbcpath": fio.dbcpath_one,
    "logs": fio.logs_one,
    "cli": fio.cli_one,
}
# share of a --total budget: roughly inverse to the cost of one input
WEIGHTS = {"config": 0.12, "decoder": 0.3, "candump": 0.5, "dbcpath": 0.03, "logs": 0.035, "cli": 0.015}
# longest mutated input per target: enough for what it parses (candump: ~50 lines; decoder: ~90
# frames; cli: 16 option bytes), while a config keeps room for 1,200-deep nesting
MAX_LEN = {"config": 8192, "decoder": 1024, "candump": 2048, "dbcpath": 8192, "logs": 4096, "cli": 64}


def corpus(name: str) -> list[bytes]:
    return ft.seed_corpus(name) if name in ("config", "decoder", "candump") else fio.io_seed_corpus(name)


def _target(name: str) -> Any:
    if name == "config":
        workdir = fio.scratch("config")
        return lambda data: ft.config_one(data, workdir=workdir)
    if name == "candump":
        workdir = fio.scratch("candump")
        return lambda data: ft.candump_one(data, workdir=workdir)
    return TARGETS[name]


def _key(exc: BaseException) -> str:
    # group by the message with numbers and hex blobs blanked out
    key = re.sub(r"0x[0-9A-Fa-f]+|[0-9a-f]{8,}|\d+(\.\d+)?", "#", str(exc))
    return re.split(r": ['\"]", key, maxsplit=1)[0][:90]


def shard(name: str, iterations: int, seed: int, max_seconds: float, until: float = 0.0) -> dict[str, Any]:
    """One bounded run of one target (in a worker process): at most ``max_seconds`` of its own,
    and not past the wall-clock time ``until`` (0: no bound)."""
    found: dict[str, int] = {}
    examples: dict[str, str] = {}
    one = _target(name)
    ends = [t for t in (time.time() + max_seconds if max_seconds > 0 else 0.0, until) if t > 0]
    deadline = min(ends) if ends else None
    stopped = False

    def stop() -> bool:
        nonlocal stopped
        stopped = deadline is not None and time.time() > deadline
        return stopped

    def bounded(data: bytes) -> str:
        return str(one(data))

    def on_defect(data: bytes, exc: BaseException) -> None:
        k = _key(exc)
        found[k] = found.get(k, 0) + 1
        examples.setdefault(k, f"{str(exc)[:300]} <- input {data[:80]!r}")

    started = time.perf_counter()
    counts = ft.run_plain(bounded, corpus(name), iterations, seed, on_defect, max_len=MAX_LEN[name], stop=stop)
    return {
        "target": name,
        "seed": seed,
        **counts,
        "seconds": time.perf_counter() - started,
        "stopped_early": stopped,
        "defect_kinds": found,
        "examples": examples,
    }


def plain(names: list[str], budget: dict[str, int], args: argparse.Namespace) -> list[dict[str, Any]]:
    per_target: list[list[tuple[str, int, int, float, float]]] = []
    until = time.time() + args.deadline if args.deadline > 0 else 0.0
    for name in names:
        n = budget[name]
        shards = max(1, min(args.shards, n // 500 or 1))
        per_target.append(
            [
                (name, n // shards + (1 if k < n % shards else 0), args.seed * 1000 + k, args.max_seconds, until)
                for k in range(shards)
            ]
        )
    # round-robin over the targets: stopped by --deadline, every target has had its turns
    jobs = [job for group in itertools.zip_longest(*per_target) for job in group if job is not None]
    results: dict[str, dict[str, Any]] = {}
    record = open(args.record, "a", encoding="utf-8") if args.record else None  # noqa: SIM115

    def merge(r: dict[str, Any]) -> None:
        acc = results.setdefault(
            r["target"], {"target": r["target"], "mode": "plain", "defect_kinds": {}, "examples": {}, "seconds": 0.0}
        )
        for k, v in r.items():
            if isinstance(v, int) and not isinstance(v, bool) and k != "seed":
                acc[k] = acc.get(k, 0) + v
        acc["seconds"] = max(acc["seconds"], r["seconds"])
        acc["stopped_early"] = acc.get("stopped_early", False) or r["stopped_early"]
        for k, v in r["defect_kinds"].items():
            acc["defect_kinds"][k] = acc["defect_kinds"].get(k, 0) + v
        for k, v in r["examples"].items():
            acc["examples"].setdefault(k, v)
        if record is not None:  # each finished shard on disk at once: a killed campaign keeps its figures
            record.write(json.dumps({k: v for k, v in r.items() if k != "examples"}) + "\n")
            record.flush()

    if args.workers <= 1:
        for job in jobs:
            merge(shard(*job))
    else:
        # not multiprocessing.Pool: its workers are daemonic and the cli target's `-j 2` forks
        with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
            for fut in concurrent.futures.as_completed([pool.submit(shard, *job) for job in jobs]):
                merge(fut.result())
                if args.progress:
                    done = sum(r.get("inputs", 0) for r in results.values())
                    bad = sum(r.get("defects", 0) for r in results.values())
                    print(f"  ... {done} inputs, {bad} violations so far", file=sys.stderr, flush=True)
    if record is not None:
        record.close()
    return [results[n] for n in names if n in results]


def atheris_run(name: str, runs: int, out: Path) -> dict[str, object]:
    out.mkdir(parents=True, exist_ok=True)
    corpus_dir = Path(tempfile.mkdtemp(prefix=f"cvsi-corpus-{name}-"))
    for i, seed in enumerate(corpus(name)):
        (corpus_dir / f"seed{i}").write_bytes(seed)
    harness = ROOT / "fuzz" / f"fuzz_{name}.py"
    if not harness.is_file():
        return {"target": name, "mode": "atheris", "inputs": 0, "first_defect": None, "skipped": "no harness"}
    cmd = [
        sys.executable,
        str(harness),
        f"-runs={runs}",
        f"-artifact_prefix={out}/{name}-",
        "-rss_limit_mb=2048",
        "-timeout=10",
        str(corpus_dir),
    ]
    dictionary = ROOT / "fuzz" / f"{name}.dict"
    if dictionary.is_file():
        cmd.insert(2, f"-dict={dictionary}")
    started = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - started
    text = r.stdout + r.stderr
    done = re.findall(r"Done (\d+) runs", text)
    execs = re.findall(r"#(\d+)\s", text)
    tried = int(done[-1]) if done else (int(execs[-1]) if execs else 0)
    cov = re.findall(r"cov: (\d+)", text)
    crash = re.findall(r"(Defect: .*|Uncaught Python exception:.*\n.*)", text)
    return {
        "target": name,
        "mode": "atheris",
        "inputs": tried,
        "seconds": round(seconds, 1),
        "coverage_edges": int(cov[-1]) if cov else None,
        "exit": r.returncode,
        "first_defect": crash[0][:300] if crash else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--iterations", type=int, default=3000, help="inputs per target (default 3000)")
    ap.add_argument("--total", type=int, default=0, help="split this many inputs over the targets by weight instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", default=",".join(TARGETS))
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--shards", type=int, default=8, help="pieces per target, each its own seed (default 8)")
    ap.add_argument("--max-seconds", type=float, default=0.0, help="bound each shard's run time (default: none)")
    ap.add_argument("--deadline", type=float, default=0.0, help="stop every shard S seconds after the start")
    ap.add_argument("--record", default="", help="append each finished shard's counts to this JSON-lines file")
    ap.add_argument("--progress", action="store_true", help="print a running count to stderr")
    ap.add_argument("--atheris", action="store_true", help="also run the coverage-guided atheris harnesses")
    ap.add_argument("--out", default=str(ROOT / "out" / "fuzz"), help="atheris crash artifacts (default out/fuzz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = [n for n in args.targets.split(",") if n]
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        ap.error(f"unknown target(s) {unknown}; expected {', '.join(TARGETS)}")
    if args.total:
        weight = sum(WEIGHTS[n] for n in names)
        budget = {n: max(1, round(args.total * WEIGHTS[n] / weight)) for n in names}
    else:
        budget = dict.fromkeys(names, args.iterations)
    started = time.perf_counter()
    results: list[dict[str, Any]] = plain(names, budget, args)
    if args.atheris:
        try:
            importlib.import_module("atheris")
        except ImportError:
            print("atheris is not installed: plain mode only", file=sys.stderr)
        else:
            results += [atheris_run(n, budget[n], Path(args.out)) for n in names]
    wall = time.perf_counter() - started
    defects = 0
    total = 0
    for r in results:
        n = r.get("defects", 0)
        defects += (n if isinstance(n, int) else 0) + (1 if r.get("first_defect") else 0)
        total += int(r.get("inputs", 0))
        if args.json:
            print(json.dumps(r))
            continue
        if r["mode"] == "plain":
            outcome = {
                k: v
                for k, v in r.items()
                if k not in ("target", "mode", "seconds", "defect_kinds", "examples", "inputs", "defects")
                and k != "stopped_early"
            }
            early = "  (stopped early: --max-seconds)" if r.get("stopped_early") else ""
            print(
                f"{r['target']:8s} plain   {r['inputs']:>8} inputs  defects {r['defects']}  outcomes {outcome}{early}"
            )
            for k, c in sorted(r["defect_kinds"].items(), key=lambda kv: -kv[1]):
                print(f"           {c:>6} x {k}\n                    e.g. {r['examples'][k]}")
        else:
            print(
                f"{r['target']:8s} atheris {r['inputs']:>8} inputs in {r['seconds']:>6} s  "
                f"coverage {r.get('coverage_edges')}  exit {r.get('exit')}  first defect: {r['first_defect']}"
            )
    if not args.json:
        print(f"total    {total} inputs in {wall:.0f} s on {args.workers} worker(s), {defects} contract violations")
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main())
