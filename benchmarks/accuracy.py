"""Regenerate the per-seed accuracy tables of docs/accuracy.md (offline, per class, input stalls, real time).

Runs, with the default profile (a real car; the monitor's profile off it, as ``cvsi-can bench``):

1. every scenario, seeds 0..4, monitor core on the drive clock (``cvsi-can bench --offline``):
   deterministic — the same code gives the same table on any machine;
2. the stable scenarios again with 8 input stalls of 50 ms per drive (``--stalls 8``);
3. every scenario once in real time, the daemon on python-can's virtual bus
   (``cvsi-can bench``): latency and jitter, which depend on the machine's load.

    python benchmarks/accuracy.py [--seeds 5] [--no-realtime] [-o docs/accuracy.md]

Prints the tables and writes them between the ``<!-- accuracy:NAME -->`` markers of the
output file (the prose around them is kept).  It never writes the README.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

from cvsi_can.bench import (
    Score,
    class_table,
    format_table,
    run_offline,
    run_profile,
    run_realtime,
    score_drive,
    summary_table,
)
from cvsi_can.config import load_config
from cvsi_can.sim import SCENARIOS, SensorParams, simulate_drive

ROOT = Path(__file__).resolve().parents[1]


def _drives(names: list[str], seeds: range, sensors: SensorParams, realtime: bool) -> list[Score]:
    cfg = load_config(None, "default")
    scores = []
    for name in names:
        for seed in seeds:
            drive = simulate_drive(cfg, name, seed=seed, sensors=sensors)
            monitor = run_profile(cfg, name, seed)  # the monitor's profile is off the car, as in `bench`
            if realtime:
                outputs, stats = run_realtime(drive, monitor)
                rt = stats.summary()
            else:
                outputs, rt = run_offline(drive, monitor), {}
            scores.append(score_drive(drive, outputs, cfg, realtime=rt))
            print(f"  {name} seed {seed}", file=sys.stderr)
    return scores


def _replace(text: str, name: str, table: str) -> str:
    pattern = re.compile(rf"(<!-- accuracy:{name} -->\n)(?:.*?\n)?(<!-- /accuracy:{name} -->)", re.S)
    if not pattern.search(text):
        return text + f"\n<!-- accuracy:{name} -->\n{table}\n<!-- /accuracy:{name} -->\n"
    return pattern.sub(lambda m: m.group(1) + table + "\n" + m.group(2), text, count=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("-o", "--output", default=str(ROOT / "docs" / "accuracy.md"))
    args = ap.parse_args()
    t0 = time.monotonic()
    names = list(SCENARIOS)
    stable = [n for n, s in SCENARIOS.items() if s.stable]
    offline = _drives(names, range(args.seeds), SensorParams(), realtime=False)
    stalls = _drives(stable, range(args.seeds), SensorParams(stalls=8), realtime=False)
    tables = {
        "offline": summary_table(offline),
        "classes": class_table(offline),
        "stalls": summary_table(stalls),
    }
    if not args.no_realtime:
        tables["realtime"] = format_table(_drives(names, range(1), SensorParams(), realtime=True))
    out = Path(args.output)
    text = out.read_text(encoding="utf-8") if out.exists() else "# Accuracy\n"
    for name, table in tables.items():
        print(f"\n{name}:\n{table}")
        text = _replace(text, name, table)
    out.write_text(text, encoding="utf-8")
    # the README is not this script's to write: it says where its table comes from
    print(f"\nwrote {out} in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
