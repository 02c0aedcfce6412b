"""Pinhole camera ``(K, R, t)`` with ``X_cam = R X_rig + t`` (thesis §2.3.4).

Image lines are homogeneous 3-vectors ``l = (a, b, c)`` in pixels, ``a x + b y + c = 0``,
normalised to ``a² + b² = 1`` so that ``l·(x, y, 1)`` is a signed distance in pixels.
Projected lines are *oriented*: for a 3D line oriented by ``v``, ``l ∝ p1 × p2`` with a
positive factor, where ``p1 → p2`` are the images of two points ordered along ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry import so3
from stereovs.geometry.validate import as_array, check_mode, check_plucker
from stereovs.geometry.vec import rows_times


def intrinsics(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> np.ndarray:
    """The 3×3 intrinsic matrix ``K`` (pixels)."""
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _validate_camera(name: str, K: np.ndarray, R: np.ndarray, t: np.ndarray, width, height):
    if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
        raise GeometryError(f"camera {name}: K and R must be 3×3 and t of length 3")
    for key, a in (("K", K), ("R", R), ("t", t)):
        if not np.all(np.isfinite(a)):
            raise GeometryError(f"camera {name}: {key} contains NaN or infinite values")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GeometryError(f"camera {name}: focal lengths must be > 0, got fx={K[0,0]}, fy={K[1,1]}")
    if abs(K[1, 0]) + abs(K[2, 0]) + abs(K[2, 1]) > 0 or abs(K[2, 2] - 1.0) > 1e-12:
        raise GeometryError(f"camera {name}: K must be upper triangular with K[2,2] = 1, got {K.tolist()}")
    if not so3.is_rotation(R, 1e-6):
        raise GeometryError(f"camera {name}: R is not a rotation matrix (orthonormal, det +1)")
    if not (int(width) > 0 and int(height) > 0):
        raise GeometryError(f"camera {name}: image size must be positive, got {width}×{height}")


def pixels_from_homogeneous(h) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``h[:2] / h[2]`` ``(..., 2)`` (NaN where the depth ``h[2] ≤ 0``) and depths ``(...)``
    of homogeneous image points ``(..., 3)``."""
    z = h[..., 2]
    px = np.empty(h.shape[:-1] + (2,))
    with np.errstate(invalid="ignore", divide="ignore"):
        zs = np.where(z > 0, z, np.nan)
        np.divide(h[..., 0], zs, out=px[..., 0])
        np.divide(h[..., 1], zs, out=px[..., 1])
    return px, z


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated pinhole camera in the rig frame.

    ``K`` intrinsics (pixels), ``R, t`` the rig-to-camera transform (``X_cam = R X + t``,
    metres), ``width × height`` the image size in pixels. Pixel ``(0, 0)`` is the centre of
    the top-left pixel (OpenCV's convention).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int = 600
    height: int = 400
    name: str = "camera"

    def __post_init__(self):
        K = np.array(self.K, dtype=float)
        R = np.array(self.R, dtype=float)
        t = np.array(self.t, dtype=float).reshape(-1)
        _validate_camera(self.name, K, R, t, self.width, self.height)
        for key, a in (("K", K), ("R", R), ("t", t)):
            a.setflags(write=False)
            object.__setattr__(self, key, a)
        Kinv = np.linalg.inv(K)
        Kinv.setflags(write=False)
        object.__setattr__(self, "_Kinv", Kinv)
        # Rows of (K⁻ᵀ R) and K⁻ᵀ[t]×R: project_lines is l = K⁻ᵀ(R w + t × R v) = A w + B v.
        A = Kinv.T @ R
        B = Kinv.T @ so3.skew(t) @ R
        object.__setattr__(self, "_A", A)
        object.__setattr__(self, "_B", B)
        object.__setattr__(self, "_KR_T", (K @ R).T.copy())  # X @ _KR_T + _Kt = K (R X + t)
        object.__setattr__(self, "_Kt", K @ t)
        P = K @ np.hstack([R, t[:, None]])  # lᵀ P = (Kᵀ l)ᵀ [R | t]
        P.setflags(write=False)
        object.__setattr__(self, "_P", P)

    # --- geometry -------------------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """Optical centre in the rig frame, ``−Rᵀ t`` (metres)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """3×4 projection matrix ``K [R | t]`` (read-only)."""
        return self._P

    @property
    def T_cam_rig(self) -> np.ndarray:
        from stereovs.geometry import se3

        return se3.make(self.R, self.t)

    def replace(self, **changes) -> "Camera":
        """A copy with some fields changed (validated again)."""
        fields = dict(K=self.K, R=self.R, t=self.t, width=self.width, height=self.height, name=self.name)
        fields.update(changes)
        return Camera(**fields)

    # --- points ---------------------------------------------------------------------------
    def to_camera(self, X) -> np.ndarray:
        """Rig-frame points ``(..., 3)`` into the camera frame."""
        return as_array("X", X, (3,), finite=False) @ self.R.T + self.t

    def project_points(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` and depths ``(...)`` (metres along the optical axis) of points.

        Points at or behind the centre (depth ≤ 0) get NaN pixels; check ``depth > 0``.
        """
        return pixels_from_homogeneous(self.homogeneous_points(X))

    def homogeneous_points(self, X) -> np.ndarray:
        """Homogeneous image points ``h = K (R X + t)`` ``(..., 3)`` of rig-frame points: pixels
        ``h[:2] / h[2]``, depth ``h[2]`` (one matrix product for the whole batch)."""
        X = as_array("X", X, (3,))
        h = rows_times(X, self._KR_T)
        h += self._Kt
        return h

    def in_image(self, px, margin: float = 0.0) -> np.ndarray:
        """True where pixels lie inside the image (with ``margin`` pixels kept free)."""
        px = as_array("px", px, (2,), finite=False)
        x, y = px[..., 0], px[..., 1]
        ok = (x >= -0.5 + margin) & (x <= self.width - 0.5 - margin)
        ok &= (y >= -0.5 + margin) & (y <= self.height - 0.5 - margin)
        return ok & np.isfinite(x) & np.isfinite(y)

    # --- lines ----------------------------------------------------------------------------
    def project_lines(self, v, w, on_degenerate: str = "raise") -> np.ndarray:
        """Image lines of 3D lines (eq. 2.1): ``l ∝ K⁻ᵀ (R w + t × R v)``, ``a² + b² = 1``.

        A line through the optical centre projects to a point, not a line: it raises
        GeometryError (``on_degenerate="raise"``) or gives a NaN row (``"nan"``). Input that is
        not a line — wrong shape, ``v = 0``, or ``v·w ≠ 0`` — always raises GeometryError.
        """
        check_mode("on_degenerate", on_degenerate, ("raise", "nan"))
        v, w = check_plucker(f"project_lines ({self.name})", v, w)
        l = w @ self._A.T + v @ self._B.T
        n = np.sqrt(l[..., 0] * l[..., 0] + l[..., 1] * l[..., 1])
        scale = np.maximum(np.abs(w).max(axis=-1), np.abs(v).max(axis=-1))
        bad = ~(n > 1e-12 * np.maximum(scale, 1e-300) / max(self.K[0, 0], self.K[1, 1]))
        if on_degenerate == "raise" and np.any(bad):
            raise GeometryError(
                f"project_lines ({self.name}): {int(np.count_nonzero(bad))} line(s) pass through the "
                "optical centre or are not finite: they project to a point"
            )
        return l / np.where(bad, np.nan, n)[..., None]

    def interpretation_plane(self, l) -> np.ndarray:
        """Back-projected plane ``π = Pᵀ l = (Rᵀ Kᵀ l, tᵀ Kᵀ l)`` of image lines, ``(..., 4)``, rig frame.

        The normal part ``n`` is the moment of the line about the optical centre
        (``n ∝ (P − C) × v``), with the orientation of ``l``.
        """
        return rows_times(as_array("l", l, (3,), finite=False), self._P)

    def plane_parts(self, l) -> tuple[np.ndarray, np.ndarray]:
        """The normal ``n = Rᵀ Kᵀ l`` ``(..., 3)`` and offset ``d = tᵀ Kᵀ l`` ``(...)`` of
        :meth:`interpretation_plane` (views of it)."""
        pi = self.interpretation_plane(l)
        return pi[..., :3], pi[..., 3]

    def normalized_lines(self, l) -> np.ndarray:
        """Image lines in normalised coordinates, ``Kᵀ l`` scaled to ``a² + b² = 1``."""
        m = as_array("l", l, (3,), finite=False) @ self.K
        return m / np.hypot(m[..., 0], m[..., 1])[..., None]
