"""``hexcal calibrate``: fit a model to pose, leg or point-target measurements."""

from __future__ import annotations

import dataclasses
import json
import math
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import click

from . import display
from .common import (
    console,
    data_units,
    force_option,
    err_console,
    json_option,
    load_model,
    model_argument,
    note,
    out_option,
    prepare_output_dir,
    print_json,
    quiet_option,
    unit_options,
)
from .measurement_options import (
    calibrator_settings,
    given_targets,
    load_data,
    load_prior,
    measurement_options,
    prior_option,
)
from .select import DEFAULT_FOLDS, print_selection, run_selection, selection_document

if TYPE_CHECKING:
    from ..identification import Calibrator
    from ..quality import Verdict


def print_summary(cal: Calibrator, units, verdict: Verdict | None = None, title: str = "Calibration",
                  suggested: dict | None = None) -> None:
    """The terminal summary of a fit: convergence table, before/after errors, the solver's status,
    the fit-quality verdict (default: :func:`hexcal.quality.assess`) and the ``suggested`` poses
    (:func:`hexcal.planning.suggest_poses`), if any."""
    import numpy as np

    from ..quality import assess

    legs = any(np.isfinite(h.get("rmsle", np.nan)) for h in cal.history_)
    columns = [("iteration", "text"), ("RMSPE", "length"), ("RMSOE", "angle")] + [("RMS leg", "length")] * legs
    rows = [[str(h["iteration"]), h["rmspe"], h["rmsoe"]] + [h["rmsle"]] * legs for h in cal.history_]
    display.show(display.table(f"{title}: convergence (RMS position, orientation{', leg residual' if legs else ''} "
                               "error per iteration)", columns, rows))
    b, a = cal.residuals_before_, cal.residuals_after_
    rows = [("before", b), ("after", a)]
    if cal.outliers_:  # least squares leaves the flagged poses' errors in "after"; show the clean ones too
        clean = ~np.isin(np.asarray(cal.ids_), [o["id"] for o in cal.outliers_])
        rows.append(("after, clean", a.subset(clean)))
    display.show(residual_table("Fit residuals", rows, units))
    if cal.outliers_:
        console.print(f"after, clean: the {int(clean.sum())} poses other than the {len(cal.outliers_)} outliers")
    console.print(
        f"poses {cal.n_poses_}, parameters {len(cal.names_)}, rank {cal.rank_} "
        f"({len(cal.names_) - cal.rank_ - int(cal.fixed_.sum())} unidentifiable combinations fixed by the "
        f"'{cal.gauge}' gauge or held at nominal), iterations {cal.n_iter_}, "
        f"{'converged' if cal.converged_ else f'NOT converged ({cal.status_})'}, "
        f"variance factor {cal.variance_factor_:.3g}"
    )
    print_prior(cal)
    if not cal.converged_:
        err_console.print(f"warning: the iterations stopped before converging ({cal.status_}): {cal.message_}")
    verdict = verdict or assess(cal, units)
    colour = {"ok": "green", "suspect": "yellow", "failed": "red"}[verdict.status]
    console.print(f"fit quality: [bold {colour}]{verdict.status}[/bold {colour}]"
                  + "".join(f"\n  - {r}" for r in verdict.reasons))
    if cal.excluded_:
        err_console.print(f"warning: {len(cal.excluded_)} poses excluded (forward kinematics did not converge): "
                          f"{', '.join(cal.excluded_[:10])}")
    if len(cal.sessions_) > 1:
        console.print(f"sessions: {cal.sessions_[0]} (reference), {', '.join(cal.sessions_[1:])}; per-session "
                      f"parameters: {', '.join(cal.per_session)}")
    if len(cal.targets_):
        tf = cal.target_frame_
        console.print("targets: in the CAD-aligned {D} (layout departs from the CAD positions by "
                      f"{display.length(tf.rms)} RMS)" if tf is not None else
                      "targets: in the {D} fixed by the gauge, which may sit a rigid motion away from CAD positions "
                      "(--targets-frame cad aligns them)", markup=False)
    if cal.registration_ is not None and cal.registration_.suspect():
        bad = cal.registration_.suspect()
        err_console.print(f"warning: {len(bad)} poses fit the target constellation badly (registration chi-square "
                          f"beyond its 0.999 quantile): {', '.join(bad[:20])}")
    if cal.outliers_:
        listed = ", ".join(f"{o['id']} ({o['standardized_residual']:.3g})" for o in cal.outliers_[:20])
        err_console.print(f"warning: {len(cal.outliers_)} outlier poses flagged and left out of the final fit "
                          f"(id and standardized residual): {listed}")
    if suggested is not None:
        sp = suggested
        err_console.print(f"warning: the data cannot see {sp['directions']} parameter combinations beyond the gauge "
                          "(listed in result.json under 'unidentifiable'); the model is the best fit of the rest. "
                          f"Measuring these {len(sp['poses'])} poses would show them (also in result.json under "
                          "'suggested_poses'; or plan more with `hexcal plan --existing`):")
        columns = [(f"{c} [{units.length if c in 'xyz' else units.angle}]", "number") for c in ("x", "y", "z", "rx", "ry", "rz")]
        display.show(display.table(None, columns, units.pose_from_si(sp["poses"]).tolist()), err_console)


