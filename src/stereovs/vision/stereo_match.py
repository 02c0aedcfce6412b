"""Stereo line matching on real images: line segments, LBD descriptors, epipolar gates, 3D lines.

:func:`detect_stereo_lines` is the one code path of ``stereovs detect``, of ``teach``, of the
tracker's start-up (:meth:`stereovs.vision.pipeline.StereoLineTracker.initialise`) and of the
stream engines' re-detection. Steps, all batched over segments or candidate pairs:

0. **Lens distortion.** With distortion, both images are first undistorted into the ideal
   pinhole images of the same ``K`` (:func:`ideal_image`); every stage below works on ideal
   pixels.
1. **Segments.** FastLineDetector by default (``detector``; any of
   :data:`stereovs.vision.detect.DETECTORS`, :func:`stereovs.vision.detect.detect`) in both
   images, oriented with the brighter side on the positive side of
   ``l ∝ p0 × p1`` (polarity +1); the pieces of one edge are merged
   (:func:`merge_collinear`); segments shorter than ``min_length_px`` (1.6 % of the image
   diagonal by default) are dropped. ``detection_scales``: images with a diagonal above
   :data:`MULTISCALE_DIAGONAL_PX` are also searched at half size (block means), the segments
   mapped back to full-size pixels and merged with the others.
2. **Geometric candidates** (left ``i``, right ``j``): oriented angle ≤ ``max_angle_deg``
   (orientation carries the polarity: a dark-to-bright edge never matches a bright-to-dark
   one), epipolar overlap ≥ ``min_overlap`` (overlap of the segments' epipolar-plane angle
   intervals, :func:`epipolar_coordinate`, valid for any rig), and the **disparity
   consistency** along the common part: both of its ends reconstruct in front of both
   cameras within ``depth_range_m``.
3. **Descriptors.** LBD binary descriptors (``cv2.line_descriptor.BinaryDescriptor``, OpenCV
   contrib; 256 bits) of the segments that have a candidate, computed on the images from
   ``KeyLine`` objects built from the segments; Hamming distance ≤ ``max_hamming``
   (:func:`hamming_pairs`, a byte popcount table).
4. **Assignment.** Left–right check and one-to-one assignment: a pair is kept when each
   segment is the other's best candidate (smallest Hamming distance, ties broken by the
   geometric cost) — the "mutual best" rule of line-based SLAM front ends; optionally a
   ratio test (``max_ratio``).
5. **Sub-pixel refinement.** ``refine=True``: both segments are re-measured by the batched
   gradient edge fit :func:`stereovs.vision.edge_refine.refine_segments`. ``align=True``
   (default): the right segment is aligned on the left one by a photometric Gauss–Newton
   fit with the image gradient (:func:`stereovs.vision.edge_refine.align_pairs`: a disparity
   linear along the segment, gain and offset), on the sides of the line that agree in the
   two views; its start is searched on ``±align_search_px`` of shift and it iterates to
   convergence. A pair whose alignment runs away (the views look alike at no nearby
   disparity) is rejected (``counts["alignment_failed"]``).
6. **Checks and reconstruction.** The left segment is clipped to the epipolar band of the
   right one (its common part); a pair whose two sides do not both look alike in the two
   images (:func:`side_consistency` > ``max_side_disagreement``: an occlusion, a reflection,
   the silhouette of a curved surface) is rejected; the 3D line is the intersection of the
   two interpretation planes (:meth:`StereoRig.reconstruct`, thesis eq. 2.3–2.4), its end
   points the common part's end rays. **Conditioning gate derived from the pixel noise**: a
   line is kept when its predicted relative depth standard deviation with σ =
   ``pixel_noise_px`` on both image lines is ≤ ``max_rel_depth_std`` — a line near the
   baseline direction amplifies the noise by 1/sin(angle to the epipolar lines) (≈ 1100 at
   0.05°) and is rejected.

Depth standard deviation per line (``depth_std_m``): first-order propagation of each image
line's offset noise through the reconstruction (:func:`depth_std`, a finite difference of the
end-point depths; the two images in quadrature; the larger end point). For an aligned pair the
noise is the alignment's own offset uncertainty with a :data:`MIN_SIGMA_PX` model floor (the
left line's own error moves the 3D line along the left rays, not in depth); otherwise
``pixel_noise_px`` on both lines. Covariance of the two 3D end points (``endpoints_cov``, 6×6,
m²): :func:`endpoints_covariance`, the same noise but independent at each end of each image line
(the alignment's uncertainty is per end), by central differences of the reconstruction; checked
against Monte Carlo sampling in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import cv2
import numpy as np

from stereovs.errors import ConfigError, GeometryError
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import associate, detect as det, edge_refine, fit
from stereovs.vision.calibration import LensModel, StereoCalibration
from stereovs.vision.lbd import hamming_pairs, lbd_descriptors
from stereovs.vision.stereo_checks import (clip_to_epipolar, depth_std, endpoints_covariance, epipolar_coordinate,
                                           merge_collinear, mutual_best, right_correspondents, second_best,
                                           side_consistency)

__all__ = ["StereoMatchSettings", "StereoLineSet", "detect_stereo_lines", "rig_and_lenses", "ideal_image",
           # re-exported building blocks (modules lbd and stereo_checks)
           "lbd_descriptors", "hamming_pairs", "depth_std", "epipolar_coordinate", "clip_to_epipolar",
           "side_consistency", "mutual_best", "second_best", "merge_collinear"]

#: Model-error floor (px) added in quadrature to the alignment's own offset uncertainty for
#: ``depth_std_m``: radiometric and geometric differences between the views that the noise-only
#: covariance misses. Chosen on the Motorcycle pair (the real pair with a sub-pixel ground truth)
#: so that about 2/3 of its lines are within one predicted standard deviation of the true depth
#: (``depth_std`` of ``benchmarks/bench_stereo_match.py``; re-chosen, 0.08 → 0.06, when the
#: alignment was made to converge: at 0.08 it had become 81 %).
MIN_SIGMA_PX = 0.06

#: The residual gate (``max_align_rms_ratio``) needs this many aligned pairs that pass every
#: other check: the median residual of fewer lines (a taught object's three edges) is not the
#: image's typical residual, and one line of another contrast or texture would be cut.
RESIDUAL_GATE_MIN_PAIRS = 20

#: Images with a larger diagonal (px) are also searched for segments at half size by default
#: (``detection_scales = (1.0, 0.5)``, :meth:`StereoMatchSettings.for_image`): at full size the
#: pieces of one edge come out shorter than the minimum length (on the 1282×1110 Aloe pair 57
#: lines with the image alone, 176 with the half-size pass; ``benchmarks/bench_stereo_match.py``).
MULTISCALE_DIAGONAL_PX = 1000.0

#: Shift range (px, at full detection scale) searched for the start of the photometric alignment
#: (``align_search_px``; divided by the smallest detection scale in :meth:`StereoMatchSettings.for_image`).
ALIGN_SEARCH_PX = 2.0

#: Default minimum segment length as a fraction of the image diagonal (``detect.MIN_LENGTH_FRACTION``).
MIN_LENGTH_FRACTION = det.MIN_LENGTH_FRACTION


@dataclass(frozen=True)
class StereoMatchSettings:
    """Every knob of :func:`detect_stereo_lines` (pixels unless stated).

    ``min_length_px``: shortest segment kept (default :data:`MIN_LENGTH_FRACTION` of the image
    diagonal, at least 10 px); ``detector``: one of :data:`stereovs.vision.detect.DETECTORS`;
    ``merge``: join the pieces of one edge; ``lsd_scale``: LSD's internal resampling;
    ``min_overlap``: epipolar overlap (fraction of the shorter extent); ``max_angle_deg``:
    oriented angle between the two segments; ``max_hamming``: LBD distance (bits of 256);
    ``max_ratio``: ratio test (best / second-best Hamming distance, 1 = off);
    ``max_side_disagreement``: side consistency gate (grey-level difference over the edge
    contrast, ``inf`` = off); ``align``, ``align_half_width_px``, ``align_samples``,
    ``align_iterations`` (at most; it stops when converged), ``align_search_px`` (its start
    searched on ``±align_search_px`` of shift; a pair whose alignment runs away, beyond 1.5 px
    more, is rejected): the photometric alignment of the right segment; ``depth_range_m``:
    accepted depths (m) in both cameras; ``pixel_noise_px``: nominal standard deviation of an
    image line's offset (0.3 px: about twice the aligned lines' disparity error on the
    Motorcycle pair, ``conditioning_sweep`` of ``benchmarks/bench_stereo_match.py``);
    ``max_rel_depth_std``: conditioning gate (relative depth standard deviation predicted from
    the pixel noise); ``refine``: gradient-centroid edge fit of both
    segments; ``search_radius_px``, ``min_contrast``: its edge search and step threshold;
    ``max_lines``: keep the longest pairs (None: all); ``max_align_rms_ratio``: residual gate
    — an aligned pair whose photometric RMS residual exceeds this multiple of the median
    residual of the pair's accepted lines is rejected (``inf`` = off; applied from
    :data:`RESIDUAL_GATE_MIN_PAIRS` accepted aligned pairs on); ``detection_scales``: the image
    scales at which segments are detected (``(1.0,)``: the image itself; ``(1.0, 0.5)`` adds
    the segments found at half size, mapped back and merged with the others — multi-scale
    detection for large images, where pieces of one edge are too short at full size).
    """

    min_length_px: float = 14.0
    detector: str = "fld"
    merge: bool = True
    lsd_scale: float = 1.0
    min_overlap: float = 0.5
    max_angle_deg: float = 10.0
    max_hamming: float = 50.0
    max_ratio: float = 1.0
    max_side_disagreement: float = 0.4
    align: bool = True
    align_half_width_px: float = 2.0
    align_samples: int = 16
    align_iterations: int = 10
    align_search_px: float = 2.0
    depth_range_m: tuple[float, float] = (0.05, 100.0)
    pixel_noise_px: float = 0.3
    max_rel_depth_std: float = 0.05
    refine: bool = False
    search_radius_px: float = 2.0
    min_contrast: float = 6.0
    max_lines: int | None = None
    max_align_rms_ratio: float = 1.5
    detection_scales: tuple[float, ...] = (1.0,)

    def __post_init__(self):
        sc = self.detection_scales
        if isinstance(sc, (int, float)) and not isinstance(sc, bool):
            sc = (sc,)
        try:
            sc = tuple(float(k) for k in sc)
        except (TypeError, ValueError):
            raise ConfigError(f"StereoMatchSettings: detection_scales must be numbers in [0.05, 1], got {self.detection_scales!r}") from None
        if not sc or not all(np.isfinite(k) and 0.05 <= k <= 1 for k in sc) or len(set(sc)) != len(sc):
            raise ConfigError(f"StereoMatchSettings: detection_scales must be distinct numbers in [0.05, 1], got {self.detection_scales!r}")
        object.__setattr__(self, "detection_scales", sc)
        pos = ("min_length_px", "lsd_scale", "max_angle_deg", "pixel_noise_px", "max_rel_depth_std", "search_radius_px")
        for k in pos:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ConfigError(f"StereoMatchSettings: {k} must be a finite number > 0, got {v!r}")
        for k in ("min_overlap", "max_hamming", "min_contrast"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"StereoMatchSettings: {k} must be a finite number ≥ 0, got {v!r}")
        if not (0 < self.max_ratio <= 1):
            raise ConfigError(f"StereoMatchSettings: max_ratio must be in (0, 1], got {self.max_ratio!r}")
        if isinstance(self.max_align_rms_ratio, bool) or not (isinstance(self.max_align_rms_ratio, (int, float))
                                                               and self.max_align_rms_ratio >= 1):
            raise ConfigError(f"StereoMatchSettings: max_align_rms_ratio must be a number ≥ 1 (inf: off), got {self.max_align_rms_ratio!r}")
        if not (self.max_side_disagreement >= 0):
            raise ConfigError(f"StereoMatchSettings: max_side_disagreement must be ≥ 0 (inf: off), got {self.max_side_disagreement!r}")
        if isinstance(self.align_search_px, bool) or not (isinstance(self.align_search_px, (int, float))
                                                           and np.isfinite(self.align_search_px) and self.align_search_px >= 0):
            raise ConfigError(f"StereoMatchSettings: align_search_px must be a finite number ≥ 0, got {self.align_search_px!r}")
        if not (np.isfinite(self.align_half_width_px) and self.align_half_width_px >= 1):
            raise ConfigError(f"StereoMatchSettings: align_half_width_px must be ≥ 1, got {self.align_half_width_px!r}")
        for k in ("align_samples", "align_iterations"):
            v = getattr(self, k)
            if not (isinstance(v, (int, np.integer)) and v >= (2 if k == "align_samples" else 1)):
                raise ConfigError(f"StereoMatchSettings: {k} must be an integer ≥ {2 if k == 'align_samples' else 1}, got {v!r}")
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
        """Defaults for a ``width × height`` image: ``min_length_px`` = 1.6 % of the diagonal (≥ 10 px),
        ``detection_scales`` = ``(1.0, 0.5)`` above a diagonal of :data:`MULTISCALE_DIAGONAL_PX`,
        ``align_search_px`` = 2 px divided by the smallest detection scale (a segment found at
        half size is placed to about a half-size pixel)."""
        if not (int(width) > 0 and int(height) > 0):
            raise ConfigError(f"StereoMatchSettings.for_image: image size must be positive, got {width}×{height}")
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise ConfigError(f"StereoMatchSettings.for_image: unknown setting(s) {sorted(unknown)}")
        base = dict(min_length_px=det.default_min_length(int(width), int(height)))
        if np.hypot(int(width), int(height)) > MULTISCALE_DIAGONAL_PX:
            base["detection_scales"] = (1.0, 0.5)
        base.update({k: v for k, v in overrides.items() if v is not None})
        if "align_search_px" not in overrides or overrides["align_search_px"] is None:
            scales = base.get("detection_scales", (1.0,))
            scales = (scales,) if isinstance(scales, (int, float)) else scales
            try:
                base["align_search_px"] = ALIGN_SEARCH_PX / min(float(k) for k in scales)
            except (TypeError, ValueError):
                pass  # the constructor reports the bad detection_scales
        return cls(**base)


@dataclass(frozen=True)
class StereoLineSet:
    """``n`` matched stereo lines (all arrays of length ``n``; rig frame, metres; ideal pixels).

    ``seg_left``, ``seg_right`` ``(n, 2, 2)``: segment end points (undistorted, OpenCV pixel
    centres; the left one clipped to the epipolar band of the right one); ``l_left``,
    ``l_right`` ``(n, 3)`` oriented image lines (``a²+b²=1``, brighter side positive);
    ``v``, ``w`` ``(n, 3)`` Plücker lines; ``endpoints (n, 2, 3)`` 3D segment end points;
    ``conditioning (n,)`` (sine of the angle between the interpretation planes);
    ``depth_std_m (n,)``; ``endpoints_cov (n, 6, 6)`` (m²) the first-order covariance of the two
    end points (:func:`endpoints_covariance`: independent offset noise at each end of each image
    line, the same σ as ``depth_std_m`` but per end); ``polarity_left``, ``polarity_right`` ``(n,)`` (+1: brighter on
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
    endpoints_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 6)))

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
            n_geo, n_out = c.get("geometric_pairs", 0), c.get("out_of_depth", 0)
            if n_geo and n_out == n_geo and 2 * c.get("out_of_depth_ill_conditioned", 0) > n_out:
                return (f"all {n_geo} left/right pair(s) of similar segments are rejected by their reconstruction "
                        f"conditioning (lines near the baseline direction: ±{c.get('pixel_noise_px', 0):g} px gives a "
                        f"relative depth error > {c.get('max_rel_depth_std', 0):.0%})")
            if n_geo and n_out == n_geo:
                return (f"no pair of the {n_geo} similar left/right segment pair(s) reconstructs in front of both "
                        "cameras within the depth range (images swapped? wrong calibration?)")
            return ("no left/right segment pair passed the epipolar overlap, angle and descriptor gates "
                    "(images swapped? wrong calibration?)")
        parts = []
        if c.get("ill_conditioned"):
            parts.append(f"{c['ill_conditioned']} by their reconstruction conditioning (predicted relative depth error "
                         f"> {c.get('max_rel_depth_std', 0):.0%}: lines near the baseline direction)")
        if c.get("alignment_failed"):
            parts.append(f"{c['alignment_failed']} because their photometric alignment ran away (the two views "
                         "do not look alike near the matched disparity)")
        if c.get("inconsistent_sides"):
            parts.append(f"{c['inconsistent_sides']} because a side of the line differs between the views "
                         "(occlusion, reflection)")
        return f"all {c.get('matched')} matched pair(s) rejected: " + "; ".join(parts or ["by the final checks"])


