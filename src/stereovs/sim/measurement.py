"""How the controller measures the lines: the *measurer* of the servo loop, behind one interface.

* :class:`LineMeasurer` (``[measurement] mode = "lines"``, the default): ideal image lines of
  the true cameras, optionally through the thesis noise model (:mod:`stereovs.sim.measure`).
* ``mode = "images"``: rendered stereo images, line tracking and reconstruction
  (:mod:`stereovs.vision.in_the_loop`), registered in :data:`MEASURERS` by import path.

A measurer is built once per simulation with ``(scenario, model_rig, target, keys)`` and
called once per iteration with the true rig poses and the object segments (optionally with
``runs=``, the indices of the batch's runs being measured, so that finished runs are skipped);
it returns the
:class:`~stereovs.control.base.Observation` for the law and the true
:class:`~stereovs.sim.measure.Visibility` (whose ``tracking_lost`` may flag runs whose
tracker lost a line). It validates its own ``[measurement]`` table (``validate_table``).
"""

from __future__ import annotations


from stereovs.errors import ConfigError
from stereovs.sim._registry import load_registered
from stereovs.sim.measure import measure

MEASURERS = {
    "lines": "stereovs.sim.measurement:LineMeasurer",
    "images": "stereovs.vision.in_the_loop:ImageMeasurer",
    "mujoco": "stereovs.robot.mujoco_scene:MujocoMeasurer",
}


class LineMeasurer:
    """Ideal (optionally noisy) image lines: the thesis's simulated measurement."""

    name = "lines"

    @classmethod
    def validate_table(cls, table: dict, sc) -> None:
        extra = sorted(set(table) - {"mode"})
        if extra:
            raise ConfigError(f"{sc.source}: measurement.{extra[0]}: unknown key for mode 'lines' (only 'mode')")

    def __init__(self, sc, model_rig, target, keys):
        self.sc, self.model_rig, self.target, self.keys = sc, model_rig, target, keys

    def measure(self, T_obj_rig, seg_obj, iteration: int, runs=slice(None), fits: bool = True):
        """Measure the runs ``runs`` of the batch (their poses ``T_obj_rig``; indices or a slice);
        ``fits=False`` when the law does not read the line fits."""
        sc = self.sc
        return measure(T_obj_rig, seg_obj, sc.rig, self.model_rig, self.target, sc.noise, self.keys[runs], iteration,
                       sc.oriented_lines, sc.stop, fits=fits)


def measurer_class(mode: str, source: str = "<scenario>"):
    return load_registered(MEASURERS, mode, "measurement.mode", source)


def make_measurer(sc, model_rig, target, keys):
    return measurer_class(sc.measurement.get("mode", "lines"), sc.source)(sc, model_rig, target, keys)
