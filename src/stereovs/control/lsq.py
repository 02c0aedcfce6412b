"""Batched least-squares solves of small systems: ``x = L⁺ e`` for ``B`` stacked matrices ``L (B, m, p)``.

The control laws solve, at every iteration and for every run, an overdetermined system
``L x ≈ e`` with ``p = 6`` unknowns (the screw) and ``m`` rows (the stacked task). numpy's
batched SVD does it accurately but slowly (one LAPACK call per run, ~10 µs each). This
module solves the same problem through the *normal equations*::

    (Lᵀ L) x = Lᵀ e,        Lᵀ L = Rᵀ R   (Cholesky, R upper triangular)

with the ``p × p`` Cholesky factorisation, the triangular solves and the triangular inverse
written by components over the batch: every entry of ``R`` is an array ``(B,)`` and every
step one numpy operation on all the runs at once, as :mod:`stereovs.geometry.vec` does for
3×3 systems. The Gram matrix and ``Lᵀ e`` are one batched matrix product each.

Accuracy and the singular stop. The normal equations square the condition number: the
relative error of ``x`` grows like ``κ² ε`` (``κ = σ_max/σ_min``, ``ε`` the machine epsilon)
where the SVD pseudo-inverse's grows like ``κ ε`` (``tests/control/test_lsq.py`` shows both
against an exact rational reference as ``κ`` grows). :func:`lstsq` therefore

* refines the solution once (the *corrected semi-normal equations*, Björck 1987:
  ``r = e − L x``, ``x += (RᵀR)⁻¹ Lᵀ r``), which brings the error back near the SVD's for
  ``κ² ε ≪ 1``;
* certifies, per run, that the matrix is well conditioned: with ``G = LᵀL = RᵀR``,
  ``λ_max(G) ≤ tr G`` and ``λ_min(G) ≥ 1 / tr G⁻¹ = 1 / ‖R⁻¹‖_F²``, so::

      σ_min/σ_max ≥ ρ_lo = 1 / √(tr G · ‖R⁻¹‖_F²)          (ρ_lo ≥ (σ_min/σ_max) / p)

  a run is solved by the Cholesky path only when ``ρ_lo ≥ max(2 rcond, ρ_floor)`` with
  ``ρ_floor = (m + p) √(1000 ε)`` (≈ 1e-5 for ``m = 18``): there rounding in ``G`` and in
  its factorisation moves ``λ_min`` by less than a few per cent, so the SVD rule
  ``σ_min/σ_max < rcond`` (:func:`pinv_svd`) certainly says "not singular" too;
* solves every other run — not certified, a non-finite entry, a rank-deficient matrix —
  with :func:`pinv_svd`, the SVD rule itself, on that subset only (LAPACK works matrix by
  matrix, so the subset gives the same bits as the whole batch).

So the ``singular`` decision is exactly the SVD rule's, and ``x`` agrees with the SVD
pseudo-inverse to the accuracy of the solves (≈ ``κ ε``), not bit for bit.

Damped least squares (:func:`damped`): ``x = (LᵀL + μ I)⁻¹ Lᵀ e``, the minimiser of
``‖L x − e‖² + μ ‖x‖²`` (Levenberg–Marquardt; Nakamura & Hanafusa 1986 for robot
kinematics), is the usual remedy near singular configurations: it bounds ``‖x‖ ≤ ‖e‖·‖L‖/μ``
and biases the solution by ``O(μ/σ_min²)``. The laws that must reproduce the pseudo-inverse
(the IBVS laws of §4.2) do not damp; it is here for laws that choose to.

Use::

    sol = lsq.lstsq(L, e, valid_rows, rcond=1e-7)        # L (B, m, p), e (B, m)
    x, singular = sol.x, sol.singular                     # (B, p), (B,)

with a :class:`Workspace` (``work=``) kept by a caller that solves at every iteration. The
products read ``Lᵀ``: a caller that builds ``Lᵀ (B, p, m)`` contiguous and passes its
transposed view saves a copy. :func:`lstsq_batch_last` takes the same problem batch-last
(``L (p, m, B)``, ``e (m, B)``), the layout of by-component kernels, and is faster still
(its products are ``einsum`` over the rows with the runs innermost: no per-run BLAS call).

Row masks: ``valid_rows (B, m)`` (True: the row counts). Invalid rows are replaced by zero
rows before anything else; a valid row with a non-finite entry makes the run singular
(``x = 0``), as in :func:`pinv_svd`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import GeometryError

#: Default threshold on σ_min/σ_max below which a matrix counts as singular.
RCOND = 1e-7
#: Safety factor between the certified lower bound of σ_min/σ_max and ``rcond``.
CERTIFY_MARGIN = 2.0


@dataclass(frozen=True)
class Solution:
    """Result of :func:`lstsq`, batch-first.

    ``x (B, p)``: ``L⁺ e`` (zero where singular); ``singular (B,)``: the SVD rule
    ``σ_min/σ_max < rcond`` or a non-finite valid row; ``by_svd (B,)``: runs solved by the SVD
    fallback (not certified well conditioned); ``ratio_lower (B,)``: the certified lower bound
    ``ρ_lo`` of ``σ_min/σ_max`` (NaN where the Cholesky factorisation failed).
    """

    x: np.ndarray
    singular: np.ndarray
    by_svd: np.ndarray
    ratio_lower: np.ndarray


class Workspace:
    """Scratch arrays reused from one call to the next (one per name), for callers that solve
    at every iteration: a fresh array of a few hundred kB per call costs the process page
    faults (glibc hands such blocks back to the system when they are freed), which on small
    batched kernels take longer than the arithmetic. :func:`lstsq` returns no array that
    lives in the workspace; a caller's own arrays from :meth:`get` are valid until its next
    request of the same name. Not shared between threads.
    """

    def __init__(self):
        self._flat: dict[str, np.ndarray] = {}

    def get(self, name: str, shape) -> np.ndarray:
        """An uninitialised contiguous float array of ``shape`` (a view of the named buffer,
        which only grows)."""
        shape = tuple(int(d) for d in shape)
        size = int(np.prod(shape))
        flat = self._flat.get(name)
        if flat is None or flat.size < size:
            flat = self._flat[name] = np.empty(max(size, 1))
        return flat[:size].reshape(shape)


def _scratch(work, name, shape):
    return np.empty(shape) if work is None else work.get(name, shape)


def _check(L, e, valid_rows):
    L = np.asarray(L, dtype=float)
    e = np.asarray(e, dtype=float)
    if L.ndim != 3 or e.shape != L.shape[:2]:
        raise GeometryError(f"lsq: L must be (B, m, p) and e (B, m), got L {L.shape} and e {e.shape}")
    if valid_rows is None:
        valid_rows = np.ones(e.shape, bool)
    valid_rows = np.asarray(valid_rows, bool)
    if valid_rows.shape != e.shape:
        raise GeometryError(f"lsq: valid_rows must be {e.shape} like e, got {valid_rows.shape}")
    return L, e, valid_rows


def mask_rows(L, e, valid_rows=None):
    """``(Lm, em, bad)``: invalid or non-finite rows zeroed; ``bad (B,)`` where a valid row is not finite."""
    L, e, valid_rows = _check(L, e, valid_rows)
    finite = np.all(np.isfinite(L), axis=-1) & np.isfinite(e)
    bad = np.any(valid_rows & ~finite, axis=1)
    use = valid_rows & finite
    return np.where(use[..., None], L, 0.0), np.where(use, e, 0.0), bad


def pinv_svd(L, e, valid_rows=None, rcond: float = RCOND) -> tuple[np.ndarray, np.ndarray]:
    """The reference: ``x = L⁺ e`` by numpy's SVD per run, ``(x (B, p), singular (B,))``.

    ``singular`` where ``σ_min/σ_max < rcond`` (``σ_max = 0`` counts as ratio 0) or a valid
    row is not finite; ``x = 0`` there.
    """
    Lm, em, bad = mask_rows(L, e, valid_rows)
    p = Lm.shape[-1]
    if Lm.shape[0] == 0:
        return np.zeros((0, p)), np.zeros(0, bool)
    U, S, Vt = np.linalg.svd(Lm, full_matrices=False)
    smax = S[:, 0]
    ratio = np.where(smax > 0, S[:, -1] / np.where(smax > 0, smax, 1.0), 0.0)
    singular = (ratio < rcond) | bad
    Sinv = np.where(singular[:, None], 0.0, 1.0 / np.where(S > 0, S, 1.0))
    x = np.einsum("bji,bj->bi", Vt, Sinv * np.einsum("bmj,bm->bj", U, em))
    return x, singular


# --- by components: arrays (p, p, B) / (p, B), one numpy operation per entry or row ------------
def _cholesky_c(Gc, work=None):
    """Upper ``R`` with ``RᵀR = G`` for ``Gc (p, p, B)`` (only the upper triangle of ``R`` is
    written and read); NaN columns where ``G`` is not positive definite."""
    p = Gc.shape[0]
    R = _scratch(work, "R", Gc.shape)
    for j in range(p):
        acc = Gc[j, j:].copy()
        for k in range(j):
            acc -= R[k, j] * R[k, j:]
        d = np.sqrt(acc[0])
        R[j, j] = d
        if j + 1 < p:
            np.divide(acc[1:], d, out=R[j, j + 1:])
    return R


def _solve_c(R, bc):
    """``x`` with ``RᵀR x = b`` for ``R (p, p, B)`` upper, ``bc (p, B)`` (forward then back
    substitution, in place in ``bc``)."""
    p = R.shape[0]
    y = bc
    for i in range(p):
        y[i] /= R[i, i]
        if i + 1 < p:
            y[i + 1:] -= R[i, i + 1:] * y[i]
    for i in reversed(range(p)):
        y[i] /= R[i, i]
        if i:
            y[:i] -= R[:i, i] * y[i]
    return y


def _inverse_frobenius2_c(R, work=None):
    """``‖R⁻¹‖_F²`` for ``R (p, p, B)`` upper (back substitution on the identity, row by row)."""
    p = R.shape[0]
    X = _scratch(work, "X", R.shape)
    total = None
    for i in reversed(range(p)):
        # row i of R⁻¹: X[i, i] = 1/R[i, i], X[i, j] = −(Σ_{i<k≤j} R[i, k] X[k, j]) / R[i, i]
        np.divide(1.0, R[i, i], out=X[i, i])
        if i + 1 < p:
            acc = R[i, i + 1] * X[i + 1, i + 1:]
            for k in range(i + 2, p):
                acc[k - i - 1:] += R[i, k] * X[k, k:]
            np.multiply(acc, -X[i, i], out=X[i, i + 1:])
        row = np.square(X[i, i:]).sum(axis=0)
        total = row if total is None else total + row
    return total


def _to_c(M, out=None):
    """``(B, p, p)`` → contiguous ``(p, p, B)``; ``(B, p)`` → ``(p, B)``."""
    if out is None:
        return np.ascontiguousarray(np.moveaxis(M, 0, -1))
    np.copyto(out, np.moveaxis(M, 0, -1))
    return out


def gram(L, e) -> tuple[np.ndarray, np.ndarray]:
    """``(LᵀL (B, p, p), Lᵀe (B, p))`` of ``L (B, m, p)``, ``e (B, m)``: one batched product each."""
    L = np.asarray(L, dtype=float)
    Lt = np.ascontiguousarray(np.swapaxes(L, 1, 2))
    return Lt @ L, (Lt @ np.asarray(e, dtype=float)[..., None])[..., 0]


def cholesky(G) -> np.ndarray:
    """Upper Cholesky factors ``R (B, p, p)``, ``RᵀR = G``, of symmetric positive definite ``G (B, p, p)``
    (read from the upper triangle); NaN where ``G`` is not positive definite."""
    G = np.asarray(G, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.triu(np.moveaxis(_cholesky_c(_to_c(G)), -1, 0))


def solve_spd(G, b) -> np.ndarray:
    """``x = G⁻¹ b`` for symmetric positive definite ``G (B, p, p)``, ``b (B, p)``, by Cholesky
    (NaN where ``G`` is not positive definite)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        R = _cholesky_c(_to_c(np.asarray(G, dtype=float)))
        return _solve_c(R, _to_c(np.asarray(b, dtype=float))).T


