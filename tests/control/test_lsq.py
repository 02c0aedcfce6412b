"""Batched least squares (stereovs.control.lsq) against numpy's SVD/lstsq and an exact rational reference."""

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stereovs.control import lsq
from stereovs.errors import GeometryError

EPS = np.finfo(float).eps


def _with_singular_values(rng, B, m, p, sigmas):
    """``(B, m, p)`` matrices ``U diag(σ) Vᵀ`` with random orthonormal ``U, V`` and the given ``σ (B, p)``."""
    U, _ = np.linalg.qr(rng.normal(size=(B, m, p)))
    V, _ = np.linalg.qr(rng.normal(size=(B, p, p)))
    return (U * np.asarray(sigmas)[:, None, :]) @ np.swapaxes(V, 1, 2)


def _exact_lstsq(L, e):
    """The least-squares solution of one float system, exactly: normal equations in rational arithmetic."""
    Lq = [[Fraction(float(a)) for a in row] for row in L]
    eq = [Fraction(float(a)) for a in e]
    m, p = len(Lq), len(Lq[0])
    A = [[sum(Lq[k][i] * Lq[k][j] for k in range(m)) for j in range(p)] + [sum(Lq[k][i] * eq[k] for k in range(m))] for i in range(p)]
    for c in range(p):  # Gauss–Jordan, exact
        piv = next(r for r in range(c, p) if A[r][c] != 0)
        A[c], A[piv] = A[piv], A[c]
        for r in range(p):
            if r != c and A[r][c] != 0:
                f = A[r][c] / A[c][c]
                A[r] = [a - f * b for a, b in zip(A[r], A[c])]
    return np.array([float(A[i][p] / A[i][i]) for i in range(p)])


@given(seed=st.integers(0, 2**32 - 1), m=st.integers(6, 36), p=st.integers(1, 6), log_cond=st.floats(0.0, 3.0))
def test_lstsq_matches_numpy_on_well_conditioned_batches(seed, m, p, log_cond):
    rng = np.random.default_rng(seed)
    B = 7
    sig = np.sort(10.0 ** rng.uniform(-log_cond, 0.0, (B, p)), axis=1)[:, ::-1] * 10.0 ** rng.uniform(-3, 3, (B, 1))
    L = _with_singular_values(rng, B, m, p, sig)
    e = rng.normal(size=(B, m)) * 10.0 ** rng.uniform(-6, 2, (B, 1))
    sol = lsq.lstsq(L, e)
    assert not sol.singular.any() and not sol.by_svd.any()
    x_svd, s_svd = lsq.pinv_svd(L, e)
    assert not s_svd.any()
    kappa = 10.0**log_cond  # bound of every run's condition number
    for b in range(B):
        ref = np.linalg.lstsq(L[b], e[b], rcond=None)[0]
        # first-order perturbation bound of least squares: κ‖x‖ + κ²‖r‖/‖L‖ (the residual term
        # dominates when e is nearly orthogonal to L's range: hypothesis found m = 33, p = 1)
        res = np.linalg.norm(e[b] - L[b] @ ref)
        tol = 1e-12 * (kappa * np.linalg.norm(ref) + kappa**2 * res / sig[b, 0])
        np.testing.assert_allclose(sol.x[b], ref, rtol=0, atol=tol)
        np.testing.assert_allclose(sol.x[b], x_svd[b], rtol=0, atol=tol)


def test_a_run_gives_the_same_bits_alone_or_in_a_batch():
    rng = np.random.default_rng(3)
    B, m = 40, 18
    L = rng.normal(size=(B, m, 6))
    L[5, :, 2] = L[5, :, 1]  # rank deficient → the SVD fallback
    e = rng.normal(size=(B, m))
    valid = rng.random((B, m)) > 0.2
    sol = lsq.lstsq(L, e, valid)
    assert sol.singular[5] and sol.by_svd[5]
    for b in range(B):
        one = lsq.lstsq(L[b:b + 1], e[b:b + 1], valid[b:b + 1])
        assert np.array_equal(one.x[0], sol.x[b]) and one.singular[0] == sol.singular[b]


