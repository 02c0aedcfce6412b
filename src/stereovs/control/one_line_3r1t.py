"""``one-line-3r1t``: servoing of a one-line object, 3 DOF in rotation and 1 in translation
(thesis §3.5.1, eq. 3.18, "3R1t").

A line has 4 DOF: the rig's translation along the line and its rotation about it are not
observable. With the bi-normalised line ``(v, ŵ, d)`` (``ŵ = w/d``; ``u = v × ŵ`` is the unit
vector from the rig origin to the foot of the perpendicular, since ``v × w = P − (v·P)v``)
and the signs of ``docs/conventions.md`` (derivation in ``docs/laws/one-line.md``)::

    ḋ  = −(v × ŵ)·V = −u·V                     (rotation does not change d)
    v̇  = [v]× Ω
    ŵ̇  = [ŵ]× Ω − (1/d)(I − ŵŵᵀ)(V × v)

Translation (eq. 3.18, sign re-derived): ``e_V = d − d*``, ``V = +λ_V (d − d*) u`` gives
``ḋ = −λ_V (d − d*)``. The thesis prints ``V = −λ (d − d*) u`` with ``ḋ = +uᵀV`` (its scene-
motion sign). With this ``V``, ``V × v = λ (d − d*) ŵ`` (``u × v = ŵ``), so the ``V`` term of
``ŵ̇`` vanishes: ``ŵ̇ = [ŵ]× Ω`` exactly — the thesis's ``w_nᵀu = 0`` argument, checked by
finite differences and in closed loop in ``tests/control/test_one_line.py``.

Rotation: ``e_Ω = (v − v*, ŵ − ŵ*)``, ``H_Ω = [[v]×; [ŵ]×]`` (the thesis prints
``−[v]×, −[w_n]×``), ``Ω = −λ_Ω H_Ω⁺ e_Ω`` — the rotation law of §3.2 on the two orthogonal
unit vectors ``v`` and ``ŵ``: ``H_Ωᵀ H_Ω = 2I − vvᵀ − ŵŵᵀ`` is always invertible. Rotation
and translation are fully decoupled.

Goal: the *line* at its desired coordinates (``v = v*``, ``ŵ = ŵ*``, ``d = d*``, i.e.
``w = w*``); the task is zero exactly there. The rig's own pose is only determined up to the
2 unobservable DOF, so the law declares ``goal = "lines"``: the simulator's ``reached_goal``
judges the ground-truth line, not the 6-DOF pose. ``V·v = 0`` and the
rotation about ``v`` is used to align ``ŵ``, so the rig neither slides along the line nor
needs to.

Singular: a line through the rig origin (``d`` below ``min_distance``: ``ŵ`` undefined).
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.control.plucker_tasks import rotation_from_directions


def binormal(v, w, min_distance: float):
    """``(ŵ, d, u = v × ŵ, bad)`` of lines ``(B, 3)``; ``bad`` where ``d ≤ min_distance`` or not finite."""
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    d = np.linalg.norm(w, axis=-1)
    bad = ~np.isfinite(d) | ~np.all(np.isfinite(v), axis=-1) | (d <= min_distance)
    safe = np.where(bad, 1.0, d)
    wn = np.where(bad[..., None], 0.0, np.nan_to_num(w) / safe[..., None])
    return wn, np.where(bad, 0.0, d), np.cross(np.nan_to_num(v), wn), bad


class OneLine3R1T(ControlLaw):
    name = "one-line-3r1t"
    goal = "lines"  # one line fixes 4 DOF: reached_goal checks the line, not the 6-DOF pose
    summary = "one-line object, 3 DOF rotation on (v, ŵ) and 1 DOF translation on d (decoupled)"
    thesis_ref = "§3.5.1, eq. 3.18"
    min_lines = 1
    max_lines = 1
    options = {
        "min_distance": OptionSpec(float, 1e-6, "line distance d (m) at or below which ŵ is undefined (singular)"),
    }

    def setup(self) -> None:
        t = self.target
        wn, d, _, bad = binormal(t.v[:1], t.w[:1], self.opts["min_distance"])
        self.target_bad = bool(bad[0])
        self.v_des = np.stack([t.v[0], wn[0]])  # (2, 3): v*, ŵ*
        self.d_des = float(d[0])

    def step(self, obs: Observation, state):
        v = obs.v[:, 0]
        wn, d, u, bad = binormal(v, obs.w[:, 0], self.opts["min_distance"])
        bad = bad | ~obs.valid[:, 0] | self.target_bad
        eV = (d - self.d_des)[:, None]
        V = self.gains.translation * eV * u
        dirs = np.stack([np.nan_to_num(v), wn], axis=1)  # (B, 2, 3)
        ok = np.repeat(~bad[:, None], 2, axis=1)
        W, eW, sing = rotation_from_directions(dirs, self.v_des, ok, self.gains.rotation)
        task = np.concatenate([eV, eW], axis=-1)
        out = self.rigid_output(
            V, W, task, np.linalg.norm(eW, axis=-1), np.abs(eV[:, 0]), bad | sing, self.target.n_joints
        )
        return out, state


LAW = OneLine3R1T
