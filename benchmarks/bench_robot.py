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

The arm in the simulator's loop (:class:`stereovs.robot.sim_plant.ViperPlant` driven by the
engine, pbvs-euclidean on the built-in ``robot_viper650_euclidean`` scenario, noise-free,
the stop rule disabled so that every run does ``loop_iterations`` steps), against the
perfect-integrator plant (``[robot] model = "none"``) in the same process:

* ``viper_loop_steps_per_s`` / ``integrator_loop_steps_per_s`` — one run, servo steps (measure
  + law + plant) per second, and ``viper_loop_ratio_vs_integrator``;
* ``viper_loop_batch_run_steps_per_s`` / ``integrator_loop_batch_run_steps_per_s`` —
  ``loop_batch`` runs in lockstep (start poses spread around the scenario's), run-steps per
  second, and ``viper_loop_batch_ratio_vs_integrator``.

The MuJoCo scene (:class:`stereovs.robot.mujoco_scene.MujocoStereoRenderer`, 600×400, the
white triangle, arm posed by IK from the rig pose) against the project's software renderer
(:func:`stereovs.vision.render.render`, exact area coverage, the same triangle in both
cameras) on the same ``frames`` rig poses:

* ``mujoco_stereo_frame_ms_median`` / ``_p99`` — both cameras of one stereo frame;
* ``software_stereo_frame_ms_median`` / ``_p99`` — the baseline, and
  ``mujoco_ratio_vs_software`` (median over median; > 1 means MuJoCo is faster);
* ``mujoco_gl`` — the GL back-end used; the MuJoCo figures are null (with a note) when MuJoCo
  or its GL libraries are missing.

Sizes: ``loop_iterations = n_steps // 10``, ``loop_batch = max(4, batch // 16)``,
``frames = max(5, n_steps // 40)`` (so ``stereovs bench --quick`` stays short).

No figure is asserted anywhere; ``python benchmarks/bench_robot.py`` prints the JSON.
"""

from __future__ import annotations

import json
import math
import platform
import time
import tomllib
from importlib import resources

import numpy as np

from stereovs.geometry import se3, so3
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


def _loop_scenario(model: str, iterations: int):
    """The built-in Viper scenario with the given plant, running exactly ``iterations`` steps."""
    from stereovs.sim import scenario as S

    text = (resources.files("stereovs") / "scenarios" / "robot_viper650_euclidean.toml").read_text(encoding="utf-8")
    data = tomllib.loads(text)
    data["iterations"] = int(iterations)
    data["stop"] = {"task_tolerance": 0.0, "settle_window": 10 * int(iterations) + 10}
    if model == "none":
        data["robot"] = {"model": "none"}
    return S.from_dict(data, source=f"<bench {model}>", name="bench")


def _loop_rate(sc, T0, repeats: int = 3) -> float:
    """Run-steps per second of the engine on the batch of start poses ``T0 (B, 4, 4)``."""
    from stereovs.sim.engine import simulate

    best = math.inf
    steps = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = simulate(sc, T_rig_obj_initial=T0, record=False)
        best = min(best, time.perf_counter() - t0)
        steps = int(np.sum(r.iterations))
    return steps / best


def _starts(sc, B: int) -> np.ndarray:
    """``B`` start poses (object in rig) within ±2° and ±1 cm of the scenario's start."""
    rng = np.random.default_rng(0)
    T = np.empty((B, 4, 4))
    for i in range(B):
        d = se3.make(so3.from_rotvec_deg(rng.uniform(-2, 2, 3)), rng.uniform(-0.01, 0.01, 3))
        T[i] = d @ sc.T_rig_obj_initial
    T[0] = sc.T_rig_obj_initial
    return T


def _quantiles_ms(times) -> tuple[float, float]:
    t = np.asarray(times) * 1e3
    return round(float(np.median(t)), 3), round(float(np.percentile(t, 99)), 3)


def _render_figures(frames: int) -> dict:
    """MuJoCo stereo frame time against the software renderer, on the same rig poses."""
    from stereovs.sim import scenario as S
    from stereovs.sim.measure import rig_frame_segments
    from stereovs.vision.render import render

    sc = S.load("robot_viper650_euclidean", ["measurement.mode='mujoco'", "measurement.object_style='polygon'"])
    T_des = se3.inverse(sc.T_rig_obj_desired)
    T_ini = se3.inverse(sc.T_rig_obj_initial)
    path = [se3.exp(s * se3.log(se3.inverse(T_des) @ T_ini)) for s in np.linspace(0.0, 1.0, frames)]
    poses = [T_des @ P for P in path]
    out: dict = {}
    try:
        from stereovs.robot.mujoco_scene import MujocoStereoRenderer

        src = MujocoStereoRenderer(sc)
        src.render(poses[0], sc.object.segments, 0)  # warm-up: GL context, shaders
        times = []
        for k, T in enumerate(poses):
            t0 = time.perf_counter()
            src.render(T, sc.object.segments, k)
            times.append(time.perf_counter() - t0)
        out["mujoco_stereo_frame_ms_median"], out["mujoco_stereo_frame_ms_p99"] = _quantiles_ms(times)
        out["mujoco_gl"] = src.spec.gl
        src.close()
    except Exception as exc:  # MuJoCo or Mesa missing: the loop figures still count
        out.update({"mujoco_stereo_frame_ms_median": None, "mujoco_stereo_frame_ms_p99": None, "mujoco_gl": None,
                    "mujoco_note": f"{type(exc).__name__}: {exc}"})
    times = []
    for T in poses:
        X = rig_frame_segments(T[None], sc.object.segments[None])[0]
        t0 = time.perf_counter()
        for cam in sc.rig.cameras:
            render(cam, [X[:, 0]], foreground=230.0, background=30.0, blur_sigma=1.0)
        times.append(time.perf_counter() - t0)
    out["software_stereo_frame_ms_median"], out["software_stereo_frame_ms_p99"] = _quantiles_ms(times)
    if out["mujoco_stereo_frame_ms_median"]:
        out["mujoco_ratio_vs_software"] = round(out["software_stereo_frame_ms_median"]
                                                / out["mujoco_stereo_frame_ms_median"], 3)
    out["frames"] = frames
    return out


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

    # --- the arm in the simulator's loop, against the perfect integrator --------------------
    iters = max(10, n_steps // 10)
    loop_batch = max(4, batch // 16)
    viper = _loop_scenario("viper650", iters)
    integ = _loop_scenario("none", iters)
    one = viper.T_rig_obj_initial[None]
    loop = {
        "loop_iterations": iters,
        "loop_batch": loop_batch,
        "viper_loop_steps_per_s": round(_loop_rate(viper, one), 1),
        "integrator_loop_steps_per_s": round(_loop_rate(integ, one), 1),
    }
    loop["viper_loop_ratio_vs_integrator"] = round(loop["viper_loop_steps_per_s"] / loop["integrator_loop_steps_per_s"], 3)
    many = _starts(viper, loop_batch)
    loop["viper_loop_batch_run_steps_per_s"] = round(_loop_rate(viper, many), 1)
    loop["integrator_loop_batch_run_steps_per_s"] = round(_loop_rate(integ, many), 1)
    loop["viper_loop_batch_ratio_vs_integrator"] = round(
        loop["viper_loop_batch_run_steps_per_s"] / loop["integrator_loop_batch_run_steps_per_s"], 3)
    loop["viper_loop_batch_speedup_vs_one_run"] = round(
        loop["viper_loop_batch_run_steps_per_s"] / loop["viper_loop_steps_per_s"], 2)
    render_figs = _render_figures(max(5, n_steps // 40))

    return {
        **loop,
        **render_figs,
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
