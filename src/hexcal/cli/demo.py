"""``hexcal demo``: the seed paper's case end to end, with no input files."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich.table import Table

from ..compensation import compensation_trial
from ..identification import Calibrator, prediction_errors
from ..io.measurement_file import write_measurements
from ..io.model_file import write_model
from ..io.results import calibration_table, result_document, write_result
from ..io.units import Units
from ..kinematics import inverse_kinematics
from ..paper import paper_readings, paper_truth
from ..report import CalibrationRun
from ..simulation import measure, workspace_poses
from .calibrate import print_summary
from .common import console, prepare_output_dir
from .compensate import print_compensation_trial
from .report import make_report

DEMO_UNITS = Units("m", "deg", "xyz")
TRACKER_SIGMA_POSITION = 20e-6  # m: laser tracker at a few metres (field notes, section 3)
TRACKER_SIGMA_ORIENTATION = np.radians(0.005)  # rad: 6-DoF probe


def held_out(nominal, truth, cal_model, rng, n=200):
    """Held-out position/orientation errors of the nominal and calibrated models on ``n`` random
    commanded poses executed by the true machine (noise-free), and the test data."""
    platform = workspace_poses(nominal, n, rng, translation=0.3, rotation=np.radians(8.0))
    test = measure(truth, inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool), rng)
    return prediction_errors(nominal, test)[0], prediction_errors(cal_model, test)[0], test


def _errors_table(title, rows):
    t = Table(title=title)
    for col in ("model", "RMS position [mm]", "max position [mm]", "RMS orientation [deg]", "max orientation [deg]"):
        t.add_column(col, justify="right")
    for name, s in rows:
        t.add_row(name, f"{s.rms_position * 1e3:.3g}", f"{s.max_position * 1e3:.3g}",
                  f"{np.degrees(s.rms_orientation):.3g}", f"{np.degrees(s.max_orientation):.3g}")
    console.print(t)


@click.command("demo")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("demo-output"), show_default=True)
@click.option("--seed", type=int, default=2018, show_default=True)
def demo_command(out, seed):
    """Calibrate the paper's docking simulator: noise-free Table 2 poses, then laser-tracker noise."""
    prepare_output_dir(out, [], force=True)
    nominal, truth, _ = paper_truth(seed)
    rng = np.random.default_rng(seed)

    console.rule("[bold]1. The paper's case: Table 1 frame errors, Table 2's 9 actuator sets, no noise")
    data = measure(truth, paper_readings(nominal), rng)
    cal = Calibrator().fit(nominal, data)
    print_summary(cal, DEMO_UNITS, title="Paper case (9 poses, noise-free)")
    console.print(f"rank of the 54-parameter identification Jacobian: [bold]{cal.rank_}[/bold] "
                  f"(the paper's Eq. 30 assumes 54); the {len(cal.unidentifiable_)} lost directions:")
    for item in cal.unidentifiable_:
        console.print(f"  - {item['description']}")
    before, after, _ = held_out(nominal, truth, cal.model_, rng)
    _errors_table("Held-out accuracy on 200 poses not used for fitting", [("nominal", before), ("calibrated", after)])
    write_model(out / "paper-noise-free" / "truth.toml", truth.replace(name="docking-simulator-truth"), DEMO_UNITS)
    _write_case(out / "paper-noise-free", nominal, cal, data)

    console.rule("[bold]2. Laser-tracker noise (20 um, 0.005 deg) and 40 random poses")
    platform = workspace_poses(nominal, 40, rng, translation=0.3, rotation=np.radians(8.0))
    readings = inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool)
    noisy = measure(truth, readings, rng, sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION)
    cal2 = Calibrator(sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION).fit(nominal, noisy)
    print_summary(cal2, DEMO_UNITS, title="Noisy campaign (40 poses)")
    before2, after2, test = held_out(nominal, truth, cal2.model_, rng)
    cov = cal2.predicted_covariance(test.readings)
    crb_p = np.sqrt(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
    crb_o = np.sqrt(np.mean(np.trace(cov[:, 3:, 3:], axis1=1, axis2=2)))
    _errors_table("Held-out accuracy on 200 poses not used for fitting", [("nominal", before2), ("calibrated", after2)])
    console.print(f"Cramer-Rao prediction of the held-out RMS error: {crb_p * 1e3:.3g} mm, {np.degrees(crb_o):.3g} deg "
                  f"(measured {after2.rms_position * 1e3:.3g} mm, {np.degrees(after2.rms_orientation):.3g} deg)")
    print_compensation_trial(compensation_trial(nominal, truth, cal2, np.random.default_rng(seed + 1)),
                             title="Compensation with the calibrated model")
    _write_case(out / "tracker-noise", nominal, cal2, noisy)
    console.print(f"files written under {out}/")


def _write_case(folder: Path, nominal, cal: Calibrator, data) -> None:
    """The files of ``hexcal calibrate --report`` for one demo case (the calibrated model with its
    [calibration] record, so it feeds straight into ``compensate`` and ``export``)."""
    write_model(folder / "nominal.toml", nominal, DEMO_UNITS)
    write_measurements(folder / "measurements.csv", data, DEMO_UNITS)
    write_model(folder / "calibrated.toml", cal.model_.replace(name="docking-simulator-calibrated"), DEMO_UNITS,
                extra={"calibration": calibration_table(cal, DEMO_UNITS, "measurements.csv")})
    write_result(folder / "result.json", result_document(cal, DEMO_UNITS, cal.ids_))
    make_report(CalibrationRun.from_calibrator(cal, DEMO_UNITS, data), folder, None, None)


COMMANDS = [demo_command]
