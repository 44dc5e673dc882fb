"""The daemon on a real vcan0, fed by canplayer, watched by candump -L, decoded by cantools.

The verdicts come from tools nobody here wrote: can-utils put the frames on the wire and
read them back, cantools decodes CVSI_Status from the DBC, and the CRC is recomputed from
the docs/method.md §7 parameters.

Live versus replay. The daemon ticks on its own clock, at a phase relative to the frames
that replay (which starts its ticks at the log's first frame) cannot know, and it stamps
each frame when it reads it. So:
- **exact**: the daemon's ``--record`` (every frame it fed, with the stamp it used, and every
  CVSI_Status it produced) replayed with ``--ticks-from-log`` must give, byte for byte, the
  CVSI_Status frames candump saw on the wire;
- **tick phase**: the record replayed as a user would (ticks at t0 + k/rate) must give the
  class histogram candump saw, each class within 2 ticks per class boundary + 3
  (see ``compare_histograms``);
- the *played log* replayed offline agrees with the live classes only as far as the daemon
  kept up with canplayer in real time. Under software emulation (~10x slower than the host)
  it does not always: it then reads queued frames in bursts, seconds late. That comparison
  and the daemon's receive lag are printed, not asserted; natively it is the same check.

Lost frames. What must hold is asserted: the daemon loses no frame it took off its socket
(its own frame count = the frames in its record, each one played, in order), and no
CVSI_Status it produced is missing on the wire. Input frames the *kernel* dropped because
the emulated machine stalled the daemon longer than its socket queue lasts (~200 frames)
are the host's load, not the daemon's doing: printed as a figure with the tick jitter,
never bounded (a bound there failed under load: ``27 <= 19``).
"""

from __future__ import annotations

import csv
import itertools
import time
from collections import Counter
from pathlib import Path

import cantools
import pytest
import vcan_tools
from vcan_tools import RAV4_DATA, REPO, Candump, DaemonProc, Frame

from cvsi_can.crc import e2e_crc

pytestmark = pytest.mark.socketcan

CVSI_DBC = REPO / "cvsi_can" / "dbc" / "cvsi.dbc"
STATUS_ID = 0x3E0  # CVSI_Status in dbc/cvsi.dbc (both shipped profiles broadcast it)
DIAG_ID = 0x3E1  # CVSI_Diag, the online learner's frame, every 10th tick
RAV4_LOG = RAV4_DATA / "rav4-comma2k19-seg40.log"  # comma2k19 (comma.ai), MIT licence
RAV4_IDS = (0x024, 0x025, 0x0AA)  # KINEMATICS, STEER_ANGLE_SENSOR, WHEEL_SPEEDS
DEFAULT_IDS = (0x0C2, 0x130, 0x1A0)  # SteeringWheel, ESP_Sensors, WheelSpeeds
RAV4_SECONDS = 15.0  # of the recording: in the VM everything is ~8x slower, and CI has 10 min
UNSTABLE = (-1, 4, 5)


def decode_status(frames: list[Frame], *, counter_gaps: int = 0) -> list[dict[str, float]]:
    """CVSI_Status as cantools reads it, after checking CRC, alive counter and SNA per frame.

    ``counter_gaps``: how many counter discontinuities are expected (frames the daemon
    computed while the bus was down were never sent).
    """
    db = cantools.database.load_file(str(CVSI_DBC))
    assert isinstance(db, cantools.database.can.Database)
    message = db.get_message_by_name("CVSI_Status")
    assert message.frame_id == STATUS_ID
    decoded: list[dict[str, float]] = []
    gaps = 0
    for i, f in enumerate(frames):
        assert f.arbitration_id == STATUS_ID and not f.is_extended_id and len(f.data) == 8, f
        assert f.data[0] == e2e_crc(STATUS_ID, f.data), f"frame {i}: CRC {f.data[0]:02X} wrong: {f.data.hex()}"
        raw = message.decode(f.data, decode_choices=False)
        assert isinstance(raw, dict)
        d = {name: float(value) for name, value in raw.items() if isinstance(value, int | float)}
        assert len(d) == len(raw), raw  # decode_choices=False: numbers only
        if decoded and d["Counter"] != (decoded[-1]["Counter"] + 1) % 16:
            gaps += 1
        if d["Valid"]:
            assert -1 <= d["CVSI"] <= 5, d
        else:
            assert d["CVSI"] == 15 - 1, f"frame {i}: Valid=0 but CVSI is not SNA: {d}"  # raw 15 "SNA", offset -1
        decoded.append(d)
    assert gaps == counter_gaps, f"{gaps} alive-counter discontinuities, expected {counter_gaps}"
    return decoded


