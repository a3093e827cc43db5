"""How every command shows numbers on the terminal: one unit per quantity chosen to fit its size,
a fixed number of significant digits, units in the table headers, and tables that never cut a
number.

Lengths are shown in µm, mm or m and angles in mdeg or deg, whatever the files' units: the unit of
a table column is chosen from the largest value in it, so that ``3.148e-05 m`` reads ``31.48 µm``.
The units and digits come from :mod:`hexcal.formatting`, which the report shares.
"""

from __future__ import annotations

from ..formatting import _SCALES, SIGNIFICANT, angle, length, number, quantity, unit_for  # noqa: F401
from .common import console


def table(title: str | None, columns, rows):
    """A rich table of ``rows`` (sequences of cells) under ``columns``: ``(header, kind)`` pairs.

    ``kind`` "length" or "angle": cells are SI values, shown in the column's unit (in the header);
    "number": dimensionless values, ``SIGNIFICANT`` digits; "text": strings, shown as they are.
    Headers and text may wrap; numbers never wrap and are never cut (see :func:`show`).
    """
    columns = list(columns)
    rows = [list(r) for r in rows]
    texts = []
    headers = []
    for k, (header, kind) in enumerate(columns):
        values = [r[k] for r in rows]
        if kind in _SCALES:
            name, scale = unit_for([v for v in values if v is not None], kind)
            header = f"{header} [{name}]"
            values = [number(None if v is None else v / scale) for v in values]
        elif kind == "number":
            values = [v if isinstance(v, str) else number(v) for v in values]
        else:
            values = [str(v) for v in values]
        headers.append(header)
        texts.append(values)
    return _table(title, headers, [kind == "text" for _, kind in columns], [list(r) for r in zip(*texts)])


def quantity_table(title: str | None, names, rows):
    """A table with one quantity per row: ``rows`` are ``(label, kind, values)``, one value per
    column ``names`` (strings are shown as they are); the row's unit goes into its label
    (``RMS position [µm]``), chosen from its values as in :func:`table`. For a few cases (before /
    after, planned / random) of many quantities."""
    headers, cells = [""] + list(names), []
    for label, kind, values in rows:
        if kind in _SCALES:
            name, scale = unit_for([v for v in values if v is not None and not isinstance(v, str)], kind)
            label = f"{label} [{name}]"
            values = [v if v is None or isinstance(v, str) else v / scale for v in values]
        cells.append([label] + [v if isinstance(v, str) else number(v) for v in values])
    return _table(title, headers, [True] + [False] * len(names), cells)


def _table(title, headers, is_text, cells):
    from rich import box
    from rich.table import Table
    from rich.text import Text

    t = Table(title=None if title is None else Text(title), box=box.SIMPLE_HEAD, title_justify="left")
    for k, (header, text) in enumerate(zip(headers, is_text)):
        # a text column is at least as wide as its longest word, so that names are never cut
        widest = max((len(w) for row in cells for w in row[k].split()), default=0) if text else None
        t.add_column(Text(header), justify="left" if text else "right", min_width=widest)
    for row in cells:
        t.add_row(*(Text(c) if text else Text(c, no_wrap=True) for c, text in zip(row, is_text)))
    return t


def show(renderable, target=None) -> None:
    """Print a table (or any renderable) on ``target`` (default stdout): at the terminal's width
    when it fits, else at the narrowest width that keeps every number whole."""
    target = target or console
    needed = target.measure(renderable).minimum
    target.print(renderable, width=max(target.width, needed) if needed > target.width else None)
