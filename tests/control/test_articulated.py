"""The articulated-object law (thesis §3.6): joint measurement, Rodrigues correction, closed loops."""

import tomllib
from dataclasses import replace

import numpy as np
import pytest

from stereovs.control import registry
from stereovs.control.articulated_tasks import joint_measurement, rotate_lines_about_axis
from stereovs.control.base import Gains, Target
from stereovs.errors import ConfigError
from stereovs.geometry import kinematics, plucker, pose, se3, so3
from stereovs.sim import engine, scenario
from stereovs.sim.measure import measure
from stereovs.sim.target import build_target

ONE = "fig3_25_articulated"
TWO = "fig3_28_articulated_two_joints"
NOISE = "fig3_25_articulated_noise"

# (object translation in the rig frame (m), rotation vector (deg), joint angles (deg))
STARTS_ONE = [
    ((0.08, -0.02, 1.5), (8, -4, -15), [45]),
    ((-0.05, 0.03, 1.2), (30, -5, -40), [5]),
    ((0.03, -0.01, 1.5), (5, -25, -20), [30]),
]
STARTS_TWO = [
    ((0.06, -0.02, 1.8), (8, -4, -40), [50, 20]),
    ((-0.04, 0.02, 1.5), (30, -20, -50), [10, 70]),
    ((0.05, 0.03, 1.75), (10, -5, -30), [35, 35]),
]
# The Plücker translation law with the virtual third line of two lines meeting at the joint is
# poorly conditioned (see docs/laws/articulated.md): starts closer to the goal.
STARTS_ONE_PLUCKER = [
    ((0.05, 0.0, 1.35), (24, -12, -25), [25]),
    ((0.01, 0.03, 1.28), (16, -18, -36), [8]),
    ((0.04, 0.01, 1.38), (20, -10, -30), [35]),
]


def _pose(t, r):
    return se3.make(so3.from_rotvec_deg(r), t)


def _starts(starts):
    return np.stack([_pose(t, r) for t, r, _ in starts]), np.radians([q for *_, q in starts])


def _law(sc, **opts):
    o = dict(sc.law_options)
    o.update(opts)
    return registry.get("articulated")(build_target(sc), sc.model_rig, sc.gains, o)


def _observe(sc, T_rig_obj, q, target=None):
    """Noise-free observation of the object at joint angles q (B, k) from rig poses T_rig_obj (B, 4, 4)."""
    target = build_target(sc) if target is None else target
    T = se3.inverse(np.asarray(T_rig_obj))
    seg = sc.object.segments_at(np.asarray(q))
    obs, _ = measure(T, seg, sc.rig, sc.model_rig, target, sc.noise, np.zeros(len(T), np.uint64), 0, False, sc.stop)
    return obs


def _rig_lines(sc, T_rig_obj, q):
    """True lines (B, n, 3) in the rig frame."""
    v, w = sc.object.lines_at(np.asarray(q))
    R, t = T_rig_obj[:, None, :3, :3], T_rig_obj[:, None, :3, 3]
    return plucker.transform(R, t, v, w)


def _at_goal(r):
    assert list(r.status) == ["converged"] * len(r.status), r.status
    assert r.reached_goal.all()
    assert r.final_rotation_error_deg.max() < 1e-6
    assert r.final_translation_error_m.max() < 1e-6
    assert np.all(r.final_joint_errors_deg < 1e-4)


def _flipped_axes(name):
    """The same geometry with every motor axis reversed and the joint angles negated: s_i = −1."""
    import importlib.resources

    data = tomllib.loads((importlib.resources.files("stereovs") / "scenarios" / f"{name}.toml").read_text())
    for j in data["articulated"]["joints"]:
        j["axis"] = [-a for a in j["axis"]]
    for key in ("initial_deg", "desired_deg"):
        data["articulated"][key] = [-a for a in data["articulated"][key]]
    return scenario.from_dict(data, name=name + "_flipped")


# --- registration ---------------------------------------------------------------------------
def test_registered():
    law = registry.get("articulated")
    assert law.articulated and law.min_lines == 2
    assert set(law.options) >= {"pose_law", "pose_lines", "rodrigues_center"}
    assert law.options["pose_law"].default == "euclidean"


