"""Measurement planning: which poses to measure, chosen on the information model of
:mod:`hexcal.prediction`.

Candidates are feasible poses of the workspace box (:func:`candidate_pool`, the box of
:class:`hexcal.workspace.Box`, default :meth:`~hexcal.workspace.Box.default`), each reduced to its
weighted, column-scaled, gauge-reduced rows ``X`` ``(6, r)`` by
:class:`~hexcal.prediction.InformationModel`; a set's information is ``F = sum X_k^T X_k``, so D, A
and E below are pseudo-determinant, pseudo-inverse trace and smallest non-zero singular value of
the full 54-column problem.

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

from .errors import HexcalError, KinematicsError
from .identification import gauge_directions
from .information import sigma_weights, spd_inverse
from .jacobian import pose_jacobian
from .kinematics import inverse_kinematics
from .model import Hexapod
from .parameters import ParameterSpec
from .prediction import Accuracy, InformationModel, Observability, commanded
from .residuals import PoseResiduals
from .workspace import Box, Feasibility, WorkspaceLimits, check_poses

__all__ = [
    "CRITERIA",
    "CandidatePool",
    "Plan",
    "candidate_pool",
    "select_poses",
    "accuracy_weights",
    "orientation_floor",
    "plan_poses",
    "suggest_poses",
]

CRITERIA = ("accuracy", "D", "A", "E")
GAUGE = 12  # exact null directions of full-pose data (identification.gauge_directions)
POOL_MIN_DRAWS = 65536  # Sobol poses drawn at least before the pool gives up (no feasible pose is an error)
POOL_BATCH_MAX = 1 << 16  # largest Sobol draw of the pool
EDGE_BISECTIONS = 14  # bisection steps pushing a pool pose to the edge of the feasible set
EDGE_MIN_GAIN = 1e-3  # a pushed pose is kept when it moved at least this fraction further out
RIDGE = 1e-9  # relative ridge keeping F invertible until the greedy pass covers every combination
FULL_RANK_RTOL = 1e-12  # the candidates' mean information must have its smallest eigenvalue above this * trace
SINGULAR_RTOL = 1e-12  # removing a pose leaves F singular when the Woodbury factor's eigenvalue is below this
RANDOM_DRAWS = 5  # random feasible sets in the baseline (medians)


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
    box : Box
        The workspace box the candidates were drawn from.
    """

    poses: np.ndarray
    sample: np.ndarray
    feasibility: Feasibility
    box: Box

    def __len__(self) -> int:
        return len(self.poses)


