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


# --------------------------------------------------------------------------------------------
# ROS 2 dumps, writers, units and the reliability checks
# --------------------------------------------------------------------------------------------
from hypothesis import example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from stereovs.cli.main import main  # noqa: E402
from stereovs.geometry.camera import Camera  # noqa: E402
from stereovs.geometry.stereo import StereoRig  # noqa: E402


def _ros2(path, p03, d=(0.0, 0.0, 0.0, 0.0, 0.0), r=np.eye(3), width="600", p=None, extra=""):
    K = [1200.0, 0, 300, 0, 1200, 200, 0, 0, 1]
    P = p if p is not None else [1200.0, 0, 300, p03, 0, 1200, 200, 0, 0, 0, 1, 0]
    lst = lambda key, vals: f"{key}:\n" + "".join(f"- {v}\n" for v in vals)  # noqa: E731
    path.write_text("header:\n  stamp:\n    sec: 1700000000\n    nanosec: 5\n  frame_id: cam\n"
                    f"height: 400\nwidth: {width}\ndistortion_model: plumb_bob\n" + lst("d", d) + lst("k", K)
                    + lst("r", np.asarray(r).ravel().tolist()) + lst("p", P)
                    + "binning_x: 0\nbinning_y: 0\nroi:\n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n"
                    + "  do_rectify: false\n" + extra + "---\n")
    return path


def test_ros2_dump_reads_like_ros1(tmp_path):
    Rl = so3.from_rotvec_deg([0.0, 1.0, 0.0])
    Rr = so3.from_rotvec_deg([0.0, 0.5, 0.0])
    l2 = _ros2(tmp_path / "l2.yaml", 0.0, d=(-0.1, 0.01, 0, 0, 0), r=Rl)
    r2 = _ros2(tmp_path / "r2.yaml", -1200.0 * 0.15, r=Rr)
    l1 = _ros(tmp_path / "l1.yaml", 0.0, Rl, D=(-0.1, 0.01, 0, 0, 0))
    r1 = _ros(tmp_path / "r1.yaml", -1200.0 * 0.15, Rr)
    a, b = c.load_calibration(l2, r2), c.load_calibration(l1, r1)
    assert c.calibration_format(l2) == "ros2" and c.calibration_format(l1) == "ros1"
    assert np.allclose(a.rig.right.R, b.rig.right.R, atol=1e-12) and np.allclose(a.rig.right.t, b.rig.right.t)
    assert np.array_equal(a.left_lens.dist, b.left_lens.dist) and a.image_size == (600, 400)
    with pytest.raises(ConfigError, match="l2.yaml: looks like a ROS 2 CameraInfo file: give the right"):
        c.load_calibration(l2)


def _rig(rotvec_deg, T, f1, f2, dist):
    K1 = np.array([[f1, 0.0, 301.5], [0.0, f1 * 1.004, 198.0], [0, 0, 1]])
    K2 = np.array([[f2, 0.0, 296.0], [0.0, f2 * 0.997, 203.0], [0, 0, 1]])
    rig = StereoRig(Camera(K1, np.eye(3), np.zeros(3), 640, 480, "left"),
                    Camera(K2, so3.from_rotvec_deg(rotvec_deg), np.asarray(T), 640, 480, "right"))
    return c.StereoCalibration(rig, c.LensModel(K1, np.asarray(dist)), c.LensModel(K2, np.zeros(5)))


@settings(max_examples=12, deadline=None, derandomize=True)
@given(rot=st.lists(st.floats(-3, 3), min_size=3, max_size=3), ty=st.floats(-0.01, 0.01), tz=st.floats(-0.01, 0.01),
       tx=st.floats(0.05, 0.6), f1=st.floats(500, 2000), f2=st.floats(500, 2000), k1=st.floats(-0.3, 0.3))
