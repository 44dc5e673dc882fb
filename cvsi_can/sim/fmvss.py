"""FMVSS 126's pass/fail criteria of a sine-with-dwell run, computed from the simulated truth.

The standard (49 CFR 571.126, S5.2) judges a run by three numbers, all from the true motion:

* **lateral stability, 1.0 s** — the yaw rate 1.0 s after the completion of steer (COS) is at
  most 35 % of the first peak of the yaw rate after the steering wheel changed sign (the peak
  the reversal produces);
* **lateral stability, 1.75 s** — at COS + 1.75 s at most 20 % of that peak;
* **responsiveness** — the lateral displacement of the centre of gravity, 1.07 s after the
  beginning of steer (BOS), at least 1.83 m (vehicles up to 3 500 kg) in the direction of the
  first steer, for runs with an amplitude of 5 A or more.

The displacement is the inertial one: the CG's path integrated in the frame of the initial
heading, ``Y = ∫ (v_x sin ψ + v_y cos ψ) dt`` with ``ψ = ∫ ψ̇ dt`` from BOS.

Pure: a :class:`~cvsi_can.sim.vehicle.Trajectory` and the run's BOS/COS times in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .vehicle import Trajectory

__all__ = [
    "DISPLACEMENT_MIN",
    "DISPLACEMENT_TIME",
    "RATIO_1S_MAX",
    "RATIO_175_MAX",
    "Fmvss126",
    "fmvss126",
    "lateral_displacement",
]

RATIO_1S_MAX = 0.35
RATIO_175_MAX = 0.20
DISPLACEMENT_TIME = 1.07  # s after BOS
DISPLACEMENT_MIN = 1.83  # m
DISPLACEMENT_FROM_FACTOR = 5.0  # × A: the responsiveness criterion applies from this amplitude


@dataclass(frozen=True)
class Fmvss126:
    peak_yaw_rate: float  # rad/s, signed: the first peak after the steering reversal
    ratio_1s: float  # ψ̇(COS + 1.0) / peak
    ratio_175: float  # ψ̇(COS + 1.75) / peak
    displacement: float  # m at BOS + 1.07 s, positive towards the first steer
    displacement_applies: bool
    passed: bool
    factor: float = math.nan  # the run's amplitude in multiples of A

    @property
    def stable(self) -> bool:
        """The two lateral-stability criteria (the ones an instability indicator is about)."""
        return self.ratio_1s <= RATIO_1S_MAX and self.ratio_175 <= RATIO_175_MAX


def lateral_displacement(traj: Trajectory, t_from: float) -> np.ndarray:
    """Y(t) of the CG in the frame of the heading at ``t_from`` (0 before it), trapezoidal."""
    dt = traj.dt
    i0 = min(max(round(t_from / dt), 0), traj.t.size - 1)
    r = traj.yaw_rate[i0:]
    psi = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * dt)))
    lat = traj.vx[i0:] * np.sin(psi) + traj.vy[i0:] * np.cos(psi)
    y = np.concatenate(([0.0], np.cumsum(0.5 * (lat[1:] + lat[:-1]) * dt)))
    return np.concatenate((np.zeros(i0), y))


def fmvss126(traj: Trajectory, bos: float, cos: float, *, factor: float) -> Fmvss126:
    """Score one sine-with-dwell run; ``bos``/``cos`` the beginning/completion of steer (s),
    ``factor`` its amplitude in multiples of A."""
    dt = traj.dt
    n = traj.t.size

    def at(t: float) -> int:
        return min(max(round(t / dt), 0), n - 1)

    swa = traj.steering_wheel_angle
    ib, ic = at(bos), at(cos)
    first = np.sign(swa[ib : ic + 1][np.flatnonzero(np.abs(swa[ib : ic + 1]) > 1e-9)[0]]) if ic > ib else 1.0
    # the steering changes sign: from there to COS (+1 s) the yaw rate of the opposite sign peaks
    seg = swa[ib : ic + 1] * first
    rev = ib + int(np.flatnonzero(seg < 0.0)[0]) if np.any(seg < 0.0) else ic
    yaw = traj.yaw_rate[rev : at(cos + 1.0) + 1] * -first
    k = int(np.argmax(yaw)) if yaw.size else 0
    # the *first* local peak: walk on while the yaw rate still rises
    while k + 1 < yaw.size and yaw[k + 1] >= yaw[k]:
        k += 1
    peak = float(yaw[k]) if yaw.size else 0.0
    signed_peak = -first * peak
    y1 = float(traj.yaw_rate[at(cos + 1.0)])
    y2 = float(traj.yaw_rate[at(cos + 1.75)])
    ratio1 = y1 / signed_peak if signed_peak else math.inf
    ratio2 = y2 / signed_peak if signed_peak else math.inf
    disp = float(lateral_displacement(traj, bos)[at(bos + DISPLACEMENT_TIME)]) * first
    applies = factor >= DISPLACEMENT_FROM_FACTOR - 1e-9
    passed = ratio1 <= RATIO_1S_MAX and ratio2 <= RATIO_175_MAX and (not applies or disp >= DISPLACEMENT_MIN)
    return Fmvss126(signed_peak, ratio1, ratio2, disp, applies, passed, factor)
