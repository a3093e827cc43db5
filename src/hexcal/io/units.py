"""Units and angle conventions of a file: the one place where mm and degrees exist.

Every reader converts to SI (m, rad, rotation matrices) through a :class:`Units`, and every writer
converts back through the same object, so a file is written in the units it was read in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Units", "LENGTH_UNITS", "ANGLE_UNITS", "QUATERNION_ORDERS", "CONDITION_UNITS"]

# numpy and hexcal.frames are imported where they are used: the command line's help reads these
# names, and must not wait for the numerical stack to load
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6}
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
QUATERNION_ORDERS = ("xyzw", "wxyz")  # scalar last, scalar first
# units of operating-condition columns (hexcal.terms.CONDITION_COLUMNS), per kind; the first is the default
CONDITION_UNITS = {
    "force": {"N": 1.0, "kN": 1e3},
    "moment": {"N*m": 1.0, "N.m": 1.0, "Nm": 1.0, "kN*m": 1e3},
    "temperature": {"degC": 1.0, "C": 1.0},
    "angle": {"deg": math.pi / 180.0, "rad": 1.0},
}


@dataclass(frozen=True)
class Units:
    """Length unit, angle unit and Euler sequence of a file.

    ``euler`` is a scipy ``Rotation.from_euler`` sequence: lower case extrinsic, upper case
    intrinsic (e.g. ``"xyz"`` is LinuxCNC's ``Rz(c) Ry(b) Rx(a)``, ``"XYZ"`` is PI's U, V, W).
    """

    length: str = "m"
    angle: str = "rad"
    euler: str = "xyz"

    def __post_init__(self):
        if self.length not in LENGTH_UNITS:
            raise ValueError(f"unknown length unit {self.length!r}: expected one of {', '.join(LENGTH_UNITS)}")
        if self.angle not in ANGLE_UNITS:
            raise ValueError(f"unknown angle unit {self.angle!r}: expected one of {', '.join(ANGLE_UNITS)}")
        from ..frames import check_euler

        check_euler(self.euler)

    @property
    def length_scale(self) -> float:
        """Metres per file length unit."""
        return LENGTH_UNITS[self.length]

    @property
    def angle_scale(self) -> float:
        """Radians per file angle unit."""
        return ANGLE_UNITS[self.angle]

    def with_overrides(self, length: str | None = None, angle: str | None = None) -> "Units":
        """A copy with the length and/or angle unit replaced (``None`` keeps them)."""
        return Units(length or self.length, angle or self.angle, self.euler)

    def pose_to_si(self, vector) -> np.ndarray:
        """Transforms ``(..., 4, 4)`` from ``[x, y, z, a1, a2, a3]`` rows in file units."""
        import numpy as np

        from ..frames import transform_from_vector

        v = np.asarray(vector, dtype=float)
        si = np.concatenate([v[..., :3] * self.length_scale, v[..., 3:6] * self.angle_scale], axis=-1)
        return transform_from_vector(si, self.euler)

    def pose_from_si(self, T) -> np.ndarray:
        """``[x, y, z, a1, a2, a3]`` rows in file units of transforms ``(..., 4, 4)``."""
        import numpy as np

        from ..frames import vector_from_transform

        v = vector_from_transform(T, self.euler)
        return np.concatenate([v[..., :3] / self.length_scale, v[..., 3:6] / self.angle_scale], axis=-1)

    def to_dict(self) -> dict:
        return {"length": self.length, "angle": self.angle, "euler": self.euler}
