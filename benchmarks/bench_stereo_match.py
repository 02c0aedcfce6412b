"""Stereo line matching on a real pair and a rendered one: our matcher against two baselines.

``run(repeats=5) -> dict``; ``python benchmarks/bench_stereo_match.py`` prints it as JSON.
One thread (``cv2.setNumThreads(1)``, and ``OPENBLAS_NUM_THREADS=1`` when the file is run
directly); every matcher runs in this process on the same images.

Pairs:

* ``motorcycle``: the Middlebury 2014 *Motorcycle* pair shipped by scikit-image
  (``skimage.data.stereo_motorcycle()``, 741×500, down-sampled ×4, ground-truth disparity;
  calibration from its docstring: f = 994.978 px, principal point (311.193, 254.877),
  doffs = 31.086 px, baseline 193.001 mm; ``Z = f·B/(d + doffs)``, ``x_right = x_left − d``).
* ``aloe``, ``aloe_half``: the Middlebury 2006 *Aloe* pair (1282×1110, and 641×555 by block
  means) as OpenCV's samples ship it in Debian's ``opencv-doc`` (``.ci/real-pairs`` fetches it;
  ``benchmarks/real_pairs.py``). Its disparity offset is not shipped, so the depths are
  ``Z = f·B/d`` and the metric is the relative *disparity* error ``|d − d_gt| / d``, an upper
  bound of the relative depth error; the ground truth is whole pixels at full size. Missing
  files give ``{"available": false, ...}`` instead of figures.
* ``rendered``: the thesis triangle and a rectangle (two planar polygons at 1.0 and 1.3 m) rendered
  exactly (:mod:`stereovs.vision.render`, blur σ 0.8 px, noise σ 2) in a 600×400 rig with a
  0.2 m baseline; ground-truth depth from the polygons' planes (NaN outside them).

Matchers:

* ``ours``: :func:`stereovs.vision.stereo_match.detect_stereo_lines` at its defaults
  (FastLineDetector segments, merged, LBD, gates, mutual best, side check, photometric
  alignment, noise-derived conditioning gate);
* ``lbd_mutual_best``: the front end of line-based SLAM systems — LSD (OpenCV's default
  scale 0.8, same minimum length), LBD descriptors, epipolar overlap, angle and depth gates,
  mutual best Hamming match, plane intersection; no merge, no alignment, no side check, no
  conditioning gate (the same building blocks, switched off through the settings);
* ``naive``: LSD in both images, epipolar overlap ≥ 0.5, oriented angle ≤ 10°, depth gate,
  mutual nearest angle, plane intersection (no descriptor).

On Motorcycle also ``lbd_issue_recipe`` (:func:`lbd_issue_recipe`: the LBD front end as issue 12
describes it, with its own LSD, a full Hamming matrix and row-overlap gates; at our minimum
length and at 20, 30 and 40 px). Also ``ours_with_edge_fit`` (``refine=True``: the gradient-centroid edge fit of both
segments before the alignment; accuracy only) and, on Motorcycle, ``ours.diagnostics``
(:func:`_diagnostics`: the error of our left lines with right lines from the true disparity,
and our median disparity error in pixels, and the evaluation checks of :func:`_evaluation_checks`).

Figures per matcher and pair: ``lines``, ``median_rel_depth_error`` and ``share_within_5pct``
(issue 12's metric: :func:`stereovs.vision.ground_truth.line_depth_errors`, 32 points along
each 3D segment projected into the left image against the true depth, a line's error the
median over its points), ``ms_per_pair`` (median CPU time of this process over ``repeats`` runs
— one thread, so the time on one core whatever else loads the machine — both images, from the
raw colour images to the 3D lines; the matchers take turns), ``wall_ms_per_pair`` and
``ms_ratio_to_lbd_mutual_best`` (CPU times); for ours also
``depth_std``: the median of |depth error| / ``depth_std_m`` and the share of lines within one
predicted standard deviation (a calibrated σ gives ≈ 0.67 and ≈ 0.68).

On Motorcycle every matcher also gets ``mixed_pixels_excluded``: the same metric with the
ground-truth pixels on a depth discontinuity skipped (:func:`stereovs.vision.ground_truth.mixed_pixels`:
the block-averaged ground truth gives them the mean of two surfaces), and ``ours`` gets
``evaluation_checks`` (:func:`_evaluation_checks`).
"""

from __future__ import annotations

import os

