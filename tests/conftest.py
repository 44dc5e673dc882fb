"""Fixtures shared by the daemon tests (tests/test_daemon.py, tests/test_daemon_faults.py)."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest

from cvsi_can.config import Config, load_config


@pytest.fixture
def channel() -> str:
    """A python-can ``virtual`` channel of this test's own."""
    return f"cvsi-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def config_file(tmp_path: Path) -> Path:
    # inputs go stale after 10 cycle times (not 3): the sender thread shares a loaded 2-core
    # machine with other test runs, and a 30 ms hiccup of the *sender* is not what is tested
    path = tmp_path / "daemon-test.toml"
    path.write_text('profile = "default"\n[loop]\nstale_factor = 10.0\n')
    return path


@pytest.fixture
def config(config_file: Path) -> Config:
    return load_config(config_file)