# --- joint measurement ----------------------------------------------------------------------
@pytest.mark.parametrize("name", [ONE, TWO])
@pytest.mark.parametrize("flip", [False, True])
def test_joint_angle_jacobian_is_identity(name, flip):
    """dψ_i/dq_j = δ_ij (finite differences), whatever the motor axis direction."""
    sc = _flipped_axes(name) if flip else scenario.load(name)
    law = _law(sc)
    k = sc.object.n_joints
    rng = np.random.default_rng(1)
    T = sc.T_rig_obj_desired[None]
    h = 1e-6
    for _ in range(3):
        q = sc.joints_desired + rng.uniform(-0.2, 0.2, k)  # stays on the goal's side of ψ = 0
        J = np.zeros((k, k))
        for j in range(k):
            dq = np.zeros(k)
            dq[j] = h
            psi_p = law.joints(_observe(sc, T, (q + dq)[None]))[0][0]
            psi_m = law.joints(_observe(sc, T, (q - dq)[None]))[0][0]
            J[:, j] = (psi_p - psi_m) / (2 * h)
        np.testing.assert_allclose(J, np.eye(k), atol=1e-6)
        # and ψ − ψ* is exactly the motor error q − q*
        psi, _, _, sing = law.joints(_observe(sc, T, q[None]))
        assert not sing[0]
        np.testing.assert_allclose(psi[0] - law.target.joint_angles, q - sc.joints_desired, atol=1e-9)


def test_printed_arccos_turns_the_wrong_way_for_a_reversed_motor():
    """The thesis's ψ = arccos(v1ᵀv2) has dψ/dq = −1 when the motor axis is −v1×v2: its joint
    law would diverge. The signed angle keeps dψ/dq = +1 (checked above)."""
    sc = _flipped_axes(ONE)
    assert build_target(sc).joint_axis_sign[0] == -1.0
    T = sc.T_rig_obj_desired[None]
    h = 1e-6

    def arccos_psi(q):
        v, _ = _rig_lines(sc, T, np.array([[q]]))
        return np.arccos(np.clip(v[0, 0] @ v[0, 1], -1, 1))

    q = sc.joints_desired[0]
    assert (arccos_psi(q + h) - arccos_psi(q - h)) / (2 * h) == pytest.approx(-1.0, abs=1e-6)


@pytest.mark.parametrize("name", [ONE, TWO])
def test_joint_measurement_is_independent_of_the_rig(name):
    """ψ, and the measured axis and point (as lines of the object), do not depend on the rig pose."""
    sc = scenario.load(name)
    law = _law(sc)
    rng = np.random.default_rng(2)
    q = sc.joints_desired + 0.2
    base = sc.T_rig_obj_desired
    Ts = np.stack([base @ se3.exp(np.r_[rng.normal(0, 0.005, 3), rng.normal(0, 0.05, 3)]) for _ in range(4)])
    psi, Z, P, sing = law.joints(_observe(sc, Ts, np.repeat(q[None], 4, 0)))
    assert not sing.any()
    np.testing.assert_allclose(psi, np.repeat(psi[:1], 4, 0), atol=1e-10)
    # the measured axis is the model's joint axis, through the model's joint point
    axes = sc.object.joint_axes_at(q[None])[0]  # object frame
    T_obj_link = sc.object.link_transforms(q[None])[0]
    for b in range(4):
        R, t = Ts[b, :3, :3], Ts[b, :3, 3]
        for i, joint in enumerate(sc.object.joints):
            np.testing.assert_allclose(Z[b, i], R @ axes[i], atol=1e-10)
            p_obj = T_obj_link[i, :3, :3] @ joint.point + T_obj_link[i, :3, 3]
            np.testing.assert_allclose(P[b, i], R @ p_obj + t, atol=1e-9)


def test_joint_measurement_singular_for_parallel_lines():
    v = np.array([[0.0, 1.0, 0.0], [0.6, 0.8, 0.0]])
    w = np.cross(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]), v)
    va = np.stack([v[0], v[0], v[0]])
    vb = np.stack([v[1], v[0], -v[0]])  # a joint, then parallel and anti-parallel lines
    wa = np.stack([w[0]] * 3)
    wb = np.stack([w[1], np.cross([0.1, 0, 1.0], v[0]), np.cross([0.1, 0, 1.0], -v[0])])
    psi, Z, P, sing = joint_measurement(va, wa, vb, wb, np.ones(3))
    assert sing.tolist() == [False, True, True]
    assert np.all(np.isfinite(psi)) and np.all(np.isfinite(Z)) and np.all(np.isfinite(P))
    assert psi[0] == pytest.approx(np.arctan2(0.6, 0.8))
    np.testing.assert_allclose(Z[0], [0, 0, -1.0])


