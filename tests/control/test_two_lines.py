"""pbvs-two-lines (thesis §3.4): the virtual third line, convergence with both pose laws,
decoupling, noise and the singular (parallel) case."""

import numpy as np
import pytest

from stereovs.geometry import plucker as lines
from stereovs.control import registry
from stereovs.control.pbvs_two_lines import PBVSTwoLines, virtual_line
from stereovs.errors import ConfigError
from stereovs.geometry import so3
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from tests.helpers import assert_converged_at_goal, observation as _obs, rig_displacement as _rig_displacement, starts as _starts, target as _target

OPTIONS = [
    ['law_options.pose_law="plucker"'],
    ['law_options.pose_law="plucker"', "law_options.virtual_in_rotation=false"],
    ['law_options.pose_law="plucker"', 'law_options.translation_task="distance"'],
    ['law_options.pose_law="euclidean"'],
]


@pytest.fixture(scope="module")
def sc():
    return scenario.load("two_lines_plucker")


def test_registered_for_exactly_two_lines():
    law = registry.get("pbvs-two-lines")
    assert law is PBVSTwoLines and law.min_lines == law.max_lines == 2
    v, w = lines.from_points(np.array([[0, 0, 1.0], [0.1, 0, 1], [0, 0.1, 1]]), np.array([[0, 0.1, 1.1], [0.1, 0.1, 1.2], [0.1, 0.1, 1.0]]))
    with pytest.raises(ConfigError, match="2 object lines"):
        PBVSTwoLines(_target(v, w), StereoRig.thesis())
    with pytest.raises(ConfigError):
        scenario.load("fig3_11_plucker", ['law="pbvs-two-lines"', "law_options={}"])


def test_virtual_line_is_the_common_perpendicular():
    rng = np.random.default_rng(3)
    p1, p2 = rng.normal(size=(2, 50, 3))
    d1, d2 = rng.normal(size=(2, 50, 3))
    v1, w1 = lines.from_point_direction(p1, d1)
    v2, w2 = lines.from_point_direction(p2, d2)
    v3, w3, m1, m2, bad = virtual_line(v1, w1, v2, w2)
    assert not bad.any()
    vr, wr = lines.virtual_third_line(v1, w1, v2, w2)  # eq. 3.9–3.11 as printed
    s = np.sign(np.sum(vr * v3, axis=-1))[:, None]
    np.testing.assert_allclose(v3, s * vr, atol=1e-9)
    np.testing.assert_allclose(w3, s * wr, atol=1e-9)
    np.testing.assert_allclose(np.sum(v3 * v1, -1), 0, atol=1e-12)
    np.testing.assert_allclose(np.sum(v3 * v2, -1), 0, atol=1e-12)
    # m1, m2 lie on L3
    np.testing.assert_allclose(np.cross(m1, v3), w3, atol=1e-9)
    np.testing.assert_allclose(np.cross(m2, v3), w3, atol=1e-9)


def test_virtual_line_moves_with_the_object():
    """L3 is defined by the object's two lines only, so it transforms like a real line: this is
    what lets the distance law use ḋ3 = −(v3 × ŵ3)·V."""
    v1, w1 = lines.from_points([-0.06, 0.06, 1.0], [0.0, -0.07, 1.03])
    v2, w2 = lines.from_points([0.06, 0.05, 0.98], [0.0, 0.02, 1.10])
    v3, w3, *_ = virtual_line(v1, w1, v2, w2)
    R, t = so3.from_rotvec_deg([20, -30, 10]), np.array([0.1, -0.2, 0.3])
    a = virtual_line(*lines.transform(R, t, v1, w1), *lines.transform(R, t, v2, w2))
    b = lines.transform(R, t, v3, w3)
    np.testing.assert_allclose(a[0], b[0], atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], atol=1e-12)


def test_meeting_lines_give_a_well_defined_virtual_line():
    p = np.array([0.02, -0.01, 1.0])
    v1, w1 = lines.from_point_direction(p, [0.3, 1.0, 0.1])
    v2, w2 = lines.from_point_direction(p, [-0.4, 1.0, 0.2])
    v3, w3, _, _, bad = virtual_line(v1, w1, v2, w2)
    assert not bad
    c = np.cross(v1, v2)
    np.testing.assert_allclose(abs(v3 @ c) / np.linalg.norm(c), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(p, v3), w3, atol=1e-12)  # through the meeting point


