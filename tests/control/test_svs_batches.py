"""The SVS laws on mixed batches (issue 16's shortcuts: masks skipped when every line is ok, one C
when every run is in one phase, the stall test on the runs still turning, one Gram matrix for the
truncation rule and the solve): each run gets the bits it gets alone, and the commands are the
least-squares solutions of the interaction matrices (numpy.linalg.lstsq)."""

import numpy as np
import pytest

from stereovs.control.base import Gains, Observation, Target
from stereovs.control.svs_decoupled import SVSDecoupled
from stereovs.control.svs_sequential import SVSSequential, measured_state, reference_rows, stack
from stereovs.features import svs_state as svs
from stereovs.geometry import plucker as lines
from stereovs.geometry import se3, so3
from stereovs.geometry.stereo import StereoRig

RIG = StereoRig.thesis()
P = np.array([[-0.06, 0.06, 1.0], [0.0, -0.07, 1.03], [0.06, 0.05, 0.98], [0.0, 0.02, 1.1], [0.05, -0.04, 1.05]])
V0, W0 = lines.from_points(P[:4], P[1:])


def _target() -> Target:
    ll, lr = RIG.project_lines(V0, W0)
    return Target(V0, W0, ll, lr)


def _batch(B: int, seed: int, invalid: bool = True) -> Observation:
    """B views of the four lines from random poses near the goal; with ``invalid`` a few runs have a
    line not valid (or not finite)."""
    rng = np.random.default_rng(seed)
    vs, ws = [], []
    for _ in range(B):
        T = se3.inverse(se3.make(so3.from_rotvec_deg(rng.uniform(-8, 8, 3)), rng.uniform(-0.05, 0.05, 3)))
        v, w = lines.transform(T[:3, :3], T[:3, 3], V0, W0)
        vs.append(v)
        ws.append(w)
    v, w = np.array(vs), np.array(ws)
    ll, lr = RIG.project_lines(v, w, on_degenerate="nan")
    valid = np.ones(v.shape[:2], bool)
    if invalid:
        valid[1, 2] = False
        valid[4, 0] = False
        ll[6, 3] = np.nan  # not finite: no state vector
    return Observation(v, w, valid, np.ones(valid.shape), ll, lr)


def _run(obs: Observation, i: int) -> Observation:
    return Observation(*(np.asarray(getattr(obs, f))[i:i + 1] for f in ("v", "w", "valid", "conditioning", "l_left", "l_right")))


def _same(a, b):
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.signbit(a), np.signbit(b))


def _same_output(out, one, i):
    for f in ("twist", "task", "task_norm", "rotation_task_norm", "translation_task_norm", "singular"):
        _same(np.asarray(getattr(out, f))[i:i + 1], np.asarray(getattr(one, f)))


@pytest.mark.parametrize("opts", [{}, {"mask_conditioning": 0.2}, {"orientation": "thesis"}])
def test_sequential_runs_have_their_own_bits_in_a_mixed_batch(opts):
    law = SVSSequential(_target(), RIG, Gains(), {"switch_patience": 3, **opts})
    B = 10
    obs = _batch(B, 1)  # the same view at every step: the stall test switches every run once its window is full
    state = law.initial_state(B)
    mixed = stalled = False
    for it in range(8):  # phases mixed from the third step: both C at once
        if it == 2:
            state = dict(state, phase=np.where(np.arange(B) % 3 == 0, 1, state["phase"]))
        out, new = law.step(obs, state)
        mixed |= bool((new["phase"] == 1).any() and (new["phase"] == 0).any())
        stalled |= bool(np.all(new["phase"] == 1) and (state["phase"] == 0).any())
        for i in (0, 1, 3, 4, 6, 9):
            one, st1 = law.step(_run(obs, i), {k: v[i:i + 1] for k, v in state.items()})
            _same_output(out, one, i)
            for k in new:
                _same(new[k][i:i + 1], st1[k])
        state = new
    assert mixed and (stalled or bool(opts))
    assert np.isnan(out.task[6, 9:12]).all() and np.isnan(out.task[1, 6:9]).all()
    if "mask_conditioning" in opts:  # lines masked near the baseline-singular configuration: NaN tasks
        assert np.isnan(out.task[0]).any()
    else:
        assert np.isfinite(out.task[0]).all()


