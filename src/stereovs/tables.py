"""One validated reader for every configuration table (scenario, campaign, law options, robot,
MuJoCo scene, vision settings).

:class:`TableReader` reads typed values out of a TOML table (a ``dict``) and raises
:class:`~stereovs.errors.ConfigError` on the first bad one, always as::

    "<file>: <key.path>: <reason> (got <value>)"

so the command line can print it and exit 2. Every reader takes the table, the key, an optional
``default`` (without one the key is required) and keyword-only bounds; ``path`` (default: the
reader's ``prefix`` + ``key``) is the name printed in messages. What each reader accepts:

- :meth:`~TableReader.number`: an int or a float, finite, not a boolean, within ``min``/``max``
  (inclusive unless ``min_open``/``max_open``); returns ``float``.
- :meth:`~TableReader.integer`: an int (a float only when integral, e.g. ``1e3``), not a
  boolean, within ``min``/``max``; returns ``int``. Give ``max`` wherever the value sizes an
  allocation (points per line, runs, bins, windows): a bound is the difference between a clear
  error and a memory error after seconds of work.
- :meth:`~TableReader.boolean`: ``true``/``false`` only (never ``0``/``1``).
- :meth:`~TableReader.string` / :meth:`~TableReader.choice`: a string (of bounded length), or
  one of a fixed set.
- :meth:`~TableReader.vector`: a list of ``n`` numbers (no booleans, no nested lists); returns a
  tuple of floats. :meth:`~TableReader.array`: nested lists of a given shape (``None`` for a
  free dimension, with ``max_size``), depth checked before any conversion; returns a float
  array.
- :meth:`~TableReader.table` / :meth:`~TableReader.top` / :meth:`~TableReader.check_keys`:
  sub-tables and unknown-key rejection; :meth:`~TableReader.within` a reader for a sub-table
  whose messages carry the sub-table's name.

:func:`parse_toml` and :func:`read_toml` turn TOML text or a file into a table, and every
failure (not UTF-8, invalid TOML, nesting too deep) into a ConfigError naming the file.

Example::

    rd = TableReader("my.toml")
    noise = rd.table(data, "noise", allowed={"pixel", "points_per_line"})
    pixel = rd.number(noise, "pixel", "noise.pixel", 0.0, min=0.0, max=1e3)
    n = rd.integer(noise, "points_per_line", "noise.points_per_line", 100, min=2, max=100_000)
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from stereovs.errors import ConfigError

__all__ = ["REQUIRED", "MAX_DEPTH", "TableReader", "parse_toml", "read_toml", "describe"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: default of a key that must be present
REQUIRED: Any = _Required()
_NO_VALUE = object()
#: deepest nesting of lists/tables accepted below a file's top table
MAX_DEPTH = 16
#: longest string value accepted (names, modes, texts)
MAX_STRING = 10_000


def describe(value, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (messages stay one readable line)."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"<{type(value).__name__} nested too deep>"
    except ValueError:  # an int of more than 4300 digits
        text = f"<{type(value).__name__} too large to print>"
    return text if len(text) <= limit else text[: limit - 5] + " …" + text[-3:]


def _depth(value, limit: int) -> int:
    """Nesting depth of lists/tuples/dicts in ``value``, counted up to ``limit + 1`` (iterative)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, (list, tuple, dict)):
            d += 1
            deepest = max(deepest, d)
            if d > limit:
                return d
            stack.extend((x, d) for x in (node.values() if isinstance(node, dict) else node))
    return deepest


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def parse_toml(text: str, source: str) -> dict:
    """Parse TOML text; ConfigError naming ``source`` when invalid or nested above :data:`MAX_DEPTH`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid TOML: nested too deep (at most {MAX_DEPTH} levels)") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"{source}: not valid TOML: {str(exc)[:120]}") from None
    if _depth(data, MAX_DEPTH + 1) > MAX_DEPTH + 1:
        raise ConfigError(f"{source}: tables or arrays nested deeper than {MAX_DEPTH} levels")
    return data


def read_toml(path: str | Path, source: str | None = None) -> dict:
    """Read and parse a TOML file (or an importlib resource); every failure — unreadable, not
    UTF-8, not TOML, too deep — is a ConfigError naming the file."""
    source = str(path) if source is None else source
    try:
        text = Path(path).read_bytes() if isinstance(path, (str, Path)) else path.read_bytes()
    except IsADirectoryError:
        raise ConfigError(f"{source}: is a folder, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"{source}: cannot be read: {exc.strerror or exc}") from None
    try:
        decoded = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not a UTF-8 text file (byte {exc.start}: {text[exc.start:exc.start + 1]!r})") from None
    return parse_toml(decoded, source)


class TableReader:
    """Typed, bounded access to a configuration table; every failure is a ConfigError
    ``"<source>: <prefix><key>: <reason> (got <value>)"``.

    ``source`` names the file; ``prefix`` (e.g. ``"robot."``) is put before every key of the
    messages, for readers of one sub-table (see :meth:`within`).
    """

    def __init__(self, source: str, prefix: str = ""):
        self.source = source
        self.prefix = prefix

    # --- messages and tables ----------------------------------------------------------------
    def within(self, name: str) -> "TableReader":
        """A reader of the sub-table ``name``: its messages say ``name.<key>``."""
        return type(self)(self.source, f"{self.prefix}{name}.")

    def _path(self, key: str, path: str | None) -> str:
        return f"{self.prefix}{key}" if path is None else path

    def fail(self, key: str, why: str, value: Any = _NO_VALUE):
        """Raise ``ConfigError("<source>: <key>: <why> (got <value>)")``; ``key`` is printed as
        given (it is a full path), the value only when given."""
        got = "" if value is _NO_VALUE else f" (got {describe(value)})"
        raise ConfigError(f"{self.source}: {key}: {why}{got}")

    def check_keys(self, table: dict, allowed: Iterable[str], path: str = "") -> None:
        """Reject any key of ``table`` outside ``allowed`` (``path``: the table's name)."""
        allowed = set(allowed)
        unknown = sorted(set(map(str, table)) - allowed)
        if unknown:
            where = f" in [{path}]" if path else ""
            full = f"{path}.{unknown[0]}" if path else f"{self.prefix}{unknown[0]}"
            self.fail(full, f"unknown key; allowed{where}: {', '.join(sorted(allowed)) or 'none'}")

    def top(self, data, what: str, allowed) -> dict:
        """The whole file's table: a dict (``what`` names the file's kind in the message) with
        no key outside ``allowed`` and no nesting deeper than :data:`MAX_DEPTH`."""
        if not isinstance(data, dict):
            raise ConfigError(f"{self.source}: a {what} must be a TOML table (got {describe(data)})")
        if _depth(data, MAX_DEPTH + 1) > MAX_DEPTH + 1:
            raise ConfigError(f"{self.source}: tables or arrays nested deeper than {MAX_DEPTH} levels")
        self.check_keys(data, allowed)
        return data

    def table(self, data: dict, key: str, path: str | None = None, allowed=None) -> dict:
        """The sub-table ``data[key]`` (``{}`` if absent), named ``path`` (default ``key``) in
        messages; with ``allowed``, any other key is rejected."""
        path = self._path(key, path)
        tab = data.get(key, {})
        if not isinstance(tab, dict):
            self.fail(path, f"must be a table [{path}]", tab)
        if allowed is not None:
            self.check_keys(tab, allowed, path)
        return tab

    def _get(self, table: dict, key: str, path: str, default):
        if key in table:
            return table[key], True
        if default is REQUIRED:
            self.fail(path, "is required")
        return default, False

    # --- scalars ----------------------------------------------------------------------------
    def _bounds(self, path, val, lo, hi, lo_open, hi_open, raw):
        if lo is not None and (val <= lo if lo_open else val < lo):
            self.fail(path, f"must be {'>' if lo_open else '≥'} {lo:g}", raw)
        if hi is not None and (val >= hi if hi_open else val > hi):
            self.fail(path, f"must be {'<' if hi_open else '≤'} {hi:g}", raw)

    def number(self, table: dict, key: str, path: str | None = None, default=REQUIRED, *,
               min: float | None = None, max: float | None = None,
               min_open: bool = False, max_open: bool = False, allow_none: bool = False) -> float:
        """A finite number (int or float, never a boolean) in ``[min, max]`` (open ends with
        ``min_open``/``max_open``), as ``float``. An absent key gives ``default`` as it is
        (``None`` is a valid default: "not set"); with ``allow_none`` a given ``None`` (tables
        built in Python; TOML has no null) is accepted too."""
        path = self._path(key, path)
        val, given = self._get(table, key, path, default)
        if not given:
            return val
        if val is None and allow_none:
            return None
        if not _is_number(val):
            self.fail(path, "must be a number", val)
        f = float(val) if not isinstance(val, int) or abs(val) < 2 ** 1023 else math.inf
        if not math.isfinite(f):
            self.fail(path, "must be a finite number", val)
        self._bounds(path, f, min, max, min_open, max_open, val)
        return f

    def integer(self, table: dict, key: str, path: str | None = None, default=REQUIRED, *,
                min: int | None = None, max: int | None = None,
                min_open: bool = False, max_open: bool = False) -> int:
        """An integer (a float only when finite and integral, e.g. ``1e3``; never a boolean) in
        ``[min, max]`` (open ends with ``min_open``/``max_open``). Give ``max`` when the value
        sizes an allocation."""
        path = self._path(key, path)
        val, given = self._get(table, key, path, default)
        if not given:
            return val
        if not _is_number(val):
            self.fail(path, "must be a number (an integer)", val)
        if isinstance(val, (float, np.floating)):
            if not math.isfinite(val) or val != math.floor(val):
                self.fail(path, "must be an integer", val)
        i = int(val)
        self._bounds(path, i, min, max, min_open, max_open, val)
        return i

    def boolean(self, table: dict, key: str, path: str | None = None, default=REQUIRED) -> bool:
        """``true`` or ``false`` (numbers and strings are refused)."""
        path = self._path(key, path)
        val, given = self._get(table, key, path, default)
        if not given:
            return val
        if not isinstance(val, (bool, np.bool_)):
            self.fail(path, "must be true or false", val)
        return bool(val)

    def string(self, table: dict, key: str, path: str | None = None, default=REQUIRED, *,
               choices: Iterable[str] | None = None, nonempty: bool = False,
               max_length: int = MAX_STRING) -> str:
        """A string (at most ``max_length`` characters; non-empty with ``nonempty``), one of
        ``choices`` when given."""
        path = self._path(key, path)
        val, given = self._get(table, key, path, default)
        if not given:
            return val
        if choices is not None:
            choices = tuple(choices)
            if not isinstance(val, str) or val not in choices:
                self.fail(path, f"must be one of {', '.join(map(repr, choices))}", val)
            return val
        if not isinstance(val, str):
            self.fail(path, "must be a string", val)
        if nonempty and not val:
            self.fail(path, "must be a non-empty string", val)
        if len(val) > max_length:
            self.fail(path, f"must be at most {max_length} characters long", val)
        return val

    def choice(self, table: dict, key: str, path: str | None = None, default=REQUIRED, choices: Iterable[str] = ()) -> str:
        """One of the strings ``choices``."""
        return self.string(table, key, path, default, choices=choices)

    # --- vectors and arrays -----------------------------------------------------------------
    def vector(self, table: dict, key: str, path: str | None = None, default=REQUIRED, *, n: int,
               min: float | None = None, max: float | None = None, nonzero: bool = False) -> tuple[float, ...]:
        """A list of ``n`` finite numbers (no booleans, no nested lists), each in ``[min, max]``;
        with ``nonzero`` not the zero vector. Returns a tuple of floats (``default`` unchecked,
        converted the same way unless ``None``)."""
        path = self._path(key, path)
        val, given = self._get(table, key, path, default)
        if not given:
            return None if val is None else tuple(float(x) for x in np.ravel(val))
        what = f"must be a list of {n} numbers"
        if isinstance(val, np.ndarray):
            val = val.tolist() if val.ndim == 1 else val
        if not isinstance(val, (list, tuple)) or len(val) != n:
            self.fail(path, what, val)
        for x in val:
            if not _is_number(x):
                self.fail(path, what, val)
        out = tuple(float(x) if not isinstance(x, int) or abs(x) < 2 ** 1023 else math.inf for x in val)
        if not all(math.isfinite(x) for x in out):
            self.fail(path, f"{what}, all finite", val)
        for x in out:
            if (min is not None and x < min) or (max is not None and x > max):
                lo = "-inf" if min is None else f"{min:g}"
                hi = "inf" if max is None else f"{max:g}"
                self.fail(path, f"every component must be in [{lo}, {hi}]", val)
        if nonzero and not any(out):
            self.fail(path, "must be a non-zero vector", val)
        return out

    def array(self, table: dict, key: str, path: str | None = None, default=REQUIRED, *,
              shape: tuple[int | None, ...], max_size: int = 100_000, what: str | None = None) -> np.ndarray:
        """Nested lists of numbers of the given ``shape`` (``None``: any length ≥ 1 there), at
        most ``max_size`` numbers, all finite, no booleans; the depth is checked before any
        conversion. ``what`` describes the expected layout in messages. Returns a float array."""
        path = self._path(key, path)
        val, given = self._get(table, key, path, default)
        if not given:
            return None if val is None else np.asarray(val, float)
        what = what or f"must be nested lists of shape ({', '.join('n' if s is None else str(s) for s in shape)})"
        if isinstance(val, np.ndarray):
            val = val.tolist()
        if _depth(val, len(shape)) != len(shape):
            self.fail(path, what, val)
        flat, level = [val], 0
        for dim in shape:
            nxt = []
            for node in flat:
                if not isinstance(node, (list, tuple)) or (dim is not None and len(node) != dim) or len(node) == 0:
                    self.fail(path, what, val)
                nxt.extend(node)
            flat, level = nxt, level + 1
            if len(flat) > max_size:
                self.fail(path, f"{what}, at most {max_size} numbers", val)
        if not all(_is_number(x) for x in flat):
            self.fail(path, f"{what}, of numbers", val)
        try:
            arr = np.asarray(val, dtype=float)
        except (TypeError, ValueError, OverflowError):
            self.fail(path, what, val)
        if arr.ndim != len(shape):
            self.fail(path, f"{what} (ragged lists)", val)
        if not np.all(np.isfinite(arr)):
            self.fail(path, f"{what}, all finite", val)
        return arr
