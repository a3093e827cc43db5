"""``hexcal select``: compare candidate model-term sets by K-fold cross-validation on the user's
data (:func:`hexcal.selection.select_terms`), without writing a calibrated model.

The same selection runs inside ``calibrate --terms auto``: this module holds what both print and
record (:func:`run_selection`, :func:`print_selection`, :func:`selection_document`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from . import display
from .common import (
    console,
    force_option,
    json_option,
    load_model,
    model_argument,
    out_option,
    print_json,
    quiet_option,
    seed_option,
    transient_progress,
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

DEFAULT_FOLDS = 6
#: :data:`hexcal.selection.DEFAULT_CANDIDATES` as the help shows it (without importing the numerical modules)
DEFAULT_CANDIDATES_TEXT = "none; nonlinearity:2; nonlinearity:3"


def run_selection(calibrator, model, data, candidates, k: int, seed: int, unoffered=None):
    """:func:`~hexcal.selection.select_terms` with a progress bar over the candidates' fold fits
    (on stderr when it is a terminal, gone when done; none with ``--quiet`` or ``--json``), and the
    terms the candidates leave out for want of data (``unoffered``, :func:`hexcal.selection.not_offered`)."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from ..selection import select_terms

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("fits"),
               TimeElapsedColumn())
    with transient_progress(*columns, disable=console.quiet) as progress:
        task = progress.add_task(f"term selection, {k}-fold cross-validation", total=len(candidates) * k)
        sel = select_terms(calibrator, model, data, candidates, k, seed,
                           progress=lambda done, total: progress.update(task, completed=done, total=total))
    return dataclasses.replace(sel, not_offered=dict(unoffered or {}))


def _verdict(c) -> str:
    return "baseline" if not c.compared_with else "kept" if c.kept else "rejected"


def _reason(c) -> str:
    """Why a candidate was kept or rejected, with its numbers."""
    if not c.compared_with:
        return f"{c.label}: the baseline, the simplest candidate"
    word = "above" if c.kept else "not above"
    return (f"{c.label} against {c.compared_with}: gain {display.length(c.gain)} {word} its scatter "
            f"{display.length(c.std)}: {_verdict(c)}")


def print_selection(sel) -> None:
    """The candidates' held-out errors and fold scatter, the paired gain over the choice they were
    compared with, whether each was kept and why, the choice, and the terms not offered with the
    data each needs."""
    columns = [("terms", "text"), ("added", "text"), ("held-out", "length"), ("scatter", "length"),
               ("gain", "length"), ("verdict", "text")]
    rows = [[c.label, str(c.n_parameters), c.pooled, c.std, c.gain if c.compared_with else None,
             _verdict(c) + (" (selected)" if c.selected else "")] for c in sel.candidates]
    display.show(display.table(f"Term selection: {sel.metric}, {sel.k}-fold cross-validation (seed {sel.seed})",
                               columns, rows))
    for c in sel.candidates:
        console.print("  " + _reason(c), markup=False)
    console.print(f"selected terms: {sel.label} (added: parameters the terms add; held-out: over all held-out "
                  "poses; scatter: standard deviation over folds of the candidate's held-out error; gain: mean over "
                  "folds of the held-out error of the choice so far minus the candidate's, on the same folds; a "
                  "candidate is kept when its gain exceeds its scatter)")
    for name, needs in sel.not_offered.items():
        console.print(f"not offered: {name}, which needs {needs}", markup=False, soft_wrap=True)


def selection_document(sel, units, prior=None) -> dict:
    """The term selection for result.json or ``select --out`` (lengths in model units); ``prior``
    the :class:`~hexcal.identification.GaussianPrior` the fits took, if any."""
    ls = units.length_scale
    doc = {"metric": sel.metric, "folds": sel.k, "seed": sel.seed, "selected": sel.label, "unit": units.length,
           "rule": "a candidate replaces the current choice when the mean over folds of its paired held-out gain "
                   "exceeds the standard deviation over folds of its own held-out error",
           "candidates": [{"terms": c.label, "added_parameters": c.n_parameters, "held_out_rms": c.pooled / ls,
                           "fold_rms": [float(v / ls) for v in c.folds], "fold_scatter": c.std / ls,
                           "compared_with": c.compared_with or None, "gain": c.gain / ls,
                           "kept": bool(c.kept), "verdict": _verdict(c), "reason": _reason(c),
                           "selected": c.selected}
                          for c in sel.candidates],
           "not_offered": dict(sel.not_offered)}
    if prior is not None:
        doc["prior"] = {"source": prior.source, "parameters": list(prior.names)}
    return doc


