"""Synthetic stereo recordings with ground truth: image folders, videos, ROS 2 bags and MCAP.

A recording is a rig approaching a planar triangle from a start pose to the desired pose, as
a servo would, rendered with the exact area-coverage renderer (:mod:`stereovs.vision.render`)
and written in every format :mod:`stereovs.vision.sources` reads, with its ground truth.

Rig and frames
--------------
The rig is the thesis rig (600×400, ``K = [[1200, 0, 300], [0, 1200, 200], [0, 0, 1]]``,
0.2 m baseline, parallel cameras) **with its origin at the left camera**, as for every loaded
calibration: the thesis rig's origin is midway between the centres, so a point ``X_mid`` of
the thesis rig frame is ``X_left = X_mid + (0.1, 0, 0)`` (``T_left_mid`` = translation
``(+0.1, 0, 0)``, :data:`T_LEFT_MID`); the left camera has ``t = 0``, the right one
``t = (−0.2, 0, 0)``, centre ``(0.2, 0, 0)``. Every pose and line of the ground truth is in
that left-camera rig frame.

* The desired view: the triangle (side ``side_m``, in-plane rotation ``rotation_deg`` so
  that no edge is parallel to the baseline) frontal at ``depth_m`` in front of the rig's
  midpoint: ``T_desired_object`` = translation ``(0.1, 0, depth_m)``.
* The start pose: the rig turned by the rotation vector ``start_rotation_deg`` about the
  object centre and shifted by ``start_offset_m`` (defaults ≈ 20° and 0.15 m).
* Frame ``k`` (time ``k / fps``) is at ``T_desired_current = exp(s_k · log T_desired_start)``
  with ``s_k`` a smoothstep from 1 (start) to 0 (the last frame is the desired pose).

Disturbances (all seeded)
-------------------------
``texture``: a textured plane (smooth noise and a faint checker) ``background_gap_m`` behind
the object; ``gain_end``: the image gain ramps linearly from 1 to ``gain_end`` (lighting);
``noise_sigma``: additive Gaussian sensor noise (grey levels); ``blur_sigma``: optics blur
(px); ``motion_blur_substeps`` > 1: each frame is the mean of that many renders along the
motion over ``shutter`` of the frame interval, centred on the frame's time; ``occluded_line``
and ``occluded_frames``: a dark bar 5 cm in front of the object covering the middle half of
that edge; ``dropped_frame``: the left image is missing (no file, no message; a black frame
in the videos, which cannot skip a frame); ``corrupt_frame``: the right image is broken (a
truncated PNG, an Image message whose data is too short; a black frame in the videos).

Renderer: ``renderer = "software"`` (default, exact area coverage) or ``"mujoco"``: the MuJoCo
scene of :mod:`stereovs.robot.mujoco_scene` with free cameras (needs ``MUJOCO_GL=egl`` or
``osmesa``; the triangle on a dark plate on a grey table; no texture, no occluder; lighting,
noise, blur and motion blur are applied to its images as to the software ones). The truth is
the same geometry in both cases.

Files (:meth:`Recording.write`)
-------------------------------
``left/``, ``right/`` (PNG, ``000000.png`` …), ``taught/left``, ``taught/right`` (the desired
view, ``taught_frames`` frames with independent noise), ``left.mkv``/``right.mkv`` (FFV1,
lossless) or ``.avi`` (MJPG, lossy), ``bag/`` (ROS 2 bag, sqlite3 storage), ``mcap/`` (ROS 2 bag, MCAP
storage; ``mcap/mcap_0.mcap`` is a standalone MCAP file), topics ``/stereo/left/image_raw``,
``/stereo/right/image_raw`` (``mono8``) and ``/stereo/{left,right}/camera_info``;
``calibration.yaml`` (OpenCV stereo), ``left.yaml``/``right.yaml`` (ROS 1 camera_calibration),
``left_ros2.yaml``/``right_ros2.yaml`` (ROS 2 CameraInfo dumps) and ``truth.json``, read back by :func:`load_truth`.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from stereovs import jsonio
from stereovs.errors import ConfigError
from stereovs.geometry import plucker, se3, so3
from stereovs.geometry.camera import Camera, intrinsics
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import render as rd

__all__ = [
    "T_LEFT_MID",
    "RecordingConfig",
    "Recording",
    "Truth",
    "recording_rig",
    "generate",
    "write_recording",
    "load_truth",
    "VIDEO_CODECS",
    "LEFT_TOPIC",
    "RIGHT_TOPIC",
    "line_accuracy",
    "poses",
]

#: The thesis rig frame (origin midway) seen from the left-camera rig frame: ``X_left = X_mid + (0.1, 0, 0)``.
T_LEFT_MID = se3.make(np.eye(3), np.array([0.1, 0.0, 0.0]))
LEFT_TOPIC, RIGHT_TOPIC = "/stereo/left/image_raw", "/stereo/right/image_raw"
LEFT_INFO, RIGHT_INFO = "/stereo/left/camera_info", "/stereo/right/camera_info"
#: codec name -> (fourcc, file suffix). FFV1 is lossless; MJPG is written at the FFmpeg
#: backend's default quality (that backend ignores ``VIDEOWRITER_PROP_QUALITY``: same bytes at
#: 50, 95 and 100; the built-in ``CAP_OPENCV_MJPEG`` writer honours it but writes grey frames
#: that FFmpeg cannot decode).
#: entry-point group of the renderers other than the software one (``renderer = "mujoco"``)
RENDERERS_GROUP = "stereovs.recording_renderers"

VIDEO_CODECS = {"ffv1": ("FFV1", ".mkv"), "mjpg": ("MJPG", ".avi")}
_FORMATS = ("folder", "video", "bag", "mcap")


def recording_rig() -> StereoRig:
    """The thesis rig with its origin at the left camera (see the module doc)."""
    K = intrinsics(1200.0, 1200.0, 300.0, 200.0)
    return StereoRig(Camera(K, np.eye(3), np.zeros(3), 600, 400, "left"),
                     Camera(K, np.eye(3), np.array([-0.2, 0.0, 0.0]), 600, 400, "right"))


@dataclass(frozen=True)
class RecordingConfig:
    """What to generate (see the module doc); validated on construction (ConfigError)."""

    n_frames: int = 30
    fps: float = 30.0
    start_rotation_deg: tuple = (6.0, -18.0, 6.0)
    start_offset_m: tuple = (0.08, -0.05, -0.11)
    side_m: float = 0.2
    rotation_deg: float = 20.0
    depth_m: float = 1.0
    foreground: float = 220.0
    background: float = 40.0
    texture: bool = False
    texture_contrast: float = 50.0
    background_gap_m: float = 0.3
    gain_end: float = 1.0
    noise_sigma: float = 0.0
    blur_sigma: float = 0.0
    motion_blur_substeps: int = 1
    shutter: float = 0.5
    occluded_line: int | None = None
    occluded_frames: tuple = ()
    dropped_frame: int | None = None
    corrupt_frame: int | None = None
    taught_frames: int = 3
    seed: int = 0
    renderer: str = "software"

    def __post_init__(self):
        def bad(key, why):
            raise ConfigError(f"recording: key {key!r} = {getattr(self, key)!r}: {why}")

        object.__setattr__(self, "start_rotation_deg", tuple(float(x) for x in self.start_rotation_deg))
        object.__setattr__(self, "start_offset_m", tuple(float(x) for x in self.start_offset_m))
        object.__setattr__(self, "occluded_frames", tuple(int(x) for x in self.occluded_frames))
        if int(self.n_frames) != self.n_frames or self.n_frames < 2:
            bad("n_frames", "must be an integer ≥ 2")
        for k in ("fps", "side_m", "depth_m", "background_gap_m", "shutter"):
            v = getattr(self, k)
            if not np.isfinite(v) or v <= 0:
                bad(k, "must be finite and > 0")
        for k in ("noise_sigma", "blur_sigma", "texture_contrast"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) < 0:
                bad(k, "must be finite and ≥ 0")
        if not (0 < self.gain_end <= 2):
            bad("gain_end", "must be in (0, 2]")
        if len(self.start_rotation_deg) != 3 or len(self.start_offset_m) != 3:
            bad("start_rotation_deg", "start_rotation_deg and start_offset_m need 3 values each")
        if int(self.motion_blur_substeps) < 1:
            bad("motion_blur_substeps", "must be ≥ 1 (1: no motion blur)")
        if self.shutter > 1:
            bad("shutter", "must be ≤ 1 (fraction of the frame interval)")
        if self.occluded_line is not None and self.occluded_line not in (0, 1, 2):
            bad("occluded_line", "must be 0, 1 or 2 (a triangle edge) or None")
        for k in ("dropped_frame", "corrupt_frame"):
            v = getattr(self, k)
            if v is not None and not (0 <= v < self.n_frames):
                bad(k, f"must be a frame index in [0, {self.n_frames})")
        if any(not 0 <= k < self.n_frames for k in self.occluded_frames):
            bad("occluded_frames", f"frame indices must be in [0, {self.n_frames})")
        if int(self.taught_frames) < 1:
            bad("taught_frames", "must be ≥ 1")
        if self.renderer not in ("software", "mujoco"):
            bad("renderer", "must be 'software' (exact area coverage) or 'mujoco'")
        if self.renderer == "mujoco" and (self.texture or self.occluded_line is not None):
            bad("renderer", "the MuJoCo scene has no textured background and no occluder (use renderer 'software')")

    @classmethod
    def disturbed(cls, **changes) -> "RecordingConfig":
        """Every disturbance at once: texture, gain 1 → 0.7, noise σ 2, optics blur 0.5 px, motion
        blur (5 renders), edge 1 occluded on frames 10–13, frame 17 dropped, frame 22 corrupt (for
        30 frames; the frame indices scale with ``n_frames``)."""
        n = int(changes.get("n_frames", 30))
        at = lambda x: min(int(round(x * n / 30)), n - 1)  # noqa: E731
        base = dict(texture=True, gain_end=0.7, noise_sigma=2.0, blur_sigma=0.5, motion_blur_substeps=5,
                    occluded_line=1, occluded_frames=tuple(range(at(10), max(at(14), at(10) + 1))),
                    dropped_frame=at(17), corrupt_frame=at(22))
        base.update(changes)
        return cls(**base)


# --------------------------------------------------------------------------------------------
# geometry of the sequence
# --------------------------------------------------------------------------------------------
def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def desired_object_pose(cfg) -> np.ndarray:
    """``T_desired_object`` (4×4): the triangle facing the rig at ``cfg.depth_m``, 0.1 m right of the left camera (in front of the rig midpoint)."""
    return se3.make(np.eye(3), np.array([0.1, 0.0, cfg.depth_m]))


def _T_desired_start(cfg) -> np.ndarray:
    c = desired_object_pose(cfg)[:3, 3]
    R0 = so3.from_rotvec_deg(np.array(cfg.start_rotation_deg))
    return se3.make(R0, c - R0 @ c + np.array(cfg.start_offset_m))


def poses(cfg: RecordingConfig, tau) -> np.ndarray:
    """``T_desired_current`` (…, 4, 4) at the (fractional) frame times ``tau`` (frames)."""
    tau = np.asarray(tau, float)
    s = 1.0 - _smoothstep(tau / (cfg.n_frames - 1))
    xi = se3.log(_T_desired_start(cfg))
    return se3.exp(s[..., None] * xi)


def _objects(cfg):
    """The triangle and the occluder bar, both in the object frame."""
    tri = rd.triangle(radius=cfg.side_m / np.sqrt(3.0), rotation_deg=cfg.rotation_deg)
    occ = None
    if cfg.occluded_line is not None:
        P = tri.polygons[0]
        a, b = P[cfg.occluded_line], P[(cfg.occluded_line + 1) % 3]
        u = (b - a) / np.linalg.norm(b - a)
        n = np.array([-u[1], u[0], 0.0])
        m, h, wd = 0.5 * (a + b), 0.25 * np.linalg.norm(b - a), 0.02
        quad = np.array([m - u * h - n * wd, m + u * h - n * wd, m + u * h + n * wd, m - u * h + n * wd])
        occ = rd.PlanarObject((quad + np.array([0, 0, -0.05]),), name="occluder")
    return tri, occ


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------
def _texture(cfg, rng):
    """A (N, N) float texture of the background plane and its metres per texel."""
    n, size_m = 1536, 3.0
    coarse = rng.normal(0.0, 1.0, (48, 48))
    blobs = cv2.resize(coarse, (n, n), interpolation=cv2.INTER_CUBIC)
    blobs /= max(np.abs(blobs).max(), 1e-9)
    ij = np.arange(n) * (size_m / n)
    checker = ((np.floor(ij / 0.12)[:, None] + np.floor(ij / 0.12)[None, :]) % 2) * 2 - 1
    tex = cfg.background + 0.5 * cfg.texture_contrast * (0.75 * blobs + 0.25 * checker)
    return tex.astype(np.float32), size_m / n


def _background(cfg, cam: Camera, T_cur_des, tex, m_per_texel):
    """The textured plane (in the desired frame at ``depth + gap``, centred on the object) in ``cam``."""
    n = tex.shape[0]
    c = desired_object_pose(cfg)[:3, 3] + np.array([0.0, 0.0, cfg.background_gap_m])
    o = c - np.array([0.5, 0.5, 0.0]) * n * m_per_texel
    R_cd, t_cd = se3.split(T_cur_des)
    R = cam.R @ R_cd
    t = cam.R @ (R_cd @ o + t_cd) + cam.t
    H = cam.K @ np.column_stack([R[:, 0] * m_per_texel, R[:, 1] * m_per_texel, t])
    return cv2.warpPerspective(tex, H, (cam.width, cam.height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE).astype(float)


def _compose(cfg, cam, T_des_cur, tri, occ, tex, gain_k, occluded):
    T_cur_des = se3.inverse(T_des_cur)
    T_cur_obj = T_cur_des @ desired_object_pose(cfg)
    tri_c = tri.transformed(T=T_cur_obj)
    cov = rd.render(cam, tri_c, foreground=1.0, background=0.0, dtype=np.float64)
    img = (_background(cfg, cam, T_cur_des, *tex) if tex is not None else np.full(cov.image.shape, cfg.background))
    img = img * (1.0 - cov.image) + cfg.foreground * cov.image
    if occluded:
        oc = rd.render(cam, occ.transformed(T=T_cur_obj), foreground=1.0, background=0.0, dtype=np.float64).image
        img = img * (1.0 - oc) + 0.5 * cfg.background * oc
    return img * gain_k, cov


def _pair_renderer(cfg, tri):
    """The renderer of both images for ``cfg.renderer`` other than ``"software"``: a class registered
    in the entry-point group :data:`RENDERERS_GROUP` (``"mujoco"``:
    :class:`stereovs.robot.mujoco_recording.MujocoPair`), built as ``cls(cfg, tri)``; called with
    ``T_des_cur`` it returns the two float images, and ``close()`` releases it."""
    from importlib.metadata import entry_points

    eps = {ep.name: ep for ep in entry_points(group=RENDERERS_GROUP)}
    if cfg.renderer not in eps:
        raise ConfigError(f"recording: renderer: {cfg.renderer!r} is not installed (entry points of "
                          f"{RENDERERS_GROUP}: {', '.join(sorted(eps)) or 'none'})")
    try:
        cls = eps[cfg.renderer].load()
    except ImportError as exc:
        raise ConfigError(f"recording: renderer: {cfg.renderer!r} is not available in this installation ({exc})") from None
    return cls(cfg, tri)


def _frame_images(cfg, rig, k, tri, occ, tex, rng, mj=None):
    """The two uint8 images of frame ``k`` (fractional ``k`` allowed) and the object's views at
    ``k``; ``mj`` (:func:`_pair_renderer`) renders the images instead of the software renderer."""
    m = int(cfg.motion_blur_substeps)
    taus = [k] if m == 1 else k + cfg.shutter * (np.arange(m) / (m - 1) - 0.5)
    taus = np.clip(taus, 0, cfg.n_frames - 1)
    gain = 1.0 + (cfg.gain_end - 1.0) * (k / (cfg.n_frames - 1))
    occluded = occ is not None and int(round(k)) in cfg.occluded_frames
    out, views = [], []
    if mj is not None:
        sums = [sum(imgs) / len(taus) for imgs in zip(*(mj(poses(cfg, tau)) for tau in taus))]
    for i, cam in enumerate(rig.cameras):
        if mj is not None:
            acc = sums[i] * gain
        else:
            acc = 0.0
            for tau in taus:
                img, _ = _compose(cfg, cam, poses(cfg, tau), tri, occ, tex, gain, occluded)
                acc = acc + img
            acc = acc / len(taus)
        _, view = _compose(cfg, cam, poses(cfg, k), tri, occ, None, gain, False)
        if cfg.blur_sigma > 0:
            ks = 2 * int(np.ceil(4.0 * cfg.blur_sigma)) + 1
            acc = cv2.GaussianBlur(acc, (ks, ks), cfg.blur_sigma, borderType=cv2.BORDER_REPLICATE)
        if cfg.noise_sigma > 0:
            acc = acc + rng.normal(0.0, cfg.noise_sigma, acc.shape)
        out.append(np.clip(np.rint(acc), 0, 255).astype(np.uint8))
        views.append(view)
    return out, views, gain, occluded


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of a recording (arrays over frames; the rig frame is the left camera's).

    ``T_desired_current`` (n, 4, 4); ``v``, ``w`` (n, 3, 3) the triangle's edge lines in the
    current rig frame; ``lines_left``/``lines_right`` (n, 3, 3) their oriented image lines,
    ``segments_left``/``segments_right`` (n, 3, 2, 2); ``occluded`` (n, 3) bool;
    ``flagged`` (n,) bool (dropped or corrupt in the folder and the bags), ``black`` the
    frames written black in the videos; ``taught_v``, ``taught_w`` (3, 3) at the desired view.
    """

    time_s: np.ndarray
    T_desired_current: np.ndarray
    v: np.ndarray
    w: np.ndarray
    lines_left: np.ndarray
    lines_right: np.ndarray
    segments_left: np.ndarray
    segments_right: np.ndarray
    occluded: np.ndarray
    flagged: np.ndarray
    black: np.ndarray
    taught_v: np.ndarray
    taught_w: np.ndarray
    rig: StereoRig
    config: RecordingConfig
    files: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        arr = {k: getattr(self, k).tolist() for k in ("time_s", "T_desired_current", "v", "w", "lines_left", "lines_right",
                                                       "segments_left", "segments_right", "occluded", "flagged", "black",
                                                       "taught_v", "taught_w")}
        return {
            "format": "stereovs-recording-1",
            "rig_frame": "left camera; T_left_mid = translation (+0.1, 0, 0) from the thesis rig (origin midway)",
            "T_left_mid": T_LEFT_MID.tolist(),
            "T_desired_object": desired_object_pose(self.config).tolist(),
            "K": self.rig.left.K.tolist(), "baseline_m": self.rig.baseline,
            "T_right_left": se3.make(self.rig.right.R, self.rig.right.t).tolist(),
            "image_size": [self.rig.left.width, self.rig.left.height],
            "config": asdict(self.config),
            "files": self.files,
            **arr,
        }


