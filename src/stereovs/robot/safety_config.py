"""The safety layer's vocabulary: its named :class:`Outcome` values, the workspaces, :class:`SafetyConfig`.

Used by :mod:`stereovs.robot.safety` (the layer) and by the arm plant
(:mod:`stereovs.robot.sim_plant`, which reads ``[robot.safety]`` into a :class:`SafetyConfig`).
Every value is validated when it is built (:class:`~stereovs.errors.ConfigError` naming the field).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError

__all__ = ["Outcome", "STOP_ORDER", "BoxWorkspace", "SphereWorkspace", "SafetyConfig"]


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


#: the stop outcomes in the order :class:`BatchSafetyLayer` checks them (the first wins)
STOP_ORDER = (Outcome.NON_FINITE_COMMAND, Outcome.WATCHDOG, Outcome.FEATURE_LOST, Outcome.LOW_QUALITY,
              Outcome.SINGULAR, Outcome.JOINT_LIMIT, Outcome.WORKSPACE)
