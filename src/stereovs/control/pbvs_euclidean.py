"""``pbvs-euclidean``: PBVS on the pose estimated from lines (thesis §3.1, eq. 3.1–3.2).

With ``(R, t) = T_des_cur`` — the pose of the current rig frame in the desired rig frame,
estimated from the current and desired lines by :func:`stereovs.geometry.pose.estimate`
(§3.1.1) — the task is ``e = (e_V, e_Ω) = (Rᵀ t, θu)`` and the law (Malis 1998)::

    V = −λ_V Rᵀ t,        Ω = −λ_Ω θu

In the body-frame convention of ``docs/conventions.md`` this gives ``ṫ = −λ_V t`` (the rig
origin moves on a straight line to the goal) and ``θ̇u = −λ_Ω θu`` (decoupled, exponential).

Option ``refine``: refine the pose on the image residuals (LM, both cameras) before the law.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.geometry import pose, pose_refine, so3
from stereovs.geometry.vec import norm


def pose_from_observation(law: ControlLaw, obs: Observation, v_ref=None, w_ref=None, refine: bool = False):
    """``T_des_cur`` from the observation (lines not valid get zero weight); returns a PoseEstimate-like tuple
    ``(R, t, valid)``. Shared by the laws that need the Euclidean pose. The measurer's own estimate
    ``obs.T_des_cur`` is used when it gives one (against the law's target, without refinement)."""
    if obs.T_des_cur is not None and v_ref is None and w_ref is None and not refine:
        T = np.asarray(obs.T_des_cur, float)
        valid = np.all(np.isfinite(T), axis=(-2, -1))
        T = np.where(valid[..., None, None], T, np.eye(4))
        return T[..., :3, :3], T[..., :3, 3], valid
    v_ref = law.target.v if v_ref is None else v_ref
    w_ref = law.target.w if w_ref is None else w_ref
    wts = obs.valid.astype(float)
    if obs.valid.all():  # nothing to mask (np.where would copy the same values), unit weights
        v, w, wts = obs.v, obs.w, None
    else:
        v = np.where(obs.valid[..., None], obs.v, 0.0)
        w = np.where(obs.valid[..., None], obs.w, 0.0)
    # the servo case — one float reference (n, 3) for a batch (B, n, 3), finite by construction
    # (not-valid lines zeroed above) — skips the input checks of every iteration
    servo = (isinstance(v_ref, np.ndarray) and isinstance(w_ref, np.ndarray) and v_ref.dtype == w_ref.dtype == np.float64
             and v_ref.ndim == 2 and v.ndim == 3 and v_ref.shape == w_ref.shape == v.shape[1:])
    est = pose.estimate(v_ref, w_ref, v, w, weights=wts, sign_rule=False, residuals=False, checked=not servo)
    R, t, valid = est.R, est.t, est.valid
    if refine and obs.fits_left is not None and obs.fits_right is not None and np.all(obs.valid):
        ref = pose_refine.refine(R, t, v_ref, w_ref, law.rig, obs.fits_left, obs.fits_right)
        R, t = ref.R, ref.t
    return R, t, valid


class PBVSEuclidean(ControlLaw):
    name = "pbvs-euclidean"
    summary = "PBVS on the pose from lines: V = −λ Rᵀt, Ω = −λ θu (straight-line path)"
    thesis_ref = "§3.1, eq. 3.1–3.2; pose from lines §3.1.1"
    min_lines = 2
    options = {
        "refine": OptionSpec(bool, False, "refine the pose on image residuals (LM) before the law"),
    }

    def setup(self) -> None:
        self.needs_fits = self.opts["refine"]

    def step(self, obs: Observation, state):
        R, t, valid = pose_from_observation(self, obs, refine=self.opts["refine"])
        eV = np.einsum("...ji,...j->...i", R, t)  # Rᵀ t
        eW = so3.log(R, checked=self.opts["refine"])  # θu (unrefined R: a rotation or the identity)
        V = -self.gains.translation * eV
        W = -self.gains.rotation * eW
        task = np.concatenate([eV, eW], axis=-1)
        out = self.rigid_output(
            V, W, task, norm(eW), norm(eV), ~valid, self.target.n_joints
        )
        return out, state


LAW = PBVSEuclidean
