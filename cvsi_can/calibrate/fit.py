"""The steady-state yaw-gain fits, each with a 95 % confidence interval.

On quasi-steady windows the paper's Eq. 9 holds with two sensor offsets added:

    ψ̇ = v (δst − δ0) / (a + b v²) + ψ̇0,    a = i_st l,   b = i_st l / vch²

(δ0 the steering wheel angle read when the car runs straight, ψ̇0 the yaw-rate sensor's bias).
``1/(a + b v²)`` is the yaw gain per unit of v·δst: ``a`` is what the car does at low speed
(kinematic steering, set by the steering ratio), ``b`` what understeer adds as the speed rises.
Three fits of it, from the most to the least excitation they need:

* :func:`fit_ratio_and_vch2` — a, b, δ0, ψ̇0 free: the steering ratio and vch² *both* from the
  drive.  Needs cornering at clearly different speeds (a and b are told apart only by how
  the gain changes with v).
* :func:`fit_vch2` — a = i_st l from the profile; b, δ0, ψ̇0 free: vch² given the profile's
  steering ratio.  Needs cornering at any one speed.
* :func:`fit_gain` — a and b from the profile; the gain factor k (measured / predicted yaw
  rate), δ0 and ψ̇0 free.  Linear, and the best conditioned: even a near-straight drive's
  small steering tells k.  k = 1 when the profile is right; a steering ratio off by ×2 gives
  k ≈ 2, a steering angle in deg read as rad k ≈ 1/57.

The nonlinear fits are Gauss–Newton (Levenberg–Marquardt damped) on the window means, with
the cluster-robust covariance of :mod:`cvsi_can.calibrate.stats`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .stats import Estimate, cluster_covariance, linear_fit, t_quantile

__all__ = ["GainFit", "RatioFit", "Vch2Fit", "fit_gain", "fit_ratio_and_vch2", "fit_vch2", "fit_yaw_offset"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Relative 95 % error of b = i_st l / vch² that no amount of data removes: Eq. 9 is the linear
# steady state, a real car's windows are neither perfectly steady nor linear (tyre relaxation,
# steering compliance, load transfer within |v̇| ≤ 0.3 m/s²).  On the simulator's real car
# (benchmarks/calibrate_accuracy.py, seeds 0–39) the fitted i_st·vch² erred by +0.5 % on
# average, +1.9 % at most, while its statistical interval was about ±1 %: 35/40 seeds inside it
# alone, 36/40 with a 1 % term, 39/40 with this 1.5 % (chosen there; seeds 40–79 are the check).
MODEL_ERROR = 0.015


@dataclass(frozen=True)
class GainFit:
    """ψ̇ = k · ψ̇_profile(v, δst − δ0) + ψ̇0 (ψ̇_profile: the profile's Eq. 9)."""

    k: Estimate
    steering_offset: Estimate  # δ0, rad
    yaw_rate_offset: Estimate  # ψ̇0, rad/s
    n: int
    rms: float  # rad/s, residual


@dataclass(frozen=True)
class Vch2Fit:
    """vch² given the profile's i_st (b free)."""

    inv_vch2: Estimate  # 1/vch², s²/m² (bounded even near neutral steer)
    vch2: Estimate  # m²/s² (±inf bounds when the interval of 1/vch² contains 0)
    product: Estimate  # i_st · vch², with the profile's i_st
    steering_offset: Estimate
    yaw_rate_offset: Estimate
    n: int
    rms: float


@dataclass(frozen=True)
class RatioFit:
    """Steering ratio and vch² both free."""

    steering_ratio: Estimate
    vch2: Estimate
    product: Estimate  # i_st · vch²
    steering_offset: Estimate
    yaw_rate_offset: Estimate
    n: int
    rms: float


def _gauss_newton(
    model: Callable[[FloatArray], tuple[FloatArray, FloatArray]], theta0: FloatArray, y: FloatArray, iters: int = 100
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Levenberg–Marquardt: (θ, residual, Jacobian at θ)."""
    theta = theta0.astype(np.float64).copy()
    f, jac = model(theta)
    cost = float((y - f) @ (y - f))
    lam = 1e-3
    for _ in range(iters):
        r = y - f
        jtj = jac.T @ jac
        scale = np.sqrt(np.maximum(np.diag(jtj), 1e-300))
        a_n = jtj / np.outer(scale, scale)
        g_n = (jac.T @ r) / scale
        try:
            step = np.linalg.solve(a_n + lam * np.eye(theta.size), g_n) / scale
        except np.linalg.LinAlgError:
            break
        trial = theta + step
        f2, j2 = model(trial)
        c2 = float((y - f2) @ (y - f2))
        if np.isfinite(c2) and c2 <= cost:
            done = cost - c2 <= 1e-12 * max(cost, 1e-30)
            theta, f, jac, cost = trial, f2, j2, c2
            lam = max(lam / 10.0, 1e-12)
            if done:
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                break
    return theta, y - f, jac


def _est(theta: FloatArray, cov: FloatArray, i: int, dof: float) -> Estimate:
    return Estimate.normal(float(theta[i]), math.sqrt(max(float(cov[i, i]), 0.0)), dof)


def _inverse(e: Estimate, k: float = 1.0) -> Estimate:
    """Interval of k/x from the interval of x (monotone on each side of 0; unbounded across it)."""
    v = k / e.value if e.value != 0.0 else math.inf
    if e.lo > 0.0 or e.hi < 0.0:
        lo, hi = sorted((k / e.lo if e.lo else math.inf, k / e.hi if e.hi else math.inf))
        return Estimate(v, lo, hi)
    return Estimate(v, -math.inf, math.inf)


def fit_gain(
    v: FloatArray,
    d: FloatArray,
    r: FloatArray,
    clusters: IntArray,
    *,
    steering_ratio: float,
    wheelbase: float,
    vch2: float,
    yaw_offset: Estimate,
) -> GainFit:
    """ψ̇ − ψ̇0 = k g(v) δst − k g(v) δ0 with g(v) = v / (i_st l (1 + v²/vch²)): linear in (k, k δ0)."""
    q = 0.0 if math.isinf(vch2) else v * v / vch2
    g = v / (steering_ratio * wheelbase * (1.0 + q))
    x = np.column_stack((g * d, -g))
    lf = linear_fit(x, r - yaw_offset.value, clusters)
    k, c = (float(c_) for c_ in lf.coef)
    # δ0 = c / k by the delta method: ∂/∂k = −c/k², ∂/∂c = 1/k; plus what the yaw offset's
    # own uncertainty moves it by (δ0 shifts by Δψ̇0 / (k ḡ))
    grad = np.array([-c / (k * k), 1.0 / k]) if k != 0.0 else np.zeros(2)
    var0 = float(grad @ lf.cov @ grad) + _offset_var(yaw_offset, lf.dof) / (k * float(np.mean(g))) ** 2
    sd0 = math.sqrt(max(var0, 0.0)) if k != 0.0 else math.inf
    d0 = Estimate.normal(c / k if k != 0.0 else math.nan, sd0, lf.dof)
    rms = float(np.sqrt(np.mean(lf.resid**2))) if lf.resid.size else math.nan
    return GainFit(lf.estimate(0), d0, yaw_offset, int(v.size), rms)


def _offset_var(e: Estimate, dof: float) -> float:
    """Variance of an estimate, from its interval (the interval is t(dof)·sd wide each side)."""
    return (e.half_width / t_quantile(dof)) ** 2 if math.isfinite(e.half_width) else 0.0


def fit_yaw_offset(
    wheel: tuple[FloatArray, FloatArray, FloatArray, FloatArray, IntArray],
    accel: tuple[FloatArray, FloatArray, FloatArray, FloatArray, IntArray] | None = None,
) -> tuple[Estimate, Estimate, float]:
    """Yaw-rate sensor bias ψ̇0 against two references of the true yaw rate, fitted together.

    ``wheel`` = (v, ψ̇, ψ̇_w, ψ̈, clusters) of moving windows (standstill windows too: v = ψ̇_w = 0):
    ψ̇ = ψ̇0 + c v + s ψ̇_w + τ ψ̈.  The wheel-speed yaw rate's own errors are a bias growing with
    speed (rear tyres of slightly different rolling radii: ε v / track, 1 °/s at 20 m/s for
    ε = 0.15 %) and a scale (track width), which c v and s absorb; τ ψ̈ absorbs the sensors'
    different delays.

    ``accel`` = (v, ψ̇, a_y, ψ̈, clusters) of steady windows: ψ̇ = ψ̇0 + s_a a_y / v + e / v + τ_a ψ̈
    (a_y = v ψ̇ in a steady state; e/v absorbs an a_y offset or a constant road bank, τ_a ψ̈
    the sideslip rate of a not quite steady window).

    The two references err differently with speed (∝ v, ∝ 1/v) and ψ̇0 is the constant both
    share — a weak distinction over the usual 10–30 m/s, so without standstill windows (which
    pin ψ̇0 directly) the interval is wide.  Each equation set is weighted by its own residual
    scale (two passes).  Returns (ψ̇0, s, rms of the wheel residuals).
    """
    v, r, rw, yw, cl = wheel
    xw = np.column_stack((np.ones_like(v), v, rw, yw))
    if accel is not None and accel[0].size >= 5:
        va, ra, ay, ya, cla = accel
        z = np.zeros_like(va)
        xa = np.column_stack((np.ones_like(va), z, z, z, ay / va, 1.0 / va, ya))
        x = np.vstack((np.hstack((xw, np.zeros((v.size, 3)))), xa))
        y = np.concatenate((r, ra))
        clusters = np.concatenate((cl, cla))
        kind = np.concatenate((np.where(v == 0.0, 0, 1), np.full(va.size, 2)))
    else:
        x, y, clusters = xw, r, cl
        kind = np.where(v == 0.0, 0, 1)
    # three kinds of rows, each weighted by its own residual scale: standstill (the sensor's
    # noise only), the wheels while moving (their noise and slip), a_y/v (the car's dynamics)
    w = np.ones(y.size)
    for _ in range(2):
        lf = linear_fit(x * w[:, None], y * w, clusters)
        res = y - x @ lf.coef
        for k in range(3):
            m = kind == k
            if m.any():
                w[m] = 1.0 / max(float(np.sqrt(np.mean(res[m] ** 2))), 1e-6)
    lf = linear_fit(x * w[:, None], y * w, clusters)
    res = y - x @ lf.coef
    moving = kind == 1
    return lf.estimate(0), lf.estimate(2), float(np.sqrt(np.mean(res[moving] ** 2))) if moving.any() else math.nan


def _yaw_model(
    v: FloatArray, d: FloatArray, a_fixed: float | None
) -> Callable[[FloatArray], tuple[FloatArray, FloatArray]]:
    def model(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        if a_fixed is None:
            a, b, d0 = theta
        else:
            b, d0 = theta
            a = a_fixed
        den = a + b * v * v
        e = d - d0
        f = v * e / den
        da = -v * e / den**2
        cols = [] if a_fixed is not None else [da]
        cols += [da * v * v, -v / den]
        return f, np.column_stack(cols)

    return model


def fit_vch2(
    v: FloatArray,
    d: FloatArray,
    r: FloatArray,
    clusters: IntArray,
    *,
    steering_ratio: float,
    wheelbase: float,
    start: GainFit,
    vch2_start: float,
) -> Vch2Fit:
    """b, δ0, ψ̇0 with a = i_st l from the profile."""
    a = steering_ratio * wheelbase
    # start from the gain fit: k = (a + b_p v²)/(a + b v²) at the mean speed
    b_p = 0.0 if math.isinf(vch2_start) else a / vch2_start
    v2m = float(np.mean(v * v))
    kk = start.k.value if start.k.value > 0.05 else 1.0
    b0 = ((a + b_p * v2m) / kk - a) / v2m
    theta0 = np.array([b0, start.steering_offset.value])
    if not np.all(np.isfinite(theta0)):
        theta0 = np.array([b_p, 0.0])
    r0 = start.yaw_rate_offset
    theta, resid, jac = _gauss_newton(_yaw_model(v, d, a), theta0, r - r0.value)
    cov, dof = cluster_covariance(jac, resid, clusters)
    cov = _with_offset(cov, jac, r0, dof)
    b_stat = _est(theta, cov, 0, dof)
    # the steady-state relation's own error on a real car, added in quadrature (see MODEL_ERROR)
    h = math.hypot(b_stat.half_width, MODEL_ERROR * abs(b_stat.value))
    b = Estimate(b_stat.value, b_stat.value - h, b_stat.value + h)
    inv = b.scaled(1.0 / a)
    vch2 = _inverse(inv)
    product = _inverse(b, steering_ratio * a)  # i_st · a / b
    rms = float(np.sqrt(np.mean(resid**2)))
    return Vch2Fit(inv, vch2, product, _est(theta, cov, 1, dof), r0, int(v.size), rms)


def _with_offset(cov: FloatArray, jac: FloatArray, r0: Estimate, dof: float) -> FloatArray:
    """Add what the yaw offset's uncertainty moves the parameters by: Δθ = (JᵀJ)⁻¹Jᵀ·1·Δψ̇0."""
    sens = np.linalg.pinv(jac.T @ jac) @ (jac.T @ np.ones(jac.shape[0]))
    return cov + np.outer(sens, sens) * _offset_var(r0, dof)


def fit_ratio_and_vch2(
    v: FloatArray,
    d: FloatArray,
    r: FloatArray,
    clusters: IntArray,
    *,
    wheelbase: float,
    start: Vch2Fit,
    steering_ratio_start: float,
) -> RatioFit:
    """a, b, δ0, ψ̇0 all free."""
    a0 = steering_ratio_start * wheelbase
    b0 = start.inv_vch2.value * a0
    theta0 = np.array([a0, b0, start.steering_offset.value])
    r0 = start.yaw_rate_offset
    theta, resid, jac = _gauss_newton(_yaw_model(v, d, None), theta0, r - r0.value)
    cov, dof = cluster_covariance(jac, resid, clusters)
    cov = _with_offset(cov, jac, r0, dof)
    a, b = float(theta[0]), float(theta[1])
    ratio = _est(theta, cov, 0, dof).scaled(1.0 / wheelbase)
    # vch² = a/b and i_st vch² = a²/(l b): intervals on the log scale (delta method), which
    # keeps them positive and asymmetric as a ratio's should be
    tq = t_quantile(dof)

    def log_interval(value: float, grad: FloatArray) -> Estimate:
        if not (value > 0.0 and math.isfinite(value)):
            return Estimate(value, -math.inf, math.inf)
        sd = math.sqrt(max(float(grad @ cov[:2, :2] @ grad), 0.0))
        return Estimate(value, value * math.exp(-tq * sd), value * math.exp(tq * sd))

    if b != 0.0 and a != 0.0:
        vch2 = log_interval(a / b, np.array([1.0 / a, -1.0 / b]))
        product = log_interval(a * a / (wheelbase * b), np.array([2.0 / a, -1.0 / b]))
    else:
        vch2 = product = Estimate(math.inf, -math.inf, math.inf)
    rms = float(np.sqrt(np.mean(resid**2)))
    return RatioFit(ratio, vch2, product, _est(theta, cov, 2, dof), r0, int(v.size), rms)
