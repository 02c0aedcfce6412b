"""Stereo-space servoing (thesis §4.3–4.5): state-vector kinematics by finite differences,
closed-loop convergence of ``svs-sequential`` and ``svs-decoupled``, their sequential /
decoupled behaviour, noise, calibration errors and degenerate inputs."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from stereovs.geometry import plucker as lines
from stereovs.control import registry
from stereovs.features import svs_state as svs
from stereovs.control.base import Gains, Observation, Target
from stereovs.control.svs_decoupled import SVSDecoupled
from stereovs.control.svs_sequential import SVSSequential
from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.geometry.camera import Camera, intrinsics
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from stereovs.sim.target import build_target
from tests.geometry.strategies import segments_in_front, vec3

THESIS = StereoRig.thesis()


def _verged_rig() -> StereoRig:
    """A rig with rotated cameras and different intrinsics (exercises R ≠ I, K_l ≠ K_r)."""
    Rl = so3.from_rotvec_deg([0.5, 4.0, -1.0])
    Rr = so3.from_rotvec_deg([-1.0, -4.0, 0.5])
    Cl, Cr = np.array([-0.1, 0.0, 0.0]), np.array([0.1, 0.01, 0.005])
    return StereoRig(
        Camera(intrinsics(1200.0, 1190.0, 310.0, 195.0), Rl, -Rl @ Cl, 600, 400, "left"),
        Camera(intrinsics(1100.0, 1105.0, 290.0, 205.0), Rr, -Rr @ Cr, 600, 400, "right"),
    )


RIGS = {"thesis": THESIS, "verged": _verged_rig()}


def _moved(v, w, twist, h):
    """Lines in the rig frame after the rig moved by exp(h τ) (body frame)."""
    Ti = se3.inverse(se3.exp(h * np.asarray(twist, float)))
    return lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)


def _state(rig, v, w, geom):
    ll, lr = rig.project_lines(v, w)
    return svs.state_vectors(ll, lr, geom)


# --- state vectors and their kinematics ------------------------------------------------------
def test_thesis_infinite_homography_is_the_inverse_of_the_rig_one():
    """Thesis r = stereovs left: the thesis's H∞ = M_l M_r⁻¹ is StereoRig.infinite_homography()⁻¹."""
    for rig in RIGS.values():
        g = svs.geometry(rig)
        np.testing.assert_allclose(g.H_inf @ rig.infinite_homography(), np.eye(3), atol=1e-12)
        np.testing.assert_allclose(g.M_r, rig.left.K @ rig.left.R)


