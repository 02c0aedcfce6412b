import json

import cv2
import numpy as np
import pytest

from stereovs.cli.main import main
from stereovs.geometry import plucker
from stereovs.vision import render as r
from stereovs.vision.calibration import write_opencv_stereo


@pytest.fixture(scope="module")
def files(tmp_path_factory, left_origin_rig):
    d = tmp_path_factory.mktemp("cli")
    scene = r.thesis_scene().transformed(t=[0.1, 0.0, 0.0])  # in front of the middle of the baseline
    L, R = r.render_stereo(left_origin_rig, scene, rng=0, noise_sigma=2, blur_sigma=0.8)
    cv2.imwrite(str(d / "left.png"), cv2.cvtColor(L.image, cv2.COLOR_GRAY2BGR))  # colour file
    cv2.imwrite(str(d / "right.png"), R.image)
    cv2.imwrite(str(d / "small.png"), R.image[:300, :500])
    write_opencv_stereo(d / "calib.yml", left_origin_rig)
    (d / "bad.yml").write_text("%YAML:1.0\nK1: [1, 2\n")
    return d, scene


def test_detect_json_matches_ground_truth(files, capsys):
    d, scene = files
    code = main(["detect", str(d / "left.png"), str(d / "right.png"), "--calib", str(d / "calib.yml"), "--json",
                 "--min-length", "60"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and len(out["lines"]) == 3
    E = scene.edges
    vg, wg = plucker.from_points(E[:, 0], E[:, 1])
    for ln in out["lines"]:
        v, w = np.array(ln["v"]), np.array(ln["w"])
        assert plucker.is_valid(v, w, 1e-9)
        k = int(np.argmax(np.abs(vg @ v)))
        s = np.sign(vg[k] @ v)
        assert abs(vg[k] @ v) > np.cos(np.radians(0.3))
        assert np.linalg.norm(s * wg[k] - w) < 2e-3
        X = np.array(ln["endpoints"])
        dist = np.linalg.norm(X[:, None] - E[k][None], axis=-1).min(1)
        assert np.all(dist < 0.015)
        assert np.array(ln["left"]).shape == (2, 2) and np.array(ln["right"]).shape == (2, 2)
        assert 0 < ln["conditioning"] <= 1


@pytest.mark.parametrize(
    "args,pattern",
    [
        (["missing.png", "right.png", "--calib", "calib.yml"], "missing.png: image file not found"),
        (["left.png", "small.png", "--calib", "calib.yml"], "differ in size"),
        (["small.png", "small.png", "--calib", "calib.yml"], "calibration .* is for 600×400"),
        (["left.png", "right.png", "--calib", "bad.yml"], "bad.yml: cannot parse"),
        (["left.png", "right.png", "--calib", "nocalib.yml"], "nocalib.yml: calibration file not found"),
    ],
)
def test_detect_errors_exit_2(files, capsys, args, pattern):
    d, _ = files
    argv = ["detect"] + [str(d / a) if a.endswith((".png", ".yml")) else a for a in args]
    assert main(argv) == 2
    import re

    assert re.search(pattern, capsys.readouterr().err)
