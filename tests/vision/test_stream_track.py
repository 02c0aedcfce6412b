"""Servoing on stereo streams: association without correspondence, tracking, recovery, laws, outputs,
the robot behind the safety layer and SIGINT (vision.stream_associate / stream_track / stream_run,
``stereovs track``). Accuracy is checked against the ground truth of generated recordings
(:mod:`stereovs.vision.recording`) and of the sequences of ``stream_sequences``."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from stereovs.cli.main import main
from stereovs.control import registry
from stereovs.errors import ConfigError
from stereovs.geometry import plucker, se3, so3
from stereovs.robot import SafetyConfig, SafetyLayer, SimulatedArm, viper650
from stereovs.vision import recording
from stereovs.vision.sources import StereoFrame
from stereovs.vision.stream_associate import associate_lines
from stereovs.vision.stream_pose import jacobian, refine_pose, residuals
from stereovs.robot.stream_link import RobotLink
from stereovs.vision.stream_run import run_stream
from stereovs.vision.stream_track import StreamSettings, StreamTracker
from stereovs.vision.teach import teach
from tests.vision import stream_sequences as ss

# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
CONFIGS = {
    "clean": dict(),
    "noise": dict(noise_sigma=2.0),
    "texture": dict(texture=True, noise_sigma=1.0),
    "lighting": dict(gain_end=0.6, noise_sigma=1.0),
    "motion_blur": dict(motion_blur_substeps=5, blur_sigma=0.5, noise_sigma=1.0),
    "occlusion": dict(occluded_line=1, occluded_frames=(10, 11, 12, 13), noise_sigma=1.0),
    "dropped_corrupt": dict(dropped_frame=9, corrupt_frame=20, noise_sigma=1.0),
}
_CACHE: dict = {}


def rec_of(name):
    if name not in _CACHE:
        cfg = recording.RecordingConfig.disturbed() if name == "disturbed" else recording.RecordingConfig(**CONFIGS[name])
        _CACHE[name] = recording.generate(cfg)
    return _CACHE[name]


def frames_of(rec):
    """The recording's frames as a source yields them (the dropped/corrupt ones flagged)."""
    cfg = rec.truth.config
    out = []
    for k in range(cfg.n_frames):
        t = k / cfg.fps
        if k == cfg.dropped_frame:
            out.append(StereoFrame(k, t, None, rec.right[k], f"left/{k:06d}.png: image missing (dropped frame)"))
        elif k == cfg.corrupt_frame:
            out.append(StereoFrame(k, t, rec.left[k], None, f"right/{k:06d}.png: cannot decode the image"))
        else:
            out.append(StereoFrame(k, t, rec.left[k], rec.right[k]))
    return out


def taught(rec):
    return teach([StereoFrame(i, i / 30, l, r) for i, (l, r) in enumerate(zip(rec.taught_left, rec.taught_right))],
                 rec.truth.rig)


def errors(results, truth_T):
    """(rotation deg, translation mm) of the estimated T_desired_current per frame (NaN where none)."""
    out = np.full((len(results), 2), np.nan)
    for k, (r, T) in enumerate(zip(results, truth_T)):
        if r.T_des_cur is not None:
            a, b = se3.pose_errors(r.T_des_cur, T)
            out[k] = np.degrees(a), b * 1e3
    return out


def run_rec(name, law="pbvs-euclidean"):
    key = (name, law)
    if key not in _CACHE:
        rec = rec_of(name)
        eng = StreamTracker(rec.truth.rig, taught(rec), StreamSettings(law=law))
        _CACHE[key] = [eng.process(f) for f in frames_of(rec)]
    return _CACHE[key]


def _lines_seen_from(T_des_cur, v, w):
    R, t = T_des_cur[:3, :3], T_des_cur[:3, 3]
    return plucker.inverse_transform(R, t, v, w)


# --------------------------------------------------------------------------------------------
# association without correspondence
# --------------------------------------------------------------------------------------------
TRIANGLE = ss.OBJECT.transformed(T=ss.T_DES_OBJ).edges
V_T, W_T = plucker.from_points(TRIANGLE[:, 0], TRIANGLE[:, 1])
CENTRE = TRIANGLE.reshape(-1, 3).mean(0)


