"""Fisher information of calibration data: the weights, rank and pseudo-inverse that identification,
planning and accuracy prediction share.

Rows of the identification Jacobian are whitened by the measurement standard deviations
(:func:`sigma_weights`); the normal matrix ``A = J^T J`` of the whitened, column-scaled Jacobian is
split into its singular values and directions once (:func:`rank_split`), and the rank is the number
of singular values above ``rtol`` times the largest one (:data:`RANK_RTOL`). Its pseudo-inverse on
that rank (:func:`pseudo_inverse`) is the Cramer-Rao covariance of the identifiable combinations;
a matrix known to be full rank (the gauge-reduced information of planning) is inverted by
Cholesky (:func:`spd_inverse`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["RANK_RTOL", "sigma_weights", "rank_split", "pseudo_inverse", "spd_inverse"]

#: A scaled singular value below this fraction of the largest one counts as zero.
RANK_RTOL = 1e-6


def sigma_weights(sigma_position: float, sigma_orientation: float) -> np.ndarray:
    """Row weights ``(6,)`` of a pose error ``[dx, dy, dz, rx, ry, rz]``: ``1/sigma`` (1/m, 1/rad)."""
    return 1.0 / np.repeat([sigma_position, sigma_orientation], 3)


def rank_split(A: np.ndarray, rtol: float = RANK_RTOL) -> tuple[np.ndarray, np.ndarray, int]:
    """Singular values ``s`` ``(P,)`` (descending), directions ``V`` ``(P, P)`` (columns) and rank of
    the symmetric positive semi-definite normal matrix ``A`` ``(P, P)`` = ``J^T J``.

    ``s`` are the singular values of ``J`` (square roots of ``A``'s eigenvalues, negative rounding
    clipped to 0); the rank counts ``s > rtol * s[0]``."""
    lam, V = scipy.linalg.eigh(A, driver="evr")  # LAPACK MRRR: far faster than numpy's on small multi-threaded problems
    lam, V = lam[::-1], V[:, ::-1]
    s = np.sqrt(np.clip(lam, 0.0, None))
    rank = int(np.sum(s > rtol * s[0])) if s[0] > 0 else 0
    return s, V, rank


def pseudo_inverse(A: np.ndarray, rtol: float = RANK_RTOL) -> tuple[np.ndarray, int]:
    """Pseudo-inverse ``(P, P)`` of the normal matrix ``A`` ``(P, P)`` on its rank (:func:`rank_split`),
    and that rank."""
    s, V, rank = rank_split(A, rtol)
    Vr = V[:, :rank]
    return (Vr / s[:rank] ** 2) @ Vr.T, rank


def spd_inverse(A: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric positive definite matrix ``(r, r)`` by Cholesky, or None when it is
    not (numerically) positive definite."""
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return None
    Li = np.linalg.inv(L)
    return Li.T @ Li
