"""Rigid transforms ``T = [[R, t], [0, 1]]`` and the body-frame velocity screw, batch-first.

A transform ``T_a_b`` maps coordinates in frame b to frame a: ``X_a = R X_b + t``.
A velocity screw (twist) is ``τ = (V, Ω)`` — linear velocity first, metres and radians —
expressed in the moving body's own frame (ViSP's convention, see ``docs/conventions.md``).
A pose is integrated over ``dt`` as ``T_world_body ← T_world_body · exp(τ dt)``.
"""

from __future__ import annotations

import numpy as np

from stereovs.geometry import so3
from stereovs.errors import GeometryError
from stereovs.geometry.validate import as_array, check_broadcast
from stereovs.geometry.vec import cross, dot, norm


def make(R, t) -> np.ndarray:
    """Homogeneous 4×4 matrices from ``R (..., 3, 3)`` and ``t (..., 3)`` (broadcast)."""
    R = as_array("R", R, (3, 3), finite=False)
    t = as_array("t", t, (3,), finite=False)
    shape = check_broadcast("se3.make", R=R.shape[:-2], t=t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def split(T) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of ``(..., 4, 4)`` transforms (views, not copies)."""
    T = as_array("T", T, (4, 4), finite=False)
    return T[..., :3, :3], T[..., :3, 3]


def inverse(T) -> np.ndarray:
    """Inverse of rigid transforms, exploiting ``Rᵀ``: ``(R, t)⁻¹ = (Rᵀ, −Rᵀ t)``."""
    R, t = split(T)
    Rt = np.swapaxes(R, -1, -2)
    return make(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def compose(*Ts) -> np.ndarray:
    """Product ``T1 · T2 · …`` of transforms (broadcast over batch dimensions)."""
    if not Ts:
        raise GeometryError("compose: needs at least one transform")
    out = as_array("compose: T1", Ts[0], (4, 4), finite=False)
    for i, T in enumerate(Ts[1:], start=2):
        T = as_array(f"compose: T{i}", T, (4, 4), finite=False)
        check_broadcast("compose", **{"T1…": out.shape[:-2], f"T{i}": T.shape[:-2]})
        out = out @ T
    return out


def _left_jacobian_coeffs(th2):
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths**3))
    return b, c


def _exp_coeffs(th2):
    """Rodrigues' ``(sin θ/θ, (1 − cos θ)/θ²)`` (:func:`so3._rodrigues_coeffs`) and the left
    Jacobian's ``(b, c)`` (:func:`_left_jacobian_coeffs`) of ``θ² = th2`` from one ``sin`` and one
    ``cos``: the same expressions, so the same bits as the two functions called apart (a batch of
    angles all above or all below the Taylor threshold computes only its own branch)."""
    th = np.sqrt(th2)
    small = th < 1e-4
    if th.ndim and not small.any():  # no Taylor series needed (NaN angles too, as below)
        sin, cos = np.sin(th), np.cos(th)
        one_minus_cos = (1.0 - cos) / (th * th)
        return sin / th, one_minus_cos, one_minus_cos, (th - sin) / (th**3)
    if th.ndim and small.all():  # only Taylor series (a converging servo loop's last steps)
        th4, b = th2 * th2, 0.5 - th2 / 24.0
        return 1.0 - th2 / 6.0 + th4 / 120.0, b + th4 / 720.0, b, 1.0 / 6.0 - th2 / 120.0
    ths = np.where(small, 1.0, th)
    sin, cos = np.sin(ths), np.cos(ths)
    one_minus_cos = (1.0 - cos) / (ths * ths)
    a_rod = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, sin / ths)
    b_rod = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, one_minus_cos)
    b = np.where(small, 0.5 - th2 / 24.0, one_minus_cos)
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - sin) / (ths**3))
    return a_rod, b_rod, b, c


def exp_rt(twist, checked: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of :func:`exp` without building the 4×4 matrices (``checked=False``: the
    caller guarantees finite ``(..., 6)`` floats, as the servo loop does)."""
    tw = as_array("twist", twist, (6,)) if checked else twist
    V, W = tw[..., :3], tw[..., 3:]
    th2 = dot(W, W)
    a_rod, b_rod, b, c = _exp_coeffs(th2)
    # J V = V + b Ω × V + c Ω × (Ω × V), with Ω × (Ω × V) = Ω (Ω·V) − θ² V
    WxV = cross(W, V)
    WW_V = W * dot(W, V)[..., None] - th2[..., None] * V
    return so3._rodrigues(W, a_rod, b_rod), V + b[..., None] * WxV + c[..., None] * WW_V


def exp(twist) -> np.ndarray:
    """SE(3) exponential of a twist ``(V, Ω)`` of shape ``(..., 6)`` (metres, radians).

    ``exp(τ)`` is the displacement after moving for unit time at the constant body-frame
    screw ``τ``; ``R = exp([Ω]×)`` and ``t = J(Ω) V`` with the left Jacobian
    ``J = I + (1−cos θ)/θ² [Ω]× + (θ−sin θ)/θ³ [Ω]×²``.
    """
    return make(*exp_rt(twist))


def times_exp(T, twist, checked: bool = True) -> np.ndarray:
    """``T · exp(τ)`` for transforms ``T (..., 4, 4)`` and twists ``(..., 6)``: the pose after
    moving for unit time at the body-frame screw ``τ`` (rotation and translation composed
    directly, ``R R_τ`` and ``R t_τ + t``; ``checked=False``: finite twists guaranteed by the
    caller)."""
    T = as_array("T", T, (4, 4), finite=False)
    R_e, t_e = exp_rt(twist, checked)
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.empty(np.broadcast_shapes(T.shape[:-2], R_e.shape[:-2]) + (4, 4))
    out[..., :3, :3] = R @ R_e
    out[..., :3, 3] = np.einsum("...ij,...j->...i", R, t_e) + t
    out[..., 3, :3] = 0.0
    out[..., 3, 3] = 1.0
    return out


def log(T) -> np.ndarray:
    """Inverse of :func:`exp`: the twist ``(V, Ω)`` with ``exp(log(T)) == T`` (θ < π)."""
    R, t = split(T)
    W = so3.log(R)
    th2 = dot(W, W)
    b, c = _left_jacobian_coeffs(th2)
    K = so3.skew(W)
    J = np.eye(3) + b[..., None, None] * K + c[..., None, None] * (K @ K)
    V = np.linalg.solve(J, t[..., None])[..., 0]
    return np.concatenate([V, W], axis=-1)


def adjoint(T) -> np.ndarray:
    """6×6 adjoint mapping a twist ``(V, Ω)`` in frame b to frame a, for ``T = T_a_b``.

    ``Ad = [[R, [t]× R], [0, R]]`` — the twist transformation used to stack Jacobians.
    """
    R, t = split(T)
    shape = R.shape[:-2]
    A = np.zeros(shape + (6, 6))
    A[..., :3, :3] = R
    A[..., :3, 3:] = so3.skew(t) @ R
    A[..., 3:, 3:] = R
    return A


def pose_errors(T_a, T_b) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (radians) and translation error (metres) between two poses."""
    Ra, ta = split(T_a)
    Rb, tb = split(T_b)
    return so3.angle_between(Ra, Rb), norm(ta - tb)
