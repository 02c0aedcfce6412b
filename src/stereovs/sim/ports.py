"""The servo loop's plug-in points: the :class:`Measurer` and :class:`Plant` ports and their registry.

The engine (:func:`stereovs.sim.engine.simulate`) knows a measurer and a plant only through
these two protocols: it calls their declared methods and reads their declared abilities,
and never probes an object for a method or a parameter. An adapter states what it can do:

* **abilities** are class attributes, ``False`` unless the adapter says otherwise —
  :attr:`Measurer.measures_subsets`, :attr:`Plant.moves_subsets` (both needed for the engine
  to compute only the runs still active when no history is recorded), :attr:`Measurer.ideal`
  (exact lines but for the scenario's noise model: the stop rule's numerical floor),
  :attr:`Plant.screens_commands` (the plant stops non-finite commands itself),
  :attr:`Measurer.refills` and :attr:`Plant.refills` (a slot of the batch can be handed to a
  new run: ``restart``, one iteration number per run; continuous batching of a chunk);
* **optional behaviour** is a method of the port with a neutral default, which the engine
  always calls: :meth:`Plant.observe` (does nothing), :meth:`Plant.step_object_joints`
  (exact integration), :meth:`Plant.write_outputs` (adds nothing), ``validate_table``
  (accepts only the selecting key), :meth:`Plant.initial_record` (records nothing),
  :meth:`Plant.joint_rate_model` (None: no arm, no joint limits for the ``[visibility]`` layer).

The built-in adapters subclass the ports explicitly, so they inherit the defaults; a class
that does not subclass them must define every member listed in :data:`MEASURER_MEMBERS` /
:data:`PLANT_MEMBERS` (checked when it is loaded).

Registration: Python entry points (``pyproject.toml``), one group per port —
``[project.entry-points."stereovs.measurers"]`` (``[measurement] mode``) and
``[project.entry-points."stereovs.plants"]`` (``[robot] model``), ``name = "module:Class"``.
A name is imported only when a scenario asks for it (a line-mode run never imports OpenCV's
tracker or MuJoCo), ``stereovs.sim`` imports no adapter package, and another installed
distribution can add a measurer or a plant without touching this one
(``docs/simulator.md``, "Plug-in points").
"""

from __future__ import annotations

import functools
from abc import abstractmethod
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from stereovs.errors import ConfigError
from stereovs.tables import TableReader

#: entry-point group of the measurers (``[measurement] mode``)
MEASURER_GROUP = "stereovs.measurers"
#: entry-point group of the plants (``[robot] model``)
PLANT_GROUP = "stereovs.plants"


@dataclass
class PlantStep:
    """Result of one plant step for ``B`` runs: new poses ``T_obj_rig (B, 4, 4)``, a per-run
    outcome ('' = none; the whole field None when no run stops), extra per-run values to record
    in the history (arrays with leading dimension B, same keys as :meth:`Plant.initial_record`)."""

    T_obj_rig: np.ndarray
    outcome: np.ndarray | None
    record: dict = field(default_factory=dict)


class JointRateModel(NamedTuple):
    """How an arm carrying the rig turns the commanded screw into joint rates, for ``B'`` runs:
    joints ``q (B', k)`` (rad) now, the range ``[lower, upper] (k,)`` (rad) the plant lets them
    reach (its own stop: hard limits less its stop margin), and the map ``G (B', k, 6)`` with
    ``q̇ = G τ`` (rad/s) for a rig body screw ``τ = (V, Ω)`` (m/s, rad/s) — the plant's own
    inverse (e.g. damped least squares), to first order what its next :meth:`Plant.step` does
    with ``τ`` up to a scale in (0, 1] (speed limits). A tuple: ``(q, lower, upper, G)``."""

    q: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    G: np.ndarray


def _only_key(table: dict, sc, section: str, key: str, value: str) -> None:
    """No key in ``[section]`` but the one that selects the adapter (through the one table reader)."""
    extra = sorted(set(map(str, table)) - {key})
    if extra:
        TableReader(getattr(sc, "source", "<scenario>")).fail(f"{section}.{extra[0]}",
                                                             f"unknown key for {key} {value!r} (only {key!r})")


