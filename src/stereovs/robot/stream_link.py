"""A robot behind the safety layer for ``stereovs track``: the per-frame link and the robots known by name.

:class:`RobotLink` sends each stream frame's screw through the
:class:`~stereovs.robot.safety.SafetyLayer` to a :class:`~stereovs.robot.protocol.Robot`
(:func:`stereovs.vision.stream_run.run_stream` calls it once per frame); :func:`open_robot`
builds a robot from its ``--robot`` name. A frame that is not ``tracking``/``recovered`` (lost,
skipped) or a singular law sends zero (the robot is stopped); every other screw goes through the
layer (speed limits, watchdog, feature count, quality, joint limits) and the layer's command is
sent. A simulated arm (anything with a ``step(dt)`` method, e.g. :class:`SimulatedArm`) is
advanced by the time between frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stereovs.errors import ConfigError

__all__ = ["RobotLink", "open_robot", "ROBOT_NAMES"]

#: simulated robots known by name (``--robot``); ``module:callable`` loads a user's driver
ROBOT_NAMES = ("sim-viper650", "sim-viper850")


def open_robot(name: str):
    """A :class:`Robot` by name: ``sim-viper650``/``sim-viper850`` (a :class:`SimulatedArm` at the
    simulator's default desired joints), or ``package.module:factory`` — a callable returning a
    driver that implements the Robot protocol."""
    from stereovs.robot import Robot, SimulatedArm, viper650, viper850
    from stereovs.robot.plant_spec import DEFAULT_Q_DESIRED_DEG

    if name in ROBOT_NAMES:
        model = viper650() if name == "sim-viper650" else viper850()
        return SimulatedArm(model, np.radians(DEFAULT_Q_DESIRED_DEG), keep_records=False)
    if ":" not in name:
        raise ConfigError(f"--robot: unknown robot {name!r}; known: {', '.join(ROBOT_NAMES)} or module:factory")
    import importlib

    mod_name, _, attr = name.partition(":")
    try:
        factory = getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"--robot {name}: cannot load the driver factory ({exc})") from None
    robot = factory()
    if not isinstance(robot, Robot):
        raise ConfigError(f"--robot {name}: {type(robot).__name__} does not implement the Robot protocol "
                          "(n_joints, read_joints, send_joint_velocity, send_rig_velocity, stop)")
    return robot


@dataclass
class RobotLink:
    """A robot behind a safety layer. ``safety``: a :class:`SafetyLayer` (its ``robot`` model, when
    given, enables the joint-limit check). ``log``: one ``(frame, outcome, command)`` per frame."""

    robot: object
    safety: object
    name: str = ""
    stopped_reason: str = ""
    log: list = field(default_factory=list)
    _last_meas: float | None = None

    def command(self, r, time_s: float):
        """Filter and send the screw of one frame (``r``: a :class:`~stereovs.vision.stream_track.FrameResult`); returns the :class:`SafetyDecision` (or None when stopped)."""
        from stereovs.robot.safety import SafetyContext

        if not r.moving:
            self.robot.stop()
            self.log.append((r.index, "stopped:" + r.status, np.zeros(6)))
            return None
        self._last_meas = time_s
        ctx = SafetyContext(time_s=time_s, last_measurement_time_s=self._last_meas, n_features=r.n_lines,
                            quality=r.quality if np.isfinite(r.quality) else 0.0, singular=r.singular,
                            q=np.asarray(self.robot.read_joints(), float))
        d = self.safety.filter(np.asarray(r.twist, float), ctx)
        if d.stopped:
            self.robot.stop()
        else:
            self.robot.send_rig_velocity(d.command)
        self.log.append((r.index, str(d.outcome), d.command))
        return d

    def advance(self, dt: float) -> None:
        """Let a simulated arm integrate its command for ``dt`` seconds (real arms move by themselves)."""
        step = getattr(self.robot, "step", None)
        if callable(step) and dt > 0:
            step(dt)

    def stop(self, reason: str) -> None:
        self.robot.stop()
        self.stopped_reason = reason
