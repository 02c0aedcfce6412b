"""The ``(ρ, θ)`` image-line feature (thesis eq. 4.2, Chaumette 1990; ViSP's ``vpFeatureLine``).

A line of the image is ``x cos θ + y sin θ − ρ = 0`` in *normalised* image coordinates
(``(x, y, 1) ∝ K⁻¹ (u, v, 1)``, dimensionless). Its interaction matrix needs a plane
``A X + B Y + C Z + D = 0`` of the camera frame (metres) that contains the 3D line, with
``D ≠ 0`` (the plane must not pass through the optical centre)::

    λ_ρ = (A ρ cos θ + B ρ sin θ + C) / D        λ_θ = (A sin θ − B cos θ) / D
    L_ρ = [ λ_ρ cθ,  λ_ρ sθ, −λ_ρ ρ,  (1+ρ²) sθ, −(1+ρ²) cθ,  0 ]
    L_θ = [ λ_θ cθ,  λ_θ sθ, −λ_θ ρ,  −ρ cθ,      −ρ sθ,      −1 ]

columns ``(V, Ω)``, the camera's own velocity screw in the camera frame (m and rad per unit
time), the convention of ``docs/conventions.md``. ``λ_ρ = −1/Z₀`` is minus the inverse
depth of the line's point ``(ρ cθ, ρ sθ)`` (the foot of the perpendicular from the principal
point) and ``λ_θ`` the derivative of ``1/Z`` along the image direction ``(−sθ, cθ)``: both
depend on the 3D line only, not on which admissible plane is chosen (checked in the tests).

Differences with the printed eq. 4.2: the thesis prints ``λ_θ cos θ`` twice in ``L_θ`` (the
second is ``λ_θ sin θ``) and gives λ through a two-plane representation ``(a_i, b_i, c_i, d_i)``
of the line, ``λ_ρ = [(c₂a₁ − c₁a₂) cθ + (c₂b₁ − c₁b₂) sθ]/√(A² + B²)``,
``λ_θ = (a₂b₁ − a₁b₂)/√(A² + B²)``. Those agree with the single-plane form above when the
planes are ordered so that the interpretation plane ``(A, B, C) = d₂π₁ − d₁π₂`` equals
``√(A² + B²) (cos θ, sin θ, −ρ)`` (the definition of ``(ρ, θ)`` from the planes). Unlike the
thesis's own eq. 4.1 and 4.4, this literature matrix is already in the camera-velocity
convention, i.e. ours: apart from the typo it is right (checked against finite differences of
the projection in ``tests/control/test_features.py``).

Angle convention (``convention`` argument): ``"oriented"`` (default) keeps the orientation of
the given image line ``l = (a, b, c)``: ``θ = atan2(b, a) ∈ (−π, π]``, ``ρ = −c`` (``ρ`` may
be negative), so that consistently oriented current and desired lines give small errors with
no jump when a line crosses the principal point; ``"positive_rho"`` flips the line so that
``ρ ≥ 0`` (the Hough / ViSP-tracker convention; ``θ`` then jumps by π when the line crosses
the principal point). The pair ``(ρ, θ)`` and ``(−ρ, θ + π)`` is the same line; the
interaction matrix is consistent with both (``L_ρ`` changes sign, ``L_θ`` does not).
The error wraps the angle difference into ``(−π, π]``.

Choice of the plane (:func:`plane_through_line`): for a line ``(v, w)`` in the camera frame
the interpretation plane ``(w, 0)`` passes through the centre (``D = 0``) and is *not*
admissible. We use the plane containing the line and perpendicular to the interpretation
plane: its normal is the direction ``P₀/d`` from the centre to the closest point
``P₀ = v × w`` of the line (``d = |w|``), so ``(A, B, C, D) = (P₀/d, −d)``; ``D = −d`` vanishes
only for a line through the optical centre, which has no image line anyway.
"""

from __future__ import annotations

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry.validate import check_mode

CONVENTIONS = ("oriented", "positive_rho")

