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

from dataclasses import dataclass

import numpy as np

from .frames import adjoint_inverse, pose_error, twist_derivative
from .kernels import for_blocks, lu_solve6
from .kinematics import forward_kinematics, leg_rows
from .model import Hexapod
from .parameters import ParameterSpec
from .terms import TermContext, pose_kinematics

__all__ = ["pose_jacobian", "finite_difference_jacobian", "TwistMaps", "twist_maps", "twist_maps_at"]

LEG_STRIDE = 7  # columns per leg in the legs block: offset, platform joint x y z, base joint x y z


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
    T = np.asarray(T_base_platform, dtype=float)
    q = np.broadcast_to(np.asarray(readings, dtype=float), (T.shape[0], 6))
    n = T.shape[0]
    J = np.zeros((n, 6, spec.size))
    sl = spec.slices()
    if model.pose_dependent:
        _coupled_columns(model, J, sl, q, T, conditions)
    else:
        for_blocks(n, lambda b: _core_columns(model, T[b], q[b], J[b], sl))
        if model.leg_terms:
            _term_columns(model, J, sl, q, conditions)
    if len(model.leg_terms) < len(model.terms):
        _tool_term_columns(model, J, sl, conditions)
    return J


@dataclass(frozen=True, eq=False)
class TwistMaps:
    """How leg-length and frame changes move the tool, per pose (the factors of the Jacobian).

    Attributes
    ----------
    legs : ndarray, shape (n, 6, 6)
        ``G = Ad(V^-1) blkdiag(R^T, R^T) M^-1``: body twist of {D} per unit change of each leg length
        (column i: leg i); NaN at singular poses.
    world : ndarray, shape (n, 6, 6)
        ``Ad(U^-1)``, ``U = T_A^B T_D^A``: body twist of {D} per twist of ``T_B^W`` (Eq. 27).
    u, uR : ndarray, shape (n, 6, 3)
        Unit leg vectors ``u_i`` in {B} and ``u_i^T R``: a leg's length changes by ``u_i . db_i`` for
        a base joint and by ``-u_i^T R da_i`` for a platform joint moved by ``db_i``, ``da_i`` (Eq. 8).
    lengths : ndarray, shape (n, 6)
        Joint-to-joint lengths, m.
    regular : ndarray of bool, shape (n,)
        False at singular poses.
    """

    legs: np.ndarray
    world: np.ndarray
    u: np.ndarray
    uR: np.ndarray
    lengths: np.ndarray
    regular: np.ndarray


def twist_maps(model: Hexapod, T_base_platform: np.ndarray) -> TwistMaps:
    """:class:`TwistMaps` at platform poses ``T_A^B`` ``(n, 4, 4)`` (one block: callers split large
    batches in blocks of :data:`~hexcal.kernels.BLOCK`)."""
    T = np.asarray(T_base_platform, dtype=float)
    return twist_maps_at(model, np.moveaxis(T[:, :3, :3], 0, -1), T[:, :3, 3].T)


def twist_maps_at(model: Hexapod, R: np.ndarray, t: np.ndarray) -> TwistMaps:
    """:func:`twist_maps` of the platform poses ``[R, t]`` given entry-major: ``R`` (3, 3, n),
    ``t`` (3, n)."""

    def batch_first(x):
        return np.ascontiguousarray(np.moveaxis(x, -1, 0))

    G, world, u, uR, L, regular = _maps_entry_major(model, R, t)
    return TwistMaps(batch_first(G), batch_first(world), batch_first(u), batch_first(uR), L.T.copy(), regular)


