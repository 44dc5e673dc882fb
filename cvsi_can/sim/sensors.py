"""The simulated car's sensors on its bus: frames encoded through the profile's DBC.

Each input message of the profile is sent at its DBC cycle time (``GenMsgCycleTime``; 10 ms
when the DBC gives none) with a seeded phase and a small timestamp jitter.  Values are
what real sensors deliver:

* steering wheel angle, yaw rate, lateral acceleration: true value + offset + white noise;
  yaw rate and lateral acceleration through the sensor cluster's low-pass (group delay), and
  every value as old as its ECU's processing and the bus make it (``*_latency``);
* wheel speeds from kinematics — each wheel's velocity along its heading (yaw rate and
  track width make inner and outer wheels differ, the front wheels see the steering and the
  side-slip) times (1 + longitudinal slip: ABS braking slip under the brakes, drive slip on
  the driven axle);
* quantization by the DBC itself (cantools rounds to the signal's scale), saturation at the
  signal's [min|max];
* the profile's ``SignalSource`` mapping: unit, ISO sign, summed parts, separate sign bit;
* ``Counter`` (+1 per frame, wraps 15 → 0) and ``CRC`` (docs/method.md §7, byte 0, data ID = CAN ID)
  where a message has the profile's ``counter_signal`` / ``crc_signal``; a Toyota-style
  ``CHECKSUM`` in the last byte (opendbc's scheme) is filled too.

Deterministic for a given ``seed``.  Timestamps are whole microseconds (candump's resolution),
so a log written from these frames replays exactly the same timeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..config import Config
from ..crc import e2e_crc
from ..io.dbc import load_dbc, unit_factor
from ..params import meta
from .tyres import GRAVITY
from .vehicle import Trajectory

__all__ = [
    "DEFAULT_CYCLE_TIME",
    "Frame",
    "SensorError",
    "SensorParams",
    "delayed",
    "lowpass2",
    "sensor_frames",
    "sensor_values",
]

FloatArray = npt.NDArray[np.float64]
_DEG = math.pi / 180.0
DEFAULT_CYCLE_TIME = 0.010  # s, for a DBC message without GenMsgCycleTime
_ABS_SLIP = 0.10  # longitudinal slip of a wheel braking at the peak of its friction
_SLIP_STIFFNESS = 20.0  # longitudinal force per unit slip and unit normal load


class SensorError(ValueError):
    """The profile's DBC cannot carry the simulated values (names the message and signal)."""


class Frame(NamedTuple):
    timestamp: float
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False


@dataclass(frozen=True)
class SensorParams:
    """Sensor imperfections (SI).  Defaults: a production ESC sensor cluster and ABS."""

    steering_wheel_angle_noise: float = field(default=0.1 * _DEG, metadata=meta("white noise σ", "rad"))
    steering_wheel_angle_offset: float = field(default=0.0, metadata=meta("constant offset", "rad"))
    yaw_rate_noise: float = field(default=0.2 * _DEG, metadata=meta("white noise σ", "rad/s"))
    yaw_rate_offset: float = field(default=0.4 * _DEG, metadata=meta("constant offset (sensor bias)", "rad/s"))
    lateral_accel_noise: float = field(default=0.05, metadata=meta("white noise σ", "m/s^2"))
    lateral_accel_offset: float = field(default=0.0, metadata=meta("constant offset", "m/s^2"))
    wheel_speed_noise: float = field(default=0.05 / 3.6, metadata=meta("white noise σ per wheel", "m/s"))
    timestamp_jitter: float = field(default=0.0002, metadata=meta("σ of the frame timestamps", "s"))
    stalls: int = field(
        default=0,
        metadata=meta(
            "input stalls per drive: every frame due within a stall arrives at its end, in one burst "
            "(a gateway or a loaded sender hiccups); placed at random from 1 s to 1 s before the end"
        ),
    )
    stall_duration: float = field(default=0.05, metadata=meta("length of one stall", "s"))
    inertial_filter_cutoff: float = field(
        default=15.0,
        metadata=meta(
            "cut-off of the sensor cluster's 2nd-order Butterworth low-pass on yaw rate and lateral "
            "acceleration (group delay √2/(2π f_c) ≈ 15 ms at 15 Hz); 0 = none",
            "Hz",
        ),
    )
    inertial_latency: float = field(
        default=0.020, metadata=meta("age of the yaw rate and lateral acceleration when their frame is sent", "s")
    )
    steering_latency: float = field(
        default=0.010, metadata=meta("age of the steering wheel angle when its frame is sent", "s")
    )
    wheel_speed_latency: float = field(
        default=0.020, metadata=meta("age of the wheel speeds when their frame is sent (ABS processing)", "s")
    )

    @staticmethod
    def ideal() -> SensorParams:
        """No noise, offset, jitter, filter or latency: the frames carry the true values (quantized only)."""
        return SensorParams(
            steering_wheel_angle_noise=0.0,
            steering_wheel_angle_offset=0.0,
            yaw_rate_noise=0.0,
            yaw_rate_offset=0.0,
            lateral_accel_noise=0.0,
            lateral_accel_offset=0.0,
            wheel_speed_noise=0.0,
            timestamp_jitter=0.0,
            inertial_filter_cutoff=0.0,
            inertial_latency=0.0,
            steering_latency=0.0,
            wheel_speed_latency=0.0,
        )