# one core: OpenBLAS threads off (effective when this file is run directly, before numpy loads)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import json  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from stereovs.geometry.camera import Camera, intrinsics
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import associate, detect as det, edge_refine, fit, ground_truth as gt, render as r, stereo_match as sm


def _sibling(name):
    """A module of this folder, however this file was loaded (run, imported, or by ``stereovs bench``)."""
    import importlib.util
    import sys
    from pathlib import Path

    key = f"stereovs_bench_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, Path(__file__).resolve().parent / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod
        spec.loader.exec_module(mod)
    return sys.modules[key]


real_pairs = _sibling("real_pairs")

MOTORCYCLE = dict(f_px=994.978, cx=311.193, cy=254.877, doffs_px=31.086, baseline_m=0.193001)


def motorcycle():
    """``(calibration, left BGR, right BGR, depth (H, W) m, disparity)`` of the scikit-image Middlebury pair."""
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    calib = gt.rectified_calibration(**MOTORCYCLE, width=left.shape[1], height=left.shape[0], source="motorcycle")
    return calib, left[..., ::-1].copy(), right[..., ::-1].copy(), _depth(disp), disp


def rendered():
    """``(rig, left, right, depth)`` of two planar polygons rendered exactly, depth from their planes."""
    K = intrinsics(1200.0, 1200.0, 300.0, 200.0)
    rig = StereoRig(Camera(K, np.eye(3), np.zeros(3), 600, 400, "left"),
                    Camera(K, np.eye(3), np.array([-0.2, 0.0, 0.0]), 600, 400, "right"))
    tri = r.thesis_scene().transformed(t=[0.06, 0.0, 0.0])
    rect = r.thesis_scene(r.rectangle(0.12, 0.09, rotation_deg=25.0), depth=1.3, tilt_deg=-15.0).transformed(t=[0.22, 0.02, 0.0])
    scene = [rect, tri]  # painted in order: the triangle in front
    L, R = r.render_stereo(rig, scene, rng=0, noise_sigma=2.0, blur_sigma=0.8)
    depth = np.full((400, 600), np.nan)
    ys, xs = np.mgrid[0:400, 0:600]
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T  # z = 1
    for obj in scene:  # later polygons are in front
        P = obj.polygons[0]
        n = np.cross(P[1] - P[0], P[2] - P[0])
        z = (n @ P[0]) / (rays @ n)
        px = P @ K.T
        px = px[:, :2] / px[:, 2:3]
        cov = r.coverage(px, 600, 400)
        depth = np.where(cov >= 0.5, z, depth)  # the surface that covers most of the pixel
    return rig, L.image, R.image, depth


def lbd_mutual_best(calib, left, right, min_length_px):
    """The SLAM-style baseline (see the module doc) through the matcher with its extra stages off."""
    s = sm.StereoMatchSettings(min_length_px=min_length_px, detector="lsd", lsd_scale=det.LSD_SCALE, merge=False, align=False,
                               refine=False, max_side_disagreement=np.inf, max_hamming=256, max_rel_depth_std=1e12)
    return sm.detect_stereo_lines(calib, left, right, s).endpoints


