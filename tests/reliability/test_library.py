"""Library validation at the right depth: pose from parallel or nearly parallel lines, the
Gauss-Newton refinement on Plücker residuals (its Jacobian against finite differences, its
result against the ground-truth pose), rotations refused or accepted by `transform`."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, strategies as st

from stereovs.errors import GeometryError, PoseError
from stereovs.geometry import plucker, pose, so3

from tests.geometry.strategies import rotvecs
from tests.reliability.catalogue import near_parallel_error


def _lines(rng, n, directions=None):
    d = rng.normal(size=(n, 3)) if directions is None else np.asarray(directions, float)
    return plucker.from_point_direction(rng.normal(size=(n, 3)) * 0.3, d)


def test_parallel_reference_lines_always_raise():
    """300 trials: parallel reference lines with non-parallel current lines (inconsistent data:
    the translation solve has a singular matrix) — a PoseError each time, never a translation."""
    rng = np.random.default_rng(1)
    for _ in range(300):
        d = rng.normal(size=3)
        v_ref, w_ref = _lines(rng, 3, [d, d, -d])
        v_cur, w_cur = _lines(rng, 3)
        with pytest.raises(PoseError, match="non-parallel"):
            pose.from_lines(v_ref, w_ref, v_cur, w_cur)
        est = pose.estimate(v_ref, w_ref, v_cur, w_cur)
        assert not est.valid and np.all(est.t == 0.0)


@pytest.mark.parametrize("spread", [1.6e-6, 1e-5, 1e-4, 1e-3])
def test_nearly_parallel_lines_give_the_true_pose(spread):
    """Noise-free lines whose directions span `spread` rad: translation within 1e-6 m of the
    ground truth (the direction fit alone was 37 m off at 1.6e-6 rad)."""
    errs = [near_parallel_error(spread, seed) for seed in range(20)]
    assert max(errs) < 1e-6, errs


@given(rv=rotvecs(), t=st.tuples(*[st.floats(-1, 1)] * 3), seed=st.integers(0, 2 ** 16), step=st.sampled_from([1e-6, 1e-7]))
def test_residual_jacobian_matches_finite_differences(rv, t, seed, step):
    rng = np.random.default_rng(seed)
    v_ref, w_ref = _lines(rng, 3)
    v_cur, w_cur = _lines(rng, 3)
    R, t = so3.exp(rv), np.asarray(t)
    r0, J = pose.residual_jacobian(v_ref, w_ref, v_cur, w_cur, R, t)
    for k in range(6):
        e = np.zeros(6)
        e[k] = step
        rp, _ = pose.residual_jacobian(v_ref, w_ref, v_cur, w_cur, so3.exp(e[:3]) @ R, t + e[3:])
        rm, _ = pose.residual_jacobian(v_ref, w_ref, v_cur, w_cur, so3.exp(-e[:3]) @ R, t - e[3:])
        fd = (rp - rm) / (2 * step)
        np.testing.assert_allclose(J[..., k], fd, atol=1e-6 * (1 + np.abs(fd).max()))


@given(rv=rotvecs(max_angle=2.5), t=st.tuples(*[st.floats(-1, 1)] * 3), seed=st.integers(0, 2 ** 16))
def test_refine_reaches_the_ground_truth(rv, t, seed):
    """From a start 0.1 rad and 5 cm off, Gauss-Newton on noise-free lines ends at the true pose
    (batch of two problems, one per row)."""
    rng = np.random.default_rng(seed)
    R, t = so3.exp(rv), np.asarray(t)
    v_ref, w_ref = _lines(rng, 4)
    v_cur, w_cur = plucker.inverse_transform(R, t, v_ref, w_ref)
    R0 = so3.exp(rng.normal(size=3) * 0.06) @ R
    t0 = t + rng.normal(size=3) * 0.03
    stack = lambda a: np.stack([a, a])  # noqa: E731
    R1, t1, cond = pose.refine(stack(v_ref), stack(w_ref), stack(v_cur), stack(w_cur), stack(R0), stack(t0))
    assert np.all(cond > 1e-3)
    np.testing.assert_allclose(R1, stack(R), atol=1e-9)
    np.testing.assert_allclose(t1, stack(t), atol=1e-9)


@given(rv=rotvecs(), scale=st.floats(1.01, 3.0))
def test_transform_takes_rotations_only(rv, scale):
    R = so3.exp(rv)
    v, w = plucker.from_points([[0, 0, 1.0]], [[0.1, 0.2, 1.1]])
    v2, w2 = plucker.transform(R, [0.1, 0, 0], v, w)
    np.testing.assert_allclose(plucker.inverse_transform(R, [0.1, 0, 0], v2, w2), (v, w), atol=1e-12)
    with pytest.raises(GeometryError, match="not rotations"):
        plucker.transform(R * scale, [0.1, 0, 0], v, w)
    with pytest.raises(GeometryError, match="not rotations"):
        plucker.transform(R @ np.diag([1.0, 1.0, -1.0]), [0.1, 0, 0], v, w)
