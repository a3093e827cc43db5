"""CSV tables with a header row, ``#`` comments, columns in any order and extra columns ignored.

:func:`read_table` returns the columns a caller asks for, as validated float arrays (or strings),
with every problem reported as ``FILE:LINE: column 'x': problem``. :func:`write_table` writes
atomically. Long files (a trajectory of a million rows) are read and written in chunks, in bounded
memory: :func:`iter_table` yields the rows a chunk at a time (one parser: :func:`read_table` is its
single chunk), and :class:`TableWriter` appends chunks to a file that appears, complete, only at
the end. The pose and leg columns of hexcal's files are::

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
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputFileError
from .atomic import atomic_write, cannot_write

__all__ = ["Table", "read_table", "iter_table", "write_table", "TableWriter", "CHUNK_ROWS", "LEG_COLUMNS",
           "POSE_COLUMNS", "QUATERNION_COLUMNS", "MATRIX_COLUMNS"]

LEG_COLUMNS = tuple(f"l{i}" for i in range(1, 7))
POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")
MATRIX_COLUMNS = tuple(f"r{i}{j}" for i in range(1, 4) for j in range(1, 4))
_UNIT = re.compile(r"^(.*?)\s*\[\s*([^\]]*?)\s*\]$")
CHUNK_ROWS = 50_000  # data rows per chunk of a long file: ~50 MB of cell strings


@dataclass(frozen=True)
class Table:
    """Rows of a CSV file (or of one chunk of it): header names, the cell strings, each row's line
    number in the file and the header's."""

    path: str
    header: tuple
    rows: list
    lines: list
    units: dict = field(default_factory=dict)
    header_row: int = 1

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
        return self.header_row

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
    (table,) = iter_table(path, chunk_rows=None)
    return table


