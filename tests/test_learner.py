"""The online learner (cvsi_can/learner.py) and its CVSI_Diag frame (cvsi_can/io/diag.py).

Physics against independent numbers: synthetic quasi-steady windows built from the closed
form of Eq. 9, ψ̇ = v δst / (i_st l (1 + v²/vch²)), with a vch² of the test's choosing; the
simulator's truth (secant vch², the offsets its sensors added); the RAV4 recording's known
facts.  A mutated profile is a --config file overriding one key of the shipped one, as a
user's mistake would (the same mutations as tests/test_calibrate.py).  Times are drive and
cornering seconds on the log's clock, never wall-clock.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from profile_mistakes import profile_mistakes

from cvsi_can import model
from cvsi_can.calibrate.mixed import mixed_drive
from cvsi_can.config import Config, load_config
from cvsi_can.core import MonitorCore
from cvsi_can.crc import e2e_crc
from cvsi_can.io.candump import iter_frames
from cvsi_can.io.diag import DIAG_EVERY, DiagDecoder, DiagView, diag_message, diag_view
from cvsi_can.learner import (
    SUSPECTS,
    LearnerParams,
    LearnerState,
    learned_vch,
    learned_vch2,
    learner_step,
    suspect_names,
)
from cvsi_can.sim import simulate_drive
from cvsi_can.sim.grip_drop import grip_drop_drive
from cvsi_can.sim.scenarios import scenario_names

RAV4_LOG = Path(__file__).parent / "files" / "rav4" / "rav4-comma2k19-seg40.log"
DEG = math.pi / 180.0
CORNERING_YAW = 0.04  # rad/s: a truth tick at or above this is cornering (the learner's CORNER_YAW)
CONVERGED_BAND = 0.15  # |K − K_true| / |K_true| (vch within ~7.5 %): converged, from then on
TRACKED_SHARE = 0.2  # after a change of K: tracked once within this share of the step, from then on
Frames = Sequence[tuple[float, int, bytes, bool]]

# the suspect bit each profile mistake must raise (and no other)
EXPECTED = {
    "yaw_sign": "yaw_sign",
    "steering_sign": "steering_sign",
    "ay_sign": "lateral_accel_sign",
    "steering_rad": "steering_scale",
    "wheel_m_s": "wheel_speed_scale",
    "ratio_x2": "steering_scale",
    "ratio_half": "steering_scale",
    "wheel_order": "wheel_order",
}


def mutations(cfg: Config) -> dict[str, str]:
    """The issue's eight profile mistakes (calibrate also checks km/h read as rad/s, which the
    online unit check does not separate from a tyre-radius error)."""
    return {k: v for k, v in profile_mistakes(cfg).items() if k != "wheel_rad_s"}


def mutated(tmp: Path, cfg: Config, name: str) -> Config:
    path = tmp / f"{name}.toml"
    path.write_text(f'profile = "{cfg.profile}"\n' + mutations(cfg)[name])
    return load_config(path)


@dataclass
class Run:
    """Per tick of a drive: time from the first frame, the learner's K, its σ, the suspect bits."""

    time: np.ndarray
    k: np.ndarray
    k_sigma: np.ndarray
    suspects: np.ndarray
    core: MonitorCore
    diag: list[tuple[float, bytes]]  # (time, CVSI_Diag payload) as sent

    def first(self, name: str) -> float | None:
        bit = 1 << SUSPECTS.index(name)
        hit = np.nonzero(self.suspects & bit)[0]
        return float(self.time[hit[0]]) if hit.size else None

    def raised(self) -> set[str]:
        any_bits = int(np.bitwise_or.reduce(self.suspects)) if self.suspects.size else 0
        return {n for i, n in enumerate(SUSPECTS) if any_bits & (1 << i)}


def run_drive(cfg: Config, frames: Frames) -> Run:
    """MonitorCore on the replay timeline rule (ticks t0 + k/rate, frames at or before a tick first)."""
    core = MonitorCore(cfg)
    period_us = 1e6 / cfg.loop.rate
    t0_us = round(frames[0][0] * 1e6)
    t0 = t0_us / 1e6
    n = len(frames)
    end = frames[-1][0]
    times, ks, sig, bits, diag = [], [], [], [], []
    i = k = 0
    state = core.diag.state
    # (the tick instants of cvsi_can.replay: integer µs from the first frame)
    while (t := (t0_us + round(k * period_us)) / 1e6) <= end:
        while i < n and frames[i][0] <= t:
            ts, cid, data, ext = frames[i]
            core.feed(ts, cid, data, is_extended_id=ext)
            i += 1
        core.tick(t)
        got = learned_vch2(state)
        times.append(t - t0)
        ks.append(got[0] if got else math.nan)
        sig.append(got[1] if got else math.nan)
        bits.append(state.suspects)
        if core.diag.payload is not None:
            diag.append((t - t0, core.diag.payload))
        k += 1
    return Run(np.array(times), np.array(ks), np.array(sig), np.array(bits, dtype=np.int64), core, diag)


