"""Image-line fitting: weighted total least squares, Tukey IRLS refit, segment end points.

All functions are batch-first over *padded* point sets: ``points (..., N, 2)`` pixels with
``weights (..., N)`` ≥ 0 (0 marks padding or rejected points). Lines are ``(a, b, c)`` with
``a² + b² = 1`` and ``a x + b y + c`` the signed distance in pixels. A fitted line has no
intrinsic orientation; use :func:`orient_lines` to give it one.
"""

from __future__ import annotations

import math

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


def _moments_line(F, wt, out):
    """TLS lines into ``out (B, 3)`` from moment features ``F (B, 6, N) = (x, y, 1, x², y², xy)``
    (centred coordinates) and weights ``wt (B, N)``: one product for the weighted sums, then per
    set in plain floats (the 2×2 scatter's major axis, ``θ = ½ atan2(2 sxy, sxx − syy)``) — at a
    few sets, a numpy call per step would cost more than the arithmetic. Sets whose total
    weight is 0 keep their row of ``out``."""
    Mo = np.matmul(F, wt[..., None])[..., 0].tolist()  # (B, 6) weighted sums
    res = out.tolist()
    atan2, sin, cos = math.atan2, math.sin, math.cos
    for i, (sx, sy, sw, sxx, syy, sxy) in enumerate(Mo):
        if sw > 0:
            mx, my = sx / sw, sy / sw
            th = 0.5 * atan2(2.0 * (sxy - sx * my), (sxx - sx * mx) - (syy - sy * my))
            la, lb = -sin(th), cos(th)
            res[i] = (la, lb, -(la * mx + lb * my))
    out[...] = res
    return out


