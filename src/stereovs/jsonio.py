"""Strict JSON for every file and line stereovs writes (RFC 8259: no ``NaN``, no ``Infinity``).

Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which strict readers
(``JSON.parse``, ``jq``, most other languages) refuse. :func:`dumps` turns numpy scalars and
arrays into plain values and every non-finite float into ``null`` (``nonfinite="null"``, the
default: "no value", e.g. the error of a run that never measured one) or refuses it
(``nonfinite="refuse"``: ``ValueError`` naming the key path), then writes with
``allow_nan=False`` so nothing non-standard can slip through.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["clean", "dumps", "dump", "loads"]


def clean(obj: Any, nonfinite: str = "null", _path: str = "$") -> Any:
    """A copy of ``obj`` with plain JSON types only: numpy scalars/arrays as numbers/lists,
    tuples as lists, non-finite floats as ``None`` (or ``ValueError`` with ``"refuse"``)."""
    if nonfinite not in ("null", "refuse"):
        raise ValueError(f"nonfinite: must be 'null' or 'refuse', got {nonfinite!r}")
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): clean(v, nonfinite, f"{_path}.{k}") for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [clean(v, nonfinite, f"{_path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        if math.isfinite(f):
            return f
        if nonfinite == "refuse":
            raise ValueError(f"{_path}: {f!r} is not a JSON number")
        return None
    if isinstance(obj, (np.str_,)):
        return str(obj)
    return obj


def dumps(obj: Any, *, nonfinite: str = "null", **kwargs) -> str:
    """Strict JSON text of ``obj`` (see :func:`clean`); ``kwargs`` go to :func:`json.dumps`."""
    kwargs.pop("allow_nan", None)
    return json.dumps(clean(obj, nonfinite), allow_nan=False, **kwargs)


def dump(obj: Any, fp, *, nonfinite: str = "null", **kwargs) -> None:
    """Write strict JSON of ``obj`` to the text stream ``fp``."""
    fp.write(dumps(obj, nonfinite=nonfinite, **kwargs))


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not valid JSON")


def loads(text: str) -> Any:
    """Parse strict JSON (``NaN``/``Infinity`` refused with ValueError)."""
    return json.loads(text, parse_constant=_refuse_constant)