def rig_and_lenses(calibration) -> tuple[StereoRig, tuple[LensModel, LensModel]]:
    """``(rig, (left lens, right lens))`` of a :class:`StereoCalibration` or a bare :class:`StereoRig`."""
    if isinstance(calibration, StereoCalibration):
        return calibration.rig, calibration.lenses
    if isinstance(calibration, StereoRig):
        z = np.zeros(5)
        return calibration, (LensModel(calibration.left.K, z), LensModel(calibration.right.K, z))
    raise GeometryError(f"calibration must be a StereoCalibration or a StereoRig, got {type(calibration).__name__}")


# --------------------------------------------------------------------------------------------
# the matcher
# --------------------------------------------------------------------------------------------
def ideal_image(gray, lens: LensModel) -> np.ndarray:
    """``gray`` undistorted into the ideal pinhole image of the same ``K`` (bilinear; itself when no distortion)."""
    if lens.is_identity:
        return gray
    H, W = gray.shape
    K = np.asarray(lens.K, float)
    if lens.model == "equidistant":
        mx, my = cv2.fisheye.initUndistortRectifyMap(K, lens.dist[:4].reshape(4, 1), np.eye(3), K, (W, H), cv2.CV_32FC1)
    else:
        mx, my = cv2.initUndistortRectifyMap(K, lens.dist, None, K, (W, H), cv2.CV_32FC1)
    return cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _segments(gray, lens: LensModel, s: StereoMatchSettings):
    H, W = gray.shape[:2]
    parts = []
    for k in s.detection_scales:
        small = gray
        if k != 1.0:  # block means; pixel centre i of the small image is at (i + ½)·W/w − ½ here
            w, h = max(1, round(W * k)), max(1, round(H * k))
            small = cv2.resize(gray, (w, h), interpolation=cv2.INTER_AREA)
        d = det.detect(small, s.detector, min_length=min(s.min_length_px, 10.0) * k, refine=False, lsd_scale=s.lsd_scale)
        e = d.endpoints.reshape(-1, 2, 2)
        if k != 1.0:
            e = (e + 0.5) * np.array([W / small.shape[1], H / small.shape[0]]) - 0.5
        parts.append(e)
    raw = np.concatenate(parts)
    if s.merge:
        raw = merge_collinear(raw)
    raw = raw[np.linalg.norm(raw[:, 1] - raw[:, 0], axis=-1) >= s.min_length_px]
    ideal = lens.undistort(raw) if not lens.is_identity else raw
    return raw, ideal


