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

For the ``[visibility]`` layer (``docs/laws/visibility.md``), :meth:`ViperPlant.joint_rate_model`
gives the joints, the range the joint-limit stop allows and the damped least-squares map
``q̇ = G τ`` of step 2 (:func:`rate_map`), so that the layer keeps the joints inside that range.

Two optional hooks for the engine (no Python loop over runs either):
:meth:`ViperPlant.observe` (measurement health: time stamp, valid lines, fit residuals, for
the watchdog, ``min_lines`` and ``max_fit_residual_px`` checks) and
:meth:`ViperPlant.step_object_joints` (the articulated object's joint motors: the joint
law's rates, scaled as a whole vector to ``object_joint_speed_deg_s``, integrated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.robot import plant_outputs
from stereovs.robot.control import RateControlConfig, damping_factor, integrate_joints, resolve_rate, saturate_joint_speeds
from stereovs.robot.ik import IKError, solve_ik
from stereovs.robot.plant_spec import SAFETY_OUTCOMES, RobotSpec, fit_quality, parse_spec
from stereovs.robot.safety import BatchSafetyLayer
from stereovs.robot.safety_config import Outcome
from stereovs.sim import ports

#: tolerances of the start consistency check (q_initial_deg with a given object placement)
_CONSISTENCY_M = 1e-6
_CONSISTENCY_RAD = 1e-6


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


def rate_map(J, config: RateControlConfig) -> np.ndarray:
    """``G (..., n, 6)`` with ``q̇ = G τ``: the linear map of :func:`~stereovs.robot.control.resolve_rate`
    for rig Jacobians ``J (..., 6, n)`` — ``G = Σ_i σ_i/(σ_i² + λ²) v_i u_iᵀ`` (``J = U Σ Vᵀ``) with
    the damping ``λ(σ_min)`` of Chiaverini et al. 1994 (``config``). Summed column by column with
    elementwise products: a run's bits do not depend on the batch around it."""
    U, s, Vt = np.linalg.svd(np.asarray(J, float), full_matrices=False)
    lam = damping_factor(s[..., -1], config.sigma_threshold, config.max_damping)
    denom = s * s + (lam * lam)[..., None]
    gain = np.divide(s, denom, out=np.zeros_like(s), where=denom > 0)
    G = np.zeros(Vt.shape[:-2] + (Vt.shape[-1], U.shape[-2]))
    for i in range(s.shape[-1]):
        G += Vt[..., i, :, None] * (gain[..., i, None] * U[..., :, i])[..., None, :]
    return G


# --------------------------------------------------------------------------------------------
# the plant
# --------------------------------------------------------------------------------------------
class ViperPlant(ports.Plant):
    """B Viper arms carrying the rig, in lockstep (see the module docstring).

    Build with :meth:`from_table`. State: ``q (B, 6)`` rad, ``T_world_obj (B, 4, 4)``,
    ``time_s``; the last step's values are in :attr:`last_record`.
    """

    name = "viper"
    screens_commands = True  # the safety layer stops a non-finite command (non_finite_command)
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

    def joint_rate_model(self, runs=slice(None)) -> ports.JointRateModel:
        """The joints ``q (B', 6)`` (rad) of the runs ``runs`` now, the range the joint-limit stop
        allows (hard limits less ``joint_margin_deg`` with ``stop_at_joint_limit``, else the hard
        limits where the joints are clamped) and ``G = rate_map(J_rig(q))``: the joint rates
        :meth:`step` will command for a screw ``τ`` are ``s · G τ``, ``s ∈ (0, 1]`` the Cartesian and
        joint speed scalings (an acceleration limit, when set, blends in the previous screw)."""
        m = math.radians(self.spec.joint_margin_deg) if self.spec.stop_at_joint_limit else 0.0
        return ports.JointRateModel(self.q[runs].copy(), self.robot.lower + m, self.robot.upper - m,
                                    rate_map(self._J[runs], self.rate))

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
        """``summary["robot"]`` and, with ``figures``, ``robot_joints.png``
        (:func:`stereovs.robot.plant_outputs.write_outputs`)."""
        plant_outputs.write_outputs(out_dir, scenario, result, summary, figures)
