"""``result.json``: everything a calibration found, in the model file's units.

Keys: ``n_poses``, ``n_parameters``, ``rank``, ``iterations``, ``converged``, ``status`` (why the
iterations stopped: ``converged``, ``iteration_limit``, ``damping_limit`` or
``step_failed_kinematics``), ``message`` (the reason in words), ``method``, ``gauge``,
``sigma``, ``variance_factor``, ``history`` (``{iteration, rmspe, rmsoe}``, iteration 0 = nominal),
``parameters`` (``{name, unit, nominal, estimate, std, identifiable, fixed}``; ``std`` is null when
unidentifiable), ``unidentifiable``, ``singular_values``, ``residuals`` (``before`` / ``after``
summaries and per-pose errors), ``excluded`` (pose ids), ``covariance`` (of the parameter
corrections, model units, order of ``parameters``) and ``units``.

Measurement-type keys: ``measurement`` (``"pose"``, ``"legs"``: implicit formulation, or
``"points"``), ``formulation``, ``loss``, ``sessions`` (labels, reference first),
``outliers`` (``{id, session, standardized_residual}``), ``residual_scale``, ``suggested_poses``
(poses that would let the data see the directions it cannot, or null), ``targets``
(``{name: [x, y, z]}`` in {D}, when point targets were used; with the registration route, the
registered constellation), ``targets_frame`` (which {D} those coordinates are in, see
:func:`targets_frame_document`) and ``registration`` (per-pose rigid fit RMS, registration
route). Residual summaries add ``rms_legs``/``max_legs`` and a per-pose ``legs`` RMS when leg
residuals exist; values that were not measured are null. ``hexcal calibrate --cv K`` adds
``cross_validation`` (``folds``: ``{fold, n_train, test_ids, errors}``, ``pooled``, ``mean``: the
mean over folds of their RMS values, and ``scatter``: their fold-to-fold standard deviation).
``quality`` is the fit-quality verdict (``{status: ok|suspect|failed, reasons: [...]}``, see
:mod:`hexcal.quality`).

Provenance: ``provenance`` (``{hexcal, date, command, inputs: [{role, path, sha256, bytes}]}``,
see :func:`provenance_document`); ``held_out`` (``{n_poses, source, before, after}``: errors on
poses the fit did not use, when known, e.g. by ``hexcal demo``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from ..errors import InputFileError
from ..identification import Calibrator, ResidualSummary
from ..model import Hexapod
from ..parameters import ParameterSpec
from ..quality import STATUSES, Verdict, assess
from ..terms import CONDITION_COLUMNS, ConditionRanges
from ..workspace import Box
from .atomic import write_text
from .model_file import ModelFile, unknown_key
from .units import Units

__all__ = [
    "result_document",
    "write_result",
    "parameter_unit_scales",
    "summary_document",
    "cross_validation_document",
    "parameters_document",
    "CalibrationRecord",
    "CALIBRATION_KEYS",
    "calibration_table",
    "read_calibration",
    "ResultParameters",
    "read_result",
    "hexcal_version",
    "targets_frame_document",
    "provenance_document",
    "targets_frame_note",
]


def hexcal_version() -> str:
    """The installed hexcal version, or ``"unknown"`` when running from a source tree."""
    try:
        return version("hexcal")
    except PackageNotFoundError:
        return "unknown"


def provenance_document(inputs, argv=None, now=None) -> dict:
    """Where a result comes from: hexcal's version, the UTC date, the command line (``argv``,
    default ``sys.argv``) and each input file ``(role, path)`` with its SHA-256 and size, so that
    a signed-off report names exactly the data it was computed from."""
    import hashlib
    import shlex
    import sys
    from datetime import datetime, timezone
    from pathlib import Path

    argv = list(sys.argv if argv is None else argv)
    files = []
    for role, path in inputs:
        data = Path(path).read_bytes()
        files.append({"role": role, "path": str(path), "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)})
    when = (now or datetime.now(timezone.utc)).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    return {"hexcal": hexcal_version(), "date": when, "command": shlex.join(["hexcal", *argv[1:]]), "inputs": files}


def parameter_unit_scales(kinds, units: Units) -> np.ndarray:
    """SI value per model-file unit for each parameter kind (length, angle, gain, compliance)."""
    table = {"length": units.length_scale, "angle": units.angle_scale, "gain": units.length_scale,
             "compliance": units.length_scale, "expansion": 1.0}
    return np.array([table[k] for k in kinds])


def summary_document(s: ResidualSummary, ids, units: Units) -> dict:
    """A residual summary in file units: RMS/max values and per-pose errors (null where not measured)."""
    ls, a = units.length_scale, units.angle_scale
    n = len(ids)
    orient = s.orientation if s.orientation is not None else np.full(n, np.nan)
    legs = np.sqrt(np.mean(s.legs**2, axis=1)) if s.legs is not None else None
    out = {
        "rms_position": _num(s.rms_position / ls),
        "max_position": _num(s.max_position / ls),
        "rms_orientation": _num(s.rms_orientation / a),
        "max_orientation": _num(s.max_orientation / a),
    }
    if legs is not None:
        out["rms_legs"] = _num(s.rms_legs / ls)
        out["max_legs"] = _num(s.max_legs / ls)
    out["per_pose"] = [
        {"id": i, "position": _num(p / ls), "orientation": _num(o / a), **({"legs": _num(legs[k] / ls)} if legs is not None else {})}
        for k, (i, p, o) in enumerate(zip(ids, s.position, orient))
    ]
    return out


def cross_validation_document(cv, units: Units) -> dict:
    """The ``cross_validation`` entry: per-fold held-out summaries and the pooled one."""
    ids = [i for f in cv.folds for i in f.test_ids]
    return {
        "folds": [{"fold": f.fold, "n_train": f.n_train, "test_ids": list(f.test_ids),
                   "errors": summary_document(f.errors, f.test_ids, units)} for f in cv.folds],
        "pooled": summary_document(cv.pooled, ids, units),
        "mean": {key: _num(cv.mean(key) / (units.angle_scale if "orientation" in key else units.length_scale))
                 for key in ("rms_position", "rms_orientation", "rms_legs")},
        "scatter": {key: _num(cv.scatter(key) / (units.angle_scale if "orientation" in key else units.length_scale))
                    for key in ("rms_position", "rms_orientation", "rms_legs")},
    }


def _num(x):
    x = float(x)
    return None if not np.isfinite(x) else x


def suggested_poses_document(cal, units: Units, sp: dict | None) -> dict | None:
    """The poses that would let the data see its unseen directions (``sp``, from
    :func:`hexcal.planning.suggest_poses`; ``null`` when none): the number of directions, and per
    pose the tool pose ``x y z rx ry rz`` and readings ``l1 ... l6``."""
    if sp is None:
        return None
    v = units.pose_from_si(sp["poses"])
    q = sp["readings"] / (units.length_scale if cal.model_.readings == "length" else 1.0)
    keys = ("x", "y", "z", "rx", "ry", "rz")
    return {"directions": int(sp["directions"]),
            "poses": [dict(zip(keys, map(float, p))) | {f"l{i + 1}": float(r[i]) for i in range(6)} for p, r in zip(v, q)]}


def parameters_document(cal: Calibrator, units: Units, free_only: bool = False) -> list:
    """The ``parameters`` entries ``{name, unit, nominal, estimate, std, identifiable, fixed}`` of a
    fitted calibrator, in file units (only the free parameters with ``free_only``)."""
    scale = parameter_unit_scales(cal.spec_.units, units)
    unit_name = {"length": units.length, "angle": units.angle, "gain": f"{units.length}/reading",
                 "compliance": f"{units.length}/N", "expansion": "1/K"}
    return [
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
        if not (free_only and fx)
    ]


def result_document(cal: Calibrator, units: Units, ids, suggested: dict | None = None,
                    verdict: Verdict | None = None) -> dict:
    """The ``result.json`` content of a fitted calibrator; ``ids`` are the fitted poses' ids,
    ``suggested`` the poses :func:`hexcal.planning.suggest_poses` advises (or None) and ``verdict``
    its quality verdict (default: :func:`hexcal.quality.assess`)."""
    verdict = verdict or assess(cal, units)
    scale = parameter_unit_scales(cal.spec_.units, units)
    params = parameters_document(cal, units)
    ls, a = units.length_scale, units.angle_scale
    return {
        "n_poses": cal.n_poses_,
        "n_parameters": len(cal.names_),
        "rank": cal.rank_,
        "iterations": cal.n_iter_,
        "converged": bool(cal.converged_),
        "status": cal.status_,
        "message": cal.message_,
        "method": cal.method,
        "gauge": cal.gauge,
        "sigma": {"position": cal.sigma_position / ls, "orientation": cal.sigma_orientation / a},
        "variance_factor": cal.variance_factor_,
        "quality": verdict.to_dict(),
        "history": [{"iteration": h["iteration"], "rmspe": _num(h["rmspe"] / ls), "rmsoe": _num(h["rmsoe"] / a),
                     "rmsle": _num(h.get("rmsle", np.nan) / ls)} for h in cal.history_],
        "parameters": params,
        "unidentifiable": cal.unidentifiable_,
        "singular_values": [float(s) for s in cal.singular_values_],
        "residuals": {
            "before": summary_document(cal.residuals_before_, ids, units),
            "after": summary_document(cal.residuals_after_, ids, units),
        },
        "excluded": list(cal.excluded_),
        "covariance": (cal.covariance_ / np.outer(scale, scale)).tolist(),
        "units": units.to_dict(),
        **_measurement_entries(cal, units, suggested),
        **({"prior": prior_document(cal, units)} if len(cal.prior_) else {}),
    }


def _prior_in_units(cal: Calibrator, units: Units) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit scales, prior values and prior sigmas of a MAP fit's prior parameters (model units)."""
    pr = cal.prior_
    scale = parameter_unit_scales(cal.spec_.units, units)[pr.index]
    return scale, (pr.reference + pr.mean) / scale, pr.sigma / scale