def ratio_lower_bound(G) -> np.ndarray:
    """``ρ_lo = 1/√(tr G · tr G⁻¹) ≤ σ_min/σ_max`` of ``L`` with ``G = LᵀL (B, p, p)``; NaN where
    ``G`` is not positive definite. ``ρ_lo ≥ (σ_min/σ_max)/p``."""
    Gc = _to_c(np.asarray(G, dtype=float))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return _ratio_lower_c(Gc, _cholesky_c(Gc))


def _ratio_lower_c(Gc, R, work=None):
    p = Gc.shape[0]
    tr = Gc[0, 0].copy()
    for i in range(1, p):
        tr += Gc[i, i]
    return 1.0 / np.sqrt(tr * _inverse_frobenius2_c(R, work))


def certify_floor(m: int, p: int) -> float:
    """Smallest ``ρ_lo`` trusted by :func:`lstsq` for ``m × p`` matrices: ``(m + p) √(1000 ε)``."""
    return (m + p) * float(np.sqrt(1000.0 * np.finfo(float).eps))


def _rows(L, e, valid_rows):
    """``L (B, *rows, p)``, ``e (B, *rows)``, ``valid_rows`` (broadcast to ``e``'s shape, or None)
    flattened to ``(B, m, p)``, ``(B, m)``, ``(B, m)`` or None."""
    L = np.asarray(L, dtype=float)
    e = np.asarray(e, dtype=float)
    if L.ndim < 3 or e.shape != L.shape[:-1]:
        raise GeometryError(f"lsq: L must be (B, m, p) and e (B, m) (or (B, *rows, p) and (B, *rows)), got L {L.shape} and e {e.shape}")
    B, p = L.shape[0], L.shape[-1]
    if valid_rows is not None:
        try:
            valid_rows = np.broadcast_to(np.asarray(valid_rows, bool), e.shape)
        except ValueError:
            raise GeometryError(f"lsq: valid_rows must broadcast to {e.shape} like e, got {np.shape(valid_rows)}") from None
    m = int(np.prod(e.shape[1:]))
    if valid_rows is not None:
        valid_rows = valid_rows.reshape(B, m)
    return L.reshape(B, m, p), e.reshape(B, m), valid_rows


