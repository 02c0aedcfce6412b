"""Plücker lines ``(v, w)``, batch-first (thesis §2.3.2–2.3.3, eq. 3.3–3.4, 3.9–3.11, §3.4).

Convention: ``v`` is the unit direction and ``w = P × v`` the moment, for any point ``P`` on
the line (so ``v·w = 0`` and ``|w| = d``, the distance of the line from the origin).
Shapes: ``v, w`` are ``(..., 3)``; leading dimensions broadcast.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry import so3, vec
from stereovs.geometry.validate import as_array, check_rotation
from stereovs.geometry.validate import check_broadcast as _broadcast

#: Relative tolerance under which a length, a cross product or a sine counts as zero.
EPS = 1e-12


def _norm(x):
    return np.linalg.norm(x, axis=-1)


def _line(what: str, v, w, suffix: str = "") -> tuple[np.ndarray, np.ndarray]:
    """``v, w (..., 3)`` as float arrays (NaN rows allowed: batch masks); GeometryError naming
    ``what`` on a wrong or non-broadcasting shape."""
    v = as_array(f"{what}: v{suffix}", v, (3,), finite=False)
    w = as_array(f"{what}: w{suffix}", w, (3,), finite=False)
    _broadcast(what, **{f"v{suffix}": v.shape, f"w{suffix}": w.shape})
    return v, w


def from_point_direction(p, d) -> tuple[np.ndarray, np.ndarray]:
    """Line through point ``p`` with direction ``d`` (any length > 0): ``v = d/|d|``, ``w = p × v``."""
    p = as_array("p", p, (3,))
    d = as_array("d", d, (3,))
    n = _norm(d)
    if np.any(n <= EPS):
        raise GeometryError(f"direction: {int(np.count_nonzero(n <= EPS))} zero-length direction(s)")
    v = d / n[..., None]
    return v, np.cross(p, v)


def from_points(p, q) -> tuple[np.ndarray, np.ndarray]:
    """Line through points ``p`` and ``q``, oriented from ``p`` to ``q`` (``v = (q−p)/|q−p|``).

    Raises GeometryError for coincident points (a zero-length segment).
    """
    p = as_array("p", p, (3,))
    q = as_array("q", q, (3,))
    d = q - p
    n = _norm(d)
    scale = np.maximum(1.0, np.maximum(_norm(p), _norm(q)))
    bad = n <= 1e-12 * scale
    if np.any(bad):
        raise GeometryError(
            f"from_points: {int(np.count_nonzero(bad))} segment(s) of zero length (p == q)"
        )
    v = d / n[..., None]
    return v, np.cross(p, v)


def from_planes(pi1, pi2) -> tuple[np.ndarray, np.ndarray]:
    """Intersection of planes ``π = (n, d)`` (``n·X + d = 0``), shape ``(..., 4)``.

    From the dual Plücker matrix ``L* = π1 π2ᵀ − π2 π1ᵀ``: ``v ∝ n1 × n2``,
    ``w ∝ d1 n2 − d2 n1`` (then normalised). Raises for parallel planes.
    """
    pi1 = as_array("pi1", pi1, (4,))
    pi2 = as_array("pi2", pi2, (4,))
    n1, d1 = pi1[..., :3], pi1[..., 3:]
    n2, d2 = pi2[..., :3], pi2[..., 3:]
    v = np.cross(n1, n2)
    w = d1 * n2 - d2 * n1
    s = _norm(v)
    ref = _norm(n1) * _norm(n2)
    bad = s <= 1e-12 * np.maximum(ref, EPS)
    if np.any(bad):
        raise GeometryError(f"from_planes: {int(np.count_nonzero(bad))} pair(s) of parallel planes")
    return v / s[..., None], w / s[..., None]


def normalize(v, w) -> tuple[np.ndarray, np.ndarray]:
    """Scale ``(v, w)`` by ``1/|v|`` (the normalised form); raises when ``v = 0``."""
    v = as_array("v", v, (3,))
    w = as_array("w", w, (3,))
    n = _norm(v)
    if np.any(n <= EPS):
        raise GeometryError("normalize: direction v is zero: not a line")
    return v / n[..., None], w / n[..., None]


def binormalize(v, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bi-normalised form ``(v, w/|w|, d)`` (§2.3.3) of normalised lines.

    For a line through the origin (``d = 0``) the unit moment is undefined; it is returned
    as zeros, with ``d = 0``.
    """
    v, w = _line("binormalize", v, w)
    d = _norm(w)
    safe = np.where(d > EPS, d, 1.0)
    wn = np.where((d > EPS)[..., None], w / safe[..., None], 0.0)
    return v, wn, d


