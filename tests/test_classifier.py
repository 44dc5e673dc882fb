"""CVSI decision logic (docs/method.md §6): totality, symmetry, and the guards against false
unstable classes — checked on a linear-model slalom and straight run with a yaw-rate
offset and sensor noise, against real divergences that must be flagged within 200 ms."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cvsi_can import model
from cvsi_can.classifier import ClassifierState, band, classify_values
from cvsi_can.config import load_config
from cvsi_can.core import StepContext, StepState, step_values
from cvsi_can.params import ClassifierParams, VehicleParams
from cvsi_can.types import Cvsi, TickOutput

P = VehicleParams()
CP = ClassifierParams()
DEG = math.pi / 180
TICK = 0.01
# the paper's static formula with every guard switched off
RAW = dataclasses.replace(
    CP,
    reference="static",
    excitation_floor=0.0,
    unstable_yaw_rate_margin=0.0,
    band_hysteresis=0.0,
    steering_wheel_angle_hysteresis=0.0,
    yaw_rate_threshold_hysteresis=0.0,
    unstable_dwell=0.0,
    recovery_yaw_acceleration=100.0,
)


# --------------------------------------------------------------------------- helpers
#
# The tests call the production per-tick functions (core.step_values, classifier.
# classify_values); these named tuples only spell their positional arguments out.

_NONE: frozenset[str] = frozenset()


class StepInputs(NamedTuple):
    """One tick's held inputs, in the order of core.step_values (SI; NaN = unavailable)."""

    steering_wheel_angle: float
    wheel_speed_fl: float
    wheel_speed_fr: float
    wheel_speed_rl: float
    wheel_speed_rr: float
    yaw_rate: float = math.nan
    lateral_accel: float = math.nan


def step(state: StepState, now: float, inp: StepInputs, ctx: StepContext) -> tuple[StepState, TickOutput]:
    return step_values(state, now, *inp, _NONE, _NONE, ctx)


class ClassifierInput(NamedTuple):
    """The arguments of classifier.classify_values between the state and the thresholds."""

    speed: float
    steering_wheel_angle: float
    measured: float
    kinematic: float
    reference: float = math.nan
    predicted: float = math.nan
    dt: float = 0.01
    settled: bool = True


class ClassifierOutput(NamedTuple):
    """What classifier.classify_values returns besides the state."""

    cvsi: Cvsi | None
    q: float | None
    vch2: float | None
    transient: bool
    low_excitation: bool
    candidate: Cvsi | None


def classify(
    state: ClassifierState, inp: ClassifierInput, params: ClassifierParams
) -> tuple[ClassifierState, ClassifierOutput]:
    new_state, *rest = classify_values(state, *inp, params)
    return new_state, ClassifierOutput(*rest)


def simulate_linear(
    p: VehicleParams, v: float, steering: Callable[[float], float], duration: float, h: float = 0.001
) -> dict[str, np.ndarray]:
    """The linear single-track model (Eq. 1), own RK4 at 1 kHz with the steering evaluated
    continuously, sampled every 10 ms (the DBC cycle of steering and ESP sensors)."""
    a, b = model.state_matrices(p, v)
    a11, a12, a21, a22 = (float(z) for z in a.ravel())
    b1, b2 = float(b[0]), float(b[1])

    def f(t: float, x1: float, x2: float) -> tuple[float, float]:
        u = steering(t)
        return a11 * x1 + a12 * x2 + b1 * u, a21 * x1 + a22 * x2 + b2 * u

    x1 = x2 = 0.0
    out: dict[str, list[float]] = {"time": [], "delta": [], "yaw_rate": [], "lateral_accel": []}
    n = round(duration / h)
    every = round(TICK / h)
    for k in range(n):
        t = k * h
        if k % every == 0:
            d1, _ = f(t, x1, x2)
            out["time"].append(t)
            out["delta"].append(steering(t))
            out["yaw_rate"].append(x2)
            out["lateral_accel"].append(d1 + v * x2)
        k1 = f(t, x1, x2)
        k2 = f(t + h / 2, x1 + h / 2 * k1[0], x2 + h / 2 * k1[1])
        k3 = f(t + h / 2, x1 + h / 2 * k2[0], x2 + h / 2 * k2[1])
        k4 = f(t + h, x1 + h * k3[0], x2 + h * k3[1])
        x1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return {k: np.array(val) for k, val in out.items()}


