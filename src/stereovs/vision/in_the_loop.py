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
from stereovs.geometry import se3, so3
from stereovs.geometry.image_lines import ImageLineFit
from stereovs.sim import ports
from stereovs.sim.measure import observation_from_lines, rig_frame_segments, visibility
from stereovs.vision import render as rnd
from stereovs.vision.detect import DETECTORS
from stereovs.vision.pipeline import StereoLineTracker
from stereovs.vision.track import TrackConfig

__all__ = ["ImageMeasurer", "ImageSettings", "rod_axis_from_silhouette", "rod_axis_lines", "rod_generators", "settings_from_table"]

#: tag mixed into the seed of the sensor noise (keeps it apart from other keyed streams)
NOISE_TAG = 0x1A6E5
#: measurements whose per-line errors are kept in :attr:`ImageMeasurer.line_errors`
ERROR_HISTORY = 500
STYLES = ("rods", "polygon")
INITIALISATIONS = ("true_pose", "target")
PREDICTIONS = ("odometry", "none")
METHODS = ("exact", "supersample")


@dataclass(frozen=True)
class ImageSettings:
    """The ``[measurement]`` table of ``mode = "images"`` (module doc; units in the names).

    ``object_style`` ``"rods"`` | ``"polygon"``; ``rod_diameter_m`` (m); ``foreground_grey``,
    ``background_grey`` (0–255: object and background); ``blur_px`` (σ of the optical blur,
    px: rendered, and expected by the tracker); ``sensor_noise_grey`` (σ of the additive
    noise, grey levels, also added to an image source's images); ``render_method``
    ``"exact"`` (area coverage) | ``"supersample"`` (``supersample``×, ≥ 4); ``detector`` one
    of :data:`stereovs.vision.detect.DETECTORS` (start-up and recovery); ``initialisation``
    ``"true_pose"`` | ``"target"``; ``init_max_distance_px``; ``prediction`` ``"odometry"`` |
    ``"none"``; ``max_motion_px``, ``max_frames_per_iteration``: intermediate camera frames
    so that no predicted edge moves more than ``max_motion_px`` between two frames (at most
    that many frames per iteration); ``search_radius_px``, ``min_contrast_grey`` (tracker);
    ``recover`` (re-detect lost edges around their prediction).
    """

    object_style: str = "rods"
    rod_diameter_m: float = 0.02
    foreground_grey: float = 230.0
    background_grey: float = 30.0
    blur_px: float = 1.0
    sensor_noise_grey: float = 2.0
    render_method: str = "exact"
    supersample: int = 8
    detector: str = "lsd"
    initialisation: str = "true_pose"
    init_max_distance_px: float = 30.0
    prediction: str = "odometry"
    max_motion_px: float = 10.0
    max_frames_per_iteration: int = 32
    search_radius_px: float = 6.0
    min_contrast_grey: float = 12.0
    recover: bool = True

    @property
    def contrast_grey(self) -> float:
        return abs(self.foreground_grey - self.background_grey)

    def track_config(self) -> TrackConfig:
        return TrackConfig(search_radius=float(self.search_radius_px), blur_sigma=max(float(self.blur_px), 0.5),
                           min_contrast=float(self.min_contrast_grey), extend=0.0)

    def min_rod_width_px(self) -> float:
        """Narrowest rod image (px) the tracker can follow: both edges with their blur
        windows and plateaus (:mod:`stereovs.vision.track`) must fit across the rod."""
        psf = np.sqrt(max(self.blur_px, 0.5) ** 2 + 1.0 / 12.0)
        return float(2.0 * 3.0 * psf + TrackConfig().plateau + 2.0)


_CHOICES = {"object_style": STYLES, "render_method": METHODS, "detector": DETECTORS,
            "initialisation": INITIALISATIONS, "prediction": PREDICTIONS}


