"""Rendered stereo sequences with ground truth for the stream tests (teach / track).

The rig is the thesis rig with its origin at the left camera (as a loaded calibration has):
K = [[1200, 0, 300], [0, 1200, 200], [0, 0, 1]], 600×400, 0.2 m baseline. The object is the
thesis triangle (circumradius 0.1 m, edges at 20°, 80°, 140°), white on black, frontal at
1 m in front of the rig's midpoint, tilted 10° about x, at the desired pose. An approach is a
constant-screw path from ``T_des_cur(0) = exp(xi0)`` to the identity in ``n`` frames.

Disturbances (``disturbance``): ``none`` (σ = 2 grey levels, blur 1 px), ``noise`` (σ = 6),
``blur`` (blur 2.5 px, the motion-blur scale of a fast approach), ``lighting`` (contrast
200 → 90 from mid-sequence on), ``occlusion`` (a dark bar over edge 1 in frames 12–15),
``dropped`` (frame 10 without its left image), ``corrupt`` (frame 10 flagged unreadable),
``clutter`` (two grey bars in the background).
"""

from __future__ import annotations

import numpy as np

from stereovs.geometry import se3, so3
from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import render as r
from stereovs.vision.sources import StereoFrame

K = np.array([[1200.0, 0, 300], [0, 1200, 200], [0, 0, 1]])
RIG = StereoRig(Camera(K, np.eye(3), np.zeros(3), 600, 400, "left"),
                Camera(K, np.eye(3), np.array([-0.2, 0, 0]), 600, 400, "right"))
OBJECT = r.triangle()
T_DES_OBJ = se3.make(so3.exp(np.radians([10.0, 0, 0])), np.array([0.1, 0.0, 1.0]))
#: the default start: 8 cm / 5 cm / 15 cm and 5°, −8°, 15° from the goal
XI0 = np.concatenate([[0.08, -0.05, -0.15], np.radians([5.0, -8.0, 15.0])])
DISTURBANCES = ("none", "noise", "blur", "lighting", "occlusion", "dropped", "corrupt", "clutter")


def approach(n: int = 30, xi0=XI0) -> list[np.ndarray]:
    """``T_des_cur`` of each frame: ``exp((1 − k/(n−1)) xi0)``."""
    return [se3.exp(np.asarray(xi0) * (1.0 - k / (n - 1))) for k in range(n)]


def _bar(T_des_cur, centre_obj, angle_deg, length, width):
    """A dark bar polygon (rig frame of the current view) 2 cm in front of the object plane."""
    a = np.radians(angle_deg)
    u = np.array([np.cos(a), -np.sin(a), 0.0])
    nrm = np.array([-u[1], u[0], 0.0])
    c = np.asarray(centre_obj, float) + np.array([0, 0, -0.02])
    P = np.array([c - u * length / 2 - nrm * width / 2, c + u * length / 2 - nrm * width / 2,
                  c + u * length / 2 + nrm * width / 2, c - u * length / 2 + nrm * width / 2])
    T = se3.inverse(T_des_cur) @ T_DES_OBJ
    return P @ T[:3, :3].T + T[:3, 3]


def render_frame(index: int, T_des_cur, *, seed: int, disturbance: str = "none", n: int = 30, fps: float = 30.0,
                 obj=None) -> StereoFrame:
    """One stereo frame of the object seen from ``T_des_cur`` (see the module doc)."""
    if disturbance not in DISTURBANCES:
        raise ValueError(disturbance)
    t = index / fps
    if disturbance == "corrupt" and index == 10:
        return StereoFrame(index, t, None, None, f"left/{index:04d}.png: cannot decode the image (corrupt or truncated file)")
    noise, blur, fg, bg = 2.0, 1.0, 230.0, 30.0
    if disturbance == "noise":
        noise = 6.0
    elif disturbance == "blur":
        blur = 2.5
    elif disturbance == "lighting" and index >= n // 2:
        fg, bg = 150.0, 60.0
    T_cur_obj = se3.inverse(T_des_cur) @ T_DES_OBJ
    scene = [(obj or OBJECT).transformed(T=T_cur_obj)]
    if disturbance == "occlusion" and 12 <= index <= 15:
        # edge 1 (vertices 1 → 2 of the triangle) hidden by a bar lying along it
        v = (obj or OBJECT).polygons[0]
        mid = 0.5 * (v[1] + v[2])
        d = v[2] - v[1]
        scene.append(r.PlanarObject((_bar(T_des_cur, mid, np.degrees(np.arctan2(-d[1], d[0])), 0.26, 0.05),), (bg,)))
    if disturbance == "clutter":
        for c, ang in (((-0.25, 0.12, 0.3), 70.0), ((0.3, -0.1, 0.3), 110.0)):
            scene.insert(0, r.PlanarObject((_bar(T_des_cur, c, ang, 0.3, 0.04),), (120.0,)))
    L, R = r.render_stereo(RIG, scene, rng=seed, noise_sigma=noise, blur_sigma=blur, foreground=fg, background=bg)
    left = L.image
    if disturbance == "dropped" and index == 10:
        return StereoFrame(index, t, None, R.image, f"left/{index:04d}.png: image missing (dropped frame)")
    return StereoFrame(index, t, left, R.image)


def desired_frames(k: int = 5, seed0: int = 1000, disturbance: str = "none") -> list[StereoFrame]:
    """``k`` frames at the desired pose (for teaching)."""
    d = disturbance if disturbance in ("noise", "blur", "clutter") else "none"
    return [render_frame(i, np.eye(4), seed=seed0 + i, disturbance=d) for i in range(k)]


def sequence(disturbance: str = "none", n: int = 30, xi0=XI0, seed0: int = 0) -> tuple[list[StereoFrame], list[np.ndarray]]:
    """The frames of an approach and their true ``T_des_cur``."""
    poses = approach(n, xi0)
    return [render_frame(k, T, seed=seed0 + k, disturbance=disturbance, n=n) for k, T in enumerate(poses)], poses
