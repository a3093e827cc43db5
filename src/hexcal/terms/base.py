"""The protocol of a model term and what every term shares.

:class:`Term` is the protocol (parameter block, leg-length correction and its derivatives, the
condition columns a term reads, its representations); :class:`TermContext` is what a correction may
depend on besides the physical length, :func:`pose_kinematics` the legs at its poses computed once,
:class:`TermCurve` a term's report figure, and :func:`take_conditions` picks the conditions of a
subset of poses. :data:`NEWTON_STEPS` bounds the length solve of length-dependent terms.

Everything SI; arrays batch-first ``(N, 6)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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
        What the terms and the Jacobians compute once per context (:func:`pose_kinematics`), and
        what the caller already holds: ``"lu"``, the factors (:class:`hexcal.kernels.LU6`) of the
        kinematic Jacobian ``M`` at the poses, for the leg statics ``M^T F = w``.
    """

    model: object
    conditions: dict = field(default_factory=dict)
    platform: np.ndarray | None = None
    cache: dict = field(default_factory=dict, compare=False, repr=False)

    def take(self, index) -> "TermContext":
        """The context of the poses ``index`` (a slice or integer array), with what the cache holds
        for them: its batch-first arrays, also inside dicts (anything else is left out)."""

        def take(cache):
            return {k: v[index] if isinstance(v, np.ndarray) else take(v)
                    for k, v in cache.items() if isinstance(v, (np.ndarray, dict))}

        return TermContext(self.model, take_conditions(self.conditions, index),
                           None if self.platform is None else self.platform[index], take(self.cache))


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
    """A term's report figure: each leg's correction (or each axis of a tool offset) against one
    variable of the term.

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
    panels : tuple
        The six panels' ``(title, kind)``, ``kind`` ``"length"`` or ``"angle"`` (of the correction);
        empty for the legs' length corrections (``delta_i``).
    """

    x: np.ndarray
    basis: np.ndarray
    measured: list | None
    kind: str
    unit: str
    variable: str
    title: str
    caption: object
    panels: tuple = ()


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
            raise ValueError(f"'{cls.name}:{text}': the term takes no option")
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

    #: What data :meth:`supported` asks for, in words (why ``--terms auto`` may not offer the term).
    needs = ""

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

    def ignored_columns(self, conditions=None) -> dict:
        """Condition columns of ``conditions`` (a set of names) that the term reads only when others
        are absent, and would ignore here: ``{column: the columns it reads instead}``. A file that
        gives both is ambiguous."""
        return {}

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

    def geometry_derivative(self, L, context: TermContext, left=None) -> dict | None:
        """``left . d delta / d(geometry)`` at a fixed platform pose ``T_A^B`` (``left`` ``(N, k, 6)``,
        default the identity: ``k = 6`` rows, the legs' corrections), or None when the correction
        does not depend on the geometry: ``{"joints": (N, k, 6, 6)`` (then leg j, then its platform
        joint's x y z and its base joint's x y z), ``"world_base": (N, k, 6), "platform_tool":
        (N, k, 6)}`` (the frame twists of :mod:`hexcal.parameters`). Pose-dependent terms only."""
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
