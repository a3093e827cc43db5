"""Residuals and analytic Jacobians of each measurement type, whitened, grouped by pose.

Every measurement type turns a :class:`~hexcal.parameters.CalibrationState` into a vector of
*whitened* residuals ``r`` (unit variance under the noise model) and its Jacobian ``J = d pred / d y``
(so a Gauss-Newton step solves ``J dy ~ r``), with each row tagged by the pose it belongs to:

* :class:`PoseResiduals` (forward formulation): the body-frame pose error of Eq. 19 between the
  forward kinematics of the leg readings and the measured ``T_D^W``; 6 rows per pose, weighted by
  the pose sigmas or by a per-pose covariance (e.g. from a rigid registration).
* :class:`LegResiduals` (implicit formulation, Zhuang, Yan & Masory 1998): the actual leg length
  from the reading minus the inverse kinematics of the *measured* pose; no forward kinematics in
  the loop. The pose covariance ``C`` is propagated through the inverse kinematic Jacobian ``K``
  (``Sigma_L = K C K^T + sigma_leg^2 I``, 6x6 per pose, the second term for leg-reading and
  leg-model noise) and the residuals are whitened with its Cholesky factor.
* :class:`PointResiduals`: measured target positions in {W} minus ``T_D^W p_k``; 3 rows per
  observation. Its Jacobian is ``R_D (J_v - [p_k]x J_w)`` on the tool-twist Jacobian, plus ``R_D``
  on the target's own columns.

Sessions: each pose is evaluated with its session's model (:meth:`CalibrationState.session_model`);
session-shift columns are filled for the poses of their session only. Each pose's operating
conditions (``data.conditions``) reach the model terms that read them. SI units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import KinematicsError
from .frames import adjoint_inverse, invert, position_orientation_errors, pose_error, skew, twist_derivative
from .information import sigma_weights
from .jacobian import pose_jacobian
from .kinematics import forward_kinematics, joint_lengths, platform_pose
from .measurements import PointMeasurements, PoseMeasurements
from .parameters import CalibrationState, ParameterSpec
from .terms import TermContext, pose_kinematics, take_conditions

__all__ = [
    "ResidualSummary",
    "PoseResiduals",
    "LegResiduals",
    "PointResiduals",
    "tool_jacobian",
    "leg_residuals",
    "session_index",
]


@dataclass(frozen=True)
class ResidualSummary:
    """Per-pose position (m) and orientation (rad) errors, and their RMS and maximum.

    ``orientation`` is None when orientation is not measured (point targets); ``legs`` ``(N, 6)``
    holds leg-length residuals (m: actual length from the reading minus the inverse kinematics of
    the measured pose) when full poses are measured.
    """

    position: np.ndarray
    orientation: np.ndarray | None
    legs: np.ndarray | None = None

    def subset(self, keep: np.ndarray) -> "ResidualSummary":
        """The summary of the poses where ``keep`` ``(N,)`` is True."""
        pick = lambda x: None if x is None else x[keep]  # noqa: E731
        return ResidualSummary(self.position[keep], pick(self.orientation), pick(self.legs))

    @property
    def rms_position(self) -> float:
        return _rms(self.position)

    @property
    def rms_orientation(self) -> float:
        return _rms(self.orientation)

    @property
    def max_position(self) -> float:
        return _max(self.position)

    @property
    def max_orientation(self) -> float:
        return _max(self.orientation)

    @property
    def rms_legs(self) -> float:
        return float("nan") if self.legs is None else float(np.sqrt(np.mean(self.legs**2)))

    @property
    def max_legs(self) -> float:
        return float("nan") if self.legs is None else float(np.max(np.abs(self.legs)))


def _finite(x):
    return np.zeros(0) if x is None else x[np.isfinite(x)]


def _rms(x) -> float:
    """RMS over the finite entries (poses whose forward kinematics failed are NaN); NaN if none."""
    x = _finite(x)
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _max(x) -> float:
    x = _finite(x)
    return float(np.max(x)) if x.size else float("nan")


def session_index(sessions, labels) -> np.ndarray:
    """Index into ``labels`` of each pose's session label; unknown labels are an error."""
    lookup = {s: k for k, s in enumerate(labels)}
    missing = sorted(set(sessions) - set(lookup))
    if missing:
        raise KinematicsError(f"session {missing[0]!r} is not one of the calibrated sessions ({', '.join(labels)})")
    return np.array([lookup[s] for s in sessions], dtype=int)


