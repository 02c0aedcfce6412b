"""Teaching the desired view (vision.teach) and the taught-target file (vision.target)."""

import json

import numpy as np
import pytest

from stereovs.cli.main import main
from stereovs.errors import ConfigError
from stereovs.geometry import plucker
from stereovs.vision import recording
from stereovs.vision.sources import StereoFrame
from stereovs.vision.target import TaughtTarget, read_target, write_target
from stereovs.vision.teach import teach


@pytest.fixture(scope="module")
def rec():
    return recording.generate(recording.RecordingConfig(n_frames=4, noise_sigma=2.0, blur_sigma=0.8, taught_frames=4))


def taught_frames(rec, bad=()):
    out = []
    for i, (l, r) in enumerate(zip(rec.taught_left, rec.taught_right)):
        out.append(StereoFrame(i, i / 30, None if i in bad else l, r, "left image missing" if i in bad else None))
    return out


def _match(tgt, v_true, w_true):
    """For each true line, the taught line on it: (index, angle deg, moment distance m)."""
    c = np.abs(tgt.v @ v_true.T)
    idx = np.argmax(c, axis=0)
    s = np.sign(np.sum(tgt.v[idx] * v_true, -1))[:, None]
    ang = np.degrees(np.arccos(np.clip(np.abs(c[idx, np.arange(len(v_true))]), 0, 1)))
    return idx, ang, np.linalg.norm(tgt.w[idx] * s - w_true, axis=-1)


def test_teach_reconstructs_the_triangle_against_ground_truth(rec):
    tgt = teach(taught_frames(rec), rec.truth.rig)
    assert tgt.n_lines == 3 and tgt.n_frames == 4
    idx, ang, dist = _match(tgt, rec.truth.taught_v, rec.truth.taught_w)
    assert sorted(idx) == [0, 1, 2]
    assert np.all(ang < 0.05) and np.all(dist < 1e-3), (ang, dist)
    # the image lines are the projections of the taught 3D lines (one reconstruction of the averages)
    ll, lr = rec.truth.rig.project_lines(tgt.v, tgt.w)
    assert np.allclose(ll, tgt.l_left, atol=1e-9) and np.allclose(lr, tgt.l_right, atol=1e-9)
    # the taught 3D end points lie on the lines, ordered along v
    for i in range(3):
        p, q = tgt.endpoints[i]
        assert np.allclose(np.cross(p, tgt.v[i]), tgt.w[i], atol=1e-9)
        assert np.dot(q - p, tgt.v[i]) > 0.1
    assert np.all(tgt.frames_seen == 4) and np.all(tgt.direction_std_deg < 0.2) and np.all(tgt.moment_std_m < 2e-3)
    assert np.all(np.isin(tgt.polarity_left, (-1, 1)))


def test_teach_averages_only_good_frames_and_at_most_k(rec):
    tgt = teach(taught_frames(rec, bad=(1,)), rec.truth.rig, max_frames=2)
    assert tgt.n_frames == 2 and tgt.extra["skipped_frames"][0].startswith("frame 1: left image missing")
    with pytest.raises(ConfigError, match="no usable stereo frame.*frame 0"):
        teach(taught_frames(rec, bad=(0, 1, 2, 3)), rec.truth.rig)
    with pytest.raises(ConfigError, match="--frames must be a positive integer"):
        teach(taught_frames(rec), rec.truth.rig, max_frames=0)


def test_teach_drops_ill_conditioned_lines(rec):
    tgt = teach(taught_frames(rec), rec.truth.rig)
    cut = float(np.sort(tgt.conditioning)[0]) + 1e-3  # between the worst and the next line
    tgt2 = teach(taught_frames(rec), rec.truth.rig, min_conditioning=cut)
    assert tgt2.n_lines == 2 and np.all(tgt2.conditioning >= cut)
    with pytest.raises(ConfigError, match="a target needs at least 2"):
        teach(taught_frames(rec), rec.truth.rig, min_conditioning=0.9)


def test_target_json_round_trip_is_strict(tmp_path, rec):
    tgt = teach(taught_frames(rec), rec.truth.rig)
    p = tmp_path / "t.json"
    write_target(p, tgt)
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = read_target(p)
    for k in ("v", "w", "endpoints", "l_left", "l_right", "seg_left", "conditioning", "frames_seen"):
        assert np.array_equal(getattr(back, k), getattr(tgt, k)), k
    assert back.image_size == (600, 400) and back.n_frames == tgt.n_frames
    ct = back.control_target([0, 2])
    assert ct.n_lines == 2 and np.array_equal(ct.v, tgt.v[[0, 2]])


