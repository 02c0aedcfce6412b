"""One-line laws one-line-3r1t (§3.5.1) and one-line-2r2t (§3.5.4–3.5.5).

A line fixes 4 of the rig's 6 DOF, so success is judged on the line itself: the object line
transformed with the true final rig pose must equal the desired line (direction and moment
errors < 1e-6). These laws declare ``goal = "lines"``: the simulator's ``reached_goal`` checks
the ground-truth line, and the 6-DOF rig pose stays free along the 2 unobservable DOF."""

import numpy as np
import pytest

from stereovs.geometry import plucker as lines
from stereovs.control import registry
from stereovs.control.base import Gains, Observation, Target
from stereovs.control.one_line_2r2t import OneLine2R2T
from stereovs.control.one_line_3r1t import OneLine3R1T
from stereovs.errors import ConfigError
from stereovs.geometry import se3
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import engine, scenario
from tests.helpers import rig_displacement as _rig_displacement, starts as _starts

LAM = 0.15
STARTS_3R1T = ([[0, 0, 35], [0, 0, 35], [-10, -20, -10], [-10, -20, -10]],
               [[-0.03, 0.02, 0.1], [0.03, 0.0, 0.15], [0.0, 0.0, 0.2], [-0.02, -0.03, 0.3]])
STARTS_2R2T = ([[0, 0, 35], [-10, -20, -10], [-10, -20, -10], [0, 0, 35]],
               [[-0.03, 0.02, 0.1], [0.0, 0.0, 0.2], [-0.02, -0.03, 0.3], [0.02, -0.02, 0.25]])


def _line(sc, T_rig_obj):
    """The object's line in the rig frame for object poses ``T_rig_obj (..., 4, 4)``."""
    seg = sc.object.segments
    v, w = lines.from_points(seg[0, 0], seg[0, 1])
    R, t = T_rig_obj[..., :3, :3], T_rig_obj[..., :3, 3]
    return lines.transform(R, t, v, w)


def line_errors(sc, T_obj_rig):
    """Ground-truth ``(|v − v*|, |w − w*|)`` of the line for rig poses ``T_obj_rig (B, 4, 4)``."""
    v, w = _line(sc, se3.inverse(T_obj_rig))
    vd, wd = _line(sc, sc.T_rig_obj_desired)
    s = np.where(np.sum(v * vd, axis=-1) < 0, -1.0, 1.0)[..., None]
    return np.linalg.norm(s * v - vd, axis=-1), np.linalg.norm(s * w - wd, axis=-1)


def _final_T(res):
    """True rig pose at each run's last measurement."""
    H = res.history["T_obj_rig"]
    return H[res.iterations, np.arange(H.shape[1])]


def _obs(v, w):
    v = np.asarray(v, float).reshape(-1, 1, 3)
    w = np.asarray(w, float).reshape(-1, 1, 3)
    B = v.shape[0]
    z = np.zeros((B, 1, 3))
    return Observation(v, w, np.ones((B, 1), bool), np.ones((B, 1)), z, z)


def _target(v, w):
    v = np.asarray(v, float).reshape(1, 3)
    w = np.asarray(w, float).reshape(1, 3)
    return Target(v, w, np.zeros((1, 3)), np.zeros((1, 3)))


def _moved(v, w, twist, h):
    Ti = se3.inverse(se3.exp(h * np.asarray(twist, float)))
    return lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)


@pytest.fixture(scope="module")
def sc3():
    return scenario.load("fig3_16_one_line_3r1t")


@pytest.fixture(scope="module")
def sc2():
    return scenario.load("fig3_20_one_line_2r2t")


def test_registered_for_one_line():
    for name, cls in (("one-line-3r1t", OneLine3R1T), ("one-line-2r2t", OneLine2R2T)):
        assert registry.get(name) is cls and cls.min_lines == cls.max_lines == 1
    with pytest.raises(ConfigError):
        scenario.load("two_lines_plucker", ['law="one-line-3r1t"', "law_options={}"])
    v, w = lines.from_points([0, 0, 1.0], [0.1, 0.2, 1.0])
    with pytest.raises(ConfigError, match="phase_tolerance"):
        OneLine2R2T(_target(v, w), StereoRig.thesis(), options={"phase_tolerance": -1.0})


