"""cvsi-can fleet with real parts: a `dask scheduler` and two `dask worker` processes on 127.0.0.1.

The fleet job pointed at them gives the same datasets as the embedded local cluster and the
same per-tick values and episodes as a sequential `cvsi-can replay` of each log (read from
its CSV and its CVSI_Status log, decoded with cantools: an independent path).  A worker
killed mid-job, and a job killed and restarted, end in the same final dataset.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cvsi_can.cli import main as cli_main
from cvsi_can.config import load_config
from cvsi_can.events import EpisodeBuilder, episodes
from cvsi_can.fleet.dataset import read_dataset
from cvsi_can.fleet.demo import generate_fleet
from cvsi_can.fleet.inputs import LogSpec, content_hash, default_vehicle, expand_inputs
from cvsi_can.fleet.job import batches, dask_client, run_fleet
from cvsi_can.fleet.schema import DATASETS, SCHEMA_VERSION
from cvsi_can.fleet.task import TaskOptions
from cvsi_can.sim import simulate_drive, write_log
from cvsi_can.types import Cvsi, TickOutput

pytest.importorskip("distributed")

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
DEADLINE = 60.0  # s: any wait on a process


# --------------------------------------------------------------------------- fixtures


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask(*args: str) -> subprocess.Popen[bytes]:
    exe = BIN / "dask" if (BIN / "dask").exists() else shutil.which("dask")
    assert exe, "the dask command (dask[distributed]) is not installed"
    cmd = [str(exe), *args]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


class Cluster:
    def __init__(self) -> None:
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen[bytes]] = []
        self.workers: list[subprocess.Popen[bytes]] = []

    def start(self, n_workers: int) -> None:
        self.procs.append(_dask("scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"))
        for _ in range(n_workers):
            self.add_worker()
        self.wait_workers(n_workers)

    def add_worker(self) -> subprocess.Popen[bytes]:
        # --no-nanny: the worker is this process, so killing it kills the worker (no restart)
        w = _dask("worker", self.address, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1")
        self.procs.append(w)
        self.workers.append(w)
        return w

    def client(self) -> object:
        from distributed import Client

        return Client(self.address, timeout="30s")

    def wait_workers(self, n: int) -> None:
        with self.client() as c:  # type: ignore[attr-defined]
            c.wait_for_workers(n, timeout=DEADLINE)

    def stop(self) -> None:
        for p in reversed(self.procs):
            _stop(p)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    c = Cluster()
    try:
        c.start(2)
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 vehicles × 2 drives of 4 s (default profile) and one RAV4 drive."""
    root = tmp_path_factory.mktemp("fleet")
    generate_fleet(str(root), vehicles=2, logs=2, duration=4.0, seed=3)
    rav = root / "rav4-01"
    rav.mkdir()
    d = simulate_drive(load_config(None, "toyota-rav4"), "slalom", duration=4.0, seed=5)
    write_log(rav / "drive-001.log", d.frames, channel="can0", time_offset=1767700000.0)
    return root


