"""Numerical inverse kinematics of the rig pose: Levenberg–Marquardt with restarts.

For a target ``T* = T_base_rig*`` the residual is the body-frame pose error

    e(q) = log( T_base_rig(q)⁻¹ · T* ) ∈ R⁶        (twist (V, Ω), metres and radians)

whose linearisation is ``e(q + Δq) ≈ e(q) − J_rig(q) Δq`` (because
``T(q + Δq) ≈ T(q) exp(J_rig Δq)``). Each iteration solves the Levenberg–Marquardt system
(Levenberg 1944, Marquardt 1963; Nocedal & Wright, *Numerical Optimization*, §10.3)

    (J_rigᵀ J_rig + μ I) Δq = J_rigᵀ e

caps the step at ``max_step`` rad (∞-norm), projects ``q + Δq`` onto the joint limits
(a projected LM, so every iterate respects them), and accepts it if ``½‖e‖²`` decreased
(then μ ← μ/3) or rejects it (μ ← 4μ). Joints at a bound whose step points outward are held
fixed for that iteration (an active-set projection; Kanzow, Yamashita & Fukushima 2004 study
such projected LM methods). Several seeds — the caller's guess (or the middle of the joint
ranges) and random configurations from a seeded generator — run in lockstep as one batch
(batched FK and Jacobian), as do several targets. A seed that stalls (a local minimum of
``½‖e‖²`` or a dead end against the limits: μ grew to 1e6) is replaced by a fresh random
seed while the restart budget lasts. The run stops when every target has a converged seed;
among the converged seeds the one nearest the caller's guess wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import StereovsError
from stereovs.geometry import se3
from stereovs.geometry.validate import as_array
from stereovs.robot.dh import DHRobot, as_joint_array


class IKError(StereovsError):
    """A target rig pose was not reached within tolerance.

    Attributes: ``q_best`` (joint vectors of the best attempt per target, ``(..., n)``),
    ``position_residual`` (m) and ``rotation_residual`` (rad) of those attempts, and
    ``failed`` (bool mask of the targets that were not reached).
    """

    def __init__(self, message, q_best, position_residual, rotation_residual, failed):
        super().__init__(message)
        self.q_best = q_best
        self.position_residual = position_residual
        self.rotation_residual = rotation_residual
        self.failed = failed


@dataclass(frozen=True)
class IKResult:
    """Solution of :func:`solve_ik`; arrays carry the batch shape ``B`` of the targets.

    ``q`` joint vectors ``B + (n,)`` (rad) inside the limits; ``position_error`` (m) and
    ``rotation_error`` (rad) of ``fk_rig(q)`` against the target; ``iterations`` used by the
    lockstep run; ``seed`` the lane that won (lane 0 starts from the caller's guess or
    mid-range; it may have restarted from a random seed since).
    """

    q: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    iterations: int
    seed: np.ndarray


def _residual(robot: DHRobot, q: np.ndarray, T_target: np.ndarray):
    T, J = robot.fk_jacobian_rig(q)
    e = se3.log(se3.inverse(T) @ T_target)
    return T, J, e


def solve_ik(
    robot: DHRobot,
    T_base_rig,
    q_guess=None,
    *,
    restarts: int = 48,
    lanes: int = 8,
    max_iterations: int = 600,
    tol_position: float = 1e-11,
    tol_rotation: float = 1e-11,
    max_step: float = 0.5,
    rng=0,
) -> IKResult:
    """Joint vector(s) putting the rig at ``T_base_rig`` (``(4, 4)`` or ``(..., 4, 4)``).

    ``q_guess``: optional joint vector ``(n,)`` or ``(..., n)`` (broadcast to the targets),
    used as the first seed and to choose among solutions; without it the first seed is the
    middle of the joint ranges. Each target runs ``lanes`` seeds in lockstep; a lane that
    stalls (μ reached 1e6: a local minimum or a dead end against the limits) restarts from a
    new random configuration, at most ``restarts`` times per target (generator seeded by
    ``rng``, so results are reproducible). Tolerances: position (m) and rotation (rad) of
    the pose error. Raises :class:`IKError`, stating the best residuals reached, when a
    target is not reached (outside the workspace, or only reachable outside the joint
    limits).
    """
    T_target = as_array("T_base_rig", T_base_rig, (4, 4))
    batch = T_target.shape[:-2]
    n = robot.n_joints
    for name, v, least in (("restarts", restarts, 0), ("lanes", lanes, 1), ("max_iterations", max_iterations, 1)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < least:
            raise StereovsError(f"solve_ik: {name} must be an integer ≥ {least}, got {v!r}")
    for name, v in (("tol_position", tol_position), ("tol_rotation", tol_rotation), ("max_step", max_step)):
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise StereovsError(f"solve_ik: {name} must be a positive number, got {v!r}")
    gen = np.random.default_rng(rng)
    B = int(np.prod(batch, dtype=int))
    targets = T_target.reshape(B, 4, 4)
    lo, hi = robot.lower, robot.upper
    if q_guess is None:
        first = np.broadcast_to(0.5 * (lo + hi), (B, n))
        guess = None
    else:
        g = as_joint_array("q_guess", q_guess, n)
        try:
            g = np.broadcast_to(g, batch + (n,))
        except ValueError:
            raise StereovsError(f"solve_ik: q_guess of shape {g.shape} does not broadcast to the "
                                f"targets' batch shape {batch}") from None
        guess = np.clip(g.reshape(B, n), lo, hi)
        first = guess
    S = lanes
    seeds = np.empty((B, S, n))
    seeds[:, 0] = first
    seeds[:, 1:] = robot.random_configurations(gen, (B, S - 1))
    budget = np.full(B, restarts)

    # lockstep projected LM over the B·S lanes
    owner = np.repeat(np.arange(B), S)
    q = seeds.reshape(B * S, n)
    tgt = targets[owner]
    T, J, e = _residual(robot, q, tgt)
    cost = 0.5 * np.sum(e * e, axis=-1)
    mu = np.full(B * S, 1e-3)
    pos, rot = _errors(T, tgt)
    conv = (pos <= tol_position) & (rot <= tol_rotation)
    # the best attempt per lane so far (for the error report)
    best_q, best_pos, best_rot = q.copy(), pos.copy(), rot.copy()
    eye = np.eye(n)
    it = 0
    while it < max_iterations:
        solved = np.zeros(B, bool)
        np.logical_or.at(solved, owner, conv)
        active = ~conv & ~solved[owner] & (mu < 1e6)
        # stalled lanes restart from a random configuration while the target's budget lasts
        stalled = np.flatnonzero(~conv & ~solved[owner] & (mu >= 1e6))
        if stalled.size:
            for k in stalled:
                b = owner[k]
                if budget[b] > 0:
                    budget[b] -= 1
                    q[k] = robot.random_configurations(gen, ())
                    mu[k] = 1e-3
                    active[k] = True
            fresh = stalled[mu[stalled] == 1e-3]
            if fresh.size:
                T[fresh], J[fresh], e[fresh] = _residual(robot, q[fresh], tgt[fresh])
                cost[fresh] = 0.5 * np.sum(e[fresh] ** 2, axis=-1)
        if not active.any():
            break
        it += 1
        idx = np.flatnonzero(active)
        qa, Ja, ea, mua = q[idx], J[idx], e[idx], mu[idx]
        dq = _lm_step(Ja, ea, mua, eye, np.ones((idx.size, n)))
        # active set: joints at a bound whose step points outward are held fixed
        blocked = ((qa <= lo) & (dq < 0)) | ((qa >= hi) & (dq > 0))
        if blocked.any():
            dq = _lm_step(Ja, ea, mua, eye, (~blocked).astype(float))
        big = np.max(np.abs(dq), axis=-1)
        dq *= np.minimum(1.0, max_step / np.maximum(big, 1e-300))[:, None]
        q_try = np.clip(qa + dq, lo, hi)
        T_try, J_try, e_try = _residual(robot, q_try, tgt[idx])
        c_try = 0.5 * np.sum(e_try * e_try, axis=-1)
        ok = c_try < cost[idx]
        acc = idx[ok]
        q[acc], T[acc], J[acc], e[acc], cost[acc] = q_try[ok], T_try[ok], J_try[ok], e_try[ok], c_try[ok]
        mu[acc] = np.maximum(mu[acc] / 3.0, 1e-12)
        rej = idx[~ok]
        mu[rej] = mu[rej] * 4.0
        p_acc, r_acc = _errors(T[acc], tgt[acc])
        pos[acc], rot[acc] = p_acc, r_acc
        conv[acc] = (p_acc <= tol_position) & (r_acc <= tol_rotation)
        better = (p_acc + r_acc) < (best_pos[acc] + best_rot[acc])
        up = acc[better]
        best_q[up], best_pos[up], best_rot[up] = q[up], p_acc[better], r_acc[better]

    conv = conv.reshape(B, S)
    qB = q.reshape(B, S, n)
    pos, rot = pos.reshape(B, S), rot.reshape(B, S)
    bq, bp, br = best_q.reshape(B, S, n), best_pos.reshape(B, S), best_rot.reshape(B, S)
    rows = np.arange(B)
    failed = ~conv.any(axis=1)
    if np.any(failed):
        lane = np.argmin(bp + br, axis=1)
        q_b, p_b, r_b = bq[rows, lane], bp[rows, lane], br[rows, lane]
        k = np.flatnonzero(failed)
        worst = k[np.argmax(p_b[k] + r_b[k])]
        where = "" if batch == () else f"{k.size} of {B} targets (e.g. flat index {worst}) "
        tried = 1 + (S - 1) + restarts - budget[worst]
        raise IKError(
            f"solve_ik({robot.name}): {where}not reached: the best of {tried} seeds got to a position "
            f"residual of {p_b[worst]:.4g} m and a rotation residual of {np.degrees(r_b[worst]):.4g}° "
            f"({it} iterations; tolerances {tol_position:g} m, {tol_rotation:g} rad); the target is "
            f"outside the workspace or reachable only outside the joint limits",
            q_b.reshape(batch + (n,)), p_b.reshape(batch), r_b.reshape(batch), failed.reshape(batch),
        )
    # among converged lanes: nearest the guess, else the lowest lane index
    if guess is not None:
        dist = np.sum((qB - guess[:, None, :]) ** 2, axis=-1)
    else:
        dist = np.broadcast_to(np.arange(S, dtype=float), (B, S))
    lane = np.argmin(np.where(conv, dist, np.inf), axis=1)
    return IKResult(q=qB[rows, lane].reshape(batch + (n,)), position_error=pos[rows, lane].reshape(batch),
                    rotation_error=rot[rows, lane].reshape(batch), iterations=it, seed=lane.reshape(batch))


def _lm_step(J, e, mu, eye, free):
    """Solve ``(J_fᵀ J_f + μ I) Δq = J_fᵀ e`` with ``J_f = J · diag(free)`` (batched)."""
    Jf = J * free[:, None, :]
    A = np.swapaxes(Jf, -1, -2) @ Jf + mu[:, None, None] * eye
    g = np.einsum("kij,ki->kj", Jf, e)
    return np.linalg.solve(A, g[..., None])[..., 0]


def _errors(T, T_target):
    """Position (m) and rotation (rad) errors between poses, batched."""
    rot, pos = se3.pose_errors(T, T_target)
    return pos, rot
