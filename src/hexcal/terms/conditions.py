"""The operating-condition columns of measurement and target files, their kinds, and the ranges a
calibration measured them over.

Every column some term reads, by kind (``"force"``, ``"moment"``, ``"temperature"``, ``"angle"``):
SI inside, the file boundary converts (:mod:`hexcal.io.units`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .compliance import FORCE_COLUMNS, LOAD_COLUMNS
from .thermal import TEMPERATURE_COLUMNS

# Operating-condition columns of measurement and target files, and their kinds (SI inside; the file
# boundary converts): every column some term reads.
CONDITION_COLUMNS = {**{c: "force" for c in LOAD_COLUMNS[:3]}, **{c: "moment" for c in LOAD_COLUMNS[3:]},
                     **{c: "force" for c in FORCE_COLUMNS}, **{c: "temperature" for c in TEMPERATURE_COLUMNS},
                     "elevation": "angle", "azimuth": "angle"}

# An angle column beyond two turns either way (rad) is in another unit (degrees labelled rad), not a
# pointing: a cable-wrapped azimuth stays within about one and a half
ANGLE_LIMIT = 4 * math.pi

# A condition this far outside its measured range is refused rather than extrapolated: by more than
# FAR_SPANS times the range's width, within the floor and the cap of its kind (SI; degC). 291 degC
# or 68 degC where 16..24 degC was measured is a temperature in kelvin or degF, not an operating point.
FAR_SPANS = 10.0
FAR_FLOOR = {"temperature": 10.0, "angle": math.radians(10.0), "force": 1e4, "moment": 1e4}
FAR_CAP = {"temperature": 30.0, "angle": math.radians(45.0), "force": 1e5, "moment": 1e5}
PER_LEG_TEMPERATURES = TEMPERATURE_COLUMNS[1:]


@dataclass(frozen=True)
class ConditionRanges:
    """The range ``(low, high)`` (SI; degC) of each operating condition a model's terms read, over
    the poses a calibration measured. Outside it a compensation extrapolates the terms; far outside
    (:meth:`far`) the value is more likely a unit or column mix-up than an operating point.

    Attributes
    ----------
    ranges : dict
        ``{column: (low, high)}``, in the order of :data:`CONDITION_COLUMNS`.
    """

    ranges: dict

    @classmethod
    def spanned(cls, model, conditions) -> ConditionRanges:
        """The ranges of the condition columns ``{column: (N,)}`` (SI) that ``model``'s terms read."""
        read = {c for term in model.terms for c in term.columns}
        given = conditions or {}
        return cls({c: (float(np.min(given[c])), float(np.max(given[c])))
                    for c in CONDITION_COLUMNS if c in read and c in given and len(given[c])})

    def range_of(self, column: str) -> tuple | None:
        """The measured range ``(low, high)`` a value of ``column`` is checked against, or None: its
        own, else for a leg's temperature ``t_i`` the one ``temperature`` of a calibration that gave
        one for all legs, and for ``temperature`` the span of the legs' ``t1 ... t6``."""
        if column in self.ranges:
            return self.ranges[column]
        if column in PER_LEG_TEMPERATURES and "temperature" in self.ranges:
            return self.ranges["temperature"]
        legs = [self.ranges[c] for c in PER_LEG_TEMPERATURES if c in self.ranges]
        if column == "temperature" and legs:
            return min(r[0] for r in legs), max(r[1] for r in legs)
        return None

    def excess(self, conditions) -> dict:
        """How far each row's condition lies outside its range (:meth:`range_of`), ``{column: (N,)}``
        (SI, 0 inside; NaN stays NaN), for the columns of ``conditions`` ``{column: (N,)}`` with one."""
        out = {}
        for c in CONDITION_COLUMNS:
            if c in (conditions or {}) and (r := self.range_of(c)) is not None:
                v = np.asarray(conditions[c], dtype=float)
                out[c] = np.maximum(r[0] - v, 0.0) + np.maximum(v - r[1], 0.0)
        return out

    def far(self, column: str) -> float:
        """The excess (SI) beyond which a value of ``column`` is refused: :data:`FAR_SPANS` widths of
        its range (:meth:`range_of`), within :data:`FAR_FLOOR` and :data:`FAR_CAP` of its kind."""
        low, high = self.range_of(column)
        kind = CONDITION_COLUMNS[column]
        return min(max(FAR_SPANS * (high - low), FAR_FLOOR[kind]), FAR_CAP[kind])
