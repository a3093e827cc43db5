"""``hexcal demo``: the seed paper's case end to end, with no input files."""

from __future__ import annotations

import math
from pathlib import Path

import click

from ..io.units import Units
from . import display
from .common import console, force_option, out_option, prepare_output_dir, quiet_option, seed_option

DEMO_UNITS = dict(length="m", angle="deg", euler="xyz")  # of the files written (a Units, made when run)
TRACKER_SIGMA_POSITION = 20e-6  # m: laser tracker at a few metres (field notes, section 3)
TRACKER_SIGMA_ORIENTATION = math.radians(0.005)  # rad: 6-DoF probe


def held_out(nominal, truth, cal_model, rng, n=200):
    """Held-out position/orientation errors of the nominal and calibrated models on ``n`` random
    commanded poses executed by the true machine (noise-free), and the test data."""
    import numpy as np

    from ..identification import prediction_errors
    from ..kinematics import inverse_kinematics
    from ..simulation import measure
    from ..workspace import Box

    platform = Box(0.3, np.radians(8.0)).random(nominal, n, rng)
    test = measure(truth, inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool), rng)
    return prediction_errors(nominal, test)[0], prediction_errors(cal_model, test)[0], test


def _errors_table(title, rows):
    columns = [("model", "text"), ("RMS position", "length"), ("max position", "length"),
               ("RMS orientation", "angle"), ("max orientation", "angle")]
    display.show(display.table(title, columns, [[name, s.rms_position, s.max_position, s.rms_orientation,
                                                 s.max_orientation] for name, s in rows]))


OUTPUTS = ["paper-noise-free", "tracker-noise"]


@click.command("demo")
@out_option("Output folder of the two cases (models, measurements, results, reports).", folder=True,
            default=Path("demo-output"))
@seed_option("Seed of the true machine's errors, the poses and the noise.", default=2018)
@force_option
@quiet_option
def demo_command(out, seed, force):
    """Calibrate the paper's docking simulator: noise-free Table 2 poses, then laser-tracker noise."""
    import numpy as np

    from ..compensation import compensation_trial
    from ..identification import Calibrator
    from ..kinematics import inverse_kinematics
    from ..paper import paper_readings, paper_truth
    from ..simulation import measure
    from ..workspace import Box
    from .calibrate import print_summary
    from .compensate import print_compensation_trial

    prepare_output_dir(out, OUTPUTS, force)
    units = Units(**DEMO_UNITS)
    nominal, truth, _ = paper_truth(seed)
    rng = np.random.default_rng(seed)

    console.rule()
    console.print("[bold]1. The paper's case: Table 1 frame errors, Table 2's 9 actuator sets, no noise")
    data = measure(truth, paper_readings(nominal), rng)
    cal = Calibrator().fit(nominal, data)
    print_summary(cal, units, title="Paper case (9 poses, noise-free)")
    console.print(f"rank of the 54-parameter identification Jacobian: [bold]{cal.rank_}[/bold] "
                  f"(the paper's Eq. 30 assumes 54); the {len(cal.unidentifiable_)} lost directions:")
    for item in cal.unidentifiable_:
        console.print(f"  - {item['description']}")
    before, after, test = held_out(nominal, truth, cal.model_, rng)
    _errors_table("Held-out accuracy on 200 poses not used for fitting", [("nominal", before), ("calibrated", after)])
    from ..io.model_file import write_model

    write_model(out / "paper-noise-free" / "truth.toml", truth.replace(name="docking-simulator-truth"), units)
    _write_case(out / "paper-noise-free", nominal, cal, data, units, (before, after, test))

    console.rule()
    console.print("[bold]2. Laser-tracker noise (20 um, 0.005 deg) and 40 random poses")
    platform = Box(0.3, np.radians(8.0)).random(nominal, 40, rng)
    readings = inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool)
    noisy = measure(truth, readings, rng, sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION)
    cal2 = Calibrator(sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION).fit(nominal, noisy)
    print_summary(cal2, units, title="Noisy campaign (40 poses)")
    before2, after2, test = held_out(nominal, truth, cal2.model_, rng)
    cov = cal2.predicted_covariance(test.readings)
    crb_p = np.sqrt(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
    crb_o = np.sqrt(np.mean(np.trace(cov[:, 3:, 3:], axis1=1, axis2=2)))
    _errors_table("Held-out accuracy on 200 poses not used for fitting", [("nominal", before2), ("calibrated", after2)])
    console.print(f"Cramer-Rao prediction of the held-out RMS error: {display.length(crb_p)}, {display.angle(crb_o)} "
                  f"(measured {display.length(after2.rms_position)}, {display.angle(after2.rms_orientation)})")
    print_compensation_trial(compensation_trial(nominal, truth, cal2, np.random.default_rng(seed + 1)),
                             title="Compensation with the calibrated model")
    _write_case(out / "tracker-noise", nominal, cal2, noisy, units, (before2, after2, test))
    console.print(f"files written under {out}/")


def _write_case(folder: Path, nominal, cal, data, units, held) -> None:
    """The files of ``hexcal calibrate --report`` for one demo case (the calibrated model with its
    [calibration] record, so it feeds straight into ``compensate`` and ``export``); ``held`` is
    ``(before, after, test)`` of :func:`held_out`, recorded in result.json and the report."""
    import json

    from ..io.measurement_file import write_measurements
    from ..io.model_file import write_model
    from ..io.results import calibration_table, provenance_document, result_document, summary_document, write_result
    from ..report import CalibrationRun
    from .report import make_report

    write_model(folder / "nominal.toml", nominal, units)
    write_measurements(folder / "measurements.csv", data, units)
    write_model(folder / "calibrated.toml", cal.model_.replace(name="docking-simulator-calibrated"), units,
                extra={"calibration": calibration_table(cal, units, "measurements.csv")})
    document = result_document(cal, units, cal.ids_)
    document["provenance"] = provenance_document([("model", folder / "nominal.toml"),
                                                  ("measurements", folder / "measurements.csv")])
    before, after, test = held
    document["held_out"] = {"n_poses": len(test), "source": "random poses of the box +/-0.3 m, +/-8 deg executed "
                            "by the true machine (noise-free), not used by the fit",
                            "before": summary_document(before, test.ids, units),
                            "after": summary_document(after, test.ids, units)}
    write_result(folder / "result.json", document)
    make_report(CalibrationRun.from_document(json.loads(json.dumps(document)), cal.model_, units, data), folder,
                None, None)


COMMANDS = [demo_command]
