"""The drives of ``cvsi-can simulate --scenario NAME`` (pure builders of :class:`Scenario`).

Every builder takes the vehicle, the duration and a seeded ``numpy.random.Generator``
(used for the driver's small irregularities, so ``--seed`` makes a drive reproducible) and
returns a :class:`~cvsi_can.sim.vehicle.Scenario`.  Speeds in m/s, angles in rad
(δst = steering *wheel* angle), ISO 8855 signs (left turn positive).

``straight``           22 m/s, the driver's small lane-keeping corrections (±1.5°).
``circle``             ISO 4138 constant radius (40 m) after a 2 s straight approach, speed
                       rising slowly 5 → 17 m/s.
``ramp-steer``         20 m/s, steering wheel ramped at 10°/s from straight to the limit.
``slalom``             the paper's experiment: 0.5 Hz, 60° steering wheel, 15 m/s.
``sine-dwell``         FMVSS 126: 0.7 Hz sine, 500 ms dwell at the second peak, 80 km/h,
                       amplitude 6.5 × the angle giving 0.3 g (linear model), ≤ 270°.
``mu-split``           straight braking from 25 m/s, left wheels µ = 1.0, right µ = 0.2,
                       brakes at half the friction of each wheel,
                       steering wheel held at 0: the brake-force difference yaws the car.
``breakaway``          µ = 0.5 curve (R = 100 m, 18 m/s); the rear wheels cross a 0.6 s
                       ice patch (µ 0.15), the rear slides, the driver counter-steers after
                       0.2 s and catches it; grip returns and the car is understeering again.
``oversteer-vehicle``  the car with cR lowered until cR lR < c'F lF and its critical speed is
                       20.0 m/s (cR = 33 kN/rad for Table 1),
                       constant 6° steering wheel, speed rising 14 → 26 m/s.

Seed 0 drives the values above; every other seed a point of the scenario's sweep (straight:
15–35 m/s; circle: R 30–60 m; ramp-steer: 15–22 m/s, 5–15 °/s; slalom: 12–18 m/s, 40–80°,
0.4–0.6 Hz; mu-split: 20–30 m/s, low µ 0.1–0.3, brakes at 0.35–0.6; breakaway: µ 0.4–0.6,
ice µ 0.1–0.2 for 0.45–0.8 s, 16–20 m/s; oversteer-vehicle: 4–8° of steering; sine-dwell:
FMVSS 126's amplitudes, see below).  The manoeuvres of :mod:`.manoeuvres` sweep likewise.

Without ESC, the Table 1 car *spins* in the FMVSS 126 sine with dwell (its rear saturates in
the fast reversal): ``sine-dwell`` is therefore scored as a drive with true instability.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import model
from ..params import VehicleParams
from .driver import (
    constant_speed,
    feedforward,
    path_driver,
    ramp_speed,
    smoothstep,
    speed_driver,
    steady_start,
    wobble,
)
from .manoeuvres import MANOEUVRES
from .tyres import axle_loads
from .vehicle import CarParams, Road, Scenario, State

__all__ = ["SCENARIOS", "UNSTABLE_SCENARIOS", "ScenarioSpec", "build_scenario", "scenario_names"]

_DEG = math.pi / 180.0
CRITICAL_SPEED = 20.0  # m/s, of the oversteer-vehicle scenario's car
SINE_DWELL_FACTORS = (6.5, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0)  # × A, seed order


def _sweep(seed: int) -> Callable[[float, float, float], float]:
    """The sweep of a classic scenario: seed 0 drives its nominal values, every other seed a
    point drawn uniformly within (lo, hi) — from a generator of its own, so that the driver's
    irregularities of a seed do not depend on the sweep."""
    rng = np.random.default_rng([seed, 0x5EE9])

    def pick(nominal: float, lo: float, hi: float) -> float:
        return nominal if seed == 0 else float(rng.uniform(lo, hi))

    return pick


# --------------------------------------------------------------------------- builders


def _straight(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    v0 = _sweep(seed)(22.0, 15.0, 35.0)
    wob = wobble(rng, 1.5 * _DEG, (0.13, 0.31, 0.57))

    w = 2.0 * math.pi * 0.05
    accel = speed_driver(lambda t: (v0 + 0.3 / w * (1.0 - math.cos(w * t)), 0.3 * math.sin(w * t)))
    return Scenario(
        "straight",
        "straight run at 22 m/s with small lane-keeping corrections",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=lambda t, x: wob(t),
        accel=accel,
        notes={"speed": v0},
    )


def _circle(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    # driven onto the circle from a 2 s straight approach (as on a test track), then the
    # speed rises slowly while the driver holds the radius
    radius, v0, v1, t_in, t_up = _sweep(seed)(40.0, 30.0, 60.0), 5.0, 17.0, 2.0, 3.5
    a = (v1 - v0) / max(duration - t_up, 1.0)
    wob = wobble(rng, 0.5 * _DEG, (0.21, 0.43))
    steer, rate = path_driver(p, lambda t: smoothstep(t, t_in, 1.0) / radius, kp=1.0, ki=1.0)
    accel = ramp_speed(v0, v1, t_up, a)
    return Scenario(
        "circle",
        f"ISO 4138 constant radius {radius:g} m, {v0:g} -> {v1:g} m/s",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=lambda t, x: steer(t, x) + wob(t),
        accel=accel,
        driver_rate=rate,
        notes={"radius": radius},
    )


def _ramp_steer(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    pick = _sweep(seed)
    v0, t0, rate_ = pick(20.0, 15.0, 22.0), 1.0, pick(10.0, 5.0, 15.0) * _DEG
    limit = 150.0 * _DEG
    wob = wobble(rng, 0.3 * _DEG, (0.37, 0.71))

    def steering(t: float, x: State) -> float:
        return min(max(t - t0, 0.0) * rate_, limit) + wob(t)

    return Scenario(
        "ramp-steer",
        "20 m/s, steering wheel ramped at 10 deg/s",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=steering,
        accel=constant_speed(v0),
        notes={"speed": v0, "ramp_start": t0},
    )


def _slalom(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    pick = _sweep(seed)
    v0, t0, amp, freq = pick(15.0, 12.0, 18.0), 1.0, pick(60.0, 40.0, 80.0) * _DEG, pick(0.5, 0.4, 0.6)
    wob = wobble(rng, 0.5 * _DEG, (0.17, 1.3))

    def steering(t: float, x: State) -> float:
        return (amp * math.sin(2.0 * math.pi * freq * (t - t0)) if t > t0 else 0.0) + wob(t)

    return Scenario(
        "slalom",
        "paper slalom: 0.5 Hz, 60 deg steering wheel, 15 m/s",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=steering,
        accel=constant_speed(v0),
        notes={"speed": v0, "amplitude": amp, "frequency": freq},
    )


def _sine_dwell(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    # FMVSS 126's sweep: amplitudes 1.5 A .. 6.5 A in steps of 0.5 A (A: the angle giving 0.3 g),
    # capped at 270°, both initial directions.  Seed 0 is the standard's hardest run (6.5 A, left).
    v0, t0, freq, dwell = 80.0 / 3.6, 1.0, 0.7, 0.5
    swa_03g = 0.3 * 9.80665 / model.lateral_accel_gain(p, v0)
    factor = SINE_DWELL_FACTORS[seed % len(SINE_DWELL_FACTORS)]
    direction = -1.0 if (seed // len(SINE_DWELL_FACTORS)) % 2 else 1.0
    amp = direction * min(factor * swa_03g, 270.0 * _DEG)
    w = 2.0 * math.pi * freq
    t_peak2 = t0 + 0.75 / freq  # second (negative) peak
    t_end = t_peak2 + dwell + 0.25 / freq
    jitter = float(rng.uniform(-0.005, 0.005))  # the steering robot starts within ±5 ms

    def steering(t: float, x: State) -> float:
        s = t - jitter
        if s <= t0 or s >= t_end:
            return 0.0
        if s < t_peak2:
            return amp * math.sin(w * (s - t0))
        if s < t_peak2 + dwell:
            return -amp
        return amp * math.sin(w * (s - t0 - dwell))

    hold = constant_speed(v0)

    def accel(t: float, x: State) -> float:
        # FMVSS 126: the throttle is released as the steering starts (coasting)
        return hold(t, x) if t < t0 + jitter else min(hold(t, x), -0.2)

    return Scenario(
        "sine-dwell",
        f"FMVSS 126 sine with dwell, 80 km/h, amplitude {amp / _DEG:.0f} deg ({factor:g} A)",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=steering,
        accel=accel,
        notes={
            "speed": v0,
            "amplitude": amp,
            "factor": factor,
            "start": t0 + jitter,
            "end": t_end + jitter,
            "fmvss126": 1.0,
        },
    )


def _mu_split(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    pick = _sweep(seed)
    v0, t0, usage, mu_hi, v_release = pick(25.0, 20.0, 30.0), 1.0, pick(0.5, 0.35, 0.6), 1.0, 3.0
    mu_lo = pick(0.2, 0.1, 0.3)
    t_brake = t0 + float(rng.uniform(0.0, 0.05))

    def road(t: float, x: State) -> Road:
        k = usage * smoothstep(t, t_brake, 0.2) if x[0] > v_release else 0.0
        return Road(mu_hi, mu_lo, mu_hi, mu_lo, brake=k)

    return Scenario(
        "mu-split",
        "straight braking on split friction (left 1.0, right 0.2), no steering",
        duration,
        p,
        (v0, 0.0, 0.0, 0.0),
        steering=lambda t, x: 0.0,
        road=road,
        notes={"speed": v0, "brake_start": t_brake},
    )


def _breakaway(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    pick = _sweep(seed)
    radius, v0, mu, mu_ice = 100.0, pick(18.0, 16.0, 20.0), pick(0.5, 0.4, 0.6), pick(0.15, 0.1, 0.2)
    t_ice = 3.0 + float(rng.uniform(0.0, 0.1))
    t_grip = t_ice + pick(0.6, 0.45, 0.8)  # an ice patch under the rear wheels
    reaction, yaw_gain, slip_gain = 0.2, 3.0, 8.0
    steer, rate = path_driver(p, lambda t: 1.0 / radius, kp=0.5, ki=0.5)
    limit = 400.0 * _DEG

    def road(t: float, x: State) -> Road:
        drop = smoothstep(t, t_ice, 0.2) - smoothstep(t, t_grip, 0.3)
        return Road.axles(mu, mu + (mu_ice - mu) * drop)

    def steering(t: float, x: State) -> float:
        vx, vy, r, _z = x
        # after a reaction time the driver counter-steers against the yaw-rate excess and the slip
        w = smoothstep(t, t_ice + reaction, 0.15)
        counter = w * (yaw_gain * (vx / radius - r) + slip_gain * math.atan2(vy, vx))
        return max(-limit, min(limit, steer(t, x) + counter))

    swa0 = feedforward(p, v0, 1.0 / radius)
    return Scenario(
        "breakaway",
        "µ 0.5 curve, rear wheels on ice (µ 0.15) for 0.6 s, driver counter-steers",
        duration,
        p,
        steady_start(p, v0, swa0),
        steering=steering,
        accel=constant_speed(v0),
        road=road,
        driver_rate=rate,
        notes={"ice": t_ice, "grip": t_grip, "speed": v0},
    )


def _oversteer_vehicle(
    p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int
) -> Scenario:
    # e.g. a heavy load over the rear axle: the rear tyres' effective stiffness falls until
    # Eq. 11 gives vch² = −v_c² (solved for cR); 33 kN/rad for the Table 1 car
    # The speed ramp's acceleration moves load to the rear (ΔF_z = m a h / l), which stiffens the
    # rear tyres and softens the front: cR is solved for the car *as it accelerates*, so the
    # critical speed the car passes is v_c (its static-load Eq. 11 gives a little less).
    v_c = CRITICAL_SPEED
    v0, v1, swa = 14.0, 26.0, _sweep(seed)(6.0, 4.0, 8.0) * _DEG
    a = (v1 - v0) / max(duration - 1.0, 1.0)
    lf, lr, m = p.cg_to_front_axle, p.cg_to_rear_axle, p.mass
    fzf, fzr = axle_loads(m, lf, lr)
    dfz = m * a * car.cg_height / p.wheelbase
    kc = car.compliance(p)
    cf_tyre = car.front_tyre_stiffness(p) * ((fzf - dfz) / fzf) ** car.load_sensitivity
    cf_acc = 1.0 / (1.0 / cf_tyre + kc)
    cr_acc = v_c * v_c * m * cf_acc * lf / (cf_acc * p.wheelbase**2 + v_c * v_c * m * lr)
    cr = cr_acc / ((fzr + dfz) / fzr) ** car.load_sensitivity
    po = dataclasses.replace(p, rear_cornering_stiffness=cr)
    wob = wobble(rng, 0.2 * _DEG, (0.29, 0.61))

    accel = ramp_speed(v0, v1, 1.0, a)
    vcrit = model.critical_speed(po)
    return Scenario(
        "oversteer-vehicle",
        f"oversteering car (critical speed {v_c:.1f} m/s accelerating), 6 deg, {v0:g} -> {v1:g} m/s",
        duration,
        po,
        steady_start(po, v0, swa),
        steering=lambda t, x: swa + wob(t),
        accel=accel,
        notes={"critical_speed": v_c, "static_critical_speed": vcrit or math.nan, "accel": a},
    )


Builder = Callable[[VehicleParams, float, np.random.Generator, CarParams, int], Scenario]


@dataclass(frozen=True)
class ScenarioSpec:
    name: str
    builder: Builder
    duration: float  # default, s (short: bench --scenario all runs them all in real time)
    stable: bool | None  # True: the car stays stable on every seed (every unstable CVSI is a
    # false alarm); False: it becomes unstable on every seed; None: the sweep point decides


SCENARIOS: dict[str, ScenarioSpec] = {
    s.name: s
    for s in (
        ScenarioSpec("straight", _straight, 8.0, True),
        ScenarioSpec("circle", _circle, 20.0, True),
        ScenarioSpec("ramp-steer", _ramp_steer, 12.0, True),
        ScenarioSpec("slalom", _slalom, 12.0, True),
        ScenarioSpec("sine-dwell", _sine_dwell, 6.0, None),
        ScenarioSpec("mu-split", _mu_split, 3.5, False),
        ScenarioSpec("breakaway", _breakaway, 8.0, False),
        ScenarioSpec("oversteer-vehicle", _oversteer_vehicle, 10.0, False),
        *(ScenarioSpec(n, b, d, st) for n, (b, d, st) in MANOEUVRES.items()),
    )
}
UNSTABLE_SCENARIOS = frozenset(n for n, s in SCENARIOS.items() if s.stable is False)


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def build_scenario(
    name: str,
    vehicle: VehicleParams,
    *,
    duration: float | None = None,
    seed: int = 0,
    car: CarParams | None = None,
) -> Scenario:
    """The scenario ``name`` for ``vehicle``; ``seed`` fixes the driver's irregularities and,
    for the scenarios with a sweep, the point of the sweep.  ``car`` is what the simulator
    adds to the profile (the oversteering car is tuned with it)."""
    spec = SCENARIOS.get(name)
    if spec is None:
        raise KeyError(f"unknown scenario {name!r}; expected one of {', '.join(SCENARIOS)}")
    d = spec.duration if duration is None else duration
    if not (d > 0.0 and math.isfinite(d)):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    rng = np.random.default_rng([seed, 0x5C1])
    return spec.builder(vehicle, d, rng, CarParams() if car is None else car, seed)