@pytest.fixture(scope="module")
def seq_out(fleet: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fleet's good logs through the tasks in this process (no Dask), with ticks."""
    out = tmp_path_factory.mktemp("seq") / "out"
    res = run_fleet(_specs(_good_paths(fleet)), TaskOptions(str(out), ticks=True), sequential=True)
    assert [r.status for r in res.results] == ["done"] * len(res.results)
    return out


def _bad_logs(fleet: Path, root: Path) -> tuple[Path, Path]:
    bad = root / "bad"
    bad.mkdir(exist_ok=True)
    good = sorted((fleet / "car-01").glob("*.log"))[0].read_text().splitlines()
    broken = bad / "broken.log"
    broken.write_text("\n".join([*good[:4], "(1767600000.100000) can0 0C2#12345", *good[4:50]]) + "\n")
    alien = bad / "alien.log"
    alien.write_text("".join(f"({1767600000 + k / 100:.6f}) can0 7E8#0102030405060708\n" for k in range(300)))
    return broken, alien


def _specs(paths: list[str]) -> list[LogSpec]:
    return [LogSpec(p, default_vehicle(p)) for p in paths]


def _good_paths(fleet: Path) -> list[str]:
    return [p for p, _ in expand_inputs([str(fleet)]) if "/bad/" not in p]


def _rows(out: Path, name: str) -> list[dict[str, object]]:
    key = {"logs": ("log_hash",), "events": ("log_hash", "seq"), "ticks": ("log_hash", "time"), "errors": ("path",)}
    rows = read_dataset(str(out), name).to_pylist()
    return sorted(rows, key=lambda r: tuple(str(r[k]) for k in key[name]))


# --------------------------------------------------------------------------- sequential reference


def _sequential(
    path: str, profile: str, tmp: Path
) -> tuple[list[dict[str, object]], list[tuple[str, int, int, int | None]], dict[str, float] | None]:
    """Per-tick rows, episodes (kind, start µs, end µs, class) and the last CVSI_Diag frame's
    signals (None without one) of `cvsi-can replay` of one log."""
    import cantools

    csv_out, log_out = tmp / "seq.csv", tmp / "seq.log"
    # the CLI's own entry point, in this process (a subprocess per log would only add start-up time)
    rc = cli_main(["replay", path, "--profile", profile, "--csv", str(csv_out), "-o", str(log_out), "--no-progress"])
    assert rc == 0
    ticks = []
    with open(csv_out, newline="") as fh:
        for r in csv.DictReader(fh):
            ticks.append(
                {
                    "time": float(r["time"]),
                    **{
                        k: (float(r[k]) if r[k] else None)
                        for k in ("speed", "steering_wheel_angle", "yaw_rate", "lateral_accel", "vch2")
                    },
                    "cvsi": int(r["cvsi"]) if r["cvsi"] else None,
                    "valid": r["valid"] == "1",
                    "sideslip_rate": float(r["sideslip_rate"]) if r["sideslip_rate"] else None,
                    "evidence": int(r["evidence"]),
                }
            )
    db = cantools.database.load_file(str(load_config(None, profile).output.dbc))
    msg = db.get_message_by_name("CVSI_Status")
    diag_msg = next((m for m in db.messages if m.name == "CVSI_Diag"), None)
    stale, implausible = [], []
    diag: dict[str, float] | None = None
    for line in log_out.read_text().splitlines():
        ident, payload = line.split()[2].split("#")
        data = bytes.fromhex(payload)
        if diag_msg is not None and int(ident, 16) == diag_msg.frame_id:
            diag = dict(diag_msg.decode(data, decode_choices=False, scaling=True))  # type: ignore[arg-type]
            continue
        assert int(ident, 16) == msg.frame_id, line
        sig = msg.decode(data, decode_choices=False, scaling=True)
        stale.append(any(sig[k] for k in sig if k.startswith("Stale")))
        implausible.append(any(sig[k] for k in sig if k.startswith("Implausible")))
    us = [round(t["time"] * 1e6) for t in ticks]  # type: ignore[operator]
    episodes: list[tuple[str, int, int, int | None]] = []

    def runs(flags: list[bool]) -> list[tuple[int, int]]:
        out, a = [], None
        for i, f in enumerate([*flags, False]):
            if f and a is None:
                a = i
            elif not f and a is not None:
                out.append((a, i - 1))
                a = None
        return out

    severity = {5: 0, -1: 1, 4: 2}
    for a, b in runs([t["cvsi"] in severity for t in ticks]):
        worst = min((t["cvsi"] for t in ticks[a : b + 1]), key=lambda c: severity[c])  # type: ignore[index]
        episodes.append(("unstable", us[a], us[b], worst))  # type: ignore[arg-type]
    for kind, flags in (("stale", stale), ("implausible", implausible)):
        for a, b in runs(flags):
            if kind == "stale" and a == 0 and b + 1 <= 100:  # start-up (docs/fleet.md)
                continue
            episodes.append((kind, us[a], us[b], None))
    return ticks, sorted(episodes, key=lambda e: (e[1], e[0])), diag


# --------------------------------------------------------------------------- tests


def test_external_cluster_equals_local_cluster_and_sequential_replay(
    fleet: Path, cluster: Cluster, tmp_path: Path
) -> None:
    paths = _good_paths(fleet)
    ext, loc = tmp_path / "ext", tmp_path / "loc"
    # on the cluster several logs share a task (one task per thread: large batches), on the
    # local cluster one log per task: the same datasets
    order = sorted(_specs(paths), key=lambda s: -os.path.getsize(s.path))
    groups = batches(order, [os.path.getsize(s.path) for s in order], 2, tasks_per_thread=1)
    assert max(len(g) for g in groups) > 1
    r1 = run_fleet(_specs(paths), TaskOptions(str(ext), ticks=True), scheduler=cluster.address, tasks_per_thread=1)
    r2 = run_fleet(_specs(paths), TaskOptions(str(loc), ticks=True), workers=2)
    assert [r.status for r in r1.results] == ["done"] * len(paths)
    assert [r.status for r in r2.results] == ["done"] * len(paths)
    for name in ("logs", "events", "ticks"):
        a = [{k: v for k, v in r.items() if k != "path"} for r in _rows(ext, name)]
        b = [{k: v for k, v in r.items() if k != "path"} for r in _rows(loc, name)]
        assert a == b, name
    logs = {r["log_hash"]: r for r in _rows(ext, "logs")}
    assert len(logs) == len(paths)
    ticks = _rows(ext, "ticks")
    events = _rows(ext, "events")
    unstable_seen = learned = 0
    for p in paths:
        h = content_hash(p)
        row = logs[h]
        profile = "toyota-rav4" if "rav4" in p else "default"
        assert row["profile"] == profile and row["profile_source"] == "matched"
        assert row["vehicle"] == Path(p).parent.name
        seq_ticks, seq_eps, diag = _sequential(p, profile, tmp_path)
        mine = [
            {k: v for k, v in t.items() if k not in ("log_hash", "vehicle", "date")}
            for t in ticks
            if t["log_hash"] == h
        ]
        assert mine == seq_ticks, p
        eps = [(e["kind"], _us(e["start"]), _us(e["end"]), e["cvsi"]) for e in events if e["log_hash"] == h]
        assert sorted(eps, key=lambda e: (e[1], e[0])) == seq_eps, p
        unstable_seen += sum(1 for e in eps if e[0] == "unstable")
        # distance: ∑ speed / rate over the replay CSV's ticks, summed independently here
        dist = sum(t["speed"] for t in seq_ticks if t["speed"] is not None) / 100.0  # type: ignore[misc]
        assert row["distance_m"] == pytest.approx(dist, rel=1e-9)
        assert row["ticks"] == len(seq_ticks)
        assert row["valid_pct"] == pytest.approx(100.0 * sum(t["valid"] for t in seq_ticks) / len(seq_ticks))
        n_unstable = sum(1 for e in eps if e[0] == "unstable")
        assert row["unstable_episodes"] == n_unstable
        if dist >= 1.0:
            assert row["alarms_per_1000km"] == pytest.approx(n_unstable / (dist / 1e6))
        assert str(row["date"]) == time.strftime("%Y-%m-%d", time.gmtime(_us(row["start"]) / 1e6))
        if diag is not None:
            _check_learned(row, diag)
            learned += 1
    assert unstable_seen > 0, "the generated fleet should provoke at least one unstable episode"
    assert learned > 0, "the default profile's replay writes CVSI_Diag frames"
    # resumed on the cluster: every log is skipped, nothing is rewritten
    mtimes = {f: f.stat().st_mtime_ns for f in ext.rglob("*.parquet")}
    again = run_fleet(_specs(paths), TaskOptions(str(ext), ticks=True), scheduler=cluster.address)
    assert [r.status for r in again.results] == ["skipped"] * len(paths)
    assert {f: f.stat().st_mtime_ns for f in ext.rglob("*.parquet")} == mtimes


def _check_learned(row: dict[str, object], diag: dict[str, float]) -> bool:
    """The logs row's learned vch² against the log's last CVSI_Diag frame, decoded with cantools
    (vch = sign·√|vch²| at 0.1 m/s, σ_vch = σ_vch² / (2 √|vch²|) at 0.2 m/s: the bus's
    resolution); the learner closes a window every 0.5 s, so the last frame (10 Hz) already
    says what it knew at the end.  True when something was learned."""
    if diag["LearnState"] == 0:  # no data: nothing learned
        assert row["vch2_learned"] is None and row["vch2_learned_sigma"] is None
        return False
    vch2, sigma = float(row["vch2_learned"]), float(row["vch2_learned_sigma"])  # type: ignore[arg-type]
    vch = math.copysign(math.sqrt(abs(vch2)), vch2)
    assert min(204.7, max(-204.7, vch)) == pytest.approx(diag["LearnedCharVelocity"], abs=0.05 + 1e-9)
    sig_vch = sigma / (2 * math.sqrt(abs(vch2)))
    assert min(102.0, sig_vch) == pytest.approx(diag["LearnedCharVelocitySigma"], abs=0.1 + 1e-9)
    return True


def test_logs_carry_the_online_learners_vch2(tmp_path: Path) -> None:
    """An 18 s steady circle teaches the learner: the row has its vch² and σ, as CVSI_Diag says."""
    (path,) = generate_fleet(str(tmp_path / "fleet"), vehicles=1, logs=1, duration=18.0, seed=1)
    out = tmp_path / "out"
    res = run_fleet(_specs([path]), TaskOptions(str(out)), sequential=True)
    assert [r.status for r in res.results] == ["done"]
    (row,) = _rows(out, "logs")
    _, _, diag = _sequential(path, "default", tmp_path)
    assert diag is not None and _check_learned(row, diag)
    # an understeering car (the default profile): vch² positive, and known better than to 100 %
    assert 0 < float(row["vch2_learned_sigma"]) < float(row["vch2_learned"])  # type: ignore[arg-type]


def _us(ts: object) -> int:
    import datetime as dt

    assert isinstance(ts, dt.datetime)
    return round((ts - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)).total_seconds() * 1e6)


