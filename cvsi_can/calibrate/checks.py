"""Sign and unit checks: does each sensor, as the profile decodes it, agree with the others?

Four sensors all tell how fast the car turns, each with its own sign convention and unit:

``W``  the wheel-speed yaw rate (v_RR − v_RL)/track — its sign is fixed by where the wheels are;
``Y``  the yaw-rate sensor ψ̇;
``S``  the steering: the kinematic yaw rate v δst / (i_st l) (Eq. 9 without understeer);
``A``  the lateral acceleration over the speed, a_y / v (= ψ̇ in a steady state on a level road;
       a banked road adds g·sin(bank)/v, so this one is the weakest reference).

**Signs.**  The correlation of every pair over the moving windows gives a z-score (Fisher's
z, half the windows counted as independent).  The sign assignment (each sensor ±1) that best
explains all pairs — fewest flips among equally good ones, the wheels kept as they are on a
tie — names the flipped sensors: one sensor against the other three is that sensor's sign;
the wheels against the three others is a wrong wheel order (left and right swapped).

**Units.**  The slopes k_WY of ψ̇_w on ψ̇ and k_AY of a_y on v ψ̇ are 1 when every unit is
right.  A wheel-speed scale f gives (k_WY, k_AY) = (f, 1/f), a yaw-rate scale f gives
(1/f, 1/f), an a_y scale f gives (1, f): the pattern names the sensor and f names the unit
(3.6 is km/h against m/s, 57.3 deg against rad, 9.81 g against m/s²).  The steering's scale
comes from the yaw-gain fit (:func:`cvsi_can.calibrate.fit.fit_gain`): k ≈ 1/57 or 57 is a
deg/rad mix-up, k ≈ 2 or ½ a steering ratio off by that factor.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..io.dbc import UNIT_FACTORS
from .stats import Estimate, linear_fit

__all__ = [
    "SENSORS",
    "Pair",
    "SignResult",
    "UnitResult",
    "pairwise",
    "sign_assignment",
    "slope_bracket",
    "unit_factor_candidates",
    "unit_pattern",
]

FloatArray = npt.NDArray[np.float64]

SENSORS = ("W", "Y", "S", "A")
SENSOR_NAMES = {
    "W": "wheel-speed yaw rate",
    "Y": "yaw rate",
    "S": "steering wheel angle",
    "A": "lateral acceleration",
}
Z_SIGNIFICANT = 4.0  # |z| of a pair's correlation that counts as evidence (p ≈ 6e-5 two-sided)


@dataclass(frozen=True)
class Pair:
    a: str
    b: str
    corr: float
    z: float  # Fisher z · sqrt(n_eff − 3), signed
    n: int


@dataclass(frozen=True)
class SignResult:
    flipped: tuple[str, ...]  # sensors whose sign is wrong (W = the wheel order)
    undetermined: tuple[str, ...]  # sensors without enough evidence either way
    pairs: tuple[Pair, ...]
    tie: bool = False  # two equally good explanations (e.g. two sensors against two)


@dataclass(frozen=True)
class UnitResult:
    sensor: str | None  # "W", "Y", "A", "T" (track width) or None (consistent / cannot tell)
    factor: float  # how much too large the decoded values are
    k_wy: Estimate | None
    k_ay: Estimate | None
    notes: list[str] = field(default_factory=list)
    ranked: list[tuple[str, float, float]] = field(default_factory=list)  # (hypothesis, f, χ²)


def pairwise(series: dict[str, FloatArray]) -> list[Pair]:
    """Correlation z-scores of every pair of the given sensors (finite windows only)."""
    out = []
    for a, b in itertools.combinations([s for s in SENSORS if s in series], 2):
        x, y = series[a], series[b]
        ok = np.isfinite(x) & np.isfinite(y)
        n = int(ok.sum())
        if n < 8:
            out.append(Pair(a, b, math.nan, 0.0, n))
            continue
        xs, ys = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
        den = math.sqrt(float(xs @ xs) * float(ys @ ys))
        rho = float(xs @ ys) / den if den > 0 else 0.0
        rho = max(min(rho, 0.999999), -0.999999)
        n_eff = max(n / 2.0, 4.0)  # neighbouring windows are not independent
        out.append(Pair(a, b, rho, math.atanh(rho) * math.sqrt(n_eff - 3.0), n))
    return out


def sign_assignment(pairs: list[Pair], present: list[str]) -> SignResult:
    """The sign flips that best explain the pairwise correlations (see module doc)."""
    best: list[tuple[float, int, int, tuple[int, ...]]] = []
    for signs in itertools.product((1, -1), repeat=len(present)):
        s = dict(zip(present, signs, strict=True))
        # disagreement: a significant correlation whose sign the assignment does not explain
        cost = sum(
            max(0.0, -s[p.a] * s[p.b] * p.z) for p in pairs if abs(p.z) >= Z_SIGNIFICANT and p.a in s and p.b in s
        )
        flips = sum(1 for x in signs if x < 0)
        keeps_w = 0 if s.get("W", 1) > 0 else 1
        best.append((cost, flips, keeps_w, signs))
    best.sort()
    cost, flips, keeps_w, signs = best[0]
    tie = len(best) > 1 and best[1][0] <= cost + 1e-9 and best[1][1] == flips and best[1][3] != signs
    flipped = tuple(x for x, sg in zip(present, signs, strict=True) if sg < 0)
    undetermined = tuple(x for x in present if not any(abs(p.z) >= Z_SIGNIFICANT and x in (p.a, p.b) for p in pairs))
    return SignResult(tuple(f for f in flipped if f not in undetermined), undetermined, tuple(pairs), tie)


def slope(x: FloatArray, y: FloatArray, clusters: npt.NDArray[np.int64]) -> Estimate | None:
    """Slope of y on x (with an intercept), cluster-robust; None without data or excitation."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 8 or float(np.std(x[ok])) == 0.0:
        return None
    lf = linear_fit(np.column_stack((x[ok], np.ones(int(ok.sum())))), y[ok], clusters[ok])
    return lf.estimate(0)