def _rotation_about_centre(rotvec_deg, shift=(0, 0, 0)):
    """``T_des_cur`` of a rig turned by ``rotvec_deg`` about the triangle's centre (and shifted)."""
    R = so3.exp(np.radians(rotvec_deg))
    t = CENTRE - R @ CENTRE + np.asarray(shift, float)
    return se3.make(R, t)


@pytest.mark.parametrize("rot", [(0, 0, 30), (0, 0, -30), (0, 0, 35), (10, -20, 25), (0, 0, 0)])
def test_association_is_not_fooled_by_the_symmetric_triangle(rot):
    T = _rotation_about_centre(rot, (0.05, -0.03, 0.1))
    v, w = _lines_seen_from(T, V_T, W_T)
    perm, sign = np.array([2, 0, 1]), np.array([1.0, -1.0, -1.0])
    clutter_v, clutter_w = plucker.from_points(np.array([[0.4, 0.2, 1.5], [-0.3, -0.1, 1.2]]),
                                               np.array([[0.1, -0.2, 1.6], [-0.1, 0.2, 1.1]]))
    vo = np.vstack([v[perm] * sign[:, None], clutter_v])
    wo = np.vstack([w[perm] * sign[:, None], clutter_w])
    a = associate_lines(V_T, W_T, vo, wo, centre=CENTRE)
    inv = np.argsort(perm)
    assert a.valid and a.n_matched == 3
    assert np.array_equal(a.target_to_obs, inv) and np.array_equal(a.sign, sign[inv])
    assert np.allclose(a.T_des_cur, T, atol=1e-9)
    if rot[2] != 0:
        # directions alone are ambiguous: an equilateral triangle's edge directions are the same
        # after a further 60° turn in its plane, whose assignment costs a whole line more
        assert a.runner_up_score >= a.score + 0.99


def test_directions_alone_admit_a_wrong_assignment_which_the_moments_reject():
    T = _rotation_about_centre((0, 0, 30))
    v, w = _lines_seen_from(T, V_T, W_T)
    n = np.cross(V_T[0], V_T[1])
    n /= np.linalg.norm(n)
    R_wrong = so3.exp(np.radians(-60.0) * n) @ T[:3, :3]  # 30° the other way: directions match, edges do not
    vd = v @ R_wrong.T
    c = np.abs(vd @ V_T.T)
    assert np.allclose(c.max(axis=1), 1.0, atol=1e-9)  # every direction matches a taught one
    wrong = np.argmax(c, axis=1)
    a = associate_lines(V_T, W_T, v, w, centre=CENTRE)
    assert not np.array_equal(wrong, np.arange(3)) and np.array_equal(a.target_to_obs, np.arange(3))


def test_association_respects_the_motion_gate():
    for rot, shift in (((0, 0, 50), (0, 0, 0)), ((0, 0, 10), (0.35, 0, 0))):
        v, w = _lines_seen_from(_rotation_about_centre(rot, shift), V_T, W_T)
        a = associate_lines(V_T, W_T, v, w, centre=CENTRE)
        assert not a.valid and a.n_matched < 3
    v, w = _lines_seen_from(_rotation_about_centre((0, 0, 50)), V_T, W_T)
    assert associate_lines(V_T, W_T, v, w, centre=CENTRE, max_rotation_deg=55.0).valid
    empty = associate_lines(V_T, W_T, v[:1], w[:1], centre=CENTRE)
    assert not empty.valid and np.all(empty.target_to_obs == -1)


@settings(max_examples=25, deadline=None)
@given(rx=st.floats(-25, 25), ry=st.floats(-25, 25), rz=st.floats(-35, 35), tx=st.floats(-0.1, 0.1),
       ty=st.floats(-0.1, 0.1), tz=st.floats(-0.15, 0.15), seed=st.integers(0, 1000))