def lbd_issue_recipe(calib, left, right, min_length_px, max_hamming=80, max_angle_deg=5.0, max_disparity_px=250.0):
    """Issue 12's LBD front end as it describes it, for rectified pairs: ``line_descriptor``'s own
    LSD detector (octave 0), LBD descriptors, the full Hamming matrix, epipolar row overlap
    ≥ half the shorter segment, unoriented angle and disparity gates, mutual best Hamming match,
    plane intersection. Not vectorised beyond numpy (the issue's 2.9 s); accuracy only."""
    g = [det.to_gray(im) for im in (left, right)]
    lsd = cv2.line_descriptor.LSDDetector.createLSDDetector()
    bd = cv2.line_descriptor.BinaryDescriptor.createBinaryDescriptor()
    segs, descs = [], []
    for im in g:
        kl = [k for k in lsd.detect(im, 2, 1) if k.octave == 0 and k.lineLength >= min_length_px]
        kl, d = bd.compute(im, kl)
        segs.append(np.array([[[k.startPointX, k.startPointY], [k.endPointX, k.endPointY]] for k in kl]).reshape(-1, 2, 2))
        descs.append(np.zeros((0, 32), np.uint8) if d is None else d)
    (SL, SR), (DL, DR) = segs, descs
    if len(SL) == 0 or len(SR) == 0:
        return np.zeros((0, 2, 3))
    H = np.unpackbits(np.bitwise_xor(DL[:, None], DR[None]), axis=-1).sum(-1)
    yl, yr = np.sort(SL[..., 1], -1), np.sort(SR[..., 1], -1)
    inter = np.minimum(yl[:, None, 1], yr[None, :, 1]) - np.maximum(yl[:, None, 0], yr[None, :, 0])
    shorter = np.minimum((yl[:, 1] - yl[:, 0])[:, None], (yr[:, 1] - yr[:, 0])[None])
    ul, ur = SL[:, 1] - SL[:, 0], SR[:, 1] - SR[:, 0]
    ul, ur = ul / np.linalg.norm(ul, axis=-1, keepdims=True), ur / np.linalg.norm(ur, axis=-1, keepdims=True)
    dx = SL[:, None, :, 0].mean(-1) - SR[None, :, :, 0].mean(-1)
    ok = ((inter > 0.5 * shorter) & (np.abs(ul @ ur.T) > np.cos(np.radians(max_angle_deg))) & (dx > -5.0)
          & (dx < max_disparity_px) & (H <= max_hamming))
    Hm = np.where(ok, H, 10_000)
    bi, bj = Hm.argmin(1), Hm.argmin(0)
    i = np.flatnonzero((Hm[np.arange(len(SL)), bi] < 10_000) & (bj[bi] == np.arange(len(SL))))
    j = bi[i]
    ll = fit.line_through(SL[i, 0], SL[i, 1])
    lr = fit.orient_lines(fit.line_through(SR[j, 0], SR[j, 1]), ll)
    rig = calib.rig
    rec = rig.reconstruct(ll, lr)
    X = associate.endpoints_3d(rig, rec.v, rec.w, SL[i])
    return X[rec.valid]


def naive(calib, left, right, min_length_px):
    """LSD both images, epipolar overlap, angle and depth gates, mutual nearest angle, plane intersection."""
    rig, lenses = sm.rig_and_lenses(calib)
    segs = []
    for img in (left, right):
        d = det.detect(img, "lsd", min_length=min_length_px, refine=False)
        segs.append(d.endpoints)
    SL, SR = segs
    if len(SL) == 0 or len(SR) == 0:
        return np.zeros((0, 2, 3))
    pl = np.sort(sm.epipolar_coordinate(rig, rig.left, SL), -1)
    pr = np.sort(sm.epipolar_coordinate(rig, rig.right, SR), -1)
    inter = np.minimum(pl[:, None, 1], pr[None, :, 1]) - np.maximum(pl[:, None, 0], pr[None, :, 0])
    shorter = np.minimum((pl[:, 1] - pl[:, 0])[:, None], (pr[:, 1] - pr[:, 0])[None, :])
    ul = (SL[:, 1] - SL[:, 0]) / np.linalg.norm(SL[:, 1] - SL[:, 0], axis=-1, keepdims=True)
    ur = (SR[:, 1] - SR[:, 0]) / np.linalg.norm(SR[:, 1] - SR[:, 0], axis=-1, keepdims=True)
    cos = ul @ ur.T
    i, j = np.nonzero((inter >= 0.5 * shorter) & (inter > 0) & (cos >= np.cos(np.radians(10.0))))
    ll = fit.line_through(SL[i, 0], SL[i, 1])
    lr = fit.line_through(SR[j, 0], SR[j, 1])
    rec = rig.reconstruct(ll, lr)
    X = associate.endpoints_3d(rig, rec.v, rec.w, SL[i])
    z = np.stack([c.to_camera(X)[..., 2] for c in rig.cameras])
    ok = rec.valid & np.all((z > 0.05) & (z < 100.0), axis=(0, 2))
    i, j, X = i[ok], j[ok], X[ok]
    keep = sm.mutual_best(i, j, -cos[i, j], len(SL), len(SR))
    return X[keep]


def _ours(calib, left, right, min_length_px):
    return sm.detect_stereo_lines(calib, left, right).endpoints


def _ours_edge_fit(calib, left, right, min_length_px):
    return sm.detect_stereo_lines(calib, left, right, sm.StereoMatchSettings.for_image(
        left.shape[1], left.shape[0], refine=True)).endpoints


