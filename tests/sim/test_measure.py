"""The simulator's measurement chain against independent, point-by-point computations."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs import StereoRig
from stereovs.geometry import image_lines, se3, so3
from stereovs.sim import measure
from stereovs.sim.scenario import StopSpec

RIG = StereoRig.thesis()


def _poses(seed, B, spread=0.3):
    rng = np.random.default_rng(seed)
    seg = rng.normal(size=(3, 2, 3)) * 0.1
    T_rig_obj = se3.make(so3.exp(rng.normal(size=(B, 3)) * spread), rng.normal(size=(B, 3)) * 0.1 + [0, 0, 1.0])
    return seg, se3.inverse(T_rig_obj), T_rig_obj


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_homogeneous_image_points_match_point_by_point_projection(seed):
    seg, T_obj_rig, T_rig_obj = _poses(seed, 7)
    hs = measure.image_points_h(RIG, T_obj_rig, seg)
    hs_per_run = measure.image_points_h(RIG, T_obj_rig, np.broadcast_to(seg, (7,) + seg.shape))
    for h, h2, cam in zip(hs, hs_per_run, RIG.cameras):
        for b in range(7):
            for k in range(3):
                for e in range(2):
                    X = T_rig_obj[b, :3, :3] @ seg[k, e] + T_rig_obj[b, :3, 3]
                    ref = cam.K @ (cam.R @ X + cam.t)
                    np.testing.assert_allclose(h[b, k, e], ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(h, h2, rtol=1e-12, atol=1e-9)  # rigid path = general path


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_lines_from_homogeneous_points_are_the_oriented_lines_through_the_pixels(seed):
    seg, T_obj_rig, _ = _poses(seed, 5)
    h = measure.image_points_h(RIG, T_obj_rig, seg)[0]
    l = measure.lines_from_h(h)
    px = h[..., :2] / h[..., 2:]
    ref = image_lines.line_through(px[..., 0, :], px[..., 1, :])
    np.testing.assert_allclose(l, ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(l[..., 0] ** 2 + l[..., 1] ** 2, 1.0, rtol=1e-12)


def test_points_behind_the_camera_give_nan_lines_and_no_visibility():
    seg, T_obj_rig, T_rig_obj = _poses(1, 4)
    T_rig_obj = T_rig_obj.copy()
    T_rig_obj[2, 2, 3] = -1.0  # object behind the rig
    T_obj_rig = se3.inverse(T_rig_obj)
    hs = measure.image_points_h(RIG, T_obj_rig, seg)
    l = measure.lines_from_h(hs[0])
    assert np.isnan(l[2]).all() and np.isfinite(l[[0, 1, 3]]).all()
    vis = measure.visibility(RIG, T_obj_rig, seg, StopSpec())
    assert not vis.in_front[2] and not vis.in_image[2]
    assert np.isnan(vis.px_left[2]).all()


def test_rigid_and_articulated_paths_give_one_run_the_same_bits_alone_or_in_a_batch():
    seg, T_obj_rig, _ = _poses(3, 9)
    for s in (seg, np.broadcast_to(seg, (9,) + seg.shape)):
        batch = measure.image_points_h(RIG, T_obj_rig, s)
        for i in (0, 4, 8):
            one = measure.image_points_h(RIG, T_obj_rig[i:i + 1], s if s.ndim == 3 else s[i:i + 1])
            for a, b in zip(one, batch):
                np.testing.assert_array_equal(a[0], b[i])
