"""What moves the rig: the *plant* of the servo loop, behind one small interface.

The engine hands the plant the commanded rig screws; the plant moves the rig and reports
the new rig poses ``T_obj_rig`` (object frame = world frame) and, per run, an optional
safety outcome that stops that run (e.g. ``joint_limit``). Plants are batch-first.

* :class:`PerfectIntegrator` (``[robot] model = "none"``, the default): the thesis's
  perfect integrator, ``T_obj_rig ← T_obj_rig · exp(τ dt)`` (§3.1.4).
* A robot arm (``[robot] model = "viper650"`` …), registered in :data:`PLANTS` by import
  path. The interface a plant class implements:

  - ``validate_table(table, scenario)`` (classmethod, optional): check the ``[robot]`` table
    at load time, raising :class:`~stereovs.errors.ConfigError` naming the file and key;
  - ``from_table(table, scenario, T_obj_rig)`` (classmethod): build for the initial rig
    poses ``(B, 4, 4)`` of the batch;
  - ``initial_record() -> dict``: per-run values to record before the first command
    (e.g. ``{"q": (B, 6)}``), the same keys as ``PlantStep.record``;
  - ``step(twist (B, 6), dt, active (B,)) -> PlantStep``: apply the commands (zero for
    finished runs) for ``dt``; ``PlantStep.outcome`` names a safety stop ('' = none, or
    None for the whole batch when no run stops).

  - ``observe(obs, vis, time_s)`` (optional): called after every measurement, for safety
    checks on the measurements (watchdog, feature count, fit quality);
  - ``step_object_joints(q, joint_rates, dt) -> q`` (optional): the articulated object's
    joint motors (e.g. a speed limit); without it the engine integrates the rates exactly.

  The engine records the values as ``history["robot_<key>"]`` (one row per measurement).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stereovs.sim._registry import load_registered
from stereovs.geometry import se3


@dataclass
class PlantStep:
    """Result of one plant step for ``B`` runs: new poses, a per-run outcome ('' = none; the
    whole field None when no run stops), extra per-run values to record in the history (arrays
    with leading dimension B)."""

    T_obj_rig: np.ndarray
    outcome: np.ndarray | None
    record: dict = field(default_factory=dict)


class PerfectIntegrator:
    """The thesis's simulated robot: integrates the body-frame screw exactly over ``dt``."""

    name = "none"
    supports_runs = True  # step() can move a subset of the batch (``runs``)

    def __init__(self, T_obj_rig):
        self.T = np.asarray(T_obj_rig, float).copy()

    @classmethod
    def from_table(cls, table, sc, T_obj_rig):
        return cls(T_obj_rig)

    def step(self, twist, dt: float, active, runs=slice(None)) -> PlantStep:
        """Move the runs ``runs`` (indices or a slice of the batch) by their screws ``twist``."""
        T = se3.times_exp(self.T[runs], twist * dt)
        self.T[runs] = T
        return PlantStep(T, None)

    def initial_record(self) -> dict:
        return {}


#: plant name → "module:Class" (imported when a scenario asks for it)
PLANTS = {
    "none": "stereovs.sim.plant:PerfectIntegrator",
    "viper650": "stereovs.robot.sim_plant:ViperPlant",
    "viper850": "stereovs.robot.sim_plant:ViperPlant",
}


def plant_class(model: str, source: str = "<scenario>"):
    return load_registered(PLANTS, model, "robot.model", source)


def make_plant(sc, T_obj_rig):
    """Build the scenario's plant for the batch of initial rig poses ``T_obj_rig (B, 4, 4)``."""
    table = dict(sc.robot)
    model = table.get("model", "none")
    return plant_class(model, sc.source).from_table(table, sc, T_obj_rig)
