"""The calibration problem: which residuals, which parameters, which poses, where to start.

:func:`build_problem` turns a nominal model, measurements and the calibrator's settings into a
:class:`Problem`: the residual type (:mod:`hexcal.residuals`) with its noise model, the parameter
layout with its fixed mask, the session labels, the nominal start and the poses left out because
the nominal model cannot assemble them. Point data go through the rigid registration first with
``targets_route="registration"``. Every input it rejects raises an
:class:`~hexcal.errors.IdentificationError` with a one-line reason.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass

import numpy as np

from ..errors import IdentificationError, TooFewPoses
from ..frames import invert
from ..kinematics import forward_kinematics
from ..measurements import PointMeasurements, session_labels
from ..model import Hexapod
from ..parameters import CalibrationState, ParameterSpec
from ..registration import register_points
from ..residuals import Evaluation, LegResiduals, PointResiduals, PoseResiduals
from .gauge import gauge_directions
from .prior import PriorRows

__all__ = ["MIN_TARGET_POSES", "SPREAD_RTOL", "Problem", "build_problem", "parameter_spec", "check_gain_spread",
           "check_points"]

#: A target must be seen in at least this many poses to be calibrated.
MIN_TARGET_POSES = 3

#: Readings whose range within a session is below this fraction of their size count as constant.
SPREAD_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class Problem:
    """What a fit minimises, and where it starts.

    Attributes
    ----------
    residuals : PoseResiduals, LegResiduals or PointResiduals
        The whitened residuals of the usable poses (``residuals.n`` poses).
    data : PoseMeasurements or PointMeasurements
        The usable poses (registered poses with ``targets_route="registration"``).
    spec : ParameterSpec
    fixed : ndarray of bool, shape (P,)
        Parameters held at their nominal values.
    sessions : tuple of str
        Session labels, the reference first.
    start : CalibrationState
        The nominal state (targets at their starting positions).
    start_eval : Evaluation
        The residuals at ``start``.
    excluded : tuple of str
        Ids of poses left out: forward kinematics did not converge on the nominal model.
    registration : Registration or None
    prior : PriorRows
        The prior's rows on the free parameters (empty without a prior).
    """

    residuals: object
    data: object
    spec: ParameterSpec
    fixed: np.ndarray
    sessions: tuple
    start: CalibrationState
    start_eval: Evaluation
    excluded: tuple
    registration: object = None
    prior: PriorRows = None

    @property
    def free(self) -> np.ndarray:
        return ~self.fixed

    @property
    def points(self) -> bool:
        return isinstance(self.data, PointMeasurements)


def check_points(data: PointMeasurements, min_poses: int = MIN_TARGET_POSES) -> None:
    """Reject point data a calibration cannot use: a target seen in fewer than ``min_poses`` poses
    (its three coordinates would be fitted to its own points), or a pose with no observation."""
    counts = data.counts()
    few = [data.targets[k] for k in np.flatnonzero(counts < min_poses)]
    if few:
        k = data.targets.index(few[0])
        raise IdentificationError(
            f"target {few[0]!r} is seen in {counts[k]} pose{'s' if counts[k] != 1 else ''}: each target must be seen "
            f"in at least {min_poses} poses to be calibrated (drop it, or measure it in more poses)"
        )
    seen = np.bincount(data.pose_index, minlength=len(data))
    empty = [data.ids[i] for i in np.flatnonzero(seen == 0)]
    if empty:
        raise IdentificationError(f"pose {empty[0]!r} has leg readings but no measured target")


def _residuals(data, labels, settings):
    if isinstance(data, PointMeasurements):
        return PointResiduals(data, labels, settings.sigma_point or settings.sigma_position)
    if settings.formulation == "implicit":
        return LegResiduals(data, labels, settings.sigma_position, settings.sigma_orientation, settings.sigma_leg)
    return PoseResiduals(data, labels, settings.sigma_position, settings.sigma_orientation)


def _initial_targets(model: Hexapod, data: PointMeasurements, labels, given) -> np.ndarray:
    """Target positions to start from: the ``given`` ones (name -> (3,)), or the mean of each
    target's measured points seen from the nominal tool poses."""
    if given is not None:
        missing = [k for k in data.targets if k not in given]
        if missing:
            raise IdentificationError(f"targets: no starting position for target {missing[0]!r}")
        return np.array([np.asarray(given[k], dtype=float).reshape(3) for k in data.targets])
    state = CalibrationState(model, np.zeros((len(data.targets), 3)), labels)
    fk = forward_kinematics(model, data.readings, conditions=data.conditions)
    T = invert(fk.poses[data.pose_index])
    local = np.einsum("nij,nj->ni", T[:, :3, :3], data.points) + T[:, :3, 3]
    ok = fk.converged[data.pose_index]
    out = np.zeros((len(data.targets), 3))
    for k in range(len(data.targets)):
        sel = ok & (data.target_index == k)
        out[k] = local[sel].mean(axis=0) if sel.any() else 0.0
    return state.targets + out


