"""The batched closed loop: all runs advance in lockstep; a finished run is masked, not popped
(or, with ``simulate(..., batch=B)`` and fewer slots than runs, hands its slot to the next run:
continuous batching, the same results bit for bit).

Perfect-integrator robot (thesis §3.1.4): the rig pose integrates the commanded body-frame
screw, ``T_obj_rig ← T_obj_rig · exp(τ dt)`` (the object frame is the world frame), and the
object joints integrate the law's joint rates. Each iteration: measure (true rig, optional
noise) → reconstruct (controller's rig model) → law → stop rule → saturation → integrate.

Outcomes (``docs/simulator.md``), checked after every measurement, first match wins:
``feature_lost`` (an end point leaves an image or comes too close to a camera), ``singular``
(a line not reconstructable, or the law's matrix singular), ``diverged`` (task grew by
``divergence_factor`` or became non-finite), ``converged`` (task below tolerance, or settled
at a mean ≤ ``settled_ratio`` of its initial norm with noisy measurements — the noise floor —
or ≤ 1e-6 of it with ideal ones — the numerical floor), ``local_minimum`` (settled above),
``max_iterations``. Independently, ``reached_goal`` compares the *ground-truth* rig pose with
the desired one — a task that converges at the wrong pose says so. For laws whose ``goal``
is ``"lines"`` (one-line objects: 4 DOF), it compares the true final object lines with the
desired ones instead (direction within ``2 sin(goal_rotation/2)``, moment within
``goal_translation_m``); the line errors are reported for every law.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stereovs.control import registry
from stereovs.control.base import Target
from stereovs.control.visibility import make_layer
from stereovs.geometry import plucker, se3, so3
from stereovs.geometry.vec import norm as _norm
from stereovs.sim import noise as rnd
from stereovs.sim import ports
from stereovs.sim.measurement import make_measurer, scenario_measurer_class
from stereovs.sim.plant import make_plant, scenario_plant_class
from stereovs.sim.scenario import Scenario
from stereovs.sim.target import build_target

#: outcomes of the stop rule; a robot plant may add its own safety outcomes (e.g. joint_limit)
OUTCOMES = ("converged", "local_minimum", "diverged", "feature_lost", "singular", "max_iterations")


@dataclass
class BatchResult:
    """Per-run results (arrays of length B) and, if recorded, the per-iteration history."""

    law: str
    status: np.ndarray
    reached_goal: np.ndarray
    iterations: np.ndarray
    final_rotation_error_deg: np.ndarray
    final_translation_error_m: np.ndarray
    final_task_norm: np.ndarray
    final_joint_errors_deg: np.ndarray
    initial_rotation_error_deg: np.ndarray
    initial_translation_error_m: np.ndarray
    path_length_m: np.ndarray
    final_line_direction_error: np.ndarray | None = None
    final_line_moment_error_m: np.ndarray | None = None
    goal: str = "pose"
    history: dict = field(default_factory=dict)

    def run_summary(self, i: int = 0) -> dict:
        """The summary of run ``i`` as plain Python values (for ``summary.json``)."""
        return {
            "law": self.law,
            "status": str(self.status[i]),
            "reached_goal": bool(self.reached_goal[i]),
            "iterations": int(self.iterations[i]),
            "final_rotation_error_deg": float(self.final_rotation_error_deg[i]),
            "final_translation_error_m": float(self.final_translation_error_m[i]),
            "final_task_norm": float(self.final_task_norm[i]),
            "final_joint_errors_deg": [float(x) for x in self.final_joint_errors_deg[i]],
            "initial_rotation_error_deg": float(self.initial_rotation_error_deg[i]),
            "initial_translation_error_m": float(self.initial_translation_error_m[i]),
            "path_length_m": float(self.path_length_m[i]),
            "goal": self.goal,
            "final_line_direction_error": float(self.final_line_direction_error[i]),
            "final_line_moment_error_m": float(self.final_line_moment_error_m[i]),
        }


def _gt_errors(T_des, T_obj_rig):
    """Ground-truth rotation (deg) and translation (m) errors of rig poses against the goal."""
    # elementwise products (no BLAS): the same bits for a run whatever the batch around it
    R_des, t_des = T_des[:3, :3], T_des[:3, 3]
    R = np.sum(R_des[None, :, :, None] * T_obj_rig[:, None, :3, :3], axis=2)
    t = np.sum(R_des[None] * T_obj_rig[:, None, :3, 3], axis=2) + t_des
    return np.degrees(so3.angle(R)), _norm(t)


def saturate(twist, sat) -> np.ndarray:
    """Scale each screw as a whole so that ``|V| ≤ max_linear`` and ``|Ω| ≤ max_angular``."""
    scale = np.ones(twist.shape[0])
    if sat.max_linear_m is not None:
        nv = _norm(twist[:, :3])
        scale = np.minimum(scale, np.where(nv > sat.max_linear_m, sat.max_linear_m / np.maximum(nv, 1e-300), 1.0))
    if sat.max_angular_deg is not None:
        lim = np.deg2rad(sat.max_angular_deg)
        nw = _norm(twist[:, 3:])
        scale = np.minimum(scale, np.where(nw > lim, lim / np.maximum(nw, 1e-300), 1.0))
    return twist * scale[:, None]


def streams(plant_cls, measurer_cls, record: bool = False) -> bool:
    """Whether a batch of these plant and measurer classes can stream runs through its slots
    (``simulate(..., batch=…)``): no history recorded, and both work on subsets of the batch
    and can restart a slot (the ports' ``refills``)."""
    return (not record and plant_cls.moves_subsets and measurer_cls.measures_subsets
            and ports.ability(plant_cls, "refills") and ports.ability(measurer_cls, "refills"))


def _settle_windows(ring, a, it: int, li, W: int):
    """The last ``W`` task norms and the ``W`` before them, ``(W, B')`` each, of the runs ``a``,
    and ``full``: the runs whose two windows hold only their own values (None: all of them).
    None while no run's windows are full. ``ring (2W, B)`` holds the task norm of iteration
    ``it`` in row ``it mod 2W`` for every slot, so the rows of the windows are the same for all
    slots; ``li``: the runs' own iteration numbers (``it`` itself in lockstep), a run started
    in a slot less than ``2W`` iterations ago still sees the previous run's values there, and
    is masked."""
    if np.isscalar(li):
        if li < 2 * W:
            return None
        full = None
    else:
        full = li >= 2 * W
        if not full.any():
            return None
    r = ring[:, a]
    new_w = r[[(it - j) % (2 * W) for j in range(W)]]
    old_w = r[[(it - W - j) % (2 * W) for j in range(W)]]
    return full, new_w, old_w


def _store(out: dict, runs, status, iters, path, last_task, rot0, tr0, T, q) -> None:
    """Write the per-run results of the slots that computed ``runs``."""
    out["status"][runs], out["iters"][runs], out["path"][runs] = status, iters, path
    out["last_task"][runs], out["rot0"][runs], out["tr0"][runs] = last_task, rot0, tr0
    out["T"][runs], out["q"][runs] = T, q


def simulate(
    sc: Scenario,
    T_rig_obj_initial=None,
    joints_initial=None,
    run_ids=None,
    record: bool = True,
    target: Target | None = None,
    batch: int | None = None,
) -> BatchResult:
    """Run the scenario's closed loop for a batch of initial poses (default: the scenario's one).

    ``T_rig_obj_initial (N, 4, 4)`` and ``joints_initial (N, k)`` override the start;
    ``run_ids (N,)`` select the random streams (run ``i`` of seed ``s`` always sees the same
    noise, whatever the batching). ``record`` keeps the per-iteration history.

    ``batch``: at most this many runs computed at once (*slots*). With fewer slots than runs,
    the runs stream through the slots (continuous batching): a run that finishes hands its slot
    to the next run waiting, which starts at its own iteration 0, so the batch stays full while
    runs remain instead of shrinking to the slowest runs. Only without history and when the
    measurer, the plant and the law can restart a slot (:func:`streams`); otherwise all ``N``
    runs are computed at once in lockstep. The results are the same either way, bit for bit:
    every run sees its own iteration numbers, noise and state.
    """
    T0 = np.asarray(sc.T_rig_obj_initial if T_rig_obj_initial is None else T_rig_obj_initial, float)
    if T0.ndim == 2:
        T0 = T0[None]
    N = T0.shape[0]
    k = sc.object.n_joints
    q0 = np.broadcast_to(sc.joints_initial if joints_initial is None else joints_initial, (N, k)).astype(float)
    ids = np.arange(N) if run_ids is None else np.asarray(run_ids)
    keys_all = rnd.run_keys(sc.seed, ids)
    model_rig = sc.model_rig
    target = build_target(sc, sc.desired_features) if target is None else target
    law = registry.get(sc.law)(target, model_rig, sc.gains, sc.law_options)
    layer = make_layer(sc.visibility, model_rig, sc.dt)  # [visibility]: None unless enabled
    if N == 0:  # no run at all: empty per-run arrays (and no history)
        z = np.zeros(0)
        return BatchResult(law=sc.law, status=np.array([], dtype=object), reached_goal=np.zeros(0, bool),
                           iterations=np.zeros(0, int), final_rotation_error_deg=z, final_translation_error_m=z,
                           final_task_norm=z, final_joint_errors_deg=np.zeros((0, k)), initial_rotation_error_deg=z,
                           initial_translation_error_m=z, path_length_m=z, final_line_direction_error=z,
                           final_line_moment_error_m=z, goal=law.goal)
    T_all = se3.inverse(T0)  # T_obj_rig of every run's start
    T_finite = bool(np.all(np.isfinite(T_all)))
    stream = (batch is not None and 0 < batch < N
              and streams(scenario_plant_class(sc), scenario_measurer_class(sc), record))
    B = batch if stream else N  # slots
    T = T_all[:B].copy()
    q = q0[:B].copy()
    state = law.initial_state(B)
    state_keys = set(state)
    stop = sc.stop
    plant = make_plant(sc, T)
    measurer = make_measurer(sc, model_rig, target, keys_all[:B].copy())
    # With noisy measurements the task settles at the noise floor (≤ settled_ratio × initial).
    # With ideal lines an exact law decays to the numerical floor: settling anywhere above
    # 1e-6 × the initial task is a stall (a local minimum), not convergence.
    noisy = sc.noise.pixel > 0 or not measurer.ideal  # a measurer with noise of its own (images) is noisy
    settle_ratio = stop.settled_ratio if noisy else min(stop.settled_ratio, 1e-6)
    # Finished runs are masked; when the measurer and the plant declare that they work on a
    # subset of the batch (stereovs.sim.ports) and no history is recorded, only the active
    # runs are computed.
    subset = not record and plant.moves_subsets and measurer.measures_subsets
    fits = law.needs_fits  # a law that does not read the line fits lets the measurer skip them
    # nor the Plücker lines, when neither the law nor the [visibility] layer reads them
    opts = {"lines": False} if measurer.omits_lines and not law.needs_lines and layer is None else {}
    T_des = sc.T_rig_obj_desired
    # outcomes as small integers while looping (index into `names`; 0 = still running)
    names = ["", "feature_lost", "singular", "diverged", "converged", "local_minimum", "max_iterations", "visibility_infeasible"]
    LOST, SING, DIV, CONV, LOCAL, MAXIT, BLOCKED = range(1, 8)
    # per slot
    slots = np.arange(B)
    slot_run = np.arange(B)  # the run each slot computes (−1: its run is stored, none waits)
    first_it = np.zeros(B, np.int64)  # the loop iteration at which the slot's run started
    blocked = np.zeros(B, int)  # consecutive iterations the visibility layer found no feasible screw
    status = np.full(B, MAXIT, dtype=np.int8)
    done = np.zeros(B, bool)
    iters = np.zeros(B, int)
    path = np.zeros(B)
    e0 = np.full(B, np.nan)
    W = stop.settle_window
    ring = np.full((2 * W, B), np.nan)
    rot0, tr0 = np.zeros(B), np.zeros(B)
    plant_code = np.zeros(B, dtype=np.int8)
    last_task = np.full(B, np.nan)
    # per run (written when a streamed run hands its slot on, or at the end)
    out = {"status": np.full(N, MAXIT, np.int8), "iters": np.zeros(N, int), "path": np.zeros(N),
           "last_task": np.full(N, np.nan), "rot0": np.zeros(N), "tr0": np.zeros(N),
           "T": np.empty((N, 4, 4)), "q": np.empty((N, k))}
    next_run = B  # the next run waiting for a slot
    hist: dict[str, list] = {key: [] for key in ("T_obj_rig", "twist", "task_norm", "rotation_task_norm", "translation_task_norm", "rotation_error_deg", "translation_error_m", "joints", "joint_rates")}
    plant_hist: dict[str, list] = {key: [np.asarray(val).copy()] for key, val in plant.initial_record().items()}
    it = 0
    while True:
        # the runs computed this iteration (a slice, i.e. views, while none has finished)
        a = np.flatnonzero(~done) if subset and done.any() else slice(None)
        Ta, qa = T[a], q[a]
        li = it - first_it[a] if stream else it  # each run's own iteration number
        seg = sc.object.segments_at(qa) if k else sc.object.segments  # (B, n, 2, 3) per run, or (n, 2, 3) shared
        obs, vis = measurer.measure(Ta, seg, li, runs=a, fits=fits, **opts)
        plant.observe(obs, vis, li * sc.dt)  # e.g. a robot plant's safety layer watches the measurements
        out_law, new_state = law.step(obs, {key: val[a] for key, val in state.items()})
        active = ~done[a]
        cmd, stuck = out_law.twist, np.zeros(active.shape, bool)
        if layer is not None:  # the law's screw made to keep the end points in view (control.visibility)
            # an arm's joints, their range and q̇ = G τ (ports.Plant.joint_rate_model; None: no arm)
            cmd, infeasible = layer.apply(out_law.twist, obs, vis, joints=plant.joint_rate_model(a))
            blocked[a] = np.where(infeasible, blocked[a] + 1, 0)
            stuck = blocked[a] >= layer.spec.patience
        all_active = bool(active.all())  # always, when only the active runs are computed
        for key, val in new_state.items():
            val = np.asarray(val)
            if key not in state:
                if stream:
                    raise RuntimeError(f"control law {sc.law!r}: step() returned the state key {key!r} that "
                                       "initial_state() does not give: a streamed batch cannot restart it")
                state[key] = np.zeros((B,) + val.shape[1:], val.dtype)
            state[key][a] = val if all_active else np.where(active.reshape((-1,) + (1,) * (val.ndim - 1)), val, state[key][a])
        tn = out_law.task_norm
        starting = li == 0  # runs at their first measurement
        if stream:
            ai = slots[a]  # the slot numbers of the runs computed
            new = np.flatnonzero(starting)
            if new.size:  # the start's ground truth and initial task of the runs just started
                rot0[ai[new]], tr0[ai[new]] = _gt_errors(T_des, Ta[new])
                e0[ai[new]] = np.where(np.isfinite(tn[new]), tn[new], np.nan)
        else:
            if record or it == 0:  # ground truth; without a history only the start and the end are needed
                rot_err, tr_err = _gt_errors(T_des, Ta)
            if it == 0:
                e0 = np.where(np.isfinite(tn), tn, np.nan)
                rot0, tr0 = rot_err.copy(), tr_err.copy()
        ring[it % (2 * W), a] = tn
        # --- stop rule (only runs still active) ---
        lost = ~vis.in_image if vis.tracking_lost is None else (~vis.in_image | vis.tracking_lost)
        sing = (~obs.valid.all(axis=1) | out_law.singular) & ~lost
        far = _norm(Ta[:, :3, 3]) > 1e3
        # a non-finite new pose is never kept (below), so finite starts stay finite
        pose_bad = far if T_finite else ~np.all(np.isfinite(Ta), axis=(1, 2)) | far
        e0a = e0[a]
        div = (~np.isfinite(tn) & ~sing & ~lost) | (tn > stop.divergence_factor * np.maximum(e0a, 1e-12)) | pose_bad
        conv = tn < stop.task_tolerance
        windows = _settle_windows(ring, a, it, li, W)  # None until a run's window is full
        if windows is not None:
            full, new_w, old_w = windows
            m_new = np.mean(new_w, axis=0)
            settled = m_new > (1.0 - stop.settle_improvement) * np.mean(old_w, axis=0)
            at_floor = m_new <= settle_ratio * e0a
            if noisy:  # noise-dominated task: its mean within noise_floor_ratio × its spread
                at_floor |= m_new <= stop.noise_floor_ratio * np.std(new_w, axis=0)
            if full is not None:
                settled &= full
        # first match wins: the plant's own outcome, then the rules in this order; applied from the
        # last rule to the first (each overwrites the later ones), the rules that cannot hold
        # this iteration left out (no visibility layer, a settle window not yet full)
        rules = [(lost, LOST), (sing, SING), (div, DIV), (conv, CONV)]
        if layer is not None:
            rules.insert(3, (stuck, BLOCKED))
        if windows is not None:
            rules += [(settled & at_floor, CONV), (settled, LOCAL)]
        rule_code = np.zeros(tn.shape, np.int8)
        for mask, c in reversed(rules):
            rule_code = np.where(mask, np.int8(c), rule_code)
        pc = plant_code[a]
        code = np.where(pc != 0, pc, rule_code)
        newly = active & (code != 0)
        if newly.any():
            status[a] = np.where(newly, code, status[a])
        last_task[a] = tn if active.all() else np.where(active, tn, last_task[a])
        if record:
            hist["T_obj_rig"].append(T.copy())
            hist["task_norm"].append(tn.copy())
            hist["rotation_task_norm"].append(out_law.rotation_task_norm.copy())
            hist["translation_task_norm"].append(out_law.translation_task_norm.copy())
            hist["rotation_error_deg"].append(rot_err)
            hist["translation_error_m"].append(tr_err)
            hist["joints"].append(q.copy())
        done[a] |= newly
        if stream:  # a run at its last iteration stops here (`max_iterations` unless a rule said otherwise)
            done[a] |= li == sc.iterations
            if done.all() and next_run >= N:
                break
        elif it == sc.iterations or done.all():
            if record:
                hist["twist"].append(np.zeros((B, 6)))
                hist["joint_rates"].append(np.zeros((B, k)))
            break
        # --- command and integration (finished runs stand still) ---
        run = ~done[a]
        twist = saturate(cmd, sc.saturation)
        if not run.all():
            twist = np.where(run[:, None], twist, 0.0)
        with np.errstate(over="ignore", invalid="ignore"):  # a step τ·dt beyond floats: `diverged` below
            step_bad = ~np.all(np.isfinite(twist * sc.dt), axis=1)
        step_bad &= not plant.screens_commands  # else the plant's safety layer stops it with its own outcome
        if step_bad.any():
            twist = np.where(step_bad[:, None], 0.0, twist)
        jr = out_law.joint_rates if (out_law.joint_rates is not None and k) else np.zeros((run.size, k))
        if k and not run.all():
            jr = np.where(run[:, None], jr, 0.0)
        if record:
            hist["twist"].append(twist.copy())
            hist["joint_rates"].append(jr.copy())
        ps = plant.step(twist, sc.dt, run, runs=a)
        T_new = ps.T_obj_rig
        if ps.outcome is None:
            plant_code[a] = 0
        else:  # a safety stop of the plant, named by the plant
            po = np.where(run, np.asarray(ps.outcome, dtype=object), "").astype(str)
            uniq, inv = np.unique(po, return_inverse=True)
            for name in uniq:
                if name not in names:
                    names.append(str(name))
            plant_code[a] = np.array([names.index(str(x)) for x in uniq], dtype=np.int8)[inv.reshape(-1)]
        pose_nan = ~np.all(np.isfinite(T_new), axis=(1, 2)) | step_bad
        if pose_nan.any():  # a non-finite new pose (a step far too large) is `diverged`, never measured
            T_new = np.where(pose_nan[:, None, None], Ta, T_new)
            plant_code[a] = np.where(pose_nan & (plant_code[a] == 0), DIV, plant_code[a])
        if record:
            for key, val in ps.record.items():
                plant_hist.setdefault(key, []).append(np.asarray(val).copy())
        path[a] += _norm(T_new[:, :3, 3] - Ta[:, :3, 3])
        T[a] = T_new
        # the object's joint motors (a robot plant may model their speed limit)
        q[a] = plant.step_object_joints(qa, jr, sc.dt)
        iters[a] += run
        if stream:
            fin = np.flatnonzero(done & (slot_run >= 0))
            if fin.size:  # finished runs hand their slots to the runs waiting
                _store(out, slot_run[fin], status[fin], iters[fin], path[fin], last_task[fin], rot0[fin], tr0[fin], T[fin], q[fin])
                slot_run[fin] = -1
                take = fin[: max(0, min(fin.size, N - next_run))]
                if take.size:
                    runs_in = np.arange(next_run, next_run + take.size)
                    next_run += take.size
                    slot_run[take] = runs_in
                    first_it[take] = it + 1
                    T[take], q[take] = T_all[runs_in], q0[runs_in]
                    plant.restart(take, T[take])
                    measurer.restart(take, keys_all[runs_in])
                    init = law.initial_state(take.size)
                    for key in state_keys:
                        state[key][take] = init[key]
                    status[take], done[take], iters[take], path[take] = MAXIT, False, 0, 0.0
                    e0[take], ring[:, take], blocked[take], plant_code[take], last_task[take] = np.nan, np.nan, 0, 0, np.nan
        it += 1
    if stream:
        fin = np.flatnonzero(slot_run >= 0)
        _store(out, slot_run[fin], status[fin], iters[fin], path[fin], last_task[fin], rot0[fin], tr0[fin], T[fin], q[fin])
    else:
        _store(out, slot_run, status, iters, path, last_task, rot0, tr0, T, q)
    T, q = out["T"], out["q"]
    # a finished run stands still: its final errors are those of its last measurement
    final_rot, final_tr = _gt_errors(T_des, T)
    joint_err = np.degrees(np.abs(q - sc.joints_desired[None])) if k else np.zeros((N, 0))
    # ground truth of the lines: the true final object lines against the desired ones
    v_o, w_o = sc.object.lines_at(q if k else None)
    T_cur_obj = se3.inverse(T)
    v_c, w_c = plucker.transform(T_cur_obj[:, None, :3, :3], T_cur_obj[:, None, :3, 3], v_o, w_o)
    q_des = sc.joints_desired[None] if k else None
    v_do, w_do = sc.object.lines_at(q_des)
    v_d, w_d = plucker.transform(T_des[:3, :3], T_des[:3, 3], v_do[0], w_do[0])
    dir_err = np.max(np.linalg.norm(v_c - v_d, axis=-1), axis=-1)
    mom_err = np.max(np.linalg.norm(w_c - w_d, axis=-1), axis=-1)
    if law.goal == "lines":
        reached = (dir_err <= 2 * np.sin(np.deg2rad(stop.goal_rotation_deg) / 2)) & (mom_err <= stop.goal_translation_m)
    else:
        reached = (final_rot <= stop.goal_rotation_deg) & (final_tr <= stop.goal_translation_m)
    if k:
        reached &= np.all(joint_err <= stop.goal_rotation_deg, axis=1)
    history = {key: np.stack(val) for key, val in hist.items()} if record else {}
    if record:
        for key, val in plant_hist.items():  # plant values at each measurement (initial, then after each command)
            history[f"robot_{key}"] = np.stack(val)
    return BatchResult(
        law=sc.law,
        status=np.array(names, dtype=object)[out["status"]],
        reached_goal=reached,
        iterations=out["iters"],
        final_rotation_error_deg=final_rot,
        final_translation_error_m=final_tr,
        final_task_norm=out["last_task"],
        final_joint_errors_deg=joint_err,
        initial_rotation_error_deg=out["rot0"],
        initial_translation_error_m=out["tr0"],
        path_length_m=out["path"],
        final_line_direction_error=dir_err,
        final_line_moment_error_m=mom_err,
        goal=law.goal,
        history=history,
    )
