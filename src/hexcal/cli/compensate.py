"""``hexcal compensate``: leg commands of a calibrated model for target poses, with a per-row report."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich.progress import Progress
from rich.table import Table

from ..compensation import compensate, nominal_from_correction, round_trip
from ..errors import HexcalError
from ..export import read_calibration
from ..io.measurement_file import ids_of
from ..io.tables import LEG_COLUMNS, POSE_COLUMNS, read_table, write_table
from ..io.units import ANGLE_UNITS, LENGTH_UNITS, Units
from .common import (
    check_output_file,
    console,
    data_units,
    err_console,
    fmt_angle,
    fmt_length,
    load_model,
    model_argument,
    unit_options,
)

CHUNK = 10_000  # rows per compensation step
PROGRESS_ROWS = 20_000  # show a progress bar from this many rows on


def _parse_targets(table) -> tuple[np.ndarray, list[str]]:
    """Pose columns as floats ``(N, 6)`` (NaN where a cell is bad) and a problem text per row."""
    values = np.full((len(table.rows), 6), np.nan)
    problems = [""] * len(table.rows)
    for c, name in enumerate(POSE_COLUMNS):
        cells = table.strings(name)
        try:
            values[:, c] = np.array(cells, dtype=float)
        except ValueError:
            for r, cell in enumerate(cells):
                try:
                    values[r, c] = float(cell)
                except ValueError:
                    values[r, c] = np.nan
        for r in np.flatnonzero(~np.isfinite(values[:, c])):
            cell = cells[r].strip()
            what = f"column {name} is empty" if not cell else f"column {name}: {cell!r} is not a finite number"
            problems[r] = problems[r] or f"bad input: {what}"
    return values, problems


def _unit_hints(model, raw: np.ndarray, rows: np.ndarray, units: Units) -> dict[int, str]:
    """For unreachable rows, the nearest other reading of the units (one unit changed before two)
    in which the target would be reachable."""
    current = (units.length, units.angle)
    others = [(lu, au) for lu in LENGTH_UNITS for au in ANGLE_UNITS if (lu, au) != current]
    others.sort(key=lambda pair: (pair[0] != current[0]) + (pair[1] != current[1]))
    hints = {}
    todo = rows
    for lu, au in others:
        if todo.size == 0:
            break
        alt = compensate(model, Units(lu, au, units.euler).pose_to_si(raw[todo]))
        changed = [f"lengths were in {lu}"] * (lu != current[0]) + [f"angles were in {au}"] * (au != current[1])
        options = ["--length-unit"] * (lu != current[0]) + ["--angle-unit"] * (au != current[1])
        for r in todo[alt.reachable]:
            hints[int(r)] = f"reachable if the {' and '.join(changed)}: check {', '.join(options)}"
        todo = todo[~alt.reachable]
    return hints


def _limit_text(excess_row: np.ndarray, units: Units) -> str:
    parts = []
    for i in np.flatnonzero(excess_row != 0):
        side = "above its maximum" if excess_row[i] > 0 else "below its minimum"
        parts.append(f"leg {i + 1} {fmt_length(abs(excess_row[i]), units)} {side}")
    return "unreachable: " + ", ".join(parts)


def _fmt_reading(value: float, model, units: Units) -> str:
    """A reading (or reading change) for the terminal: metres for length readings, else encoder units."""
    return fmt_length(value, units) if model.readings == "length" else f"{value:.6g} encoder units"


def _reading_scale(model, units: Units) -> float:
    return units.length_scale if model.readings == "length" else 1.0


@click.command("compensate")
@model_argument
@click.argument("targets_path", metavar="TARGETS.csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Command file to write (id, l1..l6, reachable, correction, dl1..dl6, status).",
)
@click.option(
    "--check",
    "truth_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    metavar="TRUTH.toml",
    help="Execute the commands on this true model (forward kinematics) and report the residual pose errors.",
)
@click.option(
    "--allow-uncalibrated",
    is_flag=True,
    help="Accept a model without a [calibration] table (e.g. a nominal model): plain inverse kinematics.",
)
@unit_options
def compensate_command(model_path, targets_path, output, truth_path, allow_uncalibrated, length_unit, angle_unit):
    """Leg commands that put the tool frame {D} at each target of TARGETS.csv, by the calibrated model.

    TARGETS.csv has columns x y z rx ry rz (pose of {D} in {W}, model units and Euler sequence;
    optional id). The output has one row per target, in order: l1..l6 are the commanded readings
    (as in the measurement file), `reachable` is false for targets outside the stroke limits or
    with bad numbers (their commands are left empty, never clipped), `correction` is the largest
    change of the commands against the nominal model, dl1..dl6 the changes per leg, and `status`
    says what is wrong with a row.
    """
    mf = load_model(model_path)
    model = mf.model
    record = read_calibration(mf, model_path)
    if record is None and not allow_uncalibrated:
        raise HexcalError(
            f"{model_path}: no [calibration] table, so this looks like a nominal model and compensating with it would "
            "change nothing; use the calibrated.toml written by `hexcal calibrate`, `hexcal ik` for plain inverse "
            "kinematics, or --allow-uncalibrated"
        )
    nominal = None if record is None else nominal_from_correction(model, record.spec, record.correction)
    truth = None
    if truth_path is not None:
        truth = load_model(truth_path).model
        if truth.readings != model.readings:
            raise HexcalError(f"{truth_path}: readings are {truth.readings!r}, but {model_path} has {model.readings!r}")
    units = data_units(mf, length_unit, angle_unit)
    table = read_table(targets_path)
    table.require(POSE_COLUMNS, "target pose of {D} in {W}")
    ids = ids_of(table)
    check_output_file(output, [p for p in (model_path, targets_path, truth_path) if p is not None])

    raw, problems = _parse_targets(table)
    n = len(ids)
    good = np.all(np.isfinite(raw), axis=1)
    T = np.full((n, 4, 4), np.nan)
    readings = np.full((n, 6), np.nan)
    correction = np.full((n, 6), np.nan)
    excess = np.full((n, 6), np.nan)
    reachable = np.zeros(n, dtype=bool)
    errors = np.full((n, 6), np.nan)
    executed = np.zeros(n, dtype=bool)
    with Progress(console=err_console, transient=True, disable=n < PROGRESS_ROWS) as progress:
        task = progress.add_task("compensating", total=n)
        for s in range(0, n, CHUNK):
            sel = slice(s, min(n, s + CHUNK))
            T[sel][good[sel]] = units.pose_to_si(raw[sel][good[sel]])
            comp = compensate(model, T[sel], nominal)
            readings[sel], excess[sel], reachable[sel] = comp.readings, comp.excess, comp.reachable
            if comp.correction is not None:
                correction[sel] = comp.correction
            if truth is not None:
                rt = round_trip(truth, T[sel], comp.readings, comp.reachable)
                errors[sel], executed[sel] = rt.errors, rt.executed
            progress.advance(task, sel.stop - sel.start)

    out_of_reach = np.flatnonzero(good & ~reachable)
    hints = _unit_hints(model, raw, out_of_reach, units) if out_of_reach.size else {}
    for r in out_of_reach:
        problems[r] = _limit_text(excess[r], units) + (f"; {hints[r]}" if r in hints else "")
    if truth is not None:
        for r in np.flatnonzero(reachable & ~executed):
            problems[r] = "the true machine's forward kinematics did not converge for these commands"
    status = [p or "ok" for p in problems]

    rs = _reading_scale(model, units)
    blank = lambda values, keep: [float(v) if k else "" for v, k in zip(values, keep)]  # noqa: E731
    has_corr = nominal is not None
    cols = {name: blank(readings[:, i] / rs, reachable) for i, name in enumerate(LEG_COLUMNS)}
    cols["reachable"] = list(reachable)
    cols["correction"] = blank(np.max(np.abs(correction), axis=1) / rs, reachable & has_corr)
    for i in range(6):
        cols[f"dl{i + 1}"] = blank(correction[:, i] / rs, reachable & has_corr)
    if truth is not None:
        pos, ori = np.linalg.norm(errors[:, :3], axis=1), np.linalg.norm(errors[:, 3:], axis=1)
        cols["check_position"] = blank(pos / units.length_scale, executed)
        cols["check_orientation"] = blank(ori / units.angle_scale, executed)
    cols["status"] = status
    reading_unit = units.length if model.readings == "length" else "encoder units"
    state = f"calibrated by {record.info.get('tool', 'an unknown tool')}" if record else "NOT calibrated"
    comments = [
        f"hexcal compensate: model {model.name!r} ({state})",
        f"targets {targets_path.name}: {n} rows, {int(good.sum())} valid, {int(reachable.sum())} reachable; "
        f"poses in {units.length}/{units.angle}/{units.euler}, commands in {reading_unit}",
    ]
    write_table(output, ("id",) + tuple(cols), [list(ids)] + list(cols.values()), comments)

    if record is None:
        err_console.print(
            f"warning: {model_path} has no [calibration] table: the commands are its plain inverse kinematics",
            markup=False,
            soft_wrap=True,
        )
    if not (model.leg_min is not None or model.leg_max is not None):
        err_console.print(
            f"warning: {model_path} has no stroke limits ([legs].min/max): 'reachable' only checks the input",
            markup=False,
            soft_wrap=True,
        )
    bad = [(i, p) for i, p in zip(ids, problems) if p]
    if bad:
        err_console.print(
            f"warning: {len(bad)} of {n} rows are bad or out of reach (see the status column); first ones:",
            markup=False,
            soft_wrap=True,
        )
        for i, p in bad[:5]:
            err_console.print(f"  {i}: {p}", markup=False, soft_wrap=True)
    if has_corr and reachable.any():
        size = np.max(np.abs(correction[reachable]), axis=1)
        rms, top = _fmt_reading(np.sqrt(np.mean(size**2)), model, units), _fmt_reading(size.max(), model, units)
        console.print(
            f"correction against the nominal commands (largest leg change per pose): RMS {rms}, max {top}",
            markup=False,
            soft_wrap=True,
        )
    if truth is not None:
        _print_check(errors, executed, reachable, units, truth_path)
    console.print(f"wrote {n} rows to {output}", markup=False, soft_wrap=True)


def print_compensation_trial(trial, title: str = "Compensation") -> None:
    """The terminal table of a :class:`~hexcal.compensation.CompensationTrial` (mm and degrees)."""
    n = int(trial.compensated.executed.sum())
    t = Table(title=f"{title}: {n} random targets on the true machine")
    for col in ("commands", "RMS position [mm]", "max position [mm]", "RMS orientation [deg]", "max orientation [deg]"):
        t.add_column(col, justify="right")
    for name, rt in (("nominal", trial.nominal), ("calibrated", trial.compensated)):
        (rp, ro), (mp, mo) = rt.rms(), rt.max()
        t.add_row(name, f"{rp * 1e3:.3g}", f"{mp * 1e3:.3g}", f"{np.degrees(ro):.3g}", f"{np.degrees(mo):.3g}")
    pp, po = trial.predicted_rms
    t.add_row("predicted", f"{pp * 1e3:.3g}", "", f"{np.degrees(po):.3g}", "")
    console.print(t)
    (cp, co), (ip, io) = trial.compensated.rms(), trial.improvement
    console.print(
        f"compensated / predicted RMS: {cp / pp:.3f} (position), {co / po:.3f} (orientation); nominal / "
        f"compensated RMS: {ip:.0f}x (position), {io:.0f}x (orientation); {trial.n_unreachable} targets out of reach. "
        "Predicted = sqrt(mean trace J Cov J^T); one calibration is one draw of the parameter error, so "
        "the ratio scatters by 10-20% between campaigns",
        markup=False,
        soft_wrap=True,
    )


def _print_check(errors, executed, reachable, units, truth_path) -> None:
    t = Table(title=f"Round trip through {truth_path.name}: commands executed by forward kinematics")
    for col in ("executed", "RMS position", "max position", "RMS orientation", "max orientation"):
        t.add_column(col, justify="right")
    if executed.any():
        pos, ori = np.linalg.norm(errors[executed, :3], axis=1), np.linalg.norm(errors[executed, 3:], axis=1)
        t.add_row(
            f"{int(executed.sum())} of {int(reachable.sum())} reachable",
            fmt_length(np.sqrt(np.mean(pos**2)), units),
            fmt_length(pos.max(), units),
            fmt_angle(np.sqrt(np.mean(ori**2)), units),
            fmt_angle(ori.max(), units),
        )
    else:
        t.add_row(f"0 of {int(reachable.sum())} reachable", "-", "-", "-", "-")
    console.print(t)


COMMANDS = [compensate_command]
