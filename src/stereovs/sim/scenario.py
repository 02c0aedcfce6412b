"""Scenario files (TOML): one servoing experiment, validated on load.

The keys are an interface (see ``docs/scenarios.md``)::

    law = "pbvs-euclidean"       # a name from `stereovs laws`
    iterations = 300             # maximum number of iterations
    dt = 1.0                     # time step (the unit of the velocities)
    gain = 0.15                  # or gain_translation / gain_rotation / gain_joint
    seed = 0
    oriented_lines = false       # true: image lines keep the orientation of the edges
    desired_features = "model"   # or "taught" (measured at the goal, teach by showing)
    [object]  lines = [[[x, y, z], [x, y, z]], ...]    # segments, object frame, metres
    [initial] translation = [x, y, z]; rotation = [rx, ry, rz]   # object pose in the rig frame
    [desired] translation = [...];     rotation = [...]          # (metres; rotation vector, degrees)
    [noise]   pixel = 1.0; points_per_line = 100                 # uniform ±pixel on each point
    [rig]     preset = "thesis"; focal_px; principal_point_px; image_size; baseline_m
    [calibration_error] rotation_deg; translation_mm; focal_px = [left, right];
                        principal_point_px = [[dx, dy], [dx, dy]]
    [articulated] joints = [{point = [...], axis = [...]}]; link_of_line; initial_deg; desired_deg
    [stop]    task_tolerance, goal_rotation_deg, goal_translation_m, settle_window, ...
    [saturation] max_linear_m, max_angular_deg                   # per unit time
    [law_options] ...                                            # law-specific
    [robot]   model = "none" | "viper650" | ...; keys of the robot plant (stereovs.robot)
    [measurement] mode = "lines" (ideal image lines) | "images" (rendered images + tracking)
    [meta]    title, figure, thesis_outcome, description         # free text for reports

Every error names the file, the key and the reason (:class:`~stereovs.errors.ConfigError`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from stereovs.tables import TableReader, parse_toml, read_toml
from stereovs.control import visibility as visibility_layer
from stereovs.control.base import Gains
from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3
from stereovs.geometry.camera import Camera, intrinsics
from stereovs.geometry.stereo import StereoRig
from stereovs.sim.objects import Joint, ObjectModel, rigid

TOP_KEYS = {
    "name", "description", "law", "iterations", "dt", "gain", "gain_translation", "gain_rotation",
    "gain_joint", "seed", "oriented_lines", "object", "initial", "desired", "noise", "rig",
    "calibration_error", "articulated", "stop", "saturation", "law_options", "meta", "desired_features",
    "robot", "measurement", "visibility",
}
SECTION_KEYS = {
    "object": {"lines"},
    "initial": {"translation", "rotation"},
    "desired": {"translation", "rotation"},
    "noise": {"pixel", "points_per_line"},
    "rig": {"preset", "focal_px", "principal_point_px", "image_size", "baseline_m"},
    "calibration_error": {"rotation_deg", "translation_mm", "focal_px", "principal_point_px"},
    "articulated": {"joints", "link_of_line", "initial_deg", "desired_deg"},
    "stop": {
        "task_tolerance", "goal_rotation_deg", "goal_translation_m", "settle_window", "settle_improvement",
        "settled_ratio", "divergence_factor", "image_margin_px", "min_conditioning", "min_depth_m",
        "noise_floor_ratio",
    },
    "saturation": {"max_linear_m", "max_angular_deg"},
    "meta": {"title", "figure", "thesis_outcome", "description", "tags"},
    "visibility": set(visibility_layer.KEYS),
}


@dataclass(frozen=True)
class NoiseSpec:
    """Thesis image noise: ``points_per_line`` points per image line, uniform ±``pixel`` px each."""

    pixel: float = 0.0
    points_per_line: int = 100


@dataclass(frozen=True)
class CalibrationError:
    """Errors of the controller's rig model against the true rig (§3.1.4).

    ``rotation_deg``: rotation vector (degrees) added to the right camera's orientation;
    ``translation_mm``: offset of the right camera's centre (mm); ``focal_px``: added to the
    focal lengths of the left and right cameras; ``principal_point_px``: added to their
    principal points.
    """

    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    focal_px: tuple[float, float] = (0.0, 0.0)
    principal_point_px: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))

    @property
    def is_zero(self) -> bool:
        return not any(np.any(np.asarray(x, float) != 0) for x in (self.rotation_deg, self.translation_mm, self.focal_px, self.principal_point_px))

    def apply(self, rig: StereoRig) -> StereoRig:
        """The controller's (wrong) model of ``rig``."""
        if self.is_zero:
            return rig
        cams = []
        for i, cam in enumerate(rig.cameras):
            K = cam.K.copy()
            K[0, 0] += self.focal_px[i]
            K[1, 1] += self.focal_px[i]
            K[0, 2] += self.principal_point_px[i][0]
            K[1, 2] += self.principal_point_px[i][1]
            R, t = cam.R, cam.t
            if i == 1:
                R = so3.from_rotvec_deg(self.rotation_deg) @ cam.R
                c = cam.center + np.asarray(self.translation_mm, float) * 1e-3
                t = -R @ c
            cams.append(cam.replace(K=K, R=R, t=t))
        return StereoRig(*cams)


