"""Full-image line-segment detection (start-up and recovery).

Detectors (all return a :class:`Segments` batch in OpenCV pixel coordinates, pixel
``(0, 0)`` = centre of the top-left pixel):

* ``"lsd"``: OpenCV's LSD (``cv2.createLineSegmentDetector``). LSD works on the image
  resampled by ``scale`` and maps its results back with ``x / scale``, which puts them off
  by ``−(0.5/scale − 0.5)`` px on both axes (−0.125 px at the default 0.8); the
  correction ``+(0.5/scale − 0.5)`` is applied (see :data:`LSD_OFFSET`, checked against the
  exact renderer in ``tests/vision/test_detect.py``).
* ``"fld"``: ``cv2.ximgproc.createFastLineDetector`` (contrib).
* ``"edlines"``: ``cv2.ximgproc.createEdgeDrawing`` (contrib, EDLines).
* ``"canny_ransac"``: the thesis's method (§3.1.5): Canny edges, sequential RANSAC with
  1 px inliers, least-squares (TLS) refit of the inliers, split at gaps.

``refine=True`` (default) re-measures every detected segment with the sub-pixel tracker
(:func:`stereovs.vision.track.track_lines`), which removes detector-specific biases.
Segments shorter than ``min_length`` px are dropped (default: 1.6 % of the image diagonal,
at least 10 px, :func:`default_min_length`). Segments are oriented so that the
image is brighter on the positive side of ``l ∝ p0 × p1`` (polarity +1).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereovs.errors import GeometryError
from stereovs.vision import fit
from stereovs.vision.track import TrackConfig, track_lines

__all__ = ["Segments", "detect", "DETECTORS", "lsd_offset", "LSD_SCALE", "to_gray", "robust_uint8", "default_min_length"]

DETECTORS = ("lsd", "fld", "edlines", "canny_ransac")
LSD_SCALE = 0.8
#: Default minimum segment length as a fraction of the image diagonal (≈ 14 px at 741×500).
MIN_LENGTH_FRACTION = 0.016
#: Smallest default minimum length (px).
MIN_LENGTH_FLOOR_PX = 10.0


def default_min_length(width: int, height: int) -> float:
    """Default minimum segment length (px) of a ``width × height`` image: :data:`MIN_LENGTH_FRACTION`
    of its diagonal, at least :data:`MIN_LENGTH_FLOOR_PX`."""
    return max(MIN_LENGTH_FLOOR_PX, MIN_LENGTH_FRACTION * float(np.hypot(width, height)))


def lsd_offset(scale: float = LSD_SCALE) -> float:
    """Shift (px, both axes) to *add* to OpenCV LSD output: ``0.5/scale − 0.5``."""
    return 0.5 / scale - 0.5


@dataclass(frozen=True)
class Segments:
    """``N`` image segments: ``endpoints (N, 2, 2)`` px, ``lines (N, 3)`` (oriented, ``a²+b²=1``),
    ``contrast (N,)`` grey levels (NaN when not measured)."""

    endpoints: np.ndarray
    lines: np.ndarray
    contrast: np.ndarray

    def __len__(self) -> int:
        return len(self.endpoints)

    @property
    def lengths(self) -> np.ndarray:
        return np.linalg.norm(self.endpoints[:, 1] - self.endpoints[:, 0], axis=-1)

    def select(self, idx) -> "Segments":
        return Segments(self.endpoints[idx], self.lines[idx], self.contrast[idx])

    def shifted(self, dx: float, dy: float) -> "Segments":
        e = self.endpoints + np.array([dx, dy])
        return Segments(e, fit.line_through(e[:, 0], e[:, 1]), self.contrast)

    @classmethod
    def from_endpoints(cls, endpoints, contrast=None) -> "Segments":
        e = np.asarray(endpoints, float).reshape(-1, 2, 2)
        c = np.full(len(e), np.nan) if contrast is None else np.asarray(contrast, float)
        return cls(e, fit.line_through(e[:, 0], e[:, 1]).reshape(-1, 3), c)


#: Percentiles mapped to 0 and 255 when an integer image of more than 8 bits is reduced to 8 bits.
ROBUST_PERCENTILES = (0.1, 99.9)


def robust_uint8(image) -> np.ndarray:
    """An integer image of more than 8 bits (e.g. uint16) scaled to uint8 by robust percentiles.

    :data:`ROBUST_PERCENTILES` of the image map to 0 and 255 (values beyond are clipped), so
    a few hot or dead pixels do not squeeze the rest of the image into a few grey levels, as
    min–max normalisation would. A constant image maps to 0.
    """
    img = np.asarray(image)
    lo, hi = np.percentile(img, ROBUST_PERCENTILES)
    if not hi > lo:
        lo, hi = float(img.min()), float(img.max())
    if not hi > lo:
        return np.zeros(img.shape, np.uint8)
    out = (img.astype(np.float32) - np.float32(lo)) * np.float32(255.0 / (hi - lo))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def to_gray(image) -> np.ndarray:
    """A 2D uint8 grey image from grey/BGR/BGRA uint8, wider integer (robust scaling) or float images."""
    img = np.asarray(image)
    if img.dtype.kind in "ui" and img.dtype.itemsize > 1:
        img = robust_uint8(img)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim != 2:
        raise GeometryError(f"image must be grey (H, W) or colour (H, W, 3|4), got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return img


def _lsd(img, scale):
    det = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, scale)
    out = det.detect(img)[0]
    if out is None:
        return np.zeros((0, 2, 2))
    return out.reshape(-1, 2, 2).astype(float) + lsd_offset(scale)


#: FastLineDetector's Canny thresholds for an image that spans the full 8-bit range.
FLD_CANNY = 50.0


def _fld(img):
    """FastLineDetector with Canny thresholds :data:`FLD_CANNY` scaled down for a dim or
    low-contrast image: by its 0.1–99.9 percentile range over 80 % of the 8-bit range (at most
    1, at least 0.1), so that it keeps its edges; an image using 80 % of the range or more is
    unchanged."""
    lo, hi = np.percentile(img, ROBUST_PERCENTILES)
    th = FLD_CANNY * float(np.clip((hi - lo) / (0.8 * 255.0), 0.1, 1.0))
    det = cv2.ximgproc.createFastLineDetector(10, 1.414213562, th, th, 3, False)
    out = det.detect(img)
    return np.zeros((0, 2, 2)) if out is None else out.reshape(-1, 2, 2).astype(float)


def _edlines(img):
    ed = cv2.ximgproc.createEdgeDrawing()
    ed.detectEdges(img)
    out = ed.detectLines()
    return np.zeros((0, 2, 2)) if out is None else out.reshape(-1, 2, 2).astype(float)


def _canny_ransac(img, min_length, rng, inlier_px=1.0, max_gap=4.0, iterations=300, low=None, high=None):
    """Sequential RANSAC on Canny edge pixels (thesis §3.1.5)."""
    med = float(np.median(img))
    lo = low if low is not None else max(10.0, 0.5 * med)
    hi = high if high is not None else max(30.0, 1.5 * med, 2.0 * lo)
    edges = cv2.Canny(img, lo, hi, L2gradient=True)
    ys, xs = np.nonzero(edges)
    pts = np.column_stack([xs, ys]).astype(float)
    out = []
    gen = np.random.default_rng(rng)
    min_pts = max(int(min_length * 0.7), 5)
    while len(pts) >= min_pts:
        i = gen.integers(0, len(pts), iterations)
        j = gen.integers(0, len(pts), iterations)
        keep = i != j
        L = fit.line_through(pts[i[keep]], pts[j[keep]])
        if len(L) == 0:
            break
        d = np.abs(pts @ L[:, :2].T + L[:, 2])  # (P, hypotheses)
        score = (d <= inlier_px).sum(0)
        best = int(np.argmax(score))
        if score[best] < min_pts:
            break
        inl = d[:, best] <= inlier_px
        line, _, _ = fit.fit_tls(pts[inl])
        inl = np.abs(pts @ line[:2] + line[2]) <= inlier_px
        line, _, _ = fit.fit_tls(pts[inl])
        # split the inliers at gaps along the line
        q = pts[inl]
        dirv = np.array([line[1], -line[0]])
        s = q @ dirv
        order = np.argsort(s)
        s, q = s[order], q[order]
        cut = np.flatnonzero(np.diff(s) > max_gap) + 1
        used = np.zeros(len(q), bool)
        for a, b in zip(np.r_[0, cut], np.r_[cut, len(q)]):
            if s[b - 1] - s[a] >= min_length and b - a >= min_pts:
                l2, _, _ = fit.fit_tls(q[a:b])
                e = fit.segment_endpoints(l2, q[a:b])
                out.append(e)
            used[a:b] = True
        idx = np.flatnonzero(inl)[order]
        rest = np.ones(len(pts), bool)
        rest[idx] = False
        pts = pts[rest]
    return np.array(out).reshape(-1, 2, 2)


def detect(
    image,
    method: str = "lsd",
    *,
    min_length: float | None = None,
    refine: bool = True,
    lsd_scale: float = LSD_SCALE,
    track_config: TrackConfig | None = None,
    rng: int | np.random.Generator | None = 0,
    roi: tuple[int, int, int, int] | None = None,
) -> Segments:
    """Detect line segments in ``image`` (grey or colour).

    ``method`` in :data:`DETECTORS`; ``min_length`` px (default :func:`default_min_length` of
    the full image); ``refine``: sub-pixel re-measurement
    with the tracker (segments it loses are dropped); ``roi = (x, y, w, h)``: detect only in
    that window (coordinates stay those of the full image).
    """
    if method not in DETECTORS:
        raise GeometryError(f"detect: method must be one of {DETECTORS}, got {method!r}")
    full = to_gray(image)
    if min_length is None:
        min_length = default_min_length(full.shape[1], full.shape[0])
    if not (min_length >= 0):
        raise GeometryError(f"detect: min_length must be ≥ 0, got {min_length}")
    x0 = y0 = 0
    img = full
    if roi is not None:
        x0, y0, w, h = (int(v) for v in roi)
        x0, y0 = max(x0, 0), max(y0, 0)
        img = full[y0 : y0 + h, x0 : x0 + w]
        if img.size == 0:
            return Segments(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros(0))
    if method == "lsd":
        e = _lsd(img, lsd_scale)
    elif method == "fld":
        e = _fld(img)
    elif method == "edlines":
        e = _edlines(img)
    else:
        e = _canny_ransac(img, min_length, rng)
    e = e + np.array([x0, y0], float)
    e = e[np.linalg.norm(e[:, 1] - e[:, 0], axis=-1) >= max(min_length, 1e-6)]
    if len(e) == 0:
        return Segments(np.zeros((0, 2, 2)), np.zeros((0, 3)), np.zeros(0))
    if refine:
        cfg = track_config or TrackConfig(search_radius=3.0)
        m = track_lines(full, e, np.zeros(len(e)), config=cfg)
        keep = ~m.lost
        ends = m.segments[keep]
        pol = m.polarity[keep]
        contrast = m.contrast[keep]
        ends = np.where((pol < 0)[:, None, None], ends[:, ::-1], ends)
        ok = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=-1) >= min_length
        return Segments.from_endpoints(ends[ok], contrast[ok])
    # unrefined: orient by the mean gradient across the segment (bright side positive)
    segs = Segments.from_endpoints(e)
    pol = _polarity(full, segs)
    ends = np.where((pol < 0)[:, None, None], e[:, ::-1], e)
    return Segments.from_endpoints(ends)


def _polarity(img, segs: Segments, offset: float = 2.0) -> np.ndarray:
    """+1 where the image is brighter on the positive side of each line, −1 otherwise."""
    H, W = img.shape
    t = np.linspace(0.2, 0.8, 9)
    p = segs.endpoints[:, :1] + t[None, :, None] * (segs.endpoints[:, 1:] - segs.endpoints[:, :1])
    n = segs.lines[:, None, :2]
    def sample(q):
        x = np.clip(np.rint(q[..., 0]), 0, W - 1).astype(int)
        y = np.clip(np.rint(q[..., 1]), 0, H - 1).astype(int)
        return img[y, x].astype(float)
    d = sample(p + offset * n) - sample(p - offset * n)
    return np.where(d.sum(-1) >= 0, 1.0, -1.0)
