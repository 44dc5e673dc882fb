"""The calibration of a profile from drives: signs, units, offsets, steering ratio and vch².

:func:`calibrate` is pure (drives in, a :class:`Calibration` out).  Order matters, and each
step corrects what the previous found before the next one looks:

1. signs (:mod:`.checks`, against the wheel-speed yaw rate and each other);
2. units and scales (slopes between the sensors, then the steering's from the yaw gain);
3. the yaw-rate offset (two references of the true yaw rate) and the yaw-gain fits of
   :mod:`.fit` on the quasi-steady windows of :mod:`.windows`;
4. the comparison with the profile, and the excitation report: what the drives could not
   determine, and what driving would.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from typing import Any

import numpy as np

from .. import model
from ..config import Config
from .checks import (
    unit_factor_candidates,
)
from .drive import DriveSignals
from .fit import fit_gain, fit_ratio_and_vch2, fit_vch2, fit_yaw_offset
from .result import MAX_REL_WIDTH, Calibration, Finding, Quantity, fmt_interval
from .signs import check_signs
from .stats import Estimate
from .units import check_units
from .windows import WINDOW, Thresholds, Windows, cut_windows, scaled

__all__ = ["Calibration", "Finding", "Quantity", "calibrate"]

_DEG = math.pi / 180.0
DEFAULT_TRACK_WIDTH = 1.55  # m: a typical passenger car, used when the profile gives none
# what a determined value needs (the excitation report quotes these)
MIN_CORNERING = 10.0  # s of quasi-steady cornering (|δst − δ0| > 10°, v > 10 m/s) for vch²
MIN_CORNERING_EACH_SPEED = 10.0  # s below and above the cornering speeds' median, for i_st
MIN_SPEED_SPREAD = 1.5  # ratio of the upper to the lower half's mean v² the i_st fit needs
MIN_STEADY = 20.0  # s of quasi-steady windows for the offsets
MIN_STANDSTILL = 3.0  # s standing still that pin the yaw-rate offset
TOL_GAIN = 1.25  # yaw gain against the profile's prediction: beyond ×/÷ this it is inconsistent
TOL_VCH2 = 0.20  # relative difference of vch² from the profile's Eq. 11 that is inconsistent
TOL_RATIO = 0.10  # relative difference of the steering ratio that is inconsistent
VCH2_PLAUSIBLE = (15.0**2, 40.0**2)  # m²/s²: vch of real cars (the paper: 15–35 m/s in modern vehicles)


def _track_width(config: Config, notes: list[str]) -> float:
    """The profile's track width when a profile or config file states it, else a default (noted)."""
    for path in config.files:
        try:
            with open(path, "rb") as fh:
                if "track_width" in tomllib.load(fh).get("vehicle", {}):
                    return config.vehicle.track_width
        except (OSError, tomllib.TOMLDecodeError):
            continue
    if not config.files:  # a Config built in code: its value is deliberate
        return config.vehicle.track_width
    notes.append(
        f"the profile gives no vehicle.track_width: {DEFAULT_TRACK_WIDTH} m is assumed; the wheel-speed "
        "yaw rate scales with 1/track (its sign does not), and the track-width estimate below says how far off it is"
    )
    return DEFAULT_TRACK_WIDTH


