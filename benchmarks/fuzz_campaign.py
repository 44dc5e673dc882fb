#!/usr/bin/env python3
"""Bounded fuzz campaign over the config loader, the frame decoder and the candump parser.

Runs each target of ``fuzz/fuzz_targets.py`` for a fixed number of inputs and prints how many
were tried, the outcome mix and every distinct contract violation found (docs/hardening.md).

    python benchmarks/fuzz_campaign.py                      # plain mutator, 3000 inputs per target
    python benchmarks/fuzz_campaign.py --iterations 20000 --atheris   # + coverage-guided atheris runs
    python benchmarks/fuzz_campaign.py --json               # one JSON object per target

The plain mode needs nothing but the package; ``--atheris`` runs each harness in a subprocess
(``-runs=N``, crash artifacts under ``--out``) when atheris is installed.  Exit status 1 when a
defect was found.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fuzz"))

import fuzz_targets as ft  # type: ignore[import-not-found,unused-ignore]  # noqa: E402

TARGETS = {"config": ft.config_one, "decoder": ft.decoder_one, "candump": ft.candump_one}


def plain(name: str, iterations: int, seed: int) -> dict[str, object]:
    found: dict[str, int] = {}

    def on_defect(data: bytes, exc: ft.Defect) -> None:
        # group by the message with numbers and hex blobs blanked out
        key = re.sub(r"0x[0-9A-Fa-f]+|[0-9a-f]{8,}|\d+(\.\d+)?", "#", str(exc))
        key = re.split(r": ['\"]", key, maxsplit=1)[0][:90]
        found[key] = found.get(key, 0) + 1

    started = time.perf_counter()
    counts = ft.run_plain(TARGETS[name], ft.seed_corpus(name), iterations, seed, on_defect)
    seconds = time.perf_counter() - started
    return {
        "target": name,
        "mode": "plain",
        **counts,
        "seconds": round(seconds, 1),
        "inputs_per_s": round(counts["inputs"] / seconds),
        "defect_kinds": found,
    }


def atheris_run(name: str, runs: int, out: Path) -> dict[str, object]:
    out.mkdir(parents=True, exist_ok=True)
    corpus = Path(tempfile.mkdtemp(prefix=f"cvsi-corpus-{name}-"))
    for i, seed in enumerate(ft.seed_corpus(name)):
        (corpus / f"seed{i}").write_bytes(seed)
    cmd = [
        sys.executable,
        str(ROOT / "fuzz" / f"fuzz_{name}.py"),
        f"-runs={runs}",
        f"-artifact_prefix={out}/{name}-",
        "-rss_limit_mb=2048",
        "-timeout=10",
        str(corpus),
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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=3000, help="inputs per target (default 3000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", default="config,decoder,candump")
    ap.add_argument("--atheris", action="store_true", help="also run the coverage-guided atheris harnesses")
    ap.add_argument("--out", default=str(ROOT / "out" / "fuzz"), help="atheris crash artifacts (default out/fuzz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    results = []
    for name in args.targets.split(","):
        results.append(plain(name, args.iterations, args.seed))
        if args.atheris:
            try:
                importlib.import_module("atheris")
            except ImportError:
                print("atheris is not installed: plain mode only", file=sys.stderr)
            else:
                results.append(atheris_run(name, args.iterations, Path(args.out)))
    defects = 0
    for r in results:
        if args.json:
            print(json.dumps(r))
            continue
        if r["mode"] == "plain":
            kinds = r["defect_kinds"]
            assert isinstance(kinds, dict)
            outcome = {
                k: v
                for k, v in r.items()
                if k not in ("target", "mode", "seconds", "inputs_per_s", "defect_kinds", "inputs", "defects")
            }
            print(
                f"{r['target']:8s} plain   {r['inputs']:>7} inputs in {r['seconds']:>6} s "
                f"({r['inputs_per_s']}/s)  defects {r['defects']}  outcomes {outcome}"
            )
            for k, n in sorted(kinds.items(), key=lambda kv: -kv[1]):
                print(f"           {n:>6} x {k}")
        else:
            print(
                f"{r['target']:8s} atheris {r['inputs']:>7} inputs in {r['seconds']:>6} s  "
                f"coverage {r['coverage_edges']}  exit {r['exit']}  first defect: {r['first_defect']}"
            )
        n = r.get("defects", 0)
        defects += (n if isinstance(n, int) else 0) + (1 if r.get("first_defect") else 0)
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main())
