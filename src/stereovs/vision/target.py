"""The taught target: the object's 3D lines seen from the desired rig pose, as a JSON file.

``stereovs teach`` writes it, ``stereovs track`` reads it. Contents (rig frame of the
calibration that taught it: the left camera's for a loaded calibration; metres, pixels):

* ``v``, ``w`` ``(n, 3)``: normalised Plücker lines (``|v| = 1``, ``v·w = 0``, thesis §2.3.2);
* ``endpoints`` ``(n, 2, 3)``: the visible 3D extent of each line (ordered along ``v``);
* ``l_left``, ``l_right`` ``(n, 3)``: the desired image lines (``a² + b² = 1``, oriented like
  ``v``), ``seg_left``, ``seg_right`` ``(n, 2, 2)`` their segments (ideal pixels);
* ``polarity_left``, ``polarity_right`` ``(n,)``: +1 when the image is brighter on the
  positive side of the oriented image line, −1 darker;
* quality per line: ``conditioning`` (sine of the angle between the interpretation planes,
  §2.3.6), ``direction_std_deg`` and ``moment_std_m`` (spread over the averaged frames),
  ``frames_seen``; and ``n_frames`` averaged, ``image_size`` ``[W, H]``, ``calibration``
  (the file it was taught with) and ``source``.

:func:`read_target` validates every key and raises :class:`~stereovs.errors.ConfigError`
naming the file, the key and the value (the CLI exits 2). The file is strict JSON (no NaN).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereovs.errors import ConfigError

__all__ = ["TaughtTarget", "read_target", "write_target", "FORMAT"]

#: the ``format`` key of a target file
FORMAT = "stereovs-taught-target/1"

_ARRAYS = {  # key → shape after the line count n
    "v": (3,), "w": (3,), "endpoints": (2, 3), "l_left": (3,), "l_right": (3,),
    "seg_left": (2, 2), "seg_right": (2, 2), "polarity_left": (), "polarity_right": (),
    "conditioning": (), "direction_std_deg": (), "moment_std_m": (), "frames_seen": (),
}


@dataclass(frozen=True, eq=False)
class TaughtTarget:
    """The taught lines (see the module doc); arrays are read-only copies."""

    v: np.ndarray
    w: np.ndarray
    endpoints: np.ndarray
    l_left: np.ndarray
    l_right: np.ndarray
    seg_left: np.ndarray
    seg_right: np.ndarray
    polarity_left: np.ndarray
    polarity_right: np.ndarray
    conditioning: np.ndarray
    direction_std_deg: np.ndarray
    moment_std_m: np.ndarray
    frames_seen: np.ndarray
    n_frames: int
    image_size: tuple[int, int]
    calibration: str = ""
    source: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        _validate(self, "TaughtTarget")

    @property
    def n_lines(self) -> int:
        return int(self.v.shape[0])

    def control_target(self, lines=None):
        """The :class:`stereovs.control.base.Target` of the laws (lines ``lines`` only, default all)."""
        from stereovs.control.base import Target

        idx = np.arange(self.n_lines) if lines is None else np.asarray(lines, int)
        return Target(v=self.v[idx].copy(), w=self.w[idx].copy(), l_left=self.l_left[idx].copy(),
                      l_right=self.l_right[idx].copy())

    def to_json(self) -> dict:
        out = {"format": FORMAT, "frame": "rig (left camera for a loaded calibration)", "units": "m, px",
               "n_lines": self.n_lines, "n_frames": int(self.n_frames), "image_size": list(self.image_size),
               "calibration": self.calibration, "source": self.source}
        for k in _ARRAYS:
            out[k] = np.asarray(getattr(self, k), float).tolist()
        out["frames_seen"] = [int(x) for x in self.frames_seen]
        if self.extra:
            out["extra"] = self.extra
        return out


def _validate(t: TaughtTarget, where: str) -> None:
    def bad(key, why, value=None):
        got = "" if value is None else f" (got {value!r})"
        raise ConfigError(f"{where}: key {key!r}: {why}{got}")

    n = None
    for key, tail in _ARRAYS.items():
        try:
            a = np.array(getattr(t, key), dtype=float)
        except (TypeError, ValueError):
            bad(key, "must be an array of numbers")
        if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
            bad(key, f"must have shape (n, {', '.join(map(str, tail))})".replace(", )", ")"), list(a.shape))
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            bad(key, f"has {a.shape[0]} lines but 'v' has {n}")
        if not np.all(np.isfinite(a)):
            bad(key, "must be finite numbers (no NaN or infinity)")
        a.setflags(write=False)
        object.__setattr__(t, key, a)
    if n < 2:
        bad("v", f"a target needs at least 2 lines, got {n}")
    if np.any(np.abs(np.linalg.norm(t.v, axis=-1) - 1.0) > 1e-6):
        bad("v", "directions must be unit vectors")
    if np.any(np.abs(np.einsum("nk,nk->n", t.v, t.w)) > 1e-6):
        bad("w", "moments must be orthogonal to the directions (v·w = 0)")
    for key in ("l_left", "l_right"):
        if np.any(np.abs(np.hypot(getattr(t, key)[:, 0], getattr(t, key)[:, 1]) - 1.0) > 1e-6):
            bad(key, "image lines must be normalised (a² + b² = 1)")
    for key in ("polarity_left", "polarity_right"):
        if np.any(~np.isin(getattr(t, key), (-1.0, 1.0))):
            bad(key, "polarities must be +1 or -1", getattr(t, key).tolist())
    if np.any(t.conditioning < 0) or np.any(t.conditioning > 1):
        bad("conditioning", "must be in [0, 1]", t.conditioning.tolist())
    if np.any(t.frames_seen < 1) or np.any(t.frames_seen != np.round(t.frames_seen)):
        bad("frames_seen", "must be positive integers", t.frames_seen.tolist())
    if isinstance(t.n_frames, bool) or not isinstance(t.n_frames, (int, np.integer)) or t.n_frames < 1:
        bad("n_frames", "must be a positive integer", t.n_frames)
    size = t.image_size
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s > 0 for s in size)):
        bad("image_size", "must be [width, height] in pixels (positive integers)", size)
    object.__setattr__(t, "image_size", (int(size[0]), int(size[1])))
    for key in ("calibration", "source"):
        if not isinstance(getattr(t, key), str):
            bad(key, "must be a string", getattr(t, key))
    if not isinstance(t.extra, dict):
        bad("extra", "must be an object", t.extra)


def write_target(path, target: TaughtTarget) -> None:
    """Write ``target`` as strict JSON to ``path`` (parent folders created)."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(target.to_json(), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write the target ({exc.strerror or exc})") from None