# --- signs and the kinematic claims, by finite differences ------------------------------------
def test_3r1t_translation_sign_and_the_vanishing_w_hat_term():
    """ḋ = −(v × ŵ)·V, so V = +λ(d − d*)u gives ḋ = −λ(d − d*) (the printed −λ(d − d*)u would
    double the error rate's sign); and with this V, V × v = λ(d − d*)ŵ: the V term of ŵ̇
    vanishes (thesis: w_nᵀu = 0), while a generic V moves ŵ."""
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(20):
        v, w = lines.from_point_direction(rng.normal(size=3) * 0.3 + [0, 0, 1], rng.normal(size=3))
        vd, wd = lines.from_point_direction(rng.normal(size=3) * 0.3 + [0, 0, 1], rng.normal(size=3))
        law = OneLine3R1T(_target(vd, wd), StereoRig.thesis(), Gains(LAM, LAM))
        out, _ = law.step(_obs(v, w), {})
        V = out.twist[0, :3]
        d, dd = np.linalg.norm(w), np.linalg.norm(wd)
        np.testing.assert_allclose(V @ v, 0.0, atol=1e-15)  # no motion along the line
        tw = np.r_[V, 0, 0, 0]
        _, wp = _moved(v, w, tw, h)
        _, wm = _moved(v, w, tw, -h)
        d_rate = (np.linalg.norm(wp) - np.linalg.norm(wm)) / (2 * h)
        np.testing.assert_allclose(d_rate, -LAM * (d - dd), atol=1e-8)
        wn_rate = (wp / np.linalg.norm(wp) - wm / np.linalg.norm(wm)) / (2 * h)
        assert np.abs(wn_rate).max() < 1e-8
        # a generic translation does move ŵ
        G = rng.normal(size=3) * np.linalg.norm(V)
        gp, gm = _moved(v, w, np.r_[G, 0, 0, 0], h)[1], _moved(v, w, np.r_[G, 0, 0, 0], -h)[1]
        assert np.linalg.norm((gp / np.linalg.norm(gp) - gm / np.linalg.norm(gm)) / (2 * h)) > 1e-4


def test_3r1t_w_hat_term_vanishes_along_the_closed_loop(sc3):
    res = engine.simulate(sc3)
    h = 1e-6
    for k in (0, 3, 10, 30):
        v, w = _line(sc3, se3.inverse(res.history["T_obj_rig"][k, 0]))
        V = res.history["twist"][k, 0, :3]
        assert np.linalg.norm(V) > 0
        _, wp = _moved(v, w, np.r_[V, 0, 0, 0], h)
        _, wm = _moved(v, w, np.r_[V, 0, 0, 0], -h)
        assert np.abs((wp / np.linalg.norm(wp) - wm / np.linalg.norm(wm)) / (2 * h)).max() < 1e-8


def test_3r1t_rotation_task_rate():
    """ė_Ω = H_Ω Ω with H_Ω = [[v]×; [ŵ]×] (our sign; the thesis prints −[v]×, −[w_n]×)."""
    v, w = lines.from_points([-0.05, -0.1, 1.2], [0.06, 0.1, 1.3])
    vd, wd = lines.from_points([-0.05, -0.1, 1.0], [0.05, 0.12, 1.05])
    law = OneLine3R1T(_target(vd, wd), StereoRig.thesis(), Gains(LAM, LAM))
    out, _ = law.step(_obs(v, w), {})
    h = 1e-6
    outp, _ = law.step(_obs(*_moved(v, w, out.twist[0], h)), {})
    outm, _ = law.step(_obs(*_moved(v, w, out.twist[0], -h)), {})
    de = (outp.task[0] - outm.task[0]) / (2 * h)
    W = out.twist[0, 3:]
    wn = w / np.linalg.norm(w)
    np.testing.assert_allclose(de[1:], np.r_[np.cross(v, W), np.cross(wn, W)], atol=1e-7)
    np.testing.assert_allclose(de[0], -LAM * out.task[0, 0], atol=1e-8)
    assert de[1:] @ out.task[0, 1:] < 0


