"""Nonlinear single-track (bicycle) model with saturating tyres, fixed-step RK4.

State ``x = (v_x, v_y, ψ̇, z)``: longitudinal and lateral velocity of the centre of gravity
in the vehicle frame, yaw rate, and ``z`` — a spare state a scenario's driver model may
integrate (e.g. the integral of its yaw-rate error).  ISO 8855 signs.

    m (v̇_y + v_x ψ̇) = F_yF cos δ + F_xF sin δ + F_yR
    J_z ψ̈          = l_F (F_yF cos δ + F_xF sin δ) − l_R F_yR + M_z,brake
    α_F = δ − atan2(v_y + l_F ψ̇, v_x),   α_R = −atan2(v_y − l_R ψ̇, v_x),   δ = δst / i_st

With ``F_y = c α`` and small angles this is exactly paper Eq. 1 (the linear model of
:mod:`cvsi_can.model`).  The longitudinal dynamics are
``v̇_x = a_drive + (F_xF cos δ − F_yF sin δ + F_xR)/m + v_y ψ̇``: the scenario's driver commands
``a_drive`` (a speed controller; a spinning car slows down by itself).  Brakes (µ-split):
each wheel brakes at ``brake`` times its own friction, the difference between the sides is
the yaw moment, and the braking wheels keep ``√(1 − brake²)`` of their side-force capacity
(a friction circle).  No load transfer: the axle loads are static.

Pure: the scenario supplies functions of (t, x); :func:`simulate` returns arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..params import VehicleParams
from .tyres import TyreParams, axle_loads, lateral_force

__all__ = ["DEFAULT_STEP", "Road", "Scenario", "State", "Trajectory", "simulate"]

FloatArray = npt.NDArray[np.float64]
State = tuple[float, float, float, float]

DEFAULT_STEP = 0.001  # s; the sensors sample the trajectory on this grid
_MIN_VX = 0.5  # m/s; slip angles are meaningless when the car has (nearly) stopped


@dataclass(frozen=True, slots=True)
class Road:
    """Friction under each wheel and the brake usage at one instant."""

    mu_fl: float = 1.0
    mu_fr: float = 1.0
    mu_rl: float = 1.0
    mu_rr: float = 1.0
    brake: float = 0.0  # fraction of each wheel's friction used for braking, 0..1

    @staticmethod
    def axles(mu_front: float, mu_rear: float) -> Road:
        return Road(mu_front, mu_front, mu_rear, mu_rear)


def _zero(t: float, x: State) -> float:
    return 0.0


def _dry(t: float, x: State) -> Road:
    return Road()


@dataclass(frozen=True)
class Scenario:
    """A drive: the car, its start state and the functions of (t, x) that drive it."""

    name: str
    description: str
    duration: float
    vehicle: VehicleParams
    initial_state: State
    steering: Callable[[float, State], float]  # steering wheel angle δst (rad)
    accel: Callable[[float, State], float] = _zero  # commanded longitudinal acceleration (m/s²)
    road: Callable[[float, State], Road] = _dry
    driver_rate: Callable[[float, State], float] = _zero  # ż of the driver model's spare state
    notes: dict[str, float] = field(default_factory=dict)  # facts for tests and reports


@dataclass(frozen=True)
class Trajectory:
    """The simulated drive on the integration grid (SI, ISO 8855)."""

    vehicle: VehicleParams
    tyre: TyreParams
    t: FloatArray
    vx: FloatArray
    vy: FloatArray
    yaw_rate: FloatArray
    z: FloatArray
    steering_wheel_angle: FloatArray
    steering_wheel_rate: FloatArray
    longitudinal_accel: FloatArray
    lateral_accel: FloatArray
    alpha_front: FloatArray
    alpha_rear: FloatArray
    fy_front: FloatArray
    fy_rear: FloatArray
    grip_front: FloatArray
    grip_rear: FloatArray
    yaw_moment: FloatArray  # external (brake) yaw moment, N·m
    brake: FloatArray
    drive_accel: FloatArray  # the driver's drive (> 0) / engine-brake (< 0) command, m/s²

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else DEFAULT_STEP

    @property
    def beta(self) -> FloatArray:
        """Side-slip angle at the centre of gravity."""
        return np.arctan2(self.vy, np.maximum(self.vx, _MIN_VX))


_AUX = 12  # number of auxiliary outputs of _evaluate


def _evaluate(
    t: float, x: State, p: VehicleParams, tyre: TyreParams, sc: Scenario, fz: tuple[float, float]
) -> tuple[State, tuple[float, ...]]:
    vx, vy, r, _z = x
    u = max(vx, _MIN_VX)
    swa = sc.steering(t, x)
    delta = swa / p.steering_ratio
    road = sc.road(t, x)
    lf, lr = p.cg_to_front_axle, p.cg_to_rear_axle
    fzf, fzr = fz
    k = min(max(road.brake, 0.0), 1.0)
    keep = math.sqrt(1.0 - k * k)
    grip_f = 0.5 * fzf * (road.mu_fl + road.mu_fr) * keep
    grip_r = 0.5 * fzr * (road.mu_rl + road.mu_rr) * keep
    alpha_f = delta - math.atan2(vy + lf * r, u)
    alpha_r = -math.atan2(vy - lr * r, u)
    fyf = lateral_force(alpha_f, p.front_cornering_stiffness, grip_f, tyre)
    fyr = lateral_force(alpha_r, p.rear_cornering_stiffness, grip_r, tyre)
    # brakes: every wheel at k times its own friction; the side difference yaws the car
    fxf = -k * 0.5 * fzf * (road.mu_fl + road.mu_fr)
    fxr = -k * 0.5 * fzr * (road.mu_rl + road.mu_rr)
    mz = 0.5 * p.track_width * k * 0.5 * (fzf * (road.mu_fl - road.mu_fr) + fzr * (road.mu_rl - road.mu_rr))
    cd, sd = math.cos(delta), math.sin(delta)
    front_lat = fyf * cd + fxf * sd
    ay = (front_lat + fyr) / p.mass  # = v̇_y + v_x ψ̇
    dvy = ay - vx * r
    dr = (lf * front_lat - lr * fyr + mz) / p.yaw_inertia
    # a_x = v̇_x − v_y ψ̇: the driver's drive/engine-brake command plus the tyre forces along x
    drive = sc.accel(t, x)
    ax = drive + (fxf * cd - fyf * sd + fxr) / p.mass
    dvx = ax + vy * r
    if vx <= _MIN_VX and dvx < 0.0:
        dvx = 0.0  # a braked car stops; it does not reverse
    dz = sc.driver_rate(t, x)
    return (dvx, dvy, dr, dz), (swa, ax, ay, alpha_f, alpha_r, fyf, fyr, grip_f, grip_r, mz, k, drive)


def simulate(
    scenario: Scenario, *, duration: float | None = None, step: float = DEFAULT_STEP, tyre: TyreParams | None = None
) -> Trajectory:
    """Integrate ``scenario`` with classical fixed-step RK4 (controls evaluated at every stage)."""
    tyre = tyre or TyreParams()
    duration = scenario.duration if duration is None else duration
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if not 0.0 < step <= 0.01:
        raise ValueError(f"integration step must be in (0, 0.01] s, got {step!r}")
    p = scenario.vehicle
    fz = axle_loads(p.mass, p.cg_to_front_axle, p.cg_to_rear_axle)
    n = round(duration / step)
    states = np.empty((n + 1, 4))
    aux = np.empty((n + 1, _AUX))
    x: State = scenario.initial_state
    h = step
    for i in range(n + 1):
        t = i * h
        k1, a1 = _evaluate(t, x, p, tyre, scenario, fz)
        states[i] = x
        aux[i] = a1
        if i == n:
            break
        x2 = (x[0] + 0.5 * h * k1[0], x[1] + 0.5 * h * k1[1], x[2] + 0.5 * h * k1[2], x[3] + 0.5 * h * k1[3])
        k2, _ = _evaluate(t + 0.5 * h, x2, p, tyre, scenario, fz)
        x3 = (x[0] + 0.5 * h * k2[0], x[1] + 0.5 * h * k2[1], x[2] + 0.5 * h * k2[2], x[3] + 0.5 * h * k2[3])
        k3, _ = _evaluate(t + 0.5 * h, x3, p, tyre, scenario, fz)
        x4 = (x[0] + h * k3[0], x[1] + h * k3[1], x[2] + h * k3[2], x[3] + h * k3[3])
        k4, _ = _evaluate(t + h, x4, p, tyre, scenario, fz)
        x = (
            x[0] + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            x[1] + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            x[2] + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            x[3] + h / 6.0 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        )
        if not all(math.isfinite(v) for v in x):
            raise FloatingPointError(f"scenario {scenario.name!r} diverged numerically at t = {t:.3f} s")
    t_arr = np.arange(n + 1, dtype=np.float64) * h
    swa = aux[:, 0].copy()
    return Trajectory(
        vehicle=p,
        tyre=tyre,
        t=t_arr,
        vx=states[:, 0].copy(),
        vy=states[:, 1].copy(),
        yaw_rate=states[:, 2].copy(),
        z=states[:, 3].copy(),
        steering_wheel_angle=swa,
        steering_wheel_rate=np.gradient(swa, h) if n > 0 else np.zeros_like(swa),
        longitudinal_accel=aux[:, 1].copy(),
        lateral_accel=aux[:, 2].copy(),
        alpha_front=aux[:, 3].copy(),
        alpha_rear=aux[:, 4].copy(),
        fy_front=aux[:, 5].copy(),
        fy_rear=aux[:, 6].copy(),
        grip_front=aux[:, 7].copy(),
        grip_rear=aux[:, 8].copy(),
        yaw_moment=aux[:, 9].copy(),
        brake=aux[:, 10].copy(),
        drive_accel=aux[:, 11].copy(),
    )
