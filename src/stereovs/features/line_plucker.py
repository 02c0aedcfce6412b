"""Chaumette's image-line feature for a 3D line in Plücker coordinates (thesis eq. 4.1, §4.1.1).

A 3D line ``(v, w)`` of the camera frame (``|v| = 1``, ``w = P × v``, metres) projects onto
the normalised image line ``w · (x, y, 1) = 0``. The feature is that line scaled to unit
normal, ``s = L = w / Δ = (L1, L2, L3)`` with ``Δ = √(w1² + w2²)`` (so ``L1² + L2² = 1``;
``l_v = (L2, −L1, 0)`` is its image direction). It keeps the orientation of the 3D line.

With the camera's velocity screw ``(V, Ω)`` in the camera frame (``docs/conventions.md``:
``v̇ = [v]× Ω``, ``ẇ = [v]× V + [w]× Ω``), differentiating ``L = w/Δ`` gives::

    L̇ = P ( [v]× V / Δ + [L]× Ω ),     P = I − L (L1, L2, 0)

i.e. the ``3 × 6`` interaction matrix ``L_s = [P [v]× / Δ,  P [L]×]``. Written out with
``L1² + L2² = 1``::

    L_s(1) = [ −L1L2 v3/Δ,  −L2² v3/Δ,  (L1L2 v1 + L2² v2)/Δ  |  −L1L2L3,  −L2² L3,  L2 ]
    L_s(2) = [  L1² v3/Δ,    L1L2 v3/Δ, −(L1L2 v2 + L1² v1)/Δ |   L1² L3,   L1L2L3, −L1 ]
    L_s(3) = [ −(v2 + L2L3 v3)/Δ, (v1 + L1L3 v3)/Δ, (L2L3 v1 − L1L3 v2)/Δ | −L2(1+L3²), L1(1+L3²), 0 ]

This is the printed eq. 4.1 with every entry's sign changed — the thesis writes the motion of
the scene in front of a fixed camera (eq. 2.5–2.6), the opposite of our screw — and one typo
corrected: the ``Ω_x`` entry of the printed ``L_I(2)`` reads ``L1² L3`` where the derivation
(in the thesis's sign) gives ``−L1² L3``. Every other printed entry agrees with the
derivation up to the global sign (checked against finite differences in
``tests/control/test_features.py``). The rows are dependent (``L1 L̇1 + L2 L̇2 = 0``): the
matrix has rank 2 for a line of general position.

The matrix needs the 3D line: its camera-frame direction ``v`` and ``Δ`` (metres, the
distance-like scale of the moment), which the IBVS laws take from the stereo reconstruction
(current) or the target (desired). ``Δ = 0`` (a line through the optical centre, or one
lying in the plane ``Z = 0`` whose image is the line at infinity) is degenerate.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry import so3
from stereovs.geometry.validate import check_mode

EPS = 1e-12


def feature(v, w, on_degenerate: str = "raise") -> np.ndarray:
    """``L = w / √(w1² + w2²)`` of camera-frame lines ``(v, w)``, ``(..., 3)`` (dimensionless).

    ``Δ = 0`` raises GeometryError (``"raise"``) or gives NaN (``"nan"``).
    """
    check_mode("on_degenerate", on_degenerate, ("raise", "nan"))
    w = np.asarray(w, float)
    delta = np.hypot(w[..., 0], w[..., 1])
    bad = ~(delta > EPS * np.maximum(np.linalg.norm(np.asarray(v, float), axis=-1), 1.0))
    if on_degenerate == "raise" and np.any(bad):
        raise GeometryError(
            f"line_plucker.feature: {int(np.count_nonzero(bad))} line(s) with w1 = w2 = 0: through the optical "
            "centre or in the plane Z = 0 (no image line)"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        return w / np.where(bad, np.nan, delta)[..., None]


def from_image_lines(l_px, camera) -> np.ndarray:
    """The feature of image lines in pixels (``a² + b² = 1``): ``Kᵀ l`` scaled to ``L1² + L2² = 1``."""
    m = np.asarray(l_px, float) @ camera.K
    n = np.hypot(m[..., 0], m[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        return m / np.where(n > 0, n, np.nan)[..., None]


def error(s, s_star) -> np.ndarray:
    """Task ``e = L − L*`` of consistently oriented features ``(..., 3)``."""
    return np.asarray(s, float) - np.asarray(s_star, float)


def interaction(l, v, delta, on_degenerate: str = "raise") -> np.ndarray:
    """Interaction matrices ``(..., 3, 6)`` of ``L`` (columns ``(V, Ω)``, camera frame), eq. 4.1 in
    our sign convention (module docstring).

    ``l (..., 3)``: the feature ``L`` (normalised, ``L1² + L2² = 1``, oriented like ``v``);
    ``v (..., 3)``: unit direction of the 3D line in the camera frame; ``delta (...)``:
    ``Δ = √(w1² + w2²)`` (metres). ``Δ ≤ 0`` raises GeometryError or gives NaN.
    """
    check_mode("on_degenerate", on_degenerate, ("raise", "nan"))
    l = np.asarray(l, float)
    v = np.asarray(v, float)
    delta = np.asarray(delta, float)
    bad = ~(delta > EPS)
    if on_degenerate == "raise" and np.any(bad):
        raise GeometryError(
            f"line_plucker.interaction: {int(np.count_nonzero(bad))} line(s) with Δ = 0 (through the optical "
            "centre or with no image line)"
        )
    P = np.eye(3) - l[..., :, None] * np.concatenate([l[..., :2], np.zeros(l.shape[:-1] + (1,))], axis=-1)[..., None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / np.where(bad, np.nan, delta)
    LV = (P @ so3.skew(v)) * inv[..., None, None]
    LW = P @ so3.skew(l)
    return np.where(bad[..., None, None], np.nan, np.concatenate([LV, LW], axis=-1))


def interaction_from_line(v, w, on_degenerate: str = "raise") -> np.ndarray:
    """``(..., 3, 6)`` matrices at camera-frame lines ``(v, w)`` (``|v| = 1``), with ``L = w/Δ``."""
    w = np.asarray(w, float)
    l = feature(v, w, on_degenerate)
    return interaction(l, v, np.hypot(w[..., 0], w[..., 1]), on_degenerate)

