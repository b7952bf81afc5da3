"""The modal probe's QR basis against numpy.linalg.qr (it calls numpy's private QR steps)."""

from flexbalance.estimation import modal_probe
from flexbalance.estimation.modal_probe import orthonormal_columns
import numpy as np
import pytest


@pytest.mark.parametrize('shape', [(40, 3), (40, 9), (7, 7), (3, 5), (1, 1)])
def test_orthonormal_columns_equal_numpy_qr_to_the_bit(shape):
    rng = np.random.default_rng(shape[0] * 10 + shape[1])
    matrix = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    q = orthonormal_columns(matrix)
    expected, _ = np.linalg.qr(matrix)
    assert q.dtype == expected.dtype and np.array_equal(q, expected)
    # independent of numpy's QR: orthonormal columns spanning the matrix's columns
    k = min(shape)
    np.testing.assert_allclose(q.conj().T @ q, np.eye(k), atol=1e-12)
    np.testing.assert_allclose(q @ (q.conj().T @ matrix[:, :k]), matrix[:, :k], atol=1e-12)


def test_orthonormal_columns_leave_the_input_and_take_real_matrices():
    rng = np.random.default_rng(1)
    matrix = rng.standard_normal((6, 2))
    before = matrix.copy()
    q = orthonormal_columns(matrix)
    assert np.array_equal(matrix, before)
    assert np.array_equal(q, np.linalg.qr(matrix.astype(complex))[0])


def test_orthonormal_columns_of_non_finite_matrices_equal_numpy_qr():
    for bad in (np.nan, np.inf):
        matrix = np.ones((5, 2), dtype=complex)
        matrix[2, 1] = bad
        np.testing.assert_array_equal(orthonormal_columns(matrix), np.linalg.qr(matrix)[0])


def test_another_numpy_gets_its_public_qr(monkeypatch):
    """Without numpy 2's private QR steps the basis is numpy.linalg.qr's own Q."""
    rng = np.random.default_rng(4)
    matrix = rng.standard_normal((30, 5)) + 1j * rng.standard_normal((30, 5))
    fast = orthonormal_columns(matrix)
    monkeypatch.setattr(modal_probe, '_umath_linalg', None)
    assert np.array_equal(orthonormal_columns(matrix), fast)
