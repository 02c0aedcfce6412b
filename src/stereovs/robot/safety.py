"""A safety layer between any servo law and any robot.

The law produces a rig body twist ``τ = (V, Ω)`` (m/s, rad/s, rig frame); the layer gets it
with a :class:`SafetyContext` (time, measurement health, robot state) and returns a
:class:`SafetyDecision`: either the command, possibly limited, or **zero velocity**, with
a named :class:`Outcome`. Checks, in this order (the first stop wins):

==================== =========================================================================
outcome              trigger
==================== =========================================================================
non_finite_command   any component of τ is NaN or infinite
watchdog             no new measurement for more than ``watchdog_timeout_s``
                     (``time_s − last_measurement_time_s``; no measurement at all also trips it)
feature_lost         fewer than ``min_features`` features tracked
low_quality          measurement quality below ``min_quality``
singular             the reconstruction/pose is flagged singular, or its condition number
                     exceeds ``max_condition_number``
(limits)             τ scaled to ``max_linear_speed_m_s`` / ``max_angular_speed_rad_s`` (one
                     common factor, the screw direction is kept: ``speed_limited``), then its
                     change since the previous command limited to the acceleration bounds
                     times ``dt_s`` (``accel_limited``)
joint_limit          the joint velocity the arm would execute (same DLS + saturation as
                     :mod:`stereovs.robot.control`) takes a joint past ``[q_min + margin,
                     q_max − margin]`` within ``dt_s``, or further past it if already out
workspace            the rig origin would leave the workspace (box or sphere, world frame)
                     within ``dt_s`` (pose predicted as ``T_world_rig · exp(τ dt_s)``), or go
                     further out if already outside
==================== =========================================================================

Stops bypass the acceleration limit (an emergency stop is immediate). With ``latch=True``
the first stop holds (outcome repeated, detail "latched") until :meth:`SafetyLayer.reset`.
A check whose input is absent from the context is a programming error and raises
:class:`~stereovs.errors.StereovsError` (the layer never passes a command unchecked).

The checks are written once, batch-first, in :class:`BatchSafetyLayer` (B runs in lockstep:
the simulator's arm plant); :class:`SafetyLayer` is a batch of one with a
:class:`SafetyContext` in and a :class:`SafetyDecision` (with the reason and its numbers) out.
The outcomes, the workspaces and :class:`SafetyConfig` are in :mod:`stereovs.robot.safety_config`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import se3
from stereovs.robot.control import RateControlConfig, resolve_rate, saturate_joint_speeds
from stereovs.robot.dh import DHRobot, as_joint_array
from stereovs.robot.safety_config import STOP_ORDER, Outcome, SafetyConfig

__all__ = ["SafetyContext", "SafetyDecision", "SafetyLayer", "BatchDecision", "BatchSafetyLayer"]


@dataclass(frozen=True)
class SafetyContext:
    """What the layer knows when a command arrives.

    ``time_s``                    current time (s, any monotonic clock).
    ``last_measurement_time_s``   time of the newest measurement used by the law (s), or None.
    ``n_features``                number of features tracked in the measurement.
    ``quality``                   measurement quality score (same scale as ``min_quality``).
    ``singular``                  True if the reconstruction or pose was degenerate.
    ``condition_number``          condition number of the reconstruction/pose problem.
    ``q``                         current joint vector (rad), needed by the joint-limit check.
    ``T_world_rig``               current rig pose (4×4, world frame) for the workspace check;
                                  if None it is computed from ``q`` by forward kinematics.
    """

    time_s: float
    last_measurement_time_s: float | None = None
    n_features: int | None = None
    quality: float | None = None
    singular: bool = False
    condition_number: float | None = None
    q: np.ndarray | None = None
    T_world_rig: np.ndarray | None = None


@dataclass(frozen=True)
class SafetyDecision:
    """Result of :meth:`SafetyLayer.filter`.

    ``command`` twist to send (6,) (zero when stopped); ``outcome`` the :class:`Outcome`;
    ``stopped``; ``scale`` factor applied by the speed limit (1 when not limited);
    ``limited`` every limiting outcome applied (speed and/or acceleration); ``detail`` a
    human-readable reason with the numbers.
    """

    command: np.ndarray
    outcome: Outcome
    stopped: bool
    scale: float = 1.0
    limited: tuple[Outcome, ...] = ()
    detail: str = ""


@dataclass(frozen=True)
class BatchDecision:
    """Result of :meth:`BatchSafetyLayer.filter` for ``B`` runs.

    ``command (B, 6)`` twists to send (zero where stopped); ``outcome (B,)`` object array of
    :class:`Outcome` string values (``"ok"``, ``"speed_limited"``, ``"accel_limited"`` or a stop
    name); ``stopped (B,)``; ``speed_scale (B,)`` factor of the Cartesian speed limit (1 = not
    limited); ``accel_scale (B,)`` factor applied to the change of command (1 = not limited);
    ``qd (B, n)`` the joint velocity (rad/s) the arm executes for this command — DLS and joint
    speed saturation, zero where stopped — or None without a robot; ``q_next (B, n)`` the joints
    predicted after ``dt_s`` (rad, before any stop; None without a robot) and ``p_next (B, 3)``
    the predicted rig origin (world, m; None without a workspace), which the checks used.
    """

    command: np.ndarray
    outcome: np.ndarray
    stopped: np.ndarray
    speed_scale: np.ndarray
    accel_scale: np.ndarray
    qd: np.ndarray | None = None
    q_next: np.ndarray | None = None
    p_next: np.ndarray | None = None


def _batch_values(name, v, B, dtype=float):
    if v is None:
        return None
    a = np.asarray(v, dtype=dtype)
    try:
        return np.broadcast_to(a, (B,)).copy()
    except ValueError:
        raise StereovsError(f"BatchSafetyLayer: {name} must be a scalar or have shape ({B},), got {a.shape}") from None


@dataclass
class BatchSafetyLayer:
    """The safety checks of the module docstring for ``batch`` runs in lockstep, with no Python
    loop over runs (the one implementation: :class:`SafetyLayer` is a batch of one).

    The per-run state — previous command for the acceleration limit, latched stop — is kept
    in arrays. Stops zero the command; runs outside ``active`` are
    left untouched (command zero, outcome ``"ok"``, state unchanged).

    The work is split so that a simulated arm can reuse what it computes anyway:
    :meth:`limit_commands` (command and measurement checks, speed and acceleration limits),
    then :meth:`crossings` (joint-limit and workspace predictions from the joints and rig
    positions the arm would reach), then :meth:`commit` (state update). :meth:`filter` runs
    the three with the DLS + saturation prediction of :class:`SafetyLayer`.
    """

    config: SafetyConfig
    batch: int
    robot: DHRobot | None = None
    rate_config: RateControlConfig = field(default_factory=RateControlConfig)
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        if not isinstance(self.config, SafetyConfig):
            raise ConfigError(f"BatchSafetyLayer.config: expected a SafetyConfig, got {self.config!r}")
        if isinstance(self.batch, bool) or not isinstance(self.batch, (int, np.integer)) or self.batch < 1:
            raise ConfigError(f"BatchSafetyLayer.batch: expected an integer ≥ 1, got {self.batch!r}")
        T = np.asarray(self.T_world_base, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(f"BatchSafetyLayer.T_world_base: expected a finite 4×4 transform, got shape {T.shape}")
        self.T_world_base = T
        self.batch = int(self.batch)
        self.reset()

    def reset(self, mask=None) -> None:
        """Forget the previous commands and release latched stops (of the runs in ``mask``)."""
        if mask is None:
            self._previous = np.zeros((self.batch, 6))
            self._latched = np.full(self.batch, "", dtype=object)
        else:
            m = np.asarray(mask, bool)
            self._previous[m] = 0.0
            self._latched[m] = ""

    @property
    def previous_command(self) -> np.ndarray:
        """The last commands let through, ``(B, 6)`` (zero after a stop or reset)."""
        return self._previous.copy()

    @property
    def latched(self) -> np.ndarray:
        """The latched stop of each run (``""`` = none), ``(B,)``."""
        return self._latched.copy()

    # ------------------------------------------------------------------------------------
    def limit_commands(self, commands, *, time_s, last_measurement_time_s=None, n_features=None, quality=None,
                       singular=None, condition_number=None, active=None):
        """Checks that need no kinematics, then the speed and acceleration limits.

        ``commands (B, 6)`` rig twists (m/s, rad/s); the other inputs are scalars or ``(B,)``
        arrays with the meaning of :class:`SafetyContext` fields (a check whose input is None
        while its threshold is set raises). Returns
        ``(command (B, 6), outcome (B,), speed_scale (B,), accel_scale (B,))`` — the
        command is zero and the outcome a stop name where a check stopped the run.
        """
        cfg, B = self.config, self.batch
        tw = np.asarray(commands, dtype=float)
        if tw.shape != (B, 6):
            raise StereovsError(f"BatchSafetyLayer: commands must have shape ({B}, 6), got {tw.shape}")
        act = np.ones(B, bool) if active is None else np.asarray(active, bool)
        outcome = np.full(B, "", dtype=object)

        def stop(mask, name):
            outcome[(outcome == "") & act & mask] = name

        stop(self._latched != "", "latched")
        stop(~np.all(np.isfinite(tw), axis=1), Outcome.NON_FINITE_COMMAND.value)
        if cfg.watchdog_timeout_s is not None:
            last = _batch_values("last_measurement_time_s", np.nan if last_measurement_time_s is None
                                 else last_measurement_time_s, B)
            age = _batch_values("time_s", time_s, B) - last
            stop(~np.isfinite(age) | (age > cfg.watchdog_timeout_s), Outcome.WATCHDOG.value)
        if cfg.min_features is not None:
            if n_features is None:
                raise StereovsError("BatchSafetyLayer: n_features is required because SafetyConfig.min_features is set")
            stop(_batch_values("n_features", n_features, B) < cfg.min_features, Outcome.FEATURE_LOST.value)
        if cfg.min_quality is not None:
            if quality is None:
                raise StereovsError("BatchSafetyLayer: quality is required because SafetyConfig.min_quality is set")
            stop(~(_batch_values("quality", quality, B) >= cfg.min_quality), Outcome.LOW_QUALITY.value)
        if singular is not None:
            stop(_batch_values("singular", singular, B, bool), Outcome.SINGULAR.value)
        if cfg.max_condition_number is not None and condition_number is not None:
            stop(~(_batch_values("condition_number", condition_number, B) <= cfg.max_condition_number),
                 Outcome.SINGULAR.value)
        latched = outcome == "latched"
        outcome[latched] = self._latched[latched]
        stopped = outcome != ""
        tw = np.where(stopped[:, None] | ~act[:, None], 0.0, tw)

        scale = np.ones(B)
        lin, ang = np.linalg.norm(tw[:, :3], axis=1), np.linalg.norm(tw[:, 3:], axis=1)
        if cfg.max_linear_speed_m_s is not None:
            over = lin > cfg.max_linear_speed_m_s
            scale = np.where(over, np.minimum(scale, cfg.max_linear_speed_m_s / np.where(over, lin, 1.0)), scale)
        if cfg.max_angular_speed_rad_s is not None:
            over = ang > cfg.max_angular_speed_rad_s
            scale = np.where(over, np.minimum(scale, cfg.max_angular_speed_rad_s / np.where(over, ang, 1.0)), scale)
        tw = tw * scale[:, None]
        delta = tw - self._previous
        ds = np.ones(B)
        dl, da = np.linalg.norm(delta[:, :3], axis=1), np.linalg.norm(delta[:, 3:], axis=1)
        if cfg.max_linear_accel_m_s2 is not None:
            cap = cfg.max_linear_accel_m_s2 * cfg.dt_s
            ds = np.where(dl > cap, np.minimum(ds, cap / np.where(dl > cap, dl, 1.0)), ds)
        if cfg.max_angular_accel_rad_s2 is not None:
            cap = cfg.max_angular_accel_rad_s2 * cfg.dt_s
            ds = np.where(da > cap, np.minimum(ds, cap / np.where(da > cap, da, 1.0)), ds)
        ds = np.where(stopped | ~act, 1.0, ds)  # a stop is immediate
        tw = np.where((ds < 1.0)[:, None], self._previous + ds[:, None] * delta, tw)
        ok = act & ~stopped
        outcome[ok] = Outcome.OK.value
        outcome[ok & (scale < 1.0)] = Outcome.SPEED_LIMITED.value
        outcome[ok & (ds < 1.0)] = Outcome.ACCEL_LIMITED.value
        outcome[~act] = Outcome.OK.value
        return tw, outcome, np.where(act, scale, 1.0), ds

    def joint_limit_excess(self, q, q_next) -> np.ndarray:
        """``(B, n)``: True for each joint whose ``q_next`` is past ``[q_min + margin, q_max − margin]``
        and not closer to the allowed range than ``q`` (a joint already out may move back)."""
        if self.robot is None:
            raise StereovsError("BatchSafetyLayer: the joint-limit check needs a robot")
        lo = self.robot.lower + self.config.joint_margin
        hi = self.robot.upper - self.config.joint_margin
        out_now = np.maximum(lo - q, 0.0) + np.maximum(q - hi, 0.0)
        out_next = np.maximum(lo - q_next, 0.0) + np.maximum(q_next - hi, 0.0)
        return (out_next > 0) & (out_next >= out_now)

    def joint_limit_violations(self, q, q_next) -> np.ndarray:
        """``(B,)``: True where a joint would cross its limit (:meth:`joint_limit_excess`)."""
        return np.any(self.joint_limit_excess(q, q_next), axis=-1)

    def workspace_violations(self, p_now, p_next) -> np.ndarray:
        """True where the rig origin ``p_next (B, 3)`` (world, m) is outside the workspace and not
        closer to it than ``p_now``; all False without a workspace."""
        ws = self.config.workspace
        if ws is None:
            return np.zeros(np.shape(p_now)[0], bool)
        v_now, v_next = ws.violation(p_now), ws.violation(p_next)
        return (v_next > 0) & (v_next >= v_now)

    def crossings(self, outcome, *, q=None, q_next=None, p_now=None, p_next=None, active=None) -> np.ndarray:
        """Mark ``joint_limit`` then ``workspace`` stops in ``outcome (B,)`` (a copy) for the runs not
        stopped yet; skips the joint check when ``q`` is None and the workspace check when
        ``p_now`` is None or no workspace is configured."""
        out = np.asarray(outcome, dtype=object).copy()
        act = np.ones(out.shape[0], bool) if active is None else np.asarray(active, bool)
        free = act & ~np.isin(out, [o.value for o in STOP_ORDER])
        if q is not None:
            jl = free & self.joint_limit_violations(q, q_next)
            out[jl] = Outcome.JOINT_LIMIT.value
            free &= ~jl
        if self.config.workspace is not None and p_now is not None:
            if p_next is None:
                raise StereovsError("BatchSafetyLayer: the workspace check needs the predicted rig positions p_next")
            out[free & self.workspace_violations(p_now, p_next)] = Outcome.WORKSPACE.value
        return out

    def commit(self, command, outcome, active=None) -> None:
        """Remember the commands let through (zero where stopped) and latch new stops."""
        act = np.ones(self.batch, bool) if active is None else np.asarray(active, bool)
        stopped = np.isin(np.asarray(outcome, dtype=object), [o.value for o in STOP_ORDER])
        self._previous = np.where(act[:, None], np.where(stopped[:, None], 0.0, command), self._previous)
        if self.config.latch:
            self._latched = np.where(act & stopped & (self._latched == ""), outcome, self._latched)

    # ------------------------------------------------------------------------------------
    def filter(self, commands, *, time_s, last_measurement_time_s=None, n_features=None, quality=None,
               singular=None, condition_number=None, q=None, T_world_rig=None, active=None) -> BatchDecision:
        """All checks for ``B`` runs (the module docstring's order).

        With a robot, ``q (B, n)`` is required and the executed joint velocity is predicted by
        DLS and saturation (returned as ``qd``); the rig pose for the workspace check is
        ``T_world_rig (B, 4, 4)`` if given, else forward kinematics of ``q``, and its prediction
        is ``T_world_rig · exp(τ dt_s)``.
        """
        cfg, B = self.config, self.batch
        act = np.ones(B, bool) if active is None else np.asarray(active, bool)
        tw, outcome, scale, ds = self.limit_commands(
            commands, time_s=time_s, last_measurement_time_s=last_measurement_time_s, n_features=n_features,
            quality=quality, singular=singular, condition_number=condition_number, active=act)
        qd = None
        q_now = q_next = None
        T = None
        if self.robot is not None:
            if q is None:
                raise StereovsError("BatchSafetyLayer.filter: q is required when the layer has a robot")
            q_now = as_joint_array("q", q, self.robot.n_joints)
            T_base, J = self.robot.fk_jacobian_rig(q_now)
            qd, _, _, _ = resolve_rate(J, tw, self.rate_config)
            qd, _ = saturate_joint_speeds(qd, self.robot.speed_limits * self.rate_config.speed_fraction)
            q_next = q_now + qd * cfg.dt_s
            T = self.T_world_base @ T_base
        p_now = p_next = None
        if cfg.workspace is not None:
            if T_world_rig is not None:
                T = np.asarray(T_world_rig, dtype=float)
            if T is None:
                raise StereovsError("BatchSafetyLayer.filter: the workspace check needs T_world_rig (or q and a robot)")
            p_now = T[:, :3, 3]
            p_next = (T @ se3.exp(tw * cfg.dt_s))[:, :3, 3]
        outcome = self.crossings(outcome, q=q_now, q_next=q_next, p_now=p_now, p_next=p_next, active=act)
        stopped = np.isin(outcome, [o.value for o in STOP_ORDER])
        tw = np.where(stopped[:, None], 0.0, tw)
        if qd is not None:
            qd = np.where(stopped[:, None] | ~act[:, None], 0.0, qd)
        self.commit(tw, outcome, act)
        return BatchDecision(tw, outcome, stopped, np.where(stopped, 0.0, scale), ds, qd, q_next, p_next)


# ------------------------------------------------------------------------------------------
# one run: a batch of one, with the reason of every decision
# ------------------------------------------------------------------------------------------
def _require(context: SafetyContext, name: str, setting: str):
    v = getattr(context, name)
    if v is None:
        raise StereovsError(f"SafetyLayer.filter: context.{name} is required because SafetyConfig.{setting} is set")
    return v


@dataclass
class SafetyLayer:
    """Stateful filter of one run's rig-twist commands (see the module docstring): a
    :class:`BatchSafetyLayer` of one run, which adds the reason of each decision.

    ``robot`` (optional) enables the joint-limit check and lets the workspace check use
    forward kinematics; ``rate_config`` must match the one of the arm's resolved-rate
    controller so that the predicted q̇ is the executed one; ``T_world_base`` places the arm
    in the world frame of the workspace (default identity).
    """

    config: SafetyConfig = field(default_factory=SafetyConfig)
    robot: DHRobot | None = None
    rate_config: RateControlConfig = field(default_factory=RateControlConfig)
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    _batch: BatchSafetyLayer = field(init=False, repr=False)
    _stop_detail: str = field(default="", init=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.config, SafetyConfig):
            raise ConfigError(f"SafetyLayer.config: expected a SafetyConfig, got {self.config!r}")
        T = np.asarray(self.T_world_base, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(f"SafetyLayer.T_world_base: expected a finite 4×4 transform, got shape {T.shape}")
        self.T_world_base = T
        self._batch = BatchSafetyLayer(self.config, 1, self.robot, self.rate_config, T)

    def reset(self) -> None:
        """Forget the previous command (acceleration reference) and release a latched stop."""
        self._batch.reset()
        self._stop_detail = ""

    @property
    def previous_command(self) -> np.ndarray:
        """The last command let through (zero after a stop or reset)."""
        return self._batch.previous_command[0]

    def filter(self, command, context: SafetyContext) -> SafetyDecision:
        """Check and limit one rig twist command ``(V, Ω)`` (m/s, rad/s, rig frame)."""
        cfg = self.config
        if not isinstance(context, SafetyContext):
            raise StereovsError(f"SafetyLayer.filter: context must be a SafetyContext, got {type(context).__name__}")
        try:
            tw, numeric = np.asarray(command, dtype=float), True
        except (TypeError, ValueError):
            tw, numeric = np.full(6, np.nan), False  # stopped as a non-finite command
        if tw.shape != (6,):
            raise StereovsError(f"SafetyLayer.filter: command must be a twist of shape (6,), got {tw.shape}")
        # every input a configured check needs must be there, whatever the outcome
        q = T = None
        if self.robot is not None:
            if context.q is None:
                raise StereovsError("SafetyLayer.filter: context.q is required when the layer has a robot "
                                    "(joint-limit check)")
            q = as_joint_array("context.q", context.q, self.robot.n_joints)[None]
        if cfg.min_features is not None:
            _require(context, "n_features", "min_features")
        if cfg.min_quality is not None:
            _require(context, "quality", "min_quality")
        if cfg.workspace is not None:
            if context.T_world_rig is not None:
                T = np.asarray(context.T_world_rig, dtype=float)
                if T.shape != (4, 4):
                    raise StereovsError(f"SafetyLayer.filter: context.T_world_rig must be 4×4, got {T.shape}")
                T = T[None]
            elif q is None:
                raise StereovsError("SafetyLayer.filter: the workspace check needs context.T_world_rig "
                                    "(or context.q and a robot)")
        latched = self._batch.latched[0] != ""
        d = self._batch.filter(tw[None], time_s=context.time_s, last_measurement_time_s=context.last_measurement_time_s,
                               n_features=context.n_features, quality=context.quality, singular=bool(context.singular),
                               condition_number=context.condition_number, q=q, T_world_rig=T)
        outcome = Outcome(d.outcome[0])
        if latched:
            return SafetyDecision(np.zeros(6), outcome, True, 0.0, (), f"latched: {self._stop_detail}")
        if d.stopped[0]:
            self._stop_detail = self._reason(outcome, tw if numeric else command, numeric, context, q, d)
            return SafetyDecision(np.zeros(6), outcome, True, 0.0, (), self._stop_detail)
        scale, ds = float(d.speed_scale[0]), float(d.accel_scale[0])
        limited = tuple(o for o, on in ((Outcome.SPEED_LIMITED, scale < 1.0), (Outcome.ACCEL_LIMITED, ds < 1.0)) if on)
        detail = ", ".join(f"speed scaled by {scale:.4g}" if o is Outcome.SPEED_LIMITED else f"change scaled by {ds:.4g}"
                           for o in limited)
        return SafetyDecision(d.command[0].copy(), outcome, False, scale, limited, detail)

    def _reason(self, outcome: Outcome, command, numeric: bool, context: SafetyContext, q, d: BatchDecision) -> str:
        """The human-readable reason of a stop, with the numbers that triggered it."""
        cfg = self.config
        if outcome is Outcome.NON_FINITE_COMMAND:
            return (f"command has non-finite components: {command.tolist()}" if numeric
                    else f"command is not numeric: {command!r}")
        if outcome is Outcome.WATCHDOG:
            last = context.last_measurement_time_s
            if last is None:
                return "no measurement received yet"
            return f"last measurement is {float(context.time_s) - float(last):.4g} s old (timeout {cfg.watchdog_timeout_s:g} s)"
        if outcome is Outcome.FEATURE_LOST:
            return f"{context.n_features} features tracked, {cfg.min_features} required"
        if outcome is Outcome.LOW_QUALITY:
            return f"quality {float(context.quality):.4g} below {cfg.min_quality:g}"
        if outcome is Outcome.SINGULAR:
            if context.singular:
                return "reconstruction flagged singular"
            return f"condition number {float(context.condition_number):.4g} above {cfg.max_condition_number:g}"
        if outcome is Outcome.JOINT_LIMIT:
            j = int(np.flatnonzero(self._batch.joint_limit_excess(q, d.q_next)[0])[0])
            lo, hi = self.robot.lower[j] + cfg.joint_margin, self.robot.upper[j] - cfg.joint_margin
            return (f"joint {j + 1} would reach {np.degrees(d.q_next[0, j]):.3f}° within {cfg.dt_s:g} s "
                    f"(allowed [{np.degrees(lo):.3f}°, {np.degrees(hi):.3f}°])")
        p = d.p_next[0]  # workspace
        return (f"rig origin would be {float(cfg.workspace.violation(p)) * 1000:.2f} mm outside the workspace at "
                f"{np.round(p, 4).tolist()} m within {cfg.dt_s:g} s")
