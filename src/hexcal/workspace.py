"""Workspace feasibility of candidate poses: what the machine can safely reach and be measured at.

A candidate is a platform pose ``T_A^B`` (shape ``(N, 4, 4)``) of the *nominal* model, the pose
the controller will command. It is feasible when it passes every constraint that is set:

* ``stroke``: every actual joint-to-joint length inside ``[leg_min, leg_max]`` of the model
  (shrunk by ``stroke_margin`` at both ends when set);
* ``assembly mode`` (always checked): every leg points to the same side of the base plane (z of
  {B}) and of the platform plane (z of {A}) as at home, so no leg crosses either plane and the
  platform stays on the side of the base it is built on. A pose mirrored through the base plane
  has the same leg lengths as the real one, so the strokes alone cannot see it;
* ``base joint angle`` / ``platform joint angle``: the angle between leg i (unit vector from
  b_i to a_i) and the joint's axis is at most the limit. Base axes are given in {B}, platform axes
  in {A} (they move with the platform); both point along the leg, from base to platform, and
  default to the leg direction at home (joints mounted centred at home); the limit is lowered by
  ``joint_angle_margin`` when set;
* ``leg clearance``: legs are cylinders of diameter ``leg_diameter`` from joint centre to joint
  centre; the gap between any two of them (axis-to-axis distance minus the diameter) is at least
  ``clearance``;
* ``singularity``: the condition number of the kinematic Jacobian
  (:func:`hexcal.kinematics.condition_number`, rotations scaled by the mean platform radius) is at
  most ``max_condition``;
* ``line of sight`` (optional, with a tracker): the direction from the target (a point fixed in
  {D}) to the tracker (a point in {W}) is within ``tracker_cone`` of the target's axis (fixed in
  {D}), the sight line does not pass through the platform plate (a disc in the plane of the
  platform joints, see :class:`WorkspaceLimits`), and, when ``leg_diameter`` is set, no leg
  cylinder crosses it.

Every rejection is recorded per constraint (:class:`Feasibility`), so a pose's rejection names
what it broke.

The module also defines the workspace box (:class:`Box`), the one description of "the workspace"
that planning, simulation, tolerance analysis, the accuracy map and the report share, with one
default (:meth:`Box.default`, the stroke box). SI units.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from .errors import HexcalError, KinematicsError, ModelError
from .frames import make_transform, vector_from_transform
from .kernels import for_blocks
from .kinematics import condition_number, joint_lengths
from .model import Hexapod

__all__ = [
    "CONSTRAINTS",
    "WorkspaceLimits",
    "Feasibility",
    "check_poses",
    "leg_directions",
    "segment_distances",
    "Box",
    "BoxSample",
]

#: Two segments closer to parallel than this (``1 - cos^2`` of their angle) are treated as parallel.
PARALLEL_RTOL = 1e-12
#: A sight line meeting the plate within this fraction of its length from the target is not blocked by it.
SIGHT_START = 1e-9

CONSTRAINTS = ("stroke", "assembly mode", "base joint angle", "platform joint angle", "leg clearance", "singularity", "line of sight")


def _unit_rows(v, name: str) -> np.ndarray | None:
    if v is None:
        return None
    v = np.array(v, dtype=float)
    if v.shape != (6, 3):
        raise ValueError(f"{name}: expected shape (6, 3), got {v.shape}")
    n = np.linalg.norm(v, axis=1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: every axis must be a finite non-zero vector")
    return v / n


@dataclass(frozen=True)
class WorkspaceLimits:
    """Limits beyond the model's strokes (every field optional; ``None`` = not checked).

    Attributes
    ----------
    base_joint_angle, platform_joint_angle : float or None
        Largest angle between a leg and its joint axis, rad.
    base_axes : ndarray (6, 3) or None
        Base joint axes in {B} (default: leg directions at home).
    platform_axes : ndarray (6, 3) or None
        Platform joint axes in {A} (default: leg directions at home, expressed in {A}).
    leg_diameter : float or None
        Diameter of the leg cylinders, m (used by ``leg clearance`` and ``line of sight``).
    clearance : float or None
        Smallest allowed gap between two leg surfaces, m (default 0 when ``leg_diameter`` is set).
    max_condition : float or None
        Largest allowed condition number of the kinematic Jacobian.
    tracker_position : ndarray (3,) or None
        Tracker (instrument) position in {W}, m; enables ``line of sight``.
    target : ndarray (3,)
        Target point in {D}, m (default: the origin of {D}).
    target_axis : ndarray (3,)
        Target's axis in {D} (default +z of {D}).
    tracker_cone : float
        Half-angle of the cone around ``target_axis`` in which the tracker must lie, rad.
    platform_radius : float or None
        Radius of the platform plate, m, an obstacle to the line of sight: a disc in the plane of
        the platform joints (normal to z of {A}, at their mean height), centred on the z axis of
        {A}. ``None``: the distance of the outermost platform joint from that axis; 0: no plate. A
        target on the plate's plane is not hidden by it (its cone says which side it faces).
    stroke_margin : float or ndarray (6,)
        Distance kept from both stroke limits, m (per leg or one for all; default 0). Planning sets
        it (``plan --stroke-margin``) so that planned poses stay reachable by the calibrated model.
    joint_angle_margin : float
        Angle kept below both joint-angle limits, rad (default 0; ``plan --joint-angle-margin``).
    """

    base_joint_angle: float | None = None
    platform_joint_angle: float | None = None
    base_axes: np.ndarray | None = None
    platform_axes: np.ndarray | None = None
    leg_diameter: float | None = None
    clearance: float | None = None
    max_condition: float | None = None
    tracker_position: np.ndarray | None = None
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    tracker_cone: float = np.pi / 2
    platform_radius: float | None = None
    stroke_margin: float | np.ndarray = 0.0
    joint_angle_margin: float = 0.0

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        set_("base_axes", _unit_rows(self.base_axes, "base_axes"))
        set_("platform_axes", _unit_rows(self.platform_axes, "platform_axes"))
        for name in ("base_joint_angle", "platform_joint_angle"):
            v = getattr(self, name)
            if v is not None and not (0 < v <= np.pi):
                raise ValueError(f"{name}: must be in (0, pi] rad, got {v!r}")
        for name in ("leg_diameter", "clearance", "platform_radius"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a non-negative length, got {v!r}")
        if self.clearance is not None and self.leg_diameter is None:
            raise ValueError("clearance: needs leg_diameter")
        if self.max_condition is not None and not (self.max_condition >= 1):
            raise ValueError(f"max_condition: a condition number is at least 1, got {self.max_condition!r}")
        if self.tracker_position is not None:
            set_("tracker_position", np.array(self.tracker_position, dtype=float).reshape(3))
        set_("target", np.array(self.target, dtype=float).reshape(3))
        axis = np.array(self.target_axis, dtype=float).reshape(3)
        if not np.linalg.norm(axis) > 0:
            raise ValueError("target_axis: must be a non-zero vector")
        set_("target_axis", axis / np.linalg.norm(axis))
        if not (0 < self.tracker_cone <= np.pi):
            raise ValueError(f"tracker_cone: must be in (0, pi] rad, got {self.tracker_cone!r}")
        margin = np.array(self.stroke_margin, dtype=float)
        if margin.shape not in ((), (6,)) or not np.all(np.isfinite(margin) & (margin >= 0)):
            raise ValueError(f"stroke_margin: must be one or six non-negative lengths, got {self.stroke_margin!r}")
        set_("stroke_margin", margin)
        if not (np.isfinite(self.joint_angle_margin) and self.joint_angle_margin >= 0):
            raise ValueError(f"joint_angle_margin: must be a non-negative angle, got {self.joint_angle_margin!r}")
        for name in ("base_joint_angle", "platform_joint_angle"):
            v = getattr(self, name)
            if v is not None and self.joint_angle_margin >= v:
                raise ValueError(f"joint_angle_margin: {self.joint_angle_margin!r} rad leaves nothing of {name} "
                                 f"({v!r} rad)")

    def active(self) -> tuple[str, ...]:
        """Names of the constraints these limits switch on (``stroke`` is the model's,
        ``assembly mode`` always checked)."""
        out = []
        if self.base_joint_angle is not None:
            out.append("base joint angle")
        if self.platform_joint_angle is not None:
            out.append("platform joint angle")
        if self.leg_diameter is not None:
            out.append("leg clearance")
        if self.max_condition is not None:
            out.append("singularity")
        if self.tracker_position is not None:
            out.append("line of sight")
        return tuple(out)


@dataclass(frozen=True)
class Feasibility:
    """Which constraints each pose breaks.

    Attributes
    ----------
    violations : dict[str, ndarray of bool (N,)]
        Per checked constraint, True where the pose breaks it.
    """

    violations: dict

    @property
    def ok(self) -> np.ndarray:
        """``(N,)`` True where every checked constraint holds."""
        bad = np.zeros(self.size, dtype=bool)
        for v in self.violations.values():
            bad |= v
        return ~bad

    @property
    def size(self) -> int:
        return len(next(iter(self.violations.values()))) if self.violations else 0

    def reasons(self, i: int) -> list[str]:
        """Names of the constraints that pose ``i`` breaks (empty when feasible)."""
        return [name for name, v in self.violations.items() if v[i]]

    def counts(self) -> dict[str, int]:
        """Number of poses each constraint rejects (a pose may break several)."""
        return {name: int(v.sum()) for name, v in self.violations.items()}

    def summary(self) -> str:
        """One line: how many poses each constraint removed, and how many only it removed."""
        n = self.size
        parts = []
        for name, v in self.violations.items():
            others = np.zeros(n, dtype=bool)
            for k, w in self.violations.items():
                if k != name:
                    others |= w
            only = int(np.sum(v & ~others))
            parts.append(f"{name} removed {int(v.sum())} ({only} by it alone)")
        return f"of {n} candidate poses, {int(self.ok.sum())} are feasible; " + ", ".join(parts)


def leg_directions(model: Hexapod, T_base_platform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Platform joint centres in {B} ``(N, 6, 3)`` and unit leg vectors b_i -> a_i ``(N, 6, 3)``."""
    T = np.asarray(T_base_platform, dtype=float)
    a = np.einsum("njk,ik->nij", T[:, :3, :3], model.platform_joints) + T[:, None, :3, 3]
    legs = a - model.base_joints
    return a, legs / np.linalg.norm(legs, axis=-1, keepdims=True)