def test_sequential_window_state_is_the_last_values(monkeypatch):
    """The window kept in the state (logs, rises, consecutive finite values) is what the last 2P
    values of ‖e_Ω‖ give, recomputed from the history (a non-finite ‖e_Ω‖ on one run included,
    injected: the masks keep the law's own ‖e_Ω‖ finite)."""
    from stereovs.control import svs_sequential

    calls = {"n": 0, "inject": False}
    real = svs_sequential.norms

    def norms(e):  # the first call of a step is ‖e_Ω‖
        out = real(e)
        if calls["inject"] and calls["n"] % 2 == 0:
            out[2] = np.nan
        calls["n"] += 1
        return out

    monkeypatch.setattr(svs_sequential, "norms", norms)
    P = 2
    law = SVSSequential(_target(), RIG, Gains(), {"switch_patience": P})
    B = 6
    state = law.initial_state(B)
    hist = []
    for k in range(7):
        obs = _batch(B, 10 + k, invalid=False)
        calls["inject"] = k == 3
        out, state = law.step(obs, state)
        hist.append(out.rotation_task_norm.copy())
        h = np.array(hist).T  # (B, k + 1)
        win = np.concatenate([np.full((B, 2 * P), np.nan), h], axis=1)[:, -2 * P:]
        with np.errstate(divide="ignore", invalid="ignore"):
            np.testing.assert_array_equal(state["recent_log"], np.log(np.maximum(win, 1e-300)))
            np.testing.assert_array_equal(state["rises"], np.diff(win, axis=1) > 0)
        fin = np.isfinite(np.concatenate([np.zeros((B, 1)) * np.nan, h], axis=1))
        trailing = np.array([len(r) - 1 - np.flatnonzero(~r).max() for r in fin])  # consecutive finite values at the end
        np.testing.assert_array_equal(state["finite"], np.minimum(trailing, 2 * P))
        np.testing.assert_array_equal(state["last"], h[:, -1])
    assert np.isnan(hist[3][2]) and state["finite"][2] == 3 and state["finite"][0] == 2 * P


def test_sequential_commands_are_the_least_squares_solutions():
    """Ω = −λ H_Ω⁺ e_Ω in the rotation phase, V = −λ H_V⁺ e_V in the translation phase, with the
    interaction matrices of eq. 4.11–4.12 and numpy.linalg.lstsq, on a batch with both phases."""
    law = SVSSequential(_target(), RIG, Gains(translation=0.3, rotation=0.2), {})
    B = 8
    obs = _batch(B, 3, invalid=False)
    state = dict(law.initial_state(B), phase=np.where(np.arange(B) < 4, 0, 1))
    out, _ = law.step(obs, state)
    so, sv, ok, v = measured_state(obs, law.geom, law.s_omega_des)
    for i in range(B):
        if i < 4:
            H = stack(svs.rotation_interaction(so[i:i + 1], law.geom), ok[i:i + 1])[0]
            x = np.linalg.lstsq(H, (so[i] - law.s_omega_des).ravel(), rcond=None)[0]
            np.testing.assert_allclose(out.twist[i, 3:], -0.2 * x, rtol=1e-8, atol=1e-14)
            assert np.all(out.twist[i, :3] == 0)
        else:
            H = stack(svs.translation_interaction(so[i:i + 1], law.geom), ok[i:i + 1])[0]
            x = np.linalg.lstsq(H, (sv[i] - law.s_v_des).ravel(), rcond=None)[0]
            np.testing.assert_allclose(out.twist[i, :3], -0.3 * x, rtol=1e-8, atol=1e-14)
            assert np.all(out.twist[i, 3:] == 0)


def test_measured_state_with_the_reference_products_given():
    law = SVSSequential(_target(), RIG, Gains(), {})
    obs = _batch(9, 4)
    a = measured_state(obs, law.geom, law.s_omega_des, 0.1, return_masked=True)
    b = measured_state(obs, law.geom, law.s_omega_des, 0.1, return_masked=True,
                       ref_rows=reference_rows(law.s_omega_des, law.geom))
    for x, y in zip(a, b):
        _same(x, y)
    # v = m M_r⁻¹ s_Ω (eq. 4.9): the reconstructed directions, oriented like the target's
    so, sv, ok, v, _ = a
    vv, _ = svs.lines_from_state(so, sv, law.geom)
    np.testing.assert_allclose(v[ok], vv[ok], rtol=1e-12, atol=1e-15)
    vref, _ = svs.lines_from_state(law.s_omega_des, law.s_v_des, law.geom)
    assert np.all(np.sum(v[ok] * np.broadcast_to(vref, v.shape)[ok], -1) > 0)


@pytest.mark.parametrize("opts", [{}, {"mask_conditioning": 0.2}, {"truncate_below": 0.0}])
def test_decoupled_runs_have_their_own_bits_in_a_mixed_batch(opts):
    law = SVSDecoupled(_target(), RIG, Gains(), opts)
    obs = _batch(10, 5)
    out, _ = law.step(obs, {})
    for i in range(10):
        one, _ = law.step(_run(obs, i), {})
        _same_output(out, one, i)


def test_decoupled_translation_is_the_least_squares_solution():
    """V = −λ H⁺ e with H = [−u_iᵀ] and e = ½(d² − d*²) (numpy.linalg.lstsq: full rank, no truncation)."""
    law = SVSDecoupled(_target(), RIG, Gains(translation=0.25), {})
    obs = _batch(6, 6, invalid=False)
    out, _ = law.step(obs, {})
    so, sv, ok, v = measured_state(obs, law.geom, law.s_omega_des)
    H = svs.distance_interaction(so, sv, law.geom, v=v)
    e = svs.half_squared_distance(sv, law.geom) - law.s_des
    for i in range(6):
        x = np.linalg.lstsq(H[i], e[i], rcond=None)[0]
        np.testing.assert_allclose(out.twist[i, :3], -0.25 * x, rtol=1e-8, atol=1e-14)
