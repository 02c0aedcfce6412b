"""``svs-sequential``: stereo-space servoing, rotation first, then translation (thesis §4.4, eq. 4.13–4.16).

State vectors (``stereovs.features.svs_state``, eq. 4.5–4.8) from the *measured image lines*
``Observation.l_left / l_right`` and the controller's rig model; desired ones from
``Target.l_left / l_right``. For the n object lines::

    e_Ω = (s_Ωi − s*_Ωi)  (4.13)        H_Ω = [(1/m) K_r K_rᵀ [s_Ωi]× M_r]   (stacked, 3n×3)
    e_V = (s_Vi − s*_Vi)  (4.14)        H_V = [[s_Ωi]× M_r]                   (stacked, 3n×3)

    phase 0 (rotation):     Ω = −λ_Ω H_Ω⁺ e_Ω,  V = 0                (4.15)
    phase 1 (translation):  V = −λ_V H_V⁺ e_V,  Ω = 0                (4.16, "λ_Ω = 0" in §4.4.5)

Differences from the printed equations (``docs/laws/svs.md``): the interaction matrices have
the opposite sign (our velocity convention, ``docs/conventions.md``), and the printed
``h_V = −m [s_Ω]× M_r`` carries a spurious factor ``m = det M_r`` (≈ 1.44·10⁶ for the thesis
rig; a typo of eq. 4.12) — the correct block is ``[s_Ω]× M_r``. The thesis's simulation
sections write ``Ω = λ_Ω m H_Ω⁺ e_Ω``; we use eq. 4.15 as numbered.

In the translation phase ``s_Ω`` is constant (Ω = 0), ``e_V`` is linear in the rig
position, and the rig origin moves on a straight line with ``e_V(k+1) = (1 − λ_V) e_V(k)``
(when the rotation phase ended exactly).

Phase switch (per run, in the law's state): the translation phase starts when
``‖e_Ω‖ ≤ switch_tolerance · ‖e_Ω(0)‖`` (relative to the first iteration), or when the rotation
task has stopped decreasing — the noise floor with noisy images: with ``P = switch_patience``,
the geometric mean of ``‖e_Ω‖`` over the last P iterations is above ``max(0.9, √ρ)`` times its
geometric mean over the P before, ``ρ = (1 − λ_Ω)^P`` being the noise-free ratio (gains per
iteration; 0.20 for λ_Ω = 0.15, P = 10), or ``‖e_Ω‖`` rose in at least 40 % of the last
2P − 1 steps (noise: a noise-free rotation phase decreases at every step). Geometric means,
because the noise floor of ``‖e_Ω‖`` is heavy-tailed. The 0.9 floor keeps slow stretches of a
large rotation (the least-squares law is not exactly exponential far from the goal) from being
taken for the noise floor.
The window is kept in the law's state as each value's logarithm, whether it rose above the
value before it and how many consecutive values are finite (each computed once, when the value
enters: the same means, counts and decisions as recomputing them from the last 2P values).
There is no way back to the rotation phase: a rotation error left at the switch stays (the
thesis's remark on Fig. 4.8).

What the law uses: image lines and the rig model only (``M_r = K_r R_r`` of the stereovs left
camera, the thesis's H∞ and the images ``K t`` of the rig origin for the scale constraints).
It does not use the reconstructed lines ``Observation.v, w``; the line validity
``Observation.valid`` masks lines, and the rank check uses ``v = m M_r⁻¹ s_Ω`` (eq. 4.9).

Stop-rule norm: ``task`` is ``(e_Ω, e_V)`` (6n) and ``task_norm = ‖(e_Ω, e_V)‖`` in the
translation phase. During the rotation phase the translation task waits (and drifts, since
``ṡ_V`` depends on Ω) while ``e_Ω`` decays; ``‖e_V‖`` dominates ``‖(e_Ω, e_V)‖`` (s_V is about
a thousand times larger than s_Ω), so the simulator's settle rule would see a plateau and
stop the run before the translation phase. So in phase 0 the law reports
``task_norm = ‖e(0)‖ · (1 + p)``: ``‖e(0)‖`` the full task norm at the first iteration and
``p = log(‖e_Ω‖ / θ) / log(1 / switch_tolerance)`` clipped to [0, 1] (``θ`` the switch
threshold) the fraction of the rotation phase still to go — it decreases linearly from
``2‖e(0)‖`` to ``‖e(0)‖`` on a noise-free run. In the translation phase it reports
``σ ‖(e_Ω, e_V)‖`` with ``σ = min(1, N_switch / ‖e‖_switch)`` fixed at the switch
(``N_switch`` the phase-0 value at that iteration), so that the reported norm does not jump up
when ``‖e_V‖`` has grown during the rotation (a jump would look like a plateau as well).
``σ = 1`` unless the translation task grew while the rig turned; the task tolerance then
applies to ``σ‖e‖``. ``rotation_task_norm`` and ``translation_task_norm`` are always the true
``‖e_Ω‖`` and ``‖e_V‖``.

Units: ``s_Ω`` is ``M_r v / m`` (1/pixel scale), ``s_V = M_r⁻ᵀ w`` (metres/pixel); twist in
m and rad per unit time.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from stereovs.control import lsq_small, rank_decisions
from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.errors import ConfigError
from stereovs.features import svs_state as svs
from stereovs.geometry import so3, vec

#: Ratio of window geometric means of ‖e_Ω‖ above which the rotation task counts as stalled (noise floor).
STALL_RATIO = 0.9


def desired_state(law: ControlLaw, geom: svs.SVSGeometry):
    """``(s*_Ω, s*_V)`` of the target's image lines; ConfigError if a target line is degenerate."""
    so, sv, ok = svs.state_vectors(law.target.l_left, law.target.l_right, geom)
    if not np.all(ok):
        bad = np.flatnonzero(~ok).tolist()
        raise ConfigError(
            f"law {law.name!r}: target line(s) {bad} have no SVS state vector (coplanar with the "
            "baseline, through the rig origin, or not finite)"
        )
    return so, sv