def fit_tukey(
    points,
    weights=None,
    *,
    c: float = TUKEY_C,
    min_scale: float = 0.02,
    iterations: int = 6,
    init=None,
    summary: bool = False,
) -> tuple[np.ndarray, ...]:
    """Robust TLS refit by iteratively reweighted least squares with Tukey's biweight.

    Scale ``σ = max(1.4826·MAD(residuals), min_scale)`` (pixels), estimated from the
    residuals of the current line at every iteration;
    points with ``|r| ≥ c σ`` get weight 0. ``init`` (..., 3) is an optional starting line
    (else the plain TLS fit). Returns ``(lines, inlier mask (..., N), rms of inliers (...),
    scale (...))``; inliers are the points with a non-zero final weight. With ``summary``, also
    the inliers' centroid ``(..., 2)`` and their RMS abscissa about it along the line
    ``(...)`` (px; :func:`stereovs.vision.edge_fits.tracked_fits`'s ``centroid`` and
    ``spread``), from the inliers' moment sums (one product; NaN without inliers).

    Batch layout ``(B, N)`` over all sets at once; the MAD is a median over each set's active
    points (sorted, inactive ones at +∞) and the weights' update runs in place: every
    iteration is a fixed handful of numpy calls, whatever the number of sets.
    """
    if isinstance(points, np.ndarray) and isinstance(weights, np.ndarray) and weights.dtype == bool \
            and points.dtype == np.float64 and points.shape[:-1] == weights.shape and points.shape[-1:] == (2,):
        # fast path (internal callers): a mask; NaN points are inactive, left as they are in P
        # (their features are zeroed below)
        P, W0 = points, weights & np.isfinite(points[..., 0]) & np.isfinite(points[..., 1])
        binary = True
    else:
        P, W0 = _check(points, weights)
        binary = weights is None or np.asarray(weights).dtype == bool  # weights 0/1
    batch, N = P.shape[:-2], P.shape[-2]
    P = P.reshape(-1, N, 2)
    W0 = W0.reshape(-1, N)
    B = len(P)
    active = W0 if W0.dtype == bool else W0 > 0
    # centre each set on its first active point: conditioning of the moment sums
    first = np.argmax(active, axis=-1)
    rows = np.arange(B)
    ref = P[rows, first]  # (B, 2)
    F = np.empty((B, 6, N))  # moment features (x, y, 1, x², y², xy); rows 0–2 give residuals
    XY = F[:, :2]
    with np.errstate(invalid="ignore"):
        np.subtract(P.transpose(0, 2, 1), ref[:, :, None], out=XY)
    np.copyto(XY, 0.0, where=~active[:, None])
    F[:, 2] = 1.0
    np.multiply(XY, XY, out=F[:, 3:5])
    np.multiply(F[:, 0], F[:, 1], out=F[:, 5])
    XY1 = F[:, :3]
    # median of |r| over the active points (a fixed mask), from the squares (same order): the
    # inactive ones are +∞ after the penalty, and the flat positions of each set's middle pair
    # in the sorted rows are fixed
    n_act = active.sum(-1)
    nl = n_act.tolist()
    mids = np.empty((2, B), np.int64)  # flat positions of the middle pair of each set
    np.floor_divide(n_act - 1, 2, out=mids[0])
    np.maximum(mids[0], 0, out=mids[0])
    np.minimum(n_act // 2, N - 1, out=mids[1])
    mids += rows * N
    mids = mids.reshape(-1)
    pen = np.where(active, 0.0, np.inf)
    ms = float(min_scale)
    r2 = np.empty((B, N))
    wt = np.empty((B, N))
    kf = np.empty((B, 1))
    k, h = -1.0 / (c * c), 0.5 * 1.4826
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if init is None:
            line = _moments_line(F, W0.astype(float), np.full((B, 3), np.nan))
        else:
            L = np.broadcast_to(np.asarray(init, float), batch + (3,)).reshape(-1, 3)
            line = np.concatenate([L[:, :2], (L[:, 2] + L[:, 0] * ref[:, 0] + L[:, 1] * ref[:, 1])[:, None]], -1)
        scale = [ms] * B
        for it in range(max(int(iterations), 1)):
            r = np.matmul(line[:, None, :], XY1)[:, 0]
            np.multiply(r, r, out=r2)
            r2 += pen
            md = np.sqrt(np.sort(r2, axis=-1).reshape(-1)[mids]).tolist()
            # σ = max(1.4826 MAD, min_scale); min_scale for a set without points
            scale = [max(h * (md[i] + md[B + i]), ms) if nl[i] else ms for i in range(B)]
            # biweight (1 − u²)² for u = r / (c σ) < 1, else 0 (u = ∞ on inactive points)
            kf[:, 0] = [k / (sc * sc) for sc in scale]
            np.multiply(r2, kf, out=wt)
            wt += 1.0
            np.maximum(wt, 0.0, out=wt)
            wt *= wt
            if not binary:
                wt *= W0
            line = _moments_line(F, wt, line)  # a set whose weights all vanish keeps its line
        scale = np.array(scale)
        r = np.matmul(line[:, None, :], XY1)[:, 0]
        inl = active & (np.abs(r) < c * scale[:, None])
        r *= r
        r *= inl
        rms = np.sqrt(r.sum(-1) / inl.sum(-1))
    # back to image coordinates
    out = (line.copy(), inl.reshape(batch + (N,)), rms.reshape(batch), scale.reshape(batch))
    out[0][:, 2] -= line[:, 0] * ref[:, 0] + line[:, 1] * ref[:, 1]
    if not summary:
        return (out[0].reshape(batch + (3,)),) + out[1:]
    # the inliers' centroid and spread along the line (b, −a): Σ ((x − x̄) b − (y − ȳ) a)² / n
    # = (b² sxx − 2 a b sxy + a² syy) / n with the centred second moments
    Mo = np.matmul(F, inl[..., None].astype(float))[..., 0].tolist()
    cs = []
    for (sx, sy, n, sxx, syy, sxy), (la, lb, _) in zip(Mo, line.tolist()):
        if n > 0:
            mx, my = sx / n, sy / n
            v = (lb * lb * (sxx - sx * mx) - 2.0 * la * lb * (sxy - sx * my) + la * la * (syy - sy * my)) / n
            cs.append((mx, my, math.sqrt(max(v, 0.0))))
        else:
            cs.append((math.nan, math.nan, math.nan))
    cs = np.array(cs).reshape(B, 3)
    cs[:, :2] += ref
    return (out[0].reshape(batch + (3,)),) + out[1:] + (cs[:, :2].reshape(batch + (2,)), cs[:, 2].reshape(batch))


def masked_median(x, mask) -> np.ndarray:
    """Median over the last axis of ``x`` where ``mask`` is True (0 where nothing is selected)."""
    x = np.where(mask, x, np.inf)
    n = np.asarray(mask, bool).sum(-1)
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
    a, b = L[..., 0:1], L[..., 1:2]
    with np.errstate(invalid="ignore"):
        s = P[..., 0] * b - P[..., 1] * a  # position along the direction (b, −a)
    if mask is None:
        s_lo, s_hi = s.min(-1), s.max(-1)
    else:
        m = np.asarray(mask, bool)
        s_lo = np.where(m, s, np.inf).min(-1)
        s_hi = np.where(m, s, -np.inf).max(-1)
        none = ~m.any(-1)
        s_lo = np.where(none, np.nan, s_lo)
        s_hi = np.where(none, np.nan, s_hi)
    out = np.empty(L.shape[:-1] + (2, 2))
    fx, fy = -L[..., 2] * L[..., 0], -L[..., 2] * L[..., 1]  # closest point of the line to the origin
    for k, sk in enumerate((s_lo, s_hi)):
        out[..., k, 0] = fx + sk * L[..., 1]
        out[..., k, 1] = fy - sk * L[..., 0]
    return out


def line_through(p0, p1) -> np.ndarray:
    """Oriented lines ``∝ p0 × p1`` through pixel pairs ``(..., 2)``, ``a² + b² = 1``."""
    p0 = np.asarray(p0, float)
    p1 = np.asarray(p1, float)
    x0, y0, x1, y1 = p0[..., 0], p0[..., 1], p1[..., 0], p1[..., 1]
    l = np.empty(np.broadcast_shapes(p0.shape, p1.shape)[:-1] + (3,))
    np.subtract(y0, y1, out=l[..., 0])  # (x0, y0, 1) × (x1, y1, 1)
    np.subtract(x1, x0, out=l[..., 1])
    np.subtract(x0 * y1, y0 * x1, out=l[..., 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        l /= np.hypot(l[..., 0], l[..., 1])[..., None]
    return l


def line_angle_deg(l1, l2) -> np.ndarray:
    """Unoriented angle (degrees, in [0, 90]) between image lines."""
    l1 = np.asarray(l1, float)
    l2 = np.asarray(l2, float)
    c = np.abs(l1[..., 0] * l2[..., 0] + l1[..., 1] * l2[..., 1])
    s = np.abs(l1[..., 0] * l2[..., 1] - l1[..., 1] * l2[..., 0])
    return np.rad2deg(np.arctan2(s, c))