def sensors(
    sim: dict[str, np.ndarray],
    v: float,
    *,
    seed: int = 0,
    yaw_offset: float = 0.4 * DEG,
    yaw_noise: float = 0.1 * DEG,
    steering_quantum: float = 0.1 * DEG,
    ay_noise: float = 0.05,
) -> list[tuple[float, StepInputs]]:
    """Realistic sensor view: yaw offset + white noise, steering quantised to the DBC's 0.1°,
    wheel speeds (left/right apart by the yaw rate) quantised to 0.05 km/h with noise and
    sent every 20 ms (held between)."""
    rng = np.random.default_rng(seed)
    n = sim["time"].size
    yaw = sim["yaw_rate"] + yaw_offset + rng.normal(0.0, yaw_noise, n)
    delta = np.round(sim["delta"] / steering_quantum) * steering_quantum
    ay = sim["lateral_accel"] + rng.normal(0.0, ay_noise, n)
    q_wheel = 0.05 / 3.6
    # left and right wheels differ by ψ̇ × track (the rear-wheel yaw rate of the kinematic check)
    side = 0.5 * P.track_width * sim["yaw_rate"][:, None] * np.array([-1.0, 1.0, -1.0, 1.0])
    wheels = np.round((v + side + rng.normal(0.0, 0.02, (n, 4))) / q_wheel) * q_wheel
    out = []
    for k in range(n):
        w = wheels[k - k % 2]  # 20 ms cycle: held for two ticks
        out.append(
            (
                float(sim["time"][k]) + 0.005,  # tick 5 ms after the frames
                StepInputs(
                    float(delta[k]), float(w[0]), float(w[1]), float(w[2]), float(w[3]), float(yaw[k]), float(ay[k])
                ),
            )
        )
    return out


def run_core(
    inputs: Sequence[tuple[float, StepInputs]],
    classifier: ClassifierParams = CP,
    reference_settle_time: float | None = None,
    **est: object,
) -> list[TickOutput]:
    cfg = load_config(None, "default")
    cfg = cfg.replace(classifier=classifier, estimator=dataclasses.replace(cfg.estimator, **est))  # type: ignore[arg-type]
    ctx = StepContext.from_config(cfg)
    if reference_settle_time is not None:  # (the settling guard changed: a test that it matters)
        ctx = StepContext(*[getattr(ctx, name) for name in ctx._fields[:-1]], reference_settle_time)  # type: ignore[arg-type]
    state = StepState()
    outs = []
    for t, inp in inputs:
        state, out = step(state, t, inp, ctx)
        outs.append(out)
    return outs


def unstable(outs: Sequence[TickOutput]) -> list[float]:
    return [o.time for o in outs if o.cvsi is not None and o.cvsi.unstable]


def slalom(t: float) -> float:
    """Paper §6: 0.5 Hz slalom, 60° at the steering wheel, eased in over the first second."""
    return 60 * DEG * min(1.0, t) * math.sin(2 * math.pi * 0.5 * t)


# --------------------------------------------------------------------------- guard tests


@pytest.fixture(scope="module")
def slalom_sim() -> dict[str, np.ndarray]:
    return simulate_linear(P, 15.0, slalom, 20.0)


@pytest.mark.parametrize("source", ["yaw_rate", "lateral_accel"])
def test_slalom_no_false_unstable(slalom_sim: dict[str, np.ndarray], source: str) -> None:
    inputs = sensors(slalom_sim, 15.0, seed=1)
    guarded = run_core(inputs, source=source)
    assert unstable(guarded) == []
    assert all(o.valid for o in guarded)
    # the default car understeers at 15 m/s (q = 225/625 = 0.36): mostly class 1, and the
    # zero crossings of the steering read as straight run (0)
    classes = [o.cvsi for o in guarded]
    assert classes.count(Cvsi.UNDERSTEER) > 0.75 * len(classes)
    assert set(classes) <= {Cvsi.UNDERSTEER, Cvsi.STRAIGHT_STABLE, Cvsi.NEUTRAL}
    # the guard visibly works: Transient is set on part of the drive
    assert sum(o.transient for o in guarded) > 0.1 * len(guarded)


def test_slalom_static_formula_alone_raises_false_alarms(slalom_sim: dict[str, np.ndarray]) -> None:
    """The reason for the guards: the paper's quasi-steady-state formula, unguarded, calls
    the yaw lag of a 0.5 Hz slalom oversteer / break-away on a sizeable share of ticks."""
    inputs = sensors(slalom_sim, 15.0, seed=1)
    raw = run_core(inputs, RAW, kinematic=False)
    share = len(unstable(raw)) / len(raw)
    assert share > 0.05, share
    # in the paper's case dwell and floors alone happen to hold it; the faster cases below
    # show what the dynamic reference adds


@pytest.mark.parametrize(("v", "freq"), [(25.0, 0.5), (15.0, 1.0)])
def test_faster_slalom_needs_the_dynamic_reference(v: float, freq: float) -> None:
    """More yaw lag (higher speed or frequency): the static reference with every other
    guard (floors, margin, hysteresis, dwell) still raises false alarms; the dynamic
    reference raises none."""
    sim = simulate_linear(P, v, lambda t: 60 * DEG * min(1.0, t) * math.sin(2 * math.pi * freq * t), 12.0, h=0.002)
    inputs = sensors(sim, v, seed=4)
    # (the recovery guard off — a falling |ψ̇|, the restoring yaw moment: it is itself a
    # transient guard, built for the limit handling where the linear reference is wrong; here
    # the point is the reference)
    static = dataclasses.replace(CP, reference="static", recovery_yaw_acceleration=100.0)
    assert len(unstable(run_core(inputs, static, kinematic=False))) > 0.03 * len(inputs)
    assert unstable(run_core(inputs, dataclasses.replace(CP, recovery_yaw_acceleration=100.0), kinematic=False)) == []
    assert unstable(run_core(inputs)) == []


