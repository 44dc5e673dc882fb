"""Real-time figures of the daemon's loop (``cvsi_can.daemon.Daemon``), printed, measured in this run.

  * tick jitter (lateness of each tick behind its absolute deadline) p50/p99/max at 100 Hz and
    1 kHz with the default vehicle's normal traffic (250 frames/s);
  * the same under a flood of 8,000 frames/s on the profile's IDs (classic CAN's ceiling at
    1 Mbit/s), with missed ticks; goal at 100 Hz: no missed tick, p99 < 1 ms;
  * CPU time of the loop thread per received frame (flood minus normal traffic);
  * the alternative design, a reader thread + queue feeding the tick thread, under the flood;
  * time from stop() to the loop's end (the SIGTERM path), goal < 1 s;
  * ``--reload``: a SIGHUP while the config names a DBC just under the size limit
    (``config.MAX_DBC_BYTES``: cantools parses it for about a second): missed ticks and
    jitter while it is read aside (this design), against reading it in the tick thread (as
    the daemon did before, issue 18 F18), and SIGTERM to exit of a real ``cvsi-can run``.

Two frame sources:
  ``process`` — a separate sender process writes the frames into a UNIX stream socket that the
    daemon reads through a small python-can bus (select + one recv per frame, as SocketCAN);
    the kernel queues frames and no GIL is shared: closest to a real bus (no vcan here).
  ``virtual`` — python-can's virtual bus with the sender as a thread of the same process, as
    the in-process bench runs it; the sender competes for the GIL, so this is pessimistic.

"waiting for a CPU" is the loop thread's run-queue time (/proc schedstat): when the machine
is busy with other work, that, not the loop, is what the jitter figures show.

    python benchmarks/daemon_jitter.py [--duration 5] [--reload]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import gc
import os
import select
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import cantools

from cvsi_can.config import MAX_DBC_BYTES, Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.daemon import Daemon
from cvsi_can.reload import Reloader, ReloadResult

ROOT = Path(__file__).resolve().parents[1]
DB: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))
RECORD = struct.Struct("<IB3x8s")  # one frame on the stream socket: ID, DLC, data (16 bytes)
NORMAL = 250.0  # SteeringWheel + ESP_Sensors at 100 Hz, WheelSpeeds at 50 Hz
FLOOD = 8000.0


def frame_cycle() -> list[can.Message]:
    """A left turn at 20 m/s: 16 counter values of each input message, CRC-protected, interleaved."""
    values = {
        "SteeringWheel": {"SteeringWheelAngle": 30.0, "SteeringWheelSpeed": 0.0},
        "ESP_Sensors": {"YawRate": 9.93, "LateralAccel": 3.47, "LongitudinalAccel": 0.0},
        "WheelSpeeds": {f"WheelSpeed{w}": 72.0 for w in ("FL", "FR", "RL", "RR")},
    }
    out = []
    for counter in range(16):
        for name, sig in values.items():
            msg = DB.get_message_by_name(name)
            data = bytearray(msg.encode({"CRC": 0, "Counter": counter, **sig}))
            data[0] = e2e_crc(msg.frame_id, data)
            out.append(can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=bytes(data)))
    return out


def paced(fps: float, stop: threading.Event | None = None) -> Iterator[int]:
    """Yields how many frames to send now, every millisecond on an absolute schedule."""
    step = 0.001
    t = time.monotonic()
    owed = 0.0
    while stop is None or not stop.is_set():
        owed += fps * step
        n = int(owed)
        owed -= n
        yield n
        t += step
        d = t - time.monotonic()
        if d > 0:
            time.sleep(d)


# ----------------------------------------------------------------------------- virtual bus source
class ThreadSender:
    def __init__(self, channel: str, fps: float) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.fps = fps
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        frames = frame_cycle()
        i = 0
        for n in paced(self.fps, self.stop):
            for _ in range(n):
                self.bus.send(frames[i % len(frames)])
                i += 1


@contextmanager
def virtual_source(cfg: Config, fps: float, cls: type[Daemon]) -> Iterator[Daemon]:
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    daemon = cls(cfg, interface="virtual", channel=channel)
    sender = ThreadSender(channel, fps)
    sender.thread.start()
    try:
        yield daemon
    finally:
        sender.stop.set()
        sender.thread.join(5)
        sender.bus.shutdown()


# ----------------------------------------------------------------------------- process source
class StreamBus(can.BusABC):
    """A CAN bus fed by another process over a UNIX stream socket (kernel-queued, as SocketCAN)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self.channel_info = "unix stream"
        super().__init__(channel="stream")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        ready, _, _ = select.select([self._sock], [], [], timeout)
        if not ready:
            return None, True
        raw = self._sock.recv(RECORD.size, socket.MSG_WAITALL)
        if len(raw) < RECORD.size:
            raise can.CanOperationError("sender closed the stream")
        arbitration_id, dlc, data = RECORD.unpack(raw)
        # the sender writes only the profile's IDs: "filtered in the kernel", as SocketCAN does
        msg = can.Message(timestamp=time.time(), arbitration_id=arbitration_id, is_extended_id=False, data=data[:dlc])
        return msg, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass  # CVSI_Status goes nowhere

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def sender_process(path: str, fps: float) -> None:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(path)
    frames = [RECORD.pack(m.arbitration_id, m.dlc, bytes(m.data)) for m in frame_cycle()]
    i = 0
    try:
        for n in paced(fps):
            for _ in range(n):
                sock.sendall(frames[i % len(frames)])  # one write per frame, as a controller delivers them
                i += 1
    except (BrokenPipeError, ConnectionResetError):
        return


