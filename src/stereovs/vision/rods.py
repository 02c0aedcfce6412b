"""Geometry of the drawn objects of the image-in-the-loop measurer: round rods and planar polygons.

A rod (a cylinder of radius ``r`` about a segment) is seen from a camera centre as the pair of
*generators* tangent to the viewing cone; its axis's image is the line whose interpretation
plane bisects the two silhouette planes (:func:`rod_axis_lines`), or, with one silhouette
hidden, the seen one turned by the angle that the radius subtends (:func:`rod_axis_from_silhouette`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rod_generators", "rod_axis_lines", "rod_axis_from_silhouette", "closed_planar_loop", "edge_polarity"]


def rod_generators(center, segments, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The two silhouette generators of rods seen from a camera centre.

    ``center (3,)`` camera centre, ``segments (n, 2, 3)`` rod axes (same frame, metres),
    ``radius`` (m). Returns ``(generators (n, 2, 2, 3), ok (n,))``: generator ``s`` (0 = "+",
    1 = "−") of rod ``i`` runs from ``P + o_s`` to ``Q + o_s`` (oriented like the axis
    ``P → Q``) with ``o± = r (cos α p̂ ± sin α (d × p̂))``, ``p̂`` the unit vector from the axis
    towards the centre, ``cos α = r / ρ`` and ``ρ`` the centre's distance to the axis.
    ``ok`` is False where the centre is within the rod (ρ ≤ r).
    """
    S = np.asarray(segments, float)
    P, Q = S[:, 0], S[:, 1]
    d = Q - P
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    c = np.asarray(center, float) - P
    p = c - np.sum(c * d, -1, keepdims=True) * d
    rho = np.linalg.norm(p, axis=-1)
    ok = rho > radius * (1.0 + 1e-9)
    rs = np.where(ok, rho, 2.0 * radius + 1.0)
    ph = p / rs[:, None]
    qh = np.cross(d, ph)
    ca = radius / rs
    sa = np.sqrt(np.maximum(1.0 - ca * ca, 0.0))
    o = radius * (ca[:, None, None] * ph[:, None] + np.array([1.0, -1.0])[None, :, None] * sa[:, None, None] * qh[:, None])
    gen = np.stack([P[:, None] + o, Q[:, None] + o], axis=2)  # (n, 2 generators, 2 ends, 3)
    return gen, ok


def rod_axis_lines(l_plus, l_minus, K) -> np.ndarray:
    """Image of a rod's axis from its two silhouette lines ``(…, 3)`` (pixels, same orientation).

    The interpretation planes of the silhouettes (camera-frame normals ``Kᵀ l``) are tangent
    to the rod; the plane through the centre and the axis bisects them, so the axis's image is
    ``K⁻ᵀ (n₊/|n₊| + n₋/|n₋|)``, normalised to ``a² + b² = 1`` (orientation kept).
    """
    K = np.asarray(K, float)
    n1 = np.asarray(l_plus, float) @ K
    n2 = np.asarray(l_minus, float) @ K
    with np.errstate(invalid="ignore", divide="ignore"):
        n0 = n1 / np.linalg.norm(n1, axis=-1, keepdims=True) + n2 / np.linalg.norm(n2, axis=-1, keepdims=True)
        l0 = n0 @ np.linalg.inv(K)
        return l0 / np.hypot(l0[..., 0], l0[..., 1])[..., None]


def rod_axis_from_silhouette(l_s, K, axis_cam, radius: float) -> np.ndarray:
    """Image of a rod's axis from *one* silhouette line (the other hidden), given the axis.

    ``l_s (n, 3)`` silhouette lines (pixels, oriented along the axis), ``K`` intrinsics,
    ``axis_cam (n, 2, 3)`` the (predicted) axis segments in the camera frame, ``radius`` (m).
    Both interpretation planes contain the line through the centre parallel to the axis, and
    the axis plane is the silhouette plane turned about it by ``β``, ``sin β = r / ρ`` (``ρ``
    the centre's distance to the axis): the silhouette plane's normal is rotated by ``β``
    towards the axis. Only ``ρ`` and the axis direction come from the prediction, and ``β``
    depends on ``ρ`` weakly (a 1 mm error in ρ at 1 m turns the plane by 10 µrad for a 1 cm
    radius). :func:`rod_axis_lines` (both silhouettes) needs no prediction at all.
    """
    K = np.asarray(K, float)
    n_s = np.asarray(l_s, float) @ K
    n_s = n_s / np.linalg.norm(n_s, axis=-1, keepdims=True)
    X0, X1 = axis_cam[:, 0], axis_cam[:, 1]
    d = X1 - X0
    d = d - np.sum(d * n_s, -1, keepdims=True) * n_s  # in the silhouette plane
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    p = X0 - np.sum(X0 * d, -1, keepdims=True) * d  # the axis's closest point to the centre
    rho = np.linalg.norm(p, axis=-1)
    sb = np.clip(radius / rho, 0.0, 1.0)
    cb = np.sqrt(1.0 - sb * sb)
    u = np.cross(d, n_s)
    cand = [cb[:, None] * n_s + sg * sb[:, None] * u for sg in (1.0, -1.0)]
    # the axis plane contains the axis: keep the rotation that brings the plane onto it
    res = np.stack([np.abs(np.sum(c * p, -1)) for c in cand])
    n_a = np.where((res[0] <= res[1])[:, None], cand[0], cand[1])
    l_a = n_a @ np.linalg.inv(K)
    l_a = l_a / np.hypot(l_a[:, 0], l_a[:, 1])[:, None]
    return l_a * np.where(np.sum(l_a[:, :2] * l_s[:, :2], -1) < 0, -1.0, 1.0)[:, None]


def closed_planar_loop(seg) -> str | None:
    """None if segments ``(n, 2, 3)`` form one closed planar loop ``s_i[1] = s_{i+1}[0]``, else why not."""
    n = len(seg)
    if n < 3:
        return f"needs at least 3 segments forming a closed loop, the object has {n}"
    size = float(np.ptp(seg.reshape(-1, 3), axis=0).max())
    tol = 1e-6 * max(size, 1e-3)
    for i in range(n):
        gap = np.linalg.norm(seg[i, 1] - seg[(i + 1) % n, 0])
        if gap > tol:
            return f"the segments must form a closed loop (line {i} ends where line {(i + 1) % n} starts); gap {gap:.3g} m"
    V = seg[:, 0]
    c = V.mean(0)
    sv = np.linalg.svd(V - c, compute_uv=False)
    if sv[-1] > tol * np.sqrt(n):
        return f"the loop must be planar (off-plane spread {sv[-1] / np.sqrt(n):.3g} m)"
    return None


def edge_polarity(segs2d, interior_pts) -> np.ndarray:
    """+1 where ``interior_pts (M, 2)`` lies on the positive side of the oriented segments ``(M, 2, 2)``."""
    d = segs2d[:, 1] - segs2d[:, 0]
    a, b = -d[:, 1], d[:, 0]
    c = -(a * segs2d[:, 0, 0] + b * segs2d[:, 0, 1])
    return np.where(a * interior_pts[:, 0] + b * interior_pts[:, 1] + c >= 0, 1.0, -1.0)
