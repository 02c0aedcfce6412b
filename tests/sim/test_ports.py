"""The loop's plug-in points: registered adapters conform to their ports, the engine calls the
declared methods and honours the declared abilities (no probing), and ``stereovs.sim`` never
imports an adapter package."""

import ast
import importlib
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from stereovs.errors import ConfigError
from stereovs.sim import engine, ports, scenario
from stereovs.sim.measurement import LineMeasurer, measurer_class
from stereovs.sim.plant import PerfectIntegrator, plant_class

SIM = Path(ports.__file__).parent

# A plant and a measurer that do not subclass the ports (structural adapters): they record
# what the engine asks of them. Written as a module of their own so that the entry point and
# the test see the same classes.
PLUGIN = '''
import numpy as np
from stereovs.geometry import se3
from stereovs.sim.measurement import LineMeasurer
from stereovs.sim.ports import JointRateModel, PlantStep

CALLS = []


class RecordingPlant:
    name = "recorder"
    moves_subsets = True
    screens_commands = False
    #: (lower (6,), upper (6,)) of a fake arm whose joint rates are the screw (G = I), or None: no arm
    ARM = None

    @classmethod
    def validate_table(cls, table, sc):
        CALLS.append(("validate_table", sorted(table)))

    @classmethod
    def from_table(cls, table, sc, T_obj_rig):
        return cls(T_obj_rig)

    def __init__(self, T):
        self.T = np.array(T, float)

    def initial_record(self):
        return {"marker": np.zeros(self.T.shape[0])}

    def step(self, twist, dt, active, runs=slice(None)):
        CALLS.append(("step", runs if isinstance(runs, slice) else np.array(runs), bool(np.isfinite(twist).all())))
        ok = np.all(np.isfinite(twist), axis=1)  # a plant that screens commands stops the others itself
        self.T[runs] = se3.times_exp(self.T[runs], np.where(ok[:, None], twist, 0.0) * dt)
        outcome = None if ok.all() else np.where(ok, "", "recorder_stop")
        return PlantStep(self.T[runs], outcome, {"marker": np.ones(twist.shape[0])})

    def observe(self, obs, vis, time_s):
        CALLS.append(("observe", time_s))

    def joint_rate_model(self, runs=slice(None)):
        CALLS.append(("joint_rate_model", runs if isinstance(runs, slice) else np.array(runs)))
        if self.ARM is None:
            return None
        n = self.T[runs].shape[0]
        return JointRateModel(np.zeros((n, 6)), self.ARM[0], self.ARM[1], np.broadcast_to(np.eye(6), (n, 6, 6)))

    def step_object_joints(self, q, rates, dt):
        CALLS.append(("joints", q.shape))
        return q + rates * dt

    @classmethod
    def write_outputs(cls, out_dir, sc, result, summary, figures):
        summary["recorder"] = len(CALLS)


class WholeBatchMeasurer(LineMeasurer):
    name = "whole"
    measures_subsets = False

    def measure(self, T_obj_rig, seg_obj, iteration, runs=slice(None), fits=True):
        CALLS.append(("measure", runs if isinstance(runs, slice) else np.array(runs)))
        return super().measure(T_obj_rig, seg_obj, iteration, runs, fits)


class NotAPlant:
    name = "broken"
    moves_subsets = "yes"

    @classmethod
    def from_table(cls, table, sc, T_obj_rig):
        return cls()
'''


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """Register the recording adapters as entry points would (module ``svs_test_plugin``)."""
    (tmp_path / "svs_test_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("svs_test_plugin", None)
    ports._load.cache_clear()  # classes of an earlier test's module
    mod = importlib.import_module("svs_test_plugin")
    real = ports.registered
    extra = {ports.PLANT_GROUP: {"recorder": "svs_test_plugin:RecordingPlant", "broken": "svs_test_plugin:NotAPlant"},
             ports.MEASURER_GROUP: {"whole": "svs_test_plugin:WholeBatchMeasurer"}}
    monkeypatch.setattr(ports, "registered", lambda group: {**real(group), **extra[group]})
    yield mod
    sys.modules.pop("svs_test_plugin", None)
    ports._load.cache_clear()


def test_every_registered_adapter_conforms_to_its_port():
    for group in (ports.MEASURER_GROUP, ports.PLANT_GROUP):
        names = ports.registered(group)
        assert names, group
        for name in names:
            cls = ports.load(group, name, "key")
            assert ports.missing_members(cls, group) == [], (group, name)
            assert name == cls.name or group == ports.PLANT_GROUP, (name, cls.name)


def test_the_builtin_adapters_declare_their_abilities():
    assert measurer_class("lines") is LineMeasurer and LineMeasurer.measures_subsets is True
    assert LineMeasurer.ideal is True and not measurer_class("images").ideal and not measurer_class("mujoco").ideal
    assert measurer_class("images").measures_subsets is True
    assert measurer_class("mujoco").measures_subsets is False  # one MuJoCo scene renders the batch
    assert plant_class("none") is PerfectIntegrator and PerfectIntegrator.moves_subsets is True
    viper = plant_class("viper650")
    assert viper is plant_class("viper850") and viper.moves_subsets is False  # its safety layer sees every run
    assert viper.screens_commands is True and PerfectIntegrator.screens_commands is False
    # what the arm adds is its own, the perfect integrator inherits the neutral defaults
    assert viper.observe is not ports.Plant.observe and viper.step_object_joints is not ports.Plant.step_object_joints
    assert PerfectIntegrator.observe is ports.Plant.observe and PerfectIntegrator.write_outputs.__func__ is ports.Plant.write_outputs.__func__


def test_unknown_or_nonconforming_names_are_config_errors(plugin):
    with pytest.raises(ConfigError, match=r"robot\.model: unknown value 'nope'; available: .*none.*viper650"):
        plant_class("nope", "f.toml")
    with pytest.raises(ConfigError, match=r"f\.toml: robot\.model: 'broken' .* missing or wrong "
                                          r"screens_commands, validate_table.*step.*moves_subsets"):
        plant_class("broken", "f.toml")
    with pytest.raises(ConfigError, match=r"measurement\.mode: unknown value"):
        measurer_class("radar", "f.toml")
    # the ports' default validate_table: no key but the one that selects the adapter
    with pytest.raises(ConfigError, match=r"<builtin fig3_4_euclidean>: measurement\.gain: unknown key for mode 'lines'"):
        scenario.load("fig3_4_euclidean", ["measurement.gain=1"])
    with pytest.raises(ConfigError, match=r"robot\.speed: unknown key for model 'none' \(only 'model'\)"):
        scenario.load("fig3_4_euclidean", ["robot.speed=1"])


def test_an_abstract_member_left_out_cannot_be_instantiated():
    class Half(ports.Plant):
        name = "half"

        @classmethod
        def from_table(cls, table, sc, T_obj_rig):
            return cls()

    with pytest.raises(TypeError, match="step"):
        Half.from_table({}, None, None)


def _recorder(overrides=()):
    return scenario.load("fig3_4_euclidean", ['robot.model="recorder"', "iterations=40", *overrides])


def test_the_engine_calls_the_declared_methods_of_a_structural_plant(plugin):
    sc = _recorder()
    assert ("validate_table", ["model"]) in plugin.CALLS  # at load time, through the port
    plugin.CALLS.clear()
    res = engine.simulate(sc)
    kinds = [c[0] for c in plugin.CALLS]
    n_meas, n_steps = res.history["task_norm"].shape[0], int(res.iterations[0])
    assert kinds.count("observe") == n_meas  # after every measurement
    assert kinds.count("step") == kinds.count("joints") == n_steps  # every command
    np.testing.assert_array_equal(res.history["robot_marker"][:, 0], [0.0] + [1.0] * n_steps)
    # with a history the engine works on the whole batch, whatever the plant declares
    assert all(c[1] == slice(None) for c in plugin.CALLS if c[0] == "step")
    # the same run with the built-in integrator: the same trajectory to the bit
    ref = engine.simulate(scenario.load("fig3_4_euclidean", ["iterations=40"]))
    np.testing.assert_array_equal(res.history["T_obj_rig"], ref.history["T_obj_rig"])


def test_the_joint_rate_model_port_defaults_to_no_arm():
    assert "joint_rate_model" in ports.PLANT_MEMBERS
    plant = PerfectIntegrator.from_table({}, None, np.eye(4)[None])
    assert plant.joint_rate_model() is None and plant.joint_rate_model(np.array([0])) is None
    assert PerfectIntegrator.joint_rate_model is ports.Plant.joint_rate_model
    assert plant_class("viper650").joint_rate_model is not ports.Plant.joint_rate_model  # the arm gives its own
    # a structural plant without it is not a plant of the port
    Lacking = type("Lacking", (), {m: getattr(PerfectIntegrator, m) for m in ports.PLANT_MEMBERS if m != "joint_rate_model"})
    assert ports.missing_members(Lacking, ports.PLANT_GROUP) == ["joint_rate_model"]
    m = ports.JointRateModel(np.zeros((2, 6)), -np.ones(6), np.ones(6), np.zeros((2, 6, 6)))
    q, lower, upper, G = m  # a plain tuple for the layer
    assert q.shape == (2, 6) and G.shape == (2, 6, 6)


def test_the_engine_asks_for_the_joint_rate_model_only_with_the_layer(plugin, monkeypatch):
    plugin.CALLS.clear()
    engine.simulate(_recorder())
    assert not any(c[0] == "joint_rate_model" for c in plugin.CALLS)  # layer off: never asked
    sc = _recorder(["visibility.enabled=true"])
    plugin.CALLS.clear()
    res = engine.simulate(sc)
    asked = [c for c in plugin.CALLS if c[0] == "joint_rate_model"]
    assert len(asked) == res.history["task_norm"].shape[0]  # once per measurement, before the command
    # no arm (None): the same trajectory to the bit as the built-in integrator with the layer
    ref = engine.simulate(scenario.load("fig3_4_euclidean", ["iterations=40", "visibility.enabled=true"]))
    np.testing.assert_array_equal(res.history["T_obj_rig"], ref.history["T_obj_rig"])
    # subsets: asked for the active runs only, like step
    plugin.CALLS.clear()
    engine.simulate(_recorder(["iterations=300", "visibility.enabled=true"]), _batch(sc), record=False)
    asked = [c[1] for c in plugin.CALLS if c[0] == "joint_rate_model"]
    assert any(not isinstance(r, slice) and len(r) < 3 for r in asked)
    # a fake arm whose joint 3 is its rig's V_z, at its upper limit less the layer's margin: the layer
    # turns every approach along the optical axis (the law's V_z > 0 from this start) into none
    assert ref.history["twist"][0, 0, 2] > 1e-3
    margin = np.deg2rad(sc.visibility.joint_margin_deg)
    monkeypatch.setattr(plugin.RecordingPlant, "ARM", (np.full(6, -10.0), np.array([10.0, 10.0, margin, 10.0, 10.0, 10.0])))
    held = engine.simulate(sc)
    assert np.all(held.history["twist"][:, 0, 2] <= 1e-12)
    assert np.abs(held.history["twist"][0, 0, [0, 1, 3, 4, 5]]).max() > 0  # the other components go on


def _batch(sc):
    """Starts that finish at different iterations (one close to the goal, one far)."""
    T = np.repeat(sc.T_rig_obj_desired[None], 3, axis=0).copy()
    T[0, :3, 3] += [0.0, 0.0, 1e-7]
    T[1] = sc.T_rig_obj_initial
    T[2, :3, 3] += [0.01, 0.0, 0.02]
    return T


def test_subsets_only_when_plant_and_measurer_both_declare_them(plugin):
    sc = _recorder(["iterations=300"])
    plugin.CALLS.clear()
    res = engine.simulate(sc, _batch(sc), record=False)
    assert len(set(int(i) for i in res.iterations)) > 1  # the runs finished at different times
    steps = [c[1] for c in plugin.CALLS if c[0] == "step"]
    subsets = [r for r in steps if not isinstance(r, slice)]
    assert subsets and all(len(r) < 3 for r in subsets)  # finished runs were left out
    # the same batch with a measurer that does not declare subsets: always the whole batch
    sc2 = _recorder(["iterations=300", 'measurement.mode="whole"'])
    plugin.CALLS.clear()
    res2 = engine.simulate(sc2, _batch(sc2), record=False)
    assert all(c[1] == slice(None) for c in plugin.CALLS if c[0] in ("step", "measure"))
    assert any(c[0] == "measure" for c in plugin.CALLS)
    # both ways give the same results to the bit
    np.testing.assert_array_equal(res.final_translation_error_m, res2.final_translation_error_m)
    np.testing.assert_array_equal(res.iterations, res2.iterations)


def test_write_outputs_is_called_for_every_plant(plugin, tmp_path):
    from stereovs.sim.outputs import write_run

    sc = _recorder()
    summary = write_run(tmp_path / "run", sc, engine.simulate(sc), figures=False)
    assert summary["recorder"] > 0


def test_sim_imports_no_adapter_package():
    """Statically (every import statement of stereovs/sim) and at run time (a line-mode run)."""
    for path in sorted(SIM.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for m in mods:
                assert not m.startswith(("stereovs.vision", "stereovs.robot", "stereovs.campaign", "stereovs.cli")), (path.name, m)
    code = textwrap.dedent("""
        import sys
        from stereovs.sim import engine, scenario
        from stereovs.sim.outputs import write_run
        import tempfile
        sc = scenario.load("fig3_4_euclidean", ["iterations=5"])
        write_run(tempfile.mkdtemp(), sc, engine.simulate(sc), figures=False)
        print(sorted(m for m in sys.modules if m.startswith(("stereovs.vision", "stereovs.robot", "cv2", "mujoco"))))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_non_finite_commands_reach_only_a_plant_that_screens_them(plugin, monkeypatch):
    from stereovs.control import registry
    from stereovs.control.pbvs_euclidean import PBVSEuclidean

    class NaNLaw(PBVSEuclidean):
        name = "nan-after-3"

        def initial_state(self, batch):
            return {"calls": np.zeros(batch)}

        def step(self, obs, state):
            out, new = super().step(obs, state)
            calls = state["calls"] + 1
            tw = np.where((calls >= 3)[:, None], np.nan, out.twist)
            return type(out)(tw, out.task, out.task_norm, out.rotation_task_norm, out.translation_task_norm,
                             out.singular, out.joint_rates), dict(new, calls=calls)

    laws = dict(registry._laws(), **{"nan-after-3": NaNLaw})
    monkeypatch.setattr(registry, "_laws", lambda: laws)
    sc = _recorder(['law="nan-after-3"'])
    seen = {}
    for screens, outcome in ((False, "diverged"), (True, "recorder_stop")):
        monkeypatch.setattr(plugin.RecordingPlant, "screens_commands", screens)
        plugin.CALLS.clear()
        res = engine.simulate(sc)
        seen[screens] = [c[2] for c in plugin.CALLS if c[0] == "step"]
        assert res.status[0] == outcome  # the engine's outcome, or the plant's own
        assert np.all(np.isfinite(res.history["T_obj_rig"]))
    assert seen[False] == [True, True, True]  # the engine handed the plant a zero screw
    assert seen[True] == [True, True, False]  # the plant got the NaN screw