def test_association_recovers_any_pose_inside_the_gate(rx, ry, rz, tx, ty, tz, seed):
    rng = np.random.default_rng(seed)
    rot = np.array([rx, ry, rz])
    rot *= min(1.0, 38.0 / max(np.linalg.norm(rot), 1e-9))  # inside the 40° gate
    T = _rotation_about_centre(rot, (tx, ty, tz))
    v, w = _lines_seen_from(T, V_T, W_T)
    perm = rng.permutation(3)
    sign = rng.choice([-1.0, 1.0], 3)
    a = associate_lines(V_T, W_T, v[perm] * sign[:, None], w[perm] * sign[:, None], centre=CENTRE)
    assert a.valid and np.array_equal(a.target_to_obs, np.argsort(perm))
    assert np.allclose(a.T_des_cur, T, atol=1e-8)


def test_image_pose_jacobian_matches_finite_differences_and_refine_matches_pose_refine():
    from stereovs.geometry import pose_refine
    from stereovs.geometry.image_lines import ImageLineFit

    rng = np.random.default_rng(3)
    T = se3.exp(np.array([0.05, -0.02, 0.1, 0.1, -0.05, 0.2]))
    v, w = _lines_seen_from(T, V_T, W_T)
    fits = []
    for cam in ss.RIG.cameras:
        l = cam.project_lines(v, w)
        d = np.stack([l[:, 1], -l[:, 0]], -1)
        c = -l[:, :2] * l[:, 2:3] + d * rng.normal(size=(3, 1)) * 20 + l[:, :2] * rng.normal(size=(3, 1)) * 0.3
        fits.append(ImageLineFit(l, c, d, np.full(3, 50.0), np.full(3, 100.0), np.full(3, 0.1)))
    J = jacobian(T, V_T, W_T, ss.RIG, *fits)
    h = 1e-6
    Jn = np.stack([(residuals(T @ se3.exp(h * e), V_T, W_T, ss.RIG, *fits)
                    - residuals(T @ se3.exp(-h * e), V_T, W_T, ss.RIG, *fits)) / (2 * h) for e in np.eye(6)], -1)
    assert np.abs(J - Jn).max() <= 1e-6 * np.abs(J).max()
    T0 = T @ se3.exp(np.array([0.002, 0.001, -0.003, 0.002, 0.001, -0.002]))
    Tg, rms, used = refine_pose(T0, V_T, W_T, ss.RIG, *fits, iterations=10)
    ref = pose_refine.refine(T0[:3, :3], T0[:3, 3], V_T, W_T, ss.RIG, *fits, max_iterations=60)
    a, b = se3.pose_errors(Tg, se3.make(ref.R, ref.t))
    assert a < 1e-7 and b < 1e-7 and abs(rms - float(ref.rms_px)) < 1e-7 and used >= 1


# --------------------------------------------------------------------------------------------
# accuracy against the ground truth, per disturbance
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CONFIGS))
def test_tracking_accuracy_against_ground_truth(name):
    rec = rec_of(name)
    res = run_rec(name)
    truth = rec.truth
    status = np.array([r.status for r in res])
    flagged = truth.flagged
    assert np.all(status[flagged] == "skipped") and np.all(status[~flagged] == "tracking"), status
    assert all(np.all(r.twist == 0) for r in np.array(res)[flagged])
    e = errors(res, truth.T_desired_current)[~flagged]
    med, worst = np.median(e, 0), e.max(0)
    assert med[0] <= 0.1 and med[1] <= 3.0, (name, med)
    assert worst[0] <= 0.5 and worst[1] <= 10.0, (name, worst)
    if flagged.any():  # the frame after a flagged one is as good as the others
        nxt = np.flatnonzero(flagged) + 1
        en = errors(res, truth.T_desired_current)[nxt]
        assert np.all(en[:, 0] <= worst[0]) and np.all(en[:, 1] <= worst[1])
    if name == "occlusion":  # the hidden edge is dropped while hidden, never a wrong pose
        n = np.array([r.n_lines for r in res])
        assert np.all(n[truth.occluded.any(1)] >= 2) and np.all(n[~truth.occluded.any(1)] == 3)


def test_all_disturbances_at_once():
    rec = rec_of("disturbed")
    res = run_rec("disturbed")
    flagged = rec.truth.flagged
    assert [r.status for r in res] == ["skipped" if f else "tracking" for f in flagged]
    e = errors(res, rec.truth.T_desired_current)[~flagged]
    # texture, gain 1 → 0.7, σ 2, motion blur, an occluded edge together: within the minimum
    assert e.max(0)[0] <= 0.5 and e.max(0)[1] <= 10.0
    assert np.median(e, 0)[0] <= 0.1 and np.median(e, 0)[1] <= 3.0