def prior_document(cal: Calibrator, units: Units) -> dict:
    """The Gaussian prior of a MAP fit (model units): each parameter's prior value and sigma beside
    its estimate, posterior standard deviation and the share of its information from the data
    (``1 - posterior variance / prior variance``: near 0 when the prior decides it), the rank of
    the data with and without the prior, and what the prior determines that the data cannot see."""
    pr = cal.prior_
    scale, mean, sigma = _prior_in_units(cal, units)
    rows = []
    for j, k in enumerate(pr.index):
        std = cal.std_[k]
        rows.append({"name": cal.names_[k], "value": float(mean[j]), "sigma": float(sigma[j]),
                     "estimate": float(cal.estimate_values_[k] / scale[j]), "std": _num(std / scale[j]),
                     "data_share": _num(1.0 - (std / pr.sigma[j]) ** 2),
                     "determined_by_prior": bool(cal.prior_determined_[k])})
    return {"source": cal.prior.source, "rank_data": int(cal.rank_), "rank_with_prior": int(cal.prior_rank_),
            "note": "rank, 'identifiable' and 'unidentifiable' are the data's; the directions below are set by the "
                    "prior and not seen by the data",
            "parameters": rows, "determined_by_prior": cal.prior_directions_}


def _measurement_entries(cal: Calibrator, units: Units, suggested: dict | None) -> dict:
    ls = units.length_scale
    out = {
        "measurement": cal.kind_,
        "formulation": cal.formulation,
        "loss": cal.loss,
        "sessions": list(cal.sessions_),
        "outliers": cal.outliers_,
        "residual_scale": _num(cal.residual_scale_),
        "suggested_poses": suggested_poses_document(cal, units, suggested),
    }
    if len(cal.targets_):
        out["targets"] = {k: [float(v / ls) for v in p] for k, p in zip(cal.target_names_, cal.targets_)}
        out["targets_frame"] = targets_frame_document(cal, units)
    if cal.registration_ is not None:
        reg = cal.registration_
        out["registration"] = [{"id": i, "rms": float(r / ls)} for i, r in zip(reg.measurements.ids, reg.rms)]
    return out