def test_bad_logs_are_error_rows_and_the_rest_goes_on(fleet: Path, tmp_path: Path) -> None:
    broken, alien = _bad_logs(fleet, tmp_path)
    paths = [*_good_paths(fleet)[:2], str(broken), str(alien), str(tmp_path / "missing.log")]
    specs = _specs(paths)
    specs[-1] = LogSpec(specs[-1].path, "x", missing=True)
    res = run_fleet(specs, TaskOptions(str(tmp_path / "out")), sequential=True)
    status = {Path(r.path).name: r.status for r in res.results}
    assert list(status.values()).count("done") == 2
    errors = {Path(str(r["path"])).name: r for r in _rows(tmp_path / "out", "errors")}
    assert set(errors) == {"broken.log", "alien.log", "missing.log"}
    b = errors["broken.log"]
    assert (b["kind"], b["line"], b["file"]) == ("read", 5, str(broken))
    assert str(b["message"]).startswith(f"{broken}:5: ")
    a = errors["alien.log"]
    assert a["kind"] == "profile" and "0x7E8" in str(a["message"]) and "default needs" in str(a["message"])
    assert errors["missing.log"]["kind"] == "io"
    # no logs row, no events for the failed ones
    done = {r["path"] for r in _rows(tmp_path / "out", "logs")}
    assert done == set(paths[:2])


