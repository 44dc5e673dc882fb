"""Figures render headless, at the expected pixel size, with the expected axes and data.

Physics is checked against independent numbers: docs/method.md §3 (vch = 25 m/s, complex poles above
20.4 km/h, double pole at the origin for c = 0) and the analytic steady state (Eq. 9).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest

pytest.importorskip("matplotlib")

from cvsi_can import plot
from cvsi_can.cli import main
from cvsi_can.config import load_config
from cvsi_can.crc import e2e_crc
from cvsi_can.params import VehicleParams

DATA = Path(__file__).resolve().parent / "files" / "rav4"
P = VehicleParams()  # paper Table 1
IL = P.steering_ratio * P.wheelbase  # i_st * l = 36.855 m
VCH2 = 624.96  # docs/method.md §3, m²/s²


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def eq9(v: float, swa: float) -> float:
    """Steady-state yaw rate (Eq. 9) with docs/method.md §3's vch², written out independently."""
    return v * swa / IL / (1.0 + v * v / VCH2)


# ----------------------------------------------------------------------------- model figures


def test_model_figures_write_four_pngs_of_the_expected_size(tmp_path: Path) -> None:
    paths = plot.model_figures(P, tmp_path)
    assert [p.name for p in paths] == list(plot.MODEL_FIGURES)
    sizes = [png_size(p) for p in paths]
    assert sizes == [(800, 600), (800, 500), (800, 600), (800, 500)]
    for p in paths:
        assert 5_000 < p.stat().st_size < 150_000


def test_root_locus_speed_figure_axes_and_physics() -> None:
    fig = plot.root_locus_speed_figure(P)
    ax, cbar = fig.axes  # the locus and its colour bar
    assert ax.get_xlabel() == "Re(s) [1/s]"
    assert ax.get_ylabel() == "Im(s) [1/s]"
    assert cbar.get_ylabel() == "vehicle speed v [km/h]"
    assert "Fig. 2" in ax.get_title()
    assert "complex pair above 20.4 km/h" in ax.get_title()  # docs/method.md §3: 5.68 m/s
    assert "vch = 25.0 m/s" in ax.get_title()
    poles, zeros = ax.collections[:2]
    pts = np.asarray(poles.get_offsets())
    assert len(pts) == 2 * 200
    assert np.all(pts[:, 0] < 0.0)  # stable over 7.2..180 km/h (paper §3.1)
    speeds = np.asarray(poles.get_array())
    assert speeds.min() == pytest.approx(7.2) and speeds.max() == pytest.approx(180.0)
    # below the branch point the pair is real, above it complex
    assert np.all(pts[speeds < 20.0, 1] == 0.0)
    assert np.all(np.abs(pts[speeds > 21.0, 1]) > 0.0)
    # the yaw-rate zero of G11 = (b2 s + a21 b1 − a11 b2)/D is real and negative: s = −cR l /(m v lF)
    z = np.asarray(zeros.get_offsets())
    assert np.all(z[:, 1] == 0.0) and np.all(z[:, 0] < 0.0)
    v = 50.0
    expected = -P.rear_cornering_stiffness * P.wheelbase / (P.mass * v * P.cg_to_front_axle)
    assert np.min(np.abs(z[:, 0] - expected)) < 1e-6
    plot._pyplot().close(fig)


def test_branch_speed_matches_spec() -> None:
    assert plot.branch_speed(P) == pytest.approx(5.68, abs=0.01)


def test_root_locus_stiffness_figure_double_pole_at_origin() -> None:
    fig = plot.root_locus_stiffness_figure(P)
    ax, cbar = fig.axes
    assert "Fig. 4" in ax.get_title() and "cR = 1.20 c'F" in ax.get_title() and "v = 14 m/s" in ax.get_title()
    assert cbar.get_ylabel() == "rear cornering stiffness cR [N/rad]"
    poles = ax.collections[0]
    pts = np.asarray(poles.get_offsets())
    stiff = np.asarray(poles.get_array())
    assert stiff.min() == 0.0 and stiff.max() == 100000.0
    at_zero = pts[stiff == 0.0]
    assert at_zero.shape == (2, 2) and np.allclose(at_zero, 0.0)  # paper §3.2
    assert np.all(pts[stiff > 0.0, 0] < 0.0)
    plot._pyplot().close(fig)


