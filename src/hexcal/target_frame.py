"""The CAD-aligned target frame: calibrated point targets expressed where a drawing puts them.

With point targets, {D} is only the frame the target coordinates are given in. The fit holds
``T_D^A`` at its nominal value and the platform gauge (the platform joints' best rigid fit onto the
nominal ones) fixes {A}, so the calibrated targets can sit a rigid motion (often millimetres) away
from their CAD positions while their layout agrees to micrometres. :func:`express_in_cad_frame`
re-expresses a fit in the frame {D'} in which the calibrated targets best fit (least squares) the
given CAD positions ``c_k``: with ``G`` that fit (``G p_k ~ c_k``), ``p_k' = G p_k`` and
``T_D'^A = T_D^A G^-1``. Every prediction is unchanged; ``T_D'^A`` becomes a calibrated quantity.

The covariance follows to first order. A change ``dp`` of the targets moves the aligned ones by
``P R dp``, with ``R`` the rotation of ``G`` and ``P = I - A (A^T A)^-1 A^T`` the projection off the
rigid motions of the aligned constellation (``A`` stacks ``[I, -[p_k']x]``), and moves ``T_D'^A`` by
the body twist ``(A^T A)^-1 A^T R dp``; a body twist ``d`` of ``T_D^A`` becomes ``Ad_G d``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import IdentificationError
from .frames import adjoint_inverse, invert, rigid_fit, skew, twist_from_transform, twist_transform

__all__ = ["TargetFrame", "express_in_cad_frame"]


@dataclass(frozen=True, eq=False)
class TargetFrame:
    """How a fit's targets were aligned to CAD positions.

    Attributes
    ----------
    names : tuple of str
        Target names, in the order of the arrays.
    cad : ndarray, shape (K, 3)
        The given CAD positions in {D}, m.
    transform : ndarray, shape (4, 4)
        ``G``: coordinates in the fit's {D} to the CAD-aligned {D'} (``p' = G p``).
    residuals : ndarray, shape (K, 3)
        Aligned calibrated positions minus the CAD positions, m: the layout's departure from the drawing.
    """

    names: tuple
    cad: np.ndarray
    transform: np.ndarray
    residuals: np.ndarray

    @property
    def rms(self) -> float:
        """RMS distance between the aligned calibrated targets and their CAD positions, m."""
        return float(np.sqrt(np.mean(np.sum(self.residuals**2, axis=1))))


def express_in_cad_frame(cal, cad: dict) -> TargetFrame:
    """Re-express a fitted calibrator (point targets, :class:`~hexcal.identification.Calibrator`)
    in the CAD-aligned {D'}, in place: ``state_``, ``model_``, ``targets_``, ``correction_``,
    ``estimate_values_``, ``covariance_``, ``std_``, ``identifiable_`` and ``fixed_`` (``platform_tool``
    is then calibrated, not held). ``cad`` maps every target name to its position in {D} ``(3,)``, m.
    Needs three or more targets off a common line."""
    names = tuple(cal.target_names_)
    missing = [k for k in names if k not in cad]
    if missing:
        raise IdentificationError(f"targets: no CAD position for target {missing[0]!r}")
    C = np.array([np.asarray(cad[k], dtype=float).reshape(3) for k in names])
    sv = np.linalg.svd(C - C.mean(axis=0), compute_uv=False) if len(C) >= 2 else np.zeros(3)
    if len(C) < 3 or sv[1] <= 1e-6 * sv[0]:
        raise IdentificationError(
            f"targets frame 'cad': the alignment to CAD positions needs at least 3 targets off a common line "
            f"(the fit has {len(C)}{' on a line' if len(C) >= 3 else ''})")
    state, spec = cal.state_, cal.spec_
    G = rigid_fit(state.targets, C)
    R = G[:3, :3]
    q = state.targets @ R.T + G[:3, 3]
    V = state.model.platform_tool
    new = state.replace(model=state.model.replace(platform_tool=V @ invert(G)), targets=q)

    sl = spec.slices()
    tool = sl["platform_tool"]
    L = np.eye(spec.size)  # first-order map of the parameter corrections
    L[tool, tool] = adjoint_inverse(invert(G))
    if "targets" in sl:
        K = len(q)
        A = np.concatenate([np.broadcast_to(np.eye(3), (K, 3, 3)), -skew(q)], axis=2).reshape(3 * K, 6)
        M = np.linalg.solve(A.T @ A, A.T)
        Rb = np.kron(np.eye(K), R)
        t = sl["targets"]
        L[t, t] = (np.eye(3 * K) - A @ M) @ Rb
        L[tool, t] = M @ Rb
    cov = L @ cal.covariance_ @ L.T

    correction = np.array(cal.correction_)
    V_nominal = V @ invert(twist_transform(correction[tool]))
    correction[tool] = twist_from_transform(invert(V_nominal) @ new.model.platform_tool)
    if "targets" in sl:
        correction[sl["targets"]] += (q - state.targets).ravel()
        cal.identifiable_[tool] = cal.identifiable_[sl["targets"]].all()
    cal.fixed_[tool] = False
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    std[~cal.identifiable_] = np.nan
    std[cal.fixed_] = 0.0
    cal.state_, cal.model_, cal.targets_ = new, new.model, q
    cal.correction_, cal.estimate_values_ = correction, cal.nominal_values_ + correction
    cal.covariance_, cal.std_ = cov, std
    return TargetFrame(names, C, G, q - C)
