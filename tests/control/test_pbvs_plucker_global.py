"""pbvs-plucker-global: task rates by finite differences, the tasks against the ground-truth
displacement (hypothesis), closed loop to the goal (including the start where the thesis law
converges 0.89 m away), decoupling, conditioning independent of the object's size and
distance, singular and bad input."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from stereovs.control import registry
from stereovs.control.base import Gains, Observation
from stereovs.control.pbvs_plucker_global import PBVSPluckerGlobal, global_tasks, widest_pair
from stereovs.errors import ConfigError
from stereovs.geometry import plucker as lines
from stereovs.geometry import se3, so3
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from tests.helpers import assert_converged_at_goal, observation as _obs, rig_displacement, target as _target

BIG_IMAGES = ["rig.image_size=[6000,4000]", "rig.principal_point_px=[3000.0,2000.0]"]
GLOBAL = ['law="pbvs-plucker-global"', "law_options={}"]


@pytest.fixture(scope="module")
def sc():
    return scenario.load("fig3_11_plucker", GLOBAL)


def _lines(sc, T_rig_obj):
    seg = sc.object.segments
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    R, t = se3.split(T_rig_obj)
    return lines.transform(R, t, v, w)


def _law(sc, **opts):
    v0, w0 = _lines(sc, sc.T_rig_obj_desired)
    return PBVSPluckerGlobal(_target(v0, w0), StereoRig.thesis(), Gains(0.15, 0.15), opts)


def test_registered_with_its_options():
    law = registry.get("pbvs-plucker-global")
    assert law is PBVSPluckerGlobal and law.min_lines == 2
    with pytest.raises(ConfigError, match="weights"):
        law.validate_options({"weights": "random"})
    with pytest.raises(ConfigError, match="needs at least 2"):
        PBVSPluckerGlobal(_target(np.eye(3)[:1], np.zeros((1, 3))), StereoRig.thesis())


def test_moment_residual_rate_matches_finite_differences(sc):
    """ė_w,i = [v_i]× V − Ω × e_w,i (our convention) and d/dt θu = −λ θu along the commanded
    screw, measured on lines moved by se3.exp(±h τ) for an arbitrary screw and for the law's."""
    law = _law(sc)
    T_des_cur = se3.make(so3.from_rotvec_deg([12.0, -20.0, 25.0]), [0.08, -0.05, 0.12])
    T0 = se3.inverse(T_des_cur) @ sc.T_rig_obj_desired
    v, w = _lines(sc, T0)
    c = np.ones((1, 3))
    out, _ = law.step(_obs(v, w), {})
    rng = np.random.default_rng(3)
    for tau in (rng.normal(size=6) * [0.1, 0.1, 0.1, 0.3, 0.3, 0.3], out.twist[0]):
        h = 1e-6
        res = []
        for s in (h, -h):
            Ti = se3.inverse(se3.exp(s * tau))  # T_new_old
            vp, wp = lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)
            res.append(global_tasks(vp[None], wp[None], law.target.v, law.target.w, c))
        R, tu, e_w, x, A, sing = global_tasks(v[None], w[None], law.target.v, law.target.w, c)
        de_w = (res[0][2] - res[1][2]) / (2 * h)
        V, W = tau[:3], tau[3:]
        expected = np.cross(v, V) - np.cross(W, e_w[0])
        np.testing.assert_allclose(de_w[0], expected, atol=1e-7)
        # x = H⁺ e_w is Rᵀ t: ẋ = V − Ω × x (the error screw of PBVS)
        dx = (res[0][3] - res[1][3]) / (2 * h)
        np.testing.assert_allclose(dx[0], V - np.cross(W, x[0]), atol=1e-7)
    dtu = (res[0][1] - res[1][1]) / (2 * h)
    np.testing.assert_allclose(dtu[0], -0.15 * tu[0], atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(
    rot=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    tr=st.lists(st.floats(-0.4, 0.4), min_size=3, max_size=3),
    n=st.integers(2, 5),
    seed=st.integers(0, 10_000),
)
def test_tasks_are_the_displacement_so_the_goal_is_the_only_equilibrium(rot, tr, n, seed):
    """For random lines (any n ≥ 2) and any displacement whose lines turn < 90°, the tasks are
    exactly θu(R) and Rᵀt of the ground-truth T_des_cur: the command is zero iff R = I, t = 0."""
    rng = np.random.default_rng(seed)
    p, q = rng.uniform(-0.3, 0.3, (n, 3)) + [0, 0, 1.0], rng.uniform(-0.3, 0.3, (n, 3)) + [0, 0, 1.0]
    v_d, w_d = lines.from_points(p, q)
    R = so3.from_rotvec_deg(rot)
    t = np.asarray(tr)
    # current lines: X_des = R X_cur + t  →  X_cur = Rᵀ (X_des − t)
    v_c, w_c = lines.transform(R.T, -R.T @ t, v_d, w_d)
    spread = np.linalg.svd(v_d, compute_uv=False)
    if spread[1] < 1e-3 * spread[0]:
        return
    Rh, tu, e_w, x, A, sing = global_tasks(v_c[None], w_c[None], v_d, w_d, np.ones((1, n)))
    assert not sing[0]
    np.testing.assert_allclose(Rh[0], R, atol=1e-9)
    np.testing.assert_allclose(tu[0], so3.log(R), atol=1e-9)
    np.testing.assert_allclose(x[0], R.T @ t, atol=1e-9)
    # conditioning weights and the virtual direction of the widest pair do not move the equilibrium
    c = rng.uniform(0.1, 1.0, (1, n))
    for pair in (None, widest_pair(v_d)):
        _, tu2, _, x2, _, _ = global_tasks(v_c[None], w_c[None], v_d, w_d, c, pair)
        np.testing.assert_allclose(tu2[0], so3.log(R), atol=1e-9)
        np.testing.assert_allclose(x2[0], R.T @ t, atol=1e-9)


def test_reaches_the_goal_where_the_thesis_law_converges_elsewhere():
    """The start of test_three_distances_do_not_fix_the_position (pbvs-plucker zeroes its task
    0.89 m from the goal): the global law reaches the goal, on the same path as pbvs-euclidean
    (the pose from lines computed by another route, geometry.pose.estimate)."""
    start = ["initial.rotation=[13.0,23.0,-30.0]", "initial.translation=[-0.26,-0.10,1.18]"]
    sc = scenario.load("fig3_11_plucker", BIG_IMAGES + GLOBAL + start)
    res = engine.simulate(sc)
    assert_converged_at_goal(res)
    ref = engine.simulate(scenario.load("fig3_11_plucker", BIG_IMAGES + start + ['law="pbvs-euclidean"', "law_options={}"]))
    assert res.iterations[0] == ref.iterations[0]
    np.testing.assert_allclose(res.history["T_obj_rig"], ref.history["T_obj_rig"], atol=1e-9)


def test_converges_from_several_starts_with_two_and_three_lines():
    starts = [([10, -15, 20], [0.05, 0.02, 0.1]), ([-40, 5, 0], [-0.2, 0.1, 0.2]), ([0, 0, 45], [0.1, -0.2, -0.1])]
    for extra in ([], ["object.lines=[[[-0.06,0.06,0.0],[0.0,-0.07,0.03]],[[0.0,-0.07,0.03],[0.06,0.05,-0.02]]]"]):
        sc = scenario.load("fig3_11_plucker", BIG_IMAGES + GLOBAL + extra)
        T0 = np.concatenate([rig_displacement(sc, r, t) for r, t in starts])
        assert_converged_at_goal(engine.simulate(sc, T_rig_obj_initial=T0, record=False))


def test_decoupled_as_in_section_3_2(sc):
    law = _law(sc)
    v0, w0 = _lines(sc, sc.T_rig_obj_desired)
    # pure rotation of the rig about its own origin: V = 0
    Tr = se3.inverse(se3.make(so3.from_rotvec_deg([20.0, -10.0, 30.0]), np.zeros(3)))
    v, w = lines.transform(Tr[:3, :3], Tr[:3, 3], v0, w0)
    out, _ = law.step(_obs(v, w), {})
    assert np.abs(out.twist[0, :3]).max() < 1e-12 and np.abs(out.twist[0, 3:]).max() > 1e-3
    # pure translation: Ω = 0
    v, w = lines.transform(np.eye(3), np.array([0.1, -0.05, 0.2]), v0, w0)
    out, _ = law.step(_obs(v, w), {})
    assert np.abs(out.twist[0, 3:]).max() < 1e-12 and np.abs(out.twist[0, :3]).max() > 1e-3


def test_conditioning_does_not_depend_on_size_or_distance():
    """At a frontal goal (the issue's), σ_min/σ_max of HᵀH is the same for the object scaled by
    0.1 and pushed 5× farther, and far from singular, while the thesis law's H_V (unit rows
    v × ŵ) is ill-conditioned in both cases."""
    from stereovs.control.plucker_tasks import translation_matrix

    sc = scenario.load("fig3_11_plucker", GLOBAL + ["desired.rotation=[0.0,0.0,0.0]"])
    v0, w0 = _lines(sc, sc.T_rig_obj_desired)
    seg = sc.object.segments * 0.1
    p, q = seg[:, 0], seg[:, 1]
    v1, w1 = lines.from_points(p, q)
    R, t = se3.split(sc.T_rig_obj_desired)
    v1, w1 = lines.transform(R, 5 * t, v1, w1)
    ratios = []
    for v, w in ((v0, w0), (v1, w1)):
        *_, A, _ = global_tasks(v[None], w[None], v, w, np.ones((1, 3)))
        ev = np.linalg.eigvalsh(A[0])
        H, _ = translation_matrix(v[None], w[None], np.ones((1, 3), bool), "distance")
        s = np.linalg.svd(H[0], compute_uv=False)
        ratios.append((ev[0] / ev[-1], s[-1] / s[0]))
    np.testing.assert_allclose(ratios[0][0], ratios[1][0], rtol=1e-9)
    assert ratios[0][0] > 0.1
    assert ratios[0][1] < 0.03 and ratios[1][1] < 0.03


def test_singular_with_parallel_lines_and_masked_lines(sc):
    law = _law(sc)
    v = np.array([[1.0, 0.0, 0.0]] * 3)[None]
    w = np.array([[0.0, 0.1, 0.0], [0.0, 0.0, 0.2], [0.0, -0.3, 0.0]])[None]
    obs = Observation(v, w, np.ones((1, 3), bool), np.ones((1, 3)), np.zeros((1, 3, 3)), np.zeros((1, 3, 3)))
    out, _ = law.step(obs, {})
    assert out.singular[0] and np.all(out.twist == 0)
    v0, w0 = _lines(sc, sc.T_rig_obj_desired)
    valid = np.array([[True, False, False]])
    obs = Observation(v0[None], w0[None], valid, np.ones((1, 3)), np.zeros((1, 3, 3)), np.zeros((1, 3, 3)))
    out, _ = law.step(obs, {})
    assert out.singular[0]
    valid = np.array([[True, False, True]])
    vn = np.where(valid[..., None], v0[None], np.nan)
    obs = Observation(vn, vn, valid, np.ones((1, 3)), np.zeros((1, 3, 3)), np.zeros((1, 3, 3)))
    out, _ = law.step(obs, {})
    assert not out.singular[0] and np.all(np.isfinite(out.twist))


def test_noise_scenario_settles_at_the_goal():
    sc = scenario.load("fig3_12_plucker_noise", GLOBAL)
    res = engine.simulate(sc, record=False)
    assert res.reached_goal[0] and res.final_rotation_error_deg[0] < 0.35 and res.final_translation_error_m[0] < 0.01
