"""Stereo calibration files → :class:`StereoRig` plus lens distortion.

Rig frame: **the left camera's frame** (left ``R = I``, ``t = 0``); the right camera has
``X_right = R X_left + T``. (The thesis rig of :meth:`StereoRig.thesis` puts its origin
midway between the centres instead; a calibrated rig does not.) Units: metres, after
multiplying the file's translation by ``translation_scale`` (OpenCV calibrations are in
the units of the calibration target, often millimetres: pass ``1e-3`` then).

Formats:

* **OpenCV stereo YAML/XML** written by ``cv::FileStorage`` (``%YAML:1.0``, ``!!opencv-matrix``
  nodes with ``rows``, ``cols``, ``dt``, ``data``): keys ``K1 D1 K2 D2 R T`` (also ``M1/M2``,
  ``cameraMatrix1/2``, ``distCoeffs1/2``) and the image size as ``image_width`` +
  ``image_height``, ``imageSize`` / ``image_size`` (``[w, h]``), or ``width`` + ``height``.
  ``R, T`` map camera 1 (left) to camera 2 (right): ``X2 = R X1 + T``. Read with
  ``cv2.FileStorage``.
* **ROS camera_info YAML pair** (``camera_calibration`` output, one file per camera):
  ``image_width``, ``image_height``, ``camera_matrix``, ``distortion_model``,
  ``distortion_coefficients``, ``rectification_matrix`` (``R_i``: raw camera → rectified
  frame) and ``projection_matrix`` ``P_i = K'_i [I | t'_i]`` with the right ``P[0,3] = −fx'·B``.
  Both rectified frames are parallel, so ``X_right = R_rᵀ (R_l X_left + t'_r − t'_l)`` with
  ``t'_i = K'_i⁻¹ P_i[:, 3]``. The cameras are the raw ones (``camera_matrix``,
  distortion kept), so lines are measured in raw images and their points undistorted.
  Read with PyYAML.
* **ROS 2 CameraInfo dumps** (``ros2 topic echo --once /camera/camera_info > left.yaml``, one
  file per camera, or the messages of a bag): ``width``, ``height``, ``distortion_model``,
  ``d``, ``k`` (9 values, row-major), ``r`` (9), ``p`` (12) and a ``header`` (ignored); the
  same geometry as the ROS 1 file (``k`` = ``camera_matrix``, ``r`` =
  ``rectification_matrix``, ``p`` = ``projection_matrix``).

Writers: :func:`write_opencv_stereo` and :func:`write_ros_pair` (ROS 1 ``camera_calibration``
or ROS 2 dumps). The ROS files describe rectified cameras: the writer computes ``R_i``, ``P_i``
by Bouguet's construction (that of ``cv2.stereoRectify``, ``CALIB_ZERO_DISPARITY``), so that
the reader above recovers the rig's ``R, T`` (``R_r R = R_l``, ``R_r T = (T'_x, 0, 0)``); the
rectified ``K'`` ignores distortion (only ``R_i`` and ``t'_i`` matter to the reader). OpenCV files have no model name: a fisheye calibration written there is read
back as ``plumb_bob``; use the ROS formats for fisheye lenses.

Units: a baseline above :data:`MAX_BASELINE_M` (5 m) is taken for millimetres and refused with
a ConfigError naming the key (``T``, ``projection_matrix``, ``p``) and the fix
(``translation_scale = 0.001``, ``--translation-scale 0.001`` on the command line).

Distortion is kept beside each camera in :class:`LensModel` (``Camera`` has no
distortion field); :meth:`LensModel.undistort` maps raw pixels to ideal pinhole pixels with
``cv2.undistortPoints(P=K)`` and :meth:`LensModel.distort` back. Every bad file raises a
ConfigError naming the file and the key.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import so3
from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import StereoRig

__all__ = ["LensModel", "StereoCalibration", "MAX_BASELINE_M", "load_opencv_stereo", "load_ros_pair", "load_calibration",
           "calibration_from_camera_info", "write_opencv_stereo", "write_ros_pair", "calibration_format"]

_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
#: Longest plausible baseline (m); a longer one is taken for a calibration in millimetres.
MAX_BASELINE_M = 5.0


def _check_scale(where, translation_scale) -> float:
    try:
        s = float(translation_scale)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: translation_scale must be a number > 0, got {translation_scale!r}") from None
    if not np.isfinite(s) or s <= 0:
        raise ConfigError(f"{where}: translation_scale must be finite and > 0, got {translation_scale!r}")
    return s


def _check_baseline(where, key, T, scale):
    B = float(np.linalg.norm(T))
    if B > MAX_BASELINE_M:
        raise ConfigError(
            f"{where}: key {key!r}: baseline {B:g} m (translation_scale {scale:g}) is over {MAX_BASELINE_M:g} m, so the "
            f"translation is probably in millimetres: pass --translation-scale 0.001 (translation_scale=0.001)")


@dataclass(frozen=True, eq=False)
class LensModel:
    """Distortion of one camera: ``model`` in ``plumb_bob`` / ``rational_polynomial``
    (OpenCV ``k1 k2 p1 p2 [k3 [k4 k5 k6]]``) or ``equidistant`` (fisheye ``k1..k4``)."""

    K: np.ndarray
    dist: np.ndarray
    model: str = "plumb_bob"

    @property
    def is_identity(self) -> bool:
        return not np.any(self.dist)

    def undistort(self, px) -> np.ndarray:
        """Raw pixels ``(..., 2)`` → undistorted (ideal pinhole) pixels with the same ``K``."""
        px = np.asarray(px, float)
        if self.is_identity or px.size == 0:
            return px.copy()
        flat = px.reshape(-1, 1, 2)
        fin = np.all(np.isfinite(flat[:, 0]), -1)
        out = np.full_like(flat, np.nan)
        if np.any(fin):
            src = np.ascontiguousarray(flat[fin])
            if self.model == "equidistant":
                u = cv2.fisheye.undistortPoints(src, self.K, self.dist[:4].reshape(4, 1), P=self.K)
            else:
                u = cv2.undistortPoints(src, self.K, self.dist, P=self.K)
            out[fin] = u
        return out.reshape(px.shape)

    def distort(self, px) -> np.ndarray:
        """Ideal pinhole pixels ``(..., 2)`` → raw (distorted) pixels."""
        px = np.asarray(px, float)
        if self.is_identity or px.size == 0:
            return px.copy()
        flat = px.reshape(-1, 2)
        n = np.column_stack([flat, np.ones(len(flat))]) @ np.linalg.inv(self.K).T
        obj = np.ascontiguousarray(n.reshape(-1, 1, 3))
        z = np.zeros(3)
        if self.model == "equidistant":
            d, _ = cv2.fisheye.projectPoints(obj, z, z, self.K, self.dist[:4].reshape(4, 1))
        else:
            d, _ = cv2.projectPoints(obj, z, z, self.K, self.dist)
        return d.reshape(px.shape)


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A calibrated rig (origin at the left camera) with the two lens models and its source file(s)."""

    rig: StereoRig
    left_lens: LensModel
    right_lens: LensModel
    source: str = ""

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels (both cameras)."""
        return (self.rig.left.width, self.rig.left.height)

    @property
    def lenses(self) -> tuple[LensModel, LensModel]:
        return (self.left_lens, self.right_lens)


# --------------------------------------------------------------------------------------------
# OpenCV FileStorage
# --------------------------------------------------------------------------------------------
_ALIASES = {
    "K1": ("K1", "M1", "cameraMatrix1", "camera_matrix_1", "left_camera_matrix"),
    "D1": ("D1", "distCoeffs1", "dist_coeffs_1", "left_distortion"),
    "K2": ("K2", "M2", "cameraMatrix2", "camera_matrix_2", "right_camera_matrix"),
    "D2": ("D2", "distCoeffs2", "dist_coeffs_2", "right_distortion"),
    "R": ("R", "rotation"),
    "T": ("T", "translation"),
}


def _fs_node(fs, path, key, required=True):
    for k in _ALIASES.get(key, (key,)):
        node = fs.getNode(k)
        if not node.empty() and not node.isNone():
            return k, node
    if required:
        names = "/".join(_ALIASES.get(key, (key,)))
        raise ConfigError(f"{path}: missing key {key!r} (accepted spellings: {names})")
    return None, None


def _fs_values(node):
    """Numbers of an ``!!opencv-matrix`` node or of a plain sequence (None otherwise)."""
    if node.isSeq():
        items = [node.at(i) for i in range(node.size())]
        if not all(it.isInt() or it.isReal() for it in items):
            return None
        return np.array([it.real() for it in items], float)
    if node.isMap():
        try:
            m = node.mat()
        except cv2.error:
            return None
        return None if m is None else np.asarray(m, float)
    return None


def _fs_matrix(fs, path, key, shape=None, lengths=None):
    name, node = _fs_node(fs, path, key)
    m = _fs_values(node)
    if m is None:
        raise ConfigError(f"{path}: key {name!r} is not a matrix (expected !!opencv-matrix or a list)")
    m = np.asarray(m, float)
    if shape is not None:
        if m.size != int(np.prod(shape)):
            raise ConfigError(f"{path}: key {name!r} must have {int(np.prod(shape))} values {shape}, got shape {m.shape}")
        m = m.reshape(shape)
    if lengths is not None:
        m = m.reshape(-1)
        if m.size not in lengths:
            raise ConfigError(f"{path}: key {name!r} must have {'/'.join(map(str, lengths))} coefficients, got {m.size}")
    if not np.all(np.isfinite(m)):
        raise ConfigError(f"{path}: key {name!r} contains NaN or infinite values")
    return m


def _fs_size(fs, path):
    def num(key):
        n = fs.getNode(key)
        if n.empty() or n.isNone():
            return None
        if not (n.isInt() or n.isReal()):
            raise ConfigError(f"{path}: key {key!r} must be a number, got a non-numeric node")
        return n.real()

    for wk, hk in (("image_width", "image_height"), ("width", "height"), ("imageWidth", "imageHeight")):
        w, h = num(wk), num(hk)
        if w is not None or h is not None:
            if w is None or h is None:
                raise ConfigError(f"{path}: key {(hk if h is None else wk)!r} missing (image size needs both)")
            return _check_size(path, f"{wk}/{hk}", w, h)
    for key in ("imageSize", "image_size", "ImageSize", "size"):
        n = fs.getNode(key)
        if n.empty() or n.isNone():
            continue
        vals = _fs_values(n)
        if vals is None:
            raise ConfigError(f"{path}: key {key!r} must be [width, height]")
        vals = vals.reshape(-1)
        if vals.size != 2:
            raise ConfigError(f"{path}: key {key!r} must be [width, height], got {vals.tolist()}")
        return _check_size(path, key, vals[0], vals[1])
    raise ConfigError(f"{path}: missing image size (keys image_width/image_height, imageSize or width/height)")


def _check_size(path, key, w, h):
    keys = key.split("/") if "/" in key else [key, key]
    for k, v in zip(keys, (w, h)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ConfigError(f"{path}: key {k!r} must be a positive integer, got {type(v).__name__} {v!r}")
    if not (np.isfinite(w) and np.isfinite(h) and float(w).is_integer() and float(h).is_integer() and w > 0 and h > 0):
        raise ConfigError(f"{path}: key {key!r}: image size must be positive integers, got {w}×{h}")
    return int(w), int(h)


def _make_calibration(path, K1, D1, K2, D2, R, T, size, models=("plumb_bob", "plumb_bob"), keys=("K1", "K2", "R")):
    if not so3.is_rotation(R, 1e-5):
        raise ConfigError(f"{path}: key {keys[2]!r} is not a rotation matrix (orthonormal, det +1): {R.tolist()}")
    # re-orthonormalise (files store ~7 digits)
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    w, h = size
    try:
        left = Camera(K1, np.eye(3), np.zeros(3), w, h, "left")
    except StereovsError as exc:
        raise ConfigError(f"{path}: key {keys[0]!r}: {exc}") from None
    try:
        right = Camera(K2, R, T, w, h, "right")
    except StereovsError as exc:
        raise ConfigError(f"{path}: key {keys[1]!r}: {exc}") from None
    if np.linalg.norm(T) <= 0:
        raise ConfigError(f"{path}: key 'T': zero baseline")
    for lens_key, D in zip(("D1", "D2"), (D1, D2)):
        if not np.all(np.isfinite(D)):
            raise ConfigError(f"{path}: key {lens_key!r}: distortion contains NaN or infinite values")
    return StereoCalibration(StereoRig(left, right), LensModel(left.K, D1, models[0]), LensModel(right.K, D2, models[1]), str(path))


def load_opencv_stereo(path, translation_scale: float = 1.0) -> StereoCalibration:
    """Read an OpenCV ``FileStorage`` stereo calibration (YAML or XML); see the module doc."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: calibration file not found")
    scale = _check_scale(path, translation_scale)
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        cause = exc.__cause__ or exc
        msg = str(cause).strip().splitlines()[-1] if str(cause).strip() else "parse error"
        raise ConfigError(f"{path}: cannot parse as OpenCV FileStorage YAML/XML ({msg})") from None
    try:
        if not fs.isOpened():
            raise ConfigError(f"{path}: cannot open as OpenCV FileStorage YAML/XML")
        K1 = _fs_matrix(fs, p, "K1", (3, 3))
        D1 = _fs_matrix(fs, p, "D1", lengths=(0, 4, 5, 8, 12, 14))
        K2 = _fs_matrix(fs, p, "K2", (3, 3))
        D2 = _fs_matrix(fs, p, "D2", lengths=(0, 4, 5, 8, 12, 14))
        R = _fs_matrix(fs, p, "R", (3, 3))
        T = _fs_matrix(fs, p, "T", (3,)) * scale
        size = _fs_size(fs, p)
    finally:
        fs.release()
    _check_baseline(p, "T", T, scale)
    return _make_calibration(p, K1, D1, K2, D2, R, T, size)


