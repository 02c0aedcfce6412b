"""Arm models as data: the Adept Viper 650 (the thesis robot, §3.1.5) and Viper 850.

Source: Adept's Viper 650/850 figures as ViSP publishes them, copied with the limits into
``docs/robot.md`` ("The Viper 650 and 850"); standard DH, metres and radians:

====== ======= ======= ====== ==========
joint  a [m]   d [m]   α      θ
====== ======= ======= ====== ==========
1      0.075   0.335   −π/2   q1
2      0.270   0       0      q2
3      0.090   0       −π/2   q3 − π
4      0       0.295   π/2    q4
5      0       0       −π/2   q5
6      0       0       0      q6 − π
flange 0       0.1816  0      0
====== ======= ======= ====== ==========

The flange offset is 0.080 m (wrist to flange) + 0.1016 m (tool plate). Joint limits (deg):
q1 ±170, q2 [−190, 45], q3 [−29, 256], q4 ±190, q5 ±120, q6 ±360. Maximum joint speeds
(deg/s): 328, 300, 375, 375, 375, 600. The Viper 850 differs only by a2 = 0.365 m and
d4 = 0.405 m.

At q = 0 the upper arm is horizontal along base x, the forearm vertical, and the flange
points up (+z of the base) at (0.255, 0, 0.8116) m for the Viper 650.
"""

from __future__ import annotations

import math

import numpy as np

from stereovs.robot.dh import DHRobot, default_rig_mount

_PI = math.pi
_DEG = math.pi / 180.0

VIPER_Q_MIN_DEG = (-170.0, -190.0, -29.0, -190.0, -120.0, -360.0)
VIPER_Q_MAX_DEG = (170.0, 45.0, 256.0, 190.0, 120.0, 360.0)
VIPER_QD_MAX_DEG_S = (328.0, 300.0, 375.0, 375.0, 375.0, 600.0)
VIPER_FLANGE_D_M = 0.080 + 0.1016


def _viper(name: str, a2: float, d4: float, T_flange_rig) -> DHRobot:
    return DHRobot(
        name=name,
        a=(0.075, a2, 0.090, 0.0, 0.0, 0.0),
        d=(0.335, 0.0, 0.0, d4, 0.0, 0.0),
        alpha=(-_PI / 2, 0.0, -_PI / 2, _PI / 2, -_PI / 2, 0.0),
        theta_offset=(0.0, 0.0, -_PI, 0.0, 0.0, -_PI),
        q_min=tuple(v * _DEG for v in VIPER_Q_MIN_DEG),
        q_max=tuple(v * _DEG for v in VIPER_Q_MAX_DEG),
        qd_max=tuple(v * _DEG for v in VIPER_QD_MAX_DEG_S),
        flange=(0.0, VIPER_FLANGE_D_M, 0.0, 0.0),
        T_flange_rig=default_rig_mount() if T_flange_rig is None else np.asarray(T_flange_rig, dtype=float),
    )


def viper650(T_flange_rig=None) -> DHRobot:
    """The Adept Viper S650 of the thesis experiments (a2 = 0.270 m, d4 = 0.295 m).

    ``T_flange_rig``: rig mount (4×4), default :func:`~stereovs.robot.dh.default_rig_mount`.
    """
    return _viper("Viper 650", 0.270, 0.295, T_flange_rig)


def viper850(T_flange_rig=None) -> DHRobot:
    """The Adept Viper S850: the Viper 650 table with a2 = 0.365 m and d4 = 0.405 m."""
    return _viper("Viper 850", 0.365, 0.405, T_flange_rig)
