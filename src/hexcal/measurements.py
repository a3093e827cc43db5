"""Measurement sets: what was commanded and what the instrument saw, as validated arrays.

A :class:`PoseMeasurements` holds N full-pose measurements: leg readings ``(N, 6)`` and the
measured tool pose ``T_D^W`` ``(N, 4, 4)``, SI units, with a string id per pose. A
:class:`PointMeasurements` holds N leg-reading sets and the measured world positions of point
targets (laser-tracker reflectors) on the platform, any number per pose. Both carry an optional
session label per pose (a day, a tracker placement, a homing), and optional per-pose *operating
conditions* (named columns such as a payload force or a temperature, SI, that model terms read;
:mod:`hexcal.terms`). File formats live in
:mod:`hexcal.io`; this module is format-free.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from .terms import take_conditions

__all__ = ["PoseMeasurements", "PointMeasurements", "session_labels"]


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
    sessions : tuple of str, length N
        Session label of each pose (default all ``"1"``).
    covariance : ndarray, shape (N, 6, 6), or None
        Per-pose covariance of the measured body twist.
    conditions : dict
        Operating conditions ``{column: (N,) array}`` (SI; temperatures in degC).
    """

    readings: np.ndarray
    poses: np.ndarray
    ids: tuple = None
    sessions: tuple = None
    covariance: np.ndarray | None = None
    conditions: dict = None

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
        object.__setattr__(self, "sessions", _sessions(self.sessions, len(readings)))
        if self.covariance is not None:
            cov = np.array(self.covariance, dtype=float)
            if cov.shape != (len(readings), 6, 6) or not np.all(np.isfinite(cov)):
                raise ValueError(f"covariance: expected finite shape ({len(readings)}, 6, 6), got {cov.shape}")
            cov.flags.writeable = False
            object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "conditions", _conditions(self.conditions, len(readings)))

    def __len__(self) -> int:
        return self.readings.shape[0]

    def subset(self, index) -> "PoseMeasurements":
        """The measurements selected by a boolean mask or integer index array."""
        index = np.arange(len(self))[index]
        return PoseMeasurements(
            self.readings[index], self.poses[index], tuple(self.ids[i] for i in index),
            tuple(self.sessions[i] for i in index), None if self.covariance is None else self.covariance[index],
            take_conditions(self.conditions, index),
        )


def _sessions(sessions, n: int) -> tuple:
    out = ("1",) * n if sessions is None else tuple(map(str, sessions))
    if len(out) != n:
        raise ValueError(f"sessions: expected {n} labels, got {len(out)}")
    return out


def _conditions(conditions, n: int) -> dict:
    out = {}
    for name, values in (conditions or {}).items():
        v = np.array(values, dtype=float)
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise ValueError(f"operating condition {name!r}: expected {n} finite values, got shape {v.shape}")
        v.flags.writeable = False
        out[str(name)] = v
    return out


def session_labels(sessions) -> tuple:
    """Distinct session labels in order of first appearance; the first is the reference session."""
    return tuple(dict.fromkeys(sessions))


@dataclass(frozen=True, eq=False)
class PointMeasurements:
    """Positions of point targets on the platform, measured in the world {W}.

    Attributes
    ----------
    readings : ndarray, shape (N, 6)
        Leg readings of each pose.
    ids : tuple of str, length N
        Pose names.
    pose_index : ndarray of int, shape (M,)
        For each observation, the row of its pose in ``readings``.
    target_index : ndarray of int, shape (M,)
        For each observation, its target (index into ``targets``).
    points : ndarray, shape (M, 3)
        Measured target positions in {W}, m.
    targets : tuple of str, length K
        Target names; their positions in {D} become the parameters ``target.{name}.x|y|z``.
    sessions : tuple of str, length N
        Session label of each pose (default all ``"1"``).
    conditions : dict
        Operating conditions of each pose ``{column: (N,) array}``, as in :class:`PoseMeasurements`.

    Observations are kept sorted by pose, so each pose's rows are contiguous.
    """

    readings: np.ndarray
    ids: tuple
    pose_index: np.ndarray
    target_index: np.ndarray
    points: np.ndarray
    targets: tuple
    sessions: tuple = None
    conditions: dict = None

    def __post_init__(self):
        readings = np.array(self.readings, dtype=float)
        if readings.ndim != 2 or readings.shape[1] != 6:
            raise ValueError(f"readings: expected shape (N, 6), got {readings.shape}")
        n = len(readings)
        ids = tuple(map(str, self.ids))
        if len(ids) != n or len(set(ids)) != n:
            raise ValueError("ids: expected one distinct name per pose")
        pi = np.asarray(self.pose_index, dtype=int)
        ti = np.asarray(self.target_index, dtype=int)
        pts = np.array(self.points, dtype=float)
        m = len(pi)
        if ti.shape != (m,) or pts.shape != (m, 3):
            raise ValueError(f"observations: expected {m} target indices and ({m}, 3) points")
        if m and (pi.min() < 0 or pi.max() >= n or ti.min() < 0 or ti.max() >= len(self.targets)):
            raise ValueError("observations: pose or target index out of range")
        if not (np.all(np.isfinite(readings)) and np.all(np.isfinite(pts))):
            raise ValueError("measurements must be finite")
        order = np.lexsort((ti, pi))
        for name, value in (("readings", readings), ("pose_index", pi[order]), ("target_index", ti[order]),
                            ("points", pts[order])):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "targets", tuple(map(str, self.targets)))
        object.__setattr__(self, "sessions", _sessions(self.sessions, n))
        object.__setattr__(self, "conditions", _conditions(self.conditions, n))

    def __len__(self) -> int:
        return self.readings.shape[0]

    def subset(self, index) -> "PointMeasurements":
        """The poses selected by a boolean mask or integer index array, with their observations."""
        index = np.arange(len(self))[index]
        new = np.full(len(self), -1)
        new[index] = np.arange(len(index))
        keep = new[self.pose_index] >= 0
        return PointMeasurements(
            self.readings[index], tuple(self.ids[i] for i in index), new[self.pose_index[keep]],
            self.target_index[keep], self.points[keep], self.targets, tuple(self.sessions[i] for i in index),
            take_conditions(self.conditions, index),
        )

    def counts(self) -> np.ndarray:
        """Number of poses in which each target was seen, shape (K,)."""
        return np.bincount(self.target_index, minlength=len(self.targets))
