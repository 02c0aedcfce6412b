"""Safety layer: every trigger stops the arm with its named outcome; limits keep direction."""

from __future__ import annotations

import numpy as np
import pytest

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import se3
from stereovs.robot import (
    BoxWorkspace,
    Outcome,
    SafetyConfig,
    SafetyContext,
    SafetyLayer,
    SimulatedArm,
    SphereWorkspace,
    viper650,
)

ROBOT = viper650()
Q_NEAR_J2_MAX = np.radians([20.0, 44.99, 100.0, 10.0, 40.0, 0.0])  # joint 2 0.01° below +45°
Q_HOME = np.radians([10.0, -60.0, 150.0, 5.0, 40.0, 20.0])
DT = 0.04


def healthy(q=Q_HOME, **kw):
    base = dict(time_s=1.0, last_measurement_time_s=0.98, n_features=3, quality=0.9, q=q)
    base.update(kw)
    return SafetyContext(**base)


def layer(**cfg):
    return SafetyLayer(SafetyConfig(dt_s=DT, **cfg), robot=ROBOT)


SMALL = np.array([0.01, -0.005, 0.02, 0.0, 0.02, -0.01])


def test_outcome_names_are_the_documented_strings():
    names = {o.value for o in Outcome}
    assert {"feature_lost", "singular", "non_finite_command", "joint_limit", "workspace", "watchdog",
            "low_quality", "speed_limited", "accel_limited", "ok"} == names
    assert Outcome.WATCHDOG == "watchdog" and str(Outcome.JOINT_LIMIT) == "joint_limit"
    assert Outcome.WORKSPACE.is_stop and not Outcome.SPEED_LIMITED.is_stop


def test_a_healthy_small_command_passes_unchanged():
    d = layer().filter(SMALL, healthy())
    assert d.outcome is Outcome.OK and not d.stopped and d.scale == 1.0 and d.limited == ()
    np.testing.assert_array_equal(d.command, SMALL)


def twist_moving_joint(q, j, speed):
    e = np.zeros(6)
    e[j] = speed
    return ROBOT.jacobian_rig(q) @ e


def at_pose(T):
    return dict(T_world_rig=T)


T_RIG = ROBOT.fk_rig(Q_HOME)
X_OUT = np.r_[T_RIG[:3, :3].T @ np.array([0.1, 0.0, 0.0]), 0.0, 0.0, 0.0]  # rig twist: world +x at 0.1 m/s


def box_just_ahead():
    p = T_RIG[:3, 3]
    return BoxWorkspace(tuple(p - 0.5), tuple(p + [0.001, 0.5, 0.5]))


def sphere_just_ahead():
    p = T_RIG[:3, 3]
    return SphereWorkspace(tuple(p - [0.2, 0, 0]), 0.2 + 0.001)


# (name, config overrides, command, context overrides, expected outcome)
TRIGGERS = [
    ("nan command", {}, np.array([np.nan, 0, 0, 0, 0, 0]), {}, Outcome.NON_FINITE_COMMAND),
    ("inf command", {}, np.array([0, 0, 0, 0, np.inf, 0]), {}, Outcome.NON_FINITE_COMMAND),
    ("stale measurement", {}, SMALL, dict(time_s=2.0, last_measurement_time_s=1.5), Outcome.WATCHDOG),
    ("no measurement", {}, SMALL, dict(last_measurement_time_s=None), Outcome.WATCHDOG),
    ("lines lost", {}, SMALL, dict(n_features=2), Outcome.FEATURE_LOST),
    ("low quality", {}, SMALL, dict(quality=0.3), Outcome.LOW_QUALITY),
    ("nan quality", {}, SMALL, dict(quality=float("nan")), Outcome.LOW_QUALITY),
    ("singular flag", {}, SMALL, dict(singular=True), Outcome.SINGULAR),
    ("ill-conditioned", {}, SMALL, dict(condition_number=1e9), Outcome.SINGULAR),
    ("joint 2 past +45°", {}, twist_moving_joint(Q_NEAR_J2_MAX, 1, 0.1), dict(q=Q_NEAR_J2_MAX), Outcome.JOINT_LIMIT),
    ("leaving the box", dict(workspace=box_just_ahead()), X_OUT, {}, Outcome.WORKSPACE),
    ("leaving the sphere", dict(workspace=sphere_just_ahead()), X_OUT, {}, Outcome.WORKSPACE),
]


