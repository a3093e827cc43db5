"""Numbers as people read them: one unit per quantity chosen to fit its size and a fixed number
of significant digits. Shared by the terminal (:mod:`hexcal.cli.display`) and the report.

Lengths are shown in µm, mm or m and angles in mdeg or deg, whatever the files' units, so that
``3.148e-05 m`` reads ``31.48 µm``. Files keep their own units (see :mod:`hexcal.io.units`); this
is presentation only. Values in are SI (m, rad).
"""

from __future__ import annotations

import math

__all__ = ["SIGNIFICANT", "LENGTH_DISPLAY", "ANGLE_DISPLAY", "unit_for", "number", "quantity", "length", "angle", "condition"]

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


def condition(value_si, kind: str) -> str:
    """An operating condition of ``kind`` (:data:`hexcal.terms.CONDITION_COLUMNS`; SI, degC) with
    its unit: angles as :func:`angle`, ``21.50 degC``, ``1.250e+04 N``, ``350.0 N*m``."""
    if kind == "angle":
        return angle(value_si)
    return f"{number(value_si)} {dict(temperature='degC', force='N', moment='N*m')[kind]}"
