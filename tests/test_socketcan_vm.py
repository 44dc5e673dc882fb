"""Host-side entry point of the SocketCAN suite (tests/socketcan).

Where this kernel can give us vcan0 the suite is collected and runs natively, and this
file has nothing to add. Where it cannot (no vcan module, not root: this machine and CI)
the suite is not collected here; this test boots a VM with ``tests/socketcan/run-in-vm``,
runs the suite on the guest's real vcan0, prints the guest's pytest output and fails if
the VM could not be started (naming what to install) or anything in it failed.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

SUITE = Path(__file__).resolve().parent / "socketcan"
RUN_IN_VM = SUITE / "run-in-vm"
VM_TIMEOUT = 780  # run-in-vm kills the VM after this; the whole VM part stays under 15 min


def _vcan_tools():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("vcan_tools_host", SUITE / "vcan_tools.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


_NATIVE, _WHY = _vcan_tools().native_status()


@pytest.mark.skipif(_NATIVE, reason=f"tests/socketcan runs natively on this kernel ({_WHY})")
@pytest.mark.timeout(VM_TIMEOUT + 120)
def test_socketcan_suite_in_vm(capsys: pytest.CaptureFixture[str]) -> None:
    env = dict(os.environ, CVSI_VM_PYTHON=sys.executable, CVSI_VM_TIMEOUT=str(VM_TIMEOUT))
    proc = subprocess.run(
        ["bash", str(RUN_IN_VM), "-q", "-rA", "--durations=0"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        timeout=VM_TIMEOUT + 90,
    )
    with capsys.disabled():  # the guest's summary belongs in the host's test output, pass or fail
        print(f"\n----- tests/socketcan in a VM ({_WHY}) -----\n{proc.stdout.rstrip()}\n----- end of VM output -----")
    assert proc.returncode == 0, (
        f"tests/socketcan/run-in-vm exited {proc.returncode} "
        "(1: a SocketCAN test failed; 3: a prerequisite is missing, see the message above; 4: the VM did not report)"
    )
