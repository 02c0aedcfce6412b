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
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import se3
from stereovs.robot.control import RateControlConfig, resolve_rate, saturate_joint_speeds
from stereovs.robot.dh import DHRobot, as_joint_array


class Outcome(str, enum.Enum):
    """Named outcomes of :meth:`SafetyLayer.filter` (the value is the stable string name)."""

    OK = "ok"
    SPEED_LIMITED = "speed_limited"
    ACCEL_LIMITED = "accel_limited"
    NON_FINITE_COMMAND = "non_finite_command"
    WATCHDOG = "watchdog"
    FEATURE_LOST = "feature_lost"
    LOW_QUALITY = "low_quality"
    SINGULAR = "singular"
    JOINT_LIMIT = "joint_limit"
    WORKSPACE = "workspace"

    def __str__(self) -> str:
        return self.value

    @property
    def is_stop(self) -> bool:
        """True for the outcomes that zero the command."""
        return self not in (Outcome.OK, Outcome.SPEED_LIMITED, Outcome.ACCEL_LIMITED)


def _check_vec3(owner, name, value):
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name}: expected 3 numbers, got {value!r}") from None
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise ConfigError(f"{owner}.{name}: expected 3 finite numbers, got {value!r}")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class BoxWorkspace:
    """Axis-aligned box in the world frame, ``lower ≤ p ≤ upper`` component-wise (m)."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def __post_init__(self):
        lo = _check_vec3("BoxWorkspace", "lower", self.lower)
        hi = _check_vec3("BoxWorkspace", "upper", self.upper)
        if not all(a < b for a, b in zip(lo, hi)):
            raise ConfigError(f"BoxWorkspace: lower must be < upper on every axis, got lower={lo}, upper={hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def violation(self, p) -> np.ndarray:
        """Euclidean distance (m) from ``p (..., 3)`` to the box (0 inside)."""
        p = np.asarray(p, dtype=float)
        out = np.maximum(np.asarray(self.lower) - p, 0.0) + np.maximum(p - np.asarray(self.upper), 0.0)
        return np.linalg.norm(out, axis=-1)


@dataclass(frozen=True)
class SphereWorkspace:
    """Ball ``‖p − center‖ ≤ radius`` in the world frame (m)."""

    center: tuple[float, float, float]
    radius: float

    def __post_init__(self):
        c = _check_vec3("SphereWorkspace", "center", self.center)
        if not isinstance(self.radius, (int, float)) or not np.isfinite(self.radius) or self.radius <= 0:
            raise ConfigError(f"SphereWorkspace.radius: must be a positive number of metres, got {self.radius!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", float(self.radius))

    def violation(self, p) -> np.ndarray:
        """Distance (m) of ``p (..., 3)`` outside the ball (0 inside)."""
        d = np.linalg.norm(np.asarray(p, dtype=float) - np.asarray(self.center), axis=-1)
        return np.maximum(d - self.radius, 0.0)


def _positive_or_none(name, v, allow_zero=False):
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) \
            or v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(f"SafetyConfig.{name}: expected a {'non-negative' if allow_zero else 'positive'} "
                          f"number or None, got {v!r}")


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the :class:`SafetyLayer`. ``None`` disables a check.

    ``dt_s``                     control period (s): the prediction horizon of the joint-limit
                                 and workspace checks and the time step of the acceleration
                                 limit (> 0).
    ``watchdog_timeout_s``       maximum age of the last measurement (s).
    ``min_features``             minimum number of tracked features (e.g. 3 lines for the
                                 thesis's translation law, 2 for rotation only).
    ``min_quality``              minimum measurement quality (the caller's score, e.g. the
                                 fraction of inliers or of matched edge points).
    ``max_condition_number``     largest acceptable condition number of the reconstruction
                                 (checked when the context gives one).
    ``max_linear_speed_m_s``     Cartesian speed limit on ‖V‖ (m/s).
    ``max_angular_speed_rad_s``  speed limit on ‖Ω‖ (rad/s).
    ``max_linear_accel_m_s2``    limit on ‖ΔV‖/dt_s between successive commands (m/s²).
    ``max_angular_accel_rad_s2`` limit on ‖ΔΩ‖/dt_s (rad/s²).
    ``workspace``                :class:`BoxWorkspace` or :class:`SphereWorkspace` (world).
    ``joint_margin``             distance (rad) kept from each joint limit (≥ 0).
    ``latch``                    hold the first stop until :meth:`SafetyLayer.reset`.
    """

    dt_s: float = 0.04
    watchdog_timeout_s: float | None = 0.2
    min_features: int | None = 3
    min_quality: float | None = 0.5
    max_condition_number: float | None = 1e6
    max_linear_speed_m_s: float | None = 0.25
    max_angular_speed_rad_s: float | None = np.pi / 2
    max_linear_accel_m_s2: float | None = None
    max_angular_accel_rad_s2: float | None = None
    workspace: BoxWorkspace | SphereWorkspace | None = None
    joint_margin: float = 0.0
    latch: bool = False

    def __post_init__(self):
        _positive_or_none("dt_s", self.dt_s)
        if self.dt_s is None:
            raise ConfigError("SafetyConfig.dt_s: the control period is required (s), got None")
        for name in ("watchdog_timeout_s", "max_condition_number", "max_linear_speed_m_s",
                     "max_angular_speed_rad_s", "max_linear_accel_m_s2", "max_angular_accel_rad_s2"):
            _positive_or_none(name, getattr(self, name))
        _positive_or_none("min_quality", self.min_quality, allow_zero=True)
        _positive_or_none("joint_margin", self.joint_margin, allow_zero=True)
        if self.min_features is not None and (isinstance(self.min_features, bool) or
                                              not isinstance(self.min_features, (int, np.integer))
                                              or self.min_features < 0):
            raise ConfigError(f"SafetyConfig.min_features: expected an integer ≥ 0 or None, got {self.min_features!r}")
        if self.workspace is not None and not isinstance(self.workspace, (BoxWorkspace, SphereWorkspace)):
            raise ConfigError(f"SafetyConfig.workspace: expected BoxWorkspace, SphereWorkspace or None, "
                              f"got {self.workspace!r}")
        if not isinstance(self.latch, bool):
            raise ConfigError(f"SafetyConfig.latch: expected True or False, got {self.latch!r}")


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


