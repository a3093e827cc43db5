"""``hexcal export``: a calibrated model for a controller (LinuxCNC genhexkins, C) or as generic JSON."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import click

from ..errors import HexcalError
from ..io.units import LENGTH_UNITS
from .common import (
    accept_suspect_option,
    check_output_file,
    check_quality,
    console,
    err_console,
    force_option,
    load_model,
    model_argument,
    out_option,
    quiet_option,
    result_option,
)


@click.command("export")
@model_argument
@click.option(
    "--format",
    "fmt",
    required=True,
    type=click.Choice(["linuxcnc", "linuxcnc-kins", "json", "c-header"]),
    help="linuxcnc: genhexkins HAL file + INI settings; linuxcnc-kins: calibrated kinematics component "
    "(NAME.comp for halcompile) + INI settings; json: generic, SI; c-header: data + C inverse and forward kinematics.",
)
@out_option("File to write.")
@result_option("parameter vector and covariance (json format).")
@click.option(
    "--length-unit",
    type=click.Choice(sorted(LENGTH_UNITS) + ["model"]),
    default=None,
    help="Machine length unit of the linuxcnc and c-header exports ('model': the model file's) [default: mm].",
)
@click.option(
    "--ini",
    "ini_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="linuxcnc, linuxcnc-kins: where to write the INI settings [default: OUT with suffix .ini].",
)
@click.option(
    "--ini-template",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    metavar="hexapod.ini",
    help="linuxcnc, linuxcnc-kins: write the template INI file with hexcal's settings merged in and its HAL "
    "entries fitted to the kinematics (a complete configuration; fixed copies of its HAL files beside the INI, "
    "each change commented) instead of the settings alone. The template is only read; --ini must be beside it.",
)
@click.option(
    "--home-switch",
    default=None,
    metavar="l1,...,l6",
    help="linuxcnc, linuxcnc-kins: the six leg readings at the home switch (machine length unit, or encoder "
    "units): HOME_OFFSET is the joint position there [default: the model's home pose, HOME_OFFSET = HOME].",
)
@accept_suspect_option
@force_option
@quiet_option
def export_command(model_path, fmt, out, result_path, length_unit, ini_path, ini_template, home_switch, force,
                   accept_suspect=False):
    """Export MODEL.toml (usually OUT/calibrated.toml) in a controller or exchange format.

    linuxcnc writes OUT (the genhexkins HAL file: `setp genhexkins.base.N.x ...`) and the INI
    settings (homing keys, [TRAJ]HOME, limits, units). The base and tool frames are folded into the
    joints: genhexkins' world is {W} and its platform frame is {D}, so its pose is T_D^W.
    linuxcnc-kins writes OUT = NAME.comp, a kinematics component with hexcal's compensated
    inverse kinematics and Newton forward kinematics (build it with `halcompile --install`), and the
    INI settings for it.
    """
    from ..io.results import read_calibration

    mf = load_model(model_path)
    record = read_calibration(mf, model_path)
    check_quality(record, model_path, accept_suspect)
    _check_format_options(fmt, length_unit, result_path, ini_path, ini_template, home_switch)
    beside = model_path.parent / "result.json"  # written beside calibrated.toml by `hexcal calibrate`
    if fmt == "json" and result_path is None and beside.is_file() and record is not None:
        result_path = beside
    switch = None if home_switch is None else _readings_option(home_switch)
    unit = mf.units.length if length_unit == "model" else (length_unit or "mm")
    inputs = [p for p in (model_path, result_path) if p is not None]
    check_output_file(out, inputs, force)
    if record is None:
        err_console.print(
            f"warning: {model_path} has no [calibration] table: exporting an uncalibrated model",
            markup=False,
            soft_wrap=True,
        )
    ranges = None if record is None else record.measured_conditions  # checked by the C code
    if fmt.startswith("linuxcnc"):
        _export_linuxcnc(mf.model, model_path, fmt, out, unit, ini_path, ini_template, switch, inputs, force, ranges)
    elif fmt == "c-header":
        _export_c_header(mf.model, model_path, out, unit, ranges)
    else:
        _export_json(mf.model, record, result_path, out)


def _check_format_options(fmt, length_unit, result_path, ini_path, ini_template, home_switch) -> None:
    """A usage error for an option that does not apply to the export format ``fmt``."""
    if fmt == "json" and length_unit is not None:
        raise click.UsageError(
            "--length-unit applies to linuxcnc and c-header; the json export is always in SI (m, rad)"
        )
    if fmt != "json" and result_path is not None:
        raise click.UsageError("--result applies to the json export (linuxcnc and c-header carry no covariance)")
    if not fmt.startswith("linuxcnc") and (ini_path, ini_template, home_switch) != (None, None, None):
        raise click.UsageError("--ini, --ini-template and --home-switch apply to the linuxcnc and linuxcnc-kins exports")


def _kinematics_name(fmt: str, output: Path) -> str:
    """``[KINS]KINEMATICS``: genhexkins, or the component named after its file ``NAME.comp``."""
    from ..io.controllers import check_component_name

    if fmt != "linuxcnc-kins":
        return "genhexkins"
    if output.suffix != ".comp":
        raise click.BadParameter("the component file must be NAME.comp (halcompile's rule)", param_hint="--out")
    try:
        return check_component_name(output.stem)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--out") from None


def _export_linuxcnc(model, model_path, fmt, output, unit, ini_path, ini_template, switch, inputs, force,
                     ranges) -> None:
    """linuxcnc, linuxcnc-kins: the HAL file or component at ``output`` and the INI settings beside it
    (the component checks its input pins against the measured condition ``ranges``, when given)."""
    from ..io.atomic import write_text
    from ..io.controllers import (
        COMPONENT_CONVENTION,
        GENHEXKINS_CONVENTION,
        linuxcnc_component,
        linuxcnc_hal,
        linuxcnc_ini,
    )

    ini = ini_path or output.with_suffix(".ini")
    if ini == output:
        raise click.BadParameter(
            "the file must not end in .ini (the INI settings are written beside it)", param_hint="--out"
        )
    kinematics = _kinematics_name(fmt, output)
    check_output_file(ini, inputs + ([ini_template] if ini_template else []), force)
    try:
        settings = linuxcnc_ini(model, unit, kinematics=kinematics, home_switch=switch)
        text = (
            linuxcnc_component(model, unit, kinematics, ranges)
            if fmt == "linuxcnc-kins"
            else linuxcnc_hal(model, unit, ini.name)
        )
    except ValueError as exc:
        raise HexcalError(f"{model_path}: {exc}") from None
    copies = {}
    if ini_template is not None:
        settings, copies = _configure_from_template(ini_template, ini, settings, kinematics,
                                                    output if fmt == "linuxcnc" else None, text, inputs, force)
    write_text(output, text)
    for path, copy in copies.items():
        write_text(path, copy)
    write_text(ini, settings)
    _print_convention(model, COMPONENT_CONVENTION if fmt == "linuxcnc-kins" else GENHEXKINS_CONVENTION, unit)
    written = ", ".join(str(p) for p in [output, *copies])
    console.print(f"wrote {written} and {ini}", markup=False, soft_wrap=True)


def _configure_from_template(template: Path, ini: Path, settings: str, kinematics: str, hal_output: Path | None,
                             hal_text: str, inputs: list[Path], force: bool) -> tuple[str, dict[Path, str]]:
    """The INI written from ``template`` (settings merged, HAL entries fitted to ``kinematics``) and
    the fixed copies of the template's HAL files, ``{path beside the INI: text}``. The INI must sit in
    the template's folder: LinuxCNC resolves the template's relative paths from the INI's folder.
    The copies are checked like every output (no input overwritten, an existing file only with ``force``)."""
    from ..io.linuxcnc_config import configure_from_template, hal_set_pins, template_hal_files

    if ini.resolve().parent != template.resolve().parent:
        raise click.BadParameter(
            f"{ini} is not in the folder of {template}, whose relative paths (HAL files, panels, subroutines) "
            "LinuxCNC resolves from the INI's folder", param_hint="--ini")
    text = template.read_text()
    folder = template.parent
    hal_files = {name: (str(folder / name), (folder / name).read_text())
                 for name in template_hal_files(text) if (folder / name).is_file()}
    output_name = None if hal_output is None else os.path.relpath(hal_output, ini.parent)
    try:
        config = configure_from_template(text, settings, kinematics, hal_files, output_name, ini.stem + ".",
                                         hal_set_pins(hal_text) if hal_output is not None else frozenset())
    except ValueError as exc:
        raise HexcalError(str(exc)) from None
    copies = {ini.parent / name: copy for name, copy in config.hal_copies.items()}
    read = [template, *(Path(path) for path, _ in hal_files.values())] + ([hal_output] if hal_output else [])
    for path in copies:
        check_output_file(path, inputs + read, force)
    return config.ini, copies


def _export_c_header(model, model_path, output, unit, ranges) -> None:
    """c-header: the model's data and C kinematics at ``output``."""
    from ..io.atomic import write_text
    from ..io.controllers import C_HEADER_CONVENTION, c_header

    try:
        text = c_header(model, unit, ranges)
    except ValueError as exc:  # a term the C code cannot carry
        raise HexcalError(f"{model_path}: {exc}") from None
    write_text(output, text)
    _print_convention(model, C_HEADER_CONVENTION, unit)
    console.print(f"wrote {output}", markup=False, soft_wrap=True)