def _groups(sess: np.ndarray):
    return [(s, np.flatnonzero(sess == s)) for s in np.unique(sess)]


def session_forward_kinematics(state: CalibrationState, readings, sess, initial=None, conditions=None):
    """Forward kinematics of each pose with its session's model (``sess`` ``(n,)``: session
    indices): platform poses ``T_A^B`` and tool poses ``T_D^W`` ``(n, 4, 4)``, and convergence
    flags ``(n,)``; ``initial`` ``(n, 4, 4)``: optional starting platform poses; ``conditions``
    the poses' operating conditions."""
    n = len(readings)
    platform, poses, ok = np.zeros((n, 4, 4)), np.zeros((n, 4, 4)), np.zeros(n, dtype=bool)
    for s, idx in _groups(sess):
        fk = forward_kinematics(state.session_model(s), readings[idx], None if initial is None else initial[idx],
                                conditions=take_conditions(conditions, idx))
        platform[idx], poses[idx], ok[idx] = fk.platform, fk.poses, fk.converged
    # poses that did not converge are flagged in ``ok``; identity stands in so that the arrays stay finite
    platform[~ok] = np.eye(4)
    poses[~ok] = np.eye(4)
    return platform, poses, ok


def tool_jacobian(spec: ParameterSpec, state: CalibrationState, T_base_platform, readings, sess,
                  conditions=None) -> np.ndarray:
    """Identification Jacobian ``(n, 6, P)`` of the tool body twist, with session columns.

    ``sess`` ``(n,)`` is each pose's session index; core columns come from
    :func:`hexcal.jacobian.pose_jacobian` with the session's model (and the poses' operating
    ``conditions``).
    """
    groups = _groups(sess)
    if len(groups) == 1 and groups[0][0] == 0:  # one session: the core columns are all there is
        return pose_jacobian(state.session_model(0), spec, T_base_platform, readings, conditions)
    n = len(readings)
    J = np.zeros((n, 6, spec.size))
    sl = spec.slices()
    for s, idx in groups:
        m = state.session_model(s)
        J[idx] = pose_jacobian(m, spec, T_base_platform[idx], readings[idx], take_conditions(conditions, idx))
        if s == 0:
            continue
        if "session_world" in sl:
            c = sl["session_world"].start + 6 * (s - 1)
            if m.pose_dependent:  # the left shift is the body twist Ad(W^-1) of the world_base columns
                J[idx, :, c:c + 6] = J[idx][:, :, sl["world_base"]] @ adjoint_inverse(m.world_base)
            else:
                tool = m.world_base @ T_base_platform[idx] @ m.platform_tool
                E = m.tool_correction(take_conditions(conditions, idx), len(idx))
                J[idx, :, c:c + 6] = adjoint_inverse(tool if E is None else tool @ E)
        if "session_offsets" in sl:
            c = sl["session_offsets"].start + 6 * (s - 1)
            J[idx, :, c:c + 6] = J[idx][:, :, sl["legs"].start:sl["legs"].stop:7]
        if "session_gains" in sl:
            c = sl["session_gains"].start + 6 * (s - 1)
            J[idx, :, c:c + 6] = J[idx][:, :, sl["gains"]]
    return J


