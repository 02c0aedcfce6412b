"""Rotations: skew/vee, exponential and logarithm (θu), batch-first.

Conventions (see ``docs/conventions.md``): a rotation vector ``r = θ u`` (radians) maps to
``R = exp([r]×)`` by Rodrigues' formula; ``log`` returns ``θ u`` with ``θ ∈ [0, π]``,
robust near 0 and near π (it goes through scipy's quaternion conversion).
Arrays have shape ``(..., 3)`` for vectors and ``(..., 3, 3)`` for matrices.
"""

from __future__ import annotations

import numpy as np

from stereovs.geometry.validate import as_array
from stereovs.geometry.vec import dot, norm


def skew(w) -> np.ndarray:
    """``[w]×`` such that ``skew(w) @ x == cross(w, x)``; ``(..., 3) -> (..., 3, 3)``."""
    w = as_array("skew: w", w, (3,), finite=False)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1] = -w[..., 2]
    S[..., 0, 2] = w[..., 1]
    S[..., 1, 0] = w[..., 2]
    S[..., 1, 2] = -w[..., 0]
    S[..., 2, 0] = -w[..., 1]
    S[..., 2, 1] = w[..., 0]
    return S


def vee(S) -> np.ndarray:
    """Inverse of :func:`skew` (of the antisymmetric part); ``(..., 3, 3) -> (..., 3)``."""
    S = as_array("vee: S", S, (3, 3), finite=False)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def exp(rotvec) -> np.ndarray:
    """Rotation matrix of a rotation vector ``θu`` (radians), Rodrigues; ``(..., 3) -> (..., 3, 3)``.

    Uses Taylor expansions below θ = 1e-4 so that it is accurate at and near zero.
    """
    r = as_array("rotvec", rotvec, (3,), finite=False)  # NaN rows stay NaN (batch masks)
    return _rodrigues(r, *_rodrigues_coeffs(dot(r, r)))


def _rodrigues(r, a, b) -> np.ndarray:
    """``I + a [r]× + b [r]×²`` for ``r (..., 3)`` and coefficients ``a, b (...)`` (Rodrigues'
    formula with ``a = sin θ/θ``, ``b = (1 − cos θ)/θ²``, see :func:`exp`)."""
    # entry by entry ([r]×² = r rᵀ − θ² I): no 3×3 products
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    bxx, byy, bzz = bx * x, by * y, bz * z
    R = np.empty(r.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - (byy + bzz)
    R[..., 0, 1] = bxy - az
    R[..., 0, 2] = bxz + ay
    R[..., 1, 0] = bxy + az
    R[..., 1, 1] = 1.0 - (bxx + bzz)
    R[..., 1, 2] = byz - ax
    R[..., 2, 0] = bxz - ay
    R[..., 2, 1] = byz + ax
    R[..., 2, 2] = 1.0 - (bxx + byy)
    return R


def _rodrigues_coeffs(th2):
    """``sin θ / θ`` and ``(1 − cos θ) / θ²`` of ``θ² = th2``, by Taylor series below θ = 1e-4."""
    th = np.sqrt(th2)
    small = th < 1e-4
    if th.ndim and not small.any():  # one branch when every angle is on the same side (same bits)
        return np.sin(th) / th, (1.0 - np.cos(th)) / (th * th)
    if th.ndim and small.all():
        th4 = th2 * th2
        return 1.0 - th2 / 6.0 + th4 / 120.0, 0.5 - th2 / 24.0 + th4 / 720.0
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    return a, b


#: above this angle (rad) :func:`log` uses scipy's quaternion route (robust near π)
_NEAR_PI = np.pi - 1e-2


def _sin_cos(R):
    """``2 sin θ · u`` (vee of R − Rᵀ) and ``cos θ`` of rotation matrices."""
    a = np.empty(R.shape[:-1])
    np.subtract(R[..., 2, 1], R[..., 1, 2], out=a[..., 0])
    np.subtract(R[..., 0, 2], R[..., 2, 0], out=a[..., 1])
    np.subtract(R[..., 1, 0], R[..., 0, 1], out=a[..., 2])
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    return a, c


def log(R, checked: bool = True) -> np.ndarray:
    """Rotation vector ``θu`` (radians, θ ∈ [0, π]) of rotation matrices ``(..., 3, 3) -> (..., 3)``.

    ``θ = atan2(|vee(R − Rᵀ)|/2, (tr R − 1)/2)`` (accurate at every angle) and
    ``u = vee(R − Rᵀ) / (2 sin θ)``; within 0.01 rad of π, where that axis is ill-conditioned,
    it goes through scipy's quaternion conversion. At θ = π the axis sign is arbitrary.
    ``checked=False`` skips the shape and finite-value checks (a servo loop's own rotations).
    """
    if checked:
        R = as_array("R", R, (3, 3))
    a, c = _sin_cos(R)
    s2 = norm(a)  # 2 sin θ
    th = np.arctan2(0.5 * s2, c)
    # θ / (2 sin θ), with its Taylor series 1/2 + θ²/12 near zero
    small = th < 1e-4
    if th.ndim and not small.any():  # one branch (the same numbers as np.where gives)
        k = th / s2
    else:
        k = np.where(small, 0.5 + th * th / 12.0, th / np.where(small, 1.0, s2))
    out = a  # a fresh array
    out *= k[..., None]
    near = th > _NEAR_PI
    if np.any(near):
        from scipy.spatial.transform import Rotation  # imported on demand: 0.3 s of start-up

        out[near] = Rotation.from_matrix(R[near].reshape(-1, 3, 3)).as_rotvec()
    return out


def angle(R) -> np.ndarray:
    """Rotation angle θ ∈ [0, π] (radians) of ``(..., 3, 3)`` matrices (atan2 form, accurate near 0 and π)."""
    a, c = _sin_cos(as_array("angle: R", R, (3, 3), finite=False))
    return np.arctan2(0.5 * norm(a), c)


def angle_between(R_a, R_b) -> np.ndarray:
    """Angle (radians) of the relative rotation ``R_aᵀ R_b``."""
    R_a = as_array("angle_between: R_a", R_a, (3, 3), finite=False)
    R_b = as_array("angle_between: R_b", R_b, (3, 3), finite=False)
    return angle(np.swapaxes(R_a, -1, -2) @ R_b)


def from_rotvec_deg(rotvec_deg) -> np.ndarray:
    """Rotation matrix from a rotation vector in degrees (the scenario-file convention)."""
    return exp(np.deg2rad(as_array("rotvec_deg", rotvec_deg, (3,), finite=False)))


def is_rotation(R, tol: float = 1e-6) -> np.ndarray:
    """True where ``R`` is orthonormal with determinant +1 (to ``tol``)."""
    R = as_array("is_rotation: R", R, (3, 3), finite=False)
    I = np.eye(3)
    orth = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - I), axis=(-1, -2)) < tol
    return orth & (np.abs(np.linalg.det(R) - 1.0) < tol)
