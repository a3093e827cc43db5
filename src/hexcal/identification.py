"""Identification: the calibrator, identifiability, gauge and covariance.

The calibrator fits a parameter correction ``y`` (see :mod:`hexcal.parameters`) to full-pose
measurements by minimising the weighted pose residuals of the paper's Eq. 29,
``sum_k || W (x_k - J_k dy) ||^2``, iteratively:

* ``method="lm"`` (default): Levenberg-Marquardt;
* ``method="paper"``: the paper's iterative least squares (Gauss-Newton), stopped by Eq. 31,
  ``|y^(k) - y^(k-1)| <= eps`` for every entry.

Both work in the *identifiable subspace*. The Jacobian's columns are scaled to unit norm (so
units do not matter), the rank is decided from the scaled singular values, and each step is
taken with the truncated pseudo-inverse: the solver never moves along unobservable directions.
The paper's 54 parameters have 42 identifiable combinations with full-pose data; the 12 lost ones
are rigid motions of {B} against the base joints and of {D} against the platform joints.

Gauge (``gauge="nominal"``, default): after the fit, the base joints are re-expressed so that
their best rigid fit onto the nominal base joints is the identity, and likewise the platform
joints; ``T_B^W`` and ``T_D^A`` absorb the rigid motions. Predictions are unchanged, and every
reported parameter is then meaningful, with a standard deviation from the covariance
``(J^T S^-1 J)^+`` projected into the gauge. ``gauge="none"`` keeps the minimum-norm solution.

Measurement types (see :mod:`hexcal.residuals` and ``docs/measurements.md``):

* :class:`~hexcal.measurements.PoseMeasurements` with ``formulation="forward"`` (default, pose
  residuals through the forward kinematics) or ``"implicit"`` (leg-length residuals of the
  measured poses, no forward kinematics in the loop, weighted by the propagated pose covariance);
* :class:`~hexcal.measurements.PointMeasurements` (laser-tracker targets): with
  ``targets_route="direct"`` (default) the target coordinates in {D} are parameters and the
  point residuals are fitted directly; ``"registration"`` first fits a pose per measurement by
  rigid registration of the targets (three or more per pose) and then calibrates on those poses.
  With targets, ``T_D^A`` is held at its nominal value ({D} is the frame the target coordinates
  are given in) and the platform gauge moves the targets with the platform joints.

Sessions: poses carry a session label; ``per_session`` chooses which nuisance parameters
(``"world_base"``: tracker placement, ``"offsets"``: homing) are re-estimated per session, the
geometry being shared. Robust loss (``loss="huber"`` or ``"cauchy"``): iteratively reweighted
least squares by pose around the LM solve; poses whose standardized residual exceeds the
``outlier_level`` quantile are flagged (``outliers_``) and left out of the final solve, so the
estimate and its covariance are those of the clean poses.
"""

from __future__ import annotations

import fnmatch

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from .errors import IdentificationError, KinematicsError
from .frames import adjoint_inverse, invert, make_transform, position_orientation_errors, skew
from .information import RANK_RTOL, rank_split, sigma_weights
from .jacobian import pose_jacobian
from .kinematics import blas_single_threaded, forward_kinematics, inverse_kinematics
from .measurements import PointMeasurements, PoseMeasurements, session_labels
from .model import Hexapod
from .parameters import CalibrationState, ParameterSpec
from .residuals import LegResiduals, PointResiduals, PoseResiduals, ResidualSummary, session_index, tool_jacobian
from .simulation import workspace_poses
from .target_frame import express_in_cad_frame

__all__ = ["Calibrator", "ResidualSummary", "prediction_errors", "gauge_directions", "align_frames", "check_points", "CHUNK"]

CHUNK = 4096  # poses per block when assembling normal equations (bounds memory)


def prediction_errors(model: Hexapod, data: PoseMeasurements, initial=None) -> tuple[ResidualSummary, object]:
    """Position and orientation errors of the model's predictions for ``data``.

    Returns the summary and the :class:`~hexcal.kinematics.FKResult`; poses whose forward
    kinematics did not converge are reported as a :class:`~hexcal.errors.KinematicsError`.
    """
    fk = forward_kinematics(model, data.readings, initial)
    if not fk.all_converged:
        bad = [data.ids[i] for i in np.flatnonzero(~fk.converged)]
        raise KinematicsError(f"forward kinematics did not converge for pose ids {', '.join(bad[:10])}")
    return ResidualSummary(*position_orientation_errors(fk.poses, data.poses)), fk


