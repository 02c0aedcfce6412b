"""The ``[measurement]`` table of ``mode = "images"``: :class:`ImageSettings`, validated on load.

The settings of the image-in-the-loop measurer (:mod:`stereovs.vision.in_the_loop`): what is
drawn, the optical blur and sensor noise, the renderer, the tracker's start-up, prediction and
search (units in the names). The MuJoCo measurer reads the same table
(:mod:`stereovs.robot.mujoco_scene`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError
from stereovs.vision.detect import DETECTORS
from stereovs.vision.track import TrackConfig

__all__ = ["ImageSettings", "settings_from_table", "STYLES", "INITIALISATIONS", "PREDICTIONS", "METHODS", "CHOICES"]

STYLES = ("rods", "polygon")
INITIALISATIONS = ("true_pose", "target")
PREDICTIONS = ("odometry", "none")
METHODS = ("exact", "supersample")


@dataclass(frozen=True)
class ImageSettings:
    """The ``[measurement]`` table of ``mode = "images"`` (module doc; units in the names).

    ``object_style`` ``"rods"`` | ``"polygon"``; ``rod_diameter_m`` (m); ``foreground_grey``,
    ``background_grey`` (0–255: object and background); ``blur_px`` (σ of the optical blur,
    px: rendered, and expected by the tracker); ``sensor_noise_grey`` (σ of the additive
    noise, grey levels, also added to an image source's images); ``render_method``
    ``"exact"`` (area coverage) | ``"supersample"`` (``supersample``×, ≥ 4); ``detector`` one
    of :data:`stereovs.vision.detect.DETECTORS` (start-up and recovery); ``initialisation``
    ``"true_pose"`` | ``"target"``; ``init_max_distance_px``; ``prediction`` ``"odometry"`` |
    ``"none"``; ``max_motion_px``, ``max_frames_per_iteration``: intermediate camera frames
    so that no predicted edge moves more than ``max_motion_px`` between two frames (at most
    that many frames per iteration); ``search_radius_px``, ``min_contrast_grey`` (tracker);
    ``recover`` (re-detect lost edges around their prediction).
    """

    object_style: str = "rods"
    rod_diameter_m: float = 0.02
    foreground_grey: float = 230.0
    background_grey: float = 30.0
    blur_px: float = 1.0
    sensor_noise_grey: float = 2.0
    render_method: str = "exact"
    supersample: int = 8
    detector: str = "lsd"
    initialisation: str = "true_pose"
    init_max_distance_px: float = 30.0
    prediction: str = "odometry"
    max_motion_px: float = 10.0
    max_frames_per_iteration: int = 32
    search_radius_px: float = 6.0
    min_contrast_grey: float = 12.0
    recover: bool = True

    @property
    def contrast_grey(self) -> float:
        return abs(self.foreground_grey - self.background_grey)

    def track_config(self) -> TrackConfig:
        return TrackConfig(search_radius=float(self.search_radius_px), blur_sigma=max(float(self.blur_px), 0.5),
                           min_contrast=float(self.min_contrast_grey), extend=0.0)

    def min_rod_width_px(self) -> float:
        """Narrowest rod image (px) the tracker can follow: both edges with their blur
        windows and plateaus (:mod:`stereovs.vision.track`) must fit across the rod."""
        psf = np.sqrt(max(self.blur_px, 0.5) ** 2 + 1.0 / 12.0)
        return float(2.0 * 3.0 * psf + TrackConfig().plateau + 2.0)


CHOICES = {"object_style": STYLES, "render_method": METHODS, "detector": DETECTORS,
            "initialisation": INITIALISATIONS, "prediction": PREDICTIONS}


def settings_from_table(table: dict, sc) -> ImageSettings:
    """Validate the ``[measurement]`` table into :class:`ImageSettings` (ConfigError naming the key)."""
    src = getattr(sc, "source", "<scenario>")

    def fail(key, why):
        raise ConfigError(f"{src}: measurement.{key}: {why}")

    fields = {f.name: f for f in dataclasses.fields(ImageSettings)}
    if table.get("mode", "images") != "images":
        fail("mode", f"must be 'images' for this measurer, got {table.get('mode')!r}")
    unknown = sorted(set(table) - set(fields) - {"mode"})
    if unknown:
        fail(unknown[0], f"unknown key for mode 'images'; allowed: {', '.join(['mode'] + sorted(fields))}")
    vals = {}
    for key, f in fields.items():
        if key not in table:
            continue
        val = table[key]
        default = f.default
        if isinstance(default, bool):
            if not isinstance(val, bool):
                fail(key, f"must be true or false, got {val!r}")
        elif isinstance(default, str):
            if not isinstance(val, str) or val not in CHOICES[key]:
                fail(key, f"must be one of {', '.join(repr(c) for c in CHOICES[key])}, got {val!r}")
        elif isinstance(default, int):
            if isinstance(val, bool) or not isinstance(val, int):
                fail(key, f"must be an integer, got {val!r}")
        else:
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
                fail(key, f"must be a finite number, got {val!r}")
            val = float(val)
        vals[key] = val
    s = ImageSettings(**vals)
    for key in ("foreground_grey", "background_grey"):
        if not 0.0 <= getattr(s, key) <= 255.0:
            fail(key, f"must be a grey level in [0, 255], got {getattr(s, key)!r}")
    for key in ("rod_diameter_m", "init_max_distance_px", "max_motion_px"):
        if not getattr(s, key) > 0:
            fail(key, f"must be > 0, got {getattr(s, key)!r}")
    for key in ("blur_px", "sensor_noise_grey", "min_contrast_grey"):
        if not getattr(s, key) >= 0:
            fail(key, f"must be ≥ 0, got {getattr(s, key)!r}")
    if s.blur_px > 5.0:
        fail("blur_px", f"must be ≤ 5 px (the tracker's windows grow with the blur), got {s.blur_px!r}")
    if not s.search_radius_px >= 1.0:
        fail("search_radius_px", f"must be ≥ 1 px, got {s.search_radius_px!r}")
    if not 1 <= s.max_frames_per_iteration <= 64:
        fail("max_frames_per_iteration", f"must be an integer in 1..64, got {s.max_frames_per_iteration!r}")
    if s.supersample < 4:
        fail("supersample", f"must be ≥ 4, got {s.supersample!r}")
    if s.contrast_grey < max(2.0 * s.min_contrast_grey, 1.0):
        fail("foreground_grey", f"contrast |foreground − background| = {s.contrast_grey:g} grey levels is too low: "
                                f"the tracker needs at least 2 × min_contrast_grey = {2.0 * s.min_contrast_grey:g}")
    if s.sensor_noise_grey > 0.25 * s.contrast_grey:
        fail("sensor_noise_grey", f"σ = {s.sensor_noise_grey:g} is more than a quarter of the contrast "
                                  f"({s.contrast_grey:g} grey levels): the edges would not be found")
    return s
