"""Selection of model terms by held-out evidence.

A term earns its place when it predicts poses the fit has not seen better than the model without
it. :func:`select_terms` fits every candidate term set on the same K folds of the user's data
(:func:`hexcal.validation.cross_validate`, one shuffle for all candidates, so the folds are paired)
and walks the candidates from the simplest: a candidate replaces the current choice only when it
lowers the held-out error by more than the fold-to-fold scatter of its own held-out error (the
mean over folds of the paired per-fold improvement above the standard deviation over folds of
the candidate's held-out error). Folds differ in difficulty much more than candidates differ on
one fold, so the rule is conservative: a term that is not in the machine is almost never kept,
and one that is must clearly pay for itself.

The error is the one the fit minimises: the held-out RMS leg residual (m: actual length from the
reading minus the inverse kinematics of the measured pose) for the implicit formulation, and the
held-out RMS position error (m, forward kinematics of the readings against the measured pose or
point) for the forward formulation and point targets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import IdentificationError
from .measurements import PointMeasurements
from .model import Hexapod
from .terms import TERM_CLASSES, TERM_NAMES
from .validation import cross_validate

__all__ = ["DEFAULT_CANDIDATES", "default_candidates", "not_offered", "with_terms", "terms_label", "Candidate", "Selection", "select_terms"]

DEFAULT_CANDIDATES = ({}, {"nonlinearity": 2}, {"nonlinearity": 3})


def default_candidates(model: Hexapod, data) -> tuple:
    """The candidate term sets ``--terms auto`` compares on ``data``: :data:`DEFAULT_CANDIDATES`, and
    with each further term the data can support (:meth:`hexcal.terms.Term.supported`: leg
    compliance needs a payload in the model or load columns in the data) that term alone and with
    each of them."""
    out = list(DEFAULT_CANDIDATES)
    for name, cls in TERM_CLASSES.items():
        if _offered(name, cls, model, data):
            out += [{**c, name: arg} for c in list(out) for arg in cls.candidate_arguments]
    return tuple(out)


def _offered(name: str, cls, model: Hexapod, data) -> bool:
    """Whether :func:`default_candidates` adds the term ``name`` (not among the defaults, and
    supported by ``data``)."""
    return not any(name in c for c in DEFAULT_CANDIDATES) and cls.supported(model, data.conditions)


def not_offered(model: Hexapod, data) -> dict:
    """``{term name: what data it needs}`` of the terms :func:`default_candidates` leaves out because
    ``data`` cannot support them (a misspelt or missing column, a temperature that never changed)."""
    return {name: cls.needs for name, cls in TERM_CLASSES.items()
            if not any(name in c for c in DEFAULT_CANDIDATES) and not _offered(name, cls, model, data)}


def terms_label(terms: dict) -> str:
    """Command-line spelling of a term set (``"none"``, ``"nonlinearity:2"``)."""
    return ",".join(TERM_CLASSES[k].spelling(v) for k, v in sorted(terms.items())) or "none"


def with_terms(model: Hexapod, terms: dict) -> Hexapod:
    """``model`` carrying exactly the terms of ``terms`` (``{name: argument}``, e.g.
    ``{"nonlinearity": K}``, or ``{}``). A term the model already has keeps what it can
    (:meth:`hexcal.terms.Term.start`); a new one starts at zero."""
    unknown = sorted(set(terms) - set(TERM_NAMES))
    if unknown:
        raise IdentificationError(f"unknown term {unknown[0]!r}; known: {', '.join(TERM_NAMES)}")
    return model.replace(terms=[TERM_CLASSES[name].start(model, terms[name], model.term(name))
                                for name in TERM_NAMES if name in terms])


@dataclass(frozen=True)
class Candidate:
    """One candidate term set and its held-out errors.

    Attributes
    ----------
    terms : dict
    label : str
    n_parameters : int
        Parameters the terms add to the fit.
    folds : ndarray, shape (K,)
        Held-out error of each fold (m).
    pooled : float
        Held-out error over all held-out poses (m).
    gain : float
        Mean over folds of the error of the choice it was compared with minus its own (m; 0 for
        the first candidate).
    compared_with : str
        Label of that choice ("" for the first candidate).
    selected : bool
    """

    terms: dict
    label: str
    n_parameters: int
    folds: np.ndarray
    pooled: float
    gain: float
    compared_with: str
    selected: bool

    @property
    def mean(self) -> float:
        return float(np.mean(self.folds))

    @property
    def std(self) -> float:
        """Fold-to-fold scatter: standard deviation over folds of the held-out error (m)."""
        return float(np.std(self.folds, ddof=1))

    @property
    def kept(self) -> bool:
        """Whether it beat the choice it was compared with (the first candidate always is)."""
        return not self.compared_with or self.gain > self.std


@dataclass(frozen=True)
class Selection:
    """Result of :func:`select_terms`: the candidates in the order compared, and the choice;
    ``not_offered``: the terms the caller left out for want of data (:func:`not_offered`)."""

    candidates: list
    terms: dict
    metric: str
    k: int
    seed: int
    not_offered: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return terms_label(self.terms)


def _n_terms(terms: dict) -> int:
    return sum(TERM_CLASSES[name].size(arg) for name, arg in terms.items())


def select_terms(calibrator, model: Hexapod, data, candidates=DEFAULT_CANDIDATES, k: int = 6,
                 seed: int = 0, progress=None) -> Selection:
    """Compare ``candidates`` (term sets, simplest first after sorting by added parameters) by
    ``k``-fold cross-validation of ``calibrator``'s settings on ``data``; see the module docstring
    for the rule. ``progress(done, total)`` is called after each of the ``len(candidates) * k``
    fits."""
    if not candidates:
        raise IdentificationError("term selection needs at least one candidate term set")
    order = sorted(candidates, key=_n_terms)
    implicit = calibrator.formulation == "implicit" and not isinstance(data, PointMeasurements)
    attr = "rms_legs" if implicit else "rms_position"
    rows, best, best_folds = [], None, None
    for j, terms in enumerate(order):
        tick = (lambda f, j=j: progress(j * k + f, len(order) * k)) if progress else None
        cv = cross_validate(calibrator, with_terms(model, terms), data, k, seed, tick)
        f = np.array([getattr(x.errors, attr) for x in cv.folds])
        pooled = float(getattr(cv.pooled, attr))
        if best is None:
            gain, compared = 0.0, ""
        else:
            gain, compared = float(np.mean(best_folds - f)), terms_label(best)
        rows.append(dict(terms=dict(terms), label=terms_label(terms), n_parameters=_n_terms(terms), folds=f,
                         pooled=pooled, gain=gain, compared_with=compared, selected=False))
        if best is None or gain > np.std(f, ddof=1):
            best, best_folds = terms, f
    for r in rows:
        r["selected"] = r["terms"] == dict(best)
    return Selection([Candidate(**r) for r in rows], dict(best), "held-out RMS " +
                     ("position error" if attr == "rms_position" else "leg residual"), k, seed)