def measured_state(obs: Observation, geom: svs.SVSGeometry, s_omega_ref=None, mask_conditioning: float = 0.0,
                   return_masked: bool = False, ref_rows=None):
    """``(s_Ω, s_V, ok (B, n), v (B, n, 3))`` of the observation's image lines, zero where not ok.

    ``s_omega_ref (n, 3)``: when given, each line's state vectors are oriented like it
    (:func:`stereovs.features.svs_state.align_orientation`; None keeps the thesis's orientation
    by the constraints). Lines whose interpretation planes meet at a sine ≤ ``mask_conditioning``
    (near the baseline-singular configuration) are masked (not ok); ``return_masked`` also
    returns ``masked (B, n)``, the lines valid but masked by that rule. ``ref_rows``: the products
    ``M_r⁻¹ s_Ω_ref`` (n, 3) of :func:`reference_rows` when already computed (a per-target constant).
    """
    so, sv, ok, cond = svs.state_vectors(obs.l_left, obs.l_right, geom, return_conditioning=True)
    ok = ok & np.asarray(obs.valid, bool)
    masked = ok & ~(cond > mask_conditioning)
    ok = ok & ~masked
    okc = ok[..., None]
    all_ok = bool(ok.all())  # then the masks below keep every value: skipped
    a = svs.times(so if all_ok else np.where(okc, so, 0.0), geom.M_r_inv.T)  # M_r⁻¹ s_Ω (0 where not ok)
    if s_omega_ref is not None:  # align_orientation's rule, v·v_ref < 0, from the same products
        b = reference_rows(s_omega_ref, geom) if ref_rows is None else ref_rows
        flip = vec.dot(a, b) < 0
        if flip.any():  # (× 1.0 keeps every bit: only needed where a line flips)
            k = np.where(flip, -1.0, 1.0)[..., None]
            so, sv, a = so * k, sv * k, a * k
    if not all_ok:
        so = np.where(okc, so, 0.0)
        sv = np.where(okc, sv, 0.0)
    v = geom.m * a  # v = m M_r⁻¹ s_Ω (eq. 4.9)
    if return_masked:
        return so, sv, ok, v, masked
    return so, sv, ok, v


def reference_rows(s_omega_ref, geom: svs.SVSGeometry) -> np.ndarray:
    """``M_r⁻¹ s_Ω_ref`` (n, 3) as :func:`measured_state` computes it (:func:`stereovs.features.svs_state.times`:
    the same bits whether computed once or at every iteration)."""
    return svs.times(np.asarray(s_omega_ref, float), geom.M_r_inv.T)


def norms(e) -> np.ndarray:
    """``‖e_b‖ (B,)`` of ``e (B, ...)``: the operations, so the bits, of ``np.linalg.norm(e.reshape(B, -1), axis=1)``."""
    x = e.reshape(e.shape[0], -1)
    return np.sqrt(np.add.reduce(x * x, axis=1))


def direction_rank(v, ok) -> np.ndarray:
    """``σ_min/σ_max`` of the stacked ``[v_i]×`` of the valid lines (0 for parallel lines)."""
    return svs.rank_ratio(_stacked_skew(v, ok))


