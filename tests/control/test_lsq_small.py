"""control.lsq_small (three-unknown normal equations) against numpy's lstsq / solve / SVD rules,
and the SVD rules decided without the SVD (svs_state.truncates, plucker_tasks.translation_singular)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.control import lsq_small, plucker_tasks
from stereovs.features import svs_state as svs

EPS = np.finfo(float).eps


def _with_singular_values(rng, B, p, s):
    """``H (B, p, 3) = U diag(s) Vᵀ`` with random orthonormal U (p×3), V (3×3) and ``s (B, 3)``."""
    U = np.linalg.qr(rng.normal(size=(B, p, 3)))[0]
    V = np.linalg.qr(rng.normal(size=(B, 3, 3)))[0]
    return np.einsum("bpi,bi,bji->bpj", U, s, V)


def _reference(H, e):
    return np.stack([np.linalg.lstsq(h, y, rcond=None)[0] for h, y in zip(H, e)])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), p=st.integers(3, 21), log_kappa=st.floats(0.0, 9.0))
def test_lstsq3_matches_lstsq_or_falls_back(seed, p, log_kappa):
    """Certified runs agree with numpy's SVD least squares to ~κε (with a residual: e random);
    runs not certified are exactly the fallback's, and every κ beyond 3/floor falls back."""
    rng = np.random.default_rng(seed)
    B = 16
    kappa = 10.0 ** log_kappa
    s = np.sort(np.exp(rng.uniform(0, np.log(kappa), size=(B, 3))), axis=1)[:, ::-1]
    s[:, 0], s[:, -1] = kappa, 1.0
    s *= 10.0 ** rng.uniform(-3, 3, size=(B, 1))  # any scale
    H = _with_singular_values(rng, B, p, s)
    e = rng.normal(size=(B, p)) * 10.0 ** rng.uniform(-3, 3, size=(B, 1))
    ref = _reference(H, e)
    marker = 12345.0
    x, slow = lsq_small.lstsq3(H, e, lambda idx: np.full((idx.size, 3), marker))
    assert np.all(x[slow] == marker)
    fast = ~slow
    floor = lsq_small.certify_floor(p, 3)
    if kappa > 3.0 / floor * 1.01:
        assert not fast.any()
    tol = 200 * kappa * EPS * (1 + kappa**2 * EPS) + 1e-15
    # relative to the size of the solution the data allow: ‖x‖ ≤ ‖e‖/σ_min
    scale = np.linalg.norm(e, axis=1) / s[:, -1]
    err = np.linalg.norm(x - ref, axis=1) / scale
    assert np.all(err[fast] <= tol), (kappa, err[fast].max(), tol)
    # the certificate is a lower bound of σ_min/σ_max and within a factor 3 of it
    G = np.einsum("bpi,bpj->bij", H, H)
    rho = lsq_small.ratio_lower3((G[:, 0, 0], G[:, 0, 1], G[:, 0, 2], G[:, 1, 1], G[:, 1, 2], G[:, 2, 2]))
    if kappa < 1e5:
        true = s[:, -1] / s[:, 0]
        assert np.all(rho <= true * (1 + 1e-6)) and np.all(rho >= true / 3 * (1 - 1e-6))


