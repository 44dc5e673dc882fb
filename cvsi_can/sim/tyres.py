"""Saturating axle tyre characteristic: a simplified Pacejka magic formula with road friction µ.

    F_y(α) = D · sin(C · atan(B α − E (B α − atan(B α)))),   D = grip = µ · F_z (per axle)

B is chosen so that the slope at α = 0 equals the axle's cornering stiffness c
(``B = c / (C D)``): at small slip the simulator *is* the paper's linear single-track
model (Eq. 1) whatever the road friction, and µ only moves the saturation.  The paper's
effective stiffnesses (c'F includes steering compliance) are used as they are.

Pure functions on floats; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..params import meta

__all__ = [
    "GRAVITY",
    "TyreParams",
    "axle_loads",
    "lateral_force",
    "peak_slip_angle",
    "secant_stiffness",
]

GRAVITY = 9.80665


@dataclass(frozen=True)
class TyreParams:
    """Shape of the magic formula (the same for both axles)."""

    shape: float = field(
        default=1.4, metadata=meta("magic-formula shape factor C (1 < C < 2: force falls to D·sin(C·π/2) when sliding)")
    )
    curvature: float = field(default=0.0, metadata=meta("magic-formula curvature factor E (E < 1)"))

    def __post_init__(self) -> None:
        if not 1.0 < self.shape < 2.0:
            raise ValueError(f"tyre shape factor C must lie in (1, 2), got {self.shape!r}")
        if not self.curvature < 1.0:
            raise ValueError(f"tyre curvature factor E must be < 1, got {self.curvature!r}")


def axle_loads(mass: float, cg_to_front_axle: float, cg_to_rear_axle: float) -> tuple[float, float]:
    """Static normal loads (F_zF, F_zR) in N: the axle nearer the centre of gravity carries more."""
    wheelbase = cg_to_front_axle + cg_to_rear_axle
    weight = mass * GRAVITY
    return weight * cg_to_rear_axle / wheelbase, weight * cg_to_front_axle / wheelbase


def lateral_force(alpha: float, cornering_stiffness: float, grip: float, tyre: TyreParams) -> float:
    """Axle side force (N) at slip angle ``alpha`` (rad); slope ``cornering_stiffness`` at 0.

    ``grip`` = µ · F_z (N), the peak force.  ``grip <= 0`` (no friction) gives no force.
    """
    if grip <= 0.0 or cornering_stiffness <= 0.0:
        return 0.0
    c = tyre.shape
    b = cornering_stiffness / (c * grip)
    x = b * alpha
    e = tyre.curvature
    if e != 0.0:
        x = x - e * (x - math.atan(x))
    return grip * math.sin(c * math.atan(x))


def peak_slip_angle(cornering_stiffness: float, grip: float, tyre: TyreParams) -> float:
    """Slip angle (rad, > 0) where |F_y| peaks; beyond it the axle slides (the force falls).

    Solves ``C · atan(x_E) = π/2`` for the magic-formula argument, ``x_E = tan(π / (2C))``,
    then ``B α − E (B α − atan(B α)) = x_E`` for α (monotonic for E < 1: bisection).
    """
    if grip <= 0.0 or cornering_stiffness <= 0.0:
        return 0.0
    c, e = tyre.shape, tyre.curvature
    b = cornering_stiffness / (c * grip)
    target = math.tan(math.pi / (2.0 * c))
    if e == 0.0:
        return target / b
    lo, hi = 0.0, 1.0
    while hi - e * (hi - math.atan(hi)) < target:
        hi *= 2.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mid - e * (mid - math.atan(mid)) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) / b


def secant_stiffness(alpha: float, cornering_stiffness: float, grip: float, tyre: TyreParams) -> float:
    """Effective (secant) cornering stiffness F_y(α)/α in N/rad; c itself at α → 0.

    This is what Eq. 11 "sees" in a steady-state drive: the steady-state relations hold with
    F = c_sec · α exactly, so the measured vch² (Eq. 12/13) converges to Eq. 11 evaluated
    with the secant stiffnesses.
    """
    if abs(alpha) < 1e-7:
        return cornering_stiffness if grip > 0.0 else 0.0
    return lateral_force(alpha, cornering_stiffness, grip, tyre) / alpha
