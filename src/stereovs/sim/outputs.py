"""Writing a run: ``summary.json``, ``trajectory.csv`` and the figures.

``trajectory.csv`` has one row per iteration, every column's unit in its name: the rig pose
in the object (world) frame (``x_m`` … translation in metres, ``rx_deg`` … rotation vector in
degrees), the commanded screw (``vx_m`` … V in metres per unit time, ``wx_deg`` … Ω in degrees
per unit time), the task norms (the law's units), the ground-truth errors against the desired
pose (``rotation_error_deg``, ``translation_error_m``), the object's joint angles and rates
(``joint1_deg``, ``joint1_rate_deg`` per unit time) for articulated objects, and the values a
robot plant records (``robot_<key>`` columns, units in the plant's keys, e.g. ``robot_q_deg_1``).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from stereovs import jsonio

from stereovs.geometry import so3
from stereovs.sim.engine import BatchResult
from stereovs.sim.plant import plant_class
from stereovs.sim.scenario import Scenario


def trajectory_rows(result: BatchResult, run: int = 0):
    h = result.history
    T = h["T_obj_rig"][:, run]
    n_it = T.shape[0]
    rv = np.degrees(so3.log(T[:, :3, :3]))
    k = h["joints"].shape[-1]
    extra = sorted(key for key in h if key.startswith("robot_"))
    extra_cols, extra_vals = [], []
    for key in extra:  # plant values (e.g. robot joints): one column per component
        a = np.asarray(h[key])[:, run].reshape(n_it, -1)
        extra_cols += [key] if a.shape[1] == 1 else [f"{key}_{j + 1}" for j in range(a.shape[1])]
        extra_vals.append(a)
    extra_mat = np.concatenate(extra_vals, axis=1) if extra_vals else np.zeros((n_it, 0))
    header = (
        ["iteration", "x_m", "y_m", "z_m", "rx_deg", "ry_deg", "rz_deg", "vx_m", "vy_m", "vz_m", "wx_deg", "wy_deg", "wz_deg",
         "task_norm", "rotation_task_norm", "translation_task_norm", "rotation_error_deg", "translation_error_m"]
        + [f"joint{i + 1}_deg" for i in range(k)] + [f"joint{i + 1}_rate_deg" for i in range(k)] + extra_cols
    )
    rows = []
    for i in range(n_it):
        tw = h["twist"][i, run]
        rows.append(
            [i, *T[i, :3, 3], *rv[i], *tw[:3], *np.degrees(tw[3:]), h["task_norm"][i, run],
             h["rotation_task_norm"][i, run], h["translation_task_norm"][i, run],
             h["rotation_error_deg"][i, run], h["translation_error_m"][i, run],
             *np.degrees(h["joints"][i, run]), *np.degrees(h["joint_rates"][i, run]), *extra_mat[i]]
        )
    return header, rows


def write_run(out_dir: str | Path, sc: Scenario, result: BatchResult, figures: bool = True) -> dict:
    """Write summary.json, trajectory.csv and (optionally) the figures of run 0; return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = result.run_summary(0)
    summary.update(
        {
            "scenario": sc.name,
            "source": sc.source,
            "figure": sc.meta.get("figure"),
            "title": sc.meta.get("title"),
            "noise_pixel": sc.noise.pixel,
            "calibration_error": not sc.calibration_error.is_zero,
            "desired_features": sc.desired_features,
            "gains": {"translation": sc.gains.translation, "rotation": sc.gains.rotation, "joint": sc.gains.joint},
            "goal_tolerance": {"rotation_deg": sc.stop.goal_rotation_deg, "translation_m": sc.stop.goal_translation_m},
        }
    )
    header, rows = trajectory_rows(result, 0)
    with open(out / "trajectory.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(header)
        for r in rows:
            wr.writerow([f"{x:.10g}" if isinstance(x, float) else x for x in r])
    if figures:
        from stereovs.sim.figures import plot_run

        summary["figures"] = [p.name for p in plot_run(out, sc, result, 0)]
    # the plant adds its own outputs (summary entries, figures): stereovs.sim.ports.Plant.write_outputs
    plant_class(sc.robot.get("model", "none"), sc.source).write_outputs(out, sc, result, summary, figures)
    with open(out / "summary.json", "w") as f:
        jsonio.dump(summary, f, indent=2)  # strict JSON: NaN/inf (e.g. after singular) → null
    return summary
