"""The small vector kernels of ``stereovs.geometry.vec`` against numpy's generic forms, and the
row independence that keeps a run's bits the same alone or inside a batch."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stereovs.geometry import vec

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@given(arrays(float, (5, 4, 3), elements=finite), arrays(float, (4, 3), elements=finite))
def test_dot_norm_cross_det_match_numpy(a, b):
    np.testing.assert_array_equal(vec.dot(a, b), np.sum(a * b, axis=-1))  # same order, same bits
    np.testing.assert_allclose(vec.norm(a), np.linalg.norm(a, axis=-1), rtol=1e-15, atol=0)
    np.testing.assert_allclose(vec.cross(a, b), np.cross(a, b), rtol=1e-12, atol=1e-9)
    M = a[:, :3, :]
    np.testing.assert_allclose(vec.det3(M), np.linalg.det(M), rtol=1e-9, atol=1e-6)


@given(arrays(float, (6, 3), elements=st.floats(-1, 1)), arrays(float, (3, 4), elements=st.floats(-2, 2)))
def test_rows_times_is_the_matrix_product(X, M):
    np.testing.assert_allclose(vec.rows_times(X, M), X @ M, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(vec.rows_times(X.reshape(2, 3, 3), M), (X @ M).reshape(2, 3, 4), rtol=1e-14, atol=1e-14)
    wide = np.tile(X, 5)  # k = 15 > ROWS_TIMES_BLOCK: blocks of the inner dimension
    np.testing.assert_allclose(vec.rows_times(wide, np.tile(M, (5, 1))), 5 * (X @ M), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("shape", [(3, 3), (3, 4), (4, 3), (4, 4), (3, 6), (2, 9), (9, 9), (12, 9), (16, 9), (18, 9), (18, 3), (30, 9)])
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_rows_times_a_row_gives_the_same_bits_whatever_the_rows_around_it(shape, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(6000, shape[0])) * 10.0 ** rng.integers(-3, 4)
    M = rng.normal(size=shape)
    ref = vec.rows_times(X, M)
    for n, off in ((1, 0), (1, 17), (2, 5), (3, 0), (5, 1), (7, 3), (64, 11), (999, 1), (5000, 2)):
        np.testing.assert_array_equal(vec.rows_times(X[off:off + n], M), ref[off:off + n])


@given(arrays(float, (6, 3, 3), elements=st.floats(-10, 10)), arrays(float, (6, 3), elements=st.floats(-10, 10)))
def test_symmetric_adjugate_and_solve_match_numpy(X, b):
    A = X @ np.swapaxes(X, -1, -2) + np.eye(3)  # symmetric positive definite, det ≥ 1
    adj, det = vec.sym_adjugate3(A)
    np.testing.assert_allclose(det, np.linalg.det(A), rtol=1e-9)
    np.testing.assert_allclose(adj @ A, det[:, None, None] * np.eye(3), rtol=1e-9, atol=1e-9 * np.abs(det).max())
    x = vec.solve_sym3(A, b)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", A, x), b, rtol=1e-7, atol=1e-7 * (1 + np.abs(b).max()))


def test_finite_values_is_nan_to_num_and_keeps_a_finite_array():
    from stereovs.geometry.vec import finite_values

    x = np.array([[1.0, np.nan, -np.inf], [np.inf, -0.0, 2.5]])
    np.testing.assert_array_equal(finite_values(x), np.nan_to_num(x))
    y = np.arange(6.0).reshape(2, 3)
    assert finite_values(y) is y  # no copy when every value is finite
    assert finite_values([1, 2]).dtype == float
