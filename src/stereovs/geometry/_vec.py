"""Small vector kernels for ``(..., 3)`` arrays, faster than their numpy generics on many small vectors."""

from __future__ import annotations

import numpy as np


def cross(a, b) -> np.ndarray:
    """Cross product of ``(..., 3)`` arrays (broadcast)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def dot(a, b) -> np.ndarray:
    """Dot product over the last axis of ``(..., 3)`` arrays (broadcast).

    Written out by components: ``np.sum(a * b, axis=-1)`` reduces along a 3-long axis and is
    about 6× slower on large batches; the summation order is the same, so are the bits.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm(a) -> np.ndarray:
    """Euclidean norm over the last axis of ``(..., 3)`` arrays."""
    return np.sqrt(dot(a, a))


def det3(M) -> np.ndarray:
    """Determinants of ``(..., 3, 3)`` matrices (triple product of the rows)."""
    return dot(M[..., 0, :], cross(M[..., 1, :], M[..., 2, :]))


def solve3(A, b) -> np.ndarray:
    """Solve ``A x = b`` for ``(..., 3, 3)`` matrices by Cramer's rule (A well conditioned)."""
    c0 = cross(A[..., 1, :], A[..., 2, :])
    c1 = cross(A[..., 2, :], A[..., 0, :])
    c2 = cross(A[..., 0, :], A[..., 1, :])
    det = np.sum(A[..., 0, :] * c0, axis=-1)
    # inverse = [c0 c1 c2] / det (columns), since A · [c0 c1 c2] = det · I
    return (c0 * b[..., 0:1] + c1 * b[..., 1:2] + c2 * b[..., 2:3]) / det[..., None]


#: widest inner dimension given to one BLAS product by :func:`rows_times`
ROWS_TIMES_BLOCK = 12


def rows_times(X, M) -> np.ndarray:
    """``X @ M`` for points or lines ``X (..., k)`` and one matrix ``M (k, m)``, as a single
    matrix product over all the rows (one BLAS call: ~20× faster than a batched product or a
    broadcast over a short last axis).

    A row's result must not depend on the rows around it, so that a run gives the same bits
    alone or inside a batch. BLAS (OpenBLAS 0.3.31 measured) keeps that for an inner dimension
    up to 15 whatever the number of rows, except that a single row goes to another kernel
    (gemv) and that from k = 16 the accumulation changes with the number of rows. So a single
    row is padded to two, and a wider ``k`` is cut into blocks of :data:`ROWS_TIMES_BLOCK`
    whose products are added in a fixed order. ``tests/geometry/test_vec.py`` checks the
    row independence on the machine that runs the tests.
    """
    X = np.asarray(X, dtype=float)
    M = np.asarray(M, dtype=float)
    k = X.shape[-1]
    flat = X.reshape(-1, k)
    rows = flat.shape[0]
    if rows == 1:
        flat = np.concatenate([flat, flat])
    out = flat[:, :ROWS_TIMES_BLOCK] @ M[:ROWS_TIMES_BLOCK]
    for j in range(ROWS_TIMES_BLOCK, k, ROWS_TIMES_BLOCK):
        out += flat[:, j:j + ROWS_TIMES_BLOCK] @ M[j:j + ROWS_TIMES_BLOCK]
    return out[:rows].reshape(X.shape[:-1] + (M.shape[-1],))
