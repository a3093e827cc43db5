"""Rank-deficient and badly conditioned measurement sets: the fit still returns the best model for
what the data can see, names what it cannot, and says which poses would show it; Gauss-Newton
trouble falls back to damping and never ends in NaN."""

import json

import numpy as np
import pytest

from hexcal.cli import main
from hexcal.identification import Calibrator, prediction_errors
from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.kinematics import inverse_kinematics, joint_lengths
from hexcal.measurements import PoseMeasurements
from hexcal.parameters import ParameterSpec
from hexcal.planning import suggest_poses
from hexcal.simulation import measure
from hexcal.workspace import Box

SP, SO = 20e-6, 1e-4


def fit(nominal, data):
    return Calibrator(sigma_position=SP, sigma_orientation=SO).fit(nominal, data)


@pytest.fixture(scope="module")
def translations_only(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(11)
    P = Box(0.3, 0.0).random(nominal, 60, rng)
    return nominal, truth, measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SP, sigma_orientation=SO), rng


def test_pure_translations_lose_directions_and_get_suggested_poses(translations_only):
    nominal, truth, data, rng = translations_only
    cal = fit(nominal, data)
    assert cal.rank_ < 42
    lost = [u for u in cal.unidentifiable_ if u["description"].startswith("unobservable combination")]
    assert len(lost) >= 42 - cal.rank_ and all(u["parameters"] for u in lost)
    # the best model for the rest: residuals at the noise floor, and poses like the measured ones predicted well
    assert cal.residuals_after_.rms_position < 2 * SP * np.sqrt(3)
    P = Box(0.3, 0.0).random(nominal, 100, rng)
    err, _ = prediction_errors(cal.model_, measure(truth, inverse_kinematics(nominal, P), rng))
    assert err.rms_position < 5 * SP and np.all(np.isfinite(cal.estimate_values_))
    # the suggested poses, once measured, make every direction visible
    sp = suggest_poses(cal, data)
    assert sp is not None and sp["directions"] >= 42 - cal.rank_ and 3 <= len(sp["poses"]) <= 8
    extra = measure(truth, sp["readings"], rng, sigma_position=SP, sigma_orientation=SO)
    both = PoseMeasurements(np.vstack([data.readings, extra.readings]), np.concatenate([data.poses, extra.poses]))
    again = fit(nominal, both)
    assert again.rank_ == 42 and suggest_poses(again, both) is None and again.identifiable_.all()


def test_no_room_for_candidate_poses_leaves_out_the_advice(translations_only):
    nominal, truth, data, rng = translations_only
    # stroke limits 0.1 mm either side of home: no box of candidate poses can be drawn inside them
    home = joint_lengths(nominal, nominal.home)
    narrow = nominal.replace(leg_min=home - 1e-4, leg_max=home + 1e-4)
    cal, free = fit(narrow, data), fit(nominal, data)
    np.testing.assert_array_equal(cal.estimate_values_, free.estimate_values_)  # the limits are no part of the fit
    assert suggest_poses(free, data) is not None and suggest_poses(cal, data) is None


def test_cli_reports_unseen_directions_and_poses(translations_only, tmp_path, capsys):
    nominal, _, data, _ = translations_only
    u = Units("mm", "deg", "xyz")
    write_model(tmp_path / "m.toml", nominal, u)
    write_measurements(tmp_path / "d.csv", data, u)
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in ("calibrate", tmp_path / "m.toml", tmp_path / "d.csv", "--out", tmp_path / "o",
                               "--sigma-position", SP * 1e3, "--sigma-orientation", np.degrees(SO))])
    err = capsys.readouterr().err
    assert info.value.code == 0
    assert "the data cannot see" in err and "Measuring these" in err
    doc = json.loads((tmp_path / "o" / "result.json").read_text())
    assert doc["rank"] < 42 and len(doc["suggested_poses"]["poses"]) >= 3
    assert set(doc["suggested_poses"]["poses"][0]) == {"x", "y", "z", "rx", "ry", "rz", "l1", "l2", "l3", "l4", "l5", "l6"}


@pytest.mark.parametrize("case", ["one height", "8 poses"])
def test_one_height_and_fewer_poses_than_parameters(case, paper_case):
    """Both still fit: rank 42 or, where a direction is too weakly seen, poses that show it."""
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(5)
    if case == "one height":
        P = Box(0.3, 0.1).random(nominal, 60, rng)
        P[:, 2, 3] = nominal.home[2, 3]
    else:
        P = Box(0.3, 0.1).random(nominal, 8, rng)  # 48 equations < 54 parameters
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SP, sigma_orientation=SO)
    cal = fit(nominal, data)
    assert cal.converged_ and cal.rank_ >= 40 and np.all(np.isfinite(cal.estimate_values_))
    sp = suggest_poses(cal, data)
    assert (cal.rank_ == 42) == (sp is None)
    if sp is not None:
        extra = measure(truth, sp["readings"], rng, sigma_position=SP, sigma_orientation=SO)
        both = PoseMeasurements(np.vstack([data.readings, extra.readings]), np.concatenate([data.poses, extra.poses]))
        assert fit(nominal, both).rank_ == 42


def test_bad_start_without_alignment_falls_back_to_damping_never_nan(paper_case):
    nominal, _, y = paper_case
    spec = ParameterSpec.for_model(nominal)
    big = y.copy()
    big[:6] *= 12.0  # 0.36 rad of world-frame rotation: plain Gauss-Newton leaves the workspace
    truth = spec.apply(nominal, big)
    rng = np.random.default_rng(8)
    P = Box(0.3, 0.1).random(nominal, 30, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng)
    with pytest.raises(Exception, match="left the workspace"):
        Calibrator(method="paper", align=False).fit(nominal, data)
    cal = Calibrator(align=False).fit(nominal, data)
    assert np.all(np.isfinite(cal.estimate_values_)) and np.all(np.isfinite(cal.covariance_))
    assert cal.residuals_after_.rms_position < cal.residuals_before_.rms_position / 10


def test_no_gauge_means_no_advice_for_the_gauge_and_no_pose_usable_is_an_error(paper_case, translations_only):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(3)
    P = Box(0.3, 0.1).random(nominal, 40, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SP, sigma_orientation=SO)
    cal = Calibrator(gauge="none", sigma_position=SP, sigma_orientation=SO).fit(nominal, data)
    assert cal.rank_ == 42 and suggest_poses(cal, data) is None  # the 12 gauge motions are no pose's business
    _, _, flat, _ = translations_only
    assert suggest_poses(Calibrator(gauge="none", sigma_position=SP, sigma_orientation=SO).fit(nominal, flat), flat) is not None
    broken = PoseMeasurements(np.full((10, 6), 0.5), data.poses[:10])
    from hexcal.errors import IdentificationError

    with pytest.raises(IdentificationError, match="no measured pose could be assembled"):
        Calibrator().fit(nominal, broken)