def slope_bracket(x: FloatArray, y: FloatArray, clusters: npt.NDArray[np.int64]) -> Estimate | None:
    """The slope of y against x when both are noisy: bracketed by the two regressions.

    Noise in x flattens the slope of y on x, noise in y steepens the inverse of the slope of x
    on y; the true slope lies between them (errors in variables).  Returns their geometric
    mean with ``lo``/``hi`` the outer 95 % bounds of the two, so a drive with little
    excitation (where the two differ) gives a wide interval instead of a false unit verdict.
    """
    fwd = slope(x, y, clusters)
    inv = slope(y, x, clusters)
    if fwd is None or inv is None or fwd.value == 0.0 or inv.value == 0.0 or fwd.value * inv.value < 0:
        return fwd
    b2 = 1.0 / inv.value
    b2_lo, b2_hi = sorted((1.0 / inv.hi, 1.0 / inv.lo)) if inv.lo * inv.hi > 0 else (-math.inf, math.inf)
    value = math.copysign(math.sqrt(fwd.value * b2), fwd.value)
    return Estimate(value, min(fwd.lo, b2_lo), max(fwd.hi, b2_hi))


def unit_factor_candidates(family: str, unit: str, tyre_radius: float) -> dict[str, float]:
    """For each unit the bus might really send: how much too large the profile's ``unit`` makes the values."""
    table = UNIT_FACTORS[family]

    def si(u: str) -> float:
        f = table[u]
        if f is not None:
            return f
        return tyre_radius if u == "rad/s" else tyre_radius * 2.0 * math.pi / 60.0

    mine = si(unit)
    return {u: mine / si(u) for u in table if u != unit}


