import cv2
import numpy as np
import pytest

from stereovs.errors import GeometryError
from stereovs.vision import detect as d, render as r
from stereovs.vision.fit import line_angle_deg


@pytest.fixture(scope="module")
def view(rig, scene):
    return r.render(rig.left, scene, noise_sigma=2, blur_sigma=0.7, rng=3)


def _match(segs, view):
    """For each GT edge: (mean signed end-point offset along the GT normal, angle) of the closest detection."""
    out = []
    for i in range(len(view.lines)):
        ang = line_angle_deg(segs.lines if hasattr(segs, "lines") else segs, view.lines[i])
        e = segs.endpoints if hasattr(segs, "endpoints") else segs
        dist = np.abs(e.mean(1) @ view.lines[i, :2] + view.lines[i, 2])
        k = int(np.argmin(ang + dist))
        out.append(((e[k] @ view.lines[i, :2] + view.lines[i, 2]).mean(), ang[k], dist[k]))
    return np.array(out)


def test_lsd_offset_measured_against_renderer(view):
    """Raw OpenCV LSD is shifted by −(0.5/scale − 0.5) on both axes; solve the shift from 3 edges."""
    raw = d._lsd(view.image, 0.8) - d.lsd_offset(0.8)
    from stereovs.vision.fit import line_through

    rows, rhs = [], []
    for i in range(3):
        L = view.lines[i]
        ang = line_angle_deg(line_through(raw[:, 0], raw[:, 1]), L)
        k = int(np.argmin(ang + np.abs(raw.mean(1) @ L[:2] + L[2])))
        rows.append(L[:2])
        rhs.append((raw[k] @ L[:2] + L[2]).mean())
    shift, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    assert np.allclose(shift, -0.125, atol=0.04), shift
    assert d.lsd_offset(0.8) == pytest.approx(0.125)
    corrected = d.detect(view.image, "lsd", refine=False)
    err = _match(corrected, view)
    assert np.all(np.abs(err[:, 0]) < 0.05), err


@pytest.mark.parametrize("method", d.DETECTORS)
def test_detectors_find_triangle(view, method):
    segs = d.detect(view.image, method, min_length=100)
    assert len(segs) == 3
    err = _match(segs, view)
    assert np.all(np.abs(err[:, 0]) < 0.05) and np.all(err[:, 1] < 0.05), err
    # oriented with the bright side positive: the triangle centre is inside, on the + side
    c = view.segments[:, 0].mean(0)
    assert np.all(segs.lines @ np.r_[c, 1.0] > 0)


def test_min_length_filter_and_colour(view):
    short = d.detect(view.image, "lsd", min_length=10)
    none = d.detect(view.image, "lsd", min_length=400)
    assert len(none) == 0 and len(short) >= 3
    colour = np.repeat(view.image[..., None], 3, axis=2)
    assert len(d.detect(colour, "fld", min_length=100)) == 3
    with pytest.raises(GeometryError, match="method"):
        d.detect(view.image, "hough")


def test_roi_detection_keeps_full_image_coordinates(view):
    e = view.segments[0]
    x0, y0 = np.floor(e.min(0) - 10).astype(int)
    x1, y1 = np.ceil(e.max(0) + 10).astype(int)
    segs = d.detect(view.image, "lsd", min_length=100, roi=(x0, y0, x1 - x0, y1 - y0))
    err = _match(segs, view)
    assert err[0, 2] < 0.05


def test_default_min_length_scales_with_the_image(view):
    assert d.default_min_length(741, 500) == pytest.approx(0.016 * np.hypot(741, 500))
    assert d.default_min_length(200, 100) == 10.0
    # the default is the image's: a 2× up-sampled image keeps the segments a 1× image keeps, doubled
    big = cv2.resize(view.image, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
    a, b = d.detect(view.image, "lsd", refine=False), d.detect(big, "lsd", refine=False)
    assert np.all(a.lengths >= d.default_min_length(600, 400)) and np.all(b.lengths >= d.default_min_length(1200, 800))
    assert len(a) >= 3 and len(b) >= 3


def test_robust_uint8_ignores_hot_pixels():
    rng = np.random.default_rng(0)
    img = rng.integers(1000, 3000, (60, 80)).astype(np.uint16)
    img[:, 40:] += 20000
    img[3, 3] = 65535
    g = d.to_gray(img)
    assert g.dtype == np.uint8 and g.shape == img.shape
    # the two halves stay far apart in grey levels (min–max scaling would squeeze them below 90)
    assert g[:, 40:].mean() - g[:, :40].mean() > 180
    # percentiles, monotonic: the order of the levels is kept
    flat = img.ravel().astype(float)
    order = np.argsort(flat, kind="stable")
    assert np.all(np.diff(g.ravel()[order].astype(int)) >= 0)
    assert not d.robust_uint8(np.full((5, 5), 7, np.uint16)).any()
    colour = np.stack([img, img, img], -1)
    assert np.abs(d.to_gray(colour).astype(int) - g).max() <= 1  # BGR → grey rounding
