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
columns a term needs, and its representations (model-file table, JSON; its C leg model is
written by :mod:`hexcal.io.c_model`, keyed by the term's name). A new term is one class registered
in :data:`TERM_CLASSES`, and one C writer when the C reference code is to carry it.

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

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Term", "TermContext", "TermCurve", "ReadingNonlinearity", "reading_nonlinearity",
           "LegCompliance", "ThermalGrowth", "PoseCorrection", "monomials", "TERM_CLASSES", "TERM_NAMES", "CONDITION_COLUMNS", "parse_terms", "take_conditions"]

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
    cache : dict
        What the terms and the Jacobians compute once per context (:func:`pose_kinematics`).
    """

    model: object
    conditions: dict = field(default_factory=dict)
    platform: np.ndarray | None = None
    cache: dict = field(default_factory=dict, compare=False, repr=False)


def pose_kinematics(context: TermContext, inverse: bool = False) -> dict:
    """The legs at the context's platform poses, computed once per context: ``R`` ``(N, 3, 3)``,
    ``r = R a_i`` and unit leg vectors ``u`` ``(N, 6, 3)`` in {B}, lengths ``L`` ``(N, 6)``, the
    kinematic Jacobian ``M`` ``(N, 6, 6)``, and with ``inverse`` its inverse ``Minv``."""
    out = context.cache.get("kinematics")
    if out is None:
        T, model = context.platform, context.model
        R = T[:, :3, :3]
        r = np.swapaxes(R @ model.platform_joints.T, 1, 2)
        legs = r + T[:, None, :3, 3] - model.base_joints
        L = np.sqrt(np.sum(legs * legs, axis=-1))
        u = legs / L[..., None]
        M = np.concatenate([u, np.cross(r, u)], axis=-1)
        out = context.cache["kinematics"] = {"R": R, "r": r, "u": u, "L": L, "M": M}
    if inverse and "Minv" not in out:
        out["Minv"] = np.linalg.inv(out["M"])
    return out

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
    acts_on_tool : bool
        A term that offsets the tool frame {D} instead of a leg length (:class:`PoseCorrection`):
        it gives :meth:`tool_twist` and :meth:`tool_basis` instead of a leg basis.
    """

    name = ""
    title = ""
    suffixes: tuple = ()
    unit = "length"
    columns: tuple = ()
    length_dependent = False
    pose_dependent = False
    acts_on_tool = False

    coefficients: np.ndarray

    @property
    def parameter_names(self) -> tuple:
        return tuple(f"leg{i}.{self.name}.{s}" for i in range(1, 7) for s in self.suffixes)

    @property
    def parameter_units(self) -> tuple:
        """Kind of each parameter (:attr:`unit` for all, unless the term says otherwise)."""
        return (self.unit,) * len(self.parameter_names)

    # -- switching the term on: the command line's ``NAME[:ARG]`` and term selection --
    @classmethod
    def parse_argument(cls, text: str):
        """The option of ``--terms NAME:ARG`` (``text`` is ``""`` without one); ``ValueError`` if bad."""
        if text:
            raise ValueError(f"{cls.name}:{text!r}: the term takes no option")
        return None

    @classmethod
    def spelling(cls, argument) -> str:
        """The ``--terms`` spelling of the term with ``argument`` (inverse of :meth:`parse_argument`)."""
        return cls.name if argument is None else f"{cls.name}:{argument}"

    @classmethod
    def start(cls, model, argument, old=None) -> "Term":
        """The term switched on for ``model`` with ``argument``, at zero, or keeping what it can
        of the model's ``old`` term of that name."""
        raise NotImplementedError

    @classmethod
    def size(cls, argument) -> int:
        """Parameters the term adds with ``argument``."""
        raise NotImplementedError

    candidate_arguments: tuple = (None,)  # the arguments term selection tries
    # why the term cannot be told from a leg's "offset" or "gain" when a lost direction joins them
    aliases: dict = {}
    # what a coefficient is multiplied by to compare it with lengths when a lost direction is named
    component_scale = 1.0

    @classmethod
    def supported(cls, model, conditions) -> bool:
        """Whether data with these operating-condition columns can identify the term on ``model``."""
        return True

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

    def unseparable(self, conditions) -> list[tuple[str, list, list]]:
        """What the operating conditions ``{column: (N,)}`` of a data set cannot separate from the
        rigid model: ``(description, parameters of the term, rigid parameters)`` items, the term's
        parameters being those the data confound with the rigid ones; empty when the data tell
        them apart."""
        return []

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

    def geometry_derivative(self, L, context: TermContext) -> dict | None:
        """``d delta / d(geometry)`` at a fixed platform pose ``T_A^B``, or None when the correction
        does not depend on the geometry: ``{"platform_joints": (N, 6, 6, 3), "base_joints":
        (N, 6, 6, 3)`` (rows the legs' corrections; then leg j's joint coordinates),
        ``"world_base": (N, 6, 6), "platform_tool": (N, 6, 6)}`` (the frame twists of
        :mod:`hexcal.parameters`). Pose-dependent terms only."""
        return None

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """The report's figure of the fitted term; ``lengths`` ``(N, 6)`` are the strut lengths
        of the measured poses (or None), ``context`` their platform poses and operating conditions
        (``context.platform`` None without measurements)."""
        raise NotImplementedError

    def to_table(self, length_scale: float) -> dict:
        """The model-file table ``[terms.NAME]`` (lengths in units of ``length_scale`` m)."""
        raise NotImplementedError

    def to_file_table(self, units) -> dict:
        """:meth:`to_table` for a file of ``units`` (:class:`hexcal.io.units.Units`: its length and
        angle scales and names), for the terms whose tables hold angles."""
        return self.to_table(units.length_scale)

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

    json_convention = ""  # what the JSON export's entry means (its "conventions" text)
    # per-leg inputs of the C leg model that the caller sets: (C array of 6 doubles, HAL pin name,
    # what it is); the LinuxCNC component makes them input pins NAME.PIN.N, N = 1..6
    c_inputs: tuple = ()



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


