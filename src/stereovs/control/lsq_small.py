"""Batched least squares with three unknowns, ``x = H⁺ e`` for ``H (B, p, 3)``, by normal equations.

The SVS laws (thesis eq. 4.15, 4.16, 4.19) and the Plücker laws (eq. 3.6, 3.8) solve, at every
iteration and for every run, a full-rank least-squares problem in three unknowns (a rotation
or a translation velocity). numpy's batched SVD does it one LAPACK call per run; here the
``3 × 3`` normal equations are solved by components over the batch, as
:mod:`stereovs.control.lsq` does for six unknowns (that module's method, for ``p = 3``)::

    G = HᵀH,  b = Hᵀe,   G = L D Lᵀ (L unit lower triangular, written out),  x = G⁻¹ b

followed by one corrected semi-normal step (Björck 1987): ``r = e − H x``, ``x += G⁻¹ Hᵀ r``.

Conditioning. The normal equations square the condition number ``κ = σ_max/σ_min`` of ``H``:
their solution has a relative error of order ``κ² ε``; the corrected step brings it back to
order ``κ ε (1 + κ² ε)``, the SVD's own order while ``κ² ε ≪ 1``
(``tests/control/test_lsq_small.py`` measures both against ``numpy.linalg.lstsq`` as ``κ``
grows). Each run is *certified* before its solution is used: with ``λ_max ≤ tr G`` and
``λ_min ≥ 1/tr G⁻¹``, ``tr G⁻¹`` from the ``L D Lᵀ`` factors::

    σ_min/σ_max ≥ ρ_lo = 1/√(tr G · tr G⁻¹)      (ρ_lo ≥ (σ_min/σ_max)/3)

and the run takes the fast path only when ``ρ_lo ≥`` :func:`stereovs.control.lsq.certify_floor`
``(p, 3)`` (``(p + 3) √(1000 ε)``, ≈ 5.6·10⁻⁶ for ``p = 9``: ``κ ≤ 3/ρ_lo`` ≲ 5·10⁵, where
``κ² ε ≤ 6·10⁻⁵``) and its solution is finite. The factorisation is backward stable (its factors
are exact for a matrix within ``c ε ‖G‖`` of ``G``), so rounding can raise the computed ``ρ_lo``
of a nearly singular ``G`` only to about ``√(c ε)`` ≈ 10⁻⁷, far below the floor: an
ill-conditioned run is never certified. Every other
run goes to the caller's ``fallback`` (the SVD of today's law, on that subset only: numpy
decomposes each matrix alone, so the subset has the bits of the whole batch).

What this module does *not* decide: whether ``H⁺`` truncates singular values. The callers
decide their rank rules first (:mod:`stereovs.control.rank_decisions`, the same decisions as
the SVD) and call :func:`lstsq3` only on the runs whose pseudo-inverse inverts every singular
value, where ``H⁺ e`` is the unique least-squares solution.
"""

from __future__ import annotations

import numpy as np

from stereovs.control.lsq import certify_floor


def ldl3(g):
    """``(d0, d1, d2, l10, l20, l21)``: ``G = L D Lᵀ`` of symmetric 3×3 matrices given by their
    upper triangle ``g = (g00, g01, g02, g11, g12, g22)`` (arrays of one shape)."""
    g00, g01, g02, g11, g12, g22 = g
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        d0 = g00
        l10 = g01 / d0
        l20 = g02 / d0
        d1 = g11 - l10 * g01
        t = g12 - l20 * g01
        l21 = t / d1
        d2 = g22 - l20 * g02 - l21 * t
    return d0, d1, d2, l10, l20, l21


def ldl3_solve(f, b):
    """``x = G⁻¹ b`` from the factors ``f`` of :func:`ldl3` and ``b = (b0, b1, b2)``."""
    d0, d1, d2, l10, l20, l21 = f
    b0, b1, b2 = b
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        y1 = b1 - l10 * b0
        x2 = (b2 - l20 * b0 - l21 * y1) / d2
        x1 = y1 / d1 - l21 * x2
        x0 = b0 / d0 - l10 * x1 - l20 * x2
    return x0, x1, x2


def solve_spd3(g, b, refine: int = 1, f=None):
    """``x = G⁻¹ b`` for symmetric positive definite 3×3 ``G`` (upper triangle ``g``) and
    ``b = (b0, b1, b2)`` by ``L D Lᵀ``, with ``refine`` steps of iterative refinement
    (``r = b − G x``, ``x += G⁻¹ r``); returns ``(x0, x1, x2)`` (not finite where ``G`` is singular).
    ``f``: the :func:`ldl3` factors of ``g`` when already computed."""
    g00, g01, g02, g11, g12, g22 = g
    f = ldl3(g) if f is None else f
    x = ldl3_solve(f, b)
    with np.errstate(invalid="ignore", over="ignore"):
        for _ in range(refine):
            x0, x1, x2 = x
            r = (b[0] - (g00 * x0 + g01 * x1 + g02 * x2),
                 b[1] - (g01 * x0 + g11 * x1 + g12 * x2),
                 b[2] - (g02 * x0 + g12 * x1 + g22 * x2))
            dx = ldl3_solve(f, r)
            x = (x0 + dx[0], x1 + dx[1], x2 + dx[2])
    return x


