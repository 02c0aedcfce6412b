"""Association of image segments: predictions → detections, left → right, frame → frame.

All matchers build a cost matrix with hard gates and solve a one-to-one assignment
(Hungarian, ``scipy.optimize.linear_sum_assignment``); unmatched items get index −1, so a
missing or an extra line is reported, never paired with a wrong one. Costs are
dimensionless sums of gated terms normalised by their gates.

* :func:`match_segments` (model → image, or over time): unoriented angle (deg), distances
  between the segments and the other's line, both ways (px), and overlap of the detected segment
  with the predicted one (fraction of the shorter one).
* :func:`match_stereo` (left → right): epipolar overlap of the two segments (the range of
  epipolar lines through one segment must meet the other; fundamental matrix ``F`` with
  ``x_leftᵀ F x_right = 0`` as in :meth:`StereoRig.fundamental_matrix`), orientation
  consistency (unoriented angle between the lines, meaningful for near-parallel cameras),
  same polarity, and a positive depth of the reconstructed segment in front of both cameras.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from stereovs.geometry.vec import cross
from stereovs.vision import fit

__all__ = ["match_segments", "match_stereo", "segment_overlap", "epipolar_overlap", "assign", "endpoints_3d"]

_BIG = 1e6


def assign(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one assignment on a cost matrix with ``inf`` for forbidden pairs.

    Returns ``(row_to_col (R,), col_to_row (C,))`` with −1 for unmatched.
    """
    cost = np.asarray(cost, float)
    R, C = cost.shape
    r2c = np.full(R, -1)
    c2r = np.full(C, -1)
    if R == 0 or C == 0:
        return r2c, c2r
    finite = np.isfinite(cost)
    cm = np.where(finite, cost, _BIG)
    ri, ci = linear_sum_assignment(cm)
    ok = finite[ri, ci]
    r2c[ri[ok]] = ci[ok]
    c2r[ci[ok]] = ri[ok]
    return r2c, c2r


def segment_overlap(pred, det) -> np.ndarray:
    """Overlap ``(P, D)`` of detected segments projected on predicted ones, as a fraction of the shorter."""
    pred = np.asarray(pred, float).reshape(-1, 2, 2)
    det = np.asarray(det, float).reshape(-1, 2, 2)
    d = pred[:, 1] - pred[:, 0]
    Lp = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(Lp, 1e-12)[:, None]
    s = np.einsum("dkc,pc->pdk", det, u) - np.einsum("pc,pc->p", pred[:, 0], u)[:, None, None]
    lo = np.maximum(np.minimum(s[..., 0], s[..., 1]), 0.0)
    hi = np.minimum(np.maximum(s[..., 0], s[..., 1]), Lp[:, None])
    Ld = np.linalg.norm(det[:, 1] - det[:, 0], axis=-1)
    return np.clip(hi - lo, 0.0, None) / np.maximum(np.minimum(Lp[:, None], Ld[None, :]), 1e-12)