# --- Rodrigues correction -------------------------------------------------------------------
def test_rotate_lines_about_axis_matches_point_rotation():
    rng = np.random.default_rng(3)
    B, m = 5, 2
    p, q = rng.normal(size=(B, m, 3)), rng.normal(size=(B, m, 3))
    v, w = plucker.from_points(p, q)
    Z = rng.normal(size=(B, 3))
    Z /= np.linalg.norm(Z, axis=-1, keepdims=True)
    P = rng.normal(size=(B, 3))
    ang = rng.uniform(-2, 2, B)
    R = so3.exp(ang[:, None] * Z)
    move = lambda X: np.einsum("bij,bnj->bni", R, X - P[:, None]) + P[:, None]
    v_ref, w_ref = plucker.from_points(move(p), move(q))
    v2, w2 = rotate_lines_about_axis(v, w, Z, P, ang)
    np.testing.assert_allclose(v2, v_ref, atol=1e-12)
    np.testing.assert_allclose(w2, w_ref, atol=1e-12)


@pytest.mark.parametrize("name,opts", [(ONE, {}), (TWO, {}), (TWO, {"pose_lines": "all"})])
def test_corrected_lines_are_the_desired_configuration(name, opts):
    """With the rotation about the measured axis line, the virtual lines are exactly the lines
    at the desired joint angles seen from the current rig; the pose from them is the true one."""
    sc = scenario.load(name)
    law = _law(sc, **opts)
    T0, q0 = _starts(STARTS_ONE if name == ONE else STARTS_TWO)
    obs = _observe(sc, T0, q0)
    v, w, valid = law.corrected_lines(obs, *law.joints(obs)[:3])
    assert valid.all()
    v_true, w_true = _rig_lines(sc, T0, np.repeat(sc.joints_desired[None], len(T0), 0))
    np.testing.assert_allclose(v, v_true[:, law._idx], atol=1e-9)
    np.testing.assert_allclose(w, w_true[:, law._idx], atol=1e-9)
    est = pose.estimate(law._v_des, law._w_des, v, w, sign_rule=False)
    T_des_cur = sc.T_rig_obj_desired @ se3.inverse(T0)
    np.testing.assert_allclose(est.R, T_des_cur[:, :3, :3], atol=1e-9)
    np.testing.assert_allclose(est.t, T_des_cur[:, :3, 3], atol=1e-9)


def test_printed_rodrigues_about_the_origin_is_wrong_off_the_origin():
    """§3.6.1 rotates w about Z through the rig origin: the virtual moment is off by (P − RP) × Rv,
    and the pose estimated from it is wrong by centimetres (directions, hence R, stay right)."""
    sc = scenario.load(ONE)
    good, printed = _law(sc), _law(sc, rodrigues_center="origin")
    T0, q0 = _starts(STARTS_ONE)
    obs = _observe(sc, T0, q0)
    psi, Z, P, _ = good.joints(obs)
    vg, wg, _ = good.corrected_lines(obs, psi, Z, P)
    vo, wo, _ = printed.corrected_lines(obs, psi, Z, P)
    np.testing.assert_allclose(vo, vg, atol=1e-12)
    R = so3.exp((good._psi_des[None] - psi)[:, 0, None] * Z[:, 0])
    off = P[:, 0] - np.einsum("bij,bj->bi", R, P[:, 0])
    np.testing.assert_allclose(wg[:, 1] - wo[:, 1], np.cross(off, vg[:, 1]), atol=1e-12)
    est = pose.estimate(good._v_des, good._w_des, vo, wo, sign_rule=False)
    T_des_cur = sc.T_rig_obj_desired @ se3.inverse(T0)
    assert np.all(np.linalg.norm(est.t - T_des_cur[:, :3, 3], axis=-1) > 0.02)


