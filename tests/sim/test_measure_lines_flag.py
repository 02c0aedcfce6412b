"""``lines=False``: the measurement without the Plücker reconstruction, for laws that read only
image lines (``ControlLaw.needs_lines``), against the full measurement."""

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs import StereoRig
from stereovs.control import registry
from stereovs.geometry import se3, so3
from stereovs.sim import engine, measure, scenario
from stereovs.sim.measurement import LineMeasurer
from stereovs.sim.ports import Measurer
from stereovs.sim.scenario import StopSpec
from stereovs.sim.target import build_target

RIG = StereoRig.thesis()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.5]), st.booleans())
def test_without_lines_the_observation_keeps_validity_conditioning_and_image_lines(seed, pixel, oriented):
    rng = np.random.default_rng(seed)
    seg = rng.normal(size=(3, 2, 3)) * 0.03
    T_rig_obj = se3.make(so3.exp(rng.normal(size=(9, 3)) * 0.1), rng.normal(size=(9, 3)) * 0.02 + [0, 0, 1.0])
    T_obj_rig = se3.inverse(T_rig_obj)
    sc = scenario.load("fig4_7_svs_sequential", [f"noise.pixel={pixel}"])
    target = build_target(sc, sc.desired_features)
    keys = np.arange(9, dtype=np.uint64) + 5
    base = (T_obj_rig, seg, RIG, RIG, target, sc.noise, keys, 3, oriented)
    cond = measure.measure(*base, StopSpec())[0].conditioning
    # a threshold between the lines' conditionings: some lines valid, some not
    args = base + (replace(StopSpec(), min_conditioning=float(np.median(cond[cond > 0]))),)
    for fits in (True, False):
        full, vis = measure.measure(*args, fits=fits)
        part, vis2 = measure.measure(*args, fits=fits, lines=False)
        assert not full.valid.all() and (full.valid.any() or not vis.in_image.any())
        np.testing.assert_array_equal(part.valid, full.valid)
        np.testing.assert_array_equal(part.conditioning, full.conditioning)
        np.testing.assert_array_equal(part.l_left, full.l_left)
        np.testing.assert_array_equal(part.l_right, full.l_right)
        np.testing.assert_array_equal(vis2.in_image, vis.in_image)
        assert part.v.shape == full.v.shape and np.isnan(part.v).all() and np.isnan(part.w).all()
        assert (part.fits_left is None) == (full.fits_left is None)


def test_only_image_line_laws_let_the_line_measurer_skip_the_lines():
    assert LineMeasurer.omits_lines is True and Measurer.omits_lines is False
    assert registry.get("svs-sequential").needs_lines is False and registry.get("svs-decoupled").needs_lines is False
    assert registry.get("pbvs-euclidean").needs_lines is True and registry.get("ibvs-stereo").needs_lines is True


def test_an_svs_run_is_the_same_with_and_without_the_lines(monkeypatch):
    sc = scenario.load("fig4_7_svs_sequential", ["noise.pixel=0.5"])
    ref = engine.simulate(sc, record=True)
    law = registry.get(sc.law)
    monkeypatch.setattr(law, "needs_lines", True)
    full = engine.simulate(sc, record=True)
    assert str(ref.status[0]) == str(full.status[0]) and ref.iterations[0] == full.iterations[0] > 10
    np.testing.assert_array_equal(ref.history["twist"], full.history["twist"])
    np.testing.assert_array_equal(ref.history["task_norm"], full.history["task_norm"])
