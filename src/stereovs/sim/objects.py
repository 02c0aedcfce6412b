"""Objects made of straight edges: rigid, or a chain of links with revolute joints (§3.6).

An object is a set of segments ``(n, 2, 3)`` in the object frame, each on a *link*. Link 0
is fixed in the object frame; joint ``i`` (``i = 0 … k−1``) rotates link ``i+1`` — and
every link after it — about an axis through ``point_i`` with direction ``axis_i``, both given
in the object frame at the reference configuration (all joint angles zero). The thesis
(§3.6.4) requires each joint axis to be perpendicular to the lines it joins; then the signed
angle between the two lines about the axis is the joint angle plus a constant.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry import plucker, so3


@dataclass(frozen=True, eq=False)
class Joint:
    """A revolute joint: axis through ``point`` (m) along unit ``axis``, object frame at zero angles."""

    point: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """Segments ``(n, 2, 3)`` (metres, object frame), ``link_of_line (n,)``, and the joints."""

    segments: np.ndarray
    link_of_line: np.ndarray
    joints: tuple[Joint, ...] = ()

    def __post_init__(self):
        seg = np.asarray(self.segments, dtype=float)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3) or seg.shape[0] < 1:
            raise ConfigError(f"object.lines: expected a list of segments [[x,y,z],[x,y,z]], got shape {seg.shape}")
        if not np.all(np.isfinite(seg)):
            raise ConfigError("object.lines: contains NaN or infinite coordinates")
        lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
        if np.any(lengths < 1e-6):
            i = int(np.argmin(lengths))
            raise ConfigError(f"object.lines[{i}]: segment of zero length ({seg[i].tolist()})")
        links = np.asarray(self.link_of_line, dtype=int).reshape(-1)
        if links.shape != (seg.shape[0],):
            raise ConfigError(f"articulated.link_of_line: need one link index per line ({seg.shape[0]}), got {links.tolist()}")
        k = len(self.joints)
        if np.any(links < 0) or np.any(links > k):
            raise ConfigError(f"articulated.link_of_line: link indices must be in 0..{k}, got {links.tolist()}")
        joints = []
        for i, j in enumerate(self.joints):
            p = np.asarray(j.point, float).reshape(-1)
            a = np.asarray(j.axis, float).reshape(-1)
            if p.shape != (3,) or a.shape != (3,) or not np.all(np.isfinite(np.r_[p, a])) or np.linalg.norm(a) < 1e-9:
                raise ConfigError(f"articulated.joints[{i}]: need a finite point [x,y,z] and a non-zero axis [x,y,z]")
            joints.append(Joint(p, a / np.linalg.norm(a)))
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "link_of_line", links)
        object.__setattr__(self, "joints", tuple(joints))

    @property
    def n_lines(self) -> int:
        return int(self.segments.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def link_transforms(self, q) -> np.ndarray:
        """``T_obj_link (B, k+1, 4, 4)`` for joint angles ``q (B, k)`` (radians)."""
        R, t = self.link_poses(q)
        T = np.zeros(R.shape[:-2] + (4, 4))
        T[..., :3, :3] = R
        T[..., :3, 3] = t
        T[..., 3, 3] = 1.0
        return T

    def link_poses(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``R_obj_link (B, k+1, 3, 3)`` and ``t_obj_link (B, k+1, 3)`` (m) for joint angles
        ``q (B, k)`` (radians): joint ``i`` moves link ``i+1`` as ``X ↦ R_i (X − p_i) + p_i`` with
        ``R_i = exp(q_i axis_i)``, composed along the chain (link 0 is the identity)."""
        q = np.atleast_2d(np.asarray(q, float))
        B, k = q.shape[0], self.n_joints
        R = np.empty((B, k + 1, 3, 3))
        t = np.empty((B, k + 1, 3))
        R[:, 0] = np.eye(3)
        t[:, 0] = 0.0
        for i, j in enumerate(self.joints):
            Ri = so3.exp(q[:, i, None] * j.axis)
            ti = j.point - _times(Ri, j.point)
            if i == 0:  # the identity times the joint's transform
                R[:, 1], t[:, 1] = Ri, ti
            else:
                R[:, i + 1] = R[:, i] @ Ri
                t[:, i + 1] = _times(R[:, i], ti) + t[:, i]
        return R, t

    def segments_at(self, q=None) -> np.ndarray:
        """Segments ``(B, n, 2, 3)`` in the object frame at joint angles ``q (B, k)``."""
        if self.n_joints == 0:
            return self.segments[None]
        R, t = self.link_poses(q)
        B, n = R.shape[0], self.n_lines
        out = np.empty((B, n, 2, 3))
        for link, idx in enumerate(self._lines_of_link):
            if idx.size == 0:
                continue
            seg = self.segments[idx]
            if link == 0:  # fixed in the object frame
                out[:, idx] = seg
                continue
            Rl, tl = R[:, link, None, None], t[:, link, None, None]  # (B, 1, 1, 3, 3), (B, 1, 1, 3)
            out[:, idx] = (Rl[..., 0] * seg[..., 0, None] + Rl[..., 1] * seg[..., 1, None]
                           + Rl[..., 2] * seg[..., 2, None]) + tl
        return out

    @functools.cached_property
    def _lines_of_link(self) -> tuple[np.ndarray, ...]:
        """The line indices of each link ``0 … k``."""
        return tuple(np.flatnonzero(self.link_of_line == j) for j in range(self.n_joints + 1))

    def lines_at(self, q=None) -> tuple[np.ndarray, np.ndarray]:
        """Plücker lines ``(B, n, 3)`` (object frame), oriented from the first to the second end point."""
        s = self.segments_at(q)
        return plucker.from_points(s[..., 0, :], s[..., 1, :])

    def joint_axes_at(self, q) -> np.ndarray:
        """Joint axes ``(B, k, 3)`` in the object frame at angles ``q``."""
        T = self.link_transforms(q)
        return np.stack([T[:, i, :3, :3] @ j.axis for i, j in enumerate(self.joints)], axis=1) if self.joints else np.zeros((T.shape[0], 0, 3))

    def check_joint_axes(self) -> None:
        """Each joint axis must be perpendicular to, and meet, the first line of the two links it
        joins (§3.6.4): the joint angle is then measured from the lines, and the axis through
        their closest points."""
        v, w = self.lines_at(np.zeros((1, self.n_joints)))
        for i, j in enumerate(self.joints):
            av, aw = plucker.from_point_direction(j.point, j.axis)
            for link in (i, i + 1):
                idx = np.flatnonzero(self.link_of_line == link)
                if idx.size == 0:
                    raise ConfigError(f"articulated.joints[{i}]: link {link} has no line")
                c = abs(float(v[0, idx[0]] @ j.axis))
                if c > 1e-6:
                    raise ConfigError(
                        f"articulated.joints[{i}]: the axis must be perpendicular to line {idx[0]} "
                        f"(|cos| = {c:.3g}); the thesis's joint law needs it (§3.6.4)"
                    )
                gap = float(plucker.distance(av, aw, v[0, idx[0]], w[0, idx[0]]))
                if gap > 1e-6:
                    raise ConfigError(
                        f"articulated.joints[{i}]: the axis through {j.point.tolist()} misses line {idx[0]} "
                        f"by {gap:.3g} m; it must meet the lines it joins"
                    )


def _times(R, x) -> np.ndarray:
    """``R x`` for rotations ``R (B, 3, 3)`` and vectors ``x (3,)`` or ``(B, 3)``, by components."""
    x = np.asarray(x, float)
    return R[..., 0] * x[..., 0, None] + R[..., 1] * x[..., 1, None] + R[..., 2] * x[..., 2, None]


def rigid(segments) -> ObjectModel:
    """A rigid object from segments ``(n, 2, 3)``."""
    seg = np.asarray(segments, float)
    return ObjectModel(seg, np.zeros(seg.shape[0], dtype=int))
