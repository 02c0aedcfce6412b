import numpy as np
import pytest
from hypothesis import given

from stereovs.geometry import plucker as lines
from stereovs.errors import GeometryError
from stereovs.geometry import se3, so3
from tests.geometry.strategies import rotvecs, vec3


def _line(p, q):
    return lines.from_points(p, q)


@given(vec3, vec3)
def test_from_points_is_valid_and_contains_points(p, q):
    if np.linalg.norm(q - p) < 1e-3:
        return
    v, w = _line(p, q)
    assert lines.is_valid(v, w)
    # both points satisfy w = P × v
    np.testing.assert_allclose(np.cross(p, v), w, atol=1e-12)
    np.testing.assert_allclose(np.cross(q, v), w, atol=1e-12)
    # |w| is the distance of the line to the origin (brute force over the line)
    s = np.linspace(-10, 10, 200001)
    pts = p + s[:, None] * v
    assert np.linalg.norm(w) <= np.min(np.linalg.norm(pts, axis=1)) + 1e-6


@given(rotvecs(), vec3, vec3, vec3)
def test_transform_agrees_with_transforming_points(rv, t, p, q):
    if np.linalg.norm(q - p) < 1e-3:
        return
    R = so3.exp(rv)
    v, w = _line(p, q)
    v2, w2 = lines.transform(R, t, v, w)
    v3, w3 = _line(R @ p + t, R @ q + t)
    np.testing.assert_allclose(v2, v3, atol=1e-9)
    np.testing.assert_allclose(w2, w3, atol=1e-9)
    v4, w4 = lines.inverse_transform(R, t, v2, w2)
    np.testing.assert_allclose(v4, v, atol=1e-12)
    np.testing.assert_allclose(w4, w, atol=1e-12)


@given(rotvecs(), vec3, rotvecs(), vec3, vec3, vec3)
def test_frame_changes_compose(r1, t1, r2, t2, p, q):
    if np.linalg.norm(q - p) < 1e-3:
        return
    v, w = _line(p, q)
    T1, T2 = se3.make(so3.exp(r1), t1), se3.make(so3.exp(r2), t2)
    a = lines.transform(*se3.split(T2), *lines.transform(*se3.split(T1), v, w))
    b = lines.transform(*se3.split(T2 @ T1), v, w)
    np.testing.assert_allclose(a[0], b[0], atol=1e-9)
    np.testing.assert_allclose(a[1], b[1], atol=1e-9)


def test_plucker_matrix_from_points_and_dual():
    p, q = np.array([0.1, 0.2, 1.0]), np.array([-0.3, 0.5, 1.4])
    v, w = _line(q, p)  # direction q → p ... M Nᵀ − N Mᵀ gives v = M − N
    M, N = np.append(p, 1), np.append(q, 1)
    L = np.outer(M, N) - np.outer(N, M)
    Lv = lines.plucker_matrix(v, w)
    k = L[0, 3] / Lv[0, 3]
    np.testing.assert_allclose(L, k * Lv, atol=1e-12)
    np.testing.assert_allclose(Lv @ lines.dual_plucker_matrix(v, w), 0, atol=1e-12)
    assert np.linalg.matrix_rank(Lv) == 2
    # eigenvalues ±iμ, 0, 0 with μ² = |v|² + |w|²
    ev = np.sort(np.abs(np.linalg.eigvals(Lv)))
    np.testing.assert_allclose(ev[-1], np.sqrt(1 + w @ w), rtol=1e-10)


def test_from_planes():
    # line x = 0.2, z = 1 (along y): planes x − 0.2 = 0 and z − 1 = 0
    v, w = lines.from_planes([1, 0, 0, -0.2], [0, 0, 1, -1.0])
    v2, w2 = _line([0.2, 0, 1], [0.2, 1, 1])
    s = np.sign(v @ v2)
    np.testing.assert_allclose(v, s * v2, atol=1e-12)
    np.testing.assert_allclose(w, s * w2, atol=1e-12)
    with pytest.raises(GeometryError, match="parallel planes"):
        lines.from_planes([1, 0, 0, 0], [2, 0, 0, 1])


def test_binormalize():
    v, w = _line([0, 1, 2], [1, 1, 2])
    v1, wn, d = lines.binormalize(v, w)
    np.testing.assert_allclose(d, np.sqrt(5))
    np.testing.assert_allclose(np.linalg.norm(wn), 1)
    v0, w0 = _line([0, 0, 0], [1, 0, 0])
    assert lines.binormalize(v0, w0)[2] == 0


