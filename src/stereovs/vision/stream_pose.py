"""Pose of the rig from tracked edges: Gauss–Newton on the image residuals, analytic Jacobian.

The linear pose from lines (:func:`stereovs.geometry.pose.estimate`, §3.1.1) weighs the
errors of the reconstructed 3D lines, which are strongly anisotropic (depth). The
maximum-likelihood pose under isotropic image noise minimises the distances of the tracked
edge points to the taught lines re-projected at the pose, in both cameras — the cost of
:func:`stereovs.geometry.pose_refine.refine`, which uses Levenberg–Marquardt with a
finite-difference Jacobian. For the stream loop (one pose per frame, a few lines, a start
within a fraction of a degree) :func:`refine_pose` runs plain Gauss–Newton with the analytic
Jacobian instead:

* each line's inlier points in each image are summarised by two virtual points with weight
  ``count/2`` (:meth:`ImageLineFit.virtual_points`: the same sum of squared distances to any
  line), so the residual vector has 4 entries per line: ``r = √(count/2) · l(T)·(x, y, 1)``
  with ``l`` the projected line normalised to ``a² + b² = 1``;
* the pose is ``T = T_des_cur`` with the right perturbation ``T ← T · exp(δ)``, ``δ = (V, Ω)``
  (a body twist of the current rig frame). The taught lines seen from the current frame move
  as a static line seen from a moving rig (``docs/conventions.md``): ``dv = [v]× Ω``,
  ``dw = [w]× Ω + [v]× V``; in camera ``c`` (``X_c = R_c X + t_c``) ``w_c = R_c w + t_c × R_c v``,
  the image line ``m = K⁻ᵀ w_c`` (eq. 2.1) and ``r = m·p / |m_ab|``, whose derivative is
  ``dr = dm·p / |m_ab| − (m·p)(m_ab·dm_ab) / |m_ab|³``;
* the step solves ``(JᵀJ) δ = −Jᵀ r``; an iteration that does not lower the cost is refused
  and the loop stops (the linear start is then kept).
"""

from __future__ import annotations

import math

import numpy as np

from stereovs.geometry import so3
from stereovs.geometry.image_lines import ImageLineFit
from stereovs.geometry.stereo import StereoRig

__all__ = ["residuals", "jacobian", "refine_pose", "refine_points", "virtual_points", "linear_pose"]


def linear_pose(v_ref, w_ref, v_cur, w_cur, weights):
    """``T_ref_cur`` (4×4) from one set of oriented line correspondences, or None when the
    lines are (nearly) parallel: the estimate of :func:`stereovs.geometry.pose.estimate`
    (§3.1.1: Umeyama on the directions, least squares on the moments) for a single problem,
    by one 3×3 SVD (the batched estimate's per-call overhead is most of a stream frame's pose
    budget; the two are checked equal in the tests). ``weights (n,)`` ≥ 0 (0 removes a line).

    The moment equations ``Σ wᵢ vᵢ* × (t × vᵢ*) = Σ wᵢ vᵢ* × (wᵢ* − R wᵢ)`` (eq. 3.3) give
    ``A t = b`` with ``A = Σ wᵢ (I − vᵢ* vᵢ*ᵀ)`` and ``b`` the axial vector of the antisymmetric
    part of ``Σ wᵢ vᵢ* eᵢᵀ``, ``eᵢ = wᵢ* − R wᵢ`` (one 3×3 product, no per-line cross product)."""
    wts = np.asarray(weights, float)
    Wv = wts[:, None] * v_ref
    C = Wv.T @ v_cur
    U, sv, Vt = np.linalg.svd(C)
    if sv[1] <= 1e-6 * max(sv[0], 1e-300):
        return None
    R = U @ Vt
    # U, Vt are orthogonal (det ±1): the sign of det(U Vt) is that of det(U) det(Vt)
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R.tolist()
    if a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0) < 0:
        R = (U * np.array([1.0, 1.0, -1.0])) @ Vt
    A = -(Wv.T @ v_ref)
    A.flat[::4] += float(wts.sum())
    G = (Wv.T @ (w_ref - w_cur @ R.T)).tolist()
    b = np.array([G[1][2] - G[2][1], G[2][0] - G[0][2], G[0][1] - G[1][0]])
    try:
        t = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _cameras(rig: StereoRig):
    """``A (2, 3, 3) = K⁻ᵀ R_c`` and ``B (2, 3, 3) = K⁻ᵀ [t_c]× R_c``: the image line of ``(v, w)`` in
    camera ``c`` is ``m = A_c w + B_c v`` (eq. 2.1 with ``w_c = R_c w + t_c × R_c v``)."""
    A, B = [], []
    for cam in rig.cameras:
        KiT = np.linalg.inv(cam.K).T
        A.append(KiT @ cam.R)
        B.append(KiT @ so3.skew(cam.t) @ cam.R)
    return np.stack(A), np.stack(B)


