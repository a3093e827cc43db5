"""Held-out validation: errors of a calibrated model on data it was not fitted to.

* :func:`score`: per-pose errors of a model (or fitted state) on measurements: pose errors by
  forward kinematics from the leg readings (position m, orientation rad) and leg-length residuals
  (actual length from the reading minus the inverse kinematics of the measured pose), or point
  errors for point targets.
* :func:`refit_session`: re-estimate only the per-session nuisance parameters (world frame:
  tracker or mocap placement; leg offsets: homing; encoder gains, opt-in) on new data, the
  geometry kept: the model of a new day.
* :func:`cross_fit_session`: the same refit K-fold cross-fitted over the new day's poses (fitted on
  some, scored on the others): the new-day error without the optimism of scoring the poses the
  session parameters were fitted to.
* :func:`cross_validate`: k-fold cross-validation of a calibrator's settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import IdentificationError, TooFewPoses
from .identification import Calibrator
from .measurements import PointMeasurements, session_labels
from .model import Hexapod
from .parameters import SESSION_KINDS, CalibrationState
from .residuals import PointResiduals, PoseResiduals, ResidualSummary

__all__ = ["SESSION_FOLDS", "score", "session_calibrator", "refit_session", "cross_fit_session", "cross_validate",
           "Fold", "CrossValidation", "folds"]

#: Default number of folds of :func:`cross_fit_session`: each fold refits the session on 80 % of
#: the new day's poses (on the Jugglebot 60 set, K = 5, 6, 10 and 60 agree within 0.003 mm).
SESSION_FOLDS = 5


def score(model, data) -> ResidualSummary:
    """Held-out errors of ``model`` (a :class:`Hexapod`, or a :class:`CalibrationState` whose
    sessions include every session of ``data``) on ``data``. Poses whose forward kinematics
    does not converge have NaN pose errors (their leg residuals are still reported)."""
    state = model if isinstance(model, CalibrationState) else CalibrationState(model, sessions=session_labels(data.sessions))
    if isinstance(data, PointMeasurements):
        if len(state.targets) != len(data.targets):
            raise IdentificationError("point data need the calibrated target positions (a fitted state)")
        problem = PointResiduals(data, state.sessions, 1.0)
    else:
        problem = PoseResiduals(data, state.sessions, 1.0, 1.0)
    return problem.summary(state, problem.evaluate(state))


def session_calibrator(model: Hexapod, data, per_session=("world_base", "offsets"), **settings) -> Calibrator:
    """The unfitted calibrator of a session refit of ``model`` on ``data``: only the nuisance
    parameters of ``per_session`` free (``world_base.*``, ``leg{i}.offset``, and with ``"gains"``,
    opt-in, ``leg{i}.gain``; and their per-session shifts when ``data`` has several sessions);
    everything else held at ``model``'s values. ``settings`` go to :class:`Calibrator` (sigmas,
    formulation, loss)."""
    bad = [k for k in per_session if k not in SESSION_KINDS]
    if bad or not per_session:
        raise IdentificationError(f"per_session: expected some of {', '.join(map(repr, SESSION_KINDS))}, "
                                  f"got {list(per_session)!r}")
    if "gains" in per_session and (model.readings != "encoder" or settings.get("gains") is False):
        raise IdentificationError("per_session 'gains': the model's leg readings are lengths, not encoder units, "
                                  "so there are no gains to re-fit")
    fixed = ["base*", "platform*"]
    fixed += [] if "world_base" in per_session else ["world_base.*"]
    fixed += [] if "offsets" in per_session else ["leg?.offset"]
    if model.readings == "encoder" and settings.get("gains") is not False and "gains" not in per_session:
        fixed.append("leg?.gain")
    fixed += [f"leg?.{t.name}.*" for t in model.terms]
    if isinstance(data, PointMeasurements):
        fixed.append("target*")
    settings = {**settings, "fixed": tuple(settings.get("fixed", ())) + tuple(fixed), "per_session": tuple(per_session),
                "align": False, "gauge": "none"}
    return Calibrator(**settings)


def refit_session(model: Hexapod, data, per_session=("world_base", "offsets"), **settings) -> Calibrator:
    """:func:`session_calibrator` fitted on ``data``: the model of a new day. Scored on the same
    poses it is fitted to, so optimistic by the parameters it fits (see :func:`cross_fit_session`)."""
    return session_calibrator(model, data, per_session, **settings).fit(model, data)


def cross_fit_session(model: Hexapod, data, per_session=("world_base", "offsets"), k: int = SESSION_FOLDS,
                      seed: int = 0, **settings) -> "CrossValidation":
    """Honest new-day errors: K-fold cross-fitting of the session refit over the new day's poses.

    Each fold's session parameters are fitted (:func:`session_calibrator`) on the other K-1 folds
    and scored on its held-out poses; the geometry stays ``model``'s throughout. The pooled errors
    estimate what a refit on about ``(K-1)/K`` of the poses does on poses it has not seen, and
    :meth:`CrossValidation.scatter` gives the fold-to-fold scatter."""
    return cross_validate(session_calibrator(model, data, per_session, **settings), model, data, k, seed)


def folds(n: int, k: int, seed: int = 0) -> np.ndarray:
    """Fold number ``(n,)`` of each of ``n`` poses for ``k``-fold cross-validation (seeded shuffle,
    sizes differing by at most one)."""
    if not 2 <= k <= n:
        raise IdentificationError(f"cross-validation needs 2 <= K <= number of poses ({n}), got K = {k}")
    out = np.empty(n, dtype=int)
    out[np.random.default_rng(seed).permutation(n)] = np.arange(n) % k
    return out


@dataclass(frozen=True)
class Fold:
    """One fold: its number, the held-out pose ids and the held-out errors."""

    fold: int
    test_ids: tuple
    n_train: int
    errors: ResidualSummary


@dataclass(frozen=True)
class CrossValidation:
    """Per-fold held-out errors and their pooled RMS over all held-out poses."""

    folds: list
    pooled: ResidualSummary

    def mean(self, attribute: str) -> float:
        """Mean over folds of a :class:`ResidualSummary` property, e.g. ``"rms_legs"`` (NaN when
        not measured)."""
        values = [getattr(f.errors, attribute) for f in self.folds]
        return float("nan") if any(np.isnan(values)) else float(np.mean(values))

    def scatter(self, attribute: str) -> float:
        """Fold-to-fold standard deviation (``ddof=1``) of a :class:`ResidualSummary` property over
        the folds (NaN when not measured): how much the held-out figure moves with the split."""
        values = [getattr(f.errors, attribute) for f in self.folds]
        return float("nan") if any(np.isnan(values)) else float(np.std(values, ddof=1))


def _too_few_to_fold(n: int, k: int, fold: int, fitted: int, needed: int) -> str:
    """Why ``k``-fold cross-validation of ``n`` poses cannot fit fold ``fold`` (0-based) on its
    ``fitted`` poses when a fit needs ``needed``: how many poses would do, or how many folds (each
    fit leaves out the largest fold, ``ceil(n / k)`` poses)."""
    fits = lambda m, j: m - -(-m // j) >= needed  # noqa: E731
    poses = next(m for m in range(n, k * needed + 1) if fits(m, k))
    more = next((j for j in range(k + 1, n + 1) if fits(n, j)), None)
    return (f"{k}-fold cross-validation fits fold {fold + 1} on {fitted} of the {n} poses, fewer than the {needed} a "
            f"fit needs: measure at least {poses} poses" + (f", or use at least {more} folds" if more else ""))


def cross_validate(calibrator: Calibrator, model: Hexapod, data, k: int, seed: int = 0,
                   on_fold=None) -> CrossValidation:
    """K-fold cross-validation: fit a calibrator with the settings of ``calibrator`` (which is left
    unfitted or as it was) on K-1 folds, score the held-out one; ``on_fold(f)`` is called after
    each fold ``f`` (1..K)."""
    fold_of = folds(len(data), k, seed)
    out, parts = [], []
    for f in range(k):
        test = fold_of == f
        try:
            cal = type(calibrator)(**calibrator.get_params()).fit(model, data.subset(~test))
        except TooFewPoses as exc:
            raise IdentificationError(_too_few_to_fold(len(data), k, f, int((~test).sum()), exc.poses)) from None
        held = data.subset(test)
        missing = sorted(set(held.sessions) - set(cal.sessions_))
        if missing:
            raise IdentificationError(f"fold {f + 1}: session {missing[0]!r} has no pose left to fit; use fewer folds")
        err = score(cal.state_, held)
        out.append(Fold(f + 1, held.ids, int((~test).sum()), err))
        parts.append(err)
        if on_fold:
            on_fold(f + 1)
    cat = lambda a: None if getattr(parts[0], a) is None else np.concatenate([getattr(p, a) for p in parts])  # noqa: E731
    return CrossValidation(out, ResidualSummary(cat("position"), cat("orientation"), cat("legs")))
