"""Simulated sensors: frames decode back (cantools) to the simulated values; CRC, counter, cycle times."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import cantools
import numpy as np
import pytest

from cvsi_can.cli import main
from cvsi_can.config import load_config
from cvsi_can.crc import e2e_crc
from cvsi_can.io.dbc import Decoder
from cvsi_can.sim import SensorParams, build_scenario, sensor_frames, simulate, simulate_drive

CFG = load_config(None, "default")
DB = cantools.database.load_file(CFG.signals.dbc)
KMH = 3.6


@pytest.fixture(scope="module")
def ramp_ideal():  # type: ignore[no-untyped-def]
    traj = simulate(build_scenario("ramp-steer", CFG.vehicle, seed=3, duration=6.0))
    return traj, sensor_frames(traj, CFG, SensorParams.ideal(), seed=3)


def _by_message(frames):  # type: ignore[no-untyped-def]
    out = defaultdict(list)
    for f in frames:
        out[DB.get_message_by_frame_id(f.arbitration_id).name].append(f)
    return out


def test_frames_decode_back_to_the_simulated_values_within_quantization(ramp_ideal) -> None:  # type: ignore[no-untyped-def]
    traj, frames = ramp_ideal
    p = traj.vehicle
    half = p.track_width / 2
    checked = defaultdict(int)
    for f in frames:
        msg = DB.get_message_by_frame_id(f.arbitration_id)
        sig = msg.decode(f.data, decode_choices=False)
        i = round(f.timestamp / traj.dt)  # ideal sensors: no jitter, the frame time is the sample time
        r, vx, vy = traj.yaw_rate[i], traj.vx[i], traj.vy[i]
        delta = traj.road_wheel_angle[i]  # after the steering lag and compliance
        if msg.name == "SteeringWheel":
            assert sig["SteeringWheelAngle"] == pytest.approx(
                math.degrees(traj.steering_wheel_angle[i]), abs=0.05 + 1e-9
            )
        elif msg.name == "ESP_Sensors":
            assert sig["YawRate"] == pytest.approx(math.degrees(r), abs=0.005 + 1e-9)
            assert sig["LateralAccel"] == pytest.approx(traj.lateral_accel[i], abs=0.0005 + 1e-9)
        elif msg.name == "WheelSpeeds":
            # the non-driven (front) wheels: velocity of the wheel centre along the wheel's heading
            fl = ((vx - r * half) * math.cos(delta) + (vy + p.cg_to_front_axle * r) * math.sin(delta)) * KMH
            fr = ((vx + r * half) * math.cos(delta) + (vy + p.cg_to_front_axle * r) * math.sin(delta)) * KMH
            assert sig["WheelSpeedFL"] == pytest.approx(fl, abs=0.025 + 1e-9)
            assert sig["WheelSpeedFR"] == pytest.approx(fr, abs=0.025 + 1e-9)
        checked[msg.name] += 1
    assert set(checked) == {"SteeringWheel", "ESP_Sensors", "WheelSpeeds"}


def test_cycle_times_are_the_dbcs(ramp_ideal) -> None:  # type: ignore[no-untyped-def]
    _traj, frames = ramp_ideal
    for name, fs in _by_message(frames).items():
        cycle = DB.get_message_by_name(name).cycle_time / 1000.0
        assert np.allclose(np.diff([f.timestamp for f in fs]), cycle, atol=2e-6)


def test_crc_in_byte_0_and_counter_wraps_15_to_0(ramp_ideal) -> None:  # type: ignore[no-untyped-def]
    _traj, frames = ramp_ideal
    for name, fs in _by_message(frames).items():
        msg = DB.get_message_by_name(name)
        counters = []
        for f in fs:
            assert f.data[0] == e2e_crc(msg.frame_id, f.data)
            counters.append(msg.decode(f.data)["Counter"])
        steps = np.diff(counters) % 16
        assert np.all(steps == 1)
        assert 15 in counters and 0 in counters


def test_the_products_decoder_accepts_every_frame() -> None:
    drive = simulate_drive(CFG, "slalom", seed=5, duration=3.0)
    dec = Decoder(CFG)
    n = sum(len(dec.decode(f.timestamp, f.arbitration_id, f.data, f.is_extended_id)) for f in drive.frames)
    assert not dec.rejections
    per_message = {"SteeringWheel": 1, "ESP_Sensors": 2, "WheelSpeeds": 4}  # quantities each carries
    assert n == sum(per_message[DB.get_message_by_frame_id(f.arbitration_id).name] for f in drive.frames)


def test_wheel_speeds_differ_by_yaw_rate_times_track(ramp_ideal) -> None:  # type: ignore[no-untyped-def]
    traj, frames = ramp_ideal
    msg = DB.get_message_by_name("WheelSpeeds")
    for f in frames:
        if f.arbitration_id != msg.frame_id or f.timestamp < 2.0:
            continue
        s = msg.decode(f.data)
        i = round(f.timestamp / traj.dt)
        # left turn: the inner (left) wheels are slower; rear difference = ψ̇ · track (constant
        # speed: the drive slip of the rear axle is a fraction of a per cent)
        assert s["WheelSpeedRL"] < s["WheelSpeedRR"]
        diff = traj.yaw_rate[i] * CFG.vehicle.track_width
        assert (s["WheelSpeedRR"] - s["WheelSpeedRL"]) / KMH == pytest.approx(diff, abs=0.05 / KMH + 0.01 * diff)


def test_yaw_rate_offset_and_noise_are_what_was_asked() -> None:
    traj = simulate(build_scenario("straight", CFG.vehicle, seed=0, duration=6.0))
    sensors = SensorParams()
    frames = sensor_frames(traj, CFG, sensors, seed=11)
    msg = DB.get_message_by_name("ESP_Sensors")
    err = []
    for f in frames:
        if f.arbitration_id == msg.frame_id:
            i = round(f.timestamp / traj.dt)
            err.append(math.radians(msg.decode(f.data)["YawRate"]) - traj.yaw_rate[i])
    e = np.asarray(err)
    assert np.mean(e) == pytest.approx(math.radians(0.4), abs=math.radians(0.05))
    assert np.std(e) == pytest.approx(sensors.yaw_rate_noise, rel=0.15)


def test_toyota_profile_frames_decode_with_the_products_decoder() -> None:
    cfg = load_config(None, "toyota-rav4")
    drive = simulate_drive(cfg, "circle", seed=2, duration=3.0)
    dec = Decoder(cfg)
    samples = [s for f in drive.frames for s in dec.decode(f.timestamp, f.arbitration_id, f.data)]
    assert not dec.rejections
    last = {s.quantity: s for s in samples}
    i = round(last["steering_wheel_angle"].timestamp / drive.trajectory.dt)
    # steering: 1.5 deg coarse + 0.1 deg fine signals summed
    assert last["steering_wheel_angle"].value == pytest.approx(
        drive.trajectory.steering_wheel_angle[i], abs=math.radians(0.1) + 4 * SensorParams().steering_wheel_angle_noise
    )
    # ACCEL_Y is positive to the right on the bus: the profile's sign flips it back
    assert np.sign(last["lateral_accel"].value) == np.sign(drive.trajectory.lateral_accel[i])


def test_simulate_cli_writes_log_and_truth(tmp_path: Path) -> None:
    log, truth = tmp_path / "d.log", tmp_path / "t.csv"
    rc = main(
        ["simulate", "--scenario", "straight", "--duration", "1", "--seed", "4", "-o", str(log), "--truth", str(truth)]
    )
    assert rc == 0
    lines = log.read_text().splitlines()
    assert lines[0].startswith("(") and " vcan0 " in lines[0] and "#" in lines[0]
    assert truth.read_text().splitlines()[0] == (
        "time,cvsi_true,vch2_true,speed,steering_wheel_angle,yaw_rate,lateral_accel,beta"
    )
    assert len(truth.read_text().splitlines()) == 102
    assert not list(tmp_path.glob(".*.part"))  # atomic writes leave no temp files


def test_simulate_cli_rejects_a_bad_duration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--scenario", "straight", "--duration", "-2", "-o", str(tmp_path / "x.log")]) == 2
    assert "--duration" in capsys.readouterr().err
    assert not (tmp_path / "x.log").exists()


def test_stalls_deliver_the_delayed_frames_in_one_burst() -> None:
    traj = simulate(build_scenario("straight", CFG.vehicle, seed=0, duration=5.0))
    clean = sensor_frames(traj, CFG, SensorParams(stalls=0), seed=9)
    stalled = sensor_frames(traj, CFG, SensorParams(stalls=3, stall_duration=0.05), seed=9)
    assert [f.data for f in clean] == [f.data for f in stalled]  # same frames, same order
    t_clean = np.array([f.timestamp for f in clean])
    t_stall = np.array([f.timestamp for f in stalled])
    assert np.all(np.diff(t_stall) >= 0)
    moved = t_stall != t_clean
    assert moved.any() and np.all(t_stall[moved] > t_clean[moved])
    assert np.max(t_stall - t_clean) <= 0.05 + 1e-6
    # each burst: several frames sharing one arrival time
    _, counts = np.unique(t_stall[moved], return_counts=True)
    assert len(counts) == 3 and np.all(counts >= 5)
