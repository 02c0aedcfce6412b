"""Scenario files: every class of mistake is rejected with the file, the key and the reason."""

import json

import numpy as np
import pytest

from stereovs.cli.main import main
from stereovs.errors import ConfigError
from stereovs.sim import scenario

GOOD = """
law = "pbvs-euclidean"
iterations = 50
[object]
lines = [[[-0.06, 0.06, 0.0], [0.0, -0.07, 0.03]], [[0.0, -0.07, 0.03], [0.06, 0.05, -0.02]], [[0.06, 0.05, -0.02], [0.0, 0.02, 0.1]]]
[initial]
translation = [0.02, 0.03, 1.3]
rotation = [10.0, -15.0, 20.0]
[desired]
translation = [0.0, 0.0, 1.0]
rotation = [0.0, 0.0, 0.0]
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_good_file_loads(tmp_path):
    sc = scenario.load(_write(tmp_path, GOOD))
    assert sc.law == "pbvs-euclidean" and sc.iterations == 50 and sc.object.n_lines == 3
    np.testing.assert_allclose(sc.T_rig_obj_desired[:3, 3], [0, 0, 1.0])


@pytest.mark.parametrize(
    "edit,match",
    [
        (("law = \"pbvs-euclidean\"", "law = \"pbvs-nope\""), r"law: unknown law 'pbvs-nope'"),
        (("iterations = 50", "iterations = 50\ncolour = 3"), r"colour: unknown key"),
        (("iterations = 50", "iterations = \"many\""), r"iterations: must be a number"),
        (("iterations = 50", "iterations = -5"), r"iterations: must be > 0"),
        (("iterations = 50", "iterations = 2.5"), r"iterations: must be an integer"),
        (("iterations = 50", "gain = -0.1"), r"gain: must be > 0"),
        (("[[0.0, -0.07, 0.03], [0.06, 0.05, -0.02]]", "[[0.0, -0.07, 0.03], [0.0, -0.07, 0.03]]"), r"object.lines\[1\]: segment of zero length"),
        (("lines = [[[-0.06, 0.06, 0.0], [0.0, -0.07, 0.03]], ", "lines = [[1, 2, 3], "), r"object.lines: must be a list of segments"),
        (("translation = [0.02, 0.03, 1.3]", "translation = [0.02, 0.03, -1.3]"), r"initial: the object is behind"),
        (("translation = [0.02, 0.03, 1.3]", "translation = [0.9, 0.03, 1.3]"), r"initial: the object is not entirely inside"),
        (("translation = [0.02, 0.03, 1.3]", "translation = [0.02, 0.03]"), r"initial.translation: must be a list of 3 numbers"),
        (("rotation = [10.0, -15.0, 20.0]", "rotation = [200.0, 0.0, 0.0]"), r"initial.rotation: the rotation angle must be below 180"),
        (("[desired]", "[desired]\nspeed = 1"), r"desired.speed: unknown key"),
        (("iterations = 50", "iterations = 50\n[noise]\npixel = -1"), r"noise.pixel: must be ≥ 0"),
        (("iterations = 50", "iterations = 50\n[law_options]\nrefine = 3"), r"law_options: .*option 'refine' must be bool"),
        (("iterations = 50", "iterations = 50\n[law_options]\nfoo = 1"), r"law_options: .*unknown option"),
        (("iterations = 50", "iterations = 50\n[rig]\nfocal_px = 0"), r"rig.focal_px: must be > 0"),
        (("iterations = 50", "iterations = 50\n[calibration_error]\nfocal_px = [1]"), r"calibration_error.focal_px: must be a list of 2 numbers"),
        (("iterations = 50", "iterations = 50\n[robot]\nmodel = \"ur5\""), r"robot.model: unknown value 'ur5'"),
        (("iterations = 50", "iterations = 50\n[measurement]\nmode = \"telepathy\""), r"measurement.mode: unknown value"),
        (("iterations = 50", "iterations = 50\ndesired_features = \"guessed\""), r"desired_features: must be 'model' or 'taught'"),
    ],
)
def test_each_mistake_is_named(tmp_path, edit, match):
    old, new = edit
    assert old in GOOD
    p = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError, match=match) as exc:
        scenario.load(p)
    assert str(p) in str(exc.value)  # the file is named


def test_horizontal_line_at_the_goal_is_rejected(tmp_path):
    text = GOOD.replace("[[-0.06, 0.06, 0.0], [0.0, -0.07, 0.03]]", "[[-0.06, 0.0, 0.0], [0.06, 0.0, 0.0]]")
    with pytest.raises(ConfigError, match=r"object.lines: line 0 is \(nearly\) coplanar with the two camera centres"):
        scenario.load(_write(tmp_path, text))


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        scenario.load(_write(tmp_path, "law = = 3"))
    with pytest.raises(ConfigError, match="scenario file not found"):
        scenario.load(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="neither a file nor a built-in scenario"):
        scenario.load("no-such-scenario")


def test_overrides(tmp_path):
    sc = scenario.load(_write(tmp_path, GOOD), ["noise.pixel=0.5", "initial.rotation=[0, 0, 30]", "iterations=7"])
    assert sc.noise.pixel == 0.5 and sc.iterations == 7
    with pytest.raises(ConfigError, match="expected key=value"):
        scenario.load(_write(tmp_path, GOOD), ["noise.pixel"])


def test_every_builtin_scenario_loads():
    names = scenario.builtin_names()
    assert "fig3_4_euclidean" in names
    for name in names:
        sc = scenario.load(name)
        assert sc.meta.get("title") and sc.meta.get("thesis_outcome"), name


def test_cli_simulate_writes_outputs_and_exit_codes(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "fig3_4_euclidean", "--out", str(out), "--set", "iterations=150"]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("law", "status", "reached_goal", "iterations", "final_rotation_error_deg",
                "final_translation_error_m", "final_task_norm", "final_joint_errors_deg"):
        assert key in s
    assert s["status"] == "converged" and s["reached_goal"] is True
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:13] == ["iteration", "x_m", "y_m", "z_m", "rx_deg", "ry_deg", "rz_deg",
                           "vx_m", "vy_m", "vz_m", "wx_deg", "wy_deg", "wz_deg"]  # units in the names
    assert header[13:] == ["task_norm", "rotation_task_norm", "translation_task_norm", "rotation_error_deg",
                           "translation_error_m"]
    assert (out / "servo.png").stat().st_size > 10_000
    # the "wrote" line names every file on disk, figures included
    wrote = capsys.readouterr().out.splitlines()[-1]
    on_disk = sorted(p.name for p in out.iterdir() if p.is_file())
    head, _, files = wrote.partition(": ")
    assert head == f"wrote {len(on_disk)} files in {out}/" and sorted(files.split(", ")) == on_disk
    assert "servo.png" in on_disk and len(on_disk) > 3
    bare = tmp_path / "bare"
    assert main(["simulate", "fig3_4_euclidean", "--out", str(bare), "--set", "iterations=5", "--no-figures"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote 2 files in {bare}/: summary.json, trajectory.csv"
    assert sorted(p.name for p in bare.iterdir()) == ["summary.json", "trajectory.csv"]
    bad = _write(tmp_path, GOOD.replace("iterations = 50", "iterations = 0"), "bad.toml")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "iterations" in err


def test_cli_simulate_lists_the_plants_figures(tmp_path, capsys):
    out = tmp_path / "arm"
    assert main(["simulate", "robot_viper650_euclidean", "--out", str(out), "--set", "iterations=20"]) == 0
    wrote = capsys.readouterr().out.splitlines()[-1]
    listed = wrote.partition(": ")[2].split(", ")
    assert sorted(listed) == sorted(p.name for p in out.iterdir() if p.is_file()) and "robot_joints.png" in listed


def test_cli_reproduce_writes_an_index(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--only", "fig3_4_euclidean", "--only", "fig3_6_euclidean_calibration"]) == 0
    md = (out / "index.md").read_text()
    assert "fig3_4_euclidean" in md and "12 cm" in md  # the thesis's reported outcome beside ours
    assert (out / "index.html").read_text().count("<tr>") == 3
    rows = json.loads((out / "results.json").read_text())
    assert [r["reached_goal"] for r in rows] == [True, False]
    # translation errors in millimetres, as in the campaign reports (summary.json keeps metres)
    assert "final translation error (mm)" in md
    fig3_6 = rows[1]["final_translation_error_m"]
    stdout = capsys.readouterr().out
    assert f"{rows[1]['final_rotation_error_deg']:.3g}° {fig3_6 * 1e3:.3g} mm" in stdout
    # the "wrote" block names every file on disk, folder by folder
    lines = stdout[stdout.index("wrote "):].splitlines()
    on_disk = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert lines[0] == f"wrote {len(on_disk)} files in {out}/ (2 scenarios):"
    listed = []
    for line in lines[1:]:
        folder, _, files = line.strip().rpartition("/ ")
        listed += [f"{folder}/{f}" if folder else f for f in files.split(", ")]
    assert sorted(listed) == on_disk and "fig3_6_euclidean_calibration/servo.png" in listed