def segment_distances(p0, p1, q0, q1) -> np.ndarray:
    """Shortest distances between segments ``p0-p1`` and ``q0-q1`` (arrays ``(..., 3)``), m.

    The closest-point method of Ericson (Real-Time Collision Detection, 5.1.9), batched.
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > PARALLEL_RTOL * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    diff = (p0 + s[..., None] * d1) - (q0 + t[..., None] * d2)
    return np.linalg.norm(diff, axis=-1)


def _in_stroke(model: Hexapod, L: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``(N,)`` True where every joint-to-joint length of ``L`` ``(N, 6)`` is finite and inside the
    strokes shrunk by ``margin`` (m) at both ends."""
    ok = np.all(np.isfinite(L), axis=1)
    if model.leg_min is not None:
        ok &= np.all(L >= model.leg_min + margin, axis=1)
    if model.leg_max is not None:
        ok &= np.all(L <= model.leg_max - margin, axis=1)
    return ok


_PAIRS = np.array([(i, j) for i in range(6) for j in range(i + 1, 6)])


def check_poses(model: Hexapod, limits: WorkspaceLimits | None, T_base_platform: np.ndarray) -> Feasibility:
    """Check platform poses ``T_A^B`` ``(N, 4, 4)`` of ``model`` against its strokes and ``limits``."""
    limits = limits or WorkspaceLimits()
    T = np.asarray(T_base_platform, dtype=float).reshape(-1, 4, 4)
    n = len(T)
    a, u = leg_directions(model, T)
    L = np.linalg.norm(a - model.base_joints, axis=-1)
    out = {"stroke": ~_in_stroke(model, L, limits.stroke_margin)}
    _, u_home = leg_directions(model, model.home[None])
    out["assembly mode"] = _mirrored(model, T, u, u_home[0])
    if limits.base_joint_angle is not None:
        axes = limits.base_axes if limits.base_axes is not None else u_home[0]
        cos = np.einsum("nij,ij->ni", u, axes)
        out["base joint angle"] = np.any(cos < np.cos(limits.base_joint_angle - limits.joint_angle_margin), axis=1)
    if limits.platform_joint_angle is not None:
        axes_a = limits.platform_axes if limits.platform_axes is not None else u_home[0] @ model.home[:3, :3]
        axes = np.einsum("njk,ik->nij", T[:, :3, :3], axes_a)
        cos = np.einsum("nij,nij->ni", u, axes)
        out["platform joint angle"] = np.any(cos < np.cos(limits.platform_joint_angle - limits.joint_angle_margin),
                                             axis=1)
    if limits.leg_diameter is not None:
        b = np.broadcast_to(model.base_joints, a.shape)
        i, j = _PAIRS[:, 0], _PAIRS[:, 1]
        gap = segment_distances(b[:, i], a[:, i], b[:, j], a[:, j]) - limits.leg_diameter
        out["leg clearance"] = np.any(gap < (limits.clearance or 0.0), axis=1)
    if limits.max_condition is not None:
        with np.errstate(all="ignore"):
            cond = condition_number(model, T)
        out["singularity"] = ~(cond <= limits.max_condition)
    if limits.tracker_position is not None:
        out["line of sight"] = _blocked(model, limits, T, a)
    return Feasibility(out)


