"""The registry of model terms: every term class by name, and the command-line spelling of a
term set (:func:`parse_terms`)."""

from __future__ import annotations

from .compliance import LegCompliance
from .nonlinearity import ReadingNonlinearity
from .pose_correction import PoseCorrection
from .thermal import ThermalGrowth

# Every term, in the order of their parameter blocks and model-file tables.
TERM_CLASSES = {cls.name: cls for cls in (ReadingNonlinearity, LegCompliance, ThermalGrowth, PoseCorrection)}
TERM_NAMES = tuple(TERM_CLASSES)


def parse_terms(text: str) -> dict:
    """Terms from a command-line spelling: ``"none"``, or comma-separated ``NAME[:ARG]``:
    ``nonlinearity[:K]`` (K the polynomial order, default 2), ``compliance``, ``thermal``,
    ``pose_correction:COLUMN[+COLUMN...][/ORDER]`` (default order 1). Returns
    ``{name: argument}`` (``{"nonlinearity": K, "compliance": None}``; empty for none)."""
    out = {}
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        name, _, arg = part.partition(":")
        if name == "none" and not arg:
            continue
        if name == "auto":
            raise ValueError(f"{text.strip()!r}: 'auto' stands alone (calibrate --terms auto chooses the terms by "
                             "cross-validation): name the terms")
        if name not in TERM_NAMES:
            raise ValueError(f"unknown term {name!r}; known: {', '.join(TERM_NAMES)}, none or auto")
        out[name] = TERM_CLASSES[name].parse_argument(arg)
    return out