def test_2r2t_signs():
    """Ω = −λ v × v* gives v̇ = λ(v* − (v·v*)v) (v·v* grows); at v = v*,
    V = +λ v × (w − w*) gives ẇ = −λ(w − w*) exactly. The printed signs do the opposite."""
    v, w = lines.from_points([-0.05, -0.1, 1.2], [0.06, 0.1, 1.3])
    vd, wd = lines.from_points([-0.05, -0.1, 1.0], [0.05, 0.12, 1.05])
    law = OneLine2R2T(_target(vd, wd), StereoRig.thesis(), Gains(LAM, LAM), {"phase_tolerance": 0.0, "phase_patience": 0})
    out, st = law.step(_obs(v, w), law.initial_state(1))
    assert st["phase"][0] == 1 and np.all(out.twist[0, :3] == 0)  # phase 1: rotation only
    h = 1e-6
    vp, _ = _moved(v, w, out.twist[0], h)
    vm, _ = _moved(v, w, out.twist[0], -h)
    np.testing.assert_allclose((vp - vm) / (2 * h), LAM * (vd - (v @ vd) * v), atol=1e-8)
    np.testing.assert_allclose(out.twist[0, 3:] @ v, 0.0, atol=1e-16)
    # translation at v = v*: a line parallel to the desired one
    w2 = np.cross([0.04, -0.03, 1.25], vd)
    law = OneLine2R2T(_target(vd, wd), StereoRig.thesis(), Gains(LAM, LAM))
    out, st = law.step(_obs(vd, w2), law.initial_state(1))
    assert st["phase"][0] == 2  # ‖v − v*‖ = 0 ≤ tolerance: phase 2 at once
    np.testing.assert_allclose(out.twist[0, 3:], 0.0, atol=1e-16)
    _, wp = _moved(vd, w2, out.twist[0], h)
    _, wm = _moved(vd, w2, out.twist[0], -h)
    np.testing.assert_allclose((wp - wm) / (2 * h), -LAM * (w2 - wd), atol=1e-8)


# --- closed loop ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name, starts", [("fig3_16_one_line_3r1t", STARTS_3R1T), ("fig3_20_one_line_2r2t", STARTS_2R2T)])
def test_the_line_converges_to_its_desired_coordinates_from_several_starts(name, starts):
    sc = scenario.load(name)
    res = engine.simulate(sc, T_rig_obj_initial=_starts(sc, *starts))
    assert list(res.status) == ["converged"] * 4
    ev, ew = line_errors(sc, _final_T(res))
    assert np.all(ev < 1e-6) and np.all(ew < 1e-6)
    # reached_goal judges the line (goal = "lines"); the two unobservable DOF are left free,
    # so the 6-DOF rig pose is (in general) not the desired one
    assert res.reached_goal.all()
    assert np.max(res.final_translation_error_m) > 1e-3


def test_3r1t_exponential_decrease_and_decoupling(sc3):
    res = engine.simulate(sc3)
    assert res.status[0] == "converged" and res.reached_goal[0] and res.final_translation_error_m[0] > 1e-3
    ev, ew = line_errors(sc3, _final_T(res))
    assert ev[0] < 1e-9 and ew[0] < 1e-9
    tr = res.history["translation_task_norm"][:80, 0]
    rot = res.history["rotation_task_norm"][:80, 0]
    np.testing.assert_allclose(tr[1:] / tr[:-1], 0.85, atol=3e-3)  # ḋ = −λ(d − d*), 1-D
    assert np.all(rot[1:] < rot[:-1])
    np.testing.assert_allclose(rot[31:] / rot[30:-1], 0.85, atol=1e-3)
    # pure translation along u* (toward the line): v, ŵ unchanged, Ω = 0 throughout
    vd, wd = _line(sc3, sc3.T_rig_obj_desired)
    u = np.cross(vd, wd / np.linalg.norm(wd))
    r = engine.simulate(sc3, T_rig_obj_initial=_rig_displacement(sc3, [0, 0, 0], -0.2 * u))
    assert r.status[0] == "converged" and np.abs(r.history["twist"][:, 0, 3:]).max() < 1e-12
    assert r.reached_goal[0]  # the only error was observable
    # pure rotation about the rig origin: d = d*, V = 0 throughout
    r = engine.simulate(sc3, T_rig_obj_initial=_rig_displacement(sc3, [2.0, -3.0, 1.5], [0, 0, 0]))
    assert r.status[0] == "converged" and np.abs(r.history["twist"][:, 0, :3]).max() < 1e-12
    ev, ew = line_errors(sc3, _final_T(r))
    assert ev[0] < 1e-6 and ew[0] < 1e-6


def test_2r2t_runs_in_two_phases(sc2):
    res = engine.simulate(sc2)
    assert res.status[0] == "converged" and res.reached_goal[0] and res.final_translation_error_m[0] > 1e-3
    ev, ew = line_errors(sc2, _final_T(res))
    assert ev[0] < 1e-9 and ew[0] < 1e-9
    V = np.linalg.norm(res.history["twist"][:, 0, :3], axis=1)
    rot = res.history["rotation_task_norm"][:, 0]
    tr = res.history["translation_task_norm"][:, 0]
    k = int(np.argmax(V > 0))  # first iteration of phase 2
    assert k > 10 and np.all(V[:k] == 0) and np.all(V[k:res.iterations[0]] > 0)
    assert rot[k] <= 1e-3 < rot[k - 1]  # the switch rule
    np.testing.assert_allclose(rot[1:k] / rot[: k - 1], 0.85, atol=2e-2)  # phase 1 (→ 1 − λ near v*)
    np.testing.assert_allclose(tr[k + 11:k + 60] / tr[k + 10:k + 59], 0.85, atol=2e-3)  # phase 2
    assert np.all(rot[k + 1:k + 60] < rot[k:k + 59])  # the rotation law stays on in phase 2


