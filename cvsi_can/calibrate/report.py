"""The calibration's outputs: a text report, a JSON object for scripts, a ready profile TOML.

The TOML is a ``--config`` file: it names the profile it was checked against and restates
``[vehicle]`` and every ``[signals.*]`` source with the calibration's fixes applied, each
changed key commented with its evidence.  Offsets have no profile key (the monitor learns the
yaw-rate offset online); they are written as comments.
"""

from __future__ import annotations

import dataclasses
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..config import Config, shipped_dbc_dir
from ..params import SignalSource
from .calibration import Calibration, Quantity

__all__ = ["profile_toml", "to_json", "to_text"]


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _quantity_json(qu: Quantity) -> dict[str, Any]:
    e = qu.estimate
    return {
        "value": _num(e.value) if e else None,
        "lo": _num(e.lo) if e else None,
        "hi": _num(e.hi) if e else None,
        "unit": qu.unit,
        "profile": qu.profile,
        "determined": qu.determined,
        "note": qu.note,
    }


def to_json(cal: Calibration, profile_out: str | None = None) -> dict[str, Any]:
    """One object: ``consistent``, ``inconsistencies`` (messages), ``findings``, ``estimates`` (SI, 95 % intervals)."""
    return {
        "profile": cal.profile,
        "consistent": not cal.inconsistencies,
        "inconsistencies": [f.message for f in cal.inconsistencies],
        "findings": [
            dataclasses.asdict(f) | {"fix": {k: _jsonable(v) for k, v in f.fix.items()}} for f in cal.findings
        ],
        "estimates": {k: _quantity_json(v) for k, v in cal.quantities.items()},
        "excitation": cal.excitation,
        "notes": cal.notes,
        "drives": cal.drives,
        "windows_used": len(cal.used_windows),
        "profile_written": profile_out,
    }


def _jsonable(v: Any) -> Any:
    if isinstance(v, SignalSource):
        return {"message": v.message, "signal": list(v.signal)}
    return v


def _show(qu: Quantity) -> str:
    unit, k = qu.display
    e = qu.estimate
    u = f" {unit}" if unit else ""
    if e is None:
        val = "not determined"
    else:
        lo = "-inf" if not math.isfinite(e.lo) else f"{e.lo * k:.4g}"
        hi = "+inf" if not math.isfinite(e.hi) else f"{e.hi * k:.4g}"
        val = f"{e.value * k:.4g}{u}  (95 % {lo} … {hi})"
        if not qu.determined:
            val += "  [not determined]"
    prof = f"; profile {qu.profile * k:.4g}{u}" if qu.profile is not None and math.isfinite(qu.profile) else ""
    return f"  {qu.name:<22} {val}{prof}" + (f"\n  {'':<22} {qu.note}" if qu.note else "")


def to_text(cal: Calibration) -> str:
    lines = [f"calibration of profile '{cal.profile}' from {len(cal.drives)} drive(s):"]
    for d in cal.drives:
        rej = sum(d["rejections"].values())
        lines.append(f"  {d['name']}: {d['duration']:.1f} s" + (f", {rej} samples rejected" if rej else ""))
    ex = cal.excitation
    lines.append(
        f"excitation: {ex['moving_s']:g} s moving, {ex['turning_s']:g} s turning, {ex['steady_s']:g} s steady, "
        f"{ex['cornering_s']:g} s steady cornering"
    )
    lines.append("checks:")
    for f in cal.findings:
        mark = {"ok": "ok  ", "inconsistent": "FAIL", "undetermined": "??  "}[f.status]
        lines.append(f"  {mark} {f.check}: {f.message}")
        if f.evidence and f.status != "ok":
            lines.append(f"       evidence: {f.evidence}")
    lines.append("estimates (95 % confidence intervals):")
    lines.extend(_show(qu) for qu in cal.quantities.values())
    for n in cal.notes:
        lines.append(f"note: {n}")
    bad = cal.inconsistencies
    unknown = [f.check for f in cal.findings if f.status == "undetermined"]
    if bad:
        lines.append(f"{len(bad)} inconsistenc{'y' if len(bad) == 1 else 'ies'}: " + "; ".join(f.check for f in bad))
    elif unknown:
        lines.append("no inconsistency found, but the drives cannot tell: " + ", ".join(unknown))
    else:
        lines.append("the profile is consistent with the drives")
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v), ensure_ascii=False)


