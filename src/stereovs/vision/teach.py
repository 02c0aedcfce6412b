"""Teaching the desired view: lines detected, tracked over K frames, averaged, kept if well conditioned.

:func:`teach` takes stereo frames seen at the desired rig pose (the rig does not move):

1. the first good frame is detected — every stereo line pair
   (:func:`detect_start`: the real-image stereo matcher when it is installed, else
   :meth:`StereoLineTracker.initialise` without a model) — and its lines are then tracked
   with the sub-pixel tracker in the next frames (``max_frames`` good frames in all, default
   10);
2. each line's two image lines are averaged over the frames where it was tracked (same
   orientation, renormalised to ``a² + b² = 1``) and reconstructed once (eq. 2.3–2.4), so the
   taught 3D line and its image lines agree exactly;
3. lines tracked in fewer than half the frames, or with a mean conditioning below
   ``min_conditioning`` (nearly parallel to the baseline, §2.3.6), are dropped.

The quality figures are the spread over the frames: ``direction_std_deg`` (RMS angle of the
per-frame directions to the average) and ``moment_std_m`` (RMS distance of the per-frame
moments to the average), with ``frames_seen``.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry.vec import dot, norm
from stereovs.vision import stereo_match
from stereovs.vision.grey import grey
from stereovs.vision.pipeline import StereoLines, StereoLineTracker
from stereovs.vision.target import TaughtTarget
from stereovs.vision.track import TrackConfig

__all__ = ["teach", "detect_start", "DEFAULT_MAX_FRAMES"]

#: frames averaged when ``--frames`` is not given
DEFAULT_MAX_FRAMES = 10


def detect_start(tracker: StereoLineTracker, calib, left, right, smooth_sigma_px: float = 1.0) -> StereoLines:
    """(Re)start ``tracker`` on every stereo line of a frame (no model): detection + stereo matching.

    The matched pairs of :func:`stereovs.vision.stereo_match.detect_stereo_lines` (the same
    path as ``stereovs detect``) seed the tracker, their polarities kept. The lines are
    oriented with the brighter side on the positive side of the left image line. ``smooth_sigma_px`` > 0: the detection runs on
    copies smoothed by a Gaussian of that σ (LSD breaks noisy edges into pieces), then the
    lines are measured again by the sub-pixel tracker in the images as given.
    """
    if smooth_sigma_px > 0:
        import cv2

        ks = 2 * int(np.ceil(3 * smooth_sigma_px)) + 1
        sl, sr = (cv2.GaussianBlur(grey(im), (ks, ks), smooth_sigma_px) for im in (left, right))
        res = detect_start(tracker, calib, sl, sr, 0.0)
        return tracker.update(left, right) if len(res) else res
    W, H = tracker.rig.left.width, tracker.rig.left.height
    settings = stereo_match.StereoMatchSettings.for_image(W, H, min_length_px=tracker.min_length,
                                                          max_lines=tracker.max_lines, detector=tracker.detector)
    found = stereo_match.detect_stereo_lines(calib, left, right, settings)
    seg_l = np.asarray(found.seg_left, float).reshape(-1, 2, 2)
    if len(seg_l) == 0:
        return tracker.initialise(left, right, model_image_segments=(np.zeros((0, 2, 2)), np.zeros((0, 2, 2))))
    pol_l = np.asarray(found.polarity_left, float)
    pol_r = np.asarray(found.polarity_right, float)
    seg_r = np.asarray(found.seg_right, float).reshape(-1, 2, 2)
    # orient each pair with the brighter side positive in the left image
    flip = pol_l < 0
    seg_l = np.where(flip[:, None, None], seg_l[:, ::-1], seg_l)
    seg_r = np.where(flip[:, None, None], seg_r[:, ::-1], seg_r)
    pol_r = np.where(flip, -pol_r, pol_r)
    pol_l = np.abs(pol_l)
    return tracker.initialise(left, right, model_image_segments=(seg_l, seg_r),
                              polarity=(np.sign(pol_l), np.sign(pol_r)), max_distance=5.0)


def teach(frames: Iterable, calibration, *, max_frames: int | None = DEFAULT_MAX_FRAMES,
          min_conditioning: float = 0.03, min_length: float = 40.0, max_lines: int | None = 8,
          source: str = "", detector: str = "lsd", blur_sigma_px: float = 1.0) -> TaughtTarget:
    """Teach the target from stereo frames (objects with ``ok``, ``left``, ``right``) at the desired pose.

    ``calibration``: a :class:`StereoCalibration` or a :class:`StereoRig`; ``max_frames``:
    good frames averaged (None: all); ``max_lines``: the longest stereo lines kept at
    detection; ``blur_sigma_px``: the largest optical blur the sub-pixel tracker expects
    (:class:`TrackConfig` ``blur_sigma``; use the same value to track). Raises ConfigError when
    no frame is usable or fewer than two lines remain.
    """
    if max_frames is not None and (isinstance(max_frames, bool) or int(max_frames) < 1):
        raise ConfigError(f"teach: --frames must be a positive integer, got {max_frames!r}")
    if isinstance(blur_sigma_px, bool) or not (0 <= float(blur_sigma_px) <= 10):
        raise ConfigError(f"teach: blur_sigma_px must be in [0, 10] px, got {blur_sigma_px!r}")
    tracker = StereoLineTracker(calibration, TrackConfig(blur_sigma=float(blur_sigma_px)), detector=detector,
                                min_length=min_length, max_lines=max_lines)
    rig = tracker.rig
    ll, lr, segl, segr, cond, seen = [], [], [], [], [], []
    n_good, skipped = 0, []
    for fr in frames:
        if max_frames is not None and n_good >= int(max_frames):
            break
        if not fr.ok:
            skipped.append(f"frame {fr.index}: {fr.error or 'missing image'}")
            continue
        left, right = grey(fr.left), grey(fr.right)
        try:
            res = detect_start(tracker, calibration, left, right) if n_good == 0 else tracker.update(left, right)
        except StereovsError as exc:
            raise ConfigError(f"teach: frame {fr.index}: {exc}") from None
        if n_good == 0 and len(res) < 2:
            raise ConfigError(f"teach: frame {fr.index}: {len(res)} stereo line(s) detected, a target needs at least 2 "
                              "(is the object in both images, with enough contrast?)")
        ok = ~res.lost
        nan3 = np.where(ok[:, None], 0.0, np.nan)
        ll.append(res.l_left + nan3)
        lr.append(res.l_right + nan3)
        segl.append(res.left_segments + nan3[:, :, None])
        segr.append(res.right_segments + nan3[:, :, None])
        cond.append(np.where(ok, res.conditioning, np.nan))
        seen.append(ok)
        n_good += 1
    if n_good == 0:
        why = "; ".join(skipped[:3]) or "the source is empty"
        raise ConfigError(f"teach: no usable stereo frame ({why})")
    seen_a = np.array(seen)
    count = seen_a.sum(0)
    with np.errstate(invalid="ignore"):
        c_mean = np.nanmean(np.where(seen_a, np.array(cond), np.nan), axis=0) if count.any() else np.zeros(len(count))
    keep = (count >= max(1, (n_good + 1) // 2)) & (np.nan_to_num(c_mean) >= min_conditioning)
    if keep.sum() < 2:
        raise ConfigError(f"teach: {int(keep.sum())} line(s) tracked in at least half of {n_good} frame(s) with "
                          f"conditioning ≥ {min_conditioning:g}; a target needs at least 2")
    keep &= ~_duplicates(np.array(ll), np.array(lr), np.array(segl), rig, keep)
    mean_l = _mean_lines(np.array(ll)[:, keep])
    mean_r = _mean_lines(np.array(lr)[:, keep])
    rec = rig.reconstruct(mean_l, mean_r, min_conditioning=0.0)
    if not np.all(rec.valid):
        raise ConfigError("teach: an averaged line cannot be reconstructed (parallel to the baseline)")
    seg_l = np.nanmean(np.array(segl)[:, keep], axis=0)
    seg_r = np.nanmean(np.array(segr)[:, keep], axis=0)
    from stereovs.vision.associate import endpoints_3d

    X = endpoints_3d(rig, rec.v, rec.w, seg_l)
    # spread over the frames, from the per-frame reconstructions
    per = rig.reconstruct(np.array(ll)[:, keep], np.array(lr)[:, keep], min_conditioning=0.0)
    s = np.where(dot(per.v, rec.v[None]) < 0, -1.0, 1.0)[..., None]
    ang = np.degrees(np.arccos(np.clip(dot(per.v * s, rec.v[None]), -1.0, 1.0)))
    dw = norm(per.w * s - rec.w[None])
    with np.errstate(invalid="ignore"):
        dstd = np.sqrt(np.nanmean(ang**2, axis=0))
        wstd = np.sqrt(np.nanmean(dw**2, axis=0))
    pol_l, pol_r = tracker.polarity[0][keep], tracker.polarity[1][keep]
    return TaughtTarget(
        v=rec.v, w=rec.w - dot(rec.w, rec.v)[:, None] * rec.v, endpoints=X, l_left=mean_l, l_right=mean_r,
        seg_left=seg_l, seg_right=seg_r,
        polarity_left=np.where(pol_l < 0, -1.0, 1.0), polarity_right=np.where(pol_r < 0, -1.0, 1.0),
        conditioning=np.clip(rec.conditioning, 0.0, 1.0), direction_std_deg=np.nan_to_num(dstd),
        moment_std_m=np.nan_to_num(wstd), frames_seen=count[keep].astype(float), n_frames=n_good,
        image_size=(int(rig.left.width), int(rig.left.height)),
        calibration=str(getattr(calibration, "source", "") or ""), source=str(source),
        extra={"skipped_frames": skipped} if skipped else {},
    )


def _duplicates(ll, lr, segl, rig, keep, max_angle_deg: float = 2.0, max_distance_m: float = 0.01) -> np.ndarray:
    """Lines ``(n,)`` lying on a longer kept line (angle and moment distance within the bounds):
    the pieces of one edge broken by the detector."""
    dup = np.zeros(ll.shape[1], bool)
    k = np.flatnonzero(keep)
    if len(k) < 2:
        return dup
    rec = rig.reconstruct(_mean_lines(ll[:, k]), _mean_lines(lr[:, k]), min_conditioning=0.0)
    seg = np.nanmean(segl[:, k], axis=0)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
    c = rec.v @ rec.v.T
    d = np.linalg.norm(rec.w[:, None] - np.where(c < 0, -1.0, 1.0)[..., None] * rec.w[None], axis=-1)
    same = (np.abs(c) >= np.cos(np.radians(max_angle_deg))) & (d <= max_distance_m)
    np.fill_diagonal(same, False)
    i = np.arange(len(k))
    longer = (length[None, :] > length[:, None]) | ((length[None, :] == length[:, None]) & (i[None] < i[:, None]))
    dup[k] = np.any(same & longer, axis=1)
    return dup


def _mean_lines(L) -> np.ndarray:
    """Average ``(F, n, 3)`` oriented image lines over the frames (NaN rows ignored), ``a² + b² = 1``."""
    m = np.nanmean(L, axis=0)
    return m / np.hypot(m[:, 0], m[:, 1])[:, None]
