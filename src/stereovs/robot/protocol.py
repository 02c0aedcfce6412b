"""The interface between servo loops and arms, and a simulated arm implementing it.

:class:`Robot` is a :class:`typing.Protocol`: any object with these methods is a robot for
stereovs (structural typing, no inheritance needed). A real driver wraps its vendor API —
see ``docs/robot.md``. :class:`SimulatedArm` implements it on top of a :class:`DHRobot` and
:mod:`stereovs.robot.control`, as a perfect velocity integrator (the thesis's simulation
assumption, §3.1.4: "the robot is considered as a perfect integrator").
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from stereovs.errors import StereovsError
from stereovs.geometry.validate import as_array
from stereovs.robot.control import RateControlConfig, StepRecord, joint_step, rate_step
from stereovs.robot.dh import DHRobot, as_joint_array


@runtime_checkable
class Robot(Protocol):
    """A velocity-controlled arm carrying the stereo rig.

    Units: rad, rad/s; rig twists ``(V, Ω)`` in m/s and rad/s expressed in the rig frame
    (the ViSP convention of :mod:`stereovs.geometry.se3`). A command holds until replaced or
    :meth:`stop` is called; drivers should also stop on their own if no command arrives
    within their controller's timeout.
    """

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        ...

    def read_joints(self) -> np.ndarray:
        """Current joint positions (rad), shape (n_joints,)."""
        ...

    def send_joint_velocity(self, qd) -> None:
        """Command joint velocities (rad/s), shape (n_joints,)."""
        ...

    def send_rig_velocity(self, twist) -> None:
        """Command the rig body twist ``(V, Ω)`` (m/s, rad/s, rig frame), shape (6,)."""
        ...

    def stop(self) -> None:
        """Command zero velocity immediately."""
        ...


class SimulatedArm:
    """A :class:`Robot` simulated by resolved-rate control of a DH model.

    ``robot``: the arm; ``q0``: initial joints (rad, inside the limits); ``config``: the
    resolved-rate parameters; ``T_world_base``: base pose in the world (4×4, default I);
    ``keep_records``: keep every step's :class:`StepRecord` in :attr:`records`.

    The commanded rig twist is re-resolved into q̇ at every :meth:`step` at the current q
    (DLS, saturation to the joint speed limits, Euler integration, joint-limit clamping), as
    a real arm's Cartesian velocity mode does at its servo rate.
    """

    def __init__(self, robot: DHRobot, q0, *, config: RateControlConfig = RateControlConfig(),
                 T_world_base=None, keep_records: bool = True):
        if not isinstance(robot, DHRobot):
            raise StereovsError(f"SimulatedArm: robot must be a DHRobot, got {type(robot).__name__}")
        q0 = as_joint_array("q0", q0, robot.n_joints)
        if q0.shape != (robot.n_joints,):
            raise StereovsError(f"SimulatedArm: q0 must have shape ({robot.n_joints},), got {q0.shape}")
        if not robot.within_limits(q0):
            raise StereovsError(f"SimulatedArm: q0 = {np.degrees(q0).round(3).tolist()}° is outside the joint "
                                f"limits of {robot.name}")
        self.robot = robot
        self.config = config
        self.T_world_base = np.eye(4) if T_world_base is None else as_array("T_world_base", T_world_base, (4, 4))
        if self.T_world_base.shape != (4, 4):
            raise StereovsError(f"SimulatedArm: T_world_base must be 4×4, got {self.T_world_base.shape}")
        self._q = q0.astype(float).copy()
        self._mode = "joint"
        self._command = np.zeros(robot.n_joints)
        self.time_s = 0.0
        self.keep_records = keep_records
        self.records: list[StepRecord] = []
        self.last_record: StepRecord | None = None

    # --- Robot protocol -------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    def read_joints(self) -> np.ndarray:
        return self._q.copy()

    def send_joint_velocity(self, qd) -> None:
        qd = as_joint_array("qd", qd, self.n_joints)
        if qd.shape != (self.n_joints,):
            raise StereovsError(f"send_joint_velocity: expected shape ({self.n_joints},), got {qd.shape}")
        self._mode, self._command = "joint", qd.copy()

    def send_rig_velocity(self, twist) -> None:
        tw = as_array("twist", twist, (6,))
        if tw.shape != (6,):
            raise StereovsError(f"send_rig_velocity: expected shape (6,), got {tw.shape}")
        self._mode, self._command = "rig", tw.copy()

    def stop(self) -> None:
        self._mode, self._command = "joint", np.zeros(self.n_joints)

    # --- simulation -----------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        """Current joints (rad), a copy."""
        return self._q.copy()

    @property
    def command(self) -> tuple[str, np.ndarray]:
        """The active command: ``("joint", q̇)`` or ``("rig", τ)``."""
        return self._mode, self._command.copy()

    def rig_pose(self, frame: str = "world") -> np.ndarray:
        """Current rig pose, ``T_world_rig`` (frame="world") or ``T_base_rig`` ("base")."""
        T = self.robot.fk_rig(self._q)
        if frame == "base":
            return T
        if frame == "world":
            return self.T_world_base @ T
        raise StereovsError(f"rig_pose: frame must be 'world' or 'base', got {frame!r}")

    def step(self, dt: float) -> StepRecord:
        """Advance the simulation by ``dt`` seconds under the active command."""
        if self._mode == "rig":
            q, rec = rate_step(self.robot, self._q, self._command, dt, self.config)
        else:
            q, rec = joint_step(self.robot, self._q, self._command, dt, self.config)
        self._q = q
        self.time_s += dt
        self.last_record = rec
        if self.keep_records:
            self.records.append(rec)
        return rec
