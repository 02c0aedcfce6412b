"""The Viper 650 in the simulator's loop: closed loops, placement, IK start, safety, outputs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from stereovs.control import registry
from stereovs.control.pbvs_euclidean import PBVSEuclidean
from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.robot.plant_spec import DEFAULT_Q_DESIRED_DEG, SAFETY_OUTCOMES, parse_spec
from stereovs.robot.sim_plant import ViperPlant
from stereovs.sim import scenario as S
from stereovs.sim.engine import simulate
from stereovs.sim.outputs import write_run

TRIANGLE = [
    [[-0.0342, -0.0940, 0.0], [-0.0643, 0.0766, 0.0]],
    [[-0.0643, 0.0766, 0.0], [0.0985, 0.0174, 0.0]],
    [[0.0985, 0.0174, 0.0], [-0.0342, -0.0940, 0.0]],
]


def scenario(robot=None, law="pbvs-euclidean", lines=TRIANGLE, initial=((0.03, -0.02, 1.12), (5.0, -6.0, 8.0)),
             desired=((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)), **top):
    data = {
        "law": law, "iterations": 700, "dt": 0.04, "gain": 1.0,
        "object": {"lines": [list(map(list, s)) for s in lines]},
        "initial": {"translation": list(initial[0]), "rotation": list(initial[1])},
        "desired": {"translation": list(desired[0]), "rotation": list(desired[1])},
        "robot": {"model": "viper650", **(robot or {})},
    }
    data.update(top)
    return S.from_dict(data, source="test.toml", name="test")


def pbvs_laws():
    names = registry.names()
    laws = [("pbvs-euclidean", TRIANGLE, {})]
    if "pbvs-plucker" in names:
        laws.append(("pbvs-plucker", TRIANGLE, {}))
    if "pbvs-two-lines" in names:
        laws.append(("pbvs-two-lines", TRIANGLE[:2], {}))
    return laws


# (law, start): the Plücker distance law curves the rig path, so its start is mostly a
# rotation about the optical axis and a retreat (a general start of this size leaves the images)
STARTS = {
    "pbvs-euclidean": ((0.03, -0.02, 1.12), (5.0, -6.0, 8.0)),
    "pbvs-plucker": ((0.0, 0.0, 1.15), (3.0, 0.0, -12.0)),
    "pbvs-two-lines": ((0.0, 0.0, 1.1), (2.0, -2.0, 8.0)),
}


def world_T_obj(r, sc):
    """T_world_obj implied by the recorded start joints and rig pose."""
    robot = parse_spec(sc.robot, sc.source).robot()
    q0 = np.radians(r.history["robot_q_deg"][0, 0])
    return robot, robot.fk_rig(q0) @ se3.inverse(r.history["T_obj_rig"][0, 0])


@pytest.mark.parametrize("law,lines,opts", pbvs_laws(), ids=[x[0] for x in pbvs_laws()])
def test_each_pbvs_law_reaches_the_goal_through_the_viper(law, lines, opts):
    # joint speeds limited to 3% of the Viper's: the whole q̇ is scaled at the start
    sc = scenario({"speed_fraction": 0.03}, law=law, lines=lines, initial=STARTS[law])
    r = simulate(sc)
    assert r.status[0] == "converged", (r.status, r.iterations)
    assert r.reached_goal[0]
    assert r.initial_translation_error_m[0] > 0.08 and r.initial_rotation_error_deg[0] > 7.0  # a real displacement
    assert r.final_translation_error_m[0] < 1e-6 and r.final_rotation_error_deg[0] < 1e-6
    h = r.history
    assert np.any(h["robot_joint_speed_scale"][:, 0] < 1.0)  # the saturation was active
    assert not h["robot_clamped"].any()
    # joint speeds within the (reduced) limits at every step
    limits = np.degrees(parse_spec(sc.robot, sc.source).robot().speed_limits) * 0.03
    assert np.all(np.abs(h["robot_qd_deg_s"][:, 0]) <= limits * (1 + 1e-12))
    # the rig pose is the forward kinematics of the recorded joints, in the object frame
    robot, T_wo = world_T_obj(r, sc)
    T_fk = se3.inverse(T_wo) @ robot.fk_rig(np.radians(h["robot_q_deg"][:, 0]))
    np.testing.assert_allclose(T_fk, h["T_obj_rig"][:, 0], atol=1e-9)
    # the desired rig pose sits at the default desired joints (automatic placement)
    np.testing.assert_allclose(h["robot_q_deg"][-1, 0], DEFAULT_Q_DESIRED_DEG, atol=1e-4)


def test_a_scenario_with_only_initial_and_desired_runs_with_the_viper():
    sc = scenario()  # [robot] holds only model = "viper650"
    assert sc.robot == {"model": "viper650"}
    r = simulate(sc)
    assert r.status[0] == "converged" and r.reached_goal[0]
    robot, T_wo = world_T_obj(r, sc)
    # the object is placed so that the desired rig pose is at the well-conditioned default joints
    T_des = T_wo @ se3.inverse(sc.T_rig_obj_desired)
    np.testing.assert_allclose(robot.fk_rig(np.radians(DEFAULT_Q_DESIRED_DEG)), T_des, atol=1e-9)  # IK tolerance
    smin = np.linalg.svd(robot.jacobian_rig(np.radians(DEFAULT_Q_DESIRED_DEG)), compute_uv=False)[-1]
    assert smin > 0.1
    # the start joints put the rig at the [initial] pose (IK)
    np.testing.assert_allclose(r.history["T_obj_rig"][0, 0], se3.inverse(sc.T_rig_obj_initial), atol=1e-9)


def test_an_unreachable_start_is_a_clear_config_error():
    with pytest.raises(ConfigError, match=r"test\.toml: robot: the start rig pose \(\[initial\]\) is out of reach "
                                          r"of the Viper 650.*position residual"):
        scenario(initial=((0.0, 0.0, 1.6), (0.0, 0.0, 0.0)))  # 0.6 m above the goal: beyond the reach


def test_start_joints_place_the_object_and_a_conflicting_placement_is_named():
    q0 = [-8.0, -50.0, 160.0, 3.0, 78.0, -17.0]
    sc = scenario({"q_initial_deg": q0})
    r = simulate(sc)
    assert r.status[0] == "converged" and r.reached_goal[0]
    np.testing.assert_allclose(r.history["robot_q_deg"][0, 0], q0)
    with pytest.raises(ConfigError, match=r"robot\.q_initial_deg: with the given object placement.*\[initial\] translation"):
        scenario({"q_initial_deg": q0, "object_translation_m": [0.4, 0.0, -0.8]})


def test_a_given_object_placement_solves_start_and_goal_by_ik():
    robot = parse_spec({"model": "viper650"}, "x").robot()
    T_wo = robot.fk_rig(np.radians(DEFAULT_Q_DESIRED_DEG)) @ se3.make(np.eye(3), [0.0, 0.0, 1.0])
    rv = np.degrees(so3.log(T_wo[:3, :3]))
    sc = scenario({"object_translation_m": T_wo[:3, 3].tolist(), "object_rotation_deg": rv.tolist()})
    r = simulate(sc)
    assert r.status[0] == "converged" and r.final_translation_error_m[0] < 1e-6
    np.testing.assert_allclose(r.history["robot_q_deg"][-1, 0], DEFAULT_Q_DESIRED_DEG, atol=1e-4)
    placed = {"object_translation_m": T_wo[:3, 3].tolist(), "object_rotation_deg": rv.tolist()}
    with pytest.raises(ConfigError, match=r"robot: the desired rig pose \(\[desired\]\) is out of reach"):
        scenario(placed, initial=((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)), desired=((0.0, 0.0, 1.6), (0.0, 0.0, 0.0)))


@pytest.mark.parametrize("robot,needle", [
    ({"model": "viper650", "speed": 1}, r"robot\.speed: unknown key"),
    ({"model": "viper650", "speed_fraction": 1.5}, r"robot\.speed_fraction: must be ≤ 1 \(got 1\.5\)"),
    ({"model": "viper650", "q_initial_deg": [0, 90, 0, 0, 0, 0]}, r"robot\.q_initial_deg: joint 2 = 90° is outside"),
    ({"model": "viper650", "q_desired_deg": [0, 0, 0]}, r"robot\.q_desired_deg: must be a list of 6"),
    ({"model": "viper650", "workspace_min_m": [0, 0, 0]}, r"robot\.workspace_max_m: a box workspace needs both"),
    ({"model": "viper650", "workspace_min_m": [0, 0, 0], "workspace_max_m": [1, -1, 1]}, r"robot\.workspace_max_m: must exceed workspace_min_m"),
    ({"model": "viper650", "object_rotation_deg": [0, 0, 10]}, r"robot\.object_rotation_deg: needs object_translation_m"),
    ({"model": "viper650", "stop_at_joint_limit": 1}, r"robot\.stop_at_joint_limit: must be true or false"),
    ({"model": "viper650", "min_lines": 0}, r"robot\.min_lines: must be ≥ 1 \(got 0\)"),
    ({"model": "viper650", "max_linear_speed_m_s": -0.25}, r"robot\.max_linear_speed_m_s: must be > 0 \(got -0\.25\)"),
    ({"model": "viper650", "q_desired_deg": [0, -90, 180, 0, 0, 0]}, r"robot\.q_desired_deg: .*near a singularity"),
])
def test_robot_table_errors_name_the_file_and_key(robot, needle):
    with pytest.raises(ConfigError, match=r"test\.toml: " + needle):
        S.from_dict({
            "law": "pbvs-euclidean", "object": {"lines": TRIANGLE},
            "initial": {"translation": [0.0, 0.0, 1.05]}, "desired": {"translation": [0.0, 0.0, 1.0]},
            "robot": robot,
        }, source="test.toml")


# --- safety inside the closed loop -----------------------------------------------------------
def test_joint_limit_approach_stops_the_run():
    free = simulate(scenario())
    q = free.history["robot_q_deg"][:, 0]
    assert q[-1, 2] - q[0, 2] > 40  # joint 3 climbs from ~155° to 220° (limit 256°)
    margin = 256.0 - 0.5 * (q[0, 2] + q[-1, 2])  # the margin is crossed half-way
    sc = scenario({"joint_margin_deg": float(margin)})
    r = simulate(sc)
    assert r.status[0] == "joint_limit"
    h = r.history
    qs = h["robot_q_deg"][:, 0]
    assert np.all(qs[:, 2] <= 256.0 - margin + 1e-9)
    assert r.iterations[0] < free.iterations[0]
    stop = list(h["robot_safety"][:, 0]).index("joint_limit")
    np.testing.assert_array_equal(h["robot_qd_deg_s"][stop, 0], 0.0)  # zero velocity: joints held
    np.testing.assert_array_equal(qs[stop], qs[stop - 1])


def test_workspace_bound_stops_the_run():
    free = simulate(scenario())
    z = free.history["robot_rig_world_m"][:, 0, 2]
    assert z[0] - z[-1] > 0.08  # the rig descends towards the object
    z_min = 0.5 * (z[0] + z[-1])
    r = simulate(scenario({"workspace_min_m": [-2.0, -2.0, float(z_min)], "workspace_max_m": [2.0, 2.0, 2.0]}))
    assert r.status[0] == "workspace"
    zs = r.history["robot_rig_world_m"][:, 0, 2]
    assert np.all(zs >= z_min)
    assert "workspace" in set(r.history["robot_safety"][:, 0])


class BrokenLaw(PBVSEuclidean):
    """pbvs-euclidean that outputs a NaN screw from its 4th call on (finite task norm)."""

    name = "broken-nan"

    def initial_state(self, batch):
        return {"calls": np.zeros(batch)}

    def step(self, obs, state):
        out, new = super().step(obs, state)
        calls = state["calls"] + 1
        tw = np.where((calls >= 4)[:, None], np.nan, out.twist)
        return type(out)(tw, out.task, out.task_norm, out.rotation_task_norm, out.translation_task_norm,
                         out.singular, out.joint_rates), dict(new, calls=calls)


def test_a_non_finite_command_stops_the_run(monkeypatch):
    laws = dict(registry._laws())
    laws["broken-nan"] = BrokenLaw
    monkeypatch.setattr(registry, "_laws", lambda: laws)
    r = simulate(scenario(law="broken-nan"))
    assert r.status[0] == "non_finite_command"
    h = r.history
    q = h["robot_q_deg"][:, 0]
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(h["T_obj_rig"]))
    np.testing.assert_array_equal(q[-1], q[-2])  # the arm held its joints
    assert list(h["robot_safety"][:, 0]).count("non_finite_command") == 1


def axis_rotation_scenario(robot):
    """A pure rotation of 10° about the optical axis: joint 6 alone has to move."""
    return scenario(robot, initial=((0.0, 0.0, 1.0), (0.0, 0.0, 10.0)))


def test_joint_clamps_are_recorded_and_the_safety_stop_comes_first(tmp_path):
    free = simulate(axis_rotation_scenario({"q_initial_deg": [0.0, -80.0, 220.0, 0.0, 40.0, 0.0]}))
    q = free.history["robot_q_deg"][:, 0]
    d6 = q[-1, 5] - q[0, 5]
    assert abs(abs(d6) - 10.0) < 1e-4 and np.abs(q[-1, :5] - q[0, :5]).max() < 1e-4
    q6 = 355.0 * np.sign(d6)  # 5° from the limit in the direction of motion
    start = [0.0, -80.0, 220.0, 0.0, 40.0, q6]
    r = simulate(axis_rotation_scenario({"q_initial_deg": start, "stop_at_joint_limit": False}))
    h = r.history
    assert h["robot_clamped"][:, 0, 5].any() and not h["robot_clamped"][:, 0, :5].any()
    assert np.abs(h["robot_q_deg"][:, 0, 5]).max() == pytest.approx(360.0, abs=1e-9)
    assert not r.reached_goal[0]
    stopped = simulate(axis_rotation_scenario({"q_initial_deg": start}))
    assert stopped.status[0] == "joint_limit" and not stopped.history["robot_clamped"].any()
    # outputs: joint trajectories, clamps and safety events in trajectory.csv and summary.json
    sc = axis_rotation_scenario({"q_initial_deg": start, "stop_at_joint_limit": False})
    summary = write_run(tmp_path, sc, r, figures=True)
    with open(tmp_path / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cols = rows[0].keys()
    for j in range(1, 7):
        assert f"robot_q_deg_{j}" in cols and f"robot_clamped_{j}" in cols and f"robot_qd_deg_s_{j}" in cols
    assert "robot_safety" in cols and "robot_joint_speed_scale" in cols
    assert float(rows[0]["robot_q_deg_6"]) == pytest.approx(q6)
    assert sum(int(x["robot_clamped_6"]) for x in rows) == int(h["robot_clamped"][:, 0, 5].sum()) > 0
    js = json.loads((tmp_path / "summary.json").read_text())
    assert js == json.loads(json.dumps(summary))
    rb = js["robot"]
    assert rb["clamped_steps"] > 0 and rb["clamped_steps_per_joint"][5] == rb["clamped_steps"]
    assert rb["q_initial_deg"] == pytest.approx(start)
    assert rb["arm"] == "Viper 650" and rb["safety_stop"] is None
    assert "robot_joints.png" in js["figures"] and (tmp_path / "robot_joints.png").stat().st_size > 10_000
    out2 = tmp_path / "stopped"
    js2 = write_run(out2, axis_rotation_scenario({"q_initial_deg": start}), stopped, figures=False)
    assert js2["status"] == "joint_limit" and js2["robot"]["safety_stop"] == "joint_limit"
    assert {"iteration": stopped.iterations[0], "outcome": "joint_limit"} in js2["robot"]["safety_events"]
    assert not (out2 / "robot_joints.png").exists()


def test_the_cartesian_speed_limit_holds_in_the_loop():
    r = simulate(scenario({"max_linear_speed_m_s": 0.05, "max_angular_speed_deg_s": 5.0}, iterations=1500))
    assert r.status[0] == "converged" and r.final_translation_error_m[0] < 1e-6
    p = r.history["robot_rig_world_m"][:, 0]
    speeds = np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.04
    # the joint velocity is held over the period, so the rig speed drifts from ‖V‖ by O(dt)
    assert speeds.max() <= 0.05 * 1.02 and speeds.max() > 0.045
    assert np.count_nonzero(r.history["robot_speed_scale"][:, 0] < 1) > 10


def test_batch_of_one_equals_the_batch_member():
    sc = scenario()
    T0 = np.stack([sc.T_rig_obj_initial,
                   se3.make(so3.from_rotvec_deg([-4.0, 3.0, -6.0]), [0.02, 0.01, 1.08]),
                   se3.make(so3.from_rotvec_deg([2.0, 2.0, 12.0]), [-0.02, 0.0, 1.1])])
    rb = simulate(sc, T_rig_obj_initial=T0)
    assert list(rb.status) == ["converged"] * 3
    for i in range(3):
        r1 = simulate(sc, T_rig_obj_initial=T0[i:i + 1], run_ids=[i])
        assert r1.status[0] == rb.status[i] and r1.iterations[0] == rb.iterations[i]
        n = r1.iterations[0] + 1
        np.testing.assert_allclose(r1.history["robot_q_deg"][:n, 0], rb.history["robot_q_deg"][:n, i], atol=1e-7)
        np.testing.assert_allclose(r1.history["T_obj_rig"][:n, 0], rb.history["T_obj_rig"][:n, i], atol=1e-9)


# --- the plant alone: hooks and measurement-side checks -------------------------------------
def plant(robot=None, B=2):
    sc = scenario(robot)
    return ViperPlant.from_table(dict(sc.robot), sc, np.broadcast_to(se3.inverse(sc.T_rig_obj_initial), (B, 4, 4)))


class Obs:
    def __init__(self, valid, rms):
        from stereovs.geometry.image_lines import ImageLineFit

        n = valid.shape[1]
        z = np.zeros(valid.shape)
        fit = ImageLineFit(np.zeros(valid.shape + (3,)), np.zeros(valid.shape + (2,)), np.zeros(valid.shape + (2,)),
                           z, z + 100, np.asarray(rms, float).reshape(-1, 1) * np.ones((1, n)))
        self.valid, self.fits_left, self.fits_right = valid, fit, fit


def test_measurement_health_hook_triggers_watchdog_lost_lines_and_low_quality():
    p = plant({"watchdog_s": 0.1, "min_lines": 3, "max_fit_residual_px": 0.5}, B=4)
    tw = np.tile([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], (4, 1))
    out = p.step(tw, 0.04, np.ones(4, bool)).outcome
    assert list(out) == ["watchdog"] * 4  # no measurement yet
    valid = np.array([[1, 1, 1], [1, 1, 0], [1, 1, 1], [1, 1, 1]], bool)
    p = plant({"watchdog_s": 0.1, "min_lines": 3, "max_fit_residual_px": 0.5}, B=4)
    p.observe(Obs(valid, [0.1, 0.1, 0.9, 0.1]), None, 0.0)
    q0 = p.q.copy()
    ps = p.step(tw, 0.04, np.array([True, True, True, False]))
    assert list(ps.outcome) == ["", "feature_lost", "low_quality", ""]
    np.testing.assert_array_equal(p.q[1:], q0[1:])  # stopped and inactive runs hold their joints
    assert np.abs(p.q[0] - q0[0]).max() > 0
    for _ in range(3):  # no new measurement for 0.12 s > 0.1 s
        ps = p.step(tw, 0.04, np.ones(4, bool))
    assert ps.outcome[0] == "watchdog"
    assert set(SAFETY_OUTCOMES) >= {"watchdog", "feature_lost", "low_quality", "joint_limit", "workspace",
                                    "non_finite_command", "singular"}


def test_object_joint_motor_limits_the_speed_as_a_whole_vector():
    p = plant({"object_joint_speed_deg_s": 10.0})
    q = np.zeros((2, 2))
    rates = np.radians([[20.0, -5.0], [4.0, 2.0]])
    q1 = p.step_object_joints(q, rates, 0.5)
    np.testing.assert_allclose(np.degrees(q1), [[5.0, -1.25], [2.0, 1.0]])
    free = plant()
    np.testing.assert_allclose(free.step_object_joints(q, rates, 0.5), rates * 0.5)


# --- the joint-rate model of the plant port (for the [visibility] layer) --------------------
def _fd_jacobian(robot, q, h=1e-6):
    """J_rig (6, 6) by central differences of the forward kinematics: column i is
    log(T(q − h eᵢ)⁻¹ T(q + h eᵢ)) / 2h (the rig's body screw per unit joint rate)."""
    J = np.empty((6, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        T_m, T_p = robot.fk_rig(q - e), robot.fk_rig(q + e)
        J[:, i] = se3.log(se3.inverse(T_m) @ T_p) / (2 * h)
    return J


@pytest.mark.parametrize("q_deg", [
    (0.0, -80.0, 220.0, 0.0, 40.0, 0.0),      # well conditioned: no damping
    (10.0, -60.0, 200.0, 30.0, 0.3, -20.0),   # 0.3° from the wrist singularity: damped
    (85.7, -87.3, 241.4, -25.2, 40.9, 105.2),  # the start of robot_viper650_joint_limit
])
def test_rate_map_against_finite_differences_of_the_kinematics(q_deg):
    """G of rate_map is the damped least-squares inverse of the arm's kinematics: with J by finite
    differences of fk_rig, (Jᵀ J + λ² I) G = Jᵀ; undamped, moving the joints by h G τ moves the rig
    by exp(h τ); and G τ is resolve_rate's joint velocity."""
    from stereovs.robot.control import RateControlConfig, damping_factor, resolve_rate
    from stereovs.robot.models import viper650
    from stereovs.robot.sim_plant import rate_map

    robot = viper650()
    cfg = RateControlConfig()
    q = np.radians(q_deg)
    J_fd = _fd_jacobian(robot, q)
    G = rate_map(robot.jacobian_rig(q), cfg)
    smin = np.linalg.svd(J_fd, compute_uv=False)[-1]
    lam = float(damping_factor(smin, cfg.sigma_threshold, cfg.max_damping))
    np.testing.assert_allclose((J_fd.T @ J_fd + lam * lam * np.eye(6)) @ G, J_fd.T, atol=2e-7)
    tau = np.random.default_rng(3).normal(size=6) * [0.05, 0.05, 0.05, 0.3, 0.3, 0.3]
    np.testing.assert_allclose(G @ tau, resolve_rate(robot.jacobian_rig(q), tau, cfg)[0], atol=1e-12)
    if lam == 0.0:
        h = 1e-5
        moved = se3.log(se3.inverse(robot.fk_rig(q - h * G @ tau)) @ robot.fk_rig(q + h * G @ tau)) / (2 * h)
        np.testing.assert_allclose(moved, tau, atol=1e-8)
    else:
        assert lam > 0.01 and np.linalg.norm(J_fd @ G - np.eye(6)) > 0.1  # damped: not the inverse


def test_the_plant_port_gives_the_joints_the_stop_range_and_the_rate_map():
    """joint_rate_model: the current joints, the range the joint-limit stop allows (the hard limits
    with stop_at_joint_limit = false) and rate_map(J_rig(q)); the next step's joint rates are G τ
    (no speed limit reached), batched with the same bits as the runs alone."""
    from stereovs.robot.control import RateControlConfig
    from stereovs.robot.sim_plant import rate_map

    sc = scenario({"joint_margin_deg": 5.0})
    T = np.stack([se3.inverse(sc.T_rig_obj_initial), se3.inverse(sc.T_rig_obj_initial @ se3.exp(np.array([0.01, 0, 0, 0, 0.03, 0])))])
    plant = ViperPlant.from_table(dict(sc.robot), sc, T)
    m = plant.joint_rate_model()
    robot = plant.robot
    np.testing.assert_array_equal(m.q, plant.q)
    np.testing.assert_allclose(m.lower, robot.lower + np.radians(5.0))
    np.testing.assert_allclose(m.upper, robot.upper - np.radians(5.0))
    np.testing.assert_array_equal(m.G, rate_map(robot.jacobian_rig(plant.q), RateControlConfig()))
    one = plant.joint_rate_model(np.array([1]))
    np.testing.assert_array_equal(one.G[0], m.G[1])
    np.testing.assert_array_equal(one.q[0], m.q[1])
    obs_ok = type("Obs", (), {"valid": np.ones((2, 3), bool), "fits_left": None, "fits_right": None})()
    plant.observe(obs_ok, None, 0.0)
    tau = np.array([[0.01, -0.02, 0.015, 0.05, -0.04, 0.03], [-0.01, 0.0, 0.02, 0.0, 0.05, -0.02]])
    q0 = plant.q.copy()
    plant.step(tau, sc.dt, np.ones(2, bool))
    np.testing.assert_allclose((plant.q - q0) / sc.dt, np.einsum("bij,bj->bi", m.G, tau), atol=1e-12)
    free = ViperPlant.from_table({**dict(sc.robot), "stop_at_joint_limit": False}, sc, T).joint_rate_model()
    np.testing.assert_array_equal(free.lower, robot.lower)
    np.testing.assert_array_equal(free.upper, robot.upper)