def read_target(path) -> TaughtTarget:
    """Read and validate a target file; ConfigError naming the file, key and value otherwise."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: target file not found")
    try:
        data = json.loads(p.read_text(encoding="utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file (a stereovs target is JSON)") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a target file is a JSON object, got {type(data).__name__}")
    if data.get("format") != FORMAT:
        raise ConfigError(f"{path}: key 'format': expected {FORMAT!r} (a file written by stereovs teach), "
                          f"got {data.get('format')!r}")
    missing = [k for k in (*_ARRAYS, "n_frames", "image_size") if k not in data]
    if missing:
        raise ConfigError(f"{path}: missing key(s) {missing}")
    kwargs = {k: data[k] for k in _ARRAYS}
    try:
        kwargs["frames_seen"] = np.asarray(kwargs["frames_seen"], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: key 'frames_seen': must be an array of numbers") from None
    size = data["image_size"]
    try:
        return TaughtTarget(**kwargs, n_frames=data["n_frames"],
                            image_size=tuple(size) if isinstance(size, list) else size,
                            calibration=data.get("calibration", ""), source=data.get("source", ""),
                            extra=data.get("extra", {}))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {str(exc).removeprefix('TaughtTarget: ')}") from None


def _no_constant(name):
    raise ValueError(f"non-finite number {name} (strict JSON has no NaN or Infinity)")
