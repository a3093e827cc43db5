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

import numpy as np
from threadpoolctl import threadpool_limits

from .frames import invert
from .kernels import BLOCK, DIVERGED, for_blocks, lu_factor6, lu_solve6, rodrigues
from .model import Hexapod
from .terms import take_conditions

__all__ = [
    "FKResult",
    "platform_pose",
    "joint_lengths",
    "leg_vectors",
    "inverse_kinematics",
    "forward_kinematics",
    "solve_platform",
    "kinematic_jacobian",
    "condition_number",
    "blas_single_threaded",
]

DEFAULT_TOL = 1e-12  # m, on the leg-length residual
DEFAULT_MAX_ITER = 30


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


def leg_rows(base, plat, R, t):
    """The legs at poses ``[R, t]``, entry-major (``R`` (3, 3, n), ``t`` (3, n); joints ``(6, 3, 1)``
    for one machine or ``(6, 3, n)``): the joint-to-joint lengths ``L`` (6, n), the unit leg vectors
    ``u`` (6, 3, n) and the kinematic Jacobian ``M`` (6, 6, n), rows ``[u_i, (R a_i) x u_i]``.
    A zero-length leg gives NaN rows."""
    ra = plat[:, None, 0] * R[None, :, 0] + plat[:, None, 1] * R[None, :, 1] + plat[:, None, 2] * R[None, :, 2]
    legs = ra + t[None] - base
    L = np.sqrt(legs[:, 0] * legs[:, 0] + legs[:, 1] * legs[:, 1] + legs[:, 2] * legs[:, 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        u = legs / L[:, None]
    M = np.empty((6, 6) + L.shape[1:])
    M[:, :3] = u
    M[:, 3] = ra[:, 1] * u[:, 2] - ra[:, 2] * u[:, 1]
    M[:, 4] = ra[:, 2] * u[:, 0] - ra[:, 0] * u[:, 2]
    M[:, 5] = ra[:, 0] * u[:, 1] - ra[:, 1] * u[:, 0]
    return L, u, M


def _newton_block(base, plat, lengths, R, t, tol, max_iter):
    """Newton's method for one block of poses, entry-major (see :func:`solve_platform`).

    Every pose follows the steps of the one-pose algorithm, in lockstep: evaluate the legs; stop
    (not converged) on a non-finite or diverged residual, a singular Jacobian, or convergence into
    another assembly mode (the kinematic Jacobian's determinant has the other sign than at the
    starting guess); take the step; stop (converged) once the residual was within ``tol`` before
    the step, which then polishes the solution to rounding level. Finished poses leave the batch.
    """
    n = lengths.shape[1]
    R_out, t_out = np.full((3, 3, n), np.nan), np.full((3, n), np.nan)
    conv = np.zeros(n, dtype=bool)
    iters = np.full(n, max_iter, dtype=np.int64)
    resid = np.full(n, np.inf)
    act = np.arange(n)
    start_sign = None
    per_pose = base.shape[-1] > 1 or plat.shape[-1] > 1
    for it in range(1, max_iter + 1):
        L, _, M = leg_rows(base, plat, R, t)  # a zero-length leg: a NaN Jacobian, singular
        with np.errstate(invalid="ignore"):
            f = lengths - L
        finite = np.isfinite(f).all(axis=0)
        worst = np.where(finite, np.abs(f).max(axis=0), np.inf)
        dx, regular, sign = lu_solve6(M, np.where(finite, f, 0.0)[:, None])
        if start_sign is None:
            start_sign = sign
        small = worst <= tol
        failed = ~finite | (worst > DIVERGED) | ~regular | (small & (sign != start_sign))
        resid[act] = worst
        iters[act] = it
        dx = dx[:, 0]
        t = t + dx[:3]
        E = rodrigues(dx[3:])
        R = E[:, 0, None] * R[None, 0] + E[:, 1, None] * R[None, 1] + E[:, 2, None] * R[None, 2]
        done = small & ~failed
        if done.any():
            idx = act[done]
            conv[idx] = True
            R_out[:, :, idx] = R[:, :, done]
            t_out[:, idx] = t[:, done]
        keep = ~(done | failed)
        if not keep.all():
            act, R, t, lengths, start_sign = act[keep], R[:, :, keep], t[:, keep], lengths[:, keep], start_sign[keep]
            if per_pose:
                base = base[..., keep] if base.shape[-1] > 1 else base
                plat = plat[..., keep] if plat.shape[-1] > 1 else plat
        if not act.size:
            break
    return R_out, t_out, conv, iters, resid


def _chain(W: np.ndarray, P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``W . P . V`` for poses ``P`` ``(N, 4, 4)`` and fixed ``W``, ``V`` (4, 4), by explicit
    sums in a fixed order: each pose's result is the same whatever the batch (BLAS would not
    promise that). Block by block, so that the temporaries stay small."""
    out = np.empty_like(P)
    for s in range(0, len(P), BLOCK):
        Pb = P[s:s + BLOCK]
        WP = W[None, :, 0, None] * Pb[:, None, 0, :]
        for m in range(1, 4):
            WP += W[None, :, m, None] * Pb[:, None, m, :]
        acc = WP[:, :, 0, None] * V[None, None, 0, :]
        for k in range(1, 4):
            acc += WP[:, :, k, None] * V[None, None, k, :]
        out[s:s + BLOCK] = acc
    return out


def solve_platform(base_joints, platform_joints, lengths, R0, t0, *, tol: float = DEFAULT_TOL,
                   max_iter: int = DEFAULT_MAX_ITER):
    """Platform poses ``T_A^B`` with the joint-to-joint ``lengths`` ``(N, 6)`` (m), by Newton's
    method from the starting guesses ``R0`` ``(3, 3)`` or ``(N, 3, 3)`` and ``t0`` ``(3,)`` or ``(N, 3)``.

    The joints ``base_joints`` b_i and ``platform_joints`` a_i are ``(6, 3)`` for one machine, or
    ``(N, 6, 3)`` for one machine per pose (Monte Carlo over perturbed machines). Returns
    ``(R (N, 3, 3), t (N, 3), converged (N,), iterations (N,), residual (N,))``; rotations and
    translations are NaN where not converged. Batched numpy, in blocks of :data:`~hexcal.kernels.BLOCK`.
    """
    lengths = np.asarray(lengths, dtype=float)
    n = lengths.shape[0]

    def entry_major(x, k):  # batch-first (N, ...) or shared (...) -> (..., N) or (..., 1)
        x = np.asarray(x, dtype=float)
        return np.moveaxis(x, 0, -1) if x.ndim == k + 1 else x[..., None]

    base, plat = entry_major(base_joints, 2), entry_major(platform_joints, 2)
    R0, t0 = entry_major(R0, 2), entry_major(t0, 1)
    L = lengths.T
    R, t = np.empty((n, 3, 3)), np.empty((n, 3))
    conv, iters, resid = np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64), np.zeros(n)
    def block(b):
        def part(x):
            return np.ascontiguousarray(x[..., b] if x.shape[-1] > 1 else x)

        m = b.stop - b.start
        Rb, tb, conv[b], iters[b], resid[b] = _newton_block(
            part(base), part(plat), np.ascontiguousarray(L[:, b]), np.ascontiguousarray(np.broadcast_to(part(R0), (3, 3, m))),
            np.ascontiguousarray(np.broadcast_to(part(t0), (3, m))), float(tol), int(max_iter))
        R[b], t[b] = np.moveaxis(Rb, -1, 0), tb.T

    for_blocks(n, block)
    return R, t, conv, iters, resid


def blas_single_threaded(fn):
    """Decorator: run ``fn`` with BLAS on one thread.

    Work that alternates multi-threaded batch blocks (:func:`~hexcal.kernels.for_blocks`) with BLAS
    calls on small matrices (normal equations, 54 x 54 decompositions) otherwise stalls: the two
    thread pools fight for the cores and each hand-over costs milliseconds. The blocks keep all cores.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper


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


COUPLED_MAX_ITER = 50  # outer iterations of the C reference code's length-pose fixed point (hexcal.io.c_model)


def _solve_coupled_fk(model: Hexapod, q, conditions, init, tol, max_iter):
    """Forward kinematics with a pose-dependent term: Newton's method on the coupled system
    ``actual_lengths(q, pose) = joint_lengths(pose)`` for readings ``q`` ``(n, 6)`` from ``init``
    ``(4, 4)`` or ``(n, 4, 4)``; the fields of :class:`FKResult` but the tool poses' correction.

    Each iterate's strut lengths are the readings' at its own pose, and the step solves with the
    kinematic Jacobian ``M`` alone: the terms' pose dependence ``D = d delta / dx`` only adds a
    contraction by ``|M^-1 D|`` (a leg's stretch changes by a small fraction of a pose change) to
    Newton's quadratic rate, so the iterations are those of the rigid solve, not a rigid solve per
    fixed-point step. The factors of ``M`` give the step and the terms' leg statics ``M^T F = w``
    at the iterate (one elimination per step). The stopping rules, the polishing step and the
    failure flags are those of :func:`solve_platform`, on the coupled residual."""
    n = q.shape[0]
    T0 = np.broadcast_to(np.asarray(init, dtype=float), (n, 4, 4))
    platform = np.full((n, 4, 4), np.nan)
    conv, iters, resid = np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64), np.zeros(n)

    def block(b):
        platform[b], conv[b], iters[b], resid[b] = _coupled_newton(model, q[b], take_conditions(conditions, b), T0[b],
                                                                   tol, max_iter)

    for_blocks(n, block)
    return _chain(model.world_base, platform, model.platform_tool), platform, conv, iters, resid


def _coupled_newton(model: Hexapod, q, conditions, T0, tol, max_iter):
    """:func:`_solve_coupled_fk` for one block of poses: platform poses ``(n, 4, 4)`` (NaN where
    not converged), convergence flags, iterations and the coupled residuals at exit."""
    n = q.shape[0]
    out = np.full((n, 4, 4), np.nan)
    conv, iters, resid = np.zeros(n, dtype=bool), np.full(n, max_iter, dtype=np.int64), np.full(n, np.inf)
    base, plat = model.base_joints[..., None], model.platform_joints[..., None]
    R, t = np.ascontiguousarray(np.moveaxis(T0[:, :3, :3], 0, -1)), np.ascontiguousarray(T0[:, :3, 3].T)
    act, start_sign = np.arange(n), None
    for it in range(1, max_iter + 1):
        P = np.zeros((act.size, 4, 4))
        P[:, :3, :3], P[:, :3, 3], P[:, 3, 3] = np.moveaxis(R, -1, 0), t.T, 1.0
        L, _, M = leg_rows(base, plat, R, t)
        lu = lu_factor6(M)  # the step's solve and the leg statics share the factors
        with np.errstate(invalid="ignore", divide="ignore"):
            lengths = model.actual_lengths(q[act], take_conditions(conditions, act), P, {"lu": lu})
            f = lengths.T - L
        finite = np.isfinite(f).all(axis=0)
        worst = np.where(finite, np.abs(f).max(axis=0), np.inf)
        dx, regular, sign = lu.solve(np.where(finite, f, 0.0)[:, None]), lu.ok, lu.sign
        start_sign = sign if start_sign is None else start_sign
        small = worst <= tol
        failed = ~finite | (worst > DIVERGED) | ~regular | (small & (sign != start_sign))
        resid[act], iters[act] = worst, it
        t = t + dx[:3, 0]
        E = rodrigues(dx[3:, 0])
        R = E[:, 0, None] * R[None, 0] + E[:, 1, None] * R[None, 1] + E[:, 2, None] * R[None, 2]
        done = small & ~failed
        idx = act[done]
        out[idx, :3, :3], out[idx, :3, 3], out[idx, 3] = np.moveaxis(R[:, :, done], -1, 0), t[:, done].T, (0, 0, 0, 1)
        conv[idx] = True
        keep = ~(done | failed)
        act, R, t, start_sign = act[keep], R[:, :, keep], t[:, keep], start_sign[keep]
        if not act.size:
            break
    return out, conv, iters, resid


def _solve_fk(model: Hexapod, lengths, init, tol, max_iter):
    """The Newton solve for strut ``lengths`` ``(n, 6)`` (:func:`solve_platform`): tool poses,
    platform poses, convergence flags, iterations and residuals (the fields of :class:`FKResult`)."""
    n = lengths.shape[0]
    init = np.asarray(init, dtype=float)
    R, t, conv, iters, resid = solve_platform(model.base_joints, model.platform_joints, lengths, init[..., :3, :3],
                                              init[..., :3, 3], tol=tol, max_iter=max_iter)
    platform = np.zeros((n, 4, 4))
    platform[:, :3, :3], platform[:, :3, 3], platform[:, 3, 3] = R, t, 1.0
    del R, t  # 10^6 poses: a hundred MiB less at the peak
    platform[~conv] = np.nan
    poses = _chain(model.world_base, platform, model.platform_tool)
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
