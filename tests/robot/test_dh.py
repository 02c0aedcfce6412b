"""Forward kinematics and Jacobians of the DH arms against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import se3, so3
from stereovs.robot import DHRobot, default_rig_mount, viper650, viper850

PI = math.pi


# --- an independent DH composition, written from the facts table with elementary matrices ----
def rot_z(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def rot_x(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def trans(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def viper_by_hand(q, a2=0.270, d4=0.295):
    """T_base_flange of the Viper from the facts-file table (rows a, d, α, θ)."""
    rows = [
        (0.075, 0.335, -PI / 2, q[0]),
        (a2, 0.0, 0.0, q[1]),
        (0.090, 0.0, -PI / 2, q[2] - PI),
        (0.0, d4, PI / 2, q[3]),
        (0.0, 0.0, -PI / 2, q[4]),
        (0.0, 0.0, 0.0, q[5] - PI),
        (0.0, 0.080 + 0.1016, 0.0, 0.0),
    ]
    T = np.eye(4)
    for a, d, alpha, theta in rows:
        T = T @ rot_z(theta) @ trans(0, 0, d) @ trans(a, 0, 0) @ rot_x(alpha)
    return T


KNOWN_Q_DEG = [
    (0, 0, 0, 0, 0, 0),
    (90, 0, 0, 0, 0, 0),
    (0, -90, 90, 0, 0, 0),
    (30, -45, 120, 20, -60, 75),
    (-150, -170, 240, -180, 110, -300),
]


@pytest.mark.parametrize("model,a2,d4", [(viper650, 0.270, 0.295), (viper850, 0.365, 0.405)])
@pytest.mark.parametrize("q_deg", KNOWN_Q_DEG)
def test_fk_matches_hand_composed_dh(model, a2, d4, q_deg):
    q = np.radians(q_deg)
    robot = model()
    np.testing.assert_allclose(robot.fk_flange(q), viper_by_hand(q, a2, d4), atol=1e-12)
    np.testing.assert_allclose(robot.fk_rig(q), viper_by_hand(q, a2, d4) @ default_rig_mount(), atol=1e-12)


def test_flange_at_zero_is_upright_above_the_elbow():
    # q = 0: upper arm along base x, forearm vertical, flange z-axis pointing up (+z).
    T = viper650().fk_flange(np.zeros(6))
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.075 + 0.270 - 0.090, 0.0, 0.335 + 0.295 + 0.1816], atol=1e-12)
    T850 = viper850().fk_flange(np.zeros(6))
    np.testing.assert_allclose(T850[:3, 3], [0.075 + 0.365 - 0.090, 0.0, 0.335 + 0.405 + 0.1816], atol=1e-12)


def test_link_frames_at_zero():
    F = viper650().link_frames(np.zeros(6))
    assert F.shape == (7, 4, 4)
    np.testing.assert_allclose(F[0], np.eye(4))
    expected_origins = [(0, 0, 0), (0.075, 0, 0.335), (0.345, 0, 0.335), (0.255, 0, 0.335),
                        (0.255, 0, 0.63), (0.255, 0, 0.63), (0.255, 0, 0.63)]
    np.testing.assert_allclose(F[:, :3, 3], expected_origins, atol=1e-12)
    # joint axes: 1 vertical, 2 and 3 horizontal along base y (frame z_1 = y_0 at q=0)
    np.testing.assert_allclose(F[0, :3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(F[1, :3, 2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(F[2, :3, 2], [0, 1, 0], atol=1e-12)


q_strategy = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(
    lambda u: (lambda r: r.lower + (np.asarray(u) + 1) / 2 * (r.upper - r.lower))(viper650()))


@settings(max_examples=30)
@given(q=q_strategy, phi=st.floats(-PI, PI))
def test_joint1_rotates_everything_about_base_z(q, phi):
    robot = viper650()
    dq = np.zeros(6)
    dq[0] = phi
    Rz = se3.make(so3.exp(np.array([0, 0, phi])), np.zeros(3))
    np.testing.assert_allclose(robot.fk_rig(q + dq), Rz @ robot.fk_rig(q), atol=1e-12)


@settings(max_examples=30)
@given(q=q_strategy, phi=st.floats(-PI, PI))
def test_joint6_spins_the_flange_about_its_own_z(q, phi):
    robot = viper650()
    dq = np.zeros(6)
    dq[5] = phi
    Rz = se3.make(so3.exp(np.array([0, 0, phi])), np.zeros(3))
    np.testing.assert_allclose(robot.fk_flange(q + dq), robot.fk_flange(q) @ Rz, atol=1e-12)


@settings(max_examples=30)
@given(q=q_strategy, wrist=st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_wrist_centre_ignores_wrist_joints(q, wrist):
    robot = viper650()
    q2 = q.copy()
    q2[3:] = wrist
    np.testing.assert_allclose(robot.link_frames(q)[4, :3, 3], robot.link_frames(q2)[4, :3, 3], atol=1e-12)
    # the flange origin is the wrist centre plus d_flange along the flange z-axis
    F = robot.fk_flange(q)
    np.testing.assert_allclose(F[:3, 3], robot.link_frames(q)[4, :3, 3] + 0.1816 * F[:3, 2], atol=1e-12)


def test_reach_from_shoulder_is_about_058_m():
    robot = viper650()
    q = np.zeros((721, 6))
    q[:, 2] = np.radians(np.linspace(-29, 256, 721))
    F = robot.link_frames(q)
    reach = np.linalg.norm(F[:, 4, :3, 3] - F[:, 1, :3, 3], axis=-1)
    assert reach.max() == pytest.approx(0.270 + math.hypot(0.090, 0.295), abs=1e-5)
    assert 0.57 < reach.max() < 0.59


def test_batched_kinematics_equal_single_calls():
    robot = viper650()
    q = robot.random_configurations(3, (3, 4))
    T, J = robot.fk_jacobian_rig(q)
    assert T.shape == (3, 4, 4, 4) and J.shape == (3, 4, 6, 6)
    assert robot.link_frames(q).shape == (3, 4, 7, 4, 4)
    assert robot.jacobian_base(q).shape == (3, 4, 6, 6)
    for i in range(3):
        for j in range(4):
            Ti, Ji = robot.fk_jacobian_rig(q[i, j])
            np.testing.assert_allclose(T[i, j], Ti, atol=1e-14)
            np.testing.assert_allclose(J[i, j], Ji, atol=1e-14)
            np.testing.assert_allclose(T[i, j], viper_by_hand(q[i, j]) @ default_rig_mount(), atol=1e-12)


# --- Jacobians against central finite differences of FK ----------------------------------
H = 1e-6


@settings(max_examples=40)
@given(q=q_strategy, seed=st.integers(0, 2**31 - 1))
def test_rig_body_jacobian_matches_finite_differences(q, seed):
    robot = viper650()
    qd = np.random.default_rng(seed).normal(size=6)
    T = robot.fk_rig(q)
    Ti = se3.inverse(T)
    fd = (se3.log(Ti @ robot.fk_rig(q + H * qd)) - se3.log(Ti @ robot.fk_rig(q - H * qd))) / (2 * H)
    np.testing.assert_allclose(robot.jacobian_rig(q) @ qd, fd, atol=1e-7 * (1 + np.linalg.norm(qd)))
    # first-order (one-sided) version of the convention: τ ≈ log(T(q)⁻¹ T(q + h q̇)) / h
    h = 1e-7
    one_sided = se3.log(Ti @ robot.fk_rig(q + h * qd)) / h
    np.testing.assert_allclose(robot.jacobian_rig(q) @ qd, one_sided, atol=1e-5 * (1 + np.linalg.norm(qd)))


@settings(max_examples=40)
@given(q=q_strategy, point=st.sampled_from(["rig", "flange"]))
def test_base_jacobian_matches_finite_differences(q, point):
    robot = viper650()
    fk = robot.fk_rig if point == "rig" else robot.fk_flange
    J = robot.jacobian_base(q, point=point)
    R0 = fk(q)[:3, :3]
    for i in range(6):
        e = np.zeros(6)
        e[i] = H
        Tp, Tm = fk(q + e), fk(q - e)
        lin = (Tp[:3, 3] - Tm[:3, 3]) / (2 * H)
        ang = (so3.log(Tp[:3, :3] @ R0.T) - so3.log(Tm[:3, :3] @ R0.T)) / (2 * H)
        np.testing.assert_allclose(J[:3, i], lin, atol=1e-8)
        np.testing.assert_allclose(J[3:, i], ang, atol=1e-8)


def test_viper850_jacobian_matches_finite_differences():
    robot = viper850()
    q = robot.random_configurations(11, (5,))
    T, J = robot.fk_jacobian_rig(q)
    for k in range(5):
        Ti = se3.inverse(T[k])
        for i in range(6):
            e = np.zeros(6)
            e[i] = H
            fd = (se3.log(Ti @ robot.fk_rig(q[k] + e)) - se3.log(Ti @ robot.fk_rig(q[k] - e))) / (2 * H)
            np.testing.assert_allclose(J[k, :, i], fd, atol=1e-8)


def test_custom_rig_mount_moves_the_rig_and_its_jacobian():
    T_fr = se3.make(so3.exp(np.array([0.0, 0.0, PI / 2])), np.array([0.02, -0.01, 0.08]))
    robot = viper650(T_flange_rig=T_fr)
    assert robot == viper650().with_rig_mount(T_fr)
    q = np.radians([10, -70, 160, 20, 45, -30])
    np.testing.assert_allclose(robot.fk_rig(q), robot.fk_flange(q) @ T_fr, atol=1e-14)
    # body twists of rigidly attached frames are related by the adjoint: τ_rig = Ad(T_rig_flange) τ_flange
    J_flange_body = viper650(T_flange_rig=np.eye(4)).jacobian_rig(q)
    np.testing.assert_allclose(robot.jacobian_rig(q), se3.adjoint(se3.inverse(T_fr)) @ J_flange_body, atol=1e-12)


def test_a_two_link_planar_arm_is_just_data():
    arm = DHRobot(name="planar 2R", a=(0.4, 0.3), d=(0, 0), alpha=(0, 0), theta_offset=(0, 0),
                  q_min=(-PI, -PI), q_max=(PI, PI), qd_max=(1, 1), T_flange_rig=np.eye(4))
    q = np.array([0.3, -0.7])
    T = arm.fk_rig(q)
    np.testing.assert_allclose(T[:2, 3], [0.4 * math.cos(0.3) + 0.3 * math.cos(-0.4),
                                          0.4 * math.sin(0.3) + 0.3 * math.sin(-0.4)], atol=1e-14)
    J = arm.jacobian_base(q)
    assert J.shape == (6, 2)
    np.testing.assert_allclose(J[5], [1, 1])
    np.testing.assert_allclose(J[0], [-T[1, 3], -0.3 * math.sin(-0.4)], atol=1e-14)


@pytest.mark.parametrize("field,value,needle", [
    ("d", (0.0,) * 5, "DHRobot('x').d: expected 6 values"),
    ("q_min", (2.0,) * 6, "joint 1 needs q_min < q_max"),
    ("qd_max", (1.0, 1.0, 0.0, 1.0, 1.0, 1.0), "joint 3 speed limit must be > 0"),
    ("alpha", (0.0, 0.0, float("nan"), 0.0, 0.0, 0.0), "DHRobot('x').alpha: values must be finite"),
    ("T_flange_rig", np.diag([1.0, 1.0, -1.0, 1.0]), "T_flange_rig: not a rigid transform"),
    ("T_flange_rig", np.eye(3), "T_flange_rig: expected shape (4, 4)"),
    ("flange", (0.0, 0.1), "flange: expected 4 values"),
])
def test_invalid_tables_are_rejected_with_the_field_named(field, value, needle):
    good = dict(name="x", a=(0.0,) * 6, d=(0.0,) * 6, alpha=(0.0,) * 6, theta_offset=(0.0,) * 6,
                q_min=(-1.0,) * 6, q_max=(1.0,) * 6, qd_max=(1.0,) * 6)
    good[field] = value
    with pytest.raises(ConfigError) as err:
        DHRobot(**good)
    assert needle in str(err.value)


def test_bad_joint_vectors_raise():
    robot = viper650()
    with pytest.raises(StereovsError, match=r"q: expected shape \(\.\.\., 6\)"):
        robot.fk_rig(np.zeros(5))
    with pytest.raises(StereovsError, match="NaN"):
        robot.jacobian_rig(np.full(6, np.nan))
    with pytest.raises(StereovsError, match="point must be"):
        robot.jacobian_base(np.zeros(6), point="tool")


def test_models_hold_the_facts_file_numbers():
    r = viper650()
    np.testing.assert_allclose(np.degrees(r.lower), [-170, -190, -29, -190, -120, -360])
    np.testing.assert_allclose(np.degrees(r.upper), [170, 45, 256, 190, 120, 360])
    np.testing.assert_allclose(np.degrees(r.speed_limits), [328, 300, 375, 375, 375, 600])
    v8 = viper850()
    assert (v8.a[1], v8.d[3]) == (0.365, 0.405)
    assert v8.a[:1] + v8.a[2:] == r.a[:1] + r.a[2:] and v8.alpha == r.alpha
    assert hash(r) == hash(viper650()) and r == viper650() and r != v8
    assert "Viper 650" in r.describe() and "0.1816" in r.describe()
