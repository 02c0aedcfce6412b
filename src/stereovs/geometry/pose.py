"""Pose from lines (thesis §3.1.1): rotation by Umeyama on directions, translation by least squares.

Given the same object lines in a reference frame (``v_ref, w_ref``, e.g. the desired rig
frame) and in the current frame (``v_cur, w_cur``), find ``(R, t)`` with (eq. 3.3–3.4)::

    v_ref = R v_cur,        w_ref = R w_cur + t × R v_cur

i.e. ``(R, t) = T_ref_cur``: the pose of the current frame in the reference frame.

* Rotation: flip each current line whose direction has ``v_refᵀ v_cur < 0`` (the sign rule of
  §3.1.2 for unoriented lines; each line must turn by less than π/2), then
  ``R = U S Vᵀ`` from the SVD of ``Σ v_ref v_curᵀ`` (Umeyama 1991).
* Translation: ``w_ref − R w_cur = −[v_ref]× t``, stacked over the lines as ``H t = Q`` and
  solved in least squares: ``t = (Σ (I − v vᵀ))⁻¹ Σ v_ref × (w_ref − R w_cur)``.

Needs at least two non-parallel lines. Shapes: ``(..., n, 3)`` for n lines with leading
batch dimensions; returns ``R (..., 3, 3)``, ``t (..., 3)``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from stereovs.errors import PoseError
from stereovs.geometry import so3
from stereovs.geometry.validate import as_array
from stereovs.geometry.vec import cross as _cross
from stereovs.geometry.vec import det3 as _det3
from stereovs.geometry.vec import dot as _dot
from stereovs.geometry.vec import norm as _norm
from stereovs.geometry.vec import rows_times
from stereovs.geometry.vec import solve_adjugate3, solve_sym3, sym_adjugate3

#: Minimum direction spread (see :class:`PoseEstimate`): below it the lines count as parallel.
MIN_DIRECTION_SPREAD = 1e-6
#: Below this spread :func:`from_lines` refines the pose by Gauss-Newton on all six Plücker
#: residuals: the translation along nearly parallel lines is then fixed by the moments.
NEAR_PARALLEL_SPREAD = 1e-2
#: Smallest conditioning (σ_min/σ_max of the Gauss-Newton Jacobian) accepted by
#: :func:`from_lines` for nearly parallel lines.
MIN_POSE_CONDITIONING = 1e-9
#: :func:`umeyama_rotation` accepts Newton's frame when the gradient ``|vee(A − Aᵀ)|`` of the
#: normalised problem is below this (and the Hessian is positive definite).
GRADIENT_TOLERANCE = 1e-12


@dataclass(frozen=True)
class PoseEstimate:
    """Batched result of :func:`estimate`.

    ``R, t``: ``T_ref_cur`` (identity/zero where not valid); ``valid``: at least two
    non-parallel lines; ``spread``: ``2 √c₂ / tr M`` with ``M = Σ w v vᵀ`` and
    ``c₂ = ½ (tr² M − tr M²)`` its second invariant — 0 for parallel lines, the sine of
    the angle between them for two lines — the smaller of the reference's and the current
    lines' spreads (the translation is solved with the reference directions);
    ``residual_rms``: RMS of the Plücker residuals ``|v_ref − R v|``, ``|w_ref − R w − t × R v|``.
    """

    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    spread: np.ndarray
    residual_rms: np.ndarray


def _prepare(v_ref, w_ref, v_cur, w_cur):
    v_ref = as_array("v_ref", v_ref, (3,))
    w_ref = as_array("w_ref", w_ref, (3,))
    v_cur = as_array("v_cur", v_cur, (3,))
    w_cur = as_array("w_cur", w_cur, (3,))
    if v_ref.ndim < 2:
        raise PoseError(
            f"pose from lines: need a stack of lines (n, 3), got a single line of shape {v_ref.shape}"
        )
    shapes = {"v_ref": v_ref.shape, "w_ref": w_ref.shape, "v_cur": v_cur.shape, "w_cur": w_cur.shape}
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        raise PoseError(f"pose from lines: shapes do not match: {shapes}") from None
    return v_ref, w_ref, v_cur, w_cur


def _orthonormalize(X):
    """Nearest rotation-like frame by Gram–Schmidt on the rows (a start, not the answer), and
    whether it is finite (rows of zero length or not finite give False)."""
    out = np.empty(X.shape)
    r0, r1 = out[..., 0, :], out[..., 1, :]
    n0 = _norm(X[..., 0, :])
    np.divide(X[..., 0, :], n0[..., None], out=r0)
    np.subtract(X[..., 1, :], _dot(X[..., 1, :], r0)[..., None] * r0, out=r1)
    n1 = _norm(r1)
    r1 /= n1[..., None]
    out[..., 2, :] = _cross(r0, r1)
    return out, np.isfinite(n0 * n1) & (n0 > 0) & (n1 > 0)


def _hessian_positive(A) -> np.ndarray:
    """``H = tr(A) I − sym(A) ≻ 0`` by Sylvester's criterion (leading minors > 1e-6), written out."""
    tr = A[..., 0, 0] + A[..., 1, 1] + A[..., 2, 2]
    h00, h11, h22 = tr - A[..., 0, 0], tr - A[..., 1, 1], tr - A[..., 2, 2]
    h01 = -0.5 * (A[..., 0, 1] + A[..., 1, 0])
    h02 = -0.5 * (A[..., 0, 2] + A[..., 2, 0])
    h12 = -0.5 * (A[..., 1, 2] + A[..., 2, 1])
    m2 = h00 * h11 - h01 * h01
    det = h00 * (h11 * h22 - h12 * h12) - h01 * (h01 * h22 - h12 * h02) + h02 * (h01 * h12 - h11 * h02)
    return (h00 > 1e-6) & (m2 > 1e-6) & (det > 1e-6)