def _print_convention(model, convention: str, unit: str) -> None:
    """The exported frames' convention, when the frames are folded into the joints (not identity)."""
    from ..io.controllers import frames_folded

    if frames_folded(model):
        console.print(f"convention: {convention.format(unit=unit)}", soft_wrap=True, markup=False)


def _export_json(model, record, result_path, output) -> None:
    """json: the model, its parameters and (with ``result_path``) their covariance at ``output``, SI."""
    from ..io.atomic import write_text
    from ..io.controllers import json_document
    from ..io.results import read_result

    result = None if result_path is None else read_result(result_path, model)
    if result is not None:
        console.print(f"standard deviations and covariance from {result_path}", markup=False, soft_wrap=True)
    if result is None:
        err_console.print(
            "warning: no --result result.json: the JSON has no standard deviations or covariance",
            markup=False,
            soft_wrap=True,
        )
    write_text(output, json.dumps(json_document(model, result, record), indent=1, allow_nan=False) + "\n")
    console.print(f"wrote {output} (SI units: m, rad)", markup=False, soft_wrap=True)

def _readings_option(text: str):
    """``--home-switch``: six comma-separated finite numbers."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6 or not all(map(math.isfinite, values)):
        raise click.BadParameter(f"{text!r}: expected six comma-separated numbers l1,...,l6", param_hint="--home-switch")
    return values


COMMANDS = [export_command]