@pytest.mark.parametrize("name", ["noise", "disturbed"])
def test_the_screw_reduces_the_true_error(name):
    rec = rec_of(name)
    res = run_rec(name)
    h = 0.1  # s: the screw applied for a short time
    checked = 0
    for r, T in zip(res, rec.truth.T_desired_current):
        theta = np.degrees(so3.angle(T[:3, :3]))
        if theta <= 1.0 or r.status == "skipped":
            continue
        T_next = T @ se3.exp(r.twist * h)
        assert np.degrees(so3.angle(T_next[:3, :3])) < theta
        assert np.linalg.norm(T_next[:3, 3]) < np.linalg.norm(T[:3, 3])
        checked += 1
    assert checked >= 20


def test_the_pose_law_screw_is_the_pbvs_law_of_the_reported_pose():
    """The law uses the frame's own pose (``FrameResult.T_des_cur``, the one in frames.csv) instead
    of estimating it again: V_mid = −λ Rᵀ t_mid, Ω = −λ θu(R) in the frame midway between the
    optical centres (T_mid = [R, R c + t − c]), moved to the rig frame, V = V_mid + c × Ω."""
    rec = rec_of("clean")
    rig = rec.truth.rig
    lam = 0.4
    eng = StreamTracker(rig, taught(rec), StreamSettings(law="pbvs-euclidean", gain=lam))
    c = 0.5 * (rig.left.center + rig.right.center)
    checked = 0
    for f in frames_of(rec)[:12]:
        r = eng.process(f)
        if r.status not in ("tracking", "recovered"):
            continue
        R, t = r.T_des_cur[:3, :3], r.T_des_cur[:3, 3]
        t_mid = R @ c + t - c
        W = -lam * so3.log(R)
        V = -lam * R.T @ t_mid + np.cross(c, W)
        np.testing.assert_allclose(r.twist, np.concatenate([V, W]), atol=1e-12)
        checked += 1
    assert checked >= 10


RIGID_LAWS = [n for n in registry.names() if not registry.get(n).articulated]


@pytest.mark.parametrize("law", RIGID_LAWS)
def test_every_rigid_law_runs_on_the_tracked_lines(law):
    rec = rec_of("clean")
    eng = StreamTracker(rec.truth.rig, taught(rec), StreamSettings(law=law))
    frames = frames_of(rec)
    for f in frames[:3]:
        r = eng.process(f)
        assert r.status == "tracking" and np.all(np.isfinite(r.twist)) and not r.singular, (law, r.reason)
        assert np.linalg.norm(r.twist) > 0
    assert len(eng.law_lines) == min(3, registry.get(law).max_lines or 3)
    # the screw moves the rig towards the goal: the true error decreases over a short step
    T = rec.truth.T_desired_current[2]
    T_next = T @ se3.exp(r.twist * 0.05)
    before = np.degrees(so3.angle(T[:3, :3])) / 20 + np.linalg.norm(T[:3, 3]) / 0.2
    after = np.degrees(so3.angle(T_next[:3, :3])) / 20 + np.linalg.norm(T_next[:3, 3]) / 0.2
    if registry.get(law).goal == "pose":
        assert after < before, law


def test_articulated_laws_are_refused():
    rec = rec_of("clean")
    with pytest.raises(ConfigError, match="articulated"):
        StreamTracker(rec.truth.rig, taught(rec), StreamSettings(law="articulated"))
    with pytest.raises(ConfigError, match="unknown law"):
        StreamSettings(law="nope")
    with pytest.raises(ConfigError, match="search_radius_px"):
        StreamSettings(search_radius_px=0.5)


