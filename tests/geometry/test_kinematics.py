"""Finite-difference checks of the line kinematics in the ViSP velocity convention."""

import numpy as np
from hypothesis import given

from stereovs.geometry import plucker as lines
from stereovs.geometry import kinematics, se3
from tests.geometry.strategies import vec3


def _moved(v, w, twist, h):
    """Line coordinates in the rig frame after the rig moved by exp(h τ) (body frame)."""
    T = se3.exp(h * twist)  # T_old_new
    Ti = se3.inverse(T)
    return lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)


@given(vec3, vec3, vec3, vec3)
def test_line_rates_match_finite_differences(p, q, V, W):
    if np.linalg.norm(q - p) < 1e-2:
        return
    v, w = lines.from_points(p, q)
    tw = np.concatenate([V, W])
    h = 1e-6
    vp, wp = _moved(v, w, tw, h)
    vm, wm = _moved(v, w, tw, -h)
    vd, wd = kinematics.line_rates(v, w, tw)
    np.testing.assert_allclose((vp - vm) / (2 * h), vd, atol=1e-7)
    np.testing.assert_allclose((wp - wm) / (2 * h), wd, atol=1e-7)
    L = kinematics.plucker_interaction(v, w)
    np.testing.assert_allclose(L @ tw, np.concatenate([vd, wd]), atol=1e-12)


@given(vec3, vec3, vec3, vec3)
def test_distance_rates(p, q, V, W):
    if np.linalg.norm(q - p) < 1e-2:
        return
    v, w = lines.from_points(p, q)
    if np.linalg.norm(w) < 1e-2:
        return
    tw = np.concatenate([V, W])
    h = 1e-6
    _, wp = _moved(v, w, tw, h)
    _, wm = _moved(v, w, tw, -h)
    dd = (np.linalg.norm(wp) - np.linalg.norm(wm)) / (2 * h)
    np.testing.assert_allclose(dd, kinematics.distance_rate_row(v, w) @ V, atol=1e-6)
    dh = (0.5 * wp @ wp - 0.5 * wm @ wm) / (2 * h)
    np.testing.assert_allclose(dh, kinematics.half_squared_distance_rate_row(v, w) @ V, atol=1e-6)


def test_thesis_sign_is_the_opposite():
    """The printed eq. 2.5 (v̇ = Ω × v) has the opposite sign of the measured motion."""
    v, w = lines.from_points([0, 0, 1], [0, 1, 1])
    tw = np.array([0, 0, 0, 0.0, 0.0, 1.0])
    h = 1e-6
    vp, _ = _moved(v, w, tw, h)
    vm, _ = _moved(v, w, tw, -h)
    fd = (vp - vm) / (2 * h)
    np.testing.assert_allclose(fd, -np.cross(tw[3:], v), atol=1e-8)
    assert np.linalg.norm(fd - np.cross(tw[3:], v)) > 1.0
