"""Batched inverse and forward kinematics of the full chain ``T_D^W = T_B^W . T_A^B . T_D^A``.

* Inverse kinematics is closed form (paper Eq. 2-3): ``l_i = R a_i + t - b_i``, ``L_i = ||l_i||``.
* Forward kinematics is Newton's method on the six leg equations with the analytic kinematic
  Jacobian ``M`` (rows ``[u_i^T, ((R a_i) x u_i)^T]``, the inverse of the paper's ``J_p``, Eq. 9),
  updating the rotation on SO(3) by the exponential map. It converges to the assembly mode
  nearest the starting guess (home, or a previous solution for warm starts); poses that do not
  converge are flagged in ``converged`` and never returned as if they were solutions.

Leg *readings* are what the controller commands (``l1 ... l6`` in files); actual joint-to-joint
lengths are ``gain * reading + offset`` (see :class:`hexcal.model.Hexapod`). Shapes are
batch-first: poses ``(N, 4, 4)``, readings ``(N, 6)``. Lengths in metres, angles in radians.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np
from threadpoolctl import threadpool_limits

from .frames import invert
from .kernels import fk_one
from .model import Hexapod
from .terms import take_conditions

__all__ = [
    "FKResult",
    "platform_pose",
    "joint_lengths",
    "leg_vectors",
    "inverse_kinematics",
    "forward_kinematics",
    "kinematic_jacobian",
    "condition_number",
    "blas_single_threaded",
]

DEFAULT_TOL = 1e-12  # m, on the leg-length residual
DEFAULT_MAX_ITER = 30
BLOCK = 256  # poses per parallel work item
PARALLEL_MIN = 4096  # smallest batch worth the thread pool


def _as_poses(T) -> tuple[np.ndarray, bool]:
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4) or T.ndim not in (2, 3):
        raise ValueError(f"poses: expected shape (4, 4) or (N, 4, 4), got {T.shape}")
    return (T[None], True) if T.ndim == 2 else (T, False)


def _as_legs(q) -> tuple[np.ndarray, bool]:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,) or q.ndim not in (1, 2):
        raise ValueError(f"leg readings: expected shape (6,) or (N, 6), got {q.shape}")
    return (q[None], True) if q.ndim == 1 else (q, False)


def platform_pose(model: Hexapod, T_world_tool, conditions=None) -> np.ndarray:
    """``T_A^B = (T_B^W)^-1 . T_D^W . E^-1 . (T_D^A)^-1`` for tool poses ``(..., 4, 4)``, ``E`` the
    tool-frame offset of the model's pose correction under the poses' ``conditions`` (identity
    without one, :meth:`hexcal.model.Hexapod.tool_correction`)."""
    T = np.asarray(T_world_tool, dtype=float)
    E = model.tool_correction(conditions, len(T.reshape(-1, 4, 4)))
    if E is not None:
        T = T @ invert(E).reshape(T.shape)
    return invert(model.world_base) @ T @ invert(model.platform_tool)


def leg_vectors(model: Hexapod, T_base_platform) -> np.ndarray:
    """Leg vectors ``l_i = R a_i + t - b_i`` ``(N, 6, 3)`` in {B} (m) for platform poses ``T_A^B``."""
    T = np.asarray(T_base_platform, dtype=float)
    ra = np.swapaxes(T[..., :3, :3] @ model.platform_joints.T, -1, -2)  # R a_i, (..., 6, 3)
    return ra + T[..., None, :3, 3] - model.base_joints


def joint_lengths(model: Hexapod, T_base_platform) -> np.ndarray:
    """Actual joint-to-joint lengths ``(N, 6)`` (m) for platform poses ``T_A^B`` ``(N, 4, 4)``."""
    return np.linalg.norm(leg_vectors(model, T_base_platform), axis=-1)


def inverse_kinematics(model: Hexapod, T_world_tool, conditions=None) -> np.ndarray:
    """Leg readings ``(N, 6)`` (or ``(6,)``) that put the tool frame {D} at ``T_world_tool``.

    Readings are commanded lengths (``actual - offset``) for length readings, or encoder units.
    ``conditions`` are the poses' operating conditions ``{column: (N,)}`` for the model's terms.
    """
    T, single = _as_poses(T_world_tool)
    if single and conditions:
        conditions = {k: np.atleast_1d(v) for k, v in conditions.items()}
    P = platform_pose(model, T, conditions)
    q = model.readings_for(joint_lengths(model, P), conditions, P if model.pose_dependent else None)
    return q[0] if single else q


@dataclass(frozen=True)
class FKResult:
    """Result of :func:`forward_kinematics`.

    Attributes
    ----------
    poses : ndarray, shape (N, 4, 4)
        ``T_D^W``, the tool frame in the world. Rows that did not converge hold NaN.
    platform : ndarray, shape (N, 4, 4)
        ``T_A^B``, the platform in the base frame (NaN where not converged).
    converged : ndarray of bool, shape (N,)
    iterations : ndarray of int, shape (N,)
    residual : ndarray, shape (N,)
        Largest absolute leg-length residual at exit, metres.
    """

    poses: np.ndarray
    platform: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray

    @property
    def all_converged(self) -> bool:
        return bool(np.all(self.converged))


@numba.njit(cache=True, fastmath=False, nogil=True)
def _fk_range(start, stop, base, plat, lengths, T0, W, V, tol, max_iter, P_out, D_out, conv, iters, resid):
    """Forward kinematics of poses ``start..stop-1``, sharing one set of scratch arrays.

    ``T0`` holds one starting guess per pose, or a single one ``(1, 4, 4)`` for all.
    Writes ``T_A^B`` to ``P_out`` and ``T_D^W = W . T_A^B . V`` to ``D_out`` (NaN if not converged).
    """
    M = np.empty((6, 6))
    f = np.empty(6)
    dx = np.empty(6)
    perm = np.empty(6, dtype=np.int64)
    R = np.empty((3, 3))
    t = np.empty(3)
    for p in range(start, stop):
        p0 = p if T0.shape[0] > 1 else 0
        # element loops, not slice copies: a copy between arrays compiles numba's shape-mismatch
        # error formatting, most of the first run's compile time
        for i in range(3):
            t[i] = T0[p0, i, 3]
            for j in range(3):
                R[i, j] = T0[p0, i, j]
        ok, it, worst = fk_one(base, plat, lengths[p], R, t, tol, max_iter, M, f, dx, perm)
        conv[p] = ok
        iters[p] = it
        resid[p] = worst
        if not ok:
            P_out[p] = np.nan
            D_out[p] = np.nan
            continue
        P = P_out[p]
        for i in range(3):
            P[i, 3] = t[i]
            P[3, i] = 0.0
            for j in range(3):
                P[i, j] = R[i, j]
        P[3, 3] = 1.0
        D = D_out[p]
        for i in range(4):
            for j in range(4):
                s = 0.0
                for k in range(4):
                    wp = 0.0
                    for m in range(4):
                        wp += W[i, m] * P[m, k]
                    s += wp * V[k, j]
                D[i, j] = s


@numba.njit(cache=True, parallel=True)
def _fk_parallel(base, plat, lengths, T0, W, V, tol, max_iter, P_out, D_out, conv, iters, resid):
    """:func:`_fk_range` over blocks of poses on all cores."""
    n = lengths.shape[0]
    for b in numba.prange((n + BLOCK - 1) // BLOCK):
        _fk_range(b * BLOCK, min(n, (b + 1) * BLOCK), base, plat, lengths, T0, W, V, tol, max_iter,
                  P_out, D_out, conv, iters, resid)


def blas_single_threaded(fn):
    """Decorator: run ``fn`` with BLAS on one thread.

    Work that alternates the multi-core compiled kernels with BLAS calls on small matrices (normal
    equations, 54 x 54 decompositions) otherwise stalls: the two thread pools fight for the cores
    and each hand-over costs milliseconds. The kernels keep all cores.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper


