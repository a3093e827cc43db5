"""The reading nonlinearity: a per-leg polynomial of the physical length.

:class:`ReadingNonlinearity` is a polynomial of the *physical* length, so that the term belongs to
the leg and survives a re-homing (a change of ``o_i``)::

    delta_i(L) = sum_{k=2..K} c_ik x_i^k,    x_i = (L - centre_i) / scale

Orders 0 and 1 are the offset and the gain, so the polynomial starts at order 2. The coefficients
``c_ik`` are lengths (m): the leg's error at ``scale`` from its centre. ``centre`` and ``scale``
are fixed constants of the model (not fitted), chosen when the term is switched on (the home
lengths and half the stroke, see :func:`reading_nonlinearity`).

Everything SI; arrays batch-first ``(N, 6)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import NEWTON_STEPS, Term, TermContext, TermCurve


@dataclass(frozen=True, eq=False)
class ReadingNonlinearity(Term):
    """Per-leg polynomial of the physical length added to the linear reading model.

    Attributes
    ----------
    coefficients : ndarray, shape (6, K - 1)
        ``c_ik`` for orders k = 2..K, m.
    centre : ndarray, shape (6,)
        Length at which ``x_i = 0``, m.
    scale : float
        Length that makes ``x_i = 1``, m.
    """

    coefficients: np.ndarray
    centre: np.ndarray
    scale: float

    name = "nonlinearity"
    title = "reading nonlinearity"
    unit = "length"
    length_dependent = True
    json_convention = (
        "null, or the reading nonlinearity delta_i(L) = sum_k coefficients[i][k-2] * x^k, k = 2..order, "
        "x = (L - centre[i]) / scale: the reading is (L_i - leg_offsets[i] - delta_i(L_i)) / leg_gains[i], and the "
        "length of a reading solves L - delta_i(L) = leg_gains[i] * reading + leg_offsets[i]")

    def __post_init__(self):
        c = np.array(self.coefficients, dtype=float)
        if c.ndim != 2 or c.shape[0] != 6 or c.shape[1] < 1:
            raise ValueError(f"nonlinearity coefficients: expected shape (6, K - 1) with K >= 2, got {c.shape}")
        centre = np.array(self.centre, dtype=float)
        if centre.shape != (6,):
            raise ValueError(f"nonlinearity centre: expected 6 lengths, got shape {centre.shape}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(centre))):
            raise ValueError("nonlinearity: values must be finite")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"nonlinearity scale: must be a positive length, got {self.scale!r}")
        for name, value in (("coefficients", c), ("centre", centre)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def suffixes(self) -> tuple:
        return tuple(f"c{k}" for k in range(2, self.order + 1))

    @property
    def order(self) -> int:
        """Highest power K of the polynomial."""
        return self.coefficients.shape[1] + 1

    def replace(self, coefficients) -> "ReadingNonlinearity":
        return ReadingNonlinearity(coefficients, self.centre, self.scale)

    @classmethod
    def parse_argument(cls, text: str) -> int:
        """The order K (default 2)."""
        try:
            order = int(text) if text else 2
        except ValueError:
            raise ValueError(f"'nonlinearity:{text}': the order must be an integer") from None
        if order < 2:
            raise ValueError(f"'nonlinearity:{text}': the nonlinearity order must be at least 2 (orders 0 and 1 are "
                             "the offset and the gain)")
        return order

    @classmethod
    def start(cls, model, argument, old=None) -> "ReadingNonlinearity":
        """A nonlinearity of order ``argument``; an ``old`` one keeps its centre, scale and the
        coefficients of the orders both share."""
        order = int(argument)
        new = reading_nonlinearity(model, order)
        if old is None:
            return new
        c = np.zeros((6, order - 1))
        keep = min(order, old.order) - 1
        c[:, :keep] = old.coefficients[:, :keep]
        return cls(c, old.centre, old.scale)

    @classmethod
    def size(cls, argument) -> int:
        return 6 * (int(argument) - 1)

    candidate_arguments = (2, 3)

    @property
    def argument(self) -> int:
        return self.order

    def basis(self, L, context=None) -> np.ndarray:
        """``x^k`` for k = 2..K, shape ``(N, 6, K - 1)``, at physical lengths ``L`` ``(N, 6)`` (m)."""
        x = (np.asarray(L, dtype=float) - self.centre) / self.scale
        return x[..., None] ** np.arange(2, self.order + 1)

    def delta(self, L, context=None) -> np.ndarray:
        """``delta_i(L_i)`` ``(N, 6)``, m."""
        return np.einsum("...ik,ik->...i", self.basis(L), self.coefficients)

    def slope(self, L, context=None) -> np.ndarray:
        """``d delta_i / d L_i`` ``(N, 6)`` (dimensionless)."""
        x = (np.asarray(L, dtype=float) - self.centre) / self.scale
        k = np.arange(2, self.order + 1)
        return np.einsum("...ik,ik->...i", k * x[..., None] ** (k - 1), self.coefficients) / self.scale

    def solve(self, linear) -> np.ndarray:
        """Physical lengths ``L`` with ``L - delta(L) = linear`` (``linear = g q + o``, ``(N, 6)``, m),
        by Newton's method from ``L = linear``."""
        linear = np.asarray(linear, dtype=float)
        L = linear.copy()
        for _ in range(NEWTON_STEPS):
            f = L - self.delta(L) - linear
            L = L - f / (1.0 - self.slope(L))
            if np.all(np.abs(f) <= 1e-15 * np.maximum(1.0, np.abs(L))):
                break
        return L

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """``delta_i(L)`` over the stroke (or the measured range), ticks at the measured lengths."""
        model = context.model
        measured = None if lengths is None else [lengths[:, i] for i in range(6)]
        if model.leg_min is not None and model.leg_max is not None:
            lo, hi = model.leg_min, model.leg_max
        elif lengths is not None:
            lo, hi = np.min(lengths, axis=0), np.max(lengths, axis=0)
        else:
            lo, hi = self.centre - self.scale, self.centre + self.scale
        grid = np.linspace(lo, hi, 101)  # (101, 6)
        k = ", ".join(f"c{j}" for j in range(2, self.order + 1))

        def caption(u):
            return (f"Fitted length error delta_i(L) = sum of c_k x^k (k = 2..{self.order}; parameters {k} of each "
                    f"leg), x = (L - centre) / {self.scale / u.length_scale:.4g} {u.length}, with the 95% band from the "
                    "covariance of the leg's coefficients; ticks mark the measured strut lengths.")

        return TermCurve(grid, self.basis(grid), measured, "length", "", "strut length",
                         "Reading nonlinearity: length error of each leg against its strut length", caption)

    def to_table(self, length_scale: float) -> dict:
        return {"order": self.order, "coefficients": self.coefficients / length_scale,
                "centre": self.centre / length_scale, "scale": self.scale / length_scale}

    @classmethod
    def from_table(cls, model, table, reader) -> "ReadingNonlinearity":
        key, ls = "[terms.nonlinearity]", reader.length_scale
        reader.keys(key, table, ("order", "coefficients", "centre", "scale"),
                    "a table (order = K, optional coefficients, centre, scale)")
        order = table.get("order")
        if isinstance(order, bool) or not isinstance(order, int) or order < 2:
            reader.error(f"{key}.order", "expected an integer >= 2 (orders 0 and 1 are the offset and the gain), "
                         f"got {order!r}")
        start = reading_nonlinearity(model, order)
        c = start.coefficients
        if "coefficients" in table:
            c = reader.numbers(f"{key}.coefficients", table["coefficients"], (6, order - 1)) * ls
        centre = reader.numbers(f"{key}.centre", table["centre"], (6,)) * ls if "centre" in table else start.centre
        scale = table.get("scale", start.scale / ls)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
            reader.error(f"{key}.scale", f"expected a positive length, got {scale!r}")
        return cls(c, centre, scale * ls)

    def to_json(self) -> dict:
        return {"order": self.order, "coefficients": [[float(v) for v in row] for row in self.coefficients],
                "centre": [float(v) for v in self.centre], "scale": self.scale}


def reading_nonlinearity(model, order: int) -> ReadingNonlinearity:
    """A zero nonlinearity of ``order`` (>= 2) for ``model``: centred at its home lengths, scaled by
    half its stroke (or a tenth of the mean home length when it has no stroke limits)."""
    if int(order) != order or order < 2:
        raise ValueError("nonlinearity order must be an integer >= 2 (orders 0 and 1 are the offset and the gain), "
                         f"got {order!r}")
    if model.leg_min is not None and model.leg_max is not None:
        scale = float(np.mean(model.leg_max - model.leg_min)) / 2
    else:
        scale = float(np.mean(model.home_lengths)) / 10
    return ReadingNonlinearity(np.zeros((6, int(order) - 1)), model.home_lengths, scale)
