"""Servoing on a stereo stream: taught lines found, tracked frame to frame, fed to a control law.

:class:`StreamTracker` processes one :class:`~stereovs.vision.sources.StereoFrame` at a time
(:meth:`~StreamTracker.process`) and returns a :class:`FrameResult` with a status:

* ``tracking`` — the taught lines are tracked (sub-pixel tracker,
  :meth:`StereoLineTracker.update`, predicted from the last poses), the pose ``T_des_cur`` is
  estimated from them and the law gives the screw;
* ``recovered`` — tracking was lost (or never started after a loss) and the lines were found
  again in this frame by re-detection and re-association;
* ``lost`` — too few good lines (fewer than two non-parallel ones, or fewer than the law
  needs): zero screw (a robot is stopped), re-detection is tried on every frame;
* ``skipped`` — the source flagged the frame (missing, corrupt, wrong size): zero screw,
  tracking carries on from the last frame at the next good one.

The first good frame is associated with the target without any hand-given correspondence
(:func:`stereovs.vision.stream_associate.associate_lines`: hypothesise and verify on the full
Plücker residual); its status is ``tracking`` when that succeeds. During tracking every line
is verified against the pose of the others' (same direction/moment tolerances as the
association): a line that drifted onto another edge is dropped from the pose and the law.

Prediction (``prediction = "constant_velocity"``): the next pose is the last one moved by the
last frame-to-frame motion ``Δ``, scaled to the time step (``se3.exp(r · se3.log(Δ))``;
``Δ`` itself when the step is within 10 % of the last one), and the taught 3D segments are
projected at it. The law receives an
:class:`~stereovs.control.base.Observation` exactly as in the simulator: the tracked lines of
the law's target lines, signs aligned with the target (``v·v* > 0``, ``(a, b)·(a*, b*) > 0``),
``valid`` and ``conditioning``, and the line fits when the law reads them. Laws that take a
fixed number of lines (``one-line-*``: 1, ``pbvs-two-lines``: 2) get the best-conditioned
(and, for two, most perpendicular) taught lines; articulated laws are refused (a taught
target is rigid). The laws run in the frame midway between the optical centres with the rig
frame's axes — the thesis's rig frame, whose origin the stereo-space laws need away from
both centres — and their screw is moved to the rig frame (``V = V_mid + c × Ω``, ``c`` the
midpoint in the rig frame: the left camera's for a loaded calibration). The unit of time of
the screw is the second.

Latency (``FrameResult.latency_ms``): the processing of one decoded stereo frame (grey
conversion, tracking, reconstruction, pose, law), not the decoding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Mapping

import numpy as np

from stereovs.control import registry
from stereovs.control.base import Gains, Observation
from stereovs.errors import ConfigError, GeometryError, StereovsError
from stereovs.geometry import se3, so3
from stereovs.geometry.image_lines import ImageLineFit
from stereovs.geometry.stereo import StereoRig
from stereovs.geometry.vec import cross, norm
from stereovs.vision.calibration import StereoCalibration
from stereovs.vision.edge_fits import tracked_fits
from stereovs.vision.grey import grey
from stereovs.vision.pipeline import StereoLines, StereoLineTracker
from stereovs.vision.stream_associate import Association, associate_lines
from stereovs.vision.stream_pose import (
    _cameras,
    linear_pose,
    refine_points,
    virtual_points,
)
from stereovs.vision.target import TaughtTarget
from stereovs.vision.teach import detect_start
from stereovs.vision.track import TrackConfig

__all__ = ["StreamSettings", "FrameResult", "StreamTracker", "STATUSES", "choose_law_lines"]

#: the per-frame statuses
STATUSES = ("tracking", "recovered", "lost", "skipped")


@dataclass(frozen=True)
class StreamSettings:
    """Settings of :class:`StreamTracker` (validated; a bad value is a ConfigError naming the key).

    ``law``, ``law_options``: the control law and its options; ``gain``: λ for rotation and
    translation (per second; None: the law's default); ``detector`` and ``min_length_px``:
    start-up/recovery detection; ``search_radius_px``, ``blur_sigma_px``: the tracker;
    ``min_conditioning``: lines closer to the baseline direction are invalid;
    ``max_rotation_deg``, ``max_translation_m``: how far from the taught view the association
    looks (rotation, displacement of the target's centre); ``angle_tol_deg``, ``distance_tol_m``: its per-line Plücker residual tolerances (also
    the tracking verification); ``max_detected_lines``: longest detected lines associated;
    ``prediction``: ``"constant_velocity"`` or ``"none"`` (the last segments);
    ``refine_pose``: refine ``T_des_cur`` on the image residuals (Gauss–Newton,
    :mod:`stereovs.vision.stream_pose`; ``refine_iterations`` steps) instead of keeping the
    linear pose from the 3D lines.
    """

    law: str = "pbvs-euclidean"
    law_options: Mapping[str, Any] = field(default_factory=dict)
    gain: float | None = None
    detector: str = "lsd"
    min_length_px: float = 40.0
    search_radius_px: float = 6.0
    blur_sigma_px: float = 1.0
    min_conditioning: float = 0.05
    max_rotation_deg: float = 40.0
    max_translation_m: float = 0.3
    angle_tol_deg: float = 3.0
    distance_tol_m: float = 0.03
    max_detected_lines: int = 20
    prediction: str = "constant_velocity"
    refine_pose: bool = True
    refine_iterations: int = 1

    def __post_init__(self):
        def positive(key, lo=0.0, hi=np.inf, closed=False):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val) \
                    or not (lo <= val <= hi if closed else lo < val <= hi):
                raise ConfigError(f"track settings: {key} must be a number in {'[' if closed else '('}{lo:g}, {hi:g}], got {val!r}")

        registry.get(self.law)  # ConfigError listing the laws
        if self.gain is not None:
            positive("gain", hi=1e3)
        for key, hi in (("min_length_px", 1e4), ("search_radius_px", 100.0), ("max_rotation_deg", 180.0),
                        ("max_translation_m", 100.0), ("angle_tol_deg", 45.0), ("distance_tol_m", 10.0)):
            positive(key, hi=hi)
        positive("blur_sigma_px", hi=10.0, closed=True)
        positive("min_conditioning", hi=1.0, closed=True)
        if self.search_radius_px < 1:
            raise ConfigError(f"track settings: search_radius_px must be ≥ 1, got {self.search_radius_px}")
        if isinstance(self.max_detected_lines, bool) or not isinstance(self.max_detected_lines, int) or self.max_detected_lines < 2:
            raise ConfigError(f"track settings: max_detected_lines must be an integer ≥ 2, got {self.max_detected_lines!r}")
        if not isinstance(self.refine_pose, bool):
            raise ConfigError(f"track settings: refine_pose must be true or false, got {self.refine_pose!r}")
        if isinstance(self.refine_iterations, bool) or not isinstance(self.refine_iterations, int) or not 1 <= self.refine_iterations <= 50:
            raise ConfigError(f"track settings: refine_iterations must be an integer in [1, 50], got {self.refine_iterations!r}")
        if self.prediction not in ("constant_velocity", "none"):
            raise ConfigError(f"track settings: prediction must be 'constant_velocity' or 'none', got {self.prediction!r}")
        if not isinstance(self.law_options, Mapping):
            raise ConfigError(f"track settings: law_options must be a mapping, got {self.law_options!r}")
        if self.detector not in ("lsd", "fld", "edlines", "canny_ransac"):
            raise ConfigError(f"track settings: detector must be lsd, fld, edlines or canny_ransac, got {self.detector!r}")


@dataclass
class FrameResult:
    """One processed frame.

    ``index``, ``time_s`` (from the source); ``status`` (:data:`STATUSES`); ``n_lines`` good
    tracked lines; ``twist (6,)`` the law's ``(V, Ω)`` (m/s, rad/s, rig frame; zero unless
    tracking/recovered); ``T_des_cur (4, 4)`` the estimated pose (None when not estimated);
    ``latency_ms``; ``reason`` why a frame is not ``tracking`` (or which lines were dropped);
    ``task_norm``; ``singular`` (the law could not compute a command); ``segments_left
    (n, 2, 2)`` the tracked left segments of the taught lines (NaN where not good) and
    ``valid (n,)``; ``association`` when this frame (re)associated.
    """

    index: int
    time_s: float
    status: str
    n_lines: int = 0
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    T_des_cur: np.ndarray | None = None
    latency_ms: float = 0.0
    reason: str = ""
    task_norm: float = float("nan")
    singular: bool = False
    segments_left: np.ndarray | None = None
    valid: np.ndarray | None = None
    association: Association | None = None
    quality: float = float("nan")

    @property
    def moving(self) -> bool:
        """Whether the frame produced a command (tracking or recovered, law not singular)."""
        return self.status in ("tracking", "recovered") and not self.singular


def choose_law_lines(target: TaughtTarget, max_lines: int | None) -> np.ndarray:
    """Indices of the taught lines a law with at most ``max_lines`` lines uses: all when they fit,
    else the best-conditioned one, then the line maximising conditioning × sine of the angle."""
    n = target.n_lines
    if max_lines is None or n <= max_lines:
        return np.arange(n)
    order = [int(np.argmax(target.conditioning))]
    while len(order) < max_lines:
        s = np.min([norm(cross(target.v, target.v[i])) for i in order], axis=0)
        score = target.conditioning * s
        score[order] = -1.0
        order.append(int(np.argmax(score)))
    return np.array(sorted(order))


class StreamTracker:
    """The per-frame engine (module doc). ``calibration``: :class:`StereoCalibration` or
    :class:`StereoRig`; ``target``: :class:`TaughtTarget` (taught with the same image size)."""

    def __init__(self, calibration, target: TaughtTarget, settings: StreamSettings | None = None):
        s = settings or StreamSettings()
        if isinstance(calibration, StereoCalibration):
            rig = calibration.rig
        elif isinstance(calibration, StereoRig):
            rig = calibration
        else:
            raise ConfigError(f"StreamTracker: calibration must be a StereoCalibration or a StereoRig, got {type(calibration).__name__}")
        if not isinstance(target, TaughtTarget):
            raise ConfigError(f"StreamTracker: target must be a TaughtTarget, got {type(target).__name__}")
        W, H = rig.left.width, rig.left.height
        if tuple(target.image_size) != (W, H):
            raise ConfigError(f"target: key 'image_size': taught on {target.image_size[0]}×{target.image_size[1]} images, "
                              f"the calibration is for {W}×{H}")
        law_cls = registry.get(s.law)
        if law_cls.articulated:
            raise ConfigError(f"law {s.law!r} drives an articulated object's joints; a taught target is rigid")
        self.settings, self.rig, self.calibration, self.target = s, rig, calibration, target
        self.law_lines = choose_law_lines(target, law_cls.max_lines)
        gains = Gains() if s.gain is None else Gains(translation=float(s.gain), rotation=float(s.gain))
        # the laws run in the frame midway between the optical centres (the thesis's rig frame;
        # the stereo-space laws need the origin away from both centres), axes of the rig frame
        self._c_mid = 0.5 * (rig.left.center + rig.right.center)
        c = self._c_mid
        self.law_rig = rig.replace(left=rig.left.replace(t=rig.left.t + rig.left.R @ c),
                                   right=rig.right.replace(t=rig.right.t + rig.right.R @ c))
        ct = target.control_target(self.law_lines)
        ct = type(ct)(v=ct.v, w=ct.w - cross(c, ct.v), l_left=ct.l_left, l_right=ct.l_right)
        self.law = law_cls(ct, self.law_rig, gains, dict(s.law_options))
        self.law_state = self.law.initial_state(1)
        self.need_lines = max(2, law_cls.min_lines)
        cfg = TrackConfig(search_radius=s.search_radius_px, blur_sigma=s.blur_sigma_px)
        common = dict(detector=s.detector, min_length=s.min_length_px, min_conditioning=s.min_conditioning)
        self.tracker = StereoLineTracker(calibration, cfg, **common)
        self._finder = StereoLineTracker(calibration, cfg, max_lines=s.max_detected_lines, **common)
        self.tracking = False
        self.ever_tracked = False
        self.association: Association | None = None
        self._hist: list[tuple[float, np.ndarray]] = []  # (time, T_des_cur) of the last tracked frames
        self._cams = _cameras(rig)
        # both cameras' projections as one (3, 6) product and offset: h = X @ _P3 + _P1 (row form)
        Ps = [cam.K @ np.column_stack([cam.R, cam.t]) for cam in rig.cameras]
        self._P3 = np.concatenate([P[:, :3].T for P in Ps], -1)
        self._P1 = np.concatenate([P[:, 3] for P in Ps])
        self._cxT = so3.skew(self._c_mid).T  # cross(c, x) = x @ _cxT (row form)
        tl = self.target.l_left[self.law_lines, :2], self.target.l_right[self.law_lines, :2]
        self._target_ab = tl
        self._target_ab2 = np.stack(tl)  # (2, n, 2)
        self._tvw = np.concatenate([self.target.v, self.target.w], -1)  # [v* | w*] of the taught lines
        self._cos_refine = float(np.cos(np.radians(1.0)))  # a refined pose within 1° of the linear one is kept
        self._fit_cache: tuple[Any, Any] = (None, None)  # (StereoLines, its tracked fits): built once per frame
        self._spread_cache: dict[bytes, bool] = {}  # _spread_ok per set of good lines

    # --- one frame ---------------------------------------------------------------------
    def process(self, frame) -> FrameResult:
        """Process one stereo frame (anything with ``index``, ``time_s``, ``left``, ``right``, ``ok``, ``error``)."""
        t0 = time.perf_counter()
        r = self._process(frame)
        r.latency_ms = (time.perf_counter() - t0) * 1e3
        return r

    def _process(self, frame) -> FrameResult:
        idx, ts = int(frame.index), float(frame.time_s)
        if not frame.ok:
            return FrameResult(idx, ts, "skipped", reason=frame.error or "missing image")
        try:
            left, right = grey(frame.left), grey(frame.right)
            if left.shape != right.shape or left.shape != (self.rig.left.height, self.rig.left.width):
                raise GeometryError(f"images are {left.shape[1]}×{left.shape[0]} and {right.shape[1]}×{right.shape[0]}, "
                                    f"the calibration is for {self.rig.left.width}×{self.rig.left.height}")
        except StereovsError as exc:
            return FrameResult(idx, ts, "skipped", reason=str(exc))
        why = ""
        assoc = None
        status = "tracking"
        if self.tracking:
            res = self._track(left, right, ts)
            good = self._evaluate(res)
            if good is None:
                self.tracking = False
                why = f"tracking lost ({self._lost_reason(res)})"
        if not self.tracking:
            res, assoc, msg = self._acquire(left, right)
            good = self._evaluate(res) if res is not None else None
            if good is None:
                self._hist.clear()
                detail = msg or (f"association found the target but {self._lost_reason(res)}" if res is not None else "")
                return FrameResult(idx, ts, "lost", reason="; ".join(x for x in (why, detail) if x), association=assoc)
            status = "recovered" if self.ever_tracked else "tracking"
            self.tracking = self.ever_tracked = True
        valid, v, w, T, dropped = good
        self._remember(ts, T)
        out, twist = self._law(res, valid, v, w, T)
        singular = bool(out.singular[0])
        if dropped:
            why = "; ".join(x for x in (why, "dropped by the pose check: " + ", ".join(map(str, dropped))) if x)
        if singular:
            why = "; ".join(x for x in (why, "law singular (zero screw)") if x)
        q = [res.quality_left.inlier_ratio[valid], res.quality_right.inlier_ratio[valid]]
        return FrameResult(idx, ts, status, int(valid.sum()), np.where(np.isfinite(twist[0]), twist[0], 0.0), T,
                           reason=why, task_norm=float(out.task_norm[0]), singular=singular,
                           segments_left=np.where(valid[:, None, None], res.left_segments, np.nan), valid=valid,
                           association=assoc, quality=float(np.mean(np.concatenate(q))) if valid.any() else float("nan"))

    # --- acquisition -------------------------------------------------------------------
    def _acquire(self, left, right):
        """Detect every stereo line, associate with the target, start the tracker on the target lines."""
        s = self.settings
        try:
            found = detect_start(self._finder, self.calibration, left, right)
        except StereovsError as exc:
            return None, None, f"detection failed: {exc}"
        ok = ~found.lost
        if ok.sum() < 2:
            return None, None, f"{int(ok.sum())} stereo line(s) detected"
        a = associate_lines(self.target.v, self.target.w, found.v[ok], found.w[ok],
                            max_rotation_deg=s.max_rotation_deg, max_translation_m=s.max_translation_m,
                            angle_tol_deg=s.angle_tol_deg, distance_tol_m=s.distance_tol_m,
                            centre=self.target.endpoints.reshape(-1, 3).mean(0))
        self.association = a
        if not a.valid:
            return None, a, (f"association: {a.n_matched} taught line(s) matched among {int(ok.sum())} detected "
                             f"({a.n_gated} of {a.n_hypotheses} hypotheses within {s.max_rotation_deg:g}° / "
                             f"{s.max_translation_m:g} m)")
        try:
            res = self.tracker.initialise(left, right, model_segments=self._segments_at(a.T_des_cur),
                                          polarity=(self.target.polarity_left, self.target.polarity_right))
        except StereovsError as exc:
            return None, a, f"tracker start failed: {exc}"
        return res, a, ""

    # --- tracking ----------------------------------------------------------------------
    def _segments_at(self, T_des_cur) -> np.ndarray:
        """The taught 3D segments ``(n, 2, 3)`` in the current rig frame at pose ``T_des_cur``."""
        R, t = T_des_cur[:3, :3], T_des_cur[:3, 3]
        return (self.target.endpoints - t) @ R

    def _predict(self, ts) -> np.ndarray | None:
        if not self._hist:
            return None
        t1, T1 = self._hist[-1]
        if len(self._hist) < 2 or self.settings.prediction == "none":
            return T1
        t0, T0 = self._hist[-2]
        if not (t1 > t0 and ts >= t1):
            return T1
        r = (ts - t1) / (t1 - t0)
        Ti = np.eye(4)  # T0⁻¹ = (R0ᵀ, −R0ᵀ t0)
        Ti[:3, :3] = T0[:3, :3].T
        Ti[:3, 3] = T0[:3, 3] @ -T0[:3, :3]
        D = Ti @ T1
        if abs(r - 1.0) < 0.1:  # a regular frame interval: the last motion once more (no log/exp)
            return T1 @ D
        return T1 @ se3.exp(r * se3.log(D))

    def _track(self, left, right, ts) -> StereoLines:
        T = self._predict(ts)
        pred = None if T is None or self.settings.prediction == "none" else self._project_at(T)
        return self.tracker.update(left, right, predicted_segments=pred)

    def _project_at(self, T_des_cur) -> tuple[np.ndarray, np.ndarray] | None:
        """Ideal-pixel segments of the taught 3D segments at pose ``T_des_cur`` in both images (one
        product for both cameras: ``X = (E − t) R``, ``h = X P₃ + P₁ = E (R P₃) + (P₁ − t R P₃)``), or
        None when an end point is not in front of both cameras."""
        R, t = T_des_cur[:3, :3], T_des_cur[:3, 3]
        RP = R @ self._P3
        E = self.target.endpoints
        h = (E.reshape(-1, 3) @ RP + (self._P1 - t @ RP)).reshape(len(E), 2, 2, 3)  # (n, end, camera, xyz)
        z = h[..., 2]
        if not np.all(z > 1e-6):
            return None
        px = h[..., :2] / z[..., None]
        return px[:, :, 0], px[:, :, 1]

    def _remember(self, ts, T):
        self._hist.append((ts, T))
        del self._hist[:-2]

    def _evaluate(self, res: StereoLines):
        """``(valid, v, w, T_des_cur, dropped ids)`` of a tracked frame, or None when too few good lines.

        The pose is the linear pose from the 3D lines (:func:`stream_pose.linear_pose`, the
        estimate of :func:`stereovs.geometry.pose.estimate` for one problem),
        refined on the image residuals when ``refine_pose`` is set (the refinement starts from
        the linear pose, never from the prediction: a prediction error must not feed back into
        the estimate, and a refined pose further than 1° / 1 cm from the linear one is not
        kept). Each line is then checked against the pose by its Plücker residual (angle,
        moment distance; the association's tolerances): the worst outlier is dropped and the
        pose computed again from the others, twice at most."""
        s = self.settings
        tv, tw = self.target.v, self.target.w
        valid = ~res.lost
        if np.count_nonzero(valid) < 2:
            return None
        # [v | w] of the good lines, signs aligned with the target's directions, 0 elsewhere
        vw = np.concatenate([res.v, res.w], -1)
        vw[~valid] = 0.0
        vw[(vw[:, :3] * tv).sum(-1) < 0] *= -1.0
        v, w = vw[:, :3], vw[:, 3:]
        tvw = self._tvw
        dropped = []
        for attempt in range(3):
            T = linear_pose(tv, tw, v, w, valid.astype(float))
            if T is None:
                return None
            if s.refine_pose:
                Tr = self._refine(res, valid, T)
                cos_a = 0.5 * (np.sum(Tr[:3, :3] * T[:3, :3]) - 1.0)  # cos of the angle between the rotations
                if cos_a >= self._cos_refine and np.sum((Tr[:3, 3] - T[:3, 3]) ** 2) <= 1e-4:
                    T = Tr
            # the lines moved to the desired frame, [R v | R w + t × R v] = [v | w] M (row form)
            (R0, R1, R2), (t0, t1, t2) = T[:3, :3].tolist(), T[:3, 3].tolist()
            Rt = list(zip(R0, R1, R2))  # rows of Rᵀ
            tx = [[t1 * r[2] - t2 * r[1], t2 * r[0] - t0 * r[2], t0 * r[1] - t1 * r[0]] for r in Rt]  # rows of Rᵀ[t]×ᵀ
            z = (0.0, 0.0, 0.0)
            M = np.array([list(Rt[0]) + tx[0], list(Rt[1]) + tx[1], list(Rt[2]) + tx[2],
                          list(z) + list(Rt[0]), list(z) + list(Rt[1]), list(z) + list(Rt[2])])
            d = tvw - vw @ M  # (n, 6): [v* − R v | w* − (R w + t × R v)]
            d *= d
            # angle from the chord: |v* − R v| = 2 sin(θ/2) (unit directions)
            ang = np.degrees(2.0 * np.arcsin(np.minimum(0.5 * np.sqrt(d[:, :3].sum(-1)), 1.0)))
            dist = np.sqrt(d[:, 3:].sum(-1))
            score = (ang / s.angle_tol_deg) ** 2 + (dist / s.distance_tol_m) ** 2
            bad = valid & (score >= 1.0)
            if not bad.any():
                break
            if attempt == 2 or np.count_nonzero(valid) - 1 < 2:
                return None
            # drop the worst line only (one bad line drags the pose of the others), then re-check
            worst = int(np.argmax(np.where(bad, ang / s.angle_tol_deg + dist / s.distance_tol_m, -1.0)))
            valid = valid.copy()
            valid[worst] = False
            vw[worst] = 0.0
            dropped.append(int(res.ids[worst]))
        if int(valid[self.law_lines].sum()) < min(self.need_lines, len(self.law_lines)) or not self._spread_ok(valid):
            return None
        return valid, v, w, T, dropped

    def _refine(self, res: StereoLines, valid, T0) -> np.ndarray:
        """Gauss–Newton on the image residuals of the good lines (:func:`stream_pose.refine_points`)."""
        k = np.flatnonzero(valid)
        _, P, sw = self._fits(res)
        T, _, _ = refine_points(T0, self.target.v[k], self.target.w[k], self._cams, P[:, k], sw[:, k],
                                iterations=self.settings.refine_iterations, check_last=False)
        return T if np.all(np.isfinite(T)) else np.asarray(T0, float)

    def _fits(self, res: StereoLines):
        """The tracked fits of both images of a frame (``(2M, …)``: left, then right; the fields of
        :func:`tracked_fits`, from the tracker's inlier summaries ``centroid``/``spread``), their
        virtual points ``(2, M, 2, 3)`` and weights ``(2, M)`` (:func:`stream_pose.virtual_points`),
        built once per frame in one batch (the pose refinement's attempts and the law read the
        same ones)."""
        if self._fit_cache[0] is not res:
            ql, qr = res.quality_left, res.quality_right
            if ql.centroid is None or qr.centroid is None:  # measurements built without the summaries
                both = SimpleNamespace(**{k: np.concatenate([getattr(ql, k), getattr(qr, k)])
                                          for k in ("points", "inliers", "lines", "rms")})
                f = tracked_fits(both)
            else:
                l = np.concatenate([ql.lines, qr.lines])
                d = np.empty((len(l), 2))
                d[:, 0] = l[:, 1]
                np.negative(l[:, 0], out=d[:, 1])
                f = {"line": l, "centroid": np.concatenate([ql.centroid, qr.centroid]), "direction": d,
                     "spread": np.concatenate([ql.spread, qr.spread]),
                     "count": np.concatenate([ql.n_inliers, qr.n_inliers]).astype(float),
                     "residual_rms": np.concatenate([ql.rms, qr.rms])}
            M = len(ql.lines)
            P, sw = virtual_points(f["centroid"], f["direction"], f["spread"], f["count"])
            self._fit_cache = (res, (f, P.reshape(2, M, 2, 3), sw.reshape(2, M)))
        return self._fit_cache[1]

    def _spread_ok(self, valid) -> bool:
        key = valid.tobytes()
        ok = self._spread_cache.get(key)
        if ok is None:
            vv = self.target.v[valid]
            c = np.abs(vv @ vv.T) + 2.0 * np.eye(len(vv))
            ok = self._spread_cache[key] = bool(np.sqrt(max(0.0, 1.0 - float(c.min()) ** 2)) >= 0.05)
        return ok

    def _lost_reason(self, res) -> str:
        bad = [f"{int(i)}: {r}" for i, r, lost in zip(res.ids, res.reason, res.lost) if lost]
        good = int((~res.lost).sum())
        return f"{good} good line(s), the law needs {self.need_lines}" + (f"; {', '.join(bad)}" if bad else "")

    def _law(self, res: StereoLines, valid, v, w, T_des_cur):
        """The law's command on the tracked lines, given the frame's pose ``T_des_cur`` (rig frame):
        ``(output, twist (1, 6) in the rig frame)``."""
        k = self.law_lines
        ok = valid[k]
        nan = np.where(ok[:, None], 0.0, np.nan)
        L = np.stack([res.l_left[k], res.l_right[k]])  # (2, n, 3), signs aligned with the target's
        L *= np.where(np.einsum("cni,cni->cn", L[..., :2], self._target_ab2) < 0, -1.0, 1.0)[..., None]
        L += nan
        fl = fr = None
        if self.law.needs_fits:
            f, M = self._fits(res)[0], len(res.ids)
            fl, fr = (ImageLineFit(**{key: val[off + k][None] for key, val in f.items()}) for off in (0, M))
        c = self._c_mid
        # the pose in the midpoint frame (X_rig = X_mid + c): T_mid = [R, R c + t − c]
        T_mid = np.array(T_des_cur, float)
        T_mid[:3, 3] += T_mid[:3, :3] @ c - c
        vk = v[k] + nan
        obs = Observation(v=vk[None], w=(w[k] - vk @ self._cxT)[None], valid=ok[None],
                          conditioning=np.where(ok, res.conditioning[k], 0.0)[None],
                          l_left=L[0][None], l_right=L[1][None], fits_left=fl, fits_right=fr,
                          T_des_cur=T_mid[None])
        out, self.law_state = self.law.step(obs, self.law_state)
        # the screw of the midpoint frame in the rig frame: V = V_mid + c × Ω (same Ω)
        tw = out.twist.copy()
        tw[:, :3] += tw[:, 3:] @ self._cxT
        return out, tw


def pose_columns(T) -> tuple[float, ...]:
    """``(tx_m, ty_m, tz_m, rx_deg, ry_deg, rz_deg)`` of a pose (rotation vector), NaN for None."""
    if T is None:
        return (float("nan"),) * 6
    rv = np.degrees(so3.log(T[:3, :3]))
    return tuple(float(x) for x in (*T[:3, 3], *rv))
