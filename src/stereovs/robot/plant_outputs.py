"""What the arm plant adds to a run's outputs: ``summary["robot"]`` and ``robot_joints.png``.

Called through :meth:`stereovs.robot.sim_plant.ViperPlant.write_outputs` (the
:class:`~stereovs.sim.ports.Plant` port) after :func:`stereovs.sim.outputs.write_run`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stereovs.geometry import se3, so3
from stereovs.robot.plant_spec import parse_spec
from stereovs.robot.safety_config import STOP_ORDER


def write_outputs(out_dir, scenario, result, summary: dict, figures: bool) -> None:
    """Add ``summary["robot"]`` (joints, clamps, saturation, safety events of run 0) and, with
    ``figures``, ``robot_joints.png`` (joint angles with limits, joint speeds with limits,
    clamp / saturation / safety-event marks)."""
    h = result.history
    if "robot_q_deg" not in h:
        return
    spec = parse_spec(dict(scenario.robot), scenario.source)
    robot = spec.robot()
    q = np.asarray(h["robot_q_deg"][:, 0], float)
    qd = np.asarray(h["robot_qd_deg_s"][:, 0], float)
    clamped = np.asarray(h["robot_clamped"][:, 0], int)
    jsc = np.asarray(h["robot_joint_speed_scale"][:, 0], float)
    ssc = np.asarray(h["robot_speed_scale"][:, 0], float)
    asc = np.asarray(h["robot_accel_scale"][:, 0], float)
    smin = np.asarray(h["robot_sigma_min"][:, 0], float)
    safety = [str(x) for x in h["robot_safety"][:, 0]]
    T_obj_rig0 = np.asarray(h["T_obj_rig"][0, 0], float)
    T_world_obj = robot.fk_rig(np.radians(q[0])) @ se3.inverse(T_obj_rig0)
    lo, hi = np.degrees(robot.lower), np.degrees(robot.upper)
    stops = [o.value for o in STOP_ORDER]
    events = [{"iteration": i, "outcome": s} for i, s in enumerate(safety) if s not in ("", "ok")]
    summary["robot"] = {
        "model": spec.model,
        "arm": robot.name,
        "object_world": {"translation_m": T_world_obj[:3, 3].tolist(),
                         "rotation_deg": np.degrees(so3.log(T_world_obj[:3, :3])).tolist()},
        "q_initial_deg": q[0].tolist(),
        "q_final_deg": q[-1].tolist(),
        "joint_range_deg": {"min": q.min(axis=0).tolist(), "max": q.max(axis=0).tolist()},
        "min_distance_to_joint_limits_deg": float(np.min(np.minimum(q - lo, hi - q))),
        "max_joint_speed_deg_s": np.max(np.abs(qd), axis=0).tolist(),
        "joint_speed_limits_deg_s": (np.degrees(robot.speed_limits) * spec.speed_fraction).tolist(),
        "clamped_steps": int(np.count_nonzero(clamped.any(axis=1))),
        "clamped_steps_per_joint": clamped.sum(axis=0).astype(int).tolist(),
        "joint_speed_saturated_steps": int(np.count_nonzero(jsc < 1.0)),
        "speed_limited_steps": int(np.count_nonzero(ssc < 1.0)),
        "accel_limited_steps": int(np.count_nonzero(asc < 1.0)),
        "min_sigma_min": float(np.min(smin)),
        "safety_stop": next((e["outcome"] for e in events if e["outcome"] in stops), None),
        "safety_events": events[:200],
        "safety_event_count": len(events),
    }
    if not figures:
        return
    from stereovs.sim.figures import pyplot_agg

    plt = pyplot_agg()
    it = np.arange(q.shape[0])
    t = it * scenario.dt
    fig, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    for j in range(q.shape[1]):
        line, = axes[0].plot(t, q[:, j], label=f"q{j + 1}")
        for lim in (lo[j], hi[j]):
            if q[:, j].min() - 30 < lim < q[:, j].max() + 30:
                axes[0].axhline(lim, color=line.get_color(), ls=":", lw=0.8)
        axes[1].plot(t, qd[:, j] / (np.degrees(robot.speed_limits[j]) * spec.speed_fraction), label=f"q̇{j + 1}")
    axes[0].set(title=f"{scenario.name} — {robot.name} joints (dotted: limits within 30°)", ylabel="deg")
    axes[0].legend(fontsize=8, ncol=6)
    axes[1].axhline(1.0, color="k", ls=":", lw=0.8)
    axes[1].axhline(-1.0, color="k", ls=":", lw=0.8)
    axes[1].set(title="joint speeds / speed limits", ylabel="fraction")
    axes[1].legend(fontsize=8, ncol=6)
    axes[2].plot(t, jsc, label="joint speed saturation factor")
    axes[2].plot(t, ssc, label="Cartesian speed limit factor")
    axes[2].plot(t, asc, label="acceleration limit factor")
    axes[2].plot(t, smin / max(float(np.max(smin)), 1e-12), label="σ_min(J_rig) (normalised)")
    ci = np.flatnonzero(clamped.any(axis=1))
    if ci.size:
        axes[2].scatter(t[ci], np.zeros(ci.size), marker="|", color="tab:red", label="joint clamped")
    for e in events:
        if e["outcome"] in stops:
            axes[2].axvline(t[e["iteration"]], color="tab:red", ls="--")
            axes[2].annotate(e["outcome"], (t[e["iteration"]], 0.5), rotation=90, fontsize=8, color="tab:red")
    axes[2].set(title="saturation, clamps and safety events", xlabel="time (s)", ylim=(-0.05, 1.1))
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    path = Path(out_dir) / "robot_joints.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    summary.setdefault("figures", []).append(path.name)