@pytest.mark.parametrize("seed", [2, 3])
def test_straight_with_offset_and_noise_no_false_unstable(seed: int) -> None:
    rng = np.random.default_rng(seed)
    wobble = rng.normal(0.0, 1.0, 64)

    def steer(t: float) -> float:  # driver corrections of ±1–2° around straight
        return 1.5 * DEG * math.sin(0.7 * t + wobble[0]) + 0.5 * DEG * math.sin(3.1 * t + wobble[1])

    for v in (3.0, 15.0, 35.0):
        sim = simulate_linear(P, v, steer, 30.0, h=0.002)
        outs = run_core(sensors(sim, v, seed=seed, yaw_offset=0.4 * DEG))
        assert unstable(outs) == []
        assert {o.cvsi for o in outs} <= {Cvsi.STRAIGHT_STABLE}
        # larger offset still below ψ̇_thr: also no alarm
        outs = run_core(sensors(sim, v, seed=seed, yaw_offset=2.0 * DEG, yaw_noise=0.3 * DEG))
        assert unstable(outs) == []


def _first_after(times: Sequence[float], t0: float) -> float:
    later = [t for t in times if t >= t0]
    return later[0] if later else math.inf


# the tyres' friction limit of the synthetic divergences: a car whose yaw runs away cannot
# follow it with its path, its lateral acceleration saturates (at 0.8 g)
AY_MAX = 0.8 * 9.81


def _synthetic(
    duration: float,
    v: float,
    delta: Callable[[float], float],
    yaw: Callable[[float], float],
    seed: int = 5,
    lateral_accel: Callable[[float], float] | None = None,
) -> list[tuple[float, StepInputs]]:
    """Yaw offset 0.4 °/s and noise; a_y = v·ψ̇ saturating at AY_MAX unless given; the rear
    wheels differ by ψ̇·track (they see the body's true yaw rate)."""
    rng = np.random.default_rng(seed)
    out = []
    half = 0.5 * P.track_width
    for k in range(round(duration / TICK)):
        t = k * TICK
        d = round(delta(t) / (0.1 * DEG)) * 0.1 * DEG
        r = yaw(t) + 0.4 * DEG + rng.normal(0.0, 0.1 * DEG)
        ay = lateral_accel(t) if lateral_accel is not None else max(-AY_MAX, min(AY_MAX, v * yaw(t)))
        wl, wr = v - half * yaw(t), v + half * yaw(t)
        out.append((t + 0.005, StepInputs(d, wl, wr, wl, wr, r, ay)))
    return out


def test_spin_flagged_within_200ms() -> None:
    """Steady left turn, then the rear lets go: the yaw rate grows exponentially far beyond
    the kinematic value (constant steering).  Onset = the true signals entering the
    band of high oversteer (docs/method.md §6) (ψ̇ ≥ 5 ψ̇_kin)."""
    v, d0, t0 = 20.0, 0.3, 4.0
    kin = v * d0 / (P.steering_ratio * P.wheelbase)
    r0 = kin * model.yaw_rate_gain(P, v) * P.steering_ratio * P.wheelbase / v

    def yaw(t: float) -> float:
        return r0 if t < t0 else min(2.5, r0 * math.exp((t - t0) / 0.25))

    inputs = _synthetic(7.0, v, lambda t: d0, yaw)
    outs = run_core(inputs)
    # never unstable while the car turns no more than a neutral-steer car with this steering
    neutral = next(t for t, _ in inputs if yaw(t - 0.005) > kin)
    assert unstable([o for o in outs if o.time < neutral]) == []
    onset = next(t for t, _ in inputs if yaw(t - 0.005) >= 5 * kin)  # q_true ≤ −0.8
    first = _first_after(unstable(outs), neutral)
    assert first - onset <= 0.200, (onset, first)


def test_counter_steer_break_away_within_200ms() -> None:
    """Yawing left far beyond the kinematic value (3.5×: oversteer) while the driver
    counter-steers hard right: the yaw now opposes a large steering angle.  Onsets are the
    noise-free signals entering the unstable bands of docs/method.md §6 (q ≤ −1/(1+η): 4 or 5; q < −(1+η): 5);
    each must be reported within 200 ms."""
    v, t0 = 18.0, 3.0
    kin_gain = v / (P.steering_ratio * P.wheelbase)

    def delta(t: float) -> float:  # 30° left, then counter-steer at 600°/s to 120° right
        return 30 * DEG if t < t0 else max(-120 * DEG, 30 * DEG - 600 * DEG * (t - t0))

    def yaw(t: float) -> float:
        r_ss = 30 * DEG * model.yaw_rate_gain(P, v)
        return r_ss if t < t0 - 0.5 else min(0.9, r_ss + 2.0 * (t - (t0 - 0.5)))

    def q_true(t: float) -> float:
        return kin_gain * delta(t) / yaw(t) - 1.0

    inputs = _synthetic(5.0, v, delta, yaw)
    outs = run_core(inputs)
    eta = CP.high_oversteer_band
    onset = next(t for t, _ in inputs if q_true(t - 0.005) <= -1 / (1 + eta))
    onset5 = next(t for t, _ in inputs if q_true(t - 0.005) < -(1 + eta))
    # nothing while the car still follows its path; once the yaw runs away with a_y at the
    # friction limit the kinematics may see the slide before q enters the unstable bands
    slide = next(t for t, _ in inputs if v * yaw(t - 0.005) > AY_MAX)
    assert unstable([o for o in outs if o.time < min(onset, slide)]) == []
    first = _first_after(unstable(outs), onset)
    first5 = _first_after([o.time for o in outs if o.cvsi == Cvsi.BREAK_AWAY], onset5)
    assert first - onset <= 0.200, (onset, first)
    assert first5 - onset5 <= 0.200, (onset5, first5)