def _maps_entry_major(model: Hexapod, R: np.ndarray, t: np.ndarray, legs=None):
    """The fields of :class:`TwistMaps` entry-major (``G``, ``world`` (6, 6, n), ``u``, ``uR``
    (6, 3, n), lengths (6, n), ``regular`` (n,)) at platform poses ``R`` (3, 3, n), ``t`` (3, n);
    with ``legs`` (6, 6, n), ``G = C legs^-1`` instead of ``C M^-1`` (a pose-dependent model's
    ``(I - diag(delta')) M - D``, :func:`_coupled_columns`).

    Elementwise arithmetic in a fixed order (no BLAS), so that each pose's result does not depend
    on the batch it comes in.
    """
    n = R.shape[-1]
    V = model.platform_tool
    L, u, M = leg_rows(model.base_joints[..., None], model.platform_joints[..., None], R, t)
    uR = u[:, 0, None] * R[None, 0] + u[:, 1, None] * R[None, 1] + u[:, 2, None] * R[None, 2]  # u_i^T R
    Minv, regular, _ = lu_solve6(M if legs is None else legs, np.broadcast_to(np.eye(6)[..., None], (6, 6, n)))
    # C = Ad(V^-1) . blkdiag(R^T, R^T) takes the mixed twist of {A} in {B} to the body twist of {D}.
    # With V = [RV, pV]: Ad(V^-1) = [RV^T, -RV^T [pV]x; 0, RV^T], and [pV]x w = pV x w.
    C = np.zeros((6, 6, n))
    for i in range(3):
        for j in range(3):
            C[i, j] = C[i + 3, j + 3] = V[0, i] * R[j, 0] + V[1, i] * R[j, 1] + V[2, i] * R[j, 2]  # (RV^T R^T)_ij
            # column j of [pV]x R^T is pV x (R^T e_j) = pV x R[j, :]
            w0 = V[1, 3] * R[j, 2] - V[2, 3] * R[j, 1]
            w1 = V[2, 3] * R[j, 0] - V[0, 3] * R[j, 2]
            w2 = V[0, 3] * R[j, 1] - V[1, 3] * R[j, 0]
            C[i, j + 3] = -(V[0, i] * w0 + V[1, i] * w1 + V[2, i] * w2)
    # G = C M^-1 (leg-length changes -> body twist of {D}), the sums in the order k = 0..5 (the
    # lower-left block of C is zero: those terms add nothing)
    G = np.empty((6, 6, n))
    G[:3] = C[:3, 0, None] * Minv[None, 0]
    for k in range(1, 6):
        G[:3] += C[:3, k, None] * Minv[None, k]
    G[3:] = C[3:, 3, None] * Minv[None, 3]
    for k in (4, 5):
        G[3:] += C[3:, k, None] * Minv[None, k]
    # Ad(U^-1) for U = T_A^B V: R_U = R RV, p_U = R pV + t; Ad(U^-1) = [R_U^T, -R_U^T [p_U]x; 0, R_U^T]
    p = [R[r, 0] * V[0, 3] + R[r, 1] * V[1, 3] + R[r, 2] * V[2, 3] + t[r] for r in range(3)]
    world = np.zeros((6, 6, n))
    world[:3, :3] = world[3:, 3:] = C[:3, :3]  # R_U^T
    for i in range(3):
        r0, r1, r2 = C[i, 0], C[i, 1], C[i, 2]  # row i of -R_U^T [p_U]x: -(R_U^T)_i. x p_U
        world[i, 3], world[i, 4], world[i, 5] = -(r1 * p[2] - r2 * p[1]), -(r2 * p[0] - r0 * p[2]), -(r0 * p[1] - r1 * p[0])
    G[..., ~regular] = np.nan
    return G, world, u, uR, L, regular


