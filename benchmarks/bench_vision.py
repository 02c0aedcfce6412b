"""Vision benchmark: line accuracy (tracker, LSD, Cramér–Rao floor) and latency.

``run() -> dict``; ``python benchmarks/bench_vision.py`` prints it as JSON. Single thread
(``cv2.setNumThreads(1)``). Accuracy: thesis triangle (edges ≈ 205 px), contrast 200,
noise σ ∈ {2, 5}, blur ∈ {0, 1.5} px, 10 seeds; offset = distance of the measured line from
the true one at the true segment mid-point (px, RMS), angle in degrees (RMS). The floor is
``σ / (contrast · √length)`` px for the offset and ``σ √12 / (contrast · length^1.5)`` rad
for the angle. Latency: one ``StereoLineTracker.update`` of 3 lines in both 600×400 images
(reconstruction included), 300 updates, and its measurement share alone
(``vision_track_lines_ms_median``: one ``track_lines`` batch of the 6 lines of both images);
full-image LSD detection; each with a baseline measured in the same run (a fixed 200×200
float64 ``np.dot``) and the ratio.

Image-in-the-loop servoing (``servo``): pbvs-euclidean on ``fig3_4_euclidean`` with
``[measurement] mode = "images"`` (rods, contrast 200, blur σ = 1 px, sensor noise σ = 5 grey
levels) against the ideal-line engine in the same process, on the same starts:

* ``image_iterations_per_s`` — one run, servo iterations per second (render both images +
  track + reconstruct + law + integrate), and ``image_measure_ms_median`` — the measurer's
  share (render, track, reconstruct) per iteration;
* ``ideal_iterations_per_s`` — the same loop with ideal lines through the thesis noise model
  (the half-width that gives the tracker's RMS line error, below), and
  ``image_rate_ratio_to_ideal`` = image / ideal;
* ``final_error_ratio_image_to_ideal`` — over ``runs`` runs: the RMS of the final rotation and
  translation errors, image mode over ideal mode, at an equal line-error budget (the
  ideal-line noise ``equivalent_noise_pixel`` = √(3N/2) × the tracker's RMS distance from the
  true segments, N = 100 points, ``docs/vision.md``), and ``tail_error_ratio_image_to_ideal``
  — the same for the RMS error over the last 20 iterations of each run (the noise floor).

Sizes follow ``seeds`` and ``updates`` so that ``stereovs bench --quick`` stays short:
``runs = min(6, seeds)``, 150 iterations (20 when ``updates < 100``).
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
    # breakdown: the measurement alone (both images, one batch), as the update calls it
    segs, pol, idx = np.concatenate(trk.segments), np.concatenate(trk.polarity), np.repeat([0, 1], trk.n_lines)
    meas = _timeit(lambda: tr.track_lines([L.image, R.image], segs, pol, idx, trk.config, fit_segments=segs), updates)
    lsd = _timeit(lambda: det.detect(L.image, "lsd", refine=False), 50)
    dmed = float(np.median(base))
    out["baseline_np_dot_200_ms_median"] = dmed
    out["vision_track_update_ms_median"] = float(np.median(upd))
    out["vision_track_update_ms_p99"] = float(np.percentile(upd, 99))
    out["vision_track_lines_ms_median"] = float(np.median(meas))
    out["vision_detect_ms_median"] = float(np.median(lsd))
    for k in ("vision_track_update_ms_median", "vision_track_update_ms_p99", "vision_detect_ms_median"):
        out[k.replace("_ms_", "_ratio_to_np_dot_")] = out[k] / dmed
    out["vision_track_update_ratio_to_lsd"] = out["vision_track_update_ms_median"] / out["vision_detect_ms_median"]
    out["vision_track_update_target_ms"] = 2.0
    out["servo"] = _servo(runs=max(1, min(6, seeds)), iterations=150 if updates >= 100 else 20)
    for k in ("image_iterations_per_s", "image_rate_ratio_to_ideal", "final_error_ratio_image_to_ideal"):
        out[f"vision_servo_{k}"] = out["servo"][k]
    return out


def _servo(runs: int, iterations: int) -> dict:
    from stereovs.sim import engine, scenario

    made, times = [], []
    orig = engine.make_measurer

    def make(*args, **kwargs):  # keep the measurer and time its calls
        m = orig(*args, **kwargs)
        f = m.measure

        def timed(*a):
            t = time.perf_counter()
            r_ = f(*a)
            times.append(time.perf_counter() - t)
            return r_

        m.measure = timed
        made.append(m)
        return m

    engine.make_measurer = make
    try:
        over = [f"iterations={iterations}"]
        sc_img = scenario.load("fig3_4_euclidean", over + ['measurement.mode="images"', "measurement.sensor_noise_grey=5.0"])
        T0 = np.repeat(sc_img.T_rig_obj_initial[None], runs, 0)
        img = engine.simulate(sc_img, T0, run_ids=np.arange(runs))
        acc = made[-1].line_error_summary()
        a = float(np.sqrt(3.0 * 100 / 2.0) * acc["rms_distance_px"])
        sc_ideal = scenario.load("fig3_4_euclidean", over + [f"noise.pixel={a}", "noise.points_per_line=100"])
        ideal = engine.simulate(sc_ideal, T0, run_ids=np.arange(runs))
        # rates: one run each
        times.clear()
        t = time.perf_counter()
        one = engine.simulate(sc_img, T0[:1], run_ids=[0], record=False)
        t_img = (time.perf_counter() - t) / (one.iterations[0] + 1)
        meas = float(np.median(times)) * 1e3
        t = time.perf_counter()
        one_l = engine.simulate(sc_ideal, T0[:1], run_ids=[0], record=False)
        t_ideal = (time.perf_counter() - t) / (one_l.iterations[0] + 1)
    finally:
        engine.make_measurer = orig

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x))))

    def tail(res, key, n=20):
        h = res.history[key]
        return rms(np.concatenate([h[max(i - n, 0) : i + 1, b] for b, i in enumerate(res.iterations)]))

    return {
        "scenario": "fig3_4_euclidean", "law": sc_img.law, "runs": runs, "sensor_noise_grey": 5.0,
        "image_status": [str(x) for x in img.status], "ideal_status": [str(x) for x in ideal.status],
        "image_reached_goal": bool(img.reached_goal.all()), "ideal_reached_goal": bool(ideal.reached_goal.all()),
        "tracker_rms_distance_px": acc["rms_distance_px"], "tracker_rms_offset_px": acc["rms_offset_px"],
        "tracker_rms_angle_deg": acc["rms_angle_deg"], "equivalent_noise_pixel": a,
        "image_final_rotation_deg_rms": rms(img.final_rotation_error_deg),
        "image_final_translation_m_rms": rms(img.final_translation_error_m),
        "ideal_final_rotation_deg_rms": rms(ideal.final_rotation_error_deg),
        "ideal_final_translation_m_rms": rms(ideal.final_translation_error_m),
        "final_error_ratio_image_to_ideal": {
            "rotation": rms(img.final_rotation_error_deg) / rms(ideal.final_rotation_error_deg),
            "translation": rms(img.final_translation_error_m) / rms(ideal.final_translation_error_m),
        },
        "tail_error_ratio_image_to_ideal": {
            "rotation": tail(img, "rotation_error_deg") / tail(ideal, "rotation_error_deg"),
            "translation": tail(img, "translation_error_m") / tail(ideal, "translation_error_m"),
        },
        "image_iterations_per_s": 1.0 / t_img,
        "image_measure_ms_median": meas,
        "ideal_iterations_per_s": 1.0 / t_ideal,
        "image_rate_ratio_to_ideal": t_ideal / t_img,
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
