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
  same columns as :func:`hexcal.jacobian.pose_jacobian`, from their factors
  (:func:`hexcal.jacobian.twist_maps_at`) without forming the ``(N, 6, P)`` Jacobian, block by
  block; the blocks of parameters are found in the :class:`~hexcal.parameters.ParameterSpec`.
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

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import special, stats
from scipy.optimize import brentq
from scipy.stats import qmc

from .errors import HexcalError
from .frames import twist_transform
from .jacobian import twist_maps_at
from .kernels import for_blocks
from .kinematics import DEFAULT_MAX_ITER, DEFAULT_TOL, joint_lengths, solve_platform
from .model import Hexapod
from .parameters import ParameterSpec
from .workspace import BoxSample, box_rotations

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
LEG_STRIDE = 7  # columns per leg in the legs block: offset, platform joint x y z, base joint x y z
SHARE_DECIMALS = 12  # sensitivity shares equal to this many decimals rank as ties
MC_CHUNK = 512  # Monte Carlo machines per progress call
MC_PAIRS = 1 << 16  # (machine, pose) pairs per batched forward-kinematics call (bounded memory)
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


_MODEL_BLOCKS = {"world_base", "legs", "platform_tool"}  # and optionally "gains"


def _check_blocks(spec: ParameterSpec) -> None:
    sl = spec.slices()
    if not _MODEL_BLOCKS <= set(sl) <= _MODEL_BLOCKS | {"gains"}:
        raise ValueError(f"tolerances: expected the model parameters (frames, legs, gains), got blocks {list(sl)}")


def _variances(tol: Tolerances) -> dict:
    sl = tol.spec.slices()
    var = tol.sigma**2
    return {
        "var_wb": np.ascontiguousarray(var[sl["world_base"]]),
        "var_legs": np.ascontiguousarray(var[sl["legs"]].reshape(6, LEG_STRIDE)),
        "var_pt": np.ascontiguousarray(var[sl["platform_tool"]]),
        "var_gain": np.ascontiguousarray(var[sl["gains"]]) if "gains" in sl else np.zeros(6),
    }


def _propagate_block(model: Hexapod, var: dict, sl: dict, offsets: np.ndarray):
    """Covariance blocks of the box poses of coordinates ``offsets`` ``(n, 6)``: position and orientation
    ``(n, 3, 3)`` each (NaN where unreachable or singular), the mask of good poses and the squared
    position / orientation norms of each Jacobian column summed over the good poses ``(P, 2)``.

    ``C = J diag(sigma^2) J^T`` in the paper's factorised form: the frame columns are ``Ad(U^-1)``,
    a leg's columns are its column of ``G`` times ``dL_i = d offset_i - (u_i^T R) d a_i +
    u_i^T d b_i + q_i d gain_i`` (Eq. 8), the tool columns the identity.
    """
    off = np.ascontiguousarray(offsets.T)
    maps = twist_maps_at(model, box_rotations(model, off), model.home[:3, 3, None] + off[:3])
    L, G, Ad, u, uR = maps.lengths, maps.legs, maps.world, maps.u, maps.uR
    lmin = -np.inf if model.leg_min is None else model.leg_min
    lmax = np.inf if model.leg_max is None else model.leg_max
    with np.errstate(invalid="ignore"):
        ok = maps.regular & np.all((L >= lmin) & (L <= lmax) & (L > 0.0), axis=1)
    q = (L - model.leg_offsets) / model.leg_gains
    vl = var["var_legs"]
    vL = var["var_gain"] * q**2 + vl[:, 0] + np.sum(vl[:, 1:4] * uR**2 + vl[:, 4:7] * u**2, axis=-1)  # (n, 6)
    cov = []
    for rows in (slice(0, 3), slice(3, 6)):
        A, Gb = Ad[:, rows], G[:, rows]
        C = (A * var["var_wb"]) @ np.swapaxes(A, 1, 2) + (Gb * vL[:, None]) @ np.swapaxes(Gb, 1, 2)
        C += np.diag(var["var_pt"][rows])
        C[~ok] = np.nan
        cov.append(C)
    g = G[ok]
    gn = np.stack([np.sum(g[:, :3] ** 2, axis=1), np.sum(g[:, 3:] ** 2, axis=1)], axis=-1)  # (m, 6 legs, 2)
    colsq = np.zeros((max(s.stop for s in sl.values()), 2))
    a = Ad[ok]
    colsq[sl["world_base"]] = np.stack([np.sum(a[:, :3] ** 2, axis=(0, 1)), np.sum(a[:, 3:] ** 2, axis=(0, 1))], axis=-1)
    legs = np.empty((6, LEG_STRIDE, 2))
    legs[:, 0] = gn.sum(axis=0)
    legs[:, 1:4] = np.einsum("mik,mij->ijk", gn, uR[ok] ** 2)
    legs[:, 4:7] = np.einsum("mik,mij->ijk", gn, u[ok] ** 2)
    colsq[sl["legs"]] = legs.reshape(6 * LEG_STRIDE, 2)
    if "gains" in sl:
        colsq[sl["gains"]] = np.einsum("mik,mi->ik", gn, q[ok] ** 2)
    colsq[sl["platform_tool"]] = np.repeat(np.eye(2), 3, axis=0) * len(g)
    return cov[0], cov[1], ok, colsq


