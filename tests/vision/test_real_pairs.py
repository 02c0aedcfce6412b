"""A second real pair with ground truth (issue 12): Middlebury 2006 *Aloe*, fetched from Debian's
``opencv-doc`` by ``.ci/real-pairs`` (``make test`` runs it), and the residual gate of the matcher.

The Aloe figures of ``docs/vision.md`` come from ``benchmarks/bench_stereo_match.py``; the bounds
here leave a margin for other OpenCV builds."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from stereovs.errors import ConfigError, GeometryError
from stereovs.vision import detect as det, ground_truth as gt, stereo_match as sm

ROOT = Path(__file__).resolve().parents[2]


def _bench(name):
    spec = importlib.util.spec_from_file_location(f"test_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


rp = _bench("real_pairs")


@pytest.fixture(scope="module")
def bench():
    return _bench("bench_stereo_match")


@pytest.fixture(scope="module", params=[1, 2], ids=["full", "half"])
def aloe(request):
    if not rp.available():
        pytest.fail(f"the Aloe pair is missing from {rp.aloe_dir()}: run 'bash .ci/real-pairs' (make test does)")
    calib, left, right, disp = rp.aloe(request.param)
    return request.param, calib, left, right, disp, rp.depth(disp, request.param)


def test_aloe_ground_truth_is_the_left_views_disparity_in_pixels(aloe):
    """Independent of the matcher: the right image moved by the ground truth (``x_right = x_left − d``)
    matches the left image far better than with half or twice the disparity, or one pixel off."""
    import cv2

    factor, calib, left, right, disp, _ = aloe
    gl, gr = (det.to_gray(im).astype(np.float32) for im in (left, right))
    H, W = disp.shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    known = np.isfinite(disp)

    def residual(d):
        mx = np.where(known, xs - d, -1e4).astype(np.float32)
        warped = cv2.remap(gr, mx, ys, cv2.INTER_LINEAR, borderValue=np.nan)
        r = np.abs(gl - warped)[known & (xs - d > 2)]
        return float(np.nanmean(r))

    best = residual(disp)
    assert best < 10.0, best
    for other in (0.5 * disp, 2.0 * disp):
        assert residual(other) > 2.0 * best
    for other in (disp + 1.0, disp - 1.0):
        assert residual(other) > 1.1 * best
    assert calib.rig.left.width == W and calib.rig.left.height == H and W == 1282 // factor


def test_ours_beats_both_baselines_on_aloe(aloe, bench):
    """Default settings against the LBD mutual-best and naive matchers on the same images."""
    factor, calib, left, right, disp, depth = aloe
    min_len = sm.StereoMatchSettings.for_image(left.shape[1], left.shape[0]).min_length_px
    s = {}
    for name, fn in (("ours", lambda: sm.detect_stereo_lines(calib, left, right).endpoints),
                     ("lbd", lambda: bench.lbd_mutual_best(calib, left, right, min_len)),
                     ("naive", lambda: bench.naive(calib, left, right, min_len))):
        s[name] = gt.summary(gt.line_depth_errors(calib.rig.left, fn(), depth))
    ours = s["ours"]
    assert ours["lines"] >= 45 and ours["share_within"] >= 0.95, s
    assert ours["median_rel_depth_error"] <= 0.006, s
    for base in ("lbd", "naive"):
        assert s[base]["share_within"] <= ours["share_within"] - 0.15, s
        assert ours["median_rel_depth_error"] <= 0.5 * s[base]["median_rel_depth_error"], s


def test_residual_gate_removes_exactly_the_high_residual_lines(aloe):
    """Default output = the gate-off output minus its aligned lines whose residual exceeds
    ``max_align_rms_ratio`` (default 1.5) times the median residual of those lines; ``counts``
    says how many."""
    _, calib, left, right, _, _ = aloe
    W, H = left.shape[1], left.shape[0]
    off = sm.detect_stereo_lines(calib, left, right, sm.StereoMatchSettings.for_image(W, H, max_align_rms_ratio=np.inf))
    on = sm.detect_stereo_lines(calib, left, right)
    assert np.count_nonzero(off.aligned) >= sm.RESIDUAL_GATE_MIN_PAIRS
    med = np.median(off.align_rms[off.aligned])
    ratio = sm.StereoMatchSettings().max_align_rms_ratio
    assert ratio == 1.5
    keep = ~(off.aligned & (off.align_rms > ratio * med))
    assert 0 < np.count_nonzero(~keep) == on.counts["high_residual"]
    np.testing.assert_array_equal(on.endpoints, off.endpoints[keep])
    assert np.all(on.align_rms[on.aligned] <= ratio * med)


def test_residual_gate_needs_a_population(bench):
    """Fewer than RESIDUAL_GATE_MIN_PAIRS accepted pairs (a rendered object): the gate is not applied."""
    rig, left, right, _ = bench.rendered()
    on = sm.detect_stereo_lines(rig, left, right)
    off = sm.detect_stereo_lines(rig, left, right, sm.StereoMatchSettings.for_image(600, 400, max_align_rms_ratio=np.inf))
    assert 0 < len(on) < sm.RESIDUAL_GATE_MIN_PAIRS and "high_residual" not in on.counts
    np.testing.assert_array_equal(on.endpoints, off.endpoints)


@pytest.mark.parametrize("bad", [0.5, -1.0, float("nan"), "2", True])
def test_residual_gate_setting_is_checked(bad):
    with pytest.raises(ConfigError, match="max_align_rms_ratio"):
        sm.StereoMatchSettings.for_image(640, 480, max_align_rms_ratio=bad)


def test_downsample_pair_is_block_means_and_drops_unknown_blocks():
    rng = np.random.default_rng(3)
    L = rng.integers(0, 256, (7, 9, 3)).astype(np.uint8)
    R = rng.integers(0, 256, (7, 9)).astype(np.uint8)
    D = rng.uniform(10, 20, (7, 9))
    D[0, 0] = np.nan
    l2, r2, d2 = gt.downsample_pair(L, R, D, 2)
    assert l2.shape == (3, 4, 3) and r2.shape == (3, 4) and d2.shape == (3, 4)
    np.testing.assert_allclose(l2.astype(float), L[:6, :8].reshape(3, 2, 4, 2, 3).mean((1, 3)), atol=0.5)
    np.testing.assert_allclose(r2.astype(float), R[:6, :8].reshape(3, 2, 4, 2).mean((1, 3)), atol=0.5)
    assert np.isnan(d2[0, 0]) and np.isfinite(d2).sum() == 11
    np.testing.assert_allclose(d2[1:, 1:], D[2:6, 2:8].reshape(2, 2, 3, 2).mean((1, 3)) / 2)
    same = gt.downsample_pair(L, R, D, 1)
    assert same[0] is not None and np.array_equal(same[2], D, equal_nan=True)
    for bad in (0, 1.5, -2):
        with pytest.raises(GeometryError, match="factor"):
            gt.downsample_pair(L, R, D, bad)
    with pytest.raises(GeometryError, match="differ in size"):
        gt.downsample_pair(L, R[:6], D, 2)


def test_read_disparity_png_scale_unknown_and_errors(tmp_path):
    import cv2

    img = np.array([[0, 10], [20, 255]], np.uint8)
    cv2.imwrite(str(tmp_path / "d.png"), img)
    d = gt.read_disparity_png(tmp_path / "d.png", scale=2.0)
    assert np.isnan(d[0, 0]) and d[0, 1] == 5.0 and d[1, 1] == 127.5
    with pytest.raises(GeometryError, match="no such file"):
        gt.read_disparity_png(tmp_path / "missing.png")
    cv2.imwrite(str(tmp_path / "c.png"), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(GeometryError, match="c.png is not a one-channel"):
        gt.read_disparity_png(tmp_path / "c.png")
    with pytest.raises(GeometryError, match="scale"):
        gt.read_disparity_png(tmp_path / "d.png", scale=0.0)


def test_docs_vision_quotes_the_measured_aloe_figures(aloe):
    """The "ours (defaults)" rows of docs/vision.md for Aloe and Aloe ½ are what the matcher gives now."""
    import re

    factor, calib, left, right, _, depth = aloe
    label = "Aloe" if factor == 1 else "Aloe ½"
    text = (ROOT / "docs" / "vision.md").read_text(encoding="utf-8")
    row = re.search(rf"^\| {re.escape(label)} \| ours \(defaults\) \| (\d+) \| ([0-9.]+) % \| ([0-9.]+) % \|", text, re.M)
    assert row, f"docs/vision.md has no {label} / ours (defaults) row"
    s = gt.summary(gt.line_depth_errors(calib.rig.left, sm.detect_stereo_lines(calib, left, right).endpoints, depth))
    med, share = row.group(2), row.group(3)
    assert s["lines"] == int(row.group(1))
    assert f"{100 * s['median_rel_depth_error']:.{len(med.split('.')[1])}f}" == med
    assert f"{100 * s['share_within']:.{len(share.split('.')[1])}f}" == share


def test_tables_printer_reads_the_benchmark_output(tmp_path, capsys):
    """``benchmarks/stereo_match_tables.py`` prints the figures it is given, and says when a pair is missing."""
    import json

    tables = _bench("stereo_match_tables")
    row = {"lines": 12, "evaluated": 11, "median_rel_depth_error": 0.00123, "share_within_5pct": 0.975, "ms_per_pair": 99.4,
           "ms_ratio_to_lbd_mutual_best": 1.234, "mixed_pixels_excluded": {"lines": 12, "evaluated": 10,
                                                                          "median_rel_depth_error": 0.001, "share_within_5pct": 1.0}}
    pair = {m: dict(row) for m in ("ours", "lbd_mutual_best", "naive", "ours_with_edge_fit")}
    data = {"benchmarks": {"stereo_match": {"motorcycle": pair, "aloe": {"available": False, "reason": "no files"}}}}
    f = tmp_path / "b.json"
    f.write_text(json.dumps(data))
    assert tables.main([str(f)]) == 0
    out = capsys.readouterr().out
    assert "| Motorcycle | ours (defaults) | 12 | 0.123 % | 97.5 % | 99 | 1.23 |" in out
    assert "| Aloe | — | not available: no files |" in out
    assert tables.main([]) == 2


def test_large_images_are_also_searched_at_half_size(aloe):
    """Above MULTISCALE_DIAGONAL_PX the default adds the half-size pass; on the full-size Aloe
    pair it finds far more lines at a share within 5 % still ≥ 95 % (57 lines without it)."""
    factor, calib, left, right, _, depth = aloe
    W, H = left.shape[1], left.shape[0]
    s = sm.StereoMatchSettings.for_image(W, H)
    large = np.hypot(W, H) > sm.MULTISCALE_DIAGONAL_PX
    assert s.detection_scales == ((1.0, 0.5) if large else (1.0,))
    if not large:
        return
    multi = gt.summary(gt.line_depth_errors(calib.rig.left, sm.detect_stereo_lines(calib, left, right, s).endpoints, depth))
    single = gt.summary(gt.line_depth_errors(calib.rig.left, sm.detect_stereo_lines(
        calib, left, right, sm.StereoMatchSettings.for_image(W, H, detection_scales=(1.0,))).endpoints, depth))
    assert multi["lines"] >= 2 * single["lines"] and multi["lines"] >= 120, (multi, single)
    assert multi["share_within"] >= 0.95 and multi["median_rel_depth_error"] <= 0.006, multi


def test_half_size_segments_land_on_the_full_size_edges(bench, left_origin_rig):
    """Segments detected at scale 0.5 are mapped back to full-size pixels: on the rendered
    triangle the matched left segments found at half size alone lie on the exact image edges
    (two of the three with both end points within 0.15 px — the third, found at half size with
    an angle error, is off by up to 0.9 px at one end; a wrong pixel-centre convention would
    move every edge by 0.35–0.7 px), and the two-polygon pair reconstructs within 0.1 % of the
    exact depth."""
    from stereovs.vision import render as r

    scene = r.thesis_scene().transformed(t=[0.1, 0.0, 0.0])
    L, R = r.render_stereo(left_origin_rig, scene, rng=0, noise_sigma=2, blur_sigma=0.8)
    W, H = left_origin_rig.left.width, left_origin_rig.left.height
    found = sm.detect_stereo_lines(left_origin_rig, L.image, R.image, sm.StereoMatchSettings.for_image(
        W, H, detection_scales=(0.5,), min_length_px=40.0))
    assert len(found) == 3
    dist = np.abs(np.einsum("nkc,ec->nke", found.seg_left, L.lines[:, :2]) + L.lines[None, None, :, 2])
    near = dist.min(-1)  # (lines, 2 end points): distance to the closest true edge line
    assert np.count_nonzero(near.max(-1) < 0.15) >= 2, near
    rig, left, right, depth = bench.rendered()
    found = sm.detect_stereo_lines(rig, left, right, sm.StereoMatchSettings.for_image(600, 400, detection_scales=(0.5,)))
    e = gt.line_depth_errors(rig.left, found.endpoints, depth)
    assert len(found) >= 4 and np.nanmedian(e) <= 1e-3, e


@pytest.mark.parametrize("bad", [(), (0.0,), (1.5,), (0.5, 0.5), ("a",), float("nan"), None])
def test_detection_scales_are_checked(bad):
    with pytest.raises(ConfigError, match="detection_scales"):
        sm.StereoMatchSettings(detection_scales=bad)


def test_detection_scales_accept_a_number_or_a_list():
    assert sm.StereoMatchSettings(detection_scales=0.5).detection_scales == (0.5,)
    assert sm.StereoMatchSettings(detection_scales=[1, 0.5]).detection_scales == (1.0, 0.5)
