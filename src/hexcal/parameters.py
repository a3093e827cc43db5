"""Named parameter vectors: the seed paper's error vector y, by name.

A parameter vector is a *correction* to a reference model (usually the nominal one). The core
layout follows the paper's order ``y = [d_b delta_b | e_g | d_d delta_d]``:

* ``world_base.x .y .z .rx .ry .rz``: twist of ``T_B^W`` in {B}'s own axes (Eq. 14),
  ``T_B^W = T_B^W,ref . [Rot(rx, ry, rz), (x, y, z)]``;
* for i = 1..6: ``leg{i}.offset``, ``platform{i}.x|y|z`` (a_i), ``base{i}.x|y|z`` (b_i), additive;
* ``platform_tool.x ... .rz``: twist of ``T_D^A`` in {D}'s own axes.

Optional blocks are appended after the core, in this order:

* ``leg{i}.gain``: encoder gains, additive;
* one block per model term the model carries (:mod:`hexcal.terms`), in the order of
  :attr:`Hexapod.terms`: ``leg{i}.{term}.{suffix}``, leg-major, additive (e.g. the
  reading-nonlinearity coefficients ``leg{i}.nonlinearity.c{k}``, k = 2..K, m);
* ``target.{k}.x|y|z``: positions of point targets in {D}, additive (point-target calibration;
  ``k`` is the target's name, as in ``target.t1.x``);
* ``session.{s}.world_shift.x ... .rz``: per-session change of ``T_B^W`` (a moved tracker), a
  twist in {W}'s axes applied on the left, ``T_B^W(s) = [Rot(rx, ry, rz), (x, y, z)] . T_B^W``;
* ``session.{s}.leg{i}.offset_shift``: per-session change of the leg offsets (a re-homing);
* ``session.{s}.leg{i}.gain_shift``: per-session change of the encoder gains (opt-in; a gain and
  an offset of one session are told apart only by a spread of strut lengths within that session).

Session blocks exist for every session except the first (the reference session), whose world
frame, offsets and gains are the shared ``world_base``, ``leg{i}.offset`` and ``leg{i}.gain``.
Blocks that act on more than the :class:`~hexcal.model.Hexapod` (targets, sessions) act on a
:class:`CalibrationState`.

The *value* of a parameter is the reference model's value plus the correction: joint coordinates,
offsets and gains are absolute; frame twists are relative to the reference frame (reference 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import invert, twist_from_transform, twist_transform
from .model import Hexapod

__all__ = ["ParameterSpec", "CalibrationState", "FRAME_COORDS", "LEG_FIELDS", "SESSION_KINDS"]

FRAME_COORDS = ("x", "y", "z", "rx", "ry", "rz")
LEG_FIELDS = ("offset", "platform.x", "platform.y", "platform.z", "base.x", "base.y", "base.z")
SESSION_KINDS = ("world_base", "offsets", "gains")


@dataclass(frozen=True, eq=False)
class CalibrationState:
    """Everything a calibration estimates: the shared model plus targets and per-session frames.

    Attributes
    ----------
    model : Hexapod
        Shared geometry; its ``world_base`` and ``leg_offsets`` are the reference session's.
    targets : ndarray, shape (K, 3)
        Point-target positions in {D}, m (K may be 0).
    sessions : tuple of str, length S
        Session labels; ``sessions[0]`` is the reference.
    session_world : ndarray, shape (S, 4, 4)
        Left shift of ``T_B^W`` per session (identity for the reference).
    session_offsets : ndarray, shape (S, 6)
        Leg-offset shift per session, m (zero for the reference).
    session_gains : ndarray, shape (S, 6)
        Encoder-gain shift per session, m per reading unit (zero for the reference).
    """

    model: Hexapod
    targets: np.ndarray = None
    sessions: tuple = ("1",)
    session_world: np.ndarray = None
    session_offsets: np.ndarray = None
    session_gains: np.ndarray = None

    def __post_init__(self):
        S = len(self.sessions)
        t = np.zeros((0, 3)) if self.targets is None else np.array(self.targets, dtype=float).reshape(-1, 3)
        w = np.broadcast_to(np.eye(4), (S, 4, 4)).copy() if self.session_world is None else np.array(self.session_world, dtype=float)
        o = np.zeros((S, 6)) if self.session_offsets is None else np.array(self.session_offsets, dtype=float)
        g = np.zeros((S, 6)) if self.session_gains is None else np.array(self.session_gains, dtype=float)
        if w.shape != (S, 4, 4) or o.shape != (S, 6) or g.shape != (S, 6):
            raise ValueError(f"session frames/offsets/gains: expected ({S}, 4, 4), ({S}, 6) and ({S}, 6)")
        for name, value in (("targets", t), ("session_world", w), ("session_offsets", o), ("session_gains", g)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "sessions", tuple(self.sessions))

    def replace(self, **changes) -> "CalibrationState":
        import dataclasses

        return dataclasses.replace(self, **changes)

    def session_model(self, s: int) -> Hexapod:
        """The model seen in session ``s`` (index into ``sessions``)."""
        if (s == 0 and np.allclose(self.session_offsets[0], 0) and np.allclose(self.session_gains[0], 0)
                and np.allclose(self.session_world[0], np.eye(4))):
            return self.model
        return self.model.replace(
            world_base=self.session_world[s] @ self.model.world_base,
            leg_offsets=self.model.leg_offsets + self.session_offsets[s],
            leg_gains=self.model.leg_gains + self.session_gains[s],
        )


class _FrameBlock:
    """Twist correction of a frame attribute of the model (``world_base`` or ``platform_tool``)."""

    def __init__(self, attribute: str):
        self.attribute = self.key = attribute
        self.names = tuple(f"{attribute}.{c}" for c in FRAME_COORDS)
        self.units = ("length",) * 3 + ("angle",) * 3

    def apply(self, model, y):
        return {self.attribute: getattr(model, self.attribute) @ twist_transform(y)}

    def difference(self, reference, model):
        return twist_from_transform(invert(getattr(reference, self.attribute)) @ getattr(model, self.attribute))

    def reference_values(self, reference):
        return np.zeros(6)


class _LegBlock:
    """Per leg, interleaved as in the paper's e_g: offset, a_i (platform), b_i (base)."""

    key = "legs"
    names = tuple(
        f"leg{i}.offset" if f == "offset" else f"{f.split('.')[0]}{i}.{f.split('.')[1]}"
        for i in range(1, 7)
        for f in LEG_FIELDS
    )
    units = ("length",) * 42

    def apply(self, model, y):
        y = y.reshape(6, 7)
        return {
            "leg_offsets": model.leg_offsets + y[:, 0],
            "platform_joints": model.platform_joints + y[:, 1:4],
            "base_joints": model.base_joints + y[:, 4:7],
        }

    def _stack(self, model):
        return np.column_stack([model.leg_offsets, model.platform_joints, model.base_joints]).ravel()

    def difference(self, reference, model):
        return self._stack(model) - self._stack(reference)

    def reference_values(self, reference):
        return self._stack(reference)