def _planar_start(Cn, M, cofM, scale):
    """Start frames ``(m, 3, 3)`` of :func:`umeyama_rotation` for a singular ``M`` (two lines, or all
    directions in one plane), and whether each is usable (``(m,)``).

    ``cof(X) = det(X) X⁻ᵀ`` is multiplicative and ``cof R = R`` for a rotation, so for consistent
    lines, ``C = R M``, also ``cof C = R cof M``; with ``Cn = C/s`` and ``Mn = M/s`` (``s`` the
    scale of C), ``Cn + cof Cn = R (Mn + cof Mn)``. For ``M`` of rank 2 with unit plane normal
    ``n`` and eigenvalues ``λ₁, λ₂, 0``, ``cof M = λ₁λ₂ n nᵀ``: the added term is the plane's
    normal matched on both sides, with the sign that keeps ``det > 0`` (``cof C`` has the factor
    ``det U det V`` of the SVD ``C = U Σ Vᵀ``), and ``M' = Mn + cof Mn`` is invertible. So
    ``(Cn + cof Cn) adj(M')`` is ``det(M') R`` for consistent lines, the start ``C M⁻¹`` of a
    regular ``M``. Usable where ``det M'`` passes the same relative test as ``det M`` (rank 2;
    parallel directions, rank 1, are not).

    ``cofM = cof M`` (the adjugate of the symmetric M, already computed by the caller);
    ``cof Mn = cof M / s²``. Only the first two rows of the start are computed: they are all
    that :func:`_orthonormalize` reads (its third row is their cross product).

    Third output: the gradient tolerance of each matrix. At the maximum the Hessian's smallest
    eigenvalue is ``σ₂`` of ``Cn`` (``σ₃ = 0``), which for nearly parallel lines is small, and
    the distance to the maximum is about ``|g|/σ₂``: the tolerance is
    ``GRADIENT_TOLERANCE · min(1, σ₂)`` with the lower bound ``σ₂ ≥ |cof Cn| / √3``
    (``|cof Cn| = σ₁σ₂``, ``σ₁ ≤ |Cn| = √3``), so the rotation is as close to the SVD's as with
    a regular ``M``. A matrix whose gradient is below ``GRADIENT_TOLERANCE`` but not below its
    own tolerance is also accepted when its Newton step ``|H⁻¹ g|`` (the distance to the maximum)
    is below ``GRADIENT_TOLERANCE``, without taking the step.
    """
    s = np.where(scale > 0, scale, 1.0)[..., None, None]
    Mp = M / s + cofM / (s * s)  # Mn + cof Mn
    adjMp, detMp = sym_adjugate3(Mp)
    usable = detMp > 1e-9 * np.maximum(np.sum(Mp * Mp, axis=(-1, -2)), 1e-300) ** 1.5
    r0, r1, r2 = Cn[..., 0, :], Cn[..., 1, :], Cn[..., 2, :]
    k0, k1, k2 = _cross(r1, r2), _cross(r2, r0), _cross(r0, r1)  # the rows of cof Cn
    top = np.empty(Cn.shape[:-2] + (2, 3))
    np.add(r0, k0, out=top[..., 0, :])
    np.add(r1, k1, out=top[..., 1, :])
    X0 = np.empty(Cn.shape)
    X0[..., 2, :] = 0.0  # not read
    X0[..., :2, :] = top @ adjMp
    sigma2 = np.sqrt((_dot(k0, k0) + _dot(k1, k1) + _dot(k2, k2)) / 3.0)
    return X0, usable, GRADIENT_TOLERANCE * np.minimum(sigma2, 1.0)


