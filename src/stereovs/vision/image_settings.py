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

from stereovs.tables import TableReader
from stereovs.vision.detect import DETECTORS
from stereovs.vision.track import TrackConfig

__all__ = ["ImageSettings", "settings_from_table", "STYLES", "INITIALISATIONS", "PREDICTIONS", "METHODS", "CHOICES",
           "BOUNDS"]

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


#: bounds of the numeric keys: (min, max, min_open) — None = unbounded on that side
BOUNDS = {
    "rod_diameter_m": (0.0, 1.0, True), "foreground_grey": (0.0, 255.0, False), "background_grey": (0.0, 255.0, False),
    "blur_px": (0.0, 5.0, False), "sensor_noise_grey": (0.0, 255.0, False), "supersample": (4, 16, False),
    "init_max_distance_px": (0.0, 1e4, True), "max_motion_px": (0.0, 1e4, True), "max_frames_per_iteration": (1, 64, False),
    "search_radius_px": (1.0, 1e3, False), "min_contrast_grey": (0.0, 255.0, False),
}


def settings_from_table(table: dict, sc) -> ImageSettings:
    """Validate the ``[measurement]`` table into :class:`ImageSettings` (ConfigError naming the
    file and key, through :class:`stereovs.tables.TableReader`; bounds in :data:`BOUNDS`; the
    blur is at most 5 px because the tracker's windows grow with it)."""
    rd = TableReader(getattr(sc, "source", "<scenario>"), "measurement.")
    fields = {f.name: f for f in dataclasses.fields(ImageSettings)}
    if table.get("mode", "images") != "images":
        rd.fail("measurement.mode", "must be 'images' for this measurer", table.get("mode"))
    unknown = sorted(set(map(str, table)) - set(fields) - {"mode"})
    if unknown:
        rd.fail(f"measurement.{unknown[0]}", f"unknown key for mode 'images'; allowed: {', '.join(['mode'] + sorted(fields))}")
    vals = {}
    for key, f in fields.items():
        default = f.default
        lo, hi, lo_open = BOUNDS.get(key, (None, None, False))
        if isinstance(default, bool):
            vals[key] = rd.boolean(table, key, default=default)
        elif isinstance(default, str):
            vals[key] = rd.choice(table, key, default=default, choices=CHOICES[key])
        elif isinstance(default, int):
            vals[key] = rd.integer(table, key, default=default, min=lo, max=hi, min_open=lo_open)
        else:
            vals[key] = rd.number(table, key, default=default, min=lo, max=hi, min_open=lo_open)
    s = ImageSettings(**vals)
    if s.contrast_grey < max(2.0 * s.min_contrast_grey, 1.0):
        rd.fail("measurement.foreground_grey", f"contrast |foreground − background| = {s.contrast_grey:g} grey levels is "
                                               f"too low: the tracker needs at least 2 × min_contrast_grey = "
                                               f"{2.0 * s.min_contrast_grey:g}")
    if s.sensor_noise_grey > 0.25 * s.contrast_grey:
        rd.fail("measurement.sensor_noise_grey", f"σ = {s.sensor_noise_grey:g} is more than a quarter of the contrast "
                                                 f"({s.contrast_grey:g} grey levels): the edges would not be found")
    return s
