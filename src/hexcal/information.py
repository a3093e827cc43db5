"""Fisher information of calibration data: the weights, rank and pseudo-inverse that identification,
planning and accuracy prediction share.

Rows of the identification Jacobian are whitened by the measurement standard deviations
(:func:`sigma_weights`); the normal matrix ``A = J^T J`` of the whitened, column-scaled Jacobian is
split into its singular values and directions once (:func:`rank_split`), and the rank is the number
of singular values above ``rtol`` times the largest one.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["RANK_RTOL", "sigma_weights", "rank_split"]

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