#: ``x @ _SKEW`` is ``[x]×`` flattened row-major (``(..., 3) → (..., 9)``)
_SKEW = np.zeros((3, 9))
_SKEW[2, 1], _SKEW[1, 2], _SKEW[2, 3], _SKEW[0, 5], _SKEW[1, 6], _SKEW[0, 7] = -1, 1, 1, -1, -1, 1


def _points(fits_left: ImageLineFit, fits_right: ImageLineFit):
    """Homogeneous virtual points ``(2, n, 2, 3)`` and their weights ``(2, n)`` (cameras, lines)."""
    return virtual_points([fits_left.centroid, fits_right.centroid], [fits_left.direction, fits_right.direction],
                          [fits_left.spread, fits_right.spread], [fits_left.count, fits_right.count])


def virtual_points(centroid, direction, spread, count):
    """Homogeneous virtual points ``(..., 2, 3)`` (:meth:`ImageLineFit.virtual_points`: ``centroid ∓
    spread·direction``) and their weights ``√(count/2)`` from fit fields with any leading shape."""
    c, d = np.asarray(centroid, float), np.asarray(direction, float)
    off = np.asarray(spread, float)[..., None] * d
    P = np.empty(c.shape[:-1] + (2, 3))
    np.subtract(c, off, out=P[..., 0, :2])
    np.add(c, off, out=P[..., 1, :2])
    P[..., 2] = 1.0
    return P, np.sqrt(np.asarray(count, float) * 0.5)


def _evaluate(T, v_ref, w_ref, AB, P, sw, with_jacobian: bool = True):
    """Residuals ``(4 n,)`` and (optionally) their Jacobian ``(4 n, 6)``, both cameras at once.

    Row form, few numpy calls: the lines in the current frame ``[w | v] = [w* | v*] M`` with
    ``M = [[R, 0], [−[t]×ᵀ R, R]]`` (``v = Rᵀ v*``, ``w = Rᵀ (w* − t × v*)``), then the image
    lines of both cameras ``m = [w | v] [A | B]ᵀ``; for ``r = s m·p / |m_ab|`` the gradient
    ``g = ∂r/∂m = s (p − (m·p / |m_ab|²) m_ab) / |m_ab|`` and, with ``dm = A dw + B dv``,
    ``dv = [v]× Ω``, ``dw = [v]× V + [w]× Ω``: ``∂r/∂V = gᵀ A [v]×``, ``∂r/∂Ω = gᵀ A [w]× + gᵀ B [v]×``."""
    A, B = AB
    n = len(v_ref)
    (R0, R1, R2), (t0, t1, t2) = T[:3, :3].tolist(), T[:3, 3].tolist()
    # −[t]×ᵀ R = [t]× R (rows of [t]×: (0, −t2, t1), (t2, 0, −t0), (−t1, t0, 0))
    tR = [[t1 * R2[j] - t2 * R1[j] for j in range(3)], [t2 * R0[j] - t0 * R2[j] for j in range(3)],
          [t0 * R1[j] - t1 * R0[j] for j in range(3)]]
    z = [0.0, 0.0, 0.0]
    M = np.array([R0 + z, R1 + z, R2 + z, tR[0] + R0, tR[1] + R1, tR[2] + R2])
    wv = np.concatenate([w_ref, v_ref], -1) @ M  # (n, 6): [w | v] in the current frame
    AB6 = np.concatenate([A, B], -1)  # (2, 3, 6)
    m = wv @ AB6.transpose(0, 2, 1)  # (2, n, 3)
    nn = np.hypot(m[..., 0], m[..., 1])  # (2, n)
    mp = (P @ m[..., None])[..., 0]  # (2, n, 2)
    scale = sw / nn
    r = (mp * scale[..., None]).reshape(-1)
    if not with_jacobian:
        return r, None
    mab = m.copy()
    mab[..., 2] = 0.0
    g = P - (mp / (nn * nn)[..., None])[..., None] * mab[:, :, None, :]
    g *= scale[..., None, None]  # (2, n, 2, 3)
    gAB = g @ AB6[:, None]  # (2, n, 2, 6): gᵀ A, gᵀ B
    S = (wv.reshape(n, 2, 3) @ _SKEW).reshape(n, 2, 3, 3)  # [w]×, [v]×
    J = np.empty((2, n, 2, 6))
    np.matmul(gAB[..., :3], S[:, 1], out=J[..., :3])
    J[..., 3:] = gAB[..., :3] @ S[:, 0] + gAB[..., 3:] @ S[:, 1]
    return r, J.reshape(-1, 6)


