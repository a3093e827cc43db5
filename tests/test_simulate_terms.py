"""`hexcal simulate` with model terms, end to end through the command line: the operating conditions
the terms need are drawn, written as columns and seen by the true machine, and `hexcal calibrate
--terms` recovers the planted coefficients within their intervals (thermal growth over a thermal
cycle, compliance under contact loads, an elevation pose correction); the files are deterministic."""

import json
import math

import numpy as np
import pytest
from clirun import run

from hexcal.frames import pose_error
from hexcal.io.measurement_file import read_measurements
from hexcal.io.model_file import read_model
from hexcal.io.tables import read_table
from hexcal.io.units import Units
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.simulation import ConditionDraw, simulate_campaign
from hexcal.terms import LOAD_COLUMNS, parse_terms

UNIT = {"m": 1.0, "mm": 1e-3, "rad": 1.0, "deg": math.pi / 180, "1/K": 1.0, "m/N": 1.0, "mm/N": 1e-3}
# (design, --terms, noise in the files' units mm and deg: interferometric probe, laser tracker)
CASES = {
    "thermal": ("precision-hexapod", "thermal", "0.001", "0.001"),
    "compliance": ("docking-simulator", "compliance", "0.02", "0.005"),
    "pose_correction": ("precision-hexapod", "pose_correction:elevation/2", "0.001", "0.001"),
}


def simulate(folder, capsys, *options):
    code, _, err = run(["simulate", "--length-unit", "mm", "--angle-unit", "deg", "--out", folder, "-q", *options],
                       capsys)
    assert code == 0, err
    return folder


@pytest.mark.parametrize("name", list(CASES))
def test_calibrate_recovers_the_simulated_term(name, tmp_path, capsys):
    design, terms, sp, so = CASES[name]
    d = simulate(tmp_path / "sim", capsys, "--design", design, "--terms", terms, "--poses", "40", "--seed", "3",
                 "--sigma-position", sp, "--sigma-orientation", so)
    code, _, err = run(["calibrate", d / "nominal.toml", d / "measurements.csv", "--terms", terms, "--out", d / "fit",
                        "--sigma-position", sp, "--sigma-orientation", so, "-q"], capsys)
    assert code == 0, err
    truth = read_model(d / "truth.toml").model.term(name).coefficients.ravel()
    params = [p for p in json.loads((d / "fit" / "result.json").read_text())["parameters"]
              if name in p["name"]]
    assert len(params) == truth.size and all(p["identifiable"] for p in params)
    estimate = np.array([p["estimate"] * UNIT[p["unit"]] for p in params])
    std = np.array([p["std"] * UNIT[p["unit"]] for p in params])
    z = (estimate - truth) / std
    assert np.all(np.abs(z) < 3.0), z  # inside the 99.7% intervals, each
    assert 0.3 < np.sqrt(np.mean(z**2)) < 2.0, z  # and the intervals neither too narrow nor too wide
    assert np.max(np.abs(truth) / std) > 5.0  # the term is seen: a zero term would be far outside