def recorded(record: Path) -> tuple[list[Frame], list[Frame], list[Frame]]:
    """(frames the daemon fed to its core, CVSI_Status and CVSI_Diag frames it produced), from --record."""
    frames = vcan_tools.parse_candump_l(record.read_text())
    ours = (STATUS_ID, DIAG_ID)
    return (
        [f for f in frames if f.arbitration_id not in ours],
        [f for f in frames if f.arbitration_id == STATUS_ID],
        [f for f in frames if f.arbitration_id == DIAG_ID],
    )


def by_id(frames: list[Frame], can_id: int) -> list[bytes]:
    return [f.data for f in frames if f.arbitration_id == can_id]


def lost_frames(fed: list[Frame], played: list[Frame]) -> int:
    """How many played frames the daemon never fed; AssertionError if it fed one not played or out of order."""
    it = iter((f.arbitration_id, f.data) for f in played)
    for i, f in enumerate(fed):
        key = (f.arbitration_id, f.data)
        assert any(key == p for p in it), f"fed frame {i} {f} was not played (or out of order)"
    return len(played) - len(fed)


def run_daemon_on(log: Path, profile: str, ids: tuple[int, ...], work: Path) -> tuple[list[Frame], Path, int, str]:
    """Daemon on vcan0 while canplayer plays ``log``: (candump's CVSI_Status and CVSI_Diag,
    --record, input frames played, the daemon's closing summary line)."""
    record = work / "record.log"
    played = sum(1 for f in vcan_tools.parse_candump_l(log.read_text()) if f.arbitration_id in ids)
    t = [time.monotonic()]
    dump = Candump(work / "candump.log", ids=[STATUS_ID, DIAG_ID])
    try:
        with DaemonProc(work, "--profile", profile, "--record", str(record)) as daemon:
            t.append(time.monotonic())
            vcan_tools.canplayer(log)
            t.append(time.monotonic())
            daemon.wait_fed(played)
            time.sleep(0.3)  # a few ticks more: the inputs going stale at the end are part of the drive
            code = daemon.stop()
            t.append(time.monotonic())
            daemon_log = daemon.log()
    finally:
        on_wire = dump.stop()
    phases = [round(b - a, 1) for a, b in itertools.pairwise(t)]
    print(f"{profile} {log.name}: s to daemon READY, canplayer, drain+stop: {phases}")
    print(daemon_log[-1500:])
    assert code == 0, f"daemon exited {code}:\n{daemon_log}"
    summary = [line for line in daemon_log.splitlines() if "stopped after" in line]
    assert summary, f"no closing summary in the daemon's log:\n{daemon_log[-1500:]}"
    return on_wire, record, played, summary[-1]


def tick_jitter(produced: list[Frame], rate: float = 100.0) -> str:
    """Figures of the daemon's tick intervals (from its record's CVSI_Status stamps)."""
    gaps = sorted((b.timestamp - a.timestamp) * 1e3 for a, b in itertools.pairwise(produced))
    if not gaps:
        return "no ticks"
    period = 1e3 / rate

    def pct(p: float) -> float:
        return gaps[min(len(gaps) - 1, int(p * len(gaps)))]

    return (
        f"tick interval (nominal {period:g} ms) p50 {pct(0.5):.2f} ms, p99 {pct(0.99):.2f} ms, "
        f"max {gaps[-1]:.1f} ms over {len(gaps)} intervals"
    )


def replay_classes(log: Path, profile: str, work: Path, *extra: str) -> list[int | None]:
    """Per tick: the class ``cvsi-can replay`` gives (None when not valid)."""
    out_csv = work / f"{log.stem}.replay.csv"
    vcan_tools.run_cli(["replay", str(log), "--profile", profile, "--csv", str(out_csv), *extra], work / "replay.out")
    with out_csv.open() as fh:
        return [int(r["cvsi"]) if r["valid"] == "1" else None for r in csv.DictReader(fh)]


