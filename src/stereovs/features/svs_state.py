"""Stereo-space state vectors of the SVS laws and their kinematics (thesis §4.3, eq. 4.5–4.12, 4.17–4.18).

Camera naming (``docs/laws/svs.md``)
------------------------------------
The thesis's index ``r`` is the camera with ``t = (+0.1, 0, 0)``, whose centre is at
x = −0.1 m: stereovs calls it **left**. The thesis's ``l`` is stereovs's **right**. So, with
``M = K R`` of each camera::

    M_r (thesis)  = M_left            (the *reference* camera of the state vectors)
    M_l (thesis)  = M_right
    H∞  (thesis)  = M_l M_r⁻¹ = M_right M_left⁻¹ = StereoRig.infinite_homography()⁻¹

(``StereoRig.infinite_homography()`` is ``M_left M_right⁻¹``, the inverse of the thesis's H∞.)

State vectors
-------------
Each image line (pixels, any scale and sign) is rescaled by the constraints of §4.3.1,
``l_rᵀ K_r t_r = −1`` and ``l_lᵀ K_l t_l = +1`` (``K t`` is the image of the rig origin). Then::

    S1 = H∞ᵀ l_l × l_r,   S2 = l_r + H∞ᵀ l_l,   q = ‖m M_r⁻¹ S1‖,   m = det M_r
    s_Ω = S1 / q   (4.7)        s_V = S2 / q   (4.8)
    v = m M_r⁻¹ s_Ω  (4.9)      w = M_rᵀ s_V  (4.10)

``(v, w)`` is exactly the normalised Plücker line in the rig frame, oriented by the
constraints (not by the image lines' signs): ``v = sign(w₀·C_r) v₀`` for the line
``(v₀, w₀)`` and the reference centre ``C_r``. The sign changes only when the line becomes
coplanar with the baseline (the singular case of §2.3.6 / §4.3.2), so the state vectors do
not depend on the measured lines' signs.

Kinematics, stereovs convention (``τ = (V, Ω)`` the rig's body-frame screw)
--------------------------------------------------------------------------
With ``v̇ = [v]× Ω`` and ``ẇ = [w]× Ω + [v]× V`` (``stereovs.geometry.kinematics``)::

    ṡ_Ω = (1/m) K_r K_rᵀ [s_Ω]× M_r Ω                         (4.11, sign flipped)
    ṡ_V = m K_r⁻ᵀ K_r⁻¹ [s_V]× M_r⁻ᵀ Ω + [s_Ω]× M_r V            (4.12, sign flipped, typo fixed)
    s = ½ ‖K_rᵀ s_V‖² = ½ d²,   ṡ = −u·V,  u = v × w            (4.17–4.18, sign flipped)

Differences from the printed equations: every sign is opposite (the thesis writes the motion
of the scene, ``v̇ = Ω × v``); eq. 4.12 prints the translation block as ``−m [s_V]× M_r``,
the correct block is ``[s_Ω]× M_r`` (no factor m, s_Ω not s_V) — the thesis's own §4.4.4
uses ``−M_r⁻ᵀ [v_i]×``, which equals ``−[s_Ω]× M_r``. Checked by finite differences in
``tests/control/test_svs.py``.

Everything is batch-first: lines ``(..., 3)``, matrices ``(..., 3, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.control import lsq_small, rank_decisions
from stereovs.errors import ConfigError
from stereovs.geometry import so3, vec
from stereovs.geometry.stereo import StereoRig

#: Default minimum sine of the angle between the interpretation planes (and relative size of
#: the scale constraints ``l·Kt``): below it a line is treated as coplanar with the baseline.
MIN_CONDITIONING = 1e-6


@dataclass(frozen=True, eq=False)
class SVSGeometry:
    """What the SVS needs of the rig model, in the thesis's notation (``r`` = stereovs left).

    ``M_r = K_r R_r`` (reference camera), ``M_r_inv``, ``m = det M_r``, ``H_inf`` the thesis's
    ``H∞ = M_l M_r⁻¹`` (maps reference-image points at infinity to the other image),
    ``KKt = K_r K_rᵀ`` (the image of the absolute conic ω⁻¹), ``Kt_r = K_r t_r`` and
    ``Kt_l = K_l t_l`` (homogeneous images of the rig origin, for the scale constraints).
    """

    M_r: np.ndarray
    M_r_inv: np.ndarray
    m: float
    H_inf: np.ndarray
    KKt: np.ndarray
    K_r: np.ndarray
    Kt_r: np.ndarray
    Kt_l: np.ndarray


def geometry(rig: StereoRig) -> SVSGeometry:
    """The SVS quantities of a rig model; ConfigError if the rig origin is at a camera centre
    (the scale constraints ``l·K t = ±1`` are then impossible)."""
    ref, oth = rig.left, rig.right  # thesis r, thesis l
    M_r = ref.K @ ref.R
    M_l = oth.K @ oth.R
    Kt_r = ref.K @ ref.t
    Kt_l = oth.K @ oth.t
    for name, kt, cam in (("left", Kt_r, ref), ("right", Kt_l, oth)):
        if np.linalg.norm(kt) <= 1e-9 * max(cam.K[0, 0], 1.0):
            raise ConfigError(
                f"svs: the rig origin coincides with the {name} camera centre (t = 0): the scale "
                "constraints l·Kt = ±1 of §4.3.1 need the origin away from both centres"
            )
    M_r_inv = np.linalg.inv(M_r)
    return SVSGeometry(
        M_r=M_r,
        M_r_inv=M_r_inv,
        m=float(np.linalg.det(M_r)),
        H_inf=M_l @ M_r_inv,
        KKt=ref.K @ ref.K.T,
        K_r=ref.K.copy(),
        Kt_r=Kt_r,
        Kt_l=Kt_l,
    )


def state_vectors(l_left, l_right, geom: SVSGeometry, min_conditioning: float = MIN_CONDITIONING,
                  return_conditioning: bool = False):
    """``(s_Ω, s_V, valid)`` (eq. 4.5–4.8) from image lines ``(..., 3)`` in pixels (any scale/sign).

    ``valid`` is False where a line is not finite, where a scale constraint cannot be met
    (the interpretation plane contains the rig origin: the line is coplanar with the
    baseline) or where the two interpretation planes are (nearly) parallel; ``s_Ω, s_V``
    are NaN there. Units: ``s_Ω`` in 1/pixel² scale (``s_Ω = M_r v / m``), ``s_V`` in
    metres/pixel (``s_V = M_r⁻ᵀ w``). With ``return_conditioning`` also returns ``cond``, the sine
    between the two interpretation planes (§2.3.6; 0 where not finite).
    """
    lr = np.asarray(l_left, float)  # thesis r
    ll = np.asarray(l_right, float)  # thesis l
    # products with the rig's constant vectors and matrices as one BLAS product over all the lines
    # (times), instead of a small matrix product per line
    kr = times(lr, geom.Kt_r)
    kl = times(ll, geom.Kt_l)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # (norms of stacked arrays: the same operations per row, in one pass)
        n_r, n_l = vec.norm(np.stack([lr, ll])) if lr.shape == ll.shape else (vec.norm(lr), vec.norm(ll))
        ok_r = np.abs(kr) > min_conditioning * n_r * np.linalg.norm(geom.Kt_r)
        ok_l = np.abs(kl) > min_conditioning * n_l * np.linalg.norm(geom.Kt_l)
        # (where every scale constraint can be met, the masks keep every value: skipped)
        lr = lr / (-kr if ok_r.all() else np.where(ok_r, -kr, np.nan))[..., None]  # l_rᵀ K_r t_r = −1
        ll = ll / (kl if ok_l.all() else np.where(ok_l, kl, np.nan))[..., None]  # l_lᵀ K_l t_l = +1
        hl = times(ll, geom.H_inf)  # H∞ᵀ l_l (row form)
        S1 = vec.cross(hl, lr)
        S2 = lr + hl
        q = vec.norm(times(S1, geom.M_r_inv.T)) * abs(geom.m)  # ‖m M_r⁻¹ S1‖
        # sine between the interpretation planes n_l = M_rᵀ H∞ᵀ l_l, n_r = M_rᵀ l_r (both products in
        # one call: times gives a row the same bits whatever the rows around it)
        nr, nl = vec.norm(times(np.stack([lr, hl]), geom.M_r))
        cond = q / (nr * nl)
        valid = ok_r & ok_l & np.isfinite(cond) & (cond > min_conditioning)
        if valid.all():
            qs = q[..., None]
            cond_out = cond
        else:
            qs = np.where(valid, q, np.nan)[..., None]
            cond_out = np.where(np.isfinite(cond), cond, 0.0)
        if return_conditioning:
            return S1 / qs, S2 / qs, valid, cond_out
        return S1 / qs, S2 / qs, valid


def times(X, M) -> np.ndarray:
    """``X @ M`` for rows ``X (..., 3)`` and a constant ``M (3, m)`` (or ``(3,)``): one BLAS product
    over all the rows (:func:`stereovs.geometry.vec.rows_times`: the same value for a row alone or
    in a batch), faster than numpy's broadcast matrix product on many short rows."""
    M = np.asarray(M, float)
    if M.ndim == 1:
        return vec.rows_times(X, M[:, None])[..., 0]
    return vec.rows_times(X, M)


