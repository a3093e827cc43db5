"""The iterations: Levenberg-Marquardt and the paper's Gauss-Newton (Eq. 30-31), at fixed weights.

Both take truncated pseudo-inverse steps in the identifiable subspace of the scaled normal
equations (:class:`~hexcal.identification.normal.NormalEquations`): the rank is decided from the
scaled singular values (:func:`hexcal.information.rank_split`) and the solver never moves along
unobservable directions. Each returns a :class:`SolveResult` whose ``status`` says why it stopped:

* ``"converged"``: LM, the Gauss-Newton step would change the whitened residuals by less than
  ``step_tol`` (a millionth of the measurement sigmas by default), or no step lowers the cost any
  more while the Gauss-Newton model predicts a reduction below ``cost_rtol`` of the cost (a
  minimum: the implicit formulation's step does not vanish there, because its whitening moves with
  the parameters and its Jacobian leaves that out); Gauss-Newton, Eq. 31, no parameter changed by
  more than ``tol`` in the last step;
* ``"iteration_limit"``: ``max_iter`` iterations without converging;
* ``"damping_limit"`` (LM): no step lowered the cost before the damping reached
  :data:`LM_MAX_DAMPING` times the largest eigenvalue of ``A`` while the Gauss-Newton model still
  predicted a reduction above ``cost_rtol`` of the cost (rounding noise at a zero-residual
  minimum, or a direction the model gets wrong);
* ``"step_failed_kinematics"`` (LM): every trial step up to that damping left the workspace
  (forward kinematics failed for some pose).

The paper's Gauss-Newton has no fallback when a step leaves the workspace: it raises an
:class:`~hexcal.errors.IdentificationError` that advises LM.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import IdentificationError
from ..information import RANK_RTOL, rank_split
from .normal import NormalEquations

__all__ = ["STATUSES", "MAX_ITER", "EQ31_TOL", "LM_STEP_TOL", "LM_START_DAMPING", "LM_MAX_DAMPING", "LM_DAMPING_FACTOR",
           "LM_COST_RTOL",
           "SolveResult", "levenberg_marquardt", "gauss_newton"]

STATUSES = ("converged", "iteration_limit", "damping_limit", "step_failed_kinematics")
#: Default iteration limit of each solve.
MAX_ITER = 50
#: Default epsilon of Eq. 31 (SI units of the parameters).
EQ31_TOL = 1e-10
#: LM converges when the Gauss-Newton step would move the whitened residuals by less than this
#: (units of the measurement sigmas; unit-free, and decided before rounding-level steps).
LM_STEP_TOL = 1e-6
#: LM also converges when no step lowers the cost and the Gauss-Newton model predicts a reduction
#: below this fraction of the cost (scipy's ``ftol``).
LM_COST_RTOL = 1e-8
#: LM's first damping, and its floor after an increase, relative to the largest eigenvalue of A.
LM_START_DAMPING = 1e-12
#: LM gives up when the damping exceeds this multiple of the largest eigenvalue of A.
LM_MAX_DAMPING = 1e6
#: LM divides the damping by this after an accepted step and multiplies it after a rejected one.
LM_DAMPING_FACTOR = 10.0


@dataclass(frozen=True, eq=False)
class SolveResult:
    """Outcome of a solve (like :class:`scipy.optimize.OptimizeResult`).

    Attributes
    ----------
    state : CalibrationState
        The last accepted state (the start when no step was accepted).
    evaluation : Evaluation
        The residuals at ``state``.
    cost : float
        ``sum w r^2`` at ``state``.
    n_iter : int
        Accepted iterations.
    status : str
        One of :data:`STATUSES`.
    message : str
        Why the iterations stopped, in words.
    """

    state: object
    evaluation: object
    cost: float
    n_iter: int
    status: str
    message: str

    @property
    def success(self) -> bool:
        return self.status == "converged"


def _subspace_step(eqs, state, ev, weights, rank_tol):
    """Scaled singular values, the identifiable basis ``Vr``, eigenvalues and the projected gradient."""
    A, g = eqs(state, ev, weights)
    s, V, rank = rank_split(A, rank_tol)
    Vr = V[:, :rank]
    return s, Vr, s[:rank] ** 2, Vr.T @ g


def levenberg_marquardt(eqs: NormalEquations, state, ev, weights, *, max_iter: int = MAX_ITER,
                        rank_tol: float = RANK_RTOL, step_tol: float = LM_STEP_TOL, cost_rtol: float = LM_COST_RTOL,
                        callback=None) -> SolveResult:
    """Levenberg-Marquardt iterations from ``state`` (residuals ``ev``) at per-pose ``weights``.

    ``callback(state, evaluation)`` is called after each accepted step."""
    cost = eqs.cost(state, ev, weights)
    damping = None
    for it in range(max_iter):
        s, Vr, lam, gr = _subspace_step(eqs, state, ev, weights, rank_tol)
        if damping is None:
            damping = LM_START_DAMPING * s[0] ** 2
        if np.sqrt(np.sum(gr**2 / lam)) <= step_tol:
            return SolveResult(state, ev, cost, it, "converged",
                               f"the Gauss-Newton step would change the whitened residuals by less than {step_tol:g}")
        any_ok = False
        while True:
            trial = eqs.spec.apply(state, eqs.correction(Vr @ (gr / (lam + damping))))
            ev_trial = eqs.residuals.evaluate(trial, ev)
            ok = bool(ev_trial.ok.all())
            any_ok |= ok
            trial_cost = eqs.cost(trial, ev_trial, weights) if ok else np.inf
            if trial_cost <= cost:
                damping = damping / LM_DAMPING_FACTOR
                break
            damping = max(damping * LM_DAMPING_FACTOR, LM_START_DAMPING * s[0] ** 2)
            if damping > LM_MAX_DAMPING * s[0] ** 2:
                break
        if not trial_cost <= cost:  # NaN too
            predicted = float(np.sum(gr**2 / lam)) / cost if cost > 0 else np.inf  # relative to the cost
            if any_ok and predicted <= cost_rtol:
                return SolveResult(state, ev, cost, it, "converged",
                                   f"no step lowers the cost and the Gauss-Newton model predicts a reduction of "
                                   f"{predicted:.1e} of it, below {cost_rtol:g}: a minimum")
            if any_ok:
                return SolveResult(state, ev, cost, it, "damping_limit",
                                   f"no step lowered the cost up to the damping limit ({LM_MAX_DAMPING:g} times the "
                                   "largest eigenvalue) while the Gauss-Newton model still predicted a reduction "
                                   f"of {predicted:.1e} of the cost")
            return SolveResult(state, ev, cost, it, "step_failed_kinematics",
                               "every trial step left the workspace (forward kinematics failed for some pose), "
                               "down to the smallest step")
        state, ev, cost = trial, ev_trial, trial_cost
        if callback:
            callback(state, ev)
    return SolveResult(state, ev, cost, max_iter, "iteration_limit",
                       f"stopped after max_iter = {max_iter} iterations without converging")


def gauss_newton(eqs: NormalEquations, state, ev, weights, *, max_iter: int = MAX_ITER, tol: float = EQ31_TOL,
                 rank_tol: float = RANK_RTOL, callback=None) -> SolveResult:
    """The paper's iterative least squares (Eq. 30) from ``state``, stopped by Eq. 31: no parameter
    changed by more than ``tol`` (SI) in the last step. ``callback`` as in :func:`levenberg_marquardt`."""
    cost = eqs.cost(state, ev, weights)
    for it in range(max_iter):
        _, Vr, lam, gr = _subspace_step(eqs, state, ev, weights, rank_tol)
        dy = eqs.correction(Vr @ (gr / lam))
        trial = eqs.spec.apply(state, dy)
        ev_trial = eqs.residuals.evaluate(trial, ev)
        if not ev_trial.ok.all():
            raise IdentificationError(
                "the paper's Gauss-Newton iteration left the workspace (forward kinematics failed); use method 'lm'")
        state, ev, cost = trial, ev_trial, eqs.cost(trial, ev_trial, weights)
        if callback:
            callback(state, ev)
        if np.max(np.abs(dy)) <= tol:  # Eq. 31
            return SolveResult(state, ev, cost, it + 1, "converged",
                               f"Eq. 31: no parameter changed by more than tol = {tol:g} in the last step")
    return SolveResult(state, ev, cost, max_iter, "iteration_limit",
                       f"stopped after max_iter = {max_iter} iterations without converging")
