"""Small compiled primitives shared by the batch kernels (numba, ``nogil``, no allocation).

Forward kinematics (:mod:`hexcal.kinematics`), the identification Jacobian
(:mod:`hexcal.jacobian`) and tolerance propagation (:mod:`hexcal.accuracy`) are loops over poses
built from these: a 6x6 LU with partial pivoting (:func:`lu6`, :func:`lu6_solve`, :func:`det_sign`,
:func:`invert6`), one row of the kinematic Jacobian (:func:`leg_row`), Newton's method for one pose
(:func:`fk_one`), and 6x6 products and adjoints (:func:`matmul6`, :func:`adjoint_inverse6`).
Arrays are written into caller-owned scratch space; SI units.

numba's on-disk cache (``cache=True``) of a kernel does not notice a change in a primitive it
calls from another module: after editing this file, delete the ``*.nbi`` / ``*.nbc`` files under
``src/hexcal/__pycache__`` (a fresh install has none).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["PIVOT_RTOL", "DIVERGED", "lu6", "lu6_solve", "det_sign", "invert6", "leg_row", "fk_one", "matmul6",
           "adjoint_inverse6"]

#: A pivot below this fraction of the largest entry makes a 6x6 matrix singular (a singular pose).
PIVOT_RTOL = 1e-14
#: A leg-length residual above this (m) stops Newton's method as diverged.
DIVERGED = 1e6


@numba.njit(cache=True, fastmath=False, nogil=True)
def lu6(M, perm):
    """LU factorisation of a 6x6 matrix with partial pivoting, in place (``perm`` receives the row
    order). Returns False when a pivot is below :data:`PIVOT_RTOL` of the largest entry: a (near-)singular
    matrix, i.e. a singular pose for the kinematic Jacobian."""
    scale = 0.0
    for i in range(6):
        perm[i] = i
        for j in range(6):
            scale = max(scale, abs(M[i, j]))
    if scale == 0.0:
        return False
    for k in range(6):
        p = k
        for i in range(k + 1, 6):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if abs(M[p, k]) <= PIVOT_RTOL * scale:
            return False
        if p != k:
            for j in range(6):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            perm[k], perm[p] = perm[p], perm[k]
        for i in range(k + 1, 6):
            f = M[i, k] / M[k, k]
            M[i, k] = f
            for j in range(k + 1, 6):
                M[i, j] -= f * M[k, j]
    return True


@numba.njit(cache=True, fastmath=False, nogil=True)
def lu6_solve(LU, perm, rhs, out):
    """Solve ``M x = rhs`` (6,) from the factors of :func:`lu6`; ``out`` receives x."""
    for i in range(6):
        s = rhs[perm[i]]
        for j in range(i):
            s -= LU[i, j] * out[j]
        out[i] = s
    for i in range(5, -1, -1):
        s = out[i]
        for j in range(i + 1, 6):
            s -= LU[i, j] * out[j]
        out[i] = s / LU[i, i]


@numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def leg_row(base, plat, R, t, i, M):
    """Leg i at the platform pose ``[R, t]``: writes row i of the kinematic Jacobian ``M``,
    ``[u_i, (R a_i) x u_i]``, and returns the joint-to-joint length and the unit leg vector."""
    ra0 = R[0, 0] * plat[i, 0] + R[0, 1] * plat[i, 1] + R[0, 2] * plat[i, 2]
    ra1 = R[1, 0] * plat[i, 0] + R[1, 1] * plat[i, 1] + R[1, 2] * plat[i, 2]
    ra2 = R[2, 0] * plat[i, 0] + R[2, 1] * plat[i, 1] + R[2, 2] * plat[i, 2]
    l0, l1, l2 = ra0 + t[0] - base[i, 0], ra1 + t[1] - base[i, 1], ra2 + t[2] - base[i, 2]
    L = np.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
    u0, u1, u2 = l0 / L, l1 / L, l2 / L  # a zero-length leg gives NaN: never converged, never returned
    M[i, 0], M[i, 1], M[i, 2] = u0, u1, u2
    M[i, 3] = ra1 * u2 - ra2 * u1
    M[i, 4] = ra2 * u0 - ra0 * u2
    M[i, 5] = ra0 * u1 - ra1 * u0
    return L, u0, u1, u2


@numba.njit(cache=True, nogil=True)
def det_sign(LU, perm):
    """Sign of the determinant of the matrix factored by :func:`lu6`."""
    sign = 1.0
    for i in range(6):
        if LU[i, i] < 0.0:
            sign = -sign
    for i in range(6):  # parity of the row permutation: its number of inversions
        for j in range(i + 1, 6):
            if perm[i] > perm[j]:
                sign = -sign
    return sign


@numba.njit(cache=True, fastmath=False, nogil=True)
def fk_one(base, plat, lengths, R, t, tol, max_iter, M, f, dx, perm):
    """Newton iterations for one pose; ``R`` (3, 3) and ``t`` (3,) are updated in place.

    Returns (converged, iterations, largest leg residual). A solution whose kinematic Jacobian
    has the other determinant sign than at the starting guess lies across a singularity, in
    another assembly mode: it is reported as not converged rather than returned.
    """
    worst = np.inf
    it = 0
    start_sign = 0.0
    while it < max_iter:
        it += 1
        worst = 0.0
        for i in range(6):
            L = leg_row(base, plat, R, t, i, M)[0]
            f[i] = lengths[i] - L
            if not np.isfinite(f[i]):  # a NaN leg length or reading: max() below would drop it
                return False, it, np.inf
            worst = max(worst, abs(f[i]))
        if not np.isfinite(worst) or worst > DIVERGED:
            return False, it, worst
        if not lu6(M, perm):
            return False, it, worst
        sign = det_sign(M, perm)
        if start_sign == 0.0:
            start_sign = sign
        if worst <= tol and sign != start_sign:
            return False, it, worst  # converged into another assembly mode
        lu6_solve(M, perm, f, dx)
        t[0] += dx[0]
        t[1] += dx[1]
        t[2] += dx[2]
        # R <- exp([w]x) R, by Rodrigues' formula
        w0, w1, w2 = dx[3], dx[4], dx[5]
        th = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if th > 0.0:
            k0, k1, k2 = w0 / th, w1 / th, w2 / th
            s, c = np.sin(th), np.cos(th)
            v = 1.0 - c
            e00, e01, e02 = c + k0 * k0 * v, k0 * k1 * v - k2 * s, k0 * k2 * v + k1 * s
            e10, e11, e12 = k1 * k0 * v + k2 * s, c + k1 * k1 * v, k1 * k2 * v - k0 * s
            e20, e21, e22 = k2 * k0 * v - k1 * s, k2 * k1 * v + k0 * s, c + k2 * k2 * v
            for j in range(3):
                r0, r1, r2 = R[0, j], R[1, j], R[2, j]
                R[0, j] = e00 * r0 + e01 * r1 + e02 * r2
                R[1, j] = e10 * r0 + e11 * r1 + e12 * r2
                R[2, j] = e20 * r0 + e21 * r1 + e22 * r2
        if worst <= tol:
            # the step just applied polishes the solution to rounding level
            return True, it, worst
    return False, it, worst


@numba.njit(cache=True, nogil=True)
def invert6(M, out, perm, e, col):
    """Inverse of a 6x6 matrix (``M`` is overwritten by its LU factors); False when singular."""
    if not lu6(M, perm):
        return False
    for j in range(6):
        e[:] = 0.0
        e[j] = 1.0
        lu6_solve(M, perm, e, col)
        for i in range(6):
            out[i, j] = col[i]
    return True


@numba.njit(cache=True, nogil=True)
def matmul6(A, B, out):
    """``out = A @ B`` of 6x6 matrices, by explicit loops (no BLAS call inside a kernel)."""
    for r in range(6):
        for s in range(6):
            acc = 0.0
            for k in range(6):
                acc += A[r, k] * B[k, s]
            out[r, s] = acc


@numba.njit(cache=True, nogil=True)
def adjoint_inverse6(Rm, p, out):
    """``Ad(T^-1) = [[R^T, -R^T [p]x], [0, R^T]]`` of ``T = [R, p]`` into ``out`` (6, 6)."""
    out[:, :] = 0.0
    for r in range(3):
        for s in range(3):
            out[r, s] = Rm[s, r]
            out[3 + r, 3 + s] = Rm[s, r]
    # (R^T [p]x)[r, s] = R[:, r] . (p x e_s) = (R[:, r] x p)[s]
    for r in range(3):
        c0, c1, c2 = Rm[0, r], Rm[1, r], Rm[2, r]
        out[r, 3] = -(c1 * p[2] - c2 * p[1])
        out[r, 4] = -(c2 * p[0] - c0 * p[2])
        out[r, 5] = -(c0 * p[1] - c1 * p[0])
