"""Line features of §4.1: finite-difference checks of every interaction matrix, conversions, degeneracies.

Finite differences move the rig by ``exp(h τ)`` (body-frame screw, ``docs/conventions.md``),
re-project the static lines with ``Camera.project_lines`` and difference the features.
"""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stereovs.geometry import plucker as lines
from stereovs.errors import GeometryError
from stereovs.features import line_plucker, line_rho_theta, line_stereo, stacking
from stereovs.features import line_rho_theta_interaction, plane_through_line
from stereovs.geometry import se3, so3
from stereovs.geometry.camera import Camera, intrinsics
from stereovs.geometry.stereo import StereoRig
from tests.geometry.strategies import segments_in_front, vec3

THESIS = StereoRig.thesis()


def _verged_rig() -> StereoRig:
    """Cameras rotated towards each other, off-axis and with different intrinsics: R ≠ I, t not along x."""
    out = []
    for sgn, K in ((1, intrinsics(1150.0, 1180.0, 310.0, 190.0)), (-1, intrinsics(1230.0, 1210.0, 290.0, 205.0))):
        R = so3.from_rotvec_deg([2.0 * sgn, 5.0 * sgn, -3.0 * sgn])
        c = np.array([-0.1 * sgn, 0.02 * sgn, 0.01])
        out.append(Camera(K, R, -R @ c, 600, 400, "left" if sgn == 1 else "right"))
    return StereoRig(*out)


VERGED = _verged_rig()
RIGS = st.sampled_from([THESIS, VERGED])
twists = st.tuples(vec3, vec3).map(lambda p: np.concatenate(p))


def _moved(v, w, twist, h):
    """Rig-frame lines after the rig moved by exp(h τ)."""
    Ti = se3.inverse(se3.exp(h * twist))
    return lines.transform(Ti[:3, :3], Ti[:3, 3], v, w)


def _fd(f, v, w, twist, h=1e-6, err=None):
    a = f(*_moved(v, w, twist, h))
    b = f(*_moved(v, w, twist, -h))
    d = (a - b) if err is None else err(a, b)
    return d / (2 * h)


def _lines(seg):
    return lines.from_points(seg[:, 0], seg[:, 1])


# --- (ρ, θ) -------------------------------------------------------------------------------
@given(segments_in_front(n=3), twists, RIGS)
def test_rho_theta_matrix_matches_finite_differences_in_both_cameras(seg, tw, rig):
    v, w = _lines(seg)
    for cam in rig.cameras:
        feat = lambda v, w: line_rho_theta.from_image_lines(cam.project_lines(v, w), cam)  # noqa: E731
        fd = _fd(feat, v, w, tw, err=line_rho_theta.error)
        vc, wc = stacking.camera_frame_lines(v, w, cam)
        s = feat(v, w)
        L = line_rho_theta_interaction(s[:, 0], s[:, 1], plane_through_line(vc, wc))  # camera screw
        np.testing.assert_allclose(np.einsum("nij,j->ni", stacking.to_rig_frame(L, cam), tw), fd, atol=2e-6)


@given(segments_in_front(n=2), twists, st.floats(-3.0, 3.0), st.floats(0.2, 3.0))
def test_rho_theta_matrix_does_not_depend_on_the_admissible_plane(seg, tw, mix, scale):
    """Any plane through the line with D ≠ 0 gives the same matrix, e.g. a blend with the interpretation plane."""
    v, w = _lines(seg)
    cam = THESIS.left
    vc, wc = stacking.camera_frame_lines(v, w, cam)
    s = line_rho_theta.feature(vc, wc)
    p1 = plane_through_line(vc, wc)
    interp = np.concatenate([wc / np.linalg.norm(wc, axis=-1, keepdims=True), np.zeros((2, 1))], axis=-1)
    p2 = scale * (p1 + mix * interp)  # contains the line, D = −scale·d ≠ 0
    L1 = line_rho_theta.interaction(s[:, 0], s[:, 1], p1)
    L2 = line_rho_theta.interaction(s[:, 0], s[:, 1], p2)
    np.testing.assert_allclose(L1, L2, atol=1e-9)
    # and the camera-frame form agrees with finite differences with the camera at the origin
    fd = _fd(lambda v, w: line_rho_theta.feature(v, w), vc, wc, tw, err=line_rho_theta.error)
    np.testing.assert_allclose(L1 @ tw, fd, atol=2e-6)