@pytest.mark.parametrize("name,opts", [(ONE, {}), (TWO, {"pose_lines": "all"})])
def test_corrected_lines_kinematics_finite_differences(name, opts):
    """The virtual lines do not move with the joints (d/dq = 0) and move like static lines with
    the rig: (v̇, ẇ) = [[0, [v]×], [[v]×, [w]×]] (V, Ω) (our convention, FD)."""
    sc = scenario.load(name)
    law = _law(sc, **opts)
    T0, q0 = _starts(STARTS_ONE if name == ONE else STARTS_TWO)
    T0, q0 = T0[:1], q0[:1]
    k = sc.object.n_joints

    def corrected(T, q):
        obs = _observe(sc, T, q)
        v, w, _ = law.corrected_lines(obs, *law.joints(obs)[:3])
        return v[0], w[0]

    v0, w0 = corrected(T0, q0)
    h = 1e-6
    for j in range(k):
        dq = np.zeros((1, k))
        dq[0, j] = h
        vp, wp = corrected(T0, q0 + dq)
        vm, wm = corrected(T0, q0 - dq)
        np.testing.assert_allclose((vp - vm) / (2 * h), 0.0, atol=1e-6)
        np.testing.assert_allclose((wp - wm) / (2 * h), 0.0, atol=1e-6)
    rng = np.random.default_rng(4)
    for _ in range(3):
        tw = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3)]
        # the rig moves by exp(τh) in its own frame: T_rig_obj ← exp(τh)⁻¹ T_rig_obj
        vp, wp = corrected(se3.inverse(se3.exp(h * tw))[None] @ T0, q0)
        vm, wm = corrected(se3.inverse(se3.exp(-h * tw))[None] @ T0, q0)
        vd, wd = kinematics.line_rates(v0, w0, tw)
        np.testing.assert_allclose((vp - vm) / (2 * h), vd, atol=1e-6)
        np.testing.assert_allclose((wp - wm) / (2 * h), wd, atol=1e-6)


# --- closed loops ---------------------------------------------------------------------------
def test_one_joint_converges_from_three_starts():
    sc = scenario.load(ONE)
    r = engine.simulate(sc, *_starts(STARTS_ONE))
    _at_goal(r)
    assert r.iterations.max() < 150


@pytest.mark.parametrize("pose_lines", ["first_two", "all"])
def test_two_joints_converge_from_three_starts(pose_lines):
    sc = scenario.load(TWO, [f'law_options.pose_lines="{pose_lines}"'])
    r = engine.simulate(sc, *_starts(STARTS_TWO))
    _at_goal(r)
    assert r.iterations.max() < 150


@pytest.mark.parametrize("form", ["squared", "distance"])
def test_plucker_pose_law_one_joint(form):
    sc = scenario.load(ONE, ['law_options.pose_law="plucker"', f'law_options.translation_form="{form}"'])
    r = engine.simulate(sc, *_starts(STARTS_ONE_PLUCKER))
    _at_goal(r)


def test_plucker_pose_law_two_joints_all_lines():
    sc = scenario.load(TWO, ['law_options.pose_law="plucker"', 'law_options.pose_lines="all"'])
    r = engine.simulate(sc, *_starts(STARTS_TWO))
    _at_goal(r)


@pytest.mark.parametrize("name", [ONE, TWO])
def test_joint_error_decreases_exponentially(name):
    """e_ψ(k+1) = (1 − λ_ψ dt) e_ψ(k), with the joint gain (here different from the pose gains)."""
    sc = scenario.load(name, ["gain_joint=0.25"])
    assert sc.gains.joint == 0.25 and sc.gains.rotation == 0.15
    r = engine.simulate(sc, *_starts(STARTS_ONE if name == ONE else STARTS_TWO))
    e = r.history["joints"][:60] - sc.joints_desired[None, None]  # (iterations, B, k)
    ratio = e[1:] / e[:-1]
    np.testing.assert_allclose(ratio, 0.75, atol=1e-9)
    jr = r.history["joint_rates"][:60]
    np.testing.assert_allclose(jr, -0.25 * e, atol=1e-12)


@pytest.mark.parametrize("name", [ONE, TWO])
def test_joint_task_is_independent_of_the_rig_motion(name):
    """Rig at its goal, joints off: the joints converge and the rig does not move at all."""
    sc = scenario.load(name)
    k = sc.object.n_joints
    q0 = sc.joints_desired + np.radians([[20.0, -15.0][:k], [-8.0, 12.0][:k]])
    r = engine.simulate(sc, np.repeat(sc.T_rig_obj_desired[None], 2, 0), q0)
    _at_goal(r)
    assert np.abs(r.history["twist"]).max() < 1e-12
    assert r.history["translation_error_m"].max() < 1e-12
    # and the converse: joints at their goal, rig off: the joints are not commanded
    r = engine.simulate(sc, *_starts(STARTS_ONE[:1] if name == ONE else STARTS_TWO[:1])[:1], sc.joints_desired[None])
    _at_goal(r)
    assert np.abs(r.history["joint_rates"]).max() < 1e-12