def closest_point_to_origin(v, w) -> np.ndarray:
    """Foot of the perpendicular from the origin, ``v × w`` (for unit ``v``)."""
    v, w = _line("closest_point_to_origin", v, w)
    return np.cross(v, w)


def is_valid(v, w, tol: float = 1e-9) -> np.ndarray:
    """True where ``(v, w)`` is a normalised Plücker line: ``|v| = 1`` and ``v·w = 0`` (to ``tol``)."""
    v, w = _line("is_valid", v, w)
    finite = np.all(np.isfinite(v), axis=-1) & np.all(np.isfinite(w), axis=-1)
    unit = np.abs(_norm(v) - 1.0) < tol
    scale = np.maximum(1.0, _norm(w))
    ortho = np.abs(np.sum(v * w, axis=-1)) < tol * scale
    return finite & unit & ortho


def plucker_matrix(v, w) -> np.ndarray:
    """Plücker matrix ``L = [[[w]×, v], [−vᵀ, 0]]`` (§2.3.2), ``(..., 4, 4)``.

    Equal (up to scale) to ``M Nᵀ − N Mᵀ`` for homogeneous points M, N on the line.
    """
    v, w = _line("plucker_matrix", v, w)
    L = np.zeros(np.broadcast_shapes(v.shape, w.shape)[:-1] + (4, 4))
    L[..., :3, :3] = so3.skew(w)
    L[..., :3, 3] = v
    L[..., 3, :3] = -v
    return L


def dual_plucker_matrix(v, w) -> np.ndarray:
    """Dual Plücker matrix ``L* = [[[v]×, w], [−wᵀ, 0]]``; ``L L* = 0``."""
    return plucker_matrix(w, v)


def transform(R, t, v, w) -> tuple[np.ndarray, np.ndarray]:
    """Lines in a new frame, for ``X' = R X + t`` (eq. 3.3–3.4): ``v' = R v``, ``w' = R w + t × R v``.

    ``R (..., 3, 3)``, ``t (..., 3)``, ``v, w (..., 3)``; for a stack of lines with one pose,
    give ``R`` shape ``(3, 3)`` or add an axis: ``R[..., None, :, :]``.

    Raises GeometryError when an argument has the wrong shape, is not finite, or ``R`` is not
    a rotation (``RᵀR = I`` within 1e-6, ``det R = +1``).
    """
    R = check_rotation("R", R)
    t = as_array("t", t, (3,))
    v = as_array("v", v, (3,))
    w = as_array("w", w, (3,))
    _broadcast("transform", R=R.shape[:-1], t=t.shape, v=v.shape, w=w.shape)
    Rv = np.einsum("...ij,...j->...i", R, v)
    Rw = np.einsum("...ij,...j->...i", R, w)
    return Rv, Rw + np.cross(t, Rv)