@dataclass(frozen=True, eq=False)
class Recording:
    """Generated images ``left``/``right`` (n, H, W) uint8, the taught view and the truth."""

    left: np.ndarray
    right: np.ndarray
    taught_left: np.ndarray
    taught_right: np.ndarray
    truth: Truth

    def write(self, out, formats=_FORMATS, *, video_codec: str = "ffv1") -> Truth:
        """Write the recording to the directory ``out`` (created; existing recording files are
        replaced) in ``formats`` (subset of folder, video, bag, mcap); returns the truth with
        its ``files`` (paths relative to ``out``), also written as ``out/truth.json``."""
        out = Path(out)
        unknown = set(formats) - set(_FORMATS)
        if unknown:
            raise ConfigError(f"recording: unknown format(s) {sorted(unknown)} (use {', '.join(_FORMATS)})")
        if video_codec not in VIDEO_CODECS:
            raise ConfigError(f"recording: unknown video codec {video_codec!r} (use {', '.join(VIDEO_CODECS)})")
        out.mkdir(parents=True, exist_ok=True)
        cfg, rig = self.truth.config, self.truth.rig
        files = {"truth": "truth.json"}
        _write_calibration_files(out, rig, files)
        _write_folder(out / "taught", self.taught_left, self.taught_right, None, None)
        files["taught"] = "taught"
        if "folder" in formats:
            _write_folder(out, self.left, self.right, cfg.dropped_frame, cfg.corrupt_frame)
            files["folder"] = "."
        if "video" in formats:
            files["videos"] = _write_videos(out, self.left, self.right, self.truth.black, cfg.fps, video_codec)
        for fmt in ("bag", "mcap"):
            if fmt in formats:
                files[fmt] = _write_bag(out / fmt, self, fmt)
        truth = replace(self.truth, files=files)
        (out / "truth.json").write_text(jsonio.dumps(truth.to_json(), indent=1))  # strict JSON
        return truth


