"""Resolved-rate control: DLS inverse, damping schedule, saturation, joint-limit clamping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stereovs.errors import ConfigError, StereovsError
from stereovs.robot import (
    RateControlConfig,
    damping_factor,
    integrate_joints,
    joint_step,
    rate_step,
    resolve_rate,
    saturate_joint_speeds,
    viper650,
)

ROBOT = viper650()
CFG = RateControlConfig()
finite = st.floats(-10.0, 10.0, allow_nan=False)


def well_conditioned_configurations(n, seed=0):
    q = ROBOT.random_configurations(seed, (20 * n,))
    s = np.linalg.svd(ROBOT.jacobian_rig(q), compute_uv=False)[:, -1]
    keep = q[s > 3 * CFG.sigma_threshold][:n]
    assert len(keep) == n
    return keep


def test_dls_reproduces_the_commanded_twist_away_from_singularities():
    q = well_conditioned_configurations(25)
    rng = np.random.default_rng(1)
    tw = rng.normal(size=(25, 6)) * [0.05, 0.05, 0.05, 0.2, 0.2, 0.2]
    J = ROBOT.jacobian_rig(q)
    qd, smin, lam, manip = resolve_rate(J, tw, CFG)
    assert np.all(lam == 0.0) and np.all(smin > CFG.sigma_threshold)
    np.testing.assert_allclose(np.einsum("kij,kj->ki", J, qd), tw, atol=1e-12)
    np.testing.assert_allclose(manip, np.abs(np.linalg.det(J)), rtol=1e-9)
    # and the full step: small twists are neither saturated nor clamped, J q̇ = τ
    q_new, rec = rate_step(ROBOT, q, tw, 0.01, CFG)
    assert np.all(rec.scale == 1.0) and not rec.clamped.any()
    np.testing.assert_allclose(np.einsum("kij,kj->ki", J, rec.qd), tw, atol=1e-10)
    np.testing.assert_allclose(q_new, q + 0.01 * qd, atol=1e-15)


def test_damping_schedule_is_continuous_and_monotone():
    eps, lmax = 0.04, 0.05
    s = np.linspace(0.0, 0.1, 1001)
    lam = damping_factor(s, eps, lmax)
    assert lam[0] == pytest.approx(lmax)
    assert np.all(lam[s >= eps] == 0.0)
    assert np.all(np.diff(lam) <= 1e-15)
    np.testing.assert_allclose(lam[s < eps], lmax * np.sqrt(1 - (s[s < eps] / eps) ** 2))
    # continuity at ε: the damping vanishes as σ_min → ε
    assert damping_factor(eps * (1 - 1e-8), eps, lmax) < 1e-5


def wrist_singular_q(q5):
    return np.radians([20.0, -60.0, 150.0, 30.0, 0.0, 10.0]) + np.array([0, 0, 0, 0, q5, 0])


def test_plain_inverse_blows_up_at_the_wrist_singularity_but_dls_stays_bounded():
    q = wrist_singular_q(1e-7)  # axes 4 and 6 nearly aligned
    J = ROBOT.jacobian_rig(q)
    U, s, Vt = np.linalg.svd(J)
    assert s[-1] < 1e-6
    tw = 0.1 * U[:, -1] + 0.05 * U[:, 0]  # a twist with a component along the lost direction
    plain = np.linalg.solve(J, tw)
    assert np.linalg.norm(plain) > 1e4  # what an undamped inverse would ask of the motors
    qd, smin, lam, _ = resolve_rate(J, tw, CFG)
    assert lam == pytest.approx(CFG.max_damping, rel=1e-6)
    assert np.linalg.norm(qd) <= np.linalg.norm(tw) / (2 * lam) + 1e-12
    assert np.linalg.norm(qd) < 5.0
    # the well-conditioned part of the command is still executed (σ_max ≫ λ)
    assert np.dot(U[:, 0], J @ qd) == pytest.approx(0.05, rel=1e-3)


@settings(max_examples=40)
@given(tw=arrays(float, 6, elements=finite), q5=st.floats(-0.02, 0.02))
def test_dls_joint_speed_is_bounded_near_singularity(tw, q5):
    J = ROBOT.jacobian_rig(wrist_singular_q(q5))
    qd, smin, lam, _ = resolve_rate(J, tw, CFG)
    assert np.all(np.isfinite(qd))
    if lam > 0:
        assert np.linalg.norm(qd) <= np.linalg.norm(tw) / (2 * lam) * (1 + 1e-9) + 1e-12
    # DLS is the minimiser of ‖J q̇ − τ‖² + λ²‖q̇‖²: its normal equations hold
    np.testing.assert_allclose((J.T @ J + lam**2 * np.eye(6)) @ qd, J.T @ tw, atol=1e-9 * (1 + np.abs(tw).max()))


@settings(max_examples=60)
@given(qd=arrays(float, 6, elements=st.floats(-100, 100, allow_nan=False)))
def test_saturation_preserves_direction_and_respects_every_limit(qd):
    lim = ROBOT.speed_limits
    qs, s = saturate_joint_speeds(qd, lim)
    assert 0.0 < s <= 1.0
    np.testing.assert_allclose(qs, s * qd, rtol=0, atol=0)  # exactly parallel, same sense
    assert np.all(np.abs(qs) <= lim * (1 + 1e-12))
    if np.all(np.abs(qd) <= lim):
        assert s == 1.0
    else:
        assert s < 1.0
        assert np.isclose(np.max(np.abs(qs) / lim), 1.0)  # the binding joint runs at its limit


def test_saturation_is_batched():
    qd = np.array([[10.0, 0, 0, 0, 0, 0], [0.1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]])
    qs, s = saturate_joint_speeds(qd, ROBOT.speed_limits)
    np.testing.assert_allclose(s, [ROBOT.speed_limits[0] / 10.0, 1.0, 1.0])
    np.testing.assert_allclose(qs[2], 0.0)


def test_rate_step_saturates_large_twists_and_records_it():
    q = well_conditioned_configurations(1)[0]
    tw = np.array([3.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # 3 m/s: beyond the joint speeds
    q_new, rec = rate_step(ROBOT, q, tw, 0.004, CFG)
    assert rec.scale < 1.0 and bool(rec.saturated)
    assert np.all(np.abs(rec.qd) <= ROBOT.speed_limits * (1 + 1e-12))
    # direction kept: the executed twist is the commanded one scaled by the record's factor
    np.testing.assert_allclose(ROBOT.jacobian_rig(q) @ rec.qd, rec.scale * tw, atol=1e-9)


def test_joint_limits_are_clamped_and_recorded():
    q = np.radians([20.0, 44.9, 100.0, 0.0, 30.0, 0.0])  # joint 2 is 0.1° below its +45° limit
    qd = np.array([0.0, 1.0, -0.5, 0.0, 0.0, 0.0])
    q_new, rec = joint_step(ROBOT, q, qd, 0.01, CFG)
    assert rec.clamped_joints == (1,)
    assert q_new[1] == ROBOT.upper[1]
    assert q_new[2] == pytest.approx(q[2] - 0.005)
    assert rec.qd[1] == pytest.approx((ROBOT.upper[1] - q[1]) / 0.01)
    assert ROBOT.within_limits(q_new)
    # pushing further keeps it at the limit, still recorded
    q2, rec2 = joint_step(ROBOT, q_new, qd, 0.01, CFG)
    assert q2[1] == ROBOT.upper[1] and rec2.clamped_joints == (1,) and rec2.qd[1] == 0.0
    # moving back inward is free
    q3, rec3 = joint_step(ROBOT, q2, -qd, 0.01, CFG)
    assert rec3.clamped_joints == () and q3[1] == pytest.approx(ROBOT.upper[1] - 0.01)


def test_margin_and_out_of_range_joints_are_never_teleported():
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    # joint 1 inside the allowed range, joint 2 inside the 0.1 rad margin band, joint 3 beyond the limit
    q = np.array([0.85, 0.95, 1.5])
    q_new, qd_eff, clamped = integrate_joints(q, np.array([10.0, 10.0, 10.0]), 0.1, lo, hi, margin=0.1)
    np.testing.assert_allclose(q_new, [0.9, 0.95, 1.5])  # stopped at 1 − margin; the others hold
    assert clamped.tolist() == [True, True, True]
    np.testing.assert_allclose(qd_eff, [0.5, 0.0, 0.0])
    q_new, _, clamped = integrate_joints(q, np.array([0.0, -1.0, -1.0]), 0.1, lo, hi, margin=0.1)
    np.testing.assert_allclose(q_new, [0.85, 0.85, 1.4])  # moving back inward is allowed
    assert not clamped.any()
    with pytest.raises(StereovsError, match="dt must be a positive"):
        integrate_joints(q, q, 0.0, lo, hi)


def test_batched_rate_step_equals_single_steps():
    q = ROBOT.random_configurations(4, (6,), margin=0.05)
    tw = np.random.default_rng(2).normal(size=(6, 6))
    q_new, rec = rate_step(ROBOT, q, tw, 0.02, CFG)
    assert rec.clamped.shape == (6, 6) and rec.scale.shape == (6,)
    for k in range(6):
        qk, rk = rate_step(ROBOT, q[k], tw[k], 0.02, CFG)
        np.testing.assert_allclose(q_new[k], qk, atol=1e-14)
        assert rk.scale == pytest.approx(rec.scale[k]) and rk.sigma_min == pytest.approx(rec.sigma_min[k])
    with pytest.raises(StereovsError, match="unbatched"):
        rec.clamped_joints


@pytest.mark.parametrize("kwargs,needle", [
    (dict(sigma_threshold=0.0), "sigma_threshold"),
    (dict(max_damping=-1.0), "max_damping"),
    (dict(speed_fraction=1.5), "speed_fraction"),
    (dict(joint_margin=float("nan")), "joint_margin"),
])
def test_rate_config_is_validated(kwargs, needle):
    with pytest.raises(ConfigError, match=f"RateControlConfig.{needle}"):
        RateControlConfig(**kwargs)


def test_speed_fraction_scales_the_limits():
    q = well_conditioned_configurations(1)[0]
    cfg = RateControlConfig(speed_fraction=0.25)
    _, rec = joint_step(ROBOT, q, ROBOT.speed_limits, 0.01, cfg)
    np.testing.assert_allclose(rec.qd, 0.25 * ROBOT.speed_limits, rtol=1e-12)