def cornering_seconds(truth_time: np.ndarray, truth_yaw: np.ndarray, since: float, until: float) -> float:
    """Seconds of truth cornering (|ψ̇| ≥ CORNERING_YAW) in [since, until]."""
    m = (truth_time >= since) & (truth_time <= until) & (np.abs(truth_yaw) >= CORNERING_YAW)
    dt = float(truth_time[1] - truth_time[0])
    return float(m.sum()) * dt


def settle_time(time: np.ndarray, ok: np.ndarray, since: float = 0.0) -> float | None:
    """The first time ≥ ``since`` from which ``ok`` holds to the end (None: never)."""
    idx = np.nonzero(time >= since)[0]
    bad = idx[~ok[idx]]
    if bad.size == 0:
        return float(time[idx[0]])
    last = bad[-1]
    return float(time[last + 1]) if last + 1 < time.size else None


def reference_k(truth: object, since: float, until: float) -> float:
    """1/vch² of the simulated car (secant stiffnesses) over its quasi-steady cornering ticks."""
    t = truth.time  # type: ignore[attr-defined]
    m = (t >= since) & (t < until) & truth.quasi_steady & (np.abs(truth.yaw_rate) >= CORNERING_YAW)  # type: ignore[attr-defined]
    return float(np.mean(1.0 / truth.vch2[m]))  # type: ignore[attr-defined]


# --------------------------------------------------------------------------- pure step, closed form


def _window(
    s: LearnerState, p: LearnerParams, t0: float, v: float, delta: float, yaw: float, track: float, offset: float = 0.0
) -> float:
    """Feed one 0.5 s window of constant values at 100 Hz: the car turning at ψ̇ = ``yaw``
    (rear wheels and a_y), the yaw sensor reading ``yaw + offset``, the steering ``delta``."""
    ay = v * yaw
    rl, rr = v - 0.5 * track * yaw, v + 0.5 * track * yaw
    t = t0
    for _ in range(51):
        learner_step(s, p, t, v, delta, yaw + offset, ay, rl, rr, False)
        t += 0.01
    return t


def _steady(vch2: float, v: float, delta: float, i_l: float) -> float:
    return v * delta / (i_l * (1.0 + v * v / vch2))  # Eq. 9


@pytest.mark.parametrize("vch2", [400.0, 1200.0, -2000.0])
def test_vch2_from_closed_form_steady_states(vch2: float) -> None:
    cfg = load_config(None, "default")
    veh = cfg.vehicle
    i_l = veh.steering_ratio * veh.wheelbase
    # the profile's own model 30 % off in K (the filter must move); a profile whose yaw gain
    # is off by more than the supervision's band would raise steering_scale instead
    p = LearnerParams(1.0 / i_l, 1.0 / veh.track_width, 1.3 / vch2)
    s = LearnerState()
    t = 0.0
    for v, swa in ((15.0, 30 * DEG), (25.0, 20 * DEG), (20.0, -25 * DEG)):
        for _ in range(10):
            t = _window(s, p, t, v, swa, _steady(vch2, v, swa, i_l), veh.track_width)
    got = learned_vch2(s)
    assert got is not None and s.suspects == 0
    assert 1.0 / got[0] == pytest.approx(vch2, rel=0.01)
    # σ: what the filter's own noise model says after 30 windows, not zero and not the prior
    assert 0.0 < got[1] < 0.2 * abs(got[0])


