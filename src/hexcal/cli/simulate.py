"""``hexcal simulate``: write a synthetic campaign (nominal model, truth, measurements)."""

from __future__ import annotations

from pathlib import Path

import click

from ..io.units import ANGLE_UNITS, LENGTH_UNITS, Units
from .common import (box_options, console, force_option, load_model, out_option, prepare_output_dir, quiet_option,
                     seed_option, workspace_box)

DESIGNS = {"docking-simulator": "docking_simulator", "precision-hexapod": "precision_hexapod"}  # in hexcal.model


@click.command("simulate")
@click.option("--design", type=click.Choice(sorted(DESIGNS)), default="docking-simulator", show_default=True,
              help="Built-in nominal design (ignored with --model).")
@click.option("--model", "model_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Nominal model file to simulate instead of a built-in design.")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="True model file (same design as the nominal) instead of a seeded random truth.")
@click.option("--legs", "legs_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Leg file (l1..l6) of given actuator sets, instead of random workspace poses.")
@click.option("--poses", type=click.IntRange(1, 10_000_000), default=40, show_default=True)
@seed_option("Seed of the true machine's errors, the poses and the noise.")
@click.option("--sigma-position", type=float, default=0.0, show_default=True, help="Noise, file length units.")
@click.option("--sigma-orientation", type=float, default=0.0, show_default=True, help="Noise, file angle units.")
@click.option("--joint-error", type=float, default=None, help="Std. dev. of true joint errors, file length units [default: 3 mm].")
@box_options(units="file")
@click.option("--length-unit", type=click.Choice(sorted(LENGTH_UNITS)), default=None, help="Units of the files written.")
@click.option("--angle-unit", type=click.Choice(sorted(ANGLE_UNITS)), default=None)
@click.option("--euler", default=None, help="Euler sequence of the files written (scipy notation).")
@out_option("Folder for nominal.toml, truth.toml and measurements.csv.", folder=True)
@force_option
@quiet_option
def simulate_command(design, model_path, truth_path, legs_path, poses, seed, sigma_position, sigma_orientation, joint_error, translation, rotation,
                     length_unit, angle_unit, euler, out, force):
    """Write OUT/nominal.toml, OUT/truth.toml and OUT/measurements.csv.

    The truth is a seeded random perturbation of the nominal model, or --truth; the leg readings
    are the nominal inverse kinematics of random poses of the workspace box (--translation,
    --rotation in the units of the files written; default the stroke box), or --legs. The true
    machine is moved by forward kinematics and measured with Gaussian noise.
    """
    import numpy as np

    from .. import model as designs
    from ..io.measurement_file import read_legs, write_measurements
    from ..io.model_file import write_model
    from ..parameters import ParameterSpec
    from ..simulation import simulate_campaign
    from ..workspace import Box

    if model_path is not None:
        mf = load_model(model_path)
        nominal, base_units = mf.model, mf.units
    else:
        nominal, base_units = getattr(designs, DESIGNS[design])(), Units("m", "deg", "xyz")
    try:
        units = Units(length_unit or base_units.length, angle_unit or base_units.angle, euler or base_units.euler)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--euler") from None
    ls, a = units.length_scale, units.angle_scale
    files = ["nominal.toml", "truth.toml", "measurements.csv"]
    prepare_output_dir(out, files, force)
    box = None if legs_path is not None else workspace_box(lambda: Box.default(nominal), units, translation, rotation)
    correction = None
    if truth_path is not None:
        correction = ParameterSpec.for_model(nominal).difference(nominal, load_model(truth_path).model)
    readings = None if legs_path is None else read_legs(legs_path, units, nominal.readings)[0]
    camp = simulate_campaign(
        nominal, np.random.default_rng(seed), n_poses=poses, readings=readings, correction=correction,
        sigma_position=sigma_position * ls, sigma_orientation=sigma_orientation * a,
        box=box,
        error_scale=None if joint_error is None else {"joint": joint_error * ls, "offset": joint_error * ls},
    )
    write_model(out / "nominal.toml", nominal, units)
    write_model(out / "truth.toml", camp.truth.replace(name=f"{nominal.name}-truth"), units)
    write_measurements(out / "measurements.csv", camp.measurements, units, nominal.readings,
                       comments=[f"simulated by hexcal: seed {seed}, {poses} poses, units {units.length}/{units.angle}/{units.euler}"])
    console.print(f"wrote {', '.join(str(out / f) for f in files)}")


COMMANDS = [simulate_command]
