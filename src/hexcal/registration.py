"""Two-step route for point targets: a rigid registration per pose, then a pose calibration.

With three or more (non-collinear) targets seen in a pose, their measured world positions give
that pose's ``T_D^W`` by a best-fit rigid registration (Kabsch, :func:`hexcal.frames.rigid_fit`).
The target constellation in {D} is first estimated from all poses together (generalised
Procrustes: register every pose onto the current shape, average the registered points, repeat),
then expressed in the nominal {D} frame
by a rigid fit onto the targets seen from the nominal model, so that the nominal ``T_D^A`` stays a
good start. Each registered pose gets its first-order covariance ``sigma^2 (A^T A)^-1`` (body
twist of {D}, ``A`` stacking ``[I, -[p_k]x]``), and the per-pose fit residuals serve as a quality
check. The registered poses are then calibrated like any full-pose data (:mod:`hexcal.identification`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import IdentificationError
from .frames import invert, rigid_fit, skew
from .measurements import PointMeasurements, PoseMeasurements

__all__ = ["Registration", "register_points"]


@dataclass(frozen=True, eq=False)
class Registration:
    """Registered poses and their fit quality.

    Attributes
    ----------
    measurements : PoseMeasurements
        Registered ``T_D^W`` per pose, with covariance ``(N, 6, 6)`` and the sessions.
    targets : ndarray, shape (K, 3)
        Estimated target constellation in {D}, m.
    rms : ndarray, shape (N,)
        Per-pose RMS distance between measured and registered target positions, m.
    chi2 : ndarray, shape (N,)
        Per-pose sum of squared fit residuals over ``sigma^2``; expected ``3 n_k - 6``.
    names : tuple of str
        Target names, in the order of ``targets``.
    """

    measurements: PoseMeasurements
    targets: np.ndarray
    rms: np.ndarray
    chi2: np.ndarray
    names: tuple = ()
    dof: np.ndarray | None = None

    def suspect(self, level: float = 1e-3) -> tuple:
        """Ids of poses whose registration misfit exceeds the ``1 - level`` chi-square quantile
        (``3 n_k - 6`` degrees of freedom): a target knocked or mis-assigned in that pose."""
        from scipy.stats import chi2

        dof = np.maximum(self.dof, 1)
        bad = (self.dof > 0) & (self.chi2 > chi2.isf(level, dof))
        return tuple(self.measurements.ids[i] for i in np.flatnonzero(bad))


def register_points(data: PointMeasurements, sigma: float, nominal_tool_poses: np.ndarray | None = None,
                    iterations: int = 5) -> Registration:
    """Register every pose of ``data`` (three or more targets each) and estimate the constellation.

    ``nominal_tool_poses`` ``(N, 4, 4)``, when given, are the nominal model's ``T_D^W``; the
    constellation is then expressed in that {D}.
    """
    n, K = len(data), len(data.targets)
    M = np.zeros((n, K, 3))
    seen = np.zeros((n, K))
    M[data.pose_index, data.target_index] = data.points
    seen[data.pose_index, data.target_index] = 1.0
    for i in np.flatnonzero(seen.sum(axis=1) < 3):
        raise IdentificationError(
            f"pose {data.ids[i]!r} has {int(seen[i].sum())} measured target(s): the registration route needs "
            "at least 3 per pose (use the direct route)"
        )
    c = np.sum(M * seen[..., None], axis=1) / seen.sum(axis=1)[:, None]
    # the rotation about a line through the targets is fixed by their spread off it: it must stand
    # well clear of the measurement noise (or the registered pose is noise about that axis)
    spread = np.linalg.svd((M - c[:, None]) * seen[..., None], compute_uv=False)
    for i in np.flatnonzero(spread[:, 1] < 10.0 * sigma + 1e-9):
        raise IdentificationError(
            f"pose {data.ids[i]!r}: its targets are (nearly) collinear: their spread off a common line, "
            f"{spread[i, 1]:.3g} m, is within 10 times the point noise ({sigma:.3g} m), so the pose cannot be "
            "registered (use the direct route, or place the targets off a line)")
    # initial shape: grow from the pose with the most targets
    shape = np.full((K, 3), np.nan)
    first = int(np.argmax(seen.sum(axis=1)))
    shape[seen[first] > 0] = M[first, seen[first] > 0]
    for _ in range(K):
        known = ~np.isnan(shape[:, 0])
        if known.all():
            break
        for i in range(n):
            have = (seen[i] > 0) & known
            new = (seen[i] > 0) & ~known
            if have.sum() >= 3 and new.any():
                T = invert(rigid_fit(shape[have], M[i, have]))
                shape[new] = M[i, new] @ T[:3, :3].T + T[:3, 3]
                known = ~np.isnan(shape[:, 0])
    if np.isnan(shape).any():
        raise IdentificationError("some targets are never seen together with three others: the constellation cannot be built")
    for _ in range(iterations):
        poses = rigid_fit(np.broadcast_to(shape, (n, K, 3)), M, seen)
        Ti = invert(poses)
        local = np.einsum("nij,nkj->nki", Ti[:, :3, :3], M) + Ti[:, None, :3, 3]
        shape = np.sum(local * seen[..., None], axis=0) / seen.sum(axis=0)[:, None]
    if nominal_tool_poses is not None:
        Tn = invert(nominal_tool_poses)
        local = np.einsum("nij,nkj->nki", Tn[:, :3, :3], M) + Tn[:, None, :3, 3]
        approx = np.sum(local * seen[..., None], axis=0) / seen.sum(axis=0)[:, None]
        G = rigid_fit(shape, approx)
        shape = shape @ G[:3, :3].T + G[:3, 3]
    poses = rigid_fit(np.broadcast_to(shape, (n, K, 3)), M, seen)
    e = (M - (np.einsum("nij,kj->nki", poses[:, :3, :3], shape) + poses[:, None, :3, 3])) * seen[..., None]
    sq = np.sum(e**2, axis=(1, 2))
    rms = np.sqrt(sq / seen.sum(axis=1))
    A = np.concatenate([np.broadcast_to(np.eye(3), (K, 3, 3)), -skew(shape)], axis=2)  # (K, 3, 6)
    info = np.einsum("nk,kai,kaj->nij", seen, A, A)
    cov = sigma**2 * np.linalg.inv(info)
    pm = PoseMeasurements(data.readings, poses, data.ids, data.sessions, cov, data.conditions)
    return Registration(pm, shape, rms, sq / sigma**2, data.targets, 3 * seen.sum(axis=1).astype(int) - 6)