def print_prior(cal: Calibrator) -> None:
    """With a prior: on how many parameters, the rank with it and from the data, and what it set
    that the data cannot see."""
    if not len(cal.prior_):
        return
    shown = sorted(cal.names_[k] for k in cal.prior_determined_.nonzero()[0])
    console.print(f"prior ({cal.prior.source or 'given'}): on {len(cal.prior_)} parameters; rank "
                  f"{cal.prior_rank_} with the prior, {cal.rank_} from the data: {len(cal.prior_directions_)} "
                  "directions are set by the prior, not seen by the data"
                  + (f" (parameters {', '.join(shown[:8])}{', ...' if len(shown) > 8 else ''})" if shown else ""),
                  markup=False)


def detective(cal, data, make_calibrator, mf, measurements_path, quaternion_order, length_unit, angle_unit,
              model_path) -> list[str]:
    """The convention detective's findings for a fit (or for data that could not be fitted, ``cal``
    None), one line each in the model file's units (see :mod:`hexcal.conventions`)."""
    from ..conventions import detect
    from ..io.measurement_file import measurement_conventions, model_file_settings
    from ..measurements import PoseMeasurements

    if not isinstance(data, PoseMeasurements):
        return []
    orientation, file_units, angles = measurement_conventions(
        measurements_path, data_units(mf, length_unit, angle_unit), mf.model.readings)
    order = quaternion_order or model_file_settings(mf.raw, model_path)["quaternion"]
    with console.status("checking the file's conventions..."):
        found = detect(cal, data, make_calibrator, mf.model, file_units, orientation=orientation,
                       readings=mf.model.readings, quaternion=order, angles=angles)
    return [f.message(mf.units) for f in found[:1]]


def judge(cal, data, make_calibrator, mf, measurements_path, quaternion_order, length_unit, angle_unit,
          model_path) -> Verdict:
    """The fit-quality verdict, with the convention detective's finding when the fit is not ok
    or the errors before it look like a convention problem."""
    from ..conventions import looks_like_convention_problem
    from ..quality import assess

    verdict = assess(cal, mf.units)
    if not verdict.ok or looks_like_convention_problem(cal):
        found = detective(cal, data, make_calibrator, mf, measurements_path, quaternion_order, length_unit,
                          angle_unit, model_path)
        verdict = verdict.with_causes(found)
    return verdict


def report_verdict(verdict: Verdict, out: Path) -> None:
    """Warn on stderr for a suspect fit; raise :class:`CalibrationFailed` (exit 4) for a failed one."""
    from ..errors import CalibrationFailed

    if verdict.status == "failed":
        raise CalibrationFailed(f"the calibration failed its quality check: {'; '.join(verdict.reasons)}. "
                                f"{out / 'calibrated.toml'} is marked failed; compensate and export refuse it")
    if verdict.status == "suspect":
        err_console.print(f"warning: the calibration is suspect: {'; '.join(verdict.reasons)}. compensate and "
                          "export refuse it without --accept-suspect", soft_wrap=True)


