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
