"""``pbvs-plucker``: the "Plücker coordinates control laws" (thesis §3.2, eq. 3.5–3.8).

No pose is estimated: the rotation is servoed on the line directions and the translation on
the line distances to the rig origin, each with its own interaction matrix (signs of
``docs/conventions.md``, derived in ``docs/laws/pbvs-plucker.md``)::

    e_Ω = (v_i − v*_i)_i,       v̇_i = [v_i]× Ω,           Ω = −λ_Ω H_Ω⁺ e_Ω
    e_V = (½(d_i² − d*_i²))_i,  ė_V,i = −(v_i × w_i)·V,   V = −λ_V H_V⁺ e_V   (translation_task="squared")
    e_V = (d_i − d*_i)_i,       ė_V,i = −(v_i × ŵ_i)·V,   V = −λ_V H_V⁺ e_V   (translation_task="distance")

The thesis prints ``H_Ω = −[v]×`` and ``H_V = [u_iᵀ]``: the opposite signs, because its
eq. 2.5–2.6 describe the scene moving in front of a fixed rig.

Decoupling: ``e_Ω`` does not depend on the translation (``v̇`` has no ``V`` term) and ``e_V``
does not depend on the rotation (a rotation about the rig origin leaves every distance
unchanged), so a pure-translation start commands ``Ω = 0`` and a pure-rotation start
(rig turned about its own origin) commands ``V = 0`` at every iteration.

Convergence (§3.2.4): for ``n = 3`` lines with non-coplanar ``v_i × w_i``, ``H_V`` is square
and ``ė_V = −λ_V e_V`` exactly; for ``n > 3`` the least-squares law only guarantees
``L̇ = −λ eᵀ H H⁺ e ≤ 0`` and may stall where ``H_Vᵀ e_V = 0`` with ``e_V ≠ 0``; the
measured behaviour is in ``docs/laws/pbvs-plucker.md``. ``e_V = 0`` fixes the distances, not
the position: other rig positions at the same distances from the three lines exist (the
intersections of three cylinders), so the ground-truth ``reached_goal`` is what says success.

``rotation_task_norm = ‖e_Ω‖`` and ``translation_task_norm = ‖e_V‖`` are the norms of the
law's own tasks (no unit, or m² / m); the thesis's figures plot the ground-truth θ and
distance, which the simulator records separately.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.control.plucker_tasks import rotation_from_directions, translation_from_distances


class PBVSPlucker(ControlLaw):
    name = "pbvs-plucker"
    summary = "PBVS on Plücker coordinates: Ω from the directions, V from the distances (decoupled)"
    thesis_ref = "§3.2, eq. 3.5–3.8"
    min_lines = 3
    max_lines = None
    options = {
        "translation_task": OptionSpec(
            str,
            "squared",
            "translation task: 'squared' e_V = ½(d² − d*²) (eq. 3.7) or 'distance' e_V = d − d* (note after eq. 3.8)",
            ("squared", "distance"),
        ),
    }

    def setup(self) -> None:
        self.d_des = np.linalg.norm(self.target.w, axis=-1)

    def step(self, obs: Observation, state):
        valid = obs.valid
        W, eW, sing_w = rotation_from_directions(obs.v, self.target.v, valid, self.gains.rotation)
        V, eV, sing_v = translation_from_distances(
            obs.v, obs.w, self.d_des, valid, self.gains.translation, self.opts["translation_task"]
        )
        singular = sing_w | sing_v | (valid.sum(-1) < 3)
        task = np.concatenate([eV, eW], axis=-1)
        out = self.rigid_output(
            V, W, task, np.linalg.norm(eW, axis=-1), np.linalg.norm(eV, axis=-1), singular, self.target.n_joints
        )
        return out, state


LAW = PBVSPlucker
