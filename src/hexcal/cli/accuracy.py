"""``hexcal accuracy`` (tolerance analysis at the design stage) and ``hexcal accuracy-map`` (the
predicted uncertainty of a calibrated model over the workspace)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import HexcalError
from . import display
from .common import (
    STROKE_BOX,
    box_options,
    workspace_box,
    check_output_file,
    console,
    err_console,
    force_option,
    interrupt_between_chunks,
    json_option,
    load_model,
    model_argument,
    out_option,
    prepare_output_dir,
    print_json,
    quiet_option,
    seed_option,
)

OUTPUTS = ["accuracy.csv", "sensitivity.csv", "accuracy.json", "accuracy.png", "accuracy.svg", "sensitivity.png",
           "sensitivity.svg"]


SPANNED_BOX = "the box spanned by the measured poses when measurements.csv is beside result.json, else " + STROKE_BOX


def _box_options(default: str = STROKE_BOX):
    def decorate(f):
        return seed_option("Seed of the Sobol sequences.")(box_options(default)(f))

    return decorate


def _progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("machines"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=err_console, transient=False)


def _summary_tables(results) -> list:
    """Position and orientation error over the workspace, one table each (one unit per column).

    The worst pose's 95% error is not a maximum: Monte Carlo's largest single error stands beside
    it (none for the linearised method)."""
    columns = [("method", "text"), ("RMS", None), ("95th percentile", None), ("worst pose's 95%", None),
               ("largest sampled", None), ("worst pose: edge [1]", "number")]
    tables = []
    for kind, attr in (("length", "position"), ("angle", "orientation")):
        rows = [[r.method, getattr(r, attr).rms, getattr(r, attr).p95, getattr(r, attr).worst_p95,
                 getattr(r, attr).sampled_max, getattr(r, attr).worst_edge] for r in results]
        tables.append(display.table(f"{attr.capitalize()} error over the workspace",
                                    [(h, kind if k is None else k) for h, k in columns], rows))
    return tables


def _sensitivity_tables(sens, tol, units, top) -> list:
    """The ``top`` largest contributions to the mean squared position error, and to the mean
    squared orientation error: two rankings, each with both shares."""
    tables = []
    for kind, order in (("position", sens.position_order), ("orientation", sens.orientation_order)):
        rows = [[str(rank), sens.names[k],
                 display.quantity(tol.sigma[k], tol.spec.units[k]) if tol.spec.units[k] != "gain"
                 else f"{display.number(tol.sigma[k] / units.length_scale)} {units.length}/reading",
                 100 * sens.position_share[k], 100 * sens.orientation_share[k]]
                for rank, k in enumerate(order[:top], 1)]
        columns = [("rank", "text"), ("parameter", "text"), ("tolerance (1 sigma)", "text"),
                   ("position share [%]", "number"), ("orientation share [%]", "number")]
        tables.append(display.table(f"Sensitivity by {kind}: the {top} largest shares of the mean squared {kind} "
                                    f"error ({SHARES_FROM})", columns, rows))
    return tables


SHARES_FROM = "shares from the linearised method, whatever --method"


def _ranks(order) -> list:
    """1-based rank of every parameter from an order (indices by decreasing share)."""
    rank = [0] * len(order)
    for r, k in enumerate(order, 1):
        rank[int(k)] = r
    return rank


def _pose_columns(model, workspace, units):
    """Tool pose columns ``x y z rx ry rz`` (model units) of the workspace poses."""
    tool = model.world_base @ workspace.platform(model) @ model.platform_tool
    v = units.pose_from_si(tool)
    return [list(v[:, k]) for k in range(6)]


def _write_outputs(out, model, units, tol, ws, results, sens, document) -> None:
    """Render and write accuracy.csv, sensitivity.csv, accuracy.json and the figures in ``out``
    (everything is computed: each file is written atomically)."""
    from ..io.atomic import write_bytes, write_text
    from ..io.tables import write_table
    from ..report import figures

    spec = tol.spec
    ls, a = units.length_scale, units.angle_scale
    header, cols = ["pose", "x", "y", "z", "rx", "ry", "rz", "edge"], [list(range(1, len(ws) + 1))]
    cols += _pose_columns(model, ws, units) + [list(ws.edge_fraction())]
    for r in results:
        tag = "linear" if r.method == "linear" else "mc"
        header += [f"{tag}_position_rms", f"{tag}_position_p95", f"{tag}_orientation_rms", f"{tag}_orientation_p95"]
        cols += [list(r.errors.position_rms / ls), list(r.errors.position_p95 / ls),
                 list(r.errors.orientation_rms / a), list(r.errors.orientation_p95 / a)]
    comments = [f"hexcal accuracy: per-pose tool error over the tolerance distribution, {units.length} and "
                f"{units.angle}; pose = tool pose in {{W}} ({units.euler}); edge = 0 at home, 1 at the box edge"]
    rows = list(sens.position_order)
    pos_rank, ori_rank = _ranks(sens.position_order), _ranks(sens.orientation_order)
    sens_cols = [[sens.names[k] for k in rows], [tol.sigma[k] / (a if spec.units[k] == "angle" else ls) for k in rows],
                 [bool(tol.uniform[k]) for k in rows], [float(sens.position_share[k]) for k in rows],
                 [float(sens.orientation_share[k]) for k in rows], [pos_rank[k] for k in rows],
                 [ori_rank[k] for k in rows], [float(sens.position_gain[k]) for k in rows],
                 [float(sens.orientation_gain[k]) for k in rows]]
    err_png, err_svg = figures.render(figures.error_distribution(results, units))
    sens_png, sens_svg = figures.render(figures.sensitivity_bars(sens))
    write_table(out / "accuracy.csv", header, cols, comments)
    write_table(out / "sensitivity.csv", ["parameter", "sigma", "uniform", "position_share", "orientation_share",
                                          "position_rank", "orientation_rank", "position_per_unit_si",
                                          "orientation_per_unit_si"], sens_cols,
                ["hexcal accuracy: parameters by decreasing share of the mean squared position error "
                 "(orientation_rank: the order by share of the mean squared orientation error); shares from the "
                 "linearised method, whatever --method; sigma in model units; *_per_unit_si = RMS error per unit "
                 "parameter error (SI)"])
    write_text(out / "accuracy.json", json.dumps(document, indent=1) + "\n")
    for name, data in (("accuracy.png", err_png), ("accuracy.svg", err_svg), ("sensitivity.png", sens_png),
                       ("sensitivity.svg", sens_svg)):
        write_bytes(out / name, data)
    console.print(f"wrote {', '.join(OUTPUTS)} in {out}/")


@click.command("accuracy")
@model_argument
@click.option("--tolerances", "tolerances_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Tolerance file (TOML, see docs/accuracy.md).")
@click.option("--method", type=click.Choice(["linear", "monte-carlo", "both"]), default="linear", show_default=True,
              help="Linearised covariance propagation, Sobol quasi-Monte Carlo through the full kinematics, or both.")
@click.option("--samples", type=click.IntRange(2, 10**7), default=4096, show_default=True,
              help="Monte Carlo machines (powers of two balance the Sobol sequence best).")
@click.option("--poses", type=click.IntRange(1, 10**7), default=None,
              help="Workspace poses [default: 10000 linear, 100 with Monte Carlo].")
@_box_options()
@click.option("--top", type=click.IntRange(1, 1000), default=10, show_default=True, help="Rows of the sensitivity table.")
@out_option("Folder for accuracy.csv, sensitivity.csv, accuracy.json and figures (written at the end).",
            folder=True, required=False)
@force_option
@quiet_option
@json_option
def accuracy_command(model_path, tolerances_path, method, samples, poses, seed, translation, rotation, top, out, force,
                     as_json):
    """Pose error of machines built to the tolerances of TOL.toml, over the workspace of MODEL.toml.

    Reports RMS, 95th percentile and the worst pose's 95% position and orientation errors (with
    Monte Carlo also the largest error sampled), where the worst pose lies, and which tolerances
    matter most for position and for orientation (first-order shares, whatever --method). The
    workspace is a Sobol sample of the box --translation / --rotation around home (default: the
    stroke box).
    """
    from .. import accuracy
    from ..io.tolerance_file import read_tolerances
    from ..parameters import ParameterSpec
    from ..workspace import Box

    mf = load_model(model_path)
    model, units = mf.model, mf.units
    if model.terms:
        raise HexcalError(f"{model_path}: [terms].{model.terms[0].name}: the tolerance analysis covers the geometric model "
                          "(joints, offsets, frames, gains); analyse the design without its [terms] table")
    spec = ParameterSpec.for_model(model)
    tol = read_tolerances(tolerances_path, spec, units)
    if out is not None:
        prepare_output_dir(out, OUTPUTS, force)
    n = poses if poses is not None else (10000 if method == "linear" else 100)
    ws = workspace_box(lambda: Box.default(model), units, translation, rotation).sample(model, n, seed=seed)
    console.print(f"workspace: {len(ws)} poses in +/-{display.length(ws.box.translation)}, "
                  f"+/-{display.angle(ws.box.rotation)} around home")
    results = _propagate(model, tol, ws, method, samples, seed)
    sens = results[0].sensitivity or accuracy.sensitivity(model, tol, ws)
    groups = sens.group_shares(spec)
    _print_results(results, sens, groups, tol, ws, units, top)
    document = _accuracy_document(model, tolerances_path, units, ws, seed, results, sens, groups)
    if as_json:
        print_json(document)
    if out is not None:
        _write_outputs(out, model, units, tol, ws, results, sens, document)


def _propagate(model, tol, ws, method: str, samples: int, seed: int) -> list:
    """The :class:`~hexcal.accuracy.AccuracyResult` of each method asked for (linearised first),
    Monte Carlo with a progress bar and Ctrl-C between chunks."""
    from .. import accuracy

    results = []
    if method in ("linear", "both"):
        with console.status("linearised propagation..."):
            results.append(accuracy.linearised(model, tol, ws))
    if method in ("monte-carlo", "both"):
        console.print(f"Monte Carlo: {samples} machines x {len(ws)} poses through the full kinematics")
        with interrupt_between_chunks() as checkpoint, _progress() as bar:
            task = bar.add_task("Monte Carlo", total=samples)

            def progress(done, total):
                checkpoint()
                bar.update(task, completed=done)

            results.append(accuracy.monte_carlo(model, tol, ws, samples, seed=seed, progress=progress))
        if results[-1].n_failed:
            err_console.print(f"warning: forward kinematics failed for {results[-1].n_failed} of "
                              f"{samples * len(ws)} (machine, pose) pairs; they are left out of the figures")
    return results


def _print_results(results, sens, groups, tol, ws, units, top: int) -> None:
    """The error tables, where the worst pose lies, the sensitivity rankings and the group shares."""
    for t in _summary_tables(results):
        display.show(t)
    worst = results[0].position.worst
    off = ws.offsets[worst]
    console.print(f"worst pose ({results[0].method}): translation {', '.join(display.length(v) for v in off[:3])}, "
                  f"rotation {', '.join(display.angle(v) for v in off[3:])} "
                  f"from home ({results[0].position.worst_edge:.2f} of the way to the box edge)")
    for t in _sensitivity_tables(sens, tol, units, top):
        display.show(t)
    console.print("by group (position / orientation share, linearised): " + ", ".join(
        f"{g} {100 * p:.1f}% / {100 * o:.1f}%" for g, (p, o) in groups.items()))


def _accuracy_document(model, tolerances_path, units, ws, seed: int, results, sens, groups) -> dict:
    """accuracy.json (and ``--json``): the workspace, each method's figures and the sensitivity, model units."""
    ls, a = units.length_scale, units.angle_scale
    return {
        "model": model.name, "tolerances": str(tolerances_path), "units": units.to_dict(),
        "workspace": {"poses": len(ws), "translation": ws.box.translation / ls, "rotation": ws.box.rotation / a,
                      "seed": seed},
        "results": [{
            "method": r.method, "samples": r.n_samples, "failed": r.n_failed,
            **{kind: {"rms": s.rms / sc, "p95": s.p95 / sc, "worst_pose_p95": s.worst_p95 / sc,
                      "sampled_max": None if s.sampled_max is None else s.sampled_max / sc, "worst_pose": s.worst + 1,
                      "worst_offset": list(ws.offsets[s.worst, :3] / ls) + list(ws.offsets[s.worst, 3:] / a),
                      "worst_edge": s.worst_edge}
               for kind, s, sc in (("position", r.position, ls), ("orientation", r.orientation, a))},
        } for r in results],
        "sensitivity": {
            "method": sens.method,
            "note": "first-order shares of the mean squared error, from the linearised method whatever --method",
            "by_position": [sens.names[k] for k in sens.position_order],
            "by_orientation": [sens.names[k] for k in sens.orientation_order],
            "parameters": {sens.names[k]: {"position_share": float(sens.position_share[k]),
                                           "orientation_share": float(sens.orientation_share[k])}
                           for k in sens.position_order},
            "groups": {g: {"position": p, "orientation": o} for g, (p, o) in groups.items()},
        },
    }