def _candidates(rig, F, SL, SR, s: StereoMatchSettings, counts: dict):
    """Geometric candidate pairs ``(i, j, geometric cost)``: oriented angle, epipolar overlap, depth.

    ``counts`` gets ``geometric_pairs`` (angle and overlap passed), ``out_of_depth`` (then
    rejected by the depth gate) and ``out_of_depth_ill_conditioned`` (of those, the pairs the
    conditioning gate would reject anyway: lines near the baseline direction)."""
    ul = SL[:, 1] - SL[:, 0]
    ur = SR[:, 1] - SR[:, 0]
    ul = ul / np.linalg.norm(ul, axis=-1, keepdims=True)
    ur = ur / np.linalg.norm(ur, axis=-1, keepdims=True)
    # φ intervals grown by the pixel noise (in angle): a segment along the epipolar lines has an
    # interval of about zero width; it is then matched and rejected by its conditioning
    pad = s.pixel_noise_px / float(np.sqrt(rig.left.K[0, 0] * rig.left.K[1, 1]))
    pl = np.sort(epipolar_coordinate(rig, rig.left, SL), -1) + [-pad, pad]
    pr = np.sort(epipolar_coordinate(rig, rig.right, SR), -1) + [-pad, pad]
    inter = np.minimum(pl[:, None, 1], pr[None, :, 1]) - np.maximum(pl[:, None, 0], pr[None, :, 0])
    shorter = np.minimum((pl[:, 1] - pl[:, 0])[:, None], (pr[:, 1] - pr[:, 0])[None, :])
    cos = ul @ ur.T
    # oriented angle gate (it carries the polarity) and epipolar overlap gate
    gate = (cos >= np.cos(np.radians(s.max_angle_deg))) & (inter >= s.min_overlap * shorter) & (inter > 0)
    i, j = np.nonzero(gate)
    counts["geometric_pairs"] = len(i)
    if len(i) == 0:
        return i, j, np.zeros(0)
    ov = inter[i, j] / np.maximum(shorter[i, j], 1e-12)
    # disparity consistency: both ends of the common part in front of both cameras, in range
    ll = fit.line_through(SL[i, 0], SL[i, 1])
    lr = fit.line_through(SR[j, 0], SR[j, 1])
    rec = rig.reconstruct(ll, lr, 0.0)
    common = clip_to_epipolar(F, SL[i], SR[j])
    X = associate.endpoints_3d(rig, rec.v, rec.w, common)
    ok = rec.valid
    for cam in rig.cameras:
        z = cam.to_camera(X)[..., 2]
        ok &= np.all((z >= s.depth_range_m[0]) & (z <= s.depth_range_m[1]), axis=-1)
    bad = ~ok
    counts["out_of_depth"] = int(np.count_nonzero(bad))
    if np.any(bad):
        std, zb = depth_std(rig, ll[bad], lr[bad], common[bad], s.pixel_noise_px, s.pixel_noise_px)
        counts["out_of_depth_ill_conditioned"] = int(np.count_nonzero(~(std <= s.max_rel_depth_std * np.abs(zb))))
    ang = np.degrees(np.arccos(np.clip(cos[i, j], -1, 1)))
    geo = (1.0 - ov) + ang / s.max_angle_deg
    return i[ok], j[ok], geo[ok]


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
    if not all(lens.is_identity for lens in lenses):
        # lens distortion: every stage runs on the ideal (undistorted) images
        gl, gr = ideal_image(gl, lenses[0]), ideal_image(gr, lenses[1])
        lenses = tuple(LensModel(lens.K, np.zeros(5)) for lens in lenses)
    rawL, SL = _segments(gl, lenses[0], s)
    rawR, SR = _segments(gr, lenses[1], s)
    counts = dict(segments_left=len(SL), segments_right=len(SR), min_length_px=s.min_length_px,
                  max_rel_depth_std=s.max_rel_depth_std, pixel_noise_px=s.pixel_noise_px)
    F = rig.fundamental_matrix()
    if len(SL) and len(SR):
        i, j, geo = _candidates(rig, F, SL, SR, s, counts)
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
    sig_r_ends = np.broadcast_to(sig_r[:, None], (n, 2))
    ll = fit.line_through(segL[:, 0], segL[:, 1]).reshape(-1, 3)
    lr = fit.line_through(segR[:, 0], segR[:, 1]).reshape(-1, 3)
    common = clip_to_epipolar(F, segL, segR)
    dis = side_consistency(F, gl, gr, common, ll, lr) if n else np.zeros((0, 2))
    # the side-consistency gate (applied below); with inf it is off
    photo = np.all(dis <= s.max_side_disagreement, axis=-1) if s.max_side_disagreement < np.inf else np.ones(n, bool)
    aligned = np.zeros(n, bool)
    arms = np.full(n, np.nan)
    failed = np.zeros(n, bool)
    if s.align and n:
        side_w = (dis <= np.maximum(s.max_side_disagreement, 0.3)).astype(float)
        side_w = np.where(side_w.sum(-1, keepdims=True) > 0, side_w, 1.0)
        # the pairs the side-consistency gate rejects below are not aligned (nothing of it is used),
        # nor those twice past the conditioning gate (a sub-pixel move cannot bring them back)
        todo = photo.copy()
        pre_std, pre_z = depth_std(rig, ll, lr, common, s.pixel_noise_px, s.pixel_noise_px)
        todo &= ~(pre_std > 2.0 * s.max_rel_depth_std * np.abs(pre_z))
        a = _align_subset(todo, F, gl, gr, common, segR, side_weights=side_w, half_width=s.align_half_width_px,
                          n_samples=s.align_samples, iterations=s.align_iterations, search=s.align_search_px)
        segR = np.where(a.ok[:, None, None], a.segments, segR)
        lr = fit.line_through(segR[:, 0], segR[:, 1]).reshape(-1, 3)
        common = clip_to_epipolar(F, segL, segR)
        # noise of an aligned pair: the alignment's own uncertainty (offset of the right line at
        # its ends) and a floor in quadrature; the left line's own error moves the 3D line along
        # the left rays, not in depth
        sig_a = np.where(np.isfinite(a.shift_std), a.shift_std, -np.inf).max(-1)
        use = a.ok & np.isfinite(sig_a)
        sig_r = np.where(use, np.hypot(sig_a, MIN_SIGMA_PX), sig_r)
        sig_l = np.where(use, MIN_SIGMA_PX, sig_l)
        per_end = np.where(np.isfinite(a.shift_std), a.shift_std, sig_a[:, None])
        sig_r_ends = np.where(use[:, None], np.hypot(per_end, MIN_SIGMA_PX), sig_r_ends)
        counts["aligned"] = int(np.count_nonzero(a.ok))
        aligned, arms = a.ok, a.rms
        failed = todo & ~a.ok
    std, z = depth_std(rig, ll, lr, common, sig_l, sig_r)
    # the right line's points that correspond to the common part's ends (where the per-end σ is measured)
    ends_r = right_correspondents(F, common, lr)
    ends_r = np.where(np.isfinite(ends_r), ends_r, segR)
    cov = endpoints_covariance(rig, ll, lr, common, ends_r, sig_l, sig_r_ends) if n else np.zeros((0, 6, 6))
    gate_std, _ = depth_std(rig, ll, lr, common, s.pixel_noise_px, s.pixel_noise_px)
    rec = rig.reconstruct(ll, lr, 0.0)
    ok = rec.valid & np.isfinite(z) & (gate_std <= s.max_rel_depth_std * np.abs(z))
    counts["ill_conditioned"] = int(np.count_nonzero(~ok))
    # a pair whose photometric alignment ran away (or is singular): the two views do not look
    # alike near the matched disparity — a wrong match, an occlusion, a reflection
    counts["alignment_failed"] = int(np.count_nonzero(ok & failed))
    ok &= ~failed
    if s.max_side_disagreement < np.inf and n:
        counts["inconsistent_sides"] = int(np.count_nonzero(ok & ~photo))
        ok &= photo
    if np.isfinite(s.max_align_rms_ratio) and np.count_nonzero(ok & aligned) >= RESIDUAL_GATE_MIN_PAIRS:
        # residual gate: the two views disagree around this line far more than around the others
        high = aligned & (arms > s.max_align_rms_ratio * np.median(arms[ok & aligned]))
        counts["high_residual"] = int(np.count_nonzero(ok & high))
        ok &= ~high
    X = associate.endpoints_3d(rig, rec.v, rec.w, common)
    order = np.flatnonzero(ok)
    order = order[np.argsort(-np.linalg.norm(common[order, 1] - common[order, 0], axis=-1), kind="stable")]
    if s.max_lines:
        order = order[: s.max_lines]
    out = StereoLineSet(
        seg_left=common, seg_right=segR, l_left=ll, l_right=lr, v=rec.v, w=rec.w, endpoints=X,
        conditioning=rec.conditioning, depth_std_m=std, polarity_left=np.ones(n), polarity_right=np.ones(n),
        descriptors_left=DL[i], hamming=ham, refined=refined, side_disagreement=dis,
        aligned=aligned, align_rms=arms, counts=counts, endpoints_cov=cov,
    )
    return out.select(order)