def candidate_pool(model: Hexapod, size: int, *, limits: WorkspaceLimits | None = None,
                   box: Box | None = None, seed: int = 0,
                   boundary: bool = True, max_draws: int | None = None) -> CandidatePool:
    """Up to ``size`` feasible candidate poses in the box around home, cut by the strokes and ``limits``.

    Feasible points of a scrambled Sobol sequence (``scipy.stats.qmc.Sobol``, seeded) of the box
    are drawn in powers of two until enough are found or ``max_draws`` (default ``64 * size``, at
    least 65536) have been drawn; no feasible pose among the first 65536 is an error naming the
    constraints that removed them. With ``boundary`` (default), half the pool is the sample and
    the other half its points pushed outward from home, along their ray in box coordinates, to
    the edge of the feasible set (bisection, 14 steps; every pushed pose is checked feasible).
    Informative poses lie on that edge, which a sample of the interior seldom reaches. The box defaults to
    :meth:`hexcal.workspace.Box.default` (the stroke box).
    """
    box = box or Box.default(model)
    if box.translation + box.rotation == 0:
        raise HexcalError("workspace box: the translation and rotation half-ranges must not both be zero")
    want = (size + 1) // 2 if boundary else size
    max_draws = max_draws or max(64 * size, POOL_MIN_DRAWS)
    from scipy.stats import qmc  # here: scipy.stats takes a second to import, and a calibration seldom gets here

    sobol = qmc.Sobol(6, scramble=True, seed=np.random.default_rng(seed))
    units, flags = [], []
    drawn, found = 0, 0
    batch = 1 << max(8, int(np.ceil(np.log2(max(want, 1)))))
    while found < want and drawn < max_draws and not (found == 0 and drawn >= POOL_MIN_DRAWS):
        u = sobol.random(batch)
        f = check_poses(model, limits, box.poses(model, box.from_unit(u)))
        units.append(u[f.ok])
        flags.append(f.violations)
        drawn += batch
        found += int(f.ok.sum())
        batch = min(2 * batch, POOL_BATCH_MAX)
    feas = Feasibility({k: np.concatenate([v[k] for v in flags]) for k in flags[0]})
    if found == 0:
        raise HexcalError(f"no feasible candidate pose in the workspace box: {feas.summary()}; relax those limits or "
                          "change the box (--translation / --rotation)")
    u = 2.0 * np.concatenate(units)[:want] - 1.0  # offsets in [-1, 1]^6
    sample = box.poses(model, box.from_unit(0.5 + 0.5 * u))
    poses = sample
    if boundary:
        lo = np.ones(len(u))
        hi = 1.0 / np.maximum(np.max(np.abs(u), axis=1), np.finfo(float).tiny)  # the box edge along the ray
        for _ in range(EDGE_BISECTIONS):
            mid = 0.5 * (lo + hi)
            ok = check_poses(model, limits, box.poses(model, box.from_unit(0.5 + 0.5 * u * mid[:, None]))).ok
            lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
        moved = lo > 1.0 + EDGE_MIN_GAIN
        edge = box.poses(model, box.from_unit(0.5 + 0.5 * u[moved] * lo[moved, None]))
        poses = np.concatenate([sample, edge[: size - len(sample)]])
    return CandidatePool(poses, sample, feas, box)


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
    Finv = spd_inverse(F)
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
    singular = np.linalg.eigvalsh(S)[:, 0] <= SINGULAR_RTOL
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
    ridge = RIDGE * np.trace(M) / r * np.eye(r)  # keeps F invertible until r combinations are covered
    d = _Design(X, M, criterion, F0 + ridge, ridge, max_exchanges or 4 * n)
    greedy_loss = d.greedy(n, 0 if fixed is None else 6 * len(fixed))
    while exchange and d.steps < d.limit:
        # exchanges consider the candidates with the largest gains at the current set
        gain = _add_gain(d.F, np.linalg.inv(d.F), X, criterion, M, d.free)
        among = np.argsort(-gain)[:shortlist] if shortlist < K else None
        d.excursions(among, max_depth)
        if not d.fedorov(among):
            break
    order = _greedy_order(X[d.chosen], criterion, M, F0 + ridge)
    return {"index": np.array(d.chosen)[order], "greedy_loss": float(greedy_loss), "loss": float(d.loss),
            "exchanges": d.steps}