@click.command("accuracy-map")
@click.argument("calibration", metavar="CALIBRATED_DIR_OR_RESULT", type=click.Path(path_type=Path))
@out_option("CSV to write.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also draw the map (PNG, or SVG by extension).")
@click.option("--poses", type=click.IntRange(1, 10**7), default=2000, show_default=True,
              help="Random (Sobol) workspace poses.")
@click.option("--grid", type=click.IntRange(1, 200), default=None,
              help="Instead, a regular grid of this many points per translation axis (orientation at home, plus "
                   "+/- --rotation tilts when given).")
@_box_options(SPANNED_BOX)
@force_option
@quiet_option
@json_option
def accuracy_map_command(calibration, out, plot, poses, grid, seed, translation, rotation, force, as_json):
    """Predicted pose uncertainty (1 sigma per axis and 95%) of a calibrated model over the workspace.

    CALIBRATED_DIR_OR_RESULT is the output folder of `hexcal calibrate` (or its result.json): the
    calibrated model and the parameter covariance are propagated to the tool pose. The default box
    is the one spanned by the measured poses when measurements.csv is beside result.json, else the
    stroke box.
    """
    import numpy as np

    from ..io.atomic import write_bytes
    from ..prediction import accuracy_map
    from ..io.tables import write_table
    from ..report import CalibrationRun, figures, resolve_result

    output = out
    if plot is not None and plot.suffix.lower() not in (".png", ".svg"):
        raise click.BadParameter("expected a .png or .svg file name", param_hint="--plot")
    run = CalibrationRun.from_folder(calibration)
    model, units = run.model, run.units
    result_json, model_path = resolve_result(calibration)
    inputs = [result_json, model_path] + [p for p in [result_json.parent / "measurements.csv"] if p.is_file()]
    for path in [output] + ([plot] if plot is not None else []):
        check_output_file(path, inputs, force)
    box = workspace_box(run.workspace_box, units, translation, rotation)
    ws = box.grid(model, grid, tilts=rotation is not None) if grid is not None else box.sample(model, poses, seed=seed)
    amap = accuracy_map(model, run.spec, run.covariance, ws.platform(model))
    measured = _measured_box(model_path, run)
    outside = np.zeros((len(ws), 2)) if measured is None else measured.excess(model, ws.platform(model))
    extrapolated = np.any(outside > 0, axis=1)
    if not np.all(np.isfinite(amap.sigma_position)) or not np.all(np.isfinite(amap.sigma_orientation)):
        raise HexcalError(f"{result_json}: the covariance gives non-finite uncertainties")
    header, cols = _map_columns(amap, outside, extrapolated, units)
    comments = [f"hexcal accuracy-map of {model.name}: predicted tool pose uncertainty, {units.length} and "
                f"{units.angle}; pose = tool pose in {{W}} ({units.euler}); sigma_* along the world axes; "
                "sigma_position = sqrt(trace) (RMS of the error magnitude); p95_* = 95% bound of the magnitude; "
                "status: extrapolated outside the box spanned by the measured poses"]
    ext_line = None if measured is None else _extrapolation_line(amap, measured, outside, extrapolated)
    if ext_line is not None:
        comments.append(ext_line)
    fig = None
    if plot is not None:
        png, svg = figures.render(figures.accuracy_map(
            amap.tool[:, :3, 3], amap.sigma_position, amap.sigma_orientation, units,
            f"Predicted uncertainty of {model.name} ({len(ws)} poses)"))
        fig = svg if plot.suffix.lower() == ".svg" else png
    write_table(output, header, cols, comments)
    if fig is not None:
        write_bytes(plot, fig)
    summary = _map_summary(amap)
    for name, kind in (("position", "length"), ("orientation", "angle")):
        v = summary[name]
        display.show(display.table(f"Predicted {name} uncertainty over {len(ws)} poses",
                                   [("RMS of 1 sigma", kind), ("median 95%", kind), ("worst 95%", kind)],
                                   [[v["rms_sigma"], v["median_p95"], v["worst_p95"]]]))
    if ext_line is not None:
        console.print(ext_line, markup=False, soft_wrap=True)
    console.print(f"wrote {output}" + (f" and {plot}" if plot is not None else ""))
    if as_json:
        print_json({"poses": len(ws), "units": "SI (m, rad)", **summary, "output": str(output),
                    "plot": None if plot is None else str(plot),
                    "extrapolated": None if measured is None else int(extrapolated.sum())})