def targets_table(cal: Calibrator, units) -> tuple[dict, dict]:
    """``{"targets": {name: [x, y, z]}}`` (target positions in {D}, model units) for calibrated.toml
    when point targets were used, and the comment that says which {D}; ``({}, {})`` otherwise."""
    from ..io.results import targets_frame_document

    if not len(cal.targets_):
        return {}, {}
    note = targets_frame_document(cal, units)["note"]
    table = {k: [float(v / units.length_scale) for v in p] for k, p in zip(cal.target_names_, cal.targets_)}
    return {"targets": table}, {"targets": "\n".join(textwrap.wrap(note, 96))}


RESIDUAL_COLUMNS = (("RMS position", "rms_position", "length"), ("max position", "max_position", "length"),
                    ("RMS orientation", "rms_orientation", "angle"), ("max orientation", "max_orientation", "angle"),
                    ("RMS leg residual", "rms_legs", "length"), ("max leg residual", "max_legs", "length"))
#: The RMS rows of :data:`RESIDUAL_COLUMNS`: the figures averaged over folds.
RMS_COLUMNS = tuple(c for c in RESIDUAL_COLUMNS if c[1].startswith("rms_"))


def residual_table(title: str, rows, units=None):
    """Position, orientation and leg-residual RMS/max (rows) of each ``(name, ResidualSummary)``
    (columns); quantities with no data (e.g. orientation for point targets) are left out."""
    quantities = [c for c in RESIDUAL_COLUMNS if any(not math.isnan(getattr(s, c[1])) for _, s in rows)]
    return display.quantity_table(title, [name for name, _ in rows],
                                  [(label, kind, [getattr(s, attr) for _, s in rows]) for label, attr, kind in quantities])


def print_cross_validation(cv, units) -> None:
    """Held-out errors of each fold and their mean."""
    rows = [(f"fold {f.fold} ({len(f.test_ids)} poses)", f.errors) for f in cv.folds] + [("all held-out poses", cv.pooled)]
    display.show(residual_table(f"{len(cv.folds)}-fold cross-validation: held-out errors", rows, units))
    means = [(label, cv.mean(attr), kind) for label, attr, kind in RMS_COLUMNS if math.isfinite(cv.mean(attr))]
    console.print("mean over folds: " + ", ".join(f"{label} {display.quantity(v, kind)}" for label, v, kind in means))


