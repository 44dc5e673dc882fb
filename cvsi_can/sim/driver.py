"""Driver models shared by the scenarios: speed controller, path follower, irregular corrections.

Pure functions of (t, x) built from the vehicle's parameters; x = (v_x, v_y, ψ̇, z).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .. import model
from ..params import VehicleParams
from .tyres import TyreParams, axle_loads, lateral_force, peak_slip_angle
from .vehicle import CarParams, State

__all__ = [
    "constant_speed",
    "feedforward",
    "path_driver",
    "ramp_speed",
    "smoothstep",
    "speed_driver",
    "steady_start",
    "steady_turn",
    "wobble",
]


def smoothstep(t: float, t0: float, width: float) -> float:
    """0 before t0, 1 after t0 + width, C¹ in between (no step in a rate)."""
    if t <= t0:
        return 0.0
    if t >= t0 + width:
        return 1.0
    s = (t - t0) / width
    return s * s * (3.0 - 2.0 * s)


def wobble(rng: np.random.Generator, amplitude: float, freqs: tuple[float, ...]) -> Callable[[float], float]:
    """A driver's irregular small corrections: a few sines with seeded phases."""
    phases = rng.uniform(0.0, 2.0 * math.pi, size=len(freqs))
    weights = rng.uniform(0.6, 1.0, size=len(freqs))
    weights = weights / weights.sum()
    terms = [
        (amplitude * float(w), 2.0 * math.pi * f, float(ph)) for w, f, ph in zip(weights, freqs, phases, strict=True)
    ]

    def f(t: float) -> float:
        return sum(a * math.sin(w * t + ph) for a, w, ph in terms)

    return f


def feedforward(p: VehicleParams, v: float, curvature: float) -> float:
    """Steering wheel angle holding ``curvature`` at speed v in the linear steady state (Eq. 9)."""
    v2 = model.vch2(p)
    q = 0.0 if math.isinf(v2) else v * v / v2
    return p.steering_ratio * p.wheelbase * curvature * (1.0 + q)


def speed_driver(profile: Callable[[float], tuple[float, float]]) -> Callable[[float, State], float]:
    """Drive/engine-brake command tracking a ground-speed profile ``(v_ref, a_ref)(t)``.

    The driver lifts off once the car slides (|β| > 0.25 rad): a spinning car is not powered
    on, and it then slows down by itself.
    """

    def accel(t: float, x: State) -> float:
        vx, vy, _r, _z = x
        v_ref, a_ref = profile(t)
        a = a_ref + 1.5 * (v_ref - math.hypot(vx, vy))
        if abs(math.atan2(vy, max(vx, 0.5))) > 0.25:
            return min(a, -0.5)
        return min(max(a, -4.0), 3.0)

    return accel


def constant_speed(v: float) -> Callable[[float, State], float]:
    return speed_driver(lambda t: (v, 0.0))


def ramp_speed(v0: float, v1: float, t0: float, a: float) -> Callable[[float, State], float]:
    def profile(t: float) -> tuple[float, float]:
        v = v0 + a * max(t - t0, 0.0)
        return (v1, 0.0) if v >= v1 else (v, a if t > t0 else 0.0)

    return speed_driver(profile)


def steady_start(p: VehicleParams, v: float, swa: float) -> State:
    if swa == 0.0:
        return (v, 0.0, 0.0, 0.0)
    vy, r = (float(c) for c in model.steady_state(p, v, swa))
    return (v, vy, r, 0.0)


def path_driver(
    p: VehicleParams, curvature: Callable[[float], float], kp: float, ki: float
) -> tuple[Callable[[float, State], float], Callable[[float, State], float]]:
    """Feed-forward of the linear model plus PI on the yaw-rate error (v κ − ψ̇)."""
    v2 = model.vch2(p)
    inv_vch2 = 0.0 if math.isinf(v2) else 1.0 / v2
    gain = p.steering_ratio * p.wheelbase

    def steering(t: float, x: State) -> float:
        vx, _vy, r, z = x
        k = curvature(t)
        return gain * k * (1.0 + vx * vx * inv_vch2) + kp * (vx * k - r) + ki * z

    def rate(t: float, x: State) -> float:
        vx, _vy, r, _z = x
        return vx * curvature(t) - r

    return steering, rate


def _slip_for_force(force: float, stiffness: float, grip: float, tyre: TyreParams) -> float:
    """The slip angle at which an axle gives ``force`` (bisection below the peak; ±peak if beyond)."""
    peak = peak_slip_angle(stiffness, grip, tyre)
    target = abs(force)
    if target >= grip:
        return math.copysign(peak, force)
    lo, hi = 0.0, peak
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if lateral_force(mid, stiffness, grip, tyre) < target:
            lo = mid
        else:
            hi = mid
    return math.copysign(0.5 * (lo + hi), force)


def steady_turn(
    p: VehicleParams, car: CarParams, v: float, lateral_accel: float, *, mu: float = 1.0, tyre: TyreParams | None = None
) -> tuple[float, State]:
    """Steering wheel angle and state of the *nonlinear* steady turn at ``lateral_accel`` (m/s²).

    Axle forces from the moment balance (F_yF = m a_y l_R / l, F_yR = m a_y l_F / l), slip angles
    from the tyre curve, then the steady kinematics δ = l κ + α_F − α_R (κ = a_y / v²) and the
    compliance on top: what a driver settles on in a long corner, up to the limit (beyond it the
    axle's peak slip: the car cannot hold the turn).
    """
    tyre = tyre or TyreParams()
    lf, lr, wb, m = p.cg_to_front_axle, p.cg_to_rear_axle, p.wheelbase, p.mass
    fzf, fzr = axle_loads(m, lf, lr)
    fyf, fyr = m * lateral_accel * lr / wb, m * lateral_accel * lf / wb
    a_f = _slip_for_force(fyf, car.front_tyre_stiffness(p), mu * fzf, tyre)
    a_r = _slip_for_force(fyr, p.rear_cornering_stiffness, mu * fzr, tyre)
    r = lateral_accel / v
    delta = wb * r / v + a_f - a_r + car.compliance(p) * fyf
    beta = lr * r / v - a_r  # α_R = −(β − l_R ψ̇ / v)
    return p.steering_ratio * delta, (v * math.cos(beta), v * math.sin(beta), r, 0.0)
