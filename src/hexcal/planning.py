"""Measurement planning: observability of a pose set, predicted accuracy, and optimal pose selection.

The identification Jacobian ``J`` (:func:`hexcal.jacobian.pose_jacobian`, ``(N, 6, P)``, SI) is
prepared once per model and workspace (:class:`InformationModel`):

1. rows are weighted by ``1 / sigma`` (position rows by ``1/sigma_position``, orientation rows by
   ``1/sigma_orientation``), so a row is a measurement in units of its noise;
2. columns are scaled to unit RMS norm per pose *over a uniform sample of the feasible workspace*
   (``scale_j = ||J_w[:, :, j]|| / sqrt(K)``), the same scaling for every pose set, so sets can be
   compared;
3. the 12 exact gauge directions (:func:`hexcal.identification.gauge_directions`: rigid motions of
   {B} against the base joints and of {D} against the platform joints) are projected out: ``Q``
   ``(P, r)`` is an orthonormal basis of their orthogonal complement in scaled coordinates, and a
   pose's rows are ``X = J_w S^-1 Q`` ``(6, r)``, ``r = P - 12`` (42 for the paper's parameters).

The information matrix of a set is ``F = sum X_k^T X_k`` (``r x r``); its singular values are the
non-zero singular values of the scaled Jacobian, so D, A and E below are pseudo-determinant,
pseudo-inverse trace and smallest non-zero singular value of the full 54-column problem. The
predicted covariance of a test pose is ``J_t S^-1 Q F^-1 Q^T S^-1 J_t^T``, which equals
``J_t (J^T Sigma^-1 J)^+ J_t^T`` because ``J_t`` annihilates the gauge directions: it is gauge
invariant and is the Cramer-Rao floor of the held-out error of a calibration on that set.

Pose selection (:func:`select_poses`) is greedy, then DETMAX-style exchange (add the best
candidates, remove the least useful poses, repeat while the criterion improves; Mitchell 1974)
alternating with Fedorov swap passes.
Every candidate is scored at once by the rank-6 Woodbury / determinant-lemma update of ``F``.
Criteria (all minimised): ``"accuracy"`` the predicted mean squared position and orientation
errors over the workspace, each relative to what uniform random poses would give
(:func:`accuracy_weights`), ``trace(F^-1 M)`` (I-optimality); ``"D"`` ``-log det F``; ``"A"``
``trace F^-1``; ``"E"`` ``-lambda_min(F)``.

No choice of poses beats the orientation floor (:func:`orientation_floor`): the rotation of {D}
against the platform joints moves no measured position, so only the n orientation readings
measure it, each once, whatever the pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import HexcalError, KinematicsError
from .identification import gauge_directions
from .information import sigma_weights
from .jacobian import pose_jacobian
from .kinematics import inverse_kinematics
from .model import Hexapod
from .parameters import ParameterSpec
from .residuals import PoseResiduals
from .simulation import workspace_poses
from .workspace import Feasibility, WorkspaceLimits, box_poses, check_poses, stroke_box

__all__ = [
    "CRITERIA",
    "Observability",
    "Accuracy",
    "InformationModel",
    "CandidatePool",
    "Plan",
    "candidate_pool",
    "select_poses",
    "accuracy_weights",
    "orientation_floor",
    "plan_poses",
    "commanded",
    "suggest_poses",
]

CRITERIA = ("accuracy", "D", "A", "E")
GAUGE = 12  # exact null directions of full-pose data (identification.gauge_directions)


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
    """

    def __init__(self, model: Hexapod, reference: np.ndarray, *, sigma_position: float, sigma_orientation: float,
                 spec: ParameterSpec | None = None):
        for name, v in (("sigma_position", sigma_position), ("sigma_orientation", sigma_orientation)):
            if not (np.isfinite(v) and v > 0):
                raise HexcalError(f"{name} must be a positive number, got {v!r}")
        self.model = model
        self.spec = spec or ParameterSpec.for_model(model)
        self.sigma_position, self.sigma_orientation = sigma_position, sigma_orientation
        self.weights = 1.0 / np.repeat([sigma_position, sigma_orientation], 3)
        J = self.jacobian(reference) * self.weights[None, :, None]
        self.scale = np.sqrt(np.einsum("nij,nij->j", J, J) / len(J))
        self.scale[self.scale == 0] = 1.0
        N = np.hstack(list(gauge_directions(model, self.spec).values())) * self.scale[:, None]
        U, sv, _ = np.linalg.svd(N, full_matrices=True)
        k = int(np.sum(sv > 1e-10 * sv[0]))
        self.basis = U[:, k:]  # Q: orthonormal complement of the gauge directions (scaled units)
        self.rank = self.basis.shape[1]

    def jacobian(self, T_base_platform: np.ndarray) -> np.ndarray:
        """Unweighted identification Jacobian ``(N, 6, P)`` (SI) at the nominal model, for the
        readings that command the poses."""
        T = np.asarray(T_base_platform, dtype=float).reshape(-1, 4, 4)
        return pose_jacobian(self.model, self.spec, T, commanded(self.model, T)[1])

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
        s = np.linalg.svd(X.reshape(-1, X.shape[-1]), compute_uv=False)
        r, m = X.shape[-1], X.shape[0] * 6
        rank = int(np.sum(s > 1e-10 * s[0])) if len(s) and s[0] > 0 else 0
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
        Finv = _inverse(F)
        if Finv is None:
            return Accuracy(np.inf, np.inf, np.inf, np.inf)
        var = np.einsum("tir,rs,tis->ti", test_rows_si, Finv, test_rows_si)
        pos, ori = np.sqrt(var[:, :3].sum(axis=1)), np.sqrt(var[:, 3:].sum(axis=1))
        return Accuracy(float(np.sqrt(np.mean(pos**2))), float(pos.max()),
                        float(np.sqrt(np.mean(ori**2))), float(ori.max()))


