"""Bench scoring on synthetic truth/output sequences, the offline runner and the real-time bench."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvsi_can.bench import (
    CLASSES,
    Outputs,
    acceptable,
    class_table,
    eq12_reference,
    format_table,
    run_offline,
    run_realtime,
    score,
    summary_table,
)
from cvsi_can.cli import main
from cvsi_can.config import load_config
from cvsi_can.sim import NOT_AVAILABLE, Truth, simulate_drive

CFG = load_config(None, "default")
RATE = CFG.loop.rate
NA = NOT_AVAILABLE


def _truth(
    classes: list[int],
    *,
    diverging: list[bool] | None = None,
    q: list[float] | None = None,
    swa: float = 0.5,
    yaw: float = 0.2,
    speed: float = 15.0,
    quasi: bool = True,
) -> Truth:
    n = len(classes)
    qs = np.asarray(q if q is not None else [0.36] * n, dtype=float)
    div = np.asarray(diverging if diverging is not None else [c in (-1, 5) for c in classes])
    return Truth(
        time=np.arange(n) / RATE,
        cvsi=np.asarray(classes, dtype=np.int64),
        vch2=np.full(n, 625.0),
        q=qs,
        q_kinematic=qs.copy(),
        speed=np.full(n, speed),
        steering_wheel_angle=np.full(n, swa),
        yaw_rate=np.full(n, yaw),
        lateral_accel=np.full(n, speed * yaw),
        beta=np.zeros(n),
        quasi_steady=np.full(n, quasi),
        diverging=div,
    )


def _outputs(classes: list[int], lag: float = 0.0) -> Outputs:
    return Outputs(np.arange(len(classes)) / RATE + lag, np.asarray(classes, dtype=np.int64))


def test_perfect_output_scores_perfectly() -> None:
    truth = _truth([1] * 50 + [5] * 20 + [1] * 30)
    s = score(truth, _outputs(truth.cvsi.tolist()), CFG)
    assert s.agreement == 1.0 and s.quasi_steady_agreement == 1.0
    assert s.false_alarm_ticks == 0 and s.false_alarm_events == 0
    assert s.onset == pytest.approx(0.5)
    assert s.detection_delay == 0.0 and s.detected
    assert s.precision(5) == 1.0 and s.recall(5) == 1.0 and s.recall(1) == 1.0
    assert math.isnan(s.precision(3))


def test_false_alarm_delay_precision_and_recall_by_hand() -> None:
    truth = _truth([1] * 50 + [5] * 20 + [1] * 230)
    out = [1] * 300
    out[10] = out[11] = 5  # one false event of two ticks, far from the true instability
    out[250] = 4  # another, 1.8 s after the recovery: outside the 1 s grace
    for k in range(57, 75):  # detected 70 ms late, held 50 ms past the recovery (grace)
        out[k] = 5
    out[40] = 0  # a plain misclassification
    s = score(truth, _outputs(out), CFG)
    assert s.false_alarm_ticks == 3 and s.false_alarm_events == 2
    assert s.detection_delay == pytest.approx(0.07)
    assert s.truly_unstable_ticks == 20
    # class 5: 18 outputs, 13 of them right (57..69); truth 20 ticks
    assert s.precision(5) == pytest.approx(13 / 20)
    assert s.recall(5) == pytest.approx(13 / 20)
    assert s.precision(4) == 0.0
    assert s.recall(1) == pytest.approx((230 + 50 - 2 - 1 - 1 - 5) / 280)
    assert s.agreement == pytest.approx((300 - 2 - 1 - 1 - 7 - 5) / 300)
    i1 = CLASSES.index(1)
    assert int(s.confusion[i1, CLASSES.index(0)]) == 1


def test_not_available_output_is_a_miss_and_not_an_alarm() -> None:
    truth = _truth([1] * 100)
    s = score(truth, _outputs([NA] * 10 + [1] * 90), CFG)
    assert s.agreement == pytest.approx(0.9)
    assert s.false_alarm_ticks == 0
    assert s.recall(1) == pytest.approx(0.9)


def test_missed_instability_and_early_flag() -> None:
    truth = _truth([1] * 100 + [5] * 50 + [1] * 50)
    missed = score(truth, _outputs([1] * 200), CFG)
    assert missed.onset == pytest.approx(1.0) and not missed.detected and missed.detection_delay is None
    early = [1] * 200
    for k in range(90, 150):
        early[k] = 4  # 100 ms before the onset: within the 200 ms grace, not a false alarm
    s = score(truth, _outputs(early), CFG)
    assert s.detection_delay == pytest.approx(-0.1)
    assert s.false_alarm_ticks == 0


def test_outputs_are_matched_to_the_last_truth_tick_at_or_before_them() -> None:
    truth = _truth([1] * 50 + [5] * 50)
    # the monitor's ticks are 3 ms after the truth's: same classes, same agreement
    s = score(truth, _outputs(truth.cvsi.tolist(), lag=0.003), CFG)
    assert s.agreement == 1.0 and s.detection_delay == pytest.approx(0.003)


def test_tolerance_accepts_the_neighbour_class_only_at_a_band_edge() -> None:
    # q = 0.105: class 1 (q > ε = 0.1) but within 5 % of (1 + q) of the neutral band
    truth = _truth([1, 1, 1], q=[0.105, 0.105, 0.6])
    out = np.array([2, 3, 2])
    ok = acceptable(truth, out, CFG, np.arange(3))
    assert ok.tolist() == [True, False, False]
    s = score(truth, _outputs(out.tolist()), CFG)
    assert s.agreement == 0.0 and s.agreement_tolerant == pytest.approx(1 / 3)


def test_eq12_reference_raises_mu_split_on_any_straight_yaw() -> None:
    # straight steering, yaw above ψ̇_thr: the bare Table 2 says -1 whatever the cause
    truth = _truth([0, 0, 0], swa=0.0, yaw=0.15)
    assert eq12_reference(truth, CFG).tolist() == [-1, -1, -1]
    slow = _truth([0, 0], swa=0.0, yaw=0.15, speed=1.0)
    assert eq12_reference(slow, CFG).tolist() == [NA, NA]


def test_tables_name_every_drive_and_class() -> None:
    truth = _truth([1] * 50 + [5] * 50)
    s = score(truth, _outputs(truth.cvsi.tolist()), CFG, scenario="demo", seed=3)
    table = format_table([s])
    assert "| demo | 3 |" in table and "delay ms" in table
    ct = class_table([s])
    assert all(f"| {c} |" in ct for c in CLASSES)
    missed = score(truth, _outputs([1] * 100), CFG, scenario="demo", seed=4)
    summary = summary_table([s, missed])
    assert "| demo | 2 | 200 |" in summary and "0 / 0, 1 missed" in summary


def test_offline_run_on_a_straight_drive_is_quiet() -> None:
    drive = simulate_drive(CFG, "straight", seed=1, duration=3.0)
    outputs = run_offline(drive, CFG)
    assert outputs.time.size == pytest.approx(drive.duration * RATE, abs=2)
    late = outputs.time > 0.5
    assert np.all(outputs.cvsi[late] == 0)
    s = score(drive.truth, outputs, CFG, scenario="straight")
    assert s.false_alarm_ticks == 0 and s.agreement > 0.95


def test_realtime_bench_on_the_virtual_bus() -> None:
    drive = simulate_drive(CFG, "straight", seed=2, duration=1.5)
    outputs, stats = run_realtime(drive, CFG)
    assert stats.frames_sent == len(drive.frames)
    # every CVSI_Status the daemon put on the bus decodes: CRC right, counter +1 per frame
    assert stats.crc_errors == 0 and stats.counter_errors == 0
    valid = outputs.cvsi != NA
    # the frames reached the daemon (Valid needs fresh inputs from the bus) and its classes are the
    # straight drive's; before the car's first frame nothing can be valid
    assert valid.any()
    assert set(outputs.cvsi[valid].tolist()) == {0}
    assert np.all(outputs.time[valid] >= drive.frames[0].timestamp)
    s = score(drive.truth, outputs, CFG, scenario="straight", realtime=stats.summary())
    assert s.false_alarm_ticks == 0


def test_table_shows_the_realtime_figures_it_is_given() -> None:
    truth = _truth([1] * 20)
    rt = {
        "latency_median": 0.004,
        "latency_p99": 0.009,
        "jitter_std": 0.0002,
        "jitter_max": 0.0031,
        "lateness_p99": 0.00015,
    }
    s = score(truth, _outputs([1] * 20), CFG, scenario="demo", realtime=rt)
    row = format_table([s]).splitlines()[2]
    assert row.endswith("| 4/9 | 0.20/3.10 | 0.15 |")
    assert "latency" not in format_table([score(truth, _outputs([1] * 20), CFG)])


def test_bench_cli_offline_writes_markdown(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    md = tmp_path / "acc.md"
    rc = main(["bench", "--scenario", "mu-split", "--offline", "--markdown", str(md)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "| mu-split | 0 |" in out and md.read_text().strip() == out.strip()


def test_bench_cli_rejects_unknown_scenario(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["bench", "--scenario", "nope", "--offline"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def test_offline_runner_gives_what_cvsi_can_replay_gives(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import csv

    from cvsi_can.sim import write_log

    drive = simulate_drive(CFG, "breakaway", seed=0, duration=5.0)
    log, out_csv = tmp_path / "b.log", tmp_path / "b.csv"
    write_log(log, drive.frames)
    assert main(["replay", str(log), "--csv", str(out_csv)]) == 0
    with out_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    replayed = [int(r["cvsi"]) if r["valid"] == "1" else NA for r in rows]
    ours = run_offline(drive, CFG)
    assert replayed == ours.cvsi.tolist()
    assert [float(r["time"]) for r in rows] == pytest.approx(ours.time.tolist(), abs=1e-6)