def leg_residuals(state: CalibrationState, readings, poses, sess, conditions=None, contexts=None) -> np.ndarray:
    """Leg-length residuals ``(n, 6)`` (m): actual length from the reading minus the inverse
    kinematics of the measured tool pose, per session (pose-dependent terms at the measured pose,
    with the statics of ``contexts`` ``{session: TermContext}`` at those poses and ``state`` when given)."""
    out = np.zeros((len(readings), 6))
    for s, idx in _groups(sess):
        m = state.session_model(s)
        P = platform_pose(m, poses[idx], take_conditions(conditions, idx))
        cache = contexts[s].cache if m.pose_dependent and contexts else None
        out[idx] = (m.actual_lengths(readings[idx], take_conditions(conditions, idx), P if m.pose_dependent else None,
                                     cache) - joint_lengths(m, P))
    return out


def _pose_dependent_columns(Ji, Ki, sl, s, m, ctx, L, d, columns=True) -> np.ndarray:
    """Implicit formulation with a pose-dependent term (in place on ``Ji``): the actual length
    moves with the platform pose ``x`` that the frames give the measured {D}
    (``d actual = d (D dx + d delta/dp dp)``, ``dx = M^-1 d lambda``), and with the geometry at a
    fixed pose; returns the pose-to-leg map ``(I - d D M^-1) K`` of the residual (only that when
    ``columns`` is false). ``d`` ``(n, 6, 6)`` is diagonal: it scales rows."""
    slope = np.diagonal(d, axis1=1, axis2=2)[:, :, None]  # (n, 6, 1)
    D = sum(t.pose_derivative(L, ctx) for t in m.terms if t.pose_dependent)
    E = slope * (D @ pose_kinematics(ctx, inverse=True)["Minv"])  # leg lengths -> actual-length change through the pose
    if not columns:
        return Ki - E @ Ki
    total = None  # d . d delta/d(geometry), summed over the terms (one term's arrays as they are)
    for t in m.terms:
        g = t.geometry_derivative(L, ctx, d) if t.pose_dependent else None
        if g is not None:
            total = g if total is None else {k: total[k] + g[k] for k in g}
    for frame in ("world_base", "platform_tool"):
        F = Ji[:, :, sl[frame]].copy()
        Ji[:, :, sl[frame]] = F - E @ F - (0 if total is None else total[frame])
    if s > 0 and "session_world" in sl:
        c = sl["session_world"].start + 6 * (s - 1)
        Ji[:, :, c:c + 6] = Ji[:, :, sl["world_base"]] @ adjoint_inverse(m.world_base)
    if total is not None:
        Ji[:, :, sl["legs"]].reshape(len(Ji), 6, 6, 7)[..., 1:] -= total["joints"]  # a view into Ji
    return Ki - E @ Ki


def _whitener(cov: np.ndarray) -> np.ndarray:
    """``L^-1`` (``(n, d, d)``) of the Cholesky factors of covariances ``(n, d, d)``."""
    return np.linalg.inv(np.linalg.cholesky(cov))


@dataclass
class Evaluation:
    """Residuals at one state: whitened rows ``r``, flags, and what the Jacobian reuses."""

    r: np.ndarray
    ok: np.ndarray
    cache: dict = field(default_factory=dict)


class _Base:
    rows_per_pose = 6

    def __init__(self, data, labels):
        self.data = data
        self.ids = data.ids
        self.labels = labels
        self.sess = session_index(data.sessions, labels)
        self.n = len(data)
        self.group = np.repeat(np.arange(self.n), self.rows_per_pose)
        self.starts = np.arange(self.n + 1) * self.rows_per_pose

    def rows(self, start, stop) -> slice:
        """Rows of poses ``start .. stop - 1``."""
        return slice(self.starts[start], self.starts[min(stop, self.n)])

    def dims(self) -> np.ndarray:
        """Number of residual rows of each pose, shape (N,)."""
        return np.diff(self.starts)


