"""The robot in the loop: arm kinematics, eye-in-hand rate control, IK, safety, drivers.

* :mod:`~stereovs.robot.dh` — :class:`DHRobot`, a revolute arm as a standard DH table, with
  batched forward kinematics and geometric / rig body-twist Jacobians;
* :mod:`~stereovs.robot.models` — :func:`viper650` (the thesis robot), :func:`viper850`;
* :mod:`~stereovs.robot.ik` — :func:`solve_ik`, Levenberg–Marquardt with restarts;
* :mod:`~stereovs.robot.control` — damped least squares, joint-speed saturation and
  joint-limit clamping (:func:`rate_step`, :class:`StepRecord`);
* :mod:`~stereovs.robot.safety` — :class:`BatchSafetyLayer`, the safety checks between any
  law and any robot for B runs in lockstep, and :class:`SafetyLayer`, a batch of one;
  :mod:`~stereovs.robot.safety_config` — its outcomes, workspaces and :class:`SafetyConfig`;
* :mod:`~stereovs.robot.protocol` — the :class:`Robot` protocol and :class:`SimulatedArm`;
* :mod:`~stereovs.robot.sim_plant` — :class:`ViperPlant`, the arm in the simulator's loop
  (``[robot] model = "viper650"``), imported on demand by :mod:`stereovs.sim.plant`;
* :mod:`~stereovs.robot.mujoco_scene` — the rendered 3D mode (``[measurement] mode =
  "mujoco"``, optional extra ``stereovs[mujoco]``), imported on demand.

Conventions: ``T_a_b`` maps frame-b coordinates to frame a; twists ``(V, Ω)`` are body
twists of the rig, ``T_world_rig ← T_world_rig · exp(τ dt)``; ``T_base_rig(q) =
T_base_flange(q) · T_flange_rig``. See ``docs/robot.md``.
"""

from stereovs.robot.control import (
    RateControlConfig,
    StepRecord,
    damping_factor,
    integrate_joints,
    joint_step,
    rate_step,
    resolve_rate,
    saturate_joint_speeds,
)
from stereovs.robot.dh import DEFAULT_RIG_OFFSET_M, DHRobot, default_rig_mount, dh_matrix
from stereovs.robot.ik import IKError, IKResult, solve_ik
from stereovs.robot.models import viper650, viper850
from stereovs.robot.protocol import Robot, SimulatedArm
from stereovs.robot.safety import BatchDecision, BatchSafetyLayer, SafetyContext, SafetyDecision, SafetyLayer
from stereovs.robot.safety_config import BoxWorkspace, Outcome, SafetyConfig, SphereWorkspace

__all__ = [
    "DEFAULT_RIG_OFFSET_M",
    "BatchDecision",
    "BatchSafetyLayer",
    "BoxWorkspace",
    "DHRobot",
    "IKError",
    "IKResult",
    "Outcome",
    "RateControlConfig",
    "Robot",
    "SafetyConfig",
    "SafetyContext",
    "SafetyDecision",
    "SafetyLayer",
    "SimulatedArm",
    "SphereWorkspace",
    "StepRecord",
    "damping_factor",
    "default_rig_mount",
    "dh_matrix",
    "integrate_joints",
    "joint_step",
    "rate_step",
    "resolve_rate",
    "saturate_joint_speeds",
    "solve_ik",
    "viper650",
    "viper850",
]
