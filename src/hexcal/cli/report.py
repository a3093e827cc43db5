"""``hexcal report DIR``: the calibration report of a ``hexcal calibrate`` output folder."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import HexcalError
from .common import console, force_option, quiet_option, unit_options

if TYPE_CHECKING:
    from ..report import AccuracySpec, CalibrationRun, Report


def spec_options(f):
    """``--spec-position`` / ``--spec-orientation``: the optional accuracy requirement."""
    f = click.option("--spec-orientation", type=float, default=None,
                     help="Required orientation accuracy, model angle units (pass/fail in the summary).")(f)
    f = click.option("--spec-position", type=float, default=None,
                     help="Required position accuracy, model length units (pass/fail in the summary).")(f)
    return f


def accuracy_spec(units, position, orientation) -> AccuracySpec | None:
    from ..report import AccuracySpec

    for name, v in (("--spec-position", position), ("--spec-orientation", orientation)):
        if v is not None and not v > 0:
            raise click.BadParameter("must be positive", param_hint=name)
    if position is None and orientation is None:
        return None
    return AccuracySpec(None if position is None else position * units.length_scale,
                        None if orientation is None else orientation * units.angle_scale)


def make_report(run: CalibrationRun, folder: Path, position, orientation, plan=None) -> Report:
    """Build and write ``folder/report.html``, then print the terminal summary. ``plan``: leg
    readings ``(K, 6)`` of a measurement plan, in planned order."""
    from rich.table import Table

    from ..report import build_report, write_report

    with console.status("drawing the report..."):
        report = build_report(run, accuracy_spec(run.units, position, orientation), plan=plan)
    path = write_report(report, folder)
    t = Table(title="Calibration report")
    t.add_column("")
    t.add_column("value", justify="right")
    for name, value in report.facts:
        t.add_row(name, str(value))
    for check, value, limit, ok in report.checks:
        t.add_row(check, f"{value} (limit {limit}) " + ("[green]pass[/green]" if ok else "[red]FAIL[/red]"))
    console.print(t)
    if report.passed is not None:
        console.print("[bold green]PASS[/bold green]" if report.passed else "[bold red]FAIL[/bold red]",
                      "against the accuracy spec")
    console.print(f"wrote {path} and {len(report.figures)} figures in {folder / 'figures'}/")
    return report


@click.command("report")
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@click.option("--measurements", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The measurement file of the fit [default: DIR/measurements.csv when present].")
@click.option("--plan", "plan_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A measurement plan (PLAN.csv of `hexcal plan`): its predicted accuracy against the number of "
                   "poses joins that figure.")
@spec_options
@force_option
@unit_options
@quiet_option
def report_command(folder, measurements, plan_path, spec_position, spec_orientation, force, length_unit, angle_unit):
    """Write DIR/report.html (self-contained, opens offline) and DIR/figures/*.png|svg for the
    calibration in DIR (result.json and calibrated.toml written by `hexcal calibrate`).

    The accuracy map and the accuracy-against-poses figure cover the workspace box spanned by the
    measured poses (the stroke box of the model when no measurements are at hand).
    """
    from ..io.measurement_file import read_legs
    from ..report import CalibrationRun

    run = CalibrationRun.from_folder(folder, measurements, length_unit, angle_unit)
    if (folder / "report.html").exists() and not force:
        raise HexcalError(f"{folder}: already holds report.html; use --force to overwrite")
    plan = None
    if plan_path is not None:
        plan = read_legs(plan_path, run.units.with_overrides(length_unit, angle_unit), run.model.readings)[0]
    make_report(run, folder, spec_position, spec_orientation, plan)


COMMANDS = [report_command]