def match_segments(
    pred, det, *, max_angle_deg: float = 5.0, max_distance: float = 10.0, min_overlap: float = 0.3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match predicted segments ``(P, 2, 2)`` to detected ``(D, 2, 2)`` (pixels).

    Gates: unoriented angle ≤ ``max_angle_deg``; the detected end points' mean distance to
    the predicted line and the predicted mid-point's distance to the detected line both
    ≤ ``max_distance`` px; overlap ≥ ``min_overlap``. Returns ``(pred_to_det, det_to_pred,
    cost (P, D))``.
    """
    pred = np.asarray(pred, float).reshape(-1, 2, 2)
    det = np.asarray(det, float).reshape(-1, 2, 2)
    if len(pred) == 0 or len(det) == 0:
        return np.full(len(pred), -1), np.full(len(det), -1), np.zeros((len(pred), len(det)))
    lp = fit.line_through(pred[:, 0], pred[:, 1])
    ld = fit.line_through(det[:, 0], det[:, 1])
    ang = fit.line_angle_deg(lp[:, None], ld[None, :])
    d1 = np.abs(np.einsum("dkc,pc->pdk", det, lp[:, :2]) + lp[:, 2, None, None]).mean(-1)
    mid = pred.mean(1)
    d2 = np.abs(mid @ ld[:, :2].T + ld[:, 2][None, :])
    dist = np.maximum(d1, d2)
    ov = segment_overlap(pred, det)
    cost = ang / max_angle_deg + dist / max_distance + (1.0 - ov)
    gate = (ang <= max_angle_deg) & (dist <= max_distance) & (ov >= min_overlap)
    cost = np.where(gate, cost, np.inf)
    p2d, d2p = assign(cost)
    return p2d, d2p, cost


def epipolar_overlap(F, seg_left, seg_right) -> np.ndarray:
    """Overlap ``(L, R)`` of right segments with the epipolar band of left segments.

    The epipolar lines ``Fᵀ x`` of the two left end points cut the right segment's line at
    abscissae ``s0, s1``; the overlap is ``|[s0, s1] ∩ right segment|`` over the shorter of
    the two lengths. Lines parallel to the epipolar lines get 0.
    """
    F = np.asarray(F, float)
    SL = np.asarray(seg_left, float).reshape(-1, 2, 2)
    SR = np.asarray(seg_right, float).reshape(-1, 2, 2)
    h = np.concatenate([SL, np.ones(SL.shape[:-1] + (1,))], -1)  # (L, 2, 3)
    ep = h @ F  # epipolar lines in the right image: (Fᵀ x)ᵀ = xᵀ F, (L, 2, 3)
    r0 = SR[:, 0]
    dr = SR[:, 1] - SR[:, 0]
    Lr = np.linalg.norm(dr, axis=-1)
    # intersection parameter t of r0 + t dr with each epipolar line: e·(r0,1) + t e·(dr,0) = 0
    num = np.einsum("lkc,rc->lrk", ep[..., :2], r0) + ep[:, None, :, 2]
    den = np.einsum("lkc,rc->lrk", ep[..., :2], dr)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -num / den
    lo = np.clip(np.minimum(t[..., 0], t[..., 1]), 0.0, 1.0)
    hi = np.clip(np.maximum(t[..., 0], t[..., 1]), 0.0, 1.0)
    band = np.abs(t[..., 1] - t[..., 0]) * Lr[None, :]
    Ll = np.linalg.norm(SL[:, 1] - SL[:, 0], axis=-1)
    shorter = np.minimum(np.minimum(band, Lr[None, :]), Ll[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        ov = (hi - lo) * Lr[None, :] / np.maximum(shorter, 1e-12)
    return np.where(np.isfinite(ov), np.clip(ov, 0.0, 1.0), 0.0)


def match_stereo(
    rig,
    seg_left,
    seg_right,
    *,
    max_angle_deg: float = 15.0,
    min_overlap: float = 0.5,
    polarity_left=None,
    polarity_right=None,
    depth_range: tuple[float, float] = (0.05, 50.0),
    min_conditioning: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match left segments ``(L, 2, 2)`` to right segments ``(R, 2, 2)`` of a :class:`StereoRig`.

    Gates: epipolar overlap ≥ ``min_overlap``; unoriented angle ≤ ``max_angle_deg``; equal
    polarity when both are given; reconstruction conditioning ≥ ``min_conditioning`` and
    both 3D end points at depths within ``depth_range`` (m) in both cameras. Returns
    ``(left_to_right, right_to_left, cost (L, R))``.
    """
    SL = np.asarray(seg_left, float).reshape(-1, 2, 2)
    SR = np.asarray(seg_right, float).reshape(-1, 2, 2)
    nL, nR = len(SL), len(SR)
    if nL == 0 or nR == 0:
        return np.full(nL, -1), np.full(nR, -1), np.zeros((nL, nR))
    F = rig.fundamental_matrix()
    ov = epipolar_overlap(F, SL, SR)
    ll = fit.line_through(SL[:, 0], SL[:, 1])
    lr = fit.line_through(SR[:, 0], SR[:, 1])
    ang = fit.line_angle_deg(ll[:, None], lr[None, :])
    gate = (ov >= min_overlap) & (ang <= max_angle_deg)
    if polarity_left is not None and polarity_right is not None:
        pl = np.asarray(polarity_left, float)
        pr = np.asarray(polarity_right, float)
        # orient both by brightness, compare the oriented normals' sense
        nl = ll[:, :2] * pl[:, None]
        nr = lr[:, :2] * pr[:, None]
        gate &= (nl @ nr.T) > 0
    # depth check of the candidate pairs by reconstruction
    Lb = np.broadcast_to(ll[:, None], (nL, nR, 3))
    Rb = np.broadcast_to(lr[None, :], (nL, nR, 3))
    rec = rig.reconstruct(Lb, Rb)
    cond = rec.conditioning
    gate &= rec.valid & (cond >= min_conditioning)
    X = endpoints_3d(rig, rec.v, rec.w, np.broadcast_to(SL[:, None], (nL, nR, 2, 2)))
    for cam in rig.cameras:
        z = cam.to_camera(X)[..., 2]
        gate &= np.all((z >= depth_range[0]) & (z <= depth_range[1]), axis=-1)
    cost = (1.0 - ov) + ang / max_angle_deg
    cost = np.where(gate, cost, np.inf)
    l2r, r2l = assign(cost)
    return l2r, r2l, cost


def endpoints_3d(rig, v, w, seg_left) -> np.ndarray:
    """3D points ``(..., 2, 3)`` of the line ``(v, w)`` (rig frame) seen at the left segment ends.

    Each end point's viewing ray from the left centre is intersected (closest point) with
    the 3D line. NaN for invalid lines.
    """
    return _endpoints_3d(ray_matrix(rig.left), rig.left.center, v, w, seg_left)


def ray_matrix(cam) -> np.ndarray:
    """``A (3, 3)`` with ``(u, v, 1) A`` the rig-frame direction of the ray through pixel ``(u, v)``."""
    return np.linalg.inv(cam.K).T @ cam.R


def _endpoints_3d(A, C, v, w, seg_left) -> np.ndarray:
    """:func:`endpoints_3d` with the left camera's :func:`ray_matrix` ``A`` and centre ``C``."""
    seg = np.asarray(seg_left, float)
    v = np.asarray(v, float)[..., None, :]
    w = np.asarray(w, float)[..., None, :]
    rays = seg @ A[:2] + A[2]  # directions in the rig frame
    d = rays / np.sqrt(np.einsum("...k,...k->...", rays, rays))[..., None]
    # closest point on the 3D line (P0 = v × w, direction v) to the ray C + s d
    P0 = cross(v, w)
    e = C - P0
    g = np.einsum("...k,...k->...", d, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (np.einsum("...k,...k->...", e, v) - g * np.einsum("...k,...k->...", d, e)) / (1.0 - g * g)
    return P0 + a[..., None] * v