def _diagnostics(calib, left, right, disparity) -> dict:
    """Rectified pairs only: where our error comes from.

    ``oracle``: our left segments with right lines computed from the *true* disparity at their
    points (the metric's floor for those lines); ``median_abs_disparity_error_px``: |x_left −
    x_right(row) − d_true| at 20 points of each of our lines, median over points then lines;
    ``median_signed_disparity_error_px`` the same without the absolute value, and both on the
    lines within 10° of vertical (``near_vertical_*``: there a line's disparity is its
    horizontal position, no slope amplifies its localisation error, so what remains is mostly
    an offset between the images and their ground truth — compare the photometric check's
    ``median_px`` in :func:`_evaluation_checks`); ``median_d_plus_doffs_px`` (``f·B/Z`` of the
    lines, median) turns that offset into a relative depth, ``near_vertical_offset_as_rel_depth``;
    ``median_rel_depth_error_offset_removed``: our median against the ground truth plus 0.03,
    0.05 (the photometric check's offset) and 0.07 px.
    """
    found = sm.detect_stereo_lines(calib, left, right)
    rig = calib.rig
    S = found.seg_left
    t = np.linspace(0.05, 0.95, 20)
    P = S[:, :1] + t[None, :, None] * (S[:, 1:] - S[:, :1])
    x = np.clip(np.rint(P[..., 0]).astype(int), 0, left.shape[1] - 1)
    y = np.clip(np.rint(P[..., 1]).astype(int), 0, left.shape[0] - 1)
    d = np.where(np.isfinite(disparity[y, x]), disparity[y, x], np.nan)
    Pr = P - np.stack([d, np.zeros_like(d)], -1)
    lines, _, _ = fit.fit_tls(Pr)
    lines = fit.orient_lines(lines, found.l_right)
    rec = rig.reconstruct(found.l_left, lines)
    X = associate.endpoints_3d(rig, rec.v, rec.w, S)
    oracle = gt.summary(gt.line_depth_errors(rig.left, np.where(rec.valid[:, None, None], X, np.nan), _depth(disparity)))
    lr = found.l_right
    with np.errstate(invalid="ignore", divide="ignore"):
        xr = -(lr[:, 1:2] * P[..., 1] + lr[:, 2:3]) / lr[:, 0:1]
        signed = P[..., 0] - xr - d  # our disparity − the true one, per point (px)
        de = np.nanmedian(np.abs(signed), axis=1)
        ds = np.nanmedian(signed, axis=1)
    u = S[:, 1] - S[:, 0]
    dd = np.nanmedian(np.nanmedian(d, axis=1)) + MOTORCYCLE["doffs_px"]  # d + doffs = f·B/Z
    steep = np.abs(u[:, 1]) >= np.abs(u[:, 0]) * np.tan(np.radians(80.0))  # within 10° of vertical
    return {"oracle_median_rel_depth_error": oracle["median_rel_depth_error"],
            "oracle_share_within_5pct": oracle["share_within"],
            "median_abs_disparity_error_px": float(np.nanmedian(de)),
            "median_signed_disparity_error_px": float(np.nanmedian(ds)),
            "near_vertical_lines": int(np.count_nonzero(steep)),
            "near_vertical_median_signed_disparity_error_px": float(np.nanmedian(ds[steep])) if steep.any() else None,
            "near_vertical_median_abs_disparity_error_px": float(np.nanmedian(de[steep])) if steep.any() else None,
            "median_d_plus_doffs_px": float(dd),
            "near_vertical_offset_as_rel_depth": float(np.nanmedian(ds[steep]) / dd) if steep.any() else None,
            "median_rel_depth_error_offset_removed": _offset_removed(rig, found, disparity),
            "exact_shift_floor": _exact_shift_floor(calib, left, found),
            **_scatter(calib, left, found, disparity)}


def _scatter(calib, left, found, disparity) -> dict:
    """What the lines' error across the line (disparity error × sine of the angle to the epipolar
    lines, px) goes with: Spearman's ρ with the segment length and with the edge contrast (grey
    levels ±2.5 px across the line, median along it). Image noise would make it fall with both."""
    from scipy.stats import spearmanr

    m = MOTORCYCLE
    e = gt.line_depth_errors(calib.rig.left, found.endpoints, _depth(disparity))
    d_px = m["f_px"] * m["baseline_m"] / np.abs(found.endpoints[..., 2]).mean(-1)  # d + doffs
    S = found.seg_left
    u = S[:, 1] - S[:, 0]
    length = np.linalg.norm(u, axis=-1)
    across = e * d_px * np.abs(u[:, 1]) / length
    g = det.to_gray(left).astype(float)
    t = np.linspace(0.1, 0.9, 15)
    P = S[:, :1] + t[None, :, None] * u[:, None]
    n = found.l_left[:, None, :2]

    def grey(Q):
        x = np.clip(np.rint(Q[..., 0]).astype(int), 0, g.shape[1] - 1)
        y = np.clip(np.rint(Q[..., 1]).astype(int), 0, g.shape[0] - 1)
        return g[y, x]

    contrast = np.median(np.abs(grey(P + 2.5 * n) - grey(P - 2.5 * n)), -1)
    ok = np.isfinite(across)
    return {"median_error_across_line_px": float(np.median(across[ok])),
            "rank_correlation_across_error_length": float(spearmanr(length[ok], across[ok])[0]),
            "rank_correlation_across_error_contrast": float(spearmanr(contrast[ok], across[ok])[0])}


