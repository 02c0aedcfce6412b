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
from stereovs.geometry.vec import solve_adjugate3, solve_sym3, sym_adjugate3, sym_cofactors3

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


def _hessian_positive(A) -> np.ndarray:
    """``H = tr(A) I − sym(A) ≻ 0`` for matrices ``A (..., 3, 3)`` (:func:`_hessian_positive_parts`)."""
    return _hessian_positive_parts(*(A[..., i, j] for i in range(3) for j in range(3)))


def _hessian_positive_parts(a00, a01, a02, a10, a11, a12, a20, a21, a22) -> np.ndarray:
    """``H = tr(A) I − sym(A) ≻ 0`` by Sylvester's criterion (leading minors > 1e-6), written
    out, from the nine entries of ``A`` (arrays)."""
    tr = a00 + a11 + a22
    h00, h11, h22 = tr - a00, tr - a11, tr - a22
    h01 = -0.5 * (a01 + a10)
    h02 = -0.5 * (a02 + a20)
    h12 = -0.5 * (a12 + a21)
    m2 = h00 * h11 - h01 * h01
    det = h00 * (h11 * h22 - h12 * h12) - h01 * (h01 * h22 - h12 * h02) + h02 * (h01 * h12 - h11 * h02)
    return (h00 > 1e-6) & (m2 > 1e-6) & (det > 1e-6)


def _sym_adjugate_parts(m00, m01, m02, m11, m12, m22):
    """The six cofactors ``(c00, c01, c02, c11, c12, c22)`` and the determinant of symmetric
    3×3 matrices given by their upper triangle (arrays ``(m,)``;
    :func:`~stereovs.geometry.vec.sym_cofactors3`), and whether the matrix is regular: ``det``
    above ``1e-9 |M|³`` (``|M|`` the Frobenius norm)."""
    cof, det = sym_cofactors3(m00, m01, m02, m11, m12, m22)
    frob2 = m00 * m00 + m11 * m11 + m22 * m22 + 2.0 * (m01 * m01 + m02 * m02 + m12 * m12)
    regular = det > 1e-9 * np.maximum(frob2, 1e-300) ** 1.5
    return cof, det, regular


def _rows_times_sym(r, c):
    """Rows ``r = (r0, r1, r2)`` of a matrix times the symmetric matrix of cofactors
    ``c = (c00, c01, c02, c11, c12, c22)``: the row ``(r c)``, by components."""
    c00, c01, c02, c11, c12, c22 = c
    return (r[0] * c00 + r[1] * c01 + r[2] * c02,
            r[0] * c01 + r[1] * c11 + r[2] * c12,
            r[0] * c02 + r[1] * c12 + r[2] * c22)


