"""Image-line fitting: weighted total least squares, Tukey IRLS refit, segment end points.

All functions are batch-first over *padded* point sets: ``points (..., N, 2)`` pixels with
``weights (..., N)`` ≥ 0 (0 marks padding or rejected points). Lines are ``(a, b, c)`` with
``a² + b² = 1`` and ``a x + b y + c`` the signed distance in pixels. A fitted line has no
intrinsic orientation; use :func:`orient_lines` to give it one.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError

__all__ = ["fit_tls", "fit_tukey", "masked_median", "orient_lines", "segment_endpoints", "line_through", "line_angle_deg"]

#: Tukey biweight constant (95 % efficiency under Gaussian noise).
TUKEY_C = 4.685


def _check(points, weights):
    if isinstance(points, np.ndarray) and isinstance(weights, np.ndarray) and weights.dtype == bool \
            and points.dtype == np.float64 and points.shape[:-1] == weights.shape and points.shape[-1:] == (2,):
        # fast path (internal callers): finite points expected, NaN points are dropped
        fin = np.isfinite(points[..., 0]) & np.isfinite(points[..., 1])
        Wt = (weights & fin).astype(float)
        return np.where(fin[..., None], points, 0.0), Wt
    P = np.asarray(points, dtype=float)
    if P.ndim < 2 or P.shape[-1] != 2:
        raise GeometryError(f"fit: points must be (..., N, 2), got {P.shape}")
    if weights is None:
        Wt = np.ones(P.shape[:-1])
    else:
        Wt = np.broadcast_to(np.asarray(weights, dtype=float), P.shape[:-1])
        if np.any(Wt < 0):
            raise GeometryError("fit: weights must be ≥ 0")
    finite = np.all(np.isfinite(P), axis=-1)
    Wt = np.where(finite, Wt, 0.0)
    P = np.where(finite[..., None], P, 0.0)
    return P, Wt


def fit_tls(points, weights=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted total-least-squares lines of point sets.

    Returns ``(lines (..., 3), rms (...), weight_sum (...))``: the line through the weighted
    centroid along the principal axis of the weighted scatter, the weighted RMS orthogonal
    residual (pixels) and the total weight. Sets with a total weight of 0 or all points
    coincident give NaN lines.
    """
    P, Wt = _check(points, weights)
    sw = Wt.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = (Wt[..., None] * P).sum(axis=-2) / sw[..., None]
        d = P - c[..., None, :]
        sxx = (Wt * d[..., 0] ** 2).sum(-1)
        syy = (Wt * d[..., 1] ** 2).sum(-1)
        sxy = (Wt * d[..., 0] * d[..., 1]).sum(-1)
        th = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the major axis
        a, b = -np.sin(th), np.cos(th)
        lam = 0.5 * (sxx + syy) - np.sqrt(0.25 * (sxx - syy) ** 2 + sxy**2)
        rms = np.sqrt(np.maximum(lam, 0.0) / sw)
    bad = ~(sw > 0) | ~((sxx + syy) > 0)
    lines = np.stack([a, b, -(a * c[..., 0] + b * c[..., 1])], axis=-1)
    lines = np.where(bad[..., None], np.nan, lines)
    return lines, np.where(bad, np.nan, rms), sw


def _moments_line(F, wt):
    """TLS line from moment features ``F (..., N, 5) = (x, y, x², y², xy)`` (centred coordinates)."""
    sw = wt.sum(-1)
    Mo = np.einsum("...n,...nk->...k", wt, F)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my = Mo[..., 0] / sw, Mo[..., 1] / sw
        sxx = Mo[..., 2] - sw * mx * mx
        syy = Mo[..., 3] - sw * my * my
        sxy = Mo[..., 4] - sw * mx * my
        th = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    a, b = -np.sin(th), np.cos(th)
    line = np.stack([a, b, -(a * mx + b * my)], -1)
    return np.where((sw > 0)[..., None], line, np.nan)


