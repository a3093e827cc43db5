"""Tolerance analysis: how parameter errors become tool-pose errors over the workspace.

Given independent tolerances on the parameters (:class:`Tolerances`: a standard deviation, or
symmetric bounds of a uniform error, per parameter), what is the distribution of the tool pose
error of a machine built to those tolerances, over the workspace? The error of a perturbed machine
is taken *at fixed leg readings*: the controller commands the nominal legs, the perturbed machine
goes elsewhere, and the error is the body twist ``[R^T dt, rotvec]`` of {D} from the nominal tool
pose to the actual one (as :func:`hexcal.frames.pose_error`).

- :func:`linearised`: exact covariance propagation through the identification Jacobian,
  ``C_k = J_k diag(sigma^2) J_k^T`` per pose, assembled in the paper's factorised form (Eq. 8 for
  the legs, ``dL = J_s de_g`` carried to the platform by ``J_p``; Eq. 27 for the frames): the
  same columns as :func:`hexcal.jacobian.pose_jacobian`, fused in one compiled pass per pose so
  that 10^6 poses take about a second. The kernel takes the column offsets of each parameter
  block from the :class:`~hexcal.parameters.ParameterSpec`.
- :func:`monte_carlo`: Sobol quasi-Monte Carlo (``scipy.stats.qmc``, scrambled) over the
  tolerance distribution, through the full nonlinear forward kinematics (the core's Newton
  solver, warm-started at the nominal pose) for every (machine, pose) pair.

Both give per-pose RMS and 95% errors and a :class:`WorkspaceSummary`: RMS and 95th percentile
over workspace and machines, the worst pose (largest per-pose 95% error, ``worst_p95``) with its
place in the box, and for Monte Carlo the largest single error drawn (``sampled_max``).
:func:`sensitivity` ranks parameters by their share of the mean squared position error and,
separately, of the mean squared orientation error; its shares are first order (linearised) also
when the figures come from Monte Carlo.

The workspace is a sample of a :class:`hexcal.workspace.Box` (:meth:`~hexcal.workspace.Box.sample`
or :meth:`~hexcal.workspace.Box.grid`, default box :meth:`~hexcal.workspace.Box.default`). The
predicted accuracy of a *calibrated* model is :mod:`hexcal.prediction`. Everything is SI (m, rad).
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
from scipy import special, stats
from scipy.optimize import brentq
from scipy.stats import qmc

from .errors import HexcalError
from .frames import twist_transform
from .kernels import adjoint_inverse6, fk_one, invert6, leg_row, matmul6
from .kinematics import DEFAULT_MAX_ITER, DEFAULT_TOL, joint_lengths
from .model import Hexapod
from .parameters import ParameterSpec
from .workspace import BoxSample

__all__ = [
    "Tolerances",
    "PoseErrors",
    "WorkspaceSummary",
    "AccuracyResult",
    "Sensitivity",
    "linearised",
    "monte_carlo",
    "sensitivity",
    "perturbed_arrays",
    "norm_quantile",
    "pooled_quantile",
]

QUANTILE = 0.95
POOLED_SUBSAMPLE = 1 << 16  # poses used for the pooled 95th percentile of the linearised method
PROPAGATE_BLOCK = 1024  # poses per work item of the linearised propagation (one thread takes a range of them)
LEG_STRIDE = 7  # columns per leg in the legs block: offset, platform joint x y z, base joint x y z
MC_CHUNK = 512  # Monte Carlo machines per compiled pass (and per progress call)
SOBOL_CLIP = 1e-12  # Sobol points are kept this far inside (0, 1), where the Gaussian quantile is finite
# the pooled quantile is below the largest per-pose one: its root search brackets up to that (with a
# margin over the interpolation of :func:`norm_quantile`) and stops at these tolerances
QUANTILE_BRACKET = 1.0001
QUANTILE_XTOL = 1e-12  # relative to the bracket
QUANTILE_RTOL = 1e-10


# -- tolerances ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Tolerances:
    """Independent parameter tolerances, SI units, in the order of ``spec``.

    Attributes
    ----------
    spec : ParameterSpec
    sigma : ndarray, shape (P,)
        Standard deviation of each parameter error (m, rad, or m per reading unit); 0 = exact.
    uniform : ndarray of bool, shape (P,)
        True where the error is uniform in ``+/- sqrt(3) sigma`` (given as bounds), else Gaussian.
    """

    spec: ParameterSpec
    sigma: np.ndarray
    uniform: np.ndarray

    def __post_init__(self):
        sigma = np.asarray(self.sigma, dtype=float)
        uniform = np.asarray(self.uniform, dtype=bool)
        if sigma.shape != (self.spec.size,) or uniform.shape != (self.spec.size,):
            raise ValueError(f"tolerances: expected {self.spec.size} entries, got {sigma.shape} and {uniform.shape}")
        if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise ValueError("tolerances: every standard deviation must be a finite number >= 0")
        if not np.any(sigma > 0):
            raise HexcalError("tolerances: every tolerance is zero, so there is nothing to analyse")
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "uniform", uniform)

    def sample(self, n: int, seed: int = 0) -> np.ndarray:
        """``n`` parameter error vectors ``(n, P)`` from a scrambled Sobol sequence (seeded).

        Only parameters with a non-zero tolerance take a dimension. Sobol points are most
        balanced when ``n`` is a power of two.
        """
        return self.sampler(seed)(n)

    def sampler(self, seed: int = 0):
        """``draw(k)``: the next ``k`` rows ``(k, P)`` of the sequence of :meth:`sample`.

        Consecutive draws continue one seeded sequence, so drawing in chunks gives exactly the
        rows of one large draw, without holding them all.
        """
        active = np.flatnonzero(self.sigma > 0)
        sobol = qmc.Sobol(len(active), scramble=True, seed=seed)
        s, uniform = self.sigma[active], self.uniform[active]

        def draw(k: int) -> np.ndarray:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*balance properties.*")
                u = sobol.random(k)
            u = np.clip(u, SOBOL_CLIP, 1.0 - SOBOL_CLIP)
            y = np.zeros((k, self.spec.size))
            y[:, active] = np.where(uniform, (2.0 * u - 1.0) * np.sqrt(3.0) * s, special.ndtri(u) * s)
            return y

        return draw


def perturbed_arrays(model: Hexapod, spec: ParameterSpec, y: np.ndarray) -> dict:
    """Geometry of many perturbed models at once: ``spec.apply(model, y[s])`` for every row of
    ``y`` ``(S, P)``, as stacked arrays (``world_base`` (S, 4, 4), ``platform_tool`` (S, 4, 4),
    ``base_joints`` / ``platform_joints`` (S, 6, 3), ``leg_offsets`` / ``leg_gains`` (S, 6)).

    Follows the parameter layout of :mod:`hexcal.parameters` (frame twists right-multiplied,
    joints, offsets and gains additive) without building S model objects.
    """
    y = np.asarray(y, dtype=float)
    sl = spec.slices()
    n = y.shape[0]
    legs = y[:, sl["legs"]].reshape(n, 6, LEG_STRIDE)
    out = {
        "world_base": model.world_base @ twist_transform(y[:, sl["world_base"]]),
        "platform_tool": model.platform_tool @ twist_transform(y[:, sl["platform_tool"]]),
        "leg_offsets": model.leg_offsets + legs[:, :, 0],
        "platform_joints": model.platform_joints + legs[:, :, 1:4],
        "base_joints": model.base_joints + legs[:, :, 4:7],
        "leg_gains": np.broadcast_to(model.leg_gains, (n, 6)).copy(),
    }
    if "gains" in sl:
        out["leg_gains"] = out["leg_gains"] + y[:, sl["gains"]]
    return out


# -- statistics ---------------------------------------------------------------------------------

_NU = np.linspace(1.0, 3.0, 401)
_CHI2_Q = {}


def norm_quantile(C: np.ndarray, q: float = QUANTILE) -> np.ndarray:
    """Quantile ``q`` of ``|e|`` for ``e ~ N(0, C)``, covariances ``C`` ``(N, 3, 3)``.

    ``|e|^2`` is a weighted sum of chi-squares; it is matched to a scaled chi-square
    ``a chi2(nu)`` with the same mean and variance (Welch-Satterthwaite), within 1% of the exact
    quantile for 3-D Gaussians (tested). Exact for isotropic and rank-one ``C``.
    """
    tr = np.trace(C, axis1=1, axis2=2)
    tr2 = np.einsum("nij,nji->n", C, C)
    out = np.zeros(len(C))
    ok = tr > 0
    a = tr2[ok] / tr[ok]
    nu = np.clip(tr[ok] ** 2 / tr2[ok], 1.0, 3.0)
    if q not in _CHI2_Q:
        _CHI2_Q[q] = stats.chi2.ppf(q, _NU)
    out[ok] = np.sqrt(a * np.interp(nu, _NU, _CHI2_Q[q]))
    return out


def pooled_quantile(C: np.ndarray, q: float = QUANTILE) -> float:
    """Quantile ``q`` of ``|e|`` over a mixture of Gaussians ``N(0, C_k)`` with equal weights
    (scaled chi-square per component), on at most :data:`POOLED_SUBSAMPLE` evenly spread poses."""
    step = max(1, len(C) // POOLED_SUBSAMPLE)
    C = C[::step]
    tr = np.trace(C, axis1=1, axis2=2)
    tr2 = np.einsum("nij,nji->n", C, C)
    keep = tr > 0
    if not keep.any():
        return 0.0
    a, nu = tr2[keep] / tr[keep], np.clip(tr[keep] ** 2 / tr2[keep], 1.0, 3.0)
    w = keep.sum() / len(tr)  # zero-covariance poses have zero error

    def cdf(r):
        return (1.0 - w) + w * np.mean(special.gammainc(nu / 2.0, r * r / (2.0 * a)))

    single = norm_quantile(C[keep], q)
    lo, hi = 0.0, float(single.max()) * QUANTILE_BRACKET
    return float(brentq(lambda r: cdf(r) - q, lo, hi, xtol=QUANTILE_XTOL * hi, rtol=QUANTILE_RTOL))


@dataclass(frozen=True, eq=False)
class PoseErrors:
    """Per-pose error statistics over the tolerance distribution, shape (N,) each (m, rad).

    ``*_rms`` is the root mean square of the error magnitude, ``*_p95`` its 95% quantile; both
    are NaN where a pose could not be evaluated (singular, or forward kinematics failed for every
    sample).
    """

    position_rms: np.ndarray
    position_p95: np.ndarray
    orientation_rms: np.ndarray
    orientation_p95: np.ndarray


@dataclass(frozen=True)
class WorkspaceSummary:
    """Workspace figures of one error kind (position m, or orientation rad).

    ``rms`` and ``p95`` are over workspace poses and machines together; ``worst_p95`` is the
    largest per-pose 95% error (the worst pose, for 95% of the machines), at pose ``worst``
    (index into the workspace) which lies at ``worst_edge`` of the way from home to the box edge
    (1 = on the edge). ``sampled_max`` is the largest single error over every (machine, pose)
    pair drawn by Monte Carlo (None for the linearised method, whose Gaussian has no maximum); it
    grows with the number of samples.
    """

    rms: float
    p95: float
    worst_p95: float
    worst: int
    worst_edge: float
    sampled_max: float | None = None


@dataclass(frozen=True, eq=False)
class AccuracyResult:
    """Result of :func:`linearised` or :func:`monte_carlo`.

    Attributes
    ----------
    method : {"linear", "monte-carlo"}
    workspace : hexcal.workspace.BoxSample
    errors : PoseErrors
    position, orientation : WorkspaceSummary
    n_samples : int
        Machines drawn (0 for the linearised method).
    n_failed : int
        (machine, pose) pairs whose forward kinematics did not converge, left out of the figures.
    sensitivity : Sensitivity or None
        The sensitivity ranking on the same poses (the linearised method computes it on the way).
    """

    method: str
    workspace: BoxSample
    errors: PoseErrors
    position: WorkspaceSummary
    orientation: WorkspaceSummary
    n_samples: int = 0
    n_failed: int = 0
    sensitivity: "Sensitivity | None" = None


def _summary(rms_all: float, p95_all: float, per_pose_p95: np.ndarray, workspace: BoxSample,
             sampled_max: float | None = None) -> WorkspaceSummary:
    worst = int(np.nanargmax(per_pose_p95))
    return WorkspaceSummary(float(rms_all), float(p95_all), float(per_pose_p95[worst]), worst,
                            float(workspace.box.edge_fraction(workspace.offsets[worst])[0]),
                            None if sampled_max is None else float(sampled_max))


# -- linearised propagation ---------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _propagate_one(base, plat, Vr, Vp, var_wb, var_legs, var_pt, var_gain, gains, offsets, lmin, lmax, Rh, th, off,
                   cols, w, v, perm, Cp, Co, colsq):
    """Pose error covariance blocks of one box pose; returns False when unreachable or singular.

    ``cols`` (4,) are the first columns of the world_base, legs, platform_tool and gains blocks
    (:meth:`~hexcal.parameters.ParameterSpec.slices`; -1: no gains). ``w`` (8, 6, 6), ``v`` (12, 6)
    and ``perm`` (6,) are scratch space; ``colsq`` (P, 2) receives each Jacobian column's squared
    position and orientation norms, in :class:`~hexcal.parameters.ParameterSpec` order.
    """
    c_world, c_legs, c_tool, c_gain = cols[0], cols[1], cols[2], cols[3]
    M, Ms, Minv, G, Ad, C, B, X = w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]
    rhs, x, q, t, Up = v[0], v[1], v[2], v[3], v[4]
    u, uR = v[5:11, :3], v[5:11, 3:6]
    R, Ur = X[3:6, :3], X[3:6, 3:6]
    # platform pose T_A^B = [Rbox R_home, t_home + dt], Rbox = Rz Ry Rx (scipy "xyz")
    ca, sa, cb, sb = np.cos(off[3]), np.sin(off[3]), np.cos(off[4]), np.sin(off[4])
    cc, sc = np.cos(off[5]), np.sin(off[5])
    Rb = X[:3, :3]
    Rb[0, 0], Rb[0, 1], Rb[0, 2] = cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa
    Rb[1, 0], Rb[1, 1], Rb[1, 2] = sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa
    Rb[2, 0], Rb[2, 1], Rb[2, 2] = -sb, cb * sa, cb * ca
    for r in range(3):
        t[r] = th[r] + off[r]
        for s in range(3):
            R[r, s] = Rb[r, 0] * Rh[0, s] + Rb[r, 1] * Rh[1, s] + Rb[r, 2] * Rh[2, s]
    for i in range(6):
        L, u[i, 0], u[i, 1], u[i, 2] = leg_row(base, plat, R, t, i, Ms)
        if not (L >= lmin[i] and L <= lmax[i] and L > 0.0):
            return False
        q[i] = (L - offsets[i]) / gains[i]
        for k in range(3):
            uR[i, k] = u[i, 0] * R[0, k] + u[i, 1] * R[1, k] + u[i, 2] * R[2, k]
    # M^-1 column by column (mixed twist of {A} in {B} per unit leg change: the paper's J_p)
    for r in range(6):  # element loops, not slice copies (see hexcal.kinematics._fk_range)
        for s in range(6):
            M[r, s] = Ms[r, s]
    if not invert6(M, Minv, perm, rhs, x):
        return False
    # B = blockdiag(R^T, R^T) M^-1, then G = Ad(V^-1) B: body twist of {D} per unit leg change
    for j in range(6):
        for r in range(3):
            B[r, j] = R[0, r] * Minv[0, j] + R[1, r] * Minv[1, j] + R[2, r] * Minv[2, j]
            B[3 + r, j] = R[0, r] * Minv[3, j] + R[1, r] * Minv[4, j] + R[2, r] * Minv[5, j]
    adjoint_inverse6(Vr, Vp, Ad)
    matmul6(Ad, B, G)
    # Ad(U^-1), U = T_A^B T_D^A: the world_base columns (Eq. 27)
    for r in range(3):
        Up[r] = R[r, 0] * Vp[0] + R[r, 1] * Vp[1] + R[r, 2] * Vp[2] + t[r]
        for s in range(3):
            Ur[r, s] = R[r, 0] * Vr[0, s] + R[r, 1] * Vr[1, s] + R[r, 2] * Vr[2, s]
    adjoint_inverse6(Ur, Up, Ad)
    C[:, :] = 0.0
    for j in range(6):
        for r in range(6):
            a = var_wb[j] * Ad[r, j]
            for s in range(3 * (r // 3), 3 * (r // 3) + 3):  # the position and orientation blocks only
                C[r, s] += a * Ad[s, j]
        colsq[c_world + j, 0] = Ad[0, j] ** 2 + Ad[1, j] ** 2 + Ad[2, j] ** 2
        colsq[c_world + j, 1] = Ad[3, j] ** 2 + Ad[4, j] ** 2 + Ad[5, j] ** 2
    # legs (Eq. 8): dL_i = d offset_i - (u_i^T R) d a_i + u_i^T d b_i (+ q_i d gain_i)
    for i in range(6):
        gp = G[0, i] ** 2 + G[1, i] ** 2 + G[2, i] ** 2
        go = G[3, i] ** 2 + G[4, i] ** 2 + G[5, i] ** 2
        vL = var_gain[i] * q[i] ** 2 + var_legs[i, 0]
        c = c_legs + LEG_STRIDE * i  # the leg's offset, then its platform and base joint coordinates
        colsq[c, 0], colsq[c, 1] = gp, go
        for k in range(3):
            c1, c2 = uR[i, k] ** 2, u[i, k] ** 2
            vL += var_legs[i, 1 + k] * c1 + var_legs[i, 4 + k] * c2
            colsq[c + 1 + k, 0], colsq[c + 1 + k, 1] = gp * c1, go * c1
            colsq[c + 4 + k, 0], colsq[c + 4 + k, 1] = gp * c2, go * c2
        if c_gain >= 0:
            colsq[c_gain + i, 0], colsq[c_gain + i, 1] = gp * q[i] ** 2, go * q[i] ** 2
        for r in range(6):
            a = vL * G[r, i]
            for s in range(3 * (r // 3), 3 * (r // 3) + 3):
                C[r, s] += a * G[s, i]
    # platform_tool twist: identity columns
    for j in range(6):
        C[j, j] += var_pt[j]
        colsq[c_tool + j, 0] = 1.0 if j < 3 else 0.0
        colsq[c_tool + j, 1] = 0.0 if j < 3 else 1.0
    for r in range(3):
        for s in range(3):
            Cp[r, s] = C[r, s]
            Co[r, s] = C[3 + r, 3 + s]
    return True


@numba.njit(cache=True, nogil=True)
def _propagate_blocks(b0, b1, base, plat, Vr, Vp, var_wb, var_legs, var_pt, var_gain, gains, offsets, lmin, lmax, Rh,
                      th, offs, cols, Cp, Co, ok, sens):
    """Covariance blocks for the box poses of blocks ``b0..b1-1`` (:data:`PROPAGATE_BLOCK` poses
    each); per-block sums of squared column norms in ``sens`` ``(blocks, P, 2)``. Releases the
    GIL: :func:`_propagate` runs it on threads (numba's ``parallel=True`` compiles several
    seconds longer, which a user pays on the first run)."""
    n = offs.shape[0]
    block = PROPAGATE_BLOCK
    for b in range(b0, b1):
        w = np.zeros((8, 6, 6))
        v = np.zeros((12, 6))
        perm = np.empty(6, dtype=np.int64)
        colsq = np.zeros((sens.shape[1], 2))
        for p in range(b * block, min(n, (b + 1) * block)):
            good = _propagate_one(base, plat, Vr, Vp, var_wb, var_legs, var_pt, var_gain, gains, offsets, lmin, lmax,
                                  Rh, th, offs[p], cols, w, v, perm, Cp[p], Co[p], colsq)
            ok[p] = good
            if good:
                for j in range(colsq.shape[0]):
                    sens[b, j, 0] += colsq[j, 0]
                    sens[b, j, 1] += colsq[j, 1]
            else:
                Cp[p] = np.nan
                Co[p] = np.nan


_MODEL_BLOCKS = {"world_base", "legs", "platform_tool"}  # and optionally "gains"


def _columns(spec: ParameterSpec) -> np.ndarray:
    """First columns ``(4,)`` of the world_base, legs, platform_tool and gains blocks (-1: no gains)."""
    sl = spec.slices()
    if not _MODEL_BLOCKS <= set(sl) <= _MODEL_BLOCKS | {"gains"}:
        raise ValueError(f"tolerances: expected the model parameters (frames, legs, gains), got blocks {list(sl)}")
    return np.array([sl["world_base"].start, sl["legs"].start, sl["platform_tool"].start,
                     sl["gains"].start if "gains" in sl else -1], dtype=np.int64)


def _variances(tol: Tolerances) -> dict:
    sl = tol.spec.slices()
    var = tol.sigma**2
    return {
        "var_wb": np.ascontiguousarray(var[sl["world_base"]]),
        "var_legs": np.ascontiguousarray(var[sl["legs"]].reshape(6, LEG_STRIDE)),
        "var_pt": np.ascontiguousarray(var[sl["platform_tool"]]),
        "var_gain": np.ascontiguousarray(var[sl["gains"]]) if "gains" in sl else np.zeros(6),
    }


def _propagate(model: Hexapod, tol: Tolerances, workspace: BoxSample):
    """Run the compiled propagation; returns position/orientation covariance blocks ``(N, 3, 3)``
    each, a reachable mask and the squared column norms summed over good poses ``(P, 2)``."""
    n = len(workspace)
    Cp, Co = np.empty((n, 3, 3)), np.empty((n, 3, 3))
    ok = np.zeros(n, dtype=np.bool_)
    cols = _columns(tol.spec)
    sens = np.zeros((-(-n // PROPAGATE_BLOCK), tol.spec.size, 2))
    big = np.full(6, np.inf)
    c = np.ascontiguousarray
    v = _variances(tol)
    args = (
        c(model.base_joints), c(model.platform_joints), c(model.platform_tool[:3, :3]), c(model.platform_tool[:3, 3]),
        v["var_wb"], v["var_legs"], v["var_pt"], v["var_gain"], c(model.leg_gains), c(model.leg_offsets),
        -big if model.leg_min is None else c(model.leg_min), big if model.leg_max is None else c(model.leg_max),
        c(model.home[:3, :3]), c(model.home[:3, 3]), c(workspace.offsets, dtype=float), cols, Cp, Co, ok, sens,
    )
    nb = sens.shape[0]
    workers = min(nb, os.cpu_count() or 1)
    edges = [nb * w // workers for w in range(workers + 1)]
    if workers == 1:
        _propagate_blocks(0, nb, *args)
    else:  # blocks are independent and each writes only its own rows: the result does not depend on the split
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(lambda w: _propagate_blocks(edges[w], edges[w + 1], *args), range(workers)))
    colsq = sens.sum(axis=0) / max(1, int(ok.sum()))
    return Cp, Co, ok, colsq


def linearised(model: Hexapod, tolerances: Tolerances, workspace: BoxSample) -> AccuracyResult:
    """First-order pose error statistics over ``workspace`` (exact covariance propagation).

    Gaussian and uniform tolerances enter through their variances; per-pose 95% errors assume
    the linearised error is Gaussian (:func:`norm_quantile`).
    """
    Cp, Co, ok, colsq = _propagate(model, tolerances, workspace)
    if not ok.any():
        raise HexcalError("accuracy: no workspace pose is reachable and non-singular")
    errors = PoseErrors(
        np.sqrt(np.trace(Cp, axis1=1, axis2=2)), np.where(ok, norm_quantile(np.nan_to_num(Cp)), np.nan),
        np.sqrt(np.trace(Co, axis1=1, axis2=2)), np.where(ok, norm_quantile(np.nan_to_num(Co)), np.nan),
    )
    return AccuracyResult(
        "linear", workspace, errors,
        _summary(np.sqrt(np.nanmean(errors.position_rms**2)), pooled_quantile(Cp[ok]), errors.position_p95, workspace),
        _summary(np.sqrt(np.nanmean(errors.orientation_rms**2)), pooled_quantile(Co[ok]), errors.orientation_p95,
                 workspace),
        sensitivity=_ranking(colsq, tolerances),
    )


@dataclass(frozen=True, eq=False)
class Sensitivity:
    """Each parameter's contribution to the mean squared pose error over the workspace.

    The shares are first order (:func:`linearised` propagation, :attr:`method` ``"linear"``)
    whichever method gave the error figures: the Monte Carlo draws vary every parameter at once.

    Attributes
    ----------
    names : tuple of str, length P
    position_share, orientation_share : ndarray, shape (P,)
        Fraction of the mean squared position (orientation) error due to each parameter; they
        sum to 1 (zero tolerances contribute 0).
    position_gain, orientation_gain : ndarray, shape (P,)
        RMS over the workspace of the error per unit parameter error (m per unit, rad per unit):
        what a tolerance of 1 would cost, independent of the tolerance set.
    position_order, orientation_order : ndarray of int, shape (P,)
        Parameters by decreasing position share (ties: orientation share), and by decreasing
        orientation share (ties: position share). The two orders can differ completely: a base
        rotation about z moves the tool's orientation much more than its position.
    method : str
        ``"linear"``: where the shares come from.
    """

    names: tuple
    position_share: np.ndarray
    orientation_share: np.ndarray
    position_gain: np.ndarray
    orientation_gain: np.ndarray
    position_order: np.ndarray
    orientation_order: np.ndarray
    method: str = "linear"

    def group_shares(self, spec: ParameterSpec) -> dict:
        """Shares summed per group: joints, leg offsets, frames (and gains), ``{group: (position,
        orientation)}``."""
        groups = {}
        for k, name in enumerate(self.names):
            groups.setdefault(parameter_group(name), []).append(k)
        return {g: (float(self.position_share[i].sum()), float(self.orientation_share[i].sum())) for g, i in groups.items()}


def parameter_group(name: str) -> str:
    """The tolerance group of a parameter: ``joints``, ``offsets``, ``frames`` or ``gains``."""
    if name.startswith(("world_base", "platform_tool")):
        return "frames"
    if name.endswith(".offset"):
        return "offsets"
    if name.endswith(".gain"):
        return "gains"
    return "joints"


def sensitivity(model: Hexapod, tolerances: Tolerances, workspace: BoxSample) -> Sensitivity:
    """Rank parameters by their share of the mean squared pose error (first order: parameter j
    contributes ``sigma_j^2 mean_k |J_k[:, j]|^2``, the terms of the propagated trace)."""
    _, _, ok, colsq = _propagate(model, tolerances, workspace)
    if not ok.any():
        raise HexcalError("accuracy: no workspace pose is reachable and non-singular")
    return _ranking(colsq, tolerances)


def _ranking(colsq: np.ndarray, tolerances: Tolerances) -> Sensitivity:
    """Shares and ranking from the mean squared Jacobian column norms ``(P, 2)``."""
    contrib = colsq * tolerances.sigma[:, None] ** 2
    total = contrib.sum(axis=0)
    share = np.divide(contrib, total, out=np.zeros_like(contrib), where=total > 0)
    return Sensitivity(tolerances.spec.names, share[:, 0], share[:, 1], np.sqrt(colsq[:, 0]), np.sqrt(colsq[:, 1]),
                       np.lexsort((-share[:, 1], -share[:, 0])), np.lexsort((-share[:, 0], -share[:, 1])))


# -- Monte Carlo --------------------------------------------------------------------------------


@numba.njit(cache=True, parallel=True)
def _mc_kernel(Wr, Wt, Vr, Vt, base, plat, offsets, gains, readings, P0, D0t, D0r, tol, max_iter, perr, oerr):
    """Forward kinematics of every perturbed machine ``s`` at every reading ``k`` (warm start at
    the nominal platform pose), and the error magnitudes from the nominal tool pose
    (``perr``/``oerr`` (S, N), NaN where not converged)."""
    S, N = perr.shape
    for s in numba.prange(S):
        M = np.empty((6, 6))
        f = np.empty(6)
        dx = np.empty(6)
        perm = np.empty(6, dtype=np.int64)
        R = np.empty((3, 3))
        t = np.empty(3)
        lengths = np.empty(6)
        for k in range(N):
            for i in range(6):
                lengths[i] = gains[s, i] * readings[k, i] + offsets[s, i]
            for r in range(3):  # element loops, not slice copies (see hexcal.kinematics._fk_range)
                t[r] = P0[k, r, 3]
                for c in range(3):
                    R[r, c] = P0[k, r, c]
            ok, it, worst = fk_one(base[s], plat[s], lengths, R, t, tol, max_iter, M, f, dx, perm)
            if not ok:
                perr[s, k] = np.nan
                oerr[s, k] = np.nan
                continue
            # tool pose D = W [R t] V
            Rd = Wr[s] @ (R @ Vr[s])
            td = Wr[s] @ (R @ Vt[s] + t) + Wt[s]
            d0 = td[0] - D0t[k, 0]
            d1 = td[1] - D0t[k, 1]
            d2 = td[2] - D0t[k, 2]
            perr[s, k] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            E = D0r[k] @ Rd  # R0^T R: rotation from nominal to actual, in the nominal tool frame
            vx = E[2, 1] - E[1, 2]
            vy = E[0, 2] - E[2, 0]
            vz = E[1, 0] - E[0, 1]
            sin2 = np.sqrt(vx * vx + vy * vy + vz * vz)  # 2 sin(angle)
            cos2 = E[0, 0] + E[1, 1] + E[2, 2] - 1.0  # 2 cos(angle)
            oerr[s, k] = np.arctan2(sin2, cos2)


def monte_carlo(
    model: Hexapod,
    tolerances: Tolerances,
    workspace: BoxSample,
    n_samples: int,
    *,
    seed: int = 0,
    chunk: int = MC_CHUNK,
    progress=None,
) -> AccuracyResult:
    """Pose error statistics by Sobol quasi-Monte Carlo through the full nonlinear kinematics.

    ``n_samples`` machines, the rows of :meth:`Tolerances.sample` drawn a chunk at a time, are
    each solved at the nominal leg readings of every workspace pose. ``progress(done, total)`` is
    called after each block of ``chunk`` machines (raise from it, e.g. ``KeyboardInterrupt``, to
    stop; nothing is returned then).
    """
    if n_samples < 2:
        raise HexcalError("monte carlo: need at least 2 samples")
    spec = tolerances.spec
    P0 = workspace.platform(model)
    D0 = model.world_base @ P0 @ model.platform_tool
    D0t, D0r = np.ascontiguousarray(D0[:, :3, 3]), np.ascontiguousarray(np.swapaxes(D0[:, :3, :3], 1, 2))
    readings = np.ascontiguousarray(model.readings_for(joint_lengths(model, P0)))
    draw = tolerances.sampler(seed)
    n = len(workspace)
    perr, oerr = np.empty((n_samples, n)), np.empty((n_samples, n))
    for s in range(0, n_samples, chunk):
        a = perturbed_arrays(model, spec, draw(min(chunk, n_samples - s)))
        c = np.ascontiguousarray
        W, V = a["world_base"], a["platform_tool"]
        _mc_kernel(c(W[:, :3, :3]), c(W[:, :3, 3]), c(V[:, :3, :3]), c(V[:, :3, 3]), c(a["base_joints"]),
                   c(a["platform_joints"]), c(a["leg_offsets"]), c(a["leg_gains"]), readings, c(P0), D0t, D0r,
                   DEFAULT_TOL, DEFAULT_MAX_ITER, perr[s : s + chunk], oerr[s : s + chunk])
        if progress is not None:
            progress(min(n_samples, s + chunk), n_samples)
    failed = ~np.isfinite(perr)
    if failed.all():
        raise HexcalError("monte carlo: forward kinematics failed for every sample; the tolerances are far too large")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns stay NaN
        errors = PoseErrors(
            np.sqrt(np.nanmean(perr**2, axis=0)), np.nanquantile(perr, QUANTILE, axis=0),
            np.sqrt(np.nanmean(oerr**2, axis=0)), np.nanquantile(oerr, QUANTILE, axis=0),
        )
    good = ~failed
    return AccuracyResult(
        "monte-carlo", workspace, errors,
        _summary(np.sqrt(np.mean(perr[good] ** 2)), np.quantile(perr[good], QUANTILE), errors.position_p95,
                 workspace, perr[good].max()),
        _summary(np.sqrt(np.mean(oerr[good] ** 2)), np.quantile(oerr[good], QUANTILE), errors.orientation_p95,
                 workspace, oerr[good].max()),
        n_samples=n_samples, n_failed=int(failed.sum()),
    )