def targets_frame_document(cal: Calibrator, units: Units) -> dict:
    """The ``targets_frame`` entry: ``frame`` (``"gauge"`` or ``"cad"``) and ``note`` (what the
    target coordinates mean, :func:`targets_frame_note`); with ``"cad"``, also ``rms`` and
    ``residuals`` (aligned calibrated positions minus CAD positions, ``{name: [x, y, z]}``) and
    ``transform`` (the pose ``x y z a1 a2 a3`` of the alignment ``G``, ``p' = G p``)."""
    tf = getattr(cal, "target_frame_", None)
    if tf is None:
        return {"frame": "gauge", "note": targets_frame_note("gauge")}
    ls = units.length_scale
    rms = tf.rms / ls
    return {"frame": "cad", "note": targets_frame_note("cad", f"{rms:.4g} {units.length}"), "rms": rms,
            "residuals": {k: [float(v / ls) for v in r] for k, r in zip(tf.names, tf.residuals)},
            "transform": [float(v) for v in units.pose_from_si(tf.transform)]}


def targets_frame_note(frame: str, rms: str = "") -> str:
    """What calibrated target coordinates mean, for the model file's comment and the report."""
    if frame == "cad":
        return ("The target positions are in the CAD-aligned {D}: the frame in which the calibrated targets best "
                "fit (least squares) the CAD positions given to hexcal calibrate; [frames].platform_tool is that "
                f"frame. After the alignment the layout departs from the CAD positions by {rms} RMS.")
    return ("The target positions are in {D}, the frame these coordinates define: where it sits on the platform "
            "is fixed by the calibration's gauge (the platform joints' best rigid fit onto the nominal ones), so the "
            "whole layout can sit a rigid motion (often millimetres) away from CAD positions while the layout "
            "itself is calibrated. To compare with a drawing, calibrate with --targets-frame cad and the CAD "
            "positions ([targets] in the model file, or --targets FILE).")


