"""Predicted calibration accuracy: the information a pose set carries about the parameters, and
the pose uncertainty it leaves.

The identification Jacobian ``J`` (:func:`hexcal.jacobian.pose_jacobian`, ``(N, 6, P)``, SI) is
prepared once per model and workspace (:class:`InformationModel`):

1. rows are weighted by ``1 / sigma`` (:func:`hexcal.information.sigma_weights`), so a row is a
   measurement in units of its noise;
2. columns are scaled to unit RMS norm per pose *over a reference sample of poses* (a uniform
   sample of the feasible workspace in planning: ``scale_j = ||J_w[:, :, j]|| / sqrt(K)``), the same
   scaling for every pose set, so sets can be compared;
3. the 12 exact gauge directions (:func:`hexcal.identification.gauge_directions`: rigid motions of
   {B} against the base joints and of {D} against the platform joints) are projected out: ``Q``
   ``(P, r)`` is an orthonormal basis of their orthogonal complement in scaled coordinates, and a
   pose's rows are ``X = J_w S^-1 Q`` ``(6, r)``, ``r = P - 12`` (42 for the paper's parameters).

The information matrix of a set is ``F = sum X_k^T X_k`` (``r x r``); its singular values are the
non-zero singular values of the scaled Jacobian (:class:`Observability`). The predicted covariance
of a test pose is ``J_t S^-1 Q F^-1 Q^T S^-1 J_t^T``, which equals ``J_t (J^T Sigma^-1 J)^+ J_t^T``
because ``J_t`` annihilates the gauge directions: it is gauge invariant and is the Cramer-Rao
floor of the held-out error of a calibration on that set (:meth:`InformationModel.accuracy`,
:func:`accuracy_vs_poses`, the paper's Figure 4). :func:`accuracy_map` propagates the covariance of
a finished calibration to the tool pose over workspace poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from .errors import HexcalError
from .identification import gauge_directions
from .information import pseudo_inverse, rank_split, sigma_weights, spd_inverse
from .jacobian import pose_jacobian
from .kernels import for_blocks
from .kinematics import inverse_kinematics, joint_lengths
from .model import Hexapod
from .parameters import ParameterSpec
from .terms import take_conditions

__all__ = [
    "GAUGE_RTOL",
    "Observability",
    "Accuracy",
    "InformationModel",
    "AccuracyMap",
    "commanded",
    "world_covariance",
    "rms_size",
    "accuracy_map",
    "accuracy_vs_poses",
]

#: A gauge direction whose singular value is below this fraction of the largest one depends on the others.
GAUGE_RTOL = 1e-10
MAP_CHUNK = 4096  # poses per Jacobian block of :func:`world_covariance` (bounds the memory)


@dataclass(frozen=True)
class Observability:
    """Observability indices of a pose set, from the singular values ``s`` of its scaled,
    weighted, gauge-reduced Jacobian (``m = 6 n`` rows, ``r`` identifiable combinations).

    Attributes
    ----------
    n_poses, rank : int
    o1 : float
        ``(prod s)^(1/r) / sqrt(m)`` (Nahvi & Hollerbach's O1, D-optimality; larger is better).
    d : float
        ``det(F)^(1/r)``, the geometric mean eigenvalue of the information (larger is better).
    condition : float
        ``s_max / s_min`` (smaller is better).
    e : float
        ``s_min`` (E-optimality, larger is better).
    o4 : float
        Noise amplification index ``s_min^2 / s_max`` (larger is better).
    a : float
        ``trace(F^-1) / r``, mean variance of the scaled combinations (A-optimality, smaller is better).
    """

    n_poses: int
    rank: int
    o1: float
    d: float
    condition: float
    e: float
    o4: float
    a: float


@dataclass(frozen=True)
class Accuracy:
    """Predicted held-out accuracy over workspace poses: RMS and maximum over the poses of the
    expected position (m) and orientation (rad) error, ``sqrt(trace)`` of the 3x3 blocks of
    ``J_t Cov J_t^T``."""

    rms_position: float
    max_position: float
    rms_orientation: float
    max_orientation: float


class InformationModel:
    """Weighted, column-scaled, gauge-reduced identification rows of poses of one model.

    Parameters
    ----------
    model : Hexapod
        The nominal model (where the Jacobian is linearised).
    reference : ndarray, shape (K, 4, 4)
        Platform poses ``T_A^B`` that fix the column scaling (the uniform workspace sample).
    sigma_position, sigma_orientation : float
        Measurement standard deviations, m and rad (kept as attributes of the same names).
    spec : ParameterSpec, optional
        Parameters (default: :meth:`ParameterSpec.for_model`).
    free : ndarray of bool (P,), optional
        Estimated parameters (default all); the others are known and leave the rows, and only
        the gauge motions that keep them unchanged are projected out.

    Attributes
    ----------
    weights : ndarray (6,)
        Row weights :func:`hexcal.information.sigma_weights`.
    scale : ndarray (F,)
        Column scaling of the free parameters (weighted RMS column norm over ``reference``).
    basis : ndarray (F, r)
        ``Q``: orthonormal complement of the gauge directions, in scaled units.
    rank : int
        ``r``, the number of reduced combinations.
    """

    def __init__(self, model: Hexapod, reference: np.ndarray, *, sigma_position: float, sigma_orientation: float,
                 spec: ParameterSpec | None = None, free: np.ndarray | None = None):
        for name, v in (("sigma_position", sigma_position), ("sigma_orientation", sigma_orientation)):
            if not (np.isfinite(v) and v > 0):
                raise HexcalError(f"{name} must be a positive number, got {v!r}")
        self.model = model
        self.spec = spec or ParameterSpec.for_model(model)
        self.sigma_position, self.sigma_orientation = sigma_position, sigma_orientation
        self.free = np.ones(self.spec.size, dtype=bool) if free is None else np.asarray(free, dtype=bool)
        if self.free.shape != (self.spec.size,) or not self.free.any():
            raise HexcalError(f"free: expected {self.spec.size} flags with at least one parameter free")
        self.weights = sigma_weights(sigma_position, sigma_orientation)
        J = self.jacobian(reference) * self.weights[None, :, None]
        self.scale = np.sqrt(np.einsum("nij,nij->j", J, J) / len(J))
        self.scale[self.scale == 0] = 1.0
        self.basis = _gauge_complement(np.hstack(list(gauge_directions(model, self.spec).values())), self.free,
                                       self.scale)
        self.rank = self.basis.shape[1]

    def jacobian(self, T_base_platform: np.ndarray) -> np.ndarray:
        """Unweighted identification Jacobian ``(N, 6, F)`` (SI, free columns) at the nominal
        model, for the readings that command the poses."""
        T = np.asarray(T_base_platform, dtype=float).reshape(-1, 4, 4)
        J = pose_jacobian(self.model, self.spec, T, commanded(self.model, T)[1])
        return J if self.free.all() else J[:, :, self.free]

    def rows(self, T_base_platform: np.ndarray, weighted: bool = True) -> np.ndarray:
        """Reduced rows ``X`` ``(N, 6, r)``: weighted by ``1/sigma`` (default), or in SI with
        ``weighted=False`` (for predicted accuracies)."""
        J = self.jacobian(T_base_platform)
        if weighted:
            J = J * self.weights[None, :, None]
        return (J / self.scale) @ self.basis

    @staticmethod
    def information(X: np.ndarray) -> np.ndarray:
        """``F = sum_k X_k^T X_k`` ``(r, r)`` of rows ``(N, 6, r)``."""
        X2 = X.reshape(-1, X.shape[-1])
        return X2.T @ X2

    def indices(self, X: np.ndarray) -> Observability:
        """Observability indices of the pose set with rows ``X`` ``(N, 6, r)``."""
        s, _, rank = rank_split(self.information(X))
        r, m = X.shape[-1], X.shape[0] * 6
        if rank < r:
            return Observability(len(X), rank, 0.0, 0.0, np.inf, 0.0, 0.0, np.inf)
        logs = np.mean(np.log(s))
        return Observability(
            n_poses=len(X), rank=rank, o1=float(np.exp(logs) / np.sqrt(m)), d=float(np.exp(2 * logs)),
            condition=float(s[0] / s[-1]), e=float(s[-1]), o4=float(s[-1] ** 2 / s[0]), a=float(np.mean(1.0 / s**2)),
        )

    def accuracy(self, F: np.ndarray, test_rows_si: np.ndarray) -> Accuracy:
        """Predicted accuracy over test poses (SI rows ``(T, 6, r)`` from ``rows(..., weighted=False)``)
        of a calibration whose information is ``F``."""
        Finv = spd_inverse(F)
        if Finv is None:
            return Accuracy(np.inf, np.inf, np.inf, np.inf)
        var = np.einsum("tir,rs,tis->ti", test_rows_si, Finv, test_rows_si)
        pos, ori = np.sqrt(var[:, :3].sum(axis=1)), np.sqrt(var[:, 3:].sum(axis=1))
        return Accuracy(float(np.sqrt(np.mean(pos**2))), float(pos.max()),
                        float(np.sqrt(np.mean(ori**2))), float(ori.max()))


def _gauge_complement(N: np.ndarray, free: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Orthonormal basis ``(F, r)`` of the complement of the gauge directions ``N`` ``(P, 12)`` among
    the free parameters, in scaled units: only the gauge motions that move no fixed parameter."""
    fixed = ~free
    if fixed.any():
        _, s, Vt = np.linalg.svd(N[fixed], full_matrices=True)
        k = int(np.sum(s > GAUGE_RTOL * s[0])) if len(s) and s[0] > 0 else 0
        N = N @ Vt[k:].T
    N = N[free] * scale[:, None]
    if N.shape[1] == 0:
        return np.eye(int(free.sum()))
    U, sv, _ = np.linalg.svd(N, full_matrices=True)
    k = int(np.sum(sv > GAUGE_RTOL * sv[0])) if sv[0] > 0 else 0
    return U[:, k:]


def commanded(model: Hexapod, T_base_platform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commanded tool poses ``T_D^W`` ``(N, 4, 4)`` and leg readings ``(N, 6)`` of the nominal
    model for platform poses ``T_A^B`` ``(N, 4, 4)``."""
    T_world_tool = model.world_base @ np.asarray(T_base_platform, dtype=float) @ model.platform_tool
    return T_world_tool, inverse_kinematics(model, T_world_tool)


@dataclass(frozen=True, eq=False)
class AccuracyMap:
    """Predicted tool pose uncertainty of a calibrated model at workspace poses.

    Attributes
    ----------
    tool : ndarray, shape (N, 4, 4)
        Tool poses ``T_D^W`` of the calibrated model.
    sigma_xyz, sigma_rxyz : ndarray, shape (N, 3)
        1-sigma position (m) and orientation (rad) uncertainty along the world axes.
    sigma_position, sigma_orientation : ndarray, shape (N,)
        RMS of the position (orientation) error magnitude, ``sqrt(trace)`` of the 3x3 block.
    p95_position, p95_orientation : ndarray, shape (N,)
        95% bound of the error magnitude.
    """

    tool: np.ndarray
    sigma_xyz: np.ndarray
    sigma_rxyz: np.ndarray
    sigma_position: np.ndarray
    sigma_orientation: np.ndarray
    p95_position: np.ndarray
    p95_orientation: np.ndarray


def world_covariance(model: Hexapod, spec: ParameterSpec, covariance: np.ndarray, platform: np.ndarray,
                     conditions=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Propagate a parameter covariance ``(P, P)`` (SI, order of ``spec``) to the tool pose at
    platform poses ``T_A^B`` ``(N, 4, 4)`` (under operating ``conditions`` ``{column: (N,)}``):
    ``C_k = J_k Cov J_k^T`` with :func:`hexcal.jacobian.pose_jacobian` (gauge directions carry no
    pose change, so a covariance in any gauge gives the same result). Returns the tool poses
    ``T_D^W`` ``(N, 4, 4)`` and the position (m^2) and orientation (rad^2) blocks of ``C_k`` along
    the world axes, ``(N, 3, 3)`` each.

    Blocks of :data:`MAP_CHUNK` poses on one thread per core, BLAS on one thread; each pose's
    numbers do not depend on the block it comes in."""
    platform = np.asarray(platform, dtype=float)
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (spec.size, spec.size):
        raise HexcalError(f"accuracy map: covariance is {cov.shape}, expected ({spec.size}, {spec.size})")
    readings = model.readings_for(joint_lengths(model, platform), conditions,
                                  platform if model.pose_dependent else None)
    tool = model.world_base @ platform @ model.platform_tool
    Cp, Co = np.empty((len(platform), 3, 3)), np.empty((len(platform), 3, 3))

    def block(b):
        J = pose_jacobian(model, spec, platform[b], readings[b], take_conditions(conditions, b))
        C = (J.reshape(-1, spec.size) @ cov).reshape(J.shape) @ np.swapaxes(J, 1, 2)
        R = tool[b, :3, :3]
        Cp[b] = R @ C[:, :3, :3] @ np.swapaxes(R, 1, 2)  # world axes (body-frame twist rotated by R_D)
        Co[b] = R @ C[:, 3:, 3:] @ np.swapaxes(R, 1, 2)

    with threadpool_limits(limits=1, user_api="blas"):
        for_blocks(len(platform), block, MAP_CHUNK)
    return tool, Cp, Co


def rms_size(C: np.ndarray) -> np.ndarray:
    """RMS error magnitude ``sqrt(trace C_k)`` ``(N,)`` of covariances ``C`` ``(N, 3, 3)``."""
    return np.sqrt(np.clip(np.trace(C, axis1=1, axis2=2), 0, None))


def accuracy_map(model: Hexapod, spec: ParameterSpec, covariance: np.ndarray, platform: np.ndarray,
                 conditions=None) -> AccuracyMap:
    """:class:`AccuracyMap` of a parameter covariance ``(P, P)`` (SI, order of ``spec``) at platform
    poses ``T_A^B`` ``(N, 4, 4)`` under operating ``conditions`` (:func:`world_covariance`)."""
    from .accuracy import norm_quantile  # here: it imports scipy.stats, which a plan does not need

    tool, Cp, Co = world_covariance(model, spec, covariance, platform, conditions)
    diag = lambda X: np.sqrt(np.clip(np.diagonal(X, axis1=1, axis2=2), 0.0, None))  # noqa: E731
    return AccuracyMap(tool, diag(Cp), diag(Co), rms_size(Cp), rms_size(Co), norm_quantile(Cp), norm_quantile(Co))


def accuracy_vs_poses(
    model: Hexapod,
    spec: ParameterSpec,
    platform: np.ndarray,
    sigma_position: float,
    sigma_orientation: float,
    test_platform: np.ndarray,
    sizes,
    *,
    measured: int | None = None,
    free: np.ndarray | None = None,
    draws: int = 5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted RMS position and orientation error over ``test_platform`` of a calibration on
    ``n`` of the poses ``platform`` (``T_A^B`` (N, 4, 4)), for each ``n`` in ``sizes`` (the
    paper's Figure 4, from the Cramer-Rao covariance of random subsets, :class:`InformationModel`
    with ``platform`` as the reference of the column scaling).

    Only the first ``measured`` poses (default all) are subsampled; a size above ``measured`` takes
    them all plus the next poses in order, so list extra candidate poses after the measured ones,
    e.g. random workspace poses to extend the curve. ``free`` masks the estimated parameters. A
    subset whose information has a lower rank (:data:`hexcal.information.RANK_RTOL`) than all poses
    together cannot identify every combination and is skipped (NaN if every draw is). Returns
    ``(sizes, rms_position, rms_orientation)``, SI.
    """
    info = InformationModel(model, platform, sigma_position=sigma_position, sigma_orientation=sigma_orientation,
                            spec=spec, free=free)
    X = info.rows(platform)
    F = np.einsum("nir,nis->nrs", X, X)  # per-pose information (N, r, r)
    Xt = info.rows(test_platform, weighted=False)
    Mp = np.einsum("tir,tis->rs", Xt[:, :3], Xt[:, :3]) / len(Xt)
    Mo = np.einsum("tir,tis->rs", Xt[:, 3:], Xt[:, 3:]) / len(Xt)
    full = pseudo_inverse(F.sum(axis=0))[1]
    rng = np.random.default_rng(seed)
    sizes = np.asarray(sorted(set(int(s) for s in sizes)))
    out_p, out_o = np.full(len(sizes), np.nan), np.full(len(sizes), np.nan)
    measured = len(F) if measured is None else int(measured)
    for i, n in enumerate(sizes):
        if n > len(F) or n < 1:
            raise ValueError(f"sizes: {n} is not between 1 and {len(F)}")
        if n >= measured:
            subsets = [np.arange(n)]
        else:
            subsets = [rng.choice(measured, n, replace=False) for _ in range(draws)]
        vp, vo = [], []
        for idx in subsets:
            C, r = pseudo_inverse(F[idx].sum(axis=0))
            if r == full:
                vp.append(np.sum(C * Mp))
                vo.append(np.sum(C * Mo))
        if vp:
            out_p[i], out_o[i] = np.sqrt(np.mean(vp)), np.sqrt(np.mean(vo))
    return sizes, out_p, out_o