def _map_columns(amap, outside, extrapolated, units) -> tuple[list, list]:
    """The accuracy map's CSV header and columns: the tool pose, the 1-sigma uncertainties and 95%
    bounds (model units) and each pose's status (``ok``, or how far outside the measured box)."""
    ls, a = units.length_scale, units.angle_scale
    v = units.pose_from_si(amap.tool)
    header = ["pose", "x", "y", "z", "rx", "ry", "rz", "sigma_x", "sigma_y", "sigma_z", "sigma_position",
              "p95_position", "sigma_rx", "sigma_ry", "sigma_rz", "sigma_orientation", "p95_orientation", "status"]
    cols = [list(range(1, len(v) + 1))] + [list(v[:, k]) for k in range(6)]
    cols += [list(amap.sigma_xyz[:, k] / ls) for k in range(3)] + [list(amap.sigma_position / ls), list(amap.p95_position / ls)]
    cols += [list(amap.sigma_rxyz[:, k] / a) for k in range(3)]
    cols += [list(amap.sigma_orientation / a), list(amap.p95_orientation / a)]
    cols += [[f"extrapolated: {display.length(d)}, {display.angle(r)} outside the measured box" if e else "ok"
              for (d, r), e in zip(outside, extrapolated)]]
    return header, cols


def _extrapolation_line(amap, measured, outside, extrapolated) -> str:
    """How many poses lie outside the ``measured`` box, how far, and the predicted position
    uncertainty there and inside."""
    import numpy as np

    line = (f"extrapolated: {int(extrapolated.sum())} of {len(outside)} poses outside the measured box "
            f"(+/-{display.length(measured.translation)}, +/-{display.angle(measured.rotation)})")
    if not extrapolated.any():
        return line
    line += (f", by up to {display.length(outside[:, 0].max())} and {display.angle(outside[:, 1].max())}; predicted "
             f"position uncertainty (1 sigma) {display.length(np.sqrt(np.mean(amap.sigma_position[extrapolated] ** 2)))} "
             "RMS there")
    if (~extrapolated).any():
        line += f", {display.length(np.sqrt(np.mean(amap.sigma_position[~extrapolated] ** 2)))} inside"
    return line


def _map_summary(amap) -> dict:
    """Per quantity (position, orientation): the RMS of the 1-sigma uncertainty, the median and the
    worst 95% bound, SI."""
    import numpy as np

    return {name: {"rms_sigma": float(np.sqrt(np.mean(s ** 2))), "median_p95": float(np.median(p)),
                   "worst_p95": float(p.max())}
            for name, s, p in (("position", amap.sigma_position, amap.p95_position),
                               ("orientation", amap.sigma_orientation, amap.p95_orientation))}


def _measured_box(model_path: Path, run):
    """The box spanned by the measured poses: the calibration record's, else the one the
    measurements beside result.json span, else None (extrapolation is then not marked)."""
    from ..io.model_file import read_model
    from ..io.results import read_calibration

    record = read_calibration(read_model(model_path), model_path)
    if record is not None and record.measured_box is not None:
        return record.measured_box
    return run.workspace_box() if run.measurements is not None else None


COMMANDS = [accuracy_command, accuracy_map_command]
