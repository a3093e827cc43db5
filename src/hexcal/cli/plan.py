"""``hexcal plan``: choose the measurement poses that give the best calibration, safely reachable."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import HexcalError, InputFileError, ModelError
from . import display
from .common import (
    box_options,
    workspace_box,
    DEFAULT_SIGMA_ORIENTATION,
    DEFAULT_SIGMA_POSITION,
    check_output_file,
    console,
    data_units,
    force_option,
    json_option,
    load_model,
    model_argument,
    out_option,
    print_json,
    quiet_option,
    seed_option,
    unit_options,
)

if TYPE_CHECKING:
    from ..planning import Plan

CRITERIA = ("accuracy", "D", "A", "E")  # hexcal.planning.CRITERIA, here so that the help loads without it
STROKE_MARGIN = 2.0  # % of each leg's stroke kept from both stroke limits by default
JOINT_ANGLE_MARGIN = 2.0  # % of the joint-angle limit kept below it by default


def _with_margins(model, limits, stroke_pct: float, angle_pct: float):
    """``limits`` with the margins of ``--stroke-margin`` (% of each leg's stroke ``leg_max -
    leg_min``; none when a leg has only one limit) and ``--joint-angle-margin`` (% of the smaller
    joint-angle limit set)."""
    import dataclasses

    import numpy as np

    stroke = 0.0
    if model.leg_min is not None and model.leg_max is not None:
        stroke = stroke_pct / 100 * (model.leg_max - model.leg_min)
    angles = [a for a in (limits.base_joint_angle, limits.platform_joint_angle) if a is not None]
    angle = angle_pct / 100 * min(angles) if angles else 0.0
    return dataclasses.replace(limits, stroke_margin=np.asarray(stroke), joint_angle_margin=float(angle))


def _existing_poses(model, path: Path, units):
    """Platform poses ``T_A^B`` of already measured leg readings (nominal forward kinematics)."""
    import numpy as np

    from ..io.measurement_file import read_legs
    from ..kinematics import forward_kinematics

    q, ids = read_legs(path, units, model.readings)
    fk = forward_kinematics(model, q)
    if not fk.all_converged:
        bad = [ids[i] for i in np.flatnonzero(~fk.converged)]
        raise HexcalError(f"{path}: forward kinematics of the nominal model did not converge for pose ids "
                          f"{', '.join(bad[:10])}")
    return fk.platform


def _write_plan(path: Path, plan: Plan, units, readings: str, comments: list[str]) -> list[str]:
    from ..io.tables import LEG_COLUMNS, POSE_COLUMNS, write_table

    width = len(str(len(plan.poses)))
    ids = [f"P{i + 1:0{width}d}" for i in range(len(plan.poses))]
    v = units.pose_from_si(plan.tool_poses)
    q = plan.readings / (units.length_scale if readings == "length" else 1.0)
    columns = [ids] + [v[:, k] for k in range(6)] + [q[:, k] for k in range(6)]
    write_table(path, ("id",) + POSE_COLUMNS + LEG_COLUMNS, columns, comments)
    return ids


def _plot(path: Path, plan: Plan, units, n_existing: int) -> None:
    """Predicted RMS accuracy against the number of poses, planned vs random feasible (PNG)."""
    import matplotlib
    import numpy as np

    from ..io.atomic import write_bytes
    from ..planning import orientation_floor

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = plan.curve
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, col, scale, label in ((axes[0], 1, units.length_scale, f"RMS position error [{units.length}]"),
                                  (axes[1], 2, units.angle_scale, f"RMS orientation error [{units.angle}]")):
        ax.plot(c[:, 0], c[:, col] / scale, "o-", ms=3, label=f"planned ({plan.criterion})")
        ax.plot(c[:, 0], c[:, col + 2] / scale, "s--", ms=3, label="random feasible (median of 5)")
        if col == 2:
            k = c[np.isfinite(c[:, 2]), 0]
            floor = orientation_floor(k + n_existing, plan.info.sigma_orientation)
            ax.plot(k, floor / scale, ":", color="0.4", label="floor of any pose set, σ·√(3/n)")
        ax.set_yscale("log")
        ax.set_xlabel("planned poses" + (f" (after {n_existing} measured)" if n_existing else ""))
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("Predicted held-out accuracy over the workspace")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def _print(plan: Plan, units, n_existing: int) -> None:
    pool = plan.pool
    console.print(
        f"workspace box: +/-{display.length(pool.box.translation)}, +/-{display.angle(pool.box.rotation)} around home; "
        f"{pool.feasibility.summary()}; {len(pool)} used as candidates"
    )
    title = (f"Planned {len(plan.poses)} poses" + (f" + {n_existing} measured" if n_existing else "")
             + f" (criterion {plan.criterion}, {plan.exchanges} exchange steps)")
    p, r = plan.indices, plan.random_indices
    rows = [(f"{name} [1]", "number", [getattr(p, key), getattr(r, key), better])
            for name, key, better in (("O1", "o1", "larger"), ("det(F)^(1/r)", "d", "larger"),
                                      ("condition", "condition", "smaller"), ("E (min sing. value)", "e", "larger"),
                                      ("O4 (noise ampl.)", "o4", "larger"), ("A (mean variance)", "a", "smaller"))]
    display.show(display.quantity_table(title, ["planned", "random (median of 5)", "better"], rows))
    a, b = plan.accuracy, plan.random_accuracy
    rows = [(name, kind, [getattr(a, key), getattr(b, key), "smaller"])
            for name, key, kind in (("RMS position", "rms_position", "length"), ("max position", "max_position", "length"),
                                    ("RMS orientation", "rms_orientation", "angle"),
                                    ("max orientation", "max_orientation", "angle"))]
    display.show(display.quantity_table("Predicted errors", ["planned", "random (median of 5)", "better"], rows))
    console.print("indices of the scaled identification Jacobian (see docs/planning.md); errors: predicted held-out "
                  "errors over the workspace (smaller is better)")
    floor = display.angle(plan.orientation_floor)
    console.print(f"orientation floor for {len(plan.poses) + n_existing} poses: {floor} RMS, whatever the poses "
                  "(the rotation of {D} on the platform is seen only by orientation readings; only more poses lower it)")


@click.command("plan")
@model_argument
@click.option("--poses", "n_poses", required=True, type=click.IntRange(1, 100_000), help="Number of poses to plan.")
@out_option("Plan file (CSV); the plot is written next to it with the suffix .png.")
@box_options()
@click.option("--criterion", type=click.Choice(CRITERIA), default="accuracy", show_default=True,
              help="accuracy: predicted workspace accuracy (I-optimal); D, A, E: optimal design criteria.")
@click.option("--candidates", type=click.IntRange(1, 1_000_000), default=5000, show_default=True,
              help="Feasible candidate poses to choose from.")
@seed_option("Seed of the Sobol sample and the random baseline.")
@click.option("--existing", "existing_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Poses already measured (a measurement or leg file, columns l1..l6): plan poses to add to them.")
@click.option("--stroke-margin", type=click.FloatRange(0, 50, max_open=True), default=STROKE_MARGIN,
              show_default=True, help="Distance kept from both stroke limits, % of each leg's stroke, so that planned "
                                      "poses stay reachable by the calibrated model.")
@click.option("--joint-angle-margin", type=click.FloatRange(0, 100, max_open=True), default=JOINT_ANGLE_MARGIN,
              show_default=True, help="Angle kept below the joint-angle limits of [limits], % of the smaller one.")
@click.option("--sigma-position", type=float, default=None,
              help="Std. dev. of measured positions, model length units [default: 10 um].")
@click.option("--sigma-orientation", type=float, default=None,
              help="Std. dev. of measured orientations, model angle units [default: 0.01 deg].")
@force_option
@unit_options
@quiet_option
@json_option
def plan_command(model_path, n_poses, out, translation, rotation, criterion, candidates, seed, existing_path,
                 sigma_position, sigma_orientation, force, length_unit, angle_unit, as_json,
                 stroke_margin=STROKE_MARGIN, joint_angle_margin=JOINT_ANGLE_MARGIN):
    """Plan N measurement poses for MODEL.toml and write them to PLAN.csv.

    Columns: id, x y z rx ry rz (commanded pose of {D} in {W}) and l1..l6 (commanded leg readings),
    in the model's units and Euler sequence. Candidates are cut by the strokes (less
    --stroke-margin), the assembly mode and the optional [limits] table of the model file (joint
    angles less --joint-angle-margin; see docs/planning.md). Also prints the observability indices
    and the predicted accuracy, and writes PLAN.png (predicted accuracy against number of poses).
    """
    from ..io.workspace_file import read_limits
    from ..planning import plan_poses
    from ..workspace import Box

    mf = load_model(model_path)
    units = mf.units
    limits = _with_margins(mf.model, read_limits(mf, model_path), stroke_margin, joint_angle_margin)
    plot_path = out.with_suffix(".png")
    inputs = [model_path] + ([existing_path] if existing_path else [])
    for path in (out, plot_path):
        check_output_file(path, inputs, force)
    if out.suffix.lower() == ".png":
        raise click.BadParameter("the plan is a CSV file; the plot gets the .png name", param_hint="--out")
    sp = DEFAULT_SIGMA_POSITION if sigma_position is None else sigma_position * units.length_scale
    so = DEFAULT_SIGMA_ORIENTATION if sigma_orientation is None else sigma_orientation * units.angle_scale
    for name, v in (("--sigma-position", sp), ("--sigma-orientation", so)):
        if not v > 0:
            raise click.BadParameter("must be positive", param_hint=name)
    existing = None
    if existing_path is not None:
        existing = _existing_poses(mf.model, existing_path, data_units(mf, length_unit, angle_unit))
    with console.status("planning..."):
        try:
            box = workspace_box(lambda: Box.default(mf.model), units, translation, rotation)
            plan = plan_poses(
                mf.model, n_poses, limits=limits, box=box, criterion=criterion, candidates=candidates, seed=seed, existing=existing,
                sigma_position=sp, sigma_orientation=so,
            )
        except ModelError as exc:
            raise InputFileError(model_path, exc.problem, key=exc.key) from None
    n_existing = 0 if existing is None else len(existing)
    a = plan.accuracy
    comments = [
        f"planned by hexcal plan: {n_poses} poses, criterion {criterion}, seed {seed}, {candidates} candidates"
        + (f", added to {n_existing} measured poses in {existing_path.name}" if n_existing else ""),
        f"workspace box +/-{_box(plan, units)}; sigma {display.length(sp)}, {display.angle(so)}; margins "
        f"{stroke_margin:g}% of the stroke, {joint_angle_margin:g}% of the joint-angle limit",
        f"predicted RMS error over the workspace: {display.length(a.rms_position)}, "
        f"{display.angle(a.rms_orientation)}",
        f"units {units.length}/{units.angle}/{units.euler}; x y z rx ry rz: commanded pose of {{D}} in {{W}}; "
        "l1..l6: commanded leg readings",
    ]
    _write_plan(out, plan, units, mf.model.readings, comments)
    _plot(plot_path, plan, units, n_existing)
    _print(plan, units, n_existing)
    console.print(f"wrote {out} and {plot_path}")
    if as_json:
        acc = lambda e: {k: getattr(e, k) for k in ("rms_position", "max_position", "rms_orientation",  # noqa: E731
                                                     "max_orientation")}
        idx = lambda i: {k: getattr(i, k) for k in ("o1", "d", "condition", "e", "o4", "a")}  # noqa: E731
        print_json({"plan": str(out), "plot": str(plot_path), "poses": n_poses, "existing": n_existing,
                    "criterion": criterion, "seed": seed, "units": "SI (m, rad)",
                    "predicted": {"planned": acc(plan.accuracy), "random": acc(plan.random_accuracy)},
                    "indices": {"planned": idx(plan.indices), "random": idx(plan.random_indices)},
                    "orientation_floor": plan.orientation_floor})


def _box(plan: Plan, units) -> str:
    return f"{display.length(plan.pool.box.translation)}, +/-{display.angle(plan.pool.box.rotation)}"


COMMANDS = [plan_command]
