"""Task functions on Plücker coordinates shared by several laws (thesis §3.2, §3.4, §3.6).

Signs follow ``docs/conventions.md`` (see :mod:`stereovs.geometry.kinematics`): the printed
``H_Ω = −[v]×`` and ``H_V = [u_i]ᵀ`` of the thesis become ``H_Ω = [v]×`` and
``H_V = −(v × w)ᵀ`` (rows) here; the laws are otherwise those of the thesis.

Rotation (eq. 3.5–3.6): ``e_Ω = (v_i − v*_i)``, ``v̇_i = [v_i]× Ω``, ``Ω = −λ H_Ω⁺ e_Ω``, which
reduces to ``Ω = −λ (Σ (I − v vᵀ))⁻¹ Σ v_i × v*_i`` for unit ``v_i``.

Translation (eq. 3.7–3.8): ``e_V = ½ (d_i² − d*_i²)`` with ``d/dt ½ d² = −(v × w)·V``, or the
distance form of the thesis's note ``e_V = d_i − d*_i`` with ``ḋ = −(v × ŵ)·V``;
``V = −λ H_V⁺ e_V`` (exactly ``H_V⁻¹`` for three lines with non-coplanar ``v × w``).

Every function is batch-first, ``(B, n, 3)`` lines with a ``valid (B, n)`` mask: invalid
lines get zero rows (they drop out of the least squares); ``singular (B,)`` flags a
rank-deficient matrix (σ_min/σ_max below ``rcond``).
"""

from __future__ import annotations

import numpy as np

from stereovs.control import lsq_small, rank_decisions
from stereovs.geometry import vec

RCOND = 1e-6


def line_sum(x) -> np.ndarray:
    """``Σ_i x_i (B, ...)`` over the lines (axis 1) of ``x (B, n, ...)``, added in order: the bits of
    ``np.sum(x, axis=1)`` for a C-contiguous ``x`` (numpy adds the rows one by one along a middle
    axis, from +0.0), at a fraction of its cost on short axes."""
    n = x.shape[1]
    if n == 0:
        return np.zeros(x.shape[:1] + x.shape[2:])
    out = x[:, 0] + 0.0  # 0 + x₀: +0.0 for −0.0, as numpy's sum
    for k in range(1, n):
        out += x[:, k]
    return out


def _mask(x, valid):
    """``x (B, n, 3)`` with non-finite values replaced like ``np.nan_to_num`` and zero rows for the
    lines not valid (``x`` itself, not a copy, when nothing is replaced: do not write into it)."""
    x = np.asarray(x, float)
    if not np.isfinite(x).all():  # nan_to_num copies even when there is nothing to replace
        x = np.nan_to_num(x)
    if np.all(valid):
        return x
    return np.where(valid[..., None], x, 0.0)


#: the entries (i, j) of the upper triangle of a symmetric 3×3 matrix, in the order of its tuples
_TRI_I = np.array([0, 0, 0, 1, 1, 2])
_TRI_J = np.array([0, 1, 2, 1, 2, 2])


def _normal_matrix(v, n_valid):
    """``Σ (I − v vᵀ)`` over the valid (masked) unit directions ``v (B, n, 3)``, by components: the
    bits of ``n I − einsum("bni,bnj->bij", v, v)`` (products summed over the lines in order)."""
    B, n = v.shape[:2]
    M = np.empty((B, 3, 3))
    c = [v[:, :, i] for i in range(3)]
    for i in range(3):
        for j in range(i, 3):
            s = c[i][:, 0] * c[j][:, 0] if n else np.zeros(B)
            for k in range(1, n):
                s = s + c[i][:, k] * c[j][:, k]
            if i == j:
                M[:, i, i] = n_valid - s
            else:
                M[:, i, j] = M[:, j, i] = 0.0 - s  # (n·0) − s: +0.0 where s = 0, as before
    return M


def _pinv_apply(Vt, Sinv, U, e):
    """``einsum("bji,bj,bkj,bk->bi", Vt, Sinv, U, e)`` (``V S⁺ Uᵀ e``) by components, with the
    einsum's products ``((Vt·S⁺)·U)·e`` accumulated in its order (lines outer, singular
    values inner, from 0.0): the same bits at a fraction of the cost."""
    B, n = e.shape
    out = np.empty((B, 3))
    r = Sinv.shape[1]
    for i in range(3):
        a = [Vt[:, j, i] * Sinv[:, j] for j in range(r)]
        acc = 0.0
        for k in range(n):
            ek = e[:, k]
            for j in range(r):
                acc = (a[j] * U[:, k, j]) * ek + acc
        out[:, i] = acc
    return out


