import numpy as np
import pytest
from hypothesis import given

from stereovs import Camera, StereoRig
from stereovs.geometry import plucker as lines
from stereovs.errors import GeometryError, ReconstructionError
from stereovs.geometry import image_lines, so3
from stereovs.geometry.camera import intrinsics
from tests.geometry.strategies import segments_in_front

RIG = StereoRig.thesis()


def test_thesis_rig_names_and_numbers():
    np.testing.assert_allclose(RIG.left.K, [[1200, 0, 300], [0, 1200, 200], [0, 0, 1]])
    np.testing.assert_allclose(RIG.left.t, [0.1, 0, 0])   # the thesis's "right" camera
    np.testing.assert_allclose(RIG.left.center, [-0.1, 0, 0])
    np.testing.assert_allclose(RIG.right.center, [0.1, 0, 0])
    assert RIG.baseline == pytest.approx(0.2)
    assert (RIG.left.width, RIG.left.height) == (600, 400)


@given(segments_in_front())
def test_projected_line_passes_through_projected_points_with_orientation(seg):
    p, q = seg[0]
    v, w = lines.from_points(p, q)
    for cam in RIG.cameras:
        l = cam.project_lines(v, w)
        pp, _ = cam.project_points(np.array([p, q, 0.3 * p + 0.7 * q]))
        np.testing.assert_allclose(pp @ l[:2] + l[2], 0, atol=1e-8)
        # oriented like p → q
        ref = image_lines.line_through(pp[0], pp[1])
        np.testing.assert_allclose(l, ref, atol=1e-9)


@given(segments_in_front(n=4))
def test_project_then_reconstruct_returns_the_line(segs):
    v, w = lines.from_points(segs[:, 0], segs[:, 1])
    ll, lr = RIG.project_lines(v, w)
    rec = RIG.reconstruct(ll, lr)
    assert rec.valid.all()
    np.testing.assert_allclose(rec.v, v, atol=1e-9)
    np.testing.assert_allclose(rec.w, w, atol=1e-9)
    assert np.all(rec.conditioning > 1e-3)


def test_reconstruction_with_a_rotated_general_rig():
    rng = np.random.default_rng(5)
    K = intrinsics(800, 820, 320, 240)
    left = Camera(K, so3.exp([0.02, -0.05, 0.01]), [0.12, 0.01, 0.0], 640, 480, "left")
    right = Camera(K, so3.exp([-0.03, 0.04, 0.02]), [-0.11, 0.0, 0.02], 640, 480, "right")
    rig = StereoRig(left, right)
    p = rng.normal(size=(50, 3)) * 0.2 + [0, 0, 1.2]
    q = rng.normal(size=(50, 3)) * 0.2 + [0, 0, 1.2]
    v, w = lines.from_points(p, q)
    rec = rig.reconstruct(*rig.project_lines(v, w))
    ok = rec.conditioning > 1e-2
    assert ok.sum() > 40
    np.testing.assert_allclose(rec.v[ok], v[ok], atol=1e-8)
    np.testing.assert_allclose(rec.w[ok], w[ok], atol=1e-8)


def test_flipped_image_line_orientation_gives_same_line():
    v, w = lines.from_points([-0.1, -0.1, 1.0], [0.1, 0.12, 1.1])
    ll, lr = RIG.project_lines(v, w)
    v2, w2 = RIG.reconstruct_lines(ll, -lr)
    np.testing.assert_allclose(v2, v, atol=1e-12)   # orientation follows the left line
    v3, w3 = RIG.reconstruct_lines(-ll, lr)
    np.testing.assert_allclose(v3, -v, atol=1e-12)
    np.testing.assert_allclose(w3, -w, atol=1e-12)


def test_line_parallel_to_baseline_is_singular():
    v, w = lines.from_points([-0.2, 0.05, 1.0], [0.2, 0.05, 1.0])  # horizontal, like the baseline
    ll, lr = RIG.project_lines(v, w)
    with pytest.raises(ReconstructionError, match="coplanar with the two camera centres"):
        RIG.reconstruct_lines(ll, lr)
    rec = RIG.reconstruct(ll, lr)
    assert not rec.valid and rec.conditioning < 1e-9 and np.isnan(rec.v).all()
    vn, _ = RIG.reconstruct_lines(ll, lr, on_singular="nan")
    assert np.isnan(vn).all()


