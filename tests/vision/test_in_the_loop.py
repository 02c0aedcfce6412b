"""Image-in-the-loop simulation ([measurement] mode = "images"): closed loops, accuracy against
the ideal-line mode at an equal line-error budget, loss, configuration, batching, image source."""

import tomllib
from importlib import resources

import numpy as np
import pytest

from stereovs.control import registry
from stereovs.control.pbvs_euclidean import PBVSEuclidean
from stereovs.errors import ConfigError
from stereovs.geometry import plucker, se3, so3
from stereovs.sim import engine, scenario
from stereovs.sim import noise as rnd
from stereovs.sim.measure import noisy_fits, rig_frame_segments
from stereovs.sim.target import build_target
from stereovs.vision import image_settings, rods
from stereovs.vision import in_the_loop as itl

IMAGES = 'measurement.mode="images"'
N_POINTS = 100  # points per line of the thesis noise model


@pytest.fixture
def made(monkeypatch):
    """The measurers the engine builds, in order."""
    out = []
    orig = engine.make_measurer

    def make(*args, **kwargs):
        m = orig(*args, **kwargs)
        out.append(m)
        return m

    monkeypatch.setattr(engine, "make_measurer", make)
    return out


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _tail_rms(res, key, n=20):
    """RMS of a ground-truth error over the last n iterations of every run (the noise floor)."""
    h = res.history[key]
    return _rms(np.concatenate([h[max(it - n, 0) : it + 1, b] for b, it in enumerate(res.iterations)]))


# --- geometry of the drawn rods -------------------------------------------------------------
def test_rod_axis_image_is_exact_from_both_or_one_silhouette():
    sc = scenario.load("fig3_4_euclidean")
    X = rig_frame_segments(se3.inverse(sc.T_rig_obj_initial)[None], sc.object.segments[None])[0]
    for cam in sc.rig.cameras:
        gen, ok = rods.rod_generators(cam.center, X, 0.01)
        assert ok.all()
        # the generators are tangent to the rod: at distance r from the axis, parallel to it
        v, w = plucker.from_points(X[:, 0], X[:, 1])
        vg, wg = plucker.from_points(gen[..., 0, :], gen[..., 1, :])
        np.testing.assert_allclose(np.abs(np.einsum("nk,nsk->ns", v, vg)), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(gen[..., 0, :] - X[:, None, 0], axis=-1), 0.01, rtol=1e-9)
        l_axis = cam.project_lines(v, w)
        l_gen = cam.project_lines(vg, wg)
        np.testing.assert_allclose(rods.rod_axis_lines(l_gen[:, 0], l_gen[:, 1], cam.K), l_axis, atol=1e-10)
        for s in (0, 1):
            one = rods.rod_axis_from_silhouette(l_gen[:, s], cam.K, cam.to_camera(X), 0.01)
            np.testing.assert_allclose(one, l_axis, atol=1e-10)
        # the bisector of the two image lines in pixels is not the axis (perspective): the test
        # above is not trivial
        naive = l_gen[:, 0] + l_gen[:, 1]
        naive /= np.hypot(naive[:, 0], naive[:, 1])[:, None]
        assert np.abs(naive - l_axis).max() > 1e-6


def test_equivalent_uniform_noise_formula():
    """TLS of N points with uniform ±a px: RMS distance of the line from the segment = a √(2/(3N))."""
    a, L = 0.3, 150.0
    px = np.broadcast_to(np.array([[100.0, 50.0], [100.0 + 0.6 * L, 50.0 + 0.8 * L]]), (4000, 2, 2))
    l = noisy_fits(px[None], a, N_POINTS, rnd.run_keys(3, [0]), 0).line[0]  # one run, 4000 lines
    e = np.einsum("nk,nek->ne", l[:, :2], px) + l[:, None, 2]
    d = np.sqrt(np.mean((e[:, 0] ** 2 + e[:, 0] * e[:, 1] + e[:, 1] ** 2) / 3.0))
    assert d == pytest.approx(a * np.sqrt(2.0 / (3.0 * N_POINTS)), rel=0.05)