@dataclass(frozen=True)
class StopSpec:
    """Stop rule and success criterion (``docs/simulator.md``).

    ``converged``: task norm < ``task_tolerance``, or — with noisy measurements — the task has
    settled (mean over the last ``settle_window`` iterations improved by less than
    ``settle_improvement`` relative to the window before) at a mean ≤ ``settled_ratio`` × its
    initial value (with ideal lines: ≤ min(``settled_ratio``, 1e-6), the numerical floor), or —
    with noisy measurements — a mean within ``noise_floor_ratio`` × its standard deviation over
    the window (a noise-dominated task: the noise floor, whatever the start).
    Settled otherwise: ``local_minimum``. ``diverged``: task > ``divergence_factor`` × initial, or non-finite.
    ``feature_lost``: an end point leaves an image (``image_margin_px``) or comes closer than
    ``min_depth_m`` to a camera. ``singular``: a line's conditioning ≤ ``min_conditioning`` or
    the law's matrix is singular. ``reached_goal``: ground-truth rig pose within
    ``goal_rotation_deg`` and ``goal_translation_m`` of the desired one.
    """

    task_tolerance: float = 1e-9
    goal_rotation_deg: float = 1.0
    goal_translation_m: float = 0.01
    settle_window: int = 20
    settle_improvement: float = 0.02
    settled_ratio: float = 0.05
    divergence_factor: float = 1e3
    image_margin_px: float = 0.0
    min_conditioning: float = 1e-6
    min_depth_m: float = 0.05
    noise_floor_ratio: float = 15.0


@dataclass(frozen=True)
class Saturation:
    """Velocity limits per unit time (None = none); the whole screw is scaled (ViSP's way)."""

    max_linear_m: float | None = None
    max_angular_deg: float | None = None


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. Poses: ``T_rig_obj_initial`` / ``T_rig_obj_desired`` (object in rig)."""

    law: str
    object: ObjectModel
    T_rig_obj_initial: np.ndarray
    T_rig_obj_desired: np.ndarray
    iterations: int = 300
    dt: float = 1.0
    gains: Gains = Gains()
    seed: int = 0
    oriented_lines: bool = False
    desired_features: str = "model"
    noise: NoiseSpec = NoiseSpec()
    rig: StereoRig = field(default_factory=StereoRig.thesis)
    calibration_error: CalibrationError = CalibrationError()
    joints_initial: np.ndarray = field(default_factory=lambda: np.zeros(0))
    joints_desired: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stop: StopSpec = StopSpec()
    saturation: Saturation = Saturation()
    law_options: dict = field(default_factory=dict)
    robot: dict = field(default_factory=dict)
    measurement: dict = field(default_factory=dict)
    visibility: visibility_layer.VisibilitySpec = visibility_layer.VisibilitySpec()
    name: str = "scenario"
    meta: dict = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def model_rig(self) -> StereoRig:
        """The controller's rig model (the true rig with the calibration errors)."""
        return self.calibration_error.apply(self.rig)

    def with_initial(self, T_rig_obj_initial) -> "Scenario":
        return replace(self, T_rig_obj_initial=np.asarray(T_rig_obj_initial, float))


