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
(``"world_base"``: tracker placement, ``"offsets"``: homing, ``"gains"``: encoder gains, opt-in)
are re-estimated per session, the geometry being shared; per-session gains need each leg's readings
to spread within every session (:func:`~.problem.check_gain_spread`). Robust loss
(``loss="huber"`` or ``"cauchy"``): iteratively reweighted least squares by pose around the LM
solve; poses whose standardized residual exceeds the ``outlier_level`` quantile are flagged
(``outliers_``) and left out of the final solve, so the estimate and its covariance are those of
the clean poses.

The package, one concept per module (``docs/architecture.md``):

* :mod:`.calibrator`: :class:`Calibrator`, settings and results;
* :mod:`.problem`: :func:`build_problem`, residual type, parameters, sessions, start;
* :mod:`.normal`: the chunked normal equations and their cache;
* :mod:`.solvers`: :func:`levenberg_marquardt`, :func:`gauss_newton` -> :class:`SolveResult`;
* :mod:`.robust`: reweighting and outlier flags;
* :mod:`.prior`: Gaussian priors on named parameters (MAP fit) and their residual rows;
* :mod:`.gauge`: gauge directions and constraints, :func:`apply_gauge`, :func:`align_frames`;
* :mod:`.uncertainty`: rank, covariance, identifiable flags, named null directions.
"""

from ..residuals import ResidualSummary
from .calibrator import Calibrator, check_settings, prediction_errors
from .gauge import align_frames, apply_gauge, gauge_constraints, gauge_directions
from .normal import CHUNK, NormalCache, NormalEquations
from .prior import GaussianPrior, PriorRows
from .problem import Problem, build_problem, check_points
from .robust import Flags, flag_outliers, robust_fit, robust_weights
from .solvers import STATUSES, SolveResult, gauss_newton, levenberg_marquardt
from .uncertainty import Decomposition, decompose, describe_null

__all__ = ["Calibrator", "GaussianPrior", "PriorRows", "ResidualSummary", "prediction_errors",
           "gauge_directions", "align_frames", "check_points",
           "CHUNK", "check_settings", "apply_gauge", "gauge_constraints", "NormalCache", "NormalEquations", "Problem",
           "build_problem", "Flags", "flag_outliers", "robust_fit", "robust_weights", "STATUSES", "SolveResult",
           "gauss_newton", "levenberg_marquardt", "Decomposition", "decompose", "describe_null"]