@pytest.mark.parametrize(
    ("builder", "label_prefix", "speeds"),
    [
        (plot.step_response_speed_figure, "v = ", [10.0, 20.0, 30.0, 40.0, 50.0]),
        (plot.step_response_stiffness_figure, "cR = ", [14.0] * 5),
    ],
)
def test_step_response_figures_settle_on_eq9(builder: Any, label_prefix: str, speeds: list[float]) -> None:
    fig = builder(P)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "time after the step [s]"
    assert ax.get_ylabel() == "yaw rate ψ̇ [deg/s]"
    curves = [ln for ln in ax.lines if ln.get_label().startswith(label_prefix)]
    assert len(curves) == 5
    assert len(ax.lines) == 10  # five responses + five steady-state lines
    step = math.radians(10.0)
    for curve, v in zip(curves, speeds, strict=True):
        y = np.asarray(curve.get_ydata())
        assert y[0] == 0.0
        if label_prefix == "v = ":
            # default vehicle: final value = Eq. 9 with vch = 25 m/s
            assert y[-1] == pytest.approx(math.degrees(eq9(v, step)), rel=0.01)
    if label_prefix == "cR = ":
        # cR = 60000 (the Table 1 vehicle) is the third curve
        y = np.asarray(curves[2].get_ydata())
        assert y[-1] == pytest.approx(math.degrees(eq9(14.0, step)), rel=0.01)
        finals = [float(np.asarray(c.get_ydata())[-1]) for c in curves]
        assert finals == sorted(finals)  # stiffer tyres, more yaw gain (less understeer)
    plot._pyplot().close(fig)


# ----------------------------------------------------------------------------- drive figure


def write_replay_csv(path: Path, n: int = 800) -> dict[str, np.ndarray]:
    t = 1000.0 + np.arange(n) * 0.01
    v = np.where(np.arange(n) < 50, 1.0, 20.0)  # first 0.5 s below v_min: not available
    swa = np.radians(30.0) * np.sin(2 * np.pi * 0.5 * (t - t[0]))
    yaw = np.array([eq9(a, b) for a, b in zip(v, swa, strict=True)])
    valid = v >= 2.0
    cvsi = np.where(np.abs(swa) < 0.087, 0, 1)
    cvsi[600:650] = 5
    rows = ["time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid"]
    for i in range(n):
        vch2 = "" if abs(swa[i]) < 0.087 else f"{VCH2:.2f}"
        rows.append(
            f"{t[i]:.3f},{v[i]:.3f},{swa[i]:.6f},{yaw[i]:.6f},{v[i] * yaw[i]:.5f},{vch2},"
            f"{cvsi[i] if valid[i] else ''},{int(valid[i])}"
        )
    path.write_text("\n".join(rows) + "\n")
    return {"t": t, "v": v, "swa": swa, "yaw": yaw, "valid": valid, "cvsi": cvsi}


def write_truth_csv(path: Path, d: dict[str, np.ndarray]) -> None:
    rows = ["time,cvsi_true,vch2_true,speed,steering_wheel_angle,yaw_rate,lateral_accel,beta"]
    for i in range(len(d["t"])):
        rows.append(f"{d['t'][i]:.3f},{d['cvsi'][i]},{VCH2},{d['v'][i]},{d['swa'][i]},{d['yaw'][i]},0.0,0.0")
    path.write_text("\n".join(rows) + "\n")


