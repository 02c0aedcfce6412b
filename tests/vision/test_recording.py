"""Synthetic recordings: the truth is self-consistent, the images show it, files round-trip."""

import dataclasses
import json

import numpy as np
import pytest

from stereovs.errors import ConfigError
from stereovs.geometry import plucker, se3, so3
from stereovs.vision import calibration as cal
from stereovs.vision import recording as rec
from stereovs.vision import sources as src


def test_rig_is_the_thesis_rig_moved_to_the_left_camera(rig):
    r = rec.recording_rig()
    assert np.allclose(r.left.t, 0) and r.baseline == pytest.approx(rig.baseline)
    X_mid = np.array([[0.05, -0.02, 1.1], [-0.3, 0.1, 0.8]])
    X_left = X_mid @ rec.T_LEFT_MID[:3, :3].T + rec.T_LEFT_MID[:3, 3]
    for a, b in zip(r.cameras, rig.cameras):  # same pixels for the same physical point
        assert np.allclose(a.project_points(X_left)[0], b.project_points(X_mid)[0])


def test_path_from_start_to_desired():
    cfg = rec.RecordingConfig()
    T = rec.poses(cfg, np.arange(cfg.n_frames))
    R0, t0 = se3.split(T[0])
    assert np.degrees(so3.angle(R0)) == pytest.approx(np.linalg.norm(cfg.start_rotation_deg), abs=1e-9)
    assert np.allclose(T[-1], np.eye(4), atol=1e-12)
    # the start pose turns about the object centre: that centre moves by start_offset_m only
    c = np.array([0.1, 0.0, cfg.depth_m])
    assert np.allclose(R0 @ c + t0 - c, cfg.start_offset_m)
    step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=-1)
    assert step[0] < step[len(step) // 2] and step[-1] < step[len(step) // 2]  # smooth start and stop


def test_truth_is_consistent(small_recording):
    _, t = small_recording
    # the current lines are the taught lines moved by T_current_desired (eq. 3.3–3.4)
    T_cd = se3.inverse(t.T_desired_current)
    v, w = plucker.transform(T_cd[:, None, :3, :3], T_cd[:, None, :3, 3], t.taught_v[None], t.taught_w[None])
    assert np.allclose(v, t.v, atol=1e-12) and np.allclose(w, t.w, atol=1e-12)
    # the image lines are the projections of the 3D lines, and contain their segments
    ll, lr = t.rig.project_lines(t.v, t.w)
    assert np.allclose(ll, t.lines_left, atol=1e-9) and np.allclose(lr, t.lines_right, atol=1e-9)
    h = np.concatenate([t.segments_left, np.ones(t.segments_left.shape[:-1] + (1,))], -1)
    assert np.abs(np.einsum("nlk,nlpk->nlp", t.lines_left, h)).max() < 1e-9
    # no edge of the triangle parallel to the baseline (reconstructible), at any frame
    assert np.abs(t.v[..., 0]).max() < np.cos(np.radians(15))
    assert t.occluded[[2, 3], 1].all() and t.occluded.sum() == 2
    assert t.flagged.tolist() == [k in (4, 6) for k in range(10)]


def test_truth_file_round_trip(small_recording):
    root, truth = small_recording
    back = rec.load_truth(root)
    for k in ("T_desired_current", "v", "w", "lines_left", "segments_right", "occluded", "flagged", "taught_w"):
        assert np.array_equal(getattr(back, k), getattr(truth, k)), k
    assert back.config == truth.config and back.files == truth.files
    d = json.loads((root / "truth.json").read_text())
    assert np.allclose(d["T_left_mid"], rec.T_LEFT_MID) and d["baseline_m"] == pytest.approx(0.2)
    bad = root / "bad.json"
    bad.write_text('{"format": "x"}')
    with pytest.raises(ConfigError, match="bad.json: key 'format'"):
        rec.load_truth(bad)


def test_calibration_files_give_the_rig(small_recording):
    root, truth = small_recording
    c = cal.load_calibration(root / truth.files["calibration_opencv"])
    r = rec.recording_rig()
    assert np.allclose(c.rig.right.t, r.right.t) and np.allclose(c.rig.left.K, r.left.K)


def test_images_show_the_truth(small_recording):
    root, t = small_recording
    with src.open_source(root) as s:
        acc = rec.line_accuracy(s, t)
    # 10 frames − dropped − corrupt; 6 lines per frame, 2 fewer on the 2 occluded frames
    assert acc["frames"] == 8 and acc["lost"] == 0 and acc["lines"] == 8 * 6 - 2 * 2
    assert acc["offset_px_rms"] < 0.05 and acc["angle_deg_rms"] < 0.05
    # a wrong truth is detected: the left segments moved by 0.3 px along their normals
    n = t.lines_left[..., None, :2]
    moved = dataclasses.replace(t, segments_left=t.segments_left + 0.3 * n)
    with src.open_source(root) as s:
        bad = rec.line_accuracy(s, moved)
    assert bad["offset_px_max"] == pytest.approx(0.3, abs=0.05) and 0.18 < bad["offset_px_rms"] < 0.23
    with src.open_source(root / "taught") as s:
        frames = list(s)
    assert len(frames) == 2 and all(f.ok for f in frames)
    assert not np.array_equal(frames[0].left, frames[1].left)  # independent noise


def test_disturbances_change_the_images():
    base = rec.RecordingConfig(n_frames=4, seed=3)
    a = rec.generate(base)
    lit = rec.generate(rec.RecordingConfig(n_frames=4, seed=3, gain_end=0.5))
    assert lit.left[0].mean() == pytest.approx(a.left[0].mean(), abs=0.01)
    assert lit.left[-1].mean() == pytest.approx(0.5 * a.left[-1].mean(), rel=0.01)
    tex = rec.generate(rec.RecordingConfig(n_frames=4, seed=3, texture=True))
    bg = a.truth.segments_left[0].reshape(-1, 2).min(0).astype(int) - 5  # a background pixel area
    assert a.left[0][: bg[1], : bg[0]].std() == 0 and tex.left[0][: bg[1], : bg[0]].std() > 5
    blur = rec.generate(rec.RecordingConfig(n_frames=4, seed=3, motion_blur_substeps=5, shutter=1.0))
    grad = lambda im: np.abs(np.diff(im.astype(float), axis=1)).max()  # noqa: E731
    assert grad(blur.left[1]) < grad(a.left[1])
    assert np.array_equal(blur.left[-1][:5], a.left[-1][:5])
    occ = rec.generate(rec.RecordingConfig(n_frames=4, seed=3, occluded_line=0, occluded_frames=(1,)))
    assert not np.array_equal(occ.left[1], a.left[1]) and np.array_equal(occ.left[2], a.left[2])


def test_bad_configs():
    with pytest.raises(ConfigError, match="'dropped_frame' = 10"):
        rec.RecordingConfig(n_frames=10, dropped_frame=10)
    with pytest.raises(ConfigError, match="noise_sigma"):
        rec.RecordingConfig(noise_sigma=float("nan"))
    with pytest.raises(ConfigError, match="leaves the"):
        rec.generate(rec.RecordingConfig(n_frames=3, start_offset_m=(0.5, 0, 0)))
    with pytest.raises(ConfigError, match="unknown format"):
        rec.generate(rec.RecordingConfig(n_frames=2)).write("/nonexistent-dir-never-created", formats=("avi",))


def test_every_calibration_file_gives_the_rig(small_recording):
    root, truth = small_recording
    r = rec.recording_rig()
    for files in (truth.files["calibration_ros1"], truth.files["calibration_ros2"]):
        c = cal.load_calibration(root / files[0], root / files[1])
        assert np.allclose(c.rig.right.t, r.right.t, atol=1e-12) and np.allclose(c.rig.right.R, np.eye(3))
        assert np.allclose(c.rig.right.K, r.right.K)


def test_record_cli_and_codec_cost(tmp_path, capsys):
    from stereovs.cli.main import main

    out = tmp_path / "r"
    assert main(["record", str(out), "--frames", "5", "--formats", "folder,video", "--codec", "mjpg", "--check", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    png, mjpg = rep["folder (PNG)"], rep["videos (mjpg)"]
    assert png["frames"] == mjpg["frames"] == 5 and png["lost"] == mjpg["lost"] == 0
    # noise-free renders: PNG keeps the exact coverage (≤ 0.005 px), MJPG costs accuracy but stays sub-0.05 px
    assert png["offset_px_rms"] < 0.005 and png["offset_px_rms"] < mjpg["offset_px_rms"] < 0.05
    assert (out / "left.avi").is_file() and not (out / "bag").exists()
    assert main(["record", str(tmp_path / "d"), "--frames", "12", "--disturbed", "--formats", "folder"]) == 0
    t = rec.load_truth(tmp_path / "d")
    assert t.config.texture and t.config.dropped_frame == 7 and t.config.occluded_frames == (4, 5)
    assert main(["record", str(tmp_path / "x"), "--occlude", "1-2"]) == 2
    assert "--occlude: expected LINE:FIRST-LAST" in capsys.readouterr().err
    assert main(["record", str(tmp_path / "x"), "--frames", "4", "--drop", "9"]) == 2
    assert "'dropped_frame' = 9" in capsys.readouterr().err


def test_mujoco_renderer_shows_the_same_truth():
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = rec.RecordingConfig(n_frames=4, renderer="mujoco", gain_end=0.8, noise_sigma=1.0)
    g = rec.generate(cfg)
    soft = rec.generate(rec.RecordingConfig(n_frames=4, gain_end=0.8, noise_sigma=1.0))
    assert g.left.shape == soft.left.shape == (4, 400, 600) and g.taught_left.shape == (3, 400, 600)
    assert abs(float(np.median(g.left[0][:5, :5])) - 90) < 4  # MuJoCo's grey table, not the software background (40)
    frames = [src.StereoFrame(k, k / 30, g.left[k], g.right[k]) for k in range(4)]
    acc = rec.line_accuracy(frames, g.truth)
    # the same geometry: every edge found within MuJoCo's rasterisation error (no anti-aliasing)
    assert acc["frames"] == 4 and acc["lost"] == 0 and acc["offset_px_rms"] < 0.12 and acc["offset_px_max"] < 0.3
    assert np.array_equal(g.truth.T_desired_current, soft.truth.T_desired_current)
    with pytest.raises(ConfigError, match="'renderer'.*no textured background"):
        rec.RecordingConfig(renderer="mujoco", texture=True)
