"""How every command shows numbers on the terminal: one unit per quantity chosen to fit its size,
a fixed number of significant digits, units in the table headers, and tables that never cut a
number.

Lengths are shown in µm, mm or m and angles in mdeg or deg, whatever the files' units: the unit of
a table column is chosen from the largest value in it, so that ``3.148e-05 m`` reads ``31.48 µm``.
Files keep their own units (see :mod:`hexcal.io.units`); this is presentation only.
"""

from __future__ import annotations

import math

from .common import console

SIGNIFICANT = 4  # significant digits of every number shown
LENGTH_DISPLAY = (("µm", 1e-6), ("mm", 1e-3), ("m", 1.0))  # (name, metres per unit), smallest first
ANGLE_DISPLAY = (("mdeg", math.pi / 180e3), ("deg", math.pi / 180.0))  # (name, radians per unit)
_SCALES = {"length": LENGTH_DISPLAY, "angle": ANGLE_DISPLAY}


def unit_for(values_si, kind: str) -> tuple[str, float]:
    """The display unit ``(name, SI per unit)`` for a column of ``kind`` ("length" or "angle")
    values in SI: the largest unit in which the smallest non-zero magnitude is at least 1 (a fit's
    residuals read ``34.17 µm`` beside the ``149100 µm`` before it), or a larger one if the largest
    magnitude would need more than 6 digits."""
    scales = _SCALES[kind]
    finite = [abs(float(v)) for v in values_si if v is not None and math.isfinite(float(v)) and v != 0]
    if not finite:
        return scales[0] if kind == "angle" else scales[1]
    low, high = min(finite), max(finite)
    k = max([i for i, (_, scale) in enumerate(scales) if low >= scale], default=0)
    while k + 1 < len(scales) and high / scales[k][1] >= 1e6:
        k += 1
    return scales[k]


def number(value, digits: int = SIGNIFICANT) -> str:
    """``value`` with ``digits`` significant digits, in positional notation where that stays short
    (``31.48``, ``0.008612``, ``12345``), else as ``8.559e-09``; ``-`` for NaN or None."""
    if value is None or not math.isfinite(float(value)):
        return "-"
    v = float(value)
    if v == 0:
        return "0"
    exponent = math.floor(math.log10(abs(v)))
    if exponent < -4:
        return f"{v:.{digits - 1}e}"
    decimals = max(digits - 1 - exponent, 0)
    text = f"{v:.{decimals}f}"
    if float(text) != 0 and math.floor(math.log10(abs(float(text)))) > exponent:  # rounded up to the next decade
        text = f"{v:.{max(decimals - 1, 0)}f}"
    return text


def quantity(value_si, kind: str) -> str:
    """One value with its unit, e.g. ``quantity(3.148e-05, "length")`` -> ``"31.48 µm"``."""
    name, scale = unit_for([value_si], kind)
    return f"{number(value_si / scale if value_si is not None else None)} {name}"


def length(value_si) -> str:
    """A length in metres, shown in µm, mm or m."""
    return quantity(value_si, "length")


def angle(value_si) -> str:
    """An angle in radians, shown in mdeg or deg."""
    return quantity(value_si, "angle")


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