def _printed_eq_4_2(P1, P2):
    """The printed eq. 4.2 verbatim (with its typo), from two planes through the line; returns ((ρ, θ), L)."""
    a1, b1, c1, d1 = P1
    a2, b2, c2, d2 = P2
    A, B, C = a1 * d2 - a2 * d1, b1 * d2 - b2 * d1, c1 * d2 - c2 * d1
    n = np.hypot(A, B)
    th, rho = np.arctan2(B, A), -C / n  # (A, B, C) = √(A²+B²) (cos θ, sin θ, −ρ)
    c, s = np.cos(th), np.sin(th)
    lr = ((c2 * a1 - c1 * a2) * c + (c2 * b1 - c1 * b2) * s) / n
    lt = (a2 * b1 - a1 * b2) / n
    L = np.array([[lr * c, lr * s, -lr * rho, (1 + rho**2) * s, -(1 + rho**2) * c, 0.0],
                  [lt * c, lt * c, -lt * rho, -rho * c, -rho * s, -1.0]])
    return np.array([rho, th]), L


@given(segments_in_front(n=1), vec3, vec3)
def test_rho_theta_printed_equation_is_right_but_for_a_typo(seg, r1, r2):
    """Eq. 4.2 (from the literature) is in the camera-velocity convention, ours; it prints λ_θ cosθ twice."""
    v, w = (x[0] for x in _lines(seg))
    n1, n2 = np.cross(v, r1 + [0.3, 0, 0]), np.cross(v, r2 + [0, 0.3, 0])
    if min(np.linalg.norm(n1), np.linalg.norm(n2), np.linalg.norm(np.cross(n1, n2))) < 1e-2:
        return
    p = lines.closest_point_to_origin(v, w)
    s, printed = _printed_eq_4_2(np.r_[n1, -n1 @ p], np.r_[n2, -n2 @ p])
    flip = np.sign(line_rho_theta.to_normalized(s) @ w)  # orientation the two planes give the line
    fd = np.stack([_fd(lambda v, w: line_rho_theta.from_normalized(flip * w), v, w, e, err=line_rho_theta.error) for e in np.eye(6)], axis=-1)
    ours = line_rho_theta.interaction(s[0], s[1], plane_through_line(v, w))
    np.testing.assert_allclose(ours, fd, atol=2e-6)
    np.testing.assert_allclose(np.delete(printed.ravel(), 7), np.delete(ours.ravel(), 7), atol=1e-8)
    lt = ours[1, 2] / -s[0] if abs(s[0]) > 1e-3 else ours[1, 0] / np.cos(s[1])
    np.testing.assert_allclose(ours[1, 1], lt * np.sin(s[1]), atol=1e-8)  # the printed entry is λ_θ cos θ


def test_rho_theta_conversions_round_trip_and_conventions():
    rng = np.random.default_rng(1)
    l = rng.normal(size=(200, 3))
    l /= np.hypot(l[:, 0], l[:, 1])[:, None]
    s = line_rho_theta.from_normalized(l)
    np.testing.assert_allclose(line_rho_theta.to_normalized(s), l, atol=1e-12)
    assert np.all((s[:, 1] > -np.pi) & (s[:, 1] <= np.pi))
    sp = line_rho_theta.from_normalized(l, "positive_rho")
    assert np.all(sp[:, 0] >= 0)
    lp = line_rho_theta.to_normalized(sp)
    np.testing.assert_allclose(np.abs(np.sum(lp * l, axis=-1)), np.linalg.norm(l, axis=-1) ** 2, atol=1e-12)  # same line
    # (ρ, θ) and (−ρ, θ+π) are the same line: their matrices differ by the sign of L_ρ only
    plane = np.array([0.1, -0.2, 0.9, -0.8])
    A = line_rho_theta.interaction(0.1, 0.3, plane)
    B = line_rho_theta.interaction(-0.1, 0.3 + np.pi, plane)
    np.testing.assert_allclose(A[0], -B[0], atol=1e-12)
    np.testing.assert_allclose(A[1], B[1], atol=1e-12)
    # pixels → normalised: the same line as Camera.normalized_lines, orientation kept
    cam = THESIS.left
    lpx = np.array([[0.6, 0.8, -250.0], [-0.8, 0.6, 40.0]])
    np.testing.assert_allclose(line_rho_theta.to_normalized(line_rho_theta.from_image_lines(lpx, cam)), cam.normalized_lines(lpx), atol=1e-12)