def test_steering_offset_of_minus_10_deg_is_learnt_and_taken_out() -> None:
    """A −10° offset makes Eq. 12 read the understeering car as oversteering; learnt on the
    straights (wheel-speed yaw rate 0), it leaves vch² right."""
    cfg = load_config(None, "default")
    veh = cfg.vehicle
    p = LearnerParams.from_config(cfg)
    i_l = veh.steering_ratio * veh.wheelbase
    offset, yaw_offset = -10 * DEG, 0.5 * DEG
    s = LearnerState()
    t = 0.0
    for v in (20.0, 28.0, 14.0):  # straights at three speeds: true δst = 0, ψ̇ = 0
        for _ in range(15):
            t = _window(s, p, t, v, offset, 0.0, veh.track_width, yaw_offset)
    assert s.steer_offset == pytest.approx(offset, abs=0.05 * DEG)
    assert s.yaw_offset == pytest.approx(yaw_offset, abs=0.002 * DEG)
    assert s.wheel_bias == pytest.approx(0.0, abs=1e-6)  # the wheels have no rolling-radius mismatch here
    # Eq. 12 on the raw steering, for the record: q = ψ̇_kin/ψ̇ − 1 < 0 reads as oversteer
    yaw = _steady(625.0, 20.0, 25 * DEG, i_l)
    assert (20.0 * (25 * DEG + offset) / i_l) / yaw - 1.0 < 0.0
    for v in (15.0, 25.0):
        for _ in range(10):
            t = _window(s, p, t, v, 25 * DEG + offset, _steady(625.0, v, 25 * DEG, i_l), veh.track_width, yaw_offset)
    got = learned_vch2(s)
    assert got is not None
    assert 1.0 / got[0] == pytest.approx(625.0, rel=0.02)


def test_unsteady_and_unstable_windows_teach_nothing() -> None:
    cfg = load_config(None, "default")
    p = LearnerParams.from_config(cfg)
    s = LearnerState()
    t = 0.0
    for k in range(400):  # a 1 Hz slalom: ψ̇ moves 0.3 rad/s within every window
        y = 0.15 * math.sin(2 * math.pi * k * 0.01)
        learner_step(s, p, t, 20.0, 0.3 * math.sin(2 * math.pi * k * 0.01), y, 20 * y, 20.0, 20.0, False)
        t += 0.01
    assert s.windows == 7 and s.steady_windows == 0 and learned_vch2(s) is None
    for _ in range(400):  # steady, but the class is unstable: not even a window
        learner_step(s, p, t, 20.0, 0.3, 0.1, 2.0, 19.9, 20.1, True)
        t += 0.01
    assert s.windows == 7 and learned_vch2(s) is None


# --------------------------------------------------------------------------- simulated drives


@pytest.fixture(scope="module")
def default_cfg() -> Config:
    return load_config(None, "default")


@pytest.fixture(scope="module")
def sim_drive(default_cfg: Config) -> object:
    return mixed_drive(default_cfg, 120.0, 3)


@pytest.fixture(scope="module")
def sim_run(default_cfg: Config, sim_drive: object) -> Run:
    return run_drive(default_cfg, sim_drive.frames)  # type: ignore[attr-defined]


# profiles whose vehicle (cR) puts the learner's prior, Eq. 11, 30-40 % off the car's vch²
PRIOR_OFF = {"vch2_446": 68800.0, "vch2_1041": 53200.0}


def prior_off(tmp: Path, name: str) -> Config:
    path = tmp / f"{name}.toml"
    path.write_text(f'profile = "default"\n[vehicle]\nrear_cornering_stiffness = {PRIOR_OFF[name]}\n')
    return load_config(path)


@pytest.mark.parametrize("profile", ["shipped", *PRIOR_OFF])
def test_vch2_converges_within_30_s_of_cornering_and_offsets_match_the_sensors(
    sim_drive: object, sim_run: Run, tmp_path: Path, profile: str
) -> None:
    md = sim_drive
    tr = md.truth  # type: ignore[attr-defined]
    k_ref = reference_k(tr, 0.0, math.inf)
    # the simulated car's own vch² (secant), close to the shipped profile's Eq. 11 at these loads
    assert 1.0 / k_ref == pytest.approx(model.vch2(md.scenario.vehicle), rel=0.1)  # type: ignore[attr-defined]
    if profile == "shipped":
        r = sim_run
    else:
        cfg = prior_off(tmp_path, profile)
        assert abs(model.vch2(cfg.vehicle) * k_ref - 1.0) > 0.25  # the prior is far off
        r = run_drive(cfg, md.frames)  # type: ignore[attr-defined]
    ok = np.abs(r.k - k_ref) <= CONVERGED_BAND * abs(k_ref)
    t_conv = settle_time(r.time, ok)
    assert t_conv is not None
    assert cornering_seconds(tr.time, tr.yaw_rate, 0.0, t_conv) <= 30.0
    # the truth inside the learner's own 95 % interval at the end
    assert abs(r.k[-1] - k_ref) <= 1.96 * r.k_sigma[-1] + 0.02 * abs(k_ref)
    st = r.core.diag.state
    sens = md.sensors  # type: ignore[attr-defined]
    assert st.yaw_offset == pytest.approx(sens.yaw_rate_offset, abs=0.05 * DEG)
    assert st.steer_offset == pytest.approx(sens.steering_wheel_angle_offset, abs=0.2 * DEG)
    assert r.raised() == set()


