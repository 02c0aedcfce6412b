"""Serial arms described by a standard Denavit–Hartenberg table, batch-first.

An arm is *data*: a frozen :class:`DHRobot` holding one DH row per revolute joint, the
joint limits, the joint speed limits, the flange offset and the mount of the stereo rig on
the flange. Any other revolute arm is another table (see :mod:`stereovs.robot.models`).

Conventions
-----------
* Standard (distal) DH, Spong–Hutchinson–Vidyasagar, *Robot Modeling and Control* (2006)
  §3.2, and Siciliano et al., *Robotics: Modelling, Planning and Control* (2009) eq. 2.52::

      A_i(θ_i) = Rz(θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i),      θ_i = q_i + theta_offset_i

  ``T_base_i = A_1 ⋯ A_i`` maps link-i coordinates to the base frame; joint i turns about
  ``z_{i−1}``, the z-axis of frame i−1.
* The flange is one more constant DH row after the last joint (``flange``), and the rig is
  mounted on the flange by the constant transform ``T_flange_rig``::

      T_base_rig(q) = T_base_flange(q) · T_flange_rig

* Lengths in metres, angles in radians, joint speeds in rad/s.
* Twists are ``τ = (V, Ω)``, linear first. :meth:`DHRobot.jacobian_rig` gives the *body*
  twist of the rig (expressed in the rig frame), the convention of
  :mod:`stereovs.geometry.se3`: ``T_base_rig(q + q̇ dt) ≈ T_base_rig(q) · exp(J_rig q̇ dt)``.
* Every kinematic function takes ``q`` of shape ``(..., n)`` and broadcasts over the leading
  batch dimensions with no Python loop over batch elements (only over the n joints).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stereovs.errors import ConfigError, StereovsError
from stereovs.geometry import se3, so3

#: Default rig mount: rig axes parallel to the flange axes (rig z = optical axes along the
#: flange z-axis, pointing away from the arm; rig x = baseline along flange x) and the rig
#: origin (midway between the optical centres) 0.05 m out along the flange z-axis.
DEFAULT_RIG_OFFSET_M = 0.05


def default_rig_mount() -> np.ndarray:
    """The default ``T_flange_rig``: identity rotation, translation (0, 0, 0.05) m."""
    return se3.make(np.eye(3), np.array([0.0, 0.0, DEFAULT_RIG_OFFSET_M]))


def dh_matrix(a, d, alpha, theta) -> np.ndarray:
    """Standard DH link transform ``Rz(θ) Tz(d) Tx(a) Rx(α)`` (Spong 2006 eq. 3.10), broadcast.

    All arguments broadcast together; returns ``(..., 4, 4)``.
    """
    a, d, alpha, theta = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (a, d, alpha, theta)))
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    A = np.zeros(theta.shape + (4, 4))
    A[..., 0, 0] = ct
    A[..., 0, 1] = -st * ca
    A[..., 0, 2] = st * sa
    A[..., 0, 3] = a * ct
    A[..., 1, 0] = st
    A[..., 1, 1] = ct * ca
    A[..., 1, 2] = -ct * sa
    A[..., 1, 3] = a * st
    A[..., 2, 1] = sa
    A[..., 2, 2] = ca
    A[..., 2, 3] = d
    A[..., 3, 3] = 1.0
    return A


def _float_tuple(owner: str, name: str, value, n: int | None = None) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name}: expected a sequence of numbers, got {value!r}") from None
    if n is not None and arr.size != n:
        raise ConfigError(f"{owner}.{name}: expected {n} values, got {arr.size} ({value!r})")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{owner}.{name}: values must be finite, got {value!r}")
    return tuple(float(x) for x in arr)


def _transform_tuple(owner: str, name: str, value) -> tuple[tuple[float, ...], ...]:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name}: expected a 4×4 matrix, got {value!r}") from None
    if T.shape != (4, 4):
        raise ConfigError(f"{owner}.{name}: expected shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ConfigError(f"{owner}.{name}: entries must be finite")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12) or not so3.is_rotation(T[:3, :3], 1e-9):
        raise ConfigError(f"{owner}.{name}: not a rigid transform (rotation part not orthonormal "
                          f"with det +1, or last row not [0, 0, 0, 1]): {T.tolist()}")
    return tuple(tuple(float(x) for x in row) for row in T)


def as_joint_array(name: str, q, n: int) -> np.ndarray:
    """``q`` as a finite float array of shape ``(..., n)``; StereovsError naming ``name`` if not."""
    try:
        a = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise StereovsError(f"{name}: cannot be read as an array of numbers ({exc})") from None
    if a.ndim < 1 or a.shape[-1] != n:
        raise StereovsError(f"{name}: expected shape (..., {n}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise StereovsError(f"{name}: contains NaN or infinite values")
    return a


@dataclass(frozen=True)
class DHRobot:
    """A revolute serial arm in standard DH form (see the module docstring for conventions).

    Fields (one entry per joint for the tuples; length n ≥ 1):

    ``name``          label used in messages.
    ``a``             link lengths a_i (m).
    ``d``             link offsets d_i (m).
    ``alpha``         link twists α_i (rad).
    ``theta_offset``  joint-angle offsets: θ_i = q_i + theta_offset_i (rad).
    ``q_min, q_max``  joint limits (rad), q_min < q_max.
    ``qd_max``        maximum joint speeds (rad/s), > 0.
    ``flange``        constant DH row ``(a, d, α, θ)`` from the last link frame to the
                      flange (m, rad); the Viper's is (0, 0.1816, 0, 0).
    ``T_flange_rig``  4×4 rigid transform of the rig frame in the flange frame
                      (default :func:`default_rig_mount`).

    Validation raises :class:`~stereovs.errors.ConfigError` naming the field and value.
    """

    name: str
    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]
    theta_offset: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    qd_max: tuple[float, ...]
    flange: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    T_flange_rig: tuple[tuple[float, ...], ...] = field(
        default_factory=lambda: tuple(tuple(r) for r in default_rig_mount().tolist())
    )
    # numpy copies of the table, built once (not part of equality or repr)
    _table: np.ndarray = field(init=False, repr=False, compare=False)
    _limits: np.ndarray = field(init=False, repr=False, compare=False)
    _T_n_rig: np.ndarray = field(init=False, repr=False, compare=False)
    _T_n_flange: np.ndarray = field(init=False, repr=False, compare=False)
    _dh_parts: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        owner = f"DHRobot({self.name!r})" if isinstance(self.name, str) else "DHRobot"
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"DHRobot.name: expected a non-empty string, got {self.name!r}")
        a = _float_tuple(owner, "a", self.a)
        n = len(a)
        if n < 1:
            raise ConfigError(f"{owner}.a: at least one joint is needed, got {self.a!r}")
        vals = {"a": a}
        for key in ("d", "alpha", "theta_offset", "q_min", "q_max", "qd_max"):
            vals[key] = _float_tuple(owner, key, getattr(self, key), n)
        flange = _float_tuple(owner, "flange", self.flange, 4)
        for i, (lo, hi) in enumerate(zip(vals["q_min"], vals["q_max"])):
            if not lo < hi:
                raise ConfigError(f"{owner}.q_min/q_max: joint {i + 1} needs q_min < q_max, "
                                  f"got q_min={lo!r}, q_max={hi!r} rad")
        for i, v in enumerate(vals["qd_max"]):
            if not v > 0.0:
                raise ConfigError(f"{owner}.qd_max: joint {i + 1} speed limit must be > 0, got {v!r} rad/s")
        T_fr = _transform_tuple(owner, "T_flange_rig", self.T_flange_rig)
        for key, v in vals.items():
            object.__setattr__(self, key, v)
        object.__setattr__(self, "flange", flange)
        object.__setattr__(self, "T_flange_rig", T_fr)
        object.__setattr__(self, "_table", np.array([vals["a"], vals["d"], vals["alpha"], vals["theta_offset"]]))
        object.__setattr__(self, "_limits", np.array([vals["q_min"], vals["q_max"], vals["qd_max"]]))
        A0 = dh_matrix(vals["a"], vals["d"], vals["alpha"], np.zeros(n))  # (n, 4, 4) at θ = 0
        P = np.zeros((n, 4))
        P[:, 0], P[:, 3] = 1.0, vals["a"]
        Q = np.zeros((n, 4))
        Q[:, 1], Q[:, 2] = -np.cos(vals["alpha"]), np.sin(vals["alpha"])
        object.__setattr__(self, "_dh_parts", (P, Q, A0[:, 2:, :].copy()))
        T_n_flange = dh_matrix(*flange)
        object.__setattr__(self, "_T_n_flange", T_n_flange)
        object.__setattr__(self, "_T_n_rig", T_n_flange @ np.array(T_fr))

    # --- table as arrays ------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.a)

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (rad), a fresh array of shape (n,)."""
        return self._limits[0].copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits (rad), a fresh array of shape (n,)."""
        return self._limits[1].copy()

    @property
    def speed_limits(self) -> np.ndarray:
        """Maximum joint speeds (rad/s), a fresh array of shape (n,)."""
        return self._limits[2].copy()

    @property
    def T_flange_rig_matrix(self) -> np.ndarray:
        """``T_flange_rig`` as a 4×4 array."""
        return np.array(self.T_flange_rig)

    @property
    def T_last_flange(self) -> np.ndarray:
        """Constant transform from the last link frame to the flange (DH row ``flange``)."""
        return self._T_n_flange.copy()

    def with_rig_mount(self, T_flange_rig) -> "DHRobot":
        """Copy of this arm with another rig mount ``T_flange_rig`` (4×4)."""
        return replace(self, T_flange_rig=T_flange_rig)

    def within_limits(self, q, tol: float = 0.0) -> np.ndarray:
        """True where every joint of ``q (..., n)`` lies in ``[q_min − tol, q_max + tol]``."""
        q = as_joint_array("q", q, self.n_joints)
        return np.all((q >= self._limits[0] - tol) & (q <= self._limits[1] + tol), axis=-1)

    def random_configurations(self, rng, size=(), margin: float = 0.0) -> np.ndarray:
        """Uniform random joint vectors inside the limits shrunk by ``margin`` rad: ``size + (n,)``."""
        rng = np.random.default_rng(rng)
        size = (size,) if isinstance(size, int) else tuple(size)
        lo, hi = self._limits[0] + margin, self._limits[1] - margin
        if np.any(lo >= hi):
            raise StereovsError(f"random_configurations: margin={margin!r} rad leaves an empty joint range")
        return rng.uniform(lo, hi, size=size + (self.n_joints,))

    # --- kinematics -----------------------------------------------------------------------
    def link_transforms(self, q) -> np.ndarray:
        """The DH link transforms ``A_i(q_i)``, shape ``(..., n, 4, 4)`` (same as :func:`dh_matrix`).

        Rows 3 and 4 of ``A_i`` do not depend on θ_i; rows 1 and 2 are
        ``cos θ · P_i ± sin θ · Q_i`` with ``P_i = (1, 0, 0, a_i)`` and
        ``Q_i = (0, −cos α_i, sin α_i, 0)``, which is how they are built here.
        """
        q = as_joint_array("q", q, self.n_joints)
        theta = q + self._table[3]
        ct, st = np.cos(theta)[..., None], np.sin(theta)[..., None]
        P, Q, lower = self._dh_parts
        A = np.empty(theta.shape + (4, 4))
        A[..., 0, :] = ct * P + st * Q
        A[..., 1, :] = st * P - ct * Q
        A[..., 2:, :] = lower
        return A

    def link_frames(self, q) -> np.ndarray:
        """All frames ``T_base_i`` for i = 0 … n, shape ``(..., n + 1, 4, 4)`` (``T_base_0 = I``)."""
        A = self.link_transforms(q)
        frames = np.empty(A.shape[:-3] + (self.n_joints + 1, 4, 4))
        frames[..., 0, :, :] = np.eye(4)
        for i in range(self.n_joints):
            frames[..., i + 1, :, :] = frames[..., i, :, :] @ A[..., i, :, :]
        return frames

    def fk_flange(self, q) -> np.ndarray:
        """``T_base_flange(q)``, shape ``(..., 4, 4)``."""
        return self.link_frames(q)[..., -1, :, :] @ self._T_n_flange

    def fk_rig(self, q) -> np.ndarray:
        """``T_base_rig(q) = T_base_flange(q) · T_flange_rig``, shape ``(..., 4, 4)``."""
        return self.link_frames(q)[..., -1, :, :] @ self._T_n_rig

    def _jacobian_at(self, frames: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Geometric Jacobian columns ``[z_{i−1} × (p − o_{i−1}); z_{i−1}]`` (Siciliano eq. 3.30)."""
        z = np.swapaxes(frames[..., :-1, :3, 2], -1, -2)  # (..., 3, n) joint axes in the base frame
        r = p[..., :, None] - np.swapaxes(frames[..., :-1, :3, 3], -1, -2)  # (..., 3, n) axis → point
        J = np.empty(z.shape[:-2] + (6, z.shape[-1]))
        J[..., 0, :] = z[..., 1, :] * r[..., 2, :] - z[..., 2, :] * r[..., 1, :]  # z × r
        J[..., 1, :] = z[..., 2, :] * r[..., 0, :] - z[..., 0, :] * r[..., 2, :]
        J[..., 2, :] = z[..., 0, :] * r[..., 1, :] - z[..., 1, :] * r[..., 0, :]
        J[..., 3:, :] = z
        return J

    def jacobian_base(self, q, point: str = "rig") -> np.ndarray:
        """Geometric Jacobian in the base frame, shape ``(..., 6, n)``.

        Maps q̇ to ``(ṗ, ω)``: the velocity of the origin of the ``point`` frame ("rig" or
        "flange") and the angular velocity, both in base coordinates (Siciliano 2009 §3.1.3,
        eq. 3.30 for revolute joints). This is *not* a body twist; see :meth:`jacobian_rig`.
        """
        frames = self.link_frames(q)
        if point == "rig":
            T = frames[..., -1, :, :] @ self._T_n_rig
        elif point == "flange":
            T = frames[..., -1, :, :] @ self._T_n_flange
        else:
            raise StereovsError(f"jacobian_base: point must be 'rig' or 'flange', got {point!r}")
        return self._jacobian_at(frames, T[..., :3, 3])

    def fk_jacobian_rig(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(T_base_rig(q), J_rig(q))`` from one forward-kinematics pass (the servo-loop call).

        ``J_rig = blockdiag(Rᵀ, Rᵀ) · J_base(rig)`` with ``R = R_base_rig``: the base-frame
        velocity of the rig origin and the angular velocity, re-expressed in the rig frame.
        It maps q̇ to the rig body twist ``τ = (V, Ω)``:
        ``T_base_rig(q + q̇ h) = T_base_rig(q) · exp(h J_rig q̇) + O(h²)``.
        """
        frames = self.link_frames(q)
        T = frames[..., -1, :, :] @ self._T_n_rig
        Jb = self._jacobian_at(frames, T[..., :3, 3])
        Rt = np.swapaxes(T[..., :3, :3], -1, -2)
        J = np.empty_like(Jb)
        J[..., :3, :] = Rt @ Jb[..., :3, :]
        J[..., 3:, :] = Rt @ Jb[..., 3:, :]
        return T, J

    def jacobian_rig(self, q) -> np.ndarray:
        """Rig body-twist Jacobian ``J_rig(q)``, shape ``(..., 6, n)``: ``τ_rig = J_rig q̇``."""
        return self.fk_jacobian_rig(q)[1]

    def describe(self) -> str:
        """A human-readable DH table (degrees for angles) for reports and docs."""
        lines = [f"{self.name}: standard DH, {self.n_joints} revolute joints",
                 " j      a [m]    d [m]  α [deg]  θ off [deg]  q_min [deg]  q_max [deg]  q̇_max [deg/s]"]
        for i in range(self.n_joints):
            lines.append(
                f"{i + 1:2d} {self.a[i]:10.4f} {self.d[i]:8.4f} {math.degrees(self.alpha[i]):8.1f}"
                f" {math.degrees(self.theta_offset[i]):12.1f} {math.degrees(self.q_min[i]):12.1f}"
                f" {math.degrees(self.q_max[i]):12.1f} {math.degrees(self.qd_max[i]):14.1f}"
            )
        fa, fd, fal, fth = self.flange
        lines.append(f"flange: a={fa:.4f} m, d={fd:.4f} m, α={math.degrees(fal):.1f}°, θ={math.degrees(fth):.1f}°")
        return "\n".join(lines)