def test_rho_theta_error_wraps_the_angle():
    e = line_rho_theta.error([0.1, np.pi - 0.01], [0.05, -np.pi + 0.02])
    np.testing.assert_allclose(e, [0.05, -0.03], atol=1e-12)
    e = line_rho_theta.error([0.0, -np.pi + 0.01], [0.0, np.pi - 0.01])
    np.testing.assert_allclose(e, [0.0, 0.02], atol=1e-12)
    np.testing.assert_allclose(line_rho_theta.wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.5]), [np.pi, np.pi, np.pi, 0.5])


def test_rho_theta_degenerate_planes_and_lines():
    v, w = lines.from_points([0.05, -0.03, 0.9], [0.01, 0.1, 1.1])
    s = line_rho_theta.feature(v, w)
    interp = np.concatenate([w, [0.0]])  # the interpretation plane: D = 0
    with pytest.raises(GeometryError, match="D = 0"):
        line_rho_theta.interaction(s[0], s[1], interp)
    assert np.all(np.isnan(line_rho_theta.interaction(s[0], s[1], interp, on_degenerate="nan")))
    # a line through the optical centre has no admissible plane
    v0, w0 = lines.from_points([0.0, 0.0, 0.0], [0.1, 0.05, 1.0])
    with pytest.raises(GeometryError, match="optical centre"):
        plane_through_line(v0, w0)
    assert np.all(np.isnan(plane_through_line(v0, w0, on_degenerate="nan")))
    # the chosen plane contains the line, has D ≠ 0 and is perpendicular to the interpretation plane
    p = plane_through_line(v, w)
    P = lines.points_on_line(v, w, np.array([-1.0, 0.3, 2.0]))
    np.testing.assert_allclose(P @ p[:3] + p[3], 0, atol=1e-12)
    assert abs(p[3]) > 0.1 and abs(p[:3] @ w) < 1e-12


# --- Chaumette's Plücker feature (eq. 4.1) --------------------------------------------------
def _printed_eq_4_1(l, v, D):
    """The printed eq. 4.1, verbatim (thesis sign, rows (L_I(1), L_I(2), L_I(3)), columns (V, Ω))."""
    L1, L2, L3 = l
    v1, v2, v3 = v
    return np.array([
        [L1 * L2 * v3 / D, L2**2 * v3 / D, -(L1 * L2 * v1 + L2**2 * v2) / D, L1 * L2 * L3, L2**2 * L3, -L2],
        [-(L1**2) * v3 / D, -L1 * L2 * v3 / D, (L1 * L2 * v2 + L1**2 * v1) / D, L1**2 * L3, -L1 * L2 * L3, L1],
        [(v2 + L2 * L3 * v3) / D, -(v1 + L1 * L3 * v3) / D, (L1 * L3 * v2 - L2 * L3 * v1) / D, L2 * (1 + L3**2), -L1 * (1 + L3**2), 0.0],
    ])


@given(segments_in_front(n=3), twists, RIGS)
def test_plucker_matrix_matches_finite_differences_in_both_cameras(seg, tw, rig):
    v, w = _lines(seg)
    for cam in rig.cameras:
        feat = lambda v, w: line_plucker.from_image_lines(cam.project_lines(v, w), cam)  # noqa: E731
        fd = _fd(feat, v, w, tw)
        vc, wc = stacking.camera_frame_lines(v, w, cam)
        np.testing.assert_allclose(line_plucker.feature(vc, wc), feat(v, w), atol=1e-12)
        L = stacking.to_rig_frame(line_plucker.interaction_from_line(vc, wc), cam)
        np.testing.assert_allclose(np.einsum("nij,j->ni", L, tw), fd, atol=2e-6)
        # rows are dependent (L1² + L2² = 1): rank 2
        assert np.all(np.linalg.matrix_rank(L, tol=1e-9) == 2)