def test_vch2_tracks_a_30_percent_rear_grip_drop_within_5_s(default_cfg: Config) -> None:
    md = grip_drop_drive(default_cfg, 100.0, 3, drop_time=55.0)
    tr = md.truth
    k_old, k_new = reference_k(tr, 0.0, 55.0), reference_k(tr, 56.0, math.inf)
    # the linear model's figures for cR x 0.7: the car turns oversteering
    veh = default_cfg.vehicle
    from dataclasses import replace

    assert k_old > 0.0 > k_new
    assert 1.0 / k_new == pytest.approx(
        model.vch2(replace(veh, rear_cornering_stiffness=0.7 * veh.rear_cornering_stiffness)), rel=0.25
    )
    r = run_drive(default_cfg, md.frames)
    ok = np.abs(r.k - k_new) <= TRACKED_SHARE * abs(k_new - k_old)
    t_track = settle_time(r.time, ok, since=55.0)
    assert t_track is not None
    assert cornering_seconds(tr.time, tr.yaw_rate, 55.0, t_track) <= 5.0
    assert r.raised() <= {"steering_scale"}  # (docs/online-learning.md: a vehicle change at one speed)


@pytest.mark.parametrize("mutation", list(EXPECTED))
def test_every_mutation_raises_its_bit_within_10_s_of_cornering(
    default_cfg: Config, sim_drive: object, tmp_path: Path, mutation: str
) -> None:
    cfg = mutated(tmp_path, default_cfg, mutation)
    r = run_drive(cfg, sim_drive.frames)  # type: ignore[attr-defined]
    tr = sim_drive.truth  # type: ignore[attr-defined]
    t = r.first(EXPECTED[mutation])
    assert t is not None, r.raised()
    assert cornering_seconds(tr.time, tr.yaw_rate, 0.0, t) <= 10.0
    assert r.raised() == {EXPECTED[mutation]}
    # a suspect sign or unit learns nothing: vch² is not reported once the bit is up (the
    # steering gain keeps learning, flagged: a changed car moves it too)
    assert np.isnan(r.k[-1]) == (EXPECTED[mutation] != "steering_scale")


def _curves(
    s: LearnerState, p: LearnerParams, t: float, windows: int, i_l: float, track: float, yaw_sign: float
) -> float:
    """Windows of steady states of alternating curves (10 s period) at 20 m/s, the profile's car."""
    for _ in range(windows):
        yaw = 0.1 * math.sin(2 * math.pi * (t / 0.51) / 20.0)
        delta = yaw * i_l * (1.0 + 400.0 * p.k_profile) / 20.0  # Eq. 9 solved for δst
        rl, rr = 20.0 - 0.5 * track * yaw, 20.0 + 0.5 * track * yaw
        for _k in range(51):
            learner_step(s, p, t, 20.0, delta, yaw_sign * yaw, 20.0 * yaw, rl, rr, False)
            t += 0.01
    return t


def test_a_burst_of_disagreement_is_not_sustained_disagreement() -> None:
    """8 s of the yaw rate with the wrong sign (a glitching sensor, not a wrong profile) after a
    minute of agreement raise nothing; the same from the start raises yaw_sign."""
    cfg = load_config(None, "default")
    veh = cfg.vehicle
    p = LearnerParams.from_config(cfg)
    i_l = veh.steering_ratio * veh.wheelbase
    s = LearnerState()
    t = _curves(s, p, 0.0, 120, i_l, veh.track_width, 1.0)
    for _ in range(16):  # the burst, window by window: no bit at any point
        t = _curves(s, p, t, 1, i_l, veh.track_width, -1.0)
        assert s.suspects == 0
    _curves(s, p, t, 40, i_l, veh.track_width, 1.0)
    assert s.suspects == 0
    flipped = LearnerState()
    _curves(flipped, p, 0.0, 40, i_l, veh.track_width, -1.0)
    assert suspect_names(flipped.suspects) == ["yaw_sign"]


