"""Image lines from points: total least squares and the thesis noise model (§3.1.4).

Image lines are ``l = (a, b, c)`` with ``a² + b² = 1`` (pixels). A fitted line is *oriented*
by the order of its points: its direction ``d`` points from the first to the last point and
its normal is ``(a, b) = (−d_y, d_x)``, the same orientation as ``p_first × p_last`` and as
:meth:`stereovs.geometry.camera.Camera.project_lines` for a segment ordered along ``v``.

Thesis noise model: 100 points sampled on each image segment, each coordinate perturbed by
uniform noise in ``[−σ, σ]`` px, the line re-estimated by least squares.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry.validate import as_array, check_broadcast


@dataclass(frozen=True)
class ImageLineFit:
    """A fitted image line with the statistics that summarise its support points.

    ``line (..., 3)`` oriented, ``a² + b² = 1``; ``centroid (..., 2)`` px; ``direction (..., 2)``
    unit; ``spread (...)`` RMS abscissa of the points about the centroid along the line (px);
    ``count (...)`` number of points (sum of weights); ``residual_rms (...)`` RMS distance of
    the points to the line (px). Two virtual points ``centroid ± spread·direction`` with
    weight ``count/2`` each reproduce the points' sum of squared distances to *any* line
    exactly, which is what :mod:`stereovs.geometry.pose_refine` uses.
    """

    line: np.ndarray
    centroid: np.ndarray
    direction: np.ndarray
    spread: np.ndarray
    count: np.ndarray
    residual_rms: np.ndarray

    def virtual_points(self) -> np.ndarray:
        """``(..., 2, 2)``: the two equivalent points ``centroid ∓ spread·direction``."""
        off = self.spread[..., None] * self.direction
        return np.stack([self.centroid - off, self.centroid + off], axis=-2)


def line_through(p, q) -> np.ndarray:
    """Oriented image line through pixels ``p → q`` (``(..., 2)`` each), ``a² + b² = 1``."""
    p = as_array("line_through: p", p, (2,))
    q = as_array("line_through: q", q, (2,))
    d = q - p
    n = np.hypot(d[..., 0], d[..., 1])
    if np.any(n <= 1e-12):
        raise GeometryError("line_through: the two image points coincide (zero-length segment)")
    a = -d[..., 1] / n
    b = d[..., 0] / n
    return np.stack([a, b, -(a * p[..., 0] + b * p[..., 1])], axis=-1)


def _count(func: str, name: str, n) -> int:
    """``n`` as an integer ≥ 2 (points per line); GeometryError naming ``func`` and ``name``."""
    try:
        k = int(n)
        ok = k == n and not isinstance(n, (bool, np.bool_))
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise GeometryError(f"{func}: {name}: must be an integer, got {n!r}")
    if k < 2:
        raise GeometryError(f"{func}: need at least 2 points per line ({name}), got {n}")
    return k


def _half_width(func: str, h) -> float:
    """``h`` as a finite float ≥ 0 (px); GeometryError naming ``func``."""
    try:
        if isinstance(h, (str, bytes)):
            raise TypeError(h)
        x = float(h)
    except (TypeError, ValueError):
        raise GeometryError(f"{func}: half_width_px: must be a number, got {h!r}") from None
    if isinstance(h, (bool, np.bool_)) or not (0 <= x < np.inf):
        raise GeometryError(f"{func}: half-width must be finite and ≥ 0 (half_width_px), got {h!r}")
    return x


def _endpoints(func: str, p, q) -> tuple[np.ndarray, np.ndarray]:
    """Segment ends ``p, q (..., 2)`` (finite pixels, broadcasting)."""
    p = as_array(f"{func}: p", p, (2,))
    q = as_array(f"{func}: q", q, (2,))
    check_broadcast(func, p=p.shape, q=q.shape)
    return p, q


def sample_segment(p, q, n: int = 100) -> np.ndarray:
    """``n`` evenly spaced points from ``p`` to ``q`` inclusive, ``(..., n, 2)``.

    ``p, q (..., 2)`` finite pixels that broadcast, ``n ≥ 2`` an integer (GeometryError otherwise)."""
    n = _count("sample_segment", "n", n)
    p, q = _endpoints("sample_segment", p, q)
    s = np.linspace(0.0, 1.0, n)[:, None]
    p = p[..., None, :]
    q = q[..., None, :]
    return p + s * (q - p)


def uniform_noise(points, half_width_px: float, rng: np.random.Generator) -> np.ndarray:
    """Thesis noise: each coordinate plus uniform noise in ``[−half_width, half_width]`` px.

    ``points (..., 2)`` finite, ``half_width_px`` finite ≥ 0, ``rng`` with a numpy
    ``uniform(low, high, size)`` (unused when the half-width is 0); GeometryError otherwise."""
    half_width_px = _half_width("uniform_noise", half_width_px)
    points = as_array("uniform_noise: points", points, (2,))
    if half_width_px == 0:
        return points
    if not callable(getattr(rng, "uniform", None)):
        raise GeometryError(f"uniform_noise: rng: needs a numpy.random.Generator, got {type(rng).__name__}")
    return points + rng.uniform(-half_width_px, half_width_px, size=points.shape)


def fit_line_tls(points, weights=None) -> ImageLineFit:
    """Total-least-squares line through points ``(..., N, 2)`` (optionally weighted ``(..., N)``).

    The direction is the principal axis of the scatter matrix, oriented from the first
    point towards the last. Raises GeometryError if fewer than two distinct points are given.
    """
    P = as_array("fit_line_tls: points", points, (2,))
    if P.ndim < 2 or P.shape[-2] < 2:
        raise GeometryError(f"fit_line_tls: need at least 2 points of shape (..., N, 2), got {P.shape}")
    if weights is None:
        wts = np.ones(P.shape[:-1])
    else:
        wts = as_array("fit_line_tls: weights", weights, (), finite=False)
        if check_broadcast("fit_line_tls", points=P.shape[:-1], weights=wts.shape) != P.shape[:-1]:
            raise GeometryError(f"fit_line_tls: weights: shape {wts.shape} does not broadcast to the points' (..., N) = {P.shape[:-1]}")
        wts = np.broadcast_to(wts, P.shape[:-1])
        if np.any(wts < 0) or not np.all(np.isfinite(wts)):
            raise GeometryError("fit_line_tls: weights must be finite and ≥ 0")
    W = np.sum(wts, axis=-1)
    if np.any(W <= 0):
        raise GeometryError("fit_line_tls: all weights are zero")
    c = np.sum(wts[..., None] * P, axis=-2) / W[..., None]
    D = P - c[..., None, :]
    sxx = np.sum(wts * D[..., 0] ** 2, axis=-1) / W
    syy = np.sum(wts * D[..., 1] ** 2, axis=-1) / W
    sxy = np.sum(wts * D[..., 0] * D[..., 1], axis=-1) / W
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    if np.any(sxx + syy <= 1e-24):
        raise GeometryError("fit_line_tls: all points coincide: no line through them")
    order = P[..., -1, :] - P[..., 0, :]
    flip = np.sum(order * d, axis=-1) < 0
    d = np.where(flip[..., None], -d, d)
    a, b = -d[..., 1], d[..., 0]
    line = np.stack([a, b, -(a * c[..., 0] + b * c[..., 1])], axis=-1)
    along = np.sum(D * d[..., None, :], axis=-1)
    across = D[..., 0] * a[..., None] + D[..., 1] * b[..., None]
    spread = np.sqrt(np.sum(wts * along**2, axis=-1) / W)
    res = np.sqrt(np.sum(wts * across**2, axis=-1) / W)
    return ImageLineFit(line, c, d, spread, W, res)


def noisy_fits(p, q, half_width_px: float, rng: np.random.Generator, points_per_line: int = 100) -> ImageLineFit:
    """The thesis measurement model for segments ``p → q`` (pixels, ``(..., 2)``): sample, perturb, refit.

    Arguments are checked as in :func:`sample_segment` and :func:`uniform_noise` (GeometryError
    naming ``noisy_fits`` and the argument)."""
    p, q = _endpoints("noisy_fits", p, q)
    _count("noisy_fits", "points_per_line", points_per_line)
    _half_width("noisy_fits", half_width_px)
    if half_width_px > 0 and not callable(getattr(rng, "uniform", None)):
        raise GeometryError(f"noisy_fits: rng: needs a numpy.random.Generator, got {type(rng).__name__}")
    pts = sample_segment(p, q, points_per_line)
    return fit_line_tls(uniform_noise(pts, half_width_px, rng))
