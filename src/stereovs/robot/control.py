"""Eye-in-hand resolved-rate control: rig twist → joint velocities → joint positions.

One control step (:func:`rate_step`) does, batch-first over leading dimensions of ``q``:

1. ``(T_base_rig, J_rig) = robot.fk_jacobian_rig(q)``;
2. damped least-squares inverse (:func:`resolve_rate`)::

       q̇ = Σ_i σ_i / (σ_i² + λ²) · v_i u_iᵀ τ          (J_rig = U Σ Vᵀ)

   with the damping of Chiaverini, Siciliano & Egeland, *Review of the damped least-squares
   inverse kinematics with experiments on an industrial robot manipulator*, IEEE TCST 2(2),
   1994 (also Siciliano et al. 2009 eq. 3.59; Nakamura & Hanafusa 1986 for the idea)::

       λ² = 0                                  if σ_min ≥ ε
       λ² = (1 − (σ_min / ε)²) · λ_max²        if σ_min < ε

   λ grows continuously from 0 at σ_min = ε to λ_max at a singularity, so q̇ is the exact
   inverse ``J⁻¹ τ`` away from singularities and stays bounded, ``‖q̇‖ ≤ ‖τ‖ / (2λ)``, near
   them (each gain σ/(σ² + λ²) ≤ 1/(2λ)). Note that J_rig mixes metres and radians: its
   singular values have no single unit, and ε, λ_max are tuned for arms of ~0.5 m reach;
3. saturation (:func:`saturate_joint_speeds`): the whole q̇ is scaled by one factor
   ``s = min(1, min_i q̇max_i / |q̇_i|)``, which keeps its direction (and hence the direction
   of the rig twist it produces) and respects every joint speed limit;
4. integration (:func:`integrate_joints`): ``q ← q + q̇ dt`` (explicit Euler), then each joint
   is clamped into ``[q_min + margin, q_max − margin]``; a joint already outside that range
   is never pushed further out nor teleported back in.

Each step returns a :class:`StepRecord` of what was damped, scaled and clamped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry.validate import as_array
from stereovs.robot.dh import DHRobot, as_joint_array


@dataclass(frozen=True)
class RateControlConfig:
    """Parameters of the resolved-rate step.

    ``sigma_threshold``  ε: smallest singular value of J_rig below which damping starts (> 0).
    ``max_damping``      λ_max: damping factor reached at a singularity (≥ 0; 0 = plain
                         inverse, unbounded near singularities).
    ``speed_fraction``   fraction of the robot's joint speed limits used by the saturation,
                         in (0, 1].
    ``joint_margin``     distance (rad, ≥ 0) kept from every joint limit when integrating.
    """

    sigma_threshold: float = 0.04
    max_damping: float = 0.04
    speed_fraction: float = 1.0
    joint_margin: float = 0.0

    def __post_init__(self) -> None:
        def bad(name, cond):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or not cond(v):
                raise ConfigError(f"RateControlConfig.{name}: invalid value {v!r}")

        bad("sigma_threshold", lambda v: v > 0)
        bad("max_damping", lambda v: v >= 0)
        bad("speed_fraction", lambda v: 0 < v <= 1)
        bad("joint_margin", lambda v: v >= 0)


@dataclass(frozen=True)
class StepRecord:
    """What one control step did; arrays carry the batch shape ``B`` of ``q``.

    ``scale``          saturation factor in (0, 1] applied to q̇ (1 = not saturated), ``B``.
    ``clamped``        joints stopped at a limit during integration, bool ``B + (n,)``.
    ``sigma_min``      smallest singular value of J_rig at the start of the step, ``B``.
    ``damping``        DLS damping factor λ used, ``B`` (0 away from singularities).
    ``manipulability`` Yoshikawa's measure √det(J Jᵀ) = Π σ_i (for n < 6 joints,
                       √det(Jᵀ J)), ``B``.
    ``qd``             joint velocity actually applied (after saturation and clamping),
                       ``B + (n,)`` rad/s.
    """

    scale: np.ndarray
    clamped: np.ndarray
    sigma_min: np.ndarray
    damping: np.ndarray
    manipulability: np.ndarray
    qd: np.ndarray

    @property
    def saturated(self) -> np.ndarray:
        """True where the joint speed saturation scaled q̇ down."""
        return self.scale < 1.0

    @property
    def clamped_joints(self) -> tuple[int, ...]:
        """Indices (0-based) of the joints clamped in an unbatched step."""
        if self.clamped.ndim != 1:
            raise StereovsError("StepRecord.clamped_joints: only for an unbatched step; use .clamped")
        return tuple(int(i) for i in np.flatnonzero(self.clamped))


def damping_factor(sigma_min, sigma_threshold: float, max_damping: float) -> np.ndarray:
    """λ(σ_min) of Chiaverini et al. 1994: 0 for σ_min ≥ ε, √(1 − (σ_min/ε)²)·λ_max below."""
    s = np.asarray(sigma_min, dtype=float)
    ratio = np.clip(s / sigma_threshold, 0.0, 1.0)
    return max_damping * np.sqrt(1.0 - ratio * ratio)


def resolve_rate(J, twist, config: RateControlConfig = RateControlConfig()):
    """Damped least-squares joint velocity for a desired twist: ``q̇ ≈ J⁺ τ`` (see module doc).

    ``J (..., 6, n)``, ``twist (..., 6)``; returns ``(q̇ (..., n), σ_min (...), λ (...),
    manipulability (...))``.
    """
    J = np.asarray(J, dtype=float)
    tw = as_array("twist", twist, (6,))
    if J.ndim < 2 or J.shape[-2] != 6:
        raise StereovsError(f"resolve_rate: J must have shape (..., 6, n), got {J.shape}")
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    smin = s[..., -1]
    lam = damping_factor(smin, config.sigma_threshold, config.max_damping)
    denom = s * s + (lam * lam)[..., None]
    gain = np.divide(s, denom, out=np.zeros_like(s), where=denom > 0)
    coeff = gain * (tw[..., None, :] @ U)[..., 0, :]  # σ_i/(σ_i² + λ²) · u_iᵀ τ
    qd = (coeff[..., None, :] @ Vt)[..., 0, :]  # Σ_i coeff_i v_i
    manip = np.prod(s, axis=-1)
    return qd, smin, lam, manip


def saturate_joint_speeds(qd, qd_max) -> tuple[np.ndarray, np.ndarray]:
    """Scale the whole vector so that ``|q̇_i| ≤ q̇max_i`` for all i; returns ``(q̇_s, s)``.

    ``s = min(1, min_i q̇max_i / |q̇_i|)`` (ViSP-style whole-vector saturation): the direction
    of q̇ is preserved exactly, ``q̇_s = s q̇`` with 0 < s ≤ 1.
    """
    qd = np.asarray(qd, dtype=float)
    qd_max = np.asarray(qd_max, dtype=float)
    excess = np.max(np.abs(qd) / qd_max, axis=-1)  # largest |q̇_i| / q̇max_i
    s = 1.0 / np.maximum(1.0, excess)
    return qd * s[..., None], s


def integrate_joints(q, qd, dt: float, q_min, q_max, margin: float = 0.0):
    """Euler step ``q + q̇ dt`` clamped to ``[q_min + margin, q_max − margin]`` (rad).

    A joint already outside that range may move back inside but is never moved outward
    nor snapped to the bound. Returns ``(q_new, q̇_effective, clamped)`` where
    ``q̇_effective = (q_new − q) / dt`` and ``clamped`` marks joints stopped by a bound.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise StereovsError(f"integrate_joints: dt must be a positive number of seconds, got {dt!r}")
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    lo = np.minimum(q, np.asarray(q_min, dtype=float) + margin)
    hi = np.maximum(q, np.asarray(q_max, dtype=float) - margin)
    raw = q + qd * dt
    q_new = np.clip(raw, lo, hi)
    clamped = q_new != raw
    return q_new, (q_new - q) / dt, clamped