@given(segments_in_front(), st.sampled_from(sorted(RIGS)), st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.booleans(), st.booleans())
def test_state_vectors_give_the_plucker_line(seg, rig_name, kl, kr, fl, fr):
    """Eq. 4.9–4.10 return the normalised Plücker line (up to one global orientation sign),
    whatever the scale and sign of the measured image lines."""
    rig = RIGS[rig_name]
    g = svs.geometry(rig)
    v, w = lines.from_points(seg[0, 0], seg[0, 1])
    ll, lr = rig.project_lines(v, w)
    so, sv, ok = svs.state_vectors(ll, lr, g)
    so2, sv2, ok2 = svs.state_vectors(ll * kl * (-1) ** fl, lr * kr * (-1) ** fr, g)
    assert ok and ok2
    np.testing.assert_allclose(so2, so, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(sv2, sv, rtol=1e-9, atol=1e-12)
    vs, ws = svs.lines_from_state(so, sv, g)
    sign = np.sign(vs @ v)
    np.testing.assert_allclose(vs, sign * v, atol=1e-9)
    np.testing.assert_allclose(ws, sign * w, atol=1e-9)
    np.testing.assert_allclose(svs.half_squared_distance(sv, g), 0.5 * w @ w, rtol=1e-9)
    if rig_name == "thesis":  # symmetric rig: v is oriented by the sign of w·C_left (module docstring)
        assert sign == np.sign(w @ rig.left.center)


@given(segments_in_front(), st.sampled_from(sorted(RIGS)), vec3, vec3)
def test_state_vector_kinematics_match_finite_differences(seg, rig_name, V, W):
    """(ṡ_Ω, ṡ_V) = L (V, Ω) and ṡ = −u·V, by central differences of state vectors recomputed from
    re-projected image lines."""
    rig = RIGS[rig_name]
    g = svs.geometry(rig)
    v, w = lines.from_points(seg[0, 0], seg[0, 1])
    # a line through an optical centre (e.g. a segment on the left optical axis) has no image line
    assume(all(np.all(np.isfinite(lp)) for lp in rig.project_lines(v, w, on_degenerate="nan")))
    tw = 0.5 * np.concatenate([V, W])
    h = 1e-6
    so, sv, ok = _state(rig, v, w, g)
    # a line coplanar with both optical centres (conditioning 0, §2.3.6) has no state vector: the
    # kinematics are checked where it is defined (hypothesis found such a line for the verged rig)
    assume(bool(ok))
    sop, svp, okp = _state(rig, *_moved(v, w, tw, h), g)
    som, svm, okm = _state(rig, *_moved(v, w, tw, -h), g)
    assert okp and okm
    fd = np.concatenate([sop - som, svp - svm]) / (2 * h)
    pred = svs.interaction(so, sv, g) @ tw
    # central differences also carry a rounding error ~ eps·|s|/h (≈ 1e-10·|s| here)
    scale = max(1.0, float(np.abs(np.concatenate([so, sv])).max()))
    np.testing.assert_allclose(fd, pred, rtol=1e-5, atol=1e-6 * np.abs(pred).max() + 1e-9 * scale)
    # s = ½‖K_rᵀ s_V‖² is rounded to ~100 ulps through the projection and the state vectors,
    # so its central difference carries ~1e-14·|s|/h of noise: a wider step (truncation error
    # h²/6 · |s'''| ≈ 1e-11) keeps that noise (~2e-9·|s|) well below the tolerance
    h = 1e-5
    _, svp, _ = _state(rig, *_moved(v, w, tw, h), g)
    _, svm, _ = _state(rig, *_moved(v, w, tw, -h), g)
    fds = (svs.half_squared_distance(svp, g) - svs.half_squared_distance(svm, g)) / (2 * h)
    s0 = abs(float(svs.half_squared_distance(sv, g)))
    np.testing.assert_allclose(fds, svs.distance_interaction(so, sv, g) @ tw[:3], rtol=1e-5, atol=1e-8 * max(1.0, s0))


@given(segments_in_front(), vec3)
def test_partial_decoupling_of_the_state_vectors(seg, X):
    """§4.3.3 and §4.5: s_Ω does not move under pure translation, s = ½‖K_rᵀ s_V‖² does not move
    under pure rotation (exactly, not only to first order)."""
    g = svs.geometry(THESIS)
    v, w = lines.from_points(seg[0, 0], seg[0, 1])
    so, sv, _ = _state(THESIS, v, w, g)
    for h in (1e-3, 0.05):
        so_t, _, ok_t = _state(THESIS, *_moved(v, w, np.r_[0.3 * X, 0, 0, 0], h), g)
        _, sv_r, ok_r = _state(THESIS, *_moved(v, w, np.r_[0, 0, 0, X], h), g)
        if ok_t:
            # s_Ω is the direction of an unoriented line: its sign may flip when the line's image
            # crosses the horizontal (the SVS orientation rule), its value may not change
            sign = 1.0 if np.dot(so_t, so) >= 0 else -1.0
            np.testing.assert_allclose(sign * so_t, so, rtol=1e-9, atol=1e-14)
        if ok_r:
            np.testing.assert_allclose(svs.half_squared_distance(sv_r, g), svs.half_squared_distance(sv, g), rtol=1e-9)


def test_printed_equation_4_12_is_wrong():
    """The printed translation block of eq. 4.12, −m [s_V]× M_r, matches neither sign convention;
    the FD-checked block is [s_Ω]× M_r (and the printed chapter-4 signs are flipped)."""
    g = svs.geometry(THESIS)
    v, w = lines.from_points([0.05, -0.02, 1.0], [-0.03, 0.1, 1.2])
    so, sv, _ = _state(THESIS, v, w, g)
    V = np.array([0.1, -0.2, 0.3])
    h = 1e-6
    _, svp, _ = _state(THESIS, *_moved(v, w, np.r_[V, 0, 0, 0], h), g)
    _, svm, _ = _state(THESIS, *_moved(v, w, np.r_[V, 0, 0, 0], -h), g)
    fd = (svp - svm) / (2 * h)
    np.testing.assert_allclose(svs.translation_interaction(so, g) @ V, fd, rtol=1e-6)
    printed = -g.m * so3.skew(sv) @ g.M_r @ V
    assert np.linalg.norm(printed - fd) > 1e3 * np.linalg.norm(fd)
    assert np.linalg.norm(printed + fd) > 1e3 * np.linalg.norm(fd)
    # the printed rotation matrix (4.11) has the opposite sign of the measured motion
    Wv = np.array([0.2, 0.1, -0.3])
    sop, _, _ = _state(THESIS, *_moved(v, w, np.r_[0, 0, 0, Wv], h), g)
    som, _, _ = _state(THESIS, *_moved(v, w, np.r_[0, 0, 0, Wv], -h), g)
    fdW = (sop - som) / (2 * h)
    np.testing.assert_allclose(svs.rotation_interaction(so, g) @ Wv, fdW, rtol=1e-6)
    printed_rot = -(g.KKt @ so3.skew(so) @ g.M_r) / g.m  # eq. 4.11 as printed
    np.testing.assert_allclose(printed_rot @ Wv, -fdW, rtol=1e-6)
    np.testing.assert_allclose(svs.rotation_interaction(so, g), g.M_r @ so3.skew(v) / g.m, rtol=1e-9, atol=1e-15)


# --- closed loop -------------------------------------------------------------------------------
def _small_starts(sc) -> np.ndarray:
    """Three starts a few degrees and centimetres from the desired pose of ``sc``."""
    Rd, pd = se3.split(sc.T_rig_obj_desired)
    out = []
    for rv, dt in (([3.0, -2.0, 4.0], [0.03, -0.02, 0.05]), ([-4.0, 1.0, -3.0], [-0.02, 0.02, 0.06]), ([1.0, 3.0, 2.0], [0.0, 0.03, 0.08])):
        Rs = so3.from_rotvec_deg(rv)
        out.append(se3.make(Rs @ Rd, Rs @ pd + np.array(dt)))
    return np.stack(out)


@pytest.mark.parametrize("name", ["fig4_7_svs_sequential", "fig4_9_svs_decoupled"])
def test_small_displacements_converge_to_the_goal(name):
    sc = scenario.load(name, ["stop.task_tolerance=1e-13", "iterations=500"])
    r = engine.simulate(sc, _small_starts(sc), record=False)
    assert list(r.status) == ["converged"] * 3
    assert r.reached_goal.all()
    assert np.all(r.final_rotation_error_deg < 1e-6)
    assert np.all(r.final_translation_error_m < 1e-6)


@pytest.fixture(scope="module")
def runs():
    """The four thesis scenarios, each run once."""
    names = ["fig4_7_svs_sequential", "fig4_8_svs_sequential_noise", "fig4_9_svs_decoupled", "fig4_10_svs_decoupled_noise"]
    return {n: engine.simulate(scenario.load(n)) for n in names}


@pytest.mark.parametrize("name", ["fig4_7_svs_sequential", "fig4_9_svs_decoupled"])
def test_large_displacement_scenarios_reach_the_goal(runs, name):
    r = runs[name]
    assert r.status[0] == "converged" and r.reached_goal[0]
    assert r.initial_rotation_error_deg[0] > 59.9 and r.initial_translation_error_m[0] > 0.5
    assert r.final_rotation_error_deg[0] < 1e-5 and r.final_translation_error_m[0] < 1e-6


@pytest.mark.parametrize("name", ["fig4_8_svs_sequential_noise", "fig4_10_svs_decoupled_noise"])
def test_noise_runs_are_bounded(runs, name):
    r = runs[name]
    clean = runs[{"fig4_8_svs_sequential_noise": "fig4_7_svs_sequential", "fig4_10_svs_decoupled_noise": "fig4_9_svs_decoupled"}[name]]
    assert r.status[0] == "converged" and r.reached_goal[0]
    assert 1e-4 < r.final_rotation_error_deg[0] < 0.5
    assert 1e-5 < r.final_translation_error_m[0] < 0.006
    # the noise does not excite the velocities beyond the noise-free run's peaks (+10 %)
    for sl in (slice(0, 3), slice(3, 6)):
        peak = np.abs(clean.history["twist"][:, 0, sl]).max()
        assert np.abs(r.history["twist"][:, 0, sl]).max() < 1.1 * peak


def test_noise_runs_stay_bounded_over_a_long_horizon():
    """Keep servoing 400 iterations with noise (no settle stop): the errors stay small."""
    for name in ("fig4_8_svs_sequential_noise", "fig4_10_svs_decoupled_noise"):
        r = engine.simulate(scenario.load(name, ["stop.settle_window=1000", "iterations=400"]))
        assert r.status[0] == "max_iterations"
        h = r.history
        assert h["rotation_error_deg"][-200:, 0].max() < 0.5
        assert h["translation_error_m"][-200:, 0].max() < 0.01


# --- sequential ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["fig4_7_svs_sequential", "fig4_8_svs_sequential_noise"])
def test_sequential_law_is_sequential(runs, name):
    """Phase 0 commands Ω only, phase 1 V only; one switch; the origin does not move while turning."""
    h = runs[name].history
    tw = h["twist"][:-1, 0]
    moving_V = np.linalg.norm(tw[:, :3], axis=1) > 0
    moving_W = np.linalg.norm(tw[:, 3:], axis=1) > 0
    assert not np.any(moving_V & moving_W)
    k = int(np.argmax(moving_V))  # first translation command
    assert k > 20 and moving_W[:k].all() and not moving_W[k:].any() and moving_V[k:].any()
    T = h["T_obj_rig"][:, 0]
    np.testing.assert_allclose(T[: k + 1, :3, 3], np.broadcast_to(T[0, :3, 3], (k + 1, 3)), atol=1e-15)


def test_sequential_translation_phase_is_exponential_and_straight(runs):
    """With Ω = 0, e_V is linear in the rig position: e_V(k+1) = (1 − λ) e_V(k), straight path."""
    r = runs["fig4_7_svs_sequential"]
    h = r.history
    tw = h["twist"][:, 0]
    k = int(np.argmax(np.linalg.norm(tw[:, :3], axis=1) > 0))
    e = h["translation_task_norm"][k:, 0]
    m = e[1:] > 1e-4 * e[0]
    assert m.sum() > 40
    np.testing.assert_allclose((e[1:] / e[:-1])[m], 0.85, atol=1e-5)
    assert abs(r.path_length_m[0] - r.initial_translation_error_m[0]) < 1e-6


def test_sequential_rotation_phase_decreases_like_a_first_order_system(runs):
    h = runs["fig4_7_svs_sequential"].history
    e = h["rotation_task_norm"][:, 0]
    phase0 = np.linalg.norm(h["twist"][:-1, 0, 3:], axis=1) > 0
    ratio = (e[1:] / e[:-1])[phase0]
    assert ratio.size > 50 and np.all((ratio > 0.84) & (ratio < 0.89))


def test_sequential_switch_options():
    sc = scenario.load("fig4_7_svs_sequential")
    tgt = build_target(sc)
    for bad in ({"switch_tolerance": 0.0}, {"switch_tolerance": 1.5}, {"switch_patience": 0}, {"rank_tolerance": 2.0}):
        with pytest.raises(ConfigError):
            SVSSequential(tgt, sc.rig, Gains(), bad)
    # a loose tolerance switches earlier and leaves a larger rotation error
    r = engine.simulate(scenario.load("fig4_7_svs_sequential", ["law_options.switch_tolerance=1e-3"]), record=False)
    assert r.reached_goal[0] and 1e-3 < r.final_rotation_error_deg[0] < 0.2


# --- decoupled -----------------------------------------------------------------------------------
def _starts_decoupled(sc):
    """(A) the scenario start; (B) same rig position, desired orientation (translation only);
    (C) desired position, start orientation (rotation only); (D) start orientation, another position."""
    Ti, Td = sc.T_rig_obj_initial, sc.T_rig_obj_desired
    Ri, ti = se3.split(Ti)
    Rd, td = se3.split(Td)
    c_i = -Ri.T @ ti  # rig origin in the object frame
    c_d = -Rd.T @ td
    c_o = c_i + np.array([0.03, -0.02, 0.05])
    return np.stack([Ti, se3.make(Rd, -Rd @ c_i), se3.make(Ri, -Ri @ c_d), se3.make(Ri, -Ri @ c_o)])


@pytest.fixture(scope="module")
def decoupled_runs():
    sc = scenario.load("fig4_9_svs_decoupled")
    return engine.simulate(sc, _starts_decoupled(sc))


def test_decoupled_runs_converge(decoupled_runs):
    r = decoupled_runs
    assert list(r.status) == ["converged"] * 4 and r.reached_goal.all()


def test_decoupled_pure_motions_stay_pure(decoupled_runs):
    """A pure translation start never commands Ω; a pure rotation start never commands V."""
    tw = decoupled_runs.history["twist"]
    assert np.abs(tw[:, 1, 3:]).max() < 1e-12 and np.abs(tw[:, 1, :3]).max() > 1e-3
    assert np.abs(tw[:, 2, :3]).max() < 1e-12 and np.abs(tw[:, 2, 3:]).max() > 1e-3


def test_decoupled_rotation_does_not_depend_on_translation(decoupled_runs):
    """Same start orientation, different positions (runs A, C, D): identical rotation commands."""
    h = decoupled_runs.history
    n = int(decoupled_runs.iterations.min())
    for j in (2, 3):
        np.testing.assert_allclose(h["twist"][:n, j, 3:], h["twist"][:n, 0, 3:], rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(h["rotation_task_norm"][:n, j], h["rotation_task_norm"][:n, 0], rtol=1e-8, atol=1e-16)


def test_decoupled_translation_task_is_exponential_and_independent_of_rotation(decoupled_runs):
    """ė = −λ e with three lines; in discrete time the ratio is 1 − λ up to O(λ²), with or
    without the simultaneous 60° rotation (runs A and B start from the same rig position)."""
    h = decoupled_runs.history
    eA, eB = h["translation_task_norm"][:, 0], h["translation_task_norm"][:, 1]
    n = int(np.argmax(eA < 1e-8))
    for e in (eA[:n], eB[:n]):
        ratio = e[1:] / e[:-1]
        assert np.all((ratio > 0.849) & (ratio < 0.855))
    assert np.max(np.abs(eA[:n] - eB[:n]) / eB[:n]) < 0.01


def test_decoupled_translation_equilibrium_is_not_unique():
    """The distances to three lines do not pin the rig origin: there is a second rig position,
    0.4 m from the goal, where e = 0 and e_Ω = 0, and it attracts nearby starts. (It lies outside
    the images with this object, so the simulator would stop such a run with feature_lost.)"""
    sc = scenario.load("fig4_9_svs_decoupled")
    tgt = build_target(sc)
    law = SVSDecoupled(tgt, sc.rig, Gains())
    Rd, pd = se3.split(sc.T_rig_obj_desired)
    v, w = tgt.v, tgt.w  # desired rig frame

    def residual(c):  # distances of the lines from a point c (desired rig frame) minus the desired ones
        return np.linalg.norm(w - np.cross(c, v), axis=1) - np.linalg.norm(w, axis=1)

    c = np.array([-0.35, 0.07, 0.23])
    for _ in range(30):  # Gauss–Newton on three equations, three unknowns
        J = np.stack([(residual(c + 1e-7 * e) - residual(c - 1e-7 * e)) / 2e-7 for e in np.eye(3)], axis=1)
        c = c - np.linalg.solve(J, residual(c))
    assert np.abs(residual(c)).max() < 1e-12 and np.linalg.norm(c) > 0.3

    def loop(T_rig_obj, iterations):
        T = se3.inverse(T_rig_obj)[None]
        state = law.initial_state(1)
        seg = sc.object.segments
        vo, wo = lines.from_points(seg[:, 0], seg[:, 1])
        for _ in range(iterations):
            Tro = se3.inverse(T)
            vr, wr = lines.transform(Tro[:, None, :3, :3], Tro[:, None, :3, 3], vo[None], wo[None])
            ll, lr = sc.rig.project_lines(vr, wr)
            ok = np.ones(ll.shape[:2], bool)
            out, state = law.step(Observation(vr, wr, ok, np.ones(ok.shape), ll, lr), state)
            T = T @ se3.exp(out.twist)
        return se3.inverse(T)[0], out

    T_spurious = se3.make(Rd, pd - c)
    _, out = loop(T_spurious, 1)
    assert out.task_norm[0] < 1e-12 and np.abs(out.twist).max() < 1e-12 and not out.singular[0]
    T_end, out = loop(se3.make(Rd, pd - c + np.array([0.02, -0.01, 0.015])), 150)
    np.testing.assert_allclose(T_end[:3, 3], pd - c, atol=1e-7)  # converged to the wrong pose


def test_calibration_errors_with_taught_features():
    """The IBVS property claimed in §4.3 (no static error from calibration): with the desired
    features taught, the decoupled law reaches the true goal despite calibration errors. The
    sequential law does not: its rotation phase aligns s_Ω at the start position, where a wrong
    model maps image lines to wrong directions, and Ω = 0 afterwards freezes that error."""
    errs = [
        'desired_features="taught"',
        "calibration_error.rotation_deg=[0.5, -1.0, 0.7]",
        "calibration_error.translation_mm=[2.0, -1.0, 1.5]",
        "calibration_error.focal_px=[0.2, -0.2]",
        "calibration_error.principal_point_px=[[2.0, -1.0], [-2.0, 1.5]]",
    ]
    r = engine.simulate(scenario.load("fig4_9_svs_decoupled", errs), record=False)
    assert r.status[0] == "converged" and r.final_rotation_error_deg[0] < 1e-4 and r.final_translation_error_m[0] < 1e-6
    r = engine.simulate(scenario.load("fig4_7_svs_sequential", errs), record=False)
    assert r.status[0] in ("converged", "local_minimum")  # settles, with a residual task
    assert not r.reached_goal[0] and r.final_rotation_error_deg[0] > 0.5


# --- degenerate inputs -------------------------------------------------------------------------
def _target(v, w, rig=THESIS) -> Target:
    ll, lr = rig.project_lines(v, w)
    return Target(np.asarray(v, float), np.asarray(w, float), ll, lr)


def _observation(v, w, rig=THESIS) -> Observation:
    v = np.asarray(v, float)[None]
    w = np.asarray(w, float)[None]
    ll, lr = rig.project_lines(v, w, on_degenerate="nan")
    ok = np.ones(v.shape[:2], bool)  # the law must detect the problem itself
    return Observation(v, w, ok, np.ones(ok.shape), ll, lr)


def _three_lines():
    p = np.array([[-0.06, 0.06, 1.0], [0.0, -0.07, 1.03], [0.06, 0.05, 0.98], [0.0, 0.02, 1.1]])
    return lines.from_points(p[:3], p[1:])


def _check_singular(out):
    assert out.singular[0] and np.all(out.twist == 0) and np.isinf(out.task_norm[0])


def test_degenerate_inputs_are_singular():
    v, w = _three_lines()
    for Law in (SVSSequential, SVSDecoupled):
        law = Law(_target(v, w), THESIS, Gains())
        out, _ = law.step(_observation(v, w), law.initial_state(1))
        assert not out.singular[0] and np.all(np.isfinite(out.task))
        # a line through the left camera centre projects to a point (NaN image line)
        vc, wc = lines.from_points([-0.1, 0.0, 0.0], [0.0, 0.05, 1.0])
        # a horizontal line: parallel to the baseline, coplanar with both centres
        vh, wh = lines.from_points([-0.1, 0.03, 1.0], [0.1, 0.03, 1.0])
        # a line through the rig origin: coplanar with both centres too (w = 0)
        vo, wo = lines.from_points([0.0, 0.0, 0.0], [0.02, 0.1, 1.0])
        for vb, wb in ((vc, wc), (vh, wh), (vo, wo)):
            vv = np.stack([v[0], v[1], vb])
            ww = np.stack([w[0], w[1], wb])
            out, _ = law.step(_observation(vv, ww), law.initial_state(1))
            if Law is SVSDecoupled:  # three lines needed: two left → rank 2
                _check_singular(out)
            else:  # the two valid lines still give a command; the bad one is masked
                assert not out.singular[0] and np.all(np.isfinite(out.twist))
                assert np.isnan(out.task[0, 6:9]).all()
    # the sequential law with two lines, one of them degenerate: singular
    law = SVSSequential(_target(v[:2], w[:2]), THESIS, Gains())
    out, _ = law.step(_observation(np.stack([v[0], vc]), np.stack([w[0], wc])), law.initial_state(1))
    _check_singular(out)


def test_parallel_lines_are_singular_for_the_sequential_law():
    v, w = lines.from_points(np.array([[-0.05, -0.05, 1.0], [0.06, -0.04, 1.1]]), np.array([[-0.03, 0.06, 1.05], [0.08, 0.07, 1.15]]))
    law = SVSSequential(_target(v, w), THESIS, Gains())
    _check_singular(law.step(_observation(v, w), law.initial_state(1))[0])


def test_coplanar_moments_are_singular_for_the_decoupled_law():
    """Three non-parallel valid lines whose u_i = v_i × w_i lie in one plane (here y = 0): H has rank 2."""
    feet = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [-0.2, 0.0, 1.1]])
    dirs = []
    for u, a in zip(feet, (0.0, 0.5, -0.6)):
        e1 = np.array([0.0, 1.0, 0.0])
        e2 = np.cross(u, e1) / np.linalg.norm(np.cross(u, e1))
        dirs.append(np.cos(a) * e1 + np.sin(a) * e2)
    v, w = lines.from_point_direction(feet, np.array(dirs))
    np.testing.assert_allclose(np.cross(v, w)[:, 1], 0.0, atol=1e-15)
    obs = _observation(v, w)
    law = SVSDecoupled(_target(v, w), THESIS, Gains(), {"truncate_below": 0.0})  # the thesis
    _check_singular(law.step(obs, law.initial_state(1))[0])
    # by default the rank-deficient direction (y) is dropped: a minimum-norm translation
    T = se3.inverse(se3.make(np.eye(3), [0.02, -0.03, 0.05]))
    vm, wm = lines.transform(T[:3, :3], T[:3, 3], v, w)
    law = SVSDecoupled(_target(vm, wm), THESIS, Gains())
    out = law.step(obs, law.initial_state(1))[0]
    assert not out.singular[0] and np.linalg.norm(out.twist[0, :3]) > 1e-4
    assert abs(out.twist[0, 1]) < 1e-9 * np.linalg.norm(out.twist[0, :3])
    law = SVSSequential(_target(v, w), THESIS, Gains())  # needs only two non-parallel directions
    assert not law.step(obs, law.initial_state(1))[0].singular[0]


