"""Quasi-steady window selection: the stretches of a drive where the steady-state relations hold.

A drive is cut into consecutive windows of :data:`WINDOW` s.  Each window gives one
observation — the means of the vehicle speed v (from the four wheels, :func:`cvsi_can.estimator.vehicle_speed`),
the steering wheel angle δst, the yaw rate ψ̇, the wheel-speed yaw rate ψ̇_w, the lateral
acceleration a_y — and the in-window trends (least-squares slopes) of ψ̇, δst and v.  The means
of one window are nearly independent of the next one's noise, which is what the confidence
intervals of :mod:`cvsi_can.calibrate.fit` need; the trends say whether the car was in a
steady state (paper Eq. 9: ψ̇ = v δst / (i_st l (1 + v²/vch²)) holds only when ψ̈ ≈ 0 and
δ̇st ≈ 0).

The wheel-speed yaw rate is the rear axle's kinematics, ψ̇_w = (v_RR − v_RL) / track: the rear
wheels are not steered, so in a left turn (ψ̇ > 0 in ISO 8855) the right wheel runs on the
larger radius and turns faster.  Its sign is fixed by where the wheels are, not by any
sensor's convention: the reference the signs of the other sensors are checked against.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..estimator import vehicle_speed
from .drive import GRID_RATE, DriveSignals

__all__ = ["WINDOW", "Thresholds", "Windows", "cut_windows", "speed_and_wheel_yaw"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

WINDOW = 1.0  # s


@dataclass(frozen=True)
class Thresholds:
    """What makes a window quasi-steady and what counts as cornering (SI)."""

    min_speed: float = 10.0  # m/s: below, tyre relaxation and the driver's corrections dominate
    sign_min_speed: float = 5.0  # m/s: the sign checks need motion, not a steady state
    max_yaw_accel: float = 0.03  # rad/s² (1.7 °/s²): the in-window trend of ψ̇
    max_steering_rate: float = math.radians(4.0)  # rad/s at the steering wheel
    max_accel: float = 0.3  # m/s²: longitudinal load transfer changes the axles' stiffness (±1.5 m/s²: vch² ±40 %)
    max_lateral_accel: float = 4.0  # m/s²: beyond, the tyres leave their linear range
    cornering_angle: float = math.radians(10.0)  # rad: |δst − δ0| of a "cornering" window
    straight_angle: float = math.radians(2.0)  # rad: |δst − δ0| of a "straight" window


@dataclass(frozen=True)
class Windows:
    """One row per window (arrays of equal length); NaN where a quantity is unknown."""

    drive: npt.NDArray[np.int64]  # index of the drive the window comes from
    t0: FloatArray  # window start, s from the drive's start
    speed: FloatArray
    steering_wheel_angle: FloatArray
    yaw_rate: FloatArray
    wheel_yaw_rate: FloatArray
    lateral_accel: FloatArray
    yaw_accel: FloatArray  # in-window slopes
    steering_rate: FloatArray
    accel: FloatArray

    def __len__(self) -> int:
        return int(self.t0.size)

    def select(self, mask: BoolArray) -> Windows:
        return Windows(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))

    @staticmethod
    def concat(parts: list[Windows]) -> Windows:
        if not parts:
            e = np.empty(0)
            return Windows(np.empty(0, dtype=np.int64), e, e, e, e, e, e, e, e, e)
        return Windows(*(np.concatenate([getattr(p, f) for p in parts]) for f in Windows.__dataclass_fields__))

    def calm(self, th: Thresholds) -> BoolArray:
        """The steady-state windows: every mean known, the trends small, v above the fit's minimum."""
        with np.errstate(invalid="ignore"):
            return (
                (self.speed > th.min_speed)
                & (np.abs(self.yaw_accel) <= th.max_yaw_accel)
                & (np.abs(self.steering_rate) <= th.max_steering_rate)
                & (np.abs(self.accel) <= th.max_accel)
                & ~(np.abs(self.lateral_accel) > th.max_lateral_accel)  # NaN a_y (no sensor) passes
                & np.isfinite(self.steering_wheel_angle + self.yaw_rate)
            )

    def clusters(self, max_len: int = 10) -> npt.NDArray[np.int64]:
        """Cluster ids for the robust covariance: consecutive windows (≤ ``max_len`` of them) share one.

        Model errors (a tyre's relaxation, a driver's slow correction, the load of one curve)
        last a curve, so neighbouring windows are not independent; runs longer than ``max_len``
        windows are split.  10 (a curve's length) gave 19/20 seeds inside the 95 % interval for
        each of i_st·vch², ψ̇0 and δ0 in benchmarks/calibrate_accuracy.py; 5 gave 18/20 for i_st·vch².
        """
        n = len(self)
        if n == 0:
            return np.empty(0, dtype=np.int64)
        new = np.ones(n, dtype=bool)
        new[1:] = (self.drive[1:] != self.drive[:-1]) | (np.abs(self.t0[1:] - self.t0[:-1] - WINDOW) > 1e-6)
        run = np.cumsum(new) - 1
        pos = np.zeros(n, dtype=np.int64)
        for i in range(1, n):
            pos[i] = 0 if new[i] else pos[i - 1] + 1
        key = run * 1_000_000 + pos // max_len
        _, ids = np.unique(key, return_inverse=True)
        return ids.astype(np.int64)