#: orientation rules of the state vectors (``align_orientation``)
ORIENTATIONS = ("target", "thesis")


def align_orientation(s_omega, s_v, s_omega_ref, geom: SVSGeometry):
    """Flip ``(s_Ω, s_V)`` (..., 3) where the line's direction ``v = m M_r⁻¹ s_Ω`` (eq. 4.9) points
    away from the reference line's, ``v·v_ref < 0`` — the sign rule of §3.1.2 applied to the
    state vectors (beyond the thesis; ``docs/laws/svs.md``).

    The constraints of §4.3.1 orient a line by the side of the baseline its interpretation planes
    lie on, so ``(v, w)`` flips to ``(−v, −w)`` when the line passes through the baseline-singular
    configuration (e.g. an image line through the horizontal with the thesis rig); aligned with the
    desired state vector it stays consistent with the target as long as the line turns by less than
    90°. ``s_Ω`` and ``s_V`` are both divided by the same ``q``, so flipping both is the same line with
    the opposite orientation, and the interaction matrices (linear in the state vectors) follow.
    """
    s_omega = np.asarray(s_omega, float)
    s_v = np.asarray(s_v, float)
    # v·v_ref = m² (M_r⁻¹ s_Ω)·(M_r⁻¹ s_Ω_ref): the sign of (M_r⁻¹ s_Ω)·(M_r⁻¹ s_Ω_ref)
    a = s_omega @ geom.M_r_inv.T
    b = np.asarray(s_omega_ref, float) @ geom.M_r_inv.T
    k = np.where(a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2] < 0, -1.0, 1.0)[..., None]
    return s_omega * k, s_v * k


