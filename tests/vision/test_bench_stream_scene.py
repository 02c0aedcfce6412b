"""The latency benchmark's scenes (``benchmarks/bench_stream.py``) keep every line in both
images along the whole approach, so that its figures time tracking, not re-detection."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from stereovs.geometry import se3

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("bench_stream", ROOT / "benchmarks" / "bench_stream.py")
bs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bs)


@pytest.mark.parametrize("size", [(600, 400), (1280, 720)])
@pytest.mark.parametrize("n_lines", [3, 7])
def test_every_vertex_stays_inside_both_images(size, n_lines):
    """≥ 30 px for the 7-line scene (its docstring's claim); the thesis triangle ≥ 10 px."""
    rig, scene = bs._rig(*size), bs._scene(n_lines)
    assert sum(len(p) for p in scene.polygons) == n_lines
    margins = []
    for k in range(150):  # the latency sequence's poses
        T = se3.exp(bs.APPROACH_XI0 * (1.0 - k / 149))
        for P in scene.transformed(T=se3.inverse(T)).polygons:
            for cam in rig.cameras:
                h = cam.to_camera(P) @ cam.K.T
                px = h[:, :2] / h[:, 2:3]
                margins.append(min(px[:, 0].min(), px[:, 1].min(), cam.width - 1 - px[:, 0].max(),
                                   cam.height - 1 - px[:, 1].max()))
    assert min(margins) >= (30.0 if n_lines == 7 else 10.0), min(margins)