def _stacked_skew(v, ok) -> np.ndarray:
    Sv = np.where(ok[..., None, None], so3.skew(v), 0.0)
    return Sv.reshape(v.shape[0], -1, 3)


#: the components (a, b) of the six second moments v_a v_b of :func:`direction_rank_at_most`
_MOMENT_A = np.array([0, 0, 0, 1, 1, 2])
_MOMENT_B = np.array([0, 1, 2, 1, 2, 2])


def direction_rank_at_most(v, ok, tol: float) -> np.ndarray:
    """``direction_rank(v, ok) <= tol`` (B,), the same decisions, without the batched SVD
    (:func:`stereovs.control.rank_decisions.gram_ratio_at_most` with the Gram matrix of the
    stacked ``[v_i]×``, ``Σ_i (|v_i|² I − v_i v_iᵀ)`` over the valid lines; the SVD on the runs near
    the threshold or with lines not finite)."""
    v = np.asarray(v, float)
    if not (0.0 < tol < 1.0) or v.shape[-2] == 0:
        return direction_rank(v, ok) <= tol
    ok = np.asarray(ok, bool)
    vm = v if ok.all() else np.where(ok[..., None], v, 0.0)
    # the six second moments Σ_i v_a v_b of the lines at once (only the decision depends on their rounding)
    p = vm[:, :, _MOMENT_A] * vm[:, :, _MOMENT_B]  # (B, n, 6): xx, xy, xz, yy, yz, zz of each line
    m = p[:, 0].copy()
    for k in range(1, p.shape[1]):
        m += p[:, k]
    xx, xy, xz, yy, yz, zz = (m[:, k] for k in range(6))
    g = (yy + zz, -xy, -xz, xx + zz, -yz, xx + yy)
    tot = xx + yy + zz
    zero = tot == 0  # candidates (squares may underflow), checked on the lines themselves
    if zero.any():
        i = np.flatnonzero(zero)
        zero[i] = ~np.any(vm[i] != 0, axis=(1, 2))
    if not np.isfinite(tot).all():  # a line not finite (or squares overflowing): NaN entries, decided by the SVD
        rows = np.all(np.isfinite(vm), axis=(1, 2))
        g = tuple(np.where(rows, e, np.nan) for e in g)
    return rank_decisions.gram_ratio_at_most(g, zero, tol, lambda i: direction_rank(v[i], ok[i]) <= tol)


def stack(A, ok) -> np.ndarray:
    """``(B, n, 3, 3)`` blocks to ``(B, 3n, 3)`` with zero rows for lines not ok."""
    A = np.where(ok[..., None, None], A, 0.0)
    return A.reshape(A.shape[0], -1, 3)


#: options of both SVS laws beyond the thesis (``docs/laws/svs.md``)
ROBUST_OPTIONS = {
    "orientation": OptionSpec(
        str, "target",
        "orientation of the state vectors: 'target' (flipped to v·v* > 0, consistent through the "
        "baseline-singular configuration) or 'thesis' (fixed by the scale constraints of §4.3.1)",
        svs.ORIENTATIONS,
    ),
    "mask_conditioning": OptionSpec(
        float, 0.0,
        "mask a line while the sine between its interpretation planes is ≤ this (0: never, the thesis)",
    ),
}


def check_robust_options(law: ControlLaw) -> None:
    m = law.opts["mask_conditioning"]
    if not (0.0 <= m < 1.0):
        raise ConfigError(f"law {law.name!r}: option 'mask_conditioning' must be in [0, 1), got {m!r}")


def robust_state(law: ControlLaw, obs: Observation):
    """:func:`measured_state` with the law's ``orientation`` and ``mask_conditioning`` options;
    returns ``(s_Ω, s_V, ok, v, masked)``. The law has ``reference_rows``, the per-target
    ``M_r⁻¹ s*_Ω`` (:func:`reference_rows`, set in its ``setup``)."""
    if law.opts["orientation"] != "target":
        return measured_state(obs, law.geom, None, law.opts["mask_conditioning"], return_masked=True)
    return measured_state(obs, law.geom, law.s_omega_des, law.opts["mask_conditioning"], return_masked=True,
                          ref_rows=law.reference_rows)


