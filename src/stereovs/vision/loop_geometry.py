"""Segment geometry of the image-in-the-loop measurer, in the images and in 3D.

Extents of the tracked lines (what is visible, slid over the predicted extent, vertices and
joints at the intersections of the measured lines), the occluder boxes around edges,
back-projection of image end points onto reconstructed lines, and the motion of segments
between two frames (interpolated camera frames, the links of an articulated object).
"""

from __future__ import annotations

import numpy as np

from stereovs.geometry import so3

__all__ = ["extent_on_lines", "cover", "shared_ends", "anchor_joints", "thin_boxes", "backproject",
           "interpolate_segments", "move_with_segments"]


def extent_on_lines(l0, segs) -> np.ndarray:
    """Segments ``(n, 2, 2)`` on lines ``l0 (n, 3)`` spanning the projections of ``segs (n, k, 2, 2)``."""
    d = np.stack([l0[:, 1], -l0[:, 0]], -1)
    foot = -l0[:, 2:3] * l0[:, :2]
    s = np.einsum("nkec,nc->nke", segs, d)
    with np.errstate(invalid="ignore"):
        lo, hi = np.nanmin(s[..., 0], -1), np.nanmax(s[..., 1], -1)
    # segments are oriented like the lines: start has the smaller abscissa
    return np.stack([foot + lo[:, None] * d, foot + hi[:, None] * d], 1)


def cover(l0, pred, seen) -> np.ndarray:
    """Segments ``(n, 2, 2)`` on lines ``l0``: the predicted ends ``pred`` projected on them, then
    slid along them (length kept) by the least amount that makes them cover ``seen`` (the
    visible extent) — or centred on it when it is longer."""
    d = np.stack([l0[:, 1], -l0[:, 0]], -1)
    foot = -l0[:, 2:3] * l0[:, :2]
    sp = np.einsum("nek,nk->ne", pred, d)
    ss = np.einsum("nek,nk->ne", seen, d)
    p0, p1 = sp.min(-1), sp.max(-1)
    a, b = ss.min(-1), ss.max(-1)
    L = p1 - p0
    lo, hi = b - L, a  # the start positions that cover [a, b]
    with np.errstate(invalid="ignore"):
        s0 = np.where(lo <= hi, np.clip(p0, lo, hi), 0.5 * (lo + hi))
        s0 = np.where(np.isfinite(s0), s0, p0)
    fwd = sp[:, 1] >= sp[:, 0]  # keep the order of the predicted ends
    s_start = np.where(fwd, s0, s0 + L)
    s_end = np.where(fwd, s0 + L, s0)
    return np.stack([foot + s_start[:, None] * d, foot + s_end[:, None] * d], 1)


def shared_ends(seg) -> list[tuple[int, int, int, int]]:
    """End points shared by two segments ``(n, 2, 3)``: ``(i, e, j, f)`` with ``seg[i, e] = seg[j, f]``, i < j."""
    n = len(seg)
    tol = 1e-9 * max(float(np.ptp(seg.reshape(-1, 3), axis=0).max()), 1e-3)
    out = []
    for i in range(n):
        for j in range(i + 1, n):
            for e in (0, 1):
                for f in (0, 1):
                    if np.linalg.norm(seg[i, e] - seg[j, f]) <= tol:
                        out.append((i, e, j, f))
    return out


