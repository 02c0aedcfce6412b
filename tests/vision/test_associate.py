import numpy as np

from stereovs.vision import associate as a, render as r


def test_model_to_image_swapped_missing_and_clutter(rig, scene):
    v = r.render(rig.left, scene)
    pred = v.segments + np.array([3.0, -2.0])  # a prediction a few pixels off
    perm = np.array([2, 0, 1])
    det = v.segments[perm]
    p2d, d2p, _ = a.match_segments(pred, det)
    assert np.array_equal(perm[p2d], [0, 1, 2])
    # a missing detection gives −1; a clutter segment is not matched
    clutter = np.array([[[10.0, 10.0], [60.0, 380.0]]])
    det2 = np.concatenate([det[:2], clutter])
    p2d, d2p, _ = a.match_segments(pred, det2)
    assert p2d[perm[2]] == -1 and d2p[2] == -1
    assert np.array_equal(np.sort(p2d[p2d >= 0]), [0, 1])
    # reversed segments (other orientation) still match: association is unoriented
    p2d, _, _ = a.match_segments(pred, det[:, ::-1])
    assert np.array_equal(perm[p2d], [0, 1, 2])


def test_stereo_matching_epipolar_and_depth(rig, scene):
    L, R = r.render_stereo(rig, scene)
    perm = np.array([1, 2, 0])
    l2r, r2l, cost = a.match_stereo(rig, L.segments, R.segments[perm])
    assert np.array_equal(perm[l2r], [0, 1, 2])
    # a right image without the first edge: that left edge stays unmatched
    l2r, _, _ = a.match_stereo(rig, L.segments, R.segments[1:])
    assert l2r[0] == -1 and np.array_equal(l2r[1:], [0, 1])
    # a segment displaced vertically leaves the epipolar band
    moved = R.segments.copy()
    moved[0] += np.array([0.0, 250.0])
    l2r, _, _ = a.match_stereo(rig, L.segments[:1], moved[:1])
    assert l2r[0] == -1
    # opposite polarity is refused
    l2r, _, _ = a.match_stereo(rig, L.segments, R.segments, polarity_left=np.ones(3), polarity_right=-np.ones(3))
    assert np.all(l2r == -1)


def test_endpoints_3d(rig, scene):
    L, R = r.render_stereo(rig, scene)
    rec = rig.reconstruct(L.lines, R.lines)
    X = a.endpoints_3d(rig, rec.v, rec.w, L.segments)
    assert np.abs(X - L.edges3d).max() < 1e-9