def test_mu_split_flagged_within_200ms() -> None:
    """Braking on split friction: no steering, a yaw disturbance ramping to 0.25 rad/s.
    Onset = the true yaw rate reaching ψ̇_thr."""
    v, t0 = 25.0, 3.0

    def yaw(t: float) -> float:
        return 0.0 if t < t0 else min(0.25, 1.0 * (t - t0))

    # braking straight on split friction: the yaw moment turns the body, the path stays
    # straight at first (no side force yet): a_y ≈ 0
    inputs = _synthetic(5.0, v, lambda t: 0.0, yaw, lateral_accel=lambda t: 0.0)
    outs = run_core(inputs)
    onset = next(t for t, _ in inputs if yaw(t - 0.005) >= CP.yaw_rate_threshold)
    assert unstable([o for o in outs if o.time < t0]) == []
    minus1 = [o.time for o in outs if o.cvsi == Cvsi.STRAIGHT_UNSTABLE]
    assert _first_after(minus1, t0) - onset <= 0.200
    assert {o.cvsi for o in outs if o.time > onset + 0.2} == {Cvsi.STRAIGHT_UNSTABLE}


def test_straight_yaw_explained_by_recent_steering_is_not_mu_split() -> None:
    """Slalom zero crossing: |δst| < δst,Lim but the yaw still carries the last steering —
    the static rule says µ-split (−1), the dynamic reference explains the yaw."""
    q_nom = 15.0**2 / model.vch2(P)
    inp = ClassifierInput(15.0, 0.02, 0.2, 0.006, 0.19 * (1 + q_nom), 0.19, TICK)
    st = ClassifierState()
    for _ in range(20):
        st, out = classify(st, inp, CP)
    assert out.cvsi == Cvsi.STRAIGHT_STABLE
    assert out.transient
    st = ClassifierState()
    for _ in range(20):
        st, out = classify(st, inp, dataclasses.replace(CP, reference="static"))
    assert out.cvsi == Cvsi.STRAIGHT_UNSTABLE


# --------------------------------------------------------------------------- unit behaviour


def feed(inputs: Sequence[ClassifierInput], params: ClassifierParams = CP) -> list[ClassifierOutput]:
    st = ClassifierState()
    outs = []
    for inp in inputs:
        st, out = classify(st, inp, params)
        outs.append(out)
    return outs


def cin(v: float, delta: float, meas: float, dt: float = TICK) -> ClassifierInput:
    kin = v * delta / (P.steering_ratio * P.wheelbase)
    return ClassifierInput(v, delta, meas, kin, kin, meas, dt)


def test_not_available_below_v_min_and_on_nan() -> None:
    assert feed([cin(1.9, 0.3, 0.1)])[0].cvsi is None
    assert feed([cin(2.0, 0.3, 0.01)])[0].cvsi is not None
    for bad in (math.nan, math.inf, -math.inf):
        assert feed([cin(20.0, 0.3, bad)])[0].cvsi is None
        assert feed([ClassifierInput(bad, 0.3, 0.1, 0.2)])[0].cvsi is None
        assert feed([ClassifierInput(20.0, bad, 0.1, 0.2)])[0].cvsi is None


def test_dwell_suppresses_short_spikes_but_not_persistent_divergence() -> None:
    normal = cin(20.0, 0.3, 0.1)  # kin 0.163, q 0.63: understeer
    spike = cin(20.0, 0.3, -0.1)  # yaw opposite to steering: break-away candidate
    n_dwell = math.ceil(CP.unstable_dwell / TICK)
    outs = feed([normal] * 10 + [spike] * (n_dwell - 1) + [normal] * 10)
    assert all(o.cvsi == Cvsi.UNDERSTEER for o in outs)
    assert any(o.candidate == Cvsi.BREAK_AWAY for o in outs)
    outs = feed([normal] * 10 + [spike] * (n_dwell + 1))
    assert outs[-1].cvsi == Cvsi.BREAK_AWAY
    assert outs[10 + n_dwell - 2].cvsi == Cvsi.UNDERSTEER


def _transitions(outs: Sequence[ClassifierOutput]) -> int:
    return sum(a.cvsi != b.cvsi for a, b in itertools.pairwise(outs))