def iter_table(path, chunk_rows: int | None = CHUNK_ROWS, progress: Callable[[int, int], None] | None = None
               ) -> Iterator[Table]:
    """Read a CSV file as :class:`Table` chunks of at most ``chunk_rows`` data rows (all of them for
    None), in file order, with the file's line numbers: memory is bounded by the chunk, not the file.

    The checks and messages are those of :func:`read_table`; an empty file, or one without data
    rows, fails before the first chunk. ``progress(bytes_read, file_size)`` is called before each
    chunk is yielded.
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "is a directory, not a file") from None
    with f, io.TextIOWrapper(f, encoding="utf-8-sig", newline=None) as text:
        size = os.fstat(f.fileno()).st_size
        header, units, header_row, rows, lines, chunks = None, {}, 1, [], [], 0
        for line_no, raw_line in enumerate(_text_lines(text, path), start=1):
            stripped = raw_line.strip()
            if not stripped or stripped.startswith("#"):
                continue
            # csv splits a line without quotes exactly as str.split does, much faster
            cells = next(csv.reader([raw_line])) if '"' in raw_line else raw_line.rstrip("\n").split(",")
            if header is None:
                (header, units), header_row = _header(cells, path, line_no), line_no
                continue
            if len(cells) != len(header):
                raise InputFileError(path, f"expected {len(header)} values as in the header, got {len(cells)}",
                                     line=line_no)
            rows.append(cells)
            lines.append(line_no)
            if chunk_rows is not None and len(rows) == chunk_rows:
                if progress is not None:
                    progress(f.tell(), size)
                yield Table(str(path), header, rows, lines, units, header_row)
                rows, lines, chunks = [], [], chunks + 1
        if header is None:
            raise InputFileError(path, "empty file: a header row and at least one data row are required")
        if not rows and not chunks:
            raise InputFileError(path, "no data rows after the header")
        if rows:
            if progress is not None:
                progress(size, size)
            yield Table(str(path), header, rows, lines, units, header_row)


def _text_lines(text, path) -> Iterator[str]:
    """The lines of an open text file (universal newlines); undecodable bytes are an input error."""
    try:
        yield from text
    except UnicodeDecodeError:
        raise InputFileError(path, "not a UTF-8 text file") from None


def _header(cells, path, line_no) -> tuple[tuple, dict]:
    """Column names and units (``x [mm]``) of the header row."""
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
        raise InputFileError(path, "the first row holds numbers: a header row naming the columns is required",
                             line=line_no)
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise InputFileError(path, f"column {dup[0]!r} appears twice in the header", line=line_no)
    return header, units


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_table(path, header, columns, comments=()) -> None:
    """Write columns (each a sequence of strings or numbers, same length) as CSV, atomically.

    Floats are written with ``repr`` precision so that files round-trip exactly. A masked array
    (:class:`numpy.ma.MaskedArray`) column leaves its masked cells empty.
    """
    with TableWriter(path, header) as w:
        w.write(columns)
        w.close(comments)


class TableWriter:
    """A CSV file written chunk by chunk that appears complete, or not at all.

    :meth:`write` formats the chunk's columns (as :func:`write_table`, a whole column at a time) and
    appends the rows to an anonymous temporary file, which the system removes however the run
    ends. :meth:`close` writes the ``#`` comments (totals of a long run are known only at its end),
    the header and the rows to a temporary file beside ``path`` and renames it into place
    (:func:`~hexcal.io.atomic.atomic_write`). Leaving the ``with`` block without :meth:`close`, by
    an error or Ctrl-C, writes nothing.
    """

    def __init__(self, path, header):
        self.path = Path(path)
        self.header = tuple(header)
        folder = self.path.parent
        while not folder.is_dir() and folder != folder.parent:  # the output folder is made only by close()
            folder = folder.parent
        try:
            self._body = tempfile.TemporaryFile("w+b", dir=folder)
        except OSError as exc:
            raise cannot_write(self.path, exc) from None

    def __enter__(self) -> TableWriter:
        return self

    def __exit__(self, *exc) -> None:
        self._body.close()

    def write(self, columns) -> None:
        """Append rows: ``columns`` holds one sequence per header column, all of the same length."""
        cells = [_cells(col) for col in columns]
        n = len(cells[0]) if cells else 0
        if any(len(c) != n for c in cells):
            raise ValueError(f"columns of different lengths: {[len(c) for c in cells]}")
        if len(cells) == 1:  # a row of one empty cell is written "" (an empty line would be skipped)
            cells = [[c or '""' for c in cells[0]]]
        if n:
            self._body.write(("\n".join(map(",".join, zip(*cells))) + "\n").encode("utf-8"))

    def close(self, comments=()) -> None:
        """Write the file: comments, header, then every row written so far."""
        head = io.StringIO()
        for c in comments:
            head.write(f"# {c}\n")
        csv.writer(head, lineterminator="\n").writerow(self.header)
        self._body.seek(0)
        with atomic_write(self.path, "wb") as f:
            f.write(head.getvalue().encode("utf-8"))
            shutil.copyfileobj(self._body, f, 1 << 20)
        self._body.close()


def _cells(col) -> list[str]:
    """The CSV cells of one column: numeric arrays are formatted a column at a time (``repr`` of a
    Python float is the shortest string that reads back to the same double), anything else cell by
    cell, with csv quoting where a cell needs it."""
    if isinstance(col, np.ma.MaskedArray):
        cells = _cells(col.data)
        for i in np.flatnonzero(np.ma.getmaskarray(col)):
            cells[i] = ""
        return cells
    if isinstance(col, np.ndarray) and col.ndim == 1:
        if col.dtype == bool:
            return np.where(col, "true", "false").tolist()
        if col.dtype.kind == "f":
            return list(map(repr, col.astype(float, copy=False).tolist()))
        if col.dtype.kind in "iu":
            return list(map(str, col.tolist()))
    cells = list(col) if all(type(v) is str for v in col) else list(map(_fmt, col))
    if any(ch in "".join(cells) for ch in ',"\r\n'):
        cells = [_quoted(c) if any(ch in c for ch in ',"\r\n') else c for c in cells]
    return cells


def _quoted(cell: str) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([cell])
    return buf.getvalue()[:-1]


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    return str(v)