def test_written_columns_read_back_and_drive_the_true_machine(tmp_path, capsys):
    """Every kind of drawn column at once: the file's conditions are the campaign's to the last bit
    (degrees to one rounding), and the measured poses are the truth's forward kinematics under them."""
    terms = "thermal,compliance,pose_correction:elevation+azimuth"
    options = ["--design", "precision-hexapod", "--terms", terms, "--poses", "12", "--seed", "5",
               "--temperature", "18,23", "--elevation", "20,80", "--azimuth", "-30,30", "--load", "300,40"]
    d = simulate(tmp_path / "sim", capsys, *options)
    units = Units("mm", "deg", "xyz")
    truth = read_model(d / "truth.toml").model
    data = read_measurements(d / "measurements.csv", units, model=truth)
    assert list(data.conditions) == ["fx", "fy", "fz", "mx", "my", "mz", "temperature", "elevation", "azimuth"]
    deg = math.pi / 180
    draw = ConditionDraw((18, 23), (20 * deg, 80 * deg), (-30 * deg, 30 * deg), (300, 40))
    camp = simulate_campaign(precision_hexapod(), np.random.default_rng(5), n_poses=12, terms=parse_terms(terms),
                             draw=draw)
    for column, values in camp.measurements.conditions.items():
        np.testing.assert_allclose(data.conditions[column], values, rtol=2e-16, atol=0, err_msg=column)
        if column != "elevation" and column != "azimuth":
            assert np.array_equal(data.conditions[column], values), column
    t = data.conditions["temperature"]
    assert 18 <= t.min() < 18.5 and 22.5 < t.max() <= 23
    assert np.all(np.abs(data.conditions["elevation"] - 50 * deg) <= 30 * deg)
    loads = np.column_stack([data.conditions[c] for c in LOAD_COLUMNS])
    assert np.all(loads[::2] == 0) and np.all(loads[1::2] != 0)
    assert np.abs(loads[:, :3]).max() <= 300 and np.abs(loads[:, 3:]).max() <= 40
    # noise-free: the file's poses are the truth's forward kinematics of the readings under the conditions
    fk = forward_kinematics(truth, data.readings, conditions=data.conditions)
    assert np.abs(pose_error(fk.poses, data.poses)).max() < 1e-9
    without = forward_kinematics(truth, data.readings)
    assert np.abs(pose_error(without.poses, data.poses)[:, :3]).max() > 1e-6  # the conditions matter
    # the commands are the nominal inverse kinematics of poses of the stroke box
    nominal = read_model(d / "nominal.toml").model
    assert nominal.terms == ()
    back = inverse_kinematics(nominal, forward_kinematics(nominal, data.readings).poses)
    np.testing.assert_allclose(back, data.readings, atol=1e-9)


def test_same_seed_same_files_and_a_given_truth_and_legs_reproduce_them(tmp_path, capsys):
    options = ["--design", "docking-simulator", "--terms", "thermal,pose_correction:elevation", "--poses", "15"]
    a = simulate(tmp_path / "a", capsys, *options, "--seed", "8")
    b = simulate(tmp_path / "b", capsys, *options, "--seed", "8")
    c = simulate(tmp_path / "c", capsys, *options, "--seed", "9")
    for f in ("nominal.toml", "truth.toml", "measurements.csv"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert (a / "measurements.csv").read_bytes() != (c / "measurements.csv").read_bytes()
    # the truth file (its terms, which the nominal lacks) and the leg file's condition columns are used as given
    again = simulate(tmp_path / "again", capsys, "--model", a / "nominal.toml", "--truth", a / "truth.toml",
                     "--legs", a / "measurements.csv")
    first, second = read_table(a / "measurements.csv"), read_table(again / "measurements.csv")
    assert first.header == second.header and "temperature" in first.header and "elevation" in first.header
    columns = [c for c in first.header if c != "id"]
    np.testing.assert_allclose(second.numbers(columns), first.numbers(columns), rtol=0, atol=1e-9)


def test_conditions_only_when_needed_or_asked(tmp_path, capsys):
    plain = simulate(tmp_path / "plain", capsys, "--poses", "5", "--seed", "1")
    assert read_table(plain / "measurements.csv").header[-1] == "rz"
    asked = simulate(tmp_path / "asked", capsys, "--poses", "5", "--seed", "1", "--temperature", "20,21")
    table = read_table(asked / "measurements.csv")
    assert table.header[-1] == "temperature"
    # a column asked for without a term draws after the poses: the rest of the campaign is the same
    cols = ["l1", "l2", "l3", "l4", "l5", "l6"]
    assert np.array_equal(table.numbers(cols), read_table(plain / "measurements.csv").numbers(cols))
    # a payload loads the legs without load columns; --load adds contact loads
    model = docking_simulator()
    from hexcal.io.model_file import write_model
    from hexcal.terms import LegCompliance

    write_model(tmp_path / "payload.toml", model.with_term(LegCompliance([0.0] * 6, 4000.0, [0.1, 0.0, 0.8])),
                Units("m", "deg", "xyz"))
    payload = simulate(tmp_path / "payload", capsys, "--model", tmp_path / "payload.toml", "--poses", "5")
    assert read_table(payload / "measurements.csv").header[-1] == "rz"
    truth = read_model(payload / "truth.toml").model.term("compliance")
    assert truth.mass == 4000.0 and np.all(truth.coefficients != 0)  # the model's own term is perturbed too
    loaded = simulate(tmp_path / "loaded", capsys, "--model", tmp_path / "payload.toml", "--poses", "5",
                      "--load", "1e4,5e3")
    assert read_table(loaded / "measurements.csv").header[-6:] == LOAD_COLUMNS
