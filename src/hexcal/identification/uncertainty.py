"""What the data determine: rank, singular values, covariance, standard deviations, identifiable
parameters and the named directions they cannot see.

At the solution the scaled normal matrix ``A`` is split once (:func:`hexcal.information.rank_split`):
its ``rank`` leading directions are identified, the rest (``null``, mapped to parameter units)
are not. The covariance of the correction is the scaled pseudo-inverse ``D V_r S_r^-2 V_r^T D^T``
(``D`` from scaled to parameter units), projected into the gauge. A parameter is identifiable
when its gauge-fixed value, as a function of the free scaled parameters, is orthogonal to every
null direction.

With a prior (:mod:`.prior`), ``A`` holds the data's information plus the prior's diagonal. The
rank, null directions and identifiable flags are those of the data alone; the directions the data
cannot see but the prior fixes are named apart (``prior_directions``) and their parameters flagged
(``prior_determined``); the covariance is the posterior's (the pseudo-inverse of the whole ``A``),
and the gauge is fixed only along the rigid motions that neither the data nor the prior see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import KinematicsError
from ..information import RANK_RTOL, rank_split
from ..residuals import session_forward_kinematics, session_index, tool_jacobian
from ..terms import TERM_CLASSES
from .gauge import apply_gauge, gauge_directions, gauge_projector, unseen_gauges

__all__ = ["IDENTIFIABLE_RTOL", "NULL_RTOL", "COMPONENT_RTOL", "TERM_SHARE", "TERMS", "Decomposition", "decompose",
           "covariance", "identifiable", "standard_deviations", "describe_null", "Uncertainty", "analyse", "tool_covariance"]

#: A parameter is identifiable when its leak into the null space is below this fraction of its norm.
IDENTIFIABLE_RTOL = 1e-6
#: A null direction left after removing the gauge motions counts when its singular value exceeds
#: this fraction of the largest (or of 1).
NULL_RTOL = 1e-6
#: A gauge motion's parameter list names the entries above this fraction of its largest one.
COMPONENT_RTOL = 1e-9
#: An unobservable combination names the parameters above this share of its largest entry, at
#: most :data:`TERMS` of them in its description.
TERM_SHARE = 0.05
TERMS = 8
_AXES = ("x", "y", "z", "rx", "ry", "rz")


@dataclass(frozen=True)
class Decomposition:
    """Split of the scaled normal matrix at a state.

    Attributes
    ----------
    singular_values : ndarray, shape (F,)
        Singular values of the scaled Jacobian of the ``F`` free parameters, descending.
    directions : ndarray, shape (F, F)
        Their directions (columns), scaled free coordinates.
    rank : int
    to_parameters : ndarray, shape (P, F)
        ``D``: scaled free coordinates to parameter units.
    """

    singular_values: np.ndarray
    directions: np.ndarray
    rank: int
    to_parameters: np.ndarray

    @property
    def null(self) -> np.ndarray:
        """The lost directions ``(P, F - rank)`` in parameter units."""
        return self.to_parameters @ self.directions[:, self.rank:]


def decompose(A: np.ndarray, to_parameters: np.ndarray, rank_tol: float = RANK_RTOL) -> Decomposition:
    """:class:`Decomposition` of the scaled normal matrix ``A`` ``(F, F)``."""
    s, V, rank = rank_split(A, rank_tol)
    return Decomposition(s, V, rank, to_parameters)


def covariance(dec: Decomposition, projector: np.ndarray) -> np.ndarray:
    """Covariance ``(P, P)`` of the correction, SI: the scaled pseudo-inverse in parameter units,
    projected by the gauge ``projector`` ``(P, P)``."""
    D, r = dec.to_parameters, dec.rank
    V, s = dec.directions[:, :r], dec.singular_values[:r]
    return projector @ (D @ ((V / s**2) @ V.T) @ D.T) @ projector.T


def identifiable(dec: Decomposition, projector: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``(P,)`` bool: free parameters whose gauge-fixed value sees no null direction."""
    cz = projector @ dec.to_parameters  # (P, F): row k maps scaled parameters to parameter k's gauge-fixed value
    leak = np.linalg.norm(cz @ dec.directions[:, dec.rank:], axis=1)
    return free & (leak <= IDENTIFIABLE_RTOL * np.linalg.norm(cz, axis=1))