# --- loading ------------------------------------------------------------------------------
def builtin_dir():
    return resources.files("stereovs") / "scenarios"


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (``stereovs scenarios``)."""
    return sorted(p.name[:-5] for p in builtin_dir().iterdir() if p.name.endswith(".toml"))


def _parse_value(text: str):
    try:
        return parse_toml(f"x = {text}", "--set")["x"]
    except ConfigError:
        return text


def apply_overrides(data: dict, overrides: list[str] | None, source: str) -> dict:
    """Apply ``key=value`` overrides (dotted keys, TOML values) to the raw table."""
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError(f"{source}: --set {key.strip()!r}: empty key part")
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{source}: --set {key}: {p!r} is not a table")
        node[parts[-1]] = _parse_value(text.strip())
    return data


def load(name_or_path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load a built-in scenario by name or a TOML file by path, with optional overrides."""
    s = str(name_or_path)
    path = Path(s)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ConfigError(f"{s}: scenario file not found")
        source, name = str(path), path.stem
        data = read_toml(path, source)
    else:
        res = builtin_dir() / f"{s}.toml"
        if not res.is_file():
            raise ConfigError(
                f"{s!r} is neither a file nor a built-in scenario; built-ins: {', '.join(builtin_names())}"
            )
        source, name = f"<builtin {s}>", s
        data = read_toml(res, source)
    data = apply_overrides(data, overrides, source)
    return from_dict(data, source=source, name=data.get("name", name))


#: upper bounds of the values that size memory or time (a clear error instead of a memory error)
MAX_ITERATIONS = 1_000_000
MAX_POINTS_PER_LINE = 10_000
MAX_SETTLE_WINDOW = 100_000
MAX_LINES = 1_000
MAX_IMAGE_SIDE_PX = 20_000
#: upper bounds of the time step and the gains: a step dt·λ above 1e6 has no meaning
MAX_DT = 1e3
MAX_GAIN = 1e3


def _pose(rd: TableReader, data, key) -> np.ndarray:
    tab = rd.table(data, key, allowed=SECTION_KEYS[key])
    if not tab:
        rd.fail(key, "the table is required (translation and rotation of the object in the rig frame)")
    t = np.asarray(rd.vector(tab, "translation", f"{key}.translation", n=3, min=-1e3, max=1e3))
    r = np.asarray(rd.vector(tab, "rotation", f"{key}.rotation", [0, 0, 0], n=3))
    if np.linalg.norm(r) >= 180.0:
        rd.fail(f"{key}.rotation", f"the rotation angle must be below 180°, got {np.linalg.norm(r):.1f}°")
    return se3.make(so3.from_rotvec_deg(r), t)


def _rig(rd: TableReader, data) -> StereoRig:
    tab = rd.table(data, "rig", allowed=SECTION_KEYS["rig"])
    preset = tab.get("preset", "thesis")
    if preset != "thesis":
        rd.fail("rig.preset", "unknown preset; available: 'thesis'", preset)
    f = rd.number(tab, "focal_px", "rig.focal_px", 1200.0, min=0.0, min_open=True, max=1e6)
    cx, cy = rd.vector(tab, "principal_point_px", "rig.principal_point_px", [300.0, 200.0], n=2, min=-1e6, max=1e6)
    wh = np.asarray(rd.vector(tab, "image_size", "rig.image_size", [600, 400], n=2))
    if np.any(wh <= 0) or np.any(wh != np.round(wh)) or np.any(wh > MAX_IMAGE_SIDE_PX):
        rd.fail("rig.image_size", f"must be two integers [width, height] in 1..{MAX_IMAGE_SIDE_PX}", tab["image_size"])
    b = rd.number(tab, "baseline_m", "rig.baseline_m", 0.2, min=0.0, min_open=True, max=100.0)
    K = intrinsics(f, f, cx, cy)
    W, H = int(wh[0]), int(wh[1])
    return StereoRig(
        Camera(K, np.eye(3), [b / 2, 0, 0], W, H, "left"),
        Camera(K, np.eye(3), [-b / 2, 0, 0], W, H, "right"),
    )


