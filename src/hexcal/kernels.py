"""Batched 6x6 linear algebra in numpy, shared by forward kinematics, the identification Jacobian
and tolerance propagation.

The batch is stored *entry-major*: a stack of 6x6 matrices is an array ``(6, 6, N)``, so that each
entry is one contiguous ``(N,)`` vector and Gaussian elimination is a few dozen whole-array
operations, whatever N. (``numpy.linalg.solve`` on ``(N, 6, 6)`` calls LAPACK once per matrix and
reports neither a near-singular pivot nor the determinant's sign, which Newton's method needs.)
Callers process large batches in blocks of :data:`BLOCK` poses, small enough to stay in cache.
SI units throughout.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

__all__ = ["PIVOT_RTOL", "DIVERGED", "BLOCK", "LU6", "for_blocks", "lu_factor6", "lu_solve6", "rodrigues"]

#: A pivot below this fraction of the largest entry makes a 6x6 matrix singular (a singular pose).
PIVOT_RTOL = 1e-14
#: A leg-length residual above this (m) stops Newton's method as diverged.
DIVERGED = 1e6
#: Poses per block of the batched computations (entry vectors of 8,192 doubles stay in cache).
BLOCK = 8192



def for_blocks(n: int, work, block: int | None = None) -> list:
    """``[work(slice) for each block of range(n)]``, blocks of ``block`` (default :data:`BLOCK`), on
    one thread per core when there is more than one block (numpy releases the GIL inside its array
    operations; the blocks are independent, so the results do not depend on the split).

    The calling thread takes blocks too, beside one helper thread per further core."""
    size = block or BLOCK
    blocks = [slice(s, min(n, s + size)) for s in range(0, n, size)]
    workers = min(len(blocks), os.cpu_count() or 1)
    if workers <= 1:
        return [work(b) for b in blocks]
    results = [None] * len(blocks)
    order = iter(range(len(blocks)))  # shared by the threads: next() of a range iterator holds the GIL

    def drain():
        for k in order:
            results[k] = work(blocks[k])

    with ThreadPoolExecutor(workers - 1) as pool:
        helpers = [pool.submit(drain) for _ in range(workers - 1)]
        drain()
        for h in helpers:
            h.result()
    return results


def lu_solve6(M: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve ``M X = B`` for a batch, by Gaussian elimination with partial pivoting
    (:func:`lu_factor6`, then :meth:`LU6.solve`).

    Parameters
    ----------
    M : ndarray, shape (6, 6, N)
        The matrices, entry-major (``M[i, j]`` is entry (i, j) of every matrix). Not modified.
    B : ndarray, shape (6, K, N)
        K right-hand sides per matrix, entry-major.

    Returns
    -------
    X : ndarray, shape (6, K, N)
        The solutions; arbitrary where ``ok`` is False.
    ok : ndarray of bool, shape (N,)
        False where a pivot is at most :data:`PIVOT_RTOL` of the matrix's largest entry (a
        (near-)singular matrix, e.g. a singular pose for the kinematic Jacobian) or not finite.
    sign : ndarray, shape (N,)
        Sign of ``det M`` (+1 or -1; meaningful where ``ok``).
    """
    lu = lu_factor6(M)
    return lu.solve(B), lu.ok, lu.sign


@dataclass(frozen=True, eq=False)
class LU6:
    """The factorisation of a batch of 6x6 matrices by :func:`lu_factor6`, entry-major: it solves
    ``M X = B`` and ``M^T X = B`` without eliminating again.

    Attributes
    ----------
    rows : list of 6 ndarrays, shape (6, N)
        The rows of ``U`` (entries ``j >= i`` of row i; the others are left over).
    multipliers : list of 6 lists of ndarrays, shape (N,)
        ``multipliers[k][i - k - 1]``: what step k subtracted of row k from row i.
    pivots : list of 6 ndarrays of int, shape (N,)
        The row step k exchanged with row k (k itself for none).
    ok, sign : ndarray, shape (N,)
        As returned by :func:`lu_solve6`.
    """

    rows: list
    multipliers: list
    pivots: list
    ok: np.ndarray
    sign: np.ndarray

    def solve(self, B: np.ndarray) -> np.ndarray:
        """``X`` ``(6, K, N)`` with ``M X = B`` for right-hand sides ``B`` ``(6, K, N)``: the row
        exchanges and eliminations of the factorisation, in its order, then back substitution."""
        U, X = self.rows, list(np.array(B, dtype=float))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for k in range(6):
                for i in range(k + 1, 6):
                    _swap_rows(X, k, i, self.pivots[k] == i)
                for i, f in zip(range(k + 1, 6), self.multipliers[k]):
                    X[i] -= f * X[k]
            for i in range(5, -1, -1):
                for j in range(i + 1, 6):
                    X[i] -= U[i][j] * X[j]
                X[i] /= U[i][i]
        return np.stack(X)

    def solve_transposed(self, B: np.ndarray) -> np.ndarray:
        """``X`` ``(6, K, N)`` with ``M^T X = B``: with ``U = E_5 P_5 ... E_0 P_0 M`` (``P_k`` step k's
        row exchange, ``E_k`` its elimination), ``X = P_0 E_0^T ... P_5 E_5^T U^-T B``."""
        U, X = self.rows, list(np.array(B, dtype=float))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for i in range(6):  # U^T is lower triangular
                for j in range(i):
                    X[i] -= U[j][i] * X[j]
                X[i] /= U[i][i]
            for k in range(4, -1, -1):
                for i, f in zip(range(k + 1, 6), self.multipliers[k]):
                    X[k] -= f * X[i]
                for i in range(k + 1, 6):
                    _swap_rows(X, k, i, self.pivots[k] == i)
        return np.stack(X)


