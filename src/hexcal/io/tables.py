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

Two parsers, one result. Files of :data:`FAST_BYTES` and more are split into chunks of whole lines
and each chunk is parsed by polars' CSV reader (Rust, multi-threaded) and converted to numbers by
its casts. A chunk that is not plain rows of as many cells as the header (a comment or blank line,
a quoted cell, a short row) is parsed by the exact reader, line by line, and a column with a cell
that is not a finite number is converted cell by cell, which gives the line-numbered message of
every problem: both paths accept the same files, give the same numbers and report the same
errors. The writer formats with polars too: each float as the shortest text that reads back to
the same double (``0.1``, ``1.0``; ``1e-05`` is written ``0.00001``), cells quoted only where needed.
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

__all__ = ["Table", "read_table", "iter_table", "prefetched", "write_table", "TableWriter", "CHUNK_ROWS", "FAST_BYTES",
           "LEG_COLUMNS", "POSE_COLUMNS", "QUATERNION_COLUMNS", "MATRIX_COLUMNS"]

LEG_COLUMNS = tuple(f"l{i}" for i in range(1, 7))
POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")
MATRIX_COLUMNS = tuple(f"r{i}{j}" for i in range(1, 4) for j in range(1, 4))
_UNIT = re.compile(r"^(.*?)\s*\[\s*([^\]]*?)\s*\]$")
CHUNK_ROWS = 20_000  # data rows per chunk of a long file: bounds the memory of a million-row run
FAST_BYTES = 1 << 20  # files from this size on are parsed by Arrow (smaller ones start faster without it)
_READ_BYTES = 1 << 20  # bytes read from the file at a time


@dataclass(frozen=True)
class Table:
    """Rows of a CSV file (or of one chunk of it): header names, the cell strings, each row's line
    number in the file and the header's. The cells are ``rows`` (lists of strings, from the exact
    reader) or ``columns`` (polars string Series by name, from the fast one)."""

    path: str
    header: tuple
    rows: list | None
    lines: list | range
    units: dict = field(default_factory=dict)
    header_row: int = 1
    columns: dict | None = None

    def __len__(self) -> int:
        return len(self.lines)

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
        if self.columns is not None:
            return self.columns[name].to_list()
        k = self.header.index(name)
        return [r[k] for r in self.rows]

    def numbers_or_problems(self, names) -> tuple[np.ndarray, list[str]]:
        """Columns ``names`` as floats ``(n_rows, len(names))``, NaN where a cell is not a number
        (``inf`` stays), and per row the first problem of a cell that is not a finite number
        (``""`` when none), for callers that report bad rows and go on: ``"column x is empty"`` or
        ``"column x: 'abc' is not a finite number"``."""
        try:
            return self.numbers(names), [""] * len(self)
        except InputFileError:  # some cells are bad: find them all, row by row
            pass
        values = np.full((len(self), len(names)), np.nan)
        problems = [""] * len(self)
        for c, name in enumerate(names):
            cells = self.strings(name)
            try:
                values[:, c] = np.array(cells, dtype=float)
            except ValueError:
                for r, cell in enumerate(cells):
                    try:
                        values[r, c] = float(cell)
                    except ValueError:
                        values[r, c] = np.nan
            for r in np.flatnonzero(~np.isfinite(values[:, c])):
                cell = cells[r].strip()
                problems[r] = problems[r] or (f"column {name} is empty" if not cell else
                                              f"column {name}: {cell!r} is not a finite number")
        return values, problems

    def numbers(self, names) -> np.ndarray:
        """Columns ``names`` as a float array ``(n_rows, len(names))``; non-numbers and non-finite
        values are errors naming the line and column."""
        out = np.empty((len(self), len(names)))
        for c, name in enumerate(names):
            values = self._fast_numbers(name) if self.columns is not None else None
            out[:, c] = values if values is not None else self._exact_numbers(name)
        return out

    def _fast_numbers(self, name: str) -> np.ndarray | None:
        """Column ``name`` by polars' cast, or None when a cell needs the exact check."""
        import polars as pl

        try:
            values = self.columns[name].cast(pl.Float64, strict=True).to_numpy()
        except pl.exceptions.PolarsError:
            return None
        return values if np.isfinite(values).all() else None

    def _exact_numbers(self, name: str) -> np.ndarray:
        cells = self.strings(name)
        out = np.empty(len(cells))
        for r, (cell, line) in enumerate(zip(cells, self.lines)):
            cell = cell.strip()
            try:
                v = float(cell)
            except ValueError:
                raise InputFileError(
                    self.path, f"column '{name}': {cell!r} is not a number" if cell else f"column '{name}' is empty",
                    line=line,
                ) from None
            if not math.isfinite(v):
                raise InputFileError(self.path, f"column '{name}': {cell!r} is not a finite number", line=line)
            out[r] = v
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
    with f:
        size = os.fstat(f.fileno()).st_size
        header, units, header_row = _binary_header(f, path) if size >= FAST_BYTES else (None, {}, 0)
        if header is None:  # a small file, or a header the fast path leaves to the exact reader
            f.seek(0)
            yield from _exact_table(f, path, size, chunk_rows, progress)
            return
        chunks = 0
        for block, first_line, n_lines in _blocks(f, header_row + 1, chunk_rows):
            table = _fast_chunk(block, n_lines, path, header, units, header_row, first_line)
            tables = [table] if table is not None else _exact_chunk(block, path, header, units, header_row, first_line)
            for t in tables:
                if len(t):
                    chunks += 1
                    if progress is not None:
                        progress(f.tell(), size)
                    yield t
        if not chunks:
            raise InputFileError(path, "no data rows after the header")