def orientation_floor(n_poses, sigma_orientation: float):
    """Smallest expected RMS orientation error, rad, of a calibration on ``n_poses`` full-pose
    measurements with orientation noise ``sigma_orientation`` (rad per axis): ``sigma * sqrt(3 / n)``.

    Turning {D} about its origin against the platform joints (the three ``platform_tool``
    rotation parameters) changes every measured orientation by the same body-frame rotation and
    no measured position. Even with every other parameter known, that rotation is measured only by
    averaging the n orientation readings, so the orientation block of every test pose's covariance
    ``J_t F^-1 J_t^T`` is at least ``sigma^2 / n * I`` (Cauchy-Schwarz on the tool-rotation
    columns), whatever the poses. It is the linearised Cramer-Rao floor of calibrations that fit
    the tool rotation (not of one that fixes it, ``--fix 'platform_tool.r*'``).
    """
    return sigma_orientation * np.sqrt(3.0 / np.asarray(n_poses, dtype=float))


def _inverse(F: np.ndarray) -> np.ndarray | None:
    """Inverse of a symmetric positive definite matrix, or None when it is (numerically) singular."""
    try:
        L = np.linalg.cholesky(F)
    except np.linalg.LinAlgError:
        return None
    Li = np.linalg.inv(L)
    return Li.T @ Li


