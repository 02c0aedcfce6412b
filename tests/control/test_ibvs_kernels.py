"""The batched IBVS kernels (both cameras at once, by components) against the per-camera feature
modules they replace in the laws (themselves checked by finite differences in test_features.py),
and the laws' least squares against the SVD rule they must reproduce."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereovs.control import ibvs_chaumette, lsq, registry
from stereovs.control.base import Gains, Observation, Target
from stereovs.features import line_plucker, line_rho_theta, line_stereo, stacking
from stereovs.geometry import plucker as lines
from stereovs.geometry import se3
from stereovs.geometry.stereo import StereoRig
from tests.control.test_features import VERGED
from tests.geometry.strategies import segments_in_front

THESIS = StereoRig.thesis()
RIGS = st.sampled_from([THESIS, VERGED])
LAWS = ("ibvs-chaumette", "ibvs-rho-theta", "ibvs-stereo")


def _batch(seg_list):
    v, w = zip(*(lines.from_points(s[:, 0], s[:, 1]) for s in seg_list))
    return np.stack(v), np.stack(w)  # (B, n, 3)


def _per_camera(f, rig):
    return np.stack([f(cam) for cam in rig.cameras], axis=-3)


def _close(new, old, atol):
    assert np.array_equal(np.isnan(new), np.isnan(old))
    np.testing.assert_allclose(np.nan_to_num(new), np.nan_to_num(old), rtol=0, atol=atol)


@given(st.lists(segments_in_front(n=3), min_size=1, max_size=4), RIGS)
def test_chaumette_kernels_match_the_plucker_feature_module(segs, rig):
    v, w = _batch(segs)
    rc = stacking.RigConstants.from_rig(rig)
    ll, lr = rig.project_lines(v, w)
    s = ibvs_chaumette.features(ll, lr, rc)
    s_old = np.stack([line_plucker.from_image_lines(l, cam) for l, cam in zip((ll, lr), rig.cameras)], axis=-2)
    _close(s, s_old, 1e-15)

    def old(cam):
        i = rig.cameras.index(cam)
        vc, wc = stacking.camera_frame_lines(v, w, cam)
        sign = np.where(np.sum(wc * s_old[..., i, :], axis=-1) < 0, -1.0, 1.0)[..., None]
        L = line_plucker.interaction(s_old[..., i, :], sign * vc, np.hypot(wc[..., 0], wc[..., 1]), on_degenerate="nan")
        return stacking.to_rig_frame(L, cam)

    L_old = _per_camera(old, rig)
    _close(ibvs_chaumette.rig_interaction(v, w, s, rc), L_old, 1e-14 * np.nanmax(np.abs(L_old)))


@given(st.lists(segments_in_front(n=3), min_size=1, max_size=4), RIGS)
def test_rho_theta_kernels_match_the_feature_module(segs, rig):
    v, w = _batch(segs)
    rc = stacking.RigConstants.from_rig(rig)
    ll, lr = rig.project_lines(v, w)
    s = line_rho_theta.stereo_features(ll, lr, rc)
    s_old = np.stack([line_rho_theta.from_image_lines(l, cam) for l, cam in zip((ll, lr), rig.cameras)], axis=-2)
    _close(s, s_old, 1e-15)
    s_star = s_old[0] + 0.3  # θ differences beyond π get wrapped the same way
    _close(line_rho_theta.stereo_error(s, s_star), line_rho_theta.error(s_old, s_star), 1e-15)

    def old(cam):
        i = rig.cameras.index(cam)
        vc, wc = stacking.camera_frame_lines(v, w, cam)
        plane = line_rho_theta.plane_through_line(vc, wc, on_degenerate="nan")
        L = line_rho_theta.interaction(s_old[..., i, 0], s_old[..., i, 1], plane, on_degenerate="nan")
        return stacking.to_rig_frame(L, cam)

    L_old = _per_camera(old, rig)
    _close(line_rho_theta.stereo_rig_interaction(v, w, s, rc), L_old, 1e-14 * np.nanmax(np.abs(L_old)))


@given(st.lists(segments_in_front(n=3), min_size=1, max_size=4), RIGS)
def test_stereo_kernels_match_the_feature_module(segs, rig):
    v, w = _batch(segs)
    rc = stacking.RigConstants.from_rig(rig)
    s_old = np.stack([line_stereo.feature(v, w, cam, "nan") for cam in rig.cameras], axis=-2)
    scale = np.max(np.abs(s_old))
    _close(line_stereo.rig_features(v, w, rc), s_old, 1e-14 * scale)
    L_old = _per_camera(lambda cam: line_stereo.camera_interaction(v, w, cam), rig)
    _close(line_stereo.rig_interaction(v, w, rc), L_old, 1e-13 * np.max(np.abs(L_old)))


def test_a_line_through_a_camera_centre_gives_nan_like_the_feature_modules():
    rig = VERGED
    rc = stacking.RigConstants.from_rig(rig)
    c = rig.left.center
    d = np.array([0.02, 0.05, 1.0])
    seg = np.array([[[-0.06, 0.06, 1.0], [0.0, -0.07, 1.03]], [c + 0.9 * d, c + 1.1 * d]])
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    v, w = v[None], w[None]
    s = line_stereo.rig_features(v, w, rc)
    assert np.isnan(s[0, 1, 0]).all() and np.isfinite(s[0, 0]).all() and np.isfinite(s[0, 1, 1]).all()
    L = line_rho_theta.stereo_rig_interaction(v, w, np.zeros((1, 2, 2, 2)), rc)
    assert np.isnan(L[0, 1, 0]).all() and np.isfinite(L[0, 0]).all() and np.isfinite(L[0, 1, 1]).all()
    s_ch = np.tile(np.array([0.6, 0.8, 0.1]), (1, 2, 2, 1))
    L = ibvs_chaumette.rig_interaction(v, w, s_ch, rc)
    assert np.isnan(L[0, 1, 0]).all() and np.isfinite(L[0, 0]).all() and np.isfinite(L[0, 1, 1]).all()


# --- the laws ----------------------------------------------------------------------------------
SEG = np.array([
    [[-0.06, 0.06, 1.00], [0.00, -0.07, 1.03]],
    [[0.00, -0.07, 1.03], [0.06, 0.05, 0.98]],
    [[0.06, 0.05, 0.98], [0.00, 0.02, 1.10]],
])


def _law(name, rig, mode="current", rcond=lsq.RCOND, seg=SEG):
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    ll, lr = rig.project_lines(v, w)
    return registry.get(name)(Target(v, w, ll, lr), rig, Gains(0.3, 0.3), {"interaction": mode, "rcond": rcond})


def _obs(v, w, rig, valid=None):
    ll, lr = rig.project_lines(v, w, on_degenerate="nan")
    rec = rig.reconstruct(ll, lr)
    ok = rec.valid if valid is None else valid
    return Observation(v=np.where(ok[..., None], rec.v, np.nan), w=np.where(ok[..., None], rec.w, np.nan), valid=ok,
                       conditioning=rec.conditioning, l_left=ll, l_right=lr)


def _moved(twists, seg=SEG):
    v, w = lines.from_points(seg[:, 0], seg[:, 1])
    Ti = se3.inverse(se3.exp(twists))
    return lines.transform(Ti[:, None, :3, :3], Ti[:, None, :3, 3], v[None], w[None])


def _stacked(law, obs):
    """The law's stacked matrix, task and row mask, through the per-step hooks without buffers."""
    s = law.current_features(obs)
    e = law.feature_error(s, law.s_star)
    mode = law.opts["interaction"]
    L = stacking.select(mode, None if mode == "desired" else law.current_interaction(obs, s), law.L_star)
    B = obs.valid.shape[0]
    L = np.broadcast_to(L, (B,) + L.shape[-4:])
    rows = np.broadcast_to(obs.valid[:, :, None, None], e.shape).reshape(B, -1)
    return stacking.stack(L), stacking.stack_task(e), rows