@pytest.mark.parametrize("scenario", scenario_names())
def test_no_suspect_on_the_manoeuvres_with_the_right_profile(default_cfg: Config, scenario: str) -> None:
    """Slalom, sine-dwell, µ-split, break-away, lane change …: transients and real instability
    are not a wrong profile (the windows are gated, unstable classes dropped)."""
    d = simulate_drive(default_cfg, scenario, seed=0)
    r = run_drive(default_cfg, [(f.timestamp, f.arbitration_id, f.data, f.is_extended_id) for f in d.frames])
    assert r.raised() == set()
    if scenario == "oversteer-vehicle":
        # its car is not the profile's: the learner finds the car's own, oversteering vch² —
        # its critical speed within 20 % of Eq. 11 of the scenario's vehicle (17.7 m/s; the
        # drive crosses it, so few windows are steady enough to learn from)
        got = learned_vch2(r.core.diag.state)
        assert got is not None and got[0] < 0.0
        assert (-got[0]) ** -0.5 == pytest.approx(math.sqrt(-model.vch2(d.scenario.vehicle)), rel=0.2)


# --------------------------------------------------------------------------- the RAV4 recording


@pytest.fixture(scope="module")
def rav4() -> tuple[Config, list[tuple[float, int, bytes, bool]]]:
    cfg = load_config(None, "toyota-rav4")
    frames = [(f.timestamp_us / 1e6, f.arbitration_id, f.data, f.is_extended_id) for _, _, f in iter_frames(RAV4_LOG)]
    return cfg, frames


def test_rav4_unmutated_raises_nothing(rav4: tuple[Config, list[tuple[float, int, bytes, bool]]]) -> None:
    cfg, frames = rav4
    r = run_drive(cfg, frames)
    assert r.raised() == set()
    st = r.core.diag.state
    # a highway drive: |ψ̇| within 2.3 °/s, too little for the vch² filter's cornering gate
    assert learned_vch2(st) is None
    # the recording's yaw-rate sensor reads negative driving straight (its README: about
    # −0.4 °/s; against the wheel speeds here, see docs/online-learning.md)
    assert -0.6 * DEG < st.yaw_offset < -0.05 * DEG


# what the near-straight recording cannot reveal: the steering gain's bracket over its 60 s
# (|ψ̇| σ 0.19 °/s, r(ψ̇, S) ≈ 0.83) is [1.45, 2.1] with i_st doubled — it reaches into the
# ±1.5x band a real car's gain may wander in (docs/online-learning.md)
RAV4_NOT_REVEALED = {"ratio_x2"}


@pytest.mark.parametrize("mutation", list(EXPECTED))
def test_rav4_every_mutation_raises_its_bit_where_the_drive_allows(
    rav4: tuple[Config, list[tuple[float, int, bytes, bool]]], tmp_path: Path, mutation: str
) -> None:
    base, frames = rav4
    r = run_drive(mutated(tmp_path, base, mutation), frames)
    if mutation in RAV4_NOT_REVEALED:
        assert r.raised() == set()
        assert 1.3 < r.core.diag.state.steering_gain < 2.5  # seen, but not beyond doubt
        return
    assert r.first(EXPECTED[mutation]) is not None, r.raised()
    assert r.raised() == {EXPECTED[mutation]}


# --------------------------------------------------------------------------- CVSI_Diag


def test_diag_frames_every_10th_tick_decoded_by_cantools(default_cfg: Config, sim_run: Run) -> None:
    frames = sim_run.diag
    ticks = len(sim_run.time)
    assert len(frames) == (ticks + DIAG_EVERY - 1) // DIAG_EVERY
    assert [round(b - a, 6) for (a, _), (b, _) in itertools.pairwise(frames)][:3] == [0.1, 0.1, 0.1]
    db: Any = cantools.database.load_file(str(Path(default_cfg.output.dbc)))
    msg = db.get_message_by_name("CVSI_Diag")
    _, payload = frames[-1]
    assert payload[0] == e2e_crc(msg.frame_id, payload)
    raw: Any = msg.decode(payload, decode_choices=False)
    # independent reading (cantools' own scaling) of what the learner ended with
    st = sim_run.core.diag.state
    vch, sigma = learned_vch(st)  # type: ignore[misc]
    assert raw["LearnedCharVelocity"] == pytest.approx(vch, abs=0.06)
    assert raw["LearnedCharVelocitySigma"] == pytest.approx(sigma, abs=0.11)
    assert raw["YawRateOffset"] == pytest.approx(st.yaw_offset, abs=1.1e-4)
    assert raw["SteeringOffset"] == pytest.approx(st.steer_offset, abs=1.1e-3)
    assert raw["LearnState"] == 2  # converged
    assert all(raw[f"Suspect{n}"] == 0 for n in ("YawSign", "SteeringSign", "WheelOrder", "SteeringScale"))
    counters = [int(msg.decode(p)["Counter"]) for _, p in frames[:20]]
    assert counters == [k % 16 for k in range(20)]