def write_opencv_stereo(path, calib_or_rig, dist_left=None, dist_right=None) -> None:
    """Write a rig (origin at its left camera, or any rig: the relative pose is used) as OpenCV YAML."""
    if isinstance(calib_or_rig, StereoCalibration):
        rig = calib_or_rig.rig
        dist_left = calib_or_rig.left_lens.dist if dist_left is None else dist_left
        dist_right = calib_or_rig.right_lens.dist if dist_right is None else dist_right
    else:
        rig = calib_or_rig
    L, Rc = rig.left, rig.right
    Rrel = Rc.R @ L.R.T
    Trel = Rc.t - Rrel @ L.t
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(L.width))
    fs.write("image_height", int(L.height))
    fs.write("K1", L.K)
    fs.write("D1", np.asarray(np.zeros(5) if dist_left is None else dist_left, float).reshape(1, -1))
    fs.write("K2", Rc.K)
    fs.write("D2", np.asarray(np.zeros(5) if dist_right is None else dist_right, float).reshape(1, -1))
    fs.write("R", Rrel)
    fs.write("T", Trel.reshape(3, 1))
    fs.release()


# --------------------------------------------------------------------------------------------
# ROS camera_info
# --------------------------------------------------------------------------------------------
def _ros_load(path):
    try:
        import yaml
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigError(f"{path}: reading ROS camera_info YAML needs PyYAML (pip install pyyaml)") from None
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: calibration file not found")
    try:
        docs = [d for d in yaml.safe_load_all(p.read_text()) if d is not None]  # `ros2 topic echo` ends with ---
        data = docs[0] if docs else None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot parse YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a YAML mapping (ROS camera_info), got {type(data).__name__}")
    return data


