"""The :class:`Calibrator` estimator: its settings, the fit as a few steps, the results as attributes.

``fit`` builds the problem (:mod:`.problem`), aligns the frames for a good start (:mod:`.gauge`),
scales the normal equations (:mod:`.normal`), iterates (:mod:`.solvers`, inside the robust loop of
:mod:`.robust`), fixes the gauge and computes the uncertainty (:mod:`.uncertainty`). All solver
state lives in those calls: a fitted calibrator holds only its settings and results.
"""

from __future__ import annotations

import inspect

import numpy as np

from ..errors import IdentificationError, KinematicsError
from ..frames import position_orientation_errors
from ..information import RANK_RTOL
from ..kinematics import blas_single_threaded, forward_kinematics
from ..measurements import PointMeasurements, PoseMeasurements
from ..model import Hexapod
from ..parameters import SESSION_KINDS
from ..residuals import ResidualSummary
from ..target_frame import express_in_cad_frame
from .gauge import align_frames
from .normal import NormalEquations, weighted_cost
from .prior import GaussianPrior
from .problem import Problem, build_problem
from .robust import LOSSES, robust_fit
from .solvers import EQ31_TOL, MAX_ITER, gauss_newton, levenberg_marquardt
from .uncertainty import analyse, tool_covariance

__all__ = ["Calibrator", "prediction_errors"]

_CHOICES = {"method": ("lm", "paper"), "gauge": ("nominal", "none"), "formulation": ("forward", "implicit"),
            "targets_route": ("direct", "registration"), "loss": LOSSES, "targets_frame": ("gauge", "cad")}
_PER_SESSION = ("world_base", "offsets")


def prediction_errors(model: Hexapod, data: PoseMeasurements, initial=None) -> tuple[ResidualSummary, object]:
    """Position and orientation errors of the model's predictions for ``data``.

    Returns the summary and the :class:`~hexcal.kinematics.FKResult`; poses whose forward
    kinematics did not converge are reported as a :class:`~hexcal.errors.KinematicsError`.
    """
    fk = forward_kinematics(model, data.readings, initial, conditions=data.conditions)
    if not fk.all_converged:
        bad = [data.ids[i] for i in np.flatnonzero(~fk.converged)]
        raise KinematicsError(f"forward kinematics did not converge for pose ids {', '.join(bad[:10])}")
    return ResidualSummary(*position_orientation_errors(fk.poses, data.poses)), fk


def check_settings(cal: "Calibrator") -> None:
    """Reject settings a fit cannot use, naming the setting."""
    for name, allowed in _CHOICES.items():
        if getattr(cal, name) not in allowed:
            raise IdentificationError(f"{name}: expected {' or '.join(map(repr, allowed))}, got {getattr(cal, name)!r}")
    positive = ("sigma_position", "sigma_orientation", "tol", "rank_tol")
    for name in positive + (("sigma_point",) if cal.sigma_point is not None else ()):
        v = getattr(cal, name)
        if not (np.isfinite(v) and v > 0):
            raise IdentificationError(f"{name} must be a positive number, got {v!r}")
    if int(cal.max_iter) < 1:
        raise IdentificationError(f"max_iter must be at least 1, got {cal.max_iter!r}")
    bad = [k for k in cal.per_session if k not in SESSION_KINDS]
    if bad:
        raise IdentificationError(f"per_session: expected some of {', '.join(map(repr, SESSION_KINDS))}, "
                                  f"got {bad[0]!r}")
    if not (np.isfinite(cal.sigma_leg) and cal.sigma_leg >= 0):
        raise IdentificationError(f"sigma_leg must be zero or positive, got {cal.sigma_leg!r}")
    if not 0 < cal.outlier_level < 0.5:
        raise IdentificationError(f"outlier_level must be in (0, 0.5), got {cal.outlier_level!r}")
    if cal.targets_frame == "cad" and cal.targets is None:
        raise IdentificationError("targets_frame 'cad' needs the CAD positions of the targets (targets=)")
    if cal.prior is not None and not isinstance(cal.prior, GaussianPrior):
        raise IdentificationError(f"prior: expected a GaussianPrior or None, got {type(cal.prior).__name__}")


def _history_entry(iteration: int, summary: ResidualSummary) -> dict:
    return {"iteration": iteration, "rmspe": summary.rms_position, "rmsoe": summary.rms_orientation,
            "rmsle": summary.rms_legs}