def generate(config: RecordingConfig | None = None) -> Recording:
    """Render the sequence of ``config`` (default :class:`RecordingConfig`) in memory."""
    cfg = RecordingConfig() if config is None else config
    rig = recording_rig()
    rng = np.random.default_rng(cfg.seed)
    tri, occ = _objects(cfg)
    tex = _texture(cfg, np.random.default_rng([cfg.seed, 1])) if cfg.texture else None
    n = cfg.n_frames
    L, R, views, occl = [], [], [], []
    mj = _pair_renderer(cfg, tri) if cfg.renderer != "software" else None
    try:
        for k in range(n):
            (l, r), vw, _, o = _frame_images(cfg, rig, k, tri, occ, tex, rng, mj)
            L.append(l)
            R.append(r)
            views.append(vw)
            occl.append(o)
        _check_visible(cfg, views)
        still = replace(cfg, motion_blur_substeps=1, gain_end=1.0, occluded_line=None, occluded_frames=())
        taught = [_frame_images(still, rig, n - 1, tri, None, tex, rng, mj)[0] for _ in range(cfg.taught_frames)]
    finally:
        if mj is not None:
            mj.close()
    T = poses(cfg, np.arange(n))
    edges = np.array([vw[0].edges3d for vw in views])  # (n, 3, 2, 3) in the current rig frame
    v, w = plucker.from_points(edges[:, :, 0], edges[:, :, 1])
    occluded = np.zeros((n, 3), bool)
    if cfg.occluded_line is not None:
        occluded[np.array(occl), cfg.occluded_line] = True
    flagged = np.zeros(n, bool)
    for k in (cfg.dropped_frame, cfg.corrupt_frame):
        if k is not None:
            flagged[k] = True
    truth = Truth(
        time_s=np.arange(n) / cfg.fps, T_desired_current=T, v=v, w=w,
        lines_left=np.array([vw[0].lines for vw in views]), lines_right=np.array([vw[1].lines for vw in views]),
        segments_left=np.array([vw[0].segments for vw in views]), segments_right=np.array([vw[1].segments for vw in views]),
        occluded=occluded, flagged=flagged, black=flagged.copy(), taught_v=v[-1], taught_w=w[-1], rig=rig, config=cfg,
    )
    return Recording(np.array(L), np.array(R), np.array([t[0] for t in taught]), np.array([t[1] for t in taught]), truth)