def test_drive_figure_panels_labels_and_data(tmp_path: Path) -> None:
    d = write_replay_csv(tmp_path / "r.csv")
    write_truth_csv(tmp_path / "t.csv", d)
    tl = plot.read_replay_csv(tmp_path / "r.csv")
    tr = plot.read_truth_csv(tmp_path / "t.csv")
    fig = plot.drive_figure(tl, P, tr)
    axes = fig.axes
    assert len(axes) == 6
    labels = [ax.get_ylabel() for ax in axes]
    assert labels[0] == "steering wheel\nangle δst [deg]"
    assert labels[1] == "yaw rate ψ̇\n[deg/s]"
    assert labels[2] == "lateral accel. ÿ\n[m/s²]"
    assert labels[3] == "speed v\n[km/h]"
    assert labels[4].startswith("vch = sgn(vch²)√|vch²|\n[m/s]")
    assert labels[5] == "CVSI (grey: n/a)"
    assert axes[5].get_xlabel() == "time [s] from 1000.000 (log clock)"
    # line counts: data (+ references) + truth
    assert [len(ax.lines) for ax in axes] == [2, 4, 4, 2, 4, 2]
    # δst in degrees; kinematic yaw rate = v δst/(i_st l) in deg/s; Eq. 9 curve
    swa_line = axes[0].lines[0]
    assert np.allclose(swa_line.get_ydata(), np.degrees(d["swa"]), atol=1e-4)
    yaw_ax = axes[1]
    by_label = {ln.get_label(): np.asarray(ln.get_ydata()) for ln in yaw_ax.lines}
    assert np.allclose(by_label["kinematic v·δst/(i_st·l)"], np.degrees(d["v"] * d["swa"] / IL), atol=1e-4)
    assert np.allclose(by_label["model steady state (Eq. 9)"], by_label["ψ̇ measured (core input)"], atol=1e-3)
    assert np.allclose(axes[3].lines[0].get_ydata(), d["v"] * 3.6)
    vch = np.asarray(axes[4].lines[0].get_ydata())
    assert np.nanmax(vch) == pytest.approx(25.0, abs=0.01)
    # CVSI: a step plot, NaN while not available, class names on the axis, unstable ones in red
    cv = axes[5].lines[0]
    assert cv.get_drawstyle() == "steps-post"
    y = np.asarray(cv.get_ydata())
    assert np.all(np.isnan(y[:50])) and not np.any(np.isnan(y[50:]))
    assert set(np.unique(y[50:])) == {0.0, 1.0, 5.0}
    ticks = [t.get_text() for t in axes[5].get_yticklabels()]
    assert ticks == ["-1 straight unstable", "0 straight stable", "1 understeer", "2 neutral", "3 oversteer",
                     "4 high oversteer", "5 break away"]
    colours = {t.get_text(): t.get_color() for t in axes[5].get_yticklabels()}
    assert colours["5 break away"] == colours["-1 straight unstable"] == colours["4 high oversteer"] == "#a50f15"
    assert colours["1 understeer"] != "#a50f15"
    # the one break-away run (rows 600..649, t = 6.00..6.50 s) is shaded on every trace
    for ax in axes[:5]:
        spans = [p for p in ax.patches if p.get_alpha() == 0.08]
        assert len(spans) == 1
        extent = spans[0].get_extents().transformed(ax.transData.inverted())
        x0, x1 = extent.x0, extent.x1
        assert (x0, x1) == (pytest.approx(6.0), pytest.approx(6.5))
    out = plot.save_figure(fig, tmp_path / "drive.png")
    assert png_size(out) == (1250, 1200)
    assert out.stat().st_size < 150_000


