"""Ground truth of a simulated drive: the class the car is really in, tick by tick.

The class comes from the state and the *effective (secant)* cornering stiffnesses
``c_sec = F_y / α`` of each axle at that instant (α the slip angle the force comes from, after
the tyre's relaxation; the tyre's stiffness at its current load; in front the steering
compliance in series, ``1/c'F = 1/c_sec,tyre + k_c``).  In a steady-state drive F = c_sec · α
holds exactly, so Eq. 9/10 hold with the secant values and the measured vch² (Eq. 12/13)
converges to Eq. 11 evaluated with them: this is the number a perfect monitor reports on a
quasi-steady segment.  The bands are docs/method.md §6's, with the configured thresholds:

    q_true = v² / vch²_true,   vch²_true = c_sec,F c_sec,R l² / (m (c_sec,R lR − c_sec,F lF))

``diverging`` marks the ticks where the car is *really* unstable — past the effective car's
critical speed (q_true < −1: no stable steady state, Eq. 16) or the rear axle past its force
peak, or a −1 tick; its first tick is the onset the detection delay is measured from.  (Class
4's band, −1.25 ≤ q ≤ −0.8, starts before the stability limit q = −1.)

Straight run (|δst| < δst,Lim) is 0, or −1 only when the car *really* yaws on its own:
|ψ̇| ≥ ψ̇_thr *and* there is a cause in the state — an external yaw moment (µ-split
brake forces), the rear axle past its force peak (sliding), or secant-unstable axles
(q_true ≤ −1/(1+η)).  A stable car crossing zero steering in a slalom still yaws (the
yaw lags the steering) but has none of these causes: its truth is 0, and a −1 there is a
false alarm.

Pure: arrays in, arrays out; :func:`truth_csv_lines` formats docs/method.md §7's CSV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..params import ClassifierParams
from .tyres import peak_slip_angle, secant_stiffness
from .vehicle import Trajectory

__all__ = [
    "NOT_AVAILABLE",
    "TRUTH_COLUMNS",
    "UNSTABLE_CLASSES",
    "Truth",
    "classify_q",
    "compute_truth",
    "truth_csv_lines",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

TRUTH_COLUMNS = ("time", "cvsi_true", "vch2_true", "speed", "steering_wheel_angle", "yaw_rate", "lateral_accel", "beta")
NOT_AVAILABLE = -128  # cvsi_true below v_min: the indicator is not available (empty in the CSV)
UNSTABLE_CLASSES = frozenset((-1, 4, 5))
_YAW_MOMENT_MIN = 50.0  # N·m; below, the brakes are practically symmetric

# Quasi-steady tick: over the trailing window the steering and the yaw rate barely moved
# and, when cornering, the yaw rate is within QS_MAX_YAW_DEVIATION of the steady state of
# the current (secant) car — where Eq. 9 and so Eq. 12 hold.  Near an oversteering car's
# critical speed the yaw mode is so slow that a calm drive is still far from its steady state.
QS_WINDOW = 0.5  # s
QS_MAX_YAW_ACCEL = 0.1  # rad/s²
QS_MAX_STEERING_RATE = math.radians(15.0)  # rad/s at the steering wheel
QS_MAX_YAW_DEVIATION = 0.05  # relative


@dataclass(frozen=True)
class Truth:
    """Per tick (the monitor's rate), on the drive's clock (s from the start)."""

    time: FloatArray
    cvsi: IntArray  # NOT_AVAILABLE below v_min
    vch2: FloatArray  # inf for exactly neutral secant stiffnesses
    q: FloatArray
    q_kinematic: FloatArray  # Eq. 12 ratio on the true, noise-free signals (a perfect sensor's q)
    speed: FloatArray
    steering_wheel_angle: FloatArray
    yaw_rate: FloatArray
    lateral_accel: FloatArray
    beta: FloatArray
    quasi_steady: npt.NDArray[np.bool_]
    diverging: npt.NDArray[np.bool_]  # the car is really unstable (see compute_truth)

    @property
    def unstable(self) -> npt.NDArray[np.bool_]:
        """Ticks whose true class is −1, 4 or 5 (4 includes the still-stable −1 < q ≤ −0.8)."""
        return np.isin(self.cvsi, list(UNSTABLE_CLASSES))

    def __len__(self) -> int:
        return int(self.time.size)


def classify_q(q: float, cp: ClassifierParams) -> int:
    """Cornering class of docs/method.md §6's bands on q (ε = neutral band, η = high-oversteer band)."""
    eps, eta = cp.neutral_band, cp.high_oversteer_band
    if q > eps:
        return 1
    if q >= -eps:
        return 2
    if q > -1.0 / (1.0 + eta):
        return 3
    if q >= -(1.0 + eta):
        return 4
    return 5


def compute_truth(traj: Trajectory, cp: ClassifierParams, rate: float) -> Truth:
    """Sample ``traj`` at ``rate`` (Hz, ticks at k / rate) and classify each tick."""
    p, tyre = traj.vehicle, traj.tyre
    dt = traj.dt
    n_ticks = math.floor(traj.t[-1] * rate + 1e-9) + 1
    tick_t = np.arange(n_ticks) / rate
    idx = np.minimum(np.rint(tick_t / dt).astype(np.int64), traj.t.size - 1)
    l2 = p.wheelbase**2
    cvsi = np.empty(n_ticks, dtype=np.int64)
    vch2 = np.empty(n_ticks)
    qs = np.empty(n_ticks)
    diverging = np.zeros(n_ticks, dtype=bool)
    kc = traj.car.compliance(p)
    for k, i in enumerate(idx):
        # the tyre's secant at its current load, then the steering compliance in series (c'F)
        cf_tyre = secant_stiffness(
            float(traj.alpha_front[i]), float(traj.stiffness_front[i]), float(traj.grip_front[i]), tyre
        )
        cf = 1.0 / (1.0 / cf_tyre + kc) if cf_tyre > 0.0 else 0.0
        cr = secant_stiffness(float(traj.alpha_rear[i]), float(traj.stiffness_rear[i]), float(traj.grip_rear[i]), tyre)
        den = p.mass * (cr * p.cg_to_rear_axle - cf * p.cg_to_front_axle)
        scale = p.mass * (cr * p.cg_to_rear_axle + cf * p.cg_to_front_axle)
        v = float(traj.vx[i])
        if abs(den) <= 1e-12 * max(scale, 1.0):
            v2, q = math.inf, 0.0
        else:
            v2 = cf * cr * l2 / den
            # an axle with no grip left: vch² -> 0 from the side of the moment balance's sign
            q = v * v / v2 if v2 != 0.0 else math.copysign(math.inf, den)
        vch2[k], qs[k] = v2, q
        if v < cp.v_min:
            cvsi[k] = NOT_AVAILABLE
            continue
        rear_sliding = abs(float(traj.alpha_rear[i])) > peak_slip_angle(
            float(traj.stiffness_rear[i]), float(traj.grip_rear[i]), tyre
        )
        yawing = abs(float(traj.yaw_rate[i])) >= cp.yaw_rate_threshold
        if abs(float(traj.steering_wheel_angle[i])) < cp.steering_wheel_angle_limit:
            own_yaw = (
                abs(float(traj.yaw_moment[i])) > _YAW_MOMENT_MIN
                or rear_sliding
                or q <= -1.0 / (1.0 + cp.high_oversteer_band)
            )
            cvsi[k] = -1 if own_yaw and yawing else 0
            diverging[k] = cvsi[k] == -1
        else:
            cvsi[k] = classify_q(q, cp)
            # past the effective car's critical speed (a0 < 0 with the secant stiffnesses,
            # Eq. 16) or the rear axle past its force peak: no stable steady state exists
            diverging[k] = q < -1.0 or rear_sliding
    swa = traj.steering_wheel_angle[idx]
    r = traj.yaw_rate[idx]
    yaw_kin = traj.vx[idx] * swa / (p.steering_ratio * p.wheelbase)  # ψ̇_kin (docs/method.md §4)
    with np.errstate(divide="ignore", invalid="ignore"):
        q_kin = np.where(r != 0.0, yaw_kin / r - 1.0, np.nan)
        yaw_ss = np.where(1.0 + qs > 0.0, yaw_kin / (1.0 + qs), np.nan)
        steady = np.abs(r - yaw_ss) <= QS_MAX_YAW_DEVIATION * np.abs(yaw_ss)
    steady |= np.abs(swa) < cp.steering_wheel_angle_limit
    yaw_accel = np.gradient(traj.yaw_rate, dt)
    calm = (np.abs(yaw_accel) <= QS_MAX_YAW_ACCEL) & (np.abs(traj.steering_wheel_rate) <= QS_MAX_STEERING_RATE)
    calm_tick = calm[idx] & steady
    # calm over the whole trailing window: running counts of non-calm grid samples and ticks
    bad = np.concatenate(([0], np.cumsum(~calm)))
    w = round(QS_WINDOW / dt)
    lo = np.maximum(idx - w, 0)
    quasi = ((bad[idx + 1] - bad[lo]) == 0) & (idx >= w)
    bad_t = np.concatenate(([0], np.cumsum(~calm_tick)))
    wt = max(round(QS_WINDOW * rate), 1)
    ticks = np.arange(n_ticks)
    quasi &= (bad_t[ticks + 1] - bad_t[np.maximum(ticks + 1 - wt, 0)]) == 0
    return Truth(
        time=tick_t,
        cvsi=cvsi,
        vch2=vch2,
        q=qs,
        q_kinematic=q_kin,
        speed=traj.vx[idx].copy(),
        steering_wheel_angle=traj.steering_wheel_angle[idx].copy(),
        yaw_rate=traj.yaw_rate[idx].copy(),
        lateral_accel=traj.lateral_accel[idx].copy(),
        beta=traj.beta[idx].copy(),
        quasi_steady=quasi,
        diverging=diverging,
    )


def _num(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.9g}"


def truth_csv_lines(truth: Truth, time_offset: float = 0.0) -> list[str]:
    """docs/method.md §7's truth CSV, header first; ``cvsi_true`` empty when not available, ``vch2_true``
    empty when undefined (neutral secant stiffnesses)."""
    lines = [",".join(TRUTH_COLUMNS)]
    for k in range(len(truth)):
        c = int(truth.cvsi[k])
        lines.append(
            ",".join(
                (
                    f"{truth.time[k] + time_offset:.6f}",
                    "" if c == NOT_AVAILABLE else str(c),
                    _num(float(truth.vch2[k])),
                    _num(float(truth.speed[k])),
                    _num(float(truth.steering_wheel_angle[k])),
                    _num(float(truth.yaw_rate[k])),
                    _num(float(truth.lateral_accel[k])),
                    _num(float(truth.beta[k])),
                )
            )
        )
    return lines
