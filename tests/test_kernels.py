"""The compiled 6x6 primitives against numpy: LU solve, inverse, determinant sign, products,
adjoints, one kinematic Jacobian row and Newton's method for one pose."""

import numpy as np
import pytest

from hexcal.frames import adjoint_inverse, make_transform
from hexcal.kernels import (
    adjoint_inverse6,
    det_sign,
    fk_one,
    invert6,
    leg_row,
    lu6,
    lu6_solve,
    matmul6,
)
from hexcal.kinematics import forward_kinematics, joint_lengths, kinematic_jacobian
from hexcal.model import docking_simulator
from hexcal.workspace import Box


def test_lu6_solves_inverts_and_signs_like_numpy(rng):
    for _ in range(20):
        A = rng.normal(size=(6, 6))
        b = rng.normal(size=6)
        LU, perm, x = A.copy(), np.empty(6, dtype=np.int64), np.empty(6)
        assert lu6(LU, perm)
        lu6_solve(LU, perm, b, x)
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)
        assert det_sign(LU, perm) == np.sign(np.linalg.det(A))
        inv = np.empty((6, 6))
        assert invert6(A.copy(), inv, np.empty(6, dtype=np.int64), np.empty(6), np.empty(6))
        np.testing.assert_allclose(inv @ A, np.eye(6), atol=1e-10)


def test_lu6_refuses_a_singular_matrix(rng):
    A = rng.normal(size=(6, 6))
    A[5] = A[0] + A[1]
    assert not lu6(A.copy(), np.empty(6, dtype=np.int64))
    assert not lu6(np.zeros((6, 6)), np.empty(6, dtype=np.int64))


def test_matmul6_and_adjoint_inverse6_match_numpy(rng):
    A, B, out = rng.normal(size=(6, 6)), rng.normal(size=(6, 6)), np.empty((6, 6))
    matmul6(A, B, out)
    np.testing.assert_allclose(out, A @ B, rtol=1e-14, atol=1e-14)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    p = rng.normal(size=3)
    adjoint_inverse6(R, p, out)
    np.testing.assert_allclose(out, adjoint_inverse(make_transform(R, p)), atol=1e-14)


def test_leg_rows_and_one_pose_forward_kinematics():
    m = docking_simulator()
    T = Box(0.3, 0.1).random(m, 5, np.random.default_rng(2))
    for P in T:
        R, t = P[:3, :3].copy(), P[:3, 3].copy()
        M = np.empty((6, 6))
        L = [leg_row(m.base_joints, m.platform_joints, R, t, i, M)[0] for i in range(6)]
        np.testing.assert_allclose(L, joint_lengths(m, P[None])[0], rtol=1e-14)
        np.testing.assert_allclose(M, kinematic_jacobian(m, P[None])[0], atol=1e-13)
        # Newton from home reaches the pose of these leg lengths
        R0, t0 = m.home[:3, :3].copy(), m.home[:3, 3].copy()
        ok, it, worst = fk_one(m.base_joints, m.platform_joints, np.array(L), R0, t0, 1e-12, 30, np.empty((6, 6)),
                               np.empty(6), np.empty(6), np.empty(6, dtype=np.int64))
        assert ok and worst <= 1e-12 and it <= 10
        np.testing.assert_allclose(R0, R, atol=1e-12)
        np.testing.assert_allclose(t0, t, atol=1e-12)


@pytest.mark.parametrize("bad", [0, 3])
def test_a_nan_leg_length_is_never_converged(bad):
    m = docking_simulator()
    lengths = m.home_lengths.copy()
    lengths[bad] = np.nan
    R0, t0 = m.home[:3, :3].copy(), m.home[:3, 3].copy()
    ok, _, _ = fk_one(m.base_joints, m.platform_joints, lengths, R0, t0, 1e-12, 30, np.empty((6, 6)), np.empty(6),
                      np.empty(6), np.empty(6, dtype=np.int64))
    assert not ok
    q = np.tile(m.home_lengths, (2, 1))
    q[1, bad] = np.nan
    assert forward_kinematics(m, q).converged.tolist() == [True, False]