def test_too_few_lines_and_degenerate_rigs_are_rejected():
    v, w = _three_lines()
    with pytest.raises(ConfigError):
        SVSDecoupled(_target(v[:2], w[:2]), THESIS, Gains())
    with pytest.raises(ConfigError):
        SVSSequential(_target(v[:1], w[:1]), THESIS, Gains())
    K = THESIS.left.K
    bad = StereoRig(Camera(K, np.eye(3), [0.0, 0.0, 0.0]), Camera(K, np.eye(3), [-0.2, 0.0, 0.0]))
    with pytest.raises(ConfigError):
        svs.geometry(bad)


def test_laws_are_registered_and_scenarios_documented():
    assert {"svs-sequential", "svs-decoupled"} <= set(registry.names())
    for name, law, fig in (
        ("fig4_7_svs_sequential", "svs-sequential", "4.7"),
        ("fig4_8_svs_sequential_noise", "svs-sequential", "4.8"),
        ("fig4_9_svs_decoupled", "svs-decoupled", "4.9"),
        ("fig4_10_svs_decoupled_noise", "svs-decoupled", "4.10"),
    ):
        sc = scenario.load(name)
        assert sc.law == law and sc.meta["figure"] == fig
        assert all(sc.meta.get(k) for k in ("title", "thesis_outcome", "description"))
        assert (sc.noise.pixel == 1.0) == name.endswith("_noise")


