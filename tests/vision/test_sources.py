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
