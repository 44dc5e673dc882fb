"""Estimator (Eq. 9–13) against an independent steady state of the linear model, plus the
speed, low-pass, offset-learner and dynamic-reference building blocks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cvsi_can import estimator as E  # noqa: N812
from cvsi_can import model
from cvsi_can.classifier import ClassifierState, classify_values
from cvsi_can.config import load_config
from cvsi_can.core import StepContext, StepState, step_values
from cvsi_can.params import ClassifierParams, EstimatorParams, VehicleParams
from cvsi_can.types import Cvsi

P = VehicleParams()
UNDER = P  # vch² = 624.96
NEUTRAL = dataclasses.replace(P, rear_cornering_stiffness=50000.0 * 1.30 / 1.43)
OVER = dataclasses.replace(P, rear_cornering_stiffness=40000.0)  # vch² ≈ −1111, v_crit ≈ 33.3 m/s


def rk4_steady_state(p: VehicleParams, v: float, delta: float, h: float = 0.004) -> tuple[float, float]:
    """Integrate x' = A x + b δ from rest with our own RK4 (plain floats) until it settles —
    independent of model.steady_state / step_response."""
    a, b = model.state_matrices(p, v)
    a11, a12, a21, a22 = (float(z) for z in a.ravel())
    b1, b2 = float(b[0]) * delta, float(b[1]) * delta

    def f(x1: float, x2: float) -> tuple[float, float]:
        return a11 * x1 + a12 * x2 + b1, a21 * x1 + a22 * x2 + b2

    x1 = x2 = 0.0
    for _ in range(int(600 / h)):
        k1 = f(x1, x2)
        k2 = f(x1 + h / 2 * k1[0], x2 + h / 2 * k1[1])
        k3 = f(x1 + h / 2 * k2[0], x2 + h / 2 * k2[1])
        k4 = f(x1 + h * k3[0], x2 + h * k3[1])
        x1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        d1, d2 = f(x1, x2)
        if math.hypot(d1, d2) < 1e-12 * max(1.0, math.hypot(x1, x2)):
            return x1, x2
    raise AssertionError("not settled")


def spec_class(q: float, cp: ClassifierParams) -> Cvsi:
    """docs/method.md §6 band table, written out independently of classifier.band."""
    eps, eta = cp.neutral_band, cp.high_oversteer_band
    if q > eps:
        return Cvsi.UNDERSTEER
    if -eps <= q <= eps:
        return Cvsi.NEUTRAL
    if -1 / (1 + eta) < q < -eps:
        return Cvsi.OVERSTEER
    if -(1 + eta) <= q <= -1 / (1 + eta):
        return Cvsi.HIGH_OVERSTEER
    return Cvsi.BREAK_AWAY


def delta_for(p: VehicleParams, v: float) -> float:
    """Steering wheel angle giving a kinematic yaw rate of 0.15 rad/s (0.06 near the
    stability limit, where the yaw rate is ~10× that): well above the excitation floor,
    and at least twice δst,Lim (a cornering manoeuvre, not a straight run)."""
    kin = 0.06 if v * v / model.vch2(p) < -0.8 else 0.15
    return max(kin * p.steering_ratio * p.wheelbase / v, 2 * ClassifierParams().steering_wheel_angle_limit)


CASES = [
    (UNDER, 5.0),
    (UNDER, 12.0),
    (UNDER, 25.0),
    (UNDER, 40.0),
    (NEUTRAL, 10.0),
    (NEUTRAL, 30.0),
    (OVER, 8.0),
    (OVER, 20.0),
    (OVER, 30.0),
    (OVER, 32.0),  # q ≈ −0.92: high oversteer, just below the critical speed
]


@pytest.mark.parametrize(("p", "v"), CASES)
def test_estimator_recovers_vch2_from_independent_steady_state(p: VehicleParams, v: float) -> None:
    delta = delta_for(p, v)
    _, r = rk4_steady_state(p, v, delta)
    ay = v * r  # a_y = v̇_y + v ψ̇ with v̇_y = 0
    i, wb = p.steering_ratio, p.wheelbase
    truth = model.vch2(p)
    cp = dataclasses.replace(ClassifierParams(), reference="static")
    kin = E.kinematic_yaw_rate(v, delta, i, wb)
    # the classifier's q and vch² (what runs), from the yaw rate (Eq. 12) and from a_y / v (Eq. 13)
    _, _, q_yaw, vch2_yaw, *_ = classify_values(ClassifierState(), v, delta, r, kin, math.nan, math.nan, 0.01, True, cp)
    _, _, q_ay, vch2_ay, *_ = classify_values(
        ClassifierState(), v, delta, ay / v, kin, math.nan, math.nan, 0.01, True, cp
    )
    assert q_yaw is not None and q_ay is not None and vch2_yaw is not None and vch2_ay is not None
    if math.isinf(truth):
        assert abs(q_yaw) < 1e-6 and abs(q_ay) < 1e-6
        assert abs(vch2_yaw) > 1e6 * v * v
        return
    assert vch2_yaw == pytest.approx(truth, rel=1e-3)
    assert vch2_ay == pytest.approx(truth, rel=1e-3)
    assert E.kinematic_lateral_accel(v, delta, i, wb) / ay - 1.0 == pytest.approx(q_ay, rel=1e-9)
    # Eq. 12 exactly as printed, evaluated by hand
    eq12 = -v * v / (1 - delta * v / (r * i * wb))
    assert eq12 == pytest.approx(truth, rel=1e-3)


@pytest.mark.parametrize(("p", "v"), CASES)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_classifier_gives_spec_class_in_steady_state(p: VehicleParams, v: float, sign: float) -> None:
    delta = sign * delta_for(p, v)
    _, r = rk4_steady_state(p, v, delta)
    cp = ClassifierParams()
    q_true = v * v / model.vch2(p)
    expected = spec_class(q_true, cp)
    kin = E.kinematic_yaw_rate(v, delta, p.steering_ratio, p.wheelbase)
    for reference in ("static", "dynamic"):
        params = dataclasses.replace(cp, reference=reference)
        st = ClassifierState()
        cvsi = q = None
        for _ in range(20):  # long enough for the dwell of an unstable class
            st, cvsi, q, *_ = classify_values(st, v, delta, r, kin, kin, r, 0.01, True, params)
        assert cvsi == expected, (reference, q_true)
        assert q == pytest.approx(q_true, rel=1e-3, abs=1e-9)


@pytest.mark.parametrize(("p", "v"), [c for c in CASES if c[0] is not NEUTRAL])
@pytest.mark.parametrize("source", ["yaw_rate", "lateral_accel"])
def test_core_step_reports_vch2_in_steady_state(p: VehicleParams, v: float, source: str) -> None:
    """The whole functional core (filters, offset learner, dynamic reference) on constant
    steady-state inputs reports Eq. 11's vch² and docs/theory.md §4's class.  (The kinematic
    indicator is off: a constant yaw rate with a_y = v·ψ̇ is a car following its path, which
    it rightly never confirms as unstable; this test is about Eq. 12/13.)"""
    cfg = load_config(None, "default")
    cfg = cfg.replace(vehicle=p, estimator=dataclasses.replace(cfg.estimator, source=source, kinematic=False))
    delta = delta_for(p, v)
    _, r = rk4_steady_state(p, v, delta)
    ctx = StepContext.from_config(cfg)
    st = StepState()
    out = None
    for k in range(300):
        st, out = step_values(st, k * 0.01, delta, v, v, v, v, r, v * r, frozenset(), frozenset(), ctx)
    assert out is not None and out.valid
    assert out.vch2 == pytest.approx(model.vch2(p), rel=1e-3)
    assert out.cvsi == spec_class(v * v / model.vch2(p), cfg.classifier)
    assert out.transient is False


def test_kinematic_forms() -> None:
    assert E.kinematic_yaw_rate(20.0, 0.27, 13.5, 2.7) == pytest.approx(20 * 0.27 / (13.5 * 2.7))
    assert E.kinematic_lateral_accel(20.0, 0.27, 13.5, 2.7) == pytest.approx(400 * 0.27 / (13.5 * 2.7))


def test_vehicle_speed_methods() -> None:
    kmh = 1 / 3.6
    v = 72 * kmh
    assert E.vehicle_speed(v, v, v, v, "mean") == pytest.approx(v)
    # rear-driven car, right rear spinning at +40 %
    assert E.vehicle_speed(v, v, v, 1.4 * v, "mean") == pytest.approx(1.1 * v)
    assert E.vehicle_speed(v, v, v, 1.4 * v, "non_driven", "rear") == pytest.approx(v)
    assert E.vehicle_speed(v, v, v, 1.4 * v, "robust", "rear") == pytest.approx(v)
    # front-left locked under braking
    assert E.vehicle_speed(0.0, v, v, v, "robust") == pytest.approx(v)
    assert E.vehicle_speed(0.0, v, v, v, "non_driven", "rear") == pytest.approx(v / 2)
    # both driven wheels spinning: median sits between the axles, falls back to non-driven
    assert E.vehicle_speed(v, v, 1.5 * v, 1.5 * v, "robust", "rear") == pytest.approx(v)
    # cornering spread (inner/outer) within tolerance is averaged, not rejected
    assert E.vehicle_speed(0.95 * v, 1.05 * v, 0.94 * v, 1.06 * v, "robust") == pytest.approx(v)
    # non-finite wheels are ignored, all unknown gives NaN
    assert E.vehicle_speed(math.nan, v, v, v, "robust") == pytest.approx(v)
    assert math.isnan(E.vehicle_speed(math.nan, math.nan, math.nan, math.nan, "robust"))
    assert E.vehicle_speed(v, v, 1.4 * v, v, "non_driven", "all") == pytest.approx(v)


def test_lowpass_exact_first_order() -> None:
    fc, dt = 2.0, 0.01
    alpha = E.lowpass_alpha(dt, fc)
    y = E.lowpass(math.nan, 0.0, alpha)  # starts at the first finite input
    assert y == 0.0
    for n in range(1, 101):
        y = E.lowpass(y, 1.0, alpha)
        assert y == pytest.approx(1.0 - math.exp(-2 * math.pi * fc * n * dt), rel=1e-12)
    # at t = τ = 1/(2π fc) the step response is 1 − 1/e regardless of dt
    tau = 1 / (2 * math.pi * fc)
    assert E.lowpass(0.0, 1.0, E.lowpass_alpha(tau, fc)) == pytest.approx(1 - 1 / math.e)
    assert math.isnan(E.lowpass(y, math.nan, alpha))  # an unknown value is not smeared
    assert E.lowpass(y, 5.0, E.lowpass_alpha(0.0, fc)) == y  # no time passed
    assert E.lowpass_alpha(math.nan, fc) == 0.0 and E.lowpass_alpha(math.inf, fc) == 1.0


def test_offset_learner() -> None:
    ep = EstimatorParams()
    offset = math.radians(0.4)
    st = E.YawOffsetState()
    rng = np.random.default_rng(3)
    for _ in range(3000):  # 30 s straight at 20 m/s
        st = E.yaw_rate_offset_step(st, offset + rng.normal(0, math.radians(0.1)), 20.0, 0.0, 0.01, ep)
    assert st.offset == pytest.approx(offset, abs=math.radians(0.05))
    # cornering (steering beyond the limit) is not learned
    st2 = E.yaw_rate_offset_step(st, 0.3, 20.0, 0.3, 0.01, ep)
    assert st2 == st
    # a residual beyond the limit (µ-split yaw) is not learned
    assert E.yaw_rate_offset_step(st, 0.2, 20.0, 0.0, 0.01, ep) == st
    # a gentle bend the model explains is not learned as offset
    st3 = E.yaw_rate_offset_step(st, offset + 0.03, 30.0, 0.03, 0.01, ep, yaw_rate_model=0.03)
    assert st3.offset == pytest.approx(st.offset, abs=1e-5)
    # bounded
    big = dataclasses.replace(ep, yaw_rate_offset_limit=0.01)
    st4 = E.YawOffsetState()
    for _ in range(5000):
        st4 = E.yaw_rate_offset_step(st4, 0.0099, 0.0, 0.0, 0.01, big)
    assert abs(st4.offset) <= 0.01
    off = dataclasses.replace(ep, yaw_rate_offset_learning=False)
    assert E.yaw_rate_offset_step(E.YawOffsetState(), 0.01, 0.0, 0.0, 0.01, off) == E.YawOffsetState()


def test_reference_model_follows_linear_model() -> None:
    v = 15.0
    rv = E.ReferenceVehicle.from_params(P)
    st = E.reference_step(E.ReferenceState(), rv, v, 0.0, math.nan)
    # the reference averages δst over a tick (trapezoid), i.e. it sees the step as a ramp
    # over the first tick: compare with the exact (ZOH) step response half a tick later
    exact = model.step_response(P, v, np.arange(0, 4.0, 0.005), steering_wheel_angle=0.2)["yaw_rate"][1::2]
    ys = []
    for _ in range(exact.size):
        st = E.reference_step(st, rv, v, 0.2, 0.01)
        ys.append(st.yaw_rate)
    final = 0.2 * model.yaw_rate_gain(P, v)
    assert np.max(np.abs(np.array(ys) - exact)) < 0.005 * final
    assert st.yaw_rate == pytest.approx(final, rel=1e-4)
    kin = E.kinematic_yaw_rate(v, 0.2, P.steering_ratio, P.wheelbase)
    assert st.kinematic_yaw_rate == pytest.approx(kin, rel=1e-4)
    assert st.kinematic_lateral_accel == pytest.approx(v * kin, rel=1e-4)


def test_reference_of_oversteering_vehicle_is_stable_above_critical_speed() -> None:
    rv = E.ReferenceVehicle.from_params(OVER)
    assert rv.inv_vch2 == 0.0  # neutralised
    st = E.reference_step(E.ReferenceState(), rv, 50.0, 0.05, math.nan)
    for _ in range(1000):
        st = E.reference_step(st, rv, 50.0, 0.05, 0.01)
    kin = E.kinematic_yaw_rate(50.0, 0.05, OVER.steering_ratio, OVER.wheelbase)
    assert st.yaw_rate == pytest.approx(kin, rel=1e-6)
    zero = E.ReferenceVehicle.from_params(dataclasses.replace(P, front_cornering_stiffness=0.0))
    assert not zero.usable
    st = E.reference_step(E.ReferenceState(), zero, 20.0, 0.1, 0.01)
    assert st.kinematic_yaw_rate == pytest.approx(E.kinematic_yaw_rate(20.0, 0.1, P.steering_ratio, P.wheelbase))


def test_reference_is_total() -> None:
    rv = E.ReferenceVehicle.from_params(P)
    for v in (math.nan, math.inf, -math.inf, 0.0, -5.0, 1e-300, 1e300):
        for d in (math.nan, math.inf, 0.0, 1.0):
            for dt in (math.nan, -1.0, 0.0, 0.01, 1e9):
                st = E.reference_step(E.ReferenceState(), rv, v, d, dt)
                st2 = E.reference_step(st, rv, v, d, dt)
                for s in (st, st2):
                    values = (s.lateral_velocity, s.yaw_rate, s.lateral_accel, s.kinematic_yaw_rate)
                    if abs(v) <= 1e3 and math.isfinite(d):
                        # known inputs of a car: a finite reference (no overflow, no 0/0)
                        assert all(math.isfinite(x) for x in values[1:]), (v, d, dt, s)
                    elif not (math.isfinite(v) and math.isfinite(d)):
                        assert all(math.isnan(x) for x in values), (v, d, dt, s)
