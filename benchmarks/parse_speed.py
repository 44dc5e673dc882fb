"""Parse speed: the vectorized candump reader now against the one of another revision, per line.

For each log, the two readers (this tree's ``cvsi_can/io/candump.py`` and the same file at
``--against``, default ``c8d9b9d``: the tree before the row-word parse) run alternately,
best of ``--repeat`` CPU times (user + system: page faults count), in µs per line:

* **parse** — ``_parse_block`` on the log's blocks held in memory, and the payload of the
  profile's rows read as the replay reads it (``payload_rows``; before: ``payload[rows]``);
* **read** — the whole ``iter_chunks`` loop over the file (reading, block assembly, parse)
  with the same payload reads: what ``cvsi-can replay`` spends before decoding.

Also the minor page faults per 1000 lines of the *read* loop: in this VM a fresh page costs
more than parsing the bytes on it.  The default logs are the 500 k-line ones that
``benchmarks/replay_throughput.py --frames 500000 --keep /tmp/rtlogs`` builds; any candump
log can be given (``NAME=PROFILE=PATH`` or a path, read with the default profile)::

    python benchmarks/parse_speed.py
    python benchmarks/parse_speed.py --repeat 7 /tmp/rtlogs/rav4-500000.log=toyota-rav4
"""

from __future__ import annotations

import argparse
import importlib.util
import resource
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from cvsi_can.config import load_config
from cvsi_can.io import candump
from cvsi_can.io.dbc import Decoder

ROOT = Path(__file__).resolve().parents[1]
BEFORE = "c8d9b9d"
DEFAULT_LOGS = (
    ("bench", "default", "/tmp/rtlogs/bench-500000.log"),
    ("mix", "default", "/tmp/rtlogs/mix-500000.log"),
    ("rav4", "toyota-rav4", "/tmp/rtlogs/rav4-500000.log"),
)


def load_revision(rev: str, work: Path) -> ModuleType:
    """``cvsi_can/io/candump.py`` at ``rev``, importable beside this tree's (as cvsi_can.io._candump_REV)."""
    src = subprocess.run(
        ["git", "show", f"{rev}:cvsi_can/io/candump.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    path = work / "candump_before.py"
    path.write_text(src)
    name = f"cvsi_can.io._candump_{rev}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def cpu() -> tuple[float, int]:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime, r.ru_minflt


def blocks_of(path: Path) -> list[bytes]:
    data = path.read_bytes()
    out, i = [], 0
    while i < len(data):
        j = data.rfind(b"\n", i, i + candump.DEFAULT_CHUNK_BYTES) + 1 or len(data)
        out.append(data[i:j])
        i = j
    return out


def payload_of(ch: Any, rows: np.ndarray) -> np.ndarray:
    read = getattr(ch, "payload_rows", None)
    return read(rows) if read is not None else ch.payload[rows]


def runners(mod: ModuleType, path: Path, keys: np.ndarray) -> dict[str, Callable[[], None]]:
    """The timed loops; which rows are the profile's is found beforehand (the replay's selection
    is not parsing)."""
    blocks = blocks_of(path)
    name = str(path)

    def parse_blocks() -> Iterator[Any]:
        channels: list[str] = []
        line = 1
        for b in blocks:
            ch = mod._parse_block(b, line, name, False, None, channels)
            line += ch.n_lines
            yield ch

    def relevant(chunks: Iterator[Any]) -> list[np.ndarray]:
        out = []
        for ch in chunks:
            key = ch.can_id.astype(np.int64) | ((ch.flags & candump.F_EXT).astype(np.int64) << 32)
            out.append(np.flatnonzero(np.isin(key, keys)))
        return out

    rows = {"parse": relevant(parse_blocks()), "read": relevant(mod.iter_chunks(path))}

    def parse() -> None:
        for ch, r in zip(parse_blocks(), rows["parse"], strict=True):
            payload_of(ch, r)

    def read() -> None:
        for ch, r in zip(mod.iter_chunks(path), rows["read"], strict=True):
            payload_of(ch, r)

    return {"parse": parse, "read": read}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="*", help="PATH, or PATH=PROFILE (default: the 500 k-line logs in /tmp/rtlogs)")
    ap.add_argument("--against", default=BEFORE, help=f"git revision of the reader to compare (default {BEFORE})")
    ap.add_argument("--repeat", type=int, default=5, help="best of N (default 5)")
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)  # (a stale compiled core says so; not used here)
    logs = []
    for spec in args.logs:
        p, _, profile = spec.partition("=")
        logs.append((Path(p).stem, profile or "default", p))
    if not logs:
        logs = [entry for entry in DEFAULT_LOGS if Path(entry[2]).exists()]
        if not logs:
            sys.exit("no logs: build them with benchmarks/replay_throughput.py --frames 500000 --keep /tmp/rtlogs")
    with tempfile.TemporaryDirectory() as tmp:
        before = load_revision(args.against, Path(tmp))
        print(f"µs per line, best of {args.repeat} (CPU: user + system); before = {args.against}, after = this tree")
        print(
            f"{'log':8s} {'lines':>8s} {'rel.':>5s}   {'parse before':>12s} {'after':>7s} {'ratio':>6s}"
            f"   {'read before':>12s} {'after':>7s} {'ratio':>6s}   faults/1k lines before/after"
        )
        for label, profile, p in logs:
            measure(label, profile, Path(p), before, args.repeat)


def measure(label: str, profile: str, path: Path, before: ModuleType, repeat: int) -> None:
    keys = np.array(sorted(Decoder(load_config(None, profile)).frame_ids), dtype=np.int64)
    n = sum(ch.n_lines for ch in candump.iter_chunks(path))
    rel = sum(int(np.isin(ch.can_id.astype(np.int64), keys).sum()) for ch in candump.iter_chunks(path))
    sides = {"before": runners(before, path, keys), "after": runners(candump, path, keys)}
    best: dict[tuple[str, str], float] = {}
    faults: dict[str, int] = {}
    for _ in range(repeat):
        for what in ("parse", "read"):
            for side, fns in sides.items():
                c0, f0 = cpu()
                fns[what]()
                c1, f1 = cpu()
                best[(side, what)] = min(best.get((side, what), float("inf")), c1 - c0)
                if what == "read":
                    faults[side] = min(faults.get(side, 1 << 62), f1 - f0)
    cols = []
    for what in ("parse", "read"):
        b, a = best[("before", what)], best[("after", what)]
        cols.append(f"{b / n * 1e6:12.4f} {a / n * 1e6:7.4f} {b / a:5.2f}x")
    print(
        f"{label:8s} {n:8d} {rel / n:5.0%}   {cols[0]}   {cols[1]}   "
        f"{faults['before'] * 1000 / n:8.1f} / {faults['after'] * 1000 / n:.1f}"
    )


if __name__ == "__main__":
    main()