def parse_candidates(values) -> list[dict]:
    """Term sets from ``--candidates`` values: each a term set (``none``, ``nonlinearity:2``), or
    several separated by ``;``."""
    from ..terms import parse_terms

    out = []
    for value in values:
        for text in [t.strip() for t in value.split(";") if t.strip()]:
            try:
                terms = parse_terms(text)
            except ValueError as exc:
                raise click.BadParameter(str(exc), param_hint="--candidates") from None
            if terms in out:
                raise click.BadParameter(f"{text!r} is given twice", param_hint="--candidates")
            out.append(terms)
    if not out:
        raise click.BadParameter("give at least one term set", param_hint="--candidates")
    return out


@click.command("select")
@model_argument
@click.argument("measurements_path", metavar="MEASUREMENTS.csv", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Write the comparison here (JSON: the 'term_selection' of calibrate's result.json, with the "
            "provenance).", required=False)
@click.option("--candidates", "candidates", multiple=True, metavar="SETS",
              help="Candidate term sets, separated by ';' or given one per option: 'none', 'nonlinearity:K' "
                   f"(see calibrate --terms) [default: {DEFAULT_CANDIDATES_TEXT}; and compliance, alone and with "
                   "each, when the model has a payload or the file load columns; thermal likewise when a "
                   "temperature column changes; pose_correction:elevation and pose_correction:elevation/2 when an "
                   "elevation column changes].")
@click.option("--cv-folds", "k", type=click.IntRange(2, None), default=DEFAULT_FOLDS, show_default=True,
              metavar="K", help="Number of cross-validation folds.")
@seed_option("Seed of the shuffle that deals the poses into folds (the same folds for every candidate).")
@measurement_options
@prior_option
@click.option("--fix", "fixed", multiple=True, metavar="PATTERN",
              help="Hold parameters at nominal, by name or pattern (e.g. 'base*'); repeatable.")
@click.option("--max-iter", type=click.IntRange(1, 10000), default=50, show_default=True)
@click.option("--targets", "targets_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Point targets: approximate (e.g. CAD) target positions in {D}, a file target,x,y,z [default: "
                   "the model file's [targets], else estimated from the data].")
@force_option
@unit_options
@quiet_option
@json_option
def select_command(model_path, measurements_path, out, candidates, k, seed, points_path, quaternion_order, formulation,
                   sigma_position, sigma_orientation, sigma_point, sigma_leg, targets_route, per_session, loss,
                   outlier_level, prior_path, fixed, max_iter, targets_path, force, length_unit, angle_unit, as_json):
    """Compare candidate model-term sets on MEASUREMENTS.csv by K-fold cross-validation: each
    candidate is fitted on the same K-1 folds and scored on the held-out one. Prints the held-out
    error of each candidate with its fold-to-fold scatter, the paired gain over the simpler choice,
    and which terms earn their place; writes no model (then `hexcal calibrate --terms ...`).
    """
    from ..identification import Calibrator
    from ..io.measurement_file import check_conditions
    from ..io.results import provenance_document, write_result
    from ..selection import default_candidates, not_offered, with_terms
    from .common import check_output_file

    mf = load_model(model_path)
    sets = parse_candidates(candidates) if candidates else None
    inputs = [("model", model_path), ("measurements", measurements_path), ("points", points_path),
              ("targets", targets_path), ("prior", prior_path)]
    if out is not None:
        check_output_file(out, [p for _, p in inputs if p is not None], force)
    data = load_data(mf, measurements_path, points_path, quaternion_order, length_unit, angle_unit, model_path)
    unoffered = {} if sets else not_offered(mf.model, data)
    sets = sets or list(default_candidates(mf.model, data))
    settings = calibrator_settings(mf, sigma_position, sigma_orientation, sigma_point, sigma_leg, formulation,
                                   targets_route, per_session, loss, model_path, outlier_level)
    settings["targets"] = given_targets(mf, model_path, targets_path, data, points_path, length_unit)[0]
    calibrator = Calibrator(fixed=fixed, max_iter=max_iter, **settings)
    fits = [with_terms(mf.model, t) for t in sets]
    for fit in fits:
        check_conditions(measurements_path, fit, list(data.conditions))
    calibrator.prior = load_prior(prior_path, mf, fits, data, calibrator)
    sel = run_selection(calibrator, mf.model, data, sets, k, seed, unoffered)
    document = {"term_selection": selection_document(sel, mf.units, calibrator.prior),
                "provenance": provenance_document([(role, p) for role, p in inputs if p is not None])}
    print_selection(sel)
    if calibrator.prior is not None:
        console.print(f"prior ({prior_path}): Gaussian priors on {', '.join(calibrator.prior.names[:6])}"
                      f"{', ...' if len(calibrator.prior) > 6 else ''}; each candidate's fits take those on its own "
                      "parameters", markup=False)
    if out is not None:
        write_result(out, document)
        console.print(f"wrote {out}")
    console.print(f"next: hexcal calibrate {model_path} {measurements_path} --terms {sel.label} --out DIR",
                  markup=False)
    if as_json:
        print_json(document)


COMMANDS = [select_command]