@pytest.mark.parametrize("rcond", [1e-7, 1e-4, 1e-2, 0.3])
def test_the_singular_decision_is_the_svd_rule_on_matrices_straddling_the_threshold(rcond):
    rng = np.random.default_rng(11)
    factors = np.array([1e-3, 0.5, 0.9, 0.99, 0.999999, 1.000001, 1.01, 1.1, 1.9, 2.0, 2.1, 5.0, 30.0, 1e3, 1e6])
    ratios = np.minimum(rcond * factors, 1.0)
    B, m, p = ratios.size * 4, 18, 6
    r = np.repeat(ratios, 4)
    mid = np.sort(rng.uniform(0, 1, (B, p - 2)), axis=1)[:, ::-1]
    sig = np.concatenate([np.ones((B, 1)), r[:, None] + (1 - r[:, None]) * mid, r[:, None]], axis=1) * 10.0 ** rng.uniform(-2, 2, (B, 1))
    L = _with_singular_values(rng, B, m, p, sig)
    e = rng.normal(size=(B, m))
    sol = lsq.lstsq(L, e, rcond=rcond)
    x_ref, s_ref = lsq.pinv_svd(L, e, rcond=rcond)
    assert np.array_equal(sol.singular, s_ref)
    assert s_ref[r < rcond * 0.99].all() and not s_ref[r > rcond * 1.01].any()  # the construction straddles it
    # runs near the threshold go through the SVD itself (same bits); certified ones agree to the solve's accuracy
    assert sol.by_svd[r < 2 * rcond].all()
    assert np.array_equal(sol.x[sol.by_svd], x_ref[sol.by_svd])
    ok = ~sol.by_svd
    assert ok[r >= p * max(2 * rcond, lsq.certify_floor(m, p))].all()  # ρ_lo ≥ ratio / p: those are certified
    scale = np.linalg.norm(x_ref[ok], axis=1, keepdims=True)
    assert np.all(np.abs(sol.x[ok] - x_ref[ok]) <= 1e-14 * scale / r[ok, None])  # ≈ κ ε
    # above the floor (where rounding cannot spoil it) the bound is a true lower bound of σ_min/σ_max,
    # at most p times too small
    true = sig[:, -1] / sig[:, 0]
    f = true >= lsq.certify_floor(m, p)
    assert np.all(sol.ratio_lower[f] <= true[f] * (1 + 1e-6)) and np.all(sol.ratio_lower[f] >= true[f] / p * (1 - 1e-6))


def test_masked_and_non_finite_rows():
    rng = np.random.default_rng(5)
    B, m = 6, 12
    L = rng.normal(size=(B, m, 6))
    e = rng.normal(size=(B, m))
    valid = np.ones((B, m), bool)
    valid[0, :4] = False  # dropped rows: the same as the system without them
    L[1, 2] = np.nan
    valid[1, 2] = False  # NaN in a dropped row: ignored
    L[2, 3, 1] = np.inf  # non-finite in a valid row: singular, x = 0
    e[3, 0] = np.nan
    valid[4, 5:] = False  # 5 valid rows for 6 unknowns: rank deficient
    valid[5] = False  # nothing valid
    sol = lsq.lstsq(L, e, valid)
    np.testing.assert_allclose(sol.x[0], np.linalg.lstsq(L[0, 4:], e[0, 4:], rcond=None)[0], atol=1e-12)
    keep = np.arange(m) != 2
    np.testing.assert_allclose(sol.x[1], np.linalg.lstsq(L[1, keep], e[1, keep], rcond=None)[0], atol=1e-12)
    assert list(sol.singular) == [False, False, True, True, True, True]
    assert np.all(sol.x[2:] == 0.0)
    x_ref, s_ref = lsq.pinv_svd(L, e, valid)
    assert np.array_equal(s_ref, sol.singular) and np.array_equal(x_ref[2:], sol.x[2:])


def test_bad_shapes_raise():
    with pytest.raises(GeometryError, match="L must be"):
        lsq.lstsq(np.zeros((3, 6)), np.zeros(3))
    with pytest.raises(GeometryError, match="valid_rows"):
        lsq.lstsq(np.zeros((2, 8, 6)), np.zeros((2, 8)), np.ones((2, 7), bool))
    with pytest.raises(GeometryError, match="damping"):
        lsq.damped(np.zeros((2, 8, 6)), np.zeros((2, 8)), 0.0)
    # an empty batch (every run of a campaign chunk finished) is no error
    assert lsq.lstsq(np.zeros((0, 8, 6)), np.zeros((0, 8)), np.ones((0, 8), bool)).x.shape == (0, 6)
    assert lsq.lstsq_batch_last(np.zeros((6, 8, 0)), np.zeros((8, 0))).singular.shape == (0,)


