import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stereovs import StereoRig
from stereovs.geometry import plucker as lines, pose
from stereovs.errors import PoseError
from stereovs.geometry import image_lines, pose_refine, so3
from tests.geometry.strategies import rotvecs, vec3

RIG = StereoRig.thesis()
#: a thesis-like object: three non-coplanar edges, none horizontal, ~0.2 m, in the desired frame
SEG_DES = np.array(
    [
        [[-0.10, -0.08, 1.00], [0.12, -0.03, 1.05]],
        [[0.12, -0.03, 1.05], [0.00, 0.10, 0.95]],
        [[0.00, 0.10, 0.95], [0.03, -0.02, 1.15]],
    ]
)


@given(rotvecs(max_angle=np.pi / 2 - 0.05), vec3, vec3)
def test_pose_recovered_exactly_from_noise_free_lines(rv, t, _):
    v_ref, w_ref = lines.from_points(SEG_DES[:, 0], SEG_DES[:, 1])
    R = so3.exp(rv)
    v_cur, w_cur = lines.inverse_transform(R, t, v_ref, w_ref)
    R2, t2 = pose.from_lines(v_ref, w_ref, v_cur, w_cur)
    np.testing.assert_allclose(R2, R, atol=1e-9)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    # the defining equations hold
    np.testing.assert_allclose(v_ref, v_cur @ R2.T, atol=1e-9)
    np.testing.assert_allclose(w_ref, w_cur @ R2.T + np.cross(t2, v_cur @ R2.T), atol=1e-9)


def test_sign_rule_handles_unoriented_lines():
    v_ref, w_ref = lines.from_points(SEG_DES[:, 0], SEG_DES[:, 1])
    R, t = so3.exp([0.3, 0.2, -0.4]), np.array([0.1, 0.0, -0.05])
    v_cur, w_cur = lines.inverse_transform(R, t, v_ref, w_ref)
    flip = np.array([1.0, -1.0, -1.0])[:, None]
    R2, t2 = pose.from_lines(v_ref, w_ref, v_cur * flip, w_cur * flip)
    np.testing.assert_allclose(R2, R, atol=1e-9)
    np.testing.assert_allclose(t2, t, atol=1e-9)


def test_two_lines_are_enough_and_batches_broadcast():
    rng = np.random.default_rng(0)
    v_ref, w_ref = lines.from_points(SEG_DES[:2, 0], SEG_DES[:2, 1])
    R = so3.exp(rng.normal(size=(50, 3)) * 0.4)
    t = rng.normal(size=(50, 3)) * 0.2
    v_cur, w_cur = lines.inverse_transform(R[:, None], t[:, None], v_ref, w_ref)
    est = pose.estimate(v_ref, w_ref, v_cur, w_cur)
    assert est.valid.all()
    np.testing.assert_allclose(est.R, R, atol=1e-9)
    np.testing.assert_allclose(est.t, t, atol=1e-9)


def test_parallel_or_single_lines_are_rejected():
    v, w = lines.from_points([[0, 0, 1], [0.1, 0, 1]], [[0, 1, 1], [0.1, 1, 1.0]])  # two parallel lines
    with pytest.raises(PoseError, match="non-parallel"):
        pose.from_lines(v, w, v, w)
    with pytest.raises(PoseError, match="single line"):
        pose.from_lines(v[0], w[0], v[0], w[0])
    est = pose.estimate(v, w, v, w)
    assert not est.valid and est.spread < 1e-6
    with pytest.raises(PoseError, match="shapes do not match"):
        pose.from_lines(v, w, np.ones((3, 3)), np.ones((3, 3)))


def test_zero_weight_removes_a_line():
    v_ref, w_ref = lines.from_points(SEG_DES[:, 0], SEG_DES[:, 1])
    R, t = so3.exp([0.1, 0.2, 0.0]), np.array([0.02, 0.0, 0.1])
    v_cur, w_cur = lines.inverse_transform(R, t, v_ref, w_ref)
    w_bad = w_cur.copy()
    w_bad[2] += 0.5  # corrupt the third line
    est = pose.estimate(v_ref, w_ref, v_cur, w_bad, weights=[1, 1, 0])
    np.testing.assert_allclose(est.t, t, atol=1e-9)


