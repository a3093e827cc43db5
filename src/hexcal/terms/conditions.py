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
# FAR_SPANS times the range's width and more than the floor of its kind (SI; degC). 291 degC where
# 16..24 degC was measured is a temperature in kelvin, not an operating point.
FAR_SPANS = 10.0
FAR_FLOOR = {"temperature": 10.0, "angle": math.radians(10.0), "force": 1e4, "moment": 1e4}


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

    def excess(self, conditions) -> dict:
        """How far each row's condition lies outside its range, ``{column: (N,)}`` (SI, 0 inside;
        NaN stays NaN), for the columns of ``conditions`` ``{column: (N,)}`` that have a range."""
        out = {}
        for c, (low, high) in self.ranges.items():
            if c in (conditions or {}):
                v = np.asarray(conditions[c], dtype=float)
                out[c] = np.maximum(low - v, 0.0) + np.maximum(v - high, 0.0)
        return out

    def far(self, column: str) -> float:
        """The excess (SI) beyond which a value of ``column`` is refused: :data:`FAR_SPANS` widths of
        its range, at least :data:`FAR_FLOOR` of its kind."""
        low, high = self.ranges[column]
        return max(FAR_SPANS * (high - low), FAR_FLOOR[CONDITION_COLUMNS[column]])
