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

import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from stereovs.tables import TableReader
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
    "robot", "measurement",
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
        return tomllib.loads(f"x = {text}")["x"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, overrides: list[str] | None, source: str) -> dict:
    """Apply ``key=value`` overrides (dotted keys, TOML values) to the raw table."""
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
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
        if not path.is_file():
            raise ConfigError(f"{s}: scenario file not found")
        text = path.read_text(encoding="utf-8")
        source, name = str(path), path.stem
    else:
        res = builtin_dir() / f"{s}.toml"
        if not res.is_file():
            raise ConfigError(
                f"{s!r} is neither a file nor a built-in scenario; built-ins: {', '.join(builtin_names())}"
            )
        text, source, name = res.read_text(encoding="utf-8"), f"<builtin {s}>", s
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    data = apply_overrides(data, overrides, source)
    return from_dict(data, source=source, name=data.get("name", name))


class _Reader(TableReader):
    """Typed access to a scenario's TOML tables with messages naming the file and the key."""

    def number(self, table, key, path, default=None, *, positive=False, nonneg=False, integer=False):
        if key not in table:
            if default is None:
                self.fail(path, "is required")
            return default
        val = table[key]
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            self.fail(path, f"must be a number, got {val!r}")
        if integer and not isinstance(val, int):
            self.fail(path, f"must be an integer, got {val!r}")
        if not np.isfinite(val):
            self.fail(path, f"must be finite, got {val!r}")
        if positive and not val > 0:
            self.fail(path, f"must be > 0, got {val!r}")
        if nonneg and not val >= 0:
            self.fail(path, f"must be ≥ 0, got {val!r}")
        return val

    def vector(self, table, key, path, n, default=None):
        if key not in table:
            if default is None:
                self.fail(path, "is required")
            return np.asarray(default, float)
        val = table[key]
        try:
            arr = np.asarray(val, dtype=float)
        except (TypeError, ValueError):
            self.fail(path, f"must be a list of {n} numbers, got {val!r}")
        if arr.shape != (n,) or any(isinstance(x, bool) for x in np.ravel(val)):
            self.fail(path, f"must be a list of {n} numbers, got {val!r}")
        if not np.all(np.isfinite(arr)):
            self.fail(path, f"must be finite, got {val!r}")
        return arr


def _pose(rd: _Reader, data, key) -> np.ndarray:
    tab = rd.table(data, key, allowed=SECTION_KEYS[key])
    if not tab:
        rd.fail(key, "the table is required (translation and rotation of the object in the rig frame)")
    t = rd.vector(tab, "translation", f"{key}.translation", 3)
    r = rd.vector(tab, "rotation", f"{key}.rotation", 3, default=[0, 0, 0])
    if np.linalg.norm(r) >= 180.0:
        rd.fail(f"{key}.rotation", f"the rotation angle must be below 180°, got {np.linalg.norm(r):.1f}°")
    return se3.make(so3.from_rotvec_deg(r), t)


def _rig(rd: _Reader, data) -> StereoRig:
    tab = rd.table(data, "rig", allowed=SECTION_KEYS["rig"])
    preset = tab.get("preset", "thesis")
    if preset != "thesis":
        rd.fail("rig.preset", f"unknown preset {preset!r}; available: 'thesis'")
    f = rd.number(tab, "focal_px", "rig.focal_px", 1200.0, positive=True)
    cx, cy = rd.vector(tab, "principal_point_px", "rig.principal_point_px", 2, [300.0, 200.0])
    wh = rd.vector(tab, "image_size", "rig.image_size", 2, [600, 400])
    if np.any(wh <= 0) or np.any(wh != np.round(wh)):
        rd.fail("rig.image_size", f"must be two positive integers [width, height], got {wh.tolist()}")
    b = rd.number(tab, "baseline_m", "rig.baseline_m", 0.2, positive=True)
    K = intrinsics(f, f, cx, cy)
    W, H = int(wh[0]), int(wh[1])
    return StereoRig(
        Camera(K, np.eye(3), [b / 2, 0, 0], W, H, "left"),
        Camera(K, np.eye(3), [-b / 2, 0, 0], W, H, "right"),
    )


