"""``ibvs-rho-theta``: stereo IBVS on the ``(ρ, θ)`` image-line feature (thesis §4.1.1, eq. 4.2).

Feature, per line and camera: ``(ρ, θ)`` of the normalised image line
``x cos θ + y sin θ − ρ = 0`` (:mod:`stereovs.features.line_rho_theta`, oriented convention:
the measured lines are aligned with the target's, so ``θ − θ*`` is small and wrapped into
``(−π, π]``). Task ``e = (ρ − ρ*, θ − θ*)`` over the ``n`` lines and both cameras (``4n``
rows); law ``τ = −λ L̂⁺ e`` (§4.2) with ViSP's form of the matrix (the printed eq. 4.2 has a
typo and the opposite velocity sign), moved to the rig frame by ``Ad(T_cam_rig)`` and stacked
over both cameras.

Depth information: the matrix needs a plane ``(A, B, C, D)``, ``D ≠ 0``, through the 3D
line in each camera frame; we use the plane through the line perpendicular to its
interpretation plane (:func:`stereovs.features.line_rho_theta.plane_through_line`), built from
the stereo reconstruction in the observation (current) or the target's lines (desired).
The thesis simulates this feature only in passing (it states eq. 4.2 and 4.3 are the same
matrix); λ = 0.45 like its Chaumette figures. Options: see :mod:`stereovs.control.ibvs_common`.
"""

from __future__ import annotations

from stereovs.control.ibvs_common import PerCameraIBVSLaw
from stereovs.features import line_rho_theta


class IBVSRhoTheta(PerCameraIBVSLaw):
    name = "ibvs-rho-theta"
    summary = "stereo IBVS on (ρ, θ) of the normalised image lines (ViSP's line matrix): τ = −λ L̂⁺ e"
    thesis_ref = "§4.1.1 eq. 4.2, §4.2"
    k = 2

    def features(self, l_left, l_right, out=None, work=None):
        return line_rho_theta.stereo_features(l_left, l_right, self.rc, out, work)

    def interaction(self, v, w, s, out=None, work=None):
        return line_rho_theta.stereo_rig_interaction(v, w, s, self.rc, out)

    def feature_error(self, s, s_star, out=None):
        return line_rho_theta.stereo_error(s, s_star, out)


LAW = IBVSRhoTheta
