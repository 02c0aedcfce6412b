"""The articulated law's kernels give the bits of the public functions they stand for."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.control import articulated_tasks as at
from stereovs.geometry import plucker


def _lines(rng, B, parallel_every=0):
    p1, p2 = rng.normal(size=(B, 3)), rng.normal(size=(B, 3))
    d1 = rng.normal(size=(B, 3))
    d2 = rng.normal(size=(B, 3))
    if parallel_every:
        d2[::parallel_every] = -d1[::parallel_every]  # exactly parallel (opposite orientation)
        d2[1::parallel_every] = d1[1::parallel_every] + 1e-9 * rng.normal(size=(len(d2[1::parallel_every]), 3))
    v1, w1 = plucker.from_point_direction(p1, d1)
    v2, w2 = plucker.from_point_direction(p2, d2)
    return v1, w1, v2, w2


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0, 3, 7]))
def test_closest_points_kernel_has_the_bits_of_plucker(seed, parallel_every):
    v1, w1, v2, w2 = _lines(np.random.default_rng(seed), 40, parallel_every)
    m1, m2, _, _ = plucker.closest_points(v1, w1, v2, w2)
    k1, k2, _ = plucker.closest_feet(v1, w1, v2, w2, np.sum(v1 * v2, axis=-1))
    np.testing.assert_array_equal(k1, m1)
    np.testing.assert_array_equal(k2, m2)


def test_joint_measurement_masks_non_finite_and_parallel_lines():
    rng = np.random.default_rng(3)
    v1, w1, v2, w2 = _lines(rng, 30, parallel_every=5)
    v2[4] = np.nan  # a line not reconstructed
    w1[9, 1] = np.inf
    psi, Z, P, sing = at.joint_measurement(v1, w1, v2, w2, 1.0)
    assert sing[4] and sing[9] and sing[0] and sing[1]  # non-finite; parallel and nearly parallel
    assert np.all(np.isfinite(psi)) and np.all(np.isfinite(Z)) and np.all(np.isfinite(P))
    np.testing.assert_array_equal(Z[sing], np.tile([0.0, 0.0, 1.0], (sing.sum(), 1)))
    # the regular ones: the axis point is the midpoint of plucker's closest points, ψ the signed angle
    ok = ~sing
    m1, m2, _, _ = plucker.closest_points(v1[ok], w1[ok], v2[ok], w2[ok])
    np.testing.assert_array_equal(P[ok], 0.5 * (m1 + m2))
    c = np.cross(v1[ok], v2[ok])
    np.testing.assert_allclose(psi[ok], np.arctan2(np.linalg.norm(c, axis=-1), np.sum(v1[ok] * v2[ok], axis=-1)), atol=1e-15)
    # the same bits with every line finite (the path without the cleaning copies)
    psi2, Z2, P2, sing2 = at.joint_measurement(v1[ok], w1[ok], v2[ok], w2[ok], 1.0)
    np.testing.assert_array_equal(psi2, psi[ok])
    np.testing.assert_array_equal(P2, P[ok])
    np.testing.assert_array_equal(Z2, Z[ok])
