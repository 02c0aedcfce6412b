"""Stereo line matching on real images: LSD segments, LBD descriptors, epipolar gates, 3D lines.

:func:`detect_stereo_lines` is the one code path of ``stereovs detect``, of the tracker's
start-up (:meth:`stereovs.vision.pipeline.StereoLineTracker.initialise`) and of the stream
engines' re-detection. Steps, all batched over segments or candidate pairs:

1. **Segments.** LSD (:func:`stereovs.vision.detect.detect`, raw images) in both images,
   oriented with the brighter side on the positive side of ``l ∝ p0 × p1`` (polarity +1);
   segments shorter than ``min_length_px`` (a fraction of the image diagonal by default)
   are dropped. End points are undistorted (ideal pixels) for all the geometry.
2. **Descriptors.** LBD binary descriptors (``cv2.line_descriptor.BinaryDescriptor``,
   OpenCV contrib; 256 bits) of every segment, computed on the raw images from
   ``KeyLine`` objects built from the LSD segments.
3. **Candidate pairs** (left ``i``, right ``j``): epipolar overlap ≥ ``min_overlap``
   (:func:`stereovs.vision.associate.epipolar_overlap`), oriented angle ≤ ``max_angle_deg``
   (orientation carries the polarity, so a dark-to-bright edge never matches a
   bright-to-dark one), Hamming distance ≤ ``max_hamming``, and the **disparity
   consistency** along the common part: both ends of the epipolar overlap reconstruct in
   front of both cameras within ``depth_range_m``.
4. **Assignment.** Left–right check and one-to-one assignment: a pair is kept when each
   segment is the other's best candidate (smallest Hamming distance, ties broken by the
   geometric cost), which is the "mutual best" rule of line-based SLAM front ends.
5. **Sub-pixel refinement** (``refine=True``): both segments of every pair are re-measured
   by the batched gradient edge fit of :func:`stereovs.vision.track.track_lines`
   (area estimator along the minor axis, Tukey refit); pairs lost there keep their
   LSD lines.
6. **Reconstruction** (:meth:`StereoRig.reconstruct`, thesis eq. 2.3–2.4) of the common
   part: the left segment is clipped to the epipolar band of the right one, its end rays
   meet the 3D line. **Conditioning gate** derived from the pixel noise: a line is kept
   when its predicted relative depth standard deviation (σ = ``pixel_noise_px`` on both
   image lines) is ≤ ``max_rel_depth_std``. A line near the baseline direction is
   rejected by it (a line 0.05° from the epipolar lines has a 1/sin(0.05°) ≈ 1100
   amplification of the pixel noise in disparity).

Depth standard deviation per line (``depth_std_m``): first-order propagation of the pixel
noise through the reconstruction, by perturbing the offset of each image line by σ px
(finite difference of the end-point depths; the two images' contributions in quadrature,
largest of the two end points). σ is the fit's own end-point uncertainty
``2·rms/√n`` (floored at ``pixel_noise_px``/4) for refined lines, ``pixel_noise_px`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import cv2
import numpy as np

from stereovs.errors import ConfigError, GeometryError
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import associate, detect as det, edge_refine, fit
from stereovs.vision.calibration import LensModel, StereoCalibration

__all__ = ["StereoMatchSettings", "StereoLineSet", "detect_stereo_lines", "lbd_descriptors", "hamming_pairs",
           "depth_std", "rig_and_lenses", "epipolar_coordinate", "side_consistency", "mutual_best",
           "merge_collinear"]

#: Model-error floor (px) added in quadrature to the alignment's own offset uncertainty for
#: ``depth_std_m``: radiometric and geometric differences between the views that the noise-only
#: covariance misses. Chosen on the Motorcycle pair so that about 2/3 of its lines are within
#: one predicted standard deviation of the true depth (``benchmarks/bench_stereo_match.py``).
MIN_SIGMA_PX = 0.08

#: Default minimum segment length as a fraction of the image diagonal (≈ 14 px at 741×500).
MIN_LENGTH_FRACTION = 0.016


@dataclass(frozen=True)
class StereoMatchSettings:
    """Every knob of :func:`detect_stereo_lines` (pixels unless stated).

    ``min_length_px``: shortest LSD segment kept (default :data:`MIN_LENGTH_FRACTION` of the
    image diagonal, at least 10 px); ``lsd_scale``: LSD's internal resampling;
    ``min_overlap``: epipolar overlap (fraction of the shorter extent); ``max_angle_deg``:
    oriented angle between the two segments; ``max_hamming``: LBD distance (bits of 256);
    ``depth_range_m``: accepted depths (m) in both cameras; ``pixel_noise_px``: nominal
    standard deviation of an image line's offset; ``max_rel_depth_std``: conditioning gate
    (relative depth standard deviation predicted from the pixel noise); ``refine``: sub-pixel
    re-measurement; ``search_radius_px``, ``min_contrast``: its edge search and loss threshold;
    ``max_lines``: keep the longest pairs (None: all).
    """

    min_length_px: float = 14.0
    detector: str = "lsd"
    merge: bool = True
    lsd_scale: float = 1.0
    min_overlap: float = 0.5
    max_angle_deg: float = 10.0
    max_hamming: float = 50.0
    max_ratio: float = 1.0
    max_side_disagreement: float = 0.4
    align: bool = True
    align_half_width_px: float = 3.0
    align_samples: int = 16
    align_iterations: int = 3
    depth_range_m: tuple[float, float] = (0.05, 100.0)
    pixel_noise_px: float = 0.5
    max_rel_depth_std: float = 0.05
    refine: bool = False
    search_radius_px: float = 2.0
    min_contrast: float = 6.0
    max_lines: int | None = None

    def __post_init__(self):
        pos = ("min_length_px", "lsd_scale", "max_angle_deg", "pixel_noise_px", "max_rel_depth_std", "search_radius_px")
        for k in pos:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ConfigError(f"StereoMatchSettings: {k} must be a finite number > 0, got {v!r}")
        for k in ("min_overlap", "max_hamming", "min_contrast"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"StereoMatchSettings: {k} must be a finite number ≥ 0, got {v!r}")
        if self.min_overlap > 1:
            raise ConfigError(f"StereoMatchSettings: min_overlap must be in [0, 1], got {self.min_overlap}")
        lo, hi = (float(x) for x in self.depth_range_m)
        if not (0 < lo < hi):
            raise ConfigError(f"StereoMatchSettings: depth_range_m must be (near, far) with 0 < near < far, got {self.depth_range_m}")
        if self.detector not in det.DETECTORS:
            raise ConfigError(f"StereoMatchSettings: detector must be one of {det.DETECTORS}, got {self.detector!r}")
        if self.max_lines is not None and not (isinstance(self.max_lines, (int, np.integer)) and self.max_lines > 0):
            raise ConfigError(f"StereoMatchSettings: max_lines must be a positive integer or None, got {self.max_lines!r}")

    @classmethod
    def for_image(cls, width, height, **overrides) -> "StereoMatchSettings":
        """Defaults for a ``width × height`` image: ``min_length_px`` = 2 % of the diagonal (≥ 10 px)."""
        if not (int(width) > 0 and int(height) > 0):
            raise ConfigError(f"StereoMatchSettings.for_image: image size must be positive, got {width}×{height}")
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise ConfigError(f"StereoMatchSettings.for_image: unknown setting(s) {sorted(unknown)}")
        diag = float(np.hypot(width, height))
        base = dict(min_length_px=max(10.0, MIN_LENGTH_FRACTION * diag))
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**base)


@dataclass(frozen=True)
class StereoLineSet:
    """``n`` matched stereo lines (all arrays of length ``n``; rig frame, metres; ideal pixels).

    ``seg_left``, ``seg_right`` ``(n, 2, 2)``: segment end points (undistorted, OpenCV pixel
    centres; the left one clipped to the epipolar band of the right one); ``l_left``,
    ``l_right`` ``(n, 3)`` oriented image lines (``a²+b²=1``, brighter side positive);
    ``v``, ``w`` ``(n, 3)`` Plücker lines; ``endpoints (n, 2, 3)`` 3D segment end points;
    ``conditioning (n,)`` (sine of the angle between the interpretation planes);
    ``depth_std_m (n,)``; ``polarity_left``, ``polarity_right`` ``(n,)`` (+1: brighter on
    the positive side of the line); ``descriptors_left`` ``(n, 32)`` uint8 LBD or None;
    ``hamming (n,)`` LBD distances; ``refined (n,)`` True where the sub-pixel fit succeeded;
    ``counts``: how many segments / candidates / matches / rejections each stage produced
    (for diagnostics: why a pair gave no line).
    """

    seg_left: np.ndarray
    seg_right: np.ndarray
    l_left: np.ndarray
    l_right: np.ndarray
    v: np.ndarray
    w: np.ndarray
    endpoints: np.ndarray
    conditioning: np.ndarray
    depth_std_m: np.ndarray
    polarity_left: np.ndarray
    polarity_right: np.ndarray
    descriptors_left: np.ndarray | None
    hamming: np.ndarray = field(default_factory=lambda: np.zeros(0))
    refined: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    side_disagreement: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    aligned: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    align_rms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.seg_left)

    def select(self, idx) -> "StereoLineSet":
        """Sub-set ``idx`` (mask or indices) of the lines."""
        vals = {}
        for f in fields(self):
            a = getattr(self, f.name)
            vals[f.name] = a if (a is None or f.name == "counts") else a[idx]
        return StereoLineSet(**vals)

    def hint(self) -> str:
        """Why the set is empty (or ``""``): the first stage that produced nothing."""
        if len(self):
            return ""
        c = self.counts
        if not c.get("segments_left") or not c.get("segments_right"):
            side = "left" if not c.get("segments_left") else "right"
            return (f"no line segment of at least {c.get('min_length_px', 0):.0f} px in the {side} image "
                    "(flat or very dark image? try a smaller --min-length)")
        if not c.get("candidates"):
            return ("no left/right segment pair passed the epipolar overlap, angle and descriptor gates "
                    "(images swapped, unrectified calibration or wrong calibration?)")
        if not c.get("matched"):
            return "no candidate pair reconstructs at a depth within the accepted range in front of both cameras"
        return (f"all {c.get('matched')} matched pair(s) rejected by their reconstruction conditioning "
                f"(predicted relative depth error > {c.get('max_rel_depth_std', 0):.0%}: lines near the baseline direction)")


def rig_and_lenses(calibration) -> tuple[StereoRig, tuple[LensModel, LensModel]]:
    """``(rig, (left lens, right lens))`` of a :class:`StereoCalibration` or a bare :class:`StereoRig`."""
    if isinstance(calibration, StereoCalibration):
        return calibration.rig, calibration.lenses
    if isinstance(calibration, StereoRig):
        z = np.zeros(5)
        return calibration, (LensModel(calibration.left.K, z), LensModel(calibration.right.K, z))
    raise GeometryError(f"calibration must be a StereoCalibration or a StereoRig, got {type(calibration).__name__}")


# --------------------------------------------------------------------------------------------
# descriptors
# --------------------------------------------------------------------------------------------
_BD = None


def _descriptor():
    global _BD
    if _BD is None:
        _BD = cv2.line_descriptor.BinaryDescriptor.createBinaryDescriptor()
    return _BD


def lbd_descriptors(gray, segments) -> np.ndarray:
    """LBD descriptors ``(N, 32)`` uint8 of segments ``(N, 2, 2)`` (pixels of ``gray``).

    ``KeyLine`` objects are built from the segments (octave 0); OpenCV returns them in the
    given order (checked by ``class_id``).
    """
    S = np.asarray(segments, np.float32).reshape(-1, 2, 2)
    if len(S) == 0:
        return np.zeros((0, 32), np.uint8)
    kls = []
    KeyLine = cv2.line_descriptor.KeyLine
    length = np.linalg.norm(S[:, 1] - S[:, 0], axis=-1)
    ang = np.arctan2(S[:, 1, 1] - S[:, 0, 1], S[:, 1, 0] - S[:, 0, 0])
    mid = S.mean(1)
    for i in range(len(S)):
        k = KeyLine()
        (x0, y0), (x1, y1) = S[i].tolist()
        k.startPointX, k.startPointY, k.endPointX, k.endPointY = x0, y0, x1, y1
        k.sPointInOctaveX, k.sPointInOctaveY, k.ePointInOctaveX, k.ePointInOctaveY = x0, y0, x1, y1
        k.lineLength = float(length[i])
        k.numOfPixels = int(length[i])
        k.angle = float(ang[i])
        k.octave = 0
        k.class_id = i
        k.pt = (float(mid[i, 0]), float(mid[i, 1]))
        k.size = float(abs(x1 - x0) * abs(y1 - y0))
        k.response = float(length[i] / max(gray.shape))
        kls.append(k)
    out_kl, desc = _descriptor().compute(np.ascontiguousarray(gray), kls)
    ids = np.array([k.class_id for k in out_kl], int)
    D = np.zeros((len(S), 32), np.uint8)
    if desc is not None and len(ids):
        D[ids] = desc
    return D


_POPCOUNT = np.array([bin(k).count("1") for k in range(256)], np.uint8)


def hamming_pairs(dl, dr, i, j) -> np.ndarray:
    """Hamming distances ``(C,)`` between descriptors ``dl[i]`` and ``dr[j]`` (byte popcount table)."""
    i = np.asarray(i, int)
    j = np.asarray(j, int)
    if len(i) == 0:
        return np.zeros(0)
    x = np.bitwise_xor(np.asarray(dl, np.uint8)[i], np.asarray(dr, np.uint8)[j])
    return _POPCOUNT[x].sum(-1, dtype=np.int32).astype(float)


# --------------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------------
def _clip_to_epipolar(F, seg_left, seg_right) -> np.ndarray:
    """The part of each left segment inside the epipolar band of its right segment, ``(n, 2, 2)``."""
    SL = np.asarray(seg_left, float)
    SR = np.asarray(seg_right, float)
    h = np.concatenate([SR, np.ones(SR.shape[:-1] + (1,))], -1)
    ep = h @ F.T  # epipolar lines in the left image of the right end points: F x_r
    p0 = SL[..., 0, :]
    d = SL[..., 1, :] - p0
    num = np.einsum("...kc,...c->...k", ep[..., :2], p0) + ep[..., 2]
    den = np.einsum("...kc,...c->...k", ep[..., :2], d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -num / den
    lo = np.clip(np.nanmin(t, -1), 0.0, 1.0)
    hi = np.clip(np.nanmax(t, -1), 0.0, 1.0)
    bad = ~np.isfinite(t).all(-1)
    lo = np.where(bad, 0.0, lo)
    hi = np.where(bad, 1.0, hi)
    return np.stack([p0 + lo[..., None] * d, p0 + hi[..., None] * d], axis=-2)


def depth_std(rig: StereoRig, l_left, l_right, seg_left, sigma_left, sigma_right) -> tuple[np.ndarray, np.ndarray]:
    """``(depth_std_m, depth_m)`` ``(n,)``: first-order depth standard deviation of each 3D line.

    Each image line's offset is moved by its σ (px) and the line reconstructed again; the
    depth change of the two 3D end points (left end rays ∩ 3D line) is the sensitivity. The
    two images' contributions add in quadrature; the larger of the two end points is
    returned, with the mean end-point depth (left camera).
    """
    ll = np.asarray(l_left, float)
    lr = np.asarray(l_right, float)
    A = associate.ray_matrix(rig.left)
    C = rig.left.center

    def ends_depth(a, b):
        rec = rig.reconstruct(a, b, 0.0)
        X = associate._endpoints_3d(A, C, rec.v, rec.w, seg_left)
        return rig.left.to_camera(X)[..., 2]

    z0 = ends_depth(ll, lr)
    dz = np.zeros_like(z0)
    for k, s in ((0, sigma_left), (1, sigma_right)):
        s = np.broadcast_to(np.asarray(s, float), ll.shape[:1])
        e = np.zeros_like(ll)
        e[:, 2] = 1e-3
        z1 = ends_depth(ll + e, lr) if k == 0 else ends_depth(ll, lr + e)
        dz = dz + ((z1 - z0) / 1e-3 * s[:, None]) ** 2
    std = np.sqrt(dz).max(-1)
    return np.where(np.isfinite(std), std, np.inf), z0.mean(-1)


# --------------------------------------------------------------------------------------------
# the matcher
# --------------------------------------------------------------------------------------------
def merge_collinear(segments, *, max_angle_deg: float = 2.0, max_distance: float = 1.0, max_gap: float = 4.0) -> np.ndarray:
    """Merge the oriented segments ``(N, 2, 2)`` that lie on one edge (pieces of one detection).

    Two segments are joined when their orientations differ by at most ``max_angle_deg``,
    every end point of each lies within ``max_distance`` px of the other's line, and the gap
    between them along the line is at most ``max_gap`` px; the groups (connected components,
    :func:`scipy.sparse.csgraph.connected_components`) become one segment: the TLS line of
    their end points weighted by length, from the first to the last projected end point.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    S = np.asarray(segments, float).reshape(-1, 2, 2)
    N = len(S)
    if N < 2:
        return S
    u = S[:, 1] - S[:, 0]
    L = np.linalg.norm(u, axis=-1)
    u = u / L[:, None]
    lines = fit.line_through(S[:, 0], S[:, 1])
    # pairs of similar orientation: a sweep over the sorted angles (no N × N matrix)
    th = np.arctan2(u[:, 1], u[:, 0])
    tol = np.radians(max_angle_deg)
    th2 = np.concatenate([th, th + 2 * np.pi])  # wrap-around at ±π
    idx2 = np.concatenate([np.arange(N), np.arange(N)])
    order = np.argsort(th2, kind="stable")
    ts, ids = th2[order], idx2[order]
    hi = np.searchsorted(ts, ts + tol, side="right")
    cnt = hi - np.arange(len(ts)) - 1
    a = np.repeat(np.arange(len(ts)), cnt)
    b = a + 1 + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    i, j = ids[a], ids[b]
    keep = i != j
    i, j = np.minimum(i[keep], j[keep]), np.maximum(i[keep], j[keep])
    if len(i) == 0:
        return S
    pair = np.unique(i * N + j)
    i, j = pair // N, pair % N
    dij = np.abs(np.einsum("kpc,kc->kp", S[j], lines[i, :2]) + lines[i, 2:3]).max(-1)
    dji = np.abs(np.einsum("kpc,kc->kp", S[i], lines[j, :2]) + lines[j, 2:3]).max(-1)
    si = np.einsum("kpc,kc->kp", S[i], u[i])  # abscissae along segment i
    sj = np.einsum("kpc,kc->kp", S[j], u[i])
    gap = np.maximum(sj.min(-1) - si.max(-1), si.min(-1) - sj.max(-1))
    ok = (dij <= max_distance) & (dji <= max_distance) & (gap <= max_gap)
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return S
    n_comp, lab = connected_components(coo_matrix((np.ones(len(i)), (i, j)), shape=(N, N)), directed=False)
    if n_comp == N:
        return S
    # per group of ≥ 2 members: length-weighted TLS through the end points, oriented like its longest member
    size = np.bincount(lab, minlength=n_comp)
    single = size[lab] == 1
    multi = np.flatnonzero(~single)
    g_ids, g_lab = np.unique(lab[multi], return_inverse=True)
    G, K = len(g_ids), int(size[g_ids].max())
    order = np.argsort(g_lab, kind="stable")
    members = multi[order]
    rank = np.arange(len(members)) - np.searchsorted(g_lab[order], g_lab[order])
    pts = np.zeros((G, K, 2, 2))
    wts = np.zeros((G, K, 2))
    pts[g_lab[order], rank] = S[members]
    wts[g_lab[order], rank] = L[members, None]
    gline, _, _ = fit.fit_tls(pts.reshape(G, 2 * K, 2), wts.reshape(G, 2 * K))
    longest = np.full(G, -1)
    by_len = np.argsort(L[members])
    longest[g_lab[order][by_len]] = members[by_len]
    gline = fit.orient_lines(gline, lines[longest])
    d = np.stack([gline[:, 1], -gline[:, 0]], -1)
    t = np.einsum("gnpc,gc->gnp", pts, d).reshape(G, -1)
    w = wts.reshape(G, -1) > 0
    t0 = np.where(w, t, np.inf).min(-1)
    t1 = np.where(w, t, -np.inf).max(-1)
    foot = -gline[:, 2:3] * gline[:, :2]
    out = np.stack([foot + t0[:, None] * d, foot + t1[:, None] * d], 1)
    flip = np.einsum("gc,gc->g", out[:, 1] - out[:, 0], u[longest]) < 0
    out = np.where(flip[:, None, None], out[:, ::-1], out)
    return np.concatenate([S[single], out])