LOAD_COLUMNS = ("fx", "fy", "fz", "mx", "my", "mz")  # extra load on {D}: force (N) and moment (N m) in {W}
FORCE_COLUMNS = tuple(f"f{i}" for i in range(1, 7))  # measured axial leg forces, N, tension positive
STANDARD_GRAVITY = 9.80665  # m/s^2


def _skew(v) -> np.ndarray:
    """``[v]x`` ``(..., 3, 3)`` of vectors ``(..., 3)``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


@dataclass(frozen=True, eq=False)
class LegCompliance(Term):
    """Axial leg compliance: each leg stretches in proportion to the axial force it carries,
    ``delta_i = c_i F_i`` (tension positive: a leg in tension gets longer).

    The leg forces come from the statics of the pose: the wrench ``w`` on the platform (about the
    origin of {A}, axes of {B}) of the payload's weight (``mass`` at ``centre_of_mass`` in {D},
    ``gravity`` in {W}) and of an optional per-pose extra load (columns ``fx fy fz`` in N and
    ``mx my mz`` in N m, in {W}, about the origin of {D}) is carried by the legs,
    ``M^T F = w`` with ``M`` the kinematic Jacobian (:func:`hexcal.kinematics.kinematic_jacobian`),
    so ``F = M^-T w``. Load cells' measured forces (columns ``f1 ... f6``, N) replace the statics
    where the file gives them.

    Attributes
    ----------
    coefficients : ndarray, shape (6, 1)
        ``c_i``, m/N.
    mass : float
        Payload mass, kg (0: only the file's load columns load the legs).
    centre_of_mass : ndarray, shape (3,)
        Payload centre of mass in {D}, m.
    gravity : ndarray, shape (3,)
        Gravitational acceleration in {W}, m/s^2 (default ``(0, 0, -9.80665)``: -z_W is down).
    """

    coefficients: np.ndarray
    mass: float = 0.0
    centre_of_mass: np.ndarray = None
    gravity: np.ndarray = None

    name = "compliance"
    title = "axial leg compliance"
    suffixes = ("c",)
    unit = "compliance"
    columns = LOAD_COLUMNS + FORCE_COLUMNS
    pose_dependent = True
    component_scale = 1e4  # N: a compliance times a leg force of 10 kN is a length
    aliases = {
        "offset": "the leg force hardly changed over the poses, so the leg's stretch was a constant length, the "
                  "same as an offset: vary the load (extra load columns, or poses that shift the payload's weight "
                  "between the legs)",
        "gain": "the leg force changed in proportion to the leg reading, so the stretch was the same as a gain "
                "error: vary the load independently of the stroke",
    }
    json_convention = (
        "null, or the axial leg compliance delta_i = coefficients[i][0] * F_i added to the strut length (m/N, "
        "tension positive), F = M^-T w the leg forces carrying the wrench w on the platform (about the origin of {A}, "
        "axes of {B}) of the payload (mass kg at centre_of_mass in {D}, gravity m/s^2 in {W}) and of an extra load "
        "(per-pose columns fx fy fz N, mx my mz N m in {W} about the origin of {D}), M the kinematic Jacobian "
        "(rows [u_i, (R a_i) x u_i]); measured leg forces f1..f6 (N) replace F where given")

    def __post_init__(self):
        c = np.array(self.coefficients, dtype=float).reshape(-1, 1) if np.size(self.coefficients) == 6 else \
            np.array(self.coefficients, dtype=float)
        if c.shape != (6, 1):
            raise ValueError(f"compliance coefficients: expected 6 values, got shape {c.shape}")
        com = np.zeros(3) if self.centre_of_mass is None else np.array(self.centre_of_mass, dtype=float)
        g = np.array([0.0, 0.0, -STANDARD_GRAVITY]) if self.gravity is None else np.array(self.gravity, dtype=float)
        if com.shape != (3,) or g.shape != (3,):
            raise ValueError("compliance: centre_of_mass and gravity are 3-vectors")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(com)) and np.all(np.isfinite(g))):
            raise ValueError("compliance: values must be finite")
        if not (math.isfinite(self.mass) and self.mass >= 0):
            raise ValueError(f"compliance mass: must be a mass >= 0 kg, got {self.mass!r}")
        for name, value in (("coefficients", c), ("centre_of_mass", com), ("gravity", g)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "mass", float(self.mass))

    def replace(self, coefficients) -> "LegCompliance":
        return LegCompliance(coefficients, self.mass, self.centre_of_mass, self.gravity)

    @classmethod
    def start(cls, model, argument, old=None) -> "LegCompliance":
        """Zero compliance; an ``old`` term keeps its payload and coefficients."""
        return cls(np.zeros((6, 1))) if old is None else old

    @classmethod
    def size(cls, argument) -> int:
        return 6

    @classmethod
    def supported(cls, model, conditions) -> bool:
        """A payload in the model's term, or a full set of load or force columns."""
        old = model.term(cls.name)
        have = set(conditions or ())
        return (old is not None and old.mass > 0) or set(LOAD_COLUMNS) <= have or set(FORCE_COLUMNS) <= have

    def required_columns(self, conditions=None) -> tuple:
        """Without a payload the legs are loaded by the file: a full set of ``fx ... mz`` or of
        ``f1 ... f6``; a set given in part must be complete."""
        have = set(conditions or ())
        missing = ()
        for group in (LOAD_COLUMNS, FORCE_COLUMNS):
            if have & set(group):
                missing += tuple(c for c in group if c not in have)
        if not missing and self.mass == 0 and not (have & set(self.columns)):
            missing = LOAD_COLUMNS[:1]
        return missing

    # -- the statics of the pose --
    def _loads(self, context: TermContext):
        """Point forces ``(N, 3)`` in {B} with their points ``rho`` ``(N, 3)`` relative to the origin
        of {A} (axes of {B}), and the extra pure moment ``(N, 3)`` in {B}."""
        model, T = context.model, context.platform
        n = len(T)
        Rw = model.world_base[:3, :3].T  # {W} axes -> {B} axes
        R = T[:, :3, :3]
        V = model.platform_tool
        com_A = V[:3, :3] @ self.centre_of_mass + V[:3, 3]
        forces = [np.broadcast_to(self.mass * (Rw @ self.gravity), (n, 3))]
        points = [R @ com_A]
        moment = np.zeros((n, 3))
        cond = context.conditions
        if all(c in cond for c in LOAD_COLUMNS):
            load = np.column_stack([cond[c] for c in LOAD_COLUMNS])
            forces.append(load[:, :3] @ Rw.T)
            points.append(R @ V[:3, 3])
            moment = load[:, 3:] @ Rw.T
        return forces, points, moment

    def forces(self, context: TermContext) -> np.ndarray:
        """Axial leg forces ``F`` ``(N, 6)``, N (tension positive): measured, or ``M^-T w``."""
        cond = context.conditions
        if all(c in cond for c in FORCE_COLUMNS):
            return np.column_stack([cond[c] for c in FORCE_COLUMNS])
        F = context.cache.get("leg_forces")
        if F is None:
            forces, points, moment = self._loads(context)
            w = np.concatenate([sum(forces), sum(np.cross(p, f) for p, f in zip(points, forces)) + moment], axis=-1)
            k = pose_kinematics(context)
            F = (np.einsum("nji,nj->ni", k["Minv"], w) if "Minv" in k
                 else np.linalg.solve(np.swapaxes(k["M"], 1, 2), w[..., None])[..., 0])
            context.cache["leg_forces"] = F
        return F

    def basis(self, L, context: TermContext) -> np.ndarray:
        return self.forces(context)[..., None]

    def pose_derivative(self, L, context: TermContext) -> np.ndarray:
        """``diag(c) dF/dx``: ``dF/dx = M^-T (dw/dx - d(M^T F)/dx)`` at fixed ``F`` (the legs turn
        and the payload's moment arm turns with the platform); zero for measured forces."""
        n = len(context.platform)
        if all(c in context.conditions for c in FORCE_COLUMNS):
            return np.zeros((n, 6, 6))
        k = pose_kinematics(context, inverse=True)
        F, P, ru, uu = self.forces(context), *self._leg_blocks(context)
        H = np.zeros((n, 6, 6))
        FP = F[..., None, None] * P
        H[:, :3, :3] = FP.sum(axis=1)
        H[:, :3, 3:] = -(FP @ ru).sum(axis=1)
        H[:, 3:, :3] = (ru @ FP).sum(axis=1)
        H[:, 3:, 3:] = (F[..., None, None] * (uu @ ru) - ru @ FP @ ru).sum(axis=1)
        forces, points, _ = self._loads(context)
        dw = np.zeros((n, 6, 6))
        dw[:, 3:, 3:] = sum(_skew(f) @ _skew(p) for f, p in zip(forces, points))
        dF = np.swapaxes(k["Minv"], 1, 2) @ (dw - H)
        return self.coefficients[:, 0][None, :, None] * dF

    def _leg_blocks(self, context: TermContext):
        """``P_i = (I - u_i u_i^T) / L_i`` (``du_i = P_i dl_i``), ``[r_i]x`` and ``[u_i]x``, each
        ``(N, 6, 3, 3)``, once per context."""
        out = context.cache.get("leg_blocks")
        if out is None:
            k = pose_kinematics(context)
            u = k["u"]
            P = (np.eye(3) - u[..., :, None] * u[..., None, :]) / k["L"][..., None, None]
            out = context.cache["leg_blocks"] = (P, _skew(k["r"]), _skew(u))
        return out

    def geometry_derivative(self, L, context: TermContext) -> dict | None:
        """``diag(c) dF/d(geometry)`` at a fixed pose: the joints turn the legs (``M`` changes), the
        frames turn the loads into {B} (``world_base``) and move the payload's and the load's
        points on the platform (``platform_tool``); zero for measured forces."""
        if all(c in context.conditions for c in FORCE_COLUMNS):
            return None
        model, T = context.model, context.platform
        n = len(T)
        k = pose_kinematics(context, inverse=True)
        R = k["R"]
        F, P, ru, uu = self.forces(context), *self._leg_blocks(context)
        # d(M^T F) / d a_j = F_j [P_j R; (-[u_j]x + [r_j]x P_j) R], / d b_j = -F_j [P_j; [r_j]x P_j]
        da = np.concatenate([P @ R[:, None], (ru @ P - uu) @ R[:, None]], axis=-2) * F[..., None, None]  # (N, 6, 6, 3)
        db = -np.concatenate([P, ru @ P], axis=-2) * F[..., None, None]
        forces, points, moment = self._loads(context)
        dW = np.zeros((n, 6, 6))  # world_base twist: the loads turn in {B}, d f_B = [f_B]x w
        dW[:, :3, 3:] = sum(_skew(f) for f in forces)
        dW[:, 3:, 3:] = sum(_skew(p) @ _skew(f) for p, f in zip(points, forces)) + _skew(moment)
        V = model.platform_tool
        RV = R @ V[:3, :3]
        dV = np.zeros((n, 6, 6))  # platform_tool twist: the points move, d rho = R R_V (t - [p_D]x w)
        moves = [np.concatenate([RV, -RV @ _skew(self.centre_of_mass)], axis=-1)]
        if len(forces) > 1:
            moves.append(np.concatenate([RV, np.zeros((n, 3, 3))], axis=-1))
        dV[:, 3:, :] = sum(-_skew(f) @ m for f, m in zip(forces, moves))
        MinvT = np.swapaxes(k["Minv"], 1, 2)
        c = self.coefficients[:, 0][None, :, None]

        def solve(x):  # diag(c) M^-T x for x (N, 6, K)
            return c * (MinvT @ x)

        joints = lambda d: solve(np.moveaxis(d, 1, 2).reshape(n, 6, 18)).reshape(n, 6, 6, 3)  # noqa: E731
        return {"platform_joints": -joints(da), "base_joints": -joints(db), "world_base": solve(dW),
                "platform_tool": solve(dV)}

    def report_curve(self, lengths, context: TermContext) -> TermCurve:
        """``c_i F`` against the leg force, from 0 over the forces the data saw (or, without data,
        +/- the payload's weight)."""
        measured = None
        if context.platform is not None:
            F = self.forces(context)
            measured = [F[:, i] for i in range(6)]
            lo, hi = np.minimum(F.min(axis=0), 0.0), np.maximum(F.max(axis=0), 0.0)
        else:
            w = max(self.mass * float(np.linalg.norm(self.gravity)), 1.0)
            lo, hi = np.full(6, -w), np.full(6, w)
        grid = np.linspace(lo, hi, 101)

        def caption(u):
            return ("Fitted length change c_i F of each leg against its axial force F (tension positive), with the "
                    "95% band from the variance of c_i.")

        return TermCurve(grid, grid[..., None], measured, "force", "N", "leg force",
                         "Axial leg compliance: length change of each leg against its force", caption)

    def to_table(self, length_scale: float) -> dict:
        return {"mass": self.mass, "centre_of_mass": self.centre_of_mass / length_scale, "gravity": self.gravity,
                "compliance": self.coefficients[:, 0] / length_scale}

    @classmethod
    def from_table(cls, model, table, reader) -> "LegCompliance":
        key, ls = "[terms.compliance]", reader.length_scale
        reader.keys(key, table, ("mass", "centre_of_mass", "gravity", "compliance"),
                    "a table (mass = kg, centre_of_mass = [x, y, z] in {D}, optional gravity, compliance)")
        mass = table.get("mass", 0.0)
        if isinstance(mass, bool) or not isinstance(mass, (int, float)) or not (math.isfinite(mass) and mass >= 0):
            reader.error(f"{key}.mass", f"expected a mass >= 0 (kg), got {mass!r}")
        com = reader.numbers(f"{key}.centre_of_mass", table["centre_of_mass"], (3,)) * ls \
            if "centre_of_mass" in table else np.zeros(3)
        if mass > 0 and "centre_of_mass" not in table:
            reader.error(f"{key}.centre_of_mass", "missing: a payload needs its centre of mass in {D}")
        g = reader.numbers(f"{key}.gravity", table["gravity"], (3,)) if "gravity" in table else None
        c = reader.numbers(f"{key}.compliance", table["compliance"], (6,)) * ls if "compliance" in table \
            else np.zeros(6)
        return cls(c.reshape(6, 1), float(mass), com, g)

    def to_json(self) -> dict:
        return {"coefficients": [[float(v)] for v in self.coefficients[:, 0]], "mass": self.mass,
                "centre_of_mass": [float(v) for v in self.centre_of_mass],
                "gravity": [float(v) for v in self.gravity]}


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
    c_inputs = (("hexcal_leg_temperature", "temperature", "temperature of the leg, degC"),)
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
        try:
            k = int(order) if order else 1
        except ValueError:
            k = 0
        if k < 1:
            raise ValueError(f"'pose_correction:{text}': the order after '/' must be an integer >= 1")
        return columns, k

    candidate_arguments = ((("elevation",), 1), (("elevation",), 2))  # what --terms auto tries

    @classmethod
    def supported(cls, model, conditions) -> bool:
        """An elevation column that changes over the poses (term selection's candidates)."""
        cond = conditions or {}
        return "elevation" in cond and np.ptp(cond["elevation"]) > 0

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
        for c in columns:
            if c not in CONDITION_COLUMNS:
                reader.error(f"{key}.columns", f"unknown condition column {c!r}; known: {', '.join(CONDITION_COLUMNS)}")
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


# Every term, in the order of their parameter blocks and model-file tables.
TERM_CLASSES = {cls.name: cls for cls in (ReadingNonlinearity, LegCompliance, ThermalGrowth, PoseCorrection)}
TERM_NAMES = tuple(TERM_CLASSES)
# Operating-condition columns of measurement and target files, and their kinds (SI inside; the file
# boundary converts): every column some term reads.
CONDITION_COLUMNS = {**{c: "force" for c in LOAD_COLUMNS[:3]}, **{c: "moment" for c in LOAD_COLUMNS[3:]},
                     **{c: "force" for c in FORCE_COLUMNS}, **{c: "temperature" for c in TEMPERATURE_COLUMNS},
                     "elevation": "angle", "azimuth": "angle"}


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
        if name not in TERM_NAMES:
            raise ValueError(f"unknown term {name!r}; known: {', '.join(TERM_NAMES)}, none or auto")
        out[name] = TERM_CLASSES[name].parse_argument(arg)
    return out
