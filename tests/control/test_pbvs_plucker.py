"""pbvs-plucker (thesis §3.2): signs by finite differences, closed-loop convergence against the
ground truth, exponential decrease, decoupling, noise, calibration, singular cases, and the
two limits found by simulation (spurious equilibria with n = 3, stalls with n > 3)."""

import numpy as np
import pytest

from stereovs.geometry import plucker as lines
from stereovs.control import registry
from stereovs.control.base import Gains
from stereovs.control.pbvs_plucker import PBVSPlucker
from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from tests.helpers import assert_converged_at_goal, observation as _obs, rig_displacement as _rig_displacement, starts as _starts, target as _target

BIG_IMAGES = ["rig.image_size=[6000,4000]", "rig.principal_point_px=[3000.0,2000.0]"]
FOUR_LINES = (
    "object.lines=[[[-0.06,0.06,0.0],[0.0,-0.07,0.03]],[[0.0,-0.07,0.03],[0.06,0.05,-0.02]],"
    "[[0.06,0.05,-0.02],[0.0,0.02,0.1]],[[0.0,0.02,0.1],[-0.06,0.06,0.0]]]"
)


@pytest.fixture(scope="module")
def sc():
    return scenario.load("fig3_11_plucker")


def _object_lines(sc, T_rig_obj):
    seg = sc.object.segments
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    R, t = se3.split(T_rig_obj)
    return lines.transform(R, t, v, w)


def test_registered_with_its_options():
    law = registry.get("pbvs-plucker")
    assert law is PBVSPlucker and law.min_lines == 3 and law.max_lines is None
    assert law.options["translation_task"].choices == ("squared", "distance")
    with pytest.raises(ConfigError, match="translation_task"):
        law.validate_options({"translation_task": "cubed"})


@pytest.mark.parametrize("form", ["squared", "distance"])
def test_task_rates_match_finite_differences(sc, form):
    """Our signs: ė_V = −λ e_V exactly (n = 3) and ė_Ω = H_Ω Ω, measured on the moved lines."""
    T0 = sc.T_rig_obj_initial
    v0, w0 = _object_lines(sc, sc.T_rig_obj_desired)
    law = PBVSPlucker(_target(v0, w0), StereoRig.thesis(), Gains(0.15, 0.15), {"translation_task": form})
    v, w = _object_lines(sc, T0)
    out, _ = law.step(_obs(v, w), {})
    h = 1e-6
    Tm = se3.exp(h * out.twist[0])  # T_old_new
    Ti = se3.inverse(Tm)
    vp, wp = lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)
    outp, _ = law.step(_obs(vp, wp), {})
    de = (outp.task[0] - out.task[0]) / h
    n = 3
    eV, eW = out.task[0, :n], out.task[0, n:]
    np.testing.assert_allclose(de[:n], -0.15 * eV, atol=1e-6)
    W = out.twist[0, 3:]
    np.testing.assert_allclose(de[n:], np.concatenate([np.cross(-W, vi) for vi in v]), atol=1e-6)
    # the Lyapunov function ½‖e_Ω‖² decreases
    assert de[n:] @ eW < 0


@pytest.mark.parametrize("form", ["squared", "distance"])
def test_converges_to_the_ground_truth_goal_from_several_starts(sc, form):
    sc = scenario.load("fig3_11_plucker", [f'law_options.translation_task="{form}"'])
    T0 = _starts(sc, [[10, -15, 20], [-20, 5, 0], [0, 0, 35], [15, 10, -15]],
                 [[0.02, 0.02, 0.3], [-0.03, 0.02, 0.1], [0.02, -0.02, 0.25], [0.03, 0.0, 0.15]])
    res = engine.simulate(sc, T_rig_obj_initial=T0, record=False)
    assert len(res.status) == 4
    assert_converged_at_goal(res)


def test_exponential_decrease_of_both_tasks(sc):
    res = engine.simulate(sc)
    assert res.status[0] == "converged" and res.reached_goal[0]
    tr = res.history["translation_task_norm"][:100, 0]
    rot = res.history["rotation_task_norm"][:100, 0]
    # n = 3: ė_V = −λ e_V exactly in continuous time; one SE(3) step of a constant screw adds O(λ²)
    np.testing.assert_allclose(tr[1:] / tr[:-1], 0.85, atol=5e-3)
    # e_Ω is not in the range of H_Ω far from the goal, so its rate is only asymptotically 1 − λ
    assert np.all(rot[1:] < rot[:-1])
    np.testing.assert_allclose(rot[31:] / rot[30:-1], 0.85, atol=1e-3)
    # the ground-truth errors the thesis plots decrease monotonically, the velocities too
    gt_r = res.history["rotation_error_deg"][:100, 0]
    gt_t = res.history["translation_error_m"][:100, 0]
    assert np.all(np.diff(gt_r) < 0) and np.all(np.diff(gt_t) < 0)
    nv = np.linalg.norm(res.history["twist"][:100, 0, :3], axis=1)
    np.testing.assert_allclose(nv[31:] / nv[30:-1], 0.85, atol=2e-3)


