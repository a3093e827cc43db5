"""Residuals of each measurement type: whitening against the noise model, block rows, summaries."""

import numpy as np
import pytest

from hexcal.errors import KinematicsError
from hexcal.frames import pose_error
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.residuals import LegResiduals, PointResiduals, PoseResiduals, ResidualSummary, leg_residuals, session_index
from hexcal.simulation import measure
from hexcal.workspace import Box
from hexcal.targets import measure_targets

SP, SO = 2e-5, 1e-4
TARGETS = np.array([[0.15, 0.0, 0.05], [-0.08, 0.13, 0.05], [-0.08, -0.13, 0.08]])


@pytest.fixture(scope="module")
def campaign(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(4)
    q = inverse_kinematics(nominal, Box(0.3, 0.1).random(nominal, 12, rng))
    return nominal, truth, q, measure(truth, q, rng, sigma_position=SP, sigma_orientation=SO)


def test_summary_rms_and_max_skip_poses_without_a_value():
    s = ResidualSummary(np.array([3.0, np.nan, 4.0]), None, np.array([[1.0] * 6, [2.0] * 6, [0.0] * 6]))
    assert s.rms_position == pytest.approx(np.sqrt(12.5)) and s.max_position == 4.0
    assert np.isnan(s.rms_orientation) and np.isnan(s.max_orientation)
    assert s.rms_legs == pytest.approx(np.sqrt(5 / 3)) and s.max_legs == 2.0
    sub = s.subset(np.array([True, False, False]))
    assert sub.rms_position == 3.0 and sub.rms_legs == 1.0 and sub.orientation is None


def test_session_index_names_an_unknown_session():
    assert list(session_index(["b", "a", "b"], ("a", "b"))) == [1, 0, 1]
    with pytest.raises(KinematicsError, match="session 'c' is not one of the calibrated sessions"):
        session_index(["a", "c"], ("a", "b"))


def test_pose_residuals_are_the_pose_errors_over_the_sigmas(campaign):
    nominal, truth, q, data = campaign
    res = PoseResiduals(data, ("1",), SP, SO)
    ev = res.evaluate(CalibrationState(nominal))
    e = pose_error(forward_kinematics(nominal, q).poses, data.poses)
    assert ev.ok.all() and np.allclose(ev.r.reshape(-1, 6), e / np.repeat([SP, SO], 3), rtol=1e-12, atol=1e-9)
    # with per-pose covariances the whitened norm is the Mahalanobis norm e^T C^-1 e
    rng = np.random.default_rng(0)
    A = rng.normal(size=(len(q), 6, 6)) * 1e-5
    C = A @ np.swapaxes(A, 1, 2) + np.eye(6) * 1e-12
    with_cov = PoseMeasurements(q, data.poses, None, None, C)
    cov = PoseResiduals(with_cov, ("1",), SP, SO).evaluate(CalibrationState(nominal))
    maha = np.einsum("ni,nij,nj->n", e, np.linalg.inv(C), e)
    assert np.allclose(np.sum(cov.r.reshape(-1, 6) ** 2, axis=1), maha, rtol=1e-9)


@pytest.mark.parametrize("kind", ["pose", "legs", "points"])
def test_block_jacobians_are_the_rows_of_the_whole(kind, campaign):
    nominal, truth, q, data = campaign
    points = kind == "points"
    state = CalibrationState(nominal, TARGETS if points else None)
    spec = ParameterSpec.for_model(nominal, targets=("1", "2", "3") if points else ())
    if points:
        res = PointResiduals(measure_targets(CalibrationState(truth, TARGETS), q, np.random.default_rng(1)), ("1",), SP)
    elif kind == "legs":
        res = LegResiduals(data, ("1",), SP, SO)
    else:
        res = PoseResiduals(data, ("1",), SP, SO)
    ev = res.evaluate(state)
    whole = res.jacobian(spec, state, ev, 0, res.n)
    assert whole.shape == (len(ev.r), spec.size) and len(res.group) == len(ev.r)
    for a, b in ((0, 5), (5, 12)):
        assert np.array_equal(res.jacobian(spec, state, ev, a, b), whole[res.rows(a, b)])
    assert np.all(res.dims() == (9 if points else 6))


def test_leg_residuals_vanish_at_the_truth_and_measure_the_offset_error(campaign):
    nominal, truth, q, _ = campaign
    exact = measure(truth, q, np.random.default_rng(0))
    sess = np.zeros(len(q), dtype=int)
    assert np.max(np.abs(leg_residuals(CalibrationState(truth), q, exact.poses, sess))) < 1e-12
    shifted = truth.replace(leg_offsets=truth.leg_offsets + 1e-3)
    assert np.allclose(leg_residuals(CalibrationState(shifted), q, exact.poses, sess), 1e-3, atol=1e-12)
    # and the implicit residuals are zero there too, whatever the pose covariance
    res = LegResiduals(exact, ("1",), SP, SO, sigma_leg=1e-6)
    assert np.max(np.abs(res.evaluate(CalibrationState(truth)).r)) < 1e-6