def _object(rd: TableReader, data) -> ObjectModel:
    obj = rd.table(data, "object", allowed=SECTION_KEYS["object"])
    if "lines" not in obj:
        rd.fail("object.lines", "is required: a list of segments [[x, y, z], [x, y, z]] in metres")
    seg = rd.array(obj, "lines", "object.lines", shape=(None, 2, 3), max_size=6 * MAX_LINES,
                   what="must be a list of segments [[x, y, z], [x, y, z]] of finite numbers (metres)")
    if np.any(np.abs(seg) > 1e3):
        rd.fail("object.lines", "coordinates must be within ±1000 m", obj["lines"])
    lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
    if np.any(lengths < 1e-6):
        i = int(np.argmin(lengths))
        rd.fail(f"object.lines[{i}]", f"segment of zero length: {seg[i].tolist()}")
    art = rd.table(data, "articulated", allowed=SECTION_KEYS["articulated"])
    if not art:
        return rigid(seg)
    joints_raw = art.get("joints", [])
    if not isinstance(joints_raw, list) or not joints_raw:
        rd.fail("articulated.joints", "must be a non-empty list of tables {point = [x,y,z], axis = [x,y,z]}")
    joints = []
    for i, j in enumerate(joints_raw):
        if not isinstance(j, dict) or set(j) - {"point", "axis"}:
            rd.fail(f"articulated.joints[{i}]", "must be a table with keys point and axis")
        joints.append(Joint(
            np.asarray(rd.vector(j, "point", f"articulated.joints[{i}].point", n=3, min=-1e3, max=1e3)),
            np.asarray(rd.vector(j, "axis", f"articulated.joints[{i}].axis", n=3, nonzero=True)),
        ))
    if "link_of_line" not in art:
        rd.fail("articulated.link_of_line", "is required: the link index (0..joints) of each line")
    links = art["link_of_line"]
    if (not isinstance(links, list) or len(links) != len(seg)
            or any(isinstance(x, bool) or not isinstance(x, int) or not 0 <= x <= len(joints) for x in links)):
        rd.fail("articulated.link_of_line", f"must be one link index in 0..{len(joints)} per line ({len(seg)} lines)", links)
    try:
        model = ObjectModel(seg, np.asarray(links), tuple(joints))
        model.check_joint_axes()
    except ConfigError as exc:
        raise ConfigError(f"{rd.source}: {exc}") from None
    return model