def ratio_lower3(g, f=None) -> np.ndarray:
    """``ρ_lo = 1/√(tr G · tr G⁻¹) ≤ σ_min/σ_max`` of ``H`` with ``G = HᵀH`` given by its upper
    triangle ``g`` (``f``: its :func:`ldl3` factors, when already computed); NaN where a pivot of
    the factorisation is not positive. ``tr G⁻¹ = Σ_k ‖(L⁻¹)_k‖² / d_k`` from the factors, so the
    bound is that of a matrix within ``c ε ‖G‖`` of ``G`` (the backward error of the
    factorisation): it cannot exceed the true ratio by more than about ``√(c ε)``."""
    g00, g11, g22 = g[0], g[3], g[5]
    d0, d1, d2, l10, l20, l21 = ldl3(g) if f is None else f
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        m20 = l10 * l21 - l20  # (L⁻¹)₂₀; (L⁻¹)₁₀ = −l10, (L⁻¹)₂₁ = −l21
        tr_inv = 1.0 / d0 + (1.0 + l10 * l10) / d1 + (1.0 + l21 * l21 + m20 * m20) / d2
        pd = (d0 > 0) & (d1 > 0) & (d2 > 0)
        return np.where(pd, 1.0 / np.sqrt((g00 + g11 + g22) * tr_inv), np.nan)


def columns3(H):
    """``Hᵀ (B, 3, p)``: the columns of ``H (B, p, 3)`` as contiguous rows (free when ``H`` is the
    transposed view of a contiguous ``(B, 3, p)`` array)."""
    return np.ascontiguousarray(np.swapaxes(np.asarray(H, float), 1, 2))


def _dot(a, b):
    """``Σ_p a_p b_p`` per run of two ``(B, p)`` arrays: one pass, no temporary."""
    return np.einsum("bp,bp->b", a, b)


def _dots3(Ht, e):
    """``Hᵀ e`` as ``(B, 3)``: the three sums of :func:`_dot` in one einsum pass (each column's
    products summed by the same inner loop, so the same bits as three ``_dot`` calls)."""
    return np.einsum("bkp,bp->bk", Ht, e)


def gram3_columns(Ht):
    """Upper triangle ``(g00, g01, g02, g11, g12, g22)`` of ``G = HᵀH`` from ``Hᵀ (B, 3, p)``
    (:func:`columns3`; the sums of :func:`lstsq3`)."""
    c0, c1, c2 = Ht[:, 0], Ht[:, 1], Ht[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        return (_dot(c0, c0), _dot(c0, c1), _dot(c0, c2), _dot(c1, c1), _dot(c1, c2), _dot(c2, c2))


def normal_solve3(Ht, e, f, refine: int = 1):
    """``(x0, x1, x2)``: the normal-equation solution of :func:`lstsq3` with one corrected
    semi-normal step per ``refine``, from ``Hᵀ (B, 3, p)`` (:func:`columns3`), ``e (B, p)``
    and the :func:`ldl3` factors ``f`` of ``HᵀH`` (:func:`gram3_columns`); no certification (not
    finite where ``G`` is singular)."""
    c0, c1, c2 = Ht[:, 0], Ht[:, 1], Ht[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        b = _dots3(Ht, e)
        x0, x1, x2 = ldl3_solve(f, (b[:, 0], b[:, 1], b[:, 2]))
        for _ in range(refine):  # corrected semi-normal step
            r = e - (c0 * x0[:, None] + c1 * x1[:, None] + c2 * x2[:, None])
            b = _dots3(Ht, r)
            d0, d1, d2 = ldl3_solve(f, (b[:, 0], b[:, 1], b[:, 2]))
            x0, x1, x2 = x0 + d0, x1 + d1, x2 + d2
    return x0, x1, x2


def certified(ratio, x, p: int) -> np.ndarray:
    """``(B,)``: the runs whose solution ``x = (x0, x1, x2)`` :func:`lstsq3` takes from the normal
    equations: ``ratio`` (:func:`ratio_lower3` of ``HᵀH``) at least ``certify_floor(p, 3)`` and ``x`` finite."""
    with np.errstate(invalid="ignore", over="ignore"):
        return (ratio >= certify_floor(p, 3)) & np.isfinite(x[0] + x[1] + x[2])


def lstsq3(H, e, fallback, refine: int = 1):
    """``x = H⁺ e (B, 3)`` for full-rank ``H (B, p, 3)``, ``e (B, p)`` (module docstring), and
    ``by_fallback (B,)``: the runs not certified well conditioned (or with a non-finite
    solution), whose ``x`` is ``fallback(idx)`` (an ``(idx.size, 3)`` array) instead. ``H`` given as
    the transposed view of a contiguous ``(B, 3, p)`` array is used without a copy."""
    H = np.asarray(H, float)
    e = np.asarray(e, float)
    B, p = H.shape[:2]
    x = np.empty((B, 3))
    if B == 0:
        return x, np.zeros(0, bool)
    Ht = columns3(H)
    g = gram3_columns(Ht)
    f = ldl3(g)
    xs = normal_solve3(Ht, e, f, refine)
    x[:, 0], x[:, 1], x[:, 2] = xs
    slow = ~certified(ratio_lower3(g, f), xs, p)
    if slow.any():
        idx = np.flatnonzero(slow)
        x[idx] = fallback(idx)
    return x, slow
