"""Association of taught 3D lines with the lines of a new view, without a given correspondence.

Hypothesise and verify (a RANSAC without sampling: every hypothesis is tried, in one batch):

1. **Hypotheses.** Every pair of non-parallel taught lines ``(i, j)`` with every ordered pair of
   observed lines ``(k, l)``, each observed line in both orientations (a detected line's
   direction sign is arbitrary): 4 sign combinations. A rigid motion keeps the angle between
   two oriented lines, so combinations whose ``v_i·v_j`` and ``s_k s_l v_k·v_l`` differ by more
   than ``pair_angle_tol_deg`` are dropped before any pose is computed.
2. **Pose per hypothesis.** ``T_des_cur = (R, t)`` from the two line correspondences by
   :func:`stereovs.geometry.pose.estimate` (Umeyama + least squares, §3.1.1), batched over
   all hypotheses. Poses beyond the motion gate — how far the current view may be from the
   taught one: a rotation of at most ``max_rotation_deg`` and a displacement of the target's
   centre (``centre``, desired frame, e.g. the mean of the taught end points) of at most
   ``max_translation_m`` between the two views — are rejected. (The centre's displacement,
   unlike ``|t|``, does not depend on where the rig origin is: turning the rig by 20° about
   an object 1 m away moves the origin by 0.35 m but not the object in the view.)
3. **Verification on the full Plücker residual.** Every observed line is moved into the
   desired frame (``v' = R v``, ``w' = R w + t × R v``, eq. 3.3–3.4), with the sign that aligns
   it with the taught line, and compared with every taught line by its direction angle *and*
   its moment distance ``|w* − w'|`` (m; for near-parallel lines the distance between them).
   The cost ``min(1, (angle/angle_tol)² + (distance/distance_tol)²)`` is truncated (MSAC), the
   score of a hypothesis is the sum over the taught lines of their best cost, and the best
   hypothesis wins. Directions alone cannot tell a symmetric object's poses apart (an
   equilateral triangle's edge directions are the same after a 60° turn in its plane); its
   moments can (the edges then lie on the other side of the centre).
4. **Assignment.** One-to-one (Hungarian, :func:`stereovs.vision.associate.assign`) on the best
   hypothesis' costs (pairs at the truncation are forbidden), then the pose from all assigned
   lines and one more assignment with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.geometry import pose, so3
from stereovs.geometry.vec import cross, dot, norm
from stereovs.vision.associate import assign

__all__ = ["Association", "associate_lines"]


@dataclass(frozen=True)
class Association:
    """Result of :func:`associate_lines`.

    ``target_to_obs (n,)``: index of the observed line of each taught line (−1: none);
    ``sign (n,)``: ±1, multiply the observed ``(v, w)`` by it to orient it like the taught line;
    ``R, t``: ``T_des_cur`` from all assigned lines; ``valid``: at least ``min_matched``
    non-parallel lines assigned; ``n_matched``; ``score`` (MSAC score of the best hypothesis, lower is
    better) and ``runner_up_score`` (best hypothesis with a different assignment, inf if none);
    ``angle_residual_deg``, ``distance_residual_m (n,)`` of the assigned lines (NaN if none);
    ``n_hypotheses`` posed (after the angle test), ``n_gated`` inside the motion gate.
    """

    target_to_obs: np.ndarray
    sign: np.ndarray
    R: np.ndarray
    t: np.ndarray
    valid: bool
    n_matched: int
    score: float
    runner_up_score: float
    angle_residual_deg: np.ndarray
    distance_residual_m: np.ndarray
    n_hypotheses: int
    n_gated: int

    @property
    def T_des_cur(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T


def _pairs(v, min_sine, ordered):
    n = len(v)
    if ordered:
        I, J = np.nonzero(~np.eye(n, dtype=bool))
    else:
        I, J = np.triu_indices(n, 1)
    s = norm(cross(v[I], v[J]))
    keep = s >= min_sine
    return I[keep], J[keep]


def _costs(R, t, v_t, w_t, v_o, w_o, angle_tol, dist_tol):
    """Truncated costs ``(H, n, m)``, signs, angles (deg) and distances (m) of the observed lines
    moved by each pose ``(R (H, 3, 3), t (H, 3))`` against the taught lines."""
    Rv = np.einsum("hij,mj->hmi", R, v_o)
    Rw = np.einsum("hij,mj->hmi", R, w_o) + cross(t[:, None, :], Rv)
    c = np.einsum("ni,hmi->hnm", v_t, Rv)
    s = np.where(c < 0, -1.0, 1.0)
    ang = np.degrees(np.arccos(np.clip(np.abs(c), 0.0, 1.0)))
    d2 = dot(w_t, w_t)[None, :, None] + dot(Rw, Rw)[:, None, :] - 2.0 * s * np.einsum("ni,hmi->hnm", w_t, Rw)
    dist = np.sqrt(np.clip(d2, 0.0, None))
    cost = np.minimum((ang / angle_tol) ** 2 + (dist / dist_tol) ** 2, 1.0)
    return cost, s, ang, dist


def associate_lines(v_t, w_t, v_o, w_o, *, max_rotation_deg: float = 40.0, max_translation_m: float = 0.3,
                    angle_tol_deg: float = 3.0, distance_tol_m: float = 0.03, pair_angle_tol_deg: float = 6.0,
                    min_pair_sine: float = 0.2, centre=None, min_matched: int = 3) -> Association:
    """Associate taught lines ``(v_t, w_t) (n, 3)`` (desired rig frame) with observed lines
    ``(v_o, w_o) (m, 3)`` (current rig frame, any orientation); see the module doc.

    ``min_matched``: the association is valid when at least that many taught lines (or all of
    them, if fewer, and never fewer than two) are assigned: two lines alone cannot tell the
    edges of a symmetric object apart (any two edges of an equilateral triangle map exactly
    onto any other two). Never raises on degenerate input: with too few usable lines the
    result has ``valid = False``.
    """
    v_t, w_t = np.asarray(v_t, float).reshape(-1, 3), np.asarray(w_t, float).reshape(-1, 3)
    v_o, w_o = np.asarray(v_o, float).reshape(-1, 3), np.asarray(w_o, float).reshape(-1, 3)
    n = len(v_t)
    fin = np.all(np.isfinite(v_o), -1) & np.all(np.isfinite(w_o), -1)
    obs_idx = np.flatnonzero(fin)
    v_o, w_o = v_o[fin], w_o[fin]
    none = Association(np.full(n, -1), np.ones(n), np.eye(3), np.zeros(3), False, 0, np.inf, np.inf,
                       np.full(n, np.nan), np.full(n, np.nan), 0, 0)
    I, J = _pairs(v_t, min_pair_sine, ordered=False)
    K, L = _pairs(v_o, min_pair_sine, ordered=True)
    if len(I) == 0 or len(K) == 0:
        return none
    S = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    ang_t = np.degrees(np.arccos(np.clip(dot(v_t[I], v_t[J]), -1, 1)))  # (P,)
    cos_o = dot(v_o[K], v_o[L])  # (Q,)
    ang_o = np.degrees(np.arccos(np.clip(cos_o[:, None] * (S[:, 0] * S[:, 1])[None, :], -1, 1)))  # (Q, 4)
    p, q, s = np.nonzero(np.abs(ang_t[:, None, None] - ang_o[None]) <= pair_angle_tol_deg)
    if len(p) == 0:
        return none
    sk, sl = S[s, 0][:, None], S[s, 1][:, None]
    v_ref = np.stack([v_t[I[p]], v_t[J[p]]], 1)
    w_ref = np.stack([w_t[I[p]], w_t[J[p]]], 1)
    v_cur = np.stack([sk * v_o[K[q]], sl * v_o[L[q]]], 1)
    w_cur = np.stack([sk * w_o[K[q]], sl * w_o[L[q]]], 1)
    est = pose.estimate(v_ref, w_ref, v_cur, w_cur, sign_rule=False, residuals=False)
    theta = np.degrees(norm(so3.log(est.R)))
    c = np.zeros(3) if centre is None else np.asarray(centre, float)
    shift = norm(np.einsum("hji,hj->hi", est.R, c - est.t) - c)  # |Rᵀ (c − t) − c|: the centre seen from the current view
    gate = est.valid & (theta <= max_rotation_deg) & (shift <= max_translation_m)
    n_hyp = len(p)
    if not np.any(gate):
        return Association(**{**none.__dict__, "n_hypotheses": n_hyp})
    R, t = est.R[gate], est.t[gate]
    cost, _, _, _ = _costs(R, t, v_t, w_t, v_o, w_o, angle_tol_deg, distance_tol_m)
    score = cost.min(-1).sum(-1)
    best = int(np.argmin(score))
    # the runner-up: the best hypothesis whose nearest-line assignment differs from the winner's
    near = np.where(cost.min(-1) < 1.0, cost.argmin(-1), -1)
    differs = np.any(near != near[best], axis=-1)
    runner = float(score[differs].min()) if np.any(differs) else np.inf
    Rb, tb = R[best], t[best]
    for _ in range(2):
        t2o, sign, ang, dist, ok = _assign(Rb, tb, v_t, w_t, v_o, w_o, angle_tol_deg, distance_tol_m)
        if ok.sum() < 2:
            break
        e = pose.estimate(v_t[ok], w_t[ok], sign[ok, None] * v_o[t2o[ok]], sign[ok, None] * w_o[t2o[ok]],
                          sign_rule=False, residuals=False)
        if not e.valid:
            break
        Rb, tb = e.R, e.t
    t2o, sign, ang, dist, ok = _assign(Rb, tb, v_t, w_t, v_o, w_o, angle_tol_deg, distance_tol_m)
    valid = ok.sum() >= max(2, min(int(min_matched), n)) and norm(cross(*_two_spread(v_t[ok]))) >= min_pair_sine
    out_idx = np.where(ok, obs_idx[np.where(ok, t2o, 0)], -1)
    return Association(out_idx, np.where(ok, sign, 1.0), Rb, tb, bool(valid), int(ok.sum()), float(score[best]), runner,
                       np.where(ok, ang, np.nan), np.where(ok, dist, np.nan), n_hyp, int(gate.sum()))


def _assign(R, t, v_t, w_t, v_o, w_o, angle_tol, dist_tol):
    cost, s, ang, dist = _costs(R[None], t[None], v_t, w_t, v_o, w_o, angle_tol, dist_tol)
    cost, s, ang, dist = cost[0], s[0], ang[0], dist[0]
    t2o, _ = assign(np.where(cost < 1.0, cost, np.inf))
    ok = t2o >= 0
    j = np.where(ok, t2o, 0)
    rows = np.arange(len(v_t))
    return t2o, s[rows, j], ang[rows, j], dist[rows, j], ok


def _two_spread(v):
    """The two most perpendicular directions of ``v (k, 3)`` (for the validity test)."""
    if len(v) < 2:
        return np.zeros(3), np.zeros(3)
    c = np.abs(v @ v.T)
    i, j = np.unravel_index(np.argmin(c + 2 * np.eye(len(v))), c.shape)
    return v[i], v[j]
