"""``svs-decoupled``: stereo-space servoing with decoupled rotation and translation (thesis §4.5, eq. 4.15, 4.17–4.19).

Both laws run at once from the first iteration::

    Ω = −λ_Ω H_Ω⁺ e_Ω            e_Ω = (s_Ωi − s*_Ωi),  H_Ω = [(1/m) K_r K_rᵀ [s_Ωi]× M_r]    (4.13, 4.15)
    V = −λ_V H⁺ e                e   = (s_i − s*_i),    s_i = ½ ‖K_rᵀ s_Vi‖²,  H = [−u_iᵀ]  (4.17–4.19)

with ``u_i = v_i × w_i`` and ``(v_i, w_i)`` from the state vectors by eq. 4.9–4.10
(``stereovs.features.svs_state``). ``s_i = ½ d_i²`` (m²), ``d_i`` the distance of line i from
the rig origin; its rate ``ṡ_i = −u_i·V`` does not involve Ω at all, and ``ṡ_Ωi`` does not
involve V: the two laws are decoupled in continuous time. With exactly three lines ``H`` is
square and ``ė = −λ_V e`` (the thesis's strict Lyapunov argument); with more lines ``H⁺`` is the
least-squares pseudo-inverse.

Differences from the printed equations (``docs/laws/svs.md``): signs (our velocity convention:
eq. 4.18 prints ``ṡ = uᵀ V``, here ``ṡ = −uᵀ V``; H_Ω is minus the printed one), and the
simulation section's ``V = λ H⁺ e``, ``Ω = λ_Ω m H_Ω⁺ e_Ω`` are read as the numbered
eq. 4.19 and 4.15.

What the law uses: image lines (``Observation.l_left / l_right``, pixels) and the rig model.
Computing ``u_i`` needs ``M_r = K_r R_r`` (eq. 4.9–4.10), so this is a reconstruction of the
line with the model in disguise — the law is not free of the Euclidean calibration although
the state vectors are written with H∞. ``Observation.v, w`` are not used; ``Observation.valid``
masks lines.

Caveat (checked in ``tests/control/test_svs.py``): driving the three distances to their
desired values does not pin the rig origin — three cylinders of radii ``d*_i`` around the
lines meet in several points — so the task can vanish at a pose other than the goal.

Singular when fewer than two non-parallel valid lines (rotation) or when the valid ``u_i``
do not span R³ (σ_min/σ_max below ``rank_tolerance``), e.g. fewer than three lines left.
"""

from __future__ import annotations

import numpy as np

from stereovs.control import lsq_small, rank_decisions
from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.control.svs_sequential import (
    ROBUST_OPTIONS,
    check_robust_options,
    desired_state,
    direction_rank_at_most,
    norms,
    reference_rows,
    robust_state,
    stack,
)
from stereovs.errors import ConfigError
from stereovs.features import svs_state as svs


