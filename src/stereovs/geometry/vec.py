"""Small vector kernels for ``(..., 3)`` arrays, faster than their numpy generics on many small vectors."""

from __future__ import annotations

import numpy as np


def cross(a, b) -> np.ndarray:
    """Cross product of ``(..., 3)`` arrays (broadcast)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def finite_values(x) -> np.ndarray:
    """``np.nan_to_num(x)`` as a float array, without its copy when every value is already finite."""
    x = np.asarray(x, float)
    return x if np.isfinite(x).all() else np.nan_to_num(x)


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


#: widest inner dimension given to one BLAS product by :func:`rows_times`
ROWS_TIMES_BLOCK = 12
#: rows are padded to a multiple of this (and at least this many) before the BLAS product
ROWS_TIMES_ROW_MULTIPLE = 8


def rows_times(X, M) -> np.ndarray:
    """``X @ M`` for points or lines ``X (..., k)`` and one matrix ``M (k, m)``, as a single
    matrix product over all the rows (one BLAS call: ~20× faster than a batched product or a
    broadcast over a short last axis).

    A row's result must not depend on the rows around it, so that a run gives the same bits
    alone or inside a batch. OpenBLAS (0.3.31 measured) does not promise that: its micro-kernels
    work on blocks of rows and hand the rows left over to other kernels whose accumulation
    differs — a single row on an Intel (Haswell) core, every odd row count from an inner
    dimension of 9 on an AMD EPYC (Zen) core — and from k = 16 the accumulation changes with
    the number of rows. So the rows are padded with zeros to a multiple of
    :data:`ROWS_TIMES_ROW_MULTIPLE` (at least that many), and a wider ``k`` is cut into blocks
    of :data:`ROWS_TIMES_BLOCK` whose products are added in a fixed order.
    ``tests/geometry/test_vec.py`` checks the row independence on the machine that runs the
    tests.
    """
    X = np.asarray(X, dtype=float)
    M = np.asarray(M, dtype=float)
    k = X.shape[-1]
    flat = X.reshape(-1, k)
    rows = flat.shape[0]
    pad = max(ROWS_TIMES_ROW_MULTIPLE - rows, (-rows) % ROWS_TIMES_ROW_MULTIPLE)
    if pad:
        flat = np.concatenate([flat, np.zeros((pad, k))])
    out = flat[:, :ROWS_TIMES_BLOCK] @ M[:ROWS_TIMES_BLOCK]
    for j in range(ROWS_TIMES_BLOCK, k, ROWS_TIMES_BLOCK):
        out += flat[:, j:j + ROWS_TIMES_BLOCK] @ M[j:j + ROWS_TIMES_BLOCK]
    return out[:rows].reshape(X.shape[:-1] + (M.shape[-1],))


def sym_cofactors3(a00, a01, a02, a11, a12, a22):
    """The six cofactors ``(c00, c01, c02, c11, c12, c22)`` and the determinant of symmetric
    3×3 matrices given by the arrays of their upper triangle."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return (c00, c01, c02, c11, c12, c22), a00 * c00 + a01 * c01 + a02 * c02


def sym_adjugate3(A) -> tuple[np.ndarray, np.ndarray]:
    """Adjugate ``(..., 3, 3)`` and determinant ``(...)`` of symmetric 3×3 matrices, from their
    upper triangle (:func:`sym_cofactors3`: no stacking, no cross products)."""
    (c00, c01, c02, c11, c12, c22), det = sym_cofactors3(A[..., 0, 0], A[..., 0, 1], A[..., 0, 2],
                                                         A[..., 1, 1], A[..., 1, 2], A[..., 2, 2])
    adj = np.empty(np.shape(A))
    adj[..., 0, 0] = c00
    adj[..., 0, 1] = adj[..., 1, 0] = c01
    adj[..., 0, 2] = adj[..., 2, 0] = c02
    adj[..., 1, 1] = c11
    adj[..., 1, 2] = adj[..., 2, 1] = c12
    adj[..., 2, 2] = c22
    return adj, det


def solve_sym3(A, b) -> np.ndarray:
    """Solve ``A x = b`` for symmetric ``(..., 3, 3)`` matrices (read from the upper triangle)
    by Cramer's rule (A well conditioned)."""
    return solve_adjugate3(*sym_adjugate3(A), b)


def solve_adjugate3(adj, det, b) -> np.ndarray:
    """``x = adj b / det`` for 3×3 adjugates ``(..., 3, 3)`` and determinants ``(...)`` (broadcast
    against ``b (..., 3)``): :func:`solve_sym3` once the adjugate is known, e.g. for a matrix
    shared by a whole batch."""
    x = np.empty(np.broadcast_shapes(np.shape(b), np.shape(det) + (3,)))
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    for i in range(3):
        np.divide(adj[..., i, 0] * b0 + adj[..., i, 1] * b1 + adj[..., i, 2] * b2, det, out=x[..., i])
    return x
