"""Normal equations of a calibration problem, assembled in blocks of poses.

The solvers and the uncertainty analysis work with the whitened Jacobian ``J`` of the free
parameters, columns divided by ``scale`` (unit norm where the iterations start, so units do not
matter) and rows weighted by their pose's robust weight ``w``: ``A = Js^T Js`` and ``g = Js^T r``.
They are summed over blocks of :data:`CHUNK` poses, so memory stays bounded for any number of
poses. :class:`NormalEquations` keeps the last assembly (an explicit :class:`NormalCache`): the
solver's final iteration and the covariance share it. A Gaussian prior (:mod:`.prior`) adds its
rows ``(theta0 - theta) / sigma``: ``sigma^-2`` on the diagonal of ``A``, its residuals to ``g``
and to the cost.
"""

from __future__ import annotations

import numpy as np

from ..parameters import CalibrationState, ParameterSpec
from ..residuals import Evaluation
from .prior import PriorRows

__all__ = ["CHUNK", "weighted_cost", "NormalCache", "NormalEquations"]

CHUNK = 4096  # poses per block when assembling normal equations (bounds memory)


def weighted_cost(residuals, ev: Evaluation, weights: np.ndarray) -> float:
    """Weighted sum of squared whitened residuals, ``sum_rows w r^2`` (per-pose ``weights`` ``(N,)``)."""
    return float(np.sum(weights[residuals.group] * ev.r**2))


class NormalCache:
    """The last normal equations ``(A, g)`` assembled, keyed by the identity of the state and the
    weights they were assembled at (both are never modified in place)."""

    def __init__(self):
        self._key = None
        self._value = None

    def get(self, state, weights):
        """``(A, g)`` when assembled at this very ``state`` and ``weights``, else None."""
        if self._key is not None and self._key[0] is state and self._key[1] is weights:
            return self._value
        return None

    def put(self, state, weights, A: np.ndarray, g: np.ndarray) -> None:
        self._key, self._value = (state, weights), (A, g)


class NormalEquations:
    """``A`` ``(F, F)`` and ``g`` ``(F,)`` of a residual problem's ``F`` free parameters.

    Parameters
    ----------
    residuals : PoseResiduals, LegResiduals or PointResiduals
    spec : ParameterSpec
    free : ndarray of bool, shape (P,)
    scale : ndarray, shape (F,), optional
        Column scaling (default 1: unscaled; see :meth:`rescaled`).
    prior : PriorRows, optional
        Prior rows on some free parameters (default none).
    start : CalibrationState, optional
        The state the prior's corrections are counted from (needed with a prior).
    """

    def __init__(self, residuals, spec: ParameterSpec, free: np.ndarray, scale: np.ndarray | None = None,
                 prior: PriorRows | None = None, start: CalibrationState | None = None):
        self.residuals, self.spec, self.free = residuals, spec, free
        self.scale = np.ones(int(free.sum())) if scale is None else scale
        self.prior = prior if prior is not None and len(prior) else None
        self.start = start
        if self.prior is not None and start is None:
            raise ValueError("normal equations with a prior need the start state")
        self.cache = NormalCache()

    @classmethod
    def rescaled(cls, residuals, spec, free, state: CalibrationState, ev: Evaluation, weights,
                 prior: PriorRows | None = None, start: CalibrationState | None = None) -> "NormalEquations":
        """Normal equations with unit-norm scaled columns at ``state``, for the whole fit; the
        unscaled equations assembled on the way are cached, rescaled, for the first iteration.
        The scale is that of the data's columns (a column the data do not see at all takes the
        prior's ``1 / sigma``), so the rank of the data is decided as without a prior."""
        unscaled = cls(residuals, spec, free, prior=prior, start=start)
        A, g = unscaled(state, ev, weights)
        scale = np.sqrt(np.clip(np.diag(A) - unscaled.prior_information(), 0.0, None))
        scale[scale == 0] = np.sqrt(unscaled.prior_information()[scale == 0])
        scale[scale == 0] = 1.0
        out = cls(residuals, spec, free, scale, prior, start)
        out.cache.put(state, weights, A / np.outer(scale, scale), g / scale)
        return out

    def prior_information(self) -> np.ndarray:
        """The prior's share of the diagonal of ``A`` ``(F,)`` (scaled free coordinates; zeros
        without a prior)."""
        if self.prior is None:
            return np.zeros(int(self.free.sum()))
        return self.prior.information(self.spec.size)[self.free] / self.scale**2

    def prior_residuals(self, state: CalibrationState) -> np.ndarray:
        """The prior's rows ``(theta0 - theta) / sigma`` ``(K,)`` at ``state`` (empty without a prior)."""
        if self.prior is None:
            return np.zeros(0)
        return self.prior.residuals(self.spec.difference(self.start, state))

    def __call__(self, state: CalibrationState, ev: Evaluation, weights: np.ndarray):
        """``(A, g)`` at ``state`` (residuals ``ev``), rows weighted by the per-pose ``weights`` ``(N,)``."""
        cached = self.cache.get(state, weights)
        if cached is not None:
            return cached
        problem, free, scale = self.residuals, self.free, self.scale
        P = int(free.sum())
        A = np.zeros((P, P))
        g = np.zeros(P)
        for s in range(0, problem.n, CHUNK):
            rows = problem.rows(s, s + CHUNK)
            sw = np.sqrt(weights[problem.group[rows]])
            J = problem.jacobian(self.spec, state, ev, s, s + CHUNK)
            J = J if free.all() else J[:, free]
            J *= sw[:, None] / scale  # a fresh array: scaled in place
            A += J.T @ J
            g += J.T @ (ev.r[rows] * sw)
        if self.prior is not None:  # rows (theta0 - theta) / sigma: Jacobian 1 / sigma on their columns
            info = self.prior.information(self.spec.size)
            rhs = np.zeros(self.spec.size)
            rhs[self.prior.index] = self.prior_residuals(state) / self.prior.sigma
            A[np.diag_indices(P)] += info[free] / scale**2
            g += rhs[free] / scale
        self.cache.put(state, weights, A, g)
        return A, g

    def cost(self, state: CalibrationState, ev: Evaluation, weights: np.ndarray) -> float:
        """:func:`weighted_cost` of the residuals ``ev`` at ``state``, plus the prior's rows."""
        return weighted_cost(self.residuals, ev, weights) + float(np.sum(self.prior_residuals(state) ** 2))

    def correction(self, z: np.ndarray) -> np.ndarray:
        """The parameter correction ``(P,)`` of a step ``z`` ``(F,)`` in scaled free coordinates."""
        dy = np.zeros(self.spec.size)
        dy[self.free] = z / self.scale
        return dy

    def to_parameters(self) -> np.ndarray:
        """``D`` ``(P, F)``: scaled free coordinates to parameter units (zero rows for fixed ones)."""
        free = self.free
        D = np.zeros((self.spec.size, int(free.sum())))
        D[np.flatnonzero(free), np.arange(int(free.sum()))] = 1.0 / self.scale
        return D