def test_conditioning_falls_like_sine_of_angle_to_baseline():
    conds = []
    for phi in np.deg2rad([1, 2, 4, 8]):
        d = np.array([np.cos(phi), np.sin(phi), 0])
        v, w = lines.from_points([0, 0.05, 1.0] - 0.1 * d, [0, 0.05, 1.0] + 0.1 * d)
        conds.append(RIG.reconstruct(*RIG.project_lines(v, w)).conditioning)
    ratios = np.array(conds[1:]) / np.array(conds[:-1])
    np.testing.assert_allclose(ratios, 2.0, rtol=0.02)


def test_line_through_a_camera_centre():
    v, w = lines.from_points(RIG.left.center, [0.0, 0.1, 1.0])
    with pytest.raises(GeometryError, match="optical centre"):
        RIG.left.project_lines(v, w)
    ll = RIG.left.project_lines(v, w, on_degenerate="nan")
    assert np.isnan(ll).all()
    lr = RIG.right.project_lines(v, w)
    rec = RIG.reconstruct(ll, lr)
    assert not rec.valid


def test_batch_mode_masks_only_the_bad_lines():
    p = np.array([[-0.2, 0.05, 1.0], [-0.1, -0.1, 1.0], [0.0, 0.0, 1.2]])
    q = np.array([[0.2, 0.05, 1.0], [0.1, 0.12, 1.1], [0.05, 0.2, 1.3]])
    v, w = lines.from_points(p, q)
    rec = RIG.reconstruct(*RIG.project_lines(v, w))
    assert rec.valid.tolist() == [False, True, True]
    np.testing.assert_allclose(rec.v[1:], v[1:], atol=1e-9)


def test_epipolar_geometry():
    rng = np.random.default_rng(2)
    K = intrinsics(900, 900, 300, 200)
    rig = StereoRig(
        Camera(K, so3.exp([0.01, 0.1, 0.0]), [0.1, 0.0, 0.01], name="left"),
        Camera(K, so3.exp([0.0, -0.1, 0.02]), [-0.1, 0.01, 0.0], name="right"),
    )
    X = rng.normal(size=(20, 3)) * 0.3 + [0, 0, 1.5]
    xl, _ = rig.left.project_points(X)
    xr, _ = rig.right.project_points(X)
    hl, hr = np.c_[xl, np.ones(20)], np.c_[xr, np.ones(20)]
    F = rig.fundamental_matrix()
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", hl, F, hr), 0, atol=1e-9)
    e_l, e_r = rig.epipoles()
    np.testing.assert_allclose(e_l @ F, 0, atol=1e-9)    # e_lᵀ F = 0
    np.testing.assert_allclose(F @ e_r, 0, atol=1e-9)    # F e_r = 0
    # H∞ maps directions: a point at infinity d images to K R d in each camera
    d = np.array([0.1, -0.2, 1.0])
    xi_l = rig.left.K @ rig.left.R @ d
    xi_r = rig.right.K @ rig.right.R @ d
    h = rig.infinite_homography() @ xi_r
    np.testing.assert_allclose(h / h[2], xi_l / xi_l[2], atol=1e-10)


@pytest.mark.parametrize(
    "kw,msg",
    [
        (dict(K=np.diag([-1.0, 1, 1])), "focal"),
        (dict(K=np.array([[1.0, 0, 0], [1, 1, 0], [0, 0, 1]])), "upper triangular"),
        (dict(R=np.diag([1.0, 1, -1])), "rotation"),
        (dict(t=[np.nan, 0, 0]), "NaN"),
        (dict(width=0), "image size"),
    ],
)
def test_bad_camera_is_rejected_with_reason(kw, msg):
    base = dict(K=intrinsics(100, 100, 50, 50), R=np.eye(3), t=np.zeros(3), width=100, height=100)
    base.update(kw)
    with pytest.raises(GeometryError, match=msg):
        Camera(**base)


def test_interpretation_plane_contains_the_line():
    p, q = np.array([0.1, 0.0, 1.0]), np.array([0.0, 0.2, 1.3])
    v, w = lines.from_points(p, q)
    for cam in RIG.cameras:
        pi = cam.interpretation_plane(cam.project_lines(v, w))
        for X in (p, q, cam.center):
            assert abs(pi[:3] @ X + pi[3]) < 1e-9
