"""Sub-pixel refinement of detected segments on real images (batched gradient edge fit).

For every segment ``p0 → p1`` (pixels, OpenCV centres; oriented so that the image is
brighter on the positive side of ``l ∝ p0 × p1``):

1. **Samples.** One sample per integer row (segments closer to vertical) or column
   (closer to horizontal) strictly inside the segment (``end_margin`` px from each end),
   at most ``max_samples`` (a stride beyond). The search runs along the *minor* image
   axis at pixel centres: no interpolation.
2. **Edge point.** At each sample, the profile ``I_k`` is read over ``±(search + window)``
   px around the predicted crossing; the forward differences ``D_k = I_{k+1} − I_k``
   (located at ``k + ½``) signed by the expected polarity give a gradient profile whose
   peak within ``±search`` px is the edge; its position is the **centroid of the
   gradient** over ``±window`` px around the peak, ``Σ x_k D_k / Σ D_k``. For pixels that
   integrate a straight, symmetrically blurred step over their area and flat plateaus
   this is the area estimator of :mod:`stereovs.vision.track` (no phase bias), but it
   needs no plateau test: real textures beside an edge only cost weight, not the point.
   A point whose step ``Σ D_k`` is below ``min_step`` grey levels is rejected.
3. **Fit.** Tukey-biweight TLS refit of the points weighted by their step
   (:func:`stereovs.vision.fit.fit_tukey`); the refined segment is the old end points
   projected onto the new line. A segment keeps its refit when at least ``min_points``
   (and ``min_fraction`` of its samples) are inliers; otherwise ``ok`` is False and the
   segment is returned unchanged.

Everything is one batch over segments × samples × profile offsets (fancy indexing).

:func:`align_pairs` refines a matched *pair* instead: the right segment is moved onto the left
one by a photometric Gauss–Newton fit with the image gradient (see its docstring).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereovs.errors import GeometryError
from stereovs.vision import fit

__all__ = ["EdgeFit", "refine_segments", "PairAlignment", "align_pairs"]

#: Interpolation of :func:`align_pairs`'s image samples.
_INTERP = cv2.INTER_CUBIC

#: Half step (px) of the central difference that gives :func:`align_pairs` the derivative of its
#: own interpolant along the epipolar line (OpenCV's remap resolves 1/32 px, so not much less).
_JACOBIAN_STEP_PX = 0.25


@dataclass(frozen=True)
class EdgeFit:
    """Result of :func:`refine_segments` for ``M`` segments.

    ``segments (M, 2, 2)``, ``lines (M, 3)`` (oriented like the input); ``ok (M,)``;
    ``n_points (M,)`` inliers; ``rms (M,)`` px (inlier residuals); ``offset_std (M,)`` px:
    standard deviation of the fitted line's offset at the segment ends, ``2·rms/√n``
    (uniformly spread points).
    """

    segments: np.ndarray
    lines: np.ndarray
    ok: np.ndarray
    n_points: np.ndarray
    rms: np.ndarray
    offset_std: np.ndarray


def refine_segments(gray, segments, *, search: float = 2.0, window: int = 2, min_step: float = 6.0,
                    max_samples: int = 128, end_margin: float = 1.5, min_points: int = 6,
                    min_fraction: float = 0.4, iterations: int = 4) -> EdgeFit:
    """Refine ``segments (M, 2, 2)`` in the grey image ``gray (H, W)`` (see the module doc)."""
    img = np.asarray(gray)
    if img.ndim != 2:
        raise GeometryError(f"refine_segments: image must be grey (H, W), got shape {img.shape}")
    S = np.asarray(segments, float).reshape(-1, 2, 2)
    M = len(S)
    if M == 0:
        z = np.zeros(0)
        return EdgeFit(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros(0, bool), z.astype(int), z, z)
    if not (search >= 0.5 and window >= 1 and max_samples >= 2):
        raise GeometryError(f"refine_segments: need search ≥ 0.5, window ≥ 1, max_samples ≥ 2; got {search}, {window}, {max_samples}")
    H, W = img.shape
    I = img.astype(np.float32)
    L0 = fit.line_through(S[:, 0], S[:, 1])  # oriented, a²+b²=1
    d = S[:, 1] - S[:, 0]
    vert = np.abs(d[:, 1]) >= np.abs(d[:, 0])  # sample rows, search along x
    # major coordinate range of each segment
    maj0 = np.where(vert, np.minimum(S[:, 0, 1], S[:, 1, 1]), np.minimum(S[:, 0, 0], S[:, 1, 0])) + end_margin
    maj1 = np.where(vert, np.maximum(S[:, 0, 1], S[:, 1, 1]), np.maximum(S[:, 0, 0], S[:, 1, 0])) - end_margin
    lo = np.ceil(maj0)
    n_int = np.maximum(np.floor(maj1) - lo + 1, 0)
    stride = np.maximum(np.ceil(n_int / max_samples), 1)
    n_s = np.ceil(n_int / stride).astype(int)
    K = int(max(n_s.max(), 1))
    k = np.arange(K)
    valid = k[None, :] < n_s[:, None]
    m = lo[:, None] + k[None, :] * stride[:, None]  # (M, K) major coordinate
    a, b, c = L0[:, 0:1], L0[:, 1:2], L0[:, 2:3]
    with np.errstate(invalid="ignore", divide="ignore"):
        pred = np.where(vert[:, None], -(b * m + c) / a, -(a * m + c) / b)  # minor coordinate of the line
    pred = np.where(valid, pred, 0.0)
    base = np.rint(pred)
    R = int(np.ceil(search)) + window
    off = np.arange(-R, R + 1)  # profile pixels
    minor = base[..., None] + off  # (M, K, P)
    majr = np.broadcast_to(m[..., None], minor.shape)
    lim_minor = np.where(vert, W, H)[:, None, None]
    lim_major = np.where(vert, H, W)[:, None, None]
    inside = (minor >= 0) & (minor < lim_minor) & (majr >= 0) & (majr < lim_major)
    ok_s = valid & inside.all(-1)
    mi = np.clip(minor, 0, lim_minor - 1).astype(np.intp)
    ma = np.clip(majr, 0, lim_major - 1).astype(np.intp)
    rows = np.where(vert[:, None, None], ma, mi)
    cols = np.where(vert[:, None, None], mi, ma)
    prof = I[rows, cols]  # (M, K, P)
    # expected sign of the step along +minor axis: brighter on the positive side of the normal
    s = np.sign(np.where(vert, a[:, 0], b[:, 0]))[:, None, None]
    D = s * np.diff(prof, axis=-1)  # (M, K, P-1) at positions base + off[:-1] + 0.5
    pos = base[..., None] + off[:-1] + 0.5
    near = np.abs(pos - pred[..., None]) <= search
    Dn = np.where(near, D, -np.inf)
    pk = np.argmax(Dn, axis=-1)  # (M, K)
    j = np.arange(D.shape[-1])
    win = np.abs(j[None, None, :] - pk[..., None]) <= window
    Dw = np.where(win, D, 0.0)
    step = Dw.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        edge = (Dw * pos).sum(-1) / step
    good = ok_s & (step >= min_step) & np.isfinite(edge) & (np.abs(edge - pred) <= search + 0.5)
    pts = np.where(vert[:, None, None], np.stack([edge, m], -1), np.stack([m, edge], -1))
    pts = np.where(good[..., None], pts, np.nan)
    wts = np.where(good, np.maximum(step, 0.0), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        lines, inl, rms, _ = fit.fit_tukey(pts, wts, iterations=iterations, init=L0)
    n_in = inl.sum(-1)
    ok = (n_in >= min_points) & (n_in >= min_fraction * np.maximum(n_s, 1)) & np.all(np.isfinite(lines), -1)
    lines = fit.orient_lines(np.where(ok[:, None], lines, L0), L0)
    # project the old end points onto the new line
    dist = np.einsum("mkc,mc->mk", S, lines[:, :2]) + lines[:, 2:3]
    segs = S - dist[..., None] * lines[:, None, :2]
    segs = np.where(ok[:, None, None], segs, S)
    lines = np.where(ok[:, None], lines, L0)
    rms = np.where(ok, rms, np.nan)
    ostd = np.where(ok, 2.0 * rms / np.sqrt(np.maximum(n_in, 1)), np.nan)
    return EdgeFit(segs, lines, ok, n_in.astype(int), rms, ostd)


def _sample(img, pts) -> np.ndarray:
    """``img`` (float32) at ``pts (..., 2)``, bicubic, borders replicated."""
    P = np.asarray(pts, np.float32)
    n = int(np.prod(P.shape[:-1]))
    cols = 1024
    flat = np.zeros((-(-n // cols) * cols, 2), np.float32)  # remap maps must stay below 32767 rows
    flat[:n] = P.reshape(-1, 2)
    flat[~np.isfinite(flat)] = -1e4  # a coordinate that is not a number: outside, the border value
    out = cv2.remap(img, flat.reshape(-1, cols, 2), None, _INTERP, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:n].reshape(P.shape[:-1])


@dataclass(frozen=True)
class PairAlignment:
    """Result of :func:`align_pairs` for ``n`` pairs: the refined right ``segments (n, 2, 2)``
    and ``lines (n, 3)``, ``ok (n,)``, the shift ``(n, 2)`` px along the epipolar lines at the
    two ends, the residual ``rms (n,)`` grey levels after the gain/offset fit and ``shift_std
    (n, 2)`` px, the standard deviation of the two shifts (Gauss–Newton covariance
    ``rms² (JᵀWJ)⁻¹``, inflated by √(1/step) for the correlation of samples closer than 1 px),
    projected on the right line's normal: the std of the line's offset at its two ends)."""

    segments: np.ndarray
    lines: np.ndarray
    ok: np.ndarray
    shift: np.ndarray
    rms: np.ndarray
    shift_std: np.ndarray


def align_pairs(F, gray_left, gray_right, seg_left, seg_right, *, half_width: float = 4.0, step: float = 0.5,
                n_samples: int = 24, iterations: int = 10, search: float = 0.0, search_step: float = 0.5,
                max_shift: float | None = None, tol: float = 1e-3, side_weights=None) -> PairAlignment:
    """Photometric sub-pixel alignment of each right segment on its left one (batched Gauss–Newton).

    The band of ``±half_width`` px across the left segment (``n_samples`` points along it,
    offsets ``o`` every ``step`` px along its normal) is compared with the band across the
    right segment at the epipolar correspondents of the left points, each moved along its
    epipolar line by ``δ(t, o) = δ0 (1 − t) + δ1 t + δn·o/half_width`` (``t`` ∈ [0, 1] along the
    segment): a disparity that varies linearly along the line (which moves and turns the right
    line) and across it (a slanted surface beside the edge). Model ``A ≈ g·B(δ) + c`` (gain
    ``g`` and offset ``c`` absorb the two cameras' different exposures).

    1. **Start.** ``search > 0``: the common shift ``δ0 = δ1`` is first chosen on a grid of
       ``±search`` px every ``search_step`` px, the one with the smallest residual after the
       best gain and offset (a positively correlated band): from 2.5 px off, the Gauss–Newton
       steps alone bring back about half the pairs of a real image (the tests), and the
       detectors disagree by that much on large images.
    2. **Gauss–Newton** on the five unknowns of each pair, the right image sampled bicubically
       (bilinear sampling pulls sub-pixel shifts towards whole pixels) and the Jacobian the
       derivative of *that* interpolant along the epipolar line (a central difference over
       ±:data:`_JACOBIAN_STEP_PX`), so the iteration converges quadratically. (A Sobel gradient
       of the image is a smoothed derivative, ~1.6× too small at the sharp edges of real
       images: the steps overshoot and oscillate, and the result depended on the iteration
       count.) Steps are clipped to 0.5 px; a pair stops when its shift changes by less than
       ``tol`` px or it runs away, all of them after at most ``iterations``.

    ``side_weights (n, 2)`` (−, + side of the left line, default 1) lets an occluded side be
    ignored. ``ok`` is False for a pair whose system is singular, whose gain is not positive,
    or whose shift at either end exceeds ``max_shift`` px (default ``search + 1.5``) — a
    run-away fit: the two bands do not look alike at any nearby disparity.
    """
    SL = np.asarray(seg_left, float).reshape(-1, 2, 2)
    SR = np.asarray(seg_right, float).reshape(-1, 2, 2)
    n = len(SL)
    if n == 0:
        z = np.zeros(0)
        return PairAlignment(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros(0, bool), np.zeros((0, 2)), z, np.zeros((0, 2)))
    if not (np.isfinite(search) and search >= 0 and np.isfinite(search_step) and search_step > 0):
        raise GeometryError(f"align_pairs: search must be ≥ 0 and search_step > 0 px, got {search!r}, {search_step!r}")
    if not (int(iterations) == iterations and iterations >= 1 and tol > 0):
        raise GeometryError(f"align_pairs: need an integer iterations ≥ 1 and tol > 0 px, got {iterations!r}, {tol!r}")
    max_shift = search + 1.5 if max_shift is None else float(max_shift)
    A_img = np.asarray(gray_left, np.float32)
    B_img = np.asarray(gray_right, np.float32)
    ll = fit.line_through(SL[:, 0], SL[:, 1])
    lr = fit.line_through(SR[:, 0], SR[:, 1])
    t = (np.arange(n_samples) + 0.5) / n_samples
    P = SL[:, :1] + t[None, :, None] * (SL[:, 1:] - SL[:, :1])  # (n, T, 2)
    ep = np.concatenate([P, np.ones(P.shape[:-1] + (1,))], -1) @ F  # epipolar lines in the right image
    X = np.cross(ep, lr[:, None, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        Q = X[..., :2] / X[..., 2:3]  # (n, T, 2) correspondents on the right line
    e = np.stack([ep[..., 1], -ep[..., 0]], -1)
    e /= np.linalg.norm(e, axis=-1, keepdims=True)
    e *= np.sign(e[..., :1] + 1e-12)  # shift direction: towards +x along the epipolar line
    o = np.arange(-half_width, half_width + 1e-9, step)
    PA = P[:, :, None] + o[None, None, :, None] * ll[:, None, None, :2]
    A = _sample(A_img, PA)  # (n, T, O)
    wside = np.ones((n, 2)) if side_weights is None else np.asarray(side_weights, float)
    wo = np.where(o[None, :] < 0, wside[:, :1], np.where(o[None, :] > 0, wside[:, 1:], np.minimum(wside[:, :1], wside[:, 1:])))
    w = np.broadcast_to(wo[:, None, :], A.shape).reshape(n, -1)
    y = A.reshape(n, -1)
    QB0 = Q[:, :, None] + o[None, None, :, None] * lr[:, None, None, :2]  # right band before the shift
    E = e[:, :, None]  # (n, T, 1, 2)
    good = np.all(np.isfinite(Q), axis=(1, 2))
    d0 = _grid_start(B_img, QB0, E, y, w, search, search_step) if search > 0 else np.zeros(n)
    d1 = d0.copy()
    dn = np.zeros(n)  # disparity change per px across the line (a slanted surface)
    oo = o[None, None, :] / max(half_width, 1e-9)
    u0 = (1.0 - t)[None, :, None]
    u1 = t[None, :, None]
    h = _JACOBIAN_STEP_PX
    rms = np.full(n, np.nan)
    JtJ = np.zeros((n, 5, 5))
    g = np.zeros(n)
    active = np.flatnonzero(good)  # pairs still moving: each iteration works on those only
    for _ in range(iterations):
        if len(active) == 0:
            break
        k = active
        delta = d0[k, None, None] * u0 + d1[k, None, None] * u1 + dn[k, None, None] * oo  # (m, T, O)
        QB = QB0[k] + delta[..., None] * E[k]
        B = _sample(B_img, QB)
        G = (_sample(B_img, QB + h * E[k]) - _sample(B_img, QB - h * E[k])) / (2.0 * h)  # d B / d δ
        # linearised A ≈ g (B + G·Δ) + c  → unknowns (g, g·Δd0, g·Δd1, c, g·Δdn)
        J = np.stack([B, G * u0, G * u1, np.ones_like(B), G * oo], -1).reshape(len(k), -1, 5)
        Jw = J * w[k, :, None]
        M = np.matmul(Jw.transpose(0, 2, 1), J)
        Jty = np.matmul(Jw.transpose(0, 2, 1), y[k, :, None])[..., 0]
        solvable = np.abs(np.linalg.det(M)) > 1e-9
        sol = np.zeros((len(k), 5))
        sol[solvable] = np.linalg.solve(M[solvable], Jty[solvable][..., None])[..., 0]
        gk = sol[:, 0]
        use = solvable & (np.abs(gk) > 1e-6)
        with np.errstate(invalid="ignore", divide="ignore"):
            inc = np.where(use[:, None], sol[:, [1, 2, 4]] / gk[:, None], 0.0)
        inc = np.clip(inc, [-0.5, -0.5, -0.1], [0.5, 0.5, 0.1])
        d0[k], d1[k], dn[k] = d0[k] + inc[:, 0], d1[k] + inc[:, 1], dn[k] + inc[:, 2]
        res = y[k] - np.matmul(J, sol[..., None])[..., 0]
        rms[k] = np.sqrt((w[k] * res**2).sum(-1) / np.maximum(w[k].sum(-1), 1e-12))
        JtJ[k], g[k] = M, gk
        good[k] &= solvable & (gk > 0)
        moving = good[k] & (np.abs(d0[k]) <= max_shift) & (np.abs(d1[k]) <= max_shift) & (np.abs(inc[:, :2]).max(-1) >= tol)
        active = k[moving]
    cov = np.full((n, 5, 5), np.nan)
    cov[good] = np.linalg.inv(JtJ[good]) * (rms[good] ** 2)[:, None, None] / min(step, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        shift_std = np.sqrt(np.stack([cov[:, 1, 1], cov[:, 2, 2]], -1)) / np.abs(g)[:, None]
    ok = good & (np.abs(d0) <= max_shift) & (np.abs(d1) <= max_shift)
    # refined right segment: the shifted correspondents of the two ends, extended to the old extent
    delta = d0[:, None] * (1.0 - t)[None] + d1[:, None] * t[None]
    pts = Q + delta[..., None] * e
    new, _, _ = fit.fit_tls(np.where(ok[:, None, None], pts, np.nan))
    new = fit.orient_lines(np.where(ok[:, None], new, lr), lr)
    new = np.where(ok[:, None] & np.all(np.isfinite(new), -1, keepdims=True), new, lr)
    dist = np.einsum("mkc,mc->mk", SR, new[:, :2]) + new[:, 2:3]
    segs = SR - dist[..., None] * new[:, None, :2]
    # shift uncertainty perpendicular to the right line (the part that moves the line)
    across = np.abs(np.einsum("ntc,nc->nt", e, new[:, :2])).mean(-1)
    return PairAlignment(segs, new, ok, np.stack([d0, d1], -1), rms,
                         np.where(ok[:, None], shift_std * across[:, None], np.nan))


def _grid_start(B_img, QB0, E, y, w, search: float, search_step: float) -> np.ndarray:
    """The common shift (px, on ``±search`` every ``search_step``) whose right band best matches
    the left band ``y (n, K)`` after a weighted gain and offset fit (smallest residual among the
    positively correlated shifts; 0 when none is)."""
    n = len(y)
    sw = np.maximum(w.sum(-1), 1e-12)
    a = y - (np.einsum("nk,nk->n", w, y) / sw)[:, None]
    wa = w * a  # Σ w·a = 0, so Σ w·a·(b − mean b) = Σ w·a·b
    va = np.einsum("nk,nk->n", wa, a)
    best = np.full(n, np.inf)
    out = np.zeros(n)
    for s in np.arange(-search, search + 1e-9, search_step):  # a few shifts, each batched over all pairs
        b = _sample(B_img, QB0 + s * E).reshape(n, -1)
        wb = w * b
        mb = wb.sum(-1) / sw
        vb = np.einsum("nk,nk->n", wb, b) - sw * mb * mb
        ab = np.einsum("nk,nk->n", wa, b)
        with np.errstate(invalid="ignore", divide="ignore"):
            cost = np.where((ab > 0) & (vb > 0), va - ab**2 / vb, np.inf)  # residual after the best gain
        better = cost < best
        best = np.where(better, cost, best)
        out = np.where(better, s, out)
    return out