def test_hysteresis_on_band_edges() -> None:
    """q wobbling ±0.01 around an edge does not flicker; the milder class is left at the
    nominal edge (no delay toward the severe side) and regained only past edge + h.
    (Recovery guard off: a yaw rate jumping ±5 % every tick would trip it.)"""
    cp = dataclasses.replace(CP, recovery_yaw_acceleration=100.0)
    v, delta = 20.0, 0.3
    kin = v * delta / (P.steering_ratio * P.wheelbase)
    start = ClassifierInput(v, delta, kin / 1.5, kin, kin)  # q = 0.5: understeer
    for edge, milder, severe in (
        (CP.neutral_band, Cvsi.UNDERSTEER, Cvsi.NEUTRAL),
        (-1 / (1 + CP.high_oversteer_band), Cvsi.OVERSTEER, Cvsi.HIGH_OVERSTEER),
    ):
        seq = [ClassifierInput(v, delta, kin / (1 + edge + (0.01 if k % 2 else -0.01)), kin, kin) for k in range(40)]
        outs = feed([start, *seq], cp)
        assert _transitions(outs[1:]) <= 1, edge
        assert outs[-1].cvsi == severe
        bare = feed([start, *seq], dataclasses.replace(cp, band_hysteresis=0.0))
        if severe.unstable:
            # without it the candidate flickers and keeps resetting the dwell: never reported
            assert severe not in {o.cvsi for o in bare}
        else:
            assert _transitions(bare[1:]) > 10
        # back to the milder class only once q is past the edge by the hysteresis
        back = [ClassifierInput(v, delta, kin / (1 + edge + 0.02), kin, kin)] * 10
        assert feed([start, *seq, *back], cp)[-1].cvsi == severe
        back = [ClassifierInput(v, delta, kin / (1 + edge + CP.band_hysteresis + 0.01), kin, kin)] * 10
        assert feed([start, *seq, *back], cp)[-1].cvsi == milder


def test_low_excitation_holds_last_stable_class() -> None:
    outs = feed([cin(20.0, 0.3, 0.1)] * 5 + [ClassifierInput(20.0, 0.3, 0.01, 0.02, 0.02)] * 5)
    assert outs[-1].cvsi == Cvsi.UNDERSTEER
    assert outs[-1].low_excitation and outs[-1].q is None and outs[-1].vch2 is None


def test_near_zero_yaw_sign_flip_is_not_break_away() -> None:
    """The +∞ → −∞ jump of q: a near-zero yaw rate flipping sign on noise (large steering,
    the car plows straight on) must read understeer, never break-away."""
    outs = feed([cin(20.0, 0.3, 0.004 * (1 if k % 3 else -1)) for k in range(50)])
    assert {o.cvsi for o in outs} == {Cvsi.UNDERSTEER}
    outs = feed([cin(20.0, 0.3, 0.004 * (1 if k % 3 else -1)) for k in range(50)], RAW)
    assert Cvsi.BREAK_AWAY in {o.cvsi for o in outs}  # what the guard prevents


def test_band_table() -> None:
    assert band(0.5, CP) == Cvsi.UNDERSTEER
    assert band(0.1, CP) == Cvsi.NEUTRAL
    assert band(-0.1, CP) == Cvsi.NEUTRAL
    assert band(-0.5, CP) == Cvsi.OVERSTEER
    assert band(-0.8, CP) == Cvsi.HIGH_OVERSTEER
    assert band(-1.25, CP) == Cvsi.HIGH_OVERSTEER
    assert band(-1.26, CP) == Cvsi.BREAK_AWAY
    assert band(math.nan, CP) == Cvsi.NEUTRAL


# --------------------------------------------------------------------------- properties

any_float = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
inputs_strategy = st.builds(ClassifierInput, *([any_float] * 7))


@settings(max_examples=300, deadline=None)
@given(st.lists(inputs_strategy, min_size=1, max_size=12), st.sampled_from(["dynamic", "static"]))
def test_total(seq: list[ClassifierInput], reference: str) -> None:
    params = dataclasses.replace(CP, reference=reference)
    st_ = ClassifierState()
    for inp in seq:
        st_, out = classify(st_, inp, params)
        assert out.cvsi is None or isinstance(out.cvsi, Cvsi)
        if not all(map(math.isfinite, (inp.speed, inp.steering_wheel_angle, inp.measured, inp.kinematic))):
            assert out.cvsi is None
        if out.q is not None:
            assert math.isfinite(out.q)


mirror_input = st.builds(
    ClassifierInput,
    st.floats(min_value=0.0, max_value=70.0),
    finite,
    finite,
    finite,
    st.one_of(finite, st.just(math.nan)),
    st.one_of(finite, st.just(math.nan)),
    st.floats(min_value=0.0, max_value=0.1),
)


def _mirror(inp: ClassifierInput) -> ClassifierInput:
    return inp._replace(
        steering_wheel_angle=-inp.steering_wheel_angle,
        measured=-inp.measured,
        kinematic=-inp.kinematic,
        reference=-inp.reference,
        predicted=-inp.predicted,
    )


@settings(max_examples=300, deadline=None)
@given(st.lists(mirror_input, min_size=1, max_size=15), st.sampled_from(["dynamic", "static"]))
def test_mirror_symmetry(seq: list[ClassifierInput], reference: str) -> None:
    params = dataclasses.replace(CP, reference=reference)
    a, b = ClassifierState(), ClassifierState()
    for inp in seq:
        a, out_a = classify(a, inp, params)
        b, out_b = classify(b, _mirror(inp), params)
        assert out_a.cvsi == out_b.cvsi
        assert out_a.q == out_b.q
        assert out_a.transient == out_b.transient


