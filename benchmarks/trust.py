"""Trust on real cars: every scenario, many seeds, a real car's lag, a profile off the car.

    python benchmarks/trust.py [--seeds 26] [--first-seed 0] [--jobs 2] [--ideal-car]
                               [--profile-is-car] [--car-spread] [--no-tradeoff] [-o docs/accuracy.md]

Each drive is simulated once (tyre relaxation, steering compliance and lag, load transfer,
sensor filters and latency: :class:`cvsi_can.sim.CarParams`, :class:`cvsi_can.sim.SensorParams`)
and run through the same core step the daemon uses, offline on the drive clock (as
``cvsi-can bench --offline``), with the monitor's profile off the car by up to ±20 % in the
cornering stiffnesses and ±10 % in mass and inertia (seeded per drive).  The default 26 seeds
per scenario are a little over one hour of simulated driving.

Prints: the per-scenario table, per-class precision/recall, FMVSS 126 per sine-with-dwell run,
the false unstable episodes, the criteria of issue 13 (met / not met / known limit), and the
trade-off of false alarms per hour against detection delay for the configured thresholds and
a looser and a tighter setting (the same drives, only the monitor re-run).  With ``-o`` the
tables are also written between ``<!-- trust:NAME -->`` markers of that file.

Held out: ``--first-seed 100`` runs seeds the thresholds were never looked at on (other sweep
points, other profile errors); ``--car-spread`` also draws the simulated car's own lags per
drive (tyre relaxation length 0.3–1 m, steering lag 20–80 ms, steering compliance 5–25 %), so
that the monitor's phase compensation (``estimator.reference_lag`` 50 ms +
``reference_relaxation_length`` 0.5 m / v) is no longer the car's.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import resource
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from cvsi_can.bench import (
    ProfileSpread,
    Score,
    class_table,
    criteria,
    criteria_table,
    events_table,
    fmvss_table,
    run_offline,
    run_profile,
    score_drive,
    tradeoff_row,
    tradeoff_table,
    trust_table,
)
from cvsi_can.config import Config, load_config
from cvsi_can.sim import SCENARIOS, CarParams, simulate_drive

# Thresholds of the unstable decision where a larger value asks for more evidence (so a
# smaller one raises sooner and more often).  Only the keys the configuration has are used.
STRICTNESS_KEYS = (
    ("classifier", "unstable_dwell"),
    ("classifier", "confirmed_dwell"),
    ("classifier", "divergence_yaw_acceleration"),
    ("classifier", "unstable_yaw_rate_margin"),
    ("classifier", "sideslip_rate_confirm"),
    ("classifier", "sideslip_rate_share"),
    ("classifier", "sideslip_rate_time"),
    ("classifier", "sideslip_confirm"),
    ("classifier", "envelope_limit"),
    ("classifier", "envelope_sideslip"),
    ("classifier", "straight_yaw_time"),
    ("classifier", "straight_yaw_ratio"),
)
LOOSER, TIGHTER = 0.6, 1.5


def _scaled(config: Config, factor: float) -> tuple[Config, list[str]]:
    changed: list[str] = []
    sections: dict[str, Any] = {}
    for section, key in STRICTNESS_KEYS:
        obj = sections.get(section, getattr(config, section))
        if not hasattr(obj, key):
            continue
        f = next(fl for fl in dataclasses.fields(obj) if fl.name == key)
        lo, hi = (f.metadata.get("range") or (None, None))[:2]
        value = getattr(obj, key) * factor
        if lo is not None:
            value = max(value, lo)
        if hi is not None:
            value = min(value, hi)
        sections[section] = dataclasses.replace(obj, **{key: value})
        changed.append(f"{section}.{key} = {value:g}")
    return config.replace(**sections), changed


def settings(config: Config) -> list[tuple[str, Config, list[str]]]:
    looser, lk = _scaled(config, LOOSER)
    tighter, tk = _scaled(config, TIGHTER)
    return [
        ("configured", config, []),
        (f"looser (× {LOOSER:g})", looser, lk),
        (f"tighter (× {TIGHTER:g})", tighter, tk),
    ]


def spread_car(scenario: str, seed: int) -> CarParams:
    """A car whose own lags differ from the defaults (and so from the monitor's compensation),
    drawn uniformly per scenario and seed: σ 0.3–1 m, τ_s 20–80 ms, compliance 5–25 %."""
    import zlib

    import numpy as np

    rng = np.random.default_rng([seed, zlib.crc32(scenario.encode()), 0xCA7])
    sigma, tau, comp = rng.uniform(0.0, 1.0, 3)
    return CarParams(
        relaxation_length=0.3 + 0.7 * float(sigma),
        steering_lag=0.02 + 0.06 * float(tau),
        steering_compliance=0.05 + 0.2 * float(comp),
    )


def _job(args: tuple[str, int, bool, bool, bool, bool]) -> list[Score]:
    name, seed, ideal, profile_is_car, tradeoff, car_spread = args
    cfg = load_config(None, "default")
    car = CarParams.ideal() if ideal else spread_car(name, seed) if car_spread else None
    drive = simulate_drive(cfg, name, seed=seed, car=car)
    out = []
    for k, (_label, c, _changed) in enumerate(settings(cfg) if tradeoff else [("configured", cfg, [])]):
        monitor = run_profile(c, name, seed, None if profile_is_car else ProfileSpread())
        # the reference (bare Eq. 12 on the bus) does not depend on the thresholds: once per drive
        out.append(score_drive(drive, run_offline(drive, monitor), c, raw_reference=k == 0))
    return out


def _replace(text: str, name: str, table: str) -> str:
    pattern = re.compile(rf"(<!-- trust:{name} -->\n)(?:.*?\n)?(<!-- /trust:{name} -->)", re.S)
    if not pattern.search(text):
        return text + f"\n<!-- trust:{name} -->\n{table}\n<!-- /trust:{name} -->\n"
    return pattern.sub(lambda m: m.group(1) + table + "\n" + m.group(2), text, count=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", type=int, default=26, help="seeds per scenario (default 26: > 1 h in all)")
    ap.add_argument("--first-seed", type=int, default=0, help="first seed (e.g. 100: held-out seeds)")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="worker processes (default 2)")
    ap.add_argument("--scenario", action="append", help="only these scenarios (repeatable)")
    ap.add_argument("--ideal-car", action="store_true", help="the paper's linear car instead of a real one")
    ap.add_argument("--profile-is-car", action="store_true", help="the monitor gets the car's exact parameters")
    ap.add_argument("--car-spread", action="store_true", help="the car's own lags drawn per drive (spread_car)")
    ap.add_argument("--no-tradeoff", action="store_true", help="only the configured thresholds")
    ap.add_argument("--events", type=int, default=30, help="list at most N false unstable episodes")
    ap.add_argument("-o", "--output", help="also write the tables into this markdown file (between markers)")
    args = ap.parse_args()
    names = args.scenario or list(SCENARIOS)
    for n in names:
        if n not in SCENARIOS:
            print(f"unknown scenario {n!r}; expected one of {', '.join(SCENARIOS)}", file=sys.stderr)
            return 2
    if args.seeds < 1 or args.jobs < 1 or args.first_seed < 0:
        print("--seeds and --jobs must be at least 1, --first-seed at least 0", file=sys.stderr)
        return 2
    if args.ideal_car and args.car_spread:
        print("--ideal-car and --car-spread exclude each other", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [
        (n, k, args.ideal_car, args.profile_is_car, not args.no_tradeoff, args.car_spread) for n in names for k in seeds
    ]
    # the longest drives first, so that the workers finish together
    order = sorted(range(len(jobs)), key=lambda i: -SCENARIOS[jobs[i][0]].duration)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        done = list(pool.map(_job, [jobs[i] for i in order]))
    results: list[list[Score]] = [[] for _ in jobs]
    for i, r in zip(order, done, strict=True):
        results[i] = r
    wall = time.monotonic() - t0
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = usage.ru_utime + usage.ru_stime  # the workers' CPU: the wall time on an idle machine × jobs
    configured = [r[0] for r in results]
    hours = sum(s.hours for s in configured)
    cfg = load_config(None, "default")
    car = "the paper's linear car" if args.ideal_car else "a real car (tyre lag, compliance, load transfer, sensor lag)"
    if args.car_spread:
        car += " with its own lags drawn per drive (σ 0.3–1 m, τ_s 20–80 ms, compliance 5–25 %)"
    prof = "the car's own parameters" if args.profile_is_car else "a profile off the car (c'F, cR ±20 %, m, Jz ±10 %)"
    header = (
        f"{len(configured)} drives (seeds {seeds.start}–{seeds.stop - 1} × {len(names)} scenarios), "
        f"{hours * 60:.1f} min of simulated "
        f"driving; simulated: {car}; monitor: {prof}; wall time {wall:.0f} s with {args.jobs} jobs "
        f"({cpu:.0f} s of worker CPU)"
    )
    tables = {
        "scenarios": trust_table(configured),
        "classes": class_table(configured),
        "fmvss": fmvss_table(configured),
        "false-events": events_table(configured, only_false=True, limit=args.events),
        "criteria": criteria_table(criteria(configured)),
    }
    if not args.no_tradeoff:
        rows = []
        notes = []
        for i, (label, _c, changed) in enumerate(settings(cfg)):
            rows.append(tradeoff_row(label, [r[i] for r in results]))
            if changed:
                notes.append(f"{label}: " + ", ".join(changed))
        tables["tradeoff"] = tradeoff_table(rows) + ("\n\n" + "\n".join(f"- {n}" for n in notes) if notes else "")
    print(header)
    for name, table in tables.items():
        print(f"\n## {name}\n\n{table}")
    if args.output:
        out = Path(args.output)
        text = out.read_text(encoding="utf-8") if out.exists() else "# Accuracy\n"
        text = _replace(text, "header", header)
        for name, table in tables.items():
            text = _replace(text, name, table)
        out.write_text(text, encoding="utf-8")
        print(f"\nwrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