@example(rot=[0.0, 0.0, 1e-4], tx=0.5, ty=0.0, tz=0.0, f1=500.0, f2=500.0, k1=0.0)  # cv2.stereoRectify loses this one
@example(rot=[0.0, 0.0, 0.0], tx=0.2, ty=0.0, tz=0.0, f1=1200.0, f2=1200.0, k1=0.0)
def test_writers_round_trip(tmp_path_factory, rot, tx, ty, tz, f1, f2, k1):
    d = tmp_path_factory.mktemp("rt")
    cal = _rig(rot, [-tx, ty, tz], f1, f2, [k1, 0.01, 0.0, 0.001, 0.0])
    c.write_opencv_stereo(d / "cv.yml", cal)
    c.write_ros_pair(d / "l1.yaml", d / "r1.yaml", cal, version=1)
    c.write_ros_pair(d / "l2.yaml", d / "r2.yaml", cal, version=2)
    for back in (c.load_calibration(d / "cv.yml"), c.load_calibration(d / "l1.yaml", d / "r1.yaml"),
                 c.load_calibration(d / "l2.yaml", d / "r2.yaml")):
        assert np.allclose(back.rig.right.R, cal.rig.right.R, atol=1e-9)
        assert np.allclose(back.rig.right.t, cal.rig.right.t, atol=1e-9)
        assert np.allclose(back.rig.left.K, cal.rig.left.K) and np.allclose(back.rig.right.K, cal.rig.right.K)
        assert np.allclose(back.left_lens.dist, cal.left_lens.dist) and back.image_size == (640, 480)
        assert np.allclose(back.rig.fundamental_matrix() / np.linalg.norm(back.rig.fundamental_matrix()),
                           cal.rig.fundamental_matrix() / np.linalg.norm(cal.rig.fundamental_matrix()), atol=1e-9)


def test_millimetres_refused_with_the_key_and_the_fix(tmp_path):
    f = tmp_path / "mm.yml"
    c.write_opencv_stereo(f, _rig([0, 0, 0], 1000.0 * T, 1200.0, 1200.0, np.zeros(5)))
    assert c.load_calibration(f, translation_scale=1e-3).rig.baseline == pytest.approx(np.linalg.norm(T))
    with pytest.raises(ConfigError, match=r"mm.yml: key 'T': baseline 200.012 m .*--translation-scale 0\.001"):
        c.load_calibration(f)
    l1, r1 = _ros(tmp_path / "l.yaml", 0.0), _ros(tmp_path / "r.yaml", -1200.0 * 120)
    with pytest.raises(ConfigError, match=r"r.yaml: key 'projection_matrix': baseline 120 m.*--translation-scale 0.001"):
        c.load_calibration(l1, r1)
    assert c.load_calibration(l1, r1, translation_scale=1e-3).rig.baseline == pytest.approx(0.12)
    l2, r2 = _ros2(tmp_path / "l2.yaml", 0.0), _ros2(tmp_path / "r2.yaml", -1200.0 * 120)
    with pytest.raises(ConfigError, match=r"r2.yaml: key 'p': baseline 120 m.*--translation-scale 0.001"):
        c.load_calibration(l2, r2)
    assert c.load_calibration(l2, r2, 0.001).rig.baseline == pytest.approx(0.12)
    # the CLI: exit 2 with the message; the fix works
    assert main(["calib", "show", str(l2), "--right", str(r2)]) == 2
    assert main(["calib", "show", str(l2), "--right", str(r2), "--translation-scale", "0.001"]) == 0