# --------------------------------------------------------------------------------------------
# loss and recovery, clutter, a rotated start
# --------------------------------------------------------------------------------------------
def test_lost_then_recovered_with_the_same_accuracy():
    tgt = teach(ss.desired_frames(3), ss.RIG)
    frames, poses = ss.sequence("none", n=20)
    blank = [StereoFrame(k, k / 30, np.full((400, 600), 30, np.uint8), np.full((400, 600), 30, np.uint8))
             for k in (8, 9, 10)]
    frames[8:11] = blank
    eng = StreamTracker(ss.RIG, tgt)
    res = [eng.process(f) for f in frames]
    status = [r.status for r in res]
    assert status[:8] == ["tracking"] * 8 and status[8:11] == ["lost"] * 3 and status[11] == "recovered"
    assert status[12:] == ["tracking"] * 8
    assert all(np.all(r.twist == 0) and r.T_des_cur is None for r in res[8:11])
    e = errors(res, poses)
    good = np.r_[0:8, 11:20]
    assert np.all(e[good, 0] < 0.2) and np.all(e[good, 1] < 4.0)
    assert "tracking lost" in res[8].reason


def test_clutter_and_a_rotated_start():
    tgt = teach(ss.desired_frames(3, disturbance="clutter"), ss.RIG)
    xi0 = np.concatenate([[0.03, -0.02, -0.1], np.radians([0.0, 0.0, 32.0])])
    frames, poses = ss.sequence("clutter", n=12, xi0=xi0)
    eng = StreamTracker(ss.RIG, tgt)
    res = [eng.process(f) for f in frames]
    assert all(r.status == "tracking" for r in res)
    e = errors(res, poses)
    assert np.all(e[:, 0] < 0.2) and np.all(e[:, 1] < 4.0), e


# --------------------------------------------------------------------------------------------
# the robot behind the safety layer
# --------------------------------------------------------------------------------------------
def test_robot_gets_the_safety_limited_screw_and_is_stopped_when_lost():
    tgt = teach(ss.desired_frames(3), ss.RIG)
    frames, _ = ss.sequence("none", n=30)
    frames = frames[:8]
    frames[4] = StereoFrame(4, 4 / 30, None, None, "dropped")
    arm = SimulatedArm(viper650(), np.radians([0.0, -80.0, 220.0, 0.0, 40.0, 0.0]), keep_records=False)
    q0 = arm.q
    safety = SafetyLayer(SafetyConfig(dt_s=1 / 30, min_features=2, min_quality=0.3, max_condition_number=None,
                                      max_linear_speed_m_s=0.005, watchdog_timeout_s=0.5), robot=arm.robot)
    link = RobotLink(arm, safety, name="sim")
    seen = []
    out = run_stream(frames, StreamTracker(ss.RIG, tgt, StreamSettings(gain=0.5)), robot=link,
                     on_frame=lambda f, r, d: seen.append((r.status, None if d is None else d.command, arm.command)))
    assert not out.interrupted and len(out.results) == 8
    assert [s[0] for s in seen] == ["tracking"] * 4 + ["skipped"] + ["tracking"] * 3
    for status, cmd, (mode, val) in seen:
        if status == "tracking":
            assert mode == "rig" and np.allclose(val, cmd) and np.linalg.norm(cmd[:3]) <= 0.005 + 1e-12
        else:
            assert cmd is None and mode == "joint" and np.all(val == 0)
    assert any(o == "speed_limited" for _, o, _ in link.log)
    assert not np.allclose(arm.q, q0) and link.stopped_reason == "end of stream"
    mode, val = arm.command
    assert mode == "joint" and np.all(val == 0)


def test_keyboard_interrupt_stops_the_robot_first():
    tgt = teach(ss.desired_frames(3), ss.RIG)
    frames, _ = ss.sequence("none", n=6)
    arm = SimulatedArm(viper650(), np.radians([0.0, -80.0, 220.0, 0.0, 40.0, 0.0]), keep_records=False)
    link = RobotLink(arm, SafetyLayer(SafetyConfig(dt_s=1 / 30, min_features=2, min_quality=0.3,
                                                   max_condition_number=None), robot=arm.robot))

    def source():
        yield from frames[:3]
        assert arm.command[0] == "rig"  # the robot is moving when the interrupt comes
        raise KeyboardInterrupt

    out = run_stream(source(), StreamTracker(ss.RIG, tgt), robot=link)
    assert out.interrupted and len(out.results) == 3 and "SIGINT" in out.error
    assert arm.command[0] == "joint" and np.all(arm.command[1] == 0) and link.stopped_reason == "interrupted"


# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    cfg = recording.RecordingConfig(n_frames=30, noise_sigma=1.0, dropped_frame=12, corrupt_frame=20)
    truth = recording.write_recording(d, cfg, formats=("folder", "bag"))
    assert main(["teach", str(d / "taught"), "--calib", str(d / "calibration.yaml"), "--out", str(d / "target.json")]) == 0
    return d, truth


def test_cli_track_writes_every_output(recorded, tmp_path):
    d, truth = recorded
    out = tmp_path / "out"
    assert main(["track", str(d), "--calib", str(d / "calibration.yaml"), "--target", str(d / "target.json"),
                 "--law", "pbvs-euclidean", "--out", str(out), "--robot", "sim-viper650"]) == 0
    rows = list(csv.DictReader((out / "frames.csv").open()))
    assert len(rows) == 30
    for col in ("frame", "time_s", "status", "n_lines", "vx", "vy", "vz", "wx_deg", "wy_deg", "wz_deg", "latency_ms",
                "tx_m", "ty_m", "tz_m", "rx_deg", "ry_deg", "rz_deg", "safety"):
        assert col in rows[0]
    assert [r["status"] for r in rows] == ["skipped" if f else "tracking" for f in truth.flagged]
    assert "dropped frame" in rows[12]["reason"] and rows[12]["tx_m"] == "" and float(rows[12]["vx"]) == 0
    for k in (0, 13, 29):  # the columns are the estimated T_desired_current
        T = truth.T_desired_current[k]
        t = np.array([float(rows[k][c]) for c in ("tx_m", "ty_m", "tz_m")])
        rv = np.radians([float(rows[k][c]) for c in ("rx_deg", "ry_deg", "rz_deg")])
        a, b = se3.pose_errors(se3.make(so3.exp(rv), t), T)
        assert np.degrees(a) < 0.1 and b < 3e-3
    text = (out / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    s = json.loads(text)
    assert s["frames"] == 30 and s["status_counts"]["skipped"] == 2 and s["status_counts"]["tracking"] == 28
    assert s["association"]["frame"] == 0 and s["association"]["n_matched"] == 3
    assert s["robot"]["stopped"] and s["robot"]["final_command"]["mode"] == "joint"
    assert s["latency_ms"]["median"] > 0
    for f in ("screw.png", "pose.png", "overlay.png"):
        assert (out / f).stat().st_size > 1000


def test_cli_track_on_a_bag_and_its_errors(recorded, tmp_path, capsys):
    d, truth = recorded
    bag = d / truth.files["bag"]
    out = tmp_path / "bag_out"
    args = ["track", str(bag), "--left-topic", recording.LEFT_TOPIC, "--right-topic", recording.RIGHT_TOPIC,
            "--calib", str(d / "calibration.yaml"), "--target", str(d / "target.json"), "--out", str(out)]
    assert main(args) == 0
    rows = list(csv.DictReader((out / "frames.csv").open()))
    assert [r["status"] for r in rows] == ["skipped" if f else "tracking" for f in truth.flagged]
    capsys.readouterr()
    bad_topic = list(args)
    bad_topic[3] = "/no/such/topic"
    assert main(bad_topic) == 2
    assert "/no/such/topic" in capsys.readouterr().err
    common = ["--target", str(d / "target.json"), "--out", str(out)]
    assert main(["track", str(tmp_path / "missing"), "--calib", str(d / "calibration.yaml"), *common]) == 2
    assert "missing: source not found" in capsys.readouterr().err
    junk = tmp_path / "junk.yaml"
    junk.write_text("%YAML:1.0\nK1: !!opencv-matrix\n  rows: 3\n")
    assert main(["track", str(d), "--calib", str(junk), *common]) == 2
    assert "junk.yaml" in capsys.readouterr().err
    bad_target = tmp_path / "t.json"
    bad_target.write_text("[]")
    assert main(["track", str(d), "--calib", str(d / "calibration.yaml"), "--target", str(bad_target), "--out", str(out)]) == 2
    assert "t.json: a target file is a JSON object" in capsys.readouterr().err
    assert main(["track", str(d), "--calib", str(d / "calibration.yaml"), "--target", str(tmp_path / "none.json"),
                 "--out", str(out)]) == 2
    assert "none.json: target file not found" in capsys.readouterr().err
    assert main(["track", str(d), "--calib", str(d / "calibration.yaml"), *common, "--robot", "nobot"]) == 2
    assert "unknown robot 'nobot'" in capsys.readouterr().err


@pytest.mark.parametrize("sig,code", [("SIGINT", 130), ("SIGTERM", 143), ("SIGHUP", 129)])
def test_sigint_stops_the_robot_then_writes_the_outputs(recorded, tmp_path, sig, code):
    """Ctrl-C, and the termination signals a process manager sends, all stop the robot first."""
    d, _ = recorded
    out = tmp_path / "sig"
    env = dict(os.environ, MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "stereovs", "track", str(d), "--fps", "5", "--realtime", "--calib",
           str(d / "calibration.yaml"), "--target", str(d / "target.json"), "--out", str(out), "--robot", "sim-viper650"]
    from tests.reliability.procs import default_signals  # a background or nohup test runner ignores some

    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=default_signals)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            f = out / "frames.csv"
            if f.is_file() and len(f.read_text().splitlines()) >= 4:  # header + 3 frames
                break
            time.sleep(0.05)
        else:
            pytest.fail("the track process wrote no frames")
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == code, err
    s = json.loads((out / "summary.json").read_text())
    rows = list(csv.DictReader((out / "frames.csv").open()))
    assert s["interrupted"] and f"({sig})" in s["error"] and 3 <= s["frames"] < 30 and len(rows) == s["frames"]
    assert s["robot"]["stop_reason"] == "interrupted" and s["robot"]["stopped_before_outputs"]
    assert s["robot"]["final_command"]["mode"] == "joint" and not any(s["robot"]["final_command"]["values"])
    assert (out / "screw.png").is_file() and (out / "overlay.png").is_file()
    assert "robot stopped, outputs written" in err


