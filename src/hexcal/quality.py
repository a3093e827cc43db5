"""The fit-quality verdict of a calibration: ``ok``, ``suspect`` or ``failed``, with the reasons.

A calibrated model goes into a machine's controller, so a fit that did not work must not look
like one that did. The verdict is built from a fitted :class:`~hexcal.identification.Calibrator`'s
public attributes and checks, in this order:

* **residuals**: not finite (NaN or infinite) is *failed*;
* **convergence**: a solver that stopped without converging (``status_`` other than ``converged``:
  the iteration limit, the damping limit, a step whose forward kinematics failed) is *suspect*;
* **variance factor** ``s0^2 = chi^2 / (m - rank)``: it estimates ``(true sigma / stated sigma)^2``.
  Under the noise model it is ``chi^2_nu / nu`` distributed (nu = m - rank), inside
  ``[q(0.001), q(0.999)]`` of that law 998 times in 1000. The stated sigmas are instrument specs
  and real data carry unmodelled errors (thermal drift, joint play), so a factor
  :data:`SIGMA_FACTOR_OK` on the sigmas (a factor 9 on ``s0^2``) is ordinary and stays *ok*. Beyond a
  factor :data:`SIGMA_FACTOR_FAILED` (``s0^2`` above 100 times the band) the data disagree with the
  model by more than any instrument's misstated spec explains; in practice a unit or convention
  mistake (a radian file read as degrees gives about 10^3, a w-first quaternion 10^9): *failed*.
  Between the two, *suspect*. Below the band the sigmas are stated too large (noise-free
  simulated data give 1e-17): the uncertainties are conservative and the model is not affected,
  so the verdict stays *ok* (the variance factor is in the summary);
* **rank**: a rank below the free parameters less the rigid motions of {B} and {D} that move only
  free parameters (the gauge, unobservable by any data) is *suspect*: the data cannot see some
  combinations, and the model is the best fit of the rest;
* **residual size**: an RMS position residual after the fit above :data:`SIZE_FRACTION` of the
  machine's size (mean leg length at home), or an RMS orientation residual above
  :data:`MAX_ORIENTATION` rad, is *failed*: no kinematic error of a built machine leaves that much.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space
from scipy.special import gammaincinv  # chi2.ppf(p, d) is 2 gammaincinv(d / 2, p); scipy.stats is slow to import

from .identification import gauge_directions
from .kinematics import joint_lengths

__all__ = ["Verdict", "assess", "variance_band", "SIGMA_FACTOR_OK", "SIGMA_FACTOR_FAILED", "SIZE_FRACTION",
           "MAX_ORIENTATION", "STATUSES"]

STATUSES = ("ok", "suspect", "failed")
SIGMA_FACTOR_OK = 3.0  # stated sigmas may be off by this factor and the fit is still ok
SIGMA_FACTOR_FAILED = 10.0  # beyond this factor (too small) the fit has failed
SIZE_FRACTION = 0.01  # RMS position residual above 1% of the machine size: failed
MAX_ORIENTATION = np.radians(1.0)  # RMS orientation residual above 1 degree: failed
TAIL = 1e-3  # each tail of the chi-square band


@dataclass(frozen=True)
class Verdict:
    """``status`` (``"ok"``, ``"suspect"`` or ``"failed"``) and the ``reasons`` (one line each)."""

    status: str
    reasons: tuple = ()

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        return {"status": self.status, "reasons": list(self.reasons)}

    def with_causes(self, causes) -> "Verdict":
        """The same status with ``causes`` (e.g. the convention detective's findings) put before
        the reasons: the cause is what a user reads first."""
        return Verdict(self.status, tuple(causes) + self.reasons)

    def describe(self) -> str:
        """One line: the status and the reasons."""
        return self.status if not self.reasons else f"{self.status}: {'; '.join(self.reasons)}"


def variance_band(dof: int) -> tuple[float, float, float]:
    """``(low, high, fail)`` for ``dof`` degrees of freedom: the 0.001/0.999 quantiles of
    ``chi^2_dof / dof`` widened by ``SIGMA_FACTOR_OK**2`` (the band of an *ok* variance factor),
    and the upper quantile widened by ``SIGMA_FACTOR_FAILED**2`` (above it: failed)."""
    dof = max(int(dof), 1)
    lo, hi = (2 * gammaincinv(dof / 2, p) / dof for p in (TAIL, 1.0 - TAIL))
    return lo / SIGMA_FACTOR_OK**2, hi * SIGMA_FACTOR_OK**2, hi * SIGMA_FACTOR_FAILED**2


def _gauge_rank(cal) -> int:
    """How many independent rigid motions of {B} and {D} (the gauge, which no data can see) move
    only the free parameters: the rank the free parameters lose whatever the data."""
    targets = cal.targets_ if len(cal.targets_) else None
    G = np.hstack(list(gauge_directions(cal.model_, cal.spec_, targets).values()))  # (P, 12)
    fixed = np.asarray(cal.fixed_)
    N = null_space(G[fixed]) if fixed.any() else np.eye(G.shape[1])
    if N.shape[1] == 0:
        return 0
    M = G @ N
    rank = int(np.linalg.matrix_rank(M / np.linalg.norm(M, axis=0), tol=1e-8))
    # point targets with T_D^A free (the CAD-aligned frame): a rigid motion of {D} moving T_D^A
    # and the targets together is a further gauge, fixed after the fit by the alignment
    tool = cal.spec_.slices()["platform_tool"]
    if targets is not None and not fixed[tool].any():
        rank += 6
    return rank


def _machine_size(model) -> float:
    """Mean leg length at home, m: the length scale the residuals are compared with."""
    return float(np.mean(joint_lengths(model, model.home)))


def _fmt_length(x: float, units) -> str:
    return f"{x / units.length_scale:.3g} {units.length}"


def _fmt_angle(x: float, units) -> str:
    return f"{x / units.angle_scale:.3g} {units.angle}"


def assess(cal, units) -> Verdict:
    """The verdict of a fitted :class:`~hexcal.identification.Calibrator`; ``units`` (a
    :class:`~hexcal.io.units.Units`) are those of the reasons' numbers."""
    failed, suspect = [], []
    after = cal.residuals_after_
    finite = [np.all(np.isfinite(x)) for x in (after.position, after.orientation, after.legs) if x is not None]
    if not all(finite) or not np.isfinite(cal.variance_factor_):
        failed.append("the fit residuals are not finite (NaN or infinite)")
    if not cal.converged_:
        suspect.append(f"the solver did not converge ({cal.status_}: {cal.message_})")
    dof = int(cal.dof_)
    lo, hi, fail = variance_band(dof)
    vf = cal.variance_factor_
    if np.isfinite(vf):
        band = f"ok within {lo:.3g} .. {hi:.3g} for {dof} degrees of freedom"
        if vf > fail:
            failed.append(f"variance factor {vf:.3g} is far above what the noise model allows ({band}; above "
                          f"{fail:.3g} the data disagree with the model or the stated sigmas by more than a factor "
                          f"{SIGMA_FACTOR_FAILED:g}: check units and conventions)")
        elif vf > hi:
            suspect.append(f"variance factor {vf:.3g} is above what the noise model allows ({band}): the sigmas "
                           f"are about {np.sqrt(vf):.2g} times too small, or the model misses an error source")
    lost = int(np.sum(~cal.fixed_)) - _gauge_rank(cal) - int(cal.rank_)
    # directions a prior fixes beyond the gauge are not lost, but they are the prior's, not the data's
    lost -= len(getattr(cal, "prior_directions_", ())) - 6 * len(getattr(cal, "prior_gauge_", ()))
    if lost > 0:
        suspect.append(f"rank {cal.rank_}: the data cannot see {lost} parameter combinations beyond the gauge "
                       "(see 'unidentifiable' in result.json)")
    size = _machine_size(cal.model_)
    if np.isfinite(after.rms_position) and after.rms_position > SIZE_FRACTION * size:
        failed.append(f"RMS position residual {_fmt_length(after.rms_position, units)} after the fit exceeds "
                      f"{SIZE_FRACTION:.0%} of the machine size ({_fmt_length(size, units)}, the mean leg length)")
    if after.orientation is not None and np.isfinite(after.rms_orientation) and after.rms_orientation > MAX_ORIENTATION:
        failed.append(f"RMS orientation residual {_fmt_angle(after.rms_orientation, units)} after the fit exceeds "
                      f"{_fmt_angle(MAX_ORIENTATION, units)}")
    if failed:
        return Verdict("failed", tuple(failed + suspect))
    return Verdict("suspect" if suspect else "ok", tuple(suspect))