def prefetched(items: Iterator) -> Iterator:
    """The items of ``items`` in order, the next one made on a helper thread while the caller works
    on the current one: a long file's next chunk is read and parsed beside the computation on this
    one (polars and numpy release the GIL). An error of ``items`` is raised where its item would
    have come; leaving early waits for the one item under way."""
    from concurrent.futures import ThreadPoolExecutor

    end = object()
    with ThreadPoolExecutor(1) as pool:
        ahead = pool.submit(next, items, end)
        while (item := ahead.result()) is not end:
            ahead = pool.submit(next, items, end)
            yield item


def _exact_table(f, path, size, chunk_rows, progress) -> Iterator[Table]:
    """:func:`iter_table` by the exact reader, line by line, from the start of the open file ``f``."""
    with io.TextIOWrapper(f, encoding="utf-8-sig", newline=None) as text:
        header, units, header_row, rows, lines, chunks = None, {}, 1, [], [], 0
        for line_no, raw_line in enumerate(_text_lines(text, path), start=1):
            stripped = raw_line.strip()
            if not stripped or stripped.startswith("#"):
                continue
            cells = _split(raw_line)
            if header is None:
                (header, units), header_row = _header(cells, path, line_no), line_no
                continue
            if len(cells) != len(header):
                # decimal commas split most numbers in two: half as many values again, or more
                commas = 2 * len(cells) >= 3 * len(header) and all(_is_number(c) for c in cells if c.strip())
                hint = "; decimal commas? hexcal reads '.' as the decimal mark and ',' between values" if commas else ""
                raise InputFileError(path, f"expected {len(header)} values as in the header, got {len(cells)}{hint}",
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


def _split(raw_line: str) -> list[str]:
    # csv splits a line without quotes exactly as str.split does, much faster
    return next(csv.reader([raw_line])) if '"' in raw_line else raw_line.rstrip("\n").split(",")


def _binary_header(f, path) -> tuple:
    """The header of a file opened in binary, read as the exact reader reads it, leaving ``f`` at
    the first data line: ``(header, units, header_row)``; ``header`` is None when the lines up to
    the header are not plain UTF-8 lines ended by ``\n`` (the exact reader then reads the file)."""
    for line_no, raw in enumerate(iter(f.readline, b""), start=1):
        if line_no == 1 and raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        body = raw[:-2] if raw.endswith(b"\r\n") else raw.rstrip(b"\n")
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            return None, {}, 0
        if "\r" in text or not raw.endswith(b"\n"):
            return None, {}, 0
        stripped = text.strip()
        if not stripped or stripped.startswith("#"):
            continue
        header, units = _header(_split(text), path, line_no)
        return header, units, line_no
    return None, {}, 0


def _blocks(f, first_line: int, chunk_rows: int | None) -> Iterator[tuple[bytes, int, int]]:
    """The rest of the open binary file ``f`` as ``(block, line number of its first line, lines in
    it)``, each block ``chunk_rows`` whole lines (``\n``-ended but perhaps the last)."""
    buf, ends, line = bytearray(), np.empty(0, dtype=np.int64), first_line
    while True:
        data = f.read(_READ_BYTES if chunk_rows is not None else -1)
        ends = np.concatenate([ends, np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10) + len(buf)])
        buf += data
        start, taken = 0, 0
        while chunk_rows is not None and len(ends) - taken >= chunk_rows:
            end = int(ends[taken + chunk_rows - 1]) + 1
            yield bytes(buf[start:end]), line, chunk_rows
            start, taken, line = end, taken + chunk_rows, line + chunk_rows
        del buf[:start]
        ends = ends[taken:] - start
        if not data:
            if buf:
                yield bytes(buf), line, len(ends) + (not buf.endswith(b"\n"))
            return