def _normal_triangle(v, n_valid):
    """Upper triangle ``(m00, m01, m02, m11, m12, m22)`` of :func:`_normal_matrix` (the same bits: the
    six products of each line at once, summed over the lines in order)."""
    B, n = v.shape[:2]
    if n == 0:
        s = np.zeros((B, 6))
    else:
        p = v[:, :, _TRI_I] * v[:, :, _TRI_J]  # (B, n, 6): v_i v_j of each line
        s = p[:, 0].copy()
        for k in range(1, n):
            s += p[:, k]
    nv = np.asarray(n_valid)[:, None]
    diag = nv - s[:, [0, 3, 5]]
    off = 0.0 - s[:, [1, 2, 4]]  # (n·0) − s: +0.0 where s = 0, as before
    return diag[:, 0], off[:, 0], off[:, 1], diag[:, 1], off[:, 2], diag[:, 2]


def _sym_matrices(m, idx) -> np.ndarray:
    """The symmetric matrices ``(idx.size, 3, 3)`` of upper triangle ``m`` at the runs ``idx``."""
    m00, m01, m02, m11, m12, m22 = (x[idx] for x in m)
    return np.stack([m00, m01, m02, m01, m11, m12, m02, m12, m22], axis=-1).reshape(-1, 3, 3)


def rotation_from_directions(v, v_des, valid, gain: float, rcond: float = RCOND):
    """Ω (eq. 3.6) from current and desired directions; returns ``(Ω (B,3), e_Ω (B,3n), singular (B,))``."""
    v = _mask(v, valid)
    vd = np.asarray(v_des, float)
    if not np.isfinite(vd).all():
        vd = np.nan_to_num(vd)
    # the desired directions of the valid lines (B, n, 3)
    vd = np.where(valid[..., None], vd, 0.0)
    e = (v - vd).reshape(v.shape[0], -1)
    # H_Ωᵀ H_Ω = Σ [v]×ᵀ[v]× = Σ (I − v vᵀ) (unit v);  H_Ωᵀ e_Ω = Σ [v]×ᵀ (v − v*) = Σ v × v*
    m = _normal_triangle(v, valid.sum(-1))  # symmetric: its lower triangle is the same
    g = line_sum(vec.cross(v, vd))
    # one L D Lᵀ factorisation for the rank decision's certified bound and for the solve
    f = lsq_small.ldl3(m)
    ratio = lsq_small.ratio_lower3(m, f)
    # numpy's eigvalsh rule λ_min ≤ rcond·λ_max, decided without the batched eigvalsh (same decisions)
    singular = rank_decisions.eigvalsh_singular_sym3(m, rcond, lambda idx: _sym_matrices(m, idx), ratio)
    # λ_min > rcond·λ_max: M is positive definite, solved by L D Lᵀ (one refinement step); every run
    # is solved (each by its own operations), the singular ones then get 0
    x = lsq_small.solve_spd3(m, (g[:, 0], g[:, 1], g[:, 2]), f=f)
    W = np.empty((v.shape[0], 3))
    for k in range(3):
        W[:, k] = -gain * x[k]
    W[singular] = 0.0
    return W, e, singular


def _translation_rows(v, w, valid, form: str):
    """``Hᵀ (B, 3, n)`` (contiguous: the columns of ``H_V`` as rows) and ``s (B, n)`` of
    :func:`translation_matrix` (the same bits)."""
    v = _mask(v, valid)
    w = _mask(w, valid)
    d = vec.norm(w)  # the bits of np.linalg.norm(w, axis=-1)
    B, n = d.shape
    Ht = np.empty((B, 3, n))
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    np.subtract(v1 * w2, v2 * w1, out=Ht[:, 0])  # v × w by components (vec.cross)
    np.subtract(v2 * w0, v0 * w2, out=Ht[:, 1])
    np.subtract(v0 * w1, v1 * w0, out=Ht[:, 2])
    np.negative(Ht, out=Ht)  # −(v × w): kinematics.half_squared_distance_rate_row
    all_valid = bool(np.all(valid))
    if form == "squared":
        s = 0.5 * d * d
    elif form == "distance":
        with np.errstate(invalid="ignore", divide="ignore"):
            Ht = np.where((d > 0)[:, None, :], Ht / d[:, None, :], 0.0)
        s = d
    else:
        raise ValueError(f"unknown translation task form {form!r}: 'squared' or 'distance'")
    return (Ht if all_valid else np.where(valid[:, None, :], Ht, 0.0)), s


