"""`cvsi-can model`: the configured vehicle's single-track model (paper Eq. 9–11, 14–16).

vch (Eq. 11), steering tendency, critical speed, and over a speed range the poles of
Eq. 14 and the static gains of Eq. 9 / Eq. 10 — a readable table, or one JSON object.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from .. import model
from ..params import VehicleParams
from .common import add_config_options, config_from_args

KMH = 1.0 / 3.6
# the paper's Fig. 2 range (7.2–180 km/h); the default car's poles turn complex at 20.4 km/h
DEFAULT_SPEEDS_KMH: tuple[float, ...] = (7.2, 10, 20, 25, 30, 50, 80, 100, 120, 150, 180)


def add_subparser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "model",
        help="the vehicle's vch, steering tendency, critical speed, poles and static gains",
        description=(
            "Evaluate the linear single-track model of the configured vehicle: characteristic velocity "
            "vch (paper Eq. 11), under/oversteer, critical speed, and over a speed range the poles "
            "(Eq. 14) and the static gains yaw rate / steering wheel angle (Eq. 9) and lateral "
            "acceleration / steering wheel angle (Eq. 10). Gains are per radian at the steering wheel."
        ),
    )
    add_config_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (SI units) instead of the table")
    p.add_argument(
        "--speeds",
        nargs="+",
        type=float,
        metavar="KMH",
        help=f"speeds in km/h for the table (default: {' '.join(f'{s:g}' for s in DEFAULT_SPEEDS_KMH)})",
    )
    p.add_argument(
        "--plot",
        metavar="DIR",
        help="also write the paper's Fig. 2-5 (root loci, step responses) as PNGs into DIR (needs matplotlib)",
    )
    p.set_defaults(func=_run)


def _num(x: float) -> float | None:
    """JSON has no inf/NaN: map them to null."""
    return x if math.isfinite(x) else None


def speed_row(p: VehicleParams, v: float) -> dict[str, Any]:
    """One row of the table at speed ``v`` (m/s), SI units."""
    a1, a0 = model.characteristic_polynomial(p, v)
    p1, p2 = model.poles(p, v)
    tfs = model.transfer_functions(p, v)
    return {
        "speed": v,
        "speed_kmh": v / KMH,
        "a1": a1,
        "a0": a0,
        "poles": [[p1.real, p1.imag], [p2.real, p2.imag]],
        "stable": max(p1.real, p2.real) < 0.0,
        "yaw_rate_gain": _num(tfs["G11"].static_gain),
        "lateral_accel_gain": _num(tfs["G21"].static_gain),
        "beta_gain": _num(tfs["G31"].static_gain),
    }


def summary(p: VehicleParams, speeds: list[float]) -> dict[str, Any]:
    """The JSON object: docs/method.md §7 keys ``vch2``, ``vch``, ``critical_speed`` plus the table."""
    v2 = model.vch2(p)
    vch = model.vch(p)
    return {
        "vch2": _num(v2),
        "vch": None if vch is None or not math.isfinite(vch) else vch,
        "tendency": model.steering_tendency(p),
        "critical_speed": model.critical_speed(p),
        "vehicle": {
            "mass": p.mass,
            "yaw_inertia": p.yaw_inertia,
            "front_cornering_stiffness": p.front_cornering_stiffness,
            "rear_cornering_stiffness": p.rear_cornering_stiffness,
            "cg_to_front_axle": p.cg_to_front_axle,
            "cg_to_rear_axle": p.cg_to_rear_axle,
            "wheelbase": p.wheelbase,
            "steering_ratio": p.steering_ratio,
        },
        "speeds": [speed_row(p, v) for v in speeds],
    }


def _pole_text(re: float, im: float) -> str:
    return f"{re:8.3f}" if im == 0.0 else f"{re:8.3f}{'+' if im > 0 else '-'}{abs(im):.3f}j"


def render_table(s: dict[str, Any], profile: str) -> str:
    lines = []
    v2 = s["vch2"]
    vch = s["vch"]
    lines.append(f"vehicle profile:    {profile}")
    lines.append(f"steering tendency:  {s['tendency']}")
    # every line follows the one verdict (the sign of Eq. 11's denominator, model.steering_tendency)
    tendency = s["tendency"]
    lines.append("vch^2 (Eq. 11):     " + ("inf (neutral steer)" if v2 is None else f"{v2:.2f} m^2/s^2"))
    if tendency == "neutral" or v2 is None:
        lines.append("vch:                inf (neutral steer)")
    elif tendency == "oversteer":
        lines.append("vch:                none (vch^2 < 0: oversteering)")
    elif vch is not None:
        lines.append(f"vch:                {vch:.2f} m/s ({vch / KMH:.1f} km/h)")
    else:  # pragma: no cover - an understeering vch² is > 0 within the parameter ranges
        lines.append("vch:                not representable (parameters outside their ranges)")
    crit = s["critical_speed"]
    lines.append(
        "critical speed:     "
        + ("none (stable at every speed)" if crit is None else f"{crit:.2f} m/s ({crit / KMH:.1f} km/h)")
    )
    lines.append("")
    header = (
        f"{'v km/h':>7} {'v m/s':>7} {'pole 1 (1/s)':>18} {'pole 2 (1/s)':>18} {'stable':>6} "
        f"{'yaw/dst (1/s)':>13} {'ay/dst (m/s2)':>13}"
    )
    lines.append(header)
    lines.append("-" * len(header))
    for row in s["speeds"]:
        (r1, i1), (r2, i2) = row["poles"]
        g11 = row["yaw_rate_gain"]
        g21 = row["lateral_accel_gain"]
        lines.append(
            f"{row['speed_kmh']:7.1f} {row['speed']:7.2f} {_pole_text(r1, i1):>18} {_pole_text(r2, i2):>18} "
            f"{'yes' if row['stable'] else 'NO':>6} "
            f"{'inf' if g11 is None else f'{g11:.4f}':>13} {'inf' if g21 is None else f'{g21:.3f}':>13}"
        )
    lines.append("")
    lines.append("gains per rad at the steering wheel (divide by i_st for the road wheel); poles of Eq. 14")
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    p = cfg.vehicle
    kmh = args.speeds if args.speeds else list(DEFAULT_SPEEDS_KMH)
    bad = [s for s in kmh if not (math.isfinite(s) and s > 0.0)]
    if bad:
        print(f"cvsi-can model: --speeds: got {bad[0]!r}; expected speeds > 0 in km/h", file=sys.stderr)
        return 2
    s = summary(p, [x * KMH for x in kmh])
    if args.json:
        import json  # here: the other commands' start-up need not import it

        print(json.dumps(s, indent=2))
    else:
        print(render_table(s, cfg.profile))
    if args.plot:
        try:
            from ..plot import model_figures
        except ImportError as exc:
            print(
                f"cvsi-can model: --plot needs matplotlib ({exc}); install it with: pip install 'cvsi-can[plot]'",
                file=sys.stderr,
            )
            return 2
        for path in model_figures(p, Path(args.plot)):
            print(f"wrote {path}", file=sys.stderr)
    return 0
