"""``ibvs-chaumette``: stereo IBVS on Chaumette's Plücker image-line feature (thesis §4.2.1, eq. 4.1).

Feature, per line and camera: the normalised image line ``L = w/Δ = (L1, L2, L3)``
(``L1² + L2² = 1``) of :mod:`stereovs.features.line_plucker`, measured from the image line in
pixels (``Kᵀ l`` rescaled). Task ``e = (L − L*)`` over the ``n`` lines and both cameras
(``6n`` rows); law ``τ = −λ L̂⁺ e`` (§4.2) with the ``3 × 6`` matrix of eq. 4.1 *in our sign
convention* — the printed matrix with all signs changed and one typo corrected (see the
feature module) — moved to the rig frame by ``Ad(T_cam_rig)`` and stacked over both cameras
(Martinet & Cervera 2001).

Depth information: the matrix needs the line's camera-frame direction ``v`` and ``Δ``
(metres); the current matrix takes them from the stereo reconstruction in the observation,
the desired one from the target's lines. The thesis's figures 4.2–4.3 use λ = 0.45 and the
current matrix. Options: see :mod:`stereovs.control.ibvs_common`.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.ibvs_common import PerCameraIBVSLaw
from stereovs.features import line_plucker
from stereovs.features.stacking import (
    CameraMatrices,
    RigConstants,
    batch_last,
    camera_frame_lines_batched,
    image_lines_times_K,
)


def features(l_left, l_right, rc: RigConstants, out=None, work=None) -> np.ndarray:
    """``L = Kᵀl / |(Kᵀl)₁,₂|`` of the image lines ``(B, n, 3)`` (pixels) of both cameras,
    ``(B, n, 2, 3)`` (:func:`stereovs.features.line_plucker.from_image_lines`, by components):
    the batch-first view of the batch-last array ``out (3, 2, n, B)`` (allocated if None)."""
    m = image_lines_times_K(l_left, l_right, rc, work)
    n = np.hypot(m[0], m[1])
    n = np.where(n > 0, n, np.nan)
    if out is None:
        out = np.empty((3,) + n.shape)
    for j in range(3):
        np.divide(m[j], n, out=out[j])
    return out.T


def rig_interaction(v, w, s, rc: RigConstants, out=None, work=None) -> np.ndarray:
    """Matrices ``(B, n, 2, 3, 6)`` of the features ``s (B, n, 2, 3)`` of both cameras at the
    rig-frame lines ``(v, w) (B, n, 3)``, against the rig screw: eq. 4.1 in our sign
    (:func:`stereovs.features.line_plucker.interaction`) by components in each camera frame,
    then ``L_cam Ad(T_cam_rig)`` as one BLAS product per camera
    (:class:`stereovs.features.stacking.CameraMatrices`). The result is the batch-first view
    of ``out (6, 3, 2, n, B)`` (the batch-last view of a batch-first array; allocated if None).

    With ``P = I − L (L1, L2, 0)``, ``a`` a 3-vector and ``h = (L1, L2, 0) × a`` (a row ``x``
    times ``[a]×`` is ``x × a``), the rows of ``P [a]×`` are ``e_r × a − L_r h``: for
    ``a = v'/Δ`` (``v' = ±v_cam`` oriented like the image line, ``Δ = √(w1² + w2²)``) the
    translation block, for ``a = L`` the rotation block. ``Δ ≤ 1e-12`` (a line through the
    centre or with no image line): NaN matrix.
    """
    sT = batch_last(s)  # (3 components, 2 cameras, n, B)
    (vc, wc) = camera_frame_lines_batched(v, w, rc, work)  # (3, 2, n, B) each: R v, R w + t × R v
    s0, s1, s2 = sT
    sign = np.where(wc[0] * s0 + wc[1] * s1 + wc[2] * s2 < 0, -1.0, 1.0)
    delta = np.hypot(wc[0], wc[1])
    scale = sign / np.where(delta > line_plucker.EPS, delta, np.nan)
    B, n = sT.shape[3], sT.shape[2]
    cm = CameraMatrices(B, n, 3, work)
    X = cm.cam  # (6 columns, 3 rows, 2, n, B)
    for col, a in ((0, [scale * x for x in vc]), (3, [s0, s1, s2])):
        a0, a1, a2 = a
        h0, h1, h2 = s1 * a2, -(s0 * a2), s0 * a1 - s1 * a0  # (L1, L2, 0) × a
        for r, (e0, e1, e2) in enumerate(((0.0, -a2, a1), (a2, 0.0, -a0), (-a1, a0, 0.0))):  # e_r × a
            sr = sT[r]
            for jj, (ej, hj) in enumerate(((e0, h0), (e1, h1), (e2, h2))):
                np.subtract(ej, sr * hj, out=X[col + jj, r])
    return cm.to_rig(rc, out).T


class IBVSChaumette(PerCameraIBVSLaw):
    name = "ibvs-chaumette"
    summary = "stereo IBVS on the normalised image lines L = w/Δ (Chaumette's Plücker matrix): τ = −λ L̂⁺ e"
    thesis_ref = "§4.1.1 eq. 4.1, §4.2.1 (Fig. 4.2–4.3)"
    k = 3

    def features(self, l_left, l_right, out=None, work=None):
        return features(l_left, l_right, self.rc, out, work)

    def interaction(self, v, w, s, out=None, work=None):
        return rig_interaction(v, w, s, self.rc, out, work)


LAW = IBVSChaumette