@pytest.mark.parametrize("opts", OPTIONS, ids=["plucker", "plucker-2-directions", "plucker-distance", "euclidean"])
def test_converges_to_the_ground_truth_goal_from_several_starts(opts):
    sc = scenario.load("two_lines_plucker", opts)
    T0 = _starts(sc, [[10, -15, 20], [0, 0, 35], [15, 10, -15], [20, 0, 10]],
                 [[0.02, 0.02, 0.3], [0.02, -0.02, 0.25], [0.03, 0.0, 0.15], [-0.03, 0.02, 0.1]])
    res = engine.simulate(sc, T_rig_obj_initial=T0, record=False)
    assert len(res.status) == 4
    assert_converged_at_goal(res)


def test_exponential_decrease(sc):
    res = engine.simulate(sc)
    tr = res.history["translation_task_norm"][:100, 0]
    rot = res.history["rotation_task_norm"][:100, 0]
    np.testing.assert_allclose(tr[1:] / tr[:-1], 0.85, atol=5e-3)  # H_V square (L1, L2, L3)
    assert np.all(rot[1:] < rot[:-1])
    np.testing.assert_allclose(rot[31:] / rot[30:-1], 0.85, atol=1e-3)


def test_euclidean_pose_law_moves_the_rig_on_a_straight_line():
    sc = scenario.load("two_lines_plucker", ['law_options.pose_law="euclidean"'])
    res = engine.simulate(sc)
    assert res.status[0] == "converged" and res.reached_goal[0]
    tr = res.history["translation_error_m"][:60, 0]
    np.testing.assert_allclose(tr[1:] / tr[:-1], 0.85, atol=2e-3)


def test_decoupling(sc):
    # pure translation: the directions (L3's too) never change, Ω = 0
    res = engine.simulate(sc, T_rig_obj_initial=_rig_displacement(sc, [0, 0, 0], [0.05, -0.04, -0.15]))
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert np.abs(res.history["twist"][:, 0, 3:]).max() < 1e-12
    # pure rotation about the rig origin: the three distances stay at d*, V = 0
    res = engine.simulate(sc, T_rig_obj_initial=_rig_displacement(sc, [2.0, -3.0, 1.5], [0, 0, 0]))
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert np.abs(res.history["twist"][:, 0, :3]).max() < 1e-12


@pytest.mark.parametrize("opts", [OPTIONS[0], OPTIONS[3]], ids=["plucker", "euclidean"])
def test_noise_stays_bounded(opts):
    sc = scenario.load("two_lines_plucker", opts + ["noise.pixel=1.0", "stop.task_tolerance=0.0", "stop.settle_window=60", "iterations=300"])
    res = engine.simulate(sc)
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert res.history["rotation_error_deg"][-60:, 0].max() < 0.5
    assert res.history["translation_error_m"][-60:, 0].max() < 0.02


@pytest.mark.parametrize("pose_law", ["plucker", "euclidean"])
def test_parallel_lines_are_singular(pose_law):
    v, w = lines.from_point_direction(np.array([[-0.05, 0, 1.0], [0.05, 0.02, 1.1]]), np.array([[0.2, 1.0, 0.1]] * 2))
    law = PBVSTwoLines(_target(v, w), StereoRig.thesis(), options={"pose_law": pose_law})
    out, _ = law.step(_obs(v, w), {})
    assert out.singular[0] and np.all(out.twist == 0)
    # a non-parallel target but a (numerically) parallel measurement: singular too
    v2, w2 = lines.from_point_direction(np.array([[-0.05, 0, 1.0], [0.05, 0.02, 1.1]]), np.array([[0.2, 1.0, 0.1], [-0.3, 1.0, 0.1]]))
    law = PBVSTwoLines(_target(v2, w2), StereoRig.thesis(), options={"pose_law": pose_law})
    out, _ = law.step(_obs(v, w), {})
    assert out.singular[0]
    # closed loop with a parallel two-line object: the engine stops at once
    seg = [[[-0.07, -0.10, 0.0], [-0.03, 0.10, 0.02]], [[0.03, -0.10, 0.0], [0.07, 0.10, 0.02]]]
    sc = scenario.from_dict({
        "law": "pbvs-two-lines", "iterations": 20, "object": {"lines": seg}, "law_options": {"pose_law": pose_law},
        "initial": {"translation": [0.0, 0.0, 1.1], "rotation": [0, 0, 5]},
        "desired": {"translation": [0.0, 0.0, 1.0], "rotation": [0, 0, 0]},
    })
    res = engine.simulate(sc)
    assert res.status[0] == "singular" and res.iterations[0] == 0


def test_scenario_runs_to_its_expected_outcome(sc):
    assert sc.meta["figure"] == "§3.4" and sc.meta["thesis_outcome"]
    res = engine.simulate(sc, record=False)
    assert res.status[0] == "converged" and res.reached_goal[0]
