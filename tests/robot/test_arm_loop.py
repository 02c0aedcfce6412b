"""SimulatedArm as a Robot, and closed-loop PBVS on the arm (true pose, written inline)."""

from __future__ import annotations

import numpy as np
import pytest

from stereovs.errors import StereovsError
from stereovs.geometry import se3, so3
from stereovs.robot import Robot, SafetyConfig, SafetyContext, SafetyLayer, SimulatedArm, viper650, viper850

ROBOT = viper650()
Q_START = np.radians([10.0, -60.0, 150.0, 5.0, 40.0, 20.0])
Q_GOAL = np.radians([-15.0, -85.0, 175.0, -20.0, 65.0, -10.0])


def test_simulated_arm_is_a_robot():
    arm = SimulatedArm(ROBOT, Q_START)
    assert isinstance(arm, Robot)
    assert arm.n_joints == 6
    np.testing.assert_array_equal(arm.read_joints(), Q_START)


def test_joint_velocity_command_integrates_and_stop_holds():
    arm = SimulatedArm(ROBOT, Q_START)
    qd = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -1.0])
    arm.send_joint_velocity(qd)
    for _ in range(10):
        arm.step(0.01)
    np.testing.assert_allclose(arm.read_joints(), Q_START + 0.1 * qd, atol=1e-14)
    assert arm.time_s == pytest.approx(0.1) and len(arm.records) == 10
    arm.stop()
    q = arm.read_joints()
    arm.step(0.01)
    np.testing.assert_array_equal(arm.read_joints(), q)
    assert arm.command[0] == "joint" and not arm.command[1].any()


def test_rig_velocity_command_moves_the_rig_along_the_twist():
    arm = SimulatedArm(ROBOT, Q_START, T_world_base=se3.make(np.eye(3), np.array([0.0, 0.0, 0.5])))
    tw = np.array([0.02, -0.01, 0.03, 0.05, -0.1, 0.2])
    T0 = arm.rig_pose()
    dt = 1e-3
    arm.send_rig_velocity(tw)
    arm.step(dt)
    # one Euler step in joint space: the rig moves by exp(τ dt) up to O(dt²)
    delta = se3.log(se3.inverse(T0) @ arm.rig_pose()) / dt
    np.testing.assert_allclose(delta, tw, atol=5e-3 * np.linalg.norm(tw))
    np.testing.assert_allclose(arm.rig_pose("world")[2, 3] - arm.rig_pose("base")[2, 3], 0.5)
    assert arm.last_record.scale == 1.0


def test_joint_limit_is_held_by_the_simulated_arm():
    q0 = np.radians([0.0, 40.0, 100.0, 0.0, 30.0, 0.0])
    arm = SimulatedArm(ROBOT, q0)
    arm.send_joint_velocity(np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
    clamped = []
    for _ in range(20):
        clamped.append(arm.step(0.01).clamped_joints)
    assert arm.read_joints()[1] == ROBOT.upper[1]
    assert clamped[0] == () and clamped[-1] == (1,)
    assert ROBOT.within_limits(arm.read_joints())


def test_bad_inputs():
    with pytest.raises(StereovsError, match="outside the joint limits"):
        SimulatedArm(ROBOT, np.radians([0, 90, 0, 0, 0, 0]))
    arm = SimulatedArm(ROBOT, Q_START)
    with pytest.raises(StereovsError, match="twist"):
        arm.send_rig_velocity(np.zeros(5))
    with pytest.raises(StereovsError, match="qd"):
        arm.send_joint_velocity([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(StereovsError, match="frame must be"):
        arm.rig_pose("tool")


def pbvs_twist(T_current, T_desired, lam):
    """Thesis §3.1 PBVS on the true pose: (R, t) = T_desired_current, V = −λ Rᵀ t, Ω = −λ θu."""
    T_dc = se3.inverse(T_desired) @ T_current
    R, t = T_dc[:3, :3], T_dc[:3, 3]
    return np.concatenate([-lam * R.T @ t, -lam * so3.log(R)])


def run_pbvs(arm, T_goal, lam, dt, steps, safety=None):
    path = [arm.rig_pose("base")[:3, 3]]
    for k in range(steps):
        tw = pbvs_twist(arm.rig_pose("base"), T_goal, lam)
        if safety is not None:
            d = safety.filter(tw, SafetyContext(time_s=k * dt, last_measurement_time_s=k * dt, n_features=3,
                                                quality=1.0, q=arm.read_joints()))
            assert not d.stopped, d.detail
            tw = d.command
        arm.send_rig_velocity(tw)
        arm.step(dt)
        path.append(arm.rig_pose("base")[:3, 3])
    return np.array(path)


@pytest.mark.parametrize("model", [viper650, viper850])
def test_closed_loop_pbvs_reaches_the_goal(model):
    robot = model()
    arm = SimulatedArm(robot, Q_START)
    T_goal = robot.fk_rig(Q_GOAL)
    T_start = arm.rig_pose("base")
    rot0, pos0 = se3.pose_errors(T_start, T_goal)
    assert pos0 > 0.05 and np.degrees(rot0) > 20  # a real displacement
    path = run_pbvs(arm, T_goal, lam=2.0, dt=0.01, steps=500)
    rot, pos = se3.pose_errors(arm.rig_pose("base"), T_goal)
    assert pos < 1e-3 and np.degrees(rot) < 0.1
    # nothing was clamped, and the joints ended at the goal configuration (same IK branch)
    assert not any(r.clamped.any() for r in arm.records)
    np.testing.assert_allclose(arm.read_joints(), Q_GOAL, atol=1e-4)
    # ṫ = −λ t: the rig origin moves on the straight segment towards the goal (up to Euler error)
    a, b = T_start[:3, 3], T_goal[:3, 3]
    u = (b - a) / np.linalg.norm(b - a)
    off_line = np.linalg.norm((path - a) - np.outer((path - a) @ u, u), axis=1)
    assert off_line.max() < 0.02 * np.linalg.norm(b - a)


def test_closed_loop_through_the_safety_layer_respects_the_speed_limit():
    arm = SimulatedArm(ROBOT, Q_START)
    T_goal = ROBOT.fk_rig(Q_GOAL)
    dt = 0.01
    safety = SafetyLayer(SafetyConfig(dt_s=dt, max_linear_speed_m_s=0.05, max_angular_speed_rad_s=np.radians(20),
                                      max_linear_accel_m_s2=1.0, max_angular_accel_rad_s2=5.0), robot=ROBOT)
    path = run_pbvs(arm, T_goal, lam=2.0, dt=dt, steps=1300, safety=safety)
    rot, pos = se3.pose_errors(arm.rig_pose("base"), T_goal)
    assert pos < 1e-3 and np.degrees(rot) < 0.1
    speeds = np.linalg.norm(np.diff(path, axis=0), axis=1) / dt
    assert speeds.max() <= 0.05 * 1.01  # rig origin speed, measured on the true path
    assert speeds.max() > 0.045  # and the limit was actually reached
