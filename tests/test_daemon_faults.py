"""The daemon never hangs and never stops broadcasting (issue 18: F18, F19, F21, learnt state on SIGHUP).

Each test reproduces a defect found by an adversarial run against the daemon before its fix:

- F19: the config path turned into a FIFO, then SIGHUP: the tick loop blocked in ``open`` for
  ever (no frames, no watchdog, SIGTERM ignored);
- F18: a reload parsed the config and DBC in the tick thread: no frames while it ran;
- F21: ``--record`` followed a symlink and truncated its target, truncated the previous
  recording, and a full disk ended the daemon;
- a reload reset what the core had learnt (the yaw-rate offset; the class in a steady turn
  moved) and restarted the CVSI_Status alive counter.

The verdicts count ticks and frames, never wall-clock time: a slow machine makes a test
slower, not red.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import math
import os
import re
import resource
import signal
import socket
import stat
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from test_daemon import (
    DB,
    STATUS,
    Car,
    Running,
    Tick,
    _cvsi_can,
    _env,
    _wait_for,
    check_frame,
    steady_turn,
)

from cvsi_can.config import Config, load_config
from cvsi_can.daemon import Daemon
from cvsi_can.io.candump import parse_line
from cvsi_can.recorder import Recorder, RecordError, rotated_name
from cvsi_can.types import TickOutput

DIAG = DB.get_message_by_name("CVSI_Diag")

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "n.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(30.0)
    yield sock, path
    sock.close()


def wait_until(cond: Callable[[], bool], what: str, timeout: float = 60.0) -> None:
    """Poll ``cond``; the timeout only detects a hang, it is not the thing tested."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.005)


def counters(ticks: list[Tick]) -> list[int]:
    return [t.payload[1] & 0x0F for t in ticks]


def assert_counter_continuous(ticks: list[Tick]) -> None:
    """The CVSI_Status alive counter steps by 1 (mod 16) from each frame to the next."""
    jumps = [(i, a, b) for i, (a, b) in enumerate(itertools.pairwise(counters(ticks))) if (b - a) & 0xF != 1]
    assert not jumps, f"alive counter jumps at frames {jumps[:5]}"


# ------------------------------------------------------------------------------------------- F18
def test_f18_a_slow_reload_keeps_the_broadcast_going(config: Config, channel: str) -> None:
    """While a reload is still reading/parsing, every tick goes out with the old config."""
    release = threading.Event()
    loading = threading.Event()
    fast = config.replace(loop=dataclasses.replace(config.loop, rate=200.0))

    def slow_reload() -> Config:
        loading.set()
        release.wait(120)  # as long as the test likes: a parse that takes its time
        return fast

    listener = can.Bus(interface="virtual", channel=channel)
    received: list[can.Message] = []
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            msg = listener.recv(0.05)
            if msg is not None and msg.arbitration_id == STATUS.frame_id:
                received.append(msg)

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    try:
        with (
            Car(channel, state=steady_turn(20.0, 30.0)),
            Running(
                lambda cb: Daemon(config, interface="virtual", channel=channel, on_tick=cb, reload=slow_reload)
            ) as r,
        ):
            r.wait_ticks(100)
            r.daemon.request_reload()
            wait_until(loading.is_set, "the reload started")
            on_bus0, missed0 = len(received), r.daemon.missed_ticks
            r.phase = "reloading"
            r.wait_ticks(100)  # the reload is still blocked: these ticks must happen anyway
            # ... and reach the bus: the listener thread may trail the tick callback on a loaded
            # machine, so wait for it (a loop blocked by the reload would send nothing at all)
            wait_until(lambda: len(received) - on_bus0 >= 100, "100 CVSI_Status frames during the reload")
            during = r.daemon.status
            on_bus = len(received) - on_bus0
            missed = r.daemon.missed_ticks - missed0
            release.set()
            wait_until(lambda: r.daemon.reloads == 1, "the reload finished")
            r.phase = "after"
            r.wait_ticks(100)
    finally:
        stop.set()
        th.join(5)
        listener.shutdown()
    assert during.reloading and "reload in progress" in during.summary()
    assert during.rate == 100.0  # still the old config
    # frames kept coming on the bus during the reload (the loop was not waiting for it): more
    # ticks went out than were skipped (skips there are the machine's load, never the reload)
    assert on_bus >= 100, on_bus
    assert missed < on_bus, (missed, on_bus)
    assert r.daemon.rate == 200.0 and r.daemon.config is fast
    # every frame on the bus decodes, and the alive counter never restarted
    assert_counter_continuous(r.ticks)
    assert all(check_frame(t)["Valid"] == 1 and check_frame(t)["CVSI"] == 1 for t in r.of("after")[-50:])


