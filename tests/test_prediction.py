"""Predicted calibration accuracy: the accuracy map against the calibrator's predicted covariance,
accuracy against the number of poses against the pseudo-inverse of the full (unreduced) Jacobian,
with and without fixed parameters, and the information model's gauge reduction."""

import numpy as np
import pytest

from hexcal.identification import Calibrator
from hexcal.jacobian import pose_jacobian
from hexcal.kinematics import forward_kinematics, joint_lengths
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.prediction import InformationModel, accuracy_map, accuracy_vs_poses
from hexcal.simulation import simulate_campaign
from hexcal.workspace import Box

SP, SO = 2e-5, np.radians(0.005)


def test_accuracy_map_equals_the_calibrators_predicted_covariance():
    nominal = docking_simulator()
    camp = simulate_campaign(nominal, np.random.default_rng(2), n_poses=30, sigma_position=2e-5,
                             sigma_orientation=np.radians(0.005), box=Box(0.3, np.radians(8)))
    cal = Calibrator(sigma_position=2e-5, sigma_orientation=np.radians(0.005)).fit(nominal, camp.measurements)
    ws = Box.default(cal.model_).sample(cal.model_, 50, seed=1)
    P = ws.platform(cal.model_)
    amap = accuracy_map(cal.model_, cal.spec_, cal.covariance_, P)
    q = cal.model_.readings_for(joint_lengths(cal.model_, P))
    C = cal.predicted_covariance(q)
    np.testing.assert_allclose(amap.sigma_position, np.sqrt(np.trace(C[:, :3, :3], axis1=1, axis2=2)), rtol=1e-6)
    np.testing.assert_allclose(amap.sigma_orientation, np.sqrt(np.trace(C[:, 3:, 3:], axis1=1, axis2=2)), rtol=1e-6)
    np.testing.assert_allclose((amap.sigma_xyz**2).sum(axis=1), amap.sigma_position**2, rtol=1e-10)
    assert np.all(amap.p95_position > amap.sigma_position)  # 95% of a 3-D error is beyond its RMS
    # accuracy against number of poses: all poses reproduce the calibrator's Cramer-Rao figure
    Pm = forward_kinematics(cal.model_, camp.measurements.readings).platform
    n, rp, ro = accuracy_vs_poses(cal.model_, cal.spec_, Pm, 2e-5, np.radians(0.005), P, [8, 15, 30])
    np.testing.assert_allclose(rp[-1], np.sqrt(np.mean(np.trace(C[:, :3, :3], axis1=1, axis2=2))), rtol=1e-3)
    assert rp[0] > rp[1] > rp[2] and ro[0] > ro[1] > ro[2]


# -- tolerance file -----------------------------------------------------------------------------




def cramer_rao_rms(model, spec, T, test, free):
    """RMS predicted position and orientation error over ``test`` of a calibration on ``T``: the
    weighted Jacobian's pseudo-inverse over the free columns, no scaling, no gauge reduction."""
    def jac(P):
        return pose_jacobian(model, spec, P, model.readings_for(joint_lengths(model, P)))[:, :, free]

    w = 1.0 / np.repeat([SP, SO], 3)
    J = (jac(T) * w[None, :, None]).reshape(-1, int(free.sum()))
    C = np.linalg.pinv(J.T @ J, rcond=1e-10, hermitian=True)
    Jt = jac(test)
    var = np.einsum("tir,rs,tis->ti", Jt, C, Jt)
    return np.sqrt(var[:, :3].sum(1).mean()), np.sqrt(var[:, 3:].sum(1).mean())


@pytest.mark.parametrize("fixed", [(), ("base1.x", "platform_tool.rz", "leg3.offset")])
def test_accuracy_vs_poses_equals_the_full_pseudo_inverse(fixed):
    m = precision_hexapod()
    spec = ParameterSpec.for_model(m)
    free = np.array([n not in fixed for n in spec.names])
    box = Box.default(m)
    T = box.random(m, 40, np.random.default_rng(3))
    test = box.sample(m, 60, seed=2).platform(m)
    n, rp, ro = accuracy_vs_poses(m, spec, T, SP, SO, test, [12, 40], measured=20, free=free, seed=5)
    p, o = cramer_rao_rms(m, spec, T, test, free)
    assert rp[-1] == pytest.approx(p, rel=1e-8) and ro[-1] == pytest.approx(o, rel=1e-8)
    # the smaller size: the mean variance over the same seeded random subsets of the first 20 poses
    rng = np.random.default_rng(5)
    subsets = [rng.choice(20, 12, replace=False) for _ in range(5)]
    var = np.array([cramer_rao_rms(m, spec, T[idx], test, free) for idx in subsets]) ** 2
    assert rp[0] == pytest.approx(np.sqrt(var[:, 0].mean()), rel=1e-8)
    assert ro[0] == pytest.approx(np.sqrt(var[:, 1].mean()), rel=1e-8)


def test_information_model_removes_only_the_gauge_motions_that_keep_fixed_parameters():
    m = precision_hexapod()
    spec = ParameterSpec.for_model(m)
    T = Box.default(m).sample(m, 30, seed=0).platform(m)
    full = InformationModel(m, T, sigma_position=SP, sigma_orientation=SO)
    assert full.rank == spec.size - 12
    np.testing.assert_allclose(full.basis.T @ full.basis, np.eye(full.rank), atol=1e-12)
    # fixing the three base-joint-1 coordinates pins the base translation of the gauge (3 motions)
    free = np.array([not n.startswith("base1.") for n in spec.names])
    part = InformationModel(m, T, sigma_position=SP, sigma_orientation=SO, free=free)
    assert part.rank == free.sum() - 9
    X = part.rows(T)
    assert np.linalg.matrix_rank(X.reshape(-1, part.rank)) == part.rank


def test_world_covariance_is_the_propagation_pose_by_pose():
    """``world_covariance`` (blocks on threads, ``J Cov`` as one product) gives, to the bit, the
    propagation of one pose at a time, and ``rms_size`` the square root of its trace; the map's
    RMS sizes are the same numbers."""
    from hexcal.prediction import MAP_CHUNK, rms_size, world_covariance

    model = docking_simulator()
    spec = ParameterSpec.for_model(model)
    A = np.random.default_rng(3).normal(size=(spec.size, spec.size)) * 1e-4
    cov = A @ A.T
    n = 2 * MAP_CHUNK + 7
    P = Box(0.2, np.radians(5)).random(model, n, np.random.default_rng(4))
    tool, Cp, Co = world_covariance(model, spec, cov, P)
    for k in (0, MAP_CHUNK, n - 1):
        J = pose_jacobian(model, spec, P[k:k + 1], model.readings_for(joint_lengths(model, P[k:k + 1])))
        C = J @ cov @ np.swapaxes(J, 1, 2)
        R = tool[k, :3, :3]
        assert np.array_equal(Cp[k], R @ C[0, :3, :3] @ R.T) and np.array_equal(Co[k], R @ C[0, 3:, 3:] @ R.T)
    np.testing.assert_allclose(rms_size(Cp) ** 2, np.trace(Cp, axis1=1, axis2=2), rtol=1e-14)
    amap = accuracy_map(model, spec, cov, P)
    assert np.array_equal(amap.sigma_position, rms_size(Cp)) and np.array_equal(amap.sigma_orientation, rms_size(Co))