def anchor_joints(l0, ends, shared, min_sin: float = 0.1) -> np.ndarray:
    """Put the ends of segments ``ends (n, 2, 2)`` (on lines ``l0 (n, 3)``) that the object shares
    with another line (a vertex, a joint) at the intersection of the two measured lines — a
    measurement, so the extents cannot drift along the lines — when they cross at more than
    ``asin(min_sin)``; a segment with one such end keeps its length on the other side."""
    out = ends.copy()
    fixed = np.zeros(ends.shape[:2], bool)
    for i, e, j, f in shared:
        x = np.cross(l0[i], l0[j])
        sin = abs(l0[i, 0] * l0[j, 1] - l0[i, 1] * l0[j, 0])
        if sin < min_sin or not np.isfinite(x).all() or abs(x[2]) < 1e-12:
            continue
        p = x[:2] / x[2]
        out[i, e], out[j, f] = p, p
        fixed[i, e] = fixed[j, f] = True
    one = fixed.sum(1) == 1
    for i in np.flatnonzero(one):
        e = int(np.flatnonzero(fixed[i])[0])
        L = np.linalg.norm(ends[i, 1] - ends[i, 0])
        d = np.array([l0[i, 1], -l0[i, 0]])
        d = d if np.dot(ends[i, 1] - ends[i, 0], d) >= 0 else -d  # from end 0 to end 1
        out[i, 1 - e] = out[i, e] + (L if e == 0 else -L) * d
    return out


def thin_boxes(segs, half_width: float = 0.5) -> np.ndarray:
    """Convex boxes ``(..., 4, 2)`` around pixel segments ``(..., 2, 2)`` (``half_width`` px each side and end)."""
    p, q = segs[..., 0, :], segs[..., 1, :]
    d = q - p
    u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    nrm = np.stack([-u[..., 1], u[..., 0]], -1) * half_width
    a, b = p - half_width * u, q + half_width * u
    return np.stack([a - nrm, b - nrm, b + nrm, a + nrm], -2)


def backproject(cam, v, w, px) -> np.ndarray:
    """Points ``(n, 2, 3)`` of the lines ``(v, w) (n, 3)`` (rig frame) seen at pixels ``px (n, 2, 2)``
    of ``cam``: the closest point of each line to the viewing ray."""
    h = np.concatenate([px, np.ones(px.shape[:-1] + (1,))], -1)
    d = (h @ np.linalg.inv(cam.K).T) @ cam.R
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    v = v[:, None]
    P0 = np.cross(v, w[:, None])
    e = cam.center - P0
    g = np.sum(v * d, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (np.sum(v * e, -1) - g * np.sum(d * e, -1)) / (1.0 - g * g)
    return P0 + a[..., None] * v


def interpolate_segments(prev, now, s: float) -> np.ndarray:
    """Segments a fraction ``s`` of the way from ``prev`` to ``now`` ``(n, 2, 3)``: each turned by
    ``s`` × its smallest rotation about its first end point, which moves by ``s`` × its motion."""
    if np.array_equal(prev, now):
        return np.asarray(now, float)
    a = prev[:, 1] - prev[:, 0]
    b = now[:, 1] - now[:, 0]
    ax = np.cross(a, b)
    sn = np.linalg.norm(ax, axis=-1)
    ang = np.arctan2(sn, np.sum(a * b, -1))
    k = np.where(sn[:, None] > 1e-15, ax / np.maximum(sn, 1e-300)[:, None], 0.0)
    R = so3.exp(k * (s * ang)[:, None])
    P = prev[:, 0] + s * (now[:, 0] - prev[:, 0])
    return np.einsum("nij,nej->nei", R, prev - prev[:, :1]) + P[:, None]


def move_with_segments(X, prev, now) -> np.ndarray:
    """Move points ``X (n, 2, 3)`` (object frame) with the rigid motion of each segment ``prev → now``.

    Per segment: the smallest rotation taking the direction of ``prev`` to that of ``now``,
    about the first end point, followed by that end point's translation (exact for the
    segment itself; a link's motion about the segment's own axis does not move the segment).
    """
    a = prev[:, 1] - prev[:, 0]
    b = now[:, 1] - now[:, 0]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    ax = np.cross(a, b)
    s = np.linalg.norm(ax, axis=-1)
    c = np.sum(a * b, -1)
    ang = np.arctan2(s, c)
    k = np.where(s[:, None] > 1e-15, ax / np.maximum(s, 1e-300)[:, None], 0.0)
    R = so3.exp(k * ang[:, None])
    return np.einsum("nij,nej->nei", R, X - prev[:, :1]) + now[:, :1]
