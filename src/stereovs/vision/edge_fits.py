"""Line-fit summaries of tracked edges (:class:`~stereovs.geometry.image_lines.ImageLineFit` fields).

The image-in-the-loop measurer reports, with every measured image line, the fit that the
laws' noise models read: the inlier points' centroid and spread along the line, their
count and the residual. A rod's axis line gets one from its two silhouettes' fits.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FIT_SHAPES", "tracked_fits", "take_fits", "expand_mask", "combine_fits"]

#: the ImageLineFit fields and their trailing shapes
FIT_SHAPES = {"line": (3,), "centroid": (2,), "direction": (2,), "spread": (), "count": (), "residual_rms": ()}


def tracked_fits(q) -> dict:
    """ImageLineFit fields ``(M, …)`` of the tracked edges: the inlier points about the tracked line."""
    pts = q.points
    inl = q.inliers & np.isfinite(pts[..., 0]) & np.isfinite(pts[..., 1])
    P = np.where(inl[..., None], pts, 0.0)
    n = inl.sum(-1).astype(float)  # the count (exact: an integer)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = P.sum(-2) / n[:, None]
        l = q.lines
        d = np.empty((len(l), 2))
        d[:, 0] = l[:, 1]
        np.negative(l[:, 0], out=d[:, 1])
        # abscissa along the line, by components (the two-term sum of an einsum over k)
        along = (P[..., 0] - c[:, 0:1]) * d[:, 0:1]
        along += (P[..., 1] - c[:, 1:2]) * d[:, 1:2]
        np.copyto(along, 0.0, where=~inl)
        along *= along
        spread = np.sqrt(along.sum(-1) / n)
    return {"line": l, "centroid": c, "direction": d, "spread": spread, "count": n, "residual_rms": q.rms}


def take_fits(f: dict, idx) -> dict:
    """The fits ``idx`` (indices or a slice) of a fit summary."""
    return {k: v[idx] for k, v in f.items()}


def expand_mask(mask, like):
    """``mask (M,)`` with trailing axes to broadcast against ``like (M, …)``."""
    return mask.reshape(mask.shape + (1,) * (np.ndim(like) - 1))


def combine_fits(l0, fp: dict, fm: dict, single=None) -> dict:
    """A fit summary of a rod's axis line from its two silhouettes' fits.

    Centroid: the mean of the two centroids projected on the axis line; spread: the mean;
    count: ``4 / (1/n₊ + 1/n₋)``, the number of points with the silhouettes' noise that would
    give the axis line's variance (the axis is the mean of two independent edges), or the
    seen silhouette's count where ``single`` (one silhouette; ``fp`` = ``fm`` = its fit);
    residual: the RMS of the two.
    """
    d = np.stack([l0[:, 1], -l0[:, 0]], -1)
    c = 0.5 * (fp["centroid"] + fm["centroid"])
    c = c - (np.sum(l0[:, :2] * c, -1) + l0[:, 2])[:, None] * l0[:, :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        count = 4.0 / (1.0 / fp["count"] + 1.0 / fm["count"])
    if single is not None:
        count = np.where(single, fp["count"], count)
    return {"line": l0, "centroid": c, "direction": d, "spread": 0.5 * (fp["spread"] + fm["spread"]), "count": count,
            "residual_rms": np.sqrt(0.5 * (fp["residual_rms"] ** 2 + fm["residual_rms"] ** 2))}