def test_conditioning_normal_equations_against_the_svd_and_an_exact_reference():
    """As κ grows the plain normal equations lose accuracy like κ² ε, the SVD like κ ε; the
    corrected semi-normal step recovers most of it, and lstsq hands the ill-conditioned runs to the SVD."""
    rng = np.random.default_rng(2)
    m, p = 12, 6
    conds = 10.0 ** np.arange(1, 9)
    errs = {"ne": [], "csne": [], "svd": [], "lstsq": []}
    for kappa in conds:
        sig = np.geomspace(1.0, 1.0 / kappa, p)[None]
        L = _with_singular_values(rng, 1, m, p, sig)
        # a solution of unit size plus a small residual orthogonal to the range
        x_true = rng.normal(size=p)
        e = L[0] @ x_true + 1e-3 * rng.normal(size=m)
        ref = _exact_lstsq(L[0], e)
        n = np.linalg.norm(ref)
        G, b = lsq.gram(L, e[None])
        x_ne = lsq.solve_spd(G, b)  # the plain normal equations, no fallback
        x_cs = x_ne + lsq.solve_spd(G, lsq.gram(L, e[None] - (L @ x_ne[..., None])[..., 0])[1])  # one correction
        errs["ne"].append(np.linalg.norm(x_ne[0] - ref) / n)
        errs["csne"].append(np.linalg.norm(x_cs[0] - ref) / n)
        errs["svd"].append(np.linalg.norm(lsq.pinv_svd(L, e[None], rcond=0.0)[0][0] - ref) / n)
        sol = lsq.lstsq(L, e[None], rcond=0.0)
        errs["lstsq"].append(np.linalg.norm(sol.x[0] - ref) / n)
        if kappa <= 1e4:  # certified: ρ_lo ≥ 1/(p κ) is above the floor
            assert not sol.by_svd[0]
        if kappa >= 1e6:
            assert sol.by_svd[0]
    e_ne, e_cs, e_svd, e_ls = (np.array(errs[k]) for k in ("ne", "csne", "svd", "lstsq"))
    assert np.all(e_svd <= 50 * conds * EPS)
    fin = conds <= 1e7  # beyond, κ² ε ≈ 1: the factorisation may fail altogether (NaN)
    assert np.all(e_ne[fin] <= 50 * conds[fin] ** 2 * EPS)
    assert np.all(e_ne[conds >= 1e6] > 1e2 * e_svd[conds >= 1e6])  # the squared condition shows
    assert np.all(e_cs[conds <= 1e4] <= 50 * conds[conds <= 1e4] * EPS)
    assert np.all(e_ls <= np.maximum(50 * conds * EPS, e_svd))


def test_damped_least_squares():
    rng = np.random.default_rng(8)
    B, m, p = 5, 10, 6
    L = rng.normal(size=(B, m, p))
    L[0, :, 5] = L[0, :, 4]  # rank deficient: the pseudo-inverse is singular, the damped solve is not
    e = rng.normal(size=(B, m))
    for mu in (1e-6, 1e-2, 1.0, 100.0):
        x = lsq.damped(L, e, mu)
        assert np.all(np.isfinite(x))
        for b in range(B):  # min ‖Lx − e‖² + μ‖x‖²: least squares on [L; √μ I] x ≈ [e; 0]
            A = np.vstack([L[b], np.sqrt(mu) * np.eye(p)])
            ref = np.linalg.lstsq(A, np.concatenate([e[b], np.zeros(p)]), rcond=None)[0]
            np.testing.assert_allclose(x[b], ref, rtol=1e-8, atol=1e-10)
        assert np.all(np.linalg.norm(x, axis=1) <= np.linalg.norm(e, axis=1) * np.linalg.norm(L, 2, axis=(1, 2)) / mu + 1e-12)
    # small damping tends to the pseudo-inverse where it exists (bias O(μ / σ_min²))
    x0 = lsq.lstsq(L, e).x
    assert lsq.lstsq(L, e).singular[0]
    d = np.linalg.norm(lsq.damped(L, e, 1e-8)[1:] - x0[1:], axis=1)
    assert np.all(d < 1e-6 * np.linalg.norm(x0[1:], axis=1))
    # invalid rows are dropped
    valid = np.ones((B, m), bool)
    valid[:, :3] = False
    np.testing.assert_allclose(lsq.damped(L, e, 0.1, valid), lsq.damped(L[:, 3:], e[:, 3:], 0.1), atol=1e-13)