def _core_columns(model: Hexapod, T: np.ndarray, q: np.ndarray, J: np.ndarray, sl: dict, coupled=None) -> None:
    """The world_base, legs, platform_tool (and gains) columns of ``J`` ``(n, 6, P)`` for platform
    poses ``T`` ``(n, 4, 4)`` and readings ``q`` ``(n, 6)``, in place; NaN rows at singular poses.
    With a pose-dependent term, ``coupled`` is ``(legs, scale)``: the legs' map (6, 6, n) of
    :func:`_maps_entry_major` and the factors ``1 - delta'`` (6, n) of the joints' columns (or None).

    Built entry-major (each entry of every pose one contiguous vector), then transposed into ``J``
    in one copy."""
    n = len(T)
    legs_map, scale = (None, None) if coupled is None else coupled
    G, world, u, uR, _, regular = _maps_entry_major(model, np.moveaxis(T[:, :3, :3], 0, -1), T[:, :3, 3].T, legs_map)
    Je = np.zeros((6, J.shape[2], n))
    # the columns of J_s (Eq. 10) per leg: offset, platform joint a_i (-u_i^T R), base joint b_i (u_i^T)
    legs = Je[:, sl["legs"]].reshape(6, 6, LEG_STRIDE, n)  # a view into Je: (row, leg, column of the leg, pose)
    legs[:, :, 0] = G
    Gj = G if scale is None else G * scale[None]
    np.multiply(-Gj[:, :, None], uR[None], out=legs[:, :, 1:4])
    np.multiply(Gj[:, :, None], u[None], out=legs[:, :, 4:7])
    if "gains" in sl:
        Je[:, sl["gains"]] = G * q.T[None]
    Je[:, sl["world_base"]] = world
    Je[:, sl["platform_tool"]] = np.eye(6)[..., None]
    J[...] = np.moveaxis(Je, -1, 0)
    if not regular.all():
        J[~regular] = np.nan


def _tool_term_columns(model: Hexapod, J: np.ndarray, sl: dict, conditions) -> None:
    """With a pose correction (``T_D^W = ... T_D^A E``): every other column's twist of ``T_D^A`` is
    carried to the corrected tool frame by ``Ad(E^-1)``, and the correction's own columns are the
    body twist of its offset, ``twist_derivative . basis`` (in place)."""
    n = J.shape[0]
    E = model.tool_correction(conditions, n)
    J[...] = np.matmul(adjoint_inverse(E), J)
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


def _coupled_columns(model: Hexapod, J: np.ndarray, sl: dict, q: np.ndarray, T: np.ndarray, conditions) -> None:
    """With a pose-dependent term (in place): a leg-length change reaches the pose through
    ``G A = C ((I - diag(delta')) M - D)^-1`` (``A`` of the module docstring), so the core columns
    are built on that matrix instead of ``M``, the rigid joint columns scaled by ``1 - delta'``;
    then the terms' columns and their dependence on the geometry at a fixed pose. The physical
    lengths are the joint-to-joint lengths of the poses ``T``, which the readings ``q`` reach."""
    n = len(q)
    ctx = TermContext(model, dict(conditions or {}), T)
    k = pose_kinematics(ctx, inverse=True)  # the leg forces, their derivatives and the coupling share M^-1
    L = k["L"]
    slope = None
    legs = k["M"].copy()
    for term in model.leg_terms:
        s = term.slope(L, ctx)
        if s is not None:
            slope = s if slope is None else slope + s
        if term.pose_dependent:
            legs -= term.pose_derivative(L, ctx)
    if slope is not None:
        legs -= slope[:, :, None] * k["M"]
    legs = np.ascontiguousarray(np.moveaxis(legs, 0, -1))
    scale = None if slope is None else np.ascontiguousarray((1.0 - slope).T)
    for_blocks(n, lambda b: _core_columns(model, T[b], q[b], J[b], sl,
                                          (legs[..., b], None if scale is None else scale[:, b])))
    G = np.ascontiguousarray(J[:, :, sl["legs"].start:sl["legs"].stop:LEG_STRIDE])  # (N, 6 rows, 6 legs): G A
    joints = J[:, :, sl["legs"]].reshape(n, 6, 6, LEG_STRIDE)[..., 1:]  # a view into J
    for term in model.leg_terms:
        J[:, :, sl[term.name]] = (G[:, :, :, None] * term.basis(L, ctx)[:, None, :, :]).reshape(n, 6, -1)
        geometry = term.geometry_derivative(L, ctx, G) if term.pose_dependent else None  # G A d delta/d(geometry)
        if geometry is not None:
            joints += geometry["joints"]
            J[:, :, sl["world_base"]] += geometry["world_base"]
            J[:, :, sl["platform_tool"]] += geometry["platform_tool"]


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
