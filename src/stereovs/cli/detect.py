"""``stereovs detect LEFT RIGHT --calib FILE [--calib-right FILE] [--json] [--min-length PX]``.

Detects straight lines in a stereo pair (any size, colour or grey, read with ``cv2.imread``),
matches them left to right, refines them to sub-pixel accuracy and reconstructs them in 3D.
Output frame: the left camera's (metres). With ``--json``: one JSON object with ``lines``,
each with ``left`` / ``right`` (segment end points, pixels, undistorted), ``v``, ``w``
(Plücker coordinates), ``endpoints`` (two 3D points), ``conditioning`` and quality figures.
Bad inputs raise a StereovsError (exit code 2).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stereovs.errors import ConfigError, StereovsError


def _read(path: str):
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: image file not found")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConfigError(f"{path}: cannot read as an image")
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def run(args) -> int:
    from stereovs.geometry import plucker
    from stereovs.vision.calibration import load_calibration
    from stereovs.vision.pipeline import StereoLineTracker

    calib = load_calibration(args.calib, args.calib_right, args.translation_scale)
    left, right = _read(args.left), _read(args.right)
    if left.shape[:2] != right.shape[:2]:
        raise ConfigError(
            f"images differ in size: {args.left} is {left.shape[1]}×{left.shape[0]}, "
            f"{args.right} is {right.shape[1]}×{right.shape[0]}"
        )
    W, H = calib.image_size
    if left.shape[:2] != (H, W):
        raise ConfigError(f"images are {left.shape[1]}×{left.shape[0]} but the calibration {calib.source} is for {W}×{H}")
    tracker = StereoLineTracker(calib, detector=args.detector, min_length=args.min_length)
    res = tracker.initialise(left, right)
    # rig frame → left camera frame (identity for a loaded calibration; kept for generality)
    cam = calib.rig.left
    v, w = plucker.transform(cam.R, cam.t, res.v, res.w) if len(res) else (res.v, res.w)
    X = res.endpoints @ cam.R.T + cam.t if len(res) else res.endpoints
    lines = []
    for i in np.flatnonzero(~res.lost):
        lines.append({
            "id": int(res.ids[i]),
            "left": res.left_segments[i].tolist(),
            "right": res.right_segments[i].tolist(),
            "v": v[i].tolist(),
            "w": w[i].tolist(),
            "endpoints": X[i].tolist(),
            "conditioning": float(res.conditioning[i]),
            "inliers": [int(res.quality_left.n_inliers[i]), int(res.quality_right.n_inliers[i])],
            "rms_px": [float(res.quality_left.rms[i]), float(res.quality_right.rms[i])],
            "contrast": [float(res.quality_left.contrast[i]), float(res.quality_right.contrast[i])],
        })
    if args.json:
        print(json.dumps({"frame": "left_camera", "units": "m", "image_size": [W, H], "lines": lines}))
    else:
        print(f"{len(lines)} stereo line(s) in the left camera frame (m)")
        for ln in lines:
            p, q = ln["endpoints"]
            print(f"  #{ln['id']}: ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) → ({q[0]:+.4f}, {q[1]:+.4f}, {q[2]:+.4f})"
                  f"  conditioning {ln['conditioning']:.3f}")
    return 0


def _checked(args) -> int:
    try:
        return run(args)
    except StereovsError:
        raise
    except OSError as exc:
        raise ConfigError(f"{getattr(exc, 'filename', '') or 'file'}: {exc.strerror or exc}") from None


def register(subparsers) -> None:
    p = subparsers.add_parser("detect", help="detect and reconstruct 3D lines in a stereo image pair")
    p.add_argument("left", help="left image (any format cv2.imread reads)")
    p.add_argument("right", help="right image")
    p.add_argument("--calib", required=True, help="OpenCV stereo YAML (K1 D1 K2 D2 R T, size), or the left ROS camera_info")
    p.add_argument("--calib-right", default=None, help="right ROS camera_info YAML (with a ROS --calib)")
    p.add_argument("--translation-scale", type=float, default=1.0, help="factor to metres for T (e.g. 0.001 for mm)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--min-length", type=float, default=40.0, help="minimum segment length (px)")
    p.add_argument("--detector", default="lsd", choices=("lsd", "fld", "edlines", "canny_ransac"))
    p.set_defaults(func=_checked)