def settings_from_table(table: dict, sc) -> ImageSettings:
    """Validate the ``[measurement]`` table into :class:`ImageSettings` (ConfigError naming the key)."""
    src = getattr(sc, "source", "<scenario>")

    def fail(key, why):
        raise ConfigError(f"{src}: measurement.{key}: {why}")

    fields = {f.name: f for f in dataclasses.fields(ImageSettings)}
    if table.get("mode", "images") != "images":
        fail("mode", f"must be 'images' for this measurer, got {table.get('mode')!r}")
    unknown = sorted(set(table) - set(fields) - {"mode"})
    if unknown:
        fail(unknown[0], f"unknown key for mode 'images'; allowed: {', '.join(['mode'] + sorted(fields))}")
    vals = {}
    for key, f in fields.items():
        if key not in table:
            continue
        val = table[key]
        default = f.default
        if isinstance(default, bool):
            if not isinstance(val, bool):
                fail(key, f"must be true or false, got {val!r}")
        elif isinstance(default, str):
            if not isinstance(val, str) or val not in _CHOICES[key]:
                fail(key, f"must be one of {', '.join(repr(c) for c in _CHOICES[key])}, got {val!r}")
        elif isinstance(default, int):
            if isinstance(val, bool) or not isinstance(val, int):
                fail(key, f"must be an integer, got {val!r}")
        else:
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
                fail(key, f"must be a finite number, got {val!r}")
            val = float(val)
        vals[key] = val
    s = ImageSettings(**vals)
    for key in ("foreground_grey", "background_grey"):
        if not 0.0 <= getattr(s, key) <= 255.0:
            fail(key, f"must be a grey level in [0, 255], got {getattr(s, key)!r}")
    for key in ("rod_diameter_m", "init_max_distance_px", "max_motion_px"):
        if not getattr(s, key) > 0:
            fail(key, f"must be > 0, got {getattr(s, key)!r}")
    for key in ("blur_px", "sensor_noise_grey", "min_contrast_grey"):
        if not getattr(s, key) >= 0:
            fail(key, f"must be ≥ 0, got {getattr(s, key)!r}")
    if s.blur_px > 5.0:
        fail("blur_px", f"must be ≤ 5 px (the tracker's windows grow with the blur), got {s.blur_px!r}")
    if not s.search_radius_px >= 1.0:
        fail("search_radius_px", f"must be ≥ 1 px, got {s.search_radius_px!r}")
    if not 1 <= s.max_frames_per_iteration <= 64:
        fail("max_frames_per_iteration", f"must be an integer in 1..64, got {s.max_frames_per_iteration!r}")
    if s.supersample < 4:
        fail("supersample", f"must be ≥ 4, got {s.supersample!r}")
    if s.contrast_grey < max(2.0 * s.min_contrast_grey, 1.0):
        fail("foreground_grey", f"contrast |foreground − background| = {s.contrast_grey:g} grey levels is too low: "
                                f"the tracker needs at least 2 × min_contrast_grey = {2.0 * s.min_contrast_grey:g}")
    if s.sensor_noise_grey > 0.25 * s.contrast_grey:
        fail("sensor_noise_grey", f"σ = {s.sensor_noise_grey:g} is more than a quarter of the contrast "
                                  f"({s.contrast_grey:g} grey levels): the edges would not be found")
    return s


# --------------------------------------------------------------------------------------------
# geometry of the drawn object
# --------------------------------------------------------------------------------------------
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


def _closed_planar_loop(seg) -> str | None:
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


def _edge_polarity(segs2d, interior_pts) -> np.ndarray:
    """+1 where ``interior_pts (M, 2)`` lies on the positive side of the oriented segments ``(M, 2, 2)``."""
    d = segs2d[:, 1] - segs2d[:, 0]
    a, b = -d[:, 1], d[:, 0]
    c = -(a * segs2d[:, 0, 0] + b * segs2d[:, 0, 1])
    return np.where(a * interior_pts[:, 0] + b * interior_pts[:, 1] + c >= 0, 1.0, -1.0)


