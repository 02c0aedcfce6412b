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