def lstsq(L, e, valid_rows=None, rcond: float = RCOND, refine: int = 1, work: Workspace | None = None) -> Solution:
    """``x = L⁺ e`` per run by the normal equations, certified and refined (module docstring).

    ``L (B, m, p)``, ``e (B, m)`` — or ``(B, *rows, p)`` and ``(B, *rows)``, the rows flattened
    in C order; the products read ``Lᵀ``, so ``L`` given as the transposed view of a contiguous
    ``(B, p, m)`` array is used without a copy — and ``valid_rows`` (broadcast to ``e``'s shape; default: all rows). The
    ``singular`` decision is the SVD rule of :func:`pinv_svd` with ``rcond``; ``refine``
    corrected semi-normal steps (0 = plain normal equations); ``work``: scratch arrays kept
    between calls (:class:`Workspace`; the result is the same with or without).

    Non-finite entries need no check of their own: in a valid row they make ``LᵀL`` or ``x``
    non-finite, which the certification rejects, and the SVD rule then decides.
    """
    L, e, valid = _rows(L, e, valid_rows)
    B, m, p = L.shape
    Lt, em = np.swapaxes(L, 1, 2), e  # (B, p, m): every product below reads Lᵀ
    if valid is not None and not valid.all():
        Lt = _scratch(work, "Lt", (B, p, m))
        np.copyto(Lt, np.swapaxes(L, 1, 2))
        np.copyto(Lt, 0.0, where=~valid[:, None, :])
        em = _scratch(work, "em", e.shape)
        np.copyto(em, e)
        np.copyto(em, 0.0, where=~valid)
    elif not Lt.flags.c_contiguous:
        Lt = _scratch(work, "Lt", (B, p, m))
        np.copyto(Lt, np.swapaxes(L, 1, 2))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        G = np.matmul(Lt, np.swapaxes(Lt, 1, 2), out=_scratch(work, "G", (B, p, p)))
        Gc = _to_c(G, _scratch(work, "Gc", (p, p, B)))
        R = _cholesky_c(Gc, work)
        xc = _solve_c(R, _to_c((Lt @ em[..., None])[..., 0]))
        for _ in range(refine):
            r = np.matmul(np.ascontiguousarray(xc.T)[:, None, :], Lt, out=_scratch(work, "r", (B, 1, m)))[:, 0]
            np.subtract(em, r, out=r)
            xc += _solve_c(R, _to_c((Lt @ r[..., None])[..., 0]))
        lo = _ratio_lower_c(Gc, R, work)
        fast = (lo >= max(CERTIFY_MARGIN * rcond, certify_floor(m, p))) & np.isfinite(xc.sum(axis=0))
    x = np.ascontiguousarray(xc.T)
    singular = np.zeros(B, bool)
    slow = ~fast
    if slow.any():
        x[slow], singular[slow] = pinv_svd(L[slow], e[slow], None if valid is None else valid[slow], rcond)
    return Solution(x=x, singular=singular, by_svd=slow, ratio_lower=lo)


