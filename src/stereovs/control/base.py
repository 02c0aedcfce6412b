"""The one small interface every control law implements.

A law is built once per simulation (or campaign batch) from its configuration, the
controller's stereo-rig model (which may differ from the true rig) and the *target*: the
features measured at the desired pose. At each iteration it receives an
:class:`Observation` of the current view — measured quantities only, never the ground truth
— and returns a :class:`LawOutput`: the rig velocity screw and, for articulated objects, the
object's joint rates.

Batch-first: every array has a leading batch dimension ``B`` (one run is ``B = 1``); laws
never loop over runs or lines in Python.

Velocity convention (``docs/conventions.md``): ``τ = (V, Ω)``, the rig's own velocity in the
current rig frame (m per unit time, rad per unit time; the unit of time is the iteration's
``dt``). With it a static line moves in the rig frame as ``v̇ = −Ω × v``,
``ẇ = −Ω × w − V × v`` — the opposite sign of the thesis's eq. 2.5–2.7.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np

from stereovs.errors import ConfigError
from stereovs.geometry.image_lines import ImageLineFit
from stereovs.geometry.stereo import StereoRig


@dataclass(frozen=True)
class Gains:
    """Positive gains (per unit time): translation λ_V, rotation λ_Ω, object joints λ_ψ."""

    translation: float = 0.15
    rotation: float = 0.15
    joint: float = 0.15

    def __post_init__(self):
        for k in ("translation", "rotation", "joint"):
            val = getattr(self, k)
            if not (isinstance(val, (int, float)) and np.isfinite(val) and val > 0):
                raise ConfigError(f"gain_{k}: must be a positive number, got {val!r}")


@dataclass(frozen=True)
class Target:
    """What the controller knows of the goal, measured at the desired pose.

    ``v, w (n, 3)``: the object lines in the desired rig frame (normalised Plücker);
    ``l_left, l_right (n, 3)``: their desired image lines (pixels, ``a² + b² = 1``);
    ``joint_angles (k,)``: desired object joint angles ψ* (radians) for articulated objects;
    ``joint_axis_sign (k,)``: ±1, the sign of ``(v*_i × v*_{i+1}) · Z_i`` for each joint's
    axis ``Z_i`` (from the object model), which orients the measured joint angles;
    ``link_of_line (n,)``: the link each line belongs to (0 for rigid objects).
    """

    v: np.ndarray
    w: np.ndarray
    l_left: np.ndarray
    l_right: np.ndarray
    joint_angles: np.ndarray = field(default_factory=lambda: np.zeros(0))
    joint_axis_sign: np.ndarray = field(default_factory=lambda: np.zeros(0))
    link_of_line: np.ndarray | None = None

    @property
    def n_lines(self) -> int:
        return int(self.v.shape[-2])

    @property
    def n_joints(self) -> int:
        return int(np.size(self.joint_angles))


@dataclass(frozen=True)
class Observation:
    """One measurement of the current view, batch-first (``B`` runs, ``n`` lines).

    ``v, w (B, n, 3)``: reconstructed lines in the current rig frame with the controller's rig
    model, their signs aligned with the target (``v·v* > 0``, §3.1.2) unless the lines are
    oriented; NaN where not valid. ``valid (B, n)``: reconstructed and visible.
    ``conditioning (B, n)``: sine of the angle between the interpretation planes.
    ``l_left, l_right (B, n, 3)``: measured image lines (pixels), signs aligned with the
    target's image lines. ``fits_left, fits_right``: the line fits (for pose refinement), or None.
    ``T_des_cur (B, 4, 4)`` or None: the pose of the current rig frame in the desired one, when
    the measurer has already estimated it from these lines against the target, in the same
    frames (the stream tracker's pose, refined on the image residuals); the laws that need the
    Euclidean pose use it rather than estimating it again (NaN rows: not estimated). The
    simulator's measurers leave it None.
    """

    v: np.ndarray
    w: np.ndarray
    valid: np.ndarray
    conditioning: np.ndarray
    l_left: np.ndarray
    l_right: np.ndarray
    fits_left: ImageLineFit | None = None
    fits_right: ImageLineFit | None = None
    T_des_cur: np.ndarray | None = None

    @property
    def batch(self) -> int:
        return int(self.v.shape[0])


@dataclass(frozen=True)
class LawOutput:
    """The law's command and its task, batch-first.

    ``twist (B, 6)``: ``(V, Ω)`` rig body frame; ``joint_rates (B, k)``: object joints (rad per
    unit time; shape ``(B, 0)`` for rigid objects); ``task (B, m)``: the task-function vector
    e; ``task_norm (B,)``: ``‖e‖`` used by the stop rule; ``rotation_task_norm`` and
    ``translation_task_norm (B,)``: the two halves (for figures and sequential laws);
    ``singular (B,)``: the law could not compute a command (interaction matrix or pose
    degenerate) — the simulator stops the run with outcome ``singular``.
    """

    twist: np.ndarray
    task: np.ndarray
    task_norm: np.ndarray
    rotation_task_norm: np.ndarray
    translation_task_norm: np.ndarray
    singular: np.ndarray
    joint_rates: np.ndarray | None = None


@dataclass(frozen=True)
class OptionSpec:
    """A law option: its type, default value, documentation and allowed values — ``choices``
    for strings, ``[min, max]`` for numbers (open ends with ``min_open``/``max_open``).

    Numbers are always finite; without explicit bounds a number option is a tolerance or a
    count: ``0 ≤ value ≤ 1e6`` (:data:`OPTION_NUMBER_MAX`).
    """

    type: type
    default: Any
    doc: str
    choices: tuple | None = None
    min: float | None = 0.0
    max: float | None = None
    min_open: bool = False
    max_open: bool = False


#: upper bound of a number option without its own ``max``
OPTION_NUMBER_MAX = 1e6


def _option_problem(spec: OptionSpec, val) -> str | None:
    """Why ``val`` is not a valid value of the option (None when it is)."""
    if not isinstance(val, spec.type) or (spec.type is not bool and isinstance(val, bool)):
        return f"must be {spec.type.__name__}"
    if spec.choices is not None and val not in spec.choices:
        return f"must be one of {spec.choices}"
    if spec.type in (int, float):
        try:
            finite = math.isfinite(val)
        except OverflowError:
            finite = False
        if not finite:
            return "must be a finite number"
        hi = OPTION_NUMBER_MAX if spec.max is None else spec.max
        if spec.min is not None and (val <= spec.min if spec.min_open else val < spec.min):
            return f"must be {'>' if spec.min_open else '≥'} {spec.min:g}"
        if val >= hi if spec.max_open else val > hi:
            return f"must be {'<' if spec.max_open else '≤'} {hi:g}"
    return None


class ControlLaw(ABC):
    """Base class of the control laws. Subclasses set ``name``, ``summary``, ``options`` and
    implement :meth:`step` (and :meth:`initial_state` if they keep per-run state).

    ``min_lines`` / ``max_lines`` state how many object lines the law needs; ``articulated``
    whether it drives object joints; ``needs_fits`` whether it reads the line fits, ``needs_lines`` the Plücker lines ``v, w``. ``goal`` says what the law can bring to the goal, which
    the simulator's ground-truth ``reached_goal`` checks: ``"pose"`` (the full 6-DOF rig pose)
    or ``"lines"`` (the object lines at their desired Plücker coordinates — e.g. one line fixes
    only 4 DOF; sliding along it and turning about it stay free).
    """

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    thesis_ref: ClassVar[str] = ""
    options: ClassVar[Mapping[str, OptionSpec]] = {}
    min_lines: ClassVar[int] = 2
    max_lines: ClassVar[int | None] = None
    articulated: ClassVar[bool] = False
    goal: ClassVar[str] = "pose"
    #: whether the law reads ``Observation.fits_left/right`` (the measurer may skip them otherwise)
    needs_fits: bool = False
    #: whether the law reads the reconstructed Plücker lines ``Observation.v/w`` (a law that
    #: reads only the image lines lets the measurer skip the reconstruction; the engine still
    #: asks for them when the ``[visibility]`` layer is on, which reads them)
    needs_lines: bool = True

    def __init__(self, target: Target, rig: StereoRig, gains: Gains = Gains(), options: Mapping[str, Any] | None = None):
        self.target = target
        self.rig = rig
        self.gains = gains
        self.opts = self.validate_options(options or {})
        n = target.n_lines
        if n < self.min_lines or (self.max_lines is not None and n > self.max_lines):
            want = f"{self.min_lines}" + (f"–{self.max_lines}" if self.max_lines != self.min_lines else "")
            if self.max_lines is None:
                want = f"at least {self.min_lines}"
            raise ConfigError(f"law {self.name!r}: needs {want} object lines, the object has {n}")
        if self.articulated and target.n_joints == 0:
            raise ConfigError(f"law {self.name!r}: needs an articulated object ([articulated] joints)")
        self.setup()

    @classmethod
    def validate_options(cls, given: Mapping[str, Any]) -> dict[str, Any]:
        out = {}
        unknown = sorted(set(given) - set(cls.options))
        if unknown:
            raise ConfigError(
                f"law {cls.name!r}: unknown option(s) {unknown}; known: {sorted(cls.options) or 'none'}"
            )
        for key, spec in cls.options.items():
            val = given.get(key, spec.default)
            if spec.type is float and isinstance(val, int) and not isinstance(val, bool):
                val = float(val)
            why = _option_problem(spec, val)
            if why is not None:
                shown = repr(val) if len(repr(val)) <= 80 else repr(val)[:75] + " …"
                raise ConfigError(f"law {cls.name!r}: option {key!r} {why}, got {shown}")
            out[key] = val
        return out

    def setup(self) -> None:
        """Precompute what depends only on the target and the rig (optional)."""

    def initial_state(self, batch: int) -> dict[str, np.ndarray]:
        """Per-run state (e.g. the phase of a sequential law); empty by default."""
        return {}

    @abstractmethod
    def step(self, obs: Observation, state: dict[str, np.ndarray]) -> tuple[LawOutput, dict[str, np.ndarray]]:
        """Compute the command for the current observation; returns the output and the new state."""

    # --- helpers shared by the laws ---------------------------------------------------------
    @staticmethod
    def rigid_output(V, W, task, rot_norm, tr_norm, singular, n_joints: int = 0) -> LawOutput:
        """Assemble a LawOutput, zeroing the command where singular or not finite."""
        twist = np.concatenate([V, W], axis=-1)
        if np.isfinite(twist).all():  # then only the singular runs are bad
            bad = np.array(singular, dtype=bool)
        else:
            bad = singular | ~np.isfinite(twist).all(axis=-1)
        if bad.any():  # else np.where would copy the same values
            twist = np.where(bad[..., None], 0.0, twist)
        finite = np.isfinite(task)
        if finite.all():  # every task finite: nothing to replace (the same numbers)
            norm = np.sqrt(np.sum(task ** 2, axis=-1))
        else:
            task = np.where(finite, task, np.nan)
            norm = np.sqrt(np.sum(np.where(finite, task, 0.0) ** 2, axis=-1))
        return LawOutput(
            twist=twist,
            task=task,
            task_norm=np.where(bad, np.inf, norm) if bad.any() else norm,
            rotation_task_norm=rot_norm,
            translation_task_norm=tr_norm,
            singular=bad,
            joint_rates=np.zeros((twist.shape[0], n_joints)),
        )