def from_dict(data: dict, source: str = "<memory>", name: str = "scenario") -> Scenario:
    """Validate a raw TOML table into a :class:`Scenario`."""
    from stereovs.control import registry

    rd = TableReader(source)
    rd.top(data, "scenario", TOP_KEYS)
    if "name" in data:  # names the default output folder: a plain name
        given = rd.string(data, "name", max_length=200)
        if not given or given in (".", "..") or any(ch in given for ch in "/\\\0"):
            rd.fail("name", "must be a non-empty name without slashes", given)
    rd.string(data, "description", default="")
    if "law" not in data:
        rd.fail("law", f"is required; one of {', '.join(registry.names())}")
    law = rd.string(data, "law")
    try:
        law_cls = registry.get(law)
    except ConfigError as exc:
        rd.fail("law", str(exc))
    iterations = rd.integer(data, "iterations", default=300, min=0, min_open=True, max=MAX_ITERATIONS)
    dt = rd.number(data, "dt", default=1.0, min=0.0, min_open=True, max=MAX_DT)
    positive = dict(min=0.0, min_open=True, max=MAX_GAIN)
    g = rd.number(data, "gain", default=0.15, **positive)
    gains = Gains(
        translation=rd.number(data, "gain_translation", default=g, **positive),
        rotation=rd.number(data, "gain_rotation", default=g, **positive),
        joint=rd.number(data, "gain_joint", default=g, **positive),
    )
    seed = rd.integer(data, "seed", default=0, min=0, max=2 ** 63 - 1)
    oriented = rd.boolean(data, "oriented_lines", default=False)
    desired_features = data.get("desired_features", "model")
    if desired_features not in ("model", "taught"):
        rd.fail("desired_features", "must be 'model' or 'taught'", desired_features)
    obj = _object(rd, data)
    T0 = _pose(rd, data, "initial")
    T1 = _pose(rd, data, "desired")
    nz = rd.table(data, "noise", allowed=SECTION_KEYS["noise"])
    noise = NoiseSpec(
        pixel=rd.number(nz, "pixel", "noise.pixel", 0.0, min=0.0, max=1e3),
        points_per_line=rd.integer(nz, "points_per_line", "noise.points_per_line", 100, min=2, max=MAX_POINTS_PER_LINE),
    )
    rig = _rig(rd, data)
    ce = rd.table(data, "calibration_error", allowed=SECTION_KEYS["calibration_error"])
    pp_arr = rd.array(ce, "principal_point_px", "calibration_error.principal_point_px", [[0, 0], [0, 0]], shape=(2, 2),
                      what="must be [[dx, dy], [dx, dy]] (left, right)")
    calib = CalibrationError(
        rotation_deg=rd.vector(ce, "rotation_deg", "calibration_error.rotation_deg", [0, 0, 0], n=3, min=-180.0, max=180.0),
        translation_mm=rd.vector(ce, "translation_mm", "calibration_error.translation_mm", [0, 0, 0], n=3, min=-1e6, max=1e6),
        focal_px=rd.vector(ce, "focal_px", "calibration_error.focal_px", [0, 0], n=2, min=-1e6, max=1e6),
        principal_point_px=tuple(map(tuple, pp_arr.tolist())),
    )
    art = rd.table(data, "articulated", allowed=SECTION_KEYS["articulated"])
    k = obj.n_joints
    q0 = np.deg2rad(rd.vector(art, "initial_deg", "articulated.initial_deg", np.zeros(k), n=k, min=-360.0, max=360.0)) if k else np.zeros(0)
    q1 = np.deg2rad(rd.vector(art, "desired_deg", "articulated.desired_deg", np.zeros(k), n=k, min=-360.0, max=360.0)) if k else np.zeros(0)
    st = rd.table(data, "stop", allowed=SECTION_KEYS["stop"])
    d = StopSpec()
    sr = rd.within("stop")
    nonneg, pos = dict(min=0.0), dict(min=0.0, min_open=True)
    stop = StopSpec(
        task_tolerance=sr.number(st, "task_tolerance", default=d.task_tolerance, **nonneg),
        goal_rotation_deg=sr.number(st, "goal_rotation_deg", default=d.goal_rotation_deg, **pos, max=180.0),
        goal_translation_m=sr.number(st, "goal_translation_m", default=d.goal_translation_m, **pos),
        settle_window=sr.integer(st, "settle_window", default=d.settle_window, min=0, min_open=True, max=MAX_SETTLE_WINDOW),
        settle_improvement=sr.number(st, "settle_improvement", default=d.settle_improvement, **nonneg),
        settled_ratio=sr.number(st, "settled_ratio", default=d.settled_ratio, **pos),
        divergence_factor=sr.number(st, "divergence_factor", default=d.divergence_factor, **pos),
        image_margin_px=sr.number(st, "image_margin_px", default=d.image_margin_px, **nonneg, max=1e6),
        min_conditioning=sr.number(st, "min_conditioning", default=d.min_conditioning, **nonneg, max=1.0, max_open=True),
        min_depth_m=sr.number(st, "min_depth_m", default=d.min_depth_m, **nonneg),
        noise_floor_ratio=sr.number(st, "noise_floor_ratio", default=d.noise_floor_ratio, **nonneg),
    )
    sat = rd.table(data, "saturation", allowed=SECTION_KEYS["saturation"])
    saturation = Saturation(
        max_linear_m=rd.number(sat, "max_linear_m", "saturation.max_linear_m", None, **pos),
        max_angular_deg=rd.number(sat, "max_angular_deg", "saturation.max_angular_deg", None, **pos),
    )
    law_options = rd.table(data, "law_options")
    try:
        law_cls.validate_options(law_options)
    except ConfigError as exc:
        rd.fail("law_options", str(exc))
    meta = rd.table(data, "meta", allowed=SECTION_KEYS["meta"])
    for key in sorted(set(meta) - {"tags"}):
        rd.string(meta, key, f"meta.{key}")
    robot = rd.table(data, "robot")
    measurement = rd.table(data, "measurement")
    visibility = visibility_layer.parse(rd.within("visibility"), rd.table(data, "visibility", allowed=SECTION_KEYS["visibility"]))
    sc = Scenario(
        law=law, object=obj, T_rig_obj_initial=T0, T_rig_obj_desired=T1, iterations=int(iterations), dt=float(dt),
        gains=gains, seed=int(seed), oriented_lines=oriented, desired_features=desired_features, noise=noise, rig=rig, calibration_error=calib,
        joints_initial=q0, joints_desired=q1, stop=stop, saturation=saturation, law_options=dict(law_options),
        robot=dict(robot), measurement=dict(measurement), visibility=visibility, name=str(name), meta=dict(meta), source=source,
    )
    validate_geometry(sc, rd)
    _validate_extensions(sc)
    n = obj.n_lines
    if n < law_cls.min_lines or (law_cls.max_lines is not None and n > law_cls.max_lines):
        rd.fail("object.lines", f"law {law!r} needs {law_cls.min_lines}..{law_cls.max_lines or 'any'} lines, the object has {n}")
    if law_cls.articulated and k == 0:
        rd.fail("articulated", f"law {law!r} needs an articulated object (an [articulated] table with joints)")
    return sc


