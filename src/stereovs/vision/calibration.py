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

Distortion is kept beside each camera in :class:`LensModel` (``Camera`` has no
distortion field); :meth:`LensModel.undistort` maps raw pixels to ideal pinhole pixels with
``cv2.undistortPoints(P=K)`` and :meth:`LensModel.distort` back. Every bad file raises a
ConfigError naming the file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import so3
from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import StereoRig

__all__ = ["LensModel", "StereoCalibration", "load_opencv_stereo", "load_ros_pair", "load_calibration", "write_opencv_stereo"]

_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")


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
    if not (float(w).is_integer() and float(h).is_integer() and w > 0 and h > 0):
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
    return StereoCalibration(StereoRig(left, right), LensModel(left.K, D1, models[0]), LensModel(right.K, D2, models[1]), str(path))


def load_opencv_stereo(path, translation_scale: float = 1.0) -> StereoCalibration:
    """Read an OpenCV ``FileStorage`` stereo calibration (YAML or XML); see the module doc."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: calibration file not found")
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
        T = _fs_matrix(fs, p, "T", (3,)) * float(translation_scale)
        size = _fs_size(fs, p)
    finally:
        fs.release()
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
        data = yaml.safe_load(p.read_text())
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
        return vals
    if vals.size != shape[0] * shape[1] or (rows is not None and (rows, cols) != shape):
        raise ConfigError(f"{path}: key {key!r} must be {shape[0]}×{shape[1]}, got rows={rows}, cols={cols}, {vals.size} values")
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{path}: key {key!r} contains NaN or infinite values")
    return vals.reshape(shape)


def _ros_camera(path):
    d = _ros_load(path)
    for k in ("image_width", "image_height"):
        if k not in d:
            raise ConfigError(f"{path}: missing key {k!r}")
    size = _check_size(path, "image_width/image_height", d["image_width"], d["image_height"])
    K = _ros_matrix(path, d, "camera_matrix", (3, 3))
    D = _ros_matrix(path, d, "distortion_coefficients", None)
    model = d.get("distortion_model", "plumb_bob")
    if model not in _MODELS:
        raise ConfigError(f"{path}: key 'distortion_model': unsupported {model!r} (use one of {_MODELS})")
    if model == "equidistant" and D.size != 4:
        raise ConfigError(f"{path}: key 'distortion_coefficients': equidistant needs 4 values, got {D.size}")
    if model != "equidistant" and D.size not in (0, 4, 5, 8, 12, 14):
        raise ConfigError(f"{path}: key 'distortion_coefficients': {D.size} values is not an OpenCV model")
    Rr = _ros_matrix(path, d, "rectification_matrix", (3, 3))
    P = _ros_matrix(path, d, "projection_matrix", (3, 4))
    if not so3.is_rotation(Rr, 1e-5):
        raise ConfigError(f"{path}: key 'rectification_matrix' is not a rotation matrix")
    Kp = P[:, :3]
    if Kp[0, 0] <= 0 or Kp[1, 1] <= 0:
        raise ConfigError(f"{path}: key 'projection_matrix': focal lengths must be > 0")
    tp = np.linalg.solve(Kp, P[:, 3])
    return size, K, D, model, Rr, tp


def load_ros_pair(left_path, right_path, translation_scale: float = 1.0) -> StereoCalibration:
    """Read a pair of ROS ``camera_info`` YAML files (left, right); see the module doc."""
    sl, Kl, Dl, ml, Rl, tl = _ros_camera(left_path)
    sr, Kr, Dr, mr, Rr, tr = _ros_camera(right_path)
    if sl != sr:
        raise ConfigError(f"{right_path}: key 'image_width/image_height' {sr} differs from {left_path} {sl}")
    R = Rr.T @ Rl
    T = Rr.T @ (tr - tl) * float(translation_scale)
    if np.linalg.norm(T) <= 0:
        raise ConfigError(f"{right_path}: key 'projection_matrix': P[0,3] = 0 gives a zero baseline")
    return _make_calibration(f"{left_path} + {right_path}", Kl, Dl, Kr, Dr, R, T, sl, (ml, mr),
                             keys=("camera_matrix", "camera_matrix", "rectification_matrix"))


def load_calibration(path, right_path=None, translation_scale: float = 1.0) -> StereoCalibration:
    """Load ``path`` as an OpenCV stereo file, or ``(path, right_path)`` as a ROS pair.

    A single file with ``camera_matrix`` and ``projection_matrix`` keys is a ROS file and
    needs its right companion: ConfigError.
    """
    if right_path is not None:
        return load_ros_pair(path, right_path, translation_scale)
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: calibration file not found")
    head = p.read_bytes()[:4096]
    if b"camera_matrix:" in head and b"projection_matrix" in p.read_bytes() and b"%YAML:1" not in head:
        raise ConfigError(f"{path}: looks like a ROS camera_info file: give the right camera's file too")
    return load_opencv_stereo(p, translation_scale)
