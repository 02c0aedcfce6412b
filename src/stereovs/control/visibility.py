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
``visibility_infeasible``.

**Joint limits**: ``apply(..., joints=(q, lower, upper, G))`` adds the rows of
:func:`joint_limit_rows` (the joints kept ``joint_margin_deg`` inside ``[lower, upper]`` under the
arm's rates ``q̇ = G τ``). The engine passes the plant's declared
:meth:`stereovs.sim.ports.Plant.joint_rate_model` (None for a plant without an arm: no rows);
for the Viper plant ``[lower, upper]`` is the range its ``joint_limit`` stop allows and ``G`` its
damped least-squares map (:func:`stereovs.robot.sim_plant.rate_map`). The rows are exact, not
first order: the plant integrates ``q ← q + q̇ dt`` with ``q̇`` a scaling in (0, 1] of ``G τ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry.stereo import StereoRig
from stereovs.geometry.vec import cross, dot, norm, rows_times

#: keys of the scenario's ``[visibility]`` table
KEYS = (
    "enabled", "margin_px", "barrier_gain", "min_conditioning", "max_step_px", "rotation_scale_m",
    "candidates", "sweeps", "patience", "joint_margin_deg",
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
    joint_margin_deg: float = 2.0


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
        joint_margin_deg=rd.number(tab, "joint_margin_deg", default=d.joint_margin_deg, min=0.0, max=90.0),
    )


# --- the constraints --------------------------------------------------------------------------
def endpoints_on_lines(px_left, v, w, rig: StereoRig) -> np.ndarray:
    """End points ``X (B, n, 2, 3)`` (rig frame, m): on each reconstructed line ``(v, w) (B, n, 3)``,
    the point nearest to the left camera's ray through the measured end point ``px_left (B, n, 2, 2)``."""
    cam = rig.left
    C = cam.center
    ph = np.concatenate([px_left, np.ones(px_left.shape[:-1] + (1,))], axis=-1)
    M = cam.R.T @ np.linalg.inv(cam.K)  # ray direction d = Rᵀ K⁻¹ p̃
    d = rows_times(ph, M.T)
    v = v[:, :, None, :]
    P0 = cross(v, w[:, :, None, :])  # foot of the perpendicular (unit v)
    w0 = P0 - C
    b, c, e, f = dot(v, d), dot(d, d), dot(d, w0), dot(v, w0)
    den = c - b * b  # |v| = 1
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (b * e - c * f) / den
    return P0 + s[..., None] * v


def pixel_rates(X, rig: StereoRig, margin: float = 0.0):
    """For points ``X (B, q, 3)`` (rig frame): per camera the pixels ``p (B, q, 2)`` and the rows
    ``J (B, q, 2, 6)`` with ``ṗ = J τ`` for the rig screw ``τ = (V, Ω)`` (our convention), formed
    from the same terms the layer uses (:class:`_CameraTerms`)."""
    X = np.asarray(X, float)
    out = []
    B, q = X.shape[:2]
    pt = np.broadcast_to(np.arange(q), (B, q))
    for cam in rig.cameras:
        c = _CameraTerms(X, cam, margin)
        rows = []
        for ax in (0, 1):
            a = c.rows_a(pt, np.full((B, q), ax))
            with np.errstate(invalid="ignore", divide="ignore"):
                rows.append(np.concatenate([-a, cross(a, X)], axis=-1) * c.invZ[..., None])
        out.append((np.stack(c.p, axis=-1), np.stack(rows, axis=-2)))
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


def joint_limit_rows(q, lower, upper, G, dt: float, margin_rad: float, gamma: float):
    """Rows ``A τ ≤ b`` keeping the joints ``q (B, n)`` (rad) ``margin_rad`` inside ``[lower, upper]``
    under the joint rates ``q̇ = G τ`` (``G (B, n, 6)``), with the same barrier as the image rows:
    ``A (B, 2n, 6)``, ``b (B, 2n)`` (upper limits first)."""
    q = np.asarray(q, float)
    h_hi = np.asarray(upper, float) - margin_rad - q
    h_lo = q - np.asarray(lower, float) - margin_rad
    A = np.concatenate([dt * G, -dt * G], axis=1)
    b = gamma * np.concatenate([h_hi, h_lo], axis=1)
    return A, b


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


class _CameraTerms:
    """What the image constraints of one camera need, for points ``X (B, q, 3)``: pixels
    ``p0, p1 (B, q)``, depth ``Z``, the slack of the nearer border per axis ``s (B, q, 2)`` and its
    sign ``sg`` (``ṡ = sg ṗ``). The rows ``a_i = (K_i − p_i e₃ᵀ) R`` are formed only for the rows
    given to the QP (:meth:`rows_a`); the rates use ``a_i·Ẋ = (K R)_i·Ẋ − p_i (K R)_3·Ẋ``
    (``K``'s last row is ``e₃ᵀ``), one BLAS product per camera."""

    def __init__(self, X, cam, margin: float):
        KR = cam.K @ cam.R
        self.KR_T = KR.T.copy()
        h = rows_times(X, self.KR_T) + cam.K @ cam.t
        Z = h[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            self.invZ = 1.0 / Z
        self.Z, self.p = Z, (h[..., 0] * self.invZ, h[..., 1] * self.invZ)
        s = np.empty(Z.shape + (2,))
        sg = np.empty(Z.shape + (2,))
        for i, (pi, hi) in enumerate(((self.p[0], cam.width - 1.0 - margin), (self.p[1], cam.height - 1.0 - margin))):
            lo_s, hi_s = pi - margin, hi - pi
            use_lo = lo_s <= hi_s
            s[..., i] = np.where(use_lo, lo_s, hi_s)
            sg[..., i] = np.where(use_lo, 1.0, -1.0)
        self.s, self.sg = s, sg

    def sub(self, idx) -> "_CameraTerms":
        """The terms of the runs ``idx``."""
        out = object.__new__(_CameraTerms)
        out.KR_T = self.KR_T
        out.Z, out.invZ, out.p = self.Z[idx], self.invZ[idx], (self.p[0][idx], self.p[1][idx])
        out.s, out.sg = self.s[idx], self.sg[idx]
        return out

    def rows_a(self, pt, ax):
        """``a_i`` ``(b, k, 3)`` of the points ``pt (b, k)`` and axes ``ax (b, k)`` (0: u, 1: v)."""
        KR = self.KR_T.T
        p = np.where(ax == 0, np.take_along_axis(self.p[0], pt, axis=1), np.take_along_axis(self.p[1], pt, axis=1))
        K_i = np.where((ax == 0)[..., None], KR[0], KR[1])
        return K_i - p[..., None] * KR[2]

    def rates(self, Xdot):
        """``ṗ (B, q, 2)`` for the point velocities ``Xdot (B, q, 3)`` (rig frame)."""
        m = rows_times(Xdot, self.KR_T)
        out = np.empty(self.Z.shape + (2,))
        with np.errstate(invalid="ignore"):
            np.multiply(m[..., 0] - self.p[0] * m[..., 2], self.invZ, out=out[..., 0])
            np.multiply(m[..., 1] - self.p[1] * m[..., 2], self.invZ, out=out[..., 1])
        return out


def _point_velocities(X, tau):
    """``Ẋ = −V + X × Ω`` ``(B, q, 3)`` of static points ``X (B, q, 3)`` for rig screws ``tau (B, 6)``."""
    return cross(X, tau[:, None, 3:]) - tau[:, None, :3]


class VisibilityLayer:
    """The layer for one batch: ``apply(twist, obs, vis)`` returns the corrected screw and ``infeasible``.

    Constraint rows are indexed ``(camera, point, axis)`` (image borders) then lines
    (conditioning). Only the runs whose screw would break a constraint build rows and solve
    the QP; every run's result depends on its own data only.
    """

    def __init__(self, spec: VisibilitySpec, rig: StereoRig, dt: float):
        self.spec = spec
        self.rig = rig
        self.dt = float(dt)
        rho = spec.rotation_scale_m
        self.scale = np.array([1.0, 1.0, 1.0, rho, rho, rho])  # y = W^½ τ

    def _terms(self, obs, vis):
        X = endpoints_on_lines(np.asarray(vis.px_left, float), obs.v, obs.w, self.rig)
        X = X.reshape(X.shape[0], -1, 3)
        cams = [_CameraTerms(X, cam, self.spec.margin_px) for cam in self.rig.cameras]
        cond = None
        if self.spec.min_conditioning > 0:
            c = line_conditioning(obs.v, obs.w, self.rig)
            cond = (c - self.spec.min_conditioning, conditioning_rates(obs.v, obs.w, self.rig))
        return X, cams, cond

    def _slack_and_rate(self, X, cams, cond, tau, pdot=None, extra=None):
        """Barrier slack ``γ h (B, m)`` and the rate ``−dt ḣ (B, m)`` of every row under ``tau``
        (``pdot``: the pixel rates under ``tau`` of each camera, when already computed; ``extra``:
        rows ``(A (B, r, 6), b (B, r))`` appended, e.g. :func:`joint_limit_rows`)."""
        if pdot is None:
            Xd = _point_velocities(X, tau)
            pdot = [c.rates(Xd) for c in cams]
        b = [self.spec.barrier_gain * c.s.reshape(X.shape[0], -1) for c in cams]
        r = [-self.dt * (c.sg * pd).reshape(X.shape[0], -1) for c, pd in zip(cams, pdot)]
        if cond is not None:
            b.append(self.spec.barrier_gain * cond[0])
            r.append(-self.dt * np.einsum("bnj,bj->bn", cond[1], tau))
        if extra is not None:
            b.append(extra[1])
            r.append(np.einsum("brj,bj->br", extra[0], tau))
        b, r = np.concatenate(b, axis=1), np.concatenate(r, axis=1)
        ok = np.isfinite(b) & np.isfinite(r)  # lines not reconstructed, points behind: no rows
        return np.where(ok, b, np.inf), np.where(ok, r, 0.0)

    def _rows(self, X, cams, cond, rows, extra=None):
        """Screw rows ``A (b, k, 6)`` (``A τ = −dt ḣ``) of the selected rows ``rows (b, k)``."""
        q = X.shape[1]
        per_cam = 2 * q
        k = rows.shape[1]
        A = np.zeros(rows.shape + (6,))
        for ci, c in enumerate(cams):
            local = rows - ci * per_cam
            m = (local >= 0) & (local < per_cam)
            pt, ax = np.clip(local, 0, per_cam - 1) // 2, np.clip(local, 0, per_cam - 1) % 2
            Xp = np.take_along_axis(X, pt[..., None], axis=1)
            Z = np.take_along_axis(c.Z, pt, axis=1)
            sg = np.take_along_axis(c.sg.reshape(X.shape[0], -1), np.clip(local, 0, per_cam - 1), axis=1)
            a = c.rows_a(pt, ax)
            with np.errstate(invalid="ignore", divide="ignore"):
                f = (-self.dt * sg / Z)[..., None]
                blk = np.concatenate([-a * f, cross(a, Xp) * f], axis=-1)
            A = np.where(m[..., None], blk, A)
        base = 2 * per_cam
        if cond is not None:
            local = rows - base
            m = (local >= 0) & (local < cond[1].shape[1])
            g = np.take_along_axis(cond[1], np.clip(local, 0, cond[1].shape[1] - 1)[..., None], axis=1)
            A = np.where(m[..., None], -self.dt * g, A)
            base += cond[1].shape[1]
        if extra is not None:
            local = rows - base
            m = local >= 0
            g = np.take_along_axis(extra[0], np.clip(local, 0, extra[0].shape[1] - 1)[..., None], axis=1)
            A = np.where(m[..., None], g, A)
        return np.where(np.isfinite(A), A, 0.0)[:, :k]

    def constraints(self, obs, vis):
        """All rows ``A τ ≤ b``: ``(A (B, m, 6), b (B, m))`` (for tests and diagnostics)."""
        X, cams, cond = self._terms(obs, vis)
        b, _ = self._slack_and_rate(X, cams, cond, np.zeros((X.shape[0], 6)))
        rows = np.broadcast_to(np.arange(b.shape[1]), b.shape)
        return self._rows(X, cams, cond, rows), b

    def _step_factor(self, X, cams, tau, pdot=None) -> np.ndarray:
        """Scale ``≤ 1`` so that no end point is predicted to move more than ``max_step_px``."""
        if pdot is None:
            Xd = _point_velocities(X, tau)
            pdot = [c.rates(Xd) for c in cams]
        d = np.zeros(X.shape[0])
        for pd in pdot:
            m = pd * self.dt
            dd = np.sqrt(m[..., 0] ** 2 + m[..., 1] ** 2)
            d = np.maximum(d, np.max(np.where(np.isfinite(dd), dd, 0.0), axis=1))
        lim = self.spec.max_step_px
        return np.where(d > lim, lim / np.maximum(d, 1e-300), 1.0)

    def apply(self, twist, obs, vis, joints=None):
        """``joints = (q, lower, upper, G)`` (a :class:`stereovs.sim.ports.JointRateModel`, or None):
        the arm's joints (rad), their range and the map ``q̇ = G τ`` when a robot carries the rig;
        their limits become rows too."""
        sp = self.spec
        tau = np.array(twist, dtype=float)
        X, cams, cond = self._terms(obs, vis)
        extra = None
        if joints is not None:
            extra = joint_limit_rows(*joints, self.dt, np.deg2rad(sp.joint_margin_deg), sp.barrier_gain)
        Xd = _point_velocities(X, tau)
        pdot = [c.rates(Xd) for c in cams]
        b, rate = self._slack_and_rate(X, cams, cond, tau, pdot, extra)
        if sp.max_step_px > 0:  # trust region of the law's own step (the rates are linear in τ)
            f0 = self._step_factor(X, cams, tau, pdot)
            tau *= f0[:, None]
            rate = rate * f0[:, None]
        need = np.any(rate > b, axis=1)
        infeasible = np.zeros(tau.shape[0], bool)
        if need.any():
            idx = np.flatnonzero(need)
            Xn, tn = X[idx], tau[idx]
            cn = [c.sub(idx) for c in cams]
            condn = None if cond is None else (cond[0][idx], cond[1][idx])
            extran = None if extra is None else (extra[0][idx], extra[1][idx])
            bn, rn = b[idx], rate[idx]
            k = min(sp.candidates, bn.shape[1])
            sel = np.argsort(bn - rn, axis=1, kind="stable")[:, :k]
            Ak = self._rows(Xn, cn, condn, sel, extran) / self.scale
            bk = np.take_along_axis(bn, sel, axis=1)
            bk = np.where(np.isfinite(bk), bk, 1e300)
            t_new = hildreth(tn * self.scale, Ak, bk, sp.sweeps) / self.scale
            # guard: keep every row with h ≥ 0 (those not among the candidates too)
            _, r_new = self._slack_and_rate(Xn, cn, condn, t_new, extra=extran)
            with np.errstate(invalid="ignore", divide="ignore"):
                lim = np.where((r_new > bn) & (bn >= 0), bn / r_new, 1.0)
            f = np.clip(np.min(lim, axis=1), 0.0, 1.0)
            t_new *= f[:, None]
            viol = r_new * f[:, None] - bn
            infeasible[idx] = np.any(viol > 1e-6 * (np.abs(bn) + 1.0), axis=1)
            if sp.max_step_px > 0:  # only the corrected runs can have a longer step now
                t_new *= self._step_factor(Xn, cn, t_new)[:, None]
            tau[idx] = t_new
        return tau, infeasible


def make_layer(spec: VisibilitySpec | None, rig: StereoRig, dt: float) -> VisibilityLayer | None:
    """The layer of a scenario's ``[visibility]`` spec, or None when it is not enabled."""
    if spec is None or not spec.enabled:
        return None
    if not isinstance(spec, VisibilitySpec):
        raise ConfigError(f"visibility: expected a VisibilitySpec, got {type(spec).__name__}")
    return VisibilityLayer(spec, rig, dt)