@given(segments_in_front(n=1))
def test_plucker_matrix_is_minus_the_printed_one_but_one_typo(seg):
    v, w = _lines(seg)
    l = line_plucker.feature(v[0], w[0])
    D = np.hypot(w[0, 0], w[0, 1])
    ours = line_plucker.interaction(l, v[0], D)
    printed = _printed_eq_4_1(l, v[0], D)
    diff = ours + printed
    assert abs(diff[1, 3] - 2 * l[0] ** 2 * l[2]) < 1e-12  # printed L_I(2), Ω_x: L1²L3 for −L1²L3
    diff[1, 3] = 0.0
    np.testing.assert_allclose(diff, 0, atol=1e-10)


def test_plucker_degenerate_lines():
    v0, w0 = lines.from_points([0.0, 0.0, 0.0], [0.1, 0.05, 1.0])  # through the optical centre
    with pytest.raises(GeometryError):
        line_plucker.feature(v0, w0)
    with pytest.raises(GeometryError, match="Δ = 0"):
        line_plucker.interaction(np.array([1.0, 0, 0]), v0, 0.0)
    assert np.all(np.isnan(line_plucker.interaction_from_line(v0, w0, on_degenerate="nan")))


# --- the stereo matrix with observers (eq. 4.4) -------------------------------------------
@given(segments_in_front(n=3), twists, RIGS)
def test_stereo_matrix_matches_finite_differences_and_has_rank_4(seg, tw, rig):
    v, w = _lines(seg)
    S = lambda v, w: line_stereo.stereo_feature(v, w, rig)  # noqa: E731
    fd = _fd(S, v, w, tw)
    L = line_stereo.interaction(v, w, rig)  # (3, 6, 6), rig screw
    np.testing.assert_allclose(np.einsum("nij,j->ni", L, tw), fd, atol=1e-6)
    sv = np.linalg.svd(L, compute_uv=False)
    assert np.all(sv[:, 3] > 1e-6 * sv[:, 0]) and np.all(sv[:, 4] < 1e-12 * sv[:, 0])  # rank 4 per line
    for i, cam in enumerate(rig.cameras):
        s = S(v, w)[:, 3 * i : 3 * i + 3]
        l = cam.project_lines(v, w)
        # the state vector is the projected image line with a precise (positive) scale
        np.testing.assert_allclose(s / np.hypot(s[:, 0], s[:, 1])[:, None], l, atol=1e-10)
        # the block equals K⁻ᵀ [[v_c]×, [w_c]×] Ad(T_cam_rig): the camera-frame kinematics moved to the rig
        vc, wc = stacking.camera_frame_lines(v, w, cam)
        Lc = np.linalg.inv(cam.K).T @ np.concatenate([so3.skew(vc), so3.skew(wc)], axis=-1)
        np.testing.assert_allclose(L[:, 3 * i : 3 * i + 3], stacking.to_rig_frame(Lc, cam), atol=1e-12)


def test_stereo_printed_matrix_has_the_opposite_sign():
    v, w = lines.from_points([0.05, -0.03, 0.9], [0.01, 0.1, 1.1])
    L = line_stereo.interaction(v, w, THESIS)
    printed = []
    for cam in THESIS.cameras:
        Mt = np.linalg.inv(cam.K @ cam.R).T
        printed.append(np.hstack([-Mt @ so3.skew(v), Mt @ so3.skew(cam.center) @ so3.skew(v) - Mt @ so3.skew(w)]))
    np.testing.assert_allclose(L, -np.vstack(printed), atol=1e-15)
    fd = np.stack([_fd(lambda v, w: line_stereo.stereo_feature(v, w, THESIS), v, w, e) for e in np.eye(6)], axis=-1)
    np.testing.assert_allclose(L, fd, atol=1e-7)
    assert np.abs(np.vstack(printed) - fd).max() > 1e-2


def test_stereo_degenerate_line_through_a_centre():
    c = THESIS.left.center
    v, w = lines.from_points(c, c + np.array([0.1, 0.05, 1.0]))
    with pytest.raises(GeometryError, match="optical"):
        line_stereo.feature(v, w, THESIS.left)
    assert np.all(np.isnan(line_stereo.feature(v, w, THESIS.left, on_degenerate="nan")))
    assert np.all(np.isfinite(line_stereo.feature(v, w, THESIS.right)))


