"""Compensation: leg commands from the calibrated model, and their round trip through a true machine.

A calibration pays off when the controller uses it. For desired tool poses ``T_D^W`` this module
computes the leg readings the **calibrated** model says will reach them, in closed form (the
inverse kinematics of the full chain ``T_D^W = T_B^W . T_A^B . T_D^A`` is analytic):

* the joint-to-joint lengths ``L_i = ||R a_i + t - b_i||`` of the platform pose
  ``T_A^B = (T_B^W)^-1 . T_D^W . (T_D^A)^-1``;
* the readings ``q_i = (L_i - offset_i - sum of delta_i) / gain_i``: leg offsets, encoder gains
  and the model's terms (:mod:`hexcal.terms`) applied, the terms at the target pose and its
  operating conditions (a payload's leg forces, a temperature);
* the stroke limits ``leg_min <= L_i <= leg_max`` checked per pose and leg, the assembly mode
  always, and the joint angles, leg clearance and singularity margin of the model's ``[limits]``
  when given (:func:`hexcal.workspace.check_poses`, the same checks as planning). Poses out of
  reach are flagged, never clipped: their readings are returned as computed, with ``reachable``
  false and the broken constraints named.

The correction of each pose is the change of the commands against the nominal model's commands
for the same target, so a user sees how much the calibration moves the machine.

With the region a calibration measured (:class:`MeasuredRegion`: the box its poses span and the
range of each operating condition its terms read, from its ``[calibration]`` record), each target
is also placed against it: outside it the model is extrapolated (``extrapolated``); a condition far
outside its range (:meth:`hexcal.terms.ConditionRanges.far`: a temperature in kelvin, an angle in
the wrong unit) is refused (``refused``, not ``reachable``), so that no command comes from a model
fed a wrong condition.

:func:`round_trip` executes commands on a "true" model (forward kinematics, warm-started at the
target) and reports the residual pose errors, the end-to-end proof of a compensation.
:func:`compensation_trial` runs the whole acceptance experiment on a simulated campaign:
the RMS error after compensation against the Cramer-Rao prediction ``J Cov J^T`` and against the
nominal model's commands.

Shapes are batch-first: targets ``(N, 4, 4)``, readings ``(N, 6)``. SI units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import invert, pose_error, twist_from_transform, twist_transform
from .kinematics import forward_kinematics, inverse_kinematics, joint_lengths, platform_pose
from .model import Hexapod
from .parameters import ParameterSpec
from .terms import ConditionRanges, take_conditions
from .workspace import Box, Feasibility, WorkspaceLimits, check_poses

__all__ = [
    "MeasuredRegion",
    "Compensation",
    "compensate",
    "RoundTrip",
    "round_trip",
    "nominal_from_correction",
    "CompensationTrial",
    "compensation_trial",
]


@dataclass(frozen=True)
class MeasuredRegion:
    """What a calibration measured: the box around home its poses span (:meth:`Box.spanned`) and
    the range of each operating condition its terms read (either None when not known, e.g. a
    record written before hexcal kept it)."""

    box: Box | None = None
    conditions: ConditionRanges | None = None


@dataclass(frozen=True, eq=False)
class Compensation:
    """Compensated leg commands for N target poses.

    Attributes
    ----------
    readings : ndarray, shape (N, 6)
        Leg readings (commands) of the calibrated model, as in the measurement file's ``l1 ... l6``:
        metres for length readings, encoder units otherwise. Never clipped; NaN where the target
        was invalid.
    lengths : ndarray, shape (N, 6)
        Joint-to-joint lengths, metres.
    valid : ndarray of bool, shape (N,)
        The target is a finite rigid transform.
    excess : ndarray, shape (N, 6)
        How far each leg is outside its stroke, metres: positive above ``leg_max``, negative below
        ``leg_min``, 0 inside (or when the model has no limits). NaN for invalid targets.
    reachable : ndarray of bool, shape (N,)
        Valid, and every constraint of ``feasibility`` holds.
    feasibility : Feasibility
        Which constraints each platform pose breaks (:func:`hexcal.workspace.check_poses`; invalid
        targets are not marked there).
    platform : ndarray, shape (N, 4, 4)
        The platform poses ``T_A^B`` of the targets (NaN where invalid).
    correction : ndarray, shape (N, 6), or None
        ``readings`` minus the nominal model's readings for the same targets (reading units);
        None when no nominal model was given.
    has_limits : bool
        Whether the model carries stroke limits (otherwise ``reachable`` only means ``valid``).
    outside : ndarray, shape (N, 2)
        How far each platform pose lies outside the measured box (:meth:`Box.excess`: m, rad);
        zeros without a measured box, and for targets that are not reachable.
    condition_excess : dict
        ``{column: (N,)}``: how far each target's condition lies outside its measured range (SI,
        0 inside; :meth:`hexcal.terms.ConditionRanges.excess`), for the columns with a range.
    refused : ndarray of bool, shape (N,)
        Valid, but a condition lies far outside its measured range: not ``reachable`` (whatever the
        strokes say: the commands of a model fed a wrong condition mean nothing).
    extrapolated : ndarray of bool, shape (N,)
        Reachable, and outside the measured box or a condition's range.
    """

    readings: np.ndarray
    lengths: np.ndarray
    valid: np.ndarray
    excess: np.ndarray
    reachable: np.ndarray
    correction: np.ndarray | None
    has_limits: bool
    feasibility: Feasibility
    platform: np.ndarray
    outside: np.ndarray
    condition_excess: dict
    refused: np.ndarray
    extrapolated: np.ndarray

    def __len__(self) -> int:
        return self.readings.shape[0]

    @property
    def correction_size(self) -> np.ndarray | None:
        """Largest absolute command change over the six legs, per pose ``(N,)`` (reading units)."""
        return None if self.correction is None else np.max(np.abs(self.correction), axis=1)


def _valid_targets(T: np.ndarray) -> np.ndarray:
    """Rows of ``(N, 4, 4)`` that are finite rigid transforms (orthonormal rotation, det +1)."""
    finite = np.all(np.isfinite(T.reshape(len(T), 16)), axis=1)
    R = np.where(finite[:, None, None], T[:, :3, :3], np.eye(3))
    orth = np.max(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).reshape(len(T), 9), axis=1) <= 1e-9
    bottom = np.all(np.where(finite[:, None], T[:, 3], [0.0, 0.0, 0.0, 1.0]) == [0.0, 0.0, 0.0, 1.0], axis=1)
    return finite & orth & bottom & (np.linalg.det(R) > 0)


def compensate(model: Hexapod, targets, nominal: Hexapod | None = None,
               limits: WorkspaceLimits | None = None, conditions=None,
               region: MeasuredRegion | None = None) -> Compensation:
    """Leg commands of the calibrated ``model`` for target tool poses ``T_D^W`` ``(N, 4, 4)``.

    Parameters
    ----------
    model : Hexapod
        The calibrated model.
    targets : array_like, shape (N, 4, 4)
        Desired poses of {D} in {W}, SI. Rows that are not finite rigid transforms are flagged
        invalid (NaN readings) rather than raising, so the output keeps row alignment.
    nominal : Hexapod, optional
        The nominal model; when given, the per-pose correction against its commands is reported.
    limits : WorkspaceLimits, optional
        Limits beyond the strokes (the model file's ``[limits]``); the assembly mode is always checked.
    conditions : dict, optional
        Operating conditions ``{column: (N,)}`` of the targets, for the model's terms.
    region : MeasuredRegion, optional
        What the calibration measured: the targets outside it are ``extrapolated``, those with a
        condition far outside its range ``refused``.
    """
    T = np.asarray(targets, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"targets: expected shape (N, 4, 4), got {T.shape}")
    valid = _valid_targets(T)
    T = np.where(valid[:, None, None], T, np.nan)
    platform = platform_pose(model, T, conditions)
    L = joint_lengths(model, platform)
    readings = model.readings_for(L, conditions, platform if model.pose_dependent else None)
    excess = np.zeros_like(L)
    if model.leg_max is not None:
        excess = np.where(L > model.leg_max, L - model.leg_max, excess)
    if model.leg_min is not None:
        excess = np.where(L < model.leg_min, L - model.leg_min, excess)
    excess[~valid] = np.nan
    feas = check_poses(model, limits, platform)
    feas = Feasibility({k: v & valid for k, v in feas.violations.items()})
    reachable = valid & np.all(excess == 0.0, axis=1) & feas.ok
    correction = None if nominal is None else readings - inverse_kinematics(nominal, T, conditions)
    has_limits = model.leg_min is not None or model.leg_max is not None
    region = region or MeasuredRegion()
    over = {} if region.conditions is None else region.conditions.excess(conditions)
    refused = np.zeros(len(T), dtype=bool)
    for c, e in over.items():
        refused |= valid & (e > region.conditions.far(c))
    reachable &= ~refused
    outside = np.zeros((len(T), 2))
    if region.box is not None and reachable.any():
        outside[reachable] = region.box.excess(model, platform[reachable])
    extrapolated = reachable & (np.any(outside > 0, axis=1) | np.logical_or.reduce([e > 0 for e in over.values()],
                                                                                    initial=False))
    return Compensation(readings, L, valid, excess, reachable, correction, has_limits, feas, platform, outside, over,
                        refused, extrapolated)


@dataclass(frozen=True, eq=False)
class RoundTrip:
    """Commands executed on a true machine: the pose it reached against the target.

    Attributes
    ----------
    errors : ndarray, shape (N, 6)
        Body-frame error ``[d, delta]`` from target to reached pose (:func:`hexcal.frames.pose_error`),
        m and rad; NaN where not executed.
    executed : ndarray of bool, shape (N,)
        The row was executed (selected, with finite commands) and the forward kinematics converged.
    poses : ndarray, shape (N, 4, 4)
        Reached ``T_D^W`` (NaN where not executed).
    """

    errors: np.ndarray
    executed: np.ndarray
    poses: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """Position error per pose, metres ``(N,)``."""
        return np.linalg.norm(self.errors[:, :3], axis=1)

    @property
    def orientation(self) -> np.ndarray:
        """Orientation error (rotation angle) per pose, radians ``(N,)``."""
        return np.linalg.norm(self.errors[:, 3:], axis=1)

    def rms(self) -> tuple[float, float]:
        """RMS position (m) and orientation (rad) error over the executed poses."""
        ok = self.executed
        return (float(np.sqrt(np.mean(self.position[ok] ** 2))), float(np.sqrt(np.mean(self.orientation[ok] ** 2))))

    def max(self) -> tuple[float, float]:
        """Largest position (m) and orientation (rad) error over the executed poses."""
        ok = self.executed
        return float(np.max(self.position[ok])), float(np.max(self.orientation[ok]))


def round_trip(truth: Hexapod, targets, readings, execute=None, conditions=None) -> RoundTrip:
    """Execute leg ``readings`` ``(N, 6)`` on the ``truth`` model and compare with ``targets``.

    The forward kinematics starts from the platform pose the truth would need for each target, so
    it converges to the working assembly mode. ``execute`` (bool ``(N,)``) selects the rows to run,
    e.g. the reachable ones; rows with non-finite commands are never run. ``conditions`` are the
    operating conditions ``{column: (N,)}`` under which the truth executes them.
    """
    T = np.asarray(targets, dtype=float)
    q = np.asarray(readings, dtype=float)
    run = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(T.reshape(len(T), 16)), axis=1)
    if execute is not None:
        run &= np.asarray(execute, dtype=bool)
    errors = np.full((len(q), 6), np.nan)
    poses = np.full((len(q), 4, 4), np.nan)
    executed = np.zeros(len(q), dtype=bool)
    idx = np.flatnonzero(run)
    if idx.size:
        fk = forward_kinematics(truth, q[idx], platform_pose(truth, T[idx], take_conditions(conditions, idx)),
                                conditions=take_conditions(conditions, idx))
        ok = idx[fk.converged]
        poses[ok] = fk.poses[fk.converged]
        errors[ok] = pose_error(T[ok], poses[ok])
        executed[ok] = True
    return RoundTrip(errors, executed, poses)


def nominal_from_correction(model: Hexapod, spec: ParameterSpec, correction) -> Hexapod:
    """The reference model ``N`` with ``spec.apply(N, correction) == model``: undoes a calibration.

    Additive entries are subtracted; frame twists are undone exactly,
    ``T_ref = T_model . twist_transform(y)^-1``.
    """
    y = np.asarray(correction, dtype=float)
    if y.shape != (spec.size,):
        raise ValueError(f"correction: expected shape ({spec.size},), got {y.shape}")
    undo = -y
    sl = spec.slices()
    for key in ("world_base", "platform_tool"):
        undo[sl[key]] = twist_from_transform(invert(twist_transform(y[sl[key]])))
    return spec.apply(model, undo)


@dataclass(frozen=True, eq=False)
class CompensationTrial:
    """Targets compensated with a calibration and executed on the true machine, against the
    nominal model's commands and the predicted uncertainty.

    Attributes
    ----------
    compensated, nominal : RoundTrip
        The calibrated model's and the nominal model's commands executed on the truth.
    predicted_position, predicted_orientation : ndarray, shape (N,)
        Predicted mean squared position (m^2) and orientation (rad^2) error per pose: the traces of
        the position and orientation blocks of ``J Cov J^T`` at the compensated commands.
    n_unreachable : int
        Targets the calibrated model flagged out of reach (not executed).
    """

    compensated: RoundTrip
    nominal: RoundTrip
    predicted_position: np.ndarray
    predicted_orientation: np.ndarray
    n_unreachable: int

    @property
    def predicted_rms(self) -> tuple[float, float]:
        """Predicted RMS position (m) and orientation (rad) error over the executed targets."""
        ok = self.compensated.executed
        return (
            float(np.sqrt(np.mean(self.predicted_position[ok]))),
            float(np.sqrt(np.mean(self.predicted_orientation[ok]))),
        )

    @property
    def improvement(self) -> tuple[float, float]:
        """RMS error with nominal commands divided by RMS error with compensated commands."""
        (cp, co), (npos, nori) = self.compensated.rms(), self.nominal.rms()
        return npos / cp, nori / co


def compensation_trial(
    nominal: Hexapod,
    truth: Hexapod,
    calibrator,
    rng: np.random.Generator,
    *,
    n: int = 1000,
    translation: float = 0.3,
    rotation: float = np.radians(8.0),
) -> CompensationTrial:
    """Compensate ``n`` random targets with a fitted :class:`~hexcal.identification.Calibrator`,
    execute them on ``truth`` and compare with the nominal commands and the predicted uncertainty.

    Targets are random tool poses in the calibrated model's workspace box around home
    (``translation`` m, ``rotation`` rad, :meth:`hexcal.workspace.Box.random`).
    """
    model = calibrator.model_
    platform = Box(translation, rotation).random(model, n, rng)
    targets = model.world_base @ platform @ model.platform_tool
    comp = compensate(model, targets, nominal)
    executed = round_trip(truth, targets, comp.readings, comp.reachable)
    plain = round_trip(truth, targets, inverse_kinematics(nominal, targets), executed.executed)
    pred_p = np.full(n, np.nan)
    pred_o = np.full(n, np.nan)
    ok = executed.executed
    cov = calibrator.predicted_covariance(comp.readings[ok])
    pred_p[ok] = np.trace(cov[:, :3, :3], axis1=1, axis2=2)
    pred_o[ok] = np.trace(cov[:, 3:, 3:], axis1=1, axis2=2)
    return CompensationTrial(executed, plain, pred_p, pred_o, int(np.sum(~comp.reachable)))
