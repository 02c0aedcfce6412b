import numpy as np
import pytest

from stereovs.vision import render as r, track as tr

from .conftest import line_errors


@pytest.mark.parametrize("noise", [2.0, 5.0])
@pytest.mark.parametrize("blur", [0.0, 1.5])
def test_tracker_accuracy_regression(rig, scene, noise, blur):
    """Contrast 200, edges ≥ 150 px, prediction off by (1.5, −1) px: RMS offset ≤ 0.05 px, angle ≤ 0.02°."""
    offs, angs = [], []
    for seed in range(4):
        v = r.render(rig.left, scene, noise_sigma=noise, blur_sigma=blur, rng=seed)
        assert np.all(v.lengths >= 150)
        m = tr.track_lines(v.image, v.segments + np.array([1.5, -1.0]))
        assert not np.any(m.lost)
        o, a = line_errors(m.lines, v.lines, v.segments)
        offs.append(o)
        angs.append(a)
        assert np.all(m.inlier_ratio > 0.8) and np.all(np.abs(m.contrast - 200) < 15)
        assert np.all(m.rms < 0.1 + 0.04 * noise)
    rms_off = np.sqrt(np.mean(np.square(offs)))
    rms_ang = np.sqrt(np.mean(np.square(angs)))
    assert rms_off <= 0.05 * (0.5 if noise == 2 else 1.0), rms_off
    assert rms_ang <= 0.02 * (0.6 if noise == 2 else 1.0), rms_ang


def test_noise_free_is_unbiased(rig, scene):
    for blur in (0.0, 0.8, 1.5):
        v = r.render(rig.left, scene, blur_sigma=blur, dtype=np.float32)
        m = tr.track_lines(v.image, v.segments + 1.0)
        o, a = line_errors(m.lines, v.lines, v.segments)
        assert o.max() < 0.005 and a.max() < 0.002, (blur, o, a)


def test_orientation_polarity_and_segments(rig, scene):
    v = r.render(rig.left, scene, noise_sigma=2, rng=1)
    m = tr.track_lines(v.image, v.segments)
    assert np.all(m.lines[:, :2] * v.lines[:, :2] > -1e-9)  # keeps the prediction's orientation
    # the triangle is bright inside; GT edges are oriented with the inside on their − side
    assert np.all(m.polarity == -1)
    assert np.abs(m.segments - v.segments).max() < 12  # ends within a corner zone (acute 60° corners)
    wrong = tr.track_lines(v.image, v.segments, polarity=np.ones(3))
    assert np.all(wrong.lost)


def test_loss_occlusion_low_contrast_and_leaving(rig, scene):
    v = r.render(rig.left, scene, noise_sigma=2, rng=2)
    img = v.image.copy()
    # occlude the whole first edge with a grey band
    mask = np.zeros_like(img)
    import cv2

    cv2.line(mask, tuple(np.rint(v.segments[0, 0]).astype(int)), tuple(np.rint(v.segments[0, 1]).astype(int)), 255, 30)
    img[mask > 0] = 128
    m = tr.track_lines(img, v.segments)
    assert m.lost[0] and m.reasons[0] == "few_inliers" and np.all(np.isnan(m.lines[0]))
    assert not m.lost[1] or not m.lost[2]
    faint = r.render(rig.left, scene, foreground=36, background=30, noise_sigma=2, rng=2)
    mf = tr.track_lines(faint.image, faint.segments)
    assert np.all(mf.lost) and set(mf.reasons) <= {"low_contrast", "few_inliers"}
    out = tr.track_lines(v.image, v.segments + np.array([700.0, 0.0]))
    assert np.all(out.lost) and set(out.reasons) == {"out_of_image"}


