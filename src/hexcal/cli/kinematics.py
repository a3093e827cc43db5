"""``hexcal ik`` and ``hexcal fk``: leg readings from tool poses and back.

Both read, solve and write a chunk of rows at a time (bounded memory for long trajectories); rows
are independent, so the output does not depend on the chunk size.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import click

from .common import (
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
    share_heaps,
    quiet_option,
    unit_options,
)

HINT_ROWS = 100  # failed rows tried in other length units for the hint


def _unit_hint(model, q_failed, units) -> str:
    """For length readings whose forward kinematics failed (SI as read), the other length unit in
    which most of them (90%) converge, as a hint; "" when none does."""
    from ..io.units import LENGTH_UNITS
    from ..kinematics import forward_kinematics

    if model.readings != "length" or not len(q_failed):
        return ""
    for name, scale in LENGTH_UNITS.items():
        if name != units.length:
            ok = forward_kinematics(model, q_failed / units.length_scale * scale).converged
            if ok.mean() >= 0.9:
                return f"; they converge if the readings are in {name}: check --length-unit or the header's unit"
    return ""


def _status(feasibility, rows: int, converged=None) -> list[str]:
    """``ok``, or ``breaks`` and the constraints (:data:`hexcal.workspace.CONSTRAINTS`) each row
    breaks, or ``not converged`` where ``converged`` (bool ``(rows,)``, optional) is False. Each
    combination of broken constraints is spelled once; the rows pick theirs by number."""
    import numpy as np

    names = list(feasibility.violations)
    code = np.zeros(rows, dtype=np.int64)
    for bit, name in enumerate(names):
        code |= feasibility.violations[name].astype(np.int64) << bit
    if converged is not None:
        code[~np.asarray(converged, dtype=bool)] = -1
    combos, which = np.unique(code, return_inverse=True)
    texts = ["not converged" if c < 0 else
             "breaks " + ", ".join(n for b, n in enumerate(names) if c >> b & 1) if c else "ok" for c in combos]
    return np.array(texts, dtype=object)[which].tolist()


def _warn_breaks(n_bad: int, what: str, counts: dict, bad: list) -> None:
    if n_bad:
        by = ", ".join(f"{name} {k}" for name, k in counts.items() if k)
        err_console.print(f"warning: {n_bad} {what} break a limit ({by}; see the status column): {', '.join(bad)}",
                          markup=False, soft_wrap=True)


@click.command("ik")
@model_argument
@click.argument("poses_path", metavar="POSES.csv", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Leg file to write.")
@force_option
@unit_options
@quiet_option
@json_option
def ik_command(model_path, poses_path, out, force, length_unit, angle_unit, as_json):
    """Leg readings (l1..l6) that put the tool frame {D} at each pose of POSES.csv (x y z rx ry rz in {W}).

    Readings are commanded lengths (joint-to-joint length minus the leg offset), exactly as the
    measurement file's l1..l6. `within_limits` is false where the pose breaks a stroke limit, the
    assembly mode (platform or a leg across the base or platform plane) or a limit of the model's
    [limits] table (joint angles, clearance, singularity); `status` names them.
    """
    import numpy as np

    from ..io.measurement_file import iter_poses
    from ..io.tables import CHUNK_ROWS, LEG_COLUMNS, TableWriter, prefetched
    from ..io.workspace_file import read_limits
    from ..kinematics import inverse_kinematics, platform_pose
    from ..workspace import check_poses

    mf = load_model(model_path)
    limits = read_limits(mf, model_path)
    units = data_units(mf, length_unit, angle_unit)
    share_heaps()
    read = FileProgress()
    chunks = iter_poses(poses_path, units, CHUNK_ROWS, progress=read, model=mf.model)
    first = next(chunks)
    check_output_file(out, [model_path, poses_path], force)
    scale = units.length_scale if mf.model.readings == "length" else 1.0
    n, n_bad, bad, counts = 0, 0, [], {}
    with TableWriter(out, ("id",) + LEG_COLUMNS + ("within_limits", "status")) as writer:
        with read.bar("inverse kinematics", len(first[1])) as step:
            for T, ids, conditions in itertools.chain([first], prefetched(chunks)):
                q = inverse_kinematics(mf.model, T, conditions)
                feas = check_poses(mf.model, limits, platform_pose(mf.model, T, conditions))
                ok = feas.ok
                writer.write([list(ids)] + [q[:, k] / scale for k in range(6)] + [ok, _status(feas, len(ids))])
                n, n_bad = n + len(ids), n_bad + int(np.sum(~ok))
                counts = {k: counts.get(k, 0) + v for k, v in feas.counts().items()}
                bad += [i for i, k in zip(ids, ok) if not k][: 10 - len(bad)]
                step()
        writer.close()
    _warn_breaks(n_bad, "poses", counts, bad)
    console.print(f"wrote {n} rows to {out}")
    if as_json:
        print_json({"rows": n, "outside_limits": n_bad, "first_outside": bad, "breaks": counts, "output": str(out)})


@click.command("fk")
@model_argument
@click.argument("legs_path", metavar="LEGS.csv", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Pose file to write.")
@click.option("--tol", type=click.FloatRange(min=0, min_open=True), default=1e-12, show_default=True,
              help="Leg residual tolerance, metres.")
@force_option
@unit_options
@quiet_option
@json_option
def fk_command(model_path, legs_path, out, tol, force, length_unit, angle_unit, as_json):
    """Tool poses (x y z rx ry rz of {D} in {W}) for the leg readings l1..l6 of LEGS.csv.

    Newton's method from the home pose; rows that do not converge are written with empty pose
    cells and `converged` = false, and listed on stderr. The poses found are checked like `ik`'s:
    `status` names the stroke, assembly-mode and [limits] constraints a pose breaks.
    """
    import numpy as np

    from ..io.measurement_file import iter_legs
    from ..io.tables import CHUNK_ROWS, POSE_COLUMNS, TableWriter, prefetched
    from ..io.workspace_file import read_limits
    from ..kinematics import forward_kinematics
    from ..workspace import Feasibility, check_poses

    mf = load_model(model_path)
    limits = read_limits(mf, model_path)
    units = data_units(mf, length_unit, angle_unit)
    share_heaps()
    read = FileProgress()
    chunks = iter_legs(legs_path, units, mf.model.readings, CHUNK_ROWS, progress=read, model=mf.model)
    first = next(chunks)
    check_output_file(out, [model_path, legs_path], force)
    n, n_bad, bad, failed = 0, 0, [], []
    n_breaks, breaks, counts = 0, [], {}
    with TableWriter(out, ("id",) + POSE_COLUMNS + ("converged", "status")) as writer:
        with read.bar("forward kinematics", len(first[1])) as step:
            for q, ids, conditions in itertools.chain([first], prefetched(chunks)):
                fk = forward_kinematics(mf.model, q, conditions=conditions, tol=tol)
                poses = np.where(fk.converged[:, None, None], fk.poses, np.eye(4))
                values = units.pose_from_si(poses)
                cols = [np.ma.masked_array(values[:, k], mask=~fk.converged) for k in range(6)]  # empty: no solution
                platform = np.where(fk.converged[:, None, None], fk.platform, mf.model.home)
                feas = check_poses(mf.model, limits, platform)
                feas = Feasibility({k: v & fk.converged for k, v in feas.violations.items()})
                writer.write([list(ids)] + cols + [fk.converged, _status(feas, len(ids), fk.converged)])
                n, n_bad = n + len(ids), n_bad + int(np.sum(~fk.converged))
                bad += [i for i, c in zip(ids, fk.converged) if not c][: 10 - len(bad)]
                failed += list(q[~fk.converged][: HINT_ROWS - len(failed)])
                n_breaks += int(np.sum(~feas.ok))
                counts = {k: counts.get(k, 0) + v for k, v in feas.counts().items()}
                breaks += [i for i, k in zip(ids, feas.ok) if not k][: 10 - len(breaks)]
                step()
        writer.close()
    _warn_breaks(n_breaks, "poses found", counts, breaks)
    if n_bad:
        hint = _unit_hint(mf.model, np.array(failed).reshape(-1, 6), units)
        err_console.print(f"warning: forward kinematics did not converge for {n_bad} rows: {', '.join(bad)}{hint}",
                          soft_wrap=True)
    console.print(f"wrote {n} rows to {out}")
    if as_json:
        print_json({"rows": n, "not_converged": n_bad, "first_not_converged": bad, "breaking_limits": n_breaks,
                    "first_breaking": breaks, "breaks": counts, "output": str(out)})


COMMANDS = [ik_command, fk_command]
