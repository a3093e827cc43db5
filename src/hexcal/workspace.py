"""Workspace feasibility of candidate poses: what the machine can safely reach and be measured at.

A candidate is a platform pose ``T_A^B`` (shape ``(N, 4, 4)``) of the *nominal* model, the pose
the controller will command. It is feasible when it passes every constraint that is set:

* ``stroke``: every actual joint-to-joint length inside ``[leg_min, leg_max]`` of the model;
* ``base joint angle`` / ``platform joint angle``: the angle between leg i (unit vector from
  b_i to a_i) and the joint's axis is at most the limit. Base axes are given in {B}, platform axes
  in {A} (they move with the platform); both point along the leg, from base to platform, and
  default to the leg direction at home (joints mounted centred at home);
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
what it broke. The module also defines the default workspace box (:func:`stroke_box`). SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import ModelError
from .frames import make_transform
from .kinematics import condition_number
from .model import Hexapod

__all__ = [
    "CONSTRAINTS",
    "WorkspaceLimits",
    "Feasibility",
    "check_poses",
    "leg_directions",
    "segment_distances",
    "box_poses",
    "stroke_box",
]

CONSTRAINTS = ("stroke", "base joint angle", "platform joint angle", "leg clearance", "singularity", "line of sight")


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

    def active(self) -> tuple[str, ...]:
        """Names of the constraints these limits switch on (``stroke`` is the model's)."""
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
        s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    diff = (p0 + s[..., None] * d1) - (q0 + t[..., None] * d2)
    return np.linalg.norm(diff, axis=-1)


_PAIRS = np.array([(i, j) for i in range(6) for j in range(i + 1, 6)])


def check_poses(model: Hexapod, limits: WorkspaceLimits | None, T_base_platform: np.ndarray) -> Feasibility:
    """Check platform poses ``T_A^B`` ``(N, 4, 4)`` of ``model`` against its strokes and ``limits``."""
    limits = limits or WorkspaceLimits()
    T = np.asarray(T_base_platform, dtype=float).reshape(-1, 4, 4)
    n = len(T)
    a, u = leg_directions(model, T)
    L = np.linalg.norm(a - model.base_joints, axis=-1)
    out = {}
    stroke = np.zeros(n, dtype=bool)
    if model.leg_min is not None:
        stroke |= np.any(L < model.leg_min, axis=1)
    if model.leg_max is not None:
        stroke |= np.any(L > model.leg_max, axis=1)
    out["stroke"] = stroke
    if limits.base_joint_angle is not None or limits.platform_joint_angle is not None:
        _, u_home = leg_directions(model, model.home[None])
        if limits.base_joint_angle is not None:
            axes = limits.base_axes if limits.base_axes is not None else u_home[0]
            cos = np.einsum("nij,ij->ni", u, axes)
            out["base joint angle"] = np.any(cos < np.cos(limits.base_joint_angle), axis=1)
        if limits.platform_joint_angle is not None:
            axes_a = limits.platform_axes if limits.platform_axes is not None else u_home[0] @ model.home[:3, :3]
            axes = np.einsum("njk,ik->nij", T[:, :3, :3], axes_a)
            cos = np.einsum("nij,nij->ni", u, axes)
            out["platform joint angle"] = np.any(cos < np.cos(limits.platform_joint_angle), axis=1)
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
    crosses = (p0[:, 2] * p1[:, 2] < 0) & (s > 1e-9)
    return crosses & (np.einsum("ni,ni->n", hit, hit) < radius**2)


def box_poses(model: Hexapod, unit_samples: np.ndarray, translation, rotation) -> np.ndarray:
    """Platform poses ``T_A^B`` ``(N, 4, 4)`` for samples ``(N, 6)`` of the unit cube ``[0, 1)^6``.

    The box is centred on home: translations ``+/- translation`` (m, scalar or (3,)) added to the
    home position, rotations ``+/- rotation`` (rad, scalar or (3,)) as xyz-extrinsic angles about
    the axes of {B}, applied before the home orientation (as in
    :func:`hexcal.simulation.workspace_poses`).
    """
    u = 2.0 * np.asarray(unit_samples, dtype=float) - 1.0
    t = u[:, :3] * np.broadcast_to(np.asarray(translation, dtype=float), (3,))
    r = u[:, 3:] * np.broadcast_to(np.asarray(rotation, dtype=float), (3,))
    R = Rotation.from_euler("xyz", r).as_matrix()
    return make_transform(R @ model.home[:3, :3], t + model.home[:3, 3])


def _reach(model: Hexapod, direction: np.ndarray, upper: float) -> float:
    """Largest s in [0, upper] with every pose along ``s * direction`` (unit-cube offsets of a
    pure axis motion) inside the strokes: a fine scan, then bisection on the first violation."""
    def inside(s):
        T = box_poses(model, 0.5 + 0.5 * np.outer(s, direction), upper, upper)
        return ~check_poses(model, None, T).violations["stroke"]

    grid = np.linspace(0.0, 1.0, 201)
    ok = inside(grid)
    if not ok[0]:
        raise ModelError("the home pose itself is outside the stroke limits", key="[legs].min / max")
    if ok.all():
        return upper
    lo, hi = grid[np.argmin(ok) - 1], grid[np.argmin(ok)]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(np.array([mid]))[0] else (lo, mid)
    return lo * upper


def stroke_box(model: Hexapod) -> tuple[float, float]:
    """The default workspace box: half-ranges ``(translation m, rotation rad)`` around home.

    The translation half-range is the shortest reach, over the six pure translations along
    +/-x, +/-y, +/-z of {B} from home, before a leg leaves its stroke; the rotation half-range is
    the same over the six pure rotations about +/-x, +/-y, +/-z. So every axis of the box reaches
    the stroke limit along at least one direction, and every pose on the box's axes is reachable;
    the box corners that are not are removed by the ``stroke`` constraint. Without stroke limits
    the search stops at one home height and 90 degrees.
    """
    height = float(np.linalg.norm(model.home[:3, 3])) or 1.0
    out = []
    for block, upper in ((slice(0, 3), height), (slice(3, 6), np.pi / 2)):
        reach = np.inf
        for k in range(block.start, block.stop):
            for sign in (1.0, -1.0):
                d = np.zeros(6)
                d[k] = sign
                reach = min(reach, _reach(model, d, upper))
        out.append(reach)
    if not (out[0] > 0 and out[1] > 0):
        raise ModelError("the stroke limits leave no room around home (a leg is at its limit at home)",
                         key="[legs].min / max")
    return out[0], out[1]
