"""The hexapod model: an immutable 6-6 Gough-Stewart geometry, and nominal designs.

The kinematic chain is the seed paper's Eq. 1, ``T_D^W = T_B^W . T_A^B . T_D^A``:

* {W} world (measurement instrument), {B} base, {A} platform (moving), {D} docking/tool frame;
* ``world_base`` is ``T_B^W`` and ``platform_tool`` is ``T_D^A``;
* ``base_joints[i]`` is b_i in {B}, ``platform_joints[i]`` is a_i in {A}; leg i joins b_i to a_i;
* a leg *reading* q_i (what the controller commands or the encoder reports) gives the actual
  joint-to-joint length ``L_i = leg_gains[i] * q_i + leg_offsets[i]``. For readings that are
  already lengths the gain is 1 and ``L_i = q_i + dL_i`` as in the paper.

All lengths are metres and angles radians. Arrays are copied and made read-only, so a model can
be shared freely; :meth:`Hexapod.replace` builds a modified copy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .frames import make_transform
from .terms import NEWTON_STEPS, TERM_CLASSES, Term, TermContext

__all__ = ["Hexapod", "joint_circle", "docking_simulator", "precision_hexapod"]


def _frozen(array, shape, name, default=None) -> np.ndarray:
    if array is None:
        array = default
    out = np.array(array, dtype=float)
    if out.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name}: values must be finite")
    out.flags.writeable = False
    return out


def _check_transform(T, name) -> np.ndarray:
    T = _frozen(T, (4, 4), name, np.eye(4))
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0 or np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-12:
        raise ValueError(f"{name}: not a rigid transform (rotation must be orthonormal, right-handed)")
    return T


@dataclass(frozen=True, eq=False)
class Hexapod:
    """A 6-6 hexapod: joint geometry, leg calibration, frames, home pose and limits.

    Attributes
    ----------
    base_joints, platform_joints : ndarray, shape (6, 3)
        b_i in {B} and a_i in {A}, metres.
    leg_offsets : ndarray, shape (6,)
        dL_i, metres (actual length = gain * reading + offset).
    leg_gains : ndarray, shape (6,)
        Length per reading unit: 1 for readings in length units, metres per count for encoders.
    world_base, platform_tool : ndarray, shape (4, 4)
        ``T_B^W`` and ``T_D^A``.
    home : ndarray, shape (4, 4)
        ``T_A^B`` at home: the starting guess of the forward kinematics.
    leg_min, leg_max : ndarray, shape (6,), or None
        Stroke limits on the actual joint-to-joint length, metres.
    readings : {"length", "encoder"}
        What leg readings are; with ``"encoder"`` the gains are calibration parameters.
    terms : tuple of Term
        Optional model terms (:mod:`hexcal.terms`), at most one of each name, in the order of
        :data:`hexcal.terms.TERM_CLASSES`: ``L_i = gain * reading + offset + sum of delta_i``.
    name : str
    """

    base_joints: np.ndarray
    platform_joints: np.ndarray
    leg_offsets: np.ndarray = None
    world_base: np.ndarray = None
    platform_tool: np.ndarray = None
    home: np.ndarray = None
    leg_min: np.ndarray | None = None
    leg_max: np.ndarray | None = None
    leg_gains: np.ndarray = None
    readings: str = "length"
    name: str = "hexapod"
    terms: tuple = ()

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        set_("base_joints", _frozen(self.base_joints, (6, 3), "base_joints"))
        set_("platform_joints", _frozen(self.platform_joints, (6, 3), "platform_joints"))
        set_("leg_offsets", _frozen(self.leg_offsets, (6,), "leg_offsets", np.zeros(6)))
        set_("leg_gains", _frozen(self.leg_gains, (6,), "leg_gains", np.ones(6)))
        if np.any(self.leg_gains == 0):
            raise ValueError("leg_gains: must be non-zero")
        set_("world_base", _check_transform(self.world_base, "world_base"))
        set_("platform_tool", _check_transform(self.platform_tool, "platform_tool"))
        if self.home is None:
            raise ValueError("home: the home pose T_A^B is required")
        set_("home", _check_transform(self.home, "home"))
        for name in ("leg_min", "leg_max"):
            if getattr(self, name) is not None:
                set_(name, _frozen(getattr(self, name), (6,), name))
        if self.leg_min is not None and self.leg_max is not None and np.any(self.leg_min >= self.leg_max):
            raise ValueError("leg_min must be below leg_max for every leg")
        if self.readings not in ("length", "encoder"):
            raise ValueError(f"readings: expected 'length' or 'encoder', got {self.readings!r}")
        terms = tuple(self.terms)
        if not all(isinstance(t, Term) for t in terms):
            raise ValueError("terms: expected hexcal.terms.Term objects")
        names = [t.name for t in terms]
        if len(set(names)) != len(names):
            raise ValueError(f"terms: each term at most once, got {', '.join(names)}")
        order = list(TERM_CLASSES)
        set_("terms", tuple(sorted(terms, key=lambda t: order.index(t.name))))

    def replace(self, **changes) -> "Hexapod":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def term(self, name: str) -> Term | None:
        """The model's term ``name`` (``"nonlinearity"``, ...), or None when it has none."""
        return next((t for t in self.terms if t.name == name), None)

    def with_term(self, term: Term) -> "Hexapod":
        """A copy carrying ``term`` (replacing the model's term of that name)."""
        return self.replace(terms=[t for t in self.terms if t.name != term.name] + [term])

    def without_term(self, name: str) -> "Hexapod":
        """A copy without the term ``name``."""
        return self.replace(terms=[t for t in self.terms if t.name != name])

    @property
    def leg_terms(self) -> tuple:
        """The terms that correct leg lengths (all but those that offset the tool frame)."""
        return tuple(t for t in self.terms if not t.acts_on_tool)

    @property
    def pose_dependent(self) -> bool:
        """Whether some term's leg-length correction depends on the platform pose."""
        return any(t.pose_dependent for t in self.leg_terms)

    def tool_correction(self, conditions, n: int) -> np.ndarray | None:
        """The offset ``E`` ``(n, 4, 4)`` of the tool frame under the poses' ``conditions``
        (``T_D^W = T_B^W T_A^B T_D^A E``, :class:`hexcal.terms.PoseCorrection`), or None when no
        term offsets it."""
        tool = [t for t in self.terms if t.acts_on_tool]
        if not tool:
            return None
        from .frames import twist_transform

        ctx = self._context(conditions, None)
        E = np.broadcast_to(np.eye(4), (n, 4, 4))
        for t in tool:
            E = E @ twist_transform(t.tool_twist(ctx, n))
        return E

    def missing_conditions(self, columns) -> list[tuple[str, str]]:
        """``(term name, column)`` of every operating-condition column the terms need and the
        set of names ``columns`` lacks."""
        return [(t.name, c) for t in self.terms for c in t.required_columns(set(columns))]

    def ignored_conditions(self, columns) -> list[tuple[str, str, str]]:
        """``(term name, column, the columns it reads instead)`` of every operating-condition column
        of the set of names ``columns`` that a term would ignore (:meth:`Term.ignored_columns`) and
        no other term reads."""
        columns = set(columns)
        ignored = [(t.name, c, instead) for t in self.terms for c, instead in t.ignored_columns(columns).items()]
        read = {c for t in self.terms for c in t.columns if c in columns and c not in t.ignored_columns(columns)}
        return [item for item in ignored if item[1] not in read]

    def _context(self, conditions, platform, cache=None) -> TermContext:
        # a condition not given is the reference one (no extra load); files must give what the
        # terms need (checked where they are read, hexcal.io.measurement_file.conditions_of)
        platform = None if platform is None else np.asarray(platform, dtype=float)
        return TermContext(self, dict(conditions or {}), platform, {} if cache is None else cache)

    def actual_lengths(self, readings: np.ndarray, conditions=None, platform=None, cache=None) -> np.ndarray:
        """Joint-to-joint lengths ``(N, 6)`` (m) from leg readings ``(N, 6)``: the root of
        ``L - sum of delta(L) = gain * reading + offset``.

        ``conditions`` are the poses' operating conditions (:class:`hexcal.terms.TermContext`; a
        column not given means the reference condition, e.g. no extra load);
        pose-dependent terms need the platform poses ``T_A^B`` ``(N, 4, 4)`` (the forward
        kinematics iterates them, :func:`hexcal.kinematics.forward_kinematics`), and may use what
        the caller already holds at those poses (``cache``, :class:`hexcal.terms.TermContext`)."""
        linear = self.leg_gains * np.asarray(readings, dtype=float) + self.leg_offsets
        if not self.leg_terms:
            return linear
        ctx = self._context(conditions, platform, cache)
        if self.pose_dependent and platform is None:
            raise ValueError("the model's pose-dependent terms need the platform poses")
        fixed = [t for t in self.leg_terms if not t.length_dependent]
        if fixed:  # corrections that do not depend on the length itself
            linear = linear + sum(t.delta(linear, ctx) for t in fixed)
        moving = [t for t in self.leg_terms if t not in fixed]
        if len(moving) == 1 and hasattr(moving[0], "solve"):
            return moving[0].solve(linear)
        L = linear.copy()
        for _ in range(NEWTON_STEPS):
            f = L - sum(t.delta(L, ctx) for t in moving) - linear
            L = L - f / (1.0 - sum(t.slope(L, ctx) for t in moving))
            if np.all(np.abs(f) <= 1e-15 * np.maximum(1.0, np.abs(L))):
                break
        return L

    def readings_for(self, lengths: np.ndarray, conditions=None, platform=None) -> np.ndarray:
        """Leg readings ``(N, 6)`` that give joint-to-joint lengths ``(N, 6)`` (m): inverse of
        :meth:`actual_lengths` (same ``conditions`` and ``platform``)."""
        L = np.asarray(lengths, dtype=float)
        if self.leg_terms:
            ctx = self._context(conditions, platform)
            L = L - sum(t.delta(L, ctx) for t in self.leg_terms)
        return (L - self.leg_offsets) / self.leg_gains

    def length_slope(self, lengths, conditions=None, platform=None) -> np.ndarray:
        """``dL / d(gain * reading + offset)`` ``(N, 6)`` at physical lengths ``(N, 6)`` and a fixed
        pose: 1 for the linear reading model, ``1 / (1 - sum of d delta / dL)`` with terms."""
        L = np.asarray(lengths, dtype=float)
        if not self.leg_terms:
            return np.ones_like(L)
        ctx = self._context(conditions, platform)
        slopes = [s for s in (t.slope(L, ctx) for t in self.leg_terms) if s is not None]
        return np.ones_like(L) if not slopes else 1.0 / (1.0 - sum(slopes))

    @property
    def home_lengths(self) -> np.ndarray:
        """Actual joint-to-joint lengths at home, shape (6,), metres."""
        R, t = self.home[:3, :3], self.home[:3, 3]
        return np.linalg.norm(self.platform_joints @ R.T + t - self.base_joints, axis=1)

    def __repr__(self) -> str:
        return f"Hexapod(name={self.name!r}, readings={self.readings!r})"


