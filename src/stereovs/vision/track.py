"""Sub-pixel tracking of image lines around their predictions (batch over lines and images).

Method, for each predicted segment ``p0 → p1`` (pixels, OpenCV centres):

1. **Sampling.** The segment, extended by ``extend`` px at both ends, is sampled at every
   integer row (lines closer to vertical) or column (closer to horizontal), at most
   ``max_samples`` per line. At each sample the search runs along the image axis closest to
   the line normal (the *minor* axis), so the profile is read at pixel centres without any
   interpolation.
2. **Edge search.** The profile is read over ``±(search_radius + window)`` px; the edge is
   the largest intensity step of the expected polarity within ``±search_radius`` px of the
   prediction.
3. **Sub-pixel edge (area estimator).** In a window of ``2W + 2`` pixels around the step,
   with the plateau levels ``L0`` (start) and ``L1`` (end) estimated from the two outer
   pixels of each side, the edge position is ``x_a − ½ + Σ (I_i − L1)/(L0 − L1)``. For a
   straight edge seen through pixels that integrate the light over their area (any
   symmetric blur), the sum along a row is exactly linear in the edge position, so this
   estimator has no phase bias, unlike a parabola on the gradient. ``W`` grows with the
   expected blur and the obliquity of the edge to the row.
4. **Robust refit.** Points whose plateaus are not flat or whose step is too weak are
   rejected; the line is refitted by TLS with Tukey's biweight
   (:func:`stereovs.vision.fit.fit_tukey`); the segment end points are the extreme inliers.
5. **Quality and loss.** Per line: inliers, inlier ratio (inliers / samples inside the
   predicted segment), contrast (median step, grey levels), residual RMS (px), and a
   ``lost`` flag with a reason: ``out_of_image`` (less than ``min_length`` px of the
   prediction inside the image), ``few_inliers``, ``low_contrast``, ``occluded`` (less than
   ``min_length`` px left outside the occluders). A lost line keeps NaN lines and segments:
   never a stale value.

**Occluders** (optional, model-based visibility): convex image polygons per line — e.g. the
predicted outlines of the *other* parts of a tracked object. A sample whose estimator window
(``±(W + plateau + 1)`` px along the search axis around the predicted edge point) meets an
occluder dilated by ``occluder_margin`` px (default: the half-width of the occluder's blurred
edge) is not measured and not expected: edges hidden by, or merging with, another part are
measured on their visible length only, and no window reads another part's edge.

Polarity: ``+1`` when the image is brighter on the positive side of the oriented line
(``a x + b y + c > 0``), ``−1`` when darker, ``0`` unknown (estimated from the image).
Output lines keep the orientation of the predicted segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stereovs.errors import GeometryError
from stereovs.vision import fit

__all__ = ["TrackConfig", "LineMeasurement", "track_lines", "REASONS", "default_occluder_margin"]

#: Loss reasons, index = code in :attr:`LineMeasurement.reason_code`.
REASONS = ("ok", "out_of_image", "few_inliers", "low_contrast", "occluded")


@dataclass(frozen=True)
class TrackConfig:
    """Tracker parameters (pixels unless stated).

    ``search_radius``: max distance of the edge from its prediction along the search axis;
    ``blur_sigma``: largest expected optical blur σ (sets the estimator window);
    ``extend``: length sampled beyond each predicted end (lets segments grow back);
    ``max_samples``: samples per line (a stride is used beyond);
    ``min_contrast`` (grey levels), ``min_inliers``, ``min_inlier_ratio``, ``min_length``:
    loss thresholds; ``tukey_c``, ``min_scale`` (px), ``iterations``: robust refit;
    ``plateau``: pixels averaged on each side of an edge for its two grey levels.
    """

    search_radius: float = 6.0
    blur_sigma: float = 1.5
    extend: float = 3.0
    max_samples: int = 400
    min_contrast: float = 12.0
    min_inliers: int = 15
    min_inlier_ratio: float = 0.3
    min_length: float = 20.0
    tukey_c: float = fit.TUKEY_C
    min_scale: float = 0.05
    iterations: int = 4
    plateau: int = 4

    def __post_init__(self):
        for k in ("search_radius", "extend", "min_contrast", "min_length", "min_scale"):
            if not (getattr(self, k) >= 0):
                raise GeometryError(f"TrackConfig: {k} must be ≥ 0, got {getattr(self, k)}")
        if self.search_radius < 1 or self.max_samples < 2 or self.blur_sigma < 0 or self.plateau < 1:
            raise GeometryError(
                f"TrackConfig: need search_radius ≥ 1, max_samples ≥ 2, blur_sigma ≥ 0, plateau ≥ 1; got "
                f"{self.search_radius}, {self.max_samples}, {self.blur_sigma}, {self.plateau}"
            )


@dataclass(frozen=True)
class LineMeasurement:
    """Batch result of :func:`track_lines` for ``M`` lines (NaN lines/segments when lost).

    ``lines (M, 3)`` oriented like the predictions; ``segments (M, 2, 2)``; ``polarity (M,)``;
    ``n_inliers``, ``n_expected`` (samples inside the predicted segment and the image),
    ``inlier_ratio``, ``contrast`` (grey levels), ``rms`` (px), ``lost`` (bool),
    ``reason_code`` (index in :data:`REASONS`); ``points``/``inliers`` the edge points
    ``(M, N, 2)`` and their mask (for diagnostics); ``centroid (M, 2)`` and ``spread (M,)``
    the inliers' centroid and RMS abscissa along the line (px; the fields of
    :func:`stereovs.vision.edge_fits.tracked_fits`, NaN when lost).
    """

    lines: np.ndarray
    segments: np.ndarray
    polarity: np.ndarray
    n_inliers: np.ndarray
    n_expected: np.ndarray
    inlier_ratio: np.ndarray
    contrast: np.ndarray
    rms: np.ndarray
    lost: np.ndarray
    reason_code: np.ndarray
    points: np.ndarray = field(repr=False)
    inliers: np.ndarray = field(repr=False)
    centroid: np.ndarray = field(repr=False, default=None)
    spread: np.ndarray = field(repr=False, default=None)

    @property
    def reasons(self) -> list[str]:
        return [REASONS[int(k)] for k in self.reason_code]

    def __len__(self) -> int:
        return len(self.lines)

    def select(self, idx) -> "LineMeasurement":
        """Sub-batch of lines ``idx``."""
        return LineMeasurement(**{k: None if (v := getattr(self, k)) is None else v[idx] for k in self.__dataclass_fields__})


def _image_list(images) -> list[np.ndarray]:
    """The images as a list of 2D arrays of one size (not stacked: the profiles are read from each)."""
    if isinstance(images, np.ndarray) and images.ndim == 2:
        return [images]
    imgs = [np.asarray(im) for im in images]
    if not imgs:
        raise GeometryError("track_lines: no image")
    shapes = {im.shape for im in imgs}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise GeometryError(f"track_lines: images must be 2D grey images of one size, got {sorted(shapes)}")
    return imgs


def default_occluder_margin(cfg: TrackConfig) -> float:
    """Dilation (px) of the occluders: the half-width of their own blurred edge, ``⌈3 σ_psf⌉``."""
    psf = np.sqrt(cfg.blur_sigma**2 + 1.0 / 12.0)
    return float(np.ceil(3.0 * psf))


def _occluder_planes(occluders, M):
    """Half-planes ``(M, Q, E, 3)`` (outward unit normals, offsets) of convex occluders and the mask
    ``(M, Q)`` of real ones."""
    fast = _uniform_planes(occluders, M)
    return fast if fast is not None else _general_planes(occluders, M)


def _general_planes(occluders, M):
    """:func:`_occluder_planes` for ragged occluders (any number of polygons and vertices per line)."""
    rows = []
    for i in range(M):
        polys = [] if occluders is None or occluders[i] is None else list(np.asarray(occluders[i], float).reshape(-1, *np.shape(occluders[i])[-2:]))
        planes = []
        for P in polys:
            if P.ndim != 2 or P.shape[1] != 2 or len(P) < 3 or not np.all(np.isfinite(P)):
                raise GeometryError(f"track_lines: occluders of line {i} must be convex polygons (V ≥ 3, 2) of finite pixels")
            Q = np.roll(P, -1, axis=0)
            area = 0.5 * np.sum(P[:, 0] * Q[:, 1] - Q[:, 0] * P[:, 1])
            d = Q - P
            L = np.hypot(d[:, 0], d[:, 1])
            keep = L > 1e-9
            if abs(area) < 1e-9 or keep.sum() < 3:
                continue
            nrm = np.sign(area) * np.stack([d[:, 1], -d[:, 0]], -1)[keep] / L[keep, None]  # outward
            planes.append(np.column_stack([nrm, -np.sum(nrm * P[keep], -1)]))
        rows.append(planes)
    Q = max((len(r) for r in rows), default=0)
    E = max((len(p) for r in rows for p in r), default=0)
    out = np.zeros((M, max(Q, 1), max(E, 1), 3))
    used = np.zeros((M, max(Q, 1)), bool)
    for i, r in enumerate(rows):
        for q, p in enumerate(r):
            out[i, q, : len(p)] = p
            out[i, q, len(p) :] = p[0]  # repeat a real plane (max over planes unchanged)
            used[i, q] = True
    return out, used


def _uniform_planes(occluders, M):
    """Vectorised :func:`_occluder_planes` when every line has None or the same ``(Q, V, 2)`` array."""
    shapes = {np.shape(o) for o in occluders if o is not None}
    if len(shapes) != 1:
        return None
    shape = next(iter(shapes))
    if len(shape) != 3 or shape[-1] != 2 or shape[1] < 3:
        return None
    has = np.array([o is not None for o in occluders])
    P = np.zeros((M,) + shape)
    P[has] = np.stack([np.asarray(o, float) for o in occluders if o is not None])
    if not np.all(np.isfinite(P)):
        return None
    Q = np.roll(P, -1, axis=-2)
    area = 0.5 * np.sum(P[..., 0] * Q[..., 1] - Q[..., 0] * P[..., 1], -1)  # (M, Q)
    d = Q - P
    L = np.hypot(d[..., 0], d[..., 1])
    if np.any(has[:, None, None] & (L <= 1e-9)):
        return None  # repeated vertices: the general path drops those edges
    with np.errstate(invalid="ignore", divide="ignore"):
        nrm = np.sign(area)[..., None, None] * np.stack([d[..., 1], -d[..., 0]], -1) / L[..., None]
    planes = np.concatenate([nrm, -np.sum(nrm * P, -1, keepdims=True)], -1)
    used = has[:, None] & (np.abs(area) >= 1e-9)
    return np.where(used[..., None, None], planes, 0.0), used


def _argmax_rows(X) -> np.ndarray:
    """``np.argmax(X, axis=0)`` of a short, wide 2D array (the same indices, ties to the first):
    the column maxima, then the first row reaching them as the largest of the row weights
    ``J − j`` where ``X[j] == max`` (three passes over small integers; numpy's argmax over a
    leading axis works column by column, several times slower on ``(2S + 2, M·N)``). Columns
    with a NaN (their maximum is NaN, no row reaches it) are left to np.argmax."""
    J = len(X)
    eq = X == X.max(0)
    wt = np.arange(J, 0, -1, dtype=np.uint8 if J < 256 else np.uint32)[:, None]
    eq = eq.view(np.uint8) * wt if J < 256 else eq * wt
    jd = J - eq.max(0).astype(np.intp)
    miss = jd == J
    if miss.any():
        jd[miss] = np.argmax(X[:, miss], 0)
    return jd


def _profiles(images, groups, base, K) -> np.ndarray:
    """The profiles ``(K, M, N)`` float32, ``P[j, i, k] = image[base[i, k] + j · step]`` in the
    flattened image of line ``i`` (``step`` 1 along a row, the width along a column).

    ``groups``: ``(image, step, lines)`` with ``lines`` a slice or an index array. One gather per
    group through a strided view of the image (``(K, size − (K − 1) step)``: row ``j`` starts
    ``j · step`` pixels in), indexed by the ``M × N`` profile starts only — no ``K × M × N`` index
    array. ``base`` must lie in the view (the caller clamps the starts); a group whose profiles
    are longer than the image (no view) is left at 0."""
    M, N = base.shape
    P = np.empty((K, M, N), np.float32)
    for img, st, lines in groups:
        n_start = img.size - (K - 1) * st
        if n_start <= 0:  # no view (profiles longer than the image): the caller reads these pixel by pixel
            P[:, lines] = 0.0
            continue
        view = np.ndarray((K, n_start), img.dtype, buffer=img, strides=(st * img.itemsize, img.itemsize))
        P[:, lines] = view[:, base[lines]]
    return P


def _measure(images, lines, seg, polarity, image_index, cfg: TrackConfig, min_contrast_pts, planes=None, margin=0.0):
    """Edge points for every sample of every line; returns points, valid, contrast, n_expected,
    vis_len (px in the image), open_len (px in the image and outside the occluders), sign.

    ``images``: a sequence of same-size 2D images. Layout: the profiles are ``(K, M, N)``
    (profile pixel, line, sample) so that every step runs over contiguous rows of all samples
    of all lines at once."""
    H, Wd = images[0].shape
    M = len(lines)
    # per line, in plain floats (a numpy call per quantity would cost more at a few lines): the
    # scan (rows: minor axis x), the sampled extent along the major axis (the segment extended
    # by ``extend`` px: the direction's component along the major axis is |n_minor|), the
    # stride, and the estimator's transition half-width ``Wi`` from the blur, stretched by the
    # obliquity of the edge to the axis
    psf3 = 3.0 * math.sqrt(cfg.blur_sigma**2 + 1.0 / 12.0)
    ext0, cap = float(cfg.extend), int(cfg.max_samples)
    per = []
    for (la, lb, lc), (x0, y0, x1, y1) in zip(lines.tolist(), seg.reshape(M, 4).tolist()):
        rs = abs(la) >= abs(lb)
        nmi, nma, m0, m1, dmaj, dmi = (la, lb, y0, y1, H, Wd) if rs else (lb, la, x0, x1, Wd, H)
        ami = abs(nmi)
        lo_s, hi_s = min(m0, m1), max(m0, m1)
        ext = ext0 * ami
        lo = max(math.ceil(lo_s - ext), 0)
        count = max(min(math.floor(hi_s + ext), dmaj - 1) - lo + 1, 0)
        stride = max(-(-count // cap), 1)
        # minor = −(n_major · major + c) / n_minor = q · major + q0
        per.append((rs, lo_s, hi_s, lo, stride, -(-count // stride), math.ceil(psf3 / ami), dmaj - 1, dmi - 1,
                    -nma / nmi, -lc / nmi, stride / max(ami, 1e-12), Wd if rs else 1, 1 if rs else Wd,
                    -1.0 if nmi < 0 else 1.0))
    cols = list(zip(*per)) if M else [()] * 15
    rowscan = np.array(cols[0], bool)
    lo_seg, hi_seg, q1, q0, len_px = (np.array(cols[i], float) for i in (1, 2, 9, 10, 11))
    lo, stride, n, Wi, dmaj1, dmin1, mult, stepl = (np.array(cols[i], np.int64) for i in (3, 4, 5, 6, 7, 8, 12, 13))
    sgn_minor = np.array(cols[14], float)  # sign of n_minor
    N = max(max(cols[5], default=0), 1)
    k = np.arange(N)
    major = lo[:, None] + k * stride[:, None]
    sampled = k < n[:, None]
    inseg = sampled & (major >= lo_seg[:, None]) & (major <= hi_seg[:, None])
    # predicted minor coordinate
    minor_pred = major * q1[:, None] + q0[:, None]
    # ``m`` plateau pixels on each side estimate the two grey levels
    m = int(cfg.plateau)
    S = int(np.ceil(cfg.search_radius))
    h = S + (max(cols[6]) if M else 0) + m + 1
    K = 2 * h + 1
    R = M * N
    centre = np.rint(minor_pred).astype(np.int64)
    start = centre - h  # minor index of profile pixel 0
    dmin = dmin1[:, None]
    # profile pixel j of a sample sits at ``base + j · step`` in its (flattened) image; samples
    # whose profile leaves the image read the clipped (nearest in-image) pixels instead
    maj = np.minimum(major, dmaj1[:, None])
    step = stepl[:, None]
    # profiles leaving the image along the minor axis (samples past a line's end are never
    # measured: they are left out)
    cross = sampled & ((start < 0) | (start > dmin - 2 * h))
    anycross = bool(cross.any())
    rowoff = maj * mult[:, None]
    # one gather per image and scan direction; the starts clamped into the strided view (only
    # samples not measured, or crossing ones, which are overwritten below, are moved)
    srcs = [np.ascontiguousarray(im).reshape(-1) for im in images]
    # (an image at most K − 1 px high has no column view: its column profiles all cross, and
    # are read pixel by pixel below)
    lim = np.array([max(srcs[0].size - (K - 1) * st - 1, 0) for st in cols[13]], np.int64)[:, None] if M else np.zeros((0, 1), np.int64)
    base = np.minimum(np.maximum(rowoff + start * step, 0), lim)
    groups = {}
    for i, (im, st) in enumerate(zip(np.asarray(image_index).tolist(), cols[13])):
        groups.setdefault((im, st), []).append(i)
    P = _profiles(srcs, [(srcs[im], st, slice(ix[0], ix[-1] + 1) if ix[-1] - ix[0] + 1 == len(ix) else np.array(ix))
                         for (im, st), ix in groups.items()], base, K)
    if anycross:
        # the clipped (nearest in-image) pixels instead
        mic = np.clip(start[cross][:, None] + np.arange(K), 0, np.broadcast_to(dmin, cross.shape)[cross][:, None])
        idx = rowoff[cross][:, None] + mic * np.broadcast_to(step, cross.shape)[cross][:, None]
        img_of = np.broadcast_to(np.asarray(image_index)[:, None], cross.shape)[cross]
        vals = np.empty(idx.shape, np.float32)
        for i, src in enumerate(srcs):
            sel = img_of == i
            if sel.any():
                vals[sel] = src[idx[sel]]
        P.transpose(1, 2, 0)[cross] = vals
    visible = inseg & (centre >= 0) & (centre <= dmin)
    vis_len = visible.sum(-1) * len_px
    hidden = None
    if planes is not None:
        # a sample is hidden when its estimator window — ±(W + plateau + 1) px along the minor
        # axis around the predicted edge point — meets an occluder dilated by ``margin``
        # (Cyrus–Beck clipping of the window against the occluder's half-planes)
        P_, used = planes
        xs = np.where(rowscan[:, None], minor_pred, major)
        ys = np.where(rowscan[:, None], major, minor_pred)
        f0 = (xs[:, :, None, None] * P_[:, None, :, :, 0] + ys[:, :, None, None] * P_[:, None, :, :, 1]
              + P_[:, None, :, :, 2]) - margin  # (M, N, Q, E)
        g = np.where(rowscan[:, None, None], P_[..., 0], P_[..., 1])[:, None]  # n · window direction
        Lw = (Wi + m + 1).astype(float)[:, None, None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            tb = -f0 / g
        upper = np.where(g > 0, tb, np.inf).min(-1)
        lower = np.where(g < 0, tb, -np.inf).max(-1)
        never = np.any((g == 0) & (f0 > 0), axis=-1)
        meets = ~never & (np.maximum(lower, -Lw[..., 0]) <= np.minimum(upper, Lw[..., 0]))
        hidden = np.any(used[:, None, :] & meets, axis=-1)
        sampled = sampled & ~hidden
        n_expected = (visible & ~hidden).sum(-1)
    else:
        n_expected = visible.sum(-1)
    open_len = n_expected * len_px

    # steps between j and j+1 (decrease along +minor) in the search range j ∈ [j0, j1)
    j0, j1 = h - S - 1, h + S + 1
    dP = P[j0:j1] - P[j0 + 1 : j1 + 1]  # (j1 − j0, M, N)
    # sign s: +1 when the intensity decreases along +minor at the edge
    s = -sgn_minor * np.sign(polarity)
    auto = polarity == 0
    if auto.any():
        # unknown polarity: majority sign of the strongest steps near the prediction
        da = dP[:, auto]
        jj = np.argmax(np.abs(da), 0)
        sg = np.sign(np.take_along_axis(da, jj[None], 0)[0])
        sg = np.where(sampled[auto], sg, 0.0)
        s[auto] = np.where(sg.sum(-1) >= 0, 1.0, -1.0)
    D = dP * s.astype(np.float32)[:, None]
    if anycross:
        # steps with a pixel outside the image are not candidates
        q = start[cross] + np.arange(j0, j1)[:, None]
        D[:, cross] = np.where((q >= 0) & (q + 1 <= np.broadcast_to(dmin, cross.shape)[cross]), D[:, cross], -np.inf)
    ar = np.arange(R).reshape(M, N)

    def at(X, idx):  # X[idx, line, sample] per sample, by flat indexing
        return X.reshape(-1)[idx * R + ar]

    jd = _argmax_rows(D.reshape(len(D), R)).reshape(M, N)
    Dmax = at(D, jd)
    jc = jd + j0
    # estimator window [aw, bw]: with jc ∈ [h − S − 1, h + S], 1 ≤ aw ≤ bw ≤ K − 2 (h covers it)
    aw = jc - (Wi + (m - 1))[:, None]
    bw = jc + (Wi + m)[:, None]
    Cz = np.empty((K + 1, M, N), P.dtype)
    Cz[0] = 0.0
    for i in range(K):  # running sums row by row: same order as np.cumsum, much faster on (K, R)
        np.add(Cz[i], P[i], out=Cz[i + 1])
    ia, ib = aw * R + ar, bw * R + ar  # flat indices of the window ends, row 0 of X
    c_a, c_am = Cz.reshape(-1)[ia], Cz.reshape(-1)[ia + m * R]
    c_b1, c_bm = Cz.reshape(-1)[ib + R], Cz.reshape(-1)[ib + (1 - m) * R]
    L0 = (c_am - c_a) / m
    L1 = (c_b1 - c_bm) / m
    inner = c_bm - c_am  # transition pixels only
    n_inner = (2 * Wi).astype(np.float32)[:, None]  # bw − aw + 1 − 2m transition pixels
    step_ = L0 - L1
    with np.errstate(invalid="ignore", divide="ignore"):
        usum = (inner - n_inner * L1) / step_  # plateau pixels contribute exactly m and 0
    e_minor = (start + aw) + (usum + (m - 0.5))
    contrast = s[:, None] * step_
    win_ok = (start + aw >= 0) & (start + bw <= dmin)
    Pf = P.reshape(-1)
    flatness = np.maximum(np.abs(Pf[ia] - Pf[ia + (m - 1) * R]), np.abs(Pf[ib] - Pf[ib - (m - 1) * R]))
    valid = sampled & win_ok & np.isfinite(Dmax) & (Dmax > 0) & (contrast >= min_contrast_pts)
    valid &= flatness <= 0.3 * contrast + 0.5 * min_contrast_pts
    valid &= (usum > -0.5) & (usum < n_inner + 0.5)
    pts = np.empty((M, N, 2))
    rs = rowscan[:, None]
    pts[..., 0] = np.where(rs, e_minor, major)
    pts[..., 1] = np.where(rs, major, e_minor)
    sign_pol = -s * sgn_minor  # polarity w.r.t. the oriented line
    return pts, valid, contrast, n_expected, vis_len, open_len, sign_pol


def track_lines(images, segments, polarity=None, image_index=None, config: TrackConfig | None = None,
                undistort=None, fit_segments=None, occluders=None, occluder_margin: float | None = None) -> LineMeasurement:
    """Measure ``M`` lines near their predicted segments ``(M, 2, 2)`` (pixels).

    ``images``: one grey image ``(H, W)`` or a sequence of same-size grey images (uint8 or
    float); ``image_index (M,)`` tells which image each line is in (default 0);
    ``polarity (M,)`` in {+1, −1, 0} relative to the oriented predictions ``p0 → p1``
    (default 0: estimated). Returns a :class:`LineMeasurement`.

    Lens distortion: ``segments`` are then given in raw (distorted) pixels, ``undistort``
    is a sequence (one per image) of callables or ``None`` mapping raw pixels ``(..., 2)``
    to ideal pixels; the edge points are undistorted before the fit, so the returned lines
    and segments are in ideal pixels, oriented like ``fit_segments`` (the predictions in
    ideal pixels; default ``segments``).

    ``occluders``: a sequence of ``M`` items, each None or an array ``(Q, V, 2)`` (or a list)
    of convex polygons in the pixels of that line's image (raw pixels with distortion);
    samples whose estimator window meets them, dilated by ``occluder_margin`` px (default
    :func:`default_occluder_margin`), are skipped (module doc).
    """
    cfg = config or TrackConfig()
    imgs = _image_list(images)
    seg = np.asarray(segments, float).reshape(-1, 2, 2)
    M = len(seg)
    pol = np.zeros(M) if polarity is None else np.broadcast_to(np.asarray(polarity, float), (M,)).copy()
    idx = np.zeros(M, int) if image_index is None else np.broadcast_to(np.asarray(image_index, int), (M,))
    if M and (idx.min() < 0 or idx.max() >= len(imgs)):
        raise GeometryError(f"track_lines: image_index out of range for {len(imgs)} image(s)")
    if M == 0:
        z = np.zeros(0)
        return LineMeasurement(np.zeros((0, 3)), np.zeros((0, 2, 2)), z, z.astype(int), z.astype(int), z, z, z,
                               z.astype(bool), z.astype(int), np.zeros((0, 1, 2)), np.zeros((0, 1), bool),
                               np.zeros((0, 2)), z)
    # per segment in plain floats: finite and not degenerate (else a placeholder), the oriented
    # line through it (fit.line_through: ∝ p0 × p1, a² + b² = 1)
    fin, sf, pl = [], [], []
    for x0, y0, x1, y1 in seg.reshape(M, 4).tolist():
        ok = math.isfinite(x0 + y0 + x1 + y1) and math.hypot(x1 - x0, y1 - y0) > 1e-6
        if not ok:
            x0, y0, x1, y1 = 0.0, 0.0, 1.0, 1.0
        la, lb, lc = y0 - y1, x1 - x0, x0 * y1 - y0 * x1
        nl = math.hypot(la, lb)
        fin.append(ok)
        sf.append((x0, y0, x1, y1))
        pl.append((la / nl, lb / nl, lc / nl))
    finite = np.array(fin)
    segf = np.array(sf).reshape(M, 2, 2)
    pred = np.array(pl).reshape(M, 3)
    if occluders is not None and len(occluders) != M:
        raise GeometryError(f"track_lines: {len(occluders)} occluder entries for {M} lines")
    planes = _occluder_planes(occluders, M) if occluders is not None else None
    margin = default_occluder_margin(cfg) if occluder_margin is None else float(occluder_margin)
    pts, valid, contrast, n_exp, vis_len, open_len, pol_meas = _measure(imgs, pred, segf, pol, idx, cfg, cfg.min_contrast,
                                                                        planes, margin)
    valid &= finite[:, None]
    if undistort is not None:
        pts = pts.copy()
        for k, f in enumerate(undistort):
            sel = idx == k
            if f is not None and np.any(sel):
                pts[sel] = f(pts[sel])
        if fit_segments is not None:
            fs = np.asarray(fit_segments, float).reshape(-1, 2, 2)
            pred = fit.line_through(fs[:, 0], fs[:, 1])
    lines, inl, rms, _, centroid, spread = fit.fit_tukey(pts, valid, c=cfg.tukey_c, min_scale=cfg.min_scale,
                                                          iterations=cfg.iterations, init=None, summary=True)
    # oriented like the predictions (fit.orient_lines)
    lines[lines[:, 0] * pred[:, 0] + lines[:, 1] * pred[:, 1] < 0] *= -1.0
    # segment ends: the extreme inliers' positions along the direction (b, −a) (fit.segment_endpoints)
    with np.errstate(invalid="ignore"):
        along = pts[..., 0] * lines[:, 1:2] - pts[..., 1] * lines[:, 0:1]
    s_lo = np.where(inl, along, np.inf).min(-1).tolist()
    s_hi = np.where(inl, along, -np.inf).max(-1).tolist()
    n_inl = inl.sum(-1)
    # median contrast of the inliers (fit.masked_median; 0 without inliers)
    N = inl.shape[-1]
    mids = np.empty((2, M), np.int64)
    np.floor_divide(n_inl - 1, 2, out=mids[0])
    np.maximum(mids[0], 0, out=mids[0])
    np.minimum(n_inl // 2, N - 1, out=mids[1])
    mids += np.arange(M) * N
    cs = np.sort(np.where(inl, contrast, np.inf), axis=-1).reshape(-1)
    con = (0.5 * (cs[mids[0]].astype(float) + cs[mids[1]])).tolist()
    # per line in plain floats: inlier ratio, loss reason (the last test that fails wins, in the
    # order of REASONS' priority: out_of_image, occluded, few_inliers, low_contrast), segment
    ratio, reason, segs = [], [], []
    nan4 = (np.nan,) * 4
    for (la, lb, lc), ni, ne, co, ol, vl, fi, lo_, hi_ in zip(lines.tolist(), n_inl.tolist(), n_exp.tolist(), con,
                                                             open_len.tolist(), vis_len.tolist(), finite.tolist(), s_lo, s_hi):
        r_ = ni / max(ne, 1) if ne > 0 else 0.0
        ratio.append(r_)
        if vl < cfg.min_length or not fi:
            reason.append(1)
        elif ol < cfg.min_length:
            reason.append(4)
        elif ni < cfg.min_inliers or r_ < cfg.min_inlier_ratio:
            reason.append(2)
        elif (co if ni > 0 else 0.0) < cfg.min_contrast:
            reason.append(3)
        else:
            reason.append(0)
        if reason[-1] or ni == 0:
            segs.append(nan4)
        else:
            fx, fy = -lc * la, -lc * lb  # closest point of the line to the origin
            segs.append((fx + lo_ * lb, fy - lo_ * la, fx + hi_ * lb, fy - hi_ * la))
    reason = np.array(reason)
    lost = reason > 0
    con = np.where(n_inl > 0, np.array(con), 0.0)
    segs = np.array(segs).reshape(M, 2, 2)
    polm = pol_meas
    if lost.any():
        lines[lost] = np.nan
        rms = np.where(lost, np.nan, rms)
        centroid = np.where(lost[:, None], np.nan, centroid)
        spread = np.where(lost, np.nan, spread)
        polm = np.where(lost, pol, pol_meas)
    return LineMeasurement(
        lines=lines, segments=segs, polarity=polm, n_inliers=n_inl, n_expected=n_exp, inlier_ratio=np.array(ratio),
        contrast=con, rms=rms, lost=lost, reason_code=reason, points=pts, inliers=inl, centroid=centroid, spread=spread,
    )


def with_config(config: TrackConfig | None, **changes) -> TrackConfig:
    """A copy of ``config`` (default :class:`TrackConfig`) with some fields changed."""
    return replace(config or TrackConfig(), **changes)