def _segments(gray, lens: LensModel, s: StereoMatchSettings):
    d = det.detect(gray, s.detector, min_length=min(s.min_length_px, 10.0), refine=False, lsd_scale=s.lsd_scale)
    raw = d.endpoints
    if s.merge:
        raw = merge_collinear(raw)
    raw = raw[np.linalg.norm(raw[:, 1] - raw[:, 0], axis=-1) >= s.min_length_px]
    ideal = lens.undistort(raw) if not lens.is_identity else raw
    return raw, ideal


def epipolar_coordinate(rig: StereoRig, cam, px) -> np.ndarray:
    """Epipolar-plane angle ``φ (...)`` (radians) of pixels ``px (..., 2)`` of camera ``cam`` of ``rig``.

    Every epipolar plane contains the baseline; ``φ`` is the angle of the plane around it
    (0 for the plane through the left optical axis). Corresponding points of the two images
    have equal ``φ`` whatever the rig (rectified or not), so the epipolar overlap of two
    segments is the overlap of their ``φ`` intervals.
    """
    b = rig.right.center - rig.left.center
    b = b / np.linalg.norm(b)
    z = rig.left.R.T @ np.array([0.0, 0.0, 1.0])
    u1 = z - (z @ b) * b
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(b, u1)
    A = associate.ray_matrix(cam)
    d = np.asarray(px, float) @ A[:2] + A[2]
    return np.arctan2(d @ u2, d @ u1)


