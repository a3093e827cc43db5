"""Measurement sets: what was commanded and what the instrument saw, as validated arrays.

A :class:`PoseMeasurements` holds N full-pose measurements: leg readings ``(N, 6)`` and the
measured tool pose ``T_D^W`` ``(N, 4, 4)``, SI units, with a string id per pose. File formats
live in :mod:`hexcal.io`; this module is format-free.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

__all__ = ["PoseMeasurements"]


@dataclass(frozen=True, eq=False)
class PoseMeasurements:
    """Full 6-DoF pose measurements of the tool frame {D} in the world {W}.

    Attributes
    ----------
    readings : ndarray, shape (N, 6)
        Leg readings ``l1 ... l6`` (commanded lengths, m, or encoder units).
    poses : ndarray, shape (N, 4, 4)
        Measured ``T_D^W``.
    ids : tuple of str, length N
        Pose names (default ``"1"``, ``"2"``, ... in file order).
    """

    readings: np.ndarray
    poses: np.ndarray
    ids: tuple = None

    def __post_init__(self):
        readings = np.array(self.readings, dtype=float)
        poses = np.array(self.poses, dtype=float)
        if readings.ndim != 2 or readings.shape[1] != 6:
            raise ValueError(f"readings: expected shape (N, 6), got {readings.shape}")
        if poses.shape != (readings.shape[0], 4, 4):
            raise ValueError(f"poses: expected shape ({readings.shape[0]}, 4, 4), got {poses.shape}")
        if not (np.all(np.isfinite(readings)) and np.all(np.isfinite(poses))):
            raise ValueError("measurements must be finite")
        ids = tuple(str(i + 1) for i in range(len(readings))) if self.ids is None else tuple(map(str, self.ids))
        if len(ids) != len(readings):
            raise ValueError(f"ids: expected {len(readings)} names, got {len(ids)}")
        if len(set(ids)) != len(ids):
            dup = sorted(k for k, c in Counter(ids).items() if c > 1)
            raise ValueError(f"duplicate pose ids: {', '.join(dup[:5])}")
        for name, value in (("readings", readings), ("poses", poses)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "ids", ids)

    def __len__(self) -> int:
        return self.readings.shape[0]

    def subset(self, index) -> "PoseMeasurements":
        """The measurements selected by a boolean mask or integer index array."""
        index = np.arange(len(self))[index]
        return PoseMeasurements(self.readings[index], self.poses[index], tuple(self.ids[i] for i in index))
