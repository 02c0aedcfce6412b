"""The stereo rig: two cameras in one rig frame, line projection and reconstruction (§2.3.4–2.3.6).

Naming: ``left`` is the camera whose centre is at negative x in the rig frame (x to the
right, y down, z forward, as in OpenCV). The thesis rig has ``t_r = −t_l = (0.1, 0, 0)``
and calls the camera with ``t = (+0.1, 0, 0)`` "right" although its centre is at
x = −0.1 m; stereovs calls that camera **left** (see ``docs/conventions.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereovs.errors import GeometryError, ReconstructionError
from stereovs.geometry import so3
from stereovs.geometry.validate import as_array, check_mode
from stereovs.geometry.vec import cross, dot, norm
from stereovs.geometry.camera import Camera, intrinsics

#: Default minimum sine of the angle between the two interpretation planes.
MIN_CONDITIONING = 1e-9


def _check_conditioning(min_conditioning) -> None:
    """``min_conditioning`` is a sine: a finite number in [0, 1)."""
    if isinstance(min_conditioning, bool) or not isinstance(min_conditioning, (int, float, np.integer, np.floating)) \
            or not np.isfinite(min_conditioning) or not 0.0 <= min_conditioning < 1.0:
        raise GeometryError(f"min_conditioning: must be a number in [0, 1) (a sine), got {min_conditioning!r}")


@dataclass(frozen=True)
class LineReconstruction:
    """Result of :meth:`StereoRig.reconstruct`, arrays with the batch shape of the input.

    ``v, w``: normalised Plücker lines in the rig frame (NaN where not valid);
    ``conditioning``: sine of the angle between the two interpretation planes (0 when the
    line is coplanar with both centres; the 3D error grows like 1/conditioning);
    ``valid``: conditioning above the threshold and both image lines finite.
    """

    v: np.ndarray
    w: np.ndarray
    conditioning: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True, eq=False)
class StereoRig:
    """Two calibrated cameras sharing the rig frame."""

    left: Camera
    right: Camera

    @classmethod
    def thesis(cls) -> "StereoRig":
        """The rig of the thesis simulations (§3.1.4): K = [[1200,0,300],[0,1200,200],[0,0,1]],
        600×400 images, R = I, centres at x = ∓0.1 m (0.2 m baseline), rig origin midway."""
        K = intrinsics(1200.0, 1200.0, 300.0, 200.0)
        I = np.eye(3)
        return cls(
            left=Camera(K, I, np.array([0.1, 0.0, 0.0]), 600, 400, "left"),
            right=Camera(K, I, np.array([-0.1, 0.0, 0.0]), 600, 400, "right"),
        )

    @property
    def cameras(self) -> tuple[Camera, Camera]:
        return (self.left, self.right)

    @property
    def baseline(self) -> float:
        """Distance between the optical centres (metres)."""
        return float(np.linalg.norm(self.left.center - self.right.center))

    def replace(self, left: Camera | None = None, right: Camera | None = None) -> "StereoRig":
        return StereoRig(left or self.left, right or self.right)

    # --- lines ----------------------------------------------------------------------------
    def project_lines(self, v, w, on_degenerate: str = "raise") -> tuple[np.ndarray, np.ndarray]:
        """Oriented image lines ``(l_left, l_right)`` of 3D lines (eq. 2.1–2.2), ``a² + b² = 1``."""
        return (
            self.left.project_lines(v, w, on_degenerate),
            self.right.project_lines(v, w, on_degenerate),
        )

    def reconstruct(self, l_left, l_right, min_conditioning: float = MIN_CONDITIONING) -> LineReconstruction:
        """Plücker lines from their two image lines (eq. 2.3–2.4), batch mode with a mask.

        With ``π = Pᵀ l = (n, d)`` the two interpretation planes, ``v ∝ n_l × n_r`` and
        ``w ∝ d_l n_r − d_r n_l`` (dual Plücker matrix ``π_l π_rᵀ − π_r π_lᵀ``), scaled so
        that ``|v| = 1``. The sign is chosen so that the line re-projects onto ``l_left``
        with its orientation: oriented image lines give oriented 3D lines.
        """
        _check_conditioning(min_conditioning)
        l_left = as_array("l_left", l_left, (3,), finite=False)
        l_right = as_array("l_right", l_right, (3,), finite=False)
        if l_left.shape != l_right.shape:
            try:
                np.broadcast_shapes(l_left.shape, l_right.shape)
            except ValueError:
                raise GeometryError(f"reconstruct: shapes do not broadcast: l_left {l_left.shape}, l_right {l_right.shape}") from None
        nl, dl = self.left.plane_parts(l_left)
        nr, dr = self.right.plane_parts(l_right)
        v = cross(nl, nr)
        w = np.empty(v.shape)
        for i in range(3):  # d_l n_r − d_r n_l, component by component (no broadcast over a 3-long axis)
            np.subtract(dl * nr[..., i], dr * nl[..., i], out=w[..., i])
        s = norm(v)
        with np.errstate(invalid="ignore", divide="ignore"):
            cond = s / (norm(nl) * norm(nr))
            valid = np.isfinite(cond) & (cond > min_conditioning)
            # orientation: moment about the left centre must agree with n_l
            c = self.left.center
            # the moment about the rig origin, w − c × v; with the left camera at the origin (the
            # rig frame's usual choice) that is w itself: the same signs, one cross product less
            sign = np.sign(dot(nl, w - cross(c, v) if c.any() else w))
            every = valid.all()  # then nothing to mask (np.where would give the same numbers)
            k = sign / s if every else np.where(valid, sign / np.where(valid, s, 1.0), np.nan)
        if not every:
            cond = np.where(np.isfinite(cond), cond, 0.0)
        k3 = k[..., None]
        v *= k3
        w *= k3
        return LineReconstruction(v, w, cond, valid)

    def reconstruct_lines(
        self, l_left, l_right, on_singular: str = "raise", min_conditioning: float = MIN_CONDITIONING
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(v, w)`` from two image lines; singular lines raise (or give NaN rows with ``"nan"``).

        A line is singular when it is coplanar with the two optical centres (§2.3.6): with a
        horizontal baseline, any horizontal line.
        """
        check_mode("on_singular", on_singular, ("raise", "nan"))
        rec = self.reconstruct(l_left, l_right, min_conditioning)
        if on_singular == "raise" and not np.all(rec.valid):
            bad = np.flatnonzero(~np.asarray(rec.valid).reshape(-1))
            raise ReconstructionError(
                f"reconstruct_lines: {bad.size} line(s) (flat indices {bad[:10].tolist()}) are coplanar "
                "with the two camera centres (e.g. parallel to the baseline) or have non-finite image "
                f"lines: conditioning {np.asarray(rec.conditioning).reshape(-1)[bad[:10]].tolist()} "
                f"≤ {min_conditioning}"
            )
        return rec.v, rec.w

    # --- epipolar geometry (needed by the SVS laws, §4.3) -----------------------------------
    def infinite_homography(self) -> np.ndarray:
        """``H∞ = M_l M_r⁻¹`` with ``M = K R``: maps right-image points at infinity to the left image.

        With the thesis's camera names swapped (its "r" is our left camera), the thesis's
        ``H∞ = M_l M_r⁻¹`` (§4.3) is the inverse of this matrix.
        """
        Ml = self.left.K @ self.left.R
        Mr = self.right.K @ self.right.R
        return Ml @ np.linalg.inv(Mr)

    def epipoles(self) -> tuple[np.ndarray, np.ndarray]:
        """Homogeneous epipoles ``(e_left, e_right)``: each camera's image of the other's centre."""
        e_l = self.left.P @ np.append(self.right.center, 1.0)
        e_r = self.right.P @ np.append(self.left.center, 1.0)
        return e_l, e_r

    def fundamental_matrix(self) -> np.ndarray:
        """``F`` with ``x_leftᵀ F x_right = 0`` for matching pixels, ``F = [e_l]× H∞``, ``‖F‖ = 1``."""
        e_l, _ = self.epipoles()
        F = so3.skew(e_l) @ self.infinite_homography()
        return F / np.linalg.norm(F)