def umeyama_rotation(C, M=None, iterations: int = 6) -> np.ndarray:
    """The rotation ``R`` maximising ``tr(Rᵀ C)`` for ``(..., 3, 3)`` matrices (Umeyama 1991).

    Fast path: Newton's method on SO(3). With ``A = Xᵀ C`` and ``X ← X exp([δ]×)``,
    ``tr(Rᵀ C) ≈ tr A + δ·g − ½ δᵀ H δ`` with ``g = vee(A − Aᵀ)`` and ``H = tr(A) I − sym(A)``,
    so ``δ = H⁻¹ g`` (quadratic convergence). It starts from ``C M⁻¹`` made orthonormal when
    ``M = Σ w v_cur v_curᵀ`` is given (exactly the rotation for consistent lines, since then
    ``C = R M``), else from C. A matrix is accepted when the optimality condition ``Aᵀ = A``
    holds to 1e-12 with ``A`` positive definite in the sense ``H ≻ 0`` and ``tr A > 0``; the rest
    (nearly singular C, reflections, no convergence) go through the SVD with
    ``S = diag(1, 1, det U det V)``. When ``M`` is given but (nearly) singular — two lines, or
    all directions in one plane — ``C M⁻¹`` does not exist; Newton's method then starts from
    the same frame with the plane's normal added on both sides (:func:`_planar_start`, again
    the exact rotation for consistent lines; Newton from C alone converges slowly there: 8
    iterations on the pose lines of the thesis's articulated object), and only directions of
    rank 1 (parallel lines) go straight to the SVD. Each matrix stops on its own: results do
    not depend on the batch.
    """
    C = as_array("C", C, (3, 3), finite=False)
    if M is not None:
        M = as_array("M", M, (3, 3), finite=False)
    shape = C.shape
    C = C.reshape(-1, 3, 3)  # one batch axis (the leading ones flattened)
    scale = np.sqrt(np.sum(C * C, axis=(-1, -2)) / 3.0)
    Cn = C / np.where(scale > 0, scale, 1.0)[..., None, None]
    X0 = Cn
    newton = np.ones(C.shape[:-2], bool)  # the matrices given to Newton's method
    gtol = GRADIENT_TOLERANCE  # |g| accepted at the maximum, per matrix for the planar starts
    if M is not None:
        M = np.broadcast_to(M, shape).reshape(-1, 3, 3)
        cofM, detM = sym_adjugate3(M)
        good = detM > 1e-9 * np.maximum(np.sum(M * M, axis=(-1, -2)), 1e-300) ** 1.5
        newton = good
        if np.all(good):
            # C M⁻¹ = C adj(M) / det M, and det M > 0: the positive factor does not change the frame
            X0 = Cn @ cofM
        elif not np.any(good):  # every M singular (e.g. two pose lines): no indexing
            X0, newton, gtol = _planar_start(Cn, M, cofM, scale)
        else:
            X0 = np.where(good[..., None, None], Cn @ cofM, Cn)
            newton = good.copy()
            planar = ~good
            gtol = np.full(good.shape, GRADIENT_TOLERANCE)
            X0[planar], newton[planar], gtol[planar] = _planar_start(Cn[planar], M[planar], cofM[planar], scale[planar])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X, finite = _orthonormalize(X0)
        if not np.all(finite):
            X[~finite] = np.eye(3)
        A, g = _gradient(X, Cn)
        gnorm = _norm(g)
        done = gnorm < gtol
        for _ in range(iterations):
            todo = ~done & newton
            if not np.any(todo):
                break
            # only the matrices not yet converged (each matrix's numbers do not depend on the others)
            idx = np.flatnonzero(todo)
            Ai = A[idx]
            H = (Ai[..., 0, 0] + Ai[..., 1, 1] + Ai[..., 2, 2])[..., None, None] * np.eye(3) - 0.5 * (Ai + np.swapaxes(Ai, -1, -2))
            delta = solve_sym3(H, g[idx])
            if not np.isscalar(gtol):
                # a planar start below the regular tolerance whose Newton step (its distance to the
                # maximum) is below it too: converged (only a tighter per-matrix gtol kept it here)
                at_max = (gnorm[idx] < GRADIENT_TOLERANCE) & (_norm(delta) < GRADIENT_TOLERANCE)
                if at_max.any():
                    done[idx[at_max]] = True
                    idx, delta = idx[~at_max], delta[~at_max]
                    if idx.size == 0:
                        continue
            Xi = X[idx] @ so3.exp(delta)
            Ai, gi = _gradient(Xi, Cn[idx])
            X[idx], A[idx], g[idx], gnorm[idx] = Xi, Ai, gi, _norm(gi)
            done[idx] = gnorm[idx] < (gtol if np.isscalar(gtol) else gtol[idx])
        # a maximum: stationary, H positive definite
        ok = newton & done & _hessian_positive(A)
    if not np.all(ok):
        bad = ~ok
        U, _, Vt = np.linalg.svd(C[bad])
        d = np.sign(_det3(U) * _det3(Vt))
        d = np.where(d == 0, 1.0, d)
        D = np.ones(U.shape[:-2] + (3,))
        D[..., 2] = d
        X[bad] = (U * D[..., None, :]) @ Vt
    return X.reshape(shape)


