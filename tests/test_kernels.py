"""The batched 6x6 primitives against numpy and scipy: the LU solve (both its paths) and the
transposed solve from the same factors, the determinant sign, singular matrices, the exponential
map; per-pose geometry in the Newton solver."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexcal.kernels import lu_factor6, lu_solve6, rodrigues
from hexcal.kinematics import forward_kinematics, joint_lengths, kinematic_jacobian, solve_platform
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.workspace import Box


def entry_major(x):
    return np.ascontiguousarray(np.moveaxis(x, 0, -1))


def backward_error(M, X, B):
    return np.abs(M @ X - B).max(axis=(1, 2)) / (np.abs(M).max(axis=(1, 2)) * np.abs(X).max(axis=(1, 2)))


def test_lu_solve6_solves_and_signs_like_numpy(rng):
    M = rng.normal(size=(500, 6, 6))
    B = rng.normal(size=(500, 6, 3))
    X, ok, sign = lu_solve6(entry_major(M), entry_major(B))
    X = np.moveaxis(X, -1, 0)
    assert ok.all()
    np.testing.assert_allclose(X, np.linalg.solve(M, B), rtol=1e-8, atol=1e-10)
    assert backward_error(M, X, B).max() < 1e-15
    np.testing.assert_array_equal(sign, np.sign(np.linalg.det(M)))


def test_each_solve_is_independent_of_its_batch(rng):
    """The same matrix alone or among others gives the same bits (forward kinematics of a pose
    must not depend on the poses it is batched with)."""
    m = precision_hexapod()
    P = Box(0.01, 0.05).random(m, 300, np.random.default_rng(4))
    M = kinematic_jacobian(m, P)
    b = rng.normal(size=(300, 6, 1))
    X, ok, sign = lu_solve6(entry_major(M), entry_major(b))
    assert ok.all()
    for k in (0, 17, 299):
        Xk, _, sk = lu_solve6(entry_major(M[k:k + 1]), entry_major(b[k:k + 1]))
        assert np.array_equal(Xk[..., 0], X[..., k]) and sk[0] == sign[k]


def test_lu_solve6_refuses_singular_and_non_finite_matrices(rng):
    M = rng.normal(size=(4, 6, 6))
    M[0, 5] = M[0, 0] + M[0, 1]
    M[1] = 0.0
    M[2, 3, 3] = np.nan
    _, ok, _ = lu_solve6(entry_major(M), entry_major(rng.normal(size=(4, 6, 1))))
    assert ok.tolist() == [False, False, False, True]


def test_rodrigues_matches_scipy(rng):
    w = rng.normal(size=(3, 50))
    w[:, 0] = 0.0
    w[:, 1] *= 1e-10
    w[:, 2] *= 3.0
    np.testing.assert_allclose(np.moveaxis(rodrigues(w), -1, 0), Rotation.from_rotvec(w.T).as_matrix(), atol=2e-16)


def test_per_pose_geometry_equals_one_machine_at_a_time(rng):
    """Monte Carlo solves many machines at once: each (machine, pose) pair as if alone."""
    m = docking_simulator()
    P = Box(0.2, 0.1).random(m, 6, rng)
    base = m.base_joints + rng.normal(scale=1e-3, size=(6, 6, 3))
    plat = m.platform_joints + rng.normal(scale=1e-3, size=(6, 6, 3))
    L = joint_lengths(m, P)
    R, t, conv, _, _ = solve_platform(base, plat, L, m.home[:3, :3], m.home[:3, 3])
    assert conv.all()
    for k in range(6):
        Rk, tk, ck, _, _ = solve_platform(base[k], plat[k], L[k:k + 1], m.home[:3, :3], m.home[:3, 3])
        assert ck[0]
        np.testing.assert_allclose(R[k], Rk[0], atol=1e-14)
        np.testing.assert_allclose(t[k], tk[0], atol=1e-14)
        legs = np.einsum("ij,kj->ki", Rk[0], plat[k]) + tk[0] - base[k]
        np.testing.assert_allclose(np.linalg.norm(legs, axis=1), L[k], atol=1e-12)


@pytest.mark.parametrize("bad", [0, 3])
def test_a_nan_leg_length_is_never_converged(bad):
    m = docking_simulator()
    q = np.tile(m.home_lengths, (3, 1))
    q[1, bad] = np.nan
    q[2, bad] = np.inf
    fk = forward_kinematics(m, q)
    assert fk.converged.tolist() == [True, False, False]
    assert np.isnan(fk.poses[1:]).all() and np.isinf(fk.residual[1:]).all()


def test_lu_solve6_row_swaps_of_the_whole_batch_and_of_some_matrices(rng):
    """The two ways a row swap is made (every matrix of the batch pivots on the same row: the rows
    trade names; some do: their entries trade bits) give what each matrix gives alone, and solve."""
    base = rng.normal(size=(6, 6))
    same = base + 1e-6 * rng.normal(size=(40, 6, 6))  # one pivot order for all
    mixed = rng.normal(size=(40, 6, 6))  # pivot orders differ
    ties = rng.integers(-3, 4, size=(400, 6, 6)).astype(float)  # equal candidates for the pivot
    ties = ties[np.abs(np.linalg.det(ties)) > 1.0][:40]
    for M in (same, mixed, ties):
        b = rng.normal(size=(40, 6, 2))
        X, ok, sign = lu_solve6(entry_major(M), entry_major(b))
        assert ok.all()
        np.testing.assert_array_equal(sign, np.sign(np.linalg.det(M)))
        assert backward_error(M, np.moveaxis(X, -1, 0), b).max() < 1e-15
        for k in (0, 13, 39):
            Xk, _, sk = lu_solve6(entry_major(M[k:k + 1]), entry_major(b[k:k + 1]))
            assert np.array_equal(Xk[..., 0], X[..., k]) and sk[0] == sign[k]


def test_the_factors_solve_the_transposed_system(rng):
    """``M^T X = B`` from the factors of ``M`` (what the leg statics share with Newton's step):
    backward stable like the solve, whatever the pivot orders, and each matrix independent of
    its batch."""
    for M in (rng.normal(size=(200, 6, 6)), rng.normal(size=(6, 6)) + 1e-6 * rng.normal(size=(200, 6, 6))):
        b = rng.normal(size=(200, 6, 2))
        lu = lu_factor6(entry_major(M))
        X = np.moveaxis(lu.solve_transposed(entry_major(b)), -1, 0)
        assert lu.ok.all()
        np.testing.assert_allclose(X, np.linalg.solve(np.swapaxes(M, 1, 2), b), rtol=1e-8, atol=1e-10)
        assert backward_error(np.swapaxes(M, 1, 2), X, b).max() < 1e-15
        for k in (0, 77, 199):
            Xk = lu_factor6(entry_major(M[k:k + 1])).solve_transposed(entry_major(b[k:k + 1]))
            assert np.array_equal(Xk[..., 0], np.moveaxis(X, 0, -1)[..., k])


def test_for_blocks_keeps_the_order_of_the_blocks_and_passes_errors():
    from hexcal.kernels import for_blocks

    parts = for_blocks(10_000, lambda b: (b.start, b.stop), block=1000)
    assert parts == [(s, s + 1000) for s in range(0, 10_000, 1000)]

    def fail(b):
        if b.start == 3000:
            raise ValueError("block 3")
        return b.start

    with pytest.raises(ValueError, match="block 3"):
        for_blocks(10_000, fail, block=1000)
