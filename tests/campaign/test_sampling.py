"""Start poses: acceptance ratio, every accepted start visible and reconstructable (checked
independently with the cameras), angle/axis/translation distributions, independence of the
batching."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from stereovs.campaign import runner, sampling, spec
from stereovs.campaign.spec import StartSpec
from stereovs.errors import ConfigError
from stereovs.geometry import se3, so3

from .helpers import small


def _case(**start):
    c = small(laws=["pbvs-euclidean"], start={"rotation_deg": [0.0, 60.0], "translation_m": [0.0, 0.2], **start})
    case = c.cases[0]
    return c, case, case.scenario()


def _independent_visible(sc, T_rig_obj, min_cond):
    """Every end point in front of and inside both true cameras, and the two interpretation
    planes of every line far from parallel: computed point by point, without measure.visibility."""
    seg = sc.object.segments
    ok = np.ones(len(T_rig_obj), bool)
    for b, T in enumerate(T_rig_obj):
        X = seg @ T[:3, :3].T + T[:3, 3]  # (n, 2, 3) rig frame
        normals = []
        for cam in sc.rig.cameras:
            Xc = X @ cam.R.T + cam.t
            if np.any(Xc[..., 2] <= sc.stop.min_depth_m):
                ok[b] = False
                break
            uv = Xc[..., :2] / Xc[..., 2:] * np.diag(cam.K)[:2] + cam.K[:2, 2]
            m = sc.stop.image_margin_px
            if np.any(uv[..., 0] < -0.5 + m) or np.any(uv[..., 0] > cam.width - 0.5 - m) or np.any(uv[..., 1] < -0.5 + m) or np.any(uv[..., 1] > cam.height - 0.5 - m):
                ok[b] = False
                break
            c = cam.center
            normals.append(np.cross(X[:, 0] - c, X[:, 1] - c))  # interpretation plane normals (rig frame)
        if ok[b]:
            nl, nr = normals
            sine = np.linalg.norm(np.cross(nl, nr), axis=-1) / (np.linalg.norm(nl, axis=-1) * np.linalg.norm(nr, axis=-1))
            ok[b] = bool(np.all(sine > min_cond))
    return ok


def test_every_accepted_start_is_visible_and_reconstructable():
    c, case, sc = _case()
    st = sampling.sample_starts(sc, c.start, case.rotation_center_m, c.seed, np.arange(300))
    assert st.found.all()
    assert _independent_visible(sc, st.T_rig_obj_initial, c.start.min_conditioning).all()


def test_rejected_candidates_are_invisible_and_the_ratio_counts_them():
    c, case, sc = _case()
    ids = np.arange(200)
    st = sampling.sample_starts(sc, c.start, case.rotation_center_m, c.seed, ids)
    assert 0.05 < st.acceptance_ratio < 0.95  # these ranges reject a good part of the candidates
    assert st.acceptance_ratio == pytest.approx(st.found.sum() / st.attempts.sum())
    keys = sampling.start_keys(c.seed, ids)
    rejected = []
    for i in np.flatnonzero(st.attempts > 1)[:15]:
        for a in range(st.attempts[i]):
            ang, ax, d, t = sampling.draw_offsets(c.start, keys[i:i + 1], a)
            T = sampling.start_poses(sc.T_rig_obj_desired, case.rotation_center_m, ang, ax, t)
            vis = _independent_visible(sc, T, c.start.min_conditioning)[0]
            assert vis == (a == st.attempts[i] - 1)  # only the last candidate was accepted
            if a == st.attempts[i] - 1:
                np.testing.assert_allclose(T[0], st.T_rig_obj_initial[i], atol=1e-12)
            else:
                rejected.append(a)
    assert rejected


def test_the_start_is_the_sampled_displacement():
    # rotation about the rig origin: initial errors are exactly (θ, |t|), as the engine measures them
    c, case, sc = _case(rotation_center="rig", rotation_deg=[0.0, 8.0], translation_m=[0.0, 0.1])
    cols = runner.run_chunk(c, "pbvs-euclidean", 0, 20)
    ok = cols["outcome"] != "no_start"
    assert ok.sum() >= 10
    np.testing.assert_allclose(cols["initial_rotation_error_deg"][ok], cols["start_rotation_deg"][ok], atol=1e-9)
    np.testing.assert_allclose(cols["initial_translation_error_m"][ok], cols["start_translation_m"][ok], atol=1e-12)
    # about the object: the object centroid stays where it was in the rig frame up to t
    c, case, sc = _case(translation_m=[0.0, 0.0])
    st = sampling.sample_starts(sc, c.start, case.rotation_center_m, 0, np.arange(20))
    cen = np.asarray(case.rotation_center_m)
    T_des_cur = sc.T_rig_obj_desired @ se3.inverse(st.T_rig_obj_initial)
    p = T_des_cur[:, :3, 3]
    R = T_des_cur[:, :3, :3]
    np.testing.assert_allclose(np.einsum("bji,bj->bi", R, cen - p), np.broadcast_to(cen, (20, 3)), atol=1e-12)
    np.testing.assert_allclose(np.degrees(so3.angle(R)), st.rotation_deg, atol=1e-9)


def _draws(start: StartSpec, n=4000, seed=1):
    return sampling.draw_offsets(start, sampling.start_keys(seed, np.arange(n)), 0)


def test_uniform_angle_distribution_and_range():
    ang, ax, d, t = _draws(StartSpec(rotation_deg=(10.0, 50.0), translation_m=(0.05, 0.2)))
    assert ang.min() >= 10.0 and ang.max() <= 50.0
    assert sps.kstest((ang - 10.0) / 40.0, "uniform").pvalue > 1e-3
    assert d.min() >= 0.05 and d.max() <= 0.2
    assert sps.kstest((d - 0.05) / 0.15, "uniform").pvalue > 1e-3
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), d, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ax, axis=1), 1.0, rtol=1e-12)
    assert np.all(np.abs(ax.mean(axis=0)) < 0.05)  # uniform on the sphere: mean ≈ 0
    assert np.all(np.abs((ax**2).mean(axis=0) - 1 / 3) < 0.03)


def test_haar_angle_distribution():
    ang, *_ = _draws(StartSpec(rotation_deg=(0.0, 120.0), angle_distribution="haar"))
    b = np.radians(120.0)
    cdf = lambda x: (np.radians(x) - np.sin(np.radians(x))) / (b - np.sin(b))
    assert ang.max() <= 120.0
    assert sps.kstest(ang, cdf).pvalue > 1e-3
    assert sps.kstest((ang / 120.0), "uniform").pvalue < 1e-6  # and not uniform


def test_volume_translation_distribution():
    _, _, d, _ = _draws(StartSpec(translation_m=(0.1, 0.3), translation_distribution="volume"))
    cdf = lambda r: (r**3 - 0.1**3) / (0.3**3 - 0.1**3)
    assert sps.kstest(d, cdf).pvalue > 1e-3


def test_axis_modes_and_weights():
    _, ax, _, _ = _draws(StartSpec(axis="optical"), n=500)
    assert np.all(np.abs(ax[:, 2]) == 1.0) and np.all(ax[:, :2] == 0) and 0.3 < np.mean(ax[:, 2] > 0) < 0.7
    _, ax, _, _ = _draws(StartSpec(axis="image_plane"), n=500)
    assert np.all(ax[:, 2] == 0) and np.allclose(np.linalg.norm(ax, axis=1), 1.0)
    _, ax, _, _ = _draws(StartSpec(axis=(0.0, 2.0, 0.0)), n=10)
    assert np.allclose(ax, [0, 1, 0])
    _, _, d, t = _draws(StartSpec(translation_weights=(1.0, 1.0, 0.0), translation_m=(0.1, 0.1)), n=500)
    assert np.all(t[:, 2] == 0) and np.allclose(np.linalg.norm(t, axis=1), 0.1)


def test_starts_do_not_depend_on_the_batch_and_differ_with_the_seed():
    c, case, sc = _case()
    full = sampling.sample_starts(sc, c.start, case.rotation_center_m, 5, np.arange(40))
    part = sampling.sample_starts(sc, c.start, case.rotation_center_m, 5, np.arange(25, 31))
    np.testing.assert_array_equal(full.T_rig_obj_initial[25:31], part.T_rig_obj_initial)
    np.testing.assert_array_equal(full.attempts[25:31], part.attempts)
    other = sampling.sample_starts(sc, c.start, case.rotation_center_m, 6, np.arange(40))
    assert not np.allclose(other.rotation_deg, full.rotation_deg)


def test_hopeless_ranges_are_refused_and_exhausted_runs_are_not_simulated():
    c = small(laws=["pbvs-euclidean"], start={"rotation_deg": [70.0, 90.0], "rotation_center": "rig", "axis": "image_plane", "max_attempts": 3})
    with pytest.raises(ConfigError, match="no start pose"):
        runner.check_starts(c)
    cols = runner.run_chunk(c, "pbvs-euclidean", 0, 5)
    assert np.all(cols["outcome"] == "no_start") and np.all(cols["attempts"] == 3) and np.all(cols["iterations"] == 0)
    assert spec.StartSpec().max_attempts >= 100