def _gradient(X, Cn):
    """``A = Xᵀ Cn`` and the gradient ``g = vee(A − Aᵀ)`` (without the ½) of ``tr(Xᵀ Cn)`` for
    ``X ← X exp([δ]×)``, for ``(m, 3, 3)`` frames."""
    A = np.swapaxes(X, -1, -2) @ Cn
    g = np.empty(A.shape[:-1])
    np.subtract(A[..., 2, 1], A[..., 1, 2], out=g[..., 0])
    np.subtract(A[..., 0, 2], A[..., 2, 0], out=g[..., 1])
    np.subtract(A[..., 1, 0], A[..., 0, 1], out=g[..., 2])
    return A, g


class _SharedReference:
    """The sums of :func:`estimate` that are linear in the current lines, as matrix products
    over the whole batch when every run has the same reference lines ``v_ref, w_ref (n, 3)``
    (the servo case: the reference is the target). Each sum is a row of the batch times a
    constant matrix, so one BLAS product (:func:`~stereovs.geometry.vec.rows_times`) computes it
    for all runs, with the same bits for a run alone or inside a batch:

    * ``C = Σ w v_ref v_curᵀ``: row ``w v_cur`` (3n) times ``G_C[3k + j, 3i + j] = v_ref[k, i]``;
    * ``A = Σ w (I − v_ref v_refᵀ)``: row ``w`` (n) times ``G_A[k] = vec(I − v_ref[k] v_ref[k]ᵀ)``;
    * ``b = Σ w v_ref × (w_ref − R w_cur) = Σ w (v_ref × w_ref) − Σ [v_ref]× (w R w_cur)``: rows
      ``w`` times ``v_ref × w_ref`` and ``w R w_cur`` (3n) times ``G_b[3k + j, i] = [v_ref[k]]×[i, j]``.

    With unit weights (every line counts once, the servo loop with every line valid) ``A``,
    its adjugate and determinant, the reference's direction spread and the first sum of ``b``
    are the same for every run: they are computed once here, by the same functions on one
    row, which give a run the same bits alone or inside a batch (``unit_*``).
    """

    def __init__(self, v_ref, w_ref):
        n = v_ref.shape[0]
        eye = np.eye(3)
        self.n = n
        self.G_C = np.einsum("ki,jl->kjil", v_ref, eye).reshape(3 * n, 9)
        self.G_A = (eye[None] - v_ref[:, :, None] * v_ref[:, None, :]).reshape(n, 9)
        self.c0 = _cross(v_ref, w_ref)
        self.G_b = np.swapaxes(so3.skew(v_ref), -1, -2).reshape(3 * n, 3)
        ones = np.ones((1, n))
        A1 = self.A(ones)
        self.unit_A = A1
        self.unit_spread_ref = _spread(np.sum(ones, axis=-1)[..., None, None] * eye - A1)
        self.unit_adj, self.unit_det = sym_adjugate3(A1)
        self.unit_c = rows_times(ones, self.c0)

    def C(self, wv_cur):
        lead = wv_cur.shape[:-2]
        return rows_times(wv_cur.reshape(lead + (3 * self.n,)), self.G_C).reshape(lead + (3, 3))

    def A(self, wts):
        return rows_times(wts, self.G_A).reshape(wts.shape[:-1] + (3, 3))

    def b(self, wts, wRw):
        lead = wRw.shape[:-2]
        return rows_times(wts, self.c0) - rows_times(wRw.reshape(lead + (3 * self.n,)), self.G_b)


