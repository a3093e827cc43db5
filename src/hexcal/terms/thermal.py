"""Thermal growth of the legs: each leg's length grows with its temperature.

:data:`TEMPERATURE_COLUMNS` are the operating-condition columns it reads (one temperature for the
machine, or one per leg). Everything SI (temperatures in degC); arrays batch-first ``(N, 6)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import Term, TermContext, TermCurve

TEMPERATURE_COLUMNS = ("temperature",) + tuple(f"t{i}" for i in range(1, 7))  # degC: per pose, or per leg


@dataclass(frozen=True, eq=False)
class ThermalGrowth(Term):
    """Thermal growth of the legs: each leg's length grows with its temperature,
    ``delta_i = alpha_i L_i (T_i - T_ref)``, ``L_i`` the physical length.

    The temperature is a per-pose operating condition: column ``temperature`` (one for the whole
    machine), or ``t1 ... t6`` (one per leg, taking precedence), degC.

    Attributes
    ----------
    coefficients : ndarray, shape (6, 1)
        ``alpha_i``, 1/K (the leg's effective expansion coefficient: a steel leg about 12e-6).
    reference : float
        ``T_ref``, degC: the temperature at which the leg model holds without the term.
    """

    coefficients: np.ndarray
    reference: float = 20.0

    name = "thermal"
    title = "thermal growth"
    suffixes = ("alpha",)
    unit = "expansion"
    columns = TEMPERATURE_COLUMNS
    length_dependent = True
    aliases = {
        "offset": "the temperature hardly changed over the poses, so the growth followed the length alone, the "
                  "same as an offset and a gain: calibrate over a thermal cycle",
        "gain": "the temperature hardly changed over the poses, so the growth was proportional to the length, the "
                "same as a gain error: calibrate over a thermal cycle",
    }
    json_convention = (
        "null, or the thermal growth delta_i = coefficients[i][0] * L_i * (T_i - reference) added to the strut "
        "length (coefficients 1/K, temperatures degC: per-pose column temperature, or t1..t6 per leg); the length of "
        "a reading is L = (leg_gains[i] * reading + leg_offsets[i]) / (1 - coefficients[i][0] * (T_i - reference))")

    def __post_init__(self):
        a = np.array(self.coefficients, dtype=float).reshape(6, 1) if np.size(self.coefficients) == 6 else \
            np.array(self.coefficients, dtype=float)
        if a.shape != (6, 1) or not np.all(np.isfinite(a)):
            raise ValueError(f"thermal coefficients: expected 6 finite values, got shape {a.shape}")
        if not math.isfinite(self.reference):
            raise ValueError(f"thermal reference: expected a temperature (degC), got {self.reference!r}")
        a.flags.writeable = False
        object.__setattr__(self, "coefficients", a)
        object.__setattr__(self, "reference", float(self.reference))

    def replace(self, coefficients) -> "ThermalGrowth":
        return ThermalGrowth(coefficients, self.reference)

    @classmethod
    def start(cls, model, argument, old=None) -> "ThermalGrowth":
        """Zero expansion about 20 degC; an ``old`` term keeps its reference and coefficients."""
        return cls(np.zeros((6, 1))) if old is None else old

    @classmethod
    def size(cls, argument) -> int:
        return 6

    needs = "a temperature column (temperature, or t1 ... t6) that changes over the poses"

    @classmethod
    def supported(cls, model, conditions) -> bool:
        """A temperature column that changes over the poses."""
        cond = conditions or {}
        return any(c in cond and np.ptp(cond[c]) > 0 for c in TEMPERATURE_COLUMNS)

    def required_columns(self, conditions=None) -> tuple:
        """``temperature``, or all of ``t1 ... t6``."""
        have = set(conditions or ())
        legs = TEMPERATURE_COLUMNS[1:]
        if have & set(legs):
            return tuple(c for c in legs if c not in have)
        return () if "temperature" in have else ("temperature",)

    def ignored_columns(self, conditions=None) -> dict:
        """``temperature`` when ``t1 ... t6`` are given too (the per-leg ones take precedence)."""
        have = set(conditions or ())
        return {"temperature": "t1 ... t6"} if "temperature" in have and set(TEMPERATURE_COLUMNS[1:]) <= have else {}

    def excess(self, context: TermContext, n: int) -> np.ndarray:
        """``T_i - T_ref`` ``(N, 6)``, K (0 where the conditions give no temperature)."""
        cond = context.conditions
        if all(c in cond for c in TEMPERATURE_COLUMNS[1:]):
            return np.column_stack([cond[c] for c in TEMPERATURE_COLUMNS[1:]]) - self.reference
        if "temperature" in cond:
            return np.repeat((np.asarray(cond["temperature"]) - self.reference)[:, None], 6, axis=1)
        return np.zeros((n, 6))

    def basis(self, L, context: TermContext) -> np.ndarray:
        L = np.asarray(L, dtype=float)
        return (L * self.excess(context, len(L)))[..., None]

    def slope(self, L, context: TermContext) -> np.ndarray:
        L = np.asarray(L, dtype=float)
        return self.coefficients[:, 0] * self.excess(context, len(L))

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """``alpha_i L_home (T - T_ref)`` against the temperature, over the temperatures the data
        saw (or +/- 10 K)."""
        L0 = context.model.home_lengths
        measured = None
        if lengths is not None and (set(TEMPERATURE_COLUMNS) & set(context.conditions)):
            dT = self.excess(context, len(lengths))
            measured = [dT[:, i] + self.reference for i in range(6)]
            lo, hi = np.minimum(dT.min(axis=0), 0.0), np.maximum(dT.max(axis=0), 0.0)
        else:
            lo, hi = np.full(6, -10.0), np.full(6, 10.0)
        dT = np.linspace(lo, hi, 101)

        def caption(u):
            return (f"Fitted growth alpha_i L (T - T_ref) of each leg at its home length against its temperature, "
                    f"T_ref = {self.reference:g} degC, with the 95% band from the variance of alpha_i.")

        return TermCurve(dT + self.reference, (L0 * dT)[..., None], measured, "temperature", "degC",
                         "leg temperature", "Thermal growth: length change of each leg against its temperature",
                         caption)

    def to_table(self, length_scale: float) -> dict:
        return {"reference": self.reference, "expansion": self.coefficients[:, 0]}

    @classmethod
    def from_table(cls, model, table, reader) -> "ThermalGrowth":
        key = "[terms.thermal]"
        reader.keys(key, table, ("reference", "expansion"),
                    "a table (reference = degC, optional expansion = 6 coefficients, 1/K)")
        ref = table.get("reference", 20.0)
        if isinstance(ref, bool) or not isinstance(ref, (int, float)) or not math.isfinite(ref):
            reader.error(f"{key}.reference", f"expected a temperature (degC), got {ref!r}")
        a = reader.numbers(f"{key}.expansion", table["expansion"], (6,)) if "expansion" in table else np.zeros(6)
        return cls(a.reshape(6, 1), float(ref))

    def to_json(self) -> dict:
        return {"coefficients": [[float(v)] for v in self.coefficients[:, 0]], "reference": self.reference}