def commanded(model: Hexapod, T_base_platform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commanded tool poses ``T_D^W`` ``(N, 4, 4)`` and leg readings ``(N, 6)`` of the nominal
    model for platform poses ``T_A^B`` ``(N, 4, 4)``."""
    T_world_tool = model.world_base @ np.asarray(T_base_platform, dtype=float) @ model.platform_tool
    return T_world_tool, inverse_kinematics(model, T_world_tool)


# -- candidate pool -----------------------------------------------------------------------------
@dataclass(frozen=True)
class CandidatePool:
    """Feasible candidate poses from a workspace box.

    Attributes
    ----------
    poses : ndarray (K, 4, 4)
        Feasible candidate platform poses ``T_A^B`` (nominal model): the sample, then the
        boundary poses.
    sample : ndarray (S, 4, 4)
        The feasible Sobol poses alone: a uniform sample of the feasible workspace, over which
        accuracies are predicted and random baselines drawn.
    feasibility : Feasibility
        Constraint check of every Sobol pose drawn (feasible or not).
    translation, rotation : float
        Half-ranges of the box, m and rad.
    """

    poses: np.ndarray
    sample: np.ndarray
    feasibility: Feasibility
    translation: float
    rotation: float

    def __len__(self) -> int:
        return len(self.poses)


def candidate_pool(model: Hexapod, size: int, *, limits: WorkspaceLimits | None = None,
                   translation: float | None = None, rotation: float | None = None, seed: int = 0,
                   boundary: bool = True, max_draws: int | None = None) -> CandidatePool:
    """Up to ``size`` feasible candidate poses in the box around home, cut by the strokes and ``limits``.

    Feasible points of a scrambled Sobol sequence (``scipy.stats.qmc.Sobol``, seeded) of the box
    are drawn in powers of two until enough are found or ``max_draws`` (default ``64 * size``, at
    least 65536) have been drawn; no feasible pose among the first 65536 is an error naming the
    constraints that removed them. With ``boundary`` (default), half the pool is the sample and
    the other half its points pushed outward from home, along their ray in box coordinates, to
    the edge of the feasible set (bisection, 14 steps; every pushed pose is checked feasible).
    Informative poses lie on that edge, which a sample of the interior seldom reaches. The box defaults to
    :func:`hexcal.workspace.stroke_box`.
    """
    if translation is None or rotation is None:
        t0, r0 = stroke_box(model)
        translation = t0 if translation is None else translation
        rotation = r0 if rotation is None else rotation
    if not (translation >= 0 and rotation >= 0) or translation + rotation == 0:
        raise HexcalError("workspace box: the translation and rotation half-ranges must be non-negative, not both zero")
    want = (size + 1) // 2 if boundary else size
    max_draws = max_draws or max(64 * size, 65536)
    from scipy.stats import qmc  # here: scipy.stats takes a second to import, and a calibration seldom gets here

    sobol = qmc.Sobol(6, scramble=True, seed=np.random.default_rng(seed))
    units, flags = [], []
    drawn, found = 0, 0
    batch = 1 << max(8, int(np.ceil(np.log2(max(want, 1)))))
    while found < want and drawn < max_draws and not (found == 0 and drawn >= 65536):
        u = sobol.random(batch)
        f = check_poses(model, limits, box_poses(model, u, translation, rotation))
        units.append(u[f.ok])
        flags.append(f.violations)
        drawn += batch
        found += int(f.ok.sum())
        batch = min(2 * batch, 1 << 16)
    feas = Feasibility({k: np.concatenate([v[k] for v in flags]) for k in flags[0]})
    if found == 0:
        raise HexcalError(f"no feasible candidate pose in the workspace box: {feas.summary()}; relax those limits or "
                          "change the box (--translation / --rotation)")
    u = 2.0 * np.concatenate(units)[:want] - 1.0  # offsets in [-1, 1]^6
    sample = box_poses(model, 0.5 + 0.5 * u, translation, rotation)
    poses = sample
    if boundary:
        lo = np.ones(len(u))
        hi = 1.0 / np.maximum(np.max(np.abs(u), axis=1), 1e-12)  # the box edge along the ray
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            ok = check_poses(model, limits, box_poses(model, 0.5 + 0.5 * u * mid[:, None], translation, rotation)).ok
            lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
        moved = lo > 1.0 + 1e-3
        edge = box_poses(model, 0.5 + 0.5 * u[moved] * lo[moved, None], translation, rotation)
        poses = np.concatenate([sample, edge[: size - len(sample)]])
    return CandidatePool(poses, sample, feas, float(translation), float(rotation))


def accuracy_weights(X: np.ndarray, test_rows_si: np.ndarray) -> np.ndarray:
    """``M`` ``(r, r)`` of the ``"accuracy"`` criterion ``trace(F^-1 M)``.

    ``M = M_p / c_p + M_o / c_o``: ``M_p``, ``M_o`` are the mean ``J^T J`` of the position and
    orientation rows of the workspace poses (SI rows ``(T, 6, r)``), so ``trace(F^-1 M_p)`` is the
    predicted mean squared position error; ``c_p = trace(F_u^-1 M_p)`` with ``F_u`` the mean
    information per candidate ``X`` ``(K, 6, r)``, i.e. the same error for one uniformly drawn
    pose. Each term is the error variance relative to a random design of the same size, so
    position and orientation count equally whatever their units and noise levels.
    """
    Fu_inv = np.linalg.inv(InformationModel.information(X) / len(X))
    Mp = np.einsum("tir,tis->rs", test_rows_si[:, :3], test_rows_si[:, :3]) / len(test_rows_si)
    Mo = np.einsum("tir,tis->rs", test_rows_si[:, 3:], test_rows_si[:, 3:]) / len(test_rows_si)
    return Mp / np.sum(Fu_inv * Mp) + Mo / np.sum(Fu_inv * Mo)


# -- selection ----------------------------------------------------------------------------------
def _loss(F: np.ndarray, criterion: str, M: np.ndarray) -> float:
    """Criterion value of information ``F`` (smaller is better)."""
    if criterion == "D":
        sign, logdet = np.linalg.slogdet(F)
        return -logdet if sign > 0 else np.inf
    if criterion == "E":
        return -float(np.linalg.eigvalsh(F)[0])
    Finv = _inverse(F)
    if Finv is None:
        return np.inf
    return float(np.trace(Finv) if criterion == "A" else np.sum(Finv * M))


def _batch_logdet(S: np.ndarray) -> np.ndarray:
    sign, logdet = np.linalg.slogdet(S)
    return np.where(sign > 0, logdet, -np.inf)


def _times(X: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``X @ A`` for rows ``(K, 6, r)`` and ``A`` ``(r, r)``, as one matrix product."""
    return (X.reshape(-1, X.shape[-1]) @ A).reshape(X.shape)


def _rank6_terms(Finv, X, criterion, M, sign):
    """``S = I +/- X F^-1 X^T`` and, for the trace criteria, ``T = B N B^T`` with ``B = X F^-1``
    and ``N = I`` ("A") or ``M`` ("accuracy"): the Woodbury pieces of adding (+) or removing (-)."""
    B = _times(X, Finv)
    S = np.eye(6) + sign * np.einsum("kir,kjr->kij", B, X)
    if criterion == "D":
        return S, None
    C = B if criterion == "A" else _times(B, M)
    return S, np.einsum("kir,kjr->kij", C, B)


IMPROVEMENT = 1e-6  # relative decrease of the criterion an exchange must bring to be kept
E_EXACT = 32  # candidates per batch of exact eigenvalue evaluations for "E"
E_BATCHES = 4


def _add_gain(F, Finv, X, criterion, M, allowed=None) -> np.ndarray:
    """Decrease of the criterion ``(K,)`` when each pose with rows ``X`` ``(K, 6, r)`` is added;
    ``-inf`` where ``allowed`` (bool ``(K,)``) is False.

    For ``"E"`` the entries are upper bounds (Rayleigh-Ritz on the six lowest eigenvectors of
    ``F``), made exact in decreasing order, :data:`E_EXACT` at a time, until no bound exceeds the
    best exact gain (at most :data:`E_BATCHES` batches; the bounds left are capped below the best
    exact gain), so the largest entry is always an exact one."""
    allowed = np.ones(len(X), dtype=bool) if allowed is None else allowed
    if criterion == "E":
        lam, V = np.linalg.eigh(F)
        Y = X @ V[:, :6]
        gain = np.linalg.eigvalsh(np.diag(lam[:6]) + np.swapaxes(Y, 1, 2) @ Y)[:, 0] - lam[0]
        gain[~allowed] = -np.inf
        order = np.argsort(-gain)
        exact = np.zeros(len(X), dtype=bool)
        best = -np.inf
        for b in range(E_BATCHES):
            top = order[b * E_EXACT:(b + 1) * E_EXACT]
            top = top[np.isfinite(gain[top]) & (gain[top] > best)]
            if not len(top):
                break
            gain[top] = np.linalg.eigvalsh(F + np.swapaxes(X[top], 1, 2) @ X[top])[:, 0] - lam[0]
            exact[top] = True
            best = max(best, gain[top].max())
        return np.where(exact | (gain < best), gain, np.nextafter(best, -np.inf))
    S, T = _rank6_terms(Finv, X, criterion, M, +1.0)
    if criterion == "D":
        return np.where(allowed, _batch_logdet(S), -np.inf)
    return np.where(allowed, np.trace(np.linalg.solve(S, T), axis1=1, axis2=2), -np.inf)


def _remove_cost(F, Finv, X, criterion, M) -> np.ndarray:
    """Increase of the criterion ``(n,)`` when each pose with rows ``X`` ``(n, 6, r)`` is removed
    (``inf`` where the information would become singular)."""
    if criterion == "E":
        return np.linalg.eigvalsh(F)[0] - np.linalg.eigvalsh(F - np.swapaxes(X, 1, 2) @ X)[:, 0]
    S, T = _rank6_terms(Finv, X, criterion, M, -1.0)
    singular = np.linalg.eigvalsh(S)[:, 0] <= 1e-12
    S[singular] = np.eye(6)
    out = -_batch_logdet(S) if criterion == "D" else np.trace(np.linalg.solve(S, T), axis1=1, axis2=2)
    out[singular | ~np.isfinite(out)] = np.inf
    return out


def select_poses(X: np.ndarray, n: int, *, criterion: str = "accuracy", workspace: np.ndarray | None = None,
                 fixed: np.ndarray | None = None, exchange: bool = True, max_exchanges: int | None = None,
                 max_depth: int = 4, shortlist: int = 1000) -> dict:
    """Choose ``n`` of the candidates with rows ``X`` ``(K, 6, r)`` (distinct poses).

    Parameters
    ----------
    criterion : {"accuracy", "D", "A", "E"}
    workspace : ndarray (r, r), optional
        ``M`` of the ``"accuracy"`` criterion (:func:`accuracy_weights`; default: the mean
        ``X^T X`` of the candidates, i.e. the predicted variance over them in units of the noise).
    fixed : ndarray (m, 6, r), optional
        Rows of poses already measured: kept, counted in every criterion, never exchanged.
    exchange : bool
        Run the DETMAX-style exchange after the greedy pass (default True).
    max_exchanges : int, optional
        Limit on exchange steps, excursions and swaps (default ``4 n``).
    max_depth : int
        Deepest DETMAX excursion (poses added and removed at once) tried before stopping.
    shortlist : int
        Each exchange round considers the ``shortlist`` candidates with the largest gains at the
        current set (recomputed over all candidates every round).

    Returns a dict: ``index`` (n,) candidate indices in measurement order (each prefix chosen
    greedily, so stopping early keeps a good set), ``greedy_loss``, ``loss``, ``exchanges``.
    """
    if criterion not in CRITERIA:
        raise HexcalError(f"criterion: expected one of {', '.join(CRITERIA)}, got {criterion!r}")
    K, _, r = X.shape
    if n < 1:
        raise HexcalError(f"number of poses must be at least 1, got {n}")
    if n > K:
        raise HexcalError(f"asked for {n} poses but the candidate pool holds only {K}")
    M = workspace if workspace is not None else InformationModel.information(X) / K
    F0 = np.zeros((r, r)) if fixed is None or len(fixed) == 0 else InformationModel.information(fixed)
    ridge = 1e-9 * np.trace(M) / r * np.eye(r)  # keeps F invertible until r combinations are covered
    F = F0 + ridge
    chosen: list[int] = []
    free = np.ones(K, dtype=bool)

    def add_best(F, allowed, crit=criterion, among=None):
        if among is None:
            return int(np.argmax(_add_gain(F, np.linalg.inv(F), X, crit, M, allowed)))
        return int(among[np.argmax(_add_gain(F, np.linalg.inv(F), X[among], crit, M, allowed[among]))])

    rows = 0 if fixed is None else 6 * len(fixed)
    for _ in range(n):
        # D-optimal picks until the information has full rank: the other criteria are dominated by
        # the ridge before that
        k = add_best(F, free, criterion if rows >= r else "D")
        rows += 6
        chosen.append(k)
        free[k] = False
        F = F + X[k].T @ X[k]
    greedy_loss = loss = _loss(F - ridge if rows >= r else F, criterion, M)
    steps = 0
    limit = max_exchanges or 4 * n
    while exchange and steps < limit:
        # exchanges consider the candidates with the largest gains at the current set
        gain = _add_gain(F, np.linalg.inv(F), X, criterion, M, free)
        among = np.argsort(-gain)[:shortlist] if shortlist < K else None
        # DETMAX excursions: add d best candidates, then remove the d least useful poses; keep the
        # result if the criterion improved (then start again at d = 1), else try a deeper excursion
        depth = 1
        while depth <= max_depth and steps < limit:
            trial, F_t, free_t = list(chosen), F, free.copy()
            for _ in range(depth):
                k = add_best(F_t, free_t, among=among)
                trial.append(k)
                free_t[k] = False
                F_t = F_t + X[k].T @ X[k]
            for _ in range(depth):
                cost = _remove_cost(F_t, np.linalg.inv(F_t), X[trial], criterion, M)
                j = trial.pop(int(np.argmin(cost)))
                free_t[j] = True
                F_t = F_t - X[j].T @ X[j]
            new_loss = _loss(F_t - ridge, criterion, M)
            steps += 1
            if new_loss < loss - IMPROVEMENT * abs(loss) and sorted(trial) != sorted(chosen):
                chosen, F, free, loss, depth = trial, F_t, free_t, new_loss, 1
            else:
                depth += 1
        # Fedorov pass: replace each pose, least useful first, by the best candidate without it
        cost = _remove_cost(F, np.linalg.inv(F), X[chosen], criterion, M)
        swapped = False
        for j in [chosen[i] for i in np.argsort(cost)]:
            F_minus = F - X[j].T @ X[j]
            k = add_best(F_minus, free, among=among)
            F_t = F_minus + X[k].T @ X[k]
            new_loss = _loss(F_t - ridge, criterion, M)
            steps += 1
            if new_loss < loss - IMPROVEMENT * abs(loss):
                chosen[chosen.index(j)] = k
                free[j], free[k] = True, False
                F, loss, swapped = F_t, new_loss, True
            if steps >= limit:
                break
        if not swapped:
            break
    order = _greedy_order(X[chosen], criterion, M, F0 + ridge)
    return {"index": np.array(chosen)[order], "greedy_loss": float(greedy_loss), "loss": float(loss),
            "exchanges": steps}


def _greedy_order(X: np.ndarray, criterion: str, M: np.ndarray, F: np.ndarray) -> list[int]:
    """An order of the chosen poses in which every prefix is picked greedily among them."""
    left = list(range(len(X)))
    order = []
    while left:
        k = left.pop(int(np.argmax(_add_gain(F, np.linalg.inv(F), X[left], criterion, M))))
        order.append(k)
        F = F + X[k].T @ X[k]
    return order


# -- the whole planning step --------------------------------------------------------------------
@dataclass(frozen=True)
class Plan:
    """Planned poses and what they are predicted to give.

    Attributes
    ----------
    poses : ndarray (n, 4, 4)
        Planned platform poses ``T_A^B`` (nominal model), in measurement order.
    tool_poses : ndarray (n, 4, 4)
        Commanded tool poses ``T_D^W``.
    readings : ndarray (n, 6)
        Commanded leg readings.
    criterion : str
    indices : Observability
        Of the planned poses together with the existing ones.
    accuracy : Accuracy
        Predicted accuracy over the workspace (the pool's uniform sample).
    random_indices : Observability
        Median, over 5 seeded draws, of the indices of ``n`` random feasible poses of the uniform
        sample (with the existing poses): the baseline the plan improves on.
    random_accuracy : Accuracy
        The same baseline's predicted accuracy (medians).
    curve : ndarray (n, 5)
        Per prefix of k poses: ``k``, RMS position (m), RMS orientation (rad) of the plan, and of
        random feasible sets of the same size (median of 5 draws); NaN where not identifiable.
    pool : CandidatePool
    info : InformationModel
    greedy_loss, loss : float
        Criterion value after the greedy pass and after the exchange.
    exchanges : int
    orientation_floor : float
        :func:`orientation_floor` of the planned and existing poses together, rad: no set of that
        many poses is predicted below it in RMS orientation.
    """

    poses: np.ndarray
    tool_poses: np.ndarray
    readings: np.ndarray
    criterion: str
    indices: Observability
    accuracy: Accuracy
    random_indices: Observability
    random_accuracy: Accuracy
    curve: np.ndarray
    pool: CandidatePool
    info: InformationModel
    greedy_loss: float
    loss: float
    exchanges: int
    orientation_floor: float


def plan_poses(model: Hexapod, n: int, *, limits: WorkspaceLimits | None = None, translation: float | None = None,
               rotation: float | None = None, criterion: str = "accuracy", candidates: int = 5000, seed: int = 0,
               existing: np.ndarray | None = None, sigma_position: float = 1e-5,
               sigma_orientation: float = np.radians(0.01)) -> Plan:
    """Plan ``n`` measurement poses for ``model`` (SI; see the module docstring).

    ``existing`` are platform poses ``T_A^B`` ``(m, 4, 4)`` already measured; the plan adds to them.
    """
    if n < 1:
        raise HexcalError(f"number of poses must be at least 1, got {n}")
    existing = np.zeros((0, 4, 4)) if existing is None else np.asarray(existing, dtype=float).reshape(-1, 4, 4)
    r = ParameterSpec.for_model(model).size - GAUGE
    if 6 * (len(existing) + n) < r:
        raise HexcalError(f"{len(existing) + n} poses give too few equations for the {r} identifiable parameter "
                          f"combinations: plan at least {-(-r // 6) - len(existing)} poses")
    pool = candidate_pool(model, candidates, limits=limits, translation=translation, rotation=rotation, seed=seed)
    if n > len(pool):
        raise HexcalError(f"asked for {n} poses but only {len(pool)} feasible candidates were found "
                          f"({pool.feasibility.summary()}); plan fewer poses, raise --candidates or relax the limits")
    info = InformationModel(model, pool.sample, sigma_position=sigma_position, sigma_orientation=sigma_orientation)
    X = info.rows(pool.poses)
    Fu = info.information(X) / len(X)
    if np.linalg.eigvalsh(Fu)[0] <= 1e-12 * np.trace(Fu):
        raise HexcalError("the workspace box is too small to identify the parameters: widen --translation / --rotation")
    Xs = info.rows(pool.sample)  # the uniform workspace sample: accuracy and random baseline
    test = info.rows(pool.sample, weighted=False)
    fixed = info.rows(existing) if len(existing) else None
    sel = select_poses(X, n, criterion=criterion, workspace=accuracy_weights(Xs, test), fixed=fixed)
    chosen = pool.poses[sel["index"]]
    check = check_poses(model, limits, chosen)
    if not check.ok.all():  # the pool holds only feasible poses: this would be a bug
        raise RuntimeError(f"planned pose {int(np.argmin(check.ok))} breaks {check.reasons(int(np.argmin(check.ok)))}")
    Xp = X[sel["index"]]
    Xall = Xp if fixed is None else np.concatenate([fixed, Xp])
    F = info.information(Xall)
    tool, readings = commanded(model, chosen)
    base = Xs if n <= len(Xs) else X  # random poses of the uniform sample (of the pool if it is too small)
    draws = _random_draws(len(base), n, seed)
    rand_sets = [base[d] if fixed is None else np.concatenate([fixed, base[d]]) for d in draws]
    rand_ind = [info.indices(R) for R in rand_sets]
    rand_acc = [info.accuracy(info.information(R), test) for R in rand_sets]
    random_indices = _median(Observability, rand_ind)
    random_indices = Observability(len(Xall), int(random_indices.rank), *list(vars(random_indices).values())[2:])
    curve = _curve(info, base, Xp, fixed, test, draws)
    return Plan(chosen, tool, readings, criterion, info.indices(Xall), info.accuracy(F, test), random_indices,
                _median(Accuracy, rand_acc), curve, pool, info, sel["greedy_loss"], sel["loss"], sel["exchanges"],
                float(orientation_floor(len(Xall), sigma_orientation)))


def _median(cls, items):
    """Field-wise median of a list of dataclass instances (``Observability`` or ``Accuracy``)."""
    return cls(*np.median([list(vars(x).values()) for x in items], axis=0))


def _random_draws(size: int, n: int, seed: int, draws: int = 5) -> list[np.ndarray]:
    """Seeded random sets of ``n`` distinct candidate indices (the random-feasible baseline)."""
    rng = np.random.default_rng([seed, 1])
    return [rng.permutation(size)[:n] for _ in range(draws)]


def _curve(info, X, Xp, fixed, test, perms) -> np.ndarray:
    """Predicted RMS accuracy of each prefix of the plan, and of random feasible sets of that size."""
    r = X.shape[-1]
    F0 = np.zeros((r, r)) if fixed is None else info.information(fixed)
    Mp = np.einsum("tir,tis->rs", test[:, :3], test[:, :3]) / len(test)
    Mo = np.einsum("tir,tis->rs", test[:, 3:], test[:, 3:]) / len(test)

    def rms(F):
        Finv = _inverse(F)
        return (np.nan, np.nan) if Finv is None else (np.sqrt(np.sum(Finv * Mp)), np.sqrt(np.sum(Finv * Mo)))

    rows = []
    m = 0 if fixed is None else len(fixed)
    for k in range(1, len(Xp) + 1):
        if 6 * (k + m) < r:
            rows.append([k, np.nan, np.nan, np.nan, np.nan])
            continue
        planned = rms(F0 + info.information(Xp[:k]))
        rand = np.array([rms(F0 + info.information(X[p[:k]])) for p in perms])
        rows.append([k, *planned, *np.median(rand, axis=0)])
    return np.array(rows)


#: Candidate poses :func:`suggest_poses` draws (seeded), and the box it draws them in, at least
#: this fraction of the home height and this rotation (rad).
SUGGEST_CANDIDATES = 2000
SUGGEST_MIN_TRANSLATION = 0.05
SUGGEST_MIN_ROTATION = np.radians(5.0)
#: A lost direction counts when its singular value after removing the gauge exceeds this; a
#: candidate pose "shows" a direction when its information exceeds this fraction of the mean
#: information the candidates give on a scaled parameter.
SUGGEST_RTOL = 1e-6
SUGGEST_SEEN_RTOL = 1e-9


def _unseen_beyond_gauge(cal) -> np.ndarray:
    """Orthonormal basis ``(F, d)`` (scaled free coordinates) of the directions a fitted
    calibrator's data cannot see, less its unseen gauge motions."""
    free, scale = ~cal.fixed_, cal.column_scale_
    null = cal.null_space_[free] * scale[:, None]
    gauge = gauge_directions(cal.model_, cal.spec_, cal.targets_)
    if cal.unseen_gauge_:
        Qg = np.linalg.qr(np.hstack([gauge[k][free] * scale[:, None] for k in cal.unseen_gauge_]))[0]
        null = null - Qg @ (Qg.T @ null)
    U, sv, _ = np.linalg.svd(null, full_matrices=False)
    return U[:, sv > SUGGEST_RTOL]


def suggest_poses(cal, data, *, n_candidates: int = SUGGEST_CANDIDATES, seed: int = 0) -> dict | None:
    """Poses that would let a rank-deficient pose calibration see the directions it cannot
    (beyond the gauge).

    ``cal`` is a fitted :class:`~hexcal.identification.Calibrator` and ``data`` the measurements
    it was fitted on (with ``targets_route="registration"``, its registered poses are used). From ``n_candidates`` seeded
    workspace poses (a box as large as the measured poses' spread, at least
    :data:`SUGGEST_MIN_TRANSLATION` of the home height and :data:`SUGGEST_MIN_ROTATION`), the poses
    are chosen D-optimally on the unseen directions (:func:`select_poses`, greedy): ``ceil(d / 6) + 2``
    poses for ``d`` directions (each pose gives 6 rows), at least 3. Returns
    ``{"poses": T_D^W (k, 4, 4), "readings": (k, 6), "directions": d}``, or None when the fit is
    not on full poses, nothing beyond the gauge is unseen, or no candidate pose shows it.
    """
    free = ~cal.fixed_
    if cal.kind_ != "pose" or int(free.sum()) - cal.rank_ <= 6 * len(cal.unseen_gauge_):
        return None
    Nx = _unseen_beyond_gauge(cal)
    if Nx.shape[1] == 0:
        return None
    model = cal.model_
    data = data if cal.registration_ is None else cal.registration_.measurements
    used = data.subset(np.isin(np.asarray(data.ids), np.asarray(cal.ids_)))
    residuals = PoseResiduals(used, cal.sessions_, cal.sigma_position, cal.sigma_orientation)
    platform = residuals.evaluate(cal.state_).cache["platform"]
    home = model.home
    height = abs(float(home[2, 3])) or 1.0
    spread_t = float(np.max(np.abs(platform[:, :3, 3] - home[:3, 3])))
    spread_r = float(np.max(np.linalg.norm(Rotation.from_matrix(
        np.swapaxes(home[:3, :3], 0, 1) @ platform[:, :3, :3]).as_rotvec(), axis=1)))
    try:
        P = workspace_poses(model, n_candidates, np.random.default_rng(seed),
                            translation=max(spread_t, SUGGEST_MIN_TRANSLATION * height),
                            rotation=max(spread_r, SUGGEST_MIN_ROTATION))
    except KinematicsError:  # no room to draw candidates: the advice is left out, not the fit
        return None
    tool = model.world_base @ P @ model.platform_tool
    readings = inverse_kinematics(model, tool)
    w = sigma_weights(cal.sigma_position, cal.sigma_orientation)
    J = pose_jacobian(model, cal.spec_, P, readings)[:, :, free] * w[None, :, None] / cal.column_scale_
    Y = J @ Nx  # (K, 6, d)
    # only directions some candidate pose shows can be advised (not, e.g., a partly fixed gauge
    # motion, or the shifts of a session the new poses would not belong to)
    lam, V = np.linalg.eigh(np.einsum("kia,kib->ab", Y, Y))
    seen = lam > SUGGEST_SEEN_RTOL * np.einsum("kia,kia->", J, J) / J.shape[-1]
    if not seen.any():
        return None
    Y, d = Y @ V[:, seen], int(seen.sum())
    chosen = select_poses(Y, max(3, -(-d // 6) + 2), criterion="D", exchange=False)["index"]
    return {"poses": tool[chosen], "readings": readings[chosen], "directions": d}