def _aligned_start(problem: Problem, weights):
    """The start state and residuals: the nominal, or its closed-form frame alignment
    (:func:`align_frames`) when that lowers the cost; and the alignment's residuals (or None)."""
    state, ev = problem.start, problem.start_eval
    frames = np.array([n.startswith(("world_base.", "platform_tool.")) for n in problem.spec.names])
    if problem.points or problem.fixed[frames].any():
        return state, ev, None
    fk = forward_kinematics(state.model, problem.data.readings, conditions=problem.data.conditions)
    if not fk.all_converged:
        return state, ev, None
    aligned = state.replace(model=align_frames(state.model, problem.data, fk.platform))
    ev_aligned = problem.residuals.evaluate(aligned, ev)
    cost = weighted_cost(problem.residuals, ev_aligned, weights) if ev_aligned.ok.all() else np.inf
    if cost < weighted_cost(problem.residuals, ev, weights):
        return aligned, ev_aligned, problem.residuals.summary(aligned, ev_aligned)
    return state, ev, None


def _express_targets(cal: "Calibrator", problem: Problem) -> None:
    """The target names, the registered constellation as the targets (registration route), and
    the CAD-aligned frame (``targets_frame="cad"``) of a fitted ``cal``."""
    reg = cal.registration_
    cal.target_names_ = reg.names if reg is not None else (problem.data.targets if problem.points else ())
    if reg is not None:  # the constellation is the frame {D} of the registered poses
        cal.targets_ = reg.targets
        cal.state_ = cal.state_.replace(targets=reg.targets)
    cal.target_frame_ = express_in_cad_frame(cal, cal.targets) if cal.targets_frame == "cad" else None


def _record_problem(cal: "Calibrator", problem: Problem) -> None:
    """The attributes of ``cal`` that the problem fixes before any iteration: parameters, fixed
    mask, sessions, pose ids, residual kind, excluded poses and the registration."""
    cal.spec_, cal.names_, cal.fixed_ = problem.spec, problem.spec.names, problem.fixed
    cal.sessions_ = problem.sessions
    cal.ids_, cal.kind_, cal.excluded_ = problem.data.ids, problem.residuals.kind, problem.excluded
    cal.registration_ = problem.registration


def _record_solution(cal: "Calibrator", problem: Problem, eqs: NormalEquations, state, ev, weights) -> None:
    """Gauge, rank, covariance and identifiability at the solution, as attributes of ``cal``."""
    u = analyse(problem, eqs, state, ev, weights, gauge=cal.gauge, rank_tol=cal.rank_tol)
    state, ev, dec, spec, nominal = u.state, u.evaluation, u.decomposition, problem.spec, problem.start
    cal.state_, cal.model_, cal.targets_ = state, state.model, state.targets
    cal.rank_, cal.singular_values_, cal.column_scale_ = dec.rank, dec.singular_values, eqs.scale
    cal.unseen_gauge_, cal.null_space_, cal.unidentifiable_ = u.unseen_gauge, dec.null, u.unidentifiable
    cal.covariance_, cal.identifiable_, cal.std_ = u.covariance, u.identifiable, u.std
    cal.prior_, cal.prior_rank_, cal.prior_determined_ = problem.prior, u.posterior_rank, u.prior_determined
    cal.prior_directions_, cal.prior_gauge_ = u.prior_directions, u.prior_gauge
    cal.n_poses_ = problem.residuals.n
    used = weights[problem.residuals.group] > 0
    cal.dof_ = max(1, int(used.sum()) - dec.rank)
    cal.variance_factor_ = float(weighted_cost(problem.residuals, ev, weights) / cal.dof_)
    cal.nominal_values_ = spec.reference_values(nominal)
    cal.correction_ = spec.difference(nominal, state)
    cal.estimate_values_ = cal.nominal_values_ + cal.correction_
    cal.residuals_after_ = problem.residuals.summary(state, ev)