class _Design:
    """The state of one pose selection: the chosen candidates, their information ``F`` (with the
    ridge), the criterion value and the number of exchange steps spent."""

    def __init__(self, X, M, criterion, F, ridge, limit):
        self.X, self.M, self.criterion, self.ridge, self.limit = X, M, criterion, ridge, limit
        self.F = F
        self.chosen: list[int] = []
        self.free = np.ones(len(X), dtype=bool)
        self.loss = np.inf
        self.steps = 0

    def add_best(self, F, allowed, crit=None, among=None) -> int:
        """The candidate (allowed, among ``among`` when given) whose addition to ``F`` helps most."""
        crit = crit or self.criterion
        if among is None:
            return int(np.argmax(_add_gain(F, np.linalg.inv(F), self.X, crit, self.M, allowed)))
        return int(among[np.argmax(_add_gain(F, np.linalg.inv(F), self.X[among], crit, self.M, allowed[among]))])

    def greedy(self, n: int, rows: int) -> float:
        """Add ``n`` poses one at a time (``rows`` equations already fixed); returns the loss."""
        r = self.X.shape[-1]
        for _ in range(n):
            # D-optimal picks until the information has full rank: the other criteria are dominated by
            # the ridge before that
            k = self.add_best(self.F, self.free, self.criterion if rows >= r else "D")
            rows += 6
            self.chosen.append(k)
            self.free[k] = False
            self.F = self.F + self.X[k].T @ self.X[k]
        self.loss = _loss(self.F - self.ridge if rows >= r else self.F, self.criterion, self.M)
        return self.loss

    def _better(self, new_loss: float) -> bool:
        return new_loss < self.loss - IMPROVEMENT * abs(self.loss)

    def excursions(self, among, max_depth: int) -> None:
        """DETMAX excursions: add d best candidates, then remove the d least useful poses; keep the
        result if the criterion improved (then start again at d = 1), else try a deeper excursion."""
        X, depth = self.X, 1
        while depth <= max_depth and self.steps < self.limit:
            trial, F_t, free_t = list(self.chosen), self.F, self.free.copy()
            for _ in range(depth):
                k = self.add_best(F_t, free_t, among=among)
                trial.append(k)
                free_t[k] = False
                F_t = F_t + X[k].T @ X[k]
            for _ in range(depth):
                cost = _remove_cost(F_t, np.linalg.inv(F_t), X[trial], self.criterion, self.M)
                j = trial.pop(int(np.argmin(cost)))
                free_t[j] = True
                F_t = F_t - X[j].T @ X[j]
            new_loss = _loss(F_t - self.ridge, self.criterion, self.M)
            self.steps += 1
            if self._better(new_loss) and sorted(trial) != sorted(self.chosen):
                self.chosen, self.F, self.free, self.loss, depth = trial, F_t, free_t, new_loss, 1
            else:
                depth += 1

    def fedorov(self, among) -> bool:
        """Replace each pose, least useful first, by the best candidate without it; True if any was."""
        X = self.X
        cost = _remove_cost(self.F, np.linalg.inv(self.F), X[self.chosen], self.criterion, self.M)
        swapped = False
        for j in [self.chosen[i] for i in np.argsort(cost)]:
            F_minus = self.F - X[j].T @ X[j]
            k = self.add_best(F_minus, self.free, among=among)
            F_t = F_minus + X[k].T @ X[k]
            new_loss = _loss(F_t - self.ridge, self.criterion, self.M)
            self.steps += 1
            if self._better(new_loss):
                self.chosen[self.chosen.index(j)] = k
                self.free[j], self.free[k] = True, False
                self.F, self.loss, swapped = F_t, new_loss, True
            if self.steps >= self.limit:
                break
        return swapped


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


def plan_poses(model: Hexapod, n: int, *, limits: WorkspaceLimits | None = None, box: Box | None = None,
               criterion: str = "accuracy", candidates: int = 5000, seed: int = 0,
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
    pool = candidate_pool(model, candidates, limits=limits, box=box, seed=seed)
    if n > len(pool):
        raise HexcalError(f"asked for {n} poses but only {len(pool)} feasible candidates were found "
                          f"({pool.feasibility.summary()}); plan fewer poses, raise --candidates or relax the limits")
    info = InformationModel(model, pool.sample, sigma_position=sigma_position, sigma_orientation=sigma_orientation)
    X = info.rows(pool.poses)
    Fu = info.information(X) / len(X)
    if np.linalg.eigvalsh(Fu)[0] <= FULL_RANK_RTOL * np.trace(Fu):
        blind = [t for t in model.terms if not type(t).supported(model, {})]
        if blind:  # poses alone do not vary the conditions these terms are identified by
            names = ", ".join(f"{t.title} ([terms.{t.name}])" for t in blind)
            raise HexcalError(f"the model's {names} is seen only through operating conditions that change while "
                              "measuring, which a plan of poses cannot vary: plan with a model file without those "
                              "[terms] tables, and vary the conditions during the measurement")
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


def _random_draws(size: int, n: int, seed: int, draws: int = RANDOM_DRAWS) -> list[np.ndarray]:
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
        Finv = spd_inverse(F)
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
    from scipy.spatial.transform import Rotation  # here: scipy.spatial is slow to import

    spread_r = float(np.max(np.linalg.norm(Rotation.from_matrix(
        np.swapaxes(home[:3, :3], 0, 1) @ platform[:, :3, :3]).as_rotvec(), axis=1)))
    try:
        box = Box(max(spread_t, SUGGEST_MIN_TRANSLATION * height), max(spread_r, SUGGEST_MIN_ROTATION))
        P = box.random(model, n_candidates, np.random.default_rng(seed))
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
