"""The thesis's stereo line feature with observers (eq. 4.4, §4.1.2).

For a 3D line ``(v̂, ŵ)`` estimated from the two images (eq. 2.3–2.4; the "observers") and
scaled to ``|v̂| = 1`` — one common scale factor — each camera ``(K, R, t)`` (rig to camera,
``X_cam = R X + t``, centre ``c = −Rᵀ t``) has the state vector

    s = K⁻ᵀ (R ŵ + t × R v̂) = M⁻ᵀ (ŵ − c × v̂),      M = K R

the image line in pixels (eq. 2.1) with a precise scale instead of ``a² + b² = 1``. With the
rig's screw ``τ = (V, Ω)`` in the rig frame and our kinematics ``v̇ = [v]× Ω``,
``ẇ = [v]× V + [w]× Ω`` (``docs/conventions.md``)::

    ṡ = M⁻ᵀ ( [v̂]× V + ([ŵ]× − [c]× [v̂]×) Ω )

so each camera contributes the ``3 × 6`` block ``M⁻ᵀ [ [v̂]×,  [ŵ]× − [c]×[v̂]× ]``, already in
the rig frame (the centre ``c`` carries the camera-to-rig twist transformation). The printed
eq. 4.4 is ``M⁻ᵀ [ −[v̂]×,  [c]×[v̂]× − [ŵ]× ]``: the same with the opposite sign, the thesis's
velocity convention (eq. 2.5–2.6). Stacked over the two cameras, ``S = (s_left, s_right)``
has a ``6 × 6`` matrix of rank 4 (the four degrees of freedom of a line), as §4.1.2 states.

Naming: the thesis stacks ``(s_r, s_l)``; its "right" camera (``t = (+0.1, 0, 0)``) is our
*left* camera (centre at x = −0.1 m), so our ``(left, right)`` order is the thesis's order.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry import so3
from stereovs.geometry.validate import check_mode

EPS = 1e-12


def _minv_t(camera) -> np.ndarray:
    """``M⁻ᵀ = K⁻ᵀ R`` (pixels per metre on the first two rows)."""
    return np.linalg.inv(camera.K).T @ camera.R


def feature(v, w, camera, on_degenerate: str = "raise") -> np.ndarray:
    """``s = K⁻ᵀ (R w + t × R v)`` of rig-frame lines ``(v, w)`` (``|v| = 1``) in ``camera``, ``(..., 3)``.

    A line through the camera's centre has ``s = 0`` (no image line): GeometryError
    (``"raise"``) or NaN (``"nan"``).
    """
    check_mode("on_degenerate", on_degenerate, ("raise", "nan"))
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    s = (w - np.cross(camera.center, v)) @ _minv_t(camera).T
    n = np.hypot(s[..., 0], s[..., 1]) * max(camera.K[0, 0], camera.K[1, 1])
    bad = ~(n > EPS * np.maximum(np.linalg.norm(v, axis=-1), 1.0))
    if on_degenerate == "raise" and np.any(bad):
        raise GeometryError(
            f"line_stereo.feature ({camera.name}): {int(np.count_nonzero(bad))} line(s) pass through the optical "
            "centre (no image line)"
        )
    return np.where(bad[..., None], np.nan, s)


def error(s, s_star) -> np.ndarray:
    """Task ``e = s − s*`` (``(..., 3)`` per camera; consistently oriented lines)."""
    return np.asarray(s, float) - np.asarray(s_star, float)


def camera_interaction(v, w, camera) -> np.ndarray:
    """``(..., 3, 6)`` block ``M⁻ᵀ [ [v]×, [w]× − [c]×[v]× ]`` of one camera, columns the rig screw
    ``(V, Ω)`` in the rig frame (module docstring)."""
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    Mt = _minv_t(camera)
    Sv = so3.skew(v)
    LV = Mt @ Sv
    LW = Mt @ (so3.skew(w) - so3.skew(camera.center) @ Sv)
    return np.concatenate([LV, LW], axis=-1)


def interaction(v, w, rig) -> np.ndarray:
    """The stereo interaction matrix of eq. 4.4 in our sign convention, ``(..., 6, 6)``: rows
    ``(s_left, s_right)``, columns the rig screw ``(V, Ω)``; rank 4 for a line of general
    position."""
    return np.concatenate([camera_interaction(v, w, rig.left), camera_interaction(v, w, rig.right)], axis=-2)


def stereo_feature(v, w, rig, on_degenerate: str = "raise") -> np.ndarray:
    """``S = (s_left, s_right)`` of rig-frame lines, ``(..., 6)``."""
    return np.concatenate([feature(v, w, rig.left, on_degenerate), feature(v, w, rig.right, on_degenerate)], axis=-1)



# --- both cameras of a rig at once, batch-last kernels (stereovs.features.stacking) -----------
def rig_features(v, w, rc, out=None) -> np.ndarray:
    """``s = M⁻ᵀ (w − c × v)`` of rig-frame lines ``(B, n, 3)`` (``|v| = 1``) in both cameras of the
    rig constants ``rc`` (:class:`stereovs.features.stacking.RigConstants`), ``(B, n, 2, 3)``:
    :func:`feature` by components, NaN for a line through a camera's centre; the batch-first
    view of the batch-last array ``out (3, 2, n, B)`` (allocated if None)."""
    from stereovs.features.stacking import batch_last, moments_about_centres

    vT = batch_last(v)
    wp = moments_about_centres(vT, batch_last(w), rc)  # (2, n, B)
    if out is None:
        out = np.empty((3,) + wp[0].shape)
    M = rc.Minv_t
    for r in range(3):
        m0, m1, m2 = (M[:, r, i].reshape(2, 1, 1) for i in range(3))
        s = m0 * wp[0]
        s += m1 * wp[1]
        s += m2 * wp[2]
        out[r] = s
    f = np.maximum(rc.K[:, 0, 0], rc.K[:, 1, 1]).reshape(2, 1, 1)
    v0, v1, v2 = vT
    bad = ~(np.hypot(out[0], out[1]) * f > EPS * np.maximum(np.sqrt(v0 * v0 + v1 * v1 + v2 * v2), 1.0))
    np.copyto(out, np.nan, where=bad)
    return out.T


def rig_interaction(v, w, rc, out=None) -> np.ndarray:
    """The blocks ``M⁻ᵀ [ [v]×, [w]× − [c]×[v]× ]`` of both cameras, ``(B, n, 2, 3, 6)`` (columns the
    rig screw), for rig-frame lines ``(v, w) (B, n, 3)``: :func:`camera_interaction` by
    components, the batch-first view of the batch-last array ``out (6, 3, 2, n, B)``
    (allocated if None, may be the transposed view of a batch-first array). With ``m_r`` the
    rows of ``M⁻ᵀ`` (``a [v]× = a × v`` for a row ``a`` and ``[c]×[v]× = v cᵀ − (c·v) I``)::

        row r:  ( m_r × v,  m_r × w − (m_r·v) c + (c·v) m_r )
    """
    from stereovs.features.stacking import batch_last

    v0, v1, v2 = batch_last(v)  # (n, B)
    w0, w1, w2 = batch_last(w)
    c0, c1, c2 = rc.c(0), rc.c(1), rc.c(2)  # (2, 1, 1)
    cv = c0 * v0 + c1 * v1 + c2 * v2  # (2, n, B)
    if out is None:
        out = np.empty((6, 3, 2) + v0.shape)  # (6 columns, 3 rows, 2, n, B)
    M = rc.Minv_t
    for r in range(3):
        m0, m1, m2 = (M[:, r, i].reshape(2, 1, 1) for i in range(3))
        mv = m0 * v0 + m1 * v1 + m2 * v2
        np.subtract(m1 * v2, m2 * v1, out=out[0, r])
        np.subtract(m2 * v0, m0 * v2, out=out[1, r])
        np.subtract(m0 * v1, m1 * v0, out=out[2, r])
        np.add(m1 * w2 - m2 * w1 - mv * c0, cv * m0, out=out[3, r])
        np.add(m2 * w0 - m0 * w2 - mv * c1, cv * m1, out=out[4, r])
        np.add(m0 * w1 - m1 * w0 - mv * c2, cv * m2, out=out[5, r])
    return out.T
