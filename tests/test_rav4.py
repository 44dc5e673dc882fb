"""The real RAV4 recording decodes with the toyota-rav4 profile to plausible, ISO 8855 values.

Data: comma2k19 (comma.ai), MIT licence; see tests/files/rav4/README.md.  The physics checks
use relations independent of the decoder: a = v·ψ̇ in steady cornering, and the wheel-speed
difference across the axle, (v_right - v_left)/track ≈ ψ̇, which fixes the absolute sign.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cvsi_can.config import load_config
from cvsi_can.io.dbc import Decoder

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "tests" / "files" / "rav4" / "rav4-comma2k19-seg40.log"
DEG = math.pi / 180.0



def read_candump(path: Path) -> list[tuple[float, int, bool, bytes]]:
    """Minimal candump -L reader for this test: ``(ts) iface ID#DATA``."""
    frames = []
    with path.open() as fh:
        for line in fh:
            ts, _iface, frame = line.split()
            fid, data = frame.split("#")
            frames.append((float(ts.strip("()")), int(fid, 16), len(fid) > 3, bytes.fromhex(data)))
    return frames


@pytest.fixture(scope="module")
def frames() -> list[tuple[float, int, bool, bytes]]:
    return read_candump(LOG)


@pytest.fixture(scope="module")
def decoded(frames: list[tuple[float, int, bool, bytes]]) -> tuple[Decoder, dict[str, np.ndarray]]:
    dec = Decoder(load_config(None, "toyota-rav4"))
    series: dict[str, list[tuple[float, float]]] = {}
    for t, fid, ext, data in frames:
        for s in dec.decode(t, fid, data, ext):
            series.setdefault(s.quantity, []).append((s.timestamp, s.value))
    return dec, {q: np.array(v) for q, v in series.items()}


def lowpass(x: np.ndarray, dt: float, tau: float = 0.3) -> np.ndarray:
    a = dt / tau
    y = np.empty_like(x)
    acc = x[0]
    for k, v in enumerate(x):
        acc += a * (v - acc)
        y[k] = acc
    return y