def _log_sd(e: Estimate) -> float:
    """σ of log|slope| from its 95 % interval (inf when the interval reaches 0 or beyond)."""
    if not (e.lo * e.hi > 0 and math.isfinite(e.lo) and math.isfinite(e.hi)):
        return math.inf
    lo, hi = sorted((abs(e.lo), abs(e.hi)))
    return max(math.log(hi / lo) / (2 * 1.96), 0.005)


# (k_WY, k_AY) = (f^α, f^β) under each single-scale hypothesis
_HYPOTHESES = {"W": (1.0, -1.0), "Y": (-1.0, -1.0), "A": (0.0, 1.0), "T": (1.0, 0.0)}


def unit_pattern(k_wy: Estimate | None, k_ay: Estimate | None, tolerance: float = 1.08) -> UnitResult:
    """Which single scale explains the slopes (module doc); ``tolerance`` on each ratio.

    Hypotheses: the wheel speeds (k_WY, k_AY) = (f, 1/f), the yaw rate (1/f, 1/f), a_y (1, f),
    the track width (f, 1) — only ψ̇_w is off, v and ψ̇ agree with a_y.  Each is fitted on
    log|k| weighted by the slopes' own intervals (a slope a calm drive hardly knows counts for
    little) and ranked by its χ²; ``ranked`` lists (name, f, χ²), best first.  A slope whose
    interval reaches into the tolerance band counts as consistent.
    """
    lt = math.log(tolerance)
    if k_wy is None or not (abs(k_wy.value) > 0):
        return UnitResult(None, 1.0, k_wy, k_ay, ["no turns with both the yaw rate and the wheel speeds known"])
    ok_w = _reaches(k_wy, tolerance) or abs(math.log(abs(k_wy.value))) <= lt
    ok_a = k_ay is None or not (abs(k_ay.value) > 0) or _reaches(k_ay, tolerance)
    ok_a = ok_a or abs(math.log(abs(k_ay.value))) <= lt  # type: ignore[union-attr]
    if ok_w and ok_a:
        return UnitResult(None, 1.0, k_wy, k_ay, [])
    obs = [(math.log(abs(k_wy.value)), _log_sd(k_wy))]
    if k_ay is not None and abs(k_ay.value) > 0:
        obs.append((math.log(abs(k_ay.value)), _log_sd(k_ay)))
    else:
        obs.append((0.0, math.inf))
    ranked = []
    for name, coef in _HYPOTHESES.items():
        wsum = sum(c * c / sd**2 for c, (_, sd) in zip(coef, obs, strict=True) if math.isfinite(sd))
        if wsum == 0:
            continue
        big_l = sum(c * lg / sd**2 for c, (lg, sd) in zip(coef, obs, strict=True) if math.isfinite(sd)) / wsum
        chi2 = sum((lg - c * big_l) ** 2 / sd**2 for c, (lg, sd) in zip(coef, obs, strict=True) if math.isfinite(sd))
        ranked.append((name, math.exp(big_l), chi2))
    ranked.sort(key=lambda h: h[2])
    notes = []
    if k_ay is None:
        notes.append("without a lateral acceleration the wheel speeds and the yaw rate cannot be told apart")
    if not ranked:
        return UnitResult("?", 1.0, k_wy, k_ay, ["the slopes are too uncertain to name a sensor"], [])
    name, f, _ = ranked[0]
    return UnitResult(name, f, k_wy, k_ay, notes, ranked)


def _reaches(e: Estimate, tolerance: float) -> bool:
    """Whether the interval of |slope| reaches into [1/tolerance, tolerance] (a scale of 1 is not excluded)."""
    lo, hi = sorted((abs(e.lo), abs(e.hi))) if e.lo * e.hi > 0 else (0.0, max(abs(e.lo), abs(e.hi)))
    return lo <= tolerance and hi >= 1.0 / tolerance
