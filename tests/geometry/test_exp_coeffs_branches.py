"""The exponential's coefficients of a batch whose angles are all above or all below the Taylor
threshold (one branch computed) equal those of the same angles inside a mixed batch (both
branches and ``np.where``), bit for bit, and match the closed forms."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.geometry import se3, so3

angles = st.lists(st.floats(0.0, 3.0), min_size=1, max_size=20)


@settings(max_examples=60, deadline=None)
@given(angles, st.sampled_from([1e-7, 1e-5, 1.0]))
def test_one_branch_batches_give_the_bits_of_a_mixed_batch(th, scale):
    th2 = (np.asarray(th) * scale) ** 2
    mixed = np.concatenate([th2, [1e-12, 1.0]])  # one angle below, one above 1e-4 rad
    for f in (se3._exp_coeffs, so3._rodrigues_coeffs):
        alone, inside = f(th2), f(mixed)
        for x, y in zip(alone, inside):
            np.testing.assert_array_equal(x, y[: th2.size])


def test_coefficients_against_the_closed_forms():
    th = np.array([2e-5, 5e-5, 0.3, 1.0, 2.5])
    for sel in (th < 1e-4, th > 1e-4):  # each branch alone
        t = th[sel]
        a_rod, b_rod, b, c = se3._exp_coeffs(t * t)
        np.testing.assert_allclose(a_rod, np.sin(t) / t, rtol=1e-15)
        # below 1e-4 rad the closed forms cancel: compare with their series to one more term
        small = t.max() < 1e-4
        ref_b = 0.5 - t**2 / 24 + t**4 / 720 if small else (1 - np.cos(t)) / t**2
        ref_c = 1 / 6 - t**2 / 120 + t**4 / 5040 if small else (t - np.sin(t)) / t**3
        np.testing.assert_allclose(b_rod, ref_b, rtol=1e-14)
        np.testing.assert_allclose(b, b_rod, rtol=1e-12)
        np.testing.assert_allclose(c, ref_c, rtol=1e-12)
        np.testing.assert_array_equal(np.stack(so3._rodrigues_coeffs(t * t)), np.stack([a_rod, b_rod]))