def test_resume_skips_logs_already_done(fleet: Path, tmp_path: Path) -> None:
    paths = _good_paths(fleet)[:3]
    out = tmp_path / "out"
    run_fleet(_specs(paths[:2]), TaskOptions(str(out)), sequential=True)
    files = {p: p.stat().st_mtime_ns for p in out.rglob("*.parquet")}
    res = run_fleet(_specs(paths), TaskOptions(str(out)), sequential=True)
    assert sorted(r.status for r in res.results) == ["done", "skipped", "skipped"]
    assert {p: p.stat().st_mtime_ns for p in files} == files  # the first two untouched
    assert len(_rows(out, "logs")) == 3


def test_parquet_files_carry_the_schema_version_and_docs_list_every_column(seq_out: Path) -> None:
    for name in ("logs", "events", "ticks"):
        files = list((seq_out / name).rglob("*.parquet"))
        assert files
        for f in files:
            assert f.parent.name.startswith("date=") and f.parent.parent.name.startswith("vehicle=")
            md = pq.read_schema(f).metadata
            assert md[b"cvsi_can.dataset"] == name.encode()
            assert md[b"cvsi_can.schema_version"] == str(SCHEMA_VERSION).encode()
    doc = (REPO / "docs" / "fleet.md").read_text()
    assert f"schema version {SCHEMA_VERSION}" in doc
    for name, cols in DATASETS.items():
        section = doc.split(f"### `{name}`")[1].split("###")[0]
        for c in cols:
            assert f"`{c.name}`" in section, (name, c.name)


