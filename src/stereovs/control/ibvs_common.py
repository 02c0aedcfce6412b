"""What the three classical stereo IBVS laws of §4.2 share: ``τ = −λ L̂⁺ e`` over both images.

A subclass defines its feature: per line and camera a ``k``-vector ``s``, its error
``e(s, s*)``, and its interaction matrix against the *rig* screw, blocks
``(B, n, 2, k, 6)`` (line-major, then ``(left, right)``; see
:mod:`stereovs.features.stacking`). This base class

* computes the desired features and matrix once (:meth:`setup`) from the :class:`Target`
  (desired lines in the desired rig frame give the depths of the desired state);
* at each step computes the current features from the measured image lines and, when the
  ``interaction`` option needs it, the current matrix from the stereo reconstruction in the
  :class:`Observation` (the depth information of the current state);
* masks the lines that are not valid (zero rows), stacks, and solves::

      τ = −Λ L̂⁺ e,      Λ = diag(λ_V I₃, λ_Ω I₃)

  (the thesis uses one λ; the scenario's ``gain`` sets both). ``singular`` is raised when
  ``L̂`` is rank deficient — ``σ_min/σ_max < rcond`` — or not finite: parallel lines, a line
  through a camera centre, fewer than two valid lines.

How it is computed (batch-first laws, B runs at once): the features and matrices of both
cameras come from batch-last kernels written by components (:mod:`stereovs.features.stacking`,
one numpy operation per formula over all runs, lines and cameras), and ``L̂⁺ e`` from
:func:`stereovs.control.lsq.lstsq_batch_last` on the batch-last matrices — the normal equations with a 6×6 Cholesky by components,
one corrected semi-normal step, and a certified lower bound of ``σ_min/σ_max`` that sends every
run it cannot certify far above ``rcond`` to numpy's SVD: the ``singular`` decision is the SVD
rule's, the command the SVD pseudo-inverse's to ≈ ``κ ε`` (``tests/control/test_lsq.py``,
``tests/control/test_ibvs_kernels.py``). Scratch arrays are kept between iterations
(:class:`stereovs.control.lsq.Workspace`).

Option ``interaction``: ``"current"`` (default, what §4.2 does: the matrix is rebuilt at each
iteration from the observers ``v̂, ŵ``), ``"desired"`` (constant ``L(s*, Z*)``) or ``"mean"``
(``½(L + L*)``). ViSP's default (desired, computed once) is a trap for the image-line features:
far from the goal the constant matrix describes the wrong motion and, from 30–60° starts, ~8 %
more runs lose the object out of an image than with the current matrix (measured in
``docs/laws/ibvs.md``; for the stereo matrix of eq. 4.4 the desired and mean forms did better).

IBVS has no rotation/translation split of the task; ``rotation_task_norm`` and
``translation_task_norm`` report ``‖Ω‖/λ_Ω`` and ``‖V‖/λ_V``, the two halves of the
Gauss–Newton step ``L̂⁺ e``.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np

from stereovs.control import lsq
from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.features import stacking
from stereovs.geometry import vec

#: Default threshold on σ_min/σ_max of the stacked matrix below which it counts as singular.
RCOND = lsq.RCOND

IBVS_OPTIONS = {
    "interaction": OptionSpec(
        str,
        "current",
        "matrix L̂: 'current' (rebuilt each iteration from the measurement and the stereo reconstruction, "
        "as in §4.2), 'desired' (constant, at the target) or 'mean' (½(L + L*))",
        stacking.MODES,
    ),
    "rcond": OptionSpec(float, RCOND, "singular when σ_min/σ_max of the stacked L̂ is below this"),
}


def finite_lines(v, w, valid):
    """Lines with the invalid ones replaced by a harmless finite line (masked later)."""
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    if np.all(valid) and np.isfinite(v).all() and np.isfinite(w).all():
        return v, w
    ok = valid[..., None] & np.isfinite(v) & np.isfinite(w)
    ok = np.all(ok, axis=-1, keepdims=True)
    return np.where(ok, v, [0.0, 0.6, 0.8]), np.where(ok, w, [1.0, 0.0, 0.0])


def solve(L, e, valid_rows, rcond, work: lsq.Workspace | None = None):
    """``x = L⁺ e`` per run with rows masked; returns ``(x (B, 6), singular (B,))``.

    ``L (B, m, 6)``, ``e (B, m)``, ``valid_rows (B, m)`` (or ``(B, n, 2, k, 6)``, ``(B, n, 2, k)``
    and a mask broadcast to ``e``). Non-finite entries in valid rows make the run singular.
    Solved by :func:`stereovs.control.lsq.lstsq` (normal equations by components, certified,
    the SVD for the runs it cannot certify): the same ``singular`` decision as the SVD rule
    ``σ_min/σ_max < rcond``, and ``x`` equal to the SVD pseudo-inverse's to ≈ ``κ ε``.
    """
    sol = lsq.lstsq(L, e, valid_rows, rcond, work=work)
    return sol.x, sol.singular


class IBVSLaw(ControlLaw):
    """Base of the stereo IBVS laws (§4.2); subclasses define the feature (module docstring).

    The hooks take optional ``out`` arrays (batch-last, see :mod:`stereovs.features.stacking`)
    and a scratch ``work`` space; :meth:`step` passes buffers it keeps from one iteration to
    the next (fresh arrays of a few hundred kB per iteration cost more in page faults than the
    arithmetic), called without them they allocate.
    """

    options = IBVS_OPTIONS
    min_lines = 2
    #: components per line and camera
    k: int = 0

    # --- to be defined by each feature ------------------------------------------------------
    @abstractmethod
    def desired_features(self) -> np.ndarray:
        """``s* (n, 2, k)`` from the target."""

    @abstractmethod
    def desired_interaction(self) -> np.ndarray:
        """``L* (n, 2, k, 6)`` (rig screw) from the target lines; NaN where degenerate."""

    @abstractmethod
    def current_features(self, obs: Observation, out=None, work=None) -> np.ndarray:
        """``s (B, n, 2, k)`` from the observation (the batch-first view of ``out (k, 2, n, B)``)."""

    @abstractmethod
    def current_interaction(self, obs: Observation, s: np.ndarray, out=None, work=None) -> np.ndarray:
        """``L (B, n, 2, k, 6)`` from the observation's reconstruction, NaN where degenerate (the
        batch-first view of ``out (6, k, 2, n, B)``)."""

    def feature_error(self, s: np.ndarray, s_star: np.ndarray, out=None) -> np.ndarray:
        return np.subtract(s, s_star, out=out)

    # --- the law --------------------------------------------------------------------------
    def setup(self) -> None:
        self.rc = stacking.RigConstants.from_rig(self.rig)
        self._work = lsq.Workspace()
        with np.errstate(invalid="ignore", divide="ignore"):
            self.s_star = self.desired_features()
            self.L_star = self.desired_interaction() if self.opts["interaction"] != "current" else None

    def step(self, obs: Observation, state):
        mode = self.opts["interaction"]
        B, n = obs.valid.shape
        k, ws = self.k, self._work
        # batch-last buffers, rows in the stacking order (line, camera, component), runs innermost
        e_bl = ws.get("e", (n, 2, k, B))
        L_bl = ws.get("L", (6, n, 2, k, B))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            s = self.current_features(obs, out=ws.get("s", (k, 2, n, B)), work=ws)
            self.feature_error(s, self.s_star, out=e_bl.transpose(3, 0, 1, 2))
            if mode == "desired":
                np.copyto(L_bl, self.L_star.transpose(3, 0, 1, 2)[..., None])
            else:
                self.current_interaction(obs, s, out=L_bl.transpose(0, 3, 2, 1, 4), work=ws)
                if mode == "mean":  # ½ (L + L*), stacking.select
                    L_bl += self.L_star.transpose(3, 0, 1, 2)[..., None]
                    L_bl *= 0.5
            sol = lsq.lstsq_batch_last(L_bl, e_bl, obs.valid.T[:, None, None, :], self.opts["rcond"], work=ws)
        x, singular = sol.x, sol.singular
        rows = np.broadcast_to(obs.valid[:, :, None], (B, n, 2 * k)).reshape(B, -1)
        task = np.where(rows, e_bl.reshape(-1, B).T, np.nan)
        V = -self.gains.translation * x[:, :3]
        W = -self.gains.rotation * x[:, 3:]
        out = self.rigid_output(V, W, task, vec.norm(x[:, 3:]), vec.norm(x[:, :3]), singular, self.target.n_joints)
        return out, state


class PerCameraIBVSLaw(IBVSLaw):
    """An IBVS law whose feature is computed in each camera alone from that camera's image
    lines (``ibvs-chaumette``, ``ibvs-rho-theta``): subclasses give the features of both
    cameras' image lines and their matrices in the rig frame (batched over the camera axis,
    :mod:`stereovs.features.stacking`)."""

    @abstractmethod
    def features(self, l_left, l_right, out=None, work=None) -> np.ndarray:
        """Features ``(B, n, 2, k)`` of the image lines ``(B, n, 3)`` (pixels) of both cameras."""

    @abstractmethod
    def interaction(self, v, w, s, out=None, work=None) -> np.ndarray:
        """Matrices ``(B, n, 2, k, 6)`` (rig screw) of features ``s`` at rig-frame lines ``(v, w)``."""

    def desired_features(self):
        return np.ascontiguousarray(self.features(self.target.l_left[None], self.target.l_right[None])[0])

    def desired_interaction(self):
        return np.ascontiguousarray(self.interaction(self.target.v[None], self.target.w[None], self.s_star[None])[0])

    def current_features(self, obs, out=None, work=None):
        return self.features(obs.l_left, obs.l_right, out, work)

    def current_interaction(self, obs, s, out=None, work=None):
        v, w = finite_lines(obs.v, obs.w, obs.valid)
        return self.interaction(v, w, s, out, work)
