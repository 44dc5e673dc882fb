"""Every input format replays to the same outputs as the candump original.

BLF, ASC (python-can's writers), MF4 (asammdf, through python-can's MF4 writer), candump
``.gz`` and ``.zst``: converted from one simulated candump log, each gives the same per-tick
values and the same episodes, in ``cvsi-can replay`` and in ``cvsi-can fleet``.  Only the
clock could differ, by one constant: ASC keeps its start time to the millisecond (so the drive
here starts on a whole second).
"""

from __future__ import annotations

import csv
import gzip
import subprocess
import sys
from pathlib import Path

import can
import pytest

from cvsi_can.config import load_config
from cvsi_can.fleet.dataset import read_dataset
from cvsi_can.fleet.inputs import LogSpec
from cvsi_can.fleet.job import run_fleet
from cvsi_can.fleet.task import TaskOptions
from cvsi_can.io.candump import iter_frames
from cvsi_can.sim import simulate_drive, write_log

BIN = Path(sys.executable).parent
EPOCH = 1767600000.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("formats")
    src = root / "drive.log"
    # a break-away drive: unstable episodes to compare, not only quiet ticks
    d = simulate_drive(load_config(None, "default"), "breakaway", duration=6.0, seed=2)
    # first frame on a whole second: ASC's header keeps its start to the millisecond only, and
    # the monitor's float arithmetic is not bit-for-bit invariant under a shift of the clock
    write_log(src, d.frames, channel="can0", time_offset=EPOCH - d.frames[0].timestamp)
    msgs = [
        can.Message(
            timestamp=f.timestamp_us / 1e6,
            arbitration_id=f.arbitration_id,
            data=f.data,
            is_extended_id=f.is_extended_id,
            channel=0,
        )
        for _, _, f in iter_frames(src)
    ]
    out = {"candump": src}
    for suffix in ("blf", "asc"):
        p = root / f"drive.{suffix}"
        with can.Logger(str(p)) as w:
            for m in msgs:
                w.on_message_received(m)
        out[suffix] = p
    if can.io.mf4.MF4Writer is not None:  # type: ignore[attr-defined]
        pytest.importorskip("asammdf")
        p = root / "drive.mf4"
        with can.MF4Writer(str(p)) as w:
            for m in msgs:
                w.on_message_received(m)
        out["mf4"] = p
    gz = root / "drive.log.gz"
    gz.write_bytes(gzip.compress(src.read_bytes()))
    out["gz"] = gz
    zstandard = pytest.importorskip("zstandard")
    zst = root / "drive.log.zst"
    zst.write_bytes(zstandard.ZstdCompressor().compress(src.read_bytes()))
    out["zst"] = zst
    return out


def _csv(path: Path, tmp: Path) -> list[list[str]]:
    out = tmp / (path.name + ".csv")
    subprocess.run(
        [str(BIN / "cvsi-can"), "replay", str(path), "--csv", str(out)], check=True, capture_output=True, timeout=60
    )
    with open(out, newline="") as fh:
        return list(csv.reader(fh))


def _shift(a: list[float], b: list[float]) -> float:
    """The one constant by which clock ``b`` differs from ``a`` (fails if it is not constant)."""
    assert len(a) == len(b)
    d = round(b[0] - a[0], 6)
    assert abs(d) < 1.0
    for x, y in zip(a, b, strict=True):
        assert round(y - x, 6) == d
    return d


@pytest.mark.parametrize("fmt", ["blf", "asc", "mf4", "gz", "zst"])
def test_replay_of_a_converted_log_equals_the_candump_original(logs: dict[str, Path], fmt: str, tmp_path: Path) -> None:
    if fmt not in logs:
        pytest.skip(f"no {fmt} writer")
    ref = _csv(logs["candump"], tmp_path)
    got = _csv(logs[fmt], tmp_path)
    assert got[0] == ref[0]
    assert _shift([float(r[0]) for r in ref[1:]], [float(r[0]) for r in got[1:]]) == 0.0
    assert [r[1:] for r in got[1:]] == [r[1:] for r in ref[1:]]
    assert any(r[6] == "5" for r in ref[1:]), "the drive should break away"


def test_fleet_of_every_format_gives_the_same_ticks_and_events(logs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    specs = [LogSpec(str(p), fmt) for fmt, p in logs.items()]
    res = run_fleet(specs, TaskOptions(str(out), ticks=True), sequential=True)
    assert [r.status for r in res.results] == ["done"] * len(specs), [r.message for r in res.results]
    ticks = read_dataset(str(out), "ticks").to_pylist()
    events = read_dataset(str(out), "events").to_pylist()
    by_v = {v: [t for t in ticks if t["vehicle"] == v] for v in logs}
    ev_v = {v: sorted((e for e in events if e["vehicle"] == v), key=lambda e: e["seq"]) for v in logs}
    ref_t, ref_e = by_v["candump"], ev_v["candump"]
    assert any(e["kind"] == "unstable" for e in ref_e)
    fields = ("speed", "steering_wheel_angle", "yaw_rate", "lateral_accel", "vch2", "cvsi", "valid")
    for v in logs:
        shift = _shift([t["time"] for t in ref_t], [t["time"] for t in by_v[v]])
        assert [tuple(t[f] for f in fields) for t in by_v[v]] == [tuple(t[f] for f in fields) for t in ref_t], v
        efields = ("kind", "ticks", "cvsi", "speed", "yaw_rate", "vch2", "inputs")
        assert [tuple(e[f] for f in efields) for e in ev_v[v]] == [tuple(e[f] for f in efields) for e in ref_e], v
        for e, r in zip(ev_v[v], ref_e, strict=True):
            assert round((e["start"] - r["start"]).total_seconds(), 6) == shift
    fmts = {r["vehicle"]: r["format"] for r in read_dataset(str(out), "logs").to_pylist()}
    assert fmts == {
        "candump": "candump",
        "blf": "blf",
        "asc": "asc",
        "gz": "candump.gz",
        "zst": "candump.zst",
        **({"mf4": "mf4"} if "mf4" in logs else {}),
    }
