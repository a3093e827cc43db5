"""Fault injection: 1% of a 10,000-pose file corrupted by gross errors. The robust calibration flags
exactly those rows, in the summary and in result.json, and the fit on the clean rows matches the
calibration of the clean file within its standard deviations."""

import json

import numpy as np
import pytest

from hexcal.cli import main
from hexcal.frames import twist_transform
from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.kinematics import inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.paper import paper_truth
from hexcal.simulation import measure
from hexcal.workspace import Box

SP, SO = 20e-6, np.radians(0.005)
UNITS = Units("mm", "deg", "xyz")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    nominal, truth, _ = paper_truth()
    rng = np.random.default_rng(2024)
    n = 10_000
    P = Box(0.3, np.radians(8)).random(nominal, n, rng)
    clean = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SP, sigma_orientation=SO,
                    ids=[f"pose{i:05d}" for i in range(n)])
    bad = np.sort(rng.choice(n, n // 100, replace=False))
    poses = clean.poses.copy()
    for k, i in enumerate(bad):  # half 5 mm position blunders, half 1 deg orientation blunders
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        if k % 2:
            poses[i, :3, 3] += 5e-3 * v
        else:
            poses[i] = poses[i] @ twist_transform(np.r_[0.0, 0.0, 0.0, np.radians(1.0) * v])
    write_model(d / "nominal.toml", nominal, UNITS)
    write_measurements(d / "clean.csv", clean, UNITS)
    write_measurements(d / "dirty.csv", PoseMeasurements(clean.readings, poses, clean.ids), UNITS)
    return d, {clean.ids[i] for i in bad}


def calibrate(args, capsys):
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    out = capsys.readouterr()
    assert info.value.code == 0, out.err
    return out


def test_corrupted_rows_are_flagged_exactly_and_the_rest_is_unaffected(files, capsys):
    d, corrupted = files
    sigmas = ["--sigma-position", SP * 1e3, "--sigma-orientation", np.degrees(SO)]
    out = calibrate(["calibrate", d / "nominal.toml", d / "dirty.csv", "--out", d / "robust", "--loss", "huber",
                     "--outlier-level", "1e-6", *sigmas], capsys)
    robust = json.loads((d / "robust" / "result.json").read_text())
    flagged = {o["id"] for o in robust["outliers"]}
    assert flagged == corrupted
    assert all(o["standardized_residual"] > 5 for o in robust["outliers"])
    summary = out.out + out.err
    assert f"{len(corrupted)} outlier poses flagged" in summary
    assert f"after, clean: the 9900 poses other than the {len(corrupted)} outliers" in " ".join(out.out.split())
    assert sorted(corrupted)[0] in summary

    calibrate(["calibrate", d / "nominal.toml", d / "clean.csv", "--out", d / "clean", *sigmas], capsys)
    reference = json.loads((d / "clean" / "result.json").read_text())
    for a, b in zip(robust["parameters"], reference["parameters"]):
        assert a["name"] == b["name"]
        assert abs(a["estimate"] - b["estimate"]) <= b["std"], a["name"]
