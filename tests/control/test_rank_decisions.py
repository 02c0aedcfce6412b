"""The cheap conditioning decisions give exactly the decisions of the decompositions they replace."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from stereovs.control import rank_decisions as rd
from stereovs.control.plucker_tasks import rotation_from_directions
from stereovs.control.svs_sequential import direction_rank, direction_rank_at_most
from stereovs.features import svs_state as svs

seeds = st.integers(0, 2**32 - 1)


def _rotations(rng, n):
    Q, R = np.linalg.qr(rng.standard_normal((n, 3, 3)))
    return Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, None, :]


def _straddling_ratios(rng, n, threshold):
    """Ratios at, just around and far from ``threshold`` (relative offsets 10⁻¹⁵ … 10)."""
    off = rng.choice([0.0, 1e-15, 1e-12, 1e-9, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 0.1, 1.0, 10.0], n)
    return np.clip(threshold * (1.0 + rng.choice([-1.0, 1.0], n) * off), 0.0, 1.0)


def _matrices_with_singular_values(rng, n, p, ratio, middle):
    """``A (n, p, 3) = U diag(σ) Vᵀ`` with ``σ = s (1, middle, ratio)`` (any scale s)."""
    U = np.linalg.qr(rng.standard_normal((n, p, 3)))[0]
    V = _rotations(rng, n)
    s = np.exp(rng.uniform(-5, 5, n))[:, None]
    sig = s * np.stack([np.ones(n), middle, ratio], axis=1)
    return np.einsum("bpk,bk,bjk->bpj", U, sig, V)


@given(seeds, st.sampled_from([3, 4, 9]), st.sampled_from([1e-4, 1e-3, 1e-6, 0.3]))
def test_rank_decision_equals_the_svd_rule_across_the_threshold(seed, p, tol):
    rng = np.random.default_rng(seed)
    n = 400
    ratio = _straddling_ratios(rng, n, tol)
    # middle singular value: generic, close to the largest, or close to the smallest (nearly rank 1)
    middle = rng.choice([0.5, 1.0 - 1e-9, 1.0], n) * np.where(rng.random(n) < 0.3, ratio * (1 + 1e-9), 1.0)
    middle = np.maximum(middle, ratio)
    A = _matrices_with_singular_values(rng, n, p, ratio, middle)
    A[:5] = 0.0  # zero matrices (all lines invalid)
    A[5, 0, 0] = np.nan  # not finite: rank_ratio counts it as 0
    expected = svs.rank_ratio(A) <= tol
    np.testing.assert_array_equal(rd.rank_ratio_at_most(A, tol, svs.rank_ratio), expected)


@given(seeds)
def test_rank_decision_mostly_without_the_svd(seed):
    """Away from the threshold the closed form decides alone (the SVD sees only the band)."""
    rng = np.random.default_rng(seed)
    n = 300
    ratio = np.where(rng.random(n) < 0.5, 1e-4 * 10.0 ** rng.uniform(-3, -0.01, n), 1e-4 * 10.0 ** rng.uniform(0.01, 3, n))
    A = _matrices_with_singular_values(rng, n, 9, ratio, np.full(n, 0.5))
    calls = []

    def exact(a):
        calls.append(a.shape[0])
        return svs.rank_ratio(a)

    np.testing.assert_array_equal(rd.rank_ratio_at_most(A, 1e-4, exact), svs.rank_ratio(A) <= 1e-4)
    assert sum(calls) == 0


def test_rank_decision_of_other_shapes_goes_to_the_svd():
    A = np.random.default_rng(0).standard_normal((7, 2, 3))  # fewer rows than columns
    np.testing.assert_array_equal(rd.rank_ratio_at_most(A, 1e-4, svs.rank_ratio), svs.rank_ratio(A) <= 1e-4)
    assert rd.rank_ratio_at_most(A, 1e-4, svs.rank_ratio).all()


@given(seeds, st.sampled_from([1e-6, 1e-4, 1e-9]))
def test_eigenvalue_decision_equals_eigvalsh_rule_across_the_threshold(seed, rcond):
    rng = np.random.default_rng(seed)
    n = 400
    ratio = _straddling_ratios(rng, n, rcond)
    ratio = np.where(rng.random(n) < 0.1, -ratio, ratio)  # a few indefinite matrices
    mid = np.where(rng.random(n) < 0.3, 1.0, rng.uniform(0.0, 1.0, n))
    scale = np.exp(rng.uniform(-5, 5, n))
    lam = scale[:, None] * np.stack([np.maximum(ratio, np.minimum(mid, 1.0)), np.ones(n), ratio], axis=1)
    Q = _rotations(rng, n)
    M = np.einsum("bij,bj,bkj->bik", Q, lam, Q)
    M = 0.5 * (M + M.transpose(0, 2, 1))
    M[:3] = 0.0
    ev = np.linalg.eigvalsh(M)
    expected = ev[:, 0] <= rcond * np.maximum(ev[:, 2], 1e-300)
    np.testing.assert_array_equal(rd.eigvalsh_singular(M, rcond), expected)


@given(seeds)
def test_largest_eigenvalue_matches_eigvalsh(seed):
    rng = np.random.default_rng(seed)
    n = 500
    kind = rng.integers(0, 4, n)
    lam = rng.standard_normal((n, 3))
    lam[kind == 1, 1] = lam[kind == 1, 0] * (1 + 1e-12)  # a double eigenvalue
    lam[kind == 2] = lam[kind == 2, :1]  # a multiple of the identity
    lam[kind == 3, 1:] = 1e-9 * lam[kind == 3, 1:]  # nearly rank 1
    Q = _rotations(rng, n)
    M = np.einsum("bij,bj,bkj->bik", Q, lam, Q)
    M = 0.5 * (M + M.transpose(0, 2, 1))
    ev = np.linalg.eigvalsh(M)
    lmin, lmax = rd.sym3_eig_extremes(M[:, 0, 0], M[:, 0, 1], M[:, 0, 2], M[:, 1, 1], M[:, 1, 2], M[:, 2, 2])
    scale = np.max(np.abs(ev), axis=1)
    assert np.all(np.abs(lmax - ev[:, 2]) <= 1e-7 * scale)
    assert np.all(np.abs(lmin - ev[:, 0]) <= 1e-7 * scale)


@given(seeds)
def test_direction_rank_decision_near_parallel_lines(seed):
    """svs: the stacked [v_i]× of lines turned by angles straddling the rank tolerance."""
    rng = np.random.default_rng(seed)
    B, n = 300, 3
    v0 = rng.standard_normal((B, 1, 3))
    v0 /= np.linalg.norm(v0, axis=-1, keepdims=True)
    ang = 10.0 ** rng.uniform(-6, -2, (B, 1, 1)) * rng.choice([0.0, 1.0], (B, n, 1))
    d = rng.standard_normal((B, n, 3))
    v = v0 + ang * d
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    ok = rng.random((B, n)) < 0.9
    ok[:4] = False
    tol = 1e-4
    np.testing.assert_array_equal(direction_rank_at_most(v, ok, tol), direction_rank(v, ok) <= tol)


def test_least_squares_all_is_least_squares_on_the_rows():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((20, 9, 3))
    b = rng.standard_normal((20, 9))
    singular = rng.random(20) < 0.4
    i = np.flatnonzero(~singular)
    full = svs.least_squares(A, b, singular, rcond=1e-3)
    np.testing.assert_array_equal(svs.least_squares_all(A[i], b[i], rcond=1e-3), full[i])


@given(seeds)
def test_plucker_rotation_singular_as_eigvalsh(seed):
    """rotation_from_directions: singular exactly where eigvalsh of Σ(I − v vᵀ) says so."""
    rng = np.random.default_rng(seed)
    B = 200
    v = rng.standard_normal((B, 3, 3))
    near = rng.random(B) < 0.6
    v[near, 1:] = v[near, :1] + 10.0 ** rng.uniform(-5, -1, (near.sum(), 1, 1)) * rng.standard_normal((near.sum(), 2, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    valid = rng.random((B, 3)) < 0.9
    W, _, singular = rotation_from_directions(v, v[0], valid, 0.15)
    vm = np.where(valid[..., None], v, 0.0)
    M = valid.sum(-1)[:, None, None] * np.eye(3) - np.einsum("bni,bnj->bij", vm, vm)
    ev = np.linalg.eigvalsh(M)
    np.testing.assert_array_equal(singular, ev[:, 0] <= 1e-6 * np.maximum(ev[:, 2], 1e-300))
    assert np.all(W[singular] == 0.0)
