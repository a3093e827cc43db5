"""Shared fixtures: seeded generators and the paper's docking-simulator case."""

import numpy as np
import pytest

from hexcal.cli import main
from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from hexcal.paper import paper_truth
from hexcal.workspace import Box
from hexcal.simulation import simulate_campaign

TRACKER_SIGMA_POSITION = 20e-6  # m: laser tracker at a few metres
TRACKER_SIGMA_ORIENTATION = np.radians(0.005)  # rad: 6-DoF probe


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def paper_case():
    """(nominal, truth, true correction) of the paper's case, seed 2018."""
    return paper_truth(2018)


@pytest.fixture(scope="session")
def calibrated(tmp_path_factory):
    """A docking-simulator campaign in mm/deg (tracker noise, 40 poses), calibrated by the
    `calibrate` command: the folder (nominal.toml, truth.toml, measurements.csv, out/) and the campaign."""
    d = tmp_path_factory.mktemp("cal")
    u = Units("mm", "deg", "xyz")
    camp = simulate_campaign(docking_simulator(), np.random.default_rng(11), n_poses=40,
                             sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION,
                             box=Box(0.3, np.radians(8.0)))
    write_model(d / "nominal.toml", camp.nominal, u)
    write_model(d / "truth.toml", camp.truth, u)
    write_measurements(d / "measurements.csv", camp.measurements, u)
    with pytest.raises(SystemExit) as info:
        main(["calibrate", str(d / "nominal.toml"), str(d / "measurements.csv"), "--out", str(d / "out"),
              "--sigma-position", "0.02", "--sigma-orientation", "0.005"])
    assert info.value.code == 0
    return d, camp