def calibrate(config: Config, drives: list[DriveSignals], th: Thresholds | None = None) -> Calibration:
    """Check ``config`` against ``drives`` (see the module doc)."""
    th = th or Thresholds()
    p = config.vehicle
    notes: list[str] = []
    findings: list[Finding] = []
    q: dict[str, Quantity] = {}
    track = _track_width(config, notes)
    parts, cl_parts, base = [], [], 0
    for i, d in enumerate(drives):
        w = cut_windows(d, i, track, config.estimator.speed_method, p.driven_axle)
        parts.append(w)
        c = w.clusters()
        cl_parts.append(c + base)
        base += int(c.max()) + 1 if c.size else 0
    w = Windows.concat(parts)
    clusters = np.concatenate(cl_parts) if cl_parts else np.empty(0, dtype=np.int64)
    il = p.steering_ratio * p.wheelbase
    has_ay = any(d.has("lateral_accel") for d in drives)
    summary = [
        {"name": d.name, "duration": round(d.duration, 3), "samples": d.samples, "rejections": d.rejections}
        for d in drives
    ]

    # ---- 1. signs (signs.py) ----------------------------------------------------------------
    w, moving, turning_s = check_signs(w, config, th, il, has_ay, findings, notes)

    # ---- 2. units and scales (units.py) ------------------------------------------------------
    w = check_units(w, config, clusters, moving, turning_s, track, has_ay, findings, q, notes)

    # ---- 3. offsets and the yaw-gain fits --------------------------------------------------
    vch2_p = model.vch2(p)
    calm = w.calm(th)
    with np.errstate(invalid="ignore"):
        still = (w.speed < 0.05) & np.isfinite(w.yaw_rate) & (np.abs(w.yaw_accel) <= th.max_yaw_accel)
        wheel_rows = (moving & np.isfinite(w.yaw_rate) & (np.abs(w.accel) < 2.0)) | still
        wheel_rows &= np.isfinite(w.wheel_yaw_rate) | still
    wyaw = np.where(still, 0.0, w.wheel_yaw_rate)
    ay_ok = has_ay and not any(f.check.startswith("lateral_accel") and f.status == "inconsistent" for f in findings)
    accel_rows = calm & np.isfinite(w.lateral_accel) if ay_ok else np.zeros(len(w), dtype=bool)
    steady_s = float(calm.sum()) * WINDOW
    yaw_offset: Estimate | None = None
    if wheel_rows.sum() >= 10:
        wr, ar = wheel_rows, accel_rows
        yaw_offset, _, _ = fit_yaw_offset(
            (w.speed[wr], w.yaw_rate[wr], wyaw[wr], w.yaw_accel[wr], clusters[wr]),
            (w.speed[ar], w.yaw_rate[ar], w.lateral_accel[ar], w.yaw_accel[ar], clusters[ar])
            if ar.sum() >= 5
            else None,
        )
    still_s = float(still.sum()) * WINDOW
    if yaw_offset is not None and still_s < MIN_STANDSTILL:
        notes.append(
            f"the drives stand still for {still_s:g} s: without ≥ {MIN_STANDSTILL:g} s standing the yaw-rate "
            "offset is told from the wheels' tyre-radius bias and the a_y offset only by how they change with "
            "speed: a wide interval"
        )
    q["yaw_rate_offset"] = Quantity(
        "yaw_rate_offset",
        "rad/s",
        yaw_offset,
        None,
        yaw_offset is not None and steady_s >= MIN_STEADY,
        "ψ̇0 against the wheel-speed yaw rate and a_y/v"
        if yaw_offset is not None
        else f"needs ≥ {MIN_STEADY:g} s above {th.sign_min_speed:g} m/s or standing still; the drives have none",
        ("deg/s", 1 / _DEG),
    )
    r0 = yaw_offset or Estimate(0.0, -math.inf, math.inf)

    # the steering's scale from the yaw gain over every window at speed (a unit error also
    # breaks the quasi-steady test, which looks at the steering rate)
    with np.errstate(invalid="ignore"):
        fast = (w.speed > th.min_speed) & np.isfinite(w.steering_wheel_angle + w.yaw_rate) & (np.abs(w.accel) < 1.0)
    gain_all = None
    if fast.sum() >= 10:
        gain_all = fit_gain(
            w.speed[fast],
            w.steering_wheel_angle[fast],
            w.yaw_rate[fast],
            clusters[fast],
            steering_ratio=p.steering_ratio,
            wheelbase=p.wheelbase,
            vch2=vch2_p,
            yaw_offset=r0,
        )
    steer_factor = 1.0
    if gain_all is not None and gain_all.k.value > 0 and gain_all.k.half_width < 0.5 * gain_all.k.value:
        k = gain_all.k.value
        src = config.signals.sources.get("steering_wheel_angle")
        cands = unit_factor_candidates("steering_wheel_angle", src.unit, p.tyre_radius) if src else {}
        # decoded δ too large by f makes k = 1/f (the understeer the profile assumes can be off by ×/÷ 2)
        unit_hit = [(u, f) for u, f in cands.items() if abs(math.log(f * k)) < math.log(2.5)]
        gain_ev = (
            f"measured / predicted yaw rate k = {fmt_interval(gain_all.k)} over {gain_all.n} windows"
            f" above {th.min_speed:g} m/s"
        )
        if unit_hit:
            u, f = unit_hit[0]
            findings.append(
                Finding(
                    "steering_wheel_angle.unit",
                    "inconsistent",
                    f"steering wheel angle: the kinematic yaw rate v·δst/(i_st·l) is {1 / k:.3g}× the measured one: "
                    f"the bus sends {u} where the profile says {src.unit if src else '?'}",
                    gain_ev,
                    {"signals.steering_wheel_angle.unit": u},
                )
            )
            steer_factor = f
            w = scaled(w, steering_wheel_angle=1 / f, steering_rate=1 / f)
            calm = w.calm(th)
        else:
            findings.append(
                Finding("steering_wheel_angle.unit", "ok", "steering wheel angle: scale plausible", gain_ev)
            )

    cs = calm
    vs, ds, rs, cl = w.speed[cs], w.steering_wheel_angle[cs], w.yaw_rate[cs], clusters[cs]
    used = [(int(a), float(b)) for a, b in zip(w.drive[cs], w.t0[cs], strict=True)]
    gain = (
        fit_gain(vs, ds, rs, cl, steering_ratio=p.steering_ratio, wheelbase=p.wheelbase, vch2=vch2_p, yaw_offset=r0)
        if vs.size >= 10
        else None
    )
    d0 = gain.steering_offset.value if gain is not None else 0.0
    corner = np.abs(ds - d0) > th.cornering_angle
    cornering_s = float(corner.sum()) * WINDOW
    v2c = vs[corner] ** 2
    if v2c.size >= 4:
        med = float(np.median(v2c))
        lo_s, hi_s = float((v2c <= med).sum()) * WINDOW, float((v2c > med).sum()) * WINDOW
        spread = float(v2c[v2c > med].mean() / v2c[v2c <= med].mean()) if (v2c > med).any() else 1.0
    else:
        lo_s = hi_s = 0.0
        spread = 1.0
    vc = np.sqrt(v2c) if v2c.size else np.empty(0)
    speeds = f"{vc.min():.0f}–{vc.max():.0f} m/s" if vc.size else "none"
    need_vch2 = (
        f"needs ≥ {MIN_CORNERING:g} s of steady cornering above {th.min_speed:g} m/s with |δst| > "
        f"{math.degrees(th.cornering_angle):g}°; the drives have {cornering_s:g} s"
    )
    need_ratio = (
        f"needs steady cornering at clearly different speeds (≥ {MIN_CORNERING_EACH_SPEED:g} s in each half, "
        f"mean v² of the faster half ≥ {MIN_SPEED_SPREAD:g}× the slower's); the drives' cornering: "
        f"{lo_s:g} s + {hi_s:g} s, speeds {speeds}, ratio {spread:.2f}"
    )
    need_offset = (
        f"needs ≥ {MIN_STEADY:g} s of steady driving above {th.min_speed:g} m/s; the drives have {steady_s:g} s"
    )

    k_finding: Finding | None = None  # the yaw gain's verdict; which parameter is off is decided below
    if gain is not None:
        gain_det = gain.k.half_width <= MAX_REL_WIDTH * abs(gain.k.value) and gain.k.value > 0
        q["yaw_gain"] = Quantity(
            "yaw_gain",
            "",
            gain.k,
            1.0,
            gain_det,
            "measured / predicted (profile) steady-state yaw rate" + ("" if gain_det else "; " + need_vch2),
            ("", 1.0),
        )
        q["steering_offset"] = Quantity(
            "steering_offset",
            "rad",
            gain.steering_offset,
            None,
            steady_s >= MIN_STEADY and math.isfinite(gain.steering_offset.half_width),
            "δ0: the steering wheel angle at zero yaw rate (from the yaw-gain fit)",
            ("deg", 1 / _DEG),
        )
        # inconsistent when the whole interval lies beyond ×/÷ TOL_GAIN: a ×2 steering ratio is caught
        # even by a drive too calm to determine k to ±10 %
        if gain.k.lo > TOL_GAIN or 0 < gain.k.hi < 1 / TOL_GAIN:
            k = gain.k.value
            if k > 1:
                why = (
                    f"the car yaws {k:.2f}× what the profile predicts: the steering ratio {p.steering_ratio:g} "
                    f"looks {k:.2g}× too large (the car's ≈ {p.steering_ratio / k:.3g})"
                    + (", or the car understeers far less than vch² says" if k < 1.7 else "")
                )
            else:
                why = (
                    f"the car yaws {k:.2f}× what the profile predicts: the steering ratio {p.steering_ratio:g} "
                    f"looks {1 / k:.2g}× too small (the car's ≈ {p.steering_ratio / k:.3g}), or the car "
                    "understeers far more than the profile's vch²"
                )
            k_finding = Finding(
                "vehicle.steering_ratio",
                "inconsistent",
                why,
                f"k = {fmt_interval(gain.k)} on {gain.n} steady windows",
                {"vehicle.steering_ratio": round(p.steering_ratio / k, 3)},
            )
    else:
        q["steering_offset"] = Quantity("steering_offset", "rad", None, None, False, need_offset, ("deg", 1 / _DEG))

    vfit = None
    vch2_finding: Finding | None = None
    if gain is not None and vs.size >= 10 and corner.sum() >= 4:
        vfit = fit_vch2(
            vs, ds, rs, cl, steering_ratio=p.steering_ratio, wheelbase=p.wheelbase, start=gain, vch2_start=vch2_p
        )
        det = (
            cornering_s >= MIN_CORNERING
            and math.isfinite(vfit.vch2.half_width)
            and vfit.vch2.half_width <= MAX_REL_WIDTH * abs(vfit.vch2.value)
        )
        q["vch2"] = Quantity(
            "vch2",
            "m^2/s^2",
            vfit.vch2,
            vch2_p,
            det,
            f"given the profile's steering ratio {p.steering_ratio:g}" + ("" if det else "; " + need_vch2),
            ("m²/s²", 1.0),
        )
        q["steering_ratio_x_vch2"] = Quantity(
            "steering_ratio_x_vch2",
            "m^2/s^2",
            vfit.product,
            p.steering_ratio * vch2_p,
            det,
            "i_st·vch² with the profile's i_st",
            ("m²/s²", 1.0),
        )
        if det and not vfit.vch2.contains(vch2_p) and abs(vfit.vch2.value / vch2_p - 1) > TOL_VCH2:
            cr_fix: dict[str, Any] = {}
            cr = _rear_stiffness_for(p, vfit.vch2.value)
            if cr is not None:
                cr_fix["vehicle.rear_cornering_stiffness"] = round(cr, 0)
            vch2_finding = Finding(
                "vehicle.vch2",
                "inconsistent",
                f"vch²: the drives say {vfit.vch2.value:.0f} m²/s² "
                f"(vch {math.sqrt(max(vfit.vch2.value, 0)):.1f} m/s), "
                f"the profile's Eq. 11 {vch2_p:.0f} m²/s² (vch {math.sqrt(max(vch2_p, 0)):.1f} m/s)",
                f"95 % interval {fmt_interval(vfit.vch2)} m²/s² on {vfit.n} steady windows,"
                f" {cornering_s:g} s cornering",
                cr_fix,
            )
    else:
        q["vch2"] = Quantity("vch2", "m^2/s^2", None, vch2_p, False, need_vch2, ("m²/s²", 1.0))

    ratio_det = False
    ratio_finding: Finding | None = None
    ratio_ok = lo_s >= MIN_CORNERING_EACH_SPEED and hi_s >= MIN_CORNERING_EACH_SPEED and spread >= MIN_SPEED_SPREAD
    if vfit is not None and ratio_ok:
        rfit = fit_ratio_and_vch2(
            vs, ds, rs, cl, wheelbase=p.wheelbase, start=vfit, steering_ratio_start=p.steering_ratio
        )
        det = rfit.steering_ratio.half_width <= MAX_REL_WIDTH * abs(rfit.steering_ratio.value)
        q["steering_ratio"] = Quantity(
            "steering_ratio",
            "",
            rfit.steering_ratio,
            p.steering_ratio,
            det,
            "i_st and vch² both from the drives (how the yaw gain changes with speed)",
            ("", 1.0),
        )
        q["vch2_free_ratio"] = Quantity(
            "vch2_free_ratio", "m^2/s^2", rfit.vch2, vch2_p, det, "vch² with i_st fitted too", ("m²/s²", 1.0)
        )
        if det:
            ratio_det = True
            if (
                not rfit.steering_ratio.contains(p.steering_ratio)
                and abs(rfit.steering_ratio.value / p.steering_ratio - 1) > TOL_RATIO
            ):
                ratio_finding = Finding(
                    "vehicle.steering_ratio",
                    "inconsistent",
                    f"steering ratio: the drives say {rfit.steering_ratio.value:.2f}, the profile {p.steering_ratio:g}",
                    f"95 % interval {fmt_interval(rfit.steering_ratio)}",
                    {"vehicle.steering_ratio": round(rfit.steering_ratio.value, 3)},
                )
    else:
        q["steering_ratio"] = Quantity("steering_ratio", "", None, p.steering_ratio, False, need_ratio, ("", 1.0))

    # Which parameter is off.  A wrong steering ratio and a wrong vch² both change the yaw gain;
    # only the gain's change with speed (the free-ratio fit) tells them apart.  Without it, a
    # gain explained by a vch² in the range of real cars (vch 15–40 m/s) is blamed on vch², one
    # that would need an implausible vch² (or a negative one) on the steering ratio.
    if ratio_det:
        if ratio_finding is not None:
            findings.append(ratio_finding)
            notes.append(
                "vch² is fitted with the profile's steering ratio, which the drives say is off: fix that first"
            )
        elif vch2_finding is not None:
            findings.append(vch2_finding)
    elif vch2_finding is not None and vfit is not None and VCH2_PLAUSIBLE[0] <= vfit.vch2.value <= VCH2_PLAUSIBLE[1]:
        findings.append(
            dataclasses.replace(
                vch2_finding,
                message=vch2_finding.message
                + " (or the steering ratio is off: without steady cornering at clearly different speeds the two "
                "cannot be told apart)",
            )
        )
    elif k_finding is not None:
        findings.append(k_finding)
        if vfit is not None:
            notes.append(
                "vch² is fitted with the profile's steering ratio, which the yaw gain says is off: fix that first"
            )
    elif vch2_finding is not None:
        findings.append(vch2_finding)

    excitation = {
        "moving_s": float(moving.sum()) * WINDOW,
        "turning_s": turning_s,
        "steady_s": steady_s,
        "cornering_s": cornering_s,
        "cornering_slow_s": lo_s,
        "cornering_fast_s": hi_s,
        "cornering_speed_spread": spread,
        "steering_scale_factor": steer_factor,
    }
    return Calibration(config.profile, summary, findings, q, excitation, notes, used)


def _rear_stiffness_for(p: Any, vch2: float) -> float | None:
    """cR that makes Eq. 11 give ``vch2`` with the profile's c'F (None if no positive cR does)."""
    m, cf, lf, lr, l2 = p.mass, p.front_cornering_stiffness, p.cg_to_front_axle, p.cg_to_rear_axle, p.wheelbase**2
    den = vch2 * m * lr - cf * l2
    if not (vch2 > 0 and den > 0):
        return None
    return vch2 * m * cf * lf / den