@contextmanager
def process_source(cfg: Config, fps: float, cls: type[Daemon]) -> Iterator[Daemon]:
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "bus.sock")
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        listener.bind(path)
        listener.listen(1)
        child = subprocess.Popen([sys.executable, __file__, "--sender", path, str(fps)])
        listener.settimeout(30)
        conn, _ = listener.accept()
        listener.close()
        bus = StreamBus(conn)
        try:
            yield cls(cfg, bus)
        finally:
            child.terminate()
            child.wait(10)
            bus.shutdown()


# ----------------------------------------------------------------------------- the alternative design
class ThreadedDaemon(Daemon):
    """The rejected alternative: a reader thread stamps frames into a deque; the tick thread sleeps."""

    def _receive_until(self, deadline_ns: int) -> None:
        if not hasattr(self, "_q"):
            self._q: collections.deque[tuple[int, can.Message]] = collections.deque()
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()
        remaining = (deadline_ns - time.monotonic_ns()) / 1e9
        if remaining > 0:
            time.sleep(remaining)
        limit = self._stamp(time.monotonic_ns())
        q = self._q
        while q and q[0][0] <= limit:
            us, msg = q.popleft()
            self._ingest(msg, us)

    def _read(self) -> None:
        while not self._stop.is_set():
            bus = self.link.bus
            if bus is None:
                time.sleep(0.01)
                continue
            msg = bus.recv(0.05)
            if msg is not None:
                self._q.append((self._stamp(time.monotonic_ns()), msg))