def run_batched(kernel_range, kernel_parallel, n: int, *args) -> None:
    """Run a batch kernel serially for small batches and on all cores for large ones: starting the
    thread pool costs more than a few thousand poses take, and small fits alternate with BLAS."""
    if n >= PARALLEL_MIN:
        kernel_parallel(*args)
    else:
        kernel_range(0, n, *args)


def forward_kinematics(
    model: Hexapod,
    readings,
    initial=None,
    *,
    conditions=None,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
) -> FKResult:
    """Tool poses ``T_D^W`` for leg readings ``(N, 6)`` (or ``(6,)``), by Newton's method.

    Parameters
    ----------
    model : Hexapod
    readings : array_like, shape (N, 6) or (6,)
        Leg readings, as in the measurement file's ``l1 ... l6``.
    initial : array_like, shape (4, 4) or (N, 4, 4), optional
        Starting guesses for ``T_A^B`` (platform in base), e.g. a previous solution for a warm
        start. Default: the model's home pose.
    tol : float
        Convergence threshold on the largest leg-length residual, metres (default 1e-12).
    max_iter : int
        Newton iterations before a pose is declared non-converged.
    conditions : dict, optional
        Operating conditions ``{column: (N,)}`` of the poses, for the model's terms.

    With a pose-dependent term (leg compliance) the strut lengths depend on the pose they
    produce: the pose is solved for the lengths, the lengths again at that pose, until they change
    by no more than ``tol`` (a contraction: the terms change a length by a small fraction of a
    pose change); ``residual`` is then the larger of the two.
    """
    q, single = _as_legs(readings)
    n = q.shape[0]
    if single and conditions:
        conditions = {k: np.atleast_1d(v) for k, v in conditions.items()}
    init = model.home if initial is None else np.asarray(initial, dtype=float)
    if init.shape not in ((4, 4), (n, 4, 4)):
        raise ValueError(f"initial: expected shape (4, 4) or ({n}, 4, 4), got {init.shape}")
    if not model.pose_dependent:
        out = _solve_fk(model, model.actual_lengths(q, conditions), init, tol, max_iter)
    else:
        out = _solve_coupled_fk(model, q, conditions, init, tol, max_iter)
    E = model.tool_correction(conditions, n)
    if E is not None:  # the pose correction offsets {D}: T_D^W = T_B^W T_A^B T_D^A E
        out = (out[0] @ E,) + tuple(out[1:])
    if single:
        return FKResult(*(x[0] for x in out))
    return FKResult(*out)


