"""``hexcal validate``: held-out errors of a calibrated model on new measurements."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import HexcalError
from . import display
from .calibrate import RMS_COLUMNS, residual_table
from .common import (
    accept_suspect_option,
    check_quality,
    console,
    err_console,
    force_option,
    json_option,
    load_model,
    model_argument,
    note,
    out_option,
    prepare_output_dir,
    print_json,
    quiet_option,
    unit_options,
)
from .measurement_options import calibrator_settings, load_data, measurement_options


def _targets(mf, path, data):
    """Target positions in {D} (SI) from the model file's ``[targets]`` table, in ``data``'s order."""
    import numpy as np

    from ..io.model_file import read_targets
    from ..measurements import PointMeasurements

    if not isinstance(data, PointMeasurements):
        return None
    table = read_targets(mf, path)
    if table is None:
        raise HexcalError(f"{path}: [targets]: missing; point data need the calibrated target positions "
                          "(written by hexcal calibrate --points)")
    missing = [k for k in data.targets if k not in table]
    if missing:
        raise HexcalError(f"{path}: [targets]: no position for target {missing[0]!r}")
    return np.array([table[k] for k in data.targets])


#: Default ``--cv-folds``: :data:`hexcal.validation.SESSION_FOLDS`, kept here so that the help
#: needs no numerical import.
CV_FOLDS = 5


def _state(model_path, data, refit: bool, settings: dict, folds: int):
    """The state that scores ``data``, the session refit (or None) and its K-fold cross-fit (or None)."""
    from ..measurements import session_labels
    from ..parameters import CalibrationState
    from ..validation import cross_fit_session, refit_session

    mf = load_model(model_path)
    targets = _targets(mf, model_path, data)
    if not refit:
        return CalibrationState(mf.model, targets, session_labels(data.sessions)), None, None
    per_session = settings.pop("per_session")
    if targets is not None:
        settings["targets"] = dict(zip(data.targets, targets))
    cal = refit_session(mf.model, data, per_session, **settings)
    return cal.state_, cal, cross_fit_session(mf.model, data, per_session, folds, **settings)


def _print_scatter(name, cv) -> None:
    """The mean over folds and the fold-to-fold scatter of a cross-fit's RMS errors."""
    import math

    parts = []
    for label, attr, kind in RMS_COLUMNS:
        mean, scatter = cv.mean(attr), cv.scatter(attr)
        if math.isfinite(mean):
            unit, scale = display.unit_for([mean, scatter], kind)
            parts.append(f"{label} {display.number(mean / scale)} ± {display.number(scatter / scale)} {unit}")
    console.print(f"{name}, {len(cv.folds)}-fold cross-fitted, mean ± fold-to-fold scatter: " + ", ".join(parts),
                  markup=False, soft_wrap=True)


@click.command("validate")
@model_argument
@click.argument("measurements_path", metavar="MEASUREMENTS.csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--nominal", "nominal_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The nominal MODEL.toml, to report the errors before calibration too.")
@click.option("--refit-session", is_flag=True,
              help="Re-estimate only the per-session parameters (world frame, leg offsets; gains with "
                   "--per-session ...,gains) on this data first, and report them cross-fitted too.")
@click.option("--cv-folds", "cv_folds", type=click.IntRange(2, None), default=CV_FOLDS, show_default=True,
              metavar="K", help="--refit-session: folds of the cross-fitted figure (session parameters fitted on "
                                "K-1 folds of this data, scored on the held-out one).")