# ----------------------------------------------------------------------------- measurement
def runqueue_wait(th: threading.Thread) -> float:
    """Seconds the thread has spent runnable but waiting for a CPU (Linux schedstat)."""
    try:
        with open(f"/proc/self/task/{th.native_id}/schedstat") as fh:
            return int(fh.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return float("nan")


def thread_cpu(th: threading.Thread) -> float:
    assert th.ident is not None
    return time.clock_gettime(time.pthread_getcpuclockid(th.ident))


def measure(
    rate: float, fps: float, duration: float, source: str = "process", cls: type[Daemon] = Daemon
) -> dict[str, float]:
    cfg: Config = load_config(None, "default")
    cfg = cfg.replace(loop=dataclasses.replace(cfg.loop, rate=rate))
    src = process_source if source == "process" else virtual_source
    with src(cfg, fps, cls) as daemon:
        th = threading.Thread(target=daemon.run, daemon=True)
        th.start()
        time.sleep(1.0)  # warm-up: first ticks, caches, inputs arriving
        n0, ticks0, missed0, frames0 = len(daemon.lateness_ns), daemon.ticks, daemon.missed_ticks, daemon.frames
        cpu0, wait0, t0 = thread_cpu(th), runqueue_wait(th), time.monotonic()
        time.sleep(duration)
        cpu1, wait1, t1 = thread_cpu(th), runqueue_wait(th), time.monotonic()
        lat = list(daemon.lateness_ns)[n0:]
        ticks, missed, frames = daemon.ticks - ticks0, daemon.missed_ticks - missed0, daemon.frames - frames0
        valid = daemon.status.valid
        t_stop = time.monotonic()
        daemon.stop()
        th.join(5)
        stop_time = time.monotonic() - t_stop
    lat_us = sorted(x / 1000 for x in lat) or [0.0]
    elapsed = t1 - t0
    return {
        "rate": rate,
        "fps": frames / elapsed,
        "ticks": ticks,
        "missed": missed,
        "p50": statistics.median(lat_us),
        "p99": lat_us[min(len(lat_us) - 1, int(0.99 * len(lat_us)))],
        "max": lat_us[-1],
        "cpu_per_s": (cpu1 - cpu0) / elapsed,
        "runq_per_s": (wait1 - wait0) / elapsed,
        "stop_s": stop_time,
        "valid": float(valid),
    }


# ----------------------------------------------------------------------------- reload (SIGHUP)
class InlineReloader(Reloader):
    """The reload as the daemon did it before issue 18 F18: read and parsed in the tick thread."""

    def poll(self, now: float, on_start: Callable[[], None]) -> ReloadResult | None:
        if not self.requested or self.load is None:
            return None
        self.requested = False
        on_start()
        t = time.monotonic()
        new = self.load()
        return ReloadResult(new, MonitorCore(new), seconds=time.monotonic() - t)


class InlineReloadDaemon(Daemon):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.reloader = InlineReloader(None)


def big_dbc(path: Path, limit: int = MAX_DBC_BYTES) -> int:
    """cvsi.dbc with dummy extended-ID messages added until just under ``limit`` bytes."""
    text = (ROOT / "cvsi_can" / "dbc" / "cvsi.dbc").read_text()
    head, sep, tail = text.partition("\nBO_ 194 ")
    blocks: list[str] = []
    size = len(text)
    i = 0
    while True:
        sigs = "".join(f' SG_ Dummy{i}_{k} : {8 * k}|8@1+ (0.5,0) [0|127] "unit" CVSI\n' for k in range(8))
        block = f"\nBO_ {0x80000000 + 0x10000 + i} Dummy{i}: 8 CVSI\n{sigs}"
        if size + len(block) > limit - 1024:
            break
        blocks.append(block)
        size += len(block)
        i += 1
    path.write_text(head + "".join(blocks) + sep + tail)
    return path.stat().st_size


def measure_reload(cls: type[Daemon], fps: float = NORMAL) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        dbc = Path(tmp) / "big.dbc"
        size = big_dbc(dbc)
        cfg_path = Path(tmp) / "c.toml"
        cfg_path.write_text(f'[signals]\ndbc = "{dbc}"\n')
        cfg: Config = load_config(None, "default")
        with process_source(cfg, fps, cls) as daemon:
            daemon.reloader.load = lambda: load_config(cfg_path)
            th = threading.Thread(target=daemon.run, daemon=True)
            th.start()
            time.sleep(1.0)
            n0, ticks0, missed0 = len(daemon.lateness_ns), daemon.ticks, daemon.missed_ticks
            cpu0, t0 = thread_cpu(th), time.monotonic()
            daemon.request_reload()
            while daemon.reloads + daemon.reload_failures == 0 and time.monotonic() - t0 < 60:
                time.sleep(0.005)
            t1, cpu1 = time.monotonic(), thread_cpu(th)
            lat = list(daemon.lateness_ns)[n0:]
            ticks, missed = daemon.ticks - ticks0, daemon.missed_ticks - missed0
            ok = daemon.reloads == 1
            daemon.stop()
            th.join(5)
    lat_us = sorted(x / 1000 for x in lat) or [0.0]
    return {
        "rate": daemon.rate,
        "fps": fps,
        "ticks": ticks,
        "missed": missed,
        "p50": statistics.median(lat_us),
        "p99": lat_us[min(len(lat_us) - 1, int(0.99 * len(lat_us)))],
        "max": lat_us[-1],
        "cpu_per_s": (cpu1 - cpu0) / (t1 - t0),
        "runq_per_s": float("nan"),
        "stop_s": float("nan"),
        "valid": float(ok),
        "reload_s": t1 - t0,
        "dbc_bytes": float(size),
    }


def sigterm_to_exit(runs: int = 5) -> list[tuple[float, float]]:
    """(SIGTERM to STOPPING=1, SIGTERM to process exit) in s for a real ``cvsi-can run`` after READY=1."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "n.sock")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        sock.settimeout(60)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("CAN_", "NOTIFY_", "WATCHDOG_"))}
        env["NOTIFY_SOCKET"] = path
        for _ in range(runs):
            cmd = [sys.executable, "-m", "cvsi_can", "run", "-i", "virtual", "-c", f"b-{uuid.uuid4().hex[:6]}"]
            proc = subprocess.Popen(cmd, env=env, stderr=subprocess.DEVNULL)
            while not sock.recv(4096).startswith(b"READY=1"):
                pass
            time.sleep(0.5)
            t = time.monotonic()
            proc.send_signal(15)
            while not sock.recv(4096).startswith(b"STOPPING=1"):
                pass
            stopping = time.monotonic() - t
            proc.wait(30)
            out.append((stopping, time.monotonic() - t))
        sock.close()
    return out


def show(label: str, r: dict[str, float]) -> None:
    print(
        f"{label:<38} {r['rate']:>5.0f} Hz {r['fps']:>6.0f} fr/s  "
        f"ticks {r['ticks']:>5.0f} missed {r['missed']:>4.0f}  "
        f"jitter p50 {r['p50']:>7.1f} µs p99 {r['p99']:>8.1f} µs max {r['max']:>9.1f} µs  "
        f"loop CPU {100 * r['cpu_per_s']:>4.1f} %  waiting for a CPU {100 * r['runq_per_s']:>4.1f} %  "
        f"valid {r['valid']:.0f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--duration", type=float, default=5.0, help="seconds measured per case (after 1 s warm-up)")
    ap.add_argument("--reload", action="store_true", help="only the SIGHUP-reload and SIGTERM figures")
    ap.add_argument("--sender", nargs=2, metavar=("SOCKET", "FPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sender:
        sender_process(args.sender[0], float(args.sender[1]))
        return
    gc.collect()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"daemon loop, {args.duration:g} s per case; jitter = lateness of each tick behind its deadline")
    print(f"machine: {os.cpu_count()} CPUs, load average {load} (other work on the machine shows up as jitter)")
    if args.reload:
        for label, cls in (
            ("reload aside (worker thread)", Daemon),
            ("reload in the tick thread (before)", InlineReloadDaemon),
        ):
            r = measure_reload(cls)
            show(label, r)
            print(f"    reload of a {r['dbc_bytes'] / 1e3:.0f} kB DBC took {r['reload_s']:.2f} s")
        runs = sigterm_to_exit()
        for i, what in ((0, "STOPPING=1"), (1, "process exit")):
            t = sorted(r[i] for r in runs)
            print(f"SIGTERM to {what} of cvsi-can run: median {t[len(t) // 2] * 1e3:.0f} ms, max {t[-1] * 1e3:.0f} ms")
        return
    d = args.duration
    n100 = measure(100.0, NORMAL, d)
    show("normal traffic, sender process", n100)
    show("normal traffic, sender process", measure(1000.0, NORMAL, d))
    f100 = measure(100.0, FLOOD, d)
    show("flood, sender process", f100)
    f1k = measure(1000.0, FLOOD, d)
    show("flood, sender process", f1k)
    show("flood, virtual bus, sender thread", measure(100.0, FLOOD, d, "virtual"))
    show("flood, alt. design: reader thread+queue", measure(100.0, FLOOD, d, "process", ThreadedDaemon))
    per_frame = (f100["cpu_per_s"] - n100["cpu_per_s"]) / max(1.0, f100["fps"] - n100["fps"])
    print(f"loop CPU time per received frame: {per_frame * 1e6:.1f} µs (100 Hz, flood minus normal traffic)")
    print(f"stop() to loop end: {max(r['stop_s'] for r in (n100, f100, f1k)) * 1000:.1f} ms (worst case)")
    goal = f100["missed"] == 0 and f100["p99"] < 1000.0
    print(f"goal at 100 Hz under the flood (no missed tick, p99 < 1 ms): {'met' if goal else 'NOT met'}")


if __name__ == "__main__":
    main()
