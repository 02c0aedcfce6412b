"""The measurement chain of the simulator, batch-first (thesis §3.1.4).

true rig pose and object → end points in both images (true rig) → image lines, optionally
through the thesis noise model (``points_per_line`` points, uniform ±``pixel`` px, total
least squares) → 3D lines reconstructed with the controller's rig model → signs aligned with
the target (the sign rule ``v·v* > 0`` of §3.1.2, unless lines are oriented).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from stereovs.control.base import Observation, Target
from stereovs.geometry import se3
from stereovs.geometry.vec import cross, dot, norm, rows_times
from stereovs.geometry.image_lines import ImageLineFit, fit_line_tls, sample_segment
from stereovs.geometry.camera import pixels_from_homogeneous
from stereovs.geometry.stereo import StereoRig
from stereovs.sim import noise as rnd


@dataclass(frozen=True)
class Visibility:
    """Per run ``(B,)``: all end points in front of both cameras / inside both images;
    ``conditioning (B, n)`` of each line with the true rig (None when not computed); end points in pixels
    ``px_left, px_right (B, n, 2, 2)``; ``tracking_lost (B,)``: set by image measurers when
    the tracker lost a line (None for ideal lines)."""

    in_front: np.ndarray
    in_image: np.ndarray
    conditioning: np.ndarray
    px_left: np.ndarray
    px_right: np.ndarray
    tracking_lost: np.ndarray | None = None


def rig_frame_segments(T_obj_rig, seg_obj) -> np.ndarray:
    """Object segments ``(n, 2, 3)`` or ``(B|1, n, 2, 3)`` in the rig frame for rig poses
    ``T_obj_rig (B, 4, 4)``: ``(B, n, 2, 3)``."""
    T_rig_obj = se3.inverse(T_obj_rig)
    B = T_rig_obj.shape[0]
    seg_obj = np.asarray(seg_obj, float)
    if seg_obj.ndim == 3:
        seg_obj = seg_obj[None]
    n = seg_obj.shape[-3]
    X = seg_obj.reshape(seg_obj.shape[0], 2 * n, 3) @ np.swapaxes(T_rig_obj[:, :3, :3], -1, -2)
    return (X + T_rig_obj[:, None, :3, 3]).reshape(B, n, 2, 3)


def image_points_h(rig: StereoRig, T_obj_rig, seg_obj) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous image points ``h = K (R X + t)`` ``(B, n, 2, 3)`` of the segment end points in
    the left and right cameras (pixels ``h[:2] / h[2]``, depth ``h[2]``) for rig poses
    ``T_obj_rig (B, 4, 4)``.

    For a rigid object (``seg_obj (n, 2, 3)``, the same for every run) ``h`` is linear in the
    top rows ``[Rᵀ | −Rᵀ t]`` of ``T_rig_obj``: ``h_c[p] = K_c R_c [Rᵀ | −Rᵀ t] X̃_p + K_c t_c``
    with the homogeneous points ``X̃_p``. So all the points of both cameras are one matrix
    product of the ``(B, 12)`` pose rows with a ``(12, 2·2n·3)`` matrix
    ``G[(i, l), (c, p, j)] = (K_c R_c)[j, i] X̃_p[l]``, plus ``K_c t_c`` (one BLAS call; a
    run's bits do not depend on the batch). Segments per run ``(B|1, n, 2, 3)`` (an articulated
    object) go point by point through the rig frame. The two paths round differently, so the
    choice is made by the caller's shapes, never by the batch size: a run gives the same bits
    alone or inside a batch.
    """
    H = image_points_both(rig, T_obj_rig, seg_obj)
    return H[:, 0], H[:, 1]


