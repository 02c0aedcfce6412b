"""Continuous batching (``simulate(..., batch=B)``): runs streamed through B slots give the very
results of the same runs computed together in lockstep, to the bit."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from stereovs.campaign import chunks, sampling, spec
from stereovs.control import registry
from stereovs.control.pbvs_euclidean import PBVSEuclidean
from stereovs.errors import ConfigError
from stereovs.sim import engine, measurement, noise, ports, scenario
from stereovs.sim.plant import PerfectIntegrator

FIELDS = ("status", "reached_goal", "iterations", "final_rotation_error_deg", "final_translation_error_m",
          "final_task_norm", "final_joint_errors_deg", "initial_rotation_error_deg", "initial_translation_error_m",
          "path_length_m", "final_line_direction_error", "final_line_moment_error_m")


def _starts(name: str, n: int, law: str | None = None, rotation=(0.0, 30.0), translation=(0.0, 0.08)):
    sc = scenario.load(name)
    camp = spec.from_dict({"laws": [law or sc.law], "scenario": name, "runs": n,
                           "start": {"rotation_deg": list(rotation), "translation_m": list(translation)}},
                          source="<test>", name="t")
    case = camp.cases[0]
    sc = case.scenario()
    s = sampling.sample_starts(sc, camp.start, case.rotation_center_m, camp.seed, np.arange(n))
    ids = np.flatnonzero(s.found)
    return sc, s.T_rig_obj_initial[ids], ids


def _assert_same(a, b):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        if x.dtype == object:
            assert list(x) == list(y), f
        else:
            np.testing.assert_array_equal(x, y, err_msg=f)


@pytest.mark.parametrize("name", [
    "fig3_4_euclidean",            # ideal lines, pose from lines
    "fig3_5_euclidean_noise",      # noise keyed by each run's own iteration
    "fig4_8_svs_sequential_noise",  # a law with state (its phase), noise
    "fig3_20_one_line_2r2t",       # a law with state, runs ending early (features lost)
    "fig3_25_articulated_noise",   # object joints integrated per run
    "triangle_plucker_global_visibility",  # the [visibility] layer and its patience counter
])
def test_streamed_runs_equal_lockstep_runs_bit_for_bit(name, monkeypatch):
    sc, T0, ids = _starts(name, 36)
    assert ids.size > 20
    lock = engine.simulate(sc, T0, run_ids=ids, record=False)
    sizes = []
    real = measurement.LineMeasurer.measure

    def spy(self, T_obj_rig, seg_obj, iteration, *args, **kw):
        sizes.append((T_obj_rig.shape[0], np.ndim(iteration)))
        return real(self, T_obj_rig, seg_obj, iteration, *args, **kw)

    monkeypatch.setattr(measurement.LineMeasurer, "measure", spy)
    streamed = engine.simulate(sc, T0, run_ids=ids, record=False, batch=7)
    _assert_same(lock, streamed)
    # it streamed: never more than 7 runs at once, one iteration number per run, and the
    # measurements add up to every run's own ones (iterations + the final measurement)
    assert max(n for n, _ in sizes) == 7 and all(d == 1 for _, d in sizes)
    assert sum(n for n, _ in sizes) == int(np.sum(lock.iterations + 1))
    assert len(set(lock.iterations.tolist())) > 1  # runs ended at different iterations: slots were handed on


def test_runs_are_computed_in_lockstep_without_the_abilities(monkeypatch):
    """With a history, or with a plant that cannot restart a slot, ``batch`` computes every run at once."""
    sc, T0, ids = _starts("fig3_4_euclidean", 12)
    sizes = []
    real = measurement.LineMeasurer.measure
    monkeypatch.setattr(measurement.LineMeasurer, "measure",
                        lambda self, T, *a, **kw: (sizes.append(T.shape[0]), real(self, T, *a, **kw))[1])
    rec = engine.simulate(sc, T0, run_ids=ids, record=True, batch=4)
    assert max(sizes) == ids.size and rec.history["task_norm"].shape[1] == ids.size
    sizes.clear()
    monkeypatch.setattr(PerfectIntegrator, "refills", False)
    assert not engine.streams(PerfectIntegrator, measurement.LineMeasurer)
    res = engine.simulate(sc, T0, run_ids=ids, record=False, batch=4)
    assert max(sizes) == ids.size
    _assert_same(rec, res)


def test_a_law_state_key_missing_from_initial_state_is_refused_when_streaming(monkeypatch):
    class LateState(PBVSEuclidean):
        def step(self, obs, state):
            out, new = super().step(obs, state)
            return out, {**new, "late": np.zeros(obs.v.shape[0])}

    laws = {**registry._laws(), "late-state": LateState}
    monkeypatch.setattr(registry, "_laws", lambda: laws)
    sc, T0, ids = _starts("fig3_4_euclidean", 10)
    sc = scenario.load("fig3_4_euclidean", ['law="late-state"'])
    engine.simulate(sc, T0, run_ids=ids, record=False)  # in lockstep the key is simply created
    with pytest.raises(RuntimeError, match="state key 'late'"):
        engine.simulate(sc, T0, run_ids=ids, record=False, batch=3)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 2 ** 40), min_size=1, max_size=6), st.integers(0, 3))
def test_per_run_streams_equal_one_stream_at_a_time(streams, width):
    keys = noise.run_keys(5, np.arange(len(streams)))
    shape = (width, 2) if width else ()
    both = noise.uniform(keys, np.array(streams), shape)
    for i, s in enumerate(streams):
        np.testing.assert_array_equal(both[i], noise.uniform(keys[i:i + 1], s, shape)[0])


def test_the_ports_state_the_ability_and_restart_goes_with_it():
    assert ports.ability(PerfectIntegrator, "refills") and ports.ability(measurement.LineMeasurer, "refills")
    assert not ports.ability(scenario.Scenario, "refills")  # a class that does not state it lacks it
    with pytest.raises(ValueError, match="unknown optional ability"):
        ports.ability(PerfectIntegrator, "teleports")

    class NoRestart(PerfectIntegrator):
        restart = None

    assert "restart (refills = True)" in ports.missing_members(NoRestart, ports.PLANT_GROUP)

    class WrongFlag(PerfectIntegrator):
        refills = "yes"

    assert "refills" in ports.missing_members(WrongFlag, ports.PLANT_GROUP)


def _campaign(**kw):
    return spec.from_dict({"laws": ["pbvs-euclidean", "svs-sequential"], "scenario": "fig3_4_euclidean", "runs": 30,
                           "start": {"rotation_deg": [0, 30], "translation_m": [0, 0.05]}, **kw},
                          source="<test>", name="t")


def test_a_chunk_streamed_through_a_smaller_batch_has_the_same_columns():
    whole, small = _campaign(chunk_runs=30), _campaign(chunk_runs=30, batch_runs=4)
    assert whole.fingerprint() == small.fingerprint() and small.describe()["batch_runs"] == 4
    for law in whole.laws:
        a, b = chunks.run_chunk(whole, law, 0, 30), chunks.run_chunk(small, law, 0, 30)
        for key in chunks.COLUMNS:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{law}: {key}")


@pytest.mark.parametrize("value", [0, -3, 2.5, "many", 10 ** 6])
def test_batch_runs_is_validated_with_its_key(value):
    with pytest.raises(ConfigError, match="batch_runs"):
        _campaign(batch_runs=value)
    with pytest.raises(ConfigError, match="batch_runs"):
        spec.with_values(_campaign(), batch_runs=value)


@pytest.mark.parametrize("name", ["fig3_4_euclidean", "fig3_25_articulated", "fig4_7_svs_sequential"])
def test_a_batch_of_no_run_gives_empty_results(name):
    sc = scenario.load(name)
    for record, batch in ((False, None), (True, None), (False, 4)):
        res = engine.simulate(sc, np.zeros((0, 4, 4)), record=record, batch=batch)
        for f in FIELDS:
            assert getattr(res, f).shape[0] == 0, f
        assert res.final_joint_errors_deg.shape == (0, sc.object.n_joints) and res.history == {}
