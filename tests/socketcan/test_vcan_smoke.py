"""python-can's socketcan interface and can-utils agree on a real vcan0, both ways."""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest
import vcan_tools

pytestmark = pytest.mark.socketcan


def test_python_can_to_candump(vcan0: str, tmp_path: Path) -> None:
    sent = [
        can.Message(arbitration_id=0x3E0, data=bytes([0x67, 1, 2, 3, 4, 5, 6, 7]), is_extended_id=False),
        can.Message(arbitration_id=0x0C2, data=b"\x00", is_extended_id=False),
        can.Message(arbitration_id=0x18DAF110, data=bytes(range(8)), is_extended_id=True),
    ]
    dump = vcan_tools.Candump(tmp_path / "dump.log")
    with can.Bus(interface="socketcan", channel=vcan0) as bus:
        for msg in sent:
            bus.send(msg)
    frames = dump.stop()
    assert [(f.channel, f.arbitration_id, f.data, f.is_extended_id) for f in frames] == [
        (vcan0, m.arbitration_id, bytes(m.data), m.is_extended_id) for m in sent
    ]


def test_cansend_to_python_can_with_kernel_filter(vcan0: str) -> None:
    # The filter is installed in the kernel (CAN_RAW_FILTER): 0x123 must never reach us.
    with can.Bus(
        interface="socketcan", channel=vcan0, can_filters=[{"can_id": 0x0C2, "can_mask": 0x7FF, "extended": False}]
    ) as bus:
        vcan_tools.cansend("123#DEADBEEF")
        vcan_tools.cansend("0C2#0102030405060708")
        deadline = time.monotonic() + 30
        got = None
        while got is None and time.monotonic() < deadline:
            got = bus.recv(timeout=1.0)
        assert got is not None, "no frame from cansend within 30 s"
        assert (got.arbitration_id, bytes(got.data)) == (0x0C2, bytes(range(1, 9)))
        assert bus.recv(timeout=0.5) is None
