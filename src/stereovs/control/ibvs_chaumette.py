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
from stereovs.features import line_plucker, stacking


def _oriented_interaction(v, w, s, cam) -> np.ndarray:
    """Matrix of the feature ``s`` (oriented image line) at rig-frame lines ``(v, w)``, rig screw."""
    vc, wc = stacking.camera_frame_lines(v, w, cam)
    sign = np.where(np.sum(wc * s, axis=-1) < 0, -1.0, 1.0)[..., None]
    delta = np.hypot(wc[..., 0], wc[..., 1])
    L = line_plucker.interaction(s, sign * vc, delta, on_degenerate="nan")
    return stacking.to_rig_frame(L, cam)


class IBVSChaumette(PerCameraIBVSLaw):
    name = "ibvs-chaumette"
    summary = "stereo IBVS on the normalised image lines L = w/Δ (Chaumette's Plücker matrix): τ = −λ L̂⁺ e"
    thesis_ref = "§4.1.1 eq. 4.1, §4.2.1 (Fig. 4.2–4.3)"
    k = 3

    camera_features = staticmethod(line_plucker.from_image_lines)
    camera_interaction = staticmethod(_oriented_interaction)


LAW = IBVSChaumette
