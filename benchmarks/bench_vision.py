"""Vision benchmark: line accuracy (tracker, LSD, Cramér–Rao floor) and latency.

``run() -> dict``; ``python benchmarks/bench_vision.py`` prints it as JSON. Single thread
(``cv2.setNumThreads(1)``). Accuracy: thesis triangle (edges ≈ 205 px), contrast 200,
noise σ ∈ {2, 5}, blur ∈ {0, 1.5} px, 10 seeds; offset = distance of the measured line from
the true one at the true segment mid-point (px, RMS), angle in degrees (RMS). The floor is
``σ / (contrast · √length)`` px for the offset and ``σ √12 / (contrast · length^1.5)`` rad
for the angle. Latency: one ``StereoLineTracker.update`` of 3 lines in both 600×400 images
(reconstruction included), 300 updates; full-image LSD detection; each with a baseline
measured in the same run (a fixed 200×200 float64 ``np.dot``) and the ratio.
"""

from __future__ import annotations

import json
import time

import cv2
import numpy as np

from stereovs.geometry.stereo import StereoRig
from stereovs.vision import detect as det, render as r, track as tr
from stereovs.vision.pipeline import StereoLineTracker


def _errors(lines, view):
    mid = view.segments.mean(1)
    off = np.abs(np.einsum("nk,nk->n", mid, lines[:, :2]) + lines[:, 2])
    c = np.abs(np.einsum("nk,nk->n", lines[:, :2], view.lines[:, :2]))
    return off, np.degrees(np.arccos(np.clip(c, -1, 1)))


def _timeit(f, n):
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        f()
        ts[i] = time.perf_counter() - t
    return ts * 1e3


def run(seeds: int = 10, updates: int = 300) -> dict:
    cv2.setNumThreads(1)
    rig = StereoRig.thesis()
    scene = r.thesis_scene()
    out: dict = {"accuracy": []}
    for noise in (2.0, 5.0):
        for blur in (0.0, 1.5):
            acc = {"tracker": ([], []), "lsd": ([], [])}
            for s in range(seeds):
                v = r.render(rig.left, scene, noise_sigma=noise, blur_sigma=blur, rng=s)
                m = tr.track_lines(v.image, v.segments + np.array([1.5, -1.0]))
                o, a = _errors(m.lines, v)
                acc["tracker"][0].append(o)
                acc["tracker"][1].append(a)
                d = det.detect(v.image, "lsd", min_length=100, refine=False)
                for i in range(3):
                    k = int(np.argmin(np.abs(d.endpoints.mean(1) @ v.lines[i, :2] + v.lines[i, 2])))
                    o, a = _errors(d.lines[k : k + 1], type("V", (), {"segments": v.segments[i : i + 1], "lines": v.lines[i : i + 1]}))
                    acc["lsd"][0].append(o)
                    acc["lsd"][1].append(a)
            length = float(v.lengths.mean())
            row = {"noise": noise, "blur": blur, "contrast": 200.0, "edge_length_px": round(length, 1),
                   "crlb_offset_px": noise / (200.0 * np.sqrt(length)),
                   "crlb_angle_deg": float(np.degrees(noise * np.sqrt(12.0) / (200.0 * length**1.5)))}
            for name, (o, a) in acc.items():
                row[f"{name}_rms_offset_px"] = float(np.sqrt(np.mean(np.square(np.concatenate([np.ravel(x) for x in o])))))
                row[f"{name}_rms_angle_deg"] = float(np.sqrt(np.mean(np.square(np.concatenate([np.ravel(x) for x in a])))))
            row["tracker_over_crlb_offset"] = row["tracker_rms_offset_px"] / row["crlb_offset_px"]
            out["accuracy"].append(row)
    # latency
    A = np.random.default_rng(0).normal(size=(200, 200))
    base = _timeit(lambda: np.dot(A, A), 200)
    L, R = r.render_stereo(rig, scene, rng=0, noise_sigma=3, blur_sigma=1)
    trk = StereoLineTracker(rig)
    trk.initialise(L.image, R.image, model_segments=scene.edges)
    upd = _timeit(lambda: trk.update(L.image, R.image), updates)
    lsd = _timeit(lambda: det.detect(L.image, "lsd", refine=False), 50)
    dmed = float(np.median(base))
    out["baseline_np_dot_200_ms_median"] = dmed
    out["vision_track_update_ms_median"] = float(np.median(upd))
    out["vision_track_update_ms_p99"] = float(np.percentile(upd, 99))
    out["vision_detect_ms_median"] = float(np.median(lsd))
    for k in ("vision_track_update_ms_median", "vision_track_update_ms_p99", "vision_detect_ms_median"):
        out[k.replace("_ms_", "_ratio_to_np_dot_")] = out[k] / dmed
    out["vision_track_update_ratio_to_lsd"] = out["vision_track_update_ms_median"] / out["vision_detect_ms_median"]
    out["vision_track_update_target_ms"] = 2.0
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