def _check_visible(cfg, views, margin_px: float = 8.0):
    for k, vw in enumerate(views):
        for view, cam in zip(vw, ("left", "right")):
            s = view.segments.reshape(-1, 2)
            if len(view.lines) != 3 or np.any(s < margin_px) or np.any(s[:, 0] > 600 - 1 - margin_px) or np.any(s[:, 1] > 400 - 1 - margin_px):
                raise ConfigError(f"recording: the triangle leaves the {cam} image at frame {k}: reduce start_rotation_deg "
                                  f"{cfg.start_rotation_deg} or start_offset_m {cfg.start_offset_m}")


def write_recording(out, config: RecordingConfig | None = None, formats=_FORMATS, *, video_codec: str = "ffv1") -> Truth:
    """:func:`generate` then :meth:`Recording.write`."""
    return generate(config).write(out, formats, video_codec=video_codec)


# --------------------------------------------------------------------------------------------
# writers
# --------------------------------------------------------------------------------------------
def _write_calibration_files(out: Path, rig: StereoRig, files: dict):
    from stereovs.vision import calibration as cal

    cal.write_opencv_stereo(out / "calibration.yaml", rig)
    files["calibration_opencv"] = "calibration.yaml"
    cal.write_ros_pair(out / "left.yaml", out / "right.yaml", rig, version=1)
    files["calibration_ros1"] = ["left.yaml", "right.yaml"]
    cal.write_ros_pair(out / "left_ros2.yaml", out / "right_ros2.yaml", rig, version=2)
    files["calibration_ros2"] = ["left_ros2.yaml", "right_ros2.yaml"]