def _propagate(model: Hexapod, tol: Tolerances, workspace: BoxSample):
    """The linearised propagation over ``workspace``, block by block (:func:`~hexcal.kernels.for_blocks`):
    position/orientation covariance blocks ``(N, 3, 3)`` each, the reachable mask and the mean
    squared Jacobian column norms over the good poses ``(P, 2)``."""
    _check_blocks(tol.spec)
    n = len(workspace)
    var, sl = _variances(tol), tol.spec.slices()
    offsets = np.asarray(workspace.offsets, dtype=float)
    parts = for_blocks(n, lambda b: _propagate_block(model, var, sl, offsets[b]))
    if not parts:
        return np.empty((0, 3, 3)), np.empty((0, 3, 3)), np.zeros(0, dtype=bool), np.zeros((tol.spec.size, 2))
    Cp, Co, ok = (np.concatenate([p[k] for p in parts]) for k in range(3))
    colsq = sum(p[3] for p in parts) / max(1, int(ok.sum()))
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
        Parameters by decreasing position share (ties, equal to :data:`SHARE_DECIMALS` decimals:
        orientation share), and by decreasing orientation share (ties: position share). The two orders can differ completely: a base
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
    key = -np.round(share, SHARE_DECIMALS)  # equal in theory (e.g. the three base-frame rotations' orientation
    # shares) must tie whatever the summation's rounding, so that the second key decides
    return Sensitivity(tolerances.spec.names, share[:, 0], share[:, 1], np.sqrt(colsq[:, 0]), np.sqrt(colsq[:, 1]),
                       np.lexsort((key[:, 1], key[:, 0])), np.lexsort((key[:, 0], key[:, 1])))


# -- Monte Carlo --------------------------------------------------------------------------------


def _mc_errors(a: dict, readings: np.ndarray, P0: np.ndarray, D0: np.ndarray):
    """Forward kinematics of every perturbed machine ``s`` of the geometry ``a``
    (:func:`perturbed_arrays`) at every reading ``k`` ``(N, 6)``, warm-started at the nominal
    platform pose ``P0[k]``, and the error magnitudes from the nominal tool pose ``D0[k]``:
    position and orientation ``(S, N)`` each, NaN where not converged."""
    S, N = a["leg_gains"].shape[0], readings.shape[0]
    pairs = np.repeat  # machine s's geometry for each of its N poses
    lengths = a["leg_gains"][:, None] * readings[None] + a["leg_offsets"][:, None]  # (S, N, 6)
    R, t, conv, _, _ = solve_platform(pairs(a["base_joints"], N, axis=0), pairs(a["platform_joints"], N, axis=0),
                                      lengths.reshape(-1, 6), np.tile(P0[:, :3, :3], (S, 1, 1)),
                                      np.tile(P0[:, :3, 3], (S, 1)), tol=DEFAULT_TOL, max_iter=DEFAULT_MAX_ITER)
    P = np.zeros((S * N, 4, 4))
    P[:, :3, :3], P[:, :3, 3], P[:, 3, 3] = R, t, 1.0
    D = pairs(a["world_base"], N, axis=0) @ P @ pairs(a["platform_tool"], N, axis=0)
    D0 = np.tile(D0, (S, 1, 1))
    perr = np.linalg.norm(D[:, :3, 3] - D0[:, :3, 3], axis=1)
    E = np.swapaxes(D0[:, :3, :3], 1, 2) @ D[:, :3, :3]  # R0^T R: nominal to actual, in the nominal tool frame
    sin2 = np.linalg.norm(np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]]), axis=0)
    oerr = np.arctan2(sin2, np.trace(E, axis1=1, axis2=2) - 1.0)  # from 2 sin(angle) and 2 cos(angle)
    perr[~conv], oerr[~conv] = np.nan, np.nan
    return perr.reshape(S, N), oerr.reshape(S, N)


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
    readings = model.readings_for(joint_lengths(model, P0))
    draw = tolerances.sampler(seed)
    n = len(workspace)
    perr, oerr = np.empty((n_samples, n)), np.empty((n_samples, n))
    step = max(1, MC_PAIRS // max(1, n))  # machines per forward-kinematics batch
    for s in range(0, n_samples, chunk):
        y = draw(min(chunk, n_samples - s))
        for m in range(0, len(y), step):
            rows = slice(s + m, s + min(len(y), m + step))
            perr[rows], oerr[rows] = _mc_errors(perturbed_arrays(model, spec, y[m:m + step]), readings, P0, D0)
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