@functools.lru_cache(maxsize=32)
def _shared_reference(v_bytes: bytes, w_bytes: bytes, n: int) -> _SharedReference:
    """The :class:`_SharedReference` of reference lines given by value (a servo loop asks for
    the same target at every iteration)."""
    v = np.frombuffer(v_bytes, dtype=float).reshape(n, 3)
    w = np.frombuffer(w_bytes, dtype=float).reshape(n, 3)
    return _SharedReference(v, w)


def estimate(v_ref, w_ref, v_cur, w_cur, weights=None, sign_rule: bool = True, residuals: bool = True,
             checked: bool = True) -> PoseEstimate:
    """Batched pose from lines with a validity mask (never raises on degenerate geometry).

    ``weights (..., n)`` (optional, ≥ 0) weight each line in both least-squares problems;
    a zero weight removes a line (e.g. a line that was not reconstructed).
    ``sign_rule`` applies ``v_refᵀ v_cur > 0`` (§3.1.2); switch it off for oriented lines.
    ``residuals=False`` skips the residual RMS (returned as NaN), for servo loops.
    ``checked=False`` skips the input checks (shapes, finite values, weights ≥ 0): for a
    servo loop that hands finite float arrays ``(n, 3)`` or ``(B, n, 3)`` and weights of the
    lines' shape ``(B, n)``, every iteration.
    """
    if checked:
        v_ref, w_ref, v_cur, w_cur = _prepare(v_ref, w_ref, v_cur, w_cur)
    if sign_rule:
        s = np.where(_dot(v_ref, v_cur) < 0, -1.0, 1.0)[..., None]
        v_cur = v_cur * s
        w_cur = w_cur * s
    if weights is None:
        wts = np.ones(np.broadcast_shapes(v_ref.shape, v_cur.shape)[:-1])
    elif not checked:
        wts = weights
    else:
        wts = np.asarray(weights, dtype=float)
        if np.any(~np.isfinite(wts)) or np.any(wts < 0):
            raise PoseError("pose from lines: weights must be finite and ≥ 0")
        wts = np.broadcast_to(wts, np.broadcast_shapes(v_ref.shape, v_cur.shape)[:-1])
    wv = wts[..., None]
    shared = v_ref.ndim == 2 and w_ref.ndim == 2 and v_cur.ndim > 2  # one reference for a batch
    ref = _shared_reference(v_ref.tobytes(), w_ref.tobytes(), v_ref.shape[0]) if shared else None
    if shared and weights is None:
        return _estimate_unit(ref, v_ref, w_ref, v_cur, w_cur, residuals)
    # Rotation (Umeyama): maximise tr(Rᵀ C), C = Σ w v_ref v_curᵀ
    wv_cur = wv * v_cur
    C = ref.C(wv_cur) if shared else np.swapaxes(wv * v_ref, -1, -2) @ v_cur
    M = np.swapaxes(wv_cur, -1, -2) @ v_cur
    R = umeyama_rotation(C, M)
    # Translation: (Σ w (I − v vᵀ)) t = Σ w v_ref × (w_ref − R w_cur)
    Rw = w_cur @ np.swapaxes(R, -1, -2)
    if shared:
        A, b = ref.A(wts), ref.b(wts, wv * Rw)
    else:
        A = np.sum(wts, axis=-1)[..., None, None] * np.eye(3) - np.swapaxes(wv * v_ref, -1, -2) @ v_ref
        b = np.sum(wv * _cross(v_ref, w_ref - Rw), axis=-2)
    # the translation is solved with the reference directions: they must not be parallel either
    # (their M_ref = Σ w v_ref v_refᵀ = (Σ w) I − A)
    M_ref = np.sum(wts, axis=-1)[..., None, None] * np.eye(3) - A
    spread = np.minimum(_spread(M), _spread(M_ref))
    valid = spread > MIN_DIRECTION_SPREAD
    if np.all(valid):  # nothing to replace (np.where would copy the same values)
        t = solve_sym3(A, b)
    else:
        A_safe = np.where(valid[..., None, None], A, np.eye(3))
        t = solve_sym3(A_safe, b)
        t = np.where(valid[..., None], t, 0.0)
        R = np.where(valid[..., None, None], R, np.eye(3))
    res = _residual_rms(v_ref, w_ref, v_cur, w_cur, R, t, Rw, valid) if residuals else np.full(valid.shape, np.nan)
    return PoseEstimate(R, t, valid, spread, res)


