"""The ``stereovs track`` loop: frames in, a screw per frame, optionally a robot through the safety layer.

:func:`run_stream` feeds the frames of a source to a :class:`StreamTracker`, writes each
:class:`~stereovs.vision.stream_track.FrameResult` as it comes (a callback: the CSV row, the
overlay) and, with a robot link (:class:`stereovs.robot.stream_link.RobotLink`: anything with
``command(result, time_s)``, ``advance(dt)`` and ``stop(reason)``), sends each frame's screw through the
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

import signal
import time
from dataclasses import dataclass
from typing import Callable, Iterable


from stereovs.vision.stream_track import StreamTracker

__all__ = ["RunResult", "TerminationSignal", "run_stream"]

@dataclass
class RunResult:
    """``results`` per frame; ``interrupted`` (a signal or an error); ``error`` the error's text;
    ``signum`` the signal that ended the stream (SIGINT, or SIGTERM/SIGHUP through
    :class:`TerminationSignal`; None otherwise); ``robot_stopped_at`` the wall-clock time
    ``robot.stop()`` returned (None without robot)."""

    results: list
    interrupted: bool = False
    error: str = ""
    signum: int | None = None
    robot_stopped_at: float | None = None


class TerminationSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP received while streaming (raised by the handler the ``track`` command
    installs): handled like Ctrl-C — the robot is stopped first, then the outputs written."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)
        self.signal_name = signal.Signals(signum).name


def run_stream(frames: Iterable, engine: StreamTracker, *, robot=None,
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
    except KeyboardInterrupt as exc:  # Ctrl-C, or a termination signal turned into one (TerminationSignal)
        out.interrupted = True
        out.signum = getattr(exc, "signum", int(signal.SIGINT))
        out.error = f"interrupted ({signal.Signals(out.signum).name})"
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
