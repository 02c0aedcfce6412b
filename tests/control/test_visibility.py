"""The visibility layer (control.visibility): its rows by finite differences, the end points
from the reconstructed lines, the QP against scipy, batch independence, closed loops through
the engine, the infeasible outcome and the [visibility] table."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import minimize

from stereovs.control import visibility as vl
from stereovs.control.base import Observation
from stereovs.errors import ConfigError
from stereovs.geometry import plucker as lines
from stereovs.geometry import se3, so3
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from stereovs.sim.measure import Visibility

RIG = StereoRig.thesis()


def _moved_points(X, tau, h):
    """Static points (rig frame) after the rig moved by exp(h τ)."""
    Ti = se3.inverse(se3.exp(h * np.asarray(tau, float)))
    return X @ Ti[:3, :3].T + Ti[:3, 3]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3), st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_pixel_rates_match_finite_differences(xy, tau):
    X = np.array([xy[0], xy[1], 1.0 + xy[2]])[None, None]
    (pl, Jl), (pr, Jr) = vl.pixel_rates(X, RIG)
    h = 1e-6
    for cam, p, J in ((RIG.left, pl, Jl), (RIG.right, pr, Jr)):
        plus = cam.project_points(_moved_points(X[0], tau, h))[0]
        minus = cam.project_points(_moved_points(X[0], tau, -h))[0]
        np.testing.assert_allclose((plus - minus)[0] / (2 * h), J[0, 0] @ tau, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(p[0, 0], cam.project_points(X[0])[0][0], atol=1e-9)
        # the layer's own rates (one BLAS product per camera) are the same rows times τ
        terms = vl._CameraTerms(X, cam, 0.0)
        Xdot = vl._point_velocities(X, np.asarray(tau, float)[None])
        np.testing.assert_allclose(terms.rates(Xdot)[0, 0], J[0, 0] @ tau, rtol=1e-9, atol=1e-9)


def test_conditioning_and_its_rates():
    rng = np.random.default_rng(4)
    p = rng.uniform(-0.2, 0.2, (20, 3)) + [0, 0, 1.0]
    q = rng.uniform(-0.2, 0.2, (20, 3)) + [0, 0, 1.0]
    v, w = lines.from_points(p, q)
    rec = RIG.reconstruct(*RIG.project_lines(v, w))
    np.testing.assert_allclose(vl.line_conditioning(v, w, RIG), rec.conditioning, atol=1e-9)
    g = vl.conditioning_rates(v, w, RIG)
    for tau in rng.normal(size=(3, 6)):
        h = 1e-6
        c = []
        for s in (h, -h):
            Ti = se3.inverse(se3.exp(s * tau))
            vm, wm = lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)
            c.append(vl.line_conditioning(vm, wm, RIG))
        np.testing.assert_allclose((c[0] - c[1]) / (2 * h), g @ tau, atol=1e-5)


def test_end_points_from_the_reconstructed_lines():
    rng = np.random.default_rng(5)
    seg = rng.uniform(-0.15, 0.15, (2, 4, 2, 3)) + [0, 0, 1.0]
    v, w = lines.from_points(seg[..., 0, :], seg[..., 1, :])
    px = RIG.left.project_points(seg.reshape(-1, 3))[0].reshape(2, 4, 2, 2)
    X = vl.endpoints_on_lines(px, v, w, RIG)
    np.testing.assert_allclose(X, seg, atol=1e-9)


def test_hildreth_solves_the_qp():
    """Against scipy's SLSQP on random small QPs with a feasible origin."""
    rng = np.random.default_rng(6)
    B, k = 6, 5
    A = rng.normal(size=(B, k, 6))
    b = rng.uniform(0.0, 1.0, (B, k))
    y0 = rng.normal(size=(B, 6)) * 2
    y = vl.hildreth(y0, A, b, sweeps=300)
    for i in range(B):
        res = minimize(lambda x: 0.5 * np.sum((x - y0[i]) ** 2), np.zeros(6), jac=lambda x: x - y0[i],
                       constraints=[{"type": "ineq", "fun": lambda x: b[i] - A[i] @ x, "jac": lambda x: -A[i]}],
                       method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        np.testing.assert_allclose(y[i], res.x, atol=1e-6)
        assert np.all(A[i] @ y[i] <= b[i] + 1e-8)


def _observation(T_rig_obj, seg_obj):
    X = seg_obj @ T_rig_obj[:3, :3].T + T_rig_obj[:3, 3]
    v, w = lines.from_points(X[:, 0], X[:, 1])
    n = v.shape[0]
    obs = Observation(v[None], w[None], np.ones((1, n), bool), np.ones((1, n)), np.zeros((1, n, 3)), np.zeros((1, n, 3)))
    pl = RIG.left.project_points(X.reshape(-1, 3))[0].reshape(1, n, 2, 2)
    pr = RIG.right.project_points(X.reshape(-1, 3))[0].reshape(1, n, 2, 2)
    return obs, Visibility(np.ones(1, bool), np.ones(1, bool), None, pl, pr)


def test_the_layer_keeps_the_barrier_and_leaves_safe_screws_alone():
    sc = scenario.load("fig3_4_euclidean")
    seg = sc.object.segments
    layer = vl.VisibilityLayer(vl.VisibilitySpec(enabled=True, margin_px=10.0, max_step_px=0.0), RIG, 1.0)
    obs, vis = _observation(sc.T_rig_obj_desired, seg)
    small = np.array([[0.001, 0.0, 0.0, 0.0, 0.0, 0.001]])
    out, infeasible = layer.apply(small, obs, vis)
    np.testing.assert_array_equal(out, small)
    assert not infeasible[0]
    # a strong pan (rotation about y) would push the points out of the images in one step
    pan = np.array([[0.0, 0.0, 0.0, 0.0, 0.3, 0.0]])
    out, infeasible = layer.apply(pan, obs, vis)
    A, b = layer.constraints(obs, vis)
    assert not infeasible[0]
    assert np.all(A[0] @ out[0] <= b[0] + 1e-9)
    assert np.any(A[0] @ pan[0] > b[0])
    assert out[0] @ pan[0] > 0  # still turns the same way, less


def test_the_layer_does_not_depend_on_the_batch():
    sc = scenario.load("fig3_4_euclidean")
    seg = sc.object.segments
    layer = vl.VisibilityLayer(vl.VisibilitySpec(enabled=True), RIG, 1.0)
    rng = np.random.default_rng(7)
    obs_list, vis_list, taus = [], [], []
    for i in range(9):
        T = se3.make(so3.from_rotvec_deg(rng.uniform(-10, 10, 3)), [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 1.0])
        o, v = _observation(T, seg)
        obs_list.append(o)
        vis_list.append(v)
        taus.append(rng.normal(size=6) * [0.05, 0.05, 0.05, 0.2, 0.2, 0.2])
    cat = lambda xs, f: np.concatenate([getattr(x, f) for x in xs])
    obs = Observation(*(cat(obs_list, f) for f in ("v", "w", "valid", "conditioning", "l_left", "l_right")))
    vis = Visibility(np.ones(9, bool), np.ones(9, bool), None, cat(vis_list, "px_left"), cat(vis_list, "px_right"))
    out, inf = layer.apply(np.stack(taus), obs, vis)
    for i in range(9):
        oi, ii = layer.apply(taus[i][None], obs_list[i], vis_list[i])
        np.testing.assert_array_equal(oi[0], out[i])
        assert ii[0] == inf[i]


def _about_optical_axis(sc, angles_deg):
    Rd, td = se3.split(sc.T_rig_obj_desired)
    c = Rd @ sc.object.segments.reshape(-1, 3).mean(0) + td
    out = []
    for a in angles_deg:
        R = so3.from_rotvec_deg([0.0, 0.0, a])
        out.append(se3.inverse(se3.make(R, c - R @ c)) @ sc.T_rig_obj_desired)
    return np.stack(out)


@pytest.mark.parametrize("law", ["svs-decoupled", "svs-sequential"])
def test_svs_with_the_layer_through_the_horizontal_up_to_60_degrees(law):
    """Without the layer the SVS laws lose the object from ±60° and 50° (their rotation task on
    s_Ω turns the rig out of the image plane); with it they reach the goal, as pbvs-euclidean."""
    over = [f'law="{law}"', "law_options={}", "iterations=400"]
    plain = scenario.load("fig3_4_euclidean", over)
    T0 = _about_optical_axis(plain, [-60.0, 50.0, 60.0])
    r = engine.simulate(plain, T0, record=False)
    assert list(r.status) == ["feature_lost"] * 3
    r = engine.simulate(scenario.load("fig3_4_euclidean", over + ["visibility.enabled=true"]), T0, record=False)
    assert list(r.status) == ["converged"] * 3 and r.reached_goal.all()


def test_the_layer_keeps_the_margin_in_a_closed_loop():
    """pbvs-plucker-global from a start whose straight path leaves the images: with the layer
    every end point stays inside both images at every iteration (the 10 px margin, less the
    first-order prediction error: checked ≥ 5 px) and the run reaches the goal."""
    over = ["visibility.enabled=true", "visibility.margin_px=10.0"]
    # run 361 of the campaign plucker_robust_visibility_triangle (pbvs-euclidean: feature_lost)
    start = ["initial.translation=[-0.0005, 0.0016, 0.9977]", "initial.rotation=[-28.071, 13.719, -30.705]"]
    sc = scenario.load("triangle_plucker_global", over + start)
    T0 = sc.T_rig_obj_initial[None]
    plain = engine.simulate(scenario.load("triangle_plucker_global", start), T0, record=False)
    assert plain.status[0] == "feature_lost"
    res = engine.simulate(sc, T0)
    assert res.status[0] == "converged" and res.reached_goal[0]
    from stereovs.sim.measure import visibility

    for T in res.history["T_obj_rig"]:
        vis = visibility(sc.rig, T, sc.object.segments, sc.stop, with_conditioning=False)
        for px, cam in ((vis.px_left, sc.rig.left), (vis.px_right, sc.rig.right)):
            lo = np.minimum(px[..., 0], cam.width - 1 - px[..., 0]).min()
            lo = min(lo, np.minimum(px[..., 1], cam.height - 1 - px[..., 1]).min())
            assert lo >= 5.0


def test_infeasible_constraints_stop_the_run_with_an_outcome():
    """A margin no pose can meet (the object is wider than the image minus twice the margin)."""
    sc = scenario.load("fig3_4_euclidean", ["visibility.enabled=true", "visibility.margin_px=190.0", "visibility.patience=3"])
    r = engine.simulate(sc, record=False)
    assert r.status[0] == "visibility_infeasible" and r.iterations[0] == 2


def test_the_table_is_checked():
    for bad, key in (("visibility.margin=3", "visibility.margin"), ("visibility.margin_px=-1", "visibility.margin_px"),
                     ("visibility.barrier_gain=0", "visibility.barrier_gain"), ("visibility.enabled=1", "visibility.enabled"),
                     ("visibility.min_conditioning=1.0", "visibility.min_conditioning"), ("visibility.sweeps=0", "visibility.sweeps")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            scenario.load("fig3_4_euclidean", [bad])
    sc = scenario.load("fig3_4_euclidean")
    assert sc.visibility == vl.VisibilitySpec() and vl.make_layer(sc.visibility, RIG, 1.0) is None


def test_min_conditioning_keeps_lines_off_the_baseline_singular_configuration():
    """pbvs-euclidean from 40° about the optical axis: one line passes within 0.002 of the
    singular configuration on the way. With min_conditioning = 0.05 the layer keeps every line's
    conditioning ≥ 0.05 at every iteration — and, since the line must cross to reach the goal, the
    run settles short of it (local_minimum, reached_goal false): the honest price of the rule."""
    from stereovs.sim.measure import visibility

    def cmin(sc, res):
        return min(visibility(sc.rig, T, sc.object.segments, sc.stop).conditioning.min() for T in res.history["T_obj_rig"])

    over = ['law="pbvs-euclidean"', "iterations=400", "visibility.enabled=true"]
    free = scenario.load("fig3_4_euclidean", over)
    T0 = _about_optical_axis(free, [40.0])
    r = engine.simulate(free, T0)
    assert r.reached_goal[0] and cmin(free, r) < 0.01
    kept = scenario.load("fig3_4_euclidean", over + ["visibility.min_conditioning=0.05"])
    r = engine.simulate(kept, T0)
    assert cmin(kept, r) >= 0.05 - 1e-3
    assert r.status[0] == "local_minimum" and not r.reached_goal[0]


def test_the_svs_horizontal_scenario_reaches_the_goal_and_the_printed_law_does_not():
    sc = scenario.load("svs_decoupled_horizontal_visibility")
    r = engine.simulate(sc, record=False)
    assert r.status[0] == "converged" and r.reached_goal[0]
    printed = scenario.load("svs_decoupled_horizontal_visibility",
                            ['law_options={orientation="thesis", truncate_below=0.0}', "visibility.enabled=false"])
    r = engine.simulate(printed, record=False)
    assert r.status[0] == "feature_lost" and r.iterations[0] <= 1


def test_joint_limit_rows_with_the_viper_arm():
    """With the arm's joints given (its DLS map, robot.sim_plant.rate_map), a screw that would drive
    a joint past its limit is cut to the barrier, the others are left alone."""
    from stereovs.robot import models
    from stereovs.robot.control import RateControlConfig
    from stereovs.robot.sim_plant import rate_map

    robot = models.viper650()
    q = np.array([[0.1, -1.2, 0.3, 0.2, 0.9, -0.4]])
    q[0, 0] = robot.upper[0] - np.deg2rad(2.5)  # 0.5° beyond the 2° margin
    _, J = robot.fk_jacobian_rig(q)
    G = rate_map(J, RateControlConfig())
    sc = scenario.load("fig3_4_euclidean")
    obs, vis = _observation(sc.T_rig_obj_desired, sc.object.segments)
    layer = vl.VisibilityLayer(vl.VisibilitySpec(enabled=True, max_step_px=0.0), RIG, 1.0)
    push = (J[0] @ np.eye(6)[0] * 0.05)[None]  # a screw turning joint 1 upwards by 0.05 rad
    assert (G[0] @ push[0])[0] > 0.04
    joints = (q, robot.lower, robot.upper, G)
    out, infeasible = layer.apply(push, obs, vis, joints=joints)
    A, b = vl.joint_limit_rows(q, robot.lower, robot.upper, G, 1.0, np.deg2rad(2.0), 0.5)
    assert A.shape == (1, 12, 6) and b.shape == (1, 12)
    assert not infeasible[0] and np.all(A[0] @ out[0] <= b[0] + 1e-9)
    assert (G[0] @ out[0])[0] == pytest.approx(0.5 * np.deg2rad(0.5), rel=1e-6)  # on the barrier
    # without the joints (or far from the limits) the same screw passes unchanged
    np.testing.assert_array_equal(layer.apply(push, obs, vis)[0], push)
    far = (np.zeros((1, 6)), robot.lower, robot.upper, G)
    np.testing.assert_array_equal(layer.apply(push, obs, vis, joints=far)[0], push)


def _joint_limit_run(overrides=(), **kw):
    sc = scenario.load("robot_viper650_joint_limit", list(overrides))
    return sc, engine.simulate(sc, **kw)


def test_the_layer_keeps_the_arm_inside_its_joint_limits_and_reaches_the_goal():
    """robot_viper650_joint_limit: the elbow starts 9.6° below the arm's joint-limit stop and the
    law drives it upwards first. Without the layer the plant stops the run (joint_limit); with it
    the engine passes the plant's joint-rate model, every joint stays the layer's margin inside the
    stop range at every period, and the rig reaches the goal (ground truth)."""
    from stereovs.robot import models

    robot = models.viper650()
    _, plain = _joint_limit_run(["visibility.enabled=false"], record=False)
    assert plain.status[0] == "joint_limit" and not plain.reached_goal[0] and plain.iterations[0] < 20
    sc, res = _joint_limit_run()
    assert res.status[0] == "converged" and res.reached_goal[0]
    assert res.final_translation_error_m[0] < 1e-6 and res.final_rotation_error_deg[0] < 1e-5
    q = np.radians(res.history["robot_q_deg"][:, 0])  # (iterations + 1, 6)
    lo = robot.lower + np.radians(sc.robot["joint_margin_deg"]) + np.radians(sc.visibility.joint_margin_deg)
    hi = robot.upper - np.radians(sc.robot["joint_margin_deg"]) - np.radians(sc.visibility.joint_margin_deg)
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    assert q[:, 2].max() > hi[2] - np.radians(0.01)  # the elbow row was active: it rode the barrier
    assert set(res.history["robot_safety"][:, 0]) <= {"ok", "speed_limited"}  # no safety stop on the way
    # the law's path without any stop (joints clamped only at the hard limits) leaves the stop range
    _, free = _joint_limit_run(["visibility.enabled=false", "robot.stop_at_joint_limit=false"])
    stop_hi = robot.upper[2] - np.radians(sc.robot["joint_margin_deg"])
    assert free.reached_goal[0] and np.radians(free.history["robot_q_deg"][:, 0, 2].max()) > stop_hi + np.radians(0.5)


def test_the_joint_limit_run_gives_the_same_bits_alone_or_in_a_batch():
    sc = scenario.load("robot_viper650_joint_limit", ["iterations=60"])
    T0 = np.stack([sc.T_rig_obj_initial, sc.T_rig_obj_initial @ se3.exp(np.array([0.01, 0.0, 0.0, 0.0, 0.02, 0.0]))])
    alone = engine.simulate(sc, T_rig_obj_initial=T0[:1], record=True)
    both = engine.simulate(sc, T_rig_obj_initial=T0, record=True)
    for key in ("T_obj_rig", "twist", "robot_q_deg"):
        np.testing.assert_array_equal(alone.history[key][:, 0], both.history[key][:, 0])
    assert alone.run_summary(0) == both.run_summary(0)
    assert np.abs(both.history["twist"][:, 0] - both.history["twist"][:, 1]).max() > 0  # two different runs


def test_reproduce_puts_each_thesis_law_beside_its_robust_variant(tmp_path, monkeypatch):
    """The comparison of `stereovs reproduce` (fewer runs here): robust.json and an index.md
    section with the Wilson interval of every law of every campaign."""
    import json

    from stereovs.campaign import stats
    from stereovs.cli import reproduce

    monkeypatch.setattr(reproduce, "ROBUST_RUNS", 12)
    (tmp_path / "index.md").write_text("# index\n", encoding="utf-8")
    reproduce._robust_comparison(tmp_path)
    rows = json.loads((tmp_path / "robust.json").read_text())
    got = {(r["campaign"], r["law"]): r for r in rows}
    assert got[("svs_robust_thesis", "svs-decoupled")]["variant"] == "thesis"
    assert got[("svs_robust", "svs-decoupled")]["variant"] == "robust"
    assert got[("plucker_robust_visibility_triangle", "pbvs-plucker-global")]["variant"] == "robust"
    for r in rows:
        assert r["runs"] == 12 and sum(r["outcomes"].values()) == 12
        assert r["success_ci95"] == list(stats.wilson_interval(r["successes"], r["runs"]))
    text = (tmp_path / "index.md").read_text()
    assert "## Thesis laws beside their robust variants" in text and text.count("| svs_robust |") == 3
