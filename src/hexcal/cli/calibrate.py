"""``hexcal calibrate``: fit a model to full-pose measurements."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from ..export import calibration_table
from ..identification import Calibrator
from ..io.measurement_file import read_measurements
from ..io.model_file import write_model
from ..io.results import result_document, write_result
from .common import (
    DEFAULT_SIGMA_ORIENTATION,
    DEFAULT_SIGMA_POSITION,
    console,
    data_units,
    err_console,
    fmt_angle,
    fmt_length,
    load_model,
    model_argument,
    prepare_output_dir,
    unit_options,
)


def print_summary(cal: Calibrator, units, title: str = "Calibration") -> None:
    """The terminal summary of a fit: convergence table and before/after errors."""
    hist = Table(title=f"{title}: convergence (RMSPE, RMSOE per iteration)")
    hist.add_column("iteration", justify="right")
    hist.add_column(f"RMSPE [{units.length}]", justify="right")
    hist.add_column(f"RMSOE [{units.angle}]", justify="right")
    for h in cal.history_:
        hist.add_row(str(h["iteration"]), f"{h['rmspe'] / units.length_scale:.4g}", f"{h['rmsoe'] / units.angle_scale:.4g}")
    console.print(hist)
    b, a = cal.residuals_before_, cal.residuals_after_
    t = Table(title="Fit residuals")
    for col in ("", "RMS position", "max position", "RMS orientation", "max orientation"):
        t.add_column(col, justify="right")
    for name, s in (("before", b), ("after", a)):
        t.add_row(name, fmt_length(s.rms_position, units), fmt_length(s.max_position, units),
                  fmt_angle(s.rms_orientation, units), fmt_angle(s.max_orientation, units))
    console.print(t)
    console.print(
        f"poses {cal.n_poses_}, parameters {len(cal.names_)}, rank {cal.rank_} "
        f"({len(cal.names_) - cal.rank_ - int(cal.fixed_.sum())} unidentifiable combinations fixed by the "
        f"'{cal.gauge}' gauge or held at nominal), iterations {cal.n_iter_}, "
        f"{'converged' if cal.converged_ else 'NOT converged'}, variance factor {cal.variance_factor_:.3g}"
    )
    if cal.excluded_:
        err_console.print(f"warning: {len(cal.excluded_)} poses excluded (forward kinematics did not converge): "
                          f"{', '.join(cal.excluded_[:10])}")


@click.command("calibrate")
@model_argument
@click.argument("measurements_path", metavar="MEASUREMENTS.csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder for calibrated.toml and result.json.")
@click.option("--method", type=click.Choice(["lm", "paper"]), default="lm", show_default=True,
              help="Levenberg-Marquardt, or the paper's iterative least squares (Gauss-Newton, Eq. 31 stop).")
@click.option("--sigma-position", type=float, default=None,
              help="Std. dev. of measured positions, model length units [default: 10 um].")
@click.option("--sigma-orientation", type=float, default=None,
              help="Std. dev. of measured orientations, model angle units [default: 0.01 deg].")
@click.option("--fix", "fixed", multiple=True, metavar="PATTERN",
              help="Hold parameters at nominal, by name or pattern (e.g. 'base*'); repeatable.")
@click.option("--gauge", type=click.Choice(["nominal", "none"]), default="nominal", show_default=True,
              help="How the 12 unobservable rigid motions are fixed.")
@click.option("--max-iter", type=click.IntRange(1, 10000), default=50, show_default=True)
@click.option("--force", is_flag=True, help="Overwrite existing outputs in --out.")
@click.option("--report", "report", is_flag=True, help="Also write OUT/report.html and OUT/figures/ (see `hexcal report`).")
@unit_options
def calibrate_command(model_path, measurements_path, out, method, sigma_position, sigma_orientation, fixed, gauge,
                      max_iter, force, length_unit, angle_unit, report=False):
    """Calibrate MODEL.toml on MEASUREMENTS.csv (columns l1..l6, x y z rx ry rz, optional id).

    Writes OUT/calibrated.toml (same schema as the model, ready for every command) and
    OUT/result.json (parameters, standard deviations, rank, history, residuals).
    """
    mf = load_model(model_path)
    units = mf.units
    data = read_measurements(measurements_path, data_units(mf, length_unit, angle_unit), mf.model.readings)
    prepare_output_dir(out, ["calibrated.toml", "result.json"] + (["report.html"] if report else []), force)
    sp = DEFAULT_SIGMA_POSITION if sigma_position is None else sigma_position * units.length_scale
    so = DEFAULT_SIGMA_ORIENTATION if sigma_orientation is None else sigma_orientation * units.angle_scale
    for name, v in (("--sigma-position", sp), ("--sigma-orientation", so)):
        if not v > 0:
            raise click.BadParameter("must be positive", param_hint=name)
    cal = Calibrator(method=method, sigma_position=sp, sigma_orientation=so, fixed=fixed, gauge=gauge,
                     max_iter=max_iter)
    with console.status("calibrating..."):
        cal.fit(mf.model, data)
    write_model(out / "calibrated.toml", cal.model_.replace(name=f"{mf.model.name}-calibrated"), units,
                extra={"calibration": calibration_table(cal, units, measurements_path.name)})
    write_result(out / "result.json", result_document(cal, units, cal.ids_))
    print_summary(cal, units)
    console.print(f"wrote {out / 'calibrated.toml'} and {out / 'result.json'}")
    if report:
        from ..report import CalibrationRun
        from .report import make_report

        make_report(CalibrationRun.from_calibrator(cal, units, data), out, None, None)


COMMANDS = [calibrate_command]