def standard_deviations(cov: np.ndarray, ident: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``(P,)``: sqrt of the covariance diagonal; NaN for unidentifiable, 0 for fixed parameters."""
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    std[~ident] = np.nan
    std[~free] = 0.0
    return std


def describe_null(spec, null: np.ndarray, applied, state, label: str = "unobservable combination") -> list[dict]:
    """Name the unidentifiable directions ``{"description", "parameters"}`` of parameters ``spec``:
    the gauge motions ``applied`` (at ``state``), then any other lost direction of ``null``
    ``(P, k)`` by its largest components, after ``label``."""
    names, out = spec.names, []
    tool = "the targets" if len(state.targets) else "platform_tool"
    labels = {"base": "rigid motion of {B} against the base joints (absorbed by world_base)",
              "platform": f"rigid motion of {{D}} against the platform joints (absorbed by {tool})"}
    gauge = gauge_directions(state.model, spec, state.targets)
    for key in applied:
        for k, axis in enumerate(_AXES):
            col = gauge[key][:, k]
            big = np.flatnonzero(np.abs(col) > COMPONENT_RTOL * np.abs(col).max())
            out.append({"description": f"{labels[key]}: {axis}", "parameters": [names[i] for i in big]})
    if null.shape[1] == 0:
        return out
    # unit columns: the null basis is in parameter units, so a direction among small-unit parameters
    # (encoder gains, term coefficients) has a small norm without being any less lost
    rest = null * _component_scales(names)[:, None]
    rest = rest / np.linalg.norm(rest, axis=0)
    if applied:
        Qg = np.linalg.qr(np.hstack([gauge[k] for k in applied]))[0]
        rest = rest - Qg @ (Qg.T @ rest)
    U, sv, _ = np.linalg.svd(rest, full_matrices=False)
    for j in np.flatnonzero(sv > NULL_RTOL * max(1.0, sv.max() if sv.size else 1.0)):
        v = U[:, j] / np.abs(U[:, j]).max()
        big = np.flatnonzero(np.abs(v) > TERM_SHARE)
        terms = " ".join(f"{v[i]:+.3g}*{names[i]}" for i in big[np.argsort(-np.abs(v[big]))][:TERMS])
        note = _alias_note([names[i] for i in big])
        out.append({"description": f"{label}: {terms}{note}", "parameters": [names[i] for i in big]})
    return out


def _component_scales(names) -> np.ndarray:
    """Per parameter, what makes its component of a lost direction comparable with a length: a
    term's :attr:`~hexcal.terms.Term.component_scale` (a compliance times a typical leg force),
    else 1."""
    out = np.ones(len(names))
    for k, n in enumerate(names):
        parts = n.split(".")
        if len(parts) == 3 and parts[0].startswith("leg") and parts[1] in TERM_CLASSES:
            out[k] = TERM_CLASSES[parts[1]].component_scale
    return out


def _alias_note(names) -> str:
    """What a model term's :attr:`~hexcal.terms.Term.aliases` say about a lost direction among
    ``names`` (a term's coefficient with a leg offset or gain), as ``" (why)"``; ``""`` if nothing."""
    parts = [n.split(".") for n in names]
    found = {p[1] for p in parts if len(p) == 3 and p[1] in TERM_CLASSES}
    others = {p[1] for p in parts if len(p) == 2 and p[0].startswith("leg")}
    notes = [TERM_CLASSES[t].aliases[o] for t in sorted(found) for o in sorted(others) if o in TERM_CLASSES[t].aliases]
    return f" ({'; '.join(notes)})" if notes else ""


def prior_only(data: Decomposition, posterior: Decomposition) -> np.ndarray:
    """The directions ``(P, k)`` (parameter units) the data cannot see and the posterior (data and
    prior) determines: the data's null space less the posterior's."""
    Vd, Vp = data.directions[:, data.rank:], posterior.directions[:, posterior.rank:]
    rest = Vd - Vp @ (Vp.T @ Vd)
    if rest.shape[1] == 0:
        return np.zeros((data.to_parameters.shape[0], 0))
    U, sv, _ = np.linalg.svd(rest, full_matrices=False)
    return data.to_parameters @ U[:, sv > 0.5]  # orthonormal bases: their difference has singular values 0 or 1


@dataclass(frozen=True, eq=False)
class Uncertainty:
    """What the data determine at a solution (see :func:`analyse`).

    Attributes
    ----------
    state : CalibrationState
        The solution, in the gauge (moved along its gauge orbit when one was applied).
    evaluation : Evaluation
        The residuals at ``state``.
    decomposition : Decomposition
        The scaled normal matrix's split at ``state``.
    unseen_gauge : tuple of str
        Gauge motions the data cannot see (``"base"``, ``"platform"``), whether or not fixed.
    covariance : ndarray, shape (P, P)
    identifiable : ndarray of bool, shape (P,)
    std : ndarray, shape (P,)
    unidentifiable : list of dict
        The named directions the data cannot see and no prior fixes (:func:`describe_null`).
    posterior_rank : int
        Rank of the data's and the prior's information together (the data's rank without a prior).
    prior_determined : ndarray of bool, shape (P,)
        Parameters the data cannot identify and the prior determines.
    prior_directions : list of dict
        The named directions the data cannot see and the prior fixes.
    prior_gauge : tuple of str
        The gauge motions among them (fixed by the prior, not by the gauge).
    """

    state: object
    evaluation: object
    decomposition: Decomposition
    unseen_gauge: tuple
    covariance: np.ndarray
    identifiable: np.ndarray
    std: np.ndarray
    unidentifiable: list
    posterior_rank: int
    prior_determined: np.ndarray
    prior_directions: list
    prior_gauge: tuple


def analyse(problem, eqs, state, ev, weights, *, gauge: str = "nominal", rank_tol: float = RANK_RTOL) -> Uncertainty:
    """Rank, gauge, covariance and identifiability of a :class:`~hexcal.identification.Problem`'s
    solution ``state`` (residuals ``ev``, per-pose ``weights``), from its normal equations ``eqs``.

    With ``gauge="nominal"`` the gauge motions the data cannot see are fixed
    (:func:`~hexcal.identification.apply_gauge`) and the covariance is projected onto the gauge
    conditions; with ``"none"`` the minimum-norm solution and its pseudo-inverse are kept. With
    a prior in ``eqs``, the gauge motions it fixes are left where the fit put them."""
    spec, free, nominal = problem.spec, problem.free, problem.start
    info = eqs.prior_information()

    def split(state, ev):  # the data's decomposition, and the posterior's (the same without a prior)
        A = eqs(state, ev, weights)[0]
        data = decompose(A - np.diag(info), eqs.to_parameters(), rank_tol)
        return data, (decompose(A, eqs.to_parameters(), rank_tol) if info.any() else data)

    dec, post = split(state, ev)
    unseen = tuple(unseen_gauges(state, spec, free, eqs.scale, dec.null))
    unfixed = unseen if post is dec else tuple(unseen_gauges(state, spec, free, eqs.scale, post.null))
    applied = list(unfixed) if gauge == "nominal" else []
    if applied:
        state = apply_gauge(nominal.model, state, applied)
        ev = problem.residuals.evaluate(state)
        dec, post = split(state, ev)
    projector = gauge_projector(nominal.model, state, spec, applied)
    cov = covariance(post, projector)
    # what the data identify up to the rigid motions no data can see, in the gauge they would take
    data_gauge = list(unseen) if gauge == "nominal" else []
    ident = identifiable(dec, projector if data_gauge == applied else
                         gauge_projector(nominal.model, state, spec, data_gauge), free)
    determined = identifiable(post, projector, free) if post is not dec else ident
    pinned = tuple(k for k in unseen if k not in unfixed)
    by_prior = [] if post is dec else describe_null(spec, prior_only(dec, post), pinned, state,
                                                    "determined by the prior, not seen by the data")
    named = describe_null(spec, post.null, applied, state)
    named += confounded_terms(spec, state.model, problem.data.conditions, ident)  # ident is determined without a prior
    return Uncertainty(state, ev, dec, unseen, cov, ident, standard_deviations(cov, determined, free),
                       named, post.rank, determined & ~ident, by_prior, pinned)


def confounded_terms(spec, model, conditions, ident: np.ndarray) -> list[dict]:
    """Named items ``{"description", "parameters"}`` of what the data's operating conditions cannot
    separate (:meth:`hexcal.terms.Term.unseparable`, e.g. a pose correction's column that never
    changes); the confounded term coefficients are marked not identifiable in ``ident`` (in place),
    however well the fit's rank happens to pin them."""
    out = []
    for term in model.terms:
        for text, own, rigid in term.unseparable(conditions):
            ident[[spec.index(n) for n in own]] = False
            out.append({"description": text, "parameters": own + [n for n in rigid if n in spec.names]})
    return out


def tool_covariance(state, spec, cov: np.ndarray, readings: np.ndarray, sessions=None, conditions=None) -> np.ndarray:
    """Covariance ``J Cov J^T`` ``(N, 6, 6)`` (body frame of {D}, SI) of the tool pose of ``state``
    at leg readings ``(N, 6)``, for a parameter covariance ``cov`` ``(P, P)``; in the reference
    session, or per pose in the given session labels; ``conditions`` the poses' operating
    conditions for the model terms."""
    readings = np.asarray(readings, dtype=float)
    sess = np.zeros(len(readings), dtype=int) if sessions is None else session_index(sessions, state.sessions)
    platform, _, ok = session_forward_kinematics(state, readings, sess, conditions=conditions)
    if not ok.all():
        raise KinematicsError("forward kinematics did not converge for some readings")
    J = tool_jacobian(spec, state, platform, readings, sess, conditions)
    return J @ cov @ np.swapaxes(J, 1, 2)
