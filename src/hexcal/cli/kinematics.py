"""``hexcal ik`` and ``hexcal fk``: leg readings from tool poses and back."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..kinematics import forward_kinematics, inverse_kinematics
from ..io.measurement_file import read_legs, read_poses, write_legs
from ..io.tables import write_table
from .common import check_output_file, console, data_units, err_console, load_model, model_argument, unit_options


def _within_limits(model, readings) -> np.ndarray:
    L = model.actual_lengths(readings)
    ok = np.ones(len(L), dtype=bool)
    if model.leg_min is not None:
        ok &= np.all(L >= model.leg_min, axis=1)
    if model.leg_max is not None:
        ok &= np.all(L <= model.leg_max, axis=1)
    return ok


@click.command("ik")
@model_argument
@click.argument("poses_path", metavar="POSES.csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path), help="Leg file to write.")
@unit_options
def ik_command(model_path, poses_path, output, length_unit, angle_unit):
    """Leg readings (l1..l6) that put the tool frame {D} at each pose of POSES.csv (x y z rx ry rz in {W}).

    Readings are commanded lengths (joint-to-joint length minus the leg offset), exactly as the
    measurement file's l1..l6. A `within_limits` column flags stroke-limit violations.
    """
    mf = load_model(model_path)
    units = data_units(mf, length_unit, angle_unit)
    T, ids = read_poses(poses_path, units)
    check_output_file(output, [model_path, poses_path])
    q = inverse_kinematics(mf.model, T)
    ok = _within_limits(mf.model, q)
    write_legs(output, q, ids, units, mf.model.readings, extra={"within_limits": list(ok)})
    if not ok.all():
        bad = [i for i, k in zip(ids, ok) if not k]
        err_console.print(f"warning: {len(bad)} poses outside the stroke limits: {', '.join(bad[:10])}")
    console.print(f"wrote {len(ids)} rows to {output}")


@click.command("fk")
@model_argument
@click.argument("legs_path", metavar="LEGS.csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path), help="Pose file to write.")
@click.option("--tol", type=click.FloatRange(min=0, min_open=True), default=1e-12, show_default=True,
              help="Leg residual tolerance, metres.")
@unit_options
def fk_command(model_path, legs_path, output, tol, length_unit, angle_unit):
    """Tool poses (x y z rx ry rz of {D} in {W}) for the leg readings l1..l6 of LEGS.csv.

    Newton's method from the home pose; rows that do not converge are written with empty pose
    cells and `converged` = false, and listed on stderr.
    """
    mf = load_model(model_path)
    units = data_units(mf, length_unit, angle_unit)
    q, ids = read_legs(legs_path, units, mf.model.readings)
    check_output_file(output, [model_path, legs_path])
    fk = forward_kinematics(mf.model, q, tol=tol)
    poses = np.where(fk.converged[:, None, None], fk.poses, np.eye(4))
    values = units.pose_from_si(poses)
    cols = {name: [float(v) if c else "" for v, c in zip(values[:, k], fk.converged)]
            for k, name in enumerate(("x", "y", "z", "rx", "ry", "rz"))}
    write_table(output, ("id",) + tuple(cols) + ("converged",), [list(ids)] + list(cols.values()) + [list(fk.converged)])
    if not fk.all_converged:
        bad = [i for i, c in zip(ids, fk.converged) if not c]
        err_console.print(f"warning: forward kinematics did not converge for {len(bad)} rows: {', '.join(bad[:10])}")
    console.print(f"wrote {len(ids)} rows to {output}")


COMMANDS = [ik_command, fk_command]
