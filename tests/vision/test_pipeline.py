import numpy as np
import pytest

from stereovs.errors import GeometryError
from stereovs.geometry import plucker
from stereovs.vision import render as r
from stereovs.vision.pipeline import StereoLineTracker


def _gt(scene):
    E = scene.edges
    return E, *plucker.from_points(E[:, 0], E[:, 1])


def _render(rig, scene, seed, **kw):
    kw.setdefault("noise_sigma", 3.0)
    kw.setdefault("blur_sigma", 1.0)
    L, R = r.render_stereo(rig, scene, rng=seed, **kw)
    return L.image, R.image


def test_initialise_with_model_and_accuracy(rig, scene):
    E, vg, wg = _gt(scene)
    trk = StereoLineTracker(rig)
    res = trk.initialise(*_render(rig, scene, 0), model_segments=E)
    assert res.reason == ["ok"] * 3 and not res.lost.any()
    ang = np.degrees(np.arccos(np.clip(np.sum(res.v * vg, -1), -1, 1)))  # oriented like the model
    assert np.all(ang < 0.3), ang
    assert np.abs(res.w - wg).max() < 2e-3
    assert np.abs(res.endpoints - E).max() < 0.02
    q = res.quality_left
    assert np.all(q.n_inliers > 100) and np.all(q.contrast > 150)


def test_initialise_without_model_finds_three_lines(rig, scene):
    E, vg, wg = _gt(scene)
    trk = StereoLineTracker(rig)
    res = trk.initialise(*_render(rig, scene, 1))
    assert len(res) == 3 and not res.lost.any()
    d = np.abs(res.v @ vg.T)
    assert sorted(np.argmax(d, 1).tolist()) == [0, 1, 2] and np.all(d.max(1) > np.cos(np.radians(0.3)))


def test_tracks_motion_with_prediction_and_loses_occluded_line(rig, scene):
    E, vg, wg = _gt(scene)
    trk = StereoLineTracker(rig)
    trk.initialise(*_render(rig, scene, 2), model_segments=E)
    moved = scene.transformed(t=[0.004, -0.003, 0.0])
    res = trk.update(*_render(rig, moved, 3))  # constant-position prediction, ~5 px motion
    E2, vg2, wg2 = _gt(moved)
    assert not res.lost.any() and np.abs(res.w - wg2).max() < 2e-3
    # a predicted pose takes a larger motion
    far = scene.transformed(t=[0.02, 0.0, 0.0])
    res = trk.update(*_render(rig, far, 4), predicted_lines=far.edges)
    assert not res.lost.any()
    # occlude edge 0 in the left image only: reported lost with NaN, never stale
    L, R = r.render_stereo(rig, far, rng=5, noise_sigma=3)
    import cv2

    img = L.image.copy()
    cv2.line(img, *[tuple(np.rint(p).astype(int)) for p in L.segments[0]], 30, 40)
    res = trk.update(img, R.image)
    assert res.lost[0] and res.reason[0].startswith("left:") and np.all(np.isnan(res.v[0]))
    assert not res.lost[1:].any()
    # unoccluded again, and moved by ~10 px (beyond the search radius): recovered by re-detection
    back = far.transformed(t=[0.008, 0.0, 0.0])
    res = trk.update(*_render(rig, back, 6))
    E3, vg3, wg3 = _gt(back)
    assert not res.lost.any() and res.recovered[0], (res.reason, res.recovered)
    assert np.abs(res.w - wg3).max() < 3e-3


def test_line_leaving_the_image(rig, scene):
    E, _, _ = _gt(scene)
    trk = StereoLineTracker(rig)
    trk.initialise(*_render(rig, scene, 7), model_segments=E)
    gone = scene.transformed(t=[0.6, 0.0, 0.0])  # entirely out of both images
    res = trk.update(*_render(rig, gone, 8), predicted_lines=gone.edges)
    assert res.lost.all() and all(":out_of_image" in s for s in res.reason)
    assert np.all(np.isnan(res.endpoints))


def test_bad_inputs(rig, scene):
    trk = StereoLineTracker(rig)
    L, R = _render(rig, scene, 9)
    with pytest.raises(GeometryError, match="differ in size"):
        trk.update(L, R[:-1])
    with pytest.raises(GeometryError, match="calibration"):
        trk.update(L[:-2], R[:-2])
    with pytest.raises(GeometryError, match="behind"):
        trk.initialise(L, R, model_segments=scene.edges - np.array([0, 0, 2.0]))


def test_image_segment_predictions_polarity_and_occluders(rig, scene):
    """Per-image 2D predictions (not the images of one 3D segment), known polarities, occluders."""
    E, vg, wg = _gt(scene)
    L, R = r.render_stereo(rig, scene, rng=11, noise_sigma=2.0, blur_sigma=1.0)
    pred = (L.segments, R.segments)
    pol = (-np.ones(3), -np.ones(3))  # the triangle is bright inside, on the − side of its edges
    trk = StereoLineTracker(rig)
    res = trk.initialise(L.image, R.image, model_image_segments=pred, polarity=pol)
    assert not res.lost.any() and np.all(trk.polarity[0] == -1)
    assert np.abs(res.w - wg).max() < 2e-3
    res = trk.update(L.image, R.image, predicted_segments=pred)
    assert not res.lost.any()
    # the wrong polarity finds no edge
    bad = StereoLineTracker(rig, recover=False)
    assert bad.initialise(L.image, R.image, model_image_segments=pred, polarity=(np.ones(3), np.ones(3))).lost.all()
    # an occluder over edge 0 of the left image hides it (and it is not searched for again)
    cover = np.array([[-40.0, -40.0], [640.0, -40.0], [640.0, 440.0], [-40.0, 440.0]])
    occ = ([cover[None], None, None], [None, None, None])
    res = trk.update(L.image, R.image, predicted_segments=pred, occluders=occ)
    assert res.lost[0] and res.reason[0] == "left:occluded" and not res.recovered[0] and not res.lost[1:].any()
    with pytest.raises(GeometryError, match="not both"):
        trk.update(L.image, R.image, predicted_lines=E, predicted_segments=pred)
    with pytest.raises(GeometryError, match="pair"):
        trk.update(L.image, R.image, predicted_segments=L.segments)
    with pytest.raises(GeometryError, match="polarity"):
        trk.initialise(L.image, R.image, model_image_segments=pred, polarity=(np.full(3, 2.0), np.ones(3)))
