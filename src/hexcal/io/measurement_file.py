"""Measurement, pose, leg and point-target files (CSV), converted to SI at this boundary.

* measurement file: ``l1 ... l6``, ``x y z`` and an orientation (optional ``id``, ``session``);
* pose file: ``x y z rx ry rz`` (optional ``id``), e.g. for ``hexcal ik``;
* leg file: ``l1 ... l6`` (optional ``id``, ``session``), e.g. for ``hexcal fk``;
* point file: ``pose_id, target, x, y, z``: one row per target seen in a pose, joined by
  ``pose_id`` to the ``id`` column of a leg file;
* target-position file: ``target, x, y, z``: approximate (e.g. CAD) positions of point targets in
  {D}, one row per target.

Orientation columns, exactly one set: ``rx ry rz`` (Euler angles in the ``[units].euler``
sequence), ``qx qy qz qw`` (a unit quaternion; the order must be declared, ``"xyzw"`` scalar last
or ``"wxyz"`` scalar first, and must match the header's column order: it is never guessed), or
``r11 ... r33`` (a rotation matrix, row by row). Quaternions off unit norm by more than
:data:`QUATERNION_TOLERANCE` and matrices off orthonormal by more than :data:`MATRIX_TOLERANCE`
are errors; within tolerance they are normalised.

Lengths and angles are in the model file's units unless overridden, or unless the header says
``x [mm]``: one length unit and one angle unit per file, a mix is an error.

Operating conditions: measurement, leg and pose files may carry per-pose columns that model terms
read (:data:`hexcal.terms.CONDITION_COLUMNS`: forces in N, moments in N*m, temperatures in degC,
or the unit the header gives, e.g. ``fx [kN]``). A column the model's terms need and the file
lacks is an error naming the file and the column.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputFileError
from ..frames import euler_matrix, make_transform
from ..measurements import PointMeasurements, PoseMeasurements
from ..parameters import SESSION_KINDS
from ..terms import ANGLE_LIMIT, CONDITION_COLUMNS
from .tables import (CHUNK_ROWS, LEG_COLUMNS, MATRIX_COLUMNS, POSE_COLUMNS, QUATERNION_COLUMNS, Table, iter_table,
                     read_table, write_table)
from .units import ANGLE_UNITS, CONDITION_UNITS, LENGTH_UNITS, QUATERNION_ORDERS, Units

__all__ = [
    "read_measurements", "check_conditions", "read_poses", "read_legs", "iter_poses", "iter_legs", "read_points", "read_target_positions", "write_measurements", "write_poses",
    "write_legs", "measurement_conventions", "ids_of", "sessions_of", "model_file_settings", "QUATERNION_ORDERS", "QUATERNION_TOLERANCE", "MATRIX_TOLERANCE",
]

QUATERNION_TOLERANCE = 1e-3  # | ||q|| - 1 | above this is an error
MATRIX_TOLERANCE = 1e-3  # max | R^T R - I | above this is an error


def ids_of(table: Table, seen: set | None = None, start: int = 0) -> tuple[str, ...]:
    """Pose ids (column ``id``, or row numbers from 1); duplicates are an error.

    For a file read in chunks (:func:`~hexcal.io.tables.iter_table`), pass every chunk the same
    ``seen`` set (the ids so far, filled in here) and ``start``, the number of rows before the chunk.
    """
    if not table.has("id"):
        return tuple(str(start + i + 1) for i in range(len(table)))
    ids = [s.strip() for s in table.strings("id")]
    seen = set() if seen is None else seen
    chunk = set(ids)
    if len(chunk) == len(ids) and "" not in chunk and seen.isdisjoint(chunk):  # the usual case, at C speed
        seen |= chunk
        return tuple(ids)
    here = {}
    for name, line in zip(ids, table.lines):
        if not name:
            raise InputFileError(table.path, "column 'id' is empty", line=line)
        if name in here or name in seen:
            first = _first_line(table.path, name) if name in seen else here[name]
            raise InputFileError(table.path, f"duplicate id {name!r} (first on line {first})", line=line)
        here[name] = line
    raise AssertionError("unreachable: a duplicate was detected")


def _first_line(path, name: str) -> int:
    """The line of the first row of ``path`` whose id is ``name`` (for the message of a duplicate
    found chunks later: the ids kept in memory are a set, without their lines)."""
    for table in iter_table(path):
        for cell, line in zip(table.strings("id"), table.lines):
            if cell.strip() == name:
                return line
    raise AssertionError(f"{path}: id {name!r} not found again")


def sessions_of(table: Table) -> tuple[str, ...] | None:
    """Session labels (column ``session``), or None when the file has no such column."""
    if not table.has("session"):
        return None
    out = [s.strip() for s in table.strings("session")]
    for name, line in zip(out, table.lines):
        if not name:
            raise InputFileError(table.path, "column 'session' is empty", line=line)
    return tuple(out)


def _file_units(table: Table, units: Units, length_columns, angle_columns) -> Units:
    """The file's units: ``units``, unless the header annotates columns (``x [mm]``), which must
    then agree with each other (one length unit and one angle unit per file)."""
    out = {}
    for kind, columns, known in (("length", length_columns, LENGTH_UNITS), ("angle", angle_columns, ANGLE_UNITS)):
        found = {c: table.units[c] for c in columns if c in table.units}
        for c, u in found.items():
            if u not in known:
                raise InputFileError(table.path, f"column '{c}': unknown {kind} unit {u!r} (expected one of {', '.join(known)})",
                                     line=table.header_line)
        if len(set(found.values())) > 1:
            (c1, u1), *rest = found.items()
            c2, u2 = next((c, u) for c, u in rest if u != u1)
            raise InputFileError(table.path, f"mixed {kind} units: column '{c1}' is in {u1} but column '{c2}' in {u2}; "
                                 "use one unit per file", line=table.header_line)
        out[kind] = next(iter(found.values())) if found else None
    return units.with_overrides(out["length"], out["angle"])


def _default_condition_unit(column: str) -> float:
    """SI per unit of an operating-condition column without a unit in its header."""
    return next(iter(CONDITION_UNITS[CONDITION_COLUMNS[column]].values()))


def check_conditions(path, model, columns, line: int | None = None) -> None:
    """The columns ``columns`` (names, in file order) of the file ``path`` give every operating
    condition ``model``'s terms need, and none that a term would ignore for others (``temperature``
    beside ``t1 ... t6``); ``line`` is the header's, when the columns are the whole header."""
    for name, column in model.missing_conditions(columns)[:1]:
        header = f"; the header has: {', '.join(columns)}" if line is not None else ""
        raise InputFileError(path, f"missing column {column} (an operating condition the model's [terms.{name}] "
                             f"needs){header}", line=line)
    for name, column, instead in model.ignored_conditions(columns)[:1]:
        raise InputFileError(path, f"columns {column} and {instead} both given: the model's [terms.{name}] reads "
                             f"{instead} and would ignore {column}; keep one (rename the other to keep it in the "
                             "file)", line=line)


