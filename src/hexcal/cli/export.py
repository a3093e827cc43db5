"""``hexcal export``: a calibrated model for a controller (LinuxCNC genhexkins, C) or as generic JSON."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..io.atomic import write_text
from ..io.controllers import (
    C_HEADER_CONVENTION,
    GENHEXKINS_CONVENTION,
    c_header,
    frames_folded,
    json_document,
    linuxcnc_hal,
    linuxcnc_ini,
)
from ..io.results import read_calibration, read_result
from ..io.units import LENGTH_UNITS
from .common import check_output_file, console, err_console, force_option, load_model, model_argument


@click.command("export")
@model_argument
@click.option(
    "--format",
    "fmt",
    required=True,
    type=click.Choice(["linuxcnc", "json", "c-header"]),
    help="linuxcnc: genhexkins HAL file (+ INI snippet beside it); json: generic, SI; c-header: arrays + C IK.",
)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path), help="File to write.")
@click.option(
    "--result",
    "result_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    metavar="result.json",
    help="The calibration's result.json: parameter vector and covariance (json format).",
)
@click.option(
    "--length-unit",
    type=click.Choice(sorted(LENGTH_UNITS) + ["model"]),
    default=None,
    help="Machine length unit of the linuxcnc and c-header exports ('model': the model file's) [default: mm].",
)
@force_option
def export_command(model_path, fmt, output, result_path, length_unit, force):
    """Export MODEL.toml (usually OUT/calibrated.toml) in a controller or exchange format.

    linuxcnc writes OUTPUT (HAL `setp genhexkins.base.N.x ...` lines) and OUTPUT with suffix .ini
    (each joint's HOME_OFFSET = leg offset). The base and tool frames are folded into the joints:
    genhexkins' world is {W} and its platform frame is {D}, so its pose is T_D^W.
    """
    mf = load_model(model_path)
    model = mf.model
    record = read_calibration(mf, model_path)
    if fmt == "json" and length_unit is not None:
        raise click.UsageError(
            "--length-unit applies to linuxcnc and c-header; the json export is always in SI (m, rad)"
        )
    if fmt != "json" and result_path is not None:
        raise click.UsageError("--result applies to the json export (linuxcnc and c-header carry no covariance)")
    unit = mf.units.length if length_unit == "model" else (length_unit or "mm")
    inputs = [p for p in (model_path, result_path) if p is not None]
    check_output_file(output, inputs, force)
    if record is None:
        err_console.print(
            f"warning: {model_path} has no [calibration] table: exporting an uncalibrated model",
            markup=False,
            soft_wrap=True,
        )
    if fmt == "linuxcnc":
        ini = output.with_suffix(".ini")
        if ini == output:
            raise click.BadParameter(
                "the HAL file must not end in .ini (the INI snippet is written beside it)", param_hint="--output"
            )
        check_output_file(ini, inputs, force)
        write_text(output, linuxcnc_hal(model, unit, ini.name))
        write_text(ini, linuxcnc_ini(model, unit))
        if frames_folded(model):
            console.print(f"convention: {GENHEXKINS_CONVENTION.format(unit=unit)}", soft_wrap=True, markup=False)
        console.print(f"wrote {output} and {ini}", markup=False, soft_wrap=True)
    elif fmt == "c-header":
        write_text(output, c_header(model, unit))
        if frames_folded(model):
            console.print(f"convention: {C_HEADER_CONVENTION.format(unit=unit)}", soft_wrap=True, markup=False)
        console.print(f"wrote {output}", markup=False, soft_wrap=True)
    else:
        result = None if result_path is None else read_result(result_path, model)
        if result is None:
            err_console.print(
                "warning: no --result result.json: the JSON has no standard deviations or covariance",
                markup=False,
                soft_wrap=True,
            )
        write_text(output, json.dumps(json_document(model, result, record), indent=1, allow_nan=False) + "\n")
        console.print(f"wrote {output} (SI units: m, rad)", markup=False, soft_wrap=True)


COMMANDS = [export_command]
