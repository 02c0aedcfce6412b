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

from stereovs.geometry import kinematics

RCOND = 1e-6


def _mask(x, valid):
    return np.where(valid[..., None], np.nan_to_num(x), 0.0)


def rotation_from_directions(v, v_des, valid, gain: float, rcond: float = RCOND):
    """Ω (eq. 3.6) from current and desired directions; returns ``(Ω (B,3), e_Ω (B,3n), singular (B,))``."""
    v = _mask(v, valid)
    vd = _mask(np.broadcast_to(v_des, v.shape), valid)
    e = (v - vd).reshape(v.shape[0], -1)
    # H_Ωᵀ H_Ω = Σ [v]×ᵀ[v]× = Σ (I − v vᵀ) (unit v);  H_Ωᵀ e_Ω = Σ [v]×ᵀ (v − v*) = Σ v × v*
    M = valid.sum(-1)[:, None, None] * np.eye(3) - np.einsum("bni,bnj->bij", v, v)
    g = np.sum(np.cross(v, vd), axis=1)
    ev = np.linalg.eigvalsh(M)
    singular = ev[:, 0] <= rcond * np.maximum(ev[:, 2], 1e-300)
    Ms = np.where(singular[:, None, None], np.eye(3), M)
    W = -gain * np.linalg.solve(Ms, g[..., None])[..., 0]
    return np.where(singular[:, None], 0.0, W), e, singular


def translation_matrix(v, w, valid, form: str = "squared"):
    """Rows of ``H_V (B, n, 3)`` and the current state ``s (B, n)`` (½d² or d)."""
    v = _mask(v, valid)
    w = _mask(w, valid)
    d = np.linalg.norm(w, axis=-1)
    if form == "squared":
        H = kinematics.half_squared_distance_rate_row(v, w)
        s = 0.5 * d * d
    elif form == "distance":
        with np.errstate(invalid="ignore", divide="ignore"):
            H = np.where((d > 0)[..., None], kinematics.half_squared_distance_rate_row(v, w) / d[..., None], 0.0)
        s = d
    else:
        raise ValueError(f"unknown translation task form {form!r}: 'squared' or 'distance'")
    return np.where(valid[..., None], H, 0.0), s


def translation_from_distances(v, w, d_des, valid, gain: float, form: str = "squared", rcond: float = RCOND):
    """V (eq. 3.8) from current lines and desired distances ``d_des (n,)``;
    returns ``(V (B,3), e_V (B,n), singular (B,))``."""
    H, s = translation_matrix(v, w, valid, form)
    d_des = np.broadcast_to(np.asarray(d_des, float), s.shape)
    s_des = 0.5 * d_des**2 if form == "squared" else d_des
    e = np.where(valid, s - s_des, 0.0)
    U, S, Vt = np.linalg.svd(H, full_matrices=False)  # H (B, n, 3)
    smax = np.maximum(S[:, :1], 1e-300)
    singular = (S.shape[1] < 3) | (S[:, -1] <= rcond * smax[:, 0])
    Sinv = np.where(S > rcond * smax, 1.0 / np.where(S > 0, S, 1.0), 0.0)
    # V = −λ H⁺ e
    V = -gain * np.einsum("bji,bj,bkj,bk->bi", Vt, Sinv, U, e)
    return np.where(singular[:, None], 0.0, V), e, singular