@dataclass
class SafetyLayer:
    """Stateful filter of rig-twist commands (see the module docstring).

    ``robot`` (optional) enables the joint-limit check and lets the workspace check use
    forward kinematics; ``rate_config`` must match the one of the arm's resolved-rate
    controller so that the predicted q̇ is the executed one; ``T_world_base`` places the arm
    in the world frame of the workspace (default identity).
    """

    config: SafetyConfig = field(default_factory=SafetyConfig)
    robot: DHRobot | None = None
    rate_config: RateControlConfig = field(default_factory=RateControlConfig)
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    _previous: np.ndarray = field(default_factory=lambda: np.zeros(6), init=False, repr=False)
    _latched: SafetyDecision | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.config, SafetyConfig):
            raise ConfigError(f"SafetyLayer.config: expected a SafetyConfig, got {self.config!r}")
        T = np.asarray(self.T_world_base, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(f"SafetyLayer.T_world_base: expected a finite 4×4 transform, got shape {T.shape}")
        self.T_world_base = T

    def reset(self) -> None:
        """Forget the previous command (acceleration reference) and release a latched stop."""
        self._previous = np.zeros(6)
        self._latched = None

    @property
    def previous_command(self) -> np.ndarray:
        """The last command let through (zero after a stop or reset)."""
        return self._previous.copy()

    # ------------------------------------------------------------------------------------
    def _stop(self, outcome: Outcome, detail: str) -> SafetyDecision:
        d = SafetyDecision(np.zeros(6), outcome, True, 0.0, (), detail)
        self._previous = np.zeros(6)
        if self.config.latch:
            self._latched = d
        return d

    def filter(self, command, context: SafetyContext) -> SafetyDecision:
        """Check and limit one rig twist command ``(V, Ω)`` (m/s, rad/s, rig frame)."""
        cfg = self.config
        if not isinstance(context, SafetyContext):
            raise StereovsError(f"SafetyLayer.filter: context must be a SafetyContext, got {type(context).__name__}")
        try:
            tw = np.asarray(command, dtype=float)
        except (TypeError, ValueError):
            return self._stop(Outcome.NON_FINITE_COMMAND, f"command is not numeric: {command!r}")
        if tw.shape != (6,):
            raise StereovsError(f"SafetyLayer.filter: command must be a twist of shape (6,), got {tw.shape}")
        if self._latched is not None:
            d = self._latched
            return SafetyDecision(np.zeros(6), d.outcome, True, 0.0, (), f"latched: {d.detail}")
        if not np.all(np.isfinite(tw)):
            return self._stop(Outcome.NON_FINITE_COMMAND, f"command has non-finite components: {tw.tolist()}")

        if cfg.watchdog_timeout_s is not None:
            last = context.last_measurement_time_s
            if last is None:
                return self._stop(Outcome.WATCHDOG, "no measurement received yet")
            age = float(context.time_s) - float(last)
            if not np.isfinite(age) or age > cfg.watchdog_timeout_s:
                return self._stop(Outcome.WATCHDOG, f"last measurement is {age:.4g} s old "
                                                    f"(timeout {cfg.watchdog_timeout_s:g} s)")
        if cfg.min_features is not None:
            nf = _require(context, "n_features", "min_features")
            if nf < cfg.min_features:
                return self._stop(Outcome.FEATURE_LOST, f"{nf} features tracked, {cfg.min_features} required")
        if cfg.min_quality is not None:
            qual = float(_require(context, "quality", "min_quality"))
            if not qual >= cfg.min_quality:  # NaN quality fails too
                return self._stop(Outcome.LOW_QUALITY, f"quality {qual:.4g} below {cfg.min_quality:g}")
        if context.singular:
            return self._stop(Outcome.SINGULAR, "reconstruction flagged singular")
        if cfg.max_condition_number is not None and context.condition_number is not None:
            cond = float(context.condition_number)
            if not cond <= cfg.max_condition_number:
                return self._stop(Outcome.SINGULAR, f"condition number {cond:.4g} above "
                                                    f"{cfg.max_condition_number:g}")

        # --- limits (the command stays non-zero) -------------------------------------------
        limited: list[Outcome] = []
        scale = 1.0
        lin, ang = np.linalg.norm(tw[:3]), np.linalg.norm(tw[3:])
        if cfg.max_linear_speed_m_s is not None and lin > cfg.max_linear_speed_m_s:
            scale = min(scale, cfg.max_linear_speed_m_s / lin)
        if cfg.max_angular_speed_rad_s is not None and ang > cfg.max_angular_speed_rad_s:
            scale = min(scale, cfg.max_angular_speed_rad_s / ang)
        if scale < 1.0:
            tw = tw * scale
            limited.append(Outcome.SPEED_LIMITED)
        delta = tw - self._previous
        ds = 1.0
        dl, da = np.linalg.norm(delta[:3]), np.linalg.norm(delta[3:])
        if cfg.max_linear_accel_m_s2 is not None and dl > cfg.max_linear_accel_m_s2 * cfg.dt_s:
            ds = min(ds, cfg.max_linear_accel_m_s2 * cfg.dt_s / dl)
        if cfg.max_angular_accel_rad_s2 is not None and da > cfg.max_angular_accel_rad_s2 * cfg.dt_s:
            ds = min(ds, cfg.max_angular_accel_rad_s2 * cfg.dt_s / da)
        if ds < 1.0:
            tw = self._previous + ds * delta
            limited.append(Outcome.ACCEL_LIMITED)

        # --- predicted crossings --------------------------------------------------------
        q = None
        if self.robot is not None:
            if context.q is None:
                raise StereovsError("SafetyLayer.filter: context.q is required when the layer has a robot "
                                    "(joint-limit check)")
            q = as_joint_array("context.q", context.q, self.robot.n_joints)
            _, J = self.robot.fk_jacobian_rig(q)
            qd, _, _, _ = resolve_rate(J, tw, self.rate_config)
            qd, _ = saturate_joint_speeds(qd, self.robot.speed_limits * self.rate_config.speed_fraction)
            q_next = q + qd * cfg.dt_s
            lo = self.robot.lower + cfg.joint_margin
            hi = self.robot.upper - cfg.joint_margin
            out_now = np.maximum(lo - q, 0.0) + np.maximum(q - hi, 0.0)
            out_next = np.maximum(lo - q_next, 0.0) + np.maximum(q_next - hi, 0.0)
            bad = np.flatnonzero((out_next > 0) & (out_next >= out_now))
            if bad.size:
                j = int(bad[0])
                return self._stop(Outcome.JOINT_LIMIT,
                                  f"joint {j + 1} would reach {np.degrees(q_next[j]):.3f}° within {cfg.dt_s:g} s "
                                  f"(allowed [{np.degrees(lo[j]):.3f}°, {np.degrees(hi[j]):.3f}°])")
        if cfg.workspace is not None:
            if context.T_world_rig is not None:
                T = np.asarray(context.T_world_rig, dtype=float)
                if T.shape != (4, 4):
                    raise StereovsError(f"SafetyLayer.filter: context.T_world_rig must be 4×4, got {T.shape}")
            elif q is not None:
                T = self.T_world_base @ self.robot.fk_rig(q)
            else:
                raise StereovsError("SafetyLayer.filter: the workspace check needs context.T_world_rig "
                                    "(or context.q and a robot)")
            T_next = T @ se3.exp(tw * cfg.dt_s)
            v_now = float(cfg.workspace.violation(T[:3, 3]))
            v_next = float(cfg.workspace.violation(T_next[:3, 3]))
            if v_next > 0 and v_next >= v_now:
                return self._stop(Outcome.WORKSPACE,
                                  f"rig origin would be {v_next * 1000:.2f} mm outside the workspace at "
                                  f"{np.round(T_next[:3, 3], 4).tolist()} m within {cfg.dt_s:g} s")

        self._previous = tw.copy()
        outcome = limited[-1] if limited else Outcome.OK
        detail = "" if not limited else ", ".join(
            (f"speed scaled by {scale:.4g}" if o is Outcome.SPEED_LIMITED else f"change scaled by {ds:.4g}")
            for o in limited)
        return SafetyDecision(tw, outcome, False, scale, tuple(limited), detail)


def _require(context: SafetyContext, name: str, setting: str):
    v = getattr(context, name)
    if v is None:
        raise StereovsError(f"SafetyLayer.filter: context.{name} is required because SafetyConfig.{setting} is set")
    return v


# ------------------------------------------------------------------------------------------
# batch-first version (the simulator's plant: B runs in lockstep)
# ------------------------------------------------------------------------------------------
#: the stop outcomes in the order :class:`BatchSafetyLayer` checks them (same as SafetyLayer)
STOP_ORDER = (Outcome.NON_FINITE_COMMAND, Outcome.WATCHDOG, Outcome.FEATURE_LOST, Outcome.LOW_QUALITY,
              Outcome.SINGULAR, Outcome.JOINT_LIMIT, Outcome.WORKSPACE)


@dataclass(frozen=True)
class BatchDecision:
    """Result of :meth:`BatchSafetyLayer.filter` for ``B`` runs.

    ``command (B, 6)`` twists to send (zero where stopped); ``outcome (B,)`` object array of
    :class:`Outcome` string values (``"ok"``, ``"speed_limited"``, ``"accel_limited"`` or a stop
    name); ``stopped (B,)``; ``speed_scale (B,)`` factor of the Cartesian speed limit (1 = not
    limited); ``accel_scale (B,)`` factor applied to the change of command (1 = not limited);
    ``qd (B, n)`` the joint velocity (rad/s) the arm executes for this command — DLS and joint
    speed saturation, zero where stopped — or None without a robot.
    """

    command: np.ndarray
    outcome: np.ndarray
    stopped: np.ndarray
    speed_scale: np.ndarray
    accel_scale: np.ndarray
    qd: np.ndarray | None = None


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
    """The :class:`SafetyLayer` for ``batch`` runs in lockstep, with no Python loop over runs.

    Same checks, order, outcome names and limits as :meth:`SafetyLayer.filter` (a test holds
    them equal run by run); the per-run state — previous command for the acceleration limit,
    latched stop — is kept in arrays. Stops zero the command; runs outside ``active`` are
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
        while its threshold is set raises, as in :class:`SafetyLayer`). Returns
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

    def joint_limit_violations(self, q, q_next) -> np.ndarray:
        """True where ``q_next (B, n)`` is past ``[q_min + margin, q_max − margin]`` and not closer
        to the allowed range than ``q (B, n)`` (a joint already out may move back)."""
        if self.robot is None:
            raise StereovsError("BatchSafetyLayer: the joint-limit check needs a robot")
        lo = self.robot.lower + self.config.joint_margin
        hi = self.robot.upper - self.config.joint_margin
        out_now = np.maximum(lo - q, 0.0) + np.maximum(q - hi, 0.0)
        out_next = np.maximum(lo - q_next, 0.0) + np.maximum(q_next - hi, 0.0)
        return np.any((out_next > 0) & (out_next >= out_now), axis=-1)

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
        """All checks for ``B`` runs, as :meth:`SafetyLayer.filter` does for one.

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
        return BatchDecision(tw, outcome, stopped, np.where(stopped, 0.0, scale), ds, qd)