# --- stacking in the rig frame ----------------------------------------------------------------
def _stacked(kind, rig, v, w):
    out = []
    for cam in rig.cameras:
        l = cam.project_lines(v, w)
        if kind == "rho_theta":
            out.append(line_rho_theta.from_image_lines(l, cam))
        else:
            out.append(line_plucker.from_image_lines(l, cam))
    return np.stack(out, axis=-2)  # (n, 2, k)


def _stacked_matrix(kind, rig, v, w, proper=True):
    out = []
    for cam in rig.cameras:
        vc, wc = stacking.camera_frame_lines(v, w, cam)
        L = line_rho_theta.interaction_from_line(vc, wc) if kind == "rho_theta" else line_plucker.interaction_from_line(vc, wc)
        out.append(stacking.to_rig_frame(L, cam) if proper else L)
    return stacking.stack(np.stack(out, axis=-3))


@given(segments_in_front(n=3), twists, RIGS, st.sampled_from(["rho_theta", "plucker"]))
def test_stacked_matrices_in_the_rig_frame_match_finite_differences(seg, tw, rig, kind):
    v, w = _lines(seg)
    err = (lambda a, b: line_rho_theta.error(a, b)) if kind == "rho_theta" else None
    fd = _fd(lambda v, w: _stacked(kind, rig, v, w), v, w, tw, err=err)
    L = _stacked_matrix(kind, rig, v, w)
    assert L.shape == (3 * 2 * (2 if kind == "rho_theta" else 3), 6)
    np.testing.assert_allclose(L @ tw, stacking.stack_task(fd[None])[0], rtol=1e-6, atol=2e-6)  # the FD truncation error grows with the value (lines near a camera centre)


def test_stacking_without_the_twist_transformation_is_wrong():
    """Stacking the camera-frame matrices against the rig screw ignores the lever arm of ±0.1 m."""
    seg = np.array([[[0.05, -0.03, 0.9], [0.01, 0.1, 1.1]], [[-0.06, 0.02, 1.0], [0.03, 0.08, 0.8]]])
    v, w = _lines(seg)
    tw = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # rotation about the rig's y axis
    fd = stacking.stack_task(_fd(lambda v, w: _stacked("plucker", THESIS, v, w), v, w, tw)[None])[0]
    good = _stacked_matrix("plucker", THESIS, v, w) @ tw
    bad = _stacked_matrix("plucker", THESIS, v, w, proper=False) @ tw
    np.testing.assert_allclose(good, fd, atol=1e-6)
    assert np.abs(bad - fd).max() > 1e-2


def test_stacked_rank_two_lines_and_parallel_lines():
    seg = np.array([[[0.05, -0.03, 0.9], [0.01, 0.1, 1.1]], [[-0.06, 0.02, 1.0], [0.03, 0.08, 0.8]]])
    v, w = _lines(seg)
    par = seg.copy()
    par[1] = par[0] + np.array([0.08, 0.03, 0.05])  # a parallel copy of line 0
    vp, wp = _lines(par)
    for kind in ("rho_theta", "plucker"):
        assert np.linalg.matrix_rank(_stacked_matrix(kind, THESIS, v, w), tol=1e-8) == 6
        sv = np.linalg.svd(_stacked_matrix(kind, THESIS, vp, wp), compute_uv=False)
        assert sv[-1] < 1e-12 * sv[0]  # translation along the common direction is not seen
    Ls = stacking.stack(np.stack([line_stereo.interaction(v, w, THESIS).reshape(2, 2, 3, 6)]))[0]
    assert np.linalg.matrix_rank(Ls, tol=1e-10) == 6
    sv = np.linalg.svd(line_stereo.interaction(vp, wp, THESIS).reshape(-1, 6), compute_uv=False)
    assert sv[-1] < 1e-12 * sv[0]


def test_select_current_desired_mean():
    a, b = np.ones((2, 6)), 3 * np.ones((2, 6))
    np.testing.assert_allclose(stacking.select("current", a, b), a)
    np.testing.assert_allclose(stacking.select("desired", a, b), b)
    np.testing.assert_allclose(stacking.select("mean", a, b), 2 * np.ones((2, 6)))
    with pytest.raises(ValueError):
        stacking.select("initial", a, b)