class _GainBlock:
    """Encoder gains ``leg{i}.gain``: length per reading unit, additive."""

    key = "gains"
    names = tuple(f"leg{i}.gain" for i in range(1, 7))
    units = ("gain",) * 6

    def apply(self, model, y):
        return {"leg_gains": model.leg_gains + y}

    def difference(self, reference, model):
        return model.leg_gains - reference.leg_gains

    def reference_values(self, reference):
        return np.array(reference.leg_gains)


class _TermBlock:
    """The coefficients of one model term, ``leg{i}.{term}.{suffix}`` (:mod:`hexcal.terms`), additive;
    the block's key is the term's name."""

    def __init__(self, term):
        self.key = term.name
        self.names = term.parameter_names
        self.units = term.parameter_units

    def apply(self, model, y, terms=None):
        """``{"terms": ...}``: ``terms`` (default the model's) with this term moved by ``y``."""
        terms = model.terms if terms is None else terms
        return {"terms": tuple(t.replace(t.coefficients + y.reshape(6, -1)) if t.name == self.key else t for t in terms)}

    def difference(self, reference, model):
        return (model.term(self.key).coefficients - reference.term(self.key).coefficients).ravel()

    def reference_values(self, reference):
        return reference.term(self.key).coefficients.ravel().copy()