def conditions_of(table: Table, model=None, problems: list | None = None) -> dict:
    """The operating-condition columns of the file, ``{column: (N,) array}`` in SI (degC for
    temperatures), checked against ``model``'s terms (:func:`check_conditions`). With ``problems``
    (one text per row, ``""`` for none), a cell that is not a finite number is NaN and its row's
    problem (unless it has one) instead of an error."""
    if model is not None:
        check_conditions(table.path, model, table.header, table.header_line)
    out = {}
    for column, kind in CONDITION_COLUMNS.items():
        if not table.has(column):
            continue
        known = CONDITION_UNITS[kind]
        unit = table.units.get(column, next(iter(known)))
        if unit not in known:
            raise InputFileError(table.path, f"column '{column}': unknown {kind} unit {unit!r} (expected one of "
                                 f"{', '.join(known)})", line=table.header_line)
        if problems is None:
            values = table.numbers((column,))[:, 0]
        else:
            values, bad = table.numbers_or_problems((column,))
            values = values[:, 0]
            problems[:] = [p or b for p, b in zip(problems, bad)]
        out[column] = values * known[unit]
        if kind == "angle":
            _check_turns(table, column, unit, values, out[column], problems)
    return out


def _check_turns(table: Table, column: str, unit: str, values, si, problems: list | None) -> None:
    """An angle column's values (``values`` as written, ``si`` in rad) within :data:`ANGLE_LIMIT`:
    beyond it a row is an error, or with ``problems`` that row's problem."""
    hint = f"the header names {unit}" if column in table.units else f"the column is read in {unit} unless its " \
        "header names another"
    for r in np.flatnonzero(np.abs(si) > ANGLE_LIMIT):
        text = f"column '{column}': {values[r]:g} {unit} is more than two turns: an angle in another unit? ({hint})"
        if problems is None:
            raise InputFileError(table.path, text, line=table.lines[r])
        problems[r] = problems[r] or text