def lu_factor6(M: np.ndarray) -> LU6:
    """Gaussian elimination with partial pivoting of a batch of matrices ``M`` ``(6, 6, N)``
    (entry-major, not modified).

    Each matrix gets exactly the operations of textbook partial pivoting (the row of largest
    magnitude, the first of equals, becomes the pivot), so its factors depend on it alone, not on
    the batch it comes in. The rows are held as a list of ``(6, N)`` arrays: a swap that every
    matrix makes exchanges two list entries, one that some make exchanges the bits of their
    entries (:func:`_swap_rows`), and no data moves through fancy indexing."""
    A0 = np.array(M, dtype=float)
    n = A0.shape[2]
    scale = np.abs(A0.reshape(36, n)).max(axis=0)
    A = list(A0)  # rows (6, n): a row swap that every matrix makes is an exchange of two names
    ok = scale > 0.0
    odd = np.zeros(n, dtype=bool)  # the determinant's sign is negative
    multipliers, pivots = [], []
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for k in range(6):
            p = np.full(n, k)  # the first row of largest magnitude (argmax along a batch axis is slower)
            best = np.abs(A[k][k])
            for i in range(k + 1, 6):
                a = np.abs(A[i][k])
                p = np.where(a > best, i, p)
                np.maximum(best, a, out=best)
            for i in range(k + 1, 6):
                _swap_rows(A, k, i, p == i, k)
            odd ^= p != k
            piv = A[k][k]
            ok &= np.abs(piv) > PIVOT_RTOL * scale
            odd ^= piv < 0.0
            f = [A[i][k] / piv for i in range(k + 1, 6)]
            for i, fi in zip(range(k + 1, 6), f):  # columns before k are not needed again
                A[i][k + 1:] -= fi * A[k][k + 1:]
            multipliers.append(f)
            pivots.append(p)
    return LU6(A, multipliers, pivots, ok & np.isfinite(scale), np.where(odd, -1.0, 1.0))


def _swap_rows(rows: list, k: int, i: int, swap: np.ndarray, start: int = 0) -> None:
    """Exchange rows ``k`` and ``i`` of a list of entry-major rows (matrices' or right-hand
    sides') where ``swap`` ``(N,)``: the names when every matrix swaps, otherwise the bits of the
    selected entries (columns ``start..`` of the rows), by XOR, which moves the doubles exactly."""
    count = np.count_nonzero(swap)
    if count == swap.size:
        rows[k], rows[i] = rows[i], rows[k]
        return
    if not count:
        return
    bits = -swap.astype(np.int64)  # every bit set where a matrix swaps
    a, b = rows[k][start:].view(np.int64), rows[i][start:].view(np.int64)
    d = np.bitwise_xor(a, b)
    d &= bits
    a ^= d
    b ^= d


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([w]x)`` ``(3, 3, N)`` (entry-major) of rotation vectors ``w`` ``(3, N)``
    (rad), by Rodrigues' formula about the unit axis ``w / |w|`` (the identity for ``w = 0``)."""
    th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    turn = th > 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        k0, k1, k2 = w[0] / th, w[1] / th, w[2] / th
    s, c = np.sin(th), np.cos(th)
    v = 1.0 - c
    E = np.empty((3, 3) + th.shape)
    E[0, 0], E[0, 1], E[0, 2] = c + k0 * k0 * v, k0 * k1 * v - k2 * s, k0 * k2 * v + k1 * s
    E[1, 0], E[1, 1], E[1, 2] = k1 * k0 * v + k2 * s, c + k1 * k1 * v, k1 * k2 * v - k0 * s
    E[2, 0], E[2, 1], E[2, 2] = k2 * k0 * v - k1 * s, k2 * k1 * v + k0 * s, c + k2 * k2 * v
    if not turn.all():
        E[:, :, ~turn] = np.eye(3)[:, :, None]
    return E
