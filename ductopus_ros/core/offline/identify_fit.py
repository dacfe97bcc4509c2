"""Robust linear least squares for the bench identification (``identify.py``), ROS-free.

:func:`robust_linear_fit` fits with an intercept per measured axis: Tukey bisquare IRLS to find
the outliers (spikes), then ordinary least squares on the inliers, with Student-t confidence
intervals (:func:`t_quantile`) and the residuals, as a :class:`LinearFit`.
"""
from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist
from typing import Sequence

import numpy as np

from .identify_prep import Finding, IdentifyOptions

# --- statistics -------------------------------------------------------------------------------

def t_quantile(p: float, dof: int) -> float:
    """Student-t quantile (Cornish-Fisher expansion, Abramowitz & Stegun 26.7.5; error < 1e-4
    for dof >= 5)."""
    if dof < 1:
        raise ValueError(f"dof = {dof}: expected >= 1")
    z = NormalDist().inv_cdf(p)
    n = float(dof)
    g1 = (z ** 3 + z) / 4.0
    g2 = (5 * z ** 5 + 16 * z ** 3 + 3 * z) / 96.0
    g3 = (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / 384.0
    g4 = (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z) / 92160.0
    return z + g1 / n + g2 / n ** 2 + g3 / n ** 3 + g4 / n ** 4


@dataclass
class LinearFit:
    """y = X beta, fitted on the inliers; CIs at ``confidence``."""

    names: tuple[str, ...]
    coef: np.ndarray
    ci: np.ndarray            # half-width of the confidence interval
    stderr: np.ndarray
    X: np.ndarray
    y: np.ndarray
    inlier: np.ndarray        # bool mask
    residual_rms: float       # inliers
    residual_max: float       # inliers, absolute
    r2: float
    confidence: float

    @property
    def n(self) -> int:
        return int(self.y.size)

    @property
    def n_outliers(self) -> int:
        return int(np.count_nonzero(~self.inlier))

    def predict(self, X: np.ndarray | None = None) -> np.ndarray:
        return (self.X if X is None else X) @ self.coef

    @property
    def residuals(self) -> np.ndarray:
        return self.y - self.predict()

    def value(self, name: str) -> float:
        return float(self.coef[self.names.index(name)])

    def interval(self, name: str) -> float:
        return float(self.ci[self.names.index(name)])


def robust_linear_fit(X: np.ndarray, y: np.ndarray, names: Sequence[str], opts: IdentifyOptions,
                      where: str, findings: list[Finding]) -> LinearFit | None:
    """Least squares with outlier detection; appends findings; None when the fit is refused."""
    n, p = X.shape
    if n < max(opts.min_samples, p + 5):
        findings.append(Finding("error", where, "too_few_samples",
                                f"{n} usable samples for {', '.join(names)}; need at least "
                                f"{max(opts.min_samples, p + 5)}. Log longer holds, or lower "
                                "settle_s if the transients are short."))
        return None
    scale = np.max(np.abs(X), axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    beta = np.linalg.lstsq(Xs, y, rcond=None)[0]
    c = 4.685
    sigma = 0.0
    for _ in range(50):  # Tukey bisquare IRLS
        r = y - Xs @ beta
        sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        if sigma <= 1e-15:
            break
        u = r / (c * sigma)
        w = np.where(np.abs(u) < 1.0, (1.0 - u ** 2) ** 2, 0.0)
        sw = np.sqrt(w)
        new = np.linalg.lstsq(Xs * sw[:, None], y * sw, rcond=None)[0]
        if np.allclose(new, beta, rtol=1e-10, atol=1e-14):
            beta = new
            break
        beta = new
    r = y - Xs @ beta
    inlier = np.ones(n, dtype=bool) if sigma <= 1e-15 else np.abs(r) <= opts.outlier_threshold * sigma
    n_out = n - int(np.count_nonzero(inlier))
    if n_out:
        frac = n_out / n
        level = "error" if frac > opts.max_outlier_fraction else "warning"
        findings.append(Finding(level, where, "outliers",
                                f"{n_out} of {n} samples ({100 * frac:.1f} %) lie more than "
                                f"{opts.outlier_threshold:g} robust sigmas ({sigma:.3g}) off the "
                                f"fit of {names[0]}; "
                                + ("they were left out of the fit (marked in the plots)"
                                   if level == "warning" else
                                   f"more than {100 * opts.max_outlier_fraction:g} % means a bad "
                                   "log (sensor spikes, loose mount, wrong topic?)")))
        if level == "error":
            return None
    Xi, yi = Xs[inlier], y[inlier]
    dof = Xi.shape[0] - p
    if dof < 3 or np.linalg.matrix_rank(Xi) < p:
        findings.append(Finding("error", where, "singular",
                                f"the inputs of {', '.join(names)} do not determine the fit "
                                f"({Xi.shape[0]} inlier samples, rank {np.linalg.matrix_rank(Xi)}"
                                f" of {p}): vary every input independently"))
        return None
    bs, *_ = np.linalg.lstsq(Xi, yi, rcond=None)
    res = yi - Xi @ bs
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.inv(Xi.T @ Xi)
    se = np.sqrt(np.diag(cov)) / scale
    coef = bs / scale
    tq = t_quantile(0.5 + opts.confidence / 2.0, dof)
    ss_tot = float(np.sum((yi - yi.mean()) ** 2))
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else 1.0
    return LinearFit(tuple(names), coef, tq * se, se, X, y, inlier,
                     float(np.sqrt(np.mean(res ** 2))), float(np.max(np.abs(res))), r2,
                     opts.confidence)


