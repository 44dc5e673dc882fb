"""The real car's extras against closed forms, and the manoeuvres: they run, they are what
their standard says, and their truth is consistent with the motion."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cvsi_can.config import load_config
from cvsi_can.params import VehicleParams
from cvsi_can.sim import CarParams, Road, Scenario, build_scenario, compute_truth, simulate
from cvsi_can.sim.fmvss import DISPLACEMENT_MIN, fmvss126, lateral_displacement
from cvsi_can.sim.sensors import delayed, lowpass2
from cvsi_can.sim.tyres import GRAVITY, axle_loads
from cvsi_can.sim.vehicle import Trajectory

P = VehicleParams()
CFG = load_config(None, "default")
RIGID = CarParams(relaxation_length=0.0, steering_compliance=0.0, steering_lag=0.0, cg_height=0.0)


# --------------------------------------------------------------------------- the car's extras


def _pinned(p: VehicleParams) -> VehicleParams:
    # a body so heavy that v_y and ψ̇ do not move in 0.2 s: the front slip is the steering alone
    return dataclasses.replace(p, mass=1e9, yaw_inertia=1e9)


@pytest.mark.parametrize(("v", "sigma", "share"), [(10.0, 0.5, 0.0), (30.0, 0.8, 0.0), (20.0, 0.5, 0.15)])
def test_relaxation_is_a_first_order_lag_of_sigma_over_v(v: float, sigma: float, share: float) -> None:
    p = _pinned(P)
    swa = math.radians(2.0)  # small: the tyre is linear
    car = dataclasses.replace(RIGID, relaxation_length=sigma, steering_compliance=share)
    sc = Scenario("step", "", 1.0, p, (v, 0.0, 0.0, 0.0), steering=lambda t, x: swa if t > 0.0005 else 0.0)
    traj = simulate(sc, car=car)
    # the compliance (k_c c_tyre = share / (1 − share)) speeds the tyre up: τ = σ (1 − share) / v,
    # and its steady force is the profile's effective c'F times the road-wheel angle
    tau = sigma * (1.0 - share) / v
    f_ss = P.front_cornering_stiffness * swa / P.steering_ratio
    for t in (0.5 * tau, tau, 2.0 * tau, 4.0 * tau):
        i = round(t / traj.dt)
        expected = f_ss * (1.0 - math.exp(-(traj.t[i] - 0.001) / tau))
        assert traj.fy_front[i] == pytest.approx(expected, rel=0.03, abs=2e-3 * f_ss)
    assert traj.fy_front[-1] == pytest.approx(f_ss, rel=1e-3)


def test_without_relaxation_the_force_is_instant() -> None:
    p = _pinned(P)
    swa = math.radians(2.0)
    sc = Scenario("step", "", 0.05, p, (20.0, 0.0, 0.0, 0.0), steering=lambda t, x: swa)
    traj = simulate(sc, car=RIGID)
    assert traj.fy_front[0] == pytest.approx(P.front_cornering_stiffness * swa / P.steering_ratio, rel=1e-6)


def test_braking_moves_m_ax_h_over_l_from_the_rear_to_the_front() -> None:
    car = CarParams(relaxation_length=0.5, steering_compliance=0.15, steering_lag=0.02, cg_height=0.6)
    sc = Scenario(
        "brake", "", 3.0, P, (40.0, 0.0, 0.0, 0.0), steering=lambda t, x: 0.0, road=lambda t, x: Road(brake=0.5)
    )
    traj = simulate(sc, car=car)
    fz0f, fz0r = axle_loads(P.mass, P.cg_to_front_axle, P.cg_to_rear_axle)
    late = traj.t > 2.5  # the body has pitched (τ_p = 0.12 s: e^-20 of the step is left)
    ax = traj.longitudinal_accel[late]
    # every wheel brakes at half its friction, whatever its load: a_x = −0.5 µ g
    assert ax == pytest.approx(-0.5 * GRAVITY, rel=1e-6)
    dfz = -P.mass * ax * car.cg_height / P.wheelbase
    assert traj.fz_front[late] == pytest.approx(fz0f + dfz, rel=1e-6)
    assert traj.fz_rear[late] == pytest.approx(fz0r - dfz, rel=1e-6)
    # 1720 kg, 4.9 m/s², 0.6 m over 2.73 m: 1853 N
    assert float(dfz[0]) == pytest.approx(1720 * 0.5 * 9.80665 * 0.6 / 2.73, rel=1e-9)
    # the rear's stiffness follows its load (c ∝ F_z^0.8)
    assert traj.stiffness_rear[late][0] == pytest.approx(
        P.rear_cornering_stiffness * ((fz0r - float(dfz[0])) / fz0r) ** 0.8, rel=1e-6
    )


def test_the_real_car_keeps_the_profiles_characteristic_velocity() -> None:
    # compliance in series with a stiffer tyre: the steady state is still Eq. 9 with vch = 25.0 m/s
    v, swa = 20.0, math.radians(1.0)
    sc = Scenario("ss", "", 6.0, P, (v, 0.0, 0.0, 0.0), steering=lambda t, x: swa)
    traj = simulate(sc, car=CarParams())
    expected = swa * (v / (P.steering_ratio * P.wheelbase)) / (1 + v * v / 624.96)
    assert traj.yaw_rate[-1] == pytest.approx(expected, rel=2e-3)


def test_the_real_car_lags_the_linear_one() -> None:
    # the same small step (after t = 0, so nothing starts settled): the steering column and rack
    # (τ_s = 40 ms) and the tyres' relaxation (σ/v = 20 ms) delay the yaw response; the rear
    # tyre's own lag speeds it up a little (less yaw damping), the compliance speeds the front
    v, swa = 25.0, math.radians(0.5)
    sc = Scenario("ss", "", 1.0, P, (v, 0.0, 0.0, 0.0), steering=lambda t, x: swa if t > 0.0005 else 0.0)
    real, ideal = simulate(sc, car=CarParams()), simulate(sc, car=CarParams.ideal())

    def t_half(traj: Trajectory) -> float:
        return float(traj.t[np.argmax(traj.yaw_rate >= 0.5 * traj.yaw_rate[-1])])

    lag = t_half(real) - t_half(ideal)
    assert 0.03 < lag < 0.07
    # the same steady state (to the drag: the compliance turns the front force a little less)
    assert real.yaw_rate[-1] == pytest.approx(ideal.yaw_rate[-1], rel=5e-3)


def test_sensor_low_pass_delays_a_ramp_by_its_group_delay() -> None:
    dt, fc = 0.001, 15.0
    t = np.arange(0.0, 1.0, dt)
    y = lowpass2(t, fc, dt)
    # a 2nd-order Butterworth follows a ramp with the lag 2ζ/ω_n = √2 / (2π f_c)
    assert float(t[-1] - y[-1]) == pytest.approx(math.sqrt(2.0) / (2.0 * math.pi * fc), rel=0.01)
    assert np.array_equal(delayed(t, 0.020, dt)[20:], t[:-20])
    assert np.all(delayed(t, 0.020, dt)[:20] == t[0])


# --------------------------------------------------------------------------- FMVSS 126


def _synthetic(t: np.ndarray, yaw: np.ndarray, swa: np.ndarray, vy: np.ndarray | None = None) -> Trajectory:
    z = np.zeros_like(t)
    fields: dict[str, object] = {f.name: z for f in dataclasses.fields(Trajectory)}
    fields.update(
        vehicle=P,
        tyre=None,
        car=CarParams(),
        t=t,
        vx=np.full_like(t, 22.2),
        vy=z if vy is None else vy,
        yaw_rate=yaw,
        steering_wheel_angle=swa,
    )
    return Trajectory(**fields)  # type: ignore[arg-type]


def _sine_dwell_case(yaw_at_1s: float, yaw_at_175: float) -> Trajectory:
    # steer +, reverse at 1.5 s, completion at 2.5 s; yaw peaks at −0.5 rad/s at 2.2 s, then
    # linear through the given values at COS + 1.0 and COS + 1.75 s
    t = np.arange(0.0, 5.0, 0.001)
    swa = np.where(t < 1.0, 0.0, np.where(t < 1.5, 1.0, np.where(t < 2.5, -1.0, 0.0)))
    yaw = np.interp(t, [0.0, 1.0, 1.4, 2.2, 3.5, 4.25, 5.0], [0, 0, 0.3, -0.5, yaw_at_1s, yaw_at_175, 0.0])
    return _synthetic(t, yaw, swa)


def test_fmvss_yaw_ratios_by_hand() -> None:
    ok = fmvss126(_sine_dwell_case(-0.15, -0.05), 1.0, 2.5, factor=3.0)
    assert ok.peak_yaw_rate == pytest.approx(-0.5, abs=1e-9)
    assert ok.ratio_1s == pytest.approx(0.30, abs=1e-6) and ok.ratio_175 == pytest.approx(0.10, abs=1e-6)
    assert ok.stable and ok.passed and not ok.displacement_applies
    late = fmvss126(_sine_dwell_case(-0.2, -0.05), 1.0, 2.5, factor=3.0)  # 40 % at 1.0 s
    assert late.ratio_1s == pytest.approx(0.40, abs=1e-6) and not late.passed
    slow = fmvss126(_sine_dwell_case(-0.15, -0.125), 1.0, 2.5, factor=3.0)  # 25 % at 1.75 s
    assert slow.ratio_175 == pytest.approx(0.25, abs=1e-6) and not slow.passed


def test_fmvss_lateral_displacement_by_hand() -> None:
    # 1.6 m/s sideways, (almost) no yaw: Y(BOS + 1.07 s) = 1.712 m, below the 1.83 m the standard asks
    t = np.arange(0.0, 5.0, 0.001)
    swa = np.where(t < 1.0, 0.0, np.where(t < 1.5, 1.0, np.where(t < 2.5, -1.0, 0.0)))
    yaw = 1e-4 * np.interp(t, [0.0, 1.0, 1.4, 2.2, 3.5, 5.0], [0, 0, 0.3, -0.5, 0.0, 0.0])
    weak = _synthetic(t, yaw, swa, vy=np.where(t >= 1.0, 1.6, 0.0))
    assert lateral_displacement(weak, 1.0)[round(2.07 / 0.001)] == pytest.approx(1.6 * 1.07, abs=2e-3)
    r = fmvss126(weak, 1.0, 2.5, factor=5.0)
    assert r.stable and r.displacement_applies and r.displacement < DISPLACEMENT_MIN and not r.passed
    assert fmvss126(weak, 1.0, 2.5, factor=4.5).passed  # below 5 A the criterion does not apply
    strong = fmvss126(_synthetic(t, yaw, swa, vy=np.where(t >= 1.0, 2.0, 0.0)), 1.0, 2.5, factor=5.0)
    assert strong.displacement == pytest.approx(2.14, abs=3e-3) and strong.passed


def test_sine_dwell_sweep_passes_small_amplitudes_and_fails_the_largest() -> None:
    def run(seed: int) -> tuple[float, bool]:
        sc = build_scenario("sine-dwell", P, seed=seed)
        r = fmvss126(simulate(sc), sc.notes["start"], sc.notes["end"], factor=sc.notes["factor"])
        return sc.notes["factor"], r.passed

    assert run(1) == (1.5, True)  # 1.5 A: a gentle manoeuvre
    assert run(0) == (6.5, False)  # 6.5 A: this car without ESC spins
    assert run(11)[0] == 6.5  # seed 11: the same amplitude, to the right first
    assert build_scenario("sine-dwell", P, seed=11).notes["amplitude"] < 0.0


# --------------------------------------------------------------------------- manoeuvres


@pytest.mark.parametrize("seed", range(5))
def test_s_bend_reaches_its_level_and_stays_stable(seed: int) -> None:
    sc = build_scenario("s-bend", P, seed=seed)
    assert sc.notes["lateral_accel"] == 4.0 + seed
    assert 15.0 <= sc.notes["speed"] <= 45.0 and 0.3 <= sc.notes["reversal"] <= 0.6
    traj = simulate(sc)
    # the first curve is held at the level (the reversal itself overshoots it)
    held = float(np.abs(traj.lateral_accel[round((sc.notes["reversal_start"] - 0.05) / traj.dt)]))
    assert held == pytest.approx(sc.notes["lateral_accel"], rel=0.1)
    truth = compute_truth(traj, CFG.classifier, 100.0)
    assert not truth.unstable.any() and not truth.diverging.any()
    # the steering really reverses: both signs held at the level's angle
    swa = traj.steering_wheel_angle
    assert swa.max() > 0.5 * abs(swa).max() and swa.min() < -0.5 * abs(swa).max()


def test_lane_change_goes_over_and_back() -> None:
    sc = build_scenario("lane-change", P, seed=4)  # the top level
    traj = simulate(sc)
    y = lateral_displacement(traj, 1.0)
    assert np.max(np.abs(y)) > sc.notes["offset"]
    assert abs(y[-1]) < 0.5 * sc.notes["offset"]
    assert float(np.max(np.abs(traj.lateral_accel))) > 7.5
    assert not compute_truth(traj, CFG.classifier, 100.0).unstable.any()


def test_step_steer_is_iso_7401() -> None:
    for seed in range(3):
        sc = build_scenario("step-steer", P, seed=seed)
        traj = simulate(sc)
        rate = np.abs(traj.steering_wheel_rate[(traj.t > 1.01) & (np.abs(traj.steering_wheel_rate) > 1.0)])
        assert 200.0 <= math.degrees(float(np.median(rate))) <= 500.0
        assert abs(traj.lateral_accel[-1]) == pytest.approx(sc.notes["lateral_accel"], rel=0.1)
        assert 60.0 / 3.6 <= sc.notes["speed"] <= 120.0 / 3.6


@pytest.mark.parametrize("pair", range(3))
def test_brake_in_turn_hard_spins_gentle_holds_in_the_same_turn(pair: int) -> None:
    hard = build_scenario("brake-in-turn", P, seed=2 * pair)
    gentle = build_scenario("brake-in-turn", P, seed=2 * pair + 1)
    assert hard.notes["speed"] == gentle.notes["speed"] and hard.notes["lateral_accel"] == gentle.notes["lateral_accel"]
    assert hard.notes["brake"] > 0.5 > 0.2 > gentle.notes["brake"]
    th = compute_truth(simulate(hard), CFG.classifier, 100.0)
    tg = compute_truth(simulate(gentle), CFG.classifier, 100.0)
    assert th.diverging.any() and np.max(np.abs(th.beta)) > math.radians(10.0)
    onset = float(th.time[np.flatnonzero(th.diverging)[0]])
    assert onset > hard.notes["brake_start"]  # the turn itself was stable
    assert not tg.diverging.any() and not tg.unstable.any()


def test_lift_off_spins_only_near_the_limit() -> None:
    outcomes: dict[float, list[bool]] = {}
    for seed in range(8):
        sc = build_scenario("lift-off", P, seed=seed)
        truth = compute_truth(simulate(sc), CFG.classifier, 100.0)
        outcomes.setdefault(sc.notes["lateral_accel"], []).append(bool(truth.diverging.any()))
        before = truth.time < sc.notes["lift"]
        assert not truth.diverging[before].any()  # the corner itself is held
    assert not any(outcomes[5.0]) and any(outcomes[8.0])


@pytest.mark.parametrize("seed", [0, 1])
def test_iso4138_steps_a_y_by_half_a_metre_per_second_squared(seed: int) -> None:
    sc = build_scenario("iso4138", P, seed=seed)
    traj = simulate(sc)
    truth = compute_truth(traj, CFG.classifier, 100.0)
    side = 1.0 if seed % 2 == 0 else -1.0
    assert sc.notes["side"] == side
    # at the end of each hold: steps of at most 0.5 m/s² (the speed controller droops a little
    # at the top, where the tyres' drag is largest), from 1 m/s² to past 6.5 m/s², on the radius
    holds = [1.0 + 1.5 + k * 2.1 for k in range(13)]
    idx = [round(t / traj.dt) for t in holds]
    ay = np.array([side * float(traj.lateral_accel[i]) for i in idx])
    assert ay[0] == pytest.approx(1.0, rel=0.05) and ay[-1] > 6.5
    assert np.all(np.diff(ay) > 0.3) and np.all(np.diff(ay) <= 0.55)  # 0.5 and the driver's wobble
    radius = np.array([traj.vx[i] / abs(traj.yaw_rate[i]) for i in idx])
    assert radius == pytest.approx(sc.notes["radius"], rel=0.03)
    assert not truth.unstable.any()
    cornering = np.abs(truth.steering_wheel_angle) >= CFG.classifier.steering_wheel_angle_limit
    assert (truth.quasi_steady & cornering).sum() > 0.5 * cornering.sum()


def test_classic_scenarios_sweep_on_seeds_after_0() -> None:
    nominal = build_scenario("slalom", P, seed=0).notes
    assert nominal["amplitude"] == pytest.approx(math.radians(60.0)) and nominal["frequency"] == 0.5
    swept = [build_scenario("slalom", P, seed=k).notes for k in range(1, 8)]
    amps = [math.degrees(n["amplitude"]) for n in swept]
    assert all(40.0 <= a <= 80.0 for a in amps) and len(set(amps)) == len(amps)
    assert all(12.0 <= n["speed"] <= 18.0 and 0.4 <= n["frequency"] <= 0.6 for n in swept)
    # every swept µ-split still yaws the car on its own, every swept break-away still lets go
    for k in (1, 2, 3):
        for name in ("mu-split", "breakaway"):
            assert compute_truth(simulate(build_scenario(name, P, seed=k)), CFG.classifier, 100.0).diverging.any()
