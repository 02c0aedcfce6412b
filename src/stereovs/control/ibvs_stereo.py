"""``ibvs-stereo``: IBVS with the thesis's stereo interaction matrix with observers (§4.1.2, eq. 4.4).

Feature, per line and camera: ``s = K⁻ᵀ (R ŵ + t × R v̂) = M⁻ᵀ (ŵ − c × v̂)``, the image line in
pixels with the precise scale fixed by the reconstructed ("observed") line ``(v̂, ŵ)``,
``|v̂| = 1`` (:mod:`stereovs.features.line_stereo`); the current ``s`` comes from the stereo
reconstruction in the observation (it is the measured image line, rescaled), ``s*`` from the
target's lines. Task ``e = (s − s*)`` (``6n`` rows); law ``τ = −λ L̂⁺ e`` (§4.2) with the
``6 × 6`` rank-4 block per line ``M⁻ᵀ [ [v̂]×, [ŵ]× − [c]×[v̂]× ]`` per camera — eq. 4.4 with
the opposite sign (the thesis's velocity convention) — which is already in the rig frame.
The thesis's figures 4.4–4.6 use λ = 0.25 and the current matrix (built from the observers).
Options: see :mod:`stereovs.control.ibvs_common`.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.ibvs_common import IBVSLaw, finite_lines
from stereovs.features import line_stereo


class IBVSStereo(IBVSLaw):
    name = "ibvs-stereo"
    summary = "stereo IBVS on the scaled image lines s = M⁻ᵀ(ŵ − c × v̂) (thesis eq. 4.4, rank 4 per line): τ = −λ L̂⁺ e"
    thesis_ref = "§4.1.2 eq. 4.4, §4.2.2 (Fig. 4.4–4.6)"
    k = 3

    def desired_features(self):
        return np.ascontiguousarray(line_stereo.rig_features(self.target.v[None], self.target.w[None], self.rc)[0])

    def desired_interaction(self):
        return np.ascontiguousarray(line_stereo.rig_interaction(self.target.v[None], self.target.w[None], self.rc)[0])

    def current_features(self, obs, out=None, work=None):
        v, w = finite_lines(obs.v, obs.w, obs.valid)
        return line_stereo.rig_features(v, w, self.rc, out)

    def current_interaction(self, obs, s, out=None, work=None):
        v, w = finite_lines(obs.v, obs.w, obs.valid)
        return line_stereo.rig_interaction(v, w, self.rc, out)


LAW = IBVSStereo