class Measurer(Protocol):
    """How the controller measures the lines (``[measurement] mode = name``).

    Built once per simulation as ``cls(scenario, model_rig, target, keys)`` (``keys (B,)``: the
    runs' random keys, :func:`stereovs.sim.noise.run_keys`), then :meth:`measure` once per
    iteration.
    """

    #: the ``[measurement] mode`` it is registered under
    name: ClassVar[str]
    #: ``measure(..., runs=r)`` measures only the runs ``r`` of the batch (indices or a slice)
    measures_subsets: ClassVar[bool] = False
    #: the lines are exact but for the scenario's ``[noise]`` model (ideal lines): with no noise
    #: the stop rule then waits for the numerical floor; False for a measurer with noise of its
    #: own (rendered images, sensor noise)
    ideal: ClassVar[bool] = False
    #: ``measure(..., lines=False)`` is accepted: it may skip the Plücker lines (``Observation.v/w``
    #: NaN; the conditioning and validity still computed). The engine passes ``lines`` only to a
    #: measurer that declares it, when neither the law nor the ``[visibility]`` layer reads them
    omits_lines: ClassVar[bool] = False
    #: the measurer has ``restart(slots, keys)`` — slots ``slots`` (indices) of the batch now hold
    #: new runs with random keys ``keys``: forget what was kept of the runs before — and
    #: :meth:`measure` takes one iteration number per run: a streamed batch
    #: (``engine.simulate(..., batch=…)``) may then hand a finished run's slot to the next run.
    #: Requires :attr:`measures_subsets`
    refills: ClassVar[bool] = False

    @classmethod
    def validate_table(cls, table: dict, sc) -> None:
        """Check the ``[measurement]`` table at load time (ConfigError naming file and key).
        Default: no key but ``mode``."""
        _only_key(table, sc, "measurement", "mode", cls.name)

    @abstractmethod
    def measure(self, T_obj_rig, seg_obj, iteration: int, runs=slice(None), fits: bool = True) -> tuple[Any, Any]:
        """Measure the runs ``runs`` (their true poses ``T_obj_rig (B', 4, 4)``, object segments
        ``(B', n, 2, 3)`` or ``(n, 2, 3)``, metres) at ``iteration``: the
        :class:`~stereovs.control.base.Observation` for the law and the true
        :class:`~stereovs.sim.measure.Visibility` (``tracking_lost`` may flag runs whose tracker
        lost a line). The engine passes ``runs`` other than ``slice(None)`` only to a measurer
        that :attr:`measures_subsets`; ``fits=False`` says the law reads no line fits (a measurer
        may then skip them). ``iteration`` is an integer, or an integer array ``(B',)`` (each
        run's own iteration) for a measurer that :attr:`refills`."""


class Plant(Protocol):
    """What moves the rig (``[robot] model = name``); batch-first.

    Built once per simulation with :meth:`from_table`; per iteration the engine calls
    :meth:`observe` after the measurement, then :meth:`step` with the commanded screws and
    :meth:`step_object_joints` with the law's joint rates. The values of
    :meth:`initial_record` and ``PlantStep.record`` are kept as ``history["robot_<key>"]``.
    """

    #: the ``[robot] model`` it is registered under (one class may serve several models)
    name: ClassVar[str]
    #: ``step(..., runs=r)`` moves only the runs ``r`` of the batch (indices or a slice). A plant
    #: that watches the whole batch's measurements in :meth:`observe` leaves it False.
    moves_subsets: ClassVar[bool] = False
    #: the plant receives non-finite commands and stops those runs itself, with an outcome of its
    #: own (a robot's safety layer: ``non_finite_command``); otherwise the engine ends them as
    #: ``diverged`` and hands the plant a zero screw
    screens_commands: ClassVar[bool] = False
    #: the plant has ``restart(slots, T_obj_rig)`` — slots ``slots`` (indices) of the batch now
    #: hold new runs starting at the rig poses ``T_obj_rig (len(slots), 4, 4)`` — and
    #: :meth:`observe` takes one time per run: a streamed batch may then hand a finished run's
    #: slot to the next run. Requires :attr:`moves_subsets`
    refills: ClassVar[bool] = False

    @classmethod
    def validate_table(cls, table: dict, sc) -> None:
        """Check the ``[robot]`` table at load time (ConfigError naming file and key).
        Default: no key but ``model``."""
        _only_key(table, sc, "robot", "model", table.get("model", cls.name))

    @classmethod
    @abstractmethod
    def from_table(cls, table: dict, sc, T_obj_rig) -> "Plant":
        """Build for the batch's initial rig poses ``T_obj_rig (B, 4, 4)`` (object frame = world)."""

    def initial_record(self) -> dict:
        """Per-run values to record before the first command (e.g. ``{"q_deg": (B, 6)}``)."""
        return {}

    @abstractmethod
    def step(self, twist, dt: float, active, runs=slice(None)) -> PlantStep:
        """Apply the commanded body screws ``twist (B', 6)`` (m and rad per unit time; zero for
        finished runs, ``active (B',)`` False) for ``dt``; ``runs`` as in :attr:`moves_subsets`."""

    def joint_rate_model(self, runs=slice(None)) -> JointRateModel | None:
        """The arm's joints, their range and the screw-to-joint-rate map of the runs ``runs`` at
        the current poses (before the next :meth:`step`), for the ``[visibility]`` layer's
        joint-limit rows (``stereovs.control.visibility``); ``runs`` as in :attr:`moves_subsets`.
        Default None: no arm (the layer then has no joint rows)."""
        return None

    def observe(self, obs, vis, time_s) -> None:
        """Called after every measurement (the Observation, the true Visibility, its time in s,
        one per run ``(B',)`` for a plant that :attr:`refills`):
        e.g. a safety layer's watchdog and feature checks. Default: nothing."""

    def step_object_joints(self, q, rates, dt: float) -> np.ndarray:
        """The articulated object's joints after ``dt`` at the law's ``rates (B', k)`` (rad):
        default the exact integration ``q + rates dt`` (a plant may model the motors)."""
        return q + rates * dt

    @classmethod
    def write_outputs(cls, out_dir, sc, result, summary: dict, figures: bool) -> None:
        """Add the plant's entries to ``summary`` and (with ``figures``) its figures in
        ``out_dir``, after :func:`stereovs.sim.outputs.write_run`. Default: nothing."""