def test_cli_plot_csv_with_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = write_replay_csv(tmp_path / "r.csv", 300)
    write_truth_csv(tmp_path / "t.csv", d)
    out = tmp_path / "fig.png"
    assert main(["plot", str(tmp_path / "r.csv"), "-o", str(out), "--truth", str(tmp_path / "t.csv"),
                 "--dpi", "50"]) == 0
    assert png_size(out) == (625, 600)
    assert capsys.readouterr().out.strip() == str(out)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("time,speed\n1,2\n", "r.csv:1: missing column(s) steering_wheel_angle"),
        ("time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid\n1,2,0,0,0,,1,1\n1.01,x,0,0,0,,1,1\n",
         "r.csv:3: column 'speed': 'x' is not a number"),
        ("time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid\n1,2,0,0,0,,,1\n",
         "r.csv:2: column 'cvsi'"),
        ("time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid\n1,2,0,0,0,,9,1\n",
         "expected a class -1..5"),
        ("time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid\n", "no data rows"),
    ],
)
def test_bad_csv_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str,
                                  message: str) -> None:
    (tmp_path / "r.csv").write_text(content)
    assert main(["plot", str(tmp_path / "r.csv"), "-o", str(tmp_path / "x.png")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def write_candump(path: Path, seconds: float = 3.0) -> tuple[float, float, float]:
    """A steady left turn on the default bus (dbc/cvsi.dbc), CRC and counters as docs/method.md §7."""
    cfg = load_config()
    db: Any = cantools.database.load_file(cfg.signals.dbc)
    v, swa = 20.0, math.radians(30.0)
    yaw = eq9(v, swa)
    counters: dict[str, int] = {}

    def frame(name: str, **sig: float) -> str:
        m = db.get_message_by_name(name)
        c = counters.get(name, 0)
        counters[name] = (c + 1) % 16
        data = bytearray(m.encode({"CRC": 0, "Counter": c, **sig}, strict=False))
        data[0] = e2e_crc(m.frame_id, data)
        return f"{m.frame_id:03X}#{data.hex().upper()}"

    lines = []
    for k in range(int(seconds * 100)):
        t = 1700000000.0 + k * 0.01
        steer = frame("SteeringWheel", SteeringWheelAngle=math.degrees(swa), SteeringWheelSpeed=0)
        lines.append(f"({t:.6f}) can0 {steer}")
        lines.append(f"({t + 0.001:.6f}) can0 "
                     f"{frame('ESP_Sensors', YawRate=math.degrees(yaw), LateralAccel=v * yaw, LongitudinalAccel=0)}")
        if k % 2 == 0:
            ws = {f"WheelSpeed{w}": v * 3.6 for w in ("FL", "FR", "RL", "RR")}
            lines.append(f"({t + 0.002:.6f}) can0 {frame('WheelSpeeds', **ws)}")
    path.write_text("\n".join(lines) + "\n")
    return v, swa, yaw


def test_candump_log_is_decoded_through_the_profile(tmp_path: Path) -> None:
    v, swa, yaw = write_candump(tmp_path / "drive.log")
    tl = plot.load_ticks(tmp_path / "drive.log", load_config())
    # ticks at t0 + k/100 up to the last frame (2.992 s): 300 ticks
    assert len(tl.time) == 300
    assert tl.time[0] == pytest.approx(1700000000.0)
    assert np.allclose(np.diff(tl.time), 0.01, atol=1e-6)
    late = slice(200, None)  # after the input filters settled
    assert np.allclose(tl.speed[late], v, rtol=2e-3)
    assert np.allclose(tl.steering_wheel_angle[late], swa, rtol=2e-3)
    assert np.allclose(tl.yaw_rate[late], yaw, rtol=5e-3, atol=2e-3)
    fig = plot.drive_figure(tl, P)
    assert len(fig.axes) == 6
    plot._pyplot().close(fig)


def test_candump_without_profile_frames_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "x.log").write_text("(1.000000) can0 7FF#00\n")
    with pytest.raises(plot.PlotError, match="no input message of profile 'default' is in the log"):
        plot.load_ticks(tmp_path / "x.log", load_config())
    (tmp_path / "y.log").write_text("(1.000000) can0 7FF#00\nnot a candump line\n")
    with pytest.raises(plot.PlotError, match=r"y\.log:2"):
        plot.load_ticks(tmp_path / "y.log", load_config())


def test_real_rav4_log_renders(tmp_path: Path) -> None:
    """comma2k19 (comma.ai), MIT licence: 60 s commute, speed 8–20 m/s (data/README.md)."""
    cfg = load_config(profile="toyota-rav4")
    tl = plot.load_ticks(DATA / "rav4-comma2k19-seg40.log", cfg)
    assert 59.0 < tl.time[-1] - tl.time[0] < 61.0
    moving = tl.speed[np.isfinite(tl.speed)]
    assert np.percentile(moving, 5) > 7.5
    assert np.percentile(moving, 95) < 20.5
    fig = plot.drive_figure(tl, cfg.vehicle, steering_limit=cfg.classifier.steering_wheel_angle_limit)
    # a gentle commute: the wheel never leaves the straight-run band, so the vch panel is empty —
    # and says so, with the share of the ticks (issue 17: it used to be blank without a word)
    (box,) = fig.axes[4].texts
    assert box.get_text().startswith("vch not evaluated on this drive\nstraight driving, |δst| < δst,Lim = 5.0°:")
    straight = np.mean(tl.cvsi == 0)
    assert straight > 0.99 and f"{100 * straight:.1f} %" in box.get_text()
    assert np.all(np.isnan(fig.axes[4].lines[0].get_ydata()))
    out = plot.save_figure(fig, tmp_path / "rav4.png")
    assert png_size(out) == (1250, 1200)


# ----------------------------------------------------------------------------- vch panel (issue 17 item 7)


def timeline(vch2: list[float], cvsi: list[float], speed: float = 15.0) -> plot.TickTable:
    n = len(vch2)
    cv = np.asarray(cvsi, dtype=float)
    return plot.TickTable(
        time=np.arange(n) * 0.01, speed=np.full(n, speed), steering_wheel_angle=np.full(n, 0.3),
        yaw_rate=np.full(n, 0.1), lateral_accel=np.full(n, 1.5), vch2=np.asarray(vch2, dtype=float),
        cvsi=cv, valid=~np.isnan(cv),
    )


def vch_line(tl: plot.TickTable) -> tuple[np.ndarray, np.ndarray]:
    fig = plot.drive_figure(tl, P, steering_limit=0.087)
    line = fig.axes[4].lines[0]
    assert line.get_label() == "vch measured"
    x, y = np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)
    plot._pyplot().close(fig)
    return x, y


