"""The classical stereo IBVS laws of §4.2 (ibvs-chaumette, ibvs-rho-theta, ibvs-stereo), against the ground truth."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.geometry import plucker as lines
from stereovs.control import registry
from stereovs.control.base import Gains, Observation, Target
from stereovs.control.ibvs_common import IBVSLaw
from stereovs.errors import ConfigError
from stereovs.features import stacking
from stereovs.geometry import se3, so3
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from tests.helpers import assert_converged_at_goal

LAWS = {"ibvs-chaumette": 0.45, "ibvs-rho-theta": 0.45, "ibvs-stereo": 0.25}
RIG = StereoRig.thesis()


def _sc(law, mode="current", extra=()):
    return scenario.load("fig4_5_ibvs_stereo", [f'law="{law}"', f"gain={LAWS[law]}", f'law_options.interaction="{mode}"', *extra])


def _starts(sc, rotvecs_deg, offsets):
    """Initial object poses: the desired one rotated about the object's origin (degrees) and shifted (m)."""
    R, t = se3.split(sc.T_rig_obj_desired)
    return np.stack([se3.make(so3.from_rotvec_deg(r) @ R, t + np.asarray(o)) for r, o in zip(rotvecs_deg, offsets)])


SMALL = ([[3, -2, 4], [-5, 1, 0], [0, 0, 8], [2, 6, -3]], [[0.02, -0.01, 0.03], [-0.02, 0.02, -0.04], [0.0, 0.0, 0.0], [0.01, 0.01, 0.05]])


@pytest.mark.parametrize("law", sorted(LAWS))
def test_converges_to_the_ground_truth_goal_from_small_displacements(law):
    sc = _sc(law)
    res = engine.simulate(sc, T_rig_obj_initial=_starts(sc, *SMALL), record=False)
    assert len(res.status) == 4
    assert_converged_at_goal(res)


@pytest.mark.parametrize("law,mode", [("ibvs-chaumette", "desired"), ("ibvs-rho-theta", "mean"), ("ibvs-stereo", "desired"), ("ibvs-stereo", "mean")])
def test_desired_and_mean_matrices_converge_near_the_goal(law, mode):
    sc = _sc(law, mode)
    res = engine.simulate(sc, T_rig_obj_initial=_starts(sc, *SMALL), record=False)
    assert res.reached_goal.all() and set(res.status) == {"converged"}
    assert np.all(res.final_rotation_error_deg < 1e-6) and np.all(res.final_translation_error_m < 1e-6)


@pytest.mark.parametrize("law", sorted(LAWS))
def test_task_decreases_like_one_minus_lambda_near_the_goal(law):
    """Gauss–Newton with the current matrix: e_{k+1} ≈ (1 − λ) e_k once the error is small."""
    sc = _sc(law)
    res = engine.simulate(sc, T_rig_obj_initial=_starts(sc, [[2, -1, 2]], [[0.01, 0.0, 0.02]]))
    e = res.history["task_norm"][:25, 0]
    np.testing.assert_allclose(e[6:] / e[5:-1], 1.0 - LAWS[law], atol=0.01)


def _law(name, v, w, mode="current", rig=RIG):
    ll, lr = rig.project_lines(v, w)
    return registry.get(name)(Target(v, w, ll, lr), rig, Gains(LAWS[name], LAWS[name]), {"interaction": mode})


def _obs(v, w, rig=RIG, valid=None):
    ll, lr = rig.project_lines(v, w, on_degenerate="nan")
    rec = rig.reconstruct(ll, lr)
    ok = rec.valid if valid is None else valid
    return Observation(
        v=np.where(ok[..., None], rec.v, np.nan), w=np.where(ok[..., None], rec.w, np.nan),
        valid=ok, conditioning=rec.conditioning, l_left=ll, l_right=lr,
    )


SEG = np.array([
    [[-0.06, 0.06, 1.00], [0.00, -0.07, 1.03]],
    [[0.00, -0.07, 1.03], [0.06, 0.05, 0.98]],
    [[0.06, 0.05, 0.98], [0.00, 0.02, 1.10]],
])


def _moved_lines(v, w, twist):
    Ti = se3.inverse(se3.exp(twist))
    return lines.transform(Ti[..., None, :3, :3], Ti[..., None, :3, 3], v, w)


@settings(max_examples=15)
@given(st.sampled_from(sorted(LAWS)), st.sampled_from(["current", "desired"]),
       st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12))