class PoseResiduals(_Base):
    """Forward formulation on full-pose measurements (FK in the loop)."""

    kind = "pose"

    def __init__(self, data: PoseMeasurements, labels, sigma_position: float, sigma_orientation: float):
        super().__init__(data, labels)
        # per-pose whitening matrices when the poses carry covariances, else per-component weights
        self.W = None if data.covariance is None else _whitener(data.covariance)
        self.w = sigma_weights(sigma_position, sigma_orientation)

    def _whiten(self, x, sel=slice(None)):
        """Whitened rows of ``x`` ``(n, 6)`` or ``(n, 6, P)`` for the poses ``sel``."""
        if self.W is None:  # in place: x is always a fresh array here
            x *= self.w if x.ndim == 2 else self.w[:, None]
            return x
        return np.einsum("nij,nj...->ni...", self.W[sel], x)

    def evaluate(self, state, previous: Evaluation | None = None) -> Evaluation:
        init = None if previous is None else previous.cache["platform"]
        platform, poses, ok = session_forward_kinematics(state, self.data.readings, self.sess, init,
                                                         self.data.conditions)
        r = self._whiten(pose_error(poses, self.data.poses)).ravel()
        return Evaluation(r, ok, {"platform": platform, "poses": poses})

    def jacobian(self, spec, state, ev, start, stop) -> np.ndarray:
        sel = slice(start, stop)
        J = tool_jacobian(spec, state, ev.cache["platform"][sel], self.data.readings[sel], self.sess[sel],
                          take_conditions(self.data.conditions, sel))
        return self._whiten(J, sel).reshape(-1, spec.size)

    def summary(self, state, ev, brief: bool = False) -> ResidualSummary:
        p, o = position_orientation_errors(ev.cache["poses"], self.data.poses)
        p, o = np.where(ev.ok, p, np.nan), np.where(ev.ok, o, np.nan)
        return ResidualSummary(p, o, leg_residuals(state, self.data.readings, self.data.poses, self.sess,
                                                   self.data.conditions))


