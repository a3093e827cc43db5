"""The error model: analytic identification Jacobian of the tool pose, and its finite-difference check.

For leg readings q and a parameter correction y, the forward kinematics gives a tool pose
``T_D^W(q, y)``. Its first-order change is a body twist of {D} (paper Eq. 19):
``T_D^W(q, y + dy) = T_D^W(q, y) . [Rot(dw), dt]`` with ``[dt, dw] = J(q) dy``.

``J`` is assembled as in the paper:

* leg geometry (Eq. 7-10): a change of leg length ``dL = J_s de_g`` moves the platform by the
  mixed twist ``[dt; dw] = M^-1 dL`` in {B} (``M`` from :func:`hexcal.kinematics.kinematic_jacobian`);
* frames (Eq. 23-27): the twist of ``T_B^W`` reaches {D} through ``Ad(U^-1)``, ``U = T_A^B T_D^A``;
  the platform twist through ``Ad(V^-1)``, ``V = T_D^A``; the tool twist directly.

All quantities SI; columns follow :class:`hexcal.parameters.ParameterSpec` order.
"""

from __future__ import annotations

import numba
import numpy as np

from .frames import pose_error
from .kinematics import forward_kinematics, lu6, lu6_solve
from .model import Hexapod
from .parameters import ParameterSpec

__all__ = ["pose_jacobian", "leg_to_tool", "finite_difference_jacobian"]


@numba.njit(cache=True, nogil=True)
def _invert6(M, out, perm, e, col):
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
def _skew_into(v0, v1, v2, S):
    S[0, 0], S[0, 1], S[0, 2] = 0.0, -v2, v1
    S[1, 0], S[1, 1], S[1, 2] = v2, 0.0, -v0
    S[2, 0], S[2, 1], S[2, 2] = -v1, v0, 0.0


@numba.njit(cache=True, nogil=True)
def _pose_block(base, plat, R, t, RV, pV, SV, M, Minv, C, S, perm, e, col, G, u, uR, adU):
    """One pose of :func:`_pose_blocks`, with ``T_D^A = [RV, pV]`` and ``SV = [pV]x``; ``M``, ``Minv``, ``C`` (6, 6) and ``S``
    (3, 3) are scratch space."""
    for i in range(6):
        ra0 = R[0, 0] * plat[i, 0] + R[0, 1] * plat[i, 1] + R[0, 2] * plat[i, 2]
        ra1 = R[1, 0] * plat[i, 0] + R[1, 1] * plat[i, 1] + R[1, 2] * plat[i, 2]
        ra2 = R[2, 0] * plat[i, 0] + R[2, 1] * plat[i, 1] + R[2, 2] * plat[i, 2]
        l0, l1, l2 = ra0 + t[0] - base[i, 0], ra1 + t[1] - base[i, 1], ra2 + t[2] - base[i, 2]
        L = np.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
        u0, u1, u2 = l0 / L, l1 / L, l2 / L
        u[i, 0], u[i, 1], u[i, 2] = u0, u1, u2
        for k in range(3):
            uR[i, k] = u0 * R[0, k] + u1 * R[1, k] + u2 * R[2, k]
        M[i, 0], M[i, 1], M[i, 2] = u0, u1, u2
        M[i, 3] = ra1 * u2 - ra2 * u1
        M[i, 4] = ra2 * u0 - ra0 * u2
        M[i, 5] = ra0 * u1 - ra1 * u0
    if not _invert6(M, Minv, perm, e, col):
        G[:, :] = np.nan
        adU[:, :] = np.nan
        return
    # C = Ad(V^-1) . blkdiag(R^T, R^T), with Ad(V^-1) = [RV^T, -RV^T [pV]x; 0, RV^T]:
    # the mixed twist of {A} in {B} seen as the body twist of {D}
    A = RV.T @ R.T
    B = -(RV.T @ SV) @ R.T
    C[:, :] = 0.0
    C[:3, :3] = A
    C[3:, 3:] = A
    C[:3, 3:] = B
    G[:, :] = C @ Minv
    # Ad(U^-1) for U = T V: R_U = R RV, p_U = R pV + t
    RUt = (R @ RV).T
    pU = R @ pV + t
    _skew_into(pU[0], pU[1], pU[2], S)
    adU[:, :] = 0.0
    adU[:3, :3] = RUt
    adU[3:, 3:] = RUt
    adU[:3, 3:] = -(RUt @ S)


