"""``stereovs record OUT``: write a synthetic stereo recording with ground truth.

``stereovs record OUT [--frames N] [--disturbed] [--texture] [--gain-end G] [--noise S]
[--blur S] [--motion-blur N] [--occlude LINE:FIRST-LAST] [--drop K] [--corrupt K] [--seed S]
[--renderer software|mujoco]
[--formats folder,video,bag,mcap] [--codec ffv1|mjpg] [--check]`` renders the approach of
:mod:`stereovs.vision.recording` and writes it to ``OUT`` (image folder, videos, ROS 2 bag,
MCAP, calibration files, ``truth.json``). ``--disturbed`` switches every disturbance on (the
other options then override it). ``--check`` reads every written format back through
:func:`stereovs.vision.sources.open_source` and prints the line accuracy of its images (the
tracker started from the true segments; :func:`stereovs.vision.recording.line_accuracy`),
which measures what a codec costs; ``--json`` prints it as JSON.
"""

from __future__ import annotations


from stereovs import jsonio
from stereovs.errors import ConfigError


def _occlusion(text: str | None):
    if text is None:
        return {}
    try:
        line, frames = text.split(":")
        first, last = (int(x) for x in frames.split("-"))
        return {"occluded_line": int(line), "occluded_frames": tuple(range(first, last + 1))}
    except ValueError:
        raise ConfigError(f"--occlude: expected LINE:FIRST-LAST (e.g. 1:10-13), got {text!r}") from None


def _config(args):
    from stereovs.vision.recording import RecordingConfig

    changes = {"n_frames": args.frames, "seed": args.seed, "renderer": args.renderer}
    for key, value in (("texture", args.texture or None), ("gain_end", args.gain_end), ("noise_sigma", args.noise),
                       ("blur_sigma", args.blur), ("motion_blur_substeps", args.motion_blur),
                       ("dropped_frame", args.drop), ("corrupt_frame", args.corrupt)):
        if value is not None:
            changes[key] = value
    changes.update(_occlusion(args.occlude))
    return RecordingConfig.disturbed(**changes) if args.disturbed else RecordingConfig(**changes)


def run(args) -> int:
    from stereovs.vision import recording as rec
    from stereovs.vision.sources import open_source

    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    truth = rec.write_recording(args.out, _config(args), formats, video_codec=args.codec)
    files = truth.files
    if not args.json:
        print(f"wrote {args.out}: {truth.config.n_frames} frames, formats {', '.join(formats)}; truth {files['truth']}")
    if not args.check:
        return 0
    from pathlib import Path

    root = Path(args.out)
    opened = {}
    if "folder" in files:
        opened["folder (PNG)"] = lambda: open_source(root)
    if "videos" in files:
        opened[f"videos ({args.codec})"] = lambda: open_source(left_video=root / files["videos"][0],
                                                               right_video=root / files["videos"][1])
    if "bag" in files:
        opened["ROS 2 bag (sqlite3)"] = lambda: open_source(root / files["bag"])
    if "mcap" in files:
        opened["MCAP"] = lambda: open_source(root / files["mcap"])
    report = {}
    for name, make in opened.items():
        with make() as src:
            report[name] = rec.line_accuracy(src, truth)
    if args.json:
        print(jsonio.dumps(report, indent=1))
    else:
        print(f"{'source':22s} {'frames':>6s} {'lines':>5s} {'lost':>4s} {'offset px med/RMS/max':>26s} {'angle deg med/RMS/max':>26s}")
        for name, a in report.items():
            print(f"{name:22s} {a['frames']:6d} {a['lines']:5d} {a['lost']:4d} "
                  f"{a['offset_px_median']:8.4f} {a['offset_px_rms']:8.4f} {a['offset_px_max']:8.4f} "
                  f"{a['angle_deg_median']:8.4f} {a['angle_deg_rms']:8.4f} {a['angle_deg_max']:8.4f}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("record", help="write a synthetic stereo recording with ground truth (folder, videos, bag, MCAP)")
    p.add_argument("out", metavar="OUT", help="output folder")
    p.add_argument("--frames", type=int, default=30, help="number of frames (default 30)")
    p.add_argument("--disturbed", action="store_true", help="every disturbance on (texture, lighting, noise, blur, occlusion, drop, corrupt)")
    p.add_argument("--texture", action="store_true", help="textured background plane")
    p.add_argument("--gain-end", type=float, help="lighting: gain ramps from 1 to G")
    p.add_argument("--noise", type=float, help="sensor noise sigma (grey levels)")
    p.add_argument("--blur", type=float, help="optics blur sigma (px)")
    p.add_argument("--motion-blur", type=int, help="renders averaged per frame along the motion (1: none)")
    p.add_argument("--occlude", help="LINE:FIRST-LAST, e.g. 1:10-13: a bar over that edge on those frames")
    p.add_argument("--drop", type=int, help="frame whose left image is missing")
    p.add_argument("--corrupt", type=int, help="frame whose right image is corrupt")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--renderer", default="software", choices=("software", "mujoco"),
                   help="software: exact area coverage (default); mujoco: the MuJoCo scene (MUJOCO_GL=egl)")
    p.add_argument("--formats", default="folder,video,bag,mcap", help="comma-separated subset of folder,video,bag,mcap")
    p.add_argument("--codec", default="ffv1", choices=("ffv1", "mjpg"), help="video codec (ffv1: lossless .mkv; mjpg: .avi)")
    p.add_argument("--check", action="store_true", help="read every format back and print its line accuracy")
    p.add_argument("--json", action="store_true", help="with --check: print the accuracy as JSON")
    p.set_defaults(func=run)
