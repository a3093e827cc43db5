"""SE(3) helpers: round trips, batch semantics, conventions against scipy and by hand."""

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexcal import frames

SEQUENCES = ["".join(p) for p in itertools.permutations("xyz")] + ["xyx", "zyz"]
SEQUENCES += [s.upper() for s in SEQUENCES]


@pytest.mark.parametrize("seq", SEQUENCES)
def test_vector_round_trip(seq, rng):
    v = np.column_stack([rng.normal(size=(50, 3)), rng.uniform(-1.0, 1.0, (50, 3))])
    v[:, 4] *= 0.7  # keep away from gimbal lock
    T = frames.transform_from_vector(v, seq)
    back = frames.transform_from_vector(frames.vector_from_transform(T, seq), seq)
    assert np.allclose(back, T, atol=1e-12)


def test_extrinsic_xyz_is_rz_ry_rx():
    a, b, c = 0.1, -0.2, 0.3
    R = frames.transform_from_vector([0, 0, 0, a, b, c], "xyz")[:3, :3]
    Rx = Rotation.from_rotvec([a, 0, 0]).as_matrix()
    Ry = Rotation.from_rotvec([0, b, 0]).as_matrix()
    Rz = Rotation.from_rotvec([0, 0, c]).as_matrix()
    assert np.allclose(R, Rz @ Ry @ Rx, atol=1e-15)
    R_int = frames.transform_from_vector([0, 0, 0, a, b, c], "XYZ")[:3, :3]
    assert np.allclose(R_int, Rx @ Ry @ Rz, atol=1e-15)


def test_single_and_batch_shapes(rng):
    v = rng.normal(size=6)
    assert frames.transform_from_vector(v).shape == (4, 4)
    assert frames.transform_from_vector(v[None]).shape == (1, 4, 4)
    assert frames.vector_from_transform(frames.transform_from_vector(v)).shape == (6,)


def test_invert(rng):
    T = frames.transform_from_vector(rng.normal(size=(20, 6)))
    assert np.allclose(frames.invert(T) @ T, np.eye(4), atol=1e-14)


def test_twist_round_trip_and_first_order(rng):
    xi = rng.normal(scale=0.3, size=(30, 6))
    assert np.allclose(frames.twist_from_transform(frames.twist_transform(xi)), xi, atol=1e-13)
    small = 1e-7 * rng.normal(size=6)
    hat = np.zeros((4, 4))
    hat[:3, :3], hat[:3, 3] = frames.skew(small[3:]), small[:3]
    assert np.allclose(frames.twist_transform(small), np.eye(4) + hat, atol=1e-13)  # paper Eq. 14


def test_adjoint_inverse_matches_finite_motion(rng):
    """A small body twist of {a} seen from {b} (T = T_a_b) is Ad(T^-1) of it."""
    T = frames.transform_from_vector(rng.normal(size=6))
    xi = 1e-7 * rng.normal(size=6)
    moved = frames.twist_transform(xi) @ T
    seen = frames.twist_from_transform(frames.invert(T) @ moved)
    assert np.allclose(seen, frames.adjoint_inverse(T) @ xi, rtol=0, atol=1e-6 * np.abs(xi).max())  # second order: |xi|^2


def test_pose_error_and_scalar_errors(rng):
    T = frames.transform_from_vector(rng.normal(size=(10, 6)))
    xi = rng.normal(scale=0.01, size=(10, 6))
    measured = T @ frames.twist_transform(xi)
    assert np.allclose(frames.pose_error(T, measured), xi, atol=1e-14)
    p, o = frames.position_orientation_errors(T, measured)
    assert np.allclose(p, np.linalg.norm(xi[:, :3], axis=1), atol=1e-14)
    assert np.allclose(o, np.linalg.norm(xi[:, 3:], axis=1), atol=1e-14)


@pytest.mark.parametrize("bad", ["xy", "xxz", "xYz", "abc", "xyzx", 3])
def test_bad_euler_sequence(bad):
    with pytest.raises(ValueError, match="euler sequence"):
        frames.check_euler(bad)