@given(vec3, vec3, vec3, vec3)
def test_closest_points_against_brute_force(p1, q1, p2, q2):
    if min(np.linalg.norm(q1 - p1), np.linalg.norm(q2 - p2)) < 0.1:
        return
    v1, w1 = _line(p1, q1)
    v2, w2 = _line(p2, q2)
    m1, m2, d, par = lines.closest_points(v1, w1, v2, w2)
    # the points are on their lines
    np.testing.assert_allclose(np.cross(m1, v1), w1, atol=1e-8)
    np.testing.assert_allclose(np.cross(m2, v2), w2, atol=1e-8)
    if not par:
        # the joining segment is perpendicular to both lines
        assert abs((m1 - m2) @ v1) < 1e-7 and abs((m1 - m2) @ v2) < 1e-7
    # distance formula for skew lines |(p2 − p1)·(v1×v2)|/|v1×v2|
    c = np.cross(v1, v2)
    if np.linalg.norm(c) > 1e-3:
        np.testing.assert_allclose(d, abs((p2 - p1) @ c) / np.linalg.norm(c), atol=1e-8)


def test_closest_points_parallel_case():
    v1, w1 = _line([0, 0, 1], [1, 0, 1])
    v2, w2 = _line([0, 0.3, 1], [2, 0.3, 1])
    m1, m2, d, par = lines.closest_points(v1, w1, v2, w2)
    assert par
    np.testing.assert_allclose(d, 0.3, atol=1e-12)
    np.testing.assert_allclose(m2 - m1, [0, 0.3, 0], atol=1e-12)
    with pytest.raises(GeometryError, match="parallel"):
        lines.virtual_third_line(v1, w1, v2, w2)


def test_virtual_third_line():
    v1, w1 = _line([0, 0, 1], [1, 0, 1])          # along x at z = 1
    v2, w2 = _line([0, 0, 1.5], [0, 1, 1.5])      # along y at z = 1.5
    v3, w3 = lines.virtual_third_line(v1, w1, v2, w2)
    np.testing.assert_allclose(abs(v3 @ [0, 0, 1]), 1, atol=1e-12)
    np.testing.assert_allclose(np.cross([0, 0, 1], v3), w3, atol=1e-12)
    # intersecting lines: v3 = v1 × v2
    v4, w4 = lines.virtual_third_line(v1, w1, *_line([0, 0, 1], [0, 1, 1]))
    np.testing.assert_allclose(v4, [0, 0, 1], atol=1e-12)


def test_batch_broadcasting():
    rng = np.random.default_rng(0)
    p, q = rng.normal(size=(7, 4, 3)), rng.normal(size=(7, 4, 3))
    v, w = _line(p, q)
    R = so3.exp(rng.normal(size=(7, 1, 3)))
    t = rng.normal(size=(7, 1, 3))
    v2, w2 = lines.transform(R, t, v, w)
    assert v2.shape == (7, 4, 3)
    i, j = 3, 2
    a = lines.transform(R[i, 0], t[i, 0], v[i, j], w[i, j])
    np.testing.assert_allclose(v2[i, j], a[0], atol=1e-12)
    np.testing.assert_allclose(w2[i, j], a[1], atol=1e-12)


@pytest.mark.parametrize(
    "p,q,msg",
    [
        ([0, 0, 1], [0, 0, 1], "zero length"),
        ([0, np.nan, 1], [0, 0, 1], "NaN"),
        ([0, np.inf, 1], [0, 0, 1], "NaN or infinite"),
        ([0, 0], [0, 0, 1], "expected shape"),
        ("abc", [0, 0, 1], "cannot be read"),
    ],
)
def test_bad_points_give_named_errors(p, q, msg):
    with pytest.raises(GeometryError, match=msg):
        lines.from_points(p, q)


def test_closest_feet_has_the_bits_of_closest_points_and_checks_its_input():
    plucker = lines
    rng = np.random.default_rng(3)
    v1, w1 = plucker.from_point_direction(rng.normal(size=(40, 3)), rng.normal(size=(40, 3)))
    v2, w2 = plucker.from_point_direction(rng.normal(size=(40, 3)), rng.normal(size=(40, 3)))
    v2[::7], w2[::7] = v1[::7], w1[::7] + 0.1 * np.cross(v1[::7], [0.0, 0.0, 1.0])  # some parallel pairs
    m1, m2, _, par = plucker.closest_points(v1, w1, v2, w2)
    for checked in (True, False):
        f1, f2, fpar = plucker.closest_feet(v1, w1, v2, w2, checked=checked)
        np.testing.assert_array_equal(f1, m1)
        np.testing.assert_array_equal(f2, m2)
        np.testing.assert_array_equal(fpar, par)
    b1, b2, _ = plucker.closest_feet(v1[0], w1[0], v2, w2)  # one line against many: broadcast when checked
    np.testing.assert_array_equal(b1, plucker.closest_points(v1[0], w1[0], v2, w2)[0])
    with pytest.raises(GeometryError, match="closest_feet"):
        plucker.closest_feet(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
