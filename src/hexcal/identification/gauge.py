"""The gauge: rigid motions of {B} and {D} that change no prediction, and how they are fixed.

Full-pose data cannot see a rigid motion of {B} against the base joints (``T_B^W`` absorbs it) nor
one of {D} against the platform joints (``T_D^A``, or the point targets, absorb it): 12 exact null
directions of the identification Jacobian (:func:`gauge_directions`). ``gauge="nominal"`` fixes
them after the fit by moving the state along its exact gauge orbit until the joints' best rigid
fit onto the nominal joints is the identity (:func:`apply_gauge`); the covariance is then
projected onto the linearised conditions :func:`gauge_constraints`. :func:`align_frames` gives the
fit a start near the solution by estimating ``T_B^W`` and ``T_D^A`` in closed form.
"""

from __future__ import annotations

import numpy as np

from ..frames import adjoint_inverse, invert, make_transform, nearest_rotation, rigid_fit, skew
from ..measurements import PoseMeasurements
from ..model import Hexapod
from ..parameters import CalibrationState, ParameterSpec

__all__ = ["GAUGES", "ALIGN_ITERATIONS", "SPAN_RTOL", "gauge_directions", "gauge_constraints", "gauge_projector",
           "unseen_gauges", "apply_gauge", "align_frames"]

GAUGES = ("base", "platform")
#: Alternating rotation fits of :func:`align_frames` (each is O(1) in the number of poses).
ALIGN_ITERATIONS = 20
#: A gauge motion lies in the null space when its part off the null space is below this fraction
#: of its norm (scaled units).
SPAN_RTOL = 1e-6