def _measure(seg_cur, sigma, rng):
    fits = []
    for cam in RIG.cameras:
        px, _ = cam.project_points(seg_cur)
        fits.append(image_lines.noisy_fits(px[..., 0, :], px[..., 1, :], sigma, rng))
    return fits


def test_refinement_is_exact_without_noise_and_more_accurate_with_noise():
    rng = np.random.default_rng(1234)
    v_ref, w_ref = lines.from_points(SEG_DES[:, 0], SEG_DES[:, 1])
    trials = 150
    R = so3.exp(rng.normal(size=(trials, 3)) * 0.2)
    t = rng.normal(size=(trials, 3)) * 0.03
    # current-frame segments: X_cur = Rᵀ (X_des − t)
    seg_cur = np.einsum("bji,bsej->bsei", R, SEG_DES[None] - t[:, None, None, :])
    # noise-free: both estimates exact
    fl, fr = _measure(seg_cur, 0.0, rng)
    v, w = RIG.reconstruct_lines(fl.line, fr.line)
    est = pose.estimate(v_ref, w_ref, v, w)
    ref = pose_refine.refine(est.R, est.t, v_ref, w_ref, RIG, fl, fr, sigma_px=1.0)
    np.testing.assert_allclose(ref.R, R, atol=1e-9)
    np.testing.assert_allclose(ref.t, t, atol=1e-9)
    # thesis noise model: uniform ±1 px on 100 points per line
    fl, fr = _measure(seg_cur, 1.0, rng)
    v, w = RIG.reconstruct_lines(fl.line, fr.line)
    est = pose.estimate(v_ref, w_ref, v, w)
    ref = pose_refine.refine(est.R, est.t, v_ref, w_ref, RIG, fl, fr, sigma_px=1.0 / np.sqrt(3))
    rot_lin = so3.angle_between(est.R, R)
    rot_ref = so3.angle_between(ref.R, R)
    tr_lin = np.linalg.norm(est.t - t, axis=-1)
    tr_ref = np.linalg.norm(ref.t - t, axis=-1)
    # measured: the refined estimate is several times more accurate in RMS over 150 trials
    assert np.sqrt(np.mean(rot_ref**2)) < 0.5 * np.sqrt(np.mean(rot_lin**2))
    assert np.sqrt(np.mean(tr_ref**2)) < 0.5 * np.sqrt(np.mean(tr_lin**2))
    assert np.mean(rot_ref < rot_lin) > 0.75
    # the covariance predicts the actual error: normalised squared error averages ~6 (χ²₆)
    err = np.concatenate(
        [np.einsum("bji,bj->bi", R, ref.t - t), so3.log(np.einsum("bji,bjk->bik", R, ref.R))], axis=-1
    )
    nees = np.einsum("bi,bij,bj->b", err, np.linalg.inv(ref.covariance), err)
    assert 3.0 < np.mean(nees) < 12.0