def _write_folder(out: Path, L, R, dropped, corrupt):
    for side, imgs in (("left", L), ("right", R)):
        d = out / side
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        for k, img in enumerate(imgs):
            if side == "left" and k == dropped:
                continue
            f = d / f"{k:06d}.png"
            if not cv2.imwrite(str(f), img):  # pragma: no cover - disk errors
                raise ConfigError(f"{f}: cannot write the image")
            if side == "right" and k == corrupt:
                data = f.read_bytes()
                f.write_bytes(data[: len(data) // 3])


def _write_videos(out: Path, L, R, black, fps, codec):
    fourcc, suffix = VIDEO_CODECS[codec]
    names = []
    for side, imgs in (("left", L), ("right", R)):
        f = out / f"{side}{suffix}"
        if f.exists():
            f.unlink()
        h, w = imgs.shape[1:3]
        vw = cv2.VideoWriter(str(f), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h), isColor=False)
        if not vw.isOpened():  # pragma: no cover - depends on the OpenCV build
            raise ConfigError(f"{f}: OpenCV cannot write {fourcc} video in this build")
        for k, img in enumerate(imgs):
            vw.write(np.zeros_like(img) if black[k] else img)
        vw.release()
        names.append(f.name)
    return names


def _write_bag(path: Path, rec: Recording, fmt: str) -> str:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image, Info, Header, Time, Roi = (ts.types[n] for n in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo",
                                                           "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                                                           "sensor_msgs/msg/RegionOfInterest"))
    cfg, rig = rec.truth.config, rec.truth.rig
    if path.exists():
        shutil.rmtree(path)
    plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
    t0_ns = 1_700_000_000 * 10**9
    with Writer(path, version=8, storage_plugin=plugin) as wr:
        conns = {t: wr.add_connection(t, m, typestore=ts) for t, m in (
            (LEFT_TOPIC, Image.__msgtype__), (RIGHT_TOPIC, Image.__msgtype__),
            (LEFT_INFO, Info.__msgtype__), (RIGHT_INFO, Info.__msgtype__))}
        for k in range(cfg.n_frames):
            ns = t0_ns + int(round(k * 1e9 / cfg.fps))
            stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
            for side, img, topic, itopic, cam in (("left", rec.left[k], LEFT_TOPIC, LEFT_INFO, rig.left),
                                                  ("right", rec.right[k], RIGHT_TOPIC, RIGHT_INFO, rig.right)):
                hdr = Header(stamp=stamp, frame_id=f"stereo_{side}")
                P = cam.K @ np.column_stack([np.eye(3), cam.t])
                info = Info(header=hdr, height=cam.height, width=cam.width, distortion_model="plumb_bob",
                            d=np.zeros(5), k=cam.K.reshape(-1).astype(float), r=np.eye(3).reshape(-1),
                            p=P.reshape(-1).astype(float), binning_x=0, binning_y=0,
                            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
                wr.write(conns[itopic], ns, ts.serialize_cdr(info, Info.__msgtype__))
                if side == "left" and k == cfg.dropped_frame:
                    continue
                data = img.reshape(-1)
                if side == "right" and k == cfg.corrupt_frame:
                    data = data[: data.size // 3]
                msg = Image(header=hdr, height=img.shape[0], width=img.shape[1], encoding="mono8", is_bigendian=0,
                            step=img.shape[1], data=np.ascontiguousarray(data, np.uint8))
                wr.write(conns[topic], ns, ts.serialize_cdr(msg, Image.__msgtype__))
    if fmt == "mcap":
        return str(next(path.glob("*.mcap")).relative_to(path.parent))
    return path.name


def load_truth(path) -> Truth:
    """Read ``truth.json`` (or the recording directory holding it) back as a :class:`Truth`."""
    p = Path(path)
    p = p / "truth.json" if p.is_dir() else p
    if not p.is_file():
        raise ConfigError(f"{p}: recording truth not found")
    try:
        d = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot parse JSON ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != "stereovs-recording-1":
        raise ConfigError(f"{p}: key 'format': not a stereovs recording truth file")
    cfg = RecordingConfig(**d["config"])
    a = {k: np.asarray(d[k], bool if k in ("occluded", "flagged", "black") else float)
         for k in ("time_s", "T_desired_current", "v", "w", "lines_left", "lines_right", "segments_left",
                   "segments_right", "occluded", "flagged", "black", "taught_v", "taught_w")}
    return Truth(**a, rig=recording_rig(), config=cfg, files=d.get("files", {}))


def line_accuracy(source, truth: Truth) -> dict:
    """Line accuracy of the images a source decodes: each good frame's triangle edges are
    measured by the sub-pixel tracker (:func:`stereovs.vision.track.track_lines`) started
    from the true segments, in both images, and compared with the true image lines.

    Skipped: flagged frames, frames written black, occluded edges. Returns ``frames`` (frames
    measured), ``lines`` (line measurements), ``lost`` (lines the tracker lost) and the
    median / RMS / max of the offset (px, at the true segment's mid-point) and the angle (deg).
    """
    from stereovs.vision.detect import to_gray
    from stereovs.vision.track import track_lines

    offs, angs, lost, frames = [], [], 0, 0
    for f in source:
        k = f.index
        if k >= len(truth.time_s) or not f.ok or truth.black[k] or truth.flagged[k]:
            continue
        keep = ~truth.occluded[k]
        segs = np.concatenate([truth.segments_left[k][keep], truth.segments_right[k][keep]])
        gt = np.concatenate([truth.lines_left[k][keep], truth.lines_right[k][keep]])
        idx = np.repeat([0, 1], int(keep.sum()))
        m = track_lines([to_gray(f.left), to_gray(f.right)], segs, image_index=idx)
        ok = ~m.lost
        lost += int(np.count_nonzero(m.lost))
        mid = segs[ok].mean(1)
        lines = m.lines[ok]
        offs.append(np.abs(np.einsum("nk,nk->n", mid, lines[:, :2]) + lines[:, 2]))
        cosang = np.abs(np.einsum("nk,nk->n", lines[:, :2], gt[ok, :2]))
        angs.append(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
        frames += 1
    off = np.concatenate(offs) if offs else np.zeros(0)
    ang = np.concatenate(angs) if angs else np.zeros(0)

    def stats(x, name):
        if x.size == 0:
            return {f"{name}_median": float("nan"), f"{name}_rms": float("nan"), f"{name}_max": float("nan")}
        return {f"{name}_median": float(np.median(x)), f"{name}_rms": float(np.sqrt(np.mean(x * x))), f"{name}_max": float(x.max())}

    return {"frames": frames, "lines": int(off.size), "lost": lost, **stats(off, "offset_px"), **stats(ang, "angle_deg")}