@pytest.mark.parametrize("name", [ONE, TWO])
def test_rig_moves_as_for_the_rigid_object(name):
    """§3.6.2: "the system has the same behaviour in the case of articulated object and the case
    of rigid object": the rig's velocities equal those of pbvs-euclidean servoing the rigid
    object frozen at the desired joint angles (L1, L2), from the same start."""
    import importlib.resources

    sc = scenario.load(name)
    data = tomllib.loads((importlib.resources.files("stereovs") / "scenarios" / f"{name}.toml").read_text())
    seg = sc.object.segments_at(sc.joints_desired[None])[0][:2]
    data["object"]["lines"] = seg.tolist()
    del data["articulated"]
    data["law"] = "pbvs-euclidean"
    rigid = engine.simulate(scenario.from_dict(data))
    art = engine.simulate(sc)
    _at_goal(rigid)
    _at_goal(art)
    n = int(rigid.iterations[0])  # the articulated task also holds e_ψ: it stops a few iterations later
    assert n <= art.iterations[0] <= n + 10
    np.testing.assert_allclose(art.history["twist"][:n], rigid.history["twist"][:n], atol=1e-12)


def test_printed_rodrigues_drags_the_rig():
    """With the §3.6.1 formula (rotation about the rig origin) the same joint-only start moves
    the rig away and back; the loop still ends at the goal because the correction vanishes with φ."""
    sc = scenario.load(ONE, ['law_options.rodrigues_center="origin"'])
    q0 = sc.joints_desired + np.radians([[1.0]])
    r = engine.simulate(sc, sc.T_rig_obj_desired[None], q0)
    _at_goal(r)
    assert r.history["translation_error_m"].max() > 5e-3


def test_reversed_motor_axes_converge():
    for name, starts in ((ONE, STARTS_ONE[:1]), (TWO, STARTS_TWO[:1])):
        sc = _flipped_axes(name)
        assert np.all(build_target(sc).joint_axis_sign == -1.0)
        T0, q0 = _starts(starts)
        _at_goal(engine.simulate(sc, T0, -q0))


# --- degenerate input -----------------------------------------------------------------------
def test_singular_when_the_lines_of_a_joint_are_parallel():
    """A straight bar (ψ = 0): the joint axis is undefined; the law says so and commands nothing."""
    sc = scenario.load(ONE)
    law = _law(sc)
    T = np.repeat(sc.T_rig_obj_desired[None], 2, 0)
    obs = _observe(sc, T, np.array([[0.0], [np.radians(30.0)]]))
    out, _ = law.step(obs, {})
    assert out.singular.tolist() == [True, False]
    assert np.all(out.twist[0] == 0) and np.all(out.joint_rates[0] == 0)
    assert np.all(np.isfinite(out.twist)) and np.all(np.isfinite(out.joint_rates))
    assert out.task_norm[0] == np.inf and np.isfinite(out.task_norm[1])
    r = engine.simulate(sc, sc.T_rig_obj_initial[None], np.zeros((1, 1)))
    assert r.status[0] == "singular" and r.iterations[0] == 0


@pytest.mark.parametrize("pose_law", ["euclidean", "plucker"])
def test_invalid_line_does_not_poison_the_batch(pose_law):
    sc = scenario.load(TWO)
    law = _law(sc, pose_law=pose_law, pose_lines="all")
    T0, q0 = _starts(STARTS_TWO)
    obs = _observe(sc, T0, q0)
    ref = [law.step(_observe(sc, T0[b : b + 1], q0[b : b + 1]), {})[0] for b in range(3)]
    valid = obs.valid.copy()
    valid[1, 2] = False
    v, w = obs.v.copy(), obs.w.copy()
    v[1, 2] = w[1, 2] = np.nan
    out, _ = law.step(replace(obs, v=v, w=w, valid=valid), {})
    assert out.singular.tolist() == [False, True, False]
    assert np.all(np.isfinite(out.twist)) and np.all(np.isfinite(out.joint_rates))
    for b in (0, 2):
        np.testing.assert_allclose(out.twist[b], ref[b].twist[0], atol=1e-12)
        np.testing.assert_allclose(out.joint_rates[b], ref[b].joint_rates[0], atol=1e-12)