def _candidates(rig, F, SL, SR, s: StereoMatchSettings):
    """Geometric candidate pairs ``(i, j, geometric cost)``: oriented angle, epipolar overlap, depth."""
    ul = SL[:, 1] - SL[:, 0]
    ur = SR[:, 1] - SR[:, 0]
    ul = ul / np.linalg.norm(ul, axis=-1, keepdims=True)
    ur = ur / np.linalg.norm(ur, axis=-1, keepdims=True)
    pl = np.sort(epipolar_coordinate(rig, rig.left, SL), -1)
    pr = np.sort(epipolar_coordinate(rig, rig.right, SR), -1)
    inter = np.minimum(pl[:, None, 1], pr[None, :, 1]) - np.maximum(pl[:, None, 0], pr[None, :, 0])
    shorter = np.minimum((pl[:, 1] - pl[:, 0])[:, None], (pr[:, 1] - pr[:, 0])[None, :])
    cos = ul @ ur.T
    # oriented angle gate (it carries the polarity) and epipolar overlap gate
    gate = (cos >= np.cos(np.radians(s.max_angle_deg))) & (inter >= s.min_overlap * shorter) & (inter > 0)
    i, j = np.nonzero(gate)
    if len(i) == 0:
        return i, j, np.zeros(0)
    ov = inter[i, j] / np.maximum(shorter[i, j], 1e-12)
    # disparity consistency: both ends of the common part in front of both cameras, in range
    ll = fit.line_through(SL[i, 0], SL[i, 1])
    lr = fit.line_through(SR[j, 0], SR[j, 1])
    rec = rig.reconstruct(ll, lr, 0.0)
    common = _clip_to_epipolar(F, SL[i], SR[j])
    X = associate.endpoints_3d(rig, rec.v, rec.w, common)
    ok = rec.valid
    for cam in rig.cameras:
        z = cam.to_camera(X)[..., 2]
        ok &= np.all((z >= s.depth_range_m[0]) & (z <= s.depth_range_m[1]), axis=-1)
    ang = np.degrees(np.arccos(np.clip(cos[i, j], -1, 1)))
    geo = (1.0 - ov) + ang / s.max_angle_deg
    return i[ok], j[ok], geo[ok]


