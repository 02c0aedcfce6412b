"""The MuJoCo renderer of the synthetic stereo recordings (``RecordingConfig(renderer="mujoco")``).

Registered in the entry-point group ``stereovs.recording_renderers`` (``pyproject.toml``), so
that :mod:`stereovs.vision.recording` finds it without importing the robot package.
"""

from __future__ import annotations

from stereovs.geometry import se3
from stereovs.robot import mujoco_scene as ms
from stereovs.sim import scenario
from stereovs.vision import recording

__all__ = ["MujocoPair"]


class MujocoPair:
    """The triangle rendered by MuJoCo (:class:`stereovs.robot.mujoco_scene.MujocoStereoRenderer`,
    free cameras, the "polygon" look: the triangle on a dark plate on a grey table). The
    MuJoCo scene uses the thesis rig (origin midway): ``T_mid_obj = T_left_mid⁻¹ T_left_obj``."""

    def __init__(self, cfg, tri):
        P = tri.polygons[0]
        lines = [[P[i].tolist(), P[(i + 1) % 3].tolist()] for i in range(3)]
        pose = {"translation": [0.0, 0.0, float(cfg.depth_m)]}
        sc = scenario.from_dict({"law": "pbvs-euclidean", "object": {"lines": lines}, "initial": pose, "desired": pose,
                                 "measurement": {"mode": "mujoco", "object_style": "polygon", "arm": False}},
                                source="recording (MuJoCo scene)")
        look = ms.Look(style="polygon", foreground_grey=cfg.foreground, background_grey=cfg.background, blur_px=0.0)
        self.renderer = ms.MujocoStereoRenderer(sc, look=look)
        self.segments = sc.object.segments
        self.cfg = cfg

    def __call__(self, T_des_cur):
        T_left_obj = se3.inverse(T_des_cur) @ recording.desired_object_pose(self.cfg)
        T_obj_mid = se3.inverse(se3.inverse(recording.T_LEFT_MID) @ T_left_obj)
        return [im.astype(float) for im in self.renderer.render(T_obj_mid, self.segments, 0)]

    def close(self):
        self.renderer.close()
