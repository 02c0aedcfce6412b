"""Joint measurements and the Rodrigues correction of an articulated object (thesis §3.6).

Batch-first helpers for :mod:`stereovs.control.articulated` (and any law that needs the
joints of a chain of lines): the signed joint angle measured from two reconstructed lines
(eq. 3.21–3.24), the measured joint axis, and the rotation of lines about an axis *line*
(the Rodrigues correction of §3.6.1).

Assumption of the measurement (thesis Fig. 3.22, §3.6.4): the joint axis ``Z_i`` is
perpendicular to the two lines it joins **and meets both of them** (the bars are hinged on
the axis). Then the axis is the common perpendicular of the two lines: its direction is
``±(v_a × v_b)/|v_a × v_b|`` and it passes through their closest points ``m_a, m_b``
(eq. 3.9–3.10; ``m_a = m_b`` when the lines intersect). A joint whose axis is perpendicular
to the lines but does not meet them (an offset crank) cannot be located from the two lines
alone; the measured axis would then be wrong.

These are geometric relations, not kinematics: none of them depends on the velocity sign
convention of ``docs/conventions.md``.
"""

from __future__ import annotations

import numpy as np

from stereovs.geometry import plucker, vec

#: Default minimum ``|v_a × v_b|`` (sine of the joint angle) below which a joint is singular.
MIN_JOINT_SINE = 1e-3


def _clean(x):
    return np.where(np.isfinite(x), x, 0.0)


def joint_measurement(va, wa, vb, wb, sign, min_sine: float = MIN_JOINT_SINE):
    """Signed joint angle, axis and a point on the axis from two lines ``(B, 3)`` each.

    ``ψ = atan2(s |v_a × v_b|, v_a · v_b)`` (radians, in ``]−π, π]``) with ``s = sign`` (±1, the
    target's ``joint_axis_sign``); ``Z = s (v_a × v_b)/|v_a × v_b|`` (unit, rig frame), so that
    ``ψ`` is the angle from ``v_a`` to ``v_b`` measured positively about ``Z``; ``P``, the
    midpoint of the closest points of the two lines (metres, rig frame), is on the axis.

    Returns ``(ψ (B,), Z (B, 3), P (B, 3), singular (B,))``; ``singular`` where the lines are
    (nearly) parallel, ``|v_a × v_b| < min_sine`` (the axis is undefined, ψ ≈ 0 or π), or not
    finite. Singular runs get ``ψ = 0``, ``Z = (0, 0, 1)``, ``P = 0``.
    """
    finite = np.all(np.isfinite(va) & np.isfinite(wa) & np.isfinite(vb) & np.isfinite(wb), axis=-1)
    if not finite.all():  # else the lines are their own clean copies
        va, wa, vb, wb = _clean(va), _clean(wa), _clean(vb), _clean(wb)
    # vec.cross / vec.norm / vec.dot: the bits of np.cross / np.linalg.norm / np.sum(a * b, -1)
    c = vec.cross(va, vb)
    sn = vec.norm(c)
    cs = vec.dot(va, vb)
    s = np.asarray(sign, float)
    singular = ~finite | ~(sn >= min_sine)
    psi = np.where(singular, 0.0, np.arctan2(s * sn, cs))
    Z = np.where(singular[..., None], np.array([0.0, 0.0, 1.0]), s[..., None] * c / np.where(singular, 1.0, sn)[..., None])
    m_a, m_b, _ = plucker.closest_feet(va, wa, vb, wb, cs, checked=False)
    P = np.where(singular[..., None], 0.0, 0.5 * (m_a + m_b))
    return psi, Z, P, singular


def rotate_lines_about_axis(v, w, Z, P, angle):
    """Rotate lines ``(B, m, 3)`` by ``angle (B,)`` (radians) about the axis line through
    ``P (B, 3)`` with unit direction ``Z (B, 3)`` (Rodrigues' formula of §3.6.1).

    Points move as ``X ↦ R (X − P) + P`` with ``R = exp(angle [Z]×)``, i.e.
    ``R x = x cos φ + (Z × x) sin φ + (Zᵀx) Z (1 − cos φ)``; hence
    ``v' = R v`` and ``w' = R (w − P × v) + P × v'`` (the moment is taken about ``P``, rotated,
    and moved back to the origin). With ``P = 0`` this is the formula printed in §3.6.1,
    which rotates ``w`` about the axis through the rig origin.
    """
    Z = np.asarray(Z, float)[..., None, :]
    P = np.asarray(P, float)[..., None, :]
    c = np.cos(angle)[..., None, None]
    s = np.sin(angle)[..., None, None]

    def rot(x):
        return x * c + vec.cross(Z, x) * s + vec.dot(Z, x)[..., None] * Z * (1.0 - c)

    v2 = rot(v)
    w2 = rot(w - vec.cross(P, v)) + vec.cross(P, v2)
    return v2, w2
