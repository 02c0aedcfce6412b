"""Stereo line tracking: two images in, sub-pixel 3D lines (Plücker, rig frame) out.

:class:`StereoLineTracker` keeps, per tracked line, its last segment in each image (ideal,
undistorted pixels), its polarity and a lost flag. Each :meth:`~StereoLineTracker.update`:

1. predicts each line's segment in both images: the projections of ``predicted_lines``
   (3D segments in the rig frame, e.g. the model moved by the controller's predicted pose)
   or, without them, the last measured segments;
2. measures all lines of both images in one batch (:func:`stereovs.vision.track.track_lines`,
   edge points undistorted before the fit when the calibration has lens distortion);
3. tries to recover every line lost in an image (except lines hidden by the given occluders)
   by re-detection (LSD) in a window around its prediction, association
   (:func:`stereovs.vision.associate.match_segments`) and a new measurement;
4. reconstructs the 3D lines (:meth:`StereoRig.reconstruct`) and their 3D end points (the
   left segment's end rays meet the 3D line).

Lost lines (in either image) and lines too close to the epipolar plane
(``conditioning < min_conditioning``) are flagged ``lost`` with NaN outputs: never a stale
value. A line lost then recovered has ``recovered = True`` for that frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import associate, detect as det
from stereovs.vision.calibration import LensModel, StereoCalibration
from stereovs.vision.stereo_match import StereoMatchSettings, detect_stereo_lines
from stereovs.vision.track import REASONS, LineMeasurement, TrackConfig, track_lines

__all__ = ["StereoLines", "StereoLineTracker"]


@dataclass(frozen=True)
class StereoLines:
    """Result of one frame for ``M`` tracked lines (rig frame, metres; pixels are ideal/undistorted).

    ``ids (M,)``; ``left_segments``, ``right_segments`` ``(M, 2, 2)``; ``l_left``, ``l_right``
    ``(M, 3)``; ``v``, ``w`` ``(M, 3)`` Plücker lines; ``conditioning (M,)`` (sine of the angle
    between the interpretation planes); ``endpoints (M, 2, 3)``; ``lost (M,)``;
    ``reason (M,)`` strings (``ok``, a tracker reason prefixed by the image, or
    ``ill_conditioned``); ``recovered (M,)``; ``quality_left``/``quality_right`` the
    per-image :class:`LineMeasurement` (inliers, ratio, contrast, rms).
    """

    ids: np.ndarray
    left_segments: np.ndarray
    right_segments: np.ndarray
    l_left: np.ndarray
    l_right: np.ndarray
    v: np.ndarray
    w: np.ndarray
    conditioning: np.ndarray
    endpoints: np.ndarray
    lost: np.ndarray
    reason: list
    recovered: np.ndarray
    quality_left: LineMeasurement = field(repr=False)
    quality_right: LineMeasurement = field(repr=False)

    def __len__(self) -> int:
        return len(self.ids)


class StereoLineTracker:
    """Track straight lines in a calibrated stereo pair (see the module doc).

    ``calibration``: a :class:`StereoCalibration` (lens distortion used) or a
    :class:`StereoRig` (no distortion). ``config``: :class:`TrackConfig`. ``detector``: one of
    :data:`stereovs.vision.detect.DETECTORS` for recovery and model-based start-up (default
    ``"lsd"``) and, when given, for the matcher (default: its own); ``min_length`` px
    (recovery and model-based start-up: 40 px when not given; the matcher: its image-size default);
    ``max_lines``: keep the longest stereo pairs at start-up; ``recover``: re-detect lost
    lines; ``recover_margin`` px: detection window around the prediction; ``recover_distance``
    px (default twice the search radius): largest distance between a re-detected segment
    and the prediction (a closer gate avoids locking onto a parallel edge, e.g. an
    occluder's); ``min_conditioning``; ``match_settings``: the
    :class:`~stereovs.vision.stereo_match.StereoMatchSettings` of start-up without a model.
    """

    def __init__(
        self,
        calibration: StereoCalibration | StereoRig,
        config: TrackConfig | None = None,
        *,
        detector: str | None = None,
        min_length: float | None = None,
        max_lines: int | None = None,
        recover: bool = True,
        recover_margin: float = 25.0,
        recover_distance: float | None = None,
        min_conditioning: float = 0.02,
        match_settings: StereoMatchSettings | None = None,
    ):
        if isinstance(calibration, StereoRig):
            rig = calibration
            lenses = (LensModel(rig.left.K, np.zeros(5)), LensModel(rig.right.K, np.zeros(5)))
        elif isinstance(calibration, StereoCalibration):
            rig = calibration.rig
            lenses = calibration.lenses
        else:
            raise GeometryError(f"StereoLineTracker: calibration must be a StereoCalibration or StereoRig, got {type(calibration).__name__}")
        self._detector_given = detector is not None
        detector = "lsd" if detector is None else detector
        if detector not in det.DETECTORS:
            raise GeometryError(f"StereoLineTracker: detector must be one of {det.DETECTORS}, got {detector!r}")
        self.rig = rig
        self.lenses = lenses
        self.config = config or TrackConfig()
        self.detector = detector
        self.min_length = 40.0 if min_length is None else float(min_length)
        self._min_length_given = min_length is not None
        self._calibration = calibration
        self.match_settings = match_settings
        self.max_lines = max_lines
        self.recover = bool(recover)
        self.recover_margin = float(recover_margin)
        self.recover_distance = float(2.0 * self.config.search_radius if recover_distance is None else recover_distance)
        self.min_conditioning = float(min_conditioning)
        self._distorted = not all(l.is_identity for l in lenses)
        self._undistort = [None if l.is_identity else l.undistort for l in lenses]
        self._rays = (None, None)  # (left camera, its ray matrix), for the 3D end points
        self._reset(np.zeros((0, 2, 2)), np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0))

    # --- state -------------------------------------------------------------------------
    def _reset(self, segL, segR, polL, polR):
        self.segments = [np.asarray(segL, float).reshape(-1, 2, 2), np.asarray(segR, float).reshape(-1, 2, 2)]
        self.polarity = [np.asarray(polL, float), np.asarray(polR, float)]
        self.ids = np.arange(len(self.segments[0]))
        self.lost = np.zeros(len(self.ids), bool)

    @property
    def n_lines(self) -> int:
        return len(self.ids)

    def _gray_pair(self, img_left, img_right):
        gl, gr = det.to_gray(img_left), det.to_gray(img_right)
        if gl.shape != gr.shape:
            raise GeometryError(f"left and right images differ in size: {gl.shape[1]}×{gl.shape[0]} vs {gr.shape[1]}×{gr.shape[0]}")
        W, H = self.rig.left.width, self.rig.left.height
        if gl.shape != (H, W):
            raise GeometryError(f"images are {gl.shape[1]}×{gl.shape[0]} but the calibration is for {W}×{H}")
        return gl, gr

    def _project(self, segments3d) -> list[np.ndarray]:
        S = np.asarray(segments3d, float)
        if S.ndim != 3 or S.shape[1:] != (2, 3):
            raise GeometryError(f"predicted/model lines must be 3D segments (M, 2, 3) in the rig frame, got {S.shape}")
        out = []
        for cam in self.rig.cameras:
            px, z = cam.project_points(S)
            if np.any(z <= 0):
                raise GeometryError(f"a predicted 3D segment end point is behind the {cam.name} camera")
            out.append(px)
        return out

    def _raw(self, k, seg):
        return self.lenses[k].distort(seg) if self._distorted else seg

    # --- start-up ----------------------------------------------------------------------
    def initialise(self, img_left, img_right, model_segments=None, *, max_distance: float = 30.0,
                   model_image_segments=None, polarity=None, occluders=None) -> StereoLines:
        """Start (or restart) tracking from full-image detection.

        Without a model: the stereo pairs of
        :func:`stereovs.vision.stereo_match.detect_stereo_lines` (LSD + LBD matching with
        ``match_settings``, default :meth:`StereoMatchSettings.for_image` with this tracker's
        ``max_lines`` and, when given, ``detector`` and ``min_length``) each become a tracked
        line, oriented with the brighter side positive. With ``model_segments (M, 2, 3)`` (the model at its predicted pose, rig
        frame) or ``model_image_segments = (left (M, 2, 2), right (M, 2, 2))`` (its predicted
        segments in each image, ideal pixels, e.g. the two silhouettes of a rod, which are not
        the images of one 3D segment): each predicted edge is associated with a detection
        within ``max_distance`` px in each image, and keeps the model's orientation and index;
        model lines without a detection start lost. ``polarity = (left (M,), right (M,))``:
        the known polarity of each model edge relative to its orientation (+1 brighter on the
        positive side, −1 darker, 0 estimated from the first frame; default 0).
        ``occluders``: as in :meth:`update`, for the first measurement.
        """
        gl, gr = self._gray_pair(img_left, img_right)
        if model_segments is None and model_image_segments is None:
            # the real-image stereo matcher: the same code path as ``stereovs detect`` and ``teach``
            found = detect_stereo_lines(self._calibration, gl, gr, self._match_settings())
            self._reset(found.seg_left, found.seg_right, found.polarity_left, found.polarity_right)
        else:
            dets = [det.detect(g, self.detector, min_length=self.min_length, refine=False) for g in (gl, gr)]
            pred = self._project(model_segments) if model_image_segments is None else self._image_segments(model_image_segments)
            M = len(pred[0])
            pol = [np.zeros(M), np.zeros(M)] if polarity is None else [np.broadcast_to(np.asarray(p, float), (M,)).copy() for p in polarity]
            if len(pol) != 2 or any(np.any(~np.isin(p, (-1.0, 0.0, 1.0))) for p in pol):
                raise GeometryError("initialise: polarity must be (left (M,), right (M,)) with values in {+1, 0, −1}")
            segs = [np.full((M, 2, 2), np.nan), np.full((M, 2, 2), np.nan)]
            for k in range(2):
                dk = self.lenses[k].undistort(dets[k].endpoints)
                p2d, _, _ = associate.match_segments(pred[k], dk, max_angle_deg=10.0, max_distance=max_distance, min_overlap=0.2)
                for i in np.flatnonzero(p2d >= 0):
                    e = dk[p2d[i]]
                    u = pred[k][i, 1] - pred[k][i, 0]
                    segs[k][i] = e if np.dot(e[1] - e[0], u) >= 0 else e[::-1]
            self._reset(segs[0], segs[1], pol[0], pol[1])
            self.lost = ~(np.all(np.isfinite(segs[0].reshape(M, 4)), -1) & np.all(np.isfinite(segs[1].reshape(M, 4)), -1))
            for k in range(2):
                self.segments[k] = np.where(np.isfinite(segs[k]), segs[k], pred[k])
        return self.update(gl, gr, occluders=occluders)

    def _match_settings(self) -> StereoMatchSettings:
        if self.match_settings is not None:
            return self.match_settings
        over = dict(max_lines=self.max_lines)
        if self._detector_given:
            over["detector"] = self.detector
        if self._min_length_given:
            over["min_length_px"] = self.min_length
        return StereoMatchSettings.for_image(self.rig.left.width, self.rig.left.height, **over)

    def _image_segments(self, pair) -> list[np.ndarray]:
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            raise GeometryError("image segments must be a pair (left (M, 2, 2), right (M, 2, 2)) in ideal pixels")
        out = [np.asarray(p, float) for p in pair]
        if any(p.ndim != 3 or p.shape[1:] != (2, 2) for p in out) or out[0].shape != out[1].shape:
            raise GeometryError(f"image segments must be two arrays (M, 2, 2) of equal M, got {[p.shape for p in out]}")
        return [p.copy() for p in out]

    # --- tracking ----------------------------------------------------------------------
    def update(self, img_left, img_right, predicted_lines=None, *, predicted_segments=None, occluders=None) -> StereoLines:
        """Track every line in a new stereo pair.

        Prediction: ``predicted_lines (M, 2, 3)`` 3D segments (rig frame), or
        ``predicted_segments = (left (M, 2, 2), right (M, 2, 2))`` segments in each image (ideal
        pixels), or neither: the last measured segments. ``occluders = (left, right)``: per
        image a sequence of ``M`` items, None or convex polygons ``(Q, V, 2)`` (ideal pixels)
        that hide that line (e.g. the predicted outlines of the object's other parts):
        samples near them are skipped (:func:`stereovs.vision.track.track_lines`).
        """
        gl, gr = self._gray_pair(img_left, img_right)
        M = self.n_lines
        if predicted_lines is not None and predicted_segments is not None:
            raise GeometryError("update: give predicted_lines or predicted_segments, not both")
        if predicted_lines is not None or predicted_segments is not None:
            pred = self._project(predicted_lines) if predicted_segments is None else self._image_segments(predicted_segments)
            if len(pred[0]) != M:
                raise GeometryError(f"update: {len(pred[0])} predicted lines for {M} tracked lines")
        else:
            pred = [s.copy() for s in self.segments]
        raw = np.concatenate([self._raw(0, pred[0]), self._raw(1, pred[1])])
        pol = np.concatenate(self.polarity)
        idx = np.repeat([0, 1], M)
        occ = None
        if occluders is not None:
            if len(occluders) != 2 or any(len(o) != M for o in occluders):
                raise GeometryError(f"update: occluders must be (left, right), each with {M} entries")
            occ = [None if o is None else self._raw(k, np.asarray(o, float)) for k in range(2) for o in occluders[k]]
        m = track_lines([gl, gr], raw, pol, idx, self.config, undistort=self._undistort if self._distorted else None,
                        fit_segments=np.concatenate(pred), occluders=occ)
        q = [m.select(slice(0, M)), m.select(slice(M, 2 * M))]
        recovered = np.zeros(M, bool)
        if self.recover:
            for k, g in enumerate((gl, gr)):
                # a line hidden by an occluder is not searched for: re-detection would find the occluder
                for i in np.flatnonzero(q[k].lost & (q[k].reason_code != REASONS.index("occluded"))):
                    r = self._recover(g, k, pred[k][i], self.polarity[k][i], None if occ is None else occ[k * M + i])
                    if r is not None:
                        q[k] = _replace_row(q[k], i, r)
                        recovered[i] = True
        for k in range(2):
            ok = ~q[k].lost
            self.segments[k] = np.where(ok[:, None, None], q[k].segments, self.segments[k])
            self.polarity[k] = np.where(ok & (self.polarity[k] == 0), q[k].polarity, self.polarity[k])
        return self._result(q, recovered)

    def _recover(self, gray, k, pred_seg, polarity, occluder=None):
        """Re-detect one lost line in a window around its prediction (ideal pixels)."""
        if not np.all(np.isfinite(pred_seg)):
            return None
        rs = self._raw(k, pred_seg)
        H, W = gray.shape
        mg = self.recover_margin
        x0, y0 = np.floor(rs.min(0) - mg).astype(int)
        x1, y1 = np.ceil(rs.max(0) + mg).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W - 1), min(y1, H - 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        d = det.detect(gray, "lsd" if self.detector == "canny_ransac" else self.detector,
                       min_length=min(self.min_length, 0.5 * np.linalg.norm(rs[1] - rs[0])),
                       refine=False, roi=(x0, y0, x1 - x0 + 1, y1 - y0 + 1))
        if len(d) == 0:
            return None
        dk = self.lenses[k].undistort(d.endpoints)
        p2d, _, _ = associate.match_segments(pred_seg[None], dk, max_angle_deg=10.0, max_distance=self.recover_distance,
                                             min_overlap=0.2)
        if p2d[0] < 0:
            return None
        e = dk[p2d[0]]
        u = pred_seg[1] - pred_seg[0]
        e = e if np.dot(e[1] - e[0], u) >= 0 else e[::-1]
        # measure along the detected segment, extended to the predicted extent
        m = track_lines(gray, self._raw(k, e)[None], [polarity], config=self.config,
                        undistort=[self._undistort[k]] if self._distorted else None, fit_segments=e[None],
                        occluders=None if occluder is None else [occluder])
        if m.lost[0]:
            return None
        return m

    def _result(self, q, recovered) -> StereoLines:
        rig = self.rig
        ll, lr = q[0].lines, q[1].lines
        rec = rig.reconstruct(ll, lr, self.min_conditioning)
        lost = q[0].lost | q[1].lost | ~rec.valid
        reason = []
        for i in range(self.n_lines):
            if q[0].lost[i]:
                reason.append("left:" + REASONS[q[0].reason_code[i]])
            elif q[1].lost[i]:
                reason.append("right:" + REASONS[q[1].reason_code[i]])
            elif not rec.valid[i]:
                reason.append("ill_conditioned")
            else:
                reason.append("ok")
        if self._rays[0] is not rig.left:
            self._rays = (rig.left, associate.ray_matrix(rig.left))
        X = associate._endpoints_3d(self._rays[1], rig.left.center, rec.v, rec.w, q[0].segments)
        nan3 = lost[:, None]
        self.lost = lost
        return StereoLines(
            ids=self.ids.copy(), left_segments=q[0].segments, right_segments=q[1].segments,
            l_left=ll, l_right=lr, v=np.where(nan3, np.nan, rec.v), w=np.where(nan3, np.nan, rec.w),
            conditioning=rec.conditioning, endpoints=np.where(lost[:, None, None], np.nan, X),
            lost=lost, reason=reason, recovered=recovered & ~lost, quality_left=q[0], quality_right=q[1],
        )


def _replace_row(q: LineMeasurement, i: int, r: LineMeasurement) -> LineMeasurement:
    vals = {}
    for k in q.__dataclass_fields__:
        a = getattr(q, k).copy()
        b = getattr(r, k)
        if k in ("points", "inliers"):
            n = min(a.shape[1], b.shape[1])
            a[i] = np.nan if a.dtype.kind == "f" else False
            a[i, :n] = b[0, :n]
        else:
            a[i] = b[0]
        vals[k] = a
    return LineMeasurement(**vals)

