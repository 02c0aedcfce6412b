"""A visibility and limits layer between any control law and the plant (beyond the thesis;
``docs/laws/visibility.md``). Enabled in a scenario by ``[visibility] enabled = true``.

Each iteration the law's screw ``τ₀ = (V, Ω)`` (rig body frame) is replaced by the screw
closest to it in the metric ``‖V‖² + ρ² ‖Ω‖²`` that satisfies, to first order over one step
``dt``, a discrete-time barrier condition ``h(k+1) ≥ (1 − γ) h(k)`` on each constraint ``h ≥ 0``::

    min_τ  ½ (τ − τ₀)ᵀ W (τ − τ₀)   s.t.   −dt ∂h_j/∂τ · τ ≤ γ h_j   (all j)

with the constraints

* **image margins**: for every segment end point in both images, its distance in pixels to the
  nearer vertical and the nearer horizontal image border minus ``margin_px``. ``∂h/∂τ`` is the
  point interaction matrix in our convention: a static point ``X`` (rig frame) moves as
  ``Ẋ = −V + X × Ω``; in a camera ``(K, R, t)`` with ``X_c = R X + t``, ``Z = X_c,z`` and pixel
  ``p``: ``ṗ = (1/Z) (K₁₂ − p e₃ᵀ) R Ẋ``, so the row of ``V`` is ``−a/Z`` and the row of ``Ω``
  is ``(a × X)/Z`` for each row ``a`` of ``(K₁₂ − p e₃ᵀ) R``. ``X`` is the point of the
  reconstructed line nearest to the left camera's ray through the measured end point (the
  controller's rig model; no ground truth).
* **baseline-singular lines** (``min_conditioning > 0``): ``c_i − c_min`` with ``c_i`` the sine
  between the line's two interpretation planes, whose normals are ``w − C × v`` for the camera
  centres ``C``; ``∂c/∂τ`` by central differences of that closed form along the line rates
  ``v̇ = v × Ω``, ``ẇ = w × Ω + v × V``.

The QP is solved per run by Hildreth's dual coordinate ascent over the ``candidates`` most
critical constraints (smallest predicted slack under ``τ₀``), ``sweeps`` passes, batched over the
runs (numpy over the batch, a Python loop over the few constraints only); runs whose ``τ₀``
already satisfies every constraint skip it. Then a step bound: the screw is scaled so that no
end point is predicted to move more than ``max_step_px`` in one step (the trust region of the
first-order prediction), and, for constraints with ``h ≥ 0``, by the largest factor that keeps
them all (the guard for constraints not among the candidates).

``infeasible (B,)``: the constraints could not all be met (a violated constraint left after the
solve); the engine stops a run that stays infeasible for ``patience`` iterations with outcome
``visibility_infeasible``. Joint limits of a robot plant are not handled by this layer (the
robot plants' own safety layer stops the run, outcome ``joint_limit``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry.stereo import StereoRig
from stereovs.geometry.vec import cross, dot, norm

#: keys of the scenario's ``[visibility]`` table
KEYS = (
    "enabled", "margin_px", "barrier_gain", "min_conditioning", "max_step_px", "rotation_scale_m",
    "candidates", "sweeps", "patience",
)


@dataclass(frozen=True)
class VisibilitySpec:
    """``[visibility]``: ``enabled``; ``margin_px`` (≥ 0) kept between every end point and the image
    borders; ``barrier_gain`` γ ∈ (0, 1]: the fraction of a constraint's slack one step may use;
    ``min_conditioning`` ∈ [0, 1): lines kept at least this far (sine between the interpretation
    planes) from the baseline-singular configuration, 0 = off; ``max_step_px`` (> 0, or 0 = off):
    largest predicted end-point motion per step; ``rotation_scale_m`` ρ (> 0): the metric
    ``‖V‖² + ρ²‖Ω‖²``; ``candidates``: constraints per run given to the QP; ``sweeps``: Hildreth
    passes; ``patience``: infeasible iterations before the run stops."""

    enabled: bool = False
    margin_px: float = 10.0
    barrier_gain: float = 0.5
    min_conditioning: float = 0.0
    max_step_px: float = 25.0
    rotation_scale_m: float = 1.0
    candidates: int = 8
    sweeps: int = 8
    patience: int = 5


def parse(rd, tab: dict) -> VisibilitySpec:
    """The ``[visibility]`` table read with a :class:`stereovs.tables.TableReader` ``rd`` (whose
    messages name ``visibility.<key>``; unknown keys are refused by the caller's ``allowed``)."""
    d = VisibilitySpec()
    return VisibilitySpec(
        enabled=rd.boolean(tab, "enabled", default=d.enabled),
        margin_px=rd.number(tab, "margin_px", default=d.margin_px, min=0.0, max=1e4),
        barrier_gain=rd.number(tab, "barrier_gain", default=d.barrier_gain, min=0.0, min_open=True, max=1.0),
        min_conditioning=rd.number(tab, "min_conditioning", default=d.min_conditioning, min=0.0, max=1.0, max_open=True),
        max_step_px=rd.number(tab, "max_step_px", default=d.max_step_px, min=0.0, max=1e6),
        rotation_scale_m=rd.number(tab, "rotation_scale_m", default=d.rotation_scale_m, min=0.0, min_open=True, max=1e3),
        candidates=int(rd.integer(tab, "candidates", default=d.candidates, min=1, max=64)),
        sweeps=int(rd.integer(tab, "sweeps", default=d.sweeps, min=1, max=100)),
        patience=int(rd.integer(tab, "patience", default=d.patience, min=1, max=10_000)),
    )


# --- the constraints --------------------------------------------------------------------------
def endpoints_on_lines(px_left, v, w, rig: StereoRig) -> np.ndarray:
    """End points ``X (B, n, 2, 3)`` (rig frame, m): on each reconstructed line ``(v, w) (B, n, 3)``,
    the point nearest to the left camera's ray through the measured end point ``px_left (B, n, 2, 2)``."""
    cam = rig.left
    C = cam.center
    ph = np.concatenate([px_left, np.ones(px_left.shape[:-1] + (1,))], axis=-1)
    M = cam.R.T @ np.linalg.inv(cam.K)  # ray direction d = Rᵀ K⁻¹ p̃
    d = ph[..., 0, None] * M[:, 0] + ph[..., 1, None] * M[:, 1] + ph[..., 2, None] * M[:, 2]
    v = v[:, :, None, :]
    P0 = cross(v, w[:, :, None, :])  # foot of the perpendicular (unit v)
    w0 = P0 - C
    b, c, e, f = dot(v, d), dot(d, d), dot(d, w0), dot(v, w0)
    den = c - b * b  # |v| = 1
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (b * e - c * f) / den
    return P0 + s[..., None] * v


def pixel_rates(X, rig: StereoRig):
    """For points ``X (..., 3)`` (rig frame): per camera the pixels ``p (..., 2)`` and the rows
    ``J (..., 2, 6)`` with ``ṗ = J τ`` for the rig screw ``τ = (V, Ω)`` (our convention)."""
    out = []
    for cam in rig.cameras:
        Xc = X @ cam.R.T + cam.t
        Z = Xc[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            h = Xc @ cam.K.T
            p = h[..., :2] / Z[..., None]
            rows = []
            for i in range(2):  # a = (K_i − p_i e₃) R
                a = (cam.K[i] - p[..., i, None] * np.array([0.0, 0.0, 1.0])) @ cam.R
                rows.append(np.concatenate([-a, cross(a, X)], axis=-1) / Z[..., None])
        out.append((p, np.stack(rows, axis=-2)))
    return out


def line_conditioning(v, w, rig: StereoRig) -> np.ndarray:
    """Sine between the two interpretation planes of lines ``(..., 3)``: normals ``w − C × v``."""
    nl = w - cross(rig.left.center, v)
    nr = w - cross(rig.right.center, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        return norm(cross(nl, nr)) / (norm(nl) * norm(nr))


def conditioning_rates(v, w, rig: StereoRig, h: float = 1e-6) -> np.ndarray:
    """``∂c/∂τ (..., 6)`` of :func:`line_conditioning` (central differences along the line rates)."""
    g = np.empty(v.shape[:-1] + (6,))
    for k in range(6):
        e = np.zeros(3)
        e[k % 3] = 1.0
        if k < 3:  # V
            dv, dw = np.zeros(v.shape), cross(v, e)
        else:  # Ω
            dv, dw = cross(v, e), cross(w, e)
        g[..., k] = (line_conditioning(v + h * dv, w + h * dw, rig) - line_conditioning(v - h * dv, w - h * dw, rig)) / (2 * h)
    return g


def image_constraints(p, J, width: int, height: int, margin: float):
    """Slack ``s`` and its screw rows ``G`` (``ṡ = G τ``) of the nearer vertical and horizontal
    border for pixels ``p (..., 2)`` with rows ``J (..., 2, 6)``: ``s (..., 2)``, ``G (..., 2, 6)``."""
    hi = np.array([width - 1.0, height - 1.0]) - margin
    lo_s = p - margin
    hi_s = hi - p
    use_lo = lo_s <= hi_s
    s = np.where(use_lo, lo_s, hi_s)
    G = np.where(use_lo[..., None], J, -J)
    return s, G


# --- the QP ---------------------------------------------------------------------------------
def hildreth(y0, A, b, sweeps: int):
    """``argmin ½‖y − y₀‖² s.t. A y ≤ b`` by Hildreth's dual coordinate ascent, batched:
    ``y0 (B, 6)``, ``A (B, k, 6)``, ``b (B, k)``; rows of zero norm are ignored."""
    y = y0.copy()
    lam = np.zeros(b.shape)
    n2 = np.sum(A * A, axis=-1)
    ok = n2 > 0
    inv = np.where(ok, 1.0 / np.where(ok, n2, 1.0), 0.0)
    for _ in range(sweeps):
        for j in range(A.shape[1]):
            a = A[:, j]
            r = (np.sum(a * y, axis=-1) - b[:, j]) * inv[:, j]
            new = np.maximum(0.0, lam[:, j] + r)
            y -= (new - lam[:, j])[:, None] * a
            lam[:, j] = new
    return y


class VisibilityLayer:
    """The layer for one batch: ``apply(twist, obs, vis)`` returns the corrected screw and ``infeasible``."""

    def __init__(self, spec: VisibilitySpec, rig: StereoRig, dt: float):
        self.spec = spec
        self.rig = rig
        self.dt = float(dt)
        rho = spec.rotation_scale_m
        self.scale = np.array([1.0, 1.0, 1.0, rho, rho, rho])  # y = W^½ τ

    def constraints(self, obs, vis):
        """``(A (B, m, 6), b (B, m), J_pts (B, q, 2, 6))``: all rows ``A τ ≤ b`` and the pixel rows."""
        sp, rig, dt = self.spec, self.rig, self.dt
        B = obs.v.shape[0]
        X = endpoints_on_lines(np.asarray(vis.px_left, float), obs.v, obs.w, rig)
        A_parts, b_parts, J_parts = [], [], []
        for cam, (p, J) in zip(rig.cameras, pixel_rates(X, rig)):
            s, G = image_constraints(p, J, cam.width, cam.height, sp.margin_px)
            A_parts.append(-dt * G.reshape(B, -1, 6))
            b_parts.append(sp.barrier_gain * s.reshape(B, -1))
            J_parts.append(J.reshape(B, -1, 2, 6))
        if sp.min_conditioning > 0:
            c = line_conditioning(obs.v, obs.w, rig)
            A_parts.append(-dt * conditioning_rates(obs.v, obs.w, rig))
            b_parts.append(sp.barrier_gain * (c - sp.min_conditioning))
        A = np.concatenate(A_parts, axis=1)
        b = np.concatenate(b_parts, axis=1)
        bad = ~(np.all(np.isfinite(A), axis=-1) & np.isfinite(b))  # lines not reconstructed: no rows
        return np.where(bad[..., None], 0.0, A), np.where(bad, np.inf, b), np.concatenate(J_parts, axis=1)

    def apply(self, twist, obs, vis):
        sp, dt = self.spec, self.dt
        twist = np.asarray(twist, float)
        A, b, J = self.constraints(obs, vis)
        tau = twist.copy()
        if sp.max_step_px > 0:  # trust region of the law's own step
            tau *= self._step_factor(J, tau)[:, None]
        slack = b - np.einsum("bmj,bj->bm", A, tau)
        need = np.any(slack < 0, axis=1)
        infeasible = np.zeros(tau.shape[0], bool)
        if need.any():
            idx = np.flatnonzero(need)
            An, bn, sn = A[idx], b[idx], slack[idx]
            k = min(sp.candidates, An.shape[1])
            sel = np.argsort(sn, axis=1, kind="stable")[:, :k]
            Ak = np.take_along_axis(An, sel[..., None], axis=1) / self.scale
            bk = np.take_along_axis(bn, sel, axis=1)
            y = hildreth(tau[idx] * self.scale, Ak, bk, sp.sweeps)
            t_new = y / self.scale
            # guard: keep every constraint with h ≥ 0 (those not among the candidates too)
            rate = np.einsum("bmj,bj->bm", An, t_new)
            with np.errstate(invalid="ignore", divide="ignore"):
                lim = np.where((rate > bn) & (bn >= 0), bn / rate, 1.0)
            t_new *= np.clip(np.min(lim, axis=1), 0.0, 1.0)[:, None]
            viol = np.einsum("bmj,bj->bm", An, t_new) - bn
            tol = 1e-6 * (np.abs(bn) + 1.0)
            infeasible[idx] = np.any(np.where(np.isfinite(bn), viol > tol, False), axis=1)
            tau[idx] = t_new
        if sp.max_step_px > 0:
            tau *= self._step_factor(J, tau)[:, None]
        return tau, infeasible

    def _step_factor(self, J, tau) -> np.ndarray:
        """Scale ``≤ 1`` so that no end point is predicted to move more than ``max_step_px``."""
        m = np.einsum("bqij,bj->bqi", J, tau) * self.dt
        d = np.sqrt(m[..., 0] ** 2 + m[..., 1] ** 2)
        d = np.max(np.where(np.isfinite(d), d, 0.0), axis=1)
        lim = self.spec.max_step_px
        return np.where(d > lim, lim / np.maximum(d, 1e-300), 1.0)


def make_layer(spec: VisibilitySpec | None, rig: StereoRig, dt: float) -> VisibilityLayer | None:
    """The layer of a scenario's ``[visibility]`` spec, or None when it is not enabled."""
    if spec is None or not spec.enabled:
        return None
    if not isinstance(spec, VisibilitySpec):
        raise ConfigError(f"visibility: expected a VisibilitySpec, got {type(spec).__name__}")
    return VisibilityLayer(spec, rig, dt)
