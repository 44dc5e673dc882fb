"""Real-time figures of the daemon's loop on python-can's ``virtual`` bus (in-process).

Prints, each measured in this run:
  * tick jitter (lateness of each tick behind its absolute deadline) p50/p99/max at 100 Hz and
    1 kHz with the default vehicle's normal traffic (250 frames/s);
  * the same at 100 Hz (and 1 kHz) under a flood of 8,000 frames/s on the profile's IDs
    (classic CAN's ceiling at 1 Mbit/s), with missed ticks; goal: no missed tick, p99 < 1 ms;
  * CPU time of the loop thread per received frame (flood minus normal traffic);
  * the alternative design, a reader thread + queue feeding the tick thread, under the flood;
  * time from stop() to the loop's end (the SIGTERM path), goal < 1 s.

The sending "car" is a thread of this same process: it competes for the GIL with the
daemon, so the figures are pessimistic against a real bus, where the kernel queues frames.

    python benchmarks/daemon_jitter.py [--duration 5]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import gc
import os
import statistics
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import cantools

from cvsi_can.config import Config, load_config
from cvsi_can.crc import e2e_crc
from cvsi_can.daemon import Daemon

ROOT = Path(__file__).resolve().parents[1]
DB: Any = cantools.database.load_file(str(ROOT / "cvsi_can" / "dbc" / "cvsi.dbc"))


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


class Sender:
    """Sends ``fps`` frames/s in bursts every millisecond (absolute schedule)."""

    def __init__(self, channel: str, fps: float) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.fps = fps
        self.frames = frame_cycle()
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        if self.fps <= 0:
            return
        step = 0.001
        t = time.monotonic()
        owed = 0.0
        i = 0
        frames = self.frames
        n = len(frames)
        while not self.stop.is_set():
            owed += self.fps * step
            while owed >= 1.0:
                self.bus.send(frames[i % n])
                i += 1
                owed -= 1.0
            t += step
            d = t - time.monotonic()
            if d > 0:
                time.sleep(d)
        self.sent = i

    def __enter__(self) -> Sender:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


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
            bus = self._bus
            if bus is None:
                time.sleep(0.01)
                continue
            msg = bus.recv(0.05)
            if msg is not None:
                self._q.append((self._stamp(time.monotonic_ns()), msg))


def thread_cpu(th: threading.Thread) -> float:
    assert th.ident is not None
    return time.clock_gettime(time.pthread_getcpuclockid(th.ident))


def measure(rate: float, fps: float, duration: float, cls: type[Daemon] = Daemon) -> dict[str, float]:
    cfg: Config = load_config(None, "default")
    cfg = cfg.replace(loop=dataclasses.replace(cfg.loop, rate=rate))
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    daemon = cls(cfg, interface="virtual", channel=channel)
    th = threading.Thread(target=daemon.run, daemon=True)
    th.start()
    with Sender(channel, fps):
        time.sleep(1.0)  # warm-up: imports, caches, first ticks
        n0, ticks0, missed0, frames0 = len(daemon.lateness_ns), daemon.ticks, daemon.missed_ticks, daemon.frames
        cpu0, t0 = thread_cpu(th), time.monotonic()
        time.sleep(duration)
        cpu1, t1 = thread_cpu(th), time.monotonic()
        lat = list(daemon.lateness_ns)[n0 - len(daemon.lateness_ns) :] if n0 else list(daemon.lateness_ns)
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
        "fps_target": fps,
        "fps": frames / elapsed,
        "ticks": ticks,
        "missed": missed,
        "p50": statistics.median(lat_us),
        "p99": lat_us[min(len(lat_us) - 1, int(0.99 * len(lat_us)))],
        "max": lat_us[-1],
        "cpu_per_s": (cpu1 - cpu0) / elapsed,
        "stop_s": stop_time,
        "valid": float(valid),
    }


def show(label: str, r: dict[str, float]) -> None:
    print(
        f"{label:<34} {r['rate']:>6.0f} Hz {r['fps']:>7.0f} fr/s  "
        f"ticks {r['ticks']:>6.0f}  missed {r['missed']:>3.0f}  "
        f"jitter p50 {r['p50']:>7.1f} µs  p99 {r['p99']:>7.1f} µs  max {r['max']:>8.1f} µs  "
        f"loop CPU {100 * r['cpu_per_s']:>5.1f} %  valid {r['valid']:.0f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=5.0, help="seconds measured per case (after 1 s warm-up)")
    args = ap.parse_args()
    gc.collect()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"daemon loop on the virtual bus, {args.duration:g} s per case; lateness of each tick behind its deadline")
    print(f"machine: {os.cpu_count()} CPUs, load average {load} (other work on the machine shows up as jitter)")
    car = 250.0  # SteeringWheel + ESP_Sensors at 100 Hz, WheelSpeeds at 50 Hz
    flood = 8000.0
    r100 = measure(100.0, car, args.duration)
    show("normal traffic", r100)
    r1k = measure(1000.0, car, args.duration)
    show("normal traffic", r1k)
    f100 = measure(100.0, flood, args.duration)
    show("flood 8000 frames/s", f100)
    f1k = measure(1000.0, flood, args.duration)
    show("flood 8000 frames/s", f1k)
    t100 = measure(100.0, flood, args.duration, ThreadedDaemon)
    show("flood, reader thread + queue (alt.)", t100)
    per_frame = (f100["cpu_per_s"] - r100["cpu_per_s"]) / max(1.0, f100["fps"] - r100["fps"])
    print(f"loop CPU time per received frame: {per_frame * 1e6:.1f} µs (100 Hz, flood minus normal traffic)")
    print(f"stop() to loop end: {max(r['stop_s'] for r in (r100, r1k, f100, f1k)) * 1000:.1f} ms (worst case)")
    goal = f100["missed"] == 0 and f100["p99"] < 1000.0
    print(f"goal at 100 Hz under the flood (no missed tick, p99 < 1 ms): {'met' if goal else 'NOT met'}")


if __name__ == "__main__":
    main()