@pytest.mark.parametrize("name,cfg,command,ctx,expected", TRIGGERS, ids=[t[0] for t in TRIGGERS])
def test_every_trigger_stops_the_robot_with_its_named_outcome(name, cfg, command, ctx, expected):
    q0 = ctx.get("q", Q_HOME)
    arm = SimulatedArm(ROBOT, q0)
    arm.send_rig_velocity(SMALL)  # the arm was moving
    arm.step(DT)
    q_before = arm.read_joints()
    ctx = dict(ctx, q=q_before)
    safety = layer(**cfg)
    d = safety.filter(command, healthy(**ctx))
    assert d.stopped and d.outcome is expected and d.outcome.value == expected.value
    assert d.detail
    np.testing.assert_array_equal(d.command, np.zeros(6))
    arm.send_rig_velocity(d.command)
    arm.step(DT)
    np.testing.assert_array_equal(arm.read_joints(), q_before)  # the arm did not move
    assert safety.previous_command.tolist() == [0.0] * 6


def test_joint_limit_allows_moving_away_from_the_limit():
    s = layer()
    d = s.filter(twist_moving_joint(Q_NEAR_J2_MAX, 1, -0.1), healthy(q=Q_NEAR_J2_MAX))
    assert d.outcome is Outcome.OK
    d = s.filter(twist_moving_joint(Q_NEAR_J2_MAX, 1, 0.1), healthy(q=Q_NEAR_J2_MAX))
    assert d.outcome is Outcome.JOINT_LIMIT and "joint 2" in d.detail


def test_joint_margin_is_enforced():
    q = np.radians([20.0, 40.0, 100.0, 10.0, 40.0, 0.0])  # 5° below the limit of joint 2
    cmd = twist_moving_joint(q, 1, 0.1)  # 0.23° per step
    assert layer().filter(cmd, healthy(q=q)).outcome is Outcome.OK
    d = layer(joint_margin=np.radians(4.9)).filter(cmd, healthy(q=q))
    assert d.outcome is Outcome.JOINT_LIMIT


def test_workspace_allows_coming_back_and_uses_fk_and_base_pose():
    ws = box_just_ahead()
    s = SafetyLayer(SafetyConfig(dt_s=DT, workspace=ws), robot=ROBOT)
    assert s.filter(-X_OUT, healthy()).outcome is Outcome.OK  # moving inward, pose from FK(q)
    assert s.filter(X_OUT, healthy()).outcome is Outcome.WORKSPACE
    # outside already: going further out is stopped, coming back is allowed
    T_out = T_RIG.copy()
    T_out[0, 3] += 0.01
    s2 = SafetyLayer(SafetyConfig(dt_s=DT, workspace=ws, min_features=None, min_quality=None,
                                  watchdog_timeout_s=None))
    ctx = SafetyContext(time_s=0.0, T_world_rig=T_out)
    assert s2.filter(X_OUT, ctx).outcome is Outcome.WORKSPACE
    assert s2.filter(-X_OUT, ctx).outcome is Outcome.OK
    # the base pose in the world shifts the workspace test
    shifted = SafetyLayer(SafetyConfig(dt_s=DT, workspace=ws), robot=ROBOT,
                          T_world_base=se3.make(np.eye(3), np.array([-0.5, 0.0, 0.0])))
    assert shifted.filter(X_OUT, healthy()).outcome is Outcome.OK


def test_speed_limit_scales_the_whole_twist():
    s = layer(max_linear_speed_m_s=0.25, max_angular_speed_rad_s=np.radians(30))
    cmd = np.array([0.6, 0.8, 0.0, 0.1, 0.0, 0.0])  # 1 m/s
    d = s.filter(cmd, healthy())
    assert d.outcome is Outcome.SPEED_LIMITED and not d.stopped
    assert np.linalg.norm(d.command[:3]) == pytest.approx(0.25)
    np.testing.assert_allclose(d.command, 0.25 * cmd)  # same screw, scaled
    assert d.scale == pytest.approx(0.25)
    d = layer(max_angular_speed_rad_s=np.radians(30)).filter(np.array([0, 0, 0.01, 0, 0, 1.0]), healthy())
    assert d.outcome is Outcome.SPEED_LIMITED
    assert np.linalg.norm(d.command[3:]) == pytest.approx(np.radians(30))
    np.testing.assert_allclose(d.command[2] / d.command[5], 0.01)


