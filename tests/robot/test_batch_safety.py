"""BatchSafetyLayer: B runs in lockstep decide exactly as each run alone (SafetyLayer is a batch
of one): the state of one run — acceleration reference, latch — never leaks into another, with
no loop over runs. The value of each check is tested against hand-computed cases in test_safety.py."""

from __future__ import annotations

import numpy as np
import pytest

from stereovs.errors import ConfigError, StereovsError
from stereovs.robot import (
    BatchSafetyLayer,
    BoxWorkspace,
    SafetyConfig,
    SafetyContext,
    SafetyLayer,
    viper650,
)

ROBOT = viper650()
DT = 0.04


def random_cases(rng, B):
    """Commands and contexts that hit every check: mostly healthy, some of each trigger."""
    q = ROBOT.random_configurations(rng, (B,), margin=0.02)
    q[: B // 8, 1] = ROBOT.upper[1] - 1e-4  # joint 2 at its upper limit
    cmd = rng.normal(scale=0.1, size=(B, 6))
    cmd[rng.random(B) < 0.05, 2] = np.nan
    cmd[rng.random(B) < 0.1] *= 20.0  # fast: speed limited
    ctx = dict(
        time_s=np.full(B, 1.0),
        last_measurement_time_s=np.where(rng.random(B) < 0.05, 0.5, 0.98),
        n_features=np.where(rng.random(B) < 0.05, 2, 3),
        quality=np.where(rng.random(B) < 0.05, 0.2, 0.9),
        singular=rng.random(B) < 0.05,
        condition_number=np.where(rng.random(B) < 0.05, 1e9, 10.0),
    )
    return q, cmd, ctx


CONFIGS = [
    dict(max_linear_speed_m_s=0.5),
    dict(max_linear_speed_m_s=0.2, max_angular_speed_rad_s=0.5, max_linear_accel_m_s2=1.0,
         max_angular_accel_rad_s2=2.0, joint_margin=0.05),
    dict(workspace=BoxWorkspace((-0.3, -0.3, -0.2), (0.5, 0.3, 0.6)), latch=True),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=["defaults", "limits", "workspace+latch"])
def test_batch_decisions_equal_the_single_run_layer(cfg):
    rng = np.random.default_rng(3)
    B = 64
    config = SafetyConfig(dt_s=DT, **cfg)
    batch = BatchSafetyLayer(config, B, ROBOT)
    singles = [SafetyLayer(config, robot=ROBOT) for _ in range(B)]
    seen = set()
    for step in range(4):  # state (acceleration reference, latch) carries over between calls
        q, cmd, ctx = random_cases(rng, B)
        d = batch.filter(cmd, q=q, **ctx)
        for i in range(B):
            c = SafetyContext(time_s=1.0, last_measurement_time_s=ctx["last_measurement_time_s"][i],
                              n_features=int(ctx["n_features"][i]), quality=ctx["quality"][i],
                              singular=bool(ctx["singular"][i]), condition_number=ctx["condition_number"][i], q=q[i])
            s = singles[i].filter(cmd[i], c)
            assert d.outcome[i] == s.outcome.value, (step, i, s.detail)
            assert d.stopped[i] == s.stopped
            np.testing.assert_allclose(d.command[i], s.command, rtol=1e-12, atol=1e-15)
            seen.add(s.outcome.value)
        np.testing.assert_allclose(batch.previous_command, np.stack([s.previous_command for s in singles]))
    expected = {"non_finite_command", "watchdog", "feature_lost", "low_quality", "singular", "joint_limit"}
    # with the acceleration limit every random command is ramped (the outcome names the last limit)
    expected |= {"accel_limited"} if "max_linear_accel_m_s2" in cfg else {"ok", "speed_limited"}
    if "workspace" in cfg:
        expected |= {"workspace"}
    assert expected <= seen


def test_batch_layer_predicts_the_executed_joint_velocity_and_respects_active():
    B = 3
    layer = BatchSafetyLayer(SafetyConfig(dt_s=DT, min_features=None, min_quality=None, watchdog_timeout_s=None), B, ROBOT)
    q = np.radians(np.tile([10.0, -60.0, 150.0, 5.0, 40.0, 20.0], (B, 1)))
    cmd = np.tile([0.01, -0.02, 0.015, 0.05, -0.03, 0.02], (B, 1))
    d = layer.filter(cmd, time_s=0.0, q=q, active=np.array([True, False, True]))
    J = ROBOT.jacobian_rig(q[0])
    np.testing.assert_allclose(J @ d.qd[0], cmd[0], atol=1e-12)  # away from singularities: J q̇ = τ
    np.testing.assert_array_equal(d.qd[1], 0.0)
    np.testing.assert_array_equal(d.command[1], 0.0)
    assert list(d.outcome) == ["ok", "ok", "ok"]
    np.testing.assert_array_equal(layer.previous_command[1], 0.0)


def test_batch_layer_errors():
    with pytest.raises(ConfigError, match="BatchSafetyLayer.batch"):
        BatchSafetyLayer(SafetyConfig(), 0)
    layer = BatchSafetyLayer(SafetyConfig(), 2, ROBOT)
    with pytest.raises(StereovsError, match=r"commands must have shape \(2, 6\)"):
        layer.filter(np.zeros((3, 6)), time_s=0.0, q=np.zeros((2, 6)))
    with pytest.raises(StereovsError, match="n_features is required"):
        layer.filter(np.zeros((2, 6)), time_s=0.0, last_measurement_time_s=0.0, q=np.zeros((2, 6)))
    with pytest.raises(StereovsError, match="q is required"):
        BatchSafetyLayer(SafetyConfig(min_features=None, min_quality=None, watchdog_timeout_s=None), 2, ROBOT).filter(
            np.zeros((2, 6)), time_s=0.0)