def speed_and_wheel_yaw(
    d: DriveSignals, track_width: float, method: str, driven_axle: str
) -> tuple[FloatArray, FloatArray]:
    """Vehicle speed (estimator.vehicle_speed per bin) and the rear-axle wheel-speed yaw rate."""
    fl, fr, rl, rr = d.wheel_speed_fl, d.wheel_speed_fr, d.wheel_speed_rl, d.wheel_speed_rr
    v = np.array(
        [vehicle_speed(a, b, c, e, method, driven_axle) for a, b, c, e in zip(fl, fr, rl, rr, strict=True)],
        dtype=np.float64,
    )
    return v, (rr - rl) / track_width


def _slopes(x: FloatArray, n: int) -> FloatArray:
    """Least-squares slope (per s) of each window of ``n`` samples; NaN if any sample is."""
    tt = (np.arange(n) - (n - 1) / 2.0) / GRID_RATE
    return (x @ tt) / float(tt @ tt)


def cut_windows(d: DriveSignals, drive: int, track_width: float, method: str, driven_axle: str) -> Windows:
    """The drive's consecutive :data:`WINDOW`-long windows (the last partial one dropped)."""
    n = round(WINDOW * GRID_RATE)
    m = d.t.size // n
    v, wyaw = speed_and_wheel_yaw(d, track_width, method, driven_axle)

    def rows(x: FloatArray) -> FloatArray:
        return x[: m * n].reshape(m, n)

    def mean(x: FloatArray) -> FloatArray:
        return rows(x).mean(axis=1) if m else np.empty(0)

    def slope(x: FloatArray) -> FloatArray:
        return _slopes(rows(x), n) if m else np.empty(0)

    return Windows(
        drive=np.full(m, drive, dtype=np.int64),
        t0=d.t[: m * n : n].copy() if m else np.empty(0),
        speed=mean(v),
        steering_wheel_angle=mean(d.steering_wheel_angle),
        yaw_rate=mean(d.yaw_rate),
        wheel_yaw_rate=mean(wyaw),
        lateral_accel=mean(d.lateral_accel),
        yaw_accel=slope(d.yaw_rate),
        steering_rate=slope(d.steering_wheel_angle),
        accel=slope(v),
    )


def scaled(w: Windows, **factors: float) -> Windows:
    """Windows with some fields multiplied (a sign or unit corrected)."""
    return dataclasses.replace(w, **{k: getattr(w, k) * f for k, f in factors.items()})
