import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

from stereovs.errors import GeometryError
from stereovs.geometry import se3, so3
from tests.geometry.strategies import rotvecs, vec3


@given(rotvecs())
def test_exp_matches_scipy_and_log_inverts(r):
    R = so3.exp(r)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(so3.log(R), r, atol=1e-9)
    assert so3.is_rotation(R)


def test_exp_log_near_zero_and_pi():
    for r in ([1e-9, 0, 0], [0, 1e-6, -2e-6], [0, 0, 0]):
        R = so3.exp(r)
        np.testing.assert_allclose(so3.log(R), r, atol=1e-15)
    r = np.array([0.0, 0.0, np.pi - 1e-9])
    np.testing.assert_allclose(so3.log(so3.exp(r)), r, atol=1e-7)
    # exactly pi: either axis sign is a valid answer
    Rpi = so3.exp([np.pi, 0, 0])
    out = so3.log(Rpi)
    assert np.isclose(np.linalg.norm(out), np.pi)
    np.testing.assert_allclose(so3.exp(out), Rpi, atol=1e-12)


def test_batch_shapes():
    r = np.random.default_rng(0).normal(size=(4, 5, 3))
    R = so3.exp(r)
    assert R.shape == (4, 5, 3, 3)
    assert so3.log(R).shape == (4, 5, 3)
    np.testing.assert_allclose(so3.exp(so3.log(R)), R, atol=1e-12)


@given(vec3, vec3)
def test_skew_vee(a, b):
    np.testing.assert_allclose(so3.skew(a) @ b, np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(so3.vee(so3.skew(a)), a, atol=1e-15)


@given(rotvecs(), vec3, vec3)
def test_se3_exp_log_roundtrip(rv, V, Wdir):
    tw = np.concatenate([V, rv])
    T = se3.exp(tw)
    np.testing.assert_allclose(se3.log(T), tw, atol=1e-8)
    np.testing.assert_allclose(se3.inverse(T) @ T, np.eye(4), atol=1e-12)


def test_se3_exp_is_constant_screw_motion():
    """exp(τ) equals integrating the body-frame screw τ for unit time in many small steps."""
    tw = np.array([0.3, -0.2, 0.5, 0.4, 0.9, -0.7])
    T = np.eye(4)
    n = 20000
    for _ in range(n):
        T = T @ se3.exp(tw / n)  # each small step is near-identity
    np.testing.assert_allclose(T, se3.exp(tw), atol=1e-10)
    # and the first-order step agrees with the generator
    h = 1e-7
    G = (se3.exp(tw * h) - np.eye(4)) / h
    hat = np.zeros((4, 4))
    hat[:3, :3] = so3.skew(tw[3:])
    hat[:3, 3] = tw[:3]
    np.testing.assert_allclose(G, hat, atol=1e-6)


def test_adjoint_transforms_twists():
    rng = np.random.default_rng(3)
    T = se3.exp(rng.normal(size=6))
    tw = rng.normal(size=6)
    # T exp(τ) T⁻¹ = exp(Ad_T τ)
    np.testing.assert_allclose(T @ se3.exp(tw) @ se3.inverse(T), se3.exp(se3.adjoint(T) @ tw), atol=1e-10)


def test_bad_input_is_named():
    with pytest.raises(GeometryError, match="twist"):
        se3.exp(np.zeros(5))
    with pytest.raises(GeometryError, match="NaN"):
        so3.log(np.full((3, 3), np.nan))


@given(rotvecs(), vec3, vec3, vec3)
def test_times_exp_is_the_product_with_the_exponential(rv, t, V, W):
    T = se3.make(so3.exp(rv), t)
    tw = np.concatenate([V, W])
    np.testing.assert_allclose(se3.times_exp(T, tw), T @ se3.exp(tw), rtol=1e-12, atol=1e-12 * (1 + np.abs(t).max() + np.abs(V).max()))
    # and the entry-by-entry SE(3) exponential against scipy's matrix exponential of the twist matrix
    from scipy.linalg import expm

    X = np.zeros((4, 4))
    X[:3, :3] = so3.skew(W)
    X[:3, 3] = V
    np.testing.assert_allclose(se3.exp(tw), expm(X), rtol=1e-9, atol=1e-9 * (1 + np.abs(V).max()))
