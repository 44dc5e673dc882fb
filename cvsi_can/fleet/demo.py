"""A generated fleet: simulated drives of several vehicles over several days (docs/fleet.md).

``python -m cvsi_can.fleet.demo DIR [--vehicles 3] [--logs 4] [--duration 20]`` writes
``DIR/VEHICLE/drive-NNN.log`` (candump ``-L``), each drive a scenario of the simulator on its
own seed, timestamped on a real calendar (one drive per vehicle per day from 2026-01-05, so
the datasets' ``date`` partitions mean something).  Same arguments, same files.
"""

from __future__ import annotations

import argparse
import os
import sys

from ..config import load_config
from ..sim import simulate_drive, write_log

# mostly ordinary driving, now and then a drive that provokes the indicator
SCENARIOS = ("slalom", "circle", "straight", "ramp-steer", "sine-dwell", "slalom", "mu-split", "breakaway")
EPOCH = 1767600000.0  # 2026-01-05 08:00:00 UTC
DAY = 86400.0


def generate_fleet(
    out: str,
    *,
    vehicles: int = 3,
    logs: int = 4,
    duration: float = 20.0,
    profile: str = "default",
    seed: int = 0,
) -> list[str]:
    """Write ``vehicles × logs`` drives under ``out``; returns their paths."""
    config = load_config(None, profile)
    paths = []
    for v in range(vehicles):
        vdir = os.path.join(out, f"car-{v + 1:02d}")
        os.makedirs(vdir, exist_ok=True)
        for k in range(logs):
            n = v * logs + k
            scenario = SCENARIOS[(n + seed) % len(SCENARIOS)]
            path = os.path.join(vdir, f"drive-{k + 1:03d}.log")
            drive = simulate_drive(config, scenario, duration=duration, seed=seed * 100_003 + n)
            write_log(path, drive.frames, channel="can0", time_offset=EPOCH + k * DAY + v * 600.0)
            paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cvsi_can.fleet.demo", description=__doc__.split("\n\n")[0])
    p.add_argument("out", metavar="DIR")
    p.add_argument("--vehicles", type=int, default=3)
    p.add_argument("--logs", type=int, default=4, help="drives per vehicle")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per drive")
    p.add_argument("--profile", default="default")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    paths = generate_fleet(a.out, vehicles=a.vehicles, logs=a.logs, duration=a.duration, profile=a.profile, seed=a.seed)
    print(f"{len(paths)} drives of {a.duration:g} s under {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
