"""Closed-loop tests of the simulator with the pbvs-euclidean law, against the ground truth."""

import numpy as np
import pytest

from stereovs.control import registry
from stereovs.control.base import ControlLaw
from stereovs.control.pbvs_euclidean import PBVSEuclidean
from stereovs.geometry import se3, so3
from stereovs.sim import engine, scenario
from tests.helpers import assert_converged_at_goal, rig_displacement as _rig_displacement, starts as _starts


@pytest.fixture(scope="module")
def sc():
    return scenario.load("fig3_4_euclidean")


def test_converges_to_the_ground_truth_goal_from_several_starts(sc):
    T0 = _starts(sc, [[10, -15, 20], [-20, 5, 0], [0, 0, 35], [5, 25, -10]],
                 [[0.02, 0.02, 0.3], [-0.03, 0.02, 0.1], [0.0, 0.0, 0.0], [0.02, -0.02, 0.4]])
    res = engine.simulate(sc, T_rig_obj_initial=T0)
    assert len(res.status) == 4
    assert_converged_at_goal(res)


def test_exponential_decrease_and_straight_line_path(sc):
    res = engine.simulate(sc)
    tr = res.history["translation_error_m"][:60, 0]
    rot = res.history["rotation_error_deg"][:60, 0]
    # discrete PBVS with gain λ = 0.15: each error shrinks by (1 − λ) per iteration
    np.testing.assert_allclose(tr[1:] / tr[:-1], 0.85, atol=2e-3)
    np.testing.assert_allclose(rot[1:] / rot[:-1], 0.85, atol=2e-3)
    v = res.history["twist"][:40, 0]
    nv = np.linalg.norm(v[:, :3], axis=1)
    np.testing.assert_allclose(nv[1:] / nv[:-1], 0.85, atol=2e-3)



def _off_line(sc, res):
    T_dc = sc.T_rig_obj_desired @ res.history["T_obj_rig"][:, 0]
    p = T_dc[:, :3, 3]
    d = p[0] / np.linalg.norm(p[0])
    return np.linalg.norm(p - np.outer(p @ d, d), axis=1).max() / np.linalg.norm(p[0]), np.linalg.norm(p[0])


def test_rig_origin_moves_on_a_straight_line(sc):
    """Straight in continuous time (ṫ = −λ t); the exact SE(3) step of a screw bends it by O(λ dt)."""
    res = engine.simulate(sc)
    off, dist = _off_line(sc, res)
    assert off < 1.2e-2
    fine = scenario.load("fig3_4_euclidean", ["dt=0.1", "iterations=3000"])
    res_fine = engine.simulate(fine)
    off_fine, _ = _off_line(fine, res_fine)
    assert off_fine < 0.12 * off  # ten times smaller steps: about ten times closer to the line
    assert res_fine.path_length_m[0] == pytest.approx(dist, rel=1e-3)


def test_pure_rotation_commands_no_translation(sc):
    T0 = _rig_displacement(sc, [3, -3, 20], [0.0, 0.0, 0.0])
    res = engine.simulate(sc, T_rig_obj_initial=T0)
    V = res.history["twist"][:, 0, :3]
    assert np.abs(V).max() < 1e-12
    assert res.reached_goal[0]


def test_pure_translation_commands_no_rotation(sc):
    T0 = _rig_displacement(sc, [0, 0, 0], [0.04, -0.03, -0.25])
    res = engine.simulate(sc, T_rig_obj_initial=T0)
    W = res.history["twist"][:, 0, 3:]
    assert np.abs(W).max() < 1e-12
    assert res.reached_goal[0]


def test_batch_of_one_equals_batch_member_and_noise_is_keyed_by_run():
    sc = scenario.load("fig3_5_euclidean_noise", ["iterations=40"])
    T0 = _starts(sc, [[10, -15, 20], [-5, 5, 10], [0, 10, 0]], [[0, 0, -0.2], [0.02, 0, -0.1], [0, 0.03, 0]])
    full = engine.simulate(sc, T_rig_obj_initial=T0, run_ids=[0, 1, 2])
    one = engine.simulate(sc, T_rig_obj_initial=T0[1:2], run_ids=[1])
    np.testing.assert_array_equal(one.history["T_obj_rig"][:, 0], full.history["T_obj_rig"][:, 1])
    assert one.status[0] == full.status[1]
    other = engine.simulate(sc, T_rig_obj_initial=T0[1:2], run_ids=[7])
    assert not np.array_equal(other.history["T_obj_rig"][-1, 0], one.history["T_obj_rig"][-1, 0])


