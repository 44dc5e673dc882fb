"""Figures: the model's root loci and step responses (paper Fig. 2–5) and drive plots (Fig. 9–11).

matplotlib is an optional extra (``pip install 'cvsi-can[plot]'``).  It is imported lazily,
on the headless ``Agg`` backend, so the rest of the package never needs it and a server
without a display can render figures.  Every figure is built by a pure ``*_figure``
function returning the :class:`matplotlib.figure.Figure` (tests read the axes back from it);
:func:`save_figure` writes it with a fixed pixel size (no tight bounding box).

Units on the axes are engineer-friendly and say so: deg at the steering wheel, deg/s,
km/h for the vehicle speed, m/s for the characteristic velocity (as the paper quotes it).
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .params import VehicleParams
from .replay import CSV_HEADER
from .sim.truth import TRUTH_COLUMNS as _TRUTH_COLUMNS
from .types import Cvsi

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .config import Config

__all__ = [
    "CLASS_COLOURS",
    "DEFAULT_DPI",
    "REPLAY_COLUMNS",
    "TRUTH_COLUMNS",
    "MissingDependencyError",
    "PlotError",
    "Timeline",
    "Truth",
    "branch_speed",
    "load_timeline",
    "model_figures",
    "not_evaluated_note",
    "plot_drive",
    "read_replay_csv",
    "read_truth_csv",
    "root_locus_speed_figure",
    "root_locus_stiffness_figure",
    "save_figure",
    "step_response_speed_figure",
    "step_response_stiffness_figure",
    "timeline_figure",
    "timeline_from_log",
    "vch_evaluated",
    "vch_trace",
]

DEFAULT_DPI = 100
DRIVE_FIGSIZE = (12.5, 12.0)  # inches: six panels plus the legends right of them
RAD2DEG = 180.0 / math.pi
MS2KMH = 3.6

# The CSV contracts of docs/method.md §7, from the modules that write them (one definition each).
REPLAY_COLUMNS: tuple[str, ...] = tuple(CSV_HEADER.split(","))
TRUTH_COLUMNS: tuple[str, ...] = _TRUTH_COLUMNS

# Stable classes in blues/greens, the unstable ones (Cvsi.unstable) in red hues.
CLASS_COLOURS: dict[Cvsi, str] = {
    Cvsi.STRAIGHT_UNSTABLE: "#fb6a4a",
    Cvsi.STRAIGHT_STABLE: "#a1d99b",
    Cvsi.UNDERSTEER: "#6baed6",
    Cvsi.NEUTRAL: "#9ecae1",
    Cvsi.OVERSTEER: "#fdd49e",
    Cvsi.HIGH_OVERSTEER: "#ef3b2c",
    Cvsi.BREAK_AWAY: "#a50f15",
}


class MissingDependencyError(ImportError):
    """The ``[plot]`` extra (matplotlib) is not installed."""


_MISSING = "plotting needs matplotlib: pip install 'cvsi-can[plot]'"
# Fail at import (an ImportError naming the extra) so `from cvsi_can.plot import ...` is the one
# place a caller has to guard; matplotlib itself is still imported only when a figure is drawn.
if importlib.util.find_spec("matplotlib") is None:  # pragma: no cover - exercised only without the extra
    raise MissingDependencyError(_MISSING)


class PlotError(ValueError):
    """An input file cannot be plotted; the message names the file, line and column."""


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or a clear error naming the extra to install."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise MissingDependencyError(_MISSING) from exc
    # Headless by default: a daemon host or CI runner has no display.
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Figure, path: str | Path, dpi: int = DEFAULT_DPI) -> Path:
    """Write ``fig`` as PNG of exactly figsize × dpi pixels and close it."""
    import io

    plt = _pyplot()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    plt.close(fig)
    try:
        from PIL import Image  # matplotlib's own dependency
    except ImportError:  # pragma: no cover
        out.write_bytes(buf.getvalue())
        return out
    # A 256-colour palette keeps line plots sharp at a third of the RGBA size (README-friendly).
    buf.seek(0)
    with Image.open(buf) as img:
        img.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, format="png", optimize=True)
    return out


def _model() -> Any:
    from . import model

    return model


def _scaled_stiffness(params: VehicleParams, rear: float) -> VehicleParams:
    """``params`` with cR = ``rear`` and c'F scaled alike (the paper keeps cR = 1.2 c'F)."""
    cf, cr = params.front_cornering_stiffness, params.rear_cornering_stiffness
    ratio = cf / cr if cr else 1.0 / 1.2
    return dataclasses.replace(params, rear_cornering_stiffness=rear, front_cornering_stiffness=rear * ratio)


def _stiffness_ratio_text(params: VehicleParams) -> str:
    if params.front_cornering_stiffness <= 0:
        return "c'F = 0"
    return f"cR = {params.rear_cornering_stiffness / params.front_cornering_stiffness:.2f} c'F"


# ---------------------------------------------------------------------------------------
# Model figures (paper Fig. 2–5)
# ---------------------------------------------------------------------------------------


def _root_locus(
    ax: Axes, plist: Sequence[VehicleParams], speeds: Sequence[float], values: np.ndarray, cmap_name: str
) -> Any:
    """Poles (x) and zeros (o) of G11 coloured by ``values``; returns the scatter for a colour bar."""
    plt = _pyplot()
    m = _model()
    pole_re: list[float] = []
    pole_im: list[float] = []
    pole_c: list[float] = []
    zero_re: list[float] = []
    zero_c: list[float] = []
    for p, v, val in zip(plist, speeds, values, strict=True):
        for s in np.atleast_1d(m.poles(p, v)):
            pole_re.append(float(np.real(s)))
            pole_im.append(float(np.imag(s)))
            pole_c.append(float(val))
        for z in m.transfer_functions(p, v)["G11"].zeros:
            zero_re.append(float(np.real(z)))
            zero_c.append(float(val))
    lo, hi = float(np.min(values)), float(np.max(values))
    sc = ax.scatter(pole_re, pole_im, c=pole_c, cmap=cmap_name, vmin=lo, vmax=hi, marker="x", s=18, linewidths=1.0,
                    label="poles (x)")
    cmap = plt.get_cmap(cmap_name)
    edge = [cmap((c - lo) / (hi - lo) if hi > lo else 0.5) for c in zero_c]
    ax.scatter(zero_re, np.zeros(len(zero_re)), marker="o", s=22, facecolors="none", edgecolors=edge,
               linewidths=0.8, label="zeros of ψ̇/δst (o)")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.set_xlabel("Re(s) [1/s]")
    ax.set_ylabel("Im(s) [1/s]")
    ax.grid(True, alpha=0.3)
    return sc


def branch_speed(params: VehicleParams, v_lo: float = 0.5, v_hi: float = 100.0) -> float:
    """Lowest speed [m/s] at which the real pole pair of Eq. 14 turns complex (NaN if none in range).

    Bisection on the model's poles: real below, complex above (paper §3.1, Fig. 2).
    """
    m = _model()

    def is_complex(v: float) -> bool:
        return bool(np.any(np.abs(np.imag(np.atleast_1d(m.poles(params, v)))) > 0.0))

    if is_complex(v_lo) or not is_complex(v_hi):
        return math.nan
    for _ in range(60):
        mid = 0.5 * (v_lo + v_hi)
        if is_complex(mid):
            v_hi = mid
        else:
            v_lo = mid
    return v_hi


def root_locus_speed_figure(
    params: VehicleParams, v_min: float = 2.0, v_max: float = 50.0, n: int = 200
) -> Figure:
    """Paper Fig. 2: poles and zeros of G11 = ψ̇/δst for v from 7.2 to 180 km/h."""
    plt = _pyplot()
    m = _model()
    # Geometric spacing: the poles move fastest at low speed.
    speeds = np.geomspace(v_min, v_max, n)
    fig, ax = plt.subplots(figsize=(8, 6))
    sc = _root_locus(ax, [params] * n, list(speeds), speeds * MS2KMH, "viridis")
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label("vehicle speed v [km/h]")
    v_branch = branch_speed(params, v_min, v_max)
    marks = [(v_min, (-10, 40)), (v_max, (-70, -18))]
    if math.isfinite(v_branch):
        marks.append((v_branch, (20, -40)))
    for v_mark, offset in marks:
        s = np.atleast_1d(m.poles(params, v_mark))
        top = s[np.argmax(np.imag(s) + np.real(s) * 1e-9)]
        ax.annotate(f"{v_mark * MS2KMH:.1f} km/h", (float(np.real(top)), float(np.imag(top))),
                    textcoords="offset points", xytext=offset, fontsize=8,
                    arrowprops={"arrowstyle": "->", "lw": 0.6})
    vch2 = float(m.vch2(params))
    title = f"Fig. 2 — root locus of ψ̇/δst over speed, {v_min * MS2KMH:.1f}–{v_max * MS2KMH:.0f} km/h"
    sub = f"cR = {params.rear_cornering_stiffness:.0f} N/rad, c'F = {params.front_cornering_stiffness:.0f} N/rad"
    if math.isfinite(v_branch):
        sub += f"; complex pair above {v_branch * MS2KMH:.1f} km/h"
    if vch2 > 0:
        sub += f"; vch = {math.sqrt(vch2):.1f} m/s"
    ax.set_title(f"{title}\n{sub}", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return fig


def root_locus_stiffness_figure(
    params: VehicleParams, speed: float = 14.0, rear_max: float = 100000.0, n: int = 240
) -> Figure:
    """Paper Fig. 4: poles and zeros of G11 for cR from 0 to 100000 N/rad at v = 14 m/s.

    c'F is scaled with cR, keeping the vehicle's ratio (1.2 for the paper's vehicle).
    """
    plt = _pyplot()
    rear = np.linspace(0.0, rear_max, n)
    plist = [_scaled_stiffness(params, c) for c in rear]
    fig, ax = plt.subplots(figsize=(8, 6))
    sc = _root_locus(ax, plist, [speed] * n, rear, "plasma")
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label("rear cornering stiffness cR [N/rad]")
    ax.annotate("cR = c'F = 0: double pole at 0", (0.0, 0.0), textcoords="offset points", xytext=(-150, 20),
                fontsize=8, arrowprops={"arrowstyle": "->", "lw": 0.6})
    ax.set_title(
        f"Fig. 4 — root locus of ψ̇/δst over cornering stiffness, cR ∈ [0, {rear_max:.0f}] N/rad\n"
        f"{_stiffness_ratio_text(params)}, v = {speed:.0f} m/s ({speed * MS2KMH:.0f} km/h)",
        fontsize=10,
    )
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return fig


def _steady_state_yaw_rate(params: VehicleParams, v: float, steering_wheel_angle: float) -> float:
    """Eq. 9 from the model; NaN at the stability limit of an oversteering vehicle."""
    try:
        return float(_model().yaw_rate_gain(params, v)) * steering_wheel_angle
    except ZeroDivisionError:
        return math.nan


def _step_figure(
    plist: Sequence[VehicleParams], speeds: Sequence[float], labels: Sequence[str], title: str,
    steering_wheel_step: float, duration: float,
) -> Figure:
    plt = _pyplot()
    m = _model()
    t = np.linspace(0.0, duration, 601)
    fig, ax = plt.subplots(figsize=(8, 5))
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, len(plist)))
    for p, v, label, colour in zip(plist, speeds, labels, colours, strict=True):
        yaw_rate = m.step_response(p, v, t, steering_wheel_step)["yaw_rate"]
        ax.plot(t, yaw_rate * RAD2DEG, color=colour, lw=1.6, label=label)
        ss = _steady_state_yaw_rate(p, v, steering_wheel_step)
        if math.isfinite(ss):
            ax.axhline(ss * RAD2DEG, color=colour, lw=0.8, ls=":")
    ax.set_xlabel("time after the step [s]")
    ax.set_ylabel("yaw rate ψ̇ [deg/s]")
    step_text = f"steering wheel step δst = {steering_wheel_step * RAD2DEG:.0f}°; dotted: steady state (Eq. 9)"
    ax.set_title(f"{title}\n{step_text}", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_xlim(0.0, duration)
    ax.set_ylim(bottom=0.0)
    fig.tight_layout()
    return fig


def step_response_speed_figure(
    params: VehicleParams,
    speeds_kmh: Sequence[float] = (36.0, 72.0, 108.0, 144.0, 180.0),
    steering_wheel_step_deg: float = 10.0,
    duration: float = 4.0,
) -> Figure:
    """Paper Fig. 3: ψ̇ after a δst step at several speeds."""
    speeds = [s / MS2KMH for s in speeds_kmh]
    return _step_figure(
        [params] * len(speeds), speeds, [f"v = {s:.0f} km/h" for s in speeds_kmh],
        "Fig. 3 — step responses of the yaw rate for different speeds", math.radians(steering_wheel_step_deg), duration,
    )


def step_response_stiffness_figure(
    params: VehicleParams,
    rear_stiffnesses: Sequence[float] = (20000.0, 40000.0, 60000.0, 80000.0, 100000.0),
    speed: float = 14.0,
    steering_wheel_step_deg: float = 10.0,
    duration: float = 3.0,
) -> Figure:
    """Paper Fig. 5: ψ̇ after a δst step for several cornering stiffnesses at v = 14 m/s."""
    plist = [_scaled_stiffness(params, c) for c in rear_stiffnesses]
    return _step_figure(
        plist, [speed] * len(plist), [f"cR = {c:.0f} N/rad" for c in rear_stiffnesses],
        f"Fig. 5 — step responses of the yaw rate for different cornering stiffness "
        f"({_stiffness_ratio_text(params)}, v = {speed:.0f} m/s)",
        math.radians(steering_wheel_step_deg), duration,
    )


MODEL_FIGURES = (
    "fig2_root_locus_speed.png",
    "fig3_step_response_speed.png",
    "fig4_root_locus_stiffness.png",
    "fig5_step_response_stiffness.png",
)


def model_figures(params: VehicleParams, outdir: Path, dpi: int = DEFAULT_DPI) -> list[Path]:
    """Render paper Fig. 2–5 for ``params`` into ``outdir``; returns the PNG paths in figure order."""
    outdir = Path(outdir)
    builders: tuple[Callable[[VehicleParams], Figure], ...] = (
        root_locus_speed_figure,
        step_response_speed_figure,
        root_locus_stiffness_figure,
        step_response_stiffness_figure,
    )
    return [save_figure(build(params), outdir / name, dpi) for build, name in zip(builders, MODEL_FIGURES, strict=True)]


# ---------------------------------------------------------------------------------------
# Drive data: replay CSV, truth CSV, candump log
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Timeline:
    """One row per tick (docs/method.md §7 replay CSV columns), SI; NaN where undefined."""

    time: np.ndarray
    speed: np.ndarray
    steering_wheel_angle: np.ndarray
    yaw_rate: np.ndarray
    lateral_accel: np.ndarray
    vch2: np.ndarray
    cvsi: np.ndarray  # float: class -1..5, NaN when not available
    valid: np.ndarray  # bool
    source: str = ""


@dataclass(frozen=True)
class Truth:
    """The simulator's truth (docs/method.md §7 truth CSV), SI; NaN where undefined."""

    time: np.ndarray
    cvsi_true: np.ndarray
    vch2_true: np.ndarray
    speed: np.ndarray
    steering_wheel_angle: np.ndarray
    yaw_rate: np.ndarray
    lateral_accel: np.ndarray
    beta: np.ndarray
    source: str = ""


def _read_csv(
    path: Path, required: Sequence[str], empty_ok: Sequence[str], inf_ok: Sequence[str] = ()
) -> dict[str, np.ndarray]:
    """Columns of a CSV as float arrays; empty cells allowed only in ``empty_ok`` (NaN), ±inf only in ``inf_ok``."""
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise PlotError(f"{path}: cannot read: {exc.strerror or exc}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise PlotError(f"{path}: empty file; expected a header row {','.join(required)}") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise PlotError(f"{path}:1: not a CSV file ({exc})") from None
        header = [h.strip() for h in header]
        missing = [c for c in required if c not in header]
        if missing:
            raise PlotError(
                f"{path}:1: missing column(s) {', '.join(missing)}; expected a header with {','.join(required)}"
            )
        index = {c: header.index(c) for c in required}
        cols: dict[str, list[float]] = {c: [] for c in required}
        try:
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) != len(header):
                    raise PlotError(f"{path}:{lineno}: {len(row)} fields, expected {len(header)}")
                for c in required:
                    cell = row[index[c]].strip()
                    if cell == "":
                        if c not in empty_ok:
                            raise PlotError(f"{path}:{lineno}: column {c!r} is empty; expected a number")
                        cols[c].append(math.nan)
                        continue
                    try:
                        value = float(cell)
                    except ValueError:
                        raise PlotError(f"{path}:{lineno}: column {c!r}: {cell!r} is not a number") from None
                    if not math.isfinite(value) and not (c in inf_ok and math.isinf(value)):
                        raise PlotError(f"{path}:{lineno}: column {c!r}: {cell!r} is not a finite number")
                    cols[c].append(value)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise PlotError(f"{path}: not a valid CSV file ({exc})") from None
    if not cols[required[0]]:
        raise PlotError(f"{path}: no data rows after the header")
    arrays = {c: np.asarray(v, dtype=float) for c, v in cols.items()}
    if np.any(np.diff(arrays["time"]) < 0):
        bad = int(np.argmax(np.diff(arrays["time"]) < 0)) + 3
        raise PlotError(f"{path}: time goes backwards at data row {bad - 1} (line {bad})")
    return arrays


def read_replay_csv(path: str | Path) -> Timeline:
    """A replay CSV (docs/method.md §7): ``cvsi`` empty when ``valid`` is 0, ``vch2`` (and unknown inputs) empty."""
    p = Path(path)
    # an input not yet received (or stale) is written as an empty cell: NaN, a gap in the plot
    # vch2 = v²/q is ±inf when q is exactly 0 (neutral steer); the replay writes it as 'inf'
    c = _read_csv(p, REPLAY_COLUMNS, empty_ok=(*REPLAY_COLUMNS[1:6], "cvsi"), inf_ok=("vch2",))
    valid = c["valid"] != 0
    bad_class = valid & ~np.isin(c["cvsi"], [int(k) for k in Cvsi])
    if np.any(bad_class):
        row = int(np.argmax(bad_class))
        raise PlotError(f"{p}:{row + 2}: column 'cvsi': {c['cvsi'][row]!r} with valid=1; expected a class -1..5")
    cvsi = np.where(valid, c["cvsi"], np.nan)
    return Timeline(c["time"], c["speed"], c["steering_wheel_angle"], c["yaw_rate"], c["lateral_accel"],
                    c["vch2"], cvsi, valid, str(p))


def read_truth_csv(path: str | Path) -> Truth:
    """A simulation truth CSV (docs/method.md §7)."""
    p = Path(path)
    c = _read_csv(p, TRUTH_COLUMNS, empty_ok=TRUTH_COLUMNS[1:], inf_ok=("vch2_true",))
    return Truth(
        time=c["time"], cvsi_true=c["cvsi_true"], vch2_true=c["vch2_true"], speed=c["speed"],
        steering_wheel_angle=c["steering_wheel_angle"], yaw_rate=c["yaw_rate"], lateral_accel=c["lateral_accel"],
        beta=c["beta"], source=str(p),
    )


def _looks_like_csv(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            head = fh.read(256)
    except OSError as exc:
        raise PlotError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return head.lstrip().startswith(b"time,") or path.suffix.lower() == ".csv"


def timeline_from_log(path: str | Path, config: Config) -> Timeline:
    """Replay a CAN log through the profile (:func:`cvsi_can.replay.replay_file`) into a :class:`Timeline`.

    The rows are exactly those ``cvsi-can replay IN --csv`` writes (same timeline rule, gaps
    and decoding), read back through the docs/method.md §7 CSV contract.
    """
    import tempfile

    from .io.candump import CandumpError
    from .replay import replay_file

    p = Path(path)
    if not p.is_file():
        raise PlotError(f"{p}: no such file")
    with tempfile.TemporaryDirectory(prefix="cvsi-plot-") as tmp:
        csv_path = Path(tmp) / "replay.csv"
        try:
            summary = replay_file(p, config, csv_out=csv_path)
        except CandumpError as exc:
            raise PlotError(str(exc)) from None
        except OSError as exc:
            raise PlotError(f"{p}: cannot read: {exc.strerror or exc}") from None
        except ValueError as exc:  # python-can readers of other log formats
            raise PlotError(f"{p}: {exc}") from None
        if summary.relevant == 0:
            from .io.dbc import Decoder

            ids = ", ".join(f"0x{i:X}" for i in sorted(Decoder(config).frame_ids))
            raise PlotError(f"{p}: no input message of profile {config.profile!r} is in the log (expected IDs {ids})")
        if summary.ticks == 0:
            raise PlotError(f"{p}: the replay produced no ticks")
        tl = read_replay_csv(csv_path)
    return dataclasses.replace(tl, source=str(p))


def load_timeline(path: str | Path, config: Config) -> Timeline:
    """A replay CSV (header ``time,...``) or a candump log decoded through ``config``'s profile."""
    p = Path(path)
    if _looks_like_csv(p):
        return read_replay_csv(p)
    return timeline_from_log(p, config)


# ---------------------------------------------------------------------------------------
# Drive figure (paper Fig. 9–11)
# ---------------------------------------------------------------------------------------


def signed_vch(vch2: np.ndarray, clip: float) -> np.ndarray:
    """sign(vch²)·√|vch²| in m/s, clipped to ±``clip`` (neutral steer reads large)."""
    v = np.sign(vch2) * np.sqrt(np.abs(vch2))
    return np.clip(v, -clip, clip)


CORNERING_CLASSES = tuple(int(k) for k in Cvsi if int(k) >= int(Cvsi.UNDERSTEER))  # 1..5: decided on q


def vch_evaluated(tl: Timeline) -> np.ndarray:
    """Ticks whose vch² the decision logic used: a valid cornering class (1–5) with a vch².

    A straight run (0, −1) is decided on |ψ̇| alone (docs/method.md §6), so a vch² the core
    computed there means nothing; nor does one below the minimum excitation (empty in the CSV).
    """
    return tl.valid & np.isin(tl.cvsi, CORNERING_CLASSES) & ~np.isnan(tl.vch2)


def vch_trace(
    time: np.ndarray, vch2: np.ndarray, speed: np.ndarray, evaluated: np.ndarray, clip: float
) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the vch line: NaN where not ``evaluated``, and broken where vch passes through ±∞.

    Between two ticks whose vch² differ in sign, q = v²/vch² crossed either 0 (neutral steer:
    vch went out through +∞ and back from −∞) or ±∞ (ψ̇ through zero: vch through 0).  The first
    has no values in between, so a straight segment across the break-away band would be drawn
    where the car never was; it is cut.  In log terms q is nearer 0 than ∞ when
    |q₁|·|q₂| < 1, i.e. |vch₁|·|vch₂| > v₁·v₂.
    """
    raw = np.where(evaluated, np.sign(vch2) * np.sqrt(np.abs(vch2)), np.nan)
    a, b = raw[:-1], raw[1:]
    with np.errstate(invalid="ignore"):
        through_infinity = (np.sign(a) * np.sign(b) < 0) & (np.abs(a) * np.abs(b) > speed[:-1] * speed[1:])
    cut = np.flatnonzero(through_infinity) + 1
    x = np.insert(time.astype(float), cut, np.nan)
    y = np.insert(np.clip(raw, -clip, clip), cut, np.nan)
    return x, y


def _share(count: int, n: int) -> str:
    share = 100.0 * count / n if n else 0.0
    return f"{share:.1f} %" if share >= 0.1 else f"{count} tick{'s' if count != 1 else ''}"


def not_evaluated_note(tl: Timeline, steering_limit: float | None = None) -> tuple[str, bool]:
    """Why the vch panel has gaps, with each reason's share of the ticks; and whether it is empty.

    ``steering_limit`` is δst,Lim [rad] (``classifier.steering_wheel_angle_limit``), quoted in deg.
    """
    n = len(tl.cvsi)
    straight = int(np.sum(tl.valid & np.isin(tl.cvsi, [int(Cvsi.STRAIGHT_STABLE), int(Cvsi.STRAIGHT_UNSTABLE)])))
    low = int(np.sum(tl.valid & np.isin(tl.cvsi, CORNERING_CLASSES) & np.isnan(tl.vch2)))
    unavailable = int(np.sum(~tl.valid))
    lim = f" = {math.degrees(steering_limit):.1f}°" if steering_limit is not None else ""
    parts = []
    if straight:
        parts.append(f"straight driving, |δst| < δst,Lim{lim}: {_share(straight, n)}")
    if low:
        parts.append(f"low excitation: {_share(low, n)}")
    if unavailable:
        parts.append(f"not available: {_share(unavailable, n)}")
    empty = not np.any(vch_evaluated(tl))
    return ("not evaluated — " + "; ".join(parts)) if parts else "", empty


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of ``mask``."""
    if not np.any(mask):
        return []
    m = np.concatenate(([False], mask.astype(bool), [False]))
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _align_truth(truth: Truth, t0: float, t_end: float) -> tuple[np.ndarray, str]:
    """Truth time on the drive's axis; when the clocks do not overlap, both start at 0 (noted)."""
    overlaps = truth.time[-1] >= t0 and truth.time[0] <= t_end
    if overlaps:
        return truth.time - t0, ""
    return truth.time - truth.time[0], "truth clock does not overlap the drive's: aligned at the start"


def _reference_curves(
    params: VehicleParams, speed: np.ndarray, steering_wheel_angle: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Kinematic ψ̇ and ÿ (docs/method.md §4) and the model's steady state (Eq. 9, 10) along a drive."""
    from .estimator import kinematic_lateral_accel, kinematic_yaw_rate

    m = _model()
    i_st, wb = params.steering_ratio, params.wheelbase
    pairs = list(zip(speed.tolist(), steering_wheel_angle.tolist(), strict=True))
    yaw_kin = np.array([kinematic_yaw_rate(v, d, i_st, wb) for v, d in pairs])
    ay_kin = np.array([kinematic_lateral_accel(v, d, i_st, wb) for v, d in pairs])

    def gain(v: float) -> float:
        if not math.isfinite(v):
            return math.nan
        try:
            return float(m.yaw_rate_gain(params, v))
        except ZeroDivisionError:  # at the stability limit of an oversteering vehicle
            return math.nan

    g = np.array([gain(float(v)) for v in speed])
    yaw_ss = g * steering_wheel_angle
    return yaw_kin, yaw_ss, ay_kin, yaw_ss * speed


def timeline_figure(
    tl: Timeline,
    params: VehicleParams,
    truth: Truth | None = None,
    title: str = "",
    vch_clip: float = 100.0,
    steering_limit: float | None = None,
) -> Figure:
    """Stacked time plots of a drive (paper Fig. 9–11), truth overlaid when given.

    Panels: steering wheel angle [deg]; yaw rate [deg/s] with the kinematic v δst/(i_st l)
    and the model's steady state (Eq. 9); lateral acceleration [m/s²] with its kinematic and
    Eq. 10 counterparts; speed [km/h]; vch [m/s] (clipped, with the break-away band −v < vch < 0)
    on the ticks where the decision logic evaluated it, the panel title saying why the rest are
    gaps (``steering_limit`` = δst,Lim [rad] for that text); CVSI. Spans where the indicator
    reported an unstable class are shaded red on every trace.  Legends sit right of the panels,
    off the curves.
    """
    plt = _pyplot()
    m = _model()
    t0 = float(tl.time[0])
    t = tl.time - t0
    t_end = float(tl.time[-1])
    deg = RAD2DEG
    vch2_model = float(m.vch2(params))
    yaw_kin, yaw_ss, ay_kin, ay_ss = _reference_curves(params, tl.speed, tl.steering_wheel_angle)

    fig, axes = plt.subplots(6, 1, figsize=DRIVE_FIGSIZE, sharex=True,
                             gridspec_kw={"height_ratios": [1, 1.2, 1, 0.8, 1.2, 1.4]})
    ax_swa, ax_yaw, ax_ay, ax_v, ax_vch, ax_cvsi = axes
    truth_t: np.ndarray | None = None
    note = ""
    if truth is not None:
        truth_t, note = _align_truth(truth, t0, t_end)
    tkw: dict[str, Any] = {"color": "tab:orange", "lw": 1.0, "ls": "--", "label": "truth"}

    ax_swa.plot(t, tl.steering_wheel_angle * deg, color="k", lw=1.0, label="δst (core input)")
    if truth is not None and truth_t is not None:
        ax_swa.plot(truth_t, truth.steering_wheel_angle * deg, **tkw)
    ax_swa.set_ylabel("steering wheel\nangle δst [deg]")

    ax_yaw.plot(t, tl.yaw_rate * deg, color="k", lw=1.1, label="ψ̇ measured (core input)")
    ax_yaw.plot(t, yaw_kin * deg, color="tab:green", lw=0.9, label="kinematic v·δst/(i_st·l)")
    ax_yaw.plot(t, yaw_ss * deg, color="tab:blue", lw=0.9, ls="-.", label="model steady state (Eq. 9)")
    if truth is not None and truth_t is not None:
        ax_yaw.plot(truth_t, truth.yaw_rate * deg, **tkw)
    ax_yaw.set_ylabel("yaw rate ψ̇\n[deg/s]")

    ax_ay.plot(t, tl.lateral_accel, color="k", lw=1.1, label="ÿ measured (core input)")
    ax_ay.plot(t, ay_kin, color="tab:green", lw=0.9, label="kinematic v²·δst/(i_st·l)")
    ax_ay.plot(t, ay_ss, color="tab:blue", lw=0.9, ls="-.", label="model steady state (Eq. 10)")
    if truth is not None and truth_t is not None:
        ax_ay.plot(truth_t, truth.lateral_accel, **tkw)
    ax_ay.set_ylabel("lateral accel. ÿ\n[m/s²]")

    ax_v.plot(t, tl.speed * MS2KMH, color="k", lw=1.1, label="v")
    if truth is not None and truth_t is not None:
        ax_v.plot(truth_t, truth.speed * MS2KMH, **tkw)
    ax_v.set_ylabel("speed v\n[km/h]")
    v_top = float(np.nanmax(tl.speed)) * MS2KMH if np.any(np.isfinite(tl.speed)) else 0.0
    ax_v.set_ylim(0.0, max(1.15 * v_top, 10.0))  # a constant speed is drawn inside the panel, not on its edge

    evaluated = vch_evaluated(tl)
    ax_vch.plot(*vch_trace(t, tl.vch2, tl.speed, evaluated, vch_clip), color="k", lw=1.1, label="vch measured")
    # Break-away (Table 2): vch² < 0 and |vch²| < v², i.e. −v < vch < 0.
    ax_vch.fill_between(t, -np.minimum(tl.speed, vch_clip), 0.0, color=CLASS_COLOURS[Cvsi.BREAK_AWAY], alpha=0.15,
                        lw=0, label="break-away zone −v < vch < 0")
    if vch2_model != 0 and math.isfinite(vch2_model):
        ax_vch.axhline(float(signed_vch(np.array([vch2_model]), vch_clip)[0]), color="tab:blue", lw=0.8, ls="-.",
                       label="model vch (Eq. 11)")
    if truth is not None and truth_t is not None:
        ax_vch.plot(*vch_trace(truth_t, truth.vch2_true, truth.speed, ~np.isnan(truth.vch2_true), vch_clip), **tkw)
    ax_vch.axhline(0.0, color="0.5", lw=0.5)
    gaps, empty = not_evaluated_note(tl, steering_limit)
    if empty:
        swa = np.abs(tl.steering_wheel_angle[np.isfinite(tl.steering_wheel_angle)])
        span = f"\n|δst| ≤ {float(np.max(swa)) * deg:.1f}° on this drive" if swa.size else ""
        ax_vch.text(0.5, 0.5, "vch not evaluated on this drive\n" + gaps.removeprefix("not evaluated — ") + span,
                    transform=ax_vch.transAxes, ha="center", va="center", fontsize=10,
                    bbox={"boxstyle": "round", "fc": "white", "ec": "0.6", "alpha": 0.9})
    elif gaps:
        ax_vch.set_title("gaps: vch " + gaps, loc="left", fontsize=8)
    ax_vch.set_ylim(-vch_clip * 1.05, vch_clip * 1.05)
    ax_vch.set_ylabel(f"vch = sgn(vch²)√|vch²|\n[m/s], clipped ±{vch_clip:.0f}")

    _cvsi_axes(ax_cvsi, t, tl, truth_t, truth)
    # Where the indicator reported an unstable class, shade every trace: what did the car do then?
    unstable = np.isin(tl.cvsi, [int(k) for k in Cvsi if k.unstable])
    for a, b in _runs(unstable):
        right = t[b] if b < len(t) else t[-1]
        for ax in axes[:-1]:
            ax.axvspan(t[a], right, color=CLASS_COLOURS[Cvsi.BREAK_AWAY], alpha=0.08, lw=0)

    for ax in axes:
        ax.grid(True, alpha=0.3)
        # outside, right of the panel: a legend inside covers whatever the drive does there
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0, fontsize=7, framealpha=0.85)
    ax_cvsi.set_xlabel(f"time [s] from {t0:.3f} (log clock)")
    ax_cvsi.set_xlim(0.0, max(float(t[-1]), 1e-3))
    heading = title or f"cvsi-can: {Path(tl.source).name or 'drive'}"
    if note:
        heading += f"\n({note})"
    fig.suptitle(heading, fontsize=11)
    fig.tight_layout()
    return fig


def _cvsi_axes(ax: Axes, t: np.ndarray, tl: Timeline, truth_t: np.ndarray | None, truth: Truth | None) -> None:
    for k in Cvsi:
        ax.axhspan(int(k) - 0.5, int(k) + 0.5, color=CLASS_COLOURS[k], alpha=0.35 if k.unstable else 0.25, lw=0)
    for a, b in _runs(~tl.valid):
        right = t[b] if b < len(t) else t[-1]
        ax.axvspan(t[a], right, color="0.55", alpha=0.35, lw=0)
    ax.plot(t, tl.cvsi, drawstyle="steps-post", color="k", lw=1.3, label="CVSI")
    if truth is not None and truth_t is not None:
        ax.plot(truth_t, truth.cvsi_true, drawstyle="steps-post", color="tab:orange", lw=1.0, ls="--",
                label="truth")
    ax.set_yticks([int(k) for k in Cvsi])
    ax.set_yticklabels([f"{int(k)} {k.label}" for k in Cvsi], fontsize=8)
    for lab, k in zip(ax.get_yticklabels(), Cvsi, strict=True):
        if k.unstable:
            lab.set_color("#a50f15")
            lab.set_fontweight("bold")
    ax.set_ylim(-1.5, 5.5)
    ax.set_ylabel("CVSI (grey: n/a)")


def plot_drive(
    inp: str | Path,
    out: str | Path,
    config: Config,
    truth: str | Path | None = None,
    dpi: int = DEFAULT_DPI,
    title: str = "",
) -> Path:
    """Render the drive figure of a candump log or replay CSV into ``out`` (PNG)."""
    tl = load_timeline(inp, config)
    tr = read_truth_csv(truth) if truth is not None else None
    if tr is not None and truth is not None and not (tr.time[-1] >= tl.time[0] and tr.time[0] <= tl.time[-1]):
        print(f"cvsi-can plot: warning: {truth}: truth time does not overlap {inp}; aligned at the start",
              file=sys.stderr)
    fig = timeline_figure(tl, config.vehicle, tr, title, steering_limit=config.classifier.steering_wheel_angle_limit)
    return save_figure(fig, out, dpi)