def write_result(path, document: dict) -> None:
    """Write ``result.json`` atomically (sorted keys are not used: the order above is the order)."""
    write_text(path, json.dumps(document, indent=1, allow_nan=False) + "\n")


# -- calibration record ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationRecord:
    """The ``[calibration]`` table of a calibrated model file, in SI.

    Attributes
    ----------
    names : tuple of str
        Parameter names (the :class:`~hexcal.parameters.ParameterSpec` order).
    correction : ndarray, shape (P,)
        The identified correction y (calibrated minus nominal), SI.
    spec : ParameterSpec
    info : dict
        The other keys (tool, measurements, n_poses, rank, ...), as written.
    quality : Verdict or None
        The fit-quality verdict (None in records written before hexcal kept one).
    measured_box : Box or None
        The box around home spanned by the measured poses (:meth:`hexcal.workspace.Box.spanned`):
        outside it a compensation extrapolates (None in records written before hexcal kept one).
    measured_conditions : ConditionRanges or None
        The range of each operating condition the model's terms read, over the measured poses (None
        when the record has none: no such term, or written before hexcal kept them).
    """

    names: tuple
    correction: np.ndarray
    spec: ParameterSpec
    info: dict
    quality: Verdict | None = None
    measured_box: Box | None = None
    measured_conditions: ConditionRanges | None = None


# the keys of the [calibration] record (calibration_table writes them; read_calibration knows no others)
CALIBRATION_KEYS = ("tool", "measurements", "n_poses", "rank", "method", "gauge", "converged", "rms_position",
                    "rms_orientation", "parameters", "correction", "quality", "measured_box", "measured_conditions", "prior")