def _align_subset(todo, F, gl, gr, seg_left, seg_right, side_weights, **kw) -> edge_refine.PairAlignment:
    """:func:`edge_refine.align_pairs` of the pairs ``todo`` only; the others keep their right
    segment (``ok`` False, NaN residual and shift uncertainty)."""
    n = len(seg_left)
    k = np.flatnonzero(todo)
    a = edge_refine.align_pairs(F, gl, gr, seg_left[k], seg_right[k], side_weights=side_weights[k], **kw)
    segs, lines = np.array(seg_right, float), fit.line_through(seg_right[:, 0], seg_right[:, 1]).reshape(-1, 3)
    ok, shift = np.zeros(n, bool), np.zeros((n, 2))
    rms, sstd = np.full(n, np.nan), np.full((n, 2), np.nan)
    segs[k], lines[k], ok[k], shift[k], rms[k], sstd[k] = a.segments, a.lines, a.ok, a.shift, a.rms, a.shift_std
    return edge_refine.PairAlignment(segs, lines, ok, shift, rms, sstd)


def _refine(gl, gr, lenses, rawL, rawR, segL, segR, s: StereoMatchSettings):
    """Sub-pixel re-measurement of both segments of each pair (:func:`edge_refine.refine_segments`).

    A pair keeps its detected segments unless both fits succeed.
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