def second_best(i, cost, n) -> np.ndarray:
    """For each pair ``k``, the smallest ``cost`` among the *other* pairs sharing its ``i[k]`` (inf if none)."""
    best = np.full(n, np.inf)
    np.minimum.at(best, i, cost)
    is_best = cost <= best[i]
    # second smallest per group: the minimum after masking one best per group
    order = np.lexsort((cost, i))
    first = np.ones(len(i), bool)
    first[1:] = i[order][1:] != i[order][:-1]
    second = np.full(n, np.inf)
    np.minimum.at(second, i[order][~first], cost[order][~first])
    return np.where(is_best, second[i], best[i])


def _bilinear(img, pts) -> np.ndarray:
    """``img`` sampled at ``pts (..., 2)`` (bilinear, border replicated) as float32."""
    P = np.asarray(pts, np.float32)
    n = int(np.prod(P.shape[:-1]))
    cols = 1024
    flat = np.zeros((-(-n // cols) * cols, 2), np.float32)  # remap maps must stay below 32767 rows
    flat[:n] = P.reshape(-1, 2)
    flat = flat.reshape(-1, cols, 2)
    out = cv2.remap(img, np.ascontiguousarray(flat[..., 0]), np.ascontiguousarray(flat[..., 1]), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:n].astype(np.float32).reshape(P.shape[:-1])


def side_consistency(F, gl, gr, seg_left, l_left, l_right, offsets=(1.5, 2.5, 3.5), n_samples: int = 16):
    """Photometric disagreement ``(n, 2)`` of the two sides of each matched line (−, + side).

    Points along the left segment are mapped to the right line through their epipolar
    lines; both images are sampled at ``offsets`` px on each side along the line normals.
    The disagreement of a side is the median absolute grey-level difference over its
    samples, over the edge contrast (median |+side − −side| in the left image). A side that
    disagrees is an occlusion (the two cameras see different backgrounds) or a view-dependent
    edge (specularity, silhouette of a curved surface): the line's depth is not that of a
    3D edge.
    """
    n = len(seg_left)
    if n == 0:
        return np.zeros((0, 2))
    t = (np.arange(n_samples) + 0.5) / n_samples
    P = seg_left[:, :1] + t[None, :, None] * (seg_left[:, 1:] - seg_left[:, :1])  # (n, T, 2)
    h = np.concatenate([P, np.ones(P.shape[:-1] + (1,))], -1)
    ep = h @ F  # epipolar lines in the right image
    X = np.cross(ep, np.asarray(l_right, float)[:, None, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        Q = X[..., :2] / X[..., 2:3]
    o = np.concatenate([-np.asarray(offsets), np.asarray(offsets)])
    nl = np.asarray(l_left, float)[:, None, None, :2]
    nr = np.asarray(l_right, float)[:, None, None, :2]
    A = _bilinear(gl, P[:, :, None] + o[None, None, :, None] * nl)  # (n, T, 2K)
    B = _bilinear(gr, np.nan_to_num(Q, nan=-1e4)[:, :, None] + o[None, None, :, None] * nr)
    k = len(offsets)
    diff = np.abs(A - B)
    contrast = np.abs(np.median(A[..., k:], axis=(1, 2)) - np.median(A[..., :k], axis=(1, 2)))
    dis = np.stack([np.median(diff[..., :k], axis=(1, 2)), np.median(diff[..., k:], axis=(1, 2))], -1)
    bad = ~np.all(np.isfinite(Q), axis=(1, 2))
    out = dis / np.maximum(contrast, 1.0)[:, None]
    return np.where(bad[:, None], np.inf, out)


def mutual_best(i, j, cost, nL, nR) -> np.ndarray:
    """Mask of the pairs ``(i, j)`` that are each other's smallest ``cost`` (ties: first)."""
    if len(i) == 0:
        return np.zeros(0, bool)
    order = np.lexsort((cost,))
    best_l = np.full(nL, -1)
    best_r = np.full(nR, -1)
    # first occurrence in cost order = best
    oi = order[::-1]
    best_l[i[oi]] = oi
    best_r[j[oi]] = oi
    k = np.arange(len(i))
    return (best_l[i] == k) & (best_r[j] == k)


def detect_stereo_lines(calib, left, right, settings: StereoMatchSettings | None = None) -> StereoLineSet:
    """Detect, match, refine and reconstruct the straight lines of a stereo pair (see the module doc).

    ``calib``: :class:`StereoCalibration` (or :class:`StereoRig`); ``left``, ``right``: raw
    images (uint8/uint16, grey or BGR) of the calibration's size; ``settings``: default
    :meth:`StereoMatchSettings.for_image` of the image size.
    """
    rig, lenses = rig_and_lenses(calib)
    gl, gr = det.to_gray(left), det.to_gray(right)
    W, H = rig.left.width, rig.left.height
    for name, g in (("left", gl), ("right", gr)):
        if g.shape != (H, W):
            raise GeometryError(f"detect_stereo_lines: the {name} image is {g.shape[1]}×{g.shape[0]} but the calibration is for {W}×{H}")
    s = settings or StereoMatchSettings.for_image(W, H)
    rawL, SL = _segments(gl, lenses[0], s)
    rawR, SR = _segments(gr, lenses[1], s)
    counts = dict(segments_left=len(SL), segments_right=len(SR), min_length_px=s.min_length_px,
                  max_rel_depth_std=s.max_rel_depth_std)
    F = rig.fundamental_matrix()
    if len(SL) and len(SR):
        i, j, geo = _candidates(rig, F, SL, SR, s)
    else:
        i = j = np.zeros(0, int)
        geo = np.zeros(0)
    # LBD descriptors of the segments that have a geometric candidate only (each is independent)
    DL, DR = np.zeros((len(SL), 32), np.uint8), np.zeros((len(SR), 32), np.uint8)
    ui, uj = np.unique(i), np.unique(j)
    DL[ui], DR[uj] = lbd_descriptors(gl, rawL[ui]), lbd_descriptors(gr, rawR[uj])
    ham = hamming_pairs(DL, DR, i, j)
    keep = ham <= s.max_hamming
    i, j, ham, geo = i[keep], j[keep], ham[keep], geo[keep]
    counts["candidates"] = len(i)
    c = ham + 1e-3 * geo
    keep = mutual_best(i, j, c, len(SL), len(SR))
    if s.max_ratio < 1.0:
        keep &= (ham <= s.max_ratio * second_best(i, ham, len(SL))) & (ham <= s.max_ratio * second_best(j, ham, len(SR)))
    i, j, ham = i[keep], j[keep], ham[keep]
    counts["matched"] = len(i)
    segL, segR = SL[i], SR[j]
    n = len(i)
    sig_l = np.full(n, s.pixel_noise_px)
    sig_r = np.full(n, s.pixel_noise_px)
    refined = np.zeros(n, bool)
    if s.refine and n:
        segL, segR, sig_l, sig_r, refined = _refine(gl, gr, lenses, rawL[i], rawR[j], segL, segR, s)
    ll = fit.line_through(segL[:, 0], segL[:, 1]).reshape(-1, 3)
    lr = fit.line_through(segR[:, 0], segR[:, 1]).reshape(-1, 3)
    common = _clip_to_epipolar(F, segL, segR)
    dis = side_consistency(F, gl, gr, common, ll, lr) if n else np.zeros((0, 2))
    aligned = np.zeros(n, bool)
    arms = np.full(n, np.nan)
    if s.align and n:
        side_w = (dis <= np.maximum(s.max_side_disagreement, 0.3)).astype(float)
        side_w = np.where(side_w.sum(-1, keepdims=True) > 0, side_w, 1.0)
        a = edge_refine.align_pairs(F, gl, gr, common, segR, side_weights=side_w, half_width=s.align_half_width_px,
                                    n_samples=s.align_samples, iterations=s.align_iterations)
        segR = np.where(a.ok[:, None, None], a.segments, segR)
        lr = fit.line_through(segR[:, 0], segR[:, 1]).reshape(-1, 3)
        common = _clip_to_epipolar(F, segL, segR)
        # noise of an aligned pair: the alignment's own uncertainty (offset of the right line at
        # its ends) and a floor in quadrature; the left line's own error moves the 3D line along
        # the left rays, not in depth
        sig_a = np.where(np.isfinite(a.shift_std), a.shift_std, -np.inf).max(-1)
        use = a.ok & np.isfinite(sig_a)
        sig_r = np.where(use, np.hypot(sig_a, MIN_SIGMA_PX), sig_r)
        sig_l = np.where(use, MIN_SIGMA_PX, sig_l)
        counts["aligned"] = int(np.count_nonzero(a.ok))
        aligned, arms = a.ok, a.rms
    std, z = depth_std(rig, ll, lr, common, sig_l, sig_r)
    gate_std, _ = depth_std(rig, ll, lr, common, s.pixel_noise_px, s.pixel_noise_px)
    rec = rig.reconstruct(ll, lr, 0.0)
    ok = rec.valid & np.isfinite(z) & (gate_std <= s.max_rel_depth_std * np.abs(z))
    counts["ill_conditioned"] = int(np.count_nonzero(~ok))
    if s.max_side_disagreement < np.inf and n:
        photo = np.all(dis <= s.max_side_disagreement, axis=-1)
        counts["inconsistent_sides"] = int(np.count_nonzero(ok & ~photo))
        ok &= photo
    X = associate.endpoints_3d(rig, rec.v, rec.w, common)
    order = np.flatnonzero(ok)
    order = order[np.argsort(-np.linalg.norm(common[order, 1] - common[order, 0], axis=-1), kind="stable")]
    if s.max_lines:
        order = order[: s.max_lines]
    out = StereoLineSet(
        seg_left=common, seg_right=segR, l_left=ll, l_right=lr, v=rec.v, w=rec.w, endpoints=X,
        conditioning=rec.conditioning, depth_std_m=std, polarity_left=np.ones(n), polarity_right=np.ones(n),
        descriptors_left=DL[i], hamming=ham, refined=refined, side_disagreement=dis,
        aligned=aligned, align_rms=arms, counts=counts,
    )
    return out.select(order)


def _refine(gl, gr, lenses, rawL, rawR, segL, segR, s: StereoMatchSettings):
    """Sub-pixel re-measurement of both segments of each pair (:func:`edge_refine.refine_segments`).

    The fit runs in the raw images; with lens distortion the refined end points are then
    undistorted. A pair keeps its LSD segments unless both fits succeed.
    """
    out = []
    for g, raw, lens in ((gl, rawL, lenses[0]), (gr, rawR, lenses[1])):
        e = edge_refine.refine_segments(g, raw, search=s.search_radius_px, min_step=s.min_contrast)
        seg = e.segments if lens.is_identity else lens.undistort(e.segments)
        out.append((seg, e))
    (sL, eL), (sR, eR) = out
    good = eL.ok & eR.ok
    floor = 0.25 * s.pixel_noise_px
    newL = np.where(good[:, None, None], sL, segL)
    newR = np.where(good[:, None, None], sR, segR)
    sl = np.where(good, np.maximum(eL.offset_std, floor), s.pixel_noise_px)
    sr = np.where(good, np.maximum(eR.offset_std, floor), s.pixel_noise_px)
    return newL, newR, sl, sr, good
