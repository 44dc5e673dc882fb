"""Small statistics the calibration needs (numpy only): Student-t quantiles, robust least squares.

Observations are window means (:mod:`cvsi_can.calibrate.windows`).  Their errors are not
independent — a model error (tyre relaxation, a driver's slow correction) lasts several
seconds — so covariances are cluster-robust (the sandwich estimator with clusters of
neighbouring windows, as in econometrics' "clustered standard errors") and the intervals use
Student's t with (clusters − 1) degrees of freedom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Estimate", "LinearFit", "cluster_covariance", "linear_fit", "t_quantile"]

FloatArray = npt.NDArray[np.float64]

Z975 = 1.959963984540054


def t_quantile(dof: float, z: float = Z975) -> float:
    """Student-t quantile for the normal quantile ``z`` (Cornish–Fisher expansion, Abramowitz & Stegun 26.7.5).

    Within 0.3 % of the exact 97.5 % quantile for dof ≥ 3 (4.18 vs 4.30 at dof = 2).
    """
    if not dof > 0:
        return math.inf
    g1 = (z**3 + z) / 4.0
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96.0
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384.0
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160.0
    return z + g1 / dof + g2 / dof**2 + g3 / dof**3 + g4 / dof**4


@dataclass(frozen=True)
class Estimate:
    """A value with its 95 % confidence interval (``lo``/``hi``; ±inf when unbounded)."""

    value: float
    lo: float
    hi: float

    @property
    def half_width(self) -> float:
        return 0.5 * (self.hi - self.lo)

    def contains(self, x: float) -> bool:
        return self.lo <= x <= self.hi

    def scaled(self, k: float) -> Estimate:
        lo, hi = sorted((self.lo * k, self.hi * k))
        return Estimate(self.value * k, lo, hi)

    @staticmethod
    def normal(value: float, sd: float, dof: float) -> Estimate:
        h = t_quantile(dof) * sd
        return Estimate(value, value - h, value + h)


def cluster_covariance(jac: FloatArray, resid: FloatArray, clusters: npt.NDArray[np.int64]) -> tuple[FloatArray, float]:
    """Cluster-robust covariance of least-squares parameters and its degrees of freedom.

    ``(JᵀJ)⁻¹ (Σ_g J_gᵀ e_g e_gᵀ J_g) (JᵀJ)⁻¹ · G/(G−1) · (n−1)/(n−p)`` (the usual small-sample
    factor); dof = G − 1.  With fewer than 4 clusters it falls back to the classical
    σ²(JᵀJ)⁻¹ with n − p dof (a short drive: fewer clusters than parameters would be worse).
    """
    n, p = jac.shape
    bread = np.linalg.pinv(jac.T @ jac)
    ids = np.unique(clusters)
    g = ids.size
    if g < 4 or n <= p:
        dof = max(n - p, 1)
        s2 = float(resid @ resid) / dof
        return bread * s2, float(dof)
    scores = np.zeros((g, p))
    np.add.at(scores, np.searchsorted(ids, clusters), jac * resid[:, None])
    meat = scores.T @ scores
    factor = g / (g - 1) * (n - 1) / max(n - p, 1)
    return bread @ meat @ bread * factor, float(g - 1)


@dataclass(frozen=True)
class LinearFit:
    coef: FloatArray
    cov: FloatArray
    dof: float
    resid: FloatArray

    def estimate(self, i: int) -> Estimate:
        return Estimate.normal(float(self.coef[i]), math.sqrt(max(float(self.cov[i, i]), 0.0)), self.dof)


def linear_fit(x: FloatArray, y: FloatArray, clusters: npt.NDArray[np.int64]) -> LinearFit:
    """Least squares y ≈ X c with a cluster-robust covariance."""
    coef = np.asarray(np.linalg.lstsq(x, y, rcond=None)[0], dtype=np.float64)
    resid = y - x @ coef
    cov, dof = cluster_covariance(x, resid, clusters)
    return LinearFit(coef, cov, dof, resid)
