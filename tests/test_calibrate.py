"""`cvsi-can calibrate`: accuracy on simulated drives, every profile mutation caught, the CLI contract.

Simulated drives: the 2-minute mixed drive of cvsi_can.calibrate.mixed (straights and curves at
12–30 m/s) with sensor offsets drawn per seed; the truth is the simulator's (the sensor offsets
it added, the car's secant vch² over the windows the fit used).  The real drive: the RAV4
recording (near straight, steering within ±5°).  A mutated profile is a --config file
overriding one key of the shipped one, as a user's mistake would.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from profile_mistakes import profile_mistakes

from cvsi_can import model
from cvsi_can.calibrate import calibrate, read_drive, signals_from_frames
from cvsi_can.calibrate.checks import Pair, sign_assignment, unit_factor_candidates, unit_pattern
from cvsi_can.calibrate.drive import DriveSignals
from cvsi_can.calibrate.fit import fit_gain, fit_vch2, fit_yaw_offset
from cvsi_can.calibrate.mixed import MixedDrive, mixed_drive, true_values
from cvsi_can.calibrate.report import profile_toml
from cvsi_can.calibrate.stats import Estimate, t_quantile
from cvsi_can.calibrate.windows import Thresholds, cut_windows
from cvsi_can.cli import main
from cvsi_can.config import Config, load_config
from cvsi_can.sim import SensorParams

RAV4_LOG = Path(__file__).parent / "files" / "rav4" / "rav4-comma2k19-seg40.log"
DEG = math.pi / 180.0
DURATION = 120.0  # s: the "≥ 2 min of mixed driving"
SEEDS = (3, 11)


def _sensors(yaw_offset_deg: float, steering_offset_deg: float) -> SensorParams:
    return dataclasses.replace(
        SensorParams(), yaw_rate_offset=yaw_offset_deg * DEG, steering_wheel_angle_offset=steering_offset_deg * DEG
    )


@pytest.fixture(scope="module")
def default_cfg() -> Config:
    return load_config(None, "default")


@pytest.fixture(scope="module")
def drives(default_cfg: Config) -> dict[int, MixedDrive]:
    # offsets of both signs, unlike the simulator's default (0.4 °/s, 0°)
    offsets = {3: (-0.7, 2.5), 11: (0.9, -1.5)}
    return {s: mixed_drive(default_cfg, DURATION, s, sensors=_sensors(*offsets[s])) for s in SEEDS}


# --------------------------------------------------------------------------- mutations




# the check that must fail, and the key its fix sets
EXPECTED = {
    "yaw_sign": ("yaw_rate.sign", "signals.yaw_rate.sign"),
    "steering_sign": ("steering_wheel_angle.sign", "signals.steering_wheel_angle.sign"),
    "ay_sign": ("lateral_accel.sign", "signals.lateral_accel.sign"),
    "steering_rad": ("steering_wheel_angle.unit", "signals.steering_wheel_angle.unit"),
    "wheel_m_s": ("wheel_speed.unit", "signals.wheel_speed_fl.unit"),
    "wheel_rad_s": ("wheel_speed.unit", "signals.wheel_speed_fl.unit"),
    "ratio_x2": ("vehicle.steering_ratio", "vehicle.steering_ratio"),
    "ratio_half": ("vehicle.steering_ratio", "vehicle.steering_ratio"),
    "wheel_order": ("wheel_order", "signals.wheel_speed_fl"),
}


def _mutated(tmp_path: Path, cfg: Config, name: str) -> Config:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'profile = "{cfg.profile}"\n' + profile_mistakes(cfg)[name])
    return load_config(path)


def _check_fix(cal_fix: dict[str, object], key: str, base: Config) -> None:
    """The fix restores what the shipped profile says."""
    assert key in cal_fix, cal_fix
    value = cal_fix[key]
    if key == "vehicle.steering_ratio":
        assert value == pytest.approx(base.vehicle.steering_ratio, rel=0.15)
    elif key.endswith(".sign"):
        assert value == base.signals.sources[key.split(".")[1]].sign
    elif key.endswith(".unit"):
        assert value == base.signals.sources[key.split(".")[1]].unit
    else:  # wheel order: FL gets the shipped FL signal back
        assert value.signal == base.signals.sources["wheel_speed_fl"].signal  # type: ignore[attr-defined]


# --------------------------------------------------------------------------- simulated drives


@pytest.mark.parametrize("seed", SEEDS)
def test_accuracy_on_mixed_drives(drives: dict[int, MixedDrive], default_cfg: Config, seed: int) -> None:
    md = drives[seed]
    cal = calibrate(default_cfg, [signals_from_frames(md.frames, default_cfg)])
    assert not cal.inconsistencies, [f.message for f in cal.inconsistencies]
    truth = true_values(md, default_cfg, cal.used_windows)
    q = cal.quantities
    prod = q["steering_ratio_x_vch2"]
    assert prod.determined and prod.estimate is not None
    assert prod.estimate.value == pytest.approx(truth["steering_ratio_x_vch2"], rel=0.05)
    assert prod.estimate.contains(truth["steering_ratio_x_vch2"])
    yaw = q["yaw_rate_offset"].estimate
    assert yaw is not None and abs(yaw.value - truth["yaw_rate_offset"]) <= 0.05 * DEG
    assert yaw.contains(truth["yaw_rate_offset"])
    steer = q["steering_offset"].estimate
    assert steer is not None and abs(steer.value - truth["steering_offset"]) <= 0.2 * DEG
    assert steer.contains(truth["steering_offset"])
    # the truth's vch² is not the profile's Eq. 11 (the simulated car's tyres are nonlinear):
    # the fit finds the car's, within 5 % of the linear value here
    assert q["vch2"].estimate is not None
    assert q["vch2"].estimate.value == pytest.approx(model.vch2(default_cfg.vehicle), rel=0.05)


@pytest.mark.parametrize("mutation", list(EXPECTED))
def test_every_mutation_caught_on_a_simulated_drive(
    drives: dict[int, MixedDrive], default_cfg: Config, tmp_path: Path, mutation: str
) -> None:
    cfg = _mutated(tmp_path, default_cfg, mutation)
    cal = calibrate(cfg, [signals_from_frames(drives[SEEDS[0]].frames, cfg)])
    check, key = EXPECTED[mutation]
    failed = {f.check: f for f in cal.inconsistencies}
    assert check in failed, [f"{f.check}: {f.message}" for f in cal.findings]
    _check_fix(failed[check].fix, key, default_cfg)
    # a single mistake is named once: no other check blames another sensor for it
    assert len(cal.inconsistencies) == 1, [f.message for f in cal.inconsistencies]


def test_a_wrong_vch2_is_blamed_on_vch2_not_on_the_steering_ratio(
    drives: dict[int, MixedDrive], default_cfg: Config, tmp_path: Path
) -> None:
    path = tmp_path / "soft.toml"
    # cR 60 → 51.4 kN/rad: Eq. 11 gives vch² ≈ 1250 m²/s², twice the car's
    path.write_text('profile = "default"\n[vehicle]\nrear_cornering_stiffness = 51400.0\n')
    cfg = load_config(path)
    assert model.vch2(cfg.vehicle) == pytest.approx(2 * model.vch2(default_cfg.vehicle), rel=0.05)
    cal = calibrate(cfg, [signals_from_frames(drives[SEEDS[0]].frames, cfg)])
    assert [f.check for f in cal.inconsistencies] == ["vehicle.vch2"]
    fix = cal.inconsistencies[0].fix["vehicle.rear_cornering_stiffness"]
    assert fix == pytest.approx(default_cfg.vehicle.rear_cornering_stiffness, rel=0.05)


@pytest.mark.parametrize("mutation", ["yaw_sign", "wheel_order", "ratio_half", "wheel_m_s"])
def test_the_written_profile_is_consistent_with_the_drive(
    drives: dict[int, MixedDrive], default_cfg: Config, tmp_path: Path, mutation: str
) -> None:
    frames = drives[SEEDS[0]].frames
    cfg = _mutated(tmp_path, default_cfg, mutation)
    cal = calibrate(cfg, [signals_from_frames(frames, cfg)])
    out = tmp_path / "fixed.toml"
    out.write_text(profile_toml(cfg, cal))
    fixed = load_config(out)
    again = calibrate(fixed, [signals_from_frames(frames, fixed)])
    assert not again.inconsistencies, [f.message for f in again.inconsistencies]


def test_a_drive_without_cornering_says_what_it_cannot_determine(default_cfg: Config) -> None:
    from cvsi_can.sim import simulate_drive

    drive = simulate_drive(default_cfg, "straight", duration=30.0, seed=2)
    frames = [(f.timestamp, f.arbitration_id, f.data, f.is_extended_id) for f in drive.frames]
    cal = calibrate(default_cfg, [signals_from_frames(frames, default_cfg)])
    assert not cal.inconsistencies
    vq = cal.quantities["vch2"]
    assert not vq.determined
    assert "needs ≥ 10 s of steady cornering" in vq.note and "the drives have 0 s" in vq.note
    assert not cal.quantities["steering_ratio"].determined


# --------------------------------------------------------------------------- the RAV4 recording


@pytest.fixture(scope="module")
def rav4_cfg() -> Config:
    return load_config(None, "toyota-rav4")


def test_rav4_shipped_profile_is_consistent(rav4_cfg: Config) -> None:
    cal = calibrate(rav4_cfg, [read_drive(RAV4_LOG, rav4_cfg)])
    assert not cal.inconsistencies, [f.message for f in cal.inconsistencies]
    # README of the recording: the yaw-rate sensor reads about -0.4 °/s driving straight
    yaw = cal.quantities["yaw_rate_offset"].estimate
    assert yaw is not None and -0.6 * DEG < yaw.value < -0.2 * DEG


@pytest.mark.parametrize("mutation", list(EXPECTED))
def test_every_mutation_caught_on_the_rav4_recording(rav4_cfg: Config, tmp_path: Path, mutation: str) -> None:
    cfg = _mutated(tmp_path, rav4_cfg, mutation)
    cal = calibrate(cfg, [read_drive(RAV4_LOG, cfg)])
    check, key = EXPECTED[mutation]
    failed = {f.check: f for f in cal.inconsistencies}
    assert check in failed, [f"{f.check}: {f.message}" for f in cal.findings]
    if mutation not in ("ratio_x2", "ratio_half"):  # the near-straight drive tells k to ±25 % only
        _check_fix(failed[check].fix, key, rav4_cfg)


def test_rav4_says_where_its_excitation_does_not_allow(rav4_cfg: Config, tmp_path: Path) -> None:
    """vch² off by a factor 2 in the profile cannot be seen on a near-straight commute: said, not flagged."""
    path = tmp_path / "stiff.toml"
    # rear stiffness down: vch² of Eq. 11 from 507 to ~1000 m²/s² (the car understeers less)
    path.write_text('profile = "toyota-rav4"\n[vehicle]\nrear_cornering_stiffness = 41100.0\n')
    cfg = load_config(path)
    assert model.vch2(cfg.vehicle) > 1.8 * model.vch2(rav4_cfg.vehicle)
    cal = calibrate(cfg, [read_drive(RAV4_LOG, cfg)])
    assert not any(f.check == "vehicle.vch2" for f in cal.inconsistencies)
    for name in ("vch2", "steering_ratio"):
        qu = cal.quantities[name]
        assert not qu.determined
        assert "needs" in qu.note and "the drives" in qu.note
    assert "the drives have 0 s" in cal.quantities["vch2"].note


# --------------------------------------------------------------------------- CLI contract


def test_cli_exit_0_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", str(RAV4_LOG), "--profile", "toyota-rav4"]) == 0
    assert "the profile is consistent with the drives" in capsys.readouterr().out
    assert main(["calibrate", str(RAV4_LOG), "--profile", "toyota-rav4", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["consistent"] is True and doc["inconsistencies"] == []
    assert doc["estimates"]["vch2"]["determined"] is False
    assert doc["estimates"]["yaw_rate_offset"]["unit"] == "rad/s"


def test_cli_exit_1_names_each_inconsistency_and_writes_the_fix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "mine.toml"
    cfg.write_text(
        'profile = "toyota-rav4"\n[signals.yaw_rate]\nsign = -1\n[signals.steering_wheel_angle]\nunit = "rad"\n'
    )
    out = tmp_path / "my_car.toml"
    assert main(["calibrate", str(RAV4_LOG), "--config", str(cfg), "-o", str(out)]) == 1
    text = capsys.readouterr().out
    assert "FAIL yaw_rate.sign" in text and "FAIL steering_wheel_angle.unit" in text
    assert "2 inconsistencies" in text
    fixed = load_config(out)
    assert fixed.signals.sources["yaw_rate"].sign == 1
    assert fixed.signals.sources["steering_wheel_angle"].unit == "deg"
    assert "# FIXED" in out.read_text()
    assert main(["calibrate", str(RAV4_LOG), "--config", str(out)]) == 0


def test_cli_exit_2_on_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", str(tmp_path / "missing.log"), "--profile", "default"]) == 2
    assert "missing.log" in capsys.readouterr().err
    bad = tmp_path / "bad.log"
    bad.write_text("(0.000100) can0 0C2#FF09000004000000\nthis is not candump\n")
    assert main(["calibrate", str(bad), "--profile", "default"]) == 2
    assert "bad.log:2" in capsys.readouterr().err
    foreign = tmp_path / "foreign.log"
    foreign.write_text("(0.000100) can0 7FF#00\n(0.010000) can0 7FF#01\n")
    assert main(["calibrate", str(foreign), "--profile", "default"]) == 2
    assert "none of the profile" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # a config error: the shared loader exits 2
        main(["calibrate", str(RAV4_LOG), "--config", str(tmp_path / "nope.toml")])
    assert exc.value.code == 2


def test_cli_refuses_to_overwrite_its_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "drive.log"
    log.write_bytes(RAV4_LOG.read_bytes())
    assert main(["calibrate", str(log), "--profile", "toyota-rav4", "-o", str(log)]) == 2
    assert log.read_bytes() == RAV4_LOG.read_bytes()


def test_json_lists_the_written_profile(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.toml"
    assert main(["calibrate", str(RAV4_LOG), "--profile", "toyota-rav4", "--json", "-o", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["profile_written"] == str(out)
    assert load_config(out).vehicle.steering_ratio == 16.88


# --------------------------------------------------------------------------- pure parts


def test_t_quantile_matches_tables() -> None:
    # Student t, 97.5 %: dof 5 → 2.571, 10 → 2.228, 30 → 2.042; ∞ → 1.960
    for dof, t in ((5, 2.571), (10, 2.228), (30, 2.042), (1e9, 1.960)):
        assert t_quantile(dof) == pytest.approx(t, abs=0.004)


def _synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    v = rng.uniform(12.0, 30.0, n)
    d = rng.uniform(-0.5, 0.5, n)
    return v, d, np.arange(n) // 3


def test_fits_recover_known_parameters() -> None:
    i_st, wb, vch2 = 15.0, 2.7, 500.0
    d0, r0 = 1.5 * DEG, -0.6 * DEG
    v, d, cl = _synthetic(120, 1)
    rng = np.random.default_rng(2)
    r = v * (d - d0) / (i_st * wb * (1 + v * v / vch2)) + r0 + rng.normal(0, 0.02 * DEG, v.size)
    offset = Estimate(r0, r0 - 1e-4, r0 + 1e-4)
    g = fit_gain(v, d, r, cl, steering_ratio=i_st, wheelbase=wb, vch2=vch2, yaw_offset=offset)
    assert g.k.value == pytest.approx(1.0, abs=0.002) and g.k.contains(1.0)
    assert g.steering_offset.value == pytest.approx(d0, abs=0.02 * DEG)
    # a profile with half the steering ratio predicts twice the yaw: k = 1/2
    g2 = fit_gain(v, d, r, cl, steering_ratio=2 * i_st, wheelbase=wb, vch2=vch2, yaw_offset=offset)
    assert g2.k.value == pytest.approx(2.0, rel=0.01)
    f = fit_vch2(v, d, r, cl, steering_ratio=i_st, wheelbase=wb, start=g, vch2_start=800.0)
    assert f.vch2.value == pytest.approx(vch2, rel=0.01) and f.vch2.contains(vch2)
    assert f.product.value == pytest.approx(i_st * vch2, rel=0.01)


def test_yaw_offset_against_the_wheels_absorbs_a_tyre_radius_mismatch() -> None:
    rng = np.random.default_rng(3)
    n = 200
    v = rng.uniform(8.0, 30.0, n)
    true_yaw = rng.normal(0.0, 0.1, n)
    r0 = 0.5 * DEG
    r = true_yaw + r0 + rng.normal(0, 0.01 * DEG, n)
    eps = 0.002  # RR tyre 0.2 % larger: ψ̇_w reads ε v / track too high
    rw = true_yaw + eps * v / 1.5 + rng.normal(0, 0.05 * DEG, n)
    est, scale, _ = fit_yaw_offset((v, r, rw, np.zeros(n), np.arange(n) // 4))
    assert est.value == pytest.approx(r0, abs=0.03 * DEG) and est.contains(r0)
    assert scale.value == pytest.approx(1.0, abs=0.01)


def test_unit_patterns_name_the_sensor() -> None:
    def e(x: float) -> Estimate:
        return Estimate(x, 0.98 * x, 1.02 * x)

    assert unit_pattern(e(1.0), e(1.0)).sensor is None
    wheel = unit_pattern(e(3.6), e(1 / 3.6))
    assert wheel.sensor == "W" and wheel.factor == pytest.approx(3.6)
    yaw = unit_pattern(e(57.3), e(57.3))
    assert yaw.sensor == "Y" and yaw.factor == pytest.approx(1 / 57.3)
    ay = unit_pattern(e(1.0), e(9.81))
    assert ay.sensor == "A" and ay.factor == pytest.approx(9.81)
    # km/h on the bus, m/s in the profile: decoded 3.6x too large
    assert unit_factor_candidates("wheel_speed", "m/s", 0.31)["km/h"] == pytest.approx(3.6)


def test_sign_assignment_prefers_one_flip_and_names_the_wheels() -> None:
    def pairs(signs: dict[str, int]) -> list[Pair]:
        names = list(signs)
        return [
            Pair(a, b, 0.9 * signs[a] * signs[b], 20.0 * signs[a] * signs[b], 100)
            for i, a in enumerate(names)
            for b in names[i + 1 :]
        ]

    sensors = ["W", "Y", "S", "A"]
    assert sign_assignment(pairs({"W": 1, "Y": 1, "S": 1, "A": 1}), sensors).flipped == ()
    assert sign_assignment(pairs({"W": 1, "Y": -1, "S": 1, "A": 1}), sensors).flipped == ("Y",)
    assert sign_assignment(pairs({"W": -1, "Y": 1, "S": 1, "A": 1}), sensors).flipped == ("W",)
    tie = sign_assignment(pairs({"W": 1, "Y": -1, "S": -1, "A": 1}), sensors)
    assert tie.tie and "W" not in tie.flipped  # two against two: the wheels are trusted


def test_windows_steady_circle_is_calm_and_a_steering_step_is_not() -> None:
    n = 50 * 20
    t = np.arange(n) / 50.0
    v = np.full(n, 20.0)
    swa = np.where(t < 10.5, 0.2, 0.4)  # a step inside the window [10, 11) s
    yaw = v * swa / (13.5 * 2.73 * (1 + 400 / 625))
    half = 0.75
    d = DriveSignals("synthetic", t, swa, v - yaw * half, v + yaw * half, v - yaw * half, v + yaw * half, yaw, v * yaw)
    w = cut_windows(d, 0, 1.5, "mean", "rear")
    assert len(w) == 20
    assert w.wheel_yaw_rate == pytest.approx(w.yaw_rate)
    calm = w.calm(Thresholds())
    # the window the steering jumps in is not steady; every other one is
    assert list(w.t0[~calm]) == [10.0]


def test_several_logs_are_pooled(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = RAV4_LOG.read_text().splitlines(keepends=True)
    half = len(lines) // 2
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    a.write_text("".join(lines[:half]))
    b.write_text("".join(lines[half:]))
    assert main(["calibrate", str(a), str(b), "--profile", "toyota-rav4", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [d["name"] for d in doc["drives"]] == [str(a), str(b)]
    assert sum(d["duration"] for d in doc["drives"]) == pytest.approx(60.0, abs=0.2)
    # the same windows as the whole log (one may be lost at the cut)
    whole = calibrate(load_config(None, "toyota-rav4"), [read_drive(RAV4_LOG, load_config(None, "toyota-rav4"))])
    assert abs(doc["windows_used"] - len(whole.used_windows)) <= 1


def test_profile_to_stdout(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["calibrate", str(RAV4_LOG), "--profile", "toyota-rav4", "-o", "-"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("# Written by cvsi-can calibrate")
    (tmp_path / "p.toml").write_text(text)
    assert load_config(tmp_path / "p.toml").signals.sources["lateral_accel"].sign == -1
    assert main(["calibrate", str(RAV4_LOG), "--profile", "toyota-rav4", "-o", "-", "--json"]) == 2


def test_a_2_s_drive_determines_nothing_and_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    short = tmp_path / "short.log"
    short.write_text("".join(RAV4_LOG.read_text().splitlines(keepends=True)[:2000]))
    assert main(["calibrate", str(short), "--profile", "toyota-rav4", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    status = {f["check"]: f["status"] for f in doc["findings"]}
    for check in ("wheel_order", "yaw_rate.sign", "steering_wheel_angle.sign", "lateral_accel.sign", "units"):
        assert status[check] == "undetermined"
    assert not any(e["determined"] for e in doc["estimates"].values())
    assert main(["calibrate", str(short), "--profile", "toyota-rav4"]) == 0
    assert "no inconsistency found, but the drives cannot tell" in capsys.readouterr().out


def test_a_python_can_csv_log_gives_the_same_calibration(tmp_path: Path) -> None:
    """The non-candump reader path (cvsi_can.io.logs) decodes to the same drive."""
    import base64

    from cvsi_can.io.candump import iter_frames

    csv = tmp_path / "rav4.csv"
    rows = ["timestamp,arbitration_id,extended,remote,error,dlc,data"]
    for _, _, fr in iter_frames(RAV4_LOG):
        data = base64.b64encode(fr.data).decode()
        rows.append(f"{fr.timestamp:.6f},{fr.arbitration_id:x},0,0,0,{len(fr.data)},{data}")
    csv.write_text("\n".join(rows) + "\n")
    cfg = load_config(None, "toyota-rav4")
    a = calibrate(cfg, [read_drive(RAV4_LOG, cfg)])
    b = calibrate(cfg, [read_drive(csv, cfg)])
    assert [(f.check, f.status) for f in a.findings] == [(f.check, f.status) for f in b.findings]
    ea, eb = a.quantities["yaw_rate_offset"].estimate, b.quantities["yaw_rate_offset"].estimate
    assert ea is not None and eb is not None and ea.value == pytest.approx(eb.value, abs=1e-9)