def lstsq_batch_last(Lb, eb, valid_rows=None, rcond: float = RCOND, refine: int = 1,
                     work: Workspace | None = None) -> Solution:
    """:func:`lstsq` for batch-last arrays: ``Lb (p, m, B)``, ``eb (m, B)``, ``valid_rows (m, B)``
    (or ``(p, *rows, B)``, ``(*rows, B)`` and a mask broadcast to ``eb``'s shape): the layout in
    which the batched kernels build the matrices (:mod:`stereovs.features.stacking`). The
    products are ``einsum`` over the rows with the runs the innermost axis (no transposed copy,
    no per-run BLAS call); the same certification, SVD rule and result (``x (B, p)``).

    A run's bits do not depend on the batch: with at least two runs the batch is the inner
    loop of every product and each sum runs over the rows in order; a single run is padded to
    two (``tests/control/test_lsq.py`` checks it).
    """
    Lb = np.asarray(Lb, dtype=float)
    eb = np.asarray(eb, dtype=float)
    if Lb.ndim < 3 or eb.shape != Lb.shape[1:]:
        raise GeometryError(f"lsq: Lb must be (p, m, B) and eb (m, B) (or (p, *rows, B) and (*rows, B)), got Lb {Lb.shape} and eb {eb.shape}")
    p, B = Lb.shape[0], Lb.shape[-1]
    valid = None
    if valid_rows is not None:
        try:
            valid = np.broadcast_to(np.asarray(valid_rows, bool), eb.shape).reshape(int(np.prod(eb.shape[:-1])), B)
        except ValueError:
            raise GeometryError(f"lsq: valid_rows must broadcast to {eb.shape} like eb, got {np.shape(valid_rows)}") from None
    m = int(np.prod(eb.shape[:-1]))
    Lb = Lb.reshape(p, m, B)
    eb = eb.reshape(m, B)
    masked = valid is not None and not valid.all()
    Lm, em = Lb, eb
    if masked or B < 2:
        Bp = max(B, 2)  # one run: padded with a well-conditioned dummy run, so that the batch stays the inner loop
        Lm = _scratch(work, "Lb", (p, m, Bp))
        em = _scratch(work, "eb", (m, Bp))
        np.copyto(Lm[:, :, :B], Lb)
        np.copyto(em[:, :B], eb)
        if masked:
            np.copyto(Lm[:, :, :B], 0.0, where=~valid)
            np.copyto(em[:, :B], 0.0, where=~valid)
        Lm[:, :, B:] = np.eye(p, m)[:, :, None]
        em[:, B:] = 1.0
    Bp = Lm.shape[-1]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        Gc = np.einsum("jrb,krb->jkb", Lm, Lm, out=_scratch(work, "Gc", (p, p, Bp)))
        R = _cholesky_c(Gc, work)
        xc = _solve_c(R, np.einsum("jrb,rb->jb", Lm, em))
        for _ in range(refine):
            r = np.einsum("jrb,jb->rb", Lm, xc, out=_scratch(work, "rb", (m, Bp)))
            np.subtract(em, r, out=r)
            xc += _solve_c(R, np.einsum("jrb,rb->jb", Lm, r))
        lo = _ratio_lower_c(Gc, R, work)[:B]
        fast = (lo >= max(CERTIFY_MARGIN * rcond, certify_floor(m, p))) & np.isfinite(xc[:, :B].sum(axis=0))
    x = np.ascontiguousarray(xc[:, :B].T)
    singular = np.zeros(B, bool)
    slow = ~fast
    if slow.any():
        idx = np.flatnonzero(slow)
        x[idx], singular[idx] = pinv_svd(np.moveaxis(Lb[:, :, idx], -1, 0).transpose(0, 2, 1), eb[:, idx].T,
                                         None if valid is None else valid[:, idx].T, rcond)
    return Solution(x=x, singular=singular, by_svd=slow, ratio_lower=lo)


def damped(L, e, mu: float, valid_rows=None) -> np.ndarray:
    """Damped least squares ``x = (LᵀL + μ I)⁻¹ Lᵀ e`` (``μ > 0``, units of ``L²``), ``(B, p)``:
    the minimiser of ``‖L x − e‖² + μ ‖x‖²``, finite for any ``L`` (rank-deficient included).
    Invalid or non-finite rows are dropped (zeroed), not flagged."""
    if not (np.isfinite(mu) and mu > 0):
        raise GeometryError(f"lsq.damped: the damping μ must be a positive number, got {mu!r}")
    Lm, em, _ = mask_rows(L, e, valid_rows)
    G, b = gram(Lm, em)
    p = G.shape[-1]
    G = G + mu * np.eye(p)
    return solve_spd(G, b)