def _dbc_name(path: str) -> str:
    p = Path(path)
    try:
        if p.parent.resolve() == shipped_dbc_dir().resolve():
            return p.name  # a shipped DBC is found by its name
    except OSError:
        pass
    return str(p)


def profile_toml(config: Config, cal: Calibration) -> str:
    """The ready profile (see the module doc)."""
    fixes: dict[str, tuple[Any, str]] = {}
    for f in cal.inconsistencies:
        for key, value in f.fix.items():
            fixes[key] = (value, f.message)
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    out = [
        f"# Written by cvsi-can calibrate on {now} from {len(cal.drives)} drive(s):",
        *(f"#   {d['name']} ({d['duration']:.1f} s)" for d in cal.drives),
        f"# checked against the profile '{cal.profile}'"
        + (f" and {', '.join(config.files[1:])}" if len(config.files) > 1 else "")
        + "; other settings come from the profile.",
        (
            f"# {len(cal.inconsistencies)} inconsistency(ies) found; their fixes are applied below (marked FIXED)."
            if cal.inconsistencies
            else "# The profile is consistent with the drives."
        ),
    ]
    why_no_key = {
        "yaw_rate_offset": "no profile key: the monitor learns it online",
        "steering_offset": "no profile key: correct it in the steering angle sensor, or mind it reading the classes",
    }
    for name in ("yaw_rate_offset", "steering_offset"):
        qu = cal.quantities.get(name)
        if qu is not None and qu.estimate is not None and qu.determined:
            unit, k = qu.display
            e = qu.estimate
            out.append(
                f"# measured {name.replace('_', ' ')}: {e.value * k:+.3f} {unit} "
                f"(95 % {e.lo * k:+.3f} … {e.hi * k:+.3f}); {why_no_key[name]}"
            )
    out += ["", f"profile = {_toml_value(config.profile)}"]
    if config.description:
        out.append(f"description = {_toml_value(config.description + ' (calibrated)')}")
    out += ["", "[vehicle]"]
    for fld in dataclasses.fields(config.vehicle):
        key = f"vehicle.{fld.name}"
        value = getattr(config.vehicle, fld.name)
        if key in fixes:
            value, why = fixes[key]
            out.append(f"# FIXED (was {getattr(config.vehicle, fld.name)!r}): {why}")
        qu = cal.quantities.get(fld.name)
        if qu is not None and qu.estimate is not None and key not in fixes:
            out.append(f"# drives: {qu.estimate.value:.4g} (95 % {qu.estimate.lo:.4g} … {qu.estimate.hi:.4g})")
        out.append(f"{fld.name} = {_toml_value(value)}")
    vq = cal.quantities.get("vch2")
    if vq is not None and vq.estimate is not None:
        out.append(
            f"# vch² (Eq. 11 of these values) against the drives: {vq.estimate.value:.0f} m²/s² "
            f"(95 % {vq.estimate.lo:.0f} … {vq.estimate.hi:.0f}){'' if vq.determined else ', not determined'}"
        )
    out += ["", "[signals]", f"dbc = {_toml_value(_dbc_name(config.signals.dbc))}"]
    for qname, src in config.signals.sources.items():
        key = f"signals.{qname}"
        if key in fixes:
            src, why = fixes[key]
            out += ["", f"# FIXED (wheel order): {why}"]
        else:
            out.append("")
        out.append(f"[signals.{qname}]")
        default = SignalSource()
        for fld in dataclasses.fields(src):
            value = getattr(src, fld.name)
            fkey = f"{key}.{fld.name}"
            if fkey in fixes:
                new, why = fixes[fkey]
                out.append(f"# FIXED (was {_toml_value(value)}): {why}")
                value = new
            elif value == getattr(default, fld.name) and fld.name not in ("unit", "sign"):
                continue
            if fld.name == "signal":
                value = value[0] if len(value) == 1 else list(value)
            if fld.name == "dbc":
                value = _dbc_name(value)
            out.append(f"{fld.name} = {_toml_value(value)}")
    return "\n".join(out) + "\n"