@pytest.fixture(scope="module")
def grid(decoded: tuple[Decoder, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    _, s = decoded
    t0 = max(v[0, 0] for v in s.values()) + 0.05
    t1 = min(v[-1, 0] for v in s.values()) - 0.05
    t = np.arange(t0, t1, 0.01)
    g = {q: lowpass(np.interp(t, v[:, 0], v[:, 1]), 0.01) for q, v in s.items()}
    g["speed"] = 0.25 * (g["wheel_speed_fl"] + g["wheel_speed_fr"] + g["wheel_speed_rl"] + g["wheel_speed_rr"])
    return g


def test_every_sample_decodes_without_rejection(decoded: tuple[Decoder, dict[str, np.ndarray]]) -> None:
    dec, s = decoded
    assert dec.frame_ids == frozenset({0x24, 0x25, 0xAA})
    assert not dec.rejections
    assert set(s) == {
        "steering_wheel_angle",
        "wheel_speed_fl",
        "wheel_speed_fr",
        "wheel_speed_rl",
        "wheel_speed_rr",
        "yaw_rate",
        "lateral_accel",
    }
    for v in s.values():
        assert len(v) == 4974  # every frame of the three messages, 60 s at ~83 Hz
        assert np.isfinite(v[:, 1]).all()


def test_values_are_in_the_readme_ranges(decoded: tuple[Decoder, dict[str, np.ndarray]]) -> None:
    _, s = decoded
    for w in ("fl", "fr", "rl", "rr"):
        v = s[f"wheel_speed_{w}"][:, 1]
        assert 7.5 < v.min() < 10.0 and 18.0 < v.max() < 20.5
    yaw = s["yaw_rate"][:, 1] / DEG
    assert np.abs(yaw).max() < 3.0 and yaw.min() < -1.5  # README: within ±2.3 deg/s
    swa = s["steering_wheel_angle"][:, 1] / DEG
    assert np.abs(swa).max() <= 5.0 and swa.min() < -3.0
    # STEER_FRACTION is summed: the angle is resolved to 0.1 deg, not 1.5 deg
    steps = np.round(np.unique(swa) * 10) / 10
    assert np.any(np.abs(np.remainder(steps, 1.5)) > 0.05)


def test_steering_and_yaw_share_the_sign_in_turns(grid: dict[str, np.ndarray]) -> None:
    swa, yaw = grid["steering_wheel_angle"], grid["yaw_rate"]
    offset = np.median(yaw[np.abs(swa) < 0.5 * DEG])
    # a gentle commute: steering beyond 1 deg and yaw 0.3 deg/s off the sensor offset is a turn
    turning = (np.abs(swa) > 1.0 * DEG) & (np.abs(yaw - offset) > 0.3 * DEG)
    assert turning.sum() > 200
    agree = np.mean(np.sign(swa[turning]) == np.sign(yaw[turning] - offset))
    assert agree > 0.95
    assert np.corrcoef(swa, yaw)[0, 1] > 0.8


def test_yaw_rate_offset_is_the_readme_one(grid: dict[str, np.ndarray]) -> None:
    straight = np.abs(grid["steering_wheel_angle"]) < 0.5 * DEG
    assert -0.6 * DEG < np.median(grid["yaw_rate"][straight]) < -0.2 * DEG


def test_lateral_accel_is_v_times_yaw_rate_after_the_sign_flip(grid: dict[str, np.ndarray]) -> None:
    v_psi = grid["speed"] * grid["yaw_rate"]
    ay = grid["lateral_accel"]
    slope, intercept = np.polyfit(v_psi, ay, 1)
    assert np.corrcoef(v_psi, ay)[0, 1] > 0.6
    assert 0.8 < slope < 1.25  # unflipped it would be about -1
    assert abs(intercept) < 0.5


def test_absolute_sign_from_the_wheel_speeds(grid: dict[str, np.ndarray]) -> None:
    """In a left turn the right wheels run faster: ISO 8855 yaw rate ≈ (v_R - v_L) / track."""
    track = load_config(None, "toyota-rav4").vehicle.track_width
    wheel_yaw = (grid["wheel_speed_rr"] - grid["wheel_speed_rl"]) / track
    assert np.corrcoef(wheel_yaw, grid["yaw_rate"])[0, 1] > 0.5
    assert np.corrcoef(wheel_yaw, grid["steering_wheel_angle"])[0, 1] > 0.5
    assert np.corrcoef(wheel_yaw, grid["lateral_accel"])[0, 1] > 0.4


def test_profile_vch_agrees_with_the_recording(grid: dict[str, np.ndarray]) -> None:
    """Eq. 9 fitted to the drive (ψ̇ = G·ψ̇_kin + offset) against Eq. 11 from the profile."""
    veh = load_config(None, "toyota-rav4").vehicle
    l = veh.wheelbase  # noqa: E741
    v = grid["speed"]
    kin = v * grid["steering_wheel_angle"] / (veh.steering_ratio * l)
    gain, _offset = np.linalg.lstsq(np.c_[kin, np.ones_like(kin)], grid["yaw_rate"], rcond=None)[0]
    vch2_fit = np.mean(v**2) / (1.0 / gain - 1.0)
    cf, cr = veh.front_cornering_stiffness, veh.rear_cornering_stiffness
    vch2_model = cf * cr * l**2 / (veh.mass * (cr * veh.cg_to_rear_axle - cf * veh.cg_to_front_axle))
    assert 0.0 < gain < 1.0  # understeer
    assert vch2_model == pytest.approx(vch2_fit, rel=0.25)


def test_vectorized_decode_equals_per_frame_on_the_recording(
    frames: list[tuple[float, int, bool, bytes]], decoded: tuple[Decoder, dict[str, np.ndarray]]
) -> None:
    _, s = decoded
    dec = Decoder(load_config(None, "toyota-rav4"))
    for fid in sorted(dec.frame_ids):
        sel = [f for f in frames if f[1] == fid]
        t = np.array([f[0] for f in sel])
        p = np.frombuffer(b"".join(f[3] for f in sel), np.uint8).reshape(-1, 8)
        for q, (tq, vq) in dec.decode_arrays(fid, t, p).items():
            assert np.array_equal(tq, s[q][:, 0])
            assert np.array_equal(vq, s[q][:, 1])  # bit-identical: replay == daemon
    assert not dec.rejections