def _validate_extensions(sc: Scenario) -> None:
    """The [robot] and [measurement] tables belong to their plant / measurer, which validate them."""
    from stereovs.sim.measurement import measurer_class
    from stereovs.sim.plant import plant_class

    model = sc.robot.get("model", "none")
    if not isinstance(model, str):
        raise ConfigError(f"{sc.source}: robot.model: must be a string, got {model!r}")
    plant_class(model, sc.source).validate_table(sc.robot, sc)  # a port method (default: only 'model')
    mode = sc.measurement.get("mode", "lines")
    if not isinstance(mode, str):
        raise ConfigError(f"{sc.source}: measurement.mode: must be a string, got {mode!r}")
    mcls = measurer_class(mode, sc.source)
    mcls.validate_table(sc.measurement, sc)


def validate_geometry(sc: Scenario, rd: TableReader) -> None:
    """The object must be in front of both cameras and inside both images at the start and the
    goal, and every line must be reconstructable at the goal."""
    from stereovs.sim.measure import visibility

    for key, T, q in (("initial", sc.T_rig_obj_initial, sc.joints_initial), ("desired", sc.T_rig_obj_desired, sc.joints_desired)):
        seg = sc.object.segments_at(q[None] if q.size else None)[0]
        vis = visibility(sc.rig, se3.inverse(T)[None], seg[None], sc.stop)
        if not vis.in_front[0]:
            rd.fail(key, f"the object is behind (or within {sc.stop.min_depth_m} m of) a camera at the {key} pose")
        if not vis.in_image[0]:
            rd.fail(key, f"the object is not entirely inside both {sc.rig.left.width}×{sc.rig.left.height} images at the {key} pose")
        if key == "desired":
            cond = vis.conditioning[0]
            if np.any(cond <= max(sc.stop.min_conditioning, 1e-4)):
                i = int(np.argmin(cond))
                rd.fail(
                    "object.lines",
                    f"line {i} is (nearly) coplanar with the two camera centres at the desired pose "
                    f"(conditioning {cond[i]:.2g}): a line parallel to the baseline cannot be reconstructed (§2.3.6)",
                )