def lines_from_state(s_omega, s_v, geom: SVSGeometry):
    """Normalised Plücker ``(v, w)`` in the rig frame (eq. 4.9–4.10): ``v = m M_r⁻¹ s_Ω``, ``w = M_rᵀ s_V``."""
    s_omega = np.asarray(s_omega, float)
    s_v = np.asarray(s_v, float)
    return geom.m * (s_omega @ geom.M_r_inv.T), s_v @ geom.M_r


def directions_from_state(s_omega, geom: SVSGeometry) -> np.ndarray:
    """``v = m M_r⁻¹ s_Ω`` (eq. 4.9) alone: the ``v`` of :func:`lines_from_state` up to rounding (the
    product by components)."""
    return geom.m * times(np.asarray(s_omega, float), geom.M_r_inv.T)


def rotation_interaction(s_omega, geom: SVSGeometry) -> np.ndarray:
    """``L_Ω (..., 3, 3)`` with ``ṡ_Ω = L_Ω Ω`` (eq. 4.11, our sign): ``(1/m) K_r K_rᵀ [s_Ω]× M_r``.

    Equal to ``(1/m) M_r [v]×``; the printed matrix is ``−`` this.
    """
    return (geom.KKt @ so3.skew(np.asarray(s_omega, float)) @ geom.M_r) / geom.m