def test_recovery_guard_holds_new_unstable_verdict_while_yaw_falls_fast() -> None:
    """Steering reversal at the limit: the reference has already turned while the car's yaw
    rate, lagging, still falls fast toward it — not a break-away.  A yaw rate that does not
    fall (a sliding car, the driver counter-steering) is flagged."""
    v = 22.0
    n_dwell = math.ceil(CP.unstable_dwell / TICK) + 2

    def seq(yaw_step: float) -> list[ClassifierInput]:
        out = [ClassifierInput(v, 0.6, 0.5, 0.6, 0.8, 0.5, TICK)] * 5  # understeering left turn
        yaw = 0.5
        for _ in range(n_dwell):  # the steering and the reference have reversed
            yaw += yaw_step
            out.append(ClassifierInput(v, -0.6, yaw, -0.35, -0.3, -0.2, TICK))
        return out

    falling = feed(seq(-0.03))  # |ψ̇| falling at 3 rad/s²
    assert not any(o.cvsi is not None and o.cvsi.unstable for o in falling)
    assert any(o.transient for o in falling[5:])
    steady = feed(seq(0.0))  # yaw does not respond: break-away
    assert steady[-1].cvsi == Cvsi.BREAK_AWAY
    off = feed(seq(-0.03), dataclasses.replace(CP, recovery_yaw_acceleration=100.0))
    assert off[-1].cvsi == Cvsi.BREAK_AWAY