# ------------------------------------------------------------------------------------------- F19
def test_f19_a_reload_blocked_on_a_fifo_is_abandoned_and_the_loop_ticks_on(
    config: Config, channel: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    fifo = tmp_path / "config.toml"
    os.mkfifo(fifo)

    def read_blocking() -> Config:
        # any loader that blocks: here a plain open() of a FIFO nobody writes to (config.py
        # itself now refuses FIFOs up front; the daemon must not depend on every loader doing so)
        fifo.read_text()
        return config

    supply: list[Callable[[], Config]] = [read_blocking, lambda: config]

    def reload() -> Config:
        return supply.pop(0)()

    try:
        with Running(
            lambda cb: Daemon(
                config, interface="virtual", channel=channel, on_tick=cb, reload=reload, reload_timeout=0.5
            )
        ) as r:
            r.wait_ticks(20)
            core0 = r.daemon.core
            r.daemon.request_reload()
            n0 = len(r.ticks)
            wait_until(lambda: r.daemon.reload_failures == 1, "the blocked reload was abandoned")
            assert len(r.ticks) > n0  # the loop went on meanwhile
            abandoned = r.daemon.reloader.abandoned
            assert abandoned and abandoned[0].thread.is_alive()  # its worker still blocks in open()
            assert r.daemon.core is core0 and r.daemon.config is config
            assert any(
                rec.levelno == logging.ERROR and "previous config: abandoned after 0.5 s" in rec.getMessage()
                for rec in caplog.records
            ), [rec.getMessage() for rec in caplog.records]
            # a second SIGHUP works although the first worker may still block in open()
            r.daemon.request_reload()
            wait_until(lambda: r.daemon.reloads == 1, "the next reload went through")
            r.wait_ticks(10)
    finally:
        # release a worker still blocked opening the FIFO for reading
        with contextlib.suppress(OSError):
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    assert r.code == 0


def test_f19_sigterm_ends_the_process_during_a_reload_blocked_on_a_fifo(
    tmp_path: Path, notify_socket: tuple[socket.socket, str]
) -> None:
    """The adversarial run's reproduction: config replaced by a FIFO, SIGHUP, then SIGTERM."""
    sock, path = notify_socket
    cfg = tmp_path / "c.toml"
    cfg.write_text("[loop]\nrate = 100.0\n")
    env = _env(path) | {"WATCHDOG_USEC": "400000"}  # a ping every 100 ms while the loop ticks
    proc = subprocess.Popen(
        [*_cvsi_can(), "run", "-i", "virtual", "-c", f"f19-{uuid.uuid4().hex[:8]}", "--config", str(cfg)],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(sock, "READY=1")
        cfg.unlink()
        os.mkfifo(cfg)
        proc.send_signal(signal.SIGHUP)
        _wait_for(sock, "RELOADING=1")
        # the loop keeps ticking (and so feeding the watchdog) while the reload blocks
        for _ in range(5):
            _wait_for(sock, "WATCHDOG=1")
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)  # a hang detector, not a timing requirement
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        with contextlib.suppress(OSError):
            os.close(os.open(cfg, os.O_WRONLY | os.O_NONBLOCK))
    err = proc.stderr.read() if proc.stderr else ""
    assert code == 0, err


# --------------------------------------------------------------------- learnt state across SIGHUP
def test_a_reload_in_a_steady_turn_changes_nothing_on_the_bus(config: Config, config_file: Path, channel: str) -> None:
    """Same config reloaded mid-turn: every frame around the swap Valid=1, class 1, counter continuous."""
    with (
        Car(channel, state=steady_turn(20.0, 30.0)),
        Running(
            lambda cb: Daemon(
                config, interface="virtual", channel=channel, on_tick=cb, reload=lambda: load_config(config_file)
            )
        ) as r,
    ):
        r.wait_ticks(300)
        r.phase = "around"
        r.daemon.request_reload()
        wait_until(lambda: r.daemon.reloads == 1, "the reload finished")
        r.wait_ticks(150)
    around = [*r.of("start")[-50:], *r.of("around")]
    sigs = [check_frame(t) for t in around]
    assert [i for i, s in enumerate(sigs) if s["Valid"] != 1 or s["CVSI"] != 1] == []
    assert_counter_continuous(r.ticks)


def test_sighup_keeps_the_learnt_yaw_offset_unless_the_vehicle_changes(
    config: Config, config_file: Path, channel: str
) -> None:
    """A yaw-rate sensor reading +0.5 °/s on a straight drive: the learnt offset survives a
    reload of the same vehicle; a changed vehicle starts learning again."""
    changed = config.replace(vehicle=dataclasses.replace(config.vehicle, mass=config.vehicle.mass * 1.01))
    supply: list[Callable[[], Config]] = [lambda: load_config(config_file), lambda: changed]
    seen: list[tuple[int, float, float]] = []  # (reloads so far, offset, learned time) per tick
    daemons: list[Daemon] = []

    def hook(out: TickOutput, payload: bytes) -> None:
        d = daemons[0]
        off = d.core.state.offset
        seen.append((d.reloads, off.offset, off.learned_time))

    def make(cb: Callable[[TickOutput, bytes], None]) -> Daemon:
        d = Daemon(config, interface="virtual", channel=channel, on_tick=cb, reload=lambda: supply.pop(0)())
        daemons.append(d)
        return d

    straight = {"v": 20.0, "swa": 0.0, "yaw": 0.5, "ay": 0.0}
    with Car(channel, state=straight), Running(make, hook) as r:
        r.wait_ticks(200)
        for n in (1, 2):
            r.daemon.request_reload()
            wait_until(lambda: r.daemon.reloads == n, f"reload {n}")  # noqa: B023 - called at once
            r.wait_ticks(20)
    before = [s for s in seen if s[0] == 0]
    same = [s for s in seen if s[0] == 1]
    other = [s for s in seen if s[0] == 2]
    offset0, learned0 = before[-1][1], before[-1][2]
    assert offset0 > 0.3 * 0.5 * 3.14159 / 180  # it has learnt a good part of the 0.5 °/s
    # same vehicle: the first tick of the new core goes on from where the old one was
    assert same[0][2] > learned0 and abs(same[0][1] - offset0) < 0.05 * offset0, (before[-1], same[0])
    # the vehicle changed: learning starts again from zero
    assert other[0][2] < 0.1 and abs(other[0][1]) < 0.2 * offset0, (same[-1], other[0])


# ------------------------------------------------------------------------------------------- F21
def test_f21_record_refuses_a_symlink_and_leaves_its_target_alone(tmp_path: Path) -> None:
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    link = tmp_path / "rec.log"
    link.symlink_to(target)
    dangling = tmp_path / "dangling.log"
    dangling.symlink_to(tmp_path / "nowhere" / "x.log")
    for path in (link, dangling):
        res = subprocess.run(
            [*_cvsi_can(), "run", "-i", "virtual", "-c", "x", "--record", str(path)],
            capture_output=True,
            text=True,
            timeout=120,
            env=_env("/nonexistent"),
        )
        assert res.returncode == 1, res.stderr
        assert f"--record {path}: is a symbolic link" in res.stderr
        assert "Traceback" not in res.stderr
    assert target.read_text() == "keep me\n"
    assert not (tmp_path / "nowhere").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling.log", "precious.txt", "rec.log"]


def test_f21_an_existing_recording_is_kept_and_the_new_one_gets_its_own_name(tmp_path: Path) -> None:
    old = tmp_path / "can0.log"
    old.write_text("(1.000000) can0 0C2#00\n")
    started = 1797312355.0  # 2026-12-15 05:25:55 UTC
    rec = Recorder.open(old, started=started)
    rec.write("(2.000000) can0 0C2#01\n")
    rec.close()
    assert old.read_text() == "(1.000000) can0 0C2#00\n"  # untouched
    assert rec.kept == old and rec.path == tmp_path / "can0.20261215T052555Z.log"
    assert rec.path.read_text() == "(2.000000) can0 0C2#01\n"
    assert stat.S_IMODE(rec.path.stat().st_mode) & ~0o644 == 0  # 0644 less the umask
    # a restart within the same second: a third name, still nothing overwritten
    again = Recorder.open(old, started=started)
    again.close()
    assert again.path == tmp_path / "can0.20261215T052555Z-1.log"
    assert rec.path.read_text() == "(2.000000) can0 0C2#01\n"
    assert rotated_name(Path("/x/y.log"), started) == Path("/x/y.20261215T052555Z.log")
    with pytest.raises(RecordError, match="not a regular file"):
        Recorder.open(tmp_path)


def test_f21_a_full_disk_stops_the_recording_not_the_broadcast(
    config: Config, channel: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Writes to /dev/full fail with ENOSPC, as on a full file system."""
    path = tmp_path / "rec.log"

    def open_on_full_disk(requested: str | Path, started: float | None = None) -> Recorder:
        return Recorder(os.open("/dev/full", os.O_WRONLY | os.O_CLOEXEC), Path(requested))

    monkeypatch.setattr(Recorder, "open", staticmethod(open_on_full_disk))
    with (
        Car(channel, state=steady_turn(20.0, 30.0)),
        Running(lambda cb: Daemon(config, interface="virtual", channel=channel, record=path, on_tick=cb)) as r,
    ):
        wait_until(lambda: bool(r.daemon.record_error), "the write failed")
        failed_at = len(r.ticks)
        r.wait_ticks(100)
        status = r.daemon.status
    assert "No space left on device" in r.daemon.record_error
    assert status.record.startswith("recording stopped: No space left on device")
    assert status.record in status.summary()
    assert r.daemon.recorder is None
    # broadcasting went on, with valid frames, every one sent
    after = r.ticks[failed_at:]
    assert len(after) >= 100 and all(check_frame(t)["Valid"] == 1 for t in after[-20:])
    assert status.tx_sent == status.ticks
    assert r.code == 0


def _limit_file_size() -> None:
    # EFBIG beyond 8 KiB, like a quota or a full disk; Python itself ignores SIGXFSZ
    resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))


def test_f21_the_process_keeps_broadcasting_when_its_recording_cannot_grow(
    tmp_path: Path, notify_socket: tuple[socket.socket, str]
) -> None:
    sock, path = notify_socket
    record = tmp_path / "rec.log"
    proc = subprocess.Popen(
        [*_cvsi_can(), "run", "-i", "virtual", "-c", f"f21-{uuid.uuid4().hex[:8]}", "--record", str(record)],
        env=_env(path),
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_limit_file_size,
    )
    try:
        _wait_for(sock, "READY=1")
        while True:
            m = _wait_for(sock, "STATUS=")[-1]
            if "recording stopped" in m:
                break
        ticks_then = int(re.search(r"ticks (\d+)", m).group(1))  # type: ignore[union-attr]
        ticks_later = ticks_then
        for _ in range(5):  # the next status lines (one a second) count on
            later = _wait_for(sock, "STATUS=")[-1]
            ticks_later = int(re.search(r"ticks (\d+)", later).group(1))  # type: ignore[union-attr]
            if ticks_later > ticks_then:
                break
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert code == 0, err
    assert ticks_later > ticks_then  # still ticking (and sending) after the recording stopped
    assert "File too large" in m and "File too large" in err and "still broadcasting" in err
    # what was recorded is whole lines, each a CVSI_Status or CVSI_Diag frame the daemon produced
    text = record.read_text()
    assert text.endswith("\n") and 0 < len(text) <= 8192
    frames = [parse_line(line) for line in text.splitlines()]
    assert all(f is not None and f.arbitration_id in (STATUS.frame_id, DIAG.frame_id) for f in frames)
    assert sum(f.arbitration_id == STATUS.frame_id for f in frames if f is not None) > 0


# ------------------------------------------- supervision and learner state across SIGHUP (offline)
def _reload_drive(end: float, freeze_at: float) -> list[tuple[float, can.Message]]:
    """(t, frame) of 2 s straight then a steady turn at 20 m/s (Table 1 car), the DBC's cycle
    times, an LSB of noise on every sensor but the steering wheel; WheelSpeedRL frozen from
    ``freeze_at`` (its ECU goes on sending the last value)."""
    car = Car.__new__(Car)  # only its frame builder: no bus, no thread
    car.counters = {}
    frames: list[tuple[float, can.Message]] = []
    rl_frozen: float | None = None
    for k in range(round(end / 0.01)):
        t = k * 0.01
        s = steady_turn(20.0, 0.0 if t < 2.0 else 30.0)
        wobble = ((k * 7) % 5 - 2) / 2.0  # -1 .. 1, deterministic
        kmh = s["v"] * 3.6 + 0.1 * wobble
        dv = math.radians(s["yaw"]) * 1.5 / 2 * 3.6
        frames.append((t, car.frame("SteeringWheel", SteeringWheelAngle=s["swa"], SteeringWheelSpeed=0.0)))
        esp = {"YawRate": s["yaw"] + 0.01 * wobble, "LateralAccel": s["ay"] + 0.002 * wobble}
        frames.append((t + 0.001, car.frame("ESP_Sensors", **esp, LongitudinalAccel=0.0)))
        if k % 2 == 0:
            rl = kmh - dv
            if t >= freeze_at:
                rl_frozen = rl if rl_frozen is None else rl_frozen
                rl = rl_frozen
            wheels = {"WheelSpeedFL": kmh - dv, "WheelSpeedFR": kmh + dv, "WheelSpeedRL": rl, "WheelSpeedRR": kmh + dv}
            frames.append((t + 0.002, car.frame("WheelSpeeds", **wheels)))
    return frames


def _drive_daemon(
    config: Config, channel: str, frames: list[tuple[float, can.Message]], end: float, reload_at: float, new: Config
) -> tuple[Daemon, list[TickOutput], list[TickOutput], str]:
    """The daemon's ingest/tick/reload path without its thread (deterministic): the frames fed
    at their times, a tick every 10 ms, at ``reload_at`` the swap to ``new``; beside it a core
    that never reloads. Returns the daemon, its outputs and the reference's after the swap."""
    from cvsi_can.core import MonitorCore
    from cvsi_can.reload import ReloadResult

    bus = can.Bus(interface="virtual", channel=channel)
    d = Daemon(config, bus=bus, status_interval=0)
    ref = MonitorCore(config)
    t0 = 1_797_300_000.0
    outs: list[TickOutput] = []
    refs: list[TickOutput] = []
    i = 0
    try:
        for k in range(1, round(end / 0.01)):
            now = k * 0.01
            while i < len(frames) and frames[i][0] < now - 0.0005:
                t, msg = frames[i]
                us = round((t0 + t) * 1e6)
                d._ingest(msg, us)
                ref.feed(us / 1e6, msg.arbitration_id, bytes(msg.data))
                i += 1
            out, _ = d.core.tick(t0 + now)
            r, _ = ref.tick(t0 + now)
            if now > reload_at:
                outs.append(out)
                refs.append(r)
            if abs(now - reload_at) < 0.004:
                assert d._finish_reload(ReloadResult(new, MonitorCore(new)))
    finally:
        bus.shutdown()
    return d, outs, refs, ref.diag.view().__repr__()


def _health(out: TickOutput) -> tuple[Any, ...]:
    return (out.valid, out.cvsi, sorted(out.stale), sorted(out.implausible))


def test_a_reload_that_changes_no_input_keeps_the_frozen_timers_and_what_was_learnt(
    config: Config, channel: str
) -> None:
    """A wheel-speed sensor frozen for 3 s (flagged implausible after 1 s) and a learner that has
    learnt vch²: a reload that only changes stale_factor and an input's timeout (no decoding
    changes) goes on as if there had been none — the wheel stays flagged from the first tick,
    every tick's health equals a core that never reloaded, the learner goes on from its state."""
    sources = dict(config.signals.sources)
    sources["yaw_rate"] = dataclasses.replace(sources["yaw_rate"], timeout=0.2)
    new = config.replace(
        loop=dataclasses.replace(config.loop, stale_factor=12.0),
        signals=dataclasses.replace(config.signals, sources=sources),
    )
    frames = _reload_drive(11.0, freeze_at=6.0)
    d, outs, refs, ref_view = _drive_daemon(config, channel, frames, 11.0, 9.0, new)
    assert d.reloads == 1 and d.config.loop.stale_factor == 12.0
    assert all("wheel_speed_rl" in o.implausible and not o.valid for o in outs), [_health(o) for o in outs[:3]]
    assert [_health(o) for o in outs] == [_health(r) for r in refs]
    state = d.core.diag.state
    assert state.k_updates > 0 and state.steer_offset_updates > 0  # it had learnt, and goes on
    assert repr(d.core.diag.view()) == ref_view


@pytest.mark.parametrize("change", ["vehicle", "signal"])
def test_a_reload_that_changes_the_vehicle_or_an_input_starts_supervision_and_learning_again(
    config: Config, channel: str, change: str
) -> None:
    """The documented reset (reload.carry_over): a changed vehicle (mass) or signal map (the
    wheel speed's invalid raw values) starts the frozen-wheel timer at the swap — flagged again
    WHEEL_STUCK_TIME after the primed frame — and the learner from its prior."""
    from cvsi_can.core import WHEEL_STUCK_TIME
    from cvsi_can.io.diag import NO_DATA

    if change == "vehicle":
        new = config.replace(vehicle=dataclasses.replace(config.vehicle, mass=config.vehicle.mass * 1.01))
    else:
        sources = dict(config.signals.sources)
        sources["wheel_speed_rl"] = dataclasses.replace(sources["wheel_speed_rl"], invalid=(7999,))
        new = config.replace(signals=dataclasses.replace(config.signals, sources=sources))
    frames = _reload_drive(11.0, freeze_at=6.0)
    d, outs, refs, _ = _drive_daemon(config, channel, frames, 11.0, 9.0, new)
    assert d.reloads == 1
    assert all("wheel_speed_rl" in r.implausible for r in refs)  # without the reload: flagged all along
    flagged = [o.time for o in outs if "wheel_speed_rl" in o.implausible]
    primed = max(t for t, m in frames if m.arbitration_id == 0x1A0 and t < 9.0)
    first = flagged[0] - 1_797_300_000.0
    assert abs(first - (primed + WHEEL_STUCK_TIME)) < 0.025, (first, primed)
    assert flagged[-1] == outs[-1].time and len(flagged) == sum(1 for o in outs if o.time >= flagged[0])
    view = d.core.diag.view()
    assert d.core.diag.state.k_updates == 0 or view.learn_state == NO_DATA
    assert d.core.diag.state.steer_offset_updates < 10