def lowpass2(x: FloatArray, cutoff: float, dt: float) -> FloatArray:
    """2nd-order Butterworth low-pass (bilinear transform, pre-warped), started at rest on x[0].

    Its group delay at low frequency is √2 / (2π f_c): what a sensor cluster's anti-alias and
    smoothing filter costs before the value is even put on the bus.
    """
    if cutoff <= 0.0 or x.size == 0:
        return x.copy()
    wc = math.tan(math.pi * cutoff * dt)
    k1 = math.sqrt(2.0) * wc
    k2 = wc * wc
    a0 = k2 + k1 + 1.0
    b0 = k2 / a0
    b1 = 2.0 * b0
    a1 = 2.0 * (k2 - 1.0) / a0
    a2 = (k2 - k1 + 1.0) / a0
    out = np.empty_like(x)
    xs = x.tolist()
    x1 = x2 = y1 = y2 = xs[0]
    for i, xi in enumerate(xs):
        y = b0 * xi + b1 * x1 + b0 * x2 - a1 * y1 - a2 * y2
        out[i] = y
        x2, x1, y2, y1 = x1, xi, y1, y
    return out


def delayed(x: FloatArray, latency: float, dt: float) -> FloatArray:
    """``x`` as it was ``latency`` seconds earlier (held at x[0] before the start)."""
    d = round(latency / dt)
    if d <= 0:
        return x
    return np.concatenate((np.full(min(d, x.size), x[0]), x[: max(x.size - d, 0)]))


def _wheel_speeds(traj: Trajectory) -> dict[str, FloatArray]:
    p = traj.vehicle
    half = 0.5 * p.track_width
    delta = traj.road_wheel_angle
    r, vx, vy = traj.yaw_rate, traj.vx, traj.vy
    lat_front = vy + p.cg_to_front_axle * r
    c, s = np.cos(delta), np.sin(delta)
    long_ = {
        "fl": (vx - r * half) * c + lat_front * s,
        "fr": (vx + r * half) * c + lat_front * s,
        "rl": vx - r * half,
        "rr": vx + r * half,
    }
    # braking wheels run slower: slip grows with the share of their friction the brake uses
    brake_slip = -_ABS_SLIP * traj.brake
    fzf, fzr = traj.fz_front, traj.fz_rear
    drive = np.where(traj.brake > 0.0, 0.0, np.maximum(traj.drive_accel, 0.0)) * p.mass
    axle = {"front": ("fl", "fr"), "rear": ("rl", "rr"), "all": ("fl", "fr", "rl", "rr")}[p.driven_axle]
    driven_load = {"front": fzf, "rear": fzr, "all": fzf + fzr}[p.driven_axle]
    drive_slip = drive / (_SLIP_STIFFNESS * driven_load)
    out = {}
    for w, v in long_.items():
        slip = brake_slip + (drive_slip if w in axle else 0.0)
        out[f"wheel_speed_{w}"] = np.abs(v) * (1.0 + slip)
    return out


