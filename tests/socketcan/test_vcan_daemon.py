"""The daemon on a real vcan0, fed by canplayer, watched by candump -L, decoded by cantools.

Nothing here trusts the project's own bus code for the verdict: can-utils put the frames
on the wire and read them back, cantools decodes CVSI_Status from the DBC, and the CRC is
recomputed with the SPEC §7 parameters.
"""

from __future__ import annotations

import time
from pathlib import Path

import cantools
import pytest
import vcan_tools
from vcan_tools import REPO, SHARED_DATA, Candump, DaemonProc, Frame

from cvsi_can.crc import e2e_crc

pytestmark = pytest.mark.socketcan

CVSI_DBC = REPO / "cvsi_can" / "dbc" / "cvsi.dbc"
STATUS_ID = 0x3E0  # CVSI_Status in dbc/cvsi.dbc (both shipped profiles broadcast it)
RAV4_LOG = SHARED_DATA / "rav4-comma2k19-seg40.log"  # comma2k19 (comma.ai), MIT licence
RAV4_IDS = (0x024, 0x025, 0x0AA)  # KINEMATICS, STEER_ANGLE_SENSOR, WHEEL_SPEEDS
DRIVE_SECONDS = 20.0  # of the recording: in the VM everything is ~8x slower, and CI has 10 min


def decode_status(frames: list[Frame]) -> list[dict[str, float]]:
    """CVSI_Status as cantools reads it, after checking CRC and alive counter per frame."""
    message = cantools.database.load_file(str(CVSI_DBC)).get_message_by_name("CVSI_Status")
    assert message.frame_id == STATUS_ID
    decoded = []
    for i, f in enumerate(frames):
        assert f.arbitration_id == STATUS_ID and not f.is_extended_id and len(f.data) == 8, f
        assert f.data[0] == e2e_crc(STATUS_ID, f.data), f"frame {i}: CRC {f.data[0]:02X} wrong: {f.data.hex()}"
        d = message.decode(f.data, decode_choices=False)
        if i:
            assert d["Counter"] == (decoded[-1]["Counter"] + 1) % 16, f"frame {i}: counter jumps"
        if d["Valid"]:
            assert -1 <= d["CVSI"] <= 5, d
        else:
            assert d["CVSI"] == 15 - 1, f"frame {i}: Valid=0 but CVSI is not SNA: {d}"  # raw 15 "SNA", offset -1
        decoded.append(d)
    return decoded


def recorded(record: Path) -> tuple[list[Frame], list[Frame]]:
    """(frames the daemon fed to its core, CVSI_Status frames it produced), from --record."""
    frames = vcan_tools.parse_candump_l(record.read_text())
    return [f for f in frames if f.arbitration_id != STATUS_ID], [f for f in frames if f.arbitration_id == STATUS_ID]


def run_daemon_on(log: Path, profile: str, work: Path) -> tuple[list[Frame], Path, str]:
    """Daemon on vcan0 while canplayer plays ``log``; returns (candump's CVSI_Status, --record, daemon log)."""
    record = work / "record.log"
    t = [time.monotonic()]
    dump = Candump(work / "candump.log", ids=[STATUS_ID])
    t.append(time.monotonic())
    try:
        with DaemonProc(work, "--profile", profile, "--record", str(record)) as daemon:
            t.append(time.monotonic())
            vcan_tools.canplayer(log)
            t.append(time.monotonic())
            time.sleep(0.5)  # a few more ticks: the inputs going stale at the end are part of the story
            code = daemon.stop()
            t.append(time.monotonic())
            daemon_log = daemon.log()
    finally:
        on_wire = dump.stop()
    t.append(time.monotonic())
    print("phases (candump up, daemon ready, canplayer, daemon stop, candump stop):", [round(b - a, 1) for a, b in zip(t, t[1:])])
    assert code == 0, f"daemon exited {code}:\n{daemon_log}"
    return on_wire, record, daemon_log


def test_rav4_recording_through_the_daemon(vcan0: str, tmp_path: Path) -> None:
    drive = vcan_tools.slice_log(RAV4_LOG, tmp_path / "rav4.log", DRIVE_SECONDS)
    on_wire, record, daemon_log = run_daemon_on(drive, "toyota-rav4", tmp_path)

    fed, produced = recorded(record)
    # Kernel filters at work, nothing lost: exactly the profile's frames of the drive, in order.
    played = [f for f in vcan_tools.parse_candump_l(drive.read_text()) if f.arbitration_id in RAV4_IDS]
    assert [(f.arbitration_id, f.data) for f in fed] == [(f.arbitration_id, f.data) for f in played]
    # What candump saw on the wire is what the daemon says it produced, frame for frame.
    assert [f.data for f in on_wire] == [f.data for f in produced]

    status = decode_status(on_wire)
    valid = [d for d in status if d["Valid"]]
    print(f"RAV4 {DRIVE_SECONDS:g} s: {len(status)} CVSI_Status frames, {len(valid)} valid; daemon: {daemon_log[-300:]}")
    # ~89 Hz inputs for DRIVE_SECONDS at 100 Hz ticks: most ticks of the drive hold a class
    assert len(valid) >= 0.8 * 100 * DRIVE_SECONDS, (len(valid), len(status))
    # a normal commute (shared/data/README.md): no unstable class may ever appear
    assert not [d for d in valid if d["CVSI"] in (-1, 4, 5)]