PRIOR_KEYS = ("source", "rank_with_prior", "parameters", "value", "sigma", "determined_by_prior")


def calibration_table(cal: Calibrator, units: Units, measurements: str, verdict: Verdict | None = None,
                      measured_box: Box | None = None, measured_conditions: ConditionRanges | None = None) -> dict:
    """The ``[calibration]`` TOML table of a fitted calibrator, in model-file ``units``, with its
    quality verdict (default: :func:`hexcal.quality.assess`) as ``[calibration.quality]`` and the
    box spanned by the measured poses as ``[calibration.measured_box]`` (``translation``,
    ``rotation`` half-ranges around home, when given) and the ranges of the operating conditions
    as ``[calibration.measured_conditions]`` (``column = [low, high]``; written, empty if need be,
    whenever the model has a term that reads a condition)."""
    verdict = verdict or assess(cal, units)
    scale = parameter_unit_scales(cal.spec_.units, units)
    after = cal.residuals_after_
    return {
        "tool": f"hexcal {hexcal_version()}",
        "measurements": str(measurements),
        "n_poses": int(cal.n_poses_),
        "rank": int(cal.rank_),
        "method": cal.method,
        "gauge": cal.gauge,
        "converged": bool(cal.converged_),
        "rms_position": float(after.rms_position / units.length_scale),
        "rms_orientation": float(after.rms_orientation / units.angle_scale),
        "parameters": list(cal.names_),
        "correction": [float(v) for v in cal.correction_ / scale],
        "quality": verdict.to_dict(),
        **({"measured_box": {"translation": measured_box.translation / units.length_scale,
                             "rotation": measured_box.rotation / units.angle_scale}} if measured_box else {}),
        **({"measured_conditions": {c: [v / _condition_scale(c, units) for v in r]
                                    for c, r in measured_conditions.ranges.items()}}
           if measured_conditions is not None and any(t.columns for t in cal.model_.terms) else {}),
        **({"prior": prior_record(cal, units)} if len(cal.prior_) else {}),
    }


def _condition_scale(column: str, units: Units) -> float:
    """SI per unit of a condition in a model file's record: the file's angle unit for angles, else
    the kind's first unit (degC, N, N*m; :data:`hexcal.io.units.CONDITION_UNITS`)."""
    return units.angle_scale if CONDITION_COLUMNS[column] == "angle" else 1.0


def prior_record(cal: Calibrator, units: Units) -> dict:
    """The ``[calibration.prior]`` table of a MAP fit (model units): where the prior came from, its
    values and sigmas, and the parameters it determines that the data cannot see, so that a model
    file says which of its numbers are the prior's rather than the measurements'."""
    _, mean, sigma = _prior_in_units(cal, units)
    return {"source": cal.prior.source or "given", "rank_with_prior": int(cal.prior_rank_),
            "parameters": [cal.names_[k] for k in cal.prior_.index],
            "value": [float(v) for v in mean], "sigma": [float(v) for v in sigma],
            "determined_by_prior": [cal.names_[k] for k in np.flatnonzero(cal.prior_determined_)]}


def _model_entries(names, model: Hexapod, path, key: str) -> tuple[ParameterSpec, np.ndarray]:
    """The model's parameters among a calibration's ``names`` (which may add session and target
    parameters): their spec, and their positions in ``names``."""
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise InputFileError(path, "expected a list of parameter names", key=key)
    spec = ParameterSpec.for_model(model, gains=any(n.endswith(".gain") for n in names))
    where = {n: k for k, n in enumerate(names)}
    missing = [n for n in spec.names if n not in where]
    if missing:
        raise InputFileError(path, f"lacks {missing[0]}: expected the {spec.size} parameters of this model "
                                   f"({spec.names[0]}, {spec.names[1]}, ...)", key=key)
    return spec, np.array([where[n] for n in spec.names])


