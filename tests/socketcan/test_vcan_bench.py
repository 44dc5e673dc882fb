"""``cvsi-can bench -i socketcan -c vcan0``: simulated car and daemon meet on the real vcan0."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import vcan_tools

pytestmark = pytest.mark.socketcan


def test_bench_end_to_end_on_vcan0(vcan0: str, tmp_path: Path) -> None:
    table = tmp_path / "bench.md"
    out = vcan_tools.run_cli(
        [
            "bench",
            "--scenario",
            "ramp-steer",
            "--duration",
            "5",
            "-i",
            "socketcan",
            "-c",
            vcan0,
            "--markdown",
            str(table),
        ],
        tmp_path / "bench.out",
    )
    print(out)
    assert "socketcan" in out, "bench did not say it ran on socketcan"
    row = next(line for line in table.read_text().splitlines() if line.startswith("| ramp-steer |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    ticks = int(cells[2])
    false_unstable = int(re.match(r"(\d+)", cells[5]).group(1))  # type: ignore[union-attr]
    # 5 s at 100 Hz; under emulation some ticks may be late and skipped, never most of them
    assert ticks >= 250, row
    # the worst defect: a stable ramp steer must never be flagged unstable, on a real bus too
    assert false_unstable == 0, row
