import numpy as np

from stereovs.vision import fit


def test_tls_exact_and_weighted():
    t = np.linspace(-50, 50, 40)
    P = np.stack([10 + 0.6 * t, 20 + 0.8 * t], -1)
    l, rms, sw = fit.fit_tls(P)
    assert rms < 1e-6 and abs(np.hypot(l[0], l[1]) - 1) < 1e-12
    assert np.abs(P @ l[:2] + l[2]).max() < 1e-9
    Q = np.vstack([P, [[100.0, -100.0]]])
    w = np.r_[np.ones(40), 0.0]
    l2, _, _ = fit.fit_tls(Q, w)
    assert np.abs(P @ l2[:2] + l2[2]).max() < 1e-9


def test_tukey_rejects_outliers_batch():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 200, 200)
    base = np.stack([100 + 0.3 * t, 50 + t], -1)
    P = np.stack([base + rng.normal(0, 0.1, base.shape) for _ in range(3)])
    P[:, :30, 0] += rng.uniform(2, 5, (3, 30))  # 15 % gross outliers
    plain, _, _ = fit.fit_tls(P)
    rob, inl, rms, scale = fit.fit_tukey(P, np.ones(P.shape[:-1], bool))
    truth = fit.line_through(base[0], base[-1])
    off_plain = np.abs(plain[:, 2] - fit.orient_lines(truth, plain)[2])
    d = np.abs(np.einsum("bnk,bk->bn", base[None].repeat(3, 0), rob[:, :2]) + rob[:, 2:3]).max(-1)
    assert np.all(d < 0.05) and np.all(off_plain > 0.1)
    assert np.all(inl[:, :30].sum(-1) == 0) and np.all(inl[:, 30:].mean(-1) > 0.95)
    assert np.all((rms > 0.05) & (rms < 0.2))


def test_segment_endpoints_order_and_orientation():
    l = fit.line_through(np.array([0.0, 0.0]), np.array([10.0, 10.0]))
    P = np.array([[5.0, 5.0], [1.0, 1.0], [8.0, 8.0], [20.0, 20.0]])
    e = fit.segment_endpoints(l, P, np.array([1, 1, 1, 0], bool))
    assert np.allclose(e, [[1, 1], [8, 8]])
    assert np.allclose(fit.orient_lines(-l, l), l)
    assert abs(fit.line_angle_deg(l, -l)) < 1e-9


def test_tukey_empty_sets_and_initial_line():
    """A set without points gives a NaN line and the minimum scale; ``init`` converges to the same line (IRLS, to 1e-4)."""
    rng = np.random.default_rng(3)
    t = np.linspace(0, 100, 80)
    P = np.stack([t, 0.5 * t + 3 + rng.normal(0, 0.1, t.size)], -1)
    P = np.stack([P, P + np.array([0.0, 40.0])])
    W = np.ones(P.shape[:-1], bool)
    W[1] = False
    lines, inl, rms, scale = fit.fit_tukey(P, W, min_scale=0.05)
    assert np.all(np.isnan(lines[1])) and not inl[1].any() and scale[1] == 0.05
    assert np.isfinite(lines[0]).all() and inl[0].mean() > 0.9
    again, _, _, _ = fit.fit_tukey(P[0], W[0], min_scale=0.05, init=lines[0] + np.array([0.0, 0.0, 0.5]))
    np.testing.assert_allclose(again, lines[0], atol=1e-4)
