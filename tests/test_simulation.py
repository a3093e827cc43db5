"""Simulated campaigns: workspace poses inside their box and limits, noise of the stated size,
the truth as the stated correction, every draw seeded."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexcal.errors import KinematicsError
from hexcal.frames import pose_error
from hexcal.kinematics import forward_kinematics, inverse_kinematics, joint_lengths
from hexcal.simulation import measure, random_errors, simulate_campaign, workspace_poses


def test_workspace_poses_stay_in_the_box_and_the_stroke(paper_case):
    nominal, _, _ = paper_case
    L = joint_lengths(nominal, nominal.home)
    limited = nominal.replace(leg_min=L - 0.2, leg_max=L + 0.2)
    P = workspace_poses(limited, 500, np.random.default_rng(0), translation=0.3, rotation=np.radians(6))
    assert P.shape == (500, 4, 4)
    assert np.max(np.abs(P[:, :3, 3] - nominal.home[:3, 3])) <= 0.3
    angles = Rotation.from_matrix(P[:, :3, :3] @ nominal.home[:3, :3].T).as_euler("xyz")
    assert np.max(np.abs(angles)) <= np.radians(6) + 1e-12
    legs = joint_lengths(limited, P)
    assert np.all(legs >= L - 0.2) and np.all(legs <= L + 0.2)
    again = workspace_poses(limited, 500, np.random.default_rng(0), translation=0.3, rotation=np.radians(6))
    assert np.array_equal(P, again)
    with pytest.raises(KinematicsError, match="shrink the workspace box"):
        workspace_poses(nominal.replace(leg_min=L - 1e-6, leg_max=L + 1e-6), 50, np.random.default_rng(0),
                        translation=0.3)


def test_measurement_noise_has_the_stated_size(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(1)
    P = workspace_poses(nominal, 4000, rng, translation=0.3, rotation=0.1)
    q = inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool)
    exact = measure(truth, q, rng)
    assert np.max(np.abs(exact.poses - forward_kinematics(truth, q).poses)) == 0.0
    noisy = measure(truth, q, rng, sigma_position=2e-5, sigma_orientation=1e-4)
    e = pose_error(noisy.poses, exact.poses)
    # 12,000 draws each: the sample standard deviations are within 3% (about 5 standard errors)
    assert np.std(e[:, :3]) == pytest.approx(2e-5, rel=0.03) and np.std(e[:, 3:]) == pytest.approx(1e-4, rel=0.03)
    assert abs(np.mean(e[:, :3])) < 5 * 2e-5 / np.sqrt(12000)


def test_campaign_truth_is_the_correction_and_errors_have_their_scale(paper_case):
    nominal, _, _ = paper_case
    camp = simulate_campaign(nominal, np.random.default_rng(2), n_poses=20, sigma_position=1e-5)
    assert np.allclose(camp.spec.difference(camp.nominal, camp.truth), camp.correction, atol=1e-12)
    assert len(camp.measurements) == 20
    y = np.array([random_errors(nominal, np.random.default_rng(s), joint=1e-3, offset=2e-3) for s in range(200)])
    names = camp.spec.names
    joints = [k for k, n in enumerate(names) if n.startswith(("base", "platform")) and "tool" not in n]
    offsets = [k for k, n in enumerate(names) if n.endswith(".offset")]
    assert np.std(y[:, joints]) == pytest.approx(1e-3, rel=0.05)
    assert np.std(y[:, offsets]) == pytest.approx(2e-3, rel=0.1)
