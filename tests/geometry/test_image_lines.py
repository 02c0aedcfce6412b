"""Image lines from points: results for valid input, clear errors for bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.errors import GeometryError
from stereovs.geometry import image_lines as IL

pix = st.floats(-2000.0, 2000.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.tuples(pix, pix), st.tuples(pix, pix), st.integers(2, 50))
def test_sample_segment_points_are_evenly_spaced_on_the_segment(p, q, n):
    p, q = np.array(p), np.array(q)
    pts = IL.sample_segment(p, q, n)
    assert pts.shape == (n, 2)
    np.testing.assert_allclose(pts[0], p, atol=1e-9)
    np.testing.assert_allclose(pts[-1], q, atol=1e-9)
    steps = np.diff(pts, axis=0)  # equal steps (q − p) / (n − 1)
    np.testing.assert_allclose(steps, np.broadcast_to((q - p) / (n - 1), steps.shape), atol=1e-9)


def test_noise_free_fits_are_the_line_through_the_ends_and_noise_is_the_seeded_draw():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 640, (4, 3, 2))
    q = p + rng.uniform(20, 200, (4, 3, 2))
    exact = IL.noisy_fits(p, q, 0.0, None, 30)  # no rng needed without noise
    np.testing.assert_allclose(exact.line, IL.line_through(p, q), atol=1e-10)
    np.testing.assert_allclose(exact.residual_rms, 0.0, atol=1e-9)
    np.testing.assert_allclose(exact.count, 30.0)
    # with noise: the points of the linspace plus the generator's own uniform draw, refitted
    f = IL.noisy_fits(p, q, 1.5, np.random.default_rng(7), 30)
    s = np.linspace(0.0, 1.0, 30)[:, None]
    pts = p[..., None, :] + s * (q - p)[..., None, :]
    pts = pts + np.random.default_rng(7).uniform(-1.5, 1.5, size=pts.shape)
    np.testing.assert_array_equal(f.line, IL.fit_line_tls(pts).line)
    assert np.all(f.residual_rms > 0) and np.all(f.residual_rms < 1.5)
    # a batch of one broadcasts against many
    b = IL.sample_segment(np.zeros(2), q, 5)
    assert b.shape == (4, 3, 5, 2)


GEN = np.random.default_rng(0)
BAD = [
    # (function, args, words the message must contain)
    (IL.sample_segment, ([0.0, 0.0, 0.0], [1.0, 1.0]), ("sample_segment", "p", "(..., 2)")),
    (IL.sample_segment, ([0.0, 0.0], [[1.0, 1.0, 1.0]]), ("sample_segment", "q", "(..., 2)")),
    (IL.sample_segment, ([np.nan, 0.0], [1.0, 1.0]), ("sample_segment", "p", "NaN")),
    (IL.sample_segment, ([0.0, 0.0], [np.inf, 1.0]), ("sample_segment", "q", "NaN or infinite")),
    (IL.sample_segment, ("ab", [1.0, 1.0]), ("sample_segment", "p", "numbers")),
    (IL.sample_segment, (np.zeros((3, 2)), np.ones((4, 2))), ("sample_segment", "broadcast", "p (3, 2)", "q (4, 2)")),
    (IL.sample_segment, ([0.0, 0.0], [1.0, 1.0], 2.5), ("sample_segment", "n", "integer")),
    (IL.sample_segment, ([0.0, 0.0], [1.0, 1.0], "ten"), ("sample_segment", "n", "integer")),
    (IL.sample_segment, ([0.0, 0.0], [1.0, 1.0], 1), ("sample_segment", "at least 2")),
    (IL.uniform_noise, (np.zeros((5, 3)), 1.0, GEN), ("uniform_noise", "points", "(..., 2)")),
    (IL.uniform_noise, ([[np.nan, 0.0]], 1.0, GEN), ("uniform_noise", "points", "NaN")),
    (IL.uniform_noise, (np.zeros((5, 2)), np.inf, GEN), ("uniform_noise", "half-width", "finite")),
    (IL.uniform_noise, (np.zeros((5, 2)), np.nan, GEN), ("uniform_noise", "half-width")),
    (IL.uniform_noise, (np.zeros((5, 2)), -1.0, GEN), ("uniform_noise", "≥ 0")),
    (IL.uniform_noise, (np.zeros((5, 2)), "1", GEN), ("uniform_noise", "half_width_px")),
    (IL.uniform_noise, (np.zeros((5, 2)), 1.0, 42), ("uniform_noise", "rng", "Generator")),
    (IL.fit_line_tls, (np.zeros((5, 3)),), ("fit_line_tls", "points", "(..., 2)")),
    (IL.fit_line_tls, ([[0.0, 0.0], [1.0, np.nan]],), ("fit_line_tls", "points", "NaN")),
    (IL.fit_line_tls, ([[0.0, 0.0], [1.0, 1.0]], [1.0, 1.0, 1.0]), ("fit_line_tls", "weights", "broadcast")),
    (IL.fit_line_tls, ([[0.0, 0.0], [1.0, 1.0]], "ab"), ("fit_line_tls", "weights", "numbers")),
    (IL.fit_line_tls, ([[0.0, 0.0], [1.0, 1.0]], [1.0, np.nan]), ("fit_line_tls", "weights", "finite")),
    (IL.noisy_fits, ([0.0, 0.0, 0.0], [1.0, 1.0], 1.0, GEN), ("noisy_fits", "p", "(..., 2)")),
    (IL.noisy_fits, ([0.0, 0.0], [np.nan, 1.0], 1.0, GEN), ("noisy_fits", "q", "NaN")),
    (IL.noisy_fits, (np.zeros((3, 2)), np.ones((2, 2)), 1.0, GEN), ("noisy_fits", "broadcast")),
    (IL.noisy_fits, ([0.0, 0.0], [1.0, 1.0], np.inf, GEN), ("noisy_fits", "half-width")),
    (IL.noisy_fits, ([0.0, 0.0], [1.0, 1.0], 1.0, GEN, 0), ("noisy_fits", "points_per_line")),
    (IL.noisy_fits, ([0.0, 0.0], [1.0, 1.0], 1.0, GEN, 1e9 + 0.5), ("noisy_fits", "points_per_line", "integer")),
    (IL.noisy_fits, ([0.0, 0.0], [1.0, 1.0], 1.0, None), ("noisy_fits", "rng")),
]


@pytest.mark.parametrize("func, args, words", BAD, ids=[f"{f.__name__}-{i}" for i, (f, _, _) in enumerate(BAD)])
def test_bad_input_is_a_geometry_error_naming_the_argument(func, args, words):
    with pytest.raises(GeometryError) as exc:
        func(*args)
    msg = str(exc.value)
    for w in words:
        assert w in msg, (w, msg)
