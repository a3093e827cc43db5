"""Model terms beyond the rigid geometry: per-leg corrections of the leg-length model.

A rigid calibration reads a leg as ``L_i = g_i q_i + o_i`` (physical joint-to-joint length ``L_i``,
reading ``q_i``, gain ``g_i``, offset ``o_i``). A *term* adds a correction that the geometry
cannot see::

    L_i = g_i q_i + o_i + sum_terms delta_i(L, pose, conditions)

Every term here is linear in its parameters, which are a per-leg block ``coefficients`` ``(6, k)``:
``delta_i = sum_j basis_ij coefficients_ij`` with a basis that may depend on the physical length
``L``, on the platform pose ``T_A^B`` and on per-pose *operating conditions* (named columns of
the measurement or target file: payload forces, temperatures; see :data:`CONDITION_COLUMNS`).

The protocol, written once in :class:`Term`, is all the rest of hexcal uses: the parameter block
(``leg{i}.{name}.{suffix}``), the leg-length correction and its derivatives for the Jacobians
(:meth:`Term.basis`, :meth:`Term.slope`, :meth:`Term.pose_derivative`), the operating-condition
columns a term needs, and its representations (model-file table, JSON, C). A new term is one
class registered in :data:`TERM_CLASSES`.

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
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Term", "TermContext", "TermCurve", "ReadingNonlinearity", "reading_nonlinearity",
           "TERM_CLASSES", "TERM_NAMES", "CONDITION_COLUMNS", "parse_terms", "take_conditions"]

NEWTON_STEPS = 8  # the length solve converges quadratically; |delta'| << 1 in practice


def take_conditions(conditions, index) -> dict:
    """The operating conditions ``{name: (N,) array}`` of the poses ``index``."""
    return {k: np.asarray(v)[index] for k, v in (conditions or {}).items()}


@dataclass(frozen=True)
class TermContext:
    """What a term's leg-length correction may depend on besides the physical length.

    Attributes
    ----------
    model : Hexapod
        The model the term belongs to (its geometry and frames).
    conditions : dict
        Operating conditions ``{column: (N,) array}`` of the N poses, SI (temperatures in degC).
    platform : ndarray, shape (N, 4, 4), or None
        Platform poses ``T_A^B``; needed by pose-dependent terms only.
    """

    model: object
    conditions: dict = field(default_factory=dict)
    platform: np.ndarray | None = None


@dataclass(frozen=True)
class TermCurve:
    """A term's report figure: each leg's correction against one variable of the term.

    Attributes
    ----------
    x : ndarray, shape (M, 6)
        Per-leg grid of the variable, SI.
    basis : ndarray, shape (M, 6, k)
        The term's basis along the grid (``delta = basis . coefficients``).
    measured : list of 6 arrays, or None
        The values of the variable the data visited, per leg (ticks on the figure).
    kind, unit, variable : str
        ``kind`` ``"length"`` plots ``x`` in the file's length unit; otherwise ``x`` is in ``unit``.
        ``variable`` names the axis (``"strut length"``).
    title : str
    caption : callable
        ``caption(units)``: the figure's caption in the file's units.
    """

    x: np.ndarray
    basis: np.ndarray
    measured: list | None
    kind: str
    unit: str
    variable: str
    title: str
    caption: object


class Term:
    """The protocol of a model term (see the module docstring). Subclasses set the class
    attributes and implement :meth:`basis`, :meth:`replace` and the representations.

    Class attributes
    ----------------
    name : str
        Key in :attr:`Hexapod.terms`, the model file's ``[terms.NAME]`` and the parameter names.
    title : str
        What it is, in words (``"reading nonlinearity"``), for messages and the report.
    suffixes : tuple of str
        Per-leg parameter names: the block is ``leg{i}.{name}.{suffix}``, leg-major.
    unit : str
        Kind of the parameters (``"length"``, ``"compliance"``, ...; :mod:`hexcal.parameters`).
    columns : tuple of str
        Operating-condition columns the term may read (``CONDITION_COLUMNS`` gives their kinds).
    length_dependent : bool
        Whether the correction depends on the physical length itself (then the length of a
        reading is a Newton solve, and :meth:`slope` is not None).
    pose_dependent : bool
        Whether the correction depends on the platform pose beyond the leg length: then the
        forward kinematics iterates it and the Jacobians use :meth:`pose_derivative`.
    """

    name = ""
    title = ""
    suffixes: tuple = ()
    unit = "length"
    columns: tuple = ()
    length_dependent = False
    pose_dependent = False

    coefficients: np.ndarray

    @property
    def parameter_names(self) -> tuple:
        return tuple(f"leg{i}.{self.name}.{s}" for i in range(1, 7) for s in self.suffixes)

    # -- switching the term on: the command line's ``NAME[:ARG]`` and term selection --
    @classmethod
    def parse_argument(cls, text: str):
        """The option of ``--terms NAME:ARG`` (``text`` is ``""`` without one); ``ValueError`` if bad."""
        if text:
            raise ValueError(f"{cls.name}:{text!r}: the term takes no option")
        return None

    @classmethod
    def start(cls, model, argument, old=None) -> "Term":
        """The term switched on for ``model`` with ``argument``, at zero, or keeping what it can
        of the model's ``old`` term of that name."""
        raise NotImplementedError

    @classmethod
    def size(cls, argument) -> int:
        """Parameters the term adds with ``argument``."""
        raise NotImplementedError

    @property
    def argument(self):
        """The option the term was switched on with (its ``--terms`` spelling)."""
        return None

    def required_columns(self, conditions=None) -> tuple:
        """Condition columns the term needs and ``conditions`` (a set of names) lacks; the term
        is unusable without them."""
        return ()

    def replace(self, coefficients) -> "Term":
        raise NotImplementedError

    def basis(self, L, context: TermContext) -> np.ndarray:
        """``d delta_i / d coefficients_ij`` ``(N, 6, k)`` at physical lengths ``L`` ``(N, 6)`` (m)."""
        raise NotImplementedError

    def delta(self, L, context: TermContext) -> np.ndarray:
        """The leg-length correction ``delta_i`` ``(N, 6)``, m."""
        return np.einsum("...ik,ik->...i", self.basis(L, context), self.coefficients)

    def slope(self, L, context: TermContext) -> np.ndarray | None:
        """``d delta_i / d L_i`` ``(N, 6)`` at a fixed pose and conditions, or None when zero."""
        return None

    def pose_derivative(self, L, context: TermContext) -> np.ndarray:
        """``d delta / d x`` ``(N, 6, 6)`` at fixed ``L`` for a platform motion ``x = [dt; dw]`` in
        {B} (the convention of :func:`hexcal.kinematics.kinematic_jacobian`); pose-dependent
        terms only."""
        raise NotImplementedError

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """The report's figure of the fitted term; ``lengths`` ``(N, 6)`` are the strut lengths
        of the measured poses (or None), ``context`` their platform poses and operating conditions
        (``context.platform`` None without measurements)."""
        raise NotImplementedError

    def to_table(self, length_scale: float) -> dict:
        """The model-file table ``[terms.NAME]`` (lengths in units of ``length_scale`` m)."""
        raise NotImplementedError

    @classmethod
    def from_table(cls, model, table, reader) -> "Term":
        """Inverse of :meth:`to_table`. ``reader`` is the model-file reader's helper
        (:class:`hexcal.io.model_file.TableReader`): its ``length_scale``, ``numbers(key, value,
        shape)``, ``keys(key, table, known, expected)`` and ``error(key, message)`` raise the
        file's one-line errors."""
        raise NotImplementedError

    def to_json(self) -> dict:
        """The term in the JSON export (SI)."""
        raise NotImplementedError

    def c_source(self, unit_scale: float, unit: str):
        """``(data lines, leg model source)`` of the C reference code (lengths in machine units of
        ``unit_scale`` m); raises ``ValueError`` naming why when the C model cannot carry it."""
        raise ValueError(f"the C reference code cannot carry the model's [terms.{self.name}] yet")

    json_convention = ""  # what the JSON export's entry means (its "conventions" text)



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

    def c_source(self, unit_scale: float, unit: str):
        from .io.c_model import nonlinearity_c_source

        return nonlinearity_c_source(self, unit_scale, unit)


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


# Every term, in the order of their parameter blocks and model-file tables.
TERM_CLASSES = {cls.name: cls for cls in (ReadingNonlinearity,)}
TERM_NAMES = tuple(TERM_CLASSES)
# Operating-condition columns of measurement and target files, and their kinds (SI inside; the file
# boundary converts): every column some term reads.
CONDITION_COLUMNS = {}


def parse_terms(text: str) -> dict:
    """Terms from a command-line spelling: ``"none"``, or comma-separated ``NAME[:ARG]`` (e.g.
    ``nonlinearity[:K]``, K the polynomial order, default 2). Returns ``{name: argument}``
    (``{"nonlinearity": K}``; empty for none)."""
    out = {}
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        name, _, arg = part.partition(":")
        if name == "none" and not arg:
            continue
        if name not in TERM_NAMES:
            raise ValueError(f"unknown term {name!r}; known: {', '.join(TERM_NAMES)}, none or auto")
        out[name] = TERM_CLASSES[name].parse_argument(arg)
    return out
