"""Helpers shared by the closed-loop tests: start poses around a scenario's goal, tiny observations."""

import numpy as np

from stereovs.control.base import Observation, Target
from stereovs.geometry import se3, so3


def starts(sc, rotvecs_deg, offsets):
    """Initial object poses in the rig frame: turned about the object's origin (degrees) and shifted (m)."""
    R_des, t_des = se3.split(sc.T_rig_obj_desired)
    return np.stack([se3.make(so3.from_rotvec_deg(r) @ R_des, t_des + np.asarray(t)) for r, t in zip(rotvecs_deg, offsets)])


def rig_displacement(sc, rotvec_deg, t):
    """Initial object pose (batch of one) for a rig displaced by ``(R, t) = T_des_cur`` from the goal."""
    return (se3.inverse(se3.make(so3.from_rotvec_deg(rotvec_deg), t)) @ sc.T_rig_obj_desired)[None]


def observation(v, w):
    """A one-run Observation of lines ``(n, 3)`` (all valid, no image lines)."""
    v = np.asarray(v, float)[None]
    w = np.asarray(w, float)[None]
    n = v.shape[1]
    z = np.zeros((1, n, 3))
    return Observation(v, w, np.ones((1, n), bool), np.ones((1, n)), z, z)


def target(v, w):
    """A Target of desired lines ``(n, 3)`` without image lines."""
    z = np.zeros_like(np.asarray(v, float))
    return Target(np.asarray(v, float), np.asarray(w, float), z, z)


def assert_converged_at_goal(res, tol: float = 1e-6):
    """Every run of a BatchResult converged, reached the goal, and is within ``tol`` (deg and m)
    of the ground-truth desired pose."""
    assert list(res.status) == ["converged"] * len(res.status), list(res.status)
    assert res.reached_goal.all()
    assert np.all(res.final_rotation_error_deg < tol), res.final_rotation_error_deg
    assert np.all(res.final_translation_error_m < tol), res.final_translation_error_m
