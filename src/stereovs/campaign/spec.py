"""Campaign files (TOML): which laws, how many runs, from which start poses — validated on load.

A campaign runs every selected law from the same sampled start poses around the desired pose
of a base scenario (object, rig, gains, stop rule, noise and calibration errors come from
the scenario, optionally overridden). The keys (``docs/campaigns.md``)::

    name = "pbvs_laws"                # default: the file stem
    title = "..."; description = "..."
    scenario = "fig3_4_euclidean"     # base scenario: built-in name or TOML path (relative to this file)
    laws = ["pbvs-*"]                 # law names or shell patterns over the registered laws
    runs = 1000                       # runs per law
    seed = 0                          # run i of every law starts from the same pose, sees the same noise
    chunk_runs = 1000                 # runs per chunk (the unit of work, files and resumption; does not change results)
    batch_runs = 1000                 # runs computed at once: a larger chunk streams through the batch (does not change results)
    adapt_lines = true                # a law taking at most m lines uses the object's first m lines
    bins = 6                          # bins of the success-vs-start plots
    [start]                           # start poses: the rig displaced from its desired pose
    rotation_deg = [0.0, 90.0]        # range of the rotation angle
    angle_distribution = "uniform"    # "uniform" in angle | "haar" (density ∝ 1 − cos θ, uniform rotations)
    axis = "sphere"                   # "sphere" | "optical" (±z) | "image_plane" (in x–y) | [x, y, z]
    rotation_center = "object"        # "object" (centroid at the goal) | "rig" | [x, y, z] (desired rig frame, m)
    translation_m = [0.0, 0.3]        # range of the distance of the extra translation
    translation_distribution = "uniform"   # "uniform" in distance | "volume" (uniform in the shell)
    translation_weights = [1, 1, 1]   # scales the (uniform) direction per axis, then renormalised
    min_conditioning = 1e-4           # every line reconstructable: sine between interpretation planes
    max_attempts = 1000               # rejection-sampling draws per run before giving up
    [noise]              pixel = 0.5; points_per_line = 100      # scenario keys, override the base
    [calibration_error]  rotation_deg = [0.5, 0, 0]; ...          # scenario keys, override the base
    [overrides]          iterations = 400; stop = {...}; ...      # any other scenario keys
    [per_law."pbvs-two-lines"]  scenario = "..."; overrides = {...}; lines = [0, 1]

Every error names the file, the key and the value (:class:`~stereovs.errors.ConfigError`).
"""

from __future__ import annotations

import copy
import fnmatch
import hashlib
import json
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from stereovs.tables import TableReader, read_toml
from stereovs.errors import ConfigError

TOP_KEYS = {
    "name", "title", "description", "scenario", "laws", "runs", "seed", "chunk_runs", "batch_runs", "adapt_lines",
    "bins", "start", "noise", "calibration_error", "overrides", "per_law",
}
START_KEYS = {
    "rotation_deg", "angle_distribution", "axis", "rotation_center", "translation_m", "translation_distribution",
    "translation_weights", "min_conditioning", "max_attempts",
}
PER_LAW_KEYS = {"scenario", "overrides", "lines"}
ANGLE_DISTRIBUTIONS = ("uniform", "haar")
AXIS_MODES = ("sphere", "optical", "image_plane")
CENTER_MODES = ("object", "rig")
TRANSLATION_DISTRIBUTIONS = ("uniform", "volume")
DEFAULT_SCENARIO = "fig3_4_euclidean"

#: bump when the meaning of a stored chunk changes (stored runs of another version are recomputed)
FORMAT_VERSION = 1


@dataclass(frozen=True)
class StartSpec:
    """How start poses are drawn: the rig is rotated about ``rotation_center`` by an angle in
    ``rotation_deg`` about an axis drawn from ``axis``, then translated by a vector of length in
    ``translation_m`` — all in the desired rig frame. Only starts where every line is inside both
    images (``stop.image_margin_px``), in front of both cameras (``stop.min_depth_m``) and
    reconstructable (conditioning > ``min_conditioning``) are kept."""

    rotation_deg: tuple[float, float] = (0.0, 30.0)
    angle_distribution: str = "uniform"
    axis: str | tuple[float, float, float] = "sphere"
    rotation_center: str | tuple[float, float, float] = "object"
    translation_m: tuple[float, float] = (0.0, 0.1)
    translation_distribution: str = "uniform"
    translation_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    min_conditioning: float = 1e-4
    max_attempts: int = 1000