def check_gain_spread(data, labels) -> None:
    """Per-session gains need each leg's readings to vary within each session: a gain and an
    offset of one session are told apart only by a spread of strut lengths. Constant readings
    raise; a small spread is left to the rank analysis and shows as a large standard deviation."""
    sess = np.asarray(data.sessions)
    for s in labels:
        q = data.readings[sess == s]
        span = np.ptp(q, axis=0)
        flat = np.flatnonzero(span <= SPREAD_RTOL * np.maximum(1.0, np.abs(q).max(axis=0)))
        if flat.size:
            i = flat[0]
            raise IdentificationError(
                f"per_session 'gains': leg {i + 1} reads {q[0, i]:g} in all {len(q)} poses of session {s!r}, so its "
                "gain cannot be told from its offset there: measure a spread of strut lengths in every session, "
                "or leave 'gains' out of per_session")


def parameter_spec(model: Hexapod, data, settings) -> ParameterSpec:
    """The parameters a fit of ``model`` on ``data`` with ``settings`` (a
    :class:`~hexcal.identification.Calibrator`) estimates, as :func:`build_problem` lays them out."""
    labels = session_labels(data.sessions)
    gains = model.readings == "encoder" if settings.gains is None else settings.gains
    direct = isinstance(data, PointMeasurements) and settings.targets_route == "direct"
    return ParameterSpec.for_model(model, gains=gains, targets=data.targets if direct else (), sessions=labels,
                                   per_session=settings.per_session if len(labels) > 1 else ())


def _layout(model: Hexapod, data, settings):
    """Sessions, parameters, fixed mask and nominal state of the poses in ``data``."""
    points = isinstance(data, PointMeasurements)
    labels = session_labels(data.sessions)
    per_session = settings.per_session if len(labels) > 1 else ()
    gains = model.readings == "encoder" if settings.gains is None else settings.gains
    if "gains" in settings.per_session and gains:
        check_gain_spread(data, labels)
    if "gains" in per_session and not gains:
        raise IdentificationError("per_session 'gains': the encoder gains are not calibration parameters here "
                                  "(the model's leg readings are lengths, or gains are turned off)")
    spec = parameter_spec(model, data, settings)
    fixed = np.array([any(fnmatch.fnmatchcase(n, p) for p in settings.fixed) for n in spec.names], dtype=bool)
    unknown = [p for p in settings.fixed if not any(fnmatch.fnmatchcase(n, p) for n in spec.names)]
    if unknown:
        raise IdentificationError(f"fixed: no parameter matches {unknown[0]!r}")
    if points:  # {D} is the frame the targets are given in
        fixed |= np.array([n.startswith("platform_tool.") for n in spec.names])
    if fixed.all():
        raise IdentificationError("fixed: every parameter is fixed, so there is nothing to calibrate")
    targets = _initial_targets(model, data, labels, settings.targets) if points else None
    return labels, spec, fixed, CalibrationState(model, targets, labels)


def _check_size(problem: Problem, model: Hexapod) -> None:
    """Enough equations for the identifiable combinations (the free parameters less the gauge
    motions that touch no fixed parameter, less one per prior row)."""
    free, fixed = problem.free, problem.fixed
    n_gauge = sum(6 for N in gauge_directions(model, problem.spec, problem.start.targets).values()
                  if not N[fixed].any())
    needed = int(free.sum()) - n_gauge - len(problem.prior)
    m = len(problem.start_eval.r)
    if m < needed:
        n, excluded = len(problem.data), problem.excluded
        per = m / max(1, n)
        dropped = (f" ({len(excluded)} more were left out: forward kinematics failed for "
                   f"{', '.join(excluded[:5])}{', ...' if len(excluded) > 5 else ''})" if excluded else "")
        poses = int(np.ceil(needed / per))
        raise TooFewPoses(
            f"{n} usable poses give {m} equations, fewer than the {needed} identifiable "
            f"parameter combinations{' the prior leaves' if len(problem.prior) else ''} need: measure at least "
            f"{poses} poses{dropped}", poses=poses)


def build_problem(model: Hexapod, data, settings) -> Problem:
    """The :class:`Problem` of calibrating ``model`` (the nominal) on ``data``
    (:class:`~hexcal.measurements.PoseMeasurements` or :class:`~hexcal.measurements.PointMeasurements`).

    ``settings`` is a :class:`~hexcal.identification.Calibrator` (its sigmas, ``formulation``,
    ``targets_route``, ``targets``, ``per_session``, ``gains``, ``fixed`` and ``prior`` are used)."""
    registration = None
    if isinstance(data, PointMeasurements):
        check_points(data)
        if settings.targets_route == "registration":
            fk = forward_kinematics(model, data.readings, conditions=data.conditions)
            registration = register_points(data, settings.sigma_point or settings.sigma_position,
                                           fk.poses if fk.all_converged else None)
            data = registration.measurements
    labels, spec, fixed, state = _layout(model, data, settings)
    residuals = _residuals(data, labels, settings)
    ev = residuals.evaluate(state)
    excluded = tuple(data.ids[i] for i in np.flatnonzero(~ev.ok))
    if excluded:
        data = data.subset(ev.ok)
        if len(data) == 0:
            raise IdentificationError(
                "no measured pose could be assembled by the nominal model (forward kinematics failed for every "
                "pose): check the leg readings' units and the model's geometry")
        labels, spec, fixed, state = _layout(model, data, settings)  # a session may have lost every pose
        residuals = _residuals(data, labels, settings)
        ev = residuals.evaluate(state)
    prior = PriorRows.resolve(getattr(settings, "prior", None), spec, state, ~fixed)
    problem = Problem(residuals, data, spec, fixed, labels, state, ev, excluded, registration, prior)
    _check_size(problem, model)
    return problem
