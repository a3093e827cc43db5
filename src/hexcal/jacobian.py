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

import numpy as np

from .frames import adjoint_inverse, pose_error
from .kinematics import forward_kinematics
from .model import Hexapod
from .parameters import ParameterSpec

__all__ = ["pose_jacobian", "leg_to_tool", "finite_difference_jacobian"]


def leg_to_tool(model: Hexapod, T_base_platform: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pose, the map from leg-length changes to the body twist of {D}.

    Returns ``G`` ``(N, 6, 6)`` with ``xi_D = G dL``, the unit leg vectors ``u`` ``(N, 6, 3)`` in
    {B} and the platform rotations ``R`` ``(N, 3, 3)``.
    """
    T = np.asarray(T_base_platform, dtype=float)
    R, t = T[:, :3, :3], T[:, :3, 3]
    ra = np.einsum("njk,ik->nij", R, model.platform_joints)
    legs = ra + t[:, None, :] - model.base_joints
    u = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    M = np.concatenate([u, np.cross(ra, u)], axis=-1)
    Minv = np.linalg.inv(M)  # mixed twist of {A} in {B} per unit leg-length change
    Rt = np.swapaxes(R, 1, 2)
    to_body = np.zeros((T.shape[0], 6, 6))
    to_body[:, :3, :3] = Rt
    to_body[:, 3:, 3:] = Rt
    G = adjoint_inverse(model.platform_tool) @ to_body @ Minv
    return G, u, R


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
    T = np.asarray(T_base_platform, dtype=float)
    n = T.shape[0]
    G, u, R = leg_to_tool(model, T)
    J = np.zeros((n, 6, spec.size))
    sl = spec.slices()
    J[:, :, sl["world_base"]] = adjoint_inverse(T @ model.platform_tool)
    legs = np.zeros((n, 6, 6, 7))  # pose row, leg, field
    legs[:, :, :, 0] = G  # leg offset: dL_i = d offset_i
    uR = np.einsum("nij,njk->nik", u, R)  # u_i^T R, the platform-joint row of J_s
    legs[:, :, :, 1:4] = -G[:, :, :, None] * uR[:, None, :, :]
    legs[:, :, :, 4:7] = G[:, :, :, None] * u[:, None, :, :]
    J[:, :, sl["legs"]] = legs.reshape(n, 6, 42)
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
