"""``pbvs-plucker-global``: a decoupled law on the reconstructed Plücker lines whose only
equilibrium is the goal (beyond the thesis; derivation and proof in
``docs/laws/pbvs-plucker-global.md``).

The lines ``(v_i, w_i)`` (current rig frame) and ``(v*_i, w*_i)`` (desired rig frame, the
target) are related by the unknown displacement ``(R, t) = T_des_cur`` as in eq. 3.3–3.4:
``v*_i = R v_i``, ``w*_i = R w_i + t × R v_i``. The law has two task functions, each computed
from the lines only::

    rotation     R̂ = argmin_{R ∈ SO(3)} Σ c_i ‖v*_i − R v_i‖²    (Procrustes on the directions)
                 e_Ω = θu(R̂)                                       (rad)
    translation  e_w,i = w_i − R̂ᵀ w*_i                             (3n, m: the moment residuals)
                 ė_w,i = [v_i]× V − Ω × e_w,i                       (our convention)
                 V = −λ_V H⁺ e_w,   H = [[v_1]×; …; [v_n]×] (c-weighted)
                   = λ_V (Σ c_i (I − v_i v_iᵀ))⁻¹ Σ c_i v_i × e_w,i
    Ω = −λ_Ω e_Ω

``c_i`` are the line weights (option ``weights``: 1 for every valid line, or the squared
reconstruction conditioning of §2.3.6, an inverse-variance weight since the 3D error grows
like 1/conditioning). Invalid lines have ``c_i = 0``.

Equilibrium (proof in the doc): with consistent lines, two non-parallel directions make
``R̂ = R`` (unique Procrustes solution) and ``H`` of full column rank; ``e_w,i = v_i × (Rᵀ t)``,
so ``H⁺ e_w = Rᵀ t``. ``Ω = 0, V = 0`` therefore means ``R = I`` and ``t = 0``: the goal, and only
the goal. The closed loop is ``θ̇u = −λ_Ω θu`` and ``ṫ = −λ_V t`` (straight path of the rig
origin): the same trajectory as ``pbvs-euclidean``, of which this is the task-function form —
the displacement is obtained in closed form from the line pairs, no object model is used.

Conditioning: ``HᵀH = Σ c_i (I − v_i v_iᵀ)`` depends on the directions only, not on the
distances of the lines or the size of the object (the thesis's ``H_V`` has rows
``v_i × w_i``, the feet of the perpendiculars, nearly coplanar for a small distant object).

Decoupling as in §3.2: ``e_Ω`` depends on the directions only (no translation); a pure
rotation about the rig origin has ``t = 0``, so ``e_w = 0`` and ``V = 0``.

``task = (H⁺e_w, θu)`` (m, rad); ``translation_task_norm = ‖H⁺ e_w‖`` (m),
``rotation_task_norm = θ`` (rad). Singular when fewer than two valid lines or their
directions (nearly) parallel.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.base import ControlLaw, Observation, OptionSpec
from stereovs.control.plucker_tasks import line_sum
from stereovs.geometry import so3
from stereovs.geometry.pose import MIN_DIRECTION_SPREAD, umeyama_rotation
from stereovs.geometry.vec import cross, finite_values, norm, solve_sym3


def line_weights(obs: Observation, mode: str) -> np.ndarray:
    """``c (B, n)``: 0 for invalid lines; 1 (``"uniform"``) or ``conditioning²`` (``"conditioning"``)."""
    valid = obs.valid
    if mode == "conditioning":
        c = np.nan_to_num(np.asarray(obs.conditioning, float)) ** 2
    else:
        c = np.ones(valid.shape)
    return np.where(valid, c, 0.0)


def rotated_back(R, w_des) -> np.ndarray:
    """``R̂ᵀ w*_i (B, n, 3)`` for ``R (B, 3, 3)`` and ``w_des (n, 3)`` (written out: row-wise products)."""
    w_des = np.asarray(w_des, float)
    return (w_des[None, :, 0, None] * R[:, None, 0, :] + w_des[None, :, 1, None] * R[:, None, 1, :]
            + w_des[None, :, 2, None] * R[:, None, 2, :])


#: batch size from which :func:`outer_sum` takes each line's outer products with einsum
OUTER_EINSUM_FROM = 100


def outer_sum(a, b) -> np.ndarray:
    """``Σ_n a_n b_nᵀ (B, 3, 3)`` for ``a (B or 1, n, 3)`` and ``b (B, n, 3)``: the products summed over
    the lines in order (the value and the bits of ``einsum("bni,bnj->bij", a, b)``, one outer product
    per line instead of einsum's generic loop: broadcast on small batches, einsum's own on large ones,
    whose inner loops are longer; a product −0.0 counts as +0.0 in both, as in the sum from +0.0)."""
    B, n = b.shape[:2]
    if n == 0:
        return np.zeros((B, 3, 3))
    if B >= OUTER_EINSUM_FROM:
        if a.shape[0] == 1 and B != 1:
            def prod(k):
                return np.einsum("i,bj->bij", a[0, k], b[:, k])
        else:
            def prod(k):
                return np.einsum("bi,bj->bij", a[:, k], b[:, k])
    else:
        def prod(k):
            return a[:, k, :, None] * b[:, k, None, :]
    out = prod(0)
    out += 0.0  # einsum adds the products to +0.0: +0.0 for a product −0.0
    for k in range(1, n):
        out += prod(k)
    return out


#: weight of the virtual direction of :func:`global_tasks` relative to a line's
PAIR_WEIGHT = 1e-3


def widest_pair(v_des) -> tuple[int, int]:
    """The two desired directions ``(i, j)`` with the largest ``|v*_i × v*_j|`` (for :func:`global_tasks`)."""
    v_des = np.asarray(v_des, float)
    n = v_des.shape[0]
    best, pair = -1.0, (0, min(1, n - 1))
    for i in range(n):
        for j in range(i + 1, n):
            s = float(np.linalg.norm(np.cross(v_des[i], v_des[j])))
            if s > best:
                best, pair = s, (i, j)
    return pair


def pair_direction(v_des, pair: tuple[int, int]) -> np.ndarray:
    """``(v*_i × v*_j) / |v*_i × v*_j|`` (3,) of the pair of :func:`global_tasks` (a per-target constant)."""
    v_des = np.asarray(v_des, float)
    i, j = pair
    ad = np.cross(v_des[i], v_des[j])
    return ad / max(float(np.linalg.norm(ad)), 1e-300)


def global_tasks(v, w, v_des, w_des, c, pair: tuple[int, int] | None = None, pair_dir=None):
    """The law's tasks from current lines ``v, w (B, n, 3)``, desired ``v_des, w_des (n, 3)`` and
    weights ``c (B, n)``.

    ``pair = (i, j)``: the Procrustes sums also get the direction ``v_i × v_j`` (normalised)
    matched with ``v*_i × v*_j``, weight ``PAIR_WEIGHT · c_i c_j``. It is the image of the same
    rotation (``R (a × b) = Ra × Rb``), so with consistent lines the solution is unchanged, but the
    sums are then of full rank for coplanar directions (a planar object), where the rotation is
    found by Newton's method instead of an SVD (:func:`~stereovs.geometry.pose.umeyama_rotation`);
    the small weight keeps its effect on noisy lines negligible.

    Returns ``(R̂ (B,3,3), θu (B,3), e_w (B,n,3), x (B,3), A (B,3,3), singular (B,))`` with
    ``x = H⁺ e_w`` (so that ``V = −λ x``) and ``A = HᵀH = Σ c (I − v vᵀ)``. ``pair_dir``: the
    :func:`pair_direction` of ``pair`` when already computed.

    Where every line is used (and every weight is 1) the masks (and the products by the weights)
    keep every value and are skipped.
    """
    cv = c[..., None]
    used = cv > 0
    all_used = bool(used.all())
    ones = all_used and bool(np.all(c == 1.0))  # c·x = x
    v, w = finite_values(v), finite_values(w)
    if not all_used:
        v = np.where(used, v, 0.0)
        w = np.where(used, w, 0.0)
    v_des = np.asarray(v_des, float)
    cvv = v if ones else cv * v
    # C = Σ c v* vᵀ, M = Σ c v vᵀ: sums over the lines in order, as an einsum does (the same bits; a
    # run's sums do not depend on the batch)
    C = outer_sum(v_des[None], cvv)
    M = outer_sum(cvv, v)
    Cr, Mr = C, M
    if pair is not None:
        i, j = pair
        a = cross(v[:, i], v[:, j])
        na = norm(a)
        keep = na > 1e-9
        a_hat = a / np.where(keep, na, 1.0)[:, None]
        ad = pair_direction(v_des, pair) if pair_dir is None else pair_dir
        cw = np.where(keep, PAIR_WEIGHT * c[:, i] * c[:, j], 0.0)[:, None, None]
        Cr = C + cw * (ad[None, :, None] * a_hat[:, None, :])
        Mr = M + cw * (a_hat[:, :, None] * a_hat[:, None, :])
    R = umeyama_rotation(Cr, Mr)
    tr = M[:, 0, 0] + M[:, 1, 1] + M[:, 2, 2]
    c2 = 0.5 * (tr * tr - np.sum(M * M, axis=(-1, -2)))
    spread = 2.0 * np.sqrt(np.clip(c2, 0.0, None)) / np.maximum(tr, 1e-300)
    singular = ~(spread > MIN_DIRECTION_SPREAD) | (np.sum(c > 0, axis=-1) < 2)
    any_singular = bool(singular.any())
    if any_singular:
        R = np.where(singular[:, None, None], np.eye(3), R)
    theta_u = so3.log(R, checked=False)  # rotations of finite sums (identity where singular)
    e_w = w - rotated_back(R, w_des)
    if not all_used:
        e_w = np.where(used, e_w, 0.0)
    A = np.sum(c, axis=-1)[:, None, None] * np.eye(3) - M
    cve = cross(v, e_w)
    b = line_sum(cve if ones else cv * cve)  # Σ c v × e_w = −Hᵀ e_w
    if any_singular:
        A_safe = np.where(singular[:, None, None], np.eye(3), A)
        x = np.where(singular[:, None], 0.0, -solve_sym3(A_safe, b))
    else:
        x = -solve_sym3(A, b)
    return R, theta_u, e_w, x, A, singular


class PBVSPluckerGlobal(ControlLaw):
    name = "pbvs-plucker-global"
    summary = "Plücker lines only: Ω = −λ θu(Procrustes of the directions), V = −λ H⁺(w − R̂ᵀw*); the goal is the only equilibrium"
    thesis_ref = "beyond the thesis: §3.2's decoupled structure, eq. 3.3–3.4; docs/laws/pbvs-plucker-global.md"
    min_lines = 2
    max_lines = None
    options = {
        "weights": OptionSpec(
            str, "uniform",
            "line weights in both least squares: 'uniform' or 'conditioning' (squared sine between the interpretation planes)",
            ("uniform", "conditioning"),
        ),
    }

    def setup(self) -> None:
        self.pair = widest_pair(self.target.v)
        self.pair_dir = pair_direction(self.target.v, self.pair)

    def step(self, obs: Observation, state):
        c = line_weights(obs, self.opts["weights"])
        _, theta_u, _, x, _, singular = global_tasks(obs.v, obs.w, self.target.v, self.target.w, c, self.pair, self.pair_dir)
        V = -self.gains.translation * x
        W = -self.gains.rotation * theta_u
        task = np.concatenate([x, theta_u], axis=-1)
        out = self.rigid_output(V, W, task, norm(theta_u), norm(x), singular, self.target.n_joints)
        return out, state


LAW = PBVSPluckerGlobal