def _offset_removed(rig, found, disparity) -> dict:
    """Our median against the ground truth moved by the photometric check's signed offset
    (:func:`_evaluation_checks`, independent of the matcher) and by two other offsets: how much
    of the median a common image-versus-ground-truth offset explains."""
    m = MOTORCYCLE
    out = {}
    for off in (0.03, 0.05, 0.07):
        dep = gt.depth_from_disparity(disparity + off, m["f_px"], m["doffs_px"], m["baseline_m"])
        out[f"{off:g}"] = gt.summary(gt.line_depth_errors(rig.left, found.endpoints, dep))["median_rel_depth_error"]
    return out


def _exact_shift_floor(calib, left, found) -> dict:
    """The alignment's own precision on these edges: our left segments aligned on the left image
    moved by an exact sub-pixel shift (Fourier phase, periodic; segments 20 px away from the
    wrap). ``median_abs_px`` / ``q90_abs_px``: |shift − truth| per pair and end, over the shifts
    0.1, 0.3 and 0.5 px; ``median_bias_px``: the signed median (the bicubic interpolant's own
    error). Compare ``median_abs_disparity_error_px`` against the ground truth."""
    gl = det.to_gray(left).astype(np.float32)
    S = found.seg_left
    S = S[(S[..., 0].min(-1) > 20) & (S[..., 0].max(-1) < gl.shape[1] - 20)]
    F = calib.rig.fundamental_matrix()
    k = np.fft.fftfreq(gl.shape[1])
    spec = np.fft.fft(gl.astype(float), axis=1)
    st = sm.StereoMatchSettings.for_image(gl.shape[1], gl.shape[0])
    err = []
    for shift in (0.1, 0.3, 0.5):
        gr = np.real(np.fft.ifft(spec * np.exp(-2j * np.pi * k * shift)[None], axis=1)).astype(np.float32)
        a = edge_refine.align_pairs(F, gl, gr, S, S, half_width=st.align_half_width_px, n_samples=st.align_samples,
                                    iterations=st.align_iterations, search=st.align_search_px)
        err.append((a.shift[a.ok] - shift).ravel())
    e = np.concatenate(err)
    return {"pairs": int(len(S)), "median_abs_px": float(np.median(np.abs(e))), "q90_abs_px": float(np.quantile(np.abs(e), 0.9)),
            "median_bias_px": float(np.median(e))}


