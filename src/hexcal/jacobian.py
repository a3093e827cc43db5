"""The error model: analytic identification Jacobian of the tool pose, and its finite-difference check.

For leg readings q and a parameter correction y, the forward kinematics gives a tool pose
``T_D^W(q, y)``. Its first-order change is a body twist of {D} (paper Eq. 19):
``T_D^W(q, y + dy) = T_D^W(q, y) . [Rot(dw), dt]`` with ``[dt, dw] = J(q) dy``.

``J`` is assembled as in the paper:

* leg geometry (Eq. 7-10): a change of leg length ``dL = J_s de_g`` moves the platform by the
  mixed twist ``[dt; dw] = M^-1 dL`` in {B} (``M`` from :func:`hexcal.kinematics.kinematic_jacobian`);
* model terms (:mod:`hexcal.terms`): the physical length solves ``L - sum delta = g q + o``, so
  offsets, gains and the term coefficients change it through
  ``dL = (d(g q + o) + basis dc) / (1 - delta'(L))`` for terms of the length alone; a term that
  depends on the pose (``d delta / dx = D``) couples the legs through the motion it causes:
  ``dL = A (d(g q + o) + basis dc)`` with ``A = (I - diag(delta') - D M^-1)^-1``, and a joint
  change ``dp`` moves the platform by ``M^-1 A ((I - diag(delta')) (-dlambda/dp) + d delta/dp) dp``
  (the last part the term's own dependence on the geometry at a fixed pose, e.g. the leg forces
  through ``M``; likewise for the frames);
* frames (Eq. 23-27): the twist of ``T_B^W`` reaches {D} through ``Ad(U^-1)``, ``U = T_A^B T_D^A``;
  the platform twist through ``Ad(V^-1)``, ``V = T_D^A``; the tool twist directly.

All quantities SI; columns follow :class:`hexcal.parameters.ParameterSpec` order.
"""

from __future__ import annotations

import numba
import numpy as np

from .frames import adjoint_inverse, pose_error, twist_derivative
from .kernels import invert6, leg_row
from .kinematics import BLOCK, forward_kinematics, run_batched
from .model import Hexapod
from .parameters import ParameterSpec
from .terms import TermContext, pose_kinematics

__all__ = ["pose_jacobian", "finite_difference_jacobian"]


