"""Speed of the robot-in-the-loop step: SimulatedArm (FK + Jacobian + DLS + saturation + Euler).

``run()`` returns a dict of figures measured in this process (best of several repeats, so
that other load on the machine inflates them as little as possible):

* ``simulated_arm_steps_per_s`` — :meth:`SimulatedArm.step` under a rig-twist command, one
  Viper 650;
* ``baseline_loop_steps_per_s`` — the same step written the plain way: one 4×4 DH matrix
  per joint built with ``math`` and chained with ``@``, Jacobian columns from per-joint
  cross products, ``numpy.linalg.pinv`` (no damping), per-joint saturation and clamping
  loops; ``ratio_vs_baseline`` = first / second;
* ``fk_only_calls_per_s`` — :meth:`DHRobot.fk_rig` alone (the floor of any step);
* ``batched_arm_steps_per_s`` — :func:`rate_step` on ``batch`` arms in lockstep, counted
  in arm-steps per second, and ``batch_speedup`` against the single-arm step.

No figure is asserted anywhere; ``python benchmarks/bench_robot.py`` prints the JSON.
"""

from __future__ import annotations

import json
import math
import platform
import time

import numpy as np

from stereovs.robot import RateControlConfig, SimulatedArm, rate_step, resolve_rate, viper650


def _best_rate(fn, n: int, repeats: int = 5) -> float:
    """Calls per second of ``fn`` (best of ``repeats`` runs of ``n`` calls)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def _baseline_step(table, limits, T_n_rig, q, twist, dt):
    """The plain per-joint version of one resolved-rate step; returns ``(q_new, q̇_applied)``."""
    a, d, alpha, off = table
    T = np.eye(4)
    origins, axes = [], []
    for i in range(len(q)):
        origins.append(T[:3, 3].copy())
        axes.append(T[:3, 2].copy())
        th = q[i] + off[i]
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha[i]), math.sin(alpha[i])
        A = np.array([[ct, -st * ca, st * sa, a[i] * ct],
                      [st, ct * ca, -ct * sa, a[i] * st],
                      [0.0, sa, ca, d[i]],
                      [0.0, 0.0, 0.0, 1.0]])
        T = T @ A
    T = T @ T_n_rig
    p, R = T[:3, 3], T[:3, :3]
    J = np.zeros((6, len(q)))
    for i in range(len(q)):
        J[:3, i] = R.T @ np.cross(axes[i], p - origins[i])
        J[3:, i] = R.T @ axes[i]
    qd = np.linalg.pinv(J) @ twist
    lo, hi, vmax = limits
    scale = 1.0
    for i in range(len(q)):
        if abs(qd[i]) > vmax[i]:
            scale = min(scale, vmax[i] / abs(qd[i]))
    out = q.copy()
    for i in range(len(q)):
        out[i] = min(max(q[i] + scale * qd[i] * dt, lo[i]), hi[i])
    return out, scale * qd


def run(n_steps: int = 2000, batch: int = 1000) -> dict:
    robot = viper650()
    q0 = np.radians([10.0, -60.0, 150.0, 5.0, 40.0, 20.0])
    twist = np.array([0.01, -0.02, 0.015, 0.05, -0.03, 0.02])
    dt = 1e-4  # tiny steps: the arm stays near q0 for the whole benchmark

    arm = SimulatedArm(robot, q0, keep_records=False)
    arm.send_rig_velocity(twist)
    sim = _best_rate(lambda: arm.step(dt), n_steps)

    table = (robot.a, robot.d, robot.alpha, robot.theta_offset)
    limits = (robot.lower, robot.upper, robot.speed_limits)
    T_n_rig = robot.T_last_flange @ robot.T_flange_rig_matrix
    state = {"q": q0.copy()}

    def base():
        state["q"], _ = _baseline_step(table, limits, T_n_rig, state["q"], twist, dt)

    baseline = _best_rate(base, n_steps)
    # the two steps compute the same thing away from singularities (no damping there)
    qd_dls, _, _, _ = resolve_rate(robot.jacobian_rig(q0), twist, RateControlConfig())
    _, qd_base = _baseline_step(table, limits, T_n_rig, q0, twist, dt)
    agree = float(np.max(np.abs(qd_dls - qd_base)))

    fk = _best_rate(lambda: robot.fk_rig(q0), n_steps)

    qb = robot.random_configurations(0, (batch,), margin=0.1)
    twb = np.broadcast_to(twist, (batch, 6))
    cfg = RateControlConfig()
    bstate = {"q": qb}

    def batched():
        bstate["q"], _ = rate_step(robot, bstate["q"], twb, dt, cfg)

    batched_rate = _best_rate(batched, max(5, n_steps // 100)) * batch

    return {
        "arm": robot.name,
        "simulated_arm_steps_per_s": round(sim, 1),
        "simulated_arm_us_per_step": round(1e6 / sim, 2),
        "baseline_loop_steps_per_s": round(baseline, 1),
        "baseline_loop_us_per_step": round(1e6 / baseline, 2),
        "ratio_vs_baseline": round(sim / baseline, 3),
        "fk_only_calls_per_s": round(fk, 1),
        "batch": batch,
        "batched_arm_steps_per_s": round(batched_rate, 1),
        "batch_speedup": round(batched_rate / sim, 2),
        "max_joint_speed_difference_vs_baseline_rad_s": agree,
        "n_steps": n_steps,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