def _evaluation_checks(calib, left, right, depth, disparity) -> dict:
    """Checks of the evaluation itself, independent of the matcher's figures.

    ``principal_point_half_pixel_max_change``: the largest change of a line's error when the
    principal point takes the block-mean convention (``c − 0.375`` px for ×4, both cameras);
    ``photometric_vs_ground_truth``: :func:`stereovs.vision.ground_truth.photometric_residual`
    (15×15 patches on single textured surfaces: how far the images' own correspondence is from
    the ground truth, in px and as relative depth — the level below which no photometric
    matcher can be judged against this ground truth); ``median_by_align_iterations``: our
    median with the alignment's Gauss–Newton loop capped at 3, 10 (default) and 30 iterations
    (it converges: the cap should not set the median's last digit); ``median_of_180_best_predicted``: the median
    error of the 180 lines (issue 12's minimum count) with the smallest predicted relative depth
    standard deviation ``depth_std_m / Z`` — the best a quality gate on our own predicted
    uncertainty could do at that count (``rank_correlation_predicted_std``: Spearman's ρ between
    that prediction and the error); ``settings_sweep``: lines and median at other alignment and
    length settings; ``mixed_share_at_steps``: of the ground-truth pixels between two row
    neighbours more than 3 px of disparity apart, the share strictly between them (5–95 %).
    """
    from scipy.stats import spearmanr

    found = sm.detect_stereo_lines(calib, left, right)
    e0 = gt.line_depth_errors(calib.rig.left, found.endpoints, depth)
    m = MOTORCYCLE
    shifted = gt.rectified_calibration(m["f_px"], m["cx"] - 0.375, m["cy"] - 0.375, m["doffs_px"], m["baseline_m"],
                                       left.shape[1], left.shape[0])
    f2 = sm.detect_stereo_lines(shifted, left, right)
    e2 = gt.line_depth_errors(shifted.rig.left, f2.endpoints, depth)
    res, ok = gt.photometric_residual(det.to_gray(left), det.to_gray(right), disparity, window=15)
    rel = np.abs(res[ok]) / (disparity[ok] + m["doffs_px"])
    rel_std = found.depth_std_m / np.abs(found.endpoints[..., 2].mean(-1))
    fin = np.isfinite(e0)
    sweep = {}
    for key, val in (("align_samples", 32), ("align_samples", 64), ("align_half_width_px", 1.5),
                     ("align_half_width_px", 3.0), ("min_length_px", 20.0), ("min_length_px", 30.0),
                     ("min_length_px", 40.0)):
        st = sm.StereoMatchSettings.for_image(left.shape[1], left.shape[0], **{key: val})
        sv = gt.summary(gt.line_depth_errors(calib.rig.left, sm.detect_stereo_lines(calib, left, right, st).endpoints, depth))
        sweep[f"{key}={val:g}"] = {"lines": sv["lines"], "median_rel_depth_error": sv["median_rel_depth_error"]}
    a, b, c = disparity[:, :-2], disparity[:, 1:-1], disparity[:, 2:]
    with np.errstate(invalid="ignore", divide="ignore"):
        jump = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & (np.abs(c - a) > 3)
        frac = (b - np.minimum(a, c)) / np.abs(c - a)
    between = (frac > 0.05) & (frac < 0.95)
    best = np.argsort(rel_std, kind="stable")[:180]
    iters = {}
    for k in (3, 10, 30):
        s = sm.StereoMatchSettings.for_image(left.shape[1], left.shape[0], align_iterations=k)
        iters[str(k)] = gt.summary(gt.line_depth_errors(calib.rig.left, sm.detect_stereo_lines(calib, left, right, s).endpoints,
                                                        depth))["median_rel_depth_error"]
    return {"principal_point_half_pixel_max_change": float(np.nanmax(np.abs(e2 - e0))) if len(e0) == len(e2) else float("nan"),
            "photometric_vs_ground_truth": {"pixels": int(ok.sum()), "median_px": float(np.median(res[ok])),
                                            "median_abs_px": float(np.median(np.abs(res[ok]))),
                                            "median_abs_rel_depth": float(np.median(rel))},
            "median_by_align_iterations": iters,
            "median_of_180_best_predicted": float(np.nanmedian(e0[best])) if len(e0) >= 180 else float("nan"),
            "rank_correlation_predicted_std": float(spearmanr(rel_std[fin], e0[fin])[0]),
            "settings_sweep": sweep, "mixed_share_at_steps": float(np.mean(between[jump]))}


def _depth(disparity):
    return gt.depth_from_disparity(disparity, MOTORCYCLE["f_px"], MOTORCYCLE["doffs_px"], MOTORCYCLE["baseline_m"])


def _sigma_calibration(calib, left, right, depth) -> dict:
    """How well ``depth_std_m`` predicts the actual depth error of our lines."""
    found = sm.detect_stereo_lines(calib, left, right)
    cam = calib.rig.left if hasattr(calib, "rig") else calib.left
    err = gt.line_depth_errors(cam, found.endpoints, depth) * found.endpoints[..., 2].mean(-1)
    ratio = err / found.depth_std_m
    ok = np.isfinite(ratio)
    cov_std = np.sqrt(0.5 * (found.endpoints_cov[:, 2, 2] + found.endpoints_cov[:, 5, 5]))  # rig frame = left camera here
    r2 = err / cov_std
    ok2 = np.isfinite(r2)
    return {"median_abs_error_over_std": float(np.median(ratio[ok])) if ok.any() else float("nan"),
            "share_within_1_std": float(np.mean(ratio[ok] <= 1.0)) if ok.any() else float("nan"),
            "median_abs_error_over_cov_std": float(np.median(r2[ok2])) if ok2.any() else float("nan"),
            "share_within_1_cov_std": float(np.mean(r2[ok2] <= 1.0)) if ok2.any() else float("nan")}


