import numpy as np
import pytest

from stereovs.errors import GeometryError
from stereovs.geometry.camera import Camera
from stereovs.vision import render as r


def _area(P):
    x, y = P[:, 0], P[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_exact_coverage_area_and_bounds():
    P = np.array([[10.3, 5.7], [80.9, 20.2], [40.1, 70.6]])
    cov = r.coverage(P, 100, 80)
    assert cov.min() >= 0 and cov.max() <= 1
    assert abs(cov.sum() - _area(P)) < 1e-9
    # reversed orientation gives the same coverage
    assert np.allclose(r.coverage(P[::-1], 100, 80), cov)
    # a pixel-aligned square covers exactly its pixels (pixel i spans [i-0.5, i+0.5])
    sq = np.array([[1.5, 1.5], [4.5, 1.5], [4.5, 3.5], [1.5, 3.5]])
    c = r.coverage(sq, 8, 6)
    expect = np.zeros((6, 8)); expect[2:4, 2:5] = 1
    assert np.allclose(c, expect)


def _distance_to_polygon(pts, P):
    """Distance (px) of points ``(M, 2)`` to the boundary of polygon ``P (N, 2)``."""
    A, B = P, np.roll(P, -1, axis=0)
    d = B - A
    t = np.clip(np.einsum("mnc,nc->mn", pts[:, None] - A[None], d) / np.einsum("nc,nc->n", d, d), 0, 1)
    return np.linalg.norm(pts[:, None] - (A[None] + t[..., None] * d[None]), axis=-1).min(-1)


@pytest.mark.parametrize("P", [np.array([[10.3, 5.7], [80.9, 20.2], [40.1, 70.6]]),
                               np.array([[35.2, 8.1], [74.0, 33.3], [22.9, 61.7], [51.5, 40.0]]),
                               np.array([[-5.0, 12.25], [63.125, 40.5], [12.0, 77.75]])])
def test_coverage_is_exactly_zero_off_the_polygon(P):
    """Rows of the running sum leave no rounding residue right of the polygon: every pixel with
    coverage > 0 has its cell within reach of the polygon (centre ≤ √2/2 px from its boundary or
    inside); before the snap ~1e-14 filled the bounding box's rows beside a triangle."""
    cov = r.coverage(P, 100, 80)
    ys, xs = np.nonzero(cov > 0)
    full = r._coverage_supersampled(P, 100, 80, 16)
    inside = full[ys, xs] > 0
    far = _distance_to_polygon(np.stack([xs, ys], -1).astype(float), P) > np.sqrt(0.5) + 1e-9
    assert not np.any(far & ~inside), (int(np.count_nonzero(far & ~inside)), cov[ys, xs][far & ~inside][:5])


def test_coverage_clipped_by_image_and_supersampling_agrees():
    P = np.array([[-50.0, -20.0], [130.0, 10.0], [30.0, 140.0]])
    cov = r.coverage(P, 100, 80)
    ss = r._coverage_supersampled(P, 100, 80, 16)
    assert np.abs(cov - ss).max() < 0.1
    assert abs(cov.sum() - ss.sum()) / cov.sum() < 0.01


def test_render_ground_truth_and_seed(rig, scene):
    a = r.render(rig.left, scene, noise_sigma=3, blur_sigma=1, rng=5)
    b = r.render(rig.left, scene, noise_sigma=3, blur_sigma=1, rng=5)
    assert np.array_equal(a.image, b.image) and a.image.dtype == np.uint8
    assert len(a.lines) == 3 and np.all(a.lengths > 150)
    # GT lines pass through both end points and are oriented p0 → p1
    h = np.concatenate([a.segments, np.ones((3, 2, 1))], -1)
    assert np.abs(np.einsum("nkc,nc->nk", h, a.lines)).max() < 1e-9
    d = a.segments[:, 1] - a.segments[:, 0]
    assert np.all(d[:, 0] * a.lines[:, 1] - d[:, 1] * a.lines[:, 0] > 0)
    # contrast: foreground inside, background outside
    f = r.render(rig.left, scene, foreground=200, background=50, dtype=np.float32)
    assert f.image.dtype == np.float32
    assert f.image.max() == pytest.approx(200) and f.image.min() == pytest.approx(50)


def test_behind_camera_clip_or_raise():
    cam = Camera(np.array([[500.0, 0, 100], [0, 500, 80], [0, 0, 1]]), np.eye(3), np.zeros(3), 200, 160)
    poly = np.array([[-0.2, -0.1, 1.0], [0.2, -0.1, 1.0], [0.0, 0.1, -0.5]])
    with pytest.raises(GeometryError, match="behind"):
        r.render(cam, poly, behind="raise")
    v = r.render(cam, poly, behind="clip")
    assert v.clipped.sum() == 1 and len(v.lines) == 4
    assert np.all(np.isfinite(v.segments))
    assert v.coverage.sum() > 100


def test_objects():
    assert len(r.rectangle().edges) == 4
    bars = r.two_bars()
    assert len(bars.polygons) == 2 and len(bars.edges) == 8
    tri = r.triangle(rotation_deg=20)
    d = np.diff(np.vstack([tri.polygons[0], tri.polygons[0][:1]]), axis=0)
    ang = np.degrees(np.arctan2(np.abs(d[:, 1]), np.abs(d[:, 0])))
    assert np.all(np.minimum(ang, 180 - ang) >= 19.9)  # no near-horizontal edge
    with pytest.raises(GeometryError):
        r.PlanarObject((np.zeros((2, 3)),))


def test_coverage_box_is_the_full_coverage_restricted_to_the_box():
    rng = np.random.default_rng(4)
    for _ in range(20):
        P = rng.uniform([-30, -30], [130, 110], size=(int(rng.integers(3, 7)), 2))
        full = r.coverage(P, 100, 80)
        x0, y0, box = r.coverage_box(P, 100, 80)
        out = np.zeros_like(full)
        out[y0 : y0 + box.shape[0], x0 : x0 + box.shape[1]] = box
        assert np.array_equal(out, full)
    # entirely outside: an empty box, and no coverage
    x0, y0, box = r.coverage_box(np.array([[-50.0, 10], [-20, 10], [-30, 40]]), 100, 80)
    assert box.size == 0 and r.coverage(np.array([[-50.0, 10], [-20, 10], [-30, 40]]), 100, 80).sum() == 0


def test_blur_of_the_painted_box_is_the_full_image_blur(rig, scene):
    import cv2

    for obj in (scene, scene.transformed(t=[0.23, 0.0, 0.0])):  # inside, and cut by the image border
        v = r.render(rig.left, obj, blur_sigma=1.3, dtype=np.float64)
        sharp = r.render(rig.left, obj, dtype=np.float64).image
        ks = 2 * int(np.ceil(4.0 * 1.3)) + 1
        full = cv2.GaussianBlur(sharp, (ks, ks), 1.3, borderType=cv2.BORDER_REPLICATE)
        assert np.abs(v.image - full).max() < 1e-9
