"""The SocketCAN suite: real vcan0, can-utils as peers.

Collected where the kernel can give us vcan0 (root + vcan module, or inside the guest of
``tests/socketcan/run-in-vm``). Elsewhere nothing here is collected: the host-side entry
point ``tests/test_socketcan_vm.py`` boots the VM and runs this suite there instead, so
``python -m pytest`` from the repo root covers it either way and never skips it silently.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vcan_tools

_NATIVE, _WHY = vcan_tools.native_status()

if not _NATIVE:
    collect_ignore_glob = ["test_*.py"]


def pytest_report_header(config: pytest.Config) -> str:
    where = "here" if _NATIVE else "in a VM via tests/test_socketcan_vm.py (not collected on this host)"
    return f"socketcan suite: runs {where} ({_WHY})"


@pytest.fixture(scope="session")
def vcan0() -> Iterator[str]:
    """vcan0, up; can-utils present. Missing pieces fail, naming what to install."""
    missing = vcan_tools.missing_can_utils()
    if missing:
        pytest.fail(f"can-utils missing ({', '.join(missing)}): apt-get install -y can-utils", pytrace=False)
    if vcan_tools.in_vm() and not vcan_tools.vcan0_exists():
        pytest.fail("inside the VM but vcan0 does not exist: run-in-vm should have created it", pytrace=False)
    with vcan_tools.ensure_vcan0() as channel:
        yield channel


@pytest.fixture
def link_restored(vcan0: str) -> Iterator[str]:
    """vcan0 is brought back up after a test that takes it down, even if that test fails."""
    try:
        yield vcan0
    finally:
        vcan_tools.link_up()
