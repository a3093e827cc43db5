"""``result.json``: everything a calibration found, in the model file's units.

Keys: ``n_poses``, ``n_parameters``, ``rank``, ``iterations``, ``converged``, ``method``, ``gauge``,
``sigma``, ``variance_factor``, ``history`` (``{iteration, rmspe, rmsoe}``, iteration 0 = nominal),
``parameters`` (``{name, unit, nominal, estimate, std, identifiable, fixed}``; ``std`` is null when
unidentifiable), ``unidentifiable``, ``singular_values``, ``residuals`` (``before`` / ``after``
summaries and per-pose errors), ``excluded`` (pose ids), ``covariance`` (of the parameter
corrections, model units, order of ``parameters``) and ``units``.
"""

from __future__ import annotations

import json

import numpy as np

from ..identification import Calibrator, ResidualSummary
from .atomic import write_text
from .units import Units

__all__ = ["result_document", "write_result", "parameter_unit_scales"]


def parameter_unit_scales(kinds, units: Units) -> np.ndarray:
    """SI value per model-file unit for each parameter kind (length, angle, gain)."""
    table = {"length": units.length_scale, "angle": units.angle_scale, "gain": units.length_scale}
    return np.array([table[k] for k in kinds])


def _summary(s: ResidualSummary, ids, units: Units) -> dict:
    ls, a = units.length_scale, units.angle_scale
    return {
        "rms_position": s.rms_position / ls,
        "max_position": s.max_position / ls,
        "rms_orientation": s.rms_orientation / a,
        "max_orientation": s.max_orientation / a,
        "per_pose": [
            {"id": i, "position": float(p / ls), "orientation": float(o / a)}
            for i, p, o in zip(ids, s.position, s.orientation)
        ],
    }


def _num(x):
    x = float(x)
    return None if not np.isfinite(x) else x


def result_document(cal: Calibrator, units: Units, ids) -> dict:
    """The ``result.json`` content of a fitted calibrator; ``ids`` are the fitted poses' ids."""
    scale = parameter_unit_scales(cal.spec_.units, units)
    unit_name = {"length": units.length, "angle": units.angle, "gain": f"{units.length}/reading"}
    params = [
        {
            "name": n,
            "unit": unit_name[k],
            "nominal": _num(nv / sc),
            "estimate": _num(ev / sc),
            "std": _num(sd / sc),
            "identifiable": bool(ok),
            "fixed": bool(fx),
        }
        for n, k, nv, ev, sd, ok, fx, sc in zip(
            cal.names_, cal.spec_.units, cal.nominal_values_, cal.estimate_values_, cal.std_,
            cal.identifiable_, cal.fixed_, scale,
        )
    ]
    ls, a = units.length_scale, units.angle_scale
    return {
        "n_poses": cal.n_poses_,
        "n_parameters": len(cal.names_),
        "rank": cal.rank_,
        "iterations": cal.n_iter_,
        "converged": bool(cal.converged_),
        "method": cal.method,
        "gauge": cal.gauge,
        "sigma": {"position": cal.sigma_position / ls, "orientation": cal.sigma_orientation / a},
        "variance_factor": cal.variance_factor_,
        "history": [{"iteration": h["iteration"], "rmspe": h["rmspe"] / ls, "rmsoe": h["rmsoe"] / a} for h in cal.history_],
        "parameters": params,
        "unidentifiable": cal.unidentifiable_,
        "singular_values": [float(s) for s in cal.singular_values_],
        "residuals": {
            "before": _summary(cal.residuals_before_, ids, units),
            "after": _summary(cal.residuals_after_, ids, units),
        },
        "excluded": list(cal.excluded_),
        "covariance": (cal.covariance_ / np.outer(scale, scale)).tolist(),
        "units": units.to_dict(),
    }


def write_result(path, document: dict) -> None:
    """Write ``result.json`` atomically (sorted keys are not used: the order above is the order)."""
    write_text(path, json.dumps(document, indent=1, allow_nan=False) + "\n")
