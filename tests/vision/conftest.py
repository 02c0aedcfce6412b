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


@pytest.fixture(scope="session")
def small_recording(tmp_path_factory):
    """A 10-frame disturbed recording (texture, lighting, noise, motion blur, edge 1 occluded on
    frames 2–3, frame 4 dropped, frame 6 corrupt) written in every format: ``(root, truth)``
    (``truth.files`` relative to ``root``)."""
    from stereovs.vision import recording as rec

    cfg = rec.RecordingConfig.disturbed(n_frames=10, occluded_frames=(2, 3), dropped_frame=4, corrupt_frame=6,
                                        motion_blur_substeps=4, shutter=0.3, taught_frames=2)
    root = tmp_path_factory.mktemp("recording")
    return root, rec.write_recording(root, cfg)
