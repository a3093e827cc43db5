"""SE(3) helpers: homogeneous transforms, small-motion twists and pose errors.

Conventions (see ``docs/conventions.md``):

* A transform ``T_a_b`` (shape ``(4, 4)`` or ``(N, 4, 4)``) maps coordinates in
  frame {b} to frame {a}: ``p_a = T_a_b @ p_b``. Compose by ``T_a_c = T_a_b @ T_b_c``.
* Inside hexcal every length is in metres and every angle in radians.
* A *twist* ``xi = [v, w]`` (shape ``(..., 6)``) is a small rigid motion expressed
  in the moving frame's own axes, as in the seed paper's Eq. 13-14:
  ``T_perturbed = T @ twist_transform(xi)``.
* Euler sequences follow ``scipy.spatial.transform.Rotation.from_euler``: lower
  case letters are extrinsic (fixed axes), upper case are intrinsic (moving axes).
  They exist only at file boundaries; this module converts them once.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "skew",
    "twist_derivative",
    "make_transform",
    "invert",
    "transform_from_vector",
    "vector_from_transform",
    "twist_transform",
    "twist_from_transform",
    "adjoint_inverse",
    "pose_error",
    "rotvec_from_matrix",
    "position_orientation_errors",
    "check_euler",
    "nearest_rotation",
    "rigid_fit",
    "euler_matrix",
]


def skew(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices ``[v]x`` of vectors ``v`` (shape ``(..., 3)`` -> ``(..., 3, 3)``)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Homogeneous transforms from rotation matrices ``(..., 3, 3)`` and translations ``(..., 3)``."""
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)``, using ``R^T`` rather than a general inverse."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3, None])[..., 0])


def check_euler(seq: str) -> str:
    """Validate a scipy Euler sequence (three of x/y/z, all lower or all upper case)."""
    if (
        not isinstance(seq, str)
        or len(seq) != 3
        or not (set(seq) <= set("xyz") or set(seq) <= set("XYZ"))
        or seq[0] == seq[1]
        or seq[1] == seq[2]
    ):
        raise ValueError(
            f"unknown euler sequence {seq!r}: expected three of x, y, z, all lower case "
            "(extrinsic) or all upper case (intrinsic), with no axis twice in a row, e.g. 'xyz' or 'ZYX'"
        )
    return seq


