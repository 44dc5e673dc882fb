#!/usr/bin/env python3
"""Regenerate docs/figures/*.png, the monitor capture and docs/figures.md.

    python docs/make_figures.py            # from the repository root; needs the [plot] and [monitor] extras

1. paper Fig. 2–5 from the model (the same as ``cvsi-can model --plot docs/figures``);
2. ``cvsi-can plot`` of the real RAV4 recording (comma2k19 (comma.ai), MIT licence) if
   the shipped recording (tests/files/rav4), and of two simulated drives with their truth overlaid;
3. a capture of ``cvsi-can monitor --watch`` during the simulated break-away drive, the
   daemon's CVSI_Status frames alongside the inputs on a virtual bus (see :func:`monitor_capture`).

Deterministic: the same code gives the same files (the simulator is seeded).
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"
PAGE = ROOT / "docs" / "figures.md"  # written whole: edit this script, not the page
DATA = ROOT / "tests" / "files" / "rav4"
SIM = (("slalom", 0), ("breakaway", 0))  # seed 0: the values the scenario documents (the paper's slalom)
CAPTURE_AT = 3.7  # s into the break-away drive: the car is sliding


def simulate(scenario: str, seed: int, outdir: Path) -> tuple[Path, Path]:
    log, truth = outdir / f"{scenario}.log", outdir / f"{scenario}-truth.csv"
    subprocess.run(
        [sys.executable, "-m", "cvsi_can", "simulate", "--scenario", scenario, "--seed", str(seed),
         "-o", str(log), "--truth", str(truth)],
        check=True,
    )
    return log, truth


def monitor_capture(log: Path) -> tuple[str, str]:
    """(plain text, SVG) of ``cvsi-can monitor --watch`` ``CAPTURE_AT`` s into ``log``.

    Deterministic: the daemon's CVSI_Status frames are those ``cvsi-can replay -o`` produces
    (the same core and timeline rule as ``cvsi-can run``; the replay reproduces a recorded
    daemon byte for byte), merged with the input frames and played onto a virtual bus with
    the log's own timestamps; the monitor's clock is the log clock (2 ms after the last frame).
    """
    import can
    from rich.console import Console

    from cvsi_can.config import load_config
    from cvsi_can.io.candump import iter_frames
    from cvsi_can.monitor import BusMonitor, render_rich, render_text, run_monitor
    from cvsi_can.replay import ReplayOptions, replay_file

    config = load_config()
    merged = log.with_name(log.stem + "-with-status.log")
    replay_file(log, config, options=ReplayOptions(merge=True), log_out=merged)
    frames = [f for _, _, f in iter_frames(merged)]
    t_cut = frames[0].timestamp + CAPTURE_AT
    frames = [f for f in frames if f.timestamp <= t_cut]
    # an in-process virtual bus: the name is only a label (nothing touches a real vcan0)
    player = can.Bus(interface="virtual", channel="vcan0", preserve_timestamps=True)
    monitor_bus = can.Bus(interface="virtual", channel="vcan0")
    monitor = BusMonitor(config, "watch", "virtual:vcan0")
    try:
        for f in frames:
            player.send(can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id, data=f.data,
                                    is_extended_id=f.is_extended_id))

        def clock() -> float:
            return (monitor.last_timestamp if monitor.last_timestamp is not None else frames[0].timestamp) + 0.002

        snap = run_monitor(monitor_bus, monitor, clock=clock, should_stop=lambda: monitor.frames >= len(frames))
    finally:
        player.shutdown()
        monitor_bus.shutdown()
    text = render_text(snap)
    console = Console(record=True, width=104, file=io.StringIO())
    console.print(render_rich(snap))
    return text, console.export_svg(title="cvsi-can monitor")


def class_histogram(tl: Any) -> str:
    """'0 straight stable 97.1 %, 1 understeer 2.9 %' over the ticks of a timeline (n/a included)."""
    from cvsi_can.types import Cvsi

    n = len(tl.cvsi)

    def pct(c: int) -> str:
        return f"{100.0 * c / n:.1f} %" if 100.0 * c / n >= 0.1 else f"{c} tick{'s' if c > 1 else ''}"

    parts = []
    for k in Cvsi:
        c = int(np.sum(tl.cvsi == int(k)))
        if c:
            parts.append(f"{int(k)} {k.label} {pct(c)}")
    na = int(np.sum(np.isnan(tl.cvsi)))
    if na:
        parts.append(f"not available {pct(na)}")
    unstable = int(np.sum(np.isin(tl.cvsi, [int(k) for k in Cvsi if k.unstable])))
    return ", ".join(parts) + f" of {n} ticks; {unstable} ticks of an unstable class (−1, 4, 5)"


def first_unstable(t: np.ndarray, cvsi: np.ndarray) -> str:
    idx = np.flatnonzero(np.isin(cvsi, (-1, 4, 5)))
    return "never" if idx.size == 0 else f"{t[idx[0]] - t[0]:.2f} s"


def class_sequence(cvsi: np.ndarray, rate: float, min_ticks: int = 1) -> str:
    """Run-length sequence of classes: '1 (3.30 s) → 3 (0.05 s) → …'."""
    out: list[str] = []
    i = 0
    while i < len(cvsi):
        j = i
        while j < len(cvsi) and (cvsi[j] == cvsi[i] or (np.isnan(cvsi[j]) and np.isnan(cvsi[i]))):
            j += 1
        if j - i >= min_ticks:
            name = "n/a" if np.isnan(cvsi[i]) else str(int(cvsi[i]))
            out.append(f"{name} ({(j - i) / rate:.2f} s)")
        i = j
    return " → ".join(out)


def write_markdown(pngs: list[Path], capture: str, notes: dict[str, str]) -> Path:
    def img(name: str, alt: str) -> str:
        return f"![{alt}](figures/{name})" if (FIGURES / name).exists() else f"*({name} not generated)*"

    md = f"""# Figures

