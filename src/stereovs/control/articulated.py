"""``articulated``: PBVS of an articulated object and of its joints (thesis §3.6, eq. 3.21–3.24).

The object is a chain of links carrying lines, with motorised revolute joints: link 0 is
fixed in the object frame, joint ``i`` turns link ``i+1`` (and every later link) about an
axis ``Z_i`` perpendicular to the lines it joins and meeting them (§3.6.4, Fig. 3.22). The
law servoes the 6 DOF of the rig pose and the ``k`` joint angles at the same time.

**Joint task** (eq. 3.21–3.24). For joint ``i`` let ``v_a, v_b`` be the directions of the
first line of links ``i`` and ``i+1`` (``Target.link_of_line``) in the current rig frame::

    ψ_i  = atan2(s_i |v_a × v_b|, v_a · v_b),      s_i = Target.joint_axis_sign[i]
    e_ψi = ψ_i − ψ*_i,   ψ*_i = Target.joint_angles[i]                   (eq. 3.21, 3.23)
    Ω_ψi = −λ_ψ e_ψi     (rad per unit time; the joint rate q̇_i)          (eq. 3.22, 3.24)

Why not the printed ``ψ = arccos(v_1ᵀ v_2)``, ``ψ ∈ ]−π/2, π/2[``: ``arccos`` is unsigned (it
returns ``[0, π]``, so the printed interval is never reached; the interval only says that
unoriented lines define their angle up to π). Its derivative with respect to the motor
angle ``q_i`` is ``sign((v_a × v_b)·axis_i) = ±1``: for a motor whose axis points along
``−v_a × v_b`` the printed ``Ω_ψ = −λ e_ψ`` turns the joint the wrong way and the joint loop
diverges. The printed axis ``Z = v_1 × v_2/|v_1 × v_2|`` also flips when ψ changes sign.
With ``s_i`` — the sign of ``(v*_a × v*_b)·axis_i`` at the goal, from the object model —
``ψ_i`` is the angle from ``v_a`` to ``v_b`` measured positively about the motor axis, so
``dψ_i/dq_i = +1`` and ``Z_i = s_i (v_a × v_b)/|v_a × v_b|`` *is* the motor axis, as long as
the lines stay on the goal's side of ψ = 0 (the start and goal angles must have the same
sign: ψ cannot pass 0 or π, where the two lines are parallel and the axis is undefined).
``atan2`` is also accurate near 0 and π, where ``arccos`` has an infinite derivative.
Line signs are aligned with the target (``v·v* > 0``, §3.1.2), so each line must turn by
less than π/2 between the current and the desired views, as for every law on unoriented lines.
The joint law is scalar: it has no velocity-convention issue. ψ is independent of the rig
motion (an angle between two lines is frame-invariant), so the joint loop is decoupled from
the pose loop: ``e_ψ(k+1) = (1 − λ_ψ dt) e_ψ(k)`` exactly.

**Pose task** (§3.6.1). The current lines of link ``j ≥ 1`` are not the images of the
desired ones by the rig displacement until the joints reach their goal. They are corrected
by Rodrigues' formula: the lines of link ``i+1`` are rotated by ``φ_i = ψ*_i − ψ_i`` about the
*measured* joint axis — the line with direction ``Z_i`` through the closest points of the two
lines (eq. 3.9–3.10; the lines of two links meet on the axis) — giving virtual lines of the
rigid object at the desired joint angles, seen from the current rig. Then either

* ``pose_law = "euclidean"`` (default, as in the thesis simulations, §3.6.2): the pose
  ``(R, t) = T_des_cur`` from the corrected lines (§3.1.1, :func:`pose_from_observation`),
  ``V = −λ_V Rᵀ t``, ``Ω = −λ_Ω θu`` (eq. 3.1–3.2, already in our convention); or
* ``pose_law = "plucker"``: the Plücker laws (eq. 3.5–3.8) on the corrected lines,
  ``Ω = −λ_Ω H_Ω⁺ e_Ω`` on the directions and ``V = −λ_V H_V⁺ e_V`` on the distances
  (``translation_form`` "squared", eq. 3.7, or "distance", the note after eq. 3.8), with the
  virtual third line of §3.4 through the closest points of ``L1`` and the corrected ``L2``
  (two lines give only two distances). In our convention (``docs/conventions.md``) the
  printed ``H_Ω = −[v]×`` and ``H_V = [u_i]ᵀ`` are ``H_Ω = [v]×`` and ``H_V = −(v × w)ᵀ``
  (:mod:`stereovs.control.plucker_tasks`).

Option ``rodrigues_center``: ``"joint"`` (default) rotates the moments about the axis line,
``w' = R (w − P × v) + P × R v`` with ``P`` on the axis — the correct correction: the virtual
lines are then exactly the desired-configuration lines and the pose estimate is the true
``T_des_cur`` whatever the joint error. ``"origin"`` is the formula as printed in §3.6.1,
``w' = R w`` (rotation about the axis through the *rig origin*): exact only if the joint
axis passes through the rig origin; otherwise it adds a pose error ``(P − R P) × R v`` that
vanishes with φ, so the loop still converges to the goal but the rig is dragged around by
the joint motion (with the rig at its goal and a joint error alone, "joint" keeps the rig
still and "origin" moves it away and back; ``tests/control/test_articulated.py``).

Option ``pose_lines``: ``"first_two"`` (default, §3.6.4): only ``L1`` (first line of link 0)
and ``L2`` (first line of link 1, corrected by joint 0) give the pose, as in the thesis,
so the errors of joints ≥ 1 do not enter the pose. ``"all"``: every valid line, each line of
link ``j`` corrected through the chain — joints ``j−1, …, 0`` in turn, the distal joint
first, each about its measured current axis (a distal correction does not move a proximal
axis, so the composition is exactly the rigid displacement of the link to the desired
joint angles).

Singular (``LawOutput.singular``): a joint's lines not valid or (nearly) parallel
(``|v_a × v_b| < min_joint_sine``), the pose lines parallel, or a Plücker matrix rank-deficient.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from stereovs.control import plucker_tasks
from stereovs.control.articulated_tasks import MIN_JOINT_SINE, joint_measurement, rotate_lines_about_axis
from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.control.pbvs_euclidean import pose_from_observation
from stereovs.errors import ConfigError
from stereovs.geometry import plucker, so3


class Articulated(ControlLaw):
    name = "articulated"
    summary = "articulated object: joints Ω_ψ = −λ_ψ(ψ − ψ*), pose from Rodrigues-corrected lines (Euclidean or Plücker laws)"
    thesis_ref = "§3.6, eq. 3.21–3.24 (joints), §3.6.1 (Rodrigues correction), §3.6.4 (several joints)"
    min_lines = 2
    articulated = True
    options = {
        "pose_law": OptionSpec(str, "euclidean", "pose task: 'euclidean' (V = −λRᵀt, Ω = −λθu) or 'plucker' (eq. 3.6, 3.8)", ("euclidean", "plucker")),
        "pose_lines": OptionSpec(str, "first_two", "lines of the pose: 'first_two' (L1, L2, §3.6.4) or 'all' (corrected through the chain)", ("first_two", "all")),
        "rodrigues_center": OptionSpec(str, "joint", "rotate w about the measured axis line ('joint') or, as printed in §3.6.1, about the rig origin ('origin')", ("joint", "origin")),
        "translation_form": OptionSpec(str, "squared", "Plücker translation task: 'squared' ½(d² − d*², eq. 3.7) or 'distance' (d − d*)", ("squared", "distance")),
        "min_joint_sine": OptionSpec(float, MIN_JOINT_SINE, "a joint is singular when |v_a × v_b| (sine of ψ) is below this"),
    }

    def setup(self) -> None:
        tg = self.target
        k = tg.n_joints
        if tg.link_of_line is None:
            raise ConfigError(f"law {self.name!r}: the target has no link_of_line")
        links = np.asarray(tg.link_of_line, int)
        first = []
        for j in range(k + 1):
            idx = np.flatnonzero(links == j)
            if idx.size == 0:
                raise ConfigError(f"law {self.name!r}: link {j} has no line (each link needs one for its joint)")
            first.append(int(idx[0]))
        self._first = first
        self._signs = np.asarray(tg.joint_axis_sign, float).reshape(k)
        self._psi_des = np.asarray(tg.joint_angles, float).reshape(k)
        ms = self.opts["min_joint_sine"]
        if not 0.0 < ms < 1.0:
            raise ConfigError(f"law {self.name!r}: option 'min_joint_sine' must be in ]0, 1[, got {ms!r}")
        for i in range(k):
            a, b = first[i], first[i + 1]
            _, _, _, sing = joint_measurement(tg.v[None, a], tg.w[None, a], tg.v[None, b], tg.w[None, b], self._signs[i : i + 1], ms)
            if sing[0]:
                raise ConfigError(
                    f"law {self.name!r}: the lines {a} and {b} of joint {i} are (nearly) parallel at the goal: "
                    "the joint axis and angle are undefined"
                )
        if self.opts["pose_lines"] == "first_two":
            idx = np.array([first[0], first[1]])
        else:
            idx = np.arange(tg.n_lines)
        self._idx = idx
        # the pose lines as a slice when they are consecutive (views instead of copies)
        self._sel = slice(int(idx[0]), int(idx[-1]) + 1) if np.array_equal(idx, np.arange(idx[0], idx[-1] + 1)) else idx
        self._links = links[idx]
        self._p1 = int(np.flatnonzero(idx == first[0])[0])
        self._p2 = int(np.flatnonzero(idx == first[1])[0])
        self._v_des = tg.v[idx]
        self._w_des = tg.w[idx]
        if self.opts["pose_law"] == "plucker":
            v3, w3 = plucker.virtual_third_line(tg.v[first[0]], tg.w[first[0]], tg.v[first[1]], tg.w[first[1]])
            self._v_des_t = np.concatenate([self._v_des, v3[None]])
            self._d_des = np.linalg.norm(np.concatenate([self._w_des, w3[None]]), axis=-1)

    # --- the two tasks ----------------------------------------------------------------------
    def joints(self, obs: Observation):
        """Joint angles ψ (B, k), axes Z (B, k, 3), axis points P (B, k, 3) (m) and singular (B,)."""
        B, k = obs.batch, self.target.n_joints
        psi = np.zeros((B, k))
        Z = np.zeros((B, k, 3))
        P = np.zeros((B, k, 3))
        singular = np.zeros(B, bool)
        for i in range(k):
            a, b = self._first[i], self._first[i + 1]
            p, z, pt, s = joint_measurement(
                obs.v[:, a], obs.w[:, a], obs.v[:, b], obs.w[:, b], self._signs[i], self.opts["min_joint_sine"]
            )
            psi[:, i], Z[:, i], P[:, i] = p, z, pt
            singular |= s | ~obs.valid[:, a] | ~obs.valid[:, b]
        return psi, Z, P, singular

    def corrected_lines(self, obs: Observation, psi, Z, P):
        """The pose lines ``(B, m, 3)`` rotated to the desired joint angles (Rodrigues, §3.6.1):
        for ``i = k−1 … 0`` the lines of links ``> i`` turn by ``φ_i = ψ*_i − ψ_i`` about axis ``i``."""
        valid = obs.valid[:, self._idx]
        v, w = obs.v[:, self._idx], obs.w[:, self._idx]  # copies (fancy indexing)
        if not (valid.all() and np.isfinite(v).all() and np.isfinite(w).all()):  # else nothing to replace
            v = np.nan_to_num(np.where(valid[..., None], v, 0.0))
            w = np.nan_to_num(np.where(valid[..., None], w, 0.0))
        phi = self._psi_des[None] - psi
        center = self.opts["rodrigues_center"]
        for i in reversed(range(self.target.n_joints)):
            m = self._links > i
            if not np.any(m):
                continue
            Pi = P[:, i] if center == "joint" else np.zeros_like(P[:, i])
            v[:, m], w[:, m] = rotate_lines_about_axis(v[:, m], w[:, m], Z[:, i], Pi, phi[:, i])
        return v, w, valid

    def step(self, obs: Observation, state):
        g = self.gains
        psi, Z, P, sing_j = self.joints(obs)
        e_psi = np.where(sing_j[:, None], 0.0, psi - self._psi_des[None])
        v, w, valid = self.corrected_lines(obs, psi, Z, P)
        if self.opts["pose_law"] == "euclidean":
            every = valid.all()  # then v, w need no NaN mask (np.where would give the same numbers)
            sub = Observation(
                v=v if every else np.where(valid[..., None], v, np.nan),
                w=w if every else np.where(valid[..., None], w, np.nan),
                valid=valid,
                conditioning=obs.conditioning[:, self._sel],
                l_left=obs.l_left[:, self._sel],
                l_right=obs.l_right[:, self._sel],
            )
            R, t, ok = pose_from_observation(self, sub, v_ref=self._v_des, w_ref=self._w_des)
            eV = np.einsum("...ji,...j->...i", R, t)  # Rᵀ t (m)
            eW = so3.log(R)  # θu (rad)
            V = -g.translation * eV
            W = -g.rotation * eW
            e_pose = np.concatenate([eV, eW], axis=-1)
            sing_p = ~ok
        else:
            W, eW, sing_r = plucker_tasks.rotation_from_directions(v, self._v_des, valid, g.rotation)
            v1, w1, v2, w2 = v[:, self._p1], w[:, self._p1], v[:, self._p2], w[:, self._p2]
            ok3 = valid[:, self._p1] & valid[:, self._p2]
            _, _, _, par = plucker.closest_points(v1, w1, v2, w2)
            ok3 &= ~par
            safe = ~ok3[:, None]
            v1 = np.where(safe, self.target.v[self._first[0]], v1)
            w1 = np.where(safe, self.target.w[self._first[0]], w1)
            v2 = np.where(safe, self.target.v[self._first[1]], v2)
            w2 = np.where(safe, self.target.w[self._first[1]], w2)
            v3, w3 = plucker.virtual_third_line(v1, w1, v2, w2)
            vt = np.concatenate([v, v3[:, None]], axis=1)
            wt = np.concatenate([w, w3[:, None]], axis=1)
            vt_ok = np.concatenate([valid, ok3[:, None]], axis=1)
            V, eV, sing_t = plucker_tasks.translation_from_distances(
                vt, wt, self._d_des, vt_ok, g.translation, self.opts["translation_form"]
            )
            e_pose = np.concatenate([eV, eW], axis=-1)
            sing_p = sing_r | sing_t | ~ok3
        task = np.concatenate([e_pose, e_psi], axis=-1)
        out = self.rigid_output(
            V, W, task, np.linalg.norm(eW, axis=-1), np.linalg.norm(eV, axis=-1), sing_j | sing_p, self.target.n_joints
        )
        rates = np.where(out.singular[:, None], 0.0, -g.joint * e_psi)
        return replace(out, joint_rates=rates), state


LAW = Articulated