def _readings(table: Table, units: Units, model_readings: str) -> np.ndarray:
    q = table.numbers(LEG_COLUMNS)
    return q * units.length_scale if model_readings == "length" else q


def _orientation_columns(table: Table):
    sets = [name for name, cols in (("euler", POSE_COLUMNS[3:]), ("quaternion", QUATERNION_COLUMNS), ("matrix", MATRIX_COLUMNS))
            if any(c in table.header for c in cols)]
    if len(sets) > 1:
        raise InputFileError(table.path, f"orientation given twice ({' and '.join(sets)} columns): keep one set",
                             line=table.header_line)
    return sets[0] if sets else "euler"


def _rotations(table: Table, units: Units, quaternion: str | None) -> np.ndarray:
    """Measured rotation matrices ``(N, 3, 3)`` from the one orientation column set of the file."""
    kind = _orientation_columns(table)
    if kind == "euler":
        table.require(POSE_COLUMNS[3:], "measured orientation of {D} in {W}")
        angles = table.numbers(POSE_COLUMNS[3:]) * units.angle_scale
        return euler_matrix(units.euler, angles)
    if kind == "quaternion":
        table.require(QUATERNION_COLUMNS, "measured orientation quaternion")
        in_header = "".join(c[1] for c in sorted(QUATERNION_COLUMNS, key=table.header.index))
        if quaternion is None:
            raise InputFileError(
                table.path, f"quaternion order not declared (the header lists q{',q'.join(in_header)}): pass "
                "--quaternion-order xyzw (scalar last) or wxyz (scalar first), or set [units].quaternion in the "
                "model file", line=table.header_line)
        if quaternion not in QUATERNION_ORDERS:
            raise InputFileError(table.path, f"unknown quaternion order {quaternion!r}: expected xyzw or wxyz")
        if in_header != quaternion:
            raise InputFileError(table.path, f"the header lists the quaternion as q{',q'.join(in_header)}, but the declared "
                                 f"order is {quaternion}", line=table.header_line)
        q = table.numbers(QUATERNION_COLUMNS)  # x, y, z, w whatever the file order
        norm = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_TOLERANCE)
        if bad.size:
            raise InputFileError(table.path, f"quaternion norm is {norm[bad[0]]:.6g}, not 1 (tolerance "
                                 f"{QUATERNION_TOLERANCE:g}): is this a unit quaternion?", line=table.lines[bad[0]])
        from scipy.spatial.transform import Rotation  # here: scipy.spatial is slow to import

        return Rotation.from_quat(q / norm[:, None]).as_matrix()
    table.require(MATRIX_COLUMNS, "measured rotation matrix, row by row")
    R = table.numbers(MATRIX_COLUMNS).reshape(-1, 3, 3)
    dev = np.max(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)), axis=(1, 2))
    bad = np.flatnonzero((dev > MATRIX_TOLERANCE) | (np.linalg.det(R) <= 0))
    if bad.size:
        raise InputFileError(table.path, f"r11..r33 is not a rotation matrix (|R^T R - I| = {dev[bad[0]]:.3g}, "
                             f"det = {np.linalg.det(R[bad[0]]):.4g})", line=table.lines[bad[0]])
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _poses(table: Table, units: Units, quaternion: str | None = None) -> np.ndarray:
    table.require(POSE_COLUMNS[:3], "measured position of {D} in {W}")
    return make_transform(_rotations(table, units, quaternion), table.numbers(POSE_COLUMNS[:3]) * units.length_scale)


def _units_for(table: Table, units: Units, readings: str) -> Units:
    if readings == "encoder":
        annotated = [c for c in LEG_COLUMNS if c in table.units]
        if annotated:
            raise InputFileError(table.path, f"column '{annotated[0]}': the model reads encoder counts, which have "
                                 f"no unit (remove the [{table.units[annotated[0]]}])", line=table.header_line)
    lengths = POSE_COLUMNS[:3] + (LEG_COLUMNS if readings == "length" else ())
    return _file_units(table, units, lengths, POSE_COLUMNS[3:])