def gauge_directions(model: Hexapod, spec: ParameterSpec, targets: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """First-order gauge motions (``(P, 6)`` each) that change no tool pose.

    ``"base"``: ``T_B^W -> T_B^W G`` with ``b_i -> G^-1 b_i``; ``"platform"``: ``T_D^A -> H^-1 T_D^A``
    with ``a_i -> H^-1 a_i``. Columns are the twists of G (or H): x, y, z, rx, ry, rz. When ``spec``
    has point targets (positions ``targets`` ``(K, 3)`` in {D}), the platform motion moves the
    targets, ``p_k -> T_A^D H^-1 T_D^A p_k``, instead of ``T_D^A``.
    """
    sl = spec.slices()
    out = {}
    legs = np.arange(sl["legs"].start, sl["legs"].stop).reshape(6, 7)

    def moved(points):
        """``(n, 3, 6)``: points move by ``-(v + w x p) = [-I, [p]x] [v; w]`` under the twist [v; w]."""
        return np.concatenate([np.broadcast_to(-np.eye(3), (len(points), 3, 3)), skew(points)], axis=2)

    for key, joints, cols in (("base", model.base_joints, legs[:, 4:7]), ("platform", model.platform_joints, legs[:, 1:4])):
        N = np.zeros((spec.size, 6))
        N[cols] = moved(joints)
        if key == "base":
            N[sl["world_base"], :] = np.eye(6)
        elif "targets" in sl:
            R, t = model.platform_tool[:3, :3], model.platform_tool[:3, 3]
            q = np.asarray(targets).reshape(-1, 3) @ R.T + t
            cols_t = np.arange(sl["targets"].start, sl["targets"].stop).reshape(-1, 3)
            N[cols_t] = R.T @ moved(q)  # back in {D}
        else:
            N[sl["platform_tool"], :] = -adjoint_inverse(model.platform_tool)
        out[key] = N
    return out


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def align_frames(model: Hexapod, data: PoseMeasurements, platform: np.ndarray, iterations: int = 20) -> Hexapod:
    """The model with ``T_B^W`` and ``T_D^A`` re-estimated in closed form, joints kept.

    Solves ``T_meas,k ~ W . A_k . V`` for W (world_base) and V (platform_tool), with ``A_k`` the
    model's platform poses ``(N, 4, 4)``, by alternating rotation fits (nearest rotation to
    the summed correlations) and one linear least-squares solve for the two translations. This
    puts the start of the iterative fit near the solution even when the instrument frame is far
    from the base frame (a tracker or mocap placed anywhere).
    """
    Ra, ta = platform[:, :3, :3], platform[:, :3, 3]
    Rm, tm = data.poses[:, :3, :3], data.poses[:, :3, 3]
    RV = model.platform_tool[:3, :3]
    # K[i, j, k, l] = sum_n Rm[n, i, j] Ra[n, k, l], once: each alternation is then O(1) in n
    K = (Rm.reshape(-1, 9).T @ Ra.reshape(-1, 9)).reshape(3, 3, 3, 3)
    for _ in range(iterations):
        RW = _nearest_rotation(np.einsum("ijkl,lj->ik", K, RV))  # sum_n Rm (Ra RV)^T
        RV = _nearest_rotation(np.einsum("lkji,lj->ik", K, RW))  # sum_n (RW Ra)^T Rm
    # t_m = RW (Ra p_V + t_a) + t_W: linear in (t_W, p_V)
    n = len(data)
    A = np.zeros((3 * n, 6))
    A[:, :3] = np.tile(np.eye(3), (n, 1))
    A[:, 3:] = (RW @ Ra).reshape(3 * n, 3)
    b = (tm - ta @ RW.T).ravel()
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    return model.replace(world_base=make_transform(RW, sol[:3]), platform_tool=make_transform(RV, sol[3:]))


def _rigid_fit(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares rigid transform ``G`` (4, 4) with ``G @ source_i ~ target_i`` (Kabsch)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    rot, _ = Rotation.align_vectors(target - ct, source - cs)
    R = rot.as_matrix()
    return make_transform(R, ct - R @ cs)


def _gauge_constraints(nominal: Hexapod, spec: ParameterSpec, which: list[str]) -> np.ndarray:
    """Rows ``C`` of the linearised gauge conditions ``C y = 0``: the joint corrections have no
    rigid part (sum of corrections and sum of moments about the nominal centroid vanish)."""
    sl = spec.slices()
    legs = np.arange(sl["legs"].start, sl["legs"].stop).reshape(6, 7)
    rows = []
    for key in which:
        joints = nominal.base_joints if key == "base" else nominal.platform_joints
        cols = legs[:, 4:7] if key == "base" else legs[:, 1:4]
        centred = joints - joints.mean(axis=0)
        C = np.zeros((6, spec.size))
        for i in range(6):
            C[:3, cols[i]] = np.eye(3)
            C[3:, cols[i]] = np.cross(np.eye(3), centred[i])  # e_k . (p x dp) = (e_k x p) . dp
        rows.append(C)
    return np.vstack(rows) if rows else np.zeros((0, spec.size))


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
        Iteration limit (default 50).
    tol : float
        Eq. 31's epsilon for ``method="paper"``: stop when no parameter changed by more than ``tol``
        (SI units) in the last step (default 1e-10). ``method="lm"`` stops when the Gauss-Newton step
        would change the weighted residuals by less than 1e-6 (a millionth of the measurement sigmas).
    rank_tol : float
        A scaled singular value below ``rank_tol`` times the largest one counts as zero (default 1e-6).
    gauge : {"nominal", "none"}
        How unobservable rigid motions are fixed (see the module docstring).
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
        How point targets are used (see the module docstring); default ``"direct"``.
    targets : dict or None
        Approximate target positions in {D} (name -> (3,), m, e.g. from the CAD model) to start the
        direct route from; default: estimated from the nominal model. With ``targets_frame="cad"``
        they are the CAD positions the result is aligned to.
    targets_frame : {"gauge", "cad"}
        Point targets: report the targets and ``T_D^A`` in the {D} the platform gauge leaves
        (default), or in the frame where the calibrated targets best fit ``targets``
        (:mod:`hexcal.target_frame`; three or more targets).
    per_session : sequence of {"world_base", "offsets"}
        Nuisance parameters re-estimated per session (default both); ignored with one session.
    loss : {"linear", "huber", "cauchy"}
        Least squares (default) or a robust loss on each pose's standardized residual.
    outlier_level : float
        Tail probability of the chi-square test that flags a pose as an outlier (default 1e-3).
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
        Standard deviations; NaN for unidentifiable parameters, 0 for fixed ones.
    identifiable_ : ndarray of bool, shape (P,)
    fixed_ : ndarray of bool, shape (P,)
    rank_ : int
        Rank of the scaled identification Jacobian.
    singular_values_ : ndarray
        Singular values of the scaled Jacobian of the free parameters, descending.
    unidentifiable_ : list of dict
        The lost directions, each ``{"description", "parameters"}``.
    history_ : list of dict
        ``{iteration, rmspe, rmsoe, rmsle}`` (RMS leg residual; NaN where not measured);
        iteration 0 is the nominal model.
    n_iter_ : int
    converged_ : bool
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
        ``chi^2 / (m - rank)`` at the solution: near 1 when the sigmas are right.
    """

    def __init__(
        self,
        *,
        method: str = "lm",
        sigma_position: float = 1e-5,
        sigma_orientation: float = np.radians(0.01),
        max_iter: int = 50,
        tol: float = 1e-10,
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
        per_session=("world_base", "offsets"),
        loss: str = "linear",
        outlier_level: float = 1e-3,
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
        self.progress = progress

    # -- validation -------------------------------------------------------------------------
    def _check_settings(self):
        choices = {"method": ("lm", "paper"), "gauge": ("nominal", "none"), "formulation": ("forward", "implicit"),
                   "targets_route": ("direct", "registration"), "loss": ("linear", "huber", "cauchy"),
                   "targets_frame": ("gauge", "cad")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise IdentificationError(f"{name}: expected {' or '.join(map(repr, allowed))}, got {getattr(self, name)!r}")
        for name in ("sigma_position", "sigma_orientation", "tol", "rank_tol") + (("sigma_point",) if self.sigma_point is not None else ()):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise IdentificationError(f"{name} must be a positive number, got {v!r}")
        if int(self.max_iter) < 1:
            raise IdentificationError(f"max_iter must be at least 1, got {self.max_iter!r}")
        bad = [k for k in self.per_session if k not in ("world_base", "offsets")]
        if bad:
            raise IdentificationError(f"per_session: expected 'world_base' and/or 'offsets', got {bad[0]!r}")
        if not (np.isfinite(self.sigma_leg) and self.sigma_leg >= 0):
            raise IdentificationError(f"sigma_leg must be zero or positive, got {self.sigma_leg!r}")
        if not 0 < self.outlier_level < 0.5:
            raise IdentificationError(f"outlier_level must be in (0, 0.5), got {self.outlier_level!r}")
        if self.targets_frame == "cad" and self.targets is None:
            raise IdentificationError("targets_frame 'cad' needs the CAD positions of the targets (targets=)")

    # -- linear algebra ---------------------------------------------------------------------
    def _weights(self) -> np.ndarray:
        return sigma_weights(self.sigma_position, self.sigma_orientation)

    def _normal_equations(self, problem, state, ev, free, scale, weights):
        """``A = Js^T Js`` and ``g = Js^T r`` of the whitened, column-scaled Jacobian ``Js`` of the
        free parameters (rows weighted by their pose's robust weight), in blocks of :data:`CHUNK` poses.

        The last result is kept: the solver's final iteration and the covariance share it."""
        cached = getattr(self, "_normal_cache", None)
        if cached is not None and cached[0] is state and cached[1] is weights and cached[2] is scale:
            return cached[3], cached[4]
        P = int(free.sum())
        A = np.zeros((P, P))
        g = np.zeros(P)
        for s in range(0, problem.n, CHUNK):
            rows = problem.rows(s, s + CHUNK)
            sw = np.sqrt(weights[problem.group[rows]])
            J = problem.jacobian(self.spec_, state, ev, s, s + CHUNK)
            J = J if free.all() else J[:, free]
            J *= sw[:, None] / scale  # a fresh array: scaled in place
            A += J.T @ J
            g += J.T @ (ev.r[rows] * sw)
        self._normal_cache = (state, weights, scale, A, g)
        return A, g

    def _rank_split(self, A):
        return rank_split(A, self.rank_tol)

    @staticmethod
    def _cost(problem, ev, weights) -> float:
        return float(np.sum(weights[problem.group] * ev.r**2))

    # -- fitting ----------------------------------------------------------------------------
    def _problem(self, data, labels):
        if isinstance(data, PointMeasurements):
            return PointResiduals(data, labels, self.sigma_point or self.sigma_position)
        if self.formulation == "implicit":
            return LegResiduals(data, labels, self.sigma_position, self.sigma_orientation, self.sigma_leg)
        return PoseResiduals(data, labels, self.sigma_position, self.sigma_orientation)

    def _initial_targets(self, model, data: PointMeasurements, labels) -> np.ndarray:
        """Target positions to start from: the given ones, or the mean of each target's measured
        points seen from the nominal tool poses."""
        if self.targets is not None:
            missing = [k for k in data.targets if k not in self.targets]
            if missing:
                raise IdentificationError(f"targets: no starting position for target {missing[0]!r}")
            return np.array([np.asarray(self.targets[k], dtype=float).reshape(3) for k in data.targets])
        state = CalibrationState(model, np.zeros((len(data.targets), 3)), labels)
        fk = forward_kinematics(model, data.readings)
        T = invert(fk.poses[data.pose_index])
        local = np.einsum("nij,nj->ni", T[:, :3, :3], data.points) + T[:, :3, 3]
        ok = fk.converged[data.pose_index]
        out = np.zeros((len(data.targets), 3))
        for k in range(len(data.targets)):
            sel = ok & (data.target_index == k)
            out[k] = local[sel].mean(axis=0) if sel.any() else 0.0
        return state.targets + out

    @blas_single_threaded
    def fit(self, model: Hexapod, data) -> "Calibrator":
        """Calibrate ``model`` (the nominal) on ``data`` (:class:`~hexcal.measurements.PoseMeasurements`
        or :class:`~hexcal.measurements.PointMeasurements`); returns ``self``."""
        self._check_settings()
        if self.targets_frame == "cad" and not isinstance(data, PointMeasurements):
            raise IdentificationError("targets_frame 'cad' needs point-target data")
        self.registration_ = None
        if isinstance(data, PointMeasurements):
            check_points(data)
            if self.targets_route == "registration":
                from .registration import register_points

                fk = forward_kinematics(model, data.readings)
                self.registration_ = register_points(
                    data, self.sigma_point or self.sigma_position, fk.poses if fk.all_converged else None)
                data = self.registration_.measurements
        points = isinstance(data, PointMeasurements)

        def setup(data):
            """Sessions, parameters, fixed mask and nominal state of the poses in ``data``."""
            labels = session_labels(data.sessions)
            per_session = self.per_session if len(labels) > 1 else ()
            spec = ParameterSpec.for_model(model, gains=self.gains, targets=data.targets if points else (),
                                           sessions=labels, per_session=per_session)
            fixed = np.array([any(fnmatch.fnmatchcase(n, p) for p in self.fixed) for n in spec.names], dtype=bool)
            unknown = [p for p in self.fixed if not any(fnmatch.fnmatchcase(n, p) for n in spec.names)]
            if unknown:
                raise IdentificationError(f"fixed: no parameter matches {unknown[0]!r}")
            if points:  # {D} is the frame the targets are given in
                fixed |= np.array([n.startswith("platform_tool.") for n in spec.names])
            if fixed.all():
                raise IdentificationError("fixed: every parameter is fixed, so there is nothing to calibrate")
            targets = self._initial_targets(model, data, labels) if points else None
            return labels, spec, fixed, CalibrationState(model, targets, labels)

        labels, spec, fixed, state = setup(data)
        problem = self._problem(data, labels)
        ev = problem.evaluate(state)
        self.excluded_ = tuple(data.ids[i] for i in np.flatnonzero(~ev.ok))
        if self.excluded_:
            data = data.subset(ev.ok)
            if len(data) == 0:
                raise IdentificationError(
                    "no measured pose could be assembled by the nominal model (forward kinematics failed for every "
                    "pose): check the leg readings' units and the model's geometry")
            labels, spec, fixed, state = setup(data)  # a session may have lost every pose
            problem = self._problem(data, labels)
            ev = problem.evaluate(state)
        self.spec_, self.names_, self.sessions_ = spec, spec.names, labels
        free = ~fixed
        self.fixed_ = fixed
        nominal_state = state
        self.ids_, self.kind_ = data.ids, problem.kind
        n_gauge = sum(6 for N in gauge_directions(model, spec, state.targets).values() if np.allclose(N[fixed], 0))
        needed = int(free.sum()) - n_gauge
        m = len(ev.r)
        if m < needed:
            per = m / max(1, len(data))
            dropped = (f" ({len(self.excluded_)} more were left out: forward kinematics failed for "
                       f"{', '.join(self.excluded_[:5])}{', ...' if len(self.excluded_) > 5 else ''})"
                       if self.excluded_ else "")
            raise IdentificationError(
                f"{len(data)} usable poses give {m} equations, fewer than the {needed} identifiable "
                f"parameter combinations need: measure at least {int(np.ceil(needed / per))} poses{dropped}"
            )
        weights = np.ones(problem.n)
        self.residuals_before_ = problem.summary(state, ev)
        history = [self._history_entry(0, self.residuals_before_)]
        if self.progress:
            self.progress(0, history[0]["rmspe"], history[0]["rmsoe"])

        self.alignment_ = None
        frames = np.array([n.startswith(("world_base.", "platform_tool.")) for n in spec.names])
        if self.align and not points and not fixed[frames].any():
            fk = forward_kinematics(model, data.readings)
            if fk.all_converged:
                aligned = state.replace(model=align_frames(model, data, fk.platform))
                ev_aligned = problem.evaluate(aligned, ev)
                if ev_aligned.ok.all() and self._cost(problem, ev_aligned, weights) < self._cost(problem, ev, weights):
                    state, ev = aligned, ev_aligned
                    self.alignment_ = problem.summary(state, ev)

        # column scaling, fixed for the whole fit: unit-norm columns where the iterations start;
        # the unscaled normal equations found on the way serve the first iteration
        A, g = self._normal_equations(problem, state, ev, free, np.ones(int(free.sum())), weights)
        scale = np.sqrt(np.diag(A))
        scale[scale == 0] = 1.0
        self._normal_cache = (state, weights, scale, A / np.outer(scale, scale), g / scale)

        self._it, self._converged = 0, False
        state, ev = self._solve(problem, state, ev, free, scale, weights, history)
        self._flag(problem, ev, weights)
        if self.loss != "linear":
            for _ in range(10):
                new = self._robust_weights(problem, ev)
                if np.max(np.abs(new - weights)) < 0.05:
                    break
                weights = new
                state, ev = self._solve(problem, state, ev, free, scale, weights, history)
            # flag and refit until the flags are those of the fit without the flagged poses
            for _ in range(5):
                self._flag(problem, ev, weights)
                clean = (~self._outlier_mask).astype(float)
                if np.array_equal(clean, weights):
                    break
                weights = clean
                state, ev = self._solve(problem, state, ev, free, scale, weights, history)
        self.weights_ = weights
        self.n_iter_, self.converged_, self.history_ = self._it, self._converged, history
        self._finish(nominal_state, state, ev, problem, free, scale, weights)
        reg = self.registration_
        self.target_names_ = reg.names if reg is not None else (data.targets if points else ())
        if reg is not None:  # the constellation is the frame {D} of the registered poses
            self.targets_ = reg.targets
            self.state_ = self.state_.replace(targets=reg.targets)
        self.target_frame_ = express_in_cad_frame(self, self.targets) if self.targets_frame == "cad" else None
        return self

    def _solve(self, problem, state, ev, free, scale, weights, history):
        """Levenberg-Marquardt (or Gauss-Newton) iterations at fixed robust weights."""
        spec = self.spec_
        cost = self._cost(problem, ev, weights)
        damping = None
        self._converged = False
        limit = self._it + self.max_iter  # each solve (robust reweighting rounds too) gets max_iter iterations
        while self._it < limit:
            A, g = self._normal_equations(problem, state, ev, free, scale, weights)
            s, V, rank = self._rank_split(A)
            if damping is None:
                damping = 1e-12 * s[0] ** 2 if self.method == "lm" else 0.0
            Vr, lam = V[:, :rank], s[:rank] ** 2
            gr = Vr.T @ g
            if self.method == "lm" and np.sqrt(np.sum(gr**2 / lam)) <= 1e-6:
                # the Gauss-Newton step would move the predictions by less than a millionth of the
                # measurement sigmas: converged (unit-free, and decided before rounding-level steps)
                self._converged = True
                break
            while True:
                z = Vr @ (gr / (lam + damping))
                dy = np.zeros(spec.size)
                dy[free] = z / scale
                trial = spec.apply(state, dy)
                ev_trial = problem.evaluate(trial, ev)
                ok = bool(ev_trial.ok.all())
                trial_cost = self._cost(problem, ev_trial, weights) if ok else np.inf
                if self.method == "paper":
                    if not ok:
                        raise IdentificationError(
                            "the paper's Gauss-Newton iteration left the workspace (forward kinematics failed); "
                            "use method 'lm'"
                        )
                    break
                if trial_cost <= cost:
                    damping = damping / 10.0
                    break
                damping = max(damping * 10.0, 1e-12 * s[0] ** 2)
                if damping > 1e6 * s[0] ** 2:
                    break
            if not np.isfinite(trial_cost) or (self.method == "lm" and trial_cost > cost):
                self._converged = True  # no descent direction is left: at the minimum to rounding level
                break
            self._it += 1
            state, ev, cost = trial, ev_trial, trial_cost
            history.append(self._history_entry(self._it, problem.summary(state, ev, brief=True)))
            if self.progress:
                self.progress(self._it, history[-1]["rmspe"], history[-1]["rmsoe"])
            if self.method == "paper" and np.max(np.abs(dy)) <= self.tol:  # Eq. 31
                self._converged = True
                break
        return state, ev

    # -- robustness -------------------------------------------------------------------------
    def _standardize(self, problem, ev, weights):
        """Per-pose squared whitened residual norms, their row counts and the robust scale
        (median of the clean poses' chi-square ratios)."""
        q = np.bincount(problem.group, weights=ev.r**2, minlength=problem.n)
        d = problem.dims()
        ratio = q / chi2.ppf(0.5, np.maximum(d, 1))
        use = weights > 0
        scale2 = float(np.median(ratio[use])) if use.any() else float(np.median(ratio))
        return q, d, max(scale2, 1e-300)

    def _robust_weights(self, problem, ev) -> np.ndarray:
        q, d, scale2 = self._standardize(problem, ev, np.ones(problem.n))
        e = np.sqrt(q / (scale2 * np.maximum(d, 1)))
        c = np.sqrt(chi2.ppf(0.95, np.maximum(d, 1)) / np.maximum(d, 1))
        if self.loss == "huber":
            return np.where(e <= c, 1.0, c / np.maximum(e, 1e-300))
        return 1.0 / (1.0 + (e / c) ** 2)

    def _flag(self, problem, ev, weights):
        q, d, scale2 = self._standardize(problem, ev, weights)
        self.residual_scale_ = float(np.sqrt(scale2))
        self.standardized_ = np.sqrt(q / (scale2 * np.maximum(d, 1)))
        mask = q / scale2 > chi2.isf(self.outlier_level, np.maximum(d, 1))
        self._outlier_mask = mask if self.loss != "linear" else np.zeros(problem.n, dtype=bool)
        flagged = mask if self.loss != "linear" else np.zeros(problem.n, dtype=bool)
        self.outliers_ = [
            {"id": problem.ids[i], "session": problem.data.sessions[i], "standardized_residual": float(self.standardized_[i])}
            for i in np.flatnonzero(flagged)
        ]

    @staticmethod
    def _history_entry(iteration, summary):
        return {"iteration": iteration, "rmspe": summary.rms_position, "rmsoe": summary.rms_orientation,
                "rmsle": summary.rms_legs}

    def _finish(self, nominal, current, ev, problem, free, scale, weights):
        """Rank, gauge, covariance and identifiability at the solution."""
        spec = self.spec_
        D = np.zeros((spec.size, int(free.sum())))
        D[np.flatnonzero(free), np.arange(int(free.sum()))] = 1.0 / scale

        def decompose(state, ev):
            s, V, rank = self._rank_split(self._normal_equations(problem, state, ev, free, scale, weights)[0])
            return s, V, rank, D @ V[:, rank:]  # null directions, in parameter units

        s, V, rank, null = decompose(current, ev)
        # the gauge motions the data cannot see (whether or not a gauge is fixed)
        unseen_gauge = [key for key, N in gauge_directions(current.model, spec, current.targets).items()
                        if np.allclose(N[~free], 0) and self._in_span(N, null, free, scale)]
        applied = unseen_gauge if self.gauge == "nominal" else []
        if applied:
            current = self._apply_gauge(nominal.model, current, applied)
            ev = problem.evaluate(current)
            s, V, rank, null = decompose(current, ev)
        self.state_, self.model_ = current, current.model
        self.targets_ = current.targets
        self.rank_, self.singular_values_ = rank, s
        self.n_poses_ = problem.n
        used = weights[problem.group] > 0
        self.variance_factor_ = float(self._cost(problem, ev, weights) / max(1, int(used.sum()) - rank))

        cov = D @ ((V[:, :rank] / s[:rank] ** 2) @ V[:, :rank].T) @ D.T
        if applied:
            Ng = np.hstack([gauge_directions(current.model, spec, current.targets)[k] for k in applied])
            C = _gauge_constraints(nominal.model, spec, applied)
            Pm = np.eye(spec.size) - Ng @ np.linalg.solve(C @ Ng, C)
            cov = Pm @ cov @ Pm.T
        else:
            Pm = np.eye(spec.size)
        self.covariance_ = cov

        # a parameter is identifiable when its gauge-fixed value, as a function of the free scaled
        # parameters, is orthogonal to every null direction of the scaled Jacobian
        cz = Pm @ D  # (P, n_free): row k maps scaled parameters to parameter k's gauge-fixed value
        leak = np.linalg.norm(cz @ V[:, rank:], axis=1)
        ident = free & (leak <= 1e-6 * np.linalg.norm(cz, axis=1))
        self.identifiable_ = ident
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        std[~ident] = np.nan
        std[~free] = 0.0
        self.std_ = std
        self.unidentifiable_ = self._describe_null(null, applied, current)
        self.suggested_poses_ = None
        if problem.kind == "pose" and int(free.sum()) - rank > 6 * len(unseen_gauge):
            self.suggested_poses_ = self._suggest_poses(current, problem, V[:, rank:], unseen_gauge, free, scale)

        self.nominal_values_ = spec.reference_values(nominal)
        self.correction_ = spec.difference(nominal, current)
        self.estimate_values_ = self.nominal_values_ + self.correction_
        self.residuals_after_ = problem.summary(current, ev)

    def _in_span(self, N, null, free, scale) -> bool:
        """Whether the directions ``N`` (P, k) lie in the null space (compared in scaled units)."""
        if null.shape[1] < N.shape[1]:
            return False
        Ns = N[free] * scale[:, None]
        B = null[free] * scale[:, None]
        Qb = np.linalg.qr(B)[0]
        return bool(np.linalg.norm(Ns - Qb @ (Qb.T @ Ns)) <= 1e-6 * np.linalg.norm(Ns))

    @staticmethod
    def _apply_gauge(nominal: Hexapod, state, which: list[str]):
        """Move the state (or model) along its exact gauge orbit so that its joints have no rigid
        offset from the nominal joints (Kabsch fit = identity). Predictions are unchanged."""
        if isinstance(state, Hexapod):
            return Calibrator._apply_gauge(nominal, CalibrationState(state), which).model
        model = state.model
        changes = {}
        home = model.home
        targets = state.targets
        if "base" in which:
            G = _rigid_fit(nominal.base_joints, model.base_joints)
            Gi = invert(G)
            changes["base_joints"] = model.base_joints @ Gi[:3, :3].T + Gi[:3, 3]
            changes["world_base"] = model.world_base @ G
            home = Gi @ home
        if "platform" in which:
            H = _rigid_fit(nominal.platform_joints, model.platform_joints)
            Hi = invert(H)
            changes["platform_joints"] = model.platform_joints @ Hi[:3, :3].T + Hi[:3, 3]
            if len(targets):  # {D} stays; the targets move with the platform joints
                M = invert(model.platform_tool) @ Hi @ model.platform_tool
                targets = targets @ M[:3, :3].T + M[:3, 3]
            else:
                changes["platform_tool"] = Hi @ model.platform_tool
            home = home @ H
        if not changes:
            return state
        return state.replace(model=model.replace(home=home, **changes), targets=targets)

    def _suggest_poses(self, state, problem, null_scaled, applied, free, scale, n_candidates=2000):
        """Poses that would make the data see the directions it cannot (beyond the gauge).

        From a seeded sample of workspace poses (a box as large as the measured poses' spread, and
        at least 5% of the home height and 5 deg), greedily choose the poses that maximise the
        log-determinant of the information they add on the unseen directions. Returns
        ``{"poses": T_D^W (k, 4, 4), "readings": (k, 6), "directions": d}``, or None when nothing
        beyond the gauge is unseen or no candidate pose can be drawn.
        """
        model = state.model
        gauge = gauge_directions(model, self.spec_, state.targets)
        Ng = np.hstack([gauge[k][free] * scale[:, None] for k in applied]) if applied else np.zeros((int(free.sum()), 0))
        rest = null_scaled - (np.linalg.qr(Ng)[0] @ (np.linalg.qr(Ng)[0].T @ null_scaled) if Ng.shape[1] else 0.0)
        U, sv, _ = np.linalg.svd(rest, full_matrices=False)
        Nx = U[:, sv > 1e-6]
        d = Nx.shape[1]
        if d == 0:
            return None
        platform = problem.evaluate(state).cache["platform"]
        home = model.home
        height = abs(float(home[2, 3])) or 1.0
        spread_t = float(np.max(np.abs(platform[:, :3, 3] - home[:3, 3])))
        spread_r = float(np.max(np.linalg.norm(Rotation.from_matrix(
            np.swapaxes(home[:3, :3], 0, 1) @ platform[:, :3, :3]).as_rotvec(), axis=1)))
        try:
            P = workspace_poses(model, n_candidates, np.random.default_rng(0), translation=max(spread_t, 0.05 * height),
                                rotation=max(spread_r, np.radians(5.0)))
        except KinematicsError:  # no room to draw candidates: the advice is left out, not the fit
            return None
        tool = model.world_base @ P @ model.platform_tool
        readings = inverse_kinematics(model, tool)
        w = self._weights()
        J = pose_jacobian(model, self.spec_, P, readings)[:, :, free] * w[None, :, None] / scale
        Y = J @ Nx  # (K, 6, d)
        # only directions some candidate pose shows can be advised (not, e.g., a partly fixed gauge
        # motion, or the shifts of a session the new poses would not belong to); "shows" relative
        # to the mean information the candidates give on a scaled parameter
        lam, V = np.linalg.eigh(np.einsum("kia,kib->ab", Y, Y))
        seen = lam > 1e-9 * np.einsum("kia,kia->", J, J) / J.shape[-1]
        if not seen.any():
            return None
        Y, d = Y @ V[:, seen], int(seen.sum())
        F = 1e-9 * np.eye(d)
        chosen = []
        for _ in range(max(3, -(-d // 6) + 2)):
            gain = np.linalg.slogdet(F + np.swapaxes(Y, 1, 2) @ Y)[1]
            gain[chosen] = -np.inf
            k = int(np.argmax(gain))
            chosen.append(k)
            F = F + Y[k].T @ Y[k]
        return {"poses": tool[chosen], "readings": readings[chosen], "directions": d}

    def _describe_null(self, null, applied, state) -> list[dict]:
        """Name the unidentifiable directions: the gauge motions, then any other lost direction by
        its largest components."""
        names = self.names_
        out = []
        tool = "the targets" if len(state.targets) else "platform_tool"
        labels = {"base": "rigid motion of {B} against the base joints (absorbed by world_base)",
                  "platform": f"rigid motion of {{D}} against the platform joints (absorbed by {tool})"}
        gauge = gauge_directions(state.model, self.spec_, state.targets)
        for key in applied:
            for k, axis in enumerate(("x", "y", "z", "rx", "ry", "rz")):
                col = gauge[key][:, k]
                big = np.flatnonzero(np.abs(col) > 1e-9 * np.abs(col).max())
                out.append({"description": f"{labels[key]}: {axis}", "parameters": [names[i] for i in big]})
        if null.shape[1] == 0:
            return out
        rest = null
        if applied:
            Ng = np.hstack([gauge[k] for k in applied])
            Qg = np.linalg.qr(Ng)[0]
            rest = null - Qg @ (Qg.T @ null)
        U, sv, _ = np.linalg.svd(rest, full_matrices=False)
        for j in np.flatnonzero(sv > 1e-6 * max(1.0, sv.max() if sv.size else 1.0)):
            v = U[:, j] / np.abs(U[:, j]).max()
            big = np.flatnonzero(np.abs(v) > 0.05)
            terms = " ".join(f"{v[i]:+.3g}*{names[i]}" for i in big[np.argsort(-np.abs(v[big]))][:8])
            out.append({"description": f"unobservable combination: {terms}", "parameters": [names[i] for i in big]})
        return out

    # -- prediction -------------------------------------------------------------------------
    def predicted_covariance(self, readings: np.ndarray, sessions=None) -> np.ndarray:
        """Predicted covariance ``J Cov J^T`` (``(N, 6, 6)``, body frame of {D}, SI) of the
        calibrated model's tool pose for leg readings ``(N, 6)`` (in the reference session, or
        the given session labels): the Cramer-Rao floor of the held-out error."""
        readings = np.asarray(readings, dtype=float)
        sess = np.zeros(len(readings), dtype=int) if sessions is None else session_index(sessions, self.sessions_)
        platform = np.zeros((len(readings), 4, 4))
        for s in np.unique(sess):
            idx = np.flatnonzero(sess == s)
            fk = forward_kinematics(self.state_.session_model(s), readings[idx])
            if not fk.all_converged:
                raise KinematicsError("forward kinematics did not converge for some readings")
            platform[idx] = fk.platform
        J = tool_jacobian(self.spec_, self.state_, platform, readings, sess)
        return J @ self.covariance_ @ np.swapaxes(J, 1, 2)


def check_points(data: PointMeasurements, min_poses: int = 3) -> None:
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
