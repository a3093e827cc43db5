"""``hexcal validate``: held-out errors of a calibrated model on new measurements."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import HexcalError
from . import display
from .calibrate import residual_table
from .common import (
    accept_suspect_option,
    check_quality,
    console,
    err_console,
    force_option,
    json_option,
    load_model,
    model_argument,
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


def _state(model_path, data, refit: bool, settings: dict):
    from ..measurements import session_labels
    from ..parameters import CalibrationState
    from ..validation import refit_session

    mf = load_model(model_path)
    targets = _targets(mf, model_path, data)
    if not refit:
        return mf, CalibrationState(mf.model, targets, session_labels(data.sessions)), None
    per_session = settings.pop("per_session")
    if targets is not None:
        settings["targets"] = dict(zip(data.targets, targets))
    cal = refit_session(mf.model, data, per_session, **settings)
    return mf, cal.state_, cal


@click.command("validate")
@model_argument
@click.argument("measurements_path", metavar="MEASUREMENTS.csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--nominal", "nominal_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The nominal MODEL.toml, to report the errors before calibration too.")
@click.option("--refit-session", is_flag=True,
              help="Re-estimate only the per-session parameters (world frame, leg offsets) on this data first.")
@measurement_options
@click.option("--per-pose", is_flag=True, help="Also print the errors of every pose.")
@out_option("Folder for validation.json (per-pose errors).", folder=True, required=False)
@force_option
@accept_suspect_option
@unit_options
@quiet_option
@json_option
def validate_command(model_path, measurements_path, nominal_path, refit_session, points_path, quaternion_order,
                     formulation, sigma_position, sigma_orientation, sigma_point, sigma_leg, targets_route, per_session,
                     loss, per_pose, out, force, length_unit, angle_unit, outlier_level=1e-3, quiet=False,
                     as_json=False, accept_suspect=False):
    """Held-out errors of CALIBRATED.toml on MEASUREMENTS.csv (data it was not fitted to).

    Pose errors come from forward kinematics of the leg readings (position and orientation);
    leg residuals are the actual lengths from the readings minus the inverse kinematics of the
    measured poses. With --refit-session the geometry is kept and only the world frame and leg
    offsets (the tracker placement and the homing of a new day) are re-estimated on this data.
    """
    import numpy as np

    from ..io.atomic import write_text
    from ..io.results import read_calibration, summary_document
    from ..measurements import PointMeasurements, session_labels
    from ..validation import score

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
    rows, refits = [], {}
    with console.status("validating..."):
        for name, path in (("before (nominal)", nominal_path), ("after (calibrated)", model_path)):
            if path is None:
                continue
            if isinstance(data, PointMeasurements) and path == nominal_path and "targets" not in load_model(path).raw:
                err_console.print(f"note: no 'before (nominal)' row: point data are scored with target positions, and "
                                  f"{path} has no [targets] table; add the targets' CAD positions in {{D}} to it "
                                  "(name = [x, y, z]) to score the nominal model", markup=False, soft_wrap=True)
                continue
            _, state, cal = _state(path, data, refit_session, dict(settings))
            rows.append((name, score(state, data)))
            refits[name] = cal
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
    display.show(residual_table(f"Held-out errors on {measurements_path.name}"
                                + (" (session parameters re-fitted)" if refit_session else ""), rows, units))
    if per_pose:
        columns = [("id", "text"), ("position", "length"), ("orientation", "angle"), ("legs RMS", "length")]
        for name, s in rows:
            cells = [[pid, s.position[k], s.orientation[k] if s.orientation is not None else None,
                      float(np.sqrt(np.mean(s.legs[k] ** 2))) if s.legs is not None else None]
                     for k, pid in enumerate(data.ids)]
            display.show(display.table(f"Per pose: {name}", columns, cells))
    cal = refits.get("after (calibrated)")
    if cal is not None and cal.outliers_:
        console.print(f"outliers flagged in the session refit: {', '.join(o['id'] for o in cal.outliers_)}")
    if out is not None:
        doc = {"measurements": str(measurements_path), "refit_session": bool(refit_session),
               "errors": {name: summary_document(s, data.ids, units) for name, s in rows}}
        write_text(out / "validation.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
        console.print(f"wrote {out / 'validation.json'}")
    if as_json:
        print_json({"measurements": str(measurements_path), "refit_session": bool(refit_session),
                    "errors": {name: summary_document(s, data.ids, units) for name, s in rows}})


COMMANDS = [validate_command]