def test_pure_translation_start_commands_no_rotation(sc):
    """The rotation law depends on the directions only: V moves w, never v."""
    T0 = _rig_displacement(sc, [0, 0, 0], [0.05, -0.04, -0.15])
    res = engine.simulate(sc, T_rig_obj_initial=T0)
    assert res.status[0] == "converged" and res.reached_goal[0]
    W = res.history["twist"][:, 0, 3:]
    assert np.abs(W).max() < 1e-12
    assert np.abs(res.history["rotation_task_norm"][:, 0]).max() < 1e-12


def test_pure_rotation_start_commands_no_translation(sc):
    """Thesis §3.2.4/Fig. 3.10: the translation task (distances) does not depend on the rotation:
    a rig turned about its own origin has d = d*, so V = 0 at every iteration."""
    T0 = _rig_displacement(sc, [2.0, -3.0, 1.5], [0, 0, 0])
    res = engine.simulate(sc, T_rig_obj_initial=T0)
    assert res.status[0] == "converged" and res.reached_goal[0]
    V = res.history["twist"][:, 0, :3]
    assert np.abs(V).max() < 1e-12
    assert res.history["translation_task_norm"][:, 0].max() < 1e-12


def test_tasks_are_invariant_under_the_other_motion(sc):
    """Law level: e_Ω is unchanged by a rig translation, e_V by a rig rotation about its origin."""
    vd, wd = _object_lines(sc, sc.T_rig_obj_desired)
    law = PBVSPlucker(_target(vd, wd), StereoRig.thesis())
    v, w = _object_lines(sc, sc.T_rig_obj_initial)
    out, _ = law.step(_obs(v, w), {})
    vt, wt = lines.transform(np.eye(3), [0.1, -0.2, 0.3], v, w)  # rig translated
    out_t, _ = law.step(_obs(vt, wt), {})
    np.testing.assert_allclose(out_t.task[0, 3:], out.task[0, 3:], atol=1e-15)
    np.testing.assert_allclose(out_t.twist[0, 3:], out.twist[0, 3:], atol=1e-15)
    R = so3.from_rotvec_deg([20, -10, 5])
    vr, wr = lines.transform(R, np.zeros(3), v, w)  # rig rotated about its origin
    out_r, _ = law.step(_obs(vr, wr), {})
    np.testing.assert_allclose(out_r.task[0, :3], out.task[0, :3], atol=1e-14)
    np.testing.assert_allclose(out_r.twist[0, :3], R @ out.twist[0, :3], atol=1e-14)  # same V, rotated frame


def test_noise_stays_bounded():
    sc = scenario.load("fig3_12_plucker_noise")
    res = engine.simulate(sc, run_ids=[0])
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert res.iterations[0] >= 200  # the scenario runs on to show the noise floor
    tail_r = res.history["rotation_error_deg"][-100:, 0]
    tail_t = res.history["translation_error_m"][-100:, 0]
    # thesis Fig. 3.12: ~0.5° and ~5 cm; ours is well inside
    assert tail_r.max() < 0.5 and tail_t.max() < 0.02
    assert np.all(np.isfinite(res.history["twist"]))


def test_calibration_errors_give_a_static_error():
    sc = scenario.load("fig3_13_plucker_calibration")
    res = engine.simulate(sc)
    assert res.status[0] in ("local_minimum", "converged") and not res.reached_goal[0]
    assert 1.0 < res.final_rotation_error_deg[0] < 6.0
    assert 0.02 < res.final_translation_error_m[0] < 0.4
    # the velocities still decrease to ~zero (thesis: "the control laws still decrease to zero")
    tw = res.history["twist"][-2, 0]
    assert np.linalg.norm(tw) < 1e-6


