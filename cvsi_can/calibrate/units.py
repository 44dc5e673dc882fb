"""Step 2 of the calibration: units and scales of the wheel speeds, the yaw rate and a_y.

On the windows at speed (signs already corrected), the slope of the wheel-speed yaw rate on
the yaw rate and of a_y on v·ψ̇ are bracketed by the two regressions (both sides are noisy);
:func:`~.checks.unit_pattern` says which sensor is off and by what factor, and a factor that
is a unit mix-up of that sensor (km/h for m/s, deg for rad, ...) is a finding with the profile
key that fixes it.  With the units right, the same slopes give the track width (and, for
wheel speeds sent as an angular speed, the tyre radius).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..config import Config
from .checks import slope, slope_bracket, unit_factor_candidates, unit_pattern
from .result import MAX_REL_WIDTH, Finding, Quantity, fmt_interval
from .signs import MIN_TURNING
from .windows import Windows, scaled

__all__ = ["TOL_TRACK", "check_units"]

TOL_TRACK = 0.10  # relative difference of the track width (wheel-speed yaw rate scale)


def check_units(
    w: Windows,
    config: Config,
    clusters: np.ndarray,
    moving: np.ndarray,
    turning_s: float,
    track: float,
    has_ay: bool,
    findings: list[Finding],
    q: dict[str, Quantity],
    notes: list[str],
) -> Windows:
    """Append the unit findings and the track-width / tyre-radius quantities; return the windows
    with the scale found corrected, for the offsets and fits that follow."""
    p = config.vehicle
    # ---- 2. units: wheel speeds, yaw rate, a_y ---------------------------------------------
    # both sides are noisy: bracket the slope by the two regressions (a calm drive gives a wide
    # interval, not an attenuated slope that looks like a unit error)
    k_wy = slope_bracket(w.yaw_rate[moving], w.wheel_yaw_rate[moving], clusters[moving])
    k_ay = slope_bracket((w.speed * w.yaw_rate)[moving], w.lateral_accel[moving], clusters[moving]) if has_ay else None
    units = unit_pattern(k_wy, k_ay)
    unit_evidence = f"slope of ψ̇_w on ψ̇: {fmt_interval(k_wy)}; slope of a_y on v·ψ̇: {fmt_interval(k_ay)}"
    fam = {"W": "wheel_speed", "Y": "yaw_rate", "A": "lateral_accel"}
    vmax = float(np.nanmax(w.speed)) if np.isfinite(w.speed).any() else math.nan
    plaus = f"; max speed {vmax:.1f} m/s" if math.isfinite(vmax) else ""
    # the best hypothesis whose factor is a unit mix-up of that sensor (χ² within 3σ), else the
    # best one as it is (the track width, or a scale no unit explains)
    chosen: tuple[str, float, str | None] | None = None
    for name, f, chi2 in units.ranked:
        if chi2 > 9.0 or name not in fam:
            continue
        qn = "wheel_speed_fl" if name == "W" else fam[name]
        src = config.signals.sources.get(qn)
        cands = unit_factor_candidates(fam[name], src.unit, p.tyre_radius) if src else {}
        hit = [u for u, fu in cands.items() if abs(math.log(fu / f)) < math.log(1.15)]
        if hit:
            chosen = (name, f, hit[0])
            break
    if chosen is None and units.sensor is not None and units.ranked:
        name, f, chi2 = units.ranked[0]
        if chi2 > 9.0:
            units = dataclasses.replace(units, sensor="?")
        elif name == "T":
            units = dataclasses.replace(units, sensor="T")
        else:
            chosen = (name, f, None)
    if chosen is not None:
        units = dataclasses.replace(units, sensor=chosen[0], factor=chosen[1])
    if chosen is not None and units.sensor in fam:
        sensor, f, match_unit = chosen
        qname = "wheel_speed_fl" if sensor == "W" else fam[sensor]
        src = config.signals.sources.get(qname)
        unit = src.unit if src else ""
        label = {"W": "the wheel speeds", "Y": "the yaw rate", "A": "the lateral acceleration"}[sensor]
        big = "large" if f > 1 else "small"
        if match_unit is not None:
            msg = f"{label} look {f:.3g}× too {big}: the bus sends {match_unit} where the profile says {unit}"
            if sensor == "W":
                fix: dict[str, Any] = {f"signals.wheel_speed_{c}.unit": match_unit for c in ("fl", "fr", "rl", "rr")}
            else:
                fix = {f"signals.{fam[sensor]}.unit": match_unit}
        elif sensor == "W" and unit in ("rad/s", "rpm"):
            radius = p.tyre_radius / f
            msg = f"the wheel speeds look {f:.3g}× off: the dynamic tyre radius is ≈ {radius:.3f} m"
            fix = {"vehicle.tyre_radius": round(radius, 4)}
        else:
            msg = f"{label} look {f:.3g}× too {big} (no unit explains it)"
            fix = {}
        findings.append(Finding(f"{fam[sensor]}.unit", "inconsistent", msg, unit_evidence + plaus, fix))
        if sensor == "W":
            w = scaled(w, speed=1 / f, wheel_yaw_rate=1 / f, accel=1 / f)
        elif sensor == "Y":
            w = scaled(w, yaw_rate=1 / f, yaw_accel=1 / f)
        else:
            w = scaled(w, lateral_accel=1 / f)
    elif units.sensor == "T":
        pass  # only the wheel-speed yaw rate is off: the track width check below says by how much
    elif units.sensor is not None:
        findings.append(
            Finding("units", "inconsistent", "; ".join(units.notes) or "sensor scales disagree", unit_evidence + plaus)
        )
    elif k_wy is None:
        findings.append(Finding("units", "undetermined", "; ".join(units.notes), unit_evidence))
    else:
        findings.append(Finding("units", "ok", "wheel speeds, yaw rate and a_y agree in scale", unit_evidence + plaus))

    # track width (and tyre radius) from the same slopes, now that the units are right
    k_wy2 = slope(w.yaw_rate[moving], w.wheel_yaw_rate[moving], clusters[moving])
    if k_wy2 is not None:
        tw = k_wy2.scaled(track)
        det = tw.half_width <= MAX_REL_WIDTH * abs(tw.value) and turning_s >= MIN_TURNING
        q["track_width"] = Quantity("track_width", "m", tw, p.track_width, det, "from ψ̇_w against ψ̇", ("m", 1.0))
        if det and not tw.contains(p.track_width) and abs(tw.value / p.track_width - 1) > TOL_TRACK:
            findings.append(
                Finding(
                    "vehicle.track_width",
                    "inconsistent",
                    f"track width: the wheel speeds say {tw.value:.3f} m, the profile {p.track_width} m",
                    f"95 % interval {fmt_interval(tw)} m",
                    {"vehicle.track_width": round(tw.value, 3)},
                )
            )
    wheel_unit = config.signals.sources.get("wheel_speed_fl")
    if has_ay and wheel_unit is not None and wheel_unit.unit in ("rad/s", "rpm"):
        k_ay2 = slope((w.speed * w.yaw_rate)[moving], w.lateral_accel[moving], clusters[moving])
        if k_ay2 is not None:
            rad = k_ay2.scaled(p.tyre_radius)
            q["tyre_radius"] = Quantity(
                "tyre_radius",
                "m",
                rad,
                p.tyre_radius,
                rad.half_width <= 0.05 * rad.value,
                "from a_y against v·ψ̇",
                ("m", 1.0),
            )
    notes.append(
        "no vehicle-speed signal is read: the wheel speeds' scale is checked against the yaw rate and a_y only"
    )
    return w
