"""Stereo sources: folders, videos, bags/MCAP, cameras (VideoCapture on files)."""

import re

import cv2
import numpy as np
import pytest

from stereovs.errors import ConfigError
from stereovs.vision import sources as s


def _img(i, shape=(40, 60)):
    a = np.zeros(shape, np.uint8)
    a[5:35, 10 + i : 30 + i] = 200  # a bar that moves with the frame index
    return a


def _folder(root, n=5, lname="{:04d}.png", rname="{:04d}.png"):
    (root / "left").mkdir(parents=True)
    (root / "right").mkdir()
    for i in range(n):
        cv2.imwrite(str(root / "left" / lname.format(i)), _img(i))
        cv2.imwrite(str(root / "right" / rname.format(i)), _img(i + 1))
    return root


def test_folder_pairs_by_name_and_flags_bad_frames(tmp_path):
    root = _folder(tmp_path / "rec", 12)
    (root / "left" / "0003.png").unlink()  # dropped
    data = (root / "right" / "0007.png").read_bytes()
    (root / "right" / "0007.png").write_bytes(data[: len(data) // 2])  # truncated
    (root / "left" / "notes.txt").write_text("not an image")
    with s.open_source(root, fps=10) as src:
        assert isinstance(src, s.FolderSource) and isinstance(src, s.StereoSource)
        frames = list(src)
    assert [f.index for f in frames] == list(range(12))
    assert [f.time_s for f in frames] == pytest.approx(np.arange(12) / 10)
    bad = {f.index: f.error for f in frames if not f.ok}
    assert set(bad) == {3, 7}
    assert "left" in bad[3] and "'0003'" in bad[3] and "dropped" in bad[3]
    assert "0007.png" in bad[7] and "corrupt" in bad[7]
    assert frames[3].left is None and frames[3].right is not None
    assert frames[7].left is not None and frames[7].right is None
    # natural order and pairing: frame i shows the bar at 10 + i (left) and 11 + i (right)
    for f in frames:
        if f.left is not None:
            assert np.array_equal(f.left, _img(f.index))
        if f.right is not None:
            assert np.array_equal(f.right, _img(f.index + 1))
    with s.open_source(root, max_frames=4) as src:
        assert len(src) == 4 and [f.index for f in src] == [0, 1, 2, 3]


def test_folder_side_words_and_positional_pairing(tmp_path):
    a = _folder(tmp_path / "a", 3, "left_{}.png", "right_{}.png")
    with s.FolderSource(a) as src:
        assert src.paired_by == "name" and all(f.ok for f in src)
    b = _folder(tmp_path / "b", 3, "L{:03d}.png", "R{:03d}.png")
    with s.FolderSource(b) as src:
        assert src.paired_by == "position"
        assert [np.array_equal(f.right, _img(f.index + 1)) for f in src] == [True] * 3
    (b / "right" / "R002.png").unlink()
    with pytest.raises(ConfigError, match=r"left/ has 3 images and right/ has 2"):
        s.open_source(b)


def test_folder_errors(tmp_path):
    with pytest.raises(ConfigError, match="nope: source not found"):
        s.open_source(tmp_path / "nope")
    (tmp_path / "x" / "left").mkdir(parents=True)
    with pytest.raises(ConfigError, match=r"x: no right/ folder"):
        s.FolderSource(tmp_path / "x")
    (tmp_path / "x" / "right").mkdir()
    with pytest.raises(ConfigError, match=r"left: no image files"):
        s.open_source(tmp_path / "x")
    with pytest.raises(ConfigError, match="fps"):
        s.FolderSource(_folder(tmp_path / "y", 2), fps=0)
    with pytest.raises(ConfigError, match="not a stereo source"):
        s.open_source(tmp_path / "y" / "left" / "0000.png")
    z = _folder(tmp_path / "z", 2)
    cv2.imwrite(str(z / "right" / "0001.png"), np.zeros((10, 10), np.uint8))
    frames = list(s.open_source(z))
    assert frames[0].ok and not frames[1].ok
    assert re.search(r"0001.png is 60×40 but .*0001.png is 10×10", frames[1].error)


# --------------------------------------------------------------------------------------------
# every source on a generated recording (fixture small_recording: 10 frames, 4 dropped, 6 corrupt)
# --------------------------------------------------------------------------------------------
from stereovs.vision import recording as rec  # noqa: E402


def _frames(source):
    with source as src_:
        return list(src_)


def _same_images(frames, truth_rec_root):
    """Frames equal the folder's PNG files pixel for pixel (lossless formats)."""
    for f in frames:
        if f.ok:
            png = cv2.imread(str(truth_rec_root / "left" / f"{f.index:06d}.png"), cv2.IMREAD_UNCHANGED)
            left = f.left if f.left.ndim == 2 else cv2.cvtColor(f.left, cv2.COLOR_BGR2GRAY)
            assert np.array_equal(left, png), f.index


def test_bag_and_mcap_sources(small_recording):
    root, truth = small_recording
    for path in (root / truth.files["bag"], root / truth.files["mcap"]):
        src_ = s.open_source(path)
        assert isinstance(src_, s.BagSource) and src_.left_topic == rec.LEFT_TOPIC
        calib = src_.calibration()
        frames = _frames(src_)
        assert [f.index for f in frames] == list(range(10))
        assert [f.ok for f in frames] == [k not in (4, 6) for k in range(10)]
        assert rec.LEFT_TOPIC in frames[4].error and "dropped" in frames[4].error and frames[4].right is not None
        assert rec.RIGHT_TOPIC in frames[6].error and "does not fit" in frames[6].error and frames[6].left is not None
        t = np.array([f.time_s for f in frames])
        assert np.allclose(t - t[0], truth.time_s, atol=1e-6)
        _same_images(frames, root)
        assert np.allclose(calib.rig.right.t, [-0.2, 0, 0]) and np.allclose(calib.rig.left.K, truth.rig.left.K)
        assert calib.rig.left.width == 600 and "camera_info" in calib.source


def test_bag_topic_errors(small_recording):
    root, truth = small_recording
    bag = root / truth.files["bag"]
    with pytest.raises(ConfigError, match=r"topic '/nope' is not in the bag \(topics: .*/stereo/left/image_raw"):
        s.open_source(bag, left_topic="/nope", right_topic=rec.RIGHT_TOPIC)
    with pytest.raises(ConfigError, match=r"camera_info' is sensor_msgs/msg/CameraInfo, not sensor_msgs/msg/Image"):
        s.open_source(bag, left_topic="/stereo/left/camera_info", right_topic=rec.RIGHT_TOPIC)
    with pytest.raises(ConfigError, match="the right topic is missing"):
        s.open_source(bag, left_topic=rec.LEFT_TOPIC)
    # swapped topics are honoured
    with s.open_source(bag, left_topic=rec.RIGHT_TOPIC, right_topic=rec.LEFT_TOPIC, max_frames=3) as b:
        f = next(iter(b))
        assert np.array_equal(f.left, cv2.imread(str(root / "right" / "000000.png"), cv2.IMREAD_UNCHANGED))
        assert len(list(b)) == 3
    bad = root / "broken.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(ConfigError, match="broken.mcap: cannot read as a ROS 2 bag or MCAP"):
        s.open_source(bad)


def test_bag_with_other_image_topics_needs_names(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    img = _img(0)
    with Writer(tmp_path / "b3", version=8) as w:
        for topic in ("/a/image", "/b/image", "/c/image"):
            conn = w.add_connection(topic, Image.__msgtype__, typestore=ts)
            for k, enc in enumerate(("mono8", "rgb8")):
                data = img if enc == "mono8" else np.dstack([img, img // 2, img // 4])
                m = Image(header=Header(stamp=Time(sec=10, nanosec=k * 1000), frame_id="x"), height=40, width=60,
                          encoding=enc, is_bigendian=0, step=60 * (1 if enc == "mono8" else 3),
                          data=np.ascontiguousarray(data).reshape(-1))
                w.write(conn, 10 * 10**9 + k * 1000, ts.serialize_cdr(m, Image.__msgtype__))
    with pytest.raises(ConfigError, match=r"b3: 3 image topics, cannot choose two: give --left-topic and --right-topic"):
        s.open_source(tmp_path / "b3")
    with s.open_source(tmp_path / "b3", left_topic="/a/image", right_topic="/c/image") as b:
        frames = list(b)
        assert b.calibration() is None
    assert len(frames) == 2 and all(f.ok for f in frames)
    assert np.array_equal(frames[0].left, img)
    rgb = frames[1].right  # rgb8 decoded to BGR
    assert rgb.shape == (40, 60, 3) and np.array_equal(rgb[..., 2], img) and np.array_equal(rgb[..., 0], img // 4)


def test_video_source(small_recording):
    root, truth = small_recording
    lv, rv = (root / n for n in truth.files["videos"])
    src_ = s.open_source(left_video=lv, right_video=rv)
    assert isinstance(src_, s.VideoSource) and src_.frame_count == 10 and src_.fps == pytest.approx(30)
    frames = _frames(src_)
    assert len(frames) == 10 and all(f.ok for f in frames)  # the video's dropped/corrupt frames are black
    assert frames[4].left.max() == 0 and frames[6].right.max() == 0
    assert [f.time_s for f in frames] == pytest.approx(truth.time_s)
    _same_images([f for f in frames if not truth.black[f.index]], root)  # FFV1 is lossless
    with pytest.raises(ConfigError, match=r"nope.mkv: video file not found"):
        s.open_source(left_video=lv, right_video=root / "nope.mkv")
    with pytest.raises(ConfigError, match="give both --left-video and --right-video"):
        s.open_source(left_video=lv)
    short = root / "short.mkv"
    rec.generate(rec.RecordingConfig(n_frames=3)).write(root / "short", formats=("video",))
    (root / "short" / "left.mkv").rename(short)
    with pytest.raises(ConfigError, match=r"has 10 frames and .*short.mkv has 3"):
        s.open_source(left_video=lv, right_video=short)
    junk = root / "junk.mkv"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(ConfigError, match=r"junk.mkv.*cannot open the video"):
        s.open_source(left_video=junk, right_video=rv)


def test_camera_source_same_path_as_video(small_recording):
    root, truth = small_recording
    lv, rv = (str(root / n) for n in truth.files["videos"])
    src_ = s.open_source(cameras=f"{lv},{rv}")
    assert isinstance(src_, s.CameraSource)
    frames = _frames(src_)
    # 10 frames, then failed grabs (flagged, naming the camera) until max_failures in a row
    assert [f.ok for f in frames] == [True] * 10 + [False] * src_.max_failures
    assert "grab failed or timed out" in frames[-1].error and lv in frames[-1].error
    t = [f.time_s for f in frames]
    assert t[0] == 0 and all(b >= a for a, b in zip(t, t[1:]))  # capture clock
    _same_images([f for f in frames[:10] if not truth.black[f.index]], root)
    with s.open_source(cameras=[lv, rv], max_frames=2) as c:
        assert len(list(c)) == 2
    with pytest.raises(ConfigError, match="cameras: expected two devices"):
        s.open_source(cameras="0")
    with pytest.raises(ConfigError, match=r"cannot open the camera '/nonexistent/cam.mkv'"):
        s.open_source(cameras=f"/nonexistent/cam.mkv,{rv}")


def test_folder_source_on_recording(small_recording):
    root, truth = small_recording
    frames = _frames(s.open_source(root))
    assert [f.ok for f in frames] == (~truth.flagged).tolist()
    assert frames[4].left is None and "dropped" in frames[4].error
    assert frames[6].right is None and "000006.png" in frames[6].error and "corrupt" in frames[6].error


def test_damaged_mcap(small_recording, tmp_path):
    root, truth = small_recording
    data = bytearray((root / truth.files["mcap"]).read_bytes())
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match="cut.mcap: cannot read as a ROS 2 bag or MCAP file"):
        s.open_source(cut)
    # bytes overwritten in the middle: the frames before are good, then one flagged frame ends the stream
    mid = tmp_path / "mid.mcap"
    i = len(data) // 2
    data[i : i + len(data) // 10] = b"\xff" * (len(data) // 10)
    mid.write_bytes(bytes(data))
    frames = _frames(s.open_source(mid))
    assert 2 <= len(frames) < 10 and "mid.mcap: the bag cannot be read further" in frames[-1].error
    assert not frames[-1].ok and all(f.ok for f in frames[:2])


# --------------------------------------------------------------------------------------------
# pairing invariant and the ROS image decoder
# --------------------------------------------------------------------------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, derandomize=True)
@given(n=st.integers(2, 12), missing=st.lists(st.tuples(st.integers(0, 11), st.booleans()), max_size=6))
def test_folder_pairing_flags_exactly_the_missing_images(tmp_path_factory, n, missing):
    root = _folder(tmp_path_factory.mktemp("pair"), n)
    gone = {(k, left) for k, left in missing if k < n}
    for k, left in gone:
        (root / ("left" if left else "right") / f"{k:04d}.png").unlink()
    both = {k for k in range(n) if (k, True) in gone and (k, False) in gone}
    n_left, n_right = n - sum(lf for _, lf in gone), n - sum(not lf for _, lf in gone)
    common = n - len({k for k, _ in gone})
    if min(n_left, n_right) == 0:
        with pytest.raises(ConfigError, match="no image files"):
            s.FolderSource(root)
        return
    if 2 * common < max(n_left, n_right):  # too few shared names: by position, equal counts only
        if n_left != n_right:
            with pytest.raises(ConfigError, match=f"left/ has {n_left} images and right/ has {n_right}"):
                s.FolderSource(root)
        else:
            assert s.FolderSource(root).paired_by == "position"
        return
    frames = _frames(s.FolderSource(root))
    kept = [k for k in range(n) if k not in both]  # a frame missing on both sides is not known to the folder
    assert len(frames) == len(kept) and [f.index for f in frames] == list(range(len(kept)))
    for f, k in zip(frames, kept):
        assert (f.left is None) == ((k, True) in gone) and (f.right is None) == ((k, False) in gone)
        assert f.ok == ((k, True) not in gone and (k, False) not in gone)
        if f.left is not None:
            assert np.array_equal(f.left, _img(k))


class _Msg:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_image_from_ros_encodings():
    rng = np.random.default_rng(1)
    g8 = rng.integers(0, 256, (5, 7), dtype=np.uint8)
    pad = np.zeros((5, 3), np.uint8)
    # row padding (step > width) is skipped
    m = _Msg(encoding="mono8", height=5, width=7, step=10, is_bigendian=0, data=np.hstack([g8, pad]).ravel())
    assert np.array_equal(s.image_from_ros(m), g8)
    g16 = rng.integers(0, 65536, (5, 7), dtype=np.uint16)
    for big, dt in ((0, "<u2"), (1, ">u2")):
        m = _Msg(encoding="mono16", height=5, width=7, step=14, is_bigendian=big,
                 data=np.frombuffer(g16.astype(dt).tobytes(), np.uint8))
        out = s.image_from_ros(m)
        assert out.dtype == np.uint16 and np.array_equal(out, g16)
    bgr = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    for enc, arr in (("bgr8", bgr), ("rgb8", bgr[..., ::-1]), ("bgra8", np.dstack([bgr, g8])),
                     ("rgba8", np.dstack([bgr[..., ::-1], g8]))):
        m = _Msg(encoding=enc, height=5, width=7, step=7 * arr.shape[2], is_bigendian=0, data=np.ascontiguousarray(arr).ravel())
        assert np.array_equal(s.image_from_ros(m), bgr), enc
    raw = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    m = _Msg(encoding="bayer_rggb8", height=6, width=8, step=8, is_bigendian=0, data=raw.ravel())
    assert np.array_equal(s.image_from_ros(m), cv2.cvtColor(raw, cv2.COLOR_BayerBG2BGR))
    ok, png = cv2.imencode(".png", g8)
    assert np.array_equal(s.image_from_ros(_Msg(format="png", data=png.ravel())), g8)
    from stereovs.errors import StereovsError

    with pytest.raises(StereovsError, match="unsupported image encoding 'yuv422'"):
        s.image_from_ros(_Msg(encoding="yuv422", height=5, width=7, step=14, is_bigendian=0, data=np.zeros(70, np.uint8)))
    with pytest.raises(StereovsError, match="does not fit its 34 bytes"):
        s.image_from_ros(_Msg(encoding="mono8", height=5, width=7, step=7, is_bigendian=0, data=np.zeros(34, np.uint8)))
    with pytest.raises(StereovsError, match="cannot decode the compressed image"):
        s.image_from_ros(_Msg(format="jpeg", data=np.zeros(10, np.uint8)))