def test_diag_sna_before_learning_and_bits_roundtrip(default_cfg: Config) -> None:
    found = diag_message(default_cfg)
    assert found is not None
    from cvsi_can.io.diag import DiagEncoder

    enc, dec = DiagEncoder(*found), DiagDecoder(*found)
    empty = dec.decode(enc.encode(diag_view(LearnerState())))
    assert empty == DiagView(0, None, None, None, None, (), 0)
    view = DiagView(3, -42.9, 7.3, -0.007, -0.1745, ("wheel_order", "steering_scale"))
    back = dec.decode(enc.encode(view))
    assert back is not None
    assert back.suspects == ("wheel_order", "steering_scale") and back.learn_state == 3
    assert back.vch == pytest.approx(-42.9, abs=0.05) and back.steering_offset == pytest.approx(-0.1745, abs=0.001)
    # saturation: neutral steer reads the limit, not SNA
    sat = dec.decode(enc.encode(DiagView(1, 1e9, 1e9, 1.0, -1.0, ())))
    assert sat is not None and sat.vch == pytest.approx(204.6) and sat.vch_sigma == pytest.approx(102.0)
    bad = bytearray(enc.encode(view))
    bad[3] ^= 0x10
    assert dec.decode(bytes(bad)) is None and dec.faults == {"diag crc": 1}


def test_diag_frames_of_the_tick_path_equal_the_plain_encoding(default_cfg: Config) -> None:
    """OnlineLearner (frames every 10th tick, the body encoded once a window, the CRC from the
    body's and the counter's parts) gives the payloads of the plain path: learner_step, then
    DiagEncoder.encode(diag_view(state)) with e2e_crc, on the same ticks — through the entry
    MonitorCore calls (OnlineLearner.tick, the floats)."""
    from cvsi_can.io.diag import DiagEncoder, DiagOutput

    found = diag_message(default_cfg)
    assert found is not None
    veh = default_cfg.vehicle
    i_l = veh.steering_ratio * veh.wheelbase
    p = LearnerParams.from_config(default_cfg)
    plain, enc = LearnerState(), DiagEncoder(*found)
    floats = DiagOutput(default_cfg).learner
    sent: list[tuple[bytes | None, bytes | None]] = []
    t, k = 0.0, 0
    # curves (as _curves), then the yaw rate's sign wrong (a suspect bit: LearnState 3), a gap
    # before each part (the open window dropped)
    raised = learnt = 0
    for sign, windows in ((1.0, 30), (-1.0, 80), (1.0, 10)):
        for _ in range(windows * 51):
            yaw = 0.1 * math.sin(2 * math.pi * (t / 0.51) / 20.0)
            delta = yaw * i_l * (1.0 + 400.0 * p.k_profile) / 20.0
            rl, rr = 20.0 - 0.5 * veh.track_width * yaw, 20.0 + 0.5 * veh.track_width * yaw
            args = (t, 20.0, delta, sign * yaw, 20.0 * yaw, rl, rr)
            learner_step(plain, p, *args, False)
            expect = enc.encode(diag_view(plain)) if k % DIAG_EVERY == 0 else None
            floats.tick(*args, False, 0.0, 0.0)
            sent.append((expect, floats.payload))
            raised |= plain.suspects
            learnt = max(learnt, plain.k_updates)
            t += 0.01
            k += 1
        t += 0.5
    assert raised and learnt and plain.k_updates == 0, (raised, learnt)  # (K learnt, then withheld)
    assert all(a == b for a, b in sent)
    assert sum(1 for a, _ in sent if a is not None) == (k + DIAG_EVERY - 1) // DIAG_EVERY
    assert len({a for a, _ in sent}) > 100  # the values and the counter moved