def test_coplanar_v_cross_w_is_singular():
    """Three lines whose feet of perpendicular (v × w) lie in one plane through the origin
    (here y = 0): moving along y keeps every distance to first order, H_V has rank 2."""
    feet = np.array([[-0.08, 0.0, 1.0], [0.05, 0.0, 1.1], [0.0, 0.0, 0.9]])
    ey = np.array([0.0, 1.0, 0.0])
    tilt = np.array([0.3, -0.2, 0.25])
    side = np.cross(feet, ey)
    side /= np.linalg.norm(side, axis=1)[:, None]
    d = ey + tilt[:, None] * side  # ⊥ each foot: the foot is the closest point to the origin
    v, w = lines.from_point_direction(feet, d)
    np.testing.assert_allclose(np.cross(v, w), feet, atol=1e-12)
    law = PBVSPlucker(_target(v, w), StereoRig.thesis())
    out, _ = law.step(_obs(v, w), {})
    assert out.singular[0] and np.all(out.twist == 0)
    # closed loop: the engine stops at once with outcome "singular"
    seg = np.stack([feet - 0.07 * d / np.linalg.norm(d, axis=1)[:, None], feet + 0.07 * d / np.linalg.norm(d, axis=1)[:, None]], axis=1)
    sc = scenario.from_dict({
        "law": "pbvs-plucker", "iterations": 20,
        "object": {"lines": seg.tolist()},
        "initial": {"translation": [0.0, 0.0, 0.0], "rotation": [0, 0, 0]},  # the singular configuration
        "desired": {"translation": [0.0, 0.0, 0.1], "rotation": [0, 0, 0]},
    })
    res = engine.simulate(sc)
    assert res.status[0] == "singular" and res.iterations[0] == 0


def test_parallel_lines_make_the_rotation_singular():
    v = np.array([[0.0, 1.0, 0.0]] * 3)
    w = np.cross(np.array([[0.1, 0, 1], [-0.1, 0, 1], [0, 0, 1.2]]), v)
    law = PBVSPlucker(_target(v, w), StereoRig.thesis())
    out, _ = law.step(_obs(v, w), {})
    assert out.singular[0] and np.all(out.twist == 0)


def test_three_distances_do_not_fix_the_position():
    """§3.3.2 claims that v = v* and d = d* imply the goal for three lines with non-coplanar
    v×w. Not so: the rig positions at distances d*_i from the three lines are the common points
    of three cylinders, and the goal is only one of them. From this start (images enlarged so
    that the object stays in view) the loop zeroes the task 0.89 m away from the goal."""
    sc = scenario.load("fig3_11_plucker", BIG_IMAGES + ["initial.rotation=[13.0,23.0,-30.0]", "initial.translation=[-0.26,-0.10,1.18]"])
    res = engine.simulate(sc)
    assert res.status[0] == "converged" and res.final_task_norm[0] < 1e-8
    assert res.final_rotation_error_deg[0] < 1e-6  # the rotation law is globally convergent
    assert not res.reached_goal[0] and res.final_translation_error_m[0] > 0.5
    _, w = _object_lines(sc, se3.inverse(res.history["T_obj_rig"][-1, 0]))
    _, wd = _object_lines(sc, sc.T_rig_obj_desired)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), np.linalg.norm(wd, axis=1), atol=1e-8)


def test_more_than_three_lines_can_stall():
    """§3.2.4: with n > 3 the least-squares law only ensures L̇ = −λ eᵀ H H⁺ e ≤ 0. With four
    lines and the distance task, this start stalls where H_Vᵀ e_V = 0, e_V ≠ 0 (V → 0 while
    the task stays at 0.08 m); the squared task converges from the same start."""
    start = ["initial.rotation=[2.65,-6.34,-39.3]", "initial.translation=[-0.30,0.21,1.12]", "stop.task_tolerance=0.0", "iterations=300"]
    sc = scenario.load("fig3_11_plucker", BIG_IMAGES + [FOUR_LINES, 'law_options.translation_task="distance"'] + start)
    res = engine.simulate(sc)
    k = res.iterations[0]
    assert not res.reached_goal[0] and res.final_translation_error_m[0] > 0.3
    assert res.history["translation_task_norm"][k, 0] > 0.05
    assert np.linalg.norm(res.history["twist"][k - 1, 0, :3]) < 1e-4
    sc2 = scenario.load("fig3_11_plucker", BIG_IMAGES + [FOUR_LINES, 'law_options.translation_task="squared"'] + start)
    res2 = engine.simulate(sc2, record=False)
    assert res2.reached_goal[0]


@pytest.mark.parametrize(
    "name, status, goal",
    [("fig3_11_plucker", "converged", True), ("fig3_12_plucker_noise", "converged", True),
     ("fig3_13_plucker_calibration", "local_minimum", False)],
)
def test_scenarios_run_to_their_expected_outcome(name, status, goal):
    sc = scenario.load(name)
    assert sc.law == "pbvs-plucker" and sc.meta["figure"] and sc.meta["thesis_outcome"]
    res = engine.simulate(sc, record=False)
    assert res.status[0] == status and bool(res.reached_goal[0]) is goal
