"""The daemon under a flood of unrelated frames, and with vcan0 taken down and up again."""

from __future__ import annotations

import itertools
import subprocess
import time
from pathlib import Path

import can
import pytest
import vcan_tools
from test_vcan_daemon import STATUS_ID, decode_status
from vcan_tools import CHANNEL, Candump, DaemonProc

pytestmark = pytest.mark.socketcan

WINDOW = 5.0  # s per measured phase


def _window_frames(frames: list[vcan_tools.Frame], start: float, end: float) -> int:
    return sum(1 for f in frames if start <= f.timestamp < end)


def test_flood_of_unrelated_ids_is_filtered_in_the_kernel(vcan0: str, tmp_path: Path) -> None:
    """cangen at full rate: the daemon's kernel filters keep every flood frame away from it.

    Phases of WINDOW s each, one daemon run: quiet; flood; flood with an unfiltered
    python-can reader in this process for comparison (what reading the flood costs).
    """
    dump = Candump(tmp_path / "candump.log", ids=[STATUS_ID])
    flood: subprocess.Popen[bytes] | None = None
    try:
        with DaemonProc(tmp_path, "--profile", "default") as daemon:
            marks = [time.time()]
            cpu = [daemon.cpu_seconds()]
            time.sleep(WINDOW)
            marks.append(time.time())
            cpu.append(daemon.cpu_seconds())
            frames_before = vcan_tools.status_field(daemon.last_status(), "frames")
            tx0 = vcan_tools.kernel_can_tx_frames()
            # random 29-bit IDs, random data, no gap: as fast as this machine can send
            flood = subprocess.Popen(["cangen", CHANNEL, "-g", "0", "-e", "-I", "r", "-L", "8", "-D", "r", "-i"])
            time.sleep(WINDOW)
            marks.append(time.time())
            cpu.append(daemon.cpu_seconds())
            tx1 = vcan_tools.kernel_can_tx_frames()
            ref_frames, ref_cpu = 0, time.thread_time()
            with can.Bus(interface="socketcan", channel=vcan0) as bus:  # no filters: sees it all
                end = time.monotonic() + WINDOW
                while time.monotonic() < end:
                    if bus.recv(timeout=0.1) is not None:
                        ref_frames += 1
            ref_cpu = time.thread_time() - ref_cpu
            marks.append(time.time())
            cpu.append(daemon.cpu_seconds())
            flood.terminate()
            flood.wait(timeout=30)
            time.sleep(1.5)  # one more STATUS= after the flood
            frames_after = vcan_tools.status_field(daemon.last_status(), "frames")
            missed = vcan_tools.status_field(daemon.last_status(), "missed")
            assert daemon.stop() == 0, daemon.log()
    finally:
        if flood is not None and flood.poll() is None:
            flood.kill()
        on_wire = dump.stop()

    decode_status(on_wire)  # every tick on the wire, CRC and counter unbroken through the flood
    quiet_cpu, flood_cpu, ref_phase_cpu = (b - a for a, b in itertools.pairwise(cpu))
    ticks = [_window_frames(on_wire, a, b) for a, b in itertools.pairwise(marks)]
    flood_rate = (tx1 - tx0) / WINDOW
    print(
        f"flood: {flood_rate:,.0f} frames/s offered (kernel TXF); daemon fed {frames_after - frames_before} of them, "
        f"missed ticks {missed}\n"
        f"  daemon CPU: quiet {quiet_cpu / WINDOW:.1%}, flood {flood_cpu / WINDOW:.1%}, "
        f"flood + unfiltered reader {ref_phase_cpu / WINDOW:.1%}\n"
        f"  CVSI_Status frames per {WINDOW:g} s phase: {ticks}\n"
        f"  unfiltered python-can reader: {ref_frames / WINDOW:,.0f} frames/s, CPU {ref_cpu / WINDOW:.1%}"
    )
    assert flood_rate >= 2000 and ref_frames >= 100, "the flood was no flood"
    assert frames_after == frames_before == 0, "flood frames reached the daemon: kernel filters not applied"
    # Its CPU barely moves (emulation noise allowed: twice the quiet figure plus 5 % of a CPU)
    assert flood_cpu <= 2 * quiet_cpu + 0.05 * WINDOW
    # and it keeps ticking (100 Hz nominal; under emulation at least half of the quiet phase's ticks)
    assert min(ticks[1:]) >= 0.5 * ticks[0] > 0


def test_link_down_and_up_mid_run(link_restored: str, tmp_path: Path) -> None:
    """``ip link set vcan0 down`` mid-drive: reported, reconnected after ``up``, sending and valid again."""
    drive = tmp_path / "ramp.log"
    vcan_tools.run_cli(
        ["simulate", "--scenario", "ramp-steer", "--duration", "8", "-o", str(drive)], tmp_path / "simulate.out"
    )
    before = vcan_tools.slice_log(drive, tmp_path / "before.log", 3.0)
    after = vcan_tools.slice_log(drive, tmp_path / "after.log", 3.0, start=4.0)
    dump = Candump(tmp_path / "candump.log", ids=[STATUS_ID], extra=["-D"])  # -D: survive the link going down
    try:
        with DaemonProc(tmp_path, "--profile", "default") as daemon:
            vcan_tools.canplayer(before)
            t_down = time.monotonic()
            vcan_tools.link_down()
            wall_down = time.time()
            reported = daemon.notify.wait_for(lambda f: "bus down" in f.get("STATUS", ""), 60, since=t_down)
            time.sleep(2.0)
            t_up = time.monotonic()
            wall_up = time.time()
            vcan_tools.link_up()
            resumed = daemon.notify.wait_for(
                lambda f: f.get("STATUS", "").startswith("running") and "bus up" in f.get("STATUS", ""), 60, since=t_up
            )
            vcan_tools.canplayer(after)
            daemon.wait_fed(sum(1 for _ in before.open()) + sum(1 for _ in after.open()))
            assert daemon.stop() == 0
            log = daemon.log()
    finally:
        on_wire = dump.stop()
    print(log[-1500:])
    print(
        "statuses around the fault:",
        sorted(set(s.split(";")[0] + ";" + s.split(";")[3] for s in daemon.notify.statuses())),
    )
    assert reported, "daemon never reported 'bus down' on its status"
    assert resumed, "daemon never reported running on an up bus again"
    assert "failed" in log and "reconnected" in log, log
    assert vcan_tools.status_field(log.splitlines()[-1], "reconnects") >= 1
    status = decode_status(on_wire, counter_gaps=1)  # ticks computed while down were never sent
    frames_after = [d for f, d in zip(on_wire, status, strict=True) if f.timestamp > wall_up]
    frames_before = [d for f, d in zip(on_wire, status, strict=True) if f.timestamp < wall_down]
    assert any(d["Valid"] for d in frames_before), "no valid CVSI before the fault"
    assert any(d["Valid"] for d in frames_after), "sending, but never valid again after the link came back"