def read_calibration(mf: ModelFile, path) -> CalibrationRecord | None:
    """The calibration record of a model file, or None when it has no ``[calibration]`` table.
    Session and target parameters of the fit, if any, are left out: the record is the model's."""
    table = mf.raw.get("calibration")
    if table is None:
        return None
    if not isinstance(table, dict):
        raise InputFileError(path, "expected a table", key="[calibration]")
    for key in table:
        if key not in CALIBRATION_KEYS:
            raise unknown_key(path, key, CALIBRATION_KEYS, f"[calibration].{key}")
    names, values = table.get("parameters"), table.get("correction")
    spec, index = _model_entries(names, mf.model, path, "[calibration].parameters")
    _check_numbers(values, len(names), path, "[calibration].correction")
    y = np.array(values, dtype=float)[index] * parameter_unit_scales(spec.units, mf.units)
    _check_prior(table.get("prior"), path)
    info = {k: v for k, v in table.items()
            if k not in ("parameters", "correction", "quality", "measured_box", "measured_conditions")}
    return CalibrationRecord(spec.names, y, spec, info, _quality(table.get("quality"), path),
                             _measured_box(table.get("measured_box"), path, mf.units),
                             _measured_conditions(table.get("measured_conditions"), path, mf.units))


def _check_prior(table, path) -> None:
    """Check a ``[calibration.prior]`` record (kept as written, in the record's ``info``)."""
    if table is None:
        return
    key = "[calibration.prior]"
    if not isinstance(table, dict):
        raise InputFileError(path, "expected a table", key=key)
    for name in table:
        if name not in PRIOR_KEYS:
            raise unknown_key(path, name, PRIOR_KEYS, f"{key}.{name}")
    names = table.get("parameters")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputFileError(path, "expected a list of parameter names", key=f"{key}.parameters")
    for name in ("value", "sigma"):
        _check_numbers(table.get(name), len(names), path, f"{key}.{name}")


def _check_numbers(values, n: int, path, key: str) -> None:
    """Check that ``values`` is a list of ``n`` finite numbers, one per parameter."""
    if not isinstance(values, list) or len(values) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        raise InputFileError(path, f"expected {n} finite numbers, one per parameter", key=key)


def _measured_box(table, path, units: Units) -> Box | None:
    """The ``[calibration.measured_box]`` box, checked and in SI (None when the record has none)."""
    if table is None:
        return None
    key = "[calibration.measured_box]"
    if not isinstance(table, dict) or set(table) != {"translation", "rotation"}:
        raise InputFileError(path, "expected a table with translation and rotation", key=key)
    values = {}
    for name, scale in (("translation", units.length_scale), ("rotation", units.angle_scale)):
        v = table[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise InputFileError(path, f"expected a non-negative number, got {v!r}", key=f"{key}.{name}")
        values[name] = v * scale
    return Box(**values)


def _measured_conditions(table, path, units: Units) -> ConditionRanges | None:
    """The ``[calibration.measured_conditions]`` ranges, checked and in SI (None when the record has
    none)."""
    if table is None:
        return None
    key = "[calibration.measured_conditions]"
    if not isinstance(table, dict):
        raise InputFileError(path, "expected a table of condition ranges (column = [low, high])", key=key)
    ranges = {}
    for column, r in table.items():
        if column not in CONDITION_COLUMNS:
            raise unknown_key(path, column, tuple(CONDITION_COLUMNS), f"{key}.{column}")
        if not (isinstance(r, list) and len(r) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in r) and r[0] <= r[1]):
            raise InputFileError(path, f"expected [low, high], two finite numbers with low <= high, got {r!r}",
                                 key=f"{key}.{column}")
        ranges[column] = tuple(v * _condition_scale(column, units) for v in r)
    return ConditionRanges(ranges)