def _estimate_unit(ref: _SharedReference, v_ref, w_ref, v_cur, w_cur, residuals: bool) -> PoseEstimate:
    """:func:`estimate` with one reference for the batch and unit weights: the same operations
    on the same numbers (a weight of 1 multiplies exactly), with the sums that do not depend
    on the current lines taken from ``ref``."""
    lead = v_cur.shape[:-2]
    C = ref.C(v_cur)
    M = np.swapaxes(v_cur, -1, -2) @ v_cur
    R = umeyama_rotation(C, M)
    Rw = w_cur @ np.swapaxes(R, -1, -2)
    b = ref.unit_c - rows_times(Rw.reshape(lead + (3 * ref.n,)), ref.G_b)
    spread = np.minimum(_spread(M), ref.unit_spread_ref)
    valid = spread > MIN_DIRECTION_SPREAD
    if valid.all():
        t = solve_adjugate3(ref.unit_adj, ref.unit_det, b)
    else:
        A_safe = np.where(valid[..., None, None], ref.unit_A, np.eye(3))
        t = solve_sym3(A_safe, b)
        t = np.where(valid[..., None], t, 0.0)
        R = np.where(valid[..., None, None], R, np.eye(3))
    res = _residual_rms(v_ref, w_ref, v_cur, w_cur, R, t, Rw, valid) if residuals else np.full(valid.shape, np.nan)
    return PoseEstimate(R, t, valid, spread, res)