# --- closed loops -----------------------------------------------------------------------------
def test_closed_loop_reaches_the_goal_and_matches_the_ideal_mode_at_equal_line_error(made):
    """fig3_4 with rendered images (σ = 5 grey levels, contrast 200), three runs; the ideal-line
    mode gets the thesis noise model with the half-width that gives the same RMS line error
    (distance from the true segment, px) as the tracker measured in the loop. Final errors: the
    RMS over the runs of the error at the last iteration, and of the error over the last 20
    iterations (the noise floor each run settled at: the stabler of the two)."""
    B = 6
    sc = scenario.load("fig3_4_euclidean", [IMAGES, "measurement.sensor_noise_grey=5.0", "iterations=150"])
    T0 = np.repeat(sc.T_rig_obj_initial[None], B, 0)
    img = engine.simulate(sc, T0, run_ids=np.arange(B))
    assert list(img.status) == ["converged"] * B and img.reached_goal.all()
    acc = made[-1].line_error_summary()
    assert acc["samples"] > 100 * B and 0.002 < acc["rms_distance_px"] < 0.05, acc
    a = np.sqrt(3.0 * N_POINTS / 2.0) * acc["rms_distance_px"]
    ideal = engine.simulate(scenario.load("fig3_4_euclidean", [f"noise.pixel={a}", f"noise.points_per_line={N_POINTS}",
                                                               "iterations=150"]), T0, run_ids=np.arange(B))
    assert ideal.reached_goal.all()
    for final, key in (("final_rotation_error_deg", "rotation_error_deg"), ("final_translation_error_m", "translation_error_m")):
        r_final = _rms(getattr(img, final)) / _rms(getattr(ideal, final))
        r_tail = _tail_rms(img, key) / _tail_rms(ideal, key)
        assert r_final <= 2.0 and r_tail <= 2.0, (key, r_final, r_tail)
    assert _rms(img.final_rotation_error_deg) < 0.1 and _rms(img.final_translation_error_m) < 2e-3


@pytest.mark.parametrize("name", ["images_euclidean", "images_plucker"])
def test_builtin_image_scenarios_reach_the_goal(name, made):
    sc = scenario.load(name, ["iterations=150"])
    assert sc.measurement["mode"] == "images" and sc.meta["figure"] in ("3.9", "3.14")
    res = engine.simulate(sc, record=False)
    assert res.status[0] == "converged" and res.reached_goal[0], res.run_summary(0)
    assert res.final_rotation_error_deg[0] < 0.1 and res.final_translation_error_m[0] < 2e-3
    assert made[-1].line_error_summary()["rms_distance_px"] < 0.02  # polygon edges, σ = 2


# every law: a scenario that converges with ideal lines and keeps the object trackable
_CASES = {
    "articulated": ("fig3_25_articulated", None),
    "one-line-2r2t": ("fig3_20_one_line_2r2t", None),
    "one-line-3r1t": ("fig3_16_one_line_3r1t", None),
    "pbvs-plucker": ("fig3_11_plucker", None),
    "pbvs-two-lines": ("two_lines_plucker", None),
    # the SVS laws' built-in starts turn one edge end-on to a camera (a ~20 px stub, hidden by
    # the other two rods): with images it is lost, so the loop starts nearer their goal
    "svs-sequential": ("fig4_9_svs_decoupled", ([0.0, 0.0, 8.0], [0.0, 0.0, 0.06])),
    "svs-decoupled": ("fig4_9_svs_decoupled", ([0.0, 0.0, 8.0], [0.0, 0.0, 0.06])),
}


def _case(law):
    """(scenario name, overrides, start) for a law; laws added later fall back on fig3_4's."""
    name, start = _CASES.get(law, ("fig3_4_euclidean", None))
    over = [] if name in scenario.builtin_names() and _law_of(name) == law else [f'law="{law}"']
    return name, over, start


def _law_of(name):
    return tomllib.loads((resources.files("stereovs") / "scenarios" / f"{name}.toml").read_text())["law"]


@pytest.mark.parametrize("law", registry.names())
def test_every_law_runs_with_images_like_with_ideal_lines(law):
    name, over, start = _case(law)
    runs = {}
    for mode in ("lines", "images"):
        sc = scenario.load(name, over + ["iterations=25", f'measurement.mode="{mode}"', "noise.pixel=0"])
        T0 = None
        if start is not None:  # the rig displaced from the goal by (rotation vector deg, translation m)
            T0 = (se3.inverse(se3.make(so3.from_rotvec_deg(start[0]), start[1])) @ sc.T_rig_obj_desired)[None]
        runs[mode] = engine.simulate(sc, T0)
    ideal, img = runs["lines"], runs["images"]
    assert img.status[0] not in ("feature_lost", "singular", "diverged"), img.run_summary(0)
    assert img.status[0] == ideal.status[0] or {img.status[0], ideal.status[0]} <= {"converged", "max_iterations"}
    k = min(img.iterations[0], ideal.iterations[0])
    h_i, h_l = img.history, ideal.history
    keys = (("rotation_error_deg", 0.05), ("translation_error_m", 1e-3))
    # the law makes progress in this many iterations (sequential laws turn the rig first)
    assert any(h_l[key][k, 0] < 0.7 * h_l[key][0, 0] for key, _ in keys)
    for key, floor in keys:
        e0 = h_l[key][0, 0]
        assert abs(h_i[key][k, 0] - h_l[key][k, 0]) <= 0.02 * e0 + floor, (key, h_i[key][k, 0], h_l[key][k, 0], e0)