def _fast_chunk(block: bytes, n_lines: int, path, header, units, header_row, first_line) -> Table | None:
    """One block of data lines parsed by polars, or None when the exact reader must parse it: any
    line other than a plain row of as many cells as the header (no quotes, comments, blank lines;
    ``\r`` only in ``\r\n``)."""
    import polars as pl

    if (b'"' in block or b"#" in block or block.count(b",") != n_lines * (len(header) - 1)
            or b"\r" in block and block.count(b"\r") != block.count(b"\r\n")):
        return None
    try:
        parsed = pl.read_csv(block, has_header=False, new_columns=list(header), infer_schema=False,
                             empty_string_is_null=False, truncate_ragged_lines=False, raise_if_empty=False)
    except pl.exceptions.PolarsError:
        return None
    if parsed.height != n_lines or parsed.width != len(header):
        return None
    columns = {c: parsed.get_column(c) for c in header}
    return Table(str(path), header, None, range(first_line, first_line + n_lines), units, header_row, columns)


def _exact_chunk(block: bytes, path, header, units, header_row, first_line) -> list[Table]:
    """One block of data lines parsed line by line, with the exact reader's checks and messages."""
    try:
        text = block.decode("utf-8")
    except UnicodeDecodeError:
        raise InputFileError(path, "not a UTF-8 text file") from None
    rows, lines = [], []
    for line_no, raw_line in enumerate(io.StringIO(text, newline=None), start=first_line):
        stripped = raw_line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        cells = _split(raw_line)
        if len(cells) != len(header):
            raise InputFileError(path, f"expected {len(header)} values as in the header, got {len(cells)}", line=line_no)
        rows.append(cells)
        lines.append(line_no)
    return [Table(str(path), header, rows, lines, units, header_row)]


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
    other = next((sep for sep in (";", "\t", "|") if len(header) == 1 and len(header[0].split(sep)) > 2), None)
    if other is not None:
        name = {";": "';'", "\t": "tab", "|": "'|'"}[other]
        raise InputFileError(path, f"the header is one column holding {name} between names: the file looks "
                             f"{name}-separated (spreadsheet exports with {name} often use decimal commas too); "
                             "hexcal reads comma-separated files with '.' as the decimal mark: export it so",
                             line=line_no)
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
        frame = _frame(columns)
        if frame is not None:
            if frame.height:
                frame.write_csv(self._body, include_header=False, line_terminator="\n", quote_style="necessary")
            return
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


def _frame(columns):
    """The columns as a polars DataFrame, for polars' writer; None for what the cell-by-cell
    formatter writes (a single column, whose empty cell must be quoted, or mixed-type cells)."""
    if len(columns) < 2 or len({len(c) for c in columns}) != 1:
        return None
    import polars as pl

    series = []
    for k, col in enumerate(columns):
        if isinstance(col, np.ma.MaskedArray):
            s = pl.Series(f"c{k}", np.ma.getdata(col), nan_to_null=False)
            masked = np.flatnonzero(np.ma.getmaskarray(col))
            s = s.scatter(masked, None) if masked.size else s
        elif isinstance(col, np.ndarray) and col.ndim == 1 and col.dtype.kind in "fiub":
            s = pl.Series(f"c{k}", col, nan_to_null=False)
        else:
            values = list(col)
            kinds = {type(v) for v in values}
            if kinds <= {str}:
                s = pl.Series(f"c{k}", values, dtype=pl.String)
            elif kinds <= {float, int, np.float64} and not kinds <= {int}:
                s = pl.Series(f"c{k}", np.asarray(values, dtype=float), nan_to_null=False)
            elif kinds <= {bool, np.bool_}:
                s = pl.Series(f"c{k}", np.asarray(values, dtype=bool))
            elif kinds <= {int}:
                s = pl.Series(f"c{k}", values, dtype=pl.Int64)
            else:
                return None
        series.append(s)
    return pl.DataFrame(series)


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