def sensor_values(traj: Trajectory, sensors: SensorParams, rng: np.random.Generator) -> dict[str, FloatArray]:
    """True-plus-imperfection values of every quantity on the integration grid (SI, ISO 8855).

    The noise is drawn per grid sample, so a frame's value is the sample at its nominal time.
    """
    n = traj.t.size
    dt = traj.dt

    def noisy(x: FloatArray, sigma: float, offset: float) -> FloatArray:
        # the noise is the sensor's output noise (after its filter), as a bus log shows it
        return x + offset + (rng.normal(0.0, sigma, n) if sigma > 0.0 else 0.0)

    def inertial(x: FloatArray) -> FloatArray:
        return delayed(lowpass2(x, sensors.inertial_filter_cutoff, dt), sensors.inertial_latency, dt)

    vals = {
        "steering_wheel_angle": noisy(
            delayed(traj.steering_wheel_angle, sensors.steering_latency, dt),
            sensors.steering_wheel_angle_noise,
            sensors.steering_wheel_angle_offset,
        ),
        "yaw_rate": noisy(inertial(traj.yaw_rate), sensors.yaw_rate_noise, sensors.yaw_rate_offset),
        "lateral_accel": noisy(inertial(traj.lateral_accel), sensors.lateral_accel_noise, sensors.lateral_accel_offset),
    }
    for q, v in _wheel_speeds(traj).items():
        vals[q] = np.maximum(noisy(delayed(v, sensors.wheel_speed_latency, dt), sensors.wheel_speed_noise, 0.0), 0.0)
    # not inputs of the monitor, but a realistic bus carries them
    vals["_steering_wheel_rate"] = traj.steering_wheel_rate
    vals["_longitudinal_accel"] = traj.longitudinal_accel
    return vals


# DBC signals outside the profile that the simulator fills when it knows them: name -> (value key, unit -> factor)
_EXTRAS: dict[str, tuple[str, dict[str, float]]] = {
    "steeringwheelspeed": ("_steering_wheel_rate", {"deg/s": _DEG, "rad/s": 1.0}),
    "longitudinalaccel": ("_longitudinal_accel", {"m/s^2": 1.0, "m/s2": 1.0, "g": GRAVITY}),
}


@dataclass
class _Part:
    signal: Any
    quantity: str
    factor: float  # bus value * factor = SI (ISO)
    role: str  # "value", "sum", "sign"
    negative_raw: int = 1


@dataclass
class _MessageJob:
    message: Any
    parts: list[_Part]
    cycle: float
    counter: Any | None
    crc: Any | None
    toyota_checksum: bool = False


def _jobs(config: Config) -> list[_MessageJob]:
    sig = config.signals
    jobs: dict[tuple[str, str], _MessageJob] = {}
    for q, src in sig.sources.items():
        dbc_path = src.dbc or sig.dbc
        db = load_dbc(dbc_path, key=f"signals.{q}.dbc" if src.dbc else "signals.dbc")
        try:
            msg = db.get_message_by_name(src.message)
        except KeyError:
            raise SensorError(f"{dbc_path}: no message {src.message!r} (signals.{q}.message)") from None
        if msg.is_multiplexed():
            raise SensorError(f"{dbc_path}: message {msg.name} is multiplexed; the simulator cannot send it")
        job = jobs.get((dbc_path, msg.name))
        if job is None:
            cycle = float(msg.cycle_time) / 1000.0 if msg.cycle_time else DEFAULT_CYCLE_TIME
            counter = _find(msg, sig.counter_signal)
            crc = _find(msg, sig.crc_signal)
            if crc is not None and (crc.start != 0 or crc.length != 8 or crc.byte_order != "little_endian"):
                raise SensorError(f"{dbc_path}: {msg.name}.{crc.name} is not byte 0, where docs/method.md §7 puts it")
            chk = _find(msg, "CHECKSUM")
            toyota = (
                chk is not None
                and chk.length == 8
                and chk.byte_order == "big_endian"
                and chk.start == 8 * msg.length - 1
            )
            job = _MessageJob(msg, [], cycle, counter, crc, toyota)
            jobs[(dbc_path, msg.name)] = job
        factor = src.sign * unit_factor(q, src.unit, config.vehicle.tyre_radius)
        for i, name in enumerate(src.signal):
            s = _find(msg, name)
            if s is None:
                raise SensorError(f"{dbc_path}: message {msg.name} has no signal {name!r} (signals.{q}.signal)")
            job.parts.append(_Part(s, q, factor, "value" if i == 0 else "sum"))
        if src.sign_signal:
            s = _find(msg, src.sign_signal)
            if s is None:
                raise SensorError(f"{dbc_path}: message {msg.name} has no signal {src.sign_signal!r}")
            job.parts.append(_Part(s, q, factor, "sign", src.sign_negative_value))
    return list(jobs.values())


def _toyota_checksum(frame_id: int, data: bytearray) -> int:
    """Toyota's last-byte checksum: (ID high + ID low + length + bytes 0..n-2) mod 256."""
    return ((frame_id >> 8) + (frame_id & 0xFF) + len(data) + sum(data[:-1])) & 0xFF


def _find(msg: Any, name: str) -> Any | None:
    if not name:
        return None
    for s in msg.signals:
        if s.name == name:
            return s
    return None