def _evaluate(fn, calib, left, right, depth, min_length_px, depth_unmixed=None):
    cam = calib.rig.left if hasattr(calib, "rig") else calib.left
    X = fn(calib, left, right, min_length_px)
    out = {}
    for key, dep in (("", depth), ("mixed_pixels_excluded", depth_unmixed)):
        if dep is None:
            continue
        s = gt.summary(gt.line_depth_errors(cam, X, dep))
        row = {"lines": s["lines"], "evaluated": s["evaluated"], "median_rel_depth_error": s["median_rel_depth_error"],
               "share_within_5pct": s["share_within"]}
        if key:
            out[key] = row
        else:
            out.update(row)
    return out


def _timings(matchers, calib, left, right, min_length_px, repeats) -> dict:
    """Median CPU and wall times (ms) per pair; the matchers take turns (a load change hits all alike)."""
    cpu = {n: [] for n in matchers}
    wall = {n: [] for n in matchers}
    for _ in range(repeats):
        for name, fn in matchers.items():
            c, w = time.process_time(), time.perf_counter()
            fn(calib, left, right, min_length_px)
            cpu[name].append(time.process_time() - c)
            wall[name].append(time.perf_counter() - w)
    return {n: (float(np.median(cpu[n]) * 1e3), float(np.median(wall[n]) * 1e3)) for n in matchers}


def _aloe(factor):
    calib, left, right, disp = real_pairs.aloe(factor)
    return calib, left, right, real_pairs.depth(disp, factor), disp


def _pairs():
    yield "motorcycle", motorcycle
    for name, factor in (("aloe", 1), ("aloe_half", 2)):
        yield name, (lambda k=factor: _aloe(k))
    yield "rendered", rendered


def _setting_sweep(calib, left, right, depth, name: str, values) -> dict:
    """Lines, median and share within 5 % with the setting ``name`` at each of ``values``."""
    out = {}
    for v in values:
        st = sm.StereoMatchSettings.for_image(left.shape[1], left.shape[0], **{name: v})
        s = gt.summary(gt.line_depth_errors(calib.rig.left, sm.detect_stereo_lines(calib, left, right, st).endpoints, depth))
        out[f"{v:g}"] = {"lines": s["lines"], "median_rel_depth_error": s["median_rel_depth_error"],
                         "share_within_5pct": s["share_within"]}
    return out


def _gate_sweep(calib, left, right, depth) -> dict:
    """At other residual-gate ratios (``max_align_rms_ratio``)."""
    return _setting_sweep(calib, left, right, depth, "max_align_rms_ratio", (1.25, 1.5, 2.0, 2.5, 3.0, np.inf))


def _conditioning_sweep(calib, left, right, depth) -> dict:
    """At other pixel noises of the conditioning gate (``pixel_noise_px``)."""
    return _setting_sweep(calib, left, right, depth, "pixel_noise_px", (0.15, 0.2, 0.3, 0.4, 0.5))


def _scales_sweep(calib, left, right, depth) -> dict:
    """Lines, median, share within 5 % and CPU ms (one run) at other ``detection_scales``."""
    out = {}
    for scales in ((1.0,), (1.0, 0.5), (1.0, 0.7), (0.5,)):
        st = sm.StereoMatchSettings.for_image(left.shape[1], left.shape[0], detection_scales=scales)
        c = time.process_time()
        X = sm.detect_stereo_lines(calib, left, right, st).endpoints
        ms = (time.process_time() - c) * 1e3
        s = gt.summary(gt.line_depth_errors(calib.rig.left, X, depth))
        out[",".join(f"{k:g}" for k in scales)] = {"lines": s["lines"], "median_rel_depth_error": s["median_rel_depth_error"],
                                                   "share_within_5pct": s["share_within"], "ms": ms}
    return out


def _sweep_pairs(S, u, lines, tol, max_distance):
    """Baseline for :func:`_merge_timing`: every pair of similar angle from a sweep over the sorted
    angles (how ``merge_collinear`` found its candidates before the k-d tree)."""
    N = len(S)
    th = np.arctan2(u[:, 1], u[:, 0])
    th2 = np.concatenate([th, th + 2 * np.pi])
    idx2 = np.concatenate([np.arange(N), np.arange(N)])
    order = np.argsort(th2, kind="stable")
    ts, ids = th2[order], idx2[order]
    hi = np.searchsorted(ts, ts + tol, side="right")
    cnt = hi - np.arange(len(ts)) - 1
    a = np.repeat(np.arange(len(ts)), cnt)
    b = a + 1 + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    i, j = ids[a], ids[b]
    keep = i != j
    pair = np.unique(np.minimum(i[keep], j[keep]) * N + np.maximum(i[keep], j[keep]))
    return pair // N, pair % N