def translation_interaction(s_omega, geom: SVSGeometry) -> np.ndarray:
    """``L_VV (..., 3, 3)`` with ``ṡ_V = L_VV V + L_VΩ Ω``: ``[s_Ω]× M_r`` (= ``M_r⁻ᵀ [v]×``).

    The printed ``h_V = −m [s_Ω]× M_r`` (§4.4.3) has the opposite sign and a spurious factor
    ``m`` (inherited from the typo of eq. 4.12).
    """
    return so3.skew(np.asarray(s_omega, float)) @ geom.M_r


def translation_rotation_coupling(s_v, geom: SVSGeometry) -> np.ndarray:
    """``L_VΩ (..., 3, 3)``: ``m K_r⁻ᵀ K_r⁻¹ [s_V]× M_r⁻ᵀ`` (= ``M_r⁻ᵀ [w]×``), eq. 4.12 with our sign."""
    KKt_inv = np.linalg.inv(geom.KKt)
    return geom.m * (KKt_inv @ so3.skew(np.asarray(s_v, float)) @ geom.M_r_inv.T)


def interaction(s_omega, s_v, geom: SVSGeometry) -> np.ndarray:
    """Full ``(..., 6, 6)`` matrix with ``(ṡ_Ω, ṡ_V) = L (V, Ω)``: ``[[0, L_Ω], [L_VV, L_VΩ]]``."""
    s_omega = np.asarray(s_omega, float)
    s_v = np.asarray(s_v, float)
    shape = np.broadcast_shapes(s_omega.shape, s_v.shape)[:-1]
    L = np.zeros(shape + (6, 6))
    L[..., :3, 3:] = rotation_interaction(s_omega, geom)
    L[..., 3:, :3] = translation_interaction(s_omega, geom)
    L[..., 3:, 3:] = translation_rotation_coupling(s_v, geom)
    return L


def half_squared_distance(s_v, geom: SVSGeometry) -> np.ndarray:
    """``s = ½ ‖K_rᵀ s_V‖²`` (eq. 4.17), ``(...)``: ½ d², d the line's distance to the rig origin (m²)."""
    k = np.asarray(s_v, float) @ geom.K_r  # (K_rᵀ s_V)ᵀ
    return 0.5 * vec.dot(k, k)  # the bits of np.sum(k * k, axis=-1)


def distance_interaction(s_omega, s_v, geom: SVSGeometry, v=None) -> np.ndarray:
    """Rows ``h (..., 3)`` with ``ṡ = h·V`` for ``s = ½‖K_rᵀ s_V‖²``: ``h = −u``, ``u = v × w``
    from eq. 4.9–4.10 (eq. 4.18 prints ``+u``). ``ṡ`` does not depend on Ω at all.
    ``v``: the directions ``m M_r⁻¹ s_Ω`` when already computed (the same values)."""
    if v is None:
        v, w = lines_from_state(s_omega, s_v, geom)
    else:
        w = times(np.asarray(s_v, float), geom.M_r)
    return -vec.cross(v, w)