def test_vch_is_drawn_only_where_the_decision_logic_evaluated_it() -> None:
    # as the core writes a slalom's steering zero crossing: a vch² on straight-run ticks (class 0,
    # decided on |ψ̇| alone), none on a low-excitation tick (class held at 1), n/a at the start
    nan = math.nan
    tl = timeline([625.0, 625.0, 1047.0, 1585.0, nan, 700.0, 650.0], [nan, 1, 0, 0, 1, 1, 1])
    _, y = vch_line(tl)
    assert np.isnan(y[[0, 2, 3, 4]]).all()
    assert y[[1, 5, 6]] == pytest.approx(np.sqrt([625.0, 700.0, 650.0]))
    gaps, empty = plot.not_evaluated_note(tl, 0.087)
    assert not empty
    assert gaps == ("not evaluated — straight driving, |δst| < δst,Lim = 5.0°: 28.6 %; "
                    "low excitation: 14.3 %; not available: 14.3 %")


def test_vch_line_is_cut_where_it_passes_through_infinity_not_through_zero() -> None:
    # neutral steer: q crosses 0, vch goes out through +inf and comes back from -inf (the values the
    # slalom showed: 19917, then -6183 m²/s² at 15 m/s); a line between them would cross the
    # break-away band -v < vch < 0 where the car never was
    tl = timeline([2000.0, 19917.0, -6183.0, -2000.0], [1, 2, 2, 2])
    x, y = vch_line(tl)
    assert len(y) == 5 and np.isnan(y[2]) and np.isnan(x[2])  # one break, between the 2nd and 3rd tick
    assert x[[0, 1, 3, 4]] == pytest.approx([0.0, 0.01, 0.02, 0.03])
    finite = y[np.isfinite(y)]
    assert finite == pytest.approx([math.sqrt(2000.0), 100.0, -math.sqrt(6183.0), -math.sqrt(2000.0)])  # ±100 clip
    # a real pass through vch = 0 (ψ̇ through zero: q from +inf to -inf, |vch| < v) stays one line
    tl = timeline([50.0, 10.0, -10.0, -50.0], [1, 1, 5, 5])
    _, y = vch_line(tl)
    assert len(y) == 4 and not np.isnan(y).any()


