"""Nonlinear refinement of the pose from lines on image residuals, with covariance.

The linear method of :mod:`stereovs.geometry.pose` (Umeyama + least squares on Plücker
coordinates) weighs errors in 3D, where the stereo reconstruction error is strongly
anisotropic. The maximum-likelihood estimate under isotropic image noise minimises the
distances of the measured image points to the re-projected model lines, in both cameras:

    min over T_ref_cur   Σ_cameras Σ_lines Σ_points  (l_pred(T) · (x, y, 1))²

Each fitted line is summarised exactly by two weighted virtual points
(:meth:`ImageLineFit.virtual_points`), so the cost has 4 residuals per line. Levenberg–
Marquardt on SE(3) with a right perturbation ``T ← T · exp(δ)``, ``δ = (V, Ω)`` in the
current frame; the Jacobian is taken by central differences (batched). The covariance is
``σ² (JᵀJ)⁻¹`` in that tangent space (order V, Ω; metres and radians), with ``σ`` the
per-point noise standard deviation along the normal (px): given, or estimated from the fits'
residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.geometry import plucker, se3
from stereovs.geometry.image_lines import ImageLineFit
from stereovs.geometry.stereo import StereoRig


@dataclass(frozen=True)
class RefinedPose:
    """``R, t`` = refined ``T_ref_cur``; ``covariance (..., 6, 6)`` of the right perturbation (V, Ω);
    ``rms_px`` RMS image residual per point; ``iterations`` used; ``sigma_px`` noise used."""

    R: np.ndarray
    t: np.ndarray
    covariance: np.ndarray
    rms_px: np.ndarray
    iterations: int
    sigma_px: np.ndarray


def _residuals(T, v_ref, w_ref, rig: StereoRig, pts_l, pts_r, sw_l, sw_r):
    R, t = se3.split(T)
    v, w = plucker.inverse_transform(R[..., None, :, :], t[..., None, :], v_ref, w_ref)
    out = []
    for cam, pts, sw in ((rig.left, pts_l, sw_l), (rig.right, pts_r, sw_r)):
        l = cam.project_lines(v, w, on_degenerate="nan")
        r = l[..., None, 0] * pts[..., 0] + l[..., None, 1] * pts[..., 1] + l[..., None, 2]
        out.append((r * sw[..., None]).reshape(r.shape[:-2] + (-1,)))
    return np.concatenate(out, axis=-1)


def refine(
    R0,
    t0,
    v_ref,
    w_ref,
    rig: StereoRig,
    fits_left: ImageLineFit,
    fits_right: ImageLineFit,
    sigma_px=None,
    max_iterations: int = 20,
    step: float = 1e-6,
) -> RefinedPose:
    """Refine ``T_ref_cur = (R0, t0)`` against the image line fits of the current view.

    ``v_ref, w_ref (..., n, 3)``: model lines in the reference frame; ``fits_left/right``:
    :class:`ImageLineFit` with batch shape ``(..., n)`` measured in the current view;
    ``sigma_px``: per-point noise standard deviation (px; for the thesis's uniform noise of
    half-width a, ``a/√3``), or None to estimate it from the fits' residuals.
    """
    T = se3.make(R0, t0)
    v_ref = np.asarray(v_ref, float)
    w_ref = np.asarray(w_ref, float)
    pts_l, pts_r = fits_left.virtual_points(), fits_right.virtual_points()
    sw_l = np.sqrt(fits_left.count / 2.0)
    sw_r = np.sqrt(fits_right.count / 2.0)
    args = (v_ref, w_ref, rig, pts_l, pts_r, sw_l, sw_r)
    r = _residuals(T, *args)
    cost = np.sum(r * r, axis=-1)
    mu = np.full(cost.shape, 1e-3)
    eye6 = np.eye(6)
    it = 0
    J = None
    for it in range(1, max_iterations + 1):
        cols = []
        for k in range(6):
            d = np.zeros(6)
            d[k] = step
            rp = _residuals(T @ se3.exp(d), *args)
            rm = _residuals(T @ se3.exp(-d), *args)
            cols.append((rp - rm) / (2 * step))
        J = np.stack(cols, axis=-1)
        H = np.swapaxes(J, -1, -2) @ J
        g = np.einsum("...mk,...m->...k", J, r)
        diagH = np.einsum("...ii->...i", H)
        A = H + mu[..., None, None] * (eye6 * np.maximum(diagH, 1e-12)[..., None, :])
        delta = -np.linalg.solve(A, g[..., None])[..., 0]
        T_new = T @ se3.exp(delta)
        r_new = _residuals(T_new, *args)
        cost_new = np.sum(r_new * r_new, axis=-1)
        better = np.isfinite(cost_new) & (cost_new <= cost)
        T = np.where(better[..., None, None], T_new, T)
        r = np.where(better[..., None], r_new, r)
        cost = np.where(better, cost_new, cost)
        mu = np.where(better, mu * 0.3, mu * 10.0)
        if np.all(np.max(np.abs(delta), axis=-1) < 1e-12) or np.all(mu > 1e8):
            break
    npts = 2.0 * (fits_left.count.sum(axis=-1) + fits_right.count.sum(axis=-1))
    if sigma_px is None:
        ss = (fits_left.residual_rms**2 * fits_left.count).sum(-1) + (fits_right.residual_rms**2 * fits_right.count).sum(-1)
        sigma = np.sqrt(ss / np.maximum(npts / 2.0 - 4.0 * v_ref.shape[-2], 1.0))
    else:
        sigma = np.broadcast_to(np.asarray(sigma_px, float), cost.shape)
    H = np.swapaxes(J, -1, -2) @ J
    cov = sigma[..., None, None] ** 2 * np.linalg.pinv(H)
    R, t = se3.split(T)
    return RefinedPose(R.copy(), t.copy(), cov, np.sqrt(cost / (npts / 2.0)), it, np.asarray(sigma))
