"""Measurement, pose and leg files (CSV), converted to SI at this boundary.

* measurement file: ``l1 ... l6`` and ``x y z rx ry rz`` (optional ``id``);
* pose file: ``x y z rx ry rz`` (optional ``id``), e.g. for ``hexcal ik``;
* leg file: ``l1 ... l6`` (optional ``id``), e.g. for ``hexcal fk``.

Lengths and angles are in the model file's units and Euler sequence unless overridden.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputFileError
from ..measurements import PoseMeasurements
from .tables import LEG_COLUMNS, POSE_COLUMNS, Table, read_table, write_table
from .units import Units

__all__ = ["read_measurements", "read_poses", "read_legs", "write_measurements", "write_poses", "write_legs", "ids_of"]


def ids_of(table: Table) -> tuple[str, ...]:
    """Pose ids (column ``id``, or row numbers from 1); duplicates are an error."""
    if not table.has("id"):
        return tuple(str(i + 1) for i in range(len(table.rows)))
    ids = [s.strip() for s in table.strings("id")]
    seen = {}
    for name, line in zip(ids, table.lines):
        if not name:
            raise InputFileError(table.path, "column 'id' is empty", line=line)
        if name in seen:
            raise InputFileError(table.path, f"duplicate id {name!r} (first on line {seen[name]})", line=line)
        seen[name] = line
    return tuple(ids)


def _readings(table: Table, units: Units, model_readings: str) -> np.ndarray:
    q = table.numbers(LEG_COLUMNS)
    return q * units.length_scale if model_readings == "length" else q


def _poses(table: Table, units: Units) -> np.ndarray:
    return units.pose_to_si(table.numbers(POSE_COLUMNS))


def read_measurements(path, units: Units, readings: str = "length") -> PoseMeasurements:
    """Full-pose measurements: leg readings and measured tool poses, in SI."""
    table = read_table(path)
    table.require(LEG_COLUMNS, "leg readings")
    table.require(POSE_COLUMNS, "measured pose of {D} in {W}")
    return PoseMeasurements(_readings(table, units, readings), _poses(table, units), ids_of(table))


def read_poses(path, units: Units) -> tuple[np.ndarray, tuple[str, ...]]:
    """Tool poses ``(N, 4, 4)`` and their ids."""
    table = read_table(path)
    table.require(POSE_COLUMNS, "pose of {D} in {W}")
    return _poses(table, units), ids_of(table)


def read_legs(path, units: Units, readings: str = "length") -> tuple[np.ndarray, tuple[str, ...]]:
    """Leg readings ``(N, 6)`` (SI for length readings) and their ids."""
    table = read_table(path)
    table.require(LEG_COLUMNS, "leg readings")
    return _readings(table, units, readings), ids_of(table)


def _pose_columns(T, units: Units):
    v = units.pose_from_si(T)
    return [v[:, k] for k in range(6)]


def _leg_columns(q, units: Units, readings: str):
    q = np.asarray(q) / (units.length_scale if readings == "length" else 1.0)
    return [q[:, k] for k in range(6)]


def write_poses(path, T, ids, units: Units, extra: dict | None = None, comments=()) -> None:
    """Write tool poses ``(N, 4, 4)`` with ids (and optional extra columns) in file units."""
    extra = extra or {}
    write_table(path, ("id",) + POSE_COLUMNS + tuple(extra), [list(ids)] + _pose_columns(T, units) + list(extra.values()), comments)


def write_legs(path, q, ids, units: Units, readings: str = "length", extra: dict | None = None, comments=()) -> None:
    """Write leg readings ``(N, 6)`` with ids (and optional extra columns) in file units."""
    extra = extra or {}
    write_table(path, ("id",) + LEG_COLUMNS + tuple(extra), [list(ids)] + _leg_columns(q, units, readings) + list(extra.values()), comments)


def write_measurements(path, data: PoseMeasurements, units: Units, readings: str = "length", comments=()) -> None:
    """Write a measurement file (ids, leg readings, measured poses) in file units."""
    write_table(
        path,
        ("id",) + LEG_COLUMNS + POSE_COLUMNS,
        [list(data.ids)] + _leg_columns(data.readings, units, readings) + _pose_columns(data.poses, units),
        comments,
    )
