"""Start poses of a campaign: rejection sampling around the desired pose, keyed by run.

The start of run ``i`` is the rig displaced from its desired pose (all in the desired rig
frame): rotated by ``R = exp(θ a)`` about the rotation centre ``c`` — the rig orbits ``c`` —
then translated by ``t``::

    T_des_cur = [R | c − R c + t]          (pose of the start rig in the desired rig frame)
    T_rig_obj_initial = T_des_cur⁻¹ · T_rig_obj_desired

so the initial rotation error is ``θ``, and with ``rotation_center = "rig"`` the initial
translation error is ``|t|``. A candidate is accepted when every end point is in front of
both (true) cameras and inside both images (the scenario's stop rule: ``min_depth_m``,
``image_margin_px``) and every line is reconstructable (conditioning > ``min_conditioning``).

Random numbers are a pure function of ``(seed, run, attempt)``: run ``i`` has the key of
``numpy.random.SeedSequence([seed, SAMPLING_TAG], spawn_key=(i,))`` and attempt ``a`` draws
stream ``a`` of the counter-based generator of :mod:`stereovs.sim.noise`. Start poses, and
therefore the results, do not depend on how runs are chunked or distributed; every law of a
campaign starts run ``i`` from the same candidate sequence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.campaign.spec import StartSpec
from stereovs.geometry import se3, so3
from stereovs.sim import noise as rnd
from stereovs.sim.measure import visibility

#: entropy word that separates the start-pose streams from the noise streams of the same seed
SAMPLING_TAG = 0x53544152


@dataclass(frozen=True)
class Starts:
    """Sampled starts of ``B`` runs. ``found (B,)``: a visible start was found within
    ``max_attempts`` (otherwise the pose is the last rejected candidate and the run is not
    simulated); ``attempts (B,)``: candidates drawn; ``rotation_deg``, ``axis (B, 3)``,
    ``translation_m`` (length of ``t``), ``translation (B, 3)`` (``t``, m, desired rig frame)."""

    T_rig_obj_initial: np.ndarray
    rotation_deg: np.ndarray
    axis: np.ndarray
    translation_m: np.ndarray
    translation: np.ndarray
    attempts: np.ndarray
    found: np.ndarray

    @property
    def acceptance_ratio(self) -> float:
        n = int(self.attempts.sum())
        return float(self.found.sum()) / n if n else float("nan")


def start_keys(seed: int, run_ids) -> np.ndarray:
    """64-bit keys ``(B,)`` of the start-pose streams of runs ``run_ids``."""
    ids = np.asarray(run_ids, dtype=np.int64).reshape(-1)
    return rnd.spawned_keys([int(seed), SAMPLING_TAG], ids).reshape(ids.shape)


def _sphere(u1, u2) -> np.ndarray:
    z = 2.0 * u1 - 1.0
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def haar_angle_deg(u, lo_deg: float, hi_deg: float) -> np.ndarray:
    """Inverse CDF of the rotation angle of a uniform (Haar) rotation, density ∝ 1 − cos θ,
    restricted to ``[lo_deg, hi_deg]`` (vectorised bisection on θ − sin θ)."""
    a, b = np.radians(lo_deg), np.radians(hi_deg)
    G = lambda th: th - np.sin(th)
    g = G(a) + np.asarray(u, float) * (G(b) - G(a))
    lo, hi = np.full(np.shape(g), a), np.full(np.shape(g), b)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = G(mid) < g
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return np.degrees(0.5 * (lo + hi))


def draw_offsets(start: StartSpec, keys, attempt: int):
    """Candidate displacements of attempt ``attempt`` for runs with ``keys (B,)``:
    ``(angle_deg (B,), axis (B, 3), distance_m (B,), t (B, 3))``."""
    u = rnd.uniform(keys, attempt, (6,))
    a, b = start.rotation_deg
    if start.angle_distribution == "haar":
        ang = haar_angle_deg(u[:, 0], a, b)
    else:
        ang = a + u[:, 0] * (b - a)
    if isinstance(start.axis, str):
        if start.axis == "sphere":
            axis = _sphere(u[:, 1], u[:, 2])
        elif start.axis == "optical":
            axis = np.zeros((len(keys), 3))
            axis[:, 2] = np.where(u[:, 1] < 0.5, 1.0, -1.0)
        else:  # image_plane
            phi = 2.0 * np.pi * u[:, 1]
            axis = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
    else:
        v = np.asarray(start.axis, float)
        axis = np.broadcast_to(v / np.linalg.norm(v), (len(keys), 3)).copy()
    lo, hi = start.translation_m
    if start.translation_distribution == "volume":
        dist = np.cbrt(lo**3 + u[:, 3] * (hi**3 - lo**3))
    else:
        dist = lo + u[:, 3] * (hi - lo)
    w = np.asarray(start.translation_weights, float)
    d = _sphere(u[:, 4], u[:, 5]) * w
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    fallback = w / np.linalg.norm(w)
    d = np.where(n > 1e-12, d / np.maximum(n, 1e-300), fallback)
    return ang, axis, dist, d * dist[:, None]


def start_poses(T_rig_obj_desired, center_m, angle_deg, axis, t) -> np.ndarray:
    """``T_rig_obj_initial (B, 4, 4)`` of the displacements (see the module docstring)."""
    R = so3.exp(axis * np.radians(angle_deg)[:, None])
    c = np.asarray(center_m, float)
    p = c - R @ c + t
    T_des_cur = se3.make(R, p)
    return se3.inverse(T_des_cur) @ np.asarray(T_rig_obj_desired, float)


def acceptable(sc, T_rig_obj, min_conditioning: float) -> np.ndarray:
    """``(B,)``: every line of ``sc``'s object in front of and inside both true cameras and
    reconstructable at the start poses ``T_rig_obj (B, 4, 4)``."""
    k = sc.object.n_joints
    seg = sc.object.segments_at(sc.joints_initial[None]) if k else sc.object.segments
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        vis = visibility(sc.rig, se3.inverse(T_rig_obj), seg, sc.stop)
    cond = np.where(np.isfinite(vis.conditioning), vis.conditioning, 0.0)
    return vis.in_front & vis.in_image & np.all(cond > min_conditioning, axis=-1)


def sample_starts(sc, start: StartSpec, center_m, seed: int, run_ids) -> Starts:
    """Rejection-sample the starts of runs ``run_ids`` (vectorised over runs; the loop is over
    rounds of rejection, at most ``start.max_attempts``)."""
    ids = np.asarray(run_ids, dtype=np.int64).reshape(-1)
    B = ids.size
    keys = start_keys(seed, ids)
    T = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
    ang, dist = np.zeros(B), np.zeros(B)
    axis, tr = np.zeros((B, 3)), np.zeros((B, 3))
    attempts = np.zeros(B, dtype=np.int64)
    found = np.zeros(B, bool)
    pending = np.arange(B)
    for attempt in range(start.max_attempts):
        if pending.size == 0:
            break
        a, ax, d, t = draw_offsets(start, keys[pending], attempt)
        Tc = start_poses(sc.T_rig_obj_desired, center_m, a, ax, t)
        ok = acceptable(sc, Tc, start.min_conditioning)
        attempts[pending] += 1
        T[pending], ang[pending], axis[pending], dist[pending], tr[pending] = Tc, a, ax, d, t
        found[pending[ok]] = True
        pending = pending[~ok]
    return Starts(T, ang, axis, dist, tr, attempts, found)


def pilot_acceptance(sc, start: StartSpec, center_m, seed: int, n: int = 256) -> float:
    """Fraction of first candidates accepted for ``n`` runs (a quick check that the ranges are
    not hopeless before launching a campaign)."""
    ids = np.arange(n)
    a, ax, _, t = draw_offsets(start, start_keys(seed, ids), 0)
    return float(np.mean(acceptable(sc, start_poses(sc.T_rig_obj_desired, center_m, a, ax, t), start.min_conditioning)))