def fit_tukey(
    points,
    weights=None,
    *,
    c: float = TUKEY_C,
    min_scale: float = 0.02,
    iterations: int = 6,
    init=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Robust TLS refit by iteratively reweighted least squares with Tukey's biweight.

    Scale ``σ = max(1.4826·MAD(residuals), min_scale)`` (pixels), estimated from the
    residuals of the current line at every iteration;
    points with ``|r| ≥ c σ`` get weight 0. ``init`` (..., 3) is an optional starting line
    (else the plain TLS fit). Returns ``(lines, inlier mask (..., N), rms of inliers (...),
    scale (...))``; inliers are the points with a non-zero final weight.
    """
    P, W0 = _check(points, weights)
    active = W0 > 0
    # centre each set on its first active point: conditioning of the moment sums
    first = np.argmax(active, axis=-1)
    ref = np.take_along_axis(P, first[..., None, None], -2)
    Q = np.where(active[..., None], P - ref, 0.0)
    x, y = Q[..., 0], Q[..., 1]
    F = np.stack([x, y, x * x, y * y, x * y], -1)
    if init is None:
        line = _moments_line(F, W0)
    else:
        L = np.asarray(init, float)
        line = np.concatenate([L[..., :2], (L[..., 2] + L[..., 0] * ref[..., 0, 0] + L[..., 1] * ref[..., 0, 1])[..., None]], -1)
    scale = np.full(P.shape[:-2], min_scale)
    wt = W0
    for it in range(max(int(iterations), 1)):
        r = x * line[..., None, 0] + y * line[..., None, 1] + line[..., None, 2]
        scale = np.maximum(1.4826 * masked_median(np.abs(r), active), min_scale)
        u2 = (r / (c * scale[..., None])) ** 2
        wt = np.where(active & (u2 < 1.0), (1.0 - u2) ** 2, 0.0) * W0
        new = _moments_line(F, wt)
        ok = np.all(np.isfinite(new), axis=-1)
        line = np.where(ok[..., None], new, line)
    r = x * line[..., None, 0] + y * line[..., None, 1] + line[..., None, 2]
    inl = active & (np.abs(r) < c * scale[..., None])
    n = inl.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.where(inl, r * r, 0.0).sum(-1) / n)
    # back to image coordinates
    c0 = line[..., 2] - line[..., 0] * ref[..., 0, 0] - line[..., 1] * ref[..., 0, 1]
    line = np.concatenate([line[..., :2], c0[..., None]], -1)
    return line, inl, rms, scale


def masked_median(x, mask) -> np.ndarray:
    """Median over the last axis of ``x`` where ``mask`` is True (0 where nothing is selected)."""
    x = np.where(mask, x, np.inf)
    n = np.count_nonzero(mask, axis=-1)
    xs = np.sort(x, axis=-1).reshape(-1, x.shape[-1])
    nf = n.reshape(-1)
    r = np.arange(len(nf))
    lo = np.maximum((nf - 1) // 2, 0)
    hi = np.minimum(nf // 2, x.shape[-1] - 1)
    med = 0.5 * (xs[r, lo] + xs[r, hi])
    return np.where(n > 0, med.reshape(n.shape), 0.0)


def orient_lines(lines, reference) -> np.ndarray:
    """Flip lines whose normal ``(a, b)`` points against ``reference``'s (same orientation)."""
    lines = np.asarray(lines, float)
    ref = np.asarray(reference, float)
    s = np.sign(lines[..., 0] * ref[..., 0] + lines[..., 1] * ref[..., 1])
    s = np.where(s == 0, 1.0, s)
    return lines * s[..., None]


def segment_endpoints(lines, points, mask=None) -> np.ndarray:
    """End points ``(..., 2, 2)`` of the segment covering ``points`` on ``lines``.

    The extreme projections of the (masked) points onto the line, ordered along the line
    direction ``(b, −a)`` (so that the segment's orientation agrees with the oriented line,
    ``l ∝ p0 × p1``). NaN where no point is selected.
    """
    L = np.asarray(lines, float)
    P = np.asarray(points, float)
    m = np.ones(P.shape[:-1], bool) if mask is None else np.asarray(mask, bool)
    d = np.stack([L[..., 1], -L[..., 0]], axis=-1)
    foot = -L[..., 2:3] * L[..., :2]  # closest point of the line to the origin
    s = np.einsum("...nk,...k->...n", P, d)
    s_lo = np.where(m, s, np.inf).min(-1)
    s_hi = np.where(m, s, -np.inf).max(-1)
    none = ~np.any(m, axis=-1)
    s_lo = np.where(none, np.nan, s_lo)
    s_hi = np.where(none, np.nan, s_hi)
    p0 = foot + s_lo[..., None] * d
    p1 = foot + s_hi[..., None] * d
    return np.stack([p0, p1], axis=-2)


def line_through(p0, p1) -> np.ndarray:
    """Oriented lines ``∝ p0 × p1`` through pixel pairs ``(..., 2)``, ``a² + b² = 1``."""
    p0 = np.asarray(p0, float)
    p1 = np.asarray(p1, float)
    h0 = np.concatenate([p0, np.ones(p0.shape[:-1] + (1,))], -1)
    h1 = np.concatenate([p1, np.ones(p1.shape[:-1] + (1,))], -1)
    l = np.cross(h0, h1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return l / np.hypot(l[..., 0], l[..., 1])[..., None]


def line_angle_deg(l1, l2) -> np.ndarray:
    """Unoriented angle (degrees, in [0, 90]) between image lines."""
    l1 = np.asarray(l1, float)
    l2 = np.asarray(l2, float)
    c = np.abs(l1[..., 0] * l2[..., 0] + l1[..., 1] * l2[..., 1])
    s = np.abs(l1[..., 0] * l2[..., 1] - l1[..., 1] * l2[..., 0])
    return np.rad2deg(np.arctan2(s, c))
