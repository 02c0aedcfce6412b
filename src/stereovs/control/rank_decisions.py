"""The laws' conditioning tests decided cheaply, with the same decisions as the decompositions.

Several laws stop a run as *singular* when a small matrix is (nearly) rank-deficient, a
decision today taken by numpy's batched SVD (``σ_min/σ_max ≤ tol``) or symmetric eigenvalue
routine (``λ_min ≤ rcond · max(λ_max, 1e-300)``). Only the decision is used, but the batched
decompositions cost more than the rest of the law. Here, by components over the batch, for a
symmetric 3×3 matrix ``G`` (the Gram matrix ``AᵀA`` for the SVD test, whose eigenvalues are
``σ²``; the matrix itself for the eigenvalue test):

* ``λ_max`` in closed form, the trigonometric solution of the characteristic cubic
  (O. K. Smith, "Eigenvalues of a symmetric 3 × 3 matrix", Comm. ACM 4(4), 1961): accurate to
  ``c ε`` relative, ``√ε`` (1.5·10⁻⁸) when the two largest eigenvalues (nearly) coincide. The
  closed-form ``λ_min`` is *not* used: it loses half the digits when the two smallest
  eigenvalues are close, which is the case of a nearly rank-1 matrix;
* ``λ_min ≤ t λ_max`` decided by Cholesky factorisations of ``G − t λ_max I`` at ``t`` just
  above and just below the threshold (:func:`_at_most`): positive definite above, the ratio
  exceeds the threshold; not positive definite below, it does not. Both verdicts are exact
  (the band, :data:`BAND_REL` relative and :data:`BAND_ABS` absolute on the ratio, is orders of
  magnitude wider than the errors of ``λ_max`` and of the factorisation);
* the few runs inside the band, or with a non-finite or (nearly) zero ``λ_max``, are decided
  by the original decomposition on that subset (numpy decomposes each matrix of a batch
  alone, so the subset gives the bits of the full batch); an exactly zero matrix is singular
  by both rules.

``tests/control/test_rank_decisions.py`` checks ``λ_max`` against ``numpy.linalg.eigvalsh``
and the decisions against the SVD and eigenvalue rules on batches straddling the thresholds.
"""

from __future__ import annotations

import numpy as np

#: relative half-width of the band around the threshold (on the eigenvalue ratio) decided exactly
BAND_REL = 1e-5
#: absolute half-width of that band (eigenvalue ratio; ~4.5·10⁴ ε)
BAND_ABS = 1e-11
#: a largest eigenvalue at or below this (or not finite) is decided exactly
TINY = 1e-200


def sym3_eig_extremes(a00, a01, a02, a11, a12, a22):
    """``(λ_min, λ_max)`` of symmetric 3×3 matrices given by their upper triangle (arrays of one
    shape), in closed form (Smith 1961). Not finite where an entry is not finite."""
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(p > 0, 1.0 / p, 0.0)
        # det(B) / 2, B = (A − qI) / p
        c00, c01, c02 = b00 * inv, a01 * inv, a02 * inv
        c11, c12, c22 = b11 * inv, a12 * inv, b22 * inv
        det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02)
        phi = np.arccos(np.clip(0.5 * det, -1.0, 1.0)) / 3.0
    lmax = q + 2.0 * p * np.cos(phi)
    lmin = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return lmin, lmax


def gram3(A):
    """Upper triangle ``(g00, g01, g02, g11, g12, g22)`` of ``AᵀA`` for ``A (B, p, 3)``, by components."""
    c0, c1, c2 = A[..., 0], A[..., 1], A[..., 2]
    return (np.sum(c0 * c0, axis=-1), np.sum(c0 * c1, axis=-1), np.sum(c0 * c2, axis=-1),
            np.sum(c1 * c1, axis=-1), np.sum(c1 * c2, axis=-1), np.sum(c2 * c2, axis=-1))


