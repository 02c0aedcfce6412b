"""Figures in the thesis layout (e.g. Fig. 3.4): velocities, errors, trajectories; joints.

``servo.png``: a) rotation velocity (deg per unit time), b) rotation error θ (deg, ground
truth), c) rotation trajectory (θu components of the rig in the desired frame, deg),
d) translation velocity (m per unit time), e) translation error (mm, ground truth: errors
are in millimetres in every report), f) translation trajectory (rig origin in the desired
frame, m, 3D). ``tasks.png``: the law's task norms (log scale).
``joints.png`` for articulated objects: joint rates and angles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stereovs.geometry import so3


def pyplot_agg():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_run(out: Path, sc, result, run: int = 0) -> list[Path]:
    plt = pyplot_agg()
    h = result.history
    T = h["T_obj_rig"][:, run]
    Tdc = sc.T_rig_obj_desired @ T  # T_des_cur
    it = np.arange(T.shape[0])
    tw = h["twist"][:, run]
    thu = np.degrees(so3.log(Tdc[:, :3, :3]))
    pos = Tdc[:, :3, 3]
    title = f"{sc.name} — {sc.law}" + (f" (thesis Fig. {sc.meta['figure']})" if sc.meta.get("figure") else "")
    fig = plt.figure(figsize=(13, 7.5))
    fig.suptitle(f"{title}\nstatus {result.status[run]}, reached goal {bool(result.reached_goal[run])}, "
                 f"final errors {result.final_rotation_error_deg[run]:.3g}° / {result.final_translation_error_m[run] * 1e3:.3g} mm")
    lab = ["x", "y", "z"]
    ax = fig.add_subplot(2, 3, 1)
    for j in range(3):
        ax.plot(it, np.degrees(tw[:, 3 + j]), label=f"Ω{lab[j]}")
    ax.set(title="a) rotation velocity", xlabel="iteration", ylabel="deg / unit time")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 3, 2)
    ax.plot(it, h["rotation_error_deg"][:, run])
    ax.set(title="b) rotation error θ (ground truth)", xlabel="iteration", ylabel="deg")
    ax = fig.add_subplot(2, 3, 3)
    for j in range(3):
        ax.plot(it, thu[:, j], label=f"θu{lab[j]}")
    ax.set(title="c) rotation trajectory θu", xlabel="iteration", ylabel="deg")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 3, 4)
    for j in range(3):
        ax.plot(it, tw[:, j], label=f"V{lab[j]}")
    ax.set(title="d) translation velocity", xlabel="iteration", ylabel="m / unit time")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 3, 5)
    ax.plot(it, h["translation_error_m"][:, run] * 1e3)
    ax.set(title="e) translation error (ground truth)", xlabel="iteration", ylabel="mm")
    ax = fig.add_subplot(2, 3, 6, projection="3d")
    ax.plot(pos[:, 0], pos[:, 1], pos[:, 2])
    ax.scatter(*pos[0], color="tab:red", label="start")
    ax.scatter(0, 0, 0, color="tab:green", label="goal")
    ax.set(title="f) rig origin in the desired frame (m)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths = [out / "servo.png"]
    fig.savefig(paths[0], dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, name in (("task_norm", "‖e‖"), ("rotation_task_norm", "‖e_Ω‖"), ("translation_task_norm", "‖e_V‖")):
        y = np.asarray(h[key][:, run], float)
        ax.semilogy(it, np.where(y > 0, y, np.nan), label=name)
    ax.set(title=f"task norms — {sc.law}", xlabel="iteration")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "tasks.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    k = h["joints"].shape[-1]
    if k:
        fig, axes = plt.subplots(2, k, figsize=(5 * k, 6), squeeze=False)
        for j in range(k):
            axes[0, j].plot(it, np.degrees(h["joint_rates"][:, run, j]))
            axes[0, j].set(title=f"joint {j + 1} rate Ω_ψ", xlabel="iteration", ylabel="deg / unit time")
            axes[1, j].plot(it, np.degrees(h["joints"][:, run, j]), label="ψ")
            axes[1, j].axhline(np.degrees(sc.joints_desired[j]), color="k", ls="--", label="desired")
            axes[1, j].set(title=f"joint {j + 1} angle", xlabel="iteration", ylabel="deg")
            axes[1, j].legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "joints.png")
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths
