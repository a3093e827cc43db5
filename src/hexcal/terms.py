"""Model terms beyond the rigid geometry: the leg-length model's reading nonlinearity.

A rigid calibration reads a leg as ``L_i = g_i q_i + o_i`` (physical joint-to-joint length ``L_i``,
reading ``q_i``, gain ``g_i``, offset ``o_i``). A lead screw with a pitch error, an encoder on a
belt or a string potentiometer adds a smooth error that depends on where along its stroke the leg
is. :class:`ReadingNonlinearity` models it as a polynomial of the *physical* length, so that the
term belongs to the leg and survives a re-homing (a change of ``o_i``)::

    L_i = g_i q_i + o_i + delta_i(L_i),    delta_i(L) = sum_{k=2..K} c_ik x_i^k,
    x_i = (L - centre_i) / scale

Orders 0 and 1 are the offset and the gain, so the polynomial starts at order 2. The coefficients
``c_ik`` are lengths (m): the leg's error at ``scale`` from its centre. ``centre`` and ``scale``
are fixed constants of the model (not fitted), chosen when the term is switched on (the home
lengths and half the stroke, see :func:`reading_nonlinearity`).

Everything SI; arrays batch-first ``(N, 6)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ReadingNonlinearity", "reading_nonlinearity", "TERM_NAMES", "parse_terms"]

TERM_NAMES = ("nonlinearity",)
NEWTON_STEPS = 8  # the length solve converges quadratically; |delta'| << 1 in practice


@dataclass(frozen=True, eq=False)
class ReadingNonlinearity:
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
    def order(self) -> int:
        """Highest power K of the polynomial."""
        return self.coefficients.shape[1] + 1

    def replace(self, coefficients) -> "ReadingNonlinearity":
        return ReadingNonlinearity(coefficients, self.centre, self.scale)

    def basis(self, L) -> np.ndarray:
        """``x^k`` for k = 2..K, shape ``(N, 6, K - 1)``, at physical lengths ``L`` ``(N, 6)`` (m)."""
        x = (np.asarray(L, dtype=float) - self.centre) / self.scale
        return x[..., None] ** np.arange(2, self.order + 1)

    def delta(self, L) -> np.ndarray:
        """``delta_i(L_i)`` ``(N, 6)``, m."""
        return np.einsum("...ik,ik->...i", self.basis(L), self.coefficients)

    def slope(self, L) -> np.ndarray:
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


def parse_terms(text: str) -> dict:
    """Terms from a command-line spelling: ``"none"``, or comma-separated ``nonlinearity[:K]``
    (K the polynomial order, default 2). Returns ``{"nonlinearity": K}`` (empty for none)."""
    out = {}
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        name, _, arg = part.partition(":")
        if name == "none" and not arg:
            continue
        if name not in TERM_NAMES:
            raise ValueError(f"unknown term {name!r}; known: {', '.join(TERM_NAMES)}, none or auto")
        try:
            order = int(arg) if arg else 2
        except ValueError:
            raise ValueError(f"{part!r}: the order must be an integer") from None
        if order < 2:
            raise ValueError(f"{part!r}: the nonlinearity order must be at least 2 (orders 0 and 1 are the offset and "
                             "the gain)")
        out[name] = order
    return out
