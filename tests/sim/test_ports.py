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
from stereovs.sim.ports import PlantStep

CALLS = []


class RecordingPlant:
    name = "recorder"
    moves_subsets = True
    screens_commands = False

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