class _TargetBlock:
    """Point-target positions ``target.{k}.x|y|z`` in {D}, additive (acts on the state)."""

    key = "targets"
    state = True

    def __init__(self, labels):
        self.labels = tuple(labels)
        self.names = tuple(f"target.{k}.{c}" for k in self.labels for c in "xyz")
        self.units = ("length",) * len(self.names)

    def apply(self, state, y):
        return {"targets": state.targets + y.reshape(-1, 3)}

    def difference(self, reference, state):
        return (state.targets - reference.targets).ravel()

    def reference_values(self, reference):
        return reference.targets.ravel().copy()


class _SessionWorldBlock:
    """Per-session left shift of ``T_B^W``, ``session.{s}.world_shift.*`` (sessions 2..S)."""

    key = "session_world"
    state = True

    def __init__(self, sessions):
        self.sessions = tuple(sessions)
        self.names = tuple(f"session.{s}.world_shift.{c}" for s in self.sessions[1:] for c in FRAME_COORDS)
        self.units = (("length",) * 3 + ("angle",) * 3) * (len(self.sessions) - 1)

    def apply(self, state, y):
        w = np.array(state.session_world)
        w[1:] = twist_transform(y.reshape(-1, 6)) @ w[1:]
        return {"session_world": w}

    def difference(self, reference, state):
        return twist_from_transform(state.session_world[1:] @ invert(reference.session_world[1:])).ravel()

    def reference_values(self, reference):
        return np.zeros(len(self.names))


class _SessionLegBlock:
    """Per-session additive shift of a per-leg quantity (sessions 2..S): the leg offsets
    (``session.{s}.leg{i}.offset_shift``, m) or the encoder gains (``session.{s}.leg{i}.gain_shift``,
    m per reading unit)."""

    state = True

    def __init__(self, sessions, quantity: str):
        self.sessions, self.key = tuple(sessions), f"session_{quantity}s"
        self.names = tuple(f"session.{s}.leg{i}.{quantity}_shift" for s in self.sessions[1:] for i in range(1, 7))
        self.units = ("length" if quantity == "offset" else "gain",) * len(self.names)

    def apply(self, state, y):
        v = np.array(getattr(state, self.key))
        v[1:] += y.reshape(-1, 6)
        return {self.key: v}

    def difference(self, reference, state):
        return (getattr(state, self.key)[1:] - getattr(reference, self.key)[1:]).ravel()

    def reference_values(self, reference):
        return getattr(reference, self.key)[1:].ravel().copy()