def check_live_against_replay(
    drive: Path, profile: str, ids: tuple[int, ...], work: Path
) -> tuple[Counter[int], Counter[int]]:
    """The whole chain on one drive; returns (live, replay) class histograms over valid ticks."""
    on_wire, record, played, summary = run_daemon_on(drive, profile, ids, work)

    fed, produced, produced_diag = recorded(record)
    # kernel filters at work: only the profile's frames reach the core, in order, none invented
    lost = lost_frames(fed, [f for f in vcan_tools.parse_candump_l(drive.read_text()) if f.arbitration_id in ids])
    # the daemon lost none of the frames it received: every one is in its record
    assert vcan_tools.status_field(summary, "frames") == len(fed), summary
    missed = vcan_tools.status_field(summary, "missed")
    print(
        f"{drive.name}: {played} input frames played, {len(fed)} fed to the core, {lost} dropped by the kernel "
        f"before the daemon read them; {missed} missed ticks; {tick_jitter(produced)}"
    )
    # on the wire (candump) = what the daemon says it produced, frame for frame, for both frames
    assert by_id(on_wire, STATUS_ID) == [f.data for f in produced]
    assert by_id(on_wire, DIAG_ID) == [f.data for f in produced_diag] and produced_diag
    assert abs(len(produced_diag) - len(produced) / 10) <= 1  # one CVSI_Diag every 10th tick
    status = decode_status([f for f in on_wire if f.arbitration_id == STATUS_ID])
    # Mid-drive ticks that are not valid: inputs went stale because the daemon's loop stalled
    # longer than the staleness timeout (3 cycle times, 30 ms). Natively that is ~0; under
    # emulation it reaches tens of percent, so it is printed, not asserted.
    valid_at = [i for i, d in enumerate(status) if d["Valid"]]
    assert valid_at, "no valid CVSI_Status at all"
    gaps = [i for i in range(valid_at[0], valid_at[-1]) if not status[i]["Valid"]]
    print(f"{drive.name}: {len(valid_at)} valid ticks, {len(gaps)} not valid (stale) in between")

    # exact: replaying the daemon's own record at its tick instants reproduces the wire bytes
    again = work / "ticks-from-log.log"
    vcan_tools.run_cli(
        ["replay", str(record), "--profile", profile, "--ticks-from-log", "-o", str(again)], work / "replay-ticks.out"
    )
    replayed = vcan_tools.parse_candump_l(again.read_text())
    for can_id in (STATUS_ID, DIAG_ID):
        assert by_id(replayed, can_id) == by_id(on_wire, can_id), hex(can_id)

    # tick phase only: a user's replay of the daemon's record, ticking at t0 + k/rate on the
    # record's clock, against what candump saw
    live_hist = Counter(int(d["CVSI"]) for d in status if d["Valid"])
    phase = replay_classes(record, profile, work)
    compare_histograms("record replayed", live_hist, phase)

    # the played log itself, replayed as a user would: equal only as far as the daemon kept up
    # with the player in real time (figures printed, see the module docstring)
    offline = replay_classes(drive, profile, work)
    offline_hist = Counter(c for c in offline if c is not None)
    lag = receive_lag(fed, drive, ids) if not lost else float("nan")
    print(
        f"{drive.name}: daemon receive lag behind canplayer up to {lag:.2f} s; offline replay of the log: "
        f"{sorted(offline_hist.items())}"
    )
    return live_hist, offline_hist


def compare_histograms(what: str, live: Counter[int], ticks: list[int | None]) -> None:
    """Live class histogram within 2 ticks per class boundary (+3 at the ends) of a replay's.

    A tick-phase offset moves each class boundary by less than one tick; the estimator's
    filters, stepped at the ticks, can move it by one more. The first and last valid ticks
    (inputs appearing, going stale) may fall either side: 3 ticks.
    """
    hist = Counter(c for c in ticks if c is not None)
    boundaries: Counter[int | None] = Counter()
    for a, b in itertools.pairwise(ticks):
        if a != b:
            boundaries[a] += 1
            boundaries[b] += 1
    print(f"live {sorted(live.items())}; {what}: {sorted(hist.items())}")
    for cls in set(live) | set(hist):
        tolerance = 2 * boundaries[cls] + 3
        assert abs(live[cls] - hist[cls]) <= tolerance, (what, cls, tolerance, live, hist)


def receive_lag(fed: list[Frame], drive: Path, ids: tuple[int, ...]) -> float:
    """Largest delay of the daemon's receive stamps behind the log's own timing (first frame aligned)."""
    played = [f for f in vcan_tools.parse_candump_l(drive.read_text()) if f.arbitration_id in ids]
    return max(
        (r.timestamp - fed[0].timestamp) - (p.timestamp - played[0].timestamp)
        for r, p in zip(fed, played, strict=False)
    )


def test_rav4_recording_through_the_daemon(vcan0: str, tmp_path: Path) -> None:
    drive = vcan_tools.slice_log(RAV4_LOG, tmp_path / "rav4.log", RAV4_SECONDS)
    live, offline = check_live_against_replay(drive, "toyota-rav4", RAV4_IDS, tmp_path)
    # a normal commute (tests/files/rav4/README.md): no unstable class, live or offline
    assert not [c for c in UNSTABLE if live[c] or offline[c]], (live, offline)


def test_simulated_breakaway_through_the_daemon(vcan0: str, tmp_path: Path) -> None:
    drive = tmp_path / "breakaway.log"
    vcan_tools.run_cli(
        ["simulate", "--scenario", "breakaway", "--seed", "1", "-o", str(drive), "--channel", "can0"],
        tmp_path / "simulate.out",
    )
    live, offline = check_live_against_replay(drive, "default", DEFAULT_IDS, tmp_path)
    # the drive's point: the break-away the offline replay flags is flagged live too
    assert offline[5] >= 20 and live[5] >= 1, (live, offline)
