"""Bench scoring for trust on real cars: sideslip delay, events, the raw Eq. 12 reference, the
profile that differs from the car, the criteria and what `bench --check` fails on."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cvsi_can.bench import (
    Criterion,
    Outputs,
    ProfileSpread,
    Score,
    beta_reference_times,
    criteria,
    eq12_reference,
    events,
    run_eq12_raw,
    run_offline,
    run_profile,
    score,
    score_drive,
)
from cvsi_can.cli import main
from cvsi_can.config import load_config
from cvsi_can.sim import NOT_AVAILABLE, CarParams, SensorParams, Truth, simulate_drive

CFG = load_config(None, "default")
RATE = CFG.loop.rate
NA = NOT_AVAILABLE


def _truth(classes: list[int], beta_deg: list[float], diverging: list[bool] | None = None) -> Truth:
    n = len(classes)
    div = np.asarray(diverging if diverging is not None else [c in (-1, 4, 5) for c in classes])
    return Truth(
        time=np.arange(n) / RATE,
        cvsi=np.asarray(classes, dtype=np.int64),
        vch2=np.full(n, 625.0),
        q=np.full(n, 0.36),
        q_kinematic=np.full(n, 0.36),
        speed=np.full(n, 20.0),
        steering_wheel_angle=np.full(n, 0.5),
        yaw_rate=np.full(n, 0.3),
        lateral_accel=np.full(n, 6.0),
        beta=np.radians(np.asarray(beta_deg, dtype=float)),
        quasi_steady=np.zeros(n, dtype=bool),
        diverging=div,
    )


def _outputs(classes: list[int]) -> Outputs:
    return Outputs(np.arange(len(classes)) / RATE, np.asarray(classes, dtype=np.int64))


def _spin(pre: float = 1.0) -> Truth:
    # β: 1° for 1 s, an excursion to 6° and back (a fast corner), then a spin: 2° → 20° at 10°/s
    beta = [pre] * 100 + [6.0] * 20 + [2.0] * 30 + [2.0 + 0.1 * k for k in range(180)]
    cls = [1] * 150 + [5] * 180
    return _truth(cls, beta)


def test_sideslip_reference_is_the_last_crossing_of_5_deg_before_10() -> None:
    t5, t10 = beta_reference_times(_spin())
    # the climb crosses 5° at k = 150 + 31 (2 + 3.1 > 5) and 10° at k = 150 + 81
    assert t5 == pytest.approx(1.81) and t10 == pytest.approx(2.31)
    # |β| above 5° from the first tick (a fast corner on soft tyres): the truth's onset instead
    always = _truth([1] * 50 + [5] * 50, [6.0] * 50 + [6.0 + 0.2 * k for k in range(50)])
    assert beta_reference_times(always) == (pytest.approx(0.5), pytest.approx(0.71))
    # … but never later than the 10° crossing (the car slid past 10° before the truth diverged)
    early = _truth([1] * 80 + [5] * 20, [6.0] * 40 + [11.0] * 60)
    assert beta_reference_times(early) == (pytest.approx(0.4), pytest.approx(0.4))
    assert beta_reference_times(_truth([1] * 10, [2.0] * 10)) == (None, None)


def test_sideslip_delay_and_the_10_deg_deadline() -> None:
    truth = _spin()
    flag = [1] * 330
    for k in range(195, 330):  # 140 ms after |β| > 5°, 360 ms before 10°
        flag[k] = 5
    s = score(truth, _outputs(flag), CFG)
    assert s.beta_delay == pytest.approx(0.14) and s.flagged_before_spin
    late = [1] * 240 + [5] * 90  # after |β| passed 10° (k = 231)
    s2 = score(truth, _outputs(late), CFG)
    assert s2.beta_delay == pytest.approx(0.59) and s2.flagged_before_spin is False
    missed = score(truth, _outputs([1] * 330), CFG)
    assert missed.beta_delay is None and missed.flagged_before_spin is False


def test_events_describe_each_unstable_run() -> None:
    truth = _spin()
    out = [1] * 330
    out[20:23] = [4, 5, 5]  # a false alarm at 0.2 s, 30 ms
    out[200:260] = [5] * 60
    o = _outputs(out)
    o = Outputs(o.time, o.cvsi, np.full(330, 19.5), np.full(330, 0.25), tuple(["CONFIRMS"] * 330))
    evs = events(o, truth, CFG)
    assert [(e.start, e.end) for e in evs] == [(pytest.approx(0.20), pytest.approx(0.22)), (2.0, 2.59)]
    first, second = evs
    assert first.cvsi == 5 and first.classes == (4, 5) and not first.true_unstable
    assert second.true_unstable and second.speed == 19.5 and second.evidence == "CONFIRMS"
    assert second.max_sideslip_rate == 0.25
    # the truth's β̇ in the climb: 0.1° per tick = 10 °/s
    assert math.degrees(second.true_max_sideslip_rate) == pytest.approx(10.0, rel=1e-6)
    s = score(truth, o, CFG)
    assert len(s.events) == 2 and s.false_alarm_events == 1


def test_an_output_where_the_truth_is_not_available_is_not_false() -> None:
    truth = _truth([1] * 20 + [NA] * 20, [1.0] * 40, [False] * 40)
    s = score(truth, _outputs([1] * 20 + [5] * 20), CFG)
    assert s.false_alarm_ticks == 0


def test_the_monitor_profile_differs_from_the_car_within_the_spread() -> None:
    v = CFG.vehicle
    a = run_profile(CFG, "s-bend", 3).vehicle
    assert run_profile(CFG, "s-bend", 3).vehicle == a  # seeded
    assert run_profile(CFG, "s-bend", 4).vehicle != a and run_profile(CFG, "slalom", 3).vehicle != a
    assert run_profile(CFG, "s-bend", 3, None) is CFG
    for seed in range(20):
        p = run_profile(CFG, "circle", seed).vehicle
        assert abs(p.front_cornering_stiffness / v.front_cornering_stiffness - 1) <= 0.2
        assert abs(p.rear_cornering_stiffness / v.rear_cornering_stiffness - 1) <= 0.2
        assert abs(p.mass / v.mass - 1) <= 0.1 and abs(p.yaw_inertia / v.yaw_inertia - 1) <= 0.1
        assert p.steering_ratio == v.steering_ratio and p.wheelbase == v.wheelbase


def test_raw_eq12_is_the_bare_formula_on_the_bus() -> None:
    # ideal sensors on the paper's car: the bus carries the truth (quantized, sampled at the
    # frames' rate), so the raw reference is the noise-free one but for ticks at class edges
    drive = simulate_drive(CFG, "slalom", seed=0, sensors=SensorParams.ideal(), car=CarParams.ideal())
    raw = run_eq12_raw(drive, CFG)
    ref = eq12_reference(drive.truth, CFG)
    j = np.clip(np.floor(raw.time * RATE + 1e-6).astype(int), 0, len(ref) - 1)
    assert np.mean(raw.cvsi == ref[j]) > 0.9
    # no offset learning, no guard: an 8 °/s yaw-rate offset on a straight is −1 throughout
    offset = dataclasses.replace(SensorParams.ideal(), yaw_rate_offset=math.radians(8.0))
    straight = simulate_drive(CFG, "straight", seed=0, duration=2.0, sensors=offset)
    classes = run_eq12_raw(straight, CFG).cvsi
    assert set(classes[classes != NA].tolist()) == {-1}


def _score_with(scenario: str, onset: float | None, delay: float | None, false_ticks: int = 0):  # type: ignore[no-untyped-def]
    truth = _truth([1] * 10, [1.0] * 10, [False] * 10)
    s = score(truth, _outputs([1] * 10), CFG, scenario=scenario)
    return dataclasses.replace(
        s, onset=onset, detection_delay=delay, detected=delay is not None, false_alarm_ticks=false_ticks
    )


def test_criteria_state_the_known_limit_and_fail_only_a_claim() -> None:
    slow_car = _score_with("oversteer-vehicle", 5.0, 0.84)
    crits = {c.name: c for c in criteria([slow_car])}
    limit = next(c for c in crits.values() if c.name.startswith("oversteer-vehicle"))
    assert limit.status == "known limit" and "840 ms" in limit.figure and "0.13 1/s" in limit.note
    assert limit.holds
    mu = _score_with("mu-split", 1.0, 0.12)
    mu_crit = next(c for c in criteria([mu]) if c.name.startswith("µ-split"))
    assert mu_crit.status == "not met" and not mu_crit.holds and "120 ms" in mu_crit.figure
    noisy = _score_with("s-bend", None, None, false_ticks=3)
    first = criteria([noisy])[0]
    assert first.status == "not met" and "s-bend seed 0: 3" in first.figure
    assert Criterion("x", "y", "z", "no data").holds


def test_bench_prints_no_fail_for_a_known_limit_and_check_follows_the_claims(capsys) -> None:  # type: ignore[no-untyped-def]
    rc = main(["bench", "--scenario", "oversteer-vehicle", "--offline", "--check"])
    out = capsys.readouterr().out
    assert "FAIL" not in out and "known limit" in out
    assert "oversteer-vehicle flagged after its critical speed" in out
    assert rc == 0
    rc = main(["bench", "--scenario", "mu-split", "--offline", "--check", "--mu-split-delay", "0.001"])
    out = capsys.readouterr().out
    assert rc == 1 and "| not met |" in out


def test_bench_events_are_the_cores_episodes_with_the_truth_beside_them() -> None:
    from cvsi_can.bench import run_offline

    drive = simulate_drive(CFG, "breakaway", seed=0)
    out = run_offline(drive, CFG)
    assert out.episodes
    s = score(drive.truth, out, CFG)
    unstable = np.isin(out.cvsi, [-1, 4, 5])
    starts = out.time[np.flatnonzero(unstable & ~np.concatenate(([False], unstable[:-1])))]
    assert [e.start for e in s.events] == pytest.approx(starts.tolist())
    assert [e.cvsi for e in s.events] == [int(ep.cvsi) for ep in out.episodes]
    assert [e.classes for e in s.events] == [tuple(int(c) for c in ep.classes) for ep in out.episodes]
    # the break-away itself: the truth was unstable there
    assert any(e.true_unstable and e.cvsi in (4, 5) for e in s.events)


# --------------------------------------------------------------------------- the monitor on the real car


def _bench(scenario: str, seed: int, **estimator: float) -> Score:
    drive = simulate_drive(CFG, scenario, seed=seed)
    monitor = run_profile(CFG, scenario, seed, ProfileSpread())
    if estimator:
        monitor = monitor.replace(estimator=dataclasses.replace(monitor.estimator, **estimator))
    return score_drive(drive, run_offline(drive, monitor), monitor, raw_reference=False)


@pytest.mark.parametrize("seed", [4, 9])
def test_a_hard_lane_change_on_the_real_car_raises_no_false_unstable_tick(seed: int) -> None:
    """ISO 3888-2 at its top level (8 m/s², seed mod 5 = 4) on the real car (tyre relaxation,
    column lag, sensor latency), the monitor's profile off it: the car stays stable (its truth)
    and the monitor says so.  The core of commit dfd8e5f raised 21 and 36 false unstable ticks
    on these two drives (the yaw lagging the steering read as −1, then 4 and 5; the sideslip
    swinging back read as a divergence); what each guard does on its own is in
    tests/test_classifier.py (a car later than its linear model, the swing back, a dying yaw)."""
    s = _bench("lane-change", seed)
    assert s.onset is None  # the truth: stable
    assert s.false_alarm_ticks == 0


def test_a_brake_in_turn_spin_is_flagged_within_150ms_of_5_degrees_sideslip() -> None:
    """Braking hard in a steady turn until the rear lets go (seed 0), on the real car with the
    profile off it: the monitor flags it within 150 ms after |β| passed 5° and before 10°."""
    s = _bench("brake-in-turn", 0)
    assert s.onset is not None and s.beta_delay is not None
    assert s.beta_delay <= 0.150
    assert s.flagged_before_spin


def test_a_sine_with_dwell_failing_fmvss_126_is_scored_by_the_standard() -> None:
    """A sine with dwell is scored by FMVSS 126's own criteria: a run that fails its lateral
    stability (here 42 % of the peak yaw rate 1 s after the completion of steer, COS = 3 s) is
    no stable drive even where the secant truth never diverges, and an unstable output while
    the car still yaws after COS (the yaw the standard fails it for) is no false tick.  One
    before COS still is; on a run that passes, every one is."""
    from cvsi_can.sim.fmvss import Fmvss126

    n = 500
    truth = dataclasses.replace(_truth([0] * n, [1.0] * n, [False] * n), steering_wheel_angle=np.zeros(n))
    failing = Fmvss126(-0.6, 0.42, 0.1, 1.9, False, False, 4.0)
    passing = Fmvss126(-0.6, -0.12, 0.0, 1.7, False, True, 3.5)
    window = (1.0, 3.0 + 1.75)
    after = [0] * 320 + [-1] * 30 + [0] * (n - 350)  # −1 from COS + 0.2 s
    before = [0] * 200 + [-1] * 10 + [0] * (n - 210)  # −1 in the first lobe, 1 s before COS
    s = score(truth, _outputs(after), CFG, fmvss=failing, flag_window=window)
    assert s.unstable_drive and s.fmvss_failed and s.onset is None
    assert s.false_alarm_ticks == 0 and s.flagged
    assert score(truth, _outputs(before), CFG, fmvss=failing, flag_window=window).false_alarm_ticks == 10
    p = score(truth, _outputs(after), CFG, fmvss=passing, flag_window=window)
    assert not p.unstable_drive and p.false_alarm_ticks == 30
    # where the car no longer yaws by ψ̇_thr the standard's failure is over: false again
    calm = dataclasses.replace(truth, yaw_rate=np.where(truth.time >= 3.0, 0.05, 0.3))
    assert score(calm, _outputs(after), CFG, fmvss=failing, flag_window=window).false_alarm_ticks == 30