@dataclass(frozen=True, eq=False)
class ParameterSpec:
    """Layout of a parameter vector: an ordered list of named blocks.

    Build it with :meth:`for_model`. ``names[k]`` labels entry k of every parameter vector,
    Jacobian column and covariance row that goes with this spec.
    """

    blocks: tuple

    @classmethod
    def for_model(
        cls, model: Hexapod, *, gains: bool | None = None, targets=(), sessions=(), per_session=()
    ) -> "ParameterSpec":
        """The paper's 54 parameters, plus the 6 encoder gains when ``gains`` is true (default:
        when ``model.readings == "encoder"``), the coefficients of each term the model carries, the coordinates of the named point ``targets``, and per-session shifts
        of the kinds in ``per_session`` (``"world_base"``, ``"offsets"``, ``"gains"``) for every
        session label in ``sessions`` after the first."""
        if gains is None:
            gains = model.readings == "encoder"
        unknown = [k for k in per_session if k not in SESSION_KINDS]
        if unknown:
            raise ValueError(f"per_session: expected some of {', '.join(SESSION_KINDS)}, got {unknown[0]!r}")
        blocks = (_FrameBlock("world_base"), _LegBlock(), _FrameBlock("platform_tool"))
        blocks += (_GainBlock(),) if gains else ()
        blocks += tuple(_TermBlock(t) for t in model.terms)
        blocks += (_TargetBlock(targets),) if len(targets) else ()
        if len(sessions) > 1:
            blocks += (_SessionWorldBlock(sessions),) if "world_base" in per_session else ()
            blocks += (_SessionLegBlock(sessions, "offset"),) if "offsets" in per_session else ()
            if "gains" in per_session:
                if not gains:
                    raise ValueError("per_session 'gains': the encoder gains are not calibration parameters here "
                                     "(leg readings in length units, or gains turned off)")
                blocks += (_SessionLegBlock(sessions, "gain"),)
        return cls(blocks)

    @property
    def has_state_blocks(self) -> bool:
        """Whether some block acts on a :class:`CalibrationState` rather than the model alone."""
        return any(getattr(b, "state", False) for b in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for b in self.blocks for n in b.names)

    @property
    def units(self) -> tuple[str, ...]:
        """Kind of each entry: ``"length"`` (m), ``"angle"`` (rad), ``"gain"`` (m per reading unit) or a
        term's kind (``"compliance"``, m/N)."""
        return tuple(u for b in self.blocks for u in b.units)

    @property
    def size(self) -> int:
        return sum(len(b.names) for b in self.blocks)

    def slices(self) -> dict:
        """Slice of each block's entries, keyed by block kind (``"world_base"``, ``"legs"``, ...)."""
        out, start = {}, 0
        for b in self.blocks:
            out[b.key] = slice(start, start + len(b.names))
            start += len(b.names)
        return out

    def index(self, name: str) -> int:
        """Position of parameter ``name``; raises ``KeyError`` with the known names' pattern."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown parameter {name!r}; names look like 'world_base.rx', 'base3.z', 'leg2.offset'") from None

    def _split(self, y):
        y = np.asarray(y, dtype=float)
        if y.shape != (self.size,):
            raise ValueError(f"parameter vector: expected shape ({self.size},), got {y.shape}")
        return np.split(y, np.cumsum([len(b.names) for b in self.blocks])[:-1])

    def _check_state(self, obj):
        if self.has_state_blocks and not isinstance(obj, CalibrationState):
            raise TypeError("this spec has target or session parameters: pass a CalibrationState, not a Hexapod")

    def apply(self, model, y):
        """The model (or :class:`CalibrationState`) obtained by applying correction ``y`` (shape
        ``(size,)``, SI) to ``model``."""
        self._check_state(model)
        state = model if isinstance(model, CalibrationState) else None
        hexapod = state.model if state is not None else model
        changes, state_changes = {}, {}
        for block, part in zip(self.blocks, self._split(y)):
            if getattr(block, "state", False):
                state_changes.update(block.apply(state.replace(**state_changes) if state_changes else state, part))
            elif isinstance(block, _TermBlock):  # several term blocks each move their own term
                changes.update(block.apply(hexapod, part, changes.get("terms")))
            else:
                changes.update(block.apply(hexapod, part))
        hexapod = hexapod.replace(**changes)
        return hexapod if state is None else state.replace(model=hexapod, **state_changes)

    def _parts(self, obj, method, *args):
        self._check_state(obj)
        out = []
        for b in self.blocks:
            if isinstance(obj, CalibrationState) and not getattr(b, "state", False):
                out.append(getattr(b, method)(*[a.model for a in args]))
            else:
                out.append(getattr(b, method)(*args))
        return np.concatenate(out) if out else np.zeros(0)

    def difference(self, reference, model) -> np.ndarray:
        """The correction ``y`` with ``apply(reference, y) == model`` (exact inverse of :meth:`apply`)."""
        return self._parts(reference, "difference", reference, model)

    def reference_values(self, reference) -> np.ndarray:
        """Values of the parameters in the reference model or state (frame twists are 0)."""
        return self._parts(reference, "reference_values", reference)
