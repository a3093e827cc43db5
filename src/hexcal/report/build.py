"""Assemble the calibration report: the numbers behind every figure, the figures and the page.

:func:`build_report` computes everything in memory (nothing is written), so an interrupted run
leaves no partial output; :func:`write_report` then writes ``figures/*.png|svg`` and
``report.html`` atomically. Each section of the page is drawn by one function; the pass/fail
checks against an accuracy spec are computed apart (:func:`verdicts`), from the numbers only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from .. import formatting
from ..io.atomic import write_bytes, write_text
from ..io.results import hexcal_version
from ..kinematics import forward_kinematics, joint_lengths
from ..terms import CONDITION_COLUMNS, ConditionRanges, TermContext, take_conditions
from ..prediction import AccuracyMap, accuracy_map, accuracy_vs_poses
from ..workspace import Box
from . import figures, html
from .files import FIGURES, remove_figures, remove_report, term_figure
from .run import CalibrationRun

__all__ = ["AccuracySpec", "Report", "build_report", "outliers", "verdicts", "banner", "term_band", "write_report",
           "remove_report", "FIGURES", "OUTLIER_LEVEL"]

OUTLIER_LEVEL = 1e-3  # tail probability of the chi-square(6) test on a pose's normalised residual
MAP_POSES = 1000  # Sobol poses of the accuracy map
FIGURE4_MAX = 50  # poses of the accuracy-against-poses curve: the measured ones, then random ones up to this
FIGURE4_SIZES = 30  # most points on that curve
FIGURE4_TEST = 300  # accuracy-map poses over which that curve's error is predicted
SLICE_POINTS = 41  # grid points per side of the accuracy slices (plane through home, lines along each axis)


@dataclass(frozen=True)
class AccuracySpec:
    """Optional accuracy requirement, SI: the position (m) and orientation (rad) error that the
    worst measured residual and the worst predicted 95% uncertainty must not exceed."""

    position: float | None = None
    orientation: float | None = None


@dataclass(frozen=True, eq=False)
class Report:
    """A built report: the HTML text, the figures ``{name: (png, svg)}`` and the summary checks
    ``[(check, value, limit, passed)]`` (model units, as text)."""

    html: str
    figures: dict
    checks: list = field(default_factory=list)
    passed: bool | None = None
    facts: list = field(default_factory=list)


def outliers(run: CalibrationRun) -> set:
    """Poses to mark as outliers.

    A robust fit (``loss`` other than ``"linear"`` in the document) lists its own. Otherwise a pose
    is marked when its normalised after-calibration residual ``r^2 = (p / sigma_p)^2 +
    (o / sigma_o)^2`` exceeds the chi-square(6) bound at :data:`OUTLIER_LEVEL`, with the sigmas
    inflated by the robust residual scale ``median(r^2) / median(chi2(6))`` when that is above 1
    (least squares spreads a blunder over every pose, so the stated sigmas alone would flag them
    all). Poses without both a position and an orientation residual are not tested.
    """
    doc = run.document
    if doc.get("loss", "linear") != "linear":
        return {o["id"] if isinstance(o, dict) else str(o) for o in doc.get("outliers") or []}
    sp, so = doc["sigma"]["position"], doc["sigma"]["orientation"]
    per_pose = [r for r in doc["residuals"]["after"]["per_pose"]
                if r.get("position") is not None and r.get("orientation") is not None]
    if not (sp and so and sp > 0 and so > 0) or not per_pose:
        return set()
    r2 = np.array([(r["position"] / sp) ** 2 + (r["orientation"] / so) ** 2 for r in per_pose])
    scale = max(1.0, float(np.median(r2)) / stats.chi2.ppf(0.5, 6))
    limit = stats.chi2.ppf(1.0 - OUTLIER_LEVEL, 6) * scale
    return {r["id"] for r, v in zip(per_pose, r2) if v > limit}


def _exaggeration(run: CalibrationRun) -> float:
    """A 1-2-5 factor that makes the largest joint displacement about 8% of the platform radius."""
    d = max(np.abs(run.model.base_joints - run.nominal.base_joints).max(),
            np.abs(run.model.platform_joints - run.nominal.platform_joints).max())
    radius = float(np.mean(np.linalg.norm(run.nominal.platform_joints, axis=1)))
    if d <= 0:
        return 1.0
    raw = max(1.0, 0.08 * radius / d)
    e = 10.0 ** np.floor(np.log10(raw))
    return float(max(m * e for m in (1, 2, 5) if m * e <= raw))


def _fmt(v, digits=4) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def _si(value, scale):
    """A ``result.json`` value (model units, or null when not measured) in SI, or None."""
    return None if value is None else value * scale


def verdicts(run: CalibrationRun, spec: AccuracySpec | None, amap: AccuracyMap) -> list:
    """The pass/fail checks of ``run`` against ``spec``: ``[(check, value, limit, passed)]`` (value
    and limit as text, in the unit that fits them). The worst measured residual after calibration and the worst
    predicted 95% uncertainty of the accuracy map must not exceed the spec; a limit not set or a
    value not measured gives no check."""
    if spec is None:
        return []
    u, a = run.units, run.document["residuals"]["after"]
    checks = []
    for label, value, limit, kind in (
        ("max position residual after calibration", _si(a["max_position"], u.length_scale), spec.position, "length"),
        ("worst predicted 95% position uncertainty", float(amap.p95_position.max()), spec.position, "length"),
        ("max orientation residual after calibration", _si(a["max_orientation"], u.angle_scale), spec.orientation,
         "angle"),
        ("worst predicted 95% orientation uncertainty", float(amap.p95_orientation.max()), spec.orientation, "angle"),
    ):
        if limit is not None and value is not None and np.isfinite(value):
            name, scale = formatting.unit_for([value, limit], kind)
            checks.append((label, f"{formatting.number(value / scale)} {name}",
                           f"{formatting.number(limit / scale)} {name}", bool(value <= limit)))
    return checks


def banner(run: CalibrationRun, passed: bool | None) -> tuple[str, str, list]:
    """The verdict at the top of the report, from the numbers only: ``(level, headline, reasons)``
    with ``level`` ``"ok"``, ``"suspect"`` or ``"failed"``. The fit-quality verdict of
    :mod:`hexcal.quality` (in ``result.json``) sets it; a fit that did not converge or a failed
    accuracy spec make it ``"failed"``."""
    doc = run.document
    quality = doc.get("quality") or {"status": "ok", "reasons": []}
    level, reasons = quality["status"], list(quality["reasons"])
    if not doc["converged"] and level == "ok":
        level = "suspect"
        reasons.append(f"the solver did not converge ({doc.get('status', 'not converged')})")
    if passed is False:
        level = "failed"
        reasons.append("the accuracy spec is not met (see the checks below)")
    if level == "ok":
        headline = "Fit quality OK" + (" and the accuracy spec is met" if passed else "")
    else:
        headline = (f"Fit quality {level.upper()}: do not load this model into a controller before the cause is "
                    "found; compensate and export refuse it without --accept-suspect")
    return level, headline, reasons


def _facts(doc: dict) -> list:
    return [
        ("poses", doc["n_poses"]), ("parameters", doc["n_parameters"]), ("rank", doc["rank"]),
        ("iterations", doc["iterations"]), ("converged", "yes" if doc["converged"] else "NO"),
        ("method", doc["method"]), ("variance factor", _fmt(doc["variance_factor"])),
    ] + ([("fit quality", doc["quality"]["status"])] if "quality" in doc else [])


def _si_table(columns, rows) -> str:
    """An HTML table of ``rows`` under ``columns`` ``(header, kind)``: "length" / "angle" cells are
    SI values shown in the unit that fits the column (in its header), as on the terminal."""
    headers, cols = [], []
    for k, (header, kind) in enumerate(columns):
        values = [r[k] for r in rows]
        if kind in ("length", "angle"):
            name, scale = formatting.unit_for([v for v in values if v is not None], kind)
            header = f"{header} [{name}]"
            values = [formatting.number(None if v is None else v / scale) for v in values]
        headers.append(header)
        cols.append(values)
    return html.table(headers, list(zip(*cols)))


def _errors_table(run: CalibrationRun, rows) -> str:
    """Before / after error summaries (``result.json`` dicts, model units) in readable units."""
    u = run.units

    def si(v, scale):
        return None if v is None else v * scale

    return _si_table(
        [("model", "text"), ("RMS position", "length"), ("max position", "length"), ("RMS orientation", "angle"),
         ("max orientation", "angle")],
        [(name, si(r["rms_position"], u.length_scale), si(r["max_position"], u.length_scale),
          si(r["rms_orientation"], u.angle_scale), si(r["max_orientation"], u.angle_scale)) for name, r in rows])


def _summary_section(run: CalibrationRun, checks: list, passed: bool | None, facts: list) -> str:
    doc = run.document
    level, headline, reasons = banner(run, passed)
    items = "".join(f"<li>{html.esc(r)}</li>" for r in reasons)
    summary = (f'<div class="banner {level}"><strong>{html.esc(headline)}.</strong>'
               + (f"<ul>{items}</ul>" if items else "") + "</div>")
    summary += "<p>Errors on the measured poses:</p>" + _errors_table(
        run, [("before (nominal)", doc["residuals"]["before"]), ("after (calibrated)", doc["residuals"]["after"])])
    if checks:
        rows = [(c[0], c[1], c[2], ("html", f'<span class="{"pass" if c[3] else "fail"}">'
                                            f'{"pass" if c[3] else "FAIL"}</span>')) for c in checks]
        verdict = "pass" if passed else "fail"
        summary += (f'<p class="verdict {verdict}">{"PASS" if passed else "FAIL"} against the accuracy spec</p>'
                    + html.table(["check", "value", "limit", "result"], rows))
    else:
        summary += '<p class="note">No accuracy spec given (use <code>--spec-position</code> / ' \
                   '<code>--spec-orientation</code> for a pass/fail verdict).</p>'
    summary += html.table(["", "value"], facts + _measured_region(run))
    if doc.get("excluded"):
        summary += f'<p class="fail">{len(doc["excluded"])} poses excluded (forward kinematics did not converge): ' \
                   f'{html.esc(", ".join(doc["excluded"][:20]))}</p>'
    return summary


def _measured_region(run: CalibrationRun) -> list:
    """The region the calibration measured (rows of the facts table): the box its poses span and the
    range of each operating condition its terms read; outside them ``compensate`` and the exported
    kinematics mark the terms extrapolated. Empty without the measurements."""
    if run.measurements is None:
        return []
    box = run.measured_box
    rows = [] if box is None else [("measured box (half-ranges about home)",
                                    f"±{formatting.length(box.translation)}, ±{formatting.angle(box.rotation)}")]
    ranges = ConditionRanges.spanned(run.model, run.measurements.conditions).ranges
    rows += [(f"measured {column}", f"{formatting.condition(low, CONDITION_COLUMNS[column])} .. "
                                    f"{formatting.condition(high, CONDITION_COLUMNS[column])}")
             for column, (low, high) in ranges.items()]
    return rows


def _provenance_section(run: CalibrationRun) -> str:
    """Where the numbers come from: hexcal version, date, command line and every input file with
    its SHA-256 (as recorded in ``result.json``), the units and the measurement sigmas."""
    doc, u = run.document, run.units
    prov = doc.get("provenance")
    sp, so = run.sigma
    rows = []
    if prov:
        rows += [("hexcal version of the fit", prov["hexcal"]), ("date of the fit (UTC)", prov["date"]),
                 ("command line", prov["command"])]
    rows += [("report drawn by hexcal", hexcal_version()),
             ("units of the files", f"length {u.length}, angle {u.angle}, Euler {u.euler}"),
             ("sigma position", formatting.length(sp)), ("sigma orientation", formatting.angle(so))]
    prior = doc.get("prior")
    if prior:
        rows.append(("prior (MAP fit)", f"{prior['source']}: Gaussian priors on {len(prior['parameters'])} parameters; "
                                        f"rank {prior['rank_data']} from the data, {prior['rank_with_prior']} with the "
                                        f"prior ({len(prior['determined_by_prior'])} directions set by the prior, not "
                                        "seen by the data)"))
    body = html.table(["", "value"], rows)
    if prov and prov["inputs"]:
        body += html.table(["input", "file", "SHA-256", "bytes"],
                           [(f["role"], f["path"], ("html", f'<span class="code">{html.esc(f["sha256"])}</span>'),
                             f["bytes"]) for f in prov["inputs"]], name_columns=(0, 1))
    else:
        body += '<p class="note">The input files were not recorded (a result.json of an older hexcal).</p>'
    return body


def _held_out_section(run: CalibrationRun) -> str | None:
    """Errors on poses the fit did not use: a held-out set (``held_out``) and K-fold
    cross-validation (``cross_validation``), or None when neither ran."""
    doc, u = run.document, run.units
    parts = []
    held = doc.get("held_out")
    if held:
        parts.append(f"<p>{held['n_poses']} held-out poses: {html.esc(held['source'])}.</p>"
                     + _errors_table(run, [("nominal", held["before"]), ("calibrated", held["after"])]))
    cv = doc.get("cross_validation")
    if cv:
        rows = [(f"fold {f['fold']} ({len(f['test_ids'])} test, {f['n_train']} fit)", f["errors"]) for f in cv["folds"]]
        parts.append(f"<p>{len(cv['folds'])}-fold cross-validation: each fold is fitted without its test poses, "
                     "then predicts them.</p>" + _errors_table(run, rows + [("pooled", cv["pooled"])]))
        m, sc = cv["mean"], cv["scatter"]
        if m.get("rms_position") is not None:
            parts.append(f"<p>Mean over folds of the RMS position error: "
                         f"{formatting.length(m['rms_position'] * u.length_scale)} "
                         f"(fold-to-fold scatter {formatting.length((sc['rms_position'] or 0) * u.length_scale)}).</p>")
    sel = doc.get("term_selection")
    if sel:
        ls = u.length_scale
        parts.append(f"<p>Term selection ({html.esc(sel['metric'])}, {sel['folds']}-fold cross-validation, seed "
                     f"{sel['seed']}): a candidate is kept when its mean paired gain over the choice so far exceeds "
                     f"the fold-to-fold scatter of its own held-out error. Selected: "
                     f"<b>{html.esc(sel['selected'])}</b>.</p>"
                     + html.table(["terms", "added parameters", "held-out RMS", "fold scatter", "gain", "verdict"],
                                  [(c["terms"], c["added_parameters"], formatting.length(c["held_out_rms"] * ls),
                                    formatting.length(c["fold_scatter"] * ls),
                                    formatting.length(c["gain"] * ls) if c["compared_with"] else "-",
                                    c.get("reason", c.get("verdict", ""))) for c in sel["candidates"]],
                                  name_columns=(0, 5)))
    return "".join(parts) or None


def _convergence_section(run: CalibrationRun, add) -> str:
    png = add("convergence", figures.convergence(run.document["history"], run.units))
    return html.figure(
        png, "RMSPE and RMSOE per iteration", "Root mean square position (RMSPE) and orientation (RMSOE) errors on "
        "the measured poses after each iteration, log scale (iteration 0 is the nominal model).", "convergence")


def _residuals_section(run: CalibrationRun, add) -> str:
    doc = run.document
    b, a = doc["residuals"]["before"], doc["residuals"]["after"]
    flagged = outliers(run)
    png = add("residuals", figures.residuals(b["per_pose"], a["per_pose"], flagged, run.units))
    robust = doc.get("loss", "linear") != "linear"
    tested = robust or any(r.get("orientation") is not None for r in a["per_pose"])
    if flagged:
        note = f"<p class=\"fail\">Outliers: {html.esc(', '.join(sorted(flagged)))}</p>"
    elif not tested:
        note = ('<p class="note">No outlier test: the per-pose chi-square test needs position and orientation '
                "residuals; use a robust <code>--loss</code> to screen point-target data.</p>")
    else:
        why = "the robust fit flagged none" if robust else "every pose passes the chi-square test at the robust " \
            "residual scale"
        note = f"<p class=\"note\">No outlier: {why}.</p>"
    return html.figure(
        png, "residuals per pose", "Position and orientation error of each measured pose with the nominal and the "
        f"calibrated model; a cross marks an outlier (normalised residual beyond the {100 * (1 - OUTLIER_LEVEL):.1f}% "
        "chi-square bound, at the robust residual scale).", "residuals") + note


def _parameter_group(name: str) -> str:
    """The block a parameter belongs to: ``world_base``, ``leg 3`` (offset, joints, gain),
    ``platform_tool``, ``targets`` or ``session S``."""
    head = name.split(".")[0]
    for prefix in ("leg", "platform", "base"):
        if head.startswith(prefix) and head[len(prefix):].isdigit():
            return f"leg {head[len(prefix):]}"
    if head == "target":
        return "targets"
    if head == "session":
        return f"session {name.split('.')[1]}"
    return head


def _parameters_section(run: CalibrationRun, add) -> str:
    params, u = run.document["parameters"], run.units
    kinds = np.array(["gain" if p["unit"].endswith("/reading") else "compliance" if p["unit"].endswith("/N") else
                      "expansion" if p["unit"] == "1/K" else ("angle" if p["unit"] == u.angle else "length")
                      for p in params])
    nan = lambda v: np.nan if v is None else v  # noqa: E731
    corr = np.array([nan(p["estimate"]) - nan(p["nominal"]) for p in params])
    std = np.array([nan(p["std"]) for p in params])
    png = add("parameters", figures.parameters([p["name"] for p in params], corr, std,
                                               [p["identifiable"] for p in params], kinds, u))
    scale = {"length": (u.length_scale, "length"), "angle": (u.angle_scale, "angle"), "gain": (None, None),
             "compliance": (None, None), "expansion": (None, None)}
    any_fixed = any(p["fixed"] for p in params)
    groups: dict[str, list] = {}
    for p, c, kind in zip(params, corr, kinds):
        si, quantity = scale[kind]
        if quantity is None:
            shown = [formatting.number(c), formatting.number(p["std"])]
        else:
            shown = [formatting.quantity(c * si if np.isfinite(c) else None, quantity),
                     formatting.quantity(None if p["std"] is None else p["std"] * si, quantity)]
        ident = "yes" if p["identifiable"] else "no (in the null space)"
        row = [p["name"], p["unit"], formatting.number(p["nominal"], 7), formatting.number(p["estimate"], 7),
               *shown, "fixed" if p["fixed"] else ident]
        groups.setdefault(_parameter_group(p["name"]), []).append(row)
    header = ["parameter", "unit", "nominal", "estimate", "correction", "1-sigma",
              "identifiable" + (" / fixed" if any_fixed else "")]
    return html.figure(
        png, "parameter corrections", "Identified correction of each parameter (estimate minus nominal) with its "
        "1-sigma error bar from the covariance in the gauge.", "parameters") \
        + "<details open><summary>Parameter table</summary>" \
        + "<p class=\"note\">Nominal and estimate in the model file's units, 7 significant digits; correction and " \
          "1-sigma in the unit that fits them. A parameter not identifiable lies in the null space of the " \
          "identification (see Identifiability): its estimate is the gauge's choice.</p>" \
        + html.grouped_table(header, list(groups.items())) + "</details>"


def _targets_section(run: CalibrationRun) -> str | None:
    """The calibrated point targets (and their offsets from CAD when aligned to it), or None."""
    doc, L = run.document, run.units.length
    if not doc.get("targets"):
        return None
    frame = doc.get("targets_frame", {})
    cad = frame.get("residuals") or {}
    rows = [(k, *(_fmt(v, digits=7) for v in p), *(_fmt(v) for v in cad.get(k, ()))) for k, p in doc["targets"].items()]
    head = ["target", f"x [{L}]", f"y [{L}]", f"z [{L}]"] + ([f"dx [{L}]", f"dy [{L}]", f"dz [{L}]"] if cad else [])
    note = frame.get("note", "")
    if cad:
        note += " dx, dy, dz: calibrated minus CAD position."
    return html.table(head, rows) + f'<p class="note">{html.esc(note)}</p>'


def _identifiability_section(run: CalibrationRun, add) -> str:
    doc = run.document
    sv = np.asarray(doc["singular_values"], float)
    png = add("singular_values", figures.singular_values(sv, int(doc["rank"])))
    lost = "".join(f"<li>{html.esc(item['description'])}</li>" for item in doc.get("unidentifiable", []))
    return html.figure(
        png, "singular value spectrum", "Singular values of the column-scaled identification Jacobian; the dashed "
        "line separates the identifiable combinations from the null space.", "singular_values") \
        + f"<p>Rank {doc['rank']} of {len(sv)} free parameters. Unidentifiable combinations:</p>" \
        + (f"<ol>{lost}</ol>" if lost else "<p class=\"note\">none</p>") + _prior_directions(doc)


def _prior_directions(doc) -> str:
    """What a prior fixed that the data cannot see (a MAP fit), apart from what the data identify."""
    prior = doc.get("prior")
    if not prior:
        return ""
    items = "".join(f"<li>{html.esc(item['description'])}</li>" for item in prior["determined_by_prior"])
    return (f"<p>With the prior ({html.esc(prior['source'])}), rank {prior['rank_with_prior']}; set by the prior, "
            "not seen by the data:</p>" + (f"<ol>{items}</ol>" if items else '<p class="note">none</p>'))


def _poses_section(run: CalibrationRun, add, box: Box, test: np.ndarray, plan, seed: int) -> str:
    """The paper's Figure 4: predicted accuracy against the number of poses (``test``: platform
    poses over which the error is predicted)."""
    doc, u = run.document, run.units
    T = run.measured_platform()
    sp, so = run.sigma
    first = max(1, -(-int(doc["rank"]) // 6))
    plan_curve = None
    if plan is not None:
        fk = forward_kinematics(run.model, np.asarray(plan, dtype=float))
        Tp = fk.platform[fk.converged]
        if len(Tp) >= first:
            plan_curve = accuracy_vs_poses(run.model, run.spec, Tp, sp, so, test, np.arange(first, len(Tp) + 1),
                                           measured=0, free=~run.fixed)
    if T is None or len(T) < 2:
        return ('<p class="note">This curve needs the full-pose measurements of the fit, and this one used point '
                'targets.</p>' if doc.get("measurement") == "points" else
                '<p class="note">Full-pose measurements were not available (pass <code>--measurements</code>), so '
                'this curve could not be computed.</p>')
    n_meas = len(T)
    extra = box.sample(run.model, max(0, FIGURE4_MAX - n_meas) or 1, seed=seed + 1)
    pool = np.concatenate([T, extra.platform(run.model)]) if n_meas < FIGURE4_MAX else T
    sizes = np.unique(np.linspace(first, len(pool), min(FIGURE4_SIZES, len(pool) - first + 1)).round().astype(int))
    sizes = np.union1d(sizes, [n_meas])
    n, rp, ro = accuracy_vs_poses(run.model, run.spec, pool, sp, so, test, sizes, measured=n_meas, free=~run.fixed,
                                  seed=seed)
    png = add("accuracy_vs_poses", figures.accuracy_vs_poses(n, rp, ro, n_meas, u, plan_curve))
    return html.figure(png, "accuracy against number of poses", "Predicted RMS error over the workspace of a "
                       f"calibration on n poses, for the fit's sigmas ({_fmt(doc['sigma']['position'])} {u.length}, "
                       f"{_fmt(doc['sigma']['orientation'])} {u.angle}): mean over random subsets of the measured poses, "
                       "then the measured poses plus random workspace poses"
                       + (", and the first n poses of the measurement plan." if plan_curve is not None else "."),
                       "accuracy_vs_poses")


def accuracy_slices(run: CalibrationRun, box: Box, points: int = SLICE_POINTS):
    """The numbers of the accuracy slices: the x-y plane through home at the home orientation
    (``(dx, dy, sigma_position, sigma_orientation)``, sigmas ``(points, points)``) and the line
    along each box coordinate through home (``(t, sigma_position, sigma_orientation)``, ``t`` in
    [-1, 1] of the half-width, sigmas ``(6, points)``); SI."""
    t = np.linspace(-1.0, 1.0, points)
    d = t * box.translation
    gx, gy = np.meshgrid(d, d)
    plane = np.zeros((points * points, 6))
    plane[:, 0], plane[:, 1] = gx.ravel(), gy.ravel()
    lines = np.zeros((6, points, 6))
    for k in range(6):
        lines[k, :, k] = t * box.half_widths[k]
    offsets = np.concatenate([plane, lines.reshape(-1, 6)])
    amap = accuracy_map(run.model, run.spec, run.covariance, Box.poses(run.model, offsets))
    n = points * points
    sp, so = amap.sigma_position, amap.sigma_orientation
    return ((d, d, sp[:n].reshape(points, points), so[:n].reshape(points, points)),
            (t, sp[n:].reshape(6, points), so[n:].reshape(6, points)))


def _map_section(run: CalibrationRun, add, box: Box, amap: AccuracyMap) -> str:
    u = run.units
    plane, profiles = accuracy_slices(run, box)
    png = add("accuracy_map", figures.accuracy_slices(
        plane, profiles, box.half_widths,
        f"Predicted 1-sigma uncertainty of the calibrated model (box {box.describe(u)})"))
    stats_rows = [
        ("position", np.sqrt(np.mean(amap.sigma_position ** 2)), float(amap.p95_position.max())),
        ("orientation", np.sqrt(np.mean(amap.sigma_orientation ** 2)), float(amap.p95_orientation.max())),
    ]
    stats_rows = [(name, formatting.quantity(rms, kind), formatting.quantity(worst, kind))
                  for (name, rms, worst), kind in zip(stats_rows, ("length", "angle"))]
    return html.figure(
        png, "predicted accuracy slices", "1-sigma uncertainty (square root of the trace of the propagated "
        "covariance J Cov J^T) on the x-y plane through home at the home orientation (top; + marks home) and "
        "along each of the six box axes through home (bottom), in the box spanned by the measured poses.",
        "accuracy_map") \
        + f"<p>Over {len(amap.tool)} quasi-random poses of the whole box:</p>" \
        + html.table(["error", "RMS of 1-sigma", "worst 95%"], stats_rows)


def _drawing_section(run: CalibrationRun, add) -> str:
    k = _exaggeration(run)
    meas = run.measurements.poses[:, :3, 3] if run.measurements is not None else None
    png = add("hexapod", figures.hexapod_drawing(run.nominal, run.model, meas, k, run.units))
    return html.figure(
        png, "3-D drawing of the hexapod", f"Joints of the calibrated model displaced from the nominal ones {k:g} "
        "times, both drawn with the nominal frames at home; dots are the measured tool positions.", "hexapod")


def build_report(run: CalibrationRun, spec: AccuracySpec | None = None, *, plan=None, seed: int = 0,
                 map_poses: int = MAP_POSES) -> Report:
    """Compute and draw the report of ``run`` (nothing is written).

    The accuracy map and the accuracy-against-poses figure use the box spanned by the measured
    poses (:meth:`CalibrationRun.workspace_box`). ``plan`` is an optional measurement plan: leg
    readings ``(K, 6)`` in planned order (as written by ``hexcal plan``); its curve joins the
    accuracy-against-poses figure.
    """
    figs = {}

    def add(name, fig):
        figs[name] = figures.render(fig)
        return figs[name][0]

    box = run.workspace_box()
    ws = box.sample(run.model, map_poses, seed=seed)
    amap = accuracy_map(run.model, run.spec, run.covariance, ws.platform(run.model))
    checks = verdicts(run, spec, amap)
    passed = all(c[3] for c in checks) if checks else None
    facts = _facts(run.document)
    sections = [
        ("summary", "Summary", _summary_section(run, checks, passed, facts)),
        ("provenance", "Provenance", _provenance_section(run)),
        ("held-out", "Held-out accuracy", _held_out_section(run)),
        ("convergence", "Convergence", _convergence_section(run, add)),
        ("residuals", "Residuals per pose", _residuals_section(run, add)),
        ("parameters", "Parameters", _parameters_section(run, add)),
        ("terms", "Model terms", _terms_section(run, add)),
        ("targets", "Point targets", _targets_section(run)),
        ("identifiability", "Identifiability", _identifiability_section(run, add)),
        ("poses", "Accuracy against number of poses",
         _poses_section(run, add, box, ws.platform(run.model)[:FIGURE4_TEST], plan, seed)),
        ("map", "Predicted accuracy map", _map_section(run, add, box, amap)),
        ("drawing", "Nominal against calibrated hexapod", _drawing_section(run, add)),
    ]
    sections = [sec for sec in sections if sec[2] is not None]
    doc, u = run.document, run.units
    title = f"Calibration report: {run.model.name}"
    subtitle = f"{doc['n_poses']} poses, rank {doc['rank']}, units {u.length} / {u.angle} (Euler {u.euler})"
    return Report(html.page(title, subtitle, sections), figs, checks, passed, facts)


def _terms_section(run: CalibrationRun, add) -> str | None:
    """One figure per model term: each leg's fitted correction (each axis of the pose correction's
    offset of {D}) against the term's variable (:meth:`hexcal.terms.Term.report_curve`) with the
    95% band (:func:`term_band`); None without terms."""
    terms = run.model.terms
    if not terms:
        return None
    lengths, context = None, TermContext(run.model)
    if run.measurements is not None:
        conditions = run.measurements.conditions
        if run.model.pose_dependent:
            fk = forward_kinematics(run.model, run.measurements.readings, conditions=conditions)
            ok = fk.converged
            context = TermContext(run.model, take_conditions(conditions, ok), fk.platform[ok])
            lengths = joint_lengths(run.model, fk.platform[ok])
        else:
            context = TermContext(run.model, conditions)
            lengths = run.model.actual_lengths(run.measurements.readings, conditions)
    out = []
    for term in terms:
        curve = term.report_curve(lengths, context)
        sl = run.spec.slices()[term.name]
        delta, sigma = term_band(term, curve, run.covariance[sl, sl])
        name = term_figure(term.name, len(terms))
        png = add(name, figures.term_curves(curve.x.T, delta, sigma, curve.measured, run.units, curve))
        out.append(html.figure(png, term.title, curve.caption(run.units), name))
    return "".join(out)


def term_band(term, curve, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fitted correction ``(6, M)`` along a term's curve and its standard deviation ``(6, M)``,
    from the covariance of the term's coefficients (its block, ``(6k, 6k)``, row-major like the
    coefficients ``(6, k)``: a leg's, or an axis's, ``k`` coefficients together); SI."""
    delta = np.einsum("mik,ik->im", curve.basis, term.coefficients)
    k = term.coefficients.shape[1]
    cov = covariance.reshape(6, k, 6, k)
    blocks = np.stack([cov[i, :, i, :] for i in range(6)])  # each leg's (axis's) own (k, k) block
    var = np.einsum("mik,ikl,mil->im", curve.basis, blocks, curve.basis)
    return delta, np.sqrt(np.maximum(var, 0.0))


def write_report(report: Report, folder) -> Path:
    """Write ``figures/NAME.png|svg`` and ``report.html`` into ``folder`` (each atomically), and
    remove the figures of an earlier report that this one does not have; returns the path of
    ``report.html``."""
    folder = Path(folder)
    remove_figures(folder, keep=report.figures)
    for name, (png, svg) in report.figures.items():
        write_bytes(folder / "figures" / f"{name}.png", png)
        write_bytes(folder / "figures" / f"{name}.svg", svg)
    write_text(folder / "report.html", report.html)
    return folder / "report.html"