def _exp_one(delta) -> np.ndarray:
    """:func:`stereovs.geometry.se3.exp` of one twist ``δ = (V, Ω)`` (6,), by scalar arithmetic:
    the same formulas in the same order (Rodrigues, the left Jacobian, Taylor series below
    θ = 1e-4); the batched function's per-call overhead is most of its cost for one twist."""
    V0, V1, V2, x, y, z = (float(e) for e in delta)
    th2 = x * x + y * y + z * z
    th = math.sqrt(th2)
    if th < 1e-4:
        a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        b = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
        bj, cj = 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        s, c = math.sin(th), math.cos(th)
        a, b = s / th, (1.0 - c) / (th * th)
        bj, cj = b, (th - s) / (th**3)
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    bxx, byy, bzz = bx * x, by * y, bz * z
    # t = J V = V + b Ω × V + c (Ω (Ω·V) − θ² V)
    wv = x * V0 + y * V1 + z * V2
    c0, c1, c2 = y * V2 - z * V1, z * V0 - x * V2, x * V1 - y * V0
    t0 = V0 + bj * c0 + cj * (x * wv - th2 * V0)
    t1 = V1 + bj * c1 + cj * (y * wv - th2 * V1)
    t2 = V2 + bj * c2 + cj * (z * wv - th2 * V2)
    return np.array([[1.0 - (byy + bzz), bxy - az, bxz + ay, t0],
                     [bxy + az, 1.0 - (bxx + bzz), byz - ax, t1],
                     [bxz - ay, byz + ax, 1.0 - (bxx + byy), t2],
                     [0.0, 0.0, 0.0, 1.0]])


def residuals(T, v_ref, w_ref, rig: StereoRig, fits_left: ImageLineFit, fits_right: ImageLineFit) -> np.ndarray:
    """Weighted image residuals ``(4 n,)`` (px; order: camera, line, virtual point) at ``T = T_des_cur``."""
    return _evaluate(T, v_ref, w_ref, _cameras(rig), *_points(fits_left, fits_right), with_jacobian=False)[0]


def jacobian(T, v_ref, w_ref, rig: StereoRig, fits_left: ImageLineFit, fits_right: ImageLineFit) -> np.ndarray:
    """Analytic Jacobian ``(4 n, 6)`` of :func:`residuals` for ``T ← T · exp(δ)``, ``δ = (V, Ω)``."""
    return _evaluate(T, v_ref, w_ref, _cameras(rig), *_points(fits_left, fits_right))[1]


def refine_pose(T0, v_ref, w_ref, rig: StereoRig, fits_left: ImageLineFit, fits_right: ImageLineFit,
                iterations: int = 3, tol: float = 1e-10, cameras=None, check_last: bool = True) -> tuple[np.ndarray, float, int]:
    """Refine ``T0 = T_des_cur`` (4×4) on the image residuals of the lines ``v_ref, w_ref (n, 3)``
    (desired frame) against their fits in the current view (batch shape ``(n,)``).

    Returns ``(T, rms_px, iterations_used)``: the refined pose, the RMS distance of the points
    to the re-projected lines (px) at the pose where the residuals were last evaluated, the
    Gauss–Newton steps taken. Every step is checked (the cost must not grow, else the loop
    stops at the previous pose) except, with ``check_last=False``, the last one, which is
    then taken without evaluating the residuals again (one evaluation per step: the stream
    loop, whose start is the prediction and whose lines are checked against the pose
    afterwards). Lines must have finite fits (select the good ones before calling).
    ``cameras``: the rig's constant matrices (``_cameras(rig)``) when the caller keeps them.
    """
    AB = _cameras(rig) if cameras is None else cameras
    P, sw = _points(fits_left, fits_right)
    return refine_points(T0, v_ref, w_ref, AB, P, sw, iterations, tol, check_last)


def refine_points(T0, v_ref, w_ref, cameras, P, sw, iterations: int = 3, tol: float = 1e-10,
                  check_last: bool = True) -> tuple[np.ndarray, float, int]:
    """:func:`refine_pose` from the virtual points ``P (2, n, 2, 3)`` and weights ``sw (2, n)``
    (:func:`virtual_points`) and the rig's matrices ``cameras = _cameras(rig)``."""
    AB = cameras
    T = np.asarray(T0, float)
    r, J = _evaluate(T, v_ref, w_ref, AB, P, sw)
    cost = float(r @ r)
    used = 0
    n_it = int(iterations)
    for it in range(n_it):
        try:
            delta = -np.linalg.solve(J.T @ J, J.T @ r)
        except np.linalg.LinAlgError:
            break
        d = delta.tolist()
        if not all(map(math.isfinite, d)):
            break
        Tn = T @ _exp_one(d)
        if it == n_it - 1 and not check_last:
            T = Tn
            used += 1
            break
        rn, Jn = _evaluate(Tn, v_ref, w_ref, AB, P, sw)
        cn = float(rn @ rn)
        if not (np.isfinite(cn) and cn <= cost):
            break
        T, r, J, cost = Tn, rn, Jn, cn
        used += 1
        if max(map(abs, d)) < tol:
            break
    swf = sw.reshape(-1)
    npts = float(swf @ swf) * 2.0
    return T, math.sqrt(cost / max(npts, 1.0)), used
