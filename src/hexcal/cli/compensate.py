"""``hexcal compensate``: leg commands of a calibrated model for target poses, with a per-row report.

The targets are read, compensated and written a chunk at a time (:func:`~hexcal.io.tables.iter_table`,
:class:`~hexcal.io.tables.TableWriter`), so a trajectory of millions of rows runs in bounded memory;
rows are independent, so the output does not depend on the chunk size.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import click

from ..errors import HexcalError
from ..io.units import ANGLE_UNITS, LENGTH_UNITS, Units
from . import display
from .common import (
    accept_suspect_option,
    check_quality,
    FileProgress,
    check_output_file,
    console,
    data_units,
    err_console,
    force_option,
    json_option,
    load_model,
    model_argument,
    out_option,
    print_json,
    quiet_option,
    result_option,
    share_heaps,
    unit_options,
)


def _unit_hints(model, limits, raw, rows, units: Units, conditions) -> dict[int, str]:
    """For unreachable rows, the nearest other reading of the units (one unit changed before two)
    in which the target would be reachable (``conditions``: the chunk's operating conditions)."""
    from ..compensation import compensate
    from ..terms import take_conditions

    current = (units.length, units.angle)
    others = [(lu, au) for lu in LENGTH_UNITS for au in ANGLE_UNITS if (lu, au) != current]
    others.sort(key=lambda pair: (pair[0] != current[0]) + (pair[1] != current[1]))
    hints = {}
    todo = rows
    for lu, au in others:
        if todo.size == 0:
            break
        alt = compensate(model, Units(lu, au, units.euler).pose_to_si(raw[todo]), limits=limits,
                         conditions=take_conditions(conditions, todo))
        changed = [f"lengths were in {lu}"] * (lu != current[0]) + [f"angles were in {au}"] * (au != current[1])
        options = ["--length-unit"] * (lu != current[0]) + ["--angle-unit"] * (au != current[1])
        for r in todo[alt.reachable]:
            hints[int(r)] = f"reachable if the {' and '.join(changed)}: check {', '.join(options)}"
        todo = todo[~alt.reachable]
    return hints


def _limit_text(excess_row, reasons) -> str:
    """The status of an unreachable row: how far each leg is outside its stroke, and the other
    constraints (:data:`hexcal.workspace.CONSTRAINTS`) the pose breaks."""
    parts = []
    for i, excess in enumerate(excess_row):
        if excess != 0:
            side = "above its maximum" if excess > 0 else "below its minimum"
            parts.append(f"leg {i + 1} {display.length(abs(excess))} {side}")
    others = [r for r in reasons if r != "stroke"]
    if others:
        parts.append("breaks " + ", ".join(others))
    return "unreachable: " + ", ".join(parts)


def _fmt_reading(value: float, model, units: Units) -> str:
    """A reading (or reading change) for the terminal: metres for length readings, else encoder units."""
    return display.length(value) if model.readings == "length" else f"{display.number(value)} encoder units"


def _reading_scale(model, units: Units) -> float:
    return units.length_scale if model.readings == "length" else 1.0


@dataclass
class _Spread:
    """Count, RMS and maximum of a quantity, accumulated over the chunks of a run."""

    count: int = 0
    sumsq: float = 0.0
    max: float = -math.inf

    def add(self, values) -> None:
        if values.size:
            self.count += values.size
            self.sumsq += float((values**2).sum())
            self.max = max(self.max, float(values.max()))

    @property
    def rms(self) -> float:
        return math.sqrt(self.sumsq / self.count)


@dataclass(frozen=True)
class _Trust:
    """What says how far a compensation can be trusted: the region the calibration measured
    (:class:`hexcal.compensation.MeasuredRegion`, or None without a calibration record) and its
    parameter covariance (``spec``, SI ``(P, P)``, or None)."""

    region: object = None
    spec: object = None
    covariance: object = None

    @property
    def box(self):
        return None if self.region is None else self.region.box

    @property
    def conditions(self):
        return None if self.region is None else self.region.conditions


@dataclass
class _Run:
    """Totals of a compensation run, for the file's comments and the terminal summary."""

    rows: int = 0
    valid: int = 0
    reachable: int = 0
    bad: int = 0
    first_bad: list = field(default_factory=list)  # (id, problem) of the first few bad rows
    extrapolated: int = 0  # reachable rows outside the measured box or the measured condition ranges
    boxed_out: int = 0  # of them, outside the measured box
    outside: list = field(default_factory=lambda: [0.0, 0.0])  # largest distance outside it (m, rad)
    sigma_inside: _Spread = field(default_factory=_Spread)  # predicted position uncertainty (m) of reachable
    sigma_outside: _Spread = field(default_factory=_Spread)  # rows inside / outside the measured box
    correction: _Spread = field(default_factory=_Spread)  # largest leg change per reachable pose (SI readings)
    position: _Spread = field(default_factory=_Spread)  # round-trip errors of the executed poses, m
    orientation: _Spread = field(default_factory=_Spread)  # and rad
    condition_excess: dict = field(default_factory=dict)  # largest excess of each condition over its range (SI)


def _extrapolation_text(excess, conditions: dict, ranges) -> str:
    """A row's status outside the measured box (``excess`` (2,), m and rad) or condition ranges
    (``conditions`` ``{column: value}``, SI, of the columns outside theirs)."""
    parts = [f"{display.length(excess[0])}, {display.angle(excess[1])} outside the measured box"] if excess.any() else []
    parts += [f"{c} {_condition_range(c, v, ranges)}" for c, v in conditions.items()]
    return "extrapolated: " + "; ".join(parts)


def _condition(column: str, value) -> str:
    """A value (SI) of the condition ``column`` in its unit."""
    from ..formatting import condition
    from ..terms import CONDITION_COLUMNS

    return condition(value, CONDITION_COLUMNS[column])


def _condition_range(column: str, value, ranges) -> str:
    """``VALUE outside the measured LOW..HIGH`` of a condition (SI), in its unit."""
    low, high = ranges.range_of(column)
    return f"{_condition(column, value)} outside the measured {_condition(column, low)}..{_condition(column, high)}"


def _far_condition_text(column: str, value, ranges) -> str:
    """A row's status for a condition far outside its range: refused, with the likely mix-up."""
    from ..terms import CONDITION_COLUMNS

    kind = CONDITION_COLUMNS[column]
    low, high = ranges.range_of(column)
    hint = {"temperature": "a temperature in kelvin or degF? the column is read in degC",
            "angle": "an angle in another unit? check the unit of the column's header (deg unless it names rad)"}.get(kind, "")
    if kind in ("force", "moment") and abs(value) > 100 * max(abs(low), abs(high)):
        hint = ("a load in other units? check the unit of the column's header "
                f"({'N' if kind == 'force' else 'N*m'} unless it names another)")
    return (f"refused: {column} {_condition_range(column, value, ranges)}, far beyond what the calibration "
            "saw" + (f" ({hint})" if hint else ""))


def _compensate_chunk(table, ids, model, nominal, limits, trust: _Trust, truth, units: Units, run: _Run) -> list:
    """The output columns for one chunk of targets (rows are independent); adds to the totals."""
    import numpy as np

    from ..compensation import compensate, round_trip
    from ..io.measurement_file import conditions_of
    from ..io.tables import POSE_COLUMNS
    from ..prediction import rms_size, world_covariance
    from ..terms import take_conditions

    raw, problems = table.numbers_or_problems(POSE_COLUMNS)
    conditions = conditions_of(table, model, problems)
    n = len(ids)
    good = np.all(np.isfinite(raw), axis=1) & ~np.array([bool(p) for p in problems], dtype=bool)
    problems = [f"bad input: {p}" if p else "" for p in problems]
    T = np.full((n, 4, 4), np.nan)
    T[good] = units.pose_to_si(raw[good])
    comp = compensate(model, T, nominal, limits, conditions, trust.region)
    readings, excess, reachable, ranges = comp.readings, comp.excess, comp.reachable, trust.conditions
    correction = comp.correction if comp.correction is not None else np.full((n, 6), np.nan)

    out_of_reach = np.flatnonzero(good & ~reachable & ~comp.refused)
    hints = _unit_hints(model, limits, raw, out_of_reach, units, conditions) if out_of_reach.size else {}
    for r in out_of_reach:
        problems[r] = _limit_text(excess[r], comp.feasibility.reasons(r)) + (f"; {hints[r]}" if r in hints else "")
    for r in np.flatnonzero(comp.refused):  # a condition far outside its measured range
        c = next(c for c, e in comp.condition_excess.items() if e[r] > ranges.far(c))
        problems[r] = _far_condition_text(c, conditions[c][r], ranges)
    errors, executed = np.full((n, 6), np.nan), np.zeros(n, dtype=bool)
    if truth is not None:
        rt = round_trip(truth, T, readings, reachable, conditions)
        errors, executed = rt.errors, rt.executed
    if truth is not None:
        for r in np.flatnonzero(reachable & ~executed):
            problems[r] = "the true machine's forward kinematics did not converge for these commands"
    outside, extrapolated = comp.outside, comp.extrapolated
    boxed_out = reachable & np.any(outside > 0, axis=1)
    outside_range = {c: reachable & (e > 0) for c, e in comp.condition_excess.items()}
    sigma = np.full((n, 2), np.nan)
    if trust.covariance is not None and reachable.any():
        _, Cp, Co = world_covariance(model, trust.spec, trust.covariance, comp.platform[reachable],
                                     take_conditions(conditions, reachable))
        sigma[reachable] = np.column_stack([rms_size(Cp), rms_size(Co)])
        run.sigma_inside.add(sigma[reachable & ~boxed_out, 0])
        run.sigma_outside.add(sigma[boxed_out, 0])
    run.extrapolated += int(extrapolated.sum())
    run.boxed_out += int(boxed_out.sum())
    if boxed_out.any():
        run.outside = list(np.maximum(run.outside, outside[boxed_out].max(axis=0)))
    run.condition_excess.update({c: max(run.condition_excess.get(c, 0.0), float(comp.condition_excess[c][rows].max()))
                                 for c, rows in outside_range.items() if rows.any()})
    status = ["ok" if not p else p for p in problems]
    for k in np.flatnonzero(extrapolated & ~np.array([bool(p) for p in problems], dtype=bool)):
        status[k] = _extrapolation_text(outside[k], {c: conditions[c][k] for c, rows in outside_range.items() if rows[k]},
                                        ranges)

    has_corr = nominal is not None
    run.rows += n
    run.valid += int(good.sum())
    run.reachable += int(reachable.sum())
    bad = [k for k, p in enumerate(problems) if p]
    run.bad += len(bad)
    run.first_bad += [(ids[k], problems[k]) for k in bad[:5 - len(run.first_bad)]]
    size = np.max(np.abs(correction), axis=1)
    if has_corr:
        run.correction.add(size[reachable])
    pos, ori = np.linalg.norm(errors[:, :3], axis=1), np.linalg.norm(errors[:, 3:], axis=1)
    run.position.add(pos[executed])
    run.orientation.add(ori[executed])

    rs = _reading_scale(model, units)
    blank = lambda values, keep: np.ma.masked_array(values, mask=~keep)  # noqa: E731  (empty cells)
    cols = [list(ids)] + [blank(readings[:, i] / rs, reachable) for i in range(6)]
    cols += [reachable, blank(size / rs, reachable & has_corr)]
    cols += [blank(correction[:, i] / rs, reachable & has_corr) for i in range(6)]
    if trust.covariance is not None:
        cols += [blank(sigma[:, 0] / units.length_scale, reachable), blank(sigma[:, 1] / units.angle_scale, reachable)]
    if truth is not None:
        cols += [blank(pos / units.length_scale, executed), blank(ori / units.angle_scale, executed)]
    return cols + [status]


def _extrapolation_summary(run: _Run, trust: _Trust) -> str | None:
    """The line that counts the extrapolated rows (None without a measured box)."""
    if trust.box is None:
        return None
    box = f"+/-{display.length(trust.box.translation)}, +/-{display.angle(trust.box.rotation)}"
    text = f"extrapolated: {run.boxed_out} of {run.reachable} reachable rows outside the measured box ({box})"
    if run.boxed_out:
        text += f", by up to {display.length(run.outside[0])} and {display.angle(run.outside[1])}"
    if trust.covariance is not None:
        parts = [f"{display.length(s.rms)} RMS {where} ({s.count} rows)"
                 for s, where in ((run.sigma_inside, "inside"), (run.sigma_outside, "outside")) if s.count]
        if parts:
            text += "; predicted position uncertainty (1 sigma): " + ", ".join(parts)
    return text


def _condition_summary(run: _Run, trust: _Trust) -> str | None:
    """The line that names the conditions some reachable rows take outside their measured ranges
    (None when none does)."""
    if not run.condition_excess:
        return None
    parts = []
    for c, e in run.condition_excess.items():
        low, high = trust.conditions.range_of(c)
        parts.append(f"{c} by up to {_condition(c, e)} (measured {_condition(c, low)}..{_condition(c, high)})")
    return (f"extrapolated: operating conditions outside the ranges the calibration measured, {', '.join(parts)}: "
            "the model's terms are extrapolated there")


def _print_warnings(run: _Run, model, model_path, record, trust: _Trust, units: Units, truth_path) -> None:
    """Warnings (uncalibrated model, no stroke limits, bad rows), extrapolation, the correction
    and the check of a run."""
    n = run.rows
    if record is None:
        err_console.print(
            f"warning: {model_path} has no [calibration] table: the commands are its plain inverse kinematics",
            markup=False,
            soft_wrap=True,
        )
    if not (model.leg_min is not None or model.leg_max is not None):
        err_console.print(
            f"warning: {model_path} has no stroke limits ([legs].min/max): 'reachable' only checks the assembly mode, the [limits] and the input",
            markup=False,
            soft_wrap=True,
        )
    if run.bad:
        err_console.print(
            f"warning: {run.bad} of {n} rows are bad or out of reach (see the status column); first ones:",
            markup=False,
            soft_wrap=True,
        )
        for i, p in run.first_bad:
            err_console.print(f"  {i}: {p}", markup=False, soft_wrap=True)
    if record is not None and trust.box is None:
        err_console.print(f"warning: {model_path}: the [calibration] record has no measured_box (written by an "
                          "older hexcal): extrapolation is not checked; recalibrate to record it",
                          markup=False, soft_wrap=True)
    if record is not None and trust.conditions is None and any(t.columns for t in model.terms):
        err_console.print(f"warning: {model_path}: the [calibration] record has no measured_conditions (written by "
                          "an older hexcal): extrapolation of the operating conditions is not checked; recalibrate to "
                          "record them", markup=False, soft_wrap=True)
    line = _extrapolation_summary(run, trust)
    if line is not None:
        (err_console if run.boxed_out else console).print(("warning: " if run.boxed_out else "") + line,
                                                          markup=False, soft_wrap=True)
    line = _condition_summary(run, trust)
    if line is not None:
        err_console.print("warning: " + line, markup=False, soft_wrap=True)
    if run.correction.count:
        rms, top = _fmt_reading(run.correction.rms, model, units), _fmt_reading(run.correction.max, model, units)
        console.print(
            f"correction against the nominal commands (largest leg change per pose): RMS {rms}, max {top}",
            markup=False,
            soft_wrap=True,
        )
    if truth_path is not None:
        _print_check(run, units, truth_path)


@click.command("compensate")
@model_argument
@click.argument("targets_path", metavar="TARGETS.csv", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Command file to write (id, l1..l6, reachable, correction, dl1..dl6, status).")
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
@result_option("the predicted uncertainty of each row.")
@accept_suspect_option
@force_option
@unit_options
@quiet_option
@json_option
def compensate_command(model_path, targets_path, out, truth_path, allow_uncalibrated, force, length_unit,
                       angle_unit, as_json, accept_suspect=False, result_path=None):
    """Leg commands that put the tool frame {D} at each target of TARGETS.csv, by the calibrated model.

    TARGETS.csv has columns x y z rx ry rz (pose of {D} in {W}, model units and Euler sequence;
    optional id). The output has one row per target, in order: l1..l6 are the commanded readings
    (as in the measurement file), `reachable` is false for targets outside the stroke limits, in
    the wrong assembly mode (platform or a leg across the base or platform plane), breaking the
    joint-angle, clearance or singularity limits of the model's [limits] table, or with bad
    numbers (their commands are left empty, never clipped), `correction` is the largest
    change of the commands against the nominal model, dl1..dl6 the changes per leg, and `status`
    says what is wrong with a row.
    """
    from ..compensation import nominal_from_correction
    from ..io.measurement_file import ids_of
    from ..io.results import read_calibration
    from ..io.tables import CHUNK_ROWS, LEG_COLUMNS, POSE_COLUMNS, TableWriter, iter_table, prefetched
    from ..io.workspace_file import read_limits

    mf = load_model(model_path)
    model = mf.model
    limits = read_limits(mf, model_path)
    record = read_calibration(mf, model_path)
    if record is None and not allow_uncalibrated:
        raise HexcalError(
            f"{model_path}: no [calibration] table, so this looks like a nominal model and compensating with it would "
            "change nothing; use the calibrated.toml written by `hexcal calibrate`, `hexcal ik` for plain inverse "
            "kinematics, or --allow-uncalibrated"
        )
    check_quality(record, model_path, accept_suspect)
    nominal = None if record is None else nominal_from_correction(model, record.spec, record.correction)
    trust = _trust(model, model_path, record, result_path)
    truth = None
    if truth_path is not None:
        truth = load_model(truth_path).model
        if truth.readings != model.readings:
            raise HexcalError(f"{truth_path}: readings are {truth.readings!r}, but {model_path} has {model.readings!r}")
    units = data_units(mf, length_unit, angle_unit)
    share_heaps()
    read = FileProgress()
    chunks = iter_table(targets_path, CHUNK_ROWS, progress=read)
    first = next(chunks)
    first.require(POSE_COLUMNS, "target pose of {D} in {W}")
    seen = set()  # the ids so far, for duplicates across chunks
    first_ids = ids_of(first, seen)
    check_output_file(out, [p for p in (model_path, targets_path, truth_path, result_path) if p is not None], force)

    header = ("id",) + LEG_COLUMNS + ("reachable", "correction") + tuple(f"dl{i + 1}" for i in range(6))
    header += ("sigma_position", "sigma_orientation") * (trust.covariance is not None)
    header += ("check_position", "check_orientation") * (truth is not None) + ("status",)
    run = _Run()
    with TableWriter(out, header) as writer:
        with read.bar("compensating", len(first)) as step:
            for table in itertools.chain([first], prefetched(chunks)):
                ids = first_ids if table is first else ids_of(table, seen, start=run.rows)
                writer.write(_compensate_chunk(table, ids, model, nominal, limits, trust, truth, units, run))
                step()
        reading_unit = units.length if model.readings == "length" else "encoder units"
        state = f"calibrated by {record.info.get('tool', 'an unknown tool')}" if record else "NOT calibrated"
        writer.close([
            f"hexcal compensate: model {model.name!r} ({state})",
            f"targets {targets_path.name}: {run.rows} rows, {run.valid} valid, {run.reachable} reachable; "
            f"poses in {units.length}/{units.angle}/{units.euler}, commands in {reading_unit}",
        ] + [line for line in [_extrapolation_summary(run, trust), _condition_summary(run, trust)] if line])
    n = run.rows
    _print_warnings(run, model, model_path, record, trust, units, truth_path)
    console.print(f"wrote {n} rows to {out}", markup=False, soft_wrap=True)
    if as_json:
        spread = lambda s: {"count": s.count, "rms": s.rms if s.count else None,  # noqa: E731
                            "max": s.max if s.count else None}
        print_json({"rows": n, "valid": run.valid, "reachable": run.reachable, "bad": run.bad,
                    "first_bad": [{"id": i, "status": p} for i, p in run.first_bad], "output": str(out),
                    "units": "SI (m, rad; readings as in the model)", "correction": spread(run.correction),
                    "extrapolated": run.extrapolated if trust.region is not None else None,
                    "outside_box": run.boxed_out if trust.box is not None else None,
                    "outside": {"translation": run.outside[0], "rotation": run.outside[1]},
                    "conditions_outside": run.condition_excess,
                    "sigma_position": {"inside": spread(run.sigma_inside), "outside": spread(run.sigma_outside)},
                    **({"check": {"position": spread(run.position), "orientation": spread(run.orientation)}}
                       if truth is not None else {})})


def _trust(model, model_path: Path, record, result_path: Path | None) -> _Trust:
    """The measured box and condition ranges of the record and, from the calibration's result.json (``result_path``, or
    the one beside the model), its parameter covariance."""
    from ..compensation import MeasuredRegion
    from ..io.results import read_result

    if record is None:
        return _Trust()
    region = MeasuredRegion(record.measured_box, record.measured_conditions)
    path = result_path if result_path is not None else model_path.parent / "result.json"
    if result_path is None and not path.is_file():
        return _Trust(region)
    return _Trust(region, record.spec, read_result(path, model).covariance)


def print_compensation_trial(trial, title: str = "Compensation") -> None:
    """The terminal table of a :class:`~hexcal.compensation.CompensationTrial` (mm and degrees)."""
    n = int(trial.compensated.executed.sum())
    rows = []
    for name, rt in (("nominal", trial.nominal), ("calibrated", trial.compensated)):
        (rp, ro), (mp, mo) = rt.rms(), rt.max()
        rows.append([name, rp, mp, ro, mo])
    pp, po = trial.predicted_rms
    rows.append(["predicted", pp, None, po, None])
    columns = [("commands", "text"), ("RMS position", "length"), ("max position", "length"),
               ("RMS orientation", "angle"), ("max orientation", "angle")]
    display.show(display.table(f"{title}: {n} random targets on the true machine", columns, rows))
    (cp, co), (ip, io) = trial.compensated.rms(), trial.improvement
    console.print(
        f"compensated / predicted RMS: {cp / pp:.3f} (position), {co / po:.3f} (orientation); nominal / "
        f"compensated RMS: {ip:.0f}x (position), {io:.0f}x (orientation); {trial.n_unreachable} targets out of reach. "
        "Predicted = sqrt(mean trace J Cov J^T); one calibration is one draw of the parameter error, so "
        "the ratio scatters by 10-20% between campaigns",
        markup=False,
        soft_wrap=True,
    )


def _print_check(run: _Run, units, truth_path) -> None:
    pos, ori = run.position, run.orientation
    row = [f"{pos.count} of {run.reachable} reachable"]
    row += [pos.rms, pos.max, ori.rms, ori.max] if pos.count else [None] * 4
    columns = [("executed", "text"), ("RMS position", "length"), ("max position", "length"),
               ("RMS orientation", "angle"), ("max orientation", "angle")]
    display.show(display.table(f"Round trip through {truth_path.name}: commands executed by forward kinematics",
                               columns, [row]))


COMMANDS = [compensate_command]