# --- loss -------------------------------------------------------------------------------------
def _measurer(overrides=(), image_source=None, n_runs=1):
    sc = scenario.load("fig3_4_euclidean", [IMAGES, *overrides])
    return sc, itl.ImageMeasurer(sc, sc.model_rig, build_target(sc), rnd.run_keys(sc.seed, np.arange(n_runs)), image_source)


def test_a_line_leaving_the_image_is_lost_and_stays_lost():
    sc, m = _measurer()
    T = se3.inverse(sc.T_rig_obj_desired)
    seg = sc.object.segments[None]
    flags = []
    for it, dx in enumerate(np.arange(0.0, 0.30, 0.01)):  # the rig slides left: the object leaves on the right
        Ti = T @ se3.make(np.eye(3), [-dx, 0.0, 0.0])
        obs, vis = m.measure(Ti[None], seg, it)
        flags.append((bool(vis.in_image[0]), bool(vis.tracking_lost[0])))
        if vis.tracking_lost[0]:
            assert not obs.valid.any() and np.all(np.isnan(obs.v))
    inside = [f for f in flags if f[0]]
    assert inside and not any(lost for _, lost in inside)  # tracked while the object is in the image
    assert flags[-1] == (False, True)  # lost once it has left
    first = next(i for i, f in enumerate(flags) if f[1])
    assert all(f[1] for f in flags[first:])  # and never comes back


class _Away(PBVSEuclidean):
    name = "test-away-images"
    summary = "moves backwards (wrong sign of pbvs-euclidean)"

    def step(self, obs, state):
        out, _ = super().step(obs, state)
        return self.rigid_output(-out.twist[:, :3], -out.twist[:, 3:], out.task, out.task_norm, out.task_norm, out.singular), state


def test_wrong_sign_law_loses_the_features_in_image_mode(monkeypatch, made):
    laws = dict(registry._laws())
    laws[_Away.name] = _Away
    monkeypatch.setattr(registry, "_laws", lambda: laws)
    sc = scenario.load("fig3_4_euclidean", [IMAGES, f'law="{_Away.name}"', "gain=0.3"])
    res = engine.simulate(sc, record=False)
    assert res.status[0] == "feature_lost" and not res.reached_goal[0]


# --- image source hook ------------------------------------------------------------------------
class _Source:
    """Renders with the built-in renderer (noise-free) and records its calls; can go blank."""

    def __init__(self, sc, blank_from=None):
        _, self.m = _measurer(["measurement.sensor_noise_grey=0.0"])
        self.calls = []
        self.blank_from = blank_from
        self.size = (sc.rig.left.height, sc.rig.left.width)

    def render(self, T_obj_rig, seg_obj, iteration):
        self.calls.append((np.array(T_obj_rig).shape, np.array(seg_obj).shape, iteration))
        if self.blank_from is not None and iteration >= self.blank_from:
            return np.full(self.size, 30, np.uint8), np.full(self.size, 30, np.uint8)
        return tuple(self.m._images(0, T_obj_rig, seg_obj, iteration))


def _with_source(monkeypatch, source):
    def make(sc, model_rig, target, keys):
        return itl.ImageMeasurer(sc, model_rig, target, keys, image_source=source)

    monkeypatch.setattr(engine, "make_measurer", make)