def test_occluders_skip_the_samples_near_another_part(rig):
    """A bright bar crossing a bright square's edge: without occluders the edge is biased where
    they merge; with the bar as an occluder the edge is measured on its free length only."""
    import numpy as np

    cam = rig.left
    sq = np.array([[-0.05, -0.05, 1.0], [0.05, -0.05, 1.0], [0.05, 0.05, 1.0], [-0.05, 0.05, 1.0]])
    bar = np.array([[0.045, -0.012, 1.0], [0.09, -0.03, 1.0], [0.09, 0.0, 1.0], [0.045, 0.018, 1.0]])
    v = r.render(cam, [sq, bar], blur_sigma=1.0, dtype=np.float32)
    edge = v.segments[1][None]  # the square's right edge, partly under the bar
    px, _ = cam.project_points(bar)
    plain = tr.track_lines(v.image, edge)
    occl = tr.track_lines(v.image, edge, occluders=[px[None]])
    o_plain, _ = line_errors(plain.lines, v.lines[1:2], v.segments[1:2])
    o_occl, a_occl = line_errors(occl.lines, v.lines[1:2], v.segments[1:2])
    assert o_occl[0] < 0.01 and a_occl[0] < 0.01 and o_plain[0] > 5 * o_occl[0]
    assert occl.n_expected[0] < plain.n_expected[0] - 10 and not occl.lost[0]
    # covered entirely: reported occluded, not searched
    whole = np.array([[0.03, -0.07, 1.0], [0.07, -0.07, 1.0], [0.07, 0.07, 1.0], [0.03, 0.07, 1.0]])
    hid = tr.track_lines(v.image, edge, occluders=[cam.project_points(whole)[0][None]])
    assert hid.lost[0] and hid.reasons == ["occluded"] and hid.n_expected[0] == 0


def test_lines_beyond_the_image_next_to_long_ones(rig, scene):
    """A line whose samples lie beyond the image bottom, tracked with a longer one (padding)."""
    import numpy as np

    v = r.render(rig.left, scene, noise_sigma=2, rng=3)
    far = np.array([[[100.0, 450.0], [130.0, 520.0]]])  # below the 400-row image
    m = tr.track_lines(v.image, np.concatenate([v.segments, far]))
    assert not m.lost[:3].any() and m.lost[3] and m.reasons[3] == "out_of_image"


def test_occluder_planes_fast_path_equals_the_general_one():
    import numpy as np

    rng = np.random.default_rng(0)
    base = np.array([[0.0, 0.0], [10.0, 0.0], [12.0, 8.0], [1.0, 9.0]])
    occ = [base[None] + rng.normal(0, 1, (2, 4, 2)) + [30.0 * i, 5.0] for i in range(3)]
    occ[1] = occ[1][:, ::-1]  # the other orientation
    occ.append(None)
    (Pf, uf), (Pg, ug) = tr._uniform_planes(occ, 4), tr._general_planes(occ, 4)
    assert np.array_equal(uf, ug) and uf[:3].all() and not uf[3].any()
    X = rng.uniform(-10, 110, (50, 2))

    def bound(P):  # the max over each polygon's half-planes at the points: (M, points, Q)
        return (X[None, :, None, None, 0] * P[:, None, ..., 0] + X[None, :, None, None, 1] * P[:, None, ..., 1]
                + P[:, None, ..., 2]).max(-1)

    np.testing.assert_allclose(bound(Pf)[:3], bound(Pg)[:3], atol=1e-9)


def test_lines_of_several_images_in_any_order_equal_one_image_at_a_time(rig, scene):
    """The batch reads each line's profiles from its own image: interleaved image indices, a
    float image and predictions crossing the image border give the per-image results."""
    a = r.render(rig.left, scene, noise_sigma=3.0, blur_sigma=1.0, rng=0)
    b = r.render(rig.left, scene, noise_sigma=3.0, blur_sigma=1.0, rng=1)
    imgs = [a.image, b.image.astype(float)]
    segs = np.concatenate([a.segments, b.segments + np.array([0.5, -0.5])])
    segs[2] += np.array([0.0, -250.0])  # partly above the image
    idx = np.array([0, 1, 0, 1, 0, 1])
    order = np.array([0, 3, 1, 4, 2, 5])  # lines of image 0 and 1 interleaved
    pol = np.array([1.0, 0.0, -1.0, 1.0, 0.0, 1.0])
    both = tr.track_lines(imgs, segs[order], pol[order], idx)
    for k in (0, 1):
        sel = idx == k
        one = tr.track_lines(imgs[k], segs[order][sel], pol[order][sel])
        ref = both.select(np.flatnonzero(sel))
        n = one.points.shape[1]
        assert np.array_equal(one.lost, ref.lost) and np.array_equal(one.reason_code, ref.reason_code)
        np.testing.assert_allclose(one.lines, ref.lines, atol=1e-9)
        np.testing.assert_allclose(one.segments, ref.segments, atol=1e-9)
        np.testing.assert_array_equal(one.n_inliers, ref.n_inliers)
        np.testing.assert_array_equal(one.inliers, ref.inliers[:, :n])
        assert not ref.inliers[:, n:].any()