def test_noise_gives_a_small_bounded_error():
    sc = scenario.load("fig3_5_euclidean_noise")
    res = engine.simulate(sc)
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert 1e-4 < res.final_rotation_error_deg[0] < 0.5
    assert 1e-5 < res.final_translation_error_m[0] < 0.02


def test_calibration_error_converges_off_the_goal_and_teaching_cancels_it():
    sc = scenario.load("fig3_6_euclidean_calibration")
    res = engine.simulate(sc)
    # the task converges (velocities vanish) but the ground truth is off: static error
    assert res.status[0] in ("converged", "local_minimum") or res.final_task_norm[0] < 1e-6
    assert not res.reached_goal[0]
    assert res.final_rotation_error_deg[0] > 1.0 and res.final_translation_error_m[0] > 0.02
    taught = engine.simulate(scenario.load("fig3_6_euclidean_calibration", ['desired_features="taught"']))
    assert taught.reached_goal[0] and taught.final_translation_error_m[0] < 1e-6


def test_velocity_saturation_scales_the_whole_screw():
    tw = np.array([[0.3, 0.4, 0.0, 0.0, 0.0, np.deg2rad(50)]])
    sat = scenario.Saturation(max_linear_m=0.1, max_angular_deg=20)
    out = engine.saturate(tw, sat)
    assert np.linalg.norm(out[0, :3]) <= 0.1 + 1e-12 and np.linalg.norm(out[0, 3:]) <= np.deg2rad(20) + 1e-12
    np.testing.assert_allclose(np.cross(out[0, :3], tw[0, :3]), 0, atol=1e-15)  # direction kept
    assert out[0, 5] / tw[0, 5] == pytest.approx(out[0, 0] / tw[0, 0])  # one scale for V and Ω
    sc = scenario.load("fig3_4_euclidean", ["saturation.max_linear_m=0.01"])
    res = engine.simulate(sc)
    assert np.linalg.norm(res.history["twist"][:, 0, :3], axis=1).max() <= 0.01 + 1e-12
    assert res.reached_goal[0]


# --- outcome classes, with laws written for the purpose -------------------------------------
class _Frozen(ControlLaw):
    name = "test-frozen"
    summary = "commands nothing"
    min_lines = 1

    def step(self, obs, state):
        B = obs.batch
        e = np.ones((B, 1))
        return self.rigid_output(np.zeros((B, 3)), np.zeros((B, 3)), e, e[:, 0], e[:, 0], np.zeros(B, bool)), state


class _Away(PBVSEuclidean):
    name = "test-away"
    summary = "moves backwards (wrong sign of pbvs-euclidean)"

    def step(self, obs, state):
        out, _ = super().step(obs, state)
        return self.rigid_output(-out.twist[:, :3], -out.twist[:, 3:], out.task, out.task_norm, out.task_norm, out.singular), state


@pytest.fixture
def fake_laws(monkeypatch):
    laws = dict(registry._laws())
    laws.update({"test-frozen": _Frozen, "test-away": _Away})
    monkeypatch.setattr(registry, "_laws", lambda: laws)
    return laws


def test_a_law_that_stops_early_is_a_local_minimum(fake_laws):
    sc = scenario.load("fig3_4_euclidean", ['law="test-frozen"'])
    res = engine.simulate(sc)
    assert res.status[0] == "local_minimum" and not res.reached_goal[0]
    assert res.iterations[0] == 2 * sc.stop.settle_window


def test_wrong_sign_loses_the_features(fake_laws):
    sc = scenario.load("fig3_4_euclidean", ['law="test-away"', "gain=0.3"])
    res = engine.simulate(sc)
    assert res.status[0] in ("feature_lost", "diverged") and not res.reached_goal[0]


def test_singular_line_and_lost_feature_at_start(sc):
    # a start where one edge is parallel to the baseline (horizontal): not reconstructable
    a = sc.object.segments[0, 1] - sc.object.segments[0, 0]
    a = a / np.linalg.norm(a)
    axis = np.cross(a, [1.0, 0, 0])
    R = so3.exp(axis / np.linalg.norm(axis) * np.arccos(a[0]))  # R a = x: edge 0 along the baseline
    # put that edge at height y = 0 (the plane of the two centres), 1 m ahead
    p0 = R @ sc.object.segments[0, 0]
    T_sing = se3.make(R, np.array([0.0, 0.0, 1.0]) - [0.0, p0[1], p0[2]])
    # an object far to the side: outside the images
    T_out = se3.make(np.eye(3), [0.6, 0.0, 1.0])
    res = engine.simulate(sc, T_rig_obj_initial=np.stack([T_sing, T_out]))
    assert res.status.tolist() == ["singular", "feature_lost"]
    assert res.iterations.tolist() == [0, 0]