def euler_matrix(euler: str, angles) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of Euler angles ``(..., 3)`` (radians) in the sequence
    ``euler``, as ``Rotation.from_euler(euler, angles).as_matrix()``: lower case extrinsic (``"xyz"``
    is ``Rz(a3) Ry(a2) Rx(a1)``), upper case intrinsic (``"XYZ"`` is ``Rx(a1) Ry(a2) Rz(a3)``).
    Closed form, a batch at a time: a million trajectory rows convert in milliseconds."""
    angles = np.asarray(angles, dtype=float)
    mats = []
    for n, axis in enumerate(check_euler(euler).lower()):
        i = "xyz".index(axis)
        j, k = (i + 1) % 3, (i + 2) % 3
        c, s = np.cos(angles[..., n]), np.sin(angles[..., n])
        R = np.zeros(angles.shape[:-1] + (3, 3))
        R[..., i, i] = 1.0
        R[..., j, j] = R[..., k, k] = c
        R[..., j, k], R[..., k, j] = -s, s
        mats.append(R)
    return mats[2] @ mats[1] @ mats[0] if euler.islower() else mats[0] @ mats[1] @ mats[2]


def transform_from_vector(vector: np.ndarray, euler: str = "xyz") -> np.ndarray:
    """Transforms from ``[x, y, z, a1, a2, a3]`` rows (SI, radians) in Euler sequence ``euler``.

    ``vector`` has shape ``(6,)`` or ``(N, 6)``; the result is ``(4, 4)`` or ``(N, 4, 4)``.
    """
    vector = np.asarray(vector, dtype=float)
    return make_transform(euler_matrix(euler, vector[..., 3:6]), vector[..., :3])


def vector_from_transform(T: np.ndarray, euler: str = "xyz") -> np.ndarray:
    """``[x, y, z, a1, a2, a3]`` rows (SI, radians) of transforms ``(..., 4, 4)``, inverse of
    :func:`transform_from_vector`."""
    from scipy.spatial.transform import Rotation  # here: importing scipy.spatial costs a command's start-up

    T = np.asarray(T, dtype=float)
    angles = Rotation.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).as_euler(check_euler(euler))
    return np.concatenate([T[..., :3, 3], angles.reshape(T.shape[:-2] + (3,))], axis=-1)


def _rotvec_matrix(rotvec: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rotvec = np.asarray(rotvec, dtype=float)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(rotvec.shape[:-1] + (3, 3))


def twist_transform(xi: np.ndarray) -> np.ndarray:
    """Small-motion transform of twists ``xi = [d, delta]`` (``(..., 6)``): ``[Rot(delta), d]``.

    To first order this is the paper's ``I + deltaT`` (Eq. 14); it is exactly invertible by
    :func:`twist_from_transform`, so parameter vectors map one-to-one to models.
    """
    xi = np.asarray(xi, dtype=float)
    return make_transform(_rotvec_matrix(xi[..., 3:6]), xi[..., :3])


def twist_derivative(xi: np.ndarray) -> np.ndarray:
    """``(N, 6, 6)``: the body twist of ``twist_transform(xi)`` for a change ``dxi`` of twists
    ``xi`` ``(N, 6)``, ``[Rot(delta)^T dd; J_r(delta) ddelta]`` (``J_r`` the rotation vector's right
    Jacobian: ``Rot(delta)^T Rot(delta + ddelta) = Rot(J_r ddelta)`` to first order)."""
    xi = np.asarray(xi, dtype=float)
    w = xi[:, 3:]
    theta = np.linalg.norm(w, axis=-1)[:, None, None]
    W = skew(w)
    small = theta < 1e-4  # series: the closed forms lose digits near 0
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(t)) / t**2)
    b = np.where(small, 1 / 6 - theta**2 / 120, (t - np.sin(t)) / t**3)
    out = np.zeros((len(xi), 6, 6))
    out[:, :3, :3] = np.swapaxes(_rotvec_matrix(w), 1, 2)
    out[:, 3:, 3:] = np.eye(3) - a * W + b * (W @ W)
    return out


def twist_from_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`twist_transform`: ``[t, rotvec(R)]`` of transforms ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], rotvec_from_matrix(T[..., :3, :3])], axis=-1)


def adjoint_inverse(T: np.ndarray) -> np.ndarray:
    """Matrices ``Ad(T^-1)`` (``(..., 6, 6)``) that carry a body twist of frame {a} to the body
    twist of frame {b} rigidly attached by ``T = T_a_b``.

    ``Ad(T^-1) [v; w] = [R^T (v + w x p); R^T w]`` with ``T = [R, p]``: the paper's ``[R_u C_u; 0 R_u]``
    blocks of Eq. 26.
    """
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = Rt
    out[..., 3:, 3:] = Rt
    out[..., :3, 3:] = -Rt @ skew(T[..., :3, 3])
    return out


def pose_error(T_predicted: np.ndarray, T_measured: np.ndarray) -> np.ndarray:
    """Body-frame pose errors ``[R_p^T (t_m - t_p), rotvec(R_p^T R_m)]`` (``(..., 6)``, m and rad).

    This is the paper's error vector ``x = [d, delta]`` (Eq. 19): the motion, in the predicted
    frame's own axes, that takes the predicted pose onto the measured one.
    """
    T_predicted = np.asarray(T_predicted, dtype=float)
    T_measured = np.asarray(T_measured, dtype=float)
    Rpt = np.swapaxes(T_predicted[..., :3, :3], -1, -2)
    dt = (Rpt @ (T_measured[..., :3, 3] - T_predicted[..., :3, 3])[..., None])[..., 0]
    dR = Rpt @ T_measured[..., :3, :3]
    return np.concatenate([dt, rotvec_from_matrix(dR)], axis=-1)


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of rotation matrices ``(..., 3, 3)``.

    ``theta = atan2(|v|, (tr R - 1) / 2)`` with ``v = vee(R - R^T) / 2`` is accurate to rounding
    for small angles; rotations beyond 150 deg, where ``v`` loses precision, go through scipy.
    """
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = np.linalg.norm(v, axis=-1)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    theta = np.arctan2(s, c)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(s > 1e-30, theta / s, 1.0)
    out = v * factor[..., None]
    wide = c < np.cos(np.radians(150.0))
    if np.any(wide):
        from scipy.spatial.transform import Rotation

        out[wide] = Rotation.from_matrix(R[wide]).as_rotvec()
    return out


def position_orientation_errors(T_predicted: np.ndarray, T_measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose position error ``||t_m - t_p||`` (m) and orientation error, the angle of
    ``R_p^T R_m`` (rad). Shapes ``(...)`` each."""
    e = pose_error(T_predicted, T_measured)
    return np.linalg.norm(e[..., :3], axis=-1), np.linalg.norm(e[..., 3:], axis=-1)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotations ``(..., 3, 3)`` nearest to matrices ``M`` ``(..., 3, 3)`` in the Frobenius norm
    (the orthogonal polar factor, reflection removed): ``argmax_R trace(R^T M)``."""
    U, _, Vt = np.linalg.svd(M)
    d = np.linalg.det(U @ Vt)
    D = np.zeros(np.shape(d) + (3, 3))
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    return U @ D @ Vt


def rigid_fit(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rigid transforms ``G`` with ``G @ source_k ~ target_k`` (Kabsch).

    ``source`` and ``target`` are points ``(K, 3)`` (one fit, ``G`` ``(4, 4)``) or ``(N, K, 3)``
    (one fit per row, ``G`` ``(N, 4, 4)``); ``weights`` ``(K,)`` or ``(N, K)`` counts point k with
    that weight (0 = absent; default all 1). Minimises ``sum_k w_k |R s_k + t - t_k|^2``: the
    rotation is the nearest one to the weighted correlation of the centred points."""
    source, target = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    w = np.ones(source.shape[:-1]) if weights is None else np.asarray(weights, dtype=float)
    tot = np.sum(w, axis=-1)[..., None]
    cs = np.sum(w[..., None] * source, axis=-2) / tot
    ct = np.sum(w[..., None] * target, axis=-2) / tot
    C = np.einsum("...ki,...kj->...ij", w[..., None] * (target - ct[..., None, :]), source - cs[..., None, :])
    R = nearest_rotation(C)
    return make_transform(R, ct - np.einsum("...ij,...j->...i", R, cs))