def test_no_drift_on_a_long_slow_approach_in_hd_images():
    """1280×720 (f = 2400 px), 40 frames of a slow approach: the pose estimate must not feed
    the prediction back into itself (it once drifted along the planar object's weak direction,
    growing 2.4× per frame, while the lines were still tracked)."""
    from stereovs.geometry.camera import Camera
    from stereovs.geometry.stereo import StereoRig
    from stereovs.vision import render as rd

    K = np.array([[2400.0, 0, 640], [0, 2400, 360], [0, 0, 1]])
    rig = StereoRig(Camera(K, np.eye(3), np.zeros(3), 1280, 720, "left"),
                    Camera(K, np.eye(3), np.array([-0.2, 0, 0]), 1280, 720, "right"))
    obj = rd.triangle(0.1).transformed(T=se3.make(so3.exp(np.radians([10.0, 0, 0])), np.array([0.1, 0.0, 1.0])))
    xi0 = np.concatenate([[0.04, -0.03, -0.08], np.radians([3.0, -5.0, 8.0])])

    def frame(k, T, seed):
        L, R = rd.render_stereo(rig, obj.transformed(T=se3.inverse(T)), rng=seed, noise_sigma=2.0, blur_sigma=1.0)
        return StereoFrame(k, k / 75.0, L.image, R.image)

    tgt = teach([frame(k, np.eye(4), 100 + k) for k in range(3)], rig)
    poses = [se3.exp(xi0 * (1.0 - k / 39)) for k in range(40)]
    eng = StreamTracker(rig, tgt)
    res = [eng.process(frame(k, T, k)) for k, T in enumerate(poses)]
    assert all(r.status == "tracking" for r in res)
    e = errors(res, poses)
    assert e[:, 0].max() < 0.1 and e[:, 1].max() < 2.0, e.max(0)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 8), drop=st.booleans())