@measurement_options
@click.option("--per-pose", is_flag=True, help="Also print the errors of every pose.")
@out_option("Folder for validation.json (per-pose errors).", folder=True, required=False)
@force_option
@accept_suspect_option
@unit_options
@quiet_option
@json_option
def validate_command(model_path, measurements_path, nominal_path, refit_session, cv_folds, points_path,
                     quaternion_order, formulation, sigma_position, sigma_orientation, sigma_point, sigma_leg,
                     targets_route, per_session, loss, per_pose, out, force, length_unit, angle_unit,
                     outlier_level=1e-3, as_json=False, accept_suspect=False):
    """Held-out errors of CALIBRATED.toml on MEASUREMENTS.csv (data it was not fitted to).

    Pose errors come from forward kinematics of the leg readings (position and orientation);
    leg residuals are the actual lengths from the readings minus the inverse kinematics of the
    measured poses. With --refit-session the geometry is kept and only the world frame and leg
    offsets (the tracker placement and the homing of a new day; the encoder gains too with
    --per-session world_base,offsets,gains) are re-estimated on this data. Scored on the poses it
    was fitted to, that refit is optimistic; the cross-fitted rows refit on K-1 of K folds of the
    poses and score the held-out fold, and print the fold-to-fold scatter.
    """
    from ..io.atomic import write_text
    from ..io.results import read_calibration

    _check_cv_folds(refit_session)
    mf = load_model(model_path)
    units = mf.units
    if refit_session:  # the refit starts from this calibration: it must be one to trust
        check_quality(read_calibration(mf, model_path), model_path, accept_suspect)
    data = load_data(mf, measurements_path, points_path, quaternion_order, length_unit, angle_unit, model_path)
    if out is not None:
        prepare_output_dir(out, ["validation.json"], force)
    settings = calibrator_settings(mf, sigma_position, sigma_orientation, sigma_point, sigma_leg, formulation,
                                   targets_route, per_session, loss, model_path, outlier_level)
    if "calibration" not in mf.raw:
        err_console.print(f"warning: {model_path} has no [calibration] table: it looks like a nominal model, so "
                          "'after' below is not a calibrated model's error", markup=False, soft_wrap=True)
    rows, refits, crossed = _score_models(data, model_path, nominal_path, refit_session, settings, cv_folds)
    _warn_about_data(rows, data, measurements_path, refit_session)
    _print_errors(rows, crossed, data, measurements_path, refit_session, cv_folds, units, per_pose)
    cal = refits.get("after (calibrated)")
    _print_refit_notes(cal)
    doc = _validation_document(rows, crossed, cal, data, measurements_path, refit_session, cv_folds, units)
    if out is not None:
        write_text(out / "validation.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
        console.print(f"wrote {out / 'validation.json'}")
    if as_json:
        print_json(doc)


def _check_cv_folds(refit_session: bool) -> None:
    """A usage error for --cv-folds without --refit-session: the folds cross-fit the session
    refit, and without it nothing is fitted to the data, so there is nothing to cross-fit."""
    from click.core import ParameterSource

    given = click.get_current_context().get_parameter_source("cv_folds") is not ParameterSource.DEFAULT
    if given and not refit_session:
        raise click.UsageError("--cv-folds applies with --refit-session (its folds cross-fit the session refit); "
                               "without it nothing is fitted to this data")


def _score_models(data, model_path, nominal_path, refit_session: bool, settings: dict, cv_folds: int):
    """Scores of the nominal (if given and scorable) and calibrated models on ``data``: the rows
    ``[(name, score)]``, and per name the session refit and its cross-fit (those with one)."""
    from ..measurements import PointMeasurements
    from ..validation import score

    rows, refits, crossed = [], {}, {}
    with console.status("validating..."):
        for name, path in (("before (nominal)", nominal_path), ("after (calibrated)", model_path)):
            if path is None:
                continue
            if isinstance(data, PointMeasurements) and path == nominal_path and "targets" not in load_model(path).raw:
                note(f"no 'before (nominal)' row: point data are scored with target positions, and {path} has no "
                     "[targets] table; add the targets' CAD positions in {D} to it (name = [x, y, z]) to score the "
                     "nominal model")
                continue
            state, cal, cv = _state(path, data, refit_session, dict(settings), cv_folds)
            rows.append((name, score(state, data)))
            refits[name] = cal
            if cv is not None:
                crossed[name] = cv
    return rows, refits, crossed


def _warn_about_data(rows, data, measurements_path, refit_session: bool) -> None:
    """Warnings on poses whose forward kinematics failed, and on several sessions scored by one world frame."""
    import numpy as np

    from ..measurements import session_labels

    for name, s in rows:  # pose errors exist only where the forward kinematics converged
        failed = [pid for pid, p in zip(data.ids, s.position) if not np.isfinite(p)]
        if failed:
            err_console.print(f"warning: {name}: forward kinematics did not converge for {len(failed)} of {len(data)} "
                              f"poses ({', '.join(failed[:10])}{', ...' if len(failed) > 10 else ''}); the pose "
                              "errors are over the others", markup=False, soft_wrap=True)
    labels = session_labels(data.sessions)
    if not refit_session and labels != ("1",):  # "1": the label of a file without a session column
        err_console.print(f"warning: {measurements_path} holds session(s) {', '.join(labels)}; the model file carries "
                          "one world frame and one set of leg offsets, which score every pose here: use "
                          "--refit-session for data of another day")


def _print_errors(rows, crossed, data, measurements_path, refit_session: bool, cv_folds: int, units,
                  per_pose: bool) -> None:
    """The table of held-out errors (with the cross-fitted rows), their fold scatter and the per-pose tables."""
    import numpy as np

    table_rows = [r for name, s in rows
                  for r in [(name, s)] + ([(f"{name.split()[0]}, {cv_folds}-fold cross-fitted", crossed[name].pooled)]
                                          if name in crossed else [])]
    display.show(residual_table(f"Held-out errors on {measurements_path.name}"
                                + (" (session parameters re-fitted)" if refit_session else ""), table_rows, units))
    for name, cv in crossed.items():
        _print_scatter(name, cv)
    if per_pose:
        columns = [("id", "text"), ("position", "length"), ("orientation", "angle"), ("legs RMS", "length")]
        for name, s in rows:
            cells = [[pid, s.position[k], s.orientation[k] if s.orientation is not None else None,
                      float(np.sqrt(np.mean(s.legs[k] ** 2))) if s.legs is not None else None]
                     for k, pid in enumerate(data.ids)]
            display.show(display.table(f"Per pose: {name}", columns, cells))


def _print_refit_notes(cal) -> None:
    """The outliers the session refit ``cal`` (or None) flagged, and what it could not identify."""
    if cal is not None and cal.outliers_:
        console.print(f"outliers flagged in the session refit: {', '.join(o['id'] for o in cal.outliers_)}")
    if cal is not None and cal.unidentifiable_:
        err_console.print("warning: the session refit cannot see "
                          + "; ".join(u["description"] for u in cal.unidentifiable_)
                          + ": measure a wider spread of poses, or re-fit fewer per-session parameters",
                          markup=False, soft_wrap=True)


def _validation_document(rows, crossed, cal, data, measurements_path, refit_session: bool, cv_folds: int,
                         units) -> dict:
    """validation.json: the errors of every row and, with cross-fits, the session refit ``cal`` and its folds."""
    from ..io.results import cross_validation_document, parameters_document, summary_document

    doc = {"measurements": str(measurements_path), "refit_session": bool(refit_session),
           "errors": {name: summary_document(s, data.ids, units) for name, s in rows}}
    if crossed:
        doc["per_session"] = list(cal.per_session)
        doc["session_refit"] = {"rank": cal.rank_, "status": cal.status_,
                                "parameters": parameters_document(cal, units, free_only=True)}
        doc["cross_fitted"] = {name: {"k": cv_folds, "seed": 0, **cross_validation_document(cv, units)}
                               for name, cv in crossed.items()}
    return doc

COMMANDS = [validate_command]
