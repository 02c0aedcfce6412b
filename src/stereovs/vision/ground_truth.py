"""Evaluation of reconstructed 3D lines against ground-truth depth (e.g. Middlebury stereo pairs).

* :func:`rectified_calibration`: the :class:`StereoCalibration` of a rectified pair given as
  Middlebury publishes it (focal ``f`` px, principal point ``(cx, cy)`` of the left image,
  ``doffs`` = right cx − left cx, baseline in metres): left camera at the rig origin, right
  camera translated by the baseline along +x, so that ``x_right = x_left − d`` and
  ``Z = f·B/(d + doffs)`` (Middlebury's convention).
* :func:`depth_from_disparity`: that ``Z`` map (NaN where the disparity is unknown).
* :func:`line_depth_errors`: the error of each 3D segment as defined in issue 12 — points
  sampled along the segment, projected into the left image, relative depth error
  ``|Z − Z_gt| / Z_gt`` at the nearest pixel with ground truth; a line's error is the median
  over its points (NaN when none has ground truth).
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry.camera import Camera, intrinsics
from stereovs.geometry.stereo import StereoRig
from stereovs.vision.calibration import LensModel, StereoCalibration

__all__ = ["rectified_calibration", "depth_from_disparity", "line_depth_errors", "summary"]


def rectified_calibration(f_px: float, cx: float, cy: float, doffs_px: float, baseline_m: float,
                          width: int, height: int, source: str = "rectified") -> StereoCalibration:
    """A rectified rig: ``K_left = [[f, 0, cx], [0, f, cy]]``, right ``cx + doffs``, centres ``B`` m apart."""
    if not (f_px > 0 and baseline_m > 0 and np.isfinite([cx, cy, doffs_px]).all()):
        raise GeometryError(f"rectified_calibration: need f > 0 and baseline > 0, got f={f_px}, baseline={baseline_m}")
    Kl = intrinsics(f_px, f_px, cx, cy)
    Kr = intrinsics(f_px, f_px, cx + doffs_px, cy)
    I = np.eye(3)
    rig = StereoRig(Camera(Kl, I, np.zeros(3), int(width), int(height), "left"),
                    Camera(Kr, I, np.array([-baseline_m, 0.0, 0.0]), int(width), int(height), "right"))
    z = np.zeros(5)
    return StereoCalibration(rig, LensModel(Kl, z), LensModel(Kr, z), source)


def depth_from_disparity(disparity, f_px: float, doffs_px: float, baseline_m: float) -> np.ndarray:
    """``Z = f·B/(d + doffs)`` in metres; NaN where ``d`` is not finite or ``d + doffs ≤ 0``."""
    d = np.asarray(disparity, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        Z = f_px * baseline_m / (d + doffs_px)
    return np.where(np.isfinite(Z) & (Z > 0), Z, np.nan)


def line_depth_errors(camera: Camera, endpoints, depth_gt, n_samples: int = 32) -> np.ndarray:
    """Median relative depth error ``(n,)`` of each 3D segment ``endpoints (n, 2, 3)`` (rig frame).

    ``depth_gt (H, W)``: ground-truth depth (m) along the optical axis of ``camera``, NaN
    where unknown.
    """
    E = np.asarray(endpoints, float).reshape(-1, 2, 3)
    Z = np.asarray(depth_gt, float)
    if Z.shape != (camera.height, camera.width):
        raise GeometryError(f"line_depth_errors: depth map {Z.shape} but the camera is {camera.width}×{camera.height}")
    if len(E) == 0:
        return np.zeros(0)
    fin = np.all(np.isfinite(E), axis=(1, 2))
    E = np.where(fin[:, None, None], E, np.array([0.0, 0.0, 1.0]))  # placeholder, error NaN below
    t = np.linspace(0.0, 1.0, n_samples)
    P = E[:, :1] + t[None, :, None] * (E[:, 1:] - E[:, :1])  # (n, S, 3)
    Xc = camera.to_camera(P)
    z = Xc[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        h = Xc @ camera.K.T
        px = h[..., :2] / h[..., 2:3]
    x = np.rint(np.nan_to_num(px[..., 0], nan=-1, posinf=-1, neginf=-1)).astype(int)
    y = np.rint(np.nan_to_num(px[..., 1], nan=-1, posinf=-1, neginf=-1)).astype(int)
    inside = (x >= 0) & (x < camera.width) & (y >= 0) & (y < camera.height) & (z > 0)
    zg = np.full(z.shape, np.nan)
    zg[inside] = Z[y[inside], x[inside]]
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(z - zg) / zg
    rel = np.where(np.isfinite(rel), rel, np.nan)
    out = np.full(len(E), np.nan)
    has = np.isfinite(rel).any(-1) & fin
    if np.any(has):
        out[has] = np.nanmedian(rel[has], axis=-1)
    return out


def summary(errors, within: float = 0.05) -> dict:
    """``{"lines", "evaluated", "median_rel_depth_error", "share_within"}`` of per-line errors (NaN = no ground truth)."""
    e = np.asarray(errors, float)
    ok = e[np.isfinite(e)]
    return {
        "lines": int(len(e)),
        "evaluated": int(len(ok)),
        "median_rel_depth_error": float(np.median(ok)) if len(ok) else float("nan"),
        "share_within": float(np.mean(ok <= within)) if len(ok) else float("nan"),
    }