def test_rotvec_from_matrix_matches_scipy_over_all_angles(rng):
    axes = rng.normal(size=(4000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([np.logspace(-12, 0, 1000), rng.uniform(0, np.pi, 2990), np.pi - np.logspace(-9, -1, 10)])
    rv = axes * angles[:, None]
    R = Rotation.from_rotvec(rv).as_matrix()
    got = frames.rotvec_from_matrix(R)
    ref = Rotation.from_matrix(R).as_rotvec()
    assert np.allclose(got, ref, rtol=1e-9, atol=1e-15)
    tiny = angles < 1e-6
    assert np.allclose(np.linalg.norm(got[tiny], axis=1), angles[tiny], rtol=1e-9)
    assert frames.rotvec_from_matrix(np.eye(3)).tolist() == [0.0, 0.0, 0.0]


def test_rigid_fit_recovers_a_planted_transform_single_batch_and_weighted(rng):
    G = frames.make_transform(Rotation.random(4, random_state=3).as_matrix(), rng.normal(size=(4, 3)))
    src = rng.normal(size=(4, 7, 3))
    dst = np.einsum("nij,nkj->nki", G[:, :3, :3], src) + G[:, None, :3, 3]
    assert np.max(np.abs(frames.rigid_fit(src[0], dst[0]) - G[0])) < 1e-12
    assert np.max(np.abs(frames.rigid_fit(src, dst) - G)) < 1e-12
    # a point with weight 0 is ignored, however wrong
    w = np.ones((4, 7))
    w[:, 2] = 0.0
    bad = dst.copy()
    bad[:, 2] += 5.0
    assert np.max(np.abs(frames.rigid_fit(src, bad, w) - G)) < 1e-12
    assert np.max(np.abs(frames.rigid_fit(src, bad) - G)) > 0.1


def test_rigid_fit_is_the_least_squares_fit_and_never_a_reflection(rng):
    src = rng.normal(size=(10, 3))
    dst = src @ np.diag([1.0, 1.0, -1.0]) + rng.normal(0, 0.01, (10, 3))  # a mirror image: no rotation maps it
    G = frames.rigid_fit(src, dst)
    assert np.linalg.det(G[:3, :3]) == pytest.approx(1.0, abs=1e-12)

    def cost(T):
        return np.sum((src @ T[:3, :3].T + T[:3, 3] - dst) ** 2)

    # no small rigid perturbation does better
    for k in range(6):
        for h in (1e-4, -1e-4):
            xi = np.zeros(6)
            xi[k] = h
            assert cost(G @ frames.twist_transform(xi)) > cost(G)


def test_nearest_rotation_is_the_polar_factor(rng):
    R = Rotation.random(5, random_state=7).as_matrix()
    S = np.einsum("nij,njk->nik", rng.normal(size=(5, 3, 3)) * 0.01, np.swapaxes(rng.normal(size=(5, 3, 3)), 1, 2))
    M = R @ (np.eye(3) + S + np.swapaxes(S, 1, 2))  # R times a symmetric positive definite factor
    assert np.max(np.abs(frames.nearest_rotation(M) - R)) < 1e-12


@pytest.mark.parametrize("seq", ["xyz", "zyx", "xzy", "zxz", "xyx", "XYZ", "ZYX", "ZXZ", "YXY"])
def test_euler_matrix_matches_scipy_for_every_kind_of_sequence(seq):
    from scipy.spatial.transform import Rotation

    from hexcal.frames import euler_matrix

    angles = np.random.default_rng(3).uniform(-np.pi, np.pi, size=(500, 3))
    np.testing.assert_allclose(euler_matrix(seq, angles), Rotation.from_euler(seq, angles).as_matrix(), atol=2e-15)
    np.testing.assert_allclose(euler_matrix(seq, angles[0]), Rotation.from_euler(seq, angles[0]).as_matrix(), atol=2e-15)