def _svd_reference(law, obs):
    """The law's command through the SVD rule of the code it replaced: x = L⁺e on the same matrices."""
    return lsq.pinv_svd(*_stacked(law, obs), law.opts["rcond"])


@pytest.mark.parametrize("mode", ["current", "desired", "mean"])
@pytest.mark.parametrize("name", LAWS)
def test_the_laws_command_is_the_svd_pseudo_inverse_and_its_singular_rule(name, mode):
    rng = np.random.default_rng(1)
    tws = 0.05 * rng.normal(size=(40, 6))
    v, w = _moved(tws)
    valid = np.ones((40, 3), bool)
    valid[::5, 1] = False  # two lines left: rank 6 for these laws, still solvable
    valid[::7, :2] = False  # one line left: singular
    law = _law(name, VERGED, mode)
    obs = _obs(v, w, VERGED, valid)
    out, _ = law.step(obs, {})
    x_ref, sing_ref = _svd_reference(law, obs)
    assert np.array_equal(out.singular, sing_ref) and not sing_ref[1::7].any()
    if mode != "mean":  # one line: rank 4 (½(L + L*) of one line may have rank 6)
        assert sing_ref[::7].all()
    gain = np.array([law.gains.translation] * 3 + [law.gains.rotation] * 3)
    ok = ~sing_ref
    np.testing.assert_allclose(out.twist[ok], -gain * x_ref[ok], rtol=0, atol=1e-11 * np.abs(x_ref).max())
    assert np.all(out.twist[~ok] == 0)