def _object(rd: _Reader, data) -> ObjectModel:
    obj = rd.table(data, "object", allowed=SECTION_KEYS["object"])
    if "lines" not in obj:
        rd.fail("object.lines", "is required: a list of segments [[x, y, z], [x, y, z]] in metres")
    try:
        seg = np.asarray(obj["lines"], dtype=float)
    except (TypeError, ValueError):
        rd.fail("object.lines", "must be a list of segments [[x, y, z], [x, y, z]] of numbers")
    if seg.ndim != 3 or seg.shape[1:] != (2, 3) or seg.shape[0] == 0:
        rd.fail("object.lines", f"must be a list of segments [[x, y, z], [x, y, z]], got shape {seg.shape}")
    if not np.all(np.isfinite(seg)):
        rd.fail("object.lines", "contains non-finite coordinates")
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
        joints.append(
            Joint(rd.vector(j, "point", f"articulated.joints[{i}].point", 3), rd.vector(j, "axis", f"articulated.joints[{i}].axis", 3))
        )
    if "link_of_line" not in art:
        rd.fail("articulated.link_of_line", "is required: the link index (0..joints) of each line")
    try:
        model = ObjectModel(seg, np.asarray(art["link_of_line"]), tuple(joints))
        model.check_joint_axes()
    except ConfigError as exc:
        raise ConfigError(f"{rd.source}: {exc}") from None
    return model


