"""``hexcal simulate``: write a synthetic campaign (nominal model, truth, measurements)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from ..errors import HexcalError
from ..io.units import ANGLE_UNITS, LENGTH_UNITS, Units
from .common import (box_options, console, force_option, load_model, out_option, prepare_output_dir, quiet_option,
                     seed_option, workspace_box)

DESIGNS = {"docking-simulator": "docking_simulator", "precision-hexapod": "precision_hexapod"}  # in hexcal.model


class NumberPair(click.ParamType):
    """Two finite numbers ``A,B`` (``metavar`` names them)."""

    def __init__(self, metavar: str):
        self.metavar, self.name = metavar, metavar

    def get_metavar(self, param, ctx=None):
        return self.metavar

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            pair = tuple(float(v) for v in str(value).split(","))
        except ValueError:
            pair = ()
        if len(pair) != 2 or not all(map(math.isfinite, pair)):
            self.fail(f"expected two numbers {self.metavar}, got {value!r}", param, ctx)
        return pair


RANGE = NumberPair("LOW,HIGH")


def _condition_draw(temperature, elevation, azimuth, load):
    """The :class:`~hexcal.simulation.ConditionDraw` of the options (the columns' units: degC,
    deg, N and N*m) and the columns they ask for."""
    from ..simulation import ConditionDraw
    from ..terms import LOAD_COLUMNS

    deg = math.pi / 180
    given = {"temperature": temperature, "elevation": elevation and (elevation[0] * deg, elevation[1] * deg),
             "azimuth": azimuth and (azimuth[0] * deg, azimuth[1] * deg), "load": load}
    given = {k: v for k, v in given.items() if v is not None}
    for name, value in given.items():
        try:
            ConditionDraw(**{name: value})
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint=f"--{name}") from None
    columns = [c for k in given for c in (LOAD_COLUMNS if k == "load" else (k,))]
    return ConditionDraw(**given), columns


def _error_scale(units: Units, joint, nonlinearity, compliance, thermal, pose_correction) -> dict:
    """``error_scale`` of :func:`~hexcal.simulation.simulate_campaign` (SI) from the options given."""
    ls, a = units.length_scale, units.angle_scale
    out = {"joint": joint, "offset": joint, "nonlinearity": nonlinearity, "compliance": compliance}
    out = {k: v * ls for k, v in out.items() if v is not None}
    if thermal is not None:
        out["thermal"] = thermal
    if pose_correction is not None:
        if min(pose_correction) < 0:
            raise click.BadParameter("expected two standard deviations >= 0", param_hint="--pose-correction-error")
        out["pose_correction"] = {"length": pose_correction[0] * ls, "angle": pose_correction[1] * a}
    return out


def _truth_and_terms(nominal, truth_path, terms):
    """The true model of ``--truth`` (or None) and the terms of ``--terms`` (``{name: argument}``)."""
    from ..simulation import common_terms
    from ..terms import parse_terms

    if terms is not None and truth_path is not None:
        raise click.BadParameter("the truth of --truth carries its own [terms]; --terms is for a random truth",
                                 param_hint="--terms")
    if terms == "auto":
        raise click.BadParameter("name the true machine's terms (auto chooses terms when calibrating)",
                                 param_hint="--terms")
    try:
        parsed = parse_terms(terms or "")
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--terms") from None
    if truth_path is None:
        return None, parsed
    truth = load_model(truth_path).model
    try:
        common_terms(nominal, truth)
    except ValueError as exc:
        raise HexcalError(f"{truth_path}: {exc}") from None
    return truth, parsed


def _legs(legs_path, units, nominal):
    """Leg readings (SI) and their operating conditions from ``--legs``, or ``(None, None)``."""
    from ..io.measurement_file import iter_legs

    if legs_path is None:
        return None, None
    ((readings, _, conditions),) = iter_legs(legs_path, units, nominal.readings, chunk_rows=None)
    return readings, conditions


@click.command("simulate")
@click.option("--design", type=click.Choice(sorted(DESIGNS)), default="docking-simulator", show_default=True,
              help="Built-in nominal design (ignored with --model).")
@click.option("--model", "model_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Nominal model file to simulate instead of a built-in design.")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="True model file (same design as the nominal) instead of a seeded random truth; its [terms] "
                   "and the nominal's must agree in everything but the coefficients.")
@click.option("--legs", "legs_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Leg file (l1..l6, and any operating-condition columns) of given actuator sets, instead of "
                   "random workspace poses.")
@click.option("--poses", type=click.IntRange(1, 10_000_000), default=40, show_default=True)
@seed_option("Seed of the true machine's errors, the poses, the operating conditions and the noise.")
@click.option("--sigma-position", type=float, default=0.0, show_default=True, help="Noise, file length units.")
@click.option("--sigma-orientation", type=float, default=0.0, show_default=True, help="Noise, file angle units.")
@click.option("--joint-error", type=float, default=None, help="Std. dev. of true joint errors, file length units [default: 3 mm].")
@click.option("--terms", "terms", default=None, metavar="TERMS",
              help="Model terms of the true machine beyond the nominal model's [terms], spelt as calibrate's "
                   "--terms (e.g. 'thermal', 'compliance', 'pose_correction:elevation/2', 'nonlinearity:3'); "
                   "nominal.toml is written without them (calibrate --terms switches them on).")
@click.option("--nonlinearity-error", type=click.FloatRange(min=0), default=None,
              help="Std. dev. of the true reading-nonlinearity coefficients, file length units [default: 0.1 mm].")
@click.option("--compliance-error", type=click.FloatRange(min=0), default=None,
              help="Std. dev. of the true leg compliances, file length units per N [default: 5e-9 m/N].")
@click.option("--thermal-error", type=click.FloatRange(min=0), default=None,
              help="Std. dev. of the true expansion coefficients, 1/K [default: 12e-6].")
@click.option("--pose-correction-error", type=NumberPair("D,W"), default=None,
              help="Std. dev. of the true pose-correction coefficients, translations in file length units and "
                   "rotations in file angle units [default: 20 um, 20 urad].")
@click.option("--temperature", type=RANGE, default=None,
              help="Column temperature, degC: a thermal cycle, one sine period from LOW to HIGH over the poses at "
                   "a random phase [default: 16,24 when the terms need it].")
@click.option("--elevation", type=RANGE, default=None,
              help="Column elevation, deg: uniform from LOW to HIGH [default: 15,90 when the terms need it].")
@click.option("--azimuth", type=RANGE, default=None,
              help="Column azimuth, deg: uniform from LOW to HIGH [default: 0,360 when the terms need it].")
@click.option("--load", type=NumberPair("FORCE,MOMENT"), default=None,
              help="Columns fx fy fz (N) and mx my mz (N*m), in {W}: a contact load on every other pose, each "
                   "force uniform within +/-FORCE and each moment within +/-MOMENT [default: 20000,20000 when "
                   "the terms need it].")
@box_options(units="file")
@click.option("--length-unit", type=click.Choice(sorted(LENGTH_UNITS)), default=None, help="Units of the files written.")
@click.option("--angle-unit", type=click.Choice(sorted(ANGLE_UNITS)), default=None)
@click.option("--euler", default=None, help="Euler sequence of the files written (scipy notation).")
@out_option("Folder for nominal.toml, truth.toml and measurements.csv.", folder=True)
@force_option
@quiet_option
def simulate_command(design, model_path, truth_path, legs_path, poses, seed, sigma_position, sigma_orientation, joint_error,
                     terms, nonlinearity_error, compliance_error, thermal_error, pose_correction_error, temperature,
                     elevation, azimuth, load, translation, rotation, length_unit, angle_unit, euler, out, force):
    """Write OUT/nominal.toml, OUT/truth.toml and OUT/measurements.csv.

    The truth is a seeded random perturbation of the nominal model (its [terms] and --terms
    included), or --truth; the leg readings are the nominal inverse kinematics of random poses of
    the workspace box (--translation, --rotation in the units of the files written; default the
    stroke box), or --legs. The operating conditions the terms need (temperature, elevation,
    azimuth, contact loads), and those asked for by --temperature, --elevation, --azimuth and
    --load, are drawn per pose (a --legs file's columns are kept), written as columns of
    measurements.csv and seen by the commands and the true machine. The true machine is moved by
    forward kinematics and measured with Gaussian noise.
    """
    import numpy as np

    from .. import model as designs
    from ..io.measurement_file import write_measurements
    from ..io.model_file import write_model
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
    draw, columns = _condition_draw(temperature, elevation, azimuth, load)
    error_scale = _error_scale(units, joint_error, nonlinearity_error, compliance_error, thermal_error,
                               pose_correction_error)
    truth, new_terms = _truth_and_terms(nominal, truth_path, terms)
    files = ["nominal.toml", "truth.toml", "measurements.csv"]
    prepare_output_dir(out, files, force)
    box = None if legs_path is not None else workspace_box(lambda: Box.default(nominal), units, translation, rotation)
    readings, given = _legs(legs_path, units, nominal)
    try:
        camp = simulate_campaign(
            nominal, np.random.default_rng(seed), n_poses=poses, readings=readings, truth=truth, terms=new_terms,
            sigma_position=sigma_position * ls, sigma_orientation=sigma_orientation * a, box=box,
            error_scale=error_scale, conditions=given, draw=draw, columns=columns)
    except ValueError as exc:  # a condition the terms need and no file gives
        raise HexcalError(f"{exc}: give it as a column of a --legs file") from None
    drawn = list(camp.measurements.conditions)
    write_model(out / "nominal.toml", nominal, units)
    write_model(out / "truth.toml", camp.truth.replace(name=f"{nominal.name}-truth"), units)
    write_measurements(out / "measurements.csv", camp.measurements, units, nominal.readings,
                       comments=[f"simulated by hexcal: seed {seed}, {len(camp.measurements)} poses, units "
                                 f"{units.length}/{units.angle}/{units.euler}"
                                 + (f", operating conditions {' '.join(drawn)}" if drawn else "")])
    console.print(f"wrote {', '.join(str(out / f) for f in files)}")


COMMANDS = [simulate_command]