@click.command("calibrate")
@model_argument
@click.argument("measurements_path", metavar="MEASUREMENTS.csv", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Output folder for calibrated.toml and result.json.", folder=True)
@click.option("--method", type=click.Choice(["lm", "paper"]), default="lm", show_default=True,
              help="Levenberg-Marquardt, or the paper's iterative least squares (Gauss-Newton, Eq. 31 stop).")
@measurement_options
@prior_option
@click.option("--cv", "cv", type=click.IntRange(2, None), default=None, metavar="K",
              help="Also run K-fold cross-validation and report each fold's held-out errors and the mean.")
@click.option("--terms", "terms", default=None, metavar="TERMS",
              help="Model terms beyond the geometry, comma-separated: 'none', 'nonlinearity[:K]' (per-leg reading "
                   "nonlinearity, a polynomial of order K >= 2 in the strut length), 'compliance' (axial leg "
                   "compliance under the payload of [terms.compliance] and the file's load columns), 'thermal' "
                   "(thermal growth with the file's temperature columns), 'pose_correction:COLUMN[+COLUMN...][/K]' (an "
                   "offset of {D} that is a polynomial of order K, default 1, in condition columns such as elevation "
                   "and temperature), or 'auto' (choose among none, "
                   "nonlinearity:2, nonlinearity:3 and the combinations with compliance, thermal and an elevation "
                   "correction that the data "
                   "can support, by K-fold cross-validation, K from --cv, default 6; `hexcal select` compares "
                   "without fitting) [default: the model file's [terms]].")
@click.option("--fix", "fixed", multiple=True, metavar="PATTERN",
              help="Hold parameters at nominal, by name or pattern (e.g. 'base*'); repeatable.")
@click.option("--gauge", type=click.Choice(["nominal", "none"]), default="nominal", show_default=True,
              help="How the 12 unobservable rigid motions are fixed.")
@click.option("--max-iter", type=click.IntRange(1, 10000), default=50, show_default=True)
@click.option("--targets", "targets_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Point targets: approximate (e.g. CAD) target positions in {D}, a file target,x,y,z; they start "
                   "the fit [default: the model file's [targets], else estimated from the data].")
@click.option("--targets-frame", type=click.Choice(["gauge", "cad"]), default="gauge", show_default=True,
              help="Point targets: write the targets in the {D} the gauge leaves, or in the frame where they best "
                   "fit the given CAD positions (--targets or [targets]; moves [frames].platform_tool with them).")
@force_option
@click.option("--report", "report", is_flag=True, help="Also write OUT/report.html and OUT/figures/ (see `hexcal report`).")
@unit_options
@quiet_option
@json_option
def calibrate_command(model_path, measurements_path, out, method, sigma_position, sigma_orientation, fixed, gauge,
                      max_iter, force, length_unit, angle_unit, report=False, points_path=None, quaternion_order=None,
                      formulation="forward", sigma_point=None, sigma_leg=None, targets_route="direct", per_session=None,
                      loss="linear", cv=None, outlier_level=1e-3, targets_path=None, targets_frame="gauge",
                      as_json=False, terms=None, prior_path=None):
    """Calibrate MODEL.toml on MEASUREMENTS.csv (columns l1..l6, x y z and rx ry rz, qx qy qz qw or
    r11..r33; optional id and session), or on point targets with --points.

    Writes OUT/calibrated.toml (same schema as the model, ready for every command) and
    OUT/result.json (parameters, standard deviations, rank, history, residuals).
    """
    from ..identification import Calibrator
    from ..planning import suggest_poses

    mf = load_model(model_path)
    units = mf.units
    data = load_data(mf, measurements_path, points_path, quaternion_order, length_unit, angle_unit, model_path)
    prepare_output_dir(out, ["calibrated.toml", "result.json", "report.html"], force)
    settings = _settings(mf, model_path, data, points_path, length_unit, targets_path, targets_frame, targets_route,
                         calibrator_settings(mf, sigma_position, sigma_orientation, sigma_point, sigma_leg, formulation,
                                             targets_route, per_session, loss, model_path, outlier_level))

    def make_calibrator():
        return Calibrator(method=method, fixed=fixed, gauge=gauge, max_iter=max_iter, **settings)

    model, selection = _model_with_terms(mf, terms, make_calibrator, data, measurements_path, cv, prior_path, settings)
    args = (dataclasses.replace(mf, model=model), measurements_path, quaternion_order, length_unit, angle_unit,
            model_path)
    cal = _fit(make_calibrator, model, data, args)
    verdict = judge(cal, data, make_calibrator, *args)
    suggested = suggest_poses(cal, data)
    inputs = [("model", model_path), ("measurements", measurements_path), ("points", points_path),
              ("targets", targets_path), ("prior", prior_path)]
    document, cv_result = _result(cal, units, suggested, verdict, inputs, make_calibrator, model, data, cv,
                                  selection)
    # both files at the end, so that a failed cross-validation leaves no partial output
    _write_model_and_result(out, cal, mf, units, measurements_path.name, verdict, data, document)
    print_summary(cal, units, verdict, suggested=suggested)
    if selection is not None:
        print_selection(selection)
    if cv:
        print_cross_validation(cv_result, units)
    console.print(f"wrote {out / 'calibrated.toml'} and {out / 'result.json'}")
    if as_json:
        print_json(document)
    _report(report, document, cal, units, data, out)
    report_verdict(verdict, out)


def _settings(mf, model_path, data, points_path, length_unit, targets_path, targets_frame, targets_route,
              settings: dict) -> dict:
    """The calibrator settings of the measurement options, with the given target positions
    (``--targets`` or the model file's ``[targets]``) and ``--targets-frame``."""
    given, source = given_targets(mf, model_path, targets_path, data, points_path, length_unit)
    if targets_frame == "cad" and given is None:
        raise click.BadParameter("needs point-target data and the CAD positions of the targets: a [targets] table "
                                 "in MODEL.toml or --targets FILE", param_hint="--targets-frame")
    settings.update(targets=given, targets_frame=targets_frame)
    if given is not None and targets_route == "registration" and targets_frame == "gauge":
        note(f"the registration route estimates the target layout from the data; the positions in {source} are "
             "used only with --targets-frame cad")
    return settings


def _model_with_terms(mf, terms, make_calibrator, data, measurements_path, cv, prior_path, settings: dict):
    """The model to fit with the ``--terms`` asked for, and the term selection (``--terms auto``,
    K-fold with K from ``--cv``, default 6) or None; ``settings["prior"]`` set from ``--prior``
    (its keys checked against the parameters of every model fitted, and the operating conditions
    of ``data``, from ``measurements_path``, against their terms)."""
    from ..io.measurement_file import check_conditions
    from ..selection import default_candidates, not_offered, with_terms
    from ..terms import parse_terms

    model = mf.model
    candidates = default_candidates(model, data)
    if terms is not None and terms != "auto":
        try:
            model = with_terms(model, parse_terms(terms))
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--terms") from None
    fits = [with_terms(model, t) for t in candidates] if terms == "auto" else [model]
    for fit in fits:
        check_conditions(measurements_path, fit, list(data.conditions))
    settings["prior"] = load_prior(prior_path, mf, fits, data, make_calibrator())
    if terms != "auto":
        return model, None
    selection = run_selection(make_calibrator(), model, data, candidates, cv or DEFAULT_FOLDS, 0,
                              not_offered(model, data))
    return with_terms(model, selection.terms), selection


def _fit(make_calibrator, model, data, args):
    """A calibrator fitted to ``data``; when there is nothing to fit, the error carries the
    convention detective's finding, if any (``args``: the detective's file arguments)."""
    from ..errors import IdentificationError

    cal = make_calibrator()
    try:
        with console.status("calibrating..."):
            cal.fit(model, data)
    except IdentificationError as exc:  # nothing to fit: a convention may explain why
        found = detective(None, data, make_calibrator, *args) if "forward kinematics failed" in str(exc) else []
        if found:
            raise IdentificationError(f"{exc}; {found[0]}") from None
        raise
    return cal


def _result(cal, units, suggested, verdict, inputs, make_calibrator, model, data, cv, selection):
    """The result.json document (with the provenance of the ``inputs`` given, the K-fold
    cross-validation with ``--cv`` and the term selection), and the cross-validation or None."""
    from ..io.results import cross_validation_document, provenance_document, result_document
    from ..validation import cross_validate

    document = result_document(cal, units, cal.ids_, suggested, verdict)
    document["provenance"] = provenance_document([(role, p) for role, p in inputs if p is not None])
    cv_result = None
    if cv:
        with console.status(f"{cv}-fold cross-validation..."):
            cv_result = cross_validate(make_calibrator(), model, data, cv)
        document["cross_validation"] = cross_validation_document(cv_result, units)
    if selection is not None:
        document["term_selection"] = selection_document(selection, units, make_calibrator().prior)
    return document, cv_result


def _write_model_and_result(out: Path, cal, mf, units, measurements_name: str, verdict, data, document) -> None:
    """OUT/calibrated.toml (with its calibration record and targets) and OUT/result.json."""
    from ..io.model_file import write_model
    from ..io.results import calibration_table, write_result
    from ..report.run import measured_box
    from ..terms import ConditionRanges

    targets, comments = targets_table(cal, units)
    record = calibration_table(cal, units, measurements_name, verdict, measured_box(cal.model_, data.readings, data.conditions),
                               ConditionRanges.spanned(cal.model_, data.conditions))
    write_model(out / "calibrated.toml", cal.model_.replace(name=f"{mf.model.name}-calibrated"), units,
                extra={"calibration": record, **targets}, comments=comments)
    write_result(out / "result.json", document)


def _report(report: bool, document: dict, cal, units, data, out: Path) -> None:
    """OUT/report.html with ``--report``; otherwise an earlier run's report is removed (it would
    contradict this result)."""
    from ..report import CalibrationRun, remove_report

    if report:
        from .report import make_report

        make_report(CalibrationRun.from_document(json.loads(json.dumps(document)), cal.model_, units, data), out, None,
                    None)
    else:
        remove_report(out)

COMMANDS = [calibrate_command]