@numba.njit(cache=True, nogil=True)
def _jacobian_one(base, plat, R, t, V, q, M, Minv, C, perm, e, col, u, uR, J, c_world, c_legs, c_tool, c_gain):
    """The core columns of one pose's Jacobian ``J`` (6, P), written at the given column offsets
    (``c_gain < 0``: no gain columns). ``M``, ``Minv``, ``C`` (6, 6), ``u``, ``uR`` (6, 3) are scratch.

    Explicit loops throughout: small matrix products inside a kernel would each call BLAS.
    """
    for i in range(6):
        _, u0, u1, u2 = leg_row(base, plat, R, t, i, M)
        u[i, 0], u[i, 1], u[i, 2] = u0, u1, u2
        for k in range(3):
            uR[i, k] = u0 * R[0, k] + u1 * R[1, k] + u2 * R[2, k]
    if not invert6(M, Minv, perm, e, col):
        J[:, :] = np.nan
        return
    # C = Ad(V^-1) . blkdiag(R^T, R^T) takes the mixed twist of {A} in {B} to the body twist of {D}.
    # With V = [RV, pV]: Ad(V^-1) = [RV^T, -RV^T [pV]x; 0, RV^T], and [pV]x w = pV x w.
    for i in range(3):
        for j in range(3):
            a = 0.0  # (RV^T R^T)_ij = sum_k RV_ki R_jk
            for k in range(3):
                a += V[k, i] * R[j, k]
            C[i, j] = a
            C[i + 3, j + 3] = a
            C[i + 3, j] = 0.0
        for j in range(3):
            # column j of [pV]x R^T is pV x (R^T e_j) = pV x R[j, :]
            w0 = V[1, 3] * R[j, 2] - V[2, 3] * R[j, 1]
            w1 = V[2, 3] * R[j, 0] - V[0, 3] * R[j, 2]
            w2 = V[0, 3] * R[j, 1] - V[1, 3] * R[j, 0]
            C[i, j + 3] = -(V[0, i] * w0 + V[1, i] * w1 + V[2, i] * w2)
    # G = C Minv: leg-length changes -> body twist of {D}; then the columns of J_s (Eq. 10)
    for r in range(6):
        for i in range(6):
            g = 0.0
            for k in range(6):
                g += C[r, k] * Minv[k, i]
            c = c_legs + 7 * i
            J[r, c] = g  # leg offset
            for k in range(3):
                J[r, c + 1 + k] = -g * uR[i, k]  # platform joint a_i: -u_i^T R
                J[r, c + 4 + k] = g * u[i, k]  # base joint b_i: u_i^T
            if c_gain >= 0:
                J[r, c_gain + i] = g * q[i]
    # Ad(U^-1) for U = T_A^B V: R_U = R RV, p_U = R pV + t; Ad(U^-1) = [R_U^T, -R_U^T [p_U]x; 0, R_U^T]
    p0 = R[0, 0] * V[0, 3] + R[0, 1] * V[1, 3] + R[0, 2] * V[2, 3] + t[0]
    p1 = R[1, 0] * V[0, 3] + R[1, 1] * V[1, 3] + R[1, 2] * V[2, 3] + t[1]
    p2 = R[2, 0] * V[0, 3] + R[2, 1] * V[1, 3] + R[2, 2] * V[2, 3] + t[2]
    for i in range(3):
        for j in range(3):
            a = 0.0  # (R_U^T)_ij = (R RV)_ji
            for k in range(3):
                a += R[j, k] * V[k, i]
            C[i, j] = a  # scratch: R_U^T
    for i in range(3):
        for j in range(3):
            J[i, c_world + j] = C[i, j]
            J[i + 3, c_world + j + 3] = C[i, j]
            J[i + 3, c_world + j] = 0.0
        # row i of -R_U^T [p_U]x: -(R_U^T)_i. (p_U x e_j)
        r0, r1, r2 = C[i, 0], C[i, 1], C[i, 2]
        J[i, c_world + 3] = -(r1 * p2 - r2 * p1)
        J[i, c_world + 4] = -(r2 * p0 - r0 * p2)
        J[i, c_world + 5] = -(r0 * p1 - r1 * p0)
    for i in range(6):
        for j in range(6):
            J[i, c_tool + j] = 1.0 if i == j else 0.0


@numba.njit(cache=True, nogil=True)
def _jacobian_range(start, stop, base, plat, T, V, q, J, c_world, c_legs, c_tool, c_gain):
    """:func:`_jacobian_one` for poses ``start..stop-1``, sharing scratch space."""
    M = np.empty((6, 6))
    Minv = np.empty((6, 6))
    C = np.empty((6, 6))
    perm = np.empty(6, dtype=np.int64)
    e = np.empty(6)
    col = np.empty(6)
    u = np.empty((6, 3))
    uR = np.empty((6, 3))
    for p in range(start, stop):
        _jacobian_one(base, plat, T[p, :3, :3], T[p, :3, 3], V, q[p], M, Minv, C, perm, e, col, u, uR, J[p],
                      c_world, c_legs, c_tool, c_gain)