@pytest.mark.parametrize("name", LAWS)
def test_the_singular_stop_follows_the_svd_rule_on_configurations_straddling_rcond(name):
    """Two lines turned towards parallel: σ_min/σ_max of the stacked matrix sweeps through a large
    rcond, and the law stops exactly where the SVD rule says (the fast path certifies only far from it)."""
    angles = np.geomspace(1e-4, 0.5, 60)
    seg = []
    for a in angles:  # the second line turned by `a` (rad) away from parallel to the first
        p0, d = np.array([-0.06, 0.06, 1.0]), np.array([0.06, -0.13, 0.03])
        d2 = np.array([np.cos(a) * d[0] - np.sin(a) * d[2], d[1], np.sin(a) * d[0] + np.cos(a) * d[2]])
        q0 = p0 + np.array([0.05, 0.04, 0.05])
        seg.append(np.array([[p0, p0 + d], [q0, q0 + d2]]))
    v, w = _batch(seg)
    rng = np.random.default_rng(3)
    Ti = se3.inverse(se3.exp(0.02 * rng.normal(size=(angles.size, 6))))
    vm, wm = lines.transform(Ti[:, None, :3, :3], Ti[:, None, :3, 3], v, w)
    obs = _obs(vm, wm, THESIS)
    assert obs.valid.all()
    L, _, rows = _stacked(_law(name, THESIS, seg=seg[-1]), obs)
    sv = np.linalg.svd(np.where(rows[..., None], L, 0.0), compute_uv=False)
    ratio = sv[:, -1] / sv[:, 0]
    assert np.all(np.diff(np.log(ratio)) > -0.2)  # grows (roughly) with the angle
    for rcond in np.quantile(ratio, [0.3, 0.7]):
        law = _law(name, THESIS, rcond=float(rcond), seg=seg[-1])
        out, _ = law.step(obs, {})
        _, sing_ref = _svd_reference(law, obs)
        assert np.array_equal(out.singular, sing_ref)
        assert 0 < sing_ref.sum() < angles.size  # the sweep straddles the threshold


@pytest.mark.parametrize("name", LAWS)
def test_a_run_gives_the_same_bits_alone_in_a_batch_and_after_other_batch_sizes(name):
    rng = np.random.default_rng(7)
    v, w = _moved(0.05 * rng.normal(size=(12, 6)))
    obs = _obs(v, w, VERGED)
    fresh, _ = _law(name, VERGED).step(obs, {})
    law = _law(name, VERGED)
    for B in (12, 5, 1, 12):  # the engine's active subset shrinks: the scratch buffers are reused
        out, _ = law.step(Observation(v=obs.v[:B], w=obs.w[:B], valid=obs.valid[:B], conditioning=obs.conditioning[:B],
                                      l_left=obs.l_left[:B], l_right=obs.l_right[:B]), {})
        assert np.array_equal(out.twist, fresh.twist[:B]) and np.array_equal(out.task, fresh.task[:B])
        assert np.array_equal(out.task_norm, fresh.task_norm[:B])
    for i in range(12):
        one, _ = law.step(Observation(v=obs.v[i:i + 1], w=obs.w[i:i + 1], valid=obs.valid[i:i + 1],
                                      conditioning=obs.conditioning[i:i + 1], l_left=obs.l_left[i:i + 1],
                                      l_right=obs.l_right[i:i + 1]), {})
        assert np.array_equal(one.twist[0], fresh.twist[i])


@settings(max_examples=10)
@given(st.sampled_from(LAWS), st.sampled_from(["current", "mean"]))
def test_the_hooks_without_buffers_give_what_the_step_uses(name, mode):
    rng = np.random.default_rng(0)
    v, w = _moved(0.05 * rng.normal(size=(6, 6)))
    law = _law(name, VERGED, mode)
    obs = _obs(v, w, VERGED)
    ws = lsq.Workspace()
    B, n, k = 6, 3, law.k
    s = law.current_features(obs)
    s_ws = law.current_features(obs, out=ws.get("s", (k, 2, n, B)), work=ws)
    assert np.array_equal(s, s_ws)
    Lt = ws.get("Lt", (B, 6, n * 2 * k))
    L_ws = law.current_interaction(obs, s_ws, out=Lt.reshape(B, 6, n, 2, k).transpose(1, 4, 3, 2, 0), work=ws)
    assert np.array_equal(law.current_interaction(obs, s), L_ws)
