"""Stacking per-camera interaction matrices in the rig frame (Martinet & Cervera 2001).

A camera feature's matrix ``L_cam`` relates its rate to the *camera's* screw ``τ_cam`` in the
camera frame. The camera is rigidly fixed on the rig, ``X_cam = R X_rig + t``
(``T_cam_rig``), so for the rig's screw ``τ`` in the rig frame (body-frame convention,
``docs/conventions.md``)::

    τ_cam = Ad(T_cam_rig) τ,     Ad(T) = [[R, [t]× R], [0, R]]     (se3.adjoint)

and the feature's matrix against the rig screw is ``L_cam · Ad(T_cam_rig)``. Stacking the
raw ``L_cam`` of both cameras against one screw ("stacking Jacobians improperly") mixes two
frames and is wrong as soon as the cameras are not at the rig origin.

Ordering convention for ``n`` lines seen by the two cameras with ``k`` feature components:
per-line blocks ``(..., n, 2, k, 6)`` — line-major, then ``(left, right)`` — flattened to
``(..., 2 n k, 6)``; task vectors ``(..., n, 2, k)`` flatten the same way.

Choice of the matrix (``mode``, the ``interaction`` option of the IBVS laws):
``"current"``: ``L̂ = L(s, Z)`` from the current measurement and the current stereo
reconstruction; ``"desired"``: ``L̂ = L(s*, Z*)``, constant; ``"mean"``: ``½ (L + L*)``
(Malis's choice, ViSP's ``MEAN``).
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry import plucker, se3

MODES = ("current", "desired", "mean")


def camera_frame_lines(v, w, camera) -> tuple[np.ndarray, np.ndarray]:
    """Rig-frame lines ``(..., 3)`` in the camera frame: ``v_c = R v``, ``w_c = R w + t × R v`` (eq. 3.3–3.4)."""
    return plucker.transform(camera.R, camera.t, v, w)


def twist_transform(camera) -> np.ndarray:
    """``Ad(T_cam_rig)`` (6×6): maps the rig screw ``(V, Ω)`` (rig frame) to the camera's screw."""
    return se3.adjoint(camera.T_cam_rig)


def to_rig_frame(L_cam, camera) -> np.ndarray:
    """Matrices ``(..., k, 6)`` against the camera screw → against the rig screw: ``L_cam Ad(T_cam_rig)``."""
    return np.asarray(L_cam, float) @ twist_transform(camera)


def stack(blocks) -> np.ndarray:
    """Flatten per-line, per-camera blocks ``(..., n, 2, k, c)`` into ``(..., 2 n k, c)``
    (``c = 6`` for matrices; use :func:`stack_task` for task vectors)."""
    b = np.asarray(blocks, float)
    return b.reshape(b.shape[:-4] + (-1, b.shape[-1]))


def stack_task(e) -> np.ndarray:
    """Flatten per-line, per-camera task blocks ``(..., n, 2, k)`` into ``(..., 2 n k)``."""
    e = np.asarray(e, float)
    return e.reshape(e.shape[:-3] + (-1,))


def select(mode: str, current=None, desired=None) -> np.ndarray:
    """The matrix used by the law: ``current``, ``desired`` or their ``mean`` (broadcast)."""
    if mode == "current":
        return np.asarray(current, float)
    if mode == "desired":
        return np.asarray(desired, float)
    if mode == "mean":
        return 0.5 * (np.asarray(current, float) + np.asarray(desired, float))
    raise ConfigError(f"interaction must be one of {MODES}, got {mode!r}")