def test_fast_umeyama_equals_svd_solution_including_degenerate_cases():
    from stereovs.geometry.pose import umeyama_rotation

    rng = np.random.default_rng(7)
    C = rng.normal(size=(500, 3, 3))
    C[:100] = C[:100] @ np.diag([1, 1, 0])       # rank 2 (two lines)
    C[100:150] *= -1                              # many with det < 0 (reflection case)
    C[150:160] = so3.exp(rng.normal(size=(10, 3)))  # exact rotations
    U, _, Vt = np.linalg.svd(C)
    D = np.ones((500, 3))
    D[:, 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R_ref = (U * D[:, None, :]) @ Vt
    R = umeyama_rotation(C)
    np.testing.assert_allclose(R, R_ref, atol=1e-9)
    assert so3.is_rotation(R).all()


def test_pose_rotation_is_umeyamas_for_inconsistent_lines():
    """With noisy (inconsistent) lines the estimate is still the least-squares rotation of
    §3.1.1, i.e. the SVD solution on C = Σ v_ref v_curᵀ — not a rotation merely close to it."""
    rng = np.random.default_rng(11)
    v_ref, w_ref = lines.from_points(SEG_DES[:, 0], SEG_DES[:, 1])
    R = so3.exp(rng.normal(size=(200, 3)) * 0.3)
    v_cur = np.einsum("bji,nj->bni", R, v_ref) + rng.normal(size=(200, 3, 3)) * 0.05
    v_cur /= np.linalg.norm(v_cur, axis=-1, keepdims=True)
    w_cur = np.cross(rng.normal(size=(200, 3, 3)), v_cur)
    est = pose.estimate(v_ref, w_ref, v_cur, w_cur)
    C = np.einsum("ni,bnj->bij", v_ref, v_cur)
    U, _, Vt = np.linalg.svd(C)
    D = np.ones((200, 3))
    D[:, 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    np.testing.assert_allclose(est.R, (U * D[:, None, :]) @ Vt, atol=1e-9)


@given(st.integers(2, 6), st.integers(0, 2**32 - 1), st.booleans())
def test_shared_reference_path_matches_the_per_run_path(n, seed, sign_rule):
    """One reference ``(n, 3)`` for a batch goes through matrix products with precomputed
    matrices; the same reference broadcast per run goes through the general sums."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(n, 2, 3)) * 0.2 + [0, 0, 1.0]
    v_ref, w_ref = lines.from_points(P[:, 0], P[:, 1])
    B = 20
    R = so3.exp(rng.normal(size=(B, 3)) * 0.4)
    t = rng.normal(size=(B, 3)) * 0.2
    v_cur, w_cur = lines.inverse_transform(R[:, None], t[:, None], v_ref, w_ref)
    v_cur = v_cur + rng.normal(size=v_cur.shape) * 0.01
    w_cur = w_cur + rng.normal(size=w_cur.shape) * 0.01
    wts = rng.uniform(0.0, 2.0, size=(B, n)) * (rng.uniform(size=(B, n)) > 0.2)
    shared = pose.estimate(v_ref, w_ref, v_cur, w_cur, weights=wts, sign_rule=sign_rule)
    per_run = pose.estimate(np.broadcast_to(v_ref, v_cur.shape), np.broadcast_to(w_ref, w_cur.shape),
                            v_cur, w_cur, weights=wts, sign_rule=sign_rule)
    np.testing.assert_array_equal(shared.valid, per_run.valid)
    np.testing.assert_allclose(shared.R, per_run.R, atol=1e-12)
    np.testing.assert_allclose(shared.t, per_run.t, atol=1e-9)
    np.testing.assert_allclose(shared.residual_rms, per_run.residual_rms, atol=1e-12)
    # a run alone gives the bits it gets inside the batch
    for i in (0, 7):
        one = pose.estimate(v_ref, w_ref, v_cur[i:i + 1], w_cur[i:i + 1], weights=wts[i:i + 1], sign_rule=sign_rule)
        np.testing.assert_array_equal(one.R[0], shared.R[i])
        np.testing.assert_array_equal(one.t[0], shared.t[i])


def test_hessian_check_agrees_with_the_eigenvalues():
    from stereovs.geometry.pose import _hessian_positive

    A = np.random.default_rng(4).normal(size=(4000, 3, 3))
    H = np.trace(A, axis1=-2, axis2=-1)[:, None, None] * np.eye(3) - 0.5 * (A + np.swapaxes(A, -1, -2))
    lam = np.linalg.eigvalsh(H).min(axis=-1)
    got = _hessian_positive(A)
    clear = np.abs(lam) > 1e-3
    assert clear.sum() > 3000 and 0 < got.sum() < got.size
    np.testing.assert_array_equal(got[clear], lam[clear] > 0)