#: what a registered measurer class must have (the port's members)
MEASURER_MEMBERS = ("name", "measures_subsets", "ideal", "validate_table", "measure")
#: what a registered plant class must have
PLANT_MEMBERS = ("name", "moves_subsets", "screens_commands", "validate_table", "from_table", "initial_record", "step", "observe", "step_object_joints", "write_outputs", "joint_rate_model")
_PORTS = {MEASURER_GROUP: ("measurer", MEASURER_MEMBERS), PLANT_GROUP: ("plant", PLANT_MEMBERS)}
_FLAGS = ("measures_subsets", "ideal", "moves_subsets", "screens_commands")
#: abilities added to the ports later: an adapter that does not state one lacks it (False)
OPTIONAL_FLAGS = ("refills",)


@functools.cache
def registered(group: str) -> dict[str, str]:
    """The names registered in an entry-point ``group`` → ``"module:Class"`` (sorted by name)."""
    if group not in _PORTS:
        raise ValueError(f"unknown port group {group!r}; ports: {', '.join(_PORTS)}")
    eps = {ep.name: ep.value for ep in entry_points(group=group)}
    return dict(sorted(eps.items()))


def missing_members(cls, group: str) -> list[str]:
    """The port members ``cls`` lacks (or whose ability flag is not a bool), in port order."""
    members = _PORTS[group][1]
    out = [m for m in members if not hasattr(cls, m)]
    out += [m for m in _FLAGS if m in members and hasattr(cls, m) and not isinstance(getattr(cls, m), bool)]
    out += [m for m in OPTIONAL_FLAGS if hasattr(cls, m) and not isinstance(getattr(cls, m), bool)]
    if ability(cls, "refills") and not callable(getattr(cls, "restart", None)):
        out.append("restart (refills = True)")
    return out


def ability(cls, flag: str) -> bool:
    """The optional ability ``flag`` (:data:`OPTIONAL_FLAGS`) of an adapter class: False
    unless the class states it."""
    if flag not in OPTIONAL_FLAGS:
        raise ValueError(f"unknown optional ability {flag!r}; optional: {', '.join(OPTIONAL_FLAGS)}")
    return getattr(cls, flag, False) is True


@functools.cache
def _load(group: str, value: str):
    from importlib.metadata import EntryPoint

    return EntryPoint(name="", value=value, group=group).load()


def load(group: str, name: str, key: str, source: str = "<scenario>"):
    """The class registered as ``name`` in ``group``, checked against its port.

    ConfigError ``"<source>: <key>: …"`` when the name is unknown (listing the registered
    ones), when its module cannot be imported here (e.g. an optional extra missing), or when
    the class lacks a member of the port.
    """
    reg = registered(group)
    if name not in reg:
        raise ConfigError(f"{source}: {key}: unknown value {name!r}; available: {', '.join(reg)}")
    try:
        cls = _load(group, reg[name])
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"{source}: {key}: {name!r} is not available in this installation ({exc})") from None
    missing = missing_members(cls, group)
    if missing:
        raise ConfigError(f"{source}: {key}: {name!r} ({reg[name]}) is not a {_PORTS[group][0]} of "
                          f"stereovs.sim.ports: missing or wrong {', '.join(missing)}")
    return cls