def test_the_laws_stacked_matrix_predicts_its_task_rate(name, mode, x):
    """With the matrix at the current state, the law's own task moves as ė = L̂ τ (rig screw): checks
    the stacking order, the twist transformation and the sign, end to end through the measurement."""
    v0, w0 = lines.from_points(SEG[:, 0], SEG[:, 1])
    law = _law(name, v0, w0)
    v, w = _moved_lines(v0, w0, 0.05 * np.asarray(x[:6]))  # current pose
    obs = _obs(v[None], w[None])
    s = law.current_features(obs)
    L = stacking.stack(law.current_interaction(obs, s))[0]
    tw = np.asarray(x[6:])
    h = 1e-6
    e = []
    for sg in (1, -1):
        vm, wm = _moved_lines(v, w, sg * h * tw)
        e.append(law.step(_obs(vm[None], wm[None]), {})[0].task[0])
    np.testing.assert_allclose((e[0] - e[1]) / (2 * h), L @ tw, atol=1e-6)
    if mode == "desired":
        Ld = stacking.stack(np.broadcast_to(_law(name, v0, w0, "desired").L_star, s.shape + (6,)))[0]
        obs0 = _obs(v0[None], w0[None])
        np.testing.assert_allclose(Ld, stacking.stack(law.current_interaction(obs0, law.current_features(obs0)))[0], atol=1e-12)


@pytest.mark.parametrize("name", sorted(LAWS))
def test_command_at_the_goal_is_zero_and_a_step_reduces_the_error(name):
    v, w = lines.from_points(SEG[:, 0], SEG[:, 1])
    law = _law(name, v, w)
    out, _ = law.step(_obs(v[None], w[None]), {})
    assert not out.singular[0] and np.abs(out.twist).max() < 1e-12 and out.task_norm[0] < 1e-12
    vc, wc = _moved_lines(v, w, np.array([0.01, -0.02, 0.01, 0.02, 0.01, -0.03]))
    out, _ = law.step(_obs(vc[None], wc[None]), {})
    vn, wn = _moved_lines(vc, wc, out.twist[0])
    out2, _ = law.step(_obs(vn[None], wn[None]), {})
    assert out2.task_norm[0] < 0.8 * out.task_norm[0]


@pytest.mark.parametrize("name", sorted(LAWS))
def test_parallel_lines_are_singular(name):
    seg = SEG[:2].copy()
    seg[1] = seg[0] + np.array([0.08, 0.03, 0.05])  # a parallel copy: translation along them is not seen
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    law = _law(name, v, w)
    vc, wc = _moved_lines(v, w, np.array([0.01, 0.0, 0.02, 0.0, 0.01, 0.0]))
    out, _ = law.step(_obs(vc[None], wc[None]), {})
    assert out.singular[0] and np.all(out.twist == 0) and np.all(np.isfinite(out.twist))
    # two non-parallel lines are enough for the stereo laws (rank 6)
    v2, w2 = lines.from_points(SEG[:2, 0], SEG[:2, 1])
    vm, wm = _moved_lines(v2, w2, np.array([0.01, 0.0, 0.02, 0.0, 0.01, 0.0]))
    out, _ = _law(name, v2, w2).step(_obs(vm[None], wm[None]), {})
    assert not out.singular[0]


@pytest.mark.parametrize("name", sorted(LAWS))
def test_a_line_through_a_camera_centre_is_singular(name):
    c = RIG.left.center
    d = np.array([0.02, 0.05, 1.0])
    bad = np.array([c + 0.9 * d, c + 1.1 * d])  # on a ray of the left camera
    seg = np.stack([SEG[0], bad])
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    vt, wt = lines.from_points(SEG[:2, 0], SEG[:2, 1])
    law = _law(name, vt, wt)
    # the measurement says valid (e.g. a model that does not check), but the left image line is a point
    ll, lr = RIG.project_lines(v, w, on_degenerate="nan")
    assert np.isnan(ll[1]).all()
    obs = Observation(v=v[None], w=w[None], valid=np.ones((1, 2), bool), conditioning=np.ones((1, 2)), l_left=ll[None], l_right=lr[None])
    out, _ = law.step(obs, {})
    assert out.singular[0] and np.all(out.twist == 0)
    # flagged invalid (what the measurement does), one line is left: rank ≤ 4, singular
    out, _ = law.step(_obs(v[None], w[None]), {})
    assert out.singular[0] and np.all(np.isfinite(out.twist))


@pytest.mark.parametrize("name", sorted(LAWS))
def test_invalid_lines_are_masked_out(name):
    """One of four lines invalid: the command equals that of the law built on the three others."""
    extra = np.array([[-0.05, -0.05, 1.05], [0.03, 0.07, 0.95]])
    seg4 = np.concatenate([SEG, extra[None]])
    v, w = lines.from_points(seg4[:, 0], seg4[:, 1])
    vc, wc = _moved_lines(v, w, np.array([0.01, -0.02, 0.01, 0.02, 0.01, -0.03]))
    valid = np.array([[True, True, False, True]])
    out4, _ = _law(name, v, w).step(_obs(vc[None], wc[None], valid=valid), {})
    keep = [0, 1, 3]
    out3, _ = _law(name, v[keep], w[keep]).step(_obs(vc[None, keep], wc[None, keep]), {})
    assert not out4.singular[0]
    np.testing.assert_allclose(out4.twist, out3.twist, atol=1e-12)