#: Relative tolerance under which ``|D|`` (or the image-line normal) counts as zero.
EPS = 1e-12


def wrap_angle(a) -> np.ndarray:
    """Angles wrapped into ``(−π, π]`` (radians)."""
    a = np.asarray(a, float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def from_normalized(l, convention: str = "oriented") -> np.ndarray:
    """``s = (ρ, θ)`` of normalised image lines ``l = (a, b, c)`` (``a x + b y + c = 0``), ``(..., 2)``.

    ``l`` need not be scaled; it is divided by ``√(a² + b²)``. ``θ = atan2(b, a)`` (rad),
    ``ρ = −c`` (dimensionless); ``"positive_rho"`` first flips ``l`` so that ``c ≤ 0``.
    A line with ``a = b = 0`` (the line at infinity) gives NaN.
    """
    check_mode("convention", convention, CONVENTIONS)
    l = np.asarray(l, float)
    n = np.hypot(l[..., 0], l[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        l = l / np.where(n > 0, n, np.nan)[..., None]
    if convention == "positive_rho":
        l = np.where((l[..., 2] > 0)[..., None], -l, l)
    return np.stack([-l[..., 2], np.arctan2(l[..., 1], l[..., 0])], axis=-1)


def to_normalized(s) -> np.ndarray:
    """Normalised image lines ``(cos θ, sin θ, −ρ)`` of features ``s = (ρ, θ)``, ``(..., 3)``."""
    s = np.asarray(s, float)
    return np.stack([np.cos(s[..., 1]), np.sin(s[..., 1]), -s[..., 0]], axis=-1)


def from_image_lines(l_px, camera, convention: str = "oriented") -> np.ndarray:
    """``(ρ, θ)`` of image lines in pixels (``a² + b² = 1``, e.g. from ``Camera.project_lines``).

    The normalised line is ``Kᵀ l`` (a positive rescaling, so the orientation is kept).
    """
    return from_normalized(np.asarray(l_px, float) @ camera.K, convention)


def feature(v, w, convention: str = "oriented") -> np.ndarray:
    """``(ρ, θ)`` of the image of lines ``(v, w)`` given in the camera frame: the normalised
    image line is the moment ``w`` (``w · (x, y, 1) = 0``), oriented like the line."""
    return from_normalized(np.asarray(w, float), convention)


def error(s, s_star) -> np.ndarray:
    """Task ``e = (ρ − ρ*, wrap(θ − θ*))`` of features ``(..., 2)``; the angle part in ``(−π, π]``."""
    s = np.asarray(s, float)
    s_star = np.asarray(s_star, float)
    return np.stack([s[..., 0] - s_star[..., 0], wrap_angle(s[..., 1] - s_star[..., 1])], axis=-1)


def plane_through_line(v, w, on_degenerate: str = "raise") -> np.ndarray:
    """An admissible plane ``(A, B, C, D)`` (camera frame, ``|(A, B, C)| = 1``, metres) through
    the lines ``(v, w)`` (camera frame, ``|v| = 1``): the plane perpendicular to the
    interpretation plane, ``(P₀/d, −d)`` with ``P₀ = v × w`` and ``d = |w|`` (see the module
    docstring). A line through the optical centre (``d = 0``) has no such plane: GeometryError
    (``"raise"``) or a NaN row (``"nan"``).
    """
    check_mode("on_degenerate", on_degenerate, ("raise", "nan"))
    v = np.asarray(v, float)
    w = np.asarray(w, float)
    P0 = np.cross(v, w)
    d = np.linalg.norm(w, axis=-1)
    bad = ~(d > EPS * np.maximum(np.linalg.norm(v, axis=-1), 1.0))
    if on_degenerate == "raise" and np.any(bad):
        raise GeometryError(
            f"plane_through_line: {int(np.count_nonzero(bad))} line(s) pass through the optical centre "
            "(|w| = 0): every plane through them has D = 0"
        )
    ds = np.where(bad, np.nan, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.concatenate([P0 / ds[..., None], -ds[..., None]], axis=-1)


def interaction(rho, theta, plane, on_degenerate: str = "raise") -> np.ndarray:
    """Interaction matrices ``(..., 2, 6)`` of ``(ρ, θ)`` (rows ``L_ρ``, ``L_θ``; columns ``(V, Ω)``
    of the camera, camera frame), eq. 4.2 in ViSP's form (module docstring).

    ``rho, theta (...)``: the feature (dimensionless, radians); ``plane (..., 4)``: a plane
    ``(A, B, C, D)`` of the camera frame containing the 3D line, ``D ≠ 0`` (metres). A plane
    with ``D = 0`` (through the optical centre, e.g. the interpretation plane) raises
    GeometryError (``"raise"``) or gives NaN matrices (``"nan"``).
    """
    check_mode("on_degenerate", on_degenerate, ("raise", "nan"))
    rho = np.asarray(rho, float)
    theta = np.asarray(theta, float)
    plane = np.asarray(plane, float)
    A, B, C, D = (plane[..., i] for i in range(4))
    scale = np.linalg.norm(plane[..., :3], axis=-1)
    bad = ~(np.abs(D) > EPS * scale)
    if on_degenerate == "raise" and np.any(bad):
        raise GeometryError(
            f"line_rho_theta.interaction: {int(np.count_nonzero(bad))} plane(s) with D = 0 pass through the "
            "optical centre (the interpretation plane is one): use a plane containing the line with D ≠ 0, "
            "e.g. plane_through_line(v, w)"
        )
    Ds = np.where(bad, np.nan, D)
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        lr = (A * rho * c + B * rho * s + C) / Ds
        lt = (A * s - B * c) / Ds
    r2 = 1.0 + rho * rho
    z = np.zeros(np.broadcast_shapes(lr.shape, rho.shape))
    Lr = np.stack(np.broadcast_arrays(lr * c, lr * s, -lr * rho, r2 * s, -r2 * c, z), axis=-1)
    Lt = np.stack(np.broadcast_arrays(lt * c, lt * s, -lt * rho, -rho * c, -rho * s, z - 1.0), axis=-1)
    return np.where(bad[..., None, None], np.nan, np.stack([Lr, Lt], axis=-2))


def interaction_from_line(v, w, convention: str = "oriented", on_degenerate: str = "raise") -> np.ndarray:
    """``(..., 2, 6)`` matrices at the image of lines ``(v, w)`` (camera frame), with the plane of
    :func:`plane_through_line`."""
    s = feature(v, w, convention)
    return interaction(s[..., 0], s[..., 1], plane_through_line(v, w, on_degenerate), on_degenerate)


# --- both cameras of a rig at once, batch-last kernels (stereovs.features.stacking) -----------
def stereo_features(l_left, l_right, rc, out=None, work=None) -> np.ndarray:
    """``(ρ, θ)`` (oriented) of the image lines ``(B, n, 3)`` (pixels) of both cameras of the rig
    constants ``rc`` (:class:`stereovs.features.stacking.RigConstants`), ``(B, n, 2, 2)``:
    :func:`from_image_lines` by components, the batch-first view of the batch-last array
    ``out (2, 2, n, B)`` (allocated if None; ``work`` a scratch workspace or None)."""
    from stereovs.features.stacking import image_lines_times_K

    m0, m1, m2 = image_lines_times_K(l_left, l_right, rc, work)
    n = np.hypot(m0, m1)
    n = np.where(n > 0, n, np.nan)
    if out is None:
        out = np.empty((2,) + n.shape)
    np.negative(m2 / n, out=out[0])
    np.arctan2(m1 / n, m0 / n, out=out[1])
    return out.T


def stereo_error(s, s_star, out=None) -> np.ndarray:
    """:func:`error` of features ``s (B, n, 2, 2)`` against ``s* (n, 2, 2)``, written into ``out``
    (a ``(B, n, 2, 2)`` array, allocated if None)."""
    s = np.asarray(s, float)
    s_star = np.asarray(s_star, float)
    if out is None:
        out = np.empty(np.broadcast_shapes(s.shape, s_star.shape))
    np.subtract(s[..., 0], s_star[..., 0], out=out[..., 0])
    out[..., 1] = wrap_angle(s[..., 1] - s_star[..., 1])
    return out


def stereo_rig_interaction(v, w, s, rc, out=None) -> np.ndarray:
    """Matrices ``(B, n, 2, 2, 6)`` of the features ``s = (ρ, θ) (B, n, 2, 2)`` of both cameras at
    the rig-frame lines ``(v, w) (B, n, 3)`` (``|v| = 1``), against the rig screw: eq. 4.2
    (:func:`interaction`) with the plane of :func:`plane_through_line`, times ``Ad(T_cam_rig)``,
    written directly in the rig frame (a batch-first view of a batch-last array).

    With ``c`` the camera centre, ``w' = w − c × v`` (``R w'`` the camera-frame moment,
    ``d = |w'|``), ``g = v × w'`` (``R g = P₀``), ``a = Rᵀ(cθ, sθ, 0)``, ``b = Rᵀ(sθ, −cθ, 0)``,
    ``z = Rᵀ(0, 0, 1)``, ``ℓ = a − ρ z = Rᵀ(cθ, sθ, −ρ)`` and ``y = ρ a + z``::

        λ_ρ = −g·y / d²,   λ_θ = −g·b / d²
        L_ρ Ad = [ λ_ρ ℓ,  λ_ρ (c × ℓ) + (1 + ρ²) b ]
        L_θ Ad = [ λ_θ ℓ,  λ_θ (c × ℓ) − y ]

    (``ℓ_cam [t]× R = (Rᵀ ℓ_cam) × (Rᵀ t)`` and ``Rᵀ t = −c``). A line through a camera's
    centre (``d ≤ 1e-12 max(|v|, 1)``) gives a NaN matrix. The result is the batch-first view
    of the batch-last array ``out (6, 2, 2, n, B)`` (columns, rows, cameras, lines, runs;
    allocated if None, may be the transposed view of a batch-first array).
    """
    from stereovs.features.stacking import batch_last, moments_about_centres

    vT, sT = batch_last(v), batch_last(s)  # (3, n, B), (2, 2, n, B)
    rho, theta = sT
    ct, st = np.cos(theta), np.sin(theta)
    wp = moments_about_centres(vT, batch_last(w), rc)
    v0, v1, v2 = vT
    g = (v1 * wp[2] - v2 * wp[1], v2 * wp[0] - v0 * wp[2], v0 * wp[1] - v1 * wp[0])
    d2 = wp[0] * wp[0] + wp[1] * wp[1] + wp[2] * wp[2]
    bad = ~(np.sqrt(d2) > EPS * np.maximum(np.sqrt(v0 * v0 + v1 * v1 + v2 * v2), 1.0))
    inv = -1.0 / np.where(bad, np.nan, d2)
    a = [rc.r(0, j) * ct + rc.r(1, j) * st for j in range(3)]
    b = [rc.r(0, j) * st - rc.r(1, j) * ct for j in range(3)]
    ell = [a[j] - rho * rc.r(2, j) for j in range(3)]
    y = [rho * a[j] + rc.r(2, j) for j in range(3)]
    lr = (g[0] * y[0] + g[1] * y[1] + g[2] * y[2]) * inv
    lt = (g[0] * b[0] + g[1] * b[1] + g[2] * b[2]) * inv
    r2 = 1.0 + rho * rho
    c = [rc.c(j) for j in range(3)]
    if out is None:
        out = np.empty((6, 2) + rho.shape)  # (6 columns, 2 rows, 2, n, B)
    for j in range(3):
        i, k = (j + 1) % 3, (j + 2) % 3
        cl = c[i] * ell[k] - c[k] * ell[i]
        np.multiply(lr, ell[j], out=out[j, 0])
        np.multiply(lt, ell[j], out=out[j, 1])
        np.add(lr * cl, r2 * b[j], out=out[3 + j, 0])
        np.subtract(lt * cl, y[j], out=out[3 + j, 1])
    return out.T
