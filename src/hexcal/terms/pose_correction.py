"""The pose correction: an offset of the tool frame {D} that is a low-order polynomial of
operating conditions (telescope elevation, temperature), with :func:`monomials` its basis.

Everything SI (angles in rad, temperatures in degC); arrays batch-first.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .base import Term, TermContext, TermCurve
from .conditions import CONDITION_COLUMNS

TOOL_AXES = ("x", "y", "z", "rx", "ry", "rz")
# the default reference and scale of a pose-correction variable, by kind (SI): the correction is zero
# at the reference, and a coefficient is the offset one scale away from it
CORRECTION_REFERENCE = {"angle": 0.0, "temperature": 20.0}
CORRECTION_SCALE = {"angle": math.pi / 2, "temperature": 10.0}


def monomials(n: int, order: int) -> tuple:
    """Exponent tuples of the monomials of ``n`` variables of total degree 1 to ``order``, by degree."""
    out = []
    for degree in range(1, order + 1):
        for combo in itertools.combinations_with_replacement(range(n), degree):
            out.append(tuple(combo.count(j) for j in range(n)))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class PoseCorrection(Term):
    """Offset of the tool frame {D} that is a low-order polynomial of operating conditions:
    ``T_D^W = T_B^W T_A^B T_D^A E``, ``E = [Rot(w), d]`` for the twist ``[d; w] = C m(x)``, ``m`` the
    monomials of degree 1 to ``order`` of ``x_j = (c_j - reference_j) / scale_j`` (a constant offset
    is ``platform_tool``'s). Observatory hexapods carry such look-up tables of telescope elevation
    and temperature.

    Attributes
    ----------
    coefficients : ndarray, shape (6, k)
        Rows ``x y z`` (m) and ``rx ry rz`` (rad) of the offset, one column per monomial (the
        offset one scale from the reference along that monomial).
    variables : tuple of str
        The condition columns (:data:`CONDITION_COLUMNS`), e.g. ``("elevation",)``.
    reference, scale : ndarray, shape (n,)
        Per variable, SI (rad, degC): where the correction vanishes, and one unit of ``x_j``.
    order : int
        Highest total degree of the polynomial (>= 1).
    """

    coefficients: np.ndarray
    variables: tuple
    reference: np.ndarray
    scale: np.ndarray
    order: int = 1

    name = "pose_correction"
    title = "operating-condition pose correction"
    acts_on_tool = True
    json_convention = (
        "null, or the pose correction of {D}: T_D^W = T_B^W . T_A^B . T_D^A . E with E = [Rot(w), d] (w a rotation "
        "vector) and [d; w] = sum over the monomials k of coefficients[r][k] * prod_j x_j^exponents[k][j], rows r = x, "
        "y, z (m), rx, ry, rz (rad), x_j = (condition variables[j] - reference[j]) / scale[j] (SI: rad, degC)")

    def __post_init__(self):
        variables = tuple(map(str, self.variables))
        if not variables or len(set(variables)) != len(variables):
            raise ValueError(f"pose correction: expected distinct condition columns, got {variables!r}")
        unknown = [v for v in variables if v not in CONDITION_COLUMNS]
        if unknown:
            raise ValueError(f"pose correction: unknown condition column {unknown[0]!r}; known: "
                             f"{', '.join(CONDITION_COLUMNS)}")
        if isinstance(self.order, bool) or int(self.order) != self.order or self.order < 1:
            raise ValueError(f"pose correction order: expected an integer >= 1, got {self.order!r}")
        n, k = len(variables), len(monomials(len(variables), int(self.order)))
        c = np.array(self.coefficients, dtype=float)
        if c.shape != (6, k):
            raise ValueError(f"pose correction coefficients: expected shape (6, {k}), got {c.shape}")
        ref, scale = np.array(self.reference, dtype=float), np.array(self.scale, dtype=float)
        if ref.shape != (n,) or scale.shape != (n,):
            raise ValueError(f"pose correction: expected {n} reference values and scales")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(ref)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError("pose correction: values must be finite and scales positive")
        for key, value in (("coefficients", c), ("reference", ref), ("scale", scale)):
            value.flags.writeable = False
            object.__setattr__(self, key, value)
        object.__setattr__(self, "variables", variables)
        object.__setattr__(self, "order", int(self.order))

    @property
    def columns(self) -> tuple:
        return self.variables

    @property
    def exponents(self) -> tuple:
        return monomials(len(self.variables), self.order)

    @property
    def monomial_labels(self) -> tuple:
        return tuple("*".join(v if e == 1 else f"{v}^{e}" for v, e in zip(self.variables, ex) if e)
                     for ex in self.exponents)

    @property
    def parameter_names(self) -> tuple:
        return tuple(f"{self.name}.{axis}.{m}" for axis in TOOL_AXES for m in self.monomial_labels)

    @property
    def parameter_units(self) -> tuple:
        k = len(self.exponents)
        return ("length",) * (3 * k) + ("angle",) * (3 * k)

    def replace(self, coefficients) -> "PoseCorrection":
        return PoseCorrection(coefficients, self.variables, self.reference, self.scale, self.order)

    @classmethod
    def parse_argument(cls, text: str):
        """``COLUMN[+COLUMN...][/ORDER]``, e.g. ``elevation/2`` or ``elevation+temperature``
        (order 1 by default): ``(columns, order)``."""
        names, _, order = text.partition("/")
        columns = tuple(c for c in names.split("+") if c)
        if not columns:
            raise ValueError("'pose_correction': name its condition columns, e.g. pose_correction:elevation/2")
        unknown = [c for c in columns if c not in CONDITION_COLUMNS]
        if unknown:
            raise ValueError(f"'pose_correction:{text}': unknown condition column {unknown[0]!r}; known: "
                             f"{', '.join(CONDITION_COLUMNS)}")
        twice = [c for i, c in enumerate(columns) if c in columns[:i]]
        if twice:
            raise ValueError(f"'pose_correction:{text}': column {twice[0]!r} appears twice")
        try:
            k = int(order) if order else 1
        except ValueError:
            k = 0
        if k < 1:
            raise ValueError(f"'pose_correction:{text}': the order after '/' must be an integer >= 1")
        return columns, k

    candidate_arguments = ((("elevation",), 1), (("elevation",), 2))  # what --terms auto tries
    needs = "an elevation column that changes over the poses"

    @classmethod
    def supported(cls, model, conditions) -> bool:
        """:attr:`needs` (term selection's candidates)."""
        return "elevation" in (conditions or {}) and np.ptp(conditions["elevation"]) > 0

    @classmethod
    def spelling(cls, argument) -> str:
        columns, order = argument
        return f"{cls.name}:{'+'.join(columns)}" + (f"/{order}" if order != 1 else "")

    @classmethod
    def start(cls, model, argument, old=None) -> "PoseCorrection":
        """A zero correction in the columns and order of ``argument`` (default references and
        scales by kind, :data:`CORRECTION_REFERENCE`, :data:`CORRECTION_SCALE`); an ``old`` one
        with the same columns keeps its references, scales and the coefficients of the shared
        monomials."""
        columns, order = argument
        kinds = [CONDITION_COLUMNS[c] for c in columns]
        if old is not None and old.variables == tuple(columns):
            ref, scale = old.reference, old.scale
        else:
            ref = [CORRECTION_REFERENCE.get(k, 0.0) for k in kinds]
            scale = [CORRECTION_SCALE.get(k, 1.0) for k in kinds]
        new = monomials(len(columns), order)
        c = np.zeros((6, len(new)))
        if old is not None and old.variables == tuple(columns):
            for j, ex in enumerate(old.exponents):
                if ex in new:
                    c[:, new.index(ex)] = old.coefficients[:, j]
        return cls(c, tuple(columns), ref, scale, order)

    @classmethod
    def size(cls, argument) -> int:
        columns, order = argument
        return 6 * len(monomials(len(columns), order))

    @property
    def argument(self):
        return self.variables, self.order

    def required_columns(self, conditions=None) -> tuple:
        have = set(conditions or ())
        return tuple(c for c in self.variables if c not in have)

    def reference_conditions(self, n: int) -> dict:
        return {c: np.full(n, r) for c, r in zip(self.variables, self.reference)}

    def tool_basis(self, context: TermContext, n: int) -> np.ndarray:
        """The monomials ``m(x)`` ``(n, k)`` of the poses' conditions (a column not given is at its
        reference: no offset from it)."""
        cond = context.conditions
        x = np.column_stack([(np.asarray(cond[c], dtype=float).reshape(n) - r) / s if c in cond else np.zeros(n)
                             for c, r, s in zip(self.variables, self.reference, self.scale)])
        return np.stack([np.prod(x ** np.array(ex), axis=1) for ex in self.exponents], axis=1)

    def tool_twist(self, context: TermContext, n: int) -> np.ndarray:
        """The offset ``[d; w]`` ``(n, 6)`` of {D} (m, rad)."""
        return self.tool_basis(context, n) @ self.coefficients.T

    def basis(self, L, context: TermContext) -> np.ndarray:
        raise TypeError("the pose correction offsets the tool frame, not a leg length")

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """The offset ``[d; w]`` of {D} (x y z, rx ry rz) against the first column, over the values
        the data saw (or the reference +/- one scale without data), any other column held at its
        mean over the data (or at its reference)."""
        grid, held, seen = _curve_conditions(self, context.conditions, 101)
        along = TermContext(context.model, {self.variables[0]: grid, **{c: np.full(101, v) for c, v in held.items()}})
        basis = np.repeat(self.tool_basis(along, 101)[:, None, :], 6, axis=1)
        column, kind = self.variables[0], CONDITION_COLUMNS[self.variables[0]]
        return TermCurve(np.repeat(grid[:, None], 6, axis=1), basis, None if seen is None else [seen] * 6, kind,
                         _SI_UNITS[kind], column, f"Pose correction: offset of {{D}} against {column}",
                         lambda u: _curve_caption(column, held, seen, u),
                         tuple((a, "length" if a in "xyz" else "angle") for a in TOOL_AXES))

    def unseparable(self, conditions) -> list[tuple[str, list, list]]:
        """Variables that never change: their monomials are a constant offset of {D}, which
        ``platform_tool`` gives."""
        if self.required_columns(conditions):
            return []
        flat = [v for v in self.variables if np.ptp(np.asarray(conditions[v], dtype=float)) == 0.0]
        if not flat:
            return []
        own = [f"{self.name}.{axis}.{m}" for axis in TOOL_AXES
               for m, ex in zip(self.monomial_labels, self.exponents)
               if all(e == 0 or v in flat for v, e in zip(self.variables, ex))]
        return [(f"the pose correction cannot be told from platform_tool: {', '.join(flat)} never changes in the data; "
                 "measure over the range of the condition", own, [f"platform_tool.{a}" for a in TOOL_AXES])]

    def to_table(self, length_scale: float) -> dict:
        raise TypeError("the pose correction's table needs the file's angle unit: use to_file_table")

    def to_file_table(self, units) -> dict:
        """The table in the file's ``units``: angle columns in its angle unit, temperatures in degC."""
        col = [(units.angle, units.angle_scale) if CONDITION_COLUMNS[v] == "angle" else ("degC", 1.0)
               for v in self.variables]
        per = np.array([s for _, s in col])
        return {"columns": list(self.variables), "units": [u for u, _ in col], "order": self.order,
                "reference": self.reference / per, "scale": self.scale / per,
                "translation": self.coefficients[:3] / units.length_scale,
                "rotation": self.coefficients[3:] / units.angle_scale}

    @classmethod
    def from_table(cls, model, table, reader) -> "PoseCorrection":
        key = "[terms.pose_correction]"
        reader.keys(key, table, ("columns", "units", "order", "reference", "scale", "translation", "rotation"),
                    "a table (columns = [...], optional units, order, reference, scale, translation, rotation)")
        columns = table.get("columns")
        if not isinstance(columns, list) or not columns or not all(isinstance(c, str) for c in columns):
            reader.error(f"{key}.columns", "expected a list of condition column names, e.g. [\"elevation\"]")
        for i, c in enumerate(columns):
            if c not in CONDITION_COLUMNS:
                reader.error(f"{key}.columns", f"unknown condition column {c!r}; known: {', '.join(CONDITION_COLUMNS)}")
            if c in columns[:i]:
                reader.error(f"{key}.columns", f"column {c!r} appears twice")
        kinds = [CONDITION_COLUMNS[c] for c in columns]
        units = table.get("units", [reader.default_condition_unit(k) for k in kinds])
        if not isinstance(units, list) or len(units) != len(columns):
            reader.error(f"{key}.units", f"expected {len(columns)} unit names, one per column")
        per = np.array([reader.condition_scale(f"{key}.units", c, k, u) for c, k, u in zip(columns, kinds, units)])
        order = table.get("order", 1)
        if isinstance(order, bool) or not isinstance(order, int) or order < 1:
            reader.error(f"{key}.order", f"expected an integer >= 1, got {order!r}")
        start = cls.start(model, (tuple(columns), order))
        n, k = len(columns), len(start.exponents)
        ref = reader.numbers(f"{key}.reference", table["reference"], (n,)) * per if "reference" in table else start.reference
        scale = reader.numbers(f"{key}.scale", table["scale"], (n,)) * per if "scale" in table else start.scale
        if np.any(scale <= 0):
            reader.error(f"{key}.scale", "expected positive values")
        c = np.zeros((6, k))
        if "translation" in table:
            c[:3] = reader.numbers(f"{key}.translation", table["translation"], (3, k)) * reader.length_scale
        if "rotation" in table:
            c[3:] = reader.numbers(f"{key}.rotation", table["rotation"], (3, k)) * reader.angle_scale
        return cls(c, tuple(columns), ref, scale, order)

    def to_json(self) -> dict:
        return {"variables": list(self.variables), "order": self.order, "exponents": [list(e) for e in self.exponents],
                "reference": [float(v) for v in self.reference], "scale": [float(v) for v in self.scale],
                "coefficients": [[float(v) for v in row] for row in self.coefficients]}


# -- the report figure (PoseCorrection.report_curve) --
_SI_UNITS = {"angle": "rad", "temperature": "degC", "force": "N", "moment": "N*m"}  # of each condition kind


def _curve_conditions(term: PoseCorrection, conditions: dict, m: int):
    """The report curve's grid ``(m,)`` of the first column (the data's range, or the reference
    +/- one scale), the other columns' held values ``{column: value}`` (the data's mean, or the
    reference) and the first column's measured values (or None); SI."""
    seen = np.asarray(conditions[term.variables[0]], dtype=float) if term.variables[0] in conditions else None
    if seen is not None and len(seen) and np.ptp(seen) > 0:
        grid = np.linspace(seen.min(), seen.max(), m)
    else:
        grid = np.linspace(term.reference[0] - term.scale[0], term.reference[0] + term.scale[0], m)
    held = {c: float(np.mean(conditions[c])) if c in conditions and len(conditions[c]) else float(r)
            for c, r in zip(term.variables[1:], term.reference[1:])}
    return grid, held, seen


def _curve_caption(column: str, held: dict, seen, units) -> str:
    """The report figure's caption, held columns in the file's ``units`` (angles) or degC; ``seen``
    the first column's measured values (or None)."""
    def value(c, v):
        angle = CONDITION_COLUMNS[c] == "angle"
        return f"{v / units.angle_scale if angle else v:.4g} {units.angle if angle else _SI_UNITS[CONDITION_COLUMNS[c]]}"

    at = "".join(f", {c} held at {value(c, v)}" for c, v in held.items())
    if seen is not None and len(seen) and np.ptp(seen) > 0:
        over = f"over the {column} range of the data"
    else:
        over = "over its reference +/- one scale (" + ("the data do not vary it)" if seen is not None else "no data)")
    return (f"Fitted offset of the tool frame {{D}} in its own axes (translations x y z, rotations rx ry rz) against "
            f"{column}{at}, {over}, with the 95% band from the covariance of the coefficients.")