def test_least_squares_matches_lstsq_and_zeroes_singular_runs():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(9, 6, 3))
    b = rng.normal(size=(9, 6))
    singular = np.array([0, 1, 0, 0, 1, 1, 0, 0, 0], bool)
    x = svs.least_squares(A, b, singular)
    for i in range(9):
        want = np.zeros(3) if singular[i] else np.linalg.lstsq(A[i], b[i], rcond=None)[0]
        np.testing.assert_allclose(x[i], want, atol=1e-12)
    np.testing.assert_array_equal(svs.least_squares(A, b, np.ones(9, bool)), 0.0)


# --- beyond the thesis: orientation through the horizontal, masking ---------------------------
def _about_optical_axis(sc, angles_deg):
    """Object poses for the rig turned about the optical axis through the object's centroid."""
    Rd, td = se3.split(sc.T_rig_obj_desired)
    c = Rd @ sc.object.segments.reshape(-1, 3).mean(0) + td
    out = []
    for a in angles_deg:
        R = so3.from_rotvec_deg([0.0, 0.0, a])
        out.append(se3.inverse(se3.make(R, c - R @ c)) @ sc.T_rig_obj_desired)
    return np.stack(out)


@given(segments_in_front(n=3), st.integers(0, 7))
def test_target_orientation_is_the_sign_rule_on_the_state_vectors(seg, flips):
    """align_orientation flips (s_Ω, s_V) together to v·v_ref ≥ 0, and gives the same state
    whatever the orientation the constraints chose."""
    g = svs.geometry(THESIS)
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    so, sv, ok = _state(THESIS, v, w, g)
    if not ok.all():
        return
    k = np.array([(-1.0) ** ((flips >> i) & 1) for i in range(3)])[:, None]
    a_o, a_v = svs.align_orientation(k * so, k * sv, so, g)
    np.testing.assert_allclose(a_o, so, atol=0)
    np.testing.assert_allclose(a_v, sv, atol=0)
    va, wa = svs.lines_from_state(a_o, a_v, g)
    vr, _ = svs.lines_from_state(so, sv, g)
    assert np.all(np.sum(va * vr, axis=1) > 0)
    # the aligned state is still the Plücker line (with the reference's orientation)
    np.testing.assert_allclose(np.abs(np.sum(va * v, axis=1)), 1.0, atol=1e-9)