@dataclass(frozen=True)
class LawCase:
    """One law of the campaign: its validated scenario table (canonical JSON, so workers need no
    files), the indices of the base object's lines it uses, and the rotation centre (m, desired
    rig frame)."""

    law: str
    scenario_json: str
    lines: tuple[int, ...]
    rotation_center_m: tuple[float, float, float]

    def scenario(self):
        """The :class:`~stereovs.sim.scenario.Scenario` of this case (cached per process)."""
        return _scenario_from_json(self.scenario_json, self.law)


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign. ``cases`` are the laws that run; ``skipped`` the laws a pattern
    selected but that cannot run on this object, with the reason."""

    name: str
    cases: tuple[LawCase, ...]
    runs: int
    seed: int
    chunk_runs: int = 1000
    bins: int = 6
    batch_runs: int = 1000
    start: StartSpec = StartSpec()
    title: str = ""
    description: str = ""
    skipped: tuple[tuple[str, str], ...] = ()
    source: str = "<memory>"
    raw: str = field(default="{}", compare=False)

    @property
    def laws(self) -> tuple[str, ...]:
        return tuple(c.law for c in self.cases)

    def case(self, law: str) -> LawCase:
        for c in self.cases:
            if c.law == law:
                return c
        raise ConfigError(f"{self.source}: law {law!r} is not part of this campaign ({', '.join(self.laws)})")

    def fingerprint(self) -> str:
        """Hash of everything that determines the result of run ``i`` (not ``runs``,
        ``chunk_runs``, ``batch_runs``, ``bins`` or texts): stored chunks are reused only when it matches."""
        payload = {
            "format": FORMAT_VERSION,
            "seed": self.seed,
            "start": asdict(self.start),
            "cases": [[c.law, json.loads(c.scenario_json), list(c.lines), list(c.rotation_center_m)] for c in self.cases],
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]

    def describe(self) -> dict:
        """Plain-JSON description for ``summary.json``."""
        return {
            "name": self.name,
            "title": self.title,
            "description": self.description,
            "source": self.source,
            "laws": list(self.laws),
            "runs_per_law": self.runs,
            "seed": self.seed,
            "chunk_runs": self.chunk_runs,
            "batch_runs": self.batch_runs,
            "bins": self.bins,
            "start": asdict(self.start),
            "skipped_laws": {law: why for law, why in self.skipped},
            "lines_per_law": {c.law: list(c.lines) for c in self.cases},
            "rotation_center_m": {c.law: list(c.rotation_center_m) for c in self.cases},
            "fingerprint": self.fingerprint(),
        }


@lru_cache(maxsize=32)
def _scenario_from_json(text: str, law: str):
    from stereovs.sim import scenario

    data = json.loads(text)
    return scenario.from_dict(data, source=f"<campaign case {law}>", name=data.get("name", law))


# --- loading --------------------------------------------------------------------------------
def builtin_dir():
    return resources.files("stereovs") / "campaigns"


def builtin_names() -> list[str]:
    """Names of the built-in campaigns (``stereovs campaign --list``)."""
    d = builtin_dir()
    if not d.is_dir():
        return []
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))


def read_raw(name_or_path: str | Path | None) -> tuple[dict, str, str, Path | None]:
    """The raw table of a campaign file or built-in campaign: ``(data, source, name, folder)``."""
    if name_or_path is None:
        return {}, "<command line>", "campaign", None
    s = str(name_or_path)
    path = Path(s)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ConfigError(f"{s}: campaign file not found")
        source, name, folder, res = str(path), path.stem, path.parent, path
    else:
        res = builtin_dir() / f"{s}.toml"
        if not res.is_file():
            raise ConfigError(
                f"{s!r} is neither a file nor a built-in campaign; built-ins: {', '.join(builtin_names()) or 'none'}"
            )
        source, name, folder = f"<builtin campaign {s}>", s, None
    return read_toml(res, source), source, name, folder


def load(name_or_path: str | Path | None = None, overrides: list[str] | None = None) -> CampaignSpec:
    """Load a campaign file (path), a built-in campaign (name) or, with ``None``, the defaults;
    ``overrides`` are ``key=value`` strings (dotted keys, TOML values) applied before validation."""
    from stereovs.sim.scenario import apply_overrides

    data, source, name, folder = read_raw(name_or_path)
    data = apply_overrides(data, overrides, source)
    return from_dict(data, source=source, name=str(data.get("name", name)), folder=folder)


#: upper bounds of the values that size memory or time (a clear error, not a memory error)
MAX_RUNS = 1_000_000
MAX_CHUNK_RUNS = 100_000
MAX_BINS = 1_000
MAX_ATTEMPTS = 1_000_000


def _mode_or_vector(rd: TableReader, table, key, path, default, modes, *, nonzero=False):
    val = table.get(key, default)
    if isinstance(val, str):
        if val not in modes:
            rd.fail(path, f"must be one of {', '.join(map(repr, modes))} or a list [x, y, z]", val)
        return val
    return rd.vector(table, key, path, default, n=3, nonzero=nonzero, min=-1e3, max=1e3)


def _range(rd: TableReader, table, key, path, default, lo, hi=None):
    a, b = rd.vector(table, key, path, default, n=2)
    if not (lo <= a <= b) or (hi is not None and b >= hi):
        top = f" and below {hi}" if hi is not None else ""
        rd.fail(path, f"must be [min, max] with {lo} ≤ min ≤ max{top}", [a, b])
    return (a, b)


def _start(rd: TableReader, data) -> StartSpec:
    st = rd.table(data, "start", allowed=START_KEYS)
    d = StartSpec()
    weights = rd.vector(st, "translation_weights", "start.translation_weights", list(d.translation_weights), n=3, max=1e6)
    if min(weights) < 0 or max(weights) <= 0:
        rd.fail("start.translation_weights", "must be three numbers ≥ 0, not all zero", list(weights))
    return StartSpec(
        rotation_deg=_range(rd, st, "rotation_deg", "start.rotation_deg", list(d.rotation_deg), 0.0, 180.0),
        angle_distribution=rd.choice(st, "angle_distribution", "start.angle_distribution", d.angle_distribution, ANGLE_DISTRIBUTIONS),
        axis=_mode_or_vector(rd, st, "axis", "start.axis", d.axis, AXIS_MODES, nonzero=True),
        rotation_center=_mode_or_vector(rd, st, "rotation_center", "start.rotation_center", d.rotation_center, CENTER_MODES),
        translation_m=_range(rd, st, "translation_m", "start.translation_m", list(d.translation_m), 0.0, 1e3),
        translation_distribution=rd.choice(st, "translation_distribution", "start.translation_distribution",
                                           d.translation_distribution, TRANSLATION_DISTRIBUTIONS),
        translation_weights=weights,
        min_conditioning=rd.number(st, "min_conditioning", "start.min_conditioning", d.min_conditioning, min=0.0, max=1.0,
                                   min_open=True, max_open=True),
        max_attempts=rd.integer(st, "max_attempts", "start.max_attempts", d.max_attempts, min=1, max=MAX_ATTEMPTS),
    )


def _deep_merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for key, val in extra.items():
        if isinstance(val, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], val)
        else:
            out[key] = copy.deepcopy(val)
    return out


def _scenario_raw(rd: TableReader, ref, path: str, folder: Path | None) -> tuple[dict, str]:
    """Raw table of a base scenario (built-in name, or path relative to the campaign file)."""
    from stereovs.sim import scenario

    if not isinstance(ref, str) or not ref:
        rd.fail(path, f"must be a built-in scenario name or a TOML path, got {ref!r}")
    p = Path(ref)
    candidates = ([folder / p] if folder is not None and not p.is_absolute() else []) + [p]
    for c in candidates:
        if c.is_file():
            src = str(c)
            break
    else:
        if p.suffix == ".toml":
            rd.fail(path, f"scenario file not found: {ref!r}")
        res = scenario.builtin_dir() / f"{ref}.toml"
        if not res.is_file():
            rd.fail(path, f"{ref!r} is neither a file nor a built-in scenario; built-ins: {', '.join(scenario.builtin_names())}")
        c, src = res, f"<builtin {ref}>"
    try:
        return read_toml(c, src), src
    except ConfigError as exc:
        rd.fail(path, f"scenario {exc}")


def _resolve_laws(rd: TableReader, value) -> tuple[list[str], set[str]]:
    """Expanded law names (registry order) and the subset named explicitly (not by a pattern)."""
    from stereovs.control import registry

    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(x, str) and x for x in value):
        rd.fail("laws", f"must be a law name or a list of law names / patterns, got {value!r}")
    known = registry.names()
    chosen, explicit = [], set()
    for item in value:
        if any(ch in item for ch in "*?["):
            hits = fnmatch.filter(known, item)
            if not hits:
                rd.fail("laws", f"pattern {item!r} matches no registered law; known laws: {', '.join(known)}")
        else:
            if item not in known:
                rd.fail("laws", f"unknown law {item!r}; known laws: {', '.join(known)}")
            hits = [item]
            explicit.add(item)
        chosen += [h for h in hits if h not in chosen]
    return chosen, explicit


def _rotation_center(raw: dict, start: StartSpec) -> tuple[float, float, float]:
    """The rotation centre in the desired rig frame (m)."""
    from stereovs.geometry import so3

    if not isinstance(start.rotation_center, str):
        return tuple(float(x) for x in start.rotation_center)
    if start.rotation_center == "rig":
        return (0.0, 0.0, 0.0)
    pts = np.asarray(raw["object"]["lines"], float).reshape(-1, 3)
    des = raw["desired"]
    R = so3.from_rotvec_deg(np.asarray(des.get("rotation", [0, 0, 0]), float))
    c = R @ pts.mean(axis=0) + np.asarray(des["translation"], float)
    return tuple(float(x) for x in c)


def _case(rd: TableReader, law: str, base_ref, data: dict, per: dict, adapt: bool, seed: int, name: str,
          start: StartSpec, folder: Path | None) -> tuple[LawCase | None, str]:
    """Build and validate the case of one law; ``(None, reason)`` when the law cannot run here."""
    from stereovs.control import registry
    from stereovs.sim import scenario

    law_cls = registry.get(law)
    key = f"per_law.{law}"
    base, src = _scenario_raw(rd, per.get("scenario", base_ref), f"{key}.scenario" if "scenario" in per else "scenario", folder)
    raw = copy.deepcopy(base)
    if raw.get("law") != law:
        raw.pop("law_options", None)  # options of the base scenario's own law
    for table, path in ((data.get("noise"), "noise"), (data.get("calibration_error"), "calibration_error")):
        if table is not None:
            if not isinstance(table, dict):
                rd.fail(path, f"must be a table, got {table!r}")
            raw = _deep_merge(raw, {path: table})
    raw = _deep_merge(raw, rd.table(data, "overrides", "overrides"))
    raw = _deep_merge(raw, rd.table(per, "overrides", f"{key}.overrides"))
    raw["law"] = law
    raw["seed"] = seed
    raw["name"] = f"{name}-{law}"
    obj = raw.get("object", {})
    lines_all = obj.get("lines") if isinstance(obj, dict) else None
    if not isinstance(lines_all, list) or not lines_all:
        rd.fail("scenario", f"scenario {src} has no [object] lines")
    n = len(lines_all)
    articulated_obj = bool(raw.get("articulated"))
    if "lines" in per:
        idx = per["lines"]
        if (not isinstance(idx, list) or not idx or any(isinstance(i, bool) or not isinstance(i, int) for i in idx)
                or any(not 0 <= i < n for i in idx) or len(set(idx)) != len(idx)):
            rd.fail(f"{key}.lines", f"must be distinct line indices in 0..{n - 1}, got {idx!r}")
        if articulated_obj:
            rd.fail(f"{key}.lines", "line subsets are not supported for articulated objects")
    else:
        idx = list(range(n))
        if law_cls.max_lines is not None and n > law_cls.max_lines:
            if not adapt or articulated_obj:
                return None, f"needs at most {law_cls.max_lines} lines, the object has {n} (set adapt_lines = true or per_law lines)"
            idx = list(range(law_cls.max_lines))
    if len(idx) < law_cls.min_lines:
        return None, f"needs at least {law_cls.min_lines} lines, the object has {len(idx)}"
    if law_cls.articulated and not articulated_obj:
        return None, "needs an articulated object (give per_law scenario with an [articulated] table)"
    full = copy.deepcopy(raw)
    raw["object"] = dict(obj, lines=[lines_all[i] for i in idx])
    text = json.dumps(raw, sort_keys=True)
    try:
        scenario.from_dict(json.loads(text), source=f"{rd.source}: law {law} (scenario {src})", name=raw["name"])
    except ConfigError as exc:
        raise ConfigError(str(exc) if str(exc).startswith(rd.source) else f"{rd.source}: law {law}: {exc}") from None
    return LawCase(law, text, tuple(idx), _rotation_center(full, start)), ""


def from_dict(data: dict, source: str = "<memory>", name: str = "campaign", folder: Path | None = None) -> CampaignSpec:
    """Validate a raw campaign table."""
    rd = TableReader(source)
    rd.top(data, "campaign", TOP_KEYS)
    for key in ("name", "title", "description"):
        rd.string(data, key, default="")
    name = rd.string(data, "name", default=str(name), max_length=200)
    if not name or any(ch in name for ch in "/\\"):
        rd.fail("name", "must be a non-empty name without slashes", name)
    runs = rd.integer(data, "runs", default=100, min=1, max=MAX_RUNS)
    seed = rd.integer(data, "seed", default=0, min=0, max=2 ** 63 - 1)
    chunk_runs = rd.integer(data, "chunk_runs", default=1000, min=1, max=MAX_CHUNK_RUNS)
    batch_runs = rd.integer(data, "batch_runs", default=1000, min=1, max=MAX_CHUNK_RUNS)
    bins = rd.integer(data, "bins", default=6, min=1, max=MAX_BINS)
    adapt = rd.boolean(data, "adapt_lines", default=True)
    start = _start(rd, data)
    laws, explicit = _resolve_laws(rd, data.get("laws", ["pbvs-euclidean"]))
    per_all = rd.table(data, "per_law", "per_law")
    for law, tab in per_all.items():
        if law not in laws:
            rd.fail(f"per_law.{law}", f"law {law!r} is not selected by laws = {data.get('laws')!r}")
        if not isinstance(tab, dict):
            rd.fail(f"per_law.{law}", f"must be a table, got {tab!r}")
        unknown = sorted(set(tab) - PER_LAW_KEYS)
        if unknown:
            rd.fail(f"per_law.{law}.{unknown[0]}", f"unknown key; allowed: {', '.join(sorted(PER_LAW_KEYS))}")
    base_ref = data.get("scenario", DEFAULT_SCENARIO)
    cases, skipped = [], []
    for law in laws:
        case, why = _case(rd, law, base_ref, data, per_all.get(law, {}), adapt, seed, name, start, folder)
        if case is None:
            if law in explicit or law in per_all:
                rd.fail("laws", f"law {law!r} cannot run on this campaign's object: {why}")
            skipped.append((law, why))
        else:
            cases.append(case)
    if not cases:
        rd.fail("laws", "no selected law can run on this object: " + "; ".join(f"{k}: {v}" for k, v in skipped))
    return CampaignSpec(
        name=name, cases=tuple(cases), runs=runs, seed=seed, chunk_runs=chunk_runs, batch_runs=batch_runs, bins=bins,
        start=start,
        title=str(data.get("title", "")), description=str(data.get("description", "")), skipped=tuple(skipped),
        source=source, raw=json.dumps(data, sort_keys=True, default=str),
    )


def with_values(spec: CampaignSpec, **changes: Any) -> CampaignSpec:
    """A copy with ``runs``, ``chunk_runs``, ``batch_runs`` or ``bins`` changed (validated)."""
    from dataclasses import replace

    rd = TableReader(spec.source)
    top = {"runs": MAX_RUNS, "chunk_runs": MAX_CHUNK_RUNS, "batch_runs": MAX_CHUNK_RUNS, "bins": MAX_BINS}
    for key, val in changes.items():
        if key not in top:
            rd.fail(key, "cannot be changed after loading")
        changes[key] = rd.integer(changes, key, min=1, max=top[key])
    return replace(spec, **changes)
