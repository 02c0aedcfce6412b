"""The component kernels of plucker_tasks give the bits of the numpy expressions they replace."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from stereovs.control import plucker_tasks as pt


def _same_bits(a, b):
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.signbit(a), np.signbit(b))


@given(st.integers(0, 2**32 - 1), st.sampled_from([1, 2, 3, 4, 7]), st.integers(1, 9))
def test_pinv_apply_is_the_einsum(seed, B, n):
    rng = np.random.default_rng(seed)
    H = rng.standard_normal((B, n, 3)) * np.exp(rng.uniform(-8, 8, (B, 1, 1)))
    H[rng.random(B) < 0.3] = 0.0  # zero matrices (singular runs): signed zeros matter
    e = np.where(rng.random((B, n)) < 0.2, 0.0, rng.standard_normal((B, n)))
    U, S, Vt = np.linalg.svd(H, full_matrices=False)
    smax = np.maximum(S[:, :1], 1e-300)
    Sinv = np.where(S > 1e-6 * smax, 1.0 / np.where(S > 0, S, 1.0), 0.0)
    _same_bits(pt._pinv_apply(Vt, Sinv, U, e), np.einsum("bji,bj,bkj,bk->bi", Vt, Sinv, U, e))


@given(st.integers(0, 2**32 - 1), st.sampled_from([1, 3, 5]), st.integers(1, 6))
def test_normal_matrix_is_the_einsum(seed, B, n):
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((B, n, 3))
    valid = rng.random((B, n)) < 0.7
    v = np.where(valid[..., None], v, 0.0)
    v[..., 1] = np.where(rng.random((B, n)) < 0.3, -0.0, v[..., 1])
    ref = valid.sum(-1)[:, None, None] * np.eye(3) - np.einsum("bni,bnj->bij", v, v)
    _same_bits(pt._normal_matrix(v, valid.sum(-1)), ref)


def test_mask_replaces_non_finite_values_like_nan_to_num():
    x = np.array([[[1.0, np.nan, np.inf], [2.0, 3.0, -np.inf]]])
    valid = np.array([[True, False]])
    _same_bits(pt._mask(x, valid), np.where(valid[..., None], np.nan_to_num(x), 0.0))


@given(st.integers(0, 2**32 - 1), st.sampled_from(["squared", "distance"]))
def test_translation_matrix_rows_are_the_kinematics_rows(seed, form):
    from stereovs.geometry import kinematics

    rng = np.random.default_rng(seed)
    v = rng.standard_normal((50, 4, 3))
    w = rng.standard_normal((50, 4, 3)) * np.exp(rng.uniform(-5, 5, (50, 4, 1)))
    valid = rng.random((50, 4)) < 0.8
    H, s = pt.translation_matrix(v, w, valid, form)
    vm, wm = np.where(valid[..., None], v, 0.0), np.where(valid[..., None], w, 0.0)
    d = np.linalg.norm(wm, axis=-1)
    rows = kinematics.half_squared_distance_rate_row(vm, wm)
    if form == "distance":
        with np.errstate(invalid="ignore", divide="ignore"):
            rows = np.where((d > 0)[..., None], rows / d[..., None], 0.0)
    _same_bits(H, np.where(valid[..., None], rows, 0.0))
    _same_bits(s, 0.5 * d * d if form == "squared" else d)
