"""Image-in-the-loop measurement: rendered stereo images → line tracking → 3D lines (§3.1.5).

``[measurement] mode = "images"`` replaces the ideal image lines of the simulator by what a
camera and the vision pipeline would give: at every iteration each run's object is drawn in
both images of the *true* rig (or taken from an ``image_source``, e.g. a MuJoCo scene), its
lines are tracked with one :class:`~stereovs.vision.pipeline.StereoLineTracker` per run, and
the tracked image lines are reconstructed with the controller's rig *model*. The result is
the same :class:`~stereovs.control.base.Observation` as :func:`stereovs.sim.measure.measure`
(same sign alignment with the target, same ``valid`` / ``conditioning`` semantics), so every
law runs unchanged.

What is drawn (``object_style``)
--------------------------------
* ``"rods"`` (default, any object, rigid or articulated): each segment is a round rod of
  diameter ``rod_diameter_m`` (a cylinder whose axis is the segment), bright
  (``foreground_grey``) on a dark background (``background_grey``). In each camera the
  rod's outline is the pair of *generators* tangent to the viewing cone from that camera's
  centre; the bright quadrilateral between them (from one end point to the other) is
  rendered with exact area coverage. The tracker follows both silhouette edges of every rod
  (``2n`` tracked edges), and the image of the rod's axis — the object line — is the line
  whose interpretation plane bisects the two silhouette planes: with ``n± = Kᵀ l±``
  normalised, ``l = K⁻ᵀ (n₊ + n₋)``. For a cylinder this is exact from any viewpoint (the
  two tangent planes are symmetric about the plane through the centre and the axis), so
  the measured line is unbiased; no edge of the rod is taken for the line itself.
* ``"polygon"`` (rigid objects whose segments form one closed planar loop, e.g. the thesis's
  white triangle on a black background, §3.1.5): the filled polygon is rendered and the
  tracker follows its edges, which are the object lines.

Then a Gaussian blur of ``blur_px`` (σ, px), additive Gaussian sensor noise of
``sensor_noise_grey`` (σ, grey levels) and rounding to ``uint8``. The noise of run ``b`` at
iteration ``i`` in camera ``c`` is drawn from ``PCG64(SeedSequence([key_b, i, c, tag]))``
with ``key_b`` the run's counter-based key (:mod:`stereovs.sim.noise`): a pure function of
(run, iteration, camera), so results do not depend on batching.

Association, prediction and loss
--------------------------------
* **Start** (first measurement of a run): the model is projected with the controller's rig
  model at the *start pose* (``initialisation = "true_pose"``, default: the simulator's
  stand-in for an operator who points the lines out in the first images, as ViSP's trackers
  are initialised by clicking) or at the *desired pose* (``"target"``: the model of the goal,
  which works only when the start is near the goal). LSD (``detector``) finds segments in
  both full images and each projected model edge is associated with a detection within
  ``init_max_distance_px`` (angle, distance and overlap gates, Hungarian assignment,
  :func:`stereovs.vision.associate.match_segments`); the tracked edge then keeps the model's
  index and orientation, so tracked line ``i`` is object line ``i`` — the order the laws
  expect. The polarity of every edge is known from the model (bright inside).
* **Frame to frame** (``prediction = "odometry"``, default): the lines measured at the
  previous frame (3D, reconstructed with the model rig; their end points, per camera, where
  that camera's rays through its image end points meet the line) are moved by the motion
  since then — the rig's motion and, for articulated objects, each link's motion (what the
  robot's odometry and the commanded joint rates give; in the simulator the relative motion
  between the two true poses, which for the perfect integrator is exactly ``exp(τ dt)`` of
  the command) — and projected with the model rig, plus the image correction measured at
  the previous frame (measured edge minus its model prediction: it carries the image-space
  bias of the model's 3D geometry under calibration errors, e.g. a rod's predicted width,
  and is at the noise level without them). That is the prediction around which each edge
  is searched (``search_radius_px``). No absolute ground truth enters the prediction. When
  the predicted motion of an edge exceeds ``max_motion_px``, intermediate camera frames are
  rendered along the motion (constant velocity, up to ``max_frames_per_iteration``) and
  tracked in turn: a camera faster than the control loop, as the thesis's 75 fps cameras.
  ``prediction = "none"``: the last measured segments (small motions per iteration only).
* **Visibility**: each edge is measured on its visible length only. The predicted outlines
  of the *other* rods (and a rod's own end caps, a polygon's other edges) are occluders for
  the tracker: no sample whose estimator window reaches them is used, so edges merging with
  another bright rod or crossing it are not biased. A rod with one silhouette hidden is
  measured from the other one, its radius and the predicted axis
  (:func:`rod_axis_from_silhouette`). Along each line the extent is the predicted one, slid
  to cover the visible parts, with the ends the object shares between two lines (a vertex,
  a joint) at the intersection of the two measured lines, so it does not drift.
* **Loss**: an edge the tracker loses (out of the image, too few inliers, low contrast,
  hidden) and cannot recover by re-detection around its prediction (``recover``) — a
  polygon edge, or both silhouettes of a rod, in either image — sets
  ``Visibility.tracking_lost`` for the run: the engine then stops it with ``feature_lost``.
  A lost run stays lost (NaN lines, never a stale value). Lines that are tracked but
  ill-conditioned are *not* lost: they are reconstructed with ``stop.min_conditioning`` and
  reported invalid, exactly as ideal lines (the engine's ``singular``).

Settings: :mod:`stereovs.vision.image_settings`; the rods' geometry: :mod:`stereovs.vision.rods`;
the segment geometry: :mod:`stereovs.vision.loop_geometry`; line fits: :mod:`stereovs.vision.edge_fits`.

Diagnostics: :attr:`ImageMeasurer.line_errors` holds, for the last ``ERROR_HISTORY``
measurements, per run, line and camera (and :meth:`ImageMeasurer.line_error_summary` sums
over all of them), the distance (px) of each measured image line from the true one at the true
segment's mid-point, the angle between them (degrees), and the RMS distance of the measured
line from the true segment along its length (px) — the tracker's accuracy in the loop, used
to set a comparable noise level for the ideal-line mode (``docs/vision.md``). Computing them
uses the ground truth; nothing of it reaches the controller.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from stereovs.errors import ConfigError, GeometryError
from stereovs.geometry import se3
from stereovs.geometry.image_lines import ImageLineFit
from stereovs.sim import ports
from stereovs.sim.measure import observation_from_lines, rig_frame_segments, visibility
from stereovs.vision import render as rnd
from stereovs.vision.edge_fits import FIT_SHAPES, combine_fits, expand_mask, take_fits, tracked_fits
from stereovs.vision.image_settings import settings_from_table
from stereovs.vision.loop_geometry import (anchor_joints, backproject, cover, extent_on_lines, interpolate_segments,
                                           move_with_segments, shared_ends, thin_boxes)
from stereovs.vision.pipeline import StereoLineTracker
from stereovs.vision.rods import closed_planar_loop, edge_polarity, rod_axis_from_silhouette, rod_axis_lines, rod_generators

__all__ = ["ImageMeasurer", "ERROR_HISTORY", "NOISE_TAG"]

#: tag mixed into the seed of the sensor noise (keeps it apart from other keyed streams)
NOISE_TAG = 0x1A6E5
#: measurements whose per-line errors are kept in :attr:`ImageMeasurer.line_errors`
ERROR_HISTORY = 500


@dataclass
class _Run:
    tracker: StereoLineTracker
    lost: bool = False
    centre3d: np.ndarray | None = None  # (2, n, 2, 3) last measured axis segments per camera, rig frame
    T_prev: np.ndarray | None = None
    seg_prev: np.ndarray | None = None
    shifts: np.ndarray | None = None  # (2, M, 2, 2) image correction of each predicted edge end (px)


class ImageMeasurer(ports.Measurer):
    """``[measurement] mode = "images"``: rendered (or supplied) stereo images, line tracking and
    reconstruction (module doc).

    ``image_source``: optional object with ``render(T_obj_rig (4, 4), seg_obj (n, 2, 3),
    iteration) -> (left, right)`` grey ``uint8`` images ``(H, W)`` of the true rig's size
    (object frame = world frame, ``seg_obj`` at the current joint angles); default: the
    built-in renderer (:mod:`stereovs.vision.render`) drawing ``object_style``.
    """

    name = "images"
    measures_subsets = True

    @classmethod
    def validate_table(cls, table: dict, sc) -> None:
        s = settings_from_table(table, sc)
        src = sc.source
        if sc.noise.pixel > 0:
            raise ConfigError(
                f"{src}: measurement.mode: [noise] pixel = {sc.noise.pixel:g} is the ideal-line noise model and is not used "
                f"with mode 'images', whose noise is measurement.sensor_noise_grey; remove [noise] (or set noise.pixel = 0)"
            )
        if s.object_style == "polygon":
            if sc.object.n_joints:
                raise ConfigError(f"{src}: measurement.object_style: 'polygon' needs a rigid object; use 'rods' for an articulated one")
            why = closed_planar_loop(sc.object.segments)
            if why is not None:
                raise ConfigError(f"{src}: measurement.object_style: 'polygon' {why}; use 'rods' for other objects")
        else:
            need = s.min_rod_width_px()
            f = float(min(sc.rig.left.K[0, 0], sc.rig.right.K[0, 0]))
            for key, T, q in (("initial", sc.T_rig_obj_initial, sc.joints_initial), ("desired", sc.T_rig_obj_desired, sc.joints_desired)):
                seg = sc.object.segments_at(q[None] if q.size else None)[0]
                X = seg @ T[:3, :3].T + T[:3, 3]
                z = max(float(cam.to_camera(X)[..., 2].max()) for cam in sc.rig.cameras)
                width = f * s.rod_diameter_m / max(z, 1e-9)
                if width < need:
                    raise ConfigError(
                        f"{src}: measurement.rod_diameter_m: the rods are only {width:.1f} px wide at the {key} pose "
                        f"(depth {z:.2f} m); the tracker needs ≥ {need:.1f} px (both edges with their blur windows)"
                    )

    def __init__(self, sc, model_rig, target, keys, image_source=None):
        self.sc, self.model_rig, self.target = sc, model_rig, target
        self.keys = np.asarray(keys, dtype=np.uint64).reshape(-1)
        self.settings = settings_from_table(sc.measurement, sc)
        if image_source is not None and not callable(getattr(image_source, "render", None)):
            raise ConfigError(f"{sc.source}: measurement: image_source must have a render(T_obj_rig, seg_obj, iteration) method")
        self.image_source = image_source
        self.n = sc.object.n_lines
        self.rods = self.settings.object_style == "rods"
        self.track_config = self.settings.track_config()
        self._runs: dict[int, _Run] = {}
        self._bright = 1.0 if self.settings.foreground_grey >= self.settings.background_grey else -1.0
        #: the last ``ERROR_HISTORY`` measurements: {"iteration", "offset_px", "angle_deg", "distance_px"},
        #: arrays (B, n, 2) (run, line, left/right camera); all of them are summed in ``_err_sums``
        self.line_errors: deque = deque(maxlen=ERROR_HISTORY)
        self._err_sums = {"offset_px": 0.0, "angle_deg": 0.0, "distance_px": 0.0, "samples": 0}

    # --- images ---------------------------------------------------------------------------
    def _polygons(self, cam, seg_rig) -> list[np.ndarray]:
        if not self.rods:
            return [seg_rig[:, 0]]
        gen, ok = rod_generators(cam.center, seg_rig, 0.5 * self.settings.rod_diameter_m)
        # quadrilateral P+o₊ → Q+o₊ → Q+o₋ → P+o₋ (planar: the generators are parallel)
        return [np.array([g[0, 0], g[0, 1], g[1, 1], g[1, 0]]) for g, k in zip(gen, ok) if k]

    def _images(self, b: int, T_obj_rig, seg_obj, iteration: int, sub: int = 0) -> list[np.ndarray]:
        """Both grey images of run ``b``; ``sub > 0``: an intermediate frame before this iteration's."""
        s, rig = self.settings, self.sc.rig
        H, W = rig.left.height, rig.left.width
        if self.image_source is not None:
            out = self.image_source.render(T_obj_rig, seg_obj, iteration)
            if not isinstance(out, (tuple, list)) or len(out) != 2:
                raise GeometryError("image_source.render must return a pair (left, right) of grey images")
            imgs = []
            for name, im in zip(("left", "right"), out):
                im = np.asarray(im)
                if im.shape != (H, W) or im.dtype != np.uint8:
                    raise GeometryError(f"image_source.render: the {name} image must be uint8 of shape ({H}, {W}), "
                                        f"got {im.dtype} {im.shape}")
                imgs.append(im.astype(np.float32) if s.sensor_noise_grey > 0 else im)
        else:
            seg_rig = rig_frame_segments(T_obj_rig[None], seg_obj[None])[0]
            imgs = []
            for cam in rig.cameras:
                v = rnd.render(cam, self._polygons(cam, seg_rig), foreground=s.foreground_grey, background=s.background_grey,
                               blur_sigma=s.blur_px, dtype=np.float32, method=s.render_method, supersample=s.supersample)
                imgs.append(v.image)
        if s.sensor_noise_grey > 0:
            key = int(self.keys[b])
            for c in range(2):
                entropy = [key, int(iteration), c, NOISE_TAG] + ([int(sub)] if sub else [])
                gen = np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))
                n = gen.standard_normal((H, W), dtype=np.float32)
                n *= np.float32(s.sensor_noise_grey)
                imgs[c] = imgs[c] + n
        out = []
        for im in imgs:  # round and saturate to uint8 (in place on our float copies)
            if im.dtype != np.uint8:
                np.rint(im, out=im)
                np.clip(im, 0, 255, out=im)
                im = im.astype(np.uint8)
            out.append(im)
        return out

    # --- predicted edges ------------------------------------------------------------------
    def _edges(self, axes, shifts=None):
        """Predicted edges in both model images from axis segments ``(2, n, 2, 3)`` (rig frame, per camera).

        Returns ``(segments [(M, 2, 2)] × 2, polarities [(M,)] × 2, occluders [list of M] × 2, ok)``:
        the polarity of every edge (bright inside; 0 with an image source) and its occluders
        — everything near which no estimator window may read (:func:`stereovs.vision.track.track_lines`):
        for a rod's silhouette the outlines of the other rods and its own two end caps, for a
        polygon's edge the other edges (its corners). ``shifts (2, M, 2, 2)``: pixel corrections
        added to the predicted edge ends (the last frame's measured minus predicted).
        """
        segs, pols, occs = [], [], []
        for c, (cam, seg_rig) in enumerate(zip(self.model_rig.cameras, axes)):
            if self.rods:
                gen, good = rod_generators(cam.center, seg_rig, 0.5 * self.settings.rod_diameter_m)
                if not good.all():
                    return None, None, None, False
                X = gen.reshape(-1, 2, 3)  # edge 2i + s = generator s of rod i
            else:
                X = seg_rig
            px, z = cam.project_points(X)
            if not (np.all(z > 1e-6) and np.all(np.isfinite(px))):
                return None, None, None, False
            if shifts is not None:
                px = px + shifts[c]
            if self.rods:
                other = px.reshape(-1, 2, 2, 2)[:, ::-1].reshape(-1, 2, 2).mean(1)  # the other silhouette's mid-point
                pol = edge_polarity(px, other)
                g = px.reshape(-1, 2, 2, 2)  # (rod, silhouette, end, xy)
                quads = g[:, [0, 0, 1, 1], [0, 1, 1, 0]]  # (n, 4, 2): P+o₊, Q+o₊, Q+o₋, P+o₋
                caps = thin_boxes(np.stack([g[:, :, 0], g[:, :, 1]], 1))  # (n, 2 ends, 4, 2)
                n = len(quads)
                occ = [np.concatenate([np.delete(quads, i // 2, axis=0), caps[i // 2]]) for i in range(2 * n)]
            else:
                pol = self._polygon_polarity(px)
                boxes = thin_boxes(px)
                occ = [np.delete(boxes, i, axis=0) for i in range(len(px))]
            segs.append(px)
            pols.append(pol * self._bright if self.image_source is None else np.zeros(len(px)))
            occs.append(occ)
        return segs, pols, occs, True

    @staticmethod
    def _polygon_polarity(px) -> np.ndarray:
        poly = px[:, 0].astype(np.float32).reshape(-1, 1, 2)
        d = px[:, 1] - px[:, 0]
        nrm = np.stack([-d[:, 1], d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=-1), 1e-12)[:, None]
        probe = px.mean(1) + 0.5 * nrm
        inside = np.array([cv2.pointPolygonTest(poly, (float(x), float(y)), False) > 0 for x, y in probe])
        return np.where(inside, 1.0, -1.0)

    def _start_segments(self, T_obj_rig, seg_obj) -> np.ndarray:
        """The model's axis segments ``(2, n, 2, 3)`` (rig frame, both cameras) at the start: at the
        start pose or at the desired one."""
        sc = self.sc
        if self.settings.initialisation == "true_pose":
            X = rig_frame_segments(T_obj_rig[None], seg_obj[None])[0]
        else:
            q = sc.joints_desired[None] if sc.object.n_joints else None
            seg = sc.object.segments_at(q)[0]
            T = sc.T_rig_obj_desired
            X = seg @ T[:3, :3].T + T[:3, 3]
        return np.stack([X, X])

    def _predict(self, run: _Run, T_obj_rig, seg_obj) -> np.ndarray:
        """Last measured axis segments (per camera) moved by the rig's (and the links') motion since then."""
        out = []
        T = se3.inverse(T_obj_rig)
        for X in run.centre3d:
            X_obj_prev = X @ run.T_prev[:3, :3].T + run.T_prev[:3, 3]  # previous rig frame → object frame
            if not np.array_equal(seg_obj, run.seg_prev):
                X_obj_prev = move_with_segments(X_obj_prev, run.seg_prev, seg_obj)
            out.append(X_obj_prev @ T[:3, :3].T + T[:3, 3])
        return np.stack(out)

    # --- one run ------------------------------------------------------------------------------
    def _track(self, b: int, T_obj_rig, seg_obj, iteration: int):
        """Track run ``b``: ``(lines (2, n, 3), [fit fields left, right])`` (ideal pixels), or None once lost."""
        run = self._runs.get(b)
        if run is None:
            return self._start(b, T_obj_rig, seg_obj, iteration)
        if run.lost:
            return None
        # intermediate camera frames so that no edge moves more than max_motion_px between frames
        k = self._frames(run, T_obj_rig, seg_obj)
        xi = se3.log(se3.inverse(run.T_prev) @ T_obj_rig)
        T0, seg0 = run.T_prev, run.seg_prev
        out = None
        for j in range(1, k + 1):
            if j < k:
                T_j, seg_j = T0 @ se3.exp(xi * (j / k)), interpolate_segments(seg0, seg_obj, j / k)
            else:
                T_j, seg_j = np.asarray(T_obj_rig, float), np.asarray(seg_obj, float)
            imgs = self._images(b, T_j, seg_j, iteration, sub=k - j)
            axis = self._predict(run, T_j, seg_j)
            segs, _, occs, ok = self._edges(axis, run.shifts)
            if not ok:
                run.lost = True
                return None
            pred = (segs[0], segs[1]) if self.settings.prediction == "odometry" else None
            res = run.tracker.update(imgs[0], imgs[1], predicted_segments=pred, occluders=(occs[0], occs[1]))
            out = self._lines(run, res, axis, T_j, seg_j)
            if out is None:
                return None
        return out

    def _frames(self, run: _Run, T_obj_rig, seg_obj) -> int:
        """Number of camera frames for this iteration (1 unless the predicted motion is large)."""
        s = self.settings
        if s.prediction != "odometry" or s.max_frames_per_iteration == 1:
            return 1
        nxt = self._predict(run, T_obj_rig, seg_obj)
        a = [c.project_points(X)[0] for c, X in zip(self.model_rig.cameras, run.centre3d)]
        bb = [c.project_points(X)[0] for c, X in zip(self.model_rig.cameras, nxt)]
        with np.errstate(invalid="ignore"):
            motion = max(float(np.nanmax(np.linalg.norm(p - q, axis=-1))) for p, q in zip(a, bb))
        if not np.isfinite(motion):
            return 1
        return int(np.clip(np.ceil(motion / s.max_motion_px), 1, s.max_frames_per_iteration))

    def _start(self, b: int, T_obj_rig, seg_obj, iteration: int):
        """First measurement of run ``b``: detection, association with the projected model, tracking."""
        imgs = self._images(b, T_obj_rig, seg_obj, iteration)
        axis = self._start_segments(T_obj_rig, seg_obj)
        segs, pols, occs, ok = self._edges(axis)
        lengths = np.concatenate([np.linalg.norm(x[:, 1] - x[:, 0], axis=-1) for x in segs]) if ok else np.zeros(1)
        trk = StereoLineTracker(self.model_rig, self.track_config, detector=self.settings.detector,
                                min_length=float(np.clip(0.5 * lengths.min(), 10.0, 40.0)),
                                recover=self.settings.recover, min_conditioning=0.0)
        run = _Run(trk)
        self._runs[b] = run
        if not ok:
            run.lost = True
            return None
        res = trk.initialise(imgs[0], imgs[1], model_image_segments=(segs[0], segs[1]), polarity=(pols[0], pols[1]),
                             max_distance=self.settings.init_max_distance_px, occluders=(occs[0], occs[1]))
        return self._lines(run, res, axis, T_obj_rig, seg_obj)

    def _lines(self, run: _Run, res, axis, T_obj_rig, seg_obj):
        """The object lines in both images from one tracked frame (``axis (2, n, 2, 3)``: the
        predicted axes, per camera); updates the run's state."""
        if self._lost(res):
            run.lost = True
            return None
        qs = (res.quality_left, res.quality_right)
        lines, fits, ends = [], [], []
        for c, (cam, q) in enumerate(zip(self.model_rig.cameras, qs)):
            f = tracked_fits(q)
            if self.rods:
                seen = ~q.lost.reshape(self.n, 2)  # (rod, silhouette)
                l0 = rod_axis_lines(q.lines[0::2], q.lines[1::2], cam.K)
                fp, fm = take_fits(f, slice(0, None, 2)), take_fits(f, slice(1, None, 2))
                one = ~seen.all(1)
                if one.any():
                    # one silhouette hidden (e.g. merging with another rod): the seen one, the
                    # radius and the predicted axis give the axis line
                    use_m = ~seen[:, 0]
                    ls = np.where(use_m[:, None], q.lines[1::2], q.lines[0::2])
                    l0[one] = rod_axis_from_silhouette(ls[one], cam.K, cam.to_camera(axis[c][one]),
                                                       0.5 * self.settings.rod_diameter_m)
                    for key in fp:
                        fp[key] = np.where(expand_mask(use_m, fp[key]), fm[key], fp[key])
                        fm[key] = np.where(expand_mask(one, fm[key]), fp[key], fm[key])
                f = combine_fits(l0, fp, fm, one)
                seg2 = np.where(seen[:, :, None, None], q.segments.reshape(self.n, 2, 2, 2), np.nan)
            else:
                l0 = q.lines
                seg2 = q.segments[:, None]
            lines.append(l0)
            fits.append(f)
            # the axis keeps its predicted extent in this image, moved onto the measured line (the
            # visible parts of the edges would shrink it near joints and occlusions), slid along
            # it just enough to cover the visible parts, with the object's vertices and joints at
            # the intersections of the measured lines (no drift along the lines)
            pe, _ = cam.project_points(axis[c])
            ends.append(anchor_joints(l0, cover(l0, pe, extent_on_lines(l0, seg2)), shared_ends(seg_obj)))
        rec = self.model_rig.reconstruct(lines[0], lines[1], min_conditioning=0.0)
        # the 3D axis as seen from each camera: that camera's rays through its image end points
        # meet the reconstructed line (with calibration errors the two differ along the line)
        X = np.stack([backproject(cam, rec.v, rec.w, e) for cam, e in zip(self.model_rig.cameras, ends)])
        if np.all(np.isfinite(X)):
            run.centre3d = X
        elif run.centre3d is None:
            run.centre3d = axis
        run.T_prev, run.seg_prev = np.array(T_obj_rig, float), np.array(seg_obj, float)
        run.shifts = self._shifts(run, qs)
        return np.stack(lines), fits

    def _shifts(self, run: _Run, qs) -> np.ndarray | None:
        """Image corrections of the predicted edges: for every edge measured in this frame, the
        vector from each end of its model prediction (the measured axes through the model rig,
        with the rod radius) to the measured edge line; edges not measured keep their previous
        correction. Without calibration errors they are at the noise level; with them they
        carry the image-space bias of the model's 3D geometry (e.g. a rod's predicted width,
        which depends on the reconstructed depth) from one frame to the next."""
        segs, _, _, ok = self._edges(run.centre3d)
        if not ok:
            return run.shifts
        out = np.zeros((2,) + segs[0].shape) if run.shifts is None else run.shifts.copy()
        for c, q in enumerate(qs):
            l = q.lines
            dist = np.einsum("mek,mk->me", segs[c], l[:, :2]) + l[:, None, 2]
            shift = -dist[..., None] * l[:, None, :2]
            good = ~q.lost & np.all(np.isfinite(shift), axis=(1, 2))
            out[c][good] = shift[good]
        return out

    def _lost(self, res) -> bool:
        """A polygon edge lost in an image, or both silhouettes of a rod lost in an image."""
        for q in (res.quality_left, res.quality_right):
            lost = q.lost.reshape(self.n, 2).all(1) if self.rods else q.lost
            if np.any(lost):
                return True
        return False

    # --- the interface ------------------------------------------------------------------------
    def measure(self, T_obj_rig, seg_obj, iteration: int, runs=slice(None), fits: bool = True):
        """One measurement of the runs ``runs`` of the batch (indices or a slice; their poses
        ``T_obj_rig (B', 4, 4)`` and segments): an :class:`Observation` and the true
        :class:`Visibility` with ``tracking_lost (B',)`` (see the module doc). Each run keeps its
        tracker across calls, so a run is always given under its own index. The line fits come
        with every tracked line (``fits`` is not needed to skip anything)."""
        sc, n = self.sc, self.n
        T = np.asarray(T_obj_rig, float)
        B = T.shape[0]
        idx = np.arange(len(self.keys))[runs]
        if len(idx) != B:
            raise GeometryError(f"ImageMeasurer.measure: {B} poses for runs {idx.tolist()} of a batch of {len(self.keys)}")
        seg = np.broadcast_to(np.asarray(seg_obj, float), (B, n, 2, 3))
        vis = visibility(sc.rig, T, seg, sc.stop)
        L = np.full((2, B, n, 3), np.nan)
        F = {k: np.full((2, B, n) + sh, np.nan) for k, sh in FIT_SHAPES.items()}
        lost = np.zeros(B, bool)
        for b in range(B):
            out = self._track(int(idx[b]), T[b], seg[b], iteration)
            if out is None:
                lost[b] = True
                continue
            L[:, b] = out[0]
            for c in range(2):
                for k, arr in F.items():
                    arr[c, b] = out[1][c][k]
        self._record_errors(T, seg, L, iteration)
        fl, fr = (ImageLineFit(**{k: F[k][c] for k in F}) for c in range(2))
        usable = vis.in_image & ~lost
        obs = observation_from_lines(L[0], L[1], self.model_rig, self.target, sc.oriented_lines, sc.stop, usable, fl, fr)
        return obs, dataclasses.replace(vis, tracking_lost=lost)

    def _record_errors(self, T, seg, L, iteration):
        X = rig_frame_segments(T, seg)
        off = np.full(L.shape[1:3] + (2,), np.nan)
        ang = np.full_like(off, np.nan)
        dist = np.full_like(off, np.nan)
        for c, cam in enumerate(self.sc.rig.cameras):
            with np.errstate(invalid="ignore", divide="ignore"):
                px, _ = cam.project_points(X)
                mid = px.mean(-2)
                d = px[..., 1, :] - px[..., 0, :]
                u = d / np.linalg.norm(d, axis=-1, keepdims=True)
                l = L[c]
                off[..., c] = np.abs(np.sum(l[..., :2] * mid, -1) + l[..., 2])
                cr = np.abs(l[..., 0] * u[..., 0] + l[..., 1] * u[..., 1])  # |n · u| = sin(angle)
                ang[..., c] = np.degrees(np.arcsin(np.clip(cr, 0.0, 1.0)))
                e = np.sum(l[..., None, :2] * px, -1) + l[..., None, 2]  # signed distances of the true ends
                dist[..., c] = np.sqrt((e[..., 0] ** 2 + e[..., 0] * e[..., 1] + e[..., 1] ** 2) / 3.0)
        rec = {"iteration": int(iteration), "offset_px": off, "angle_deg": ang, "distance_px": dist}
        self.line_errors.append(rec)
        ok = np.isfinite(off) & np.isfinite(ang) & np.isfinite(dist)
        for k in ("offset_px", "angle_deg", "distance_px"):
            self._err_sums[k] += float(np.sum(rec[k][ok] ** 2))
        self._err_sums["samples"] += int(ok.sum())

    def line_error_summary(self, last: int | None = None) -> dict:
        """RMS offset (px), angle (deg) and distance from the true segment (px) of the measured
        image lines over every measurement so far (or the ``last`` ones, at most
        ``ERROR_HISTORY``), all runs, lines and cameras (finite values only)."""
        keys = ("offset_px", "angle_deg", "distance_px")
        if last is None:
            sums, n = self._err_sums, self._err_sums["samples"]
        else:
            rec = list(self.line_errors)[-last:]
            vals = {k: np.concatenate([r[k].ravel() for r in rec]) if rec else np.zeros(0) for k in keys}
            ok = np.all([np.isfinite(v) for v in vals.values()], axis=0) if rec else np.zeros(0, bool)
            sums = {k: float(np.sum(vals[k][ok] ** 2)) for k in keys}
            n = int(ok.sum())
        out = {f"rms_{k}": float(np.sqrt(sums[k] / n)) if n else float("nan") for k in keys}
        out["samples"] = n
        return out