def _cholesky_pd(a00, a01, a02, a11, a12, a22):
    """``(pd, not_pd)`` of symmetric 3×3 matrices by the pivots of their Cholesky factorisation
    (``LDLᵀ`` written out); both False where a pivot is not a number (then undecided)."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        p1 = a00 > 0
        s1 = np.where(p1, a00, 1.0)
        l10, l20 = a01 / s1, a02 / s1
        d2 = a11 - l10 * a01
        p2 = p1 & (d2 > 0)
        r21 = a12 - l20 * a01
        d3 = a22 - l20 * a02 - r21 * (r21 / np.where(p2, d2, 1.0))
        pd = p2 & (d3 > 0)
        not_pd = (a00 <= 0) | (p1 & (d2 <= 0)) | (p2 & (d3 <= 0))
    return pd, not_pd


def _at_most(g, threshold: float):
    """``(decision, uncertain)`` of ``λ_min ≤ threshold · λ_max`` for the symmetric matrices
    of upper triangle ``g``, with margins: with ``λ_max`` from the closed form (accurate to
    ``√ε`` relative at worst), the matrix ``G − t λ_max I`` is positive definite for
    ``t = threshold (1 + BAND_REL) + BAND_ABS`` (then ``λ_min > threshold · λ_max``: False) or not
    for ``t = threshold (1 − BAND_REL) − BAND_ABS`` (then True). A Cholesky factorisation in
    floating point decides positive definiteness unless ``|λ_min|`` is within about
    ``20 n^1.5 ε ‖G‖`` (≈ 1.2·10⁻¹⁴ ‖G‖) of zero (Demmel, *Applied Numerical Linear Algebra*,
    §2.7), far inside :data:`BAND_ABS`, so both verdicts are exact; the rest is uncertain."""
    a00, a01, a02, a11, a12, a22 = g
    _, lmax = sym3_eig_extremes(a00, a01, a02, a11, a12, a22)
    ok = np.isfinite(lmax) & (lmax > TINY)
    for a in g:
        ok &= np.isfinite(a)
    hi = (threshold * (1.0 + BAND_REL) + BAND_ABS) * np.where(ok, lmax, 0.0)
    lo = (threshold * (1.0 - BAND_REL) - BAND_ABS) * np.where(ok, lmax, 0.0)
    above, _ = _cholesky_pd(a00 - hi, a01, a02, a11 - hi, a12, a22 - hi)
    _, below = _cholesky_pd(a00 - lo, a01, a02, a11 - lo, a12, a22 - lo)
    return below, ~ok | (above == below)


def _zero(*entries):
    """Where every entry is exactly 0: a zero matrix, singular by both rules (its decomposition
    gives exact zeros: σ_min/σ_max = 0/0 counts as 0, and λ_min = 0 ≤ rcond · 1e-300)."""
    z = entries[0] == 0
    for e in entries[1:]:
        z = z & (e == 0)
    return z


def rank_ratio_at_most(A, tol: float, exact) -> np.ndarray:
    """``exact(A) <= tol`` for ``A (B, p, 3)``, where ``exact`` is the SVD rule ``σ_min/σ_max``
    (0 where not finite) — e.g. :func:`stereovs.features.svs_state.rank_ratio` — decided by
    the eigenvalues of ``AᵀA`` (``σ² = λ``) away from the threshold and by ``exact`` on the runs
    near it. ``A`` of other shapes goes to ``exact`` whole."""
    A = np.asarray(A, float)
    if A.ndim != 3 or A.shape[-1] != 3 or A.shape[-2] < 3 or not (0.0 < tol < 1.0):
        return exact(A) <= tol
    with np.errstate(invalid="ignore", over="ignore"):
        g = gram3(A)
    zero = ~np.any(A != 0, axis=(1, 2))  # A itself zero (a Gram matrix may underflow to zero)
    return gram_ratio_at_most(g, zero, tol, lambda idx: exact(A[idx]) <= tol)


def gram_ratio_at_most(g, zero, tol: float, exact_at, prefilter: bool = True, ratio=None) -> np.ndarray:
    """The SVD rule ``σ_min/σ_max ≤ tol`` of matrices ``A`` given by the upper triangle ``g`` of
    ``AᵀA`` (however computed: only the decision depends on it) and ``zero (B,)``, where ``A`` is
    exactly zero; ``exact_at(idx)`` gives the exact decisions of the runs ``idx`` near the threshold.

    Most runs are far above the threshold: where the certified lower bound
    :func:`stereovs.control.lsq_small.ratio_lower3` of ``σ_min/σ_max`` (one ``L D Lᵀ`` factorisation)
    is at least :data:`SURE_FACTOR` ``· tol`` the answer is False without the eigenvalue test (see
    :func:`_surely_above`; ``ratio``: that bound when already computed, e.g. with the factors of a
    solve)."""
    sure = _surely_above(g, tol, ratio) if prefilter else None
    if sure is not None:
        if sure.all():
            return np.zeros(sure.shape, bool)
        zero = np.asarray(zero, bool) & ~sure
        out = zero.copy()  # a zero matrix is singular by both rules
        rest = np.flatnonzero(~sure & ~zero)
        if rest.size == 0:
            return out
        out[rest] = gram_ratio_at_most(tuple(e[rest] for e in g), zero[rest], tol,
                                       lambda idx: exact_at(rest[idx]), prefilter=False)
        return out
    out, uncertain = _at_most(g, tol * tol)
    out |= zero
    uncertain &= ~zero
    if uncertain.any():
        idx = np.flatnonzero(uncertain)
        out[idx] = exact_at(idx)
    return out


def matrix_ratio_at_most(A, tol: float, exact_at, g=None, ratio=None) -> np.ndarray:
    """:func:`gram_ratio_at_most` of the matrices ``A (B, p, 3)`` themselves: their Gram upper
    triangle ``g`` (computed here unless given, with ``ratio`` its certified bound), and ``zero``
    checked on ``A`` among the runs whose squares sum to 0 (they may underflow)."""
    if g is None:
        with np.errstate(invalid="ignore", over="ignore"):
            g = gram3(A)
        ratio = None
    zero = (g[0] + g[3] + g[5]) == 0
    if zero.any():
        i = np.flatnonzero(zero)
        zero[i] = ~np.any(A[i] != 0, axis=(1, 2))
    return gram_ratio_at_most(g, zero, tol, exact_at, ratio=ratio)


#: a certified lower bound of the ratio at least this × the threshold decides "above" at once
SURE_FACTOR = 2.0
#: smallest threshold (on σ_min/σ_max) for which that shortcut is used
SURE_MIN_TOL = 1e-6


def _surely_above(g, tol: float, ratio=None):
    """``(B,)`` where ``σ_min/σ_max ≥ ρ_lo ≥ SURE_FACTOR · tol`` for the Gram matrix of upper triangle
    ``g`` (None when ``tol < SURE_MIN_TOL``). ``ρ_lo`` (:func:`stereovs.control.lsq_small.ratio_lower3`)
    is computed from a backward-stable factorisation, so it bounds the ratio of a matrix within
    ``c ε ‖G‖`` of ``G`` (``c`` ≲ 100 with the rounding of ``G`` itself): the true ratio is at least
    ``√(ρ_lo² − 2c ε)`` ≥ 1.97 tol for ``tol ≥ 10⁻⁶``, and the SVD's computed ratio (accurate to a few
    ``ε``) is above ``tol`` as well. NaN bounds (non-finite or not positive definite) are not sure.
    ``ratio``: ``ρ_lo`` of ``g`` when already computed."""
    if not (tol >= SURE_MIN_TOL):
        return None
    if ratio is None:
        from stereovs.control.lsq_small import ratio_lower3

        with np.errstate(invalid="ignore", over="ignore"):
            ratio = ratio_lower3(g)
    with np.errstate(invalid="ignore"):
        return ratio >= SURE_FACTOR * tol


def eigvalsh_singular(M, rcond: float) -> np.ndarray:
    """``λ_min ≤ rcond · max(λ_max, 1e-300)`` of symmetric ``M (B, 3, 3)`` with numpy's
    ``eigvalsh`` eigenvalues, decided by the closed form away from the threshold and by
    ``eigvalsh`` on the runs near it (and wherever ``λ_max`` is not well above zero)."""
    M = np.asarray(M, float)
    with np.errstate(invalid="ignore", over="ignore"):
        # the lower triangle, which eigvalsh reads (UPLO='L')
        low = (M[:, 0, 0], M[:, 1, 0], M[:, 2, 0], M[:, 1, 1], M[:, 2, 1], M[:, 2, 2])
    return eigvalsh_singular_sym3(low, rcond, lambda idx: M[idx])


def eigvalsh_singular_sym3(low, rcond: float, matrices, ratio=None) -> np.ndarray:
    """:func:`eigvalsh_singular` of the symmetric matrices given by their lower triangle
    ``low = (m00, m10, m20, m11, m21, m22)`` (arrays ``(B,)``); ``matrices(idx)`` returns those
    matrices ``(idx.size, 3, 3)`` for the decisions left to ``eigvalsh``, and ``ratio`` is
    :func:`stereovs.control.lsq_small.ratio_lower3` of ``low`` when already computed (e.g. with the
    factors of a solve). The same decisions."""
    # λ_min/λ_max of M is (σ_min/σ_max)² of any factor of M = FᵀF: surely above rcond where
    # the bound of _surely_above for √rcond holds (positive definite M only)
    B = low[0].shape[0]
    sure = _surely_above(low, np.sqrt(rcond), ratio) if rcond > 0 else None
    if sure is not None and sure.any():
        out = np.zeros(B, bool)
        rest = np.flatnonzero(~sure)
        if rest.size:
            out[rest] = eigvalsh_singular_exact(matrices(rest), rcond)
        return out
    return eigvalsh_singular_exact(matrices(np.arange(B)), rcond)


def eigvalsh_singular_exact(M, rcond: float) -> np.ndarray:
    """:func:`eigvalsh_singular` without the shortcut of :func:`_surely_above` (closed form and
    ``eigvalsh`` near the threshold only)."""
    M = np.asarray(M, float)
    with np.errstate(invalid="ignore", over="ignore"):
        low = (M[:, 0, 0], M[:, 1, 0], M[:, 2, 0], M[:, 1, 1], M[:, 2, 1], M[:, 2, 2])
        out, uncertain = _at_most(low, rcond)
    zero = _zero(*low)
    out |= zero
    uncertain &= ~zero
    if uncertain.any():
        idx = np.flatnonzero(uncertain)
        ev = np.linalg.eigvalsh(M[idx])
        out[idx] = ev[:, 0] <= rcond * np.maximum(ev[:, 2], 1e-300)
    return out