def measurement_conventions(path, units: Units, readings: str = "length") -> tuple[str, Units, np.ndarray | None]:
    """The orientation column set of a measurement file (``"euler"``, ``"quaternion"`` or
    ``"matrix"``), the units it is read in (``units`` unless the header annotates columns) and,
    for Euler angles, the angle values as written ``(N, 3)`` (file units; None otherwise)."""
    table = read_table(path)
    kind = _orientation_columns(table)
    angles = table.numbers(POSE_COLUMNS[3:]) if kind == "euler" else None
    return kind, _units_for(table, units, readings), angles


def read_measurements(path, units: Units, readings: str = "length", quaternion: str | None = None,
                      model=None) -> PoseMeasurements:
    """Full-pose measurements: leg readings, measured tool poses, sessions and operating
    conditions, in SI.

    ``quaternion`` declares the order of quaternion columns (``"xyzw"`` or ``"wxyz"``); the
    condition columns ``model``'s terms need are required.
    """
    table = read_table(path)
    table.require(LEG_COLUMNS, "leg readings")
    units = _units_for(table, units, readings)
    return PoseMeasurements(_readings(table, units, readings), _poses(table, units, quaternion), ids_of(table),
                            sessions_of(table), conditions=conditions_of(table, model))


POINT_COLUMNS = ("pose_id", "target", "x", "y", "z")


def read_points(points_path, legs_path, units: Units, readings: str = "length", model=None) -> PointMeasurements:
    """Point-target measurements: the point file (``pose_id, target, x, y, z``) joined to the leg
    file (``id, l1 ... l6``, optional ``session`` and operating conditions, those ``model``'s
    terms need required). Every ``pose_id`` needs leg readings, every pose at least one target,
    and a target appears at most once per pose."""
    legs = read_table(legs_path)
    legs.require(("id",) + LEG_COLUMNS, "pose ids and leg readings")
    q = _readings(legs, _units_for(legs, units, readings), readings)
    ids = ids_of(legs)
    table = read_table(points_path)
    table.require(POINT_COLUMNS, "one measured target position per row")
    pu = _file_units(table, units, POINT_COLUMNS[2:], ())
    pts = table.numbers(POINT_COLUMNS[2:]) * pu.length_scale
    row_of = {name: i for i, name in enumerate(ids)}
    names, index, seen = [], {}, {}
    pose_index, target_index = [], []
    for pid, tgt, line in zip(table.strings("pose_id"), table.strings("target"), table.lines):
        pid, tgt = pid.strip(), tgt.strip()
        if not tgt:
            raise InputFileError(table.path, "column 'target' is empty", line=line)
        if pid not in row_of:
            raise InputFileError(table.path, f"pose_id {pid!r} has no leg readings in {legs.path}", line=line)
        if (pid, tgt) in seen:
            raise InputFileError(table.path, f"target {tgt!r} of pose {pid!r} appears twice (first on line "
                                 f"{seen[pid, tgt]})", line=line)
        seen[pid, tgt] = line
        if tgt not in index:
            index[tgt] = len(names)
            names.append(tgt)
        pose_index.append(row_of[pid])
        target_index.append(index[tgt])
    observed = set(pose_index)
    for i, line in enumerate(legs.lines):
        if i not in observed:
            raise InputFileError(legs.path, f"pose {ids[i]!r} has leg readings but no target in {table.path}", line=line)
    return PointMeasurements(q, ids, pose_index, target_index, pts, tuple(names), sessions_of(legs),
                             conditions_of(legs, model))


def read_target_positions(path, units: Units) -> dict:
    """Target positions in {D} from a file ``target, x, y, z``: ``{name: (3,) position, m}``."""
    table = read_table(path)
    table.require(("target",) + POINT_COLUMNS[2:], "one target position in {D} per row")
    xyz = table.numbers(POINT_COLUMNS[2:]) * _file_units(table, units, POINT_COLUMNS[2:], ()).length_scale
    out, first = {}, {}
    for name, p, line in zip(table.strings("target"), xyz, table.lines):
        name = name.strip()
        if not name:
            raise InputFileError(table.path, "column 'target' is empty", line=line)
        if name in out:
            raise InputFileError(table.path, f"target {name!r} appears twice (first on line {first[name]})", line=line)
        out[name], first[name] = p, line
    return out


