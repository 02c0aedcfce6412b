"""The catalogue of bad (and a few good) inputs that stereovs must survive, by class.

Used by ``tests/reliability/test_inputs.py`` (every case asserted) and by
``benchmarks/reliability_table.py`` (the table of ``docs/reliability.md``). A command case is
argv for ``stereovs`` run in-process; ``{tmp}`` in an argument is a fresh folder holding the
case's ``files``. Its outcome is one of

- ``clear error``: exit 2 with one ``stereovs: error: …`` (or argparse ``error: …``) line
  naming every string of ``names`` (the file, the key; the value where the reader has it);
- ``ok``: exit 0, and every JSON file written is strict JSON;
- ``silent``: exit 0 although the case is bad input (a failure);
- ``unclear error``: exit 2 without the names, or another exit code (a failure);
- ``traceback``: an exception escaped (a failure).

A library case calls a function with bad input and expects a ``StereovsError`` (or, for an
``ok`` case, a check that returns True).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from stereovs import jsonio
from stereovs.errors import StereovsError

BASE = "fig3_4_euclidean"
SRC = f"<builtin {BASE}>"


@dataclass(frozen=True)
class Case:
    cls: str
    argv: tuple[str, ...]
    expect: str = "error"  # "error" or "ok"
    names: tuple[str, ...] = ()
    files: dict = field(default_factory=dict)  # name → bytes, or None for a folder

    @property
    def label(self) -> str:
        return " ".join(self.argv)


@dataclass(frozen=True)
class LibCase:
    cls: str
    label: str
    call: Callable[[], object]
    expect: str = "error"  # "error": raises StereovsError; "ok": returns True


def _sim(*sets: str, name: str = BASE, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    argv = ["simulate", name, "--no-figures", "--out", "{tmp}/out", "--set", "iterations=3"]
    for s in sets:
        argv += ["--set", s]
    return tuple(argv) + extra


#: scalar scenario keys (all ≥ 0 or > 0) and values that none of them accepts
SCALAR_KEYS = (
    "iterations", "dt", "gain", "gain_translation", "gain_rotation", "gain_joint", "seed", "noise.pixel",
    "noise.points_per_line", "rig.focal_px", "rig.baseline_m", "stop.task_tolerance", "stop.goal_rotation_deg",
    "stop.goal_translation_m", "stop.settle_window", "stop.settle_improvement", "stop.settled_ratio",
    "stop.divergence_factor", "stop.image_margin_px", "stop.min_conditioning", "stop.min_depth_m",
    "stop.noise_floor_ratio", "saturation.max_linear_m", "saturation.max_angular_deg",
)
BAD_SCALARS = ("true", "false", '"x"', "nan", "inf", "-inf", "[1, 2]", "{a = 1}", "-1")
VECTOR_KEYS = {
    "initial.translation": 3, "initial.rotation": 3, "desired.translation": 3, "desired.rotation": 3,
    "rig.principal_point_px": 2, "rig.image_size": 2, "calibration_error.rotation_deg": 3,
    "calibration_error.translation_mm": 3, "calibration_error.focal_px": 2,
}
#: upper bounds: values that would cost memory or time before failing
TOO_LARGE = {
    "iterations": "1e9", "noise.points_per_line": "1e9", "stop.settle_window": "1e9", "dt": "1e300", "gain": "1e200",
    "gain_rotation": "1e200", "rig.focal_px": "1e300", "rig.image_size": "[1e9, 1e9]", "noise.pixel": "1e300",
    "initial.translation": "[0, 0, 1e300]",
}


def _deep(n: int) -> str:
    return "[" * n + "]" * n


def command_cases() -> list[Case]:
    c: list[Case] = []
    # --- values (--set on a built-in scenario) ---------------------------------------------
    for key in SCALAR_KEYS:
        for val in BAD_SCALARS:
            c.append(Case("values: scalar type / finiteness / range", _sim(f"{key}={val}"), names=(SRC, key)))
    for key, n in VECTOR_KEYS.items():
        for val in ("[true, -15, 20]" if n == 3 else "[true, 1]", "[1]", '"x"', "[[1], 2, 3]" if n == 3 else "[[1], 2]",
                    "[nan, 0, 0]" if n == 3 else "[nan, 0]", "5", "[1, 2, 3, 4]"):
            c.append(Case("values: vectors (bools, nesting, length)", _sim(f"{key}={val}"), names=(SRC, key)))
    for key, val in TOO_LARGE.items():
        c.append(Case("values: upper bounds", _sim(f"{key}={val}"), names=(SRC, key)))
    for sets, key in (
        (("law=\"nope\"",), "law"), (("law=3",), "law"), (("oriented_lines=1",), "oriented_lines"),
        (("desired_features=\"guess\"",), "desired_features"), (("colour=3",), "colour"),
        (("noise.colour=3",), "noise.colour"), (("meta.title=3",), "meta.title"), (("noise=3",), "noise"),
        (("object.lines=[[1, 2, 3]]",), "object.lines"), (("object.lines=[]",), "object.lines"),
        (("object.lines=[[[0, 0, true], [0, 1, 1]]]",), "object.lines"),
        (("calibration_error.principal_point_px=[[1, 2]]",), "calibration_error.principal_point_px"),
        (("initial.rotation=[200, 0, 0]",), "initial.rotation"), (("initial.translation=[0, 0, -1]",), "initial"),
        (("law_options.refine=1",), "law_options"), (("law_options.foo=1",), "law_options"),
        (("robot.model=\"ur5\"",), "robot.model"), (("name=\"../../x\"",), "name"), (("name=3",), "name"),
        (("description=[1]",), "description"), (("measurement.mode=\"telepathy\"",), "measurement.mode"),
    ):
        c.append(Case("values: keys, choices, tables", _sim(*sets), names=(SRC, key)))
    for sets, scen, key in (
        (("law_options.rcond=nan",), "fig4_3_ibvs_chaumette", "rcond"),
        (("law_options.rcond=-1",), "fig4_3_ibvs_chaumette", "rcond"),
        (("law_options.rcond=1e300",), "fig4_3_ibvs_chaumette", "rcond"),
        (("law_options.rank_tolerance=-1",), "fig4_7_svs_sequential", "rank_tolerance"),
        (("law_options.switch_patience=true",), "fig4_7_svs_sequential", "switch_patience"),
        (("law_options.switch_patience=-3",), "fig4_7_svs_sequential", "switch_patience"),
        (("law_options.parallel_tolerance=inf",), "two_lines_plucker", "parallel_tolerance"),
        (("law_options.pose_law=\"x\"",), "two_lines_plucker", "pose_law"),
        (("law_options.min_distance=nan",), "fig3_16_one_line_3r1t", "min_distance"),
    ):
        c.append(Case("values: law options", _sim(*sets, name=scen), names=(f"<builtin {scen}>", "law_options", key)))
    c.append(Case("values: upper bounds", _sim("seed=1" + "0" * 5000), names=(SRC, "seed")))
    for scen, sets, key in (
        ("robot_viper650_euclidean", "robot.speed_fraction=true", "robot.speed_fraction"),
        ("robot_viper650_euclidean", "robot.speed_fraction=2", "robot.speed_fraction"),
        ("robot_viper650_euclidean", "robot.q_initial_deg=[true, 0, 0, 0, 0, 0]", "robot.q_initial_deg"),
        ("robot_viper650_euclidean", "robot.min_lines=1e9", "robot.min_lines"),
        ("robot_viper650_euclidean", "robot.watchdog_s=nan", "robot.watchdog_s"),
        ("robot_viper650_euclidean", "robot.colour=1", "robot.colour"),
        ("images_euclidean", "measurement.blur_px=1e300", "measurement.blur_px"),
        ("images_euclidean", "measurement.supersample=1e9", "measurement.supersample"),
        ("images_euclidean", "measurement.max_frames_per_iteration=true", "measurement.max_frames_per_iteration"),
        ("images_euclidean", "measurement.foreground_grey=nan", "measurement.foreground_grey"),
        ("images_euclidean", "measurement.colour=1", "measurement.colour"),
        ("images_euclidean", "measurement.search_radius_px=[1]", "measurement.search_radius_px"),
    ):
        c.append(Case("values: robot and image-measurement tables", _sim(sets, name=scen), names=(f"<builtin {scen}>", key)))
    for sets in (("noiz.pixel",), ("a..b=1",), (".=1",)):
        c.append(Case("values: --set syntax", _sim(*sets), names=(SRC, "--set")))
    # --- scenario files -------------------------------------------------------------------
    good = (Path(__file__).resolve().parents[2] / "src/stereovs/scenarios" / f"{BASE}.toml").read_bytes()
    for what, data in (
        ("not UTF-8", good.replace(b"Euclidean", "Euclidéan".encode("latin-1"))),
        ("arrays nested 5000 deep", b"x = " + _deep(5000).encode() + b"\n" + good),
        ("arrays nested 40 deep", good + b"\n[extra]\nx = " + _deep(40).encode() + b"\n"),
        ("inline tables nested 2000 deep", b"x = " + b"{a = " * 2000 + b"1" + b"}" * 2000 + b"\n"),
        ("not TOML", b"law = = 3\n"),
        ("an integer of 5000 digits", good + b"\n[extra]\nx = 1" + b"0" * 5000 + b"\n"),
        ("empty", b""),
        ("binary", bytes(range(256)) * 4),
        ("object.lines nested 1000 deep", good.replace(b"lines = [", b"lines = " + b"[" * 1000 + b"]" * 997 + b", [", 1)),
    ):
        c.append(Case(f"files: scenario {what}", ("simulate", "{tmp}/s.toml", "--no-figures", "--out", "{tmp}/out"),
                      names=("s.toml",), files={"s.toml": data}))
    c.append(Case("files: scenario is a folder", ("simulate", "{tmp}/d.toml", "--out", "{tmp}/out"), names=("d.toml",),
                  files={"d.toml": None}))
    c.append(Case("files: scenario missing", ("simulate", "{tmp}/none.toml", "--out", "{tmp}/out"), names=("none.toml",)))
    c.append(Case("files: unknown scenario name", ("simulate", "no_such_scenario"), names=("no_such_scenario",)))
    # --- output folders --------------------------------------------------------------------
    long = "a" * 300
    outs = (("a file", "{tmp}/f", "f"), ("below a file", "{tmp}/f/x", "f"), ("too long a name", "{tmp}/" + long, "--out"),
            ("in /proc", "/proc/stereovs/x", "/proc/stereovs/x"), ("empty", "", "--out"))
    cmds = {
        "simulate": ("simulate", BASE, "--no-figures", "--set", "iterations=3", "--out"),
        "campaign": ("campaign", "--law", "pbvs-euclidean", "--runs", "2", "--workers", "1", "--quiet", "--no-plots", "--out"),
        "reproduce": ("reproduce", "--only", BASE, "--no-figures", "--out"),
    }
    for cmd, argv in cmds.items():
        for what, out, name in outs:
            c.append(Case(f"file system: --out {what}", argv + (out,), names=(name,), files={"f": b"x"}))
    for cmd, argv, inner in (("simulate", cmds["simulate"], "summary.json"), ("campaign", cmds["campaign"], "summary.json"),
                             ("simulate", cmds["simulate"], "trajectory.csv"), ("campaign", cmds["campaign"], "runs.csv"),
                             ("reproduce", cmds["reproduce"], "results.json")):
        c.append(Case(f"file system: {inner} is a folder", argv + ("{tmp}/o",), names=(inner,), files={f"o/{inner}": None}))
    for what, out, name in (("below a file", "{tmp}/f/b.json", "f"), ("a folder", "{tmp}/d", "d"), ("too long", "{tmp}/" + long, "--out")):
        c.append(Case(f"file system: bench --out {what}", ("bench", "--out", out), names=(name,), files={"f": b"x", "d": None}))
    # --- campaigns -------------------------------------------------------------------------
    camp = ("campaign", "--law", "pbvs-euclidean", "--runs", "2", "--workers", "1", "--quiet", "--no-plots", "--out", "{tmp}/c")
    for flags, name in (
        (("--runs", "1e12"), "--runs"), (("--runs", "0"), "--runs"), (("--runs", "100000000"), "--runs"),
        (("--workers", "0"), "--workers"), (("--workers", "100000"), "--workers"), (("--chunk-runs", "0"), "--chunk-runs"),
        (("--chunk-runs", "10000000"), "--chunk-runs"), (("--engine", "cloud"), "--engine"),
        (("--scheduler", "tcp://127.0.0.1:1"), "--scheduler"), (("--axis", "1,x,3"), "--axis"), (("--axis", "diagonal"), "start.axis"),
        (("--rotation-deg", "0", "200"), "start.rotation_deg"), (("--rotation-deg", "30", "10"), "start.rotation_deg"),
        (("--translation-m", "-1", "0"), "start.translation_m"), (("--noise-px", "-1"), "noise.pixel"),
        (("--noise-px", "nan"), "noise.pixel"), (("--seed", "-1"), "seed"), (("--law", "nope"), "laws"),
        (("--scenario", "no_such"), "scenario"),
    ):
        c.append(Case("campaign: flags", camp + flags, names=(name,)))
    for sets, name in (
        ("bins=1e9", "bins"), ("bins=true", "bins"), ("runs=2.5", "runs"), ("runs=true", "runs"), ("chunk_runs=1e9", "chunk_runs"),
        ("start.axis=[0, 0, 0]", "start.axis"), ("start.max_attempts=1e9", "start.max_attempts"),
        ("start.min_conditioning=nan", "start.min_conditioning"), ("start.min_conditioning=1", "start.min_conditioning"),
        ("start.translation_weights=[0, 0, 0]", "start.translation_weights"), ("start.angle_distribution=\"gauss\"", "start.angle_distribution"),
        ("name=\"a/b\"", "name"), ("adapt_lines=1", "adapt_lines"), ("overrides.iterations=0", "iterations"),
        ("overrides.dt=1e300", "dt"), ("per_law.x.lines=[0]", "per_law.x"), ("colour=1", "colour"), ("start=3", "start"),
        ("overrides.noise.points_per_line=1e9", "noise.points_per_line"),
    ):
        c.append(Case("campaign: keys", camp + ("--set", sets), names=("<command line>", name)))
    for what, data in (("not UTF-8", b"title = \"\xe9\"\n"), ("nested 3000 deep", b"x = " + _deep(3000).encode()),
                       ("not TOML", b"runs = = 1")):
        c.append(Case(f"files: campaign {what}", ("campaign", "{tmp}/c.toml", "--out", "{tmp}/c", "--quiet"),
                      names=("c.toml",), files={"c.toml": data}))
    # --- good input stays accepted (strict JSON out) ------------------------------------------
    for sets in ((), ("noise.pixel=0.5",), ("initial.rotation=[0, 0, 30]",), ("gain=1000", "dt=1000"), ("iterations=1e2",)):
        c.append(Case("good input (accepted, strict JSON)", _sim(*sets), expect="ok"))
    c.append(Case("good input (accepted, strict JSON)", _sim("law_options.parallel_tolerance=0.99", name="two_lines_plucker"),
                  expect="ok"))  # a singular run: no Infinity in summary.json
    c.append(Case("good input (accepted, strict JSON)", camp, expect="ok"))
    return c


def run_command(case: Case, tmp: Path) -> tuple[str, str]:
    """Run one command case in this process; ``(outcome, stderr)``."""
    from stereovs.cli.main import main

    for name, data in case.files.items():
        p = tmp / name
        if data is None:
            p.mkdir(parents=True, exist_ok=True)
        else:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
    argv = [a.replace("{tmp}", str(tmp)) for a in case.argv]
    err, out = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                rc = main(argv)
            except SystemExit as exc:  # argparse: usage error
                rc = exc.code if isinstance(exc.code, int) else 2
    except BaseException as exc:  # noqa: BLE001 - that is what is counted
        return "traceback", f"{type(exc).__name__}: {exc}"
    text = err.getvalue()
    if rc == 2:
        names = [n.replace("{tmp}", str(tmp)) for n in case.names]
        clear = "error:" in text and "Traceback" not in text and all(n in text for n in names)
        return ("clear error" if clear else "unclear error"), text
    if rc == 0:
        for f in tmp.rglob("*.json"):
            try:
                jsonio.loads(f.read_text(encoding="utf-8"))
            except ValueError as exc:
                return "bad output", f"{f}: {exc}"
        return ("ok" if case.expect == "ok" else "silent"), text
    return "unclear error", f"exit {rc}: {text}"


# --- library calls ----------------------------------------------------------------------------
def _parallel_ref():
    from stereovs.geometry import plucker, pose

    v_ref, w_ref = plucker.from_point_direction([[0, 0, 1], [0.1, 0, 1], [0, 0.1, 1]], [[0, 1, 0]] * 3)
    v_cur, w_cur = plucker.from_point_direction([[0, 0, 1], [0.1, 0, 1], [0, 0.1, 1]], [[0, 1, 0], [1, 0, 0], [0, 0, 1]])
    return pose.from_lines(v_ref, w_ref, v_cur, w_cur)


def near_parallel_error(spread: float = 1.6e-6, seed: int = 0) -> float:
    """Translation error (m) of ``pose.from_lines`` on noise-free lines whose directions span
    ``spread`` radians (two lines, random pose)."""
    from stereovs.geometry import plucker, pose, so3

    rng = np.random.default_rng(seed)
    d = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    e = np.cross(d, [1.0, 0.0, 0.0])
    e /= np.linalg.norm(e)
    v_ref, w_ref = plucker.from_point_direction(rng.normal(size=(2, 3)) * 0.2, np.stack([d, np.cos(spread) * d + np.sin(spread) * e]))
    R, t = so3.exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * 0.3
    v_cur, w_cur = plucker.inverse_transform(R, t, v_ref, w_ref)
    return float(np.linalg.norm(pose.from_lines(v_ref, w_ref, v_cur, w_cur)[1] - t))


def _tls_recovers_a_line(rng) -> bool:
    """A good input of the class: 100 points of a known line with ±0.5 px thesis noise give that
    line back (every point of the segment within 0.1 px of the fitted line)."""
    from stereovs.geometry import image_lines

    p, q = np.array([40.0, 30.0]), np.array([260.0, 180.0])
    fitted = image_lines.noisy_fits(p, q, 0.5, rng)
    pts = image_lines.sample_segment(p, q, 20)
    return bool(np.max(np.abs(pts @ fitted.line[:2] + fitted.line[2])) < 0.1)


def library_cases() -> list[LibCase]:
    from stereovs import StereoRig
    from stereovs.geometry import image_lines, plucker, pose, se3, so3

    rig = StereoRig.thesis()
    v2, w2 = plucker.from_points([[-0.06, 0.06, 1.0], [0.0, -0.07, 1.03]], [[0.0, -0.07, 1.03], [0.06, 0.05, 0.98]])
    l_l, l_r = rig.project_lines(v2, w2)
    L: list[LibCase] = []
    add = lambda cls, label, fn, expect="error": L.append(LibCase(cls, label, fn, expect))  # noqa: E731
    add("pose", "from_lines, parallel reference lines", _parallel_ref)
    add("pose", "from_lines, parallel current lines", lambda: pose.from_lines(v2, w2, np.stack([v2[0], v2[0]]), w2))
    add("pose", "from_lines, one line", lambda: pose.from_lines(v2[0], w2[0], v2[0], w2[0]))
    add("pose", "from_lines, shapes (2, 2)", lambda: pose.from_lines(np.zeros((2, 2)), w2, v2, w2))
    add("pose", "from_lines, shapes do not match", lambda: pose.from_lines(v2, w2, np.tile(v2, (2, 1)), np.tile(w2, (2, 1))))
    add("pose", "from_lines, NaN", lambda: pose.from_lines(v2 * np.nan, w2, v2, w2))
    add("pose", "from_lines, negative weights", lambda: pose.from_lines(v2, w2, v2, w2, weights=[1, -1]))
    add("pose", "from_lines, strings", lambda: pose.from_lines("ab", w2, v2, w2))
    for sp in (1.6e-6, 1e-5, 1e-4):
        add("pose", f"from_lines, nearly parallel (spread {sp:g}): error < 1e-6 m",
            lambda sp=sp: max(near_parallel_error(sp, s) for s in range(5)) < 1e-6, "ok")
    add("plucker", "transform, R not a rotation", lambda: plucker.transform(2 * np.eye(3), [0, 0, 1], v2, w2))
    add("plucker", "transform, R a reflection", lambda: plucker.transform(np.diag([1.0, 1.0, -1.0]), [0, 0, 1], v2, w2))
    add("plucker", "transform, R shape (2, 2)", lambda: plucker.transform(np.eye(2), [0, 0, 1], v2, w2))
    add("plucker", "transform, t shape (2,)", lambda: plucker.transform(np.eye(3), [0, 1], v2, w2))
    add("plucker", "transform, NaN t", lambda: plucker.transform(np.eye(3), [0, math.nan, 1], v2, w2))
    add("plucker", "transform, shapes do not broadcast", lambda: plucker.transform(np.eye(3), np.zeros((4, 3)), v2, w2))
    add("plucker", "inverse_transform, R not a rotation", lambda: plucker.inverse_transform(np.ones((3, 3)), [0, 0, 1], v2, w2))
    add("plucker", "from_points, same point twice", lambda: plucker.from_points([[0, 0, 1]], [[0, 0, 1]]))
    add("plucker", "from_points, shape (2,)", lambda: plucker.from_points([0, 0], [1, 1]))
    add("camera", "project_lines, v = 0", lambda: rig.project_lines([[0, 0, 0]], [[0, 1, 0]]))
    add("camera", "project_lines, v·w ≠ 0", lambda: rig.project_lines([[0, 0, 1]], [[0, 0, 1]]))
    add("camera", "project_lines, shape (2,)", lambda: rig.project_lines([0, 1], [1, 0]))
    add("camera", "project_lines, through the centre", lambda: rig.left.project_lines(*plucker.from_points([rig.left.center], [[0.1, 0, 1]])))
    add("camera", "project_lines, bad mode", lambda: rig.project_lines(v2, w2, on_degenerate="ignore"))
    add("stereo", "reconstruct_lines, min_conditioning = -1", lambda: rig.reconstruct_lines(l_l, l_r, min_conditioning=-1))
    add("stereo", "reconstruct_lines, min_conditioning = NaN", lambda: rig.reconstruct_lines(l_l, l_r, min_conditioning=math.nan))
    add("stereo", "reconstruct_lines, min_conditioning = 2", lambda: rig.reconstruct_lines(l_l, l_r, min_conditioning=2.0))
    add("stereo", "reconstruct_lines, min_conditioning = True", lambda: rig.reconstruct_lines(l_l, l_r, min_conditioning=True))
    add("stereo", "reconstruct_lines, shapes (2, 2)", lambda: rig.reconstruct_lines(np.zeros((2, 2)), l_r))
    add("stereo", "reconstruct_lines, shapes do not broadcast", lambda: rig.reconstruct_lines(np.tile(l_l, (3, 1)), l_r))
    add("stereo", "reconstruct_lines, horizontal line", lambda: rig.reconstruct_lines(*rig.project_lines(*plucker.from_points([[-0.1, 0, 1]], [[0.1, 0, 1]]))))
    add("stereo", "reconstruct_lines, NaN image line", lambda: rig.reconstruct_lines(l_l * np.nan, l_r))
    add("stereo", "reconstruct_lines, bad mode", lambda: rig.reconstruct_lines(l_l, l_r, on_singular="skip"))
    rng = np.random.default_rng(0)
    add("image lines", "line_through, the same point twice", lambda: image_lines.line_through([1, 2], [1, 2]))
    add("image lines", "line_through, NaN", lambda: image_lines.line_through([math.nan, 2], [1, 2]))
    add("image lines", "line_through, shape (3,)", lambda: image_lines.line_through([1, 2, 3], [1, 2, 3]))
    add("image lines", "sample_segment, n = 1", lambda: image_lines.sample_segment([0, 0], [1, 1], 1))
    add("image lines", "sample_segment, n = 2.5", lambda: image_lines.sample_segment([0, 0], [1, 1], 2.5))
    add("image lines", "sample_segment, n = True", lambda: image_lines.sample_segment([0, 0], [1, 1], True))
    add("image lines", "sample_segment, shapes do not broadcast", lambda: image_lines.sample_segment(np.zeros((3, 2)), np.zeros((2, 2))))
    add("image lines", "uniform_noise, half-width −1", lambda: image_lines.uniform_noise([[0, 0]], -1, rng))
    add("image lines", "uniform_noise, half-width inf", lambda: image_lines.uniform_noise([[0, 0]], math.inf, rng))
    add("image lines", "uniform_noise, half-width a string", lambda: image_lines.uniform_noise([[0, 0]], "1", rng))
    add("image lines", "uniform_noise, rng None", lambda: image_lines.uniform_noise([[0, 0]], 1.0, None))
    add("image lines", "fit_line_tls, one point", lambda: image_lines.fit_line_tls([[0, 0]]))
    add("image lines", "fit_line_tls, coincident points", lambda: image_lines.fit_line_tls([[1, 1], [1, 1], [1, 1]]))
    add("image lines", "fit_line_tls, negative weight", lambda: image_lines.fit_line_tls([[0, 0], [1, 1]], [1, -1]))
    add("image lines", "fit_line_tls, all weights zero", lambda: image_lines.fit_line_tls([[0, 0], [1, 1]], [0, 0]))
    add("image lines", "fit_line_tls, weights of another shape", lambda: image_lines.fit_line_tls([[0, 0], [1, 1], [2, 2]], [1, 1]))
    add("image lines", "fit_line_tls, NaN point", lambda: image_lines.fit_line_tls([[0, 0], [math.nan, 1]]))
    add("image lines", "noisy_fits, one point per line", lambda: image_lines.noisy_fits([0, 0], [1, 1], 0.5, rng, 1))
    add("image lines", "noisy_fits, rng a string", lambda: image_lines.noisy_fits([0, 0], [1, 1], 0.5, "x"))
    add("image lines", "fit_line_tls, 100 noisy points: line within 0.1 px",
        lambda: _tls_recovers_a_line(rng), "ok")
    add("so3/se3", "so3.exp, shape (2,)", lambda: so3.exp([1.0, 2.0]))
    add("so3/se3", "so3.exp, a string", lambda: so3.exp("abc"))
    add("so3/se3", "se3.make, shapes do not broadcast", lambda: se3.make(np.tile(np.eye(3), (2, 1, 1)), np.zeros((3, 3))))
    add("so3/se3", "se3.make, R shape (2, 2)", lambda: se3.make(np.eye(2), [0, 0, 1]))
    add("so3/se3", "se3.inverse, shape (3, 3)", lambda: se3.inverse(np.eye(3)))
    L += shape_probe_cases()
    return L


#: functions whose array arguments legitimately end in 2 (pixels), left out of the shape probe
_PROBE_SKIP = {"in_image", "replace", "thesis"}


def shape_probe_cases() -> list[LibCase]:
    """Every public function of plucker, so3, se3 and pose and every array method of Camera
    and StereoRig, with all its required arguments of shape (2,), (2, 2) or a string: none of
    them is a line, a vector or a matrix of the expected size."""
    import inspect

    from stereovs import StereoRig
    from stereovs.geometry import plucker, pose, se3, so3

    rig = StereoRig.thesis()
    targets = []
    for mod in (plucker, so3, se3, pose):
        targets += [(f"{mod.__name__.rsplit('.', 1)[-1]}.{n}", f) for n, f in inspect.getmembers(mod, inspect.isfunction)
                    if f.__module__ == mod.__name__ and not n.startswith("_")]
    for label, obj in (("StereoRig", rig), ("Camera", rig.left)):
        targets += [(f"{label}.{n}", f) for n, f in inspect.getmembers(obj, inspect.ismethod)
                    if not n.startswith("_") and n not in _PROBE_SKIP]
    out = []
    for label, fn in targets:
        n = sum(1 for p in inspect.signature(fn).parameters.values()
                if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD))
        if n == 0:
            continue
        for bad, shown in ((np.zeros(2), "(2,)"), (np.zeros((2, 2)), "(2, 2)"), ("abc", "a string")):
            out.append(LibCase(f"shapes ({label.split('.')[0]})", f"{label}, arguments {shown}",
                               lambda fn=fn, bad=bad, n=n: fn(*([bad] * n))))
    return out


def run_library(case: LibCase) -> tuple[str, str]:
    try:
        result = case.call()
    except StereovsError as exc:
        return ("clear error" if case.expect == "error" else "unclear error"), str(exc)
    except BaseException as exc:  # noqa: BLE001
        return "traceback", f"{type(exc).__name__}: {exc}"
    if case.expect == "ok":
        return ("ok" if result is True else "silent"), repr(result)
    return "silent", repr(result)[:200]


def expected(case) -> str:
    return "ok" if case.expect == "ok" else "clear error"


def fresh_dir(root: Path, i: int) -> Path:
    d = root / f"case{i:04d}"
    d.mkdir(parents=True, exist_ok=False)
    os.chmod(d, 0o755)
    return d
