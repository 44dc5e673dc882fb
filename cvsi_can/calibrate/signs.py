"""Step 1 of the calibration: the signs of the sensors and the wheel order.

Each sensor's yaw-rate reading — the wheel-speed yaw rate (v_RR − v_RL)/track, the yaw rate,
the steering's v·δ/(i_st·l) and a_y/v — is correlated with the others on the windows at speed
(:func:`~.checks.pairwise`), and :func:`~.checks.sign_assignment` picks the signs that make
them agree.  A wrong sign is a finding with its fix (the profile key, or the wheels swapped);
the windows come back with the signs corrected, for the unit step that follows.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..config import Config
from .checks import SENSOR_NAMES, pairwise, sign_assignment
from .result import Finding
from .windows import WINDOW, Thresholds, Windows, scaled

__all__ = ["MIN_TURNING", "check_signs"]

_DEG = math.pi / 180.0
MIN_TURNING = 10.0  # s above 5 m/s with |ψ̇_w| > 2 °/s for the signs


def check_signs(
    w: Windows, config: Config, th: Thresholds, il: float, has_ay: bool, findings: list[Finding], notes: list[str]
) -> tuple[Windows, np.ndarray, float]:
    """Append the sign findings (and notes); return the windows with the signs corrected, the
    windows at speed that the checks used (``moving``) and the seconds of turning among them."""
    # ---- 1. signs ------------------------------------------------------------------------
    with np.errstate(invalid="ignore", divide="ignore"):
        moving = (w.speed > th.sign_min_speed) & np.isfinite(w.wheel_yaw_rate) & (np.abs(w.accel) < 3.0)
        turning = moving & (np.abs(w.wheel_yaw_rate) > 2.0 * _DEG)
        series = {
            "W": w.wheel_yaw_rate[moving],
            "Y": w.yaw_rate[moving],
            "S": (w.speed * w.steering_wheel_angle / il)[moving],
        }
        if has_ay:
            series["A"] = (w.lateral_accel / w.speed)[moving]
    present: list[str] = [s for s in ("W", "Y", "S", "A") if s in series and np.isfinite(series[s]).sum() >= 8]
    pairs = pairwise({s: series[s] for s in present})
    signs = sign_assignment(pairs, present)
    turning_s = float(turning.sum()) * WINDOW
    evid = "; ".join(f"{p_.a}~{p_.b} r={p_.corr:+.2f} (z={p_.z:+.0f}, {p_.n} windows)" for p_ in pairs)
    quantity_of = {"Y": "yaw_rate", "S": "steering_wheel_angle", "A": "lateral_accel"}
    for s in present:
        check = "wheel_order" if s == "W" else f"{quantity_of[s]}.sign"
        if s in signs.undetermined:
            findings.append(
                Finding(
                    check,
                    "undetermined",
                    f"{SENSOR_NAMES[s]}: sign not determined (needs ≥ {MIN_TURNING:g} s of turns above "
                    f"{th.sign_min_speed:g} m/s with a wheel-speed yaw rate > 2 °/s; the drives have {turning_s:g} s)",
                    evid,
                )
            )
        elif s in signs.flipped:
            if s == "W":
                msg = (
                    "wheel order: the wheel-speed yaw rate (v_RR − v_RL)/track turns the other way than the yaw rate, "
                    "the steering and a_y, which agree with each other: left and right wheel speeds are swapped"
                )
                fix = _swap_wheels(config)
            else:
                msg = f"{SENSOR_NAMES[s]}: wrong sign (it disagrees with the wheel-speed yaw rate and the others)"
                if s == "A":
                    msg += "; a_y is the weakest reference (a banked road adds g·sin(bank))"
                fix = _sign_key(quantity_of[s], config)
            if signs.tie:
                msg += "; NOTE: another sign assignment explains the drives equally well (two sensors against two)"
            findings.append(Finding(check, "inconsistent", msg, evid, fix))
        else:
            findings.append(Finding(check, "ok", f"{SENSOR_NAMES[s]}: sign consistent", evid))
    for s in ("W", "Y", "S", "A"):
        if s not in present and (s != "A" or has_ay):
            findings.append(
                Finding(
                    "wheel_order" if s == "W" else f"{quantity_of[s]}.sign",
                    "undetermined",
                    f"{SENSOR_NAMES[s]}: sign not determined (needs ≥ 8 s above {th.sign_min_speed:g} m/s with it "
                    "and the wheel speeds known, and turns)",
                )
            )
    if has_ay and "A" in present:
        notes.append("a_y ≈ v·ψ̇ holds on a level road; on a banked one a_y also carries g·sin(bank): weaker evidence")
    flip = {s: (-1.0 if s in signs.flipped else 1.0) for s in ("W", "Y", "S", "A")}
    w = scaled(
        w,
        wheel_yaw_rate=flip["W"],
        yaw_rate=flip["Y"],
        yaw_accel=flip["Y"],
        steering_wheel_angle=flip["S"],
        steering_rate=flip["S"],
        lateral_accel=flip["A"],
    )
    return w, moving, turning_s


def _sign_key(q: str, config: Config) -> dict[str, Any]:
    src = config.signals.sources.get(q)
    return {f"signals.{q}.sign": -(src.sign if src else 1)}


def _swap_wheels(config: Config) -> dict[str, Any]:
    fix: dict[str, Any] = {}
    for a, b in (("fl", "fr"), ("rl", "rr")):
        sa, sb = config.signals.sources.get(f"wheel_speed_{a}"), config.signals.sources.get(f"wheel_speed_{b}")
        if sa is None or sb is None:
            continue
        fix[f"signals.wheel_speed_{a}"] = sb
        fix[f"signals.wheel_speed_{b}"] = sa
    return fix