def test_a_line_not_used_by_the_pose_may_be_invalid_for_the_pose_only():
    """With pose_lines = "first_two", L3 only serves joint 1: losing it makes the run singular
    (joint 1 is unmeasurable) but does not change the pose command of the other runs."""
    sc = scenario.load(TWO)
    law = _law(sc)
    T0, q0 = _starts(STARTS_TWO)
    obs = _observe(sc, T0, q0)
    full, _ = law.step(obs, {})
    valid = obs.valid.copy()
    valid[0, 2] = False
    out, _ = law.step(replace(obs, valid=valid), {})
    assert out.singular.tolist() == [True, False, False]
    np.testing.assert_allclose(out.twist[1:], full.twist[1:], atol=0)


def test_configuration_errors():
    sc = scenario.load(ONE)
    tg = build_target(sc)
    cls = registry.get("articulated")
    with pytest.raises(ConfigError, match="min_joint_sine"):
        cls(tg, sc.model_rig, Gains(), {"min_joint_sine": 1.5})
    with pytest.raises(ConfigError, match="link 1 has no line"):
        cls(replace(tg, link_of_line=np.array([0, 0])), sc.model_rig, Gains(), {})
    v = tg.v.copy()
    w = tg.w.copy()
    v[1], w[1] = v[0], w[0]
    with pytest.raises(ConfigError, match="parallel at the goal"):
        cls(Target(v, w, tg.l_left, tg.l_right, tg.joint_angles, tg.joint_axis_sign, tg.link_of_line), sc.model_rig, Gains(), {})
    with pytest.raises(ConfigError, match="pose_law"):
        cls(tg, sc.model_rig, Gains(), {"pose_law": "affine"})


# --- the built-in scenarios -----------------------------------------------------------------
@pytest.mark.parametrize("name", [ONE, TWO, NOISE])
def test_scenarios_load_with_meta(name):
    sc = scenario.load(name)
    assert sc.law == "articulated"
    assert {"title", "figure", "thesis_outcome", "description"} <= set(sc.meta)
    assert sc.meta["figure"] == ("3.28" if name == TWO else "3.25")
    assert sc.object.n_joints == (2 if name == TWO else 1)


@pytest.mark.parametrize("name", [ONE, TWO])
def test_noise_free_scenarios_reach_their_goal(name):
    sc = scenario.load(name)
    r = engine.simulate(sc)
    _at_goal(r)
    # the joint angles converge toward their final values, as in Fig. 3.25 f / 3.28 f, h
    q = r.history["joints"][:, 0]
    assert np.all(np.diff(np.abs(q - sc.joints_desired), axis=0) <= 0)


def test_noise_scenario_bounded():
    sc = scenario.load(NOISE)
    r = engine.simulate(sc)
    assert r.status[0] == "converged"
    assert r.final_rotation_error_deg[0] < 2.0
    assert r.final_translation_error_m[0] < 0.04
    assert r.final_joint_errors_deg[0, 0] < 0.3


def test_noise_floor_over_many_runs():
    """±1 px noise, 6 runs kept going for 200 iterations: no run lost, the errors stay at the
    noise floor of a two-line pose (about 0.8° and 1.8 cm RMS) and 0.07° on the joint."""
    sc = scenario.load(NOISE, ["iterations=200", "stop.settle_window=1000"])
    B = 6
    r = engine.simulate(sc, np.repeat(sc.T_rig_obj_initial[None], B, 0))
    assert set(r.status) == {"max_iterations"}
    tail = slice(80, None)
    rot = r.history["rotation_error_deg"][tail]
    tr = r.history["translation_error_m"][tail]
    qe = np.degrees(np.abs(r.history["joints"][tail] - sc.joints_desired))
    assert np.sqrt(np.mean(rot**2)) < 1.6 and rot.max() < 6.0
    assert np.sqrt(np.mean(tr**2)) < 0.035 and tr.max() < 0.12
    assert np.sqrt(np.mean(qe**2)) < 0.15 and qe.max() < 0.5
    # the noise is really there (noise-free, the joint error is 0 to 1e-8 deg)
    assert np.sqrt(np.mean(qe**2)) > 0.005
