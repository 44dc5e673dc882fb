"""Linear single-track (bicycle) model — paper Eq. 1–4, 9–11, 14–16 (docs/method.md §3–§5).

State ``x = [v_y, ψ̇]`` (lateral velocity, yaw rate), input ``u = δst`` (steering *wheel*
angle; the road-wheel angle is δst / i_st).  Outputs: yaw rate ψ̇ (G11), lateral
acceleration ``a_y = v (β̇ + ψ̇) = v̇_y + v ψ̇`` (G21) and side-slip angle ``β = v_y / v`` (G31).

Pure numpy, no I/O.  Transfer functions are returned as polynomial coefficient arrays in
descending powers of ``s`` (``numpy.polyval`` order), denominators monic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from .params import VehicleParams

__all__ = [
    "TransferFunction",
    "characteristic_polynomial",
    "critical_speed",
    "discretize",
    "expm",
    "lateral_accel_gain",
    "poles",
    "state_matrices",
    "steady_state",
    "steering_tendency",
    "step_response",
    "transfer_functions",
    "vch",
    "vch2",
    "yaw_rate_gain",
]

FloatArray = npt.NDArray[np.float64]
Tendency = Literal["understeer", "neutral", "oversteer"]

# |cR lR − c'F lF| below this (N·m/rad) is treated as neutral steer: a rounding-level
# imbalance of ~1e-9 of the moments must not flip the tendency.
_NEUTRAL_REL_TOL = 1e-12


def _stability_moment(p: VehicleParams) -> float:
    """cR lR − c'F lF: > 0 understeer, < 0 oversteer (the sign that decides Eq. 11 and 16)."""
    return p.rear_cornering_stiffness * p.cg_to_rear_axle - p.front_cornering_stiffness * p.cg_to_front_axle


def _is_neutral(p: VehicleParams) -> bool:
    scale = p.rear_cornering_stiffness * p.cg_to_rear_axle + p.front_cornering_stiffness * p.cg_to_front_axle
    return abs(_stability_moment(p)) <= _NEUTRAL_REL_TOL * scale


def state_matrices(p: VehicleParams, v: float) -> tuple[FloatArray, FloatArray]:
    """A(v) and b of Eq. 1 for the state [v_y, ψ̇] and input δst (steering wheel, rad).

    ``v`` must be non-zero (the model has 1/v terms).
    """
    if v == 0.0 or not math.isfinite(v):
        raise ValueError(f"speed must be finite and non-zero, got {v!r}")
    m, jz = p.mass, p.yaw_inertia
    cf, cr = p.front_cornering_stiffness, p.rear_cornering_stiffness
    lf, lr, ist = p.cg_to_front_axle, p.cg_to_rear_axle, p.steering_ratio
    a = np.array(
        [
            [-(cf + cr) / (m * v), (cr * lr - cf * lf) / (m * v) - v],
            [(cr * lr - cf * lf) / (jz * v), -(cr * lr * lr + cf * lf * lf) / (jz * v)],
        ]
    )
    b = np.array([cf / (m * ist), cf * lf / (jz * ist)])
    return a, b


def characteristic_polynomial(p: VehicleParams, v: float) -> tuple[float, float]:
    """(a1, a0) of s² + a1 s + a0 — Eq. 14 (docs/method.md §3)."""
    m, jz = p.mass, p.yaw_inertia
    cf, cr = p.front_cornering_stiffness, p.rear_cornering_stiffness
    lf, lr, wb = p.cg_to_front_axle, p.cg_to_rear_axle, p.wheelbase
    a1 = ((jz + m * lf * lf) * cf + (jz + m * lr * lr) * cr) / (jz * m * v)
    a0 = (cf * cr * wb * wb + m * v * v * (cr * lr - cf * lf)) / (jz * m * v * v)
    return a1, a0


def poles(p: VehicleParams, v: float) -> tuple[complex, complex]:
    """Roots of Eq. 14, the eigenvalues of A(v); the one with the larger real part first."""
    a1, a0 = characteristic_polynomial(p, v)
    disc = a1 * a1 - 4.0 * a0
    if disc >= 0.0:
        r = math.sqrt(disc)
        return complex((-a1 + r) / 2.0, 0.0), complex((-a1 - r) / 2.0, 0.0)
    i = math.sqrt(-disc) / 2.0
    return complex(-a1 / 2.0, i), complex(-a1 / 2.0, -i)


def vch2(p: VehicleParams) -> float:
    """Squared characteristic velocity, Eq. 11: c'F cR l² / (m (cR lR − c'F lF)).

    > 0 understeer, < 0 oversteer (then √(−vch²) is the critical speed),
    ``math.inf`` for neutral steer.
    """
    if _is_neutral(p):
        return math.inf
    cf, cr, wb = p.front_cornering_stiffness, p.rear_cornering_stiffness, p.wheelbase
    return cf * cr * wb * wb / (p.mass * _stability_moment(p))


def vch(p: VehicleParams) -> float | None:
    """Characteristic velocity √vch² (m/s); ``math.inf`` for neutral, None for oversteer."""
    v2 = vch2(p)
    return math.sqrt(v2) if v2 > 0.0 else None


def steering_tendency(p: VehicleParams) -> Tendency:
    """'understeer' (cR lR > c'F lF), 'neutral' or 'oversteer' (Eq. 11's denominator sign)."""
    if _is_neutral(p):
        return "neutral"
    return "understeer" if _stability_moment(p) > 0.0 else "oversteer"


def critical_speed(p: VehicleParams) -> float | None:
    """√(−vch²) for an oversteering vehicle (Eq. 16: unstable above it), else None."""
    v2 = vch2(p)
    if v2 < 0.0:
        return math.sqrt(-v2)
    return None


