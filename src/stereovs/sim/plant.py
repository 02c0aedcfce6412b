"""What moves the rig: the plants of the servo loop.

A plant implements the :class:`~stereovs.sim.ports.Plant` port: the engine hands it the
commanded rig screws, it moves the rig and reports the new rig poses ``T_obj_rig`` (object
frame = world frame) and, per run, an optional safety outcome that stops that run (e.g.
``joint_limit``). Plants are batch-first, and registered in the entry-point group
``stereovs.plants`` under their ``[robot] model`` (``pyproject.toml``):

* ``none`` — :class:`PerfectIntegrator` (the default): the thesis's perfect integrator,
  ``T_obj_rig ← T_obj_rig · exp(τ dt)`` (§3.1.4);
* ``viper650``, ``viper850`` — the arm in the loop (:class:`stereovs.robot.sim_plant.ViperPlant`).
"""

from __future__ import annotations

import numpy as np

from stereovs.geometry import se3
from stereovs.sim import ports
from stereovs.sim.ports import PlantStep


class PerfectIntegrator(ports.Plant):
    """The thesis's simulated robot: integrates the body-frame screw exactly over ``dt``."""

    name = "none"
    moves_subsets = True
    refills = True  # nothing but the poses per slot

    def __init__(self, T_obj_rig):
        self.T = np.asarray(T_obj_rig, float).copy()

    @classmethod
    def from_table(cls, table, sc, T_obj_rig):
        return cls(T_obj_rig)

    def step(self, twist, dt: float, active, runs=slice(None)) -> PlantStep:
        """Move the runs ``runs`` (indices or a slice of the batch) by their screws ``twist``."""
        T = se3.times_exp(self.T[runs], twist * dt, checked=False)  # the engine hands finite screws
        self.T[runs] = T
        return PlantStep(T, None)

    def restart(self, slots, T_obj_rig) -> None:
        """Slots ``slots`` of the batch start new runs at the rig poses ``T_obj_rig``."""
        self.T[slots] = T_obj_rig


def plant_class(model: str, source: str = "<scenario>"):
    """The plant class registered as ``model`` (ConfigError naming ``robot.model``)."""
    return ports.load(ports.PLANT_GROUP, model, "robot.model", source)


def scenario_plant_class(sc):
    """The plant class of the scenario's ``[robot] model`` (default ``none``)."""
    return plant_class(dict(sc.robot).get("model", "none"), sc.source)


def make_plant(sc, T_obj_rig) -> ports.Plant:
    """Build the scenario's plant for the batch of initial rig poses ``T_obj_rig (B, 4, 4)``."""
    return scenario_plant_class(sc).from_table(dict(sc.robot), sc, T_obj_rig)