def test_image_source_hook_is_used(monkeypatch):
    sc = scenario.load("fig3_4_euclidean", [IMAGES, "measurement.sensor_noise_grey=0.0", "iterations=6"])
    src = _Source(sc)
    _with_source(monkeypatch, src)
    res = engine.simulate(sc)
    assert res.status[0] == "max_iterations"
    iters = sorted({c[2] for c in src.calls})
    assert iters == list(range(7)) and len(src.calls) >= 7  # every iteration (and intermediate frames)
    assert all(c[0] == (4, 4) and c[1] == (3, 2, 3) for c in src.calls)
    monkeypatch.undo()
    # the source's noise-free images are the built-in renderer's: the same loop
    ref = engine.simulate(sc)
    np.testing.assert_allclose(res.history["T_obj_rig"], ref.history["T_obj_rig"], atol=1e-12)
    # a source whose images go blank: the tracker loses the lines while the object is in view
    blank = _Source(sc, blank_from=3)
    _with_source(monkeypatch, blank)
    lost = engine.simulate(scenario.load("fig3_4_euclidean", [IMAGES, "iterations=20"]))
    assert lost.status[0] == "feature_lost" and lost.iterations[0] == 3


def test_image_source_with_wrong_images_is_rejected():
    sc, _ = _measurer()

    class Bad:
        def render(self, T, seg, it):
            return np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8)

    _, m = _measurer(image_source=Bad())
    with pytest.raises(Exception, match="uint8 of shape"):
        m.measure(se3.inverse(sc.T_rig_obj_initial)[None], sc.object.segments[None], 0)
    with pytest.raises(ConfigError, match="render"):
        _measurer(image_source=object())


# --- batching ---------------------------------------------------------------------------------
def test_batch_of_one_equals_batch_member():
    sc = scenario.load("fig3_4_euclidean", [IMAGES, "measurement.sensor_noise_grey=5.0", "iterations=12"])
    T1 = sc.T_rig_obj_initial @ se3.make(so3.from_rotvec_deg([3.0, -2.0, 4.0]), [0.01, -0.01, 0.02])
    both = engine.simulate(sc, np.stack([sc.T_rig_obj_initial, T1]), run_ids=[0, 1])
    one = engine.simulate(sc, T1[None], run_ids=[1])
    np.testing.assert_array_equal(both.history["T_obj_rig"][:, 1], one.history["T_obj_rig"][:, 0])
    assert both.status[1] == one.status[0]
    # and the noise is keyed by run: run 0 and run 1 from the same start differ
    same = engine.simulate(sc, np.stack([sc.T_rig_obj_initial] * 2), run_ids=[0, 1])
    assert not np.array_equal(same.history["T_obj_rig"][-1, 0], same.history["T_obj_rig"][-1, 1])


# --- configuration ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, overrides, key",
    [
        ("fig3_4_euclidean", ["measurement.blurr_px=1.0"], "blurr_px"),
        ("fig3_4_euclidean", ["measurement.blur_px=-1.0"], "blur_px"),
        ("fig3_4_euclidean", ['measurement.blur_px="sharp"'], "blur_px"),
        ("fig3_4_euclidean", ['measurement.object_style="spheres"'], "object_style"),
        ("fig3_4_euclidean", ['measurement.detector="hough"'], "detector"),
        ("fig3_4_euclidean", ["measurement.foreground_grey=300.0"], "foreground_grey"),
        ("fig3_4_euclidean", ["measurement.foreground_grey=35.0"], "foreground_grey"),
        ("fig3_4_euclidean", ["measurement.sensor_noise_grey=80.0"], "sensor_noise_grey"),
        ("fig3_4_euclidean", ["measurement.recover=1"], "recover"),
        ("fig3_4_euclidean", ["measurement.supersample=2"], "supersample"),
        ("fig3_4_euclidean", ["measurement.max_frames_per_iteration=0"], "max_frames_per_iteration"),
        ("fig3_4_euclidean", ["measurement.rod_diameter_m=0.005"], "rod_diameter_m"),
        ("fig3_4_euclidean", ['measurement.object_style="polygon"'], "object_style"),  # a chain, not a loop
        ("fig3_25_articulated", ['measurement.object_style="polygon"'], "object_style"),
        ("fig3_5_euclidean_noise", [], "mode"),  # [noise] is the ideal-line model
    ],
)
def test_bad_measurement_keys_name_the_key(name, overrides, key):
    with pytest.raises(ConfigError, match=rf"measurement\.{key}: "):
        scenario.load(name, [IMAGES, *overrides])


def test_settings_defaults_and_documented_keys():
    s = image_settings.settings_from_table({"mode": "images"}, scenario.load("fig3_4_euclidean"))
    assert s == image_settings.ImageSettings() and s.contrast_grey == 200.0
    # every key of the table is documented in the settings' docstring
    for f in image_settings.ImageSettings.__dataclass_fields__:
        assert f"``{f}``" in image_settings.ImageSettings.__doc__, f


