"""The arm in the simulator's loop: :class:`ViperPlant`, the plant of ``[robot] model = "viper650"``.

The engine (:mod:`stereovs.sim.engine`) works in the *object* frame (``T_obj_rig``). This
plant holds the object's placement in the robot world ``T_world_obj`` (world = robot base
frame), the joints ``q (B, 6)`` of B arms in lockstep, and at each control period:

1. the safety layer (:class:`~stereovs.robot.safety.BatchSafetyLayer`) checks the law's rig
   twist and the last measurement (non-finite command, watchdog, lost lines, low fit
   quality), then applies the optional Cartesian speed and acceleration limits;
2. damped least squares ``q̇ = J_rig⁺ τ`` (:func:`~stereovs.robot.control.resolve_rate`) and
   saturation of the whole joint-velocity vector to the joint speed limits (direction kept);
3. the joint-limit check (``q + q̇ dt`` past the limits less ``joint_margin_deg``) and, after
   the Euler step ``q ← q + q̇ dt`` clamped to the hard limits, the workspace check on the
   rig origin given by forward kinematics; a stop zeroes q̇ (the arm holds its joints);
4. the new rig poses ``T_obj_rig = T_world_obj⁻¹ · T_world_base · fk_rig(q)``.

Time: ``dt`` is the control period in **seconds** and the law's velocities are per second
(joint speed limits are rad/s). The joint velocity is held constant over the period (the
zero-order hold of a joint-velocity controller), so the rig follows the commanded screw up to
O(dt²); the closed loop corrects the difference.

Stops become the run's status (:data:`SAFETY_OUTCOMES`): ``non_finite_command``,
``watchdog``, ``feature_lost``, ``low_quality``, ``singular``, ``joint_limit``,
``workspace``. The ``[robot]`` keys are those of :class:`RobotSpec`; see ``docs/robot.md``.

Two optional hooks for the engine (no Python loop over runs either):
:meth:`ViperPlant.observe` (measurement health: time stamp, valid lines, fit residuals, for
the watchdog, ``min_lines`` and ``max_fit_residual_px`` checks) and
:meth:`ViperPlant.step_object_joints` (the articulated object's joint motors: the joint
law's rates, scaled as a whole vector to ``object_joint_speed_deg_s``, integrated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.robot.control import RateControlConfig, integrate_joints, resolve_rate, saturate_joint_speeds
from stereovs.robot.dh import DHRobot, default_rig_mount
from stereovs.robot.ik import IKError, solve_ik
from stereovs.robot.models import viper650, viper850
from stereovs.robot.safety import BatchSafetyLayer
from stereovs.robot.safety_config import STOP_ORDER, BoxWorkspace, Outcome, SafetyConfig, SphereWorkspace
from stereovs.sim import ports

#: arm models of the ``[robot] model`` key
MODELS = {"viper650": viper650, "viper850": viper850}

#: the outcomes this plant can give a run (string values of :class:`Outcome`)
SAFETY_OUTCOMES = tuple(o.value for o in STOP_ORDER)

#: default desired configuration for the automatic object placement (deg): the rig looks
#: straight down, the wrist is 40° from its singularity, every joint ≥ 23° from its limits
#: over random starts within ±12° and ±0.15 m of a goal 1 m above the object, and the
#: smallest singular value of J_rig is 0.16 (near the best among looking-down postures).
DEFAULT_Q_DESIRED_DEG = (0.0, -80.0, 220.0, 0.0, 40.0, 0.0)

#: tolerances of the start consistency check (q_initial_deg with a given object placement)
_CONSISTENCY_M = 1e-6
_CONSISTENCY_RAD = 1e-6


# --------------------------------------------------------------------------------------------
# the [robot] table
# --------------------------------------------------------------------------------------------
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
    """Validate a ``[robot]`` table into a :class:`RobotSpec`; ConfigError ``"<source>: robot.<key>: …"``."""

    def fail(key, why):
        raise ConfigError(f"{source}: robot.{key}: {why}")

    unknown = sorted(set(table) - set(ROBOT_KEYS))
    if unknown:
        fail(unknown[0], f"unknown key; allowed in [robot]: {', '.join(sorted(ROBOT_KEYS))}")
    model = table.get("model", "viper650")
    if model not in MODELS:
        fail("model", f"this plant drives {', '.join(MODELS)}, got {model!r}")

    def number(key, v, cond, what):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not cond(v):
            fail(key, f"must be {what}, got {v!r}")
        return float(v)

    def vector(key, v, n):
        if not isinstance(v, (list, tuple)) or len(v) != n or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v):
            fail(key, f"must be a list of {n} finite numbers, got {v!r}")
        return tuple(float(x) for x in v)

    vals: dict = {"model": model}
    for key in ("q_initial_deg", "q_desired_deg"):
        if key in table:
            vals[key] = vector(key, table[key], 6)
    for key in _VEC3:
        if key in table:
            vals[key] = vector(key, table[key], 3)
    for key in _POSITIVE_OR_NONE:
        if key in table:
            vals[key] = number(key, table[key], lambda v: v > 0, "a positive number")
    if "rig_offset_m" in table:
        vals["rig_offset_m"] = number("rig_offset_m", table["rig_offset_m"], lambda v: abs(v) < 1.0,
                                      "a number of metres below 1 in magnitude")
    if "speed_fraction" in table:
        vals["speed_fraction"] = number("speed_fraction", table["speed_fraction"], lambda v: 0 < v <= 1,
                                        "in (0, 1]")
    for key in ("sigma_threshold",):
        if key in table:
            vals[key] = number(key, table[key], lambda v: v > 0, "a positive number")
    for key in ("max_damping", "joint_margin_deg"):
        if key in table:
            vals[key] = number(key, table[key], lambda v: v >= 0, "a number ≥ 0")
    if "stop_at_joint_limit" in table:
        if not isinstance(table["stop_at_joint_limit"], bool):
            fail("stop_at_joint_limit", f"must be true or false, got {table['stop_at_joint_limit']!r}")
        vals["stop_at_joint_limit"] = table["stop_at_joint_limit"]
    if "min_lines" in table:
        v = table["min_lines"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            fail("min_lines", f"must be an integer ≥ 1, got {v!r}")
        vals["min_lines"] = v
    if "object_rotation_deg" in vals and "object_translation_m" not in vals:
        fail("object_rotation_deg", "needs object_translation_m too (the object placement in the robot world)")
    if ("workspace_min_m" in vals) != ("workspace_max_m" in vals):
        fail("workspace_min_m" if "workspace_max_m" in vals else "workspace_max_m",
             "a box workspace needs both workspace_min_m and workspace_max_m")
    if ("workspace_center_m" in vals) != ("workspace_radius_m" in vals):
        fail("workspace_center_m" if "workspace_radius_m" in vals else "workspace_radius_m",
             "a ball workspace needs both workspace_center_m and workspace_radius_m")
    if "workspace_min_m" in vals and "workspace_center_m" in vals:
        fail("workspace_center_m", "give either a box (workspace_min_m/max_m) or a ball, not both")
    if "workspace_min_m" in vals and not all(a < b for a, b in zip(vals["workspace_min_m"], vals["workspace_max_m"])):
        fail("workspace_max_m", f"must exceed workspace_min_m on every axis, got min {list(vals['workspace_min_m'])} "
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
            fail(key, f"joint {j + 1} = {q[j]:g}° is outside the limits [{lo[j]:g}°, {hi[j]:g}°] of the {robot.name}")
    return spec


# --------------------------------------------------------------------------------------------
# placement and start
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Start:
    """Where the runs start: object placement ``T_world_obj (B, 4, 4)``, joints ``q (B, 6)`` (rad),
    the desired joints ``q_desired (B, 6)`` (rad, the IK solution of the desired rig pose) and
    how the placement was obtained (``placement``: "given", "from desired joints" or "from
    start joints")."""

    T_world_obj: np.ndarray
    q: np.ndarray
    q_desired: np.ndarray
    placement: str


def _pose_text(T) -> str:
    t = T[:3, 3]
    r = np.degrees(so3.log(T[:3, :3]))
    return f"translation = {np.round(t, 6).tolist()}, rotation = {np.round(r, 4).tolist()}"


def _ik(robot, T_base_rig, guess, source, what):
    try:
        return solve_ik(robot, T_base_rig, guess).q
    except IKError as exc:
        raise ConfigError(f"{source}: robot: the {what} is out of reach of the {robot.name}: {exc}") from None


def object_placement(spec: RobotSpec, sc, T_obj_rig) -> np.ndarray:
    """``T_world_obj (B, 4, 4)`` for initial rig poses ``T_obj_rig (B, 4, 4)``, without inverse
    kinematics: the given placement, or from the start joints and ``[initial]``, or from the
    desired joints and ``[desired]`` (see :class:`RobotSpec`)."""
    robot = spec.robot()
    T0 = np.asarray(T_obj_rig, float)
    B = T0.shape[0]
    if spec.placement_given:
        return np.broadcast_to(spec.T_world_obj_given(), (B, 4, 4)).copy()
    if spec.q_initial_deg is not None:
        return robot.fk_rig(np.broadcast_to(np.radians(spec.q_initial_deg), (B, 6))) @ se3.inverse(T0)
    T = robot.fk_rig(np.radians(spec.q_desired_deg)) @ np.asarray(sc.T_rig_obj_desired, float)
    return np.broadcast_to(T, (B, 4, 4)).copy()


def resolve_start(spec: RobotSpec, sc, T_obj_rig) -> Start:
    """Object placement and start joints for initial rig poses ``T_obj_rig (B, 4, 4)``.

    Raises ConfigError (naming the scenario) when the start or the desired rig pose is out of
    reach, when the desired configuration is near a singularity, or when ``q_initial_deg``
    disagrees with a given object placement and the ``[initial]`` pose.
    """
    robot = spec.robot()
    src = sc.source
    T0 = np.asarray(T_obj_rig, float)
    B = T0.shape[0]
    T_rig_obj_des = np.asarray(sc.T_rig_obj_desired, float)
    q_des_cfg = np.radians(spec.q_desired_deg)
    T_wo = object_placement(spec, sc, T0)
    if spec.placement_given:
        placement = "given"
        if spec.q_initial_deg is not None:
            q0 = np.broadcast_to(np.radians(spec.q_initial_deg), (B, 6)).copy()
            T_fk = robot.fk_rig(q0)
            T_want = T_wo @ T0
            rot, pos = se3.pose_errors(T_fk, T_want)
            bad = (pos > _CONSISTENCY_M) | (rot > _CONSISTENCY_RAD)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                implied = se3.inverse(se3.inverse(T_wo[i]) @ T_fk[i])  # T_rig_obj at the start joints
                raise ConfigError(
                    f"{src}: robot.q_initial_deg: with the given object placement these joints put the object at "
                    f"[initial] {_pose_text(implied)} in the rig frame, {pos[i]:.4g} m and "
                    f"{np.degrees(rot[i]):.4g}° away from the scenario's start; give one of the two, or make them agree")
        else:
            q0 = _ik(robot, T_wo @ T0, np.broadcast_to(q_des_cfg, (B, 6)), src, "start rig pose ([initial])")
    elif spec.q_initial_deg is not None:
        q0 = np.broadcast_to(np.radians(spec.q_initial_deg), (B, 6)).copy()
        placement = "from start joints"
    else:
        _, J = robot.fk_jacobian_rig(q_des_cfg)
        smin = float(np.linalg.svd(J, compute_uv=False)[-1])
        if smin < spec.sigma_threshold:
            raise ConfigError(f"{src}: robot.q_desired_deg: the desired configuration is near a singularity "
                              f"(smallest singular value of J_rig {smin:.3g} < sigma_threshold {spec.sigma_threshold:g})")
        placement = "from desired joints"
        q0 = _ik(robot, T_wo @ T0, np.broadcast_to(q_des_cfg, (B, 6)), src, "start rig pose ([initial])")
    if placement == "from desired joints":
        q_des = np.broadcast_to(q_des_cfg, (B, 6)).copy()
    else:
        q_des = _ik(robot, T_wo @ se3.inverse(T_rig_obj_des), q0, src, "desired rig pose ([desired])")
    if not np.all(robot.within_limits(q0)):
        raise ConfigError(f"{src}: robot.q_initial_deg: the start joints are outside the limits of the {robot.name}")
    return Start(T_wo, q0, q_des, placement)


# --------------------------------------------------------------------------------------------
# the plant
# --------------------------------------------------------------------------------------------
class ViperPlant(ports.Plant):
    """B Viper arms carrying the rig, in lockstep (see the module docstring).

    Build with :meth:`from_table`. State: ``q (B, 6)`` rad, ``T_world_obj (B, 4, 4)``,
    ``time_s``; the last step's values are in :attr:`last_record`.
    """

    name = "viper"
    #: per-run values recorded at each measurement (``robot_<key>`` in the history and CSV)
    record_keys = ("q_deg", "qd_deg_s", "clamped", "joint_speed_scale", "speed_scale", "accel_scale",
                   "sigma_min", "damping", "manipulability", "rig_world_m", "safety")

    def __init__(self, spec: RobotSpec, start: Start, dt_s: float):
        self.spec = spec
        self.robot = spec.robot()
        self.rate = spec.rate_config()
        self.start = start
        self.T_world_obj = start.T_world_obj
        self.T_obj_world = se3.inverse(start.T_world_obj)
        self.T_world_base = np.eye(4)
        self.q = start.q.copy()
        self.B = self.q.shape[0]
        self.dt_s = float(dt_s)
        self.time_s = 0.0
        self.safety = BatchSafetyLayer(spec.safety_config(self.dt_s), self.B, self.robot, self.rate, self.T_world_base)
        self._T_base_rig, self._J = self.robot.fk_jacobian_rig(self.q)
        self._qd_max = self.robot.speed_limits * self.rate.speed_fraction
        self._obj_speed = None if spec.object_joint_speed_deg_s is None else math.radians(spec.object_joint_speed_deg_s)
        # measurement health given by observe() (None until the engine calls it)
        self._last_meas_time = None
        self._n_lines = None
        self._quality = None
        s = np.linalg.svd(self._J, compute_uv=False)
        self.last_record = self._record(np.zeros((self.B, 6)), np.zeros((self.B, 6), bool), np.ones(self.B),
                                        np.ones(self.B), np.ones(self.B), s[:, -1], np.zeros(self.B),
                                        np.prod(s, axis=1), np.full(self.B, Outcome.OK.value, dtype=object))

    # --- the plant interface of stereovs.sim.plant ---------------------------------------
    @classmethod
    def validate_table(cls, table: dict, sc) -> None:
        """Check ``[robot]`` at load time, including the reachability of the scenario's start."""
        spec = parse_spec(table, sc.source)
        resolve_start(spec, sc, se3.inverse(np.asarray(sc.T_rig_obj_initial, float))[None])

    @classmethod
    def from_table(cls, table: dict, sc, T_obj_rig) -> "ViperPlant":
        spec = parse_spec(table, sc.source)
        T0 = np.asarray(T_obj_rig, float)
        if T0.ndim == 2:
            T0 = T0[None]
        return cls(spec, resolve_start(spec, sc, T0), sc.dt)

    def initial_record(self) -> dict:
        return {k: np.copy(v) for k, v in self.last_record.items()}

    @property
    def T_obj_rig(self) -> np.ndarray:
        """Current rig poses in the object frame, ``(B, 4, 4)``."""
        return self.T_obj_world @ self.T_world_base @ self._T_base_rig

    def observe(self, obs, vis, time_s: float) -> None:
        """Measurement health for the safety checks (engine hook, after each measurement).

        ``obs``: the :class:`~stereovs.control.base.Observation` (valid lines; line-fit
        residuals of both images when present); ``vis``: the true visibility (unused: the
        engine stops runs on it); ``time_s``: the time stamp of the measurement (s).
        """
        self._last_meas_time = float(time_s)
        self._n_lines = np.sum(np.asarray(obs.valid, bool), axis=1)
        res = np.zeros(self.B)
        for fit in (obs.fits_left, obs.fits_right):
            if fit is not None and fit.residual_rms is not None:
                r = np.asarray(fit.residual_rms, float).reshape(self.B, -1)
                res = np.maximum(res, np.max(np.where(np.isfinite(r), r, np.inf), axis=1))
        self._quality = fit_quality(res)

    def step_object_joints(self, q, rates, dt: float) -> np.ndarray:
        """The articulated object's joint motors: ``q + s · rates · dt`` (rad), ``rates (B, k)``
        rad/s scaled as a whole vector so that every ``|rate| ≤ object_joint_speed_deg_s``."""
        q = np.asarray(q, float)
        rates = np.asarray(rates, float)
        if self._obj_speed is None or rates.shape[-1] == 0:
            return q + rates * dt
        s = 1.0 / np.maximum(1.0, np.max(np.abs(rates), axis=-1) / self._obj_speed)
        return q + rates * s[..., None] * dt

    def step(self, twist, dt: float, active, runs=slice(None)):
        """Apply the rig twists ``(B, 6)`` (m/s, rad/s, rig frame) for ``dt`` seconds (the whole
        batch: the safety layer watches every run, so the plant does not declare ``moves_subsets``)."""
        act = np.asarray(active, bool)
        # before the first observe() there is no measurement: no lines, no quality (a stop, never a pass)
        never = self._n_lines is None
        tw, outcome, sp_scale, ac_scale = self.safety.limit_commands(
            np.asarray(twist, float), time_s=self.time_s, last_measurement_time_s=self._last_meas_time,
            n_features=np.zeros(self.B) if never else self._n_lines,
            quality=np.zeros(self.B) if never else self._quality, active=act)
        qd, smin, lam, manip = resolve_rate(self._J, tw, self.rate)
        qd, j_scale = saturate_joint_speeds(qd, self._qd_max)
        q_pred = self.q + qd * dt
        outcome = self.safety.crossings(outcome, q=self.q if self.spec.stop_at_joint_limit else None,
                                        q_next=q_pred, active=act)
        stop_names = list(SAFETY_OUTCOMES)
        stopped = np.isin(outcome, stop_names)
        qd = np.where((stopped | ~act)[:, None], 0.0, qd)
        q_new, qd_eff, clamped = integrate_joints(self.q, qd, dt, self.robot.lower, self.robot.upper)
        T_new, J_new = self.robot.fk_jacobian_rig(q_new)
        if self.safety.config.workspace is not None:
            p_now = (self.T_world_base @ self._T_base_rig)[:, :3, 3]
            p_next = (self.T_world_base @ T_new)[:, :3, 3]
            outcome = self.safety.crossings(outcome, p_now=p_now, p_next=p_next, active=act)
            ws = np.isin(outcome, stop_names) & ~stopped
            if ws.any():  # the arm holds its joints
                q_new = np.where(ws[:, None], self.q, q_new)
                qd_eff = np.where(ws[:, None], 0.0, qd_eff)
                clamped = np.where(ws[:, None], False, clamped)
                T_new = np.where(ws[:, None, None], self._T_base_rig, T_new)
                J_new = np.where(ws[:, None, None], self._J, J_new)
                stopped = stopped | ws
        tw = np.where(stopped[:, None], 0.0, tw)
        self.safety.commit(tw, outcome, act)
        self.q, self._T_base_rig, self._J = q_new, T_new, J_new
        self.time_s += dt
        self.last_record = self._record(qd_eff, clamped, j_scale, sp_scale, ac_scale, smin, lam, manip, outcome)
        run_outcome = np.where(act & stopped, outcome, "").astype(object)
        return ports.PlantStep(self.T_obj_rig, run_outcome, self.initial_record())

    def _record(self, qd, clamped, j_scale, sp_scale, ac_scale, smin, lam, manip, outcome) -> dict:
        return {
            "q_deg": np.degrees(self.q),
            "qd_deg_s": np.degrees(qd),
            "clamped": np.asarray(clamped, bool).astype(int),
            "joint_speed_scale": np.asarray(j_scale, float),
            "speed_scale": np.asarray(sp_scale, float),
            "accel_scale": np.asarray(ac_scale, float),
            "sigma_min": np.asarray(smin, float),
            "damping": np.asarray(lam, float),
            "manipulability": np.asarray(manip, float),
            "rig_world_m": (self.T_world_base @ self._T_base_rig)[:, :3, 3].copy(),
            "safety": np.asarray(outcome, dtype=object).copy(),
        }

    # --- outputs -------------------------------------------------------------------------
    @classmethod
    def write_outputs(cls, out_dir, scenario, result, summary: dict, figures: bool) -> None:
        """Add ``summary["robot"]`` (joints, clamps, saturation, safety events of run 0) and, with
        ``figures``, ``robot_joints.png`` (joint angles with limits, joint speeds with limits,
        clamp / saturation / safety-event marks)."""
        h = result.history
        if "robot_q_deg" not in h:
            return
        spec = parse_spec(dict(scenario.robot), scenario.source)
        robot = spec.robot()
        q = np.asarray(h["robot_q_deg"][:, 0], float)
        qd = np.asarray(h["robot_qd_deg_s"][:, 0], float)
        clamped = np.asarray(h["robot_clamped"][:, 0], int)
        jsc = np.asarray(h["robot_joint_speed_scale"][:, 0], float)
        ssc = np.asarray(h["robot_speed_scale"][:, 0], float)
        asc = np.asarray(h["robot_accel_scale"][:, 0], float)
        smin = np.asarray(h["robot_sigma_min"][:, 0], float)
        safety = [str(x) for x in h["robot_safety"][:, 0]]
        T_obj_rig0 = np.asarray(h["T_obj_rig"][0, 0], float)
        T_world_obj = robot.fk_rig(np.radians(q[0])) @ se3.inverse(T_obj_rig0)
        lo, hi = np.degrees(robot.lower), np.degrees(robot.upper)
        stops = [o.value for o in STOP_ORDER]
        events = [{"iteration": i, "outcome": s} for i, s in enumerate(safety) if s not in ("", "ok")]
        summary["robot"] = {
            "model": spec.model,
            "arm": robot.name,
            "object_world": {"translation_m": T_world_obj[:3, 3].tolist(),
                             "rotation_deg": np.degrees(so3.log(T_world_obj[:3, :3])).tolist()},
            "q_initial_deg": q[0].tolist(),
            "q_final_deg": q[-1].tolist(),
            "joint_range_deg": {"min": q.min(axis=0).tolist(), "max": q.max(axis=0).tolist()},
            "min_distance_to_joint_limits_deg": float(np.min(np.minimum(q - lo, hi - q))),
            "max_joint_speed_deg_s": np.max(np.abs(qd), axis=0).tolist(),
            "joint_speed_limits_deg_s": (np.degrees(robot.speed_limits) * spec.speed_fraction).tolist(),
            "clamped_steps": int(np.count_nonzero(clamped.any(axis=1))),
            "clamped_steps_per_joint": clamped.sum(axis=0).astype(int).tolist(),
            "joint_speed_saturated_steps": int(np.count_nonzero(jsc < 1.0)),
            "speed_limited_steps": int(np.count_nonzero(ssc < 1.0)),
            "accel_limited_steps": int(np.count_nonzero(asc < 1.0)),
            "min_sigma_min": float(np.min(smin)),
            "safety_stop": next((e["outcome"] for e in events if e["outcome"] in stops), None),
            "safety_events": events[:200],
            "safety_event_count": len(events),
        }
        if not figures:
            return
        from stereovs.sim.figures import pyplot_agg

        plt = pyplot_agg()
        it = np.arange(q.shape[0])
        t = it * scenario.dt
        fig, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
        for j in range(q.shape[1]):
            line, = axes[0].plot(t, q[:, j], label=f"q{j + 1}")
            for lim in (lo[j], hi[j]):
                if q[:, j].min() - 30 < lim < q[:, j].max() + 30:
                    axes[0].axhline(lim, color=line.get_color(), ls=":", lw=0.8)
            axes[1].plot(t, qd[:, j] / (np.degrees(robot.speed_limits[j]) * spec.speed_fraction), label=f"q̇{j + 1}")
        axes[0].set(title=f"{scenario.name} — {robot.name} joints (dotted: limits within 30°)", ylabel="deg")
        axes[0].legend(fontsize=8, ncol=6)
        axes[1].axhline(1.0, color="k", ls=":", lw=0.8)
        axes[1].axhline(-1.0, color="k", ls=":", lw=0.8)
        axes[1].set(title="joint speeds / speed limits", ylabel="fraction")
        axes[1].legend(fontsize=8, ncol=6)
        axes[2].plot(t, jsc, label="joint speed saturation factor")
        axes[2].plot(t, ssc, label="Cartesian speed limit factor")
        axes[2].plot(t, asc, label="acceleration limit factor")
        axes[2].plot(t, smin / max(float(np.max(smin)), 1e-12), label="σ_min(J_rig) (normalised)")
        ci = np.flatnonzero(clamped.any(axis=1))
        if ci.size:
            axes[2].scatter(t[ci], np.zeros(ci.size), marker="|", color="tab:red", label="joint clamped")
        for e in events:
            if e["outcome"] in stops:
                axes[2].axvline(t[e["iteration"]], color="tab:red", ls="--")
                axes[2].annotate(e["outcome"], (t[e["iteration"]], 0.5), rotation=90, fontsize=8, color="tab:red")
        axes[2].set(title="saturation, clamps and safety events", xlabel="time (s)", ylim=(-0.05, 1.1))
        axes[2].legend(fontsize=8)
        fig.tight_layout()
        path = Path(out_dir) / "robot_joints.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        summary.setdefault("figures", []).append(path.name)