@numba.njit(cache=True, parallel=True)
def _jacobian_parallel(base, plat, T, V, q, J, c_world, c_legs, c_tool, c_gain):
    """:func:`_jacobian_range` over blocks of poses on all cores."""
    n = T.shape[0]
    for b in numba.prange((n + BLOCK - 1) // BLOCK):
        _jacobian_range(b * BLOCK, min(n, (b + 1) * BLOCK), base, plat, T, V, q, J, c_world, c_legs, c_tool, c_gain)


def pose_jacobian(model: Hexapod, spec: ParameterSpec, T_base_platform: np.ndarray, readings: np.ndarray,
                  conditions=None) -> np.ndarray:
    """Identification Jacobian ``(N, 6, P)`` of the tool pose's body twist for parameters ``spec``.

    Parameters
    ----------
    model : Hexapod
        The model at which to linearise (its current parameter values).
    spec : ParameterSpec
        Columns of blocks other than the core ones (world_base, legs, platform_tool, gains) are
        left zero for the caller to fill.
    T_base_platform : ndarray, shape (N, 4, 4)
        Platform poses ``T_A^B`` solved by forward kinematics for ``readings``.
    readings : ndarray, shape (N, 6)
        Leg readings (needed for the encoder-gain columns).
    conditions : dict, optional
        The poses' operating conditions ``{column: (N,)}`` (:mod:`hexcal.terms`).
    """
    T = np.ascontiguousarray(T_base_platform, dtype=float)
    q = np.ascontiguousarray(np.broadcast_to(np.asarray(readings, dtype=float), (T.shape[0], 6)))
    n = T.shape[0]
    J = np.zeros((n, 6, spec.size))
    sl = spec.slices()
    c_gain = sl["gains"].start if "gains" in sl else -1
    run_batched(_jacobian_range, _jacobian_parallel, n, np.ascontiguousarray(model.base_joints),
                np.ascontiguousarray(model.platform_joints), T, np.ascontiguousarray(model.platform_tool), q, J,
                sl["world_base"].start, sl["legs"].start, sl["platform_tool"].start, c_gain)
    if model.pose_dependent:
        _coupled_term_columns(model, J, sl, q, T, conditions)
    elif model.leg_terms:
        _term_columns(model, J, sl, q, conditions)
    if len(model.leg_terms) < len(model.terms):
        _tool_term_columns(model, J, sl, conditions)
    return J


@numba.njit(cache=True, parallel=True)
def _left_multiply(A, J):
    """``J[k] = A[k] @ J[k]`` in place for ``A`` ``(N, 6, 6)`` and ``J`` ``(N, 6, P)`` (a batched
    matrix product without the temporaries, poses in parallel)."""
    for k in numba.prange(J.shape[0]):
        tmp = np.empty(6)
        for c in range(J.shape[2]):
            for i in range(6):
                s = 0.0
                for j in range(6):
                    s += A[k, i, j] * J[k, j, c]
                tmp[i] = s
            for i in range(6):
                J[k, i, c] = tmp[i]


def _tool_term_columns(model: Hexapod, J: np.ndarray, sl: dict, conditions) -> None:
    """With a pose correction (``T_D^W = ... T_D^A E``): every other column's twist of ``T_D^A`` is
    carried to the corrected tool frame by ``Ad(E^-1)``, and the correction's own columns are the
    body twist of its offset, ``twist_derivative . basis`` (in place)."""
    n = J.shape[0]
    E = model.tool_correction(conditions, n)
    _left_multiply(np.ascontiguousarray(adjoint_inverse(E)), J)
    ctx = TermContext(model, dict(conditions or {}))
    for term in model.terms:
        if term.acts_on_tool:
            D = twist_derivative(term.tool_twist(ctx, n))  # (n, 6, 6)
            m = term.tool_basis(ctx, n)  # (n, k)
            J[:, :, sl[term.name]] = (D[:, :, :, None] * m[:, None, None, :]).reshape(n, 6, -1)


def _term_columns(model: Hexapod, J: np.ndarray, sl: dict, q: np.ndarray, conditions) -> None:
    """Terms of the length alone: scale the offset and gain columns of ``J`` by
    ``dL / d(g q + o)`` and fill the coefficient columns (in place): each leg's length change
    reaches the pose through the offset column ``G_i`` (leg length -> body twist of {D})."""
    L = model.actual_lengths(q, conditions)
    d = model.length_slope(L, conditions)  # (N, 6)
    offsets = np.arange(sl["legs"].start, sl["legs"].stop, 7)
    G = J[:, :, offsets] * d[:, None, :]  # (N, 6 rows, 6 legs)
    J[:, :, offsets] = G
    if "gains" in sl:
        J[:, :, sl["gains"]] *= d[:, None, :]
    ctx = TermContext(model, dict(conditions or {}))
    for term in model.leg_terms:
        basis = term.basis(L, ctx)  # (N, 6, k)
        J[:, :, sl[term.name]] = (G[:, :, :, None] * basis[:, None, :, :]).reshape(len(q), 6, -1)


def _coupled_term_columns(model: Hexapod, J: np.ndarray, sl: dict, q: np.ndarray, T: np.ndarray, conditions) -> None:
    """With a pose-dependent term: every leg-length change reaches the pose through
    ``G A`` (``G`` the kernel's offset columns, ``A`` of the module docstring), the joint columns
    through ``G A (I - diag(delta'))`` (in place)."""
    n = len(q)
    ctx = TermContext(model, dict(conditions or {}), T)
    L = model.actual_lengths(q, conditions, T)
    slope = np.zeros((n, 6))
    D = np.zeros((n, 6, 6))
    for term in model.leg_terms:
        s = term.slope(L, ctx)
        slope = slope if s is None else slope + s
        D = D + term.pose_derivative(L, ctx) if term.pose_dependent else D
    A = np.linalg.inv(np.eye(6) - slope[:, :, None] * np.eye(6) - D @ pose_kinematics(ctx, inverse=True)["Minv"])
    offsets = np.arange(sl["legs"].start, sl["legs"].stop, 7)
    G = J[:, :, offsets] @ A  # (N, 6 rows, 6 legs)
    J[:, :, offsets] = G
    if "gains" in sl:
        J[:, :, sl["gains"]] = G * q[:, None, :]
    Gj = G * (1.0 - slope)[:, None, :]
    u = pose_kinematics(ctx)["u"]  # (N, 6, 3) in {B}
    uR = np.einsum("nij,njk->nik", u, T[:, :3, :3])  # u_i^T R, (N, 6, 3)
    for i in range(6):
        c = offsets[i]
        J[:, :, c + 1:c + 4] = -Gj[:, :, i, None] * uR[:, None, i, :]
        J[:, :, c + 4:c + 7] = Gj[:, :, i, None] * u[:, None, i, :]
    for term in model.leg_terms:
        basis = term.basis(L, ctx)
        J[:, :, sl[term.name]] = (G[:, :, :, None] * basis[:, None, :, :]).reshape(n, 6, -1)
        geometry = term.geometry_derivative(L, ctx) if term.pose_dependent else None
        if geometry is None:
            continue
        for i in range(6):  # the correction's dependence on the geometry at a fixed pose: G A d delta / dp
            c = offsets[i]
            J[:, :, c + 1:c + 4] += G @ geometry["platform_joints"][:, :, i, :]
            J[:, :, c + 4:c + 7] += G @ geometry["base_joints"][:, :, i, :]
        J[:, :, sl["world_base"]] += G @ geometry["world_base"]
        J[:, :, sl["platform_tool"]] += G @ geometry["platform_tool"]


def finite_difference_jacobian(
    model: Hexapod, spec: ParameterSpec, readings: np.ndarray, step: float = 1e-6, conditions=None
) -> np.ndarray:
    """Central-difference Jacobian ``(N, 6, P)`` of the tool pose body twist, through the full
    nonlinear forward kinematics. For tests and checks; the analytic one is :func:`pose_jacobian`."""
    readings = np.asarray(readings, dtype=float)
    base = forward_kinematics(model, readings, conditions=conditions)
    J = np.zeros((readings.shape[0], 6, spec.size))
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step
        plus = forward_kinematics(spec.apply(model, e), readings, base.platform, conditions=conditions).poses
        minus = forward_kinematics(spec.apply(model, -e), readings, base.platform, conditions=conditions).poses
        J[:, :, k] = (pose_error(base.poses, plus) - pose_error(base.poses, minus)) / (2 * step)
    return J
