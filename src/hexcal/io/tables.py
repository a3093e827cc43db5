"""CSV tables with a header row, ``#`` comments, columns in any order and extra columns ignored.

:func:`read_table` returns the columns a caller asks for, as validated float arrays (or strings),
with every problem reported as ``FILE:LINE: column 'x': problem``. :func:`write_table` writes
atomically. The pose and leg columns of hexcal's files are::

    id                  optional pose name
    l1 ... l6           leg readings (commanded joint-to-joint lengths, or encoder units)
    x y z rx ry rz      pose of {D} in {W}, in the model's units and Euler sequence
    qx qy qz qw         or a unit quaternion (order declared, see :mod:`hexcal.io.measurement_file`)
    r11 r12 ... r33     or a rotation matrix, row by row
    session             optional session label (day, tracker placement, homing)

A header cell may carry its unit in brackets, ``x [mm]`` or ``rx[deg]``; the column is then
named ``x`` and :attr:`Table.units` records the unit.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputFileError
from .atomic import atomic_write

__all__ = ["Table", "read_table", "write_table", "LEG_COLUMNS", "POSE_COLUMNS", "QUATERNION_COLUMNS", "MATRIX_COLUMNS"]

LEG_COLUMNS = tuple(f"l{i}" for i in range(1, 7))
POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")
MATRIX_COLUMNS = tuple(f"r{i}{j}" for i in range(1, 4) for j in range(1, 4))
_UNIT = re.compile(r"^(.*?)\s*\[\s*([^\]]*?)\s*\]$")


@dataclass(frozen=True)
class Table:
    """Rows of a CSV file: header names, the cell strings and each row's line number."""

    path: str
    header: tuple
    rows: list
    lines: list
    units: dict = field(default_factory=dict)

    def has(self, *names) -> bool:
        return all(n in self.header for n in names)

    def require(self, names, what: str) -> None:
        missing = [n for n in names if n not in self.header]
        if missing:
            raise InputFileError(
                self.path, f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} ({what}); "
                f"the header has: {', '.join(self.header)}", line=self.header_line,
            )

    @property
    def header_line(self) -> int:
        return self.lines[0] - 1 if self.lines else 1

    def strings(self, name: str) -> list[str]:
        k = self.header.index(name)
        return [r[k] for r in self.rows]

    def numbers(self, names) -> np.ndarray:
        """Columns ``names`` as a float array ``(n_rows, len(names))``; non-numbers and non-finite
        values are errors naming the line and column."""
        idx = [self.header.index(n) for n in names]
        out = np.empty((len(self.rows), len(idx)))
        for r, (row, line) in enumerate(zip(self.rows, self.lines)):
            for c, k in enumerate(idx):
                cell = row[k].strip()
                try:
                    v = float(cell)
                except ValueError:
                    raise InputFileError(
                        self.path, f"column '{names[c]}': {cell!r} is not a number" if cell else f"column '{names[c]}' is empty",
                        line=line,
                    ) from None
                if not math.isfinite(v):
                    raise InputFileError(self.path, f"column '{names[c]}': {cell!r} is not a finite number", line=line)
                out[r, c] = v
        return out


def read_table(path) -> Table:
    """Read a CSV file with a header row. Blank lines and lines starting with ``#`` are skipped."""
    path = Path(path)
    try:
        with open(path, "r", encoding="utf-8-sig", newline="") as f:
            text = f.read()
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "is a directory, not a file") from None
    except UnicodeDecodeError:
        raise InputFileError(path, "not a UTF-8 text file") from None
    header, rows, lines = None, [], []
    for line_no, raw_line in enumerate(io.StringIO(text, newline=None), start=1):
        stripped = raw_line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        cells = next(csv.reader([raw_line]))
        if header is None:
            header, units = [], {}
            for c in cells:
                c = c.strip()
                match = _UNIT.match(c)
                if match:
                    c = match.group(1).strip()
                    units[c] = match.group(2)
                header.append(c)
            header = tuple(header)
            if any(not c for c in header):
                raise InputFileError(path, "empty column name in the header row", line=line_no)
            if all(_is_number(c) for c in header):
                raise InputFileError(path, "the first row holds numbers: a header row naming the columns is required", line=line_no)
            dup = sorted({c for c in header if header.count(c) > 1})
            if dup:
                raise InputFileError(path, f"column {dup[0]!r} appears twice in the header", line=line_no)
            continue
        if len(cells) != len(header):
            raise InputFileError(path, f"expected {len(header)} values as in the header, got {len(cells)}", line=line_no)
        rows.append(cells)
        lines.append(line_no)
    if header is None:
        raise InputFileError(path, "empty file: a header row and at least one data row are required")
    if not rows:
        raise InputFileError(path, "no data rows after the header")
    return Table(str(path), header, rows, lines, units)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_table(path, header, columns, comments=()) -> None:
    """Write columns (each a sequence of strings or numbers, same length) as CSV, atomically.

    Floats are written with ``repr`` precision so that files round-trip exactly.
    """
    n = len(columns[0]) if columns else 0
    with atomic_write(path, "w", encoding="utf-8", newline="") as f:
        for c in comments:
            f.write(f"# {c}\n")
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for i in range(n):
            w.writerow([_fmt(col[i]) for col in columns])


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    return str(v)