def _mirrored(model: Hexapod, T: np.ndarray, u: np.ndarray, u_home: np.ndarray) -> np.ndarray:
    """True where a leg (unit vectors ``u`` ``(N, 6, 3)`` in {B}) points to the other side of the
    base plane (normal z of {B}) or of the platform plane (normal z of {A}) than at home
    (``u_home`` ``(6, 3)``), or lies in one of them."""
    base_home = u_home[:, 2]
    plat_home = u_home @ model.home[:3, 2]
    plat = np.einsum("nij,nj->ni", u, T[:, :3, 2])
    return np.any((u[..., 2] * base_home <= 0) | (plat * plat_home <= 0), axis=1)


def _blocked(model: Hexapod, limits: WorkspaceLimits, T: np.ndarray, a: np.ndarray) -> np.ndarray:
    """True where the tracker does not see the target: outside the cone, the platform plate or a
    leg in the way."""
    T_world_tool = model.world_base @ T @ model.platform_tool
    target_w = T_world_tool[:, :3, :3] @ limits.target + T_world_tool[:, :3, 3]
    axis_w = T_world_tool[:, :3, :3] @ limits.target_axis
    sight = limits.tracker_position - target_w
    cos = np.einsum("ni,ni->n", sight, axis_w) / np.linalg.norm(sight, axis=1)
    blocked = ~(cos >= np.cos(limits.tracker_cone))
    blocked |= _through_plate(model, limits, model.world_base @ T, target_w)
    if limits.leg_diameter is not None:
        R, t = model.world_base[:3, :3], model.world_base[:3, 3]
        b_w = np.broadcast_to(model.base_joints @ R.T + t, a.shape)
        a_w = a @ R.T + t
        tracker = np.broadcast_to(limits.tracker_position, a.shape)
        target = np.broadcast_to(target_w[:, None, :], a.shape)
        blocked |= np.any(segment_distances(b_w, a_w, tracker, target) < limits.leg_diameter / 2, axis=1)
    return blocked


