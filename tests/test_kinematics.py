"""Inverse and forward kinematics: a known-answer vector, round trips, failure reporting."""

import numpy as np
import pytest

from hexcal.frames import make_transform, transform_from_vector
from hexcal.kinematics import (
    condition_number,
    forward_kinematics,
    inverse_kinematics,
    joint_lengths,
    kinematic_jacobian,
)
from hexcal.model import Hexapod, docking_simulator, precision_hexapod
from hexcal.workspace import Box


def rubin_camera_hexapod():
    """Rubin Observatory camera hexapod test vector (field notes, section 6)."""
    m = np.array([(0.20944, 0.66426), (-0.20944, 0.66426), (-0.67999, -0.15075),
                  (-0.47055, -0.51351), (0.47055, -0.51351), (0.67999, -0.15075)])
    f = np.array([(0.47055, 0.51351), (-0.47055, 0.51351), (-0.67999, 0.15075),
                  (-0.20944, -0.66426), (0.20944, -0.66426), (0.67999, 0.15075)])
    pivot = np.array([0.0, 0.0, -2.7584])
    base = np.column_stack([f, np.full(6, -0.125)])
    # {A} sits at the pivot: a_i = m_i - p, and the home pose puts {A} at p with no rotation
    platform = np.column_stack([m, np.full(6, -0.555)]) - pivot
    return Hexapod(base, platform, home=make_transform(np.eye(3), pivot)), pivot


def test_inverse_kinematics_known_answer():
    model, pivot = rubin_camera_hexapod()
    t = np.array([-0.0603, 0.1045, -0.0109])
    # R = Rx(rx) Ry(ry) Rz(rz): scipy intrinsic "XYZ"
    R = transform_from_vector([0, 0, 0, -0.0355, -0.0205, -0.0004], "XYZ")[:3, :3]
    T = make_transform(R, pivot + t)  # rotation about the pivot, then translation
    neutral = model.home_lengths
    change = inverse_kinematics(model, T) - neutral
    expected = [0.15205, 0.07204, -0.04667, 0.13381, 0.02959, -0.07292]
    assert np.allclose(change, expected, atol=5e-6)


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
def test_forward_inverse_round_trip(design, rng):
    model = design()
    model = model.replace(
        world_base=transform_from_vector([0.1, -0.2, 0.05, 0.01, -0.02, 0.3]),
        platform_tool=transform_from_vector([0.01, 0.02, 0.1, 0.2, -0.1, 0.05]),
        leg_offsets=rng.normal(scale=1e-3, size=6),
    )
    h = float(model.home[2, 3])
    P = Box(0.08 * h, np.radians(8)).random(model, 2000, rng)
    T = model.world_base @ P @ model.platform_tool
    q = inverse_kinematics(model, T)
    fk = forward_kinematics(model, q)
    assert fk.all_converged
    assert np.max(np.abs(fk.poses - T)) <= 1e-12
    assert np.max(fk.residual) <= 1e-12
    # converged solutions reproduce the commanded legs
    assert np.max(np.abs(inverse_kinematics(model, fk.poses) - q)) <= 1e-12


def test_batch_equals_loop_and_single_shapes(rng):
    model = docking_simulator()
    P = Box(0.3, 0.1).random(model, 7, rng)
    q = inverse_kinematics(model, P)
    batch = forward_kinematics(model, q)
    for k in range(7):
        one = forward_kinematics(model, q[k])
        assert one.poses.shape == (4, 4) and bool(one.converged)
        assert np.array_equal(one.poses, batch.poses[k])
        assert np.array_equal(inverse_kinematics(model, P[k]), q[k])


def test_warm_start_needs_fewer_iterations(rng):
    model = docking_simulator()
    P = Box(0.4, 0.15).random(model, 500, rng)
    q = inverse_kinematics(model, P)
    cold = forward_kinematics(model, q)
    warm = forward_kinematics(model, q + 1e-4, initial=cold.platform)
    assert warm.all_converged
    assert warm.iterations.mean() < cold.iterations.mean() - 1


def test_unreachable_readings_are_reported_not_returned():
    model = docking_simulator()
    # legs far too short to span the joints (no assembly exists), and one leg impossibly short
    q = np.vstack([model.readings_for(model.home_lengths), np.full(6, 0.1), [4.0, 4.0, 4.0, 4.0, 4.0, 0.5]])
    fk = forward_kinematics(model, q)
    assert fk.converged.tolist() == [True, False, False]
    assert np.all(np.isnan(fk.poses[1:])) and np.all(np.isnan(fk.platform[1:]))
    assert np.all(np.isfinite(fk.poses[0]))


def test_kinematic_jacobian_matches_finite_differences(rng):
    model = docking_simulator()
    P = Box(0.3, 0.1).random(model, 5, rng)
    M = kinematic_jacobian(model, P)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        step = lambda s: make_transform(transform_from_vector([0, 0, 0, *(s * d[3:])], "xyz")[:3, :3] @ P[:, :3, :3],  # noqa: E731
                                        P[:, :3, 3] + s * d[:3])
        fd = (joint_lengths(model, step(1)) - joint_lengths(model, step(-1))) / (2 * h)
        assert np.allclose(M[:, :, k], fd, atol=1e-8)


def test_condition_number_grows_near_singularity():
    model = docking_simulator()
    home = condition_number(model, model.home)
    # rotating the platform by ~90 deg about z drives a classic 6-6 platform towards a singularity
    angles = np.radians([0, 30, 60, 80, 89])
    T = np.array([make_transform(transform_from_vector([0, 0, 0, 0, 0, a])[:3, :3], model.home[:3, 3]) for a in angles])
    c = condition_number(model, T)
    assert c[0] == pytest.approx(home)
    assert c[-1] > 50 * home
    assert np.all(np.diff(c) > 0)


def test_near_and_across_singularities_fk_never_returns_a_wrong_pose(rng):
    """Sweep the platform through the z-rotation singularity (near 90 deg): every converged solution
    reproduces the legs and lies in the home assembly mode (same sign of det M), the mode the machine
    cannot leave without crossing a singularity; poses generated across it are never returned."""
    model = docking_simulator()
    home_sign = np.sign(np.linalg.det(kinematic_jacobian(model, model.home)))
    angles = np.radians(np.linspace(0.0, 130.0, 400))
    T = np.array([make_transform(transform_from_vector([0, 0, 0, 0.02, -0.01, a])[:3, :3],
                                 model.home[:3, 3] + rng.normal(scale=0.01, size=3)) for a in angles])
    q = inverse_kinematics(model, T)
    sign = np.sign(np.linalg.det(kinematic_jacobian(model, T)))
    fk = forward_kinematics(model, q)
    ok = fk.converged
    assert ok[:100].all()  # well inside the workspace
    across = sign != home_sign
    assert across.sum() > 100  # the sweep does cross the singularity
    assert not np.any(np.all(np.abs(fk.poses[across] - T[across]) < 1e-6, axis=(1, 2)))  # never the far-side pose
    assert np.max(np.abs(inverse_kinematics(model, fk.poses[ok]) - q[ok])) < 1e-9
    assert np.all(np.sign(np.linalg.det(kinematic_jacobian(model, fk.platform[ok]))) == home_sign)
    assert np.all(np.isnan(fk.poses[~ok]))
    same = ok & (sign == home_sign)
    assert np.max(np.abs(fk.poses[same] - T[same])) < 1e-9