@pytest.mark.parametrize("style", ["rods", "polygon"])
def test_observation_semantics_and_fit_summaries(style):
    """The observation is shaped and signed like the ideal-line one; the fits summarise the
    tracked points (finite, on the measured lines) so that pose refinement can use them."""
    name = "fig3_4_euclidean" if style == "rods" else "images_euclidean"
    sc = scenario.load(name, [IMAGES])
    tgt = build_target(sc)
    m = itl.ImageMeasurer(sc, sc.model_rig, tgt, rnd.run_keys(sc.seed, [0]))
    T = se3.inverse(sc.T_rig_obj_desired)[None]
    obs, vis = m.measure(T, sc.object.segments[None], 0)
    assert obs.v.shape == (1, 3, 3) and obs.valid.all() and not vis.tracking_lost[0]
    assert np.all(np.sum(obs.v * tgt.v, -1) > 0.999) and np.all(np.sum(obs.l_left[..., :2] * tgt.l_left[..., :2], -1) > 0)
    np.testing.assert_allclose(obs.w[0], tgt.w, atol=1e-3)  # at the goal: the desired lines (m; σ = 2 grey levels)
    for f, l in ((obs.fits_left, obs.l_left), (obs.fits_right, obs.l_right)):
        assert all(np.all(np.isfinite(getattr(f, k))) for k in ("line", "centroid", "direction", "spread", "count", "residual_rms"))
        assert np.minimum(np.abs(f.line - l).max(-1), np.abs(f.line + l).max(-1)).max() < 1e-9  # ± the measured line
        assert np.abs(np.sum(f.line[..., :2] * f.centroid, -1) + f.line[..., 2]).max() < 0.05
        assert np.all(f.count > 20) and np.all(f.spread > 5) and np.all(f.residual_rms < 0.2)
    # pose refinement on the fits runs in the loop
    sc2 = scenario.load(name, [IMAGES, "law_options.refine=true", "iterations=8"]) if style == "rods" else None
    if sc2 is not None:
        res = engine.simulate(sc2, record=False)
        assert res.status[0] == "max_iterations" and res.final_rotation_error_deg[0] < res.initial_rotation_error_deg[0]


def test_target_initialisation_and_no_prediction_need_a_near_start():
    """``initialisation = "target"`` associates with the model at the goal, ``prediction = "none"``
    tracks from the last segments: both work near the goal, neither from fig3_4's far start."""
    sc = scenario.load("fig3_4_euclidean", [IMAGES, 'measurement.initialisation="target"', "iterations=10"])
    near = sc.T_rig_obj_desired @ se3.make(so3.from_rotvec_deg([1.0, -1.0, 1.5]), [0.005, -0.004, 0.01])
    res = engine.simulate(sc, near[None], record=False)
    assert res.status[0] == "max_iterations" and res.final_translation_error_m[0] < 0.5 * res.initial_translation_error_m[0]
    assert engine.simulate(sc, record=False).status[0] == "feature_lost"  # far start: nothing matches
    slow = scenario.load("fig3_4_euclidean", [IMAGES, 'measurement.prediction="none"', "gain=0.02", "iterations=10"])
    res = engine.simulate(slow, near[None], record=False)
    assert res.status[0] == "max_iterations" and res.final_rotation_error_deg[0] < res.initial_rotation_error_deg[0]
    fast = scenario.load("fig3_4_euclidean", [IMAGES, 'measurement.prediction="none"', "iterations=10"])
    assert engine.simulate(fast, record=False).status[0] == "feature_lost"  # 4° and 5 cm per iteration


def test_subsets_of_runs_are_measured_under_their_own_index():
    """The engine may measure only the active runs (``runs=``): run 1 alone gives what it gives in
    the full batch (its own tracker, its own noise)."""
    sc, m_all = _measurer(["measurement.sensor_noise_grey=5.0"], n_runs=2)
    _, m_sub = _measurer(["measurement.sensor_noise_grey=5.0"], n_runs=2)
    T = se3.inverse(np.stack([sc.T_rig_obj_initial, sc.T_rig_obj_desired]))
    seg = sc.object.segments[None]
    for it in range(3):
        full, _ = m_all.measure(T, seg, it)
        one, vis = m_sub.measure(T[1:], seg, it, runs=np.array([1]))
        np.testing.assert_array_equal(one.l_left[0], full.l_left[1])
        assert vis.tracking_lost.shape == (1,)
    with pytest.raises(Exception, match="poses for runs"):
        m_sub.measure(T, seg, 3, runs=np.array([1]))
