"""``one-line-2r2t``: servoing of a one-line object, 2 DOF in rotation and 2 in translation,
run sequentially (thesis §3.5.4–3.5.5, eq. 3.19–3.20, "2R2t").

With the normalised line ``(v, w)`` and the constraints ``v·Ω = 0``, ``v·V = 0`` (no rotation
about the line, no motion along it), the kinematics of ``docs/conventions.md``
(``v̇ = −Ω × v``, ``ẇ = −Ω × w − V × v``) invert as ``Ω = −v × v̇`` and, when ``Ω = 0``,
``V = −v × ẇ``. Asking ``v̇ = −λ(v − v*)`` and ``ẇ = −λ(w − w*)`` gives (signs re-derived,
``docs/laws/one-line.md``)::

    Ω = −λ_Ω v × v*            (thesis eq. 3.19 prints Ω = +λ v × v*)
    V = +λ_V v × (w − w*)      (thesis eq. 3.20 prints V = −λ v × (w − w*))

Both are orthogonal to ``v``. With them ``d/dt (v·v*) = λ_Ω (1 − (v·v*)²) ≥ 0`` (``v → v*``
from any ``v·v* > −1``), and once ``v = v*``, ``ẇ = −λ_V (w − w*)`` exactly (``w`` and ``w*``
are both orthogonal to ``v*``): a straight line in ``w``-space.

The laws are not decoupled (Ω moves ``w``), hence the thesis's two phases (§3.5.5):

* phase 1: rotation only (``V = 0``) until the rotation task ``‖v − v*‖`` is at or below
  ``phase_tolerance`` — or, under noise, has stopped improving: no decrease by 5 % of its
  best value for ``phase_patience`` consecutive iterations (0 disables this rule);
* phase 2 (kept until the end of the run): the translation law, with the rotation law still
  active when ``rotation_in_phase2`` (default true). The thesis only says that the
  translation law "is applied" in phase 2; keeping Ω on holds ``v`` at ``v*`` against noise
  and finishes the residual rotation left by the switch, and since Ω is then tiny it barely
  perturbs ``ẇ``. ``rotation_in_phase2 = false`` gives the strict reading (rotation off).

The default ``phase_tolerance = 1e-3`` (≈ 0.06° of line direction) is chosen so that the switch
happens before the simulator's settle rule could stop the run on the phase-1 plateau of the
task norm (the translation half does not move in phase 1); the rest of the rotation error
decays in phase 2 at the same rate.

Per-run state (``initial_state``/``step``): ``phase`` (1 or 2), ``best`` (best rotation task so
far, for the stall rule) and ``stall`` (iterations without improvement).

The task is the full line error ``e = (w − w*, v − v*)`` in both phases, so the stop rule
only declares convergence when the line is at its desired coordinates. As for every one-line
law, the rig's own pose is only determined up to the 2 unobservable DOF: the law declares
``goal = "lines"``, so the simulator's ``reached_goal`` judges the ground-truth line.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.errors import ConfigError

#: Relative decrease of the best rotation task that counts as progress for the stall rule.
STALL_IMPROVEMENT = 0.05


class OneLine2R2T(ControlLaw):
    name = "one-line-2r2t"
    goal = "lines"  # one line fixes 4 DOF: reached_goal checks the line, not the 6-DOF pose
    summary = "one-line object, sequential: Ω = −λ v × v* (phase 1), then V = λ v × (w − w*) (phase 2)"
    thesis_ref = "§3.5.4–3.5.5, eq. 3.19–3.20"
    min_lines = 1
    max_lines = 1
    options = {
        "phase_tolerance": OptionSpec(float, 1e-3, "phase 2 starts when ‖v − v*‖ is at or below this (no unit, ≈ radians)"),
        "phase_patience": OptionSpec(
            int, 10, "or when ‖v − v*‖ has not decreased by 5 % of its best value for this many iterations (noise floor); 0: off"
        ),
        "rotation_in_phase2": OptionSpec(bool, True, "keep the rotation law active in phase 2"),
    }

    def setup(self) -> None:
        if self.opts["phase_tolerance"] < 0:
            raise ConfigError(f"law {self.name!r}: option 'phase_tolerance' must be ≥ 0")
        if self.opts["phase_patience"] < 0:
            raise ConfigError(f"law {self.name!r}: option 'phase_patience' must be ≥ 0")
        self.v_des = self.target.v[0]
        self.w_des = self.target.w[0]

    def initial_state(self, batch: int) -> dict[str, np.ndarray]:
        return {
            "phase": np.ones(batch, dtype=int),
            "best": np.full(batch, np.inf),
            "stall": np.zeros(batch, dtype=int),
        }

    def step(self, obs: Observation, state):
        v = obs.v[:, 0]
        w = obs.w[:, 0]
        bad = ~obs.valid[:, 0] | ~np.all(np.isfinite(v), axis=-1) | ~np.all(np.isfinite(w), axis=-1)
        v = np.nan_to_num(v)
        w = np.nan_to_num(w)
        eW = v - self.v_des
        eV = w - self.w_des
        rn = np.linalg.norm(eW, axis=-1)
        # --- phase logic (latching: once in phase 2, a run stays there) ---
        phase = state["phase"].copy()
        best = state["best"].copy()
        stall = state["stall"].copy()
        improved = rn < (1.0 - STALL_IMPROVEMENT) * best
        best = np.where(improved, rn, best)
        stall = np.where(improved, 0, stall + 1)
        patience = self.opts["phase_patience"]
        switch = (rn <= self.opts["phase_tolerance"]) | ((patience > 0) & (stall >= patience))
        phase = np.where((phase == 1) & switch & ~bad, 2, phase)
        # --- laws ---
        W = -self.gains.rotation * np.cross(v, self.v_des)
        V = self.gains.translation * np.cross(v, eV)
        in2 = phase == 2
        V = np.where(in2[:, None], V, 0.0)
        if not self.opts["rotation_in_phase2"]:
            W = np.where(in2[:, None], 0.0, W)
        task = np.concatenate([eV, eW], axis=-1)
        out = self.rigid_output(V, W, task, rn, np.linalg.norm(eV, axis=-1), bad, self.target.n_joints)
        return out, {"phase": phase, "best": best, "stall": stall}


LAW = OneLine2R2T