def translation_matrix(v, w, valid, form: str = "squared"):
    """Rows of ``H_V (B, n, 3)`` and the current state ``s (B, n)`` (½d² or d)."""
    Ht, s = _translation_rows(np.asarray(v, float), np.asarray(w, float), valid, form)
    return np.swapaxes(Ht, 1, 2), s


def translation_from_distances(v, w, d_des, valid, gain: float, form: str = "squared", rcond: float = RCOND):
    """V (eq. 3.8) from current lines and desired distances ``d_des (n,)``;
    returns ``(V (B,3), e_V (B,n), singular (B,))``."""
    Ht, s = _translation_rows(v, w, valid, form)
    H = np.swapaxes(Ht, 1, 2)
    d_des = np.broadcast_to(np.asarray(d_des, float), s.shape)
    s_des = 0.5 * d_des**2 if form == "squared" else d_des
    e = np.where(valid, s - s_des, 0.0)
    B, n = e.shape
    if n < 3 or not (0.0 < rcond < 1.0):  # translation_singular's own rules (always / the SVD)
        singular = translation_singular(H, rcond)
        V = np.zeros((B, 3))
        i = np.flatnonzero(~singular)
        if i.size:  # not singular: every singular value is inverted, H⁺ e the least-squares solution
            Hi, ei = H[i], e[i]
            V[i] = -gain * lsq_small.lstsq3(Hi, ei, lambda j: _svd_solve(Hi[j], ei[j], rcond))[0]  # V = −λ H⁺ e
        return V, e, singular
    # HᵀH once, for the rank decision (its certified bound) and for lstsq3's normal equations: every
    # run is solved (each by its own operations: the bits of lstsq3 on the runs not singular)
    g = lsq_small.gram3_columns(Ht)
    f = lsq_small.ldl3(g)
    ratio = lsq_small.ratio_lower3(g, f)
    singular = translation_singular(H, rcond, g, ratio)
    xs = lsq_small.normal_solve3(Ht, e, f)
    x = np.empty((B, 3))
    x[:, 0], x[:, 1], x[:, 2] = xs
    slow = ~singular & ~lsq_small.certified(ratio, xs, n)
    if slow.any():  # not certified well conditioned: the SVD (lstsq3's fallback)
        j = np.flatnonzero(slow)
        x[j] = _svd_solve(H[j], e[j], rcond)
    V = -gain * x  # V = −λ H⁺ e
    V[singular] = 0.0
    return V, e, singular


def _svd_solve(H, e, rcond: float):
    """``H⁺ e`` by the SVD, singular values ≤ ``rcond·σ_max`` dropped (the fallback of the
    normal-equation solve, and the law's solve before it)."""
    U, S, Vt = np.linalg.svd(H, full_matrices=False)  # H (B, n, 3)
    smax = np.maximum(S[:, :1], 1e-300)
    Sinv = np.where(S > rcond * smax, 1.0 / np.where(S > 0, S, 1.0), 0.0)
    return _pinv_apply(Vt, Sinv, U, e)


def translation_singular(H, rcond: float = RCOND, g=None, ratio=None) -> np.ndarray:
    """The SVD rule ``σ_min ≤ rcond · max(σ_max, 1e-300)`` of ``H (B, n, 3)`` (always for n < 3),
    decided by :func:`stereovs.control.rank_decisions.gram_ratio_at_most` (the SVD on the runs
    near the threshold only: the same decisions). ``g``: the upper triangle of ``HᵀH`` when already
    computed (however rounded: only the decision depends on it), ``ratio`` its
    :func:`stereovs.control.lsq_small.ratio_lower3`."""
    H = np.asarray(H, float)

    def exact_at(idx):
        S = np.linalg.svd(H[idx], compute_uv=False)
        return S[:, -1] <= rcond * np.maximum(S[:, 0], 1e-300)

    if H.shape[1] < 3:
        return np.ones(H.shape[0], bool)
    if not (0.0 < rcond < 1.0):
        return exact_at(np.arange(H.shape[0]))
    return rank_decisions.matrix_ratio_at_most(H, rcond, exact_at, g=g, ratio=ratio)
