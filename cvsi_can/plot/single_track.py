"""The single-track model's figures: root loci and yaw-rate step responses (paper Fig. 2–5).

All of them are drawn from :mod:`cvsi_can.model` itself (``cvsi-can model --plot DIR``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..params import VehicleParams
from .backend import DEFAULT_DPI, MS2KMH, RAD2DEG, _pyplot, save_figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def _model() -> Any:
    from .. import model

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
    sc = ax.scatter(
        pole_re,
        pole_im,
        c=pole_c,
        cmap=cmap_name,
        vmin=lo,
        vmax=hi,
        marker="x",
        s=18,
        linewidths=1.0,
        label="poles (x)",
    )
    cmap = plt.get_cmap(cmap_name)
    edge = [cmap((c - lo) / (hi - lo) if hi > lo else 0.5) for c in zero_c]
    ax.scatter(
        zero_re,
        np.zeros(len(zero_re)),
        marker="o",
        s=22,
        facecolors="none",
        edgecolors=edge,
        linewidths=0.8,
        label="zeros of ψ̇/δst (o)",
    )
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


def root_locus_speed_figure(params: VehicleParams, v_min: float = 2.0, v_max: float = 50.0, n: int = 200) -> Figure:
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
        ax.annotate(
            f"{v_mark * MS2KMH:.1f} km/h",
            (float(np.real(top)), float(np.imag(top))),
            textcoords="offset points",
            xytext=offset,
            fontsize=8,
            arrowprops={"arrowstyle": "->", "lw": 0.6},
        )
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
    ax.annotate(
        "cR = c'F = 0: double pole at 0",
        (0.0, 0.0),
        textcoords="offset points",
        xytext=(-150, 20),
        fontsize=8,
        arrowprops={"arrowstyle": "->", "lw": 0.6},
    )
    ax.set_title(
        f"Fig. 4 — root locus of ψ̇/δst over cornering stiffness, cR ∈ [0, {rear_max:.0f}] N/rad\n"
        f"{_stiffness_ratio_text(params)}, v = {speed:.0f} m/s ({speed * MS2KMH:.0f} km/h)",
        fontsize=10,
    )
    # left, between the upper branch and the real axis: lower left covers the stiff-tyre end of the lower branch
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, 0.72), fontsize=8)
    fig.tight_layout()
    return fig


def _steady_state_yaw_rate(params: VehicleParams, v: float, steering_wheel_angle: float) -> float:
    """Eq. 9 from the model; NaN at the stability limit of an oversteering vehicle."""
    try:
        return float(_model().yaw_rate_gain(params, v)) * steering_wheel_angle
    except ZeroDivisionError:
        return math.nan


def _step_figure(
    plist: Sequence[VehicleParams],
    speeds: Sequence[float],
    labels: Sequence[str],
    title: str,
    steering_wheel_step: float,
    duration: float,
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
        [params] * len(speeds),
        speeds,
        [f"v = {s:.0f} km/h" for s in speeds_kmh],
        "Fig. 3 — step responses of the yaw rate for different speeds",
        math.radians(steering_wheel_step_deg),
        duration,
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
        plist,
        [speed] * len(plist),
        [f"cR = {c:.0f} N/rad" for c in rear_stiffnesses],
        f"Fig. 5 — step responses of the yaw rate for different cornering stiffness "
        f"({_stiffness_ratio_text(params)}, v = {speed:.0f} m/s)",
        math.radians(steering_wheel_step_deg),
        duration,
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
