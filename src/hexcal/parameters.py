"""Named parameter vectors: the seed paper's error vector y, by name.

A parameter vector is a *correction* to a reference model (usually the nominal one). The core
layout follows the paper's order ``y = [d_b delta_b | e_g | d_d delta_d]``:

* ``world_base.x .y .z .rx .ry .rz``: twist of ``T_B^W`` in {B}'s own axes (Eq. 14),
  ``T_B^W = T_B^W,ref . [Rot(rx, ry, rz), (x, y, z)]``;
* for i = 1..6: ``leg{i}.offset``, ``platform{i}.x|y|z`` (a_i), ``base{i}.x|y|z`` (b_i), additive;
* ``platform_tool.x ... .rz``: twist of ``T_D^A`` in {D}'s own axes.

Optional blocks are appended after the core: ``leg{i}.gain`` (encoder gains, additive). A block
knows its names, how to apply a correction to a model and how to read one back, so further
blocks (targets, per-session nuisance parameters) slot in without touching the core.

The *value* of a parameter is the reference model's value plus the correction: joint coordinates,
offsets and gains are absolute; frame twists are relative to the reference frame (reference 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import invert, twist_from_transform, twist_transform
from .model import Hexapod

__all__ = ["ParameterSpec", "FRAME_COORDS", "LEG_FIELDS"]

FRAME_COORDS = ("x", "y", "z", "rx", "ry", "rz")
LEG_FIELDS = ("offset", "platform.x", "platform.y", "platform.z", "base.x", "base.y", "base.z")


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


@dataclass(frozen=True, eq=False)
class ParameterSpec:
    """Layout of a parameter vector: an ordered list of named blocks.

    Build it with :meth:`for_model`. ``names[k]`` labels entry k of every parameter vector,
    Jacobian column and covariance row that goes with this spec.
    """

    blocks: tuple

    @classmethod
    def for_model(cls, model: Hexapod, *, gains: bool | None = None) -> "ParameterSpec":
        """The paper's 54 parameters, plus the 6 encoder gains when ``gains`` is true (default:
        when ``model.readings == "encoder"``)."""
        if gains is None:
            gains = model.readings == "encoder"
        blocks = (_FrameBlock("world_base"), _LegBlock(), _FrameBlock("platform_tool"))
        return cls(blocks + ((_GainBlock(),) if gains else ()))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for b in self.blocks for n in b.names)

    @property
    def units(self) -> tuple[str, ...]:
        """Kind of each entry: ``"length"`` (m), ``"angle"`` (rad) or ``"gain"`` (m per reading unit)."""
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

    def apply(self, model: Hexapod, y) -> Hexapod:
        """The model obtained by applying correction ``y`` (shape ``(size,)``, SI) to ``model``."""
        changes = {}
        for block, part in zip(self.blocks, self._split(y)):
            changes.update(block.apply(model, part))
        return model.replace(**changes)

    def difference(self, reference: Hexapod, model: Hexapod) -> np.ndarray:
        """The correction ``y`` with ``apply(reference, y) == model`` (exact inverse of :meth:`apply`)."""
        return np.concatenate([b.difference(reference, model) for b in self.blocks])

    def reference_values(self, reference: Hexapod) -> np.ndarray:
        """Values of the parameters in the reference model (frame twists are 0)."""
        return np.concatenate([b.reference_values(reference) for b in self.blocks])