def _clip(signal: Any, value: float) -> float:
    lo, hi = signal.minimum, signal.maximum
    if lo is not None and value < lo:
        value = float(lo)
    if hi is not None and value > hi:
        value = float(hi)
    return value


def _fill(job: _MessageJob, values: dict[str, FloatArray], i: int) -> dict[str, float]:
    out: dict[str, float] = {}
    by_q: dict[str, list[_Part]] = {}
    for part in job.parts:
        by_q.setdefault(part.quantity, []).append(part)
    for q, parts in by_q.items():
        si = float(values[q][i])
        bus = si / parts[0].factor
        sign_part = next((pt for pt in parts if pt.role == "sign"), None)
        if sign_part is not None:
            neg = bus < 0.0
            raw = sign_part.negative_raw
            out[sign_part.signal.name] = raw if neg else (1 - raw if raw in (0, 1) else 0)
            bus = abs(bus)
        summands = [pt for pt in parts if pt.role != "sign"]
        # the first signal takes the value at its resolution, the next ones the remainder
        for k, pt in enumerate(summands):
            if k == len(summands) - 1:
                v = _clip(pt.signal, bus)
            else:
                v = _clip(pt.signal, round(bus / pt.signal.scale) * pt.signal.scale)
            out[pt.signal.name] = v
            bus -= v
    for s in job.message.signals:
        if s.name in out or s is job.counter or s is job.crc:
            continue
        extra = _EXTRAS.get(s.name.lower())
        if extra is not None and (s.unit or "") in extra[1]:
            out[s.name] = _clip(s, float(values[extra[0]][i]) / extra[1][s.unit or ""])
        else:
            out[s.name] = _clip(s, 0.0)
    return out


def sensor_frames(
    traj: Trajectory, config: Config, sensors: SensorParams | None = None, *, seed: int = 0
) -> list[Frame]:
    """Every input frame of the drive, sorted by timestamp (s from the start of the drive)."""
    sensors = SensorParams() if sensors is None else sensors
    rng = np.random.default_rng([seed, 0x5E75])
    values = sensor_values(traj, sensors, rng)
    dt = traj.dt
    t_end = float(traj.t[-1])
    frames: list[Frame] = []
    for job in _jobs(config):
        msg = job.message
        phase = float(rng.uniform(0.0, job.cycle))
        n = math.floor((t_end - phase) / job.cycle) + 1
        nominal = phase + job.cycle * np.arange(max(n, 0))
        jitter = rng.normal(0.0, sensors.timestamp_jitter, nominal.size) if sensors.timestamp_jitter > 0 else 0.0
        stamps = nominal + np.clip(jitter, -0.25 * job.cycle, 0.25 * job.cycle)
        idx = np.minimum(np.rint(nominal / dt).astype(np.int64), traj.t.size - 1)
        counter = int(rng.integers(0, 16))
        counter_mod = int(job.counter.maximum) + 1 if job.counter is not None and job.counter.maximum else 16
        frame_id = int(msg.frame_id)
        for ts, i in zip(stamps, idx, strict=True):
            data_map = _fill(job, values, int(i))
            if job.counter is not None:
                data_map[job.counter.name] = counter
                counter = (counter + 1) % counter_mod
            if job.crc is not None:
                data_map[job.crc.name] = 0
            try:
                data = bytearray(msg.encode(data_map, scaling=True, strict=True))
            except Exception as exc:  # cantools raises several types; name the message
                raise SensorError(f"cannot encode {msg.name}: {exc}") from exc
            if job.crc is not None:
                data[0] = e2e_crc(frame_id & 0xFFFF, data)
            if job.toyota_checksum:
                data[-1] = _toyota_checksum(frame_id, data)
            frames.append(Frame(round(float(ts) * 1e6) / 1e6, frame_id, bytes(data), bool(msg.is_extended_frame)))
    frames.sort(key=lambda f: f.timestamp)
    if sensors.stalls > 0 and t_end > 2.0 + sensors.stall_duration:
        starts = np.sort(rng.uniform(1.0, t_end - 1.0 - sensors.stall_duration, sensors.stalls))
        stamps = np.array([f.timestamp for f in frames])
        for s0 in starts:
            end = round((float(s0) + sensors.stall_duration) * 1e6) / 1e6
            stamps[(stamps >= s0) & (stamps < end)] = end
        # the burst keeps the send order; stamps stay non-decreasing
        frames = [f._replace(timestamp=float(ts)) for f, ts in zip(frames, stamps, strict=True)]
    return frames