def yaw_rate_gain(p: VehicleParams, v: float) -> float:
    """Steady-state ψ̇/δst, Eq. 9: (v / (i_st l)) / (1 + v²/vch²)."""
    v2 = vch2(p)
    q = 0.0 if math.isinf(v2) else v * v / v2
    return (v / (p.steering_ratio * p.wheelbase)) / (1.0 + q)


def lateral_accel_gain(p: VehicleParams, v: float) -> float:
    """Steady-state ÿ/δst, Eq. 10: (v² / (i_st l)) / (1 + v²/vch²)."""
    return v * yaw_rate_gain(p, v)


@dataclass(frozen=True)
class TransferFunction:
    """num(s)/den(s), coefficients in descending powers of s (den monic)."""

    num: FloatArray
    den: FloatArray

    @property
    def static_gain(self) -> float:
        """G(0); ±inf when the denominator has a root at the origin."""
        n0, d0 = float(self.num[-1]), float(self.den[-1])
        if d0 == 0.0:
            return math.copysign(math.inf, n0) if n0 != 0.0 else math.nan
        return n0 / d0

    @property
    def zeros(self) -> npt.NDArray[np.complex128]:
        num = np.trim_zeros(np.asarray(self.num, dtype=float), "f")
        return np.asarray(np.roots(num) if num.size > 1 else [], dtype=complex)

    @property
    def poles(self) -> npt.NDArray[np.complex128]:
        return np.asarray(np.roots(self.den), dtype=complex)

    def __call__(self, s: complex) -> complex:
        return complex(np.polyval(self.num, s) / np.polyval(self.den, s))


def transfer_functions(p: VehicleParams, v: float) -> dict[str, TransferFunction]:
    """G11 = ψ̇/δst, G21 = ÿ/δst (a_y), G31 = β/δst of Eq. 2–4, derived from (A, b).

    With D(s) = s² − tr(A) s + det(A) (= Eq. 14's polynomial):
    v_y/δst = (b1 s + a12 b2 − a22 b1)/D,  ψ̇/δst = (b2 s + a21 b1 − a11 b2)/D,
    a_y = s·v_y + v·ψ̇, β = v_y / v.
    """
    a, b = state_matrices(p, v)
    a11, a12, a21, a22 = float(a[0, 0]), float(a[0, 1]), float(a[1, 0]), float(a[1, 1])
    b1, b2 = float(b[0]), float(b[1])
    den = np.array([1.0, -(a11 + a22), a11 * a22 - a12 * a21])
    num_vy = np.array([b1, a12 * b2 - a22 * b1])
    num_r = np.array([b2, a21 * b1 - a11 * b2])
    num_ay = np.array([b1, a12 * b2 - a22 * b1 + v * b2, v * (a21 * b1 - a11 * b2)])
    return {
        "G11": TransferFunction(num_r, den),
        "G21": TransferFunction(num_ay, den),
        "G31": TransferFunction(num_vy / v, den),
    }


def steady_state(p: VehicleParams, v: float, steering_wheel_angle: float) -> FloatArray:
    """x_ss = −A⁻¹ b δst (raises ``numpy.linalg.LinAlgError`` at a0 = 0)."""
    a, b = state_matrices(p, v)
    return np.asarray(-np.linalg.solve(a, b * steering_wheel_angle), dtype=float)


def expm(m: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring with a 20-term Taylor series.

    Enough for the small, well-scaled matrices here (2×2 and 3×3 augmented systems);
    keeps scipy out of the runtime dependencies.
    """
    m = np.asarray(m, dtype=float)
    norm = float(np.max(np.sum(np.abs(m), axis=1))) if m.size else 0.0
    k = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    ms = m / (2.0**k)
    result = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for i in range(1, 21):
        term = term @ ms / i
        result = result + term
    for _ in range(k):
        result = result @ result
    return result


def discretize(a: FloatArray, b: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation: Φ = e^{A dt}, Γ = ∫₀^dt e^{Aτ} dτ b."""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a
    aug[:n, n] = b
    e = expm(aug * dt)
    return e[:n, :n], e[:n, n]


def step_response(
    p: VehicleParams, v: float, t: npt.ArrayLike, steering_wheel_angle: float = 1.0
) -> dict[str, FloatArray]:
    """Response to a δst step at t = 0 from rest, on the uniform time grid ``t``.

    Exact (ZOH) discretisation, so the grid spacing only sets where it is sampled.
    Returns ``yaw_rate`` (G11), ``lateral_accel`` (G21, a_y = v̇_y + v ψ̇), ``beta`` (G31)
    and ``lateral_velocity``.
    """
    tt = np.asarray(t, dtype=float)
    if tt.ndim != 1 or tt.size < 2:
        raise ValueError("t must be a 1-D grid with at least two points")
    dt = float(tt[1] - tt[0])
    if not dt > 0.0 or not np.allclose(np.diff(tt), dt, rtol=1e-6, atol=1e-12):
        raise ValueError("t must be uniformly spaced and increasing")
    a, b = state_matrices(p, v)
    phi, gamma = discretize(a, b, dt)
    u = steering_wheel_angle
    x = np.zeros(2)
    xs = np.empty((tt.size, 2))
    for k in range(tt.size):
        xs[k] = x
        x = phi @ x + gamma * u
    vy, r = xs[:, 0], xs[:, 1]
    ay = a[0, 0] * vy + a[0, 1] * r + b[0] * u + v * r
    return {"time": tt, "lateral_velocity": vy, "yaw_rate": r, "lateral_accel": ay, "beta": vy / v}