class SVSDecoupled(ControlLaw):
    name = "svs-decoupled"
    needs_lines = False  # reads only the image lines and the validity mask
    summary = "stereo-space servoing, Ω = −λ H_Ω⁺ e_Ω and V = −λ H⁺ (½‖K_rᵀ s_V‖² − s*) at once"
    thesis_ref = "§4.5, eq. 4.15, 4.17–4.19, Fig. 4.9–4.10"
    min_lines = 3
    options = {
        "rank_tolerance": OptionSpec(
            float, 1e-4, "singular when σ_min/σ_max of the stacked [v_i]× or of H = [−u_iᵀ] is below this"
        ),
        **ROBUST_OPTIONS,
        "truncate_below": OptionSpec(
            float, 1e-3,
            "translation: drop the singular values of H below this × σ_max (at most a tenth of σ_min/σ_max of H "
            "at the goal; a minimum-norm step) instead of stopping the run as singular (0: the thesis, singular at rank_tolerance)",
        ),
    }

    def setup(self) -> None:
        if not (0.0 < self.opts["rank_tolerance"] < 1.0):
            raise ConfigError(f"law {self.name!r}: option 'rank_tolerance' must be in (0, 1)")
        if not (0.0 <= self.opts["truncate_below"] < 1.0):
            raise ConfigError(f"law {self.name!r}: option 'truncate_below' must be in [0, 1), got {self.opts['truncate_below']!r}")
        check_robust_options(self)
        self.geom = svs.geometry(self.rig)
        self.s_omega_des, s_v_des = desired_state(self, self.geom)
        self.reference_rows = reference_rows(self.s_omega_des, self.geom)  # M_r⁻¹ s*_Ω, fixed with the target
        self._C_rot = self.geom.M_r / self.geom.m  # H_Ω = C [v_i]×
        self.s_des = svs.half_squared_distance(s_v_des, self.geom)
        # never truncate what the goal itself needs: at most a tenth of σ_min/σ_max of H at the goal
        goal_ratio = float(svs.rank_ratio(svs.distance_interaction(self.s_omega_des, s_v_des, self.geom)[None])[0])
        self.cut = min(self.opts["truncate_below"], 0.1 * goal_ratio)

    def step(self, obs: Observation, state):
        g = self.geom
        so, sv, ok, v, masked_lines = robust_state(self, obs)
        B = so.shape[0]
        all_ok = bool(ok.all())  # then the masks keep every value: skipped
        eO = so - self.s_omega_des
        e = svs.half_squared_distance(sv, g) - self.s_des
        H = svs.distance_interaction(so, sv, g, v=v)
        if not all_ok:
            eO = np.where(ok[..., None], eO, 0.0)
            e = np.where(ok, e, 0.0)
            H = np.where(ok[..., None], H, 0.0)
        tol = self.opts["rank_tolerance"]
        # a line masked near the singular configuration leaves H rank-deficient for a while: the
        # translation then moves only in the directions the other lines observe (minimum norm)
        masked = np.any(masked_lines, axis=1)
        cut = self.cut
        truncating = masked | (cut > 0)
        # fewer than three lines (not masked) cannot fix the translation: singular as in the thesis
        few = (np.sum(ok, axis=1) < 3) & ~masked
        singular = direction_rank_at_most(v, ok, tol) | few | ~np.any(ok, axis=1)
        thesis = ~truncating  # the rank test of H decides only where no truncation applies
        if thesis.any():
            idx = np.flatnonzero(thesis)
            singular[idx] |= rank_decisions.rank_ratio_at_most(H[idx], tol, svs.rank_ratio)
        W = -self.gains.rotation * np.zeros((B, 3))  # −λ·0 = −0.0 where not solved, as before
        V = -self.gains.translation * np.zeros((B, 3))
        if not singular.all():
            i = np.flatnonzero(~singular)  # H_Ω built for the runs solved only
            # H_Ω = [(1/m) M_r [v_i]×] (= (1/m) K_r K_rᵀ [s_Ω]× M_r, zero blocks where not ok: v = 0 there)
            eOi = eO[i].reshape(i.size, -1)
            W[i] = -self.gains.rotation * lsq_small.lstsq3(
                svs.stacked_skew_blocks(v[i], self._C_rot), eOi,
                lambda j: svs.least_squares_all(stack(svs.rotation_interaction(so[i[j]], g), ok[i[j]]), eOi[j]))[0]
            # V = −λ H⁺ e with H's singular values ≤ rcond·σ_max dropped: the SVD only for the runs
            # where that truncation applies (decided as the SVD does), the full-rank solve elsewhere
            rcond = max(tol, cut)
            Hi, ei = H[i], e[i]
            # HᵀH once, for the truncation rule (its certified bound) and for the normal equations of
            # svs_state.least_squares_full_rank (lstsq_small.lstsq3), solved for every run (each by its
            # own operations: the bits of that solve on the runs that do not truncate)
            Ht = lsq_small.columns3(Hi)
            gH = lsq_small.gram3_columns(Ht)
            f = lsq_small.ldl3(gH)
            ratio = lsq_small.ratio_lower3(gH, f)
            trunc = np.zeros(i.size, bool)
            t = truncating[i]  # elsewhere the rank test above already made σ_min > tol·σ_max = rcond·σ_max
            if t.all():
                trunc = svs.truncates(Hi, rcond, gH, ratio)
            elif t.any():
                trunc[t] = svs.truncates(Hi[t], rcond, tuple(x[t] for x in gH), ratio[t])
            xs = lsq_small.normal_solve3(Ht, ei, f)
            Vi = np.empty((i.size, 3))
            Vi[:, 0], Vi[:, 1], Vi[:, 2] = xs
            svd = trunc | ~lsq_small.certified(ratio, xs, Hi.shape[1])
            if svd.any():  # truncated (rcond), or full rank but not certified well conditioned (rcond 0)
                j = np.flatnonzero(trunc)
                if j.size:
                    Vi[j] = svs.least_squares_all(Hi[j], ei[j], rcond=rcond)
                j = np.flatnonzero(svd & ~trunc)
                if j.size:
                    Vi[j] = svs.least_squares_all(Hi[j], ei[j])
            V[i] = -self.gains.translation * Vi
        if all_ok:
            task = np.concatenate([eO.reshape(B, -1), e], axis=1)
        else:
            task = np.concatenate([np.where(ok[..., None], eO, np.nan).reshape(B, -1), np.where(ok, e, np.nan)], axis=1)
        out = self.rigid_output(V, W, task, norms(eO), norms(e), singular, self.target.n_joints)
        return out, state


LAW = SVSDecoupled