@pytest.mark.parametrize("gap", [0.06, 0.3, 1.0])
def test_input_gap_in_slalom_raises_no_false_alarm(slalom_sim: dict[str, np.ndarray], gap: float) -> None:
    """Inputs lost mid-slalom (not available meanwhile): the reference carries its state over
    a short gap; after a long one it restarts from a steady state the car is not in, and the
    settling guard keeps that from raising an unstable class."""
    inputs = sensors(slalom_sim, 15.0, seed=6)
    nan = StepInputs(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
    for t_end in (6.0, 7.0, 7.05, 7.5):  # inputs back at / just after a steering reversal, at a peak
        t0 = t_end - gap
        cut = [(t, nan if t0 <= t < t_end else inp) for t, inp in inputs]
        outs = run_core(cut)
        assert unstable(outs) == [], (t_end, gap)
        assert all(not o.valid for o in outs if t0 + 0.005 < o.time < t_end)


def test_settling_guard_is_what_holds_a_restarted_reference(slalom_sim: dict[str, np.ndarray]) -> None:
    """A 1 s gap ending at a steering reversal restarts the reference from a steady state the
    car is not in; without the settling guard that raises a false alarm."""
    inputs = sensors(slalom_sim, 15.0, seed=6)
    nan = StepInputs(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
    cut = [(t, nan if 5.0 <= t < 6.0 else inp) for t, inp in inputs]
    # (the recovery guard off: the restarted reference's false verdict comes as the yaw falls)
    cp = dataclasses.replace(CP, recovery_yaw_acceleration=100.0)
    assert unstable(run_core(cut, cp, kinematic=False)) == []
    assert unstable(run_core(cut, cp, kinematic=False, reference_settle_time=0.0)) != []


# --------------------------------------------------------------------------- a car later than its model


def _reversal(amp: float, freq: float) -> Callable[[float], float]:
    """One full period of a fast steering reversal (left, right, back to straight) after 1 s straight."""
    return lambda t: amp * DEG * math.sin(2 * math.pi * freq * (t - 1.0)) if 1.0 <= t <= 1.0 + 1.0 / freq else 0.0


@pytest.mark.parametrize(("v", "freq", "amp", "delay"), [(15.0, 1.2, 90.0, 0.12), (20.0, 1.0, 60.0, 0.15)])
def test_a_car_answering_later_than_its_linear_model_is_not_unstable(
    v: float, freq: float, amp: float, delay: float
) -> None:
    """The profile's own linear model, but the car answers the steering a pure delay later
    (tyre relaxation, column, sensor latency of a real car: the race-track laps lagged the
    linear reference by up to ~100 ms more).  With the lagged second reference the fast reversal is
    no divergence; with the compensation switched off the same drive raises unstable ticks —
    the yaw "refusing" to follow the steering (−1 at the zero crossing, then 4/5)."""
    steer = _reversal(amp, freq)
    sim = simulate_linear(P, v, lambda t: steer(t - delay), 5.0, h=0.002)
    sim["delta"] = np.array([steer(t) for t in sim["time"]])  # the monitor sees the wheel on time
    inputs = sensors(sim, v, seed=3)
    assert unstable(run_core(inputs)) == []
    assert len(unstable(run_core(inputs, reference_lag=0.0, reference_relaxation_length=0.0))) > 5


def test_excess_against_the_sideslip_is_a_swing_back_not_a_divergence() -> None:
    """The body turns faster than its path (ψ̇ 0.3 rad/s, a_y/v 0.05 rad/s: an excess of 0.25,
    most of ψ̇).  With β on the side that excess drives it to (negative for a left yaw), |β|
    grows: a divergence, confirmed.  With β still on the other side (left over from the last
    curve), the same excess shrinks |β|: the car swings back onto its path."""
    from cvsi_can.classifier import kinematic_evidence
    from cvsi_can.types import Evidence

    yaw, path = 0.3, 0.05
    rate = path - yaw

    def ev(beta: float) -> Evidence:
        return kinematic_evidence(yaw, path, math.nan, rate, beta, 0.0, 0.0, Cvsi.UNDERSTEER, CP)

    assert ev(-0.05) is Evidence.CONFIRMS
    assert ev(0.0) is Evidence.CONFIRMS  # within the sign floor: no reason to doubt
    assert ev(+0.05) is Evidence.NONE
    # mirrored (a right yaw): the same verdicts
    assert kinematic_evidence(-yaw, -path, math.nan, -rate, 0.05, 0.0, 0.0, None, CP) is Evidence.CONFIRMS
    assert kinematic_evidence(-yaw, -path, math.nan, -rate, -0.05, 0.0, 0.0, None, CP) is Evidence.NONE


def test_a_yaw_dying_out_on_a_straight_wheel_is_not_mu_split() -> None:
    """The end of a lane change: a steady turn at 0.5 rad/s (20 m/s), the wheel back to 0 in
    0.1 s, and the yaw dies out with a time constant of 0.6 s — far slower than the linear
    model's (a rear axle at its limit) — while the body swings further than its path (a_y/v
    falls to 0.7 ψ̇ within 50 ms).  The yaw exceeds ψ̇_thr and the steering soon explains
    none of it — the µ-split condition, with the kinematics seeing the body turn away from
    its path — but the yaw moment is restoring (|ψ̇| falls at 0.3–0.8 rad/s²): no −1.  A
    µ-split yaw growing from 0 on a straight wheel with the same kinematics is flagged."""
    v = 20.0
    gain = v / (P.steering_ratio * P.wheelbase) / (1.0 + v * v / model.vch2(P))  # ψ̇/δst, Eq. 9

    def swing(t: float) -> float:  # share of ψ̇ the path does not follow
        return 0.3 * (1.0 - math.exp(-max(0.0, t - 1.0) / 0.05))

    def dying(t: float) -> float:
        return 0.5 * math.exp(-max(0.0, t - 1.0) / 0.6)

    def back(t: float) -> float:
        return 0.5 / gain * min(1.0, max(0.0, 1.1 - t) / 0.1)

    def growing(t: float) -> float:
        return min(0.5, 0.5 * max(0.0, t - 1.0) / 0.5)

    for steer, yaw, flagged in ((back, dying, False), (lambda t: 0.0, growing, True)):
        inputs = _synthetic(3.0, v, steer, yaw, lateral_accel=lambda t, y=yaw: v * y(t) * (1.0 - swing(t)))  # type: ignore[misc]
        assert bool(unstable(run_core(inputs))) is flagged, steer
    # what holds the dying yaw: its restoring yaw moment (without that test it reads −1)
    blind = dataclasses.replace(CP, recovery_yaw_acceleration=100.0)
    inputs = _synthetic(3.0, v, back, dying, lateral_accel=lambda t: v * dying(t) * (1.0 - swing(t)))
    assert unstable(run_core(inputs, blind))


@pytest.mark.parametrize("rate", [0.3, 1.0])
def test_mu_split_is_flagged_as_the_true_yaw_crosses_the_threshold_not_the_filtered_one(rate: float) -> None:
    """Braking at 4 m/s² on µ-split: a yaw growing at 0.3 or 1 rad/s² on a straight wheel, the
    path not following it (a_y/v = 0.2 ψ̇).  The monitor's 5 Hz low-pass delays a ramp by
    exactly its time constant (1/(2π·5 Hz) = 32 ms); tested on ψ̇_f + τ_f·ψ̈ (the filter's
    inverse), −1 comes within the kinematically confirmed dwell (20 ms) and a tick of the
    moment the *sensor's* yaw rate passes ψ̇_thr.  The same yaw at constant speed (no µ-split
    braking: a sensor, a steering angle frozen at a turn-in) waits the filter's delay and the
    normal 50 ms dwell."""
    v0, decel = 20.0, 4.0

    def yaw(t: float) -> float:
        return rate * max(0.0, t - 1.0)

    crossing = 1.0 + (CP.yaw_rate_threshold - 0.4 * DEG) / rate  # the sensor's yaw (with its offset) at ψ̇_thr
    tau_f = 1.0 / (2 * math.pi * 5.0)
    for braking in (True, False):
        inputs = []
        for t, inp in _synthetic(2.0, v0, lambda t: 0.0, yaw, lateral_accel=lambda t: 0.2 * v0 * yaw(t)):
            dv = -decel * max(0.0, t - 0.8) if braking else 0.0  # the brakes go on 0.2 s before the yaw
            inputs.append((t, inp._replace(**{f: getattr(inp, f) + dv for f in StepInputs._fields[1:5]})))
        outs = run_core(inputs, yaw_rate_offset_learning=False)
        delay = _first_after(unstable(outs), 0.0) - crossing
        if braking:
            assert -TICK <= delay <= CP.confirmed_dwell + 1.5 * TICK, delay
        else:
            assert delay >= tau_f + CP.unstable_dwell - 1.5 * TICK, delay
        assert all(o.cvsi is Cvsi.STRAIGHT_UNSTABLE for o in outs if o.cvsi is not None and o.cvsi.unstable)


def test_a_spin_braking_in_a_turn_is_flagged_as_the_true_yaw_passes_the_neutral_steer_demand() -> None:
    """Braking at 6 m/s² in a steady turn (steering held): from t = 1.5 s the rear lets go —
    the yaw grows at 1 rad/s² while the path keeps its curvature (a_y/v at the turn's yaw
    rate).  The divergence test is a level crossing (ψ̇ beyond every neutral-steer reference by
    ``unstable_yaw_rate_margin``) on a yaw the 5 Hz low-pass delays by τ_f = 32 ms; while the car
    brakes it is tested on ψ̇_f + τ_f·ψ̈ (the filter's inverse, as the µ-split threshold) and,
    the kinematics seeing the slide, break-away needs ``confirmed_dwell`` (20 ms), not 50 ms.
    Without that fast path (``mu_split_acceleration`` out of reach) the same spin is flagged
    the filter's delay and the longer dwell later."""
    v0, decel, d0, t0 = 24.0, 6.0, 0.35, 1.5
    kin_gain = 1.0 / (P.steering_ratio * P.wheelbase)

    def speed(t: float) -> float:
        return v0 - decel * max(0.0, t - 1.0)

    r0 = d0 * model.yaw_rate_gain(P, v0)  # the steady turn (Eq. 9)

    def yaw(t: float) -> float:
        return r0 + 1.0 * max(0.0, t - t0)

    inputs = []
    for t, inp in _synthetic(2.5, v0, lambda t: d0, yaw, lateral_accel=lambda t: speed(t) * r0):
        dv = speed(t) - v0
        inputs.append((t, inp._replace(**{f: getattr(inp, f) + dv for f in StepInputs._fields[1:5]})))

    # the sensor's yaw (true + its 0.4 °/s offset, not learnt in a turn) passes the static
    # neutral-steer demand ψ̇_kin = v δst / (i_st l) by the margin
    def demand(t: float) -> float:
        return kin_gain * speed(t) * d0 + CP.unstable_yaw_rate_margin

    crossing = next(t for t, _ in inputs if yaw(t) + 0.4 * DEG >= demand(t))
    fast = _first_after(unstable(run_core(inputs)), 0.0)
    slow = _first_after(unstable(run_core(inputs, dataclasses.replace(CP, mu_split_acceleration=20.0))), 0.0)
    assert unstable(run_core(inputs))[0] > t0
    assert fast - crossing <= CP.confirmed_dwell + 2.5 * TICK, (crossing, fast)
    assert slow - fast >= CP.unstable_dwell - CP.confirmed_dwell, (fast, slow)


@pytest.mark.parametrize(("tau", "flagged"), [(1.4, True), (0.8, False), (0.3, False)])
def test_a_yaw_that_outlasts_a_straight_wheel_is_the_straight_run_unstable_class(tau: float, flagged: bool) -> None:
    """Out of a hard left turn at 20 m/s the wheel comes back to straight at 1.2 s while the
    body slides (it turns 0.2 rad/s faster than its path, then less and less, then not at all).
    A stable car's yaw then dies out by its own yaw mode (2/a1 = 0.26 s for Table 1 here); one
    that decays with τ = 1.4 s — 49 % of its peak 1 s later, as the 4 A sine with dwell that
    fails FMVSS 126 with 42 % — is held by its axles: the car yaws without steering input, −1,
    although its yaw falls (at 0.16-0.3 rad/s², beyond ``recovery_yaw_acceleration``) and the
    kinematics no longer see a slide.  Without ``straight_yaw_time`` it is not flagged; the yaw
    of τ = 0.8 s (29 % after 1 s: a sine with dwell that passes) and 0.3 s (a lane change) is
    never flagged."""
    v, r0, t_s = 20.0, 0.45, 1.2
    d0 = r0 / model.yaw_rate_gain(P, v)

    def delta(t: float) -> float:
        return d0 * min(1.0, max(0.0, (t_s - t) / 0.2))

    def yaw(t: float) -> float:
        return r0 if t < t_s else r0 * math.exp(-(t - t_s) / tau)

    def lateral_accel(t: float) -> float:
        excess = 0.0 if t < 1.0 else 0.2 if t < t_s else 0.2 * max(0.0, 1.0 - (t - t_s) / 0.5)
        return v * (yaw(t) - excess)

    inputs = _synthetic(3.5, v, delta, yaw, lateral_accel=lateral_accel)
    alarms = unstable(run_core(inputs))
    assert bool(alarms) is flagged
    if flagged:
        # the wheel is straight (|δst| < 5°) from about 1.15 s: 1 s later, and the dwell
        assert 2.1 < alarms[0] < 2.3, alarms[0]
        assert unstable(run_core(inputs, dataclasses.replace(CP, straight_yaw_time=0.0))) == []