def test_reliability_checks_name_file_and_key(tmp_path):
    f = tmp_path / "nan.yml"
    _write_fs(f)
    f.write_text(f.read_text().replace("-0.10000000000000001", ".nan"))
    with pytest.raises(ConfigError, match=r"nan.yml: key 'D1' contains NaN"):
        c.load_calibration(f)
    r = _ros(tmp_path / "r.yaml", -240.0)
    with pytest.raises(ConfigError, match=r"ln.yaml: key 'distortion_coefficients' contains NaN"):
        c.load_ros_pair(_ros(tmp_path / "ln.yaml", 0.0, D=(float("nan"), 0, 0, 0, 0)), r)
    with pytest.raises(ConfigError, match=r"l2n.yaml: key 'd' contains NaN"):
        c.load_ros_pair(_ros2(tmp_path / "l2n.yaml", 0.0, d=(".nan", 0, 0, 0, 0)), _ros2(tmp_path / "r2.yaml", -240.0))
    for bad in (0.0, -1.0, float("nan"), float("inf"), "abc"):
        with pytest.raises(ConfigError, match="translation_scale"):
            c.load_calibration(tmp_path / "nan.yml", translation_scale=bad)
        with pytest.raises(ConfigError, match="translation_scale"):
            c.load_ros_pair(_ros(tmp_path / "l.yaml", 0.0), r, translation_scale=bad)
    zp = [1200.0, 0, 300, 0, 0, 1200, 200, 0, 0, 0, 0, 0]
    with pytest.raises(ConfigError, match=r"lz.yaml: key 'p': the last row is zero"):
        c.load_ros_pair(_ros2(tmp_path / "lz.yaml", 0.0, p=zp), _ros2(tmp_path / "r2.yaml", -240.0))
    lz1 = _ros(tmp_path / "lz1.yaml", 0.0)
    lz1.write_text(lz1.read_text().replace("0, 0, 1, 0]", "0, 0, 0, 0]"))
    with pytest.raises(ConfigError, match=r"lz1.yaml: key 'projection_matrix': the last row is zero"):
        c.load_ros_pair(lz1, r)
    ls = _ros(tmp_path / "ls.yaml", 0.0)
    ls.write_text(ls.read_text().replace("image_width: 600", "image_width: '600'"))
    with pytest.raises(ConfigError, match=r"ls.yaml: key 'image_width' must be a positive integer, got str"):
        c.load_ros_pair(ls, r)
    with pytest.raises(ConfigError, match=r"lw.yaml: key 'width' must be a positive integer, got str"):
        c.load_ros_pair(_ros2(tmp_path / "lw.yaml", 0.0, width="wide"), _ros2(tmp_path / "r2.yaml", -240.0))
    with pytest.raises(ConfigError, match=r"key 'k' must have 9 values"):
        c.calibration_from_camera_info({"width": 600, "height": 400, "k": [1, 2], "d": [], "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                        "p": [0] * 12}, {}, source="/cam/camera_info")


def test_calib_convert_cli_round_trip(tmp_path, capsys):
    cal = _rig([0.4, -0.8, 0.2], [-0.12, 0.001, 0.002], 900.0, 905.0, [-0.05, 0.01, 0, 0, 0])
    src = tmp_path / "in.yml"
    c.write_opencv_stereo(src, cal)
    assert main(["calib", "convert", str(src), "--out", str(tmp_path / "ros2"), "--format", "ros2"]) == 0
    assert "left.yaml" in capsys.readouterr().out
    assert main(["calib", "convert", str(tmp_path / "ros2" / "left.yaml"), "--right", str(tmp_path / "ros2" / "right.yaml"),
                 "--out", str(tmp_path / "cam_left.yaml"), "--format", "ros1"]) == 0
    assert (tmp_path / "cam_right.yaml").is_file()
    assert main(["calib", "convert", str(tmp_path / "cam_left.yaml"), "--right", str(tmp_path / "cam_right.yaml"),
                 "--out", str(tmp_path / "back.yml"), "--format", "opencv"]) == 0
    back = c.load_calibration(tmp_path / "back.yml")
    assert np.allclose(back.rig.right.t, cal.rig.right.t, atol=1e-9) and np.allclose(back.rig.right.R, cal.rig.right.R, atol=1e-9)
    assert np.allclose(back.left_lens.dist, cal.left_lens.dist)
    capsys.readouterr()
    assert main(["calib", "convert", str(tmp_path / "missing.yml"), "--out", str(tmp_path / "x.yml"), "--format", "opencv"]) == 2
    assert "missing.yml: calibration file not found" in capsys.readouterr().err
    assert main(["calib", "convert", str(src), "--out", str(tmp_path / "no" / "dir" / "x.yml"), "--format", "opencv"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_calib_convert_refuses_millimetres_and_applies_the_scale(tmp_path, capsys):
    mm = tmp_path / "mm.yml"
    c.write_opencv_stereo(mm, _rig([0.3, 0.1, 0.0], [-120.0, 0.5, 1.0], 1000.0, 1000.0, np.zeros(5)))
    assert main(["calib", "convert", str(mm), "--out", str(tmp_path / "o"), "--format", "ros2"]) == 2
    err = capsys.readouterr().err
    assert "mm.yml: key 'T'" in err and "--translation-scale 0.001" in err and not (tmp_path / "o").exists()
    assert main(["calib", "convert", str(mm), "--translation-scale", "0.001", "--out", str(tmp_path / "o"),
                 "--format", "ros2"]) == 0
    back = c.load_calibration(tmp_path / "o" / "left.yaml", tmp_path / "o" / "right.yaml")
    assert np.allclose(back.rig.right.t, [-0.12, 0.0005, 0.001], atol=1e-12)
