"""The rendered 3D mode: a MuJoCo scene of the arm, the rig and the object (``[measurement] mode = "mujoco"``).

Optional extra ``stereovs[mujoco]``. Everything is generated in code (no asset file):

* the arm from its DH table (:class:`~stereovs.robot.dh.DHRobot`): one body per joint with a
  hinge about its local z-axis, capsules along the DH offsets ``d`` and ``a``, joint ranges
  from the table, and one **velocity actuator** per joint (``ctrl`` = joint speed, rad/s);
* the stereo rig on the flange (``T_flange_rig``) with its two cameras at the rig's camera
  poses (``X_cam = R X_rig + t``) and intrinsics;
* a table, and on it the object drawn as the image measurer expects it
  (:mod:`stereovs.vision.in_the_loop`, ``object_style``): ``"polygon"`` — the closed planar
  loop of the object lines as a bright thin prism on a dark plate (the thesis's white
  triangle on black, §3.1.5) — or ``"rods"`` — a bright cylinder along each line on a dark
  table top, whose two silhouettes the tracker bisects;
* flat, emission-only materials (no lights, no shadows): edges are crisp steps between
  grey levels.

Conventions handled here (MuJoCo's documented conventions, listed in ``docs/robot.md``):

* MuJoCo cameras look along −z with y up; ours look along +z with y down: the MuJoCo camera
  frame is ``R_rig_cam · diag(1, −1, −1)``;
* MJCF angles default to degrees: every orientation is written as a quaternion;
* GL pixel centres: an OpenGL image has the principal point at the *continuous* coordinate
  ``(W/2, H/2)`` measured from the image corner, i.e. at OpenCV pixel ``(W/2 − ½, H/2 − ½)``.
  The cameras are therefore given explicit intrinsics (``focalpixel``, ``principalpixel``,
  ``resolution``, ``sensorsize``) whose principal point offset puts the optical axis at the
  OpenCV pixel ``(cx, cy)`` of the rig's K — checked by the tests against the projection of
  the model lines (sub-pixel agreement).

The GL back-end is chosen before MuJoCo is first imported: ``[measurement] gl`` ("egl" or
"osmesa"; default ``$MUJOCO_GL`` or "egl"). On a CPU-only machine both go through Mesa
(Debian packages ``libegl1 libegl-mesa0 libgl1-mesa-dri``, and ``libosmesa6`` for osmesa).

The image source (:class:`MujocoStereoRenderer`) is driven by the rig pose ``T_obj_rig``
that the simulator passes: the rig pose in the robot world is ``T_world_obj · T_obj_rig``,
with the object placed as the arm plant places it; the arm's joints follow by inverse
kinematics warm-started at the previous frame (Newton steps on the rig body Jacobian) — the
same joints as the plant's to the IK tolerance. Without an arm (``arm = false``) the cameras
ride on a free (mocap) body.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, fields, replace

import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import se3
from stereovs.geometry.stereo import StereoRig
from stereovs.robot import gl_libraries
from stereovs.robot.dh import DHRobot, dh_matrix
from stereovs.robot.ik import IKError, solve_ik
from stereovs.sim import ports
from stereovs.tables import TableReader
from stereovs.vision.image_settings import settings_from_table
from stereovs.vision.in_the_loop import ImageMeasurer

#: GL back-ends MuJoCo can render off-screen with here (both through Mesa on a CPU)
GL_BACKENDS = ("egl", "osmesa")


# --------------------------------------------------------------------------------------------
# the [measurement] keys of the MuJoCo mode
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SceneSpec:
    """MuJoCo-specific ``[measurement]`` keys; the image size comes from the rig and the drawing
    of the object (``object_style``, ``rod_diameter_m``, ``foreground_grey``,
    ``background_grey``, ``blur_px``; ``sensor_noise_grey`` is added by the image measurer)
    from the image measurer's keys
    (:class:`stereovs.vision.image_settings.ImageSettings`).

    ``gl``          "egl" or "osmesa" (default: ``$MUJOCO_GL`` if set, else "egl").
    ``arm``         render the arm and carry the cameras on its flange (default true); false:
                    the cameras ride on a free body (any rig pose, e.g. out of the arm's reach).
    ``table_grey``  grey level of the table around a polygon object's dark plate (0–255,
                    default 90).
    ``numslices``   facets of the rendered rods (MuJoCo ``quality/numslices``, 16–256, default
                    128: the silhouette of a 2 cm rod is then within 0.002 px of a true
                    cylinder's at 1 m).
    """

    gl: str = "egl"
    arm: bool = True
    table_grey: int = 90
    numslices: int = 128


SCENE_KEYS = tuple(f.name for f in fields(SceneSpec))


def parse_scene(table: dict, source: str) -> SceneSpec:
    """The MuJoCo keys of ``[measurement]`` (the other keys are the image measurer's), through
    :class:`stereovs.tables.TableReader`; ``gl`` defaults to ``$MUJOCO_GL`` (checked too)."""
    rd = TableReader(source, "measurement.")
    gl = table["gl"] if "gl" in table else (os.environ.get("MUJOCO_GL") or "egl").lower()
    return SceneSpec(gl=rd.choice({"gl": gl}, "gl", choices=GL_BACKENDS), arm=rd.boolean(table, "arm", default=True),
                     table_grey=rd.integer(table, "table_grey", default=90, min=0, max=255),
                     numslices=rd.integer(table, "numslices", default=128, min=16, max=256))


@dataclass(frozen=True)
class Look:
    """How the object is drawn (from the image measurer's settings): ``style`` "polygon" or
    "rods", ``rod_diameter_m``, grey levels of the object and its background, ``blur_px``."""

    style: str = "polygon"
    rod_diameter_m: float = 0.02
    foreground_grey: float = 230.0
    background_grey: float = 30.0
    blur_px: float = 1.0

    @classmethod
    def from_settings(cls, s) -> "Look":
        return cls(s.object_style, s.rod_diameter_m, s.foreground_grey, s.background_grey, s.blur_px)


def import_mujoco(gl: str):
    """Import MuJoCo with the GL back-end ``gl`` ("egl" or "osmesa").

    MuJoCo reads ``MUJOCO_GL`` once, at its first import: a later request for another
    back-end is an error (set the environment variable before anything imports mujoco).
    """
    if "mujoco" not in sys.modules:
        gl_libraries.require(gl)  # a missing libEGL/libOSMesa named here, not deep inside PyOpenGL
        os.environ["MUJOCO_GL"] = gl
        os.environ["PYOPENGL_PLATFORM"] = gl
    try:
        import mujoco
    except ImportError as exc:
        raise ConfigError(f"measurement.mode: 'mujoco' needs the MuJoCo package (pip install 'stereovs[mujoco]'): {exc}") from None
    have = (os.environ.get("MUJOCO_GL") or "").lower()
    if have != gl:
        raise ConfigError(f"measurement.gl: MuJoCo was already imported with MUJOCO_GL={have!r}; "
                          f"set MUJOCO_GL={gl} before the first import to use {gl!r}")
    return mujoco


# --------------------------------------------------------------------------------------------
# MJCF generation
# --------------------------------------------------------------------------------------------
def quat_wxyz(R) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (Shepperd's method), w ≥ 0."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _f(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.ravel(v))


def _frame(T) -> str:
    return f'pos="{_f(T[:3, 3])}" quat="{_f(quat_wxyz(T[:3, :3]))}"'


#: MuJoCo camera frame in our camera frame (x right, y down, z forward) → (x right, y up, −z forward)
GL_FLIP = np.diag([1.0, -1.0, -1.0])


def camera_intrinsics_xml(cam, pixel_centre_correction: bool = True) -> str:
    """MJCF intrinsics of a pinhole camera whose OpenCV principal point is ``(cx, cy)``.

    The image centre of an OpenGL rendering is the OpenCV pixel ``(W/2 − ½, H/2 − ½)``
    (continuous coordinate W/2 from the image corner), and MuJoCo's ``principalpixel =
    (dx, dy)`` moves the optical axis to the OpenCV pixel ``(W/2 − ½ − dx, H/2 − ½ − dy)``
    (measured on rendered edges: both signs negative, as the GL y-flip cancels in y). Sensor
    size is set to the resolution (1 length unit per pixel).
    ``pixel_centre_correction=False`` leaves out the ½ pixel (the principal point then lands
    at OpenCV ``(cx − ½, cy − ½)``; for the tests that show the correction matters).
    """
    K, W, H = cam.K, cam.width, cam.height
    half = 0.5 if pixel_centre_correction else 0.0
    dx = (W / 2.0 - half) - K[0, 2]
    dy = (H / 2.0 - half) - K[1, 2]
    return (f'resolution="{W} {H}" sensorsize="{W} {H}" focalpixel="{_f([K[0, 0], K[1, 1]])}" '
            f'principalpixel="{_f([dx, dy])}"')


#: MuJoCo lights a material with no light source at (emission + 0.3) × rgba (measured): an
#: emission of 0.7 makes the rendered grey level equal to the material's rgba
_EMISSION = 0.7


def _grey(level: float, emission: float = _EMISSION) -> str:
    g = level / 255.0
    return f'rgba="{g:.6g} {g:.6g} {g:.6g} 1" emission="{emission:g}" specular="0" shininess="0" reflectance="0"'


def _prism_mesh(name: str, poly: np.ndarray, normal: np.ndarray, thickness: float) -> str:
    """A thin convex prism: the polygon and its copy ``thickness`` behind it (along −normal)."""
    back = poly - thickness * normal
    return f'<mesh name="{name}" vertex="{_f(np.vstack([poly, back]))}"/>'


def build_mjcf(robot: DHRobot | None, rig: StereoRig, T_world_obj, segments_obj, spec: SceneSpec,
               look: Look = Look(), T_world_rig0=None, view_dir_obj=(0.0, 0.0, 1.0),
               pixel_centre_correction: bool = True) -> str:
    """The MJCF text of the scene (world frame = robot base frame, metres).

    ``robot``: the arm (None: the cameras on a free mocap body ``rig`` at ``T_world_rig0``);
    ``T_world_obj``: object placement; ``segments_obj (n, 2, 3)``: the object lines;
    ``look``: "polygon" (the lines chain into a closed planar loop: a bright thin prism on a
    dark plate) or "rods" (a bright cylinder of ``rod_diameter_m`` along each line, on a dark
    table top); ``view_dir_obj``: the optical axis in the object frame at the goal (the side
    of the polygon that faces the cameras).
    """
    T_wo = np.asarray(T_world_obj, float)
    seg = np.asarray(segments_obj, float)
    view = np.asarray(view_dir_obj, float) / np.linalg.norm(view_dir_obj)
    pts = seg.reshape(-1, 3)
    assets, obj_geoms = [], []
    thick = 0.001
    if look.style == "polygon":
        poly = seg[:, 0]
        c = poly.mean(axis=0)
        normal = np.linalg.svd(poly - c)[2][2]
        if np.dot(normal, view) > 0:
            normal = -normal  # the face looks at the cameras
        assets.append(_prism_mesh("face", poly, normal, thick))
        obj_geoms.append('<geom name="face" type="mesh" mesh="face" material="bright" contype="0" conaffinity="0"/>')
        # dark plate behind the polygon: 3 cm wider on every side, 2 mm behind the face
        e1 = poly[1] - poly[0]
        e1 = e1 - np.dot(e1, normal) * normal
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1)
        proj = np.column_stack([(pts - c) @ e1, (pts - c) @ e2])
        half = np.abs(proj).max(axis=0) + 0.03
        T_plate = se3.make(np.column_stack([e1, e2, normal]), c - (thick + 0.002) * normal)
        obj_geoms.append(f'<geom name="plate" type="box" size="{_f([half[0], half[1], 0.001])}" {_frame(T_plate)} '
                         f'material="dark" contype="0" conaffinity="0"/>')
        table_mat = "table"
    else:
        r = 0.5 * look.rod_diameter_m
        for i, (a, b) in enumerate(seg):
            obj_geoms.append(f'<geom name="rod{i}" type="cylinder" fromto="{_f(a)} {_f(b)}" size="{r:.9g}" '
                             f'material="bright" contype="0" conaffinity="0"/>')
        table_mat = "dark"
    # table: its top 2 cm below the lowest object point (world z), centred under the object;
    # the robot's pedestal stands in it with the table's colour, so that flat shading shows
    # no edge where they meet (only the table's outer edges, 0.7 m from the object)
    p_world = pts @ T_wo[:3, :3].T + T_wo[:3, 3]
    top = float(p_world[:, 2].min()) - 0.02 - (look.rod_diameter_m if look.style == "rods" else 0.0)
    cxy = p_world[:, :2].mean(axis=0)
    leg = max((top + 1.2 - 0.04) / 2.0, 0.05)
    table = (f'<body name="table" pos="{_f([cxy[0], cxy[1], top - 0.02])}">'
             f'<geom name="table_top" type="box" size="0.7 0.7 0.02" material="{table_mat}"/>'
             f'<geom name="table_leg" type="cylinder" size="0.04 {leg:.6g}" pos="0 0 {-leg - 0.02:.6g}" '
             f'material="grey"/></body>')

    cams = []
    for cam in rig.cameras:
        T_rig_cam = se3.inverse(cam.T_cam_rig)
        T_mj = T_rig_cam.copy()
        T_mj[:3, :3] = T_rig_cam[:3, :3] @ GL_FLIP
        cams.append(f'<camera name="{cam.name}" {_frame(T_mj)} {camera_intrinsics_xml(cam, pixel_centre_correction)}/>'
                    f'<geom type="box" size="0.02 0.015 0.03" pos="{_f(T_rig_cam[:3, 3] - 0.035 * T_rig_cam[:3, 2])}" '
                    f'quat="{_f(quat_wxyz(T_rig_cam[:3, :3]))}" material="grey" contype="0" conaffinity="0"/>')
    rig_xml = "".join(cams) + (f'<geom type="box" size="{rig.baseline / 2 + 0.03:.6g} 0.02 0.01" pos="0 0 -0.06" '
                               'material="grey" contype="0" conaffinity="0"/>')
    if robot is not None:
        body = _arm_xml(robot, rig_xml)
        pedestal = f'<geom name="pedestal" type="cylinder" size="0.1 0.6" pos="0 0 -0.6" material="{table_mat}"/>'
        actuators = "".join(
            f'<velocity name="v{i + 1}" joint="q{i + 1}" kv="{VELOCITY_KV:g}" ctrlrange="{-robot.speed_limits[i]:.9g} '
            f'{robot.speed_limits[i]:.9g}" ctrllimited="true"/>' for i in range(robot.n_joints))
    else:
        T0 = np.eye(4) if T_world_rig0 is None else np.asarray(T_world_rig0, float)
        body = f'<body name="rig" mocap="true" {_frame(T0)}>{rig_xml}</body>'
        pedestal = actuators = ""
    return f"""<mujoco model="stereovs">
  <compiler angle="radian" autolimits="true"/>
  <default><geom density="0" contype="0" conaffinity="0"/></default>
  <option timestep="0.002" gravity="0 0 0" integrator="implicitfast"/>
  <visual>
    <global offwidth="{rig.left.width}" offheight="{rig.left.height}"/>
    <quality offsamples="8" shadowsize="0" numslices="{spec.numslices}"/>
    <headlight ambient="0 0 0" diffuse="0 0 0" specular="0 0 0" active="0"/>
    <map znear="0.01" zfar="50"/>
    <rgba haze="0 0 0 1" fog="0 0 0 1"/>
  </visual>
  <asset>
    <material name="bright" {_grey(look.foreground_grey)}/>
    <material name="dark" {_grey(look.background_grey)}/>
    <material name="table" {_grey(spec.table_grey)}/>
    <material name="grey" {_grey(60)}/>
    <material name="link" {_grey(140)}/>
    {''.join(assets)}
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -1.2" material="grey"/>
    {pedestal}{body}
    {table}
    <body name="object" {_frame(T_wo)}>{''.join(obj_geoms)}</body>
  </worldbody>
  <actuator>{actuators}</actuator>
</mujoco>"""


#: velocity-actuator gain (N·m·s/rad). The links are 1 kg point-like bodies at the joint
#: origins (the geoms are massless visuals), so the joint inertias are ~0.01–0.5 kg·m² and the
#: joint speeds settle within ~10 ms (the implicit integrator keeps the stiff servo stable).
VELOCITY_KV = 50.0


def _arm_xml(robot: DHRobot, rig_xml: str) -> str:
    """Nested bodies of the DH chain: body i = frame i−1 turned by θ_i (hinge about local z)."""
    a, d, alpha, off = robot.a, robot.d, robot.alpha, robot.theta_offset
    n = robot.n_joints
    T_rig = robot.T_flange_rig_matrix
    fa, fd, fal, fth = robot.flange
    inner = f'<body name="flange" {_frame(dh_matrix(fa, fd, fal, fth))}>' \
            f'<geom type="cylinder" size="0.035 0.005" pos="0 0 -0.005" material="grey"/>' \
            f'<body name="rig_mount" {_frame(T_rig)}>{rig_xml}</body></body>'
    inner_flange_capsule = ""
    if abs(fd) > 1e-6:
        inner_flange_capsule = f'<geom type="capsule" fromto="0 0 0 0 0 {fd:.9g}" size="0.03" material="link"/>'
    xml = ""
    for i in reversed(range(n)):
        # geoms of link i: along d_i (local z), then along a_i (local x at height d_i)
        geoms = ""
        if abs(d[i]) > 1e-6:
            geoms += f'<geom type="capsule" fromto="0 0 0 0 0 {d[i]:.9g}" size="0.04" material="link"/>'
        if abs(a[i]) > 1e-6:
            geoms += f'<geom type="capsule" fromto="0 0 {d[i]:.9g} {a[i]:.9g} 0 {d[i]:.9g}" size="0.035" material="link"/>'
        # children: next joint's body at Tz(d) Tx(a) Rx(α) Rz(offset_{i+1})
        T_next = dh_matrix(a[i], d[i], alpha[i], 0.0)
        if i + 1 < n:
            T_next = T_next @ dh_matrix(0.0, 0.0, 0.0, off[i + 1])
            child = f'<body name="link{i + 2}" {_frame(T_next)}>{xml}</body>'
        else:
            child = f'<body name="wrist_end" {_frame(T_next)}>{inner_flange_capsule}{inner}</body>'
        joint = (f'<joint name="q{i + 1}" type="hinge" axis="0 0 1" range="{robot.lower[i]:.9g} {robot.upper[i]:.9g}" '
                 f'damping="0" armature="0.01"/>')
        xml = f'{joint}<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>{geoms}{child}'
    T1 = dh_matrix(0.0, 0.0, 0.0, off[0])
    return f'<body name="link1" {_frame(T1)}>{xml}</body>'


# --------------------------------------------------------------------------------------------
# the image source
# --------------------------------------------------------------------------------------------
def _arm_and_placement(sc, arm: bool = True):
    """The arm, ``T_world_obj`` and the start joints (None without ``arm``) for the scene of ``sc``:
    the placement of the scenario's arm plant (``[robot]``), or of the default Viper 650 when
    the plant is the perfect integrator."""
    from stereovs.robot.plant_spec import MODELS, parse_spec
    from stereovs.robot.sim_plant import object_placement, resolve_start

    table = dict(sc.robot)
    if table.get("model", "none") not in MODELS:
        table = {"model": "viper650"}
    spec = parse_spec(table, sc.source)
    T0 = se3.inverse(np.asarray(sc.T_rig_obj_initial, float))[None]
    if not arm:
        return spec.robot(), object_placement(spec, sc, T0)[0], None
    try:
        start = resolve_start(spec, sc, T0)
    except ConfigError as exc:
        raise ConfigError(f"{exc} — in the MuJoCo scene the arm carries the cameras; set measurement.arm = false "
                          f"to render with free cameras") from None
    return spec.robot(), start.T_world_obj[0], start.q[0]


class MujocoStereoRenderer:
    """Stereo images of the scenario's scene rendered by MuJoCo off-screen (the image source).

    ``render(T_obj_rig (4, 4), seg_obj (n, 2, 3), iteration) -> (left, right)`` grey ``uint8``
    images ``(H, W)`` of the true rig cameras, blurred by ``look.blur_px`` (optics; the
    tracker expects that blur). ``seg_obj`` must be the scenario's (rigid) object lines. The
    arm joints of the last frame are in :attr:`q` (rad). ``spec`` and ``look`` default to
    the scenario's ``[measurement]`` table.
    """

    def __init__(self, sc, spec: SceneSpec | None = None, look: Look | None = None, *,
                 pixel_centre_correction: bool = True):
        spec = parse_scene(dict(sc.measurement), sc.source) if spec is None else spec
        if look is None:
            look = Look.from_settings(_image_settings(sc))
        self.mujoco = mj = import_mujoco(spec.gl)
        self.sc, self.spec, self.look = sc, spec, look
        if sc.object.n_joints:
            raise ConfigError(f"{sc.source}: measurement.mode: 'mujoco' renders rigid objects; this one has "
                              f"{sc.object.n_joints} joint(s)")
        robot, T_wo, q0 = _arm_and_placement(sc, spec.arm)
        self.T_world_obj = T_wo
        self.robot = robot if spec.arm else None
        self.q = None if q0 is None else q0.copy()
        T_rig_obj_des = np.asarray(sc.T_rig_obj_desired, float)
        view = T_rig_obj_des[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # rig z-axis in the object frame
        T_world_rig0 = T_wo @ se3.inverse(np.asarray(sc.T_rig_obj_initial, float))
        self.segments = np.asarray(sc.object.segments, float)
        self.xml = build_mjcf(self.robot, sc.rig, T_wo, self.segments, spec, look, T_world_rig0, view,
                              pixel_centre_correction)
        try:
            self.model = mj.MjModel.from_xml_string(self.xml)
        except ValueError as exc:
            raise StereovsError(f"MuJoCo rejected the generated scene: {exc}") from None
        self.data = mj.MjData(self.model)
        self.W, self.H = sc.rig.left.width, sc.rig.left.height
        self.renderer = mj.Renderer(self.model, self.H, self.W)
        self.cameras = tuple(mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_CAMERA, c.name) for c in sc.rig.cameras)
        if self.robot is not None:
            self._qadr = np.array([self.model.jnt_qposadr[mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_JOINT, f"q{i + 1}")]
                                   for i in range(self.robot.n_joints)])
            self.data.qpos[self._qadr] = self.q
        else:
            self._mocap = self.model.body_mocapid[mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_BODY, "rig")]
        mj.mj_forward(self.model, self.data)

    # --- pose ------------------------------------------------------------------------------
    def joints_for(self, T_world_rig) -> np.ndarray:
        """Joints putting the rig at ``T_world_rig``: Newton steps from the last joints, then the
        full IK (:func:`~stereovs.robot.ik.solve_ik`) if they do not converge."""
        q = self.q.copy()
        for _ in range(12):
            T, J = self.robot.fk_jacobian_rig(q)
            e = se3.log(se3.inverse(T) @ T_world_rig)
            if np.max(np.abs(e)) < 1e-12:
                break
            q = q + np.linalg.lstsq(J, e, rcond=None)[0]
        T = self.robot.fk_rig(q)
        rot, pos = se3.pose_errors(T, T_world_rig)
        if not (pos < 1e-10 and rot < 1e-10 and self.robot.within_limits(q)):
            try:
                q = solve_ik(self.robot, T_world_rig, self.q).q
            except IKError as exc:
                raise StereovsError(f"{self.sc.source}: the rig pose is out of reach of the {self.robot.name} that "
                                    f"carries the cameras in the MuJoCo scene (set measurement.arm = false to render "
                                    f"with free cameras): {exc}") from None
        return q

    def set_rig_pose(self, T_obj_rig) -> None:
        """Pose the scene for the rig pose ``T_obj_rig`` (object frame)."""
        mj = self.mujoco
        T_wr = self.T_world_obj @ np.asarray(T_obj_rig, float)
        if self.robot is not None:
            self.q = self.joints_for(T_wr)
            self.data.qpos[self._qadr] = self.q
        else:
            self.data.mocap_pos[self._mocap] = T_wr[:3, 3]
            self.data.mocap_quat[self._mocap] = quat_wxyz(T_wr[:3, :3])
        mj.mj_forward(self.model, self.data)

    def camera_pose_world(self, i: int) -> np.ndarray:
        """MuJoCo's pose of camera ``i`` converted to our camera convention: ``T_world_cam`` (4×4)."""
        R = self.data.cam_xmat[self.cameras[i]].reshape(3, 3) @ GL_FLIP
        return se3.make(R, self.data.cam_xpos[self.cameras[i]].copy())

    # --- images ----------------------------------------------------------------------------
    def render(self, T_obj_rig, seg_obj=None, iteration: int = 0):
        """Grey images ``(left, right)``, ``uint8 (H, W)``, of the rig at ``T_obj_rig``."""
        if seg_obj is not None:
            s = np.asarray(seg_obj, float).reshape(self.segments.shape)
            if not np.allclose(s, self.segments, atol=1e-12):
                raise StereovsError("MujocoStereoRenderer: the scene holds the scenario's rigid object; "
                                    "other object lines cannot be rendered")
        self.set_rig_pose(T_obj_rig)
        out = []
        for cam in self.cameras:
            self.renderer.update_scene(self.data, camera=cam)
            rgb = self.renderer.render()
            g = rgb[..., 0] if rgb.ndim == 3 else rgb
            if self.look.blur_px > 0:
                import cv2

                g = cv2.GaussianBlur(g.astype(np.float32), (0, 0), self.look.blur_px, borderType=cv2.BORDER_REPLICATE)
                g = np.clip(np.rint(g), 0, 255).astype(np.uint8)
            out.append(np.ascontiguousarray(g, dtype=np.uint8))
        return out[0], out[1]

    # --- dynamics: the velocity actuators ---------------------------------------------------
    def drive(self, qd, duration_s: float) -> np.ndarray:
        """Command joint speeds ``qd`` (rad/s) to the velocity actuators and integrate MuJoCo's
        dynamics for ``duration_s``; returns the joints reached (rad)."""
        if self.robot is None:
            raise StereovsError("MujocoStereoRenderer.drive: the scene has no arm (measurement.arm = false)")
        mj = self.mujoco
        self.data.ctrl[:] = np.asarray(qd, float)
        steps = max(1, int(round(duration_s / self.model.opt.timestep)))
        for _ in range(steps):
            mj.mj_step(self.model, self.data)
        self.q = self.data.qpos[self._qadr].copy()
        return self.q.copy()

    def close(self) -> None:
        self.renderer.close()


# --------------------------------------------------------------------------------------------
# the measurer of [measurement] mode = "mujoco"
# --------------------------------------------------------------------------------------------
def _images_table(table: dict) -> dict:
    """The ``[measurement]`` table as the image measurer sees it: mode "images", no MuJoCo keys."""
    rest = {k: v for k, v in table.items() if k not in SCENE_KEYS}
    rest["mode"] = "images"
    return rest


def _image_settings(sc):
    return settings_from_table(_images_table(dict(sc.measurement)), sc)


class MujocoMeasurer(ports.Measurer):
    """``[measurement] mode = "mujoco"``: the image pipeline fed with MuJoCo renderings.

    Wraps :class:`stereovs.vision.in_the_loop.ImageMeasurer` (line tracking, reconstruction,
    observation and visibility) with a :class:`MujocoStereoRenderer` as its image source. The
    ``[measurement]`` keys of :class:`SceneSpec` are handled here; the others are the image
    measurer's (``object_style`` "polygon" | "rods", grey levels, blur, sensor noise,
    tracker settings) and shape the MuJoCo scene the same way.
    """

    name = "mujoco"

    @classmethod
    def validate_table(cls, table: dict, sc) -> None:
        spec = parse_scene(table, sc.source)
        if sc.object.n_joints:
            raise ConfigError(f"{sc.source}: measurement.mode: 'mujoco' renders rigid objects; this one has "
                              f"{sc.object.n_joints} joint(s)")
        ImageMeasurer.validate_table(_images_table(table), sc)
        try:
            import_mujoco(spec.gl)
        except ConfigError as exc:
            raise ConfigError(f"{sc.source}: {exc}") from None
        _arm_and_placement(sc, spec.arm)  # with the arm: its start must be reachable (ConfigError)

    def __init__(self, sc, model_rig, target, keys):
        self.source = MujocoStereoRenderer(sc)
        self.inner = ImageMeasurer(replace(sc, measurement=_images_table(dict(sc.measurement))), model_rig, target,
                                   keys, image_source=self.source)

    @property
    def line_errors(self):
        """The image measurer's per-iteration line errors (see ImageMeasurer.line_errors)."""
        return self.inner.line_errors

    def measure(self, T_obj_rig, seg_obj, iteration: int, runs=slice(None), fits: bool = True):
        """One measurement of the whole batch (the scene renders one rig pose at a time and
        does not declare ``measures_subsets``)."""
        return self.inner.measure(T_obj_rig, seg_obj, iteration, runs=runs, fits=fits)