@numba.njit(cache=True, parallel=True)
def _pose_blocks(base, plat, T, V, G_out, u_out, uR_out, adU_out):
    """Per pose: ``G`` (leg-length change -> body twist of {D}), unit legs ``u``, rows ``u^T R``
    and ``Ad((T V)^-1)``, in blocks of poses sharing scratch space. Singular poses get NaN."""
    n = T.shape[0]
    RV = V[:3, :3].copy()
    pV = V[:3, 3].copy()
    SV = np.empty((3, 3))
    _skew_into(V[0, 3], V[1, 3], V[2, 3], SV)
    block = 256
    for b in numba.prange((n + block - 1) // block):
        M = np.empty((6, 6))
        Minv = np.empty((6, 6))
        C = np.empty((6, 6))
        S = np.empty((3, 3))
        perm = np.empty(6, dtype=np.int64)
        e = np.empty(6)
        col = np.empty(6)
        R = np.empty((3, 3))
        t = np.empty(3)
        for p in range(b * block, min(n, (b + 1) * block)):
            R[:, :] = T[p, :3, :3]
            t[:] = T[p, :3, 3]
            _pose_block(base, plat, R, t, RV, pV, SV, M, Minv, C, S, perm, e, col, G_out[p], u_out[p], uR_out[p], adU_out[p])


def leg_to_tool(model: Hexapod, T_base_platform: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pose, the map from leg-length changes to the body twist of {D}.

    Returns ``G`` ``(N, 6, 6)`` with ``xi_D = G dL``, the unit leg vectors ``u`` ``(N, 6, 3)`` in
    {B}, the rows ``u_i^T R`` ``(N, 6, 3)`` and ``Ad(U^-1)`` ``(N, 6, 6)`` with ``U = T_A^B T_D^A``.
    """
    T = np.ascontiguousarray(T_base_platform, dtype=float)
    n = T.shape[0]
    G, adU = np.empty((n, 6, 6)), np.empty((n, 6, 6))
    u, uR = np.empty((n, 6, 3)), np.empty((n, 6, 3))
    _pose_blocks(np.ascontiguousarray(model.base_joints), np.ascontiguousarray(model.platform_joints), T,
                 np.ascontiguousarray(model.platform_tool), G, u, uR, adU)
    return G, u, uR, adU


def pose_jacobian(model: Hexapod, spec: ParameterSpec, T_base_platform: np.ndarray, readings: np.ndarray) -> np.ndarray:
    """Identification Jacobian ``(N, 6, P)`` of the tool pose's body twist for parameters ``spec``.

    Parameters
    ----------
    model : Hexapod
        The model at which to linearise (its current parameter values).
    spec : ParameterSpec
    T_base_platform : ndarray, shape (N, 4, 4)
        Platform poses ``T_A^B`` solved by forward kinematics for ``readings``.
    readings : ndarray, shape (N, 6)
        Leg readings (needed for the encoder-gain columns).
    """
    G, u, uR, adU = leg_to_tool(model, T_base_platform)
    n = G.shape[0]
    J = np.zeros((n, 6, spec.size))
    sl = spec.slices()
    J[:, :, sl["world_base"]] = adU
    legs = J[:, :, sl["legs"]].reshape(n, 6, 6, 7)  # pose row, leg, field (a view into J)
    legs[..., 0] = G  # leg offset: dL_i = d offset_i
    legs[..., 1:4] = -G[..., None] * uR[:, None, :, :]  # platform joint: the -u_i^T R row of J_s
    legs[..., 4:7] = G[..., None] * u[:, None, :, :]  # base joint: the u_i^T row of J_s
    J[:, :, sl["platform_tool"]] = np.eye(6)
    if "gains" in sl:
        J[:, :, sl["gains"]] = G * np.asarray(readings, dtype=float)[:, None, :]
    return J


def finite_difference_jacobian(
    model: Hexapod, spec: ParameterSpec, readings: np.ndarray, step: float = 1e-6
) -> np.ndarray:
    """Central-difference Jacobian ``(N, 6, P)`` of the tool pose body twist, through the full
    nonlinear forward kinematics. For tests and checks; the analytic one is :func:`pose_jacobian`."""
    readings = np.asarray(readings, dtype=float)
    base = forward_kinematics(model, readings)
    J = np.zeros((readings.shape[0], 6, spec.size))
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step
        plus = forward_kinematics(spec.apply(model, e), readings, base.platform).poses
        minus = forward_kinematics(spec.apply(model, -e), readings, base.platform).poses
        J[:, :, k] = (pose_error(base.poses, plus) - pose_error(base.poses, minus)) / (2 * step)
    return J