def _solve(cal: "Calibrator", problem: Problem, eqs: NormalEquations, state, ev, weights):
    """One solve of ``cal``'s method at fixed weights, recording each accepted iteration in
    ``cal.history_`` (and ``cal.n_iter_``) and reporting it to ``cal.progress``."""

    def record(state, ev):
        cal.n_iter_ += 1
        cal.history_.append(_history_entry(cal.n_iter_, problem.residuals.summary(state, ev, brief=True)))
        if cal.progress:
            cal.progress(cal.n_iter_, cal.history_[-1]["rmspe"], cal.history_[-1]["rmsoe"])

    if cal.method == "paper":
        return gauss_newton(eqs, state, ev, weights, max_iter=int(cal.max_iter), tol=cal.tol,
                            rank_tol=cal.rank_tol, callback=record)
    return levenberg_marquardt(eqs, state, ev, weights, max_iter=int(cal.max_iter), rank_tol=cal.rank_tol,
                               callback=record)


class Calibrator:
    """Kinematic calibration from pose, leg or point-target measurements (estimator pattern).

    Parameters
    ----------
    method : {"lm", "paper"}
        Levenberg-Marquardt (default) or the paper's iterative least squares (Gauss-Newton).
    sigma_position : float
        Standard deviation of each measured position coordinate, m (default 1e-5: 10 um,
        laser-tracker class).
    sigma_orientation : float
        Standard deviation of each measured orientation component, rad (default 0.01 deg, a
        6-DoF probe).
    max_iter : int
        Iteration limit of each solve (default 50; the robust loss re-solves up to
        ``REWEIGHT_ROUNDS + FLAG_ROUNDS`` times, see :mod:`hexcal.identification.robust`).
    tol : float
        Eq. 31's epsilon for ``method="paper"``: stop when no parameter changed by more than ``tol``
        (SI units) in the last step (default 1e-10). ``method="lm"`` stops when the Gauss-Newton step
        would change the weighted residuals by less than ``LM_STEP_TOL`` = 1e-6 (a millionth of the
        measurement sigmas; :mod:`hexcal.identification.solvers`).
    rank_tol : float
        A scaled singular value below ``rank_tol`` times the largest one counts as zero (default
        :data:`hexcal.information.RANK_RTOL`, 1e-6).
    gauge : {"nominal", "none"}
        How unobservable rigid motions are fixed (see :mod:`hexcal.identification`).
    fixed : sequence of str
        Parameter names or shell patterns (``"base*"``) held at their nominal values.
    gains : bool or None
        Estimate encoder gains (default: when the model's readings are encoder units).
    align : bool
        Before iterating, re-estimate ``T_B^W`` and ``T_D^A`` in closed form (:func:`align_frames`)
        and start from there when that lowers the residuals (default True; full poses only).
    formulation : {"forward", "implicit"}
        Pose residuals through the forward kinematics, or leg-length residuals of the measured
        poses (inverse kinematics only), for pose measurements.
    sigma_point : float or None
        Standard deviation of each measured target coordinate, m (default ``sigma_position``).
    sigma_leg : float
        Implicit formulation: standard deviation of leg-length noise not explained by the pose
        measurement (reading resolution, leg-model error), m, added to the propagated pose
        covariance (default 0).
    targets_route : {"direct", "registration"}
        How point targets are used (see :mod:`hexcal.identification`); default ``"direct"``.
    targets : dict or None
        Approximate target positions in {D} (name -> (3,), m, e.g. from the CAD model) to start the
        direct route from; default: estimated from the nominal model. With ``targets_frame="cad"``
        they are the CAD positions the result is aligned to.
    targets_frame : {"gauge", "cad"}
        Point targets: report the targets and ``T_D^A`` in the {D} the platform gauge leaves
        (default), or in the frame where the calibrated targets best fit ``targets``
        (:mod:`hexcal.target_frame`; three or more targets).
    per_session : sequence of {"world_base", "offsets", "gains"}
        Nuisance parameters re-estimated per session (default ``world_base`` and ``offsets``;
        ``gains``, opt-in, needs the encoder gains and a spread of strut lengths within each
        session); ignored with one session.
    loss : {"linear", "huber", "cauchy"}
        Least squares (default) or a robust loss on each pose's standardized residual.
    outlier_level : float
        Tail probability of the chi-square test that flags a pose as an outlier (default 1e-3).
    prior : GaussianPrior or None
        Gaussian priors on named parameters, a MAP fit (:mod:`hexcal.identification.prior`).
    progress : callable, optional
        Called as ``progress(iteration, rmspe, rmsoe)`` after each accepted iteration.

    Attributes (after :meth:`fit`)
    ------------------------------
    model_ : Hexapod
        The calibrated model (in the chosen gauge; the reference session's frame and offsets).
    state_ : CalibrationState
        The model plus target positions and per-session shifts.
    targets_ : ndarray, shape (K, 3)
        Target positions in {D}, m (K = 0 without point targets); with the registration route, the
        registered constellation (``state_`` carries it too, so the model predicts the points).
    target_names_ : tuple of str, length K
        The targets' names, in the order of ``targets_``.
    spec_ : ParameterSpec
    names_ : tuple of str, length P
    nominal_values_, estimate_values_ : ndarray, shape (P,)
        Parameter values in the nominal and calibrated models (frame twists relative to nominal).
    correction_ : ndarray, shape (P,)
        ``estimate_values_ - nominal_values_``, the identified error vector y.
    covariance_ : ndarray, shape (P, P)
        Covariance of ``correction_`` in the gauge, SI units.
    std_ : ndarray, shape (P,)
        Standard deviations (posterior ones with a prior); NaN for unidentifiable, 0 for fixed.
    identifiable_ : ndarray of bool, shape (P,)
        Parameters the data identify.
    fixed_ : ndarray of bool, shape (P,)
    rank_ : int
        Rank of the scaled identification Jacobian: what the data determine, whatever the prior.
    prior_rank_ : int
        Rank with the prior's information added (``rank_`` without a prior).
    prior_ : PriorRows
        The prior rows used (free parameters of this fit; empty without a prior).
    prior_determined_ : ndarray of bool, shape (P,)
        Parameters the data cannot identify and the prior determines (``std_`` about the prior's).
    prior_directions_, prior_gauge_ : list of dict, tuple of str
        The directions the data cannot see and the prior fixes (``{"description", "parameters"}``;
        ``unidentifiable_`` lists those neither fixes), and the gauge motions among them.
    singular_values_ : ndarray
        Singular values of the scaled Jacobian of the free parameters, descending.
    unidentifiable_ : list of dict
        The lost directions, each ``{"description", "parameters"}``.
    history_ : list of dict
        ``{iteration, rmspe, rmsoe, rmsle}`` (RMS leg residual; NaN where not measured);
        iteration 0 is the nominal model.
    n_iter_ : int
        Accepted iterations, over every solve (robust reweighting rounds too).
    status_ : str
        Why the (last) solve stopped: ``"converged"``, ``"iteration_limit"``, ``"damping_limit"`` or
        ``"step_failed_kinematics"`` (see :mod:`hexcal.identification.solvers`).
    message_ : str
        The reason, in words.
    converged_ : bool
        ``status_ == "converged"``.
    residuals_before_, residuals_after_ : ResidualSummary
    alignment_ : ResidualSummary or None
        Fit residuals after the closed-form frame alignment, when it was used.
    excluded_ : tuple of str
        Ids of poses left out because forward kinematics did not converge on the nominal model.
    ids_ : tuple of str
        Ids of the poses used in the fit (outliers included, see ``outliers_``).
    sessions_ : tuple of str
        Session labels, the reference first.
    kind_ : {"pose", "legs", "points"}
        The residual type that was fitted.
    standardized_ : ndarray, shape (N,)
        Per pose, the RMS of its whitened residuals in units of the robust residual scale.
    outliers_ : list of dict
        ``{"id", "session", "standardized_residual"}`` of the flagged poses.
    weights_ : ndarray, shape (N,)
        Weight of each pose in the final solve (0 for flagged outliers, else 1).
    residual_scale_ : float
        Robust scale of the whitened residuals (near 1 when the sigmas are right).
    registration_ : Registration or None
        Per-pose rigid-registration fits, with ``targets_route="registration"``.
    target_frame_ : TargetFrame or None
        The alignment to the CAD positions, with ``targets_frame="cad"``.
    variance_factor_ : float
        ``chi^2 / (m - rank)`` of the data's rows at the solution: near 1 when the sigmas are right.
    dof_ : int
        ``m - rank``, the degrees of freedom of ``variance_factor_`` (m residual rows of the poses used).
    null_space_ : ndarray, shape (P, k)
        The directions of the correction the data cannot see (parameter units, SI), gauge included.
    unseen_gauge_ : tuple of str
        The gauge motions (``"base"``, ``"platform"``) among them, whether or not fixed.
    column_scale_ : ndarray, shape (F,)
        Norms of the free parameters' whitened Jacobian columns where the iterations start: the
        scaling in which ``singular_values_`` and the rank are computed.

    Poses that would let the data see the lost directions beyond the gauge:
    :func:`hexcal.planning.suggest_poses`.
    """


    def __init__(
        self,
        *,
        method: str = "lm",
        sigma_position: float = 1e-5,
        sigma_orientation: float = np.radians(0.01),
        max_iter: int = MAX_ITER,
        tol: float = EQ31_TOL,
        rank_tol: float = RANK_RTOL,
        gauge: str = "nominal",
        fixed=(),
        gains: bool | None = None,
        align: bool = True,
        formulation: str = "forward",
        sigma_point: float | None = None,
        sigma_leg: float = 0.0,
        targets_route: str = "direct",
        targets: dict | None = None,
        targets_frame: str = "gauge",
        per_session=_PER_SESSION,
        loss: str = "linear",
        outlier_level: float = 1e-3,
        prior: GaussianPrior | None = None,
        progress=None,
    ):
        self.method = method
        self.sigma_position = sigma_position
        self.sigma_orientation = sigma_orientation
        self.max_iter = max_iter
        self.tol = tol
        self.rank_tol = rank_tol
        self.gauge = gauge
        self.fixed = tuple(fixed)
        self.gains = gains
        self.align = align
        self.formulation = formulation
        self.sigma_point = sigma_point
        self.sigma_leg = sigma_leg
        self.targets_route = targets_route
        self.targets = targets
        self.targets_frame = targets_frame
        self.per_session = tuple(per_session)
        self.loss = loss
        self.outlier_level = outlier_level
        self.prior = prior
        self.progress = progress

    def get_params(self) -> dict:
        """The settings, as keyword arguments of the constructor (``Calibrator(**c.get_params())``
        is an unfitted copy)."""
        names = inspect.signature(Calibrator.__init__).parameters
        return {k: getattr(self, k) for k in names if k != "self"}

    @property
    def converged_(self) -> bool:
        return self.status_ == "converged"

    @blas_single_threaded
    def fit(self, model: Hexapod, data) -> "Calibrator":
        """Calibrate ``model`` (the nominal) on ``data`` (:class:`~hexcal.measurements.PoseMeasurements`
        or :class:`~hexcal.measurements.PointMeasurements`); returns ``self``."""
        check_settings(self)
        if self.targets_frame == "cad" and not isinstance(data, PointMeasurements):
            raise IdentificationError("targets_frame 'cad' needs point-target data")
        problem = build_problem(model, data, self)
        _record_problem(self, problem)
        weights = np.ones(problem.residuals.n)
        self.residuals_before_ = problem.residuals.summary(problem.start, problem.start_eval)
        self.history_ = [_history_entry(0, self.residuals_before_)]
        if self.progress:
            self.progress(0, self.history_[0]["rmspe"], self.history_[0]["rmsoe"])
        state, ev, self.alignment_ = _aligned_start(problem, weights) if self.align else (
            problem.start, problem.start_eval, None)
        # column scaling, fixed for the whole fit: unit-norm columns where the iterations start
        eqs = NormalEquations.rescaled(problem.residuals, problem.spec, problem.free, state, ev, weights,
                                       problem.prior, problem.start)
        self.n_iter_ = 0
        first = _solve(self, problem, eqs, state, ev, weights)
        result, weights, flags = robust_fit(lambda r, w: _solve(self, problem, eqs, r.state, r.evaluation, w),
                                            problem.residuals, first, weights, self.loss, self.outlier_level)
        self.status_, self.message_ = result.status, result.message
        self.weights_, self.residual_scale_, self.standardized_ = weights, flags.scale, flags.standardized
        self.outliers_ = [{"id": problem.data.ids[i], "session": problem.data.sessions[i],
                           "standardized_residual": float(flags.standardized[i])} for i in np.flatnonzero(flags.mask)]
        _record_solution(self, problem, eqs, result.state, result.evaluation, weights)
        _express_targets(self, problem)
        return self

    def predicted_covariance(self, readings: np.ndarray, sessions=None, conditions=None) -> np.ndarray:
        """Predicted covariance ``J Cov J^T`` (``(N, 6, 6)``, body frame of {D}, SI) of the
        calibrated model's tool pose for leg readings ``(N, 6)`` (in the reference session, or
        the given session labels; ``conditions`` the poses' operating conditions): the
        Cramer-Rao floor of the held-out error."""
        return tool_covariance(self.state_, self.spec_, self.covariance_, readings, sessions, conditions)