def test_batches_do_not_mix_runs():
    v, w = lines.from_points(SEG[:, 0], SEG[:, 1])
    rng = np.random.default_rng(0)
    tws = 0.03 * rng.normal(size=(5, 6))
    vb, wb = _moved_lines(v[None], w[None], tws)
    for name in LAWS:
        law = _law(name, v, w)
        outb, _ = law.step(_obs(vb, wb), {})
        for i in range(5):
            out1, _ = law.step(_obs(vb[i : i + 1], wb[i : i + 1]), {})
            np.testing.assert_allclose(outb.twist[i], out1.twist[0], atol=1e-14)


def test_option_and_registry():
    for name in LAWS:
        cls = registry.get(name)
        assert issubclass(cls, IBVSLaw) and cls.options["interaction"].default == "current"
        with pytest.raises(ConfigError, match="interaction"):
            cls.validate_options({"interaction": "initial"})


# --- the thesis scenarios ---------------------------------------------------------------------
def test_fig4_2_stops_in_a_local_minimum():
    res = engine.simulate(scenario.load("fig4_2_ibvs_chaumette_local_minimum"))
    assert res.status[0] == "local_minimum" and not res.reached_goal[0]
    e = res.history["task_norm"][:, 0]
    assert e[0] == pytest.approx(0.9, abs=0.02)
    assert e[-1] > 0.2 * e[0]  # the task is far from zero ...
    tw = res.history["twist"][:-1, 0]
    assert np.linalg.norm(tw[-1]) < 1e-3 * np.linalg.norm(tw[0])  # ... while the velocities vanished
    assert res.final_rotation_error_deg[0] > 45


def test_fig4_3_converges():
    res = engine.simulate(scenario.load("fig4_3_ibvs_chaumette"), record=True)
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert res.history["task_norm"][0, 0] == pytest.approx(0.45, abs=0.02)
    assert res.final_rotation_error_deg[0] < 1e-6 and res.final_translation_error_m[0] < 1e-6


def test_fig4_4_stereo_matrix_local_minimum():
    res = engine.simulate(scenario.load("fig4_4_ibvs_stereo_local_minimum"))
    assert res.status[0] == "local_minimum" and not res.reached_goal[0]
    e = res.history["task_norm"][:, 0]
    assert e[-1] > 0.05 * e[0]
    tw = res.history["twist"][:-1, 0]
    assert np.linalg.norm(tw[-1]) < 1e-3 * np.abs(tw).max()


def test_fig4_5_and_4_6_converge_with_and_without_noise():
    r5 = engine.simulate(scenario.load("fig4_5_ibvs_stereo"), record=False)
    assert r5.status[0] == "converged" and r5.reached_goal[0]
    assert r5.final_rotation_error_deg[0] < 1e-6 and r5.final_translation_error_m[0] < 1e-6
    sc6 = scenario.load("fig4_6_ibvs_stereo_noise")
    B = 6
    r6 = engine.simulate(sc6, T_rig_obj_initial=np.repeat(sc6.T_rig_obj_initial[None], B, 0), run_ids=np.arange(B), record=False)
    assert set(r6.status) == {"converged"} and r6.reached_goal.all()
    assert np.all(r6.final_rotation_error_deg < 1.0) and np.all(r6.final_translation_error_m < 0.02)
    assert np.median(r6.final_rotation_error_deg) > 0.02  # the noise floor is visible, not zero


@pytest.mark.parametrize("law", ["ibvs-chaumette", "ibvs-stereo"])
def test_no_static_error_with_calibration_errors_and_taught_features(law):
    """IBVS on taught image features: e = 0 only at the true goal, whatever the rig model (§4, Fig. 4.1)."""
    sc = _sc(law, extra=[
        'desired_features="taught"', "calibration_error.rotation_deg=[0.6, -0.8, 0.5]",
        "calibration_error.translation_mm=[2.0, -1.5, 1.0]", "calibration_error.focal_px=[0.2, -0.2]",
        "calibration_error.principal_point_px=[[2.0, -1.0], [-1.5, 2.0]]",
    ])
    res = engine.simulate(sc, T_rig_obj_initial=_starts(sc, SMALL[0][:2], SMALL[1][:2]), record=False)
    assert res.reached_goal.all()
    assert np.all(res.final_rotation_error_deg < 1e-5) and np.all(res.final_translation_error_m < 1e-6)
