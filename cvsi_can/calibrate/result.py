"""What a calibration finds: the data model of :func:`~cvsi_can.calibrate.calibration.calibrate`'s result.

:class:`Finding` (one check with its status and fix), :class:`Quantity` (one estimate with its
interval against the profile's value) and :class:`Calibration` (all of it for a set of drives);
read by :mod:`.report` for the text, JSON and profile outputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .stats import Estimate

__all__ = ["MAX_REL_WIDTH", "Calibration", "Finding", "Quantity", "fmt_interval"]

MAX_REL_WIDTH = 0.10  # a ratio or vch² is "determined" when its 95 % interval is within ±10 %


@dataclass(frozen=True)
class Finding:
    """One check: ``status`` is ok, inconsistent or undetermined; ``fix`` maps config keys to values."""

    check: str
    status: str
    message: str
    evidence: str = ""
    fix: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Quantity:
    """An estimated value (SI) with its 95 % interval, what the profile says, and how sure."""

    name: str
    unit: str  # SI unit of value/lo/hi
    estimate: Estimate | None
    profile: float | None
    determined: bool
    note: str = ""
    display: tuple[str, float] = ("", 1.0)  # (unit, factor) for text output


@dataclass(frozen=True)
class Calibration:
    profile: str
    drives: list[dict[str, Any]]
    findings: list[Finding]
    quantities: dict[str, Quantity]
    excitation: dict[str, float]
    notes: list[str]
    used_windows: list[tuple[int, float]]  # (drive, t0) of the quasi-steady windows of the fits

    @property
    def inconsistencies(self) -> list[Finding]:
        return [f for f in self.findings if f.status == "inconsistent"]


def fmt_interval(e: Estimate | None, k: float = 1.0, digits: int = 3) -> str:
    """``value [lo, hi]`` of an estimate times ``k``, or n/a."""
    if e is None:
        return "n/a"
    return f"{e.value * k:.{digits}g} [{e.lo * k:.{digits}g}, {e.hi * k:.{digits}g}]"