<!-- generated by docs/make_figures.py: edit the script, not this page -->

Generated by one command from the repository root (needs `pip install -e '.[plot,monitor]'`):

```sh
python docs/make_figures.py
```

PNG files in `docs/figures/` (100 dpi). The model's figures come from `cvsi_can.model` itself;
`cvsi-can model --plot DIR` writes the same four files.

## The single-track model (paper Fig. 2–5, Table 1 vehicle)

{img("fig2_root_locus_speed.png", "Root locus of the yaw-rate transfer function over speed")}

Fig. 2 — poles (x) and the zero (o) of ψ̇/δst for v = 7.2…180 km/h, cR = 1.2 c'F = 60000 N/rad.
Both poles stay in the left half-plane; the real pair meets and turns complex at 20.4 km/h.

{img("fig3_step_response_speed.png", "Yaw-rate step responses at several speeds")}

Fig. 3 — yaw rate after a 10° steering-wheel step at 36…180 km/h; dotted: the steady state of
Eq. 9, (v / (i_st l)) / (1 + v²/vch²) with vch = 25.0 m/s. Faster means less damped.

{img("fig4_root_locus_stiffness.png", "Root locus over cornering stiffness")}

Fig. 4 — the same over cR ∈ [0, 100000] N/rad (c'F = cR / 1.2) at v = 14 m/s: a double pole at
the origin for cR = c'F = 0 (icy road), better damped and faster as the tyres stiffen.

{img("fig5_step_response_stiffness.png", "Yaw-rate step responses for several cornering stiffnesses")}

Fig. 5 — yaw-rate step responses at 14 m/s for cR = 20000…100000 N/rad.

## Drives (`cvsi-can plot`, in the spirit of the paper's Fig. 9–11)

Panels: steering-wheel angle [deg]; yaw rate [deg/s] against the kinematic v·δst/(i_st·l) and
the model's steady state (Eq. 9); lateral acceleration [m/s²] likewise (Eq. 10); speed [km/h];
vch = sgn(vch²)·√|vch²| [m/s] (clipped at ±100 m/s; the shaded band −v < vch < 0 is break-away);
CVSI as a step plot over coloured class bands (unstable classes in red, grey = not available).
The black lines are the conditioned inputs the core classified; dashed orange is the
simulator's truth when `--truth` is given. Legends sit right of the panels, off the curves.

vch is drawn only on the ticks where the decision logic used it — a cornering class (1–5)
with enough excitation ([method.md §6](method.md#6-decision-logic)); the panel's title gives
the share of the other ticks and why (straight run, low excitation, not available), and a
panel with nothing evaluated says so in the middle. Where vch² changes sign through neutral
steer (q through 0), vch leaves through +∞ and returns from −∞: the line is cut there
rather than drawn across the break-away band.

```sh
cvsi-can simulate --scenario breakaway --seed 0 -o drive.log --truth truth.csv
cvsi-can plot drive.log --truth truth.csv -o breakaway.png
```

{img("sim-breakaway.png", "Simulated break-away with the truth overlaid")}

Simulated break-away (default vehicle, steady cornering at 18 m/s until the rear lets go, then
the driver counter-steers). Class sequence, indicator: {notes.get("breakaway", "-")};
truth: {notes.get("breakaway_truth", "-")}; {notes.get("breakaway_first", "")}.

{img("sim-slalom.png", "Simulated slalom with the truth overlaid")}

Simulated slalom (0.5 Hz, the paper's experiment): the yaw rate lags the steering wheel, so the
kinematic and steady-state curves lead the measured one. Classes over the drive:
{notes.get("slalom", "-")}.

{img("rav4-commute.png", "Real RAV4 commute")}

A real drive: 60 s of a 2017 Toyota RAV4 commute, comma2k19 (comma.ai), MIT licence
(`cvsi-can plot tests/files/rav4/rav4-comma2k19-seg40.log --profile toyota-rav4 -o rav4.png`).
The steering wheel stays within ±5° (δst,Lim), so every tick is a straight run and the vch
panel is empty, as it says; classes over the drive: {notes.get("rav4", "-")}.

## Live monitor (`cvsi-can monitor`)

`cvsi-can monitor -i socketcan -c can0` shows the bus as the daemon sees it: the current class
(from the daemon's CVSI_Status frames with `--watch`, the default, CRC and alive counter checked;
or from the core run locally on the inputs with `--core`), vch, every input with its value,
rate and freshness against its staleness timeout, and the fault counters. `--once` prints one
plain-text snapshot; without a terminal it prints plain text every `--refresh` seconds. Below:
{CAPTURE_AT} s into the simulated break-away, the daemon's CVSI_Status frames (as `cvsi-can replay -o`
reproduces them) on the bus with the inputs — the car is sliding while the driver
counter-steers. The live view needs the `[monitor]` extra (rich); `docs/figures/monitor.svg` is the same
snapshot as rich draws it.

![cvsi-can monitor](figures/monitor.svg)

```text
{capture.rstrip()}
```
"""
    PAGE.write_text(md, encoding="utf-8")
    return PAGE


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-monitor", action="store_true", help="skip the monitor capture (takes ~5 s)")
    args = parser.parse_args()
    from cvsi_can.config import load_config
    from cvsi_can.plot import drive_figure, load_ticks, model_figures, read_truth_csv, save_figure

    FIGURES.mkdir(parents=True, exist_ok=True)
    pngs = model_figures(load_config().vehicle, FIGURES)
    notes: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        logs = {}
        for scenario, seed in SIM:
            cfg = load_config()
            log, truth_csv = simulate(scenario, seed, Path(tmp))
            logs[scenario] = log
            tl, truth = load_ticks(log, cfg), read_truth_csv(truth_csv)
            title = f"cvsi-can simulate --scenario {scenario} --seed {seed} (default vehicle)"
            lim = cfg.classifier.steering_wheel_angle_limit
            fig = drive_figure(tl, cfg.vehicle, truth, title, steering_limit=lim)
            pngs.append(save_figure(fig, FIGURES / f"sim-{scenario}.png"))
            notes[scenario] = class_histogram(tl)
            if scenario == "breakaway":
                notes["breakaway"] = class_sequence(tl.cvsi, cfg.loop.rate)
                notes["breakaway_truth"] = class_sequence(truth.cvsi_true, cfg.loop.rate)
                notes["breakaway_first"] = (f"first unstable class at {first_unstable(tl.time, tl.cvsi)} "
                                            f"(truth: {first_unstable(truth.time, truth.cvsi_true)})")
        rav4 = DATA / "rav4-comma2k19-seg40.log"
        if rav4.is_file():
            cfg = load_config(profile="toyota-rav4")
            tl = load_ticks(rav4, cfg)
            title = "2017 Toyota RAV4 commute — comma2k19 (comma.ai), MIT licence"
            lim = cfg.classifier.steering_wheel_angle_limit
            fig = drive_figure(tl, cfg.vehicle, None, title, steering_limit=lim)
            pngs.append(save_figure(fig, FIGURES / "rav4-commute.png"))
            notes["rav4"] = class_histogram(tl)
        else:
            print(f"note: {rav4} not found; rav4-commute.png not regenerated", file=sys.stderr)
        capture_txt = FIGURES / "monitor.txt"
        if not args.no_monitor:
            text, svg = monitor_capture(logs["breakaway"])
            capture_txt.write_text(text, encoding="utf-8")
            (FIGURES / "monitor.svg").write_text(svg, encoding="utf-8")
    capture = capture_txt.read_text(encoding="utf-8") if capture_txt.exists() else "(no capture)"
    md = write_markdown(pngs, capture, notes)
    for p in [*pngs, md]:
        print(f"{p.relative_to(ROOT)}  {p.stat().st_size // 1024} KB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
