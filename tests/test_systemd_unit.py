"""The shipped systemd template: `systemd-analyze verify` clean, security exposure <= 1.5, sample config loads."""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from cvsi_can.config import load_config

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "cvsi-can@.service"
SAMPLE = ROOT / "systemd" / "cvsi-can.toml"
SHIPPED_BINARY = "/usr/local/bin/cvsi-can"
ANALYZE = shutil.which("systemd-analyze")

needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed on this machine")


def _directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    section = ""
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key}", []).append(value)
    return out


def _instance(tmp_path: Path) -> Path:
    """A copy of the template as instance can0, with ExecStart pointed at an executable that exists here.

    `verify` insists that the command exists; offline analysis of a template needs an instance name.
    """
    binary = shutil.which("cvsi-can")
    if binary is None:  # not installed as a script: any executable keeps verify's check meaningful
        stub = tmp_path / "cvsi-can"
        stub.write_text("#!/bin/sh\nexit 0\n")
        stub.chmod(0o755)
        binary = str(stub)
    text = UNIT.read_text()
    assert SHIPPED_BINARY in text
    unit = tmp_path / "cvsi-can@can0.service"
    unit.write_text(text.replace(SHIPPED_BINARY, str(Path(binary).resolve())))
    return unit


def test_unit_is_a_hardened_notify_template() -> None:
    d = _directives()
    assert d["Service.Type"] == ["notify"]
    assert d["Service.NotifyAccess"] == ["main"]
    assert float(d["Service.WatchdogSec"][0]) > 0
    assert d["Service.DynamicUser"] == ["yes"]
    assert d["Service.CapabilityBoundingSet"] == [""]
    assert d["Service.ProtectSystem"] == ["strict"]
    assert d["Service.RestrictAddressFamilies"] == ["AF_CAN AF_UNIX"]
    assert "@system-service" in d["Service.SystemCallFilter"]
    assert d["Service.MemoryDenyWriteExecute"] == ["yes"]
    assert "Service.PrivateNetwork" not in d  # it would hide the host's can0
    (exec_start,) = d["Service.ExecStart"]
    assert exec_start.startswith(SHIPPED_BINARY + " ")
    assert "run" in exec_start.split() and "--channel %i" in exec_start
    assert d["Unit.BindsTo"] == ["sys-subsystem-net-devices-%i.device"]


def test_unit_parses_as_ini() -> None:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(UNIT.read_text())
    assert {"Unit", "Service", "Install"} <= set(parser.sections())


@needs_analyze
def test_systemd_analyze_verify_is_clean(tmp_path: Path) -> None:
    assert ANALYZE is not None
    unit = _instance(tmp_path)
    res = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    complaints = [ln for ln in (res.stdout + res.stderr).splitlines() if "cvsi-can" in ln]
    assert res.returncode == 0, res.stdout + res.stderr
    assert complaints == []


@needs_analyze
def test_systemd_analyze_security_exposure(tmp_path: Path) -> None:
    assert ANALYZE is not None
    unit = _instance(tmp_path)
    res = subprocess.run(
        [ANALYZE, "security", "--offline=yes", "--no-pager", str(unit)], capture_output=True, text=True, timeout=60
    )
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", res.stdout)
    assert m is not None, res.stdout + res.stderr
    assert float(m.group(1)) <= 1.5, res.stdout


def test_sample_config_loads() -> None:
    cfg = load_config(SAMPLE)
    assert cfg.profile == "default"
    assert cfg.loop.rate == 100.0
    assert cfg.bus.interface == ""  # the unit's flags decide the bus
