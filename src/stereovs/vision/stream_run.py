"""The ``stereovs track`` loop: frames in, a screw per frame, optionally a robot through the safety layer.

:func:`run_stream` feeds the frames of a source to a :class:`StreamTracker`, writes each
:class:`FrameResult` as it comes (a callback: the CSV row, the overlay) and, with a
:class:`RobotLink`, sends each frame's screw through the
:class:`~stereovs.robot.safety.SafetyLayer` to a :class:`~stereovs.robot.protocol.Robot`.

Robot rules: a frame that is not ``tracking``/``recovered`` (lost, skipped) or a singular law
sends zero (the robot is stopped); every other screw goes through the layer (speed limits,
watchdog, feature count, quality, joint limits) and the layer's command is sent. A
simulated arm (anything with a ``step(dt)`` method, e.g. :class:`SimulatedArm`) is advanced by
the time between frames. **Interruption:** on ``KeyboardInterrupt`` (SIGINT) or any error
the robot is stopped *first* (``robot.stop()``), then the loop returns what it gathered
(``interrupted = True``) so that the caller writes its outputs.

``realtime=True`` paces the frames by their timestamps (a recording played back at its own
rate, as a robot must see it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from stereovs.errors import ConfigError
from stereovs.vision.stream_track import FrameResult, StreamTracker

__all__ = ["RobotLink", "RunResult", "run_stream", "open_robot", "ROBOT_NAMES"]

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

    def command(self, r: FrameResult, time_s: float):
        """Filter and send the screw of one frame; returns the :class:`SafetyDecision` (or None when stopped)."""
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


@dataclass
class RunResult:
    """``results`` per frame; ``interrupted`` (SIGINT or an error); ``error`` the error's text;
    ``robot_stopped_at`` the wall-clock time ``robot.stop()`` returned (None without robot)."""

    results: list
    interrupted: bool = False
    error: str = ""
    robot_stopped_at: float | None = None


def run_stream(frames: Iterable, engine: StreamTracker, *, robot: RobotLink | None = None,
               on_frame: Callable | None = None, realtime: bool = False) -> RunResult:
    """Run ``engine`` over ``frames``; ``on_frame(frame, result, decision)`` after each frame (see the module doc)."""
    out = RunResult([])
    t_prev = None
    wall0 = stamp0 = None
    try:
        for fr in frames:
            if realtime:
                if wall0 is None:
                    wall0, stamp0 = time.monotonic(), float(fr.time_s)
                else:
                    delay = (float(fr.time_s) - stamp0) - (time.monotonic() - wall0)
                    if delay > 0:
                        time.sleep(delay)
            if robot is not None and t_prev is not None:
                robot.advance(float(fr.time_s) - t_prev)
            t_prev = float(fr.time_s)
            r = engine.process(fr)
            d = robot.command(r, float(fr.time_s)) if robot is not None else None
            out.results.append(r)
            if on_frame is not None:
                on_frame(fr, r, d)
    except KeyboardInterrupt:
        out.interrupted = True
        out.error = "interrupted (SIGINT)"
    except BaseException as exc:
        out.interrupted = True
        out.error = f"{type(exc).__name__}: {exc}"
        if robot is not None:
            robot.stop("error")
            out.robot_stopped_at = time.time()
        raise
    finally:
        if robot is not None and out.robot_stopped_at is None:
            robot.stop("interrupted" if out.interrupted else "end of stream")
            out.robot_stopped_at = time.time()
    return out
