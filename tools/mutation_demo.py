"""Show that the tests can fail: apply one mutation at a time to a clone of HEAD, run the tests
that should catch it, report whether they did, and revert.

    python tools/mutation_demo.py            # all mutations, in a temporary clone
    python tools/mutation_demo.py --keep DIR # reuse/keep a clone at DIR

Each row is (what the mutation breaks, file, old text, new text, the tests that must fail).
The working tree is never touched: the mutations are made in the clone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MUTATIONS: list[tuple[str, str, str, str, str]] = [
    (
        "physics: Eq. 11 without one factor of l",
        "cvsi_can/model.py",
        "return cf * cr * wb * wb / (p.mass * _stability_moment(p))",
        "return cf * cr * wb / (p.mass * _stability_moment(p))",
        "tests/test_model.py",
    ),
    (
        "frame contract: E2E CRC data-ID bytes swapped",
        "cvsi_can/crc.py",
        "bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))",
        "bytes(((data_id >> 8) & 0xFF, data_id & 0xFF))",
        "tests/test_encoder.py tests/test_decoder.py",
    ),
    (
        "classifier guard: restoring-yaw threshold x100",
        "cvsi_can/classifier.py",
        "math.copysign(1.0, meas) * acc <= -params.recovery_yaw_acceleration",
        "math.copysign(1.0, meas) * acc <= -100.0 * params.recovery_yaw_acceleration",
        "tests/test_classifier.py tests/test_core_golden.py",
    ),
    (
        "supervision: staleness timeout x100",
        "cvsi_can/core.py",
        "self.timeouts[q] = config.loop.stale_factor * cycle",
        "self.timeouts[q] = 100.0 * config.loop.stale_factor * cycle",
        "tests/test_core.py tests/test_faults.py",
    ),
    (
        "foreign DBCs: 'faulty' is no invalid-value name",
        "cvsi_can/io/dbc.py",
        '    "faulty",\n',
        "",
        "tests/test_profile_robustness.py",
    ),
    (
        "learner: a suspect bit on one evaluation (no debounce)",
        "cvsi_can/learner.py",
        "RAISE_WINDOWS = 4 ",
        "RAISE_WINDOWS = 1 ",
        "tests/test_learner.py",
    ),
    (
        "learner: a suspect bit never raised",
        "cvsi_can/learner.py",
        "RAISE_WINDOWS = 4 ",
        "RAISE_WINDOWS = 400 ",
        "tests/test_learner.py",
    ),
    (
        "fleet: batches without a size limit",
        "cvsi_can/fleet/job.py",
        "while j < len(order) and b + sizes[j] <= limit:",
        "while j < len(order):",
        "tests/test_fleet.py",
    ),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR", help="clone here (default: a temporary directory)")
    args = ap.parse_args()
    tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="cvsi-mut-")
    clone = Path(args.keep or tmp.name) / "repo"  # type: ignore[union-attr]
    if not clone.exists():
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    caught = 0
    for what, path, old, new, tests in MUTATIONS:
        f = clone / path
        src = f.read_text()
        if src.count(old) != 1:
            print(f"?  {what}: the text to mutate is in {path} {src.count(old)} times (code moved?)")
            continue
        f.write_text(src.replace(old, new))
        try:
            # cwd = the clone, so `python -m pytest` imports the clone's cvsi_can first
            r = subprocess.run(
                [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests.split()],
                cwd=clone,
                capture_output=True,
                text=True,
            )
        finally:
            f.write_text(src)
        last = [ln for ln in r.stdout.splitlines() if ln.strip()][-1:] or ["?"]
        ok = r.returncode != 0
        caught += ok
        print(f"{'caught' if ok else 'MISSED'}  {what} ({path}) by {tests}: {last[0]}")
    print(f"{caught} of {len(MUTATIONS)} mutations caught")
    return 0 if caught == len(MUTATIONS) else 1


if __name__ == "__main__":
    raise SystemExit(main())