def test_2r2t_options_and_per_run_phase_state(sc2):
    # rotation off in phase 2: the residual rotation of the switch (≤ phase_tolerance) stays
    sc = scenario.load("fig3_20_one_line_2r2t", ["law_options.rotation_in_phase2=false"])
    res = engine.simulate(sc)
    ev, _ = line_errors(sc, _final_T(res))
    assert 1e-5 < ev[0] <= 1e-3
    # a batch: a pure-translation start is in phase 2 at once, the other run rotates first
    T0 = np.concatenate([_rig_displacement(sc2, [0, 0, 0], [0.03, -0.02, -0.1]), sc2.T_rig_obj_initial[None]])
    res = engine.simulate(sc2, T_rig_obj_initial=T0)
    V0 = res.history["twist"][0, :, :3]
    assert np.linalg.norm(V0[0]) > 0 and np.all(V0[1] == 0)
    assert np.abs(res.history["twist"][:, 0, 3:]).max() < 1e-12  # v = v* throughout: Ω = 0
    assert list(res.status) == ["converged"] * 2
    ev, ew = line_errors(sc2, _final_T(res))
    assert np.all(ev < 1e-6) and np.all(ew < 1e-6)


def test_2r2t_stall_rule_starts_phase_2_under_noise():
    """With noise ‖v − v*‖ never reaches a tight tolerance; the stall rule still ends phase 1."""
    sc = scenario.load("fig3_21_one_line_2r2t_noise", ["law_options.phase_tolerance=0.0", "iterations=200"])
    res = engine.simulate(sc)
    V = np.linalg.norm(res.history["twist"][:, 0, :3], axis=1)
    assert V.max() > 0
    sc = scenario.load("fig3_21_one_line_2r2t_noise", ["law_options.phase_tolerance=0.0", "law_options.phase_patience=0", "iterations=120"])
    res = engine.simulate(sc)
    assert np.all(res.history["twist"][:, 0, :3] == 0)  # without it: stuck in phase 1


@pytest.mark.parametrize("name", ["fig3_17_one_line_3r1t_noise", "fig3_21_one_line_2r2t_noise"])
def test_noise_stays_bounded(name):
    sc = scenario.load(name)
    res = engine.simulate(sc)
    assert res.status[0] == "converged" and res.iterations[0] >= 200
    ev, ew = line_errors(sc, res.history["T_obj_rig"][-100:, 0])
    # ~1e-3 in direction (0.06°) and a few 1e-4 m in moment; the thesis reports ~0.5° and ~1 cm
    assert ev.max() < 5e-3 and ew.max() < 2e-3


def test_3r1t_line_through_the_rig_origin_is_singular():
    v, w = lines.from_points([0, 0, 1.0], [0.1, 0.2, 1.0])
    law = OneLine3R1T(_target(v, w), StereoRig.thesis())
    out, _ = law.step(_obs(v, np.zeros(3)), {})
    assert out.singular[0] and np.all(out.twist == 0)
    out, _ = law.step(_obs(v, w), {})
    assert not out.singular[0]


@pytest.mark.parametrize("name", ["fig3_16_one_line_3r1t", "fig3_17_one_line_3r1t_noise", "fig3_20_one_line_2r2t", "fig3_21_one_line_2r2t_noise"])
def test_scenarios_run_to_their_expected_outcome(name):
    sc = scenario.load(name)
    assert sc.meta["figure"] and sc.meta["thesis_outcome"] and "reached_goal" in sc.meta["description"]
    res = engine.simulate(sc)
    assert res.status[0] == "converged"
    assert res.reached_goal[0]  # the line reached its goal (goal = "lines")
    assert res.final_line_direction_error[0] == pytest.approx(line_errors(sc, _final_T(res))[0][0], abs=1e-12)
    ev, ew = line_errors(sc, _final_T(res))
    tol = 5e-3 if sc.noise.pixel > 0 else 1e-6
    assert ev[0] < tol and ew[0] < tol