def image_points_both(rig: StereoRig, T_obj_rig, seg_obj) -> np.ndarray:
    """:func:`image_points_h` of both cameras in one array ``(B, 2, n, 2, 3)`` (left, right), so
    that what follows treats both cameras in one pass."""
    T_obj_rig = np.asarray(T_obj_rig, float)
    seg_obj = np.asarray(seg_obj, float)
    B, n = T_obj_rig.shape[0], seg_obj.shape[-3]
    if seg_obj.ndim == 3:
        R, t = T_obj_rig[:, :3, :3], T_obj_rig[:, :3, 3]
        top = np.empty((B, 3, 4))
        top[:, :, :3] = np.swapaxes(R, -1, -2)
        top[:, :, 3] = -np.einsum("bji,bj->bi", R, t)
        G, offset = _rigid_projection(rig.left.P.tobytes(), rig.right.P.tobytes(), seg_obj.tobytes(), n)
        H = rows_times(top.reshape(B, 12), G)
        H += offset
        return H.reshape(B, 2, n, 2, 3)
    X = rig_frame_segments(T_obj_rig, seg_obj)
    return np.stack([rig.left.homogeneous_points(X), rig.right.homogeneous_points(X)], axis=1)


@functools.lru_cache(maxsize=64)
def _rigid_projection(P_left: bytes, P_right: bytes, seg: bytes, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``G (12, 2·2n·3)`` and the offsets ``K_c t_c`` of :func:`image_points_h` for the cameras'
    ``P = K [R | t]`` and the segments ``(n, 2, 3)``, given by value (the loop asks for the same
    rig and object at every iteration)."""
    P = np.stack([np.frombuffer(P_left).reshape(3, 4), np.frombuffer(P_right).reshape(3, 4)])
    Xh = np.concatenate([np.frombuffer(seg).reshape(2 * n, 3), np.ones((2 * n, 1))], axis=1)
    G = np.einsum("cji,pl->ilcpj", P[:, :, :3], Xh).reshape(12, 2 * 2 * n * 3)
    offset = np.broadcast_to(P[:, None, :, 3], (2, 2 * n, 3)).reshape(-1)  # K t of each camera
    G.setflags(write=False)
    offset.setflags(write=False)
    return G, offset


def _visibility_both(rig: StereoRig, H, stop) -> Visibility:
    """Visibility of the image points of both cameras ``H (B, 2, n, 2, 3)``: pixels ``(B, n, 2, 2)``
    per camera (NaN behind it), every end point in front of both (depth > ``min_depth_m``) and
    inside both images (``image_margin_px``); one pass for both cameras."""
    px, z = pixels_from_homogeneous(H)
    B = H.shape[0]
    left, right = rig.cameras
    if (left.width, left.height) == (right.width, right.height):
        inside = left.in_image(px, stop.image_margin_px)
    else:
        inside = np.stack([left.in_image(px[:, 0], stop.image_margin_px),
                           right.in_image(px[:, 1], stop.image_margin_px)], axis=1)
    in_front = (z > stop.min_depth_m).reshape(B, -1).all(axis=1)
    in_image = inside.reshape(B, -1).all(axis=1) & in_front
    return Visibility(in_front, in_image, None, np.ascontiguousarray(px[:, 0]), np.ascontiguousarray(px[:, 1]))


def visibility(rig: StereoRig, T_obj_rig, seg_obj, stop, with_conditioning: bool = True) -> Visibility:
    """Visibility of the segments in the true cameras (``with_conditioning=False`` skips the
    per-line conditioning, which the loop gets from the reconstruction anyway)."""
    vis = _visibility_both(rig, image_points_both(rig, T_obj_rig, seg_obj), stop)
    if not with_conditioning:
        return vis
    with np.errstate(invalid="ignore", divide="ignore"):
        pl = rig.left.interpretation_plane(_lines_or_nan(vis.px_left))
        pr = rig.right.interpretation_plane(_lines_or_nan(vis.px_right))
        c = np.linalg.norm(np.cross(pl[..., :3], pr[..., :3]), axis=-1) / (
            np.linalg.norm(pl[..., :3], axis=-1) * np.linalg.norm(pr[..., :3], axis=-1)
        )
    return Visibility(vis.in_front, vis.in_image, np.where(np.isfinite(c), c, 0.0), vis.px_left, vis.px_right)


def lines_from_h(h) -> np.ndarray:
    """Oriented image lines ``(B, n, 3)``, ``a² + b² = 1``, through the end points ``p → q`` of
    homogeneous image points ``h (B, n, 2, 3)``: ``l ∝ h_p × h_q`` (positive factor for points in
    front, the orientation of ``p → q``); NaN where a point is not in front of the camera or the
    two points coincide."""
    l = cross(h[..., 0, :], h[..., 1, :])
    ok = (h[..., 0, 2] > 0) & (h[..., 1, 2] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = (1.0 if ok.all() else np.where(ok, 1.0, np.nan)) / np.hypot(l[..., 0], l[..., 1])
    l *= k[..., None]
    return l


def _lines_or_nan(px) -> np.ndarray:
    d = px[..., 1, :] - px[..., 0, :]
    n = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        a, b = -d[..., 1] / n, d[..., 0] / n
        return np.stack([a, b, -(a * px[..., 0, 0] + b * px[..., 0, 1])], axis=-1)


def exact_fits(px) -> ImageLineFit:
    """Noise-free fits of segments ``(..., 2, 2)`` equal to fitting ``points_per_line`` → ∞ points."""
    p, q = px[..., 0, :], px[..., 1, :]
    d = q - p
    L = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / L[..., None]
    line = np.stack([-u[..., 1], u[..., 0], -(-u[..., 1] * p[..., 0] + u[..., 0] * p[..., 1])], axis=-1)
    return ImageLineFit(line, 0.5 * (p + q), u, L / np.sqrt(12.0), np.full(L.shape, 100.0), np.zeros(L.shape))


def noisy_fits(px, half_width: float, points_per_line: int, keys, stream: int) -> ImageLineFit:
    """Thesis noise model, batched: sample, perturb uniformly (keyed by run), refit by TLS."""
    pts = sample_segment(px[..., 0, :], px[..., 1, :], points_per_line)
    pts = pts + rnd.symmetric(keys, stream, pts.shape[1:], half_width)
    return fit_line_tls(pts)


def _align(x, ref):
    """Signs ``±1`` that turn 3D directions ``x`` to agree with ``ref`` (``x·ref ≥ 0``)."""
    return np.where(dot(x, ref) < 0, -1.0, 1.0)


def _align_image(l, ref):
    """Signs ``±1`` that turn image lines ``l`` so that their normals ``(a, b)`` agree with ``ref``'s."""
    return np.where(l[..., 0] * ref[..., 0] + l[..., 1] * ref[..., 1] < 0, -1.0, 1.0)


def measure(
    T_obj_rig,
    seg_obj,
    true_rig: StereoRig,
    model_rig: StereoRig,
    target: Target | None,
    noise,
    keys,
    iteration,
    oriented: bool,
    stop,
    fits: bool = True,
    lines: bool = True,
) -> tuple[Observation, Visibility]:
    """One measurement of every run: an :class:`Observation` and the true :class:`Visibility`.

    ``fits=False`` (a law that does not read the fits) skips the fit summaries of ideal lines;
    ``lines=False`` (a law that reads only the image lines) skips the Plücker reconstruction
    (:func:`observation_from_lines`).
    """
    H = image_points_both(true_rig, T_obj_rig, seg_obj)
    vis = _visibility_both(true_rig, H, stop)
    if noise.pixel == 0 and not fits:  # ideal lines straight from the homogeneous points, both cameras at once
        l = lines_from_h(H)
        return observation_from_lines(np.ascontiguousarray(l[:, 0]), np.ascontiguousarray(l[:, 1]), model_rig, target,
                                      oriented, stop, vis.in_image, lines=lines), vis
    l_cams, out_fits = [], []
    for ci, px in enumerate((vis.px_left, vis.px_right)):
        ok = np.isfinite(px).all(axis=(-1, -2))
        pxs = np.where(ok[..., None, None], px, np.array([[0.0, 0.0], [1.0, 1.0]]))
        if noise.pixel > 0:
            f = noisy_fits(pxs, noise.pixel, noise.points_per_line, keys, 2 * iteration + ci)
        else:
            f = exact_fits(pxs)
        f = ImageLineFit(np.where(ok[..., None], f.line, np.nan), f.centroid, f.direction, f.spread, f.count, f.residual_rms)
        l_cams.append(f.line)
        out_fits.append(f)
    return observation_from_lines(l_cams[0], l_cams[1], model_rig, target, oriented, stop, vis.in_image, *out_fits,
                                  lines=lines), vis


def observation_from_lines(
    l_left, l_right, model_rig: StereoRig, target: Target | None, oriented: bool, stop, usable,
    fits_left: ImageLineFit | None = None, fits_right: ImageLineFit | None = None, lines: bool = True,
) -> Observation:
    """The controller's :class:`Observation` from measured image lines ``(B, n, 3)`` of both cameras.

    Reconstructs with the controller's rig model, aligns signs with the target (sign rule
    ``v·v* > 0`` and ``(a, b)·(a*, b*) > 0``) unless the lines are oriented, and masks runs
    or lines that are not ``usable`` (``(B,)`` or ``(B, n)``) — NaN, never stale values.
    ``lines=False`` (the law reads no Plücker lines) computes only the conditioning and the
    validity of each line (the same numbers as the reconstruction's) and leaves ``v, w`` NaN.
    """
    if not lines:
        return _image_observation(l_left, l_right, model_rig, target, oriented, stop, usable, fits_left, fits_right)
    rec = model_rig.reconstruct(l_left, l_right, min_conditioning=stop.min_conditioning)
    ll, lr = l_left, l_right
    usable = np.asarray(usable, bool)
    valid = rec.valid & (usable[:, None] if usable.ndim == 1 else usable)
    align = target is not None and not oriented
    if align and valid.all():  # the signs alone (1 × s: the same numbers)
        k = _align(rec.v, target.v)
    else:
        k = np.where(valid, 1.0, np.nan)  # sign of each line (sign rule), NaN where not valid
        if align:
            k *= _align(rec.v, target.v)
    if align:  # (a sign of +1 everywhere leaves the same numbers: no product)
        sl, sr = _align_image(ll, target.l_left), _align_image(lr, target.l_right)
        if not (sl > 0).all():
            ll = ll * sl[..., None]
        if not (sr > 0).all():
            lr = lr * sr[..., None]
    v, w = rec.v, rec.w  # the reconstruction's own arrays: scaled in place
    if not (k == 1.0).all():
        k3 = k[..., None]
        v *= k3
        w *= k3
    return Observation(
        v=v,
        w=w,
        valid=valid,
        conditioning=rec.conditioning,
        l_left=ll,
        l_right=lr,
        fits_left=fits_left,
        fits_right=fits_right,
    )


def _image_observation(l_left, l_right, model_rig: StereoRig, target: Target | None, oriented: bool, stop, usable,
                       fits_left, fits_right) -> Observation:
    """:func:`observation_from_lines` without the Plücker lines: the conditioning
    ``|n_l × n_r| / (|n_l| |n_r|)`` of the interpretation planes and the validity, computed as in
    :meth:`StereoRig.reconstruct` (the same bits), the image lines' signs aligned with the target;
    ``v, w`` NaN (not reconstructed)."""
    nl, _ = model_rig.left.plane_parts(l_left)
    nr, _ = model_rig.right.plane_parts(l_right)
    with np.errstate(invalid="ignore", divide="ignore"):
        cond = norm(cross(nl, nr)) / (norm(nl) * norm(nr))
        valid = np.isfinite(cond) & (cond > stop.min_conditioning)
    cond = np.where(np.isfinite(cond), cond, 0.0)
    usable = np.asarray(usable, bool)
    valid &= usable[:, None] if usable.ndim == 1 else usable
    ll, lr = l_left, l_right
    if target is not None and not oriented:
        ll = ll * _align_image(ll, target.l_left)[..., None]
        lr = lr * _align_image(lr, target.l_right)[..., None]
    nan = np.full(np.shape(l_left), np.nan)
    return Observation(v=nan, w=nan, valid=valid, conditioning=cond, l_left=ll, l_right=lr,
                       fits_left=fits_left, fits_right=fits_right)
