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

Batched kernels (:class:`RigConstants`, :func:`batch_last`, :func:`moments_about_centres`,
:func:`image_lines_times_K`): the laws build the features and matrices of *both* cameras in
the rig frame at once, by components, each formula one numpy operation over *batch-last*
arrays ``(2, n, B)`` (camera, line, run; the cameras' constants broadcast as ``(2, 1, 1)``)
instead of stacks of small matrix products and broadcast temporaries. A kernel returns its
result as the batch-first view ``(B, n, 2, k[, 6])`` of its batch-last array.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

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



@dataclass(frozen=True, eq=False)
class RigConstants:
    """The two cameras' constants stacked along a camera axis ``(left, right)``:
    ``R (2, 3, 3)`` and ``t (2, 3)`` (rig to camera, ``X_cam = R X + t``), ``center (2, 3)``
    (rig frame, metres), ``K (2, 3, 3)``, ``Minv_t = K⁻ᵀ R (2, 3, 3)`` and
    ``Ad = Ad(T_cam_rig) (2, 6, 6)`` (:func:`twist_transform`).

    Batch-last accessors for the kernels: ``r(i, j)``, ``c(j)``, ``k(i, j)`` are one entry for
    both cameras as ``(2, 1, 1)`` arrays, which broadcast against per-camera arrays
    ``(2, n, B)``; ``r_rows(j)`` and ``minv_t_rows(j)`` are column ``j`` for the three rows
    ``(3, 2, 1, 1)``, against per-camera, per-row arrays ``(3, 2, n, B)``.
    """

    R: np.ndarray
    t: np.ndarray
    center: np.ndarray
    K: np.ndarray
    Minv_t: np.ndarray
    Ad: np.ndarray

    @classmethod
    def from_rig(cls, rig) -> RigConstants:
        cams = rig.cameras
        R = np.stack([np.asarray(c.R, float) for c in cams])
        K = np.stack([np.asarray(c.K, float) for c in cams])
        return cls(R=R, t=np.stack([np.asarray(c.t, float) for c in cams]),
                   center=np.stack([np.asarray(c.center, float) for c in cams]), K=K,
                   Minv_t=np.linalg.inv(K).transpose(0, 2, 1) @ R, Ad=np.stack([twist_transform(c) for c in cams]))

    @cached_property
    def line_transform(self) -> np.ndarray:
        """``M (6, 12)`` with ``[v, w] M = [v_c, w_c]`` for both cameras (left then right):
        ``v_c = R v``, ``w_c = R w + t × R v`` (eq. 3.3–3.4) for row vectors."""
        M = np.zeros((6, 12))
        for c in range(2):
            R, t = self.R[c], self.t[c]
            tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
            M[:3, 6 * c:6 * c + 3] = R.T
            M[:3, 6 * c + 3:6 * c + 6] = (tx @ R).T
            M[3:, 6 * c + 3:6 * c + 6] = R.T
        return M

    def r(self, i: int, j: int) -> np.ndarray:
        return self.R[:, i, j].reshape(2, 1, 1)

    def c(self, j: int) -> np.ndarray:
        return self.center[:, j].reshape(2, 1, 1)

    def tr(self, j: int) -> np.ndarray:
        return self.t[:, j].reshape(2, 1, 1)

    def k(self, i: int, j: int) -> np.ndarray:
        return self.K[:, i, j].reshape(2, 1, 1)

    def r_rows(self, j: int) -> np.ndarray:
        return np.ascontiguousarray(self.R[:, :, j].T).reshape(3, 2, 1, 1)

    def minv_t_rows(self, j: int) -> np.ndarray:
        return np.ascontiguousarray(self.Minv_t[:, :, j].T).reshape(3, 2, 1, 1)


def batch_last(a, out=None) -> np.ndarray:
    """A batch-first array ``(B, …)`` as a contiguous batch-last one: all axes reversed
    (``(B, n, 3)`` → ``(3, n, B)``, ``(B, n, 2, k)`` → ``(k, 2, n, B)``), so that the batch is the
    innermost, contiguous axis of every elementwise operation of the kernels (numpy runs an
    operation whose last axis is 2 or 3 long, broadcast against constants, several times slower).
    ``out``: a contiguous array of the reversed shape to fill (none is allocated)."""
    a = np.asarray(a, float)
    if out is None:
        return np.ascontiguousarray(a.T)
    np.copyto(out, a.T)
    return out


def moments_about_centres(vT, wT, rc: RigConstants) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Components ``(2, n, B)`` of ``w' = w − c × v``, the moment of rig-frame lines about each
    camera's centre ``c`` in rig axes (the camera-frame moment is ``R w'``, eq. 3.4), from
    batch-last lines ``vT, wT (3, n, B)``."""
    v0, v1, v2 = vT
    w0, w1, w2 = wT
    c0, c1, c2 = rc.c(0), rc.c(1), rc.c(2)
    return w0 - (c1 * v2 - c2 * v1), w1 - (c2 * v0 - c0 * v2), w2 - (c0 * v1 - c1 * v0)


def camera_frame_lines_batched(v, w, rc: RigConstants, work=None) -> np.ndarray:
    """Rig-frame lines ``(v, w) (B, n, 3)`` in both camera frames, batch-last ``(2, 3, 2, n, B)``
    (``[v_c, w_c]``, component, camera, line, run): one BLAS product ``[v, w] M``
    (:attr:`RigConstants.line_transform`) over all the lines, rows padded to a multiple of
    :data:`ROW_MULTIPLE` (a row's result does not depend on the others), then one transposed
    copy. ``work``: a :class:`stereovs.control.lsq.Workspace` for the buffers (or None)."""
    v, w = np.asarray(v, float), np.asarray(w, float)
    B, n = v.shape[0], v.shape[1]
    rows = B * n
    padded = max(ROW_MULTIPLE, -(-rows // ROW_MULTIPLE) * ROW_MULTIPLE)
    get = (lambda name, shape: np.empty(shape)) if work is None else work.get
    X = get("lines_rig", (padded, 6))
    X[:rows, :3] = v.reshape(rows, 3)
    X[:rows, 3:] = w.reshape(rows, 3)
    X[rows:] = 0.0
    Y = np.matmul(X, rc.line_transform, out=get("lines_cam", (padded, 12)))
    out = get("lines_cam_bl", (2, 3, 2, n, B))
    np.copyto(out, Y[:rows].reshape(B, n, 2, 2, 3).transpose(3, 4, 2, 1, 0))
    return out


def image_lines_times_K(l_left, l_right, rc: RigConstants, work=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Components ``(2, n, B)`` of ``Kᵀ l`` for the batch-first image lines ``(B, n, 3)`` (pixels) of
    both cameras: the normalised image lines up to scale (``(x, y, 1) ∝ K⁻¹ (u, v, 1)``).
    ``work``: a :class:`stereovs.control.lsq.Workspace` for the stacked lines (or None)."""
    l_left, l_right = np.asarray(l_left, float), np.asarray(l_right, float)
    shape = (3, 2) + l_left.shape[-2::-1]
    lines = np.empty(shape) if work is None else work.get("image_lines", shape)  # (3, 2, n, B)
    np.copyto(lines[:, 0], l_left.T)
    np.copyto(lines[:, 1], l_right.T)
    a, b, c = lines
    return tuple(a * rc.k(0, j) + b * rc.k(1, j) + c * rc.k(2, j) for j in range(3))


#: the runs' entries of the camera-frame matrices are padded to a multiple of this before the
#: BLAS product (as :func:`stereovs.geometry.vec.rows_times` pads its rows: a run's result then
#: does not depend on the entries around it, so a run gives the same bits alone or in a batch;
#: ``tests/control/test_ibvs_kernels.py`` checks it on the machine that runs the tests)
ROW_MULTIPLE = 8


class CameraMatrices:
    """Camera-frame matrices of both cameras, batch-last, moved to the rig frame by
    ``L_cam Ad(T_cam_rig)`` as one BLAS product per camera (:func:`to_rig_frame`).

    ``cam`` is the batch-last view ``(6, k, 2, n, B)`` (columns, rows, cameras, lines, runs) a
    kernel fills entry by entry (each entry a contiguous ``(n, B)`` block per camera); the
    buffer is ``(2, 6, N)`` with the ``k n B`` entries of a column padded to ``N``, a multiple
    of :data:`ROW_MULTIPLE`, and :meth:`to_rig` computes ``Ad_cᵀ X_c`` per camera (one batched
    matrix product) and writes it into the batch-last ``(6, k, 2, n, B)`` matrices ``out``.
    ``work``: a :class:`stereovs.control.lsq.Workspace` for the two buffers (or None).
    """

    def __init__(self, B: int, n: int, k: int, work=None):
        size = k * n * B
        padded = max(ROW_MULTIPLE, -(-size // ROW_MULTIPLE) * ROW_MULTIPLE)
        get = (lambda name, shape: np.empty(shape)) if work is None else work.get
        self._X = get("camera_matrices", (2, 6, padded))
        self._Y = get("rig_matrices", (2, 6, padded))
        self._X[:, :, size:] = 0.0
        self._shape = (2, 6, k, n, B)
        self._size = size
        self.cam = self._X[:, :, :size].reshape(self._shape).transpose(1, 2, 0, 3, 4)

    def to_rig(self, rc: RigConstants, out=None) -> np.ndarray:
        """``L_cam Ad(T_cam_rig)`` per camera, batch-last ``(6, k, 2, n, B)`` (written into ``out``
        if given, e.g. a transposed view of a batch-last buffer)."""
        np.matmul(np.swapaxes(rc.Ad, 1, 2), self._X, out=self._Y)
        Y = self._Y[:, :, :self._size].reshape(self._shape).transpose(1, 2, 0, 3, 4)
        if out is None:
            return np.ascontiguousarray(Y)
        np.copyto(out, Y)
        return out