def _residual_rms(v_ref, w_ref, v_cur, w_cur, R, t, Rw, valid) -> np.ndarray:
    """RMS line residual of the pose ``(R, t)``: the current lines moved into the reference
    frame against the reference ones (``Rw = w_cur Rᵀ`` already computed; invalid problems use
    the identity, as their ``R`` and ``t`` do)."""
    Rv = v_cur @ np.swapaxes(R, -1, -2)
    Rw = np.where(valid[..., None, None], Rw, w_cur)
    rv = v_ref - Rv
    rw = w_ref - Rw - _cross(t[..., None, :], Rv)
    return np.sqrt(np.mean(_dot(rv, rv) + _dot(rw, rw), axis=-1) / 2.0)


def _spread(M) -> np.ndarray:
    """``2 √c₂ / tr M`` of ``M = Σ w v vᵀ (..., 3, 3)``: 0 for parallel directions."""
    tr = M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2]
    c2 = 0.5 * (tr * tr - np.sum(M * M, axis=(-1, -2)))  # second invariant of M (M symmetric)
    return 2.0 * np.sqrt(np.clip(c2, 0.0, None)) / np.maximum(tr, 1e-300)


def residual_jacobian(v_ref, w_ref, v_cur, w_cur, R, t) -> tuple[np.ndarray, np.ndarray]:
    """Plücker residuals ``r = (v_ref − R v, w_ref − R w − t × R v)`` ``(..., n, 6)`` of the pose
    ``(R, t)`` (eq. 3.3–3.4) and their Jacobian ``(..., n, 6, 6)`` with respect to
    ``(δθ, δt)`` for ``R ← exp(δθ) R``, ``t ← t + δt``."""
    v_ref, w_ref, v_cur, w_cur = _prepare(v_ref, w_ref, v_cur, w_cur)
    R = as_array("R", R, (3, 3), finite=False)
    t = as_array("t", t, (3,), finite=False)
    Rv = v_cur @ np.swapaxes(R, -1, -2)
    Rw = w_cur @ np.swapaxes(R, -1, -2)
    r = np.concatenate([v_ref - Rv, w_ref - Rw - _cross(t[..., None, :], Rv)], axis=-1)
    S_v, S_w, S_t = so3.skew(Rv), so3.skew(Rw), so3.skew(t)[..., None, :, :]
    zero = np.zeros(S_v.shape)
    J = np.concatenate([np.concatenate([S_v, zero], axis=-1),
                        np.concatenate([S_w + S_t @ S_v, S_v], axis=-1)], axis=-2)
    return r, J