def _file(tmp_path, rec, **edit):
    tgt = teach(taught_frames(rec)[:1], rec.truth.rig)
    d = tgt.to_json()
    d.update(edit)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("edit, message", [
    ({"v": [[1, 0, 0]] * 3}, "key 'w': moments must be orthogonal"),
    ({"v": [[2, 0, 0], [0, 2, 0], [0, 0, 2]]}, "key 'v': directions must be unit vectors"),
    ({"l_left": [[1, 1]] * 3}, r"key 'l_left': must have shape \(n, 3\)"),
    ({"polarity_left": [0, 1, 1]}, "key 'polarity_left': polarities must be"),
    ({"image_size": [600]}, "key 'image_size'"),
    ({"format": "other"}, "key 'format'"),
    ({"conditioning": [0.1, 0.2]}, "key 'conditioning': has 2 lines but 'v' has 3"),
])
def test_bad_target_files_name_the_key(tmp_path, rec, edit, message):
    p = _file(tmp_path, rec, **edit)
    with pytest.raises(ConfigError, match=message) as exc:
        read_target(p)
    assert str(p) in str(exc.value)


def test_unreadable_target_files(tmp_path):
    with pytest.raises(ConfigError, match="target file not found"):
        read_target(tmp_path / "none.json")
    p = tmp_path / "nan.json"
    p.write_text('{"format": "stereovs-taught-target/1", "v": [NaN]}')
    with pytest.raises(ConfigError, match="non-finite number NaN"):
        read_target(p)
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        read_target(p)
    p.write_text('{"format": "stereovs-taught-target/1"}')
    with pytest.raises(ConfigError, match="missing key"):
        read_target(p)


def test_taught_target_validates_in_memory():
    v, w = plucker.from_points(np.array([[0, 0, 1.0], [0, 0, 1.0]]), np.array([[1, 0, 1.0], [0, 1, 1.0]]))
    base = dict(v=v, w=w, endpoints=np.zeros((2, 2, 3)), l_left=np.array([[1.0, 0, 0], [0, 1, 0]]),
                l_right=np.array([[1.0, 0, 0], [0, 1, 0]]), seg_left=np.zeros((2, 2, 2)), seg_right=np.zeros((2, 2, 2)),
                polarity_left=np.ones(2), polarity_right=np.ones(2), conditioning=np.full(2, 0.1),
                direction_std_deg=np.zeros(2), moment_std_m=np.zeros(2), frames_seen=np.ones(2), n_frames=1,
                image_size=(600, 400))
    assert TaughtTarget(**base).n_lines == 2
    with pytest.raises(ConfigError, match="must be finite"):
        TaughtTarget(**{**base, "conditioning": np.array([np.nan, 0.1])})
    with pytest.raises(ConfigError, match="at least 2 lines"):
        TaughtTarget(**{k: (val[:1] if isinstance(val, np.ndarray) else val) for k, val in base.items()})


def test_cli_teach_writes_the_target_and_exits_2_on_bad_input(tmp_path, capsys):
    rec = recording.RecordingConfig(n_frames=2, taught_frames=2, noise_sigma=1.0)
    recording.write_recording(tmp_path / "rec", rec, formats=("folder",))
    out = tmp_path / "target.json"
    assert main(["teach", str(tmp_path / "rec" / "taught"), "--calib", str(tmp_path / "rec" / "calibration.yaml"),
                 "--out", str(out)]) == 0
    assert read_target(out).n_lines == 3
    assert main(["teach", str(tmp_path / "nowhere"), "--calib", str(tmp_path / "rec" / "calibration.yaml"),
                 "--out", str(out)]) == 2
    assert "nowhere: source not found" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\nK1: [1, 2\n")
    assert main(["teach", str(tmp_path / "rec" / "taught"), "--calib", str(bad), "--out", str(out)]) == 2
    assert "bad.yaml" in capsys.readouterr().err
    assert main(["teach", str(tmp_path / "rec" / "taught"), "--out", str(out)]) == 2
    assert "give --calib" in capsys.readouterr().err
