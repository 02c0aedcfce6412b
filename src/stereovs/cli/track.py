"""``stereovs track SOURCE --calib CALIB --target target.json --law LAW --out DIR [--robot NAME]``.

Associates the taught lines with the first frame's lines (no correspondence given:
hypothesise and verify on the Plücker residual, up to ``--max-rotation-deg`` /
``--max-translation-m`` from the taught view), tracks them frame to frame, re-detects and
re-associates after a loss, and runs the law on every frame (:mod:`stereovs.vision.stream_track`).
Writes ``DIR/frames.csv`` (one row per input frame), ``DIR/summary.json``, ``DIR/screw.png``,
``DIR/pose.png`` and ``DIR/overlay.png`` (:mod:`stereovs.vision.stream_outputs`).

``--robot NAME`` (``sim-viper650``, ``sim-viper850`` or ``module:factory``) sends each screw
through the safety layer to the robot. SIGINT (Ctrl-C), SIGTERM and SIGHUP stop the robot first,
then write everything gathered so far, and exit with 130, 143 and 129. Bad inputs exit 2 with the file and the reason.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from stereovs.cli.teach import add_source_arguments, calibration_from_args, open_source_from_args, source_name
from stereovs.errors import ConfigError


def _law_options(items) -> dict:
    out = {}
    for item in items or ():
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--law-option: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(val)
        except json.JSONDecodeError:
            out[key.strip()] = val
    return out


def _safety(args, engine, robot):
    from stereovs.robot import DHRobot, SafetyConfig, SafetyLayer

    for key in ("max_linear_speed", "max_angular_speed_deg", "watchdog_s"):
        val = getattr(args, key)
        if not (np.isfinite(val) and val > 0):
            raise ConfigError(f"--{key.replace('_', '-')}: must be a positive number, got {val}")
    cfg = SafetyConfig(dt_s=args.control_period, watchdog_timeout_s=args.watchdog_s, min_features=engine.need_lines,
                       min_quality=0.3, max_condition_number=None, max_linear_speed_m_s=args.max_linear_speed,
                       max_angular_speed_rad_s=float(np.radians(args.max_angular_speed_deg)),
                       joint_margin=float(np.radians(2.0)))
    model = getattr(robot, "robot", None)
    return SafetyLayer(cfg, robot=model if isinstance(model, DHRobot) else None)


def run(args) -> int:
    from stereovs.vision import stream_outputs as so
    from stereovs.robot.stream_link import RobotLink, open_robot
    from stereovs.vision.stream_run import run_stream
    from stereovs.vision.stream_track import StreamSettings, StreamTracker
    from stereovs.vision.target import read_target

    target = read_target(args.target)
    settings = StreamSettings(law=args.law, law_options=_law_options(args.law_option), gain=args.gain,
                              detector=args.detector, min_length_px=args.min_length,
                              search_radius_px=args.search_radius, blur_sigma_px=args.blur_px,
                              max_rotation_deg=args.max_rotation_deg,
                              max_translation_m=args.max_translation_m)
    if not (args.control_period > 0):
        raise ConfigError(f"--control-period: must be positive (s), got {args.control_period}")
    out = Path(args.out)
    with open_source_from_args(args) as src:
        calib = calibration_from_args(args, src)
        engine = StreamTracker(calib, target, settings)
        link = None
        if args.robot is not None:
            robot = open_robot(args.robot)
            link = RobotLink(robot, _safety(args, engine, robot), name=args.robot)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
        writer = so.FramesWriter(out / "frames.csv", robot=link is not None)
        strip = so.OverlayStrip()

        def on_frame(fr, r, d):
            writer.write(r, d)
            if r.status != "skipped" and fr.left is not None:
                strip.add(fr.left, r)

        if link is not None:
            print(f"track: robot {args.robot} connected; Ctrl-C stops it", file=sys.stderr)
        try:
            with _termination_stops_the_stream():
                res = run_stream(src, engine, robot=link, on_frame=on_frame, realtime=args.realtime)
        finally:
            writer.close()
        # from here on a second Ctrl-C must not cut the outputs short (the robot is already stopped)
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            written_at = time.time()
            paths = [out / "frames.csv", *so.plot_run(out, res.results)]
            p = strip.write(out / "overlay.png")
            if p is not None:
                paths.append(p)
            summary = _summary(args, target, engine, res, link, source_name(args), calib, written_at)
            summary["outputs"] = [q.name for q in paths] + ["summary.json"]
            so.write_summary(out / "summary.json", summary)
        finally:
            signal.signal(signal.SIGINT, previous)
    counts = summary["status_counts"]
    print(f"track: {len(res.results)} frame(s): " + ", ".join(f"{k} {v}" for k, v in counts.items() if v)
          + f"; latency median {summary['latency_ms']['median']:.2f} ms → {out}", file=sys.stderr)
    if res.interrupted:
        print(f"track: {res.error}; robot stopped, outputs written", file=sys.stderr)
        return 128 + (res.signum or int(signal.SIGINT))
    return 0


@contextlib.contextmanager
def _termination_stops_the_stream():
    """While streaming, SIGTERM and SIGHUP end the stream like Ctrl-C (the robot stopped first,
    then the outputs written; exit 143 / 129) instead of killing the process with the robot
    still moving. A signal the caller ignores (``nohup`` ignores SIGHUP) stays ignored."""
    from stereovs.vision.stream_run import TerminationSignal

    def handler(signum, frame):
        raise TerminationSignal(signum)

    old = {}
    for name in ("SIGTERM", "SIGHUP"):
        s = getattr(signal, name, None)
        if s is not None and signal.getsignal(s) is not signal.SIG_IGN:
            old[s] = signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _summary(args, target, engine, res, link, source, calib, written_at) -> dict:
    from stereovs.vision.stream_track import STATUSES, pose_columns

    R = res.results
    lat = np.array([r.latency_ms for r in R if r.status != "skipped"]) if R else np.zeros(0)
    counts = {s: sum(r.status == s for r in R) for s in STATUSES}
    first = next((r for r in R if r.association is not None and r.status in ("tracking", "recovered")), None)
    assoc = None
    if first is not None:
        a = first.association
        assoc = {"frame": first.index, "target_to_detected": a.target_to_obs, "sign": a.sign, "n_matched": a.n_matched,
                 "n_hypotheses": a.n_hypotheses, "n_within_motion_gate": a.n_gated, "score": a.score,
                 "runner_up_score": a.runner_up_score, "angle_residual_deg": a.angle_residual_deg,
                 "distance_residual_m": a.distance_residual_m,
                 "T_desired_current": dict(zip(("tx_m", "ty_m", "tz_m", "rx_deg", "ry_deg", "rz_deg"),
                                               pose_columns(a.T_des_cur)))}
    last = next((r for r in reversed(R) if r.T_des_cur is not None), None)
    out = {
        "command": "track", "source": source, "calibration": str(getattr(calib, "source", "")),
        "target": str(args.target), "law": engine.settings.law, "law_lines": engine.law_lines,
        "target_lines": target.n_lines, "frames": len(R), "status_counts": counts,
        "first_tracking_frame": next((r.index for r in R if r.status in ("tracking", "recovered")), None),
        "latency_ms": {"median": float(np.median(lat)) if lat.size else None,
                       "p99": float(np.percentile(lat, 99)) if lat.size else None,
                       "max": float(lat.max()) if lat.size else None,
                       "tracking_median": float(np.median([r.latency_ms for r in R if r.status == "tracking"]))
                       if counts["tracking"] else None},
        "association": assoc,
        "final": None if last is None else {"frame": last.index, "status": last.status,
                                             "T_desired_current": dict(zip(("tx_m", "ty_m", "tz_m", "rx_deg", "ry_deg", "rz_deg"),
                                                                           pose_columns(last.T_des_cur)))},
        "interrupted": res.interrupted, "error": res.error, "time_unit": "s",
        "settings": {k: getattr(engine.settings, k) for k in engine.settings.__dataclass_fields__},
    }
    if link is not None:
        outcomes = {}
        for _, o, _ in link.log:
            outcomes[o] = outcomes.get(o, 0) + 1
        cmd = getattr(link.robot, "command", None)
        out["robot"] = {"name": link.name, "stopped": True, "stop_reason": link.stopped_reason,
                        "stopped_before_outputs": res.robot_stopped_at is not None and res.robot_stopped_at <= written_at,
                        "final_command": None if cmd is None else {"mode": cmd[0], "values": cmd[1]},
                        "safety_outcomes": outcomes}
    return out


def register(subparsers) -> None:
    from stereovs.robot.stream_link import ROBOT_NAMES

    p = subparsers.add_parser("track", help="servo on a stereo stream: associate, track, run a law (optionally a robot)")
    add_source_arguments(p)
    p.add_argument("--target", required=True, help="taught target (stereovs teach --out)")
    p.add_argument("--law", default="pbvs-euclidean", help="control law (stereovs laws)")
    p.add_argument("--law-option", action="append", default=[], metavar="KEY=VALUE", help="a law option (repeatable)")
    p.add_argument("--gain", type=float, default=None, help="λ for rotation and translation (1/s; default: the law's)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--robot", default=None, metavar="NAME", help=f"send the screw to a robot: {', '.join(ROBOT_NAMES)} or module:factory")
    p.add_argument("--realtime", action="store_true", help="pace a recording by its timestamps")
    p.add_argument("--max-rotation-deg", type=float, default=40.0, help="association: largest rotation from the taught view")
    p.add_argument("--max-translation-m", type=float, default=0.3, help="association: largest translation from the taught view")
    p.add_argument("--search-radius", type=float, default=6.0, help="tracker search radius (px)")
    p.add_argument("--blur-px", type=float, default=1.0,
                   help="largest optical blur σ the sub-pixel tracker expects (px; as for teach)")
    p.add_argument("--min-length", type=float, default=40.0, help="minimum detected segment length (px)")
    p.add_argument("--detector", default="lsd", choices=("lsd", "fld", "edlines", "canny_ransac"))
    p.add_argument("--max-linear-speed", type=float, default=0.1, help="safety: speed limit (m/s)")
    p.add_argument("--max-angular-speed-deg", type=float, default=30.0, help="safety: angular speed limit (deg/s)")
    p.add_argument("--watchdog-s", type=float, default=0.5, help="safety: stop when the last measurement is older (s)")
    p.add_argument("--control-period", type=float, default=1 / 30, help="safety: control period for its predictions (s)")
    p.set_defaults(func=run)