@pytest.mark.parametrize("law", ["svs-decoupled", "svs-sequential"])
def test_a_line_through_the_horizontal_keeps_its_orientation(law):
    """Starts turned 35–45° about the optical axis, where one line's image passes through the
    horizontal: with the thesis's orientation the state vector flips and the first command
    loses the object; oriented like the target, the law reaches the goal (as pbvs-euclidean)."""
    base = scenario.load("fig3_4_euclidean", [f'law="{law}"', "law_options={}", "iterations=400"])
    T0 = _about_optical_axis(base, [35.0, 40.0, 45.0])
    thesis = scenario.load("fig3_4_euclidean", [f'law="{law}"', 'law_options={orientation="thesis", mask_conditioning=0.0}'])
    r = engine.simulate(thesis, T0, record=False)
    assert list(r.status) == ["feature_lost"] * 3 and np.all(r.iterations <= 1)
    r = engine.simulate(base, T0, record=False)
    assert list(r.status) == ["converged"] * 3 and r.reached_goal.all()
    assert np.all(r.final_rotation_error_deg < 1e-4) and np.all(r.final_translation_error_m < 1e-6)


def test_masked_line_leaves_a_minimum_norm_translation():
    """svs-decoupled with one of three lines masked: not singular, V in the span the other two
    observe (orthogonal to the null direction of their rows −u_i), the masked line's task NaN."""
    v, w = _three_lines()
    law = SVSDecoupled(_target(v, w), THESIS, Gains(), {"mask_conditioning": 0.05})
    T = se3.inverse(se3.make(so3.from_rotvec_deg([3.0, -2.0, 4.0]), [0.02, -0.01, 0.03]))
    vm, wm = lines.transform(T[:3, :3], T[:3, 3], v, w)
    obs = _observation(vm, wm)
    out, _ = law.step(obs, {})
    assert not out.singular[0]
    so, sv, ok, cond = svs.state_vectors(obs.l_left[0], obs.l_right[0], law.geom, return_conditioning=True)
    law2 = SVSDecoupled(_target(v, w), THESIS, Gains(), {"mask_conditioning": float(np.sort(cond)[0]) * 1.0001})
    out2, _ = law2.step(obs, {})
    assert not out2.singular[0] and np.isnan(out2.task[0, 9 + int(np.argmin(cond))])
    masked = int(np.argmin(cond))
    keep = [i for i in range(3) if i != masked]
    u = np.cross(vm, wm)[keep]
    null = np.cross(u[0], u[1])
    assert abs(out2.twist[0, :3] @ null) < 1e-9 * np.linalg.norm(null) * max(np.linalg.norm(out2.twist[0, :3]), 1e-12)
    assert np.linalg.norm(out2.twist[0, :3]) > 0


def test_robust_options_are_checked():
    v, w = _three_lines()
    for Law in (SVSSequential, SVSDecoupled):
        with pytest.raises(ConfigError, match="orientation"):
            Law(_target(v, w), THESIS, Gains(), {"orientation": "sideways"})
        with pytest.raises(ConfigError, match="mask_conditioning"):
            Law(_target(v, w), THESIS, Gains(), {"mask_conditioning": 1.5})
