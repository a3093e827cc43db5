"""Rigid registration of point targets: the planted poses and constellation are recovered, the
covariance and the chi-square match the noise, and unusable poses are named."""

import numpy as np
import pytest

from hexcal.errors import IdentificationError
from hexcal.frames import invert, rigid_fit
from hexcal.kinematics import inverse_kinematics
from hexcal.measurements import PointMeasurements
from hexcal.parameters import CalibrationState
from hexcal.registration import register_points
from hexcal.workspace import Box
from hexcal.targets import measure_targets, tool_poses

TARGETS = np.array([[0.15, 0.0, 0.05], [-0.08, 0.13, 0.05], [-0.08, -0.13, 0.08], [0.02, 0.03, 0.2]])


def _campaign(paper_case, n, sigma, seed):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(seed)
    q = inverse_kinematics(nominal, Box(0.3, np.radians(8)).random(nominal, n, rng))
    state = CalibrationState(truth, TARGETS)
    return nominal, state, q, measure_targets(state, q, rng, sigma=sigma)


def test_noise_free_registration_recovers_poses_and_constellation(paper_case):
    nominal, state, q, data = _campaign(paper_case, 30, 0.0, 1)
    reg = register_points(data, 1e-5)
    true_poses = tool_poses(state, q)
    # the constellation is found up to one rigid motion G of {D}: poses T G^-1, targets G p
    G = invert(true_poses[0]) @ reg.measurements.poses[0]
    assert np.max(np.abs(reg.measurements.poses - true_poses @ G)) < 1e-10
    assert np.max(np.abs(reg.targets - (TARGETS - G[:3, 3]) @ G[:3, :3])) < 1e-10
    assert np.max(reg.rms) < 1e-12 and reg.suspect() == ()


def test_chi_square_and_covariance_match_the_noise(paper_case):
    sigma = 2e-5
    nominal, state, q, data = _campaign(paper_case, 400, sigma, 2)
    reg = register_points(data, sigma)
    assert np.all(reg.dof == 3 * len(TARGETS) - 6)
    # mean chi-square over the poses is its degrees of freedom (6), within 3 standard errors
    assert np.mean(reg.chi2) == pytest.approx(6.0, abs=3 * np.sqrt(12 / 400))
    # the registered position errors scatter as the covariance predicts (shape fixed by 400 poses)
    true_poses = tool_poses(state, q)
    G = rigid_fit(reg.targets, TARGETS)  # the registered {D} in the true one, from the shape of 400 poses
    err = (reg.measurements.poses[:, :3, 3] - (true_poses @ G)[:, :3, 3])
    predicted = np.mean(np.trace(reg.measurements.covariance[:, :3, :3], axis1=1, axis2=2))
    assert np.mean(np.sum(err**2, axis=1)) == pytest.approx(predicted, rel=0.25)


def test_a_knocked_target_is_suspect(paper_case):
    sigma = 1e-5
    _, _, _, data = _campaign(paper_case, 30, sigma, 3)
    pts = np.array(data.points)
    pts[(data.pose_index == 7) & (data.target_index == 1)] += [0.0, 3e-4, 0.0]
    knocked = PointMeasurements(data.readings, data.ids, data.pose_index, data.target_index, pts, data.targets)
    assert register_points(knocked, sigma).suspect() == (data.ids[7],)


def test_too_few_or_collinear_targets_are_named(paper_case):
    _, _, _, data = _campaign(paper_case, 10, 0.0, 4)
    keep = ~((data.pose_index == 4) & (data.target_index >= 2))
    two = PointMeasurements(data.readings, data.ids, data.pose_index[keep], data.target_index[keep], data.points[keep],
                            data.targets)
    with pytest.raises(IdentificationError, match=f"pose '{data.ids[4]}' has 2 measured target"):
        register_points(two, 1e-5)
    line = np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])
    nominal, truth, _ = paper_case
    flat = measure_targets(CalibrationState(truth, line), data.readings, np.random.default_rng(0))
    with pytest.raises(IdentificationError, match="collinear"):
        register_points(flat, 1e-5)
