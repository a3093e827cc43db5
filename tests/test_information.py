"""The shared information algebra: row weights, the rank split, the pseudo-inverse on the rank and
the Cholesky inverse, against numpy's SVD-based pseudo-inverse on matrices of known rank."""

import numpy as np
import pytest

from hexcal.information import RANK_RTOL, pseudo_inverse, rank_split, sigma_weights, spd_inverse


def normal_matrix(rng, singular_values, P=10):
    """``J^T J`` of a random ``J`` with the given singular values (and orthonormal directions)."""
    V, _ = np.linalg.qr(rng.normal(size=(P, P)))
    s = np.zeros(P)
    s[: len(singular_values)] = singular_values
    return (V * s**2) @ V.T, V


def test_sigma_weights_whiten_position_and_orientation_rows():
    np.testing.assert_allclose(sigma_weights(2e-5, 1e-4), [5e4, 5e4, 5e4, 1e4, 1e4, 1e4], rtol=1e-15)


def test_rank_split_counts_singular_values_above_the_threshold(rng):
    s_true = np.array([3.0, 2.0, 1.0, 0.5, 1e-3, 2e-6, 1e-9])  # 2e-6 / 3 < RANK_RTOL: not counted
    A, _ = normal_matrix(rng, s_true)
    s, V, rank = rank_split(A)
    assert rank == 5
    np.testing.assert_allclose(s[:5], s_true[:5], rtol=1e-9)
    np.testing.assert_allclose(V.T @ V, np.eye(10), atol=1e-12)
    assert rank_split(A, rtol=1e-7)[2] == 6 and RANK_RTOL == 1e-6
    assert rank_split(np.zeros((4, 4)))[2] == 0


def test_pseudo_inverse_on_the_rank_equals_numpys(rng):
    A, _ = normal_matrix(rng, [4.0, 2.0, 1.0, 0.3, 0.1])
    C, rank = pseudo_inverse(A)
    assert rank == 5
    np.testing.assert_allclose(C, np.linalg.pinv(A, rcond=1e-10, hermitian=True), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(A @ C @ A, A, atol=1e-10)


def test_spd_inverse_inverts_full_rank_and_refuses_singular(rng):
    A, _ = normal_matrix(rng, np.linspace(1.0, 3.0, 6), P=6)
    np.testing.assert_allclose(spd_inverse(A) @ A, np.eye(6), atol=1e-12)
    singular, _ = normal_matrix(rng, [1.0, 2.0], P=6)
    singular[0, 0] -= 1.0  # indefinite
    assert spd_inverse(singular) is None


@pytest.mark.parametrize("P", [3, 12])
def test_pseudo_inverse_of_a_full_rank_matrix_is_its_inverse(rng, P):
    A, _ = normal_matrix(rng, np.linspace(1.0, 2.0, P), P=P)
    np.testing.assert_allclose(pseudo_inverse(A)[0], np.linalg.inv(A), rtol=1e-10, atol=1e-12)