def test_cholesky_solve_and_bound_against_numpy():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(20, 9, 6))
    G, b = lsq.gram(A, rng.normal(size=(20, 9)))
    np.testing.assert_allclose(G, np.swapaxes(A, 1, 2) @ A, rtol=1e-13)
    R = lsq.cholesky(G)
    np.testing.assert_allclose(R, np.swapaxes(np.linalg.cholesky(G), 1, 2), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lsq.solve_spd(G, b), np.linalg.solve(G, b[..., None])[..., 0], rtol=1e-9)
    s = np.linalg.svd(A, compute_uv=False)
    lo = lsq.ratio_lower_bound(G)
    assert np.all(lo <= s[:, -1] / s[:, 0] * (1 + 1e-9)) and np.all(lo >= s[:, -1] / s[:, 0] / 6)
    G[0] = np.diag([1, 1, 1, 1, 1, -1.0])  # not positive definite
    assert np.isnan(lsq.cholesky(G)[0]).any() and np.isnan(lsq.solve_spd(G, b)[0]).all() and np.isnan(lsq.ratio_lower_bound(G)[0])


def test_a_workspace_changes_nothing_and_transposed_inputs_are_read_in_place():
    rng = np.random.default_rng(9)
    work = lsq.Workspace()
    for B, m in ((30, 18), (7, 18), (30, 12), (3, 24)):  # shapes change between calls: buffers are reused
        Lt = rng.normal(size=(B, 6, m))  # a caller that builds Lᵀ contiguous
        L = Lt.transpose(0, 2, 1)
        e = rng.normal(size=(B, m))
        valid = rng.random((B, m)) > 0.1
        for rows in (None, valid):
            ref = lsq.lstsq(np.ascontiguousarray(L), e, rows)
            got = lsq.lstsq(L, e, rows, work=work)
            assert np.array_equal(ref.x, got.x) and np.array_equal(ref.singular, got.singular)
    a = work.get("name", (4, 5))
    assert a.shape == (4, 5) and a.flags.c_contiguous and np.shares_memory(a, work.get("name", (2, 3)))


def test_the_batch_last_solve_is_the_same_least_squares_and_the_same_bits_in_any_batch():
    rng = np.random.default_rng(12)
    B, m = 40, 18
    L = rng.normal(size=(B, m, 6))
    L[4, :, 3] = L[4, :, 0]  # rank deficient: the SVD rule
    L[9, 2, 1] = np.nan  # non-finite in a valid row: singular
    e = rng.normal(size=(B, m))
    valid = rng.random((B, m)) > 0.1
    Lb, eb, vb = (np.ascontiguousarray(np.moveaxis(a, 0, -1).swapaxes(0, 1)) if a.ndim == 3 else np.ascontiguousarray(a.T)
                  for a in (L, e, valid))
    assert Lb.shape == (6, m, B)
    ref = lsq.lstsq(L, e, valid)
    work = lsq.Workspace()
    got = lsq.lstsq_batch_last(Lb, eb, vb, work=work)
    assert np.array_equal(ref.singular, got.singular) and np.array_equal(ref.by_svd, got.by_svd)
    assert got.singular[4] and got.singular[9] and np.all(got.x[[4, 9]] == 0)
    np.testing.assert_allclose(got.x, ref.x, rtol=0, atol=1e-12 * np.abs(ref.x).max())
    for lo, hi in ((0, 1), (5, 6), (0, 2), (3, 10), (0, 40), (31, 40)):  # a single run is padded to two
        for rows in (None, vb[:, lo:hi]):
            part = lsq.lstsq_batch_last(Lb[:, :, lo:hi], eb[:, lo:hi], rows, work=work)
            whole = got if rows is not None else lsq.lstsq_batch_last(Lb, eb, work=work)
            assert np.array_equal(part.x, whole.x[lo:hi]) and np.array_equal(part.singular, whole.singular[lo:hi])
    with pytest.raises(GeometryError, match="Lb must be"):
        lsq.lstsq_batch_last(Lb, eb[:-1])
