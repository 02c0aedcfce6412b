"""How the controller measures the lines: the measurers of the servo loop.

A measurer implements the :class:`~stereovs.sim.ports.Measurer` port and is registered in
the entry-point group ``stereovs.measurers`` under its ``[measurement] mode``
(``pyproject.toml``):

* ``lines`` — :class:`LineMeasurer` (the default): ideal image lines of the true cameras,
  optionally through the thesis noise model (:mod:`stereovs.sim.measure`);
* ``images`` — rendered stereo images, line tracking and reconstruction
  (:class:`stereovs.vision.in_the_loop.ImageMeasurer`);
* ``mujoco`` — the same pipeline fed with MuJoCo renderings
  (:class:`stereovs.robot.mujoco_scene.MujocoMeasurer`).
"""

from __future__ import annotations

from stereovs.sim import ports
from stereovs.sim.measure import measure


class LineMeasurer(ports.Measurer):
    """Ideal (optionally noisy) image lines: the thesis's simulated measurement."""

    name = "lines"
    measures_subsets = True
    ideal = True  # exact lines but for the thesis noise model of [noise]
    omits_lines = True  # measure(..., lines=False) skips the Plücker reconstruction
    refills = True  # a slot's only memory is its run's random key

    def __init__(self, sc, model_rig, target, keys):
        self.sc, self.model_rig, self.target, self.keys = sc, model_rig, target, keys

    def measure(self, T_obj_rig, seg_obj, iteration, runs=slice(None), fits: bool = True, lines: bool = True):
        """Measure the runs ``runs`` of the batch (their poses ``T_obj_rig``; indices or a slice)
        at ``iteration`` (one for all, or one per run); ``fits=False`` when the law does not read
        the line fits, ``lines=False`` when nothing reads the Plücker lines ``v, w`` (left NaN)."""
        sc = self.sc
        return measure(T_obj_rig, seg_obj, sc.rig, self.model_rig, self.target, sc.noise, self.keys[runs], iteration,
                       sc.oriented_lines, sc.stop, fits=fits, lines=lines)

    def restart(self, slots, keys) -> None:
        """Slots ``slots`` of the batch hold new runs with the random keys ``keys``."""
        self.keys[slots] = keys


def measurer_class(mode: str, source: str = "<scenario>"):
    """The measurer class registered as ``mode`` (ConfigError naming ``measurement.mode``)."""
    return ports.load(ports.MEASURER_GROUP, mode, "measurement.mode", source)


def scenario_measurer_class(sc):
    """The measurer class of the scenario's ``[measurement] mode`` (default ``lines``)."""
    return measurer_class(sc.measurement.get("mode", "lines"), sc.source)


def make_measurer(sc, model_rig, target, keys) -> ports.Measurer:
    """The scenario's measurer for a batch with random keys ``keys (B,)``."""
    return scenario_measurer_class(sc)(sc, model_rig, target, keys)