def _quality(table, path) -> Verdict | None:
    """The ``[calibration.quality]`` verdict, checked (None when the record has none)."""
    if table is None:
        return None
    key = "[calibration.quality]"
    if not isinstance(table, dict) or set(table) - {"status", "reasons"}:
        raise InputFileError(path, "expected a table with status and reasons", key=key)
    status, reasons = table.get("status"), table.get("reasons", [])
    if status not in STATUSES:
        raise InputFileError(path, f"expected one of {', '.join(STATUSES)}, got {status!r}", key=f"{key}.status")
    if not isinstance(reasons, list) or not all(isinstance(r, str) for r in reasons):
        raise InputFileError(path, "expected a list of strings", key=f"{key}.reasons")
    return Verdict(status, tuple(reasons))


# -- result.json ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ResultParameters:
    """The parameter vector and covariance of a ``result.json``, converted to SI.

    ``nominal``, ``estimate``, ``std`` ``(P,)``; ``identifiable``, ``fixed`` bool ``(P,)``;
    ``covariance`` ``(P, P)`` of the corrections; ``kinds`` as :attr:`ParameterSpec.units`.
    """

    names: tuple
    kinds: tuple
    nominal: np.ndarray
    estimate: np.ndarray
    std: np.ndarray
    identifiable: np.ndarray
    fixed: np.ndarray
    covariance: np.ndarray
    document: dict


def read_result(path, model: Hexapod) -> ResultParameters:
    """Read ``result.json`` of the calibration that produced ``model``; checks that it belongs to it
    (its estimated joints and offsets must be the model's)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise InputFileError(path, "expected a JSON object (hexcal's result.json)")
    for key in ("parameters", "covariance", "units"):
        if key not in doc:
            raise InputFileError(path, "missing (is this hexcal's result.json?)", key=key)
    try:
        units = Units(**doc["units"])
    except (TypeError, ValueError) as exc:
        raise InputFileError(path, str(exc), key="units") from None
    params = doc["parameters"]
    if not isinstance(params, list) or not all(isinstance(p, dict) for p in params):
        raise InputFileError(path, "expected a list of parameter objects", key="parameters")
    all_names = [p.get("name") for p in params]
    spec, index = _model_entries(all_names, model, path, "parameters")
    params = [params[k] for k in index]  # the model's (a fit may add session and target parameters)
    names = spec.names
    scale = parameter_unit_scales(spec.units, units)

    def column(key, allow_null=False):
        out = np.empty(spec.size)
        for k, p in enumerate(params):
            v = p.get(key)
            if v is None and allow_null:
                out[k] = np.nan
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputFileError(path, f"parameter {names[k]}: {key} is {v!r}, not a number", key="parameters")
            else:
                out[k] = v
        return out * scale

    nominal, estimate, std = column("nominal"), column("estimate"), column("std", allow_null=True)
    flags = {k: np.array([bool(p.get(k)) for p in params]) for k in ("identifiable", "fixed")}
    try:
        cov = np.array(doc["covariance"], dtype=float) if isinstance(doc["covariance"], list) else None
    except (TypeError, ValueError):
        cov = None
    if cov is None or cov.shape != (len(all_names), len(all_names)):
        raise InputFileError(path, f"expected a {len(all_names)} x {len(all_names)} matrix of numbers",
                             key="covariance")
    cov = cov[np.ix_(index, index)] * np.outer(scale, scale)
    # joints and offsets are absolute values: they must be the model's
    own = spec.reference_values(model)
    sl = spec.slices()["legs"]
    bad = np.flatnonzero(~np.isclose(estimate[sl], own[sl], rtol=1e-9, atol=1e-12))
    if bad.size:
        k = sl.start + bad[0]
        raise InputFileError(
            path,
            f"does not belong to this model: {names[k]} is {estimate[k]:.9g} m in it and {own[k]:.9g} m in the model",
            key="parameters",
        )
    return ResultParameters(names, spec.units, nominal, estimate, std, flags["identifiable"], flags["fixed"], cov, doc)
