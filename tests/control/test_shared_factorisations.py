"""The laws' kernels that share one factorisation between a rank decision and a solve (issue 16):
the same decisions and the same bits as the separate computations they replace, and the values of
numpy.linalg on random batches, degenerate runs included."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.control import lsq_small, plucker_tasks as pt, rank_decisions as rd
from stereovs.control.pbvs_plucker_global import outer_sum
from stereovs.control.pbvs_two_lines import closest_feet, virtual_line
from stereovs.features import svs_state as svs
from stereovs.geometry.plucker import closest_points

SEEDS = st.integers(0, 2**32 - 1)


def _same_bits(a, b):
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.signbit(a), np.signbit(b))


def _lines(rng, B, n, degenerate=True):
    """Unit directions and moments ``(B, n, 3)`` and a validity mask; with ``degenerate`` some runs
    have parallel directions, zero moments or invalid lines."""
    v = rng.standard_normal((B, n, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    w = np.cross(v, rng.standard_normal((B, n, 3)) * np.exp(rng.uniform(-3, 2, (B, n, 1))))
    valid = np.ones((B, n), bool)
    if degenerate:
        par = rng.random(B) < 0.2
        v[par] = v[par, :1]  # every line of the run along one direction
        w[rng.random(B) < 0.1] = 0.0  # lines through the origin: H_V = 0
        valid &= rng.random((B, n)) > 0.15
    return v, w, valid


def _rotation_reference(v, v_des, valid, gain, rcond=pt.RCOND):
    """The rotation law as computed before the shared factorisation (normal matrix, eigvalsh rule
    decided by rank_decisions.eigvalsh_singular, solve_spd3 on the runs not singular)."""
    v = pt._mask(v, valid)
    vd = pt._mask(np.broadcast_to(v_des, v.shape), valid)
    M = pt._normal_matrix(v, valid.sum(-1))
    g = np.sum(np.cross(v, vd), axis=1)
    singular = rd.eigvalsh_singular(M, rcond)
    W = np.zeros((v.shape[0], 3))
    i = np.flatnonzero(~singular)
    if i.size:
        Mi, gi = M[i], g[i]
        x = lsq_small.solve_spd3((Mi[:, 0, 0], Mi[:, 0, 1], Mi[:, 0, 2], Mi[:, 1, 1], Mi[:, 1, 2], Mi[:, 2, 2]),
                                 (gi[:, 0], gi[:, 1], gi[:, 2]))
        for k in range(3):
            W[i, k] = -gain * x[k]
    return W, (v - vd).reshape(v.shape[0], -1), singular


def _translation_reference(v, w, d_des, valid, gain, form, rcond=pt.RCOND):
    """The translation law as computed before: H_V rows, translation_singular from gram3, lstsq3 on
    the runs not singular with the SVD fallback."""
    H, s = pt.translation_matrix(v, w, valid, form)
    H = np.ascontiguousarray(H)
    s_des = 0.5 * np.asarray(d_des) ** 2 if form == "squared" else np.asarray(d_des)
    e = np.where(valid, s - s_des, 0.0)
    singular = pt.translation_singular(H, rcond)  # g=None: its own gram3
    V = np.zeros((H.shape[0], 3))
    i = np.flatnonzero(~singular)
    if i.size:
        Hi, ei = H[i], e[i]
        V[i] = -gain * lsq_small.lstsq3(Hi, ei, lambda j: pt._svd_solve(Hi[j], ei[j], rcond))[0]
    return V, e, singular


@settings(max_examples=40, deadline=None)
@given(SEEDS, st.sampled_from([1, 5, 40]), st.integers(1, 6), st.booleans())
def test_rotation_from_directions_is_the_separate_computation(seed, B, n, degenerate):
    rng = np.random.default_rng(seed)
    v, _, valid = _lines(rng, B, n, degenerate)
    v_des = v[0] if B > 1 else rng.standard_normal((n, 3))
    W, e, sing = pt.rotation_from_directions(v, v_des, valid, 0.3)
    W0, e0, sing0 = _rotation_reference(v, v_des, valid, 0.3)
    _same_bits(W, W0)
    _same_bits(e, e0)
    np.testing.assert_array_equal(sing, sing0)


def test_rotation_against_numpy_linalg():
    """Ω = −λ (Σ (I − v vᵀ))⁻¹ Σ v × v* where eigvalsh says the matrix is regular, 0 and singular elsewhere."""
    rng = np.random.default_rng(3)
    v, _, valid = _lines(rng, 300, 4)
    v_des = rng.standard_normal((4, 3))
    v_des /= np.linalg.norm(v_des, axis=-1, keepdims=True)
    W, _, sing = pt.rotation_from_directions(v, v_des, valid, 0.4)
    vm = np.where(valid[..., None], v, 0.0)
    vd = np.where(valid[..., None], v_des, 0.0)
    M = valid.sum(-1)[:, None, None] * np.eye(3) - np.einsum("bni,bnj->bij", vm, vm)
    ev = np.linalg.eigvalsh(M)
    want_sing = ev[:, 0] <= pt.RCOND * np.maximum(ev[:, 2], 1e-300)
    np.testing.assert_array_equal(sing, want_sing)
    assert want_sing.any() and (~want_sing).any()
    ok = ~sing
    ref = -0.4 * np.linalg.solve(M[ok], np.cross(vm, vd).sum(axis=1)[ok][..., None])[..., 0]
    np.testing.assert_allclose(W[ok], ref, rtol=1e-9, atol=1e-12)
    assert np.all(W[sing] == 0.0) and not np.signbit(W[sing]).any()


@settings(max_examples=40, deadline=None)
@given(SEEDS, st.sampled_from([1, 5, 40]), st.integers(1, 6), st.booleans(), st.sampled_from(["squared", "distance"]))
def test_translation_from_distances_is_the_separate_computation(seed, B, n, degenerate, form):
    rng = np.random.default_rng(seed)
    v, w, valid = _lines(rng, B, n, degenerate)
    d_des = rng.uniform(0.1, 2.0, n)
    V, e, sing = pt.translation_from_distances(v, w, d_des, valid, 0.2, form)
    V0, e0, sing0 = _translation_reference(v, w, d_des, valid, 0.2, form)
    _same_bits(V, V0)
    _same_bits(e, e0)
    np.testing.assert_array_equal(sing, sing0)


def test_translation_against_the_svd():
    """The SVD rule for singular, and V = −λ H⁺ e (numpy.linalg.lstsq) on the other runs, with nearly
    rank-deficient runs near the threshold."""
    rng = np.random.default_rng(4)
    v, w, valid = _lines(rng, 400, 4)
    # runs whose feet v × w are nearly coplanar, at σ_min/σ_max around the threshold
    k = rng.random(400) < 0.3
    w[k, 3] = w[k, 0] * (1 + 1e-7 * rng.standard_normal((int(k.sum()), 1)))
    v[k, 3] = v[k, 0]
    d_des = rng.uniform(0.1, 2.0, 4)
    V, e, sing = pt.translation_from_distances(v, w, d_des, valid, 0.25)
    H, _ = pt.translation_matrix(v, w, valid)
    S = np.linalg.svd(H, compute_uv=False)
    want = S[:, -1] <= pt.RCOND * np.maximum(S[:, 0], 1e-300)
    np.testing.assert_array_equal(sing, want)
    ok = ~sing
    ref = np.stack([np.linalg.lstsq(H[i], e[i], rcond=None)[0] for i in np.flatnonzero(ok)])
    np.testing.assert_allclose(V[ok], -0.25 * ref, rtol=1e-7, atol=1e-12)
    assert np.all(V[sing] == 0.0)


@given(SEEDS, st.sampled_from([1, 3, 5]), st.integers(0, 9))
def test_normal_triangle_is_the_normal_matrix(seed, B, n):
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((B, n, 3))
    valid = rng.random((B, n)) < 0.7
    v = np.where(valid[..., None], v, 0.0)
    v[..., 1] = np.where(rng.random((B, n)) < 0.3, -0.0, v[..., 1])
    M = pt._normal_matrix(v, valid.sum(-1))
    tri = pt._normal_triangle(v, valid.sum(-1))
    for x, (i, j) in zip(tri, zip(pt._TRI_I, pt._TRI_J)):
        _same_bits(x, M[:, i, j])
    idx = np.arange(B)[::2]
    _same_bits(pt._sym_matrices(tri, idx), M[idx])


def test_mask_of_all_valid_lines_is_the_input():
    x = np.arange(12.0).reshape(2, 2, 3)
    assert pt._mask(x, np.ones((2, 2), bool)) is x
    _same_bits(pt._mask(x, np.array([[True, False], [True, True]])), np.where([[[1], [0]], [[1], [1]]], x, 0.0))


@given(SEEDS, st.sampled_from([1, 4, 30]), st.sampled_from([3, 6, 9, 12]))
def test_lstsq3_parts_are_lstsq3(seed, B, p):
    """columns3 / gram3_columns / normal_solve3 / certified reassemble lstsq3 bit for bit, and the
    certified runs agree with numpy.linalg.lstsq."""
    rng = np.random.default_rng(seed)
    H = rng.standard_normal((B, p, 3))
    H[rng.random(B) < 0.2, :, 2] = 0.0  # rank-deficient runs: not certified
    e = rng.standard_normal((B, p))
    x, slow = lsq_small.lstsq3(H, e, lambda i: np.full((i.size, 3), 7.0))
    Ht = lsq_small.columns3(H)
    g = lsq_small.gram3_columns(Ht)
    f = lsq_small.ldl3(g)
    xs = lsq_small.normal_solve3(Ht, e, f)
    fast = lsq_small.certified(lsq_small.ratio_lower3(g, f), xs, p)
    np.testing.assert_array_equal(slow, ~fast)
    for k in range(3):
        _same_bits(x[fast, k], xs[k][fast])
    assert np.all(x[~fast] == 7.0)
    for i in np.flatnonzero(fast):
        np.testing.assert_allclose(x[i], np.linalg.lstsq(H[i], e[i], rcond=None)[0], rtol=1e-8, atol=1e-10)


@given(SEEDS, st.sampled_from([1e-6, 1e-4, 1e-2]))
def test_rank_decision_with_a_given_bound_is_the_same(seed, tol):
    """gram_ratio_at_most and eigvalsh_singular_sym3 with a precomputed ratio_lower3 (and a Gram
    matrix rounded differently) decide like the SVD / eigvalsh rules."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((200, 6, 3))
    A[:, :, 2] = A[:, :, 0] * (1 + 10 ** rng.uniform(-9, 0, (200, 1)))  # σ_min/σ_max spread over the threshold
    A[:5] = 0.0
    S = np.linalg.svd(A, compute_uv=False)
    want = ~((S[:, -1] > 0) & (S[:, -1] > tol * S[:, 0]))
    g = lsq_small.gram3_columns(lsq_small.columns3(A))
    ratio = lsq_small.ratio_lower3(g)
    assert np.array_equal(svs.truncates(A, tol, g, ratio), want)
    assert np.array_equal(svs.truncates(A, tol), want)
    M = np.einsum("bpi,bpj->bij", A, A) + 1e-3 * np.eye(3)
    ev = np.linalg.eigvalsh(M)
    want_e = ev[:, 0] <= tol * np.maximum(ev[:, 2], 1e-300)
    low = (M[:, 0, 0], M[:, 1, 0], M[:, 2, 0], M[:, 1, 1], M[:, 2, 1], M[:, 2, 2])
    got = rd.eigvalsh_singular_sym3(low, tol, lambda idx: M[idx], lsq_small.ratio_lower3(low))
    np.testing.assert_array_equal(got, want_e)
    np.testing.assert_array_equal(rd.eigvalsh_singular(M, tol), want_e)