def _through_plate(model: Hexapod, limits: WorkspaceLimits, T_world_platform: np.ndarray,
                   target_w: np.ndarray) -> np.ndarray:
    """True where the segment target -> tracker (in {W}) crosses the platform plate strictly
    beyond the target (``T_world_platform`` ``(N, 4, 4)`` places {A} in {W})."""
    joints = model.platform_joints
    radius = limits.platform_radius
    if radius is None:
        radius = float(np.max(np.linalg.norm(joints[:, :2], axis=1)))
    if radius == 0:
        return np.zeros(len(target_w), dtype=bool)
    R, t = T_world_platform[:, :3, :3], T_world_platform[:, :3, 3]
    to_a = lambda p: np.einsum("nji,nj->ni", R, p - t) - [0.0, 0.0, joints[:, 2].mean()]  # noqa: E731
    p0, p1 = to_a(target_w), to_a(np.broadcast_to(limits.tracker_position, target_w.shape))
    with np.errstate(divide="ignore", invalid="ignore"):  # parallel to the plane: masked below
        s = p0[:, 2] / (p0[:, 2] - p1[:, 2])  # where the segment meets the plate's plane
        hit = p0[:, :2] + s[:, None] * (p1[:, :2] - p0[:, :2])
    crosses = (p0[:, 2] * p1[:, 2] < 0) & (s > SIGHT_START)
    return crosses & (np.einsum("ni,ni->n", hit, hit) < radius**2)


