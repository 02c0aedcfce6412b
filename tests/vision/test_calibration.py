import textwrap

import cv2
import numpy as np
import pytest

from stereovs.errors import ConfigError
from stereovs.geometry import so3
from stereovs.vision import calibration as c

K1 = np.array([[1210.0, 0.0, 301.5], [0.0, 1205.0, 198.0], [0.0, 0.0, 1.0]])
K2 = np.array([[1190.0, 0.0, 296.0], [0.0, 1195.0, 203.0], [0.0, 0.0, 1.0]])
R = so3.from_rotvec_deg([0.5, -1.0, 0.3])
T = np.array([-0.2, 0.002, -0.001])
D1 = np.array([[-0.1, 0.02, 0.001, -0.0005, 0.0]])


def _write_fs(path, size_style="wh", **drop):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if size_style == "wh":
        fs.write("image_width", 600)
        fs.write("image_height", 400)
    else:
        fs.write("imageSize", np.array([[600, 400]], np.int32))
    for k, v in (("K1", K1), ("D1", D1), ("K2", K2), ("D2", np.zeros((1, 5))), ("R", R), ("T", T.reshape(3, 1))):
        if k not in drop:
            fs.write(k, v)
    fs.release()


@pytest.mark.parametrize("style", ["wh", "imageSize"])
def test_opencv_filestorage_roundtrip(tmp_path, style):
    f = tmp_path / "stereo.yml"
    _write_fs(f, style)
    cal = c.load_calibration(f)
    assert cal.image_size == (600, 400)
    assert np.allclose(cal.rig.left.R, np.eye(3)) and np.allclose(cal.rig.left.t, 0)
    assert np.allclose(cal.rig.left.K, K1) and np.allclose(cal.rig.right.K, K2)
    assert np.allclose(cal.rig.right.R, R, atol=1e-12) and np.allclose(cal.rig.right.t, T)
    assert cal.rig.baseline == pytest.approx(np.linalg.norm(T))
    assert np.allclose(cal.left_lens.dist, D1.ravel()) and cal.right_lens.is_identity
    p = np.array([[20.0, 30.0], [300.0, 200.0], [580.0, 390.0]])
    assert np.abs(cal.left_lens.undistort(cal.left_lens.distort(p)) - p).max() < 1e-4
    assert not np.allclose(cal.left_lens.distort(p[[0]]), p[[0]], atol=0.5)


def test_handwritten_yaml10_with_mm(tmp_path):
    f = tmp_path / "calib.yaml"
    f.write_text(textwrap.dedent("""\
        %YAML:1.0
        image_width: 640
        image_height: 480
        M1: !!opencv-matrix
           rows: 3
           cols: 3
           dt: d
           data: [ 800., 0., 320., 0., 800., 240., 0., 0., 1. ]
        D1: !!opencv-matrix
           rows: 1
           cols: 5
           dt: d
           data: [ 0., 0., 0., 0., 0. ]
        M2: !!opencv-matrix
           rows: 3
           cols: 3
           dt: d
           data: [ 800., 0., 320., 0., 800., 240., 0., 0., 1. ]
        D2: !!opencv-matrix
           rows: 1
           cols: 5
           dt: d
           data: [ 0., 0., 0., 0., 0. ]
        R: !!opencv-matrix
           rows: 3
           cols: 3
           dt: d
           data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
        T: !!opencv-matrix
           rows: 3
           cols: 1
           dt: d
           data: [ -120., 0., 0. ]
        """))
    cal = c.load_calibration(f, translation_scale=1e-3)
    assert cal.image_size == (640, 480) and cal.rig.baseline == pytest.approx(0.12)
    assert np.allclose(cal.rig.right.center, [0.12, 0, 0])