def from_dict(data: dict, source: str = "<memory>", name: str = "scenario") -> Scenario:
    """Validate a raw TOML table into a :class:`Scenario`."""
    from stereovs.control import registry

    rd = _Reader(source)
    rd.top(data, "scenario", TOP_KEYS)
    if "law" not in data:
        rd.fail("law", f"is required; one of {', '.join(registry.names())}")
    law = data["law"]
    if not isinstance(law, str):
        rd.fail("law", f"must be a string, got {law!r}")
    try:
        law_cls = registry.get(law)
    except ConfigError as exc:
        rd.fail("law", str(exc))
    iterations = rd.number(data, "iterations", "iterations", 300, positive=True, integer=True)
    dt = rd.number(data, "dt", "dt", 1.0, positive=True)
    g = rd.number(data, "gain", "gain", 0.15, positive=True)
    gains = Gains(
        translation=rd.number(data, "gain_translation", "gain_translation", g, positive=True),
        rotation=rd.number(data, "gain_rotation", "gain_rotation", g, positive=True),
        joint=rd.number(data, "gain_joint", "gain_joint", g, positive=True),
    )
    seed = rd.number(data, "seed", "seed", 0, nonneg=True, integer=True)
    oriented = data.get("oriented_lines", False)
    if not isinstance(oriented, bool):
        rd.fail("oriented_lines", f"must be true or false, got {oriented!r}")
    desired_features = data.get("desired_features", "model")
    if desired_features not in ("model", "taught"):
        rd.fail("desired_features", f"must be 'model' or 'taught', got {desired_features!r}")
    obj = _object(rd, data)
    T0 = _pose(rd, data, "initial")
    T1 = _pose(rd, data, "desired")
    nz = rd.table(data, "noise", allowed=SECTION_KEYS["noise"])
    noise = NoiseSpec(
        pixel=float(rd.number(nz, "pixel", "noise.pixel", 0.0, nonneg=True)),
        points_per_line=int(rd.number(nz, "points_per_line", "noise.points_per_line", 100, positive=True, integer=True)),
    )
    if noise.points_per_line < 2:
        rd.fail("noise.points_per_line", f"must be ≥ 2, got {noise.points_per_line}")
    rig = _rig(rd, data)
    ce = rd.table(data, "calibration_error", allowed=SECTION_KEYS["calibration_error"])
    pp = ce.get("principal_point_px", [[0, 0], [0, 0]])
    try:
        pp_arr = np.asarray(pp, float)
    except (TypeError, ValueError):
        pp_arr = np.zeros(0)
    if pp_arr.shape != (2, 2) or not np.all(np.isfinite(pp_arr)):
        rd.fail("calibration_error.principal_point_px", f"must be [[dx, dy], [dx, dy]] (left, right), got {pp!r}")
    calib = CalibrationError(
        rotation_deg=tuple(rd.vector(ce, "rotation_deg", "calibration_error.rotation_deg", 3, [0, 0, 0])),
        translation_mm=tuple(rd.vector(ce, "translation_mm", "calibration_error.translation_mm", 3, [0, 0, 0])),
        focal_px=tuple(rd.vector(ce, "focal_px", "calibration_error.focal_px", 2, [0, 0])),
        principal_point_px=tuple(map(tuple, pp_arr)),
    )
    art = rd.table(data, "articulated", allowed=SECTION_KEYS["articulated"])
    k = obj.n_joints
    q0 = np.deg2rad(rd.vector(art, "initial_deg", "articulated.initial_deg", k, np.zeros(k))) if k else np.zeros(0)
    q1 = np.deg2rad(rd.vector(art, "desired_deg", "articulated.desired_deg", k, np.zeros(k))) if k else np.zeros(0)
    st = rd.table(data, "stop", allowed=SECTION_KEYS["stop"])
    d = StopSpec()
    stop = StopSpec(
        task_tolerance=rd.number(st, "task_tolerance", "stop.task_tolerance", d.task_tolerance, nonneg=True),
        goal_rotation_deg=rd.number(st, "goal_rotation_deg", "stop.goal_rotation_deg", d.goal_rotation_deg, positive=True),
        goal_translation_m=rd.number(st, "goal_translation_m", "stop.goal_translation_m", d.goal_translation_m, positive=True),
        settle_window=rd.number(st, "settle_window", "stop.settle_window", d.settle_window, positive=True, integer=True),
        settle_improvement=rd.number(st, "settle_improvement", "stop.settle_improvement", d.settle_improvement, nonneg=True),
        settled_ratio=rd.number(st, "settled_ratio", "stop.settled_ratio", d.settled_ratio, positive=True),
        divergence_factor=rd.number(st, "divergence_factor", "stop.divergence_factor", d.divergence_factor, positive=True),
        image_margin_px=rd.number(st, "image_margin_px", "stop.image_margin_px", d.image_margin_px, nonneg=True),
        min_conditioning=rd.number(st, "min_conditioning", "stop.min_conditioning", d.min_conditioning, nonneg=True),
        min_depth_m=rd.number(st, "min_depth_m", "stop.min_depth_m", d.min_depth_m, nonneg=True),
        noise_floor_ratio=rd.number(st, "noise_floor_ratio", "stop.noise_floor_ratio", d.noise_floor_ratio, nonneg=True),
    )
    sat = rd.table(data, "saturation", allowed=SECTION_KEYS["saturation"])
    saturation = Saturation(
        max_linear_m=rd.number(sat, "max_linear_m", "saturation.max_linear_m", None, positive=True) if "max_linear_m" in sat else None,
        max_angular_deg=rd.number(sat, "max_angular_deg", "saturation.max_angular_deg", None, positive=True) if "max_angular_deg" in sat else None,
    )
    law_options = rd.table(data, "law_options")
    try:
        law_cls.validate_options(law_options)
    except ConfigError as exc:
        rd.fail("law_options", str(exc))
    meta = rd.table(data, "meta", allowed=SECTION_KEYS["meta"])
    robot = rd.table(data, "robot")
    measurement = rd.table(data, "measurement")
    sc = Scenario(
        law=law, object=obj, T_rig_obj_initial=T0, T_rig_obj_desired=T1, iterations=int(iterations), dt=float(dt),
        gains=gains, seed=int(seed), oriented_lines=oriented, desired_features=desired_features, noise=noise, rig=rig, calibration_error=calib,
        joints_initial=q0, joints_desired=q1, stop=stop, saturation=saturation, law_options=dict(law_options),
        robot=dict(robot), measurement=dict(measurement), name=str(name), meta=dict(meta), source=source,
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
    cls = plant_class(model, sc.source)
    if hasattr(cls, "validate_table"):
        cls.validate_table(sc.robot, sc)
    elif set(sc.robot) - {"model"}:
        raise ConfigError(f"{sc.source}: robot.{sorted(set(sc.robot) - {'model'})[0]}: unknown key for model {model!r}")
    mode = sc.measurement.get("mode", "lines")
    if not isinstance(mode, str):
        raise ConfigError(f"{sc.source}: measurement.mode: must be a string, got {mode!r}")
    mcls = measurer_class(mode, sc.source)
    mcls.validate_table(sc.measurement, sc)


def validate_geometry(sc: Scenario, rd: _Reader) -> None:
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
