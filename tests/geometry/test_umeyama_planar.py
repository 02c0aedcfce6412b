"""``umeyama_rotation(C, M)`` with a singular ``M`` (two lines, or all directions in one plane):
Newton's method from the start of ``pose._planar_start`` (the plane's normal added on both
sides) instead of the SVD. Checked against the SVD solution computed here independently,
for consistent and noisy lines, reflections and degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.geometry import pose, so3
from tests.geometry.strategies import rotvecs, vec3


def _svd_rotation(C):
    """The maximiser of tr(Rᵀ C) over SO(3) by the SVD (Umeyama 1991), written here."""
    U, _, Vt = np.linalg.svd(C)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    D = np.ones(C.shape[:-2] + (3,))
    D[..., 2] = np.where(d == 0, 1.0, d)
    return (U * D[..., None, :]) @ Vt


def _sums(v_ref, v_cur):
    """C = Σ v_ref v_curᵀ and M = Σ v_cur v_curᵀ over the lines (axis -2)."""
    return np.swapaxes(v_ref, -1, -2) @ v_cur, np.swapaxes(v_cur, -1, -2) @ v_cur


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


class _CountSVD:
    """Counts the matrices that reach numpy's SVD."""

    def __init__(self, monkeypatch):
        self.matrices = 0
        real = np.linalg.svd

        def svd(a, *args, **kwargs):
            self.matrices += int(np.prod(np.shape(a)[:-2]))
            return real(a, *args, **kwargs)

        monkeypatch.setattr(np.linalg, "svd", svd)


@settings(max_examples=60, deadline=None)
@given(rotvecs(), vec3, vec3, st.floats(0.05, np.pi - 0.05))
def test_two_consistent_lines_give_the_rotation_and_the_svd_solution(rv, a, b, angle):
    """Two lines at an angle of 3°–177°: the rotation itself, and the SVD's answer to ~1e-12."""
    e1 = _unit(a) if np.linalg.norm(a) > 1e-3 else np.array([1.0, 0.0, 0.0])
    n = np.cross(e1, b)
    if np.linalg.norm(n) < 1e-3:
        n = np.cross(e1, [0.3, -0.5, 0.8])
    e2 = _unit(np.cross(_unit(n), e1))
    v_cur = np.stack([e1, np.cos(angle) * e1 + np.sin(angle) * e2])
    R = so3.exp(rv)
    C, M = _sums(v_cur @ R.T, v_cur)
    X = pose.umeyama_rotation(C[None], M[None])[0]
    np.testing.assert_allclose(X, R, atol=1e-11)
    np.testing.assert_allclose(X, _svd_rotation(C), atol=1e-11)


@pytest.mark.parametrize("n_lines", [2, 3, 5])
@pytest.mark.parametrize("noise", [0.0, 1e-3, 0.1])
def test_planar_directions_without_the_svd(monkeypatch, n_lines, noise):
    """Coplanar current directions (M of rank 2), the reference ones rotated and perturbed
    (noise moves them out of the plane: C has rank 3, M stays singular): the SVD solution, and
    the SVD is not called unless the lines are nearly parallel (or very noisy)."""
    rng = np.random.default_rng(n_lines)
    B = 400
    normal = _unit(rng.normal(size=(B, 1, 3)))
    v_cur = rng.normal(size=(B, n_lines, 3))
    v_cur = _unit(v_cur - np.sum(v_cur * normal, axis=-1, keepdims=True) * normal)
    R = so3.exp(rng.normal(size=(B, 3)))
    v_ref = v_cur @ np.swapaxes(R, -1, -2) + noise * rng.normal(size=v_cur.shape)
    C, M = _sums(v_ref, v_cur)
    assert np.all(np.abs(np.linalg.det(M)) < 1e-12)
    X = pose.umeyama_rotation(C, M)
    want = _svd_rotation(C)
    # the rotation about a direction of small singular value is as well determined as that value
    # lets it be: compare where the second singular value is not tiny (lines > 0.06° apart)
    s = np.linalg.svd(C, compute_uv=False)
    clear = s[:, 1] > 1e-3 * s[:, 0]
    assert clear.sum() > 0.9 * B
    svd = _CountSVD(monkeypatch)
    np.testing.assert_array_equal(pose.umeyama_rotation(C[clear], M[clear]), X[clear])
    reached_svd = svd.matrices
    monkeypatch.undo()
    np.testing.assert_allclose(X[clear], want[clear], atol=1e-11)
    assert so3.is_rotation(X, 1e-12).all()
    if noise == 0.0:
        np.testing.assert_allclose(X[clear], R[clear], atol=1e-11)
    if noise <= 1e-3:
        assert reached_svd == 0
    else:  # 6° of noise on lines a few degrees apart: the start can be 40° off, Newton may fail
        assert reached_svd <= 0.03 * clear.sum()


def test_planar_reflection_case():
    """C = Q M with Q a reflection (det −1) and M of rank 2: the best rotation is Q followed by
    the reflection in the plane, ``Q (I − 2 n nᵀ)``, with n the plane's normal."""
    rng = np.random.default_rng(3)
    B = 200
    v_cur = _unit(rng.normal(size=(B, 2, 3)))
    n = _unit(np.cross(v_cur[:, 0], v_cur[:, 1]))
    Q = so3.exp(rng.normal(size=(B, 3))) @ np.diag([1.0, 1.0, -1.0])
    C = Q @ (np.swapaxes(v_cur, -1, -2) @ v_cur)
    M = np.swapaxes(v_cur, -1, -2) @ v_cur
    X = pose.umeyama_rotation(C, M)
    want = Q @ (np.eye(3) - 2.0 * n[:, :, None] * n[:, None, :])
    s = np.linalg.svd(C, compute_uv=False)
    clear = s[:, 1] > 1e-3 * s[:, 0]
    np.testing.assert_allclose(X[clear], want[clear], atol=1e-11)
    np.testing.assert_allclose(X, _svd_rotation(C), atol=1e-9)
    assert np.all(np.linalg.det(X) > 0)


