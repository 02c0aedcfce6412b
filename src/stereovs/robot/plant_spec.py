"""The ``[robot]`` table of the arm plant: :class:`RobotSpec`, validated on load by :func:`parse_spec`.

Arm model, joints at the start and the goal, the object's placement in the robot world, the
rate controller (DLS, speed fraction), the safety thresholds and the workspace (units in the
names; ``docs/robot.md``). Used by the plant (:mod:`stereovs.robot.sim_plant`), its outputs
and the MuJoCo scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from stereovs.geometry import se3, so3
from stereovs.robot.control import RateControlConfig
from stereovs.robot.dh import DHRobot, default_rig_mount
from stereovs.robot.models import viper650, viper850
from stereovs.robot.safety_config import STOP_ORDER, BoxWorkspace, SafetyConfig, SphereWorkspace
from stereovs.tables import TableReader

#: arm models of the ``[robot] model`` key
MODELS = {"viper650": viper650, "viper850": viper850}

#: the outcomes this plant can give a run (string values of :class:`Outcome`)
SAFETY_OUTCOMES = tuple(o.value for o in STOP_ORDER)

#: default desired configuration for the automatic object placement (deg): the rig looks
#: straight down, the wrist is 40° from its singularity, every joint ≥ 23° from its limits
#: over random starts within ±12° and ±0.15 m of a goal 1 m above the object, and the
#: smallest singular value of J_rig is 0.16 (near the best among looking-down postures).
DEFAULT_Q_DESIRED_DEG = (0.0, -80.0, 220.0, 0.0, 40.0, 0.0)


@dataclass(frozen=True)
class RobotSpec:
    """The validated ``[robot]`` table of an arm plant (units in the names).

    ``model``                    ``"viper650"`` or ``"viper850"``.
    ``q_initial_deg``            start joints (6 values, deg); without it the start is solved by
                                 inverse kinematics from the ``[initial]`` pose.
    ``q_desired_deg``            joints at which the desired rig pose is placed when the object
                                 placement is automatic (default :data:`DEFAULT_Q_DESIRED_DEG`);
                                 also the IK seed for the start.
    ``object_translation_m``,    object placement ``T_world_obj`` in the robot world (= base
    ``object_rotation_deg``      frame): translation (m) and rotation vector (deg). Without
                                 them the placement is automatic: from ``q_desired_deg`` and
                                 ``[desired]``, or, with ``q_initial_deg``, from the start
                                 joints and ``[initial]``.
    ``rig_offset_m``             rig origin along the flange z-axis (m, default 0.05).
    ``speed_fraction``           fraction of the joint speed limits used (0, 1].
    ``sigma_threshold``,         DLS: damping starts below this smallest singular value and
    ``max_damping``              reaches ``max_damping`` at a singularity.
    ``stop_at_joint_limit``      stop (``joint_limit``) when a joint would pass its limit less
                                 ``joint_margin_deg``; false: joints are clamped at the hard
                                 limits and the run goes on (clamps are recorded).
    ``joint_margin_deg``         margin of the joint-limit stop (deg, ≥ 0).
    ``max_linear_speed_m_s``,    Cartesian speed limits (whole screw scaled).
    ``max_angular_speed_deg_s``
    ``max_linear_accel_m_s2``,   limits on the change of command between periods.
    ``max_angular_accel_deg_s2``
    ``workspace_min_m``,         box workspace of the rig origin (world frame), or
    ``workspace_max_m``
    ``workspace_center_m``,      a ball.
    ``workspace_radius_m``
    ``watchdog_s``               stop when the last measurement is older (needs the engine's
                                 :meth:`ViperPlant.observe` hook).
    ``min_lines``                stop (``feature_lost``) below this number of valid lines (hook).
    ``max_fit_residual_px``      stop (``low_quality``) when a line fit's RMS residual exceeds it
                                 in either image (hook).
    ``object_joint_speed_deg_s`` speed limit of the articulated object's joint motors (deg/s).
    """

    model: str = "viper650"
    q_initial_deg: tuple[float, ...] | None = None
    q_desired_deg: tuple[float, ...] = DEFAULT_Q_DESIRED_DEG
    object_translation_m: tuple[float, float, float] | None = None
    object_rotation_deg: tuple[float, float, float] | None = None
    rig_offset_m: float = 0.05
    speed_fraction: float = 1.0
    sigma_threshold: float = 0.04
    max_damping: float = 0.04
    stop_at_joint_limit: bool = True
    joint_margin_deg: float = 2.0
    max_linear_speed_m_s: float | None = None
    max_angular_speed_deg_s: float | None = None
    max_linear_accel_m_s2: float | None = None
    max_angular_accel_deg_s2: float | None = None
    workspace_min_m: tuple[float, float, float] | None = None
    workspace_max_m: tuple[float, float, float] | None = None
    workspace_center_m: tuple[float, float, float] | None = None
    workspace_radius_m: float | None = None
    watchdog_s: float | None = None
    min_lines: int | None = None
    max_fit_residual_px: float | None = None
    object_joint_speed_deg_s: float | None = None

    # --- derived objects ---------------------------------------------------------------
    def robot(self) -> DHRobot:
        mount = default_rig_mount()
        mount[2, 3] = self.rig_offset_m
        return MODELS[self.model](T_flange_rig=mount)

    def rate_config(self) -> RateControlConfig:
        return RateControlConfig(sigma_threshold=self.sigma_threshold, max_damping=self.max_damping,
                                 speed_fraction=self.speed_fraction)

    def workspace(self):
        if self.workspace_min_m is not None:
            return BoxWorkspace(self.workspace_min_m, self.workspace_max_m)
        if self.workspace_center_m is not None:
            return SphereWorkspace(self.workspace_center_m, self.workspace_radius_m)
        return None

    def safety_config(self, dt_s: float) -> SafetyConfig:
        rad = (lambda v: None if v is None else math.radians(v))
        return SafetyConfig(
            dt_s=dt_s,
            watchdog_timeout_s=self.watchdog_s,
            min_features=self.min_lines,
            min_quality=None if self.max_fit_residual_px is None else fit_quality(self.max_fit_residual_px),
            max_condition_number=None,
            max_linear_speed_m_s=self.max_linear_speed_m_s,
            max_angular_speed_rad_s=rad(self.max_angular_speed_deg_s),
            max_linear_accel_m_s2=self.max_linear_accel_m_s2,
            max_angular_accel_rad_s2=rad(self.max_angular_accel_deg_s2),
            workspace=self.workspace(),
            joint_margin=math.radians(self.joint_margin_deg),
        )

    @property
    def placement_given(self) -> bool:
        return self.object_translation_m is not None

    def T_world_obj_given(self) -> np.ndarray:
        return se3.make(so3.from_rotvec_deg(self.object_rotation_deg or (0.0, 0.0, 0.0)),
                        np.asarray(self.object_translation_m, float))



def fit_quality(residual_px) -> np.ndarray:
    """The quality score of a line fit with RMS residual ``r`` px: ``1 / (1 + r)`` in (0, 1]."""
    return 1.0 / (1.0 + np.asarray(residual_px, float))


_VEC3 = ("object_translation_m", "object_rotation_deg", "workspace_min_m", "workspace_max_m", "workspace_center_m")
_POSITIVE_OR_NONE = ("max_linear_speed_m_s", "max_angular_speed_deg_s", "max_linear_accel_m_s2",
                     "max_angular_accel_deg_s2", "workspace_radius_m", "watchdog_s", "max_fit_residual_px",
                     "object_joint_speed_deg_s")
ROBOT_KEYS = tuple(f.name for f in fields(RobotSpec))


def parse_spec(table: dict, source: str) -> RobotSpec:
    """Validate a ``[robot]`` table into a :class:`RobotSpec` through :class:`stereovs.tables.TableReader`;
    ConfigError ``"<source>: robot.<key>: …"``. Angles within ±360°, distances within ±100 m,
    speeds and accelerations ≤ 1e3 (SI units), joints outside the arm's limits refused."""
    rd = TableReader(source, "robot.")
    rd.check_keys(table, ROBOT_KEYS, "robot")
    model = rd.choice(table, "model", default="viper650", choices=tuple(MODELS))
    vals: dict = {"model": model}
    for key in ("q_initial_deg", "q_desired_deg"):
        if key in table:
            vals[key] = rd.vector(table, key, n=6, min=-360.0, max=360.0)
    for key in _VEC3:
        if key in table:
            bound = 360.0 if key.endswith("_deg") else 100.0
            vals[key] = rd.vector(table, key, n=3, min=-bound, max=bound)
    for key in _POSITIVE_OR_NONE:
        if key in table:
            vals[key] = rd.number(table, key, min=0.0, min_open=True, max=1e3)
    if "rig_offset_m" in table:
        vals["rig_offset_m"] = rd.number(table, "rig_offset_m", min=-1.0, max=1.0, min_open=True, max_open=True)
    if "speed_fraction" in table:
        vals["speed_fraction"] = rd.number(table, "speed_fraction", min=0.0, max=1.0, min_open=True)
    if "sigma_threshold" in table:
        vals["sigma_threshold"] = rd.number(table, "sigma_threshold", min=0.0, min_open=True, max=1e3)
    for key in ("max_damping", "joint_margin_deg"):
        if key in table:
            vals[key] = rd.number(table, key, min=0.0, max=1e3)
    if "stop_at_joint_limit" in table:
        vals["stop_at_joint_limit"] = rd.boolean(table, "stop_at_joint_limit")
    if "min_lines" in table:
        vals["min_lines"] = rd.integer(table, "min_lines", min=1, max=10_000)
    if "object_rotation_deg" in vals and "object_translation_m" not in vals:
        rd.fail("robot.object_rotation_deg", "needs object_translation_m too (the object placement in the robot world)")
    if ("workspace_min_m" in vals) != ("workspace_max_m" in vals):
        rd.fail("robot.workspace_min_m" if "workspace_max_m" in vals else "robot.workspace_max_m",
                "a box workspace needs both workspace_min_m and workspace_max_m")
    if ("workspace_center_m" in vals) != ("workspace_radius_m" in vals):
        rd.fail("robot.workspace_center_m" if "workspace_radius_m" in vals else "robot.workspace_radius_m",
                "a ball workspace needs both workspace_center_m and workspace_radius_m")
    if "workspace_min_m" in vals and "workspace_center_m" in vals:
        rd.fail("robot.workspace_center_m", "give either a box (workspace_min_m/max_m) or a ball, not both")
    if "workspace_min_m" in vals and not all(a < b for a, b in zip(vals["workspace_min_m"], vals["workspace_max_m"])):
        rd.fail("robot.workspace_max_m", f"must exceed workspace_min_m on every axis, got min {list(vals['workspace_min_m'])} "
                                         f"and max {list(vals['workspace_max_m'])}")
    spec = RobotSpec(**vals)
    robot = spec.robot()
    lo, hi = np.degrees(robot.lower), np.degrees(robot.upper)
    for key in ("q_initial_deg", "q_desired_deg"):
        if getattr(spec, key) is None:
            continue
        q = np.asarray(getattr(spec, key))
        bad = np.flatnonzero((q < lo) | (q > hi))
        if bad.size:
            j = int(bad[0])
            rd.fail(f"robot.{key}", f"joint {j + 1} = {q[j]:g}° is outside the limits [{lo[j]:g}°, {hi[j]:g}°] of the {robot.name}")
    return spec