def test_linear_pose_equals_the_batched_pose_estimate(seed, n, drop):
    from stereovs.geometry import pose
    from stereovs.vision.stream_pose import linear_pose

    rng = np.random.default_rng(seed)
    v_ref, w_ref = plucker.from_points(rng.normal(size=(n, 3)) * 0.2 + [0, 0, 1], rng.normal(size=(n, 3)) * 0.2 + [0, 0, 1])
    T = se3.exp(rng.normal(size=6) * 0.2)
    v, w = _lines_seen_from(T, v_ref, w_ref)
    v = v + rng.normal(size=v.shape) * 1e-3
    w = w + rng.normal(size=w.shape) * 1e-3
    wts = np.ones(n)
    if drop and n > 2:
        wts[0] = 0.0
    mine = linear_pose(v_ref, w_ref, v, w, wts)
    est = pose.estimate(v_ref, w_ref, v, w, weights=wts, sign_rule=False, residuals=False)
    assert est.valid and mine is not None
    assert np.allclose(mine[:3, :3], est.R, atol=1e-9) and np.allclose(mine[:3, 3], est.t, atol=1e-9)
    assert linear_pose(v_ref[:1].repeat(2, 0), w_ref[:1].repeat(2, 0), v[:1].repeat(2, 0), w[:1].repeat(2, 0), np.ones(2)) is None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6), st.sampled_from([1e-7, 1e-5, 1e-3, 0.1, 1.0, 3.0]))
def test_refine_step_exponential_is_se3_exp_bit_for_bit(x, scale):
    """The Gauss–Newton step's scalar SE(3) exponential (stream_pose._exp_one) gives the bits of
    se3.exp, on both sides of its Taylor threshold (θ = 1e-4)."""
    from stereovs.vision.stream_pose import _exp_one

    delta = np.array(x) * scale
    assert np.array_equal(_exp_one(delta), se3.exp(delta))


def test_frame_fits_and_virtual_points_equal_tracked_fits_and_refine_pose():
    """The stream's per-frame line fits (the tracker's inlier summaries, both images in one batch)
    equal edge_fits.tracked_fits of each image, and the refinement from their virtual points
    (refine_points) equals refine_pose on ImageLineFit objects built from tracked_fits."""
    from stereovs.geometry.image_lines import ImageLineFit
    from stereovs.vision.edge_fits import tracked_fits
    from stereovs.vision.grey import grey
    from stereovs.vision.stream_pose import _cameras, refine_points

    rec = rec_of("noise")
    eng = StreamTracker(rec.truth.rig, taught(rec))
    frames = frames_of(rec)[:4]
    for f in frames[:3]:
        eng.process(f)
    res = eng._track(*(grey(x) for x in (frames[3].left, frames[3].right)), frames[3].time_s)
    f, P, sw = eng._fits(res)
    M = len(res.ids)
    ok = ~res.lost
    assert ok.all()
    for off, q in ((0, res.quality_left), (M, res.quality_right)):
        ref = tracked_fits(q)
        for key, val in ref.items():
            np.testing.assert_allclose(f[key][off:off + M], val, rtol=1e-9, atol=1e-9, err_msg=key)
    fl, fr = (ImageLineFit(**tracked_fits(q)) for q in (res.quality_left, res.quality_right))
    T0 = eng._hist[-1][1]
    v, w = eng.target.v, eng.target.w
    Ta, rms_a, used_a = refine_pose(T0, v, w, eng.rig, fl, fr, iterations=3)
    Tb, rms_b, used_b = refine_points(T0, v, w, _cameras(eng.rig), P, sw, iterations=3)
    assert used_a == used_b >= 1 and abs(rms_a - rms_b) < 1e-9 and np.abs(Ta - Tb).max() < 1e-9


def test_an_ignored_hangup_stays_ignored_while_streaming():
    """``nohup stereovs track …``: SIGHUP stays ignored; SIGTERM still stops the stream; both
    handlers are put back afterwards."""
    from stereovs.cli.track import _termination_stops_the_stream
    from stereovs.vision.stream_run import TerminationSignal

    before = {s: signal.getsignal(s) for s in (signal.SIGHUP, signal.SIGTERM)}
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with pytest.raises(TerminationSignal) as info, _termination_stops_the_stream():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler raises at the next bytecode
        assert info.value.signal_name == "SIGTERM" and isinstance(info.value, KeyboardInterrupt)
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == before[signal.SIGTERM]
    finally:
        for s, h in before.items():
            signal.signal(s, h)