# -- the workspace box --------------------------------------------------------------------------

EDGE_RTOL = 1e-9  # a pose this close to a box's surface (relative to the half-width) is inside it
REACH_GRID = 201  # points of the scan along each axis in the stroke-box search
REACH_BISECTIONS = 40  # bisection steps on the first violation of that scan
RANDOM_ROUNDS = 100  # rounds of redraws of random poses outside the strokes before giving up
SOBOL_BATCH = 1 << 16  # Sobol poses drawn and checked at a time by :meth:`Box.sample` (bounds the memory)
MIN_ACCEPTANCE = 1e-3  # fewer box poses than this fraction inside the strokes is an error ...
MIN_ACCEPTANCE_DRAWS = 10**4  # ... once this many have been drawn


@dataclass(frozen=True)
class Box:
    """A workspace box around home.

    A pose of the box has *box coordinates* ``[dx, dy, dz, ax, ay, az]`` (m, rad): the
    translation ``[dx, dy, dz]`` along the axes of {B} is added to the home position, the rotation
    ``[ax, ay, az]`` (xyz-extrinsic Euler angles about the axes of {B}, scipy ``"xyz"``) is applied
    before the home orientation. The box holds ``|d*| <= translation`` and ``|a*| <= rotation``.

    The default box of a model is the stroke box (:meth:`default`); planning, simulation,
    tolerance analysis, the accuracy map and the report all use it when no half-range is given.

    Attributes
    ----------
    translation : float
        Half-range of the translations, m (>= 0).
    rotation : float
        Half-range of the rotation angles about each axis, rad (>= 0).
    """

    translation: float
    rotation: float

    def __post_init__(self):
        for name in ("translation", "rotation"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise HexcalError(f"workspace box: the {name} half-range must be a non-negative number, got {v!r}")
            object.__setattr__(self, name, float(v))

    @classmethod
    def default(cls, model: Hexapod, translation: float | None = None, rotation: float | None = None) -> Box:
        """The default box of ``model``, the *stroke box*, with either half-range overridden.

        The translation half-range is the shortest reach, over the six pure translations along
        +/-x, +/-y, +/-z of {B} from home, before a leg leaves its stroke; the rotation half-range
        is the same over the six pure rotations about +/-x, +/-y, +/-z. So every axis of the box
        reaches the stroke limit along at least one direction, and every pose on the box's axes is
        reachable; the corners that are not are removed by the stroke checks of the users of the
        box. Without stroke limits the search stops at one home height and 90 degrees.
        """
        if translation is not None and rotation is not None:
            return cls(translation, rotation)
        height = float(np.linalg.norm(model.home[:3, 3])) or 1.0
        out = []
        for block, upper in ((range(0, 3), height), (range(3, 6), np.pi / 2)):
            reach = np.inf
            for k in block:
                for sign in (1.0, -1.0):
                    d = np.zeros(6)
                    d[k] = sign
                    reach = min(reach, _reach(model, d, upper))
            out.append(reach)
        if not (out[0] > 0 and out[1] > 0):
            raise ModelError("the stroke limits leave no room around home (a leg is at its limit at home)",
                             key="[legs].min / max")
        return cls(out[0] if translation is None else translation, out[1] if rotation is None else rotation)

    @classmethod
    def spanned(cls, model: Hexapod, T_base_platform: np.ndarray) -> Box:
        """The smallest box holding platform poses ``T_A^B`` ``(N, 4, 4)`` (N >= 1)."""
        off = cls.coordinates(model, T_base_platform)
        return cls(float(np.abs(off[:, :3]).max()), float(np.abs(off[:, 3:]).max()))

    @property
    def half_widths(self) -> np.ndarray:
        """``(6,)`` half-widths of the box coordinates: three translations (m), three angles (rad)."""
        return np.repeat([self.translation, self.rotation], 3)

    def describe(self, units=None) -> str:
        """``"+/-T m, +/-R rad"`` (in ``units`` of :class:`hexcal.io.units.Units` when given)."""
        if units is None:
            return f"+/-{self.translation:.4g} m, +/-{self.rotation:.4g} rad"
        return (f"+/-{self.translation / units.length_scale:.4g} {units.length}, "
                f"+/-{self.rotation / units.angle_scale:.4g} {units.angle}")

    @staticmethod
    def poses(model: Hexapod, offsets: np.ndarray) -> np.ndarray:
        """Platform poses ``T_A^B`` ``(N, 4, 4)`` of box coordinates ``(N, 6)`` (m, rad)."""
        offsets = np.asarray(offsets, dtype=float).reshape(-1, 6)
        from scipy.spatial.transform import Rotation  # here: scipy.spatial is slow to import

        R = Rotation.from_euler("xyz", offsets[:, 3:]).as_matrix()
        return make_transform(R @ model.home[:3, :3], offsets[:, :3] + model.home[:3, 3])

    @staticmethod
    def coordinates(model: Hexapod, T_base_platform: np.ndarray) -> np.ndarray:
        """Box coordinates ``(N, 6)`` of platform poses ``T_A^B`` ``(N, 4, 4)``, inverse of :meth:`poses`."""
        T = np.asarray(T_base_platform, dtype=float).reshape(-1, 4, 4)
        rel = make_transform(T[:, :3, :3] @ model.home[:3, :3].T, T[:, :3, 3] - model.home[:3, 3])
        return vector_from_transform(rel, "xyz")

    def excess(self, model: Hexapod, T_base_platform: np.ndarray) -> np.ndarray:
        """How far platform poses ``T_A^B`` ``(N, 4, 4)`` lie outside the box, ``(N, 2)``: the
        translation (m) and rotation (rad) parts, each the norm of the per-axis excess of the box
        coordinates over the half-range; ``[0, 0]`` inside. A pose on the box's surface to rounding
        (within ``EDGE_RTOL`` of the half-width, and 1e-12 m or rad) is inside: the poses that span
        the box lie on it, and recomputing them must not make them extrapolations."""
        off = np.abs(self.coordinates(model, T_base_platform))
        over = np.clip(off - self.half_widths, 0.0, None)
        over[over <= EDGE_RTOL * self.half_widths + 1e-12] = 0.0
        return np.column_stack([np.linalg.norm(over[:, :3], axis=1), np.linalg.norm(over[:, 3:], axis=1)])

    def from_unit(self, unit_samples: np.ndarray) -> np.ndarray:
        """Box coordinates ``(N, 6)`` of samples ``(N, 6)`` of the unit cube ``[0, 1]^6`` (0.5 = home)."""
        out = 2.0 * np.asarray(unit_samples, dtype=float)
        out -= 1.0
        out *= self.half_widths
        return out

    def edge_fraction(self, offsets: np.ndarray) -> np.ndarray:
        """How far each pose is towards the box edge: the largest ``|offset| / half-width``,
        ``(N,)``; 1 is on the edge, 0 at home (axes of zero width are left out)."""
        offsets = np.asarray(offsets, dtype=float).reshape(-1, 6)
        width = self.half_widths
        used = width > 0
        return np.max(np.abs(offsets[:, used]) / width[used], axis=1) if used.any() else np.zeros(len(offsets))

    def random(self, model: Hexapod, n: int, rng: np.random.Generator, *, margin: float = 0.0) -> np.ndarray:
        """``n`` random platform poses ``T_A^B`` ``(n, 4, 4)`` of the box inside the strokes.

        Translations and rotation angles are uniform over the box (drawn from ``rng``: the angles,
        then the translations); poses whose legs leave the stroke limits (shrunk by ``margin``, m)
        are redrawn, at most :data:`RANDOM_ROUNDS` times.
        """
        out = np.empty((0, 4, 4))
        for _ in range(RANDOM_ROUNDS):
            m = max(2 * (n - len(out)), 16)
            r = rng.uniform(-self.rotation, self.rotation, (m, 3))
            t = rng.uniform(-self.translation, self.translation, (m, 3))
            T = self.poses(model, np.column_stack([t, r]))
            out = np.concatenate([out, T[_in_stroke(model, joint_lengths(model, T), margin)]])[:n]
            if len(out) == n:
                return out
        raise KinematicsError("could not draw enough poses inside the stroke limits: shrink the workspace box")

    def sample(self, model: Hexapod, n: int, *, seed: int = 0) -> BoxSample:
        """The first ``n`` poses inside the stroke limits of a scrambled Sobol sequence
        (``scipy.stats.qmc``, seeded) over the box, drawn :data:`SOBOL_BATCH` at a time."""
        if n < 1:
            raise HexcalError("workspace: need at least one pose")
        from scipy.stats import qmc  # here: scipy.stats takes a second to import, and a calibration never gets here

        sobol = qmc.Sobol(6, scramble=True, seed=seed)
        out, drawn, kept = [], 0, 0
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties.*")
            while kept < n:
                if drawn >= MIN_ACCEPTANCE_DRAWS and kept < MIN_ACCEPTANCE * drawn:
                    raise HexcalError("workspace: almost no pose of the box is inside the stroke limits; shrink the box")
                offsets = self.from_unit(sobol.random(SOBOL_BATCH))
                drawn += SOBOL_BATCH
                out.append(offsets[self._reachable(model, offsets)])
                kept += len(out[-1])
        return BoxSample(self, np.concatenate(out)[:n])

    def grid(self, model: Hexapod, points: int, *, tilts: bool = False) -> BoxSample:
        """A regular translation grid of ``points`` per axis over the box (orientation at home;
        with ``tilts``, also at the rotation corners ``+/- rotation`` about each axis), inside the
        stroke limits."""
        if points < 1:
            raise HexcalError("workspace grid: need at least one point per axis")
        axis = np.linspace(-self.translation, self.translation, points) if points > 1 else np.zeros(1)
        xyz = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        angles = [np.zeros(3)]
        if tilts and self.rotation > 0:
            angles += [s * self.rotation * e for e in np.eye(3) for s in (-1.0, 1.0)]
        offsets = np.concatenate([np.column_stack([xyz, np.tile(a, (len(xyz), 1))]) for a in angles])
        offsets = offsets[self._reachable(model, offsets)]
        if not len(offsets):
            raise HexcalError("workspace grid: no grid point is inside the stroke limits; shrink the box")
        return BoxSample(self if tilts else Box(self.translation, 0.0), offsets)

    @staticmethod
    def _reachable(model: Hexapod, offsets: np.ndarray) -> np.ndarray:
        """``(N,)`` True where the pose of box coordinates ``offsets`` keeps every leg in its stroke
        (every joint-to-joint length finite and inside ``[leg_min, leg_max]``), block by block: a
        sample of a box mostly outside the strokes checks millions of poses."""
        offsets = np.asarray(offsets, dtype=float).reshape(-1, 6)
        lmin = np.full(6, -np.inf) if model.leg_min is None else model.leg_min
        lmax = np.full(6, np.inf) if model.leg_max is None else model.leg_max
        base, plat, th = model.base_joints, model.platform_joints, model.home[:3, 3]

        def block(b):
            off = np.ascontiguousarray(offsets[b].T)
            R = box_rotations(model, off)
            ok = np.ones(off.shape[1], dtype=bool)
            with np.errstate(invalid="ignore"):
                for i in range(6):
                    L2 = 0.0
                    for r in range(3):
                        d = R[r, 0] * plat[i, 0] + R[r, 1] * plat[i, 1] + R[r, 2] * plat[i, 2] + th[r] + off[r] - base[i, r]
                        L2 = L2 + d * d
                    L = np.sqrt(L2)
                    ok &= (L >= lmin[i]) & (L <= lmax[i])
            return ok

        return np.concatenate(for_blocks(len(offsets), block) or [np.zeros(0, dtype=bool)])


def box_rotations(model: Hexapod, offsets_T: np.ndarray) -> np.ndarray:
    """Platform rotations ``R = Rz(az) Ry(ay) Rx(ax) R_home`` (3, 3, N), entry-major, of box
    coordinates given as columns ``offsets_T`` (6, N) (m, rad): the rotation of :meth:`Box.poses`
    (scipy's ``"xyz"``) written out, for the passes over millions of poses."""
    off = offsets_T
    ca, sa, cb, sb = np.cos(off[3]), np.sin(off[3]), np.cos(off[4]), np.sin(off[4])
    cc, sc = np.cos(off[5]), np.sin(off[5])
    Rb = ((cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa),
          (sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa),
          (-sb, cb * sa, cb * ca))
    Rh = model.home[:3, :3]
    R = np.empty((3, 3, off.shape[1]))
    for r in range(3):
        for k in range(3):
            R[r, k] = Rb[r][0] * Rh[0, k] + Rb[r][1] * Rh[1, k] + Rb[r][2] * Rh[2, k]
    return R


@dataclass(frozen=True, eq=False)
class BoxSample:
    """Poses of a workspace box.

    Attributes
    ----------
    box : Box
    offsets : ndarray, shape (N, 6)
        Box coordinates of each pose (m, rad), see :class:`Box`.
    """

    box: Box
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets)

    def platform(self, model: Hexapod) -> np.ndarray:
        """Platform poses ``T_A^B`` ``(N, 4, 4)``."""
        return self.box.poses(model, self.offsets)

    def edge_fraction(self) -> np.ndarray:
        """``(N,)`` how far each pose lies towards the box edge (:meth:`Box.edge_fraction`)."""
        return self.box.edge_fraction(self.offsets)


def _reach(model: Hexapod, direction: np.ndarray, upper: float) -> float:
    """Largest s in [0, upper] with every pose along ``s * direction`` (unit-cube offsets of a
    pure axis motion) inside the strokes: a fine scan, then bisection on the first violation."""
    box = Box(upper, upper)

    def inside(s):
        T = box.poses(model, box.from_unit(0.5 + 0.5 * np.outer(s, direction)))
        return ~check_poses(model, None, T).violations["stroke"]

    grid = np.linspace(0.0, 1.0, REACH_GRID)
    ok = inside(grid)
    if not ok[0]:
        raise ModelError("the home pose itself is outside the stroke limits", key="[legs].min / max")
    if ok.all():
        return upper
    lo, hi = grid[np.argmin(ok) - 1], grid[np.argmin(ok)]
    for _ in range(REACH_BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(np.array([mid]))[0] else (lo, mid)
    return lo * upper
