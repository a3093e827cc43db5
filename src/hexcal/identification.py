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
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import IdentificationError, KinematicsError
from .frames import adjoint_inverse, invert, make_transform, pose_error, position_orientation_errors
from .jacobian import pose_jacobian
from .kinematics import forward_kinematics
from .measurements import PoseMeasurements
from .model import Hexapod
from .parameters import ParameterSpec

__all__ = ["Calibrator", "ResidualSummary", "prediction_errors", "gauge_directions", "align_frames", "CHUNK"]

CHUNK = 4096  # poses per block when assembling normal equations (bounds memory)


@dataclass(frozen=True)
class ResidualSummary:
    """Per-pose position (m) and orientation (rad) errors, and their RMS and maximum."""

    position: np.ndarray
    orientation: np.ndarray

    @property
    def rms_position(self) -> float:
        return float(np.sqrt(np.mean(self.position**2)))

    @property
    def rms_orientation(self) -> float:
        return float(np.sqrt(np.mean(self.orientation**2)))

    @property
    def max_position(self) -> float:
        return float(np.max(self.position))

    @property
    def max_orientation(self) -> float:
        return float(np.max(self.orientation))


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


def gauge_directions(model: Hexapod, spec: ParameterSpec) -> dict[str, np.ndarray]:
    """First-order gauge motions (``(P, 6)`` each) that change no tool pose.

    ``"base"``: ``T_B^W -> T_B^W G`` with ``b_i -> G^-1 b_i``; ``"platform"``: ``T_D^A -> H^-1 T_D^A``
    with ``a_i -> H^-1 a_i``. Columns are the twists of G (or H): x, y, z, rx, ry, rz.
    """
    sl = spec.slices()
    out = {}
    legs = np.arange(sl["legs"].start, sl["legs"].stop).reshape(6, 7)
    for key, joints, cols in (("base", model.base_joints, legs[:, 4:7]), ("platform", model.platform_joints, legs[:, 1:4])):
        N = np.zeros((spec.size, 6))
        for k in range(6):
            g = np.zeros(6)
            g[k] = 1.0
            # joints move by -(v + w x p)
            N[cols, k] = -(g[:3] + np.cross(g[3:], joints))
        if key == "base":
            N[sl["world_base"], :] = np.eye(6)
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
    for _ in range(iterations):
        RW = _nearest_rotation(np.einsum("nij,nkj->ik", Rm, Ra @ RV))
        RV = _nearest_rotation(np.einsum("nji,njk->ik", RW @ Ra, Rm))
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
    """Kinematic calibration from full-pose measurements (estimator pattern).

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
        (SI units) in the last step (default 1e-10). ``method="lm"`` stops when a step changes the
        weighted residuals by less than 1e-6 (a millionth of the measurement sigmas).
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
        when that lowers the cost (default True). Makes the fit independent of where the instrument
        stands; ``history_`` still starts from the nominal model.
    progress : callable, optional
        Called as ``progress(iteration, rmspe, rmsoe)`` after each accepted iteration.

    Attributes (after :meth:`fit`)
    ------------------------------
    model_ : Hexapod
        The calibrated model (in the chosen gauge).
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
        ``{iteration, rmspe, rmsoe}``; iteration 0 is the nominal model.
    n_iter_ : int
    converged_ : bool
    residuals_before_, residuals_after_ : ResidualSummary
    alignment_ : ResidualSummary or None
        Fit residuals after the closed-form frame alignment, when it was used.
    excluded_ : tuple of str
        Ids of poses left out because forward kinematics did not converge on the nominal model.
    ids_ : tuple of str
        Ids of the poses used in the fit.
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
        rank_tol: float = 1e-6,
        gauge: str = "nominal",
        fixed=(),
        gains: bool | None = None,
        align: bool = True,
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
        self.progress = progress

    # -- validation -------------------------------------------------------------------------
    def _check_settings(self):
        if self.method not in ("lm", "paper"):
            raise IdentificationError(f"method: expected 'lm' or 'paper', got {self.method!r}")
        if self.gauge not in ("nominal", "none"):
            raise IdentificationError(f"gauge: expected 'nominal' or 'none', got {self.gauge!r}")
        for name in ("sigma_position", "sigma_orientation", "tol", "rank_tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise IdentificationError(f"{name} must be a positive number, got {v!r}")
        if int(self.max_iter) < 1:
            raise IdentificationError(f"max_iter must be at least 1, got {self.max_iter!r}")

    # -- linear algebra ---------------------------------------------------------------------
    def _weights(self) -> np.ndarray:
        return 1.0 / np.repeat([self.sigma_position, self.sigma_orientation], 3)

    def _residual(self, fk, data, sel=slice(None)) -> np.ndarray:
        """Weighted pose residuals, flattened to ``(6 n,)``, of the poses ``sel``."""
        return (pose_error(fk.poses[sel], data.poses[sel]) * self._weights()).ravel()

    def _normal_equations(self, model, fk, data, free, scale):
        """``A = Js^T Js`` and ``g = Js^T r`` of the weighted, column-scaled Jacobian ``Js`` of the
        free parameters, assembled in blocks of :data:`CHUNK` poses."""
        P = int(free.sum())
        A = np.zeros((P, P))
        g = np.zeros(P)
        w = self._weights()
        for s in range(0, len(data), CHUNK):
            sel = slice(s, s + CHUNK)
            J = pose_jacobian(model, self.spec_, fk.platform[sel], data.readings[sel])[:, :, free]
            J = (J * w[None, :, None] / scale).reshape(-1, P)
            r = self._residual(fk, data, sel)
            A += J.T @ J
            g += J.T @ r
        return A, g

    def _rank_split(self, A):
        lam, V = np.linalg.eigh(A)
        lam, V = lam[::-1], V[:, ::-1]
        s = np.sqrt(np.clip(lam, 0.0, None))
        rank = int(np.sum(s > self.rank_tol * s[0])) if s[0] > 0 else 0
        return s, V, rank

    # -- fitting ----------------------------------------------------------------------------
    def fit(self, model: Hexapod, data: PoseMeasurements) -> "Calibrator":
        """Calibrate ``model`` (the nominal) on ``data``; returns ``self``."""
        self._check_settings()
        spec = ParameterSpec.for_model(model, gains=self.gains)
        self.spec_, self.names_ = spec, spec.names
        fixed = np.array([any(fnmatch.fnmatchcase(n, p) for p in self.fixed) for n in spec.names], dtype=bool)
        unknown = [p for p in self.fixed if not any(fnmatch.fnmatchcase(n, p) for n in spec.names)]
        if unknown:
            raise IdentificationError(f"fixed: no parameter matches {unknown[0]!r}")
        free = ~fixed
        self.fixed_ = fixed

        fk = forward_kinematics(model, data.readings)
        self.excluded_ = tuple(data.ids[i] for i in np.flatnonzero(~fk.converged))
        if self.excluded_:
            data = data.subset(fk.converged)
            fk = forward_kinematics(model, data.readings)
        self.ids_ = data.ids
        n_gauge = sum(6 for N in gauge_directions(model, spec).values() if np.allclose(N[fixed], 0))
        needed = int(free.sum()) - n_gauge
        if 6 * len(data) < needed:
            raise IdentificationError(
                f"{len(data)} usable poses give {6 * len(data)} equations, fewer than the {needed} identifiable "
                f"parameter combinations need: measure at least {-(-needed // 6)} poses"
            )
        # column scaling, fixed for the whole fit: unit-norm columns at the nominal model
        scale = np.sqrt(np.diag(self._normal_equations(model, fk, data, free, np.ones(int(free.sum())))[0]))
        scale[scale == 0] = 1.0

        self.residuals_before_ = ResidualSummary(*position_orientation_errors(fk.poses, data.poses))
        history = [self._history_entry(0, self.residuals_before_)]
        if self.progress:
            self.progress(0, history[0]["rmspe"], history[0]["rmsoe"])

        current, cost = model, float(np.sum(self._residual(fk, data) ** 2))
        self.alignment_ = None
        if self.align:
            aligned = align_frames(model, data, fk.platform)
            fk_aligned = forward_kinematics(aligned, data.readings, fk.platform)
            aligned_cost = float(np.sum(self._residual(fk_aligned, data) ** 2))
            if aligned_cost < cost:
                current, fk, cost = aligned, fk_aligned, aligned_cost
                self.alignment_ = ResidualSummary(*position_orientation_errors(fk.poses, data.poses))
        damping = None
        converged = False
        it = 0
        while it < self.max_iter:
            A, g = self._normal_equations(current, fk, data, free, scale)
            s, V, rank = self._rank_split(A)
            if damping is None:
                damping = 1e-12 * s[0] ** 2 if self.method == "lm" else 0.0
            Vr, lam = V[:, :rank], s[:rank] ** 2
            while True:
                z = Vr @ ((Vr.T @ g) / (lam + damping))
                dy = np.zeros(spec.size)
                dy[free] = z / scale
                trial = spec.apply(current, dy)
                fk_trial = forward_kinematics(trial, data.readings, fk.platform)
                ok = fk_trial.all_converged
                trial_cost = float(np.sum(self._residual(fk_trial, data) ** 2)) if ok else np.inf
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
                converged = True  # no descent direction is left: at the minimum to rounding level
                break
            it += 1
            current, fk, previous_cost, cost = trial, fk_trial, cost, trial_cost
            summary = ResidualSummary(*position_orientation_errors(fk.poses, data.poses))
            history.append(self._history_entry(it, summary))
            if self.progress:
                self.progress(it, history[-1]["rmspe"], history[-1]["rmsoe"])
            # paper: Eq. 31 on the parameter change; LM: the step moved the predictions by less than
            # a millionth of the measurement sigmas (unit-free, and clear of rounding noise)
            if (np.max(np.abs(dy)) <= self.tol) if self.method == "paper" else np.sqrt(z @ (A @ z)) <= 1e-6:
                converged = True
                break

        self.n_iter_, self.converged_, self.history_ = it, converged, history
        self._finish(model, current, fk, data, free, scale)
        return self

    @staticmethod
    def _history_entry(iteration, summary):
        return {"iteration": iteration, "rmspe": summary.rms_position, "rmsoe": summary.rms_orientation}

    def _finish(self, nominal, current, fk, data, free, scale):
        """Rank, gauge, covariance and identifiability at the solution."""
        spec = self.spec_
        D = np.zeros((spec.size, int(free.sum())))
        D[np.flatnonzero(free), np.arange(int(free.sum()))] = 1.0 / scale

        def decompose(model, fk):
            s, V, rank = self._rank_split(self._normal_equations(model, fk, data, free, scale)[0])
            return s, V, rank, D @ V[:, rank:]  # null directions, in parameter units

        s, V, rank, null = decompose(current, fk)
        applied = []
        if self.gauge == "nominal":
            for key, N in gauge_directions(current, spec).items():
                if np.allclose(N[~free], 0) and self._in_span(N, null, free, scale):
                    applied.append(key)
            if applied:
                current = self._apply_gauge(nominal, current, applied)
                fk = forward_kinematics(current, data.readings)
                s, V, rank, null = decompose(current, fk)
        self.model_ = current
        self.rank_, self.singular_values_ = rank, s
        self.n_poses_ = len(data)
        self.variance_factor_ = float(np.sum(self._residual(fk, data) ** 2) / max(1, 6 * len(data) - rank))

        cov = D @ ((V[:, :rank] / s[:rank] ** 2) @ V[:, :rank].T) @ D.T
        if applied:
            Ng = np.hstack([gauge_directions(current, spec)[k] for k in applied])
            C = _gauge_constraints(nominal, spec, applied)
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

        self.nominal_values_ = spec.reference_values(nominal)
        self.correction_ = spec.difference(nominal, current)
        self.estimate_values_ = self.nominal_values_ + self.correction_
        self.residuals_after_ = ResidualSummary(*position_orientation_errors(fk.poses, data.poses))

    def _in_span(self, N, null, free, scale) -> bool:
        """Whether the directions ``N`` (P, k) lie in the null space (compared in scaled units)."""
        if null.shape[1] < N.shape[1]:
            return False
        Ns = N[free] * scale[:, None]
        B = null[free] * scale[:, None]
        Qb = np.linalg.qr(B)[0]
        return bool(np.linalg.norm(Ns - Qb @ (Qb.T @ Ns)) <= 1e-6 * np.linalg.norm(Ns))

    @staticmethod
    def _apply_gauge(nominal: Hexapod, model: Hexapod, which: list[str]) -> Hexapod:
        """Move ``model`` along its exact gauge orbit so that its joints have no rigid offset from
        the nominal joints (Kabsch fit = identity). Tool poses are unchanged."""
        changes = {}
        home = model.home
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
            changes["platform_tool"] = Hi @ model.platform_tool
            home = home @ H
        return model.replace(home=home, **changes) if changes else model

    def _describe_null(self, null, applied, model) -> list[dict]:
        """Name the unidentifiable directions: the gauge motions, then any other lost direction by
        its largest components."""
        names = self.names_
        out = []
        labels = {"base": "rigid motion of {B} against the base joints (absorbed by world_base)",
                  "platform": "rigid motion of {D} against the platform joints (absorbed by platform_tool)"}
        gauge = gauge_directions(model, self.spec_)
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
    def predicted_covariance(self, readings: np.ndarray) -> np.ndarray:
        """Predicted covariance ``J Cov J^T`` (``(N, 6, 6)``, body frame of {D}, SI) of the
        calibrated model's tool pose for leg readings ``(N, 6)``: the Cramer-Rao floor of the
        held-out error."""
        fk = forward_kinematics(self.model_, readings)
        if not fk.all_converged:
            raise KinematicsError("forward kinematics did not converge for some readings")
        J = pose_jacobian(self.model_, self.spec_, fk.platform, readings)
        return J @ self.covariance_ @ np.swapaxes(J, 1, 2)
