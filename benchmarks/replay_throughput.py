"""Replay throughput against the obvious baseline, on three kinds of log, in one run.

Builds (in a temp dir, or ``--keep DIR``) three candump logs of about ``--frames`` lines each:

* **bench** — the default bus (dbc/cvsi.dbc): 10 % the profile's inputs at their DBC rates
  (SteeringWheel and ESP_Sensors at 100 Hz, WheelSpeeds at 50 Hz, a gentle slalom with valid
  CRCs and alive counters), 90 % unrelated 8-byte frames on 40 other IDs at random instants;
* **mix** — 42 simulated drives (every scenario of :mod:`cvsi_can.sim` at seeds 0-2, one
  after the other) with background traffic on 40 other IDs (about 14 % relevant), repeated
  and time-shifted up to the size;
* **rav4** — the RAV4 recording (tests/files/rav4, 53,800 frames, about 28 % relevant)
  repeated and time-shifted (``--profile toyota-rav4``).

On each log, side by side:

1. **baseline**: python-can ``can.LogReader`` + cantools ``decode_message`` on every frame
   of the profile's IDs (no monitor at all), in a child process;
2. **replay**: ``cvsi-can replay LOG -o OUT.log`` in a child process, and again with
   ``--csv OUT.csv``.

Every figure is the child's CPU time (user + system, from the reaped children's rusage: on
a shared machine other jobs inflate wall time more than CPU time); children import from byte
code, as an installed package does (``ENV``). **End to end** is the whole child, start-up
included; **in-loop** is the time inside the loop (the baseline's ``for msg in LogReader``,
the replay's ``replay_file``). The ratio columns are baseline / replay of the same run.
``us/tick`` is the replay's in-loop CPU per output tick (parse, decode, core, output: all of
it); ``csv us/tick`` is (in-loop with --csv - without) / ticks. Peak RSS is the replay
child's ``VmHWM``.

    python benchmarks/replay_throughput.py                       # 2 M frames per log
    python benchmarks/replay_throughput.py --frames 300000 --logs bench,rav4
    python benchmarks/replay_throughput.py --memory 1000000,20000000   # peak RSS against length
    python benchmarks/replay_throughput.py --startup             # start-up CPU and import time only
    python benchmarks/replay_throughput.py --repeat 3            # each side 3 times, interleaved: medians
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cvsi_can.crc import TABLE  # noqa: E402

DBC = ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"
RAV4_DBC = ROOT / "cvsi_can" / "dbc" / "toyota_rav4.dbc"
RAV4_LOG = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"
SWA_ID, ESP_ID, WHEEL_ID = 0xC2, 0x130, 0x1A0
RAV4_IDS = (0x24, 0x25, 0xAA)
RELEVANT_RATE = 250.0  # frames/s of the three input messages
I_ST, L, VCH2 = 13.5, 2.73, 624.96
_HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
_CRC = np.asarray(TABLE, dtype=np.uint8)
LINE = 46  # "(1700000000.000000) can0 123#0011223344556677\n"
T0_US = 1_700_000_000_000_000
# background IDs: none of the default profile's, nor its output (0x3E0)
POOL = np.array([i for i in range(0x080, 0x7F0, 0x2B) if i not in (SWA_ID, ESP_ID, WHEEL_ID, 0x3E0)][:40])


# --------------------------------------------------------------------------- logs


def _crc(payload: np.ndarray, data_id: int) -> np.ndarray:
    crc = np.full(payload.shape[0], _CRC[0xFF ^ (data_id & 0xFF)], dtype=np.uint8)
    crc = _CRC[crc ^ np.uint8(data_id >> 8)]
    for j in range(1, 8):
        crc = _CRC[crc ^ payload[:, j]]
    return crc ^ np.uint8(0xFF)


def _le16(payload: np.ndarray, byte: int, raw: np.ndarray) -> None:
    r = raw.astype(np.int64) & 0xFFFF
    payload[:, byte] = r & 0xFF
    payload[:, byte + 1] = r >> 8


def _input_frames(k0: int, k1: int, t0_us: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The three input messages for 10 ms slots k0..k1-1 (little-endian layout of cvsi.dbc)."""
    k = np.arange(k0, k1, dtype=np.int64)
    t = k * 0.01
    v = 20.0 + 5.0 * np.sin(2 * math.pi * t / 60.0)
    delta = 0.3 * np.sin(2 * math.pi * t / 8.0)  # rad at the steering wheel, a slow slalom
    yaw = (v / (I_ST * L)) / (1.0 + v * v / VCH2) * delta + rng.normal(0, 0.002, k.size)
    ay = v * yaw
    out_t, out_id, out_pl = [], [], []
    swa = np.zeros((k.size, 8), np.uint8)
    swa[:, 1] = (k & 0xF).astype(np.uint8)
    _le16(swa, 2, np.round(np.degrees(delta) / 0.1))
    swa[:, 0] = _crc(swa, SWA_ID)
    out_t.append(t0_us + k * 10_000 + 1100)
    out_id.append(np.full(k.size, SWA_ID))
    out_pl.append(swa)
    esp = np.zeros((k.size, 8), np.uint8)
    esp[:, 1] = (k & 0xF).astype(np.uint8)
    _le16(esp, 2, np.round(np.degrees(yaw) / 0.01))
    _le16(esp, 4, np.round(ay / 0.001))
    esp[:, 0] = _crc(esp, ESP_ID)
    out_t.append(t0_us + k * 10_000 + 2300)
    out_id.append(np.full(k.size, ESP_ID))
    out_pl.append(esp)
    even = k[k % 2 == 0]
    ve = v[k % 2 == 0]
    raw = np.round(ve * 3.6 / 0.05).astype(np.uint64) & np.uint64(0x1FFF)
    word = np.zeros(even.size, np.uint64)
    word |= ((even // 2) & 0xF).astype(np.uint64) << np.uint64(8)
    for shift in (12, 25, 38, 51):
        word |= raw << np.uint64(shift)
    wheel = word.view(np.uint8).reshape(-1, 8).copy()
    wheel[:, 0] = _crc(wheel, WHEEL_ID)
    out_t.append(t0_us + even * 10_000 + 4700)
    out_id.append(np.full(even.size, WHEEL_ID))
    out_pl.append(wheel)
    return np.concatenate(out_t), np.concatenate(out_id), np.concatenate(out_pl)


def _format(ts_us: np.ndarray, ids: np.ndarray, payload: np.ndarray) -> bytes:
    """candump -L lines of 8-byte standard frames on can0 (vectorized)."""
    n = ts_us.size
    m = np.empty((n, LINE), np.uint8)
    sec, us = np.divmod(ts_us, 1_000_000)
    m[:, 0] = ord("(")
    for j in range(10):
        m[:, 1 + j] = 48 + (sec // 10 ** (9 - j)) % 10
    m[:, 11] = ord(".")
    for j in range(6):
        m[:, 12 + j] = 48 + (us // 10 ** (5 - j)) % 10
    m[:, 18:25] = np.frombuffer(b") can0 ", np.uint8)
    for j in range(3):
        m[:, 25 + j] = _HEX[(ids >> (4 * (2 - j))) & 0xF]
    m[:, 28] = ord("#")
    m[:, 29:45:2] = _HEX[payload >> 4]
    m[:, 30:46:2] = _HEX[payload & 0xF]
    m[:, 45] = ord("\n")
    return m.tobytes()


def generate(path: Path, frames: int, relevant_share: float = 0.10, seed: int = 1) -> float:
    """The benchmark log; returns its duration in s.  Bounded memory (1 M frames at a time)."""
    rng = np.random.default_rng(seed)
    slots = round(frames * relevant_share / RELEVANT_RATE * 100)  # 10 ms slots
    per_slot_other = frames / slots - 2.5
    block = max(1, int(1_000_000 / (per_slot_other + 2.5)))
    written = 0
    with path.open("wb") as fh:
        for k0 in range(0, slots, block):
            k1 = min(slots, k0 + block)
            t_in, id_in, pl_in = _input_frames(k0, k1, T0_US, rng)
            target = round(frames * (k1 / slots)) - written - t_in.size
            n_other = max(0, target)
            t_other = T0_US + k0 * 10_000 + np.sort(rng.integers(0, (k1 - k0) * 10_000, n_other))
            id_other = rng.choice(POOL, n_other)
            pl_other = rng.integers(0, 256, (n_other, 8), dtype=np.uint8)
            ts = np.concatenate((t_in, t_other))
            ids = np.concatenate((id_in, id_other))
            pl = np.concatenate((pl_in, pl_other))
            order = np.argsort(ts, kind="stable")
            fh.write(_format(ts[order], ids[order], pl[order]))
            written += ts.size
    return slots / 100.0


def generate_mix(path: Path, frames: int, relevant_share: float = 0.14, seeds: int = 3) -> float:
    """42 simulated drives one after the other (every scenario at seeds 0..seeds-1), background
    traffic on POOL, repeated and time-shifted up to ``frames`` lines; returns the duration in s."""
    from cvsi_can.config import load_config
    from cvsi_can.sim import SCENARIOS, simulate_drive

    cfg = load_config(None, "default")
    rng = np.random.default_rng(7)
    ts_l, id_l, pl_l = [], [], []
    t_off = 0
    for seed in range(seeds):
        for name in SCENARIOS:
            drive = simulate_drive(cfg, name, seed=seed)
            fr = [f for f in drive.frames if len(f.data) == 8 and not f.is_extended_id]
            ts = np.array([round(f.timestamp * 1e6) for f in fr], np.int64) + t_off
            ts_l.append(ts)
            id_l.append(np.array([f.arbitration_id for f in fr], np.int64))
            pl_l.append(np.frombuffer(b"".join(f.data for f in fr), np.uint8).reshape(-1, 8))
            t_off = int(ts[-1]) + 100_000  # 0.1 s between drives (within --max-gap)
    ts_in, id_in, pl_in = np.concatenate(ts_l), np.concatenate(id_l), np.concatenate(pl_l)
    span = t_off
    n_other = round(ts_in.size * (1 - relevant_share) / relevant_share)
    t_other = np.sort(rng.integers(0, span, n_other))
    ts = np.concatenate((ts_in, t_other))
    ids = np.concatenate((id_in, rng.choice(POOL, n_other)))
    pl = np.concatenate((pl_in, rng.integers(0, 256, (n_other, 8), dtype=np.uint8)))
    order = np.argsort(ts, kind="stable")
    ts, ids, pl = ts[order], ids[order], pl[order]
    written = 0
    rep = 0
    with path.open("wb") as fh:
        while written < frames:
            take = min(ts.size, frames - written)
            fh.write(_format(T0_US + rep * span + ts[:take], ids[:take], pl[:take]))
            written += take
            rep += 1
    return (rep - 1) * span / 1e6 + float(ts[take - 1]) / 1e6


def generate_rav4(path: Path, frames: int) -> float:
    """The RAV4 recording repeated, each copy shifted to follow the last; returns the duration in s."""
    lines = RAV4_LOG.read_bytes().splitlines()
    ts = np.array([int(x[1 : x.index(b")")].replace(b".", b"")) for x in lines], np.int64)
    rest = [x[x.index(b")") :] for x in lines]
    step = int(ts[-1] - ts[0]) + 11_000  # one 89 Hz cycle after the last frame
    written = 0
    rep = 0
    with path.open("wb") as fh:
        while written < frames:
            take = min(len(lines), frames - written)
            base = ts[:take] - ts[0] + T0_US + rep * step
            sec, us = np.divmod(base, 1_000_000)
            fh.write(
                b"".join(
                    b"(%d.%06d%s\n" % (s, u, r) for s, u, r in zip(sec.tolist(), us.tolist(), rest[:take], strict=True)
                )
            )
            written += take
            rep += 1
    return ((rep - 1) * step + int(ts[take - 1] - ts[0])) / 1e6


# --------------------------------------------------------------------------- children

_BASELINE = """
import sys, time
t = time.process_time()
import can, cantools
db = cantools.database.load_file(sys.argv[2])
ids = {int(x) for x in sys.argv[3].split(",")}
n = rel = 0
t = time.process_time()
for msg in can.LogReader(sys.argv[1]):
    n += 1
    if msg.arbitration_id in ids:
        db.decode_message(msg.arbitration_id, msg.data)
        rel += 1
loop = time.process_time() - t
print(n, rel, loop)
"""

# cvsi-can replay as installed, with replay_file timed (the in-loop figure) and VmHWM at exit
_REPLAY = """
import json, os, sys, time
import cvsi_can.replay as r
_orig = r.replay_file
_t = []
def _timed(*a, **k):
    t = time.process_time()
    s = _orig(*a, **k)
    _t.append((time.process_time() - t, s.frames, s.ticks))
    return s
r.replay_file = _timed
from cvsi_can.cli import main
rc = main(sys.argv[2:])
hwm = next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:"))
with open(sys.argv[1], "w") as fh:
    json.dump({"rc": rc, "loop": _t, "hwm_kb": hwm}, fh)
"""


# children import as an installed package does: from byte code (pip writes it at install; a
# PYTHONDONTWRITEBYTECODE=1 shell would recompile every module on every start), kept out of
# the source tree
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
ENV["PYTHONPYCACHEPREFIX"] = os.path.join(tempfile.gettempdir(), "cvsi-replay-bench-pycache")


def run_child(argv: list[str]) -> tuple[str, float]:
    """Run a child python; (its stdout, its CPU seconds: user + system, from the rusage of the
    reaped children before and after)."""
    import resource

    def cpu() -> float:
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        return ru.ru_utime + ru.ru_stime

    before = cpu()
    p = subprocess.Popen([sys.executable, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, env=ENV)
    out, err = p.communicate()
    if p.returncode:
        raise RuntimeError(f"{argv[:3]} failed ({p.returncode}): {err.decode()[-2000:]}")
    return out.decode(), cpu() - before


def baseline(log: Path, dbc: Path, ids: tuple[int, ...]) -> dict[str, Any]:
    out, cpu = run_child(["-c", _BASELINE, str(log), str(dbc), ",".join(map(str, ids))])
    n, rel, loop = out.split()
    return {"frames": int(n), "relevant": int(rel), "loop": float(loop), "total": cpu}


def replay(log: Path, profile: str, work: Path, csv: bool, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    stats = work / "stats.json"
    args = ["replay", str(log), "--profile", profile, "-o", str(work / "out.log"), "--no-progress", *extra]
    if csv:
        args += ["--csv", str(work / "out.csv")]
    _, cpu = run_child(["-c", _REPLAY, str(stats), *args])
    d = json.loads(stats.read_text())
    loop, frames, ticks = d["loop"][0]
    return {"frames": frames, "ticks": ticks, "loop": loop, "total": cpu, "hwm_mb": d["hwm_kb"] / 1024}


def startup(work: Path) -> None:
    """CPU of ``cvsi-can replay`` on a 200-line log, and whether python-can / cantools were imported."""
    tiny = work / "tiny.log"
    tiny.write_bytes(b"".join(RAV4_LOG.read_bytes().splitlines(keepends=True)[:200]))
    # the default profile's plans too (the table's replays then all start from a warm cache)
    run_child(
        ["-m", "cvsi_can", "replay", str(tiny), "--profile", "default", "--allow-empty", "-o", str(work / "t.out")]
    )
    for label in ("first run (builds the plan cache)", "next run"):
        _, cpu = run_child(
            ["-m", "cvsi_can", "replay", str(tiny), "--profile", "toyota-rav4", "-o", str(work / "t.out")]
        )
        print(f"start-up  cvsi-can replay of a 200-line candump log, {label}: {cpu:.3f} s CPU")
    probe = (
        "import sys; from cvsi_can.cli import main; main(sys.argv[1:]);"
        "print(' '.join(m for m in ('can', 'cantools', 'pandas', 'asammdf') if m in sys.modules) or '-')"
    )
    out, _ = run_child(["-c", probe, "replay", str(tiny), "--profile", "toyota-rav4", "-o", str(work / "t.out")])
    print(f"          modules of python-can/cantools imported by it: {out.strip()}")
    args = ["replay", str(tiny), "--profile", "toyota-rav4", "-o", str(work / "t.out")]
    r = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "cvsi_can", *args], capture_output=True, text=True, cwd=ROOT, env=ENV
    )
    top = []
    for line in r.stderr.splitlines():
        parts = line.removeprefix("import time:").split("|")
        if len(parts) == 3 and parts[1].strip().isdigit() and not parts[2].startswith("  "):
            top.append((int(parts[1]), parts[2].strip()))  # a top-level import: (cumulative us, name)
    top.sort(reverse=True)
    print(
        "          -X importtime, largest top-level imports (ms): "
        + ", ".join(f"{n} {c / 1000:.0f}" for c, n in top[:6])
    )


def _core_kind() -> str:
    from cvsi_can import core

    return "compiled (mypyc)" if not core.__file__.endswith(".py") else "pure Python"


LOGS = {
    "bench": ("benchmark log (10 % inputs)", "default", DBC, (SWA_ID, ESP_ID, WHEEL_ID)),
    "mix": ("42 simulated drives + background (14 %)", "default", DBC, (SWA_ID, ESP_ID, WHEEL_ID)),
    "rav4": ("RAV4 recording repeated (28 %)", "toyota-rav4", RAV4_DBC, RAV4_IDS),
}


def build(kind: str, path: Path, frames: int) -> float:
    if kind == "bench":
        return generate(path, frames)
    if kind == "mix":
        return generate_mix(path, frames)
    return generate_rav4(path, frames)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2_000_000, help="lines per log (default 2 M)")
    ap.add_argument("--logs", default="bench,mix,rav4", help="which logs: bench, mix, rav4 (comma-separated)")
    ap.add_argument("--no-csv", action="store_true", help="skip the --csv runs")
    ap.add_argument("--memory", default="", help="also: peak RSS at these line counts (bench log, 10 Hz)")
    ap.add_argument("--startup", action="store_true", help="only the start-up figures")
    ap.add_argument("--keep", metavar="DIR", help="generate into DIR and keep (and reuse) the logs")
    ap.add_argument("--repeat", type=int, default=1, help="run each side N times, interleaved; medians (default 1)")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="cvsi-replay-bench-") if not args.keep else None
    work = Path(args.keep) if args.keep else Path(tmp.name)  # type: ignore[union-attr]
    work.mkdir(parents=True, exist_ok=True)
    try:
        print(f"core: {_core_kind()}; CPU seconds of each child process (user + system)")
        startup(work)
        if args.startup:
            return 0
        rows = []
        for kind in [k.strip() for k in args.logs.split(",") if k.strip()]:
            label, profile, dbc, ids = LOGS[kind]
            log = work / f"{kind}-{args.frames}.log"
            if not log.exists():
                t = time.perf_counter()
                dur = build(kind, log, args.frames)
                print(f"log {kind}: {label}, {log.stat().st_size / 1e6:.0f} MB, {dur:.0f} s"
                      f" (built in {time.perf_counter() - t:.1f} s)")  # fmt: skip
            # --repeat: the three runs interleaved N times, each figure the median of its N (on a
            # shared machine one run of the baseline moved by 30 % between two runs of this script)
            runs: list[tuple[dict[str, Any], dict[str, Any], dict[str, Any] | None]] = []
            for _ in range(args.repeat):
                b = baseline(log, dbc, ids)
                r = replay(log, profile, work, csv=False)
                c = None if args.no_csv else replay(log, profile, work, csv=True)
                assert r["frames"] == b["frames"], (r, b)
                runs.append((b, r, c))
            b, r = _median([x[0] for x in runs]), _median([x[1] for x in runs])
            c = None if args.no_csv else _median([x[2] for x in runs if x[2] is not None])
            if args.repeat > 1:
                e2e = sorted(x[0]["total"] / x[1]["total"] for x in runs)
                print(f"log {kind}: e2e x of each of the {args.repeat} interleaved pairs: "
                      + ", ".join(f"{v:.1f}" for v in e2e))  # fmt: skip
            rows.append((kind, b, r, c))
        print()
        head = (
            f"{'log':6} {'frames':>9} {'rel %':>5} {'ticks':>8} | {'baseline s':>10} {'(loop)':>7} |"
            f" {'replay s':>8} {'(loop)':>7} {'e2e x':>6} {'loop x':>6} {'us/tick':>7} |"
            f" {'+csv s':>7} {'e2e x':>6} {'csv us/tick':>11} | {'RSS MB':>6}"
        )
        print(head)
        print("-" * len(head))
        for kind, b, r, c in rows:
            n = b["frames"]
            per_tick = r["loop"] / r["ticks"] * 1e6
            line = (
                f"{kind:6} {n:>9,} {100 * b['relevant'] / n:>5.1f} {r['ticks']:>8,} |"
                f" {b['total']:>10.2f} {b['loop']:>7.2f} | {r['total']:>8.2f} {r['loop']:>7.2f}"
                f" {b['total'] / r['total']:>6.1f} {b['loop'] / r['loop']:>6.1f} {per_tick:>7.2f} |"
            )
            if c is not None:
                dt = (c["loop"] - r["loop"]) / r["ticks"] * 1e6
                line += f" {c['total']:>7.2f} {b['total'] / c['total']:>6.1f} {dt:>11.2f} |"
            else:
                line += f" {'-':>7} {'-':>6} {'-':>11} |"
            print(line + f" {max(r['hwm_mb'], c['hwm_mb'] if c else 0):>6.1f}")
        print("e2e x = baseline end to end / replay end to end (start-up included); loop x = in-loop ratio;")
        print("us/tick = replay in-loop CPU per output tick (everything: parse, decode, core, output)")
        sizes = [int(x) for x in args.memory.split(",") if x.strip()]
        if sizes:  # the 10 Hz config's plans first (a cold cache imports cantools: +90 MB)
            rate10 = ["--config", str(_rate10(work)), "--allow-empty", "-o", str(work / "t.out")]
            run_child(["-m", "cvsi_can", "replay", str(work / "tiny.log"), *rate10])
        for size in sizes:
            p = work / f"mem{size}.log"
            if not p.exists():
                generate(p, size, seed=2)
            m = replay(p, "default", work, csv=False, extra=("--config", str(_rate10(work))))
            print(f"memory    {m['frames']:>11,} lines: peak RSS {m['hwm_mb']:7.1f} MB ({m['total']:.1f} s CPU, 10 Hz)")
    finally:
        if tmp is not None:
            tmp.cleanup()
    return 0


def _median(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per field, the median of the runs' figures (counts are equal across runs)."""
    import statistics

    return {k: statistics.median(run[k] for run in runs) for k in runs[0]}


def _rate10(work: Path) -> Path:
    p = work / "rate10.toml"
    p.write_text('profile = "default"\n[loop]\nrate = 10.0\n')
    return p


if __name__ == "__main__":
    sys.exit(main())
