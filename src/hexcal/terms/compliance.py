"""Axial leg compliance: each leg stretches with the axial force it carries, from the statics of
the pose (payload weight, per-pose extra load) or from load cells' measured leg forces.

:data:`LOAD_COLUMNS` and :data:`FORCE_COLUMNS` are the operating-condition columns it reads.
Everything SI; arrays batch-first ``(N, 6)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import Term, TermContext, TermCurve, pose_kinematics

LOAD_COLUMNS = ("fx", "fy", "fz", "mx", "my", "mz")  # extra load on {D}: force (N) and moment (N m) in {W}
FORCE_COLUMNS = tuple(f"f{i}" for i in range(1, 7))  # measured axial leg forces, N, tension positive
STANDARD_GRAVITY = 9.80665  # m/s^2
# a model file's gravity further from STANDARD_GRAVITY than this (m/s^2; 9.78 at the equator, 9.83 at the
# poles) is a direction, a zero or another unit (mm/s^2), not the acceleration of gravity
GRAVITY_TOLERANCE = 0.1


def _add_cross_matrix(out: np.ndarray, v: np.ndarray) -> None:
    """``out += [v]x`` for blocks ``out`` ``(N, 3, 3)`` (views) and vectors ``v`` ``(N, 3)``, entry by entry."""
    for (i, j), x in zip(((1, 2), (2, 0), (0, 1)), v.T):
        out[:, i, j] -= x
        out[:, j, i] += x


def _unbalance_by_pose(k: dict, F: np.ndarray, forces, points) -> np.ndarray:
    """``d(w - M^T F)/dx`` ``(N, 6, 6)`` at fixed leg forces ``F`` ``(N, 6)``: how a platform motion
    unbalances the wrench (the loads' points turn with the platform, the legs turn), for the legs
    ``k`` of :func:`pose_kinematics` and the point loads ``forces`` at ``points`` ``(N, 3)``.

    With ``m_i = S_i u_i`` the rows of ``M``, ``S_i = [I; [r_i]x]`` and ``du_i = P_i dl_i``,
    ``P_i = (I - u_i u_i^T) / L_i``: ``d(M^T F)/dx = sum_i (F_i / L_i) (S_i S_i^T - m_i m_i^T)
    + blkdiag(0, sum_i F_i [u_i]x [r_i]x)``, in closed form (no per-leg 3 x 3 products)."""
    u, r, M = k["u"], k["r"], k["M"]
    g = F / k["L"]
    H = np.swapaxes(M * g[..., None], 1, 2) @ M  # sum g_i m_i m_i^T, the negated last term
    rho = np.einsum("ni,nij->nj", g, r)  # sum g_i r_i: [rho]x in the off-diagonal blocks
    _add_cross_matrix(H[:, :3, 3:], rho)
    _add_cross_matrix(H[:, 3:, :3], -rho)
    # the lower-right block less sum g_i (|r_i|^2 I - r_i r_i^T) + sum F_i (r_i u_i^T - (u_i . r_i) I), plus
    # dw/dx: d(p x f) = [f]x [p]x dw per load, [f]x [p]x = p f^T - (f . p) I; the identities' sum last
    p, f = np.stack(points, axis=1), np.stack(forces, axis=1)  # (N, loads, 3)
    legs = g[..., None] * r - F[..., None] * u  # g_i r_i - F_i u_i
    H[:, 3:, 3:] += np.swapaxes(r, 1, 2) @ legs + np.swapaxes(p, 1, 2) @ f
    diagonal = np.einsum("nij,nij->n", legs, r) + np.einsum("nlj,nlj->n", p, f)
    g_sum = g.sum(axis=1)
    for i in range(3):
        H[:, i, i] -= g_sum
        H[:, 3 + i, 3 + i] -= diagonal
    return H


def _unbalance_by_joints(k: dict, F: np.ndarray) -> np.ndarray:
    """``-d(M^T F)/d(joint)`` at a fixed pose and fixed leg forces ``F`` ``(N, 6)``, entry-major
    ``(6, leg j, 6, N)``: leg j's platform joint ``a_j`` (x y z), then its base joint ``b_j``.

    ``d(M^T F)/db_j = -F_j S_j P_j`` and ``d(M^T F)/da_j = F_j (S_j P_j - [0; [u_j]x]) R``
    (:func:`_unbalance_by_pose`), each entry one ``(N,)`` vector (no short inner loops), the
    skew entries added in place."""
    n = len(F)
    # u_j, r_j and r_j x u_j (3, leg, N); the forces (leg, N); R (3, 3, N)
    u, r, ru = (np.ascontiguousarray(np.transpose(x, (2, 1, 0))) for x in (k["u"], k["r"], k["M"][..., 3:]))
    F, R = F.T, np.ascontiguousarray(np.transpose(k["R"], (1, 2, 0)))
    uT = np.swapaxes(u, 0, 1)[None]  # u_j^T: (1, leg, 3, N)
    out = np.empty((6, 6, 6, n))
    SP = out[:, :, 3:]  # F_j S_j P_j, S_j P_j = [I; [r_j]x] (I - u_j u_j^T) / L_j
    np.multiply(u[:, :, None], uT, out=SP[:3])
    np.multiply(ru[:, :, None], uT, out=SP[3:])
    np.negative(SP, out=SP)
    cyclic = ((0, 1, 2), (1, 2, 0), (2, 0, 1))  # [v]x[a, b] = -v[c], [v]x[b, a] = v[c]
    for a, b, c in cyclic:
        SP[a, :, a] += 1.0
        SP[3 + a, :, b] -= r[c]
        SP[3 + b, :, a] += r[c]
    SP *= (F / k["L"].T)[None, :, None]
    turn = SP.copy()  # F_j (S_j P_j - [0; [u_j]x]), times R below
    for a, b, c in cyclic:
        turn[3 + a, :, b] += F * u[c]
        turn[3 + b, :, a] -= F * u[c]
    turn = turn.reshape(36, 3, n)
    for b in range(3):  # - turn R, column by column
        col = out.reshape(36, 6, n)[:, b]
        np.multiply(turn[:, 0], R[0, b], out=col)
        col += turn[:, 1] * R[1, b]
        col += turn[:, 2] * R[2, b]
        np.negative(col, out=col)
    return out


def _unbalance_by_frames(forces, points, moment, RV: np.ndarray, weight: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``d(w - M^T F)/d(frame twists)`` ``(N, 6, 12)`` at a fixed pose and leg forces, the columns
    of the twists of ``world_base`` then ``platform_tool``: the first turns the point loads
    ``forces`` ``(N, 3)`` at ``points`` and the pure ``moment`` in {B} (``d f = [f]x dw``), the
    second moves the payload's point and the extra load's on the platform (``d p = R_V' (dt - [p_D]x dw)``,
    ``R_V' = R R_V`` ``(N, 3, 3)``); ``weight`` ``(3,)`` in {B}, ``centre`` the payload's point in {D}."""
    n = len(RV)
    p, f = np.stack(points, axis=1), np.stack(forces, axis=1)  # (N, loads, 3)
    frames = np.zeros((n, 6, 12))
    _add_cross_matrix(frames[:, :3, 3:6], f.sum(axis=1))
    frames[:, 3:, 3:6] = np.swapaxes(f, 1, 2) @ p  # d(p x f) = p x [f]x dw = (f p^T - (p . f) I) dw per load
    _add_cross_matrix(frames[:, 3:, 3:6], moment)
    along = np.einsum("nlj,nlj->n", p, f)
    for i in range(3):
        frames[:, 3 + i, 3 + i] -= along
    turned = np.cross(weight, RV, axisb=1, axisc=1)  # [weight]x R_V'
    frames[:, 3:, 9:] = np.cross(turned, centre)  # [weight]x R_V' [p_D]x, row by row
    if len(forces) > 1:
        turned += np.cross(forces[1][:, :, None], RV, axisa=1, axisb=1, axisc=1)
    frames[:, 3:, 6:9] = -turned
    return frames


def _gravity(reader, key: str, value) -> np.ndarray:
    """The gravity ``(3,)`` of a model-file table (m/s^2 in {W}), or the error naming ``key`` when its
    length is not within :data:`GRAVITY_TOLERANCE` of :data:`STANDARD_GRAVITY`."""
    g = reader.numbers(key, value, (3,))
    if abs(np.linalg.norm(g) - STANDARD_GRAVITY) > GRAVITY_TOLERANCE:
        reader.error(key, f"expected the acceleration of gravity in m/s^2 (length about {STANDARD_GRAVITY:g}, e.g. "
                     f"[0, 0, -{STANDARD_GRAVITY:g}]), got length {np.linalg.norm(g):.6g}: a direction or another "
                     "unit?")
    return g


@dataclass(frozen=True, eq=False)
class LegCompliance(Term):
    """Axial leg compliance: each leg stretches in proportion to the axial force it carries,
    ``delta_i = c_i F_i`` (tension positive: a leg in tension gets longer).

    The leg forces come from the statics of the pose: the wrench ``w`` on the platform (about the
    origin of {A}, axes of {B}) of the payload's weight (``mass`` at ``centre_of_mass`` in {D},
    ``gravity`` in {W}) and of an optional per-pose extra load (columns ``fx fy fz`` in N and
    ``mx my mz`` in N m, in {W}, about the origin of {D}) is carried by the legs,
    ``M^T F = w`` with ``M`` the kinematic Jacobian (:func:`hexcal.kinematics.kinematic_jacobian`),
    so ``F = M^-T w``. Load cells' measured forces (columns ``f1 ... f6``, N) replace the statics
    where the file gives them.

    Attributes
    ----------
    coefficients : ndarray, shape (6, 1)
        ``c_i``, m/N.
    mass : float
        Payload mass, kg (0: only the file's load columns load the legs).
    centre_of_mass : ndarray, shape (3,)
        Payload centre of mass in {D}, m.
    gravity : ndarray, shape (3,)
        Gravitational acceleration in {W}, m/s^2 (default ``(0, 0, -9.80665)``: -z_W is down).
    """

    coefficients: np.ndarray
    mass: float = 0.0
    centre_of_mass: np.ndarray = None
    gravity: np.ndarray = None

    name = "compliance"
    title = "axial leg compliance"
    suffixes = ("c",)
    unit = "compliance"
    columns = LOAD_COLUMNS + FORCE_COLUMNS
    pose_dependent = True
    component_scale = 1e4  # N: a compliance times a leg force of 10 kN is a length
    needs = "a payload in the model's [terms.compliance], or all the load columns fx ... mz, or all the leg forces f1 ... f6"
    aliases = {
        "offset": "the leg force hardly changed over the poses, so the leg's stretch was a constant length, the "
                  "same as an offset: vary the load (extra load columns, or poses that shift the payload's weight "
                  "between the legs)",
        "gain": "the leg force changed in proportion to the leg reading, so the stretch was the same as a gain "
                "error: vary the load independently of the stroke",
    }
    json_convention = (
        "null, or the axial leg compliance delta_i = coefficients[i][0] * F_i added to the strut length (m/N, "
        "tension positive), F = M^-T w the leg forces carrying the wrench w on the platform (about the origin of {A}, "
        "axes of {B}) of the payload (mass kg at centre_of_mass in {D}, gravity m/s^2 in {W}) and of an extra load "
        "(per-pose columns fx fy fz N, mx my mz N m in {W} about the origin of {D}), M the kinematic Jacobian "
        "(rows [u_i, (R a_i) x u_i]); measured leg forces f1..f6 (N) replace F where given")

    def __post_init__(self):
        c = np.array(self.coefficients, dtype=float).reshape(-1, 1) if np.size(self.coefficients) == 6 else \
            np.array(self.coefficients, dtype=float)
        if c.shape != (6, 1):
            raise ValueError(f"compliance coefficients: expected 6 values, got shape {c.shape}")
        com = np.zeros(3) if self.centre_of_mass is None else np.array(self.centre_of_mass, dtype=float)
        g = np.array([0.0, 0.0, -STANDARD_GRAVITY]) if self.gravity is None else np.array(self.gravity, dtype=float)
        if com.shape != (3,) or g.shape != (3,):
            raise ValueError("compliance: centre_of_mass and gravity are 3-vectors")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(com)) and np.all(np.isfinite(g))):
            raise ValueError("compliance: values must be finite")
        if not (math.isfinite(self.mass) and self.mass >= 0):
            raise ValueError(f"compliance mass: must be a mass >= 0 kg, got {self.mass!r}")
        for name, value in (("coefficients", c), ("centre_of_mass", com), ("gravity", g)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "mass", float(self.mass))

    def replace(self, coefficients) -> "LegCompliance":
        return LegCompliance(coefficients, self.mass, self.centre_of_mass, self.gravity)

    @classmethod
    def start(cls, model, argument, old=None) -> "LegCompliance":
        """Zero compliance; an ``old`` term keeps its payload and coefficients."""
        return cls(np.zeros((6, 1))) if old is None else old

    @classmethod
    def size(cls, argument) -> int:
        return 6

    @classmethod
    def supported(cls, model, conditions) -> bool:
        """A payload in the model's term, or a full set of load or force columns (:attr:`needs`)."""
        old = model.term(cls.name)
        have = set(conditions or ())
        return (old is not None and old.mass > 0) or set(LOAD_COLUMNS) <= have or set(FORCE_COLUMNS) <= have

    def required_columns(self, conditions=None) -> tuple:
        """Without a payload the legs are loaded by the file: a full set of ``fx ... mz`` or of
        ``f1 ... f6``; a set given in part must be complete."""
        have = set(conditions or ())
        missing = ()
        for group in (LOAD_COLUMNS, FORCE_COLUMNS):
            if have & set(group):
                missing += tuple(c for c in group if c not in have)
        if not missing and self.mass == 0 and not (have & set(self.columns)):
            missing = LOAD_COLUMNS[:1]
        return missing

    # -- the statics of the pose --
    def _loads(self, context: TermContext):
        """Point forces ``(N, 3)`` in {B} with their points ``rho`` ``(N, 3)`` relative to the origin
        of {A} (axes of {B}), and the extra pure moment ``(N, 3)`` in {B}."""
        model, T = context.model, context.platform
        n = len(T)
        Rw = model.world_base[:3, :3].T  # {W} axes -> {B} axes
        R = T[:, :3, :3]
        V = model.platform_tool
        com_A = V[:3, :3] @ self.centre_of_mass + V[:3, 3]
        forces = [np.broadcast_to(self.mass * (Rw @ self.gravity), (n, 3))]
        points = [R @ com_A]
        moment = np.zeros((n, 3))
        cond = context.conditions
        if all(c in cond for c in LOAD_COLUMNS):
            load = np.column_stack([cond[c] for c in LOAD_COLUMNS])
            forces.append(load[:, :3] @ Rw.T)
            points.append(R @ V[:3, 3])
            moment = load[:, 3:] @ Rw.T
        return forces, points, moment

    def forces(self, context: TermContext) -> np.ndarray:
        """Axial leg forces ``F`` ``(N, 6)``, N (tension positive): measured, or ``M^-T w``."""
        cond = context.conditions
        if all(c in cond for c in FORCE_COLUMNS):
            return np.column_stack([cond[c] for c in FORCE_COLUMNS])
        F = context.cache.get("leg_forces")
        if F is None:
            forces, points, moment = self._loads(context)
            w = np.concatenate([sum(forces), sum(np.cross(p, f) for p, f in zip(points, forces)) + moment], axis=-1)
            lu = context.cache.get("lu")
            if lu is not None:  # the factors of M that the caller holds (forward kinematics' Newton step)
                F = lu.solve_transposed(w.T[:, None])[:, 0].T
            else:
                k = pose_kinematics(context)
                F = ((w[:, None] @ k["Minv"])[:, 0] if "Minv" in k
                     else np.linalg.solve(np.swapaxes(k["M"], 1, 2), w[..., None])[..., 0])
            context.cache["leg_forces"] = F
        return F

    def basis(self, L, context: TermContext) -> np.ndarray:
        return self.forces(context)[..., None]

    def _gain(self, context: TermContext) -> np.ndarray:
        """``X = diag(c) M^-T`` ``(N, 6, 6)``: the stretches of a change of the legs' wrench
        (``delta = X w`` at a fixed pose), once per context."""
        X = context.cache.get("compliance_gain")
        if X is None:
            Minv = pose_kinematics(context, inverse=True)["Minv"]
            X = context.cache["compliance_gain"] = self.coefficients[:, 0][None, :, None] * np.swapaxes(Minv, 1, 2)
        return X

    def pose_derivative(self, L, context: TermContext) -> np.ndarray:
        """``diag(c) dF/dx = X d(w - M^T F)/dx`` at fixed ``F``, ``X = diag(c) M^-T``
        (:func:`_unbalance_by_pose`: the legs turn and the payload's moment arm turns with the
        platform), once per context; zero for measured forces."""
        n = len(context.platform)
        if all(c in context.conditions for c in FORCE_COLUMNS):
            return np.zeros((n, 6, 6))
        D = context.cache.get("compliance_pose_derivative")
        if D is None:
            forces, points, _ = self._loads(context)
            D = self._gain(context) @ _unbalance_by_pose(pose_kinematics(context), self.forces(context), forces, points)
            context.cache["compliance_pose_derivative"] = D
        return D

    def geometry_derivative(self, L, context: TermContext, left=None) -> dict | None:
        """``left diag(c) dF/d(geometry)`` at a fixed pose: the joints turn the legs (``M`` changes),
        the frames turn the loads into {B} (``world_base``) and move the payload's and the load's
        points on the platform (``platform_tool``); zero for measured forces.

        ``left X``, ``X = diag(c) M^-T``, times the unbalance of the wrench by the joints
        (:func:`_unbalance_by_joints`) and by the frames: one product each, whatever ``left``."""
        if all(c in context.conditions for c in FORCE_COLUMNS):
            return None
        model, T = context.model, context.platform
        n = len(T)
        k = pose_kinematics(context, inverse=True)
        joints = _unbalance_by_joints(k, self.forces(context))
        weight = model.world_base[:3, :3].T @ (self.mass * self.gravity)  # the payload's, the same in {B} at every pose
        frames = _unbalance_by_frames(*self._loads(context), k["R"] @ model.platform_tool[:3, :3], weight,
                                      self.centre_of_mass)
        X = self._gain(context) if left is None else left @ self._gain(context)
        joints = (X @ np.moveaxis(joints.reshape(6, 36, n), -1, 0)).reshape(n, -1, 6, 6)
        frames = X @ frames
        return {"joints": joints, "world_base": frames[..., :6], "platform_tool": frames[..., 6:]}

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """``c_i F`` against the leg force, from 0 over the forces the data saw (or, without data,
        +/- the payload's weight)."""
        measured = None
        if context.platform is not None:
            F = self.forces(context)
            measured = [F[:, i] for i in range(6)]
            lo, hi = np.minimum(F.min(axis=0), 0.0), np.maximum(F.max(axis=0), 0.0)
        else:
            w = max(self.mass * float(np.linalg.norm(self.gravity)), 1.0)
            lo, hi = np.full(6, -w), np.full(6, w)
        grid = np.linspace(lo, hi, 101)

        def caption(u):
            return ("Fitted length change c_i F of each leg against its axial force F (tension positive), with the "
                    "95% band from the variance of c_i.")

        return TermCurve(grid, grid[..., None], measured, "force", "N", "leg force",
                         "Axial leg compliance: length change of each leg against its force", caption)

    def to_table(self, length_scale: float) -> dict:
        return {"mass": self.mass, "centre_of_mass": self.centre_of_mass / length_scale, "gravity": self.gravity,
                "compliance": self.coefficients[:, 0] / length_scale}

    @classmethod
    def from_table(cls, model, table, reader) -> "LegCompliance":
        key, ls = "[terms.compliance]", reader.length_scale
        reader.keys(key, table, ("mass", "centre_of_mass", "gravity", "compliance"),
                    "a table (mass = kg, centre_of_mass = [x, y, z] in {D}, optional gravity, compliance)")
        mass = table.get("mass", 0.0)
        if isinstance(mass, bool) or not isinstance(mass, (int, float)) or not (math.isfinite(mass) and mass >= 0):
            reader.error(f"{key}.mass", f"expected a mass >= 0 (kg), got {mass!r}")
        com = reader.numbers(f"{key}.centre_of_mass", table["centre_of_mass"], (3,)) * ls \
            if "centre_of_mass" in table else np.zeros(3)
        if mass > 0 and "centre_of_mass" not in table:
            reader.error(f"{key}.centre_of_mass", "missing: a payload needs its centre of mass in {D}")
        g = _gravity(reader, f"{key}.gravity", table["gravity"]) if "gravity" in table else None
        c = reader.numbers(f"{key}.compliance", table["compliance"], (6,)) * ls if "compliance" in table \
            else np.zeros(6)
        return cls(c.reshape(6, 1), float(mass), com, g)

    def to_json(self) -> dict:
        return {"coefficients": [[float(v)] for v in self.coefficients[:, 0]], "mass": self.mass,
                "centre_of_mass": [float(v) for v in self.centre_of_mass],
                "gravity": [float(v) for v in self.gravity]}
