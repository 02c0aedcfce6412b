"""The rendered 3D mode: MuJoCo scene from the DH table, camera conventions, closed loop."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.robot import viper650, viper850
from stereovs.robot import gl_libraries
from stereovs.robot import mujoco_scene as ms
from stereovs.sim import scenario as S
from stereovs.sim.engine import simulate
from stereovs.sim.measure import rig_frame_segments
from stereovs.vision.rods import rod_generators

mujoco = ms.import_mujoco((os.environ.get("MUJOCO_GL") or "egl").lower())
GL = os.environ["MUJOCO_GL"]

MUJOCO_MODE = ["measurement.mode='mujoco'", "measurement.object_style='polygon'"]


def robot_scenario(extra=()):
    return S.load("robot_viper650_euclidean", MUJOCO_MODE + list(extra))


# --- the generated scene ------------------------------------------------------------------
@pytest.mark.parametrize("model", [viper650, viper850])
def test_the_generated_arm_is_the_dh_model(model):
    robot = model()
    rig = S.load("fig3_4_euclidean").rig
    seg = np.asarray(S.load("robot_viper650_euclidean").object.segments)
    xml = ms.build_mjcf(robot, rig, se3.make(np.eye(3), [0.4, 0.0, -0.8]), seg, ms.SceneSpec())
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"q{i + 1}") for i in range(6)]
    np.testing.assert_allclose(m.jnt_range[jid], np.column_stack([robot.lower, robot.upper]), atol=1e-8)
    assert m.nu == 6 and np.all(m.actuator_biastype == 1)  # velocity actuators (bias −kv q̇)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], robot.speed_limits, rtol=1e-8)
    rig_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "rig_mount")
    for q in robot.random_configurations(5, (6,)):
        d.qpos[m.jnt_qposadr[jid]] = q
        mujoco.mj_forward(m, d)
        T = se3.make(d.xmat[rig_body].reshape(3, 3), d.xpos[rig_body])
        np.testing.assert_allclose(T, robot.fk_rig(q), atol=1e-9)
        for i, cam in enumerate(rig.cameras):  # cameras: MuJoCo (−z forward, y up) → ours (z forward, y down)
            c = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam.name)
            T_cam = se3.make(d.cam_xmat[c].reshape(3, 3) @ ms.GL_FLIP, d.cam_xpos[c])
            np.testing.assert_allclose(T_cam, robot.fk_rig(q) @ se3.inverse(cam.T_cam_rig), atol=1e-9)


def test_quaternions_round_trip():
    R = so3.exp(np.random.default_rng(0).normal(size=(50, 3)) * 1.5)
    R = np.concatenate([R, np.stack([np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])])
    for r in R:
        q = ms.quat_wxyz(r)
        out = np.zeros(9)
        mujoco.mju_quat2Mat(out, q)
        np.testing.assert_allclose(out.reshape(3, 3), r, atol=1e-12)


def edge_offsets(img, pa, pb, bright, dark, window=5, trim=12, span=(0.0, 1.0)):
    """Signed distances (px) between a rendered step edge and the line through ``pa → pb``
    (OpenCV pixels), measured row by row or column by column by area coverage, over the
    fraction ``span`` of the segment less ``trim`` px at its ends."""
    d = pb - pa
    a, b = -d[1], d[0]
    nrm = np.hypot(a, b)
    a, b = a / nrm, b / nrm
    c = -(a * pa[0] + b * pa[1])
    I = np.clip((img.astype(float) - dark) / (bright - dark), 0.0, 1.0)
    L = np.linalg.norm(d)
    out = []
    lo_s, hi_s = max(span[0], trim / L), min(span[1], 1 - trim / L)
    for s in np.linspace(lo_s, hi_s, max(int((hi_s - lo_s) * L), 2)):
        x, y = pa + s * d
        if abs(a) >= abs(b):
            row = int(round(y))
            xe = -(b * row + c) / a
            lo = int(np.floor(xe)) - window
            f = I[row, lo:lo + 2 * window + 2]
            xm = (lo + 2 * window + 1.5) - f.sum() if f[-1] > f[0] else (lo - 0.5) + f.sum()
            out.append(a * (xm - xe))
        else:
            col = int(round(x))
            ye = -(a * col + c) / b
            lo = int(np.floor(ye)) - window
            f = I[lo:lo + 2 * window + 2, col]
            ym = (lo + 2 * window + 1.5) - f.sum() if f[-1] > f[0] else (lo - 0.5) + f.sum()
            out.append(b * (ym - ye))
    return np.array(out)


POSES = [np.eye(4), se3.make(so3.from_rotvec_deg([2.0, -3.0, 4.0]), [0.01, 0.02, 0.03])]


def test_rendered_polygon_edges_lie_on_the_projected_model_lines():
    sc = robot_scenario()
    sharp = ms.Look(style="polygon", blur_px=0.0)
    naive = ms.MujocoStereoRenderer(sc, look=sharp, pixel_centre_correction=False)
    good = ms.MujocoStereoRenderer(sc, look=sharp)
    for P in POSES:
        T = se3.inverse(sc.T_rig_obj_desired) @ P
        X = rig_frame_segments(T[None], sc.object.segments[None])[0]
        imgs, raw = good.render(T, sc.object.segments, 0), naive.render(T, sc.object.segments, 0)
        for cam, img, img0 in zip(sc.rig.cameras, imgs, raw):
            px, _ = cam.project_points(X)
            cx, cy = px[:, 0].mean(axis=0).round().astype(int)
            assert img[cy, cx] == 230  # flat grey levels: object, plate
            for pa, pb in px:
                off = edge_offsets(img, pa, pb, 230.0, 30.0)
                assert abs(off.mean()) < 0.08, (cam.name, off.mean())  # sub-pixel agreement
                assert np.sqrt(np.mean(off ** 2)) < 0.2
                # without the correction every point moves by (−½, −½) px: the line by −½(a + b)
                d = pb - pa
                n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
                off0 = edge_offsets(img0, pa, pb, 230.0, 30.0)
                assert off0.mean() == pytest.approx(-0.5 * n.sum(), abs=0.08)


def test_rendered_rods_have_the_silhouettes_of_cylinders():
    # three steep rods that neither touch nor hide each other (their silhouettes are all visible)
    lines = [[[-0.08, 0.07, 0.0], [-0.05, -0.07, 0.03]], [[0.0, -0.07, 0.0], [0.03, 0.06, -0.03]],
             [[0.07, 0.06, 0.02], [0.09, -0.06, 0.08]]]
    sc = S.from_dict({"law": "pbvs-euclidean", "object": {"lines": lines},
                      "initial": {"translation": [0.0, 0.0, 1.1]}, "desired": {"translation": [0.0, 0.0, 1.0]},
                      "measurement": {"mode": "mujoco", "object_style": "rods", "arm": False}}, source="rods.toml")
    r = ms.MujocoStereoRenderer(sc, look=ms.Look(style="rods", rod_diameter_m=0.02, blur_px=0.0))
    assert r.robot is None  # free cameras: this start is out of the arm's reach
    for P in POSES:
        T = se3.inverse(sc.T_rig_obj_desired) @ P
        X = rig_frame_segments(T[None], sc.object.segments[None])[0]
        imgs = r.render(T, sc.object.segments, 0)
        for cam, img in zip(sc.rig.cameras, imgs):
            gen, ok = rod_generators(cam.center, X, 0.01)
            assert ok.all()
            for i in range(len(X)):
                for g in gen[i]:
                    px, _ = cam.project_points(g)
                    off = edge_offsets(img, px[0], px[1], 230.0, 30.0, trim=20)
                    assert abs(off.mean()) < 0.08, (cam.name, i, off.mean())


def test_free_cameras_see_what_the_flange_cameras_see():
    sc = robot_scenario()
    arm = ms.MujocoStereoRenderer(sc)
    free = ms.MujocoStereoRenderer(sc, ms.SceneSpec(gl=GL, arm=False))
    T = se3.inverse(sc.T_rig_obj_initial)
    a, f = arm.render(T, sc.object.segments, 0), free.render(T, sc.object.segments, 0)
    X = rig_frame_segments(T[None], sc.object.segments[None])[0]
    for cam, x, y in zip(sc.rig.cameras, a, f):
        px, _ = cam.project_points(X)
        (x0, y0), (x1, y1) = px.reshape(-1, 2).min(0).astype(int) - 20, px.reshape(-1, 2).max(0).astype(int) + 20
        win = (slice(max(y0, 0), y1), slice(max(x0, 0), x1))  # the object and its plate (the pedestal may show)
        assert np.abs(x[win].astype(int) - y[win].astype(int)).max() <= 1
    # the arm followed the rig by inverse kinematics
    np.testing.assert_allclose(arm.robot.fk_rig(arm.q), arm.T_world_obj @ T, atol=1e-9)


def test_velocity_actuators_drive_the_joints():
    r = ms.MujocoStereoRenderer(robot_scenario())
    q0 = r.q.copy()
    qd = np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.5])
    q1 = r.drive(qd, 0.5)
    dof = r.model.jnt_dofadr[r.model.actuator_trnid[:, 0]]
    np.testing.assert_allclose(r.data.qvel[dof], qd, rtol=0.01)  # the servo reached the commanded speeds
    lag = (qd * 0.5 - (q1 - q0)) / qd  # lag of each joint behind the command (s)
    assert np.all(np.abs(lag) < 0.05), lag  # (coupled joints may lead slightly)
    r.drive(np.zeros(6), 0.2)
    q2 = r.drive(np.zeros(6), 0.3)
    np.testing.assert_allclose(q2, r.q)
    assert np.abs(r.data.qvel).max() < 1e-3  # stopped


def test_the_osmesa_backend_renders_the_same_images(tmp_path):
    other = "osmesa" if GL == "egl" else "egl"
    missing = gl_libraries.missing_packages(other)  # checked here, named, never skipped
    assert not missing, f"the {other!r} GL back-end needs {missing}: run make system-deps"
    code = (
        "import numpy as np, sys, json\n"
        "from stereovs.robot import mujoco_scene as ms\n"
        "from stereovs.sim import scenario as S\n"
        "from stereovs.geometry import se3\n"
        f"sc = S.load('robot_viper650_euclidean', {MUJOCO_MODE!r} + [\"measurement.gl='{other}'\"])\n"
        "r = ms.MujocoStereoRenderer(sc)\n"
        "l, _ = r.render(se3.inverse(sc.T_rig_obj_desired), sc.object.segments, 0)\n"
        f"np.save({str(tmp_path / 'img.npy')!r}, l)\n"
        "print('GL=' + json.dumps({'gl': ms.os.environ['MUJOCO_GL']}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                         check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    line = [x for x in out.stdout.splitlines() if x.startswith("GL=")]
    assert line and json.loads(line[-1][3:]) == {"gl": other}, out.stdout[-2000:]
    sc = robot_scenario()
    mine, _ = ms.MujocoStereoRenderer(sc).render(se3.inverse(sc.T_rig_obj_desired), sc.object.segments, 0)
    assert np.abs(np.load(tmp_path / "img.npy").astype(int) - mine.astype(int)).max() <= 2


# --- scenario keys ------------------------------------------------------------------------
@pytest.mark.parametrize("extra,needle", [
    (["measurement.gl='vulkan'"], r"measurement\.gl: must be one of 'egl', 'osmesa' \(got 'vulkan'\)"),
    (["measurement.arm=1"], r"measurement\.arm: must be true or false"),
    (["measurement.numslices=4"], r"measurement\.numslices: must be ≥ 16 \(got 4\)"),
    (["measurement.table_grey=300"], r"measurement\.table_grey"),
    (["measurement.blur=1"], r"measurement\.blur: unknown key for mode 'images'"),
])
def test_measurement_keys_are_validated(extra, needle):
    with pytest.raises(ConfigError, match=r"<builtin robot_viper650_euclidean>: " + needle):
        robot_scenario(extra)


def test_an_unreachable_start_for_the_scene_arm_suggests_free_cameras():
    with pytest.raises(ConfigError, match=r"out of reach of the Viper 650.*set measurement\.arm = false"):
        S.load("fig3_4_euclidean", ["measurement.mode='mujoco'", "measurement.object_style='rods'"])
    S.load("fig3_4_euclidean", ["measurement.mode='mujoco'", "measurement.object_style='rods'", "measurement.arm=false"])


def test_a_second_gl_backend_in_one_process_is_a_clear_error():
    other = "osmesa" if GL == "egl" else "egl"
    with pytest.raises(ConfigError, match=f"measurement.gl: MuJoCo was already imported with MUJOCO_GL='{GL}'"):
        ms.import_mujoco(other)
    assert ms.import_mujoco(GL) is mujoco


ARTICULATED = {
    "law": "pbvs-euclidean",
    "object": {"lines": [[[-0.05, 0.05, 0.0], [0.0, -0.06, 0.02]], [[0.0, -0.06, 0.02], [0.06, 0.05, -0.02]],
                         [[0.06, 0.05, -0.02], [0.0, 0.02, 0.08]]]},
    "articulated": {"joints": [{"point": [0.0, -0.06, 0.02], "axis": None}], "link_of_line": [0, 1, 1]},
    "initial": {"translation": [0.0, 0.0, 1.05]}, "desired": {"translation": [0.0, 0.0, 1.0]},
    "measurement": {"mode": "mujoco"},
}


def test_articulated_objects_are_refused():
    data = json.loads(json.dumps(ARTICULATED))
    seg = np.array(data["object"]["lines"])
    axis = np.cross(seg[0, 1] - seg[0, 0], seg[1, 1] - seg[1, 0])  # through their common point, perpendicular to both
    data["articulated"]["joints"][0]["axis"] = axis.tolist()
    with pytest.raises(ConfigError, match=r"test\.toml: measurement\.mode: 'mujoco' renders rigid objects; this one has 1"):
        S.from_dict(data, source="test.toml")


# --- the closed loop ------------------------------------------------------------------------
def test_a_short_closed_loop_in_mujoco_mode_through_the_viper():
    sc = robot_scenario(["iterations=20", "gain=5.0", "initial.translation=[0.005, -0.005, 1.03]",
                         "initial.rotation=[1.0, -1.0, 2.0]"])
    r = simulate(sc)
    assert r.status[0] == "max_iterations"  # 20 iterations, no loss, no safety stop
    h = r.history
    tn = h["task_norm"][:, 0]
    assert tn[-1] < 0.2 * tn[0]  # the task decreases (image noise makes it wobble)
    tr, rot = h["translation_error_m"][:, 0], h["rotation_error_deg"][:, 0]
    assert tr[0] > 0.03 and tr[-1] < 0.1 * tr[0]  # the ground truth improves
    assert rot[-1] < 0.2 * rot[0]
    assert np.all(np.diff(tr[:10]) < 0)
    assert set(h["robot_safety"][:, 0]) == {"ok"}
