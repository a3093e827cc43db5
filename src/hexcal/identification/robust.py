"""Robust fitting: iteratively reweighted least squares by pose, and outlier flags.

Each pose's squared whitened residual norm ``q`` is compared with the chi-square distribution of
its row count ``d``: the robust residual scale is the median of ``q / chi2.ppf(0.5, d)`` over the
poses in use, and a pose's standardized residual is ``sqrt(q / (scale^2 d))``. With
``loss="huber"`` or ``"cauchy"`` the weights of a pose are those of the loss at its standardized
residual (tuned at the :data:`TUNING_QUANTILE` chi-square quantile) and the solve is repeated
until the weights settle; poses beyond the ``outlier_level`` tail are then flagged and the fit is
repeated without them until the flags are those of the fit without the flagged poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri  # chi-square upper quantile chdtri(dof, p), lighter to import than scipy.stats

__all__ = ["LOSSES", "TUNING_QUANTILE", "REWEIGHT_ROUNDS", "WEIGHT_TOL", "FLAG_ROUNDS", "Flags", "standardize",
           "robust_weights", "flag_outliers", "robust_fit"]

LOSSES = ("linear", "huber", "cauchy")
#: The loss's tuning constant is this chi-square quantile of a pose's residual (95% efficiency).
TUNING_QUANTILE = 0.95
#: Reweighting rounds at most, and the largest weight change that ends them.
REWEIGHT_ROUNDS = 10
WEIGHT_TOL = 0.05
#: Flag-and-refit rounds at most.
FLAG_ROUNDS = 5
_TINY = 1e-300  # keeps the scale and the residuals off zero in divisions


@dataclass(frozen=True)
class Flags:
    """Outlier flags of a fit.

    Attributes
    ----------
    scale : float
        Robust scale of the whitened residuals (near 1 when the sigmas are right).
    standardized : ndarray, shape (N,)
        Per pose, the RMS of its whitened residuals in units of ``scale``.
    mask : ndarray of bool, shape (N,)
        Flagged poses (none with ``loss="linear"``).
    """

    scale: float
    standardized: np.ndarray
    mask: np.ndarray


def standardize(residuals, ev, weights):
    """Per-pose squared whitened residual norms ``q`` ``(N,)``, their row counts ``d`` and the
    squared robust scale (median of the chi-square ratios of the poses with non-zero weight)."""
    q = np.bincount(residuals.group, weights=ev.r**2, minlength=residuals.n)
    d = residuals.dims()
    ratio = q / chdtri(np.maximum(d, 1), 0.5)
    use = weights > 0
    scale2 = float(np.median(ratio[use])) if use.any() else float(np.median(ratio))
    return q, d, max(scale2, _TINY)


def robust_weights(residuals, ev, loss: str) -> np.ndarray:
    """Per-pose weights ``(N,)`` of the ``"huber"`` or ``"cauchy"`` loss at the residuals ``ev``."""
    q, d, scale2 = standardize(residuals, ev, np.ones(residuals.n))
    e = np.sqrt(q / (scale2 * np.maximum(d, 1)))
    c = np.sqrt(chdtri(np.maximum(d, 1), 1.0 - TUNING_QUANTILE) / np.maximum(d, 1))
    if loss == "huber":
        return np.where(e <= c, 1.0, c / np.maximum(e, _TINY))
    return 1.0 / (1.0 + (e / c) ** 2)


def flag_outliers(residuals, ev, weights, loss: str, outlier_level: float) -> Flags:
    """Poses whose standardized residual is beyond the ``outlier_level`` chi-square tail (only with
    a robust ``loss``: least squares flags none)."""
    q, d, scale2 = standardize(residuals, ev, weights)
    mask = q / scale2 > chdtri(np.maximum(d, 1), outlier_level)
    if loss == "linear":
        mask = np.zeros(residuals.n, dtype=bool)
    return Flags(float(np.sqrt(scale2)), np.sqrt(q / (scale2 * np.maximum(d, 1))), mask)


def robust_fit(solve, residuals, result, weights, loss: str, outlier_level: float):
    """Reweight and flag around ``solve(result, weights) -> SolveResult`` from a first ``result``
    at ``weights``; returns the last result, the final weights (0 for flagged poses) and the flags.

    With ``loss="linear"`` only the flags (none) and the scale are computed."""
    flags = flag_outliers(residuals, result.evaluation, weights, loss, outlier_level)
    if loss == "linear":
        return result, weights, flags
    for _ in range(REWEIGHT_ROUNDS):
        new = robust_weights(residuals, result.evaluation, loss)
        if np.max(np.abs(new - weights)) < WEIGHT_TOL:
            break
        weights = new
        result = solve(result, weights)
    for _ in range(FLAG_ROUNDS):
        flags = flag_outliers(residuals, result.evaluation, weights, loss, outlier_level)
        clean = (~flags.mask).astype(float)
        if np.array_equal(clean, weights):
            break
        weights = clean
        result = solve(result, weights)
    return result, weights, flags