COUPLED_MAX_ITER = 50  # outer iterations of a pose-dependent term's length-pose fixed point


def _solve_coupled_fk(model: Hexapod, q, conditions, init, tol, max_iter):
    """Fixed point of ``lengths = actual_lengths(q, pose)`` and ``pose = FK(lengths)``."""
    n = q.shape[0]
    P = np.broadcast_to(init, (n, 4, 4)).copy()
    done = np.zeros(n, dtype=bool)
    change = np.full(n, np.inf)
    poses, platform, conv, iters, resid = _solve_fk(model, model.actual_lengths(q, conditions, P), init, tol, max_iter)
    for _ in range(COUPLED_MAX_ITER):
        todo = conv & ~done
        if not todo.any():
            break
        idx = np.flatnonzero(todo)
        lengths = model.actual_lengths(q[idx], take_conditions(conditions, idx), platform[idx])
        P_old = platform[idx]
        d, p, c, it, r = _solve_fk(model, lengths, P_old, tol, max_iter)
        change[idx] = np.max(np.abs(lengths - joint_lengths(model, P_old)), axis=1)
        platform[idx], poses[idx], conv[idx], resid[idx] = p, d, c, np.maximum(r, np.where(c, change[idx], np.inf))
        iters[idx] += it
        done[idx] = c & (change[idx] <= tol)
    fail = ~done
    platform[fail], poses[fail], conv[fail] = np.nan, np.nan, False
    return poses, platform, conv, iters, resid


def _solve_fk(model: Hexapod, lengths, init, tol, max_iter):
    """The compiled Newton solve for strut ``lengths`` ``(n, 6)``: tool poses, platform poses,
    convergence flags, iterations and residuals (the fields of :class:`FKResult`)."""
    n = lengths.shape[0]
    lengths = np.ascontiguousarray(lengths)
    init = np.array(np.asarray(init, dtype=float).reshape(-1, 4, 4), order="C")  # writable: one compiled specialisation
    platform = np.empty((n, 4, 4))
    poses = np.empty((n, 4, 4))
    conv = np.zeros(n, dtype=np.bool_)
    iters = np.zeros(n, dtype=np.int64)
    resid = np.zeros(n)
    if n:
        run_batched(
            _fk_range, _fk_parallel, n,
            np.ascontiguousarray(model.base_joints),
            np.ascontiguousarray(model.platform_joints),
            lengths, init, np.ascontiguousarray(model.world_base), np.ascontiguousarray(model.platform_tool),
            float(tol), int(max_iter), platform, poses, conv, iters, resid,
        )
    return poses, platform, conv, iters, resid


def kinematic_jacobian(model: Hexapod, T_base_platform) -> np.ndarray:
    """Kinematic Jacobian ``M`` ``(N, 6, 6)``: ``dL = M [dt; dw]`` for a platform motion
    ``t -> t + dt``, ``R -> exp([dw]x) R`` expressed in {B}. Rows ``[u_i^T, ((R a_i) x u_i)^T]``.

    This is the inverse of the paper's ``J_p`` (Eq. 9).
    """
    T, single = _as_poses(T_base_platform)
    ra = np.swapaxes(T[:, :3, :3] @ model.platform_joints.T, 1, 2)
    legs = ra + T[:, None, :3, 3] - model.base_joints
    u = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    M = np.concatenate([u, np.cross(ra, u)], axis=-1)
    return M[0] if single else M


def condition_number(model: Hexapod, T_base_platform, *, characteristic_length: float | None = None) -> np.ndarray:
    """Condition number of the kinematic Jacobian, a singularity measure (``inf`` at a singularity).

    The rotational columns are multiplied by ``characteristic_length`` (default: the mean platform
    joint radius) so that the measure does not depend on the length unit.
    """
    M = np.array(kinematic_jacobian(model, T_base_platform), copy=True)
    if characteristic_length is None:
        characteristic_length = float(np.mean(np.linalg.norm(model.platform_joints, axis=1)))
    M[..., 3:] /= characteristic_length
    return np.linalg.cond(M)