def inverse_transform(R, t, v, w) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`transform`: lines in the frame X given lines in ``X' = R X + t``
    (the same checks)."""
    R = check_rotation("R", R)
    t = as_array("t", t, (3,))
    v = as_array("v", v, (3,))
    w = as_array("w", w, (3,))
    _broadcast("inverse_transform", R=R.shape[:-1], t=t.shape, v=v.shape, w=w.shape)
    Rt = np.swapaxes(R, -1, -2)
    v0 = np.einsum("...ij,...j->...i", Rt, v)
    w0 = np.einsum("...ij,...j->...i", Rt, w - np.cross(t, v))
    return v0, w0


def closest_points(v1, w1, v2, w2):
    """Closest points of two lines and their distance (eq. 3.9–3.11).

    Returns ``(m1, m2, distance, parallel)``: ``m1`` on line 1 closest to line 2, ``m2`` on
    line 2 closest to line 1. For parallel lines (``|v1·v2| = 1``) every point pairs with
    one: ``m1`` is line 1's foot from the origin and ``m2`` its projection on line 2, and
    ``parallel`` is True.
    """
    v1, w1 = _line("closest_points", v1, w1, "1")
    v2, w2 = _line("closest_points", v2, w2, "2")
    _broadcast("closest_points", v1=v1.shape, v2=v2.shape)
    u1 = np.cross(v1, w1)
    u2 = np.cross(v2, w2)
    g = np.sum(v1 * v2, axis=-1)
    den = 1.0 - g * g
    parallel = den <= 1e-12
    safe = np.where(parallel, 1.0, den)
    # Minimise |u1 + a v1 − u2 − b v2|²:  a − g b = v1·(u2 − u1),  g a − b = v2·(u2 − u1).
    e = u2 - u1
    p = np.sum(v1 * e, axis=-1)
    q = np.sum(v2 * e, axis=-1)
    a = np.where(parallel, 0.0, (p - g * q) / safe)
    b = np.where(parallel, -q, (g * p - q) / safe)
    m1 = u1 + a[..., None] * v1
    m2 = u2 + b[..., None] * v2
    return m1, m2, _norm(m1 - m2), parallel


def closest_feet(v1, w1, v2, w2, g=None, checked: bool = True):
    """``(m1, m2, parallel)`` of :func:`closest_points` (eq. 3.9–3.11), without the distance:
    the same operations by components (:mod:`stereovs.geometry.vec`: the bits of ``np.cross``,
    and of ``np.sum(a * b, -1)`` with ``+ 0.0``, numpy's sum starting from +0.0), so the same
    values bit for bit. ``g = v1·v2`` when the caller already has it. ``checked=False`` (the
    servo laws' hot path) skips the input checks: the caller guarantees float lines ``(..., 3)``
    of one shape."""
    if checked:
        v1, w1 = _line("closest_feet", v1, w1, "1")
        v2, w2 = _line("closest_feet", v2, w2, "2")
        _broadcast("closest_feet", v1=v1.shape, v2=v2.shape)
        v1, w1, v2, w2 = np.broadcast_arrays(v1, w1, v2, w2)
    u1 = vec.cross(v1, w1)
    u2 = vec.cross(v2, w2)
    g = (vec.dot(v1, v2) if g is None else g) + 0.0
    den = 1.0 - g * g
    parallel = den <= 1e-12
    # Minimise |u1 + a v1 − u2 − b v2|²:  a − g b = v1·(u2 − u1),  g a − b = v2·(u2 − u1).
    e = u2 - u1
    p = vec.dot(v1, e) + 0.0
    q = vec.dot(v2, e) + 0.0
    if parallel.any():
        safe = np.where(parallel, 1.0, den)
        a = np.where(parallel, 0.0, (p - g * q) / safe)
        b = np.where(parallel, -q, (g * p - q) / safe)
    else:
        a = (p - g * q) / den
        b = (g * p - q) / den
    return u1 + a[..., None] * v1, u2 + b[..., None] * v2, parallel


def distance(v1, w1, v2, w2) -> np.ndarray:
    """Euclidean distance between two lines (eq. 3.11), parallel case included."""
    return closest_points(v1, w1, v2, w2)[2]


def virtual_third_line(v1, w1, v2, w2) -> tuple[np.ndarray, np.ndarray]:
    """The virtual line through the two closest points of a two-line object (§3.4).

    ``v3 = (m1 − m2)/|m1 − m2|``, ``w3 = m1 × v3``; when the lines meet (``m1 = m2``),
    ``v3 = v1 × v2 / |v1 × v2|``. Raises for parallel lines, where ``m1, m2`` are not unique.
    """
    m1, m2, d, parallel = closest_points(v1, w1, v2, w2)
    if np.any(parallel):
        raise GeometryError("virtual_third_line: the two lines are parallel (closest points not unique)")
    meet = d <= 1e-9
    c = np.cross(np.asarray(v1, float), np.asarray(v2, float))
    diff = np.where(meet[..., None], c, m1 - m2)
    v3 = diff / _norm(diff)[..., None]
    return v3, np.cross(m1, v3)


def points_on_line(v, w, s) -> np.ndarray:
    """Points ``v × w + s v`` at signed abscissae ``s (..., k)`` from the foot of the perpendicular."""
    v, w = _line("points_on_line", v, w)
    try:
        s = np.asarray(s, float)
    except (TypeError, ValueError):
        raise GeometryError(f"points_on_line: s must be numbers (abscissae, m), got {s!r:.60}") from None
    if s.ndim == 0:
        raise GeometryError("points_on_line: s must have a last axis of abscissae (..., k), got a scalar")
    foot = np.cross(v, w)
    return foot[..., None, :] + s[..., None] * v[..., None, :]