def rate_step(robot: DHRobot, q, twist, dt: float, config: RateControlConfig = RateControlConfig()):
    """One resolved-rate step from a desired rig body twist ``τ (..., 6)`` (m/s, rad/s).

    Returns ``(q_new (..., n), record: StepRecord)``; see the module docstring for the steps.
    """
    q = as_joint_array("q", q, robot.n_joints)
    _, J = robot.fk_jacobian_rig(q)
    qd, smin, lam, manip = resolve_rate(J, twist, config)
    return _finish(robot, q, qd, dt, config, smin, lam, manip)


def joint_step(robot: DHRobot, q, qd, dt: float, config: RateControlConfig = RateControlConfig()):
    """One step from a commanded joint velocity ``q̇ (..., n)``: saturate, integrate, clamp.

    The record's ``sigma_min``, ``damping`` and ``manipulability`` describe J_rig at ``q``.
    """
    q = as_joint_array("q", q, robot.n_joints)
    qd = as_joint_array("qd", qd, robot.n_joints)
    _, J = robot.fk_jacobian_rig(q)
    s = np.linalg.svd(J, compute_uv=False)
    smin = s[..., -1]
    return _finish(robot, q, np.broadcast_to(qd, q.shape), dt, config, smin,
                   np.zeros_like(smin), np.prod(s, axis=-1))


def _finish(robot, q, qd, dt, config, smin, lam, manip):
    qd_s, scale = saturate_joint_speeds(qd, robot.speed_limits * config.speed_fraction)
    q_new, qd_eff, clamped = integrate_joints(q, qd_s, dt, robot.lower, robot.upper, config.joint_margin)
    return q_new, StepRecord(scale=scale, clamped=clamped, sigma_min=smin, damping=lam,
                             manipulability=manip, qd=qd_eff)