def _ros_matrix(path, data, key, shape):
    if key not in data:
        raise ConfigError(f"{path}: missing key {key!r}")
    node = data[key]
    if not isinstance(node, dict) or "data" not in node:
        raise ConfigError(f"{path}: key {key!r} must be a mapping with rows, cols, data")
    try:
        vals = np.asarray(node["data"], float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: key {key!r}.data must be a list of numbers") from None
    rows, cols = node.get("rows"), node.get("cols")
    if shape is None:
        if not np.all(np.isfinite(vals)):
            raise ConfigError(f"{path}: key {key!r} contains NaN or infinite values")
        return vals
    if vals.size != shape[0] * shape[1] or (rows is not None and (rows, cols) != shape):
        raise ConfigError(f"{path}: key {key!r} must be {shape[0]}×{shape[1]}, got rows={rows}, cols={cols}, {vals.size} values")
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{path}: key {key!r} contains NaN or infinite values")
    return vals.reshape(shape)


_ROS1_KEYS = {"width": "image_width", "height": "image_height", "k": "camera_matrix", "d": "distortion_coefficients",
              "r": "rectification_matrix", "p": "projection_matrix"}
_ROS2_KEYS = {k: k for k in _ROS1_KEYS}


def _ros2_vector(path, d, key, n):
    """A flat ROS 2 array field (``k``, ``d``, ``r``, ``p``) with ``n`` values (None: any count)."""
    if key not in d:
        raise ConfigError(f"{path}: missing key {key!r}")
    try:
        vals = np.asarray(d[key], float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: key {key!r} must be a list of numbers") from None
    if n is not None and vals.size != n:
        raise ConfigError(f"{path}: key {key!r} must have {n} values, got {vals.size}")
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{path}: key {key!r} contains NaN or infinite values")
    return vals


def _ros_geometry(path, d, size, K, D, Rr, P, keys):
    """Checks shared by ROS 1 and ROS 2: ``(size, K, D, model, R_rect, t'_rect)``."""
    model = d.get("distortion_model", "plumb_bob") or "plumb_bob"
    if model not in _MODELS:
        raise ConfigError(f"{path}: key 'distortion_model': unsupported {model!r} (use one of {_MODELS})")
    if model == "equidistant" and D.size != 4:
        raise ConfigError(f"{path}: key {keys['d']!r}: equidistant needs 4 values, got {D.size}")
    if model != "equidistant" and D.size not in (0, 4, 5, 8, 12, 14):
        raise ConfigError(f"{path}: key {keys['d']!r}: {D.size} values is not an OpenCV model")
    if not so3.is_rotation(Rr, 1e-5):
        raise ConfigError(f"{path}: key {keys['r']!r} is not a rotation matrix")
    Kp = P[:, :3]
    if not np.any(P[2]):
        raise ConfigError(f"{path}: key {keys['p']!r}: the last row is zero (expected [0, 0, 1, 0]): no projection")
    if Kp[0, 0] <= 0 or Kp[1, 1] <= 0 or Kp[2, 2] <= 0 or np.any(np.abs(Kp[[1, 2, 2], [0, 0, 1]]) > 1e-9 * abs(Kp[0, 0])):
        raise ConfigError(f"{path}: key {keys['p']!r}: the left 3×3 block must be an upper-triangular K' with "
                          f"positive focal lengths and [0, 0, 1] last row, got {Kp.tolist()}")
    tp = np.linalg.solve(Kp, P[:, 3])
    return size, K, D, model, Rr, tp


def _ros2_camera_dict(path, d):
    """One camera of a ROS 2 CameraInfo mapping (a dump or a bag message)."""
    for k in ("width", "height"):
        if k not in d:
            raise ConfigError(f"{path}: missing key {k!r}")
    size = _check_size(path, "width/height", d["width"], d["height"])
    K = _ros2_vector(path, d, "k", 9).reshape(3, 3)
    D = _ros2_vector(path, d, "d", None)
    Rr = _ros2_vector(path, d, "r", 9).reshape(3, 3)
    P = _ros2_vector(path, d, "p", 12).reshape(3, 4)
    if not np.any(Rr):  # an uncalibrated driver leaves r all zero: no rectification
        raise ConfigError(f"{path}: key 'r' is all zero (an uncalibrated camera_info): no rectification, no baseline")
    return _ros_geometry(path, d, size, K, D, Rr, P, _ROS2_KEYS)


def _ros_camera(path):
    d = _ros_load(path)
    if "camera_matrix" not in d and "k" in d:
        return _ros2_camera_dict(path, d), _ROS2_KEYS
    for k in ("image_width", "image_height"):
        if k not in d:
            raise ConfigError(f"{path}: missing key {k!r}")
    size = _check_size(path, "image_width/image_height", d["image_width"], d["image_height"])
    K = _ros_matrix(path, d, "camera_matrix", (3, 3))
    D = _ros_matrix(path, d, "distortion_coefficients", None)
    Rr = _ros_matrix(path, d, "rectification_matrix", (3, 3))
    P = _ros_matrix(path, d, "projection_matrix", (3, 4))
    return _ros_geometry(path, d, size, K, D, Rr, P, _ROS1_KEYS), _ROS1_KEYS


def _ros_stereo(where, right_where, left, right, keys, translation_scale):
    sl, Kl, Dl, ml, Rl, tl = left
    sr, Kr, Dr, mr, Rr, tr = right
    scale = _check_scale(where, translation_scale)
    if sl != sr:
        raise ConfigError(f"{right_where}: key '{keys['width']}/{keys['height']}' {sr} differs from the left camera's {sl}")
    R = Rr.T @ Rl
    T = Rr.T @ (tr - tl) * scale
    if np.linalg.norm(T) <= 0:
        raise ConfigError(f"{right_where}: key {keys['p']!r}: P[0,3] = 0 gives a zero baseline")
    _check_baseline(right_where, keys["p"], T, scale)
    return _make_calibration(where, Kl, Dl, Kr, Dr, R, T, sl, (ml, mr), keys=(keys["k"], keys["k"], keys["r"]))


def load_ros_pair(left_path, right_path, translation_scale: float = 1.0) -> StereoCalibration:
    """Read a pair of ROS ``camera_info`` YAML files (left, right), ROS 1 ``camera_calibration``
    or ROS 2 CameraInfo dumps; see the module doc."""
    left, keys = _ros_camera(left_path)
    right, _ = _ros_camera(right_path)
    return _ros_stereo(f"{left_path} + {right_path}", right_path, left, right, keys, translation_scale)


def calibration_from_camera_info(left: dict, right: dict, source: str = "camera_info",
                                 translation_scale: float = 1.0) -> StereoCalibration:
    """A rig from two ROS 2 CameraInfo mappings (``width``, ``height``, ``distortion_model``,
    ``d``, ``k``, ``r``, ``p``), e.g. the messages of a bag; ``source`` names them in errors."""
    for side, d in (("left", left), ("right", right)):
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: the {side} camera_info must be a mapping, got {type(d).__name__}")
    lc = _ros2_camera_dict(f"{source} (left)", left)
    rc = _ros2_camera_dict(f"{source} (right)", right)
    return _ros_stereo(source, f"{source} (right)", lc, rc, _ROS2_KEYS, translation_scale)


def calibration_format(path) -> str:
    """``"opencv"``, ``"ros1"`` or ``"ros2"``: the format of a calibration file (by its keys)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: calibration file not found")
    data = p.read_bytes()
    head = data[:4096]
    if b"%YAML:1" in head or head.lstrip().startswith(b"<?xml") or b"!!opencv-matrix" in data:
        return "opencv"
    if b"camera_matrix:" in data and b"projection_matrix" in data:
        return "ros1"
    if re.search(rb"(?m)^k:", data) and re.search(rb"(?m)^p:", data):
        return "ros2"
    return "opencv"


def load_calibration(path, right_path=None, translation_scale: float = 1.0) -> StereoCalibration:
    """Load ``path`` as an OpenCV stereo file, or ``(path, right_path)`` as a ROS pair.

    A single ROS file (ROS 1 ``camera_matrix`` + ``projection_matrix``, or ROS 2 ``k`` + ``p``)
    needs its right companion: ConfigError.
    """
    if right_path is not None:
        return load_ros_pair(path, right_path, translation_scale)
    fmt = calibration_format(path)
    if fmt != "opencv":
        raise ConfigError(f"{path}: looks like a {'ROS 1 camera_info' if fmt == 'ros1' else 'ROS 2 CameraInfo'} "
                          f"file: give the right camera's file too")
    return load_opencv_stereo(path, translation_scale)


# --------------------------------------------------------------------------------------------
# ROS writers
# --------------------------------------------------------------------------------------------
def _relative(calib_or_rig, dist_left=None, dist_right=None, models=None):
    """``(rig, R, T, D1, D2, (model1, model2))`` of a calibration or a rig (any origin)."""
    if isinstance(calib_or_rig, StereoCalibration):
        rig = calib_or_rig.rig
        dist_left = calib_or_rig.left_lens.dist if dist_left is None else dist_left
        dist_right = calib_or_rig.right_lens.dist if dist_right is None else dist_right
        models = models or (calib_or_rig.left_lens.model, calib_or_rig.right_lens.model)
    else:
        rig = calib_or_rig
    L, Rc = rig.left, rig.right
    R = Rc.R @ L.R.T
    T = Rc.t - R @ L.t
    D1 = np.asarray(np.zeros(5) if dist_left is None else dist_left, float).reshape(-1)
    D2 = np.asarray(np.zeros(5) if dist_right is None else dist_right, float).reshape(-1)
    return rig, R, T, D1, D2, models or ("plumb_bob", "plumb_bob")


def _rectify(rig, R, T):
    """Rectifying rotations and projections ``(R1, R2, P1, P2)`` (Bouguet's construction, as
    ``cv2.stereoRectify`` with ``CALIB_ZERO_DISPARITY``): each camera turns by half of ``R``
    (``H² = R``, ``R1 = W H``, ``R2 = W Hᵀ`` so that ``R2 R = R1``), then both by ``W`` that
    brings ``R2 T`` onto the x axis; ``P_i = K' [I | t'_i]`` with a common ``K'`` (mean focal
    length and principal point), ``t'_1 = 0``, ``t'_2 = (±|T|, 0, 0)``. Written by hand because
    ``cv2.stereoRectify`` drops rotations below ~1e-4° (measured: 1.7e-6 rad lost at 1e-4°)."""
    H = so3.exp(0.5 * so3.log(R))
    u = H.T @ T / np.linalg.norm(T)
    e = np.array([np.sign(u[0]) or 1.0, 0.0, 0.0])
    axis = np.cross(u, e)
    s = np.linalg.norm(axis)
    W = np.eye(3) if s < 1e-300 else so3.exp(axis / s * np.arctan2(s, float(u @ e)))
    R1, R2 = W @ H, W @ H.T
    K1, K2 = rig.left.K, rig.right.K
    f = 0.25 * (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])
    Kp = np.array([[f, 0.0, 0.5 * (K1[0, 2] + K2[0, 2])], [0.0, f, 0.5 * (K1[1, 2] + K2[1, 2])], [0.0, 0.0, 1.0]])
    P1 = Kp @ np.column_stack([np.eye(3), np.zeros(3)])
    P2 = Kp @ np.column_stack([np.eye(3), R2 @ T * np.array([1.0, 0.0, 0.0])])
    return R1, R2, P1, P2


def _yaml_ros1(name, cam, D, model, Rr, P) -> str:
    def mat(key, M):
        M = np.atleast_2d(np.asarray(M, float))
        data = ", ".join(repr(float(x)) for x in M.reshape(-1))
        return f"{key}:\n  rows: {M.shape[0]}\n  cols: {M.shape[1]}\n  data: [{data}]\n"

    return (f"image_width: {int(cam.width)}\nimage_height: {int(cam.height)}\ncamera_name: {name}\n"
            + mat("camera_matrix", cam.K) + f"distortion_model: {model}\n" + mat("distortion_coefficients", D.reshape(1, -1))
            + mat("rectification_matrix", Rr) + mat("projection_matrix", P))


def _yaml_ros2(name, cam, D, model, Rr, P) -> str:
    def vec(key, M):
        return f"{key}:\n" + "".join(f"- {float(x)!r}\n" for x in np.asarray(M, float).reshape(-1)) if np.size(M) else f"{key}: []\n"

    return ("header:\n  stamp:\n    sec: 0\n    nanosec: 0\n" + f"  frame_id: {name}\n"
            + f"height: {int(cam.height)}\nwidth: {int(cam.width)}\ndistortion_model: {model}\n"
            + vec("d", D) + vec("k", cam.K) + vec("r", Rr) + vec("p", P)
            + "binning_x: 0\nbinning_y: 0\nroi:\n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n"
            + "  do_rectify: false\n---\n")


def write_ros_pair(left_path, right_path, calib_or_rig, *, version: int = 1, dist_left=None, dist_right=None) -> None:
    """Write a rig as two ROS camera_info YAML files: ``version=1`` the ROS 1
    ``camera_calibration`` format, ``version=2`` ROS 2 CameraInfo dumps (``ros2 topic echo``).
    ``R_i``/``P_i`` from :func:`_rectify` (module doc); :func:`load_ros_pair` reads them back."""
    if version not in (1, 2):
        raise ConfigError(f"write_ros_pair: version must be 1 or 2, got {version!r}")
    rig, R, T, D1, D2, models = _relative(calib_or_rig, dist_left, dist_right)
    R1, R2, P1, P2 = _rectify(rig, R, T)
    fmt = _yaml_ros1 if version == 1 else _yaml_ros2
    for path, name, cam, D, model, Rr, P in ((left_path, "left", rig.left, D1, models[0], R1, P1),
                                             (right_path, "right", rig.right, D2, models[1], R2, P2)):
        Path(path).write_text(fmt(name, cam, D, model, Rr, P))
