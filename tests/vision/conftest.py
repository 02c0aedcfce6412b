import numpy as np
import pytest

from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import render as r


@pytest.fixture(scope="session")
def rig():
    return StereoRig.thesis()


@pytest.fixture(scope="session")
def left_origin_rig():
    """The thesis rig with its origin at the left camera (as a loaded calibration has)."""
    K = np.array([[1200.0, 0, 300], [0, 1200, 200], [0, 0, 1]])
    return StereoRig(Camera(K, np.eye(3), np.zeros(3), 600, 400, "left"),
                     Camera(K, np.eye(3), np.array([-0.2, 0, 0]), 600, 400, "right"))


@pytest.fixture(scope="session")
def scene():
    return r.thesis_scene()


def line_errors(lines, gt_lines, gt_segments):
    """(offset at the GT segment mid-points in px, angle in deg) of measured vs true lines."""
    mid = gt_segments.mean(1)
    off = np.abs(np.einsum("nk,nk->n", mid, lines[:, :2]) + lines[:, 2])
    c = np.abs(np.einsum("nk,nk->n", lines[:, :2], gt_lines[:, :2]))
    ang = np.degrees(np.arccos(np.clip(c, -1, 1)))
    return off, ang