def _ros(path, P03, R=np.eye(3), D=(0.0, 0.0, 0.0, 0.0, 0.0), model="plumb_bob", drop=()):
    K = [1200.0, 0, 300, 0, 1200, 200, 0, 0, 1]
    P = [1200.0, 0, 300, P03, 0, 1200, 200, 0, 0, 0, 1, 0]
    d = {
        "image_width": "image_width: 600", "image_height": "image_height: 400", "camera_name": "camera_name: cam",
        "camera_matrix": f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {K}",
        "distortion_model": f"distortion_model: {model}",
        "distortion_coefficients": f"distortion_coefficients:\n  rows: 1\n  cols: {len(D)}\n  data: {list(D)}",
        "rectification_matrix": f"rectification_matrix:\n  rows: 3\n  cols: 3\n  data: {np.asarray(R).ravel().tolist()}",
        "projection_matrix": f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {P}",
    }
    path.write_text("\n".join(v for k, v in d.items() if k not in drop) + "\n")
    return path


def test_ros_pair(tmp_path):
    Rl = so3.from_rotvec_deg([0.0, 1.0, 0.0])
    Rr = so3.from_rotvec_deg([0.0, 0.5, 0.0])
    left = _ros(tmp_path / "left.yaml", 0.0, Rl, D=(-0.1, 0.01, 0, 0, 0))
    right = _ros(tmp_path / "right.yaml", -1200.0 * 0.15, Rr)
    cal = c.load_calibration(left, right)
    assert cal.rig.baseline == pytest.approx(0.15)
    # both rectified frames are parallel: X_rect_r = Rl X_left - (B, 0, 0) and X_right = Rrᵀ X_rect_r
    X = np.array([0.1, -0.05, 1.3])
    Xr = cal.rig.right.to_camera(X)
    assert np.allclose(Rr @ Xr, Rl @ X - np.array([0.15, 0, 0]))
    assert not cal.left_lens.is_identity and cal.right_lens.is_identity
    with pytest.raises(ConfigError, match="right camera"):
        c.load_calibration(left)


def test_bad_files_name_file_and_key(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        c.load_calibration(tmp_path / "nope.yml")
    f = tmp_path / "broken.yml"
    f.write_text("%YAML:1.0\nK1: [1, 2\n")
    with pytest.raises(ConfigError, match="broken.yml.*parse"):
        c.load_calibration(f)
    g = tmp_path / "nok2.yml"
    _write_fs(g, K2=True)
    with pytest.raises(ConfigError, match=r"nok2.yml: missing key 'K2'"):
        c.load_calibration(g)
    h = tmp_path / "badR.yml"
    _write_fs(h)
    h.write_text(h.read_text().replace("R: !!opencv-matrix", "R_old: !!opencv-matrix") + "R: [1, 0, 0, 0, 2, 0, 0, 0, 1]\n")
    with pytest.raises(ConfigError, match=r"badR.yml: key 'R' is not a rotation"):
        c.load_calibration(h)
    k = tmp_path / "nosize.yml"
    _write_fs(k)
    k.write_text(k.read_text().replace("image_width: 600\n", ""))
    with pytest.raises(ConfigError, match="image_width"):
        c.load_calibration(k)
    kk = tmp_path / "badK.yml"
    _write_fs(kk)
    kk.write_text(kk.read_text().replace("1210.", "-1210."))
    with pytest.raises(ConfigError, match=r"badK.yml: key 'K1'.*focal"):
        c.load_calibration(kk)
    right = _ros(tmp_path / "r.yaml", -180.0)
    left = _ros(tmp_path / "l.yaml", 0.0, drop=("projection_matrix",))
    with pytest.raises(ConfigError, match=r"l.yaml: missing key 'projection_matrix'"):
        c.load_ros_pair(left, right)
    left = _ros(tmp_path / "l2.yaml", 0.0, model="fancy")
    with pytest.raises(ConfigError, match="distortion_model"):
        c.load_ros_pair(left, right)
    zero = _ros(tmp_path / "r0.yaml", 0.0)
    with pytest.raises(ConfigError, match="baseline"):
        c.load_ros_pair(_ros(tmp_path / "l3.yaml", 0.0), zero)