def test_corrected_step_recovers_the_svd_accuracy():
    """The conditioning behaviour: plain normal equations lose ~κ²ε, the corrected semi-normal
    step brings the error back to the SVD's order (κ = 1e5, a residual of order 1)."""
    rng = np.random.default_rng(3)
    B, p, kappa = 200, 12, 1e5
    s = np.tile([kappa, np.sqrt(kappa), 1.0], (B, 1))
    H = _with_singular_values(rng, B, p, s)
    e = rng.normal(size=(B, p))
    ref = _reference(H, e)

    def fb(idx):
        return ref[idx]

    x0, slow0 = lsq_small.lstsq3(H, e, fb, refine=0)
    x1, slow1 = lsq_small.lstsq3(H, e, fb, refine=1)
    assert not slow0.any() and not slow1.any()
    scale = np.linalg.norm(ref, axis=1)
    e0 = np.max(np.linalg.norm(x0 - ref, axis=1) / scale)
    e1 = np.max(np.linalg.norm(x1 - ref, axis=1) / scale)
    assert e0 > 1e3 * kappa * EPS  # the squared condition number shows
    assert e1 < 1e-2 * e0 and e1 < 1e3 * kappa * EPS


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), log_kappa=st.floats(0.0, 6.0))
def test_solve_spd3_matches_numpy_solve(seed, log_kappa):
    rng = np.random.default_rng(seed)
    B = 32
    kappa = 10.0 ** log_kappa
    Q = np.linalg.qr(rng.normal(size=(B, 3, 3)))[0]
    lam = np.stack([np.full(B, kappa), np.exp(rng.uniform(0, np.log(kappa) + 1e-12, B)), np.ones(B)], axis=1)
    M = np.einsum("bij,bj,bkj->bik", Q, lam, Q) * 10.0 ** rng.uniform(-4, 4, size=(B, 1, 1))
    M = 0.5 * (M + np.swapaxes(M, 1, 2))
    b = rng.normal(size=(B, 3))
    ref = np.linalg.solve(M, b[..., None])[..., 0]
    g = (M[:, 0, 0], M[:, 0, 1], M[:, 0, 2], M[:, 1, 1], M[:, 1, 2], M[:, 2, 2])
    x = np.stack(lsq_small.solve_spd3(g, (b[:, 0], b[:, 1], b[:, 2])), axis=1)
    err = np.linalg.norm(x - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert np.all(err <= 100 * kappa * EPS)


def _straddling(rng, B, p, tol):
    """Matrices with σ_min/σ_max spread around ``tol`` (a few exactly zero matrices and a few rank-2 ones)."""
    r = tol * 10.0 ** rng.uniform(-2, 2, B)
    r[: B // 8] = tol * (1 + rng.uniform(-1e-6, 1e-6, B // 8))  # on the threshold, to the ulps
    s = np.stack([np.ones(B), np.sqrt(r), r], axis=1)
    H = _with_singular_values(rng, B, p, s)
    H[-2:] = 0.0
    H[-4:-2, :, 2] = H[-4:-2, :, 1]  # rank 2
    return H


def test_truncates_is_the_svd_rule():
    rng = np.random.default_rng(5)
    for p in (3, 5, 9):
        for rcond in (1e-4, 1e-3):
            H = _straddling(rng, 400, p, rcond)
            S = np.linalg.svd(H, compute_uv=False)
            want = ~((S[:, -1] > 0) & (S[:, -1] > rcond * S[:, 0]))
            assert np.array_equal(svs.truncates(H, rcond), want)


def test_translation_singular_is_the_svd_rule():
    rng = np.random.default_rng(6)
    for p in (3, 4, 8):
        H = _straddling(rng, 400, p, plucker_tasks.RCOND)
        S = np.linalg.svd(H, compute_uv=False)
        want = S[:, -1] <= plucker_tasks.RCOND * np.maximum(S[:, 0], 1e-300)
        assert np.array_equal(plucker_tasks.translation_singular(H), want)
    assert plucker_tasks.translation_singular(np.ones((3, 2, 3))).all()  # fewer than three rows


def test_least_squares_full_rank_against_the_svd_solve():
    """svs_state.least_squares_full_rank equals least_squares_all (the law's SVD) to the accuracy
    of the solves on full-rank matrices, and takes the SVD's bits where it falls back."""
    rng = np.random.default_rng(7)
    B, p = 300, 9
    s = np.stack([np.ones(B), 10.0 ** rng.uniform(-3, 0, B), 10.0 ** rng.uniform(-8, -3, B)], axis=1)
    s = np.sort(s, axis=1)[:, ::-1]
    H = _with_singular_values(rng, B, p, s)
    e = rng.normal(size=(B, p))
    ref = svs.least_squares_all(H, e)
    x = svs.least_squares_full_rank(H, e)
    kappa = s[:, 0] / s[:, -1]
    err = np.linalg.norm(x - ref, axis=1) / (np.linalg.norm(e, axis=1) / s[:, -1])
    assert np.all(err <= 200 * kappa * EPS * (1 + kappa**2 * EPS))
    _, slow = lsq_small.lstsq3(H, e, lambda idx: ref[idx])
    assert slow.any() and not slow.all()
    assert np.array_equal(x[slow], ref[slow])  # the fallback is the SVD, bit for bit


def test_rank_rules_with_the_certified_shortcut():
    """rank_decisions' shortcut (ρ_lo ≥ 2 tol decides 'above' at once) gives the SVD / eigvalsh
    decisions on batches spread around both the threshold and the shortcut's own boundary 2 tol."""
    from stereovs.control import rank_decisions as rd

    rng = np.random.default_rng(8)
    B = 600
    for tol in (1e-4, 1e-3, 1e-2):
        r = tol * 10.0 ** rng.uniform(-1, 1.5, B)
        r[:100] = 2 * tol * (1 + rng.uniform(-0.7, 0.7, 100))  # around the shortcut's boundary
        H = _with_singular_values(rng, B, 6, np.stack([np.ones(B), 10.0 ** rng.uniform(np.log10(r), 0), r], axis=1))
        S = np.linalg.svd(H, compute_uv=False)
        got = rd.rank_ratio_at_most(H, tol, svs.rank_ratio)
        assert np.array_equal(got, S[:, -1] / S[:, 0] <= tol)
        assert got.any() and not got.all()
    rcond = 1e-6
    lam = rcond * 10.0 ** rng.uniform(-1, 2, B)
    lam[:100] = 4 * rcond * (1 + rng.uniform(-0.7, 0.7, 100))
    Q = np.linalg.qr(rng.normal(size=(B, 3, 3)))[0]
    M = np.einsum("bij,bj,bkj->bik", Q, np.stack([np.ones(B), np.full(B, 0.3), lam], axis=1), Q)
    M = 0.5 * (M + np.swapaxes(M, 1, 2))
    ev = np.linalg.eigvalsh(M)
    want = ev[:, 0] <= rcond * np.maximum(ev[:, 2], 1e-300)
    assert np.array_equal(rd.eigvalsh_singular(M, rcond), want)
    assert np.array_equal(rd.eigvalsh_singular_exact(M, rcond), want)
    assert want.any() and not want.all()


def test_skew_blocks_are_the_svs_interaction_matrices():
    """C [v_i]× with C = M_r/m and M_r⁻ᵀ (v = m M_r⁻¹ s_Ω) are H_Ω and H_V of eq. 4.11–4.12
    (stereovs.features.svs_state.rotation_interaction / translation_interaction), and the stacked
    form is the transposed view of a contiguous Hᵀ."""
    from stereovs.geometry.stereo import StereoRig

    g = svs.geometry(StereoRig.thesis())
    rng = np.random.default_rng(9)
    so = rng.normal(size=(50, 4, 3)) * 1e-6
    v = svs.directions_from_state(so, g)
    for C, ref in ((g.M_r / g.m, svs.rotation_interaction(so, g)), (g.M_r_inv.T, svs.translation_interaction(so, g))):
        H = svs.skew_blocks(v, C)
        np.testing.assert_allclose(H, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        Hs = svs.stacked_skew_blocks(v, np.broadcast_to(C, (50, 3, 3)))
        np.testing.assert_allclose(Hs, ref.reshape(50, -1, 3), rtol=0, atol=1e-12 * np.abs(ref).max())
        assert np.swapaxes(Hs, 1, 2).flags.c_contiguous


def test_a_run_has_the_same_bits_alone_and_in_a_batch():
    """lstsq3 and the laws' kernels built on it give each run the bits it gets alone (runs are
    independent whatever the batching: the campaigns' chunks and the naive loop agree)."""
    rng = np.random.default_rng(10)
    H = rng.normal(size=(37, 9, 3))
    e = rng.normal(size=(37, 9))
    x, _ = lsq_small.lstsq3(H, e, lambda idx: svs.least_squares_all(H[idx], e[idx]))
    for i in (0, 5, 36):
        Hi, ei = H[i:i + 1], e[i:i + 1]
        xi, _ = lsq_small.lstsq3(Hi, ei, lambda idx, Hi=Hi, ei=ei: svs.least_squares_all(Hi[idx], ei[idx]))
        assert np.array_equal(xi[0], x[i])
    v = rng.normal(size=(37, 4, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    w = np.cross(v, rng.normal(size=(37, 4, 3)))
    valid = rng.random((37, 4)) > 0.1
    W, _, sw = plucker_tasks.rotation_from_directions(v, v[0], valid, 0.5)
    V, _, sv = plucker_tasks.translation_from_distances(v, w, np.ones(4), valid, 0.5)
    for i in (1, 17, 30):
        Wi, _, swi = plucker_tasks.rotation_from_directions(v[i:i + 1], v[0], valid[i:i + 1], 0.5)
        Vi, _, svi = plucker_tasks.translation_from_distances(v[i:i + 1], w[i:i + 1], np.ones(4), valid[i:i + 1], 0.5)
        assert np.array_equal(Wi[0], W[i]) and np.array_equal(Vi[0], V[i]) and swi[0] == sw[i] and svi[0] == sv[i]