def gauge_directions(model: Hexapod, spec: ParameterSpec, targets: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """First-order gauge motions (``(P, 6)`` each) that change no tool pose.

    ``"base"``: ``T_B^W -> T_B^W G`` with ``b_i -> G^-1 b_i``; ``"platform"``: ``T_D^A -> H^-1 T_D^A``
    with ``a_i -> H^-1 a_i``. Columns are the twists of G (or H): x, y, z, rx, ry, rz. When ``spec``
    has point targets (positions ``targets`` ``(K, 3)`` in {D}), the platform motion moves the
    targets, ``p_k -> T_A^D H^-1 T_D^A p_k``, instead of ``T_D^A``.
    """
    sl = spec.slices()
    out = {}
    legs = np.arange(sl["legs"].start, sl["legs"].stop).reshape(6, 7)

    def moved(points):
        """``(n, 3, 6)``: points move by ``-(v + w x p) = [-I, [p]x] [v; w]`` under the twist [v; w]."""
        return np.concatenate([np.broadcast_to(-np.eye(3), (len(points), 3, 3)), skew(points)], axis=2)

    for key, joints, cols in (("base", model.base_joints, legs[:, 4:7]), ("platform", model.platform_joints, legs[:, 1:4])):
        N = np.zeros((spec.size, 6))
        N[cols] = moved(joints)
        if key == "base":
            N[sl["world_base"], :] = np.eye(6)
        elif "targets" in sl:
            R, t = model.platform_tool[:3, :3], model.platform_tool[:3, 3]
            q = np.asarray(targets).reshape(-1, 3) @ R.T + t
            cols_t = np.arange(sl["targets"].start, sl["targets"].stop).reshape(-1, 3)
            N[cols_t] = R.T @ moved(q)  # back in {D}
        else:
            N[sl["platform_tool"], :] = -adjoint_inverse(model.platform_tool)
        out[key] = N
    return out


def gauge_constraints(nominal: Hexapod, spec: ParameterSpec, which) -> np.ndarray:
    """Rows ``C`` ``(6 k, P)`` of the linearised gauge conditions ``C y = 0`` of the gauges ``which``:
    the joint corrections have no rigid part (sum of corrections and sum of moments about the
    nominal centroid vanish)."""
    sl = spec.slices()
    legs = np.arange(sl["legs"].start, sl["legs"].stop).reshape(6, 7)
    rows = []
    for key in which:
        joints = nominal.base_joints if key == "base" else nominal.platform_joints
        cols = legs[:, 4:7] if key == "base" else legs[:, 1:4]
        centred = joints - joints.mean(axis=0)
        C = np.zeros((6, spec.size))
        for i in range(6):
            C[:3, cols[i]] = np.eye(3)
            C[3:, cols[i]] = np.cross(np.eye(3), centred[i])  # e_k . (p x dp) = (e_k x p) . dp
        rows.append(C)
    return np.vstack(rows) if rows else np.zeros((0, spec.size))


def gauge_projector(nominal: Hexapod, state: CalibrationState, spec: ParameterSpec, which) -> np.ndarray:
    """``(P, P)`` oblique projector onto ``C y = 0`` along the gauge motions ``which`` at ``state``
    (identity when ``which`` is empty): maps a correction to its gauge-fixed value, to first order."""
    if not which:
        return np.eye(spec.size)
    Ng = np.hstack([gauge_directions(state.model, spec, state.targets)[k] for k in which])
    C = gauge_constraints(nominal, spec, which)
    return np.eye(spec.size) - Ng @ np.linalg.solve(C @ Ng, C)


def unseen_gauges(state: CalibrationState, spec: ParameterSpec, free: np.ndarray, scale: np.ndarray,
                  null: np.ndarray) -> list[str]:
    """The gauge motions the data cannot see: those touching no fixed parameter that lie in the
    span of the null directions ``null`` ``(P, k)`` (parameter units; compared in the scaled
    units ``scale`` ``(n_free,)`` of the free parameters)."""
    out = []
    Qb = np.linalg.qr(null[free] * scale[:, None])[0]
    for key, N in gauge_directions(state.model, spec, state.targets).items():
        if N[~free].any() or null.shape[1] < N.shape[1]:
            continue
        Ns = N[free] * scale[:, None]
        if np.linalg.norm(Ns - Qb @ (Qb.T @ Ns)) <= SPAN_RTOL * np.linalg.norm(Ns):
            out.append(key)
    return out


def apply_gauge(nominal: Hexapod, state, which):
    """Move ``state`` (a :class:`~hexcal.parameters.CalibrationState` or a Hexapod) along its exact
    gauge orbit so that its joints have no rigid offset from the nominal joints (their rigid fit
    onto the nominal joints is the identity), for the gauges ``which`` (``"base"``, ``"platform"``).
    Predictions are unchanged."""
    if isinstance(state, Hexapod):
        return apply_gauge(nominal, CalibrationState(state), which).model
    model = state.model
    changes = {}
    home = model.home
    targets = state.targets
    if "base" in which:
        G = rigid_fit(nominal.base_joints, model.base_joints)
        Gi = invert(G)
        changes["base_joints"] = model.base_joints @ Gi[:3, :3].T + Gi[:3, 3]
        changes["world_base"] = model.world_base @ G
        home = Gi @ home
    if "platform" in which:
        H = rigid_fit(nominal.platform_joints, model.platform_joints)
        Hi = invert(H)
        changes["platform_joints"] = model.platform_joints @ Hi[:3, :3].T + Hi[:3, 3]
        if len(targets):  # {D} stays; the targets move with the platform joints
            M = invert(model.platform_tool) @ Hi @ model.platform_tool
            targets = targets @ M[:3, :3].T + M[:3, 3]
        else:
            changes["platform_tool"] = Hi @ model.platform_tool
        home = home @ H
    if not changes:
        return state
    return state.replace(model=model.replace(home=home, **changes), targets=targets)


def align_frames(model: Hexapod, data: PoseMeasurements, platform: np.ndarray,
                 iterations: int = ALIGN_ITERATIONS) -> Hexapod:
    """The model with ``T_B^W`` and ``T_D^A`` re-estimated in closed form, joints kept.

    Solves ``T_meas,k ~ W . A_k . V`` for W (world_base) and V (platform_tool), with ``A_k`` the
    model's platform poses ``(N, 4, 4)``, by alternating rotation fits (nearest rotation to
    the summed correlations) and one linear least-squares solve for the two translations. This
    puts the start of the iterative fit near the solution even when the instrument frame is far
    from the base frame (a tracker or mocap placed anywhere).
    """
    Ra, ta = platform[:, :3, :3], platform[:, :3, 3]
    Rm, tm = data.poses[:, :3, :3], data.poses[:, :3, 3]
    RV = model.platform_tool[:3, :3]
    # K[i, j, k, l] = sum_n Rm[n, i, j] Ra[n, k, l], once: each alternation is then O(1) in n
    K = (Rm.reshape(-1, 9).T @ Ra.reshape(-1, 9)).reshape(3, 3, 3, 3)
    for _ in range(iterations):
        RW = nearest_rotation(np.einsum("ijkl,lj->ik", K, RV))  # sum_n Rm (Ra RV)^T
        RV = nearest_rotation(np.einsum("lkji,lj->ik", K, RW))  # sum_n (RW Ra)^T Rm
    # t_m = RW (Ra p_V + t_a) + t_W: linear in (t_W, p_V)
    n = len(data)
    A = np.zeros((3 * n, 6))
    A[:, :3] = np.tile(np.eye(3), (n, 1))
    A[:, 3:] = (RW @ Ra).reshape(3 * n, 3)
    b = (tm - ta @ RW.T).ravel()
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    return model.replace(world_base=make_transform(RW, sol[:3]), platform_tool=make_transform(RV, sol[3:]))