class SVSSequential(ControlLaw):
    name = "svs-sequential"
    needs_lines = False  # reads only the image lines and the validity mask
    summary = "stereo-space servoing, rotation Ω = −λ H_Ω⁺ e_Ω first, then translation V = −λ H_V⁺ e_V"
    thesis_ref = "§4.3–4.4, eq. 4.5–4.16, Fig. 4.7–4.8"
    min_lines = 2
    options = {
        "switch_tolerance": OptionSpec(
            float, 1e-8, "start the translation phase when ‖e_Ω‖ ≤ this × ‖e_Ω‖ at the first iteration (relative, > 0, < 1)"
        ),
        "switch_patience": OptionSpec(
            int, 10, "window P (iterations): also start it when the mean ‖e_Ω‖ over P iterations stops decreasing (noise floor)"
        ),
        "rank_tolerance": OptionSpec(
            float, 1e-4, "singular when σ_min/σ_max of the stacked [v_i]× is below this (near-parallel lines)"
        ),
        **ROBUST_OPTIONS,
    }

    def setup(self) -> None:
        tol = self.opts["switch_tolerance"]
        if not (0.0 < tol < 1.0):
            raise ConfigError(f"law {self.name!r}: option 'switch_tolerance' must be in (0, 1), got {tol!r}")
        if self.opts["switch_patience"] < 1:
            raise ConfigError(f"law {self.name!r}: option 'switch_patience' must be ≥ 1, got {self.opts['switch_patience']!r}")
        if not (0.0 < self.opts["rank_tolerance"] < 1.0):
            raise ConfigError(f"law {self.name!r}: option 'rank_tolerance' must be in (0, 1)")
        check_robust_options(self)
        self.geom = svs.geometry(self.rig)
        self.s_omega_des, self.s_v_des = desired_state(self, self.geom)
        self.reference_rows = reference_rows(self.s_omega_des, self.geom)  # M_r⁻¹ s*_Ω, fixed with the target
        self._C_rot, self._C_tr = self.geom.M_r / self.geom.m, self.geom.M_r_inv.T  # H_Ω, H_V = C [v_i]×

    def initial_state(self, batch: int):
        return {
            "phase": np.zeros(batch, dtype=int),  # 0 rotation, 1 translation
            "rotation_task0": np.full(batch, np.nan),  # ‖e_Ω‖ at the first iteration
            "task0": np.full(batch, np.nan),  # ‖(e_Ω, e_V)‖ at the first iteration
            # the window of the last 2P values of ‖e_Ω‖: log max(‖e_Ω‖, 1e-300) of each, whether each rose
            # above the one before (2P − 1 pairs), the last value, how many consecutive values are finite
            "recent_log": np.full((batch, 2 * self.opts["switch_patience"]), np.nan),
            "rises": np.zeros((batch, 2 * self.opts["switch_patience"] - 1), bool),
            "last": np.full(batch, np.nan),
            "finite": np.zeros(batch, dtype=int),
            "scale": np.ones(batch),  # σ of the translation-phase stop-rule norm
        }

    def commands(self, so, v, ok, eO, eV, rot, solved):
        """``(W, V) (B, 3)``: eq. 4.15 on the runs ``solved & rot``, eq. 4.16 on ``solved & ~rot``
        (−0.0 elsewhere). Not singular, the stacked ``[v_i]×`` has full rank, so ``H_Ω`` and ``H_V``
        (``C [v_i]×`` with ``C = M_r/m`` or ``M_r⁻ᵀ`` invertible) do: ``H⁺ e`` is the unique
        least-squares solution, solved for every run at once (each with its phase's ``C`` and task)
        by normal equations (:func:`stereovs.control.lsq_small.lstsq3`); the runs not certified
        well conditioned by the SVD of :func:`stereovs.features.svs_state.least_squares_all`."""
        g = self.geom
        B = so.shape[0]
        lr, lt = self.gains.rotation, self.gains.translation
        W = -lr * np.zeros((B, 3))  # −λ·0 = −0.0 where not solved, as before
        V = -lt * np.zeros((B, 3))
        if not solved.any():
            return W, V
        if rot.all():  # every run in one phase: its C for all (the same products)
            C, e = self._C_rot, eO.reshape(B, -1)
        elif not rot.any():
            C, e = self._C_tr, eV.reshape(B, -1)
        else:
            r3 = rot[:, None, None]
            C, e = np.where(r3, self._C_rot, self._C_tr), np.where(r3, eO, eV).reshape(B, -1)
        H = svs.stacked_skew_blocks(v, C)

        def fallback(idx):  # today's matrices and SVD, on the runs solved among idx
            x = np.zeros((idx.size, 3))
            for interaction, err, phase in ((svs.rotation_interaction, eO, rot), (svs.translation_interaction, eV, ~rot)):
                k = np.flatnonzero(solved[idx] & phase[idx])
                if k.size:
                    i = idx[k]
                    x[k] = svs.least_squares_all(stack(interaction(so[i], g), ok[i]), err[i].reshape(i.size, -1))
            return x

        x, _ = lsq_small.lstsq3(H, e, fallback)
        with np.errstate(invalid="ignore"):
            np.copyto(W, -lr * x, where=(solved & rot)[:, None])
            np.copyto(V, -lt * x, where=(solved & ~rot)[:, None])
        return W, V

    def step(self, obs: Observation, state):
        so, sv, ok, v, _ = robust_state(self, obs)
        all_ok = bool(ok.all())  # then the masks keep every value: skipped
        eO = so - self.s_omega_des if all_ok else np.where(ok[..., None], so - self.s_omega_des, 0.0)
        eV = sv - self.s_v_des if all_ok else np.where(ok[..., None], sv - self.s_v_des, 0.0)
        B = eO.shape[0]
        singular = ~np.any(ok, axis=1) | direction_rank_at_most(v, ok, self.opts["rank_tolerance"])
        nO = norms(eO)
        nV = norms(eV)

        # --- phase bookkeeping (per run) ---
        tol = self.opts["switch_tolerance"]
        e0 = np.where(np.isfinite(state["rotation_task0"]), state["rotation_task0"], nO)
        P = self.opts["switch_patience"]
        # the window (each value's log and rise computed once, when it enters)
        with np.errstate(divide="ignore", invalid="ignore"):
            recent_log = np.concatenate([state["recent_log"][:, 1:], np.log(np.maximum(nO, 1e-300))[:, None]], axis=1)
        with np.errstate(invalid="ignore"):
            rose = nO > state["last"]  # finite values: a rise b − a > 0 is b > a (False next to a NaN)
        rise_win = np.concatenate([state["rises"][:, 1:], rose[:, None]], axis=1)
        finite = np.where(np.isfinite(nO), np.minimum(state["finite"] + 1, 2 * P), 0)
        full = finite >= 2 * P  # the last 2P values finite
        # the stall test, on the runs still turning with a full window only (the others cannot switch by it)
        stalled = np.zeros(B, bool)
        cand = full & (state["phase"] == 0)
        if cand.any():
            i = slice(None) if cand.all() else np.flatnonzero(cand)
            logs = recent_log[i]
            l_old = np.mean(logs[:, :P], axis=1)
            l_new = np.mean(logs[:, P:], axis=1)
            rho = max(1.0 - self.gains.rotation, 1e-12) ** P
            rises = np.sum(rise_win[i], axis=1)
            stalled[i] = (l_new - l_old > np.log(max(STALL_RATIO, np.sqrt(rho)))) | (rises >= max(4 * (2 * P - 1) // 10, 1))
        switch = (nO <= tol * e0) | stalled
        phase = np.where((state["phase"] == 1) | switch, 1, 0)
        rot = phase == 0

        # --- commands ---
        W, V = self.commands(so, v, ok, eO, eV, rot, ~singular)
        if all_ok:
            task = np.concatenate([eO.reshape(B, -1), eV.reshape(B, -1)], axis=1)
        else:
            task = np.concatenate([np.where(ok[..., None], eO, np.nan).reshape(B, -1), np.where(ok[..., None], eV, np.nan).reshape(B, -1)], axis=1)
        out = self.rigid_output(V, W, task, nO, nV, singular, self.target.n_joints)
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.log(nO / (tol * e0)) / np.log(1.0 / tol)
        p = np.where(np.isfinite(p), np.clip(p, 0.0, 1.0), 0.0)
        t0 = np.where(np.isfinite(state["task0"]), state["task0"], out.task_norm)
        # at the switch: scale the translation-phase norm down so that it does not jump up
        just = (state["phase"] == 0) & ~rot
        with np.errstate(invalid="ignore", divide="ignore"):
            sigma_new = np.minimum(1.0, t0 * (1.0 + p) / out.task_norm)
        sigma_new = np.where(np.isfinite(sigma_new) & (sigma_new > 0), sigma_new, 1.0)
        sigma = np.where(just, sigma_new, state["scale"])
        tn = np.where(rot, t0 * (1.0 + p), sigma * out.task_norm)
        out = replace(out, task_norm=np.where(out.singular, np.inf, tn))
        new_state = {"phase": phase, "rotation_task0": e0, "task0": t0, "recent_log": recent_log, "rises": rise_win,
                     "last": nO, "finite": finite, "scale": sigma}
        return out, new_state


LAW = SVSSequential
