"""The controller's target: the features at the desired pose (``desired_features`` key).

``"model"`` (default, as in the thesis simulations): the exact object lines at the desired
pose, and their images through the controller's rig model. With calibration errors the loop
then converges to a pose off the goal (the static errors of Fig. 3.6 and 3.13).
``"taught"``: teach by showing — the features measured at the desired pose through the true
cameras (a measurer that declares itself ``ideal``, :class:`~stereovs.sim.ports.Measurer`: its
exact lines without the noise; any other: the scenario's measurer averaged over
``TEACH_FRAMES`` frames) and reconstructed with the controller's model; calibration errors
then cancel at the goal.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import Target
from stereovs.geometry import plucker, se3
from stereovs.sim.measure import measure
from stereovs.sim.measurement import measurer_class

#: frames averaged when the target is taught through rendered images
TEACH_FRAMES = 10


def build_target(sc, mode: str = "model") -> Target:
    q = sc.joints_desired[None] if sc.object.n_joints else None
    seg = sc.object.segments_at(q)  # (1, n, 2, 3)
    v_obj, w_obj = plucker.from_points(seg[..., 0, :], seg[..., 1, :])
    R, t = se3.split(sc.T_rig_obj_desired)
    model = sc.model_rig
    if mode == "model":
        v, w = plucker.transform(R, t, v_obj[0], w_obj[0])
        ll, lr = model.project_lines(v, w)
    elif measurer_class(sc.measurement.get("mode", "lines"), sc.source).ideal:  # exact lines but for [noise]: none here
        obs, _ = measure(
            se3.inverse(sc.T_rig_obj_desired)[None], seg, sc.rig, model, None,
            type(sc.noise)(0.0, sc.noise.points_per_line), np.zeros(1, np.uint64), 0, True, sc.stop,
        )
        v, w, ll, lr = obs.v[0], obs.w[0], obs.l_left[0], obs.l_right[0]
    else:  # taught through the scenario's own measurer (rendered images + tracking)
        from stereovs.sim.measurement import make_measurer
        from stereovs.sim.noise import run_keys

        # average TEACH_FRAMES frames at the goal, as an operator teaching the pose would
        meas = make_measurer(sc, model, None, run_keys(sc.seed, [2**31 - 1]))
        T_goal = se3.inverse(sc.T_rig_obj_desired)[None]
        frames = [meas.measure(T_goal, seg, i)[0] for i in range(TEACH_FRAMES)]
        v = np.mean([f.v[0] for f in frames], axis=0)
        w = np.mean([f.w[0] for f in frames], axis=0)
        v, w = plucker.normalize(v, w)
        w = w - np.sum(v * w, axis=-1, keepdims=True) * v  # back onto the Plücker quadric
        ll = np.mean([f.l_left[0] for f in frames], axis=0)
        lr = np.mean([f.l_right[0] for f in frames], axis=0)
        ll = ll / np.hypot(ll[:, 0], ll[:, 1])[:, None]
        lr = lr / np.hypot(lr[:, 0], lr[:, 1])[:, None]
    k = sc.object.n_joints
    if k:
        axes = sc.object.joint_axes_at(sc.joints_desired[None])[0] @ R.T  # rig frame
        links = sc.object.link_of_line
        first = [int(np.flatnonzero(links == i)[0]) for i in range(k + 1)]
        signs, angles = [], []
        for i in range(k):
            a, b = v[first[i]], v[first[i + 1]]
            c = np.cross(a, b)
            s = 1.0 if c @ axes[i] >= 0 else -1.0
            signs.append(s)
            angles.append(np.arctan2(s * np.linalg.norm(c), a @ b))
        return Target(v, w, ll, lr, np.array(angles), np.array(signs), links.copy())
    return Target(v, w, ll, lr, link_of_line=sc.object.link_of_line.copy())
