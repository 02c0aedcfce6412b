"""``stereovs calib convert|show``: stereo calibration files between OpenCV, ROS 1 and ROS 2.

``stereovs calib convert IN [--right IN2] --out OUT --format opencv|ros1|ros2
[--out-right OUT2] [--translation-scale S]`` reads an OpenCV stereo file, or a pair of ROS 1
``camera_calibration`` / ROS 2 CameraInfo files (``IN`` left, ``--right`` right), and writes
it in ``--format``: one OpenCV file ``OUT``, or two ROS files — ``OUT`` (left) and
``--out-right`` (default: ``OUT`` with ``left`` replaced by ``right`` in the file name, or
``OUT_right``; an ``OUT`` that is a directory or has no suffix gets ``left.yaml`` and
``right.yaml`` inside). ``--translation-scale`` multiplies the translation when reading
(``0.001`` for a calibration in millimetres; a baseline over 5 m is refused).

``stereovs calib show IN [--right IN2] [--translation-scale S]`` prints the image size,
baseline, intrinsics and distortion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stereovs.errors import ConfigError


def _outputs(out: str, out_right: str | None, fmt: str) -> tuple[Path, Path | None]:
    p = Path(out)
    if fmt == "opencv":
        if out_right is not None:
            raise ConfigError("--out-right: only for the ROS formats (an OpenCV calibration is one file)")
        return p, None
    if out_right is not None:
        return p, Path(out_right)
    if p.is_dir() or p.suffix == "":
        p.mkdir(parents=True, exist_ok=True)
        return p / "left.yaml", p / "right.yaml"
    if "left" in p.name:
        return p, p.with_name(p.name.replace("left", "right"))
    return p, p.with_name(f"{p.stem}_right{p.suffix}")


def _load(args):
    from stereovs.vision.calibration import load_calibration

    return load_calibration(args.input, args.right, args.translation_scale)


def run_convert(args) -> int:
    from stereovs.vision.calibration import write_opencv_stereo, write_ros_pair

    calib = _load(args)
    left, right = _outputs(args.out, args.out_right, args.format)
    if not left.parent.is_dir():
        raise ConfigError(f"{left}: output folder {left.parent} does not exist")
    if args.format == "opencv":
        write_opencv_stereo(left, calib)
        print(f"wrote {left} (OpenCV stereo, baseline {calib.rig.baseline:.6g} m)")
    else:
        write_ros_pair(left, right, calib, version=1 if args.format == "ros1" else 2)
        print(f"wrote {left} and {right} ({args.format}, baseline {calib.rig.baseline:.6g} m)")
    return 0


def run_show(args) -> int:
    calib = _load(args)
    w, h = calib.image_size
    T = calib.rig.right.t
    print(f"source: {calib.source}")
    print(f"image size: {w}×{h} px; baseline {calib.rig.baseline:.6g} m; right camera T = {np.array2string(T, precision=6)} m")
    for name, cam, lens in (("left", calib.rig.left, calib.left_lens), ("right", calib.rig.right, calib.right_lens)):
        K = cam.K
        print(f"{name}: fx {K[0, 0]:.6g} fy {K[1, 1]:.6g} cx {K[0, 2]:.6g} cy {K[1, 2]:.6g}; "
              f"{lens.model} {np.array2string(lens.dist, precision=6)}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("calib", help="convert or show stereo calibration files (OpenCV, ROS 1, ROS 2)")
    cmds = p.add_subparsers(dest="calib_command", metavar="ACTION", required=True)

    def common(q):
        q.add_argument("input", metavar="IN", help="OpenCV stereo YAML/XML, or the left ROS camera_info file")
        q.add_argument("--right", help="the right camera's ROS camera_info file")
        q.add_argument("--translation-scale", type=float, default=1.0,
                       help="multiply the translation by S when reading (0.001: millimetres to metres)")

    c = cmds.add_parser("convert", help="write a calibration in another format")
    common(c)
    c.add_argument("--out", required=True, help="output file (ROS: the left one, or a folder)")
    c.add_argument("--out-right", help="output file of the right camera (ROS formats)")
    c.add_argument("--format", required=True, choices=("opencv", "ros1", "ros2"))
    c.set_defaults(func=run_convert)
    s = cmds.add_parser("show", help="print a calibration's size, baseline, intrinsics and distortion")
    common(s)
    s.set_defaults(func=run_show)
