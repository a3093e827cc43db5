"""Gaussian priors on named parameters: a maximum a posteriori (MAP) fit.

A parameter the data barely see (a reading-nonlinearity coefficient on short strokes, an encoder
gain on a small workspace) can take what is known about it before the measurement: a value
``theta0`` and a standard deviation ``sigma``, e.g. from the build tolerances. The fit then adds
one whitened residual row per such parameter to the identification problem,

    r_prior = (theta0 - theta) / sigma,        d r_prior / d theta = -1 / sigma,

so that it minimises ``sum_k || W (x_k - J_k dy) ||^2 + sum_p ((theta_p - theta0_p) / sigma_p)^2``.
In the linear case the estimate is the Gaussian posterior mean ``(J^T W J + P)^-1 (J^T W x + P
theta0)`` with ``P = diag(sigma^-2)``, and the covariance the fit reports is the posterior
covariance ``(J^T W J + P)^-1``. ``theta`` is the parameter's value (:mod:`hexcal.parameters`:
joint coordinates, offsets, gains and coefficients absolute, frame twists relative to the nominal
frame); the prior of a frame twist acts on the twist of the nominal frame to the fitted one, to
first order.

A prior changes what the fit can report (:mod:`hexcal.identification.uncertainty`): the rank and
identifiability are those of the data alone (``rank_``, ``identifiable_``); directions the data
cannot see but the prior fixes are reported as determined by the prior (``prior_determined_``,
``prior_directions_``), never as identified; their standard deviations are the posterior ones,
essentially the prior's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GaussianPrior", "PriorRows"]


@dataclass(frozen=True, eq=False)
class GaussianPrior:
    """Independent Gaussian priors on named parameters (SI).

    Attributes
    ----------
    names : tuple of str, length K
        Parameter names (:attr:`hexcal.parameters.ParameterSpec.names`).
    sigma : ndarray, shape (K,)
        Standard deviations, SI (m, rad, m per reading unit), finite and positive.
    values : ndarray, shape (K,)
        Prior values of the parameters, SI; NaN for the value in the model the fit starts from
        (the nominal).
    source : str
        Where the prior comes from (a file name), for the record.

    Entries on parameters a fit does not have (a term it does not carry, a session it has not)
    are left out of that fit; :attr:`~hexcal.identification.Calibrator.prior_` lists those used.
    """

    names: tuple
    sigma: np.ndarray
    values: np.ndarray = None
    source: str = ""

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        sigma = np.array(self.sigma, dtype=float).reshape(-1)
        values = np.full(len(names), np.nan) if self.values is None else np.array(self.values, dtype=float).reshape(-1)
        if sigma.shape != (len(names),) or values.shape != (len(names),):
            raise ValueError(f"prior: expected one sigma and one value per name ({len(names)}), got "
                             f"{sigma.shape[0]} and {values.shape[0]}")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise ValueError(f"prior: parameter {dup!r} is given twice")
        bad = np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)))
        if bad.size:
            raise ValueError(f"prior: sigma of {names[bad[0]]!r} must be a finite positive number, "
                             f"got {sigma[bad[0]]!r}")
        if np.any(np.isinf(values)):
            raise ValueError("prior: values must be finite (NaN: the nominal value)")
        for name, v in (("sigma", sigma), ("values", values)):
            v.flags.writeable = False
            object.__setattr__(self, name, v)
        object.__setattr__(self, "names", names)

    def __len__(self) -> int:
        return len(self.names)


@dataclass(frozen=True, eq=False)
class PriorRows:
    """The prior's residual rows in one problem's parameters.

    Attributes
    ----------
    index : ndarray of int, shape (K,)
        Positions in the problem's parameter vector of the free parameters with a prior.
    mean : ndarray, shape (K,)
        Prior value as a correction from the problem's start (the nominal), SI.
    sigma : ndarray, shape (K,)
    reference : ndarray, shape (K,)
        The parameters' values in the start model, SI (to report the prior as values).
    """

    index: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray
    reference: np.ndarray

    @classmethod
    def resolve(cls, prior: GaussianPrior | None, spec, start, free: np.ndarray) -> "PriorRows":
        """The rows of ``prior`` for parameters ``spec`` starting at ``start`` (a
        :class:`~hexcal.parameters.CalibrationState`); fixed parameters and names the spec does
        not have take no row."""
        if prior is None or not len(prior):
            return cls(np.zeros(0, dtype=int), np.zeros(0), np.zeros(0), np.zeros(0))
        where = {n: k for k, n in enumerate(spec.names)}
        keep = [j for j, n in enumerate(prior.names) if n in where and free[where[n]]]
        index = np.array([where[prior.names[j]] for j in keep], dtype=int)
        reference = spec.reference_values(start)[index]
        values = prior.values[keep]
        mean = np.where(np.isnan(values), 0.0, values - reference)
        return cls(index, mean, prior.sigma[keep], reference)

    def __len__(self) -> int:
        return len(self.index)

    def residuals(self, correction: np.ndarray) -> np.ndarray:
        """``(theta0 - theta) / sigma`` ``(K,)`` for the correction ``(P,)`` from the start."""
        return (self.mean - correction[self.index]) / self.sigma

    def information(self, size: int) -> np.ndarray:
        """The prior's information ``diag(sigma^-2)`` on the ``size`` parameters, ``(size,)``."""
        out = np.zeros(size)
        out[self.index] = self.sigma**-2
        return out
