"""Input validation shared by the geometry functions.

These helpers turn arrays into float arrays of the expected trailing shape and raise
:class:`~stereovs.errors.GeometryError` naming the argument, instead of letting numpy fail
deep inside a computation or return NaN silently.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError


def as_array(name: str, x, trailing: tuple[int, ...], *, finite: bool = True) -> np.ndarray:
    """Return ``x`` as a float array whose last dimensions are ``trailing``.

    Raises GeometryError if the shape does not end with ``trailing`` or, when ``finite``,
    if any entry is NaN or infinite.
    """
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name}: cannot be read as an array of numbers ({exc})") from None
    k = len(trailing)
    if a.ndim < k or tuple(a.shape[a.ndim - k:]) != tuple(trailing):
        want = "(..., " + ", ".join(map(str, trailing)) + ")"
        raise GeometryError(f"{name}: expected shape {want}, got {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise GeometryError(f"{name}: contains {bad} NaN or infinite value(s)")
    return a


def check_mode(name: str, mode: str, allowed: tuple[str, ...]) -> str:
    if mode not in allowed:
        raise GeometryError(f"{name}: must be one of {allowed}, got {mode!r}")
    return mode


def check_rotation(name: str, R, tol: float = 1e-6) -> np.ndarray:
    """``R (..., 3, 3)`` as a float array; GeometryError unless every matrix is a rotation
    (``‖RᵀR − I‖_max ≤ tol`` and ``det R > 0``)."""
    R = as_array(name, R, (3, 3))
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(R)
    bad = (err > tol) | (det <= 0)
    if np.any(bad):
        i = int(np.argmax(np.where(bad, err + (det <= 0), -1.0)))
        raise GeometryError(
            f"{name}: {int(np.count_nonzero(bad))} matrix(es) are not rotations "
            f"(max |RᵀR − I| = {np.reshape(err, -1)[i]:.3g}, det = {np.reshape(det, -1)[i]:.3g}; need ≤ {tol:g} and +1)"
        )
    return R


def check_broadcast(what: str, **shapes) -> tuple[int, ...]:
    """The broadcast of the named array shapes; GeometryError naming them when they do not broadcast."""
    try:
        return np.broadcast_shapes(*shapes.values())
    except ValueError:
        listed = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise GeometryError(f"{what}: shapes do not broadcast: {listed}") from None


def check_plucker(name: str, v, w, rtol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``v, w (..., 3)`` as float arrays; GeometryError unless every finite line has ``v ≠ 0``
    and meets the Plücker constraint ``|v·w| ≤ rtol |v| |w|`` (non-finite rows are left to
    the caller)."""
    v = as_array(f"{name} v", v, (3,), finite=False)
    w = as_array(f"{name} w", w, (3,), finite=False)
    check_broadcast(name, v=v.shape, w=w.shape)
    nv = np.sqrt(np.sum(v * v, axis=-1))
    nw = np.sqrt(np.sum(w * w, axis=-1))
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(nv) & np.isfinite(nw)
        zero = finite & ~(nv > 0)
        off = finite & ~zero & (np.abs(np.sum(v * w, axis=-1)) > rtol * nv * nw + 1e-300)
    if np.any(zero):
        raise GeometryError(f"{name}: {int(np.count_nonzero(zero))} line(s) have a zero direction v (not a line)")
    if np.any(off):
        k = int(np.count_nonzero(off))
        worst = float(np.max(np.where(off, np.abs(np.sum(v * w, axis=-1)) / np.maximum(nv * nw, 1e-300), 0.0)))
        raise GeometryError(f"{name}: {k} line(s) break the Plücker constraint v·w = 0 (|v·w|/(|v||w|) up to {worst:.3g} > {rtol:g})")
    return v, w