def test_acceleration_limit_ramps_the_command():
    s = layer(max_linear_accel_m_s2=0.5, max_angular_accel_rad_s2=1.0)
    target = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    speeds = []
    for _ in range(8):
        d = s.filter(target, healthy())
        speeds.append(d.command[0])
    np.testing.assert_allclose(speeds[:5], [0.02, 0.04, 0.06, 0.08, 0.1])  # 0.5 m/s² × 0.04 s per step
    assert d.outcome is Outcome.OK
    assert s.filter(-target, healthy()).command[0] == pytest.approx(0.08)
    # a stop is immediate, whatever the acceleration limit, and the ramp restarts from zero
    assert s.filter(target, healthy(n_features=0)).outcome is Outcome.FEATURE_LOST
    d = s.filter(target, healthy())
    assert d.outcome is Outcome.ACCEL_LIMITED and d.command[0] == pytest.approx(0.02)


def test_speed_and_acceleration_limits_together():
    s = layer(max_linear_speed_m_s=0.05, max_linear_accel_m_s2=1.0)
    d = s.filter(np.array([1.0, 0, 0, 0, 0, 0]), healthy())
    assert d.limited == (Outcome.SPEED_LIMITED, Outcome.ACCEL_LIMITED)
    assert d.command[0] == pytest.approx(0.04)
    d = s.filter(np.array([1.0, 0, 0, 0, 0, 0]), healthy())
    assert d.command[0] == pytest.approx(0.05) and d.limited == (Outcome.SPEED_LIMITED,)


def test_latch_holds_until_reset():
    s = layer(latch=True)
    assert s.filter(SMALL, healthy(quality=0.1)).outcome is Outcome.LOW_QUALITY
    d = s.filter(SMALL, healthy())
    assert d.stopped and d.outcome is Outcome.LOW_QUALITY and d.detail.startswith("latched")
    s.reset()
    assert s.filter(SMALL, healthy()).outcome is Outcome.OK


def test_missing_context_is_an_error_not_a_pass():
    with pytest.raises(StereovsError, match="context.q is required"):
        layer().filter(SMALL, healthy(q=None))
    with pytest.raises(StereovsError, match="context.n_features is required"):
        layer().filter(SMALL, healthy(n_features=None))
    no_robot = SafetyLayer(SafetyConfig(workspace=box_just_ahead()))
    with pytest.raises(StereovsError, match="T_world_rig"):
        no_robot.filter(SMALL, healthy())
    with pytest.raises(StereovsError, match="shape"):
        layer().filter(np.zeros(5), healthy())


@pytest.mark.parametrize("kwargs,needle", [
    (dict(dt_s=0.0), "SafetyConfig.dt_s"),
    (dict(watchdog_timeout_s=-1.0), "SafetyConfig.watchdog_timeout_s"),
    (dict(min_features=-1), "SafetyConfig.min_features"),
    (dict(max_linear_speed_m_s=float("nan")), "SafetyConfig.max_linear_speed_m_s"),
    (dict(workspace=(0, 0, 0)), "SafetyConfig.workspace"),
    (dict(latch="yes"), "SafetyConfig.latch"),
])
def test_config_validation_names_the_field(kwargs, needle):
    with pytest.raises(ConfigError, match=needle):
        SafetyConfig(**kwargs)


def test_workspace_shapes_are_validated_and_measure_violation():
    with pytest.raises(ConfigError, match="lower must be < upper"):
        BoxWorkspace((0, 0, 0), (1, -1, 1))
    with pytest.raises(ConfigError, match="SphereWorkspace.radius"):
        SphereWorkspace((0, 0, 0), 0.0)
    box = BoxWorkspace((0, 0, 0), (1, 1, 1))
    np.testing.assert_allclose(box.violation([[0.5, 0.5, 0.5], [1.3, 0.5, -0.4]]), [0.0, 0.5])
    ball = SphereWorkspace((0, 0, 1), 0.5)
    np.testing.assert_allclose(ball.violation([[0, 0, 1.2], [0, 2, 1]]), [0.0, 1.5])