@given(SEEDS, st.integers(0, 7), st.sampled_from([1, 20, 150]))
def test_outer_sum_is_the_einsum(seed, n, B):
    """Both forms of outer_sum (broadcast below OUTER_EINSUM_FROM runs, per-line einsum above)."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((B, n, 3)) * np.exp(rng.uniform(-6, 6, (B, n, 1)))
    b = rng.standard_normal((B, n, 3))
    a[:, :, 1] = np.where(rng.random((B, n)) < 0.5, -0.0, a[:, :, 1])  # products −0.0: signed zeros
    b[:, :, 2] = np.where(rng.random((B, n)) < 0.5, 0.0, b[:, :, 2])
    _same_bits(outer_sum(a, b), np.einsum("bni,bnj->bij", a, b))
    d = rng.standard_normal((n, 3))
    _same_bits(outer_sum(d[None], b), np.einsum("ni,bnj->bij", d, b))


@given(SEEDS)
def test_closest_feet_are_the_closest_points(seed):
    rng = np.random.default_rng(seed)
    v1, w1, _ = _lines(rng, 30, 1, degenerate=False)
    v2, w2, _ = _lines(rng, 30, 1, degenerate=False)
    v1, w1, v2, w2 = v1[:, 0], w1[:, 0], v2[:, 0], w2[:, 0]
    v2[:5] = v1[:5]  # parallel pairs (valid lines: moments perpendicular to the directions)
    v2[5:8] = -v1[5:8]
    w2[:8] = np.cross(v2[:8], rng.standard_normal((8, 3)))
    # perpendicular axis-aligned lines with signed zeros: every product of v1·v2 is −0.0
    v1[8], v2[8] = [-1.0, 0.0, -0.0], [0.0, -1.0, 1.0]
    w1[8], w2[8] = [0.0, -0.0, 0.0], [-0.0, 0.0, 0.0]
    m1, m2, par = closest_feet(v1, w1, v2, w2)
    r1, r2, dist, rpar = closest_points(v1, w1, v2, w2)
    _same_bits(m1, r1)
    _same_bits(m2, r2)
    np.testing.assert_array_equal(par, rpar)
    assert par[:8].all()
    # the feet: m1 on line 1, m2 on line 2, m1 − m2 perpendicular to both directions (non-parallel pairs)
    np.testing.assert_allclose(np.cross(m1, v1), w1, atol=1e-9)
    np.testing.assert_allclose(np.cross(m2, v2), w2, atol=1e-9)
    d = m1 - m2
    np.testing.assert_allclose(np.sum(d[8:] * v1[8:], -1), 0, atol=1e-9)
    np.testing.assert_allclose(np.sum(d[8:] * v2[8:], -1), 0, atol=1e-9)
    # one line against a batch (other shapes): closest_points itself
    b1, b2, bpar = closest_feet(v1[0], w1[0], v2[8:10], w2[8:10])
    _same_bits(b1, closest_points(v1[0], w1[0], v2[8:10], w2[8:10])[0])


def test_virtual_line_of_parallel_and_regular_pairs():
    rng = np.random.default_rng(5)
    v1, w1, _ = _lines(rng, 10, 1, degenerate=False)
    v2, w2, _ = _lines(rng, 10, 1, degenerate=False)
    v1, w1, v2, w2 = v1[:, 0], w1[:, 0], v2[:, 0], w2[:, 0]
    v3, w3, m1, m2, bad = virtual_line(v1, w1, v2, w2)
    assert not bad.any()
    np.testing.assert_allclose(np.linalg.norm(v3, axis=-1), 1.0)
    np.testing.assert_allclose(np.cross(v3, np.cross(v1, v2)), 0.0, atol=1e-12)  # along the common perpendicular
    np.testing.assert_allclose(np.cross(m1, v3), w3, atol=1e-12)  # through m1
    v2[:3] = v1[:3]
    w2[:3] = np.cross(v2[:3], rng.standard_normal((3, 3)))
    v3, w3, _, _, bad = virtual_line(v1, w1, v2, w2)
    np.testing.assert_array_equal(bad, np.arange(10) < 3)
    assert np.all(v3[:3] == 0.0) and np.all(w3[:3] == 0.0)


@given(SEEDS, st.sampled_from([1, 4, 25]), st.integers(0, 20), st.sampled_from([(3,), (6,), (3, 3)]))
def test_line_sum_is_the_numpy_sum(seed, B, n, tail):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((B, n) + tail) * np.exp(rng.uniform(-20, 20, (B, n) + (1,) * len(tail)))
    x[x < -1.5] = -0.0
    _same_bits(pt.line_sum(x), np.sum(x, axis=1))


@given(SEEDS, st.sampled_from([1, 3, 40]), st.integers(1, 30))
def test_three_dots_in_one_pass_are_the_single_dots(seed, B, p):
    rng = np.random.default_rng(seed)
    Ht = rng.standard_normal((B, 3, p)) * np.exp(rng.uniform(-20, 20, (B, 3, p)))
    e = rng.standard_normal((B, p))
    b = lsq_small._dots3(Ht, e)
    for k in range(3):
        _same_bits(b[:, k], lsq_small._dot(Ht[:, k], e))


@given(SEEDS, st.sampled_from([1, 50, 400]), st.integers(1, 5))
def test_skew_blocks_by_components_are_the_broadcast_ones(seed, B, n):
    """svs_state's two ways of writing C [v]× (by components on large batches, broadcast otherwise)
    give the same bits, and both are C @ skew(v)."""
    from stereovs.geometry import so3

    rng = np.random.default_rng(seed)
    v = rng.standard_normal((B, n, 3))
    v[rng.random((B, n, 3)) < 0.1] = -0.0
    C = rng.standard_normal((3, 3))
    big = svs._skew_columns(v, C) if B * n >= svs.SKEW_COMPONENTS_FROM else None
    old = svs.SKEW_COMPONENTS_FROM
    try:
        svs.SKEW_COMPONENTS_FROM = 1  # the component form on every batch
        comp = svs._skew_columns(v, C)
        svs.SKEW_COMPONENTS_FROM = 10**9  # the broadcast form
        bcast = svs._skew_columns(v, C)
    finally:
        svs.SKEW_COMPONENTS_FROM = old
    _same_bits(comp, bcast)
    if big is not None:
        _same_bits(big, bcast)
    ref = np.moveaxis(C @ so3.skew(v), -1, -3)  # (B, 3, n, 3): column k of each block
    np.testing.assert_allclose(bcast, ref, rtol=0, atol=1e-12 * max(np.abs(ref).max(), 1.0))