def read_poses(path, units: Units) -> tuple[np.ndarray, tuple[str, ...]]:
    """Tool poses ``(N, 4, 4)`` and their ids."""
    ((T, ids, _),) = iter_poses(path, units, chunk_rows=None)
    return T, ids


def iter_poses(path, units: Units, chunk_rows: int | None = CHUNK_ROWS, progress=None, model=None):
    """:func:`read_poses` a chunk of the file at a time (bounded memory): yields ``(T (n, 4, 4), ids,
    conditions)``, the operating conditions as in :func:`conditions_of` (those ``model``'s terms need
    required); ids are checked across chunks. ``progress`` as in :func:`~hexcal.io.tables.iter_table`."""
    seen, start = set(), 0
    for table in iter_table(path, chunk_rows, progress):
        table.require(POSE_COLUMNS, "pose of {D} in {W}")
        T = _poses(table, _file_units(table, units, POSE_COLUMNS[:3], POSE_COLUMNS[3:]))
        ids = ids_of(table, seen, start)
        start += len(ids)
        yield T, ids, conditions_of(table, model)


def read_legs(path, units: Units, readings: str = "length") -> tuple[np.ndarray, tuple[str, ...]]:
    """Leg readings ``(N, 6)`` (SI for length readings) and their ids."""
    ((q, ids, _),) = iter_legs(path, units, readings, chunk_rows=None)
    return q, ids


def iter_legs(path, units: Units, readings: str = "length", chunk_rows: int | None = CHUNK_ROWS, progress=None,
              model=None):
    """:func:`read_legs` a chunk of the file at a time (bounded memory): yields ``(q (n, 6), ids,
    conditions)`` (as :func:`iter_poses`); ids are checked across chunks. ``progress`` as in
    :func:`~hexcal.io.tables.iter_table`."""
    seen, start = set(), 0
    for table in iter_table(path, chunk_rows, progress):
        table.require(LEG_COLUMNS, "leg readings")
        q = _readings(table, _units_for(table, units, readings), readings)
        ids = ids_of(table, seen, start)
        start += len(ids)
        yield q, ids, conditions_of(table, model)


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
    """Write a measurement file (ids, sessions when more than one, leg readings, measured poses and
    the operating conditions, those in their columns' default units: N, N*m, degC, deg) in file units."""
    multi = len(set(data.sessions)) > 1
    write_table(
        path,
        ("id",) + (("session",) if multi else ()) + LEG_COLUMNS + POSE_COLUMNS + tuple(data.conditions),
        [list(data.ids)] + ([list(data.sessions)] if multi else []) + _leg_columns(data.readings, units, readings)
        + _pose_columns(data.poses, units) + [v / _default_condition_unit(c) for c, v in data.conditions.items()],
        comments,
    )


def model_file_settings(raw: dict, path="model file") -> dict:
    """Measurement settings a model file may carry (its :attr:`ModelFile.raw` table):
    ``[units].quaternion`` (``"xyzw"`` or ``"wxyz"``) and ``[sessions].per_session`` (a list of
    ``"world_base"``, ``"offsets"``, ``"gains"``). Missing keys give None."""
    out = {"quaternion": None, "per_session": None}
    q = raw.get("units", {}).get("quaternion") if isinstance(raw.get("units"), dict) else None
    if q is not None:
        if q not in QUATERNION_ORDERS:
            raise InputFileError(path, f"expected 'xyzw' or 'wxyz', got {q!r}", key="[units].quaternion")
        out["quaternion"] = q
    sessions = raw.get("sessions", {})
    if isinstance(sessions, dict) and "per_session" in sessions:
        ps = sessions["per_session"]
        if not isinstance(ps, list) or any(k not in SESSION_KINDS for k in ps):
            raise InputFileError(path, f"expected a list of some of 'world_base', 'offsets', 'gains', got {ps!r}",
                                 key="[sessions].per_session")
        out["per_session"] = tuple(ps)
    return out