def rank_ratio(A) -> np.ndarray:
    """``σ_min / σ_max`` of matrices ``(..., p, k)`` (0 where not finite, or when p < k)."""
    A = np.asarray(A, float)
    if A.shape[-2] < A.shape[-1]:
        return np.zeros(A.shape[:-2])
    ok = np.all(np.isfinite(A), axis=(-1, -2))
    sv = np.linalg.svd(np.where(ok[..., None, None], A, 0.0), compute_uv=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = sv[..., -1] / sv[..., 0]
    return np.where(ok & np.isfinite(r), r, 0.0)


def least_squares(A, b, singular, rcond: float = 0.0) -> np.ndarray:
    """``A⁺ b`` for ``A (B, p, 3)``, ``b (B, p)``; zero where ``singular (B,)`` (only the other
    runs are decomposed: a sequential law asks for the command of one phase per run).
    Singular values ≤ ``rcond · σ_max`` are dropped (the minimum-norm solution of a
    rank-deficient ``A``; ``rcond = 0`` inverts every nonzero one)."""
    x = np.zeros(np.shape(A)[:1] + (3,))
    use = ~np.asarray(singular, bool)
    if not use.any():
        return x
    x[use] = least_squares_all(A[use], b[use], rcond)
    return x


def least_squares_all(A, b, rcond: float = 0.0) -> np.ndarray:
    """``A⁺ b`` for every run of ``A (B, p, 3)``, ``b (B, p)`` (:func:`least_squares` without
    the mask: the same operations, so the same bits, for a law that builds ``A`` only for the
    runs it solves)."""
    U, S, Vt = np.linalg.svd(vec.finite_values(A), full_matrices=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        Sinv = np.where((S > 0) & (S > rcond * S[:, :1]), 1.0 / S, 0.0)
    return np.einsum("bji,bj->bi", Vt, Sinv * np.einsum("bpj,bp->bj", U, vec.finite_values(b)))


def least_squares_full_rank(A, b) -> np.ndarray:
    """``A⁺ b`` for ``A (B, p, 3)`` of full column rank (σ_min > 0: every singular value inverted,
    the case of :func:`least_squares_all` with ``rcond`` below σ_min/σ_max), ``b (B, p)``: the normal
    equations with one corrected semi-normal step (:func:`stereovs.control.lsq_small.lstsq3`,
    which states the accuracy), :func:`least_squares_all` (the SVD) on the runs not certified well
    conditioned. Agrees with the SVD to the accuracy of the solves, not bit for bit."""
    A = np.asarray(A, float)
    b = np.asarray(b, float)
    x, _ = lsq_small.lstsq3(A, b, lambda i: least_squares_all(A[i], b[i]))
    return x


def skew_blocks(v, C) -> np.ndarray:
    """``(B, n, 3, 3)`` blocks ``C [v_i]×`` for directions ``v (B, n, 3)`` and ``C (B, 3, 3)`` (one
    per run) or ``(3, 3)``: column k of ``C [v]×`` is ``C (v × e_k)``, written out (no stacked
    skew matrices). With ``C = M_r / m`` these are the rotation blocks ``(1/m) K_r K_rᵀ [s_Ω]× M_r``
    (eq. 4.11), with ``C = M_r⁻ᵀ`` the translation blocks ``[s_Ω]× M_r``, for ``v = m M_r⁻¹ s_Ω``
    (:func:`rotation_interaction`, :func:`translation_interaction`: the same matrices, other roundings)."""
    return np.moveaxis(_skew_columns(np.asarray(v, float), np.asarray(C, float)), -3, -1)


#: column k of ``C [v]×`` is ``C[:, j1] v_a1 − C[:, j2] v_a2`` with ``((j1, a1), (j2, a2))`` this entry:
#: ``C (0, v2, −v1)``, ``C (−v2, 0, v0)``, ``C (v1, −v0, 0)``
_SKEW_PAIRS = (((1, 2), (2, 1)), ((2, 0), (0, 2)), ((0, 1), (1, 0)))
#: lines in a batch from which :func:`_skew_columns` multiplies by components (long loops)
SKEW_COMPONENTS_FROM = 1024


def _skew_columns(v, C) -> np.ndarray:
    """``Hᵀ (..., 3, n, 3)``: column k of every block ``C [v_i]×`` of :func:`skew_blocks`, contiguous.
    On large batches with one ``C`` the products ``C[:, j] v_a`` are taken on the contiguous components
    ``v_a (B, n)`` (numpy's loops are then long; broadcasting a ``(3,)`` column against ``(B, n, 1)``
    runs a 3-long loop per line): the same products and differences, so the same bits."""
    Ht = np.empty(v.shape[:-2] + (3,) + v.shape[-2:])  # (B, 3, n, 3): column k of every block, contiguous
    if C.ndim == 2 and v.ndim == 3 and v.shape[0] * v.shape[1] >= SKEW_COMPONENTS_FROM:
        vt = np.ascontiguousarray(np.moveaxis(v, -1, 0))  # (3, B, n)
        for k, ((j1, a1), (j2, a2)) in enumerate(_SKEW_PAIRS):
            np.subtract(C[:, j1, None, None] * vt[a1], C[:, j2, None, None] * vt[a2], out=np.moveaxis(Ht[:, k], -1, 0))
        return Ht
    Cc = C[:, None] if C.ndim == 3 else C  # (B, 1, 3, 3) or (3, 3): its column k is Cc[..., :, k]
    v0, v1, v2 = v[..., 0:1], v[..., 1:2], v[..., 2:3]
    np.subtract(Cc[..., :, 1] * v2, Cc[..., :, 2] * v1, out=Ht[..., 0, :, :])  # C (0, v2, −v1)
    np.subtract(Cc[..., :, 2] * v0, Cc[..., :, 0] * v2, out=Ht[..., 1, :, :])  # C (−v2, 0, v0)
    np.subtract(Cc[..., :, 0] * v1, Cc[..., :, 1] * v0, out=Ht[..., 2, :, :])  # C (v1, −v0, 0)
    return Ht


def stacked_skew_blocks(v, C) -> np.ndarray:
    """The blocks of :func:`skew_blocks` stacked, ``H (B, 3n, 3)``, as the transposed view of a
    contiguous ``Hᵀ (B, 3, 3n)`` (what :func:`stereovs.control.lsq_small.lstsq3` reads without a copy)."""
    Ht = _skew_columns(np.asarray(v, float), np.asarray(C, float))
    return np.swapaxes(Ht.reshape(Ht.shape[0], 3, -1), 1, 2)


def truncates(A, rcond: float, g=None, ratio=None) -> np.ndarray:
    """``(B,)``: where :func:`least_squares_all` with ``rcond`` drops a singular value of
    ``A (B, p, 3)`` (``σ_min ≤ rcond · σ_max``, or ``σ_min = 0``) — its rule, decided without the
    SVD away from the threshold (:func:`stereovs.control.rank_decisions.gram_ratio_at_most`).
    ``g``: the upper triangle of ``AᵀA`` when already computed (however rounded: only the decision
    depends on it), ``ratio`` its :func:`stereovs.control.lsq_small.ratio_lower3`."""
    A = np.asarray(A, float)

    def exact_at(idx):
        S = np.linalg.svd(vec.finite_values(A[idx]), compute_uv=False)
        with np.errstate(invalid="ignore"):
            return ~((S[:, -1] > 0) & (S[:, -1] > rcond * S[:, 0]))

    if A.ndim != 3 or A.shape[-1] != 3 or A.shape[-2] < 3 or not (0.0 < rcond < 1.0):
        return exact_at(np.arange(A.shape[0]))
    return rank_decisions.matrix_ratio_at_most(A, rcond, exact_at, g=g, ratio=ratio)