# --------------------------------------------------------------------------------------------
# the measurer
# --------------------------------------------------------------------------------------------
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
            why = _closed_planar_loop(sc.object.segments)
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
                pol = _edge_polarity(px, other)
                g = px.reshape(-1, 2, 2, 2)  # (rod, silhouette, end, xy)
                quads = g[:, [0, 0, 1, 1], [0, 1, 1, 0]]  # (n, 4, 2): P+o₊, Q+o₊, Q+o₋, P+o₋
                caps = _thin_boxes(np.stack([g[:, :, 0], g[:, :, 1]], 1))  # (n, 2 ends, 4, 2)
                n = len(quads)
                occ = [np.concatenate([np.delete(quads, i // 2, axis=0), caps[i // 2]]) for i in range(2 * n)]
            else:
                pol = self._polygon_polarity(px)
                boxes = _thin_boxes(px)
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
                X_obj_prev = _move_with_segments(X_obj_prev, run.seg_prev, seg_obj)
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
                T_j, seg_j = T0 @ se3.exp(xi * (j / k)), _interpolate_segments(seg0, seg_obj, j / k)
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
            f = _fits(q)
            if self.rods:
                seen = ~q.lost.reshape(self.n, 2)  # (rod, silhouette)
                l0 = rod_axis_lines(q.lines[0::2], q.lines[1::2], cam.K)
                fp, fm = _take(f, slice(0, None, 2)), _take(f, slice(1, None, 2))
                one = ~seen.all(1)
                if one.any():
                    # one silhouette hidden (e.g. merging with another rod): the seen one, the
                    # radius and the predicted axis give the axis line
                    use_m = ~seen[:, 0]
                    ls = np.where(use_m[:, None], q.lines[1::2], q.lines[0::2])
                    l0[one] = rod_axis_from_silhouette(ls[one], cam.K, cam.to_camera(axis[c][one]),
                                                       0.5 * self.settings.rod_diameter_m)
                    for key in fp:
                        fp[key] = np.where(_bcast(use_m, fp[key]), fm[key], fp[key])
                        fm[key] = np.where(_bcast(one, fm[key]), fp[key], fm[key])
                f = _combine_fits(l0, fp, fm, one)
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
            ends.append(_anchor_joints(l0, _cover(l0, pe, _extent_on_lines(l0, seg2)), _shared_ends(seg_obj)))
        rec = self.model_rig.reconstruct(lines[0], lines[1], min_conditioning=0.0)
        # the 3D axis as seen from each camera: that camera's rays through its image end points
        # meet the reconstructed line (with calibration errors the two differ along the line)
        X = np.stack([_backproject(cam, rec.v, rec.w, e) for cam, e in zip(self.model_rig.cameras, ends)])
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
        F = {k: np.full((2, B, n) + sh, np.nan) for k, sh in _FIT_SHAPES.items()}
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


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
_FIT_SHAPES = {"line": (3,), "centroid": (2,), "direction": (2,), "spread": (), "count": (), "residual_rms": ()}


def _fits(q) -> dict:
    """ImageLineFit fields ``(M, …)`` of the tracked edges: the inlier points about the tracked line."""
    inl = q.inliers & np.all(np.isfinite(q.points), -1)
    P = np.where(inl[..., None], q.points, 0.0)
    wt = inl.astype(float)
    n = wt.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = P.sum(-2) / n[:, None]
        l = q.lines
        d = np.stack([l[:, 1], -l[:, 0]], -1)
        along = np.where(inl, np.einsum("mnk,mk->mn", P - c[:, None], d), 0.0)
        spread = np.sqrt(np.sum(along**2, -1) / n)
    return {"line": l, "centroid": c, "direction": d, "spread": spread, "count": n, "residual_rms": q.rms}


def _take(f: dict, idx) -> dict:
    return {k: v[idx] for k, v in f.items()}


def _bcast(mask, like):
    return mask.reshape(mask.shape + (1,) * (np.ndim(like) - 1))


def _combine_fits(l0, fp: dict, fm: dict, single=None) -> dict:
    """A fit summary of a rod's axis line from its two silhouettes' fits.

    Centroid: the mean of the two centroids projected on the axis line; spread: the mean;
    count: ``4 / (1/n₊ + 1/n₋)``, the number of points with the silhouettes' noise that would
    give the axis line's variance (the axis is the mean of two independent edges), or the
    seen silhouette's count where ``single`` (one silhouette; ``fp`` = ``fm`` = its fit);
    residual: the RMS of the two.
    """
    d = np.stack([l0[:, 1], -l0[:, 0]], -1)
    c = 0.5 * (fp["centroid"] + fm["centroid"])
    c = c - (np.sum(l0[:, :2] * c, -1) + l0[:, 2])[:, None] * l0[:, :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        count = 4.0 / (1.0 / fp["count"] + 1.0 / fm["count"])
    if single is not None:
        count = np.where(single, fp["count"], count)
    return {"line": l0, "centroid": c, "direction": d, "spread": 0.5 * (fp["spread"] + fm["spread"]), "count": count,
            "residual_rms": np.sqrt(0.5 * (fp["residual_rms"] ** 2 + fm["residual_rms"] ** 2))}


def _extent_on_lines(l0, segs) -> np.ndarray:
    """Segments ``(n, 2, 2)`` on lines ``l0 (n, 3)`` spanning the projections of ``segs (n, k, 2, 2)``."""
    d = np.stack([l0[:, 1], -l0[:, 0]], -1)
    foot = -l0[:, 2:3] * l0[:, :2]
    s = np.einsum("nkec,nc->nke", segs, d)
    with np.errstate(invalid="ignore"):
        lo, hi = np.nanmin(s[..., 0], -1), np.nanmax(s[..., 1], -1)
    # segments are oriented like the lines: start has the smaller abscissa
    return np.stack([foot + lo[:, None] * d, foot + hi[:, None] * d], 1)


def _cover(l0, pred, seen) -> np.ndarray:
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


def _shared_ends(seg) -> list[tuple[int, int, int, int]]:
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


def _anchor_joints(l0, ends, shared, min_sin: float = 0.1) -> np.ndarray:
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


def _thin_boxes(segs, half_width: float = 0.5) -> np.ndarray:
    """Convex boxes ``(..., 4, 2)`` around pixel segments ``(..., 2, 2)`` (``half_width`` px each side and end)."""
    p, q = segs[..., 0, :], segs[..., 1, :]
    d = q - p
    u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    nrm = np.stack([-u[..., 1], u[..., 0]], -1) * half_width
    a, b = p - half_width * u, q + half_width * u
    return np.stack([a - nrm, b - nrm, b + nrm, a + nrm], -2)


def _backproject(cam, v, w, px) -> np.ndarray:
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


def _interpolate_segments(prev, now, s: float) -> np.ndarray:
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


def _move_with_segments(X, prev, now) -> np.ndarray:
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