def test_degenerate_inputs_go_to_the_svd(monkeypatch):
    """Parallel directions (M of rank 1), one line, C = 0, M = 0: the SVD's answer (the only one
    defined), bit for bit, and those matrices (and only those) reach the SVD."""
    rng = np.random.default_rng(5)
    R = so3.exp(rng.normal(size=(4, 3)))
    d = _unit(rng.normal(size=(4, 3)))
    v_cur = np.stack([d, -d, d], axis=1)  # parallel lines (unoriented: both signs)
    C, M = _sums(v_cur @ np.swapaxes(R, -1, -2), v_cur)
    C = np.concatenate([C, np.zeros((1, 3, 3)), rng.normal(size=(1, 3, 3))])
    M = np.concatenate([M, M[:1], np.zeros((1, 3, 3))])
    svd = _CountSVD(monkeypatch)
    X = pose.umeyama_rotation(C, M)
    assert svd.matrices == C.shape[0]
    monkeypatch.undo()
    np.testing.assert_array_equal(X, _svd_rotation(C))


def test_a_matrix_gets_the_same_bits_alone_or_in_any_batch():
    """Regular, planar, noisy and degenerate problems mixed in one batch: each matrix's rotation
    is the one it gets alone (each stops on its own; the planar start is computed per matrix)."""
    rng = np.random.default_rng(8)
    B = 60
    R = so3.exp(rng.normal(size=(B, 3)))
    v_cur = _unit(rng.normal(size=(B, 3, 3)))
    v_cur[: B // 3, 2] = _unit(v_cur[: B // 3, 0] + v_cur[: B // 3, 1])  # coplanar
    v_cur[B // 3 : B // 3 + 5, 1:] = v_cur[B // 3 : B // 3 + 5, :1]  # parallel
    v_ref = v_cur @ np.swapaxes(R, -1, -2) + 0.01 * rng.normal(size=v_cur.shape) * (np.arange(B) % 2)[:, None, None]
    C, M = _sums(v_ref, v_cur)
    X = pose.umeyama_rotation(C, M)
    for i in range(B):
        np.testing.assert_array_equal(pose.umeyama_rotation(C[i : i + 1], M[i : i + 1])[0], X[i])
    planar = np.arange(B) < B // 3
    np.testing.assert_array_equal(pose.umeyama_rotation(C[planar], M[planar]), X[planar])
    np.testing.assert_array_equal(pose.umeyama_rotation(C[~planar], M[~planar]), X[~planar])
    # leading batch dimensions: the same bits
    np.testing.assert_array_equal(pose.umeyama_rotation(C.reshape(3, 20, 3, 3), M.reshape(3, 20, 3, 3)), X.reshape(3, 20, 3, 3))
    np.testing.assert_allclose(X, _svd_rotation(C), atol=1e-9)


@pytest.mark.parametrize("n", [1, 2, 3, 8, 9, 20])
def test_outer_sum_is_the_symmetric_sum_of_outer_products(n):
    """``M = Σ w v vᵀ`` entry by entry (≤ 8 lines) or by one product (more), exactly symmetric,
    against einsum; unit weights give the bits of ``a = v``."""
    rng = np.random.default_rng(n)
    v = rng.normal(size=(7, n, 3))
    w = rng.uniform(0.0, 2.0, size=(7, n, 1))
    M = pose._outer_sum(w * v, v)
    np.testing.assert_allclose(M, np.einsum("bk,bki,bkj->bij", w[..., 0], v, v), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    np.testing.assert_array_equal(pose._outer_sum(1.0 * v, v), pose._outer_sum(v, v))


def test_spread_is_the_second_invariant_formula():
    rng = np.random.default_rng(9)
    v = rng.normal(size=(50, 3, 3))
    M = np.einsum("bki,bkj->bij", v, v)
    tr = np.trace(M, axis1=-2, axis2=-1)
    c2 = 0.5 * (tr**2 - np.sum(M * M, axis=(-1, -2)))
    np.testing.assert_allclose(pose._spread(M), 2.0 * np.sqrt(c2) / tr, rtol=1e-12)
    # two lines at angle φ: the spread is sin φ
    phi = rng.uniform(0.1, 3.0, 20)
    two = np.stack([np.tile([1.0, 0.0, 0.0], (20, 1)), np.stack([np.cos(phi), np.sin(phi), 0 * phi], -1)], 1)
    np.testing.assert_allclose(pose._spread(np.einsum("bki,bkj->bij", two, two)), np.sin(phi), atol=1e-12)


def test_hessian_test_by_components_is_the_matrix_test():
    """The certificate's Hessian test on the nine entries gives the matrix version's answers
    (which tests/geometry/test_pose.py checks against the eigenvalues)."""
    A = np.random.default_rng(12).normal(size=(3000, 3, 3))
    parts = pose._hessian_positive_parts(*(A[:, i, j] for i in range(3) for j in range(3)))
    np.testing.assert_array_equal(parts, pose._hessian_positive(A))
    assert 0 < parts.sum() < parts.size
