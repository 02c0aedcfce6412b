"""``stereovs teach SOURCE --calib CALIB --out target.json [--frames K]``.

Detects and reconstructs the lines of the desired view in a stereo source (the rig held at
the desired pose), tracks them over ``K`` good frames (default: all, at most 10), averages
them, keeps the well-conditioned ones and writes the taught target
(:mod:`stereovs.vision.target`). The rig frame is the calibration's: the left camera's for a
loaded calibration. The source arguments (a folder with ``left/`` and ``right/``, a ROS 2
bag or ``.mcap`` with ``--left-topic/--right-topic``, ``--left-video/--right-video``, or
``--cameras 0,1``) are shared with ``stereovs track``. Bad inputs exit 2 with the file and
the reason.
"""

from __future__ import annotations

import sys

from stereovs.errors import ConfigError


def add_source_arguments(p) -> None:
    """The source and calibration arguments of ``teach`` and ``track``."""
    p.add_argument("source", nargs="?", default=None,
                   help="folder with left/ and right/ images, a ROS 2 bag folder or an .mcap/.db3 file")
    p.add_argument("--left-video", default=None, help="left video file (with --right-video)")
    p.add_argument("--right-video", default=None, help="right video file")
    p.add_argument("--left-topic", default=None, help="bag: left sensor_msgs/Image topic")
    p.add_argument("--right-topic", default=None, help="bag: right sensor_msgs/Image topic")
    p.add_argument("--cameras", default=None, help="live cameras: two OpenCV indices or URLs, e.g. 0,1")
    p.add_argument("--fps", type=float, default=None, help="frame rate of a folder (default 30) or a video")
    p.add_argument("--max-frames", type=int, default=None, help="read at most this many frames")
    p.add_argument("--calib", default=None,
                   help="OpenCV stereo YAML/XML or the left ROS camera_info (default: the bag's CameraInfo)")
    p.add_argument("--calib-right", default=None, help="right ROS camera_info (with a ROS --calib)")
    p.add_argument("--translation-scale", type=float, default=1.0,
                   help="factor to metres for the calibration's translation (e.g. 0.001 for mm)")


def open_source_from_args(args):
    from stereovs.vision.sources import open_source

    return open_source(args.source, left_video=args.left_video, right_video=args.right_video,
                       left_topic=args.left_topic, right_topic=args.right_topic, cameras=args.cameras,
                       fps=args.fps, max_frames=args.max_frames)


def calibration_from_args(args, source):
    """The calibration named by ``--calib`` (and ``--calib-right``), or the source's own (a bag's CameraInfo)."""
    from stereovs.vision.calibration import load_calibration

    if args.calib is not None:
        return load_calibration(args.calib, args.calib_right, args.translation_scale)
    calib = source.calibration()
    if calib is None:
        raise ConfigError(f"{getattr(source, 'name', 'source')}: no calibration: give --calib (the source has no CameraInfo)")
    return calib


def source_name(args) -> str:
    if args.cameras is not None:
        return f"cameras {args.cameras}"
    if args.left_video is not None:
        return f"{args.left_video} + {args.right_video}"
    return str(args.source)


def run(args) -> int:
    from stereovs.vision.target import write_target
    from stereovs.vision.teach import DEFAULT_MAX_FRAMES, teach

    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames: must be a positive integer, got {args.frames}")
    with open_source_from_args(args) as src:
        calib = calibration_from_args(args, src)
        tgt = teach(src, calib, max_frames=args.frames or DEFAULT_MAX_FRAMES, min_conditioning=args.min_conditioning,
                    min_length=args.min_length, max_lines=args.max_lines, source=source_name(args),
                    detector=args.detector, blur_sigma_px=args.blur_px)
    write_target(args.out, tgt)
    print(f"taught {tgt.n_lines} line(s) over {tgt.n_frames} frame(s) → {args.out}", file=sys.stderr)
    for i in range(tgt.n_lines):
        p, q = tgt.endpoints[i]
        print(f"  #{i}: ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) → ({q[0]:+.4f}, {q[1]:+.4f}, {q[2]:+.4f}) m  "
              f"conditioning {tgt.conditioning[i]:.3f}  spread {tgt.direction_std_deg[i]:.3f}° / "
              f"{tgt.moment_std_m[i] * 1e3:.2f} mm  seen {int(tgt.frames_seen[i])}/{tgt.n_frames}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("teach", help="teach the desired view: the 3D lines of a stereo source, averaged")
    add_source_arguments(p)
    p.add_argument("--out", required=True, help="taught target file to write (JSON)")
    p.add_argument("--frames", type=int, default=None, help="good frames averaged (default: all, at most 10)")
    p.add_argument("--min-conditioning", type=float, default=0.03,
                   help="drop lines whose mean conditioning (sine between interpretation planes) is below")
    p.add_argument("--min-length", type=float, default=40.0, help="minimum segment length (px)")
    p.add_argument("--max-lines", type=int, default=8, help="keep the longest stereo lines (default 8)")
    p.add_argument("--detector", default="lsd", choices=("lsd", "fld", "edlines", "canny_ransac"))
    p.add_argument("--blur-px", type=float, default=1.0,
                   help="largest optical blur σ the sub-pixel tracker expects (px; the same for track)")
    p.set_defaults(func=run)