def _merge_timing(left, repeats: int = 3) -> dict:
    """``merge_collinear`` on one image's raw FastLineDetector segments (≥ 10 px), with its k-d
    tree and with the angle sweep as baseline (same output checked), best of ``repeats`` (ms)."""
    from stereovs.vision import stereo_checks as sc

    S = det.detect(det.to_gray(left), "fld", min_length=10.0, refine=False).endpoints
    times = {}
    outs = {}
    real = sc._similar_line_pairs
    for name, fn in (("tree", real), ("sweep", _sweep_pairs)):
        sc._similar_line_pairs = fn
        try:
            best = np.inf
            for _ in range(repeats):
                c = time.process_time()
                outs[name] = sc.merge_collinear(S)
                best = min(best, time.process_time() - c)
        finally:
            sc._similar_line_pairs = real
        times[name] = best * 1e3
    return {"segments": int(len(S)), "tree_ms": times["tree"], "sweep_ms": times["sweep"],
            "speedup": times["sweep"] / times["tree"], "same_output": bool(np.array_equal(outs["tree"], outs["sweep"]))}


def run(repeats: int = 5) -> dict:
    cv2.setNumThreads(1)
    out: dict = {}
    for pair, load in _pairs():
        if pair.startswith("aloe") and not real_pairs.available():
            out[pair] = {"available": False, "reason": f"no Aloe files in {real_pairs.aloe_dir()}: run bash .ci/real-pairs"}
            continue
        calib, left, right, depth, *disp = load()
        W, H = left.shape[1], left.shape[0]
        min_len = sm.StereoMatchSettings.for_image(W, H).min_length_px
        matchers = {"ours": _ours, "lbd_mutual_best": lbd_mutual_best, "naive": naive}
        unmixed = np.where(gt.mixed_pixels(disp[0]), np.nan, depth) if disp else None
        res = {name: _evaluate(fn, calib, left, right, depth, min_len, unmixed) for name, fn in matchers.items()}
        times = _timings(matchers, calib, left, right, min_len, repeats)
        for name, (cpu_ms, wall_ms) in times.items():
            res[name]["ms_per_pair"] = cpu_ms
            res[name]["wall_ms_per_pair"] = wall_ms
            res[name]["ms_ratio_to_lbd_mutual_best"] = cpu_ms / times["lbd_mutual_best"][0]
        res["ours"]["depth_std"] = _sigma_calibration(calib, left, right, depth)
        res["ours_with_edge_fit"] = _evaluate(_ours_edge_fit, calib, left, right, depth, min_len)
        if pair == "motorcycle":  # the issue's recipe on the issue's pair (its full Hamming matrix is L × R)
            res["lbd_issue_recipe"] = _evaluate(lbd_issue_recipe, calib, left, right, depth, min_len)
            res["lbd_issue_recipe"]["min_length_sweep"] = {
                f"{m:g}": gt.summary(gt.line_depth_errors(calib.rig.left, lbd_issue_recipe(calib, left, right, m), depth))
                for m in (20.0, 30.0, 40.0)}
        if pair == "motorcycle":
            res["ours"]["diagnostics"] = _diagnostics(calib, left, right, disp[0])
            res["ours"]["evaluation_checks"] = _evaluation_checks(calib, left, right, depth, disp[0])
        if disp:
            res["ours"]["residual_gate_sweep"] = _gate_sweep(calib, left, right, depth)
            res["ours"]["conditioning_sweep"] = _conditioning_sweep(calib, left, right, depth)
            res["ours"]["detection_scales_sweep"] = _scales_sweep(calib, left, right, depth)
        if pair in ("motorcycle", "aloe"):
            res["merge_collinear"] = _merge_timing(left)
        res["image_size"] = [W, H]
        res["min_length_px"] = min_len
        out[pair] = res
    m = out["motorcycle"]
    out["stereo_match_motorcycle_lines"] = m["ours"]["lines"]
    out["stereo_match_motorcycle_median_rel_depth_error"] = m["ours"]["median_rel_depth_error"]
    out["stereo_match_motorcycle_share_within_5pct"] = m["ours"]["share_within_5pct"]
    out["stereo_match_ms_ratio_to_lbd_mutual_best"] = m["ours"]["ms_ratio_to_lbd_mutual_best"]
    out["stereo_match_motorcycle_median_rel_depth_error_mixed_pixels_excluded"] = \
        m["ours"]["mixed_pixels_excluded"]["median_rel_depth_error"]
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
