"""Stream benchmark: ``stereovs track`` latency per stereo frame, and its accuracy per disturbance and per source.

``run() -> dict``; ``python benchmarks/bench_stream.py`` prints it as JSON. Single thread for
OpenCV (``cv2.setNumThreads(1)``) and for BLAS (``threadpoolctl``: the 200×200 ``np.dot``
baseline then measures one core, as the stream loop uses, instead of two BLAS threads fighting
over the cores with other processes).

Latency (decode excluded, as ``latency_ms`` in ``frames.csv``): the frames are rendered in
memory first, then one :meth:`StreamTracker.process` per frame is timed — grey conversion,
tracking of both images, reconstruction, pose (linear + Gauss–Newton on the image
residuals), the law (``pbvs-euclidean``) — on a slow approach (``frames`` frames) of the
thesis triangle (3 lines) and of the triangle beside a rectangle (7 lines), in 600×400
images (thesis optics) and in 1280×720 images (f = 2400 px, same 0.2 m baseline). The
first frame (detection + association) is reported apart (``*_acquire_ms``). Baselines in the
same process, timed after every frame (interleaved, so under the same machine load): the
tracker's own ``StereoLineTracker.update`` of that frame (``ratio_to_tracker_update``: what
the stream loop — pose, refinement, law, bookkeeping — adds to the tracking) and a 200×200
float64 ``np.dot`` (as in ``bench_vision``; ``ratio_to_np_dot``); ratios of the medians.
``cpu_ms_*``: the thread's CPU time per frame (``time.thread_time``), which leaves out the
time the process waits for a core on a loaded machine (the wall-clock ``ms_*`` do not); the
baselines in CPU time too (``*_cpu_ms_median``, ``ratio_to_*_cpu``: CPU time over CPU time, the
comparison that still holds when other processes share the cores). Keys read by ``stereovs bench``: ``stream_track_ms_median``,
``stream_track_ms_p99``, ``stream_fps`` (frames per second of processing, 1000 / mean
latency), for the 3-line 600×400 case; the others are under ``latency``.

Accuracy (``accuracy``, skipped with ``accuracy=False``): the recordings of
:mod:`stereovs.vision.recording` (30 frames, 600×400, start ≈ 20° and 0.15 m from the goal),
taught on their ``taught/`` frames, tracked with ``pbvs-euclidean``; per disturbance (in memory,
flagged frames as a source flags them) and, for all disturbances at once, per source (image
folder, FFV1 videos, ROS 2 bag, MCAP: written to a temporary folder and read back through
:func:`stereovs.vision.sources.open_source`). Errors of the estimated ``T_desired_current``
against the ground truth, over the frames with a pose: median and worst rotation (deg) and
translation (mm), and the status counts.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from stereovs.geometry import se3, so3
from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import StereoRig
from stereovs.vision import recording, render as rd
from stereovs.vision.sources import StereoFrame, open_source
from stereovs.vision.stream_track import StreamSettings, StreamTracker
from stereovs.vision.teach import teach

DISTURBANCES = {
    "clean": dict(),
    "noise σ=2": dict(noise_sigma=2.0),
    "textured background": dict(texture=True, noise_sigma=1.0),
    "lighting 1 → 0.6": dict(gain_end=0.6, noise_sigma=1.0),
    "motion blur": dict(motion_blur_substeps=5, blur_sigma=0.5, noise_sigma=1.0),
    "edge occluded 4 frames": dict(occluded_line=1, occluded_frames=(10, 11, 12, 13), noise_sigma=1.0),
    "dropped + corrupt frame": dict(dropped_frame=9, corrupt_frame=20, noise_sigma=1.0),
}


#: the latency sequence's start, T_desired_current = exp(xi0) (m, rad), reached linearly in twist
APPROACH_XI0 = np.concatenate([[0.04, -0.03, -0.08], np.radians([3.0, -5.0, 8.0])])


def _rig(width, height):
    f = 1200.0 if width == 600 else 2400.0
    K = np.array([[f, 0, width / 2.0], [0, f, height / 2.0], [0, 0, 1]])
    return StereoRig(Camera(K, np.eye(3), np.zeros(3), width, height, "left"),
                     Camera(K, np.eye(3), np.array([-0.2, 0.0, 0.0]), width, height, "right"))


def _scene(n_lines):
    """3 lines: the thesis triangle frontal at 1 m before the rig's midpoint, tilted 10°; 7 lines: a
    smaller triangle beside a rectangle, centred in the two images' common field, so that every
    vertex stays ≥ 30 px inside both images along the whole approach (checked in
    ``tests/vision/test_bench_stream_scene.py``; an
    earlier layout had a rectangle edge leave the left image in 31 of 150 frames, which timed
    re-detection attempts rather than 7 tracked lines)."""
    if n_lines == 3:
        return rd.triangle(0.1).transformed(T=se3.make(so3.exp(np.radians([10.0, 0, 0])), np.array([0.1, 0.0, 1.0])))
    tri = rd.triangle(0.06).transformed(T=se3.make(np.eye(3), np.array([0.018, 0.0, 1.0])))
    rect = rd.rectangle(0.08, 0.05, 30.0).transformed(T=se3.make(np.eye(3), np.array([0.133, 0.01, 1.0])))
    return rd.PlanarObject((tri.polygons[0], rect.polygons[0]), (None, None), "tri+rect")


def _frames(rig, scene, n, xi0, seed):
    out = []
    for k in range(n):
        T = se3.exp(xi0 * (1.0 - k / max(n - 1, 1)))
        L, R = rd.render_stereo(rig, scene.transformed(T=se3.inverse(T)), rng=seed + k, noise_sigma=2.0, blur_sigma=1.0)
        out.append(StereoFrame(k, k / 75.0, L.image, R.image))
    return out


def _timeit(f, n):
    ts = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        f()
        ts[i] = time.perf_counter() - t
    return ts * 1e3


def latency(width, height, n_lines, frames) -> dict:
    rig = _rig(width, height)
    scene = _scene(n_lines)
    still = _frames(rig, scene, 3, np.zeros(6), 1000)
    tgt = teach(still, rig)
    xi0 = APPROACH_XI0
    seq = _frames(rig, scene, frames, xi0, 0)
    eng = StreamTracker(rig, tgt, StreamSettings())
    A = np.random.default_rng(0).normal(size=(200, 200))
    res, upd, dots, cpu, upd_cpu, dots_cpu = [], [], [], [], [], []
    for f in seq:
        # interleaved baselines, under the same machine load as the frame: the tracker's own
        # update of the frame just processed (what the stream loop adds to it) and np.dot,
        # each in wall-clock and in thread CPU time
        c0 = time.thread_time()
        res.append(eng.process(f))
        cpu.append((time.thread_time() - c0) * 1e3)
        c0 = time.thread_time()
        upd.append(_timeit(lambda: eng.tracker.update(f.left, f.right), 1)[0])
        upd_cpu.append((time.thread_time() - c0) * 1e3)
        c0 = time.thread_time()
        dots.append(_timeit(lambda: np.dot(A, A), 1)[0])
        dots_cpu.append((time.thread_time() - c0) * 1e3)
    lat = np.array([r.latency_ms for r in res])
    track = lat[1:]
    status = [r.status for r in res]
    return {"image_size": [width, height], "taught_lines": tgt.n_lines, "frames": frames,
            "tracker_update_ms_median": float(np.median(upd[1:])),
            "ratio_to_tracker_update": float(np.median(track) / np.median(upd[1:])),
            "np_dot_ms_median": float(np.median(dots[1:])),
            "ratio_to_np_dot": float(np.median(track) / np.median(dots[1:])),
            "ms_median": float(np.median(track)), "ms_p99": float(np.percentile(track, 99)), "ms_max": float(track.max()),
            "cpu_ms_median": float(np.median(cpu[1:])), "cpu_ms_p99": float(np.percentile(cpu[1:], 99)),
            "tracker_update_cpu_ms_median": float(np.median(upd_cpu[1:])),
            "ratio_to_tracker_update_cpu": float(np.median(cpu[1:]) / np.median(upd_cpu[1:])),
            "np_dot_cpu_ms_median": float(np.median(dots_cpu[1:])),
            "ratio_to_np_dot_cpu": float(np.median(cpu[1:]) / np.median(dots_cpu[1:])),
            "fps": float(1000.0 / track.mean()), "acquire_ms": float(lat[0]),
            "lines_tracked_min": int(min(r.n_lines for r in res[1:])),
            "status_counts": {s: status.count(s) for s in sorted(set(status))}}


def _errors(results, truth) -> dict:
    e = []
    for r, T in zip(results, truth.T_desired_current):
        if r.T_des_cur is not None:
            a, b = se3.pose_errors(r.T_des_cur, T)
            e.append((np.degrees(a), b * 1e3))
    e = np.array(e).reshape(-1, 2)
    status = [r.status for r in results]
    return {"frames": len(results), "with_pose": len(e),
            "rotation_deg_median": float(np.median(e[:, 0])) if len(e) else None,
            "rotation_deg_worst": float(e[:, 0].max()) if len(e) else None,
            "translation_mm_median": float(np.median(e[:, 1])) if len(e) else None,
            "translation_mm_worst": float(e[:, 1].max()) if len(e) else None,
            "status_counts": {s: status.count(s) for s in sorted(set(status))}}


def _memory_frames(rec):
    cfg = rec.truth.config
    out = []
    for k in range(cfg.n_frames):
        t = k / cfg.fps
        if k == cfg.dropped_frame:
            out.append(StereoFrame(k, t, None, rec.right[k], "dropped"))
        elif k == cfg.corrupt_frame:
            out.append(StereoFrame(k, t, rec.left[k], None, "corrupt"))
        else:
            out.append(StereoFrame(k, t, rec.left[k], rec.right[k]))
    return out


def _taught(rec):
    return teach([StereoFrame(i, 0.0, l, r) for i, (l, r) in enumerate(zip(rec.taught_left, rec.taught_right))],
                 rec.truth.rig)


def accuracy() -> dict:
    out = {"per_disturbance": {}, "per_source": {}}
    for name, cfg in DISTURBANCES.items():
        rec = recording.generate(recording.RecordingConfig(**cfg))
        eng = StreamTracker(rec.truth.rig, _taught(rec))
        out["per_disturbance"][name] = _errors([eng.process(f) for f in _memory_frames(rec)], rec.truth)
    rec = recording.generate(recording.RecordingConfig.disturbed())
    eng = StreamTracker(rec.truth.rig, _taught(rec))
    out["per_disturbance"]["all at once"] = _errors([eng.process(f) for f in _memory_frames(rec)], rec.truth)
    with tempfile.TemporaryDirectory() as d:
        truth = rec.write(d)
        tgt = _taught(rec)
        sources = {"folder": dict(path=d), "video (FFV1)": dict(left_video=str(Path(d) / truth.files["videos"][0]),
                                                               right_video=str(Path(d) / truth.files["videos"][1])),
                   "ROS 2 bag": dict(path=str(Path(d) / truth.files["bag"]), left_topic=recording.LEFT_TOPIC,
                                     right_topic=recording.RIGHT_TOPIC),
                   "MCAP": dict(path=str(Path(d) / truth.files["mcap"]), left_topic=recording.LEFT_TOPIC,
                                right_topic=recording.RIGHT_TOPIC)}
        for name, kw in sources.items():
            with open_source(**kw) as src:
                eng = StreamTracker(truth.rig, tgt)
                out["per_source"][name] = _errors([eng.process(f) for f in src], truth)
    return out


def run(frames: int = 300, accuracy_table: bool = True) -> dict:
    with threadpool_limits(limits=1):
        return _run(frames, accuracy_table)


def _run(frames: int, accuracy_table: bool) -> dict:
    cv2.setNumThreads(1)
    A = np.random.default_rng(0).normal(size=(200, 200))
    base = float(np.median(_timeit(lambda: np.dot(A, A), 200)))
    out: dict = {"baseline_np_dot_200_ms_median": base, "latency": {}}
    for (w, h) in ((600, 400), (1280, 720)):
        for n in (3, 7):
            out["latency"][f"{w}x{h}_{n}_lines"] = latency(w, h, n, frames)
    main = out["latency"]["600x400_3_lines"]
    out["stream_track_ms_median"] = main["ms_median"]
    out["stream_track_ms_p99"] = main["ms_p99"]
    out["stream_fps"] = main["fps"]
    hd = out["latency"]["1280x720_3_lines"]
    out["stream_track_1280x720_ms_median"] = hd["ms_median"]
    out["stream_track_1280x720_ms_p99"] = hd["ms_p99"]
    out["stream_1280x720_fps"] = hd["fps"]
    out["stream_track_ratio_to_np_dot"] = main["ratio_to_np_dot"]
    out["stream_track_ratio_to_tracker_update"] = main["ratio_to_tracker_update"]
    out["stream_target_ms"] = {"median": 3.0, "p99": 6.0, "real_time_75fps": 1000.0 / 75.0}
    if accuracy_table:
        out["accuracy"] = accuracy()
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
