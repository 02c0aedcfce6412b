"""``pbvs-two-lines``: PBVS of an object with two non-parallel lines (thesis §3.4).

Two non-parallel lines fix the 6 DOF, but the distance law of §3.2 needs three distances.
§3.4 builds a *virtual third line* through the closest points of the two lines
(eq. 3.9–3.11): ``m1 ∈ L1`` and ``m2 ∈ L2`` with ``m1 − m2`` along the common perpendicular,
and ``L3 = (v3, w3)`` with ``v3 = (m1 − m2)/|m1 − m2|``, ``w3 = m1 × v3``. ``L3`` is fixed in
the object (it is defined by the object's two lines only), so it moves like a real line and
the Plücker laws of :mod:`stereovs.control.pbvs_plucker` apply to ``(L1, L2, L3)``.

Options:

* ``pose_law = "plucker"`` (default): Ω from the directions (eq. 3.5–3.6) of L1, L2 and — if
  ``virtual_in_rotation`` (default true) — of L3; V from the distances (eq. 3.7–3.8) of L1,
  L2, L3, with ``translation_task`` "squared" or "distance" as in ``pbvs-plucker``.
  ``virtual_in_rotation = false`` is the thesis's minimal form (the rotation law is already
  defined by two non-parallel lines, §3.4).
* ``pose_law = "euclidean"``: the pose ``T_des_cur`` estimated from the two lines (§3.1.1)
  and the Euclidean laws ``V = −λ Rᵀt, Ω = −λ θu`` (§3.1, eq. 3.1–3.2).

Direction of L3 (a numerical choice, documented in ``docs/laws/pbvs-two-lines.md``): ``v3`` is
computed as ``s · (v1 × v2)/|v1 × v2|`` with ``s = sign((m1 − m2)·(v1 × v2))`` — the same line as
``(m1 − m2)/|m1 − m2|``, but well defined when the lines (nearly) meet, where the thesis's
formula switches to ``v1 × v2``. Its sign is aligned with the target's L3 (``v3·v3* > 0``)
like the measured lines.

Singular: the two lines (nearly) parallel (``|v1 × v2|`` below ``parallel_tolerance``; the
closest points are then not unique), or the interaction matrix rank-deficient. The object
must have exactly two lines.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.control.pbvs_euclidean import pose_from_observation
from stereovs.control.plucker_tasks import rotation_from_directions, translation_from_distances
from stereovs.geometry import so3, vec
from stereovs.geometry.plucker import closest_feet as plucker_closest_feet, closest_points


def closest_feet(v1, w1, v2, w2):
    """``(m1, m2, parallel)`` of :func:`stereovs.geometry.plucker.closest_points` (eq. 3.9–3.11):
    :func:`stereovs.geometry.plucker.closest_feet` (the same values by components) for finite
    float lines of one shape ``(..., 3)``; other inputs go to ``closest_points`` itself (its checks)."""
    if not (v1.shape == w1.shape == v2.shape == w2.shape and v1.shape[-1:] == (3,)):
        m1, m2, _, parallel = closest_points(v1, w1, v2, w2)
        return m1, m2, parallel
    return plucker_closest_feet(v1, w1, v2, w2, checked=False)


def virtual_line(v1, w1, v2, w2, parallel_tolerance: float = 1e-6):
    """The virtual third line of two lines, batch-first ``(..., 3)``.

    Returns ``(v3, w3, m1, m2, bad)``: ``bad`` where the lines are (nearly) parallel
    (``|v1 × v2| ≤ parallel_tolerance``) or not finite; there ``v3, w3`` are zeros.
    """
    v1, w1, v2, w2 = (vec.finite_values(x) for x in (v1, w1, v2, w2))
    m1, m2, parallel = closest_feet(v1, w1, v2, w2)
    # vec.cross / vec.norm / vec.dot: the bits of np.cross / np.linalg.norm / np.sum(a * b, -1)
    c = vec.cross(v1, v2)
    s = vec.norm(c)
    bad = parallel | (s <= parallel_tolerance)
    sign = np.where(vec.dot(m1 - m2, c) < 0, -1.0, 1.0)
    if np.any(bad):
        v3 = np.where(bad[..., None], 0.0, c * (sign / np.where(bad, 1.0, s))[..., None])
        w3 = np.where(bad[..., None], 0.0, vec.cross(m1, v3))
    else:  # the masks keep every value
        v3 = c * (sign / s)[..., None]
        w3 = vec.cross(m1, v3)
    return v3, w3, m1, m2, bad


class PBVSTwoLines(ControlLaw):
    name = "pbvs-two-lines"
    summary = "PBVS for a two-line object: Plücker laws with the virtual third line (or Euclidean pose law)"
    thesis_ref = "§3.4, eq. 3.9–3.11 (with §3.2 eq. 3.5–3.8, or §3.1 eq. 3.1–3.2)"
    min_lines = 2
    max_lines = 2
    options = {
        "pose_law": OptionSpec(
            str, "plucker", "'plucker': Plücker laws on L1, L2 and the virtual L3; 'euclidean': pose from the two lines, V = −λRᵀt, Ω = −λθu", ("plucker", "euclidean")
        ),
        "translation_task": OptionSpec(
            str, "squared", "Plücker translation task: 'squared' ½(d² − d*²) or 'distance' d − d*", ("squared", "distance")
        ),
        "virtual_in_rotation": OptionSpec(bool, True, "Plücker rotation law also uses the direction of the virtual line L3"),
        "parallel_tolerance": OptionSpec(float, 1e-6, "|v1 × v2| at or below which the two lines count as parallel (singular)"),
    }

    def setup(self) -> None:
        t = self.target
        v3, w3, _, _, bad = virtual_line(t.v[0], t.w[0], t.v[1], t.w[1], self.opts["parallel_tolerance"])
        self.target_parallel = bool(bad)
        self.v_des = np.stack([t.v[0], t.v[1], v3])
        self.w_des = np.stack([t.w[0], t.w[1], w3])
        self.d_des = np.linalg.norm(self.w_des, axis=-1)

    def lines3(self, obs: Observation):
        """Current ``(v, w, valid)`` of L1, L2 and the virtual L3, ``(B, 3, 3)``; L3's sign aligned with the target."""
        v12, w12 = vec.finite_values(obs.v), vec.finite_values(obs.w)  # (B, 2, 3)
        v3, w3, _, _, bad = virtual_line(v12[:, 0], w12[:, 0], v12[:, 1], w12[:, 1], self.opts["parallel_tolerance"])
        s = np.where(vec.dot(v3, self.v_des[2]) < 0, -1.0, 1.0)[:, None]
        v = np.concatenate([v12, (v3 * s)[:, None]], axis=1)
        w = np.concatenate([w12, (w3 * s)[:, None]], axis=1)
        ok = obs.valid.all(axis=1) & ~bad
        valid = np.concatenate([obs.valid, ok[:, None]], axis=1)
        return v, w, valid, ok

    def step(self, obs: Observation, state):
        B = obs.batch
        if self.opts["pose_law"] == "euclidean":
            R, t, valid = pose_from_observation(self, obs)
            eV = np.einsum("...ji,...j->...i", R, t)  # Rᵀ t
            eW = so3.log(R)
            V = -self.gains.translation * eV
            W = -self.gains.rotation * eW
            singular = ~valid | np.full(B, self.target_parallel)
        else:
            v, w, valid, ok = self.lines3(obs)
            rot_valid = valid if self.opts["virtual_in_rotation"] else valid & np.array([True, True, False])
            W, eW, sing_w = rotation_from_directions(v, self.v_des, rot_valid, self.gains.rotation)
            V, eV, sing_v = translation_from_distances(
                v, w, self.d_des, valid, self.gains.translation, self.opts["translation_task"]
            )
            singular = sing_w | sing_v | ~ok | np.full(B, self.target_parallel)
        task = np.concatenate([eV, eW], axis=-1)
        out = self.rigid_output(
            V, W, task, np.linalg.norm(eW, axis=-1), np.linalg.norm(eV, axis=-1), singular, self.target.n_joints
        )
        return out, state


LAW = PBVSTwoLines