def test_argmax_rows_is_numpy_argmax_over_axis_0():
    """The edge search's argmax over the step rows gives np.argmax's indices, ties to the first
    row, with -inf, signed zeros and NaN columns."""
    rng = np.random.default_rng(3)
    for trial in range(200):
        X = rng.integers(-3, 4, (int(rng.integers(1, 16)), int(rng.integers(1, 400)))).astype(np.float32)
        X[rng.random(X.shape) < 0.2 * (trial % 2)] = -np.inf
        X[rng.random(X.shape) < 0.1 * (trial % 3 == 0)] = -0.0
        X[rng.random(X.shape) < 0.03 * (trial % 5 == 0)] = np.nan
        assert np.array_equal(tr._argmax_rows(X), np.argmax(X, 0)), trial


def test_inlier_summaries_equal_tracked_fits_and_a_plain_median_irls(rig, scene):
    """The tracker's per-line inlier centroid/spread (from fit_tukey's moment sums) equal
    edge_fits.tracked_fits on the same points; its MAD-scaled IRLS equals a plain per-line
    reference (np.median, one line at a time) to rounding."""
    from stereovs.vision import fit
    from stereovs.vision.edge_fits import tracked_fits

    v = r.render(rig.left, scene, noise_sigma=2, rng=5)
    m = tr.track_lines(v.image, v.segments + np.array([0.7, -0.4]), polarity=None)
    assert not m.lost.any()
    f = tracked_fits(m)
    np.testing.assert_allclose(m.centroid, f["centroid"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.spread, f["spread"], rtol=1e-9)
    cfg = tr.TrackConfig()
    for i in range(len(m)):
        # the edge points within 5 px of the tracked line: inliers and some rejected ones
        P = m.points[i]
        with np.errstate(invalid="ignore"):
            Q = P[np.abs(P @ m.lines[i, :2] + m.lines[i, 2]) < 5.0]
        assert len(Q) > m.inliers[i].sum() >= 100
        line, _, _ = fit.fit_tls(Q)
        for _ in range(cfg.iterations):
            res = Q @ line[:2] + line[2]
            sc = max(1.4826 * np.median(np.abs(res)), cfg.min_scale)
            u = res / (cfg.tukey_c * sc)
            wt = np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
            line, _, _ = fit.fit_tls(Q, wt)
        got, _, _, _ = fit.fit_tukey(Q, np.ones(len(Q), bool), c=cfg.tukey_c, min_scale=cfg.min_scale,
                                     iterations=cfg.iterations)
        got = fit.orient_lines(got, line)
        assert np.abs(got - line).max() < 1e-9, (i, got, line)


def test_an_image_lower_than_a_profile_is_read_pixel_by_pixel():
    """A 28-px-high image (profiles of 33 px: no column view): the near-horizontal edge is found
    from the clipped profiles, within 0.02 px of the truth."""
    H, W = 28, 160
    yy, xx = np.mgrid[0:H, 0:W]
    d = (yy + 0.5 - 14.0) - 0.02 * (xx + 0.5 - 80.0)  # edge at y = 14 + 0.02 (x − 80), pixel corners at integers
    img = (40.0 + 160.0 / (1.0 + np.exp(-d / 0.6))).astype(np.float32)
    m = tr.track_lines(img, np.array([[[10.0, 12.9], [150.0, 15.5]]]), config=tr.TrackConfig(min_inliers=15))
    assert not m.lost[0], m.reasons
    x = np.array([20.0, 80.0, 140.0])
    y_fit = -(m.lines[0, 0] * x + m.lines[0, 2]) / m.lines[0, 1]
    y_true = 13.5 + 0.02 * (x + 0.5 - 80.0)  # in OpenCV pixel centres
    assert np.abs(y_fit - y_true).max() < 0.02, y_fit - y_true