def test_simulated_slalom_vch_never_jumps_across_the_break_away_band(tmp_path: Path) -> None:
    """The slalom through the real pipeline (simulator, candump, replay core): the plotted vch
    has no segment from above 0 to below −v or back — the ±100 m/s spikes of issue 17."""
    log = tmp_path / "slalom.log"
    assert main(["simulate", "--scenario", "slalom", "--seed", "1", "--duration", "5", "-o", str(log)]) == 0
    cfg = load_config()
    tl = plot.load_ticks(log, cfg)
    # it crosses straight running, and vch² changes sign (q through 0: vch out through infinity) — the
    # classes need not show neutral there, since the lagged reference keeps the verdict at 1
    vch2 = tl.vch2[np.isfinite(tl.vch2)]
    assert np.isin(tl.cvsi, [0.0]).any() and (vch2 > 0).any() and (vch2 < 0).any()
    fig = plot.drive_figure(tl, cfg.vehicle, steering_limit=cfg.classifier.steering_wheel_angle_limit)
    y = np.asarray(fig.axes[4].lines[0].get_ydata(), dtype=float)
    v = float(np.nanmedian(tl.speed))
    a, b = y[:-1], y[1:]
    jumps = np.isfinite(a) & np.isfinite(b) & (((a > 0) & (b < -v)) | ((a < -v) & (b > 0)))
    assert not jumps.any(), np.flatnonzero(jumps)
    assert fig.axes[4].get_title(loc="left").startswith("gaps: vch not evaluated — straight driving")
    plot._pyplot().close(fig)


def test_legends_sit_outside_the_panels(tmp_path: Path) -> None:
    # a legend inside a panel covers part of the drive (the yaw-rate rise of the break-away)
    d = write_replay_csv(tmp_path / "r.csv")
    write_truth_csv(tmp_path / "t.csv", d)
    fig = plot.drive_figure(plot.read_replay_csv(tmp_path / "r.csv"), P, plot.read_truth_csv(tmp_path / "t.csv"))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    for ax in fig.axes:
        legend = ax.get_legend()
        assert legend is not None, ax.get_ylabel()
        box, panel = legend.get_window_extent(renderer), ax.get_window_extent(renderer)
        assert box.x0 >= panel.x1, ax.get_ylabel()
        assert box.x1 <= fig.bbox.x1 + 1, f"{ax.get_ylabel()}: legend cut off at the figure's edge"
    plot._pyplot().close(fig)


def test_replay_csv_with_an_infinite_vch2_is_read_as_neutral(tmp_path: Path) -> None:
    # q exactly 0 gives vch² = inf; the replay writes repr(inf) = 'inf', and plot must read it
    rows = ["time,speed,steering_wheel_angle,yaw_rate,lateral_accel,vch2,cvsi,valid",
            "1.00,15,0.3,0.1,1.5,inf,2,1", "1.01,15,0.3,0.1,1.5,600,1,1"]
    (tmp_path / "r.csv").write_text("\n".join(rows) + "\n")
    tl = plot.read_replay_csv(tmp_path / "r.csv")
    assert math.isinf(tl.vch2[0]) and tl.vch2[1] == 600.0
    _, y = vch_line(tl)
    assert y[0] == 100.0


def test_csv_columns_are_the_documented_contract() -> None:
    # docs/method.md §7, written out here: plot reads what replay and simulate write, by these names
    assert plot.REPLAY_COLUMNS == ("time", "speed", "steering_wheel_angle", "yaw_rate", "lateral_accel", "vch2",
                                   "cvsi", "valid")
    assert plot.TRUTH_COLUMNS == ("time", "cvsi_true", "vch2_true", "speed", "steering_wheel_angle", "yaw_rate",
                                  "lateral_accel", "beta")