def joint_circle(radius: float, angles_deg, z: float = 0.0) -> np.ndarray:
    """Joint coordinates ``(6, 3)`` on a circle of ``radius`` (m) at ``angles_deg`` (degrees)."""
    a = np.radians(np.asarray(angles_deg, dtype=float))
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(a.shape, float(z))])


def _paired_angles(half_separation_deg: float) -> np.ndarray:
    """Six joint angles in pairs at 120 k -/+ the half separation, k = 0, 1, 2 (degrees)."""
    k = np.repeat([0.0, 120.0, 240.0], 2)
    return k + np.tile([-half_separation_deg, half_separation_deg], 3)


def docking_simulator() -> Hexapod:
    """The large docking-simulator hexapod of the seed paper's case (metres).

    Base joints on a 3.0 m circle at 120 k -/+ 5 deg, platform joints on a 2.0 m circle at
    120 k -/+ 35 deg, home height 4.0 m. All nine of the paper's Table 2 actuator sets, read as
    displacements from the home lengths, are reachable. Frames are identity, as the paper assumes
    before calibration; strokes are +/- 1.0 m around the home length.
    """
    base = joint_circle(3.0, _paired_angles(5.0))
    platform = joint_circle(2.0, _paired_angles(35.0))
    home = make_transform(np.eye(3), [0.0, 0.0, 4.0])
    model = Hexapod(base, platform, home=home, name="docking-simulator")
    L0 = model.home_lengths
    return model.replace(leg_min=L0 - 1.0, leg_max=L0 + 1.0)


def precision_hexapod() -> Hexapod:
    """A small precision positioner (optics/telescope class), metres.

    Base joints on a 0.15 m circle at 120 k -/+ 10 deg, platform joints on a 0.10 m circle at
    120 k -/+ 50 deg, home height 0.20 m, strokes +/- 25 mm.
    """
    base = joint_circle(0.15, _paired_angles(10.0))
    platform = joint_circle(0.10, _paired_angles(50.0))
    home = make_transform(np.eye(3), [0.0, 0.0, 0.20])
    model = Hexapod(base, platform, home=home, name="precision-hexapod")
    L0 = model.home_lengths
    return model.replace(leg_min=L0 - 0.025, leg_max=L0 + 0.025)
