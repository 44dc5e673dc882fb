"""The standard and the hard manoeuvres: ISO 7401, ISO 3888-2, ISO 4138 and the drives that
make a real car's yaw lag its steering or its rear let go.

Each builder takes ``(vehicle, duration, rng, car, seed)`` and draws its point of the sweep
from the seed (a stratified level for the axis that matters, the others uniform), so seeds
0..N−1 cover the sweep and the same seed is the same drive.  Speeds m/s, angles rad (δst at the
steering wheel), ISO 8855 signs.

``s-bend``         a fast steering reversal between two curves: 4–8 m/s² (seed mod 5 picks
                   4, 5, 6, 7, 8), reversal in 0.3–0.6 s, 15–45 m/s, either direction first.
``lane-change``    ISO 3888-2 double lane change (obstacle avoidance): lateral offset 3.0–3.5 m and
                   back, peak a_y about 4.3–8 m/s² (seed mod 5), 15–25 m/s, throttle released.
``step-steer``     ISO 7401 step: steering wheel to the angle for 2–7 m/s² at 200–500 °/s,
                   60–120 km/h, held.
``brake-in-turn``  a steady turn (18–28 m/s, 4–6.5 m/s²), brakes applied with the steering held;
                   even seeds brake hard (0.55–0.8 of the friction: the lightened rear lets go),
                   seed + 1 drives the same turn braking gently (0.08–0.18: it stays stable).
``lift-off``       throttle lift in a fast corner (20–30 m/s, 5–8 m/s²): engine braking
                   0.8–2 m/s² on the driven axle, the driver holds the line (near the limit the rear lets go).
``iso4138``        steady-state circular drive, R = 40–100 m, a_y raised in steps of 0.5 m/s²
                   from 1 to 7 m/s², 1.5 s hold each; even seeds left, odd seeds right.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import VehicleParams
from .driver import constant_speed, path_driver, smoothstep, speed_driver, steady_turn, wobble
from .vehicle import CarParams, Road, Scenario, State

__all__ = ["MANOEUVRES"]

_DEG = math.pi / 180.0
LANE_CHANGE_GAIN = 1.5
LANE_CHANGE_LEAD = 0.15  # s


def _level(seed: int, levels: tuple[float, ...]) -> float:
    return levels[seed % len(levels)]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _cos_blend(t: float, t0: float, width: float) -> float:
    """0 → 1 over ``width`` as half a cosine (the shape of a quick hand-over-hand reversal)."""
    if t <= t0:
        return 0.0
    if t >= t0 + width:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * (t - t0) / width))


def _s_bend(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    ay = _level(seed, (4.0, 5.0, 6.0, 7.0, 8.0))
    v = _u(rng, 15.0, 45.0)
    t_rev = _u(rng, 0.3, 0.6)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    swa, _ = steady_turn(p, car, v, ay)
    t_in, t0 = 0.6, 1.0
    t_r = t0 + t_in + 1.4  # reversal starts after 1.4 s in the first curve
    t_out = t_r + t_rev + 1.5
    wob = wobble(rng, 0.3 * _DEG, (0.23, 0.53))

    def steering(t: float, x: State) -> float:
        a = smoothstep(t, t0, t_in) - 2.0 * _cos_blend(t, t_r, t_rev) + smoothstep(t, t_out, t_in)
        return side * swa * a + wob(t)

    return Scenario(
        "s-bend",
        f"S-bend at {v:.1f} m/s, {ay:g} m/s2, reversal in {t_rev:.2f} s",
        duration,
        p,
        (v, 0.0, 0.0, 0.0),
        steering=steering,
        accel=constant_speed(v),
        notes={"speed": v, "lateral_accel": ay, "reversal": t_rev, "reversal_start": t_r},
    )


def _lane_change(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    # the planned a_y sine's amplitude; the car's peak comes out at about 4.3 .. 8 m/s² (the tyres
    # saturate towards the top)
    ay = _level(seed, (3.5, 4.5, 5.5, 7.0, 9.0))
    v = _u(rng, 15.0, 25.0)
    offset = _u(rng, 3.0, 3.5)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    # one full sine of a_y moves the car sideways by a T² / (2π): T from the offset
    period = math.sqrt(2.0 * math.pi * offset / ay)
    gap = _u(rng, 0.3, 0.8)  # straight in the other lane before changing back
    t0 = 1.0
    swa_unit, _ = steady_turn(p, car, v, 1.0)
    wob = wobble(rng, 0.3 * _DEG, (0.31, 0.67))

    def a_ref(t: float) -> float:
        s = t - t0
        if 0.0 < s < period:
            return ay * math.sin(2.0 * math.pi * s / period)
        s -= period + gap
        if 0.0 < s < period:
            return -ay * math.sin(2.0 * math.pi * s / period)
        return 0.0

    # the steady-turn steering angle over a_y, tabulated once (the driver's feel for the car)
    grid = np.linspace(0.0, LANE_CHANGE_GAIN * ay, 41)
    table = np.array([steady_turn(p, car, v, float(a))[0] if a > 0.0 else 0.0 for a in grid])
    grid_l, table_l = grid.tolist(), table.tolist()

    def steering(t: float, x: State) -> float:
        # the driver looks ahead (LEAD) and steers harder than the steady turn (GAIN): the
        # car's yaw and tyre lag smooth a quick sine, so this is what makes its a_y peak at `ay`
        a = LANE_CHANGE_GAIN * a_ref(t + LANE_CHANGE_LEAD)
        if a == 0.0:
            return wob(t)
        swa = float(np.interp(abs(a), grid_l, table_l))
        return side * math.copysign(swa, a) + wob(t)

    hold = constant_speed(v)

    def accel(t: float, x: State) -> float:
        return hold(t, x) if t < t0 else min(hold(t, x), -0.3)  # throttle released at the entry

    return Scenario(
        "lane-change",
        f"ISO 3888-2 double lane change at {v:.1f} m/s, {offset:.2f} m, peak {ay:g} m/s2",
        duration,
        p,
        (v, 0.0, 0.0, 0.0),
        steering=steering,
        accel=accel,
        notes={"speed": v, "lateral_accel": ay, "offset": offset, "period": period, "unit_swa": swa_unit},
    )


def _step_steer(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    ay = _level(seed, (2.0, 3.0, 4.0, 5.0, 6.0, 7.0))
    v = _u(rng, 60.0, 120.0) / 3.6
    rate = _u(rng, 200.0, 500.0) * _DEG
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    swa, _ = steady_turn(p, car, v, ay)
    t0 = 1.0
    wob = wobble(rng, 0.2 * _DEG, (0.37,))

    def steering(t: float, x: State) -> float:
        return side * min(max(t - t0, 0.0) * rate, swa) + wob(t)

    return Scenario(
        "step-steer",
        f"ISO 7401 step steer at {v * 3.6:.0f} km/h to {ay:g} m/s2, {rate / _DEG:.0f} deg/s",
        duration,
        p,
        (v, 0.0, 0.0, 0.0),
        steering=steering,
        accel=constant_speed(v),
        notes={"speed": v, "lateral_accel": ay, "rate": rate, "step_start": t0},
    )


def _brake_in_turn(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    # seeds 2k and 2k + 1 drive the same turn: hard braking, then gentle braking
    hard = seed % 2 == 0
    turn = np.random.default_rng([seed // 2, 0xB17])
    v = _u(turn, 18.0, 28.0)
    ay = _u(turn, 4.0, 6.5)
    side = 1.0 if turn.uniform() < 0.5 else -1.0
    usage = _u(rng, 0.55, 0.8) if hard else _u(rng, 0.08, 0.18)
    swa, (vx0, vy0, r0, _z) = steady_turn(p, car, v, ay)
    t_brake, v_release = 2.0 + _u(rng, 0.0, 0.1), 3.0
    hold = constant_speed(v)

    def road(t: float, x: State) -> Road:
        k = usage * smoothstep(t, t_brake, 0.15) if x[0] > v_release else 0.0
        return Road(brake=k)

    def accel(t: float, x: State) -> float:
        return hold(t, x) if t < t_brake else 0.0

    return Scenario(
        "brake-in-turn",
        f"{'hard' if hard else 'gentle'} braking ({usage:.2f} of the friction) in a {ay:.1f} m/s2 turn at {v:.1f} m/s",
        duration,
        p,
        (vx0, side * vy0, side * r0, 0.0),
        steering=lambda t, x: side * swa,
        accel=accel,
        road=road,
        notes={"speed": v, "lateral_accel": ay, "brake": usage, "brake_start": t_brake, "hard": float(hard)},
    )


def _lift_off(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    v = _u(rng, 20.0, 30.0)
    ay = _level(seed, (5.0, 6.0, 7.0, 8.0))
    drag = _u(rng, 0.8, 2.0)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    swa, (vx0, vy0, r0, _z) = steady_turn(p, car, v, ay)
    t_lift = 2.5 + _u(rng, 0.0, 0.1)
    hold = constant_speed(v)

    def accel(t: float, x: State) -> float:
        # engine braking on the driven axle: released within 0.1 s, as a foot comes off
        w = smoothstep(t, t_lift, 0.1)
        return (1.0 - w) * hold(t, x) - w * drag

    # the driver holds the line (a held steering wheel would tuck the slowing car in to the limit
    # by itself): the corner's steady steering plus PI on the yaw-rate error to v κ
    kappa = side * ay / (v * v)

    def steering(t: float, x: State) -> float:
        vx, _vy, r, z = x
        return side * swa + 1.0 * (vx * kappa - r) + 1.0 * z

    def rate(t: float, x: State) -> float:
        return x[0] * kappa - x[2]

    return Scenario(
        "lift-off",
        f"throttle lift ({drag:.1f} m/s2 engine braking) in a {ay:g} m/s2 corner at {v:.1f} m/s",
        duration,
        p,
        (vx0, side * vy0, side * r0, 0.0),
        steering=steering,
        driver_rate=rate,
        accel=accel,
        notes={"speed": v, "lateral_accel": ay, "engine_braking": drag, "lift": t_lift},
    )


def _iso4138(p: VehicleParams, duration: float, rng: np.random.Generator, car: CarParams, seed: int) -> Scenario:
    radius = _u(rng, 40.0, 100.0)
    side = -1.0 if seed % 2 else 1.0
    steps = [1.0 + 0.5 * k for k in range(13)]  # a_y 1.0 .. 7.0 m/s² in steps of 0.5
    hold_s, ramp = 1.5, 0.6
    t_in = 1.0
    v_steps = [math.sqrt(a * radius) for a in steps]

    def profile(t: float) -> tuple[float, float]:
        s = t - t_in
        k = min(max(int(s // (hold_s + ramp)), 0), len(steps) - 1)
        base = v_steps[k]
        if s < 0.0 or k == len(steps) - 1:
            return base, 0.0
        within = s - k * (hold_s + ramp)
        if within < hold_s:
            return base, 0.0
        dv = v_steps[k + 1] - base
        return base + dv * (within - hold_s) / ramp, dv / ramp

    steer, rate = path_driver(p, lambda t: side * smoothstep(t, 0.0, t_in) / radius, kp=1.0, ki=1.0)
    wob = wobble(rng, 0.2 * _DEG, (0.19, 0.41))
    return Scenario(
        "iso4138",
        f"ISO 4138 circle R = {radius:.0f} m, a_y 1..7 m/s2 in 0.5 steps, " + ("left" if side > 0 else "right"),
        duration,
        p,
        (v_steps[0], 0.0, 0.0, 0.0),
        steering=lambda t, x: steer(t, x) + wob(t),
        accel=speed_driver(profile),
        driver_rate=rate,
        notes={"radius": radius, "side": side},
    )


# name -> (builder, default duration s, stable: True / False / None = the sweep point decides)
MANOEUVRES = {
    "s-bend": (_s_bend, 7.5, True),
    "lane-change": (_lane_change, 7.0, True),
    "step-steer": (_step_steer, 5.0, True),
    "brake-in-turn": (_brake_in_turn, 6.0, None),
    "lift-off": (_lift_off, 6.0, None),
    "iso4138": (_iso4138, 1.0 + 13 * 2.1, True),
}
