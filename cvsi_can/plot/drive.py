"""The drive figure: stacked time plots in the spirit of the paper's Fig. 9–11 (``cvsi-can plot``)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..params import VehicleParams
from ..types import Cvsi
from .backend import CLASS_COLOURS, DEFAULT_DPI, MS2KMH, RAD2DEG, _pyplot, save_figure
from .ticks import TickTable, TruthTable, load_ticks, read_truth_csv

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..config import Config

DRIVE_FIGSIZE = (12.5, 12.0)  # inches: six panels plus the legends right of them


def _model() -> Any:
    from .. import model

    return model


def signed_vch(vch2: np.ndarray, clip: float) -> np.ndarray:
    """sign(vch²)·√|vch²| in m/s, clipped to ±``clip`` (neutral steer reads large)."""
    v = np.sign(vch2) * np.sqrt(np.abs(vch2))
    return np.clip(v, -clip, clip)


CORNERING_CLASSES = tuple(int(k) for k in Cvsi if int(k) >= int(Cvsi.UNDERSTEER))  # 1..5: decided on q


def vch_evaluated(tl: TickTable) -> np.ndarray:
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


def not_evaluated_note(tl: TickTable, steering_limit: float | None = None) -> tuple[str, bool]:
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


def _align_truth(truth: TruthTable, t0: float, t_end: float) -> tuple[np.ndarray, str]:
    """TruthTable time on the drive's axis; when the clocks do not overlap, both start at 0 (noted)."""
    overlaps = truth.time[-1] >= t0 and truth.time[0] <= t_end
    if overlaps:
        return truth.time - t0, ""
    return truth.time - truth.time[0], "truth clock does not overlap the drive's: aligned at the start"


def _reference_curves(
    params: VehicleParams, speed: np.ndarray, steering_wheel_angle: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Kinematic ψ̇ and ÿ (docs/method.md §4) and the model's steady state (Eq. 9, 10) along a drive."""
    from ..estimator import kinematic_lateral_accel, kinematic_yaw_rate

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


def drive_figure(
    tl: TickTable,
    params: VehicleParams,
    truth: TruthTable | None = None,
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

    fig, axes = plt.subplots(
        6, 1, figsize=DRIVE_FIGSIZE, sharex=True, gridspec_kw={"height_ratios": [1, 1.2, 1, 0.8, 1.2, 1.4]}
    )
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
    ax_vch.fill_between(
        t,
        -np.minimum(tl.speed, vch_clip),
        0.0,
        color=CLASS_COLOURS[Cvsi.BREAK_AWAY],
        alpha=0.15,
        lw=0,
        label="break-away zone −v < vch < 0",
    )
    if vch2_model != 0 and math.isfinite(vch2_model):
        ax_vch.axhline(
            float(signed_vch(np.array([vch2_model]), vch_clip)[0]),
            color="tab:blue",
            lw=0.8,
            ls="-.",
            label="model vch (Eq. 11)",
        )
    if truth is not None and truth_t is not None:
        ax_vch.plot(*vch_trace(truth_t, truth.vch2_true, truth.speed, ~np.isnan(truth.vch2_true), vch_clip), **tkw)
    ax_vch.axhline(0.0, color="0.5", lw=0.5)
    gaps, empty = not_evaluated_note(tl, steering_limit)
    if empty:
        swa = np.abs(tl.steering_wheel_angle[np.isfinite(tl.steering_wheel_angle)])
        span = f"\n|δst| ≤ {float(np.max(swa)) * deg:.1f}° on this drive" if swa.size else ""
        ax_vch.text(
            0.5,
            0.5,
            "vch not evaluated on this drive\n" + gaps.removeprefix("not evaluated — ") + span,
            transform=ax_vch.transAxes,
            ha="center",
            va="center",
            fontsize=10,
            bbox={"boxstyle": "round", "fc": "white", "ec": "0.6", "alpha": 0.9},
        )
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


def _cvsi_axes(ax: Axes, t: np.ndarray, tl: TickTable, truth_t: np.ndarray | None, truth: TruthTable | None) -> None:
    for k in Cvsi:
        ax.axhspan(int(k) - 0.5, int(k) + 0.5, color=CLASS_COLOURS[k], alpha=0.35 if k.unstable else 0.25, lw=0)
    for a, b in _runs(~tl.valid):
        right = t[b] if b < len(t) else t[-1]
        ax.axvspan(t[a], right, color="0.55", alpha=0.35, lw=0)
    ax.plot(t, tl.cvsi, drawstyle="steps-post", color="k", lw=1.3, label="CVSI")
    if truth is not None and truth_t is not None:
        ax.plot(truth_t, truth.cvsi_true, drawstyle="steps-post", color="tab:orange", lw=1.0, ls="--", label="truth")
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
    tl = load_ticks(inp, config)
    tr = read_truth_csv(truth) if truth is not None else None
    if tr is not None and truth is not None and not (tr.time[-1] >= tl.time[0] and tr.time[0] <= tl.time[-1]):
        print(
            f"cvsi-can plot: warning: {truth}: truth time does not overlap {inp}; aligned at the start", file=sys.stderr
        )
    fig = drive_figure(tl, config.vehicle, tr, title, steering_limit=config.classifier.steering_wheel_angle_limit)
    return save_figure(fig, out, dpi)