class LegResiduals(_Base):
    """Implicit formulation: leg-length residuals of the measured poses (no FK in the loop)."""

    kind = "legs"

    def __init__(self, data: PoseMeasurements, labels, sigma_position: float, sigma_orientation: float,
                 sigma_leg: float = 0.0):
        super().__init__(data, labels)
        self.sigma_leg = sigma_leg
        if data.covariance is not None:
            self.C = np.array(data.covariance)
        else:
            self.C = np.broadcast_to(np.diag(np.repeat([sigma_position, sigma_orientation], 3) ** 2), (self.n, 6, 6))

    def _linearise(self, spec, state, sel, columns=True, contexts=None):
        """Residuals ``(n, 6)``, Jacobian ``(n, 6, P)`` of IK length minus actual length, and the
        pose-to-leg map ``K`` ``(n, 6, 6)`` (body twist of the measured {D} -> leg lengths); without
        ``columns`` the Jacobian's pose-dependent-term corrections are left out (for the residuals).

        ``contexts`` ``{session: TermContext}``: the pose-dependent terms' contexts of all the poses
        at ``state`` (their statics), filled when ``sel`` is every pose, taken from for a block."""
        readings, poses, sess = self.data.readings[sel], self.data.poses[sel], self.sess[sel]
        conditions = take_conditions(self.data.conditions, sel)
        n = len(readings)
        J = np.zeros((n, 6, spec.size))
        K = np.zeros((n, 6, 6))
        res = np.zeros((n, 6))
        sl = spec.slices()
        for s, idx in _groups(sess):
            m = state.session_model(s)
            cond = take_conditions(conditions, idx)
            T = platform_pose(m, poses[idx], cond)  # with a pose correction, of the measured pose less its offset
            R, t = T[:, :3, :3], T[:, :3, 3]
            ra = np.einsum("njk,ik->nij", R, m.platform_joints)
            P = ra + t[:, None, :]
            legs = P - m.base_joints
            L = np.linalg.norm(legs, axis=-1)
            u = legs / L[..., None]
            Tp = T if m.pose_dependent else None  # pose-dependent terms at the measured pose
            ctx = TermContext(m, cond, Tp)
            if m.pose_dependent and contexts is not None:
                if sel == slice(None):
                    contexts[s] = ctx
                else:  # the block's poses of the session, consecutive in its context
                    first = np.count_nonzero(self.sess[:sel.start] == s)
                    ctx = contexts[s].take(slice(first, first + len(idx)))
            if m.pose_dependent:  # the inverse first: the leg forces, their derivatives and the coupling share it
                pose_kinematics(ctx, inverse=True)
            res[idx] = m.actual_lengths(readings[idx], cond, Tp, ctx.cache) - L
            uA = np.einsum("nji,nkj->nki", R, u)  # R^T u_i, leg direction in {A}
            right_A = np.concatenate([uA, np.cross(m.platform_joints, uA)], axis=-1)  # right twist of {A}
            Ad_tool = adjoint_inverse(invert(m.platform_tool))  # Ad(T_D^A)
            Ki = right_A @ Ad_tool
            E = m.tool_correction(cond, len(idx))
            # a twist of the measured {D} moves the offset-free pose by Ad(E) of it
            K[idx] = Ki if E is None else Ki @ adjoint_inverse(invert(E))
            left_B = np.concatenate([u, np.cross(P, u)], axis=-1)  # left twist of {A} in {B}
            Ji = np.zeros((len(idx), 6, spec.size))
            Ji[:, :, sl["world_base"]] = -left_B
            lg = np.zeros((len(idx), 6, 6, 7))
            eye = np.eye(6)
            lg[:, :, :, 0] = -eye
            lg[:, :, :, 1:4] = eye[None, :, :, None] * np.einsum("nij,njk->nik", u, R)[:, :, None, :]
            lg[:, :, :, 4:7] = -eye[None, :, :, None] * u[:, :, None, :]
            Ji[:, :, sl["platform_tool"]] = -Ki
            # d(actual length) / d(g q + o): 1, or 1 / (1 - delta') with terms of the length
            d = m.length_slope(res[idx] + L, cond, Tp)[:, :, None] * eye
            lg[:, :, :, 0] = -d
            Ji[:, :, sl["legs"]] = lg.reshape(len(idx), 6, 42)
            if "gains" in sl:
                Ji[:, :, sl["gains"]] = -d * readings[idx][:, None, :]
            for term in m.leg_terms:
                basis = term.basis(res[idx] + L, ctx)  # (n, 6, k)
                Ji[:, :, sl[term.name]] = -(d[:, :, :, None] * basis[:, None, :, :]).reshape(len(idx), 6, -1)
            for term in (t for t in m.terms if t.acts_on_tool):  # the offset moves the offset-free pose by -Ad(E) D
                KD = -K[idx] @ twist_derivative(term.tool_twist(ctx, len(idx)))
                Ji[:, :, sl[term.name]] = (KD[:, :, :, None] * term.tool_basis(ctx, len(idx))[:, None, None, :]).reshape(
                    len(idx), 6, -1)
            if s > 0 and "session_world" in sl:
                c = sl["session_world"].start + 6 * (s - 1)
                Ji[:, :, c:c + 6] = -left_B @ adjoint_inverse(m.world_base)
            if s > 0 and "session_offsets" in sl:
                c = sl["session_offsets"].start + 6 * (s - 1)
                Ji[:, :, c:c + 6] = -d
            if s > 0 and "session_gains" in sl:
                c = sl["session_gains"].start + 6 * (s - 1)
                Ji[:, :, c:c + 6] = -d * readings[idx][:, None, :]
            if m.pose_dependent:
                K[idx] = _pose_dependent_columns(Ji, Ki, sl, s, m, ctx, res[idx] + L, d, columns)
            J[idx] = Ji
        return res, J, K

    def _whiten(self, K, sel):
        return _whitener(K @ self.C[sel] @ np.swapaxes(K, 1, 2) + self.sigma_leg**2 * np.eye(6))

    def evaluate(self, state, previous=None) -> Evaluation:
        spec = ParameterSpec.for_model(state.model, gains=False)
        contexts = {}
        res, _, K = self._linearise(spec, state, slice(None), columns=False, contexts=contexts)
        W = self._whiten(K, slice(None))
        return Evaluation(np.einsum("nij,nj->ni", W, res).ravel(), np.ones(self.n, dtype=bool),
                          {"W": W, "state": state, "contexts": contexts})

    def jacobian(self, spec, state, ev, start, stop) -> np.ndarray:
        sel = slice(start, stop)
        contexts = ev.cache["contexts"] if ev.cache.get("state") is state else None  # the statics at this state
        _, J, _ = self._linearise(spec, state, sel, contexts=contexts)
        return np.einsum("nij,njp->nip", ev.cache["W"][sel], J).reshape(-1, spec.size)

    def summary(self, state, ev, brief: bool = False) -> ResidualSummary:
        legs = leg_residuals(state, self.data.readings, self.data.poses, self.sess, self.data.conditions,
                             ev.cache["contexts"] if ev.cache.get("state") is state else None)
        if brief:  # during the iterations: no forward kinematics
            nan = np.full(self.n, np.nan)
            return ResidualSummary(nan, nan, legs)
        _, poses, ok = session_forward_kinematics(state, self.data.readings, self.sess,
                                                  conditions=self.data.conditions)
        p, o = position_orientation_errors(poses, self.data.poses)
        return ResidualSummary(np.where(ok, p, np.nan), np.where(ok, o, np.nan), legs)


