"""``hexcal validate``: held-out errors of a calibrated model on new measurements."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np
from rich.table import Table

from ..errors import HexcalError
from ..io.atomic import write_text
from ..io.model_file import read_targets
from ..io.results import summary_document
from ..measurements import PointMeasurements, session_labels
from ..parameters import CalibrationState
from ..validation import refit_session, score
from .calibrate import residual_table
from .common import console, err_console, fmt_angle, fmt_length, load_model, model_argument, prepare_output_dir, unit_options
from .measurement_options import calibrator_settings, load_data, measurement_options


def _targets(mf, path, data) -> np.ndarray | None:
    """Target positions in {D} (SI) from the model file's ``[targets]`` table, in ``data``'s order."""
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
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for validation.json (per-pose errors).")
@click.option("--force", is_flag=True, help="Overwrite an existing validation.json in --out.")
@unit_options
def validate_command(model_path, measurements_path, nominal_path, refit_session, points_path, quaternion_order,
                     formulation, sigma_position, sigma_orientation, sigma_point, sigma_leg, targets_route, per_session,
                     loss, per_pose, out, force, length_unit, angle_unit, outlier_level=1e-3):
    """Held-out errors of CALIBRATED.toml on MEASUREMENTS.csv (data it was not fitted to).

    Pose errors come from forward kinematics of the leg readings (position and orientation);
    leg residuals are the actual lengths from the readings minus the inverse kinematics of the
    measured poses. With --refit-session the geometry is kept and only the world frame and leg
    offsets (the tracker placement and the homing of a new day) are re-estimated on this data.
    """
    mf = load_model(model_path)
    units = mf.units
    data = load_data(mf, measurements_path, points_path, quaternion_order, length_unit, angle_unit, model_path)
    if out is not None:
        prepare_output_dir(out, ["validation.json"], force)
    settings = calibrator_settings(mf, sigma_position, sigma_orientation, sigma_point, sigma_leg, formulation,
                                   targets_route, per_session, loss, model_path, outlier_level)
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
    console.print(residual_table(f"Held-out errors on {measurements_path.name}"
                                 + (" (session parameters re-fitted)" if refit_session else ""), rows, units))
    if per_pose:
        t = Table(title="Per pose")
        t.add_column("id")
        for name, _ in rows:
            for col in ("position", "orientation", "legs RMS"):
                t.add_column(f"{col} {name.split()[0]}", justify="right")
        for k, pid in enumerate(data.ids):
            cells = []
            for _, s in rows:
                cells.append(fmt_length(s.position[k], units))
                cells.append(fmt_angle(s.orientation[k], units) if s.orientation is not None else "-")
                cells.append(fmt_length(float(np.sqrt(np.mean(s.legs[k] ** 2))), units) if s.legs is not None else "-")
            t.add_row(pid, *cells)
        console.print(t)
    cal = refits.get("after (calibrated)")
    if cal is not None and cal.outliers_:
        console.print(f"outliers flagged in the session refit: {', '.join(o['id'] for o in cal.outliers_)}")
    if out is not None:
        doc = {"measurements": str(measurements_path), "refit_session": bool(refit_session),
               "errors": {name: summary_document(s, data.ids, units) for name, s in rows}}
        write_text(out / "validation.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
        console.print(f"wrote {out / 'validation.json'}")


COMMANDS = [validate_command]