def test_diag_crc_shortcut_is_e2e_crc_for_every_counter_and_an_old_cached_plan(default_cfg: Config) -> None:
    """The frame's CRC (the body's part xor the counter's, io/diag.py) equals e2e_crc over
    random bodies and every counter value; an encoder pickled without ``counter_parts`` (a
    plan cached by an older version: io/plan.py's key does not cover io/diag.py) works."""
    import pickle
    import random

    from cvsi_can.io.diag import DiagEncoder
    from cvsi_can.io.plan import _restore

    found = diag_message(default_cfg)
    assert found is not None
    enc = DiagEncoder(*found)
    old = DiagEncoder(*found)
    del old.counter_parts
    back = _restore(pickle.dumps(("diag-encoder", old)))[1]
    rng = random.Random(5)
    counter_mask = 0xF << 8
    for _ in range(200):
        body = rng.getrandbits(64) & ~0xFF & ~counter_mask
        for e in (enc, back):
            for _ in range(3):  # the same body over several frames, as between two windows
                c = e.counter
                payload = e.frame(body)
                assert payload[0] == e2e_crc(found[1], payload)
                assert int.from_bytes(payload, "little") & ~0xFF == body | (c << 8)
    assert enc.counter == back.counter == (200 * 3) % 16


def test_diag_counter_overlapping_a_field_is_refused(default_cfg: Config) -> None:
    """The frames are made as value fields xor the counter's part, which needs the two
    disjoint: an output DBC whose Counter overlaps another CVSI_Diag signal is refused."""
    import copy

    from cvsi_can.io.diag import DiagEncoder

    found = diag_message(default_cfg)
    assert found is not None
    msg = copy.deepcopy(found[0])
    next(s for s in msg.signals if s.name == "Counter").start = 10  # bits 10..13: LearnState's 12, 13
    with pytest.raises(ValueError, match=r"Counter overlaps CVSI_Diag\.LearnState"):
        DiagEncoder(msg, found[1])


def test_replay_writes_the_diag_frames_the_core_sends(default_cfg: Config, sim_drive: object, tmp_path: Path) -> None:
    from cvsi_can.io.candump import Frame as LogFrame
    from cvsi_can.io.candump import format_frame

    log = tmp_path / "in.log"
    lines = [
        format_frame(LogFrame(round(ts * 1e6), "can0", cid, data, ext))
        for ts, cid, data, ext in sim_drive.frames[:6000]  # type: ignore[attr-defined]
    ]
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out.log"
    from cvsi_can.replay import replay_file

    replay_file(log, default_cfg, log_out=out)
    diag = [ln.split("#")[1] for ln in out.read_text().splitlines() if " 3E1#" in ln]
    frames = [(ts, cid, data, ext) for ts, cid, data, ext in sim_drive.frames[:6000]]  # type: ignore[attr-defined]
    expect = [p.hex().upper() for _, p in run_drive(default_cfg, frames).diag]
    assert diag == expect and len(diag) > 10


def test_daemon_warns_when_a_suspect_rises_and_its_status_names_it(
    default_cfg: Config, caplog: pytest.LogCaptureFixture
) -> None:
    import logging
    import uuid

    import can

    from cvsi_can.daemon import Daemon

    bus = can.Bus(interface="virtual", channel=f"learner-{uuid.uuid4().hex[:8]}")
    try:
        d = Daemon(default_cfg, bus)
        assert "PROFILE SUSPECT" not in d.status.summary()
        bits = 1 << SUSPECTS.index("yaw_sign") | 1 << SUSPECTS.index("wheel_order")
        d.core.diag.state.suspects = bits
        with caplog.at_level(logging.INFO, logger="cvsi_can.daemon"):
            d._suspects_changed(bits)
            d._suspects_changed(1 << SUSPECTS.index("wheel_order"))
        assert d.status.suspects == ("yaw_sign", "wheel_order")
        assert "PROFILE SUSPECT yaw_sign, wheel_order" in d.status.summary()
        msgs = [r.getMessage() for r in caplog.records]
        assert msgs[0].startswith("profile suspect: yaw_sign, wheel_order (")
        assert msgs[1] == "profile suspect cleared: yaw_sign"
        assert [r.levelno for r in caplog.records] == [logging.WARNING, logging.INFO]
    finally:
        bus.shutdown()