class PointResiduals(_Base):
    """Point targets measured in {W}: 3 rows per observation, grouped by pose."""

    kind = "points"

    def __init__(self, data: PointMeasurements, labels, sigma_point: float):
        self.data, self.ids, self.labels = data, data.ids, labels
        self.sess = session_index(data.sessions, labels)
        self.n = len(data)
        counts = np.bincount(data.pose_index, minlength=self.n)
        self.starts = np.concatenate([[0], np.cumsum(3 * counts)])
        self.group = np.repeat(data.pose_index, 3)
        self.obs_starts = np.concatenate([[0], np.cumsum(counts)])
        self.w = 1.0 / sigma_point

    def _predict(self, state, poses, obs):
        p = state.targets[self.data.target_index[obs]]
        T = poses[self.data.pose_index[obs]]
        return np.einsum("nij,nj->ni", T[:, :3, :3], p) + T[:, :3, 3]

    def evaluate(self, state, previous=None) -> Evaluation:
        init = None if previous is None else previous.cache["platform"]
        platform, poses, ok = session_forward_kinematics(state, self.data.readings, self.sess, init,
                                                         self.data.conditions)
        e = self.data.points - self._predict(state, poses, slice(None))
        return Evaluation((e * self.w).ravel(), ok, {"platform": platform, "poses": poses})

    def jacobian(self, spec, state, ev, start, stop) -> np.ndarray:
        sel = slice(start, stop)
        obs = slice(self.obs_starts[start], self.obs_starts[min(stop, self.n)])
        Jt = tool_jacobian(spec, state, ev.cache["platform"][sel], self.data.readings[sel], self.sess[sel],
                           take_conditions(self.data.conditions, sel))
        pi = self.data.pose_index[obs] - start
        ti = self.data.target_index[obs]
        R = ev.cache["poses"][self.data.pose_index[obs], :3, :3]
        p = state.targets[ti]
        J = np.einsum("nij,njp->nip", R, Jt[pi, :3] - np.einsum("nij,njp->nip", skew(p), Jt[pi, 3:]))
        c0 = spec.slices()["targets"].start
        rows = np.arange(len(ti))
        for c in range(3):
            J[rows, :, c0 + 3 * ti + c] = R[:, :, c]
        return (J * self.w).reshape(-1, spec.size)

    def summary(self, state, ev, brief: bool = False) -> ResidualSummary:
        e = self.data.points - self._predict(state, ev.cache["poses"], slice(None))
        sq = np.bincount(self.data.pose_index, weights=np.sum(e**2, axis=1), minlength=self.n)
        cnt = np.maximum(np.bincount(self.data.pose_index, minlength=self.n), 1)
        pos = np.sqrt(sq / cnt)
        return ResidualSummary(np.where(ev.ok, pos, np.nan), None, None)
