"""Inverse kinematics: round trips, joint limits, restarts, unreachable targets."""

from __future__ import annotations

import re

import numpy as np
import pytest

from stereovs.errors import StereovsError
from stereovs.geometry import se3, so3
from stereovs.robot import IKError, solve_ik, viper650, viper850


def pose_error(T_a, T_b):
    """(position m, rotation rad) computed directly, without se3.pose_errors."""
    dp = np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    Rrel = np.swapaxes(T_a[..., :3, :3], -1, -2) @ T_b[..., :3, :3]
    # ‖R − I‖_F = 2√2 sin(θ/2): accurate for small angles, unlike arccos of the trace
    s = np.linalg.norm(Rrel - np.eye(3), axis=(-2, -1)) / (2 * np.sqrt(2))
    return dp, 2 * np.arcsin(np.clip(s, 0, 1))


@pytest.mark.parametrize("model", [viper650, viper850])
def test_round_trip_from_random_reachable_configurations(model):
    robot = model()
    q_true = robot.random_configurations(7, (40,))
    T_target = robot.fk_rig(q_true)
    res = solve_ik(robot, T_target)  # no guess: mid-range seed plus random restarts
    assert res.q.shape == (40, 6)
    assert np.all(robot.within_limits(res.q))
    dp, dr = pose_error(robot.fk_rig(res.q), T_target)
    assert dp.max() < 1e-8 and dr.max() < 1e-8
    assert res.position_error.max() < 1e-8 and res.rotation_error.max() < 1e-8


def test_round_trip_single_target_returns_the_same_pose():
    robot = viper650()
    q_true = np.radians([35.0, -80.0, 140.0, -25.0, 50.0, 100.0])
    T = robot.fk_rig(q_true)
    res = solve_ik(robot, T, q_guess=q_true + 0.2)
    dp, dr = pose_error(robot.fk_rig(res.q), T)
    assert dp < 1e-8 and dr < 1e-8
    # started 0.2 rad away on every joint: it stays on the same branch, hence the same joints
    np.testing.assert_allclose(res.q, q_true, atol=1e-7)


def test_a_good_guess_is_kept():
    robot = viper650()
    q_true = robot.random_configurations(3, ())
    res = solve_ik(robot, robot.fk_rig(q_true), q_guess=q_true)
    assert res.iterations == 0 and int(res.seed) == 0
    np.testing.assert_array_equal(res.q, q_true)


def test_solutions_respect_joint_limits_when_the_free_solution_does_not():
    # q1 beyond +170° is not allowed; the same pose is reached by another branch inside the limits
    robot = viper650()
    T = robot.fk_rig(np.radians([0.0, -60.0, 150.0, 0.0, 45.0, 0.0]))
    res = solve_ik(robot, T, q_guess=np.radians([175.0, -60.0, 150.0, 0.0, 45.0, 0.0]))
    assert robot.within_limits(res.q)
    dp, dr = pose_error(robot.fk_rig(res.q), T)
    assert dp < 1e-8 and dr < 1e-8


def test_unreachable_target_raises_with_the_residual_reached():
    robot = viper650()
    T = se3.make(np.eye(3), np.array([2.0, 0.0, 0.3]))  # 2 m away, the arm reaches < 1 m
    with pytest.raises(IKError) as err:
        solve_ik(robot, T, max_iterations=200)
    e = err.value
    msg = str(e)
    assert isinstance(e, StereovsError)
    assert "not reached" in msg and "position residual" in msg and "rotation residual" in msg
    m = re.search(r"position residual of ([0-9.e+-]+) m", msg)
    assert m is not None and float(m.group(1)) == pytest.approx(float(e.position_residual), rel=1e-3)
    # bounds on the best residual: the target is 2.022 m from the base origin and the rig origin
    # is never further than the sum of the link lengths from it; and the solver did improve on
    # its first seed (the middle of the joint ranges)
    chain = np.hypot(0.075, 0.335) + 0.270 + np.hypot(0.090, 0.295) + 0.1816 + 0.05
    start, _ = pose_error(robot.fk_rig(0.5 * (robot.lower + robot.upper)), T)
    assert np.hypot(2.0, 0.3) - chain <= e.position_residual < start
    assert robot.within_limits(e.q_best)
    assert bool(e.failed)
    # its own pose really is that far
    dp, _ = pose_error(robot.fk_rig(e.q_best), T)
    assert dp == pytest.approx(float(e.position_residual), rel=1e-9)


def test_batch_with_one_unreachable_target_names_it():
    robot = viper650()
    T = robot.fk_rig(robot.random_configurations(5, (3,)))
    T[1, :3, 3] = [0.0, 0.0, 3.0]
    with pytest.raises(IKError) as err:
        solve_ik(robot, T, max_iterations=150)
    assert "1 of 3 targets (e.g. flat index 1)" in str(err.value)
    assert err.value.failed.tolist() == [False, True, False]
    assert err.value.position_residual[1] > 1.5
    assert err.value.position_residual[0] < 1e-8 and err.value.position_residual[2] < 1e-8


def test_reproducible_with_the_same_rng():
    robot = viper650()
    T = robot.fk_rig(robot.random_configurations(9, (5,)))
    a, b = solve_ik(robot, T, rng=4), solve_ik(robot, T, rng=4)
    np.testing.assert_array_equal(a.q, b.q)


@pytest.mark.parametrize("kwargs,needle", [
    (dict(restarts=-1), "restarts"),
    (dict(lanes=0), "lanes"),
    (dict(tol_position=0.0), "tol_position"),
    (dict(max_step=float("inf")), "max_step"),
])
def test_bad_arguments(kwargs, needle):
    robot = viper650()
    with pytest.raises(StereovsError, match=needle):
        solve_ik(robot, np.eye(4), **kwargs)


def test_bad_target_shape():
    with pytest.raises(StereovsError, match="T_base_rig"):
        solve_ik(viper650(), np.eye(3))
    with pytest.raises(StereovsError, match="does not broadcast"):
        solve_ik(viper650(), np.stack([np.eye(4)] * 3), q_guess=np.zeros((2, 6)))


def test_rotation_only_change_is_solved():
    robot = viper650()
    q0 = np.radians([0.0, -70.0, 160.0, 10.0, 40.0, 0.0])
    T0 = robot.fk_rig(q0)
    T = T0 @ se3.make(so3.exp(np.array([0.0, 0.0, np.radians(30.0)])), np.zeros(3))
    res = solve_ik(robot, T, q_guess=q0)
    dp, dr = pose_error(robot.fk_rig(res.q), T)
    assert dp < 1e-8 and dr < 1e-8
