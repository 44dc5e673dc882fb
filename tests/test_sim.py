"""Simulator physics: tyres, small-slip limit = linear model (paper Eq. 1), scenarios, truth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cvsi_can import model
from cvsi_can.config import load_config
from cvsi_can.params import VehicleParams
from cvsi_can.sim import (
    SCENARIOS,
    TRUTH_COLUMNS,
    UNSTABLE_SCENARIOS,
    CarParams,
    Road,
    Scenario,
    TyreParams,
    build_scenario,
    compute_truth,
    simulate,
    simulate_drive,
    truth_csv_lines,
)
from cvsi_can.sim.tyres import axle_loads, lateral_force, peak_slip_angle, secant_stiffness

P = VehicleParams()  # paper Table 1
CFG = load_config(None, "default")
TYRE = TyreParams()


# --------------------------------------------------------------------------- tyres


@given(c=st.floats(1e4, 2e5), grip=st.floats(500.0, 2e4), alpha=st.floats(-1.5, 1.5))
@settings(max_examples=60, deadline=None)
def test_tyre_force_is_odd_and_bounded_by_grip(c: float, grip: float, alpha: float) -> None:
    f = lateral_force(alpha, c, grip, TYRE)
    assert abs(f) <= grip * (1 + 1e-12)
    assert lateral_force(-alpha, c, grip, TYRE) == pytest.approx(-f, abs=1e-9)
    assert f * alpha >= 0.0  # the force opposes the slip


@pytest.mark.parametrize("mu", [0.15, 0.5, 1.0])
def test_tyre_slope_at_zero_is_the_cornering_stiffness_whatever_the_friction(mu: float) -> None:
    fz_front, _ = axle_loads(P.mass, P.cg_to_front_axle, P.cg_to_rear_axle)
    c, grip = P.front_cornering_stiffness, mu * fz_front
    h = 1e-7
    slope = (lateral_force(h, c, grip, TYRE) - lateral_force(-h, c, grip, TYRE)) / (2 * h)
    assert slope == pytest.approx(c, rel=1e-6)
    assert secant_stiffness(0.0, c, grip, TYRE) == c
    # the peak is where the force is largest, and it equals the grip
    a_pk = peak_slip_angle(c, grip, TYRE)
    grid = np.linspace(0.0, 3 * a_pk, 3001)
    forces = np.array([lateral_force(a, c, grip, TYRE) for a in grid])
    assert grid[int(np.argmax(forces))] == pytest.approx(a_pk, rel=2e-3)
    assert forces.max() == pytest.approx(grip, rel=1e-9)


def test_tyre_curvature_factor_peak_is_found_numerically() -> None:
    tyre = TyreParams(shape=1.5, curvature=-1.0)
    c, grip = 50000.0, 8000.0
    a_pk = peak_slip_angle(c, grip, tyre)
    eps = 1e-4
    assert lateral_force(a_pk, c, grip, tyre) > lateral_force(a_pk - eps, c, grip, tyre)
    assert lateral_force(a_pk, c, grip, tyre) > lateral_force(a_pk + eps, c, grip, tyre)


def test_axle_loads_sum_to_the_weight_and_split_by_lever_arms() -> None:
    fzf, fzr = axle_loads(P.mass, P.cg_to_front_axle, P.cg_to_rear_axle)
    assert fzf + fzr == pytest.approx(P.mass * 9.80665)
    assert fzf / fzr == pytest.approx(P.cg_to_rear_axle / P.cg_to_front_axle)


def test_bad_tyre_shape_is_rejected() -> None:
    with pytest.raises(ValueError, match="shape"):
        TyreParams(shape=2.5)


# --------------------------------------------------------------------------- small-slip limit


def _step_scenario(p: VehicleParams, v: float, swa: float, duration: float = 3.0) -> Scenario:
    # hold the speed exactly: the drive command cancels the front side force's drag (−F_yF sin δ)
    return Scenario("step", "", duration, p, (v, 0.0, 0.0, 0.0), steering=lambda t, x: swa)


@pytest.mark.parametrize(("v", "cr"), [(10.0, 60000.0), (25.0, 60000.0), (40.0, 60000.0), (15.0, 33000.0)])
def test_small_slip_response_equals_the_linear_model(v: float, cr: float) -> None:
    p = dataclasses.replace(P, rear_cornering_stiffness=cr)
    swa = math.radians(0.5)  # 0.5 deg at the steering wheel: slip angles ~1e-3 rad
    # the paper's world (no tyre lag, rigid steering): the real car's extras are checked below
    traj = simulate(_step_scenario(p, v, swa), car=CarParams.ideal())
    lin = model.step_response(p, v, traj.t, swa)
    r_ss = abs(float(lin["yaw_rate"][-1]))
    assert np.max(np.abs(traj.yaw_rate - lin["yaw_rate"])) < 2e-3 * r_ss
    assert np.max(np.abs(traj.vy - lin["lateral_velocity"])) < 2e-3 * max(abs(float(lin["lateral_velocity"][-1])), 1e-3)
    assert np.max(np.abs(traj.lateral_accel - lin["lateral_accel"])) < 3e-3 * abs(float(lin["lateral_accel"][-1]))


def test_small_slip_steady_state_is_eq9_with_vch_25() -> None:
    # independent numbers: docs/method.md §4, vch = 25.0 m/s for Table 1; Eq. 9 steady yaw gain
    v, swa = 20.0, math.radians(1.0)
    traj = simulate(_step_scenario(P, v, swa, duration=6.0))
    vch2 = 624.96
    expected = swa * (v / (P.steering_ratio * P.wheelbase)) / (1 + v * v / vch2)
    assert traj.yaw_rate[-1] == pytest.approx(expected, rel=2e-3)
    assert traj.lateral_accel[-1] == pytest.approx(v * expected, rel=2e-3)


def test_saturation_limits_the_lateral_acceleration_to_mu_g() -> None:
    mu = 0.5
    sc = Scenario(
        "limit",
        "",
        8.0,
        P,
        (20.0, 0.0, 0.0, 0.0),
        steering=lambda t, x: math.radians(200.0) * min(t / 4.0, 1.0),
        road=lambda t, x: Road.axles(mu, mu),
    )
    traj = simulate(sc)
    assert np.max(np.abs(traj.lateral_accel)) <= mu * 9.80665 * 1.001


def test_simulate_rejects_bad_duration_and_step() -> None:
    sc = _step_scenario(P, 10.0, 0.01)
    with pytest.raises(ValueError, match="duration"):
        simulate(sc, duration=-1.0)
    with pytest.raises(ValueError, match="step"):
        simulate(sc, step=0.1)


# --------------------------------------------------------------------------- scenarios


def test_scenario_names_are_the_issue_list() -> None:
    assert list(SCENARIOS) == [
        "straight",
        "circle",
        "ramp-steer",
        "slalom",
        "sine-dwell",
        "mu-split",
        "breakaway",
        "oversteer-vehicle",
        "s-bend",
        "lane-change",
        "step-steer",
        "brake-in-turn",
        "lift-off",
        "iso4138",
    ]
    with pytest.raises(KeyError, match="expected one of"):
        build_scenario("nope", P)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_each_scenario_is_reproducible_with_its_seed(name: str) -> None:
    a = simulate_drive(CFG, name, duration=2.0, seed=7)
    b = simulate_drive(CFG, name, duration=2.0, seed=7)
    c = simulate_drive(CFG, name, duration=2.0, seed=8)
    assert a.frames == b.frames
    assert truth_csv_lines(a.truth) == truth_csv_lines(b.truth)
    assert a.frames != c.frames


def test_slalom_is_the_papers_excitation() -> None:
    traj = simulate(build_scenario("slalom", P, seed=0))
    late = traj.t > 2.0
    swa = traj.steering_wheel_angle[late]
    assert np.max(swa) == pytest.approx(math.radians(60.0), abs=math.radians(1.5))
    assert np.min(swa) == pytest.approx(-math.radians(60.0), abs=math.radians(1.5))
    assert np.mean(traj.vx[late]) == pytest.approx(15.0, abs=0.2)
    # 0.5 Hz: zero crossings of the steering 1 s apart
    s = np.sign(traj.steering_wheel_angle[late] - np.mean(swa))
    crossings = np.flatnonzero(np.diff(s) != 0)
    gaps = np.diff(traj.t[late][crossings])
    assert np.median(gaps[gaps > 0.5]) == pytest.approx(1.0, abs=0.02)


def test_mu_split_yaws_towards_the_high_friction_side_without_steering() -> None:
    traj = simulate(build_scenario("mu-split", P, seed=0))
    assert np.all(traj.steering_wheel_angle == 0.0)
    assert traj.yaw_rate[-1] > 0.1  # left wheels on µ = 1.0: the car turns left
    assert traj.vx[-1] < traj.vx[0] - 5.0  # it brakes


def test_oversteer_vehicle_passes_its_critical_speed() -> None:
    sc = build_scenario("oversteer-vehicle", P, seed=0)
    # the speed ramp's load transfer stiffens the rear: the static car (Eq. 11) oversteers a
    # little more than the accelerating one, whose critical speed is the scenario's 20 m/s
    static = model.critical_speed(sc.vehicle)
    assert static is not None and 17.0 < static < 20.0
    vcrit = sc.notes["critical_speed"]
    assert vcrit == 20.0
    truth = compute_truth(simulate(sc), CFG.classifier, 100.0)
    onset = int(np.flatnonzero(truth.diverging)[0])
    # saturating tyres only lower the effective critical speed (secant stiffness <= c)
    # (the body pitches onto the ramp's acceleration over τ_p: the onset is within 1 % of v_c)
    assert 14.0 < truth.speed[onset] <= 1.01 * vcrit
    assert np.max(truth.speed) > vcrit


def test_breakaway_is_caught_by_the_driver() -> None:
    truth = compute_truth(simulate(build_scenario("breakaway", P, seed=0)), CFG.classifier, 100.0)
    assert truth.diverging.any()
    assert set(truth.cvsi[truth.time < 3.0].tolist()) == {1}  # understeering curve before the ice
    assert set(truth.cvsi[truth.time > 6.0].tolist()) == {1}  # and again after the catch
    assert np.max(np.abs(truth.beta)) < math.radians(20.0)


# --------------------------------------------------------------------------- truth


@pytest.mark.parametrize("name", [n for n, s in SCENARIOS.items() if s.stable is True])
def test_stable_drives_have_no_unstable_truth(name: str) -> None:
    truth = compute_truth(simulate(build_scenario(name, P, seed=0)), CFG.classifier, 100.0)
    assert not truth.unstable.any()
    assert not truth.diverging.any()


@pytest.mark.parametrize("name", sorted(UNSTABLE_SCENARIOS))
def test_unstable_drives_diverge(name: str) -> None:
    truth = compute_truth(simulate(build_scenario(name, P, seed=0)), CFG.classifier, 100.0)
    assert truth.diverging.any()
    assert truth.unstable.any()


def test_truth_of_a_steady_circle_is_eq12_on_the_true_signals() -> None:
    truth = compute_truth(simulate(build_scenario("circle", P, seed=0)), CFG.classifier, 100.0)
    qs = truth.quasi_steady & (np.abs(truth.steering_wheel_angle) >= CFG.classifier.steering_wheel_angle_limit)
    assert qs.mean() > 0.8
    # secant stiffnesses give the q that a perfect sensor measures with Eq. 12 in the steady state
    assert np.max(np.abs(truth.q[qs] - truth.q_kinematic[qs])) < 0.03
    # and q = v² / vch² with vch = 25 m/s at small slip (docs/method.md §4)
    first = np.flatnonzero(qs)[0]
    assert truth.q[first] == pytest.approx(truth.speed[first] ** 2 / 624.96, rel=0.03)


def test_truth_csv_is_spec_section_7() -> None:
    drive = simulate_drive(CFG, "mu-split", seed=0)
    lines = truth_csv_lines(drive.truth)
    assert lines[0] == "time,cvsi_true,vch2_true,speed,steering_wheel_angle,yaw_rate,lateral_accel,beta"
    assert tuple(lines[0].split(",")) == TRUTH_COLUMNS
    assert len(lines) == 1 + round(drive.duration * CFG.loop.rate) + 1
    rows = [ln.split(",") for ln in lines[1:]]
    assert all(len(r) == len(TRUTH_COLUMNS) for r in rows)
    times = np.array([float(r[0]) for r in rows])
    assert np.allclose(np.diff(times), 0.01)
    speeds = np.array([float(r[3]) for r in rows])
    # below v_min the class is not available: an empty cell, never a class
    for r, v in zip(rows, speeds, strict=True):
        if v < CFG.classifier.v_min:
            assert r[1] == ""
        else:
            assert int(r[1]) in range(-1, 6)
    assert any(r[1] == "-1" for r in rows)