def _cross_parts(a, b):
    """Cross product of two vectors given as component triples of arrays."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _regular_start(cn, adj):
    """The first two rows of ``Cn adj(M)`` (the start ``C M⁻¹`` up to the factor ``det M > 0``)."""
    return _rows_times_sym(cn[0], adj), _rows_times_sym(cn[1], adj)


def _planar_start(cn, m, adj, scale):
    """The first two rows of the start of :func:`umeyama_rotation` for a singular ``M`` (two
    lines, or all directions in one plane), whether it is usable, and the gradient tolerance of
    each matrix; ``cn`` the rows of ``Cn = C/s``, ``m`` and ``adj`` the upper triangles of
    ``M`` and of its adjugate, ``scale`` the scale ``s`` of C (arrays ``(m,)``).

    ``cof(X) = det(X) X⁻ᵀ`` is multiplicative and ``cof R = R`` for a rotation, so for consistent
    lines, ``C = R M``, also ``cof C = R cof M``; with ``Cn = C/s`` and ``Mn = M/s``,
    ``Cn + cof Cn = R (Mn + cof Mn)``. For ``M`` of rank 2 with unit plane normal ``n`` and
    eigenvalues ``λ₁, λ₂, 0``, ``cof M = λ₁λ₂ n nᵀ``: the added term is the plane's normal matched
    on both sides, with the sign that keeps ``det > 0`` (``cof C`` has the factor
    ``det U det V`` of the SVD ``C = U Σ Vᵀ``), and ``M' = Mn + cof Mn`` is invertible. So
    ``(Cn + cof Cn) adj(M')`` is ``det(M') R`` for consistent lines, the start ``C M⁻¹`` of a
    regular ``M``. Usable where ``M'`` passes the regularity test of ``M`` (rank 2; parallel
    directions, rank 1, do not). ``cof M = adj M`` (symmetric), ``cof Mn = cof M / s²``; the
    rows of ``cof Cn`` are ``cn₁ × cn₂``, ``cn₂ × cn₀``, ``cn₀ × cn₁``. Only the first two rows of
    the start are formed: Gram–Schmidt reads no others.

    The tolerance: at the maximum the Hessian's smallest eigenvalue is ``σ₂`` of ``Cn``
    (``σ₃ = 0``), small for nearly parallel lines, and the distance to the maximum is about
    ``|g|/σ₂``; so ``GRADIENT_TOLERANCE · min(1, σ₂)`` with the lower bound
    ``σ₂ ≥ |cof Cn| / √3`` (``|cof Cn| = σ₁σ₂``, ``σ₁ ≤ |Cn| = √3``). A matrix whose gradient is
    below ``GRADIENT_TOLERANCE`` but not below its own tolerance is also accepted when its Newton
    step ``|H⁻¹ g|`` (the distance to the maximum) is below ``GRADIENT_TOLERANCE``.
    """
    s = np.where(scale > 0, scale, 1.0)
    s2 = s * s
    mp = tuple(mi / s + ci / s2 for mi, ci in zip(m, adj))  # Mn + cof Mn (upper triangle)
    adj_p, _, usable = _sym_adjugate_parts(*mp)
    k0, k1, k2 = _cross_parts(cn[1], cn[2]), _cross_parts(cn[2], cn[0]), _cross_parts(cn[0], cn[1])
    top0 = tuple(x + y for x, y in zip(cn[0], k0))
    top1 = tuple(x + y for x, y in zip(cn[1], k1))
    sq = sum(x * x for k in (k0, k1, k2) for x in k)
    sigma2 = np.sqrt(sq / 3.0)
    return (_rows_times_sym(top0, adj_p), _rows_times_sym(top1, adj_p)), usable, GRADIENT_TOLERANCE * np.minimum(sigma2, 1.0)


def _gram_schmidt(x0, x1):
    """Rows ``(r0, r1, r2)`` of the frame from the first two rows ``x0, x1`` of a start by
    Gram–Schmidt (``r2 = r0 × r1``; a start, not the answer), and whether it is finite."""
    n0 = np.sqrt(x0[0] * x0[0] + x0[1] * x0[1] + x0[2] * x0[2])
    r0 = tuple(x / n0 for x in x0)
    d = x1[0] * r0[0] + x1[1] * r0[1] + x1[2] * r0[2]
    y = tuple(x - d * r for x, r in zip(x1, r0))
    n1 = np.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
    r1 = tuple(x / n1 for x in y)
    return (r0, r1, _cross_parts(r0, r1)), np.isfinite(n0 * n1) & (n0 > 0) & (n1 > 0)


def umeyama_rotation(C, M=None, iterations: int = 6) -> np.ndarray:
    """The rotation ``R`` maximising ``tr(Rᵀ C)`` for ``(..., 3, 3)`` matrices (Umeyama 1991).

    Fast path: Newton's method on SO(3). With ``A = Xᵀ C`` and ``X ← X exp([δ]×)``,
    ``tr(Rᵀ C) ≈ tr A + δ·g − ½ δᵀ H δ`` with ``g = vee(A − Aᵀ)`` and ``H = tr(A) I − sym(A)``,
    so ``δ = H⁻¹ g`` (quadratic convergence). It starts from ``C M⁻¹`` made orthonormal when
    ``M = Σ w v_cur v_curᵀ`` is given (exactly the rotation for consistent lines, since then
    ``C = R M``), else from C. A matrix is accepted when the optimality condition ``Aᵀ = A``
    holds to :data:`GRADIENT_TOLERANCE` with ``A`` positive definite in the sense ``H ≻ 0`` and ``tr A > 0``; the rest
    (nearly singular C, reflections, no convergence) go through the SVD with
    ``S = diag(1, 1, det U det V)``. When ``M`` is given but (nearly) singular — two lines, or
    all directions in one plane — ``C M⁻¹`` does not exist; Newton's method then starts from
    the same frame with the plane's normal added on both sides (:func:`_planar_start`, again
    the exact rotation for consistent lines; Newton from C alone converges slowly there: 8
    iterations on the pose lines of the thesis's articulated object), and only directions of
    rank 1 (parallel lines) go straight to the SVD. Each matrix stops on its own: results do
    not depend on the batch. The start, its Gram–Schmidt frame and the certificate are computed
    entry by entry on arrays ``(m,)`` (a batched 3×3 product costs about as much as 50 such
    operations); only the matrices Newton's method must still move are handled as ``(k, 3, 3)``.
    """
    C = as_array("C", C, (3, 3), finite=False)
    if M is not None:
        M = as_array("M", M, (3, 3), finite=False)
    shape = C.shape
    C = C.reshape(-1, 3, 3)  # one batch axis (the leading ones flattened)
    # start and certificate entry by entry on arrays (m,): no 3×3 products, no temporaries (m, 3, 3)
    c = [[C[:, i, j] for j in range(3)] for i in range(3)]
    scale = np.sqrt(sum(c[i][j] * c[i][j] for i in range(3) for j in range(3)) / 3.0)
    s = np.where(scale > 0, scale, 1.0)
    cn = [tuple(x / s for x in row) for row in c]  # rows of Cn = C / s
    newton = np.ones(C.shape[:1], bool)  # the matrices given to Newton's method
    gtol = GRADIENT_TOLERANCE  # |g| accepted at the maximum, per matrix for the planar starts
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if M is None:
            x0, x1 = cn[0], cn[1]
        else:
            M = np.broadcast_to(M, shape).reshape(-1, 3, 3)
            m = (M[:, 0, 0], M[:, 0, 1], M[:, 0, 2], M[:, 1, 1], M[:, 1, 2], M[:, 2, 2])
            adj, _, good = _sym_adjugate_parts(*m)
            newton = good
            if good.all():
                # C M⁻¹ = C adj(M) / det M, and det M > 0: the positive factor does not change the frame
                x0, x1 = _regular_start(cn, adj)
            elif not good.any():  # every M singular (e.g. two pose lines)
                (x0, x1), newton, gtol = _planar_start(cn, m, adj, scale)
            else:
                (p0, p1), usable, gp = _planar_start(cn, m, adj, scale)
                r0, r1 = _regular_start(cn, adj)
                x0 = tuple(np.where(good, a_, b_) for a_, b_ in zip(r0, p0))
                x1 = tuple(np.where(good, a_, b_) for a_, b_ in zip(r1, p1))
                newton = good | usable
                gtol = np.where(good, GRADIENT_TOLERANCE, gp)
        r, finite = _gram_schmidt(x0, x1)
        if not finite.all():
            eye = np.eye(3)
            r = tuple(tuple(np.where(finite, r[i][j], eye[i, j]) for j in range(3)) for i in range(3))
        # A = Xᵀ Cn, g = vee(A − Aᵀ) (without the ½)
        a = [[r[0][i] * cn[0][j] + r[1][i] * cn[1][j] + r[2][i] * cn[2][j] for j in range(3)] for i in range(3)]
        g0, g1, g2 = a[2][1] - a[1][2], a[0][2] - a[2][0], a[1][0] - a[0][1]
        gnorm = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        done = gnorm < gtol
        if not np.isscalar(gtol):
            # planar starts below the regular tolerance but not their own: converged when the
            # Newton step δ = H⁻¹ g (the distance to the maximum) is below the regular tolerance
            pending = ~done & newton & (gnorm < GRADIENT_TOLERANCE)
            if pending.any():
                tr = a[0][0] + a[1][1] + a[2][2]
                h = (tr - a[0][0], -0.5 * (a[0][1] + a[1][0]), -0.5 * (a[0][2] + a[2][0]),
                     tr - a[1][1], -0.5 * (a[1][2] + a[2][1]), tr - a[2][2])
                adj_h, det_h, _ = _sym_adjugate_parts(*h)
                step = _rows_times_sym((g0, g1, g2), adj_h)  # adj(H) g = det(H) δ
                small = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2]) < GRADIENT_TOLERANCE * np.abs(det_h)
                done |= pending & small
        X = np.empty(C.shape)
        for i in range(3):
            for j in range(3):
                X[:, i, j] = r[i][j]
        if (done | ~newton).all():
            # a maximum: stationary, H positive definite
            ok = newton & done & _hessian_positive_parts(*(a[i][j] for i in range(3) for j in range(3)))
        else:
            A = np.empty(C.shape)
            for i in range(3):
                for j in range(3):
                    A[:, i, j] = a[i][j]
            g = np.stack([g0, g1, g2], axis=-1)
            Cn = C / s[:, None, None]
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
                    # a planar start below the regular tolerance whose Newton step (its distance to
                    # the maximum) is below it too: converged (only its tighter gtol kept it here)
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
    M = _outer_sum(wv_cur, v_cur)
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
    M = _outer_sum(v_cur, v_cur)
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


def _outer_sum(a, v) -> np.ndarray:
    """``M = Σ_k a_k v_kᵀ`` ``(..., 3, 3)`` for ``a, v (..., n, 3)`` with ``a_k = w_k v_k`` (so M
    is symmetric): the upper triangle entry by entry over the lines, mirrored (no batched
    3×3 product; unit weights give the bits of ``a = v``). Above 8 lines, one batched product
    (mirrored the same way)."""
    if v.shape[-2] > 8:
        M = np.swapaxes(a, -1, -2) @ v
        iu = np.triu_indices(3, 1)
        M[..., iu[1], iu[0]] = M[..., iu[0], iu[1]]
        return M
    M = np.empty(np.broadcast_shapes(a.shape, v.shape)[:-2] + (3, 3))
    for i in range(3):
        for j in range(i, 3):
            x = a[..., 0, i] * v[..., 0, j]
            for k in range(1, v.shape[-2]):
                x += a[..., k, i] * v[..., k, j]
            M[..., i, j] = x
            if j != i:
                M[..., j, i] = x
    return M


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
    """``2 √c₂ / tr M`` of symmetric ``M = Σ w v vᵀ (..., 3, 3)``: 0 for parallel directions;
    ``c₂ = ½ (tr² M − tr M²)``, the second invariant, as the sum of the principal 2×2 minors
    (from the upper triangle)."""
    m00, m01, m02, m11, m12, m22 = M[..., 0, 0], M[..., 0, 1], M[..., 0, 2], M[..., 1, 1], M[..., 1, 2], M[..., 2, 2]
    tr = m00 + m11 + m22
    c2 = m00 * m11 + m00 * m22 + m11 * m22 - (m01 * m01 + m02 * m02 + m12 * m12)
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
