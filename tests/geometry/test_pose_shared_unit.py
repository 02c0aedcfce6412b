"""The pose from lines with one reference for the batch and unit weights (the servo loop's
case, whose weight-independent sums are computed once) gives the bits of the general path
with weights of one, valid and degenerate problems alike, alone or inside a batch."""

from __future__ import annotations

import numpy as np
import pytest

from stereovs.geometry import pose, so3


def _problem(rng, B, n=3, parallel_every=0):
    v_ref = rng.standard_normal((n, 3))
    v_ref /= np.linalg.norm(v_ref, axis=-1, keepdims=True)
    p_ref = rng.standard_normal((n, 3))
    w_ref = np.cross(p_ref, v_ref)
    R = so3.exp(rng.standard_normal((B, 3)) * 0.3)
    t = rng.standard_normal((B, 3)) * 0.1
    # current lines: v = Rᵀ v_ref, w = Rᵀ (w_ref − t × v_ref), plus a little noise
    v = np.einsum("bji,kj->bki", R, v_ref) + 1e-3 * rng.standard_normal((B, n, 3))
    w = np.einsum("bji,bkj->bki", R, w_ref[None] - np.cross(t[:, None], v_ref[None])) + 1e-3 * rng.standard_normal((B, n, 3))
    if parallel_every:
        v[::parallel_every] = v[::parallel_every, :1]  # all directions parallel: not a valid problem
    return v_ref, w_ref, v, w


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("parallel_every", [0, 5])
@pytest.mark.parametrize("residuals", [False, True])
def test_unit_weights_give_the_bits_of_the_general_path(seed, parallel_every, residuals):
    rng = np.random.default_rng(seed)
    v_ref, w_ref, v, w = _problem(rng, 257, parallel_every=parallel_every)
    unit = pose.estimate(v_ref, w_ref, v, w, sign_rule=False, residuals=residuals)
    general = pose.estimate(v_ref, w_ref, v, w, weights=np.ones(v.shape[:-1]), sign_rule=False, residuals=residuals)
    assert bool(parallel_every) == (not unit.valid.all())
    for name in ("R", "t", "valid", "spread", "residual_rms"):
        assert np.array_equal(getattr(unit, name), getattr(general, name), equal_nan=True), name
    for i in (0, 1, 5, 256):  # a problem alone: the same bits as in the batch
        one = pose.estimate(v_ref, w_ref, v[i:i + 1], w[i:i + 1], sign_rule=False, residuals=residuals)
        assert np.array_equal(one.R[0], unit.R[i]) and np.array_equal(one.t[0], unit.t[i])


def test_unit_weights_recover_the_pose():
    rng = np.random.default_rng(9)
    v_ref, w_ref, _, _ = _problem(rng, 1)
    R = so3.exp(rng.standard_normal((50, 3)) * 0.4)
    t = rng.standard_normal((50, 3)) * 0.2
    # lines of the reference seen from T_ref_cur = (R, t): v = Rᵀ v_ref, w = Rᵀ (w_ref − t × v_ref)
    v = np.einsum("bji,kj->bki", R, v_ref)
    w = np.einsum("bji,bkj->bki", R, w_ref[None] - np.cross(t[:, None], v_ref[None]))
    est = pose.estimate(v_ref, w_ref, v, w, sign_rule=False, residuals=True)
    assert est.valid.all()
    np.testing.assert_allclose(est.R, R, atol=1e-12)
    np.testing.assert_allclose(est.t, t, atol=1e-12)
    assert np.all(est.residual_rms < 1e-12)