def refine(v_ref, w_ref, v_cur, w_cur, R, t, weights=None, iterations: int = 8):
    """Gauss-Newton on all six Plücker residuals ``v_ref − R v``, ``w_ref − R w − t × R v``
    (eq. 3.3–3.4) from ``(R, t)``; the lines' signs must already agree. Returns ``(R, t,
    conditioning)`` with ``conditioning = σ_min/σ_max`` of the stacked Jacobian ``J``
    (0 when the pose is not determined, e.g. a translation along parallel lines).

    With nearly parallel lines the direction fit leaves the rotation about their common
    direction — and so the translation along it — poorly determined; the moments fix both.
    Perturbation ``R ← exp(δθ) R``, ``t ← t + δt``: ``∂r_v/∂δθ = [Rv]×``,
    ``∂r_w/∂δθ = [Rw]× + [t]× [Rv]×``, ``∂r_w/∂δt = [Rv]×``.
    """
    v_ref, w_ref, v_cur, w_cur = _prepare(v_ref, w_ref, v_cur, w_cur)
    R = as_array("R", R, (3, 3))
    t = as_array("t", t, (3,))
    shape = np.broadcast_shapes(v_ref.shape, w_ref.shape, v_cur.shape, w_cur.shape)
    sw = np.ones(shape[:-1]) if weights is None else np.broadcast_to(np.asarray(weights, float), shape[:-1])
    sw = np.sqrt(sw)[..., None, None]
    R, t = np.array(R, float), np.array(t, float)
    cond = np.zeros(shape[:-2])
    n = shape[-2]
    for it in range(iterations + 1):
        r, J = residual_jacobian(v_ref, w_ref, v_cur, w_cur, R, t)
        # least squares on the stacked (6n × 6) system by SVD, not the normal equations: the
        # translation along nearly parallel lines is fixed only at second order (σ_min ~ 1e-8)
        Js = (J * sw).reshape(shape[:-2] + (6 * n, 6))
        rs = (r[..., None] * sw).reshape(shape[:-2] + (6 * n,))
        U, S, Vt = np.linalg.svd(Js, full_matrices=False)
        cond = S[..., -1] / np.maximum(S[..., 0], 1e-300)
        if it == iterations:
            break
        ok = cond > 1e-14
        coef = np.einsum("...ki,...k->...i", U, rs) / np.where(S > 0, S, 1.0)
        delta = -np.einsum("...ij,...i->...j", Vt, np.where(S > 0, coef, 0.0))
        delta = np.where(ok[..., None], delta, 0.0)
        R = so3.exp(delta[..., :3]) @ R
        t = t + delta[..., 3:]
    return R, t, cond


def from_lines(v_ref, w_ref, v_cur, w_cur, weights=None, sign_rule: bool = True):
    """``(R, t) = T_ref_cur`` such that ``v_ref = R v_cur`` and ``w_ref = R w_cur + t × R v_cur``.

    Raises :class:`~stereovs.errors.PoseError` if fewer than two non-parallel lines are given
    — in the reference or the current lines, in any batch element — or, for nearly parallel
    lines (spread below :data:`NEAR_PARALLEL_SPREAD`, refined by :func:`refine` on the
    moments), if the pose stays undetermined (conditioning ≤ :data:`MIN_POSE_CONDITIONING`).
    See :func:`estimate` for the batched form with a mask.
    """
    est = estimate(v_ref, w_ref, v_cur, w_cur, weights, sign_rule)
    if not np.all(est.valid):
        nbad = int(np.count_nonzero(~np.asarray(est.valid)))
        raise PoseError(
            f"pose from lines: {nbad} problem(s) with fewer than two non-parallel lines "
            f"(direction spread {np.min(est.spread):.3g} ≤ {MIN_DIRECTION_SPREAD}, reference or current lines); "
            "rotation and translation need two lines that are not parallel"
        )
    R, t = est.R, est.t
    near = np.asarray(est.spread) < NEAR_PARALLEL_SPREAD
    if np.any(near):
        v_ref, w_ref, v_cur, w_cur = _prepare(v_ref, w_ref, v_cur, w_cur)
        if sign_rule:
            s = np.where(_dot(v_ref, v_cur) < 0, -1.0, 1.0)[..., None]
            v_cur, w_cur = v_cur * s, w_cur * s
        R2, t2, cond = refine(v_ref, w_ref, v_cur, w_cur, R, t, weights)
        if np.any(near & (cond <= MIN_POSE_CONDITIONING)):
            raise PoseError(
                f"pose from lines: the lines are nearly parallel (direction spread {np.min(est.spread):.3g}) and the "
                f"pose is not determined by their moments either (conditioning {np.min(cond):.3g} ≤ {MIN_POSE_CONDITIONING:g})"
            )
        R = np.where(near[..., None, None], R2, R)
        t = np.where(near[..., None], t2, t)
    return R, t
