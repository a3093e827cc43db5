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

The package holds one module per concept: :mod:`~hexcal.terms.base` (the protocol and what the
terms share), one module per term (:mod:`~hexcal.terms.nonlinearity`,
:mod:`~hexcal.terms.compliance`, :mod:`~hexcal.terms.thermal`,
:mod:`~hexcal.terms.pose_correction`), :mod:`~hexcal.terms.conditions` (the condition columns and their measured ranges) and
:mod:`~hexcal.terms.registry` (the term classes by name, :func:`parse_terms`).

Everything SI; arrays batch-first ``(N, 6)``.
"""

from .base import NEWTON_STEPS, Term, TermContext, TermCurve, pose_kinematics, take_conditions
from .compliance import FORCE_COLUMNS, LOAD_COLUMNS, STANDARD_GRAVITY, LegCompliance
from .conditions import ANGLE_LIMIT, CONDITION_COLUMNS, ConditionRanges
from .nonlinearity import ReadingNonlinearity, reading_nonlinearity
from .pose_correction import CORRECTION_REFERENCE, CORRECTION_SCALE, TOOL_AXES, PoseCorrection, monomials
from .registry import TERM_CLASSES, TERM_NAMES, parse_terms
from .thermal import TEMPERATURE_COLUMNS, ThermalGrowth

__all__ = ["Term", "TermContext", "TermCurve", "ReadingNonlinearity", "reading_nonlinearity",
           "LegCompliance", "ThermalGrowth", "PoseCorrection", "monomials", "TERM_CLASSES", "TERM_NAMES", "CONDITION_COLUMNS", "ConditionRanges", "parse_terms", "take_conditions"]