def test_manifest_names_vehicle_profile_and_metadata(fleet: Path, tmp_path: Path) -> None:
    paths = _good_paths(fleet)[:2]
    man = tmp_path / "manifest.csv"
    rel = os.path.relpath(paths[1], tmp_path)
    man.write_text(f"path,vehicle,profile,fleet_no\n{paths[0]},VIN-A,default,17\n{rel},VIN B/2,,\n")
    out = tmp_path / "out"
    subprocess.run(
        [str(BIN / "cvsi-can"), "fleet", "--manifest", str(man), "--out", str(out), "--sequential"],
        check=True,
        capture_output=True,
        timeout=DEADLINE,
    )
    rows = {r["vehicle"]: r for r in _rows(out, "logs")}
    assert set(rows) == {"VIN-A", "VIN B/2"}
    assert rows["VIN-A"]["profile_source"] == "manifest" and rows["VIN-A"]["meta"] == '{"fleet_no": "17"}'
    assert rows["VIN B/2"]["profile_source"] == "matched"
    bad = tmp_path / "bad.csv"
    bad.write_text("path,profile\nx.log,no-such-car\n")
    p = subprocess.run(
        [str(BIN / "cvsi-can"), "fleet", "--manifest", str(bad), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert p.returncode == 2
    assert f"{bad}:2: unknown profile 'no-such-car'" in p.stderr


def test_fleet_report_table_and_plots(seq_out: Path) -> None:
    out = seq_out
    p = subprocess.run(
        [str(BIN / "cvsi-can"), "fleet-report", str(out)], capture_output=True, text=True, timeout=DEADLINE
    )
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    by_vehicle = {ln.split()[0]: ln.split() for ln in lines[1:]}
    assert set(by_vehicle) == {"car-01", "car-02", "rav4-01"}
    assert by_vehicle["car-01"][1] == "2"  # logs
    # 2 drives of 4 s each: 0.00222 h, printed with 2 decimals
    assert by_vehicle["car-01"][2] == f"{2 * 4.0 / 3600:.2f}"
    for name in ("class_occupancy.png", "alarms_per_1000km.png", "vch2_learned.png"):
        assert (out / "report" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _count_logs(out: Path) -> int:
    return len(list((out / "logs").rglob("*.parquet"))) if (out / "logs").exists() else 0


def _long_log(src: str, dst: Path, copies: int) -> None:
    """``copies`` back-to-back repetitions of a drive: one log that takes a while to replay."""
    lines = Path(src).read_text().splitlines()
    span = float(lines[-1][1:].split(")")[0]) - float(lines[0][1:].split(")")[0]) + 0.01
    out = []
    for k in range(copies):
        for ln in lines:
            ts, rest = ln[1:].split(") ", 1)
            out.append(f"({float(ts) + k * span:.6f}) {rest}")
    dst.write_text("\n".join(out) + "\n")


def _outlasting_log(src: str, dst: Path, shorts: list[str], scratch: Path) -> None:
    """A long log (repetitions of ``src``) that takes several times longer than all ``shorts``.

    Sized by timing, not by a fixed repetition count: the compiled core replays about 3× faster
    than the pure-Python one while the per-log fixed cost stays, so a fixed count that outlasts the
    short logs on one build finished with them on the other (CI, compiled build).
    """
    t0 = time.perf_counter()
    run_fleet(_specs(shorts), TaskOptions(str(scratch / "shorts")), sequential=True)
    target = max(2.0, 6.0 * (time.perf_counter() - t0))
    copies = 20
    for attempt in range(6):
        _long_log(src, dst, copies)
        t0 = time.perf_counter()
        run_fleet(_specs([str(dst)]), TaskOptions(str(scratch / f"long-{attempt}")), sequential=True)
        took = time.perf_counter() - t0
        if took >= target:
            return
        copies = int(copies * min(8.0, 1.2 * target / took)) + 1
    raise AssertionError(f"could not make a log that outlasts the short ones ({took:.2f} s < {target:.2f} s)")


def test_job_killed_and_restarted_resumes_to_the_same_dataset(fleet: Path, cluster: Cluster, tmp_path: Path) -> None:
    paths = _good_paths(fleet)
    long = tmp_path / "long" / "drive-long.log"
    long.parent.mkdir()
    _outlasting_log(paths[0], long, paths, tmp_path / "sizing")
    paths = [*paths, str(long)]
    ref = tmp_path / "ref"
    run_fleet(_specs(paths), TaskOptions(str(ref)), sequential=True)

    out = tmp_path / "out"
    cmd = [str(BIN / "cvsi-can"), "fleet", *paths, "--out", str(out), "--scheduler", cluster.address, "--no-progress"]
    job = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        end = time.monotonic() + DEADLINE
        # the long log goes first (largest first) and outlasts the short ones: killed once the first
        # log is done, the job is mid-way (waiting for all the short ones left a window of a few ms
        # in which a fast machine had finished the long one too)
        while _count_logs(out) < 1 and job.poll() is None and time.monotonic() < end:
            time.sleep(0.005)
        os.killpg(job.pid, signal.SIGKILL)
        job.wait(10)
    finally:
        _stop(job)
    at_kill = _count_logs(out)
    assert 0 < at_kill < len(paths), "the job should have been killed mid-way"
    # whole files only: nothing but hidden temp files can be left half-written
    for f in out.rglob("*.parquet"):
        pq.read_table(f)
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=DEADLINE)
    assert p.returncode == 0, p.stderr
    # the logs done before the kill are skipped, the others replayed (a task the dead client left
    # running on the cluster may have finished in between: then it is skipped too)
    m = re.search(r"(\d+) replayed, (\d+) already done, 0 errors", p.stderr)
    assert m is not None, p.stderr
    replayed, skipped = int(m.group(1)), int(m.group(2))
    assert replayed + skipped == len(paths) and skipped >= at_kill
    for name in ("logs", "events"):
        assert _rows(out, name) == _rows(ref, name), name


def test_worker_killed_mid_job_loses_and_duplicates_nothing(fleet: Path, cluster: Cluster, tmp_path: Path) -> None:
    paths = _good_paths(fleet)
    long = tmp_path / "long" / "drive-long.log"
    long.parent.mkdir()
    _outlasting_log(paths[1], long, paths, tmp_path / "sizing")
    paths = [*paths, str(long)]
    ref = tmp_path / "ref"
    run_fleet(_specs(paths), TaskOptions(str(ref)), sequential=True)
    out = tmp_path / "out"
    victim = cluster.add_worker()
    cluster.wait_workers(3)
    killed: list[int] = []

    with cluster.client() as client:  # type: ignore[attr-defined]
        pids = client.run(os.getpid)  # worker address -> its process (no nanny: the worker itself)

        def killer() -> None:
            # once every short log is done, the one task left is the long log's (it outlasts
            # them all, _outlasting_log): kill the worker running it
            end = time.monotonic() + DEADLINE
            while time.monotonic() < end:
                if _count_logs(out) >= len(paths) - 1:
                    busy = [addr for addr, keys in client.processing().items() if keys and addr in pids]
                    if busy:
                        os.kill(pids[busy[0]], signal.SIGKILL)
                        killed.append(pids[busy[0]])
                        return
                time.sleep(0.005)

        t = threading.Thread(target=killer, daemon=True)
        t.start()
        res = run_fleet(_specs(paths), TaskOptions(str(out)), client=client)
        t.join(DEADLINE)
    assert killed, "the worker running the long log should have been killed"
    assert _count_logs(ref) == len(paths)
    assert [r.status for r in res.results] == ["done"] * len(paths)
    assert _count_logs(out) == len(paths)
    for name in ("logs", "events"):
        assert _rows(out, name) == _rows(ref, name), name
    _stop(victim)  # if it was not the one killed


def test_sequential_mode_matches_math_of_episode_fields(seq_out: Path) -> None:
    """Each event's speed is the mean of its ticks' speeds; its peaks are signed maxima of |x|."""
    out = seq_out
    ticks = _rows(out, "ticks")
    checked = 0
    for e in _rows(out, "events"):
        t0, t1 = _us(e["start"]) / 1e6, _us(e["end"]) / 1e6
        sel = [t for t in ticks if t["log_hash"] == e["log_hash"] and t0 - 1e-7 <= t["time"] <= t1 + 1e-7]  # type: ignore[operator]
        assert len(sel) == e["ticks"]
        sp = [t["speed"] for t in sel if t["speed"] is not None]
        if sp:
            assert e["speed"] == pytest.approx(sum(sp) / len(sp))  # type: ignore[arg-type]
        yr = [t["yaw_rate"] for t in sel if t["yaw_rate"] is not None and math.isfinite(t["yaw_rate"])]  # type: ignore[arg-type]
        if yr:
            assert e["yaw_rate"] == max(yr, key=abs)  # type: ignore[arg-type]
        checked += 1
    assert checked > 0


# --------------------------------------------------------------------------- batches, the local cluster


def test_batches_cover_every_log_once_large_first_and_end_in_single_logs() -> None:
    specs = [LogSpec(f"/logs/{i:03d}.log", "v") for i in range(200)]
    sizes = [5_000_000, 3_000_000] + [200_000] * 198  # two long logs, then short ones
    for threads in (1, 2, 8):
        groups = batches(specs, sizes, threads, tasks_per_thread=4, batch_bytes=2_000_000)
        assert [s for g in groups for s in g] == specs  # every log once, in the given order
        assert groups[0] == (specs[0],) and groups[1] == (specs[1],)  # a long log is a task of its own
        size = {s.path: n for s, n in zip(specs, sizes, strict=True)}
        left = sum(sizes)
        for g in groups:
            b = sum(size[s.path] for s in g)
            # within the byte cap and within a quarter-per-thread share of what was left
            assert len(g) == 1 or b <= min(2_000_000, left / (4 * threads))
            left -= b
        assert groups[-1] == (specs[-1],) and len(groups[-2]) == 1  # the tail: single logs
        assert len(groups) < 0.6 * len(specs)  # short logs share tasks
    assert batches([], [], 2) == []


def test_local_cluster_workers_keep_glibcs_malloc_defaults() -> None:
    """The nanny would export MALLOC_TRIM_THRESHOLD_=65536, which fixes glibc's mmap threshold:
    every large temporary of a replay becomes fresh zero-filled pages (docs/fleet.md)."""
    if "MALLOC_TRIM_THRESHOLD_" in os.environ:  # the workers inherit this process's environment
        pytest.skip("MALLOC_TRIM_THRESHOLD_ is set in the test's own environment")
    with dask_client(None, 1) as client:
        env = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
        assert list(env.values()) == [None]
    # nor leaked into this process (a nanny puts its pre-spawn variables into os.environ)
    assert "MALLOC_TRIM_THRESHOLD_" not in os.environ


def test_a_failing_batch_is_rerun_one_log_per_task(
    fleet: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A task that fails as a whole (here: a bug raising on one log) takes no innocent log with it."""
    from distributed import Client, LocalCluster

    import cvsi_can.fleet.task as task

    paths = _good_paths(fleet)
    bad = paths[1]
    real = task.process_log

    def flaky(spec: LogSpec, options: TaskOptions, done: frozenset[str] = frozenset()) -> task.TaskResult:
        if spec.path == bad:
            raise RuntimeError("a bug on this log")
        return real(spec, options, done)

    monkeypatch.setattr(task, "process_log", flaky)  # the in-process workers run this module
    out = tmp_path / "out"
    with (
        LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as lc,
        Client(lc) as client,
    ):
        order = sorted(_specs(paths), key=lambda s: -os.path.getsize(s.path))
        assert len(batches(order, [os.path.getsize(s.path) for s in order], 1, tasks_per_thread=1)[0]) > 2
        res = run_fleet(_specs(paths), TaskOptions(str(out)), client=client, tasks_per_thread=1)
    status = {r.path: r.status for r in res.results}
    assert status == {p: "error" if p == bad else "done" for p in paths}
    errors = _rows(out, "errors")
    assert [(e["path"], e["kind"]) for e in errors] == [(bad, "task")]
    assert "a bug on this log" in str(errors[0]["message"])
    assert sorted(str(r["path"]) for r in _rows(out, "logs")) == sorted(p for p in paths if p != bad)


# --------------------------------------------------------------------------- episodes (cvsi_can.events)


def _t(k: int, cvsi: Cvsi | None, stale: tuple[str, ...] = (), implausible: tuple[str, ...] = ()) -> TickOutput:
    return TickOutput(
        k / 100.0,
        cvsi is not None,
        cvsi,
        None,
        None,
        10.0 + k,
        0.01 * k,
        stale=frozenset(stale),
        implausible=frozenset(implausible),
    )


def test_episode_kinds_overlap_and_the_start_up_rule() -> None:
    ok = Cvsi.UNDERSTEER
    seq = (
        [_t(k, None, stale=("yaw_rate",)) for k in range(100)]  # start-up: 100 ticks = 1 s at 100 Hz
        + [_t(100 + k, ok) for k in range(5)]
        + [_t(105, Cvsi.HIGH_OVERSTEER), _t(106, Cvsi.BREAK_AWAY, stale=("speed",))]
        + [_t(107, Cvsi.HIGH_OVERSTEER, stale=("speed", "yaw_rate"))]
        + [_t(108, ok, implausible=("lateral_accel",)), _t(109, ok)]
    )
    eps = episodes(seq, ("unstable", "stale", "implausible"), rate=100.0)
    got = [(e.kind, e.first, e.last, e.cvsi, e.inputs) for e in eps]
    assert got == [
        ("unstable", 105, 107, Cvsi.BREAK_AWAY, ()),
        ("stale", 106, 107, None, ("speed", "yaw_rate")),
        ("implausible", 108, 108, None, ("lateral_accel",)),
    ]
    u = eps[0]
    assert u.classes == (Cvsi.HIGH_OVERSTEER, Cvsi.BREAK_AWAY) and u.ticks == 3
    assert (u.start, u.end, u.speed) == (1.05, 1.07, 115.0)  # at the first tick
    # one tick more of stale at the start is no longer start-up
    longer = [_t(k, None, stale=("yaw_rate",)) for k in range(101)] + [_t(101, ok)]
    (e,) = episodes(longer, ("stale",), rate=100.0)
    assert (e.kind, e.first, e.ticks, e.inputs) == ("stale", 0, 101, ("yaw_rate",))
    # a stale run open at the end is closed; unstable only by default (the bench's alarms)
    assert [e.kind for e in episodes([_t(0, ok), _t(1, ok, stale=("speed",))], ("stale",), rate=100.0)] == ["stale"]
    assert [e.kind for e in episodes(seq)] == ["unstable"]
    # streaming: done fills as runs end
    b = EpisodeBuilder(("unstable", "stale"), rate=100.0)
    for out in seq[:108]:
        b.add(out)
    assert [e.kind for e in b.done] == []  # both runs still open at tick 107
    b.add(seq[108])
    assert sorted(e.kind for e in b.done) == ["stale", "unstable"]
    with pytest.raises(ValueError, match="tick rate"):
        EpisodeBuilder(("stale",))
    with pytest.raises(ValueError, match="unknown episode kind"):
        EpisodeBuilder(("alarm",))
