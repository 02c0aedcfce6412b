"""Overlay picture of matched stereo lines: both images side by side, lines coloured by depth.

:func:`draw_stereo_lines` returns a BGR uint8 image (left | right); each matched pair is
drawn in both images with the same colour, from the colour map ``cmap`` (matplotlib) over
the depth range of the lines (mean depth of the two 3D end points in the left camera,
metres), and a colour bar with the depth range is written along the bottom.
:func:`write_overlay` writes it (``cv2.imwrite``; the format follows the file extension).
Segments are given in ideal (undistorted) pixels; with the lens models they are drawn on
the raw images at their distorted positions.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stereovs.errors import ConfigError

__all__ = ["draw_stereo_lines", "write_overlay", "depth_colours"]


def depth_colours(depth_m, cmap: str = "turbo") -> tuple[np.ndarray, float, float]:
    """BGR uint8 colours ``(n, 3)`` of depths over their finite range, with ``(near, far)``."""
    from matplotlib import colormaps

    z = np.asarray(depth_m, float)
    fin = z[np.isfinite(z)]
    lo, hi = (float(fin.min()), float(fin.max())) if len(fin) else (0.0, 1.0)
    t = np.clip((z - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    rgba = colormaps[cmap](np.where(np.isfinite(t), t, 0.0))
    bgr = np.rint(rgba[:, [2, 1, 0]] * 255).astype(np.uint8)
    return bgr, lo, hi


def _bgr(img) -> np.ndarray:
    from stereovs.vision.detect import to_gray

    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 3 and a.dtype == np.uint8:
        return a.copy()
    return cv2.cvtColor(to_gray(a), cv2.COLOR_GRAY2BGR)


def draw_stereo_lines(left, right, lines, lenses=None, *, cmap: str = "turbo", thickness: int = 2) -> np.ndarray:
    """Both images side by side with the pairs of ``lines`` (a :class:`StereoLineSet`) coloured by depth."""
    L, R = _bgr(left), _bgr(right)
    H, W = L.shape[:2]
    segs = [np.asarray(lines.seg_left, float).reshape(-1, 2, 2), np.asarray(lines.seg_right, float).reshape(-1, 2, 2)]
    if lenses is not None:
        segs = [lens.distort(s) if not lens.is_identity else s for lens, s in zip(lenses, segs)]
    X = np.asarray(lines.endpoints, float).reshape(-1, 2, 3)
    colours, lo, hi = depth_colours(X[..., 2].mean(-1), cmap)
    canvas = np.concatenate([L, R], axis=1)
    bar_h = max(14, H // 25)
    out = np.zeros((H + bar_h + 4, 2 * W, 3), np.uint8)
    out[:H] = canvas
    shift = 4  # sub-pixel drawing: coordinates × 16
    for k, (S, dx) in enumerate(zip(segs, (0, W))):
        for i in range(len(S)):
            if not np.all(np.isfinite(S[i])):
                continue
            p0 = tuple(int(v) for v in np.rint((S[i, 0] + (dx, 0)) * 2**shift))
            p1 = tuple(int(v) for v in np.rint((S[i, 1] + (dx, 0)) * 2**shift))
            cv2.line(out, p0, p1, tuple(int(c) for c in colours[i]), thickness, cv2.LINE_AA, shift)
    # colour bar
    ramp, _, _ = depth_colours(np.linspace(0.0, 1.0, 2 * W), cmap)
    out[H + 4 :, :] = ramp[None, :, :]
    label = f"depth {lo:.2f} m" if len(X) else "no stereo line"
    cv2.putText(out, label, (4, H + bar_h), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    if len(X):
        txt = f"{hi:.2f} m"
        (tw, _), _ = cv2.getTextSize(txt, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
        cv2.putText(out, txt, (2 * W - tw - 4, H + bar_h), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def write_overlay(path, image) -> None:
    """Write ``image`` to ``path`` (ConfigError naming the path when OpenCV cannot)."""
    p = Path(path)
    if not p.parent.is_dir():
        raise ConfigError(f"--overlay {path}: directory {p.parent} does not exist")
    try:
        ok = cv2.imwrite(str(p), image)
    except cv2.error as exc:
        raise ConfigError(f"--overlay {path}: cannot write the image ({exc.msg.strip() if hasattr(exc, 'msg') else exc})") from None
    if not ok:
        raise ConfigError(f"--overlay {path}: cannot write the image (unknown extension? use .png or .jpg)")
