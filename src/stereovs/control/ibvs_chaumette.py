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
from stereovs.features.stacking import RigConstants, batch_last, image_lines_times_K, moments_about_centres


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


def rig_interaction(v, w, s, rc: RigConstants, out=None) -> np.ndarray:
    """Matrices ``(B, n, 2, 3, 6)`` of the features ``s (B, n, 2, 3)`` of both cameras at the
    rig-frame lines ``(v, w) (B, n, 3)``, against the rig screw: eq. 4.1 in our sign
    (:func:`stereovs.features.line_plucker.interaction`) times ``Ad(T_cam_rig)``, written
    directly in the rig frame: the batch-first view of the batch-last array
    ``out (6, 3, 2, n, B)`` (columns, rows, cameras, lines, runs; allocated if None, may be
    the transposed view of a batch-first array).

    With ``P = I − L (L1, L2, 0)``, ``Q = P R`` (rows ``Q_r``), ``v' = ±v`` oriented like the
    image line, ``s_rig = Rᵀ L``, ``c`` the camera centre and ``Δ`` as in eq. 4.1
    (``[R a]× R = R [a]×`` and ``Rᵀ t = −c``)::

        L_s Ad = Q [ [v']×/Δ,  [s_rig]× − [v']×[c]×/Δ ]
        row r:  ( u_r/Δ,  Q_r × s_rig − (u_r/Δ) × c ),    u_r = Q_r × v'

    ``Δ ≤ 1e-12`` (a line through the centre or with no image line): NaN matrix.
    """
    vT, sT = batch_last(v), batch_last(s)  # (3, n, B), (3 components, 2 cameras, n, B)
    wp = moments_about_centres(vT, batch_last(w), rc)  # (2, n, B) each
    s0, s1, s2 = sT
    R = [[rc.r(i, j) for j in range(3)] for i in range(3)]
    sr = [R[0][j] * s0 + R[1][j] * s1 + R[2][j] * s2 for j in range(3)]  # Rᵀ s
    sign = np.where(wp[0] * sr[0] + wp[1] * sr[1] + wp[2] * sr[2] < 0, -1.0, 1.0)  # (R w')·s
    delta = np.hypot(R[0][0] * wp[0] + R[0][1] * wp[1] + R[0][2] * wp[2],
                     R[1][0] * wp[0] + R[1][1] * wp[1] + R[1][2] * wp[2])
    inv = 1.0 / np.where(delta > line_plucker.EPS, delta, np.nan)
    vs = [sign * vi for vi in vT]
    q = [s0 * R[0][j] + s1 * R[1][j] for j in range(3)]  # q = L1 R_0 + L2 R_1
    c = [rc.c(j) for j in range(3)]
    if out is None:
        out = np.empty((6,) + sT.shape)
    for r in range(3):
        Q = [R[r][j] - sT[r] * q[j] for j in range(3)]  # row r of Q = P R
        for j in range(3):
            a, b = (j + 1) % 3, (j + 2) % 3
            u = Q[a] * vs[b]
            u -= Q[b] * vs[a]
            np.multiply(u, inv, out=out[j, r])
        uv = out[:3, r]  # u_r / Δ
        for j in range(3):
            a, b = (j + 1) % 3, (j + 2) % 3
            t = Q[a] * sr[b]
            t -= Q[b] * sr[a]
            t -= uv[a] * c[b]
            t += uv[b] * c[a]
            out[3 + j, r] = t
    return out.T


class IBVSChaumette(PerCameraIBVSLaw):
    name = "ibvs-chaumette"
    summary = "stereo IBVS on the normalised image lines L = w/Δ (Chaumette's Plücker matrix): τ = −λ L̂⁺ e"
    thesis_ref = "§4.1.1 eq. 4.1, §4.2.1 (Fig. 4.2–4.3)"
    k = 3

    def features(self, l_left, l_right, out=None, work=None):
        return features(l_left, l_right, self.rc, out, work)

    def interaction(self, v, w, s, out=None):
        return rig_interaction(v, w, s, self.rc, out)


LAW = IBVSChaumette
